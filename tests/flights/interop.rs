//! Interoperability with vehicles that listen: fxtrack on `udpout` must speak first (its own
//! HEARTBEAT at once, whatever `[link] system_id` is), as MAVSDK and MAVROS do, or a vehicle
//! behind a pymavlink `udpin` endpoint or a mavlink-router server never answers.

use crate::common;

use std::time::Duration;

use fxtrack::link::messages::{Inbound, LinkId};
use fxtrack::link::parse_endpoint;
use fxtrack::link::stats::Rejected;
use fxtrack::params::Settings;
use fxtrack::pilot::PilotConfig;
use fxtrack::service::{PROVISIONAL_SYSTEM_ID, Service, ServiceConfig};
use fxtrack::sitl::{Stub, project_root};
use fxtrack::trajectory::Trajectory;
use tokio::net::UdpSocket;

fn config(vehicle: &str, system_id: u8, duration: f64) -> ServiceConfig {
    ServiceConfig {
        vehicle: parse_endpoint(vehicle, None).expect("endpoint"),
        gcs: None,
        component_id: 191,
        signing: None,
        accept_unsigned_telemetry: false,
        pilot: PilotConfig {
            settings: Settings::flight(),
            trajectory: Trajectory::Hover { altitude: 0.0 },
            duration: Some(duration),
            component_id: 191,
            system_id,
            require_signed: false,
            chosen: Vec::new(),
        },
        linger: Duration::from_secs(1),
        params_store: None,
    }
}

/// Runs `service` on its own task until the returned sender fires (or is dropped).
fn run_until_stopped(
    service: Service,
) -> (
    tokio::sync::oneshot::Sender<()>,
    tokio::task::JoinHandle<Result<fxtrack::service::FlightReport, fxtrack::service::ServiceError>>,
) {
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let run = tokio::spawn(async move {
        service
            .run(
                async {
                    let _ = stop_rx.await;
                },
                |_| {},
            )
            .await
    });
    (stop_tx, run)
}

/// A silent UDP peer: fxtrack's first datagram must arrive without the peer having sent
/// anything, and must be fxtrack's HEARTBEAT from component 191.
async fn first_heartbeat_from_udpout(system_id: u8) -> (u32, u8) {
    let peer = UdpSocket::bind("127.0.0.1:0").await.expect("bind");
    let port = peer.local_addr().expect("addr").port();
    let service = Service::open(config(&format!("udpout:127.0.0.1:{port}"), system_id, 5.0))
        .await
        .expect("service opens");
    let (stop_tx, run) = run_until_stopped(service);
    let mut buf = vec![0u8; 2048];
    let (n, _) = tokio::time::timeout(Duration::from_secs(3), peer.recv_from(&mut buf))
        .await
        .expect("fxtrack sent nothing within 3 s to a listening vehicle")
        .expect("recv");
    let mut rejected = Rejected::default();
    let frames = common::frames::decode_datagram(&buf[..n], LinkId::Vehicle, &mut rejected);
    let _ = stop_tx.send(());
    run.await.expect("service task").expect("service ends");
    let first = frames.first().expect("a valid MAVLink frame");
    assert!(
        matches!(first.message, Inbound::Heartbeat(_)),
        "first frame is not a HEARTBEAT: {:?}",
        first.message
    );
    (first.header.system_id, first.header.component_id)
}

#[tokio::test]
async fn udpout_heartbeats_at_once_with_auto_system_id() {
    let (sys, comp) = first_heartbeat_from_udpout(0).await;
    assert_eq!(sys, u32::from(PROVISIONAL_SYSTEM_ID));
    assert_eq!(comp, 191);
}

#[tokio::test]
async fn udpout_heartbeats_at_once_with_configured_system_id() {
    let (sys, comp) = first_heartbeat_from_udpout(7).await;
    assert_eq!(sys, 7);
    assert_eq!(comp, 191);
}

