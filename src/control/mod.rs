//! The pure, deterministic control core (specified in [`spec`]): one call per control step,
//! no IO, no clock, no allocation per step.
//!
//! - [`controller`]: the [`Controller`] that composes the parts below, transactional on error.
//! - [`feedforward`]: `u_f` and the known drift.
//! - [`observer`]: AFXDO, FIDO, ESO (one file each behind [`observer::DisturbanceObserver`]),
//!   and the Kalman disturbance observer of the flight default ([`observer::KalmanObserver`]).
//! - [`basis`]: Gaussian and quadratic critic bases behind [`basis::Basis`], and the per-axis
//!   quadratic basis (the flight default).
//! - [`learner`]: the filtered critic (VLR/FRL) and the actor-critic ADP2 behind
//!   [`learner::LearningLaw`], and their per-axis blocks ([`learner::AxisLearner`]).
//! - [`pid`]: the PX4-style PID cascade baseline.
//! - [`limits`]: output limits on the kinematic acceleration.
//! - [`autopilot`]: the autopilot's own limits as plain numbers, and the hook that fits
//!   fxtrack's output limits inside them.
//! - [`riccati`]: Lyapunov and Riccati solutions of the nominal error system.
//! - [`config`], [`types`]: the typed configuration and the signals.

pub mod actuation;
pub mod autopilot;
pub mod basis;
pub mod config;
pub mod controller;
pub mod feedforward;
pub mod learner;
pub mod limits;
pub mod observer;
pub mod pid;
pub mod riccati;
pub mod types;

/// The specification of the control law: the paper's equations with every open choice fixed.
/// Code throughout `control` and `sim` cites its sections as (spec "Section").
pub mod spec {
    #![doc = include_str!("spec.md")]
}

pub use controller::{Controller, ControllerError, Reinitialised, StepError};
