//! fxtrack's own MAVLink-level message types.
//!
//! Everything above the codec speaks these types, never the generated `mavlink` crate types:
//! units are SI and `f64` where they feed the control core, enums are closed where fxtrack
//! acts on them and keep the raw value otherwise. MAVLink ids used below are common.xml
//! values.

use crate::control::types::Vec3;

/// Which link a frame came from or goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum LinkId {
    /// The link to the vehicle (autopilot); the only one that commands it.
    Vehicle,
    /// fxtrack's own optional ground-station link (`--gcs`).
    Gcs,
}

/// The header of a received frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    /// Sender's system id (MAVLink 2.1 allows 32-bit ids; fxtrack only talks to ids <= 255).
    pub system_id: u32,
    /// Sender's component id.
    pub component_id: u8,
    /// Sender's sequence number (for loss statistics).
    pub sequence: u8,
    /// True for MAVLink 2 frames that carried a signature the transport verified.
    pub signed: bool,
    /// True for MAVLink 1 frames.
    pub v1: bool,
}

/// Who a message is addressed to (`target_system`, `target_component`); 0 means all.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Target {
    /// Target system id, 0 = broadcast.
    pub system: u8,
    /// Target component id, 0 = all components.
    pub component: u8,
}

impl Target {
    /// True if a message with this target is for component `component` of `system`.
    pub fn includes(self, system: u8, component: u8) -> bool {
        (self.system == 0 || self.system == system)
            && (self.component == 0 || self.component == component)
    }
}

/// The autopilot family named in a heartbeat (`MAV_AUTOPILOT`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AutopilotKind {
    /// `MAV_AUTOPILOT_PX4` (12).
    Px4,
    /// `MAV_AUTOPILOT_ARDUPILOTMEGA` (3).
    ArduPilot,
    /// `MAV_AUTOPILOT_INVALID` (8): not an autopilot (a GCS, a companion, a camera...).
    Invalid,
    /// Any other value.
    Other(u8),
}

/// A received HEARTBEAT (0).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Heartbeat {
    /// Autopilot family.
    pub autopilot: AutopilotKind,
    /// `MAV_TYPE` as its raw value (2 = quadrotor, 6 = GCS, 18 = onboard controller).
    pub mav_type: u8,
    /// Autopilot-specific mode (PX4: `main << 16 | sub << 24`; ArduPilot: mode number).
    pub custom_mode: u32,
    /// `MAV_MODE_FLAG_SAFETY_ARMED` was set.
    pub armed: bool,
    /// Raw `base_mode` bits (never used to infer the mode).
    pub base_mode: u8,
    /// Raw `MAV_STATE`.
    pub system_status: u8,
}

/// Where an estimate came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EstimateSource {
    /// LOCAL_POSITION_NED (32).
    LocalPositionNed,
    /// ODOMETRY (331); the codec reads its frame fields and rotates a body-frame velocity
    /// (older PX4 releases) into NED, and keeps a LOCAL_NED one (PX4 SIH, 2026-12).
    Odometry,
}

/// Which estimate source to fly on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum EstimateChoice {
    /// LOCAL_POSITION_NED if it arrives, else ODOMETRY if only that arrives.
    #[default]
    Auto,
    /// Only LOCAL_POSITION_NED.
    LocalPositionNed,
    /// Only ODOMETRY.
    Odometry,
}

impl EstimateChoice {
    /// The configuration spellings: `auto`, `local_position_ned`, `odometry`.
    pub const NAMES: [&'static str; 3] = ["auto", "local_position_ned", "odometry"];

    /// Parses a configuration value.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "auto" => Some(Self::Auto),
            "local_position_ned" => Some(Self::LocalPositionNed),
            "odometry" => Some(Self::Odometry),
            _ => None,
        }
    }
}

/// A state estimate in the vehicle's local NED frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// Vehicle time of the sample, microseconds since the autopilot booted.
    pub time_us: u64,
    /// Position, m, NED.
    pub p: Vec3,
    /// Velocity, m/s, NED.
    pub v: Vec3,
    /// The message it came from.
    pub source: EstimateSource,
}

/// `MAV_RESULT` of a COMMAND_ACK.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandResult {
    /// 0
    Accepted,
    /// 1
    TemporarilyRejected,
    /// 2
    Denied,
    /// 3
    Unsupported,
    /// 4
    Failed,
    /// 5
    InProgress,
    /// 6
    Cancelled,
    /// Any other value.
    Other(u8),
}

