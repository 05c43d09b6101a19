//! The controller: one call per control step, composing feedforward, observer, learner and
//! limits (or the PID baseline), transactional on error.
//!
//! Contract of [`Controller::step`]:
//! - inputs: the measured state, the reference at the same time and `dt` since the previous
//!   step (SI units, in the frame of [`PlantModel`](super::config::PlantModel));
//! - output: the limited command `u` (eq. 48's input: `u = u_f + u_q`, eq. 12) and every
//!   internal signal worth logging;
//! - a non-finite input, an invalid `dt`, or a step that would produce a non-finite value
//!   returns an error and leaves the controller exactly as it was;
//! - no allocation, no IO, no clock: identical inputs give bit-identical outputs.

use super::actuation::Shaper;
use super::config::{ConfigError, ControllerConfig, LawKind};
use super::feedforward::{drift, error, feedforward, up};
use super::learner::{AnyLearner, BuildError, LearnError, PendingUpdate};
use super::limits::Limiter;
use super::observer::{DisturbanceObserver, Observer, actuation_delays, preview};
use super::pid::Pid;
use super::types::{Engagement, StateEstimate, StepInput, StepOutput, Vec3, Vec6, Weights};

/// Why a step was refused. The controller state is unchanged after any of these.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum StepError {
    /// A state or reference component is NaN or infinite.
    #[error("non-finite {what} in the step input")]
    NonFiniteInput {
        /// Which input.
        what: &'static str,
    },
    /// `dt` is not finite, not positive, or larger than `dt_max`.
    #[error("invalid step dt = {dt} s (must be in (0, {max}] s)")]
    InvalidDt {
        /// The offending `dt`.
        dt: f64,
        /// The configured maximum.
        max: f64,
    },
    /// The step would have produced a non-finite signal (numerical breakdown).
    #[error("the control step produced a non-finite {what}")]
    NonFiniteOutput {
        /// Which signal.
        what: &'static str,
    },
    /// The critic update failed.
    #[error(transparent)]
    Learner(#[from] LearnError),
}

/// Why a controller could not be built or reconfigured.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControllerError {
    /// A configuration value is out of range.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The learner could not be built.
    #[error(transparent)]
    Build(#[from] BuildError),
    /// A structural change (law, observer, learner, basis, feedforward structure) was asked
    /// for while the controller is flying the vehicle.
    #[error("{what} can only change while fxtrack is not in control")]
    StructuralWhileEngaged {
        /// What was asked to change.
        what: &'static str,
    },
}

/// What a configuration update re-initialised.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Reinitialised {
    /// The law changed (ADP <-> PID): everything restarted.
    pub law: bool,
    /// The observer restarted (kind changed).
    pub observer: bool,
    /// The learner restarted (learner, basis, its shape or the feedforward structure changed).
    pub learner: bool,
}

// Inline on purpose: boxing the large variant would make the per-step transactional copy
// allocate.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
enum Law {
    Adp {
        observer: Observer,
        learner: AnyLearner,
        /// The learner's update of the current step (a slot, not state: written by each
        /// step's proposal and committed only if the step succeeds).
        pending: PendingUpdate,
    },
    Pid(Pid),
}

#[derive(Debug, Clone)]
struct State {
    law: Law,
    limiter: Limiter,
    /// The autopilot's shaping of the command, as the observer is told it (see
    /// [`super::actuation`]).
    shaper: Shaper,
    cost_e: f64,
    cost_v: f64,
    /// Cost rate of the previous engaged step, integrated over the next `dt` (left rule).
    last_rate: Option<(f64, f64)>,
}

/// Internal magnitudes for boundedness checks in long runs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Diagnostics {
    /// Largest absolute entry of the critic filter `M`.
    pub m_max: f64,
    /// Largest absolute entry of the critic filter `N`.
    pub n_max: f64,
}

/// The control law of the spec, ready to step.
#[derive(Debug, Clone)]
pub struct Controller {
    cfg: ControllerConfig,
    state: State,
}

