//! Outgoing signing timestamps: the wall clock in signing units and a store that keeps them
//! strictly increasing across restarts, persisted ahead of use by a background thread.
//!
//! The 48-bit timestamp (10 µs units since 2015-01-01 00:00:00 UTC) of every signed frame must
//! be strictly greater than the previous one of the same stream, across restarts and even if
//! the wall clock is set back, or the vehicle drops our frames as replays.
//! [`TimestampStore`] hands out `max(wall clock, last + 1)` and keeps a *reservation* on disk
//! (`<key>.timestamp`, decimal): every timestamp it hands out is at most the persisted value,
//! and on start it begins at `max(wall clock, persisted + 1)`. The reservation is renewed
//! [`RESERVATION`] ahead by a background thread when half of it has been used, so the send
//! path does no file IO per frame; only if the wall clock jumps past the reservation (or
//! renewal keeps failing) does `next` write synchronously. On a clean shutdown the file is
//! rewritten with the last used value + 1, so a quick restart does not jump ahead.
//!
//! The reservation is kept short (10 s, not the 60 s one might pick) on purpose: after a
//! crash and quick restart our timestamps run ahead of the wall clock by at most that much,
//! and a signed frame from the future drags the receiver's notion of time forward, which can
//! make it reject other, correctly timed streams as more than 60 s old.

use std::fmt;
use std::fs;
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use crate::atomic_file::{Access, write_atomic};
use crate::link::signing::SigningError;

/// Seconds from the unix epoch to 2015-01-01 00:00:00 UTC, the signing epoch.
const SIGNING_EPOCH_UNIX_S: u64 = 1_420_070_400;

/// Timestamps are 48-bit.
pub const MAX_TIMESTAMP: u64 = (1 << 48) - 1;

/// Timestamp ticks (10 µs) per second.
pub const TICKS_PER_SECOND: u64 = 100_000;

/// How far ahead of use outgoing timestamps are reserved on disk (see the module doc).
pub const RESERVATION: Duration = Duration::from_secs(10);

/// Converts a wall-clock time to a signing timestamp (10 µs units since 2015-01-01), 0 if the
/// clock is before 2015.
pub fn timestamp_from(time: SystemTime) -> u64 {
    let us = time
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_micros())
        .saturating_sub(u128::from(SIGNING_EPOCH_UNIX_S) * 1_000_000);
    u64::try_from(us / 10)
        .unwrap_or(u64::MAX)
        .min(MAX_TIMESTAMP)
}

/// The wall clock as a signing timestamp.
pub fn timestamp_now() -> u64 {
    timestamp_from(SystemTime::now())
}

/// The shared, file-backed part of a [`TimestampStore`].
struct Persister {
    path: PathBuf,
    /// Highest value known to be on disk; timestamps up to it may be used.
    confirmed: AtomicU64,
    /// A background renewal is running.
    in_flight: AtomicBool,
    /// Serialises writers and remembers the largest value written, so that a slow
    /// background write can never replace a larger value written after it.
    written: Mutex<u64>,
}

impl Persister {
    /// Writes `max(value, largest written so far)` durably; returns the value on disk.
    fn persist(&self, value: u64) -> Result<u64, SigningError> {
        let mut written = lock(&self.written);
        let value = value.max(*written);
        write_atomically(&self.path, value).map_err(|source| SigningError::TimestampIo {
            path: self.path.clone(),
            source,
        })?;
        *written = value;
        self.confirmed.fetch_max(value, Ordering::AcqRel);
        Ok(value)
    }
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // The guarded data stays consistent even if a holder panicked (plain integers).
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

fn write_atomically(path: &Path, value: u64) -> io::Result<()> {
    write_atomic(path, Access::OwnerOnly, |file| writeln!(file, "{value}"))
}

/// Strictly increasing outgoing signing timestamps that survive restarts (see the module doc).
///
/// Shared (`Arc`) by every link that signs with the same key and identity, so that one
/// `(system, component)` never reuses a timestamp across links.
pub struct TimestampStore {
    persister: Arc<Persister>,
    /// The last timestamp handed out.
    last: Mutex<u64>,
    /// Reservation length in ticks.
    block: u64,
    pending: Mutex<Option<JoinHandle<()>>>,
}

impl fmt::Debug for TimestampStore {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("TimestampStore")
            .field("path", &self.persister.path)
            .field("last", &*lock(&self.last))
            .field(
                "confirmed",
                &self.persister.confirmed.load(Ordering::Acquire),
            )
            .finish()
    }
}

