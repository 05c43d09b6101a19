//! The sans-IO flight session (quinn-proto style): ties the vehicle state machine, the
//! supervisor, the controller and the trajectory together. `handle_*` take inbound events
//! with the time, `poll_*` hand out what to send, when to be woken, log records and events.
//! No socket, no clock: the tokio service moves bytes and ticks.
//!
//! The control loop is driven by estimate arrivals: each accepted estimate produces at
//! most one setpoint, stamped with the estimate's vehicle time. Only the newest setpoint
//! is ever waiting to be sent (a stale one is replaced, never queued), and setpoints stop
//! the moment the phase no longer streams (release, failsafe, end).
//!
//! # Layout
//!
//! The session ([`Pilot`]) sequences its parts, each a plain value with its own tests:
//!
//! - [`clock`]: the flight clock (caller time plus a lead paced by accepted vehicle stamps).
//! - [`feasible`]: what the reference asks of the vehicle, and the start (blend time,
//!   playback speed) that keeps it within the vehicle's limits.
//! - [`plan`]: the flight plan (hold, takeoff climb, blended trajectory, milestones).
//! - [`telemetry`]: heartbeat and telemetry timers on their grid, STATUSTEXT ids.
//! - [`outbox`]: the newest-setpoint slot, the immediate messages, the bounded queue, the
//!   telemetry slots and the per-link budgets that pace everything but setpoints.
//! - [`estimates`]: which estimate stream (LOCAL_POSITION_NED or ODOMETRY) flies the
//!   vehicle; one per flight.
//! - [`params`]: which parameter requests reach the parameter server.
//! - [`policy`]: who a received frame speaks for (vehicle peer lock, first contact, the
//!   identified vehicle's ids) and which ground station is answered.
//!
//! Events are settled ([`Pilot`]'s `after_event`: a supervisor trip becomes the failsafe,
//! vehicle events are acted on, commands queued) once per inbound event, at the flight time
//! the event happened; an accepted estimate settles once more before its control step only
//! when it changed the phase (the first valid estimate ends WaitEstimate), since that starts
//! the stale monitoring a controller error in the same step relies on.

pub mod clock;
pub mod estimates;
pub mod feasible;
pub mod outbox;
pub mod params;
pub mod plan;
pub mod policy;
pub mod telemetry;

use std::collections::VecDeque;
use std::time::Duration;

use crate::control::autopilot::{AutopilotLimits, LimitClamp, apply_autopilot_limits};
use crate::control::config::{ControllerConfig, Scheme};
use crate::control::types::{Engagement, StateEstimate, StepInput};
use crate::control::{Controller, ControllerError};
use crate::flight_settings::DivergenceAction;
use crate::flightlog::record::LogRecord;
use crate::link::messages::{
    AccelSetpoint, AutopilotKind, Estimate, Inbound, LinkId, Outbound, ParamRequest, Received,
    Severity, Target, Timesync, Transmit,
};
use crate::params::server::SetOutcome;
use crate::params::{PARAMS, Settings};
use crate::supervisor::{Supervisor, SupervisorCounts, Trip, Verdict};
use crate::trajectory::Trajectory;
use crate::vehicle::{Autopilot, AutopilotConfig, Phase, VehicleEvent, VehicleMachine};

use clock::FlightClock;
use estimates::{EstimateChoice, EstimateSelector};
pub use outbox::LinkBudget;
use outbox::Outbox;
use params::{ParamRouting, Refusal};
pub(crate) use plan::blended;
use plan::{FlightPlan, Milestone};
use policy::Source;
pub use policy::{Admission, Arrival};
use telemetry::Telemetry;

/// Everything a flight session needs.
#[derive(Debug, Clone)]
pub struct PilotConfig {
    /// Controller and flight settings (the parameter values at start).
    pub settings: Settings,
    /// The trajectory, relative to where tracking starts.
    pub trajectory: Trajectory,
    /// How long to track, s (`None`: the trajectory's own length; forever if it has none).
    pub duration: Option<f64>,
    /// fxtrack's own component id (191 = MAV_COMP_ID_ONBOARD_COMPUTER).
    pub component_id: u8,
    /// fxtrack's system id; 0 = use the vehicle's once it is identified.
    pub system_id: u8,
    /// State-changing messages (PARAM_SET, COMMAND_LONG) must carry a valid MAVLink 2
    /// signature; unsigned ones are dropped and counted.
    pub require_signed: bool,
    /// Table indices of the parameters the user set in the parameter file or with `--set`:
    /// the autopilot's defaults ([`crate::params::profile`]) leave them as set.
    pub chosen: Vec<usize>,
}

