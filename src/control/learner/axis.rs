//! The per-axis critic: the basis [`QuadraticAxis`] learned by a weight law in three
//! independent 3-weight blocks, one per axis.
//!
//! With diagonal `Q`, `R` and the same nominal error model on every axis, the error system
//! and its cost separate into three 2-state problems, and the law of each block is the law
//! of the full critic restricted to its axis:
//! - regressor `Phi_a = grad phi_a(e) [e_pa'; e_va']_model` (3);
//! - target `Psi_a = q_pa e_pa^2 + q_va e_va^2 + r_a v_qa^2`, the axis's own share of
//!   `Psi = e'Qe + v_q'R v_q` (with the total `Psi` in every block, each block's fixed point
//!   would carry the other axes' cost and miss the Riccati solution);
//! - filters `M_a` (3x3), `N_a` (3) and the semi-implicit update of the full law
//!   (`W_a+ = (I + dt Y M_a)^-1 (W_a - dt Y N_a)`), with the VLR rate on the full `|e|^2`.
//!
//! The cross-axis blocks of the 21-term critic's `M` are what this drops: they are exactly
//! zero when only one axis is excited, and the two critics then step identically.

use super::{ActorCritic, FilteredCritic, LearnError, LearnStep, LearningLaw, StepRates};
use crate::control::basis::QuadraticAxis;
use crate::control::basis::quadratic_axis::{AXES, AxisWeights, TERMS_PER_AXIS};
use crate::control::config::{ControllerConfig, CriticGains, Feedforward};
use crate::control::types::{Engagement, MAX_BASIS, Vec3, Vec6, Weights};

/// A law that the three blocks run, with the factors its step shares between blocks (the
/// learning rate and filter decay) computed once per step instead of once per axis.
pub trait AxisLaw: LearningLaw<TERMS_PER_AXIS> {
    /// The shared factors of a step.
    type Rates: Copy;
    /// The shared factors at error norm squared `e2` over `dt`.
    fn rates(e2: f64, dt: f64, g: &CriticGains) -> Self::Rates;
    /// [`LearningLaw::propose`] with the shared factors.
    fn propose_at(
        &self,
        phi: &AxisWeights,
        psi: f64,
        rates: &Self::Rates,
        g: &CriticGains,
    ) -> Result<Self::Update, LearnError>;
}

impl AxisLaw for FilteredCritic<TERMS_PER_AXIS> {
    type Rates = StepRates;

    fn rates(e2: f64, dt: f64, g: &CriticGains) -> StepRates {
        StepRates::new(e2, dt, g)
    }

    fn propose_at(
        &self,
        phi: &AxisWeights,
        psi: f64,
        rates: &StepRates,
        g: &CriticGains,
    ) -> Result<Self::Update, LearnError> {
        FilteredCritic::propose_at(self, phi, psi, rates, g)
    }
}

impl AxisLaw for ActorCritic<TERMS_PER_AXIS> {
    /// `(e2, dt)`: the actor-critic's factors are cheap.
    type Rates = (f64, f64);

    fn rates(e2: f64, dt: f64, _g: &CriticGains) -> (f64, f64) {
        (e2, dt)
    }

    fn propose_at(
        &self,
        phi: &AxisWeights,
        psi: f64,
        &(e2, dt): &(f64, f64),
        g: &CriticGains,
    ) -> Result<Self::Update, LearnError> {
        self.propose(phi, psi, e2, dt, g)
    }
}

/// The updates of the three axes, from [`AxisLearner::propose_into`].
pub type AxisUpdates<L> = [<L as LearningLaw<TERMS_PER_AXIS>>::Update; AXES];

/// Three per-axis laws over [`QuadraticAxis`].
#[derive(Debug, Clone)]
pub struct AxisLearner<L> {
    laws: [L; AXES],
}

/// `v_qa = -1/2 R_a^-1 dV_a/de_va`.
#[inline]
fn axis_policy(w: &AxisWeights, e: &Vec6, a: usize, r: f64) -> f64 {
    -0.5 * QuadraticAxis::gradient(w, e, a).1 / r
}

// The supertrait is repeated: with the const-generic projection in `propose_into`'s bound,
// rustc 1.95 no longer elaborates it from `AxisLaw` alone.
impl<L: AxisLaw + LearningLaw<TERMS_PER_AXIS>> AxisLearner<L> {
    /// Three laws, one per axis.
    pub fn new(laws: [L; AXES]) -> Self {
        Self { laws }
    }

    /// The law of axis `a`.
    pub fn law(&self, a: usize) -> &L {
        &self.laws[a]
    }

    /// One step at error `e` (see [`super::Learner::propose_into`]): returns the step's
    /// signals and writes the per-axis updates, wrapped by `wrap`, into `slot` (untouched
    /// while frozen and on an error).
    pub fn propose_into<S, F>(
        &self,
        e: &Vec6,
        dt: f64,
        engagement: Engagement,
        cfg: &ControllerConfig,
        slot: &mut S,
        wrap: F,
    ) -> Result<LearnStep, LearnError>
    where
        F: FnOnce(AxisUpdates<L>) -> S,
    {
        let c = &cfg.critic;
        let ff = &cfg.feedforward;
        let axis_update = |a: usize, rates: &L::Rates| {
            let (p, v) = (e[a], e[a + 3]);
            let v_q = axis_policy(self.laws[a].policy_weights(), e, a, c.r[a]);
            let (dp, dv) = match ff.structure {
                Feedforward::Pd => (v, -ff.kp[a] * p - ff.kv[a] * v + v_q),
                Feedforward::Literal => (-ff.kp[a] * p, -ff.kv[a] * v + v_q),
            };
            let phi = QuadraticAxis::regressor(e, a, dp, dv);
            let psi = c.q[a] * p * p + c.q[a + 3] * v * v + c.r[a] * v_q * v_q;
            self.laws[a].propose_at(&phi, psi, rates, c)
        };
        let updates = if engagement == Engagement::Engaged {
            let rates = L::rates(e.norm_squared(), dt, c);
            Some([
                axis_update(0, &rates)?,
                axis_update(1, &rates)?,
                axis_update(2, &rates)?,
            ])
        } else {
            None
        };
        let mut v_q = Vec3::zeros();
        let mut w = Weights {
            values: [0.0; MAX_BASIS],
            len: AXES * TERMS_PER_AXIS,
        };
        let mut value = 0.0;
        for a in 0..AXES {
            let (policy_w, critic_w) = match &updates {
                Some(u) => L::updated_weights(&u[a]),
                None => (self.laws[a].policy_weights(), self.laws[a].critic_weights()),
            };
            v_q[a] = axis_policy(policy_w, e, a, c.r[a]);
            w.values[TERMS_PER_AXIS * a..TERMS_PER_AXIS * (a + 1)]
                .copy_from_slice(critic_w.as_slice());
            value += critic_w.dot(&QuadraticAxis::sigma(e, a));
        }
        if let Some(u) = updates {
            *slot = wrap(u);
        }
        Ok(LearnStep { v_q, w, value })
    }

    /// Applies the per-axis updates from [`propose_into`](Self::propose_into).
    pub fn commit(&mut self, updates: &AxisUpdates<L>) {
        for (law, u) in self.laws.iter_mut().zip(updates) {
            law.commit(u);
        }
    }
}
