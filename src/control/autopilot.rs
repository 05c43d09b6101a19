//! What the autopilot allows, as plain numbers: the limits read from its parameters at
//! connect ([`AutopilotLimits`]) and the one hook that fits fxtrack's output limits inside
//! them ([`apply_autopilot_limits`]). The control core never sees where the numbers came
//! from (no link or vehicle types here): the vehicle layer converts its parameters.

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
/// For now only the tilt: asking for more tilt than `ANGLE_MAX` / `MPC_TILTMAX_AIR` only
/// saturates inside the autopilot, where fxtrack's controller cannot see it. The jerk and
/// acceleration fields are carried for the actuation model.
pub fn apply_autopilot_limits(limits: &mut Limits, ap: &AutopilotLimits) -> Vec<LimitClamp> {
    let mut changed = Vec::new();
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
}
