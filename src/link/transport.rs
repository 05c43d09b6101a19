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
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};

use tokio::io::AsyncReadExt;
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};
use tokio::net::{TcpListener, TcpStream, UdpSocket};

use crate::link::codec::EncodedFrame;
use crate::link::endpoint::{Endpoint, Remote};
use crate::link::inbound::{InboundDecoder, StreamBuffer};
use crate::link::io::{Incoming, LinkError, SendOutcome};
use crate::link::messages::{LinkId, Outbound};
use crate::link::outbound::OutboundEncoder;
use crate::link::serial::Serial;
use crate::link::signing::{self, SigningConfig, Verifier};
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

/// One MAVLink connection (see the module doc).
pub struct Link {
    /// Identity, sequence numbers and signing of outgoing frames. Held across encode, sign
    /// and write so that sequence numbers and signing timestamps reach the wire in
    /// increasing order even with several senders.
    encoder: Mutex<OutboundEncoder>,
    stats: Mutex<LinkStats>,
    transport: Transport,
    /// The `.tlog` recording of every frame sent and received, once attached.
    tap: crate::link::inbound::Tap,
}

impl std::fmt::Debug for Link {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Link")
            .field("local_addr", &self.local_addr())
            .field("peer", &self.peer())
            .field("signing", &lock(&self.encoder).signs())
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
    ///
    /// Sockets are polled for writability once here: tokio's non-waiting writes report
    /// "would block" until the reactor has seen a socket writable, which would otherwise drop
    /// the first frames sent on a fresh link.
    pub async fn open(endpoint: &Endpoint, cfg: LinkConfig) -> Result<Link, LinkError> {
        let verifier = cfg
            .signing
            .as_ref()
            .map(|s| Verifier::new(Arc::clone(&s.key)));
        let tap: crate::link::inbound::Tap = Arc::default();
        let decoder =
            InboundDecoder::new(cfg.link, verifier, cfg.accept_unsigned).with_tap(Arc::clone(&tap));
        let open_err = |source| LinkError::Open {
            endpoint: endpoint.to_string(),
            source,
        };
        let transport = match endpoint {
            Endpoint::UdpIn { bind } => {
                let socket = UdpSocket::bind(bind).await.map_err(open_err)?;
                socket.writable().await.map_err(open_err)?;
                Transport::Udp(Udp::new(socket, UdpKind::Listen, None, decoder))
            }
            Endpoint::UdpOut { remote } => {
                let peer = resolve(remote).await?;
                let socket = UdpSocket::bind(unspecified_for(peer))
                    .await
                    .map_err(open_err)?;
                socket.writable().await.map_err(open_err)?;
                Transport::Udp(Udp::new(socket, UdpKind::Fixed, Some(peer), decoder))
            }
            Endpoint::UdpBcast { broadcast } => {
                let socket = UdpSocket::bind(unspecified_for(*broadcast))
                    .await
                    .map_err(open_err)?;
                socket.set_broadcast(true).map_err(open_err)?;
                socket.writable().await.map_err(open_err)?;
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
        let encoder = OutboundEncoder::new(cfg.system_id, cfg.component_id, cfg.signing.as_ref());
        Ok(Link {
            encoder: Mutex::new(encoder),
            stats: Mutex::new(LinkStats::default()),
            transport,
            tap,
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

    /// Encodes, signs (if configured) and writes a message, or drops it if the transport
    /// would block. Encoding errors (non-finite setpoints, bad names) are returned even when
    /// there is no peer. A frame that is not sent for lack of a peer does not use up a
    /// sequence number; a dropped one does, so the receiver sees the loss.
    pub fn try_send(&self, msg: &Outbound) -> Result<SendOutcome, LinkError> {
        let mut encoder = lock(&self.encoder);
        let frame = encoder.encode(msg, signing::timestamp_now())?;
        let outcome = match &self.transport {
            Transport::Udp(u) => u.try_write(&frame)?,
            Transport::Tcp(t) => t.try_write(&frame)?,
            Transport::Serial(s) => s.try_write(&frame)?,
        };
        if outcome != SendOutcome::NoPeer {
            encoder.advance();
        }
        let signed = encoder.signs();
        drop(encoder);
        if let (SendOutcome::Sent { .. }, Some(sink)) = (outcome, self.tap.get()) {
            sink.record(frame.as_bytes());
        }
        let mut stats = lock(&self.stats);
        match outcome {
            SendOutcome::Sent { bytes } => {
                stats.sent.frames += 1;
                stats.sent.bytes += bytes as u64;
                if signed {
                    stats.sent.signed += 1;
                }
            }
            SendOutcome::Dropped => stats.sent.dropped_would_block += 1,
            SendOutcome::NoPeer => stats.sent.no_peer += 1,
        }
        Ok(outcome)
    }

    /// Records every frame this link sends and receives from now on into `sink` (a `.tlog`).
    /// A link has at most one recording; later calls are ignored and return `false`.
    pub fn record_tlog(&self, sink: crate::flightlog::tlog::TlogSink) -> bool {
        self.tap.set(sink).is_ok()
    }

    /// Locks the UDP peer: from now on sends go only to `addr`, and frames from elsewhere
    /// are flagged. Calling it again moves the lock (a deliberate decision of the caller,
    /// for example after the vehicle rebooted onto a new port); nothing received ever moves
    /// it. Ignored on `udpout` (fixed peer), TCP and serial.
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
        lock(&self.encoder).set_system_id(system_id);
    }

    /// The system id of outgoing frames.
    pub fn system_id(&self) -> u8 {
        lock(&self.encoder).system_id()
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
    /// A client accepted but not yet known writable.
    accepted: Option<(TcpStream, SocketAddr)>,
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
                accepted: None,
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
                accepted: None,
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
                accepted,
                conn,
                buf,
                queue,
                decoder,
            } = &mut *rx;
            let Some((read, peer)) = conn else {
                let Some(listener) = listener else {
                    return Err(LinkError::Closed);
                };
                if accepted.is_none() {
                    let (stream, peer) = match listener.accept().await {
                        Ok(accepted) => accepted,
                        // The client gave up between SYN and accept: wait for the next.
                        Err(e)
                            if matches!(
                                e.kind(),
                                io::ErrorKind::ConnectionAborted | io::ErrorKind::ConnectionReset
                            ) =>
                        {
                            tracing::debug!(error = %e, "TCP accept failed");
                            continue;
                        }
                        Err(e) => return Err(LinkError::Io(e)),
                    };
                    tracing::info!(%peer, "TCP client connected");
                    if let Err(e) = stream.set_nodelay(true) {
                        tracing::debug!(error = %e, "TCP_NODELAY not set");
                    }
                    *accepted = Some((stream, peer));
                }
                let Some((stream, _)) = accepted.as_ref() else {
                    continue;
                };
                // As for UDP sockets at open: learn writability once so try_write works. The
                // stream is kept in `accepted` meanwhile, so a cancelled recv loses nothing.
                let writable = stream.writable().await;
                let Some((stream, peer)) = accepted.take() else {
                    continue;
                };
                if let Err(e) = writable {
                    tracing::warn!(%peer, error = %e, "TCP client unusable");
                    continue;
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

#[cfg(test)]
mod tests {
    use std::future::Future;
    use std::pin::pin;
    use std::task::{Context, Poll, Waker};
    use std::time::Duration;

    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    use super::*;
    use crate::control::types::Vec3;
    use crate::link::codec::EncodeError;
    use crate::link::frame;
    use crate::link::messages::{AccelSetpoint, CompanionHeartbeat, Inbound, Target};
    use crate::link::signing::{SigningKey, TimestampStore, Verdict, Verifier, timestamp_now};
    use crate::link::stats::Rejected;

    const LOOPBACK: &str = "127.0.0.1:0";

    fn vehicle_frame(sequence: u8) -> Vec<u8> {
        signed_vehicle_frame(sequence, None)
    }

    fn signed_vehicle_frame(sequence: u8, sign: Option<(&SigningKey, u64)>) -> Vec<u8> {
        crate::link::fixtures::vehicle_heartbeat(sequence, sign)
    }

    fn setpoint() -> Outbound {
        Outbound::Setpoint(AccelSetpoint {
            target: Target {
                system: 1,
                component: 1,
            },
            time_boot_ms: 1_000,
            accel: Vec3::new(0.0, 0.0, -0.5),
            yaw: None,
        })
    }

    fn cfg() -> LinkConfig {
        LinkConfig::new(LinkId::Vehicle, 1, 191)
    }

    async fn udpin() -> Link {
        let ep = Endpoint::UdpIn {
            bind: LOOPBACK.parse().expect("addr"),
        };
        Link::open(&ep, cfg()).await.expect("open udpin")
    }

    async fn peer_socket() -> UdpSocket {
        UdpSocket::bind(LOOPBACK).await.expect("bind")
    }

    fn link_addr(link: &Link) -> SocketAddr {
        link.local_addr().expect("local addr")
    }

    /// Receives one datagram and returns the frames' (system, component, sequence, id).
    async fn frames_at(socket: &UdpSocket) -> Vec<(u32, u8, u8, u32)> {
        let mut buf = [0u8; 2048];
        let (n, _) = socket.recv_from(&mut buf).await.expect("recv");
        let mut out = Vec::new();
        let mut rest = &buf[..n];
        let mut rejected = Rejected::default();
        while let frame::Scan::Frame { skipped, len } = frame::scan(rest, true, &mut rejected) {
            let f = frame::frame_at(&rest[skipped..]).expect("frame");
            out.push((
                f.system_id(),
                f.component_id(),
                f.sequence(),
                f.message_id(),
            ));
            rest = &rest[skipped + len..];
        }
        out
    }

    #[test]
    fn link_can_be_shared_between_tasks() {
        fn shareable<T: Send + Sync + 'static>() {}
        shareable::<Link>();
        shareable::<Arc<Link>>();
    }

    #[tokio::test]
    async fn udpin_sends_nothing_until_a_peer_is_locked_then_talks_both_ways() {
        let link = udpin().await;
        let vehicle = peer_socket().await;
        assert_eq!(
            link.try_send(&setpoint()).expect("send"),
            SendOutcome::NoPeer
        );

        vehicle
            .send_to(&vehicle_frame(0), link_addr(&link))
            .await
            .expect("send");
        let first = link.recv().await.expect("recv");
        assert_eq!(first.source, Some(vehicle.local_addr().expect("addr")));
        assert!(!first.from_locked_peer, "nobody is locked yet");
        assert!(matches!(first.received.message, Inbound::Heartbeat(_)));
        assert_eq!(first.received.link, LinkId::Vehicle);

        link.lock_peer(vehicle.local_addr().expect("addr"));
        assert_eq!(link.peer(), vehicle.local_addr().ok());
        assert!(matches!(
            link.try_send(&setpoint()).expect("send"),
            SendOutcome::Sent { bytes: 65 }
        ));
        // The NoPeer attempt did not use up sequence 0.
        assert_eq!(frames_at(&vehicle).await, [(1, 191, 0, 84)]);

        vehicle
            .send_to(&vehicle_frame(1), link_addr(&link))
            .await
            .expect("send");
        assert!(link.recv().await.expect("recv").from_locked_peer);

        let stats = link.stats();
        assert_eq!(stats.sent.frames, 1);
        assert_eq!(stats.sent.no_peer, 1);
        assert_eq!(stats.from_unlocked_peer, 1);
        assert_eq!(stats.delivered, 2);
    }

    #[tokio::test]
    async fn a_stray_datagram_never_redirects_a_locked_link() {
        let link = udpin().await;
        let vehicle = peer_socket().await;
        let stray = peer_socket().await;
        link.lock_peer(vehicle.local_addr().expect("addr"));

        stray
            .send_to(&vehicle_frame(0), link_addr(&link))
            .await
            .expect("send");
        let got = link.recv().await.expect("recv");
        assert_eq!(got.source, Some(stray.local_addr().expect("addr")));
        assert!(!got.from_locked_peer, "flagged, still delivered");

        for _ in 0..3 {
            link.try_send(&setpoint()).expect("send");
        }
        for seq in 0..3 {
            assert_eq!(frames_at(&vehicle).await, [(1, 191, seq, 84)]);
        }
        let mut buf = [0u8; 512];
        assert_eq!(
            stray.try_recv_from(&mut buf).map_err(|e| e.kind()),
            Err(io::ErrorKind::WouldBlock),
            "the stray sender got nothing"
        );
        assert_eq!(link.peer(), vehicle.local_addr().ok());
        assert_eq!(link.stats().from_unlocked_peer, 1);
    }

    #[tokio::test]
    async fn garbage_bad_crc_and_truncated_frames_are_counted_and_skipped() {
        let link = udpin().await;
        let vehicle = peer_socket().await;
        let garbage = [0x00u8, 0x11, 0xFD, 0x22, 0xFE, 0x33, 0x44];
        let mut bad_crc = vehicle_frame(0);
        let n = bad_crc.len();
        bad_crc[n - 2] ^= 0x55;
        let good = vehicle_frame(1);
        let truncated = &vehicle_frame(2)[..10];
        let mut datagram = Vec::new();
        datagram.extend(garbage);
        datagram.extend(&bad_crc);
        datagram.extend(truncated);
        datagram.extend(&good);
        datagram.extend(truncated); // cut off by the end of the datagram
        vehicle
            .send_to(&datagram, link_addr(&link))
            .await
            .expect("send");

        let got = link.recv().await.expect("recv");
        assert_eq!(got.received.header.sequence, 1);

        // A second, clean datagram proves nothing else was queued from the first.
        vehicle
            .send_to(&vehicle_frame(3), link_addr(&link))
            .await
            .expect("send");
        assert_eq!(link.recv().await.expect("recv").received.header.sequence, 3);

        let s = link.stats();
        assert_eq!(s.datagrams, 2);
        assert_eq!(s.frames_ok, 2);
        assert_eq!(s.delivered, 2);
        assert_eq!(
            s.bytes_skipped,
            (garbage.len() + bad_crc.len() + 2 * truncated.len()) as u64
        );
        assert_eq!(s.bytes, (datagram.len() + good.len()) as u64);
        assert!(s.rejected.bad_crc >= 1, "{:?}", s.rejected);
        assert!(s.rejected.truncated >= 1, "{:?}", s.rejected);
        // Sequence 0 and 2 never arrived intact.
        assert_eq!(s.senders[&(1, 1)].lost, 1);
    }

    #[tokio::test]
    async fn mavlink1_frames_are_accepted_and_flagged() {
        let link = udpin().await;
        let vehicle = peer_socket().await;
        let v1 = [
            0xfe, 0x09, 0x05, 0x2a, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00, 0x06, 0x08, 0x00, 0x04,
            0x03, 0xfc, 0x58,
        ];
        vehicle.send_to(&v1, link_addr(&link)).await.expect("send");
        let got = link.recv().await.expect("recv");
        assert!(got.received.header.v1);
        assert_eq!(got.received.header.system_id, 42);
        assert_eq!(link.stats().v1_frames, 1);
    }

    #[tokio::test]
    async fn sequence_gaps_are_counted() {
        let link = udpin().await;
        let vehicle = peer_socket().await;
        for seq in [0u8, 1, 2, 5, 6, 9] {
            vehicle
                .send_to(&vehicle_frame(seq), link_addr(&link))
                .await
                .expect("send");
            link.recv().await.expect("recv");
        }
        let s = link.stats();
        assert_eq!(s.senders[&(1, 1)].lost, 4);
        assert_eq!(s.senders[&(1, 1)].frames, 6);
        assert_eq!(s.sequence_lost, 4);
    }

    #[tokio::test]
    async fn udpout_has_a_fixed_peer() {
        let vehicle = peer_socket().await;
        let stray = peer_socket().await;
        let vehicle_addr = vehicle.local_addr().expect("addr");
        let ep = Endpoint::UdpOut {
            remote: Remote {
                host: "127.0.0.1".into(),
                port: vehicle_addr.port(),
            },
        };
        let link = Link::open(&ep, cfg()).await.expect("open");
        assert_eq!(link.peer(), Some(vehicle_addr));
        assert!(matches!(
            link.try_send(&setpoint()),
            Ok(SendOutcome::Sent { .. })
        ));
        assert_eq!(frames_at(&vehicle).await, [(1, 191, 0, 84)]);

        let local = SocketAddr::new(IpAddr::V4(Ipv4Addr::LOCALHOST), link_addr(&link).port());
        vehicle
            .send_to(&vehicle_frame(0), local)
            .await
            .expect("send");
        assert!(link.recv().await.expect("recv").from_locked_peer);
        stray.send_to(&vehicle_frame(0), local).await.expect("send");
        assert!(!link.recv().await.expect("recv").from_locked_peer);

        link.lock_peer(stray.local_addr().expect("addr"));
        assert_eq!(
            link.peer(),
            Some(vehicle_addr),
            "lock_peer cannot move udpout"
        );
    }

    #[tokio::test]
    async fn udpbcast_sends_to_the_broadcast_address_until_a_peer_is_locked() {
        // Loopback has no broadcast; any address exercises the destination logic.
        let everyone = peer_socket().await;
        let vehicle = peer_socket().await;
        let ep = Endpoint::UdpBcast {
            broadcast: everyone.local_addr().expect("addr"),
        };
        let link = Link::open(&ep, cfg()).await.expect("open");
        assert!(matches!(
            link.try_send(&setpoint()),
            Ok(SendOutcome::Sent { .. })
        ));
        assert_eq!(frames_at(&everyone).await, [(1, 191, 0, 84)]);
        link.lock_peer(vehicle.local_addr().expect("addr"));
        assert!(matches!(
            link.try_send(&setpoint()),
            Ok(SendOutcome::Sent { .. })
        ));
        assert_eq!(frames_at(&vehicle).await, [(1, 191, 1, 84)]);
    }

    #[tokio::test]
    async fn opening_a_missing_serial_device_is_an_open_error() {
        let ep = Endpoint::Serial {
            path: "/dev/fxtrack-no-such-tty".into(),
            baud: 57_600,
        };
        let err = Link::open(&ep, cfg()).await.expect_err("no such device");
        assert!(matches!(err, LinkError::Open { .. }), "{err}");
        assert!(
            err.to_string().contains("/dev/fxtrack-no-such-tty"),
            "{err}"
        );
    }

    #[tokio::test]
    async fn set_system_id_changes_outgoing_frames() {
        let link = udpin().await;
        let vehicle = peer_socket().await;
        link.lock_peer(vehicle.local_addr().expect("addr"));
        link.set_system_id(7);
        assert_eq!(link.system_id(), 7);
        link.try_send(&setpoint()).expect("send");
        assert_eq!(frames_at(&vehicle).await, [(7, 191, 0, 84)]);
    }

    #[tokio::test]
    async fn non_finite_setpoints_are_refused_even_without_a_peer() {
        let link = udpin().await;
        let bad = Outbound::Setpoint(AccelSetpoint {
            target: Target {
                system: 1,
                component: 1,
            },
            time_boot_ms: 0,
            accel: Vec3::new(f64::NAN, 0.0, 0.0),
            yaw: None,
        });
        assert!(matches!(
            link.try_send(&bad),
            Err(LinkError::Encode(EncodeError::NonFinite {
                field: "accel.x"
            }))
        ));
    }

    /// Polls `fut` once with a waker that never fires, then drops it: a cancellation at an
    /// await point, without timers.
    fn poll_once_and_cancel<F: Future>(fut: F) -> Poll<F::Output> {
        let mut fut = pin!(fut);
        fut.as_mut().poll(&mut Context::from_waker(Waker::noop()))
    }

    #[tokio::test]
    async fn udp_recv_is_cancel_safe() {
        let link = udpin().await;
        let vehicle = peer_socket().await;
        assert!(poll_once_and_cancel(link.recv()).is_pending());

        let mut two = vehicle_frame(0);
        two.extend(vehicle_frame(1));
        vehicle.send_to(&two, link_addr(&link)).await.expect("send");
        let first = tokio::select! {
            r = link.recv() => r.expect("recv"),
        };
        assert_eq!(first.received.header.sequence, 0);
        // The second frame of the datagram waits in the queue, even across a cancelled call.
        let second = match poll_once_and_cancel(link.recv()) {
            Poll::Ready(r) => r.expect("recv"),
            Poll::Pending => panic!("the queued frame should be ready"),
        };
        assert_eq!(second.received.header.sequence, 1);
    }

    async fn tcpin() -> Link {
        let ep = Endpoint::TcpIn {
            bind: LOOPBACK.parse().expect("addr"),
        };
        Link::open(&ep, cfg()).await.expect("open tcpin")
    }

    async fn read_frame(stream: &mut TcpStream) -> (u32, u8, u8, u32) {
        let mut buf = Vec::new();
        let mut chunk = [0u8; 512];
        loop {
            let mut rejected = Rejected::default();
            if let frame::Scan::Frame { skipped, .. } = frame::scan(&buf, false, &mut rejected) {
                let f = frame::frame_at(&buf[skipped..]).expect("frame");
                return (
                    f.system_id(),
                    f.component_id(),
                    f.sequence(),
                    f.message_id(),
                );
            }
            let n = stream.read(&mut chunk).await.expect("read");
            assert!(n > 0, "closed before a frame arrived");
            buf.extend(&chunk[..n]);
        }
    }

    #[tokio::test]
    async fn tcpin_serves_a_client_and_accepts_the_next_after_a_disconnect() {
        let link = Arc::new(tcpin().await);
        assert_eq!(
            link.try_send(&setpoint()).expect("send"),
            SendOutcome::NoPeer
        );
        let addr = link_addr(&link);

        let mut first = TcpStream::connect(addr).await.expect("connect");
        first.write_all(&vehicle_frame(0)).await.expect("write");
        let got = link.recv().await.expect("recv");
        assert_eq!(got.source, first.local_addr().ok());
        assert!(got.from_locked_peer);
        assert!(matches!(
            link.try_send(&setpoint()),
            Ok(SendOutcome::Sent { .. })
        ));
        assert_eq!(read_frame(&mut first).await, (1, 191, 0, 84));
        drop(first);

        // recv notices the disconnect and waits for the next client.
        let receiver = tokio::spawn({
            let link = Arc::clone(&link);
            async move { link.recv().await }
        });
        let mut second = TcpStream::connect(addr).await.expect("connect");
        second.write_all(&vehicle_frame(5)).await.expect("write");
        let got = receiver.await.expect("join").expect("recv");
        assert_eq!(got.received.header.sequence, 5);
        assert_eq!(got.source, second.local_addr().ok());
        assert!(matches!(
            link.try_send(&setpoint()),
            Ok(SendOutcome::Sent { .. })
        ));
        assert_eq!(read_frame(&mut second).await, (1, 191, 1, 84));
        assert_eq!(link.stats().disconnects, 1);
    }

    #[tokio::test]
    async fn tcp_frame_split_across_writes_survives_a_cancelled_recv() {
        let link = tcpin().await;
        let mut client = TcpStream::connect(link_addr(&link)).await.expect("connect");
        let bytes = vehicle_frame(9);
        let (head, tail) = bytes.split_at(5);
        client.write_all(head).await.expect("write");
        // Poll (and cancel) recv until it has consumed the first half: no fixed sleep, just
        // bounded retries while the kernel delivers.
        let mut consumed = false;
        for _ in 0..2_000 {
            assert!(poll_once_and_cancel(link.recv()).is_pending());
            if link.stats().bytes >= head.len() as u64 {
                consumed = true;
                break;
            }
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        assert!(consumed, "the first half never arrived");
        client.write_all(tail).await.expect("write");
        let got = link.recv().await.expect("recv");
        assert_eq!(got.received.header.sequence, 9);
        assert_eq!(link.stats().bytes_skipped, 0);
    }

    #[tokio::test]
    async fn tcpout_reports_a_closed_server() {
        let listener = TcpListener::bind(LOOPBACK).await.expect("bind");
        let port = listener.local_addr().expect("addr").port();
        let ep = Endpoint::TcpOut {
            remote: Remote {
                host: "127.0.0.1".into(),
                port,
            },
        };
        let link = Link::open(&ep, cfg()).await.expect("open");
        let (mut server, _) = listener.accept().await.expect("accept");
        server.write_all(&vehicle_frame(3)).await.expect("write");
        assert_eq!(link.recv().await.expect("recv").received.header.sequence, 3);
        assert!(matches!(
            link.try_send(&setpoint()),
            Ok(SendOutcome::Sent { .. })
        ));
        assert_eq!(read_frame(&mut server).await, (1, 191, 0, 84));
        drop(server);
        assert!(matches!(link.recv().await, Err(LinkError::Closed)));
    }

    #[tokio::test]
    async fn tcp_sends_drop_instead_of_blocking_and_never_corrupt_the_stream() {
        let link = tcpin().await;
        let mut client = TcpStream::connect(link_addr(&link)).await.expect("connect");
        client.write_all(&vehicle_frame(0)).await.expect("write");
        link.recv().await.expect("recv");

        // The client reads nothing, so the kernel buffers fill and sends start to drop.
        let mut sent = 0u64;
        let mut dropped = false;
        for _ in 0..2_000_000 {
            match link.try_send(&setpoint()).expect("send") {
                SendOutcome::Sent { .. } => sent += 1,
                SendOutcome::Dropped => {
                    dropped = true;
                    break;
                }
                SendOutcome::NoPeer => panic!("client vanished"),
            }
        }
        assert!(dropped, "never dropped after {sent} frames");
        assert_eq!(link.stats().sent.dropped_would_block, 1);

        // Drain the client while sending a marker frame until it goes out (flushing any
        // partially written frame first), then check every byte parses.
        let marker = Outbound::Heartbeat(CompanionHeartbeat { system_status: 5 });
        let reader = tokio::spawn(async move {
            let mut all = Vec::new();
            let mut chunk = vec![0u8; 64 * 1024];
            loop {
                let n = client.read(&mut chunk).await.expect("read");
                assert!(n > 0, "closed early");
                all.extend(&chunk[..n]);
                let mut rejected = Rejected::default();
                let mut rest = &all[..];
                let mut frames = 0u64;
                let mut saw_marker = false;
                while let frame::Scan::Frame { skipped, len } =
                    frame::scan(rest, false, &mut rejected)
                {
                    assert_eq!(skipped, 0, "stream corrupted after {frames} frames");
                    let f = frame::frame_at(&rest[..len]).expect("frame");
                    saw_marker |= f.message_id() == 0;
                    frames += 1;
                    rest = &rest[len..];
                }
                if saw_marker {
                    return frames;
                }
            }
        });
        let mut marker_sent = false;
        for _ in 0..10_000 {
            if let SendOutcome::Sent { .. } = link.try_send(&marker).expect("send") {
                marker_sent = true;
                break;
            }
            tokio::task::yield_now().await;
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        assert!(marker_sent);
        let frames = reader.await.expect("join");
        assert_eq!(frames, sent + 1);
    }

    fn temp_store(name: &str) -> Arc<TimestampStore> {
        let dir = std::env::temp_dir().join(format!(
            "fxtrack-transport-{name}-{}-{}",
            std::process::id(),
            timestamp_now()
        ));
        std::fs::create_dir_all(&dir).expect("dir");
        Arc::new(TimestampStore::open(dir.join("k.timestamp"), timestamp_now()).expect("store"))
    }

    #[tokio::test]
    async fn signed_link_signs_verifies_and_rejects_replays_and_wrong_keys() {
        let key = Arc::new(SigningKey::from_bytes([9; 32]));
        let mut config = cfg();
        config.signing = Some(SigningConfig {
            key: Arc::clone(&key),
            link_id: 3,
            timestamps: temp_store("signed"),
            sign_outgoing: true,
        });
        config.accept_unsigned = true;
        let ep = Endpoint::UdpIn {
            bind: LOOPBACK.parse().expect("addr"),
        };
        let link = Link::open(&ep, config).await.expect("open");
        let vehicle = peer_socket().await;
        link.lock_peer(vehicle.local_addr().expect("addr"));

        // Outgoing frames are signed with our key, link id and increasing timestamps.
        let mut verifier = Verifier::new(Arc::clone(&key));
        for _ in 0..2 {
            link.try_send(&setpoint()).expect("send");
            let mut buf = [0u8; 512];
            let (n, _) = vehicle.recv_from(&mut buf).await.expect("recv");
            let f = frame::frame_at(&buf[..n]).expect("frame");
            assert!(f.is_signed());
            assert_eq!(verifier.check(f.bytes(), timestamp_now()), Verdict::Valid);
        }
        assert_eq!(link.stats().sent.signed, 2);

        let to = link_addr(&link);
        let now = timestamp_now();
        let good = signed_vehicle_frame(0, Some((&key, now)));
        vehicle.send_to(&good, to).await.expect("send");
        let got = link.recv().await.expect("recv");
        assert!(got.received.header.signed);

        vehicle.send_to(&good, to).await.expect("replay");
        let wrong = SigningKey::from_bytes([8; 32]);
        vehicle
            .send_to(&signed_vehicle_frame(1, Some((&wrong, now + 1))), to)
            .await
            .expect("send");
        vehicle.send_to(&vehicle_frame(2), to).await.expect("send");
        let got = link.recv().await.expect("recv");
        assert_eq!(
            got.received.header.sequence, 2,
            "only the unsigned frame got through"
        );
        assert!(!got.received.header.signed);

        let s = link.stats();
        assert_eq!(s.signed_frames, 1);
        assert_eq!(s.replayed, 1);
        assert_eq!(s.bad_signature, 1);
        assert_eq!(s.unsigned_frames, 1);
    }
}
