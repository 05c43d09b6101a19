//! Critic learners (spec "Critic-only ADP" and the ADP2 baseline): a basis, a learning law,
//! and the policy `v_q = -1/2 R^-1 g' grad_sigma(e)' W` (eq. 26) they produce.
//!
//! A learner step evaluates the basis once, computes the regressor
//! `Phi = grad_sigma(e) e'_model` and target `Psi = e'Qe + v_q'R v_q` with the policy of the
//! current weights, lets the law update the weights, and returns the policy of the updated
//! weights (the paper's Table 3 order: update, then compute `v_q`).

mod adp2;
mod axis;
mod critic;

pub use adp2::{ActorCritic, ActorCriticUpdate};
pub use axis::AxisLearner;
pub use critic::{FilteredCritic, FilteredUpdate, StepRates};

use nalgebra::{SMatrix, SVector};

use super::basis::{Basis, Gaussian, Quadratic, QuadraticAxis};
use super::config::{BasisKind, ControllerConfig, CriticGains, Feedforward, LearnerKind};
use super::riccati;
use super::types::{Engagement, MAX_BASIS, Vec3, Vec6, Weights};

/// What a learning law reports when an update cannot be computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum LearnError {
    /// The weight update's linear system could not be factorised.
    #[error("critic update is singular")]
    Singular,
}

/// A weight-update law over `P` basis functions.
///
/// Updates are transactional: [`propose`](Self::propose) computes one without touching the
/// law, [`commit`](Self::commit) applies it. The controller commits only when the whole step
/// succeeded, without ever copying the law's state.
pub trait LearningLaw<const P: usize>: Clone + std::fmt::Debug {
    /// A computed, not yet applied update (small: no matrices).
    type Update: Copy + std::fmt::Debug;
    /// The weights that drive the policy.
    fn policy_weights(&self) -> &SVector<f64, P>;
    /// The critic's weights (the value function `V^ = W' sigma`).
    fn critic_weights(&self) -> &SVector<f64, P>;
    /// The (policy, critic) weights an update would leave.
    fn updated_weights(update: &Self::Update) -> (&SVector<f64, P>, &SVector<f64, P>);
    /// One update with regressor `phi`, target `psi`, error norm squared `e2`, over `dt`.
    fn propose(
        &self,
        phi: &SVector<f64, P>,
        psi: f64,
        e2: f64,
        dt: f64,
        gains: &CriticGains,
    ) -> Result<Self::Update, LearnError>;
    /// Applies an update computed by `propose` on this state.
    fn commit(&mut self, update: &Self::Update);
}

/// The result of a learner step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LearnStep {
    /// The optimal correction `v_q`.
    pub v_q: Vec3,
    /// Critic weights after the update.
    pub w: Weights,
    /// Critic value `V^ = W' sigma(e)`.
    pub value: f64,
}

/// A basis plus a learning law.
#[derive(Debug, Clone)]
pub struct Learner<B, L, const P: usize> {
    basis: B,
    law: L,
}

/// The nominal error model `e'_model` the regressor uses (eq. 27-28 for `literal`,
/// `A e + g v_q` for `pd`).
fn model_derivative(e: &Vec6, v_q: &Vec3, structure: Feedforward, kp: &Vec3, kv: &Vec3) -> Vec6 {
    let mut d = Vec6::zeros();
    for i in 0..3 {
        d[i] = match structure {
            Feedforward::Pd => e[i + 3],
            Feedforward::Literal => -kp[i] * e[i],
        };
        let pd_term = match structure {
            Feedforward::Pd => -kp[i] * e[i],
            Feedforward::Literal => 0.0,
        };
        d[i + 3] = pd_term - kv[i] * e[i + 3] + v_q[i];
    }
    d
}

/// `v_q = -1/2 R^-1 g' grad_sigma' W`: `g'` picks the velocity rows of `grad_sigma' W`.
fn policy<const P: usize>(grad: &SMatrix<f64, P, 6>, w: &SVector<f64, P>, r: &Vec3) -> Vec3 {
    let gw = grad.tr_mul(w);
    Vec3::new(
        -0.5 * gw[3] / r[0],
        -0.5 * gw[4] / r[1],
        -0.5 * gw[5] / r[2],
    )
}

