//! The pure supervisor: decides which estimates the controller may use and when a failsafe
//! must stop the setpoint stream.
//!
//! Rules (each counted in [`SupervisorCounts`]):
//! - a non-finite estimate, one beyond the plausible position or speed, or one whose
//!   position jumps more than `max_jump` from where the last valid estimate predicted, is
//!   rejected; `invalid_limit` rejections in a row trip the failsafe (a real EKF reset
//!   therefore ends offboard control rather than yanking the vehicle);
//! - an estimate stamped earlier than the last valid one is rejected (time going
//!   backwards, e.g. an autopilot restart) and counts as invalid, and so is one stamped more
//!   than 1 s later while in control (a clock glitch); one with the same stamp is a
//!   duplicate and is ignored without counting against the vehicle;
//! - `dt` is the difference of the vehicle's stamps, clamped to `[dt_min, dt_max]` (a gap
//!   is counted when clamped down);
//! - while monitoring (fxtrack streams setpoints), no valid estimate for `stale_timeout`
//!   (local clock) trips the failsafe;
//! - a controller error trips the failsafe at once;
//! - while fxtrack's controller flies the vehicle, the tracking error `|p - p_d|` of each
//!   accepted estimate against its reference is watched ([`Supervisor::check_tracking`]):
//!   above `divergence_error` it trips at once; above `divergence_floor` and still growing
//!   after `divergence_time` it trips too (see [`DivergenceGuard`] for "growing").

use std::time::Duration;

use crate::control::types::Vec3;
use crate::flight_settings::FlightSettings;
use crate::link::messages::Estimate;

/// The largest step between two estimate stamps accepted while in control, s. Longer gaps
/// cannot be genuine then (the 0.2 s staleness failsafe fires first), so such a stamp would
/// only jump the trajectory's time forward.
pub const MAX_FORWARD_JUMP: f64 = 1.0;

/// Why an estimate was not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    /// A NaN or infinite component.
    NonFinite,
    /// Position or speed beyond the plausible bounds.
    Implausible,
    /// Position jumped further than `max_jump` from the prediction.
    Jump,
    /// Stamped before the last valid estimate.
    TimeBackwards,
    /// Stamped more than [`MAX_FORWARD_JUMP`] after the last valid one while fxtrack is in
    /// control: a clock glitch, not a gap (a real gap trips the staleness failsafe first).
    TimeJump,
    /// Same stamp as the last valid estimate.
    Duplicate,
}

/// The supervisor's verdict on one estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Use it, with this controller `dt` (s).
    Accept {
        /// Clamped step since the previous valid estimate, s.
        dt: f64,
    },
    /// Do not use it.
    Reject(Rejection),
}

/// Why the failsafe tripped.
#[derive(Debug, Clone, PartialEq)]
pub enum Trip {
    /// No valid estimate for longer than `stale_timeout`.
    Stale,
    /// Too many invalid estimates in a row.
    InvalidEstimates(u32),
    /// The controller refused a step.
    ControllerError(String),
    /// The vehicle left the reference: the tracking error passed the bound, or kept growing.
    Diverged {
        /// The tracking error when it tripped, m.
        error: f64,
        /// `Some(s)`: it tripped on growth for `s` seconds, not on the bound.
        growing_for: Option<f64>,
    },
}

impl std::fmt::Display for Trip {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Trip::Stale => write!(f, "estimates stale"),
            Trip::InvalidEstimates(n) => write!(f, "{n} invalid estimates in a row"),
            Trip::ControllerError(e) => write!(f, "controller error: {e}"),
            // Short: the failsafe's STATUSTEXT carries it within one 50-byte frame.
            Trip::Diverged {
                error,
                growing_for: None,
            } => write!(f, "diverged {error:.1} m off track"),
            Trip::Diverged {
                error,
                growing_for: Some(s),
            } => write!(f, "diverging, {error:.1} m after {s:.1} s"),
        }
    }
}

