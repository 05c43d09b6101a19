//! `fxtrack fly` and `fxtrack demo`: fly a vehicle (or the SITL stub) and write the log,
//! the summary and, for the demo, the plotted report.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use serde_json::json;

use super::{CliError, apply_overrides, override_indices, sim::settings_json};
use crate::config::FileConfig;
use crate::control::config::Scheme;
use crate::flight_settings::EndAction;
use crate::flightlog::tlog::{TlogSink, TlogSummary, TlogWriter};
use crate::flightlog::{
    Frame, LogError, LogRecord, LogWriter, Sidecar, Source, merge_truth, read_truth,
};
use crate::link::parse_endpoint;
use crate::link::signing::SigningConfig;
use crate::params::Settings;
use crate::params::store::ParamStore;
use crate::params::table::fmt_num;
use crate::pilot::PilotConfig;
use crate::report::LabelledLog;
use crate::service::{FlightReport, Service, ServiceConfig};
use crate::sim::metrics::{MetricOptions, Metrics, MetricsAccumulator};
use crate::sitl::{Stub, ensure_python, project_root};
use crate::trajectory::{FlightDuration, Trajectory};
use crate::vehicle::Phase;

/// Options shared by `fly` and `demo`.
#[derive(Debug, Clone, clap::Args)]
pub struct CommonArgs {
    /// Configuration file (default: the built-in flight defaults, as in config/default.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Scheme (default: the configuration's; kf-adp in the flight defaults): kf-adp, afxdo-adp,
    /// fido-adp, eso-adp, adpfrl, adpvlr, adp2, afxdo-nolearn, pid.
    #[arg(long)]
    pub scheme: Option<String>,
    /// Override any parameter: `KEY=VALUE` (id, key or short name); repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Directory for the flight log. `fly`: `flight-<time>.csv` in it (default: `log.dir` of
    /// the configuration); `demo`: `<LOG_DIR>/<scheme>/flight.csv` (default: under `--out`).
    #[arg(long)]
    pub log_dir: Option<PathBuf>,
}

/// `fxtrack fly`.
#[derive(Debug, clap::Args)]
pub struct FlyArgs {
    /// Shared options.
    #[command(flatten)]
    pub common: CommonArgs,
    /// Vehicle connection, mavlink-crate, pymavlink or MAVSDK spelling (`udpin:0.0.0.0:14540`,
    /// `udpout:192.168.1.10:14540`, `tcp:host:5760`, `/dev/ttyACM0`, `serial:/dev/ttyUSB0:921600`).
    #[arg(long)]
    pub connection: Option<String>,
    /// Baud rate for a serial connection given without one.
    #[arg(long)]
    pub baud: Option<u32>,
    /// fxtrack's own ground-station link (parameters, telemetry), e.g. `udpin:0.0.0.0:14551`.
    #[arg(long)]
    pub gcs: Option<String>,
    /// Trajectory: paper, hover, circle, figure8 or csv:FILE (default: the configuration's).
    #[arg(long)]
    pub trajectory: Option<String>,
    /// Tracking time, s, 0 to 86400; 0 = the trajectory's own length (periodic ones fly
    /// until Ctrl-C), as `[trajectory] duration` (default: the configuration's).
    #[arg(long)]
    pub duration: Option<FlightDuration>,
    /// MAVLink 2 signing key file (32 raw bytes or 64 hex characters; mode 600).
    #[arg(long)]
    pub signing_key: Option<PathBuf>,
    /// Arm the vehicle if it is disarmed (and take off if landed).
    #[arg(long)]
    pub arm: bool,
    /// Let fxtrack set the autopilot configuration it needs for the flight (ArduPilot:
    /// GUID_OPTIONS |= 48) and restore the old value when it lets go of the vehicle; without
    /// it such a vehicle is refused with the fix named (`flight.configure_autopilot`).
    #[arg(long)]
    pub configure_autopilot: bool,
    /// What to do at the end: hold or land.
    #[arg(long, value_parser = ["hold", "land"])]
    pub end: Option<String>,
    /// Also record every MAVLink frame sent and received to this `.tlog` (MAVProxy and
    /// QGroundControl format).
    #[arg(long, value_name = "FILE")]
    pub tlog: Option<PathBuf>,
}

