//! The adaptive fixed-time disturbance observer (AFXDO, eq. 10-11) and, with the exponent
//! fixed to `beta`, the finite-time baseline (FIDO, [28]).
//!
//! Per channel, with `e~ = e - e^`, `h~ = r sign(e~)` and `chi = alpha` if `|e~| > 1`,
//! `beta` if `|e~| < 1`, `(alpha + beta) / 2` at 1:
//!
//! ```text
//! e^'      = k1 |e~|^chi sign(e~) + G + Delta^ + lambda1 h~
//! Delta^'  = k2 |h~|^chi sign(h~) + lambda2 sign(h~)
//! lambda1' = l1 |e~|^(1 - 2 beta) + mu1
//! lambda2' = l2 |h~|^(1 - 2 beta) + mu2
//! ```
//!
//! Spec choices: `r = 1`, the exponent of the `Delta^` law switches on `|e~|`, both
//! lambdas start at 0 and are per channel, `Delta^(0) = dhat0` (0 in the paper),
//! `e^(0) = e(0)`. Hardening (off in the paper preset): the discontinuous `sign(e~)` inside
//! `h~` (and so in the `lambda1 h~` and `Delta^` terms) becomes `sat(e~ / eps_dt)` with
//! `eps_dt = eps (dt / 0.02)^2` (see [`boundary_layer`]); the
//! `k1 |e~|^chi sign(e~)` term is continuous already (`chi > 0`) and keeps its exact sign.
//! The lambdas are bounded by `lambda_max`, and nothing adapts while frozen.
//!
//! Note on `r = 1`: then `|h~|^chi = 1` whatever `chi` is, so `Delta^` slews at exactly
//! `k2 + lambda2` per second and the exponent only shapes how fast `e~` converges.

use super::{DisturbanceObserver, ObserverOutput, initial_estimate, smooth_sign};
use crate::control::config::ObserverGains;
use crate::control::types::{Engagement, Vec6};

/// AFXDO / FIDO state.
#[derive(Debug, Clone)]
pub struct Afxdo {
    /// FIDO: the exponent is always `beta`.
    fixed_exponent: bool,
    /// Whether the first measurement has initialised `e^`.
    started: bool,
    e_hat: Vec6,
    e_tilde: Vec6,
    delta_hat: Vec6,
    lambda1: Vec6,
    lambda2: Vec6,
    known: Vec6,
}

/// Reference step of the boundary layer `eps`: the configured width applies at 50 Hz.
pub const EPS_REFERENCE_DT: f64 = 0.02;

/// The boundary-layer width for a step of `dt`: `eps (dt / 0.02)^2`.
///
/// The layer is there to absorb the discrete chattering of `e~`, whose amplitude a
/// sign-driven integrator sets at about `(k2 + lambda2) dt^2`; a fixed width would be too
/// thin at 30 Hz and, worse, a wide linear zone at 250 Hz and above, where it makes the
/// estimate sluggish (measured: 0.23 m/s^2 RMS error at 250 Hz with a fixed 0.003 against
/// 0.04 with the exact sign). Scaling with `dt^2` keeps it matched to the chatter.
pub fn boundary_layer(eps: f64, dt: f64) -> f64 {
    let r = dt / EPS_REFERENCE_DT;
    eps * r * r
}

/// The switching exponent `chi(s)`.
#[inline]
pub(crate) fn chi(abs_s: f64, alpha: f64, beta: f64) -> f64 {
    if abs_s > 1.0 {
        alpha
    } else if abs_s < 1.0 {
        beta
    } else {
        0.5 * (alpha + beta)
    }
}

/// `|s|^p`, with the common integer exponents computed exactly and cheaply.
#[inline]
fn pow_abs(abs_s: f64, p: f64) -> f64 {
    if p == 2.0 {
        abs_s * abs_s
    } else if p == 1.0 || abs_s == 1.0 {
        abs_s
    } else if abs_s == 0.0 {
        0.0
    } else {
        abs_s.powf(p)
    }
}

impl Afxdo {
    /// A fresh observer; `fixed_exponent` selects FIDO.
    pub fn new(fixed_exponent: bool, gains: &ObserverGains) -> Self {
        Self {
            fixed_exponent,
            started: false,
            e_hat: Vec6::zeros(),
            e_tilde: Vec6::zeros(),
            delta_hat: initial_estimate(gains),
            lambda1: Vec6::zeros(),
            lambda2: Vec6::zeros(),
            known: Vec6::zeros(),
        }
    }

    fn exponent(&self, abs_s: f64, gains: &ObserverGains) -> f64 {
        if self.fixed_exponent {
            gains.beta
        } else {
            chi(abs_s, gains.alpha, gains.beta)
        }
    }

    fn output(&self) -> ObserverOutput {
        ObserverOutput {
            delta_hat: self.delta_hat,
            lambda1: self.lambda1,
            lambda2: self.lambda2,
        }
    }
}

