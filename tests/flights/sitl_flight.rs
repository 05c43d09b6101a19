//! End-to-end flights of fxtrack against the SITL stub (issue: offboard flight): tracking
//! accuracy with the paper disturbance, ArduPilot GUIDED, mode refusal and retry, takeover,
//! estimate blackout, NaN estimates and the sign of vertical acceleration.

use crate::common;

use crate::common::{Flight, fly};
use fxtrack::control::config::Scheme;
use fxtrack::trajectory::Trajectory;

/// The paper trajectory with the paper disturbance on the stub's `model`, flown by afxdo-adp
/// and, for comparison, by pid; prints both RMS position errors over 6-20 s and returns
/// afxdo-adp's flight and RMS.
fn paper_against_pid(model: &str) -> (common::Outcome, f64) {
    let run = |scheme: Scheme| {
        let mut f = Flight::new(
            &format!("paper-{model}-{}", scheme.name()),
            Trajectory::Paper,
            Some(20.0),
            25.0,
        )
        .stub(&["--model", model, "--disturbance", "paper"]);
        f.settings.controller = f.settings.controller.with_scheme(scheme);
        if scheme == Scheme::Pid {
            common::without_divergence_guard(&mut f.settings);
        }
        fly(f)
    };
    let adp = run(Scheme::AfxdoAdp);
    let pid = run(Scheme::Pid);
    let (rms_adp, rms_pid) = (adp.rms_position(6.0, 20.0), pid.rms_position(6.0, 20.0));
    println!(
        "{model}, paper disturbance, RMS position error 6-20 s: afxdo-adp {rms_adp:.4} m, pid {rms_pid:.4} m"
    );
    assert!(adp.report.succeeded(), "{:?}", adp.report.phases);
    (adp, rms_adp)
}

#[test]
fn px4_paper_trajectory_pointmass_tracks_within_25_cm() {
    let (adp, rms_adp) = paper_against_pid("pointmass");
    println!("latency afxdo-adp: {:?}", adp.report.latency);
    assert!(rms_adp <= 0.25, "afxdo-adp RMS {rms_adp}");
    assert_eq!(adp.stub.code, Some(0));
}

#[test]
fn px4_paper_trajectory_rigidbody_tracks_within_50_cm() {
    let (_, rms_adp) = paper_against_pid("rigidbody");
    assert!(rms_adp <= 0.5, "afxdo-adp RMS {rms_adp}");
}

/// The paper trajectory and disturbance on `model` with GPS-like white estimate noise
/// (0.02 m, 0.05 m/s), flown by the flight default (kf-adp) and by pid; returns both RMS true
/// position errors over 6-20 s.
fn noisy_against_pid(model: &str) -> (f64, f64) {
    let run = |scheme: Option<Scheme>| {
        let mut f = Flight::new(
            &format!("noisy-{model}-{}", scheme.map_or("default", |s| s.name())),
            Trajectory::Paper,
            Some(20.0),
            25.0,
        )
        .stub(&[
            "--model",
            model,
            "--disturbance",
            "paper",
            "--pos-noise",
            "0.02",
            "--vel-noise",
            "0.05",
            "--seed",
            "3",
        ]);
        if let Some(s) = scheme {
            f.settings.controller = f.settings.controller.with_scheme(s);
            common::without_divergence_guard(&mut f.settings);
        }
        let o = fly(f);
        assert!(o.report.succeeded(), "{:?}", o.report.phases);
        o.rms_position(6.0, 20.0)
    };
    let (default, pid) = (run(None), run(Some(Scheme::Pid)));
    println!(
        "{model}, paper disturbance, white noise 0.02 m / 0.05 m/s, true RMS 6-20 s: default {default:.4} m, pid {pid:.4} m"
    );
    (default, pid)
}

#[test]
fn noisy_estimates_pointmass_default_tracks_within_12_cm() {
    // Measured 0.097 m on the PX4 personality as PX4 SIH answers (0.12 s dead time, then a
    // 0.06 s lag); 0.04-0.08 m while it was a 0.15 s lag alone (docs/robustness.md's figure
    // is from then).
    let (default, pid) = noisy_against_pid("pointmass");
    assert!(default <= 0.12, "default RMS {default}");
    assert!(default <= 0.5 * pid, "default {default} vs pid {pid}");
}

