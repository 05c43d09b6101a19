//! The IO half of the push client: a `mavlink` 0.21 async connection, the conversions
//! between its generated messages and the core's events, and the receive loop that sleeps
//! until the core's next deadline.

use mavlink::dialects::ardupilotmega::{
    HEARTBEAT_DATA, MavAutopilot, MavMessage, MavModeFlag, MavParamType, MavState, MavType,
    PARAM_SET_DATA,
};
use mavlink::types::CharArray;
use mavlink::{AsyncMavConnection, MavHeader};

use super::{
    Event, OUR_COMPONENT, OUR_SYSTEM, ParamResult, PushClient, PushConfig, PushError, Transmit,
    Wanted, WireType,
};

/// What a push did.
#[derive(Debug, Clone, PartialEq)]
pub struct PushReport {
    /// fxtrack's system id as learned (or given).
    pub system_id: u8,
    /// One result per parameter, in the order given.
    pub results: Vec<ParamResult>,
}

impl PushReport {
    /// Parameters not applied.
    pub fn failed(&self) -> usize {
        self.results.iter().filter(|r| !r.applied()).count()
    }
}

/// Why a push could not run.
#[derive(Debug, thiserror::Error)]
pub enum PushIoError {
    /// The connection string is invalid.
    #[error("connection {connection:?}: {reason}")]
    Endpoint {
        /// The string given.
        connection: String,
        /// Why.
        reason: String,
    },
    /// The connection could not be opened.
    #[error("cannot open {connection}")]
    Open {
        /// The connection (canonical spelling).
        connection: String,
        /// Cause.
        source: std::io::Error,
    },
    /// Sending failed.
    #[error("sending on {connection}")]
    Send {
        /// The connection.
        connection: String,
        /// Cause.
        source: mavlink::error::MessageWriteError,
    },
    /// Receiving failed for good (a TCP peer closed, a serial device went away).
    #[error("receiving on {connection}")]
    Recv {
        /// The connection.
        connection: String,
        /// Cause.
        source: mavlink::error::MessageReadError,
    },
    /// fxtrack was not found.
    #[error(transparent)]
    Protocol(#[from] PushError),
}

fn wire_type(ty: MavParamType) -> WireType {
    match ty {
        MavParamType::MAV_PARAM_TYPE_REAL32 => WireType::Real32,
        MavParamType::MAV_PARAM_TYPE_INT32 => WireType::Int32,
        other => WireType::Other(other as u8),
    }
}

fn mav_type(ty: WireType) -> MavParamType {
    match ty {
        WireType::Real32 => MavParamType::MAV_PARAM_TYPE_REAL32,
        WireType::Int32 => MavParamType::MAV_PARAM_TYPE_INT32,
        // The core only sends REAL32 or INT32.
        WireType::Other(_) => MavParamType::MAV_PARAM_TYPE_REAL32,
    }
}

/// The text of a fixed-size field up to its first NUL, lossy for non-UTF-8 bytes.
fn text_of(bytes: &[u8]) -> String {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

fn to_mavlink(t: &Transmit) -> MavMessage {
    match t {
        Transmit::Heartbeat => MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            // Set explicitly: the bitflags' default claims "armed".
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        }),
        Transmit::ParamSet {
            target_system,
            target_component,
            id,
            value,
            ty,
        } => MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: *value,
            target_system: *target_system,
            target_component: *target_component,
            // Wanted::new checked the id fits 16 bytes, so nothing is truncated.
            param_id: CharArray::from(id.as_str()),
            param_type: mav_type(*ty),
        }),
    }
}

/// Pushes `items` to fxtrack over `connection` (any spelling `fxtrack fly` accepts: for
/// fxtrack's own `--gcs udpin:IP:PORT` link use `udpout:IP:PORT`) and returns one result
/// per parameter. Fails only when the connection cannot be used or fxtrack's heartbeat
/// never comes; refused and unanswered parameters are results, not errors.
pub async fn push(
    connection: &str,
    items: Vec<Wanted>,
    config: PushConfig,
) -> Result<PushReport, PushIoError> {
    let endpoint =
        crate::link::parse_endpoint(connection, None).map_err(|e| PushIoError::Endpoint {
            connection: connection.to_owned(),
            reason: e.to_string(),
        })?;
    let address = endpoint.to_string();
    let conn = mavlink::connect_async::<MavMessage>(&address)
        .await
        .map_err(|source| PushIoError::Open {
            connection: address.clone(),
            source,
        })?;
    let origin = tokio::time::Instant::now();
    let now = || origin.elapsed();
    let mut client = PushClient::new(items, config, now());
    let header = MavHeader {
        system_id: u32::from(OUR_SYSTEM),
        component_id: OUR_COMPONENT,
        sequence: 0,
    };
    loop {
        while let Some(t) = client.poll_transmit(now()) {
            conn.send(&header, &to_mavlink(&t))
                .await
                .map_err(|source| PushIoError::Send {
                    connection: address.clone(),
                    source,
                })?;
        }
        let Some(due) = client.poll_timeout() else {
            break;
        };
        let sleep = tokio::time::sleep_until(origin + due.max(now()));
        // Cancel-safe: the reader keeps a partial frame when the sleep wins.
        let received = tokio::select! {
            r = conn.recv() => Some(r),
            () = sleep => None,
        };
        let Some(received) = received else {
            continue;
        };
        let (h, msg) = match received {
            Ok(m) => m,
            Err(mavlink::error::MessageReadError::Parse(_)) => continue,
            Err(source) => {
                return Err(PushIoError::Recv {
                    connection: address,
                    source,
                });
            }
        };
        // A 32-bit system id (MAVLink 2.1) is not fxtrack's.
        let Ok(system) = u8::try_from(h.system_id) else {
            continue;
        };
        let component = h.component_id;
        let t = now();
        match &msg {
            MavMessage::HEARTBEAT(_) => client.handle(Event::Heartbeat { system, component }, t),
            MavMessage::PARAM_VALUE(d) => {
                let id = text_of(&d.param_id[..]);
                client.handle(
                    Event::ParamValue {
                        system,
                        component,
                        id: &id,
                        value: d.param_value,
                        ty: wire_type(d.param_type),
                    },
                    t,
                );
            }
            MavMessage::STATUSTEXT(d) => {
                let text = text_of(&d.text[..]);
                client.handle(
                    Event::StatusText {
                        system,
                        component,
                        text: &text,
                        id: d.id,
                        chunk_seq: d.chunk_seq,
                    },
                    t,
                );
            }
            _ => {}
        }
    }
    if let Some(e) = client.error() {
        return Err(e.clone().into());
    }
    Ok(PushReport {
        // Done without an error means the heartbeat came (or nothing was asked).
        system_id: client.system_id().unwrap_or(0),
        results: client.results().to_vec(),
    })
}
