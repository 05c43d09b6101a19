//! `fxtrack tune`: chooses controller gains (a named set of real `FXT_*` parameters with
//! bounds) that minimise a robust objective over a sweep of scenarios x seeds of the offline
//! simulator, with argmin's Nelder-Mead simplex, and writes a configuration file with the
//! result and the objective before and after.
//!
//! The objective of a candidate is
//! `J = p95(true RMS position over the window, over every scenario and seed)
//!      + w * mean over the runs of (control energy / the defaults' energy in the same run)`,
//! in metres (the energy term is a ratio, so `J` of the defaults is their p95 plus `w`).
//! A failed or non-finite run makes the candidate's `J` [`FAILED`]. Each run depends only on
//! its scenario, seed and the candidate, the runs are evaluated on every core and gathered by
//! index, so `J` does not depend on the thread count. The optimiser works in coordinates
//! scaled to [0, 1] per parameter (linear or log); a point outside the box is clamped onto
//! it and pays a penalty of its distance, so the simplex comes back.
//!
//! With `--push CONNECTION` the tuned values are then set on a running fxtrack over MAVLink
//! ([`crate::params::client`]): one line per parameter (applied, refused with fxtrack's
//! reason, or unanswered) and exit status 1 unless every value was applied.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

use argmin::core::observers::{Observe, ObserverMode};
use argmin::core::{CostFunction, Executor, KV, State};
use argmin::solver::neldermead::NelderMead;

use super::CliError;
use super::sim::{PresetArg, base_settings, spec_for};
use crate::control::config::Scheme;
use crate::params::table::{ParamDef, ParamKind};
use crate::params::{Preset, Settings};
use crate::sim::SimSpec;
use crate::sim::realism::Realism;

/// The objective of a candidate with a failed or non-finite run.
pub const FAILED: f64 = 1.0e3;

/// The scenarios tuned over when none is given: nominal, estimate noise, actuation lag,
/// estimate delay, wind with gusts, and a 20 % heavier vehicle.
pub const DEFAULT_SCENARIOS: &[&str] = &[
    "nominal",
    "pos-noise=0.02,vel-noise=0.05",
    "lag=0.15",
    "est-delay=0.1",
    "wind=3,0,0,gust=1",
    "mass-scale=1.2",
];

/// `fxtrack tune`.
#[derive(Debug, clap::Args)]
pub struct TuneArgs {
    /// Built-in base (default flight; a `--config` file names its own).
    #[arg(long, value_enum)]
    pub preset: Option<PresetArg>,
    /// Configuration file whose settings are the starting point and the reference.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Scheme (default: the base's own, kf-adp for the flight preset).
    #[arg(long)]
    pub scheme: Option<String>,
    /// A parameter to tune and its bounds, `KEY=LO:HI` or `KEY=LO:HI:log` (log-scaled
    /// search, LO > 0). Keys as for `sim --set`; real-valued parameters only. Repeatable.
    #[arg(long = "param", value_name = "KEY=LO:HI[:log]", required = true)]
    pub params: Vec<String>,
    /// Seeds: `A..B` (inclusive), `A`, or a comma list of both (default 1..8).
    #[arg(long, default_value = "1..8")]
    pub seeds: String,
    /// A scenario as for `sweep --scenario`. Repeatable; default: nominal,
    /// pos-noise=0.02,vel-noise=0.05, lag=0.15, est-delay=0.1, wind=3,0,0,gust=1 and
    /// mass-scale=1.2.
    #[arg(long = "scenario", value_name = "KEY=VALUE,...")]
    pub scenarios: Vec<String>,
    /// How each run is simulated (as for `fxtrack sweep`).
    #[command(flatten)]
    pub run: super::sweep::RunOptions,
    /// Weight `w` of the mean control-energy ratio to the defaults' (m per unit ratio).
    #[arg(long, default_value_t = 0.05)]
    pub energy_weight: f64,
    /// Nelder-Mead iterations.
    #[arg(long, default_value_t = 40)]
    pub iterations: u64,
    /// Worker threads (default: every core).
    #[arg(short = 'j', long)]
    pub jobs: Option<usize>,
    /// The configuration file written.
    #[arg(long, default_value = "tuned.toml")]
    pub out: PathBuf,
    /// Then set the tuned values on a running fxtrack over MAVLink: PARAM_SET to component
    /// 191, each echo checked, e.g. `udpout:127.0.0.1:14551` for a service started with
    /// `--gcs udpin:0.0.0.0:14551`. Exit status 1 if any value is refused or unanswered.
    #[arg(long, value_name = "CONNECTION")]
    pub push: Option<String>,
    /// Seconds to wait for fxtrack's heartbeat with `--push`.
    #[arg(long, default_value_t = 10.0, requires = "push")]
    pub push_wait: f64,
}

