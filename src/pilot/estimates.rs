//! Which estimate stream flies the vehicle: one source per flight.
//!
//! PX4 streams ODOMETRY at 30 Hz by default besides the LOCAL_POSITION_NED fxtrack requests
//! at 50 Hz. Fed both, the controller saw irregular steps at about 65 Hz and the supervisor
//! counted ~640 "duplicates" a flight (two messages of one sample). So the first estimates
//! choose the source ([`EstimateSelector`]) and the other stream is ignored (counted) for
//! the rest of the session: LOCAL_POSITION_NED, the requested one, as soon as it arrives;
//! ODOMETRY only when it is all that arrived within [`EstimateSelector::WINDOW`] of the
//! first estimate; or whichever the configuration names ([`EstimateChoice`]).

use std::time::Duration;

pub use crate::link::messages::EstimateChoice;
use crate::link::messages::EstimateSource;

/// The MAVLink name of an estimate source.
pub fn source_name(s: EstimateSource) -> &'static str {
    match s {
        EstimateSource::LocalPositionNed => "LOCAL_POSITION_NED",
        EstimateSource::Odometry => "ODOMETRY",
    }
}

/// The source chosen and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Chosen {
    /// The source.
    pub source: EstimateSource,
    /// Why, for the log and the flight summary.
    pub reason: &'static str,
}

/// Chooses the flight's estimate source from the first estimates and then admits only it.
#[derive(Debug, Clone, Default)]
pub struct EstimateSelector {
    choice: EstimateChoice,
    chosen: Option<Chosen>,
    /// When the first estimate of any source arrived (flight time).
    first: Option<Duration>,
    /// Whether the choice was made but not yet reported.
    unreported: bool,
    ignored: u64,
}

impl EstimateSelector {
    /// How long ODOMETRY alone must arrive before it is chosen in [`EstimateChoice::Auto`]:
    /// LOCAL_POSITION_NED at any rate fxtrack requests comes well within it.
    pub const WINDOW: Duration = Duration::from_secs(1);

    /// A selector following `choice`.
    pub fn new(choice: EstimateChoice) -> Self {
        Self {
            choice,
            ..Self::default()
        }
    }

    /// Whether an estimate from `source` arriving at flight time `now` may fly the vehicle;
    /// the first admitted one fixes the source for the session.
    pub fn admit(&mut self, now: Duration, source: EstimateSource) -> bool {
        if let Some(c) = &self.chosen {
            let same = c.source == source;
            if !same {
                self.ignored += 1;
            }
            return same;
        }
        let first = *self.first.get_or_insert(now);
        let pick = match (self.choice, source) {
            (EstimateChoice::Auto, EstimateSource::LocalPositionNed) => {
                Some("the requested stream; ODOMETRY ignored")
            }
            (EstimateChoice::Auto, EstimateSource::Odometry)
                if now.saturating_sub(first) >= Self::WINDOW =>
            {
                Some("no LOCAL_POSITION_NED within 1 s")
            }
            (EstimateChoice::LocalPositionNed, EstimateSource::LocalPositionNed)
            | (EstimateChoice::Odometry, EstimateSource::Odometry) => Some("as configured"),
            _ => None,
        };
        match pick {
            Some(reason) => {
                self.chosen = Some(Chosen { source, reason });
                self.unreported = true;
                true
            }
            None => {
                self.ignored += 1;
                false
            }
        }
    }

    /// The choice, once made.
    pub fn chosen(&self) -> Option<&Chosen> {
        self.chosen.as_ref()
    }

    /// The choice, once, right after it was made (to log it).
    pub fn poll_chosen(&mut self) -> Option<Chosen> {
        if !self.unreported {
            return None;
        }
        self.unreported = false;
        self.chosen.clone()
    }

    /// Estimates not admitted: the other source, or one waited out before the choice.
    pub fn ignored(&self) -> u64 {
        self.ignored
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use EstimateSource::{LocalPositionNed as Lpn, Odometry as Odo};

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    #[test]
    fn local_position_ned_wins_as_soon_as_it_arrives_and_odometry_is_ignored() {
        let mut s = EstimateSelector::default();
        assert!(!s.admit(ms(0), Odo), "odometry first waits");
        assert!(s.admit(ms(20), Lpn));
        assert_eq!(s.poll_chosen().map(|c| c.source), Some(Lpn));
        assert_eq!(s.poll_chosen(), None, "reported once");
        for k in 0..10 {
            assert!(!s.admit(ms(30 + k * 33), Odo));
            assert!(s.admit(ms(40 + k * 20), Lpn));
        }
        assert_eq!(s.ignored(), 11);
    }

    #[test]
    fn odometry_alone_is_chosen_after_the_window() {
        let mut s = EstimateSelector::default();
        let mut admitted = vec![];
        for k in 0..60 {
            if s.admit(ms(k * 33), Odo) {
                admitted.push(k * 33);
            }
        }
        assert_eq!(admitted.first(), Some(&1023), "the first after 1 s");
        assert_eq!(s.chosen().map(|c| c.source), Some(Odo));
        assert!(
            !s.admit(ms(2000), Lpn),
            "a late LOCAL_POSITION_NED does not switch"
        );
    }

    #[test]
    fn a_configured_source_is_the_only_one() {
        let mut s = EstimateSelector::new(EstimateChoice::Odometry);
        assert!(!s.admit(ms(0), Lpn));
        assert!(s.admit(ms(5), Odo));
        assert_eq!(s.chosen().map(|c| c.reason), Some("as configured"));
        assert_eq!(
            EstimateChoice::from_name("local_position_ned"),
            Some(EstimateChoice::LocalPositionNed)
        );
        assert!(
            EstimateChoice::NAMES
                .iter()
                .all(|n| EstimateChoice::from_name(n).is_some())
        );
    }
}
