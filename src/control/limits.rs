//! Output limits on the kinematic acceleration `a = u + f0_v` (gravity excluded): vertical
//! climb and descent, horizontal magnitude, the tilt the thrust vector needs, and the rate
//! of change. PX4 runs no loop around acceleration setpoints and does not clamp them, so
//! these are the last line of defence before a setpoint leaves fxtrack.

use super::config::Limits;
use super::types::Vec3;

/// The limiter's memory: the last applied kinematic acceleration (for the rate limit), and
/// `tan(tilt_max)` for the tilt limit it was last computed for (a libm call per step
/// otherwise).
#[derive(Debug, Clone, Default)]
pub struct Limiter {
    last: Option<Vec3>,
    tan_tilt: Option<(f64, f64)>,
}

impl Limiter {
    /// Limits the kinematic acceleration `a` for a step of `dt`; `up` is the unit vector
    /// pointing up and `gravity` its magnitude. Returns the limited value and whether a
    /// limit acted. The admissible set is convex, so the rate limit, which moves from the
    /// last (admissible) value towards the new admissible one, keeps the result admissible.
    pub fn apply(&mut self, a: Vec3, up: &Vec3, gravity: f64, dt: f64, l: &Limits) -> (Vec3, bool) {
        if !l.enabled {
            self.last = Some(a);
            return (a, false);
        }
        let vertical = a.dot(up);
        let horizontal = a - up * vertical;
        let v = vertical.clamp(-l.a_down_max, l.a_up_max);
        let tan_tilt = match self.tan_tilt {
            Some((tilt, tan)) if tilt == l.tilt_max => tan,
            _ => {
                let tan = l.tilt_max.tan();
                self.tan_tilt = Some((l.tilt_max, tan));
                tan
            }
        };
        let h_max = l.a_h_max.min((gravity + v) * tan_tilt);
        let h_norm = horizontal.norm();
        let h = if h_norm > h_max {
            horizontal * (h_max / h_norm)
        } else {
            horizontal
        };
        let mut out = h + up * v;
        if l.jerk_max > 0.0
            && let Some(last) = self.last
        {
            let step = out - last;
            let max_step = l.jerk_max * dt;
            let n = step.norm();
            if n > max_step {
                out = last + step * (max_step / n);
            }
        }
        self.last = Some(out);
        let limited = (out - a).norm() > 1e-12 * (1.0 + a.norm());
        (out, limited)
    }

    /// Forgets the last value (the next command is not rate limited).
    pub fn reset(&mut self) {
        self.last = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::config::Limits;

    fn up() -> Vec3 {
        Vec3::new(0.0, 0.0, -1.0)
    }

    #[test]
    fn clamps_each_limit() {
        let l = Limits {
            jerk_max: 0.0,
            ..Limits::flight()
        };
        let mut lim = Limiter::default();
        // Climb request beyond a_up_max (NED: negative z is up).
        let (a, hit) = lim.apply(Vec3::new(0.0, 0.0, -20.0), &up(), 9.81, 0.02, &l);
        assert!(hit);
        assert!((a.z + l.a_up_max).abs() < 1e-12);
        // Horizontal beyond a_h_max.
        let (a, hit) = lim.apply(Vec3::new(30.0, 40.0, 0.0), &up(), 9.81, 0.02, &l);
        assert!(hit);
        assert!((a.xy().norm() - l.a_h_max).abs() < 1e-9);
        // Tilt: while descending at a_down_max the thrust is weak, so less horizontal.
        let (a, _) = lim.apply(Vec3::new(5.0, 0.0, 4.0), &up(), 9.81, 0.02, &l);
        let tilt = (a.xy().norm() / (9.81 + a.dot(&up()))).atan();
        assert!(tilt <= l.tilt_max + 1e-12);
        // Inside: untouched.
        let (a, hit) = lim.apply(Vec3::new(1.0, -1.0, 0.5), &up(), 9.81, 0.02, &l);
        assert!(!hit);
        assert_eq!(a, Vec3::new(1.0, -1.0, 0.5));
    }

    #[test]
    fn rate_limit() {
        let l = Limits {
            jerk_max: 10.0,
            ..Limits::flight()
        };
        let mut lim = Limiter::default();
        lim.apply(Vec3::zeros(), &up(), 9.81, 0.02, &l);
        let (a, hit) = lim.apply(Vec3::new(3.0, 0.0, 0.0), &up(), 9.81, 0.02, &l);
        assert!(hit);
        assert!((a.norm() - 0.2).abs() < 1e-12);
    }
}
