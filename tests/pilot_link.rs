//! The session's link behaviour over simulated time, without sockets: the heartbeat's rate
//! under jittered estimates, TIMESYNC answers, the per-link budget of paced traffic (a
//! parameter list through the vehicle, setpoints never held back), one estimate source per
//! flight, and the STATUSTEXTs a flight emits (each fits a frame or is chunked so ground
//! stations join it; the autopilot's own mode names).

use std::time::Duration;

use fxtrack::control::types::Vec3;
use fxtrack::link::messages::{
    AutopilotKind, CommandAck, CommandResult, Estimate, EstimateSource, Heartbeat, Inbound, LinkId,
    Outbound, ParamId, ParamRequest, STATUSTEXT_CHUNK, StatusText, Target, Timesync, Transmit, cmd,
};
use fxtrack::pilot::{LinkBudget, Pilot};
use fxtrack::trajectory::Trajectory;
use fxtrack::vehicle::Phase;

mod common;
use common::fake_px4::{FakePx4, OFFBOARD, pilot, rx, rx_from};

fn ms(v: u64) -> Duration {
    Duration::from_millis(v)
}

fn circle() -> Trajectory {
    Trajectory::Circle {
        radius: 2.0,
        period: 10.0,
        altitude: 1.0,
    }
}

/// Which autopilot the simulated vehicle is.
#[derive(Clone, Copy, PartialEq)]
enum Kind {
    Px4,
    ArduPilot,
}

/// A vehicle stepped every 20 ms of its own clock, its estimates arriving `jitter(k)` ms
/// after the stamp, and the pilot woken at every deadline it asks for in between: what the
/// tokio service does, on simulated time. Everything the pilot sends is kept with its
/// (caller) time.
struct Sim {
    v: FakePx4,
    kind: Kind,
    /// Estimate index.
    k: u64,
    /// Caller time of the last wake.
    now: Duration,
    sent: Vec<(Duration, Transmit)>,
    /// Estimates handed to the pilot, with their caller time.
    estimates: Vec<(Duration, Estimate)>,
    /// Extra estimates to deliver with the next tick (another stream).
    odometry_every: Option<u64>,
    lpn: bool,
    jitter: fn(u64) -> i64,
    /// Lockstep at 10x real time: estimates arrive every 2 ms of caller time and the pilot
    /// is woken only by them (its deadlines, in caller time, never come first).
    lockstep: bool,
}

impl Sim {
    fn new(kind: Kind) -> Self {
        Self {
            v: FakePx4::new(),
            kind,
            k: 0,
            now: Duration::ZERO,
            sent: vec![],
            estimates: vec![],
            odometry_every: None,
            lpn: true,
            jitter: |_| 0,
            lockstep: false,
        }
    }

    fn heartbeat(&self) -> fxtrack::link::messages::Received {
        match self.kind {
            Kind::Px4 => self.v.heartbeat(),
            Kind::ArduPilot => rx(Inbound::Heartbeat(Heartbeat {
                autopilot: AutopilotKind::ArduPilot,
                mav_type: 2,
                custom_mode: self.v.mode,
                armed: true,
                base_mode: 0x59 | 0x80,
                system_status: 4,
            })),
        }
    }

    fn engaged_mode(&self) -> u32 {
        match self.kind {
            Kind::Px4 => OFFBOARD,
            Kind::ArduPilot => 4,
        }
    }

    fn drain(&mut self, p: &mut Pilot, now: Duration) {
        while let Some(tx) = p.poll_transmit(now) {
            match &tx.message {
                Outbound::Setpoint(sp) if self.v.mode == self.engaged_mode() => {
                    self.v.a = sp.accel;
                }
                Outbound::Command(c) if c.command == cmd::DO_SET_MODE => {
                    self.v.mode = match self.kind {
                        Kind::Px4 => (c.params[1] as u32) << 16 | (c.params[2] as u32) << 24,
                        Kind::ArduPilot => c.params[1] as u32,
                    };
                    let ack = rx(Inbound::CommandAck(CommandAck {
                        command: c.command,
                        result: CommandResult::Accepted,
                    }));
                    p.handle_received(now, &ack, true);
                    let hb = self.heartbeat();
                    p.handle_received(now, &hb, true);
                }
                Outbound::Command(c) => {
                    let ack = rx(Inbound::CommandAck(CommandAck {
                        command: c.command,
                        result: CommandResult::Accepted,
                    }));
                    p.handle_received(now, &ack, true);
                }
                _ => {}
            }
            self.sent.push((now, tx));
        }
    }

