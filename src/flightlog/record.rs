//! One row of the flight log, shared by `sim`, `fly` and `demo`.

use crate::control::types::{Reference, StateEstimate, StepOutput, Vec3};

/// One control step as logged.
///
/// The CSV columns, in order (axes `x, y, z` are the run's frame, named in the sidecar:
/// `ned` for flight, `zup` for the paper scenario):
///
/// | columns | meaning | unit |
/// |---|---|---|
/// | `t` | time since the start of the run | s |
/// | `t_vehicle` | vehicle clock (flight only, else empty) | s |
/// | `pd_x..z`, `vd_x..z`, `ad_x..z` | reference position, velocity, acceleration | m, m/s, m/s^2 |
/// | `p_x..z`, `v_x..z` | estimated (flight) or true (sim) position and velocity | m, m/s |
/// | `ep_x..z`, `ev_x..z` | tracking error `e = [p - p_d; v - v_d]` | m, m/s |
/// | `dhat_x..z` | disturbance estimate `Delta^_v` | m/s^2 |
/// | `delta_x..z` | true disturbance where known (sim, SITL truth), else empty | m/s^2 |
/// | `ptrue_x..z` | true position where known (SITL truth), else empty | m |
/// | `lambda1_0..5`, `lambda2_0..5` | observer gains per error channel | - |
/// | `uf_x..z`, `uq_x..z`, `vq_x..z` | feedforward, compensation, optimal correction | m/s^2 |
/// | `u_x..z` | applied (limited) command, the setpoint sent | m/s^2 |
/// | `uraw_x..z` | command before limits | m/s^2 |
/// | `limited` | 1 when a limit acted | - |
/// | `w_0..w_20` | critic weights (empty beyond the basis size) | - |
/// | `value` | critic value estimate `V^` | - |
/// | `J`, `J_e`, `J_v` | running cost and its state and input parts | - |
/// | `phase` | what fxtrack was doing (`sim`, `hold`, `tracking`, `released`...) | - |
/// | `supervisor` | supervisor state (`ok`, `stale`, `invalid`, `failsafe`...) | - |
#[derive(Debug, Clone, PartialEq)]
pub struct LogRecord {
    /// Time since the start of the run, s.
    pub t: f64,
    /// Reference at `t`.
    pub reference: Reference,
    /// State at `t`.
    pub state: StateEstimate,
    /// Controller output at `t`.
    pub output: StepOutput,
    /// Vehicle clock at the sample (s since the autopilot booted), in flight; `None` in sim.
    pub vehicle_time: Option<f64>,
    /// True lumped disturbance (velocity rows), where known.
    pub delta_true: Option<Vec3>,
    /// True position where known (SITL truth merged in), m.
    pub p_true: Option<Vec3>,
    /// What fxtrack was doing.
    pub phase: String,
    /// Supervisor state.
    pub supervisor: String,
}