/// A parameter to tune.
#[derive(Debug, Clone, Copy)]
pub struct Bound {
    /// The parameter.
    pub def: &'static ParamDef,
    /// Lower bound.
    pub lo: f64,
    /// Upper bound.
    pub hi: f64,
    /// Search in log scale.
    pub log: bool,
}

impl Bound {
    /// The value at scaled coordinate `x` (clamped to [0, 1]).
    pub fn value(&self, x: f64) -> f64 {
        let x = x.clamp(0.0, 1.0);
        if self.log {
            (self.lo.ln() + x * (self.hi.ln() - self.lo.ln())).exp()
        } else {
            self.lo + x * (self.hi - self.lo)
        }
    }

    /// The scaled coordinate of `v` (clamped into the bounds).
    pub fn coord(&self, v: f64) -> f64 {
        let v = v.clamp(self.lo, self.hi);
        if self.log {
            (v.ln() - self.lo.ln()) / (self.hi.ln() - self.lo.ln())
        } else {
            (v - self.lo) / (self.hi - self.lo)
        }
    }
}

/// Parses `KEY=LO:HI[:log]`.
pub fn parse_bound(text: &str) -> Result<Bound, CliError> {
    let bad = |why: String| CliError::Usage(format!("--param {text:?}: {why}"));
    let (key, range) = text
        .split_once('=')
        .ok_or_else(|| bad("expected KEY=LO:HI or KEY=LO:HI:log".into()))?;
    let (_, def) = super::resolve_key(key.trim())?;
    if def.kind != ParamKind::Real {
        return Err(bad(format!(
            "{} is {}, only real-valued parameters can be tuned",
            def.id,
            def.kind.name()
        )));
    }
    let parts: Vec<&str> = range.split(':').map(str::trim).collect();
    let log = match parts.as_slice() {
        [_, _] => false,
        [_, _, "log"] => true,
        [_, _, other] => return Err(bad(format!("{other:?} is not `log`"))),
        _ => return Err(bad("expected LO:HI or LO:HI:log".into())),
    };
    let num = |s: &str| {
        s.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| bad(format!("{s:?} is not a number")))
    };
    let (lo, hi) = (num(parts[0])?, num(parts[1])?);
    if lo >= hi {
        return Err(bad(format!("LO {lo} must be below HI {hi}")));
    }
    for v in [lo, hi] {
        def.check(v).map_err(|e| {
            bad(format!(
                "{v} is outside what {} accepts ({e}; range {} to {})",
                def.id, def.min, def.max
            ))
        })?;
    }
    if log && lo <= 0.0 {
        return Err(bad("a log-scaled range needs LO > 0".into()));
    }
    Ok(Bound { def, lo, hi, log })
}

/// The tuning problem: the runs of one candidate and the reference energies.
#[derive(Debug, Clone)]
pub struct Problem {
    /// The base settings (the defaults the candidates change).
    pub base: Settings,
    /// The base preset.
    pub preset: Preset,
    /// The scheme flown (None: the base's own controller configuration).
    pub scheme: Option<Scheme>,
    /// The parameters tuned.
    pub bounds: Vec<Bound>,
    /// Scenarios (text, realism).
    pub scenarios: Vec<(String, Realism)>,
    /// Seeds.
    pub seeds: Vec<u64>,
    /// The run template (duration, step, trajectory, window).
    pub template: SimSpec,
    /// Energy weight `w`.
    pub energy_weight: f64,
    /// Worker threads.
    pub jobs: usize,
    /// The defaults' energy per run (run order: scenario, then seed).
    pub reference_energy: Vec<f64>,
}