/// What the service must act on.
#[derive(Debug, Clone, PartialEq)]
pub enum PilotEvent {
    /// The vehicle was identified from the frame just handled: lock the vehicle link onto
    /// its source address.
    LockVehicle {
        /// Autopilot family.
        autopilot: Autopilot,
        /// Vehicle system id.
        system_id: u8,
        /// Vehicle autopilot component id.
        component_id: u8,
    },
    /// The phase changed.
    Phase {
        /// Previous phase.
        from: Phase,
        /// New phase.
        to: Phase,
        /// Why.
        reason: String,
    },
    /// The vehicle's mode changed.
    Mode(String),
    /// The vehicle went silent.
    VehicleLost,
    /// The vehicle is back (possibly restarted); not re-engaged.
    VehicleRediscovered,
    /// A line for the log and the console: the autopilot's configuration, limits fitted to
    /// it, a reference start fitted to them, a divergence fallback (the pilot sends a short
    /// STATUSTEXT of its own where a ground station should hear it too).
    Notice {
        /// How serious.
        severity: Severity,
        /// The text.
        text: String,
    },
    /// The estimate source of the flight was chosen (the other one is ignored from now on).
    EstimateSource {
        /// The MAVLink message name.
        source: &'static str,
        /// Why.
        reason: &'static str,
    },
    /// The autopilot's configuration was read at connect.
    AutopilotConfig(AutopilotConfig),
    /// A parameter was changed over MAVLink and applied: persist it.
    ParamChanged {
        /// Table index.
        index: usize,
        /// New value in the parameter's unit.
        value: f64,
        /// Parameter id.
        id: &'static str,
    },
}

/// Counters of a session.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct PilotCounts {
    /// Setpoints handed to the service.
    pub setpoints: u64,
    /// Setpoints replaced before the service took them (never sent).
    pub setpoints_superseded: u64,
    /// Estimates from other systems or peers, ignored.
    pub foreign_estimates: u64,
    /// Controller errors.
    pub controller_errors: u64,
    /// Messages dropped because the outbound queue was full.
    pub queue_overflow: u64,
    /// Parameter changes applied.
    pub param_changes: u64,
    /// State-changing messages dropped for lacking a valid signature.
    pub unsigned_dropped: u64,
    /// Parameter requests ignored: from an untrusted peer on the vehicle link.
    pub untrusted_param_requests: u64,
    /// Estimates of the source not chosen for the flight (or before the choice), ignored.
    pub other_source_estimates: u64,
    /// TIMESYNC requests answered.
    pub timesync_answers: u64,
    /// Telemetry values replaced by a newer one before their link's budget let them go.
    pub telemetry_replaced: u64,
    /// Divergence guard trips (the tracking error passed `divergence_error` or kept growing).
    pub divergences: u64,
    /// Supervisor counters.
    pub supervisor: SupervisorCounts,
}

/// The flight session.
#[derive(Debug)]
pub struct Pilot {
    vehicle: VehicleMachine,
    supervisor: Supervisor,
    controller: Controller,
    params: ParamRouting,
    plan: FlightPlan,
    clock: FlightClock,
    telemetry: Telemetry,
    outbox: Outbox,
    estimates: EstimateSelector,
    records: VecDeque<LogRecord>,
    events: VecDeque<PilotEvent>,
    /// fxtrack's system id; 0 until adopted from the vehicle.
    system_id: u8,
    /// fxtrack's component id.
    component_id: u8,
    /// Vehicle time of the first accepted estimate, us (log time 0).
    t0_us: Option<u64>,
    counts: PilotCounts,
    /// The autopilot's limits, once read: every controller configuration is fitted inside
    /// them before the controller adopts it.
    autopilot_limits: Option<AutopilotLimits>,
    /// The divergence guard switched to the PID baseline: every configuration adopted from
    /// then on keeps it.
    pid_fallback: bool,
    /// The parameters the user set, which the autopilot's defaults leave alone.
    chosen: Vec<usize>,
    /// The noise model's regime last announced: false the configured model, true the
    /// noisy-estimate one (announced when the blend reaches 1 and when it is back at 0).
    noisy_estimate: bool,
}

/// `cfg` as the controller flies it: fitted inside the autopilot's limits (if known) and,
/// after a divergence fallback, with the PID baseline's law. Returns what the autopilot's
/// limits changed.
fn effective(
    mut cfg: ControllerConfig,
    autopilot: Option<&AutopilotLimits>,
    pid_fallback: bool,
) -> (ControllerConfig, Vec<LimitClamp>) {
    if pid_fallback {
        cfg = cfg.with_scheme(Scheme::Pid);
    }
    let clamps = autopilot.map_or_else(Vec::new, |ap| {
        cfg.actuation = crate::control::autopilot::actuation(ap);
        apply_autopilot_limits(&mut cfg.limits, ap)
    });
    (cfg, clamps)
}

