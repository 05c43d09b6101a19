//! The Kalman disturbance observer (`kf`, not in the paper; the flight default): a per-axis
//! linear Kalman filter whose state carries the disturbance and its rate, run on the measured
//! position and velocity with the command actually applied as its input, and a predictor that
//! undoes a known estimate delay.
//!
//! # Why (what it replaces in flight)
//!
//! The AFXDO of eq. 10-11 corrects `Delta^` at a fixed slew rate `k2 + lambda2` in the direction
//! of `sign(e~)`. With exact estimates that is a fast, accurate tracker; with the centimetre
//! noise of a real EKF the sign of `e~` is decided by the noise, the estimate stops following
//! the disturbance and the tracking error grows tenfold (0.017 m to 0.2-0.36 m RMS on the SITL
//! point mass with 0.005-0.05 m of position noise). A linear observer degrades gracefully, and
//! the Kalman filter is the linear observer whose gains follow from the noise it is told about
//! instead of being chosen by hand. It also filters the state the feedback acts on: the
//! feedforward's `K_p e_p + K_v e_v` and the critic see the filtered error, so raw velocity
//! noise no longer goes straight into the command.
//!
//! # Model (per axis, identical and independent on each axis)
//!
//! ```text
//! p' = v
//! v' = a + d          a = the acceleration the vehicle flies
//! a' = (b - a) / tau_a     b = f0_v + u_applied (the command, held over a step); tau_a = 0: a = b
//! d' = s              d = Delta, the lumped unknown dynamics (the quantity eq. 12 cancels)
//! s' = w,   E[w w] = q_j delta(t)      (the disturbance rate is a random walk)
//! c' = -c / tau_c + w_c,   stationary std sigma_c   (the velocity estimate's slow wander)
//! measured: p + n_p, v + c + n_v,   n_p ~ N(0, sigma_p^2), n_v ~ N(0, sigma_v^2)
//! ```
//!
//! The disturbance as an integrated random walk (constant-rate model) makes the filter track a
//! ramp without lag and a sinusoid with an error that falls as the cube of its bandwidth
//! (`|s^3 / (s + w)^3|` for the estimate error), against the square for a constant-disturbance
//! ESO, so a lower bandwidth (less noise) reaches the same accuracy. `q_j` sets the bandwidth:
//! larger follows faster disturbances and lets more noise through. The filter is discretised
//! exactly (the transition is a polynomial in `dt`; `Q` is the exact integral of the
//! continuous noise), the covariance is propagated every step (so an irregular estimate rate
//! is handled exactly), and the update uses the Joseph form, which keeps the covariance
//! symmetric and positive in floating point.
//!
//! Why each of the other parts (all measured on the SITL stub, true RMS 6-20 s):
//!
//! - **Actuation lag** (`kf_act_lag`): the lag is deterministic, so it is applied to the input
//!   (its exact mean over the step) rather than estimated. Without it the linear cancellation
//!   acts faster than the vehicle responds and the loop `Delta^ -> u -> vehicle -> Delta^`
//!   goes unstable on the rigid body (2.2 m RMS; with the 0.1 s model 0.15 m).
//! - **Lead** (`kf_lead`, [`KalmanObserver::lead`]): a lagging vehicle flies the command late;
//!   the command leads by the lag times the rate of its smooth parts (reference acceleration,
//!   disturbance cancellation, feedback along the model). It is part of `u_q`, not `u_f`.
//! - **Velocity bias** `c` (`kf_vb_sd`, `kf_vb_tau`): an EKF's velocity output wanders slowly;
//!   read as white noise, that wander looks like a disturbance and is cancelled into the
//!   command. As a Gauss-Markov state it is told apart by the position measurement, which
//!   integrates the true velocity only (colored noise 0.02 m / 0.05 m/s: 0.185 m without,
//!   0.104 m with; white noise unchanged).
//! - **Slew limit** (`kf_slew`): the estimate the law uses moves at most `kf_slew` m/s^3 (the
//!   filter's own state is not limited). A long loop delay (120-160 ms dead time) made the
//!   linear cancellation oscillate and grow (1.84 m); bounded, it stays small (0.23 m), as the
//!   AFXDO's fixed slew rate does (0.15 m). 8 m/s^3 is above the paper disturbance's 3.5.
//!
//! # Estimate delay
//!
//! An EKF publishes its estimate some time `tau` after the instant it describes. With
//! `tau = delay > 0` the filter runs in the measurement's own (delayed) time: its prediction
//! uses the command that was applied `tau` ago (kept in a fixed ring of recent commands), and
//! its output is then predicted forward over the last `tau` with the commands applied since
//! and the estimated disturbance. That is the state now, on which the law acts. A `tau` larger
//! than the ring holds (64 steps) is clamped to the ring's span. The actuation dead time
//! (`kf_act_delay`) adds to `tau` the same way, per axis: horizontally `kf_act_delay`,
//! vertically `kf_act_delay_z` (thrust needs no tilt first; PX4 SIH's has no dead time). The
//! covariance does not depend on the inputs, so the axes still share it.
//!
//! # Engagement
//!
//! While frozen (fxtrack not in control) the command fxtrack computes is not the one flown, so
//! the input is unknown: the filter re-anchors on the measurement every step and holds its
//! disturbance estimate, as the AFXDO does. The covariance restarts from its initial value, so
//! the first engaged steps converge at the filter's own pace.
//!
//! Cost: three 5-state filters sharing one covariance (the covariance and gain are the same on
//! every axis, so they are computed once: about 950 of the 3,800 instructions of a
//! controller step with the per-axis critic, callgrind), no allocation, deterministic. The
//! controller steps the observer in place under a [`KalmanCheckpoint`] (its state without the
//! command ring), so the ring is never copied per step.

use crate::control::config::{Feedforward, FeedforwardGains, ObserverGains};
use crate::control::types::{Engagement, Reference, Vec3};

/// Capacity of the command history behind the delay predictor, in steps.
pub const HISTORY: usize = 64;

/// Slots of the ring that holds the history: one more than it keeps, so that a step writes
/// its new entry outside the committed window and undoing the step is restoring the head
/// and length (see [`KalmanCheckpoint`]).
const RING: usize = HISTORY + 1;

/// Initial standard deviation of the disturbance estimate, m/s^2.
const SIGMA_D0: f64 = 2.0;
/// Initial standard deviation of the disturbance rate, m/s^3.
const SIGMA_S0: f64 = 2.0;

/// The step the factors cache starts computed for (the 50 Hz estimate rate).
const FACTORS_DT0: f64 = 0.02;

/// State size per axis: `[p, v, d, s, b]`.
const N: usize = 5;

