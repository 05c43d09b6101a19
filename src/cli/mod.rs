//! The command-line interface behind the `fxtrack` binary: argument definitions and the
//! commands, each returning a typed error the binary reports.

mod flight;
mod overrides;
mod replay;
mod sim;
mod sweep;
pub mod tune;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

pub use overrides::{OverrideError, apply_overrides, resolve_key};

/// fxtrack: MAVLink offboard control with an adaptive fixed-time disturbance observer and
/// critic-only ADP.
#[derive(Debug, Parser)]
#[command(name = "fxtrack", version, about, long_about = None)]
pub struct Cli {
    /// More log output (`-v` debug, `-vv` trace); `RUST_LOG` overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    pub verbose: u8,
    /// The command.
    #[command(subcommand)]
    pub command: Command,
}

/// The commands.
#[derive(Debug, Subcommand)]
#[allow(clippy::large_enum_variant)] // parsed once per process; boxing buys nothing
pub enum Command {
    /// Fly a PX4 (OFFBOARD) or ArduPilot (GUIDED) vehicle with acceleration setpoints.
    Fly(flight::FlyArgs),
    /// Demo: fly the SITL stub (PX4, lockstep, paper disturbance) and write a report.
    Demo(flight::DemoArgs),
    /// Offline closed-loop simulation of the paper's scenario (plant eq. 47-49, RK4).
    Sim(sim::SimArgs),
    /// Monte Carlo and grid sweeps of `sim` over schemes, parameters, scenarios and seeds
    /// (every core, JSON Lines, p50/p95/worst summary; `--shard K/N`, `sweep merge`).
    Sweep(sweep::SweepArgs),
    /// Choose gains (FXT_* parameters within bounds) minimising p95 true RMS plus an energy
    /// term over scenarios x seeds of `sim` (argmin Nelder-Mead); write a config file and,
    /// with `--push`, set them on a running fxtrack over MAVLink.
    Tune(tune::TuneArgs),
    /// Plot a flight or simulation log, or a MAVLink .tlog (PNG, SVG, summary.md, index.html).
    Report(ReportArgs),
    /// Run a recorded .tlog's LOCAL_POSITION_NED stream through fxtrack's controller open
    /// loop; write a CSV and plots of the disturbance estimate and of what it would command.
    Replay(replay::ReplayArgs),
    /// Read and change the persisted parameters offline.
    Params(ParamsArgs),
}

/// `fxtrack report`.
#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// One or more CSV logs or `.tlog`s; several are overlaid in every figure.
    #[arg(required = true)]
    pub logs: Vec<PathBuf>,
    /// Output directory.
    #[arg(long, default_value = "out/report")]
    pub out: PathBuf,
    /// SITL truth CSV to merge into the (single) log.
    #[arg(long)]
    pub truth: Option<PathBuf>,
}

/// `fxtrack params`.
#[derive(Debug, clap::Args)]
pub struct ParamsArgs {
    /// The parameter file (default: `params_file` of `--config`, else `fxtrack-params.toml`).
    #[arg(long)]
    pub file: Option<PathBuf>,
    /// Configuration file whose `params_file` to use.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// What to do.
    #[command(subcommand)]
    pub command: crate::params::cli::ParamsCommand,
}

/// Why a command failed.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    /// A configuration file is invalid.
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    /// A `--set` override is invalid.
    #[error(transparent)]
    Override(#[from] OverrideError),
    /// The simulation failed.
    #[error(transparent)]
    Sim(#[from] crate::sim::SimError),
    /// A trajectory could not be built.
    #[error(transparent)]
    Trajectory(#[from] crate::trajectory::TrajectoryError),
    /// A log could not be read or written.
    #[error(transparent)]
    Log(#[from] crate::flightlog::LogError),
    /// A report could not be rendered.
    #[error(transparent)]
    Report(#[from] crate::report::ReportError),
    /// A parameter command failed.
    #[error(transparent)]
    Params(#[from] crate::params::cli::ParamsError),
    /// The controller configuration was refused.
    #[error(transparent)]
    Controller(#[from] crate::control::ControllerError),
    /// Writing an output failed.
    #[error("{path}")]
    Io {
        /// File.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// An output or log directory exists as something else.
    #[error("{path} exists and is not a directory")]
    NotADirectory {
        /// The path.
        path: String,
    },
    /// The service, the stub, an endpoint, a key or the parameter file failed (the error
    /// keeps its causes for the chain the binary prints).
    #[error(transparent)]
    Failed(Box<dyn std::error::Error + Send + Sync + 'static>),
    /// An argument combination is invalid.
    #[error("{0}")]
    Usage(String),
}

impl CliError {
    pub(crate) fn other(e: impl std::error::Error + Send + Sync + 'static) -> Self {
        CliError::Failed(Box::new(e))
    }

    /// Creates `dir` and its parents, naming the file in the way if that is what fails.
    pub(crate) fn create_dir(dir: &std::path::Path) -> Result<(), Self> {
        std::fs::create_dir_all(dir).map_err(|e| match crate::file_in_the_way(dir) {
            Some(file) => CliError::NotADirectory {
                path: file.display().to_string(),
            },
            None => CliError::io(dir, e),
        })
    }

    pub(crate) fn io(path: impl AsRef<std::path::Path>, source: std::io::Error) -> Self {
        CliError::Io {
            path: path.as_ref().display().to_string(),
            source,
        }
    }
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> Result<ExitCode, CliError> {
    match cli.command {
        Command::Fly(args) => flight::fly(&args),
        Command::Demo(args) => flight::demo(&args),
        Command::Sim(args) => sim::run(&args),
        Command::Sweep(args) => sweep::run(&args),
        Command::Tune(args) => tune::run(&args),
        Command::Report(args) => report(&args),
        Command::Replay(args) => replay::run(&args),
        Command::Params(args) => params(&args),
    }
}

fn report(args: &ReportArgs) -> Result<ExitCode, CliError> {
    let mut logs = Vec::new();
    for path in &args.logs {
        let (sidecar, mut records) = if crate::flightlog::tlog::is_tlog(path) {
            (None, replay::report_records(path)?)
        } else {
            crate::flightlog::read_log(path)?
        };
        if records.is_empty() {
            return Err(CliError::Usage(format!(
                "{}: no records to report on (only a header)",
                path.display()
            )));
        }
        if let Some(truth) = &args.truth {
            let rows = crate::flightlog::read_truth(truth)?;
            crate::flightlog::merge_truth(&mut records, &rows);
        }
        let label = path.file_stem().map_or_else(
            || path.display().to_string(),
            |s| s.to_string_lossy().into_owned(),
        );
        logs.push((label, sidecar, records));
    }
    if args.truth.is_some() && logs.len() > 1 {
        return Err(CliError::Usage(
            "--truth merges into one log; give a single log".into(),
        ));
    }
    let summary =
        crate::report::render_report(&logs, &args.out, &crate::report::ReportOptions::default())?;
    println!(
        "wrote {} figures and the summary to {}",
        summary.figures.len(),
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

fn params(args: &ParamsArgs) -> Result<ExitCode, CliError> {
    let file = match (&args.file, &args.config) {
        (Some(f), _) => f.clone(),
        (None, Some(c)) => crate::config::load(c)?.params_file,
        (None, None) => crate::config::FileConfig::default().params_file,
    };
    let mut out = std::io::stdout().lock();
    crate::params::cli::run(&args.command, &file, &mut out)?;
    Ok(ExitCode::SUCCESS)
}
