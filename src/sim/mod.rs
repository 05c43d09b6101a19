//! Offline simulation: the paper's plant, the closed-loop runner behind `fxtrack sim` and
//! `fxtrack sweep`, its realism models, and the run metrics every report uses.
//!
//! The runner steps the controller at the estimate rate (every integration step by
//! default) while the plant integrates at the fine step `dt`. With every realism model off
//! it computes exactly what it did before they existed (tests/sim_golden.rs).

pub mod identify;
pub mod metrics;
pub mod plant;
pub mod realism;
pub mod recorded;
pub mod rng;

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use crate::control::config::{ControllerConfig, Scheme, VerticalAxis};
use crate::control::types::{Engagement, StateEstimate, StepInput, Vec3};
use crate::control::{Controller, ControllerError, StepError};
use crate::flightlog::record::LogRecord;
use crate::trajectory::Trajectory;
use metrics::{MetricOptions, Metrics, MetricsAccumulator};
use plant::Plant;
use realism::{Dryden, EstimateNoise, Realism};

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
    /// The plant's RK4 step, s; the control step too unless `realism.rate` sets an
    /// estimate rate.
    pub dt: f64,
    /// Simulated time, s.
    pub duration: f64,
    /// Estimate errors, delay, lag, link, mass mismatch, wind (all off by default).
    pub realism: Realism,
    /// Seed of every random model.
    pub seed: u64,
    /// Start like a flight: the reference blends from the initial position onto the
    /// trajectory over this many seconds (the pilot's `FXT_BLEND_T`); `None`: the
    /// trajectory itself from t = 0 (the paper's scenario).
    pub blend: Option<f64>,
    /// Window of the true RMS position error, s (inclusive, sampled at every estimate).
    pub true_rms_window: (f64, f64),
    /// A recorded estimate error added to every estimate ([`recorded`]), on top of the
    /// realism models.
    pub est_error: Option<std::sync::Arc<recorded::EstimateError>>,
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
    /// The estimate rate does not fit the integration step, or a model is unusable.
    #[error("{0}")]
    Setup(String),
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
            realism: Realism::default(),
            seed: 1,
            blend: None,
            true_rms_window: (6.0, 20.0),
            est_error: None,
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

/// What a run measured beyond [`Metrics`]: the truth the controller cannot see and the
/// link's counts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TruthMetrics {
    /// RMS of the true position error `|p - p_d|` over `true_rms_window`, sampled at every
    /// estimate time (the SITL tests' definition), m.
    pub rms_pos_true: f64,
    /// Command smoothness: RMS over control steps of `|u_k - u_(k-1)|`, m/s^2.
    pub du_rms: f64,
    /// Estimates published.
    pub estimates: u64,
    /// Estimates lost on the link (the controller skipped those steps).
    pub estimates_lost: u64,
    /// Setpoints lost on the link (the plant kept the previous one).
    pub setpoints_lost: u64,
}

/// The result of one run.
#[derive(Debug, Clone, PartialEq)]
pub struct SimOutcome {
    /// The controller-side metrics (as logged).
    pub metrics: Metrics,
    /// The truth-side metrics.
    pub truth: TruthMetrics,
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
    run(spec, cfg, Some(sink)).map(|o| o.metrics)
}

/// A setpoint `u` reaching the vehicle at step `n`: all of it acts now, or only its vertical
/// part with the horizontal part queued `xy_steps` later.
fn arrive(
    u_plant: &mut Vec3,
    pending_xy: &mut VecDeque<(u64, f64, f64)>,
    n: u64,
    xy_steps: u64,
    u: Vec3,
) {
    if xy_steps == 0 {
        *u_plant = u;
    } else {
        u_plant.z = u.z;
        pending_xy.push_back((n + xy_steps, u.x, u.y));
    }
}

