//! A MAVLink parameter-protocol client that pushes values to a running fxtrack (for
//! `fxtrack tune --push`): find fxtrack by its HEARTBEAT, PARAM_SET each value, wait for the
//! PARAM_VALUE echo, retry on silence and report a refusal with the STATUSTEXT that says why.
//!
//! # Layout
//!
//! - [`PushClient`]: the sans-IO core (as [`super::server`]): events in
//!   ([`PushClient::handle`]), messages out ([`PushClient::poll_transmit`]), the next deadline
//!   ([`PushClient::poll_timeout`]); time is an argument, a [`Duration`] since any monotonic
//!   origin, so every rule below is tested without a socket or a clock.
//! - [`push`]: the thin async part: a `mavlink` 0.21 connection, the header and message
//!   conversions and a receive loop that sleeps until the core's deadline.
//!
//! # Behaviour
//!
//! 1. Discovery: our own GCS HEARTBEAT goes out at once and every
//!    [`PushConfig::heartbeat_interval`] (a `udpin` peer such as fxtrack's `--gcs` link only
//!    answers once it has heard us). The first HEARTBEAT from component
//!    [`PushConfig::target_component`] (191, `MAV_COMP_ID_ONBOARD_COMPUTER`) gives fxtrack's
//!    system id (the vehicle's, or the provisional 1 before fxtrack knows the vehicle),
//!    unless [`PushConfig::target_system`] fixes it; a later heartbeat with another system
//!    id (fxtrack learned the vehicle's) is followed. No heartbeat within
//!    [`PushConfig::heartbeat_wait`]: [`PushError::NoHeartbeat`], nothing is sent.
//! 2. One parameter at a time, in the order given: PARAM_SET with the table's type (REAL32
//!    for reals; INT32 for integers, booleans and enums, encoded as [`PushConfig::encoding`]
//!    says, PX4's byte-wise copy by default, as the server does).
//! 3. A PARAM_VALUE from fxtrack with the same id whose value equals the one sent (reals:
//!    equal as `f32`, the wire's precision; integers: equal after decoding) is
//!    [`Outcome::Applied`]. A different value is the server's refusal (it echoes the value
//!    it kept): the client waits up to [`PushConfig::text_grace`] for a STATUSTEXT naming the
//!    id (fxtrack sends it right after the echo) and reports [`Outcome::Refused`] with that
//!    text. A matching echo during that wait (the first was a stale list item) still counts
//!    as applied.
//! 4. No echo within [`PushConfig::echo_timeout`]: the PARAM_SET is sent again, up to
//!    [`PushConfig::attempts`] in all, then [`Outcome::NoEcho`] with any STATUSTEXT naming
//!    the id (fxtrack answers an unknown id with a warning and no echo).
//!
//! STATUSTEXT chunks (MAVLink 2 `id`/`chunk_seq`) are joined before matching. MAVLink 2
//! signing is not supported: a service that requires signed requests ignores this client,
//! which then reports every parameter as not echoed.

use std::time::Duration;

use super::server::IntEncoding;
use super::table::{ParamDef, ParamKind, fmt_num};

/// MAVLink component id of fxtrack (`MAV_COMP_ID_ONBOARD_COMPUTER`).
pub const FXTRACK_COMPONENT: u8 = 191;

/// Our system id: the usual ground-station id.
pub const OUR_SYSTEM: u8 = 255;

/// Our component id (`MAV_COMP_ID_MISSIONPLANNER`).
pub const OUR_COMPONENT: u8 = 190;

/// Bytes of text one STATUSTEXT frame carries.
const STATUSTEXT_CHUNK: usize = 50;

/// The `param_type` of a PARAM_SET or PARAM_VALUE, as far as this client cares.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WireType {
    /// `MAV_PARAM_TYPE_REAL32`.
    Real32,
    /// `MAV_PARAM_TYPE_INT32`.
    Int32,
    /// Any other type (its `MAV_PARAM_TYPE` number).
    Other(u8),
}

/// How a value travels: as a float or as an encoded integer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WireKind {
    /// REAL32.
    Real,
    /// INT32 (integers, booleans, enums).
    Int,
}