    /// Wakes the pilot at `t` (timers, then transmissions).
    fn wake(&mut self, p: &mut Pilot, t: Duration) {
        self.now = self.now.max(t);
        p.handle_timeout(self.now);
        let now = self.now;
        self.drain(p, now);
    }

    /// Runs until the vehicle clock reaches `until_ms`; `extra` is called at every tick
    /// with the pilot, the caller time and the tick index, to inject frames.
    fn run(
        &mut self,
        p: &mut Pilot,
        until_ms: u64,
        mut extra: impl FnMut(&mut Pilot, Duration, u64),
    ) {
        while self.v.t_ms < until_ms {
            let arrival_ms = (self.k * 20) as i64 + 10 + (self.jitter)(self.k);
            let arrival = if self.lockstep {
                Duration::from_millis(self.k * 2)
            } else {
                Duration::from_micros((arrival_ms.max(0) as u64) * 1000)
            };
            // The pilot's own deadlines before the next arrival; a deadline that wakes it
            // without anything to do again at the same instant is a busy loop.
            let mut idle_wakes = 0;
            while let Some(due) = p.poll_timeout() {
                if due >= arrival || self.lockstep {
                    break;
                }
                let before = self.sent.len();
                let at = due.max(self.now);
                self.wake(p, at);
                if self.sent.len() == before && at == self.now {
                    idle_wakes += 1;
                    assert!(idle_wakes < 5, "busy wake at {at:?}: deadline {due:?}");
                }
            }
            self.now = self.now.max(arrival);
            let now = self.now;
            if self.v.t_ms.is_multiple_of(1000) {
                let hb = self.heartbeat();
                p.handle_received(now, &hb, true);
            }
            if self.lpn {
                let est = self.v.estimate();
                self.estimates.push((now, est));
                p.handle_received(now, &rx(Inbound::Estimate(est)), true);
            }
            if let Some(n) = self.odometry_every
                && self.k.is_multiple_of(n)
            {
                // PX4's ODOMETRY: the same state, its own stamps, slightly offset.
                let est = Estimate {
                    time_us: self.v.t_ms * 1000 + 4_000,
                    p: self.v.p + Vec3::new(0.01, 0.0, 0.0),
                    v: self.v.v,
                    source: EstimateSource::Odometry,
                };
                p.handle_received(now, &rx(Inbound::Estimate(est)), true);
            }
            extra(p, now, self.k);
            self.wake(p, now);
            if self.v.mode != self.engaged_mode() {
                self.v.a = -(self.v.v * 3.0);
            }
            let dt = 0.02;
            self.v.p += self.v.v * dt + self.v.a * (0.5 * dt * dt);
            self.v.v += self.v.a * dt;
            self.v.t_ms += 20;
            self.k += 1;
        }
    }

    fn texts(&self) -> Vec<StatusText> {
        self.sent
            .iter()
            .filter_map(|(_, t)| match &t.message {
                Outbound::StatusText(s) => Some(s.clone()),
                _ => None,
            })
            .collect()
    }
}

/// Whether `m` is paced (everything but setpoints, heartbeats and TIMESYNC answers).
fn paced(m: &Outbound) -> bool {
    !matches!(
        m,
        Outbound::Setpoint(_) | Outbound::Heartbeat(_) | Outbound::Timesync(_)
    )
}

// ---------------------------------------------------------------------------------------
// Heartbeat