/// `fxtrack demo`.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Shared options.
    #[command(flatten)]
    pub common: CommonArgs,
    /// Stub airframe: pointmass (the paper's plant) or rigidbody (PX4 SIH-like).
    #[arg(long, default_value = "pointmass", value_parser = ["pointmass", "rigidbody"])]
    pub model: String,
    /// Stub autopilot flavour.
    #[arg(long, default_value = "px4", value_parser = ["px4", "ardupilot"])]
    pub autopilot: String,
    /// Output directory (log, truth, report).
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Skip the PID comparison flight.
    #[arg(long)]
    pub no_compare: bool,
    /// Extra option for the SITL stub, appended after the demo's own (later wins), e.g.
    /// `--stub-arg=--pos-noise=0.02` or `--stub-arg=--lag=0.15`; repeatable. See
    /// `sitl/README.md` for the stub's options.
    #[arg(long = "stub-arg", value_name = "ARG", allow_hyphen_values = true)]
    pub stub_args: Vec<String>,
    /// Record the flight's MAVLink frames to this `.tlog` (the PID comparison flight to
    /// `FILE-pid.tlog`).
    #[arg(long, value_name = "FILE")]
    pub tlog: Option<PathBuf>,
}

/// What [`settings`] loads: the configuration file, its settings (the parameter file's
/// base), the settings to fly, the parameter file's warning, and the table indices of the
/// parameters set in the parameter file or with `--set` (kept by the autopilot's defaults).
type Loaded = (FileConfig, Settings, Settings, Option<String>, Vec<usize>);

/// Loads the configuration, the persisted parameters and the overrides.
fn settings(common: &CommonArgs) -> Result<Loaded, CliError> {
    let file = match &common.config {
        Some(path) => crate::config::load(path)?,
        None => FileConfig::default(),
    };
    if file.preset != crate::params::Preset::Flight {
        return Err(CliError::Usage(
            "flights need preset = \"flight\" (local NED, gravity compensated by the autopilot)"
                .into(),
        ));
    }
    let base = file.settings;
    let loaded = ParamStore::load(&file.params_file, &base)?;
    let warning = loaded.warning.map(|w| w.to_string());
    let mut settings = loaded.settings;
    apply_overrides(&mut settings, &common.set)?;
    // What the user set on purpose: the parameter file (a ground station's changes) and
    // `--set`. A configuration file's key does not count when it holds the default:
    // config/default.toml, which users copy, lists every one.
    let mut chosen: Vec<usize> = loaded
        .store
        .overrides()
        .map(|(i, _)| i)
        .chain(override_indices(&common.set))
        .collect();
    chosen.sort_unstable();
    chosen.dedup();
    if let Some(name) = &common.scheme {
        let scheme = Scheme::from_name(name)
            .ok_or_else(|| CliError::Usage(format!("unknown scheme {name:?}")))?;
        settings.controller = settings.controller.with_scheme(scheme);
    }
    settings.validate()?;
    Ok((file, base, settings, warning, chosen))
}

/// Metrics of the tracked part of a flight (from tracking start, in its own time),
/// accumulated as the records arrive, so a long flight needs no stored history.
#[derive(Debug, Clone)]
pub struct TrackingMetrics {
    acc: MetricsAccumulator,
    /// Time of the first tracking record.
    t0: Option<f64>,
}

impl TrackingMetrics {
    /// Metrics with the flight's cost weights; RMS errors over `window` s of tracking.
    pub fn new(settings: &Settings, window: Option<(f64, f64)>) -> Self {
        Self {
            acc: MetricsAccumulator::new(MetricOptions {
                q: settings.controller.critic.q,
                r: settings.controller.critic.r,
                rms_window: window,
                ..MetricOptions::default()
            }),
            t0: None,
        }
    }

