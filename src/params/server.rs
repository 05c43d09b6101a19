//! The sans-IO MAVLink parameter-protocol server: PARAM_REQUEST_LIST, PARAM_REQUEST_READ and
//! PARAM_SET in, paced PARAM_VALUE and STATUSTEXT out. No IO and no clock: time is an
//! argument (`now`, a [`Duration`] since any monotonic origin), as in quinn-proto.
//!
//! # Use
//!
//! The control loop's task feeds every [`ParamRequest`] to [`ParamServer::handle_request`],
//! drains [`ParamServer::poll_transmit`] until it returns `None`, and wakes again at
//! [`ParamServer::poll_timeout`]. An accepted PARAM_SET returns a [`Change`]: the caller
//! hands [`Change::settings`] to the controller at its next step and persists the change
//! with [`super::store::ParamStore::record`] (the server stays free of IO, so a slow disk
//! never delays a reply).
//!
//! # One owner, propose / validate / commit
//!
//! The server is the one owner of the current [`Settings`]; everyone else (controller,
//! vehicle machine, supervisor, the session) is handed a snapshot of them when they change.
//! A PARAM_SET is a *proposal*: the candidate settings (the current ones with the new value)
//! are checked against the table (type, range, structural while in control) and as a whole
//! ([`Settings::validate`]), then handed to the caller's validator
//! ([`ParamServer::handle_request_with`]; the session lets the controller adopt the candidate
//! configuration there, which it does transactionally or not at all), and only *committed*
//! when all of them accept it. Nothing is ever committed and rolled back.
//!
//! # Behaviour
//!
//! - Requests are handled when addressed to our component or to component 0 (all) of our
//!   system ([`crate::link::messages::Target::includes`]); others are ignored.
//! - LIST sends every parameter once, `index` = table order, `count` = table size. A LIST
//!   while one is in progress on the same link continues from where the first one is and
//!   wraps around, so every parameter still goes out after the latest request and a stream of
//!   LISTs neither restarts the list forever nor queues anything.
//! - READ by id or index answers on the requesting link. An unknown id or an index past the
//!   table gets no PARAM_VALUE; a STATUSTEXT warning says so only when the request named our
//!   component explicitly (with component 0 the id may belong to another component).
//! - SET is checked (known id, MAVLink type matching the parameter, finite, integral for
//!   integers, within range, not structural while in control, and the resulting [`Settings`]
//!   valid). On ArduPilot systems an integer parameter also accepts REAL32, as ArduPilot
//!   does (MAVProxy sends every value as REAL32). Accepted: the new value is announced on every link. Rejected: the unchanged
//!   value goes back on the requesting link (clients detect the failure by the mismatch)
//!   with a STATUSTEXT warning such as `FXT_OBS_K1 rejected: 5000 > max 1000`. A value equal
//!   to the current one (for REAL32: equal as `f32`, so a ground station writing back a
//!   listed value keeps the exact default) is accepted and echoed without a change.
//! - Types: REAL32 for reals; INT32 for integers, booleans and enums, encoded by the
//!   vehicle's convention ([`IntEncoding`]).
//! - Pacing: at most [`Pacing::burst`] messages at once, then one per [`Pacing::interval`]
//!   (default 4, then one per 2 ms: a full list of 79 takes about 0.15 s at 500 messages/s,
//!   about 19 kB/s of 37-byte PARAM_VALUE frames (25 kB/s signed), which UDP or a
//!   921600-baud companion link carries easily; use about 10 ms on a 57600-baud radio).
//!   That is the server's own limit, for a direct link. A link that needs slower traffic
//!   gets it from the caller's per-link budget ([`ParamServer::poll_transmit_on`]; the
//!   session spaces the vehicle link's messages 25 ms apart, because PX4 forwards only
//!   about one message per loop to the ground station and drops the rest of a burst).
//!   Replies to READ and SET go before announcements, warnings and list items; a READ
//!   repeated after its answer went out (a ground station's retry when the answer was lost
//!   on the way) is answered again.
//! - Bounded state: pending reads and announcements are sets over the table (a repeated
//!   request is sent once), lists are one cursor per link, warnings a queue of
//!   [`STATUS_QUEUE`] (further warnings are dropped and counted). Handling a request never
//!   allocates except for a warning's text.

use std::collections::VecDeque;
use std::time::Duration;

use crate::link::messages::{
    AutopilotKind, LinkId, Outbound, ParamId, ParamRequest, ParamType, ParamValue, Severity,
    StatusText, Transmit,
};

use super::settings::{Settings, SettingsError};
use super::table::{self, COUNT, PARAMS, ParamKind, fmt_num};

/// Largest number of queued STATUSTEXT warnings.
pub const STATUS_QUEUE: usize = 8;

/// How integer parameters travel in the float `param_value` field.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum IntEncoding {
    /// The `int32` bits reinterpreted as the `f32` bits (PX4). The default, because PX4 is
    /// the primary target; switch once the vehicle's heartbeat is seen.
    #[default]
    BytewisePx4,
    /// The integer value converted to a float (ArduPilot).
    CCastArduPilot,
}

impl IntEncoding {
    /// The convention of an autopilot family; `None` for anything that is not an autopilot.
    pub fn for_autopilot(kind: AutopilotKind) -> Option<IntEncoding> {
        match kind {
            AutopilotKind::Px4 => Some(IntEncoding::BytewisePx4),
            AutopilotKind::ArduPilot => Some(IntEncoding::CCastArduPilot),
            AutopilotKind::Invalid | AutopilotKind::Other(_) => None,
        }
    }

    /// Encodes an integer for the wire.
    pub fn encode(self, value: i32) -> f32 {
        match self {
            IntEncoding::BytewisePx4 => f32::from_bits(value as u32),
            IntEncoding::CCastArduPilot => value as f32,
        }
    }

    /// Decodes an integer from the wire; `None` if a C-cast value is not a whole number in
    /// `i32` range.
    pub fn decode(self, value: f32) -> Option<i32> {
        match self {
            IntEncoding::BytewisePx4 => Some(value.to_bits() as i32),
            IntEncoding::CCastArduPilot => {
                let v = f64::from(value);
                (v.is_finite()
                    && v.fract() == 0.0
                    && v >= f64::from(i32::MIN)
                    && v <= f64::from(i32::MAX))
                .then_some(v as i32)
            }
        }
    }
}

/// How fast queued messages are released.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pacing {
    /// Time between messages once a burst is spent.
    pub interval: Duration,
    /// Messages that may go at once after an idle period (at least 1).
    pub burst: u32,
}

impl Default for Pacing {
    fn default() -> Self {
        Self {
            interval: Duration::from_millis(2),
            burst: 4,
        }
    }
}

/// What became of a PARAM_SET that passed the server's checks, see
/// [`ParamServer::handle_request_with`].
// Returned once per PARAM_SET and taken apart at once: boxing the settings would make
// handling a request allocate (see the module docs), for nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum SetOutcome<E> {
    /// Validated and committed.
    Committed(Change),
    /// The caller's validator refused the candidate: nothing changed, and the unchanged value
    /// is announced on every link (clients detect the failure by the mismatch).
    Vetoed {
        /// Table index of the parameter.
        index: usize,
        /// The validator's reason.
        error: E,
    },
}