impl DisturbanceObserver for Afxdo {
    fn update(
        &mut self,
        e: &Vec6,
        dt: f64,
        engagement: Engagement,
        g: &ObserverGains,
    ) -> ObserverOutput {
        if !self.started || engagement == Engagement::Frozen {
            // Re-anchor on the measurement; hold Delta^ and the gains.
            self.started = true;
            self.e_hat = *e;
            self.e_tilde = Vec6::zeros();
            return self.output();
        }
        let lambda_cap = g.lambda_max.unwrap_or(f64::INFINITY);
        let eps = boundary_layer(g.eps, dt);
        let gain_exp = 1.0 - 2.0 * g.beta;
        for i in 0..6 {
            // Propagate e^ over [t_{k-1}, t_k] with the derivative at t_{k-1}.
            let prev = self.e_tilde[i];
            let prev_abs = prev.abs();
            let prev_sign = smooth_sign(prev, eps);
            let prev_h = g.r * prev_sign;
            // Numerical guard: an explicit step of `k1 |e~|^chi` that would overshoot e~ by
            // more than its own size diverges (dt k1 |e~|^(alpha-1) > 2 for a large error)
            // or chatters (|e~|^(beta-1) near zero); such a step lands exactly on e~ = 0
            // instead, as the continuous law would within dt. Smaller steps are untouched,
            // so the law is unchanged in the continuous-time limit.
            let mut correction =
                dt * g.k1 * pow_abs(prev_abs, self.exponent(prev_abs, g)) * smooth_sign(prev, 0.0);
            if correction.abs() > 2.0 * prev_abs {
                correction = prev;
            }
            self.e_hat[i] +=
                correction + dt * (self.known[i] + self.delta_hat[i] + self.lambda1[i] * prev_h);

            // Correct Delta^ and the gains with the newest error.
            let et = e[i] - self.e_hat[i];
            let abs_et = et.abs();
            let sign = smooth_sign(et, eps);
            let h = g.r * sign;
            let abs_h = h.abs();
            let chi_e = self.exponent(abs_et, g);
            let delta_dot = g.k2 * pow_abs(abs_h, chi_e) * sign + self.lambda2[i] * sign;
            self.delta_hat[i] += dt * delta_dot;
            // The gain laws only grow (every term is >= 0, and `min` drops a NaN), so a gain
            // at or above its bound ends the step at the bound: skip the powf that `min`
            // would discard (bit-identical; most steps of a flight once the bound is reached).
            self.lambda1[i] = if self.lambda1[i] < lambda_cap {
                let l1_dot = g.l1 * pow_abs(abs_et, gain_exp) + g.mu1;
                (self.lambda1[i] + dt * l1_dot).min(lambda_cap)
            } else {
                lambda_cap
            };
            self.lambda2[i] = if self.lambda2[i] < lambda_cap {
                let l2_dot = g.l2 * pow_abs(abs_h, gain_exp) + g.mu2;
                (self.lambda2[i] + dt * l2_dot).min(lambda_cap)
            } else {
                lambda_cap
            };
            self.e_tilde[i] = et;
        }
        self.output()
    }

    fn set_known_dynamics(&mut self, g: &Vec6) {
        self.known = *g;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::config::ControllerConfig;

    #[test]
    fn chi_switches_at_one() {
        assert_eq!(chi(1.5, 2.0, 0.4), 2.0);
        assert_eq!(chi(0.5, 2.0, 0.4), 0.4);
        assert_eq!(chi(1.0, 2.0, 0.4), 1.2);
        assert_eq!(chi(1.0 + 1e-12, 2.0, 0.4), 2.0);
        assert_eq!(chi(1.0 - 1e-12, 2.0, 0.4), 0.4);
    }

    #[test]
    fn frozen_holds_estimate_and_gains() {
        let gains = ControllerConfig::paper().observer;
        let mut o = Afxdo::new(false, &gains);
        let e = Vec6::repeat(0.1);
        o.update(&e, 0.01, Engagement::Engaged, &gains);
        for _ in 0..10 {
            o.update(&(e * 2.0), 0.01, Engagement::Engaged, &gains);
        }
        let before = o.output();
        let after = o.update(&(e * 5.0), 0.01, Engagement::Frozen, &gains);
        assert_eq!(before, after);
    }

    #[test]
    fn lambda_bound_holds() {
        let mut gains = ControllerConfig::paper().observer;
        gains.lambda_max = Some(0.05);
        gains.mu1 = 1.0;
        gains.mu2 = 1.0;
        let mut o = Afxdo::new(false, &gains);
        for k in 0..1000 {
            let out = o.update(
                &Vec6::repeat((k as f64 * 0.1).sin()),
                0.01,
                Engagement::Engaged,
                &gains,
            );
            assert!(out.lambda1.max() <= 0.05 && out.lambda2.max() <= 0.05);
        }
    }
}