impl TimestampStore {
    /// The conventional timestamp file for a key file: `<key>.timestamp`.
    pub fn path_for_key(key_path: &Path) -> PathBuf {
        let mut p = key_path.as_os_str().to_owned();
        p.push(".timestamp");
        PathBuf::from(p)
    }

    /// Opens (or creates) the timestamp file and reserves the first block synchronously.
    /// `wall_now` is the current wall clock as a signing timestamp ([`timestamp_now`]).
    pub fn open(path: impl Into<PathBuf>, wall_now: u64) -> Result<Self, SigningError> {
        Self::open_with_block(path.into(), wall_now, RESERVATION)
    }

    fn open_with_block(
        path: PathBuf,
        wall_now: u64,
        block: Duration,
    ) -> Result<Self, SigningError> {
        let block = u64::try_from(block.as_micros() / 10)
            .unwrap_or(u64::MAX)
            .max(2);
        let persisted = match fs::read_to_string(&path) {
            Ok(text) => text
                .trim()
                .parse::<u64>()
                .map_err(|_| SigningError::TimestampCorrupt { path: path.clone() })?,
            Err(e) if e.kind() == io::ErrorKind::NotFound => 0,
            Err(source) => return Err(SigningError::TimestampIo { path, source }),
        };
        let start = wall_now.max(persisted.saturating_add(1));
        if start > MAX_TIMESTAMP {
            return Err(SigningError::TimestampExhausted);
        }
        let persister = Arc::new(Persister {
            path,
            confirmed: AtomicU64::new(0),
            in_flight: AtomicBool::new(false),
            written: Mutex::new(persisted),
        });
        persister.persist(start.saturating_add(block).min(MAX_TIMESTAMP))?;
        Ok(Self {
            persister,
            last: Mutex::new(start - 1),
            block,
            pending: Mutex::new(None),
        })
    }

    /// The timestamp file.
    pub fn path(&self) -> &Path {
        &self.persister.path
    }

    /// The next outgoing timestamp: `max(wall_now, last + 1)`, never beyond what is on disk.
    pub fn next(&self, wall_now: u64) -> Result<u64, SigningError> {
        let mut last = lock(&self.last);
        let ts = wall_now.max(last.saturating_add(1));
        if ts > MAX_TIMESTAMP {
            return Err(SigningError::TimestampExhausted);
        }
        let confirmed = self.persister.confirmed.load(Ordering::Acquire);
        let target = ts.saturating_add(self.block).min(MAX_TIMESTAMP);
        if ts > confirmed {
            // The clock jumped past the reservation or renewals failed: write now.
            self.persister.persist(target)?;
        } else if ts.saturating_add(self.block / 2) >= confirmed
            && !self.persister.in_flight.swap(true, Ordering::AcqRel)
        {
            self.renew_in_background(target);
        }
        *last = ts;
        Ok(ts)
    }

    fn renew_in_background(&self, target: u64) {
        let persister = Arc::clone(&self.persister);
        let spawned = std::thread::Builder::new()
            .name("fxtrack-sign-ts".into())
            .spawn(move || {
                if let Err(e) = persister.persist(target) {
                    tracing::warn!(error = %e, "renewing the signing timestamp reservation failed");
                }
                persister.in_flight.store(false, Ordering::Release);
            });
        match spawned {
            Ok(handle) => {
                if let Some(old) = lock(&self.pending).replace(handle) {
                    // It already cleared `in_flight`, so it has finished or is about to.
                    let _ = old.join();
                }
            }
            Err(e) => {
                self.persister.in_flight.store(false, Ordering::Release);
                tracing::warn!(error = %e, "cannot start the signing timestamp renewal thread");
            }
        }
    }

    /// Waits for a background renewal, if one is running.
    pub(crate) fn join_pending(&self) {
        if let Some(handle) = lock(&self.pending).take() {
            let _ = handle.join();
        }
    }
}