#[test]
fn noisy_estimates_rigidbody_default_tracks_within_30_cm() {
    // Bench figure about 0.12 m; afxdo-adp gives 0.77 m here, pid 1.55 m.
    let (default, pid) = noisy_against_pid("rigidbody");
    assert!(default <= 0.3, "default RMS {default}");
    assert!(default <= 0.5 * pid, "default {default} vs pid {pid}");
}

/// A flight of `seconds` (within 30 s) on the stub's ArduPilot personality from the ground:
/// fxtrack arms, takes off in GUIDED and sets GUID_OPTIONS 48 for the flight (the stub starts
/// with ArduPilot's default, 0). `stub` adds the airframe and the rest.
fn guided_from_the_ground(
    name: &str,
    trajectory: Trajectory,
    seconds: f64,
    stub: &[&str],
) -> Flight {
    let mut args = vec!["--autopilot", "ardupilot", "--start", "landed:0,0"];
    args.extend_from_slice(stub);
    let mut f = Flight::new(name, trajectory, Some(seconds), 30.0).stub(&args);
    f.settings.flight.arm = true;
    f.settings.flight.configure_autopilot = true;
    f
}

#[test]
fn ardupilot_takeoff_completes_while_the_rigid_body_sways_in_the_disturbance() {
    // ArduPilot's GUIDED takeoff on the rigid body under the paper disturbance: the vehicle
    // reaches the altitude but sways 0.4-0.5 m beside the takeoff point, where a 3-D
    // "within 0.3 m of the point" never held: fxtrack waited in Takeoff until the stub ended
    // (`fxtrack demo --model rigidbody --autopilot ardupilot`, the README's example, failed
    // with "vehicle heartbeat lost"). Flown with pid: the default's own trouble with
    // ArduCopter's jerk limit under this disturbance is another matter (docs/robustness.md).
    let mut f = guided_from_the_ground(
        "ardupilot-rigid-takeoff",
        Trajectory::Hover { altitude: 0.0 },
        5.0,
        &["--model", "rigidbody", "--disturbance", "paper"],
    );
    f.settings.controller = f.settings.controller.with_scheme(Scheme::Pid);
    let o = fly(f);
    let phases: Vec<&str> = o.report.phases.iter().map(|(_, p, _)| p.name()).collect();
    println!("phases: {:?}", o.report.phases);
    let tracking = phases.iter().position(|p| *p == "tracking");
    let takeoff = phases.iter().position(|p| *p == "takeoff");
    assert!(
        takeoff.is_some() && tracking > takeoff,
        "takeoff then tracking: {phases:?}"
    );
    assert!(o.report.succeeded(), "{:?}", o.report.phases);
}

