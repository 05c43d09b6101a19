//! Long runs (issue: hardening): one simulated hour of the paper scenario at flight
//! settings keeps the adaptive states bounded (and the printed law, without `lambda_max`,
//! does not); ten minutes of SITL hover keep fxtrack's memory flat; the pilot never queues
//! stale setpoints and its outbound queues stay bounded.

use crate::common;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::common::fake_px4::{FakePx4, pilot, rx};
use fxtrack::control::Controller;
use fxtrack::control::config::{ControllerConfig, Scheme};
use fxtrack::control::types::{Engagement, StepInput};
use fxtrack::link::messages::{Inbound, LinkId, Outbound, ParamRequest, Target};
use fxtrack::sim::SimSpec;
use fxtrack::sitl::project_root;
use fxtrack::trajectory::Trajectory;

// ---------------------------------------------------------------------------------------
// One simulated hour, offline.
// ---------------------------------------------------------------------------------------

/// Maxima of the adaptive states over one window of a long run.
#[derive(Debug, Clone, Copy, Default)]
struct Maxima {
    lambda1: f64,
    lambda2: f64,
    /// Largest |W_i|.
    w: f64,
    m: f64,
    n: f64,
    /// Largest position error, m.
    e_p: f64,
    /// Smallest lambda1 over the channels at the end of the window.
    lambda1_min_end: f64,
}

impl Maxima {
    fn merge(&mut self, o: &Maxima) {
        self.lambda1 = self.lambda1.max(o.lambda1);
        self.lambda2 = self.lambda2.max(o.lambda2);
        self.w = self.w.max(o.w);
        self.m = self.m.max(o.m);
        self.n = self.n.max(o.n);
        self.e_p = self.e_p.max(o.e_p);
        self.lambda1_min_end = o.lambda1_min_end;
    }
}

/// Flies the paper scenario (NED, paper disturbance, ideal autopilot) for `duration` s at
/// 50 Hz with `cfg`; returns the maxima of each `window`-second window. Stops early (with
/// the time) if the controller refuses a step.
fn long_run(cfg: ControllerConfig, duration: f64, window: f64) -> (Vec<Maxima>, Option<f64>) {
    let mut spec = SimSpec::flight(cfg);
    spec.dt = 0.02;
    let frame = spec.frame();
    let mut c = Controller::new(cfg).expect("controller");
    let mut x = spec.initial;
    let steps = (duration / spec.dt).round() as u64;
    let per_window = (window / spec.dt).round() as u64;
    let mut windows = Vec::new();
    let mut cur = Maxima::default();
    for k in 0..=steps {
        let t = k as f64 * spec.dt;
        let reference = spec.trajectory.sample_in(t, frame);
        let input = StepInput {
            state: x,
            reference,
            dt: spec.dt,
            engagement: Engagement::Engaged,
        };
        let out = match c.step(&input) {
            Ok(out) => out,
            Err(_) => return (windows, Some(t)),
        };
        let d = c.diagnostics();
        let w = out.w.as_slice().iter().fold(0.0f64, |m, v| m.max(v.abs()));
        cur.merge(&Maxima {
            lambda1: out.lambda1.max(),
            lambda2: out.lambda2.max(),
            w,
            m: d.m_max,
            n: d.n_max,
            e_p: if t > 10.0 {
                (x.p - reference.p).norm()
            } else {
                0.0
            },
            lambda1_min_end: out.lambda1.min(),
        });
        if k > 0 && k % per_window == 0 {
            windows.push(cur);
            cur = Maxima::default();
        }
        x = spec.plant.step(t, &x, &out.u, spec.dt);
    }
    (windows, None)
}

