//! TCP links: `tcpout` connects at open and reports [`LinkError::Closed`] when the server
//! goes away; `tcpin` listens, serves one client at a time and accepts the next after a
//! disconnect. Frames may span reads (reassembled by the shared
//! [`StreamBuffer`](crate::link::inbound)); a partially written frame is finished before
//! anything new so the stream is never corrupted.

use std::collections::VecDeque;
use std::io;
use std::net::SocketAddr;
use std::sync::Mutex;

use tokio::io::AsyncReadExt;
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};
use tokio::net::{TcpListener, TcpStream};

use crate::link::codec::EncodedFrame;
use crate::link::inbound::{InboundDecoder, StreamBuffer};
use crate::link::io::{Incoming, LinkError, SendOutcome, lock};
use crate::link::signing;
use crate::link::stats::LinkStats;

/// A TCP link: the listener (`tcpin`) or connection (`tcpout`), split into receive and send
/// halves.
pub(crate) struct Tcp {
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
    /// `tcpin`: listens on `bind`; the first client is accepted inside [`recv`](Self::recv).
    pub(crate) async fn listen(bind: SocketAddr, decoder: InboundDecoder) -> io::Result<Self> {
        Self::server(TcpListener::bind(bind).await?, decoder)
    }

    /// `tcpout`: connects to `addr`.
    pub(crate) async fn connect(addr: SocketAddr, decoder: InboundDecoder) -> io::Result<Self> {
        Self::client(TcpStream::connect(addr).await?, decoder)
    }

    /// The connected peer, if any.
    pub(crate) fn peer(&self) -> Option<SocketAddr> {
        lock(&self.tx).as_ref().map(|tx| tx.peer)
    }

    /// The listener's or the connection's local address.
    pub(crate) fn local_addr(&self) -> SocketAddr {
        self.local
    }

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
    pub(crate) async fn recv(&self, stats: &Mutex<LinkStats>) -> Result<Incoming, LinkError> {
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

    /// Writes one frame without waiting, finishing a partially written one first.
    pub(crate) fn try_write(&self, frame: &EncodedFrame) -> Result<SendOutcome, LinkError> {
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
    use std::sync::Arc;
    use std::time::Duration;

    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    use tokio::net::{TcpListener, TcpStream};

    use crate::link::endpoint::{Endpoint, Remote};
    use crate::link::frame;
    use crate::link::io::{LinkError, SendOutcome};
    use crate::link::messages::{CompanionHeartbeat, Outbound};
    use crate::link::stats::Rejected;
    use crate::link::test_support::{
        LOOPBACK, cfg, link_addr, poll_once_and_cancel, setpoint, vehicle_frame,
    };
    use crate::link::transport::Link;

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
}
