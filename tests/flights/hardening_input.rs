//! Hardening against bad input (issue: hardening): estimate faults through the sans-IO pilot
//! with explicit time, a proptest fuzz of the inbound decode and pilot path, and hostile
//! traffic aimed at fxtrack's vehicle port while it flies the paper trajectory in SITL.

use crate::common;

use crate::common::fake_px4::{FakePx4, OFFBOARD, PERIOD_MS, pilot, rx_from};
use fxtrack::control::types::Vec3;
use fxtrack::link::messages::{Estimate, Inbound};
use fxtrack::params::Settings;
use fxtrack::pilot::Pilot;
use fxtrack::trajectory::Trajectory;
use fxtrack::vehicle::Phase;

// ---------------------------------------------------------------------------------------
// Estimate faults, one rule of the supervisor each.
// ---------------------------------------------------------------------------------------

/// A pilot tracking a hover, one second after engagement.
fn tracking() -> (Pilot, FakePx4) {
    let mut p = pilot(Trajectory::Hover { altitude: 0.0 }, None);
    let mut v = FakePx4::new();
    v.engage(&mut p, 1.0);
    (p, v)
}

/// Every setpoint the vehicle received is finite and within the flight limits.
fn assert_setpoints_within_limits(v: &FakePx4) {
    let c = Settings::flight().controller;
    for (t, a) in &v.setpoints {
        if let Some(why) = common::limit_violation(a, &c.limits, c.model.gravity, 1e-9) {
            panic!("setpoint at {t} ms: {why}");
        }
    }
}

/// True if the pilot commanded Hold (PX4 AUTO.LOITER) at or after `from_ms`.
fn hold_requested_since(v: &FakePx4, from_ms: u64) -> bool {
    v.mode_requests_since(from_ms)
        .iter()
        .any(|&(main, sub)| main == 4.0 && sub == 3.0)
}

#[test]
fn nan_inf_and_huge_estimates_are_rejected_one_by_one() {
    type Mutation = fn(&mut Estimate);
    let cases: [(&str, Mutation, bool); 6] = [
        ("NaN position", |e| e.p.x = f64::NAN, true),
        ("NaN velocity", |e| e.v.y = f64::NAN, true),
        ("+inf velocity", |e| e.v.z = f64::INFINITY, true),
        ("-inf position", |e| e.p.z = f64::NEG_INFINITY, true),
        ("1e30 position", |e| e.p.y = 1e30, false),
        ("1e30 speed", |e| e.v.x = 1e30, false),
    ];
    for (name, mutate, non_finite) in cases {
        let (mut p, mut v) = tracking();
        let before = v.setpoints.len();
        let mut est = v.estimate();
        mutate(&mut est);
        v.step(&mut p, Some(est));
        assert_eq!(v.setpoints.len(), before, "a setpoint answered the {name}");
        let s = p.counts().supervisor;
        let (counted, other) = if non_finite {
            (s.non_finite, s.implausible)
        } else {
            (s.implausible, s.non_finite)
        };
        assert_eq!((counted, other), (1, 0), "{name}: {s:?}");
        // One bad estimate is not a failsafe: tracking goes on.
        v.fly(&mut p, 2.0);
        assert_eq!(p.phase(), Phase::Tracking, "{name}");
        assert_eq!(v.setpoints.len(), before + 100, "{name}");
        assert_setpoints_within_limits(&v);
    }
}

#[test]
fn invalid_estimates_in_a_row_fail_safe_to_hold_and_never_resume() {
    let (mut p, mut v) = tracking();
    let limit = Settings::flight().flight.invalid_limit;
    assert_eq!(limit, 5);
    let start = v.now_ms;
    let sent = v.setpoints.len();
    for k in 0..limit {
        assert_eq!(p.phase(), Phase::Tracking, "after {k} invalid estimates");
        let mut est = v.estimate();
        est.v.x = f64::NAN;
        v.step(&mut p, Some(est));
    }
    assert_eq!(p.phase(), Phase::Failsafe);
    assert!(hold_requested_since(&v, start), "{:?}", v.commands);
    assert_eq!(
        v.setpoints.len(),
        sent,
        "no setpoint after the first invalid one"
    );
    // Valid estimates again: no setpoint, no OFFBOARD request, the failsafe stays.
    v.fly(&mut p, 5.0);
    assert_eq!(p.phase(), Phase::Failsafe);
    assert_eq!(v.setpoints.len(), sent);
    assert!(
        v.mode_requests_since(start)
            .iter()
            .all(|&(main, _)| main != 6.0),
        "OFFBOARD requested again: {:?}",
        v.mode_requests_since(start)
    );
    assert_eq!(p.counts().supervisor.non_finite, u64::from(limit));
}