    /// Adds the next record; only tracking and ending records from the first tracking one
    /// on count.
    pub fn push(&mut self, r: &LogRecord) {
        if self.t0.is_none() && r.phase == "tracking" {
            self.t0 = Some(r.t);
        }
        if let Some(t0) = self.t0
            && (r.phase == "tracking" || r.phase == "ending")
        {
            self.acc.push(&LogRecord {
                t: r.t - t0,
                ..r.clone()
            });
        }
    }

    /// The metrics, `None` if the flight never tracked.
    pub fn finish(&self) -> Option<Metrics> {
        self.t0.map(|_| self.acc.finish())
    }
}

/// Metrics of the tracked part of a flight (from tracking start, in its own time).
pub fn tracking_metrics(
    records: &[LogRecord],
    settings: &Settings,
    window: Option<(f64, f64)>,
) -> Option<Metrics> {
    let mut m = TrackingMetrics::new(settings, window);
    records.iter().for_each(|r| m.push(r));
    m.finish()
}

/// The `[link]` settings the service takes after it opened: the links' budgets of paced
/// traffic and the estimate source.
fn link_settings(service: &mut Service, link: &crate::config::LinkConfig) {
    use crate::link::messages::LinkId;
    use crate::pilot::LinkBudget;
    let budget = |rate: u32, burst| LinkBudget::new(f64::from(rate), burst);
    service.set_link_budget(
        LinkId::Vehicle,
        budget(link.vehicle_budget, LinkBudget::VEHICLE.burst),
    );
    service.set_link_budget(LinkId::Gcs, budget(link.gcs_budget, LinkBudget::GCS.burst));
    service.set_estimate_choice(link.estimate);
}

/// The summary's settle line, saying what it measures: per axis x/y/z, the time after
/// tracking began from which the error stays inside its band for the rest of the run
/// (`never`: not settled, or only in the last seconds).
fn settle_line(m: &Metrics) -> String {
    let settle = |s: &[Option<f64>; 3]| {
        s.iter()
            .map(|v| v.map_or("never".into(), |t| format!("{t:.2}")))
            .collect::<Vec<_>>()
            .join("/")
    };
    let o = MetricOptions::default();
    format!(
        "settle x/y/z, s after tracking began, from when |error| stays within the band to the \
         end (never: not settled, or only in the last {} s): position < {} m {}, velocity < \
         {} m/s {}, disturbance estimate {}",
        fmt_num(o.tail),
        fmt_num(o.pos_band),
        settle(&m.settle_pos),
        fmt_num(o.vel_band),
        settle(&m.settle_vel),
        settle(&m.settle_delta)
    )
}

fn print_summary(label: &str, report: &FlightReport, metrics: Option<&Metrics>) {
    println!("== {label}");
    println!("   phases: {}", report.phase_line());
    if let Some((_, p, why)) = report.phases.last() {
        println!("   final: {} ({why})", p.name());
    }
    if let Some(source) = &report.estimate_source {
        println!("   estimates from {source}");
    }
    if let Some(m) = metrics {
        println!(
            "   tracking: RMS position {:.4} m, RMS velocity {:.4} m/s over {:.1} s",
            m.rms_pos, m.rms_vel, m.duration
        );
        println!("   {}", settle_line(m));
        println!(
            "   cost J = {:.3} (J_e {:.3}, J_v {:.3}), energy {:.1}",
            m.j, m.j_e, m.j_v, m.energy
        );
    }
    let l = &report.latency;
    println!(
        "   latency estimate -> setpoint: p50 {:.1} us, p99 {:.1} us, max {:.1} us ({} steps)",
        l.p50_us, l.p99_us, l.max_us, l.count
    );
    let s = &report.counts.supervisor;
    println!(
        "   estimates: {} accepted, {} non-finite, {} implausible, {} jumps, {} backwards, {} time jumps, {} duplicates; link: {} frames, {} bytes skipped, {} bad CRC, {} lost from the vehicle",
        s.accepted,
        s.non_finite,
        s.implausible,
        s.jumps,
        s.time_backwards,
        s.time_jumps,
        s.duplicates,
        report.vehicle_link.frames_ok,
        report.vehicle_link.bytes_skipped,
        report.vehicle_link.bad_crc,
        report
            .vehicle_link
            .lost
            .map_or_else(|| "?".to_string(), |n| n.to_string())
    );
    print_senders(&report.vehicle_link.senders);
    if report.log_records_lost > 0 {
        println!(
            "   flight log: {} log records lost ({})",
            report.log_records_lost,
            report.log_errors.join("; ")
        );
    }
    for e in &report.persist_errors {
        println!("   parameter not saved: {e}");
    }
    if let Some(c) = &report.autopilot_config {
        println!("   autopilot configuration: {}", c.summary());
    }
    for n in &report.notices {
        println!("   note: {n}");
    }
    if report.counts.divergences > 0 {
        println!(
            "   DIVERGED: the divergence guard tripped {} time(s) (FXT_DIV_ERR / FXT_DIV_TIME)",
            report.counts.divergences
        );
    }
}