impl Drop for TimestampStore {
    fn drop(&mut self) {
        self.join_pending();
        // Every timestamp handed out is <= last, so last + 1 is a safe, tighter floor for the
        // next start than the reservation.
        let last = *lock(&self.last);
        if let Err(e) = write_atomically(&self.persister.path, last.saturating_add(1)) {
            tracing::warn!(error = %e, "saving the last signing timestamp failed");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_dir(name: &str) -> PathBuf {
        crate::link::fixtures::temp_dir(&format!("signing-{name}"))
    }

    #[test]
    fn timestamps_strictly_increase_with_a_stuck_clock() {
        let dir = temp_dir("mono");
        let store = TimestampStore::open(dir.join("t"), 5_000).expect("store");
        let mut prev = 0;
        for _ in 0..1000 {
            let ts = store.next(5_000).expect("ts");
            assert!(ts > prev);
            prev = ts;
        }
        assert!(prev >= 5_000 + 999);
        drop(store);
        let _ = fs::remove_dir_all(dir);
    }

    #[test]
    fn restart_never_goes_backwards_even_with_the_clock_set_back() {
        let dir = temp_dir("restart");
        let path = dir.join("k.timestamp");
        let t0 = 300_000_000_000; // 2015 + ~35 days, in ticks
        let store = TimestampStore::open(&path, t0).expect("store");
        let mut issued = Vec::new();
        for i in 0..50 {
            issued.push(store.next(t0 + i).expect("ts"));
        }
        let max_issued = *issued.iter().max().expect("some");
        // A crash: no clean shutdown write (forget the store so Drop does not run).
        std::mem::forget(store);
        let on_disk: u64 = fs::read_to_string(&path)
            .expect("file")
            .trim()
            .parse()
            .expect("num");
        assert!(
            on_disk >= max_issued,
            "the reservation covers every issued timestamp"
        );

        // Clock set back by an hour.
        let back = t0 - 3600 * TICKS_PER_SECOND;
        let store = TimestampStore::open(&path, back).expect("reopen");
        let first = store.next(back).expect("ts");
        assert!(first > max_issued, "{first} <= {max_issued}");
        let second = store.next(back).expect("ts");
        assert!(second > first);

        // Clean shutdown writes last + 1, and the next start continues above it.
        drop(store);
        let on_disk: u64 = fs::read_to_string(&path)
            .expect("file")
            .trim()
            .parse()
            .expect("num");
        assert_eq!(on_disk, second + 1);
        let store = TimestampStore::open(&path, back).expect("reopen");
        assert!(store.next(back).expect("ts") > second);
        drop(store);
        let _ = fs::remove_dir_all(dir);
    }

    #[test]
    fn reservation_is_renewed_before_it_runs_out() {
        let dir = temp_dir("renew");
        let path = dir.join("t");
        let block = Duration::from_secs(1);
        let ticks = TICKS_PER_SECOND;
        let store = TimestampStore::open_with_block(path.clone(), 1_000, block).expect("store");
        let read = || -> u64 {
            fs::read_to_string(&path)
                .expect("f")
                .trim()
                .parse()
                .expect("n")
        };
        assert_eq!(read(), 1_000 + ticks);
        // Just before half the block: no renewal yet.
        store.next(1_000 + ticks / 2 - 10).expect("ts");
        store.join_pending();
        assert_eq!(read(), 1_000 + ticks);
        // Past half: a background renewal a block ahead of the current timestamp.
        let ts = store.next(1_000 + ticks / 2 + 10).expect("ts");
        store.join_pending();
        assert_eq!(read(), ts + ticks);
        // A forward clock jump past the reservation is written before the timestamp is used.
        let jump = 1_000 + 100 * ticks;
        let ts = store.next(jump).expect("ts");
        assert_eq!(ts, jump);
        assert!(read() >= jump, "persisted synchronously");
        drop(store);
        let _ = fs::remove_dir_all(dir);
    }

    #[test]
    fn corrupt_timestamp_file_is_an_error() {
        let dir = temp_dir("corrupt");
        let path = dir.join("t");
        fs::write(&path, "not a number").expect("write");
        assert!(matches!(
            TimestampStore::open(&path, 1),
            Err(SigningError::TimestampCorrupt { .. })
        ));
        let _ = fs::remove_dir_all(dir);
    }

    #[test]
    fn wall_clock_conversion() {
        let epoch = UNIX_EPOCH + Duration::from_secs(SIGNING_EPOCH_UNIX_S);
        assert_eq!(timestamp_from(epoch), 0);
        assert_eq!(
            timestamp_from(epoch + Duration::from_secs(1)),
            TICKS_PER_SECOND
        );
        assert_eq!(timestamp_from(UNIX_EPOCH), 0, "before 2015 saturates at 0");
    }
}