#[test]
fn time_going_backwards_is_rejected_and_a_reset_vehicle_clock_fails_safe() {
    let (mut p, mut v) = tracking();
    let before = v.setpoints.len();
    let mut est = v.estimate();
    est.time_us -= 1_000_000;
    v.step(&mut p, Some(est));
    assert_eq!(v.setpoints.len(), before);
    assert_eq!(p.counts().supervisor.time_backwards, 1);
    v.fly(&mut p, 1.0);
    assert_eq!(
        p.phase(),
        Phase::Tracking,
        "one backwards stamp is not a failsafe"
    );

    // The vehicle's clock restarts at 0 (a reboot that kept the estimate going).
    let start = v.now_ms;
    v.t_ms = 0;
    v.fly(&mut p, 1.0);
    assert_eq!(p.phase(), Phase::Failsafe);
    let limit = u64::from(Settings::flight().flight.invalid_limit);
    assert!(p.counts().supervisor.time_backwards > limit);
    assert!(hold_requested_since(&v, start));
    let streamed: Vec<_> = v.setpoints.iter().filter(|(t, _)| *t >= start).collect();
    assert!(
        streamed.is_empty(),
        "setpoints after the reset: {streamed:?}"
    );
}

#[test]
fn duplicate_stamps_are_ignored_without_counting_against_the_vehicle() {
    let (mut p, mut v) = tracking();
    let before = v.setpoints.len();
    let limit = Settings::flight().flight.invalid_limit;
    for _ in 0..50 {
        // Every estimate arrives three times in its period (a duplicating link).
        let est = v.estimate();
        let now = v.now();
        for _ in 0..2 {
            p.handle_received(now, &common::fake_px4::rx(Inbound::Estimate(est)), true);
        }
        v.step(&mut p, Some(est));
    }
    assert_eq!(p.phase(), Phase::Tracking);
    assert_eq!(p.counts().supervisor.duplicates, 100);
    assert!(
        100 > u64::from(limit),
        "more duplicates than the invalid limit"
    );
    assert_eq!(
        v.setpoints.len(),
        before + 50,
        "one setpoint per fresh estimate"
    );
    assert_setpoints_within_limits(&v);
}

#[test]
fn a_forward_gap_in_vehicle_time_is_accepted_with_dt_clamped() {
    let (mut p, mut v) = tracking();
    let before = v.setpoints.len();
    // The vehicle's clock skips 0.5 s (its estimator stalled); fxtrack's clock does not.
    v.t_ms += 500;
    v.fly(&mut p, 2.0);
    let s = p.counts().supervisor;
    assert_eq!(s.gaps, 1, "{s:?}");
    assert_eq!(s.time_backwards + s.jumps + s.non_finite, 0, "{s:?}");
    assert_eq!(p.phase(), Phase::Tracking);
    assert_eq!(v.setpoints.len(), before + 100);
    assert_setpoints_within_limits(&v);
}

#[test]
fn a_single_far_future_stamp_is_rejected_and_the_flight_goes_on() {
    let (mut p, mut v) = tracking();
    let before = v.setpoints.len();
    // One estimate stamped an hour ahead, then the clock carries on as before. While in
    // control a step over 1 s cannot be a genuine gap (staleness trips first), so the glitch
    // is rejected as a time jump: it neither jumps the trajectory's time nor the flight
    // clock, and the next estimates are accepted as usual.
    let mut est = v.estimate();
    est.time_us += 3_600_000_000;
    v.step(&mut p, Some(est));
    assert_eq!(p.counts().supervisor.time_jumps, 1);
    assert_eq!(p.counts().supervisor.gaps, 0);
    assert_eq!(v.setpoints.len(), before, "no setpoint answers the glitch");
    v.fly(&mut p, 1.0);
    assert_eq!(p.phase(), Phase::Tracking);
    assert_eq!(p.counts().supervisor.time_backwards, 0);
    assert!(v.setpoints.len() >= before + 49);
    assert_setpoints_within_limits(&v);
}

#[test]
fn a_position_jump_is_rejected_and_an_estimator_reset_fails_safe() {
    let (mut p, mut v) = tracking();
    let max_jump = Settings::flight().flight.max_jump;
    let before = v.setpoints.len();
    let mut est = v.estimate();
    est.p.x += 2.0 * max_jump;
    v.step(&mut p, Some(est));
    assert_eq!(v.setpoints.len(), before);
    assert_eq!(p.counts().supervisor.jumps, 1);
    v.fly(&mut p, 1.0);
    assert_eq!(p.phase(), Phase::Tracking);

    // An estimator reset moves the published position for good: the failsafe ends offboard
    // control rather than yanking the vehicle to the new origin.
    let start = v.now_ms;
    v.p += Vec3::new(0.0, 2.0 * max_jump, 0.0);
    v.fly(&mut p, 0.2);
    assert_eq!(p.phase(), Phase::Failsafe);
    assert!(hold_requested_since(&v, start));
    assert_setpoints_within_limits(&v);
}

#[test]
fn estimates_of_another_system_behind_the_vehicle_address_change_nothing() {
    // A router forwarding two vehicles over one address: the other one's clock is 100 s
    // ahead and it is 50 m away. Its estimates must be ignored, timers included.
    let (mut p, mut v) = tracking();
    let before = v.setpoints.len();
    for k in 0..100u64 {
        let now = v.now();
        let other = Estimate {
            time_us: (v.t_ms + 100_000 + k * PERIOD_MS) * 1000,
            p: Vec3::new(50.0, 0.0, -10.0),
            v: Vec3::zeros(),
            source: fxtrack::link::messages::EstimateSource::LocalPositionNed,
        };
        p.handle_received(now, &rx_from(2, 1, Inbound::Estimate(other)), true);
        // The service runs any timer that became due before it waits again.
        if p.poll_timeout().is_some_and(|d| d <= now) {
            p.handle_timeout(now);
        }
        v.fly(&mut p, 0.02);
    }
    assert_eq!(p.counts().foreign_estimates, 100);
    assert_eq!(p.phase(), Phase::Tracking, "{:?}", p.counts());
    assert_eq!(v.setpoints.len(), before + 100);
    assert_eq!(v.mode, OFFBOARD);
}