fn build_law(cfg: &ControllerConfig) -> Result<Law, BuildError> {
    Ok(match cfg.law {
        LawKind::Adp => Law::Adp {
            observer: Observer::new(&cfg.observer),
            learner: AnyLearner::new(cfg)?,
            pending: PendingUpdate::None,
        },
        LawKind::Pid => Law::Pid(Pid::default()),
    })
}

fn finite3(v: &Vec3) -> bool {
    v.iter().all(|x| x.is_finite())
}

fn finite6(v: &Vec6) -> bool {
    v.iter().all(|x| x.is_finite())
}

impl Controller {
    /// Validates the configuration and builds a fresh controller.
    pub fn new(cfg: ControllerConfig) -> Result<Self, ControllerError> {
        cfg.validate()?;
        Ok(Self {
            state: State {
                law: build_law(&cfg)?,
                limiter: Limiter::default(),
                shaper: Shaper::default(),
                cost_e: 0.0,
                cost_v: 0.0,
                last_rate: None,
            },
            cfg,
        })
    }

    /// The configuration in use.
    pub fn config(&self) -> &ControllerConfig {
        &self.cfg
    }

    /// Restarts every internal state (observer, learner, integrators, cost).
    pub fn reset(&mut self) -> Result<(), ControllerError> {
        *self = Self::new(self.cfg)?;
        Ok(())
    }

    /// The Kalman observer's estimate inconsistency (m/s RMS) and noise-model blend (0 the
    /// configured model, 1 the noisy-estimate one); `None` with another observer.
    pub fn estimate_noise(&self) -> Option<(f64, f64)> {
        match &self.state.law {
            Law::Adp {
                observer: Observer::Kalman(k),
                ..
            } => Some(k.noise_state(&self.cfg.observer)),
            _ => None,
        }
    }

    /// Filter magnitudes of the critic.
    pub fn diagnostics(&self) -> Diagnostics {
        match &self.state.law {
            Law::Adp { learner, .. } => {
                let (m_max, n_max) = learner.filter_magnitudes();
                Diagnostics { m_max, n_max }
            }
            Law::Pid(_) => Diagnostics::default(),
        }
    }

    /// Applies a new configuration, effective at the next step.
    ///
    /// Gains change in place: observer and learner state survive, so the output moves only
    /// by what the new gain itself implies (bumpless). A structural change re-initialises
    /// the affected part deliberately (observer kind: the observer; learner, basis, Gaussian
    /// shape or feedforward structure: the learner; law: everything), and is refused while
    /// `engagement` is `Engaged`. `warm_start` and `dhat0` only act at initialisation.
    pub fn update_config(
        &mut self,
        new: ControllerConfig,
        engagement: Engagement,
    ) -> Result<Reinitialised, ControllerError> {
        new.validate()?;
        let old = &self.cfg;
        let law = new.law != old.law;
        let observer = new.observer.kind != old.observer.kind;
        let learner = new.critic.learner != old.critic.learner
            || new.critic.basis != old.critic.basis
            || new.critic.gauss_width != old.critic.gauss_width
            || new.critic.gauss_span != old.critic.gauss_span
            || new.feedforward.structure != old.feedforward.structure;
        if engagement == Engagement::Engaged {
            let what = if law {
                Some("the control law")
            } else if observer && new.law == LawKind::Adp {
                Some("the observer")
            } else if learner && new.law == LawKind::Adp {
                Some("the learner, basis or feedforward structure")
            } else {
                None
            };
            if let Some(what) = what {
                return Err(ControllerError::StructuralWhileEngaged { what });
            }
        }
        let mut re = Reinitialised::default();
        if law {
            self.state.law = build_law(&new)?;
            re.law = true;
        } else if let Law::Adp {
            observer: obs,
            learner: lrn,
            ..
        } = &mut self.state.law
        {
            if learner {
                *lrn = AnyLearner::new(&new)?;
                re.learner = true;
            }
            if observer {
                *obs = Observer::new(&new.observer);
                re.observer = true;
            }
        }
        self.cfg = new;
        Ok(re)
    }