/// A received COMMAND_ACK (77).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CommandAck {
    /// `MAV_CMD` id the ack is for.
    pub command: u16,
    /// Result.
    pub result: CommandResult,
}

/// A COMMAND_LONG (76), sent or received.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandLong {
    /// Addressee.
    pub target: Target,
    /// `MAV_CMD` id.
    pub command: u16,
    /// Confirmation counter (0 on first transmission, incremented on each retry).
    pub confirmation: u8,
    /// param1..param7.
    pub params: [f32; 7],
}

/// MAVLink command ids fxtrack sends.
pub mod cmd {
    /// MAV_CMD_NAV_TAKEOFF: param7 = altitude (m).
    pub const NAV_TAKEOFF: u16 = 22;
    /// MAV_CMD_NAV_LAND.
    pub const NAV_LAND: u16 = 21;
    /// MAV_CMD_DO_SET_MODE: param1 = 1 (custom), param2 = main/custom mode, param3 = sub mode.
    pub const DO_SET_MODE: u16 = 176;
    /// MAV_CMD_COMPONENT_ARM_DISARM: param1 = 1 arm, 0 disarm.
    pub const COMPONENT_ARM_DISARM: u16 = 400;
    /// MAV_CMD_SET_MESSAGE_INTERVAL: param1 = message id, param2 = interval (us).
    pub const SET_MESSAGE_INTERVAL: u16 = 511;
    /// MAV_CMD_REQUEST_MESSAGE: param1 = message id.
    pub const REQUEST_MESSAGE: u16 = 512;
}

/// A parameter id: at most 16 bytes, NUL-padded, no terminator when exactly 16 long.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ParamId(pub [u8; 16]);

impl ParamId {
    /// Builds an id; `None` if `name` is longer than 16 bytes or not ASCII (never truncates).
    pub fn new(name: &str) -> Option<Self> {
        if name.len() > 16 || !name.is_ascii() {
            return None;
        }
        let mut bytes = [0u8; 16];
        bytes[..name.len()].copy_from_slice(name.as_bytes());
        Some(Self(bytes))
    }

    /// The id as text, up to the first NUL; `None` if it is not valid UTF-8.
    pub fn as_str(&self) -> Option<&str> {
        let end = self.0.iter().position(|&b| b == 0).unwrap_or(16);
        std::str::from_utf8(&self.0[..end]).ok()
    }
}

/// `MAV_PARAM_TYPE`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamType {
    /// 1
    Uint8,
    /// 2
    Int8,
    /// 3
    Uint16,
    /// 4
    Int16,
    /// 5
    Uint32,
    /// 6
    Int32,
    /// 9
    Real32,
    /// Any other value (UINT64, INT64, REAL64 or unknown).
    Other(u8),
}

/// A parameter-protocol request addressed to some component.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ParamRequest {
    /// PARAM_REQUEST_LIST (21).
    List {
        /// Addressee.
        target: Target,
    },
    /// PARAM_REQUEST_READ (20) by id (`param_index == -1`).
    ReadById {
        /// Addressee.
        target: Target,
        /// Parameter id.
        id: ParamId,
    },
    /// PARAM_REQUEST_READ (20) by index (`param_index >= 0`; the id is ignored).
    ReadByIndex {
        /// Addressee.
        target: Target,
        /// Parameter index.
        index: u16,
    },
    /// PARAM_SET (23).
    Set {
        /// Addressee.
        target: Target,
        /// Parameter id.
        id: ParamId,
        /// The value as sent: a float, or an integer encoded per the vehicle's convention.
        value: f32,
        /// Declared type.
        ty: ParamType,
    },
}

impl ParamRequest {
    /// The addressee of the request.
    pub fn target(&self) -> Target {
        match *self {
            ParamRequest::List { target }
            | ParamRequest::ReadById { target, .. }
            | ParamRequest::ReadByIndex { target, .. }
            | ParamRequest::Set { target, .. } => target,
        }
    }
}

/// A PARAM_VALUE (22) to send.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamValue {
    /// Parameter id.
    pub id: ParamId,
    /// Value on the wire (already encoded for integer types).
    pub value: f32,
    /// Type.
    pub ty: ParamType,
    /// Total number of parameters of the component.
    pub count: u16,
    /// Index of this parameter.
    pub index: u16,
}

