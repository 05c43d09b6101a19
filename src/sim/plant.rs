//! The paper's plant (eq. 47-49, Table 2), integrated with fixed-step RK4.
//!
//! `p' = v`, `v' = -g up + u + Delta`, `Delta = -Pi v + wp(t) / m` (eq. 49 as printed:
//! drag not divided by `m`, the external force divided by `m`), with
//! `wp(t) = [sin4t + cos2t - sin t; cos4t + sin2t - cos t; sin3t cos2t - cos t]` N in the
//! paper's z-up frame. In a NED run the force maps to `(x, y, -z)` and the plant's gravity
//! is 0: the autopilot compensates it, so `u` is the kinematic acceleration.

use crate::control::config::VerticalAxis;
use crate::control::types::{StateEstimate, Vec3};

/// The paper's external force `wp(t)` in the z-up frame, N.
pub fn paper_force(t: f64) -> Vec3 {
    Vec3::new(
        (4.0 * t).sin() + (2.0 * t).cos() - t.sin(),
        (4.0 * t).cos() + (2.0 * t).sin() - t.cos(),
        (3.0 * t).sin() * (2.0 * t).cos() - t.cos(),
    )
}

/// The simulated vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plant {
    /// Mass, kg (Table 2: 2).
    pub mass: f64,
    /// Linear drag `Pi` per axis (Table 2: 0.01).
    pub drag: Vec3,
    /// Gravity the command must hold against, m/s^2 (9.8 z-up; 0 in NED, autopilot-compensated).
    pub gravity: f64,
    /// Frame of the simulation.
    pub frame: VerticalAxis,
    /// Whether the paper's external force acts.
    pub external_force: bool,
}

impl Plant {
    /// Table 2 in the paper's z-up frame.
    pub fn paper() -> Self {
        Self {
            mass: 2.0,
            drag: Vec3::repeat(0.01),
            gravity: 9.8,
            frame: VerticalAxis::ZUp,
            external_force: true,
        }
    }

    /// Table 2 in NED with an ideal autopilot compensating gravity.
    pub fn paper_ned() -> Self {
        Self {
            gravity: 0.0,
            frame: VerticalAxis::ZDown,
            ..Self::paper()
        }
    }

    fn up(&self) -> Vec3 {
        match self.frame {
            VerticalAxis::ZUp => Vec3::new(0.0, 0.0, 1.0),
            VerticalAxis::ZDown => Vec3::new(0.0, 0.0, -1.0),
        }
    }

    /// The lumped disturbance `Delta(t, v)` on the velocity rows, m/s^2.
    pub fn disturbance(&self, t: f64, v: &Vec3) -> Vec3 {
        let mut d = -self.drag.component_mul(v);
        if self.external_force {
            let mut f = paper_force(t);
            if self.frame == VerticalAxis::ZDown {
                f.z = -f.z;
            }
            d += f / self.mass;
        }
        d
    }

    fn derivative(&self, t: f64, x: &StateEstimate, u: &Vec3) -> StateEstimate {
        StateEstimate {
            p: x.v,
            v: -self.gravity * self.up() + u + self.disturbance(t, &x.v),
        }
    }

    /// Advances the state by `dt` with `u` held (RK4).
    pub fn step(&self, t: f64, x: &StateEstimate, u: &Vec3, dt: f64) -> StateEstimate {
        let add = |a: &StateEstimate, k: &StateEstimate, s: f64| StateEstimate {
            p: a.p + k.p * s,
            v: a.v + k.v * s,
        };
        let k1 = self.derivative(t, x, u);
        let k2 = self.derivative(t + 0.5 * dt, &add(x, &k1, 0.5 * dt), u);
        let k3 = self.derivative(t + 0.5 * dt, &add(x, &k2, 0.5 * dt), u);
        let k4 = self.derivative(t + dt, &add(x, &k3, dt), u);
        StateEstimate {
            p: x.p + (k1.p + k2.p * 2.0 + k3.p * 2.0 + k4.p) * (dt / 6.0),
            v: x.v + (k1.v + k2.v * 2.0 + k3.v * 2.0 + k4.v) * (dt / 6.0),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rk4_matches_closed_form_for_constant_acceleration() {
        let plant = Plant {
            drag: Vec3::zeros(),
            external_force: false,
            ..Plant::paper()
        };
        let mut x = StateEstimate {
            p: Vec3::zeros(),
            v: Vec3::new(1.0, 0.0, 0.0),
        };
        let u = Vec3::new(0.5, 0.0, 9.8 + 1.0);
        for k in 0..1000 {
            x = plant.step(k as f64 * 0.001, &x, &u, 0.001);
        }
        assert!((x.p - Vec3::new(1.0 + 0.25, 0.0, 0.5)).norm() < 1e-12);
    }

    #[test]
    fn ned_disturbance_mirrors_z() {
        let zup = Plant::paper();
        let ned = Plant::paper_ned();
        let v = Vec3::new(1.0, 2.0, 3.0);
        let a = zup.disturbance(0.7, &v);
        let b = ned.disturbance(0.7, &Vec3::new(1.0, 2.0, -3.0));
        assert!((a - Vec3::new(b.x, b.y, -b.z)).norm() < 1e-15);
        assert!((a + v * 0.01 - paper_force(0.7) / 2.0).norm() < 1e-15);
    }
}
