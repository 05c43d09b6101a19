//! The thin tokio shell around the sans-IO [`Pilot`]: owns the links, moves frames in and
//! out, ticks the pilot's timers, measures latency, and stops on an injectable shutdown
//! future (Ctrl-C in the binary, a channel in tests).

use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::flightlog::SenderRow;
use crate::flightlog::record::LogRecord;
use crate::link::messages::{LinkId, Outbound, Transmit};
use crate::link::signing::SigningConfig;
use crate::link::{Endpoint, Incoming, Link, LinkConfig, LinkError, LinkStats};
use crate::params::Settings;
use crate::params::store::ParamStore;
use crate::pilot::{Arrival, Pilot, PilotConfig, PilotCounts, PilotEvent};
use crate::vehicle::Phase;

/// How to run a flight session.
#[derive(Debug, Clone)]
pub struct ServiceConfig {
    /// The vehicle link.
    pub vehicle: Endpoint,
    /// fxtrack's own optional ground-station link.
    pub gcs: Option<Endpoint>,
    /// fxtrack's component id.
    pub component_id: u8,
    /// MAVLink 2 signing on every link.
    pub signing: Option<SigningConfig>,
    /// With signing: act on unsigned vehicle telemetry (state-changing messages always need
    /// a signature).
    pub accept_unsigned_telemetry: bool,
    /// The flight.
    pub pilot: PilotConfig,
    /// After the session ends, how long pending commands (a final Hold) may still be retried.
    pub linger: Duration,
    /// Where accepted parameter changes are persisted, and the configuration values they
    /// override (`None`: changes live only in memory).
    pub params_store: Option<(ParamStore, Settings)>,
}

pub use crate::pilot::PROVISIONAL_SYSTEM_ID;

/// Why the service stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// A link failed.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// The pilot could not be built.
    #[error(transparent)]
    Pilot(#[from] crate::control::ControllerError),
}

/// Hints while fxtrack waits on the vehicle, for the person at the terminal: the first after
/// [`WaitNotices::FIRST`] in a waiting phase, then every [`WaitNotices::EVERY`], saying what
/// is missing. A companion computer may well start before its autopilot, so waiting is not an
/// error; silence would just leave the user guessing.
#[derive(Debug, Clone)]
pub struct WaitNotices {
    phase: Phase,
    since: Duration,
    next: Duration,
}

impl WaitNotices {
    /// Wait before the first hint.
    pub const FIRST: Duration = Duration::from_secs(5);
    /// Interval of the later hints.
    pub const EVERY: Duration = Duration::from_secs(10);

    /// Starts in [`Phase::WaitVehicle`] at `now`.
    pub fn new(now: Duration) -> Self {
        Self {
            phase: Phase::WaitVehicle,
            since: now,
            next: now + Self::FIRST,
        }
    }

    /// The hint due at `now` in `phase`, if any; `rejected` counts the estimates the
    /// supervisor refused so far (asked only when a hint is due).
    pub fn poll(
        &mut self,
        phase: Phase,
        now: Duration,
        rejected: impl FnOnce() -> u64,
    ) -> Option<String> {
        if phase != self.phase {
            *self = Self {
                phase,
                since: now,
                next: now + Self::FIRST,
            };
            return None;
        }
        if now < self.next {
            return None;
        }
        self.next = now + Self::EVERY;
        let waited = now.saturating_sub(self.since).as_secs();
        match phase {
            Phase::WaitVehicle => Some(format!(
                "still no autopilot HEARTBEAT after {waited} s: check that the autopilot sends \
                 MAVLink to this connection (PX4's offboard link sends to UDP 14540; with \
                 udpout, the vehicle must listen at that address)"
            )),
            Phase::WaitEstimate => Some(format!(
                "vehicle found, but no valid position estimate after {waited} s ({} \
                 rejected): check the autopilot's estimator (GPS, flow or vision) and that \
                 LOCAL_POSITION_NED streams",
                rejected()
            )),
            _ => None,
        }
    }
}

