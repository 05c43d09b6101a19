//! What a reference asks of the vehicle (its peak horizontal and vertical acceleration and
//! jerk, the blend-in from rest included), and the start that keeps it within what the
//! vehicle allows: the shortest blend time at least the configured one, and the playback
//! speed. Pure arithmetic on [`Trajectory::sample`] and [`super::plan::blended`].
//!
//! The blend matters as much as the trajectory: a figure-8 of size 3 m and period 12 s asks
//! for 1.8 m/s^3 once under way, but blended in from rest over 2 s for 21.6 m/s^3, four times
//! ArduCopter's jerk limit; over 6 s for 2.4 m/s^3.
//!
//! Playing a trajectory at speed `s` (trajectory time `s t`) scales its velocity by `s`, its
//! acceleration by `s^2` and its jerk by `s^3`, so a reference that asks for more than the
//! autopilot will fly (ArduCopter's jerk limit `PSC_JERK_XY`, a tilt limit) is slowed to fit
//! instead of being chased into saturation, where a rate-limited loop goes unstable.

use crate::control::config::{Limits, VerticalAxis};
use crate::control::types::{Reference, Vec3};
use crate::trajectory::Trajectory;

use super::plan::blended;

/// Peak demands of a trajectory over a horizon (its own frame; horizontal = x and y).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Demand {
    /// Largest horizontal acceleration, m/s^2.
    pub accel_h: f64,
    /// Largest vertical acceleration, m/s^2.
    pub accel_v: f64,
    /// Largest horizontal jerk, m/s^3.
    pub jerk_h: f64,
    /// Largest vertical jerk, m/s^3.
    pub jerk_v: f64,
}

/// What the reference may use of the vehicle's limits (the rest is left to the feedback).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Budget {
    /// Horizontal acceleration the reference may ask for, m/s^2.
    pub accel_h: f64,
    /// Vertical acceleration, m/s^2.
    pub accel_v: f64,
    /// Horizontal jerk, m/s^3 (`f64::INFINITY`: unlimited).
    pub jerk_h: f64,
    /// Vertical jerk, m/s^3.
    pub jerk_v: f64,
}

/// Samples per second of trajectory time when searching for the peaks.
const RATE: f64 = 100.0;
/// Longest stretch of trajectory searched, s (periodic trajectories repeat within it).
const HORIZON_MAX: f64 = 120.0;

/// The peaks of `trajectory` over `[0, horizon]` s (at most two minutes), jerk by central
/// differences of the acceleration.
pub fn demand(trajectory: &Trajectory, horizon: f64) -> Demand {
    let horizon = horizon.clamp(1.0, HORIZON_MAX);
    let n = (horizon * RATE).ceil() as usize;
    let h = 1.0 / RATE;
    peaks((0..=n).map(|k| trajectory.sample(k as f64 * h).a), h)
}

/// The largest playback speed in `(0, 1]` at which `d` fits `b`: 1 when it already fits.
pub fn feasible_speed(d: &Demand, b: &Budget) -> f64 {
    let mut s: f64 = 1.0;
    let mut fit = |need: f64, have: f64, power: f64| {
        if need > have && have > 0.0 {
            s = s.min((have / need).powf(1.0 / power));
        }
    };
    fit(d.accel_h, b.accel_h, 2.0);
    fit(d.accel_v, b.accel_v, 2.0);
    fit(d.jerk_h, b.jerk_h, 3.0);
    fit(d.jerk_v, b.jerk_v, 3.0);
    s
}

/// Share of the output limits the reference may use: the rest is the feedback's.
pub const REFERENCE_SHARE: f64 = 0.6;

/// How much of a trajectory without a period is checked, s.
pub const HORIZON: f64 = 30.0;

/// Longest blend fxtrack lengthens a start to, s.
pub const BLEND_MAX: f64 = 30.0;

impl Budget {
    /// [`REFERENCE_SHARE`] of the output limits: the horizontal acceleration the tilt limit
    /// allows at hover (or `a_h_max`, if smaller), the vertical limits, the rate limit (both
    /// axes; unlimited when it is 0). Without limits, unlimited.
    pub fn of(limits: &Limits, gravity: f64) -> Self {
        if !limits.enabled {
            return Self::unlimited();
        }
        let jerk = if limits.jerk_max > 0.0 {
            REFERENCE_SHARE * limits.jerk_max
        } else {
            f64::INFINITY
        };
        Self {
            accel_h: REFERENCE_SHARE * limits.a_h_max.min(gravity * limits.tilt_max.tan()),
            accel_v: REFERENCE_SHARE * limits.a_up_max.min(limits.a_down_max),
            jerk_h: jerk,
            jerk_v: jerk,
        }
    }

