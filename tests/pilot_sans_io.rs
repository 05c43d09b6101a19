//! The flight session without any socket: a minimal PX4 point mass in Rust, stepped with
//! explicit time, drives the pilot through engagement, tracking, release and failsafes.

use std::time::Duration;

use fxtrack::link::messages::{
    AutopilotKind, Estimate, EstimateSource, Heartbeat, Inbound, Outbound, ParamId, ParamRequest,
    ParamType, ParamValue, StatusText, Target, cmd,
};
use fxtrack::trajectory::Trajectory;
use fxtrack::vehicle::Phase;

mod common;
use common::fake_px4::{FakePx4, HOLD, POSCTL, pilot};

/// When (pilot clock, ms) each DO_SET_MODE reached the vehicle.
fn mode_requests(v: &FakePx4) -> Vec<u64> {
    v.commands
        .iter()
        .filter(|(_, c)| c.command == cmd::DO_SET_MODE)
        .map(|(t, _)| *t)
        .collect()
}

/// The STATUSTEXTs the vehicle was sent.
fn texts(v: &FakePx4) -> Vec<&StatusText> {
    v.others
        .iter()
        .filter_map(|m| match m {
            Outbound::StatusText(t) => Some(t),
            _ => None,
        })
        .collect()
}

#[test]
fn engages_tracks_and_hands_over_to_hold() {
    let mut p = pilot(
        Trajectory::Circle {
            radius: 2.0,
            period: 10.0,
            altitude: 1.0,
        },
        Some(12.0),
    );
    let mut v = FakePx4::new();
    v.fly(&mut p, 20.0);
    assert_eq!(
        p.phase(),
        Phase::Done,
        "trajectory flown and Hold confirmed"
    );
    // OFFBOARD requested once, after at least 1 s of streaming; then Hold at the end.
    let requests = mode_requests(&v);
    assert_eq!(requests.len(), 2, "{requests:?}");
    let first_setpoint = v.setpoints[0].0;
    assert!(requests[0] >= first_setpoint + 1000);
    assert_eq!(v.mode, HOLD);
    // No setpoint after the hand-over.
    let last = v.setpoints.last().expect("setpoints").0;
    assert!(
        last <= requests[1],
        "setpoint at {last} after Hold at {}",
        requests[1]
    );
    // Every setpoint finite.
    assert!(
        v.setpoints
            .iter()
            .all(|(_, a)| a.iter().all(|x| x.is_finite()))
    );
}

#[test]
fn takeover_releases_and_never_requests_again() {
    let mut p = pilot(Trajectory::Hover { altitude: 0.0 }, None);
    let mut v = FakePx4::new();
    v.fly(&mut p, 5.0);
    assert_eq!(p.phase(), Phase::Tracking);
    let requests = mode_requests(&v).len();
    v.mode = POSCTL; // the pilot takes over
    let t_takeover = v.t_ms;
    v.fly(&mut p, 10.0);
    assert_eq!(p.phase(), Phase::Released);
    assert_eq!(
        mode_requests(&v).len(),
        requests,
        "never asks for OFFBOARD again"
    );
    let after: Vec<_> = v
        .setpoints
        .iter()
        .filter(|(t, _)| *t > t_takeover + 20)
        .collect();
    assert!(
        after.is_empty(),
        "{} setpoints after the takeover",
        after.len()
    );
    // The pilot is told why, in one STATUSTEXT naming the autopilot's own modes.
    let texts = texts(&v);
    let last = texts.last().expect("a text");
    assert_eq!(
        (last.id, last.text.as_str()),
        (0, "fxtrack: left OFFBOARD for POSCTL; released")
    );
}