/// The system id fxtrack's frames carry before the vehicle is identified when the
/// configuration leaves it to the vehicle (`system_id = 0`): 1, the default of PX4's
/// `MAV_SYS_ID`, ArduPilot's `SYSID_THISMAV` and MAVROS's `system_id`, so on a vehicle with
/// default ids the heartbeats already name the right system. The parameter server answers to
/// it too: a ground station that heard fxtrack's first heartbeat addresses that system.
pub const PROVISIONAL_SYSTEM_ID: u8 = 1;

impl Pilot {
    /// A session waiting for its vehicle.
    pub fn new(cfg: PilotConfig) -> Result<Self, ControllerError> {
        let controller = Controller::new(cfg.settings.controller)?;
        let flight = cfg.settings.flight;
        let answer_as = match cfg.system_id {
            0 => PROVISIONAL_SYSTEM_ID,
            id => id,
        };
        Ok(Self {
            vehicle: VehicleMachine::new(flight),
            supervisor: Supervisor::new(flight),
            controller,
            params: ParamRouting::new(
                cfg.settings,
                answer_as,
                cfg.component_id,
                cfg.require_signed,
            ),
            plan: FlightPlan::new(cfg.trajectory, cfg.duration),
            clock: FlightClock::default(),
            telemetry: Telemetry::default(),
            outbox: Outbox::default(),
            estimates: EstimateSelector::default(),
            records: VecDeque::new(),
            events: VecDeque::new(),
            system_id: cfg.system_id,
            component_id: cfg.component_id,
            t0_us: None,
            counts: PilotCounts::default(),
            autopilot_limits: None,
            pid_fallback: false,
            chosen: cfg.chosen,
            noisy_estimate: false,
        })
    }

    /// The current phase.
    pub fn phase(&self) -> Phase {
        self.vehicle.phase()
    }

    /// Whether the session is over (done, released, failsafe or gave up).
    pub fn is_finished(&self) -> bool {
        self.vehicle.phase().is_final()
    }

    /// The identified autopilot.
    pub fn autopilot(&self) -> Option<Autopilot> {
        self.vehicle.autopilot()
    }

    /// Counters so far.
    pub fn counts(&self) -> PilotCounts {
        let out = self.outbox.counts();
        PilotCounts {
            setpoints: out.setpoints,
            setpoints_superseded: out.superseded,
            queue_overflow: out.overflow,
            telemetry_replaced: out.telemetry_replaced,
            other_source_estimates: self.estimates.ignored(),
            supervisor: self.supervisor.counts(),
            ..self.counts
        }
    }

    /// The controller (for diagnostics).
    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    /// fxtrack's system id (0 until known).
    pub fn system_id(&self) -> u8 {
        self.system_id
    }

    /// The autopilot's configuration, once read at connect.
    pub fn autopilot_config(&self) -> Option<&AutopilotConfig> {
        self.vehicle.autopilot_config()
    }

    /// The autopilot's limits the controller flies inside, once read.
    pub fn autopilot_limits(&self) -> Option<AutopilotLimits> {
        self.autopilot_limits
    }

    /// The vehicle's mode name.
    pub fn vehicle_mode(&self) -> Option<String> {
        self.vehicle.mode_name()
    }

    /// Which estimate source to fly on (default [`EstimateChoice::Auto`]); set before the
    /// first estimate.
    pub fn set_estimate_choice(&mut self, choice: EstimateChoice) {
        self.estimates = EstimateSelector::new(choice);
    }

    /// The estimate source chosen for the flight and why, once chosen.
    pub fn estimate_source(&self) -> Option<(&'static str, &'static str)> {
        self.estimates
            .chosen()
            .map(|c| (estimates::source_name(c.source), c.reason))
    }

    /// The budget of paced traffic on `link` (`None`: unpaced); defaults
    /// [`LinkBudget::VEHICLE`] and [`LinkBudget::GCS`].
    pub fn set_link_budget(&mut self, link: LinkId, budget: Option<LinkBudget>) {
        self.outbox.pacers_mut().set_budget(link, budget);
    }

    /// Whether the service has fxtrack's own ground-station link: messages for every link
    /// then wait for both links' budgets, and telemetry keeps a slot per link. Without one
    /// (the default) only the vehicle link is paced.
    pub fn set_has_gcs(&mut self, has: bool) {
        self.outbox.pacers_mut().set_has_gcs(has);
    }

