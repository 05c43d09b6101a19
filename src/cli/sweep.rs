//! `fxtrack sweep`: Monte Carlo and grid runs of the offline simulator over schemes x
//! parameter settings x scenarios x seeds, on every core, one JSON line per run and a
//! p50 / p95 / worst summary; `--shard K/N` runs a deterministic slice for a batch system,
//! and `fxtrack sweep merge` joins the slices.
//!
//! Determinism: a run depends only on its scheme, setting, scenario and seed, the runs are
//! numbered in one fixed order (scheme, setting, scenario, seed, the last varying fastest),
//! and the lines are written in that order whatever the thread count, so `-j1` and `-j2`
//! write the same bytes, and merging the shards of a sweep gives the unsharded file.

use std::collections::{BTreeMap, BTreeSet};
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::CliError;
use super::sim::{PresetArg, base_settings, spec_for};
use crate::control::config::Scheme;
use crate::params::Settings;
use crate::sim::SimSpec;
use crate::sim::realism::Realism;
use crate::trajectory::Trajectory;
use crate::trajectory_config::TrajectoryConfig;

/// How every run of a sweep (or of `fxtrack tune`) is simulated: estimate rate, reference,
/// length, integration step and the window of the true RMS error.
#[derive(Debug, Clone, clap::Args)]
pub struct RunOptions {
    /// Estimate rate of every run, Hz, unless a scenario sets `rate`; `off`: one estimate
    /// per integration step.
    #[arg(long, default_value = "50")]
    pub rate: String,
    /// Reference: paper, hover, circle, figure8 or csv:FILE.
    #[arg(long, default_value = "paper")]
    pub trajectory: String,
    /// Simulated time per run, s.
    #[arg(long, default_value_t = 20.0)]
    pub duration: f64,
    /// Integration step, s.
    #[arg(long, default_value_t = 0.001)]
    pub dt: f64,
    /// Window of the true RMS position error, `A,B` s.
    #[arg(long, default_value = "6,20")]
    pub window: String,
}

/// Run options resolved: the scenarios with their realism, the RMS window and the reference.
pub(crate) struct ResolvedRuns {
    pub scenarios: Vec<(String, Realism)>,
    pub window: (f64, f64),
    pub trajectory: Trajectory,
}

impl RunOptions {
    /// Checks the options and builds every scenario of `texts` on top of the common rate.
    pub(crate) fn resolve(&self, texts: &[String]) -> Result<ResolvedRuns, CliError> {
        let mut base_realism = Realism::default();
        if self.rate.trim() != "off" {
            base_realism
                .set("rate", &self.rate)
                .map_err(|e| CliError::Usage(format!("--{e}")))?;
        }
        let mut scenarios: Vec<(String, Realism)> = Vec::new();
        for text in texts {
            let mut r = base_realism;
            r.apply_scenario(text)
                .map_err(|e| CliError::Usage(format!("--scenario {text:?}: {e}")))?;
            crate::sim::steps_per_estimate(self.dt, r.rate)
                .map_err(|e| CliError::Usage(format!("--scenario {text:?}: {e}")))?;
            if scenarios.iter().any(|(t, _)| t == text) {
                return Err(CliError::Usage(format!("--scenario {text:?} given twice")));
            }
            scenarios.push((text.clone(), r));
        }
        let window = match self
            .window
            .split_once(',')
            .map(|(a, b)| (a.trim().parse::<f64>(), b.trim().parse::<f64>()))
        {
            Some((Ok(a), Ok(b))) if a.is_finite() && b.is_finite() && a <= b => (a, b),
            _ => {
                return Err(CliError::Usage(format!(
                    "--window {:?}: expected A,B seconds with A <= B",
                    self.window
                )));
            }
        };
        if !(self.dt.is_finite()
            && self.dt > 0.0
            && self.duration.is_finite()
            && self.duration > 0.0)
        {
            return Err(CliError::Usage(format!(
                "--dt {} / --duration {}: both must be positive",
                self.dt, self.duration
            )));
        }
        let (trajectory, _) =
            Trajectory::from_spec(&self.trajectory, &TrajectoryConfig::default())?;
        Ok(ResolvedRuns {
            scenarios,
            window,
            trajectory,
        })
    }
}