fn weights_of<const P: usize>(w: &SVector<f64, P>) -> Weights {
    let mut out = Weights {
        values: [0.0; MAX_BASIS],
        len: P.min(MAX_BASIS),
    };
    out.values[..out.len].copy_from_slice(&w.as_slice()[..out.len]);
    out
}

impl<B: Basis<P>, L: LearningLaw<P>, const P: usize> Learner<B, L, P> {
    /// One learner step at error `e`: returns the step's signals and writes the update to
    /// commit, wrapped by `wrap`, straight into `slot` (untouched while frozen, and on an
    /// error): the controller keeps one slot and the update is not moved through every
    /// caller.
    pub fn propose_into<S>(
        &self,
        e: &Vec6,
        dt: f64,
        engagement: Engagement,
        cfg: &ControllerConfig,
        slot: &mut S,
        wrap: impl FnOnce(L::Update) -> S,
    ) -> Result<LearnStep, LearnError> {
        let c = &cfg.critic;
        let ff = &cfg.feedforward;
        // Borrowed where it lies: destructuring the pair moved the 0.8 kB Gaussian Jacobian.
        let basis = self.basis.eval(e);
        let (sigma, grad) = (&basis.0, &basis.1);
        let signals = |policy_w: &SVector<f64, P>, critic_w: &SVector<f64, P>| LearnStep {
            v_q: policy(grad, policy_w, &c.r),
            w: weights_of(critic_w),
            value: critic_w.dot(sigma),
        };
        if engagement != Engagement::Engaged {
            return Ok(signals(
                self.law.policy_weights(),
                self.law.critic_weights(),
            ));
        }
        let v_q = policy(grad, self.law.policy_weights(), &c.r);
        let e_dot = model_derivative(e, &v_q, ff.structure, &ff.kp, &ff.kv);
        let phi = grad * e_dot;
        let psi = e.component_mul(e).dot(&c.q) + v_q.component_mul(&v_q).dot(&c.r);
        // Moved once, into the slot (not through an Option first: each move of the update
        // is a copy of a few hundred bytes at the Gaussian and 21-term bases).
        let update = self.law.propose(&phi, psi, e.norm_squared(), dt, c)?;
        let (policy_w, critic_w) = L::updated_weights(&update);
        let step = signals(policy_w, critic_w);
        *slot = wrap(update);
        Ok(step)
    }

    /// Applies an update from [`propose_into`](Self::propose_into).
    pub fn commit(&mut self, update: &L::Update) {
        self.law.commit(update);
    }
}

/// A learner update waiting for the controller to commit it.
#[derive(Debug, Clone, Copy)]
pub enum PendingUpdate {
    /// Nothing to apply (no learner, or frozen).
    None,
    /// For [`AnyLearner::GaussianCritic`].
    GaussianCritic(FilteredUpdate<15>),
    /// For [`AnyLearner::GaussianActorCritic`].
    GaussianActorCritic(ActorCriticUpdate<15>),
    /// For [`AnyLearner::QuadraticCritic`].
    QuadraticCritic(FilteredUpdate<21>),
    /// For [`AnyLearner::QuadraticActorCritic`].
    QuadraticActorCritic(ActorCriticUpdate<21>),
    /// For [`AnyLearner::AxisCritic`].
    AxisCritic([FilteredUpdate<3>; 3]),
    /// For [`AnyLearner::AxisActorCritic`].
    AxisActorCritic([ActorCriticUpdate<3>; 3]),
}

/// The learner selected by the configuration (static dispatch, no allocation).
// Inline on purpose: boxing would make the controller's per-step transactional copy allocate.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum AnyLearner {
    /// No learning: `v_q = 0`.
    None,
    /// Gaussian basis, filtered critic (VLR or FRL).
    GaussianCritic(Learner<Gaussian, FilteredCritic<15>, 15>),
    /// Gaussian basis, actor-critic (ADP2).
    GaussianActorCritic(Learner<Gaussian, ActorCritic<15>, 15>),
    /// Quadratic basis, filtered critic (VLR or FRL).
    QuadraticCritic(Learner<Quadratic, FilteredCritic<21>, 21>),
    /// Quadratic basis, actor-critic (ADP2).
    QuadraticActorCritic(Learner<Quadratic, ActorCritic<21>, 21>),
    /// Per-axis quadratic basis, filtered critic (VLR or FRL) per axis.
    AxisCritic(AxisLearner<FilteredCritic<3>>),
    /// Per-axis quadratic basis, actor-critic (ADP2) per axis.
    AxisActorCritic(AxisLearner<ActorCritic<3>>),
}