#[test]
fn ardupilot_guided_takeoff_and_track() {
    let f = guided_from_the_ground(
        "ardupilot",
        Trajectory::Circle {
            radius: 2.0,
            period: 15.0,
            altitude: 0.0,
        },
        15.0,
        &["--model", "pointmass"],
    );
    let o = fly(f);
    let phases: Vec<&str> = o.report.phases.iter().map(|(_, p, _)| p.name()).collect();
    println!("ArduPilot phases: {phases:?}");
    println!("notices: {:#?}", o.report.notices);
    // GUID_OPTIONS set to 48 before GUIDED was requested, and restored to 0 at the end.
    let sets: Vec<(f64, f64)> = o
        .events_of("param_set")
        .into_iter()
        .filter(|e| e["name"] == "GUID_OPTIONS" && e["accepted"] == true)
        .map(|e| {
            (
                e["t"].as_f64().unwrap_or(-1.0),
                e["value"].as_f64().unwrap_or(-1.0),
            )
        })
        .collect();
    assert_eq!(
        sets.iter().map(|s| s.1).collect::<Vec<_>>(),
        [48.0, 0.0],
        "{sets:?}"
    );
    let guided = o.mode_commands().iter().find(|c| c.1 == 4.0).map(|c| c.0);
    assert!(
        guided.is_some_and(|g| sets[0].0 <= g),
        "{guided:?} vs {sets:?}"
    );
    let config = o
        .report
        .autopilot_config
        .as_ref()
        .expect("configuration read");
    assert!(config.missing.is_empty(), "{:?}", config.missing);
    assert_eq!(config.guid_options, Some(0));
    // fxtrack's 45 deg tilt limit fitted to ANGLE_MAX (30 deg), and said so.
    assert!(
        o.report
            .notices
            .iter()
            .any(|n| n.contains("ANGLE_MAX 30.0 deg")),
        "{:?}",
        o.report.notices
    );
    // NAV_TAKEOFF went out once (ArduPilot answers a repeat during the climb with FAILED).
    let takeoffs = o
        .events_of("command")
        .into_iter()
        .filter(|e| e["command"] == 22)
        .count();
    assert_eq!(takeoffs, 1, "NAV_TAKEOFF sent {takeoffs} times");
    // No setpoint before fxtrack was engaged: none while landed in STABILIZE (where PX4's
    // prestream went before), none before GUIDED was requested. (The stub still ignores the
    // first ones in GUIDED while it finishes NAV_TAKEOFF within 0.1 m, where fxtrack tracks
    // from 0.3 m, and the last ones in the LOITER that ends the flight.)
    let ignored: Vec<_> = o.events_of("setpoint_ignored");
    assert!(
        ignored.iter().all(|e| e["mode"] != "STABILIZE"
            && guided.is_some_and(|g| e["t"].as_f64().unwrap_or(-1.0) > g)),
        "setpoints before engaging: {ignored:?}"
    );
    for want in [
        "request_mode",
        "arming",
        "takeoff",
        "tracking",
        "ending",
        "done",
    ] {
        assert!(phases.contains(&want), "missing {want} in {phases:?}");
    }
    assert!(o.events_of("takeoff").len() == 1, "one NAV_TAKEOFF");
    assert!(!o.events_of("arm").is_empty());
    let rms = o.rms_position(3.0, 15.0);
    println!("ArduPilot GUIDED circle RMS 3-15 s: {rms:.4} m");
    assert!(rms < 0.3, "{rms}");
    // It climbed to the takeoff altitude (2.5 m) before tracking.
    let z = o
        .records
        .iter()
        .find(|r| r.phase == "tracking")
        .map(|r| r.state.p.z)
        .expect("tracked");
    assert!((z + 2.5).abs() < 0.35, "tracking started at z = {z}");
}

#[test]
fn offboard_refused_at_first_then_accepted_on_retry() {
    let f = Flight::new(
        "reject-offboard",
        Trajectory::Hover { altitude: 0.0 },
        Some(5.0),
        15.0,
    )
    .stub(&["--reject-offboard", "2"]);
    let o = fly(f);
    let cmds = o.mode_commands();
    let offboard: Vec<_> = cmds.iter().filter(|c| c.1 == 6.0).collect();
    println!(
        "OFFBOARD requests (t, result): {:?}",
        offboard.iter().map(|c| (c.0, c.3)).collect::<Vec<_>>()
    );
    assert_eq!(offboard.len(), 3, "two refusals and one acceptance");
    assert_eq!(offboard[0].3, 1, "TEMPORARILY_REJECTED");
    assert_eq!(offboard[2].3, 0, "ACCEPTED");
    // Backoff: the second retry waits longer than the first.
    assert!(offboard[2].0 - offboard[1].0 > offboard[1].0 - offboard[0].0);
    assert!(o.report.succeeded(), "{:?}", o.report.phases);
}

#[test]
fn takeover_stops_setpoints_and_never_requests_offboard_again() {
    let f = Flight::new(
        "takeover",
        Trajectory::Hover { altitude: 0.0 },
        Some(30.0),
        20.0,
    )
    .stub(&["--takeover-at", "8"]);
    let o = fly(f);
    assert_eq!(
        o.report.phase,
        fxtrack::vehicle::Phase::Released,
        "{:?}",
        o.report.phases
    );
    let cmds = o.mode_commands();
    assert!(
        cmds.iter().all(|c| c.0 < 8.0),
        "mode requested after the takeover: {cmds:?}"
    );
    // On the wire: no setpoint reached the vehicle after the takeover (lockstep would have
    // re-engaged on the first one), and fxtrack logged no tracking after it.
    let engaged_after: Vec<_> = o
        .events_of("lockstep_engaged")
        .into_iter()
        .filter(|e| e["t"].as_f64().unwrap_or(0.0) > 8.05)
        .collect();
    assert!(
        engaged_after.is_empty(),
        "setpoints after takeover: {engaged_after:?}"
    );
    let free = o.events_of("lockstep_free");
    assert!(
        free.iter().any(|e| e["t"].as_f64().unwrap_or(0.0) >= 8.0),
        "the stub ran free once fxtrack went quiet"
    );
}