/// `MAV_SEVERITY`, 0 (emergency) .. 7 (debug).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Severity {
    /// 0
    Emergency,
    /// 1
    Alert,
    /// 2
    Critical,
    /// 3
    Error,
    /// 4
    Warning,
    /// 5
    Notice,
    /// 6
    Info,
    /// 7
    Debug,
}

/// A STATUSTEXT (253); the codec truncates `text` at 50 bytes on a character boundary.
/// Longer texts are sent as chunks ([`StatusText::chunks`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StatusText {
    /// Severity.
    pub severity: Severity,
    /// Text, ASCII preferred.
    pub text: String,
    /// Chunked-message id (MAVLink 2 extension): 0 for a text sent whole, otherwise the same
    /// non-zero id on every chunk of one text.
    pub id: u16,
    /// Index of this chunk within its text (0 when sent whole).
    pub chunk_seq: u8,
}

/// Bytes of text one STATUSTEXT carries.
pub const STATUSTEXT_CHUNK: usize = 50;

/// Most chunks one text is split into (longer texts are cut, marked with `...`).
pub const STATUSTEXT_MAX_CHUNKS: usize = 4;

impl StatusText {
    /// A text that fits one frame (longer ones are truncated by the codec).
    pub fn single(severity: Severity, text: impl Into<String>) -> Self {
        Self {
            severity,
            text: text.into(),
            id: 0,
            chunk_seq: 0,
        }
    }

    /// `text` as the STATUSTEXT frames that carry it whole, as MAVLink 2 chunks it: a text of
    /// at most 50 bytes is one frame with id 0; a longer one is split into chunks sharing the
    /// non-zero `id`, with `chunk_seq` counting up from 0.
    ///
    /// Splits fall after the last space that fits (a word longer than half a chunk is cut on
    /// a character boundary), so a ground station that ignores the extension (MAVLink 1,
    /// older MAVProxy) shows whole words on each line instead of "requesting offbo" / "ard".
    /// Every chunk but the last is padded with spaces to the full 50 bytes: MAVLink reads a
    /// NUL in a chunk as "this was the last one", so a short chunk would end the text for a
    /// ground station that joins them. The last chunk is shorter than 50 bytes (an empty one
    /// follows a full one) so its NUL ends the text. At most [`STATUSTEXT_MAX_CHUNKS`]
    /// chunks; a text too long for them is cut at a word and ends in `...`.
    pub fn chunks(severity: Severity, text: &str, id: u16) -> Vec<StatusText> {
        if text.len() <= STATUSTEXT_CHUNK {
            return vec![Self::single(severity, text)];
        }
        let id = id.max(1);
        let chunk = |text: String, seq: usize| Self {
            severity,
            text,
            id,
            // At most STATUSTEXT_MAX_CHUNKS (4) chunks.
            chunk_seq: seq as u8,
        };
        let mut out = Vec::with_capacity(STATUSTEXT_MAX_CHUNKS);
        let mut rest = text;
        loop {
            let seq = out.len();
            if seq + 1 == STATUSTEXT_MAX_CHUNKS && rest.len() >= STATUSTEXT_CHUNK {
                // The last chunk allowed: cut, marked, and short enough to carry its NUL.
                let end = word_cut(rest, STATUSTEXT_CHUNK - 4);
                out.push(chunk(format!("{}...", rest[..end].trim_end()), seq));
                return out;
            }
            if rest.len() < STATUSTEXT_CHUNK {
                out.push(chunk(rest.to_owned(), seq));
                return out;
            }
            if rest.len() == STATUSTEXT_CHUNK {
                // A full last chunk has no terminator: close the text with an empty one.
                out.push(chunk(rest.to_owned(), seq));
                out.push(chunk(String::new(), seq + 1));
                return out;
            }
            let end = word_cut(rest, STATUSTEXT_CHUNK);
            let mut text = rest[..end].to_owned();
            while text.len() < STATUSTEXT_CHUNK {
                text.push(' ');
            }
            out.push(chunk(text, seq));
            rest = &rest[end..];
        }
    }
}

