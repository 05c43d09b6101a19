//! Typed, validated configuration of the control law: every gain, no parameter names.
//!
//! The law never sees parameter ids or TOML keys: [`crate::params`] maps those onto this
//! struct and [`ControllerConfig::validate`] checks the result before a controller uses it.
//! The core declares one preset, [`ControllerConfig::paper`] (every value of the paper's
//! Case 1, z-up, gravity in the known drift, no production hardening), and the flight frame
//! [`PlantModel::flight`]. The flight defaults (MAVLink local NED, the autopilot compensates
//! gravity, hardening on) are the parameter table's, declared once there
//! (`crate::params::table`, with why they are what they are) and built by
//! `crate::params::Settings::flight`: the core must not depend on the parameters, so it
//! cannot own them, and keeping a second copy here only invited drift.
//!
//! Ranges: [`ControllerConfig::validate`] stays the core's own statement of its invariants
//! (finite values, signs, `beta` in (0, 1), descent below gravity, ...), checked by the
//! controller on every configuration whoever built it. The table's ranges are the single
//! declaration of what the rest of fxtrack accepts (configuration files, the parameter
//! protocol, `fxtrack params`): at least as tight, so a value the table accepts the core only
//! refuses in combination with others.

use super::types::{Vec3, Vec6};

/// Feedforward structure (spec "Feedforward").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Feedforward {
    /// Sec. 3.1 as printed: `u_f = a_d - f0_v - K_v e_v`. Position error is not fed back.
    Literal,
    /// `u_f = a_d - f0_v - K_p e_p - K_v e_v` (Remark 1, backstepping-style).
    Pd,
}

/// Disturbance observer (spec "Observers").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObserverKind {
    /// No observer: `Delta^ = 0`.
    None,
    /// Adaptive fixed-time disturbance observer, eq. 10-11.
    Afxdo,
    /// Finite-time observer: AFXDO with the exponent fixed to `beta`.
    Fido,
    /// Linear extended-state observer with bandwidth `w0`.
    Eso,
    /// Kalman disturbance observer on the measured state (not in the paper; the flight
    /// default): filters the state the law acts on and estimates `Delta` and its rate.
    Kalman,
}

/// Critic learning law (spec "Critic-only ADP" and "Baselines").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LearnerKind {
    /// No learning: `v_q = 0`.
    None,
    /// Variable learning rate `Y = Y0 exp(-|e|^2 / delta^2)` (eq. 30, the proposed scheme).
    Vlr,
    /// Fixed learning rate `Y = Y0`.
    Frl,
    /// Actor-critic with normalised gradient on the Bellman residual (ADP2).
    Adp2,
}

/// Critic basis functions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BasisKind {
    /// 15 Gaussians on the diagonal of the 6-D cube (eq. 50).
    Gaussian,
    /// The 21 quadratic monomials `e_j e_k`, `j <= k`.
    Quadratic,
    /// Per axis `a` the three monomials `e_pa^2, e_pa e_va, e_va^2` (9 in all), learned in
    /// three independent 3-weight blocks: the value function of the decoupled error system.
    QuadraticAxis,
}

/// Which control law runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LawKind {
    /// Feedforward + observer compensation + critic correction (the paper's composite law).
    Adp,
    /// PX4's multicopter position/velocity cascade on the acceleration interface.
    Pid,
}

/// Named schemes of the paper's comparisons plus the PID cascade.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scheme {
    /// AFXDO + critic with variable learning rate (the proposed scheme; same as `Adpvlr`).
    AfxdoAdp,
    /// Finite-time DO + critic (VLR).
    FidoAdp,
    /// Extended-state observer + critic (VLR).
    EsoAdp,
    /// AFXDO + critic with a fixed learning rate (Case 2).
    Adpfrl,
    /// AFXDO + critic with variable learning rate (Case 2; same as `AfxdoAdp`).
    Adpvlr,
    /// AFXDO + actor-critic (Case 2).
    Adp2,
    /// AFXDO compensation only, `v_q = 0`.
    AfxdoNolearn,
    /// Kalman disturbance observer + critic (VLR): the flight default (not in the paper).
    KfAdp,
    /// PX4-style PID cascade.
    Pid,
}

