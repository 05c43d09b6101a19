//! The sans-IO vehicle state machine: what PX4 and ArduPilot expect from an offboard
//! companion, fed with events and time, returning commands to send.
//!
//! Phases: wait for the autopilot -> wait for estimates -> (PX4) stream hold setpoints for
//! at least `prestream` s -> request OFFBOARD (PX4) / GUIDED (ArduPilot) with retries and
//! exponential backoff, confirmed from the heartbeat (never from the ACK alone) -> arm if
//! asked -> take off if landed (ArduPilot: NAV_TAKEOFF; PX4: the pilot climbs in
//! OFFBOARD) -> track -> end with Hold or Land. Once the vehicle has been in
//! OFFBOARD/GUIDED, any heartbeat showing another mode (pilot, ground station, failsafe)
//! or a disarm releases it: fxtrack stops commanding at once and never requests the mode
//! again by itself.
//!
//! Per autopilot ([`Autopilot::streams_in`]): PX4 refuses OFFBOARD without a setpoint
//! stream, so setpoints flow from the prestream on. ArduPilot needs none before GUIDED, and
//! flies whatever arrives in GUIDED at once, so it gets no setpoint before fxtrack is
//! engaged (tracking): fxtrack switches to GUIDED first, or, handed a vehicle already in
//! GUIDED, engages directly.
//!
//! At identification fxtrack reads the autopilot's configuration
//! ([`autopilot_config`]); the mode is requested only once that is done (answered or timed
//! out). On ArduPilot, `GUID_OPTIONS` without bits 4 and 5 (48) refuses the flight
//! ([`Phase::GaveUp`]) unless `configure_autopilot` allows fxtrack to set them, in which case
//! the old value is written back when the run ends, however it ends.
//!
//! Commands are resent only while unanswered: TEMPORARILY_REJECTED is retried with backoff;
//! ACCEPTED, IN_PROGRESS, DENIED and FAILED stop the resending of NAV_TAKEOFF and
//! COMPONENT_ARM_DISARM (a repeated NAV_TAKEOFF during the climb is answered FAILED), and a
//! first answer DENIED/FAILED gives up. A mode request (DO_SET_MODE, idempotent) is confirmed
//! from the heartbeat: after ACCEPTED it is resent only if the heartbeat has not shown the
//! mode within 1.5 s, and a refusal is retried with backoff up to `retry_attempts`.
//!
//! Time is an argument (`now`, a monotonic duration from an arbitrary origin); nothing here
//! reads a clock or touches a socket.

pub mod autopilot_config;

use std::time::Duration;

use crate::flight_settings::{EndAction, FlightSettings};
use crate::link::messages::{
    AutopilotKind, CommandAck, CommandLong, CommandResult, Heartbeat, ParamRequest, ParamType,
    ParamValue, Target, cmd,
};
pub use autopilot_config::AutopilotConfig;
use autopilot_config::{
    ConfigReader, GUID_OPTIONS_NEEDED, IntConvention, ParamWrite, WriteOutcome,
};

/// The autopilot family fxtrack is talking to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Autopilot {
    /// PX4: `custom_mode = main << 16 | sub << 24`.
    Px4,
    /// ArduPilot Copter: `custom_mode` is the mode number.
    ArduPilot,
}

/// PX4 main modes.
mod px4 {
    pub const MAIN_POSCTL: u32 = 3;
    pub const MAIN_AUTO: u32 = 4;
    pub const MAIN_OFFBOARD: u32 = 6;
    pub const SUB_LOITER: u32 = 3;
    pub const SUB_LAND: u32 = 6;
}

/// ArduPilot Copter mode numbers.
mod ardupilot {
    pub const GUIDED: u32 = 4;
    pub const LOITER: u32 = 5;
    pub const LAND: u32 = 9;
}

/// A mode fxtrack asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModeRequest {
    /// PX4 OFFBOARD / ArduPilot GUIDED.
    Offboard,
    /// PX4 AUTO.LOITER (Hold) / ArduPilot LOITER.
    Hold,
    /// PX4 AUTO.LAND / ArduPilot LAND.
    Land,
}

impl Autopilot {
    /// The family named in a heartbeat, if fxtrack can fly it.
    pub fn from_heartbeat(hb: &Heartbeat) -> Option<Self> {
        match hb.autopilot {
            AutopilotKind::Px4 => Some(Autopilot::Px4),
            AutopilotKind::ArduPilot => Some(Autopilot::ArduPilot),
            _ => None,
        }
    }

    /// DO_SET_MODE parameters `(param2, param3)` for a mode.
    fn mode_params(self, mode: ModeRequest) -> (f32, f32) {
        match (self, mode) {
            (Autopilot::Px4, ModeRequest::Offboard) => (px4::MAIN_OFFBOARD as f32, 0.0),
            (Autopilot::Px4, ModeRequest::Hold) => (px4::MAIN_AUTO as f32, px4::SUB_LOITER as f32),
            (Autopilot::Px4, ModeRequest::Land) => (px4::MAIN_AUTO as f32, px4::SUB_LAND as f32),
            (Autopilot::ArduPilot, ModeRequest::Offboard) => (ardupilot::GUIDED as f32, 0.0),
            (Autopilot::ArduPilot, ModeRequest::Hold) => (ardupilot::LOITER as f32, 0.0),
            (Autopilot::ArduPilot, ModeRequest::Land) => (ardupilot::LAND as f32, 0.0),
        }
    }

    /// Whether fxtrack streams setpoints to this autopilot in `phase`: PX4 from the
    /// prestream on ([`Phase::streams`]), ArduPilot only once engaged ([`Phase::in_control`]).
    pub fn streams_in(self, phase: Phase) -> bool {
        match self {
            Autopilot::Px4 => phase.streams(),
            Autopilot::ArduPilot => phase.in_control(),
        }
    }

    /// Whether `custom_mode` is the mode asked for.
    pub fn is_mode(self, custom_mode: u32, mode: ModeRequest) -> bool {
        match self {
            Autopilot::Px4 => {
                let main = (custom_mode >> 16) & 0xff;
                let sub = (custom_mode >> 24) & 0xff;
                match mode {
                    ModeRequest::Offboard => main == px4::MAIN_OFFBOARD,
                    ModeRequest::Hold => main == px4::MAIN_AUTO && sub == px4::SUB_LOITER,
                    ModeRequest::Land => main == px4::MAIN_AUTO && sub == px4::SUB_LAND,
                }
            }
            Autopilot::ArduPilot => {
                let (want, _) = self.mode_params(mode);
                custom_mode == want as u32
            }
        }
    }

    /// The autopilot's own name of a requested mode, for status texts ("OFFBOARD" on PX4,
    /// "GUIDED" on ArduPilot, never "offboard" in GUIDED).
    pub fn request_name(self, mode: ModeRequest) -> String {
        let (main, sub) = self.mode_params(mode);
        match self {
            Autopilot::Px4 => self.mode_name((main as u32) << 16 | (sub as u32) << 24),
            Autopilot::ArduPilot => self.mode_name(main as u32),
        }
    }

    /// A readable name of `custom_mode`, for logs and status texts.
    pub fn mode_name(self, custom_mode: u32) -> String {
        match self {
            Autopilot::Px4 => {
                let main = (custom_mode >> 16) & 0xff;
                let sub = (custom_mode >> 24) & 0xff;
                match (main, sub) {
                    (1, _) => "MANUAL".into(),
                    (2, _) => "ALTCTL".into(),
                    (px4::MAIN_POSCTL, _) => "POSCTL".into(),
                    (px4::MAIN_AUTO, 2) => "TAKEOFF".into(),
                    (px4::MAIN_AUTO, px4::SUB_LOITER) => "HOLD".into(),
                    (px4::MAIN_AUTO, 5) => "RTL".into(),
                    (px4::MAIN_AUTO, px4::SUB_LAND) => "LAND".into(),
                    (px4::MAIN_OFFBOARD, _) => "OFFBOARD".into(),
                    (7, _) => "STABILIZED".into(),
                    _ => format!("PX4({main}.{sub})"),
                }
            }
            Autopilot::ArduPilot => match custom_mode {
                0 => "STABILIZE".into(),
                2 => "ALT_HOLD".into(),
                ardupilot::GUIDED => "GUIDED".into(),
                ardupilot::LOITER => "LOITER".into(),
                6 => "RTL".into(),
                ardupilot::LAND => "LAND".into(),
                17 => "BRAKE".into(),
                m => format!("MODE({m})"),
            },
        }
    }
}