/// Length of the windows over which the estimate's inconsistency is measured, s.
const CONSISTENCY_WINDOW: f64 = 2.0;
/// Time over which a measured inconsistency is forgotten, s. A window more inconsistent
/// than the running figure raises it at once, a calmer one lowers it at this pace: an
/// estimator's quality is a property of the estimator, and PX4 SIH's bias comes and goes
/// (windows of 0.02-0.37 m/s in one flight), so the model must not follow every calm window.
const CONSISTENCY_RELEASE: f64 = 30.0;
/// Largest drift rate a window counts, m/s (an estimator's reset jump counts this much).
const DRIFT_MAX: f64 = 1.0;
/// Inconsistency, m/s RMS, up to which the configured noise model applies unchanged.
/// ArduCopter SITL's EKF3 output measured 0.016-0.019 m/s; the stub's estimates 0.
pub const ADAPT_LO: f64 = 0.05;
/// Inconsistency at and above which the noisy-estimate model (`kn_*`) applies. PX4 SIH's
/// EKF2 output measured 0.19-0.28 m/s (a velocity that disagrees with the position's own
/// motion by tenths of a m/s for tens of seconds).
pub const ADAPT_HI: f64 = 0.15;

/// The estimate's kinematic inconsistency: how far its position moves away from where its
/// own velocity, integrated, says it went. For a consistent estimate (the true state, the
/// stub's, a well-behaved EKF's) the position increments are the integral of the velocity
/// and the drift is only the estimate noise divided by the window; for an estimate whose
/// velocity carries a slowly wandering bias (PX4 SIH's EKF2) it is that bias. It is the
/// innovation of the model `p' = v` between the two measured channels, so it needs nothing
/// of the vehicle's dynamics or the disturbance, which the filter's own innovations mix in.
///
/// Horizontal axes only (x and y in either frame): the vertical estimate rides on a
/// barometer whose own wander is not the horizontal estimator's.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Consistency {
    /// The previous measurement `(p, v)`.
    last: Option<(Vec3, Vec3)>,
    /// This window's `sum (dp - dt (v + v_prev) / 2)` per horizontal axis, m.
    drift: [f64; 2],
    /// Time in this window, s.
    elapsed: f64,
    /// The mean square drift rate of the windows, raised at once and forgotten over
    /// [`CONSISTENCY_RELEASE`], (m/s)^2 (`None` before the first window).
    sigma2: Option<f64>,
}

impl Consistency {
    fn new() -> Self {
        Self {
            last: None,
            drift: [0.0; 2],
            elapsed: 0.0,
            sigma2: None,
        }
    }

    fn update(&mut self, p: &Vec3, v: &Vec3, dt: f64) {
        if let Some((lp, lv)) = self.last {
            for (i, d) in self.drift.iter_mut().enumerate() {
                *d += (p[i] - lp[i]) - dt * 0.5 * (v[i] + lv[i]);
            }
            self.elapsed += dt;
            if self.elapsed >= CONSISTENCY_WINDOW {
                let t = self.elapsed;
                let m2 = self
                    .drift
                    .iter()
                    .map(|d| (d / t).clamp(-DRIFT_MAX, DRIFT_MAX).powi(2))
                    .sum::<f64>()
                    / 2.0;
                self.sigma2 = Some(match self.sigma2 {
                    Some(s2) if m2 < s2 => s2 + (m2 - s2) * (t / CONSISTENCY_RELEASE).min(1.0),
                    _ => m2,
                });
                self.drift = [0.0; 2];
                self.elapsed = 0.0;
            }
        }
        self.last = Some((*p, *v));
    }

    /// The RMS drift rate, m/s (0 before the first window).
    fn sigma(&self) -> f64 {
        self.sigma2.map_or(0.0, f64::sqrt)
    }

    /// Where the noise model stands between the configured (0) and the noisy-estimate (1).
    fn blend(&self) -> f64 {
        ((self.sigma() - ADAPT_LO) / (ADAPT_HI - ADAPT_LO)).clamp(0.0, 1.0)
    }
}

/// The noise gains the filter runs with: the configured ones moved towards the
/// noisy-estimate ones by `s` in [0, 1], geometrically (they span decades: 30 to 0.1 for the
/// disturbance-rate intensity), linearly where one of them is 0.
fn blended_gains(g: &ObserverGains, s: f64) -> ObserverGains {
    if !g.kf_adapt || s <= 0.0 {
        return *g;
    }
    let mix = |c: f64, n: f64| {
        if s >= 1.0 {
            n
        } else if c > 0.0 && n > 0.0 {
            (c.ln() * (1.0 - s) + n.ln() * s).exp()
        } else {
            c + (n - c) * s
        }
    };
    ObserverGains {
        kf_jerk_psd: mix(g.kf_jerk_psd, g.kn_jerk_psd),
        kf_pos_sd: mix(g.kf_pos_sd, g.kn_pos_sd),
        kf_vel_sd: mix(g.kf_vel_sd, g.kn_vel_sd),
        kf_vb_sd: mix(g.kf_vb_sd, g.kn_vb_sd),
        kf_vb_tau: mix(g.kf_vb_tau, g.kn_vb_tau),
        ..*g
    }
}

/// The blended gains for the last blend and gains (a cache: the blend changes once per
/// consistency window, the gains when a parameter is set).
#[derive(Debug, Clone, Copy)]
struct NoiseCache {
    key: [f64; 11],
    gains: ObserverGains,
}

impl NoiseCache {
    /// The blend and the ten gains it mixes (with the adaptation off the blend is 0, which
    /// leaves the configured gains whatever `kf_adapt` says).
    fn key(g: &ObserverGains, s: f64) -> [f64; 11] {
        [
            s,
            g.kf_jerk_psd,
            g.kf_pos_sd,
            g.kf_vel_sd,
            g.kf_vb_sd,
            g.kf_vb_tau,
            g.kn_jerk_psd,
            g.kn_pos_sd,
            g.kn_vel_sd,
            g.kn_vb_sd,
            g.kn_vb_tau,
        ]
    }

    /// The blended gains for `g` and `s`, from the cache when they are the last ones
    /// (compared bit for bit; the fields outside the key are taken from `g` as they are).
    fn gains(&mut self, g: &ObserverGains, s: f64) -> ObserverGains {
        let key = Self::key(g, s);
        if !key
            .iter()
            .zip(&self.key)
            .all(|(a, b)| a.to_bits() == b.to_bits())
        {
            self.key = key;
            self.gains = blended_gains(g, s);
        }
        ObserverGains {
            kf_jerk_psd: self.gains.kf_jerk_psd,
            kf_pos_sd: self.gains.kf_pos_sd,
            kf_vel_sd: self.gains.kf_vel_sd,
            kf_vb_sd: self.gains.kf_vb_sd,
            kf_vb_tau: self.gains.kf_vb_tau,
            ..*g
        }
    }
}

type M4 = [[f64; 4]; 4];
type M5 = [[f64; N]; N];