    fn status(&mut self, severity: Severity, text: &str) {
        self.telemetry.status(severity, text, &mut self.outbox);
    }

    /// A frame received at `now`, with what the shell knows about its arrival: decides who
    /// it speaks for ([`Arrival::admit`]) and handles it. The shell acts on the returned
    /// [`Admission::answer_sender`].
    pub fn handle_arrival(&mut self, now: Duration, rx: &Received, arrival: Arrival) -> Admission {
        let admission = arrival.admit();
        self.handle_received(now, rx, admission.vehicle_peer);
        admission
    }

    /// A frame received at `now`. `from_vehicle_peer` is false for datagrams from an address
    /// other than the locked vehicle's ([`Admission::vehicle_peer`]): those never change the
    /// vehicle state.
    pub fn handle_received(&mut self, now: Duration, rx: &Received, from_vehicle_peer: bool) {
        let identified = self.vehicle.autopilot().is_some();
        let vehicle = identified.then(|| self.vehicle.vehicle_ids());
        let source = Source::classify(rx.link, from_vehicle_peer, &rx.header, vehicle);
        let local = now;
        let now = self.clock.now(now);
        match &rx.message {
            Inbound::Heartbeat(hb) if rx.link == LinkId::Vehicle && source.via_vehicle_peer() => {
                self.vehicle
                    .handle_heartbeat(now, rx.header.system_id, rx.header.component_id, hb);
            }
            Inbound::Estimate(est) => {
                // Only the identified vehicle's own estimates fly it, and pace the clock.
                if source == Source::Vehicle && identified {
                    if self.on_estimate(local, est) {
                        // Settled at the estimate's own flight time.
                        return;
                    }
                } else {
                    self.counts.foreign_estimates += 1;
                }
            }
            Inbound::CommandAck(ack) if source == Source::Vehicle => {
                self.vehicle.handle_ack(now, ack)
            }
            // The autopilot's own parameters (its configuration, read at connect).
            Inbound::ParamValue(v) if source == Source::Vehicle => {
                self.vehicle.handle_param_value(now, v)
            }
            Inbound::Param(req) => self.on_param(rx, source, req),
            Inbound::Timesync(ts) => self.on_timesync(now, rx, ts),
            _ => {}
        }
        self.after_event(now);
    }

    /// A TIMESYNC: a request (`tc1 == 0`) for fxtrack's component (or everyone) is answered
    /// on its link at once with the flight clock in ns as `tc1` and the request's `ts1`,
    /// addressed to the requester, as MAVLink's time synchronisation specifies. Answers
    /// (to someone else's requests) are ignored.
    fn on_timesync(&mut self, now: Duration, rx: &Received, ts: &Timesync) {
        let own = match self.system_id {
            0 => PROVISIONAL_SYSTEM_ID,
            id => id,
        };
        if !ts.is_request() || !ts.target.includes(own, self.component_id) {
            return;
        }
        let Ok(system) = u8::try_from(rx.header.system_id) else {
            return;
        };
        let now_ns = i64::try_from(now.as_nanos()).unwrap_or(i64::MAX);
        let requester = Target {
            system,
            component: rx.header.component_id,
        };
        self.counts.timesync_answers += 1;
        self.outbox.push_immediate(Transmit {
            link: Some(rx.link),
            message: Outbound::Timesync(ts.answer(now_ns, requester)),
        });
    }

    /// Whether fxtrack's engaged controller flies the vehicle in `phase` (tracking, or a PX4
    /// takeoff, which climbs in OFFBOARD on fxtrack's setpoints).
    fn engaged(&self, phase: Phase) -> bool {
        phase.in_control() || self.climbing_in_offboard(phase)
    }

