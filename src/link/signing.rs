//! MAVLink 2 message signing: the secret key, outgoing timestamps that survive restarts, and
//! verification of inbound signatures.
//!
//! # Key file
//!
//! [`SigningKey::from_file`] reads either exactly 32 raw bytes, or 64 hexadecimal digits
//! (either case) optionally followed by one `\n` or `\r\n`. Anything else is refused, and so is
//! a file that group or others may read or write (unix mode `& 0o077 != 0`): run
//! `chmod 600 <key>`. The key never appears in `Debug` output, error messages or logs.
//!
//! # Outgoing timestamps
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
//!
//! # Inbound policy (applied by the transport)
//!
//! * A frame with a valid signature whose timestamp is newer than the last one of its
//!   `(link id, system, component)` stream is delivered with `Header::signed = true`. A new
//!   stream is accepted unless its timestamp is more than 60 s behind the receiver's clock
//!   (the max of the wall clock and the newest valid timestamp seen), as the MAVLink spec
//!   says.
//! * A bad signature, a replayed timestamp or a too-old new stream: dropped and counted
//!   (`bad_signature`, `replayed`), never delivered.
//! * Unsigned frames (and every MAVLink 1 frame, which cannot be signed): delivered with
//!   `signed = false` when the link's `accept_unsigned` is set, so the layers above decide
//!   which of them to act on (for example telemetry yes, commands no); dropped and counted
//!   (`unsigned_dropped`) when it is not.
//! * Without a key configured, every frame is delivered with `signed = false`, including
//!   frames that carry a signature nobody can check (counted as `signed_unverified`).
//! * `SETUP_SIGNING` is decoded and handed up like any other message; whether to accept a new
//!   key is the upper layers' decision, not the transport's.

use std::collections::HashMap;
use std::fmt;
use std::fs::{self, File};
use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use mavlink::MAVLinkV2MessageRaw;
use mavlink::consts::MAX_FRAME_SIZE;
use mavlink::consts::v2::{SIGNATURE_TIMESTAMP_SIZE, SIGNATURE_VALUE_SIZE};

use crate::atomic_file::{Access, write_atomic};

/// Seconds from the unix epoch to 2015-01-01 00:00:00 UTC, the signing epoch.
const SIGNING_EPOCH_UNIX_S: u64 = 1_420_070_400;

/// Timestamps are 48-bit.
pub const MAX_TIMESTAMP: u64 = (1 << 48) - 1;

/// Timestamp ticks (10 µs) per second.
pub const TICKS_PER_SECOND: u64 = 100_000;

/// How far ahead of use outgoing timestamps are reserved on disk (see the module doc).
pub const RESERVATION: Duration = Duration::from_secs(10);

/// A new inbound stream more than this far behind the receiver's clock is refused (MAVLink
/// spec: one minute), in timestamp ticks.
pub const NEW_STREAM_WINDOW: u64 = 60 * TICKS_PER_SECOND;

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

/// Why signing could not be set up or continue.
#[derive(Debug, thiserror::Error)]
pub enum SigningError {
    /// The key file could not be opened or read.
    #[error("cannot read signing key {}", path.display())]
    ReadKey {
        /// The key file.
        path: PathBuf,
        /// The IO error.
        source: io::Error,
    },
    /// The key file is not a regular file.
    #[error("signing key {} is not a regular file", path.display())]
    NotAFile {
        /// The key file.
        path: PathBuf,
    },
    /// The key file is accessible to group or others.
    #[error(
        "signing key {} is readable or writable by group or others (mode {mode:03o}); \
         run `chmod 600 {}`",
        path.display(),
        path.display()
    )]
    Permissions {
        /// The key file.
        path: PathBuf,
        /// Its permission bits.
        mode: u32,
    },
    /// The key file has the wrong size or is not hexadecimal.
    #[error(
        "signing key {} must hold exactly 32 raw bytes, or 64 hex digits with an optional \
         trailing newline (found {len} bytes{})",
        path.display(),
        if *not_hex { " that are not 64 hex digits" } else { "" }
    )]
    Format {
        /// The key file.
        path: PathBuf,
        /// Its length in bytes (at most the first 128 are read).
        len: usize,
        /// The length fitted the hex form but the content was not hex.
        not_hex: bool,
    },
    /// The timestamp file could not be read or written.
    #[error("signing timestamp file {}", path.display())]
    TimestampIo {
        /// The timestamp file.
        path: PathBuf,
        /// The IO error.
        source: io::Error,
    },
    /// The timestamp file does not hold a decimal number.
    #[error(
        "signing timestamp file {} is corrupt (expected one decimal number); fix or remove it \
         knowing that removing it lets timestamps go backwards if the clock is behind",
        path.display()
    )]
    TimestampCorrupt {
        /// The timestamp file.
        path: PathBuf,
    },
    /// 48 bits of timestamp are used up (year 2104, or a corrupt clock).
    #[error("signing timestamps exhausted the 48-bit range")]
    TimestampExhausted,
}

