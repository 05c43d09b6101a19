//! The flight clock: the time every sequencing timer of a session runs on (prestream,
//! retries, heartbeats, staleness), kept as a lead over the caller's clock.
//!
//! It is the later of the caller's clock and the vehicle's clock as its stamps map onto the
//! flight clock, so it never runs slower than real time (a silent vehicle still times out)
//! and keeps pace with a simulator running faster than real time in lockstep, where a "1 s
//! prestream" must be 1 s of vehicle time. The vehicle's stamps are mapped through an
//! *anchor* (a stamp and its flight time), not step by step: adding each step's
//! `max(vehicle time, caller time)` would turn arrival jitter into speed (an estimate that
//! arrives 3 ms early adds 3 ms, one that arrives 3 ms late takes nothing back), and on
//! ArduCopter SITL's 50 Hz estimates over TCP (jitter sd 3 ms) that ran the clock 7 % fast:
//! fxtrack's 1 Hz heartbeat went out every 0.934 s. With the anchor the lead stays within the
//! jitter. The anchor follows the vehicle when it falls behind (a paused simulator) by more
//! than [`ANCHOR_SLACK`], so the vehicle leads again soon after it resumes.
//!
//! Only stamps the supervisor accepted move it: a glitched stamp, or another system's clock
//! behind the same address, would leap it forward and trip the staleness failsafe. So a
//! stamp is first *proposed* ([`FlightClock::propose`], nothing changes) and *committed*
//! once accepted; one stamp adds at most 1 s.

use std::time::Duration;

/// The largest step one vehicle stamp may add to the flight clock.
const MAX_STEP: Duration = Duration::from_secs(1);

/// How far the vehicle's mapped clock may fall behind the flight clock before the anchor
/// follows it: far more than any arrival jitter (milliseconds), far less than a pause.
pub const ANCHOR_SLACK: Duration = Duration::from_millis(250);

/// The flight clock's state: its lead over the caller's clock, the anchor mapping vehicle
/// stamps onto it, and the newest accepted stamp.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FlightClock {
    /// How far the flight clock is ahead of the caller's clock.
    lead: Duration,
    /// A vehicle stamp (us) and its flight time: stamp `s` maps to `flight + (s - stamp)`.
    anchor: Option<(Duration, u64)>,
    /// The newest accepted stamp, us.
    newest: u64,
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
    /// it: the later of the caller's clock and the stamp's mapped flight time, at most 1 s
    /// beyond the current lead. Nothing changes until [`FlightClock::commit`].
    pub fn propose(&self, local: Duration, time_us: u64) -> Stamped {
        let lead = match self.mapped(time_us) {
            Some(vehicle) => {
                let wanted = vehicle.saturating_sub(local).min(self.lead + MAX_STEP);
                self.lead.max(wanted)
            }
            None => self.lead,
        };
        Stamped {
            local,
            time_us,
            lead,
        }
    }

    /// The flight time the anchor maps `time_us` to; `None` before the first stamp and for
    /// stamps not newer than the anchor's.
    fn mapped(&self, time_us: u64) -> Option<Duration> {
        let (flight, stamp) = self.anchor?;
        (time_us > stamp).then(|| flight + Duration::from_micros(time_us - stamp))
    }

    /// Accepts a proposed stamp: the lead moves, and a stamp newer than every accepted one
    /// re-anchors the mapping at its mapped time, kept within [`ANCHOR_SLACK`] behind the
    /// flight clock and never ahead of it (a capped leap is not carried into later stamps).
    pub fn commit(&mut self, s: Stamped) {
        self.lead = s.lead;
        let now = s.now();
        match self.anchor {
            None => {
                self.anchor = Some((now, s.time_us));
                self.newest = s.time_us;
            }
            Some(_) if s.time_us > self.newest => {
                let mapped = self.mapped(s.time_us).unwrap_or(now);
                let at = mapped.max(now.saturating_sub(ANCHOR_SLACK)).min(now);
                self.anchor = Some((at, s.time_us));
                self.newest = s.time_us;
            }
            Some(_) => {}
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

    /// Arrival jitter of ArduCopter SITL's 50 Hz estimates over TCP (recorded: mean 20 ms,
    /// sd 3 ms, 12-29 ms): a fixed pseudo-random pattern of -8..+8 ms around the stamps.
    fn jittered_arrivals(seconds: u64) -> impl Iterator<Item = (Duration, u64)> {
        let mut seed: u32 = 0x2545_f491;
        (0..seconds * 50).map(move |i| {
            seed = seed.wrapping_mul(1_103_515_245).wrapping_add(12_345);
            let jitter = i64::from((seed >> 16) % 17) - 8;
            let stamp_ms = 40_000 + i * 20;
            let arrival_ms = (i * 20) as i64 + 10 + jitter;
            (Duration::from_millis(arrival_ms as u64), stamp_ms * 1000)
        })
    }

    #[test]
    fn arrival_jitter_does_not_speed_the_clock_up() {
        let mut c = FlightClock::default();
        for (local, stamp) in jittered_arrivals(60) {
            c.commit(c.propose(local, stamp));
        }
        // Stepwise max(vehicle, caller) made this about 4 s after a minute (7 %).
        let lead = c.now(Duration::ZERO);
        assert!(
            lead <= Duration::from_millis(16),
            "lead {lead:?} after 60 s"
        );
    }

    #[test]
    fn after_a_pause_the_vehicle_leads_again_within_the_slack() {
        let mut c = FlightClock::default();
        c.commit(c.propose(ms(0), 1_000_000));
        // The simulator pauses for 10 s of caller time, then runs at 5x real time.
        let mut local = ms(10_000);
        let mut stamp = 1_020_000;
        c.commit(c.propose(local, stamp));
        for _ in 0..100 {
            local += ms(4);
            stamp += 20_000;
            c.commit(c.propose(local, stamp));
        }
        // 400 ms of caller time, 2 s of vehicle time: all but the slack is lead.
        let lead = c.now(local) - local;
        assert!(
            lead >= ms(1600) - ANCHOR_SLACK && lead <= ms(1600),
            "lead {lead:?}"
        );
    }
}
