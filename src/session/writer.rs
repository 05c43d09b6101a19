//! The session's writer: saves accepted parameter changes and writes the flight log on a
//! thread of its own, so neither an fsync nor a slow disk ever stalls the control loop.
//!
//! The control loop hands jobs over a bounded queue and never waits: a job that finds the
//! queue full is dropped and counted, as is every record a failed sink could not take. At
//! the end of a session [`SessionWriter::finish`] closes the queue, lets the thread drain
//! what was accepted, joins it and returns the totals, so nothing accepted is lost and
//! nothing lost goes unreported.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;

use crate::flightlog::LogWriter;
use crate::flightlog::record::LogRecord;
use crate::params::Settings;
use crate::params::store::ParamStore;

/// An error a sink reports.
pub type SinkError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// Where the writer puts the flight log's records.
pub trait RecordSink: Send {
    /// Writes one record.
    fn write(&mut self, record: &LogRecord) -> Result<(), SinkError>;
    /// Flushes and closes the sink after the last record.
    fn finish(self: Box<Self>) -> Result<(), SinkError>;
}

impl<W: std::io::Write + Send> RecordSink for LogWriter<W> {
    fn write(&mut self, record: &LogRecord) -> Result<(), SinkError> {
        LogWriter::write(self, record).map_err(Into::into)
    }

    fn finish(self: Box<Self>) -> Result<(), SinkError> {
        LogWriter::finish(*self).map(drop).map_err(Into::into)
    }
}

impl std::fmt::Debug for dyn RecordSink + '_ {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("RecordSink")
    }
}

/// Records the queue holds at most ([`SessionWriter::spawn`]'s default): about 160 s at
/// 50 Hz, 33 s at 250 Hz, 8 s at 1 kHz. A companion computer's SD card can stall writes for
/// seconds, and a flight must not lose its log to that; the queue's slots are allocated when
/// the flight starts (8,256 slots of 768 bytes: 6.3 MB).
///
/// It was 1,024 (20 s at 50 Hz, 1 s at 1 kHz) until a signed SITL test flight, flown faster
/// than real time on a busy 2-core machine, lost 519 of 3,062 records to a starved writer.
pub const QUEUE_RECORDS: usize = 8192;

/// Room kept for parameter saves beyond the records, so a backlog of records never
/// crowds out a parameter change.
const PARAM_RESERVE: usize = 64;

// Records travel by value: boxing them would allocate once per control step in the loop.
#[allow(clippy::large_enum_variant)]
enum Job {
    Record(LogRecord),
    Param {
        id: &'static str,
        index: usize,
        value: f64,
    },
}

/// What the writer did over a session.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct WriterTotals {
    /// Records written to the sink.
    pub records_written: u64,
    /// Records handed to the writer that never reached the sink (queue full, failed
    /// write, a sink already broken).
    pub records_lost: u64,
    /// Why records were lost, each cause once.
    pub log_errors: Vec<String>,
    /// Parameter changes that could not be saved (`ID: cause`; the change still applies).
    pub persist_errors: Vec<String>,
}

/// What the thread itself counted.
#[derive(Debug, Default)]
struct ThreadTotals {
    written: u64,
    log_errors: Vec<String>,
    persist_errors: Vec<String>,
}

/// The control loop's handle on the writer thread.
#[derive(Debug)]
pub struct SessionWriter {
    tx: Option<SyncSender<Job>>,
    /// Jobs accepted but not yet done (queued or being written).
    in_flight: Arc<AtomicUsize>,
    record_capacity: usize,
    logs: bool,
    persists: bool,
    offered: u64,
    queue_full: u64,
    persist_dropped: Vec<String>,
    thread: Option<JoinHandle<ThreadTotals>>,
}

impl SessionWriter {
    /// Starts the writer thread for `sink` (the flight log, if any) and `params` (the store
    /// of accepted parameter changes and the configuration values they override), with
    /// room for `record_capacity` records in flight.
    pub fn spawn(
        sink: Option<Box<dyn RecordSink>>,
        params: Option<(ParamStore, Settings)>,
        record_capacity: usize,
    ) -> std::io::Result<Self> {
        let record_capacity = record_capacity.max(1);
        let (tx, rx) = sync_channel(record_capacity + PARAM_RESERVE);
        let in_flight = Arc::new(AtomicUsize::new(0));
        let logs = sink.is_some();
        let persists = params.is_some();
        let count = Arc::clone(&in_flight);
        let thread = std::thread::Builder::new()
            .name("fxtrack-writer".into())
            .spawn(move || drain(rx, sink, params, &count))?;
        Ok(Self {
            tx: Some(tx),
            in_flight,
            record_capacity,
            logs,
            persists,
            offered: 0,
            queue_full: 0,
            persist_dropped: Vec::new(),
            thread: Some(thread),
        })
    }

