//! The codec: converts between fxtrack's own message types ([`crate::link::messages`]) and the
//! generated `mavlink` types, and between frames and bytes. This is the only module that
//! names generated MAVLink types.
//!
//! Decoding widens `f32` to `f64`, turns `time_boot_ms` into microseconds, copies parameter
//! ids as their exact 16 bytes, and rotates body-frame ODOMETRY velocities into NED (see
//! [`decode`]).
//! Encoding sets every field of every message explicitly: the generated `Default`s are traps
//! (a default HEARTBEAT claims to be armed, a default type mask ignores only x, an enum
//! defaults to its first variant).

use mavlink::dialects::ardupilotmega::{
    COMMAND_ACK_DATA, COMMAND_LONG_DATA, DEBUG_VECT_DATA, HEARTBEAT_DATA, MavAutopilot, MavCmd,
    MavFrame, MavMessage, MavModeFlag, MavParamType, MavResult, MavSeverity, MavState, MavType,
    NAMED_VALUE_FLOAT_DATA, ODOMETRY_DATA, PARAM_REQUEST_LIST_DATA, PARAM_REQUEST_READ_DATA,
    PARAM_SET_DATA, PARAM_VALUE_DATA, PositionTargetTypemask, SET_POSITION_TARGET_LOCAL_NED_DATA,
    STATUSTEXT_DATA, TIMESYNC_DATA,
};
use mavlink::error::ParserError;
use mavlink::types::CharArray;
use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message, MessageData};
use nalgebra::{Quaternion, UnitQuaternion};

use crate::control::types::Vec3;
use crate::link::messages::{
    AccelSetpoint, AutopilotKind, CommandAck, CommandLong, CommandResult, DebugVect, Estimate,
    EstimateSource, Heartbeat, Inbound, NamedValue, Outbound, ParamId, ParamRequest, ParamType,
    ParamValue, SetupSigning, Severity, StatusText, Target, Timesync,
};
use crate::link::signing::{self, SigningKey};

/// The generated message enum, for the transport internals that must name it (the serial
/// connection is the crate's).
pub(crate) type WireMessage = MavMessage;

/// Type mask of an acceleration-only setpoint: ignore position, velocity, yaw and yaw rate.
pub const TYPE_MASK_ACCEL: u16 = 0x0C3F;
/// Type mask of an acceleration setpoint with yaw: as [`TYPE_MASK_ACCEL`] without YAW_IGNORE.
pub const TYPE_MASK_ACCEL_YAW: u16 = 0x083F;
/// The `mavlink_version` field of fxtrack's HEARTBEAT (MAVLink protocol 2 reports 3).
pub const HEARTBEAT_MAVLINK_VERSION: u8 = 3;
/// STATUSTEXT text capacity, bytes.
pub const STATUSTEXT_LEN: usize = 50;
/// NAMED_VALUE_FLOAT / DEBUG_VECT name capacity, bytes.
pub const NAME_LEN: usize = 10;

/// Why a CRC-valid frame's payload could not become an [`Inbound`] message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// An enum field held a value the compiled dialect does not define.
    #[error("message {message_id}: {enum_type} value {value} is unknown to the dialect")]
    InvalidEnum {
        /// Message id.
        message_id: u32,
        /// The generated enum's name.
        enum_type: &'static str,
        /// The raw value.
        value: u64,
    },
    /// The dialect does not know the message id.
    #[error("unknown message id {0}")]
    UnknownMessage(u32),
    /// The payload exceeds the message definition.
    #[error(
        "message {message_id}: payload of {actual} bytes exceeds the {maximum}-byte definition"
    )]
    PayloadTooLong {
        /// Message id.
        message_id: u32,
        /// Largest payload the definition allows.
        maximum: usize,
        /// Received payload length.
        actual: usize,
    },
    /// Any other payload problem.
    #[error("message {message_id}: malformed payload")]
    Malformed {
        /// Message id.
        message_id: u32,
    },
    /// A coordinate frame fxtrack does not convert to local NED.
    #[error("message {message_id}: {field} = MAV_FRAME {frame} is not supported")]
    UnsupportedFrame {
        /// Message id.
        message_id: u32,
        /// The frame field.
        field: &'static str,
        /// Its raw value.
        frame: u32,
    },
}

/// Why an [`Outbound`] message could not be encoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    /// A setpoint field is NaN or infinite (or overflows `f32`).
    #[error("setpoint field {field} is not finite")]
    NonFinite {
        /// Field name.
        field: &'static str,
    },
    /// A NAMED_VALUE_FLOAT / DEBUG_VECT name is longer than 10 bytes or not ASCII.
    #[error("name `{name}` must be at most 10 ASCII bytes")]
    BadName {
        /// The name.
        name: &'static str,
    },
    /// The command id is not in the compiled dialect.
    #[error("MAV_CMD {0} is unknown to the dialect")]
    UnknownCommand(u16),
    /// A raw value has no wire encoding (for example `MAV_STATE` 200).
    #[error("{field} value {value} has no MAVLink encoding")]
    InvalidValue {
        /// Field name.
        field: &'static str,
        /// The raw value.
        value: u32,
    },
}

/// Identity and sequence number written into an outgoing frame header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameIdentity {
    /// fxtrack's system id (the vehicle's, once known).
    pub system_id: u8,
    /// fxtrack's component id (191 by default).
    pub component_id: u8,
    /// Per-link sequence number.
    pub sequence: u8,
}

/// What to sign an outgoing frame with.
#[derive(Debug, Clone, Copy)]
pub struct Signature<'a> {
    /// The key.
    pub key: &'a SigningKey,
    /// Link id for the signature trailer.
    pub link_id: u8,
    /// 48-bit timestamp, 10 µs units since 2015-01-01.
    pub timestamp: u64,
}

/// An encoded MAVLink 2 frame.
pub struct EncodedFrame {
    raw: MAVLinkV2MessageRaw,
}

impl EncodedFrame {
    /// The frame's bytes, from the start marker to the CRC (or signature).
    pub fn as_bytes(&self) -> &[u8] {
        self.raw.raw_bytes()
    }

    pub(crate) fn raw(&self) -> &MAVLinkV2MessageRaw {
        &self.raw
    }
}

impl std::fmt::Debug for EncodedFrame {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EncodedFrame")
            .field("len", &self.as_bytes().len())
            .finish()
    }
}

