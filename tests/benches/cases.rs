//! The benchmark cases shared by the criterion benches (`control.rs`) and the
//! instruction-count driver (`instructions.rs`): one list, so that wall time and callgrind
//! instruction counts always measure the same controllers on the same inputs.

// Each bench crate includes this module and uses a different part of it.
#![allow(dead_code)]

use fxtrack::control::Controller;
use fxtrack::control::config::{BasisKind, ControllerConfig, Scheme};
use fxtrack::control::types::{Engagement, Reference, StateEstimate, StepInput, Vec3, Vec6};
use fxtrack::params::Settings;
use fxtrack::sim::SimSpec;
use nalgebra::SVector;

/// Step of the step benches, s: the 50 Hz estimate rate fxtrack asks a vehicle for.
pub const DT: f64 = 0.02;

/// Length of the input ring the step benches cycle through.
pub const RING: usize = 1024;

/// `(label, scheme, basis)` of every control-step case: the flight default (the Kalman
/// observer with the per-axis quadratic critic), AFXDO with it, each observer (AFXDO, FIDO, ESO) with the 21-term and the
/// Gaussian basis, the other learners, AFXDO without learning, and the PID cascade
/// (which has no basis; the label carries none).
pub const STEP_CASES: [(&str, Scheme, BasisKind); 14] = [
    (
        "kf-adp/quadratic-axis",
        Scheme::KfAdp,
        BasisKind::QuadraticAxis,
    ),
    (
        "afxdo-adp/quadratic-axis",
        Scheme::AfxdoAdp,
        BasisKind::QuadraticAxis,
    ),
    (
        "afxdo-adp/quadratic",
        Scheme::AfxdoAdp,
        BasisKind::Quadratic,
    ),
    ("afxdo-adp/gaussian", Scheme::AfxdoAdp, BasisKind::Gaussian),
    ("fido-adp/quadratic", Scheme::FidoAdp, BasisKind::Quadratic),
    ("fido-adp/gaussian", Scheme::FidoAdp, BasisKind::Gaussian),
    ("eso-adp/quadratic", Scheme::EsoAdp, BasisKind::Quadratic),
    ("eso-adp/gaussian", Scheme::EsoAdp, BasisKind::Gaussian),
    ("adpfrl/quadratic", Scheme::Adpfrl, BasisKind::Quadratic),
    ("adpfrl/gaussian", Scheme::Adpfrl, BasisKind::Gaussian),
    ("adp2/quadratic", Scheme::Adp2, BasisKind::Quadratic),
    ("adp2/gaussian", Scheme::Adp2, BasisKind::Gaussian),
    ("afxdo-nolearn", Scheme::AfxdoNolearn, BasisKind::Quadratic),
    ("pid", Scheme::Pid, BasisKind::Quadratic),
];

/// The bases of the learning-update cases, with their labels.
pub const BASES: [(&str, BasisKind); 3] = [
    ("quadratic-axis", BasisKind::QuadraticAxis),
    ("quadratic", BasisKind::Quadratic),
    ("gaussian", BasisKind::Gaussian),
];

/// `(label, preset)` of the simulation cases: `paper` is the paper's scenario with every
/// value of the paper (Gaussian basis), `flight` the same scenario with the flight settings
/// (local NED, per-axis quadratic basis), as `fxtrack sim --preset paper|flight`.
pub const SIM_PRESETS: [&str; 2] = ["paper", "flight"];

/// The flight configuration `fxtrack fly` and `fxtrack sim` start from.
pub fn flight_config() -> ControllerConfig {
    Settings::flight().controller
}

/// The flight configuration of a step case.
pub fn step_config(scheme: Scheme, basis: BasisKind) -> ControllerConfig {
    let mut cfg = flight_config().with_scheme(scheme);
    cfg.critic.basis = basis;
    cfg
}

/// A fresh controller for a step case.
pub fn controller(scheme: Scheme, basis: BasisKind) -> Controller {
    Controller::new(step_config(scheme, basis)).expect("the flight presets are valid")
}

/// Looks a step case up by label.
pub fn step_case(label: &str) -> Option<(Scheme, BasisKind)> {
    STEP_CASES
        .iter()
        .find(|(l, _, _)| *l == label)
        .map(|&(_, s, b)| (s, b))
}

/// A deterministic ring of engaged step inputs at [`DT`]: the vehicle circles 1 m around
/// the held reference, so every part of the law (observer branches, critic update) works
/// on errors of flight size.
pub fn inputs(n: usize) -> Vec<StepInput> {
    (0..n)
        .map(|k| {
            let t = k as f64 * DT;
            StepInput {
                state: StateEstimate {
                    p: Vec3::new(t.sin(), t.cos(), -1.0),
                    v: Vec3::new(t.cos(), -t.sin(), 0.1),
                },
                reference: Reference::hold(Vec3::zeros()),
                dt: DT,
                engagement: Engagement::Engaged,
            }
        })
        .collect()
}

/// The tracking error the learning-update cases feed the learner at step `k`.
pub fn learner_error(k: usize) -> Vec6 {
    let t = k as f64 * DT;
    Vec6::new(t.sin(), t.cos(), 0.3, -0.2 * t.sin(), 0.1, 0.05)
}

/// A deterministic ring of regressors `Phi` and targets `psi` for the critic-law cases
/// (precomputed, so that the law is timed without the trigonometry that builds them).
pub fn regressors<const P: usize>(n: usize) -> Vec<(SVector<f64, P>, f64)> {
    (0..n)
        .map(|k| {
            let phi = SVector::<f64, P>::from_fn(|i, _| (k as f64 * DT + i as f64).sin());
            (phi, learner_error(k).norm_squared())
        })
        .collect()
}

/// The simulation of a preset (`paper` or `flight`), `duration` s long at dt = 1 ms.
pub fn sim_spec(preset: &str, duration: f64) -> Option<SimSpec> {
    let mut spec = match preset {
        "paper" => SimSpec::paper(),
        "flight" => SimSpec::flight(flight_config()),
        _ => return None,
    };
    spec.duration = duration;
    Some(spec)
}