#[test]
fn nan_estimate_never_produces_a_nan_setpoint() {
    let mut p = pilot(Trajectory::Hover { altitude: 0.0 }, None);
    let mut v = FakePx4::new();
    v.fly(&mut p, 4.0);
    // The estimate stamped 4.000 s has a NaN position.
    let mut est = v.estimate();
    est.p.x = f64::NAN;
    v.step(&mut p, Some(est));
    v.fly(&mut p, 3.98);
    assert_eq!(
        p.phase(),
        Phase::Tracking,
        "one bad estimate is rejected, not a failsafe"
    );
    assert_eq!(p.counts().supervisor.non_finite, 1);
    assert!(
        v.setpoints
            .iter()
            .all(|(_, a)| a.iter().all(|x| x.is_finite()))
    );
    assert!(
        !v.setpoints.iter().any(|(t, _)| *t == 4000),
        "no setpoint answers the NaN estimate"
    );
}

#[test]
fn stale_estimates_fail_safe_within_the_timeout() {
    let mut p = pilot(Trajectory::Hover { altitude: 0.0 }, None);
    let mut v = FakePx4::new();
    v.fly(&mut p, 5.0);
    assert_eq!(p.phase(), Phase::Tracking);
    let last = Duration::from_millis(v.t_ms - 20);
    // Estimates stop; heartbeats continue.
    let mut failsafe_at = None;
    for k in 0..50u64 {
        let now = last + Duration::from_millis(10 * k);
        p.handle_timeout(now);
        while let Some(tx) = p.poll_transmit(now) {
            assert!(
                !matches!(tx.message, Outbound::Setpoint(_)),
                "no setpoint without estimates"
            );
        }
        if p.phase() == Phase::Failsafe && failsafe_at.is_none() {
            failsafe_at = Some(now - last);
        }
    }
    let at = failsafe_at.expect("failsafe");
    assert!(
        at > Duration::from_millis(200) && at <= Duration::from_millis(210),
        "{at:?}"
    );
}

/// Flies the fake PX4 until tracking, then `seconds` of estimates drifting away from the
/// vehicle at `speed` m/s along x (the vehicle does not answer, as an autopilot that ignores
/// or reshapes the setpoints would look). Returns (seconds of drift until the phase left
/// Tracking or the controller changed, if it did).
fn drift(p: &mut fxtrack::pilot::Pilot, v: &mut FakePx4, speed: f64, seconds: f64) -> Option<f64> {
    let start = v.estimate();
    let law = p.controller().config().law;
    for k in 1..=(seconds / 0.02) as u64 {
        let t = k as f64 * 0.02;
        let mut est = v.estimate();
        est.p = start.p + fxtrack::control::types::Vec3::new(speed * t, 0.0, 0.0);
        est.v = fxtrack::control::types::Vec3::new(speed, 0.0, 0.0);
        v.step(p, Some(est));
        if p.phase() != Phase::Tracking || p.controller().config().law != law {
            // What the trip queued (the mode request, the STATUSTEXT) goes out paced by the
            // vehicle link's budget: a few more periods let it leave.
            for _ in 0..10 {
                v.step(p, None);
            }
            return Some(t);
        }
    }
    None
}

/// The STATUSTEXT that names the divergence: one frame (not chunked).
fn divergence_text(v: &FakePx4) -> String {
    let text = texts(v)
        .into_iter()
        .rev()
        .find(|t| t.text.contains("diverg"))
        .expect("a STATUSTEXT says it diverged");
    assert_eq!(text.id, 0, "{text:?} is chunked");
    text.text.clone()
}

#[test]
fn estimates_running_away_trip_the_divergence_guard_within_seconds() {
    // 9.6 m/s (the ArduCopter flight that went 22 m off course): past 3 m within 0.35 s.
    let mut p = pilot(Trajectory::Hover { altitude: 0.0 }, None);
    let mut v = FakePx4::new();
    v.engage(&mut p, 3.0);
    let t0 = v.now_ms;
    let tripped = drift(&mut p, &mut v, 9.6, 5.0).expect("tripped");
    assert!(tripped < 0.35, "{tripped} s");
    assert_eq!(p.phase(), Phase::Failsafe);
    assert_eq!(p.counts().divergences, 1);
    assert_eq!(v.mode_requests_since(t0), [(4.0, 3.0)], "Hold requested");
    let text = divergence_text(&v);
    assert!(text.len() <= 50 && text.contains("failsafe"), "{text}");
    // A slow drift (0.4 m/s) trips on growth, long before it reaches the 3 m bound (7.5 s):
    // 1 m after 2.5 s, then 2 s of growth.
    let mut p = pilot(Trajectory::Hover { altitude: 0.0 }, None);
    let mut v = FakePx4::new();
    v.engage(&mut p, 3.0);
    let tripped = drift(&mut p, &mut v, 0.4, 10.0).expect("tripped");
    assert!((4.3..5.0).contains(&tripped), "{tripped} s");
    assert_eq!(p.phase(), Phase::Failsafe);
    assert!(divergence_text(&v).contains("diverging"));
    let last = v.setpoints.last().expect("setpoints").0;
    assert!(last <= v.now_ms - 20, "no setpoint after the failsafe");
}