    /// Whether records are wanted (a sink was given): callers can skip cloning them.
    pub fn logs(&self) -> bool {
        self.logs
    }

    /// Queues `record` for the log without waiting; counts it lost if the queue is full.
    pub fn record(&mut self, record: LogRecord) {
        if !self.logs {
            return;
        }
        self.offered += 1;
        if self.in_flight.load(Ordering::Acquire) >= self.record_capacity
            || !self.send(Job::Record(record))
        {
            self.queue_full += 1;
            if self.queue_full == 1 {
                tracing::error!(
                    "flight log: the writer fell behind; records are being dropped (counted \
                     in the summary)"
                );
            }
        }
    }

    /// Queues the save of an accepted change without waiting; a full queue is a persist
    /// error (the change still applies).
    pub fn param_changed(&mut self, id: &'static str, index: usize, value: f64) {
        if !self.persists {
            return;
        }
        let job = Job::Param { id, index, value };
        if !self.send(job) {
            tracing::error!("{id} = {value} applied but not saved: the writer queue is full");
            self.persist_dropped
                .push(format!("{id}: not saved: the writer queue is full"));
        }
    }

    fn send(&self, job: Job) -> bool {
        let Some(tx) = &self.tx else { return false };
        self.in_flight.fetch_add(1, Ordering::AcqRel);
        match tx.try_send(job) {
            Ok(()) => true,
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                self.in_flight.fetch_sub(1, Ordering::AcqRel);
                false
            }
        }
    }

    /// Closes the queue, waits until everything accepted is written and saved, and
    /// returns the totals. Blocks: from async code, call it through `spawn_blocking`.
    pub fn finish(mut self) -> WriterTotals {
        self.tx = None;
        let thread = match self.thread.take().map(JoinHandle::join) {
            Some(Ok(t)) => t,
            Some(Err(_)) => ThreadTotals {
                log_errors: vec!["the writer thread panicked".into()],
                ..ThreadTotals::default()
            },
            None => ThreadTotals::default(),
        };
        let mut log_errors = thread.log_errors;
        if self.queue_full > 0 {
            log_errors.push(format!(
                "{} records dropped: the writer queue was full",
                self.queue_full
            ));
        }
        let mut persist_errors = thread.persist_errors;
        persist_errors.append(&mut self.persist_dropped);
        WriterTotals {
            records_written: thread.written,
            records_lost: self.offered.saturating_sub(thread.written),
            log_errors,
            persist_errors,
        }
    }
}

