//! Tests against recorded frames from an independent implementation (pymavlink 2.4.49, see
//! `tests/fixtures/mavlink/make_fixtures.py`): fxtrack decodes them, encodes the same bytes
//! for the same fields, and applies its signing policy to signed ones.

use std::sync::Arc;

use mavlink::MavlinkVersion;

use crate::control::types::Vec3;
use crate::link::codec::{self, FrameIdentity, Signature, encode_frame};
use crate::link::frame::{self, Frame};
use crate::link::inbound::InboundDecoder;
use crate::link::messages::{
    AccelSetpoint, AutopilotKind, CommandAck, CommandLong, CommandResult, CompanionHeartbeat,
    EstimateSource, Heartbeat, Inbound, LinkId, Outbound, ParamId, ParamRequest, ParamType,
    Received, Severity, Target,
};
use crate::link::signing::{SigningKey, TICKS_PER_SECOND, Verifier};
use crate::link::stats::LinkStats;

/// The bytes of a recorded fixture, `tests/fixtures/mavlink/NAME.hex`.
macro_rules! fixture {
    ($name:literal) => {
        $crate::link::fixtures::hex(include_str!(concat!(
            "../../tests/fixtures/mavlink/",
            $name,
            ".hex"
        )))
    };
}
pub(crate) use fixture;

/// A HEARTBEAT frame as from the vehicle (system 1, component 1) with `sequence`, signed
/// with `(key, timestamp)` if given: the link's unit tests build their traffic from it.
pub(crate) fn vehicle_heartbeat(sequence: u8, sign: Option<(&SigningKey, u64)>) -> Vec<u8> {
    encode_frame(
        &Outbound::Heartbeat(CompanionHeartbeat { system_status: 4 }),
        FrameIdentity {
            system_id: 1,
            component_id: 1,
            sequence,
        },
        sign.map(|(key, timestamp)| Signature {
            key,
            link_id: 0,
            timestamp,
        }),
    )
    .expect("encodes")
    .as_bytes()
    .to_vec()
}

/// A fresh, empty scratch directory for one test (`tag` keeps tests apart).
pub(crate) fn temp_dir(tag: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("fxtrack-link-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

pub(crate) fn hex(text: &str) -> Vec<u8> {
    let text = text.trim();
    assert!(text.len().is_multiple_of(2), "odd hex length");
    (0..text.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&text[i..i + 2], 16).expect("hex digit"))
        .collect()
}

/// The signing key of the fixtures: bytes 0x20..=0x3f.
fn key() -> SigningKey {
    SigningKey::from_bytes(std::array::from_fn(|i| 0x20 + i as u8))
}

/// The fixtures' signing timestamp: 2026-01-01 00:00:00 UTC.
const T0: u64 = (1_767_225_600 - 1_420_070_400) * TICKS_PER_SECOND;

fn parse(bytes: &[u8]) -> Frame<'_> {
    let f = frame::frame_at(bytes).expect("a CRC-valid frame");
    assert_eq!(
        f.bytes().len(),
        bytes.len(),
        "the fixture is exactly one frame"
    );
    f
}

fn decode(bytes: &[u8]) -> Inbound {
    let f = parse(bytes);
    codec::decode_payload(f.version(), f.message_id(), f.payload()).expect("decodes")
}

fn target(system: u8, component: u8) -> Target {
    Target { system, component }
}

#[test]
fn px4_heartbeat() {
    let bytes = fixture!("px4_heartbeat");
    let f = parse(&bytes);
    assert_eq!((f.system_id(), f.component_id(), f.sequence()), (1, 1, 17));
    assert_eq!(
        decode(&bytes),
        Inbound::Heartbeat(Heartbeat {
            autopilot: AutopilotKind::Px4,
            mav_type: 2,
            custom_mode: 0x0006_0000,
            armed: true,
            base_mode: 0x9D,
            system_status: 4,
        })
    );
}

#[test]
fn ardupilot_heartbeat() {
    assert_eq!(
        decode(&fixture!("ardupilot_heartbeat")),
        Inbound::Heartbeat(Heartbeat {
            autopilot: AutopilotKind::ArduPilot,
            mav_type: 2,
            custom_mode: 4,
            armed: false,
            base_mode: 0x59,
            system_status: 3,
        })
    );
}

#[test]
fn mavlink1_heartbeat() {
    let bytes = fixture!("heartbeat_v1");
    let f = parse(&bytes);
    assert_eq!(f.version(), MavlinkVersion::V1);
    assert_eq!((f.system_id(), f.component_id(), f.sequence()), (42, 1, 5));
    assert!(matches!(
        decode(&bytes),
        Inbound::Heartbeat(Heartbeat {
            autopilot: AutopilotKind::Invalid,
            mav_type: 6,
            ..
        })
    ));
}

