//! The actuation path between fxtrack's acceleration command and the acceleration the vehicle
//! flies, as far as the autopilot's own parameters tell it: the rate (jerk) limit the
//! autopilot puts on its acceleration target, and its tilt limit.
//!
//! ArduCopter does not fly an acceleration setpoint as given: in GUIDED its position
//! controller moves its acceleration target towards the command by at most `PSC_JERK_XY dt`
//! per loop (the horizontal target as a 2-D vector, `shape_accel_xy`), the vertical one by
//! `PSC_JERK_Z dt`, and tilts no further than `ANGLE_MAX`. Measured on ArduCopter SITL, a
//! command changing at 17.5 m/s^3 came out at 5 m/s^3, late by 0.5-1 s at 0.4x its size; an
//! observer told the command instead of what was flown read the gap as a disturbance and the
//! loop oscillated at 2.2 m RMS. So the model here serves three purposes at once:
//!
//! - the output limits keep fxtrack's command within the autopilot's jerk limit (with a
//!   margin, [`JERK_MARGIN`]; [`super::autopilot::apply_autopilot_limits`]), so the
//!   autopilot's shaping has nothing to do;
//! - the [`Shaper`] reproduces that shaping, and the observer propagates with the shaped
//!   target (what the vehicle will fly), not the raw command, should the command still
//!   exceed the limit (a retune, a step in the reference);
//! - the reference is checked against the same limits before it is flown
//!   ([`crate::pilot::feasible`]).
//!
//! PX4 runs no such shaping for acceleration setpoints (it only tilt-limits them with
//! `MPC_TILTMAX_AIR`), so there the jerk limits stay unlimited.

use super::types::Vec3;

/// Share of the autopilot's jerk limit fxtrack's own rate limit uses: the autopilot's loop
/// (400 Hz) and fxtrack's (50 Hz) do not sample the same instants, and the margin keeps the
/// autopilot's shaping inactive.
pub const JERK_MARGIN: f64 = 0.8;

/// The shaping model the controller applies to its own command to predict what is flown.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Actuation {
    /// Jerk limit of the horizontal acceleration target (2-D norm), m/s^3; infinite: none.
    pub jerk_h: f64,
    /// Jerk limit of the vertical acceleration target, m/s^3; infinite: none.
    pub jerk_v: f64,
}

impl Default for Actuation {
    fn default() -> Self {
        Self::ideal()
    }
}

impl Actuation {
    /// No shaping: the vehicle flies the command (PX4, the stub's ideal personality).
    pub fn ideal() -> Self {
        Self {
            jerk_h: f64::INFINITY,
            jerk_v: f64::INFINITY,
        }
    }

    /// Whether the autopilot shapes the command at all.
    pub fn shapes(&self) -> bool {
        self.jerk_h.is_finite() || self.jerk_v.is_finite()
    }
}

/// The autopilot's shaping of the acceleration target, as ArduCopter's `shape_accel_xy` and
/// `shape_accel` do it: the target moves towards the command by at most `jerk dt`
/// (horizontal as a 2-D vector, vertical alone). Stepping once over `dt` towards a command
/// held for `dt` equals the autopilot's many smaller steps towards the same command.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Shaper {
    target: Option<Vec3>,
}

impl Shaper {
    /// The target after a step of `dt` towards the kinematic acceleration `cmd`; `up` is the
    /// unit vector pointing up. The first call starts the target at the command.
    pub fn apply(&mut self, cmd: Vec3, up: &Vec3, act: &Actuation, dt: f64) -> Vec3 {
        let Some(last) = self.target else {
            self.target = Some(cmd);
            return cmd;
        };
        let step = cmd - last;
        let v = step.dot(up);
        let h = step - up * v;
        let h_max = act.jerk_h * dt;
        let h = if h.norm() > h_max {
            h * (h_max / h.norm())
        } else {
            h
        };
        let v_max = act.jerk_v * dt;
        let v = v.clamp(-v_max, v_max);
        let out = last + h + up * v;
        self.target = Some(out);
        out
    }

    /// Forgets the target (the autopilot restarts its own from the next command).
    pub fn reset(&mut self) {
        self.target = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn up() -> Vec3 {
        Vec3::new(0.0, 0.0, -1.0)
    }

    #[test]
    fn the_shaper_moves_at_the_jerk_limit_like_ardupilot() {
        let act = Actuation {
            jerk_h: 5.0,
            jerk_v: 2.0,
        };
        let mut s = Shaper::default();
        assert_eq!(s.apply(Vec3::zeros(), &up(), &act, 0.02), Vec3::zeros());
        // A 3 m/s^2 step north-east and 1 m/s^2 up: 0.1 m/s^2 per 20 ms horizontally
        // along the step's direction, 0.04 vertically.
        let cmd = Vec3::new(3.0 / 2f64.sqrt(), 3.0 / 2f64.sqrt(), -1.0);
        let a = s.apply(cmd, &up(), &act, 0.02);
        assert!((a.xy().norm() - 0.1).abs() < 1e-12);
        assert!((a.x - a.y).abs() < 1e-12);
        assert!((a.z + 0.04).abs() < 1e-12);
        // It gets there after 3 / 5 s horizontally and 1 / 2 s vertically.
        let mut last = a;
        for _ in 0..40 {
            last = s.apply(cmd, &up(), &act, 0.02);
        }
        assert!((last - cmd).norm() < 1e-9);
        // A command within the limit passes through untouched.
        let small = cmd + Vec3::new(0.05, 0.0, -0.01);
        assert_eq!(s.apply(small, &up(), &act, 0.02), small);
    }

    #[test]
    fn without_limits_the_shaper_is_the_identity() {
        let mut s = Shaper::default();
        let act = Actuation::ideal();
        s.apply(Vec3::zeros(), &up(), &act, 0.02);
        let big = Vec3::new(30.0, -20.0, 5.0);
        assert_eq!(s.apply(big, &up(), &act, 0.02), big);
        s.reset();
        assert_eq!(s.apply(-big, &up(), &act, 0.02), -big);
    }
}
