//! The session's periodic and informational output: the companion HEARTBEAT (1 Hz from the
//! first tick), live controller telemetry to ground stations (`telemetry_rate`), and the
//! chunked STATUSTEXTs of phase changes and warnings.
//!
//! Both periodic timers keep their grid when woken late ([`next_tick`]): in lockstep the
//! session is woken one estimate at a time, and rescheduling from the waking time would
//! slow the rate by up to a step per tick.

use std::time::Duration;

use crate::control::types::StepOutput;
use crate::link::messages::{
    CompanionHeartbeat, DebugVect, NamedValue, Outbound, Severity, StatusText, Transmit,
};
use crate::vehicle::Phase;

use super::outbox::Outbox;

/// The heartbeat period.
const HEARTBEAT_PERIOD: Duration = Duration::from_secs(1);

/// The next tick of a periodic timer that was due at `due` and ran at `now`: on the grid of
/// `due` (so waking late, as in lockstep where time advances one estimate at a time, does not
/// slow the rate), or one period from `now` after a gap (no burst to catch up).
pub fn next_tick(due: Duration, period: Duration, now: Duration) -> Duration {
    let next = due + period;
    if next > now { next } else { now + period }
}

/// The heartbeat's MAV_STATE in `phase`: CRITICAL in failsafe, ACTIVE while streaming,
/// STANDBY otherwise.
fn system_status(phase: Phase) -> u8 {
    match phase {
        Phase::Failsafe => 5,
        p if p.streams() => 4,
        _ => 3,
    }
}

/// The heartbeat and telemetry timers, the last controller output, and the STATUSTEXT ids.
#[derive(Debug, Default)]
pub struct Telemetry {
    next_heartbeat: Duration,
    next_telemetry: Duration,
    /// The last controller output and its vehicle time, us.
    last: Option<(StepOutput, u64)>,
    /// Id of the last chunked STATUSTEXT.
    status_id: u16,
}

impl Telemetry {
    /// The controller produced `out` for the estimate stamped `time_us`.
    pub fn record(&mut self, out: StepOutput, time_us: u64) {
        self.last = Some((out, time_us));
    }

    /// Queues `text` as STATUSTEXT chunks sharing a new id.
    pub fn status(&mut self, severity: Severity, text: &str, out: &mut Outbox) {
        // Chunk ids 1..=32767 are the pilot's, the parameter server's lie above.
        self.status_id = self.status_id % 0x7fff + 1;
        for chunk in StatusText::chunks(severity, text, self.status_id) {
            out.push(Transmit {
                link: None,
                message: Outbound::StatusText(chunk),
            });
        }
    }

    /// Queues what is due at flight time `now`: the heartbeat (its status from `phase`),
    /// then the telemetry at `rate` Hz (0: off).
    pub fn tick(&mut self, now: Duration, phase: Phase, rate: f64, out: &mut Outbox) {
        if now >= self.next_heartbeat {
            self.next_heartbeat = next_tick(self.next_heartbeat, HEARTBEAT_PERIOD, now);
            // From the first tick on, whether or not the vehicle is known yet: a vehicle
            // that listens (a `udpin` endpoint, a mavlink-router server) sends nothing until
            // it has heard someone, so waiting for its HEARTBEAT first would wait forever.
            // MAVSDK and MAVROS heartbeat at once too. Until the vehicle is identified the
            // links stamp a provisional system id ([`super::PROVISIONAL_SYSTEM_ID`]).
            out.push_immediate(Transmit {
                link: None,
                message: Outbound::Heartbeat(CompanionHeartbeat {
                    system_status: system_status(phase),
                }),
            });
        }
        if rate > 0.0 && now >= self.next_telemetry {
            self.next_telemetry = next_tick(
                self.next_telemetry,
                Duration::from_secs_f64(1.0 / rate),
                now,
            );
            self.telemetry(out);
        }
    }

    fn telemetry(&self, out: &mut Outbox) {
        let Some((o, time_us)) = self.last else {
            return;
        };
        let time_boot_ms = (time_us / 1000) as u32;
        let d = o.delta_hat;
        out.push(Transmit {
            link: None,
            message: Outbound::DebugVect(DebugVect {
                time_usec: time_us,
                name: "FXT_DHAT",
                value: [d.x as f32, d.y as f32, d.z as f32],
            }),
        });
        let lam = o.lambda1.max().max(o.lambda2.max());
        for (name, value) in [
            ("FXT_ENORM", o.e.norm()),
            ("FXT_LAMMAX", lam),
            ("FXT_WNORM", o.w.norm()),
            ("FXT_COST", o.cost),
        ] {
            out.push(Transmit {
                link: None,
                message: Outbound::NamedValue(NamedValue {
                    time_boot_ms,
                    name,
                    value: value as f32,
                }),
            });
        }
    }