/// `fxtrack sweep`.
#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct SweepArgs {
    /// `merge`: join shard files.
    #[command(subcommand)]
    pub command: Option<SweepCommand>,
    /// Built-in base (default flight; a `--config` file names its own).
    #[arg(long, value_enum)]
    pub preset: Option<PresetArg>,
    /// Configuration file for the controller settings.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Schemes, comma-separated, or `all` (default: the configuration's; kf-adp in the flight
    /// defaults).
    #[arg(long)]
    pub scheme: Option<String>,
    /// A parameter and its values, `KEY=V1,V2,...` (one value: fixed for every run; more:
    /// one grid axis). Keys as for `sim --set`. Repeatable.
    #[arg(long = "set", value_name = "KEY=V1,V2,...")]
    pub set: Vec<String>,
    /// Seeds: `A..B` (inclusive), `A`, or a comma list of both (`1..10,42`) (default 1).
    #[arg(long)]
    pub seeds: Option<String>,
    /// A scenario: realism options `key=value,...` with the names of the `sim` options
    /// (`pos-noise=0.02,vel-noise=0.05`, `lag=0.15`, `wind=3,0,0,gust=1`), or `nominal`.
    /// Repeatable; default one nominal scenario.
    #[arg(long = "scenario", value_name = "KEY=VALUE,...")]
    pub scenarios: Vec<String>,
    /// How each run is simulated.
    #[command(flatten)]
    pub run: RunOptions,
    /// Worker threads (default: every core).
    #[arg(short = 'j', long)]
    pub jobs: Option<usize>,
    /// Run only slice K of N (1-based): the runs whose number is K-1 modulo N.
    #[arg(long, value_name = "K/N")]
    pub shard: Option<String>,
    /// JSON Lines output, one line per run.
    #[arg(long, default_value = "sweep.jsonl")]
    pub out: PathBuf,
    /// A TOML grid file: `scheme = [...]`, `seeds = "1..20"`, `scenario = [...]` and a
    /// `[set]` table of `KEY = [values]`; its scenarios and sets add to the command line's,
    /// and `scheme` or `seeds` may be given in one place only.
    #[arg(long, value_name = "FILE")]
    pub grid: Option<PathBuf>,
}

/// The grid file of `--grid`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridFile {
    /// Schemes.
    pub scheme: Option<Vec<String>>,
    /// Seeds, as for `--seeds`.
    pub seeds: Option<String>,
    /// Scenarios, as for `--scenario`.
    #[serde(default)]
    pub scenario: Vec<String>,
    /// Parameters and their values.
    #[serde(default)]
    pub set: BTreeMap<String, Vec<toml::Value>>,
}

/// The grid of the command line and `--grid` together: (schemes, seeds, sets, scenarios).
fn combined(args: &SweepArgs) -> Result<(String, String, Vec<String>, Vec<String>), CliError> {
    let file = match &args.grid {
        None => GridFile::default(),
        Some(path) => {
            let text = std::fs::read_to_string(path).map_err(|e| CliError::io(path, e))?;
            toml::from_str(&text)
                .map_err(|e| CliError::Usage(format!("--grid {}: {e}", path.display())))?
        }
    };
    let once =
        |name: &str, cli: &Option<String>, file: Option<String>, default: &str| match (cli, file) {
            (Some(_), Some(_)) => Err(CliError::Usage(format!(
                "--{name} is given both on the command line and in the --grid file"
            ))),
            (Some(c), None) => Ok(c.clone()),
            (None, Some(f)) => Ok(f),
            (None, None) => Ok(default.to_string()),
        };
    let schemes = once("scheme", &args.scheme, file.scheme.map(|v| v.join(",")), "")?;
    let seeds = once("seeds", &args.seeds, file.seeds, "1")?;
    let mut sets = args.set.clone();
    for (key, values) in &file.set {
        let text: Vec<String> = values
            .iter()
            .map(|v| match v {
                toml::Value::String(s) => s.clone(),
                other => other.to_string(),
            })
            .collect();
        if text.is_empty() {
            return Err(CliError::Usage(format!(
                "--grid: [set] {key} has no values"
            )));
        }
        sets.push(format!("{key}={}", text.join(",")));
    }
    let mut scenarios = args.scenarios.clone();
    scenarios.extend(file.scenario.iter().cloned());
    Ok((schemes, seeds, sets, scenarios))
}

/// Subcommands of `fxtrack sweep`.
#[derive(Debug, clap::Subcommand)]
pub enum SweepCommand {
    /// Join the shard files of one sweep (refuses overlapping or missing runs) and print
    /// the summary.
    Merge {
        /// The shard files (JSON Lines written by `fxtrack sweep --shard`).
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// The merged output.
        #[arg(long, default_value = "sweep.jsonl")]
        out: PathBuf,
    },
}