impl Scheme {
    /// Every scheme, in the order comparisons report them.
    pub const ALL: [Scheme; 9] = [
        Scheme::KfAdp,
        Scheme::AfxdoAdp,
        Scheme::FidoAdp,
        Scheme::EsoAdp,
        Scheme::Adpfrl,
        Scheme::Adpvlr,
        Scheme::Adp2,
        Scheme::AfxdoNolearn,
        Scheme::Pid,
    ];

    /// The command-line name, e.g. `afxdo-adp`.
    pub fn name(self) -> &'static str {
        match self {
            Scheme::AfxdoAdp => "afxdo-adp",
            Scheme::FidoAdp => "fido-adp",
            Scheme::EsoAdp => "eso-adp",
            Scheme::Adpfrl => "adpfrl",
            Scheme::Adpvlr => "adpvlr",
            Scheme::Adp2 => "adp2",
            Scheme::AfxdoNolearn => "afxdo-nolearn",
            Scheme::KfAdp => "kf-adp",
            Scheme::Pid => "pid",
        }
    }

    /// Parses a command-line name.
    pub fn from_name(name: &str) -> Option<Scheme> {
        Scheme::ALL.into_iter().find(|s| s.name() == name)
    }

    /// The (law, observer, learner) this scheme selects.
    pub fn parts(self) -> (LawKind, ObserverKind, LearnerKind) {
        use LearnerKind as L;
        use ObserverKind as O;
        match self {
            Scheme::AfxdoAdp | Scheme::Adpvlr => (LawKind::Adp, O::Afxdo, L::Vlr),
            Scheme::FidoAdp => (LawKind::Adp, O::Fido, L::Vlr),
            Scheme::EsoAdp => (LawKind::Adp, O::Eso, L::Vlr),
            Scheme::Adpfrl => (LawKind::Adp, O::Afxdo, L::Frl),
            Scheme::Adp2 => (LawKind::Adp, O::Afxdo, L::Adp2),
            Scheme::AfxdoNolearn => (LawKind::Adp, O::Afxdo, L::None),
            Scheme::KfAdp => (LawKind::Adp, O::Kalman, L::Vlr),
            Scheme::Pid => (LawKind::Pid, O::None, L::None),
        }
    }
}

/// Feedforward gains `K = diag(K_p, K_v)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeedforwardGains {
    /// Structure of the feedforward.
    pub structure: Feedforward,
    /// Position gains `K_p`, 1/s^2 (unused by `Literal`, except in its printed error model).
    pub kp: Vec3,
    /// Velocity gains `K_v`, 1/s.
    pub kv: Vec3,
}