    /// The earliest periodic deadline, flight time (telemetry only when `rate > 0`).
    pub fn deadline(&self, rate: f64) -> Duration {
        if rate > 0.0 {
            self.next_heartbeat.min(self.next_telemetry)
        } else {
            self.next_heartbeat
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    fn output() -> StepOutput {
        use crate::control::types::{Vec3, Vec6, Weights};
        StepOutput {
            u: Vec3::zeros(),
            u_unlimited: Vec3::zeros(),
            limited: false,
            e: Vec6::zeros(),
            delta_hat: Vec3::new(0.5, 0.0, 0.0),
            lambda1: Vec6::zeros(),
            lambda2: Vec6::zeros(),
            u_f: Vec3::zeros(),
            u_q: Vec3::zeros(),
            v_q: Vec3::zeros(),
            w: Weights::default(),
            value: 0.0,
            cost: 0.0,
            cost_e: 0.0,
            cost_v: 0.0,
        }
    }

    /// Everything the outbox holds, whatever the budget (unpaced).
    fn drain(o: &mut Outbox) -> Vec<Outbound> {
        o.pacers_mut()
            .set_budget(crate::link::messages::LinkId::Vehicle, None);
        std::iter::from_fn(|| {
            o.pop(Duration::ZERO)
                .or_else(|| o.pop_telemetry(Duration::ZERO))
        })
        .map(|t| t.message)
        .collect()
    }

    #[test]
    fn periodic_timers_keep_their_grid_when_woken_late() {
        // Due at 1000 ms, run at 1019 ms (the next 20 ms estimate): the next tick stays at
        // 1100 ms, so ten ticks still take one second.
        assert_eq!(next_tick(ms(1000), ms(100), ms(1019)), ms(1100));
        // Estimates every 30 ms for one second: ten 0.1 s ticks (now + period would give
        // nine, each one late by up to a step).
        let mut due = ms(0);
        let mut ticks = 0;
        for step in 0..34u64 {
            let now = ms(step * 30);
            if now >= due {
                due = next_tick(due, ms(100), now);
                ticks += 1;
            }
        }
        assert_eq!(ticks, 10);
    }

    #[test]
    fn a_periodic_timer_does_not_burst_after_a_gap() {
        assert_eq!(next_tick(ms(1000), ms(100), ms(1500)), ms(1600));
    }

    #[test]
    fn heartbeats_from_the_first_tick_telemetry_once_there_is_output() {
        let mut t = Telemetry::default();
        let mut o = Outbox::default();
        t.tick(ms(0), Phase::WaitVehicle, 10.0, &mut o);
        assert_eq!(
            drain(&mut o),
            [Outbound::Heartbeat(CompanionHeartbeat { system_status: 3 })],
            "no telemetry before the controller ran"
        );
        assert_eq!(t.deadline(10.0), ms(100));
        assert_eq!(t.deadline(0.0), ms(1000));
        t.record(output(), 2_500_000);
        t.tick(ms(100), Phase::Tracking, 10.0, &mut o);
        let out = drain(&mut o);
        assert_eq!(out.len(), 5, "{out:?}");
        assert!(matches!(
            out[0],
            Outbound::DebugVect(DebugVect {
                time_usec: 2_500_000,
                name: "FXT_DHAT",
                ..
            })
        ));
        t.tick(ms(1000), Phase::Tracking, 0.0, &mut o);
        assert_eq!(
            drain(&mut o),
            [Outbound::Heartbeat(CompanionHeartbeat { system_status: 4 })],
            "telemetry off at rate 0"
        );
        t.tick(ms(2000), Phase::Failsafe, 0.0, &mut o);
        assert_eq!(
            drain(&mut o),
            [Outbound::Heartbeat(CompanionHeartbeat { system_status: 5 })]
        );
    }

    #[test]
    fn status_texts_take_fresh_ids_in_the_pilots_range() {
        let mut t = Telemetry {
            status_id: 0x7fff,
            ..Telemetry::default()
        };
        let mut o = Outbox::default();
        t.status(Severity::Info, "a", &mut o);
        t.status(Severity::Info, &"x".repeat(120), &mut o);
        let ids: Vec<u16> = drain(&mut o)
            .into_iter()
            .map(|m| match m {
                Outbound::StatusText(s) => s.id,
                other => panic!("{other:?}"),
            })
            .collect();
        assert_eq!(
            ids,
            [0, 2, 2, 2],
            "a short text has id 0; ids wrap below the server's 0x8000 range"
        );
    }
}
