//! Offline simulation: the paper's plant, the closed-loop runner behind `fxtrack sim`, and
//! the run metrics every report uses.

pub mod metrics;
pub mod plant;

use crate::control::config::{ControllerConfig, Scheme, VerticalAxis};
use crate::control::types::{Engagement, StateEstimate, StepInput, Vec3};
use crate::control::{Controller, ControllerError, StepError};
use crate::flightlog::record::LogRecord;
use crate::trajectory::Trajectory;
use metrics::{MetricOptions, Metrics, MetricsAccumulator};
use plant::Plant;

/// A closed-loop simulation: controller configuration, plant, reference and timing.
#[derive(Debug, Clone)]
pub struct SimSpec {
    /// Controller configuration (the scheme is selected per run).
    pub controller: ControllerConfig,
    /// The plant.
    pub plant: Plant,
    /// The reference.
    pub trajectory: Trajectory,
    /// Initial state.
    pub initial: StateEstimate,
    /// Control step (the plant's RK4 step too), s.
    pub dt: f64,
    /// Simulated time, s.
    pub duration: f64,
}

/// Why a simulation stopped.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The controller could not be built.
    #[error(transparent)]
    Controller(#[from] ControllerError),
    /// A control step failed.
    #[error("at t = {t:.4} s")]
    Step {
        /// Simulated time of the failure.
        t: f64,
        /// Cause.
        source: StepError,
    },
    /// The time step or duration is unusable.
    #[error("invalid timing: dt = {dt} s, duration = {duration} s")]
    Timing {
        /// Step.
        dt: f64,
        /// Duration.
        duration: f64,
    },
}

impl SimSpec {
    /// The paper's scenario (Table 2, z-up, `p(0) = [-5, 3, 2]`, `v(0) = 0`, 20 s) with the
    /// paper preset at `dt = 1 ms`.
    pub fn paper() -> Self {
        Self {
            controller: ControllerConfig::paper(),
            plant: Plant::paper(),
            trajectory: Trajectory::Paper,
            initial: StateEstimate {
                p: Vec3::new(-5.0, 3.0, 2.0),
                v: Vec3::zeros(),
            },
            dt: 0.001,
            duration: 20.0,
        }
    }

    /// The paper's scenario flown with flight settings: local NED, an ideal autopilot
    /// compensating gravity, the same disturbance and initial error (mapped to NED).
    pub fn flight(controller: ControllerConfig) -> Self {
        Self {
            controller,
            plant: Plant::paper_ned(),
            initial: StateEstimate {
                p: Vec3::new(-5.0, 3.0, -2.0),
                v: Vec3::zeros(),
            },
            ..Self::paper()
        }
    }

    /// The frame of the run.
    pub fn frame(&self) -> VerticalAxis {
        self.plant.frame
    }

    /// Metric options matching the controller's `Q`, `R` and exponents.
    pub fn metric_options(&self, cfg: &ControllerConfig) -> MetricOptions {
        MetricOptions {
            q: cfg.critic.q,
            r: cfg.critic.r,
            exponents: (cfg.observer.alpha, cfg.observer.beta),
            ..MetricOptions::default()
        }
    }
}

/// Runs one scheme; every step's record goes to `sink`. Returns the run's metrics.
pub fn simulate(
    spec: &SimSpec,
    scheme: Scheme,
    mut sink: impl FnMut(&LogRecord),
) -> Result<Metrics, SimError> {
    let cfg = spec.controller.with_scheme(scheme);
    simulate_config(spec, &cfg, &mut sink)
}

/// Runs the configuration as given (no scheme override).
pub fn simulate_config(
    spec: &SimSpec,
    cfg: &ControllerConfig,
    sink: &mut dyn FnMut(&LogRecord),
) -> Result<Metrics, SimError> {
    let (dt, duration) = (spec.dt, spec.duration);
    if !(dt.is_finite() && dt > 0.0 && dt <= cfg.dt_max && duration.is_finite() && duration >= 0.0)
    {
        return Err(SimError::Timing { dt, duration });
    }
    let mut controller = Controller::new(*cfg)?;
    let mut acc = MetricsAccumulator::new(spec.metric_options(cfg));
    let frame = spec.frame();
    let steps = (duration / dt).round() as u64;
    let mut x = spec.initial;
    let mut record = None::<LogRecord>;
    for k in 0..=steps {
        // Time from the step index, not accumulated: no drift over long runs.
        let t = k as f64 * dt;
        let reference = spec.trajectory.sample_in(t, frame);
        let input = StepInput {
            state: x,
            reference,
            dt,
            engagement: Engagement::Engaged,
        };
        let out = controller
            .step(&input)
            .map_err(|source| SimError::Step { t, source })?;
        let rec = record.get_or_insert_with(|| LogRecord {
            t,
            reference,
            state: x,
            output: out,
            vehicle_time: None,
            delta_true: None,
            p_true: None,
            phase: "sim".to_string(),
            supervisor: "ok".to_string(),
        });
        rec.t = t;
        rec.reference = reference;
        rec.state = x;
        rec.output = out;
        rec.delta_true = Some(spec.plant.disturbance(t, &x.v));
        acc.push(rec);
        sink(rec);
        if k < steps {
            x = spec.plant.step(t, &x, &out.u, dt);
        }
    }
    Ok(acc.finish())
}