// ---------------------------------------------------------------------------------------
// Fuzz of the inbound path: framer -> codec -> pilot (proptest; `cargo fuzz` needs nightly).
// ---------------------------------------------------------------------------------------

mod fuzz {
    use std::sync::OnceLock;

    use proptest::prelude::*;

    use super::*;
    use crate::common::frames::{Mutation, corpus, decode_datagram, mutate};
    use fxtrack::link::codec::{FrameIdentity, encode_frame};
    use fxtrack::link::messages::{LinkId, Outbound};
    use fxtrack::link::stats::Rejected;

    fn seeds() -> &'static [Vec<u8>] {
        static SEEDS: OnceLock<Vec<Vec<u8>>> = OnceLock::new();
        SEEDS.get_or_init(corpus)
    }

    /// Where a datagram comes from.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    enum Source {
        /// The locked vehicle address (worst case: the vehicle itself sends garbage).
        Vehicle,
        /// Any other address on the vehicle link.
        Stranger,
        /// fxtrack's own ground-station link.
        Gcs,
    }

    #[derive(Debug, Clone)]
    enum Datagram {
        Noise(Vec<u8>),
        Mutated {
            seed: prop::sample::Index,
            mutations: Vec<Mutation>,
            copies: usize,
        },
    }

    impl Datagram {
        fn bytes(&self) -> Vec<u8> {
            match self {
                Datagram::Noise(b) => b.clone(),
                Datagram::Mutated {
                    seed,
                    mutations,
                    copies,
                } => {
                    let mut frame = seed.get(seeds()).clone();
                    for m in mutations {
                        mutate(&mut frame, *m);
                    }
                    frame.repeat(*copies)
                }
            }
        }
    }

    fn mutation() -> impl Strategy<Value = Mutation> {
        prop_oneof![
            (any::<usize>(), any::<u8>()).prop_map(|(at, bit)| Mutation::Flip { at, bit }),
            (any::<usize>(), any::<u8>()).prop_map(|(at, value)| Mutation::Set { at, value }),
            (any::<usize>(), any::<usize>()).prop_map(|(at, which)| Mutation::Field { at, which }),
            any::<usize>().prop_map(|len| Mutation::Truncate { len }),
            (any::<usize>(), any::<u8>()).prop_map(|(n, value)| Mutation::Extend { n, value }),
            any::<u8>().prop_map(|value| Mutation::Length { value }),
            Just(Mutation::FixCrc),
        ]
    }

    fn datagram() -> impl Strategy<Value = Datagram> {
        let noise = prop::collection::vec(
            prop_oneof![8 => any::<u8>(), 1 => Just(0xFDu8), 1 => Just(0xFEu8)],
            0..300,
        )
        .prop_map(Datagram::Noise);
        let mutated = (
            any::<prop::sample::Index>(),
            prop::collection::vec(mutation(), 0..4),
            1usize..4,
        )
            .prop_map(|(seed, mutations, copies)| Datagram::Mutated {
                seed,
                mutations,
                copies,
            });
        prop_oneof![1 => noise, 4 => mutated]
    }

    fn source() -> impl Strategy<Value = Source> {
        prop_oneof![
            2 => Just(Source::Vehicle),
            2 => Just(Source::Stranger),
            1 => Just(Source::Gcs),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 400, failure_persistence: None, ..ProptestConfig::default() })]

        /// Random and mutated frames, interleaved with a normal flight, never panic, never
        /// yield a non-finite or out-of-limit setpoint, and never move a session that a
        /// stranger's frame reaches; once the session is over no setpoint leaves.
        #[test]
        fn fuzzed_frames_never_panic_nor_yield_bad_setpoints(
            traffic in prop::collection::vec((datagram(), source()), 1..40)
        ) {
            let (mut p, mut v) = tracking();
            let mut rejected = Rejected::default();
            for (d, src) in &traffic {
                let link = if *src == Source::Gcs { LinkId::Gcs } else { LinkId::Vehicle };
                let frames = decode_datagram(&d.bytes(), link, &mut rejected);
                let (phase, changes) = (p.phase(), p.counts().param_changes);
                for rx in &frames {
                    p.handle_received(v.now(), rx, *src == Source::Vehicle);
                }
                if *src == Source::Stranger {
                    prop_assert_eq!(p.phase(), phase, "a stranger moved the session");
                    prop_assert_eq!(p.counts().param_changes, changes, "a stranger changed a parameter");
                }
                let was_final = p.phase().is_final();
                let before = v.setpoints.len();
                let est = v.estimate();
                v.step(&mut p, Some(est));
                let cfg = *p.controller().config();
                for (t, a) in &v.setpoints[before..] {
                    prop_assert!(a.iter().all(|x| x.is_finite()), "non-finite setpoint {:?}", a);
                    if cfg.limits.enabled {
                        let why = common::limit_violation(a, &cfg.limits, cfg.model.gravity, 1e-9);
                        prop_assert!(why.is_none(), "setpoint at {} ms: {:?}", t, why);
                    }
                }
                if was_final {
                    prop_assert_eq!(v.setpoints.len(), before, "setpoint after the session ended");
                }
            }
            // Everything else the pilot sent encodes (no non-finite command, no bad text).
            let id = FrameIdentity { system_id: 1, component_id: 191, sequence: 0 };
            for m in &v.others {
                prop_assert!(encode_frame(m, id, None).is_ok(), "{:?}", m);
            }
            for (_, c) in &v.commands {
                prop_assert!(encode_frame(&Outbound::Command(*c), id, None).is_ok(), "{:?}", c);
            }
        }

        /// Long random byte strings, salted with start markers, through the framer alone.
        #[test]
        fn random_bytes_through_the_framer(
            bytes in prop::collection::vec(
                prop_oneof![6 => any::<u8>(), 1 => Just(0xFDu8), 1 => Just(0xFEu8)],
                0..4096,
            )
        ) {
            let mut rejected = Rejected::default();
            let frames = decode_datagram(&bytes, LinkId::Vehicle, &mut rejected);
            // Without a valid CRC nothing gets through: 16 bits make a random hit rare, and
            // each one must still decode to a real message (checked by decode_datagram).
            prop_assert!(frames.len() <= bytes.len() / 12 + 1);
        }
    }
}

