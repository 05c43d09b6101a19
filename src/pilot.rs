//! The sans-IO flight session (quinn-proto style): ties the vehicle state machine, the
//! supervisor, the controller and the trajectory together. `handle_*` take inbound events
//! with the time, `poll_*` hand out what to send, when to be woken, log records and events.
//! No socket, no clock: the tokio service moves bytes and ticks.
//!
//! The control loop is driven by estimate arrivals: each accepted estimate produces at
//! most one setpoint, stamped with the estimate's vehicle time. Only the newest setpoint
//! is ever waiting to be sent (a stale one is replaced, never queued), and setpoints stop
//! the moment the phase no longer streams (release, failsafe, end).

use std::collections::VecDeque;
use std::time::Duration;

use crate::control::config::VerticalAxis;
use crate::control::types::{Engagement, Reference, StateEstimate, StepInput, StepOutput, Vec3};
use crate::control::{Controller, ControllerError};
use crate::flightlog::record::LogRecord;
use crate::link::messages::{
    AccelSetpoint, AutopilotKind, CompanionHeartbeat, DebugVect, Estimate, Inbound, LinkId,
    NamedValue, Outbound, ParamRequest, Received, Severity, StatusText, Target, Transmit,
};
use crate::params::Settings;
use crate::params::server::{IntEncoding, ParamServer};
use crate::supervisor::{Supervisor, SupervisorCounts, Verdict};
use crate::trajectory::Trajectory;
use crate::vehicle::{Autopilot, Phase, VehicleEvent, VehicleMachine};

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
    /// Supervisor counters.
    pub supervisor: SupervisorCounts,
}

/// Tracking state: where and when the trajectory started.
#[derive(Debug, Clone, Copy)]
struct Track {
    origin: Vec3,
    start_us: u64,
}

/// The takeoff target of a landed start.
#[derive(Debug, Clone, Copy)]
struct Climb {
    from: Vec3,
    to: Vec3,
    start_us: u64,
}

/// Bound of the outbound queue (commands, status texts, telemetry).
const QUEUE_LIMIT: usize = 256;

/// The flight session.
#[derive(Debug)]
pub struct Pilot {
    cfg: PilotConfig,
    vehicle: VehicleMachine,
    supervisor: Supervisor,
    controller: Controller,
    params: ParamServer,
    system_id: u8,
    setpoint: Option<Transmit>,
    queue: VecDeque<Transmit>,
    records: VecDeque<LogRecord>,
    events: VecDeque<PilotEvent>,
    next_heartbeat: Duration,
    next_telemetry: Duration,
    t0_us: Option<u64>,
    hold: Option<Vec3>,
    track: Option<Track>,
    climb: Option<Climb>,
    last_reference: Option<Reference>,
    last_output: Option<StepOutput>,
    last_time_us: u64,
    counts: PilotCounts,
    /// How far the flight clock is ahead of the caller's clock (see [`Pilot::clock`]).
    clock_lead: Duration,
    /// Caller time and vehicle stamp of the last estimate, for the flight clock.
    last_stamp: Option<(Duration, u64)>,
    /// Id of the last chunked STATUSTEXT.
    status_id: u16,
}

/// The next tick of a periodic timer that was due at `due` and ran at `now`: on the grid of
/// `due` (so waking late, as in lockstep where time advances one estimate at a time, does not
/// slow the rate), or one period from `now` after a gap (no burst to catch up).
fn next_tick(due: Duration, period: Duration, now: Duration) -> Duration {
    let next = due + period;
    if next > now { next } else { now + period }
}

/// Quintic smoothstep `b(s)` on `[0, 1]` and its first two derivatives in `s`.
fn smoothstep(s: f64) -> (f64, f64, f64) {
    if s <= 0.0 {
        return (0.0, 0.0, 0.0);
    }
    if s >= 1.0 {
        return (1.0, 0.0, 0.0);
    }
    let (s2, s3) = (s * s, s * s * s);
    (
        10.0 * s3 - 15.0 * s3 * s + 6.0 * s3 * s2,
        30.0 * s2 - 60.0 * s3 + 30.0 * s2 * s2,
        60.0 * s - 180.0 * s2 + 120.0 * s3,
    )
}

