//! MAVLink telemetry logs (`.tlog`), the format MAVProxy, QGroundControl and MAVExplorer write
//! and read: each record is the time it was logged, 8 bytes big-endian microseconds since the
//! Unix epoch, followed by one raw MAVLink frame (v1 or v2, signed or not).
//!
//! * [`create`] starts a writer thread fed through a bounded queue; the [`TlogSink`], which
//!   the links hold as their [frame tap](crate::link::tap::FrameTap), only ever `try_send`s,
//!   so recording never waits on the disk. A record that does not fit in the queue is
//!   dropped and counted ([`TlogSummary::dropped`]).
//! * [`parse`] reads a log with the link's own framer ([`crate::link::frame`]): garbage and a
//!   truncated last record are skipped and counted, never fatal. [`samples`] decodes the
//!   position estimates and position targets with the link's codec.

use std::fs::File;
use std::io::{self, BufWriter, Write as _};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};

use serde::Serialize;

use crate::flightlog::LogError;
use crate::link::codec::{self, LoggedTarget};
use crate::link::frame::{self, Scan};
use crate::link::messages::{Estimate, EstimateSource, Inbound};
use crate::link::stats::Rejected;
use crate::link::tap::FrameTap;

/// Records the queue holds before new ones are dropped (several seconds of a busy link).
pub const QUEUE: usize = 8192;

/// Microseconds since the Unix epoch, now.
pub fn now_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros().min(u128::from(u64::MAX)) as u64)
}

enum Msg {
    Record(u64, Vec<u8>),
    Stop,
}

#[derive(Debug, Default)]
struct Counters {
    queued: AtomicU64,
    dropped: AtomicU64,
}

/// Where the links put the frames they send and receive (cheap to clone).
#[derive(Debug, Clone)]
pub struct TlogSink {
    tx: SyncSender<Msg>,
    counters: Arc<Counters>,
}

impl std::fmt::Debug for Msg {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Msg::Record(t, b) => write!(f, "Record({t}, {} bytes)", b.len()),
            Msg::Stop => f.write_str("Stop"),
        }
    }
}

impl TlogSink {
    /// Queues one raw frame stamped now; never waits (a full queue drops it, counted).
    pub fn record(&self, frame: &[u8]) {
        self.record_at(now_us(), frame);
    }

    /// Queues one raw frame with its time, microseconds since the Unix epoch.
    pub fn record_at(&self, time_us: u64, frame: &[u8]) {
        match self.tx.try_send(Msg::Record(time_us, frame.to_vec())) {
            Ok(()) => self.counters.queued.fetch_add(1, Ordering::Relaxed),
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                self.counters.dropped.fetch_add(1, Ordering::Relaxed)
            }
        };
    }

    /// Records dropped so far (queue full, or the writer gone after an error).
    pub fn dropped(&self) -> u64 {
        self.counters.dropped.load(Ordering::Relaxed)
    }
}

/// A link's tap records into the `.tlog` (see [`crate::link::Link::attach_tap`]).
impl FrameTap for TlogSink {
    fn frame(&self, bytes: &[u8]) {
        self.record(bytes);
    }
}

/// What a recording did.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct TlogSummary {
    /// The file.
    pub path: PathBuf,
    /// Records written.
    pub written: u64,
    /// Records dropped instead of delaying the link.
    pub dropped: u64,
}

/// The writer thread of one `.tlog`.
#[derive(Debug)]
pub struct TlogWriter {
    path: PathBuf,
    tx: SyncSender<Msg>,
    counters: Arc<Counters>,
    thread: std::thread::JoinHandle<io::Result<u64>>,
}