/// Why a learner could not be built.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum BuildError {
    /// The Riccati warm start could not be solved.
    #[error("Riccati warm start failed: {0}")]
    Riccati(#[from] riccati::RiccatiError),
}

/// The warm-start weights of the quadratic basis: `V* = e'Pe` of the nominal error system.
pub fn riccati_weights(cfg: &ControllerConfig) -> Result<SVector<f64, 21>, riccati::RiccatiError> {
    let ff = &cfg.feedforward;
    let a = riccati::error_dynamics(&ff.kp, &ff.kv, ff.structure == Feedforward::Pd);
    let p = riccati::care(&a, &cfg.critic.q, &cfg.critic.r)?;
    Ok(Quadratic::weights_of(&p))
}

/// The warm-start weights of the per-axis quadratic basis: the axis blocks of the same `P`.
pub fn riccati_axis_weights(
    cfg: &ControllerConfig,
) -> Result<[SVector<f64, 3>; 3], riccati::RiccatiError> {
    let ff = &cfg.feedforward;
    let a = riccati::error_dynamics(&ff.kp, &ff.kv, ff.structure == Feedforward::Pd);
    let p = riccati::care(&a, &cfg.critic.q, &cfg.critic.r)?;
    Ok(QuadraticAxis::weights_of(&p))
}

impl AnyLearner {
    /// A fresh learner for the configuration. `W(0) = 0`, or the Riccati solution with the
    /// quadratic basis and `warm_start` (the Gaussian basis always starts at 0).
    pub fn new(cfg: &ControllerConfig) -> Result<Self, BuildError> {
        let c = &cfg.critic;
        let gaussian = || Gaussian::new(c.gauss_width, c.gauss_span);
        let w21 = || -> Result<SVector<f64, 21>, BuildError> {
            Ok(if c.warm_start {
                riccati_weights(cfg)?
            } else {
                SVector::zeros()
            })
        };
        let w_axis = || -> Result<[SVector<f64, 3>; 3], BuildError> {
            Ok(if c.warm_start {
                riccati_axis_weights(cfg)?
            } else {
                [SVector::zeros(); 3]
            })
        };
        Ok(match (c.learner, c.basis) {
            (LearnerKind::None, _) => AnyLearner::None,
            (LearnerKind::Vlr | LearnerKind::Frl, BasisKind::Gaussian) => {
                AnyLearner::GaussianCritic(Learner {
                    basis: gaussian(),
                    law: FilteredCritic::new(SVector::zeros()),
                })
            }
            (LearnerKind::Adp2, BasisKind::Gaussian) => AnyLearner::GaussianActorCritic(Learner {
                basis: gaussian(),
                law: ActorCritic::new(SVector::zeros()),
            }),
            (LearnerKind::Vlr | LearnerKind::Frl, BasisKind::Quadratic) => {
                AnyLearner::QuadraticCritic(Learner {
                    basis: Quadratic,
                    law: FilteredCritic::new(w21()?),
                })
            }
            (LearnerKind::Adp2, BasisKind::Quadratic) => {
                AnyLearner::QuadraticActorCritic(Learner {
                    basis: Quadratic,
                    law: ActorCritic::new(w21()?),
                })
            }
            (LearnerKind::Vlr | LearnerKind::Frl, BasisKind::QuadraticAxis) => {
                AnyLearner::AxisCritic(AxisLearner::new(w_axis()?.map(FilteredCritic::new)))
            }
            (LearnerKind::Adp2, BasisKind::QuadraticAxis) => {
                AnyLearner::AxisActorCritic(AxisLearner::new(w_axis()?.map(ActorCritic::new)))
            }
        })
    }

