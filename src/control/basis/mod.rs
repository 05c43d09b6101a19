//! Critic basis functions `sigma(e)` and their gradients (spec "Bases").

mod gaussian;
mod quadratic;

pub use gaussian::Gaussian;
pub use quadratic::Quadratic;

use nalgebra::{SMatrix, SVector};

use super::types::Vec6;

/// A set of `P` basis functions over the 6-D error.
pub trait Basis<const P: usize>: Clone + std::fmt::Debug {
    /// Evaluates `sigma(e)` (P) and its Jacobian `grad_sigma(e)` (P x 6).
    fn eval(&self, e: &Vec6) -> (SVector<f64, P>, SMatrix<f64, P, 6>);
}