#[test]
fn divergence_falls_back_to_pid_when_configured_and_holds_on_a_second_trip() {
    let mut settings = fxtrack::params::Settings::flight();
    settings.flight.divergence_action = fxtrack::flight_settings::DivergenceAction::Pid;
    let mut p =
        common::fake_px4::pilot_with(settings, Trajectory::Hover { altitude: 0.0 }, None, false);
    let mut v = FakePx4::new();
    v.engage(&mut p, 3.0);
    assert_ne!(
        p.controller().config().law,
        fxtrack::control::config::LawKind::Pid
    );
    let tripped = drift(&mut p, &mut v, 9.6, 2.0).expect("fell back");
    assert!(tripped < 0.35);
    assert_eq!(p.phase(), Phase::Tracking, "still flying");
    assert_eq!(
        p.controller().config().law,
        fxtrack::control::config::LawKind::Pid
    );
    assert!(divergence_text(&v).ends_with("; PID"));
    // Still drifting: the PID baseline trips too, and that one holds.
    let again = drift(&mut p, &mut v, 9.6, 2.0).expect("tripped again");
    assert!(again < 0.5);
    assert_eq!(p.phase(), Phase::Failsafe);
    assert_eq!(p.counts().divergences, 2);
}

#[test]
fn px4_configuration_is_read_before_offboard_and_its_tilt_limit_applies() {
    let mut p = pilot(Trajectory::Hover { altitude: 0.0 }, None);
    let mut v = FakePx4::new();
    v.params[0] = ("MPC_TILTMAX_AIR", 30.0);
    let mut events = vec![];
    for _ in 0..200 {
        v.fly(&mut p, 0.02);
        events.extend(std::iter::from_fn(|| p.poll_event()));
        if p.phase() == Phase::Tracking {
            break;
        }
    }
    assert_eq!(p.phase(), Phase::Tracking);
    let first_request = mode_requests(&v)[0];
    let reads: Vec<&str> = v.param_reads.iter().map(|(_, id)| id.as_str()).collect();
    assert_eq!(
        reads,
        [
            "MPC_TILTMAX_AIR",
            "MPC_ACC_HOR",
            "MPC_ACC_UP_MAX",
            "MPC_ACC_DOWN_MAX",
            "MPC_JERK_MAX",
            "COM_OF_LOSS_T"
        ],
        "each asked once: all answered"
    );
    assert!(v.param_reads.iter().all(|(t, _)| *t < first_request));
    let tilt = p.controller().config().limits.tilt_max.to_degrees();
    assert!((tilt - 30.0).abs() < 1e-4, "tilt limit {tilt} deg");
    let config = events
        .iter()
        .find_map(|e| match e {
            fxtrack::pilot::PilotEvent::AutopilotConfig(c) => Some(c.clone()),
            _ => None,
        })
        .expect("configuration reported");
    assert_eq!(config.acc_hor, Some(3.0));
    assert!(events.iter().any(|e| matches!(e,
        fxtrack::pilot::PilotEvent::Notice { text, .. }
            if text.contains("MPC_TILTMAX_AIR 30.0 deg: flying with 30.0 deg"))));
    // A ground station's FXT_LIM_TILT cannot raise it past the autopilot's either.
    let set = Inbound::Param(ParamRequest::Set {
        target: Target {
            system: 1,
            component: 191,
        },
        id: ParamId::new("FXT_LIM_TILT").expect("id"),
        value: 40.0,
        ty: ParamType::Real32,
    });
    p.handle_received(v.now(), &common::fake_px4::rx_from(255, 190, set), true);
    let tilt = p.controller().config().limits.tilt_max.to_degrees();
    assert!((tilt - 30.0).abs() < 1e-4, "tilt limit {tilt} deg");
    assert_eq!(p.counts().param_changes, 1, "the parameter itself is set");
}

