//! A PX4-like point mass in Rust for sans-IO tests of the pilot: stepped with explicit time
//! at 50 Hz, it answers DO_SET_MODE and PARAM_REQUEST_READ (from [`FakePx4::params`]),
//! applies acceleration setpoints in OFFBOARD and holds position otherwise, and lets a test
//! replace or suppress any estimate it would publish.

use std::time::Duration;

use fxtrack::control::types::Vec3;
use fxtrack::link::messages::{
    AutopilotKind, CommandAck, CommandLong, CommandResult, Estimate, EstimateSource, Header,
    Heartbeat, Inbound, LinkId, Outbound, ParamRequest, ParamType, ParamValue, Received, cmd,
};
use fxtrack::params::Settings;
use fxtrack::pilot::{Pilot, PilotConfig};
use fxtrack::trajectory::Trajectory;
use fxtrack::vehicle::Phase;

/// PX4 Hold (AUTO.LOITER).
pub const HOLD: u32 = 0x0304_0000;
/// PX4 OFFBOARD.
pub const OFFBOARD: u32 = 0x0006_0000;
/// PX4 Position.
pub const POSCTL: u32 = 0x0003_0000;
/// Estimate period, ms.
pub const PERIOD_MS: u64 = 20;

/// A frame on the vehicle link from system `sys`, component `comp`.
pub fn rx_from(sys: u32, comp: u8, message: Inbound) -> Received {
    Received {
        link: LinkId::Vehicle,
        header: Header {
            system_id: sys,
            component_id: comp,
            sequence: 0,
            signed: false,
            v1: false,
        },
        message,
    }
}

/// A frame from the vehicle (system 1, component 1).
pub fn rx(message: Inbound) -> Received {
    rx_from(1, 1, message)
}

/// A pilot with the flight defaults.
pub fn pilot(trajectory: Trajectory, duration: Option<f64>) -> Pilot {
    pilot_with(Settings::flight(), trajectory, duration, false)
}

/// A pilot with explicit settings and signing policy.
pub fn pilot_with(
    settings: Settings,
    trajectory: Trajectory,
    duration: Option<f64>,
    require_signed: bool,
) -> Pilot {
    Pilot::new(PilotConfig {
        settings,
        trajectory,
        duration,
        component_id: 191,
        system_id: 0,
        require_signed,
        chosen: Vec::new(),
    })
    .expect("pilot")
}

/// The fake vehicle.
#[derive(Debug, Clone)]
pub struct FakePx4 {
    /// Position, NED, m.
    pub p: Vec3,
    /// Velocity, NED, m/s.
    pub v: Vec3,
    /// Error of the published velocity estimate, m/s (PX4 SIH's EKF2 carries tenths).
    pub vel_bias: Vec3,
    /// Applied acceleration, NED, m/s^2.
    pub a: Vec3,
    /// custom_mode.
    pub mode: u32,
    /// Vehicle clock (time_boot_ms), ms.
    pub t_ms: u64,
    /// The pilot's clock, ms (advances with `t_ms`; a test may shift stamps without it).
    pub now_ms: u64,
    /// Every setpoint received: (pilot clock ms, acceleration).
    pub setpoints: Vec<(u64, Vec3)>,
    /// Every command received: (pilot clock ms, command).
    pub commands: Vec<(u64, CommandLong)>,
    /// Other messages received.
    pub others: Vec<Outbound>,
    /// Its parameters (REAL32), answered by name; PX4's defaults of the ones fxtrack reads.
    pub params: Vec<(&'static str, f32)>,
    /// Parameter reads received: (pilot clock ms, id).
    pub param_reads: Vec<(u64, String)>,
}

impl Default for FakePx4 {
    fn default() -> Self {
        Self::new()
    }
}

impl FakePx4 {
    /// Hovering at 10 m in Hold, armed, clock at 0.
    pub fn new() -> Self {
        Self {
            p: Vec3::new(0.0, 0.0, -10.0),
            v: Vec3::zeros(),
            vel_bias: Vec3::zeros(),
            a: Vec3::zeros(),
            mode: HOLD,
            t_ms: 0,
            now_ms: 0,
            setpoints: vec![],
            commands: vec![],
            others: vec![],
            params: vec![
                ("MPC_TILTMAX_AIR", 45.0),
                ("MPC_ACC_HOR", 3.0),
                ("MPC_ACC_UP_MAX", 4.0),
                ("MPC_ACC_DOWN_MAX", 3.0),
                ("MPC_JERK_MAX", 8.0),
                ("COM_OF_LOSS_T", 1.0),
            ],
            param_reads: vec![],
        }
    }

