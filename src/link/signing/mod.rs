//! MAVLink 2 message signing, in three parts:
//!
//! - `key`: the secret key file ([`SigningKey`]): raw or hex, refused when group or others
//!   can access it, never printed.
//! - `timestamps`: outgoing timestamps that survive restarts ([`TimestampStore`],
//!   [`timestamp_now`]).
//! - `verify`: signing outgoing frames and verifying inbound ones, with per-stream replay
//!   protection and the new-stream window ([`NEW_STREAM_WINDOW`]).
//!
//! This file holds what they share: the errors ([`SigningError`]) and how a link signs
//! ([`SigningConfig`]).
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

use std::fmt;
use std::io;
use std::path::{Path, PathBuf};
use std::sync::Arc;

mod key;
mod timestamps;
mod verify;

pub use key::SigningKey;
pub use timestamps::{
    MAX_TIMESTAMP, RESERVATION, TICKS_PER_SECOND, TimestampStore, timestamp_from, timestamp_now,
};
pub use verify::NEW_STREAM_WINDOW;
pub(crate) use verify::{Verdict, Verifier, sign};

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