/// Latency from an estimate's arrival to its setpoint leaving, as a bounded histogram
/// (1 us buckets to 1 ms, 100 us buckets to 100 ms): memory does not grow with the run.
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    fine: Vec<u64>,
    coarse: Vec<u64>,
    overflow: u64,
    count: u64,
    max_us: u64,
    sum_us: u64,
}

/// A latency summary, microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LatencySummary {
    /// Samples.
    pub count: u64,
    /// Median.
    pub p50_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// Largest.
    pub max_us: f64,
    /// Mean.
    pub mean_us: f64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self {
            fine: vec![0; 1000],
            coarse: vec![0; 990],
            overflow: 0,
            count: 0,
            max_us: 0,
            sum_us: 0,
        }
    }
}

impl LatencyHistogram {
    /// Adds one sample.
    pub fn record(&mut self, d: Duration) {
        let us = d.as_micros().min(u128::from(u64::MAX)) as u64;
        if us < 1000 {
            self.fine[us as usize] += 1;
        } else if us < 100_000 {
            self.coarse[((us - 1000) / 100) as usize] += 1;
        } else {
            self.overflow += 1;
        }
        self.count += 1;
        self.max_us = self.max_us.max(us);
        self.sum_us = self.sum_us.saturating_add(us);
    }

