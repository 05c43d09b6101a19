//! Disturbance observers (spec "Observers"): estimate the lumped unknown dynamics `Delta`
//! per error channel from the measured error and the known part of its dynamics.
//!
//! Every observer is discretised the same way, so they compare fairly: the error estimate
//! `e^` is propagated by explicit Euler with the previous step's derivative (which used the
//! command actually applied then), the new measurement gives `e~ = e - e^`, and the
//! disturbance estimate and adaptive gains are then advanced with that newest `e~`
//! (symplectic Euler: the correction never lags a step behind the measurement).

mod afxdo;
mod eso;
mod kalman;

pub use afxdo::Afxdo;
pub use eso::Eso;
pub use kalman::{
    HISTORY as KALMAN_HISTORY, KalmanCheckpoint, KalmanEstimate, KalmanObserver, actuation_delays,
    preview,
};

use super::config::{ObserverGains, ObserverKind};
use super::types::{Engagement, Vec6};

/// What an observer reports after a step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObserverOutput {
    /// Disturbance estimate per error channel (position rows should stay near 0).
    pub delta_hat: Vec6,
    /// Adaptive gain `lambda1` per channel (0 for observers without one).
    pub lambda1: Vec6,
    /// Adaptive gain `lambda2` per channel.
    pub lambda2: Vec6,
}

/// The interface every observer implements.
pub trait DisturbanceObserver {
    /// Takes the measured error `e` at this step, `dt` after the previous one.
    fn update(
        &mut self,
        e: &Vec6,
        dt: f64,
        engagement: Engagement,
        gains: &ObserverGains,
    ) -> ObserverOutput;
    /// Records the known part `G = f0 + g u_applied - [v_d; a_d]` of the error dynamics at
    /// this step, once the applied command is known; the next update propagates with it.
    fn set_known_dynamics(&mut self, g: &Vec6);
}

/// The observer selected by the configuration (static dispatch: no allocation).
// Inline on purpose (the Kalman variant holds its command ring): the controller steps it in
// place under an [`ObserverCheckpoint`], so it is never copied per step.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum Observer {
    /// No observer: `Delta^ = 0`.
    None,
    /// AFXDO or FIDO.
    Afxdo(Afxdo),
    /// Extended-state observer.
    Eso(Eso),
    /// Kalman disturbance observer. It works on the measured state, not the error, so the
    /// controller steps it through [`KalmanObserver::update`]; through this trait it only
    /// reports its current disturbance estimate.
    Kalman(KalmanObserver),
}

/// An observer's state before a step, to undo the step with [`Observer::restore`]: the
/// whole state of the small observers, and the Kalman observer's without its command ring
/// (a step writes only ring slots outside the committed window).
// Inline on purpose: a boxed variant would allocate on every step.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum ObserverCheckpoint {
    /// Of [`Observer::None`].
    None,
    /// Of [`Observer::Afxdo`].
    Afxdo(Afxdo),
    /// Of [`Observer::Eso`].
    Eso(Eso),
    /// Of [`Observer::Kalman`].
    Kalman(KalmanCheckpoint),
}

impl Observer {
    /// The state to return to if the coming step fails.
    pub fn checkpoint(&self) -> ObserverCheckpoint {
        match self {
            Observer::None => ObserverCheckpoint::None,
            Observer::Afxdo(o) => ObserverCheckpoint::Afxdo(o.clone()),
            Observer::Eso(o) => ObserverCheckpoint::Eso(o.clone()),
            Observer::Kalman(o) => ObserverCheckpoint::Kalman(o.checkpoint()),
        }
    }

    /// Returns to a checkpoint taken on this observer (one of another kind, impossible by
    /// construction, is ignored).
    pub fn restore(&mut self, checkpoint: ObserverCheckpoint) {
        match (self, checkpoint) {
            (Observer::Afxdo(o), ObserverCheckpoint::Afxdo(c)) => *o = c,
            (Observer::Eso(o), ObserverCheckpoint::Eso(c)) => *o = c,
            (Observer::Kalman(o), ObserverCheckpoint::Kalman(c)) => o.restore(&c),
            _ => {}
        }
    }

    /// A fresh observer of the configured kind.
    pub fn new(gains: &ObserverGains) -> Self {
        match gains.kind {
            ObserverKind::None => Observer::None,
            ObserverKind::Afxdo => Observer::Afxdo(Afxdo::new(false, gains)),
            ObserverKind::Fido => Observer::Afxdo(Afxdo::new(true, gains)),
            ObserverKind::Eso => Observer::Eso(Eso::new(gains)),
            ObserverKind::Kalman => Observer::Kalman(KalmanObserver::new(gains)),
        }
    }
}

impl DisturbanceObserver for Observer {
    fn update(
        &mut self,
        e: &Vec6,
        dt: f64,
        engagement: Engagement,
        gains: &ObserverGains,
    ) -> ObserverOutput {
        match self {
            Observer::None => ObserverOutput {
                delta_hat: Vec6::zeros(),
                lambda1: Vec6::zeros(),
                lambda2: Vec6::zeros(),
            },
            Observer::Afxdo(o) => o.update(e, dt, engagement, gains),
            Observer::Eso(o) => o.update(e, dt, engagement, gains),
            Observer::Kalman(o) => {
                let d = o.current(gains).d;
                ObserverOutput {
                    delta_hat: Vec6::new(0.0, 0.0, 0.0, d[0], d[1], d[2]),
                    lambda1: Vec6::zeros(),
                    lambda2: Vec6::zeros(),
                }
            }
        }
    }

    fn set_known_dynamics(&mut self, g: &Vec6) {
        match self {
            Observer::None => {}
            Observer::Afxdo(o) => o.set_known_dynamics(g),
            Observer::Eso(o) => o.set_known_dynamics(g),
            // The Kalman observer takes the kinematic input, not G: see `set_input`.
            Observer::Kalman(_) => {}
        }
    }
}

/// `sign(s)`, or `sat(s / eps)` with a boundary layer `eps > 0`. `sign(0) = 0`.
#[inline]
pub(crate) fn smooth_sign(s: f64, eps: f64) -> f64 {
    if eps > 0.0 {
        (s / eps).clamp(-1.0, 1.0)
    } else if s > 0.0 {
        1.0
    } else if s < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// The initial disturbance estimate: `dhat0` on the velocity rows, 0 on the position rows.
pub(crate) fn initial_estimate(gains: &ObserverGains) -> Vec6 {
    Vec6::new(0.0, 0.0, 0.0, gains.dhat0, gains.dhat0, gains.dhat0)
}
