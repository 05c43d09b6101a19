//! Algebraic Riccati and Lyapunov equations of the nominal error system (for the critic's
//! warm start and the reference costs of the spec).
//!
//! Runs at construction time only: it allocates and may take microseconds.

use nalgebra::{DMatrix, DVector};

use super::types::{Mat6, Vec3, Vec6};

/// The input matrix `g = [0; I3]` of the error system.
pub fn input_matrix() -> nalgebra::SMatrix<f64, 6, 3> {
    let mut g = nalgebra::SMatrix::<f64, 6, 3>::zeros();
    for i in 0..3 {
        g[(i + 3, i)] = 1.0;
    }
    g
}

/// The nominal error dynamics `e' = A e + g v_q` after compensation.
///
/// `pd = true` gives `A = [[0, I], [-K_p, -K_v]]`; `pd = false` gives the printed model of
/// eq. 27, `A = -K` with `K = diag(K_p, K_v)`.
pub fn error_dynamics(kp: &Vec3, kv: &Vec3, pd: bool) -> Mat6 {
    let mut a = Mat6::zeros();
    for i in 0..3 {
        if pd {
            a[(i, i + 3)] = 1.0;
            a[(i + 3, i)] = -kp[i];
        } else {
            a[(i, i)] = -kp[i];
        }
        a[(i + 3, i + 3)] = -kv[i];
    }
    a
}

/// Why an equation could not be solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum RiccatiError {
    /// The linear system of a Lyapunov step was singular (A not Hurwitz).
    #[error("Lyapunov equation is singular: the error dynamics are not stable")]
    Singular,
    /// Newton-Kleinman did not converge.
    #[error("Riccati iteration did not converge")]
    NoConvergence,
}

/// Solves the Lyapunov equation `A'P + PA + Q = 0` for `P` (A Hurwitz).
pub fn lyapunov(a: &Mat6, q: &Mat6) -> Result<Mat6, RiccatiError> {
    // Vectorised (column-major): (I kron A' + A' kron I) vec(P) = -vec(Q).
    let n = 6;
    let at = a.transpose();
    let mut big = DMatrix::<f64>::zeros(n * n, n * n);
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                // (I kron A')[(j*n+i), (j*n+k)] = A'[(i,k)]
                big[(j * n + i, j * n + k)] += at[(i, k)];
                // (A' kron I)[(j*n+i), (k*n+i)] = A'[(j,k)]
                big[(j * n + i, k * n + i)] += at[(j, k)];
            }
        }
    }
    let rhs = DVector::from_iterator(n * n, q.iter().map(|v| -v));
    let sol = big.lu().solve(&rhs).ok_or(RiccatiError::Singular)?;
    let p = Mat6::from_iterator(sol.iter().copied());
    Ok((p + p.transpose()) * 0.5)
}

/// Solves the continuous algebraic Riccati equation
/// `A'P + PA + Q - P g R^-1 g' P = 0` by Newton-Kleinman iteration from the stabilising
/// zero gain (A must be Hurwitz, which holds for positive `K`).
pub fn care(a: &Mat6, q_diag: &Vec6, r_diag: &Vec3) -> Result<Mat6, RiccatiError> {
    let g = input_matrix();
    let q = Mat6::from_diagonal(q_diag);
    let r_inv = nalgebra::SMatrix::<f64, 3, 3>::from_diagonal(&r_diag.map(|r| 1.0 / r));
    let s = g * r_inv * g.transpose();
    let mut p = lyapunov(a, &q)?;
    for _ in 0..100 {
        let k = r_inv * g.transpose() * p; // optimal gain for the current P
        let ak = a - g * k;
        let qk = q + k.transpose() * nalgebra::SMatrix::<f64, 3, 3>::from_diagonal(r_diag) * k;
        let next = lyapunov(&ak, &qk)?;
        let change = (next - p).abs().max();
        p = next;
        if change <= 1e-13 * p.abs().max().max(1.0) {
            let residual = a.transpose() * p + p * a + q - p * s * p;
            if residual.abs().max() < 1e-8 {
                return Ok(p);
            }
        }
    }
    Err(RiccatiError::NoConvergence)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spec_reference_values_per_axis() {
        // spec: per axis A = [[0,1],[-1,-1]], Q = I, R = 1 gives
        // P = [[1.3784, 0.4142], [0.4142, 0.6818]].
        let a = error_dynamics(&Vec3::repeat(1.0), &Vec3::repeat(1.0), true);
        let p = care(&a, &Vec6::repeat(1.0), &Vec3::repeat(1.0)).expect("care");
        for i in 0..3 {
            assert!((p[(i, i)] - 1.3784).abs() < 1e-4, "{}", p[(i, i)]);
            assert!((p[(i, i + 3)] - 0.4142).abs() < 1e-4);
            assert!((p[(i + 3, i + 3)] - 0.6818).abs() < 1e-4);
        }
        // Reference costs: sum e0' P0 e0 = 59.33 (no learning) and e0' P e0 = 51.80.
        let e0 = Vec6::new(-5.0, 3.0, 2.0, 0.0, -std::f64::consts::PI, -2.7);
        let p0 = lyapunov(&a, &Mat6::identity()).expect("lyap");
        assert!(((e0.transpose() * p0 * e0)[0] - 59.33).abs() < 0.01);
        assert!(((e0.transpose() * p * e0)[0] - 51.80).abs() < 0.01);
    }

    #[test]
    fn lyapunov_residual_is_zero() {
        let a = error_dynamics(&Vec3::new(1.0, 2.0, 3.0), &Vec3::new(0.5, 1.5, 2.5), true);
        let q = Mat6::from_diagonal(&Vec6::new(1.0, 2.0, 3.0, 4.0, 5.0, 6.0));
        let p = lyapunov(&a, &q).expect("lyap");
        assert!((a.transpose() * p + p * a + q).abs().max() < 1e-10);
    }
}