/// One line per sender heard on the vehicle link. Only the vehicle's gaps are losses: an
/// autopilot forwards other senders' frames selectively.
fn print_senders(senders: &[crate::flightlog::SenderRow]) {
    if senders.is_empty() {
        return;
    }
    let rows: Vec<String> = senders
        .iter()
        .map(|r| {
            let who = if r.vehicle { " (vehicle)" } else { "" };
            format!(
                "{}:{}{who} {} frames, {} gaps",
                r.system_id, r.component_id, r.frames, r.sequence_gaps
            )
        })
        .collect();
    println!(
        "   senders: {} (others' gaps are frames the vehicle did not forward, not losses)",
        rows.join("; ")
    );
}

/// Writes a log held in memory and its sidecar. Both are attempted: the records first,
/// which are the data, and the sidecar even when they failed; the first error is returned.
fn write_log(path: &Path, records: &[LogRecord], sidecar: &Sidecar) -> Result<(), CliError> {
    if let Some(dir) = path.parent() {
        CliError::create_dir(dir)?;
    }
    let csv = write_records(path, records);
    let side = sidecar.write_next_to(path).map(|_| ());
    Ok(csv.and(side)?)
}

fn write_records(path: &Path, records: &[LogRecord]) -> Result<(), LogError> {
    let mut w = LogWriter::create(path)?;
    for r in records {
        w.write(r)?;
    }
    w.finish()?;
    Ok(())
}

/// Starts recording a `.tlog` at `path` (creating its directory).
fn start_tlog(path: &Path) -> Result<(TlogSink, TlogWriter), CliError> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        CliError::create_dir(dir)?;
    }
    Ok(crate::flightlog::tlog::create(path)?)
}

/// Closes a `.tlog`, saying how many records it holds and, loudly, how many were dropped.
fn finish_tlog(writer: TlogWriter) -> Result<TlogSummary, CliError> {
    let s = writer.finish()?;
    if s.dropped > 0 {
        tracing::warn!(
            "{}: {} records dropped (the writer fell behind the link)",
            s.path.display(),
            s.dropped
        );
    }
    println!(
        "   tlog: {} ({} records, {} dropped)",
        s.path.display(),
        s.written,
        s.dropped
    );
    Ok(s)
}

fn unix_stamp() -> String {
    crate::flightlog::sidecar::rfc3339(std::time::SystemTime::now()).replace([':', '.'], "-")
}

fn runtime() -> Result<tokio::runtime::Runtime, CliError> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| CliError::io("tokio runtime", e))
}