    /// One control step (see the module contract).
    pub fn step(&mut self, input: &StepInput) -> Result<StepOutput, StepError> {
        self.step_inner(input, None)
    }

    /// One step open loop, for replaying a recorded flight: the output is what fxtrack would
    /// have commanded, but the observer propagates with `applied`, the kinematic
    /// acceleration the vehicle was actually asked to fly over the next interval (the
    /// recorded setpoint), because that, not fxtrack's output, drove the recorded states.
    /// A non-finite `applied` is an error like any non-finite input.
    pub fn step_open_loop(
        &mut self,
        input: &StepInput,
        applied: &Vec3,
    ) -> Result<StepOutput, StepError> {
        if !finite3(applied) {
            return Err(StepError::NonFiniteInput {
                what: "applied acceleration",
            });
        }
        self.step_inner(input, Some(*applied))
    }

    fn step_inner(
        &mut self,
        input: &StepInput,
        applied: Option<Vec3>,
    ) -> Result<StepOutput, StepError> {
        let x = &input.state;
        let r = &input.reference;
        for (what, ok) in [
            ("position", finite3(&x.p)),
            ("velocity", finite3(&x.v)),
            ("reference position", finite3(&r.p)),
            ("reference velocity", finite3(&r.v)),
            ("reference acceleration", finite3(&r.a)),
        ] {
            if !ok {
                return Err(StepError::NonFiniteInput { what });
            }
        }
        let dt = input.dt;
        if !(dt.is_finite() && dt > 0.0 && dt <= self.cfg.dt_max) {
            return Err(StepError::InvalidDt {
                dt,
                max: self.cfg.dt_max,
            });
        }
        // The observer steps in place (its state is small apart from the Kalman observer's
        // command ring, whose committed window a step never writes): a checkpoint of it is
        // taken first and restored if the step fails, so an error leaves the controller as
        // it was without copying the observer back and forth on every step.
        let checkpoint = match &self.state.law {
            Law::Adp { observer, .. } => Some(observer.checkpoint()),
            Law::Pid(_) => None,
        };
        let result = self.step_checked(input, applied);
        if result.is_err()
            && let (Some(cp), Law::Adp { observer, .. }) = (checkpoint, &mut self.state.law)
        {
            observer.restore(cp);
        }
        result
    }

