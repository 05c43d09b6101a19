//! Shared pieces of the link's socket tests (`transport`, `udp`, `tcp`): the vehicle's
//! frames, a setpoint to send, a loopback peer and a reader of what arrived there.

use std::future::Future;
use std::net::SocketAddr;
use std::pin::pin;
use std::task::{Context, Poll, Waker};

use tokio::net::UdpSocket;

use crate::control::types::Vec3;
use crate::link::endpoint::Endpoint;
use crate::link::frame;
use crate::link::messages::{AccelSetpoint, LinkId, Outbound, Target};
use crate::link::signing::SigningKey;
use crate::link::stats::Rejected;
use crate::link::transport::{Link, LinkConfig};

/// Bind address of every test socket: loopback, ephemeral port.
pub(crate) const LOOPBACK: &str = "127.0.0.1:0";

/// An unsigned HEARTBEAT from the vehicle (system 1, component 1).
pub(crate) fn vehicle_frame(sequence: u8) -> Vec<u8> {
    signed_vehicle_frame(sequence, None)
}

/// A HEARTBEAT from the vehicle, signed with `(key, timestamp)` if given.
pub(crate) fn signed_vehicle_frame(sequence: u8, sign: Option<(&SigningKey, u64)>) -> Vec<u8> {
    crate::link::fixtures::vehicle_heartbeat(sequence, sign)
}

/// An acceleration setpoint for the vehicle (message 84 on the wire).
pub(crate) fn setpoint() -> Outbound {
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

/// The vehicle link as system 1, component 191, unsigned.
pub(crate) fn cfg() -> LinkConfig {
    LinkConfig::new(LinkId::Vehicle, 1, 191)
}

/// A `udpin` link on loopback.
pub(crate) async fn udpin() -> Link {
    let ep = Endpoint::UdpIn {
        bind: LOOPBACK.parse().expect("addr"),
    };
    Link::open(&ep, cfg()).await.expect("open udpin")
}

/// A UDP socket standing for the vehicle or another host.
pub(crate) async fn peer_socket() -> UdpSocket {
    UdpSocket::bind(LOOPBACK).await.expect("bind")
}

/// Where the link listens.
pub(crate) fn link_addr(link: &Link) -> SocketAddr {
    link.local_addr().expect("local addr")
}

/// Receives one datagram and returns the frames' (system, component, sequence, id).
pub(crate) async fn frames_at(socket: &UdpSocket) -> Vec<(u32, u8, u8, u32)> {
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

/// Polls `fut` once with a waker that never fires, then drops it: a cancellation at an
/// await point, without timers.
pub(crate) fn poll_once_and_cancel<F: Future>(fut: F) -> Poll<F::Output> {
    let mut fut = pin!(fut);
    fut.as_mut().poll(&mut Context::from_waker(Waker::noop()))
}