/// The three axes' states `[p, v, d, s, b]` (`b` is the velocity estimate's own slowly
/// wandering error, see [`ObserverGains::kf_vb_sd`]) and the covariance they share, at the
/// measurement's time.
///
/// The axes have the same model, noise and measurement times and are anchored together, so
/// their covariances (which never depend on the measured values) are the same matrix: it is
/// kept once and its time and measurement updates run once per step instead of three times
/// (bit-identical to three copies: the same operations on the same numbers).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Filter {
    x: [[f64; N]; 3],
    p: M5,
}

fn initial_covariance(g: &ObserverGains) -> M5 {
    let mut p = [[0.0; N]; N];
    p[0][0] = g.kf_pos_sd * g.kf_pos_sd;
    p[1][1] = g.kf_vel_sd * g.kf_vel_sd;
    p[2][2] = SIGMA_D0 * SIGMA_D0;
    p[3][3] = SIGMA_S0 * SIGMA_S0;
    p[4][4] = g.kf_vb_sd * g.kf_vb_sd;
    p
}

/// Propagates the vehicle part `[p, v, d, s]` of a state over `dt` with the known input `b`
/// (exact: the model is a chain of integrators).
#[inline]
fn propagate(x: &[f64; 4], b: f64, dt: f64) -> [f64; 4] {
    let dt2 = dt * dt / 2.0;
    let dt3 = dt2 * dt / 3.0;
    let acc = b + x[2];
    [
        x[0] + dt * x[1] + dt2 * acc + dt3 * x[3],
        x[1] + dt * acc + dt2 * x[3],
        x[2] + dt * x[3],
        x[3],
    ]
}

fn vehicle(x: &[f64; N]) -> [f64; 4] {
    [x[0], x[1], x[2], x[3]]
}

/// The Kalman gain `K = P H' S^-1` (5 x 2) of the measurement `[p, v + b]`, or `None` when
/// the innovation covariance is not positive (only after a numerical breakdown).
fn gain(p: &M5, rp: f64, rv: f64) -> Option<[[f64; 2]; N]> {
    // H = [[1, 0, 0, 0, 0], [0, 1, 0, 0, 1]]; S = H P H' + R.
    let s00 = p[0][0] + rp;
    let s01 = p[0][1] + p[0][4];
    let s11 = p[1][1] + 2.0 * p[1][4] + p[4][4] + rv;
    let det = s00 * s11 - s01 * s01;
    if !(det.is_finite() && det > 0.0) {
        return None;
    }
    let (i00, i01, i11) = (s11 / det, -s01 / det, s00 / det);
    let mut k = [[0.0; 2]; N];
    for (i, row) in k.iter_mut().enumerate() {
        let (a, b) = (p[i][0], p[i][1] + p[i][4]);
        row[0] = a * i00 + b * i01;
        row[1] = a * i01 + b * i11;
    }
    Some(k)
}

impl Filter {
    fn anchored(&mut self, p: &Vec3, v: &Vec3, g: &ObserverGains) {
        for (i, x) in self.x.iter_mut().enumerate() {
            *x = [p[i], v[i], x[2], 0.0, 0.0];
        }
        self.p = initial_covariance(g);
    }

    /// Time update over `dt` with the per-axis inputs `b`: `x = F x + B b` on each axis and
    /// `P = F P F' + Q` once, with the step's factors.
    // Index loops: the triangular bounds are the point, and they read as the algebra does.
    #[allow(clippy::needless_range_loop)]
    fn predict(&mut self, b: &Vec3, dt: f64, factors: &StepFactors) {
        let StepFactors {
            phi_b, q_b, ref q, ..
        } = *factors;
        for (i, x) in self.x.iter_mut().enumerate() {
            let vehicle = propagate(&vehicle(x), b[i], dt);
            *x = [vehicle[0], vehicle[1], vehicle[2], vehicle[3], phi_b * x[4]];
        }
        // F = [[1, t, t^2/2, t^3/6, 0], [0, 1, t, t^2/2, 0], [0, 0, 1, t, 0],
        //      [0, 0, 0, 1, 0], [0, 0, 0, 0, phi_b]]: the integrator chain (ones on the
        // diagonal, zeros below it and in the last column) and the bias's decay, applied
        // directly rather than as a general product full of 0 and 1 factors.
        let t = dt;
        let t2 = t * t / 2.0;
        let t3 = t2 * t / 3.0;
        let apply_f = |v: &[f64; N]| -> [f64; N] {
            [
                v[0] + t * v[1] + t2 * v[2] + t3 * v[3],
                v[1] + t * v[2] + t2 * v[3],
                v[2] + t * v[3],
                v[3],
                phi_b * v[4],
            ]
        };
        // Row i of F P is F's row i combining the rows of P; row i of (F P) F' is F applied
        // to row i of F P.
        let p = &self.p;
        let fp: M5 = [
            std::array::from_fn(|j| p[0][j] + t * p[1][j] + t2 * p[2][j] + t3 * p[3][j]),
            std::array::from_fn(|j| p[1][j] + t * p[2][j] + t2 * p[3][j]),
            std::array::from_fn(|j| p[2][j] + t * p[3][j]),
            p[3],
            std::array::from_fn(|j| phi_b * p[4][j]),
        ];
        // (F P) F' + Q, symmetric: fill the upper triangle and mirror.
        for i in 0..N {
            let row = apply_f(&fp[i]);
            for j in i..N {
                let s = row[j];
                let qij = if i < 4 && j < 4 {
                    q[i][j]
                } else if i == 4 && j == 4 {
                    q_b
                } else {
                    0.0
                };
                let v = s + qij;
                self.p[i][j] = v;
                self.p[j][i] = v;
            }
        }
    }

    /// Measurement update with positions `zp` and velocities `zv = v + b + noise` on each
    /// axis (the covariance in Joseph form, once).
    #[allow(clippy::needless_range_loop)]
    fn correct(&mut self, zp: &Vec3, zv: &Vec3, rp: f64, rv: f64) {
        let Some(k) = gain(&self.p, rp, rv) else {
            return;
        };
        for (i, x) in self.x.iter_mut().enumerate() {
            let (y0, y1) = (zp[i] - x[0], zv[i] - (x[1] + x[4]));
            for (x, row) in x.iter_mut().zip(&k) {
                *x += row[0] * y0 + row[1] * y1;
            }
        }
        // Joseph form: P = (I - K H) P (I - K H)' + K R K', with the sparsity of H: K H has
        // three non-zero columns (0, and 1 and 4 which are both K's second column), so
        // A P = P - K (H P) and (A P) A' = A P - (A P H') K', two products per entry each
        // instead of five.
        let p = &self.p;
        let hp = [
            p[0],
            std::array::from_fn::<f64, N, _>(|j| p[1][j] + p[4][j]),
        ];
        let ap: M5 = std::array::from_fn(|i| {
            std::array::from_fn(|j| p[i][j] - k[i][0] * hp[0][j] - k[i][1] * hp[1][j])
        });
        let mut out = [[0.0; N]; N];
        for i in 0..N {
            let (aph0, aph1) = (ap[i][0], ap[i][1] + ap[i][4]);
            let (kr0, kr1) = (k[i][0] * rp, k[i][1] * rv);
            for j in i..N {
                let v = ap[i][j] - aph0 * k[j][0] - aph1 * k[j][1] + kr0 * k[j][0] + kr1 * k[j][1];
                out[i][j] = v;
                out[j][i] = v;
            }
        }
        self.p = out;
    }
}