#[test]
fn px4_defaults_apply_except_to_what_the_user_set_even_to_the_default() {
    // Before tracking, fxtrack meets PX4 and takes its defaults (0.12 s dead time, 0.06 s
    // lag) for every parameter left at the table's default; a parameter given with --set or
    // in the parameter file keeps its value, here the table's own 0 s dead time.
    let run = |chosen: Vec<usize>| {
        let mut p = fxtrack::pilot::Pilot::new(fxtrack::pilot::PilotConfig {
            settings: fxtrack::params::Settings::flight(),
            trajectory: Trajectory::Hover { altitude: 0.0 },
            duration: None,
            component_id: 191,
            system_id: 0,
            require_signed: false,
            chosen,
        })
        .expect("pilot");
        let mut v = FakePx4::new();
        for _ in 0..200 {
            v.fly(&mut p, 0.02);
            while p.poll_event().is_some() {}
            if p.phase() == Phase::Tracking {
                break;
            }
        }
        assert_eq!(p.phase(), Phase::Tracking);
        p.controller().config().observer
    };
    let px4 = run(Vec::new());
    assert_eq!((px4.kf_act_delay, px4.kf_act_lag), (0.12, 0.06));
    let (delay, _) = fxtrack::params::table::by_id("FXT_KF_ACT_DELAY").expect("parameter");
    let mine = run(vec![delay]);
    assert_eq!((mine.kf_act_delay, mine.kf_act_lag), (0.0, 0.06));
}

#[test]
fn an_inconsistent_estimate_is_announced_with_the_noise_model_it_gets() {
    // A velocity estimate 0.25 m/s off what the position does (PX4 SIH's EKF2 measured
    // 0.19-0.37 m/s) moves the observer to its noisy-estimate model, and fxtrack says so; a
    // consistent one never does.
    let fly = |bias: f64| {
        let mut p = pilot(Trajectory::Hover { altitude: 0.0 }, None);
        let mut v = FakePx4::new();
        v.vel_bias = fxtrack::control::types::Vec3::new(bias, 0.0, 0.0);
        let mut notices = vec![];
        for _ in 0..500 {
            v.fly(&mut p, 0.02);
            notices.extend(
                std::iter::from_fn(|| p.poll_event()).filter_map(|e| match e {
                    fxtrack::pilot::PilotEvent::Notice { text, .. } => Some(text),
                    _ => None,
                }),
            );
        }
        (p.controller().estimate_noise().expect("kalman"), notices)
    };
    let ((sigma, blend), notices) = fly(0.25);
    // The RMS over both horizontal axes: 0.25 / sqrt(2).
    assert!(sigma > 0.17 && blend == 1.0, "{sigma} {blend}");
    assert!(
        notices
            .iter()
            .any(|t| t.contains("noisy-estimate observer (FXT_KN_*)")),
        "{notices:?}"
    );
    let ((sigma, blend), notices) = fly(0.0);
    assert!(sigma < 0.01 && blend == 0.0, "{sigma} {blend}");
    assert!(
        !notices.iter().any(|t| t.contains("noisy-estimate")),
        "{notices:?}"
    );
}