/// Where to cut `text` (longer than `max` bytes) for a piece of at most `max` bytes: after
/// the last space that fits, or at `max` when a space follows it; on a character boundary
/// at most `max` when the piece would otherwise be shorter than half of `max` (a very long
/// word).
fn word_cut(text: &str, max: usize) -> usize {
    if text.as_bytes().get(max) == Some(&b' ') {
        return max;
    }
    match text[..floor_boundary(text, max)].rfind(' ') {
        Some(space) if space + 1 >= max / 2 => space + 1,
        _ => floor_boundary(text, max),
    }
}

/// The largest character boundary of `text` at most `max`.
fn floor_boundary(text: &str, max: usize) -> usize {
    let mut end = max.min(text.len());
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    end
}

/// A TIMESYNC (111), received or sent. A request has `tc1 == 0` and the requester's time in
/// `ts1`; the answer carries the responder's time in `tc1`, echoes `ts1`, and is addressed
/// to the requester (`target`, MAVLink 2 extension fields; 0/0 from senders without them).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Timesync {
    /// Responder's timestamp, ns (0 in a request).
    pub tc1: i64,
    /// Requester's timestamp, ns (echoed in the answer).
    pub ts1: i64,
    /// Addressee: in a request 0 (broadcast) or a specific system/component; in an answer
    /// the requester.
    pub target: Target,
}

impl Timesync {
    /// Whether this is a request (MAVLink: `tc1 == 0`).
    pub fn is_request(&self) -> bool {
        self.tc1 == 0
    }

    /// The answer to this request from a responder whose clock reads `now_ns`, addressed to
    /// the requester `(system, component)`.
    pub fn answer(&self, now_ns: i64, requester: Target) -> Timesync {
        Timesync {
            // 0 would read as another request.
            tc1: now_ns.max(1),
            ts1: self.ts1,
            target: requester,
        }
    }
}

/// A SETUP_SIGNING (256) request. Its `Debug` never prints the key.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct SetupSigning {
    /// Addressee.
    pub target: Target,
    /// The new 32-byte secret key.
    pub secret_key: [u8; 32],
    /// Initial timestamp, 10 us units since 2015-01-01 00:00 UTC.
    pub initial_timestamp: u64,
}

impl std::fmt::Debug for SetupSigning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SetupSigning")
            .field("target", &self.target)
            .field("secret_key", &"<redacted>")
            .field("initial_timestamp", &self.initial_timestamp)
            .finish()
    }
}

/// A message fxtrack understands, decoded from a received frame.
#[derive(Debug, Clone, PartialEq)]
pub enum Inbound {
    /// HEARTBEAT.
    Heartbeat(Heartbeat),
    /// LOCAL_POSITION_NED or ODOMETRY.
    Estimate(Estimate),
    /// COMMAND_ACK.
    CommandAck(CommandAck),
    /// COMMAND_LONG addressed to someone.
    Command(CommandLong),
    /// PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET.
    Param(ParamRequest),
    /// PARAM_VALUE from another component (for example the autopilot's own parameters).
    ParamValue(ParamValue),
    /// STATUSTEXT.
    StatusText(StatusText),
    /// SETUP_SIGNING.
    SetupSigning(SetupSigning),
    /// TIMESYNC.
    Timesync(Timesync),
    /// A valid message fxtrack does not act on; only its id is kept.
    Other {
        /// MAVLink message id.
        message_id: u32,
    },
}

/// A received, decoded frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Received {
    /// Which link it arrived on.
    pub link: LinkId,
    /// Its header.
    pub header: Header,
    /// Its content.
    pub message: Inbound,
}

/// An acceleration-only SET_POSITION_TARGET_LOCAL_NED (84), type mask 0x0C3F (0x083F with
/// yaw), frame MAV_FRAME_LOCAL_NED.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AccelSetpoint {
    /// Addressee (the vehicle's system and autopilot component).
    pub target: Target,
    /// Vehicle time of the estimate this setpoint answers, ms since boot.
    pub time_boot_ms: u32,
    /// Kinematic acceleration in local NED, m/s^2 (the autopilot adds gravity).
    pub accel: Vec3,
    /// Yaw setpoint, rad; `None` ignores yaw.
    pub yaw: Option<f32>,
}

/// Named values for live telemetry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NamedValue {
    /// Vehicle time, ms since boot.
    pub time_boot_ms: u32,
    /// Name, at most 10 ASCII bytes (longer names are rejected by the codec).
    pub name: &'static str,
    /// Value.
    pub value: f32,
}

