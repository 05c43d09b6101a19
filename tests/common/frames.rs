//! MAVLink frames for the hardening tests, built with the generated `mavlink` types (the
//! messages a vehicle, a ground station or an attacker would send, which fxtrack's own codec
//! only decodes), a corpus of valid frames to mutate, mutations that keep or break the CRC,
//! and a decoder that runs a datagram through fxtrack's `frame` and `codec` layers.

use mavlink::dialects::ardupilotmega::{
    ATTITUDE_DATA, COMMAND_ACK_DATA, COMMAND_LONG_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA,
    MavAutopilot, MavCmd, MavFrame, MavMessage, MavModeFlag, MavParamType, MavResult, MavSeverity,
    MavState, MavType, ODOMETRY_DATA, PARAM_REQUEST_LIST_DATA, PARAM_REQUEST_READ_DATA,
    PARAM_SET_DATA, PARAM_VALUE_DATA, PositionTargetTypemask, SET_POSITION_TARGET_LOCAL_NED_DATA,
    SETUP_SIGNING_DATA, STATUSTEXT_DATA,
};
use mavlink::types::CharArray;
use mavlink::{MAVLinkV1MessageRaw, MAVLinkV2MessageRaw, MavHeader, MavlinkVersion};

use fxtrack::link::codec;
use fxtrack::link::frame::{self, Scan};
use fxtrack::link::messages::{Header, LinkId, Received};
use fxtrack::link::stats::Rejected;

/// PX4 custom modes.
pub const PX4_OFFBOARD: u32 = 0x0006_0000;
/// PX4 Position.
pub const PX4_POSCTL: u32 = 0x0003_0000;
/// PX4 Hold.
pub const PX4_HOLD: u32 = 0x0304_0000;

/// A MAVLink 2 frame (unsigned).
pub fn v2(msg: &MavMessage, sys: u32, comp: u8, seq: u8) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message(
        MavHeader {
            system_id: sys,
            component_id: comp,
            sequence: seq,
        },
        msg,
    );
    raw.raw_bytes().to_vec()
}

/// A MAVLink 1 frame (the message must have a v1 id, below 256).
pub fn v1(msg: &MavMessage, sys: u8, comp: u8, seq: u8) -> Vec<u8> {
    let mut raw = MAVLinkV1MessageRaw::new();
    raw.serialize_message(
        MavHeader {
            system_id: u32::from(sys),
            component_id: comp,
            sequence: seq,
        },
        msg,
    );
    raw.raw_bytes().to_vec()
}

/// A 16-byte parameter id.
pub fn param_id(name: &str) -> CharArray<16> {
    let mut id = [0u8; 16];
    let n = name.len().min(16);
    id[..n].copy_from_slice(&name.as_bytes()[..n]);
    CharArray::new(id)
}

/// A HEARTBEAT.
pub fn heartbeat(
    autopilot: MavAutopilot,
    mavtype: MavType,
    custom_mode: u32,
    armed: bool,
) -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode,
        mavtype,
        autopilot,
        base_mode: MavModeFlag::from_bits_retain(if armed { 0x81 } else { 0x01 }),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// A PX4 quadrotor HEARTBEAT.
pub fn px4_heartbeat(custom_mode: u32, armed: bool) -> MavMessage {
    heartbeat(
        MavAutopilot::MAV_AUTOPILOT_PX4,
        MavType::MAV_TYPE_QUADROTOR,
        custom_mode,
        armed,
    )
}

/// A LOCAL_POSITION_NED.
pub fn local_position(time_boot_ms: u32, p: [f32; 3], v: [f32; 3]) -> MavMessage {
    MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms,
        x: p[0],
        y: p[1],
        z: p[2],
        vx: v[0],
        vy: v[1],
        vz: v[2],
    })
}

/// An ODOMETRY with the given attitude quaternion (w, x, y, z), velocity in body FRD.
pub fn odometry(time_usec: u64, p: [f32; 3], q: [f32; 4]) -> MavMessage {
    MavMessage::ODOMETRY(ODOMETRY_DATA {
        time_usec,
        x: p[0],
        y: p[1],
        z: p[2],
        q,
        vx: 0.5,
        frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
        child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
        ..ODOMETRY_DATA::default()
    })
}

/// A COMMAND_ACK.
pub fn command_ack(command: MavCmd, result: MavResult) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command,
        result,
        ..COMMAND_ACK_DATA::default()
    })
}

/// A COMMAND_LONG to `target_system`/`target_component`.
pub fn command_long(command: MavCmd, ts: u8, tc: u8, params: [f32; 7]) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: params[0],
        param2: params[1],
        param3: params[2],
        param4: params[3],
        param5: params[4],
        param6: params[5],
        param7: params[6],
        command,
        target_system: ts,
        target_component: tc,
        confirmation: 0,
    })
}