/// Where the engagement sequence is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// No autopilot heartbeat yet.
    WaitVehicle,
    /// Vehicle known; waiting for valid estimates.
    WaitEstimate,
    /// Streaming hold setpoints before asking for the mode (PX4 only).
    Prestream,
    /// Asking for OFFBOARD/GUIDED (retrying with backoff); PX4: while streaming hold
    /// setpoints.
    RequestMode,
    /// In OFFBOARD/GUIDED, arming.
    Arming,
    /// Taking off (ArduPilot NAV_TAKEOFF: no setpoints stream meanwhile; PX4: the pilot climbs).
    Takeoff,
    /// Flying the trajectory.
    Tracking,
    /// Trajectory done: asking for Hold or Land while still streaming.
    Ending,
    /// Finished normally; no longer commanding.
    Done,
    /// The vehicle left OFFBOARD/GUIDED (or disarmed) on its own: never commanded again.
    Released,
    /// A failsafe stopped the stream; Hold was commanded. No automatic re-engage.
    Failsafe,
    /// The mode request was refused every time.
    GaveUp,
}

impl Phase {
    /// Short lowercase name for logs.
    pub fn name(self) -> &'static str {
        match self {
            Phase::WaitVehicle => "wait_vehicle",
            Phase::WaitEstimate => "wait_estimate",
            Phase::Prestream => "prestream",
            Phase::RequestMode => "request_mode",
            Phase::Arming => "arming",
            Phase::Takeoff => "takeoff",
            Phase::Tracking => "tracking",
            Phase::Ending => "ending",
            Phase::Done => "done",
            Phase::Released => "released",
            Phase::Failsafe => "failsafe",
            Phase::GaveUp => "gave_up",
        }
    }

    /// Whether fxtrack streams setpoints to a PX4 in this phase (per autopilot:
    /// [`Autopilot::streams_in`]).
    pub fn streams(self) -> bool {
        matches!(
            self,
            Phase::Prestream | Phase::RequestMode | Phase::Arming | Phase::Tracking | Phase::Ending
        )
    }

    /// Whether the vehicle flies fxtrack's setpoints in this phase (the controller adapts).
    pub fn in_control(self) -> bool {
        matches!(self, Phase::Tracking | Phase::Ending)
    }

    /// Whether the run is over.
    pub fn is_final(self) -> bool {
        matches!(
            self,
            Phase::Done | Phase::Released | Phase::Failsafe | Phase::GaveUp
        )
    }
}

/// What the state machine wants the pilot to do, besides sending commands.
#[derive(Debug, Clone, PartialEq)]
pub enum VehicleEvent {
    /// The vehicle was identified (lock the link onto its address).
    Identified {
        /// Autopilot family.
        autopilot: Autopilot,
        /// System id.
        system_id: u8,
        /// Component id.
        component_id: u8,
    },
    /// The phase changed; `reason` says why (for STATUSTEXT and logs).
    PhaseChanged {
        /// Previous phase.
        from: Phase,
        /// New phase.
        to: Phase,
        /// Why.
        reason: String,
    },
    /// The vehicle's mode changed.
    ModeChanged {
        /// Name of the new mode.
        name: String,
    },
    /// The vehicle went silent (no heartbeat for `vehicle_timeout`).
    Lost,
    /// The vehicle came back after being lost (possibly restarted): rediscovered, not engaged.
    Rediscovered,
    /// The autopilot's configuration was read (what did not answer is in `missing`).
    AutopilotConfig(AutopilotConfig),
    /// Something for the log and console (not a STATUSTEXT): `warning` or information.
    Notice {
        /// Whether it is a warning.
        warning: bool,
        /// The text.
        text: String,
    },
}

/// Where fxtrack stands with ArduPilot's `GUID_OPTIONS`.
#[derive(Debug, Clone)]
enum Guid {
    /// Not known yet, or not an ArduPilot.
    Unchecked,
    /// Fit to fly (bits set, or not read: the flight goes ahead with a warning).
    Fine,
    /// Being set to the value fxtrack needs; `old` is restored at the end.
    Setting { old: u32, write: ParamWrite },
    /// Set by fxtrack; `old` is restored at the end.
    Changed { old: u32 },
    /// Being restored to `old`.
    Restoring { old: u32, write: ParamWrite },
    /// Restored, or the restore failed: nothing more to do.
    Finished,
}

/// A command in flight, retried with backoff until answered (a mode: until confirmed).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Pending {
    command: CommandLong,
    /// When it is sent (again); `None`: answered, waiting for its effect without resending.
    next_send: Option<Duration>,
    attempts: u32,
    delay: Duration,
}

/// How long a vehicle may stay silent before it counts as lost.
const VEHICLE_TIMEOUT: Duration = Duration::from_secs(3);
/// How long an accepted mode request may wait for the heartbeat to confirm it.
const CONFIRM_TIMEOUT: Duration = Duration::from_millis(1500);

/// The vehicle state machine.
#[derive(Debug, Clone)]
pub struct VehicleMachine {
    settings: FlightSettings,
    phase: Phase,
    autopilot: Option<Autopilot>,
    system_id: u8,
    component_id: u8,
    custom_mode: Option<u32>,
    armed: bool,
    last_heartbeat: Option<Duration>,
    lost: bool,
    phase_since: Duration,
    /// Whether OFFBOARD/GUIDED was confirmed at least once (from then on, leaving it releases).
    entered: bool,
    pending: Option<Pending>,
    outbox: Vec<CommandLong>,
    events: Vec<VehicleEvent>,
    landed_at_start: Option<bool>,
    tracking_done: bool,
    /// The estimate-rate request (SET_MESSAGE_INTERVAL): next send and attempts left, until
    /// the vehicle acknowledges it. Kept apart from `pending`, which sequences the modes.
    interval_request: Option<(Duration, u32)>,
    /// Whether a valid estimate has arrived.
    estimates_valid: bool,
    /// Reads the autopilot's configuration from identification on.
    reader: Option<ConfigReader>,
    /// The configuration, once read.
    config: Option<AutopilotConfig>,
    guid: Guid,
    /// Parameter requests to send to the autopilot.
    param_outbox: Vec<ParamRequest>,
}

impl VehicleMachine {
    /// A machine waiting for its vehicle.
    pub fn new(settings: FlightSettings) -> Self {
        Self {
            settings,
            phase: Phase::WaitVehicle,
            autopilot: None,
            system_id: 0,
            component_id: 0,
            custom_mode: None,
            armed: false,
            last_heartbeat: None,
            lost: false,
            phase_since: Duration::ZERO,
            entered: false,
            pending: None,
            outbox: Vec::new(),
            events: Vec::new(),
            landed_at_start: None,
            tracking_done: false,
            interval_request: None,
            estimates_valid: false,
            reader: None,
            config: None,
            guid: Guid::Unchecked,
            param_outbox: Vec::new(),
        }
    }

    /// The autopilot's configuration, once read.
    pub fn autopilot_config(&self) -> Option<&AutopilotConfig> {
        self.config.as_ref()
    }

    /// Whether fxtrack streams setpoints now (see [`Autopilot::streams_in`]).
    pub fn streams(&self) -> bool {
        self.streams_in(self.phase)
    }

    /// Whether fxtrack streams setpoints to this vehicle in `phase`.
    pub fn streams_in(&self, phase: Phase) -> bool {
        self.autopilot.unwrap_or(Autopilot::Px4).streams_in(phase)
    }

    /// Current phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Time the current phase started.
    pub fn phase_since(&self) -> Duration {
        self.phase_since
    }

    /// The identified autopilot.
    pub fn autopilot(&self) -> Option<Autopilot> {
        self.autopilot
    }

    /// The vehicle's system and autopilot component ids (0 until identified).
    pub fn vehicle_ids(&self) -> (u8, u8) {
        (self.system_id, self.component_id)
    }

    /// The vehicle's current mode name.
    pub fn mode_name(&self) -> Option<String> {
        Some(self.autopilot?.mode_name(self.custom_mode?))
    }

