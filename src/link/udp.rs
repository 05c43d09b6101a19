//! UDP links (`udpin`, `udpout`, `udpbcast`) on a tokio `UdpSocket`: every datagram is
//! decoded completely, each frame returned with its source address; sends go to the locked
//! peer only (or the fixed `udpout` peer, or the broadcast address until a peer is locked).
//! See [`crate::link::transport`] for the behaviour a `Link` promises.

use std::collections::VecDeque;
use std::io;
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};
use std::sync::Mutex;

use tokio::net::UdpSocket;

use crate::link::codec::EncodedFrame;
use crate::link::inbound::InboundDecoder;
use crate::link::io::{Incoming, LinkError, SendOutcome, lock};
use crate::link::signing;
use crate::link::stats::LinkStats;

/// Largest UDP payload; a smaller buffer would truncate datagrams silently.
const UDP_BUFFER: usize = 65_536;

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

/// A UDP link's socket, destination and receive state.
pub(crate) struct Udp {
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
    /// `udpin`: binds `bind`; nothing is sent until a peer is locked.
    pub(crate) async fn listen(bind: SocketAddr, decoder: InboundDecoder) -> io::Result<Self> {
        let socket = UdpSocket::bind(bind).await?;
        socket.writable().await?;
        Ok(Self::new(socket, UdpKind::Listen, None, decoder))
    }

    /// `udpout`: sends to `peer` from an ephemeral port of its address family.
    pub(crate) async fn fixed(peer: SocketAddr, decoder: InboundDecoder) -> io::Result<Self> {
        let socket = UdpSocket::bind(unspecified_for(peer)).await?;
        socket.writable().await?;
        Ok(Self::new(socket, UdpKind::Fixed, Some(peer), decoder))
    }

    /// `udpbcast`: sends to `broadcast` until a peer is locked.
    pub(crate) async fn broadcast(
        broadcast: SocketAddr,
        decoder: InboundDecoder,
    ) -> io::Result<Self> {
        let socket = UdpSocket::bind(unspecified_for(broadcast)).await?;
        socket.set_broadcast(true)?;
        socket.writable().await?;
        Ok(Self::new(
            socket,
            UdpKind::Broadcast(broadcast),
            None,
            decoder,
        ))
    }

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

    /// The address sends go to, once known (always for `udpout`).
    pub(crate) fn peer(&self) -> Option<SocketAddr> {
        *lock(&self.peer)
    }

    /// The bound socket address.
    pub(crate) fn local_addr(&self) -> Option<SocketAddr> {
        self.socket.local_addr().ok()
    }

    /// Moves the destination to `addr` (ignored on `udpout`, whose peer is fixed).
    pub(crate) fn lock_peer(&self, addr: SocketAddr) {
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

    /// The next frame; every frame of a datagram is decoded at once and queued. Cancel-safe.
    pub(crate) async fn recv(&self, stats: &Mutex<LinkStats>) -> Result<Incoming, LinkError> {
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

    /// Sends one frame to the destination without waiting.
    pub(crate) fn try_write(&self, frame: &EncodedFrame) -> Result<SendOutcome, LinkError> {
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

#[cfg(test)]
mod tests {
    use std::io;
    use std::net::{IpAddr, Ipv4Addr, SocketAddr};
    use std::task::Poll;

    use crate::link::endpoint::{Endpoint, Remote};
    use crate::link::io::SendOutcome;
    use crate::link::messages::{Inbound, LinkId};
    use crate::link::test_support::{
        cfg, frames_at, link_addr, peer_socket, poll_once_and_cancel, setpoint, udpin,
        vehicle_frame,
    };
    use crate::link::transport::Link;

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
}