/// One value to push.
#[derive(Debug, Clone, PartialEq)]
pub struct Wanted {
    /// Parameter id (at most 16 ASCII bytes).
    pub id: String,
    /// The value, in the parameter's unit.
    pub value: f64,
    /// How it travels.
    pub kind: WireKind,
}

/// Why a [`Wanted`] could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WantedError {
    /// The id is empty, longer than 16 bytes or not printable ASCII.
    #[error("{0:?} is not a MAVLink parameter id (1-16 printable ASCII characters)")]
    BadId(String),
    /// The value is not finite, or an integer value is not a whole number in `i32`.
    #[error("{id}: {value} cannot be sent as {kind}")]
    BadValue {
        /// The id.
        id: String,
        /// The value.
        value: f64,
        /// `REAL32` or `INT32`.
        kind: &'static str,
    },
}

impl Wanted {
    /// A value for parameter `id` travelling as `kind`.
    pub fn new(id: &str, value: f64, kind: WireKind) -> Result<Self, WantedError> {
        if id.is_empty() || id.len() > 16 || !id.bytes().all(|b| b.is_ascii_graphic()) {
            return Err(WantedError::BadId(id.to_owned()));
        }
        let ok = match kind {
            WireKind::Real => value.is_finite(),
            WireKind::Int => {
                value.is_finite()
                    && value.fract() == 0.0
                    && value >= f64::from(i32::MIN)
                    && value <= f64::from(i32::MAX)
            }
        };
        if !ok {
            return Err(WantedError::BadValue {
                id: id.to_owned(),
                value,
                kind: match kind {
                    WireKind::Real => "REAL32",
                    WireKind::Int => "INT32",
                },
            });
        }
        Ok(Self {
            id: id.to_owned(),
            value,
            kind,
        })
    }

    /// A value of a table parameter, travelling as the server lists it. The range is not
    /// checked here: fxtrack is the authority and says why it refuses.
    pub fn param(def: &ParamDef, value: f64) -> Result<Self, WantedError> {
        let kind = match def.kind {
            ParamKind::Real => WireKind::Real,
            ParamKind::Int | ParamKind::Bool | ParamKind::Enum(_) => WireKind::Int,
        };
        Self::new(def.id, value, kind)
    }
}

/// Knobs of a push.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PushConfig {
    /// fxtrack's component id.
    pub target_component: u8,
    /// fxtrack's system id; `None`: learned from its heartbeat.
    pub target_system: Option<u8>,
    /// How long to wait for fxtrack's heartbeat.
    pub heartbeat_wait: Duration,
    /// How long to wait for an echo before sending again.
    pub echo_timeout: Duration,
    /// PARAM_SETs per parameter at most (at least 1).
    pub attempts: u32,
    /// How long to wait after a refusing echo for the STATUSTEXT that says why.
    pub text_grace: Duration,
    /// Period of our own heartbeat.
    pub heartbeat_interval: Duration,
    /// How integers travel in the float field.
    pub encoding: IntEncoding,
}

impl Default for PushConfig {
    fn default() -> Self {
        Self {
            target_component: FXTRACK_COMPONENT,
            target_system: None,
            heartbeat_wait: Duration::from_secs(10),
            echo_timeout: Duration::from_secs(1),
            attempts: 4,
            text_grace: Duration::from_millis(300),
            heartbeat_interval: Duration::from_secs(1),
            encoding: IntEncoding::BytewisePx4,
        }
    }
}

/// Something received, already decoded from the wire.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event<'a> {
    /// A HEARTBEAT from `system`/`component`.
    Heartbeat {
        /// Sender's system id.
        system: u8,
        /// Sender's component id.
        component: u8,
    },
    /// A PARAM_VALUE.
    ParamValue {
        /// Sender's system id.
        system: u8,
        /// Sender's component id.
        component: u8,
        /// `param_id` up to its first NUL.
        id: &'a str,
        /// `param_value` as on the wire.
        value: f32,
        /// `param_type`.
        ty: WireType,
    },
    /// A STATUSTEXT (one chunk).
    StatusText {
        /// Sender's system id.
        system: u8,
        /// Sender's component id.
        component: u8,
        /// The chunk's text up to its first NUL.
        text: &'a str,
        /// MAVLink 2 chunk id (0: a whole text).
        id: u16,
        /// Chunk number.
        chunk_seq: u8,
    },
}

