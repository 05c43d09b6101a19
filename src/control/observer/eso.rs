//! The linear extended-state observer baseline ([4]), per channel:
//! `e^' = G + Delta^ + 2 w0 (e - e^)`, `Delta^' = w0^2 (e - e^)`.

use super::{DisturbanceObserver, ObserverOutput, initial_estimate};
use crate::control::config::ObserverGains;
use crate::control::types::{Engagement, Vec6};

/// ESO state.
#[derive(Debug, Clone)]
pub struct Eso {
    started: bool,
    e_hat: Vec6,
    e_tilde: Vec6,
    delta_hat: Vec6,
    known: Vec6,
}

impl Eso {
    /// A fresh observer.
    pub fn new(gains: &ObserverGains) -> Self {
        Self {
            started: false,
            e_hat: Vec6::zeros(),
            e_tilde: Vec6::zeros(),
            delta_hat: initial_estimate(gains),
            known: Vec6::zeros(),
        }
    }

    fn output(&self) -> ObserverOutput {
        ObserverOutput {
            delta_hat: self.delta_hat,
            lambda1: Vec6::zeros(),
            lambda2: Vec6::zeros(),
        }
    }
}

impl DisturbanceObserver for Eso {
    fn update(
        &mut self,
        e: &Vec6,
        dt: f64,
        engagement: Engagement,
        g: &ObserverGains,
    ) -> ObserverOutput {
        if !self.started || engagement == Engagement::Frozen {
            self.started = true;
            self.e_hat = *e;
            self.e_tilde = Vec6::zeros();
            return self.output();
        }
        let w0 = g.eso_w0;
        self.e_hat += dt * (self.known + self.delta_hat + 2.0 * w0 * self.e_tilde);
        self.e_tilde = e - self.e_hat;
        self.delta_hat += dt * w0 * w0 * self.e_tilde;
        self.output()
    }

    fn set_known_dynamics(&mut self, g: &Vec6) {
        self.known = *g;
    }
}