/// Integration steps per estimate at `rate` Hz (1 without a rate); refuses a rate whose
/// period is not a whole number of steps `dt`.
pub fn steps_per_estimate(dt: f64, rate: Option<f64>) -> Result<u64, SimError> {
    let Some(hz) = rate else { return Ok(1) };
    let period = 1.0 / hz;
    let n = (period / dt).round();
    if !(n >= 1.0 && (n * dt - period).abs() <= 1e-9 * period) {
        return Err(SimError::Setup(format!(
            "--rate {hz} Hz: the estimate period {period} s must be a whole number of integration steps (--dt {dt} s)"
        )));
    }
    Ok(n as u64)
}

/// Sample of the true state history (for the estimate delay): linear interpolation at the
/// fractional physics step `s`, clamped to the first stored step.
fn delayed(history: &VecDeque<(u64, StateEstimate)>, s: f64) -> StateEstimate {
    let Some(&(first, x_first)) = history.front() else {
        return StateEstimate {
            p: Vec3::zeros(),
            v: Vec3::zeros(),
        };
    };
    if s <= first as f64 {
        return x_first;
    }
    let i0 = s.floor() as u64;
    let frac = s - i0 as f64;
    let idx = (i0 - first) as usize;
    match (history.get(idx), history.get(idx + 1)) {
        (Some((_, a)), Some((_, b))) => StateEstimate {
            p: a.p + (b.p - a.p) * frac,
            v: a.v + (b.v - a.v) * frac,
        },
        (Some((_, a)), None) => *a,
        _ => history.back().map_or(x_first, |(_, x)| *x),
    }
}

