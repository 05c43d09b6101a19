//! Critic basis functions `sigma(e)` and their gradients (spec "Bases"). The per-axis
//! [`QuadraticAxis`] is evaluated axis by axis by its own learner, not through [`Basis`].

mod gaussian;
mod quadratic;
pub mod quadratic_axis;

pub use gaussian::Gaussian;
pub use quadratic::Quadratic;
pub use quadratic_axis::QuadraticAxis;

use nalgebra::{SMatrix, SVector};

use super::types::Vec6;

/// A set of `P` basis functions over the 6-D error.
pub trait Basis<const P: usize>: Clone + std::fmt::Debug {
    /// Evaluates `sigma(e)` (P) and its Jacobian `grad_sigma(e)` (P x 6).
    fn eval(&self, e: &Vec6) -> (SVector<f64, P>, SMatrix<f64, P, 6>);
}