/// A 32-byte MAVLink 2 signing key. Never printed: `Debug` shows `SigningKey(<redacted>)`.
pub struct SigningKey([u8; 32]);

impl SigningKey {
    /// Wraps raw key bytes.
    pub fn from_bytes(bytes: [u8; 32]) -> Self {
        Self(bytes)
    }

    /// Reads a key file (32 raw bytes or 64 hex digits, see the module doc), refusing files
    /// that group or others can access.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self, SigningError> {
        let path = path.as_ref();
        let read_err = |source| SigningError::ReadKey {
            path: path.to_owned(),
            source,
        };
        let file = File::open(path).map_err(read_err)?;
        let meta = file.metadata().map_err(read_err)?;
        if !meta.is_file() {
            return Err(SigningError::NotAFile {
                path: path.to_owned(),
            });
        }
        check_private(path, &meta)?;
        let mut content = Vec::with_capacity(128);
        file.take(128).read_to_end(&mut content).map_err(read_err)?;
        let key = parse_key(&content);
        // Do not leave key material behind in the heap.
        content.fill(0);
        key.ok_or_else(|| SigningError::Format {
            path: path.to_owned(),
            len: content.len(),
            not_hex: (64..=66).contains(&content.len()),
        })
        .map(Self)
    }

    pub(crate) fn as_bytes(&self) -> &[u8; 32] {
        &self.0
    }
}

impl fmt::Debug for SigningKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("SigningKey(<redacted>)")
    }
}

impl Drop for SigningKey {
    fn drop(&mut self) {
        // Best effort without unsafe: black_box keeps the store from being optimised away.
        self.0 = [0; 32];
        std::hint::black_box(&self.0);
    }
}

#[cfg(unix)]
fn check_private(path: &Path, meta: &fs::Metadata) -> Result<(), SigningError> {
    use std::os::unix::fs::PermissionsExt;
    let mode = meta.permissions().mode() & 0o777;
    if mode & 0o077 != 0 {
        return Err(SigningError::Permissions {
            path: path.to_owned(),
            mode,
        });
    }
    Ok(())
}

#[cfg(not(unix))]
fn check_private(_path: &Path, _meta: &fs::Metadata) -> Result<(), SigningError> {
    Ok(())
}

fn parse_key(content: &[u8]) -> Option<[u8; 32]> {
    if let Ok(raw) = <[u8; 32]>::try_from(content) {
        return Some(raw);
    }
    let hex = content
        .strip_suffix(b"\r\n")
        .or_else(|| content.strip_suffix(b"\n"))
        .unwrap_or(content);
    if hex.len() != 64 {
        return None;
    }
    let mut key = [0u8; 32];
    for (byte, pair) in key.iter_mut().zip(hex.chunks_exact(2)) {
        *byte = (hex_digit(pair[0])? << 4) | hex_digit(pair[1])?;
    }
    Some(key)
}

fn hex_digit(c: u8) -> Option<u8> {
    match c {
        b'0'..=b'9' => Some(c - b'0'),
        b'a'..=b'f' => Some(c - b'a' + 10),
        b'A'..=b'F' => Some(c - b'A' + 10),
        _ => None,
    }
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

/// How a link signs: the key, its link id, and the outgoing timestamps.
///
/// Open one per key file ([`SigningConfig::from_key_file`]) and clone it for further links,
/// changing `link_id`: the clones share one [`TimestampStore`], whereas two stores on the
/// same timestamp file would overwrite each other's reservations.
#[derive(Clone)]
pub struct SigningConfig {
    /// The secret key.
    pub key: Arc<SigningKey>,
    /// Link id written into outgoing signatures (one per physical link).
    pub link_id: u8,
    /// Outgoing timestamps, shared by all links using this key.
    pub timestamps: Arc<TimestampStore>,
    /// Sign outgoing frames (verification of inbound frames is always on with a key).
    pub sign_outgoing: bool,
}

impl fmt::Debug for SigningConfig {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("SigningConfig")
            .field("key", &self.key)
            .field("link_id", &self.link_id)
            .field("timestamps", &self.timestamps.path())
            .field("sign_outgoing", &self.sign_outgoing)
            .finish()
    }
}