/// The factors of a time update over `dt` that do not depend on the axis: the velocity
/// bias's decay `phi_b` and noise `q_b` (a first-order Gauss-Markov process), the vehicle
/// part's process noise `Q` and the actuation lag's decay `exp(-dt / tau_a)`. They depend
/// only on `dt` and four gains, so the observer keeps the last set and recomputes it only
/// when one of them changes (at a fixed estimate rate: once).
#[derive(Debug, Clone, Copy)]
struct StepFactors {
    /// `dt`, `kf_jerk_psd`, `kf_vb_sd`, `kf_vb_tau`, `kf_act_lag` they were computed for.
    key: [f64; 5],
    phi_b: f64,
    q_b: f64,
    q: M4,
    lag_decay: f64,
}

impl StepFactors {
    fn key(dt: f64, g: &ObserverGains) -> [f64; 5] {
        [dt, g.kf_jerk_psd, g.kf_vb_sd, g.kf_vb_tau, g.kf_act_lag]
    }

    fn new(dt: f64, g: &ObserverGains) -> Self {
        let (phi_b, q_b) = if g.kf_vb_sd > 0.0 {
            let phi = (-dt / g.kf_vb_tau).exp();
            (phi, g.kf_vb_sd * g.kf_vb_sd * (1.0 - phi * phi))
        } else {
            (0.0, 0.0)
        };
        Self {
            key: Self::key(dt, g),
            phi_b,
            q_b,
            q: process_noise(dt, g.kf_jerk_psd),
            lag_decay: if g.kf_act_lag > 0.0 {
                (-dt / g.kf_act_lag).exp()
            } else {
                0.0
            },
        }
    }

    /// Whether these are the factors for `dt` and `g` (bit for bit: a cached value is the
    /// value a recomputation would give).
    fn fits(&self, dt: f64, g: &ObserverGains) -> bool {
        self.key
            .iter()
            .zip(Self::key(dt, g))
            .all(|(a, b)| a.to_bits() == b.to_bits())
    }
}

/// The exact discrete process noise of white noise of intensity `q` driving `s' = w`:
/// `Q = q int_0^dt phi(t) phi(t)' dt` with `phi = [t^3/6, t^2/2, t, 1]`.
#[allow(clippy::needless_range_loop)]
fn process_noise(dt: f64, q: f64) -> M4 {
    // int t^(a+b) / (n_a! n_b!) with phi_i = t^(3-i) / (3-i)!.
    let fact = [6.0, 2.0, 1.0, 1.0];
    let pow = [3, 2, 1, 0];
    let mut out = [[0.0; 4]; 4];
    for i in 0..4 {
        for j in i..4 {
            // Symmetric: the factorials are small integers, so their product is exact in
            // either order.
            let n = pow[i] + pow[j] + 1;
            let v = q * dt.powi(n) / (n as f64 * fact[i] * fact[j]);
            out[i][j] = v;
            out[j][i] = v;
        }
    }
    out
}

/// A fixed ring of the recent known inputs `b` and the steps they were held for: the
/// newest `len` (at most [`HISTORY`]) of its [`RING`] slots, ending at `head`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct History {
    b: [Vec3; RING],
    dt: [f64; RING],
    /// Index of the newest entry.
    head: usize,
    len: usize,
}

impl History {
    fn new() -> Self {
        Self {
            b: [Vec3::zeros(); RING],
            dt: [0.0; RING],
            head: 0,
            len: 0,
        }
    }

    /// Forgets every entry (the slots are not cleared: nothing reads past `len`).
    fn clear(&mut self) {
        self.len = 0;
    }

    /// Adds the newest entry, in the slot after `head`: outside the committed window, which
    /// is at most `HISTORY = RING - 1` long.
    fn push(&mut self, b: Vec3, dt: f64) {
        self.head = (self.head + 1) % RING;
        self.b[self.head] = b;
        self.dt[self.head] = dt;
        self.len = (self.len + 1).min(HISTORY);
    }

    /// The `n`-th newest entry (0 = newest).
    fn get(&self, n: usize) -> (Vec3, f64) {
        let i = (self.head + RING - n % RING) % RING;
        (self.b[i], self.dt[i])
    }

    /// The input that was applied `age` seconds before the newest entry's end, if the ring
    /// reaches that far back.
    fn at_age(&self, age: f64) -> Option<Vec3> {
        let mut t = 0.0;
        for n in 0..self.len {
            let (b, dt) = self.get(n);
            t += dt;
            if t > age {
                return Some(b);
            }
        }
        None
    }
}

/// The Kalman disturbance observer: the filtered position, velocity and disturbance now.
#[derive(Debug, Clone)]
pub struct KalmanObserver {
    started: bool,
    filter: Filter,
    /// The command of the current step (set once the step's command is known).
    input: Vec3,
    /// The acceleration the vehicle is flying, as the actuation-lag model has it.
    applied: Vec3,
    /// Inputs of the previous steps, newest first, for the delay.
    history: History,
    /// The reference acceleration of the previous step, for the lead's reference jerk.
    last_ref_a: Option<Vec3>,
    /// The disturbance estimate handed to the law: the filter's, slew-limited.
    d_out: Vec3,
    /// The time update's factors for the last `dt` and gains (a cache: not part of the
    /// state a checkpoint restores, since it only ever holds what they compute to).
    factors: StepFactors,
    /// The estimate's measured inconsistency, which moves the noise model.
    consistency: Consistency,
    /// The noise gains for the current blend (a cache, like `factors`).
    noise: NoiseCache,
}

/// The Kalman observer's state before a step, without its command ring: a step writes its new
/// entry outside the ring's committed window, so restoring the head and length undoes it.
#[derive(Debug, Clone, Copy)]
pub struct KalmanCheckpoint {
    started: bool,
    filter: Filter,
    input: Vec3,
    applied: Vec3,
    head: usize,
    len: usize,
    last_ref_a: Option<Vec3>,
    d_out: Vec3,
    consistency: Consistency,
}