/// Runs `fxtrack fly`.
pub fn fly(args: &FlyArgs) -> Result<ExitCode, CliError> {
    let (file, base, mut settings, warning, chosen) = settings(&args.common)?;
    if let Some(w) = &warning {
        tracing::warn!("parameter file: {w}");
    }
    if args.arm {
        settings.flight.arm = true;
    }
    if args.configure_autopilot {
        settings.flight.configure_autopilot = true;
    }
    if let Some(end) = &args.end {
        settings.flight.end_action = if end == "land" {
            EndAction::Land
        } else {
            EndAction::Hold
        };
    }
    let (trajectory, cfg_duration) = match &args.trajectory {
        Some(spec) => Trajectory::from_spec(spec, &file.trajectory)?,
        None => Trajectory::from_config(&file.trajectory)?,
    };
    let vehicle = args.connection.clone().unwrap_or(file.link.vehicle.clone());
    let vehicle = parse_endpoint(&vehicle, args.baud)?;
    let gcs = match args.gcs.clone().or(file.link.gcs.clone()) {
        Some(g) => Some(parse_endpoint(&g, args.baud)?),
        None => None,
    };
    let key = args.signing_key.clone().or(file.link.signing_key.clone());
    let signing = match &key {
        Some(path) => Some(SigningConfig::from_key_file(path, 0)?),
        None => None,
    };
    let log_dir = args.common.log_dir.clone().unwrap_or(file.log.dir.clone());
    let log_path = log_dir.join(format!("flight-{}.csv", unix_stamp()));
    let store = ParamStore::load(&file.params_file, &base)?.store;
    let cfg = ServiceConfig {
        vehicle,
        gcs,
        component_id: file.link.component_id,
        signing: signing.clone(),
        accept_unsigned_telemetry: file.link.accept_unsigned_telemetry,
        pilot: PilotConfig {
            settings,
            trajectory,
            duration: args.duration.map_or(cfg_duration, FlightDuration::seconds),
            component_id: file.link.component_id,
            system_id: file.link.system_id,
            require_signed: signing.is_some(),
            chosen,
        },
        linger: Duration::from_secs(3),
        params_store: Some((store, base)),
    };
    // Records go to the log as they are produced: a long flight keeps none of them in
    // memory (at 50 Hz they would grow it by about 130 MB an hour), and a flight that ends
    // badly still leaves its log behind.
    if let Some(dir) = log_path.parent() {
        CliError::create_dir(dir)?;
    }
    let writer = LogWriter::create(&log_path)?;
    let tlog = args.tlog.as_deref().map(start_tlog).transpose()?;
    let mut metrics = TrackingMetrics::new(&settings, None);
    let rt = runtime()?;
    let report = rt.block_on(async {
        let mut service = Service::open(cfg).await?;
        link_settings(&mut service, &file.link);
        // The log is written on the service's writer thread; a full disk does not end the
        // flight: the lost records are counted and reported at the end.
        service.log_to(Box::new(writer));
        if let Some((sink, _)) = &tlog {
            service.record_tlog(sink);
        }
        tracing::info!("{}", service.waiting_line());
        let shutdown = async {
            let _ = tokio::signal::ctrl_c().await;
        };
        service.run(shutdown, |r| metrics.push(&r)).await
    })?;
    let mut sidecar = Sidecar::new(
        Source::Fly,
        Frame::Ned,
        settings.controller.scheme().map_or("custom", |s| s.name()),
        settings_json(&settings),
    );
    let tlog = match tlog {
        Some((_, w)) => Some(finish_tlog(w)?),
        None => None,
    };
    sidecar.extra = json!({ "report": report, "tlog": tlog });
    sidecar.link_senders = report.vehicle_link.senders.clone();
    if let Some(w) = warning {
        sidecar.notes.push(format!("parameter file: {w}"));
    }
    if report.log_records_lost > 0 {
        sidecar.notes.push(format!(
            "{} log records lost: {}",
            report.log_records_lost,
            report.log_errors.join("; ")
        ));
    }
    // The summary first: a sidecar that cannot be written (a full disk) is an error, but the
    // flight's figures are not lost with it.
    let metrics = metrics.finish();
    print_summary("fxtrack fly", &report, metrics.as_ref());
    println!("   log: {}", log_path.display());
    let sidecar_written = sidecar.write_next_to(&log_path);
    if report.log_records_lost > 0 {
        if let Err(e) = &sidecar_written {
            eprintln!("fxtrack: error: {}", crate::Chain(e));
        }
        return Err(CliError::LogIncomplete {
            path: log_path.display().to_string(),
            lost: report.log_records_lost,
            causes: report.log_errors.join("; "),
        });
    }
    sidecar_written?;
    Ok(flight_exit_code(&report))
}