/// CRC_EXTRA of a message id, `None` if the compiled dialect does not know it.
pub fn extra_crc(message_id: u32) -> Option<u8> {
    let crc = MavMessage::extra_crc(message_id);
    // The generated table answers 0 for unknown ids; a known id may also have 0.
    if crc != 0 || MavMessage::default_message_from_id(message_id).is_some() {
        Some(crc)
    } else {
        None
    }
}

/// Decodes a CRC-valid frame's payload.
///
/// HEARTBEAT gets a fallback: if the generated parser refuses an enum value (a `MAV_TYPE` or
/// `MAV_AUTOPILOT` newer than the dialect), the nine payload bytes are read directly, because
/// losing a vehicle's heartbeat to a new airframe type would look like a dead link.
pub fn decode_payload(
    version: MavlinkVersion,
    message_id: u32,
    payload: &[u8],
) -> Result<Inbound, DecodeError> {
    match MavMessage::parse(version, message_id, payload) {
        Ok(msg) => decode(&msg),
        Err(ParserError::InvalidEnum { .. }) if message_id == HEARTBEAT_DATA::ID => {
            Ok(Inbound::Heartbeat(heartbeat_from_bytes(payload)))
        }
        Err(e) => Err(parse_error(message_id, e)),
    }
}

fn parse_error(message_id: u32, e: ParserError) -> DecodeError {
    match e {
        ParserError::InvalidEnum { enum_type, value } => DecodeError::InvalidEnum {
            message_id,
            enum_type,
            value,
        },
        ParserError::UnknownMessage { id } => DecodeError::UnknownMessage(id),
        ParserError::InvalidPayloadSize {
            maximum, actual, ..
        } => DecodeError::PayloadTooLong {
            message_id,
            maximum,
            actual,
        },
        ParserError::BytesError(_) => DecodeError::Malformed { message_id },
    }
}

fn heartbeat_from_bytes(payload: &[u8]) -> Heartbeat {
    // MAVLink 2 trims trailing zero bytes; pad back to the 9-byte layout.
    let mut p = [0u8; 9];
    let n = payload.len().min(9);
    p[..n].copy_from_slice(&payload[..n]);
    Heartbeat {
        custom_mode: u32::from_le_bytes([p[0], p[1], p[2], p[3]]),
        mav_type: p[4],
        autopilot: autopilot_kind(u32::from(p[5])),
        base_mode: p[6],
        armed: p[6] & MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED.bits() != 0,
        system_status: p[7],
    }
}

/// A position target found in a recorded log (SET_POSITION_TARGET_LOCAL_NED or
/// POSITION_TARGET_LOCAL_NED), whoever sent it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoggedTarget {
    /// Sender's time, ms since boot.
    pub time_boot_ms: u32,
    /// Position, local NED, m, if the type mask uses it.
    pub position: Option<Vec3>,
    /// Acceleration, local NED, m/s^2, if the type mask uses it.
    pub accel: Option<Vec3>,
}

/// Decodes a position target (for replaying logs; the live link never needs one).
/// `None` for other messages, undecodable payloads and frames other than local NED.
pub fn decode_logged_target(
    version: MavlinkVersion,
    message_id: u32,
    payload: &[u8],
) -> Option<LoggedTarget> {
    let (time_boot_ms, frame, mask, p, a) =
        match MavMessage::parse(version, message_id, payload).ok()? {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) => (
                d.time_boot_ms,
                d.coordinate_frame,
                d.type_mask,
                vec3(d.x, d.y, d.z),
                vec3(d.afx, d.afy, d.afz),
            ),
            MavMessage::POSITION_TARGET_LOCAL_NED(d) => (
                d.time_boot_ms,
                d.coordinate_frame,
                d.type_mask,
                vec3(d.x, d.y, d.z),
                vec3(d.afx, d.afy, d.afz),
            ),
            _ => return None,
        };
    if frame != MavFrame::MAV_FRAME_LOCAL_NED {
        return None;
    }
    let uses = |bits: PositionTargetTypemask| !mask.intersects(bits);
    let position = uses(
        PositionTargetTypemask::POSITION_TARGET_TYPEMASK_X_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Y_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Z_IGNORE,
    );
    let accel = uses(
        PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AY_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AZ_IGNORE,
    ) && !mask.contains(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_FORCE_SET);
    Some(LoggedTarget {
        time_boot_ms,
        position: position.then_some(p),
        accel: accel.then_some(a),
    })
}