/// One candidate's figures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Evaluation {
    /// The objective `J`.
    pub objective: f64,
    /// p95 of the true RMS position error, m (NaN when a run failed).
    pub p95_rms: f64,
    /// Mean energy ratio to the defaults' (NaN when a run failed or without reference).
    pub energy_ratio: f64,
    /// Runs that failed.
    pub failed: usize,
}

impl Problem {
    /// Builds the problem from the arguments and runs the defaults once for the reference.
    pub fn from_args(args: &TuneArgs) -> Result<Self, CliError> {
        let (preset, base) = base_settings(args.config.as_deref(), args.preset)?;
        let mut bounds: Vec<Bound> = Vec::new();
        for p in &args.params {
            let b = parse_bound(p)?;
            if bounds.iter().any(|o| o.def.id == b.def.id) {
                return Err(CliError::Usage(format!(
                    "--param: {} given twice",
                    b.def.id
                )));
            }
            bounds.push(b);
        }
        let scheme = match &args.scheme {
            None => None,
            Some(name) => Some(Scheme::from_name(name.trim()).ok_or_else(|| {
                CliError::Usage(format!(
                    "--scheme: unknown scheme {name:?}; use one of {}",
                    Scheme::ALL
                        .iter()
                        .map(|s| s.name())
                        .collect::<Vec<_>>()
                        .join(", ")
                ))
            })?),
        };
        let seeds = super::sweep::parse_seeds(&args.seeds)?;
        let texts: Vec<String> = if args.scenarios.is_empty() {
            DEFAULT_SCENARIOS.iter().map(|s| s.to_string()).collect()
        } else {
            args.scenarios.clone()
        };
        let super::sweep::ResolvedRuns {
            scenarios,
            window,
            trajectory,
        } = args.run.resolve(&texts)?;
        if !(args.energy_weight.is_finite() && args.energy_weight >= 0.0) {
            return Err(CliError::Usage(format!(
                "--energy-weight {}: must be >= 0",
                args.energy_weight
            )));
        }
        let mut template = spec_for(preset, &base);
        template.dt = args.run.dt;
        template.duration = args.run.duration;
        template.trajectory = trajectory;
        template.true_rms_window = window;
        let jobs = match args.jobs {
            Some(0) => return Err(CliError::Usage("--jobs must be at least 1".into())),
            Some(j) => j,
            None => std::thread::available_parallelism().map_or(1, |n| n.get()),
        };
        let mut problem = Problem {
            base,
            preset,
            scheme,
            bounds,
            scenarios,
            seeds,
            template,
            energy_weight: args.energy_weight,
            jobs,
            reference_energy: Vec::new(),
        };
        let reference = problem.runs(&problem.base)?;
        if let Some(i) = reference.iter().position(|r| r.is_none()) {
            return Err(CliError::Usage(format!(
                "the defaults fail in run {i} (scenario {:?}, seed {}); no reference to tune against",
                problem.scenarios[i / problem.seeds.len()].0,
                problem.seeds[i % problem.seeds.len()]
            )));
        }
        problem.reference_energy = reference.iter().flatten().map(|r| r.1).collect();
        Ok(problem)
    }

    /// The settings of scaled point `x`, and its distance outside the unit box.
    pub fn settings_at(&self, x: &[f64]) -> (Settings, f64) {
        let mut s = self.base;
        let mut outside = 0.0;
        for (b, &xi) in self.bounds.iter().zip(x) {
            outside += (xi - xi.clamp(0.0, 1.0)).abs();
            (b.def.write)(&mut s, b.value(xi));
        }
        (s, outside)
    }

    /// The scaled point of the base settings (each value clamped into its bounds).
    pub fn start(&self) -> Vec<f64> {
        self.bounds
            .iter()
            .map(|b| b.coord((b.def.read)(&self.base)))
            .collect()
    }