/// A PARAM_SET.
pub fn param_set(ts: u8, tc: u8, name: &str, value: f32, ty: MavParamType) -> MavMessage {
    MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: value,
        target_system: ts,
        target_component: tc,
        param_id: param_id(name),
        param_type: ty,
    })
}

/// The corpus of valid frames every mutation starts from: what a vehicle, a ground station
/// and a confused or hostile peer send, from the vehicle's ids (1/1) unless noted.
pub fn corpus() -> Vec<Vec<u8>> {
    let real = MavParamType::MAV_PARAM_TYPE_REAL32;
    let int = MavParamType::MAV_PARAM_TYPE_INT32;
    let msgs: Vec<(MavMessage, u32, u8)> = vec![
        (px4_heartbeat(PX4_OFFBOARD, true), 1, 1),
        (px4_heartbeat(PX4_POSCTL, true), 1, 1),
        (px4_heartbeat(PX4_OFFBOARD, false), 1, 1),
        (px4_heartbeat(PX4_HOLD, true), 2, 1),
        (
            heartbeat(
                MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                MavType::MAV_TYPE_QUADROTOR,
                4,
                true,
            ),
            1,
            1,
        ),
        (
            heartbeat(
                MavAutopilot::MAV_AUTOPILOT_INVALID,
                MavType::MAV_TYPE_GCS,
                0,
                false,
            ),
            255,
            190,
        ),
        (
            local_position(5000, [1.0, -2.0, -10.0], [0.5, 0.0, 0.1]),
            1,
            1,
        ),
        (
            local_position(4000, [80.0, 0.0, -10.0], [0.0, 0.0, 0.0]),
            1,
            1,
        ),
        (
            odometry(5_020_000, [1.0, -2.0, -10.0], [1.0, 0.0, 0.0, 0.0]),
            1,
            1,
        ),
        (
            odometry(5_040_000, [1.0, -2.0, -10.0], [0.0, 0.0, 0.0, 0.0]),
            1,
            1,
        ),
        (
            command_ack(MavCmd::MAV_CMD_DO_SET_MODE, MavResult::MAV_RESULT_ACCEPTED),
            1,
            1,
        ),
        (
            command_ack(
                MavCmd::MAV_CMD_DO_SET_MODE,
                MavResult::MAV_RESULT_UNSUPPORTED,
            ),
            1,
            1,
        ),
        (
            command_long(
                MavCmd::MAV_CMD_DO_SET_MODE,
                1,
                191,
                [1.0, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            ),
            255,
            190,
        ),
        (
            command_long(
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                1,
                0,
                [0.0, 21196.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            ),
            255,
            190,
        ),
        (
            MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 191,
            }),
            255,
            190,
        ),
        (
            MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                param_index: -1,
                target_system: 1,
                target_component: 191,
                param_id: param_id("FXT_LIM_A_H"),
            }),
            255,
            190,
        ),
        (param_set(1, 191, "FXT_LIM_A_H", 6.0, real), 255, 190),
        (param_set(0, 0, "FXT_LIM_EN", 0.0, int), 255, 190),
        (param_set(1, 191, "FXT_FS_STALE_T", 5.0, real), 255, 190),
        (param_set(1, 191, "FXT_OBS_K2", f32::NAN, real), 255, 190),
        (
            MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
                param_value: 1.0,
                param_count: 10,
                param_index: 3,
                param_id: param_id("MPC_XY_P"),
                param_type: real,
            }),
            1,
            1,
        ),
        (
            MavMessage::SETUP_SIGNING(SETUP_SIGNING_DATA {
                initial_timestamp: 1,
                target_system: 1,
                target_component: 191,
                secret_key: [7; 32],
            }),
            255,
            190,
        ),
        (
            MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                severity: MavSeverity::MAV_SEVERITY_CRITICAL,
                text: CharArray::new([b'x'; 50]),
                id: 0,
                chunk_seq: 0,
            }),
            1,
            1,
        ),
        (
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
                time_boot_ms: 1,
                afx: 1000.0,
                type_mask: PositionTargetTypemask::from_bits_retain(0x0C3F),
                target_system: 1,
                target_component: 1,
                coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
                ..SET_POSITION_TARGET_LOCAL_NED_DATA::default()
            }),
            1,
            191,
        ),
        (
            MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: 5000,
                roll: 0.1,
                ..ATTITUDE_DATA::default()
            }),
            1,
            1,
        ),
    ];
    let mut out: Vec<Vec<u8>> = msgs
        .iter()
        .enumerate()
        .map(|(i, (m, s, c))| v2(m, *s, *c, i as u8))
        .collect();
    // MAVLink 1 versions of what has a v1 id, and one 32-bit system id.
    for (m, s, c) in msgs.iter().take(8) {
        out.push(v1(m, *s as u8, *c, 0));
    }
    out.push(v2(&px4_heartbeat(PX4_POSCTL, true), 70_000, 1, 0));
    out
}