/// Creates `path` and starts its writer thread.
pub fn create(path: &Path) -> Result<(TlogSink, TlogWriter), LogError> {
    let file = File::create(path).map_err(|source| LogError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let (tx, rx) = sync_channel(QUEUE);
    let counters = Arc::new(Counters::default());
    let thread = std::thread::Builder::new()
        .name("tlog-writer".into())
        .spawn(move || write_loop(BufWriter::new(file), &rx))
        .map_err(|source| LogError::Io {
            path: path.to_path_buf(),
            source,
        })?;
    let sink = TlogSink {
        tx: tx.clone(),
        counters: Arc::clone(&counters),
    };
    Ok((
        sink,
        TlogWriter {
            path: path.to_path_buf(),
            tx,
            counters,
            thread,
        },
    ))
}

fn write_loop(mut out: BufWriter<File>, rx: &Receiver<Msg>) -> io::Result<u64> {
    let mut written = 0;
    while let Ok(Msg::Record(t, bytes)) = rx.recv() {
        out.write_all(&t.to_be_bytes())?;
        out.write_all(&bytes)?;
        written += 1;
    }
    out.flush()?;
    out.into_inner().map_err(|e| e.into_error())?.sync_all()?;
    Ok(written)
}

impl TlogWriter {
    /// Writes what is queued, closes the file and says how many records were written and
    /// dropped. Records sent after this are dropped (and counted by their sink).
    pub fn finish(self) -> Result<TlogSummary, LogError> {
        // Blocking here is fine: the writer drains the queue.
        let _ = self.tx.send(Msg::Stop);
        let io_err = |source| LogError::Io {
            path: self.path.clone(),
            source,
        };
        let written = self
            .thread
            .join()
            .map_err(|_| io_err(io::Error::other("the tlog writer thread panicked")))?
            .map_err(io_err)?;
        let queued = self.counters.queued.load(Ordering::Relaxed);
        Ok(TlogSummary {
            path: self.path,
            written,
            // Queued but never written: the writer stopped early.
            dropped: self.counters.dropped.load(Ordering::Relaxed) + queued.saturating_sub(written),
        })
    }
}

/// One record of a parsed log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Record {
    /// When it was logged, microseconds since the Unix epoch.
    pub time_us: u64,
    /// Where its frame lies in the log's bytes.
    pub start: usize,
    /// Frame length.
    pub len: usize,
}

/// A parsed log.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Parsed {
    /// Records with a CRC-valid frame, in file order.
    pub records: Vec<Record>,
    /// Bytes that were not part of a record (garbage, corrupt frames, a truncated tail).
    pub skipped_bytes: u64,
}

/// Splits a log into records. A record is 8 timestamp bytes directly followed by a CRC-valid
/// frame; anything else is skipped byte by byte until the next such pair, and counted.
pub fn parse(bytes: &[u8]) -> Parsed {
    let mut out = Parsed::default();
    let mut rejected = Rejected::default();
    let mut pos = 0usize;
    while pos + 8 < bytes.len() {
        match frame::scan(&bytes[pos + 8..], true, &mut rejected) {
            Scan::Frame { skipped, len } => {
                let ts = pos + skipped;
                let mut stamp = [0u8; 8];
                stamp.copy_from_slice(&bytes[ts..ts + 8]);
                out.skipped_bytes += skipped as u64;
                out.records.push(Record {
                    time_us: u64::from_be_bytes(stamp),
                    start: ts + 8,
                    len,
                });
                pos = ts + 8 + len;
            }
            Scan::Incomplete { .. } | Scan::Exhausted => break,
        }
    }
    out.skipped_bytes += (bytes.len() - pos.min(bytes.len())) as u64;
    out
}

/// A position estimate or target from a log, with who sent it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample<T> {
    /// When it was logged, microseconds since the Unix epoch.
    pub logged_us: u64,
    /// Sender system id.
    pub system_id: u32,
    /// Sender component id.
    pub component_id: u8,
    /// The message.
    pub value: T,
}

/// What a log holds for replay and plots.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Samples {
    /// Frames in the log.
    pub frames: usize,
    /// Bytes skipped while parsing.
    pub skipped_bytes: u64,
    /// LOCAL_POSITION_NED of the sender that sent most of them (the vehicle).
    pub estimates: Vec<Sample<Estimate>>,
    /// Position targets (SET_POSITION_TARGET_LOCAL_NED, POSITION_TARGET_LOCAL_NED).
    pub targets: Vec<Sample<LoggedTarget>>,
}

