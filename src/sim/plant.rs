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
///
/// One `sin_cos` of `t`; the harmonics follow from the double- and sum-angle identities
/// (`sin 2t = 2 s c`, `cos 2t = (c - s)(c + s)`, `sin 3t = sin 2t c + cos 2t s`, `4t` from
/// `2t` likewise). They agree with evaluating each harmonic directly to a few ulp
/// (absolute, the force is O(1)) and cost one trig call instead of seven distinct ones.
pub fn paper_force(t: f64) -> Vec3 {
    paper_force_at_phase(t.sin_cos())
}

/// [`paper_force`] from `(sin t, cos t)`.
fn paper_force_at_phase((s1, c1): (f64, f64)) -> Vec3 {
    let s2 = 2.0 * s1 * c1;
    let c2 = (c1 - s1) * (c1 + s1);
    let s3 = s2 * c1 + c2 * s1;
    let s4 = 2.0 * s2 * c2;
    let c4 = (c2 - s2) * (c2 + s2);
    Vec3::new(s4 + c2 - s1, c4 + s2 - c1, s3 * c2 - c1)
}

/// The external acceleration at the three RK4 stage times of one step: its start, its
/// midpoint and its end (the start's value is the previous step's end).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StageForces {
    /// At the step's start `t`.
    pub start: Vec3,
    /// At `t + dt / 2`.
    pub mid: Vec3,
    /// At the step's end.
    pub end: Vec3,
}

/// The external acceleration along a run of fixed steps `dt`, one `sin_cos` per step: at
/// each step's end. The midpoint's phase is the start's rotated by `dt / 2`, a few ulp
/// from evaluating it directly and never accumulated (every start was evaluated directly).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceTrack {
    /// `(sin, cos)` of `dt / 2`.
    half: (f64, f64),
    /// `(sin, cos)` of the force's phase `t + force_t0` at the current step's start.
    phase: (f64, f64),
    /// The external acceleration there.
    accel: Vec3,
}

impl ForceTrack {
    /// The external acceleration at the current step's start.
    pub fn accel(&self) -> Vec3 {
        self.accel
    }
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
    /// The external force is `wp(t + force_t0)`: a SITL flight meets the force at the stub's
    /// clock, which was already running when tracking started (0 in the paper scenario).
    pub force_t0: f64,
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
            force_t0: 0.0,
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

    /// The unit vector up in the plant's frame.
    pub fn up(&self) -> Vec3 {
        match self.frame {
            VerticalAxis::ZUp => Vec3::new(0.0, 0.0, 1.0),
            VerticalAxis::ZDown => Vec3::new(0.0, 0.0, -1.0),
        }
    }

    /// The external part `wp(t) / m` of the disturbance in the plant's frame, m/s^2 (zero
    /// without the paper's force).
    pub fn external_accel(&self, t: f64) -> Vec3 {
        if !self.external_force {
            return Vec3::zeros();
        }
        self.accel_at_phase((t + self.force_t0).sin_cos())
    }

    /// `wp / m` in the plant's frame from the force's phase `(sin, cos)`.
    fn accel_at_phase(&self, phase: (f64, f64)) -> Vec3 {
        let mut f = paper_force_at_phase(phase);
        if self.frame == VerticalAxis::ZDown {
            f.z = -f.z;
        }
        f / self.mass
    }

    /// A [`ForceTrack`] of steps `dt` starting at `t`.
    pub fn force_track(&self, t: f64, dt: f64) -> ForceTrack {
        let phase = (t + self.force_t0).sin_cos();
        ForceTrack {
            half: (0.5 * dt).sin_cos(),
            phase,
            accel: if self.external_force {
                self.accel_at_phase(phase)
            } else {
                Vec3::zeros()
            },
        }
    }

