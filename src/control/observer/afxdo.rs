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
//!
//! Cost: the powers of `|e~|` are the step's expensive part (a `powf` is most of a channel's
//! work), so each channel computes `|e~|^chi` once per step and reuses it, exactly, as the
//! next step's `|e~_(k-1)|^chi`; inside the boundary layer `|h~|^beta` is that power times
//! the fixed `(r / eps_dt)^beta`, and `|e~|^(1 - 2 beta)` is `|e~| / (|e~|^beta)^2` (the same
//! values within a few units in the last place).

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
    /// `|e~|^chi` of each channel, with the `chi` it was computed with: the next step's
    /// correction term, computed once.
    tilde_pow: [(f64, f64); 6],
    /// `(r / eps_dt)^beta` and the `(r, eps_dt, beta)` it was computed for (a cache).
    layer_factor: ([u64; 3], f64),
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
            tilde_pow: [(0.0, 0.0); 6],
            layer_factor: ([0; 3], 1.0),
        }
    }

    /// `(r / eps)^beta`, computed once per change of `r`, `eps` or `beta`.
    fn layer_factor(&mut self, r: f64, eps: f64, beta: f64) -> f64 {
        let key = [r.to_bits(), eps.to_bits(), beta.to_bits()];
        if self.layer_factor.0 != key {
            self.layer_factor = (key, (r / eps).powf(beta));
        }
        self.layer_factor.1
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
            self.tilde_pow = [(0.0, 0.0); 6];
            return self.output();
        }
        let lambda_cap = g.lambda_max.unwrap_or(f64::INFINITY);
        let eps = boundary_layer(g.eps, dt);
        let gain_exp = 1.0 - 2.0 * g.beta;
        let factor = if eps > 0.0 {
            self.layer_factor(g.r, eps, g.beta)
        } else {
            1.0
        };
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
            // `|e~_(k-1)|^chi`: as the previous step computed it, unless the exponent has
            // changed since (a live gain change).
            let prev_chi = self.exponent(prev_abs, g);
            let (cached, cached_chi) = self.tilde_pow[i];
            let prev_pow = if cached_chi.to_bits() == prev_chi.to_bits() {
                cached
            } else {
                pow_abs(prev_abs, prev_chi)
            };
            let mut correction = dt * g.k1 * prev_pow * smooth_sign(prev, 0.0);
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
            let et_pow = pow_abs(abs_et, chi_e);
            self.tilde_pow[i] = (et_pow, chi_e);
            // Inside the boundary layer |h~| = (r / eps) |e~|, so |h~|^beta is e~'s power
            // times the fixed factor; outside it |h~| = r.
            let h_pow = if eps > 0.0 && abs_h < g.r && chi_e == g.beta {
                factor * et_pow
            } else {
                pow_abs(abs_h, chi_e)
            };
            let delta_dot = g.k2 * h_pow * sign + self.lambda2[i] * sign;
            self.delta_hat[i] += dt * delta_dot;
            // The gain laws only grow (every term is >= 0, and `min` drops a NaN), so a gain
            // at or above its bound ends the step at the bound: skip the powf that `min`
            // would discard (bit-identical; most steps of a flight once the bound is reached).
            self.lambda1[i] = if self.lambda1[i] < lambda_cap {
                // |e~|^(1 - 2 beta) = |e~| / (|e~|^beta)^2 while chi = beta.
                let et_gain = if chi_e == g.beta && et_pow > 0.0 {
                    abs_et / (et_pow * et_pow)
                } else {
                    pow_abs(abs_et, gain_exp)
                };
                let l1_dot = g.l1 * et_gain + g.mu1;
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

    /// Eq. 10-11 as written, every power by `powf` (the reference the cached powers of
    /// [`Afxdo::update`] must reproduce).
    fn reference_step(o: &mut Afxdo, e: &Vec6, dt: f64, g: &ObserverGains) {
        let eps = boundary_layer(g.eps, dt);
        let p = |x: f64, c: f64| if x == 0.0 { 0.0 } else { x.powf(c) };
        for i in 0..6 {
            let prev = o.e_tilde[i];
            let mut corr =
                dt * g.k1 * p(prev.abs(), o.exponent(prev.abs(), g)) * smooth_sign(prev, 0.0);
            if corr.abs() > 2.0 * prev.abs() {
                corr = prev;
            }
            let h_prev = g.r * smooth_sign(prev, eps);
            o.e_hat[i] += corr + dt * (o.known[i] + o.delta_hat[i] + o.lambda1[i] * h_prev);
            let et = e[i] - o.e_hat[i];
            let sign = smooth_sign(et, eps);
            let h = (g.r * sign).abs();
            let chi = o.exponent(et.abs(), g);
            o.delta_hat[i] += dt * (g.k2 * p(h, chi) * sign + o.lambda2[i] * sign);
            let cap = g.lambda_max.unwrap_or(f64::INFINITY);
            let ge = 1.0 - 2.0 * g.beta;
            o.lambda1[i] = (o.lambda1[i] + dt * (g.l1 * p(et.abs(), ge) + g.mu1)).min(cap);
            o.lambda2[i] = (o.lambda2[i] + dt * (g.l2 * p(h, ge) + g.mu2)).min(cap);
            o.e_tilde[i] = et;
        }
    }

    #[test]
    fn cached_powers_reproduce_the_law_as_written() {
        // Paper gains (exact sign, unbounded gains) and flight gains (boundary layer, bounds),
        // the exponent changed live halfway: every output within 1e-12 relative of the
        // reference over 200 steps.
        let paper = ControllerConfig::paper().observer;
        let flight = crate::params::Settings::flight().controller.observer;
        for (name, gains) in [("paper", paper), ("flight", flight)] {
            let mut fast = Afxdo::new(false, &gains);
            let mut slow = Afxdo::new(false, &gains);
            let mut g = gains;
            for k in 0..200 {
                if k == 100 {
                    g.beta = 0.3;
                }
                let t = k as f64 * 0.02;
                let e = Vec6::from_fn(|i, _| 0.02 * (t * (1.0 + i as f64)).sin());
                if k == 0 {
                    fast.update(&e, 0.02, Engagement::Engaged, &g);
                    slow.update(&e, 0.02, Engagement::Engaged, &g);
                    continue;
                }
                let out = fast.update(&e, 0.02, Engagement::Engaged, &g);
                reference_step(&mut slow, &e, 0.02, &g);
                let want = slow.output();
                for (a, b) in [
                    (out.delta_hat, want.delta_hat),
                    (out.lambda1, want.lambda1),
                    (out.lambda2, want.lambda2),
                ] {
                    for (x, y) in a.iter().zip(b.iter()) {
                        let tol = 1e-12 * x.abs().max(y.abs()).max(1e-9);
                        assert!((x - y).abs() <= tol, "{name} step {k}: {x} vs {y}");
                    }
                }
                // Keep the two on the same trajectory (the reference's rounding is the truth).
                fast.e_hat = slow.e_hat;
                fast.e_tilde = slow.e_tilde;
                fast.delta_hat = slow.delta_hat;
                fast.lambda1 = slow.lambda1;
                fast.lambda2 = slow.lambda2;
            }
        }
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
