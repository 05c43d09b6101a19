//! The flight clock: the time every sequencing timer of a session runs on (prestream,
//! retries, heartbeats, staleness), kept as a lead over the caller's clock.
//!
//! Between two estimates it advances by the larger of the caller's elapsed time and the
//! vehicle's (stamps, capped at 1 s per step), so it never runs slower than real time (a
//! silent vehicle still times out) and keeps pace with a simulator running faster than real
//! time in lockstep, where a "1 s prestream" must be 1 s of vehicle time. Only stamps the
//! supervisor accepted move it: a glitched stamp, or another system's clock behind the same
//! address, would leap it forward and trip the staleness failsafe. So a stamp is first
//! *proposed* ([`FlightClock::propose`], nothing changes) and *committed* once accepted.

use std::time::Duration;

/// The largest step one vehicle stamp may add to the flight clock.
const MAX_STEP: Duration = Duration::from_secs(1);

/// The flight clock's state: its lead over the caller's clock and the last accepted stamp.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FlightClock {
    /// How far the flight clock is ahead of the caller's clock.
    lead: Duration,
    /// Caller time and vehicle stamp (us) of the last accepted estimate.
    last_stamp: Option<(Duration, u64)>,
}

/// A proposed reading of the flight clock for a vehicle stamp, see [`FlightClock::propose`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stamped {
    /// Caller time the stamp arrived.
    local: Duration,
    /// The vehicle stamp, us.
    time_us: u64,
    /// The lead if the stamp is accepted.
    lead: Duration,
}

impl Stamped {
    /// The flight time of the stamp's arrival, as if it were accepted.
    pub fn now(&self) -> Duration {
        self.local + self.lead
    }
}

impl FlightClock {
    /// The flight clock at caller time `local`.
    pub fn now(&self, local: Duration) -> Duration {
        local + self.lead
    }

    /// A flight-clock deadline in the caller's clock.
    pub fn local_deadline(&self, flight: Duration) -> Duration {
        flight.saturating_sub(self.lead)
    }

    /// The clock as the vehicle stamp `time_us`, received at caller time `local`, would pace
    /// it (the vehicle's time since its last accepted stamp, capped at 1 s, beyond the caller
    /// time elapsed). Nothing changes until [`FlightClock::commit`].
    pub fn propose(&self, local: Duration, time_us: u64) -> Stamped {
        let lead = match self.last_stamp {
            Some((at, stamp)) if time_us > stamp => {
                let vehicle = Duration::from_micros(time_us - stamp).min(MAX_STEP);
                let elapsed = local.saturating_sub(at);
                self.lead + vehicle.saturating_sub(elapsed)
            }
            _ => self.lead,
        };
        Stamped {
            local,
            time_us,
            lead,
        }
    }

    /// Accepts a proposed stamp: the lead moves, and the stamp becomes the reference for the
    /// next one unless it is not newer than the current reference.
    pub fn commit(&mut self, s: Stamped) {
        self.lead = s.lead;
        if self.last_stamp.is_none_or(|(_, stamp)| s.time_us > stamp) {
            self.last_stamp = Some((s.local, s.time_us));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    #[test]
    fn follows_the_caller_until_a_stamp_is_committed() {
        let mut c = FlightClock::default();
        assert_eq!(c.now(ms(250)), ms(250));
        let first = c.propose(ms(100), 5_000_000);
        assert_eq!(
            first.now(),
            ms(100),
            "the first stamp only sets the reference"
        );
        c.commit(first);
        assert_eq!(c.now(ms(300)), ms(300));
    }

    #[test]
    fn a_faster_vehicle_leads_and_a_proposal_changes_nothing() {
        let mut c = FlightClock::default();
        c.commit(c.propose(ms(0), 1_000_000));
        // 100 ms of vehicle time in 20 ms of caller time (lockstep, 5x real time).
        let p = c.propose(ms(20), 1_100_000);
        assert_eq!(p.now(), ms(100));
        assert_eq!(c.now(ms(20)), ms(20), "only proposed");
        c.commit(p);
        assert_eq!(c.now(ms(20)), ms(100));
        assert_eq!(c.local_deadline(ms(150)), ms(70));
        assert_eq!(c.local_deadline(ms(10)), ms(0), "a past deadline saturates");
    }

    #[test]
    fn a_slower_vehicle_never_slows_the_clock() {
        let mut c = FlightClock::default();
        c.commit(c.propose(ms(0), 1_000_000));
        // 10 ms of vehicle time in 500 ms of caller time: the caller's clock wins.
        let p = c.propose(ms(500), 1_010_000);
        assert_eq!(p.now(), ms(500));
        c.commit(p);
        assert_eq!(c.now(ms(600)), ms(600));
    }

    #[test]
    fn one_stamp_adds_at_most_a_second() {
        let mut c = FlightClock::default();
        c.commit(c.propose(ms(0), 0));
        let p = c.propose(ms(0), 3_600_000_000);
        assert_eq!(p.now(), Duration::from_secs(1));
    }

    #[test]
    fn old_or_repeated_stamps_add_nothing_and_keep_the_reference() {
        let mut c = FlightClock::default();
        c.commit(c.propose(ms(0), 2_000_000));
        for stamp in [2_000_000, 1_000_000] {
            let p = c.propose(ms(10), stamp);
            assert_eq!(p.now(), ms(10));
            c.commit(p);
        }
        // The reference is still (0 ms, 2 s): 50 ms of vehicle time beyond it in 60 ms.
        assert_eq!(c.propose(ms(60), 2_050_000).now(), ms(60));
        assert_eq!(c.propose(ms(20), 2_050_000).now(), ms(50));
    }
}
