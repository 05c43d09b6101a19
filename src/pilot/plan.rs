//! The flight plan of a session: which reference the controller tracks in each phase, and
//! when the plan's milestones (takeoff altitude reached, end of trajectory) are due.
//!
//! - Before tracking: hold where the vehicle was first seen.
//! - Takeoff: the climb to `takeoff_altitude` above the start point. PX4 climbs in OFFBOARD
//!   with fxtrack's setpoints, so the target is blended in ([`blended`]) over
//!   `max(alt / 0.8 m/s, 2 s)`; ArduPilot climbs on its own and the target is held.
//! - Tracking: the trajectory relative to where tracking started, blended in from rest over
//!   `blend_time` with a quintic smoothstep.
//! - Ending and the final phases: hold the last reference tracked.
//!
//! What happens at the end (Hold or Land, `end_action`) is the vehicle machine's: the plan
//! only reports [`Milestone::TrajectoryDone`]. Pure data and arithmetic: no clock, no IO.

use crate::control::config::VerticalAxis;
use crate::control::types::{Reference, StateEstimate, Vec3};
use crate::flight_settings::FlightSettings;
use crate::trajectory::Trajectory;
use crate::vehicle::Phase;

/// Height error and vertical speed within which the takeoff altitude counts as reached, m and
/// m/s.
const TAKEOFF_REACHED: f64 = 0.3;
/// Horizontal speed below which tracking may start after the climb, m/s (the trajectory is
/// blended in from rest wherever the vehicle is, so its horizontal offset from the takeoff
/// point does not count: ArduCopter holds its own, and in a disturbance it sways about it).
const TAKEOFF_DRIFT: f64 = 0.5;
/// Shortest time the climb is given before the takeoff counts as failed, s; longer climbs get
/// four times their duration at [`CLIMB_RATE`].
const TAKEOFF_TIMEOUT_MIN: f64 = 20.0;
/// PX4's climb rate of the blended takeoff target, m/s (the climb takes at least 2 s).
const CLIMB_RATE: f64 = 0.8;

/// Tracking state: where and when the trajectory started.
#[derive(Debug, Clone, Copy)]
struct Track {
    origin: Vec3,
    start_us: u64,
}

/// The takeoff target of a landed start.
#[derive(Debug, Clone, Copy)]
struct Climb {
    from: Vec3,
    to: Vec3,
    start_us: u64,
}

/// A point of the plan the vehicle machine must hear about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Milestone {
    /// The takeoff altitude is reached and the vehicle is steady (height, vertical and
    /// horizontal speed).
    TakeoffComplete,
    /// The takeoff altitude was not reached in the time the climb is given: four times its
    /// duration at PX4's climb rate (0.8 m/s), at least 20 s.
    TakeoffTimedOut,
    /// The trajectory's duration has been flown.
    TrajectoryDone,
}

/// The plan: the trajectory, how long to fly it, and the anchors fixed as phases begin.
#[derive(Debug, Clone)]
pub struct FlightPlan {
    trajectory: Trajectory,
    /// Configured duration; `None`: the trajectory's own.
    duration: Option<f64>,
    hold: Option<Vec3>,
    track: Option<Track>,
    climb: Option<Climb>,
    last_reference: Option<Reference>,
    /// Playback speed of the trajectory in `(0, 1]` (1: as given; less: slowed to fit what
    /// the vehicle allows, see [`super::feasible`]).
    speed: f64,
    /// Blend time chosen for this flight (`None`: the settings' `blend_time`).
    blend: Option<f64>,
}

impl FlightPlan {
    /// A plan for `trajectory`, flown for `duration` s (`None`: its own length; forever if
    /// it has none).
    pub fn new(trajectory: Trajectory, duration: Option<f64>) -> Self {
        Self {
            trajectory,
            duration,
            hold: None,
            track: None,
            climb: None,
            last_reference: None,
            speed: 1.0,
            blend: None,
        }
    }