/// Observer gains (spec "Observers", eq. 10-11, and the ESO).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObserverGains {
    /// Which observer runs.
    pub kind: ObserverKind,
    /// Exponent `alpha > 1` used when `|e~| > 1`.
    pub alpha: f64,
    /// Exponent `0 < beta < 1/2` used when `|e~| < 1`.
    pub beta: f64,
    /// Gain `k1` of the error-estimate law.
    pub k1: f64,
    /// Gain `k2` of the disturbance law.
    pub k2: f64,
    /// Adaptation rate `l1` of `lambda1`.
    pub l1: f64,
    /// Adaptation rate `l2` of `lambda2`.
    pub l2: f64,
    /// Constant growth `mu1` of `lambda1`, 1/s.
    pub mu1: f64,
    /// Constant growth `mu2` of `lambda2`, 1/s.
    pub mu2: f64,
    /// Amplitude `r` of `h~ = r sign(e~)`.
    pub r: f64,
    /// Boundary layer: `sign(s)` becomes `sat(s / eps)`; 0 keeps the exact sign.
    pub eps: f64,
    /// Upper bound on `lambda1` and `lambda2`; `None` lets them grow as printed.
    pub lambda_max: Option<f64>,
    /// Initial disturbance estimate on the velocity rows, m/s^2 (for settling tests).
    pub dhat0: f64,
    /// ESO bandwidth `w0`, rad/s.
    pub eso_w0: f64,
    /// Kalman observer: standard deviation of the position estimate's noise, m.
    pub kf_pos_sd: f64,
    /// Kalman observer: standard deviation of the velocity estimate's noise, m/s.
    pub kf_vel_sd: f64,
    /// Kalman observer: intensity of the white noise driving the disturbance's rate,
    /// (m/s^3)^2 / (1/s) = m^2/s^5: larger follows faster disturbances, passes more noise.
    pub kf_jerk_psd: f64,
    /// Kalman observer: age of the estimate when it arrives (the estimator's own latency), s.
    pub kf_delay: f64,
    /// Kalman observer: time constant of the vehicle's response to an acceleration setpoint
    /// (attitude and motor dynamics, first order), s; 0 = instantaneous.
    pub kf_act_lag: f64,
    /// Kalman observer: dead time between sending a setpoint and the vehicle starting to fly
    /// it horizontally (link, the autopilot's attitude and rate loops), s. The filter sees it
    /// as it sees `kf_delay`, and the law previews the reference by it: a command acts this
    /// long after it is computed. Horizontal axes (x, y) only; the vertical axis has
    /// `kf_act_delay_z`.
    pub kf_act_delay: f64,
    /// Kalman observer: the same dead time on the vertical axis, s. Thrust needs no tilt to
    /// build up first, so it is usually shorter: PX4 SIH's vertical response has none
    /// (0.06 s lag alone) where its horizontal one waits 0.12 s.
    pub kf_act_delay_z: f64,
    /// Kalman observer: lead the command by `kf_act_lag` times the rate of its smooth parts
    /// (reference acceleration, disturbance cancellation), so a lagging vehicle flies it on time.
    pub kf_lead: bool,
    /// Kalman observer: largest rate of change of the disturbance estimate the law uses,
    /// m/s^3; 0 = unlimited. Bounds what a long loop delay can make of the cancellation.
    pub kf_slew: f64,
    /// Kalman observer: standard deviation of a slowly wandering error of the velocity
    /// estimate (first-order Gauss-Markov, as an EKF's output wanders), m/s; 0 = white only.
    /// The filter then tells it from the disturbance with the position measurement.
    pub kf_vb_sd: f64,
    /// Kalman observer: correlation time of that velocity error, s.
    pub kf_vb_tau: f64,
    /// Kalman observer: adapt the noise model to the estimate's measured inconsistency
    /// (its position against its integrated velocity): from the `kf_*` values on a
    /// consistent estimate to the `kn_*` values on an inconsistent one.
    pub kf_adapt: bool,
    /// Noisy-estimate model: `kf_jerk_psd` for an inconsistent estimate, m^2/s^5.
    pub kn_jerk_psd: f64,
    /// Noisy-estimate model: `kf_pos_sd`, m.
    pub kn_pos_sd: f64,
    /// Noisy-estimate model: `kf_vel_sd`, m/s.
    pub kn_vel_sd: f64,
    /// Noisy-estimate model: `kf_vb_sd`, m/s.
    pub kn_vb_sd: f64,
    /// Noisy-estimate model: `kf_vb_tau`, s.
    pub kn_vb_tau: f64,
}