/// Decodes the estimates and targets of a parsed log.
pub fn samples(bytes: &[u8], parsed: &Parsed) -> Samples {
    let mut estimates = Vec::new();
    let mut targets = Vec::new();
    for r in &parsed.records {
        let Some(f) = frame::frame_at(&bytes[r.start..r.start + r.len]) else {
            continue;
        };
        let sample = |value| Sample {
            logged_us: r.time_us,
            system_id: f.system_id(),
            component_id: f.component_id(),
            value,
        };
        if let Some(t) = codec::decode_logged_target(f.version(), f.message_id(), f.payload()) {
            targets.push(sample(t));
        } else if let Ok(Inbound::Estimate(e)) =
            codec::decode_payload(f.version(), f.message_id(), f.payload())
            && e.source == EstimateSource::LocalPositionNed
        {
            estimates.push(Sample {
                logged_us: r.time_us,
                system_id: f.system_id(),
                component_id: f.component_id(),
                value: e,
            });
        }
    }
    // The vehicle: the sender of most estimates.
    let mut counts = std::collections::BTreeMap::<(u32, u8), usize>::new();
    for e in &estimates {
        *counts.entry((e.system_id, e.component_id)).or_default() += 1;
    }
    if let Some((&vehicle, _)) = counts.iter().max_by_key(|(_, n)| **n) {
        estimates.retain(|e| (e.system_id, e.component_id) == vehicle);
    }
    Samples {
        frames: parsed.records.len(),
        skipped_bytes: parsed.skipped_bytes,
        estimates,
        targets,
    }
}