/// An accepted PARAM_SET that changed a value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Change {
    /// Table index of the parameter.
    pub index: usize,
    /// The value as set, in the parameter's unit (what the store records).
    pub value: f64,
    /// The complete new settings, already validated.
    pub settings: Settings,
}

impl Change {
    /// The MAVLink id of the changed parameter.
    pub fn id(&self) -> &'static str {
        PARAMS.get(self.index).map_or("", |d| d.id)
    }
}

// Pending parameters are tracked in 128-bit sets.
const _: () = assert!(COUNT <= 128);

/// A set of table indices.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct IndexSet(u128);

impl IndexSet {
    fn insert(&mut self, index: usize) {
        if index < 128 {
            self.0 |= 1 << index;
        }
    }

    fn pop_first(&mut self) -> Option<usize> {
        if self.0 == 0 {
            return None;
        }
        let i = self.0.trailing_zeros() as usize;
        self.0 &= self.0 - 1;
        Some(i)
    }

    fn is_empty(self) -> bool {
        self.0 == 0
    }
}

/// Where a LIST on one link is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct ListCursor {
    next: usize,
    remaining: usize,
}

const LINKS: [LinkId; 2] = [LinkId::Vehicle, LinkId::Gcs];

fn slot(link: LinkId) -> usize {
    match link {
        LinkId::Vehicle => 0,
        LinkId::Gcs => 1,
    }
}

/// The parameter-protocol server of fxtrack's component.
#[derive(Debug, Clone)]
pub struct ParamServer {
    settings: Settings,
    system_id: u8,
    component_id: u8,
    encoding: IntEncoding,
    pacing: Pacing,
    ids: [ParamId; COUNT],
    /// Messages that may go now (a token bucket of `pacing.burst`).
    tokens: u32,
    /// When the bucket was last topped up; `None` before the first poll.
    refilled_at: Option<Duration>,
    reads: [IndexSet; 2],
    announce: IndexSet,
    status: VecDeque<(LinkId, StatusText)>,
    /// Id of the last chunked warning.
    status_id: u16,
    lists: [Option<ListCursor>; 2],
    next_list_slot: usize,
    dropped_warnings: u64,
}

impl ParamServer {
    /// A server for component `component_id` of system `system_id` (0 until learned from the
    /// vehicle: then only broadcast requests match) holding validated `settings`.
    pub fn new(settings: Settings, system_id: u8, component_id: u8) -> Self {
        // The table test checks every id fits a ParamId; the fallback is never used.
        let ids = std::array::from_fn(|i| ParamId::new(PARAMS[i].id).unwrap_or(ParamId([0; 16])));
        Self {
            settings,
            system_id,
            component_id,
            encoding: IntEncoding::default(),
            pacing: Pacing::default(),
            ids,
            tokens: Pacing::default().burst,
            refilled_at: None,
            reads: [IndexSet::default(); 2],
            announce: IndexSet::default(),
            status: VecDeque::with_capacity(STATUS_QUEUE),
            status_id: 0,
            lists: [None; 2],
            next_list_slot: 0,
            dropped_warnings: 0,
        }
    }

    /// Replaces the pacing.
    pub fn with_pacing(mut self, pacing: Pacing) -> Self {
        self.pacing = Pacing {
            burst: pacing.burst.max(1),
            ..pacing
        };
        self.tokens = self.pacing.burst;
        self
    }

    /// Sets our system id (learned from the vehicle's heartbeat).
    pub fn set_system_id(&mut self, system_id: u8) {
        self.system_id = system_id;
    }

    /// Sets the integer encoding (learned from the vehicle's autopilot type).
    pub fn set_encoding(&mut self, encoding: IntEncoding) {
        self.encoding = encoding;
    }

    /// The integer encoding in use.
    pub fn encoding(&self) -> IntEncoding {
        self.encoding
    }

    /// The current settings.
    pub fn settings(&self) -> &Settings {
        &self.settings
    }

    /// Warnings dropped because the queue was full.
    pub fn dropped_warnings(&self) -> u64 {
        self.dropped_warnings
    }

    /// Handles one request that arrived on `link`. `in_control` is true while fxtrack is
    /// flying the vehicle (structural parameters are then refused). Returns the change when a
    /// PARAM_SET was accepted and changed a value. No validation beyond the server's own:
    /// see [`ParamServer::handle_request_with`].
    pub fn handle_request(
        &mut self,
        link: LinkId,
        request: &ParamRequest,
        in_control: bool,
    ) -> Option<Change> {
        let no_veto = |_: &Settings| Ok::<(), std::convert::Infallible>(());
        match self.handle_request_with(link, request, in_control, no_veto)? {
            SetOutcome::Committed(change) => Some(change),
            SetOutcome::Vetoed { error, .. } => match error {},
        }
    }

    /// [`ParamServer::handle_request`] with a validator: a PARAM_SET's candidate settings
    /// that pass the server's checks go to `validate` and are committed only if it accepts
    /// them. Returns `None` for everything but a PARAM_SET that passed the server's checks
    /// and changes a value (the server answered the others itself).
    pub fn handle_request_with<E>(
        &mut self,
        link: LinkId,
        request: &ParamRequest,
        in_control: bool,
        validate: impl FnOnce(&Settings) -> Result<(), E>,
    ) -> Option<SetOutcome<E>> {
        let target = request.target();
        if !target.includes(self.system_id, self.component_id) {
            return None;
        }
        let named_us = target.component == self.component_id;
        match *request {
            ParamRequest::List { .. } => {
                let cursor = &mut self.lists[slot(link)];
                *cursor = Some(match *cursor {
                    // Continue and wrap: everything still goes out after this request.
                    Some(c) => ListCursor {
                        next: c.next,
                        remaining: COUNT,
                    },
                    None => ListCursor {
                        next: 0,
                        remaining: COUNT,
                    },
                });
                None
            }
            ParamRequest::ReadById { id, .. } => {
                match id.as_str().and_then(table::by_id) {
                    Some((i, _)) => self.reads[slot(link)].insert(i),
                    None if named_us => {
                        self.warn(link, format!("{}: unknown parameter", show_id(&id)));
                    }
                    None => {}
                }
                None
            }
            ParamRequest::ReadByIndex { index, .. } => {
                let i = usize::from(index);
                if i < COUNT {
                    self.reads[slot(link)].insert(i);
                } else if named_us {
                    self.warn(
                        link,
                        format!("param index {i} out of range 0..{}", COUNT - 1),
                    );
                }
                None
            }
            ParamRequest::Set { id, value, ty, .. } => {
                let proposal = self.propose(link, &id, value, ty, in_control, named_us)?;
                Some(match validate(&proposal.settings) {
                    Ok(()) => SetOutcome::Committed(self.commit(proposal)),
                    Err(error) => {
                        self.announce(proposal.index);
                        SetOutcome::Vetoed {
                            index: proposal.index,
                            error,
                        }
                    }
                })
            }
        }
    }

