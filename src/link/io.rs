//! What every transport of a [`Link`](crate::link::Link) hands back ([`Incoming`], [`SendOutcome`],
//! [`LinkError`]) and the one lock helper they share, in their own file so that `transport`,
//! `udp`, `tcp`, `serial` and `outbound` all import them instead of each other.

use std::io;
use std::net::SocketAddr;
use std::sync::{Mutex, MutexGuard, PoisonError};

use crate::link::codec::EncodeError;
use crate::link::endpoint::Remote;
use crate::link::messages::Received;
use crate::link::signing::SigningError;

/// A received frame with where it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct Incoming {
    /// The decoded frame.
    pub received: Received,
    /// Source address (UDP, TCP); `None` on serial.
    pub source: Option<SocketAddr>,
    /// True if the frame came from the locked peer (always true on TCP and serial, which
    /// have one peer; on `udpin`/`udpbcast` false until a peer is locked).
    pub from_locked_peer: bool,
}

/// What happened to a frame handed to [`Link::try_send`](crate::link::Link::try_send).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SendOutcome {
    /// Written to the socket (or queued for the serial writer).
    Sent {
        /// Frame length.
        bytes: usize,
    },
    /// Dropped because the socket, stream or serial queue would have blocked.
    Dropped,
    /// Not sent: no peer yet (`udpin` before [`Link::lock_peer`](crate::link::Link::lock_peer), `tcpin` without a client).
    NoPeer,
}

/// Link failures. Decode problems are never errors (see [`LinkStats`](crate::link::LinkStats)).
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// A remote host name did not resolve.
    #[error("cannot resolve {remote}")]
    Resolve {
        /// The host and port.
        remote: Remote,
        /// The resolver error.
        source: io::Error,
    },
    /// Binding, connecting or opening failed.
    #[error("cannot open {endpoint}")]
    Open {
        /// The endpoint, canonically spelled.
        endpoint: String,
        /// The IO error.
        source: io::Error,
    },
    /// A socket, stream or port failed.
    #[error("link IO error")]
    Io(#[from] io::Error),
    /// The TCP server closed the connection (`tcpout`).
    #[error("the peer closed the connection")]
    Closed,
    /// The message could not be encoded (for example a non-finite setpoint).
    #[error(transparent)]
    Encode(#[from] EncodeError),
    /// Signing failed (the timestamp could not be persisted).
    #[error(transparent)]
    Signing(#[from] SigningError),
    /// The serial writer task stopped after a write error.
    #[error("serial writer stopped: {0}")]
    SerialWriter(String),
}

/// Locks a transport's mutex, poisoned or not: every value guarded in the link (counters,
/// addresses, the send state) stays consistent if a holder panicked.
pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}