    /// (true RMS, energy) of every run with `settings`, in run order; None: failed.
    pub fn runs(&self, settings: &Settings) -> Result<Vec<Option<(f64, f64)>>, CliError> {
        settings
            .controller
            .validate()
            .map_err(crate::control::ControllerError::from)?;
        let mut spec = self.template.clone();
        spec.controller = settings.controller;
        let cfg = match self.scheme {
            Some(s) => settings.controller.with_scheme(s),
            None => settings.controller,
        };
        let total = self.scenarios.len() * self.seeds.len();
        let next = AtomicUsize::new(0);
        let results: Mutex<Vec<Option<(f64, f64)>>> = Mutex::new(vec![None; total]);
        std::thread::scope(|scope| {
            for _ in 0..self.jobs.min(total).max(1) {
                scope.spawn(|| {
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        if i >= total {
                            break;
                        }
                        let mut spec = spec.clone();
                        spec.realism = self.scenarios[i / self.seeds.len()].1;
                        spec.seed = self.seeds[i % self.seeds.len()];
                        let r = crate::sim::run(&spec, &cfg, None).ok().and_then(|o| {
                            let (rms, e) = (o.truth.rms_pos_true, o.metrics.energy);
                            (rms.is_finite() && e.is_finite()).then_some((rms, e))
                        });
                        // A worker that panicked poisons the lock; the scope re-raises it.
                        if let Ok(mut v) = results.lock() {
                            v[i] = r;
                        }
                    }
                });
            }
        });
        results
            .into_inner()
            .map_err(|_| CliError::Internal("a simulation worker panicked".into()))
    }

    /// Evaluates `settings`.
    pub fn evaluate(&self, settings: &Settings) -> Evaluation {
        let runs = match self.runs(settings) {
            Ok(r) => r,
            Err(_) => {
                return Evaluation {
                    objective: FAILED,
                    p95_rms: f64::NAN,
                    energy_ratio: f64::NAN,
                    failed: self.scenarios.len() * self.seeds.len(),
                };
            }
        };
        let failed = runs.iter().filter(|r| r.is_none()).count();
        if failed > 0 {
            return Evaluation {
                objective: FAILED,
                p95_rms: f64::NAN,
                energy_ratio: f64::NAN,
                failed,
            };
        }
        let ok: Vec<(f64, f64)> = runs.into_iter().flatten().collect();
        let mut rms: Vec<f64> = ok.iter().map(|r| r.0).collect();
        rms.sort_by(f64::total_cmp);
        let p95 = super::sweep::percentile(&rms, 95.0);
        let ratio = if self.reference_energy.len() == ok.len() {
            ok.iter()
                .zip(&self.reference_energy)
                .map(|(r, e0)| r.1 / e0.max(1e-12))
                .sum::<f64>()
                / ok.len() as f64
        } else {
            f64::NAN
        };
        let energy_term = if ratio.is_nan() {
            0.0
        } else {
            self.energy_weight * ratio
        };
        Evaluation {
            objective: p95 + energy_term,
            p95_rms: p95,
            energy_ratio: ratio,
            failed: 0,
        }
    }
}

/// The argmin cost function: `J` of the clamped point plus the out-of-box penalty.
struct Cost {
    problem: Arc<Problem>,
    evaluations: Arc<AtomicUsize>,
}

impl CostFunction for Cost {
    type Param = Vec<f64>;
    type Output = f64;

    fn cost(&self, x: &Vec<f64>) -> Result<f64, argmin::core::Error> {
        self.evaluations.fetch_add(1, Ordering::Relaxed);
        let (settings, outside) = self.problem.settings_at(x);
        Ok(self.problem.evaluate(&settings).objective + outside)
    }
}

/// Progress on stderr: iteration, best objective, evaluations so far.
struct Progress {
    evaluations: Arc<AtomicUsize>,
    iterations: u64,
}

impl<I: State<Float = f64>> Observe<I> for Progress {
    fn observe_iter(&mut self, state: &I, _kv: &KV) -> Result<(), argmin::core::Error> {
        eprintln!(
            "tune: iteration {}/{}, best J {:.5}, {} evaluations",
            state.get_iter(),
            self.iterations,
            state.get_best_cost(),
            self.evaluations.load(Ordering::Relaxed)
        );
        Ok(())
    }
}