/// Critic gains (spec "Critic-only ADP").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CriticGains {
    /// Which learning law runs.
    pub learner: LearnerKind,
    /// Which basis the critic uses.
    pub basis: BasisKind,
    /// Diagonal of the state weight `Q`.
    pub q: Vec6,
    /// Diagonal of the input weight `R`.
    pub r: Vec3,
    /// Base learning rate `Y0`.
    pub y0: f64,
    /// Width `delta` of the variable learning rate.
    pub delta: f64,
    /// Forgetting rate `c` of the `M`, `N` filters (eq. 29), 1/s.
    pub c: f64,
    /// Width `q` of the Gaussian basis (eq. 50).
    pub gauss_width: f64,
    /// The Gaussian centres span `[-gauss_span, gauss_span]` on the cube diagonal.
    pub gauss_span: f64,
    /// Start from the Riccati solution of the nominal `pd` error system instead of `W = 0`
    /// (quadratic basis only; not in the paper).
    pub warm_start: bool,
    /// ADP2 actor rate `Ya`.
    pub adp2_ya: f64,
    /// ADP2 critic rate `Yc`.
    pub adp2_yc: f64,
    /// Largest allowed `|W|` entry; the update is clipped to it (a last-resort bound).
    pub w_max: f64,
}

/// Gains of the PX4-style PID cascade (`MPC_*` defaults).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PidGains {
    /// Position P gain per axis, 1/s (MPC_XY_P, MPC_Z_P).
    pub kp_pos: Vec3,
    /// Velocity P gain per axis, 1/s (MPC_XY_VEL_P_ACC, MPC_Z_VEL_P_ACC).
    pub kp_vel: Vec3,
    /// Velocity I gain per axis, 1/s^2 (MPC_XY_VEL_I_ACC, MPC_Z_VEL_I_ACC).
    pub ki_vel: Vec3,
    /// Velocity D gain per axis (MPC_XY_VEL_D_ACC, MPC_Z_VEL_D_ACC).
    pub kd_vel: Vec3,
    /// Bound on each integrator state, m/s^2.
    pub int_max: f64,
    /// Cut-off of the first-order filter on the derivative term, Hz; 0 = unfiltered.
    pub d_cutoff_hz: f64,
}

/// Output limits, applied to the kinematic acceleration (gravity excluded).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Whether limits apply at all (off in the paper preset).
    pub enabled: bool,
    /// Largest horizontal acceleration, m/s^2.
    pub a_h_max: f64,
    /// Largest upward acceleration, m/s^2.
    pub a_up_max: f64,
    /// Largest downward acceleration, m/s^2 (must stay below gravity).
    pub a_down_max: f64,
    /// Largest tilt of the thrust vector, rad: `|a_h| <= (g + a_up) tan(tilt_max)`.
    pub tilt_max: f64,
    /// Largest change of the command per second, m/s^3; 0 disables the rate limit.
    pub jerk_max: f64,
}

/// Which way axis 2 points.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VerticalAxis {
    /// Axis 2 points up (the paper's simulation frame).
    ZUp,
    /// Axis 2 points down (MAVLink local NED).
    ZDown,
}

/// The known part of the plant: `v' = f0_v + u + Delta`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantModel {
    /// Direction of axis 2.
    pub vertical: VerticalAxis,
    /// Gravity in the known drift, m/s^2: 9.8 in the paper scenario (`f0_v = -g e3`), 0 in
    /// flight where the autopilot compensates gravity.
    pub gravity_in_drift: f64,
    /// Gravity used by the tilt limit, m/s^2.
    pub gravity: f64,
    /// Known linear drag `Pi` per axis (`f0_v` gains `-Pi v`); 0 treats drag as unknown.
    pub known_drag: Vec3,
}

impl PlantModel {
    /// The flight frame: local NED, gravity compensated by the autopilot (none in the known
    /// drift), drag unknown. Not a parameter; the flight preset's gains are the parameter
    /// table's defaults (`crate::params`, which this core does not depend on).
    pub fn flight() -> Self {
        PlantModel {
            vertical: VerticalAxis::ZDown,
            gravity_in_drift: 0.0,
            gravity: 9.80665,
            known_drag: Vec3::zeros(),
        }
    }
}