/// One run's line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunLine {
    /// Fingerprint of the sweep definition (shards of different sweeps never merge).
    pub sweep: String,
    /// Run number, 0-based, in the sweep's fixed order.
    pub run: usize,
    /// Number of runs in the whole sweep.
    pub of: usize,
    /// Scheme.
    pub scheme: String,
    /// The grid setting, `KEY=VALUE ...` as given (empty: none).
    pub setting: String,
    /// The swept parameters' values, by id.
    pub params: BTreeMap<String, f64>,
    /// Scenario text.
    pub scenario: String,
    /// Seed.
    pub seed: u64,
    /// True RMS position error over the window, m.
    pub rms_pos_true: Option<f64>,
    /// Control energy `int |u|^2 dt`.
    pub energy: Option<f64>,
    /// Command smoothness: RMS of the change of the command per control step, m/s^2.
    pub du_rms: Option<f64>,
    /// The paper's cost `J`.
    #[serde(rename = "J")]
    pub j: Option<f64>,
    /// RMS of the estimated position error over the whole run, m.
    pub rms_pos_est: Option<f64>,
    /// Estimates lost.
    pub estimates_lost: Option<u64>,
    /// Setpoints lost.
    pub setpoints_lost: Option<u64>,
    /// Why the run failed (the metrics are then null).
    pub error: Option<String>,
}

/// Parses a seed list: `A..B` inclusive, `A`, comma lists of both.
pub fn parse_seeds(text: &str) -> Result<Vec<u64>, CliError> {
    let bad = |why: String| CliError::Usage(format!("--seeds {text:?}: {why}"));
    let mut seeds = Vec::new();
    for part in text.split(',').map(str::trim) {
        let num = |s: &str| {
            s.trim()
                .parse::<u64>()
                .map_err(|_| bad(format!("{s:?} is not a whole number >= 0")))
        };
        match part.split_once("..") {
            Some((a, b)) => {
                let (a, b) = (num(a)?, num(b.trim_start_matches('='))?);
                if a > b {
                    return Err(bad(format!("empty range {a}..{b}")));
                }
                if b - a >= 10_000_000 {
                    return Err(bad("more than 10 million seeds".into()));
                }
                seeds.extend(a..=b);
            }
            None => seeds.push(num(part)?),
        }
    }
    let mut seen = BTreeSet::new();
    if let Some(d) = seeds.iter().find(|s| !seen.insert(**s)) {
        return Err(bad(format!("seed {d} appears twice")));
    }
    Ok(seeds)
}

/// Parses `K/N` (1 <= K <= N).
pub fn parse_shard(text: &str) -> Result<(usize, usize), CliError> {
    let bad = || CliError::Usage(format!("--shard {text:?}: expected K/N with 1 <= K <= N"));
    let (k, n) = text.split_once('/').ok_or_else(bad)?;
    let (k, n) = (
        k.trim().parse::<usize>().map_err(|_| bad())?,
        n.trim().parse::<usize>().map_err(|_| bad())?,
    );
    if k == 0 || k > n {
        return Err(bad());
    }
    Ok((k, n))
}

fn parse_schemes(text: &str) -> Result<Vec<Scheme>, CliError> {
    if text.trim() == "all" {
        return Ok(Scheme::ALL.to_vec());
    }
    let mut out = Vec::new();
    for name in text.split(',').map(str::trim) {
        let s = Scheme::from_name(name).ok_or_else(|| {
            CliError::Usage(format!(
                "--scheme: unknown scheme {name:?}; use all or some of {}",
                Scheme::ALL
                    .iter()
                    .map(|s| s.name())
                    .collect::<Vec<_>>()
                    .join(", ")
            ))
        })?;
        if out.contains(&s) {
            return Err(CliError::Usage(format!("--scheme: {name} appears twice")));
        }
        out.push(s);
    }
    Ok(out)
}

/// One grid setting: the `KEY=VALUE` overrides and the settings they give.
#[derive(Debug, Clone)]
struct Setting {
    label: String,
    params: BTreeMap<String, f64>,
    settings: Settings,
}

