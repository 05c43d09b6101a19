//! fxtrack as a MAVLink parameter server, end to end: a pymavlink ground station
//! (`sitl/clients/gcs_client.py`) lists, reads and sets fxtrack's parameters during SITL flights,
//! through the vehicle's forwarding (the stub's ground-station port, as on a real drone) and
//! on fxtrack's own `--gcs` link; a set mid-flight applies at the next step without a jump;
//! the control loop keeps its latency while lists are served; changes persist across a
//! restart; a corrupt parameter file is set aside; structural changes wait for the end of
//! control.
//!
//! The stub starts with an estimate blackout (`--blackout 0:T`): fxtrack then knows the
//! vehicle and serves parameters but waits for estimates, which gives the client a window of
//! wall time before the lockstep flight (many times faster than real time) begins; the
//! estimates also wait for the client to finish (`Flight::hold_for_client`), an event.

use serde_json::Value;

use crate::common::{Flight, GcsRoute, Outcome, fly, gcs_client_hook, scratch};
use fxtrack::control::config::BasisKind;
use fxtrack::params::store::ParamStore;
use fxtrack::params::table::by_id;
use fxtrack::params::{PARAMS, ParamKind, Settings};
use fxtrack::trajectory::Trajectory;

/// The stub flies its PX4 personality unless a test says otherwise: fxtrack serves PX4's
/// defaults over the table's.
const PX4_PROFILE: &[(&str, f64)] = fxtrack::params::profile::PX4;

fn strings(args: &[&str]) -> Vec<String> {
    args.iter().map(|s| s.to_string()).collect()
}

/// The client's common options: fxtrack is 1/191, and short retry intervals keep the
/// unanswered requests (unknown ids) quick.
fn client_args(actions: &[&str]) -> Vec<String> {
    let mut v = strings(&[
        "--target-system",
        "1",
        "--target-component",
        "191",
        "--retry-interval",
        "0.4",
        "--text-grace",
        "0.15",
    ]);
    v.extend(strings(actions));
    v
}

/// Simulated seconds without estimates at the start of every flight here: 5 s of wall time
/// at the stub's 5x pace, for the client to start (Python, pymavlink) and connect even on a
/// loaded machine.
const PARK: f64 = 25.0;

fn park() -> String {
    format!("0:{PARK}")
}

/// A hover flight whose first `blackout` simulated seconds have no estimates (fxtrack waits,
/// serving parameters), paced at 5x real time meanwhile, and longer if a client is still at
/// work: its estimates wait for the client to finish ([`Flight::hold_for_client`]), so every
/// client action happens before tracking, however slowly the client runs.
fn parked_flight(name: &str, blackout: f64, tracking: f64) -> Flight {
    let end = blackout + tracking + 6.0;
    let mut f = Flight::new(
        name,
        Trajectory::Hover { altitude: 0.0 },
        Some(tracking),
        end,
    )
    .stub(&["--blackout", &format!("0:{blackout}")]);
    f.hold_for_client = true;
    f
}

/// The client's JSON output, after checking it ran.
fn client_out(o: &Outcome) -> &Value {
    let c = o.client.as_ref().expect("a client ran");
    let out = &c["out"];
    assert!(
        out.is_object(),
        "gcs_client printed no JSON: exit {} stderr {}",
        c["exit"],
        c["stderr"]
    );
    assert_eq!(out["connect"]["ok"], true, "connect: {}", out["connect"]);
    out
}

fn action<'a>(out: &'a Value, i: usize, kind: &str) -> &'a Value {
    let a = &out["actions"][i];
    assert_eq!(a["action"], kind, "action {i}: {a}");
    a
}

fn texts(a: &Value) -> Vec<String> {
    a["texts"]
        .as_array()
        .map(|t| {
            t.iter()
                .filter_map(|x| x["text"].as_str().map(str::to_owned))
                .collect()
        })
        .unwrap_or_default()
}