/// Recomputes the CRC of a frame at the start of `b` whose header still parses (MAVLink 1
/// or 2, known message id, complete); anything else is left alone.
pub fn fix_crc(b: &mut [u8]) {
    let (header_len, msgid) = match b.first() {
        Some(0xFD) if b.len() >= 10 => {
            let h = if b[2] & 0x02 != 0 { 12 } else { 9 };
            if b.len() < 1 + h {
                return;
            }
            (h, u32::from_le_bytes([b[h - 2], b[h - 1], b[h], 0]))
        }
        Some(0xFE) if b.len() >= 6 => (5, u32::from(b[5])),
        _ => return,
    };
    let Some(extra) = codec::extra_crc(msgid) else {
        return;
    };
    let crc_at = 1 + header_len + usize::from(b[1]);
    if b.len() < crc_at + 2 {
        return;
    }
    let crc = mavlink::calculate_crc(&b[1..crc_at], extra);
    b[crc_at..crc_at + 2].copy_from_slice(&crc.to_le_bytes());
}

/// Special `f32` values for field mutations.
pub const SPECIAL_F32: [f32; 8] = [
    f32::NAN,
    f32::INFINITY,
    f32::NEG_INFINITY,
    1e30,
    -1e30,
    f32::MAX,
    f32::MIN_POSITIVE,
    -0.0,
];

/// A mutation of a frame's bytes.
#[derive(Debug, Clone, Copy)]
pub enum Mutation {
    /// Flip bit `bit` of byte `at` (modulo the length).
    Flip { at: usize, bit: u8 },
    /// Set byte `at` to `value`.
    Set { at: usize, value: u8 },
    /// Write a special f32 at payload offset `at` (4-byte aligned), CRC fixed afterwards.
    Field { at: usize, which: usize },
    /// Keep the first `len` bytes.
    Truncate { len: usize },
    /// Append `n` copies of `value`.
    Extend { n: usize, value: u8 },
    /// Change the payload length byte (MAVLink 2: then the frame is mis-framed).
    Length { value: u8 },
    /// Recompute the CRC (so payload damage reaches the decoder).
    FixCrc,
}

/// Applies `m` to `b`.
pub fn mutate(b: &mut Vec<u8>, m: Mutation) {
    if b.is_empty() {
        return;
    }
    let n = b.len();
    match m {
        Mutation::Flip { at, bit } => b[at % n] ^= 1 << (bit % 8),
        Mutation::Set { at, value } => b[at % n] = value,
        Mutation::Field { at, which } => {
            let payload = match b[0] {
                0xFD if n > 10 => 10,
                0xFE if n > 6 => 6,
                _ => return,
            };
            let len = usize::from(b[1]);
            if len < 4 {
                return;
            }
            let off = payload + (at % (len / 4)) * 4;
            if off + 4 <= n {
                b[off..off + 4]
                    .copy_from_slice(&SPECIAL_F32[which % SPECIAL_F32.len()].to_le_bytes());
                fix_crc(b);
            }
        }
        Mutation::Truncate { len } => b.truncate(len % n),
        Mutation::Extend { n: k, value } => b.extend(std::iter::repeat_n(value, k % 64)),
        Mutation::Length { value } => {
            if n > 1 {
                b[1] = value;
            }
        }
        Mutation::FixCrc => fix_crc(b),
    }
}

/// Runs one datagram through fxtrack's framer and codec (as the UDP transport does, minus
/// signing), returning what would reach the pilot and counting rejected candidates.
pub fn decode_datagram(bytes: &[u8], link: LinkId, rejected: &mut Rejected) -> Vec<Received> {
    let mut out = Vec::new();
    let mut rest = bytes;
    while let Scan::Frame { skipped, len } = frame::scan(rest, true, rejected) {
        let f = frame::frame_at(&rest[skipped..skipped + len]).expect("scan found a frame");
        assert_eq!(f.bytes().len(), len);
        if let Ok(message) = codec::decode_payload(f.version(), f.message_id(), f.payload()) {
            out.push(Received {
                link,
                header: Header {
                    system_id: f.system_id(),
                    component_id: f.component_id(),
                    sequence: f.sequence(),
                    signed: false,
                    v1: f.version() == MavlinkVersion::V1,
                },
                message,
            });
        }
        rest = &rest[skipped + len..];
    }
    out
}
