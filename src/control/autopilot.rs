//! What the autopilot allows, as plain numbers: the limits read from its parameters at
//! connect ([`AutopilotLimits`]) and the one hook that fits fxtrack's output limits inside
//! them ([`apply_autopilot_limits`]). The control core never sees where the numbers came
//! from (no link or vehicle types here): the vehicle layer converts its parameters.

use super::actuation::{Actuation, JERK_MARGIN};
use super::config::Limits;

/// The autopilot's own limits on what an acceleration setpoint becomes, in SI units; `None`
/// when the autopilot did not say (an older firmware, a stub without the parameter).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct AutopilotLimits {
    /// Largest tilt, rad (ArduPilot `ANGLE_MAX`, PX4 `MPC_TILTMAX_AIR`).
    pub tilt_max: Option<f64>,
    /// Horizontal jerk limit of the autopilot's acceleration shaping, m/s^3 (ArduPilot
    /// `PSC_JERK_XY`, PX4 `MPC_JERK_MAX`).
    pub jerk_xy: Option<f64>,
    /// Vertical jerk limit, m/s^3 (ArduPilot `PSC_JERK_Z`).
    pub jerk_z: Option<f64>,
    /// Largest horizontal acceleration, m/s^2 (PX4 `MPC_ACC_HOR`).
    pub acc_hor: Option<f64>,
}

/// One limit of fxtrack's that the autopilot's made smaller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LimitClamp {
    /// Which limit (`"tilt_max"`).
    pub limit: &'static str,
    /// fxtrack's value before, in the limit's unit (rad for the tilt).
    pub from: f64,
    /// The value now in force.
    pub to: f64,
}

/// Fits `limits` inside what the autopilot allows, once, before fxtrack engages (and again
/// whenever the configured limits change): each limit becomes the smaller of fxtrack's and
/// the autopilot's. Returns what changed, for the log. Limits the autopilot did not report,
/// and unusable reports (non-finite, not positive), leave fxtrack's value alone.
///
/// The tilt: asking for more tilt than `ANGLE_MAX` / `MPC_TILTMAX_AIR` only saturates inside
/// the autopilot, where fxtrack's controller cannot see it. The rate limit: an autopilot that
/// shapes its acceleration target at a jerk limit (ArduCopter's `PSC_JERK_XY`, `PSC_JERK_Z`)
/// flies a faster-changing command late and small, so fxtrack's own rate limit (0 = none)
/// becomes at most [`JERK_MARGIN`] of the smaller of the two and the autopilot's shaping has
/// nothing left to do (see [`super::actuation`]).
pub fn apply_autopilot_limits(limits: &mut Limits, ap: &AutopilotLimits) -> Vec<LimitClamp> {
    let mut changed = Vec::new();
    let jerk = actuation(ap);
    let smallest = jerk.jerk_h.min(jerk.jerk_v);
    if smallest.is_finite() {
        let allowed = JERK_MARGIN * smallest;
        if limits.jerk_max <= 0.0 || limits.jerk_max > allowed {
            changed.push(LimitClamp {
                limit: "jerk_max",
                from: limits.jerk_max,
                to: allowed,
            });
            limits.jerk_max = allowed;
        }
    }
    if let Some(tilt) = ap.tilt_max.filter(|t| t.is_finite() && *t > 0.0)
        && tilt < limits.tilt_max
    {
        changed.push(LimitClamp {
            limit: "tilt_max",
            from: limits.tilt_max,
            to: tilt,
        });
        limits.tilt_max = tilt;
    }
    changed
}

/// The autopilot's shaping of the command, for the observer (unlimited where it reported
/// none, or nothing usable).
pub fn actuation(ap: &AutopilotLimits) -> Actuation {
    let positive = |v: Option<f64>| v.filter(|x| x.is_finite() && *x > 0.0);
    Actuation {
        jerk_h: positive(ap.jerk_xy).unwrap_or(f64::INFINITY),
        jerk_v: positive(ap.jerk_z).unwrap_or(f64::INFINITY),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_smaller_tilt_wins_and_missing_or_bad_values_change_nothing() {
        let mut l = Limits::flight();
        assert_eq!(l.tilt_max, 45f64.to_radians());
        let thirty = 30f64.to_radians();
        let ap = AutopilotLimits {
            tilt_max: Some(thirty),
            ..AutopilotLimits::default()
        };
        let changed = apply_autopilot_limits(&mut l, &ap);
        assert_eq!(l.tilt_max, thirty);
        assert_eq!(
            changed,
            vec![LimitClamp {
                limit: "tilt_max",
                from: 45f64.to_radians(),
                to: thirty
            }]
        );
        // Already within: nothing to say, applying twice is idempotent.
        assert!(apply_autopilot_limits(&mut l, &ap).is_empty());
        // A more permissive autopilot does not loosen fxtrack's own limit.
        let wide = AutopilotLimits {
            tilt_max: Some(60f64.to_radians()),
            ..ap
        };
        assert!(apply_autopilot_limits(&mut l, &wide).is_empty());
        assert_eq!(l.tilt_max, thirty);
        for bad in [None, Some(f64::NAN), Some(0.0), Some(-1.0)] {
            let mut l = Limits::flight();
            let ap = AutopilotLimits {
                tilt_max: bad,
                ..AutopilotLimits::default()
            };
            assert!(apply_autopilot_limits(&mut l, &ap).is_empty(), "{bad:?}");
            assert_eq!(l, Limits::flight());
        }
    }

    #[test]
    fn ardupilot_s_jerk_limit_caps_fxtrack_s_rate_limit_with_a_margin() {
        let ap = AutopilotLimits {
            jerk_xy: Some(5.0),
            jerk_z: Some(6.0),
            ..AutopilotLimits::default()
        };
        let mut l = Limits::flight();
        assert_eq!(l.jerk_max, 0.0, "no rate limit of fxtrack's own by default");
        let changed = apply_autopilot_limits(&mut l, &ap);
        assert!((l.jerk_max - JERK_MARGIN * 5.0).abs() < 1e-12);
        assert_eq!(changed.len(), 1);
        assert_eq!(changed[0].limit, "jerk_max");
        let act = actuation(&ap);
        assert_eq!((act.jerk_h, act.jerk_v), (5.0, 6.0));
        assert!(act.shapes());
        // A stricter limit of fxtrack's own stays; PX4 (no jerk reported) shapes nothing.
        let mut strict = Limits {
            jerk_max: 2.0,
            ..Limits::flight()
        };
        assert!(apply_autopilot_limits(&mut strict, &ap).is_empty());
        assert_eq!(strict.jerk_max, 2.0);
        let px4 = AutopilotLimits {
            tilt_max: Some(0.7),
            jerk_xy: None,
            jerk_z: Some(f64::NAN),
            acc_hor: Some(5.0),
        };
        assert!(!actuation(&px4).shapes());
        let mut l = Limits::flight();
        apply_autopilot_limits(&mut l, &px4);
        assert_eq!(l.jerk_max, 0.0);
    }
}
