//! The per-axis quadratic basis: for each axis `a` the three monomials
//! `phi_a = [e_pa^2, e_pa e_va, e_va^2]`, nine in all, ordered axis by axis
//! (`x: pp, pv, vv, y: .., z: ..`).
//!
//! With diagonal `Q` and `R` and the same double integrator on every axis, the nominal error
//! system is three decoupled 2-state systems, so the ideal value is
//! `V* = sum_a [e_pa e_va] P_a [e_pa e_va]'` with `P_a` the axis's 2x2 Riccati solution:
//! `w_a = [P_a11, 2 P_a12, P_a22]`. The 21-term [`Quadratic`](super::Quadratic) basis
//! represents the same function with every cross-axis weight at zero.

use nalgebra::SVector;

use crate::control::types::{Mat6, Vec6};

/// Number of axes.
pub const AXES: usize = 3;
/// Terms per axis.
pub const TERMS_PER_AXIS: usize = 3;
/// Number of terms in all.
pub const TERMS: usize = AXES * TERMS_PER_AXIS;

/// The weights of one axis.
pub type AxisWeights = SVector<f64, TERMS_PER_AXIS>;

/// Per-axis quadratic basis (stateless).
#[derive(Debug, Clone, Copy, Default)]
pub struct QuadraticAxis;

impl QuadraticAxis {
    /// The per-axis weights that represent the axis blocks of `V = e'Pe` exactly (the
    /// cross-axis entries of `P` are dropped; they are zero for the decoupled system).
    pub fn weights_of(p: &Mat6) -> [AxisWeights; AXES] {
        std::array::from_fn(|a| {
            AxisWeights::new(p[(a, a)], p[(a, a + 3)] + p[(a + 3, a)], p[(a + 3, a + 3)])
        })
    }

    /// `phi_a(e)` of axis `a`.
    #[inline]
    pub fn sigma(e: &Vec6, a: usize) -> AxisWeights {
        let (p, v) = (e[a], e[a + 3]);
        AxisWeights::new(p * p, p * v, v * v)
    }

    /// `(dV_a/de_pa, dV_a/de_va)` of `V_a = w' phi_a`.
    #[inline]
    pub fn gradient(w: &AxisWeights, e: &Vec6, a: usize) -> (f64, f64) {
        let (p, v) = (e[a], e[a + 3]);
        (2.0 * w[0] * p + w[1] * v, w[1] * p + 2.0 * w[2] * v)
    }

    /// The regressor `Phi_a = grad phi_a(e) [e_pa'; e_va']` for the model derivative
    /// `(dp, dv)` of the axis.
    #[inline]
    pub fn regressor(e: &Vec6, a: usize, dp: f64, dv: f64) -> AxisWeights {
        let (p, v) = (e[a], e[a + 3]);
        AxisWeights::new(2.0 * p * dp, v * dp + p * dv, 2.0 * v * dv)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::basis::{Basis, Quadratic};

    #[test]
    fn agrees_with_the_21_term_basis_on_block_diagonal_forms() {
        // A P with the per-axis structure of the decoupled system (no cross-axis entries).
        let mut p = Mat6::zeros();
        for a in 0..3 {
            let s = 1.0 + a as f64;
            p[(a, a)] = 1.3 * s;
            p[(a, a + 3)] = 0.4 * s;
            p[(a + 3, a)] = 0.4 * s;
            p[(a + 3, a + 3)] = 0.7 * s;
        }
        let e = Vec6::new(0.3, -1.2, 2.0, 0.1, -0.5, 0.7);
        let w = QuadraticAxis::weights_of(&p);
        let w21 = Quadratic::weights_of(&p);
        let (sigma21, grad21) = Quadratic.eval(&e);
        let v: f64 = (0..3).map(|a| w[a].dot(&QuadraticAxis::sigma(&e, a))).sum();
        assert!((v - w21.dot(&sigma21)).abs() < 1e-12);
        let g21 = grad21.tr_mul(&w21);
        for a in 0..3 {
            let (gp, gv) = QuadraticAxis::gradient(&w[a], &e, a);
            assert!((gp - g21[a]).abs() < 1e-12 && (gv - g21[a + 3]).abs() < 1e-12);
        }
        // Phi_a' w_a = dV_a/dt along (dp, dv).
        let (dp, dv) = (0.8, -0.3);
        let phi = QuadraticAxis::regressor(&e, 1, dp, dv);
        let (gp, gv) = QuadraticAxis::gradient(&w[1], &e, 1);
        assert!((phi.dot(&w[1]) - (gp * dp + gv * dv)).abs() < 1e-12);
    }
}
