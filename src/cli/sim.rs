//! `fxtrack sim`: the paper's scenario in closed loop, one scheme or all of them, with
//! metrics on stdout and as JSON, time histories as CSV, and a plotted report.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use serde_json::{Value, json};

use super::{CliError, apply_overrides};
use crate::control::config::{BasisKind, Feedforward, Scheme, VerticalAxis};
use crate::flightlog::{Frame, LogWriter, Sidecar, Source};
use crate::params::{PARAMS, Preset, Settings};
use crate::report::progress::Progress;
use crate::sim::metrics::Metrics;
use crate::sim::{SimSpec, TruthMetrics};
use crate::trajectory::Trajectory;
use crate::trajectory_config::TrajectoryConfig;

/// Which built-in base to start from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PresetArg {
    /// Every value of the paper (z-up, gravity in the drift, literal feedforward, Gaussian
    /// basis, exact sign, no bounds, no output limits).
    Paper,
    /// The flight defaults of `config/default.toml` (local NED, hardening on).
    Flight,
}

/// Feedforward structure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum FeedforwardArg {
    /// Sec. 3.1 as printed.
    Literal,
    /// With position feedback.
    Pd,
}

/// Critic basis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BasisArg {
    /// The paper's 15 Gaussians.
    Gaussian,
    /// The 21 quadratic monomials.
    Quadratic,
    /// Three quadratic monomials per axis, learned per axis.
    QuadraticAxis,
}

/// `fxtrack sim`.
#[derive(Debug, clap::Args)]
pub struct SimArgs {
    /// Built-in base (default flight; a `--config` file names its own).
    #[arg(long, value_enum)]
    pub preset: Option<PresetArg>,
    /// Configuration file for the controller settings (its `preset` picks the frame).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Scheme (default: the configuration's; kf-adp in the flight defaults, afxdo-adp in the
    /// paper preset): kf-adp, afxdo-adp, fido-adp, eso-adp, adpfrl, adpvlr, adp2,
    /// afxdo-nolearn, pid.
    #[arg(long)]
    pub scheme: Option<String>,
    /// Run every scheme on the same plant and print one comparison table.
    #[arg(long)]
    pub compare: bool,
    /// Feedforward structure (overrides the preset).
    #[arg(long, value_enum)]
    pub feedforward: Option<FeedforwardArg>,
    /// Critic basis (overrides the preset).
    #[arg(long, value_enum)]
    pub basis: Option<BasisArg>,
    /// Control and integration step, s.
    #[arg(long, default_value_t = 0.001)]
    pub dt: f64,
    /// Simulated time, s.
    #[arg(long, default_value_t = 20.0)]
    pub duration: f64,
    /// Reference: paper, hover, circle, figure8 or csv:FILE.
    #[arg(long, default_value = "paper")]
    pub trajectory: String,
    /// Override any parameter: `KEY=VALUE` with an id (FXT_ADP_C), a key (critic.c) or a
    /// short name (c, dhat0); repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// The paper's "only d(t) unknown" case: the drag -Pi v moves into the known drift.
    #[arg(long)]
    pub known_drag: bool,
    /// Write the metrics of every scheme as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write the time histories as CSV (with --compare, one file per scheme: NAME-SCHEME.csv).
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// Write every log and a plotted report (figures, summary.md, index.html) here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The realism models (NOISE_SPEC.md; all off by default).
    #[command(flatten)]
    pub realism: RealismArgs,
}

