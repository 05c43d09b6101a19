//! Link faults through the SITL stub (issue: hardening): 20 % loss both ways, 50 ms latency
//! with 20 ms jitter, a 0.5 s estimate blackout, and a vehicle restart.
//!
//! The stub runs in lockstep (the harness's `--lockstep-timeout 0.05`). A datagram it drops
//! or delays leaves a period without an estimate on the wire; the stub paces such periods at
//! `--speed` instead of waiting for an answer, so loss and latency cost simulated time, not
//! the lockstep timeout. fxtrack's staleness timer runs on its flight clock, the larger of
//! wall time and the vehicle's stamps: while estimates flow it follows vehicle time; while
//! none arrive only wall time moves it, so the blackout and restart tests run the stub at
//! (or below) real time, where 0.2 s of fxtrack's clock is 0.2 s of the vehicle's.

use crate::common;

use std::time::Duration;

use crate::common::{Flight, Outcome, fly, fly_with};
use fxtrack::params::Settings;
use fxtrack::trajectory::Trajectory;

/// The paper flight of `tests/sitl_flight.rs` (point mass, paper disturbance, 20 s).
fn paper_flight(name: &str, faults: &[&str]) -> Outcome {
    let f = Flight::new(name, Trajectory::Paper, Some(20.0), 25.0)
        .stub(&["--model", "pointmass", "--disturbance", "paper"])
        .stub(faults);
    fly(f)
}

/// Every setpoint fxtrack computed and every one the stub applied is within the limits.
fn assert_setpoints_within_limits(o: &Outcome) {
    let c = Settings::flight().controller;
    for r in &o.records {
        if let Some(why) = common::limit_violation(&r.output.u, &c.limits, c.model.gravity, 1e-9) {
            panic!("record at {:?}: {why}", r.vehicle_time);
        }
    }
    for row in &o.truth {
        if let Some(why) = common::limit_violation(&row.a_cmd, &c.limits, c.model.gravity, 1e-5) {
            panic!("truth acmd at {}: {why}", row.t);
        }
    }
}

/// Sim time of the first event of `kind` satisfying `f`.
fn first_event(o: &Outcome, kind: &str, f: impl Fn(&serde_json::Value) -> bool) -> Option<f64> {
    o.events_of(kind)
        .into_iter()
        .find(|e| f(e))
        .and_then(|e| e["t"].as_f64())
}

#[test]
fn twenty_percent_loss_both_ways_keeps_tracking_bounded() {
    let o = paper_flight("loss-20", &["--drop", "0.2", "--seed", "3"]);
    let rms = o.rms_position(6.0, 20.0);
    let stub = o.stub.summary.clone().expect("summary");
    println!(
        "20 % loss: RMS 6-20 s {rms:.4} m; stub dropped {} in / {} out, {} lockstep misses; \
         supervisor {:?}; link lost {} frames",
        stub["dropped_in"],
        stub["dropped_out"],
        stub["lockstep_misses"],
        o.report.counts.supervisor,
        o.report.vehicle_link.lost.unwrap_or(0)
    );
    assert!(o.report.succeeded(), "{:?}", o.report.phases);
    // The faults were real: about a fifth of each direction went missing.
    let est = o.report.counts.supervisor.accepted as f64;
    let lost_in = stub["dropped_out"].as_f64().unwrap_or(0.0);
    assert!(
        lost_in > 0.1 * est,
        "the stub dropped {lost_in} of its datagrams"
    );
    assert!(stub["dropped_in"].as_f64().unwrap_or(0.0) > 0.1 * est);
    // A lost datagram leaves a period without an estimate on the wire, which the stub paces
    // instead of waiting out its lockstep timeout; fxtrack then sees a 40 ms step, far from
    // its 0.2 s stale timeout (ten losses in a row, 0.2^10 per period).
    assert!(stub["lockstep_misses"].as_u64().unwrap_or(u64::MAX) < 20);
    // A gap (a step above dt_max, 0.1 s) needs four estimates lost in a row: 0.2^4 per
    // period, about one in a 17 s flight at 50 Hz, so a few are expected; the stale
    // failsafe (ten in a row) never fires.
    assert!(
        o.report.counts.supervisor.gaps <= 3,
        "{:?}",
        o.report.counts.supervisor
    );
    // Bound: the lossless gate. A lost estimate skips one step (dt 40 ms, still below
    // dt_max), a lost setpoint holds the previous one for one more 20 ms period; the paper
    // disturbance (at most 4 rad/s) barely changes in either.
    assert!(rms <= 0.25, "RMS {rms}");
    assert_setpoints_within_limits(&o);
}