/// A DEBUG_VECT (250).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DebugVect {
    /// Vehicle time, us since boot.
    pub time_usec: u64,
    /// Name, at most 10 ASCII bytes.
    pub name: &'static str,
    /// Values.
    pub value: [f32; 3],
}

/// fxtrack's own HEARTBEAT: type ONBOARD_CONTROLLER (18), autopilot INVALID (8).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CompanionHeartbeat {
    /// `MAV_STATE` raw value (3 standby, 4 active, 5 critical).
    pub system_status: u8,
}

/// A message fxtrack sends.
#[derive(Debug, Clone, PartialEq)]
pub enum Outbound {
    /// fxtrack's HEARTBEAT.
    Heartbeat(CompanionHeartbeat),
    /// An acceleration setpoint.
    Setpoint(AccelSetpoint),
    /// A COMMAND_LONG.
    Command(CommandLong),
    /// A PARAM_VALUE.
    ParamValue(ParamValue),
    /// A parameter request to another component (fxtrack reading or setting the
    /// autopilot's own parameters).
    ParamRequest(ParamRequest),
    /// A STATUSTEXT.
    StatusText(StatusText),
    /// A NAMED_VALUE_FLOAT (251).
    NamedValue(NamedValue),
    /// A DEBUG_VECT (250).
    DebugVect(DebugVect),
    /// A TIMESYNC (111) answer.
    Timesync(Timesync),
}

/// A message to send and where to send it.
#[derive(Debug, Clone, PartialEq)]
pub struct Transmit {
    /// The link; `None` sends on every link (telemetry, heartbeats, parameter echoes).
    pub link: Option<LinkId>,
    /// The message.
    pub message: Outbound,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn texts(chunks: &[StatusText]) -> Vec<&str> {
        chunks.iter().map(|c| c.text.as_str()).collect()
    }

    #[test]
    fn short_statustext_is_one_frame_with_id_zero() {
        let c = StatusText::chunks(Severity::Info, "fxtrack: offboard control engaged", 7);
        assert_eq!(
            c,
            vec![StatusText::single(
                Severity::Info,
                "fxtrack: offboard control engaged"
            )]
        );
        let fifty = "x".repeat(50);
        let c = StatusText::chunks(Severity::Info, &fifty, 7);
        assert_eq!(
            (c.len(), c[0].id, c[0].text.as_str()),
            (1, 0, fifty.as_str())
        );
    }

    #[test]
    fn long_statustext_is_chunked_and_terminated() {
        let text: String = (0..120)
            .map(|i| char::from(b'a' + (i % 26) as u8))
            .collect();
        let c = StatusText::chunks(Severity::Warning, &text, 9);
        assert_eq!(texts(&c).concat(), text);
        assert_eq!(
            c.iter().map(|c| c.text.len()).collect::<Vec<_>>(),
            [50, 50, 20]
        );
        assert!(
            c.iter()
                .all(|c| c.id == 9 && c.severity == Severity::Warning)
        );
        assert_eq!(c.iter().map(|c| c.chunk_seq).collect::<Vec<_>>(), [0, 1, 2]);
        // A multiple of 50 bytes ends with an empty chunk, the receiver's terminator.
        let c = StatusText::chunks(Severity::Info, &"y".repeat(100), 3);
        assert_eq!(
            c.iter().map(|c| c.text.len()).collect::<Vec<_>>(),
            [50, 50, 0]
        );
        // Id 0 is reserved for unchunked texts.
        assert_eq!(StatusText::chunks(Severity::Info, &text, 0)[0].id, 1);
    }

    #[test]
    fn chunks_split_on_char_boundaries_and_cap_the_length() {
        let text = "€".repeat(30); // 90 bytes, 3 per char: 48 + 42, the first padded to 50
        let c = StatusText::chunks(Severity::Info, &text, 1);
        assert_eq!(texts(&c).concat().replace(' ', ""), text);
        assert_eq!(c.iter().map(|c| c.text.len()).collect::<Vec<_>>(), [50, 42]);
        assert_eq!(c[0].text.trim_end(), "€".repeat(16));
        let huge = "z".repeat(1000);
        let c = StatusText::chunks(Severity::Info, &huge, 1);
        assert_eq!(c.len(), STATUSTEXT_MAX_CHUNKS);
        let all = texts(&c).concat();
        assert!(all.ends_with("...") && all.len() < STATUSTEXT_CHUNK * STATUSTEXT_MAX_CHUNKS);
        assert!(c.last().is_some_and(|l| l.text.len() < STATUSTEXT_CHUNK));
    }