/// A hovering ArduPilot for the pilot: its heartbeat in `mode`, its estimate at `t_ms`, and
/// answers to the configuration requests (GUID_OPTIONS 48, ANGLE_MAX 30 deg).
fn ardupilot_frames(
    p: &mut fxtrack::pilot::Pilot,
    t_ms: u64,
    mode: u32,
    log: &mut Vec<(u64, Outbound)>,
) {
    let now = Duration::from_millis(t_ms);
    if t_ms.is_multiple_of(1000) {
        let hb = Inbound::Heartbeat(Heartbeat {
            autopilot: AutopilotKind::ArduPilot,
            mav_type: 2,
            custom_mode: mode,
            armed: true,
            base_mode: 129,
            system_status: 4,
        });
        p.handle_received(now, &common::fake_px4::rx(hb), true);
    }
    let est = Estimate {
        time_us: t_ms * 1000,
        p: fxtrack::control::types::Vec3::new(0.0, 0.0, -10.0),
        v: fxtrack::control::types::Vec3::zeros(),
        source: EstimateSource::LocalPositionNed,
    };
    p.handle_received(now, &common::fake_px4::rx(Inbound::Estimate(est)), true);
    p.handle_timeout(now);
    while let Some(tx) = p.poll_transmit(now) {
        if let Outbound::ParamRequest(ParamRequest::ReadById { id, .. }) = tx.message {
            let (value, ty) = match id.as_str() {
                Some("GUID_OPTIONS") => (48.0, ParamType::Int32),
                Some("ANGLE_MAX") => (3000.0, ParamType::Int16),
                _ => (5.0, ParamType::Real32),
            };
            let pv = ParamValue {
                id,
                value,
                ty,
                count: 900,
                index: 0,
            };
            p.handle_received(now, &common::fake_px4::rx(Inbound::ParamValue(pv)), true);
        }
        log.push((t_ms, tx.message));
    }
}

#[test]
fn ardupilot_gets_no_setpoint_before_fxtrack_is_engaged() {
    const GUIDED: u32 = 4;
    const LOITER: u32 = 5;
    // Hovering in LOITER: GUIDED is requested without a prestream; setpoints only once
    // the heartbeat shows GUIDED and fxtrack is tracking.
    let mut p = pilot(Trajectory::Hover { altitude: 0.0 }, None);
    let mut log = vec![];
    let mut tracking_at = None;
    let mut mode = LOITER;
    for t in (0..3000).step_by(20) {
        ardupilot_frames(&mut p, t, mode, &mut log);
        if log
            .iter()
            .any(|(_, m)| matches!(m, Outbound::Command(c) if c.command == cmd::DO_SET_MODE))
        {
            mode = GUIDED;
        }
        if p.phase() == Phase::Tracking {
            tracking_at.get_or_insert(t);
        }
    }
    let tracking_at = tracking_at.expect("engaged");
    let request = log
        .iter()
        .find(|(_, m)| matches!(m, Outbound::Command(c) if c.command == cmd::DO_SET_MODE))
        .map(|(t, _)| *t)
        .expect("GUIDED requested");
    // At once, but for the vehicle link's pacing (a message every 25 ms), not after a
    // 1.2 s prestream.
    assert!(
        request <= 400,
        "no 1.2 s prestream: requested at {request} ms"
    );
    let first_setpoint = log
        .iter()
        .find(|(_, m)| matches!(m, Outbound::Setpoint(_)))
        .map(|(t, _)| *t)
        .expect("setpoints");
    assert!(
        first_setpoint >= tracking_at,
        "{first_setpoint} before {tracking_at}"
    );
    let tilt = p.controller().config().limits.tilt_max.to_degrees();
    assert!((tilt - 30.0).abs() < 1e-4, "ANGLE_MAX applies: {tilt}");
    // Handed over already in GUIDED: engaged directly, no DO_SET_MODE, no early setpoint.
    let mut p = pilot(Trajectory::Hover { altitude: 0.0 }, None);
    let mut log = vec![];
    let mut tracking_at = None;
    for t in (0..1000).step_by(20) {
        ardupilot_frames(&mut p, t, GUIDED, &mut log);
        if p.phase() == Phase::Tracking {
            tracking_at.get_or_insert(t);
        }
    }
    let tracking_at = tracking_at.expect("engaged");
    assert!(tracking_at < 200);
    assert!(
        !log.iter()
            .any(|(_, m)| matches!(m, Outbound::Command(c) if c.command == cmd::DO_SET_MODE))
    );
    assert!(
        log.iter()
            .filter(|(_, m)| matches!(m, Outbound::Setpoint(_)))
            .all(|(t, _)| *t >= tracking_at)
    );
}