    fn quantile(&self, q: f64) -> f64 {
        if self.count == 0 {
            return 0.0;
        }
        let rank = ((q * self.count as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (i, &n) in self.fine.iter().enumerate() {
            seen += n;
            if seen >= rank {
                return i as f64 + 0.5;
            }
        }
        for (i, &n) in self.coarse.iter().enumerate() {
            seen += n;
            if seen >= rank {
                return 1000.0 + 100.0 * i as f64 + 50.0;
            }
        }
        self.max_us as f64
    }

    /// The summary.
    pub fn summary(&self) -> LatencySummary {
        LatencySummary {
            count: self.count,
            p50_us: self.quantile(0.5),
            p99_us: self.quantile(0.99),
            max_us: self.max_us as f64,
            mean_us: if self.count > 0 {
                self.sum_us as f64 / self.count as f64
            } else {
                0.0
            },
        }
    }
}

/// The counters of a link worth reporting.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct LinkSummary {
    /// Datagrams (or reads) received.
    pub datagrams: u64,
    /// CRC-valid frames.
    pub frames_ok: u64,
    /// Frames handed to the pilot.
    pub delivered: u64,
    /// Bytes that were not part of a valid frame.
    pub bytes_skipped: u64,
    /// Candidates with a bad CRC.
    pub bad_crc: u64,
    /// Candidates of unknown message ids.
    pub unknown_message: u64,
    /// Frames cut short.
    pub truncated: u64,
    /// Valid frames whose payload could not be decoded.
    pub parse_errors: u64,
    /// MAVLink 1 frames.
    pub v1_frames: u64,
    /// Frames with a bad signature.
    pub bad_signature: u64,
    /// Replayed signed frames.
    pub replayed: u64,
    /// Unsigned frames dropped by the signing policy.
    pub unsigned_dropped: u64,
    /// Frames from an address other than the locked peer.
    pub from_unlocked_peer: u64,
    /// Frames lost in transit from the vehicle's own stream (its autopilot's system and
    /// component; `None` if the vehicle was never identified on this link). Other senders'
    /// gaps are in `senders` and are not losses (see [`LinkStats::sequence_lost`]).
    pub lost: Option<u64>,
    /// Frames sent.
    pub sent: u64,
    /// Frames dropped instead of blocking.
    pub send_dropped: u64,
    /// Every sender heard, with its sequence gaps.
    pub senders: Vec<SenderRow>,
}

impl LinkSummary {
    /// The summary of `s`; `vehicle` is the autopilot's `(system, component)`, if known.
    pub fn new(s: &LinkStats, vehicle: Option<(u8, u8)>) -> Self {
        let vehicle = vehicle.map(|(sys, comp)| (u32::from(sys), comp));
        Self {
            datagrams: s.datagrams,
            frames_ok: s.frames_ok,
            delivered: s.delivered,
            bytes_skipped: s.bytes_skipped,
            bad_crc: s.rejected.bad_crc,
            unknown_message: s.rejected.unknown_message,
            truncated: s.rejected.truncated,
            parse_errors: s.parse_errors.total(),
            v1_frames: s.v1_frames,
            bad_signature: s.bad_signature,
            replayed: s.replayed,
            unsigned_dropped: s.unsigned_dropped,
            from_unlocked_peer: s.from_unlocked_peer,
            lost: vehicle.and_then(|(sys, comp)| s.lost_from(sys, comp)),
            sent: s.sent.frames,
            send_dropped: s.sent.dropped_would_block,
            senders: s
                .senders
                .iter()
                .map(|(&(system_id, component_id), st)| SenderRow {
                    system_id,
                    component_id,
                    frames: st.frames,
                    sequence_gaps: st.lost,
                    vehicle: vehicle == Some((system_id, component_id)),
                })
                .collect(),
        }
    }
}

/// What a session did.
#[derive(Debug, Clone, Serialize)]
pub struct FlightReport {
    /// The final phase.
    pub phase: String,
    /// Every phase change, in order: (seconds since start, phase, reason).
    pub phases: Vec<(f64, String, String)>,
    /// Autopilot family, if identified.
    pub autopilot: Option<String>,
    /// The vehicle's last mode.
    pub vehicle_mode: Option<String>,
    /// Pilot counters.
    pub counts: PilotCounts,
    /// Estimate-to-setpoint latency.
    pub latency: LatencySummary,
    /// Vehicle link counters.
    pub vehicle_link: LinkSummary,
    /// Ground-station link counters.
    pub gcs_link: Option<LinkSummary>,
    /// Parameter changes that could not be saved (the change still applies).
    pub persist_errors: Vec<String>,
    /// Wall time of the session, s.
    pub wall_time: f64,
}

impl FlightReport {
    /// Whether the flight ended normally (trajectory flown, vehicle handed to Hold/Land or
    /// stopped by the operator).
    pub fn succeeded(&self) -> bool {
        self.phase == Phase::Done.name()
            && self
                .phases
                .iter()
                .any(|(_, p, _)| p == Phase::Tracking.name())
    }
}

/// A bound service, ready to run.
#[derive(Debug)]
pub struct Service {
    vehicle: Arc<Link>,
    gcs: Option<Arc<Link>>,
    pilot: Pilot,
    linger: Duration,
    pending_events: Vec<PilotEvent>,
    params_store: Option<(ParamStore, Settings)>,
    persist_errors: Vec<String>,
    /// The autopilot's (system, component), once identified.
    vehicle_id: Option<(u8, u8)>,
}

impl Service {
    /// Opens the links (binding the sockets) and builds the pilot.
    pub async fn open(cfg: ServiceConfig) -> Result<Self, ServiceError> {
        // With `system_id = 0` fxtrack adopts the vehicle's id once it has heard it; until
        // then its heartbeats (sent at once, so a listening vehicle learns of fxtrack) carry
        // the provisional id.
        let system_id = match cfg.pilot.system_id {
            0 => PROVISIONAL_SYSTEM_ID,
            id => id,
        };
        // One signing configuration (one timestamp store) shared by both links, each with
        // its own link id so their timestamp streams stay separate at the receiver.
        let link_cfg = |link| LinkConfig {
            link,
            system_id,
            component_id: cfg.component_id,
            signing: cfg.signing.clone().map(|mut s| {
                if link == LinkId::Gcs {
                    s.link_id = s.link_id.wrapping_add(1);
                }
                s
            }),
            accept_unsigned: cfg.signing.is_none() || cfg.accept_unsigned_telemetry,
        };
        let vehicle = Arc::new(Link::open(&cfg.vehicle, link_cfg(LinkId::Vehicle)).await?);
        let gcs = match &cfg.gcs {
            Some(ep) => Some(Arc::new(Link::open(ep, link_cfg(LinkId::Gcs)).await?)),
            None => None,
        };
        let mut pilot_cfg = cfg.pilot;
        pilot_cfg.component_id = cfg.component_id;
        Ok(Self {
            vehicle,
            gcs,
            pilot: Pilot::new(pilot_cfg)?,
            linger: cfg.linger,
            pending_events: Vec::new(),
            params_store: cfg.params_store,
            persist_errors: Vec::new(),
            vehicle_id: None,
        })
    }

