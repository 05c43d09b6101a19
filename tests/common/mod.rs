//! Shared harness of the SITL integration tests: bootstraps the stub's Python environment
//! (failing loudly if it cannot), runs fxtrack's service against `python -m fxsitl` on
//! ephemeral loopback ports, and collects fxtrack's records and the stub's truth and events.

#![allow(dead_code)] // each test binary uses a different part

pub mod fake_px4;
pub mod frames;

use std::path::{Path, PathBuf};
use std::sync::{Condvar, Mutex, OnceLock, PoisonError};
use std::time::Duration;

use fxtrack::control::config::Limits;
use fxtrack::control::types::Vec3;
use fxtrack::flightlog::{LogRecord, LogWriter, TruthRow, merge_truth, read_log, read_truth};
use fxtrack::link::parse_endpoint;
use fxtrack::link::signing::SigningConfig;
use fxtrack::params::Settings;
use fxtrack::params::store::ParamStore;
use fxtrack::pilot::PilotConfig;
use fxtrack::service::{FlightReport, Service, ServiceConfig};
use fxtrack::sitl::{Stub, StubExit, ensure_python, project_root};
use fxtrack::trajectory::Trajectory;

/// The stub's interpreter, built once per test binary. Panics with the reason when Python
/// or pymavlink cannot be set up: these tests never skip.
pub fn python() -> &'static Path {
    static PY: OnceLock<PathBuf> = OnceLock::new();
    PY.get_or_init(|| {
        ensure_python(&project_root())
            .unwrap_or_else(|e| panic!("SITL tests need Python 3 with pip: {e}"))
    })
}

/// How many SITL flights (a stub plus fxtrack, both busy in lockstep) one test binary runs at
/// once: `FXTRACK_TEST_FLIGHTS`, default 2. Cargo runs the test binaries one after another
/// and the tests inside one binary in parallel (one thread per core), so this bounds the
/// flights on the machine whatever its core count. Measured on the 2-core development
/// machine (the sitl_flight tests, 11 flights): one at a time 70 s, two at a time 46 s, so
/// two; the assertions hold either way (no wall-clock windows, only hang guards).
pub fn flight_slots() -> usize {
    static N: OnceLock<usize> = OnceLock::new();
    *N.get_or_init(|| {
        std::env::var("FXTRACK_TEST_FLIGHTS")
            .ok()
            .and_then(|v| v.parse::<usize>().ok())
            .filter(|n| *n > 0)
            .unwrap_or(2)
    })
}

/// Switches the divergence guard off (bound and growth floor at their largest): for the
/// comparison flights that measure a controller known to stray metres off track under the
/// paper's disturbance (the PID baseline on the rigid body: 1.4 m RMS), which the guard would
/// otherwise stop within seconds.
pub fn without_divergence_guard(settings: &mut Settings) {
    settings.flight.divergence_error = 1000.0;
    settings.flight.divergence_floor = 999.0;
}

/// A held slot of [`flight_slots`]; released on drop (also when the test panics).
pub struct FlightSlot(());

impl Drop for FlightSlot {
    fn drop(&mut self) {
        let (count, cv) = slots();
        *count.lock().unwrap_or_else(PoisonError::into_inner) -= 1;
        cv.notify_one();
    }
}

fn slots() -> &'static (Mutex<usize>, Condvar) {
    static SLOTS: OnceLock<(Mutex<usize>, Condvar)> = OnceLock::new();
    SLOTS.get_or_init(|| (Mutex::new(0), Condvar::new()))
}

/// Waits for a free flight slot. [`fly`] takes one; a test that runs the stub itself
/// should hold one for as long as the stub runs.
pub fn flight_slot() -> FlightSlot {
    let (count, cv) = slots();
    let mut n = count.lock().unwrap_or_else(PoisonError::into_inner);
    while *n >= flight_slots() {
        n = cv.wait(n).unwrap_or_else(PoisonError::into_inner);
    }
    *n += 1;
    FlightSlot(())
}