    /// Makes a validated proposal the current settings and announces the new value.
    fn commit(&mut self, proposal: Change) -> Change {
        self.settings = proposal.settings;
        self.announce.insert(proposal.index);
        proposal
    }

    /// The candidate settings of a PARAM_SET, checked by the table and as a whole; `None`
    /// when refused (answered here) or when the value is the current one (echoed).
    fn propose(
        &mut self,
        link: LinkId,
        id: &ParamId,
        raw: f32,
        ty: ParamType,
        in_control: bool,
        named_us: bool,
    ) -> Option<Change> {
        let Some((index, def)) = id.as_str().and_then(table::by_id) else {
            if named_us {
                self.warn(link, format!("{}: unknown parameter", show_id(id)));
            }
            return None;
        };
        let value = match self.decode(def.kind, raw, ty) {
            Ok(v) => v,
            Err(reason) => {
                self.reject(link, index, &reason);
                return None;
            }
        };
        if let Err(e) = def.check(value) {
            self.reject(link, index, &e.to_string());
            return None;
        }
        let current = (def.read)(&self.settings);
        let unchanged = match def.kind {
            // What the client saw listed is the f32 of the current value.
            ParamKind::Real => value as f32 == current as f32,
            _ => value == current,
        };
        if unchanged {
            self.reads[slot(link)].insert(index);
            return None;
        }
        if def.structural && in_control {
            self.reject(link, index, "structural, stop control first");
            return None;
        }
        let mut next = self.settings;
        (def.write)(&mut next, value);
        if let Err(e) = next.validate() {
            let reason = self.validation_reason(index, &e);
            self.reject(link, index, &reason);
            return None;
        }
        Some(Change {
            index,
            value,
            settings: next,
        })
    }

    /// The value of a PARAM_SET in the parameter's unit, or why it cannot be one.
    fn decode(&self, kind: ParamKind, raw: f32, ty: ParamType) -> Result<f64, String> {
        match kind {
            ParamKind::Real => {
                if ty != ParamType::Real32 {
                    return Err(format!("type {}, expected REAL32", type_name(ty)));
                }
                if !raw.is_finite() {
                    return Err("not a finite number".to_owned());
                }
                Ok(f64::from(raw))
            }
            ParamKind::Int | ParamKind::Bool | ParamKind::Enum(_) => {
                // ArduPilot's own server ignores the type of a PARAM_SET and reads the
                // number, and its tools rely on that: MAVProxy sends every value as REAL32.
                // On ArduPilot systems the float is the number either way, so both types
                // are accepted; on PX4 systems a REAL32 would be ambiguous (PX4 takes the
                // bits), so only INT32 is.
                let c_cast_real =
                    ty == ParamType::Real32 && self.encoding == IntEncoding::CCastArduPilot;
                if ty != ParamType::Int32 && !c_cast_real {
                    return Err(format!("type {}, expected INT32", type_name(ty)));
                }
                self.encoding
                    .decode(raw)
                    .map(f64::from)
                    .ok_or_else(|| format!("{} is not an integer", fmt_num(f64::from(raw))))
            }
        }
    }

    /// The reason of a failed validation, naming the parameter at fault when it is another
    /// one than the one being set.
    fn validation_reason(&self, index: usize, e: &SettingsError) -> String {
        match e.index() {
            Some(i) if i != index => format!("{} {}", PARAMS[i].id, e.reason()),
            _ => e.reason(),
        }
    }

    fn reject(&mut self, link: LinkId, index: usize, reason: &str) {
        let text = format!("{} rejected: {reason}", PARAMS[index].id);
        tracing::warn!(%text, "parameter set rejected");
        self.reads[slot(link)].insert(index);
        self.warn(link, text);
    }

    fn warn(&mut self, link: LinkId, text: String) {
        // Chunk ids above 32767 are the server's (the pilot's lie below).
        self.status_id = 0x8000 + (self.status_id.wrapping_add(1) & 0x7fff);
        let chunks = StatusText::chunks(Severity::Warning, &text, self.status_id);
        if self.status.len() + chunks.len() > STATUS_QUEUE {
            self.dropped_warnings += 1;
            return;
        }
        self.status.extend(chunks.into_iter().map(|c| (link, c)));
    }

    /// Sends PARAM_VALUE of parameter `index` on every link (a value changed by other means).
    pub fn announce(&mut self, index: usize) {
        if index < COUNT {
            self.announce.insert(index);
        }
    }

    /// Replaces the settings (a configuration reload) after validating them, and announces
    /// every parameter whose value changed; returns how many. Structural parameters are not
    /// guarded here: the caller decides whether a reload may change them while in control.
    pub fn replace_settings(&mut self, settings: Settings) -> Result<usize, SettingsError> {
        settings.validate()?;
        let mut n = 0;
        for i in settings.differences(&self.settings) {
            self.announce.insert(i);
            n += 1;
        }
        self.settings = settings;
        Ok(n)
    }

    /// The PARAM_VALUE of parameter `index` with its current value.
    fn param_value(&self, index: usize) -> ParamValue {
        let def = &PARAMS[index];
        let v = (def.read)(&self.settings);
        let (value, ty) = match def.kind {
            ParamKind::Real => (v as f32, ParamType::Real32),
            // Checked values are whole and within i32.
            _ => (self.encoding.encode(v as i32), ParamType::Int32),
        };
        ParamValue {
            id: self.ids[index],
            value,
            ty,
            count: COUNT as u16,
            index: index as u16,
        }
    }

    fn has_work(&self) -> bool {
        self.reads.iter().any(|r| !r.is_empty())
            || !self.announce.is_empty()
            || !self.status.is_empty()
            || self.lists.iter().any(Option::is_some)
    }

    /// When the next message is due (possibly already past); `None` when nothing is queued.
    pub fn poll_timeout(&self) -> Option<Duration> {
        if !self.has_work() {
            return None;
        }
        let at = self.refilled_at.unwrap_or(Duration::ZERO);
        Some(if self.tokens > 0 {
            at
        } else {
            at + self.pacing.interval
        })
    }

    /// The next message to send at `now`, if one is queued and pacing allows it.
    pub fn poll_transmit(&mut self, now: Duration) -> Option<Transmit> {
        self.poll_transmit_on(now, |_| true)
    }

    /// [`ParamServer::poll_transmit`] for the links `allows` admits now (`None`: a message
    /// for every link): the caller's per-link budget. The first waiting message, in the
    /// usual order, whose link is admitted goes; the others keep their place.
    pub fn poll_transmit_on(
        &mut self,
        now: Duration,
        allows: impl Fn(Option<LinkId>) -> bool,
    ) -> Option<Transmit> {
        self.refill(now);
        if self.tokens == 0 {
            return None;
        }
        let t = self.next_message(&allows)?;
        self.tokens -= 1;
        Some(t)
    }