// ---------------------------------------------------------------------------------------
// Hostile traffic at fxtrack's vehicle port during a SITL flight.
// ---------------------------------------------------------------------------------------

mod hostile {
    use std::collections::BTreeMap;
    use std::net::{SocketAddr, UdpSocket};
    use std::path::Path;
    use std::time::{Duration, Instant};

    use mavlink::dialects::ardupilotmega::{
        MavAutopilot, MavCmd, MavParamType, MavResult, MavType,
    };

    use crate::common::Flight;
    use crate::common::frames::{
        Mutation, PX4_HOLD, PX4_OFFBOARD, PX4_POSCTL, SPECIAL_F32, command_ack, command_long,
        corpus, decode_datagram, heartbeat, local_position, mutate, odometry, param_set,
        px4_heartbeat, v1, v2,
    };
    use fxtrack::link::messages::LinkId;
    use fxtrack::link::stats::Rejected;

    use super::*;

    /// A seeded xorshift64* generator: the traffic is reproducible from the seed.
    pub struct Rng(u64);

    impl Rng {
        pub fn new(seed: u64) -> Self {
            Self(seed.max(1))
        }

        pub fn next(&mut self) -> u64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
        }

        pub fn below(&mut self, n: usize) -> usize {
            (self.next() % n.max(1) as u64) as usize
        }

        fn byte(&mut self) -> u8 {
            self.next() as u8
        }

        fn f32_in(&mut self, lo: f32, hi: f32) -> f32 {
            lo + (hi - lo) * ((self.next() >> 40) as f32 / (1u64 << 24) as f32)
        }

