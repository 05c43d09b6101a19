//! The actor-critic baseline ADP2 ([35], spec "Baselines"): the critic `W_c` follows a
//! normalised gradient on the Bellman residual `b = W_c' Phi + Psi`,
//! `W_c' = -Yc Phi b / (1 + Phi'Phi)^2`, and the actor `W_a`, which drives the policy,
//! tracks it: `W_a' = -Ya (W_a - W_c)`.
//!
//! Both laws take implicit Euler steps (the critic's is a rank-one system solved with
//! Sherman-Morrison), so `Ya dt > 2` at low control rates does not diverge.

use nalgebra::SVector;

use super::{LearnError, LearningLaw};
use crate::control::config::CriticGains;

/// Critic and actor weights.
#[derive(Debug, Clone)]
pub struct ActorCritic<const P: usize> {
    critic: SVector<f64, P>,
    actor: SVector<f64, P>,
}

impl<const P: usize> ActorCritic<P> {
    /// Both networks start at `w0`.
    pub fn new(w0: SVector<f64, P>) -> Self {
        Self {
            critic: w0,
            actor: w0,
        }
    }
}

/// A proposed actor-critic update.
#[derive(Debug, Clone, Copy)]
pub struct ActorCriticUpdate<const P: usize> {
    critic: SVector<f64, P>,
    actor: SVector<f64, P>,
}

impl<const P: usize> LearningLaw<P> for ActorCritic<P> {
    type Update = ActorCriticUpdate<P>;

    fn policy_weights(&self) -> &SVector<f64, P> {
        &self.actor
    }

    fn critic_weights(&self) -> &SVector<f64, P> {
        &self.critic
    }

    fn updated_weights(update: &Self::Update) -> (&SVector<f64, P>, &SVector<f64, P>) {
        (&update.actor, &update.critic)
    }

    fn propose(
        &self,
        phi: &SVector<f64, P>,
        psi: f64,
        _e2: f64,
        dt: f64,
        g: &CriticGains,
    ) -> Result<Self::Update, LearnError> {
        let pp = phi.norm_squared();
        let s = dt * g.adp2_yc / ((1.0 + pp) * (1.0 + pp));
        // (I + s Phi Phi') Wc+ = Wc - s Phi Psi
        let rhs = self.critic - phi * (s * psi);
        let critic =
            (rhs - phi * (s * phi.dot(&rhs) / (1.0 + s * pp))).map(|w| w.clamp(-g.w_max, g.w_max));
        let ya = dt * g.adp2_ya;
        let actor = (self.actor + critic * ya) / (1.0 + ya);
        Ok(ActorCriticUpdate { critic, actor })
    }

    fn commit(&mut self, u: &Self::Update) {
        self.critic = u.critic;
        self.actor = u.actor;
    }
}