/// Reads a `.tlog` file: its samples. Unreadable files are errors; corrupt content is not
/// (see [`Samples::skipped_bytes`]); a file with no frame at all is.
pub fn read(path: &Path) -> Result<Samples, LogError> {
    let bytes = std::fs::read(path).map_err(|source| LogError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let parsed = parse(&bytes);
    if parsed.records.is_empty() {
        return Err(LogError::Tlog {
            path: path.to_path_buf(),
            message: format!(
                "no MAVLink frame in {} bytes: not a .tlog (8-byte big-endian microsecond \
                 timestamp before each frame)",
                bytes.len()
            ),
        });
    }
    Ok(samples(&bytes, &parsed))
}

/// Whether `path` names a `.tlog` (by its extension).
pub fn is_tlog(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("tlog"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::codec::{FrameIdentity, encode_frame};
    use crate::link::messages::{AccelSetpoint, CompanionHeartbeat, Outbound, Target};

    fn frame(msg: &Outbound, seq: u8) -> Vec<u8> {
        let id = FrameIdentity {
            system_id: 1,
            component_id: 191,
            sequence: seq,
        };
        encode_frame(msg, id, None)
            .expect("encodes")
            .as_bytes()
            .to_vec()
    }

    fn log() -> Vec<u8> {
        let mut out = Vec::new();
        for i in 0..5u8 {
            let msg = if i % 2 == 0 {
                Outbound::Heartbeat(CompanionHeartbeat { system_status: 4 })
            } else {
                Outbound::Setpoint(AccelSetpoint {
                    target: Target {
                        system: 1,
                        component: 1,
                    },
                    time_boot_ms: u32::from(i) * 20,
                    accel: crate::control::types::Vec3::new(0.5, -0.25, 1.0),
                    yaw: None,
                })
            };
            out.extend_from_slice(&(1_700_000_000_000_000u64 + u64::from(i)).to_be_bytes());
            out.extend_from_slice(&frame(&msg, i));
        }
        out
    }

    #[test]
    fn clean_log_parses_every_record_and_its_setpoints() {
        let bytes = log();
        let p = parse(&bytes);
        assert_eq!(p.records.len(), 5);
        assert_eq!(p.skipped_bytes, 0);
        assert_eq!(p.records[3].time_us, 1_700_000_000_000_003);
        let s = samples(&bytes, &p);
        assert_eq!(s.targets.len(), 2);
        let a = s.targets[0].value.accel.expect("acceleration used");
        assert!((a - crate::control::types::Vec3::new(0.5, -0.25, 1.0)).norm() < 1e-6);
        assert_eq!(s.targets[0].value.position, None);
    }

    #[test]
    fn signed_frames_are_whole_records() {
        let key = crate::link::signing::SigningKey::from_bytes([7; 32]);
        let id = FrameIdentity {
            system_id: 1,
            component_id: 191,
            sequence: 0,
        };
        let sig = crate::link::codec::Signature {
            key: &key,
            link_id: 0,
            timestamp: 1,
        };
        let msg = Outbound::Heartbeat(CompanionHeartbeat { system_status: 4 });
        let signed = encode_frame(&msg, id, Some(sig)).expect("encodes");
        let plain = frame(&msg, 1);
        let mut bytes = 5u64.to_be_bytes().to_vec();
        bytes.extend_from_slice(signed.as_bytes());
        bytes.extend_from_slice(&6u64.to_be_bytes());
        bytes.extend_from_slice(&plain);
        let p = parse(&bytes);
        assert_eq!(p.skipped_bytes, 0);
        assert_eq!(p.records.len(), 2);
        assert_eq!(
            p.records[0].len,
            plain.len() + 13,
            "the signature is part of the frame"
        );
        assert_eq!(p.records[1].time_us, 6);
    }

    #[test]
    fn garbage_and_truncation_are_skipped_and_counted() {
        let clean = log();
        // Garbage between records 2 and 3, and the last record cut short.
        let second_end = {
            let p = parse(&clean);
            p.records[1].start + p.records[1].len
        };
        let mut bytes = clean[..second_end].to_vec();
        bytes.extend_from_slice(&[0xFD, 0x09, 0x00, 0x13, 0x37, 0xAA]);
        bytes.extend_from_slice(&clean[second_end..clean.len() - 3]);
        let p = parse(&bytes);
        assert_eq!(p.records.len(), 4, "{p:?}");
        let last_len = parse(&clean).records[4].len as u64;
        assert_eq!(p.skipped_bytes, 6 + 8 + last_len - 3);
        // Nothing but garbage: no records, every byte skipped.
        let g = parse(&[0xFEu8; 100]);
        assert!(g.records.is_empty());
        assert_eq!(g.skipped_bytes, 100);
        assert_eq!(parse(&[]).skipped_bytes, 0);
    }

    #[test]
    fn writer_round_trips_and_counts_nothing_dropped() {
        let dir = crate::flightlog::testutil::TempDir::new("tlog-writer");
        let path = dir.path().join("x.tlog");
        let (sink, writer) = create(&path).expect("create");
        let f = frame(
            &Outbound::Heartbeat(CompanionHeartbeat { system_status: 3 }),
            0,
        );
        for i in 0..100 {
            sink.record_at(1000 + i, &f);
        }
        let summary = writer.finish().expect("finish");
        assert_eq!((summary.written, summary.dropped), (100, 0));
        // After finish the sink drops, and says so.
        sink.record(&f);
        assert_eq!(sink.dropped(), 1);
        let bytes = std::fs::read(&path).expect("read");
        let p = parse(&bytes);
        assert_eq!(p.records.len(), 100);
        assert_eq!(p.records[99].time_us, 1099);
        assert!(is_tlog(&path));
    }

    proptest::proptest! {
        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..2048)) {
            let p = parse(&bytes);
            let covered: u64 = p.records.iter().map(|r| r.len as u64 + 8).sum();
            proptest::prop_assert_eq!(covered + p.skipped_bytes, bytes.len() as u64);
            let _ = samples(&bytes, &p);
        }

        #[test]
        fn mutated_logs_never_panic(flips in proptest::collection::vec((0usize..400, proptest::num::u8::ANY), 0..20), cut in 0usize..400) {
            let mut bytes = log();
            for (i, b) in flips {
                let n = bytes.len();
                bytes[i % n] = b;
            }
            bytes.truncate(cut.min(bytes.len()));
            let p = parse(&bytes);
            let _ = samples(&bytes, &p);
        }
    }
}
