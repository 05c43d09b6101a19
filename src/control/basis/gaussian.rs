//! The paper's Gaussian basis (eq. 50): 15 terms `exp(-|e - a_i|^2 / q^2)` with centres on
//! the diagonal of the 6-D cube, `a_i = s_i [1, ..., 1]`, `s = linspace(-span, span, 15)`.
//!
//! Evaluation with two exponentials instead of fifteen: with `S = sum(e)` and the centres
//! equally spaced, `s_i = s_0 + i ds`,
//!
//! ```text
//! |e - s_i 1|^2 = |e|^2 - 2 s_i S + 6 s_i^2
//! sigma_i = exp(-(|e|^2 - 2 s_0 S) / q^2) * rho^i * c_i,   rho = exp(2 ds S / q^2),
//!           c_i = exp(-6 s_i^2 / q^2)  (fixed, computed once)
//! ```
//!
//! The powers of `rho` by repeated multiplication carry at most 14 roundings (a few 1e-15
//! relative). Where the factors could leave the floating-point range (an error of tens of
//! metres, far outside any flight), every term is evaluated directly instead.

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
    /// `exp(-6 s_i^2 / q^2)`.
    fixed: [f64; TERMS],
    /// The centre spacing `ds`.
    spacing: f64,
}

/// Largest magnitude of the recurrence's exponents: `exp` of up to this stays well inside
/// the range of `f64` (about `exp(+-709)`), and so do the products of the factors.
const SAFE_EXPONENT: f64 = 300.0;

impl Gaussian {
    /// Builds the basis (spec: `q = 5`, `span = 5`).
    pub fn new(width: f64, span: f64) -> Self {
        let centres: [f64; TERMS] =
            std::array::from_fn(|i| -span + 2.0 * span * i as f64 / (TERMS - 1) as f64);
        let inv_q2 = 1.0 / (width * width);
        Self {
            centres,
            inv_q2,
            fixed: centres.map(|s| (-6.0 * s * s * inv_q2).exp()),
            spacing: 2.0 * span / (TERMS - 1) as f64,
        }
    }

    /// The terms by the recurrence of the module docs, or `None` where its factors could
    /// leave the range of `f64`.
    fn terms_by_recurrence(&self, e: &Vec6) -> Option<[f64; TERMS]> {
        let sum = e.sum();
        let lead = -(e.norm_squared() - 2.0 * self.centres[0] * sum) * self.inv_q2;
        let step = 2.0 * self.spacing * sum * self.inv_q2;
        let reach = (TERMS - 1) as f64 * step.abs();
        if !(lead.abs() <= SAFE_EXPONENT && reach <= SAFE_EXPONENT) {
            return None;
        }
        let rho = step.exp();
        let mut power = lead.exp();
        let mut out = [0.0; TERMS];
        for (o, c) in out.iter_mut().zip(&self.fixed) {
            *o = power * c;
            power *= rho;
        }
        Some(out)
    }
}

impl Basis<TERMS> for Gaussian {
    fn eval(&self, e: &Vec6) -> (SVector<f64, TERMS>, SMatrix<f64, TERMS, 6>) {
        // Built element by element (no zeroed matrix filled afterwards): sigma_i, then
        // d sigma_i / d e_j = -2 sigma_i (e_j - s_i) / q^2.
        let sigma = match self.terms_by_recurrence(e) {
            Some(t) => SVector::<f64, TERMS>::from(t),
            None => SVector::from_fn(|i, _| {
                (-e.add_scalar(-self.centres[i]).norm_squared() * self.inv_q2).exp()
            }),
        };
        let grad = SMatrix::<f64, TERMS, 6>::from_fn(|i, j| {
            (-2.0 * self.inv_q2 * sigma[i]) * (e[j] - self.centres[i])
        });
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
    fn the_recurrence_matches_the_direct_terms() {
        let b = Gaussian::new(5.0, 5.0);
        let direct = |e: &Vec6| -> [f64; TERMS] {
            std::array::from_fn(|i| (-e.add_scalar(-b.centres[i]).norm_squared() * b.inv_q2).exp())
        };
        let mut worst: f64 = 0.0;
        for k in 0..2000 {
            let t = k as f64 * 0.37;
            let scale = [0.01, 0.3, 2.0, 8.0, 20.0][k % 5];
            let e = Vec6::new(
                t.sin(),
                (1.3 * t).cos(),
                (0.7 * t).sin() - 0.2,
                (2.1 * t).cos(),
                (0.4 * t).sin(),
                (1.7 * t).cos() + 0.1,
            ) * scale;
            let fast = b.terms_by_recurrence(&e).expect("in range");
            for (f, d) in fast.iter().zip(direct(&e)) {
                // Relative to the term, and to 1 for the terms that have underflowed to
                // nothing in either form.
                worst = worst.max((f - d).abs() / d.max(1e-280));
            }
        }
        assert!(worst < 1e-12, "largest relative difference {worst:e}");
    }

    #[test]
    fn far_errors_fall_back_to_the_direct_terms() {
        let b = Gaussian::new(5.0, 5.0);
        for e in [
            Vec6::repeat(1e3),
            Vec6::repeat(-80.0),
            Vec6::new(1e6, -1e6, 0.0, 0.0, 0.0, 0.0),
        ] {
            assert!(b.terms_by_recurrence(&e).is_none(), "{e}");
            let (s, g) = b.eval(&e);
            assert!(s.iter().chain(g.iter()).all(|x| x.is_finite()), "{e}");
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