    /// The step after its input checks; on an error the caller restores the observer.
    fn step_checked(
        &mut self,
        input: &StepInput,
        applied: Option<Vec3>,
    ) -> Result<StepOutput, StepError> {
        let x = &input.state;
        let r = &input.reference;
        let dt = input.dt;
        let cfg = &self.cfg;
        let e = error(x, r);
        let f0_v = drift(&cfg.model, x);
        let up = up(&cfg.model);

        // Every other part computes its next state without touching the current one; the
        // step commits them together at the end, so an error leaves the controller as it
        // was. The critic's filter matrix (the large part) is never copied: the learner
        // proposes a small update and advances M in place on commit.
        let mut limiter = self.state.limiter.clone();
        let mut shaper = self.state.shaper;
        let (u_raw, sig, mut next) = match &mut self.state.law {
            Law::Adp {
                observer,
                learner,
                pending,
            } => {
                // The Kalman observer filters the state itself: the law then acts on the
                // filtered error. The others estimate Delta from the measured error.
                // The Kalman observer predicts its state to when the command will act (the
                // actuation dead time ahead): the error is taken against the reference
                // previewed to the same instant, and the previewed part of its acceleration
                // joins the lead (compensation of the actuation path, like the lead itself),
                // so `u_f` stays the spec's feedforward of the reference given.
                let (e, delta_hat, lambda1, lambda2, lead) = match observer {
                    Observer::Kalman(k) => {
                        let est = k.update(&x.p, &x.v, dt, input.engagement, &cfg.observer);
                        let jerk = k.reference_jerk(&r.a, dt);
                        let ahead = preview(r, &jerk, actuation_delays(&cfg.observer));
                        let lead = k.lead(&ahead, &jerk, &est, &cfg.observer, &cfg.feedforward)
                            + (ahead.a - r.a);
                        let filtered = StateEstimate { p: est.p, v: est.v };
                        (
                            error(&filtered, &ahead),
                            est.d,
                            Vec6::zeros(),
                            Vec6::zeros(),
                            lead,
                        )
                    }
                    other => {
                        let obs = other.update(&e, dt, input.engagement, &cfg.observer);
                        let d = Vec3::new(obs.delta_hat[3], obs.delta_hat[4], obs.delta_hat[5]);
                        (e, d, obs.lambda1, obs.lambda2, Vec3::zeros())
                    }
                };
                let learn = learner.propose_into(&e, dt, input.engagement, cfg, pending)?;
                // `u_f` stays the spec's feedforward; the Kalman observer's lead on a lagging
                // vehicle is part of its compensation, like the cancellation of Delta^.
                let u_f = feedforward(&cfg.feedforward, &f0_v, r, &e);
                let u_q = learn.v_q - delta_hat + lead;
                let sig = Signals {
                    e,
                    delta_hat,
                    lambda1,
                    lambda2,
                    u_f,
                    u_q,
                    v_q: learn.v_q,
                    w: learn.w,
                    value: learn.value,
                };
                (u_f + u_q, sig, None)
            }
            Law::Pid(pid) => {
                let mut pid = pid.clone();
                let a = pid.step(x, r, dt, input.engagement, &cfg.pid);
                let u = a - f0_v;
                let sig = Signals {
                    e,
                    delta_hat: Vec3::zeros(),
                    lambda1: Vec6::zeros(),
                    lambda2: Vec6::zeros(),
                    u_f: u,
                    u_q: Vec3::zeros(),
                    v_q: Vec3::zeros(),
                    w: Weights::default(),
                    value: 0.0,
                };
                (u, sig, Some(pid))
            }
        };

        // Limits act on the kinematic acceleration u + f0_v.
        let (a, limited) = limiter.apply(u_raw + f0_v, &up, cfg.model.gravity, dt, &cfg.limits);
        let u = a - f0_v;
        // What the autopilot will fly of it (ArduCopter shapes its target at its jerk limit).
        let shaped = shaper.apply(a, &up, &cfg.actuation, dt);
        if let Some(pid) = &mut next
            && limited
        {
            pid.limited(&(u_raw - u));
        }

        for (what, ok) in [
            ("command", finite3(&u) && finite3(&u_raw)),
            ("disturbance estimate", finite3(&sig.delta_hat)),
            (
                "observer gain",
                finite6(&sig.lambda1) && finite6(&sig.lambda2),
            ),
            ("critic correction", finite3(&sig.v_q)),
            (
                "critic weights",
                sig.w.as_slice().iter().all(|w| w.is_finite()) && sig.value.is_finite(),
            ),
        ] {
            if !ok {
                return Err(StepError::NonFiniteOutput { what });
            }
        }

        // Running cost (eq. 17), left rectangle rule like the metrics.
        let rate_e: f64 = (0..6).map(|i| cfg.critic.q[i] * sig.e[i] * sig.e[i]).sum();
        let rate_v: f64 = (0..3)
            .map(|i| cfg.critic.r[i] * sig.v_q[i] * sig.v_q[i])
            .sum();
        let (mut cost_e, mut cost_v) = (self.state.cost_e, self.state.cost_v);
        let last_rate = if input.engagement == Engagement::Engaged {
            if let Some((ce, cv)) = self.state.last_rate {
                cost_e += ce * dt;
                cost_v += cv * dt;
            }
            Some((rate_e, rate_v))
        } else {
            None
        };

        // Commit. The observer propagates with the command actually applied: after the
        // limits and the autopilot's shaping (open loop: the one the vehicle was given).
        let flown = applied.unwrap_or(shaped) - f0_v;
        match (&mut self.state.law, next) {
            (
                Law::Adp {
                    observer,
                    learner,
                    pending,
                },
                None,
            ) => {
                if let Observer::Kalman(k) = observer {
                    k.set_input(&(f0_v + flown));
                } else {
                    let known = Vec6::new(
                        e[3],
                        e[4],
                        e[5],
                        f0_v[0] + flown[0] - r.a[0],
                        f0_v[1] + flown[1] - r.a[1],
                        f0_v[2] + flown[2] - r.a[2],
                    );
                    observer.set_known_dynamics(&known);
                }
                learner.commit(pending);
            }
            (Law::Pid(p), Some(n)) => *p = n,
            // `next` was built from `self.state.law` above: the variants always match.
            _ => {}
        }
        self.state.limiter = limiter;
        self.state.shaper = shaper;
        self.state.cost_e = cost_e;
        self.state.cost_v = cost_v;
        self.state.last_rate = last_rate;

        Ok(StepOutput {
            u,
            u_unlimited: u_raw,
            limited,
            e: sig.e,
            delta_hat: sig.delta_hat,
            lambda1: sig.lambda1,
            lambda2: sig.lambda2,
            u_f: sig.u_f,
            u_q: sig.u_q,
            v_q: sig.v_q,
            w: sig.w,
            value: sig.value,
            cost: cost_e + cost_v,
            cost_e,
            cost_v,
        })
    }
}