/// Counters for the run summary.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct SupervisorCounts {
    /// Estimates accepted.
    pub accepted: u64,
    /// Rejected for NaN/inf.
    pub non_finite: u64,
    /// Rejected as implausible.
    pub implausible: u64,
    /// Rejected as a jump.
    pub jumps: u64,
    /// Rejected for time going backwards.
    pub time_backwards: u64,
    /// Rejected for a stamp far in the future.
    pub time_jumps: u64,
    /// Ignored duplicates.
    pub duplicates: u64,
    /// Steps whose `dt` was clamped down (a gap in the stream).
    pub gaps: u64,
    /// Steps whose `dt` was clamped up (stamps too close).
    pub short_steps: u64,
}

impl SupervisorCounts {
    /// Estimates rejected as invalid (duplicates are ignored, not rejected).
    pub fn rejected(&self) -> u64 {
        self.non_finite + self.implausible + self.jumps + self.time_backwards + self.time_jumps
    }
}

/// Supervisor state for logs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Health {
    /// Estimates valid and fresh.
    Ok,
    /// The last estimate was rejected.
    Invalid,
    /// The failsafe tripped.
    Tripped,
}

/// The divergence guard: watches the tracking error while fxtrack is in control.
///
/// It trips when the error exceeds `divergence_error`, or when it has been above
/// `divergence_floor` and growing for `divergence_time`. "Growing" is monotonic with a
/// tolerance: a window opens when the error first exceeds the floor and keeps its peak; it
/// closes (and a new one opens at the next sample above the floor) when the error falls
/// below the floor, more than [`GROWTH_SLACK`] of the peak below the peak (an oscillation,
/// not a divergence), or after a gap in the samples of more than [`GROWTH_GAP`]. A window
/// open for `divergence_time` trips if the error has grown by at least half the floor since
/// it opened and is still making new peaks (the last one within a quarter of
/// `divergence_time`): a steady offset, such as a vehicle held off by wind, or an error
/// that grew and then settled, is not a divergence.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DivergenceGuard {
    window: Option<GrowthWindow>,
}

/// An open growth window of the [`DivergenceGuard`].
#[derive(Debug, Clone, Copy, PartialEq)]
struct GrowthWindow {
    since: Duration,
    start: f64,
    peak: f64,
    peak_at: Duration,
    last: Duration,
}

/// Fraction of the peak the error may fall back and still count as growing.
pub const GROWTH_SLACK: f64 = 0.2;
/// Largest gap between samples inside one growth window.
pub const GROWTH_GAP: Duration = Duration::from_millis(500);

impl DivergenceGuard {
    /// One sample of the tracking error `error` (m) at `now`; `Some` when the guard trips.
    pub fn sample(&mut self, now: Duration, error: f64, s: &FlightSettings) -> Option<Trip> {
        if !error.is_finite() {
            // A non-finite error comes from an estimate the supervisor rejects anyway.
            return None;
        }
        if error > s.divergence_error {
            self.window = None;
            return Some(Trip::Diverged {
                error,
                growing_for: None,
            });
        }
        if error <= s.divergence_floor {
            self.window = None;
            return None;
        }
        let mut w = match self.window {
            Some(w)
                if now.saturating_sub(w.last) <= GROWTH_GAP
                    && error >= w.peak * (1.0 - GROWTH_SLACK) =>
            {
                w
            }
            _ => GrowthWindow {
                since: now,
                start: error,
                peak: error,
                peak_at: now,
                last: now,
            },
        };
        if error > w.peak {
            w.peak = error;
            w.peak_at = now;
        }
        w.last = now;
        self.window = Some(w);
        let open = now.saturating_sub(w.since).as_secs_f64();
        let still_growing = now.saturating_sub(w.peak_at).as_secs_f64() <= 0.25 * s.divergence_time;
        if open >= s.divergence_time && error >= w.start + 0.5 * s.divergence_floor && still_growing
        {
            self.window = None;
            return Some(Trip::Diverged {
                error,
                growing_for: Some(open),
            });
        }
        None
    }