/// Converts a parsed generated message into fxtrack's own type.
///
/// * LOCAL_POSITION_NED: `time_us = time_boot_ms * 1000`, position and velocity as sent.
/// * ODOMETRY: `time_us = time_usec`. The position is taken as given when `frame_id` is
///   LOCAL_NED or LOCAL_FRD (anything else is [`DecodeError::UnsupportedFrame`]). The
///   velocity is in `child_frame_id`, read from every message because releases differ (the
///   PX4 SIH build flown in 2026-12 sends LOCAL_NED; older PX4 releases sent BODY_FRD): for
///   BODY_FRD, BODY_NED and BODY_OFFSET_NED it is rotated into the local frame by the
///   attitude `q = (w, x, y, z)` (normalised; a NaN or zero quaternion gives a NaN velocity,
///   which the supervisor rejects); for LOCAL_NED and LOCAL_FRD it is kept; other frames are
///   unsupported.
/// * TIMESYNC: `tc1`, `ts1` and the target (0/0 when the sender omitted the extension).
/// * PARAM_REQUEST_READ: `param_index >= 0` reads by index, any negative index by id (PX4's
///   rule; the spec's marker is -1).
/// * Anything fxtrack does not act on becomes [`Inbound::Other`].
pub fn decode(msg: &MavMessage) -> Result<Inbound, DecodeError> {
    Ok(match msg {
        MavMessage::HEARTBEAT(d) => Inbound::Heartbeat(Heartbeat {
            autopilot: autopilot_kind(d.autopilot as u32),
            // MAV_TYPE and MAV_STATE are uint8 on the wire, so these casts are exact.
            mav_type: d.mavtype as u8,
            custom_mode: d.custom_mode,
            armed: d
                .base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
            base_mode: d.base_mode.bits(),
            system_status: d.system_status as u8,
        }),
        MavMessage::LOCAL_POSITION_NED(d) => Inbound::Estimate(Estimate {
            time_us: u64::from(d.time_boot_ms) * 1000,
            p: vec3(d.x, d.y, d.z),
            v: vec3(d.vx, d.vy, d.vz),
            source: EstimateSource::LocalPositionNed,
        }),
        MavMessage::ODOMETRY(d) => Inbound::Estimate(odometry(d)?),
        MavMessage::COMMAND_ACK(d) => Inbound::CommandAck(CommandAck {
            command: d.command as u16,
            result: command_result(d.result),
        }),
        MavMessage::COMMAND_LONG(d) => Inbound::Command(CommandLong {
            target: target(d.target_system, d.target_component),
            command: d.command as u16,
            confirmation: d.confirmation,
            params: [
                d.param1, d.param2, d.param3, d.param4, d.param5, d.param6, d.param7,
            ],
        }),
        MavMessage::PARAM_REQUEST_LIST(d) => Inbound::Param(ParamRequest::List {
            target: target(d.target_system, d.target_component),
        }),
        MavMessage::PARAM_REQUEST_READ(d) => {
            let target = target(d.target_system, d.target_component);
            Inbound::Param(match u16::try_from(d.param_index) {
                Ok(index) => ParamRequest::ReadByIndex { target, index },
                Err(_) => ParamRequest::ReadById {
                    target,
                    id: ParamId(*d.param_id),
                },
            })
        }
        MavMessage::PARAM_SET(d) => Inbound::Param(ParamRequest::Set {
            target: target(d.target_system, d.target_component),
            id: ParamId(*d.param_id),
            value: d.param_value,
            ty: param_type(d.param_type),
        }),
        MavMessage::PARAM_VALUE(d) => Inbound::ParamValue(ParamValue {
            id: ParamId(*d.param_id),
            value: d.param_value,
            ty: param_type(d.param_type),
            count: d.param_count,
            index: d.param_index,
        }),
        MavMessage::STATUSTEXT(d) => {
            let end = d.text.iter().position(|&b| b == 0).unwrap_or(d.text.len());
            Inbound::StatusText(StatusText {
                severity: severity(d.severity),
                text: String::from_utf8_lossy(&d.text[..end]).into_owned(),
                id: d.id,
                chunk_seq: d.chunk_seq,
            })
        }
        MavMessage::TIMESYNC(d) => Inbound::Timesync(Timesync {
            tc1: d.tc1,
            ts1: d.ts1,
            target: target(d.target_system, d.target_component),
        }),
        MavMessage::SETUP_SIGNING(d) => Inbound::SetupSigning(SetupSigning {
            target: target(d.target_system, d.target_component),
            secret_key: d.secret_key,
            initial_timestamp: d.initial_timestamp,
        }),
        other => Inbound::Other {
            message_id: other.message_id(),
        },
    })
}

fn vec3(x: f32, y: f32, z: f32) -> Vec3 {
    Vec3::new(f64::from(x), f64::from(y), f64::from(z))
}

fn target(system: u8, component: u8) -> Target {
    Target { system, component }
}

// BODY_NED and BODY_OFFSET_NED are deprecated but still sent by older firmware.
#[allow(deprecated)]
fn odometry(d: &ODOMETRY_DATA) -> Result<Estimate, DecodeError> {
    let unsupported = |field, frame: MavFrame| DecodeError::UnsupportedFrame {
        message_id: ODOMETRY_DATA::ID,
        field,
        frame: frame as u32,
    };
    match d.frame_id {
        MavFrame::MAV_FRAME_LOCAL_NED | MavFrame::MAV_FRAME_LOCAL_FRD => {}
        other => return Err(unsupported("frame_id", other)),
    }
    let v = vec3(d.vx, d.vy, d.vz);
    let v = match d.child_frame_id {
        MavFrame::MAV_FRAME_LOCAL_NED | MavFrame::MAV_FRAME_LOCAL_FRD => v,
        MavFrame::MAV_FRAME_BODY_FRD
        | MavFrame::MAV_FRAME_BODY_NED
        | MavFrame::MAV_FRAME_BODY_OFFSET_NED => {
            let [w, x, y, z] = d.q.map(f64::from);
            let q = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
            q * v
        }
        other => return Err(unsupported("child_frame_id", other)),
    };
    Ok(Estimate {
        time_us: d.time_usec,
        p: vec3(d.x, d.y, d.z),
        v,
        source: EstimateSource::Odometry,
    })
}

fn autopilot_kind(raw: u32) -> AutopilotKind {
    match raw {
        12 => AutopilotKind::Px4,
        3 => AutopilotKind::ArduPilot,
        8 => AutopilotKind::Invalid,
        // MAV_AUTOPILOT is uint8 on the wire.
        other => AutopilotKind::Other(other as u8),
    }
}

fn command_result(r: MavResult) -> CommandResult {
    match r {
        MavResult::MAV_RESULT_ACCEPTED => CommandResult::Accepted,
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED => CommandResult::TemporarilyRejected,
        MavResult::MAV_RESULT_DENIED => CommandResult::Denied,
        MavResult::MAV_RESULT_UNSUPPORTED => CommandResult::Unsupported,
        MavResult::MAV_RESULT_FAILED => CommandResult::Failed,
        MavResult::MAV_RESULT_IN_PROGRESS => CommandResult::InProgress,
        MavResult::MAV_RESULT_CANCELLED => CommandResult::Cancelled,
        // MAV_RESULT is uint8 on the wire.
        other => CommandResult::Other(other as u8),
    }
}

fn param_type(t: MavParamType) -> ParamType {
    match t {
        MavParamType::MAV_PARAM_TYPE_UINT8 => ParamType::Uint8,
        MavParamType::MAV_PARAM_TYPE_INT8 => ParamType::Int8,
        MavParamType::MAV_PARAM_TYPE_UINT16 => ParamType::Uint16,
        MavParamType::MAV_PARAM_TYPE_INT16 => ParamType::Int16,
        MavParamType::MAV_PARAM_TYPE_UINT32 => ParamType::Uint32,
        MavParamType::MAV_PARAM_TYPE_INT32 => ParamType::Int32,
        MavParamType::MAV_PARAM_TYPE_REAL32 => ParamType::Real32,
        // MAV_PARAM_TYPE is uint8 on the wire.
        other => ParamType::Other(other as u8),
    }
}