/// What the Kalman observer reports for the current time (delay undone).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KalmanEstimate {
    /// Filtered position, m.
    pub p: Vec3,
    /// Filtered velocity, m/s.
    pub v: Vec3,
    /// Disturbance estimate `Delta^` (velocity rows), m/s^2.
    pub d: Vec3,
    /// Standard deviation of the disturbance estimate per axis, m/s^2 (from the covariance).
    pub d_sd: Vec3,
    /// Rate of the disturbance estimate `d/dt Delta^`, m/s^3.
    pub s: Vec3,
    /// The estimate's measured inconsistency (RMS drift of its position from its integrated
    /// velocity), m/s.
    pub inconsistency: f64,
    /// Where the noise model stands: 0 the configured `kf_*`, 1 the noisy-estimate `kn_*`.
    pub noise_blend: f64,
}

impl KalmanObserver {
    /// A fresh observer; `Delta^(0) = dhat0`.
    pub fn new(g: &ObserverGains) -> Self {
        Self {
            started: false,
            filter: Filter {
                x: [[0.0, 0.0, g.dhat0, 0.0, 0.0]; 3],
                p: initial_covariance(g),
            },
            input: Vec3::zeros(),
            applied: Vec3::zeros(),
            history: History::new(),
            last_ref_a: None,
            d_out: Vec3::repeat(g.dhat0),
            factors: StepFactors::new(FACTORS_DT0, g),
            consistency: Consistency::new(),
            noise: NoiseCache {
                key: NoiseCache::key(g, 0.0),
                gains: blended_gains(g, 0.0),
            },
        }
    }

    /// The state to return to if the coming step fails (everything but the ring's slots).
    pub fn checkpoint(&self) -> KalmanCheckpoint {
        KalmanCheckpoint {
            started: self.started,
            filter: self.filter,
            input: self.input,
            applied: self.applied,
            head: self.history.head,
            len: self.history.len,
            last_ref_a: self.last_ref_a,
            d_out: self.d_out,
            consistency: self.consistency,
        }
    }

    /// Undoes the steps since `c` was taken ([`KalmanObserver::checkpoint`]; at most one step
    /// back: the ring slots written since must lie outside the committed window).
    pub fn restore(&mut self, c: &KalmanCheckpoint) {
        self.started = c.started;
        self.filter = c.filter;
        self.input = c.input;
        self.applied = c.applied;
        self.history.head = c.head;
        self.history.len = c.len;
        self.last_ref_a = c.last_ref_a;
        self.d_out = c.d_out;
        self.consistency = c.consistency;
    }

    /// Takes the measured position `p` and velocity `v` of this step, `dt` after the previous
    /// one, and returns the estimate for now. Frozen: re-anchors on the measurement.
    pub fn update(
        &mut self,
        p: &Vec3,
        v: &Vec3,
        dt: f64,
        engagement: Engagement,
        g: &ObserverGains,
    ) -> KalmanEstimate {
        // The estimate's consistency is measured on every estimate, engaged or not, so the
        // noise model has settled by the time fxtrack takes control.
        self.consistency.update(p, v, dt);
        let blend = self.blend(g);
        let gains = self.noise.gains(g, blend);
        let g = &gains;
        if !self.started || engagement == Engagement::Frozen {
            self.started = true;
            self.filter.anchored(p, v, g);
            self.history.clear();
            // Whatever flew until now, the next command starts from itself.
            self.applied = self.input;
            return self.estimate(g);
        }
        // What the vehicle flew over the step just ended: the command through the actuation
        // lag (its mean over the step), recorded for the delay predictor.
        if !self.factors.fits(dt, g) {
            self.factors = StepFactors::new(dt, g);
        }
        let factors = &self.factors;
        let (mean, end) = lag_step(
            &self.applied,
            &self.input,
            dt,
            g.kf_act_lag,
            factors.lag_decay,
        );
        self.applied = end;
        self.history.push(mean, dt);
        // The filter's own clock is each axis's delay behind: over its last step the vehicle
        // flew the input that was applied that long ago (the current one without a delay).
        // The covariance does not depend on the inputs, so axes with different delays still
        // share it.
        let [horizontal, _, vertical] = filter_delays(g);
        let flown = |delay: f64| {
            if delay > 0.0 {
                self.history
                    .at_age(delay + 0.5 * dt)
                    .unwrap_or_else(|| self.history.get(self.history.len.saturating_sub(1)).0)
            } else {
                mean
            }
        };
        // x and y share their delay: one look-up serves both.
        let b_h = flown(horizontal);
        let b_v = if vertical == horizontal {
            b_h
        } else {
            flown(vertical)
        };
        let b = Vec3::new(b_h[0], b_h[1], b_v[2]);
        let (rp, rv) = (g.kf_pos_sd * g.kf_pos_sd, g.kf_vel_sd * g.kf_vel_sd);
        self.filter.predict(&b, dt, factors);
        self.filter.correct(p, v, rp, rv);
        let est = self.filtered(g);
        if g.kf_slew > 0.0 {
            let step = g.kf_slew * dt;
            for i in 0..3 {
                self.d_out[i] += (est.d[i] - self.d_out[i]).clamp(-step, step);
            }
        } else {
            self.d_out = est.d;
        }
        KalmanEstimate {
            d: self.d_out,
            ..est
        }
    }

    /// The lead that makes a lagging vehicle fly the acceleration asked of it now:
    /// `tau (a_d' - Delta^')`, the actuation lag times the rate of change of the two smooth
    /// parts of the command (the reference acceleration, whose rate is the reference jerk,
    /// and the disturbance cancellation, whose rate the filter estimates). Zero without a lag
    /// model or with the lead off.
    ///
    /// `r` is the reference the command is for (previewed by [`preview`]) and `jerk` its
    /// rate of acceleration ([`KalmanObserver::reference_jerk`]).
    pub fn lead(
        &self,
        r: &Reference,
        jerk: &Vec3,
        est: &KalmanEstimate,
        g: &ObserverGains,
        ff: &FeedforwardGains,
    ) -> Vec3 {
        if !(g.kf_lead && g.kf_act_lag > 0.0) {
            return Vec3::zeros();
        }
        // d/dt of the feedback -K_p e_p - K_v e_v along the model: e_p' = e_v,
        // e_v' = a_applied + Delta^ - a_d.
        let e_v = est.v - r.v;
        let e_v_rate = self.applied + est.d - r.a;
        let mut rate = jerk - est.s - ff.kv.component_mul(&e_v_rate);
        if ff.structure == Feedforward::Pd {
            rate -= ff.kp.component_mul(&e_v);
        }
        rate * g.kf_act_lag
    }

    /// The reference's jerk, differenced from the previous step's acceleration (zero on the
    /// first step); remembers this step's.
    pub fn reference_jerk(&mut self, a: &Vec3, dt: f64) -> Vec3 {
        let jerk = match self.last_ref_a {
            Some(prev) => (a - prev) / dt,
            None => Vec3::zeros(),
        };
        self.last_ref_a = Some(*a);
        jerk
    }

    /// Records the known kinematic acceleration `b = f0_v + u_applied` of this step, once the
    /// applied command is known; the next update propagates with it.
    pub fn set_input(&mut self, b: &Vec3) {
        self.input = *b;
    }