/// What fxtrack must list for parameter `index` with `settings`: (type, value as the client
/// decodes it).
fn expected(settings: &Settings, index: usize) -> (&'static str, f64) {
    let def = &PARAMS[index];
    let v = (def.read)(settings);
    match def.kind {
        ParamKind::Real => ("REAL32", f64::from(v as f32)),
        _ => ("INT32", v),
    }
}

/// The whole list as fxtrack serves it on a vehicle whose autopilot's defaults are
/// `profile` (`fxtrack::params::profile`): the settings with the profile applied over the
/// parameters still at their table defaults.
fn assert_full_list(list: &Value, settings: &Settings, profile: &[(&'static str, f64)]) {
    let (flown, _) = fxtrack::params::profile::apply(settings, profile, &[]);
    let settings = &flown;
    assert_eq!(list["ok"], true, "{}", list["error"]);
    assert_eq!(list["count"], PARAMS.len(), "param_count");
    assert_eq!(list["unique"], PARAMS.len());
    assert_eq!(list["duplicates"], 0, "every index exactly once");
    assert_eq!(list["missing"].as_array().map(Vec::len), Some(0));
    let params = list["params"].as_array().expect("params");
    assert_eq!(params.len(), PARAMS.len());
    for (i, p) in params.iter().enumerate() {
        let (ty, value) = expected(settings, i);
        assert_eq!(p["index"], i, "{p}");
        assert_eq!(p["count"], PARAMS.len(), "{p}");
        assert_eq!(p["id"], PARAMS[i].id, "index {i}");
        assert_eq!(p["type"], ty, "{}", PARAMS[i].id);
        // As f32, the wire's precision (serde_json may parse a double one ulp off).
        assert_eq!(
            p["value"].as_f64().map(|v| v as f32),
            Some(value as f32),
            "{}: {p}",
            PARAMS[i].id
        );
    }
}

/// List, read by id and index, set (accepted, out of range, unknown id, an integer) and
/// read back, over one route.
fn protocol_session(route: GcsRoute) {
    let name = match route {
        GcsRoute::Forwarded => "params-forwarded",
        GcsRoute::Direct => "params-direct",
    };
    let mut f = parked_flight(name, PARK, 20.0);
    match route {
        GcsRoute::Forwarded => f.stub_gcs = true,
        GcsRoute::Direct => f.fxtrack_gcs = Some("udpin:127.0.0.1:0".into()),
    }
    let settings = f.settings;
    f.client = Some(gcs_client_hook(
        route,
        client_args(&[
            "list",
            "read-id",
            "FXT_OBS_K1",
            "read-index",
            "10",
            "set",
            "FXT_OBS_K1",
            "12",
            "set",
            "FXT_OBS_K1",
            "5000",
            "set",
            "FXT_NO_SUCH",
            "1",
            "set",
            "FXT_RETRY_N",
            "10",
            "read-id",
            "FXT_OBS_K1",
        ]),
    ));
    let o = fly(f);
    let out = client_out(&o);
    println!(
        "{name}: list {} s, connect {} s, client total {} s",
        out["actions"][0]["wall_s"], out["connect"]["wall_s"], out["wall_s"]
    );

    assert_full_list(action(out, 0, "list"), &settings, PX4_PROFILE);

    let (k1, _) = by_id("FXT_OBS_K1").expect("k1");
    let read = action(out, 1, "read-id");
    assert_eq!(read["ok"], true, "{read}");
    assert_eq!(read["value"].as_f64(), Some(10.0));
    assert_eq!(read["index"], k1);
    assert_eq!(read["type"], "REAL32");

    let read = action(out, 2, "read-index");
    assert_eq!(read["ok"], true, "{read}");
    assert_eq!(read["id"], PARAMS[10].id);
    assert_eq!(read["index"], 10);
    assert_eq!(
        read["value"].as_f64().map(|v| v as f32),
        Some(expected(&settings, 10).1 as f32)
    );

    let set = action(out, 3, "set");
    assert_eq!(set["result"], "accepted", "{set}");
    assert_eq!(set["echo"].as_f64(), Some(12.0));

    let bad = action(out, 4, "set");
    assert_eq!(bad["result"], "rejected", "{bad}");
    assert_eq!(
        bad["echo"].as_f64(),
        Some(12.0),
        "the unchanged value is echoed"
    );
    let why = texts(bad);
    assert!(
        why.iter()
            .any(|t| t.contains("FXT_OBS_K1 rejected") && t.contains("> max 1000")),
        "a STATUSTEXT says why: {why:?}"
    );

    let unknown = action(out, 5, "set");
    assert_eq!(unknown["result"], "no_echo", "{unknown}");
    let why = texts(unknown);
    assert!(
        why.iter()
            .any(|t| t.contains("FXT_NO_SUCH: unknown parameter")),
        "{why:?}"
    );

    let int = action(out, 6, "set");
    assert_eq!(int["result"], "accepted", "{int}");
    assert_eq!(int["type"], "INT32", "type learned from the list");
    assert_eq!(int["echo"].as_f64(), Some(10.0));

    let back = action(out, 7, "read-id");
    assert_eq!(back["value"].as_f64(), Some(12.0), "{back}");

    // The unknown id was the only failure.
    assert_eq!(o.client.as_ref().expect("client")["exit"], 1);
    assert_eq!(o.report.counts.param_changes, 2, "{:?}", o.report.counts);
    assert_eq!(o.report.counts.untrusted_param_requests, 0);
    assert!(o.report.succeeded(), "{:?}", o.report.phases);
    if route == GcsRoute::Direct {
        let gcs = o.report.gcs_link.clone().expect("gcs link");
        assert!(
            gcs.sent > PARAMS.len() as u64,
            "answers left on the GCS link"
        );
    }
}

#[test]
fn list_read_and_set_through_the_vehicles_forwarding() {
    protocol_session(GcsRoute::Forwarded);
}

#[test]
fn list_read_and_set_on_fxtracks_own_gcs_link() {
    protocol_session(GcsRoute::Direct);
}

/// `u_f` as the feedforward computes it (flight preset: no known drift) with gains `kp`,
/// `kv` on x/y, from the record's own reference and error.
fn feedforward_xy(r: &fxtrack::flightlog::LogRecord, kp: f64, kv: f64) -> [f64; 2] {
    let e = r.output.e;
    [
        r.reference.a.x - kp * e[0] - kv * e[3],
        r.reference.a.y - kp * e[1] - kv * e[4],
    ]
}

fn residual(r: &fxtrack::flightlog::LogRecord, kp: f64, kv: f64) -> f64 {
    let p = feedforward_xy(r, kp, kv);
    (r.output.u_f.x - p[0]).hypot(r.output.u_f.y - p[1])
}

#[test]
fn a_gain_set_mid_flight_applies_at_the_next_step_without_a_jump() {
    let (kv_old, kv_new) = (1.0, 3.0);
    let mut f = Flight::new(
        "params-midflight",
        Trajectory::Circle {
            radius: 2.0,
            period: 15.0,
            altitude: 0.0,
        },
        Some(16.0),
        PARK + 25.0,
    )
    .stub(&["--blackout", &park(), "--disturbance", "paper"]);
    f.stub_gcs = true;
    // The command's step at the change is compared with what K_v alone implies; the Kalman
    // observer's lead (on by default) adds the lag times the rate of K_v e_v, which this
    // test's algebra does not follow, so it flies without it.
    f.settings.controller.observer.kf_lead = false;
    assert_eq!(f.settings.controller.feedforward.kv.x, kv_old);
    let kp = f.settings.controller.feedforward.kp.x;
    f.client = Some(gcs_client_hook(
        GcsRoute::Forwarded,
        client_args(&[
            "wait-text",
            "OFFBOARD control engaged",
            "sleep-vehicle",
            "6",
            "set",
            "FXT_FF_KV_XY",
            "3",
        ]),
    ));
    let o = fly(f);
    let out = client_out(&o);
    let set = action(out, 2, "set");
    assert_eq!(set["result"], "accepted", "{set}");
    assert!(o.report.succeeded(), "{:?}", o.report.phases);

    // The records fit the old gain exactly up to one step and the new one from then on.
    let recs: Vec<_> = o
        .records
        .iter()
        .filter(|r| r.phase == "tracking" || r.phase == "ending")
        .collect();
    let k = recs
        .iter()
        .position(|r| residual(r, kp, kv_new) < 1e-9 && residual(r, kp, kv_old) > 1e-6)
        .expect("a step with the new gain");
    assert!(k > 50, "the change came mid-flight (step {k})");
    for r in &recs[..k] {
        assert!(residual(r, kp, kv_old) < 1e-9, "old gain until the change");
    }
    for r in &recs[k..] {
        assert!(
            residual(r, kp, kv_new) < 1e-9,
            "new gain from the change on"
        );
    }
    let (before, at) = (recs[k - 1], recs[k]);
    let t_change = at.vehicle_time.expect("stamped");
    let sent = set["vehicle_sent"].as_f64().expect("send time");
    let echoed = set["vehicle_echo"].as_f64().expect("echo time");
    println!(
        "FXT_FF_KV_XY set at vehicle ~{sent:.2} s, echoed ~{echoed:.2} s, applied at {t_change:.3} s"
    );
    assert!(
        t_change >= sent - 0.1 && t_change <= echoed + 0.1,
        "applied at the step after the set: {t_change} not in [{sent}, {echoed}]"
    );
    assert_eq!(at.phase, "tracking");

    // The output moved by what the gain implies and otherwise carried on as it was going:
    // the command's step at the change, less the gain's effect, continues the trend of the
    // step before (its second difference is as small as usual).
    let ev = nalgebra::Vector2::new(at.output.e[3], at.output.e[4]);
    let effect = -(kv_new - kv_old) * ev;
    let du = |j: usize| {
        let (a, b) = (recs[j - 1].output.u, recs[j].output.u);
        nalgebra::Vector2::new(b.x - a.x, b.y - a.y)
    };
    let usual = (k.saturating_sub(50).max(2)..k)
        .map(|j| (du(j) - du(j - 1)).norm())
        .fold(0.0, f64::max);
    let bend = (du(k) - effect - du(k - 1)).norm();
    let raw_bend = (du(k) - du(k - 1)).norm();
    println!(
        "gain effect {:.4} m/s^2; second difference of the command at the change {raw_bend:.4}, \
         {bend:.4} without the gain's effect, at most {usual:.4} over the 50 steps before",
        effect.norm()
    );
    // When the set lands is up to the scheduler; the velocity error there is a few cm/s,
    // so the gain's effect is small but must still be above the command's rounding.
    assert!(
        effect.norm() > 1e-3,
        "the velocity error made the change visible"
    );
    assert!(!before.output.limited && !at.output.limited);
    assert!(
        bend <= 3.0 * usual + 1e-4,
        "no jump beyond the gain's effect"
    );

    // The observer and the critic carried on (no reset).
    let dd = |a: &fxtrack::flightlog::LogRecord, b: &fxtrack::flightlog::LogRecord| {
        (b.output.delta_hat - a.output.delta_hat).norm()
    };
    let usual_dd = (k.saturating_sub(50)..k - 1)
        .map(|j| dd(recs[j], recs[j + 1]))
        .fold(0.0, f64::max);
    assert!(
        dd(before, at) <= 3.0 * usual_dd + 1e-6,
        "delta_hat continuous: {} vs usual {usual_dd}",
        dd(before, at)
    );
    assert!(
        before.output.delta_hat.norm() > 1e-3,
        "the observer was working"
    );
    let dw: f64 = before
        .output
        .w
        .as_slice()
        .iter()
        .zip(at.output.w.as_slice())
        .map(|(a, b)| (a - b).abs())
        .sum();
    assert!(
        dw < 0.1
            * before
                .output
                .w
                .as_slice()
                .iter()
                .map(|x| x.abs())
                .sum::<f64>()
            + 1e-6
    );

    // Tracking continued: the error after the change stays as small as before it.
    let start = o.tracking_start().expect("tracked");
    let tau = t_change - start;
    let rms_before = o.rms_position(3.0, tau);
    let rms_after = o.rms_position(tau, tau + 4.0);
    println!("RMS position error before the change {rms_before:.4} m, after {rms_after:.4} m");
    assert!(rms_after < 0.25, "{rms_after}");
}

#[test]
fn latency_stays_within_budget_while_lists_are_served() {
    let mut f = Flight::new(
        "params-latency",
        Trajectory::Circle {
            radius: 2.0,
            period: 15.0,
            altitude: 0.0,
        },
        Some(30.0),
        PARK + 40.0,
    )
    .stub(&["--blackout", &park()]);
    f.stub_gcs = true;
    // Lists back to back from the start of tracking to its end, through the vehicle link
    // the setpoints use.
    f.client = Some(gcs_client_hook(
        GcsRoute::Forwarded,
        client_args(&[
            // Re-read missing indices after 50 ms of silence (a list takes about 30 ms),
            // re-send a LIST only after 2 s without any answer.
            "--gap",
            "0.05",
            "--retry-interval",
            "2",
            "wait-text",
            "OFFBOARD control engaged",
            "list-until",
            "end of trajectory",
        ]),
    ));
    let settings = f.settings;
    let o = fly(f);
    let out = client_out(&o);
    assert!(o.report.succeeded(), "{:?}", o.report.phases);

    let start = o.tracking_start().expect("tracked");
    let end = o
        .records
        .iter()
        .rev()
        .find(|r| r.phase == "tracking")
        .and_then(|r| r.vehicle_time)
        .expect("tracked");
    let lu = action(out, 1, "list-until");
    assert_eq!(lu["ok"], true, "{}", lu["error"]);
    let lists: Vec<&Value> = lu["lists"]
        .as_array()
        .expect("lists")
        .iter()
        // The list under way when tracking ended is cut short by design.
        .filter(|l| l["interrupted"] == false)
        .collect();
    // Every list complete (exactly-once delivery is checked on a quiet link in
    // protocol_session: here a LIST the client re-sent after a silence makes the server
    // continue and wrap, by design, and the extra copies spill into the next list).
    let (mut retried, mut resent, mut repeated) = (0, 0, 0);
    for l in &lists {
        assert_eq!(l["ok"], true, "{l}");
        assert_eq!(l["count"], PARAMS.len());
        assert_eq!(l["unique"], PARAMS.len());
        retried += l["retried_indices"].as_array().map_or(0, Vec::len);
        resent += l["list_requests"].as_u64().unwrap_or(1) - 1;
        repeated += l["duplicates"].as_u64().unwrap_or(0);
    }
    let params = lu["last_params"].as_array().expect("params");
    assert_eq!(params.len(), PARAMS.len());
    let (settings, _) = fxtrack::params::profile::apply(&settings, PX4_PROFILE, &[]);
    for (i, p) in params.iter().enumerate() {
        assert_eq!(p["id"], PARAMS[i].id);
        assert_eq!(
            p["value"].as_f64().map(|v| v as f32),
            Some(expected(&settings, i).1 as f32)
        );
    }
    let first = lists.first().and_then(|l| l["vehicle_start"].as_f64());
    let last = lists.last().and_then(|l| l["vehicle_end"].as_f64());
    // The longest list in vehicle time: the list under way at the end is cut short.
    let longest = lists
        .iter()
        .filter_map(|l| Some(l["vehicle_end"].as_f64()? - l["vehicle_start"].as_f64()?))
        .fold(0.0, f64::max);
    let lat = o.report.latency;
    println!(
        "{} complete lists ({retried} indices re-read, {resent} LISTs re-sent, {repeated} \
         values repeated) over vehicle {:.1}-{:.1} s of tracking \
         {start:.1}-{end:.1} s, {:.2} s wall; latency p50 {:.1} us, p99 {:.1} us, max {:.1} us \
         over {} setpoints",
        lists.len(),
        first.unwrap_or(f64::NAN),
        last.unwrap_or(f64::NAN),
        lu["wall_s"].as_f64().unwrap_or(f64::NAN),
        lat.p50_us,
        lat.p99_us,
        lat.max_us,
        lat.count
    );
    // How many lists fit, and how much of the tracking phase they span, depends on how fast
    // the client runs beside the lockstep flight (9 to 85 lists on the 2-core development
    // machine; under a load of 13, 3 lists over the first 11 s of 30, because a client
    // starved for its 2 s wall-clock retry misses 40 s of a flight running 20x real time).
    // So only what does not depend on the neighbours is asserted: more than one complete
    // list came back while tracking, and the span is printed.
    assert!(lists.len() >= 2, "{} lists", lists.len());
    assert!(
        first.is_some_and(|t| t >= start - 1.0) && last.is_some_and(|t| t <= end + longest),
        "lists outside tracking: {first:?}..{last:?} against {start}..{end}"
    );
    // The latency figures above are printed, not asserted: on a shared machine they measure
    // the neighbours (the bench `sitl/bench/bench_latency.py` is where latency is judged).
    assert!(lat.count > 0 && lat.p50_us <= lat.p99_us);

    // No estimate went unanswered: every accepted estimate while streaming produced a
    // setpoint that left, and the stub never waited in vain while fxtrack tracked.
    let c = o.report.counts;
    let streaming = o
        .records
        .iter()
        .filter(|r| {
            matches!(
                r.phase.as_str(),
                "prestream" | "request_mode" | "tracking" | "ending"
            )
        })
        .count() as u64;
    assert_eq!(c.setpoints_superseded, 0, "{c:?}");
    assert_eq!(c.setpoints, streaming, "{c:?}");
    assert_eq!(lat.count, c.setpoints, "every setpoint sent");
    assert_eq!(c.queue_overflow, 0);
    let misses: Vec<_> = o
        .events_of("lockstep_miss")
        .into_iter()
        .filter(|e| e["t"].as_f64().is_some_and(|t| t >= start && t <= end))
        .collect();
    assert!(
        misses.is_empty(),
        "lockstep misses while tracking: {misses:?}"
    );
}

#[test]
fn a_change_persists_across_a_restart() {
    let dir = scratch("params-persist-store");
    let path = dir.join("params.toml");

    let mut f = parked_flight("params-persist-1", PARK, 5.0);
    f.stub_gcs = true;
    f.params_file = Some(path.clone());
    f.client = Some(gcs_client_hook(
        GcsRoute::Forwarded,
        client_args(&[
            "set",
            "FXT_OBS_K1",
            "12.5",
            "set",
            "FXT_RETRY_N",
            "9",
            "--type",
            "int32",
        ]),
    ));
    let o = fly(f);
    let out = client_out(&o);
    assert_eq!(action(out, 0, "set")["result"], "accepted");
    assert_eq!(action(out, 1, "set")["result"], "accepted");
    assert!(
        o.report.persist_errors.is_empty(),
        "{:?}",
        o.report.persist_errors
    );

    let text = std::fs::read_to_string(&path).expect("params file written");
    println!("{text}");
    let table: toml::Table = toml::from_str(&text).expect("valid TOML");
    assert_eq!(table.len(), 2, "only the changes: {table:?}");
    assert_eq!(table["FXT_OBS_K1"].as_float(), Some(12.5));
    assert_eq!(table["FXT_RETRY_N"].as_integer(), Some(9));

    // A new service on the same file starts with the values.
    let mut f = parked_flight("params-persist-2", PARK, 5.0);
    f.stub_gcs = true;
    f.params_file = Some(path.clone());
    f.client = Some(gcs_client_hook(
        GcsRoute::Forwarded,
        client_args(&["read-id", "FXT_OBS_K1", "read-id", "FXT_RETRY_N", "list"]),
    ));
    let o = fly(f);
    let out = client_out(&o);
    assert_eq!(action(out, 0, "read-id")["value"].as_f64(), Some(12.5));
    assert_eq!(action(out, 1, "read-id")["value"].as_f64(), Some(9.0));
    let mut want = Settings::flight();
    want.controller.observer.k1 = 12.5;
    want.flight.retry_attempts = 9;
    assert_full_list(action(out, 2, "list"), &want, PX4_PROFILE);
    assert!(o.report.succeeded(), "{:?}", o.report.phases);
}

#[test]
fn a_corrupt_params_file_is_set_aside_and_defaults_are_used() {
    let dir = scratch("params-corrupt-store");
    let garbage: &[u8] = b"FXT_OBS_K1 = = 12\n\x00\xff[[[ not toml\n";

    // The store reports it (what `fxtrack fly` logs and puts in the log's sidecar).
    let probe = dir.join("probe.toml");
    std::fs::write(&probe, garbage).expect("write");
    let loaded = ParamStore::load(&probe, &Settings::flight()).expect("load");
    let warning = loaded.warning.expect("a warning").to_string();
    println!("warning: {warning}");
    assert!(warning.contains("corrupt parameter file"), "{warning}");
    assert!(warning.contains(".corrupt-"), "{warning}");
    assert_eq!(loaded.settings, Settings::flight());

    // A flight started on a corrupt file flies the defaults and saves afresh.
    let path = dir.join("params.toml");
    std::fs::write(&path, garbage).expect("write");
    let mut f = parked_flight("params-corrupt", PARK, 5.0);
    f.stub_gcs = true;
    f.params_file = Some(path.clone());
    f.client = Some(gcs_client_hook(
        GcsRoute::Forwarded,
        client_args(&["read-id", "FXT_OBS_K1", "set", "FXT_OBS_K2", "6"]),
    ));
    let o = fly(f);
    let out = client_out(&o);
    assert_eq!(
        action(out, 0, "read-id")["value"].as_f64(),
        Some(10.0),
        "default"
    );
    assert_eq!(action(out, 1, "set")["result"], "accepted");
    let aside: Vec<_> = std::fs::read_dir(&dir)
        .expect("dir")
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("params.toml.corrupt-"))
        })
        .collect();
    assert_eq!(aside.len(), 1, "{aside:?}");
    assert_eq!(
        std::fs::read(&aside[0]).expect("aside"),
        garbage,
        "content preserved"
    );
    let table: toml::Table =
        toml::from_str(&std::fs::read_to_string(&path).expect("new file")).expect("valid TOML");
    assert_eq!(table.len(), 1, "{table:?}");
    assert_eq!(table["FXT_OBS_K2"].as_float(), Some(6.0));
}