fn wire_param_type(t: ParamType) -> Result<MavParamType, EncodeError> {
    Ok(match t {
        ParamType::Uint8 => MavParamType::MAV_PARAM_TYPE_UINT8,
        ParamType::Int8 => MavParamType::MAV_PARAM_TYPE_INT8,
        ParamType::Uint16 => MavParamType::MAV_PARAM_TYPE_UINT16,
        ParamType::Int16 => MavParamType::MAV_PARAM_TYPE_INT16,
        ParamType::Uint32 => MavParamType::MAV_PARAM_TYPE_UINT32,
        ParamType::Int32 => MavParamType::MAV_PARAM_TYPE_INT32,
        ParamType::Real32 => MavParamType::MAV_PARAM_TYPE_REAL32,
        ParamType::Other(7) => MavParamType::MAV_PARAM_TYPE_UINT64,
        ParamType::Other(8) => MavParamType::MAV_PARAM_TYPE_INT64,
        ParamType::Other(10) => MavParamType::MAV_PARAM_TYPE_REAL64,
        ParamType::Other(v) => {
            return Err(EncodeError::InvalidValue {
                field: "param_type",
                value: u32::from(v),
            });
        }
    })
}

fn severity(s: MavSeverity) -> Severity {
    match s {
        MavSeverity::MAV_SEVERITY_EMERGENCY => Severity::Emergency,
        MavSeverity::MAV_SEVERITY_ALERT => Severity::Alert,
        MavSeverity::MAV_SEVERITY_CRITICAL => Severity::Critical,
        MavSeverity::MAV_SEVERITY_ERROR => Severity::Error,
        MavSeverity::MAV_SEVERITY_WARNING => Severity::Warning,
        MavSeverity::MAV_SEVERITY_NOTICE => Severity::Notice,
        MavSeverity::MAV_SEVERITY_INFO => Severity::Info,
        MavSeverity::MAV_SEVERITY_DEBUG => Severity::Debug,
    }
}

fn wire_severity(s: Severity) -> MavSeverity {
    match s {
        Severity::Emergency => MavSeverity::MAV_SEVERITY_EMERGENCY,
        Severity::Alert => MavSeverity::MAV_SEVERITY_ALERT,
        Severity::Critical => MavSeverity::MAV_SEVERITY_CRITICAL,
        Severity::Error => MavSeverity::MAV_SEVERITY_ERROR,
        Severity::Warning => MavSeverity::MAV_SEVERITY_WARNING,
        Severity::Notice => MavSeverity::MAV_SEVERITY_NOTICE,
        Severity::Info => MavSeverity::MAV_SEVERITY_INFO,
        Severity::Debug => MavSeverity::MAV_SEVERITY_DEBUG,
    }
}

fn wire_state(raw: u8) -> Result<MavState, EncodeError> {
    Ok(match raw {
        0 => MavState::MAV_STATE_UNINIT,
        1 => MavState::MAV_STATE_BOOT,
        2 => MavState::MAV_STATE_CALIBRATING,
        3 => MavState::MAV_STATE_STANDBY,
        4 => MavState::MAV_STATE_ACTIVE,
        5 => MavState::MAV_STATE_CRITICAL,
        6 => MavState::MAV_STATE_EMERGENCY,
        7 => MavState::MAV_STATE_POWEROFF,
        8 => MavState::MAV_STATE_FLIGHT_TERMINATION,
        v => {
            return Err(EncodeError::InvalidValue {
                field: "system_status",
                value: u32::from(v),
            });
        }
    })
}

fn wire_command(id: u16) -> Result<MavCmd, EncodeError> {
    // The generated enums have no public integer conversion without adding num-traits; the
    // generated parser has one. A COMMAND_ACK payload starts with the command as u16 LE, and
    // the zero padding of the rest is a valid MAV_RESULT (ACCEPTED).
    COMMAND_ACK_DATA::deser(MavlinkVersion::V2, &id.to_le_bytes())
        .map(|ack| ack.command)
        .map_err(|_| EncodeError::UnknownCommand(id))
}

fn finite(value: f64, field: &'static str) -> Result<f32, EncodeError> {
    // Checked after narrowing: 1e300 is finite as f64 but infinite as f32.
    let narrowed = value as f32;
    if narrowed.is_finite() {
        Ok(narrowed)
    } else {
        Err(EncodeError::NonFinite { field })
    }
}

fn name10(name: &'static str) -> Result<CharArray<NAME_LEN>, EncodeError> {
    if name.len() > NAME_LEN || !name.is_ascii() {
        return Err(EncodeError::BadName { name });
    }
    let mut bytes = [0u8; NAME_LEN];
    bytes[..name.len()].copy_from_slice(name.as_bytes());
    Ok(CharArray::new(bytes))
}

/// The longest prefix of `text` that fits in `max` bytes and ends on a character boundary.
fn truncate_on_char_boundary(text: &str, max: usize) -> &str {
    if text.len() <= max {
        return text;
    }
    let mut end = max;
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    &text[..end]
}

fn setpoint(s: &AccelSetpoint) -> Result<SET_POSITION_TARGET_LOCAL_NED_DATA, EncodeError> {
    let afx = finite(s.accel.x, "accel.x")?;
    let afy = finite(s.accel.y, "accel.y")?;
    let afz = finite(s.accel.z, "accel.z")?;
    let (yaw, mask) = match s.yaw {
        Some(yaw) if yaw.is_finite() => (yaw, TYPE_MASK_ACCEL_YAW),
        Some(_) => return Err(EncodeError::NonFinite { field: "yaw" }),
        None => (0.0, TYPE_MASK_ACCEL),
    };
    Ok(SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms: s.time_boot_ms,
        x: 0.0,
        y: 0.0,
        z: 0.0,
        vx: 0.0,
        vy: 0.0,
        vz: 0.0,
        afx,
        afy,
        afz,
        yaw,
        yaw_rate: 0.0,
        type_mask: PositionTargetTypemask::from_bits_retain(mask),
        target_system: s.target.system,
        target_component: s.target.component,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
    })
}