    /// The links the waiting messages are for (`None`: every link), each once per kind of
    /// work: the caller's budget decides when they can go.
    pub fn waiting_links(&self) -> impl Iterator<Item = Option<LinkId>> + '_ {
        let reads = LINKS
            .into_iter()
            .filter(|l| !self.reads[slot(*l)].is_empty())
            .map(Some);
        let announce = (!self.announce.is_empty()).then_some(None);
        let status = self.status.iter().map(|(l, _)| Some(*l));
        let lists = LINKS
            .into_iter()
            .filter(|l| self.lists[slot(*l)].is_some())
            .map(Some);
        reads.chain(announce).chain(status).chain(lists)
    }

    /// Adds one token per elapsed interval, up to the burst.
    fn refill(&mut self, now: Duration) {
        let Some(at) = self.refilled_at else {
            self.refilled_at = Some(now);
            return;
        };
        if now <= at {
            // Time standing still (or a caller's clock going back) adds nothing.
            return;
        }
        let interval = self.pacing.interval.as_nanos().max(1);
        let earned = (now - at).as_nanos() / interval;
        let room = self.pacing.burst - self.tokens;
        if earned >= u128::from(room) {
            self.tokens = self.pacing.burst;
            self.refilled_at = Some(now);
        } else {
            // earned < room <= burst, a u32.
            let earned = earned as u32;
            self.tokens += earned;
            self.refilled_at = Some(at + self.pacing.interval * earned);
        }
    }

    fn next_message(&mut self, allows: &impl Fn(Option<LinkId>) -> bool) -> Option<Transmit> {
        for link in LINKS {
            if !allows(Some(link)) {
                continue;
            }
            if let Some(i) = self.reads[slot(link)].pop_first() {
                return Some(Transmit {
                    link: Some(link),
                    message: Outbound::ParamValue(self.param_value(i)),
                });
            }
        }
        if allows(None)
            && let Some(i) = self.announce.pop_first()
        {
            return Some(Transmit {
                link: None,
                message: Outbound::ParamValue(self.param_value(i)),
            });
        }
        // Chunks of one text stay in order: only the oldest warning of each link may go.
        if let Some(k) = LINKS
            .into_iter()
            .filter(|l| allows(Some(*l)))
            .find_map(|l| self.status.iter().position(|(sl, _)| *sl == l))
            && let Some((link, text)) = self.status.remove(k)
        {
            return Some(Transmit {
                link: Some(link),
                message: Outbound::StatusText(text),
            });
        }
        for k in 0..LINKS.len() {
            let s = (self.next_list_slot + k) % LINKS.len();
            if !allows(Some(LINKS[s])) {
                continue;
            }
            let Some(mut c) = self.lists[s] else {
                continue;
            };
            let value = self.param_value(c.next);
            c.next = (c.next + 1) % COUNT;
            c.remaining -= 1;
            self.lists[s] = (c.remaining > 0).then_some(c);
            self.next_list_slot = (s + 1) % LINKS.len();
            return Some(Transmit {
                link: Some(LINKS[s]),
                message: Outbound::ParamValue(value),
            });
        }
        None
    }
}

/// An id for a message, lossy for non-UTF-8 bytes.
fn show_id(id: &ParamId) -> String {
    let end = id.0.iter().position(|&b| b == 0).unwrap_or(16);
    String::from_utf8_lossy(&id.0[..end]).into_owned()
}

fn type_name(ty: ParamType) -> String {
    match ty {
        ParamType::Uint8 => "UINT8".to_owned(),
        ParamType::Int8 => "INT8".to_owned(),
        ParamType::Uint16 => "UINT16".to_owned(),
        ParamType::Int16 => "INT16".to_owned(),
        ParamType::Uint32 => "UINT32".to_owned(),
        ParamType::Int32 => "INT32".to_owned(),
        ParamType::Real32 => "REAL32".to_owned(),
        ParamType::Other(n) => format!("{n}"),
    }
}

#[cfg(test)]
mod tests {
    use crate::link::messages::Target;

    use super::*;

    const SYS: u8 = 1;
    const COMP: u8 = 191;
    const US: Target = Target {
        system: SYS,
        component: COMP,
    };

    fn server() -> ParamServer {
        ParamServer::new(Settings::flight(), SYS, COMP)
    }

    fn id(s: &str) -> ParamId {
        ParamId::new(s).expect("id")
    }

    fn index(s: &str) -> usize {
        table::by_id(s).expect("known").0
    }

    /// Everything the server releases from `start`, polling each time it says a message is
    /// due, with the times they went out.
    fn drain(server: &mut ParamServer, start: Duration) -> Vec<(Duration, Transmit)> {
        let mut out = Vec::new();
        let mut now = start;
        while let Some(due) = server.poll_timeout() {
            now = now.max(due);
            while let Some(t) = server.poll_transmit(now) {
                out.push((now, t));
            }
            assert!(out.len() < 10_000, "runaway");
        }
        out
    }

    fn values(out: &[(Duration, Transmit)]) -> Vec<(Option<LinkId>, ParamValue)> {
        out.iter()
            .filter_map(|(_, t)| match &t.message {
                Outbound::ParamValue(v) => Some((t.link, *v)),
                _ => None,
            })
            .collect()
    }

    /// The warnings sent, chunked ones joined as a ground station joins them (the padding
    /// of a chunk cut between words folded back into one space).
    fn texts(out: &[(Duration, Transmit)]) -> Vec<String> {
        let mut texts: Vec<(u16, String)> = vec![];
        for (_, t) in out {
            if let Outbound::StatusText(s) = &t.message {
                assert_eq!(s.severity, Severity::Warning);
                match texts.last_mut() {
                    Some((id, text)) if s.id != 0 && *id == s.id => text.push_str(&s.text),
                    _ => texts.push((s.id, s.text.clone())),
                }
            }
        }
        texts
            .into_iter()
            .map(|(_, t)| {
                t.split(' ')
                    .filter(|w| !w.is_empty())
                    .collect::<Vec<_>>()
                    .join(" ")
            })
            .collect()
    }

    fn set(value: f32, ty: ParamType, name: &str) -> ParamRequest {
        ParamRequest::Set {
            target: US,
            id: id(name),
            value,
            ty,
        }
    }

    #[test]
    fn list_sends_every_parameter_once_in_order() {
        let mut s = server();
        assert_eq!(s.poll_timeout(), None);
        assert!(
            s.handle_request(LinkId::Gcs, &ParamRequest::List { target: US }, false)
                .is_none()
        );
        let out = drain(&mut s, Duration::from_secs(5));
        let v = values(&out);
        assert_eq!(v.len(), COUNT);
        for (i, (link, pv)) in v.iter().enumerate() {
            assert_eq!(*link, Some(LinkId::Gcs), "replies on the requesting link");
            assert_eq!(usize::from(pv.index), i);
            assert_eq!(usize::from(pv.count), COUNT);
            assert_eq!(pv.id.as_str(), Some(PARAMS[i].id));
            let expected_ty = match PARAMS[i].kind {
                ParamKind::Real => ParamType::Real32,
                _ => ParamType::Int32,
            };
            assert_eq!(pv.ty, expected_ty);
        }
        let k1 = &v[index("FXT_OBS_K1")].1;
        assert_eq!(k1.value, 10.0);
        let tilt = &v[index("FXT_LIM_TILT")].1;
        assert_eq!(tilt.value, 45.0);
        let basis = &v[index("FXT_ADP_BASIS")].1;
        assert_eq!(IntEncoding::BytewisePx4.decode(basis.value), Some(2));
        assert_eq!(s.poll_timeout(), None, "nothing left");
    }