/// The law's signals of a step, before the limits and the cost complete its output.
struct Signals {
    e: Vec6,
    delta_hat: Vec3,
    lambda1: Vec6,
    lambda2: Vec6,
    u_f: Vec3,
    u_q: Vec3,
    v_q: Vec3,
    w: Weights,
    value: f64,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::config::Scheme;
    use crate::control::types::Reference;

    fn input(p: Vec3, v: Vec3) -> StepInput {
        StepInput {
            state: StateEstimate { p, v },
            reference: Reference::hold(Vec3::zeros()),
            dt: 0.02,
            engagement: Engagement::Engaged,
        }
    }

    #[test]
    fn a_step_that_fails_after_the_observer_stepped_leaves_everything_as_it_was() {
        // A finite input so large that the law overflows: the error comes after the
        // observer (stepped in place) has taken the measurement, and its checkpoint must
        // undo that. More steps than the Kalman ring holds, so the ring has wrapped.
        for scheme in Scheme::ALL {
            let mut c = Controller::new(
                crate::params::Settings::flight()
                    .controller
                    .with_scheme(scheme),
            )
            .expect("valid");
            for k in 0..150 {
                let t = k as f64 * 0.02;
                c.step(&input(
                    Vec3::new(t.sin(), t.cos(), -1.0),
                    Vec3::new(t.cos(), -t.sin(), 0.1),
                ))
                .expect("valid");
            }
            let mut twin = c.clone();
            let huge = Vec3::repeat(1.7e308);
            let err = c.step(&input(huge, huge));
            if scheme == Scheme::Pid {
                continue;
            }
            let err = err.expect_err("overflows");
            assert!(
                !matches!(
                    err,
                    StepError::NonFiniteInput { .. } | StepError::InvalidDt { .. }
                ),
                "{scheme:?}: {err}"
            );
            for k in 0..100 {
                let t = 3.0 + k as f64 * 0.02;
                let good = input(Vec3::new(t.sin(), 0.5, -1.0), Vec3::new(t.cos(), 0.0, 0.0));
                assert_eq!(
                    c.step(&good).expect("valid"),
                    twin.step(&good).expect("valid"),
                    "{scheme:?} step {k}"
                );
            }
        }
    }
}
