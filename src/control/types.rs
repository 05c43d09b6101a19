//! Signal types shared by the control core: states, references, step inputs and outputs.
//!
//! All quantities are SI (m, m/s, m/s^2, s) and frame-agnostic over three axes: the core
//! does not know whether axis 2 points up (the paper's simulation) or down (MAVLink local
//! NED). The frame is fixed by [`crate::control::config::PlantModel`].

use nalgebra::{SMatrix, SVector};

/// A 3-vector (one value per axis).
pub type Vec3 = SVector<f64, 3>;
/// A 6-vector: position rows then velocity rows, e.g. the tracking error `e = [e_p; e_v]`.
pub type Vec6 = SVector<f64, 6>;
/// A 6x6 matrix over the error state.
pub type Mat6 = SMatrix<f64, 6, 6>;

/// Largest number of critic basis functions (the quadratic basis has 21).
pub const MAX_BASIS: usize = 21;

/// The vehicle state the controller acts on: `x = [p; v]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateEstimate {
    /// Position, m.
    pub p: Vec3,
    /// Velocity, m/s.
    pub v: Vec3,
}

/// A reference sample: desired position, velocity and acceleration (`a_d = dv_d/dt`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reference {
    /// Desired position `p_d`, m.
    pub p: Vec3,
    /// Desired velocity `v_d`, m/s.
    pub v: Vec3,
    /// Desired acceleration `a_d`, m/s^2.
    pub a: Vec3,
}

impl Reference {
    /// A reference that holds position `p` at rest.
    pub fn hold(p: Vec3) -> Self {
        Self {
            p,
            v: Vec3::zeros(),
            a: Vec3::zeros(),
        }
    }
}

/// Whether the controller is flying the vehicle this step.
///
/// While `Frozen` the law still computes an output (for example the hold setpoints streamed
/// before the autopilot hands over control), but nothing adapts: the observer gains, the
/// critic weights and its filters keep their values, the error estimate follows the measured
/// error and the disturbance estimate is held, because the command it would be learning from
/// is not the one the vehicle flies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Engagement {
    /// The output is flown: observer and critic adapt.
    #[default]
    Engaged,
    /// The output is not flown: adaptation is frozen.
    Frozen,
}

/// Everything one control step needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepInput {
    /// The measured state at this step.
    pub state: StateEstimate,
    /// The reference at the time of the measurement.
    pub reference: Reference,
    /// Time since the previous step, s. Must be finite and in `(0, dt_max]`.
    pub dt: f64,
    /// Whether the output is being flown.
    pub engagement: Engagement,
}

/// Critic weights as a fixed-capacity vector (no allocation); only the first `len` are used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Weights {
    /// Weight values; entries at and beyond `len` are zero.
    pub values: [f64; MAX_BASIS],
    /// Number of basis functions in use.
    pub len: usize,
}

impl Weights {
    /// The weights in use.
    pub fn as_slice(&self) -> &[f64] {
        &self.values[..self.len]
    }

    /// Euclidean norm of the weights in use.
    pub fn norm(&self) -> f64 {
        self.as_slice().iter().map(|w| w * w).sum::<f64>().sqrt()
    }
}

impl Default for Weights {
    fn default() -> Self {
        Self {
            values: [0.0; MAX_BASIS],
            len: 0,
        }
    }
}

/// The output of one control step: the command plus the internal signals worth logging.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutput {
    /// The applied command `u` after the output limits, m/s^2 (eq. 48's control input, in the
    /// frame of the plant model: kinematic NED acceleration in flight).
    pub u: Vec3,
    /// The command before the output limits.
    pub u_unlimited: Vec3,
    /// True when any output limit changed the command this step.
    pub limited: bool,
    /// Tracking error `e = [p - p_d; v - v_d]`.
    pub e: Vec6,
    /// Lumped-disturbance estimate of the velocity rows `Delta^_v`, m/s^2.
    pub delta_hat: Vec3,
    /// Observer gain `lambda1` per error channel.
    pub lambda1: Vec6,
    /// Observer gain `lambda2` per error channel.
    pub lambda2: Vec6,
    /// Feedforward `u_f`.
    pub u_f: Vec3,
    /// Compensation plus optimal correction `u_q = -Delta^_v + v_q` (eq. 12).
    pub u_q: Vec3,
    /// Optimal correction `v_q` (eq. 26).
    pub v_q: Vec3,
    /// Critic weights after this step's update.
    pub w: Weights,
    /// Critic value estimate `V^ = W' sigma(e)`.
    pub value: f64,
    /// Running cost `J = int (e'Qe + v_q'R v_q) dt` (eq. 17) up to this step.
    pub cost: f64,
    /// The `e'Qe` part of `J`.
    pub cost_e: f64,
    /// The `v_q'R v_q` part of `J`.
    pub cost_v: f64,
}