    /// No limit at all.
    pub fn unlimited() -> Self {
        Self {
            accel_h: f64::INFINITY,
            accel_v: f64::INFINITY,
            jerk_h: f64::INFINITY,
            jerk_v: f64::INFINITY,
        }
    }

    fn fits(&self, d: &Demand) -> bool {
        d.accel_h <= self.accel_h
            && d.accel_v <= self.accel_v
            && d.jerk_h <= self.jerk_h
            && d.jerk_v <= self.jerk_v
    }
}

/// The peaks of the reference as flown from rest: `trajectory` played at `speed`, blended
/// in over `blend` s, over `[0, blend + horizon]`.
pub fn blended_demand(trajectory: &Trajectory, speed: f64, blend: f64, horizon: f64) -> Demand {
    let span = (blend + horizon.clamp(1.0, HORIZON_MAX)).min(BLEND_MAX + HORIZON_MAX);
    let n = (span * RATE).ceil() as usize;
    let h = 1.0 / RATE;
    let at = |t: f64| {
        let r = trajectory.sample_in(speed * t, VerticalAxis::ZUp);
        let r = Reference {
            p: r.p,
            v: r.v * speed,
            a: r.a * (speed * speed),
        };
        blended(Vec3::zeros(), r, t, blend).a
    };
    peaks((0..=n).map(|k| at(k as f64 * h)), h)
}

fn peaks(mut accel: impl Iterator<Item = Vec3>, h: f64) -> Demand {
    let split = |a: Vec3| (a.xy().norm(), a.z.abs());
    let mut d = Demand::default();
    let Some(mut prev) = accel.next() else {
        return d;
    };
    for a in accel {
        let (ah, av) = split(a);
        let (jh, jv) = split((a - prev) / h);
        d.accel_h = d.accel_h.max(ah);
        d.accel_v = d.accel_v.max(av);
        d.jerk_h = d.jerk_h.max(jh);
        d.jerk_v = d.jerk_v.max(jv);
        prev = a;
    }
    d
}

/// How a reference starts: its playback speed and blend time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Start {
    /// Playback speed in `(0, 1]`.
    pub speed: f64,
    /// Blend-in time, s.
    pub blend: f64,
    /// Peak demand of the reference so started.
    pub demand: Demand,
    /// Whether it fits the budget (false only when even [`BLEND_MAX`] does not suffice).
    pub fits: bool,
}