    #[test]
    fn repeated_lists_stay_bounded_and_complete() {
        let mut s = server();
        let list = ParamRequest::List { target: US };
        s.handle_request(LinkId::Vehicle, &list, false);
        let mut now = Duration::from_secs(1);
        let mut first = Vec::new();
        for _ in 0..10 {
            now = now.max(s.poll_timeout().expect("work"));
            if let Some(t) = s.poll_transmit(now) {
                first.push(t);
            }
        }
        // A flood of LISTs mid-way: no growth, no restart from 0.
        for _ in 0..1000 {
            s.handle_request(LinkId::Vehicle, &list, false);
        }
        let rest = drain(&mut s, now);
        let v = values(&rest);
        assert_eq!(v.len(), COUNT, "one full pass after the latest LIST");
        let mut seen: Vec<u16> = v.iter().map(|(_, p)| p.index).collect();
        assert_eq!(usize::from(seen[0]), first.len(), "continues where it was");
        seen.sort_unstable();
        assert_eq!(seen, (0..COUNT as u16).collect::<Vec<_>>());
    }

    #[test]
    fn lists_on_two_links_interleave() {
        let mut s = server();
        let list = ParamRequest::List { target: US };
        s.handle_request(LinkId::Vehicle, &list, false);
        s.handle_request(LinkId::Gcs, &list, false);
        let v = values(&drain(&mut s, Duration::ZERO));
        assert_eq!(v.len(), 2 * COUNT);
        assert_eq!(v[0].0, Some(LinkId::Vehicle));
        assert_eq!(v[1].0, Some(LinkId::Gcs));
        let gcs = v.iter().filter(|(l, _)| *l == Some(LinkId::Gcs)).count();
        assert_eq!(gcs, COUNT);
    }

    #[test]
    fn read_by_id_and_index() {
        let mut s = server();
        let req = ParamRequest::ReadById {
            target: US,
            id: id("FXT_OBS_K2"),
        };
        s.handle_request(LinkId::Gcs, &req, false);
        let i = index("FXT_DT_MAX");
        let req = ParamRequest::ReadByIndex {
            target: US,
            index: i as u16,
        };
        s.handle_request(LinkId::Vehicle, &req, false);
        let v = values(&drain(&mut s, Duration::ZERO));
        assert_eq!(v.len(), 2);
        let (link, pv) = v[0];
        assert_eq!(link, Some(LinkId::Vehicle));
        assert_eq!(pv.id.as_str(), Some("FXT_DT_MAX"));
        assert_eq!(usize::from(pv.index), i);
        assert_eq!(pv.value, 0.1);
        let (link, pv) = v[1];
        assert_eq!(link, Some(LinkId::Gcs));
        assert_eq!(pv.id.as_str(), Some("FXT_OBS_K2"));
        assert_eq!(pv.value, 5.0);
        assert_eq!(usize::from(pv.count), COUNT);
    }

    #[test]
    fn unknown_reads_warn_only_when_named() {
        let mut s = server();
        let all = Target {
            system: SYS,
            component: 0,
        };
        for target in [US, all] {
            s.handle_request(
                LinkId::Gcs,
                &ParamRequest::ReadById {
                    target,
                    id: id("MPC_XY_P"),
                },
                false,
            );
            s.handle_request(
                LinkId::Gcs,
                &ParamRequest::ReadByIndex {
                    target,
                    index: COUNT as u16,
                },
                false,
            );
        }
        let out = drain(&mut s, Duration::ZERO);
        assert!(values(&out).is_empty(), "no PARAM_VALUE for unknown ones");
        assert_eq!(
            texts(&out),
            [
                "MPC_XY_P: unknown parameter".to_owned(),
                format!("param index {COUNT} out of range 0..{}", COUNT - 1)
            ]
        );
    }

    #[test]
    fn set_is_applied_and_echoed_on_every_link() {
        let mut s = server();
        let change = s
            .handle_request(
                LinkId::Gcs,
                &set(12.5, ParamType::Real32, "FXT_OBS_K1"),
                true,
            )
            .expect("accepted");
        assert_eq!(change.id(), "FXT_OBS_K1");
        assert_eq!(change.value, 12.5);
        assert_eq!(change.settings.controller.observer.k1, 12.5);
        assert_eq!(s.settings().controller.observer.k1, 12.5);
        let out = drain(&mut s, Duration::ZERO);
        assert!(texts(&out).is_empty());
        let v = values(&out);
        assert_eq!(v.len(), 1);
        assert_eq!(v[0].0, None, "announced on all links");
        assert!((v[0].1.value - 12.5).abs() < 1e-5);

        // Tilt in degrees echoes what was sent.
        let change = s
            .handle_request(
                LinkId::Gcs,
                &set(33.3, ParamType::Real32, "FXT_LIM_TILT"),
                true,
            )
            .expect("accepted");
        assert_eq!(
            change.settings.controller.limits.tilt_max,
            f64::from(33.3f32).to_radians()
        );
        let v = values(&drain(&mut s, Duration::ZERO));
        assert_eq!(v[0].1.value, 33.3f32);
    }

    #[test]
    fn equal_value_is_echoed_without_a_change() {
        let mut s = server();
        // The listed f32 of 5/11 written back keeps the exact default.
        let beta = (5.0f64 / 11.0) as f32;
        assert!(
            s.handle_request(
                LinkId::Gcs,
                &set(beta, ParamType::Real32, "FXT_OBS_BETA"),
                true
            )
            .is_none()
        );
        assert_eq!(s.settings().controller.observer.beta, 5.0 / 11.0);
        // Structural but unchanged: fine even in control.
        let enc = IntEncoding::BytewisePx4.encode(2);
        assert!(
            s.handle_request(
                LinkId::Gcs,
                &set(enc, ParamType::Int32, "FXT_ADP_BASIS"),
                true
            )
            .is_none()
        );
        let out = drain(&mut s, Duration::ZERO);
        assert!(texts(&out).is_empty());
        let v = values(&out);
        assert_eq!(v.len(), 2);
        assert!(v.iter().all(|(l, _)| *l == Some(LinkId::Gcs)));
        assert_eq!(v[0].1.value, beta);
    }