    /// Checks what a ground station needs of `text`'s chunks: each fits one frame; a single
    /// frame has id 0; chunks share a non-zero id with consecutive `chunk_seq` from 0; every
    /// chunk but the last is a full 50 bytes (no NUL, which would end the text) and the last
    /// is shorter (its NUL ends it); joined, the words are the text's (a cut text ends in
    /// `...`); no word is split across two chunks unless it is longer than half a chunk.
    pub(crate) fn assert_chunked_well(text: &str, c: &[StatusText]) {
        assert!(c.iter().all(|c| c.text.len() <= STATUSTEXT_CHUNK), "{c:?}");
        if c.len() == 1 {
            assert_eq!((c[0].id, c[0].chunk_seq, c[0].text.as_str()), (0, 0, text));
            return;
        }
        let id = c[0].id;
        assert_ne!(id, 0, "{c:?}");
        for (i, k) in c.iter().enumerate() {
            assert_eq!((k.id, usize::from(k.chunk_seq)), (id, i), "{c:?}");
            let last = i + 1 == c.len();
            assert_eq!(
                k.text.len() == STATUSTEXT_CHUNK,
                !last,
                "chunk {i} of {}: {:?}",
                c.len(),
                k.text
            );
        }
        let joined = c.iter().map(|k| k.text.as_str()).collect::<String>();
        let words = |t: &str| t.split_whitespace().map(str::to_owned).collect::<Vec<_>>();
        let (got, want) = (words(&joined), words(text));
        if joined.ends_with("...") && !text.ends_with("...") {
            assert!(got.len() <= want.len(), "{joined:?}");
        } else {
            assert_eq!(got, want, "{joined:?}");
        }
        for w in text
            .split_whitespace()
            .filter(|w| w.len() < STATUSTEXT_CHUNK / 2)
        {
            let whole = c.iter().any(|k| k.text.split_whitespace().any(|x| x == w))
                || joined.ends_with("...");
            assert!(whole, "word {w:?} split across chunks: {c:?}");
        }
    }

    #[test]
    fn long_texts_split_between_words_and_every_chunk_but_the_last_is_full() {
        let text = "fxtrack: hold setpoints streamed; requesting offboard";
        let c = StatusText::chunks(Severity::Info, text, 5);
        assert_chunked_well(text, &c);
        assert_eq!(
            c[0].text.trim_end(),
            "fxtrack: hold setpoints streamed; requesting"
        );
        assert_eq!(c[1].text, "offboard");
        let param = "fxtrack: FXT_OBS_LAM_MAX rejected: 5000 > max 1000 (the observer gain \
                     bound, see the README) and more words to run past one hundred bytes";
        assert_chunked_well(param, &StatusText::chunks(Severity::Warning, param, 9));
        let many = "word ".repeat(60);
        assert_chunked_well(&many, &StatusText::chunks(Severity::Info, &many, 2));
        for n in 45..=110 {
            let t: String = (0..n).map(|i| if i % 7 == 6 { ' ' } else { 'a' }).collect();
            assert_chunked_well(&t, &StatusText::chunks(Severity::Info, &t, 3));
        }
    }

    #[test]
    fn setup_signing_debug_hides_the_key() {
        let m = SetupSigning {
            target: Target {
                system: 1,
                component: 191,
            },
            secret_key: [0xAB; 32],
            initial_timestamp: 7,
        };
        let text = format!("{m:?} {:?}", Inbound::SetupSigning(m));
        assert!(
            !text.contains("171") && !text.to_lowercase().contains("ab, ab"),
            "{text}"
        );
        assert!(text.contains("redacted"));
    }

    #[test]
    fn param_ids_never_truncate() {
        assert!(ParamId::new("FXT_OBS_LAM_MAX").is_some());
        assert_eq!(
            ParamId::new("ABCDEFGHIJKLMNOP")
                .and_then(|p| p.as_str().map(str::to_owned))
                .as_deref(),
            Some("ABCDEFGHIJKLMNOP")
        );
        assert!(ParamId::new("ABCDEFGHIJKLMNOPQ").is_none());
    }
}