    /// Blends the trajectory in over `blend` s instead of the settings' `blend_time` (only
    /// before tracking starts).
    pub fn set_blend(&mut self, blend: f64) {
        if self.track.is_none() && blend.is_finite() && blend >= 0.0 {
            self.blend = Some(blend);
        }
    }

    /// The trajectory being flown.
    pub fn trajectory(&self) -> &Trajectory {
        &self.trajectory
    }

    /// Plays the trajectory at `speed` (clamped to `[0.05, 1]`; trajectory time = speed x
    /// flight time, so velocity scales by `speed`, acceleration by its square). Only before
    /// tracking starts: a change mid-trajectory would jump the reference.
    pub fn set_speed(&mut self, speed: f64) {
        if self.track.is_none() && speed.is_finite() {
            self.speed = speed.clamp(0.05, 1.0);
        }
    }

    /// The playback speed (1 unless slowed).
    pub fn speed(&self) -> f64 {
        self.speed
    }

    /// The reference in `phase` for the estimate `x` at vehicle time `time_us`; the first
    /// call in a phase fixes its anchor (hold point, climb, trajectory origin). `px4`: the
    /// vehicle is a PX4 (which climbs on fxtrack's setpoints).
    pub fn reference(
        &mut self,
        phase: Phase,
        px4: bool,
        x: &StateEstimate,
        time_us: u64,
        flight: &FlightSettings,
    ) -> Reference {
        match phase {
            Phase::Tracking => {
                let track = *self.track.get_or_insert(Track {
                    origin: x.p,
                    start_us: time_us,
                });
                let tau = seconds_since(track.start_us, time_us);
                let s = self.speed;
                let r = self.trajectory.sample_in(s * tau, VerticalAxis::ZDown);
                let r = Reference {
                    p: r.p,
                    v: r.v * s,
                    a: r.a * (s * s),
                };
                blended(
                    track.origin,
                    r,
                    tau,
                    self.blend.unwrap_or(flight.blend_time),
                )
            }
            Phase::Takeoff => {
                let alt = flight.takeoff_altitude;
                let climb = *self.climb.get_or_insert(Climb {
                    from: x.p,
                    to: x.p - Vec3::new(0.0, 0.0, alt),
                    start_us: time_us,
                });
                if px4 {
                    let tau = seconds_since(climb.start_us, time_us);
                    let climb_time = (alt / CLIMB_RATE).max(2.0);
                    blended(
                        climb.from,
                        Reference::hold(climb.to - climb.from),
                        tau,
                        climb_time,
                    )
                } else {
                    Reference::hold(climb.to)
                }
            }
            Phase::Ending | Phase::Done | Phase::Released | Phase::Failsafe | Phase::GaveUp => {
                let p = self.last_reference.map_or(x.p, |r| r.p);
                Reference::hold(p)
            }
            _ => Reference::hold(*self.hold.get_or_insert(x.p)),
        }
    }

    /// The controller tracked `r`: the final phases hold it.
    pub fn tracked(&mut self, r: Reference) {
        self.last_reference = Some(r);
    }

    /// The milestone due in `phase` after the estimate `x` at vehicle time `time_us`.
    pub fn milestone(&self, phase: Phase, x: &StateEstimate, time_us: u64) -> Option<Milestone> {
        match phase {
            Phase::Tracking => {
                let d = self.duration.or(self.trajectory.duration())?;
                let track = self.track?;
                (seconds_since(track.start_us, time_us) >= d).then_some(Milestone::TrajectoryDone)
            }
            Phase::Takeoff => {
                let c = self.climb?;
                let horizontal = x.v.xy().norm();
                if (x.p.z - c.to.z).abs() < TAKEOFF_REACHED
                    && x.v.z.abs() < TAKEOFF_REACHED
                    && horizontal < TAKEOFF_DRIFT
                {
                    Some(Milestone::TakeoffComplete)
                } else if seconds_since(c.start_us, time_us) > Self::takeoff_timeout(&c) {
                    Some(Milestone::TakeoffTimedOut)
                } else {
                    None
                }
            }
            _ => None,
        }
    }