    /// A rejected set: no change, the old value back on the requesting link, one warning.
    fn assert_rejected(s: &mut ParamServer, req: ParamRequest, in_control: bool, why: &str) {
        let before = *s.settings();
        let ParamRequest::Set { id: pid, .. } = req else {
            panic!("a set")
        };
        let name = pid.as_str().expect("id").to_owned();
        let old = s.param_value(index(&name)).value;
        assert!(s.handle_request(LinkId::Gcs, &req, in_control).is_none());
        assert_eq!(*s.settings(), before);
        let out = drain(s, Duration::ZERO);
        let v = values(&out);
        assert_eq!(v.len(), 1, "{out:?}");
        assert_eq!(v[0].0, Some(LinkId::Gcs));
        assert_eq!(v[0].1.id.as_str(), Some(name.as_str()));
        assert_eq!(v[0].1.value.to_bits(), old.to_bits(), "unchanged value");
        assert_eq!(texts(&out), [format!("{name} rejected: {why}")]);
    }

    #[test]
    fn bad_sets_echo_the_old_value_and_say_why() {
        let mut s = server();
        assert_rejected(
            &mut s,
            set(5000.0, ParamType::Real32, "FXT_OBS_K1"),
            false,
            "5000 > max 1000",
        );
        assert_rejected(
            &mut s,
            set(-2.0, ParamType::Real32, "FXT_OBS_K1"),
            false,
            "-2 < min 0",
        );
        assert_rejected(
            &mut s,
            set(f32::NAN, ParamType::Real32, "FXT_OBS_K1"),
            false,
            "not a finite number",
        );
        assert_rejected(
            &mut s,
            set(f32::INFINITY, ParamType::Real32, "FXT_OBS_K1"),
            false,
            "not a finite number",
        );
        assert_rejected(
            &mut s,
            set(12.0, ParamType::Int32, "FXT_OBS_K1"),
            false,
            "type INT32, expected REAL32",
        );
        assert_rejected(
            &mut s,
            set(1.0, ParamType::Real32, "FXT_ARM"),
            false,
            "type REAL32, expected INT32",
        );
        assert_rejected(
            &mut s,
            set(
                IntEncoding::BytewisePx4.encode(7),
                ParamType::Int32,
                "FXT_OBS_KIND",
            ),
            false,
            "7 is not 0..4",
        );
        // Each value in range, but a downward limit above gravity fails validation.
        assert_rejected(
            &mut s,
            set(12.0, ParamType::Real32, "FXT_LIM_A_DOWN"),
            false,
            "must be in (0, gravity): the thrust cannot pull down",
        );
        // Literal -> pd needs positive gains; the message names the parameter at fault.
        let (kp, _) = table::by_id("FXT_FF_KP_XY").expect("kp");
        let mut literal = Settings::flight();
        literal.set(index("FXT_FF_STRUCT"), 0.0).expect("literal");
        literal.set(kp, 0.0).expect("kp 0 is fine for literal");
        let mut s = ParamServer::new(literal, SYS, COMP);
        assert_rejected(
            &mut s,
            set(
                IntEncoding::BytewisePx4.encode(1),
                ParamType::Int32,
                "FXT_FF_STRUCT",
            ),
            false,
            "FXT_FF_KP_XY must be > 0 for pd",
        );
    }

    #[test]
    fn unknown_set_warns_only_when_named() {
        let mut s = server();
        let all = Target {
            system: SYS,
            component: 0,
        };
        for target in [all, US] {
            let req = ParamRequest::Set {
                target,
                id: id("FXT_NOPE"),
                value: 1.0,
                ty: ParamType::Real32,
            };
            assert!(s.handle_request(LinkId::Gcs, &req, false).is_none());
        }
        let out = drain(&mut s, Duration::ZERO);
        assert!(values(&out).is_empty());
        assert_eq!(texts(&out), ["FXT_NOPE: unknown parameter"]);
    }

    #[test]
    fn structural_changes_wait_until_not_in_control() {
        let mut s = server();
        let gaussian = set(
            IntEncoding::BytewisePx4.encode(0),
            ParamType::Int32,
            "FXT_ADP_BASIS",
        );
        assert_rejected(&mut s, gaussian, true, "structural, stop control first");
        let change = s
            .handle_request(LinkId::Gcs, &gaussian, false)
            .expect("accepted when not in control");
        assert_eq!(
            change.settings.controller.critic.basis,
            crate::control::config::BasisKind::Gaussian
        );
        // Non-structural gains change in flight.
        assert!(
            s.handle_request(
                LinkId::Gcs,
                &set(3.0, ParamType::Real32, "FXT_OBS_K2"),
                true
            )
            .is_some()
        );
    }

    #[test]
    fn only_requests_for_us_are_handled() {
        let mut s = server();
        let others = [
            Target {
                system: SYS,
                component: 1,
            },
            Target {
                system: 2,
                component: COMP,
            },
            Target {
                system: 2,
                component: 0,
            },
        ];
        for target in others {
            s.handle_request(LinkId::Gcs, &ParamRequest::List { target }, false);
            let req = ParamRequest::Set {
                target,
                id: id("FXT_OBS_K1"),
                value: 20.0,
                ty: ParamType::Real32,
            };
            assert!(s.handle_request(LinkId::Gcs, &req, false).is_none());
        }
        assert_eq!(s.poll_timeout(), None, "ignored");
        assert_eq!(s.settings().controller.observer.k1, 10.0);
        // Component 0 of our system, and a full broadcast, are for us.
        for target in [
            Target {
                system: SYS,
                component: 0,
            },
            Target {
                system: 0,
                component: 0,
            },
        ] {
            let req = ParamRequest::ReadById {
                target,
                id: id("FXT_OBS_K1"),
            };
            s.handle_request(LinkId::Gcs, &req, false);
            assert_eq!(values(&drain(&mut s, Duration::ZERO)).len(), 1);
        }
        // The system id learned later takes effect.
        s.set_system_id(7);
        let req = ParamRequest::ReadById {
            target: US,
            id: id("FXT_OBS_K1"),
        };
        s.handle_request(LinkId::Gcs, &req, false);
        assert_eq!(s.poll_timeout(), None);
    }