/// A fresh scratch directory for one test.
/// Runs the `fxtrack` binary with `args` in `dir` (no `RUST_LOG`); returns (exit code,
/// stdout, stderr).
pub fn run_fxtrack(dir: &Path, args: &[&str]) -> (Option<i32>, String, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_fxtrack"))
        .args(args)
        .current_dir(dir)
        .env_remove("RUST_LOG")
        .output()
        .expect("fxtrack runs");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

pub fn scratch(name: &str) -> PathBuf {
    let dir = project_root()
        .join("target")
        .join("test-scratch")
        .join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

/// One flight's setup.
pub struct Flight {
    /// Test name (scratch directory).
    pub name: String,
    /// fxtrack's settings.
    pub settings: Settings,
    /// Trajectory and length.
    pub trajectory: Trajectory,
    /// Tracking duration, s.
    pub duration: Option<f64>,
    /// Stub arguments beyond the connection, lockstep and output files.
    pub stub_args: Vec<String>,
    /// Simulated seconds the stub runs.
    pub stub_duration: f64,
    /// Wall-clock bound on fxtrack's session, s: a hang guard, generous on purpose.
    pub wall_limit: f64,
    /// Inject the shutdown (Ctrl-C in the binary) right after fxtrack's `n`-th tracking
    /// record: an event trigger, independent of how fast the machine runs the lockstep.
    pub stop_after_tracking: Option<usize>,
    /// The stub's pace when it runs free (before and after fxtrack streams).
    pub speed: f64,
    /// fxtrack's own ground-station link (e.g. `udpin:127.0.0.1:0`), if any.
    pub fxtrack_gcs: Option<String>,
    /// Give the stub a ground-station port (`udpin:127.0.0.1:0`) forwarding to fxtrack.
    pub stub_gcs: bool,
    /// Persist parameter changes to this file (loaded at start).
    pub params_file: Option<PathBuf>,
    /// MAVLink 2 signing key file for fxtrack (and `require_signed`).
    pub signing_key: Option<PathBuf>,
    /// With signing, act on unsigned vehicle telemetry.
    pub accept_unsigned_telemetry: bool,
    /// The stub withholds estimates until the client has finished (`--hold-estimates-until`):
    /// fxtrack waits for them, serving parameters, for as long as the client needs, an event
    /// trigger instead of a wall-clock window. The held time is added to the stub's duration.
    pub hold_for_client: bool,
    /// Started once both sides are up, with the ports; runs beside the flight (a ground
    /// station client, a traffic generator...). Its result is returned in the outcome.
    pub client: Option<Box<dyn FnOnce(Ports) -> std::thread::JoinHandle<serde_json::Value> + Send>>,
}

/// The ports a client can talk to.
#[derive(Debug, Clone, Copy)]
pub struct Ports {
    /// fxtrack's vehicle link (UDP).
    pub fxtrack_vehicle: u16,
    /// fxtrack's own ground-station link, if configured.
    pub fxtrack_gcs: Option<u16>,
    /// The stub's ground-station port, if configured.
    pub stub_gcs: Option<u16>,
    /// The stub's offboard link port.
    pub stub_link: Option<u16>,
}

impl Flight {
    /// A PX4 lockstep flight of `trajectory` with the flight defaults.
    pub fn new(
        name: &str,
        trajectory: Trajectory,
        duration: Option<f64>,
        stub_duration: f64,
    ) -> Self {
        Self {
            name: name.to_string(),
            settings: Settings::flight(),
            trajectory,
            duration,
            stub_args: Vec::new(),
            stub_duration,
            wall_limit: 60.0,
            stop_after_tracking: None,
            speed: 5.0,
            fxtrack_gcs: None,
            stub_gcs: false,
            params_file: None,
            signing_key: None,
            accept_unsigned_telemetry: false,
            hold_for_client: false,
            client: None,
        }
    }

    /// Adds stub arguments.
    pub fn stub(mut self, args: &[&str]) -> Self {
        self.stub_args.extend(args.iter().map(|s| s.to_string()));
        self
    }
}

/// What a flight produced.
pub struct Outcome {
    /// fxtrack's report.
    pub report: FlightReport,
    /// fxtrack's log records, truth merged in.
    pub records: Vec<LogRecord>,
    /// The stub's truth rows.
    pub truth: Vec<TruthRow>,
    /// The stub's events.
    pub events: Vec<serde_json::Value>,
    /// The stub's exit.
    pub stub: StubExit,
    /// The client's result, if a client ran.
    pub client: Option<serde_json::Value>,
    /// Scratch directory.
    pub dir: PathBuf,
}

impl Outcome {
    /// `DO_SET_MODE` commands the stub received: (sim time, param2, param3, result).
    pub fn mode_commands(&self) -> Vec<(f64, f64, f64, i64)> {
        self.events_of("command")
            .into_iter()
            .filter(|e| e["command"] == 176)
            .map(|e| {
                (
                    e["t"].as_f64().unwrap_or(-1.0),
                    e["params"][1].as_f64().unwrap_or(-1.0),
                    e["params"][2].as_f64().unwrap_or(-1.0),
                    e["result"].as_i64().unwrap_or(-1),
                )
            })
            .collect()
    }

    /// The first `DO_SET_MODE` to PX4's Hold (main mode 4 AUTO, sub mode 3 LOITER).
    pub fn first_hold(&self) -> Option<(f64, f64, f64, i64)> {
        self.mode_commands()
            .into_iter()
            .find(|c| c.1 == 4.0 && c.2 == 3.0)
    }

    /// Events of one kind.
    pub fn events_of(&self, kind: &str) -> Vec<&serde_json::Value> {
        self.events.iter().filter(|e| e["event"] == kind).collect()
    }

    /// Vehicle time when tracking started, s.
    pub fn tracking_start(&self) -> Option<f64> {
        self.records
            .iter()
            .find(|r| r.phase == "tracking")
            .and_then(|r| r.vehicle_time)
    }

    /// RMS of the true position error over `[a, b]` s after tracking started.
    pub fn rms_position(&self, a: f64, b: f64) -> f64 {
        let start = self.tracking_start().expect("tracked");
        let errs: Vec<f64> = self
            .records
            .iter()
            .filter(|r| r.phase == "tracking" || r.phase == "ending")
            .filter_map(|r| {
                let tau = r.vehicle_time? - start;
                let p = r.p_true.unwrap_or(r.state.p);
                (tau >= a && tau <= b).then(|| (p - r.reference.p).norm_squared())
            })
            .collect();
        assert!(
            errs.len() > 10,
            "too few samples in [{a}, {b}]: {}",
            errs.len()
        );
        (errs.iter().sum::<f64>() / errs.len() as f64).sqrt()
    }
}

/// Runs one flight: fxtrack's service on an ephemeral port, the stub in lockstep.
pub fn fly(flight: Flight) -> Outcome {
    fly_with(flight, |_| {})
}

/// [`fly`], with `tweak` adjusting fxtrack's service configuration before it opens (for
/// example a longer linger after a failsafe).
pub fn fly_with(mut flight: Flight, tweak: impl FnOnce(&mut ServiceConfig)) -> Outcome {
    let python = python().to_path_buf();
    let _slot = flight_slot();
    let dir = scratch(&flight.name);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    rt.block_on(async move {
        let signing = flight
            .signing_key
            .as_ref()
            .map(|k| SigningConfig::from_key_file(k, 0).expect("signing key"));
        let (settings, params_store) = match &flight.params_file {
            Some(path) => {
                let base = flight.settings;
                let loaded = ParamStore::load(path, &base).expect("params file");
                if let Some(w) = &loaded.warning {
                    println!("params file warning: {w}");
                }
                (loaded.settings, Some((loaded.store, base)))
            }
            None => (flight.settings, None),
        };
        let mut cfg = ServiceConfig {
            vehicle: parse_endpoint("udpin:127.0.0.1:0", None).expect("endpoint"),
            gcs: flight
                .fxtrack_gcs
                .as_deref()
                .map(|g| parse_endpoint(g, None).expect("gcs endpoint")),
            component_id: 191,
            signing: signing.clone(),
            accept_unsigned_telemetry: flight.accept_unsigned_telemetry,
            pilot: PilotConfig {
                settings,
                trajectory: flight.trajectory.clone(),
                duration: flight.duration,
                component_id: 191,
                system_id: 0,
                require_signed: signing.is_some(),
                chosen: Vec::new(),
            },
            linger: Duration::from_secs(2),
            params_store,
        };
        tweak(&mut cfg);
        let mut service = Service::open(cfg).await.expect("service");
        // The CSV log as `fxtrack fly` writes it, on the service's writer thread.
        let log_path = dir.join("fxtrack.csv");
        service.log_to(Box::new(LogWriter::create(&log_path).expect("log file")));
        let port = service.vehicle_addr().expect("bound").port();
        let truth_path = dir.join("truth.csv");
        let events_path = dir.join("events.jsonl");
        let mut args: Vec<String> = vec![
            "--connection".into(),
            format!("udpout:127.0.0.1:{port}"),
            "--gcs".into(),
            if flight.stub_gcs {
                "udpin:127.0.0.1:0".into()
            } else {
                "none".into()
            },
            "--lockstep".into(),
            // Shorter than fxtrack's 0.2 s staleness limit: when fxtrack rightly does not
            // answer an estimate (it rejected it), the simulator moves on before that limit,
            // as real time would.
            "--lockstep-timeout".into(),
            "0.05".into(),
            "--speed".into(),
            flight.speed.to_string(),
            "--duration".into(),
            flight.stub_duration.to_string(),
            "--truth".into(),
            truth_path.display().to_string(),
            "--events".into(),
            events_path.display().to_string(),
        ];
        args.extend(flight.stub_args.iter().cloned());
        let release =
            (flight.hold_for_client && flight.client.is_some()).then(|| dir.join("client-done"));
        if let Some(path) = &release {
            args.push("--hold-estimates-until".into());
            args.push(path.display().to_string());
        }
        let fxtrack_gcs = service.gcs_addr().map(|a| a.port());
        let stub = Stub::spawn(&project_root(), &python, &args)
            .await
            .expect("stub starts");
        let ports = Ports {
            fxtrack_vehicle: port,
            fxtrack_gcs,
            stub_gcs: stub.ready.gcs_port,
            stub_link: stub.ready.link_port,
        };
        let client = flight.client.take().map(|start| {
            let handle = start(ports);
            match release {
                // Releases the estimates once the client is done, also when it panicked
                // (the panic then fails the test when the outcome is collected).
                Some(path) => std::thread::spawn(move || {
                    let result = handle.join();
                    std::fs::write(&path, b"").expect("release the estimates");
                    result.unwrap_or_else(|panic| std::panic::resume_unwind(panic))
                }),
                None => handle,
            }
        });
        let mut records: Vec<LogRecord> = Vec::new();
        let wall = tokio::time::sleep(Duration::from_secs_f64(flight.wall_limit));
        let stop = tokio::sync::Notify::new();
        let shutdown = async {
            tokio::select! {
                () = wall => {}
                () = stop.notified() => {}
            }
        };
        let stop_after = flight.stop_after_tracking;
        let mut tracked = 0usize;
        let report = service
            .run(shutdown, |r| {
                if r.phase == "tracking" {
                    tracked += 1;
                    if stop_after == Some(tracked) {
                        // Stored permit: the shutdown future sees it on its next poll.
                        stop.notify_one();
                    }
                }
                records.push(r);
            })
            .await
            .expect("service runs");
        // The writer was drained before `run` returned: every record is in the log.
        assert_eq!(
            (report.log_records_lost, report.log_records_written),
            (0, records.len() as u64),
            "{:?}",
            report.log_errors
        );
        let (_, logged) = read_log(&log_path).expect("log reads back");
        assert_eq!(logged.len(), records.len());
        let stub = tokio::time::timeout(Duration::from_secs(120), stub.wait())
            .await
            .expect("stub ends")
            .expect("stub exit");
        let truth = read_truth(&truth_path).expect("truth");
        merge_truth(&mut records, &truth);
        let events = std::fs::read_to_string(&events_path)
            .expect("events")
            .lines()
            .filter(|l| !l.trim().is_empty())
            .map(|l| serde_json::from_str(l).expect("event json"))
            .collect();
        let client = client.map(|h| h.join().expect("client thread"));
        Outcome {
            report,
            records,
            truth,
            events,
            stub,
            client,
            dir,
        }
    })
}

/// Which port a ground-station client talks to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GcsRoute {
    /// The stub's ground-station port: requests reach fxtrack through the vehicle's
    /// forwarding, as on a real drone.
    Forwarded,
    /// fxtrack's own `--gcs` link, directly.
    Direct,
}

impl GcsRoute {
    /// The port of this route, if the flight configured it.
    pub fn port(self, ports: &Ports) -> Option<u16> {
        match self {
            GcsRoute::Forwarded => ports.stub_gcs,
            GcsRoute::Direct => ports.fxtrack_gcs,
        }
    }
}

/// Runs `sitl/clients/gcs_client.py --connect udpout:127.0.0.1:PORT ARGS` to completion and
/// returns `{"exit": code, "out": its JSON (null if it printed none), "stderr": text}`.
pub fn run_gcs_client(port: u16, args: &[String]) -> serde_json::Value {
    let root = project_root();
    let out = std::process::Command::new(python())
        .arg(root.join("sitl/clients/gcs_client.py"))
        .arg("--connect")
        .arg(format!("udpout:127.0.0.1:{port}"))
        .args(args)
        .current_dir(&root)
        .output()
        .expect("run gcs_client.py");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let parsed: serde_json::Value = stdout
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .and_then(|l| serde_json::from_str(l).ok())
        .unwrap_or(serde_json::Value::Null);
    serde_json::json!({
        "exit": out.status.code(),
        "out": parsed,
        "stderr": String::from_utf8_lossy(&out.stderr),
    })
}

/// A [`Flight::client`] that runs `gcs_client.py ARGS` against `route` once both sides are
/// up (see [`run_gcs_client`]).
pub fn gcs_client_hook(
    route: GcsRoute,
    args: Vec<String>,
) -> Box<dyn FnOnce(Ports) -> std::thread::JoinHandle<serde_json::Value> + Send> {
    Box::new(move |ports: Ports| {
        let port = route
            .port(&ports)
            .unwrap_or_else(|| panic!("the flight has no {route:?} ground-station port"));
        std::thread::spawn(move || run_gcs_client(port, &args))
    })
}

/// The scratch directory [`fly`] gives a flight named `name` (not created here), so that a
/// client can watch the stub's events file while the flight runs.
pub fn scratch_path(name: &str) -> PathBuf {
    project_root()
        .join("target")
        .join("test-scratch")
        .join(format!("{name}-{}", std::process::id()))
}

/// Polls the stub's events file in `dir` (wall time) until an event of `kind` appears;
/// false if none did within `timeout`.
pub fn wait_for_event(dir: &Path, kind: &str, timeout: Duration) -> bool {
    let start = std::time::Instant::now();
    let needle = format!("\"event\": \"{kind}\"");
    while start.elapsed() < timeout {
        if std::fs::read_to_string(dir.join("events.jsonl"))
            .is_ok_and(|s| s.contains(&needle) || s.contains(&needle.replace(": ", ":")))
        {
            return true;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    false
}

/// Why the kinematic NED acceleration `a` (m/s^2) breaks the output limits, if it does
/// (`tol` absorbs the f32 narrowing on the wire and the stub's 6-decimal truth log).
pub fn limit_violation(a: &Vec3, limits: &Limits, gravity: f64, tol: f64) -> Option<String> {
    if !a.iter().all(|x| x.is_finite()) {
        return Some(format!("non-finite {a:?}"));
    }
    let up = -a.z;
    if up > limits.a_up_max + tol || up < -limits.a_down_max - tol {
        return Some(format!("vertical {up}"));
    }
    let h = a.xy().norm();
    if h > limits.a_h_max + tol {
        return Some(format!("horizontal {h}"));
    }
    if (h / (gravity + up)).atan() > limits.tilt_max + tol {
        return Some(format!("tilt {} rad", (h / (gravity + up)).atan()));
    }
    None
}

/// A writer into a shared buffer (for [`capture_logs`]).
#[derive(Clone, Default)]
pub struct SharedBuf(pub std::sync::Arc<std::sync::Mutex<Vec<u8>>>);

impl std::io::Write for SharedBuf {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .extend_from_slice(buf);
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// Runs `f` with every tracing event of this thread, down to TRACE, formatted into a buffer;
/// returns `f`'s result and the text. [`fly`] runs the service on the calling thread, so a
/// flight inside `f` is captured.
pub fn capture_logs<T>(f: impl FnOnce() -> T) -> (T, String) {
    let buf = SharedBuf::default();
    let writer = buf.clone();
    let subscriber = tracing_subscriber::fmt()
        .with_max_level(tracing::Level::TRACE)
        .with_ansi(false)
        .with_writer(move || writer.clone())
        .finish();
    let out = tracing::subscriber::with_default(subscriber, f);
    let text = String::from_utf8_lossy(
        &buf.0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner),
    )
    .into_owned();
    (out, text)
}

/// A hover flown at real time (the stub paces its silence; 0.2 s of fxtrack's clock is 0.2 s
/// of the vehicle's) with the estimates blacked out over `window` (`"FROM:TO"`, s): it must
/// end in Failsafe. Returns the outcome and the first Hold command.
pub fn fly_blackout(name: &str, window: &str, duration: f64) -> (Outcome, (f64, f64, f64, i64)) {
    let mut f = Flight::new(
        name,
        fxtrack::trajectory::Trajectory::Hover { altitude: 0.0 },
        Some(30.0),
        duration,
    )
    .stub(&["--blackout", window]);
    f.speed = 1.0;
    let o = fly(f);
    assert_eq!(
        o.report.phase,
        fxtrack::vehicle::Phase::Failsafe,
        "{:?}",
        o.report.phases
    );
    let first = o.first_hold().expect("Hold commanded");
    (o, first)
}