impl Drop for SessionWriter {
    /// A writer dropped without [`SessionWriter::finish`] still drains its queue.
    fn drop(&mut self) {
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The writer thread: every job in order until the queue closes.
fn drain(
    rx: Receiver<Job>,
    mut sink: Option<Box<dyn RecordSink>>,
    mut params: Option<(ParamStore, Settings)>,
    in_flight: &AtomicUsize,
) -> ThreadTotals {
    let mut totals = ThreadTotals::default();
    // After a failed write the sink is not trusted again (a half-written row would
    // corrupt what follows); later records count as lost.
    let mut broken = false;
    for job in rx {
        match job {
            Job::Record(r) => {
                if let (Some(s), false) = (&mut sink, broken) {
                    match s.write(&r) {
                        Ok(()) => totals.written += 1,
                        Err(e) => {
                            let e = crate::Chain(&*e).to_string();
                            tracing::error!("flight log: {e}; later records are dropped");
                            totals.log_errors.push(format!("write failed: {e}"));
                            broken = true;
                        }
                    }
                }
            }
            Job::Param { id, index, value } => {
                if let Some((store, base)) = &mut params
                    && let Err(e) = store.record(base, index, value)
                {
                    // The change applies; only its persistence failed. Keep flying.
                    let e = crate::Chain(&e);
                    tracing::error!("{id} = {value} applied but not saved: {e}");
                    totals.persist_errors.push(format!("{id}: {e}"));
                }
            }
        }
        in_flight.fetch_sub(1, Ordering::AcqRel);
    }
    if let Some(s) = sink.take()
        && !broken
        && let Err(e) = s.finish()
    {
        let e = crate::Chain(&*e).to_string();
        tracing::error!("flight log: {e}");
        totals.log_errors.push(format!("closing failed: {e}"));
        // Records not flushed by the failed close are not known to be on disk.
        totals.written = 0;
    }
    totals
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flightlog::testutil::synthetic_log;
    use std::sync::Mutex;
    use std::sync::mpsc::{Sender, channel};

    /// Takes `ok` records, then fails every write.
    struct Failing {
        ok: usize,
        seen: Arc<Mutex<Vec<f64>>>,
    }

    impl RecordSink for Failing {
        fn write(&mut self, r: &LogRecord) -> Result<(), SinkError> {
            if self.ok == 0 {
                return Err(
                    std::io::Error::new(std::io::ErrorKind::StorageFull, "disk full").into(),
                );
            }
            self.ok -= 1;
            self.seen.lock().expect("not poisoned").push(r.t);
            Ok(())
        }

        fn finish(self: Box<Self>) -> Result<(), SinkError> {
            Ok(())
        }
    }

    #[test]
    fn a_failing_sink_reports_every_lost_record() {
        let seen = Arc::new(Mutex::new(Vec::new()));
        let sink = Failing {
            ok: 3,
            seen: Arc::clone(&seen),
        };
        let mut w = SessionWriter::spawn(Some(Box::new(sink)), None, 1000).expect("spawns");
        for r in synthetic_log(10, 0.01, 1.0, 1) {
            w.record(r);
        }
        let t = w.finish();
        assert_eq!(t.records_written, 3);
        assert_eq!(t.records_lost, 7);
        assert_eq!(t.log_errors.len(), 1, "{:?}", t.log_errors);
        assert!(t.log_errors[0].contains("disk full"), "{:?}", t.log_errors);
        assert_eq!(seen.lock().expect("not poisoned").len(), 3);
    }

    /// Blocks its first write until released, then takes everything.
    struct Gated {
        gate: Option<Receiver<()>>,
        started: Sender<()>,
        written: Arc<Mutex<Vec<f64>>>,
    }

    impl RecordSink for Gated {
        fn write(&mut self, r: &LogRecord) -> Result<(), SinkError> {
            if let Some(g) = self.gate.take() {
                let _ = self.started.send(());
                let _ = g.recv();
            }
            self.written.lock().expect("not poisoned").push(r.t);
            Ok(())
        }

        fn finish(self: Box<Self>) -> Result<(), SinkError> {
            Ok(())
        }
    }

    #[test]
    fn a_full_queue_drops_and_counts_and_keeps_what_it_accepted() {
        let (release, gate) = channel();
        let (started_tx, started) = channel();
        let written = Arc::new(Mutex::new(Vec::new()));
        let sink = Gated {
            gate: Some(gate),
            started: started_tx,
            written: Arc::clone(&written),
        };
        let mut w = SessionWriter::spawn(Some(Box::new(sink)), None, 4).expect("spawns");
        let recs = synthetic_log(10, 0.01, 1.0, 1);
        w.record(recs[0].clone());
        started.recv().expect("the writer took the first record");
        // The first is being written: three more fit, the other six are dropped.
        for r in &recs[1..] {
            w.record(r.clone());
        }
        release.send(()).expect("writer waits");
        let t = w.finish();
        assert_eq!((t.records_written, t.records_lost), (4, 6));
        assert!(
            t.log_errors.iter().any(|e| e.contains("6 records dropped")),
            "{:?}",
            t.log_errors
        );
        // The accepted ones, in order.
        let ts: Vec<f64> = recs[..4].iter().map(|r| r.t).collect();
        assert_eq!(*written.lock().expect("not poisoned"), ts);
    }

    #[test]
    fn parameter_saves_are_done_before_finish_returns() {
        let dir = crate::flightlog::testutil::TempDir::new("writer-params");
        let path = dir.path().join("params.toml");
        let base = Settings::default();
        let loaded = ParamStore::load(&path, &base).expect("loads");
        let mut w = SessionWriter::spawn(None, Some((loaded.store, base)), 4).expect("spawns");
        let (index, _) = crate::params::table::by_id("FXT_RETRY_N").expect("known id");
        assert_ne!(base.value(index), Some(9.0));
        w.param_changed("FXT_RETRY_N", index, 9.0);
        let t = w.finish();
        assert!(t.persist_errors.is_empty(), "{:?}", t.persist_errors);
        let text = std::fs::read_to_string(&path).expect("saved");
        assert!(text.contains("FXT_RETRY_N = 9"), "{text}");

        // A store that cannot be written: the error is reported, never silent.
        let sub = dir.path().join("sub");
        std::fs::create_dir(&sub).expect("mkdir");
        let loaded = ParamStore::load(sub.join("params.toml"), &base).expect("loads empty");
        // The directory is replaced by a file after loading: the save cannot succeed.
        std::fs::remove_dir(&sub).expect("rmdir");
        std::fs::write(&sub, b"x").expect("write");
        let mut w = SessionWriter::spawn(None, Some((loaded.store, base)), 4).expect("spawns");
        w.param_changed("FXT_RETRY_N", index, 9.0);
        let t = w.finish();
        assert_eq!(t.persist_errors.len(), 1, "{:?}", t.persist_errors);
        assert!(
            t.persist_errors[0].starts_with("FXT_RETRY_N: "),
            "{:?}",
            t.persist_errors
        );
    }
}