    /// The estimate's measured inconsistency (m/s RMS) and where the noise model stands
    /// (0 configured, 1 noisy-estimate; 0 with the adaptation off).
    pub fn noise_state(&self, g: &ObserverGains) -> (f64, f64) {
        (self.consistency.sigma(), self.blend(g))
    }

    /// Where the noise model stands: the consistency's blend, 0 with the adaptation off.
    fn blend(&self, g: &ObserverGains) -> f64 {
        if g.kf_adapt {
            self.consistency.blend()
        } else {
            0.0
        }
    }

    /// The estimate now, without a new measurement.
    pub fn current(&self, g: &ObserverGains) -> KalmanEstimate {
        self.estimate(g)
    }

    /// The estimate now, with the slew-limited disturbance estimate the law uses.
    fn estimate(&self, g: &ObserverGains) -> KalmanEstimate {
        KalmanEstimate {
            d: self.d_out,
            ..self.filtered(g)
        }
    }

    /// The filter's state now, predicted over the delay with the inputs since.
    fn filtered(&self, g: &ObserverGains) -> KalmanEstimate {
        let mut out = KalmanEstimate {
            p: Vec3::zeros(),
            v: Vec3::zeros(),
            d: Vec3::zeros(),
            d_sd: Vec3::zeros(),
            s: Vec3::zeros(),
            inconsistency: self.consistency.sigma(),
            noise_blend: self.blend(g),
        };
        let d_sd = self.filter.p[2][2].max(0.0).sqrt();
        let delays = filter_delays(g);
        for (i, &delay) in delays.iter().enumerate() {
            let mut x = vehicle(&self.filter.x[i]);
            if delay > 0.0 {
                x = self.predict_over_delay(i, x, delay);
            }
            out.p[i] = x[0];
            out.v[i] = x[1];
            out.d[i] = x[2];
            out.s[i] = x[3];
            out.d_sd[i] = d_sd;
        }
        out
    }

    /// Predicts axis `i`'s state `x` forward over the last `delay` seconds, oldest input first.
    fn predict_over_delay(&self, i: usize, mut x: [f64; 4], delay: f64) -> [f64; 4] {
        // Walk back to find how many entries the delay spans, then replay them forwards.
        let mut covered = 0.0;
        let mut n = 0;
        while n < self.history.len && covered < delay {
            covered += self.history.get(n).1;
            n += 1;
        }
        let mut remaining = delay.min(covered);
        for k in (0..n).rev() {
            let (b, dt) = self.history.get(k);
            // The oldest entry is only partly inside the delay window.
            let span = if k == n - 1 {
                dt - (covered - remaining).min(dt)
            } else {
                dt
            };
            let span = span.min(remaining);
            if span > 0.0 {
                x = propagate(&x, b[i], span);
                remaining -= span;
            }
        }
        // Any delay beyond the ring's reach: the newest input.
        if remaining > 0.0 {
            x = propagate(&x, self.applied[i], remaining);
        }
        x
    }
}

/// The delay the filter runs behind the present on each axis: the estimate's own age and the
/// axis's actuation dead time. Both put the measurement that far behind the input that caused
/// it (for the loop they are the same thing); the state is predicted forward over their sum.
fn filter_delays(g: &ObserverGains) -> [f64; 3] {
    let [x, y, z] = actuation_delays(g);
    [g.kf_delay + x, g.kf_delay + y, g.kf_delay + z]
}

/// The actuation dead time of each axis: `kf_act_delay` horizontally, `kf_act_delay_z`
/// vertically (axis 2 in either frame).
pub fn actuation_delays(g: &ObserverGains) -> [f64; 3] {
    [g.kf_act_delay, g.kf_act_delay, g.kf_act_delay_z]
}

/// The reference `tau` ahead on each axis, from its derivatives (Taylor to the jerk): what
/// the vehicle should be doing when a command computed now starts to act, `tau` = the axis's
/// actuation dead time ([`actuation_delays`]). The filter's state is predicted to the same
/// instant, so the law compares the two at the time its command takes effect. `tau = 0`:
/// that axis of `r` itself.
pub fn preview(r: &Reference, jerk: &Vec3, tau: [f64; 3]) -> Reference {
    let mut out = *r;
    for (i, &tau) in tau.iter().enumerate() {
        if tau > 0.0 {
            let (t2, t3) = (tau * tau / 2.0, tau * tau * tau / 6.0);
            out.p[i] = r.p[i] + r.v[i] * tau + r.a[i] * t2 + jerk[i] * t3;
            out.v[i] = r.v[i] + r.a[i] * tau + jerk[i] * t2;
            out.a[i] = r.a[i] + jerk[i] * tau;
        }
    }
    out
}