#[test]
fn one_hour_at_flight_settings_stays_bounded_and_the_printed_law_does_not() {
    let hour = 3600.0;
    let window = 600.0;
    // The AFXDO at flight settings (its gains bounded) against the printed law; the flight
    // default's Kalman observer has no adaptive gains to grow.
    let bounded_cfg = fxtrack::params::Settings::flight()
        .controller
        .with_scheme(Scheme::AfxdoAdp);
    let mut printed_cfg = bounded_cfg;
    printed_cfg.observer.lambda_max = None;
    // Both hours at once: two cores.
    let printed = std::thread::spawn(move || long_run(printed_cfg, hour, window));
    let (bounded, failed) = long_run(bounded_cfg, hour, window);
    let (printed, printed_failed) = printed.join().expect("printed-law run");

    assert_eq!(failed, None, "the bounded controller refused a step");
    assert_eq!(bounded.len(), 6);
    let mut all = Maxima::default();
    for (i, w) in bounded.iter().enumerate() {
        println!(
            "bounded {:>2}-{:>2} min: lambda1 {:.4} lambda2 {:.4} |W| {:.6} |M| {:.3e} |N| {:.3e} |e_p| {:.4} m",
            i * 10,
            i * 10 + 10,
            w.lambda1,
            w.lambda2,
            w.w,
            w.m,
            w.n,
            w.e_p
        );
        all.merge(w);
    }
    for (i, w) in printed.iter().enumerate() {
        println!(
            "printed {:>2}-{:>2} min: lambda1 {:.4} (min {:.4}) lambda2 {:.4} |W| {:.6} |M| {:.3e} |N| {:.3e} |e_p| {:.4} m",
            i * 10,
            i * 10 + 10,
            w.lambda1,
            w.lambda1_min_end,
            w.lambda2,
            w.w,
            w.m,
            w.n,
            w.e_p
        );
    }
    println!("bounded, 1 h maxima: {all:?}");
    let lambda_max = bounded_cfg.observer.lambda_max.expect("flight bound");
    assert!(all.lambda1 <= lambda_max && all.lambda2 <= lambda_max);
    assert!(all.w < bounded_cfg.critic.w_max, "|W| reached the clip");
    assert_no_drift(&bounded);

    // The printed law: lambda1' = l1 |e~|^(1-2 beta) + mu1 >= mu1, so lambda1(t) >= mu1 t.
    let mu1 = printed_cfg.observer.mu1;
    let end = printed.last().copied().unwrap_or_default();
    let lasted = printed_failed.unwrap_or(hour);
    println!(
        "printed law (no lambda_max): ran {lasted:.0} s; lambda1 at the end {:.4} (min over \
         channels), max {:.4}; lambda2 max {:.4}; mu1 t = {:.4}; |e_p| max in the last window {:.4} m",
        end.lambda1_min_end,
        end.lambda1,
        end.lambda2,
        mu1 * lasted,
        end.e_p
    );
    assert!(end.lambda1_min_end >= mu1 * lasted * (1.0 - 1e-9));
    assert!(
        end.lambda1_min_end > 20.0 * lambda_max,
        "far beyond the flight bound"
    );
    // Still growing linearly in the second half hour, by at least mu1 per second.
    let half = printed[2].lambda1_min_end;
    assert!(
        end.lambda1_min_end - half >= mu1 * (lasted - 1800.0) * (1.0 - 1e-9),
        "{half} at 30 min, {} at the end",
        end.lambda1_min_end
    );
}

#[test]
fn one_hour_of_the_flight_default_stays_bounded() {
    // The Kalman observer and the per-axis critic for an hour: no state drifts once the
    // first ten minutes are over, and tracking stays as good.
    let cfg = fxtrack::params::Settings::flight().controller;
    let (windows, failed) = long_run(cfg, 3600.0, 600.0);
    assert_eq!(failed, None, "the flight default refused a step");
    assert_eq!(windows.len(), 6);
    println!("flight default, 10-20 min maxima: {:?}", windows[1]);
    assert!(
        windows.iter().all(|w| w.w < cfg.critic.w_max),
        "|W| reached the clip"
    );
    assert_no_drift(&windows);
}

/// No drift: once the initial transient is over (first ten minutes), no later window exceeds
/// the second one by more than 1 % (plus 1e-6 for values near zero), for every state, and
/// tracking stays as good.
fn assert_no_drift(windows: &[Maxima]) {
    let settled = windows[1];
    for (i, w) in windows.iter().enumerate().skip(2) {
        for (name, a, b) in [
            ("|W|", settled.w, w.w),
            ("|M|", settled.m, w.m),
            ("|N|", settled.n, w.n),
            ("|e_p|", settled.e_p, w.e_p),
        ] {
            assert!(
                b <= 1.01 * a + 1e-6,
                "{name} grew: {a} at 10-20 min, {b} in window {i}"
            );
        }
    }
}