#[test]
fn a_structural_change_waits_for_the_end_of_control() {
    let mut f = Flight::new(
        "params-structural",
        Trajectory::Hover { altitude: 0.0 },
        Some(8.0),
        PARK + 18.0,
    )
    .stub(&["--blackout", &park()]);
    f.stub_gcs = true;
    assert_eq!(f.settings.controller.critic.basis, BasisKind::QuadraticAxis);
    f.client = Some(gcs_client_hook(
        GcsRoute::Forwarded,
        client_args(&[
            // Before control: accepted (0 = gaussian).
            "set",
            "FXT_ADP_BASIS",
            "0",
            "--type",
            "int32",
            "wait-text",
            "OFFBOARD control engaged",
            // While tracking: refused.
            "set",
            "FXT_ADP_BASIS",
            "1",
            "--type",
            "int32",
        ]),
    ));
    let o = fly(f);
    let out = client_out(&o);
    let before = action(out, 0, "set");
    assert_eq!(before["result"], "accepted", "{before}");
    let during = action(out, 2, "set");
    assert_eq!(during["result"], "rejected", "{during}");
    assert_eq!(
        during["echo"].as_f64(),
        Some(0.0),
        "the value in use is echoed"
    );
    let why = texts(during);
    assert!(
        why.iter()
            .any(|t| t.contains("FXT_ADP_BASIS rejected: structural")),
        "{why:?}"
    );
    // The basis set before control is the one that flew, start to end.
    let tracked: Vec<_> = o
        .records
        .iter()
        .filter(|r| r.phase == "tracking" || r.phase == "ending")
        .collect();
    assert!(tracked.len() > 100);
    assert!(
        tracked.iter().all(|r| r.output.w.len == 15),
        "gaussian basis (15 terms) throughout"
    );
    assert_eq!(o.report.counts.param_changes, 1);
    assert!(o.report.succeeded(), "{:?}", o.report.phases);
}