/// The exit code of a flown session (README, "exit code"): 0 flown and handed over, 4 the
/// vehicle was taken back (pilot, ground station, its own failsafe), [`super::EXIT_DIVERGED`]
/// whenever the divergence guard tripped (also when the PID fallback then finished the
/// flight), 1 any other end (failsafe, mode or configuration refused).
pub fn flight_exit_code(report: &FlightReport) -> ExitCode {
    if report.counts.divergences > 0 {
        return ExitCode::from(super::EXIT_DIVERGED);
    }
    match report.phase {
        Phase::Done => ExitCode::SUCCESS,
        Phase::Released => ExitCode::from(4),
        _ => ExitCode::from(1),
    }
}

/// One SITL flight of the demo.
struct DemoFlight {
    report: FlightReport,
    records: Vec<LogRecord>,
    settings: Settings,
    log: PathBuf,
    /// Whether `log` (and its sidecar) could be written.
    log_written: Result<(), CliError>,
    /// The sidecar written next to `log`: the report's Runs table shows its source, scheme,
    /// frame and start time.
    sidecar: Sidecar,
}

/// A demo flight as the report draws it: its tracked part (from tracking start, in its own
/// time) with the flight's sidecar, so the Runs table names the run.
fn demo_report_log(label: &str, records: &[LogRecord], sidecar: &Sidecar) -> LabelledLog {
    let t0 = records
        .iter()
        .find(|r| r.phase == "tracking")
        .map_or(0.0, |r| r.t);
    let tracked: Vec<LogRecord> = records
        .iter()
        .filter(|r| r.phase == "tracking" || r.phase == "ending")
        .map(|r| LogRecord {
            t: r.t - t0,
            ..r.clone()
        })
        .collect();
    (label.to_owned(), Some(sidecar.clone()), tracked)
}

/// The `.tlog` of a demo flight: `--tlog FILE` for the first, `FILE-<label>.tlog` after.
fn tlog_for(path: &Path, label: &str, flights_before: usize) -> PathBuf {
    if flights_before == 0 {
        return path.to_path_buf();
    }
    let stem = path
        .file_stem()
        .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
    path.with_file_name(format!("{stem}-{label}.tlog"))
}