    /// Records every frame sent and received on every link into `sink` (a `.tlog`).
    pub fn record_tlog(&self, sink: &crate::flightlog::tlog::TlogSink) {
        self.vehicle.record_tlog(sink.clone());
        if let Some(g) = &self.gcs {
            g.record_tlog(sink.clone());
        }
    }

    /// The vehicle link's local address (for tests binding port 0).
    pub fn vehicle_addr(&self) -> Option<SocketAddr> {
        self.vehicle.local_addr()
    }

    /// The ground-station link's local address.
    pub fn gcs_addr(&self) -> Option<SocketAddr> {
        self.gcs.as_ref().and_then(|g| g.local_addr())
    }

    /// Runs until the session ends or `shutdown` completes. Every log record goes to
    /// `on_record` as it is produced.
    pub async fn run(
        mut self,
        shutdown: impl Future<Output = ()>,
        mut on_record: impl FnMut(LogRecord),
    ) -> Result<FlightReport, ServiceError> {
        let start = Instant::now();
        let mut latency = LatencyHistogram::default();
        let mut phases = Vec::new();
        let mut shutdown = std::pin::pin!(shutdown);
        let mut stopping: Option<Instant> = None;
        let mut finished_at: Option<Instant> = None;
        let mut notices = WaitNotices::new(Duration::ZERO);
        loop {
            let now = start.elapsed();
            // Due timers run before waiting again: under continuous traffic (a lockstep
            // simulator answers within microseconds) a timer branch in the select below could
            // otherwise starve behind the always-ready receive branch.
            if self.pilot.poll_timeout().is_some_and(|d| d <= now) {
                self.pilot.handle_timeout(now);
                self.flush(None, &mut latency, &mut on_record, &mut phases, start);
            }
            let deadline = self
                .pilot
                .poll_timeout()
                .map_or(now + Duration::from_millis(100), |d| d.max(now));
            let sleep = tokio::time::sleep_until(tokio::time::Instant::from_std(start + deadline));
            let gcs = self.gcs.clone();
            tokio::select! {
                biased;
                _ = &mut shutdown, if stopping.is_none() => {
                    tracing::info!("shutdown requested: stopping the stream and commanding Hold");
                    self.pilot.shutdown(start.elapsed());
                    stopping = Some(Instant::now());
                    self.flush(None, &mut latency, &mut on_record, &mut phases, start);
                }
                r = self.vehicle.recv() => {
                    let arrived = Instant::now();
                    let inc = r?;
                    self.handle(start.elapsed(), &inc, true);
                    self.flush(Some(arrived), &mut latency, &mut on_record, &mut phases, start);
                }
                r = async { match &gcs { Some(g) => g.recv().await, None => std::future::pending().await } } => {
                    let inc = r?;
                    self.handle(start.elapsed(), &inc, false);
                    self.flush(None, &mut latency, &mut on_record, &mut phases, start);
                }
                _ = sleep => {
                    self.pilot.handle_timeout(start.elapsed());
                    self.flush(None, &mut latency, &mut on_record, &mut phases, start);
                }
            }
            let rejected = || self.pilot.counts().supervisor.rejected();
            if let Some(hint) = notices.poll(self.pilot.phase(), start.elapsed(), rejected) {
                tracing::warn!("{hint}");
            }
            if self.pilot.is_finished() {
                let at = *finished_at.get_or_insert_with(Instant::now);
                if !self.pilot.commands_pending() || at.elapsed() > self.linger {
                    break;
                }
            }
            if let Some(at) = stopping
                && (!self.pilot.commands_pending() || at.elapsed() > self.linger)
            {
                break;
            }
        }
        Ok(FlightReport {
            phase: self.pilot.phase().name().to_string(),
            phases,
            autopilot: self.pilot.autopilot().map(|a| format!("{a:?}")),
            vehicle_mode: self.pilot.vehicle_mode(),
            counts: self.pilot.counts(),
            latency: latency.summary(),
            vehicle_link: LinkSummary::new(&self.vehicle.stats(), self.vehicle_id),
            // The vehicle's frames never arrive on fxtrack's own ground-station link.
            gcs_link: self
                .gcs
                .as_ref()
                .map(|g| LinkSummary::new(&g.stats(), None)),
            persist_errors: std::mem::take(&mut self.persist_errors),
            wall_time: start.elapsed().as_secs_f64(),
        })
    }