/// Converts an outbound message into the generated type, every field set explicitly.
///
/// * HEARTBEAT: type ONBOARD_CONTROLLER (18), autopilot INVALID (8), base_mode 0,
///   custom_mode 0, `mavlink_version` 3.
/// * Setpoint: SET_POSITION_TARGET_LOCAL_NED in LOCAL_NED, type mask 0x0C3F (0x083F with
///   yaw), position, velocity and yaw rate 0; non-finite accelerations or yaw are refused.
/// * STATUSTEXT: truncated to 50 bytes on a character boundary (no terminator at exactly 50).
/// * NAMED_VALUE_FLOAT / DEBUG_VECT: names longer than 10 bytes or non-ASCII are refused.
/// * TIMESYNC: `tc1`, `ts1` and the target as given.
pub fn encode(msg: &Outbound) -> Result<MavMessage, EncodeError> {
    Ok(match msg {
        Outbound::Heartbeat(h) => MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: wire_state(h.system_status)?,
            mavlink_version: HEARTBEAT_MAVLINK_VERSION,
        }),
        Outbound::Setpoint(s) => MavMessage::SET_POSITION_TARGET_LOCAL_NED(setpoint(s)?),
        Outbound::Command(c) => MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: c.params[0],
            param2: c.params[1],
            param3: c.params[2],
            param4: c.params[3],
            param5: c.params[4],
            param6: c.params[5],
            param7: c.params[6],
            command: wire_command(c.command)?,
            target_system: c.target.system,
            target_component: c.target.component,
            confirmation: c.confirmation,
        }),
        Outbound::ParamValue(p) => MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: p.value,
            param_count: p.count,
            param_index: p.index,
            param_id: CharArray::new(p.id.0),
            param_type: wire_param_type(p.ty)?,
        }),
        // fxtrack as a parameter client of the autopilot (its configuration at connect).
        Outbound::ParamRequest(ParamRequest::List { target }) => {
            MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
                target_system: target.system,
                target_component: target.component,
            })
        }
        Outbound::ParamRequest(ParamRequest::ReadById { target, id }) => {
            MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                param_index: -1,
                target_system: target.system,
                target_component: target.component,
                param_id: CharArray::new(id.0),
            })
        }
        Outbound::ParamRequest(ParamRequest::ReadByIndex { target, index }) => {
            MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                param_index: i16::try_from(*index).map_err(|_| EncodeError::InvalidValue {
                    field: "param_index",
                    value: u32::from(*index),
                })?,
                target_system: target.system,
                target_component: target.component,
                param_id: CharArray::new([0; 16]),
            })
        }
        Outbound::ParamRequest(ParamRequest::Set {
            target,
            id,
            value,
            ty,
        }) => MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: *value,
            target_system: target.system,
            target_component: target.component,
            param_id: CharArray::new(id.0),
            param_type: wire_param_type(*ty)?,
        }),
        Outbound::StatusText(t) => {
            let text = truncate_on_char_boundary(&t.text, STATUSTEXT_LEN);
            let mut bytes = [0u8; STATUSTEXT_LEN];
            bytes[..text.len()].copy_from_slice(text.as_bytes());
            MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                severity: wire_severity(t.severity),
                text: CharArray::new(bytes),
                id: t.id,
                chunk_seq: t.chunk_seq,
            })
        }
        Outbound::NamedValue(NamedValue {
            time_boot_ms,
            name,
            value,
        }) => MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
            time_boot_ms: *time_boot_ms,
            value: *value,
            name: name10(name)?,
        }),
        Outbound::DebugVect(DebugVect {
            time_usec,
            name,
            value,
        }) => MavMessage::DEBUG_VECT(DEBUG_VECT_DATA {
            time_usec: *time_usec,
            x: value[0],
            y: value[1],
            z: value[2],
            name: name10(name)?,
        }),
        Outbound::Timesync(t) => MavMessage::TIMESYNC(TIMESYNC_DATA {
            tc1: t.tc1,
            ts1: t.ts1,
            target_system: t.target.system,
            target_component: t.target.component,
        }),
    })
}