/// Everything the controller needs, validated by [`ControllerConfig::validate`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerConfig {
    /// Which law runs.
    pub law: LawKind,
    /// Feedforward structure and gains.
    pub feedforward: FeedforwardGains,
    /// Observer gains.
    pub observer: ObserverGains,
    /// Critic gains.
    pub critic: CriticGains,
    /// PID cascade gains.
    pub pid: PidGains,
    /// Output limits.
    pub limits: Limits,
    /// The autopilot's shaping of the command (not a parameter: read from the autopilot at
    /// connect, [`super::autopilot::actuation`]; ideal until then).
    pub actuation: super::actuation::Actuation,
    /// Known plant.
    pub model: PlantModel,
    /// Largest accepted step, s; larger `dt` is an error (the caller clamps).
    pub dt_max: f64,
}

/// A configuration value outside its valid range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field} = {value} is invalid: {reason}")]
pub struct ConfigError {
    /// Which field, as a dotted path such as `observer.beta`.
    pub field: &'static str,
    /// The offending value.
    pub value: f64,
    /// Why it is rejected.
    pub reason: &'static str,
}

impl ControllerConfig {
    /// Every value of the paper's Case 1 and Case 2 (spec "paper" preset): `literal`
    /// feedforward, Gaussian basis, `c = 1`, exact sign, unbounded gains, no output limits,
    /// z-up with gravity in the known drift.
    pub fn paper() -> Self {
        Self {
            law: LawKind::Adp,
            feedforward: FeedforwardGains {
                structure: Feedforward::Literal,
                kp: Vec3::repeat(1.0),
                kv: Vec3::repeat(1.0),
            },
            observer: ObserverGains {
                kind: ObserverKind::Afxdo,
                alpha: 2.0,
                beta: 5.0 / 11.0,
                k1: 10.0,
                k2: 10.0,
                l1: 0.01,
                l2: 0.01,
                mu1: 0.001,
                mu2: 0.001,
                r: 1.0,
                eps: 0.0,
                lambda_max: None,
                dhat0: 0.0,
                eso_w0: 8.0,
                kf_pos_sd: 0.02,
                kf_vel_sd: 0.05,
                kf_jerk_psd: 30.0,
                kf_delay: 0.0,
                kf_act_lag: 0.1,
                kf_act_delay: 0.0,
                kf_act_delay_z: 0.0,
                kf_lead: true,
                kf_slew: 8.0,
                kf_vb_sd: 0.05,
                kf_vb_tau: 1.0,
                kf_adapt: true,
                kn_jerk_psd: 0.1,
                kn_pos_sd: 0.05,
                kn_vel_sd: 0.1,
                kn_vb_sd: 0.2,
                kn_vb_tau: 20.0,
            },
            critic: CriticGains {
                learner: LearnerKind::Vlr,
                basis: BasisKind::Gaussian,
                q: Vec6::repeat(1.0),
                r: Vec3::repeat(1.0),
                y0: 100.0,
                delta: 2.1,
                c: 1.0,
                gauss_width: 5.0,
                gauss_span: 5.0,
                warm_start: false,
                adp2_ya: 100.0,
                adp2_yc: 10.0,
                w_max: 1e6,
            },
            pid: PidGains::px4(),
            limits: Limits {
                enabled: false,
                ..Limits::flight()
            },
            actuation: super::actuation::Actuation::ideal(),
            model: PlantModel {
                vertical: VerticalAxis::ZUp,
                gravity_in_drift: 9.8,
                gravity: 9.8,
                known_drag: Vec3::zeros(),
            },
            dt_max: 0.5,
        }
    }

    /// Selects the law, observer and learner of a named scheme.
    pub fn with_scheme(mut self, scheme: Scheme) -> Self {
        let (law, observer, learner) = scheme.parts();
        self.law = law;
        self.observer.kind = observer;
        self.critic.learner = learner;
        self
    }

