//! Hints for the person at the terminal while fxtrack waits on the vehicle.

use std::time::Duration;

use crate::vehicle::Phase;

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
                 MAVLink to this connection (PX4's offboard link sends to UDP 14540; with \
                 udpout, the vehicle must listen at that address)"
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
}