#[test]
fn estimate_blackout_triggers_hold_within_the_stale_timeout() {
    let (o, first) = common::fly_blackout("blackout", "8:12", 16.0);
    // The last estimate went out at 8 s minus one period. The 0.2 s staleness limit runs on
    // fxtrack's wall clock and the stub paces the blackout on its own, so on a loaded machine
    // the vehicle time of the Hold measures the load (8.38 s seen beside other builds, over
    // the old 8.24 s bound): printed here; the limit itself is checked on a simulated clock in
    // pilot_sans_io::stale_estimates_fail_safe_within_the_timeout. Asserted: the Hold came
    // during the blackout, so the silence caused it.
    println!("blackout at 8.00 s, Hold commanded at {:.3} s", first.0);
    assert!(first.0 >= 8.0 && first.0 < 12.0, "{first:?}");
    // No resumption: nothing after the estimates come back.
    let after = o
        .events_of("lockstep_engaged")
        .into_iter()
        .filter(|e| e["t"].as_f64().unwrap_or(0.0) > 12.0)
        .count();
    assert_eq!(after, 0, "fxtrack resumed streaming after the blackout");
}

#[test]
fn nan_estimate_never_produces_a_nan_setpoint() {
    let f = Flight::new("nan", Trajectory::Hover { altitude: 0.0 }, Some(8.0), 14.0)
        .stub(&["--nan-estimate-at", "5"]);
    let o = fly(f);
    assert!(o.report.succeeded(), "{:?}", o.report.phases);
    assert_eq!(o.report.counts.supervisor.non_finite, 1);
    assert!(
        o.events_of("nan_estimate").len() == 1,
        "the stub injected one"
    );
    let rejected: Vec<_> = o.events_of("setpoint_rejected");
    assert!(
        rejected.is_empty(),
        "the stub rejected setpoints: {rejected:?}"
    );
    assert!(
        o.truth
            .iter()
            .all(|r| r.a_cmd.iter().all(|x| x.is_finite()))
    );
    assert!(
        o.records
            .iter()
            .all(|r| r.output.u.iter().all(|x| x.is_finite()))
    );
}

#[test]
fn negative_z_acceleration_climbs() {
    // A hover 3 m above the start: fxtrack must command a_z < 0 (NED) and the vehicle must rise.
    let f = Flight::new(
        "climb",
        Trajectory::Hover { altitude: 3.0 },
        Some(8.0),
        14.0,
    );
    let o = fly(f);
    assert!(o.report.succeeded(), "{:?}", o.report.phases);
    let start = o.tracking_start().expect("tracked");
    // The 2 s blend accelerates upward for its first half.
    let early: Vec<_> = o
        .records
        .iter()
        .filter(|r| r.vehicle_time.is_some_and(|t| t > start && t < start + 0.6))
        .collect();
    assert!(
        early.iter().all(|r| r.output.u.z <= 1e-9),
        "climb starts with a_z <= 0"
    );
    assert!(
        early.iter().any(|r| r.output.u.z < -0.5),
        "and a clear upward command"
    );
    let z0 = o.truth.first().map(|r| r.p.z).expect("truth");
    let z_end = o
        .records
        .last()
        .and_then(|r| r.p_true)
        .expect("truth merged")
        .z;
    println!("climb: z from {z0:.2} to {z_end:.2} (NED)");
    assert!((z_end - (z0 - 3.0)).abs() < 0.1, "z = {z_end}");
}

#[test]
fn shutdown_stops_the_stream_and_commands_hold() {
    // The injected shutdown (Ctrl-C in the binary) fires while tracking a long hover.
    let mut f = Flight::new(
        "shutdown",
        Trajectory::Hover { altitude: 0.0 },
        Some(300.0),
        40.0,
    );
    // An event trigger, not a wall-clock window: stop after 100 tracking records (2 s of
    // vehicle time at 50 Hz), however fast the machine runs the lockstep beside siblings.
    f.stop_after_tracking = Some(100);
    let o = fly(f);
    let tracked = o.records.iter().filter(|r| r.phase == "tracking").count();
    // The shutdown is seen on the service loop's next turn: a few records at most.
    assert!(
        (100..150).contains(&tracked),
        "stopped right after the 100th tracking record, not after {tracked}"
    );
    let (_, last, why) = o.report.phases.last().expect("phases").clone();
    assert_eq!(last, fxtrack::vehicle::Phase::Done, "{:?}", o.report.phases);
    assert!(why.contains("operator"), "{why}");
    assert!(
        o.report
            .phases
            .iter()
            .any(|(_, p, _)| *p == fxtrack::vehicle::Phase::Tracking),
        "was tracking when stopped"
    );
    let t_hold = o.first_hold().expect("Hold commanded").0;
    let after = o
        .events_of("lockstep_engaged")
        .into_iter()
        .filter(|e| e["t"].as_f64().unwrap_or(0.0) > t_hold + 0.05)
        .count();
    assert_eq!(after, 0, "setpoints after the stop");
    assert_eq!(
        o.stub
            .summary
            .as_ref()
            .and_then(|s| s["final"]["mode"].as_str()),
        Some("HOLD")
    );
}