#[test]
fn a_structural_change_is_refused_during_a_px4_takeoff_climb() {
    // PX4 from the ground: fxtrack arms and flies the climb itself in OFFBOARD, with the
    // controller engaged, before tracking starts.
    let mut f = Flight::new(
        "params-structural-climb",
        Trajectory::Hover { altitude: 0.0 },
        Some(4.0),
        PARK + 20.0,
    )
    .stub(&["--start", "landed:0,0", "--blackout", &park()]);
    f.settings.flight.arm = true;
    f.stub_gcs = true;
    f.client = Some(gcs_client_hook(
        GcsRoute::Forwarded,
        client_args(&[
            "wait-text",
            "climbing to takeoff altitude",
            "set",
            "FXT_ADP_BASIS",
            "0",
            "--type",
            "int32",
        ]),
    ));
    let o = fly(f);
    let out = client_out(&o);
    let set = action(out, 1, "set");
    let climb: Vec<_> = o.records.iter().filter(|r| r.phase == "takeoff").collect();
    println!(
        "set during the climb: {} (echo {}), {} climb steps, basis sizes {:?}",
        set["result"],
        set["echo"],
        climb.len(),
        o.records
            .iter()
            .map(|r| r.output.w.len)
            .collect::<std::collections::BTreeSet<_>>()
    );
    assert!(o.report.succeeded(), "{:?}", o.report.phases);
    assert!(climb.len() > 50, "a climb was flown");
    assert_eq!(set["result"], "rejected", "{set}");
    assert!(texts(set).iter().any(|t| t.contains("structural")), "{set}");
    assert!(o.records.iter().all(|r| r.output.w.len == 9));
}