async fn demo_flight(
    args: &DemoArgs,
    settings: Settings,
    chosen: &[usize],
    label: &str,
    python: &Path,
    flights_before: usize,
) -> Result<DemoFlight, CliError> {
    let dir = args.out.join(label);
    CliError::create_dir(&dir)?;
    // The stub runs in sitl/: hand it absolute paths.
    let dir = std::path::absolute(&dir).map_err(|e| CliError::io(&dir, e))?;
    let cfg = ServiceConfig {
        vehicle: parse_endpoint("udpin:127.0.0.1:0", None)?,
        gcs: None,
        component_id: 191,
        signing: None,
        accept_unsigned_telemetry: false,
        pilot: PilotConfig {
            settings,
            trajectory: Trajectory::Paper,
            duration: Some(20.0),
            component_id: 191,
            system_id: 0,
            require_signed: false,
            chosen: chosen.to_vec(),
        },
        linger: Duration::from_secs(2),
        params_store: None,
    };
    let service = Service::open(cfg).await?;
    let tlog = args
        .tlog
        .as_deref()
        .map(|p| start_tlog(&tlog_for(p, label, flights_before)))
        .transpose()?;
    if let Some((sink, _)) = &tlog {
        service.record_tlog(sink);
    }
    let port = service
        .vehicle_addr()
        .map(|a| a.port())
        .ok_or_else(|| CliError::Internal("a UDP link without a local port".into()))?;
    let truth = dir.join("truth.csv");
    let mut stub_args: Vec<String> = [
        "--autopilot",
        &args.autopilot,
        "--model",
        &args.model,
        "--disturbance",
        "paper",
        "--lockstep",
        "--lockstep-timeout",
        "0.05",
        "--duration",
        "26",
        // Once fxtrack hands over to Hold the stub runs free: fast, so the demo does not wait.
        "--speed",
        "10",
        "--gcs",
        "none",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    stub_args.extend([
        "--connection".into(),
        format!("udpout:127.0.0.1:{port}"),
        "--truth".into(),
        truth.display().to_string(),
    ]);
    stub_args.extend([
        "--events".into(),
        dir.join("events.jsonl").display().to_string(),
    ]);
    if args.autopilot == "ardupilot" {
        stub_args.extend(["--start".into(), "landed:0,0".into()]);
    }
    stub_args.extend(args.stub_args.iter().cloned());
    let stub = Stub::spawn(&project_root(), python, &stub_args).await?;
    let mut records = Vec::new();
    let report = service
        .run(tokio::time::sleep(Duration::from_secs(120)), |r| {
            records.push(r)
        })
        .await?;
    let exit = stub.wait().await?;
    if exit.code != Some(0) {
        return Err(CliError::StubFailed { code: exit.code });
    }
    let rows = read_truth(&truth)?;
    merge_truth(&mut records, &rows);
    let log = match &args.common.log_dir {
        Some(d) => d.join(label).join("flight.csv"),
        None => dir.join("flight.csv"),
    };
    let mut sidecar = Sidecar::new(Source::Demo, Frame::Ned, label, settings_json(&settings));
    let tlog = match tlog {
        Some((_, w)) => Some(finish_tlog(w)?),
        None => None,
    };
    sidecar.extra = json!({ "report": report, "stub": exit.summary, "tlog": tlog });
    sidecar.link_senders = report.vehicle_link.senders.clone();
    // Kept, not returned early: the flight is in memory, and its summary and report are
    // still given when the log cannot be written (a full disk).
    let log_written = write_log(&log, &records, &sidecar);
    Ok(DemoFlight {
        report,
        records,
        settings,
        log,
        log_written,
        sidecar,
    })
}

/// Runs `fxtrack demo`.
pub fn demo(args: &DemoArgs) -> Result<ExitCode, CliError> {
    let (_, _, mut settings, _, chosen) = settings(&args.common)?;
    if args.autopilot == "ardupilot" {
        settings.flight.arm = true;
        // The stub starts with ArduPilot's own GUID_OPTIONS (0); fxtrack sets 48 for the
        // flight and restores it.
        settings.flight.configure_autopilot = true;
    }
    let python = ensure_python(&project_root())?;
    let rt = runtime()?;
    let flavour = if args.autopilot == "ardupilot" {
        "ArduPilot"
    } else {
        "PX4"
    };
    // The stub takes the last of repeated options: a `--stub-arg=--disturbance=...` replaces
    // the demo's paper disturbance.
    let sa = &args.stub_args;
    let disturbance = (0..sa.len())
        .rev()
        .find_map(|i| match sa[i].strip_prefix("--disturbance") {
            Some(d) if d.starts_with('=') => Some(d[1..].to_string()),
            Some("") => sa.get(i + 1).cloned(),
            _ => None,
        })
        .map_or_else(
            || "paper disturbance".to_string(),
            |d| format!("disturbance {d}"),
        );
    println!(
        "fxtrack demo: {flavour}-flavour SITL stub ({}), lockstep, {disturbance}, paper trajectory for 20 s",
        args.model
    );
    let mut progress =
        crate::report::progress::Progress::new("demo", if args.no_compare { 1.0 } else { 2.0 });
    let main_label = settings
        .controller
        .scheme()
        .map_or("custom", |s| s.name())
        .to_string();
    let main = rt.block_on(demo_flight(
        args,
        settings,
        &chosen,
        &main_label,
        &python,
        0,
    ))?;
    progress.set(1.0);
    let mut flights = vec![(main_label.clone(), main)];
    if !args.no_compare && settings.controller.scheme() != Some(Scheme::Pid) {
        let mut pid_settings = Settings {
            controller: settings.controller.with_scheme(Scheme::Pid),
            ..settings
        };
        // The comparison flight measures the baseline under the paper's deliberately large
        // disturbance, where it strays metres off track on the rigid body (1.4 m RMS): the
        // divergence guard would stop it within seconds, so it is off for that flight only.
        pid_settings.flight.divergence_error = 1000.0;
        pid_settings.flight.divergence_floor = 999.0;
        let pid = rt.block_on(demo_flight(args, pid_settings, &chosen, "pid", &python, 1))?;
        flights.push(("pid".to_string(), pid));
        progress.set(2.0);
    }
    progress.finish();
    // The main flight's verdict before the flights are consumed into the report's logs.
    let ok = flights[0].1.report.succeeded();
    let final_phase = flights[0].1.report.phase.name();
    let mut logs = Vec::new();
    let mut log_failure = None;
    for (label, f) in flights {
        let metrics = tracking_metrics(&f.records, &f.settings, Some((6.0, 20.0)));
        print_summary(
            &format!("{label} (RMS over 6-20 s of tracking)"),
            &f.report,
            metrics.as_ref(),
        );
        match f.log_written {
            Ok(()) => println!("   log: {}", f.log.display()),
            Err(e) => {
                println!("   log: NOT WRITTEN ({})", crate::Chain(&e));
                log_failure.get_or_insert(e);
            }
        }
        logs.push(demo_report_log(&label, &f.records, &f.sidecar));
    }
    let opts = crate::report::ReportOptions {
        title: "fxtrack demo flight (SITL, paper trajectory and disturbance)".into(),
        ..Default::default()
    };
    let report_dir = args.out.join("report");
    let summary = crate::report::render_report(&logs, &report_dir, &opts)?;
    println!(
        "report: {} figures, {}",
        summary.figures.len(),
        report_dir.join("index.html").display()
    );
    if !ok {
        eprintln!("fxtrack demo: the flight did not complete (final phase {final_phase})");
    }
    if let Some(e) = log_failure {
        return Err(e);
    }
    Ok(if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flightlog::testutil::{TempDir, synthetic_log};

    #[test]
    fn the_settle_line_says_what_settle_means_per_axis() {
        let mut records = synthetic_log(400, 0.01, 2.0, 1);
        records.iter_mut().for_each(|r| r.phase = "tracking".into());
        let m = tracking_metrics(&records, &Settings::flight(), None).expect("metrics");
        let m = Metrics {
            settle_pos: [None, None, Some(37.56)],
            ..m
        };
        let line = settle_line(&m);
        for part in [
            "settle x/y/z",
            "after tracking began",
            "|error| stays within the band to the end",
            "never: not settled",
            "position < 0.1 m never/never/37.56",
            "velocity < 0.1 m/s",
        ] {
            assert!(line.contains(part), "{part:?} missing from: {line}");
        }
    }

    #[test]
    fn demo_report_runs_table_shows_the_sidecars_fields() {
        let dir = TempDir::new("demo-runs");
        let records = synthetic_log(400, 0.01, 2.0, 1);
        let mut side = Sidecar::new(Source::Demo, Frame::Ned, "fido-adp", json!({}));
        side.start_time = "2026-01-02T03:04:05.678Z".into();
        // The sidecar as the demo writes it and a reader gets it back.
        let log = dir.path().join("flight.csv");
        let path = side.write_next_to(&log).expect("sidecar written");
        let side = Sidecar::read(&path).expect("sidecar read back");
        let entry = demo_report_log("fido-adp", &records, &side);
        // Only the tracked part, rebased to tracking start.
        assert!(entry.2.iter().all(|r| r.phase != "hold"));
        assert_eq!(entry.2.first().map(|r| r.t), Some(0.0));
        let out = dir.path().join("report");
        crate::report::render_report(&[entry], &out, &crate::report::ReportOptions::default())
            .expect("renders");
        let md = std::fs::read_to_string(out.join("summary.md")).expect("summary.md");
        let row = format!(
            "| fido-adp | demo | fido-adp | ned | 2026-01-02T03:04:05.678Z | {} |",
            env!("CARGO_PKG_VERSION")
        );
        assert!(md.contains(&row), "{md}");
        let html = std::fs::read_to_string(out.join("index.html")).expect("index.html");
        for cell in [
            "<td>demo</td>",
            "<td>ned</td>",
            "<td>2026-01-02T03:04:05.678Z</td>",
        ] {
            assert!(html.contains(cell), "{cell} not in the html");
        }
    }
}