#[test]
fn the_heartbeat_is_1_hz_in_real_time_under_jittered_estimates() {
    // ArduCopter SITL's estimates over TCP arrive with a jitter of about 3 ms (sd), up to
    // 8 ms: here a fixed pseudo-random pattern of -8..+8 ms.
    let mut p = pilot(Trajectory::Hover { altitude: 0.0 }, Some(120.0));
    let mut s = Sim::new(Kind::Px4);
    s.jitter = |k| {
        let x = (k.wrapping_mul(2_654_435_761) >> 7) % 17;
        x as i64 - 8
    };
    s.run(&mut p, 60_000, |_, _, _| {});
    let beats: Vec<Duration> = s
        .sent
        .iter()
        .filter(|(_, t)| matches!(t.message, Outbound::Heartbeat(_)))
        .map(|(at, _)| *at)
        .collect();
    // 60 s of caller time from the first at 0 s: 60 or 61 heartbeats, 1 s apart on average.
    let span = s.now.as_secs_f64();
    let last = beats.last().expect("heartbeats").as_secs_f64();
    let mean = last / (beats.len() - 1) as f64;
    println!(
        "{} heartbeats in {span:.2} s, mean interval {mean:.4} s",
        beats.len()
    );
    assert!(
        (0.995..=1.005).contains(&mean),
        "mean heartbeat interval {mean:.4} s (0.934 s on ArduCopter SITL before the fix)"
    );
    assert!(
        (60..=61).contains(&beats.len()),
        "{} heartbeats",
        beats.len()
    );
}

// ---------------------------------------------------------------------------------------
// TIMESYNC

#[test]
fn timesync_requests_are_answered_with_our_time_and_their_ts1() {
    let mut p = pilot(Trajectory::Hover { altitude: 0.0 }, Some(10.0));
    let mut s = Sim::new(Kind::Px4);
    let ask = |p: &mut Pilot, now, tc1: i64, target: Target| {
        let req = rx(Inbound::Timesync(Timesync {
            tc1,
            ts1: 777_000_000_123,
            target,
        }));
        p.handle_received(now, &req, true);
    };
    let all = Target {
        system: 0,
        component: 0,
    };
    s.run(&mut p, 3000, |p, now, k| match k {
        100 => ask(p, now, 0, all),
        // Answers (to someone else) and requests for another component get no answer.
        101 => ask(p, now, 5, all),
        102 => ask(
            p,
            now,
            0,
            Target {
                system: 1,
                component: 50,
            },
        ),
        103 => ask(
            p,
            now,
            0,
            Target {
                system: 1,
                component: 191,
            },
        ),
        _ => {}
    });
    let answers: Vec<(Duration, Option<LinkId>, Timesync)> = s
        .sent
        .iter()
        .filter_map(|(at, t)| match t.message {
            Outbound::Timesync(ts) => Some((*at, t.link, ts)),
            _ => None,
        })
        .collect();
    assert_eq!(answers.len(), 2, "{answers:?}");
    for (at, link, ts) in answers {
        assert_eq!(
            link,
            Some(LinkId::Vehicle),
            "answered on the request's link"
        );
        assert_eq!(ts.ts1, 777_000_000_123, "ts1 echoed");
        assert_eq!(
            ts.target,
            Target {
                system: 1,
                component: 1
            },
            "addressed to the requester"
        );
        // tc1 is fxtrack's clock in ns: the caller's time here (no lead without jitter).
        let ns = at.as_nanos() as i64;
        assert!(
            ts.tc1 >= ns && ts.tc1 < ns + 20_000_000,
            "tc1 {} at {ns}",
            ts.tc1
        );
    }
    assert_eq!(p.counts().timesync_answers, 2);
}

// ---------------------------------------------------------------------------------------
// Pacing

fn list_via_vehicle() -> fxtrack::link::messages::Received {
    // A ground station (255/190) behind the vehicle, as PX4 forwards it.
    rx_from(
        255,
        190,
        Inbound::Param(ParamRequest::List {
            target: Target {
                system: 1,
                component: 191,
            },
        }),
    )
}

