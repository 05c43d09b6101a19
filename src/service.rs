//! The thin tokio shell around the sans-IO [`Pilot`]: owns the links, moves frames in and
//! out, ticks the pilot's timers, measures latency, and stops on an injectable shutdown
//! future (Ctrl-C in the binary, a channel in tests).

use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::flightlog::record::LogRecord;
use crate::link::messages::{LinkId, Outbound, Severity, Transmit};
use crate::link::signing::SigningConfig;
use crate::link::{Endpoint, Incoming, Link, LinkConfig, LinkError};
use crate::params::Settings;
use crate::params::store::ParamStore;
use crate::pilot::{Arrival, Pilot, PilotConfig, PilotEvent};
pub use crate::session::{
    FlightReport, LatencyHistogram, LatencySummary, LinkSummary, RecordSink, WaitNotices,
};
use crate::session::{SessionWriter, WriterTotals, writer::QUEUE_RECORDS};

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
    /// The writer thread (flight log, parameter saves) could not be started.
    #[error("starting the log writer")]
    Writer(#[source] std::io::Error),
}

/// What a run keeps besides the service: its clock, the latency and phase history, and
/// the writer.
struct Books {
    start: Instant,
    latency: LatencyHistogram,
    phases: Vec<(f64, crate::vehicle::Phase, String)>,
    writer: SessionWriter,
    /// The pilot's notices and the autopilot's configuration, for the report.
    notices: Vec<String>,
    autopilot_config: Option<crate::vehicle::AutopilotConfig>,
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
    /// Where the writer thread puts the flight log's records.
    log_sink: Option<Box<dyn RecordSink>>,
    /// The autopilot's (system, component), once identified.
    vehicle_id: Option<(u8, u8)>,
    /// Where the vehicle link connects or listens (for [`Service::waiting_line`]).
    vehicle_endpoint: Endpoint,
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
        let mut pilot = Pilot::new(pilot_cfg)?;
        pilot.set_has_gcs(gcs.is_some());
        Ok(Self {
            vehicle,
            gcs,
            pilot,
            linger: cfg.linger,
            pending_events: Vec::new(),
            params_store: cfg.params_store,
            log_sink: None,
            vehicle_id: None,
            vehicle_endpoint: cfg.vehicle.clone(),
        })
    }

    /// The budget of paced traffic (everything but setpoints, heartbeats and TIMESYNC
    /// answers) on `link`, `None` for unpaced; see [`crate::pilot::outbox`].
    pub fn set_link_budget(&mut self, link: LinkId, budget: Option<crate::pilot::LinkBudget>) {
        self.pilot.set_link_budget(link, budget);
    }

    /// Which estimate stream flies the vehicle; see [`crate::pilot::estimates`].
    pub fn set_estimate_choice(&mut self, choice: crate::pilot::estimates::EstimateChoice) {
        self.pilot.set_estimate_choice(choice);
    }

    /// Records every frame sent and received on every link into `sink` (a `.tlog`).
    pub fn record_tlog(&self, sink: &crate::flightlog::tlog::TlogSink) {
        self.vehicle.attach_tap(std::sync::Arc::new(sink.clone()));
        if let Some(g) = &self.gcs {
            g.attach_tap(std::sync::Arc::new(sink.clone()));
        }
    }

    /// Writes the flight log's records to `sink`, on the session's writer thread (never
    /// from the control loop); what it could not write is counted in the report.
    pub fn log_to(&mut self, sink: Box<dyn RecordSink>) {
        self.log_sink = Some(sink);
    }

    /// The vehicle link's local address (for tests binding port 0).
    pub fn vehicle_addr(&self) -> Option<SocketAddr> {
        self.vehicle.local_addr()
    }

    /// What to tell the user once the links are open: where fxtrack listens, sends or is
    /// connected, and that it waits for the vehicle ([`crate::session::wait_notices::waiting_line`]).
    pub fn waiting_line(&self) -> String {
        crate::session::wait_notices::waiting_line(&self.vehicle_endpoint, self.vehicle_addr())
    }

    /// The ground-station link's local address.
    pub fn gcs_addr(&self) -> Option<SocketAddr> {
        self.gcs.as_ref().and_then(|g| g.local_addr())
    }

    /// Runs until the session ends or `shutdown` completes. Every log record goes to
    /// `on_record` as it is produced (in the control loop: keep it cheap), and to the
    /// [`log_to`](Self::log_to) sink through the writer thread, which also saves accepted
    /// parameter changes. The writer is drained and joined before this returns, also when a
    /// link fails.
    pub async fn run(
        mut self,
        shutdown: impl Future<Output = ()>,
        mut on_record: impl FnMut(LogRecord),
    ) -> Result<FlightReport, ServiceError> {
        let writer = SessionWriter::spawn(
            self.log_sink.take(),
            self.params_store.take(),
            QUEUE_RECORDS,
        )
        .map_err(ServiceError::Writer)?;
        let mut books = Books {
            start: Instant::now(),
            latency: LatencyHistogram::default(),
            phases: Vec::new(),
            writer,
            notices: Vec::new(),
            autopilot_config: None,
        };
        let outcome = self.run_loop(shutdown, &mut on_record, &mut books).await;
        let Books {
            start,
            latency,
            phases,
            writer,
            notices,
            autopilot_config,
        } = books;
        let totals = match tokio::task::spawn_blocking(move || writer.finish()).await {
            Ok(t) => t,
            Err(e) => WriterTotals {
                log_errors: vec![format!("the log writer did not finish: {e}")],
                ..WriterTotals::default()
            },
        };
        outcome?;
        Ok(FlightReport {
            phase: self.pilot.phase(),
            phases,
            autopilot: self.pilot.autopilot().map(|a| format!("{a:?}")),
            vehicle_mode: self.pilot.vehicle_mode(),
            estimate_source: self
                .pilot
                .estimate_source()
                .map(|(source, why)| format!("{source} ({why})")),
            counts: self.pilot.counts(),
            latency: latency.summary(),
            vehicle_link: LinkSummary::new(&self.vehicle.stats(), self.vehicle_id),
            // The vehicle's frames never arrive on fxtrack's own ground-station link.
            gcs_link: self
                .gcs
                .as_ref()
                .map(|g| LinkSummary::new(&g.stats(), None)),
            persist_errors: totals.persist_errors,
            log_records_written: totals.records_written,
            log_records_lost: totals.records_lost,
            log_errors: totals.log_errors,
            wall_time: start.elapsed().as_secs_f64(),
            notices,
            autopilot_config,
        })
    }

    async fn run_loop(
        &mut self,
        shutdown: impl Future<Output = ()>,
        on_record: &mut impl FnMut(LogRecord),
        books: &mut Books,
    ) -> Result<(), ServiceError> {
        let start = books.start;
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
                self.flush(None, on_record, books);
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
                    self.flush(None, on_record, books);
                }
                r = self.vehicle.recv() => {
                    let arrived = Instant::now();
                    let inc = r?;
                    self.handle(start.elapsed(), &inc, true);
                    self.flush(Some(arrived), on_record, books);
                }
                r = async { match &gcs { Some(g) => g.recv().await, None => std::future::pending().await } } => {
                    let inc = r?;
                    self.handle(start.elapsed(), &inc, false);
                    self.flush(None, on_record, books);
                }
                _ = sleep => {
                    self.pilot.handle_timeout(start.elapsed());
                    self.flush(None, on_record, books);
                }
            }
            let rejected = || self.pilot.counts().supervisor.rejected();
            if let Some(hint) = notices.poll(self.pilot.phase(), start.elapsed(), rejected) {
                tracing::warn!("{hint}");
            }
            if self.pilot.is_finished() {
                let at = *finished_at.get_or_insert_with(Instant::now);
                if !self.pilot.commands_pending() || at.elapsed() > self.linger {
                    return Ok(());
                }
            }
            if let Some(at) = stopping
                && (!self.pilot.commands_pending() || at.elapsed() > self.linger)
            {
                return Ok(());
            }
        }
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
        on_record: &mut impl FnMut(LogRecord),
        books: &mut Books,
    ) {
        let now = books.start.elapsed();
        while let Some(tx) = self.pilot.poll_transmit(now) {
            let is_setpoint = matches!(tx.message, Outbound::Setpoint(_));
            self.transmit(&tx);
            if is_setpoint && let Some(t) = arrived {
                books.latency.record(t.elapsed());
            }
        }
        while let Some(rec) = self.pilot.poll_record() {
            if books.writer.logs() {
                books.writer.record(rec.clone());
            }
            on_record(rec);
        }
        let mut events: Vec<PilotEvent> = self.pending_events.drain(..).collect();
        events.extend(std::iter::from_fn(|| self.pilot.poll_event()));
        for ev in events {
            log_event(&ev);
            match ev {
                PilotEvent::Phase { to, reason, .. } => {
                    let at = books.start.elapsed().as_secs_f64();
                    books.phases.push((at, to, reason));
                }
                // Saved on the writer thread: an fsync never stalls the control loop.
                PilotEvent::ParamChanged { index, value, id } => {
                    books.writer.param_changed(id, index, value);
                }
                PilotEvent::Notice { text, .. } => books.notices.push(text),
                PilotEvent::AutopilotConfig(c) => books.autopilot_config = Some(c),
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
        PilotEvent::Notice { severity, text } => match severity {
            Severity::Emergency | Severity::Alert | Severity::Critical | Severity::Error => {
                tracing::error!("{text}")
            }
            Severity::Warning => tracing::warn!("{text}"),
            _ => tracing::info!("{text}"),
        },
        PilotEvent::VehicleLost => tracing::warn!("vehicle heartbeat lost"),
        PilotEvent::VehicleRediscovered => tracing::warn!("vehicle is back; not re-engaging"),
        PilotEvent::ParamChanged { id, value, .. } => tracing::info!("parameter {id} = {value}"),
        PilotEvent::EstimateSource { source, reason } => {
            tracing::info!("estimates from {source} ({reason})")
        }
        PilotEvent::AutopilotConfig(c) if c.missing.is_empty() => {
            tracing::info!("autopilot configuration: {}", c.summary())
        }
        PilotEvent::AutopilotConfig(c) => {
            tracing::warn!("autopilot configuration: {}", c.summary())
        }
    }
}