impl SigningConfig {
    /// Loads the key file and opens `<key>.timestamp` next to it; signs outgoing frames.
    pub fn from_key_file(path: impl AsRef<Path>, link_id: u8) -> Result<Self, SigningError> {
        let path = path.as_ref();
        let key = SigningKey::from_file(path)?;
        let timestamps = TimestampStore::open(TimestampStore::path_for_key(path), timestamp_now())?;
        Ok(Self {
            key: Arc::new(key),
            link_id,
            timestamps: Arc::new(timestamps),
            sign_outgoing: true,
        })
    }
}

/// Writes link id, timestamp and signature into a frame serialised with the signed flag.
pub(crate) fn sign(raw: &mut MAVLinkV2MessageRaw, key: &SigningKey, link_id: u8, timestamp: u64) {
    *raw.signature_link_id_mut() = link_id;
    raw.signature_timestamp_bytes_mut()
        .copy_from_slice(&timestamp.to_le_bytes()[..SIGNATURE_TIMESTAMP_SIZE]);
    let mut signature = [0u8; SIGNATURE_VALUE_SIZE];
    raw.calculate_signature(key.as_bytes(), &mut signature);
    raw.signature_value_mut().copy_from_slice(&signature);
}

/// The outcome of checking one signed frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Verdict {
    /// Valid signature, fresh timestamp.
    Valid,
    /// The signature does not match the key.
    BadSignature,
    /// Valid signature but a replayed or too-old timestamp.
    Replay,
}

/// Inbound signature checking with per-stream replay protection.
pub(crate) struct Verifier {
    key: Arc<SigningKey>,
    /// Last accepted timestamp per `(link id, system, component)`.
    streams: HashMap<(u8, u32, u8), u64>,
    /// The receiver's clock: max of the wall clock and the newest valid timestamp.
    now: u64,
}

impl Verifier {
    pub(crate) fn new(key: Arc<SigningKey>) -> Self {
        Self {
            key,
            streams: HashMap::new(),
            now: 0,
        }
    }