    #[test]
    fn integer_encodings() {
        assert_eq!(IntEncoding::BytewisePx4.encode(1).to_bits(), 1);
        assert_eq!(IntEncoding::BytewisePx4.encode(-1).to_bits(), u32::MAX);
        assert_eq!(IntEncoding::CCastArduPilot.encode(3), 3.0);
        assert_eq!(IntEncoding::CCastArduPilot.decode(2.5), None);
        assert_eq!(IntEncoding::CCastArduPilot.decode(f32::NAN), None);
        assert_eq!(
            IntEncoding::for_autopilot(AutopilotKind::ArduPilot),
            Some(IntEncoding::CCastArduPilot)
        );
        assert_eq!(
            IntEncoding::for_autopilot(AutopilotKind::Px4),
            Some(IntEncoding::BytewisePx4)
        );
        assert_eq!(IntEncoding::for_autopilot(AutopilotKind::Invalid), None);

        for encoding in [IntEncoding::BytewisePx4, IntEncoding::CCastArduPilot] {
            let mut s = server();
            s.set_encoding(encoding);
            let n = index("FXT_RETRY_N");
            s.handle_request(
                LinkId::Vehicle,
                &ParamRequest::ReadByIndex {
                    target: US,
                    index: n as u16,
                },
                false,
            );
            let v = values(&drain(&mut s, Duration::ZERO));
            assert_eq!(v[0].1.value.to_bits(), encoding.encode(8).to_bits());
            assert_eq!(v[0].1.ty, ParamType::Int32);
            let change = s
                .handle_request(
                    LinkId::Vehicle,
                    &set(encoding.encode(11), ParamType::Int32, "FXT_RETRY_N"),
                    true,
                )
                .expect("accepted");
            assert_eq!(change.settings.flight.retry_attempts, 11);
            let v = values(&drain(&mut s, Duration::ZERO));
            assert_eq!(v[0].1.value.to_bits(), encoding.encode(11).to_bits());
        }
        // The same float means different things: 11.0 C-cast is a huge byte-wise integer.
        let mut s = server();
        assert_rejected(
            &mut s,
            set(11.0, ParamType::Int32, "FXT_RETRY_N"),
            false,
            &format!("{} > max 100", 11.0f32.to_bits()),
        );
        let mut s = server();
        s.set_encoding(IntEncoding::CCastArduPilot);
        assert_rejected(
            &mut s,
            set(11.5, ParamType::Int32, "FXT_RETRY_N"),
            false,
            "11.5 is not an integer",
        );
    }

    #[test]
    fn ardupilot_systems_take_integers_sent_as_real32() {
        // What MAVProxy sends for `param set FXT_RETRY_N 11` on an ArduPilot system.
        let mut s = server();
        s.set_encoding(IntEncoding::CCastArduPilot);
        let change = s
            .handle_request(
                LinkId::Vehicle,
                &set(11.0, ParamType::Real32, "FXT_RETRY_N"),
                false,
            )
            .expect("accepted");
        assert_eq!(change.value, 11.0);
        let v = values(&drain(&mut s, Duration::from_secs(1)));
        assert_eq!(v.len(), 1);
        // Echoed as the INT32 it is, C-cast: the 11.0 MAVProxy compares with.
        assert_eq!((v[0].1.ty, v[0].1.value), (ParamType::Int32, 11.0));
        assert_rejected(
            &mut s,
            set(11.5, ParamType::Real32, "FXT_RETRY_N"),
            false,
            "11.5 is not an integer",
        );
        // On PX4 systems the same message stays refused.
        let mut s = server();
        assert_rejected(
            &mut s,
            set(11.0, ParamType::Real32, "FXT_RETRY_N"),
            false,
            "type REAL32, expected INT32",
        );
    }

    #[test]
    fn pacing_limits_the_rate() {
        let pacing = Pacing {
            interval: Duration::from_millis(2),
            burst: 4,
        };
        let mut s = server().with_pacing(pacing);
        s.handle_request(LinkId::Gcs, &ParamRequest::List { target: US }, false);
        let t0 = Duration::from_secs(10);
        // All at once at t0: only the burst goes.
        let mut n = 0;
        while s.poll_transmit(t0).is_some() {
            n += 1;
        }
        assert_eq!(n, 4);
        assert_eq!(s.poll_timeout(), Some(t0 + pacing.interval));
        assert!(s.poll_transmit(t0 + Duration::from_micros(1999)).is_none());
        assert!(s.poll_transmit(t0 + pacing.interval).is_some());
        assert!(s.poll_transmit(t0 + pacing.interval).is_none());
        // Over any window, no more than burst + window / interval messages.
        let out = drain(&mut s, t0 + pacing.interval);
        let times: Vec<Duration> = out.iter().map(|(t, _)| *t).collect();
        for w in times.windows(2) {
            assert!(w[1] - w[0] >= pacing.interval, "{w:?}");
        }
        assert_eq!(out.len(), COUNT - 5);
        let total = *times.last().expect("sent") - t0;
        assert_eq!(total, pacing.interval * (COUNT as u32 - 4));
        // A late poll after idling gets a burst again, never more.
        s.handle_request(LinkId::Gcs, &ParamRequest::List { target: US }, false);
        let later = t0 + Duration::from_secs(5);
        let mut n = 0;
        while s.poll_transmit(later).is_some() {
            n += 1;
        }
        assert_eq!(n, 4);
    }

    #[test]
    fn replies_jump_the_list() {
        let mut s = server();
        s.handle_request(LinkId::Gcs, &ParamRequest::List { target: US }, false);
        let t = s.poll_transmit(Duration::ZERO).expect("first list item");
        assert!(matches!(t.message, Outbound::ParamValue(v) if v.index == 0));
        s.handle_request(
            LinkId::Gcs,
            &set(20.0, ParamType::Real32, "FXT_OBS_K1"),
            false,
        );
        let t = s.poll_transmit(Duration::ZERO).expect("echo");
        assert_eq!(t.link, None);
        assert!(
            matches!(t.message, Outbound::ParamValue(v) if v.id.as_str() == Some("FXT_OBS_K1"))
        );
    }

    #[test]
    fn a_closed_link_waits_and_the_open_one_goes_on() {
        let mut s = server();
        s.handle_request(LinkId::Vehicle, &ParamRequest::List { target: US }, false);
        s.handle_request(LinkId::Gcs, &ParamRequest::List { target: US }, false);
        s.handle_request(
            LinkId::Vehicle,
            &ParamRequest::ReadById {
                target: US,
                id: id("FXT_OBS_K1"),
            },
            false,
        );
        let mut links: Vec<_> = s.waiting_links().collect();
        links.sort_by_key(|l| format!("{l:?}"));
        links.dedup();
        assert_eq!(
            links,
            [Some(LinkId::Gcs), Some(LinkId::Vehicle)],
            "reads and lists by link"
        );
        // Only the ground-station link has budget: its list goes, the vehicle's read and
        // list wait in place.
        let gcs_only = |l: Option<LinkId>| l == Some(LinkId::Gcs);
        for k in 0..10u64 {
            let t = s
                .poll_transmit_on(Duration::from_millis(2 * k), gcs_only)
                .expect("gcs list item");
            assert_eq!(t.link, Some(LinkId::Gcs));
        }
        let t = s
            .poll_transmit_on(Duration::from_millis(40), |_| true)
            .expect("the read");
        assert_eq!(t.link, Some(LinkId::Vehicle));
        assert!(matches!(t.message, Outbound::ParamValue(v) if v.id == id("FXT_OBS_K1")));
        // A message for every link waits while one of them is closed.
        s.announce(0);
        let vehicle_only = |l: Option<LinkId>| l == Some(LinkId::Vehicle);
        let t = s
            .poll_transmit_on(Duration::from_millis(50), vehicle_only)
            .expect("vehicle list");
        assert_eq!(t.link, Some(LinkId::Vehicle), "not the announcement");
    }

