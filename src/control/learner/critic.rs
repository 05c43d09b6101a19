//! The paper's critic weight law (eq. 29-30): filtered regressors `M`, `N` and
//! `W' = -Y (M W + N)` with a variable (`Y = Y0 exp(-|e|^2/delta^2)`, VLR) or fixed
//! (`Y = Y0`, FRL [50]) learning rate.
//!
//! Discretisation (the law is stiff: `Y lambda_max(M)` can be large):
//! - the filters are integrated exactly for a regressor held over the step:
//!   `M+ = exp(-c dt) M + (1 - exp(-c dt)) / c Phi Phi'` (likewise `N`);
//! - the weights take an implicit (backward) Euler step,
//!   `W+ = (I + dt Y M+)^-1 (W - dt Y N+)`, solved by Cholesky (`I + dt Y M` is symmetric
//!   positive definite). It is unconditionally stable and has the continuous law's fixed
//!   point `W = -M^-1 N`, so it stays accurate at 30-250 Hz where explicit Euler diverges.

use nalgebra::{SMatrix, SVector};

use super::{LearnError, LearningLaw};
use crate::control::config::{CriticGains, LearnerKind};

/// Weights and filters of the critic.
#[derive(Debug, Clone)]
pub struct FilteredCritic<const P: usize> {
    w: SVector<f64, P>,
    m: SMatrix<f64, P, P>,
    n: SVector<f64, P>,
}

impl<const P: usize> FilteredCritic<P> {
    /// Starts at weights `w0` with `M(0) = 0`, `N(0) = 0`.
    pub fn new(w0: SVector<f64, P>) -> Self {
        Self {
            w: w0,
            m: SMatrix::zeros(),
            n: SVector::zeros(),
        }
    }

    /// Largest absolute entries of `M` and `N`.
    pub fn filter_magnitudes(&self) -> (f64, f64) {
        (self.m.amax(), self.n.amax())
    }
}

impl<const P: usize> LearningLaw<P> for FilteredCritic<P> {
    fn policy_weights(&self) -> &SVector<f64, P> {
        &self.w
    }

    fn critic_weights(&self) -> &SVector<f64, P> {
        &self.w
    }

    fn learn(
        &mut self,
        phi: &SVector<f64, P>,
        psi: f64,
        e2: f64,
        dt: f64,
        g: &CriticGains,
    ) -> Result<(), LearnError> {
        let decay = (-g.c * dt).exp();
        let input = (1.0 - decay) / g.c;
        // M is kept exactly symmetric: the outer product is symmetric entry by entry.
        self.m = self.m * decay + (phi * phi.transpose()) * input;
        self.n = self.n * decay + phi * (psi * input);
        let rate = match g.learner {
            LearnerKind::Vlr => g.y0 * (-e2 / (g.delta * g.delta)).exp(),
            _ => g.y0,
        };
        let h = dt * rate;
        let mut system = self.m * h;
        for i in 0..P {
            system[(i, i)] += 1.0;
        }
        let rhs = self.w - self.n * h;
        let chol = system.cholesky().ok_or(LearnError::Singular)?;
        self.w = chol.solve(&rhs).map(|w| w.clamp(-g.w_max, g.w_max));
        Ok(())
    }
}
