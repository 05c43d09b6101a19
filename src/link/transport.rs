//! The async link: one per connection (the vehicle link, the optional GCS link), shared by a
//! receive task and the send paths (`&self` methods, hold it in an `Arc`).
//!
//! # Behaviour
//!
//! * **UDP** is fxtrack's own, on a tokio `UdpSocket`: every datagram is decoded completely
//!   and each frame is returned with its source address. In `udpin` mode nothing is sent
//!   until the caller locks a peer ([`Link::lock_peer`]; the service locks the address of the
//!   vehicle's first autopilot HEARTBEAT); after that sends go only to that address, however
//!   many other hosts speak. Frames from other addresses are still returned, flagged
//!   `from_locked_peer: false`, so the layers above can ignore them for vehicle purposes.
//!   `udpout` has its peer fixed from the start; `udpbcast` sends to the broadcast address
//!   until a peer is locked, then to that peer only.
//! * **TCP**: `tcpout` connects at open and reports [`LinkError::Closed`] when the server
//!   goes away; `tcpin` listens, serves one client at a time and accepts the next after a
//!   disconnect (`LinkStats::disconnects`). Frames may span reads.
//! * **Serial**: see the `serial` module (the port is the mavlink crate's).
//! * **Receiving** is cancel-safe ([`Link::recv`] can sit in `tokio::select!`): decoded
//!   frames wait in a queue, partial stream frames in a buffer. Decode problems are counted
//!   in [`LinkStats`], never returned; IO errors are.
//! * **Sending** never waits: if the socket, stream or serial queue would block, the frame is
//!   dropped and counted (a stale setpoint is worth less than the next one). Frames carry
//!   fxtrack's system and component id and a per-link sequence number, and are signed when
//!   signing is configured (see [`crate::link::signing`] for the policy on inbound frames).

use std::collections::VecDeque;
use std::io;
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};

use tokio::io::AsyncReadExt;
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};
use tokio::net::{TcpListener, TcpStream, UdpSocket};

use crate::link::codec::{self, EncodeError, EncodedFrame, FrameIdentity, Signature};
use crate::link::endpoint::{Endpoint, Remote};
use crate::link::inbound::{InboundDecoder, StreamBuffer};
use crate::link::messages::{LinkId, Outbound, Received};
use crate::link::serial::Serial;
use crate::link::signing::{
    self, SigningConfig, SigningError, SigningKey, TimestampStore, Verifier,
};
use crate::link::stats::LinkStats;

/// Largest UDP payload; a smaller buffer would truncate datagrams silently.
const UDP_BUFFER: usize = 65_536;

/// How a link identifies itself and treats signatures.
#[derive(Debug, Clone)]
pub struct LinkConfig {
    /// Which link this is (stamped on every received frame).
    pub link: LinkId,
    /// fxtrack's system id (changeable later with [`Link::set_system_id`]).
    pub system_id: u8,
    /// fxtrack's component id (191, MAV_COMP_ID_ONBOARD_COMPUTER, by default).
    pub component_id: u8,
    /// Signing key and outgoing timestamps; `None` disables signing and verification.
    pub signing: Option<SigningConfig>,
    /// With signing configured: deliver unsigned frames flagged `signed: false` (`true`) or
    /// drop them (`false`). Without signing every frame is delivered unsigned.
    pub accept_unsigned: bool,
}

impl LinkConfig {
    /// A config without signing.
    pub fn new(link: LinkId, system_id: u8, component_id: u8) -> Self {
        Self {
            link,
            system_id,
            component_id,
            signing: None,
            accept_unsigned: true,
        }
    }
}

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

/// What happened to a frame handed to [`Link::send`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SendOutcome {
    /// Written to the socket (or queued for the serial writer).
    Sent {
        /// Frame length.
        bytes: usize,
    },
    /// Dropped because the socket, stream or serial queue would have blocked.
    Dropped,
    /// Not sent: no peer yet (`udpin` before [`Link::lock_peer`], `tcpin` without a client).
    NoPeer,
}

/// Link failures. Decode problems are never errors (see [`LinkStats`]).
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// A remote host name did not resolve.
    #[error("cannot resolve {remote}: {source}")]
    Resolve {
        /// The host and port.
        remote: Remote,
        /// The resolver error.
        source: io::Error,
    },
    /// Binding, connecting or opening failed.
    #[error("cannot open {endpoint}: {source}")]
    Open {
        /// The endpoint, canonically spelled.
        endpoint: String,
        /// The IO error.
        source: io::Error,
    },
    /// A socket, stream or port failed.
    #[error("link IO error: {0}")]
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