    /// The external accelerations of the track's current step, which ends at `t_end`
    /// (`t + dt` in exact arithmetic); the track moves on to the next step.
    pub fn advance_forces(&self, track: &mut ForceTrack, t_end: f64) -> StageForces {
        let start = track.accel;
        if !self.external_force {
            return StageForces {
                start,
                mid: start,
                end: start,
            };
        }
        let ((s, c), (sh, ch)) = (track.phase, track.half);
        let mid = self.accel_at_phase((s * ch + c * sh, c * ch - s * sh));
        track.phase = (t_end + self.force_t0).sin_cos();
        track.accel = self.accel_at_phase(track.phase);
        StageForces {
            start,
            mid,
            end: track.accel,
        }
    }

    /// The lumped disturbance `Delta(t, v)` on the velocity rows, m/s^2.
    pub fn disturbance(&self, t: f64, v: &Vec3) -> Vec3 {
        self.disturbance_with(v, &self.external_accel(t))
    }

    /// `Delta` with the external acceleration `ext` at that time already computed.
    pub fn disturbance_with(&self, v: &Vec3, ext: &Vec3) -> Vec3 {
        let d = -self.drag.component_mul(v);
        if self.external_force { d + ext } else { d }
    }

    /// The external accelerations of the step from `t` to `t_end` (`t + dt` in exact
    /// arithmetic), `start` given (the previous step's `end`).
    pub fn stage_forces(&self, t: f64, dt: f64, t_end: f64, start: &Vec3) -> StageForces {
        StageForces {
            start: *start,
            mid: self.external_accel(t + 0.5 * dt),
            end: self.external_accel(t_end),
        }
    }

    /// [`Plant::step`] with the external acceleration at `t` given (`ext0`, from the
    /// previous step or [`Plant::external_accel`]) and returned at `t + dt` for the next
    /// step: two force evaluations per step instead of four, the same numbers bit for bit.
    pub fn step_cached(
        &self,
        t: f64,
        x: &StateEstimate,
        u: &Vec3,
        dt: f64,
        ext0: &Vec3,
    ) -> (StateEstimate, Vec3) {
        let ext = self.stage_forces(t, dt, t + dt, ext0);
        (self.step_forced(x, u, dt, &ext), ext.end)
    }

    /// One RK4 step of `dt` with `u` held and the external acceleration at the stage times
    /// given.
    pub fn step_forced(
        &self,
        x: &StateEstimate,
        u: &Vec3,
        dt: f64,
        ext: &StageForces,
    ) -> StateEstimate {
        let drift = -self.gravity * self.up() + u;
        let f = |v: &Vec3, ext: &Vec3| drift + self.disturbance_with(v, ext);
        let (h2, h) = (0.5 * dt, dt);
        let k1 = (x.v, f(&x.v, &ext.start));
        let v2 = x.v + k1.1 * h2;
        let k2 = (v2, f(&v2, &ext.mid));
        let v3 = x.v + k2.1 * h2;
        let k3 = (v3, f(&v3, &ext.mid));
        let v4 = x.v + k3.1 * h;
        let k4 = (v4, f(&v4, &ext.end));
        StateEstimate {
            p: x.p + (k1.0 + k2.0 * 2.0 + k3.0 * 2.0 + k4.0) * (dt / 6.0),
            v: x.v + (k1.1 + k2.1 * 2.0 + k3.1 * 2.0 + k4.1) * (dt / 6.0),
        }
    }

    /// One RK4 step of the plant with an actuation model: the target acceleration
    /// `target` (the command after the mass mismatch) reaches the vehicle through a
    /// first-order lag of time constant `lag` (state `a`, the applied acceleration; none
    /// when `lag` is 0), and `extra` (wind and gusts, m/s^2) acts on top of `Delta`.
    /// Returns the new state, the new applied acceleration and the external acceleration
    /// at `t + dt`.
    #[allow(clippy::too_many_arguments)] // one integration step of a three-part state
    pub fn step_actuated(
        &self,
        t: f64,
        x: &StateEstimate,
        a: &Vec3,
        target: &Vec3,
        lag: f64,
        extra: &Vec3,
        dt: f64,
        ext0: &Vec3,
    ) -> (StateEstimate, Vec3, Vec3) {
        let ext = self.stage_forces(t, dt, t + dt, ext0);
        let (next, a_next) = self.step_actuated_forced(x, a, target, lag, extra, dt, &ext);
        (next, a_next, ext.end)
    }