#[test]
fn a_parameter_list_through_the_vehicle_is_paced_and_setpoints_never_wait() {
    let mut p = pilot(circle(), Some(20.0));
    let mut s = Sim::new(Kind::Px4);
    let mut asked = None;
    s.run(&mut p, 12_000, |p, now, k| {
        // During tracking, with 10 Hz telemetry running.
        if k == 300 {
            p.handle_received(now, &list_via_vehicle(), true);
            asked = Some(now);
        }
    });
    assert_eq!(p.phase(), Phase::Tracking);
    let asked = asked.expect("asked");
    let count = fxtrack::params::table::COUNT;
    // The list's answers (before it, fxtrack announced the values the autopilot's profile
    // changed at connect).
    let values: Vec<Duration> = s
        .sent
        .iter()
        .filter(|(at, t)| *at >= asked && matches!(t.message, Outbound::ParamValue(_)))
        .map(|(at, _)| *at)
        .collect();
    assert_eq!(values.len(), count, "every parameter once");
    let took = *values.last().expect("values") - asked;
    println!("{count} parameters in {took:?} through the vehicle link");
    // 79 at 40/s, 25 ms apart, heartbeats charged too: about 2 s (it was 0.19 s).
    assert!(took <= ms(2_500), "the list took {took:?}");
    assert!(
        took >= ms(25 * (count as u64 - 1)),
        "the list took {took:?}"
    );

    // No burst above the budget: paced messages on the vehicle link are at least 25 ms
    // apart (an immediate message in between counts), never more than 40 in any second.
    let on_vehicle: Vec<(Duration, &Outbound)> = s
        .sent
        .iter()
        .filter(|(_, t)| t.link != Some(LinkId::Gcs))
        .filter(|(_, t)| !matches!(t.message, Outbound::Setpoint(_)))
        .map(|(at, t)| (*at, &t.message))
        .collect();
    for w in on_vehicle.windows(2) {
        if paced(w[1].1) {
            assert!(
                w[1].0 - w[0].0 >= ms(25),
                "{:?} at {:?} only {:?} after {:?}",
                w[1].1,
                w[1].0,
                w[1].0 - w[0].0,
                w[0].1
            );
        }
    }
    let times: Vec<Duration> = on_vehicle
        .iter()
        .filter(|(_, m)| paced(m))
        .map(|(t, _)| *t)
        .collect();
    for (i, t) in times.iter().enumerate() {
        let n = times[i..]
            .iter()
            .take_while(|u| **u < *t + ms(1000))
            .count();
        assert!(n <= 40, "{n} paced messages in the second from {t:?}");
    }

    // A setpoint is never held back: each tracking estimate's setpoint went out at the
    // estimate's own arrival time.
    let setpoints: Vec<Duration> = s
        .sent
        .iter()
        .filter(|(_, t)| matches!(t.message, Outbound::Setpoint(_)))
        .map(|(at, _)| *at)
        .collect();
    let during_list: Vec<&Duration> = setpoints
        .iter()
        .filter(|t| **t >= asked && **t <= asked + took)
        .collect();
    let arrivals: Vec<Duration> = s
        .estimates
        .iter()
        .map(|(t, _)| *t)
        .filter(|t| *t >= asked && *t <= asked + took)
        .collect();
    assert_eq!(
        during_list.into_iter().copied().collect::<Vec<_>>(),
        arrivals,
        "one setpoint per estimate, sent when it arrived"
    );

    // Telemetry over the vehicle link fits what the budget leaves: after the list, each of
    // the five values at about 8 Hz (40/s shared equally), not the 10 Hz asked for.
    let after = asked + took + ms(500);
    let span = (s.now - after).as_secs_f64();
    for name in [
        "FXT_DHAT",
        "FXT_ENORM",
        "FXT_LAMMAX",
        "FXT_WNORM",
        "FXT_COST",
    ] {
        let n = s
            .sent
            .iter()
            .filter(|(at, _)| *at >= after)
            .filter(|(_, t)| match &t.message {
                Outbound::NamedValue(v) => v.name == name,
                Outbound::DebugVect(v) => v.name == name,
                _ => false,
            })
            .count() as f64;
        let rate = n / span;
        println!("{name} at {rate:.2} Hz on the vehicle link");
        assert!((7.0..=9.0).contains(&rate), "{name} at {rate} Hz");
    }
}