    /// A parameter request (routing in [`params`]): a PARAM_SET's candidate settings are
    /// validated by the controller adopting them before the server commits them, then the
    /// vehicle machine and the supervisor get the new flight settings.
    fn on_param(&mut self, rx: &Received, source: Source, req: &ParamRequest) {
        // Structural changes (which rebuild the learner or the law) must wait while
        // fxtrack's controller flies the vehicle, a PX4 takeoff included.
        let in_control = self.engaged(self.vehicle.phase());
        let engagement = if in_control {
            Engagement::Engaged
        } else {
            Engagement::Frozen
        };
        let controller = &mut self.controller;
        let (limits, pid) = (self.autopilot_limits, self.pid_fallback);
        // The controller adopts the candidate configuration or refuses it whole (rare, once
        // the server's checks passed: a Riccati warm start that does not converge). It flies
        // it inside the autopilot's limits (the parameter keeps the value set).
        let adopt = |candidate: &Settings| {
            let (cfg, _) = effective(candidate.controller, limits.as_ref(), pid);
            controller.update_config(cfg, engagement).map(|_| ())
        };
        match self
            .params
            .route(rx.link, source, &rx.header, req, in_control, adopt)
        {
            Ok(Some(SetOutcome::Committed(change))) => {
                self.vehicle.set_settings(change.settings.flight);
                self.supervisor.set_settings(change.settings.flight);
                self.counts.param_changes += 1;
                self.events.push_back(PilotEvent::ParamChanged {
                    index: change.index,
                    value: change.value,
                    id: change.id(),
                });
            }
            Ok(Some(SetOutcome::Vetoed { index, error })) => {
                let id = PARAMS.get(index).map_or("", |d| d.id);
                self.status(Severity::Warning, &format!("{id} rejected: {error}"));
            }
            Ok(None) => {}
            Err(Refusal::Untrusted) => self.counts.untrusted_param_requests += 1,
            Err(Refusal::Unsigned) => self.counts.unsigned_dropped += 1,
        }
    }

    /// Advances timers to `now`.
    pub fn handle_timeout(&mut self, now: Duration) {
        self.timers(self.clock.now(now));
    }

    fn timers(&mut self, now: Duration) {
        self.vehicle.handle_timeout(now);
        self.supervisor.handle_timeout(now);
        self.after_event(now);
        let phase = self.vehicle.phase();
        let rate = self.params.settings().flight.telemetry_rate;
        self.telemetry.tick(now, phase, rate, &mut self.outbox);
    }

    /// Ctrl-C: stop streaming now and command Hold if fxtrack was in control.
    pub fn shutdown(&mut self, now: Duration) {
        let now = self.clock.now(now);
        self.vehicle.shutdown(now);
        // Settled before the timers run: the stop ends stale-estimate monitoring first.
        self.after_event(now);
        self.timers(now);
    }

    /// Whether a shutdown's Hold command is still being retried, or commands and texts
    /// (the last phase's STATUSTEXT) still wait for their link's budget: the service keeps
    /// running until they are out (or its linger time is up).
    pub fn commands_pending(&self) -> bool {
        self.vehicle.has_pending_command() || self.outbox.has_queued()
    }

    /// Settles what the last event caused: a supervisor trip becomes the vehicle's failsafe,
    /// the vehicle's events are acted on and its commands queued. Idempotent: with nothing
    /// pending it does nothing.
    fn after_event(&mut self, now: Duration) {
        if let Some(trip) = self.supervisor.poll_trip() {
            self.on_trip(now, trip);
        }
        while let Some(ev) = self.vehicle.poll_event() {
            match ev {
                VehicleEvent::Identified {
                    autopilot,
                    system_id,
                    component_id,
                } => {
                    let adopt = (self.system_id == 0).then_some(system_id);
                    if let Some(id) = adopt {
                        self.system_id = id;
                    }
                    let kind = match autopilot {
                        Autopilot::Px4 => AutopilotKind::Px4,
                        Autopilot::ArduPilot => AutopilotKind::ArduPilot,
                    };
                    self.params.vehicle_identified(adopt, kind);
                    self.events.push_back(PilotEvent::LockVehicle {
                        autopilot,
                        system_id,
                        component_id,
                    });
                }
                VehicleEvent::PhaseChanged { from, to, reason } => {
                    if to == Phase::Tracking {
                        self.fit_start();
                    }
                    let severity = match to {
                        Phase::Failsafe | Phase::Released => Severity::Warning,
                        Phase::GaveUp => Severity::Error,
                        _ => Severity::Info,
                    };
                    self.status(severity, &format!("fxtrack: {reason}"));
                    let streams = self.vehicle.streams_in(to);
                    if !streams {
                        // Never send a setpoint computed before the stream stopped.
                        self.outbox.drop_setpoint();
                    }
                    if !self.engaged(to) {
                        self.supervisor.stop_tracking();
                    }
                    self.supervisor
                        .set_monitoring(now, streams || self.climbing_in_offboard(to));
                    self.events
                        .push_back(PilotEvent::Phase { from, to, reason });
                }
                VehicleEvent::ModeChanged { name } => self.events.push_back(PilotEvent::Mode(name)),
                VehicleEvent::Lost => self.events.push_back(PilotEvent::VehicleLost),
                VehicleEvent::Rediscovered => {
                    self.supervisor.reset_reference();
                    self.events.push_back(PilotEvent::VehicleRediscovered);
                }
                VehicleEvent::AutopilotConfig(config) => self.on_autopilot_config(config),
                VehicleEvent::Notice { warning, text } => {
                    let severity = if warning {
                        Severity::Warning
                    } else {
                        Severity::Info
                    };
                    self.events.push_back(PilotEvent::Notice { severity, text })
                }
            }
        }
        while let Some(c) = self.vehicle.poll_command() {
            self.outbox.push(Transmit {
                link: Some(LinkId::Vehicle),
                message: Outbound::Command(c),
            });
        }
        while let Some(q) = self.vehicle.poll_param_request() {
            self.outbox.push(Transmit {
                link: Some(LinkId::Vehicle),
                message: Outbound::ParamRequest(q),
            });
        }
    }