/// `origin + b(tau / T) r(tau)` with its derivatives: starts at `origin`, at rest, and
/// joins the trajectory smoothly after `T` seconds.
pub(crate) fn blended(origin: Vec3, r: Reference, tau: f64, blend: f64) -> Reference {
    if blend <= 0.0 {
        return Reference {
            p: origin + r.p,
            v: r.v,
            a: r.a,
        };
    }
    let (b, db, ddb) = smoothstep(tau / blend);
    let (db, ddb) = (db / blend, ddb / (blend * blend));
    Reference {
        p: origin + r.p * b,
        v: r.p * db + r.v * b,
        a: r.p * ddb + r.v * (2.0 * db) + r.a * b,
    }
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
        Ok(Self {
            vehicle: VehicleMachine::new(flight),
            supervisor: Supervisor::new(flight),
            controller,
            params: ParamServer::new(
                cfg.settings,
                match cfg.system_id {
                    0 => PROVISIONAL_SYSTEM_ID,
                    id => id,
                },
                cfg.component_id,
            ),
            system_id: cfg.system_id,
            setpoint: None,
            queue: VecDeque::new(),
            records: VecDeque::new(),
            events: VecDeque::new(),
            next_heartbeat: Duration::ZERO,
            next_telemetry: Duration::ZERO,
            t0_us: None,
            hold: None,
            track: None,
            climb: None,
            last_reference: None,
            last_output: None,
            last_time_us: 0,
            counts: PilotCounts::default(),
            clock_lead: Duration::ZERO,
            last_stamp: None,
            status_id: 0,
            cfg,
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
        PilotCounts {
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

    /// The vehicle's mode name.
    pub fn vehicle_mode(&self) -> Option<String> {
        self.vehicle.mode_name()
    }

    fn push(&mut self, t: Transmit) {
        if self.queue.len() >= QUEUE_LIMIT {
            // Telemetry and texts are the first to go; commands are rare and small.
            self.queue.pop_front();
            self.counts.queue_overflow += 1;
        }
        self.queue.push_back(t);
    }

    fn status(&mut self, severity: Severity, text: String) {
        // Chunk ids 1..=32767 are the pilot's, the parameter server's lie above.
        self.status_id = self.status_id % 0x7fff + 1;
        for chunk in StatusText::chunks(severity, &text, self.status_id) {
            self.push(Transmit {
                link: None,
                message: Outbound::StatusText(chunk),
            });
        }
    }

    /// The flight clock at caller time `now`.
    ///
    /// Every sequencing timer (prestream, retries, heartbeats, staleness) runs on it. Between
    /// two estimates it advances by the larger of the caller's elapsed time and the
    /// vehicle's (stamps, capped at 1 s per step), so it never runs slower than real time
    /// (a silent vehicle still times out) and keeps pace with a simulator running faster
    /// than real time in lockstep, where a "1 s prestream" must be 1 s of vehicle time.
    fn clock(&self, now: Duration) -> Duration {
        now + self.clock_lead
    }

    /// The flight clock's lead once the vehicle stamp `time_us`, received at local `now`, is
    /// taken into account (the vehicle's time since its last stamp, capped at 1 s, beyond the
    /// local time elapsed). Nothing changes until [`Self::commit_vehicle_clock`].
    fn lead_with_stamp(&self, now: Duration, time_us: u64) -> Duration {
        match self.last_stamp {
            Some((local, stamp)) if time_us > stamp => {
                let vehicle = Duration::from_micros(time_us - stamp).min(Duration::from_secs(1));
                let elapsed = now.saturating_sub(local);
                self.clock_lead + vehicle.saturating_sub(elapsed)
            }
            _ => self.clock_lead,
        }
    }

    fn commit_vehicle_clock(&mut self, now: Duration, time_us: u64, lead: Duration) {
        self.clock_lead = lead;
        if self.last_stamp.is_none_or(|(_, stamp)| time_us > stamp) {
            self.last_stamp = Some((now, time_us));
        }
    }

    /// A frame received at `now`. `from_vehicle_peer` is false for datagrams from an address
    /// other than the locked vehicle's: those never change the vehicle state.
    pub fn handle_received(&mut self, now: Duration, rx: &Received, from_vehicle_peer: bool) {
        let (vs, vc) = self.vehicle.vehicle_ids();
        let identified = self.vehicle.autopilot().is_some();
        let from_vehicle = rx.link == LinkId::Vehicle
            && from_vehicle_peer
            && (!identified
                || (rx.header.system_id == u32::from(vs) && rx.header.component_id == vc));
        // Only the identified vehicle's own, accepted stamps pace the flight clock (see
        // `on_estimate`): another system's clock behind the same address, or a glitched
        // stamp, would leap it forward and trip the staleness failsafe.
        let local = now;
        let now = self.clock(now);
        match &rx.message {
            Inbound::Heartbeat(hb) if rx.link == LinkId::Vehicle && from_vehicle_peer => {
                self.vehicle
                    .handle_heartbeat(now, rx.header.system_id, rx.header.component_id, hb);
            }
            Inbound::Estimate(est) => {
                if from_vehicle && identified {
                    self.on_estimate(local, est);
                } else {
                    self.counts.foreign_estimates += 1;
                }
            }
            Inbound::CommandAck(ack) if from_vehicle => self.vehicle.handle_ack(now, ack),
            Inbound::Param(req) => self.on_param(rx, req, from_vehicle_peer),
            _ => {}
        }
        self.after_event(now);
    }

    /// A parameter request: on the vehicle link only through the locked autopilot (which
    /// forwards the ground station's), on fxtrack's own ground-station link from anyone.
    fn on_param(&mut self, rx: &Received, req: &ParamRequest, from_vehicle_peer: bool) {
        if rx.link == LinkId::Vehicle && !from_vehicle_peer {
            self.counts.untrusted_param_requests += 1;
            return;
        }
        if matches!(req, ParamRequest::Set { .. }) && self.cfg.require_signed && !rx.header.signed {
            self.counts.unsigned_dropped += 1;
            return;
        }
        // A PX4 takeoff is flown by fxtrack's engaged controller too: structural changes
        // (which rebuild the learner or the law) must wait for it as for tracking.
        let phase = self.vehicle.phase();
        let in_control = phase.in_control() || self.climbing_in_offboard(phase);
        let Some(change) = self.params.handle_request(rx.link, req, in_control) else {
            return;
        };
        let engagement = if in_control {
            Engagement::Engaged
        } else {
            Engagement::Frozen
        };
        match self
            .controller
            .update_config(change.settings.controller, engagement)
        {
            Ok(_) => {
                self.cfg.settings = change.settings;
                self.vehicle.set_settings(change.settings.flight);
                self.supervisor.set_settings(change.settings.flight);
                self.counts.param_changes += 1;
                self.events.push_back(PilotEvent::ParamChanged {
                    index: change.index,
                    value: change.value,
                    id: change.id(),
                });
            }
            Err(e) => {
                // The server accepted a value the controller cannot use (rare: a Riccati
                // warm start that does not converge): restore and announce the old value.
                let old = self.cfg.settings;
                let _ = self.params.replace_settings(old);
                self.params.announce(change.index);
                self.status(Severity::Warning, format!("{} rejected: {e}", change.id()));
            }
        }
    }

    /// Advances timers to `now`.
    pub fn handle_timeout(&mut self, now: Duration) {
        self.timers(self.clock(now));
    }

    fn timers(&mut self, now: Duration) {
        self.vehicle.handle_timeout(now);
        self.supervisor.handle_timeout(now);
        self.after_event(now);
        if now >= self.next_heartbeat {
            self.next_heartbeat = next_tick(self.next_heartbeat, Duration::from_secs(1), now);
            // From the first tick on, whether or not the vehicle is known yet: a vehicle
            // that listens (a `udpin` endpoint, a mavlink-router server) sends nothing until
            // it has heard someone, so waiting for its HEARTBEAT first would wait forever.
            // MAVSDK and MAVROS heartbeat at once too. Until the vehicle is identified the
            // links stamp a provisional system id ([`PROVISIONAL_SYSTEM_ID`]).
            let system_status = match self.vehicle.phase() {
                Phase::Failsafe => 5,
                p if p.streams() => 4,
                _ => 3,
            };
            self.push(Transmit {
                link: None,
                message: Outbound::Heartbeat(CompanionHeartbeat { system_status }),
            });
        }
        let rate = self.cfg.settings.flight.telemetry_rate;
        if rate > 0.0 && now >= self.next_telemetry {
            self.next_telemetry = next_tick(
                self.next_telemetry,
                Duration::from_secs_f64(1.0 / rate),
                now,
            );
            self.telemetry();
        }
    }

    fn telemetry(&mut self) {
        let Some(out) = self.last_output else { return };
        let time_boot_ms = (self.last_time_us / 1000) as u32;
        let d = out.delta_hat;
        self.push(Transmit {
            link: None,
            message: Outbound::DebugVect(DebugVect {
                time_usec: self.last_time_us,
                name: "FXT_DHAT",
                value: [d.x as f32, d.y as f32, d.z as f32],
            }),
        });
        let lam = out.lambda1.max().max(out.lambda2.max());
        for (name, value) in [
            ("FXT_ENORM", out.e.norm()),
            ("FXT_LAMMAX", lam),
            ("FXT_WNORM", out.w.norm()),
            ("FXT_COST", out.cost),
        ] {
            self.push(Transmit {
                link: None,
                message: Outbound::NamedValue(NamedValue {
                    time_boot_ms,
                    name,
                    value: value as f32,
                }),
            });
        }
    }

    /// Ctrl-C: stop streaming now and command Hold if fxtrack was in control.
    pub fn shutdown(&mut self, now: Duration) {
        let now = self.clock(now);
        self.vehicle.shutdown(now);
        self.after_event(now);
        self.timers(now);
    }

    /// Whether a shutdown's Hold command is still being retried.
    pub fn commands_pending(&self) -> bool {
        self.vehicle.has_pending_command()
    }

    fn after_event(&mut self, now: Duration) {
        if let Some(trip) = self.supervisor.poll_trip() {
            self.vehicle.failsafe(now, &trip.to_string());
        }
        while let Some(ev) = self.vehicle.poll_event() {
            match ev {
                VehicleEvent::Identified {
                    autopilot,
                    system_id,
                    component_id,
                } => {
                    if self.system_id == 0 {
                        self.system_id = system_id;
                        self.params.set_system_id(system_id);
                    }
                    let kind = match autopilot {
                        Autopilot::Px4 => AutopilotKind::Px4,
                        Autopilot::ArduPilot => AutopilotKind::ArduPilot,
                    };
                    if let Some(enc) = IntEncoding::for_autopilot(kind) {
                        self.params.set_encoding(enc);
                    }
                    self.events.push_back(PilotEvent::LockVehicle {
                        autopilot,
                        system_id,
                        component_id,
                    });
                }
                VehicleEvent::PhaseChanged { from, to, reason } => {
                    let severity = match to {
                        Phase::Failsafe | Phase::Released => Severity::Warning,
                        Phase::GaveUp => Severity::Error,
                        _ => Severity::Info,
                    };
                    self.status(severity, format!("fxtrack: {reason}"));
                    if !to.streams() {
                        // Never send a setpoint computed before the stream stopped.
                        if self.setpoint.take().is_some() {
                            self.counts.setpoints_superseded += 1;
                        }
                    }
                    self.supervisor
                        .set_monitoring(now, to.streams() || self.climbing_in_offboard(to));
                    self.events
                        .push_back(PilotEvent::Phase { from, to, reason });
                }
                VehicleEvent::ModeChanged { name } => self.events.push_back(PilotEvent::Mode(name)),
                VehicleEvent::Lost => self.events.push_back(PilotEvent::VehicleLost),
                VehicleEvent::Rediscovered => {
                    self.supervisor.reset_reference();
                    self.events.push_back(PilotEvent::VehicleRediscovered);
                }
            }
        }
        while let Some(c) = self.vehicle.poll_command() {
            self.push(Transmit {
                link: Some(LinkId::Vehicle),
                message: Outbound::Command(c),
            });
        }
    }

    /// PX4 climbs to the takeoff altitude in OFFBOARD with fxtrack's setpoints.
    fn climbing_in_offboard(&self, phase: Phase) -> bool {
        phase == Phase::Takeoff && self.vehicle.autopilot() == Some(Autopilot::Px4)
    }

    fn on_estimate(&mut self, local: Duration, est: &Estimate) {
        // The clock as this stamp would pace it; kept only if the supervisor accepts the
        // estimate, so a glitched stamp cannot leap the flight clock.
        let lead = self.lead_with_stamp(local, est.time_us);
        let now = local + lead;
        let dt = match self.supervisor.check(now, est) {
            Verdict::Accept { dt } => dt,
            Verdict::Reject(_) => return,
        };
        self.commit_vehicle_clock(local, est.time_us, lead);
        self.vehicle.handle_estimates(now, true);
        self.after_event(now);
        let t0 = *self.t0_us.get_or_insert(est.time_us);
        let phase = self.vehicle.phase();
        let x = StateEstimate { p: est.p, v: est.v };
        let reference = self.reference(phase, &x, est.time_us);
        let streams = phase.streams() || self.climbing_in_offboard(phase);
        let engagement = if phase.in_control() || self.climbing_in_offboard(phase) {
            Engagement::Engaged
        } else {
            Engagement::Frozen
        };
        let input = StepInput {
            state: x,
            reference,
            dt,
            engagement,
        };
        let out = match self.controller.step(&input) {
            Ok(out) => out,
            Err(e) => {
                self.counts.controller_errors += 1;
                if streams {
                    self.supervisor.controller_error(&e.to_string());
                    self.after_event(now);
                }
                return;
            }
        };
        self.last_output = Some(out);
        self.last_reference = Some(reference);
        self.last_time_us = est.time_us;
        if streams {
            let (vs, vc) = self.vehicle.vehicle_ids();
            let sp = Transmit {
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
            };
            if self.setpoint.replace(sp).is_some() {
                self.counts.setpoints_superseded += 1;
            }
            self.counts.setpoints += 1;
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
        self.progress(now, &x, est.time_us);
    }

    /// Phase-dependent reference at vehicle time `time_us`.
    fn reference(&mut self, phase: Phase, x: &StateEstimate, time_us: u64) -> Reference {
        match phase {
            Phase::Tracking => {
                let track = *self.track.get_or_insert(Track {
                    origin: x.p,
                    start_us: time_us,
                });
                let tau = time_us.saturating_sub(track.start_us) as f64 * 1e-6;
                let r = self.cfg.trajectory.sample_in(tau, VerticalAxis::ZDown);
                blended(track.origin, r, tau, self.cfg.settings.flight.blend_time)
            }
            Phase::Takeoff => {
                let alt = self.cfg.settings.flight.takeoff_altitude;
                let climb = *self.climb.get_or_insert(Climb {
                    from: x.p,
                    to: x.p - Vec3::new(0.0, 0.0, alt),
                    start_us: time_us,
                });
                if self.vehicle.autopilot() == Some(Autopilot::Px4) {
                    let tau = time_us.saturating_sub(climb.start_us) as f64 * 1e-6;
                    let climb_time = (alt / 0.8).max(2.0);
                    blended(
                        climb.from,
                        Reference::hold(climb.to - climb.from),
                        tau,
                        climb_time,
                    )
                } else {
                    Reference::hold(climb.to)
                }
            }
            Phase::Ending | Phase::Done | Phase::Released | Phase::Failsafe | Phase::GaveUp => {
                let p = self.last_reference.map_or(x.p, |r| r.p);
                Reference::hold(p)
            }
            _ => Reference::hold(*self.hold.get_or_insert(x.p)),
        }
    }

    /// Ends the trajectory or the takeoff when due.
    fn progress(&mut self, now: Duration, x: &StateEstimate, time_us: u64) {
        match self.vehicle.phase() {
            Phase::Tracking => {
                let duration = self.cfg.duration.or(self.cfg.trajectory.duration());
                if let (Some(d), Some(track)) = (duration, self.track)
                    && time_us.saturating_sub(track.start_us) as f64 * 1e-6 >= d
                {
                    self.vehicle.trajectory_done(now);
                }
            }
            Phase::Takeoff => {
                if let Some(c) = self.climb
                    && (x.p - c.to).norm() < 0.3
                    && x.v.norm() < 0.3
                {
                    self.vehicle.takeoff_complete(now);
                }
            }
            _ => {}
        }
        self.after_event(now);
    }

    /// The next message to send at `now`: the newest setpoint first, then commands, texts
    /// and telemetry, then the (paced) parameter values.
    pub fn poll_transmit(&mut self, now: Duration) -> Option<Transmit> {
        let now = self.clock(now);
        self.setpoint
            .take()
            .or_else(|| self.queue.pop_front())
            .or_else(|| self.params.poll_transmit(now))
    }

    /// When `handle_timeout` is next due, in the caller's clock.
    pub fn poll_timeout(&self) -> Option<Duration> {
        self.flight_deadline()
            .map(|t| t.saturating_sub(self.clock_lead))
    }

    fn flight_deadline(&self) -> Option<Duration> {
        let mut t = self.next_heartbeat;
        if self.cfg.settings.flight.telemetry_rate > 0.0 {
            t = t.min(self.next_telemetry);
        }
        for d in [
            self.vehicle.poll_timeout(),
            self.supervisor.poll_timeout(),
            self.params.poll_timeout(),
        ]
        .into_iter()
        .flatten()
        {
            t = t.min(d);
        }
        Some(t)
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

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    #[test]
    fn periodic_timers_keep_their_grid_when_woken_late() {
        // Due at 1000 ms, run at 1019 ms (the next 20 ms estimate): the next tick stays at
        // 1100 ms, so ten ticks still take one second.
        assert_eq!(next_tick(ms(1000), ms(100), ms(1019)), ms(1100));
        // Estimates every 30 ms for one second: ten 0.1 s ticks (now + period would give
        // nine, each one late by up to a step).
        let mut due = ms(0);
        let mut ticks = 0;
        for step in 0..34u64 {
            let now = ms(step * 30);
            if now >= due {
                due = next_tick(due, ms(100), now);
                ticks += 1;
            }
        }
        assert_eq!(ticks, 10);
    }

    #[test]
    fn a_periodic_timer_does_not_burst_after_a_gap() {
        assert_eq!(next_tick(ms(1000), ms(100), ms(1500)), ms(1600));
    }
}