    fn handle(&mut self, now: Duration, inc: &Incoming, vehicle_link: bool) {
        // Who the frame speaks for, and where ground-station replies go, is the pilot's
        // policy ([`crate::pilot::policy`]); the shell only reports the socket facts.
        let arrival = Arrival {
            link: if vehicle_link {
                LinkId::Vehicle
            } else {
                LinkId::Gcs
            },
            vehicle_peer_locked: self.vehicle.peer().is_some(),
            from_locked_peer: inc.from_locked_peer,
        };
        let admission = self.pilot.handle_arrival(now, &inc.received, arrival);
        if admission.answer_sender
            && let (Some(g), Some(src)) = (&self.gcs, inc.source)
        {
            g.lock_peer(src);
        }
        while let Some(ev) = self.pilot.poll_event() {
            if let PilotEvent::LockVehicle {
                system_id,
                component_id,
                ..
            } = &ev
            {
                self.vehicle_id = Some((*system_id, *component_id));
                if let Some(src) = inc.source {
                    self.vehicle.lock_peer(src);
                }
                // The pilot's id: the vehicle's with `system_id = 0`, else the configured one.
                let own = self.pilot.system_id();
                self.vehicle.set_system_id(own);
                if let Some(g) = &self.gcs {
                    g.set_system_id(own);
                }
            }
            self.pending_events.push(ev);
        }
    }

    fn flush(
        &mut self,
        arrived: Option<Instant>,
        latency: &mut LatencyHistogram,
        on_record: &mut impl FnMut(LogRecord),
        phases: &mut Vec<(f64, String, String)>,
        start: Instant,
    ) {
        let now = start.elapsed();
        while let Some(tx) = self.pilot.poll_transmit(now) {
            let is_setpoint = matches!(tx.message, Outbound::Setpoint(_));
            self.transmit(&tx);
            if is_setpoint && let Some(t) = arrived {
                latency.record(t.elapsed());
            }
        }
        while let Some(rec) = self.pilot.poll_record() {
            on_record(rec);
        }
        let mut events: Vec<PilotEvent> = self.pending_events.drain(..).collect();
        events.extend(std::iter::from_fn(|| self.pilot.poll_event()));
        for ev in events {
            log_event(&ev);
            match ev {
                PilotEvent::Phase { to, reason, .. } => {
                    phases.push((start.elapsed().as_secs_f64(), to.name().to_string(), reason));
                }
                PilotEvent::ParamChanged { index, value, id } => {
                    if let Some((store, base)) = &mut self.params_store
                        && let Err(e) = store.record(base, index, value)
                    {
                        // The change applies; only its persistence failed. Keep flying.
                        let e = crate::Chain(&e);
                        tracing::error!("{id} = {value} applied but not saved: {e}");
                        self.persist_errors.push(format!("{id}: {e}"));
                    }
                }
                _ => {}
            }
        }
    }