    /// A supervisor trip: the failsafe, or, for a divergence with the PID fallback
    /// configured (and not flying it already), the PID baseline flies on.
    fn on_trip(&mut self, now: Duration, trip: Trip) {
        let diverged = matches!(trip, Trip::Diverged { .. });
        if diverged {
            self.counts.divergences += 1;
        }
        let fallback = diverged
            && !self.pid_fallback
            && self.params.settings().flight.divergence_action == DivergenceAction::Pid
            && self.controller.config().law != crate::control::config::LawKind::Pid;
        if fallback {
            let (cfg, _) = effective(
                self.params.settings().controller,
                self.autopilot_limits.as_ref(),
                true,
            );
            if let Ok(pid) = Controller::new(cfg) {
                self.controller = pid;
                self.pid_fallback = true;
                self.supervisor.resume_after_fallback();
                // Within one STATUSTEXT: "fxtrack: diverged 3.2 m off track; PID".
                self.status(Severity::Warning, &format!("fxtrack: {trip}; PID"));
                self.events.push_back(PilotEvent::Notice {
                    severity: Severity::Warning,
                    text: format!("{trip}: flying on with the PID baseline (FXT_DIV_ACT = pid)"),
                });
                return;
            }
        }
        self.vehicle.failsafe(now, &trip.to_string());
    }

    /// The autopilot's configuration arrived: fit the controller's limits inside it (before
    /// fxtrack engages: the mode is requested only after this) and say what changed.
    fn on_autopilot_config(&mut self, config: AutopilotConfig) {
        self.apply_profile();
        let ap = config.limits();
        self.autopilot_limits = Some(ap);
        let (cfg, clamps) = effective(
            self.params.settings().controller,
            Some(&ap),
            self.pid_fallback,
        );
        let engagement = if self.engaged(self.vehicle.phase()) {
            Engagement::Engaged
        } else {
            Engagement::Frozen
        };
        let applied = self.controller.update_config(cfg, engagement);
        let name = match self.vehicle.autopilot() {
            Some(Autopilot::ArduPilot) => "ANGLE_MAX",
            _ => "MPC_TILTMAX_AIR",
        };
        for c in clamps {
            let text = match c.limit {
                "tilt_max" => format!(
                    "tilt limit {:.1} deg is above the autopilot's {name} {:.1} deg: flying with {:.1} deg",
                    c.from.to_degrees(),
                    c.to.to_degrees(),
                    c.to.to_degrees()
                ),
                "jerk_max" => format!(
                    "command rate limit {} -> {:.2} m/s^3: {:.0} % of the autopilot's jerk limit (PSC_JERK_XY/Z)",
                    if c.from > 0.0 {
                        format!("{:.2}", c.from)
                    } else {
                        "none".to_string()
                    },
                    c.to,
                    crate::control::actuation::JERK_MARGIN * 100.0
                ),
                other => format!("{other} {} lowered to the autopilot's {}", c.from, c.to),
            };
            self.events.push_back(PilotEvent::Notice {
                severity: Severity::Warning,
                text,
            });
        }
        if let Err(e) = applied {
            self.events.push_back(PilotEvent::Notice {
                severity: Severity::Warning,
                text: format!("the autopilot's limits were not applied: {e}"),
            });
        }
        self.events.push_back(PilotEvent::AutopilotConfig(config));
    }

