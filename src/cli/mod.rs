//! The command-line interface behind the `fxtrack` binary: argument definitions and the
//! commands, each returning a typed error the binary reports.

mod flight;
mod identify;
mod overrides;
mod replay;
mod sim;
mod sweep;
pub mod tune;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

pub use flight::flight_exit_code;
pub use overrides::{OverrideError, apply_overrides, override_indices, resolve_key};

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
    /// Fit the vehicle's actuation (command -> applied acceleration: delay, lag, rate limit,
    /// gain per axis) and the estimate noise from a flight log (CSV or .tlog); print the fit
    /// and write the identified FXT_* parameters with `--out`.
    Identify(identify::IdentifyArgs),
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
    /// The parameter file could not be read or is unusable.
    #[error(transparent)]
    ParamStore(#[from] crate::params::store::StoreError),
    /// The settings (configuration, parameter file and overrides together) are invalid.
    #[error(transparent)]
    Settings(#[from] crate::params::settings::SettingsError),
    /// A connection string is invalid.
    #[error(transparent)]
    Endpoint(#[from] crate::link::EndpointError),
    /// The signing key file is unusable.
    #[error(transparent)]
    Signing(#[from] crate::link::signing::SigningError),
    /// The flight session failed (a link, the pilot's configuration, the log writer).
    #[error(transparent)]
    Service(#[from] crate::service::ServiceError),
    /// A link failed outside a session.
    #[error(transparent)]
    Link(#[from] crate::link::LinkError),
    /// Pushing parameters to a running fxtrack failed (`tune --push`): the connection, or
    /// no heartbeat.
    #[error(transparent)]
    Push(#[from] crate::params::client::PushIoError),
    /// A value cannot be sent as a MAVLink parameter.
    #[error(transparent)]
    Wanted(#[from] crate::params::client::WantedError),
    /// The SITL stub or its Python environment failed.
    #[error(transparent)]
    Sitl(#[from] crate::sitl::SitlError),
    /// The SITL stub exited with a failure.
    #[error("the SITL stub exited with {code:?}")]
    StubFailed {
        /// Its exit code (`None`: killed by a signal).
        code: Option<i32>,
    },
    /// The flight ran, but records of its log were lost (a full disk, a writer that fell
    /// behind).
    #[error("{path}: {lost} log records lost ({causes})")]
    LogIncomplete {
        /// The log.
        path: String,
        /// Records lost.
        lost: u64,
        /// Why.
        causes: String,
    },
    /// Something that cannot fail did (a bug).
    #[error("internal error: {0}")]
    Internal(String),
    /// An argument combination is invalid.
    #[error("{0}")]
    Usage(String),
}

/// Exit code of bad arguments, configuration or input files.
pub const EXIT_USAGE: u8 = 2;
/// Exit code of a link failure: the connection could not be opened, or it failed (IO
/// error, peer closed) during the flight.
pub const EXIT_LINK: u8 = 3;
/// Exit code of a flight whose log is incomplete (records lost).
pub const EXIT_LOG_INCOMPLETE: u8 = 5;
/// Exit code of a failed SITL stub (the demo).
pub const EXIT_SITL: u8 = 6;
/// Exit code of a flight the divergence guard stopped (or handed to the PID fallback): the
/// tracking error passed `FXT_DIV_ERR` or kept growing for `FXT_DIV_TIME`.
pub const EXIT_DIVERGED: u8 = 7;
/// Exit code of an internal error (a bug).
pub const EXIT_INTERNAL: u8 = 70;

impl CliError {
    /// The process exit code for this error (README, "exit code"): link failures are not
    /// reported as bad arguments.
    pub fn exit_code(&self) -> u8 {
        use crate::service::ServiceError;
        match self {
            CliError::Push(crate::params::client::PushIoError::Endpoint { .. }) => EXIT_USAGE,
            CliError::Service(ServiceError::Link(_)) | CliError::Link(_) | CliError::Push(_) => {
                EXIT_LINK
            }
            CliError::Service(ServiceError::Writer(_)) | CliError::LogIncomplete { .. } => {
                EXIT_LOG_INCOMPLETE
            }
            CliError::Sitl(_) | CliError::StubFailed { .. } => EXIT_SITL,
            CliError::Internal(_) => EXIT_INTERNAL,
            CliError::Service(ServiceError::Pilot(_))
            | CliError::Config(_)
            | CliError::Override(_)
            | CliError::Sim(_)
            | CliError::Trajectory(_)
            | CliError::Log(_)
            | CliError::Report(_)
            | CliError::Params(_)
            | CliError::Controller(_)
            | CliError::Io { .. }
            | CliError::NotADirectory { .. }
            | CliError::ParamStore(_)
            | CliError::Settings(_)
            | CliError::Endpoint(_)
            | CliError::Signing(_)
            | CliError::Wanted(_)
            | CliError::Usage(_) => EXIT_USAGE,
        }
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
        Command::Identify(args) => identify::run(&args),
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::LinkError;
    use crate::service::ServiceError;

    #[test]
    fn a_link_failure_mid_flight_is_not_a_usage_error() {
        let io = || std::io::Error::new(std::io::ErrorKind::ConnectionReset, "reset");
        let mid_flight = CliError::from(ServiceError::Link(LinkError::Io(io())));
        assert_eq!(mid_flight.exit_code(), EXIT_LINK);
        assert_eq!(
            CliError::from(ServiceError::Link(LinkError::Closed)).exit_code(),
            EXIT_LINK
        );
        assert_eq!(CliError::from(LinkError::Io(io())).exit_code(), EXIT_LINK);
        assert_eq!(CliError::Usage("bad".into()).exit_code(), EXIT_USAGE);
        assert_eq!(CliError::io("out", io()).exit_code(), EXIT_USAGE);
        let lost = CliError::LogIncomplete {
            path: "f.csv".into(),
            lost: 3,
            causes: "disk full".into(),
        };
        assert_eq!(lost.exit_code(), EXIT_LOG_INCOMPLETE);
        assert_eq!(lost.to_string(), "f.csv: 3 log records lost (disk full)");
        assert_eq!(
            CliError::StubFailed { code: Some(1) }.exit_code(),
            EXIT_SITL
        );
        assert_eq!(CliError::Internal("x".into()).exit_code(), EXIT_INTERNAL);
        // The codes are distinct from each other and from the flight outcomes 0, 1 and 4.
        let mut codes = vec![
            0,
            1,
            4,
            EXIT_USAGE,
            EXIT_LINK,
            EXIT_LOG_INCOMPLETE,
            EXIT_SITL,
            EXIT_DIVERGED,
            EXIT_INTERNAL,
        ];
        codes.sort_unstable();
        codes.dedup();
        assert_eq!(codes.len(), 9);
    }
}