#[test]
fn local_position_ned() {
    let Inbound::Estimate(e) = decode(&fixture!("local_position_ned")) else {
        panic!("not an estimate");
    };
    assert_eq!(e.time_us, 123_456_000);
    assert_eq!(e.p, Vec3::new(1.25, -2.5, -10.0));
    assert_eq!(e.v, Vec3::new(0.5, -0.25, 0.125));
    assert_eq!(e.source, EstimateSource::LocalPositionNed);
}

#[test]
fn odometry_body_frd_rotated_into_ned() {
    let Inbound::Estimate(e) = decode(&fixture!("odometry_body_frd")) else {
        panic!("not an estimate");
    };
    assert_eq!(e.time_us, 42_000_000);
    assert_eq!(e.p, Vec3::new(1.0, 2.0, -3.0));
    // Body forward 1 m/s with yaw +90 deg is East; down stays down.
    assert!((e.v - Vec3::new(0.0, 1.0, 0.5)).norm() < 1e-6, "{:?}", e.v);
    assert_eq!(e.source, EstimateSource::Odometry);
}

#[test]
fn command_ack() {
    assert_eq!(
        decode(&fixture!("command_ack")),
        Inbound::CommandAck(CommandAck {
            command: 176,
            result: CommandResult::TemporarilyRejected,
        })
    );
}