    fn transmit(&self, tx: &Transmit) {
        let links: Vec<&Arc<Link>> = match tx.link {
            Some(LinkId::Vehicle) => vec![&self.vehicle],
            Some(LinkId::Gcs) => self.gcs.iter().collect(),
            None => std::iter::once(&self.vehicle)
                .chain(self.gcs.iter())
                .collect(),
        };
        for link in links {
            if let Err(e) = link.try_send(&tx.message) {
                tracing::warn!("not sent: {}", crate::Chain(&e));
            }
        }
    }
}

fn log_event(ev: &PilotEvent) {
    match ev {
        PilotEvent::LockVehicle {
            autopilot,
            system_id,
            component_id,
        } => {
            tracing::info!(
                "vehicle found: {autopilot:?}, system {system_id}, component {component_id}"
            )
        }
        PilotEvent::Phase { from, to, reason } => {
            tracing::info!("{} -> {}: {reason}", from.name(), to.name())
        }
        PilotEvent::Mode(m) => tracing::info!("vehicle mode: {m}"),
        PilotEvent::VehicleLost => tracing::warn!("vehicle heartbeat lost"),
        PilotEvent::VehicleRediscovered => tracing::warn!("vehicle is back; not re-engaging"),
        PilotEvent::ParamChanged { id, value, .. } => tracing::info!("parameter {id} = {value}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(secs: f64) -> Duration {
        Duration::from_secs_f64(secs)
    }

    #[test]
    fn link_summary_reports_loss_only_for_the_vehicles_stream() {
        let mut st = LinkStats::default();
        for seq in [0u8, 1, 2, 4] {
            st.record_sequence(1, 1, seq);
        }
        // A ground station the autopilot forwards selectively: big gaps, not losses.
        for seq in [0u8, 100, 200] {
            st.record_sequence(255, 190, seq);
        }
        let s = LinkSummary::new(&st, Some((1, 1)));
        assert_eq!(s.lost, Some(1));
        assert_eq!(s.senders.len(), 2);
        let v = s.senders.iter().find(|r| r.vehicle).expect("vehicle row");
        assert_eq!(
            (v.system_id, v.component_id, v.frames, v.sequence_gaps),
            (1, 1, 4, 1)
        );
        let g = s.senders.iter().find(|r| !r.vehicle).expect("gcs row");
        assert_eq!(
            (g.system_id, g.component_id, g.sequence_gaps),
            (255, 190, 198)
        );
        // Unknown vehicle: no loss figure at all rather than the sum of every sender's gaps.
        assert_eq!(LinkSummary::new(&st, None).lost, None);
        // The table reaches the sidecar JSON and back.
        let mut side = crate::flightlog::Sidecar::new(
            crate::flightlog::Source::Fly,
            crate::flightlog::Frame::Ned,
            "pid",
            serde_json::json!({}),
        );
        side.link_senders = s.senders.clone();
        let json = serde_json::to_string(&side).expect("json");
        assert!(json.contains("\"sequence_gaps\":198"), "{json}");
        let back =
            crate::flightlog::Sidecar::from_reader(json.as_bytes(), std::path::Path::new("s.json"))
                .expect("reads back");
        assert_eq!(back.link_senders, s.senders);
    }

    #[test]
    fn wait_hints_come_after_five_seconds_then_every_ten() {
        let mut n = WaitNotices::new(Duration::ZERO);
        assert_eq!(n.poll(Phase::WaitVehicle, s(4.9), || 0), None);
        let first = n
            .poll(Phase::WaitVehicle, s(5.0), || 0)
            .expect("first hint");
        assert!(
            first.contains("no autopilot HEARTBEAT after 5 s"),
            "{first}"
        );
        assert_eq!(n.poll(Phase::WaitVehicle, s(14.9), || 0), None);
        assert!(n.poll(Phase::WaitVehicle, s(15.0), || 0).is_some());
        // A new phase restarts the clock and changes the hint.
        assert_eq!(n.poll(Phase::WaitEstimate, s(16.0), || 0), None);
        assert_eq!(n.poll(Phase::WaitEstimate, s(20.9), || 3), None);
        let est = n
            .poll(Phase::WaitEstimate, s(21.0), || 3)
            .expect("estimate hint");
        assert!(
            est.contains("no valid position estimate after 5 s (3 rejected)"),
            "{est}"
        );
        // Flying phases never get a hint.
        assert_eq!(n.poll(Phase::Tracking, s(22.0), || 0), None);
        assert_eq!(n.poll(Phase::Tracking, s(100.0), || 0), None);
    }
}
