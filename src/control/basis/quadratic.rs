//! The quadratic basis: the 21 monomials `e_j e_k` (`j <= k`), ordered row by row
//! (`e0e0, e0e1, .., e0e5, e1e1, .., e5e5`). For the linear `pd` error system the ideal
//! critic is `V* = e'Pe`, i.e. `W_jj = P_jj` and `W_jk = 2 P_jk`.

use nalgebra::{SMatrix, SVector};

use super::Basis;
use crate::control::types::{Mat6, Vec6};

/// Number of quadratic terms.
pub const TERMS: usize = 21;

/// The index pairs `(j, k)` of each term.
const PAIRS: [(usize, usize); TERMS] = {
    let mut pairs = [(0, 0); TERMS];
    let mut n = 0;
    let mut j = 0;
    while j < 6 {
        let mut k = j;
        while k < 6 {
            pairs[n] = (j, k);
            n += 1;
            k += 1;
        }
        j += 1;
    }
    pairs
};

/// Quadratic basis.
#[derive(Debug, Clone, Default)]
pub struct Quadratic;

impl Quadratic {
    /// The weights that represent `V = e'Pe` exactly.
    pub fn weights_of(p: &Mat6) -> SVector<f64, TERMS> {
        SVector::from_fn(|n, _| {
            let (j, k) = PAIRS[n];
            if j == k {
                p[(j, j)]
            } else {
                p[(j, k)] + p[(k, j)]
            }
        })
    }

    /// The symmetric `P` that a weight vector represents.
    pub fn matrix_of(w: &[f64]) -> Mat6 {
        let mut p = Mat6::zeros();
        for (n, &(j, k)) in PAIRS.iter().enumerate() {
            let v = w.get(n).copied().unwrap_or(0.0);
            if j == k {
                p[(j, j)] = v;
            } else {
                p[(j, k)] = v / 2.0;
                p[(k, j)] = v / 2.0;
            }
        }
        p
    }
}

impl Basis<TERMS> for Quadratic {
    fn eval(&self, e: &Vec6) -> (SVector<f64, TERMS>, SMatrix<f64, TERMS, 6>) {
        let mut sigma = SVector::<f64, TERMS>::zeros();
        let mut grad = SMatrix::<f64, TERMS, 6>::zeros();
        for (n, &(j, k)) in PAIRS.iter().enumerate() {
            sigma[n] = e[j] * e[k];
            grad[(n, j)] += e[k];
            grad[(n, k)] += e[j];
        }
        (sigma, grad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn represents_quadratic_forms() {
        let p = Mat6::from_fn(|i, j| 1.0 / (1.0 + i as f64 + j as f64));
        let w = Quadratic::weights_of(&p);
        let e = Vec6::new(0.3, -1.2, 2.0, 0.1, -0.5, 0.7);
        let (sigma, grad) = Quadratic.eval(&e);
        let v = (e.transpose() * p * e)[0];
        assert!((w.dot(&sigma) - v).abs() < 1e-12);
        // grad V = 2 P e
        let gv = grad.transpose() * w;
        assert!((gv - 2.0 * p * e).norm() < 1e-12);
        assert!((Quadratic::matrix_of(w.as_slice()) - p).norm() < 1e-12);
    }
}