/// The start of `trajectory` within `budget`: full speed unless the trajectory itself asks
/// for too much, then the shortest blend of at least `blend` s (in steps of 0.5 s, at most
/// [`BLEND_MAX`]) whose start fits. `horizon`: how much of the trajectory is checked (one
/// period of a periodic one is enough).
pub fn plan_start(trajectory: &Trajectory, blend: f64, budget: &Budget, horizon: f64) -> Start {
    let speed = feasible_speed(&demand(trajectory, horizon), budget);
    let mut t = blend.max(0.0);
    loop {
        let d = blended_demand(trajectory, speed, t, horizon);
        let fits = budget.fits(&d);
        if fits || t >= BLEND_MAX {
            return Start {
                speed,
                blend: t,
                demand: d,
                fits,
            };
        }
        t = (t + 0.5).min(BLEND_MAX);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn figure8(size: f64, period: f64) -> Trajectory {
        Trajectory::Figure8 {
            size,
            period,
            altitude: 0.0,
        }
    }

    #[test]
    fn a_figure8_asks_for_what_its_formula_gives() {
        // x = a sin(wt), y = a/2 sin(2wt): |a_y| alone peaks at 2 a w^2 and |j_y| at
        // 4 a w^3; with x the horizontal norm lies between that and sqrt(1 + 4) a w^2 and
        // sqrt(1 + 16) a w^3.
        let (a, period) = (3.0, 12.0);
        let w = 2.0 * std::f64::consts::PI / period;
        let d = demand(&figure8(a, period), period);
        let (acc, jerk) = (a * w * w, a * w.powi(3));
        assert!(
            d.accel_h >= 2.0 * acc * 0.999 && d.accel_h <= 5f64.sqrt() * acc,
            "{d:?}"
        );
        assert!(
            d.jerk_h >= 4.0 * jerk * 0.99 && d.jerk_h <= 17f64.sqrt() * jerk,
            "{d:?}"
        );
        assert_eq!(d.accel_v, 0.0);
    }

    #[test]
    fn a_reference_within_its_budget_is_flown_as_given() {
        let d = demand(&figure8(2.0, 20.0), 20.0);
        let b = Budget {
            accel_h: 3.0,
            accel_v: 2.0,
            jerk_h: 2.4,
            jerk_v: 2.4,
        };
        assert_eq!(feasible_speed(&d, &b), 1.0);
    }

    #[test]
    fn a_reference_too_sharp_for_the_jerk_limit_is_slowed_until_it_fits() {
        let traj = figure8(3.0, 4.0);
        let d = demand(&traj, 4.0);
        let b = Budget {
            accel_h: 100.0,
            accel_v: 100.0,
            jerk_h: 2.0,
            jerk_v: 2.0,
        };
        let s = feasible_speed(&d, &b);
        assert!(s < 1.0);
        // Played at s the jerk scales by s^3: it meets the budget exactly.
        assert!((d.jerk_h * s.powi(3) - 2.0).abs() < 1e-9);
        // The slowed trajectory, sampled, asks for no more than the budget.
        let slowed = figure8(3.0, 4.0 / s);
        assert!(demand(&slowed, 4.0 / s).jerk_h <= 2.0 * 1.01);
    }

    #[test]
    fn no_budget_means_no_slowing() {
        let d = demand(&figure8(3.0, 2.0), 2.0);
        let b = Budget {
            accel_h: f64::INFINITY,
            accel_v: f64::INFINITY,
            jerk_h: f64::INFINITY,
            jerk_v: f64::INFINITY,
        };
        assert_eq!(feasible_speed(&d, &b), 1.0);
    }

    #[test]
    fn a_fast_figure8_gets_a_longer_blend_and_keeps_its_speed() {
        let fast = figure8(3.0, 12.0);
        let b = Budget {
            accel_h: 3.2,
            accel_v: 2.4,
            jerk_h: 2.4,
            jerk_v: 2.4,
        };
        // From rest in 2 s it asks for far more jerk than the budget.
        assert!(blended_demand(&fast, 1.0, 2.0, 12.0).jerk_h > 15.0);
        let s = plan_start(&fast, 2.0, &b, 12.0);
        assert!(s.fits, "{s:?}");
        assert_eq!(s.speed, 1.0);
        assert!(s.blend > 4.0 && s.blend <= 8.0, "{s:?}");
        assert!(s.demand.jerk_h <= 2.4);
        // One step shorter would not fit (the shortest fitting blend is chosen).
        assert!(blended_demand(&fast, 1.0, s.blend - 0.5, 12.0).jerk_h > 2.4);
        // A blend already long enough is kept.
        assert_eq!(plan_start(&fast, 10.0, &b, 12.0).blend, 10.0);
    }

    #[test]
    fn the_budget_is_a_share_of_the_limits() {
        let l = Limits {
            jerk_max: 4.0,
            tilt_max: 30f64.to_radians(),
            ..Limits::flight()
        };
        let b = Budget::of(&l, 9.81);
        assert!((b.jerk_h - REFERENCE_SHARE * 4.0).abs() < 1e-12);
        let tilt_acc = 9.81 * 30f64.to_radians().tan();
        assert!((b.accel_h - REFERENCE_SHARE * tilt_acc.min(l.a_h_max)).abs() < 1e-12);
        let none = Budget::of(&Limits { jerk_max: 0.0, ..l }, 9.81);
        assert_eq!(none.jerk_h, f64::INFINITY);
        let off = Budget::of(
            &Limits {
                enabled: false,
                ..l
            },
            9.81,
        );
        assert_eq!(off, Budget::unlimited());
        // Unlimited: the configured start is kept as it is.
        let s = plan_start(&figure8(3.0, 2.0), 2.0, &off, 2.0);
        assert_eq!((s.speed, s.blend, s.fits), (1.0, 2.0, true));
    }
}