#[test]
fn in_lockstep_woken_only_by_estimates_the_budget_is_still_used_whole() {
    // The flight clock jumps 20 ms per estimate: a message due 25 ms after the last goes at
    // the next estimate, and the grid is kept, so 40 messages/s of vehicle time still go.
    let mut p = pilot(circle(), Some(20.0));
    let mut s = Sim::new(Kind::Px4);
    s.lockstep = true;
    let mut asked = None;
    s.run(&mut p, 12_000, |p, _, k| {
        if k == 300 {
            p.handle_received(Duration::from_millis(k * 2), &list_via_vehicle(), true);
            asked = Some(k * 20);
        }
    });
    // Vehicle time of each message: the tick it went out in.
    let to_vehicle = |at: &Duration| at.as_millis() as u64 / 2 * 20;
    let values: Vec<u64> = s
        .sent
        .iter()
        .filter(|(_, t)| matches!(t.message, Outbound::ParamValue(_)))
        .map(|(at, _)| to_vehicle(at))
        .filter(|at| *at >= asked.expect("asked"))
        .collect();
    assert_eq!(values.len(), fxtrack::params::table::COUNT);
    let took = values.last().expect("values") - asked.expect("asked");
    println!("lockstep: the list took {took} ms of vehicle time");
    assert!(took <= 2_500, "{took} ms");
    let paced: Vec<u64> = s
        .sent
        .iter()
        .filter(|(_, t)| paced(&t.message))
        .map(|(at, _)| to_vehicle(at))
        .collect();
    for (i, t) in paced.iter().enumerate() {
        let n = paced[i..].iter().take_while(|u| **u < t + 1000).count();
        assert!(
            n <= 41,
            "{n} paced messages in the vehicle second from {t} ms"
        );
    }
    let last_s = 11_000;
    let n = paced
        .iter()
        .filter(|t| **t >= last_s - 4000 && **t < last_s)
        .count();
    assert!(n >= 4 * 38, "{n} paced messages in 4 s of vehicle time");
}

#[test]
fn a_retried_read_is_answered_again_and_the_direct_link_goes_faster() {
    let mut p = pilot(circle(), Some(20.0));
    p.set_has_gcs(true);
    let mut s = Sim::new(Kind::Px4);
    let read = rx_from(
        255,
        190,
        Inbound::Param(ParamRequest::ReadById {
            target: Target {
                system: 1,
                component: 191,
            },
            id: ParamId::new("FXT_OBS_K1").expect("id"),
        }),
    );
    let mut gcs_list = rx_from(
        255,
        190,
        Inbound::Param(ParamRequest::List {
            target: Target {
                system: 1,
                component: 191,
            },
        }),
    );
    gcs_list.link = LinkId::Gcs;
    let mut listed = None;
    s.run(&mut p, 6_000, |p, now, k| match k {
        // The same READ twice in one tick (one answer), then again after the answer went
        // out, as a ground station retries when the answer was lost on the way.
        100 => {
            p.handle_received(now, &read, true);
            p.handle_received(now, &read, true);
        }
        150 => p.handle_received(now, &read, true),
        200 => {
            p.handle_received(now, &gcs_list, false);
            listed = Some(now);
        }
        _ => {}
    });
    let answers = s
        .sent
        .iter()
        .filter(|(_, t)| {
            t.link == Some(LinkId::Vehicle)
                && matches!(&t.message, Outbound::ParamValue(v)
                    if v.id == ParamId::new("FXT_OBS_K1").expect("id"))
        })
        .count();
    assert_eq!(answers, 2, "the retry after the answer is answered");
    let gcs: Vec<Duration> = s
        .sent
        .iter()
        .filter(|(_, t)| {
            t.link == Some(LinkId::Gcs) && matches!(t.message, Outbound::ParamValue(_))
        })
        .map(|(at, _)| *at)
        .collect();
    assert_eq!(gcs.len(), fxtrack::params::table::COUNT);
    let took = *gcs.last().expect("gcs values") - listed.expect("listed");
    assert!(took <= ms(300), "the direct link's list took {took:?}");
}