    /// Forgets the open window (fxtrack stopped flying, or a new controller took over).
    pub fn reset(&mut self) {
        self.window = None;
    }
}

/// The supervisor.
#[derive(Debug, Clone)]
pub struct Supervisor {
    settings: FlightSettings,
    last: Option<(Duration, u64, Vec3, Vec3)>,
    invalid_run: u32,
    monitoring_since: Option<Duration>,
    counts: SupervisorCounts,
    health: Health,
    pending_trip: Option<Trip>,
    divergence: DivergenceGuard,
}

impl Supervisor {
    /// A supervisor with the flight settings.
    pub fn new(settings: FlightSettings) -> Self {
        Self {
            settings,
            last: None,
            invalid_run: 0,
            monitoring_since: None,
            counts: SupervisorCounts::default(),
            health: Health::Ok,
            pending_trip: None,
            divergence: DivergenceGuard::default(),
        }
    }

    /// Updates the settings (live parameter changes).
    pub fn set_settings(&mut self, settings: FlightSettings) {
        self.settings = settings;
    }

    /// Counters so far.
    pub fn counts(&self) -> SupervisorCounts {
        self.counts
    }

    /// State name for logs.
    pub fn health_name(&self) -> &'static str {
        match self.health {
            Health::Ok => "ok",
            Health::Invalid => "invalid",
            Health::Tripped => "failsafe",
        }
    }

    /// Forgets the last estimate (after a vehicle restart).
    pub fn reset_reference(&mut self) {
        self.last = None;
        self.invalid_run = 0;
    }

    /// Starts (`true`) or stops watching for stale estimates; starting counts from `now`.
    pub fn set_monitoring(&mut self, now: Duration, on: bool) {
        match (on, self.monitoring_since) {
            (true, None) => self.monitoring_since = Some(now),
            (false, _) => self.monitoring_since = None,
            _ => {}
        }
    }

    fn reject(&mut self, r: Rejection) -> Verdict {
        match r {
            Rejection::NonFinite => self.counts.non_finite += 1,
            Rejection::Implausible => self.counts.implausible += 1,
            Rejection::Jump => self.counts.jumps += 1,
            Rejection::TimeBackwards => self.counts.time_backwards += 1,
            Rejection::TimeJump => self.counts.time_jumps += 1,
            Rejection::Duplicate => {
                self.counts.duplicates += 1;
                return Verdict::Reject(r);
            }
        }
        self.health = Health::Invalid;
        self.invalid_run += 1;
        if self.invalid_run >= self.settings.invalid_limit.max(1) && self.monitoring_since.is_some()
        {
            self.trip(Trip::InvalidEstimates(self.invalid_run));
        }
        Verdict::Reject(r)
    }

    fn trip(&mut self, trip: Trip) {
        if self.health != Health::Tripped {
            self.health = Health::Tripped;
            self.pending_trip = Some(trip);
        }
    }

    /// Judges an estimate that arrived at `now`.
    pub fn check(&mut self, now: Duration, est: &Estimate) -> Verdict {
        let finite = est.p.iter().chain(est.v.iter()).all(|x| x.is_finite());
        if !finite {
            return self.reject(Rejection::NonFinite);
        }
        if est.p.norm() > self.settings.max_position || est.v.norm() > self.settings.max_speed {
            return self.reject(Rejection::Implausible);
        }
        let nominal = 1.0 / self.settings.estimate_rate.max(1.0);
        let dt = match self.last {
            None => nominal,
            Some((_, t_prev, p_prev, v_prev)) => {
                if est.time_us == t_prev {
                    return self.reject(Rejection::Duplicate);
                }
                if est.time_us < t_prev {
                    return self.reject(Rejection::TimeBackwards);
                }
                let raw = (est.time_us - t_prev) as f64 * 1e-6;
                if raw > MAX_FORWARD_JUMP && self.monitoring_since.is_some() {
                    return self.reject(Rejection::TimeJump);
                }
                let predicted = p_prev + v_prev * raw.min(self.settings.dt_max);
                if (est.p - predicted).norm() > self.settings.max_jump {
                    return self.reject(Rejection::Jump);
                }
                if raw > self.settings.dt_max {
                    self.counts.gaps += 1;
                } else if raw < self.settings.dt_min {
                    self.counts.short_steps += 1;
                }
                raw.clamp(self.settings.dt_min, self.settings.dt_max)
            }
        };
        self.last = Some((now, est.time_us, est.p, est.v));
        self.invalid_run = 0;
        self.counts.accepted += 1;
        if self.health == Health::Invalid {
            self.health = Health::Ok;
        }
        Verdict::Accept { dt }
    }

    /// Reports a controller error: the failsafe trips at once.
    pub fn controller_error(&mut self, error: &str) {
        self.trip(Trip::ControllerError(error.to_string()));
    }

    /// The tracking error `|p - p_d|` (m) of an accepted estimate at `now`, while fxtrack's
    /// controller flies the vehicle: the divergence guard ([`DivergenceGuard`]).
    pub fn check_tracking(&mut self, now: Duration, error: f64) {
        if let Some(trip) = self.divergence.sample(now, error, &self.settings) {
            self.trip(trip);
        }
    }

    /// Not in control any more: the divergence guard starts afresh next time.
    pub fn stop_tracking(&mut self) {
        self.divergence.reset();
    }

    /// A divergence trip was answered by switching to the fallback controller, which flies
    /// on: watching starts afresh (a second divergence trips again).
    pub fn resume_after_fallback(&mut self) {
        self.divergence.reset();
        if self.health == Health::Tripped {
            self.health = Health::Ok;
        }
    }

    /// Checks the staleness timer at `now`.
    pub fn handle_timeout(&mut self, now: Duration) {
        if let Some(since) = self.monitoring_since {
            let last = self.last.map_or(since, |(arrival, ..)| arrival.max(since));
            if now.saturating_sub(last)
                > Duration::from_secs_f64(self.settings.stale_timeout.max(0.0))
            {
                self.trip(Trip::Stale);
            }
        }
    }

    /// When the staleness timer next needs checking.
    pub fn poll_timeout(&self) -> Option<Duration> {
        let since = self.monitoring_since?;
        if self.health == Health::Tripped {
            return None;
        }
        let last = self.last.map_or(since, |(arrival, ..)| arrival.max(since));
        Some(
            last + Duration::from_secs_f64(self.settings.stale_timeout.max(0.0))
                + Duration::from_micros(1),
        )
    }

    /// A failsafe trip to act on (reported once).
    pub fn poll_trip(&mut self) -> Option<Trip> {
        self.pending_trip.take()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::messages::EstimateSource;

    fn est(t_ms: u64, x: f64, vx: f64) -> Estimate {
        Estimate {
            time_us: t_ms * 1000,
            p: Vec3::new(x, 0.0, -10.0),
            v: Vec3::new(vx, 0.0, 0.0),
            source: EstimateSource::LocalPositionNed,
        }
    }

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    #[test]
    fn dt_from_vehicle_stamps_clamped() {
        let mut s = Supervisor::new(crate::params::Settings::flight().flight);
        assert_eq!(
            s.check(ms(0), &est(1000, 0.0, 0.0)),
            Verdict::Accept { dt: 0.02 }
        );
        assert_eq!(
            s.check(ms(20), &est(1020, 0.0, 0.0)),
            Verdict::Accept { dt: 0.02 }
        );
        // A 0.5 s gap is clamped to dt_max and counted.
        assert_eq!(
            s.check(ms(520), &est(1520, 0.0, 0.0)),
            Verdict::Accept { dt: 0.1 }
        );
        assert_eq!(s.counts().gaps, 1);
        // Duplicate and backwards stamps.
        assert_eq!(
            s.check(ms(530), &est(1520, 0.0, 0.0)),
            Verdict::Reject(Rejection::Duplicate)
        );
        assert_eq!(
            s.check(ms(540), &est(1500, 0.0, 0.0)),
            Verdict::Reject(Rejection::TimeBackwards)
        );
        assert_eq!(s.counts().duplicates, 1);
        assert_eq!(s.counts().time_backwards, 1);
    }

    #[test]
    fn each_bad_estimate_is_rejected_and_counted() {
        let mut s = Supervisor::new(crate::params::Settings::flight().flight);
        s.check(ms(0), &est(0, 0.0, 1.0));
        let mut nan = est(20, f64::NAN, 1.0);
        assert_eq!(s.check(ms(20), &nan), Verdict::Reject(Rejection::NonFinite));
        nan.p.x = f64::INFINITY;
        assert_eq!(s.check(ms(20), &nan), Verdict::Reject(Rejection::NonFinite));
        assert_eq!(
            s.check(ms(20), &est(20, 1e30, 1.0)),
            Verdict::Reject(Rejection::Implausible)
        );
        assert_eq!(
            s.check(ms(20), &est(20, 0.0, 1e3)),
            Verdict::Reject(Rejection::Implausible)
        );
        assert_eq!(
            s.check(ms(20), &est(20, 50.0, 1.0)),
            Verdict::Reject(Rejection::Jump)
        );
        // Moving as predicted is fine.
        assert!(matches!(
            s.check(ms(20), &est(20, 0.02, 1.0)),
            Verdict::Accept { .. }
        ));
        assert_eq!(s.health_name(), "ok");
    }

    #[test]
    fn invalid_run_trips_only_while_monitoring() {
        let mut s = Supervisor::new(crate::params::Settings::flight().flight);
        s.check(ms(0), &est(0, 0.0, 0.0));
        for k in 1..10 {
            s.check(ms(k * 20), &est(k * 20, f64::NAN, 0.0));
        }
        assert_eq!(s.poll_trip(), None, "not in control: nothing to fail safe");
        s.set_monitoring(ms(200), true);
        for k in 10..14 {
            s.check(ms(k * 20), &est(k * 20, f64::NAN, 0.0));
        }
        assert_eq!(s.poll_trip(), Some(Trip::InvalidEstimates(13)));
        assert_eq!(s.poll_trip(), None, "reported once");
    }

    #[test]
    fn far_future_stamp_is_rejected_while_in_control() {
        let mut s = Supervisor::new(crate::params::Settings::flight().flight);
        s.check(ms(0), &est(1000, 0.0, 0.0));
        // Before control a long gap just re-anchors.
        assert!(matches!(
            s.check(ms(20), &est(5000, 0.0, 0.0)),
            Verdict::Accept { .. }
        ));
        s.set_monitoring(ms(20), true);
        assert_eq!(
            s.check(ms(40), &est(3_600_000, 0.0, 0.0)),
            Verdict::Reject(Rejection::TimeJump)
        );
        assert_eq!(s.counts().time_jumps, 1);
        assert!(matches!(
            s.check(ms(40), &est(5020, 0.0, 0.0)),
            Verdict::Accept { .. }
        ));
    }

    /// Feeds `error(t)` every 20 ms for `seconds` from `t0_ms`; the time of the first trip.
    fn first_trip(
        s: &mut Supervisor,
        t0_ms: u64,
        seconds: f64,
        error: impl Fn(f64) -> f64,
    ) -> Option<(f64, Trip)> {
        let steps = (seconds / 0.02).round() as u64;
        (0..steps).find_map(|k| {
            let t = k as f64 * 0.02;
            s.check_tracking(ms(t0_ms + k * 20), error(t));
            s.poll_trip().map(|trip| (t, trip))
        })
    }

    #[test]
    fn divergence_trips_on_the_bound_and_on_sustained_growth_only() {
        let f = crate::params::Settings::flight().flight;
        assert_eq!(
            (f.divergence_error, f.divergence_time, f.divergence_floor),
            (3.0, 2.0, 1.0)
        );
        // Past the bound: at once.
        let mut s = Supervisor::new(f);
        let (t, trip) = first_trip(&mut s, 0, 10.0, |t| 0.5 + 9.6 * t).expect("trips");
        assert!(t <= 0.3, "tripped at {t}");
        assert!(matches!(trip, Trip::Diverged { growing_for: None, error } if error > 3.0));
        assert_eq!(s.health_name(), "failsafe");
        // A slow drift (0.3 m/s) trips on growth, 2 s after it passes 1 m, below the bound.
        let mut s = Supervisor::new(f);
        let (t, trip) = first_trip(&mut s, 0, 10.0, |t| 0.3 * t).expect("trips");
        let passed_floor = 1.0 / 0.3;
        assert!(
            (t - passed_floor - 2.0).abs() < 0.05,
            "tripped at {t}: {trip:?}"
        );
        assert!(
            matches!(trip, Trip::Diverged { growing_for: Some(g), error } if g >= 2.0 && error < 3.0)
        );
        assert!(trip.to_string().len() <= 41, "{trip}");
        // A steady 2.5 m offset, and an oscillation between 0.5 and 2.5 m, never trip.
        let mut s = Supervisor::new(f);
        assert_eq!(first_trip(&mut s, 0, 30.0, |_| 2.5), None);
        let mut s = Supervisor::new(f);
        let wave = |t: f64| 1.5 + (t * std::f64::consts::TAU / 3.0).sin();
        assert_eq!(first_trip(&mut s, 0, 30.0, wave), None);
        // Growth that stops before the time is up does not trip; nor do NaN samples.
        let mut s = Supervisor::new(f);
        assert_eq!(
            first_trip(&mut s, 0, 10.0, |t| 1.0 + 0.9 * t.min(1.0)),
            None
        );
        assert_eq!(first_trip(&mut s, 20_000, 5.0, |_| f64::NAN), None);
    }

    #[test]
    fn divergence_watch_restarts_after_a_gap_a_stop_or_a_fallback() {
        let f = crate::params::Settings::flight().flight;
        let mut s = Supervisor::new(f);
        // 1.5 s of growth, a 1 s gap, 1.5 s more: two windows, neither long enough.
        assert_eq!(first_trip(&mut s, 0, 1.5, |t| 1.1 + 0.4 * t), None);
        assert_eq!(first_trip(&mut s, 2500, 1.5, |t| 1.7 + 0.4 * t), None);
        // Stopped and restarted: the window is gone.
        assert_eq!(first_trip(&mut s, 10_000, 1.5, |t| 1.1 + 0.4 * t), None);
        s.stop_tracking();
        assert_eq!(first_trip(&mut s, 11_500, 1.5, |t| 1.7 + 0.4 * t), None);
        // After a fallback the guard trips again.
        let (_, first) = first_trip(&mut s, 20_000, 1.0, |_| 5.0).expect("trips");
        assert!(matches!(first, Trip::Diverged { .. }));
        assert_eq!(
            first_trip(&mut s, 21_000, 1.0, |_| 5.0),
            None,
            "tripped once"
        );
        s.resume_after_fallback();
        assert_eq!(s.health_name(), "ok");
        assert!(first_trip(&mut s, 22_000, 1.0, |_| 5.0).is_some());
    }

    #[test]
    fn stale_estimates_trip_after_the_timeout() {
        let mut s = Supervisor::new(crate::params::Settings::flight().flight);
        s.set_monitoring(ms(0), true);
        s.check(ms(100), &est(100, 0.0, 0.0));
        assert_eq!(s.poll_timeout(), Some(ms(300) + Duration::from_micros(1)));
        s.handle_timeout(ms(300));
        assert_eq!(s.poll_trip(), None);
        s.handle_timeout(ms(301));
        assert_eq!(s.poll_trip(), Some(Trip::Stale));
        assert_eq!(s.health_name(), "failsafe");
    }
}