    #[test]
    fn a_read_repeated_after_its_answer_is_answered_again() {
        let mut s = server();
        let read = ParamRequest::ReadByIndex {
            target: US,
            index: 3,
        };
        s.handle_request(LinkId::Vehicle, &read, false);
        s.handle_request(LinkId::Vehicle, &read, false);
        assert_eq!(
            values(&drain(&mut s, Duration::ZERO)).len(),
            1,
            "pending once"
        );
        s.handle_request(LinkId::Vehicle, &read, false);
        let again = values(&drain(&mut s, Duration::from_secs(1)));
        assert_eq!(again.len(), 1, "the retry is answered");
        assert_eq!(again[0].1.index, 3);
    }

    #[test]
    fn warnings_are_bounded() {
        let mut s = server();
        for _ in 0..100 {
            s.handle_request(
                LinkId::Gcs,
                &set(5000.0, ParamType::Real32, "FXT_OBS_K1"),
                false,
            );
        }
        let out = drain(&mut s, Duration::ZERO);
        assert_eq!(texts(&out).len(), STATUS_QUEUE);
        assert_eq!(values(&out).len(), 1, "one echo for the same parameter");
        assert_eq!(s.dropped_warnings(), 100 - STATUS_QUEUE as u64);
    }

    mod props {
        use proptest::prelude::*;

        use super::*;

        fn target() -> impl Strategy<Value = Target> {
            (
                prop_oneof![Just(0u8), Just(SYS), any::<u8>()],
                prop_oneof![Just(0u8), Just(COMP), any::<u8>()],
            )
                .prop_map(|(system, component)| Target { system, component })
        }

        fn param_id() -> impl Strategy<Value = ParamId> {
            prop_oneof![
                (0..COUNT).prop_map(|i| ParamId::new(PARAMS[i].id).expect("id")),
                any::<[u8; 16]>().prop_map(ParamId),
            ]
        }

        fn param_type() -> impl Strategy<Value = ParamType> {
            prop_oneof![
                Just(ParamType::Real32),
                Just(ParamType::Int32),
                any::<u8>().prop_map(ParamType::Other),
                Just(ParamType::Uint8),
            ]
        }

        fn request() -> impl Strategy<Value = ParamRequest> {
            prop_oneof![
                target().prop_map(|target| ParamRequest::List { target }),
                (target(), param_id())
                    .prop_map(|(target, id)| ParamRequest::ReadById { target, id }),
                (target(), any::<u16>())
                    .prop_map(|(target, index)| ParamRequest::ReadByIndex { target, index }),
                (
                    target(),
                    param_id(),
                    any::<u32>(),
                    -2.0f32..2000.0,
                    any::<bool>(),
                    param_type()
                )
                    .prop_map(|(target, id, bits, plain, raw, ty)| {
                        ParamRequest::Set {
                            target,
                            id,
                            value: if raw { f32::from_bits(bits) } else { plain },
                            ty,
                        }
                    }),
            ]
        }

        proptest! {
            /// Whatever arrives: no panic, the settings stay valid, a change is what the
            /// server now holds, and the output is bounded by the table size and the queue.
            #[test]
            fn any_request_stream_keeps_the_server_sane(
                steps in proptest::collection::vec(
                    (request(), any::<bool>(), any::<bool>(), 0u64..5_000),
                    1..200,
                ),
            ) {
                let mut s = server();
                let mut now = Duration::ZERO;
                for (req, gcs, in_control, dt_us) in steps {
                    let link = if gcs { LinkId::Gcs } else { LinkId::Vehicle };
                    let before = *s.settings();
                    if let Some(change) = s.handle_request(link, &req, in_control) {
                        prop_assert_eq!(&change.settings, s.settings());
                        prop_assert!(change.settings.validate().is_ok());
                        if in_control {
                            prop_assert!(!PARAMS[change.index].structural);
                        }
                        let changed: Vec<usize> = before.differences(s.settings()).collect();
                        prop_assert!(changed.iter().all(|&i| i == change.index));
                    } else {
                        prop_assert_eq!(&before, s.settings());
                    }
                    prop_assert!(s.status.len() <= STATUS_QUEUE);
                    now += Duration::from_micros(dt_us);
                    let mut n = 0;
                    while s.poll_transmit(now).is_some() {
                        n += 1;
                    }
                    prop_assert!(n <= Pacing::default().burst as usize);
                }
                // Bounded backlog: at most two full lists, reads and announcements per
                // parameter, and the warning queue.
                let left = drain(&mut s, now).len();
                prop_assert!(left <= 2 * COUNT + 3 * COUNT + STATUS_QUEUE, "{}", left);
            }
        }
    }

    #[test]
    fn replaced_settings_are_announced() {
        let mut s = server();
        let mut next = Settings::flight();
        next.controller.observer.k1 = 11.0;
        next.flight.arm = true;
        assert_eq!(s.replace_settings(next).expect("valid"), 2);
        s.announce(index("FXT_OBS_K1"));
        let v = values(&drain(&mut s, Duration::ZERO));
        let ids: Vec<_> = v.iter().map(|(l, p)| (*l, p.id.as_str())).collect();
        assert_eq!(ids, [(None, Some("FXT_OBS_K1")), (None, Some("FXT_ARM"))]);
        let mut bad = next;
        bad.controller.observer.k1 = f64::NAN;
        assert!(s.replace_settings(bad).is_err());
        assert_eq!(s.settings().controller.observer.k1, 11.0);
    }

    #[test]
    fn a_set_is_committed_only_after_the_validator_accepts_the_whole_candidate() {
        let mut s = server();
        let mut seen = None;
        let out = s.handle_request_with(
            LinkId::Gcs,
            &set(12.5, ParamType::Real32, "FXT_OBS_K1"),
            false,
            |candidate: &Settings| {
                seen = Some(*candidate);
                Err("warm start does not converge")
            },
        );
        let k1 = index("FXT_OBS_K1");
        assert_eq!(
            out,
            Some(SetOutcome::Vetoed {
                index: k1,
                error: "warm start does not converge"
            })
        );
        let candidate = seen.expect("validator called");
        assert_eq!(candidate.controller.observer.k1, 12.5);
        assert_eq!(
            candidate
                .differences(&Settings::flight())
                .collect::<Vec<_>>(),
            [k1]
        );
        assert_eq!(s.settings(), &Settings::flight(), "never committed");
        let v = values(&drain(&mut s, Duration::ZERO));
        assert_eq!(v.len(), 1);
        assert_eq!(v[0].0, None, "the unchanged value announced on all links");
        assert_eq!(v[0].1.value, 10.0);

        // A set the server refuses never reaches the validator.
        let out = s.handle_request_with(
            LinkId::Gcs,
            &set(5000.0, ParamType::Real32, "FXT_OBS_K1"),
            false,
            |_: &Settings| -> Result<(), ()> { panic!("validator called for a refused set") },
        );
        assert_eq!(out, None);

        let out = s.handle_request_with(
            LinkId::Gcs,
            &set(12.5, ParamType::Real32, "FXT_OBS_K1"),
            false,
            |_: &Settings| Ok::<(), ()>(()),
        );
        assert!(matches!(out, Some(SetOutcome::Committed(c)) if c.index == k1));
        assert_eq!(s.settings().controller.observer.k1, 12.5);
    }
}