#[test]
fn an_unpaced_vehicle_link_is_a_setting() {
    let mut p = pilot(circle(), Some(20.0));
    p.set_link_budget(LinkId::Vehicle, None);
    let mut s = Sim::new(Kind::Px4);
    let mut asked = None;
    s.run(&mut p, 8_000, |p, now, k| {
        if k == 300 {
            p.handle_received(now, &list_via_vehicle(), true);
            asked = Some(now);
        }
    });
    let last = s
        .sent
        .iter()
        .filter(|(_, t)| matches!(t.message, Outbound::ParamValue(_)))
        .map(|(at, _)| *at)
        .next_back()
        .expect("values");
    assert!(last - asked.expect("asked") < ms(500), "{last:?}");
    assert!(LinkBudget::new(0.0, 1).is_none(), "0 = unpaced");
}

// ---------------------------------------------------------------------------------------
// One estimate source

#[test]
fn local_position_ned_flies_and_px4s_odometry_is_ignored() {
    let mut p = pilot(circle(), Some(8.0));
    let mut s = Sim::new(Kind::Px4);
    // LOCAL_POSITION_NED at 50 Hz and ODOMETRY on every other tick (25 Hz).
    s.odometry_every = Some(2);
    s.run(&mut p, 12_000, |_, _, _| {});
    let mut records = vec![];
    while let Some(r) = p.poll_record() {
        records.push(r);
    }
    assert_eq!(
        p.estimate_source().map(|(s, _)| s),
        Some("LOCAL_POSITION_NED")
    );
    let c = p.counts();
    assert_eq!(
        c.supervisor.duplicates, 0,
        "no second stream counted as duplicates"
    );
    assert!(c.other_source_estimates >= 290, "{c:?}");
    // The controller steps exactly on the 20 ms LOCAL_POSITION_NED grid.
    let steps: Vec<f64> = records
        .windows(2)
        .map(|w| ((w[1].t - w[0].t) * 1000.0).round())
        .collect();
    assert!(steps.iter().all(|d| *d == 20.0), "irregular steps");
    assert!(records.iter().any(|r| r.phase == "tracking"));
}

#[test]
fn odometry_alone_is_chosen_after_a_second_and_flies() {
    let mut p = pilot(circle(), Some(5.0));
    let mut s = Sim::new(Kind::Px4);
    s.lpn = false;
    s.odometry_every = Some(1);
    s.run(&mut p, 10_000, |_, _, _| {});
    assert_eq!(p.estimate_source().map(|(s, _)| s), Some("ODOMETRY"));
    assert!(
        matches!(p.phase(), Phase::Tracking | Phase::Ending | Phase::Done),
        "{:?}",
        p.phase()
    );
}

// ---------------------------------------------------------------------------------------
// STATUSTEXT

/// Every text of `texts` as a ground station assembles it, with the checks of the MAVLink 2
/// chunking rules on the way: a text of one frame has id 0; chunks share a non-zero id,
/// count `chunk_seq` up from 0, and every chunk but the last is a full 50 bytes.
fn assembled(texts: &[StatusText]) -> Vec<String> {
    let mut out: Vec<String> = vec![];
    let mut open: Option<(u16, u8, String)> = None;
    for t in texts {
        assert!(t.text.len() <= STATUSTEXT_CHUNK, "{t:?}");
        if t.id == 0 {
            assert!(open.is_none(), "a text inside chunks: {t:?}");
            assert_eq!(t.chunk_seq, 0);
            out.push(t.text.clone());
            continue;
        }
        let (id, seq, mut text) = open.take().unwrap_or((t.id, 0, String::new()));
        assert_eq!((t.id, t.chunk_seq), (id, seq), "{t:?}");
        text.push_str(&t.text);
        if t.text.len() < STATUSTEXT_CHUNK {
            out.push(text);
        } else {
            open = Some((id, seq + 1, text));
        }
    }
    assert!(open.is_none(), "unterminated: {open:?}");
    out
}