    /// Checks a complete, CRC-valid, signed MAVLink 2 frame (`frame.len() <= 280`).
    pub(crate) fn check(&mut self, frame: &[u8], wall_now: u64) -> Verdict {
        let mut bytes = [0u8; MAX_FRAME_SIZE];
        let Some(dst) = bytes.get_mut(..frame.len()) else {
            return Verdict::BadSignature;
        };
        dst.copy_from_slice(frame);
        let raw = MAVLinkV2MessageRaw::from_bytes_unparsed(bytes);
        let mut expected = [0u8; SIGNATURE_VALUE_SIZE];
        raw.calculate_signature(self.key.as_bytes(), &mut expected);
        if expected != raw.signature_value() {
            return Verdict::BadSignature;
        }
        self.now = self.now.max(wall_now);
        let timestamp = raw.signature_timestamp();
        let stream = (raw.signature_link_id(), raw.system_id(), raw.component_id());
        let fresh = match self.streams.get(&stream) {
            Some(&last) => timestamp > last,
            None => timestamp.saturating_add(NEW_STREAM_WINDOW) >= self.now,
        };
        if !fresh {
            return Verdict::Replay;
        }
        self.streams.insert(stream, timestamp);
        self.now = self.now.max(timestamp);
        Verdict::Valid
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!(
            "fxtrack-signing-{name}-{}-{}",
            std::process::id(),
            timestamp_now()
        ));
        fs::create_dir_all(&dir).expect("temp dir");
        dir
    }

    #[cfg(unix)]
    fn write_key(path: &Path, content: &[u8], mode: u32) {
        use std::os::unix::fs::PermissionsExt;
        fs::write(path, content).expect("write key");
        fs::set_permissions(path, fs::Permissions::from_mode(mode)).expect("chmod");
    }

    const KEY: [u8; 32] = [
        0xa1, 0xb2, 0xc3, 0xd4, 0xe5, 0xf6, 0x07, 0x18, 0x29, 0x3a, 0x4b, 0x5c, 0x6d, 0x7e, 0x8f,
        0x90, 0x01, 0x12, 0x23, 0x34, 0x45, 0x56, 0x67, 0x78, 0x89, 0x9a, 0xab, 0xbc, 0xcd, 0xde,
        0xef, 0xf0,
    ];

    fn hex(bytes: &[u8]) -> String {
        bytes.iter().map(|b| format!("{b:02x}")).collect()
    }

    #[cfg(unix)]
    #[test]
    fn key_file_raw_and_hex() {
        let dir = temp_dir("keys");
        let raw = dir.join("raw.key");
        write_key(&raw, &KEY, 0o600);
        assert_eq!(SigningKey::from_file(&raw).expect("raw").as_bytes(), &KEY);

        for (name, text) in [
            ("hex.key", hex(&KEY)),
            ("hexnl.key", format!("{}\n", hex(&KEY))),
            ("hexcrlf.key", format!("{}\r\n", hex(&KEY).to_uppercase())),
        ] {
            let p = dir.join(name);
            write_key(&p, text.as_bytes(), 0o400);
            assert_eq!(
                SigningKey::from_file(&p).expect(name).as_bytes(),
                &KEY,
                "{name}"
            );
        }

        let short = dir.join("short.key");
        write_key(&short, &KEY[..31], 0o600);
        assert!(matches!(
            SigningKey::from_file(&short),
            Err(SigningError::Format {
                len: 31,
                not_hex: false,
                ..
            })
        ));
        let bad_hex = dir.join("badhex.key");
        write_key(&bad_hex, "zz".repeat(32).as_bytes(), 0o600);
        assert!(matches!(
            SigningKey::from_file(&bad_hex),
            Err(SigningError::Format {
                len: 64,
                not_hex: true,
                ..
            })
        ));
        assert!(matches!(
            SigningKey::from_file(dir.join("missing.key")),
            Err(SigningError::ReadKey { .. })
        ));
        assert!(matches!(
            SigningKey::from_file(&dir),
            Err(SigningError::NotAFile { .. })
        ));
        let _ = fs::remove_dir_all(dir);
    }

    #[cfg(unix)]
    #[test]
    fn key_file_readable_by_others_is_refused_with_chmod_hint() {
        let dir = temp_dir("perms");
        for mode in [0o644, 0o640, 0o604, 0o660, 0o602] {
            let p = dir.join(format!("k{mode:o}"));
            write_key(&p, hex(&KEY).as_bytes(), mode);
            let err = SigningKey::from_file(&p).expect_err("group/other access");
            assert!(matches!(err, SigningError::Permissions { .. }), "{mode:o}");
            let msg = err.to_string();
            assert!(msg.contains("chmod 600"), "{msg}");
            assert!(!msg.contains(&hex(&KEY)), "{msg}");
        }
        let _ = fs::remove_dir_all(dir);
    }

    #[test]
    fn key_never_formatted() {
        let key = SigningKey::from_bytes(KEY);
        let config = SigningConfig {
            key: Arc::new(SigningKey::from_bytes(KEY)),
            link_id: 1,
            timestamps: Arc::new(
                TimestampStore::open(temp_dir("fmt").join("k.timestamp"), 1).expect("store"),
            ),
            sign_outgoing: true,
        };
        let decimal = format!("{KEY:?}");
        let needles = [
            hex(&KEY),
            hex(&KEY).to_uppercase(),
            decimal.clone(),
            "161, 178".into(),
        ];
        for text in [
            format!("{key:?}"),
            format!("{key:#?}"),
            format!("{config:?}"),
            format!("{config:#?}"),
        ] {
            for needle in &needles {
                assert!(!text.contains(needle.as_str()), "{text} leaks {needle}");
            }
            assert!(text.contains("<redacted>"), "{text}");
        }
        assert_eq!(format!("{key:?}"), "SigningKey(<redacted>)");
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