/// The result of a tuning.
#[derive(Debug, Clone)]
pub struct Tuned {
    /// The tuned values, by parameter, in `--param` order.
    pub values: Vec<(&'static ParamDef, f64)>,
    /// The defaults' evaluation.
    pub before: Evaluation,
    /// The tuned evaluation.
    pub after: Evaluation,
    /// Objective evaluations spent.
    pub evaluations: usize,
}

/// Runs Nelder-Mead from the base settings for `iterations` iterations.
pub fn optimise(problem: Problem, iterations: u64) -> Result<Tuned, CliError> {
    let problem = Arc::new(problem);
    let before = problem.evaluate(&problem.base);
    let x0 = problem.start();
    // The initial simplex: the start and one step of a quarter of the range along each axis
    // (inward when the start is in the upper part of the range).
    let mut simplex = vec![x0.clone()];
    for i in 0..x0.len() {
        let mut v = x0.clone();
        v[i] += if x0[i] > 0.5 { -0.25 } else { 0.25 };
        simplex.push(v);
    }
    let failed = |e: argmin::core::Error| CliError::Internal(format!("optimiser: {e}"));
    let solver = NelderMead::new(simplex)
        .with_sd_tolerance(1e-6)
        .map_err(failed)?;
    let evaluations = Arc::new(AtomicUsize::new(0));
    let cost = Cost {
        problem: Arc::clone(&problem),
        evaluations: Arc::clone(&evaluations),
    };
    let result = Executor::new(cost, solver)
        .configure(|s| s.max_iters(iterations))
        .add_observer(
            Progress {
                evaluations: Arc::clone(&evaluations),
                iterations,
            },
            ObserverMode::Always,
        )
        .run()
        .map_err(failed)?;
    let best = result
        .state()
        .get_best_param()
        .cloned()
        .unwrap_or_else(|| x0.clone());
    // Never hand back something worse than the start.
    let (settings, _) = problem.settings_at(&best);
    let mut after = problem.evaluate(&settings);
    let mut chosen = settings;
    if after.objective >= before.objective {
        after = before;
        chosen = problem.base;
    }
    let values = problem
        .bounds
        .iter()
        .map(|b| (b.def, (b.def.read)(&chosen)))
        .collect();
    Ok(Tuned {
        values,
        before,
        after,
        evaluations: evaluations.load(Ordering::Relaxed),
    })
}

fn describe(e: &Evaluation) -> String {
    if e.failed > 0 {
        format!("J = {:.5} ({} runs failed)", e.objective, e.failed)
    } else {
        format!(
            "J = {:.5} (p95 true RMS {:.4} m, energy ratio {:.3})",
            e.objective, e.p95_rms, e.energy_ratio
        )
    }
}

/// The configuration file: a comment block with the objective, the preset and the tuned
/// keys in their sections.
pub fn config_text(problem: &Problem, tuned: &Tuned, command: &str) -> String {
    let mut out = String::new();
    out.push_str("# Written by `fxtrack tune`; load with --config, or copy the keys into yours.\n");
    out.push_str(&format!("# command: {command}\n"));
    out.push_str(&format!(
        "# objective: p95 over {} scenarios x {} seeds of the true RMS position error in the window\n",
        problem.scenarios.len(),
        problem.seeds.len()
    ));
    out.push_str(&format!(
        "#   + {} x mean control-energy ratio to the defaults'\n",
        problem.energy_weight
    ));
    out.push_str(&format!(
        "# scenarios: {}\n",
        problem
            .scenarios
            .iter()
            .map(|(t, _)| t.as_str())
            .collect::<Vec<_>>()
            .join("; ")
    ));
    out.push_str(&format!(
        "# before (defaults): {}\n",
        describe(&tuned.before)
    ));
    out.push_str(&format!(
        "# after (tuned):     {}\n",
        describe(&tuned.after)
    ));
    out.push_str(&format!("# evaluations: {}\n", tuned.evaluations));
    for (def, v) in &tuned.values {
        out.push_str(&format!(
            "# {} ({}): {} -> {}\n",
            def.id,
            def.key,
            (def.read)(&problem.base),
            v
        ));
    }
    out.push_str(&format!("\npreset = \"{}\"\n", problem.preset.name()));
    let mut sections: Vec<(&str, Vec<(&str, f64)>)> = Vec::new();
    for (def, v) in &tuned.values {
        let (section, name) = def.key.split_once('.').unwrap_or(("", def.key));
        match sections.iter_mut().find(|(s, _)| *s == section) {
            Some((_, keys)) => keys.push((name, *v)),
            None => sections.push((section, vec![(name, *v)])),
        }
    }
    for (section, keys) in sections {
        out.push_str(&format!("\n[{section}]\n"));
        for (name, v) in keys {
            // `{:?}` keeps a decimal point (TOML float) and every digit.
            out.push_str(&format!("{name} = {v:?}\n"));
        }
    }
    out
}

/// Sets `values` on the fxtrack reached over `connection` and prints one line per
/// parameter (stdout) and a summary; returns true when every value was applied. An error
/// when the connection cannot be used or fxtrack's heartbeat never comes.
pub fn push_values(
    connection: &str,
    values: &[(&'static ParamDef, f64)],
    heartbeat_wait: std::time::Duration,
) -> Result<bool, CliError> {
    use crate::params::client::{PushConfig, Wanted, push};
    let items = values
        .iter()
        .map(|(def, v)| Wanted::param(def, *v))
        .collect::<Result<Vec<_>, _>>()?;
    let config = PushConfig {
        heartbeat_wait,
        ..PushConfig::default()
    };
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| CliError::io("tokio runtime", e))?;
    let report = rt.block_on(push(connection, items, config))?;
    println!(
        "push: fxtrack is system {} on {connection}",
        report.system_id
    );
    for r in &report.results {
        println!("push: {}", r.line());
    }
    let failed = report.failed();
    println!(
        "push: {} of {} applied{}",
        report.results.len() - failed,
        report.results.len(),
        if failed > 0 {
            format!(", {failed} FAILED")
        } else {
            String::new()
        }
    );
    Ok(failed == 0)
}

/// Checks a `--push` connection string and wait before any work.
fn check_push(args: &TuneArgs) -> Result<(), CliError> {
    if let Some(c) = &args.push {
        crate::link::parse_endpoint(c, None)
            .map_err(|e| CliError::Usage(format!("--push: {e}")))?;
        if !(args.push_wait.is_finite() && args.push_wait > 0.0 && args.push_wait <= 3600.0) {
            return Err(CliError::Usage(format!(
                "--push-wait {}: must be in (0, 3600] s",
                args.push_wait
            )));
        }
    }
    Ok(())
}

/// Runs `fxtrack tune`.
pub fn run(args: &TuneArgs) -> Result<ExitCode, CliError> {
    let started = std::time::Instant::now();
    check_push(args)?;
    let problem = Problem::from_args(args)?;
    eprintln!(
        "tune: {} parameters, {} scenarios x {} seeds = {} runs per evaluation, {} threads",
        problem.bounds.len(),
        problem.scenarios.len(),
        problem.seeds.len(),
        problem.scenarios.len() * problem.seeds.len(),
        problem.jobs
    );
    let tuned = optimise(problem.clone(), args.iterations)?;
    let command: Vec<String> = std::env::args().collect();
    let text = config_text(&problem, &tuned, &command.join(" "));
    std::fs::write(&args.out, &text).map_err(|e| CliError::io(&args.out, e))?;
    println!("before (defaults): {}", describe(&tuned.before));
    println!("after (tuned):     {}", describe(&tuned.after));
    for (def, v) in &tuned.values {
        println!("{} = {v}", def.id);
    }
    eprintln!(
        "tune: {} evaluations in {:.1} s; wrote {}",
        tuned.evaluations,
        started.elapsed().as_secs_f64(),
        args.out.display()
    );
    if let Some(connection) = &args.push {
        let wait = std::time::Duration::from_secs_f64(args.push_wait);
        if !push_values(connection, &tuned.values, wait)? {
            return Ok(ExitCode::FAILURE);
        }
    }
    Ok(ExitCode::SUCCESS)
}