/// Encodes a message into a MAVLink 2 frame with the given header, signed if `signature` is
/// given.
pub fn encode_frame(
    msg: &Outbound,
    identity: FrameIdentity,
    signature: Option<Signature<'_>>,
) -> Result<EncodedFrame, EncodeError> {
    let wire = encode(msg)?;
    let header = MavHeader {
        system_id: u32::from(identity.system_id),
        component_id: identity.component_id,
        sequence: identity.sequence,
    };
    let mut raw = MAVLinkV2MessageRaw::new();
    match signature {
        Some(s) => {
            raw.serialize_message_for_signing(header, &wire);
            signing::sign(&mut raw, s.key, s.link_id, s.timestamp);
        }
        None => raw.serialize_message(header, &wire),
    }
    Ok(EncodedFrame { raw })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::messages::{CompanionHeartbeat, cmd};
    use mavlink::dialects::ardupilotmega::{LOCAL_POSITION_NED_DATA, SETUP_SIGNING_DATA};

    fn round_trip(msg: &MavMessage) -> Inbound {
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message(MavHeader::default(), msg);
        decode_payload(MavlinkVersion::V2, raw.message_id(), raw.payload()).expect("decodes")
    }

    fn t(system: u8, component: u8) -> Target {
        Target { system, component }
    }

    #[test]
    fn heartbeat_decodes_px4_and_ardupilot() {
        let px4 = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0x0006_0000,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::from_bits_retain(0x81),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        });
        assert_eq!(
            round_trip(&px4),
            Inbound::Heartbeat(Heartbeat {
                autopilot: AutopilotKind::Px4,
                mav_type: 2,
                custom_mode: 0x0006_0000,
                armed: true,
                base_mode: 0x81,
                system_status: 4,
            })
        );
        let apm = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 4,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: MavModeFlag::from_bits_retain(0x59),
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        });
        let Inbound::Heartbeat(h) = round_trip(&apm) else {
            panic!("not a heartbeat");
        };
        assert_eq!(h.autopilot, AutopilotKind::ArduPilot);
        assert!(!h.armed);
        assert_eq!(h.custom_mode, 4);
    }

    #[test]
    fn heartbeat_with_unknown_enum_values_still_decodes() {
        // custom_mode 7, MAV_TYPE 250, MAV_AUTOPILOT 77, base_mode armed, MAV_STATE 42.
        let payload = [7, 0, 0, 0, 250, 77, 0x80, 42, 3];
        assert!(MavMessage::parse(MavlinkVersion::V2, 0, &payload).is_err());
        assert_eq!(
            decode_payload(MavlinkVersion::V2, 0, &payload),
            Ok(Inbound::Heartbeat(Heartbeat {
                autopilot: AutopilotKind::Other(77),
                mav_type: 250,
                custom_mode: 7,
                armed: true,
                base_mode: 0x80,
                system_status: 42,
            }))
        );
    }

    #[test]
    fn local_position_ned_widens_and_converts_time() {
        let msg = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: 123_456,
            x: 1.5,
            y: -2.25,
            z: -10.0,
            vx: 0.1,
            vy: 0.2,
            vz: -0.3,
        });
        assert_eq!(
            round_trip(&msg),
            Inbound::Estimate(Estimate {
                time_us: 123_456_000,
                p: Vec3::new(1.5, -2.25, -10.0),
                v: Vec3::new(f64::from(0.1f32), f64::from(0.2f32), f64::from(-0.3f32)),
                source: EstimateSource::LocalPositionNed,
            })
        );
    }

    fn odometry_msg(q: [f32; 4], child: MavFrame, v: [f32; 3]) -> ODOMETRY_DATA {
        ODOMETRY_DATA {
            time_usec: 42_000_000,
            x: 1.0,
            y: 2.0,
            z: -3.0,
            q,
            vx: v[0],
            vy: v[1],
            vz: v[2],
            rollspeed: 0.0,
            pitchspeed: 0.0,
            yawspeed: 0.0,
            pose_covariance: [f32::NAN; 21],
            velocity_covariance: [f32::NAN; 21],
            frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
            child_frame_id: child,
            reset_counter: 0,
            estimator_type:
                mavlink::dialects::ardupilotmega::MavEstimatorType::MAV_ESTIMATOR_TYPE_VIO,
            quality: 100,
        }
    }

    fn estimate(i: Inbound) -> Estimate {
        match i {
            Inbound::Estimate(e) => e,
            other => panic!("not an estimate: {other:?}"),
        }
    }

    #[test]
    fn odometry_body_velocity_is_rotated_by_yaw_90() {
        // Yaw +90 deg: body forward points East. q = (cos 45, 0, 0, sin 45).
        let h = std::f32::consts::FRAC_1_SQRT_2;
        let d = odometry_msg(
            [h, 0.0, 0.0, h],
            MavFrame::MAV_FRAME_BODY_FRD,
            [1.0, 0.0, 0.5],
        );
        let e = estimate(round_trip(&MavMessage::ODOMETRY(d)));
        assert_eq!(e.time_us, 42_000_000);
        assert_eq!(e.p, Vec3::new(1.0, 2.0, -3.0));
        assert_eq!(e.source, EstimateSource::Odometry);
        // forward 1 m/s -> East; down stays down.
        assert!((e.v - Vec3::new(0.0, 1.0, 0.5)).norm() < 1e-6, "{:?}", e.v);
        // body right (y) -> South (-North) under a 90 deg yaw.
        let d = odometry_msg(
            [h, 0.0, 0.0, h],
            MavFrame::MAV_FRAME_BODY_FRD,
            [0.0, 2.0, 0.0],
        );
        let e = estimate(round_trip(&MavMessage::ODOMETRY(d)));
        assert!((e.v - Vec3::new(-2.0, 0.0, 0.0)).norm() < 1e-6, "{:?}", e.v);
    }

    #[test]
    fn odometry_local_velocity_is_kept() {
        let h = std::f32::consts::FRAC_1_SQRT_2;
        for child in [MavFrame::MAV_FRAME_LOCAL_NED, MavFrame::MAV_FRAME_LOCAL_FRD] {
            let d = odometry_msg([h, 0.0, 0.0, h], child, [1.0, 0.0, 0.5]);
            let e = estimate(round_trip(&MavMessage::ODOMETRY(d)));
            assert_eq!(e.v, Vec3::new(1.0, 0.0, 0.5));
        }
    }

    #[test]
    fn odometry_unnormalised_and_nan_quaternions() {
        // A scaled quaternion is normalised.
        let d = odometry_msg(
            [2.0, 0.0, 0.0, 2.0],
            MavFrame::MAV_FRAME_BODY_FRD,
            [1.0, 0.0, 0.0],
        );
        let e = estimate(round_trip(&MavMessage::ODOMETRY(d)));
        assert!((e.v - Vec3::new(0.0, 1.0, 0.0)).norm() < 1e-6);
        // PX4 marks an unknown attitude with NaN: the velocity is NaN, never a wrong number.
        let d = odometry_msg(
            [f32::NAN, 0.0, 0.0, 0.0],
            MavFrame::MAV_FRAME_BODY_FRD,
            [1.0, 0.0, 0.0],
        );
        let e = estimate(round_trip(&MavMessage::ODOMETRY(d)));
        assert!(e.v.iter().all(|c| c.is_nan()));
    }

    #[test]
    fn odometry_unsupported_frames() {
        let mut d = odometry_msg(
            [1.0, 0.0, 0.0, 0.0],
            MavFrame::MAV_FRAME_LOCAL_ENU,
            [0.0; 3],
        );
        assert_eq!(
            decode(&MavMessage::ODOMETRY(d.clone())),
            Err(DecodeError::UnsupportedFrame {
                message_id: 331,
                field: "child_frame_id",
                frame: 4,
            })
        );
        d.child_frame_id = MavFrame::MAV_FRAME_BODY_FRD;
        d.frame_id = MavFrame::MAV_FRAME_GLOBAL;
        assert!(matches!(
            decode(&MavMessage::ODOMETRY(d)),
            Err(DecodeError::UnsupportedFrame {
                field: "frame_id",
                frame: 0,
                ..
            })
        ));
    }

    #[test]
    fn command_ack_and_long_decode() {
        let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_DO_SET_MODE,
            result: MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
            progress: 0,
            result_param2: 0,
            target_system: 1,
            target_component: 191,
        });
        assert_eq!(
            round_trip(&ack),
            Inbound::CommandAck(CommandAck {
                command: cmd::DO_SET_MODE,
                result: CommandResult::TemporarilyRejected,
            })
        );
        let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            result: MavResult::MAV_RESULT_NOT_IN_CONTROL,
            progress: 0,
            result_param2: 0,
            target_system: 0,
            target_component: 0,
        });
        assert!(matches!(
            round_trip(&ack),
            Inbound::CommandAck(CommandAck {
                command: 400,
                result: CommandResult::Other(10)
            })
        ));
        let long = encode(&Outbound::Command(CommandLong {
            target: t(1, 1),
            command: cmd::DO_SET_MODE,
            confirmation: 2,
            params: [1.0, 6.0, 0.0, 0.0, 0.0, 0.0, f32::NAN],
        }))
        .expect("encodes");
        let Inbound::Command(c) = round_trip(&long) else {
            panic!("not a command");
        };
        assert_eq!(c.target, t(1, 1));
        assert_eq!(c.command, 176);
        assert_eq!(c.confirmation, 2);
        assert_eq!(c.params[..6], [1.0, 6.0, 0.0, 0.0, 0.0, 0.0]);
        assert!(
            c.params[6].is_nan(),
            "NaN params (\"unchanged\") pass through"
        );
    }

    #[test]
    fn param_requests_decode() {
        let id = ParamId::new("FXT_KP_XY").expect("id");
        let list = MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 191,
        });
        assert_eq!(
            round_trip(&list),
            Inbound::Param(ParamRequest::List { target: t(1, 191) })
        );
        let read = |param_index: i16| {
            MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                param_index,
                target_system: 1,
                target_component: 0,
                param_id: CharArray::new(id.0),
            })
        };
        assert_eq!(
            round_trip(&read(-1)),
            Inbound::Param(ParamRequest::ReadById {
                target: t(1, 0),
                id
            })
        );
        assert_eq!(
            round_trip(&read(7)),
            Inbound::Param(ParamRequest::ReadByIndex {
                target: t(1, 0),
                index: 7
            })
        );
        // A full 16-byte id (no terminator) survives exactly.
        let long_id = ParamId::new("ABCDEFGHIJKLMNOP").expect("16 bytes");
        let set = MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: 0.25,
            target_system: 1,
            target_component: 191,
            param_id: CharArray::new(long_id.0),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        });
        assert_eq!(
            round_trip(&set),
            Inbound::Param(ParamRequest::Set {
                target: t(1, 191),
                id: long_id,
                value: 0.25,
                ty: ParamType::Real32,
            })
        );
    }

    #[test]
    fn param_requests_fxtrack_sends_decode_as_sent() {
        let target = t(1, 1);
        let id = ParamId::new("GUID_OPTIONS").expect("id");
        for req in [
            ParamRequest::List { target },
            ParamRequest::ReadById { target, id },
            ParamRequest::ReadByIndex { target, index: 12 },
            ParamRequest::Set {
                target,
                id,
                value: 48.0,
                ty: ParamType::Int32,
            },
        ] {
            let wire = encode(&Outbound::ParamRequest(req)).expect("encodes");
            assert_eq!(round_trip(&wire), Inbound::Param(req));
        }
        let past = ParamRequest::ReadByIndex {
            target,
            index: 40_000,
        };
        assert!(encode(&Outbound::ParamRequest(past)).is_err());
    }

    #[test]
    fn param_value_both_ways() {
        let pv = ParamValue {
            id: ParamId::new("FXT_RATE").expect("id"),
            value: 50.0,
            ty: ParamType::Real32,
            count: 12,
            index: 3,
        };
        let wire = encode(&Outbound::ParamValue(pv)).expect("encodes");
        assert_eq!(round_trip(&wire), Inbound::ParamValue(pv));
        let bad = ParamValue {
            ty: ParamType::Other(99),
            ..pv
        };
        assert_eq!(
            encode(&Outbound::ParamValue(bad)).map(|_| ()),
            Err(EncodeError::InvalidValue {
                field: "param_type",
                value: 99
            })
        );
    }

    #[test]
    fn statustext_truncates_on_char_boundary() {
        let text = "é".repeat(30); // 60 bytes, 2 per char
        let wire = encode(&Outbound::StatusText(StatusText::single(
            Severity::Warning,
            text,
        )))
        .expect("encodes");
        let Inbound::StatusText(s) = round_trip(&wire) else {
            panic!("not statustext");
        };
        assert_eq!(s.severity, Severity::Warning);
        assert_eq!(s.text, "é".repeat(25));
        // Three-byte chars: 50 is not a boundary (48 is).
        let wire = encode(&Outbound::StatusText(StatusText::single(
            Severity::Info,
            "€".repeat(20),
        )))
        .expect("encodes");
        let Inbound::StatusText(s) = round_trip(&wire) else {
            panic!("not statustext");
        };
        assert_eq!(s.text, "€".repeat(16));
        // Exactly 50 ASCII bytes: no terminator, nothing lost.
        let fifty = "x".repeat(50);
        let wire = encode(&Outbound::StatusText(StatusText::single(
            Severity::Info,
            fifty.clone(),
        )))
        .expect("encodes");
        assert!(matches!(round_trip(&wire), Inbound::StatusText(s) if s.text == fifty));
    }

    #[test]
    fn heartbeat_encoding_sets_every_field() {
        let wire = encode(&Outbound::Heartbeat(CompanionHeartbeat {
            system_status: 4,
        }))
        .expect("encodes");
        let MavMessage::HEARTBEAT(d) = &wire else {
            panic!("not a heartbeat");
        };
        assert_eq!(d.mavtype as u32, 18);
        assert_eq!(d.autopilot as u32, 8);
        assert_eq!(d.base_mode.bits(), 0, "never claims to be armed");
        assert_eq!(d.custom_mode, 0);
        assert_eq!(d.system_status as u32, 4);
        assert_eq!(d.mavlink_version, 3);
        assert!(matches!(
            encode(&Outbound::Heartbeat(CompanionHeartbeat {
                system_status: 9
            })),
            Err(EncodeError::InvalidValue {
                field: "system_status",
                value: 9
            })
        ));
    }

    fn setpoint_data(s: AccelSetpoint) -> SET_POSITION_TARGET_LOCAL_NED_DATA {
        match encode(&Outbound::Setpoint(s)).expect("encodes") {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) => d,
            other => panic!("unexpected {other:?}"),
        }
    }

    #[test]
    fn setpoint_is_acceleration_only_in_local_ned() {
        let s = AccelSetpoint {
            target: t(1, 1),
            time_boot_ms: 9_000,
            accel: Vec3::new(0.5, -0.25, -1.0),
            yaw: None,
        };
        let d = setpoint_data(s);
        assert_eq!(d.type_mask.bits(), 0x0C3F);
        assert_eq!(d.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED);
        assert_eq!((d.afx, d.afy, d.afz), (0.5, -0.25, -1.0));
        assert_eq!(
            [d.x, d.y, d.z, d.vx, d.vy, d.vz, d.yaw, d.yaw_rate],
            [0.0; 8]
        );
        assert_eq!((d.target_system, d.target_component), (1, 1));
        assert_eq!(d.time_boot_ms, 9_000);
        let d = setpoint_data(AccelSetpoint {
            yaw: Some(1.5),
            ..s
        });
        assert_eq!(d.type_mask.bits(), 0x083F);
        assert_eq!(d.yaw, 1.5);
    }

    #[test]
    fn setpoint_refuses_non_finite_values() {
        let s = AccelSetpoint {
            target: t(1, 1),
            time_boot_ms: 0,
            accel: Vec3::zeros(),
            yaw: None,
        };
        for (accel, field) in [
            (Vec3::new(f64::NAN, 0.0, 0.0), "accel.x"),
            (Vec3::new(0.0, f64::INFINITY, 0.0), "accel.y"),
            (Vec3::new(0.0, 0.0, 1e300), "accel.z"),
        ] {
            assert_eq!(
                encode(&Outbound::Setpoint(AccelSetpoint { accel, ..s })).map(|_| ()),
                Err(EncodeError::NonFinite { field })
            );
        }
        assert_eq!(
            encode(&Outbound::Setpoint(AccelSetpoint {
                yaw: Some(f32::NAN),
                ..s
            }))
            .map(|_| ()),
            Err(EncodeError::NonFinite { field: "yaw" })
        );
    }

    #[test]
    fn named_value_and_debug_vect() {
        let nv = encode(&Outbound::NamedValue(NamedValue {
            time_boot_ms: 5,
            name: "adp_w_norm",
            value: 2.5,
        }))
        .expect("10 bytes fits");
        let MavMessage::NAMED_VALUE_FLOAT(d) = nv else {
            panic!("not nvf");
        };
        assert_eq!(d.name.to_str(), Ok("adp_w_norm"));
        assert_eq!((d.time_boot_ms, d.value), (5, 2.5));
        assert_eq!(
            encode(&Outbound::NamedValue(NamedValue {
                time_boot_ms: 0,
                name: "eleven_char",
                value: 0.0,
            }))
            .map(|_| ()),
            Err(EncodeError::BadName {
                name: "eleven_char"
            })
        );
        let dv = encode(&Outbound::DebugVect(DebugVect {
            time_usec: 77,
            name: "dhat",
            value: [1.0, 2.0, 3.0],
        }))
        .expect("encodes");
        let MavMessage::DEBUG_VECT(d) = dv else {
            panic!("not debug_vect");
        };
        assert_eq!((d.time_usec, d.x, d.y, d.z), (77, 1.0, 2.0, 3.0));
        assert_eq!(d.name.to_str(), Ok("dhat"));
        assert!(matches!(
            encode(&Outbound::DebugVect(DebugVect {
                time_usec: 0,
                name: "dé",
                value: [0.0; 3]
            })),
            Err(EncodeError::BadName { .. })
        ));
    }

    #[test]
    fn setup_signing_and_others() {
        let msg = MavMessage::SETUP_SIGNING(SETUP_SIGNING_DATA {
            initial_timestamp: 123,
            target_system: 1,
            target_component: 191,
            secret_key: [7; 32],
        });
        assert_eq!(
            round_trip(&msg),
            Inbound::SetupSigning(SetupSigning {
                target: t(1, 191),
                secret_key: [7; 32],
                initial_timestamp: 123,
            })
        );
        let sp = encode(&Outbound::Setpoint(AccelSetpoint {
            target: t(1, 1),
            time_boot_ms: 0,
            accel: Vec3::zeros(),
            yaw: None,
        }))
        .expect("encodes");
        assert_eq!(round_trip(&sp), Inbound::Other { message_id: 84 });
    }

    #[test]
    fn unknown_command_id_is_refused() {
        assert_eq!(
            wire_command(cmd::COMPONENT_ARM_DISARM),
            Ok(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM)
        );
        assert_eq!(
            wire_command(65_000),
            Err(EncodeError::UnknownCommand(65_000))
        );
    }

    #[test]
    fn extra_crc_knows_known_ids_only() {
        assert_eq!(extra_crc(0), Some(50));
        assert_eq!(extra_crc(84), Some(143));
        assert_eq!(extra_crc(9_999), None);
    }

    #[test]
    fn decode_errors_by_kind() {
        // COMMAND_ACK with a MAV_CMD the dialect lacks.
        assert!(matches!(
            decode_payload(MavlinkVersion::V2, 77, &[0xe8, 0xfd, 0]),
            Err(DecodeError::InvalidEnum {
                message_id: 77,
                enum_type: "MavCmd",
                ..
            })
        ));
        assert_eq!(
            decode_payload(MavlinkVersion::V2, 9_999, &[0]),
            Err(DecodeError::UnknownMessage(9_999))
        );
    }

    #[test]
    fn timesync_request_decodes_and_the_answer_encodes() {
        // A request from PX4 (system 1, component 1): tc1 = 0, its time in ts1.
        let req = MavMessage::TIMESYNC(TIMESYNC_DATA {
            tc1: 0,
            ts1: 1_234_567_890_123,
            target_system: 0,
            target_component: 0,
        });
        let Inbound::Timesync(t) = round_trip(&req) else {
            panic!("not a timesync");
        };
        assert!(t.is_request());
        assert_eq!(t.ts1, 1_234_567_890_123);
        assert_eq!(t.target, super::target(0, 0));
        let answer = t.answer(42_000_000_000, super::target(1, 1));
        let MavMessage::TIMESYNC(d) = encode(&Outbound::Timesync(answer)).expect("encodes") else {
            panic!("not a timesync");
        };
        assert_eq!(
            (d.tc1, d.ts1, d.target_system, d.target_component),
            (42_000_000_000, 1_234_567_890_123, 1, 1),
            "tc1 = our time, ts1 echoed, addressed to the requester"
        );
        // The answer is not a request, even at time 0.
        assert!(!t.answer(0, super::target(1, 1)).is_request());
    }
}