/// A message to send.
#[derive(Debug, Clone, PartialEq)]
pub enum Transmit {
    /// Our ground-station HEARTBEAT.
    Heartbeat,
    /// A PARAM_SET.
    ParamSet {
        /// fxtrack's system id.
        target_system: u8,
        /// fxtrack's component id.
        target_component: u8,
        /// The parameter id.
        id: String,
        /// The value as it goes on the wire.
        value: f32,
        /// The type.
        ty: WireType,
    },
}

/// What happened to one parameter.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// Echoed with the value sent.
    Applied {
        /// The echoed value.
        echo: f64,
    },
    /// Echoed with another value: fxtrack refused and kept `kept`.
    Refused {
        /// The value fxtrack kept.
        kept: f64,
        /// The STATUSTEXTs naming the parameter (why), if any came.
        texts: Vec<String>,
    },
    /// No echo after every attempt.
    NoEcho {
        /// PARAM_SETs sent.
        attempts: u32,
        /// STATUSTEXTs naming the parameter, if any came.
        texts: Vec<String>,
    },
}

/// One parameter's result.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamResult {
    /// The parameter id.
    pub id: String,
    /// The value asked for.
    pub wanted: f64,
    /// What happened.
    pub outcome: Outcome,
}

impl ParamResult {
    /// True when the value was applied.
    pub fn applied(&self) -> bool {
        matches!(self.outcome, Outcome::Applied { .. })
    }

    /// One line for a summary: `FXT_X = 1.5: applied` or the failure and why.
    pub fn line(&self) -> String {
        let why = |texts: &[String]| {
            if texts.is_empty() {
                " (no STATUSTEXT said why)".to_owned()
            } else {
                format!(": {}", texts.join(" | "))
            }
        };
        let wanted = fmt_num(self.wanted);
        match &self.outcome {
            Outcome::Applied { .. } => format!("{} = {wanted}: applied", self.id),
            Outcome::Refused { kept, texts } => format!(
                "{} = {wanted}: REFUSED, fxtrack kept {}{}",
                self.id,
                fmt_num(*kept),
                why(texts)
            ),
            Outcome::NoEcho { attempts, texts } => format!(
                "{} = {wanted}: NO ECHO after {attempts} attempts{}",
                self.id,
                if texts.is_empty() {
                    String::new()
                } else {
                    format!(": {}", texts.join(" | "))
                }
            ),
        }
    }
}

/// Why a push as a whole failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PushError {
    /// fxtrack's heartbeat never came.
    #[error(
        "no HEARTBEAT from component {component}{} within {waited:?}; is fxtrack running and \
         reachable on this connection?",
        match .system { Some(s) => format!(" of system {s}"), None => String::new() }
    )]
    NoHeartbeat {
        /// The system waited for, if fixed.
        system: Option<u8>,
        /// The component waited for.
        component: u8,
        /// How long.
        waited: Duration,
    },
}

#[derive(Debug, Clone, PartialEq)]
enum Phase {
    /// Waiting for fxtrack's heartbeat until the deadline.
    Discover { until: Duration },
    /// Pushing `items[index]`.
    Set {
        index: usize,
        /// PARAM_SETs sent so far.
        sent: u32,
        /// When the last one went (None: the next is due now).
        sent_at: Option<Duration>,
        /// A refusing echo: the value kept and the end of the wait for its reason.
        refused: Option<(f64, Duration)>,
    },
    /// Finished (every result in, or the heartbeat never came).
    Done,
}

/// The sans-IO push client (see the module documentation).
#[derive(Debug, Clone)]
pub struct PushClient {
    items: Vec<Wanted>,
    config: PushConfig,
    phase: Phase,
    system: Option<u8>,
    next_heartbeat: Duration,
    results: Vec<ParamResult>,
    /// STATUSTEXTs naming the current parameter.
    texts: Vec<String>,
    /// A chunked STATUSTEXT being joined: (id, text so far).
    partial: Option<(u16, String)>,
    error: Option<PushError>,
}

impl PushClient {
    /// A client that will push `items` in order, starting at `now`.
    pub fn new(items: Vec<Wanted>, config: PushConfig, now: Duration) -> Self {
        let config = PushConfig {
            attempts: config.attempts.max(1),
            ..config
        };
        let phase = if items.is_empty() {
            Phase::Done
        } else {
            Phase::Discover {
                until: now + config.heartbeat_wait,
            }
        };
        Self {
            items,
            config,
            phase,
            system: None,
            next_heartbeat: now,
            results: Vec::new(),
            texts: Vec::new(),
            partial: None,
            error: None,
        }
    }