/// Outgoing signing state.
struct OutSigning {
    key: Arc<SigningKey>,
    link_id: u8,
    timestamps: Arc<TimestampStore>,
}

/// One MAVLink connection (see the module doc).
pub struct Link {
    system_id: AtomicU8,
    component_id: u8,
    signing: Option<OutSigning>,
    /// The next sequence number. Held across encode, sign and write so that sequence numbers
    /// and signing timestamps reach the wire in increasing order even with several senders.
    send_sequence: Mutex<u8>,
    stats: Mutex<LinkStats>,
    transport: Transport,
}

impl std::fmt::Debug for Link {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Link")
            .field("local_addr", &self.local_addr())
            .field("peer", &self.peer())
            .field("signing", &self.signing.is_some())
            .finish()
    }
}

enum Transport {
    Udp(Udp),
    Tcp(Tcp),
    Serial(Serial),
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // Every guarded value stays consistent if a holder panicked (counters, addresses).
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Link {
    /// Opens a link: binds, connects or opens the serial port. A `tcpin` link returns at
    /// once and accepts its first client inside [`recv`](Self::recv).
    pub async fn open(endpoint: &Endpoint, cfg: LinkConfig) -> Result<Link, LinkError> {
        let verifier = cfg
            .signing
            .as_ref()
            .map(|s| Verifier::new(Arc::clone(&s.key)));
        let decoder = InboundDecoder::new(cfg.link, verifier, cfg.accept_unsigned);
        let open_err = |source| LinkError::Open {
            endpoint: endpoint.to_string(),
            source,
        };
        let transport = match endpoint {
            Endpoint::UdpIn { bind } => {
                let socket = UdpSocket::bind(bind).await.map_err(open_err)?;
                Transport::Udp(Udp::new(socket, UdpKind::Listen, None, decoder))
            }
            Endpoint::UdpOut { remote } => {
                let peer = resolve(remote).await?;
                let socket = UdpSocket::bind(unspecified_for(peer))
                    .await
                    .map_err(open_err)?;
                Transport::Udp(Udp::new(socket, UdpKind::Fixed, Some(peer), decoder))
            }
            Endpoint::UdpBcast { broadcast } => {
                let socket = UdpSocket::bind(unspecified_for(*broadcast))
                    .await
                    .map_err(open_err)?;
                socket.set_broadcast(true).map_err(open_err)?;
                Transport::Udp(Udp::new(
                    socket,
                    UdpKind::Broadcast(*broadcast),
                    None,
                    decoder,
                ))
            }
            Endpoint::TcpIn { bind } => {
                let listener = TcpListener::bind(bind).await.map_err(open_err)?;
                Transport::Tcp(Tcp::server(listener, decoder).map_err(open_err)?)
            }
            Endpoint::TcpOut { remote } => {
                let addr = resolve(remote).await?;
                let stream = TcpStream::connect(addr).await.map_err(open_err)?;
                Transport::Tcp(Tcp::client(stream, decoder).map_err(open_err)?)
            }
            Endpoint::Serial { path, baud } => {
                Transport::Serial(Serial::open(path, *baud, decoder).await?)
            }
        };
        let signing = cfg.signing.filter(|s| s.sign_outgoing).map(|s| OutSigning {
            key: s.key,
            link_id: s.link_id,
            timestamps: s.timestamps,
        });
        Ok(Link {
            system_id: AtomicU8::new(cfg.system_id),
            component_id: cfg.component_id,
            signing,
            send_sequence: Mutex::new(0),
            stats: Mutex::new(LinkStats::default()),
            transport,
        })
    }

    /// Waits for the next decoded frame. Cancel-safe.
    pub async fn recv(&self) -> Result<Incoming, LinkError> {
        match &self.transport {
            Transport::Udp(u) => u.recv(&self.stats).await,
            Transport::Tcp(t) => t.recv(&self.stats).await,
            Transport::Serial(s) => s.recv(&self.stats).await,
        }
    }

    /// Encodes and sends a message without ever waiting (see [`try_send`](Self::try_send));
    /// `async` only for call-site symmetry with [`recv`](Self::recv).
    pub async fn send(&self, msg: &Outbound) -> Result<SendOutcome, LinkError> {
        self.try_send(msg)
    }

    /// Encodes, signs (if configured) and writes a message, or drops it if the transport
    /// would block. Encoding errors (non-finite setpoints, bad names) are returned even when
    /// there is no peer. A frame that is not sent for lack of a peer does not use up a
    /// sequence number; a dropped one does, so the receiver sees the loss.
    pub fn try_send(&self, msg: &Outbound) -> Result<SendOutcome, LinkError> {
        let mut sequence = lock(&self.send_sequence);
        let identity = FrameIdentity {
            system_id: self.system_id.load(Ordering::Relaxed),
            component_id: self.component_id,
            sequence: *sequence,
        };
        let frame = match &self.signing {
            Some(s) => {
                let timestamp = s.timestamps.next(signing::timestamp_now())?;
                let signature = Signature {
                    key: &s.key,
                    link_id: s.link_id,
                    timestamp,
                };
                codec::encode_frame(msg, identity, Some(signature))?
            }
            None => codec::encode_frame(msg, identity, None)?,
        };
        let outcome = match &self.transport {
            Transport::Udp(u) => u.try_write(&frame)?,
            Transport::Tcp(t) => t.try_write(&frame)?,
            Transport::Serial(s) => s.try_write(&frame)?,
        };
        if outcome != SendOutcome::NoPeer {
            *sequence = sequence.wrapping_add(1);
        }
        drop(sequence);
        let mut stats = lock(&self.stats);
        match outcome {
            SendOutcome::Sent { bytes } => {
                stats.sent.frames += 1;
                stats.sent.bytes += bytes as u64;
                if self.signing.is_some() {
                    stats.sent.signed += 1;
                }
            }
            SendOutcome::Dropped => stats.sent.dropped_would_block += 1,
            SendOutcome::NoPeer => stats.sent.no_peer += 1,
        }
        Ok(outcome)
    }

    /// Locks the UDP peer: from now on sends go only to `addr`, and frames from elsewhere
    /// are flagged. Ignored on `udpout` (fixed peer), TCP and serial.
    pub fn lock_peer(&self, addr: SocketAddr) {
        if let Transport::Udp(u) = &self.transport {
            u.lock_peer(addr);
        }
    }

    /// The peer sends go to, if known.
    pub fn peer(&self) -> Option<SocketAddr> {
        match &self.transport {
            Transport::Udp(u) => *lock(&u.peer),
            Transport::Tcp(t) => lock(&t.tx).as_ref().map(|tx| tx.peer),
            Transport::Serial(_) => None,
        }
    }

    /// Sets the system id of outgoing frames (fxtrack adopts the vehicle's once known).
    pub fn set_system_id(&self, system_id: u8) {
        self.system_id.store(system_id, Ordering::Relaxed);
    }

    /// The system id of outgoing frames.
    pub fn system_id(&self) -> u8 {
        self.system_id.load(Ordering::Relaxed)
    }

    /// The local socket address (UDP socket, TCP listener or connection); `None` on serial.
    pub fn local_addr(&self) -> Option<SocketAddr> {
        match &self.transport {
            Transport::Udp(u) => u.socket.local_addr().ok(),
            Transport::Tcp(t) => Some(t.local),
            Transport::Serial(_) => None,
        }
    }

    /// A snapshot of the counters.
    pub fn stats(&self) -> LinkStats {
        lock(&self.stats).clone()
    }
}

async fn resolve(remote: &Remote) -> Result<SocketAddr, LinkError> {
    let resolve_err = |source| LinkError::Resolve {
        remote: remote.clone(),
        source,
    };
    let mut addrs = tokio::net::lookup_host((remote.host.as_str(), remote.port))
        .await
        .map_err(resolve_err)?;
    addrs.next().ok_or_else(|| {
        resolve_err(io::Error::new(
            io::ErrorKind::NotFound,
            "the name resolved to no address",
        ))
    })
}

/// The wildcard address of `peer`'s family, port 0.
fn unspecified_for(peer: SocketAddr) -> SocketAddr {
    match peer.ip() {
        IpAddr::V4(_) => SocketAddr::new(IpAddr::V4(Ipv4Addr::UNSPECIFIED), 0),
        IpAddr::V6(_) => SocketAddr::new(IpAddr::V6(Ipv6Addr::UNSPECIFIED), 0),
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum UdpKind {
    /// `udpin`: no destination until a peer is locked.
    Listen,
    /// `udpout`: the peer is fixed.
    Fixed,
    /// `udpbcast`: the broadcast address until a peer is locked.
    Broadcast(SocketAddr),
}

struct Udp {
    socket: UdpSocket,
    kind: UdpKind,
    peer: Mutex<Option<SocketAddr>>,
    rx: tokio::sync::Mutex<UdpRx>,
}

struct UdpRx {
    buf: Box<[u8]>,
    queue: VecDeque<Incoming>,
    decoder: InboundDecoder,
}

impl Udp {
    fn new(
        socket: UdpSocket,
        kind: UdpKind,
        peer: Option<SocketAddr>,
        decoder: InboundDecoder,
    ) -> Self {
        Self {
            socket,
            kind,
            peer: Mutex::new(peer),
            rx: tokio::sync::Mutex::new(UdpRx {
                buf: vec![0; UDP_BUFFER].into_boxed_slice(),
                queue: VecDeque::new(),
                decoder,
            }),
        }
    }

    fn lock_peer(&self, addr: SocketAddr) {
        match self.kind {
            UdpKind::Listen | UdpKind::Broadcast(_) => {
                let mut peer = lock(&self.peer);
                if *peer != Some(addr) {
                    tracing::info!(%addr, previous = ?*peer, "UDP peer locked");
                    *peer = Some(addr);
                }
            }
            UdpKind::Fixed => {
                tracing::debug!(%addr, "lock_peer ignored: udpout has a fixed peer");
            }
        }
    }

    async fn recv(&self, stats: &Mutex<LinkStats>) -> Result<Incoming, LinkError> {
        let mut rx = self.rx.lock().await;
        loop {
            if let Some(incoming) = rx.queue.pop_front() {
                return Ok(incoming);
            }
            let UdpRx {
                buf,
                queue,
                decoder,
            } = &mut *rx;
            // recv_from is cancel-safe: a cancelled call has consumed no datagram.
            let (n, source) = match self.socket.recv_from(buf).await {
                Ok(r) => r,
                // ICMP errors reported on some platforms for earlier sends; the socket is fine.
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::ConnectionReset | io::ErrorKind::ConnectionRefused
                    ) =>
                {
                    tracing::debug!(error = %e, "ignoring UDP ICMP error");
                    continue;
                }
                Err(e) => return Err(LinkError::Io(e)),
            };
            let from_locked_peer = *lock(&self.peer) == Some(source);
            let before = queue.len();
            let mut stats = lock(stats);
            decoder.datagram(
                &buf[..n],
                signing::timestamp_now(),
                &mut stats,
                |received| {
                    queue.push_back(Incoming {
                        received,
                        source: Some(source),
                        from_locked_peer,
                    });
                },
            );
            if !from_locked_peer {
                stats.from_unlocked_peer += (queue.len() - before) as u64;
            }
        }
    }

    fn try_write(&self, frame: &EncodedFrame) -> Result<SendOutcome, LinkError> {
        let target = match self.kind {
            UdpKind::Listen | UdpKind::Fixed => *lock(&self.peer),
            UdpKind::Broadcast(broadcast) => Some(lock(&self.peer).unwrap_or(broadcast)),
        };
        let Some(target) = target else {
            return Ok(SendOutcome::NoPeer);
        };
        match self.socket.try_send_to(frame.as_bytes(), target) {
            Ok(bytes) => Ok(SendOutcome::Sent { bytes }),
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => Ok(SendOutcome::Dropped),
            Err(e) => Err(LinkError::Io(e)),
        }
    }
}

struct Tcp {
    local: SocketAddr,
    /// True for `tcpin`: disconnects are expected and the next client is accepted.
    server: bool,
    rx: tokio::sync::Mutex<TcpRx>,
    tx: Mutex<Option<TcpTx>>,
}

struct TcpRx {
    listener: Option<TcpListener>,
    conn: Option<(OwnedReadHalf, SocketAddr)>,
    buf: StreamBuffer,
    queue: VecDeque<Incoming>,
    decoder: InboundDecoder,
}

struct TcpTx {
    half: OwnedWriteHalf,
    peer: SocketAddr,
    /// The unwritten tail of a partially written frame; sent before anything new, because
    /// dropping it would corrupt the stream.
    pending: Vec<u8>,
}

impl TcpTx {
    fn try_write(&mut self, bytes: &[u8]) -> io::Result<SendOutcome> {
        while !self.pending.is_empty() {
            match self.half.try_write(&self.pending) {
                Ok(0) => return Ok(SendOutcome::Dropped),
                Ok(n) => {
                    self.pending.drain(..n);
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return Ok(SendOutcome::Dropped),
                Err(e) => return Err(e),
            }
        }
        match self.half.try_write(bytes) {
            Ok(n) => {
                self.pending.extend_from_slice(&bytes[n..]);
                Ok(SendOutcome::Sent { bytes: bytes.len() })
            }
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => Ok(SendOutcome::Dropped),
            Err(e) => Err(e),
        }
    }
}

impl Tcp {
    fn server(listener: TcpListener, decoder: InboundDecoder) -> io::Result<Self> {
        Ok(Self {
            local: listener.local_addr()?,
            server: true,
            rx: tokio::sync::Mutex::new(TcpRx {
                listener: Some(listener),
                conn: None,
                buf: StreamBuffer::new(),
                queue: VecDeque::new(),
                decoder,
            }),
            tx: Mutex::new(None),
        })
    }

    fn client(stream: TcpStream, decoder: InboundDecoder) -> io::Result<Self> {
        // Setpoints are small and latency-critical.
        stream.set_nodelay(true)?;
        let local = stream.local_addr()?;
        let peer = stream.peer_addr()?;
        let (read, write) = stream.into_split();
        Ok(Self {
            local,
            server: false,
            rx: tokio::sync::Mutex::new(TcpRx {
                listener: None,
                conn: Some((read, peer)),
                buf: StreamBuffer::new(),
                queue: VecDeque::new(),
                decoder,
            }),
            tx: Mutex::new(Some(TcpTx {
                half: write,
                peer,
                pending: Vec::new(),
            })),
        })
    }

    /// Cancel-safe: `accept` and `read` consume nothing when cancelled, and state changes
    /// happen only after they complete.
    async fn recv(&self, stats: &Mutex<LinkStats>) -> Result<Incoming, LinkError> {
        let mut rx = self.rx.lock().await;
        loop {
            if let Some(incoming) = rx.queue.pop_front() {
                return Ok(incoming);
            }
            let TcpRx {
                listener,
                conn,
                buf,
                queue,
                decoder,
            } = &mut *rx;
            let Some((read, peer)) = conn else {
                let Some(listener) = listener else {
                    return Err(LinkError::Closed);
                };
                let (stream, peer) = listener.accept().await?;
                tracing::info!(%peer, "TCP client connected");
                if let Err(e) = stream.set_nodelay(true) {
                    tracing::debug!(error = %e, "TCP_NODELAY not set");
                }
                let (read, write) = stream.into_split();
                buf.clear();
                *conn = Some((read, peer));
                *lock(&self.tx) = Some(TcpTx {
                    half: write,
                    peer,
                    pending: Vec::new(),
                });
                continue;
            };
            let peer = *peer;
            let read = read.read(buf.spare()).await;
            match read {
                Ok(n) if n > 0 => {
                    let mut stats = lock(stats);
                    buf.commit_and_decode(
                        n,
                        decoder,
                        signing::timestamp_now(),
                        &mut stats,
                        |received| {
                            queue.push_back(Incoming {
                                received,
                                source: Some(peer),
                                from_locked_peer: true,
                            });
                        },
                    );
                }
                end => {
                    *conn = None;
                    *lock(&self.tx) = None;
                    if !self.server {
                        return match end {
                            Err(e) => Err(LinkError::Io(e)),
                            Ok(_) => Err(LinkError::Closed),
                        };
                    }
                    lock(stats).disconnects += 1;
                    match end {
                        Err(e) => tracing::warn!(%peer, error = %e, "TCP client dropped"),
                        Ok(_) => tracing::info!(%peer, "TCP client disconnected"),
                    }
                }
            }
        }
    }

    fn try_write(&self, frame: &EncodedFrame) -> Result<SendOutcome, LinkError> {
        let mut tx = lock(&self.tx);
        let Some(conn) = tx.as_mut() else {
            return Ok(SendOutcome::NoPeer);
        };
        match conn.try_write(frame.as_bytes()) {
            Ok(outcome) => Ok(outcome),
            // A tcpin client going away is expected: forget it; recv notices and re-accepts.
            Err(e) if self.server => {
                tracing::warn!(peer = %conn.peer, error = %e, "TCP client write failed");
                *tx = None;
                Ok(SendOutcome::NoPeer)
            }
            Err(e) => Err(LinkError::Io(e)),
        }
    }
}
