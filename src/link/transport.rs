//! The async link: one per connection (the vehicle link, the optional GCS link), shared by a
//! receive task and the send paths (`&self` methods, hold it in an `Arc`).
//!
//! [`Link`] joins the sans-IO halves, `inbound` (bytes -> messages) and `outbound` (messages
//! -> bytes: sequence numbers, signing, framing), to one transport, `udp`, `tcp` or
//! `serial`, which only moves bytes.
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

use std::io;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};

use crate::link::endpoint::{Endpoint, Remote};
use crate::link::inbound::InboundDecoder;
use crate::link::io::{Incoming, LinkError, SendOutcome, lock};
use crate::link::messages::{LinkId, Outbound};
use crate::link::outbound::OutboundEncoder;
use crate::link::serial::Serial;
use crate::link::signing::{self, SigningConfig, Verifier};
use crate::link::stats::LinkStats;
use crate::link::tap::{self, FrameTap, TapSlot};
use crate::link::tcp::Tcp;
use crate::link::udp::Udp;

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
    /// The tap that sees every frame sent and received, once attached.
    tap: TapSlot,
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
        let tap: TapSlot = Arc::default();
        let decoder =
            InboundDecoder::new(cfg.link, verifier, cfg.accept_unsigned).with_tap(Arc::clone(&tap));
        let open_err = |source| LinkError::Open {
            endpoint: endpoint.to_string(),
            source,
        };
        let transport = match endpoint {
            Endpoint::UdpIn { bind } => {
                Transport::Udp(Udp::listen(*bind, decoder).await.map_err(open_err)?)
            }
            Endpoint::UdpOut { remote } => {
                let peer = resolve(remote).await?;
                Transport::Udp(Udp::fixed(peer, decoder).await.map_err(open_err)?)
            }
            Endpoint::UdpBcast { broadcast } => Transport::Udp(
                Udp::broadcast(*broadcast, decoder)
                    .await
                    .map_err(open_err)?,
            ),
            Endpoint::TcpIn { bind } => {
                Transport::Tcp(Tcp::listen(*bind, decoder).await.map_err(open_err)?)
            }
            Endpoint::TcpOut { remote } => {
                let addr = resolve(remote).await?;
                Transport::Tcp(Tcp::connect(addr, decoder).await.map_err(open_err)?)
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
        if let SendOutcome::Sent { .. } = outcome {
            tap::record(&self.tap, frame.as_bytes());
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

    /// Passes every frame this link sends and receives from now on to `tap` (the flight
    /// log's `.tlog` writer, for one). A link has at most one tap; later calls are ignored
    /// and return `false`.
    pub fn attach_tap(&self, tap: Arc<dyn FrameTap>) -> bool {
        self.tap.set(tap).is_ok()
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
            Transport::Udp(u) => u.peer(),
            Transport::Tcp(t) => t.peer(),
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
            Transport::Udp(u) => u.local_addr(),
            Transport::Tcp(t) => Some(t.local_addr()),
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

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::control::types::Vec3;
    use crate::link::codec::EncodeError;
    use crate::link::frame;
    use crate::link::messages::{AccelSetpoint, Outbound, Target};
    use crate::link::signing::{SigningKey, TimestampStore, Verdict, Verifier, timestamp_now};
    use crate::link::test_support::{
        LOOPBACK, cfg, frames_at, link_addr, peer_socket, setpoint, signed_vehicle_frame, udpin,
        vehicle_frame,
    };

    #[test]
    fn link_can_be_shared_between_tasks() {
        fn shareable<T: Send + Sync + 'static>() {}
        shareable::<Link>();
        shareable::<Arc<Link>>();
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