    /// Whether the vehicle reports armed.
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// Updates the settings (live parameter changes).
    pub fn set_settings(&mut self, settings: FlightSettings) {
        self.settings = settings;
    }

    /// The identified autopilot's own name of `mode`, for status texts.
    fn request_name(&self, mode: ModeRequest) -> String {
        self.autopilot
            .map_or_else(|| format!("{mode:?}"), |ap| ap.request_name(mode))
    }

    fn set_phase(&mut self, now: Duration, to: Phase, reason: impl Into<String>) {
        if to == self.phase {
            return;
        }
        let from = self.phase;
        self.phase = to;
        self.phase_since = now;
        if !to.streams() || to.is_final() {
            // Commands of the old phase no longer apply (a final phase queues its own).
            self.pending = None;
        }
        self.events.push(VehicleEvent::PhaseChanged {
            from,
            to,
            reason: reason.into(),
        });
        if to.is_final() {
            self.restore_autopilot(now);
        }
    }

    fn notice(&mut self, warning: bool, text: impl Into<String>) {
        self.events.push(VehicleEvent::Notice {
            warning,
            text: text.into(),
        });
    }

    /// The run is over: what fxtrack changed on the autopilot is written back.
    fn restore_autopilot(&mut self, now: Duration) {
        let old = match &self.guid {
            Guid::Setting { old, .. } | Guid::Changed { old } => *old,
            _ => return,
        };
        let ty = self
            .reader
            .as_ref()
            .and_then(|r| r.wire_type("GUID_OPTIONS"))
            .unwrap_or(ParamType::Int32);
        let write = ParamWrite::new(
            "GUID_OPTIONS",
            old,
            ty,
            IntConvention::CCast,
            self.param_target(),
            now,
        );
        self.guid = Guid::Restoring { old, write };
    }

    /// The autopilot component's address for parameters.
    fn param_target(&self) -> Target {
        self.target()
    }

    /// Advances the parameter reader and writers to `now` and acts on what they concluded.
    fn settle_params(&mut self, now: Duration) {
        if let Some(r) = &mut self.reader {
            r.handle_timeout(now);
            while let Some(q) = r.poll_request() {
                self.param_outbox.push(q);
            }
            if self.config.is_none() && r.is_done() {
                let config = r.config();
                self.config = Some(config.clone());
                self.events.push(VehicleEvent::AutopilotConfig(config));
                self.check_guid_options(now);
            }
        }
        let mut done = None;
        if let Guid::Setting { write, .. } | Guid::Restoring { write, .. } = &mut self.guid {
            write.handle_timeout(now);
            if let Some(q) = write.poll_request() {
                self.param_outbox.push(q);
            }
            done = Some((write.outcome(), write.value()));
        }
        match (&self.guid, done) {
            (Guid::Setting { old, .. }, Some((WriteOutcome::Confirmed, new))) => {
                let old = *old;
                self.guid = Guid::Changed { old };
                self.notice(
                    false,
                    format!(
                        "GUID_OPTIONS set to {new} for the flight (was {old}; restored at the end)"
                    ),
                );
                self.try_engage(now);
            }
            (Guid::Setting { .. }, Some((WriteOutcome::Failed(kept), new))) => {
                let kept = kept.map_or("no echo".to_string(), |k| format!("it kept {k}"));
                self.notice(
                    true,
                    format!("ArduPilot did not take GUID_OPTIONS={new} ({kept}); not engaging"),
                );
                self.set_phase(now, Phase::GaveUp, "GUID_OPTIONS not set; not engaging");
            }
            (Guid::Restoring { old, .. }, Some((WriteOutcome::Confirmed, _))) => {
                let old = *old;
                self.guid = Guid::Finished;
                self.notice(false, format!("GUID_OPTIONS restored to {old}"));
            }
            (Guid::Restoring { old, .. }, Some((WriteOutcome::Failed(kept), _))) => {
                let old = *old;
                self.guid = Guid::Finished;
                let now_is = kept.map_or("unknown".to_string(), |k| k.to_string());
                self.notice(
                    true,
                    format!(
                        "GUID_OPTIONS NOT restored to {old} (now {now_is}): set it back by hand"
                    ),
                );
            }
            _ => {}
        }
    }

    /// ArduPilot: `GUID_OPTIONS` decides whether the flight may go ahead (module docs).
    fn check_guid_options(&mut self, now: Duration) {
        if self.autopilot != Some(Autopilot::ArduPilot) || self.phase.is_final() {
            self.guid = Guid::Fine;
            return;
        }
        let read = self.config.as_ref().and_then(|c| c.guid_options);
        match read {
            Some(v) if v & GUID_OPTIONS_NEEDED == GUID_OPTIONS_NEEDED => self.guid = Guid::Fine,
            Some(old) if self.settings.configure_autopilot => {
                let ty = self
                    .reader
                    .as_ref()
                    .and_then(|r| r.wire_type("GUID_OPTIONS"))
                    .unwrap_or(ParamType::Int32);
                let write = ParamWrite::new(
                    "GUID_OPTIONS",
                    old | GUID_OPTIONS_NEEDED,
                    ty,
                    IntConvention::CCast,
                    self.param_target(),
                    now,
                );
                self.guid = Guid::Setting { old, write };
                self.settle_params(now);
            }
            Some(old) => {
                self.notice(
                    true,
                    format!(
                        "ArduPilot GUID_OPTIONS={old} lacks bits 4 and 5 (16+32): GUIDED would \
                         stabilise its own path around fxtrack's accelerations. Set \
                         GUID_OPTIONS={} or pass --configure-autopilot \
                         (flight.configure_autopilot = true) to let fxtrack set it for the flight",
                        old | GUID_OPTIONS_NEEDED
                    ),
                );
                self.set_phase(now, Phase::GaveUp, "refused: set GUID_OPTIONS=48 first");
            }
            None => {
                self.guid = Guid::Fine;
                self.notice(
                    true,
                    "ArduPilot GUID_OPTIONS could not be read: if it lacks 48, GUIDED \
                     stabilises its own path around fxtrack's accelerations",
                );
            }
        }
    }

    /// Whether the configuration allows asking for the mode.
    fn configured(&self) -> bool {
        self.config.is_some() && matches!(self.guid, Guid::Fine | Guid::Changed { .. })
    }

    /// Asks for the mode once everything before it is done: the configuration read (and
    /// fixed), and PX4's prestream or ArduPilot's first valid estimate. An ArduPilot
    /// already in GUIDED is engaged directly.
    fn try_engage(&mut self, now: Duration) {
        if !self.configured() {
            return;
        }
        let Some(ap) = self.autopilot else { return };
        match (ap, self.phase) {
            (Autopilot::Px4, Phase::Prestream)
                if now.saturating_sub(self.phase_since) >= secs(self.settings.prestream) =>
            {
                self.set_phase(
                    now,
                    Phase::RequestMode,
                    format!(
                        "setpoints streamed; requesting {}",
                        self.request_name(ModeRequest::Offboard)
                    ),
                );
                self.request_mode(now, ModeRequest::Offboard);
            }
            (Autopilot::ArduPilot, Phase::WaitEstimate) if self.estimates_valid => {
                let guided = self
                    .custom_mode
                    .is_some_and(|m| ap.is_mode(m, ModeRequest::Offboard));
                if guided {
                    self.entered = true;
                    self.offboard_confirmed(now, "already in GUIDED");
                } else {
                    self.set_phase(
                        now,
                        Phase::RequestMode,
                        "estimates valid; requesting GUIDED",
                    );
                    self.request_mode(now, ModeRequest::Offboard);
                }
            }
            _ => {}
        }
    }