        fn special(&mut self) -> f32 {
            SPECIAL_F32[self.below(SPECIAL_F32.len())]
        }
    }

    /// The kinds of hostile datagram, with their share of the traffic (per mille).
    pub const KINDS: [(&str, u32); 10] = [
        ("noise", 100),
        ("truncated", 100),
        ("bad_crc", 100),
        ("wrong_length", 80),
        ("unknown_id", 80),
        ("mavlink1", 80),
        ("extreme_fields", 120),
        ("foreign_system", 100),
        ("spoofer", 210),
        ("packed", 30),
    ];

    /// Socket index of the spoofer (the others are plain strangers).
    pub const SPOOFER: usize = 3;

    /// Builds hostile datagrams.
    pub struct Hostile {
        rng: Rng,
        corpus: Vec<Vec<u8>>,
        seq: u8,
    }

    impl Hostile {
        pub fn new(seed: u64) -> Self {
            Self {
                rng: Rng::new(seed),
                corpus: corpus(),
                seq: 0,
            }
        }

        fn seed_frame(&mut self) -> Vec<u8> {
            self.corpus[self.rng.below(self.corpus.len())].clone()
        }

        fn seq(&mut self) -> u8 {
            self.seq = self.seq.wrapping_add(1);
            self.seq
        }

        /// One datagram: (kind, socket index, bytes).
        pub fn datagram(&mut self) -> (&'static str, usize, Vec<u8>) {
            let mut pick = self.rng.below(1000) as u32;
            let kind = KINDS
                .iter()
                .find(|(_, share)| {
                    if pick < *share {
                        true
                    } else {
                        pick -= share;
                        false
                    }
                })
                .map_or("noise", |(k, _)| *k);
            let socket = if kind == "spoofer" {
                SPOOFER
            } else {
                self.rng.below(SPOOFER)
            };
            let r = &mut self.rng;
            let bytes = match kind {
                "noise" => {
                    let n = r.below(300);
                    (0..n)
                        .map(|_| match r.below(10) {
                            0 => 0xFD,
                            1 => 0xFE,
                            _ => r.byte(),
                        })
                        .collect()
                }
                "truncated" => {
                    let mut f = self.seed_frame();
                    let len = f.len();
                    mutate(
                        &mut f,
                        Mutation::Truncate {
                            len: 1 + self.rng.below(len - 1),
                        },
                    );
                    f
                }
                "bad_crc" => {
                    let mut f = self.seed_frame();
                    let at = 1 + self.rng.below(f.len() - 1);
                    let bit = self.rng.byte();
                    mutate(&mut f, Mutation::Flip { at, bit });
                    f
                }
                "wrong_length" => {
                    let mut f = self.seed_frame();
                    let value = self.rng.byte();
                    mutate(&mut f, Mutation::Length { value });
                    if self.rng.below(2) == 0 {
                        mutate(&mut f, Mutation::FixCrc);
                    }
                    f
                }
                "unknown_id" => {
                    // MAVLink 2 header with an id the dialect does not define.
                    let len = self.rng.below(40) as u8;
                    let id = 40_000 + self.rng.below(20_000) as u32;
                    let mut f = vec![0xFD, len, 0, 0, self.seq(), 1, 1];
                    f.extend_from_slice(&id.to_le_bytes()[..3]);
                    f.extend((0..usize::from(len) + 2).map(|_| self.rng.byte()));
                    f
                }
                "mavlink1" => {
                    let p = [r.f32_in(-20.0, 20.0), r.f32_in(-20.0, 20.0), -10.0];
                    let t = r.next() as u32;
                    let msg = match r.below(3) {
                        0 => px4_heartbeat(PX4_POSCTL, true),
                        1 => local_position(t, p, [0.0; 3]),
                        _ => px4_heartbeat(PX4_OFFBOARD, false),
                    };
                    let sys = if r.below(2) == 0 { 1 } else { r.byte() };
                    v1(&msg, sys, 1, r.byte())
                }
                "extreme_fields" => {
                    let sys = if r.below(2) == 0 { 1 } else { r.byte() };
                    let s = [r.special(), r.special(), r.special()];
                    let msg = match r.below(5) {
                        0 => local_position(r.next() as u32, s, [r.special(), 0.0, 0.0]),
                        1 => odometry(r.next(), s, [r.special(), 0.0, 0.0, 0.0]),
                        2 => param_set(
                            1,
                            191,
                            [
                                "FXT_LIM_A_H",
                                "FXT_OBS_K2",
                                "FXT_FS_STALE_T",
                                "FXT_TLM_RATE",
                            ][r.below(4)],
                            s[0],
                            MavParamType::MAV_PARAM_TYPE_REAL32,
                        ),
                        3 => command_long(
                            MavCmd::MAV_CMD_DO_SET_MODE,
                            1,
                            191,
                            [s[0], s[1], s[2], 0.0, 0.0, 0.0, 0.0],
                        ),
                        _ => {
                            let mut f = self.seed_frame();
                            let at = self.rng.below(64);
                            let which = self.rng.below(8);
                            mutate(&mut f, Mutation::Field { at, which });
                            return (kind, socket, f);
                        }
                    };
                    v2(&msg, u32::from(sys), 1, r.byte())
                }
                "foreign_system" => {
                    let sys = 2 + r.below(250) as u32;
                    let msg = match r.below(4) {
                        0 => px4_heartbeat([PX4_POSCTL, PX4_HOLD, PX4_OFFBOARD][r.below(3)], true),
                        1 => heartbeat(
                            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                            MavType::MAV_TYPE_QUADROTOR,
                            r.below(20) as u32,
                            true,
                        ),
                        2 => local_position(
                            r.next() as u32,
                            [r.f32_in(-100.0, 100.0), r.f32_in(-100.0, 100.0), -10.0],
                            [0.0; 3],
                        ),
                        _ => {
                            command_ack(MavCmd::MAV_CMD_DO_SET_MODE, MavResult::MAV_RESULT_ACCEPTED)
                        }
                    };
                    v2(&msg, sys, 1, r.byte())
                }
                "spoofer" => {
                    // The vehicle's own ids (1/1) from an address fxtrack did not lock onto:
                    // each of these would end or bend the flight if it were believed.
                    let msg = match r.below(8) {
                        0 => px4_heartbeat(PX4_POSCTL, true),
                        1 => px4_heartbeat(PX4_OFFBOARD, false),
                        2 => local_position(
                            r.next() as u32 % 120_000,
                            [
                                r.f32_in(-30.0, 30.0),
                                r.f32_in(-30.0, 30.0),
                                r.f32_in(-30.0, 0.0),
                            ],
                            [r.f32_in(-5.0, 5.0), 0.0, 0.0],
                        ),
                        3 => command_ack(
                            MavCmd::MAV_CMD_DO_SET_MODE,
                            MavResult::MAV_RESULT_UNSUPPORTED,
                        ),
                        4 => param_set(
                            1,
                            191,
                            "FXT_LIM_EN",
                            0.0,
                            MavParamType::MAV_PARAM_TYPE_INT32,
                        ),
                        5 => param_set(
                            1,
                            191,
                            "FXT_LIM_A_H",
                            9.5,
                            MavParamType::MAV_PARAM_TYPE_REAL32,
                        ),
                        6 => param_set(
                            0,
                            0,
                            "FXT_FS_STALE_T",
                            5.0,
                            MavParamType::MAV_PARAM_TYPE_REAL32,
                        ),
                        _ => odometry(r.next(), [0.0, 0.0, -10.0], [0.0; 4]),
                    };
                    let seq = self.seq();
                    v2(&msg, 1, 1, seq)
                }
                _ => {
                    // Many valid frames in one datagram.
                    let n = 5 + self.rng.below(35);
                    let mut f = Vec::new();
                    for _ in 0..n {
                        f.extend(self.seed_frame());
                    }
                    f
                }
            };
            (kind, socket, bytes)
        }
    }

    /// Follows the vehicle's clock from fxtrack's live telemetry on its ground-station
    /// link (NAMED_VALUE_FLOAT stamped with the last estimate's time_boot_ms), so that the
    /// traffic is spread over simulated time, however fast the lockstep runs on this machine.
    pub struct VehicleClock {
        socket: UdpSocket,
        first_ms: Option<u32>,
        last_ms: u32,
        buf: Vec<u8>,
    }

    impl VehicleClock {
        /// Binds the socket fxtrack's `--gcs udpout:` link sends to.
        pub fn bind() -> Self {
            let socket = UdpSocket::bind("127.0.0.1:0").expect("telemetry socket");
            socket.set_nonblocking(true).expect("nonblocking");
            Self {
                socket,
                first_ms: None,
                last_ms: 0,
                buf: vec![0; 65_536],
            }
        }

        pub fn port(&self) -> u16 {
            self.socket.local_addr().expect("bound").port()
        }

        /// Vehicle seconds since the first telemetry, after reading whatever has arrived
        /// (`None` before any).
        pub fn seconds(&mut self) -> Option<f64> {
            use mavlink::Message;
            use mavlink::dialects::ardupilotmega::MavMessage;
            let mut rejected = Rejected::default();
            while let Ok(n) = self.socket.recv(&mut self.buf) {
                let mut rest = &self.buf[..n];
                while let fxtrack::link::frame::Scan::Frame { skipped, len } =
                    fxtrack::link::frame::scan(rest, true, &mut rejected)
                {
                    if let Some(f) = fxtrack::link::frame::frame_at(&rest[skipped..skipped + len])
                        && let Ok(MavMessage::NAMED_VALUE_FLOAT(d)) =
                            MavMessage::parse(f.version(), f.message_id(), f.payload())
                    {
                        self.first_ms.get_or_insert(d.time_boot_ms);
                        self.last_ms = self.last_ms.max(d.time_boot_ms);
                    }
                    rest = &rest[skipped + len..];
                }
            }
            self.first_ms
                .map(|f| f64::from(self.last_ms.saturating_sub(f)) * 1e-3)
        }
    }

    /// What the hostile client did.
    #[derive(Debug, Default)]
    pub struct Sent {
        pub datagrams: u64,
        pub by_kind: BTreeMap<&'static str, u64>,
        /// Frames that fxtrack's decoder turns into messages (what reaches the pilot).
        pub valid_frames: u64,
        pub floods: u64,
        /// Datagrams fxtrack sent to any hostile socket (must stay 0).
        pub replies: u64,
        pub wall_s: f64,
        /// Vehicle seconds the traffic took.
        pub vehicle_s: f64,
        /// The trajectory had ended before the traffic did.
        pub tracking_ended: bool,
    }

    /// Sends `total` datagrams from `next` (kind, socket index, bytes) spread evenly over
    /// `span` s of vehicle time from fxtrack's first telemetry (so only once it has locked
    /// onto the stub and receives estimates), one at a time at the rate the vehicle clock
    /// currently advances, with a flood now and then: 100-200 datagrams back to back, ahead
    /// of the pace. Gives up after `max_wall`.
    #[allow(clippy::too_many_arguments)]
    pub fn send(
        target: SocketAddr,
        sockets: usize,
        mut clock: VehicleClock,
        dir: &Path,
        total: u64,
        span: f64,
        max_wall: Duration,
        mut next: impl FnMut() -> Option<(&'static str, usize, Vec<u8>)>,
    ) -> Sent {
        let sockets: Vec<UdpSocket> = (0..sockets)
            .map(|_| UdpSocket::bind("127.0.0.1:0").expect("hostile socket"))
            .collect();
        let mut sent = Sent::default();
        let mut rng = Rng::new(0xF100D);
        let mut rejected = Rejected::default();
        let start = Instant::now();
        // The last clock reading, and the vehicle's pace (vehicle s per wall s) measured
        // over at least 50 ms, to interpolate between readings.
        let mut reading: Option<(Instant, f64)> = None;
        let mut pace_from: Option<(Instant, f64)> = None;
        let mut pace = 0.0;
        let mut burst = 0;
        while sent.datagrams < total && start.elapsed() < max_wall {
            if let Some(v) = clock.seconds()
                && reading.is_none_or(|(_, last)| v > last)
            {
                let now = Instant::now();
                reading = Some((now, v));
                match pace_from {
                    Some((t, v0)) if now - t >= Duration::from_millis(50) => {
                        pace = (v - v0) / (now - t).as_secs_f64();
                        pace_from = Some((now, v));
                    }
                    None => pace_from = Some((now, v)),
                    _ => {}
                }
            }
            let Some((at, v)) = reading else {
                std::thread::sleep(Duration::from_millis(1));
                continue;
            };
            // Never run more than 0.2 vehicle s ahead of the last reading.
            let v_now = v + (pace * at.elapsed().as_secs_f64()).min(0.2);
            sent.vehicle_s = v_now;
            let due = ((v_now / span).min(1.0) * total as f64) as u64;
            if burst == 0 && sent.datagrams < due && rng.below(400) == 0 {
                sent.floods += 1;
                burst = 100 + rng.below(100);
            }
            if sent.datagrams >= due && burst == 0 {
                std::thread::sleep(Duration::from_micros(200));
                continue;
            }
            burst = burst.saturating_sub(1);
            let Some((kind, socket, bytes)) = next() else {
                break;
            };
            sent.valid_frames +=
                decode_datagram(&bytes, LinkId::Vehicle, &mut rejected).len() as u64;
            if sockets[socket % sockets.len()]
                .send_to(&bytes, target)
                .is_ok()
            {
                sent.datagrams += 1;
                *sent.by_kind.entry(kind).or_default() += 1;
            }
        }
        sent.wall_s = start.elapsed().as_secs_f64();
        sent.tracking_ended = std::fs::read_to_string(dir.join("events.jsonl"))
            .is_ok_and(|s| s.contains("\"from\": \"OFFBOARD\""));
        // Anything fxtrack sent to a hostile address would be waiting in these sockets.
        let mut buf = [0u8; 2048];
        for s in &sockets {
            s.set_nonblocking(true).expect("nonblocking");
            while s.recv_from(&mut buf).is_ok() {
                sent.replies += 1;
            }
        }
        sent
    }

    impl Sent {
        fn json(&self) -> serde_json::Value {
            serde_json::json!({
                "datagrams": self.datagrams,
                "valid_frames": self.valid_frames,
                "floods": self.floods,
                "replies": self.replies,
                "wall_s": self.wall_s,
                "vehicle_s": self.vehicle_s,
                "tracking_ended": self.tracking_ended,
                "by_kind": self.by_kind,
            })
        }
    }

    /// The two hostile flights run one at a time: together they would overload a 2-core
    /// machine (two stubs, two fxtracks and two senders).
    static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

    /// Hostile datagrams per flight (at least 100 000 must reach fxtrack; the kernel drops
    /// a few percent when floods meet a busy receiver).
    const TOTAL: u64 = 120_000;
    /// Vehicle seconds the traffic is spread over: engagement, the 6-20 s gate window and
    /// well beyond, ending before the 100 s of tracking do.
    const SPAN: f64 = 70.0;

    /// The paper flight of the tracking gate, 100 s long so that it carries the traffic,
    /// fxtrack's telemetry going to `clock`, and the traffic from `next`.
    fn hostile_flight(
        name: &str,
        sockets: usize,
        next: impl FnMut() -> Option<(&'static str, usize, Vec<u8>)> + Send + 'static,
    ) -> common::Outcome {
        let clock = VehicleClock::bind();
        let mut f = Flight::new(name, Trajectory::Paper, Some(100.0), 106.0).stub(&[
            "--model",
            "pointmass",
            "--disturbance",
            "paper",
        ]);
        f.wall_limit = 120.0;
        f.fxtrack_gcs = Some(format!("udpout:127.0.0.1:{}", clock.port()));
        let dir = common::scratch_path(name);
        f.client = Some(Box::new(move |ports: common::Ports| {
            std::thread::spawn(move || {
                let target: SocketAddr = ([127, 0, 0, 1], ports.fxtrack_vehicle).into();
                let max = Duration::from_secs(90);
                send(target, sockets, clock, &dir, TOTAL, SPAN, max, next).json()
            })
        }));
        let _turn = ONE_AT_A_TIME
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        common::fly(f)
    }

    /// What every hostile flight must show.
    fn assert_unharmed(o: &common::Outcome) {
        let c = o.client.clone().expect("client ran");
        println!("hostile client: {c}");
        println!("phases: {:?}", o.report.phases);
        let link = o.report.vehicle_link.clone();
        let counts = o.report.counts;
        println!("vehicle link: {link:?}");
        println!("pilot counts: {counts:?}");
        println!("stub summary: {:?}", o.stub.summary);
        let rms = o.rms_position(6.0, 20.0);
        println!("RMS 6-20 s under hostile traffic: {rms:.4} m");

        // All of it while fxtrack tracked, and fxtrack read it: every datagram minus the
        // stub's own (one frame each). It never answered any.
        let sent = c["datagrams"].as_u64().unwrap_or(0);
        assert!(sent >= TOTAL, "only {sent} hostile datagrams sent");
        assert_eq!(c["tracking_ended"], false, "the trajectory ended first");
        assert_eq!(
            c["replies"], 0,
            "fxtrack sent something to a hostile address"
        );
        let from_stub = link.delivered - link.from_unlocked_peer;
        let hostile_received = link.datagrams - from_stub;
        println!("hostile datagrams received by fxtrack: {hostile_received} of {sent}");
        assert!(hostile_received >= 100_000, "{hostile_received}");
        // Nearly every frame that decodes reached the pilot flagged as a stranger's.
        let valid = c["valid_frames"].as_u64().unwrap_or(0);
        assert!(
            link.from_unlocked_peer as f64 >= 0.9 * valid as f64,
            "{} of {valid} valid hostile frames counted",
            link.from_unlocked_peer
        );

        // No panic, no exit: the session ran to its normal end and met the tracking gate.
        assert!(o.report.succeeded(), "{:?}", o.report.phases);
        assert!(
            !o.report
                .phases
                .iter()
                .any(|(_, p, _)| p.name() == "released" || p.name() == "failsafe"),
            "{:?}",
            o.report.phases
        );
        assert_eq!(o.stub.code, Some(0));
        assert!(rms <= 0.25, "RMS {rms}");

        // Every setpoint finite and within the limits, as computed and as received.
        let ctl = fxtrack::params::Settings::flight().controller;
        for r in &o.records {
            if let Some(why) =
                common::limit_violation(&r.output.u, &ctl.limits, ctl.model.gravity, 1e-9)
            {
                panic!("record at {:?}: {why}", r.vehicle_time);
            }
        }
        for row in &o.truth {
            if let Some(why) =
                common::limit_violation(&row.a_cmd, &ctl.limits, ctl.model.gravity, 1e-5)
            {
                panic!("truth acmd at {}: {why}", row.t);
            }
        }
        assert!(o.events_of("setpoint_rejected").is_empty());

        // The spoofer never redirected the stream: the stub kept receiving setpoints (one
        // per estimate fxtrack answered), and what came from elsewhere was counted.
        let stub = o.stub.summary.clone().expect("stub summary");
        let accepted = stub["setpoints_accepted"].as_u64().unwrap_or(0);
        assert!(
            accepted as f64 >= 0.98 * counts.setpoints as f64,
            "stub accepted {accepted} of {} setpoints",
            counts.setpoints
        );
        assert!(counts.foreign_estimates > 0);
        assert!(counts.untrusted_param_requests > 0);
        assert_eq!(counts.param_changes, 0, "a hostile PARAM_SET applied");

        // Decode problems counted and reported.
        assert!(link.bad_crc > 0 && link.truncated > 0 && link.unknown_message > 0);
        assert!(link.v1_frames > 0 && link.bytes_skipped > 0 && link.parse_errors > 0);
    }

    /// fxtrack's own generator above: four sockets, the fourth a spoofer with the vehicle's
    /// ids.
    #[test]
    fn hostile_traffic_during_a_paper_flight() {
        let mut traffic = Hostile::new(0x5EED);
        let o = hostile_flight("hostile-paper", SPOOFER + 1, move || {
            Some(traffic.datagram())
        });
        assert_unharmed(&o);
    }

    /// The team's generator, `sitl/clients/hostile.py` (random bytes, truncated, bad CRC, wrong
    /// lengths, unknown ids, bad signatures, MAVLink 1, extreme positions, PARAM_SET,
    /// COMMAND_LONG, setpoints, foreign autopilots, heartbeats and estimates spoofed with the
    /// vehicle's id, floods): its seeded stream is dumped first (`--dump`, the replayable
    /// fixture format: socket index, u32 length, datagram) and replayed from its three
    /// sockets on the vehicle's clock, which Python could not keep pace with here.
    #[test]
    fn hostile_py_traffic_during_a_paper_flight() {
        let dir = common::scratch("hostile-py-dump");
        let dump = dir.join("stream.bin");
        let out = std::process::Command::new(common::python())
            .arg(fxtrack::sitl::project_root().join("sitl/clients/hostile.py"))
            .args([
                "--dry-run",
                "--count",
                &TOTAL.to_string(),
                "--seed",
                "7",
                "--sockets",
                "3",
            ])
            .arg("--dump")
            .arg(&dump)
            .output()
            .expect("hostile.py runs");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        println!(
            "hostile.py: {}",
            String::from_utf8_lossy(&out.stdout).trim()
        );
        let bytes = std::fs::read(&dump).expect("dump");
        let mut stream = Vec::new();
        let mut at = 0;
        while at + 5 <= bytes.len() {
            let socket = usize::from(bytes[at]);
            let len =
                u32::from_le_bytes([bytes[at + 1], bytes[at + 2], bytes[at + 3], bytes[at + 4]])
                    as usize;
            stream.push((socket, bytes[at + 5..at + 5 + len].to_vec()));
            at += 5 + len;
        }
        assert_eq!(stream.len() as u64, TOTAL, "dump parsed");
        let mut stream = stream.into_iter();
        let o = hostile_flight("hostile-py-paper", 3, move || {
            stream
                .next()
                .map(|(socket, bytes)| ("hostile.py", socket, bytes))
        });
        assert_unharmed(&o);
        // hostile.py signs some frames with a key nobody holds: with no key configured they
        // are delivered unverified, and then ignored like any other stranger's frame.
    }
}
