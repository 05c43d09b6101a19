//! Hints for the person at the terminal while fxtrack waits on the vehicle: the line that
//! says where fxtrack waits ([`waiting_line`]) and the hints that follow while nothing comes.

use std::net::SocketAddr;
use std::time::Duration;

use crate::link::Endpoint;
use crate::vehicle::Phase;

/// What fxtrack says once its vehicle link is open: where it listens (`udpin`, `tcpin`,
/// with the bound address, which tells a port-0 test where to send), where it sends
/// (`udpout`, `udpbcast`), whom it is connected to (`tcpout`, already connected when the
/// link opens) or which device it reads, then that it waits for the vehicle. `local` is the
/// link's local address, if it has one.
pub fn waiting_line(endpoint: &Endpoint, local: Option<SocketAddr>) -> String {
    let from = |what: &str| match local {
        Some(a) => format!("{what} (from {a})"),
        None => what.to_owned(),
    };
    let where_ = match endpoint {
        Endpoint::UdpIn { bind } => format!("listening on udp {}", local.unwrap_or(*bind)),
        Endpoint::TcpIn { bind } => format!("listening on tcp {}", local.unwrap_or(*bind)),
        Endpoint::UdpOut { remote } => from(&format!("sending to udp {remote}")),
        Endpoint::UdpBcast { broadcast } => from(&format!("broadcasting to udp {broadcast}")),
        Endpoint::TcpOut { remote } => from(&format!("connected to tcp {remote}")),
        Endpoint::Serial { path, baud } => format!("on serial {path} at {baud} baud"),
    };
    format!("{where_}; waiting for the vehicle (Ctrl-C stops)")
}

/// Hints while fxtrack waits on the vehicle, for the person at the terminal: the first after
/// [`WaitNotices::FIRST`] in a waiting phase, then every [`WaitNotices::EVERY`], saying what
/// is missing. A companion computer may well start before its autopilot, so waiting is not an
/// error; silence would just leave the user guessing.
#[derive(Debug, Clone)]
pub struct WaitNotices {
    phase: Phase,
    since: Duration,
    next: Duration,
}

impl WaitNotices {
    /// Wait before the first hint.
    pub const FIRST: Duration = Duration::from_secs(5);
    /// Interval of the later hints.
    pub const EVERY: Duration = Duration::from_secs(10);

    /// Starts in [`Phase::WaitVehicle`] at `now`.
    pub fn new(now: Duration) -> Self {
        Self {
            phase: Phase::WaitVehicle,
            since: now,
            next: now + Self::FIRST,
        }
    }

    /// The hint due at `now` in `phase`, if any; `rejected` counts the estimates the
    /// supervisor refused so far (asked only when a hint is due).
    pub fn poll(
        &mut self,
        phase: Phase,
        now: Duration,
        rejected: impl FnOnce() -> u64,
    ) -> Option<String> {
        if phase != self.phase {
            *self = Self {
                phase,
                since: now,
                next: now + Self::FIRST,
            };
            return None;
        }
        if now < self.next {
            return None;
        }
        self.next = now + Self::EVERY;
        let waited = now.saturating_sub(self.since).as_secs();
        match phase {
            Phase::WaitVehicle => Some(format!(
                "still no autopilot HEARTBEAT after {waited} s: check that the autopilot sends \
                 MAVLink to this connection (PX4 SITL: udpin:0.0.0.0:14540, instance N on \
                 14540+N with system id N+1; ArduPilot SITL: tcp:127.0.0.1:5762, instance I on \
                 5762+10*I; with udpout, the vehicle must listen at that address)"
            )),
            Phase::WaitEstimate => Some(format!(
                "vehicle found, but no valid position estimate after {waited} s ({} \
                 rejected): check the autopilot's estimator (GPS, flow or vision) and that \
                 LOCAL_POSITION_NED streams",
                rejected()
            )),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(secs: f64) -> Duration {
        Duration::from_secs_f64(secs)
    }

    #[test]
    fn wait_hints_come_after_five_seconds_then_every_ten() {
        let mut n = WaitNotices::new(Duration::ZERO);
        assert_eq!(n.poll(Phase::WaitVehicle, s(4.9), || 0), None);
        let first = n
            .poll(Phase::WaitVehicle, s(5.0), || 0)
            .expect("first hint");
        assert!(
            first.contains("no autopilot HEARTBEAT after 5 s"),
            "{first}"
        );
        assert_eq!(n.poll(Phase::WaitVehicle, s(14.9), || 0), None);
        assert!(n.poll(Phase::WaitVehicle, s(15.0), || 0).is_some());
        // A new phase restarts the clock and changes the hint.
        assert_eq!(n.poll(Phase::WaitEstimate, s(16.0), || 0), None);
        assert_eq!(n.poll(Phase::WaitEstimate, s(20.9), || 3), None);
        let est = n
            .poll(Phase::WaitEstimate, s(21.0), || 3)
            .expect("estimate hint");
        assert!(
            est.contains("no valid position estimate after 5 s (3 rejected)"),
            "{est}"
        );
        // Flying phases never get a hint.
        assert_eq!(n.poll(Phase::Tracking, s(22.0), || 0), None);
        assert_eq!(n.poll(Phase::Tracking, s(100.0), || 0), None);
    }

    #[test]
    fn the_no_heartbeat_hint_names_the_sitl_instance_ports() {
        let mut n = WaitNotices::new(Duration::ZERO);
        let hint = n.poll(Phase::WaitVehicle, s(5.0), || 0).expect("hint");
        for part in [
            "udpin:0.0.0.0:14540",
            "instance N on 14540+N with system id N+1",
            "tcp:127.0.0.1:5762",
        ] {
            assert!(hint.contains(part), "{part} missing from: {hint}");
        }
    }

    #[test]
    fn the_waiting_line_says_listening_only_for_listening_links() {
        use crate::link::parse_endpoint;
        let line = |ep: &str, local: Option<&str>| {
            let ep = parse_endpoint(ep, None).expect("endpoint");
            waiting_line(&ep, local.map(|a| a.parse().expect("addr")))
        };
        assert_eq!(
            line("tcp:127.0.0.1:5762", Some("127.0.0.1:54072")),
            "connected to tcp 127.0.0.1:5762 (from 127.0.0.1:54072); waiting for the vehicle \
             (Ctrl-C stops)"
        );
        assert_eq!(
            line("udpin:0.0.0.0:0", Some("0.0.0.0:40123")),
            "listening on udp 0.0.0.0:40123; waiting for the vehicle (Ctrl-C stops)"
        );
        assert!(line("tcpin:0.0.0.0:5760", None).starts_with("listening on tcp 0.0.0.0:5760;"));
        assert!(
            line("udpout:127.0.0.1:14580", Some("0.0.0.0:5000"))
                .starts_with("sending to udp 127.0.0.1:14580 (from 0.0.0.0:5000);")
        );
        assert!(line("serial:/dev/ttyACM0:921600", None).starts_with("on serial /dev/ttyACM0"));
        for ep in [
            "tcp:127.0.0.1:5762",
            "udpout:10.0.0.2:14540",
            "udpin:0.0.0.0:1",
        ] {
            let l = line(ep, Some("127.0.0.1:1"));
            assert!(!l.contains("Some("), "{l}");
            assert_eq!(l.contains("listening"), ep.starts_with("udpin"), "{l}");
        }
    }
}