    /// Proposes one step; `LearnerKind::None` returns `v_q = 0`. Nothing changes until
    /// [`commit`](Self::commit).
    pub fn propose(
        &self,
        e: &Vec6,
        dt: f64,
        engagement: Engagement,
        cfg: &ControllerConfig,
    ) -> Result<(LearnStep, PendingUpdate), LearnError> {
        let mut slot = PendingUpdate::None;
        let step = self.propose_into(e, dt, engagement, cfg, &mut slot)?;
        Ok((step, slot))
    }

    /// [`propose`](Self::propose) into a slot the caller keeps (the update is large and the
    /// controller steps at up to 1 kHz, so it is written once instead of moved through each
    /// return). On success the slot holds the update to commit, [`PendingUpdate::None`] when
    /// frozen; on an error its content is unspecified and must not be committed.
    pub fn propose_into(
        &self,
        e: &Vec6,
        dt: f64,
        engagement: Engagement,
        cfg: &ControllerConfig,
        slot: &mut PendingUpdate,
    ) -> Result<LearnStep, LearnError> {
        *slot = PendingUpdate::None;
        match self {
            AnyLearner::None => Ok(LearnStep {
                v_q: Vec3::zeros(),
                w: Weights::default(),
                value: 0.0,
            }),
            AnyLearner::GaussianCritic(l) => {
                l.propose_into(e, dt, engagement, cfg, slot, PendingUpdate::GaussianCritic)
            }
            AnyLearner::GaussianActorCritic(l) => l.propose_into(
                e,
                dt,
                engagement,
                cfg,
                slot,
                PendingUpdate::GaussianActorCritic,
            ),
            AnyLearner::QuadraticCritic(l) => {
                l.propose_into(e, dt, engagement, cfg, slot, PendingUpdate::QuadraticCritic)
            }
            AnyLearner::QuadraticActorCritic(l) => l.propose_into(
                e,
                dt,
                engagement,
                cfg,
                slot,
                PendingUpdate::QuadraticActorCritic,
            ),
            AnyLearner::AxisCritic(l) => {
                l.propose_into(e, dt, engagement, cfg, slot, PendingUpdate::AxisCritic)
            }
            AnyLearner::AxisActorCritic(l) => {
                l.propose_into(e, dt, engagement, cfg, slot, PendingUpdate::AxisActorCritic)
            }
        }
    }

    /// Applies a proposed update (a mismatched one, impossible by construction, is ignored).
    pub fn commit(&mut self, update: &PendingUpdate) {
        match (self, update) {
            (AnyLearner::GaussianCritic(l), PendingUpdate::GaussianCritic(u)) => l.commit(u),
            (AnyLearner::GaussianActorCritic(l), PendingUpdate::GaussianActorCritic(u)) => {
                l.commit(u)
            }
            (AnyLearner::QuadraticCritic(l), PendingUpdate::QuadraticCritic(u)) => l.commit(u),
            (AnyLearner::QuadraticActorCritic(l), PendingUpdate::QuadraticActorCritic(u)) => {
                l.commit(u)
            }
            (AnyLearner::AxisCritic(l), PendingUpdate::AxisCritic(u)) => l.commit(u),
            (AnyLearner::AxisActorCritic(l), PendingUpdate::AxisActorCritic(u)) => l.commit(u),
            _ => {}
        }
    }

    /// One step, applied at once (for callers that do not need the transaction).
    pub fn step(
        &mut self,
        e: &Vec6,
        dt: f64,
        engagement: Engagement,
        cfg: &ControllerConfig,
    ) -> Result<LearnStep, LearnError> {
        let (step, update) = self.propose(e, dt, engagement, cfg)?;
        self.commit(&update);
        Ok(step)
    }

    /// Largest entry of the filter matrix `M` and vector `N` (0 for laws without them), to
    /// check boundedness in long runs.
    pub fn filter_magnitudes(&self) -> (f64, f64) {
        match self {
            AnyLearner::GaussianCritic(l) => l.law.filter_magnitudes(),
            AnyLearner::QuadraticCritic(l) => l.law.filter_magnitudes(),
            AnyLearner::AxisCritic(l) => (0..3)
                .map(|a| l.law(a).filter_magnitudes())
                .fold((0.0, 0.0), |(m, n), (ma, na)| {
                    (f64::max(m, ma), f64::max(n, na))
                }),
            _ => (0.0, 0.0),
        }
    }
}