// ---------------------------------------------------------------------------------------
// No queue grows without bound.
// ---------------------------------------------------------------------------------------

#[test]
fn stale_setpoints_are_replaced_never_queued_and_queues_stay_bounded() {
    let mut p = pilot(Trajectory::Hover { altitude: 0.0 }, None);
    let mut v = FakePx4::new();
    v.engage(&mut p, 1.0);
    // A thousand estimates while the service is not sending (a stalled socket): only the
    // newest setpoint is waiting afterwards.
    let before = p.counts();
    let mut last_stamp_ms = 0;
    for _ in 0..1000 {
        v.t_ms += 20;
        v.now_ms += 20;
        last_stamp_ms = v.t_ms;
        let est = v.estimate();
        p.handle_received(v.now(), &rx(Inbound::Estimate(est)), true);
        while p.poll_record().is_some() {}
    }
    let now = v.now();
    let mut setpoints = Vec::new();
    while let Some(tx) = p.poll_transmit(now) {
        if let Outbound::Setpoint(sp) = tx.message {
            setpoints.push(sp);
        }
    }
    assert_eq!(setpoints.len(), 1, "stale setpoints were queued");
    assert_eq!(
        u64::from(setpoints[0].time_boot_ms),
        last_stamp_ms,
        "not the newest"
    );
    let after = p.counts();
    assert_eq!(after.setpoints - before.setpoints, 1000);
    assert_eq!(
        after.setpoints_superseded - before.setpoints_superseded,
        999
    );

    // A minute of timers (heartbeats, 10 Hz telemetry, status texts) and ten thousand
    // PARAM_REQUEST_LISTs with nobody draining: the outbound queue keeps its bound.
    let list = ParamRequest::List {
        target: Target {
            system: 1,
            component: 191,
        },
    };
    let mut gcs = rx(Inbound::Param(list));
    gcs.link = LinkId::Gcs;
    for k in 0..10_000u64 {
        let now = v.now() + Duration::from_millis(6 * k);
        p.handle_received(now, &gcs, false);
        p.handle_timeout(now);
    }
    // Drained over simulated time (the links' budgets release the queue at their pace):
    // what was waiting is bounded by the queue, the telemetry slots (one per value and
    // link), the latest heartbeat and the parameter cursors.
    let start = v.now() + Duration::from_secs(61);
    let mut queued = 0;
    for ms in 0..60_000u64 {
        while p.poll_transmit(start + Duration::from_millis(ms)).is_some() {
            queued += 1;
        }
    }
    let params = fxtrack::params::table::COUNT;
    println!(
        "after 1 min undrained: {queued} messages waiting ({} overflowed, {} telemetry \
         values replaced), {params} parameters",
        p.counts().queue_overflow,
        p.counts().telemetry_replaced
    );
    assert!(
        p.counts().telemetry_replaced > 0,
        "undrained telemetry was replaced, not queued"
    );
    let slots = 2 * fxtrack::pilot::outbox::TELEMETRY_SLOTS + 2;
    assert!(queued <= 256 + slots + 2 * params, "{queued} waiting");
}

// ---------------------------------------------------------------------------------------
// Ten minutes of SITL hover: fxtrack's resident set stays flat.
// ---------------------------------------------------------------------------------------