    /// The time the climb `c` is given: four times its duration at [`CLIMB_RATE`], at least
    /// [`TAKEOFF_TIMEOUT_MIN`], s.
    fn takeoff_timeout(c: &Climb) -> f64 {
        (4.0 * (c.to.z - c.from.z).abs() / CLIMB_RATE).max(TAKEOFF_TIMEOUT_MIN)
    }

    /// Why the takeoff counts as failed at `x`, vehicle time `time_us` (for the failsafe's
    /// message): how long it climbed, and how far from done it is.
    pub fn takeoff_shortfall(&self, x: &StateEstimate, time_us: u64) -> String {
        let Some(c) = self.climb else {
            return "takeoff not started".into();
        };
        format!(
            "takeoff not complete after {:.0} s: {:.2} m from the takeoff altitude (within \
             {TAKEOFF_REACHED} m needed), vertical speed {:.2} m/s (below {TAKEOFF_REACHED}), \
             horizontal speed {:.2} m/s (below {TAKEOFF_DRIFT})",
            seconds_since(c.start_us, time_us),
            (x.p.z - c.to.z).abs(),
            x.v.z.abs(),
            x.v.xy().norm()
        )
    }
}

fn seconds_since(start_us: u64, time_us: u64) -> f64 {
    time_us.saturating_sub(start_us) as f64 * 1e-6
}

/// Quintic smoothstep `b(s)` on `[0, 1]` and its first two derivatives in `s`.
fn smoothstep(s: f64) -> (f64, f64, f64) {
    if s <= 0.0 {
        return (0.0, 0.0, 0.0);
    }
    if s >= 1.0 {
        return (1.0, 0.0, 0.0);
    }
    let (s2, s3) = (s * s, s * s * s);
    (
        10.0 * s3 - 15.0 * s3 * s + 6.0 * s3 * s2,
        30.0 * s2 - 60.0 * s3 + 30.0 * s2 * s2,
        60.0 * s - 180.0 * s2 + 120.0 * s3,
    )
}