/// The realism options of `fxtrack sim` (each also a `KEY=VALUE` of `fxtrack sweep
/// --scenario`, same names and units).
#[derive(Debug, Default, clap::Args)]
pub struct RealismArgs {
    /// Seed of every random model (each model draws from its own stream).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Estimate rate, Hz: the controller steps at this rate while the plant integrates at
    /// --dt (default: every --dt).
    #[arg(long, value_name = "HZ")]
    pub rate: Option<String>,
    /// White position-estimate noise, std per axis, m.
    #[arg(long, value_name = "SIGMA")]
    pub pos_noise: Option<String>,
    /// White velocity-estimate noise, std per axis, m/s.
    #[arg(long, value_name = "SIGMA")]
    pub vel_noise: Option<String>,
    /// Gauss-Markov position-estimate error: stationary std (m) and correlation time (s).
    #[arg(long, value_name = "SIGMA,TAU")]
    pub pos_gm: Option<String>,
    /// Gauss-Markov velocity-estimate error: stationary std (m/s) and correlation time (s).
    #[arg(long, value_name = "SIGMA,TAU")]
    pub vel_gm: Option<String>,
    /// Random-walk position drift, m per sqrt(s).
    #[arg(long, value_name = "SIGMA")]
    pub pos_drift: Option<String>,
    /// Estimate delay, s: the estimate of t carries the true state of t - SECONDS.
    #[arg(long, value_name = "SECONDS")]
    pub est_delay: Option<String>,
    /// First-order lag of the applied acceleration, time constant in s.
    #[arg(long, value_name = "SECONDS")]
    pub lag: Option<String>,
    /// One-way link latency, ms: a setpoint acts 2 x MS after the state it answers.
    #[arg(long, value_name = "MS")]
    pub latency_ms: Option<String>,
    /// Loss probability of every estimate and every setpoint (a lost estimate: the
    /// controller skips the step and holds its command; a lost setpoint: the plant keeps
    /// the previous one).
    #[arg(long, value_name = "FRACTION")]
    pub drop: Option<String>,
    /// True mass over nominal: external forces divide by K x m and the commanded
    /// acceleration's effect scales by 1/K (NED: the autopilot's hover thrust is right).
    #[arg(long, value_name = "K")]
    pub mass_scale: Option<String>,
    /// Mean wind, m/s, north-east-down.
    #[arg(long, value_name = "N,E,D", allow_hyphen_values = true)]
    pub wind: Option<String>,
    /// Dryden turbulence of vertical intensity SIGMA_W, m/s.
    #[arg(long, value_name = "SIGMA_W")]
    pub gust: Option<String>,
    /// Wind force per m/s of wind, N (default 0.5).
    #[arg(long, value_name = "D")]
    pub wind_drag: Option<String>,
    /// The plant's linear drag per axis, 1/s (default: the scenario's 0.01; PX4 SIH's is
    /// about 1).
    #[arg(long, value_name = "PI")]
    pub drag: Option<String>,
    /// The paper's external force: on (default) or off.
    #[arg(long, value_name = "ON|OFF")]
    pub force: Option<String>,
    /// Horizontal actuation dead time, s: x and y of a setpoint act this late, z at once
    /// (PX4 SIH and the stub's PX4 personality: 0.12).
    #[arg(long, value_name = "SECONDS")]
    pub dead_time_xy: Option<String>,
    /// A recorded estimate error (CSV `t, ex, ey, ez, evx, evy, evz`: a real autopilot's
    /// estimate minus its simulator's truth, as `sitl/autopilots/esterror.py` writes it) added
    /// to every estimate.
    #[arg(long, value_name = "FILE")]
    pub est_error: Option<std::path::PathBuf>,
}

impl RealismArgs {
    /// The models these options enable.
    pub fn realism(&self) -> Result<crate::sim::realism::Realism, CliError> {
        let mut r = crate::sim::realism::Realism::default();
        let given = [
            ("rate", &self.rate),
            ("pos-noise", &self.pos_noise),
            ("vel-noise", &self.vel_noise),
            ("pos-gm", &self.pos_gm),
            ("vel-gm", &self.vel_gm),
            ("pos-drift", &self.pos_drift),
            ("est-delay", &self.est_delay),
            ("lag", &self.lag),
            ("latency-ms", &self.latency_ms),
            ("drop", &self.drop),
            ("mass-scale", &self.mass_scale),
            ("wind", &self.wind),
            ("gust", &self.gust),
            ("wind-drag", &self.wind_drag),
            ("drag", &self.drag),
            ("force", &self.force),
            ("dead-time-xy", &self.dead_time_xy),
        ];
        for (key, value) in given {
            if let Some(v) = value {
                r.set(key, v)
                    .map_err(|e| CliError::Usage(format!("--{e}")))?;
            }
        }
        Ok(r)
    }
}