#[test]
fn ardupilot_integers_travel_c_cast_and_accept_real32_sets() {
    // On an ArduPilot system fxtrack follows ArduPilot's convention: integers as plain
    // numbers, and a REAL32 PARAM_SET (what MAVProxy sends for every parameter) accepted.
    let mut f = parked_flight("params-ardupilot", PARK, 5.0).stub(&["--autopilot", "ardupilot"]);
    f.stub_gcs = true;
    // The stub starts with ArduPilot's default GUID_OPTIONS (0), which fxtrack refuses.
    f.settings.flight.configure_autopilot = true;
    let settings = f.settings;
    let mut args = client_args(&[
        "list",
        "set",
        "FXT_RETRY_N",
        "9",
        "set",
        "FXT_FS_INVALID",
        "7",
        "--type",
        "real32",
        "read-id",
        "FXT_FS_INVALID",
    ]);
    args.splice(0..0, ["--encoding".to_string(), "ardupilot".to_string()]);
    f.client = Some(gcs_client_hook(GcsRoute::Forwarded, args));
    let o = fly(f);
    let out = client_out(&o);
    // On ArduPilot the parameters still at their defaults carry ArduPilot's (and the list
    // shows the values flown).
    assert_full_list(
        action(out, 0, "list"),
        &settings,
        fxtrack::params::profile::ARDUPILOT,
    );
    let list = action(out, 0, "list");
    let (n, _) = by_id("FXT_RETRY_N").expect("id");
    assert_eq!(
        list["params"][n]["raw"].as_f64(),
        Some(8.0),
        "C cast on the wire"
    );
    let int = action(out, 1, "set");
    assert_eq!(int["result"], "accepted", "{int}");
    assert_eq!(int["type"], "INT32");
    let real = action(out, 2, "set");
    assert_eq!(real["result"], "accepted", "{real}");
    assert_eq!(real["type"], "REAL32");
    assert_eq!(real["echo_type"], "INT32");
    assert_eq!(real["echo"].as_f64(), Some(7.0));
    let back = action(out, 3, "read-id");
    assert_eq!(back["value"].as_f64(), Some(7.0));
    assert_eq!(back["raw"].as_f64(), Some(7.0), "C cast on the wire");
    assert_eq!(o.report.autopilot.as_deref(), Some("ArduPilot"));
    assert_eq!(o.report.counts.param_changes, 2);
    assert!(o.report.succeeded(), "{:?}", o.report.phases);
}
