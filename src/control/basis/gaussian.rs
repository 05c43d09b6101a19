//! The paper's Gaussian basis (eq. 50): 15 terms `exp(-|e - a_i|^2 / q^2)` with centres on
//! the diagonal of the 6-D cube, `a_i = s_i [1, ..., 1]`, `s = linspace(-span, span, 15)`.

use nalgebra::{SMatrix, SVector};

use super::Basis;
use crate::control::types::Vec6;

/// Number of Gaussian terms.
pub const TERMS: usize = 15;

/// Gaussian basis with width `q` and centres spanning `[-span, span]`.
#[derive(Debug, Clone)]
pub struct Gaussian {
    centres: [f64; TERMS],
    inv_q2: f64,
}

impl Gaussian {
    /// Builds the basis (spec: `q = 5`, `span = 5`).
    pub fn new(width: f64, span: f64) -> Self {
        let centres = std::array::from_fn(|i| -span + 2.0 * span * i as f64 / (TERMS - 1) as f64);
        Self {
            centres,
            inv_q2: 1.0 / (width * width),
        }
    }
}

impl Basis<TERMS> for Gaussian {
    fn eval(&self, e: &Vec6) -> (SVector<f64, TERMS>, SMatrix<f64, TERMS, 6>) {
        let mut sigma = SVector::<f64, TERMS>::zeros();
        let mut grad = SMatrix::<f64, TERMS, 6>::zeros();
        for (i, &s) in self.centres.iter().enumerate() {
            let d = e.add_scalar(-s);
            let value = (-d.norm_squared() * self.inv_q2).exp();
            sigma[i] = value;
            let scale = -2.0 * self.inv_q2 * value;
            for j in 0..6 {
                grad[(i, j)] = scale * d[j];
            }
        }
        (sigma, grad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gradient_matches_finite_differences() {
        let b = Gaussian::new(5.0, 5.0);
        let e = Vec6::new(0.3, -1.2, 2.0, 0.1, -0.5, 0.7);
        let (_, grad) = b.eval(&e);
        for j in 0..6 {
            let mut ep = e;
            let mut em = e;
            ep[j] += 1e-6;
            em[j] -= 1e-6;
            let fd = (b.eval(&ep).0 - b.eval(&em).0) / 2e-6;
            for i in 0..TERMS {
                assert!((fd[i] - grad[(i, j)]).abs() < 1e-8);
            }
        }
    }

    #[test]
    fn centres_span_the_cube_diagonal() {
        let b = Gaussian::new(5.0, 5.0);
        assert_eq!(b.centres[0], -5.0);
        assert_eq!(b.centres[7], 0.0);
        assert_eq!(b.centres[14], 5.0);
        // At a centre the term is exactly 1.
        let (s, _) = b.eval(&Vec6::zeros());
        assert_eq!(s[7], 1.0);
    }
}