/// The base settings of `--config` or `--preset` (flight by default).
pub(super) fn base_settings(
    config: Option<&Path>,
    preset: Option<PresetArg>,
) -> Result<(Preset, Settings), CliError> {
    Ok(match (config, preset) {
        (Some(path), explicit) => {
            let file = crate::config::load(path)?;
            if let Some(p) = explicit
                && (p == PresetArg::Paper) != (file.preset == Preset::Paper)
            {
                return Err(CliError::Usage(format!(
                    "--preset {p:?} contradicts {} (preset = \"{}\")",
                    path.display(),
                    file.preset.name()
                )));
            }
            (file.preset, file.settings)
        }
        (None, Some(PresetArg::Paper)) => (Preset::Paper, Settings::paper()),
        (None, _) => (Preset::Flight, Settings::flight()),
    })
}

/// The scenario of `preset` with the controller of `settings`.
pub(super) fn spec_for(preset: Preset, settings: &Settings) -> SimSpec {
    let mut spec = match preset {
        Preset::Paper => SimSpec::paper(),
        Preset::Flight => SimSpec::flight(settings.controller),
    };
    spec.controller = settings.controller;
    spec
}

/// The settings and scenario the arguments describe.
pub fn scenario(args: &SimArgs) -> Result<(Settings, SimSpec, Preset), CliError> {
    let (preset, mut settings) = base_settings(args.config.as_deref(), args.preset)?;
    apply_overrides(&mut settings, &args.set)?;
    let c = &mut settings.controller;
    if let Some(ff) = args.feedforward {
        c.feedforward.structure = match ff {
            FeedforwardArg::Literal => Feedforward::Literal,
            FeedforwardArg::Pd => Feedforward::Pd,
        };
    }
    if let Some(b) = args.basis {
        c.critic.basis = match b {
            BasisArg::Gaussian => BasisKind::Gaussian,
            BasisArg::Quadratic => BasisKind::Quadratic,
            BasisArg::QuadraticAxis => BasisKind::QuadraticAxis,
        };
    }
    let mut spec = spec_for(preset, &settings);
    if args.known_drag {
        spec.controller.model.known_drag = spec.plant.drag;
    }
    spec.dt = args.dt;
    spec.duration = args.duration;
    spec.realism = args.realism.realism()?;
    spec.seed = args.realism.seed;
    if let Some(path) = &args.realism.est_error {
        let rec = crate::sim::recorded::EstimateError::read(path)
            .map_err(|e| CliError::Usage(format!("--est-error {e}")))?;
        spec.est_error = Some(std::sync::Arc::new(rec));
    }
    let (trajectory, _) = Trajectory::from_spec(&args.trajectory, &TrajectoryConfig::default())?;
    spec.trajectory = trajectory;
    spec.controller
        .validate()
        .map_err(crate::control::ControllerError::from)?;
    Ok((settings, spec, preset))
}

/// The parameter values of a run, by id, for sidecars.
pub fn settings_json(settings: &Settings) -> Value {
    let map: serde_json::Map<String, Value> = PARAMS
        .iter()
        .map(|d| (d.id.to_string(), json!((d.read)(settings))))
        .collect();
    Value::Object(map)
}

/// The realism settings of a run, for sidecars and JSON (`null` when every model is off).
fn realism_json(spec: &SimSpec) -> Value {
    let r = &spec.realism;
    if *r == crate::sim::realism::Realism::default() {
        return Value::Null;
    }
    json!({
        "seed": spec.seed,
        "rate": r.rate,
        "pos_noise": r.pos_noise,
        "vel_noise": r.vel_noise,
        "pos_gm": r.pos_gm,
        "vel_gm": r.vel_gm,
        "pos_drift": r.pos_drift,
        "est_delay": r.est_delay,
        "lag": r.lag,
        "latency_ms": r.latency_ms,
        "drop": r.drop,
        "mass_scale": r.mass_scale,
        "wind": [r.wind.x, r.wind.y, r.wind.z],
        "gust": r.gust,
        "wind_drag": r.wind_drag,
        "drag": r.drag,
        "force": r.force,
        "dead_time_xy": r.dead_time_xy,
    })
}

fn csv_path_for(base: &Path, scheme: Scheme, compare: bool) -> PathBuf {
    if !compare {
        return base.to_path_buf();
    }
    let stem = base
        .file_stem()
        .map_or_else(|| "sim".to_string(), |s| s.to_string_lossy().into_owned());
    let ext = base
        .extension()
        .map_or_else(|| "csv".to_string(), |e| e.to_string_lossy().into_owned());
    base.with_file_name(format!("{stem}-{}.{ext}", scheme.name()))
}