    /// Says so when the observer's noise model moves to the noisy-estimate one (the blend
    /// at 1) or back to the configured one (at 0). The estimate's quality decides how
    /// fxtrack flies, and a person at the console or a ground station should know it.
    fn announce_noise_model(&mut self) {
        let Some((sigma, blend)) = self.controller.estimate_noise() else {
            return;
        };
        let text = if !self.noisy_estimate && blend >= 1.0 {
            self.noisy_estimate = true;
            format!(
                "estimate inconsistent ({sigma:.2} m/s: its velocity disagrees with its \
                 position's motion): noisy-estimate observer (FXT_KN_*)"
            )
        } else if self.noisy_estimate && blend <= 0.0 {
            self.noisy_estimate = false;
            format!("estimate consistent again ({sigma:.3} m/s): configured observer (FXT_KF_*)")
        } else {
            return;
        };
        self.notice(Severity::Info, text);
    }

    /// The identified autopilot's defaults ([`crate::params::profile`]) over every parameter
    /// still at the table's default; said on the console, announced to ground stations,
    /// never persisted.
    fn apply_profile(&mut self) {
        let kind = match self.vehicle.autopilot() {
            Some(Autopilot::ArduPilot) => AutopilotKind::ArduPilot,
            Some(Autopilot::Px4) => AutopilotKind::Px4,
            None => return,
        };
        let (settings, changed) = crate::params::profile::apply(
            self.params.settings(),
            crate::params::profile::for_autopilot(kind),
            &self.chosen,
        );
        if changed.is_empty() {
            return;
        }
        let list: Vec<String> = changed
            .iter()
            .map(|(id, v)| format!("{id} = {v}"))
            .collect();
        let (severity, text) = match self.params.replace_settings(settings) {
            Ok(_) => (
                Severity::Info,
                format!(
                    "{} defaults: {} (set a value to keep your own)",
                    match kind {
                        AutopilotKind::ArduPilot => "ArduPilot",
                        _ => "PX4",
                    },
                    list.join(", ")
                ),
            ),
            Err(e) => (
                Severity::Warning,
                format!("autopilot defaults not applied: {e}"),
            ),
        };
        self.events.push_back(PilotEvent::Notice { severity, text });
    }

    /// Fits the reference's start to the controller's output limits (after the autopilot's,
    /// see [`crate::control::actuation`]): a longer blend, or a slower playback when the
    /// trajectory itself asks for too much, instead of chasing it into saturation. Says so.
    fn fit_start(&mut self) {
        let cfg = self.controller.config();
        let budget = feasible::Budget::of(&cfg.limits, cfg.model.gravity);
        let configured = self.params.settings().flight.blend_time;
        let horizon = self.plan.trajectory().period().unwrap_or(feasible::HORIZON);
        let start = feasible::plan_start(self.plan.trajectory(), configured, &budget, horizon);
        self.plan.set_speed(start.speed);
        self.plan.set_blend(start.blend);
        if start.speed < 1.0 {
            self.notice(
                Severity::Warning,
                format!(
                    "fxtrack: reference slowed to {:.0}%: over limits",
                    start.speed * 100.0
                ),
            );
        }
        if start.blend > configured {
            self.notice(
                Severity::Notice,
                format!("fxtrack: blend-in {:.1} s to fit jerk limit", start.blend),
            );
        }
        if !start.fits {
            self.notice(
                Severity::Warning,
                "fxtrack: reference start exceeds limits".to_string(),
            );
        }
    }

    /// A STATUSTEXT and a console line.
    fn notice(&mut self, severity: Severity, text: String) {
        self.status(severity, &text);
        self.events.push_back(PilotEvent::Notice { severity, text });
    }

    /// PX4 climbs to the takeoff altitude in OFFBOARD with fxtrack's setpoints.
    fn climbing_in_offboard(&self, phase: Phase) -> bool {
        phase == Phase::Takeoff && self.vehicle.autopilot() == Some(Autopilot::Px4)
    }

    /// The identified vehicle's estimate, received at caller time `local`. Returns whether
    /// it was accepted, in which case everything it caused is settled already (at its own
    /// flight time); a rejected estimate leaves that to the caller.
    fn on_estimate(&mut self, local: Duration, est: &Estimate) -> bool {
        // One source per flight: the other stream neither flies the vehicle nor paces the
        // clock.
        if !self.estimates.admit(self.clock.now(local), est.source) {
            return false;
        }
        if let Some(c) = self.estimates.poll_chosen() {
            let source = estimates::source_name(c.source);
            self.events.push_back(PilotEvent::EstimateSource {
                source,
                reason: c.reason,
            });
        }
        // The clock as this stamp would pace it; kept only if the supervisor accepts the
        // estimate, so a glitched stamp cannot leap the flight clock.
        let stamped = self.clock.propose(local, est.time_us);
        let now = stamped.now();
        let dt = match self.supervisor.check(now, est) {
            Verdict::Accept { dt } => dt,
            Verdict::Reject(_) => return false,
        };
        self.clock.commit(stamped);
        let before = self.vehicle.phase();
        self.vehicle.handle_estimates(now, true);
        // Every other cause of vehicle events or trips was settled where it happened, so
        // only a phase change here (the first valid estimate ends WaitEstimate) needs
        // settling before the step: it starts stale monitoring, which a controller error
        // below relies on.
        if self.vehicle.phase() != before {
            self.after_event(now);
        }
        self.step(now, est, dt);
        self.after_event(now);
        true
    }