    /// fxtrack's system id, once known.
    pub fn system_id(&self) -> Option<u8> {
        self.system
    }

    /// True when every parameter has its result or the push failed.
    pub fn is_done(&self) -> bool {
        self.phase == Phase::Done
    }

    /// The results so far, in the order given.
    pub fn results(&self) -> &[ParamResult] {
        &self.results
    }

    /// Why the push failed as a whole, if it did.
    pub fn error(&self) -> Option<&PushError> {
        self.error.as_ref()
    }

    fn is_target(&self, system: u8, component: u8) -> bool {
        component == self.config.target_component && Some(system) == self.system
    }

    /// Handles one received message.
    pub fn handle(&mut self, event: Event<'_>, now: Duration) {
        self.expire(now);
        match event {
            Event::Heartbeat { system, component } => {
                let wanted_system = self.config.target_system.is_none_or(|s| s == system);
                if component != self.config.target_component || !wanted_system {
                    return;
                }
                match self.phase {
                    Phase::Discover { .. } => {
                        self.system = Some(system);
                        self.start(0);
                    }
                    // fxtrack stamps the provisional id until it knows the vehicle, then the
                    // vehicle's: follow it (the next attempt goes to the new id).
                    Phase::Set { .. } => self.system = Some(system),
                    Phase::Done => {}
                }
            }
            Event::ParamValue {
                system,
                component,
                id,
                value,
                ty,
            } => {
                if !self.is_target(system, component) {
                    return;
                }
                let Phase::Set {
                    index,
                    ref mut refused,
                    ..
                } = self.phase
                else {
                    return;
                };
                let item = &self.items[index];
                if id != item.id {
                    return;
                }
                let echo = decode(self.config.encoding, value, ty);
                if matches(item, self.config.encoding, value, ty) {
                    self.finish(Outcome::Applied { echo });
                } else if !self.texts.is_empty() {
                    // The reason came first: nothing more to wait for.
                    let texts = std::mem::take(&mut self.texts);
                    self.finish(Outcome::Refused { kept: echo, texts });
                } else {
                    *refused = Some((echo, now + self.config.text_grace));
                }
            }
            Event::StatusText {
                system,
                component,
                text,
                id,
                chunk_seq,
            } => {
                if !self.is_target(system, component) {
                    return;
                }
                let Some(whole) = self.join(text, id, chunk_seq) else {
                    return;
                };
                let Phase::Set { index, refused, .. } = self.phase else {
                    return;
                };
                if !names(&whole, &self.items[index].id) {
                    return;
                }
                self.texts.push(whole);
                if let Some((kept, _)) = refused {
                    let texts = std::mem::take(&mut self.texts);
                    self.finish(Outcome::Refused { kept, texts });
                }
            }
        }
    }

    /// Joins STATUSTEXT chunks; returns a whole text when one is complete.
    fn join(&mut self, text: &str, id: u16, chunk_seq: u8) -> Option<String> {
        if id == 0 {
            return Some(text.to_owned());
        }
        let complete = text.len() < STATUSTEXT_CHUNK;
        match self.partial.take() {
            Some((pid, mut so_far)) if pid == id && chunk_seq > 0 => {
                so_far.push_str(text);
                if complete {
                    return Some(so_far);
                }
                self.partial = Some((pid, so_far));
                None
            }
            _ => {
                // A new text (or a lost chunk: start over with what we have).
                if complete {
                    return Some(text.to_owned());
                }
                self.partial = Some((id, text.to_owned()));
                None
            }
        }
    }

    /// Starts parameter `index` (or finishes when there is none).
    fn start(&mut self, index: usize) {
        self.texts.clear();
        self.phase = if index < self.items.len() {
            Phase::Set {
                index,
                sent: 0,
                sent_at: None,
                refused: None,
            }
        } else {
            Phase::Done
        };
    }

    fn finish(&mut self, outcome: Outcome) {
        let Phase::Set { index, .. } = self.phase else {
            return;
        };
        let item = &self.items[index];
        self.results.push(ParamResult {
            id: item.id.clone(),
            wanted: item.value,
            outcome,
        });
        self.start(index + 1);
    }