/// Runs the configuration as given; records go to `sink` when there is one (without one no
/// record is built at all).
pub fn run(
    spec: &SimSpec,
    cfg: &ControllerConfig,
    mut sink: Option<&mut dyn FnMut(&LogRecord)>,
) -> Result<SimOutcome, SimError> {
    let (dt, duration) = (spec.dt, spec.duration);
    if !(dt.is_finite() && dt > 0.0 && duration.is_finite() && duration >= 0.0) {
        return Err(SimError::Timing { dt, duration });
    }
    let r = &spec.realism;
    let sub = steps_per_estimate(dt, r.rate)?;
    let period = sub as f64 * dt;
    if period > cfg.dt_max {
        return Err(SimError::Timing {
            dt: period,
            duration,
        });
    }
    let mut controller = Controller::new(*cfg)?;
    let mut acc = MetricsAccumulator::new(spec.metric_options(cfg));
    let frame = spec.frame();
    let steps = (duration / period).round() as u64;

    // The true plant: mass mismatch divides external forces by the true mass.
    let plant = Plant {
        mass: spec.plant.mass * r.mass_scale,
        drag: r.drag.map_or(spec.plant.drag, Vec3::repeat),
        external_force: spec.plant.external_force && r.force,
        ..spec.plant
    };
    let actuated = r.plant_changed();
    let up = plant.up();
    // The commanded acceleration's effect scales by 1/K. In NED the autopilot's hover
    // thrust is taken as right (PX4's hover-thrust estimator converged): only the
    // commanded part scales; z-up, the command carries gravity, so it scales too.
    let target_of = |u: &Vec3| -> Vec3 {
        if r.mass_scale == 1.0 {
            *u
        } else {
            u / r.mass_scale
        }
    };
    // Wind in the plant's frame (NED components; z-up mirrors z).
    let to_frame = |w: Vec3| match frame {
        VerticalAxis::ZDown => w,
        VerticalAxis::ZUp => Vec3::new(w.x, w.y, -w.z),
    };
    let height = match frame {
        VerticalAxis::ZDown => -spec.initial.p.z,
        VerticalAxis::ZUp => spec.initial.p.z,
    };
    let mut gust = (r.gust > 0.0).then(|| Dryden::new(r.gust, height, r.wind, dt, spec.seed));
    let wind_accel = |gust: &Option<Dryden>| -> Vec3 {
        let w = r.wind + gust.as_ref().map_or(Vec3::zeros(), Dryden::velocity);
        to_frame(w) * (r.wind_drag / plant.mass)
    };

    let noisy = r.noisy_estimate();
    let mut noise = noisy.then(|| EstimateNoise::new(r, spec.seed));
    let delay_steps = r.est_delay / dt;
    let mut history: VecDeque<(u64, StateEstimate)> = VecDeque::new();
    let keep = if r.est_delay > 0.0 {
        delay_steps.ceil() as usize + 2
    } else {
        0
    };
    if keep > 0 {
        history.reserve(keep + 1);
        history.push_back((0, spec.initial));
    }
    let mut link = (r.drop > 0.0).then(|| rng::Stream::new(spec.seed, "link"));
    // Setpoints travel one way after the estimate did: they act 2 x latency after the
    // state they were computed from, rounded up to the integration step.
    let latency_steps = ((2.0 * r.latency_ms * 1e-3) / dt - 1e-9).ceil().max(0.0) as u64;
    let mut pending: VecDeque<(u64, Vec3)> =
        VecDeque::with_capacity((latency_steps / sub.max(1)) as usize + 2);
    // The horizontal dead time: x and y of what reaches the vehicle act this many steps
    // later, z at once (PX4 SIH: attitude first, thrust directly).
    let xy_steps = (r.dead_time_xy / dt - 1e-9).ceil().max(0.0) as u64;
    let mut pending_xy: VecDeque<(u64, f64, f64)> =
        VecDeque::with_capacity((xy_steps / sub.max(1)) as usize + 2);

    let mut x = spec.initial;
    // The applied acceleration starts at hover.
    let mut a = up * plant.gravity;
    let mut u_plant = up * plant.gravity;
    let mut u_prev: Option<Vec3> = None;
    let mut skipped: u64 = 0;
    // The external acceleration at the current physics step's start.
    let mut force_track = plant.force_track(0.0, dt);
    let mut truth = TruthMetrics {
        rms_pos_true: 0.0,
        du_rms: 0.0,
        estimates: 0,
        estimates_lost: 0,
        setpoints_lost: 0,
    };
    let (mut sq_true, mut n_true, mut sq_du, mut n_du) = (0.0, 0u64, 0.0, 0u64);
    let (w0, w1) = spec.true_rms_window;
    let mut record = None::<LogRecord>;
    let mut n: u64 = 0; // physics step index
    for k in 0..=steps {
        // Time from the step index, not accumulated: no drift over long runs.
        let t = n as f64 * dt;
        let raw = spec.trajectory.sample_in(t, frame);
        let reference = match spec.blend {
            Some(b) => crate::pilot::blended(spec.initial.p, raw, t, b),
            None => raw,
        };
        truth.estimates += 1;
        if t >= w0 && t <= w1 {
            sq_true += (x.p - reference.p).norm_squared();
            n_true += 1;
        }
        // The published estimate.
        let mut est = if keep > 0 {
            delayed(&history, n as f64 - delay_steps)
        } else {
            x
        };
        if let Some(noise) = &mut noise {
            let (ep, ev) = noise.next(period);
            est.p += ep;
            est.v += ev;
        }
        if let Some(rec) = &spec.est_error {
            let (ep, ev) = rec.at(t);
            est.p += ep;
            est.v += ev;
        }
        let (lost_est, lost_sp) = match &mut link {
            Some(s) => (s.chance(r.drop), s.chance(r.drop)),
            None => (false, false),
        };
        if lost_est {
            truth.estimates_lost += 1;
            skipped += 1;
        } else {
            // After lost estimates the step spans the gap (exactly `period` otherwise).
            let step_dt = (skipped + 1) as f64 * period;
            skipped = 0;
            let input = StepInput {
                state: est,
                reference,
                dt: step_dt,
                engagement: Engagement::Engaged,
            };
            // Borrowed where the controller returned it: a StepOutput is some 520 bytes,
            // and only a sink needs a copy.
            let stepped = controller.step(&input);
            let out = match stepped {
                Ok(ref out) => out,
                Err(source) => return Err(SimError::Step { t, source }),
            };
            if let Some(prev) = u_prev {
                sq_du += (out.u - prev).norm_squared();
                n_du += 1;
            }
            u_prev = Some(out.u);
            let delta_true = if actuated {
                // What the controller's model `v' = drift + u + Delta` has to explain: the
                // applied acceleration falls short of the command (lag, mass mismatch), and
                // the wind pushes.
                let applied = if r.lag > 0.0 { a } else { target_of(&out.u) };
                plant.disturbance_with(&x.v, &force_track.accel())
                    + wind_accel(&gust)
                    + (applied - out.u)
            } else {
                plant.disturbance_with(&x.v, &force_track.accel())
            };
            acc.push_output(t, out, Some(&delta_true));
            if let Some(sink) = sink.as_mut() {
                let rec = record.get_or_insert_with(|| LogRecord {
                    t,
                    reference,
                    state: est,
                    output: *out,
                    vehicle_time: None,
                    delta_true: None,
                    p_true: None,
                    phase: "sim".to_string(),
                    supervisor: "ok".to_string(),
                });
                rec.t = t;
                rec.reference = reference;
                rec.state = est;
                rec.output = *out;
                rec.delta_true = Some(delta_true);
                rec.p_true = (noisy || keep > 0 || spec.est_error.is_some()).then_some(x.p);
                sink(rec);
            }
            if lost_sp {
                truth.setpoints_lost += 1;
            } else if latency_steps == 0 {
                arrive(&mut u_plant, &mut pending_xy, n, xy_steps, out.u);
            } else {
                pending.push_back((n + latency_steps, out.u));
            }
        }
        if k == steps {
            break;
        }
        for _ in 0..sub {
            while let Some(&(at, u)) = pending.front() {
                if at > n {
                    break;
                }
                arrive(&mut u_plant, &mut pending_xy, n, xy_steps, u);
                pending.pop_front();
            }
            while let Some(&(at, ux, uy)) = pending_xy.front() {
                if at > n {
                    break;
                }
                u_plant.x = ux;
                u_plant.y = uy;
                pending_xy.pop_front();
            }
            // The step's end time from the index, like every step's start: the force at
            // the end is the next step's force at its start, evaluated once.
            let t_end = (n + 1) as f64 * dt;
            let forces = plant.advance_forces(&mut force_track, t_end);
            if actuated {
                (x, a) = plant.step_actuated_forced(
                    &x,
                    &a,
                    &target_of(&u_plant),
                    r.lag,
                    &wind_accel(&gust),
                    dt,
                    &forces,
                );
                if let Some(g) = &mut gust {
                    g.advance();
                }
            } else {
                x = plant.step_forced(&x, &u_plant, dt, &forces);
            }
            n += 1;
            if keep > 0 {
                if history.len() >= keep {
                    history.pop_front();
                }
                history.push_back((n, x));
            }
        }
    }
    truth.rms_pos_true = if n_true > 0 {
        (sq_true / n_true as f64).sqrt()
    } else {
        0.0
    };
    truth.du_rms = if n_du > 0 {
        (sq_du / n_du as f64).sqrt()
    } else {
        0.0
    };
    Ok(SimOutcome {
        metrics: acc.finish(),
        truth,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Settings;

    fn flight_spec(realism: Realism) -> SimSpec {
        let mut spec = SimSpec::flight(Settings::flight().controller);
        spec.duration = 4.0;
        spec.realism = Realism {
            rate: Some(50.0),
            ..realism
        };
        spec
    }

    fn records(spec: &SimSpec) -> (SimOutcome, Vec<LogRecord>) {
        let mut recs = Vec::new();
        let cfg = spec.controller;
        let o = run(spec, &cfg, Some(&mut |r: &LogRecord| recs.push(r.clone()))).expect("runs");
        (o, recs)
    }

    #[test]
    fn the_estimate_delay_publishes_the_truth_of_one_period_earlier() {
        // 0.02 s at 50 Hz: exactly the previous estimate's true position.
        let (_, recs) = records(&flight_spec(Realism {
            est_delay: 0.02,
            ..Realism::default()
        }));
        assert_eq!(
            recs[0].state.p,
            SimSpec::flight(Settings::flight().controller).initial.p
        );
        for k in 1..recs.len() {
            let truth_before = recs[k - 1].p_true.expect("truth logged");
            assert!((recs[k].state.p - truth_before).norm() < 1e-12, "step {k}");
        }
    }

    #[test]
    fn a_replayed_estimate_error_logs_the_truth_it_hides() {
        // A constant 0.3 m / 0.1 m/s error: the log must carry the true position beside the
        // estimate, or a CSV scored on `ptrue` falls back to the estimate and reads the
        // error the controller sees instead of the vehicle's (it did, before this test).
        let (ep, ev) = (Vec3::new(0.3, -0.2, 0.0), Vec3::new(0.1, 0.0, 0.0));
        let rec = recorded::EstimateError::from_samples(&[(0.0, ep, ev), (100.0, ep, ev)])
            .expect("a valid recording");
        let spec = SimSpec {
            est_error: Some(std::sync::Arc::new(rec)),
            true_rms_window: (1.0, 4.0),
            ..flight_spec(Realism::default())
        };
        let (o, recs) = records(&spec);
        let (mut sq, mut n) = (0.0, 0);
        for r in &recs {
            let truth = r.p_true.expect("truth logged with a replayed error");
            assert!((r.state.p - truth - ep).norm() < 1e-12, "t {}", r.t);
            if r.t >= 1.0 && r.t <= 4.0 {
                sq += (truth - r.reference.p).norm_squared();
                n += 1;
            }
        }
        // The logged truth scores as the run's own true RMS (every step is logged here).
        assert_eq!(n, 151);
        let logged = (sq / n as f64).sqrt();
        assert!(
            (logged - o.truth.rms_pos_true).abs() < 1e-9,
            "{logged} vs {}",
            o.truth.rms_pos_true
        );
    }

    #[test]
    fn losses_are_counted_at_their_rate_and_skipped_steps_span_the_gap() {
        let spec = SimSpec {
            duration: 40.0,
            ..flight_spec(Realism {
                drop: 0.2,
                ..Realism::default()
            })
        };
        let (o, recs) = records(&spec);
        let t = &o.truth;
        assert_eq!(t.estimates, 2001);
        let lost = t.estimates_lost as f64 / t.estimates as f64;
        // Binomial std sqrt(0.16 / 2001) = 0.009.
        assert!((lost - 0.2).abs() < 0.04, "{lost}");
        assert_eq!(recs.len() as u64, t.estimates - t.estimates_lost);
        assert!(t.setpoints_lost > 0 && t.setpoints_lost < t.estimates_lost * 2);
        // Records are only the steps taken: some 40 ms (or longer) apart.
        assert!(recs.windows(2).any(|w| w[1].t - w[0].t > 0.039));
    }

    #[test]
    fn a_mass_mismatch_scales_the_command_and_the_force() {
        let base = records(&flight_spec(Realism::default())).1;
        let heavy = records(&flight_spec(Realism {
            mass_scale: 1.25,
            ..Realism::default()
        }))
        .1;
        // At t = 0 both vehicles are at rest and the command is the same: the heavy one's
        // Delta holds the paper force over the true mass and the fifth of the command the
        // vehicle does not produce.
        let (a, b) = (&base[0], &heavy[0]);
        assert_eq!(a.output.u, b.output.u);
        let u = a.output.u;
        // v = 0 at t = 0: the nominal Delta is the paper force over the nominal mass.
        let force = a.delta_true.expect("delta");
        let want = force / 1.25 + (u / 1.25 - u);
        assert!((b.delta_true.expect("delta") - want).norm() < 1e-12);
        assert!(u.norm() > 1.0, "a command to scale: {u:?}");
    }

    #[test]
    fn the_same_seed_repeats_and_another_differs() {
        let r = Realism {
            pos_noise: 0.02,
            vel_gm: Some((0.05, 1.0)),
            gust: 1.0,
            wind: Vec3::new(2.0, 0.0, 0.0),
            lag: 0.05,
            ..Realism::default()
        };
        let cfg = Settings::flight().controller;
        let go = |seed| {
            let mut spec = flight_spec(r);
            spec.seed = seed;
            run(&spec, &cfg, None).expect("runs")
        };
        assert_eq!(go(1), go(1));
        assert_ne!(go(1).truth, go(2).truth);
    }
}