/// The grid of `--set` options: fixed overrides and the cartesian product of the axes.
fn grid(base: &Settings, sets: &[String]) -> Result<Vec<Setting>, CliError> {
    let mut fixed = Vec::new();
    let mut axes: Vec<(String, &'static str, Vec<String>)> = Vec::new();
    for s in sets {
        let (key, values) = s
            .split_once('=')
            .ok_or_else(|| CliError::Usage(format!("--set {s:?}: expected KEY=V1,V2,...")))?;
        let (_, def) = super::resolve_key(key.trim())?;
        let values: Vec<String> = values.split(',').map(|v| v.trim().to_string()).collect();
        if values.iter().any(String::is_empty) {
            return Err(CliError::Usage(format!("--set {s:?}: an empty value")));
        }
        if fixed
            .iter()
            .chain(axes.iter().map(|(k, _, _)| k))
            .any(|k: &String| k == def.id)
        {
            return Err(CliError::Usage(format!("--set: {} given twice", def.id)));
        }
        if values.len() == 1 {
            fixed.push(def.id.to_string());
            fixed.push(values[0].clone());
        } else {
            let mut seen = BTreeSet::new();
            if let Some(d) = values.iter().find(|v| !seen.insert(v.as_str())) {
                return Err(CliError::Usage(format!(
                    "--set {s:?}: value {d} appears twice"
                )));
            }
            axes.push((def.id.to_string(), def.id, values));
        }
    }
    let fixed: Vec<String> = fixed
        .chunks(2)
        .map(|kv| format!("{}={}", kv[0], kv[1]))
        .collect();
    let mut base = *base;
    super::apply_overrides(&mut base, &fixed)?;
    // Cartesian product, the last axis varying fastest.
    let mut combos: Vec<Vec<(String, String)>> = vec![Vec::new()];
    for (key, _, values) in &axes {
        combos = combos
            .into_iter()
            .flat_map(|c| {
                values.iter().map(move |v| {
                    let mut c = c.clone();
                    c.push((key.clone(), v.clone()));
                    c
                })
            })
            .collect();
    }
    combos
        .into_iter()
        .map(|combo| {
            let overrides: Vec<String> = combo.iter().map(|(k, v)| format!("{k}={v}")).collect();
            let mut settings = base;
            super::apply_overrides(&mut settings, &overrides)?;
            settings
                .controller
                .validate()
                .map_err(crate::control::ControllerError::from)?;
            let params = axes
                .iter()
                .map(|(_, id, _)| {
                    let (_, def) = super::resolve_key(id)?;
                    Ok((id.to_string(), (def.read)(&settings)))
                })
                .collect::<Result<_, CliError>>()?;
            Ok(Setting {
                label: overrides.join(" "),
                params,
                settings,
            })
        })
        .collect()
}

/// One run of the sweep.
#[derive(Debug, Clone)]
struct RunSpec {
    index: usize,
    scheme: Scheme,
    setting: usize,
    scenario: usize,
    seed: u64,
}

/// The whole sweep, checked.
struct Plan {
    fingerprint: String,
    schemes: Vec<Scheme>,
    settings: Vec<Setting>,
    scenarios: Vec<(String, Realism)>,
    seeds: Vec<u64>,
    specs: Vec<SimSpec>,
    total: usize,
}

fn fnv(bytes: &[u8], mut h: u64) -> u64 {
    for b in bytes {
        h = (h ^ u64::from(*b)).wrapping_mul(0x0000_0100_0000_01B3);
    }
    h
}

fn plan(args: &SweepArgs) -> Result<Plan, CliError> {
    let (preset, base) = base_settings(args.config.as_deref(), args.preset)?;
    let (scheme_text, seed_text, sets, scenario_texts) = combined(args)?;
    // No scheme named: the configuration's own (kf-adp in the flight defaults).
    let schemes = if scheme_text.is_empty() {
        vec![base.controller.scheme().ok_or_else(|| {
            CliError::Usage(
                "the configuration's law, observer and learner are not one named scheme: \
                 choose with --scheme"
                    .to_string(),
            )
        })?]
    } else {
        parse_schemes(&scheme_text)?
    };
    let settings = grid(&base, &sets)?;
    let seeds = parse_seeds(&seed_text)?;
    let texts: Vec<String> = if scenario_texts.is_empty() {
        vec!["nominal".to_string()]
    } else {
        scenario_texts
    };
    let ResolvedRuns {
        scenarios,
        window: (a, b),
        trajectory,
    } = args.run.resolve(&texts)?;
    let specs = settings
        .iter()
        .map(|s| {
            let mut spec = spec_for(preset, &s.settings);
            spec.dt = args.run.dt;
            spec.duration = args.run.duration;
            spec.trajectory = trajectory.clone();
            spec.true_rms_window = (a, b);
            spec
        })
        .collect::<Vec<_>>();
    let total = schemes.len() * settings.len() * scenarios.len() * seeds.len();
    if total == 0 {
        return Err(CliError::Usage("the sweep has no runs".into()));
    }
    // The fingerprint covers everything a run depends on.
    let config_bytes = match &args.config {
        Some(p) => std::fs::read(p).map_err(|e| CliError::io(p, e))?,
        None => Vec::new(),
    };
    let desc = format!(
        "{}|{:?}|{:?}|{:?}|{:?}|{}|{}|{}|{:?}|{}|{:?}|{}",
        preset.name(),
        schemes.iter().map(|s| s.name()).collect::<Vec<_>>(),
        sets,
        texts,
        seeds,
        args.run.rate,
        args.run.trajectory,
        args.run.duration,
        args.run.dt,
        args.run.window,
        // The file's contents count (below), not its path: shards may run elsewhere.
        args.config.is_some(),
        env!("CARGO_PKG_VERSION"),
    );
    let fingerprint = format!(
        "{:016x}",
        fnv(&config_bytes, fnv(desc.as_bytes(), 0xCBF2_9CE4_8422_2325))
    );
    Ok(Plan {
        fingerprint,
        schemes,
        settings,
        scenarios,
        seeds,
        specs,
        total,
    })
}

impl Plan {
    fn run_spec(&self, index: usize) -> RunSpec {
        let (n_seed, n_scen, n_set) = (self.seeds.len(), self.scenarios.len(), self.settings.len());
        let seed = index % n_seed;
        let scenario = (index / n_seed) % n_scen;
        let setting = (index / (n_seed * n_scen)) % n_set;
        let scheme = index / (n_seed * n_scen * n_set);
        RunSpec {
            index,
            scheme: self.schemes[scheme],
            setting,
            scenario,
            seed: self.seeds[seed],
        }
    }

    fn execute(&self, r: &RunSpec) -> RunLine {
        let mut spec = self.specs[r.setting].clone();
        spec.realism = self.scenarios[r.scenario].1;
        spec.seed = r.seed;
        let cfg = spec.controller.with_scheme(r.scheme);
        let outcome = crate::sim::run(&spec, &cfg, None);
        let setting = &self.settings[r.setting];
        let mut line = RunLine {
            sweep: self.fingerprint.clone(),
            run: r.index,
            of: self.total,
            scheme: r.scheme.name().to_string(),
            setting: setting.label.clone(),
            params: setting.params.clone(),
            scenario: self.scenarios[r.scenario].0.clone(),
            seed: r.seed,
            rms_pos_true: None,
            energy: None,
            du_rms: None,
            j: None,
            rms_pos_est: None,
            estimates_lost: None,
            setpoints_lost: None,
            error: None,
        };
        let finite = |v: f64| v.is_finite().then_some(v);
        match outcome {
            Ok(o) => {
                line.rms_pos_true = finite(o.truth.rms_pos_true);
                line.energy = finite(o.metrics.energy);
                line.du_rms = finite(o.truth.du_rms);
                line.j = finite(o.metrics.j);
                line.rms_pos_est = finite(o.metrics.rms_pos);
                line.estimates_lost = Some(o.truth.estimates_lost);
                line.setpoints_lost = Some(o.truth.setpoints_lost);
                if line.rms_pos_true.is_none() {
                    line.error = Some("non-finite result".into());
                }
            }
            Err(e) => line.error = Some(e.to_string()),
        }
        line
    }
}

/// Progress on stderr: a bar on a terminal, a plain line every 10 % otherwise.
struct Reporter {
    bar: Option<crate::report::progress::Progress>,
    total: usize,
    next_line: usize,
}

impl Reporter {
    fn new(total: usize) -> Self {
        let terminal = std::io::stderr().is_terminal();
        Self {
            bar: terminal.then(|| crate::report::progress::Progress::new("sweep", total as f64)),
            total,
            next_line: 1,
        }
    }

    fn set(&mut self, done: usize) {
        match &mut self.bar {
            Some(b) => b.set(done as f64),
            None => {
                while self.next_line <= 10 && done * 10 >= self.next_line * self.total {
                    eprintln!("sweep: {done}/{} runs", self.total);
                    self.next_line += 1;
                }
            }
        }
    }

    fn finish(self) {
        if let Some(mut b) = self.bar {
            b.finish();
        }
    }
}

fn line_text(line: &RunLine) -> Result<String, CliError> {
    serde_json::to_string(line).map_err(|e| CliError::Internal(format!("JSON: {e}")))
}

/// Runs `fxtrack sweep`.
pub fn run(args: &SweepArgs) -> Result<ExitCode, CliError> {
    if let Some(SweepCommand::Merge { files, out }) = &args.command {
        return merge(files, out);
    }
    let plan = plan(args)?;
    let (k, n) = match &args.shard {
        Some(s) => parse_shard(s)?,
        None => (1, 1),
    };
    let mine: Vec<usize> = (0..plan.total).filter(|i| i % n == k - 1).collect();
    let jobs = match args.jobs {
        Some(0) => return Err(CliError::Usage("--jobs must be at least 1".into())),
        Some(j) => j,
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    }
    .min(mine.len().max(1));
    let file = std::fs::File::create(&args.out).map_err(|e| CliError::io(&args.out, e))?;
    let mut out = std::io::BufWriter::new(file);
    let started = Instant::now();
    let mut reporter = Reporter::new(mine.len());
    let mut lines: Vec<Option<RunLine>> = vec![None; mine.len()];
    let next = std::sync::atomic::AtomicUsize::new(0);
    let mut write_error = None;
    std::thread::scope(|scope| {
        let (tx, rx) = std::sync::mpsc::channel();
        for _ in 0..jobs {
            let tx = tx.clone();
            let (next, mine, plan) = (&next, &mine, &plan);
            scope.spawn(move || {
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(&index) = mine.get(i) else { break };
                    let line = plan.execute(&plan.run_spec(index));
                    if tx.send((i, line)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        // Write in run order as the prefix completes.
        let (mut done, mut written) = (0, 0);
        for (i, line) in rx {
            lines[i] = Some(line);
            done += 1;
            while let Some(Some(l)) = lines.get(written) {
                if write_error.is_none()
                    && let Err(e) = line_text(l)
                        .and_then(|t| writeln!(out, "{t}").map_err(|e| CliError::io(&args.out, e)))
                {
                    write_error = Some(e);
                }
                written += 1;
            }
            reporter.set(done);
        }
    });
    reporter.finish();
    if let Some(e) = write_error {
        return Err(e);
    }
    out.flush().map_err(|e| CliError::io(&args.out, e))?;
    let elapsed = started.elapsed().as_secs_f64();
    let lines: Vec<RunLine> = lines.into_iter().flatten().collect();
    let simulated = lines.len() as f64 * args.run.duration;
    eprintln!(
        "sweep: {} runs{} in {elapsed:.2} s on {jobs} thread{} ({:.0} runs/s, {:.0}x real time per thread); wrote {}",
        lines.len(),
        if n > 1 {
            format!(" (shard {k}/{n} of {})", plan.total)
        } else {
            String::new()
        },
        if jobs == 1 { "" } else { "s" },
        lines.len() as f64 / elapsed.max(1e-9),
        simulated / elapsed.max(1e-9) / jobs as f64,
        args.out.display()
    );
    // The summary reads the lines back as `sweep merge` does, so both print the same.
    let mut text = String::new();
    for l in &lines {
        text.push_str(&line_text(l)?);
        text.push('\n');
    }
    let parsed: Vec<RunLine> = parse_lines(&text, "sweep")?
        .into_iter()
        .map(|(l, _)| l)
        .collect();
    print!("{}", summary(&parsed));
    Ok(ExitCode::SUCCESS)
}

/// Reads one sweep file: each line parsed, and its text as written.
fn read_lines(path: &Path) -> Result<Vec<(RunLine, String)>, CliError> {
    let text = std::fs::read_to_string(path).map_err(|e| CliError::io(path, e))?;
    parse_lines(&text, &path.display().to_string())
}

fn parse_lines(text: &str, name: &str) -> Result<Vec<(RunLine, String)>, CliError> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l)
                .map(|r| (r, l.to_string()))
                .map_err(|e| CliError::Usage(format!("{name}:{}: not a sweep line: {e}", i + 1)))
        })
        .collect()
}

/// One parsed line and its text as written.
type Entry = (RunLine, String);

/// Joins shard files: one sweep, every run exactly once. Returns the lines in run order,
/// each with its text as written (re-serialising parsed floats could move a last digit).
pub fn merge_lines(files: &[(PathBuf, Vec<Entry>)]) -> Result<Vec<Entry>, CliError> {
    let mut first: Option<(&Path, &str, usize)> = None;
    let mut by_run: BTreeMap<usize, (&Path, &Entry)> = BTreeMap::new();
    for (path, lines) in files {
        for entry in lines {
            let line = &entry.0;
            match first {
                None => first = Some((path, &line.sweep, line.of)),
                Some((p0, sweep, of)) => {
                    if line.sweep != sweep || line.of != of {
                        return Err(CliError::Usage(format!(
                            "{} and {} come from different sweeps (fingerprint {} of {} runs vs {} of {})",
                            p0.display(),
                            path.display(),
                            sweep,
                            of,
                            line.sweep,
                            line.of
                        )));
                    }
                }
            }
            if let Some((p, _)) = by_run.insert(line.run, (path, entry)) {
                return Err(CliError::Usage(format!(
                    "run {} appears in both {} and {}: overlapping shards",
                    line.run,
                    p.display(),
                    path.display()
                )));
            }
        }
    }
    let Some((_, _, of)) = first else {
        return Err(CliError::Usage("the shard files hold no runs".into()));
    };
    if let Some(&bad) = by_run.keys().find(|&&i| i >= of) {
        return Err(CliError::Usage(format!(
            "run {bad} is beyond the sweep's {of} runs"
        )));
    }
    let missing: Vec<usize> = (0..of).filter(|i| !by_run.contains_key(i)).collect();
    if !missing.is_empty() {
        let shown: Vec<String> = missing.iter().take(10).map(|i| i.to_string()).collect();
        return Err(CliError::Usage(format!(
            "{} of {of} runs missing (runs {}{}): a shard is absent or incomplete",
            missing.len(),
            shown.join(", "),
            if missing.len() > 10 { ", ..." } else { "" }
        )));
    }
    Ok(by_run.into_values().map(|(_, l)| l.clone()).collect())
}

fn merge(files: &[PathBuf], out: &Path) -> Result<ExitCode, CliError> {
    let mut read = Vec::new();
    for f in files {
        read.push((f.clone(), read_lines(f)?));
    }
    let lines = merge_lines(&read)?;
    let mut text = String::new();
    for (_, raw) in &lines {
        text.push_str(raw);
        text.push('\n');
    }
    std::fs::write(out, text).map_err(|e| CliError::io(out, e))?;
    eprintln!(
        "sweep merge: {} runs from {} files; wrote {}",
        lines.len(),
        files.len(),
        out.display()
    );
    let parsed: Vec<RunLine> = lines.into_iter().map(|(l, _)| l).collect();
    print!("{}", summary(&parsed));
    Ok(ExitCode::SUCCESS)
}

/// The nearest-rank percentile `p` (0-100) of `sorted` (ascending, not empty): the
/// smallest value with at least `p` % of the values at or below it.
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    let n = sorted.len();
    let rank = ((p / 100.0) * n as f64).ceil() as usize;
    sorted[rank.clamp(1, n) - 1]
}