    /// The named scheme this configuration corresponds to, if any.
    pub fn scheme(&self) -> Option<Scheme> {
        Scheme::ALL.into_iter().find(|s| {
            let (law, obs, lrn) = s.parts();
            law == self.law
                && (law == LawKind::Pid
                    || (obs == self.observer.kind && lrn == self.critic.learner))
        })
    }

    /// Checks every value; the controller refuses a configuration that fails.
    pub fn validate(&self) -> Result<(), ConfigError> {
        fn check(
            field: &'static str,
            value: f64,
            ok: bool,
            reason: &'static str,
        ) -> Result<(), ConfigError> {
            if value.is_finite() && ok {
                Ok(())
            } else {
                Err(ConfigError {
                    field,
                    value,
                    reason,
                })
            }
        }
        fn each3(
            field: &'static str,
            v: &Vec3,
            min: f64,
            reason: &'static str,
        ) -> Result<(), ConfigError> {
            v.iter()
                .try_for_each(|&x| check(field, x, x >= min, reason))
        }
        let o = &self.observer;
        let c = &self.critic;
        let l = &self.limits;
        each3("feedforward.kp", &self.feedforward.kp, 0.0, "must be >= 0")?;
        each3("feedforward.kv", &self.feedforward.kv, 0.0, "must be >= 0")?;
        if self.feedforward.structure == Feedforward::Pd {
            // A zero gain leaves the nominal error system marginally stable (no Riccati warm
            // start, no convergence); insist on strictly positive gains.
            each3(
                "feedforward.kp",
                &self.feedforward.kp,
                f64::MIN_POSITIVE,
                "must be > 0 for pd",
            )?;
            each3(
                "feedforward.kv",
                &self.feedforward.kv,
                f64::MIN_POSITIVE,
                "must be > 0 for pd",
            )?;
        }
        check("observer.alpha", o.alpha, o.alpha > 1.0, "must be > 1")?;
        check(
            "observer.beta",
            o.beta,
            o.beta > 0.0 && o.beta < 0.5,
            "must be in (0, 1/2): the gain laws use |e~|^(1 - 2 beta)",
        )?;
        for (f, v) in [
            ("observer.k1", o.k1),
            ("observer.k2", o.k2),
            ("observer.l1", o.l1),
            ("observer.l2", o.l2),
            ("observer.mu1", o.mu1),
            ("observer.mu2", o.mu2),
            ("observer.eps", o.eps),
        ] {
            check(f, v, v >= 0.0, "must be >= 0")?;
        }
        check("observer.r", o.r, o.r > 0.0, "must be > 0")?;
        if let Some(m) = o.lambda_max {
            check("observer.lambda_max", m, m >= 0.0, "must be >= 0")?;
        }
        check("observer.dhat0", o.dhat0, true, "must be finite")?;
        check("observer.eso_w0", o.eso_w0, o.eso_w0 > 0.0, "must be > 0")?;
        check(
            "observer.kf_pos_sd",
            o.kf_pos_sd,
            o.kf_pos_sd > 0.0,
            "must be > 0",
        )?;
        check(
            "observer.kf_vel_sd",
            o.kf_vel_sd,
            o.kf_vel_sd > 0.0,
            "must be > 0",
        )?;
        check(
            "observer.kf_jerk_psd",
            o.kf_jerk_psd,
            o.kf_jerk_psd > 0.0,
            "must be > 0",
        )?;
        check(
            "observer.kf_delay",
            o.kf_delay,
            (0.0..=0.5).contains(&o.kf_delay),
            "must be in [0, 0.5] s",
        )?;
        check(
            "observer.kf_act_delay",
            o.kf_act_delay,
            (0.0..=0.5).contains(&o.kf_act_delay),
            "must be in [0, 0.5] s",
        )?;
        check(
            "observer.kf_act_delay_z",
            o.kf_act_delay_z,
            (0.0..=0.5).contains(&o.kf_act_delay_z),
            "must be in [0, 0.5] s",
        )?;
        check(
            "observer.kf_act_lag",
            o.kf_act_lag,
            (0.0..=2.0).contains(&o.kf_act_lag),
            "must be in [0, 2] s",
        )?;
        check(
            "observer.kf_slew",
            o.kf_slew,
            o.kf_slew >= 0.0,
            "must be >= 0 (0 = unlimited)",
        )?;
        check(
            "observer.kf_vb_sd",
            o.kf_vb_sd,
            o.kf_vb_sd >= 0.0,
            "must be >= 0 (0 = off)",
        )?;
        check(
            "observer.kf_vb_tau",
            o.kf_vb_tau,
            o.kf_vb_tau > 0.0,
            "must be > 0",
        )?;
        for (name, value, ok, why) in [
            (
                "observer.kn_jerk_psd",
                o.kn_jerk_psd,
                o.kn_jerk_psd > 0.0,
                "must be > 0",
            ),
            (
                "observer.kn_pos_sd",
                o.kn_pos_sd,
                o.kn_pos_sd > 0.0,
                "must be > 0",
            ),
            (
                "observer.kn_vel_sd",
                o.kn_vel_sd,
                o.kn_vel_sd > 0.0,
                "must be > 0",
            ),
            (
                "observer.kn_vb_sd",
                o.kn_vb_sd,
                o.kn_vb_sd >= 0.0,
                "must be >= 0",
            ),
            (
                "observer.kn_vb_tau",
                o.kn_vb_tau,
                o.kn_vb_tau > 0.0,
                "must be > 0",
            ),
        ] {
            check(name, value, ok, why)?;
        }
        c.q.iter()
            .try_for_each(|&x| check("critic.q", x, x > 0.0, "must be > 0"))?;
        each3("critic.r", &c.r, f64::MIN_POSITIVE, "must be > 0")?;
        check("critic.y0", c.y0, c.y0 >= 0.0, "must be >= 0")?;
        check("critic.delta", c.delta, c.delta > 0.0, "must be > 0")?;
        check("critic.c", c.c, c.c > 0.0, "must be > 0")?;
        check(
            "critic.gauss_width",
            c.gauss_width,
            c.gauss_width > 0.0,
            "must be > 0",
        )?;
        check(
            "critic.gauss_span",
            c.gauss_span,
            c.gauss_span >= 0.0,
            "must be >= 0",
        )?;
        check(
            "critic.adp2_ya",
            c.adp2_ya,
            c.adp2_ya >= 0.0,
            "must be >= 0",
        )?;
        check(
            "critic.adp2_yc",
            c.adp2_yc,
            c.adp2_yc >= 0.0,
            "must be >= 0",
        )?;
        check("critic.w_max", c.w_max, c.w_max > 0.0, "must be > 0")?;
        each3("pid.kp_pos", &self.pid.kp_pos, 0.0, "must be >= 0")?;
        each3("pid.kp_vel", &self.pid.kp_vel, 0.0, "must be >= 0")?;
        each3("pid.ki_vel", &self.pid.ki_vel, 0.0, "must be >= 0")?;
        each3("pid.kd_vel", &self.pid.kd_vel, 0.0, "must be >= 0")?;
        check(
            "pid.int_max",
            self.pid.int_max,
            self.pid.int_max >= 0.0,
            "must be >= 0",
        )?;
        check(
            "pid.d_cutoff_hz",
            self.pid.d_cutoff_hz,
            self.pid.d_cutoff_hz >= 0.0,
            "must be >= 0",
        )?;
        check("limits.a_h_max", l.a_h_max, l.a_h_max > 0.0, "must be > 0")?;
        check(
            "limits.a_up_max",
            l.a_up_max,
            l.a_up_max > 0.0,
            "must be > 0",
        )?;
        check(
            "limits.a_down_max",
            l.a_down_max,
            l.a_down_max > 0.0 && l.a_down_max < self.model.gravity,
            "must be in (0, gravity): the thrust cannot pull down",
        )?;
        check(
            "limits.tilt_max",
            l.tilt_max,
            l.tilt_max > 0.0 && l.tilt_max < std::f64::consts::FRAC_PI_2,
            "must be in (0, pi/2) rad",
        )?;
        check(
            "limits.jerk_max",
            l.jerk_max,
            l.jerk_max >= 0.0,
            "must be >= 0 (0 = off)",
        )?;
        for (field, j) in [
            ("actuation.jerk_h", self.actuation.jerk_h),
            ("actuation.jerk_v", self.actuation.jerk_v),
        ] {
            if j.is_nan() || j <= 0.0 {
                return Err(ConfigError {
                    field,
                    value: j,
                    reason: "must be > 0 (infinite = no shaping)",
                });
            }
        }
        check(
            "model.gravity",
            self.model.gravity,
            self.model.gravity > 0.0,
            "must be > 0",
        )?;
        check(
            "model.gravity_in_drift",
            self.model.gravity_in_drift,
            true,
            "must be finite",
        )?;
        each3(
            "model.known_drag",
            &self.model.known_drag,
            0.0,
            "must be >= 0",
        )?;
        check(
            "dt_max",
            self.dt_max,
            self.dt_max > 0.0 && self.dt_max <= 1.0,
            "must be in (0, 1] s",
        )?;
        Ok(())
    }
}