#[test]
fn ardupilot_without_guid_options_48_is_refused_with_the_fix_named() {
    // Hovering in LOITER with ArduPilot's default GUID_OPTIONS (0), fxtrack not allowed to
    // change it: it reads the configuration and refuses before requesting GUIDED.
    let f = Flight::new(
        "ardupilot-guid-options",
        Trajectory::Hover { altitude: 0.0 },
        Some(5.0),
        8.0,
    )
    .stub(&["--autopilot", "ardupilot", "--model", "pointmass"]);
    let o = fly(f);
    assert_eq!(
        o.report.phase,
        fxtrack::vehicle::Phase::GaveUp,
        "{:?}",
        o.report.phases
    );
    let (_, _, why) = o.report.phases.last().expect("phases");
    assert!(why.contains("GUID_OPTIONS=48"), "{why}");
    assert!(
        o.report
            .notices
            .iter()
            .any(|n| n.contains("GUID_OPTIONS=48") && n.contains("--configure-autopilot")),
        "{:?}",
        o.report.notices
    );
    assert!(o.mode_commands().is_empty(), "GUIDED never requested");
    assert!(o.events_of("param_set").is_empty(), "nothing changed");
    let summary = o.stub.summary.as_ref().expect("stub summary");
    assert_eq!(summary["setpoints_ignored"], 0, "{summary}");
    assert_eq!(summary["setpoints_accepted"], 0, "{summary}");
    assert_eq!(
        fxtrack::cli::flight_exit_code(&o.report),
        std::process::ExitCode::from(1)
    );
}

#[test]
fn a_vehicle_that_cannot_follow_trips_the_divergence_guard_and_exits_7() {
    // The stub's vehicle tilts at most 3 deg (0.5 m/s^2 sideways) against a circle that needs
    // 4.7 m/s^2: the tracking error grows past 3 m within seconds of tracking.
    let f = Flight::new(
        "divergence",
        Trajectory::Circle {
            radius: 3.0,
            period: 5.0,
            altitude: 0.0,
        },
        Some(20.0),
        25.0,
    )
    .stub(&["--tilt-max", "3"]);
    let o = fly(f);
    assert_eq!(
        o.report.phase,
        fxtrack::vehicle::Phase::Failsafe,
        "{:?}",
        o.report.phases
    );
    let (_, _, why) = o.report.phases.last().expect("phases");
    assert!(why.contains("diverg"), "{why}");
    assert!(format!("fxtrack: {why}").len() <= 50, "{why}");
    assert_eq!(o.report.counts.divergences, 1);
    assert!(o.first_hold().is_some(), "Hold commanded");
    let start = o.tracking_start().expect("tracked");
    let last = o
        .records
        .iter()
        .filter(|r| r.phase == "tracking")
        .filter_map(|r| r.vehicle_time)
        .fold(start, f64::max);
    println!("diverged after {:.2} s of tracking: {why}", last - start);
    assert!(last - start < 8.0, "{} s", last - start);
    assert_eq!(
        fxtrack::cli::flight_exit_code(&o.report),
        std::process::ExitCode::from(fxtrack::cli::EXIT_DIVERGED)
    );
    // The PX4 configuration was read (the stub serves PX4's defaults).
    let config = o
        .report
        .autopilot_config
        .as_ref()
        .expect("configuration read");
    assert!(config.missing.is_empty(), "{:?}", config.missing);
    assert!((config.tilt_max_rad.expect("tilt").to_degrees() - 45.0).abs() < 1e-3);
}