#[tokio::test]
async fn tcpout_heartbeats_at_once() {
    use tokio::io::AsyncReadExt;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .expect("bind");
    let port = listener.local_addr().expect("addr").port();
    let (accepted, service) = tokio::join!(
        listener.accept(),
        Service::open(config(&format!("tcpout:127.0.0.1:{port}"), 0, 5.0))
    );
    let (mut stream, _) = accepted.expect("accept");
    let service = service.expect("service opens");
    let (stop_tx, run) = run_until_stopped(service);
    let mut buf = vec![0u8; 256];
    let n = tokio::time::timeout(Duration::from_secs(3), stream.read(&mut buf))
        .await
        .expect("fxtrack sent nothing within 3 s over tcpout")
        .expect("read");
    let mut rejected = Rejected::default();
    let frames = common::frames::decode_datagram(&buf[..n], LinkId::Vehicle, &mut rejected);
    let _ = stop_tx.send(());
    let _ = run.await.expect("service task");
    let first = frames.first().expect("a complete frame in the first read");
    assert!(
        matches!(first.message, Inbound::Heartbeat(_)),
        "{:?}",
        first.message
    );
    assert_eq!(first.header.system_id, u32::from(PROVISIONAL_SYSTEM_ID));
}

/// The stub listening (`--connection udpin:127.0.0.1:0`), fxtrack connecting to it with
/// `udpout` and the default `system_id = 0`: the vehicle hears fxtrack first, answers, and
/// the flight runs to its end.
#[test]
fn flies_a_listening_stub_over_udpout() {
    let python = common::python().to_path_buf();
    let dir = common::scratch("interop-udpout");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    rt.block_on(async move {
        let truth = dir.join("truth.csv");
        let args: Vec<String> = [
            "--connection",
            "udpin:127.0.0.1:0",
            "--gcs",
            "none",
            "--lockstep",
            "--lockstep-timeout",
            "0.05",
            "--speed",
            "5",
            "--duration",
            "14",
            "--truth",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain([truth.display().to_string()])
        .collect();
        let stub = Stub::spawn(&project_root(), &python, &args)
            .await
            .expect("stub starts");
        let port = stub
            .ready
            .link_port
            .expect("the stub reports its link port");
        let service = Service::open(config(&format!("udpout:127.0.0.1:{port}"), 0, 3.0))
            .await
            .expect("service opens");
        // Record the flight as `fly --tlog` does.
        let tlog_path = dir.join("flight.tlog");
        let (sink, tlog_writer) = fxtrack::flightlog::tlog::create(&tlog_path).expect("tlog");
        service.record_tlog(&sink);
        let mut records = 0usize;
        let report = service
            .run(tokio::time::sleep(Duration::from_secs(60)), |_| {
                records += 1
            })
            .await
            .expect("service runs");
        let exit = tokio::time::timeout(Duration::from_secs(120), stub.wait())
            .await
            .expect("stub ends")
            .expect("stub exit");
        assert_eq!(exit.code, Some(0), "stub exit");
        assert!(
            report.succeeded(),
            "flight did not complete: {:?}",
            report.phases
        );
        assert!(records > 50, "only {records} records");
        assert!(report.vehicle_link.sent > 0);
        // The vehicle's own stream lost nothing on loopback, and is the one flagged.
        assert_eq!(report.vehicle_link.lost, Some(0));
        assert!(report.vehicle_link.senders.iter().any(|r| r.vehicle));
        // The .tlog holds both directions: the stub's estimates and fxtrack's setpoints,
        // every record written.
        let summary = tlog_writer.finish().expect("tlog finishes");
        assert_eq!(summary.dropped, 0);
        let samples = fxtrack::flightlog::tlog::read(&tlog_path).expect("tlog reads");
        assert_eq!(samples.skipped_bytes, 0);
        assert_eq!(samples.frames as u64, summary.written);
        assert!(
            samples.estimates.len() > 50,
            "{} estimates",
            samples.estimates.len()
        );
        let setpoints = samples
            .targets
            .iter()
            .filter(|t| t.component_id == 191)
            .count();
        assert!(setpoints > 50, "{setpoints} setpoints recorded");
    });
}