/// The summary table (markdown): p50 / p95 / worst of each metric per scheme, setting and
/// scenario, over the seeds; failed runs are counted, not averaged.
pub fn summary(lines: &[RunLine]) -> String {
    // Groups in order of first appearance, so the table follows the sweep's order.
    let mut order: BTreeMap<(&str, &str, &str), usize> = BTreeMap::new();
    let mut groups: BTreeMap<(usize, String, String, String), Vec<&RunLine>> = BTreeMap::new();
    for l in lines {
        let next = order.len();
        let at = *order
            .entry((l.scheme.as_str(), l.setting.as_str(), l.scenario.as_str()))
            .or_insert(next);
        groups
            .entry((at, l.scheme.clone(), l.setting.clone(), l.scenario.clone()))
            .or_default()
            .push(l);
    }
    let mut out = String::from(
        "| scheme | setting | scenario | runs | failed | true RMS pos p50 / p95 / worst (m) | energy p50 / p95 / worst | du RMS p50 / p95 / worst (m/s^2) | J p50 / p95 / worst |\n\
         |---|---|---|---|---|---|---|---|---|\n",
    );
    for ((_, scheme, setting, scenario), runs) in &groups {
        let stat = |f: &dyn Fn(&RunLine) -> Option<f64>, digits: usize| {
            let mut v: Vec<f64> = runs
                .iter()
                .filter(|r| r.error.is_none())
                .filter_map(|r| f(r))
                .collect();
            if v.is_empty() {
                return "-".to_string();
            }
            v.sort_by(f64::total_cmp);
            format!(
                "{:.d$} / {:.d$} / {:.d$}",
                percentile(&v, 50.0),
                percentile(&v, 95.0),
                v[v.len() - 1],
                d = digits
            )
        };
        let failed = runs.iter().filter(|r| r.error.is_some()).count();
        out.push_str(&format!(
            "| {scheme} | {} | {scenario} | {} | {failed} | {} | {} | {} | {} |\n",
            if setting.is_empty() { "-" } else { setting },
            runs.len(),
            stat(&|r| r.rms_pos_true, 4),
            stat(&|r| r.energy, 1),
            stat(&|r| r.du_rms, 4),
            stat(&|r| r.j, 3),
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_and_shards_parse_and_refuse_bad_input() {
        assert_eq!(parse_seeds("1..3,7").expect("ok"), vec![1, 2, 3, 7]);
        assert_eq!(parse_seeds("5").expect("ok"), vec![5]);
        for bad in ["", "3..1", "a", "1..3,2", "-1", "1..x"] {
            assert!(parse_seeds(bad).is_err(), "{bad:?} accepted");
        }
        assert_eq!(parse_shard("2/3").expect("ok"), (2, 3));
        for bad in ["0/3", "4/3", "1", "a/b", "1/0"] {
            assert!(parse_shard(bad).is_err(), "{bad:?} accepted");
        }
    }

    #[test]
    fn a_grid_file_adds_to_the_command_line_and_conflicts_are_refused() {
        use clap::Parser;
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            sweep: SweepArgs,
        }
        let dir = std::env::temp_dir().join(format!("fxtrack-grid-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let file = dir.join("grid.toml");
        std::fs::write(
            &file,
            "scheme = [\"afxdo-adp\", \"pid\"]\nseeds = \"1..4\"\nscenario = [\"lag=0.15\"]\n[set]\nFXT_OBS_K2 = [2, 5.5]\n",
        )
        .expect("write");
        let f = file.to_str().expect("path");
        let args =
            Cli::parse_from(["x", "--grid", f, "--scenario", "nominal", "--set", "c=2"]).sweep;
        let (schemes, seeds, sets, scenarios) = combined(&args).expect("combined");
        assert_eq!(schemes, "afxdo-adp,pid");
        assert_eq!(seeds, "1..4");
        assert_eq!(
            sets,
            vec!["c=2".to_string(), "FXT_OBS_K2=2,5.5".to_string()]
        );
        assert_eq!(
            scenarios,
            vec!["nominal".to_string(), "lag=0.15".to_string()]
        );
        let both = Cli::parse_from(["x", "--grid", f, "--seeds", "1"]).sweep;
        assert!(combined(&both).is_err());
        std::fs::write(&file, "schemes = [\"pid\"]\n").expect("write");
        let typo = Cli::parse_from(["x", "--grid", f]).sweep;
        assert!(combined(&typo).is_err(), "unknown keys are refused");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn nearest_rank_percentiles() {
        let v: Vec<f64> = (1..=20).map(f64::from).collect();
        assert_eq!(percentile(&v, 50.0), 10.0);
        assert_eq!(percentile(&v, 95.0), 19.0);
        assert_eq!(percentile(&v, 100.0), 20.0);
        assert_eq!(percentile(&[3.0], 95.0), 3.0);
        let v = [1.0, 2.0, 3.0];
        assert_eq!(percentile(&v, 50.0), 2.0);
        assert_eq!(percentile(&v, 95.0), 3.0);
    }

    fn line(scheme: &str, seed: u64, rms: Option<f64>) -> RunLine {
        RunLine {
            sweep: "x".into(),
            run: seed as usize,
            of: 40,
            scheme: scheme.into(),
            setting: String::new(),
            params: BTreeMap::new(),
            scenario: "nominal".into(),
            seed,
            rms_pos_true: rms,
            energy: rms.map(|r| 2.0 * r),
            du_rms: rms,
            j: rms,
            rms_pos_est: rms,
            estimates_lost: Some(0),
            setpoints_lost: Some(0),
            error: rms.is_none().then(|| "diverged".to_string()),
        }
    }

    #[test]
    fn summary_rows_hold_the_percentiles_of_their_group() {
        // pid: 1..=20 (p50 10, p95 19, worst 20); afxdo-adp: 0.5 and a failed run.
        let mut lines: Vec<RunLine> = (1..=20).map(|s| line("pid", s, Some(s as f64))).collect();
        lines.push(line("afxdo-adp", 21, Some(0.5)));
        lines.push(line("afxdo-adp", 22, None));
        let t = summary(&lines);
        let pid = t.lines().find(|l| l.starts_with("| pid")).expect("pid row");
        assert!(
            pid.contains("| 20 | 0 | 10.0000 / 19.0000 / 20.0000 | 20.0 / 38.0 / 40.0 |"),
            "{pid}"
        );
        let adp = t
            .lines()
            .find(|l| l.starts_with("| afxdo-adp"))
            .expect("row");
        assert!(
            adp.contains("| 2 | 1 | 0.5000 / 0.5000 / 0.5000 |"),
            "{adp}"
        );
        // Rows follow the sweep's order.
        assert!(t.find("| pid").expect("pid") < t.find("| afxdo-adp").expect("adp"));
    }

    #[test]
    fn grid_axes_multiply_and_bad_keys_or_values_are_refused() {
        let base = Settings::flight();
        let g = grid(
            &base,
            &[
                "FXT_OBS_K2=2,5,10".to_string(),
                "FXT_BLEND_T=1".to_string(),
                "c=1,2".to_string(),
            ],
        )
        .expect("grid");
        assert_eq!(g.len(), 6);
        assert_eq!(g[0].params.len(), 2);
        assert!(g[0].label.contains("FXT_OBS_K2=2"), "{}", g[0].label);
        assert_eq!(g[5].settings.controller.observer.k2, 10.0);
        assert_eq!(g[3].settings.flight.blend_time, 1.0);
        for bad in [
            "nosuch=1,2",
            "FXT_OBS_K2",
            "FXT_OBS_K2=1,,2",
            "FXT_OBS_K2=-5,1",
            "FXT_OBS_K2=2,2",
        ] {
            assert!(grid(&base, &[bad.to_string()]).is_err(), "{bad:?} accepted");
        }
        assert!(grid(&base, &["FXT_OBS_K2=1,2".to_string(), "k2=3".to_string()]).is_err());
    }
}