/// One scheme's run: metrics, and the log file written if asked.
struct SchemeRun {
    scheme: Scheme,
    metrics: Metrics,
    truth: TruthMetrics,
    logs: Vec<PathBuf>,
}

fn run_scheme(
    args: &SimArgs,
    spec: &SimSpec,
    settings: &Settings,
    scheme: Scheme,
    frame: Frame,
) -> Result<SchemeRun, CliError> {
    let cfg = spec.controller.with_scheme(scheme);
    let mut targets = Vec::new();
    if let Some(csv) = &args.csv {
        targets.push(csv_path_for(csv, scheme, args.compare));
    }
    if let Some(dir) = &args.out {
        CliError::create_dir(dir)?;
        targets.push(dir.join(format!("sim-{}.csv", scheme.name())));
    }
    let mut writers = Vec::new();
    for path in &targets {
        let mut sidecar = Sidecar::new(Source::Sim, frame, scheme.name(), settings_json(settings));
        sidecar.extra = json!({ "dt": spec.dt, "duration": spec.duration, "trajectory": args.trajectory, "known_drag": args.known_drag, "realism": realism_json(spec) });
        sidecar.write_next_to(path)?;
        writers.push(LogWriter::create(path)?);
    }
    let mut write_error = None;
    let mut write = |rec: &crate::flightlog::LogRecord| {
        for w in &mut writers {
            if let Err(e) = w.write(rec)
                && write_error.is_none()
            {
                write_error = Some(e);
            }
        }
    };
    // Without a log, no record is built at all.
    let sink: Option<&mut dyn FnMut(&crate::flightlog::LogRecord)> = if targets.is_empty() {
        None
    } else {
        Some(&mut write)
    };
    let outcome = crate::sim::run(spec, &cfg, sink)?;
    if let Some(e) = write_error {
        return Err(e.into());
    }
    for w in writers {
        w.finish()?;
    }
    Ok(SchemeRun {
        scheme,
        metrics: outcome.metrics,
        truth: outcome.truth,
        logs: targets,
    })
}

fn fmt_settle(s: &[Option<f64>; 3]) -> String {
    s.iter()
        .map(|v| v.map_or("never".to_string(), |t| format!("{t:.2}")))
        .collect::<Vec<_>>()
        .join(" / ")
}

/// The comparison table (markdown).
fn table(runs: &[SchemeRun]) -> String {
    let mut out = String::from(
        "| scheme | J | J_10 | J_e | J_v | RMS pos (m) | RMS vel (m/s) | energy | settle pos x/y/z (s) | settle vel x/y/z (s) | settle Delta x/y/z (s) | e_p final (m) |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in runs {
        let m = &r.metrics;
        out.push_str(&format!(
            "| {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.4} | {:.4} | {:.1} | {} | {} | {} | {:.3} |\n",
            r.scheme.name(),
            m.j,
            m.j_10,
            m.j_e,
            m.j_v,
            m.rms_pos,
            m.rms_vel,
            m.energy,
            fmt_settle(&m.settle_pos),
            fmt_settle(&m.settle_vel),
            fmt_settle(&m.settle_delta),
            (m.e_p_final[0].powi(2) + m.e_p_final[1].powi(2) + m.e_p_final[2].powi(2)).sqrt(),
        ));
    }
    out
}