/// A first-order actuation lag `a' = (u - a) / tau` over `dt` from `a0` under the command
/// `u`: the mean of `a` over the step and its value at the end (exact). `tau = 0`: `u`.
/// `decay` is `exp(-dt / tau)`, computed by the caller.
fn lag_step(a0: &Vec3, u: &Vec3, dt: f64, tau: f64, decay: f64) -> (Vec3, Vec3) {
    if tau <= 0.0 {
        return (*u, *u);
    }
    let end = u + (a0 - u) * decay;
    let mean = u + (a0 - u) * (tau / dt * (1.0 - decay));
    (mean, end)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::config::ObserverKind;

    /// The flight defaults, without the actuation-lag model: the test plant below applies
    /// its command at once.
    fn gains() -> ObserverGains {
        let mut g = crate::params::Settings::flight().controller.observer;
        assert_eq!(g.kind, ObserverKind::Kalman);
        g.kf_act_lag = 0.0;
        // The fixed noise model; the adaptation has its own tests.
        g.kf_adapt = false;
        g
    }

    /// A deterministic standard normal stream (SplitMix64 + Box-Muller).
    struct Normal(u64);
    impl Normal {
        fn uniform(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        }
        fn next(&mut self) -> f64 {
            let (a, b) = (self.uniform(), self.uniform());
            (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
        }
    }

    /// Flies a double integrator `v' = u + d(t)` at 50 Hz under a hover command, with the
    /// measurement `delay_steps` steps old and noise of the given sizes; returns the RMS error
    /// of the disturbance estimate and of the filtered position over 5-20 s, and the mean
    /// disturbance error (bias).
    fn run(
        g: &ObserverGains,
        d: impl Fn(f64) -> f64,
        sp: f64,
        sv: f64,
        delay_steps: usize,
    ) -> (f64, f64, f64) {
        let dt = 0.02;
        let mut o = KalmanObserver::new(g);
        let mut rng = Normal(7);
        let (mut p, mut v) = (0.0, 0.0);
        let mut past = vec![(0.0, 0.0); delay_steps + 1];
        let (mut sd2, mut sp2, mut bias, mut n) = (0.0, 0.0, 0.0, 0.0);
        let mut u = 0.0;
        for k in 0..1000 {
            let t = k as f64 * dt;
            past.rotate_right(1);
            past[0] = (p, v);
            let (mp, mv) = past[delay_steps];
            let est = o.update(
                &Vec3::new(mp + sp * rng.next(), 0.0, 0.0),
                &Vec3::new(mv + sv * rng.next(), 0.0, 0.0),
                dt,
                Engagement::Engaged,
                g,
            );
            if t >= 5.0 {
                let e = est.d[0] - d(t);
                sd2 += e * e;
                bias += e;
                sp2 += (est.p[0] - p) * (est.p[0] - p);
                n += 1.0;
            }
            // A stiff PD keeps the vehicle near 0 with the estimate (the test's own law).
            u = -4.0 * est.p[0] - 3.0 * est.v[0] - est.d[0];
            o.set_input(&Vec3::new(u, 0.0, 0.0));
            // Exact plant step with the disturbance sampled mid-step.
            let a = u + d(t + 0.5 * dt);
            p += v * dt + 0.5 * a * dt * dt;
            v += a * dt;
        }
        let _ = u;
        ((sd2 / n).sqrt(), (sp2 / n).sqrt(), bias / n)
    }

    #[test]
    fn a_constant_disturbance_is_estimated_without_bias() {
        let g = gains();
        let (rms, _, bias) = run(&g, |_| 1.5, 0.0, 0.0, 0);
        assert!(rms < 1e-3, "rms {rms}");
        let (rms, _, bias_noisy) = run(&g, |_| 1.5, 0.02, 0.05, 0);
        assert!(bias.abs() < 1e-4, "noise-free bias {bias}");
        // With noise the estimate scatters but stays centred (bias << scatter).
        assert!(
            bias_noisy.abs() < 0.2 * rms,
            "bias {bias_noisy} vs rms {rms}"
        );
    }

    #[test]
    fn a_ramp_is_tracked_without_lag() {
        // The constant-rate model follows a ramp with no steady error.
        let (rms, _, _) = run(&gains(), |t| 0.3 * t, 0.0, 0.0, 0);
        assert!(rms < 1e-3, "rms {rms}");
    }

    #[test]
    fn the_paper_disturbance_is_tracked_closely() {
        // wp_x(t)/m of the paper (m = 2): 1.5 m/s^2 peak, up to 4 rad/s.
        // The default (a bandwidth chosen for noisy estimates) follows it within 25 % of its
        // RMS (0.87 m/s^2); a ten times larger jerk intensity follows it much closer.
        let d = |t: f64| ((4.0 * t).sin() + (2.0 * t).cos() - t.sin()) / 2.0;
        let g = gains();
        let (rms, _, _) = run(&g, d, 0.0, 0.0, 0);
        assert!(rms < 0.2, "noise-free rms {rms}");
        let fast = ObserverGains {
            kf_jerk_psd: 10.0 * g.kf_jerk_psd,
            ..g
        };
        let (rms_fast, _, _) = run(&fast, d, 0.0, 0.0, 0);
        assert!(rms_fast < 0.6 * rms, "{rms_fast} vs {rms}");
    }

    #[test]
    fn noise_gain_is_bounded_and_falls_with_the_told_noise() {
        // Disturbance-estimate scatter per unit of velocity noise, for the default tuning
        // and for a filter told of ten times the noise (it must then trust the model more).
        let g = gains();
        let (rms, rms_p, _) = run(&g, |_| 0.0, 0.02, 0.05, 0);
        assert!(
            rms < 0.35,
            "disturbance scatter {rms} m/s^2 at 0.02 m / 0.05 m/s"
        );
        // The filtered position is better than the raw measurement.
        assert!(rms_p < 0.02, "filtered position scatter {rms_p} m");
        let mut told = g;
        told.kf_pos_sd *= 10.0;
        told.kf_vel_sd *= 10.0;
        let (rms_told, _, _) = run(&told, |_| 0.0, 0.02, 0.05, 0);
        assert!(rms_told < 0.5 * rms, "{rms_told} vs {rms}");
    }

    #[test]
    fn a_known_delay_is_undone() {
        // Measurements 2 steps (40 ms) old: told of the delay, the filter's position error
        // (against the true state now) is far smaller than untold.
        let d = |t: f64| ((4.0 * t).sin() + (2.0 * t).cos() - t.sin()) / 2.0;
        let mut g = gains();
        let (_, untold, _) = run(&g, d, 0.0, 0.0, 2);
        g.kf_delay = 0.04;
        let (rms_d, told, _) = run(&g, d, 0.0, 0.0, 2);
        assert!(told < 0.3 * untold, "told {told} m vs untold {untold} m");
        assert!(
            rms_d < 0.2,
            "disturbance rms with the delay undone: {rms_d}"
        );
    }

    #[test]
    fn the_estimate_the_law_uses_slews_at_most_at_the_bound() {
        // A 5 m/s^2 step of the disturbance: the filter's own estimate jumps towards it
        // within a few steps, the one handed to the law moves at most kf_slew * dt per step.
        let mut g = gains();
        g.kf_slew = 8.0;
        let mut o = KalmanObserver::new(&g);
        let dt = 0.02;
        let (mut v, mut last) = (0.0, 0.0);
        let mut reached = None;
        for k in 0..200 {
            let est = o.update(
                &Vec3::zeros(),
                &Vec3::new(v, 0.0, 0.0),
                dt,
                Engagement::Engaged,
                &g,
            );
            assert!(
                (est.d[0] - last).abs() <= g.kf_slew * dt + 1e-12,
                "step {k}"
            );
            last = est.d[0];
            if reached.is_none() && (est.d[0] - 5.0).abs() < 0.1 {
                reached = Some(k);
            }
            o.set_input(&Vec3::zeros());
            v += 5.0 * dt;
        }
        // 5 m/s^2 at 8 m/s^3 takes at least 0.6 s (31 steps); it does get there.
        let k = reached.expect("reaches the step");
        assert!(k >= 30, "reached at step {k}");
    }

    #[test]
    fn a_velocity_bias_is_told_from_the_vehicle_s_motion() {
        // A vehicle at rest whose velocity estimate reads 0.1 m/s too much (a slow EKF
        // wander, here frozen) while its position estimate stays put: with the bias state
        // the filter attributes the offset to the estimate, not to the vehicle.
        let run = |vb_sd: f64| {
            let mut g = gains();
            g.kf_vb_sd = vb_sd;
            let mut o = KalmanObserver::new(&g);
            let mut est = o.current(&g);
            for _ in 0..500 {
                o.set_input(&Vec3::zeros());
                est = o.update(
                    &Vec3::zeros(),
                    &Vec3::new(0.1, 0.0, 0.0),
                    0.02,
                    Engagement::Engaged,
                    &g,
                );
            }
            est.v[0].abs()
        };
        let (with, without) = (run(0.05), run(0.0));
        assert!(
            with < 0.3 * without,
            "{with} m/s with the bias state, {without} without"
        );
        assert!(with < 0.04, "{with}");
    }

    #[test]
    fn frozen_reanchors_and_holds_the_estimate() {
        let g = gains();
        let mut o = KalmanObserver::new(&g);
        let z = Vec3::zeros();
        o.update(&z, &z, 0.02, Engagement::Engaged, &g);
        for _ in 0..200 {
            o.set_input(&z);
            o.update(&z, &Vec3::new(0.0, 0.0, 0.0), 0.02, Engagement::Engaged, &g);
        }
        // Drive a disturbance estimate, then freeze at another place.
        let mut v = 0.0;
        for _ in 0..200 {
            v += 0.02;
            o.update(&z, &Vec3::new(v, 0.0, 0.0), 0.02, Engagement::Engaged, &g);
        }
        let before = o.estimate(&g).d;
        let p = Vec3::new(3.0, -1.0, 2.0);
        let est = o.update(&p, &z, 0.02, Engagement::Frozen, &g);
        assert_eq!(est.d, before);
        assert_eq!(est.p, p);
    }

    /// Feeds `secs` of estimates of a vehicle circling at 1 m/s (radius 2 m), its velocity
    /// estimate off by `bias` m/s on x (a bias that comes and goes every 8 s, as an EKF's
    /// wanders) and white noise of `sp` m, `sv` m/s; returns the last estimate.
    fn feed(g: &ObserverGains, bias: f64, sp: f64, sv: f64, secs: f64) -> KalmanEstimate {
        let dt = 0.02;
        let mut o = KalmanObserver::new(g);
        let mut rng = Normal(11);
        let mut last = None;
        for k in 0..(secs / dt) as usize {
            let t = k as f64 * dt;
            let (s, c) = (0.5 * t).sin_cos();
            let p = Vec3::new(2.0 * c + sp * rng.next(), 2.0 * s + sp * rng.next(), -5.0);
            let b = if ((t / 8.0) as usize).is_multiple_of(2) {
                bias
            } else {
                -bias
            };
            let v = Vec3::new(-s + b + sv * rng.next(), c + sv * rng.next(), 0.0);
            last = Some(o.update(&p, &v, dt, Engagement::Engaged, g));
            o.set_input(&Vec3::new(-0.5 * c, -0.5 * s, 0.0));
        }
        last.expect("at least one estimate")
    }

    #[test]
    fn a_consistent_estimate_keeps_the_configured_noise_model() {
        let mut g = gains();
        g.kf_adapt = true;
        // Exact, and with the stub's white noise (5 mm, 2 cm/s): the position moves as the
        // velocity says, up to the noise over a 2 s window.
        let exact = feed(&g, 0.0, 0.0, 0.0, 30.0);
        assert!(exact.inconsistency < 1e-3, "{}", exact.inconsistency);
        assert_eq!(exact.noise_blend, 0.0);
        let noisy = feed(&g, 0.0, 0.005, 0.02, 30.0);
        assert!(noisy.inconsistency < 0.02, "{}", noisy.inconsistency);
        assert_eq!(noisy.noise_blend, 0.0);
    }

    #[test]
    fn a_velocity_that_disagrees_with_the_position_moves_to_the_noisy_model() {
        let mut g = gains();
        g.kf_adapt = true;
        // PX4 SIH's EKF2 measured 0.19-0.28 m/s RMS: all the way to the noisy model.
        let px4 = feed(&g, 0.25, 0.005, 0.02, 30.0);
        assert!(px4.inconsistency > ADAPT_HI, "{}", px4.inconsistency);
        assert_eq!(px4.noise_blend, 1.0);
        let gains = blended_gains(&g, px4.noise_blend);
        assert_eq!(gains.kf_jerk_psd, g.kn_jerk_psd);
        assert_eq!(gains.kf_pos_sd, g.kn_pos_sd);
        assert_eq!(gains.kf_vel_sd, g.kn_vel_sd);
        assert_eq!(gains.kf_vb_sd, g.kn_vb_sd);
        assert_eq!(gains.kf_vb_tau, g.kn_vb_tau);
        // Between the bounds: part of the way, geometrically.
        let mid = feed(&g, 0.1, 0.0, 0.0, 30.0);
        assert!(
            mid.inconsistency > ADAPT_LO && mid.inconsistency < ADAPT_HI,
            "{}",
            mid.inconsistency
        );
        let expect = (mid.inconsistency - ADAPT_LO) / (ADAPT_HI - ADAPT_LO);
        assert!(
            (mid.noise_blend - expect).abs() < 1e-12,
            "{}",
            mid.noise_blend
        );
        let gains = blended_gains(&g, mid.noise_blend);
        assert!(gains.kf_jerk_psd < g.kf_jerk_psd && gains.kf_jerk_psd > g.kn_jerk_psd);
        // Off: the configured model, whatever the estimate does.
        g.kf_adapt = false;
        let off = feed(&g, 0.25, 0.005, 0.02, 30.0);
        assert_eq!(off.noise_blend, 0.0);
    }

    #[test]
    fn an_estimator_reset_counts_as_a_bounded_inconsistency() {
        // A 20 m jump of the position (an EKF reset) without a velocity to match counts as
        // at most DRIFT_MAX for one window: it does not hold the noisy model for long.
        let mut c = Consistency::new();
        let (z, v) = (Vec3::zeros(), Vec3::zeros());
        for k in 0..600 {
            let p = if k >= 100 {
                Vec3::new(20.0, 0.0, 0.0)
            } else {
                z
            };
            c.update(&p, &v, 0.02);
        }
        // Windows of 2 s: one of them saw the jump, clamped to 1 m/s on one axis.
        assert!(c.sigma() <= DRIFT_MAX, "{}", c.sigma());
        assert!(c.sigma() > ADAPT_HI, "{}", c.sigma());
        // Consistent again: forgotten within three minutes.
        for _ in 0..9000 {
            c.update(&Vec3::new(20.0, 0.0, 0.0), &v, 0.02);
        }
        assert!(c.sigma() < ADAPT_LO, "{}", c.sigma());
    }

    #[test]
    fn the_history_finds_inputs_by_age() {
        let mut h = History::new();
        for k in 0..10 {
            h.push(Vec3::repeat(k as f64), 0.02);
        }
        assert_eq!(h.at_age(0.01), Some(Vec3::repeat(9.0)));
        assert_eq!(h.at_age(0.03), Some(Vec3::repeat(8.0)));
        assert_eq!(h.at_age(1.0), None);
        for k in 0..100 {
            h.push(Vec3::repeat(k as f64), 0.02);
        }
        assert_eq!(h.len, HISTORY);
        assert_eq!(h.get(0).0, Vec3::repeat(99.0));
    }
}