#[test]
fn every_text_of_a_px4_flight_fits_and_names_offboard() {
    let mut p = pilot(circle(), Some(6.0));
    let mut s = Sim::new(Kind::Px4);
    s.run(&mut p, 15_000, |_, _, _| {});
    assert_eq!(p.phase(), Phase::Done);
    let texts = s.texts();
    let all = assembled(&texts);
    println!("{all:#?}");
    assert!(
        texts.iter().all(|t| t.id == 0),
        "all fit one frame: {texts:?}"
    );
    assert!(all.iter().any(|t| t.contains("OFFBOARD")), "{all:?}");
    assert!(all.iter().all(|t| !t.contains("offboard")), "{all:?}");
}

#[test]
fn every_text_of_an_ardupilot_flight_fits_and_names_guided() {
    let mut p = pilot(circle(), Some(60.0));
    let mut s = Sim::new(Kind::ArduPilot);
    s.v.mode = 5; // LOITER
    let mut released = false;
    s.run(&mut p, 15_000, |p, now, _| {
        // Once engaged, the pilot takes the vehicle back to LOITER.
        if !released && p.phase() == Phase::Tracking && p.counts().setpoints > 100 {
            released = true;
            s_mode_loiter(p, now);
        }
    });
    assert!(released, "never engaged: {:?}", p.phase());
    assert_eq!(p.phase(), Phase::Released);
    let texts = s.texts();
    let all = assembled(&texts);
    println!("{all:#?}");
    assert!(
        texts.iter().all(|t| t.id == 0),
        "all fit one frame: {texts:?}"
    );
    assert!(all.iter().any(|t| t.contains("GUIDED")), "{all:?}");
    assert!(
        all.iter().all(|t| !t.to_lowercase().contains("offboard")),
        "offboard said on ArduPilot: {all:?}"
    );
    assert!(
        all.iter().any(|t| t.contains("left GUIDED for LOITER")),
        "{all:?}"
    );
}

/// An ArduPilot heartbeat in LOITER, as if the pilot at the sticks switched.
fn s_mode_loiter(p: &mut Pilot, now: Duration) {
    let hb = rx(Inbound::Heartbeat(Heartbeat {
        autopilot: AutopilotKind::ArduPilot,
        mav_type: 2,
        custom_mode: 5,
        armed: true,
        base_mode: 0xd9,
        system_status: 4,
    }));
    p.handle_received(now, &hb, true);
}

#[test]
fn a_long_text_is_chunked_so_ground_stations_join_it() {
    // A PARAM_SET that the controller vetoes produces a text of the controller's reason,
    // of any length; here a rejection through the parameter server.
    let mut p = pilot(circle(), Some(60.0));
    let mut s = Sim::new(Kind::Px4);
    let set = rx_from(
        255,
        190,
        Inbound::Param(ParamRequest::Set {
            target: Target {
                system: 1,
                component: 191,
            },
            id: ParamId::new("FXT_NO_SUCH_PARAMETER_X").unwrap_or(ParamId(*b"FXT_NO_SUCH_PARA")),
            value: 1.0,
            ty: fxtrack::link::messages::ParamType::Real32,
        }),
    );
    s.run(&mut p, 3_000, |p, now, k| {
        if k == 50 {
            p.handle_received(now, &set, true);
        }
    });
    let all = assembled(&s.texts());
    assert!(
        all.iter().any(|t| t.contains("FXT_NO_SUCH_PARA")),
        "{all:?}"
    );
    // Chunks from the sender itself: a long text splits between words.
    let long = "fxtrack: failsafe: controller error: the observer gain matrix is not \
                positive definite after the update";
    let chunks = StatusText::chunks(fxtrack::link::messages::Severity::Warning, long, 7);
    assert!(chunks.len() > 1);
    let joined = assembled(&chunks);
    assert_eq!(joined.len(), 1);
    assert_eq!(
        joined[0].split_whitespace().collect::<Vec<_>>(),
        long.split_whitespace().collect::<Vec<_>>()
    );
    for c in &chunks[..chunks.len() - 1] {
        let words: Vec<&str> = c.text.split_whitespace().collect();
        let last = words.last().expect("words");
        assert!(
            long.contains(&format!("{last} ")),
            "{last:?} split: {chunks:?}"
        );
    }
}