    /// [`Plant::step_actuated`] with the external acceleration at the stage times given;
    /// returns the new state and the new applied acceleration.
    #[allow(clippy::too_many_arguments)] // one integration step of a three-part state
    pub fn step_actuated_forced(
        &self,
        x: &StateEstimate,
        a: &Vec3,
        target: &Vec3,
        lag: f64,
        extra: &Vec3,
        dt: f64,
        ext: &StageForces,
    ) -> (StateEstimate, Vec3) {
        let g = -self.gravity * self.up() + extra;
        let (ext0, ext_mid, ext1) = (&ext.start, &ext.mid, &ext.end);
        let (h2, h) = (0.5 * dt, dt);
        if lag <= 0.0 {
            let drift = g + target;
            let f = |v: &Vec3, ext: &Vec3| drift + self.disturbance_with(v, ext);
            let k1 = f(&x.v, ext0);
            let v2 = x.v + k1 * h2;
            let k2 = f(&v2, ext_mid);
            let v3 = x.v + k2 * h2;
            let k3 = f(&v3, ext_mid);
            let v4 = x.v + k3 * h;
            let k4 = f(&v4, ext1);
            let next = StateEstimate {
                p: x.p + (x.v + v2 * 2.0 + v3 * 2.0 + v4) * (dt / 6.0),
                v: x.v + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (dt / 6.0),
            };
            return (next, *target);
        }
        let inv = 1.0 / lag;
        let f = |v: &Vec3, acc: &Vec3, ext: &Vec3| {
            (
                g + acc + self.disturbance_with(v, ext),
                (target - acc) * inv,
            )
        };
        let k1 = f(&x.v, a, ext0);
        let (v2, a2) = (x.v + k1.0 * h2, a + k1.1 * h2);
        let k2 = f(&v2, &a2, ext_mid);
        let (v3, a3) = (x.v + k2.0 * h2, a + k2.1 * h2);
        let k3 = f(&v3, &a3, ext_mid);
        let (v4, a4) = (x.v + k3.0 * h, a + k3.1 * h);
        let k4 = f(&v4, &a4, ext1);
        let next = StateEstimate {
            p: x.p + (x.v + v2 * 2.0 + v3 * 2.0 + v4) * (dt / 6.0),
            v: x.v + (k1.0 + k2.0 * 2.0 + k3.0 * 2.0 + k4.0) * (dt / 6.0),
        };
        let a_next = a + (k1.1 + k2.1 * 2.0 + k3.1 * 2.0 + k4.1) * (dt / 6.0);
        (next, a_next)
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
    fn cached_step_is_bit_identical_to_the_plain_step() {
        for plant in [Plant::paper(), Plant::paper_ned()] {
            let mut x = StateEstimate {
                p: Vec3::new(-5.0, 3.0, 2.0),
                v: Vec3::new(0.1, -0.2, 0.3),
            };
            let mut y = x;
            let dt = 0.001;
            let mut ext = plant.external_accel(0.0);
            for k in 0..3000 {
                let t = k as f64 * dt;
                let u = Vec3::new((0.01 * k as f64).sin(), 0.5, 9.8);
                x = plant.step(t, &x, &u, dt);
                let (next, ext1) = plant.step_cached(t, &y, &u, dt, &ext);
                y = next;
                // The runner reuses the returned value only when the times agree bit for bit.
                let t_next = (k + 1) as f64 * dt;
                ext = if (t + dt).to_bits() == t_next.to_bits() {
                    ext1
                } else {
                    plant.external_accel(t_next)
                };
                assert_eq!(x, y, "step {k}");
            }
        }
    }

    #[test]
    fn a_lagged_acceleration_approaches_its_target_with_the_time_constant() {
        let plant = Plant {
            drag: Vec3::zeros(),
            external_force: false,
            ..Plant::paper_ned()
        };
        let (mut x, mut a) = (
            StateEstimate {
                p: Vec3::zeros(),
                v: Vec3::zeros(),
            },
            Vec3::zeros(),
        );
        let target = Vec3::new(1.0, 0.0, 0.0);
        let z = Vec3::zeros();
        for k in 0..100 {
            (x, a, _) = plant.step_actuated(k as f64 * 0.001, &x, &a, &target, 0.1, &z, 0.001, &z);
        }
        // After one time constant: a = 1 - 1/e, v = t - tau (1 - e^-1) = 0.1 / e.
        assert!((a.x - (1.0 - (-1.0f64).exp())).abs() < 1e-9, "{}", a.x);
        assert!((x.v.x - 0.1 * (-1.0f64).exp()).abs() < 1e-9, "{}", x.v.x);
        // Without lag it is the plain step.
        let u = Vec3::new(0.3, -0.2, 0.1);
        let x0 = StateEstimate {
            p: Vec3::new(1.0, 2.0, 3.0),
            v: Vec3::new(0.5, 0.0, -0.5),
        };
        let ned = Plant::paper_ned();
        let (y, _, _) =
            ned.step_actuated(0.3, &x0, &z, &u, 0.0, &z, 0.001, &ned.external_accel(0.3));
        assert!((y.p - ned.step(0.3, &x0, &u, 0.001).p).norm() < 1e-15);
    }

    #[test]
    fn the_force_from_one_sincos_matches_the_direct_harmonics() {
        let direct = |t: f64| {
            Vec3::new(
                (4.0 * t).sin() + (2.0 * t).cos() - t.sin(),
                (4.0 * t).cos() + (2.0 * t).sin() - t.cos(),
                (3.0 * t).sin() * (2.0 * t).cos() - t.cos(),
            )
        };
        let mut worst = 0.0f64;
        for k in 0..200_000 {
            let t = k as f64 * 0.000_731 - 3.0;
            // A few ulp of an O(1) force, plus what rounding the direct form's argument
            // `3t` costs it (half an ulp of 3t); a wrong identity would be off by O(1).
            let bound = 4.0 * f64::EPSILON * (4.0 + 3.0 * t.abs());
            let err = (paper_force(t) - direct(t)).amax();
            assert!(err < bound, "t = {t}: {err:e}");
            worst = worst.max(err / bound);
        }
        assert!(worst > 0.0, "the identities are not the direct form");
    }

    #[test]
    fn a_force_track_is_the_force_at_the_stage_times() {
        for plant in [
            Plant::paper(),
            Plant {
                force_t0: 1234.5,
                mass: 2.5,
                ..Plant::paper_ned()
            },
        ] {
            let dt = 0.001;
            let mut track = plant.force_track(0.0, dt);
            assert_eq!(track.accel(), plant.external_accel(0.0));
            let mut worst = 0.0f64;
            for n in 0..30_000u64 {
                let t = n as f64 * dt;
                let t_end = (n + 1) as f64 * dt;
                let f = plant.advance_forces(&mut track, t_end);
                // Start and end are the direct evaluations, bit for bit.
                assert_eq!(f.start, plant.external_accel(t), "step {n}");
                assert_eq!(f.end, plant.external_accel(t_end), "step {n}");
                assert_eq!(track.accel(), f.end);
                // The rotated midpoint: a few ulp of the phase (which grows with t + t0).
                let err = (f.mid - plant.external_accel(t + 0.5 * dt)).amax();
                let bound = 8.0 * f64::EPSILON * (4.0 + 3.0 * (t + plant.force_t0).abs());
                assert!(err < bound, "step {n}: {err:e}");
                worst = worst.max(err);
            }
            assert!(worst > 0.0, "the midpoint is rotated, not evaluated");
        }
        let off = Plant {
            external_force: false,
            ..Plant::paper()
        };
        let mut track = off.force_track(3.0, 0.001);
        let f = off.advance_forces(&mut track, 3.001);
        assert_eq!(
            (f.start, f.mid, f.end),
            (Vec3::zeros(), Vec3::zeros(), Vec3::zeros())
        );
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