#[test]
fn fifty_ms_latency_with_jitter_keeps_tracking_bounded() {
    let o = paper_flight(
        "latency-50",
        &["--latency-ms", "50", "--jitter-ms", "20", "--seed", "4"],
    );
    let rms = o.rms_position(6.0, 20.0);
    println!(
        "50 ms latency + 20 ms jitter each way: RMS 6-20 s {rms:.4} m; {} lockstep misses; \
         supervisor {:?}",
        o.stub
            .summary
            .as_ref()
            .map_or(serde_json::Value::Null, |s| s["lockstep_misses"].clone()),
        o.report.counts.supervisor
    );
    assert!(o.report.succeeded(), "{:?}", o.report.phases);
    // Bound: the lossless gate plus the dead time. The loop now carries 120-160 ms of link
    // dead time (both ways, rounded up to whole 20 ms periods by the lockstep) on top of the
    // PX4 personality's response (PX4 SIH's: 0.12 s dead time, then a 0.06 s lag), about
    // 0.3-0.35 s in all, of which fxtrack's PX4 defaults know the 0.18 s of the vehicle: the
    // observer compensates a disturbance that is that old. Measured 0.398 m; 0.374 m while
    // the vertical axis was given the horizontal 0.12 s as well (FXT_KF_ACT_DLY_Z), which
    // covered part of the link's dead time there (0.3 m bound while the personality was a
    // 0.15 s lag alone, before it was held to PX4 SIH's traces).
    assert!(rms <= 0.45, "RMS {rms}");
    assert_setpoints_within_limits(&o);
}

#[test]
fn half_second_blackout_fails_safe_to_hold_and_never_resumes() {
    let (o, first) = common::fly_blackout("blackout-05", "6:6.5", 9.0);
    println!(
        "0.5 s blackout at 6.00 s: Hold commanded at {:.3} s",
        first.0
    );
    let stale = Settings::flight().flight.stale_timeout;
    assert!(first.0 >= 6.0 && first.0 <= 6.0 + stale + 0.04, "{first:?}");
    // No resumption after the estimates are back at 6.5 s: no setpoint, no OFFBOARD request.
    let engaged_after = first_event(&o, "lockstep_engaged", |e| {
        e["t"].as_f64().unwrap_or(0.0) > first.0
    });
    assert_eq!(engaged_after, None, "fxtrack streamed again");
    assert!(
        o.mode_commands().iter().all(|c| c.0 < 6.0 || c.1 != 6.0),
        "OFFBOARD requested after the failsafe: {:?}",
        o.mode_commands()
    );
    assert!(
        o.truth
            .iter()
            .filter(|r| r.t > 6.5)
            .all(|r| r.mode == "HOLD"),
        "the vehicle left Hold"
    );
}

#[test]
fn vehicle_restart_is_rediscovered_and_not_re_engaged() {
    // The stub reboots at 6 s: 2 sim s of silence, then heartbeats with time_boot_ms reset
    // and its start mode (Hold). At half real time the silence is 4 s of fxtrack's clock,
    // longer than the 3 s vehicle timeout; the session lingers (retrying its Hold) long
    // enough to see the vehicle come back.
    let mut f = Flight::new(
        "restart",
        Trajectory::Hover { altitude: 0.0 },
        Some(30.0),
        11.0,
    )
    .stub(&["--restart-at", "6"]);
    f.speed = 0.5;
    f.wall_limit = 40.0;
    let (o, logs) =
        common::capture_logs(|| fly_with(f, |cfg| cfg.linger = Duration::from_secs(15)));
    println!("phases: {:?}", o.report.phases);
    assert_eq!(
        o.report.phase,
        fxtrack::vehicle::Phase::Failsafe,
        "{:?}",
        o.report.phases
    );
    let down = first_event(&o, "restart", |e| e["phase"] == "down").expect("rebooted");
    let up = first_event(&o, "restart", |e| e["phase"] == "up").expect("came back");
    assert!(
        logs.contains("vehicle heartbeat lost"),
        "no loss logged:\n{logs}"
    );
    assert!(
        logs.contains("vehicle is back; not re-engaging"),
        "no rediscovery logged:\n{logs}"
    );
    // fxtrack kept talking to the rebooted vehicle (same locked address): its Hold command
    // reached it after the reboot and was accepted.
    let cmds = o.mode_commands();
    assert!(
        cmds.iter()
            .any(|c| c.0 >= up && c.1 == 4.0 && c.2 == 3.0 && c.3 == 0),
        "no Hold accepted after the reboot: {cmds:?}"
    );
    // Never re-engaged: no OFFBOARD request and no setpoint after the reboot.
    assert!(
        cmds.iter().all(|c| c.0 < down || c.1 != 6.0),
        "OFFBOARD requested after the reboot: {cmds:?}"
    );
    assert_eq!(
        first_event(&o, "lockstep_engaged", |e| e["t"].as_f64().unwrap_or(0.0)
            > down),
        None,
        "setpoints after the reboot"
    );
    println!(
        "restart: down at {down:.2} s, up at {up:.2} s; supervisor {:?}",
        o.report.counts.supervisor
    );
}