#[test]
fn command_long_arm() {
    let Inbound::Command(CommandLong {
        target: t,
        command,
        confirmation,
        params,
    }) = decode(&fixture!("command_long_arm"))
    else {
        panic!("not a command");
    };
    assert_eq!((t, command, confirmation), (target(1, 1), 400, 0));
    assert_eq!(params, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
}

#[test]
fn parameter_protocol_requests() {
    assert_eq!(
        decode(&fixture!("param_request_list")),
        Inbound::Param(ParamRequest::List {
            target: target(1, 191)
        })
    );
    assert_eq!(
        decode(&fixture!("param_request_read_by_id")),
        Inbound::Param(ParamRequest::ReadById {
            target: target(1, 191),
            id: ParamId::new("FXT_KP_XY").expect("id"),
        })
    );
    assert_eq!(
        decode(&fixture!("param_request_read_by_index")),
        Inbound::Param(ParamRequest::ReadByIndex {
            target: target(1, 191),
            index: 3
        })
    );
    assert_eq!(
        decode(&fixture!("param_set")),
        Inbound::Param(ParamRequest::Set {
            target: target(1, 191),
            id: ParamId::new("FXT_RATE").expect("id"),
            value: 50.0,
            ty: ParamType::Real32,
        })
    );
    let Inbound::Param(ParamRequest::Set {
        id,
        target: t,
        value,
        ..
    }) = decode(&fixture!("param_set_16_chars"))
    else {
        panic!("not a param set");
    };
    assert_eq!(
        id.as_str(),
        Some("ABCDEFGHIJKLMNOP"),
        "16 bytes, no terminator"
    );
    assert_eq!((t, value), (target(1, 0), -0.5));
}

#[test]
fn statustext() {
    let Inbound::StatusText(s) = decode(&fixture!("statustext")) else {
        panic!("not statustext");
    };
    assert_eq!(s.severity, Severity::Warning);
    assert_eq!(s.text, "PreArm: Need Position Estimate");
}

fn fxtrack(sequence: u8) -> FrameIdentity {
    FrameIdentity {
        system_id: 1,
        component_id: 191,
        sequence,
    }
}

fn setpoint(time_boot_ms: u32, accel: Vec3, yaw: Option<f32>) -> Outbound {
    Outbound::Setpoint(AccelSetpoint {
        target: target(1, 1),
        time_boot_ms,
        accel,
        yaw,
    })
}

#[test]
fn setpoint_bytes_identical_to_pymavlink() {
    let ours = encode_frame(
        &setpoint(9000, Vec3::new(0.5, -0.25, -1.0), None),
        fxtrack(42),
        None,
    )
    .expect("encodes");
    assert_eq!(ours.as_bytes(), fixture!("fxtrack_setpoint_accel"));
    let ours = encode_frame(&setpoint(9020, Vec3::zeros(), Some(1.5)), fxtrack(43), None)
        .expect("encodes");
    assert_eq!(ours.as_bytes(), fixture!("fxtrack_setpoint_accel_yaw"));
}

#[test]
fn heartbeat_bytes_identical_to_pymavlink() {
    let ours = encode_frame(
        &Outbound::Heartbeat(CompanionHeartbeat { system_status: 4 }),
        fxtrack(44),
        None,
    )
    .expect("encodes");
    assert_eq!(ours.as_bytes(), fixture!("fxtrack_heartbeat"));
}

#[test]
fn signed_setpoint_bytes_identical_to_pymavlink() {
    let key = key();
    let ours = encode_frame(
        &setpoint(9000, Vec3::new(0.5, -0.25, -1.0), None),
        fxtrack(7),
        Some(Signature {
            key: &key,
            link_id: 2,
            timestamp: T0 + 100,
        }),
    )
    .expect("encodes");
    assert_eq!(ours.as_bytes(), fixture!("fxtrack_setpoint_signed"));
}

fn receive(decoder: &mut InboundDecoder, stats: &mut LinkStats, bytes: &[u8]) -> Vec<Received> {
    let mut out = Vec::new();
    // The receiver's clock is the fixtures' time, so the 60 s new-stream rule is exercised
    // deterministically.
    decoder.datagram(bytes, T0 + TICKS_PER_SECOND, stats, |r| out.push(r));
    out
}

#[test]
fn signed_frames_from_pymavlink() {
    let key = Arc::new(key());
    let mut decoder = InboundDecoder::new(LinkId::Vehicle, Some(Verifier::new(key)), true);
    let mut stats = LinkStats::default();

    let hb = receive(&mut decoder, &mut stats, &fixture!("signed_heartbeat"));
    assert_eq!(hb.len(), 1, "valid signature accepted");
    assert!(hb[0].header.signed);
    assert!(matches!(
        hb[0].message,
        Inbound::Heartbeat(Heartbeat {
            autopilot: AutopilotKind::Px4,
            ..
        })
    ));

    let replay = receive(&mut decoder, &mut stats, &fixture!("signed_heartbeat"));
    assert!(replay.is_empty(), "byte-identical replay rejected");
    assert_eq!(stats.replayed, 1);

    let lp = receive(
        &mut decoder,
        &mut stats,
        &fixture!("signed_local_position_ned"),
    );
    assert!(
        matches!(&lp[..], [r] if r.header.signed),
        "next timestamp accepted"
    );

    let wrong = receive(
        &mut decoder,
        &mut stats,
        &fixture!("signed_heartbeat_wrong_key"),
    );
    assert!(wrong.is_empty(), "wrong key rejected");
    assert_eq!(stats.bad_signature, 1);

    let unsigned = receive(&mut decoder, &mut stats, &fixture!("px4_heartbeat"));
    assert!(
        matches!(&unsigned[..], [r] if !r.header.signed),
        "unsigned flagged"
    );
    assert_eq!(stats.unsigned_frames, 1);
    assert_eq!(stats.signed_frames, 2);
}

#[test]
fn signed_fixture_too_old_for_the_receivers_clock_is_rejected() {
    let mut decoder =
        InboundDecoder::new(LinkId::Vehicle, Some(Verifier::new(Arc::new(key()))), true);
    let mut stats = LinkStats::default();
    let mut out = Vec::new();
    decoder.datagram(
        &fixture!("signed_heartbeat"),
        T0 + 61 * TICKS_PER_SECOND,
        &mut stats,
        |r| out.push(r),
    );
    assert!(out.is_empty());
    assert_eq!(stats.replayed, 1);
}

#[test]
fn unsigned_dropped_when_the_policy_says_so() {
    let mut decoder =
        InboundDecoder::new(LinkId::Vehicle, Some(Verifier::new(Arc::new(key()))), false);
    let mut stats = LinkStats::default();
    assert!(receive(&mut decoder, &mut stats, &fixture!("px4_heartbeat")).is_empty());
    assert!(receive(&mut decoder, &mut stats, &fixture!("heartbeat_v1")).is_empty());
    assert_eq!(stats.unsigned_dropped, 2);
    assert_eq!(
        receive(&mut decoder, &mut stats, &fixture!("signed_heartbeat")).len(),
        1
    );
}

#[test]
fn all_fixtures_in_one_datagram() {
    let mut all = Vec::new();
    for f in [
        fixture!("px4_heartbeat"),
        fixture!("ardupilot_heartbeat"),
        fixture!("heartbeat_v1"),
        fixture!("local_position_ned"),
        fixture!("odometry_body_frd"),
        fixture!("command_ack"),
        fixture!("param_request_list"),
        fixture!("param_request_read_by_id"),
        fixture!("param_request_read_by_index"),
        fixture!("param_set"),
        fixture!("param_set_16_chars"),
        fixture!("command_long_arm"),
        fixture!("statustext"),
        fixture!("fxtrack_setpoint_accel"),
    ] {
        all.extend(f);
    }
    let mut decoder = InboundDecoder::new(LinkId::Vehicle, None, true);
    let mut stats = LinkStats::default();
    let out = receive(&mut decoder, &mut stats, &all);
    assert_eq!(out.len(), 14);
    assert_eq!(stats.bytes_skipped, 0);
    assert_eq!(stats.v1_frames, 1);
    assert!(out.iter().filter(|r| r.header.v1).count() == 1);
    assert_eq!(out[13].message, Inbound::Other { message_id: 84 });
}