    /// The vehicle is in OFFBOARD/GUIDED (confirmed by its heartbeat, or found there):
    /// arm, release a disarmed vehicle fxtrack may not arm, or engage.
    fn offboard_confirmed(&mut self, now: Duration, how: &str) {
        if self.settings.arm && !self.armed {
            self.set_phase(now, Phase::Arming, format!("{how}; arming"));
            self.start_command(
                now,
                cmd::COMPONENT_ARM_DISARM,
                [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            );
        } else if !self.armed {
            // Nothing to fly: a disarmed vehicle without permission to arm.
            self.set_phase(
                now,
                Phase::Released,
                "disarmed, and arming not enabled (--arm)",
            );
        } else {
            let engaged = format!(
                "{} control engaged",
                self.request_name(ModeRequest::Offboard)
            );
            self.set_phase(now, Phase::Tracking, engaged);
        }
    }

    /// A PARAM_VALUE from the autopilot (its own parameters).
    pub fn handle_param_value(&mut self, now: Duration, v: &ParamValue) {
        if let Some(r) = &mut self.reader {
            r.handle_value(v);
        }
        if let Guid::Setting { write, .. } | Guid::Restoring { write, .. } = &mut self.guid {
            write.handle_value(v);
        }
        self.settle_params(now);
        self.try_engage(now);
    }

    /// The next parameter request for the autopilot.
    pub fn poll_param_request(&mut self) -> Option<ParamRequest> {
        (!self.param_outbox.is_empty()).then(|| self.param_outbox.remove(0))
    }

    fn target(&self) -> Target {
        Target {
            system: self.system_id,
            component: self.component_id,
        }
    }

    fn start_command(&mut self, now: Duration, command: u16, params: [f32; 7]) {
        let command = CommandLong {
            target: self.target(),
            command,
            confirmation: 0,
            params,
        };
        self.pending = Some(Pending {
            command,
            next_send: Some(now),
            attempts: 0,
            delay: secs(self.settings.retry_initial),
        });
    }

    fn request_mode(&mut self, now: Duration, mode: ModeRequest) {
        if let Some(ap) = self.autopilot {
            let (p2, p3) = ap.mode_params(mode);
            self.start_command(now, cmd::DO_SET_MODE, [1.0, p2, p3, 0.0, 0.0, 0.0, 0.0]);
        }
    }

    /// A heartbeat from `system_id`/`component_id` at `now`.
    pub fn handle_heartbeat(
        &mut self,
        now: Duration,
        system_id: u32,
        component_id: u8,
        hb: &Heartbeat,
    ) {
        let Some(ap) = Autopilot::from_heartbeat(hb) else {
            return;
        };
        let Ok(sysid) = u8::try_from(system_id) else {
            return;
        };
        // Only quadrotor-like vehicles (not a GCS or another companion that claims an autopilot).
        if matches!(hb.mav_type, 6 | 18) {
            return;
        }
        match self.autopilot {
            None => {
                self.autopilot = Some(ap);
                self.system_id = sysid;
                self.component_id = component_id;
                self.events.push(VehicleEvent::Identified {
                    autopilot: ap,
                    system_id: sysid,
                    component_id,
                });
                self.set_phase(
                    now,
                    Phase::WaitEstimate,
                    format!("{ap:?} vehicle {sysid}/{component_id} found"),
                );
                self.interval_request = Some((now, 3));
                let target = Target {
                    system: sysid,
                    component: component_id,
                };
                self.reader = Some(ConfigReader::new(ap == Autopilot::ArduPilot, target, now));
            }
            Some(_) if sysid != self.system_id || component_id != self.component_id => return,
            Some(_) => {}
        }
        if self.lost {
            self.lost = false;
            self.events.push(VehicleEvent::Rediscovered);
        }
        self.last_heartbeat = Some(now);
        if self.custom_mode != Some(hb.custom_mode) {
            self.custom_mode = Some(hb.custom_mode);
            self.events.push(VehicleEvent::ModeChanged {
                name: ap.mode_name(hb.custom_mode),
            });
        }
        let was_armed = self.armed;
        self.armed = hb.armed;
        if self.landed_at_start.is_none() {
            self.landed_at_start = Some(!hb.armed);
        }
        let offboard = ap.is_mode(hb.custom_mode, ModeRequest::Offboard);
        match self.phase {
            Phase::RequestMode if offboard => {
                self.entered = true;
                self.pending = None;
                self.offboard_confirmed(now, "mode confirmed");
            }
            Phase::Arming | Phase::Takeoff | Phase::Tracking | Phase::Ending if self.entered => {
                let ending_ok =
                    self.phase == Phase::Ending && self.ending_mode_reached(hb.custom_mode);
                if ending_ok {
                    let name = ap.mode_name(hb.custom_mode);
                    self.set_phase(
                        now,
                        Phase::Done,
                        format!("end of trajectory: vehicle in {name}"),
                    );
                } else if !offboard {
                    let name = ap.mode_name(hb.custom_mode);
                    self.set_phase(
                        now,
                        Phase::Released,
                        format!(
                            "left {} for {name}; released",
                            ap.request_name(ModeRequest::Offboard)
                        ),
                    );
                } else if self.phase == Phase::Arming && self.armed {
                    self.pending = None;
                    if ap == Autopilot::ArduPilot && self.landed_at_start == Some(true) {
                        self.set_phase(now, Phase::Takeoff, "armed; taking off");
                        let alt = self.settings.takeoff_altitude as f32;
                        self.start_command(
                            now,
                            cmd::NAV_TAKEOFF,
                            [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, alt],
                        );
                    } else if self.landed_at_start == Some(true) {
                        self.set_phase(now, Phase::Takeoff, "armed; climbing to takeoff altitude");
                    } else {
                        let engaged = ap.request_name(ModeRequest::Offboard);
                        self.set_phase(
                            now,
                            Phase::Tracking,
                            format!("armed; {engaged} control engaged"),
                        );
                    }
                } else if was_armed && !self.armed && self.phase != Phase::Arming {
                    self.set_phase(now, Phase::Released, "vehicle disarmed");
                }
            }
            _ => {}
        }
    }

    fn ending_mode_reached(&self, custom_mode: u32) -> bool {
        let Some(ap) = self.autopilot else {
            return false;
        };
        match self.settings.end_action {
            EndAction::Hold => ap.is_mode(custom_mode, ModeRequest::Hold),
            EndAction::Land => ap.is_mode(custom_mode, ModeRequest::Land),
        }
    }

    /// A COMMAND_ACK from the vehicle.
    pub fn handle_ack(&mut self, now: Duration, ack: &CommandAck) {
        if ack.command == cmd::SET_MESSAGE_INTERVAL {
            // Accepted or not, asking again will not change the answer; the estimates that
            // arrive (or not) are what the supervisor acts on.
            self.interval_request = None;
            return;
        }
        let Some(p) = &mut self.pending else { return };
        if p.command.command != ack.command {
            return;
        }
        // A mode request is idempotent and confirmed by the heartbeat; any other command
        // (arming, NAV_TAKEOFF) is sent again only while unanswered.
        let mode = p.command.command == cmd::DO_SET_MODE;
        match ack.result {
            CommandResult::Accepted if self.phase.is_final() => {
                // After a failsafe or stop the Hold request is fire-and-confirm-by-ack: the
                // session is over and does not watch the mode any more.
                self.pending = None;
            }
            CommandResult::Accepted | CommandResult::InProgress if mode => {
                // Wait for the heartbeat to confirm; retry if it does not.
                p.next_send = p.next_send.map(|t| t.max(now + CONFIRM_TIMEOUT));
            }
            CommandResult::Accepted | CommandResult::InProgress => {
                // Answered: its effect (armed, takeoff altitude) ends the phase.
                p.next_send = None;
            }
            CommandResult::Denied | CommandResult::Failed if !mode => {
                let (what, first) = (p.command.command, p.attempts <= 1);
                p.next_send = None;
                if first && matches!(self.phase, Phase::Arming | Phase::Takeoff) {
                    // Refused outright. An answer to a resend, by contrast, may only say
                    // that the first (whose ACK was lost) already acts: wait for its effect.
                    self.pending = None;
                    self.set_phase(
                        now,
                        Phase::GaveUp,
                        format!("command {what} refused ({:?})", ack.result),
                    );
                }
            }
            CommandResult::TemporarilyRejected
            | CommandResult::Denied
            | CommandResult::Failed
            | CommandResult::Other(_)
            | CommandResult::Cancelled => {
                // The retry is already scheduled with backoff from the last send.
            }
            CommandResult::Unsupported => {
                let what = p.command.command;
                self.pending = None;
                if self.phase == Phase::RequestMode {
                    self.set_phase(
                        now,
                        Phase::GaveUp,
                        format!("vehicle does not support command {what}"),
                    );
                }
            }
        }
    }

    /// Estimates are flowing (`true`) or have stopped (`false`). A valid estimate from the
    /// identified vehicle is proof of life like a heartbeat (it does not end a loss: only a
    /// heartbeat rediscovers the vehicle).
    pub fn handle_estimates(&mut self, now: Duration, valid: bool) {
        // On a lossy link three 1 Hz heartbeats in a row go missing long before a 50 Hz
        // estimate stream stalls for the stale timeout; the vehicle is not silent then.
        if valid && !self.lost && self.last_heartbeat.is_some_and(|t| t < now) {
            self.last_heartbeat = Some(now);
        }
        if !valid {
            return;
        }
        self.estimates_valid = true;
        if self.phase == Phase::WaitEstimate && self.autopilot == Some(Autopilot::Px4) {
            self.set_phase(
                now,
                Phase::Prestream,
                "estimates valid; streaming hold setpoints",
            );
        }
        self.try_engage(now);
    }

    /// The pilot reports that the takeoff altitude was reached.
    pub fn takeoff_complete(&mut self, now: Duration) {
        if self.phase == Phase::Takeoff {
            self.pending = None;
            self.set_phase(now, Phase::Tracking, "takeoff altitude reached; tracking");
        }
    }

    /// The pilot reports that the trajectory ended.
    pub fn trajectory_done(&mut self, now: Duration) {
        if self.phase == Phase::Tracking && !self.tracking_done {
            self.tracking_done = true;
            let mode = match self.settings.end_action {
                EndAction::Hold => ModeRequest::Hold,
                EndAction::Land => ModeRequest::Land,
            };
            self.set_phase(
                now,
                Phase::Ending,
                format!("end of trajectory; requesting {}", self.request_name(mode)),
            );
            self.request_mode(now, mode);
        }
    }

    /// The supervisor tripped: stop streaming and command Hold (only if fxtrack was
    /// commanding the vehicle).
    pub fn failsafe(&mut self, now: Duration, reason: &str) {
        if self.phase.is_final() {
            return;
        }
        let commanding = self.phase.streams() || self.phase == Phase::Takeoff;
        self.set_phase(now, Phase::Failsafe, format!("failsafe: {reason}"));
        if commanding && self.entered {
            self.request_mode(now, ModeRequest::Hold);
        }
    }

    /// Ctrl-C or another orderly stop: stop streaming; command Hold if in control.
    pub fn shutdown(&mut self, now: Duration) {
        if self.phase.is_final() {
            return;
        }
        let in_control = self.entered && (self.phase.streams() || self.phase == Phase::Takeoff);
        self.set_phase(now, Phase::Done, "stopped by the operator");
        if in_control {
            self.request_mode(now, ModeRequest::Hold);
        }
    }

    /// Advances timers: mode-request retries, the prestream, vehicle loss.
    pub fn handle_timeout(&mut self, now: Duration) {
        if let Some((due, left)) = self.interval_request
            && now >= due
        {
            // LOCAL_POSITION_NED (32) at the configured rate; resent twice if unanswered.
            let interval_us = 1e6 / self.settings.estimate_rate.max(1.0);
            self.outbox.push(CommandLong {
                target: self.target(),
                command: cmd::SET_MESSAGE_INTERVAL,
                confirmation: (3 - left.min(3)) as u8,
                params: [32.0, interval_us as f32, 0.0, 0.0, 0.0, 0.0, 0.0],
            });
            self.interval_request = (left > 1).then(|| (now + Duration::from_secs(2), left - 1));
        }
        if let Some(last) = self.last_heartbeat
            && !self.lost
            && now.saturating_sub(last) > VEHICLE_TIMEOUT
        {
            self.lost = true;
            self.events.push(VehicleEvent::Lost);
            if !self.phase.is_final()
                && self.phase != Phase::WaitVehicle
                && self.phase != Phase::WaitEstimate
                && self.phase != Phase::Prestream
            {
                self.set_phase(now, Phase::Failsafe, "vehicle heartbeat lost");
            }
        }
        self.settle_params(now);
        self.try_engage(now);
        let mut gave_up = None;
        if let Some(p) = &mut self.pending
            && p.next_send.is_some_and(|t| now >= t)
        {
            if p.attempts >= self.settings.retry_attempts {
                gave_up = Some(p.command.command);
            } else {
                let mut c = p.command;
                c.confirmation = p.attempts.min(255) as u8;
                self.outbox.push(c);
                p.attempts += 1;
                p.next_send = Some(now + p.delay);
                p.delay = (p.delay * 2).min(secs(self.settings.retry_max));
            }
        }
        if let Some(command) = gave_up {
            self.pending = None;
            if self.phase == Phase::RequestMode || self.phase == Phase::Arming {
                self.set_phase(
                    now,
                    Phase::GaveUp,
                    format!(
                        "command {command} unconfirmed after {} attempts",
                        self.settings.retry_attempts
                    ),
                );
            }
        }
    }

    /// The next deadline the machine needs `handle_timeout` at.
    pub fn poll_timeout(&self) -> Option<Duration> {
        let mut t: Option<Duration> = self.pending.and_then(|p| p.next_send);
        let params = [
            self.reader.as_ref().and_then(ConfigReader::poll_timeout),
            match &self.guid {
                Guid::Setting { write, .. } | Guid::Restoring { write, .. } => write.poll_timeout(),
                _ => None,
            },
        ];
        for due in params.into_iter().flatten() {
            t = Some(t.map_or(due, |x| x.min(due)));
        }
        if let Some((due, _)) = self.interval_request {
            t = Some(t.map_or(due, |x| x.min(due)));
        }
        // The prestream's end only matters once the configuration is in (until then the
        // reader's own deadline wakes the machine; reporting a passed deadline would spin).
        if self.phase == Phase::Prestream && self.configured() {
            let due = self.phase_since + secs(self.settings.prestream);
            t = Some(t.map_or(due, |x| x.min(due)));
        }
        if let (Some(last), false) = (self.last_heartbeat, self.lost) {
            let due = last + VEHICLE_TIMEOUT + Duration::from_millis(1);
            t = Some(t.map_or(due, |x| x.min(due)));
        }
        t
    }

    /// The next command to send.
    pub fn poll_command(&mut self) -> Option<CommandLong> {
        if self.outbox.is_empty() {
            None
        } else {
            Some(self.outbox.remove(0))
        }
    }

    /// Whether a command (or the restore of the autopilot's configuration) is still being
    /// sent or retried.
    pub fn has_pending_command(&self) -> bool {
        let resending = self.pending.is_some_and(|p| p.next_send.is_some());
        resending
            || !self.outbox.is_empty()
            || !self.param_outbox.is_empty()
            || matches!(self.guid, Guid::Restoring { .. })
    }

    /// The next event for the pilot.
    pub fn poll_event(&mut self) -> Option<VehicleEvent> {
        if self.events.is_empty() {
            None
        } else {
            Some(self.events.remove(0))
        }
    }
}

fn secs(s: f64) -> Duration {
    Duration::from_secs_f64(s.clamp(0.0, 1e6))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::messages::ParamId;

    fn hb(autopilot: AutopilotKind, custom_mode: u32, armed: bool) -> Heartbeat {
        Heartbeat {
            autopilot,
            mav_type: 2,
            custom_mode,
            armed,
            base_mode: if armed { 129 } else { 1 },
            system_status: 4,
        }
    }

    const HOLD: u32 = 0x0304_0000;
    const OFFBOARD: u32 = 0x0006_0000;
    const POSCTL: u32 = 0x0003_0000;

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    /// The commands sent, without the estimate-rate requests (tested on their own).
    fn drain(m: &mut VehicleMachine) -> Vec<CommandLong> {
        std::iter::from_fn(|| m.poll_command())
            .filter(|c| c.command != cmd::SET_MESSAGE_INTERVAL)
            .collect()
    }

    fn param(id: &str, value: f32, ty: ParamType) -> ParamValue {
        ParamValue {
            id: ParamId::new(id).expect("id"),
            value,
            ty,
            count: 1000,
            index: 0,
        }
    }

    /// The parameter requests sent: (id, PARAM_SET value if a set).
    fn params_sent(m: &mut VehicleMachine) -> Vec<(String, Option<f32>)> {
        std::iter::from_fn(|| m.poll_param_request())
            .map(|q| match q {
                ParamRequest::ReadById { target, id } => {
                    assert_eq!((target.system, target.component), (1, 1));
                    (id.as_str().expect("id").to_owned(), None)
                }
                ParamRequest::Set { id, value, .. } => {
                    (id.as_str().expect("id").to_owned(), Some(value))
                }
                other => panic!("{other:?}"),
            })
            .collect()
    }

    /// Answers a PX4's configuration requests (MPC_TILTMAX_AIR 35 deg).
    fn answer_px4(m: &mut VehicleMachine, t: u64) {
        m.handle_timeout(ms(t));
        for (id, _) in params_sent(m) {
            let v = match id.as_str() {
                "MPC_TILTMAX_AIR" => 35.0,
                "COM_OF_LOSS_T" => 1.0,
                _ => 3.0,
            };
            m.handle_param_value(ms(t), &param(&id, v, ParamType::Real32));
        }
    }

    /// Answers an ArduPilot's configuration requests with `GUID_OPTIONS = guid`.
    fn answer_ardupilot(m: &mut VehicleMachine, t: u64, guid: f32) {
        m.handle_timeout(ms(t));
        for (id, _) in params_sent(m) {
            let (v, ty) = match id.as_str() {
                "GUID_OPTIONS" => (guid, ParamType::Int32),
                "ANGLE_MAX" => (3000.0, ParamType::Int16),
                _ => (5.0, ParamType::Real32),
            };
            m.handle_param_value(ms(t), &param(&id, v, ty));
        }
    }

    /// A PX4 vehicle in Hold, estimates valid, up to the first OFFBOARD request.
    fn px4_to_request() -> VehicleMachine {
        let mut m = VehicleMachine::new(crate::params::Settings::flight().flight);
        m.handle_heartbeat(ms(0), 1, 1, &hb(AutopilotKind::Px4, HOLD, true));
        assert_eq!(m.phase(), Phase::WaitEstimate);
        answer_px4(&mut m, 0);
        assert!(m.autopilot_config().is_some());
        m.handle_estimates(ms(100), true);
        assert_eq!(m.phase(), Phase::Prestream);
        m.handle_timeout(ms(1000));
        assert_eq!(m.phase(), Phase::Prestream, "prestream lasts 1.2 s");
        assert!(drain(&mut m).is_empty());
        m.handle_timeout(ms(1300));
        assert_eq!(m.phase(), Phase::RequestMode);
        let sent = drain(&mut m);
        assert_eq!(sent.len(), 1);
        assert_eq!(sent[0].command, cmd::DO_SET_MODE);
        assert_eq!(sent[0].params[..3], [1.0, 6.0, 0.0]);
        m
    }

    #[test]
    fn px4_engagement_retries_with_backoff_until_confirmed() {
        let mut m = px4_to_request();
        // Rejected: retried after 0.5 s, then 1 s, with the confirmation counter rising.
        m.handle_ack(
            ms(1310),
            &CommandAck {
                command: cmd::DO_SET_MODE,
                result: CommandResult::TemporarilyRejected,
            },
        );
        m.handle_timeout(ms(1700));
        assert!(drain(&mut m).is_empty());
        m.handle_timeout(ms(1810));
        let retry = drain(&mut m);
        assert_eq!(retry.len(), 1);
        assert_eq!(retry[0].confirmation, 1);
        m.handle_ack(
            ms(1820),
            &CommandAck {
                command: cmd::DO_SET_MODE,
                result: CommandResult::Accepted,
            },
        );
        // The ACK alone does not engage.
        assert_eq!(m.phase(), Phase::RequestMode);
        m.handle_heartbeat(ms(1900), 1, 1, &hb(AutopilotKind::Px4, OFFBOARD, true));
        assert_eq!(m.phase(), Phase::Tracking);
        assert!(m.phase().in_control());
    }

    #[test]
    fn leaving_offboard_releases_for_good() {
        let mut m = px4_to_request();
        m.handle_heartbeat(ms(1400), 1, 1, &hb(AutopilotKind::Px4, OFFBOARD, true));
        assert_eq!(m.phase(), Phase::Tracking);
        m.handle_heartbeat(ms(5000), 1, 1, &hb(AutopilotKind::Px4, POSCTL, true));
        assert_eq!(m.phase(), Phase::Released);
        assert!(!m.phase().streams());
        // Nothing is ever requested again, whatever happens next.
        for t in (5000..20000).step_by(100) {
            m.handle_timeout(ms(t));
            m.handle_heartbeat(ms(t), 1, 1, &hb(AutopilotKind::Px4, HOLD, true));
            m.handle_estimates(ms(t), true);
        }
        assert!(drain(&mut m).is_empty());
        assert_eq!(m.phase(), Phase::Released);
    }

    #[test]
    fn heartbeat_before_the_switch_does_not_release() {
        let mut m = px4_to_request();
        // Still in Hold right after the request: that is not "leaving offboard".
        m.handle_heartbeat(ms(1350), 1, 1, &hb(AutopilotKind::Px4, HOLD, true));
        assert_eq!(m.phase(), Phase::RequestMode);
    }

    #[test]
    fn gives_up_after_the_configured_attempts() {
        let mut m = px4_to_request();
        for t in (1300..60_000).step_by(50) {
            m.handle_heartbeat(ms(t), 1, 1, &hb(AutopilotKind::Px4, HOLD, true));
            m.handle_timeout(ms(t));
        }
        assert_eq!(m.phase(), Phase::GaveUp);
    }

    #[test]
    fn ardupilot_guided_arm_takeoff_track_end() {
        let settings = FlightSettings {
            arm: true,
            ..crate::params::Settings::flight().flight
        };
        let mut m = VehicleMachine::new(settings);
        m.handle_heartbeat(ms(0), 1, 1, &hb(AutopilotKind::ArduPilot, 5, false));
        answer_ardupilot(&mut m, 0, 48.0);
        m.handle_estimates(ms(10), true);
        // No prestream: GUIDED is requested at once, and nothing streams before tracking.
        assert_eq!(m.phase(), Phase::RequestMode);
        assert!(!m.streams());
        m.handle_timeout(ms(10));
        let req = drain(&mut m);
        assert_eq!(req[0].params[..2], [1.0, 4.0]);
        m.handle_heartbeat(ms(400), 1, 1, &hb(AutopilotKind::ArduPilot, 4, false));
        assert_eq!(m.phase(), Phase::Arming);
        assert!(!m.streams(), "setpoints are dropped while disarmed");
        m.handle_timeout(ms(400));
        let arm = drain(&mut m);
        assert_eq!(arm[0].command, cmd::COMPONENT_ARM_DISARM);
        m.handle_heartbeat(ms(1600), 1, 1, &hb(AutopilotKind::ArduPilot, 4, true));
        assert_eq!(m.phase(), Phase::Takeoff);
        assert!(!m.streams(), "no setpoints during NAV_TAKEOFF");
        m.handle_timeout(ms(1600));
        let takeoff = drain(&mut m);
        assert_eq!(takeoff[0].command, cmd::NAV_TAKEOFF);
        assert_eq!(takeoff[0].params[6], 2.5);
        m.takeoff_complete(ms(5000));
        assert!(m.streams());
        m.handle_heartbeat(ms(24_900), 1, 1, &hb(AutopilotKind::ArduPilot, 4, true));
        assert_eq!(m.phase(), Phase::Tracking);
        m.trajectory_done(ms(25_000));
        assert_eq!(m.phase(), Phase::Ending);
        m.handle_timeout(ms(25_000));
        assert_eq!(drain(&mut m)[0].params[..2], [1.0, 5.0], "LOITER");
        m.handle_heartbeat(ms(25_500), 1, 1, &hb(AutopilotKind::ArduPilot, 5, true));
        assert_eq!(m.phase(), Phase::Done);
    }

    /// An ArduPilot landed in LOITER, configuration read with `GUID_OPTIONS = 48`, armed and
    /// climbing: `(machine, time of the NAV_TAKEOFF)`.
    fn ardupilot_climbing() -> (VehicleMachine, u64) {
        let settings = FlightSettings {
            arm: true,
            ..crate::params::Settings::flight().flight
        };
        let mut m = VehicleMachine::new(settings);
        m.handle_heartbeat(ms(0), 1, 1, &hb(AutopilotKind::ArduPilot, 5, false));
        answer_ardupilot(&mut m, 0, 48.0);
        m.handle_estimates(ms(10), true);
        m.handle_timeout(ms(10));
        m.handle_heartbeat(ms(100), 1, 1, &hb(AutopilotKind::ArduPilot, 4, false));
        m.handle_timeout(ms(100));
        m.handle_heartbeat(ms(200), 1, 1, &hb(AutopilotKind::ArduPilot, 4, true));
        assert_eq!(m.phase(), Phase::Takeoff);
        drain(&mut m);
        m.handle_timeout(ms(200));
        let sent = drain(&mut m);
        assert_eq!(sent.len(), 1);
        assert_eq!(sent[0].command, cmd::NAV_TAKEOFF);
        (m, 200)
    }

    fn ack(command: u16, result: CommandResult) -> CommandAck {
        CommandAck { command, result }
    }

    #[test]
    fn nav_takeoff_is_sent_once_when_accepted() {
        let (mut m, t0) = ardupilot_climbing();
        m.handle_ack(ms(t0 + 30), &ack(cmd::NAV_TAKEOFF, CommandResult::Accepted));
        // A 10 s climb with heartbeats: never sent again.
        for t in (t0..t0 + 10_000).step_by(100) {
            m.handle_heartbeat(ms(t), 1, 1, &hb(AutopilotKind::ArduPilot, 4, true));
            m.handle_timeout(ms(t));
        }
        assert!(drain(&mut m).is_empty(), "NAV_TAKEOFF repeated");
        assert_eq!(m.phase(), Phase::Takeoff);
        assert!(!m.has_pending_command(), "nothing left to send");
        m.takeoff_complete(ms(t0 + 10_000));
        assert_eq!(m.phase(), Phase::Tracking);
    }

    #[test]
    fn nav_takeoff_is_resent_only_without_an_answer_and_waits_while_in_progress() {
        // No ACK: resent with backoff until one arrives.
        let (mut m, t0) = ardupilot_climbing();
        m.handle_timeout(ms(t0 + 600));
        assert_eq!(drain(&mut m).len(), 1, "resent after 0.5 s of silence");
        // IN_PROGRESS: waits, however long.
        m.handle_ack(
            ms(t0 + 700),
            &ack(cmd::NAV_TAKEOFF, CommandResult::InProgress),
        );
        for t in (t0 + 700..t0 + 8000).step_by(100) {
            m.handle_heartbeat(ms(t), 1, 1, &hb(AutopilotKind::ArduPilot, 4, true));
            m.handle_timeout(ms(t));
        }
        assert!(drain(&mut m).is_empty());
        // The FAILED answer to the resend (the first one acts: ArduPilot is climbing) stops
        // it without giving up.
        let (mut m, t0) = ardupilot_climbing();
        m.handle_timeout(ms(t0 + 600));
        assert_eq!(drain(&mut m).len(), 1);
        m.handle_ack(ms(t0 + 650), &ack(cmd::NAV_TAKEOFF, CommandResult::Failed));
        for t in (t0 + 650..t0 + 8000).step_by(100) {
            m.handle_heartbeat(ms(t), 1, 1, &hb(AutopilotKind::ArduPilot, 4, true));
            m.handle_timeout(ms(t));
        }
        assert!(drain(&mut m).is_empty());
        assert_eq!(m.phase(), Phase::Takeoff);
        // A first answer DENIED is final: given up, not resent.
        let (mut m, t0) = ardupilot_climbing();
        m.handle_ack(ms(t0 + 30), &ack(cmd::NAV_TAKEOFF, CommandResult::Denied));
        assert_eq!(m.phase(), Phase::GaveUp);
        m.handle_timeout(ms(t0 + 5000));
        assert!(drain(&mut m).is_empty());
        // TEMPORARILY_REJECTED is retried.
        let (mut m, t0) = ardupilot_climbing();
        m.handle_ack(
            ms(t0 + 30),
            &ack(cmd::NAV_TAKEOFF, CommandResult::TemporarilyRejected),
        );
        m.handle_timeout(ms(t0 + 600));
        assert_eq!(drain(&mut m).len(), 1);
    }

    #[test]
    fn ardupilot_already_in_guided_is_engaged_directly_without_a_prestream() {
        let mut m = VehicleMachine::new(crate::params::Settings::flight().flight);
        // Hovering in GUIDED (a hand-over): estimates first, configuration after.
        m.handle_heartbeat(ms(0), 1, 1, &hb(AutopilotKind::ArduPilot, 4, true));
        m.handle_estimates(ms(20), true);
        assert_eq!(
            m.phase(),
            Phase::WaitEstimate,
            "not before the configuration"
        );
        assert!(!m.streams());
        answer_ardupilot(&mut m, 300, 48.0);
        assert_eq!(m.phase(), Phase::Tracking, "engaged directly");
        assert!(m.streams());
        m.handle_timeout(ms(300));
        assert!(drain(&mut m).is_empty(), "no DO_SET_MODE needed");
        let phases: Vec<Phase> = std::iter::from_fn(|| m.poll_event())
            .filter_map(|e| match e {
                VehicleEvent::PhaseChanged { to, .. } => Some(to),
                _ => None,
            })
            .collect();
        assert!(!phases.contains(&Phase::Prestream), "{phases:?}");
        // And leaving GUIDED still releases.
        m.handle_heartbeat(ms(2000), 1, 1, &hb(AutopilotKind::ArduPilot, 5, true));
        assert_eq!(m.phase(), Phase::Released);
    }

    #[test]
    fn px4_streams_before_the_switch_and_waits_for_its_configuration() {
        let mut m = VehicleMachine::new(crate::params::Settings::flight().flight);
        m.handle_heartbeat(ms(0), 1, 1, &hb(AutopilotKind::Px4, HOLD, true));
        m.handle_estimates(ms(20), true);
        assert_eq!(m.phase(), Phase::Prestream);
        assert!(m.streams(), "PX4 needs setpoints before OFFBOARD");
        // The configuration is not answered: requested four times, then given up on, and
        // OFFBOARD is requested after that (2 s), not at the end of the prestream (1.2 s).
        let mut reads = 0;
        for t in (0..=2000).step_by(20) {
            m.handle_timeout(ms(t));
            reads += params_sent(&mut m)
                .iter()
                .filter(|(id, _)| id == "MPC_TILTMAX_AIR")
                .count();
            if t < 2000 {
                assert_eq!(m.phase(), Phase::Prestream, "at {t}");
            }
        }
        assert_eq!(reads, 4);
        assert_eq!(m.phase(), Phase::RequestMode);
        let config = m.autopilot_config().expect("given up on");
        assert_eq!(config.missing.len(), 6);
        assert_eq!(config.tilt_max_rad, None);
    }

    #[test]
    fn ardupilot_guid_options_without_48_is_refused_with_the_fix_named() {
        let mut m = VehicleMachine::new(crate::params::Settings::flight().flight);
        m.handle_heartbeat(ms(0), 1, 1, &hb(AutopilotKind::ArduPilot, 5, true));
        m.handle_estimates(ms(20), true);
        answer_ardupilot(&mut m, 100, 0.0);
        assert_eq!(m.phase(), Phase::GaveUp);
        let events: Vec<_> = std::iter::from_fn(|| m.poll_event()).collect();
        let refusal = events
            .iter()
            .find_map(|e| match e {
                VehicleEvent::PhaseChanged {
                    to: Phase::GaveUp,
                    reason,
                    ..
                } => Some(reason.clone()),
                _ => None,
            })
            .expect("refused");
        assert!(format!("fxtrack: {refusal}").len() <= 50, "{refusal}");
        assert!(refusal.contains("GUID_OPTIONS=48"), "{refusal}");
        assert!(
            events
                .iter()
                .any(|e| matches!(e, VehicleEvent::Notice { warning: true, text }
                if text.contains("GUID_OPTIONS=48") && text.contains("--configure-autopilot"))),
            "{events:?}"
        );
        m.handle_timeout(ms(5000));
        assert!(drain(&mut m).is_empty(), "no mode request");
        assert!(params_sent(&mut m).is_empty(), "nothing set");
    }

    /// An ArduPilot with `GUID_OPTIONS = 2` and `configure_autopilot`, set to 50 and
    /// tracking.
    fn ardupilot_configured() -> VehicleMachine {
        let settings = FlightSettings {
            configure_autopilot: true,
            ..crate::params::Settings::flight().flight
        };
        let mut m = VehicleMachine::new(settings);
        m.handle_heartbeat(ms(0), 1, 1, &hb(AutopilotKind::ArduPilot, 5, true));
        m.handle_estimates(ms(20), true);
        answer_ardupilot(&mut m, 100, 2.0);
        assert_eq!(
            params_sent(&mut m),
            [("GUID_OPTIONS".to_string(), Some(50.0))]
        );
        assert_eq!(m.phase(), Phase::WaitEstimate, "not before it is confirmed");
        // Echoed: confirmed, GUIDED requested.
        m.handle_param_value(ms(150), &param("GUID_OPTIONS", 50.0, ParamType::Int32));
        assert_eq!(m.phase(), Phase::RequestMode);
        m.handle_heartbeat(ms(400), 1, 1, &hb(AutopilotKind::ArduPilot, 4, true));
        assert_eq!(m.phase(), Phase::Tracking);
        m
    }

    /// The PARAM_SETs of `GUID_OPTIONS` sent until the restore is confirmed at `t`.
    fn restored_at(m: &mut VehicleMachine, t: u64) -> Vec<(String, Option<f32>)> {
        m.handle_timeout(ms(t));
        let sent = params_sent(m);
        assert!(
            m.has_pending_command(),
            "the service lingers for the restore"
        );
        m.handle_param_value(ms(t + 50), &param("GUID_OPTIONS", 2.0, ParamType::Int32));
        m.handle_timeout(ms(t + 5000));
        assert!(params_sent(m).is_empty(), "confirmed: not sent again");
        sent
    }

    #[test]
    fn guid_options_set_for_the_flight_are_restored_however_it_ends() {
        let restore = vec![("GUID_OPTIONS".to_string(), Some(2.0))];
        // End of the flight (Hold confirmed).
        let mut m = ardupilot_configured();
        m.trajectory_done(ms(1000));
        m.handle_heartbeat(ms(1200), 1, 1, &hb(AutopilotKind::ArduPilot, 5, true));
        assert_eq!(m.phase(), Phase::Done);
        assert_eq!(restored_at(&mut m, 1200), restore);
        let notices: Vec<String> = std::iter::from_fn(|| m.poll_event())
            .filter_map(|e| match e {
                VehicleEvent::Notice { text, .. } => Some(text),
                _ => None,
            })
            .collect();
        assert!(
            notices.iter().any(|n| n == "GUID_OPTIONS restored to 2"),
            "{notices:?}"
        );
        // Failsafe.
        let mut m = ardupilot_configured();
        m.failsafe(ms(1000), "estimates stale");
        assert_eq!(restored_at(&mut m, 1000), restore);
        // Ctrl-C.
        let mut m = ardupilot_configured();
        m.shutdown(ms(1000));
        assert_eq!(restored_at(&mut m, 1000), restore);
        // Taken over by the pilot.
        let mut m = ardupilot_configured();
        m.handle_heartbeat(ms(1000), 1, 1, &hb(AutopilotKind::ArduPilot, 2, true));
        assert_eq!(m.phase(), Phase::Released);
        assert_eq!(restored_at(&mut m, 1000), restore);
        // A restore that is never echoed is given up on after three attempts, loudly.
        let mut m = ardupilot_configured();
        m.shutdown(ms(1000));
        m.handle_ack(ms(1010), &ack(cmd::DO_SET_MODE, CommandResult::Accepted));
        let mut sets = 0;
        for t in (1000..8000).step_by(100) {
            m.handle_timeout(ms(t));
            drain(&mut m);
            sets += params_sent(&mut m).len();
        }
        assert_eq!(sets, 3);
        assert!(!m.has_pending_command());
        assert!(std::iter::from_fn(|| m.poll_event()).any(|e| matches!(e,
            VehicleEvent::Notice { warning: true, text } if text.contains("NOT restored"))));
    }

    #[test]
    fn requests_the_estimate_rate_until_acknowledged() {
        let mut m = VehicleMachine::new(crate::params::Settings::flight().flight);
        m.handle_heartbeat(ms(0), 1, 1, &hb(AutopilotKind::Px4, HOLD, true));
        m.handle_timeout(ms(0));
        let sent: Vec<_> = std::iter::from_fn(|| m.poll_command()).collect();
        assert_eq!(sent.len(), 1);
        assert_eq!(sent[0].command, cmd::SET_MESSAGE_INTERVAL);
        assert_eq!(
            sent[0].params[..2],
            [32.0, 20_000.0],
            "LOCAL_POSITION_NED at 50 Hz"
        );
        m.handle_timeout(ms(2000));
        assert_eq!(
            std::iter::from_fn(|| m.poll_command()).count(),
            1,
            "resent without an ACK"
        );
        m.handle_ack(
            ms(2100),
            &CommandAck {
                command: cmd::SET_MESSAGE_INTERVAL,
                result: CommandResult::Accepted,
            },
        );
        m.handle_heartbeat(ms(3000), 1, 1, &hb(AutopilotKind::Px4, HOLD, true));
        m.handle_timeout(ms(4000));
        m.handle_timeout(ms(9000));
        assert!(
            std::iter::from_fn(|| m.poll_command()).all(|c| c.command != cmd::SET_MESSAGE_INTERVAL)
        );
    }

    #[test]
    fn failsafe_commands_hold_and_stops_streaming() {
        let mut m = px4_to_request();
        m.handle_heartbeat(ms(1400), 1, 1, &hb(AutopilotKind::Px4, OFFBOARD, true));
        m.failsafe(ms(3000), "estimates stale");
        assert_eq!(m.phase(), Phase::Failsafe);
        assert!(!m.phase().streams());
        m.handle_timeout(ms(3000));
        let sent = drain(&mut m);
        assert_eq!(sent[0].params[..3], [1.0, 4.0, 3.0], "AUTO.LOITER");
    }

    #[test]
    fn other_systems_and_non_autopilots_are_ignored() {
        let mut m = VehicleMachine::new(crate::params::Settings::flight().flight);
        let gcs = Heartbeat {
            autopilot: AutopilotKind::Invalid,
            mav_type: 6,
            custom_mode: 0,
            armed: false,
            base_mode: 0,
            system_status: 0,
        };
        m.handle_heartbeat(ms(0), 255, 190, &gcs);
        assert_eq!(m.phase(), Phase::WaitVehicle);
        m.handle_heartbeat(ms(0), 1, 1, &hb(AutopilotKind::Px4, HOLD, true));
        m.handle_heartbeat(ms(10), 2, 1, &hb(AutopilotKind::Px4, POSCTL, true));
        assert_eq!(m.vehicle_ids(), (1, 1));
        assert_eq!(m.mode_name().as_deref(), Some("HOLD"));
    }

    #[test]
    fn valid_estimates_are_proof_of_life_between_lost_heartbeats() {
        let mut m = px4_to_request();
        m.handle_heartbeat(ms(1400), 1, 1, &hb(AutopilotKind::Px4, OFFBOARD, true));
        // Five seconds of lost heartbeats while the estimates keep arriving.
        for t in (1400..6400).step_by(20) {
            m.handle_estimates(ms(t), true);
            m.handle_timeout(ms(t));
        }
        assert_eq!(m.phase(), Phase::Tracking);
        // Invalid estimates are no proof of life; total silence is a loss.
        m.handle_estimates(ms(8000), false);
        m.handle_timeout(ms(6380 + 3001));
        assert_eq!(m.phase(), Phase::Failsafe);
    }

    #[test]
    fn vehicle_loss_and_rediscovery_never_re_engage() {
        let mut m = px4_to_request();
        m.handle_heartbeat(ms(1400), 1, 1, &hb(AutopilotKind::Px4, OFFBOARD, true));
        m.handle_timeout(ms(5000));
        assert_eq!(m.phase(), Phase::Failsafe);
        let events: Vec<_> = std::iter::from_fn(|| m.poll_event()).collect();
        assert!(events.contains(&VehicleEvent::Lost));
        m.handle_heartbeat(ms(7000), 1, 1, &hb(AutopilotKind::Px4, HOLD, true));
        let events: Vec<_> = std::iter::from_fn(|| m.poll_event()).collect();
        assert!(events.contains(&VehicleEvent::Rediscovered));
        assert_eq!(m.phase(), Phase::Failsafe);
    }
}