impl PidGains {
    /// PX4's default multicopter position-controller gains.
    pub fn px4() -> Self {
        Self {
            kp_pos: Vec3::new(0.95, 0.95, 1.0),
            kp_vel: Vec3::new(1.8, 1.8, 4.0),
            ki_vel: Vec3::new(0.4, 0.4, 2.0),
            kd_vel: Vec3::new(0.2, 0.2, 0.0),
            int_max: 5.0,
            d_cutoff_hz: 0.0,
        }
    }
}

impl Limits {
    /// Flight defaults. PX4 limits its position controller's output only by the tilt
    /// (MPC_TILTMAX_AIR, 45 deg); the horizontal cap sits just below that (9.8 m/s^2 at
    /// 45 deg in hover) so a disturbance plus drag plus the trajectory's own acceleration
    /// (about 7 m/s^2 on the paper trajectory with SIH's drag) is not clipped.
    pub fn flight() -> Self {
        Self {
            enabled: true,
            a_h_max: 8.0,
            a_up_max: 4.0,
            a_down_max: 4.0,
            tilt_max: 45f64.to_radians(),
            jerk_max: 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_valid() {
        ControllerConfig::paper().validate().expect("paper preset");
        crate::params::Settings::flight()
            .controller
            .validate()
            .expect("flight preset");
    }

    #[test]
    fn scheme_round_trips() {
        for s in Scheme::ALL {
            assert_eq!(Scheme::from_name(s.name()), Some(s));
            let cfg = crate::params::Settings::flight().controller.with_scheme(s);
            let back = cfg.scheme().expect("named");
            // AfxdoAdp and Adpvlr are the same combination.
            assert_eq!(back.parts(), s.parts());
        }
    }

    #[test]
    fn rejects_out_of_range() {
        let mut cfg = ControllerConfig::paper();
        cfg.observer.beta = 1.5;
        let err = cfg.validate().expect_err("beta out of range");
        assert_eq!(err.field, "observer.beta");
        let mut cfg = crate::params::Settings::flight().controller;
        cfg.limits.a_down_max = 20.0;
        assert_eq!(cfg.validate().expect_err("down").field, "limits.a_down_max");
        let mut cfg = crate::params::Settings::flight().controller;
        cfg.critic.y0 = f64::NAN;
        assert_eq!(cfg.validate().expect_err("nan").field, "critic.y0");
    }
}