/// `origin + b(tau / T) r(tau)` with its derivatives: starts at `origin`, at rest, and
/// joins the trajectory smoothly after `T` seconds.
pub fn blended(origin: Vec3, r: Reference, tau: f64, blend: f64) -> Reference {
    if blend <= 0.0 {
        return Reference {
            p: origin + r.p,
            v: r.v,
            a: r.a,
        };
    }
    let (b, db, ddb) = smoothstep(tau / blend);
    let (db, ddb) = (db / blend, ddb / (blend * blend));
    Reference {
        p: origin + r.p * b,
        v: r.p * db + r.v * b,
        a: r.p * ddb + r.v * (2.0 * db) + r.a * b,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(p: Vec3) -> StateEstimate {
        StateEstimate {
            p,
            v: Vec3::zeros(),
        }
    }

    fn hover() -> Trajectory {
        Trajectory::Hover { altitude: 0.0 }
    }

    #[test]
    fn smoothstep_is_flat_at_both_ends_and_its_derivatives_match() {
        assert_eq!(smoothstep(0.0), (0.0, 0.0, 0.0));
        assert_eq!(smoothstep(1.0), (1.0, 0.0, 0.0));
        assert_eq!(smoothstep(0.5).0, 0.5);
        let h = 1e-6;
        for s in [0.1, 0.3, 0.7, 0.9] {
            let (b, db, ddb) = smoothstep(s);
            let (bp, dbp, _) = smoothstep(s + h);
            let (bm, dbm, _) = smoothstep(s - h);
            assert!((db - (bp - bm) / (2.0 * h)).abs() < 1e-6, "b' at {s}");
            assert!((ddb - (dbp - dbm) / (2.0 * h)).abs() < 1e-5, "b'' at {s}");
            assert!((0.0..=1.0).contains(&b));
        }
    }

    #[test]
    fn blending_starts_at_rest_and_joins_the_trajectory() {
        let origin = Vec3::new(1.0, 2.0, -3.0);
        let r = Reference {
            p: Vec3::new(4.0, 0.0, 0.0),
            v: Vec3::new(0.0, 1.0, 0.0),
            a: Vec3::new(0.0, 0.0, 0.5),
        };
        let start = blended(origin, r, 0.0, 2.0);
        assert_eq!(start.p, origin);
        assert_eq!(start.v, Vec3::zeros());
        assert_eq!(start.a, Vec3::zeros());
        let joined = blended(origin, r, 2.0, 2.0);
        assert_eq!(joined.p, origin + r.p);
        assert_eq!(joined.v, r.v);
        assert_eq!(joined.a, r.a);
        assert_eq!(blended(origin, r, 0.0, 0.0).p, origin + r.p, "no blend");
    }

    #[test]
    fn holds_where_first_seen_then_tracks_from_where_tracking_starts() {
        let f = crate::params::Settings::flight().flight;
        let mut plan = FlightPlan::new(hover(), Some(3.0));
        let first = Vec3::new(1.0, 1.0, -2.0);
        let r = plan.reference(Phase::Prestream, true, &at(first), 0, &f);
        assert_eq!(r, Reference::hold(first));
        // The hold point stays where the vehicle was first seen.
        let r = plan.reference(Phase::RequestMode, true, &at(Vec3::zeros()), 10, &f);
        assert_eq!(r.p, first);
        let origin = Vec3::new(0.5, 0.0, -2.0);
        let r = plan.reference(Phase::Tracking, true, &at(origin), 1_000_000, &f);
        assert_eq!(r.p, origin, "blend starts at the vehicle");
        assert_eq!(
            plan.milestone(Phase::Tracking, &at(origin), 3_999_999),
            None
        );
        assert_eq!(
            plan.milestone(Phase::Tracking, &at(origin), 4_000_000),
            Some(Milestone::TrajectoryDone)
        );
        // Ending holds the last reference tracked, not the vehicle's position.
        let last = plan.reference(Phase::Tracking, true, &at(origin), 2_000_000, &f);
        plan.tracked(last);
        let r = plan.reference(Phase::Ending, true, &at(Vec3::zeros()), 2_100_000, &f);
        assert_eq!(r, Reference::hold(last.p));
    }

    #[test]
    fn takeoff_climbs_blended_on_px4_and_holds_the_target_on_ardupilot() {
        let f = crate::params::Settings::flight().flight;
        let ground = Vec3::new(0.0, 0.0, 0.0);
        let top = Vec3::new(0.0, 0.0, -f.takeoff_altitude);
        let mut px4 = FlightPlan::new(hover(), None);
        assert_eq!(
            px4.reference(Phase::Takeoff, true, &at(ground), 0, &f).p,
            ground
        );
        let climb_us = ((f.takeoff_altitude / CLIMB_RATE).max(2.0) * 1e6) as u64;
        let r = px4.reference(Phase::Takeoff, true, &at(ground), climb_us, &f);
        assert!((r.p - top).norm() < 1e-12, "{r:?}");
        let mut ardupilot = FlightPlan::new(hover(), None);
        let r = ardupilot.reference(Phase::Takeoff, false, &at(ground), 0, &f);
        assert_eq!(r, Reference::hold(top));
        assert_eq!(ardupilot.milestone(Phase::Takeoff, &at(ground), 0), None);
        let near = StateEstimate {
            p: top + Vec3::new(0.0, 0.0, 0.2),
            v: Vec3::new(0.0, 0.0, 0.2),
        };
        assert_eq!(
            ardupilot.milestone(Phase::Takeoff, &near, 1),
            Some(Milestone::TakeoffComplete)
        );
        let moving = StateEstimate {
            v: Vec3::new(0.0, 0.0, 0.5),
            ..near
        };
        assert_eq!(ardupilot.milestone(Phase::Takeoff, &moving, 1), None);
    }

    #[test]
    fn the_takeoff_is_done_at_altitude_wherever_the_vehicle_sways_and_fails_if_never() {
        // The stub's rigid body under ArduPilot in the paper disturbance: at altitude, 0.45 m
        // beside the takeoff point and swaying at 0.3 m/s. It never came within 0.3 m of the
        // point in 3-D, so fxtrack waited in Takeoff until the vehicle went away.
        let f = crate::params::Settings::flight().flight;
        let top = Vec3::new(0.0, 0.0, -f.takeoff_altitude);
        let mut plan = FlightPlan::new(hover(), None);
        plan.reference(Phase::Takeoff, false, &at(Vec3::zeros()), 0, &f);
        let swaying = StateEstimate {
            p: top + Vec3::new(0.18, -0.41, 0.12),
            v: Vec3::new(-0.21, 0.22, 0.04),
        };
        assert_eq!(
            plan.milestone(Phase::Takeoff, &swaying, 1),
            Some(Milestone::TakeoffComplete)
        );
        // Still blown along: tracking would start from rest while the vehicle is not.
        let blown = StateEstimate {
            v: Vec3::new(0.6, 0.0, 0.0),
            ..swaying
        };
        assert_eq!(plan.milestone(Phase::Takeoff, &blown, 1), None);
        // Short of the altitude for the time a climb is given: the takeoff has failed.
        let low = at(top + Vec3::new(0.0, 0.0, 0.5));
        let limit_us = (TAKEOFF_TIMEOUT_MIN * 1e6) as u64;
        assert_eq!(plan.milestone(Phase::Takeoff, &low, limit_us), None);
        assert_eq!(
            plan.milestone(Phase::Takeoff, &low, limit_us + 1),
            Some(Milestone::TakeoffTimedOut)
        );
        let why = plan.takeoff_shortfall(&low, limit_us + 1);
        assert!(
            why.contains("after 20 s") && why.contains("0.50 m"),
            "{why}"
        );
        // A higher takeoff is given four times its climb at 0.8 m/s.
        let mut high = FlightPlan::new(hover(), None);
        let f10 = crate::flight_settings::FlightSettings {
            takeoff_altitude: 10.0,
            ..f
        };
        high.reference(Phase::Takeoff, false, &at(Vec3::zeros()), 0, &f10);
        assert_eq!(
            high.milestone(Phase::Takeoff, &at(Vec3::zeros()), 49_000_000),
            None
        );
        assert_eq!(
            high.milestone(Phase::Takeoff, &at(Vec3::zeros()), 50_000_001),
            Some(Milestone::TakeoffTimedOut)
        );
    }

    #[test]
    fn an_endless_trajectory_never_ends() {
        let f = crate::params::Settings::flight().flight;
        let mut plan = FlightPlan::new(hover(), None);
        plan.reference(Phase::Tracking, true, &at(Vec3::zeros()), 0, &f);
        assert_eq!(
            plan.milestone(Phase::Tracking, &at(Vec3::zeros()), u64::MAX),
            None
        );
    }

    #[test]
    fn a_slowed_trajectory_is_the_same_path_played_slower() {
        let f = crate::params::Settings::flight().flight;
        let circle = Trajectory::Circle {
            radius: 2.0,
            period: 10.0,
            altitude: 0.0,
        };
        let mut full = FlightPlan::new(circle.clone(), None);
        let mut half = FlightPlan::new(circle, None);
        half.set_speed(0.5);
        assert_eq!(half.speed(), 0.5);
        let x = at(Vec3::zeros());
        full.reference(Phase::Tracking, true, &x, 0, &f);
        half.reference(Phase::Tracking, true, &x, 0, &f);
        // Past the blend: half speed at 2t is full speed at t, velocity halved, accel quartered.
        let a = full.reference(Phase::Tracking, true, &x, 4_000_000, &f);
        let b = half.reference(Phase::Tracking, true, &x, 8_000_000, &f);
        assert!((a.p - b.p).norm() < 1e-12);
        assert!((a.v * 0.5 - b.v).norm() < 1e-12);
        assert!((a.a * 0.25 - b.a).norm() < 1e-12);
        // Once tracking has started the speed is fixed: no jump of the reference.
        half.set_speed(1.0);
        assert_eq!(half.speed(), 0.5);
    }
}
