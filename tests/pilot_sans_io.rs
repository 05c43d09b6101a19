//! The flight session without any socket: a minimal PX4 point mass in Rust, stepped with
//! explicit time, drives the pilot through engagement, tracking, release and failsafes.

use std::time::Duration;

use fxtrack::link::messages::{Outbound, StatusText, cmd};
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