/// VmRSS of a process, kB.
fn rss_kb(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find(|l| l.starts_with("VmRSS:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

#[test]
fn ten_minute_sitl_hover_keeps_memory_flat() {
    let minutes = 10.0;
    let dir = common::scratch("rss-hover");
    let python = common::python().to_path_buf();
    // A stub and fxtrack in lockstep, like any flight: one of the binary's flight slots.
    let _slot = common::flight_slot();
    let mut fx = Command::new(env!("CARGO_BIN_EXE_fxtrack"))
        .args([
            "fly",
            "--connection",
            "udpin:127.0.0.1:0",
            "--trajectory",
            "hover",
        ])
        .args(["--duration", &(minutes * 60.0).to_string(), "--log-dir"])
        .arg(dir.join("logs"))
        .current_dir(&dir)
        .env("RUST_LOG", "info")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("fxtrack fly starts");
    let pid = fx.id();
    // fxtrack's log lines with their arrival time; the first one names its port.
    let lines: Arc<Mutex<Vec<(Instant, String)>>> = Arc::default();
    let (port_tx, port_rx) = std::sync::mpsc::channel();
    let stderr = fx.stderr.take().expect("stderr");
    let log = Arc::clone(&lines);
    let reader = std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if let Some(rest) = line.split("listening on udp ").nth(1)
                && let Some(addr) = rest.split(';').next()
                && let Some(port) = addr.rsplit(':').next().and_then(|p| p.parse::<u16>().ok())
            {
                let _ = port_tx.send(port);
            }
            log.lock().expect("log").push((Instant::now(), line));
        }
    });
    let stdout = fx.stdout.take().expect("stdout");
    let summary = std::thread::spawn(move || {
        BufReader::new(stdout)
            .lines()
            .map_while(Result::ok)
            .collect::<Vec<_>>()
    });
    let port = port_rx
        .recv_timeout(Duration::from_secs(30))
        .expect("fxtrack printed its port");
    let mut stub = Command::new(&python)
        .args([
            "-m",
            "fxsitl",
            "--connection",
            &format!("udpout:127.0.0.1:{port}"),
        ])
        .args(["--gcs", "none", "--lockstep", "--lockstep-timeout", "0.05"])
        .args([
            "--speed",
            "5",
            "--duration",
            &(minutes * 60.0 + 8.0).to_string(),
        ])
        .current_dir(project_root().join("sitl"))
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("stub starts");
    // Sample the resident set every 100 ms until fxtrack exits.
    let mut samples: Vec<(Instant, u64)> = Vec::new();
    let started = Instant::now();
    let status = loop {
        if let Some(s) = fx.try_wait().expect("wait") {
            break s;
        }
        if let Some(kb) = rss_kb(pid) {
            samples.push((Instant::now(), kb));
        }
        // A hang guard, not a speed test: 10 simulated minutes take 15-60 s of wall time.
        assert!(
            started.elapsed() < Duration::from_secs(900),
            "the flight hangs"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    let _ = stub.wait();
    reader.join().expect("reader");
    let out = summary.join().expect("summary");
    let lines = lines.lock().expect("log").clone();
    let at = |needle: &str| {
        lines
            .iter()
            .find(|(_, l)| l.contains(needle))
            .map(|(t, _)| *t)
            .unwrap_or_else(|| panic!("no `{needle}` in fxtrack's log: {out:?}"))
    };
    let tail: Vec<&str> = lines
        .iter()
        .rev()
        .take(20)
        .rev()
        .map(|(_, l)| l.as_str())
        .collect();
    assert!(
        status.success(),
        "fxtrack fly exited with {status}: {out:?}; its log ends {tail:#?}"
    );
    let engaged = at("tracking: OFFBOARD control engaged");
    let ended = at("tracking -> ending");
    // Start: once the first tenth of the hover is flown (buffers and the log file are
    // warm); end: the last sample before the trajectory ends.
    let span = ended - engaged;
    let from = engaged + span / 10;
    let start = samples
        .iter()
        .find(|(t, _)| *t >= from)
        .expect("start sample")
        .1;
    let end = samples
        .iter()
        .rev()
        .find(|(t, _)| *t <= ended)
        .expect("end sample")
        .1;
    let peak = samples.iter().map(|(_, kb)| *kb).max().unwrap_or(0);
    println!(
        "{minutes} min SITL hover in {:.1} s wall: fxtrack VmRSS {start} kB after the first \
         minute, {end} kB at the end, peak {peak} kB ({} samples)",
        span.as_secs_f64(),
        samples.len()
    );
    for l in out
        .iter()
        .filter(|l| l.contains("phases") || l.contains("latency"))
    {
        println!("{l}");
    }
    // Margin: 5 MB, a fifth of a real leak: keeping every log record in memory would grow
    // it by about 25 MB over these 30 000 steps, while the allocator's arenas (one per
    // worker thread, touched as the scheduler moves tasks on a loaded machine) account for
    // a megabyte or two of noise.
    assert!(
        end <= start + 5 * 1024,
        "fxtrack's resident set grew from {start} kB to {end} kB"
    );
}
