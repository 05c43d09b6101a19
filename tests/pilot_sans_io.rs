//! The flight session without any socket: a minimal PX4 point mass in Rust, stepped with
//! explicit time, drives the pilot through engagement, tracking, release and failsafes.

use std::time::Duration;

use fxtrack::control::types::Vec3;
use fxtrack::link::messages::{
    AutopilotKind, CommandAck, CommandResult, Estimate, EstimateSource, Header, Heartbeat, Inbound,
    LinkId, Outbound, Received, StatusText, cmd,
};
use fxtrack::params::Settings;
use fxtrack::pilot::{Pilot, PilotConfig};
use fxtrack::trajectory::Trajectory;
use fxtrack::vehicle::Phase;

const HOLD: u32 = 0x0304_0000;
const OFFBOARD: u32 = 0x0006_0000;
const POSCTL: u32 = 0x0003_0000;

/// A PX4-like point mass: applies the last acceleration setpoint, answers DO_SET_MODE.
struct FakePx4 {
    p: Vec3,
    v: Vec3,
    a: Vec3,
    mode: u32,
    t_ms: u64,
    setpoints: Vec<(u64, Vec3)>,
    mode_requests: Vec<u64>,
    nan_at: Option<u64>,
    texts: Vec<StatusText>,
}

fn rx(message: Inbound) -> Received {
    Received {
        link: LinkId::Vehicle,
        header: Header {
            system_id: 1,
            component_id: 1,
            sequence: 0,
            signed: false,
            v1: false,
        },
        message,
    }
}

impl FakePx4 {
    fn new() -> Self {
        Self {
            p: Vec3::new(0.0, 0.0, -10.0),
            v: Vec3::zeros(),
            a: Vec3::zeros(),
            mode: HOLD,
            t_ms: 0,
            setpoints: vec![],
            mode_requests: vec![],
            nan_at: None,
            texts: vec![],
        }
    }

    fn heartbeat(&self) -> Received {
        rx(Inbound::Heartbeat(Heartbeat {
            autopilot: AutopilotKind::Px4,
            mav_type: 2,
            custom_mode: self.mode,
            armed: true,
            base_mode: 129,
            system_status: 4,
        }))
    }

    /// Runs `seconds` of flight at 50 Hz, answering everything the pilot sends.
    fn fly(&mut self, pilot: &mut Pilot, seconds: f64) {
        let steps = (seconds * 50.0).round() as u64;
        for _ in 0..steps {
            let now = Duration::from_millis(self.t_ms);
            if self.t_ms.is_multiple_of(1000) {
                pilot.handle_received(now, &self.heartbeat(), true);
            }
            let mut est = Estimate {
                time_us: self.t_ms * 1000,
                p: self.p,
                v: self.v,
                source: EstimateSource::LocalPositionNed,
            };
            if self.nan_at == Some(self.t_ms) {
                est.p.x = f64::NAN;
            }
            pilot.handle_received(now, &rx(Inbound::Estimate(est)), true);
            pilot.handle_timeout(now);
            while let Some(tx) = pilot.poll_transmit(now) {
                match tx.message {
                    Outbound::Setpoint(sp) => {
                        self.setpoints.push((self.t_ms, sp.accel));
                        if self.mode == OFFBOARD {
                            self.a = sp.accel;
                        }
                    }
                    Outbound::Command(c) if c.command == cmd::DO_SET_MODE => {
                        self.mode_requests.push(self.t_ms);
                        let main = c.params[1] as u32;
                        let sub = c.params[2] as u32;
                        self.mode = main << 16 | sub << 24;
                        pilot.handle_received(
                            now,
                            &rx(Inbound::CommandAck(CommandAck {
                                command: c.command,
                                result: CommandResult::Accepted,
                            })),
                            true,
                        );
                        pilot.handle_received(now, &self.heartbeat(), true);
                    }
                    Outbound::StatusText(t) => self.texts.push(t),
                    _ => {}
                }
            }
            if self.mode != OFFBOARD {
                // The autopilot's own hold: a stiff PD on position.
                self.a = -(self.v * 3.0);
            }
            let dt = 0.02;
            self.p += self.v * dt + self.a * (0.5 * dt * dt);
            self.v += self.a * dt;
            self.t_ms += 20;
        }
    }
}

fn pilot(trajectory: Trajectory, duration: Option<f64>) -> Pilot {
    Pilot::new(PilotConfig {
        settings: Settings::flight(),
        trajectory,
        duration,
        component_id: 191,
        system_id: 0,
        require_signed: false,
    })
    .expect("pilot")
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
    assert_eq!(v.mode_requests.len(), 2, "{:?}", v.mode_requests);
    let first_setpoint = v.setpoints[0].0;
    assert!(v.mode_requests[0] >= first_setpoint + 1000);
    assert_eq!(v.mode, HOLD);
    // No setpoint after the hand-over.
    let last = v.setpoints.last().expect("setpoints").0;
    assert!(
        last <= v.mode_requests[1],
        "setpoint at {last} after Hold at {}",
        v.mode_requests[1]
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
    let requests = v.mode_requests.len();
    v.mode = POSCTL; // the pilot takes over
    let t_takeover = v.t_ms;
    v.fly(&mut p, 10.0);
    assert_eq!(p.phase(), Phase::Released);
    assert_eq!(
        v.mode_requests.len(),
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
    // The pilot is told why, whole: the text is longer than one STATUSTEXT and arrives as
    // MAVLink 2 chunks that a ground station joins.
    let id = v
        .texts
        .iter()
        .rev()
        .find(|t| t.id != 0)
        .map(|t| t.id)
        .expect("a chunked text");
    let chunks: Vec<&StatusText> = v.texts.iter().filter(|t| t.id == id).collect();
    assert_eq!(chunks.len(), 2, "{chunks:?}");
    let whole: String = chunks.iter().map(|t| t.text.as_str()).collect();
    assert_eq!(
        whole,
        "fxtrack: vehicle left offboard control (now POSCTL); not taking it back"
    );
}

#[test]
fn nan_estimate_never_produces_a_nan_setpoint() {
    let mut p = pilot(Trajectory::Hover { altitude: 0.0 }, None);
    let mut v = FakePx4::new();
    v.nan_at = Some(4000);
    v.fly(&mut p, 8.0);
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