/// Runs `fxtrack sim`.
pub fn run(args: &SimArgs) -> Result<ExitCode, CliError> {
    let (settings, spec, preset) = scenario(args)?;
    let names = || {
        Scheme::ALL
            .iter()
            .map(|s| s.name())
            .collect::<Vec<_>>()
            .join(", ")
    };
    let schemes: Vec<Scheme> = if args.compare {
        Scheme::ALL.to_vec()
    } else if let Some(name) = &args.scheme {
        vec![Scheme::from_name(name).ok_or_else(|| {
            CliError::Usage(format!("unknown scheme {name:?}; use one of {}", names()))
        })?]
    } else {
        vec![settings.controller.scheme().ok_or_else(|| {
            CliError::Usage(format!(
                "the configuration's law, observer and learner are not one named scheme: \
                 choose one with --scheme ({})",
                names()
            ))
        })?]
    };
    let frame = match spec.frame() {
        VerticalAxis::ZUp => Frame::Zup,
        VerticalAxis::ZDown => Frame::Ned,
    };
    // Each scheme is independent and deterministic, so running them on both cores gives
    // the same numbers as running them one by one.
    let workers = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(schemes.len())
        .max(1);
    let mut progress = Progress::new("sim", schemes.len() as f64);
    let mut results: Vec<Option<Result<SchemeRun, CliError>>> =
        (0..schemes.len()).map(|_| None).collect();
    let next = std::sync::atomic::AtomicUsize::new(0);
    std::thread::scope(|scope| {
        let (tx, rx) = std::sync::mpsc::channel();
        for _ in 0..workers {
            let tx = tx.clone();
            let (next, schemes, spec, settings) = (&next, &schemes, &spec, &settings);
            scope.spawn(move || {
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                    let Some(&scheme) = schemes.get(i) else { break };
                    let r = run_scheme(args, spec, settings, scheme, frame);
                    if tx.send((i, r)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        let mut done = 0.0;
        for (i, r) in rx {
            results[i] = Some(r);
            done += 1.0;
            progress.set(done);
        }
    });
    progress.finish();
    let mut runs = Vec::new();
    for r in results.into_iter().flatten() {
        runs.push(r?);
    }
    println!(
        "fxtrack sim: preset {}, frame {}, dt = {} s, {} s of `{}`{}",
        preset.name(),
        if frame == Frame::Zup { "z-up" } else { "NED" },
        spec.dt,
        spec.duration,
        args.trajectory,
        if args.known_drag { ", drag known" } else { "" }
    );
    print!("{}", table(&runs));
    if spec.realism != crate::sim::realism::Realism::default() {
        for r in &runs {
            let t = &r.truth;
            println!(
                "{}: true RMS pos {:.0}-{:.0} s {:.4} m, command smoothness {:.4} m/s^2, estimates lost {}/{}, setpoints lost {}",
                r.scheme.name(),
                spec.true_rms_window.0,
                spec.true_rms_window.1,
                t.rms_pos_true,
                t.du_rms,
                t.estimates_lost,
                t.estimates,
                t.setpoints_lost
            );
        }
    }
    let theoretical = crate::sim::metrics::theoretical_settle(
        spec.controller.observer.alpha,
        spec.controller.observer.beta,
    );
    println!("theoretical settling time (eq. 16, both stages): {theoretical:.3} s");
    if let Some(path) = &args.json {
        let schemes: serde_json::Map<String, Value> = runs
            .iter()
            .map(|r| {
                let mut m = json!(r.metrics);
                if let (Value::Object(m), Value::Object(t)) = (&mut m, json!(r.truth)) {
                    m.extend(t);
                }
                (r.scheme.name().to_string(), m)
            })
            .collect();
        let doc = json!({
            "preset": preset.name(),
            "frame": if frame == Frame::Zup { "zup" } else { "ned" },
            "dt": spec.dt,
            "duration": spec.duration,
            "trajectory": args.trajectory,
            "known_drag": args.known_drag,
            "realism": realism_json(&spec),
            "theoretical_settle": theoretical,
            "parameters": settings_json(&settings),
            "schemes": schemes,
        });
        let text = serde_json::to_string_pretty(&doc)
            .map_err(|e| CliError::Internal(format!("JSON: {e}")))?;
        std::fs::write(path, text + "\n").map_err(|e| CliError::io(path, e))?;
    }
    if let Some(dir) = &args.out {
        let mut logs = Vec::new();
        for r in &runs {
            if let Some(path) = r.logs.last() {
                let (sidecar, records) = crate::flightlog::read_log(path)?;
                logs.push((r.scheme.name().to_string(), sidecar, records));
            }
        }
        let opts = crate::report::ReportOptions {
            metrics: spec.metric_options(&spec.controller),
            title: format!("fxtrack sim ({} preset)", preset.name()),
            ..crate::report::ReportOptions::default()
        };
        let summary = crate::report::render_report(&logs, dir, &opts)?;
        println!(
            "report: {} figures, {}",
            summary.figures.len(),
            dir.join("index.html").display()
        );
    }
    Ok(ExitCode::SUCCESS)
}