    /// Its HEARTBEAT.
    pub fn heartbeat(&self) -> Received {
        rx(Inbound::Heartbeat(Heartbeat {
            autopilot: AutopilotKind::Px4,
            mav_type: 2,
            custom_mode: self.mode,
            armed: true,
            base_mode: 129,
            system_status: 4,
        }))
    }

    /// The estimate it would publish now.
    pub fn estimate(&self) -> Estimate {
        Estimate {
            time_us: self.t_ms * 1000,
            p: self.p,
            v: self.v + self.vel_bias,
            source: EstimateSource::LocalPositionNed,
        }
    }

    /// The pilot's clock.
    pub fn now(&self) -> Duration {
        Duration::from_millis(self.now_ms)
    }

    /// Hands everything the pilot wants to send to the vehicle, answering mode commands.
    pub fn drain(&mut self, pilot: &mut Pilot) {
        let now = self.now();
        while let Some(tx) = pilot.poll_transmit(now) {
            match tx.message {
                Outbound::Setpoint(sp) => {
                    self.setpoints.push((self.now_ms, sp.accel));
                    if self.mode == OFFBOARD {
                        self.a = sp.accel;
                    }
                }
                Outbound::Command(c) => {
                    self.commands.push((self.now_ms, c));
                    if c.command == cmd::DO_SET_MODE {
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
                }
                Outbound::ParamRequest(ParamRequest::ReadById { id, .. }) => {
                    let name = id.as_str().unwrap_or_default().to_owned();
                    self.param_reads.push((self.now_ms, name.clone()));
                    if let Some(&(_, value)) = self.params.iter().find(|(n, _)| *n == name) {
                        let pv = ParamValue {
                            id,
                            value,
                            ty: ParamType::Real32,
                            count: self.params.len() as u16,
                            index: 0,
                        };
                        pilot.handle_received(now, &rx(Inbound::ParamValue(pv)), true);
                    }
                }
                other => self.others.push(other),
            }
        }
    }

    /// One 20 ms period: a heartbeat every second, `est` (if any), the pilot's timers, its
    /// transmissions, then the physics.
    pub fn step(&mut self, pilot: &mut Pilot, est: Option<Estimate>) {
        let now = self.now();
        if self.t_ms.is_multiple_of(1000) {
            pilot.handle_received(now, &self.heartbeat(), true);
        }
        if let Some(est) = est {
            pilot.handle_received(now, &rx(Inbound::Estimate(est)), true);
        }
        pilot.handle_timeout(now);
        self.drain(pilot);
        if self.mode != OFFBOARD {
            // The autopilot's own hold: a stiff PD on velocity.
            self.a = -(self.v * 3.0);
        }
        let dt = PERIOD_MS as f64 * 1e-3;
        self.p += self.v * dt + self.a * (0.5 * dt * dt);
        self.v += self.a * dt;
        self.t_ms += PERIOD_MS;
        self.now_ms += PERIOD_MS;
    }

    /// `seconds` of normal flight.
    pub fn fly(&mut self, pilot: &mut Pilot, seconds: f64) {
        for _ in 0..(seconds * 1000.0 / PERIOD_MS as f64).round() as u64 {
            let est = self.estimate();
            self.step(pilot, Some(est));
        }
    }

    /// Flies until the pilot tracks (at most 10 s), then `extra` seconds more.
    pub fn engage(&mut self, pilot: &mut Pilot, extra: f64) {
        for _ in 0..500 {
            if pilot.phase() == Phase::Tracking {
                break;
            }
            self.fly(pilot, 0.02);
        }
        assert_eq!(pilot.phase(), Phase::Tracking, "engaged");
        self.fly(pilot, extra);
    }

    /// Mode commands (param2, param3) received at or after `from_ms`.
    pub fn mode_requests_since(&self, from_ms: u64) -> Vec<(f32, f32)> {
        self.commands
            .iter()
            .filter(|(t, c)| *t >= from_ms && c.command == cmd::DO_SET_MODE)
            .map(|(_, c)| (c.params[1], c.params[2]))
            .collect()
    }
}
