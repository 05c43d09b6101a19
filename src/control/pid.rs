//! The PX4 multicopter position-control cascade on the acceleration interface (spec
//! "Baselines: pid"): what a user would fly instead of fxtrack's law.
//!
//! `v_sp = v_d + Kp_pos (p_d - p)`, `a = a_d + Kp_vel (v_sp - v) + I + Kd_vel d/dt(v_sp - v)`
//! with `I = int Ki_vel (v_sp - v) dt`. The integrator is kept in acceleration units (as PX4
//! does), so retuning `Ki_vel` in flight does not make the output jump. Anti-windup by
//! conditional integration: when an output limit cut the command on an axis, that axis's
//! integration of this step is undone if it pushed further into the limit. While frozen
//! (not in control) the integrator is held at zero, as PX4 resets integrators when its
//! controller is not flying.

use super::config::PidGains;
use super::types::{Engagement, Reference, StateEstimate, Vec3};

/// PID cascade state.
#[derive(Debug, Clone, Default)]
pub struct Pid {
    integral: Vec3,
    last_increment: Vec3,
    last_error: Option<Vec3>,
    derivative: Vec3,
    last_velocity_error: Vec3,
}

impl Pid {
    /// The kinematic acceleration command before limits.
    pub fn step(
        &mut self,
        x: &StateEstimate,
        r: &Reference,
        dt: f64,
        engagement: Engagement,
        g: &PidGains,
    ) -> Vec3 {
        let v_sp = r.v + g.kp_pos.component_mul(&(r.p - x.p));
        let ev = v_sp - x.v;
        let raw_derivative = match self.last_error {
            Some(prev) => (ev - prev) / dt,
            None => Vec3::zeros(),
        };
        self.derivative = if g.d_cutoff_hz > 0.0 && self.last_error.is_some() {
            let alpha = dt / (dt + 1.0 / (2.0 * std::f64::consts::PI * g.d_cutoff_hz));
            self.derivative + (raw_derivative - self.derivative) * alpha
        } else {
            raw_derivative
        };
        self.last_error = Some(ev);
        self.last_velocity_error = ev;
        if engagement == Engagement::Frozen {
            self.integral = Vec3::zeros();
            self.last_increment = Vec3::zeros();
        } else {
            self.last_increment = g.ki_vel.component_mul(&ev) * dt;
            self.integral =
                (self.integral + self.last_increment).map(|i| i.clamp(-g.int_max, g.int_max));
        }
        r.a + g.kp_vel.component_mul(&ev) + self.integral + g.kd_vel.component_mul(&self.derivative)
    }

    /// Anti-windup once the limited command is known: `excess = unlimited - applied`.
    pub fn limited(&mut self, excess: &Vec3) {
        for i in 0..3 {
            if excess[i] != 0.0 && excess[i].signum() == self.last_velocity_error[i].signum() {
                self.integral[i] -= self.last_increment[i];
            }
        }
    }
}