    /// Acts on every deadline at or before `now`.
    fn expire(&mut self, now: Duration) {
        loop {
            match self.phase {
                Phase::Discover { until } if now >= until => {
                    self.error = Some(PushError::NoHeartbeat {
                        system: self.config.target_system,
                        component: self.config.target_component,
                        waited: self.config.heartbeat_wait,
                    });
                    self.phase = Phase::Done;
                }
                Phase::Set {
                    refused: Some((kept, until)),
                    ..
                } if now >= until => {
                    let texts = std::mem::take(&mut self.texts);
                    self.finish(Outcome::Refused { kept, texts });
                }
                Phase::Set {
                    sent,
                    sent_at: Some(at),
                    refused: None,
                    ..
                } if now >= at + self.config.echo_timeout => {
                    if sent >= self.config.attempts {
                        let texts = std::mem::take(&mut self.texts);
                        self.finish(Outcome::NoEcho {
                            attempts: sent,
                            texts,
                        });
                    } else if let Phase::Set { sent_at, .. } = &mut self.phase {
                        *sent_at = None;
                        return;
                    }
                }
                _ => return,
            }
        }
    }

    /// The next message to send at `now`, if one is due.
    pub fn poll_transmit(&mut self, now: Duration) -> Option<Transmit> {
        self.expire(now);
        if self.phase == Phase::Done {
            return None;
        }
        if now >= self.next_heartbeat {
            self.next_heartbeat = now + self.config.heartbeat_interval;
            return Some(Transmit::Heartbeat);
        }
        let system = self.system?;
        let Phase::Set {
            index,
            ref mut sent,
            ref mut sent_at,
            refused: None,
        } = self.phase
        else {
            return None;
        };
        if sent_at.is_some() {
            return None;
        }
        *sent += 1;
        *sent_at = Some(now);
        let item = &self.items[index];
        let (value, ty) = match item.kind {
            WireKind::Real => (item.value as f32, WireType::Real32),
            // Wanted::new checked the value is whole and within i32.
            WireKind::Int => (
                self.config.encoding.encode(item.value as i32),
                WireType::Int32,
            ),
        };
        Some(Transmit::ParamSet {
            target_system: system,
            target_component: self.config.target_component,
            id: item.id.clone(),
            value,
            ty,
        })
    }

    /// When something is next due (a message or a deadline); `None` when done.
    pub fn poll_timeout(&self) -> Option<Duration> {
        let deadline = match self.phase {
            Phase::Done => return None,
            Phase::Discover { until } => until,
            Phase::Set {
                refused: Some((_, until)),
                ..
            } => until,
            Phase::Set {
                sent_at: Some(at), ..
            } => at + self.config.echo_timeout,
            // A PARAM_SET is due now.
            Phase::Set { sent_at: None, .. } => return Some(Duration::ZERO),
        };
        Some(deadline.min(self.next_heartbeat))
    }
}

/// The value of an echo in the parameter's unit.
fn decode(encoding: IntEncoding, value: f32, ty: WireType) -> f64 {
    match ty {
        WireType::Int32 => encoding.decode(value).map_or(f64::from(value), f64::from),
        WireType::Real32 | WireType::Other(_) => f64::from(value),
    }
}

/// True when an echo carries the value asked for.
fn matches(item: &Wanted, encoding: IntEncoding, value: f32, ty: WireType) -> bool {
    match (item.kind, ty) {
        (WireKind::Real, WireType::Real32) => value == item.value as f32,
        (WireKind::Int, WireType::Int32) => {
            encoding.decode(value).map(f64::from) == Some(item.value)
        }
        _ => false,
    }
}

/// True when `text` names parameter `id` (as a whole word).
fn names(text: &str, id: &str) -> bool {
    let word = |c: char| c.is_ascii_alphanumeric() || c == '_';
    text.match_indices(id).any(|(i, _)| {
        let before = text[..i].chars().next_back();
        let after = text[i + id.len()..].chars().next();
        !before.is_some_and(word) && !after.is_some_and(word)
    })
}

mod io;

pub use io::{PushIoError, PushReport, push};

#[cfg(test)]
mod tests;