    /// One control step on an accepted estimate at flight time `now`, with its setpoint,
    /// log record and the milestone it reaches; events are left to the caller to settle.
    fn step(&mut self, now: Duration, est: &Estimate, dt: f64) {
        let t0 = *self.t0_us.get_or_insert(est.time_us);
        let phase = self.vehicle.phase();
        let x = StateEstimate { p: est.p, v: est.v };
        let px4 = self.vehicle.autopilot() == Some(Autopilot::Px4);
        let reference =
            self.plan
                .reference(phase, px4, &x, est.time_us, &self.params.settings().flight);
        let engaged = self.engaged(phase);
        let streams = self.vehicle.streams_in(phase) || self.climbing_in_offboard(phase);
        let input = StepInput {
            state: x,
            reference,
            dt,
            engagement: if engaged {
                Engagement::Engaged
            } else {
                Engagement::Frozen
            },
        };
        let out = match self.controller.step(&input) {
            Ok(out) => out,
            Err(e) => {
                self.counts.controller_errors += 1;
                if streams {
                    self.supervisor.controller_error(&e.to_string());
                }
                return;
            }
        };
        self.telemetry.record(out, est.time_us);
        self.announce_noise_model();
        self.plan.tracked(reference);
        if engaged {
            self.supervisor
                .check_tracking(now, (est.p - reference.p).norm());
        }
        if streams {
            let (vs, vc) = self.vehicle.vehicle_ids();
            self.outbox.offer_setpoint(Transmit {
                link: Some(LinkId::Vehicle),
                message: Outbound::Setpoint(AccelSetpoint {
                    target: Target {
                        system: vs,
                        component: vc,
                    },
                    time_boot_ms: (est.time_us / 1000) as u32,
                    accel: out.u,
                    yaw: None,
                }),
            });
        }
        self.records.push_back(LogRecord {
            t: (est.time_us.saturating_sub(t0)) as f64 * 1e-6,
            reference,
            state: x,
            output: out,
            vehicle_time: Some(est.time_us as f64 * 1e-6),
            delta_true: None,
            p_true: None,
            phase: phase.name().to_string(),
            supervisor: self.supervisor.health_name().to_string(),
        });
        match self.plan.milestone(self.vehicle.phase(), &x, est.time_us) {
            Some(Milestone::TrajectoryDone) => self.vehicle.trajectory_done(now),
            Some(Milestone::TakeoffComplete) => self.vehicle.takeoff_complete(now),
            Some(Milestone::TakeoffTimedOut) => {
                let why = self.plan.takeoff_shortfall(&x, est.time_us);
                self.vehicle.failsafe(now, &why);
            }
            None => {}
        }
    }

    /// The next message to send at `now`: the newest setpoint first, then heartbeats and
    /// TIMESYNC answers, then, within each link's budget, commands and texts, the parameter
    /// server's messages, and telemetry last.
    pub fn poll_transmit(&mut self, now: Duration) -> Option<Transmit> {
        let now = self.clock.now(now);
        if let Some(t) = self.outbox.pop(now) {
            return Some(t);
        }
        if let Some(t) = self
            .params
            .poll_transmit_paced(now, self.outbox.pacers_mut())
        {
            return Some(t);
        }
        self.outbox.pop_telemetry(now)
    }

    /// When `handle_timeout` is next due, in the caller's clock.
    pub fn poll_timeout(&self) -> Option<Duration> {
        let rate = self.params.settings().flight.telemetry_rate;
        let mut t = self.telemetry.deadline(rate);
        for d in [
            self.vehicle.poll_timeout(),
            self.supervisor.poll_timeout(),
            self.params.poll_timeout(self.outbox.pacers()),
            self.outbox.deadline(),
        ]
        .into_iter()
        .flatten()
        {
            t = t.min(d);
        }
        Some(self.clock.local_deadline(t))
    }

    /// The next log record.
    pub fn poll_record(&mut self) -> Option<LogRecord> {
        self.records.pop_front()
    }

    /// The next event for the service.
    pub fn poll_event(&mut self) -> Option<PilotEvent> {
        self.events.pop_front()
    }
}
