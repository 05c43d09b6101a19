//! The paper's critic weight law (eq. 29-30): filtered regressors `M`, `N` and
//! `W' = -Y (M W + N)` with a variable (`Y = Y0 exp(-|e|^2/delta^2)`, VLR) or fixed
//! (`Y = Y0`, FRL [50]) learning rate.
//!
//! Discretisation (the law is stiff: `Y lambda_max(M)` can be large):
//! - the filters are integrated exactly for a regressor held over the step:
//!   `M+ = exp(-c dt) M + (1 - exp(-c dt)) / c Phi Phi'` (likewise `N`);
//! - the weights take an implicit (backward) Euler step,
//!   `W+ = (I + dt Y M+)^-1 (W - dt Y N+)`, solved by Cholesky or `L D L'` (`I + dt Y M` is
//!   symmetric positive definite). It is unconditionally stable and has the continuous law's fixed
//!   point `W = -M^-1 N`, so it stays accurate at 30-250 Hz where explicit Euler diverges.

use nalgebra::{SMatrix, SVector};

use super::{LearnError, LearningLaw};
use crate::control::config::{CriticGains, LearnerKind};

/// Weights and filters of the critic.
#[derive(Debug, Clone)]
pub struct FilteredCritic<const P: usize> {
    w: SVector<f64, P>,
    m: SMatrix<f64, P, P>,
    n: SVector<f64, P>,
}

impl<const P: usize> FilteredCritic<P> {
    /// Starts at weights `w0` with `M(0) = 0`, `N(0) = 0`.
    pub fn new(w0: SVector<f64, P>) -> Self {
        Self {
            w: w0,
            m: SMatrix::zeros(),
            n: SVector::zeros(),
        }
    }

    /// Largest absolute entries of `M` and `N`.
    pub fn filter_magnitudes(&self) -> (f64, f64) {
        (self.m.amax(), self.n.amax())
    }
}

/// A proposed critic update (see [`LearningLaw::propose`]): the new weights and `N`, and
/// what `M` needs to advance, so `M` itself is never copied.
#[derive(Debug, Clone, Copy)]
pub struct FilteredUpdate<const P: usize> {
    w: SVector<f64, P>,
    n: SVector<f64, P>,
    phi: SVector<f64, P>,
    decay: f64,
    input: f64,
}

/// Dot product with four accumulators (independent chains the CPU can overlap): lane `l`
/// sums the products `4k + l` in order, then `(l0 + l1) + (l2 + l3)`, then the tail.
#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f64; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ta, tb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        acc[0] += x[0] * y[0];
        acc[1] += x[1] * y[1];
        acc[2] += x[2] * y[2];
        acc[3] += x[3] * y[3];
    }
    let mut sum = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for (x, y) in ta.iter().zip(tb) {
        sum += x * y;
    }
    sum
}

/// Solves `(I + h (decay M + input phi phi')) w = b`; `None` if the matrix is not positive
/// definite (only with non-finite inputs). The matrix is factorised on a stack copy of its
/// lower triangle: [`factor_ldl`] for the per-axis blocks (P = 3), [`factor_cholesky`] for
/// the 15- and 21-term bases (measured, see `factor_ldl`).
fn solve_shifted<const P: usize>(
    m: &SMatrix<f64, P, P>,
    decay: f64,
    input: f64,
    phi: &SVector<f64, P>,
    h: f64,
    b: &SVector<f64, P>,
) -> Option<SVector<f64, P>> {
    // Filled in place: returning the 1.8 kB triangle by value cost a copy per step at P = 15.
    let mut l = [[0.0f64; P]; P];
    shifted_lower(&mut l, m, decay, input, phi, h);
    let ones = [1.0f64; P];
    if P <= 3 {
        // L y = b (unit diagonal), z = D^-1 y, L' w = z.
        let inv_d = factor_ldl(&mut l)?;
        let mut y = forward_substitute(&l, b, &ones);
        for (yi, r) in y.iter_mut().zip(&inv_d) {
            *yi *= r;
        }
        Some(back_substitute(&l, y, &ones))
    } else {
        let inv = factor_cholesky(&mut l)?;
        let y = forward_substitute(&l, b, &inv);
        Some(back_substitute(&l, y, &inv))
    }
}

/// Writes the lower triangle of `I + h (decay M + input phi phi')` into `l` (nothing above
/// the diagonal is written or ever read).
fn shifted_lower<const P: usize>(
    l: &mut [[f64; P]; P],
    m: &SMatrix<f64, P, P>,
    decay: f64,
    input: f64,
    phi: &SVector<f64, P>,
    h: f64,
) {
    // Column-major M: M[(i, j)] = ms[j * P + i], and M is symmetric, so row i of the lower
    // triangle is column i read up to the diagonal: ms[i * P + j] for j <= i.
    let ms = m.as_slice();
    for (i, row) in l.iter_mut().enumerate() {
        let ip = input * phi[i];
        for (j, (lij, mij)) in row[..=i].iter_mut().zip(&ms[i * P..=i * P + i]).enumerate() {
            *lij = h * (decay * mij + ip * phi[j]);
        }
        row[i] += 1.0;
    }
}

/// Cholesky `A = L L'` in place; returns the reciprocals of L's diagonal, by which the
/// substitutions multiply instead of dividing (a division's latency, on the step's critical
/// path, for each of 2P unknowns).
fn factor_cholesky<const P: usize>(l: &mut [[f64; P]; P]) -> Option<[f64; P]> {
    let mut inv_d = [0.0f64; P];
    for j in 0..P {
        let (top, bottom) = l.split_at_mut(j + 1);
        let lj = &mut top[j];
        let d = lj[j] - dot(&lj[..j], &lj[..j]);
        if !(d > 0.0 && d.is_finite()) {
            return None;
        }
        let d = d.sqrt();
        lj[j] = d;
        let inv = 1.0 / d;
        inv_d[j] = inv;
        let lj = &top[j];
        for li in bottom.iter_mut() {
            li[j] = (li[j] - dot(&li[..j], &lj[..j])) * inv;
        }
    }
    Some(inv_d)
}

/// `A = L D L'` in place (unit diagonal stored as 1); returns the reciprocals of `D`.
///
/// The factorisation is a chain over the columns; each link of Cholesky's holds a square root
/// and a division, `L D L'`'s one division. At P = 3 (the per-axis critic, whose three small
/// chains are most of its latency) that made the flight default's step 7 % faster; at P = 15
/// the extra product `L D` per row cost more than the square roots saved (criterion, idle
/// machine: 1.10-1.18 us with Cholesky against 1.27 us), so the larger bases keep Cholesky.
fn factor_ldl<const P: usize>(l: &mut [[f64; P]; P]) -> Option<[f64; P]> {
    // Left-looking: row j of L times D (`ld`) once, then D_j and column j below it.
    let mut d = [0.0f64; P];
    let mut inv_d = [0.0f64; P];
    let mut ld = [0.0f64; P];
    for j in 0..P {
        let (top, bottom) = l.split_at_mut(j + 1);
        let lj = &mut top[j];
        for ((x, lk), dk) in ld[..j].iter_mut().zip(&lj[..j]).zip(&d[..j]) {
            *x = lk * dk;
        }
        let dj = lj[j] - dot(&lj[..j], &ld[..j]);
        if !(dj > 0.0 && dj.is_finite()) {
            return None;
        }
        lj[j] = 1.0;
        d[j] = dj;
        let inv = 1.0 / dj;
        inv_d[j] = inv;
        for li in bottom.iter_mut() {
            li[j] = (li[j] - dot(&li[..j], &ld[..j])) * inv;
        }
    }
    Some(inv_d)
}

/// `L y = b`, with `y_i` scaled by `scale[i]` (the reciprocal of a diagonal entry, or 1 for
/// a unit diagonal).
#[allow(clippy::needless_range_loop)] // y's prefix is read while y[i] is written
fn forward_substitute<const P: usize>(
    l: &[[f64; P]; P],
    b: &SVector<f64, P>,
    scale: &[f64; P],
) -> [f64; P] {
    let mut y = [0.0f64; P];
    for i in 0..P {
        y[i] = (b[i] - dot(&l[i][..i], &y[..i])) * scale[i];
    }
    y
}

/// `L' w = y` by rows of L (once `w_k` is known, row k of L holds its coefficients in every
/// earlier equation: contiguous, unlike the column `L'` needs), `w_k` scaled by `scale[k]`.
fn back_substitute<const P: usize>(
    l: &[[f64; P]; P],
    mut y: [f64; P],
    scale: &[f64; P],
) -> SVector<f64, P> {
    let mut w = SVector::<f64, P>::zeros();
    for k in (0..P).rev() {
        let wk = y[k] * scale[k];
        w[k] = wk;
        for (yi, lki) in y[..k].iter_mut().zip(&l[k][..k]) {
            *yi -= lki * wk;
        }
    }
    w
}

/// The per-step factors of the law, the same for every block of a per-axis critic: the
/// filters' decay `exp(-c dt)` and input weight `(1 - exp(-c dt)) / c`, and `h = dt Y`.
#[derive(Debug, Clone, Copy)]
pub struct StepRates {
    decay: f64,
    input: f64,
    h: f64,
}

impl StepRates {
    /// The factors at error norm squared `e2` over `dt`.
    pub fn new(e2: f64, dt: f64, g: &CriticGains) -> Self {
        let decay = (-g.c * dt).exp();
        let input = (1.0 - decay) / g.c;
        let rate = match g.learner {
            LearnerKind::Vlr => g.y0 * (-e2 / (g.delta * g.delta)).exp(),
            _ => g.y0,
        };
        Self {
            decay,
            input,
            h: dt * rate,
        }
    }
}

impl<const P: usize> FilteredCritic<P> {
    /// [`LearningLaw::propose`] with the step's factors computed once by the caller.
    pub fn propose_at(
        &self,
        phi: &SVector<f64, P>,
        psi: f64,
        r: &StepRates,
        g: &CriticGains,
    ) -> Result<FilteredUpdate<P>, LearnError> {
        let StepRates { decay, input, h } = *r;
        let n = self.n * decay + phi * (psi * input);
        let rhs = self.w - n * h;
        let w = solve_shifted(&self.m, decay, input, phi, h, &rhs).ok_or(LearnError::Singular)?;
        Ok(FilteredUpdate {
            w: w.map(|w| w.clamp(-g.w_max, g.w_max)),
            n,
            phi: *phi,
            decay,
            input,
        })
    }
}

impl<const P: usize> LearningLaw<P> for FilteredCritic<P> {
    type Update = FilteredUpdate<P>;

    fn policy_weights(&self) -> &SVector<f64, P> {
        &self.w
    }

    fn critic_weights(&self) -> &SVector<f64, P> {
        &self.w
    }

    fn updated_weights(update: &Self::Update) -> (&SVector<f64, P>, &SVector<f64, P>) {
        (&update.w, &update.w)
    }

    fn propose(
        &self,
        phi: &SVector<f64, P>,
        psi: f64,
        e2: f64,
        dt: f64,
        g: &CriticGains,
    ) -> Result<Self::Update, LearnError> {
        self.propose_at(phi, psi, &StepRates::new(e2, dt, g), g)
    }

    fn commit(&mut self, u: &Self::Update) {
        // M advances in place (it is the large part of the state). The solve reads only its
        // upper triangle; the full update is kept because it vectorises (a triangle-only
        // update with a mirrored lower half measured 1.6x the instructions at P = 15).
        let m = self.m.as_mut_slice();
        for j in 0..P {
            let pj = u.phi[j] * u.input;
            for i in 0..P {
                let k = j * P + i;
                m[k] = u.decay * m[k] + u.phi[i] * pj;
            }
        }
        self.n = u.n;
        self.w = u.w;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_solves_match_nalgebra() {
        let m = SMatrix::<f64, 5, 5>::from_fn(|i, j| 1.0 / (1.0 + i as f64 + j as f64));
        let phi = SVector::<f64, 5>::new(0.3, -1.0, 0.5, 2.0, -0.1);
        let b = SVector::<f64, 5>::new(1.0, 2.0, 3.0, 4.0, 5.0);
        let (decay, input, h) = (0.98, 0.02, 3.0);
        let mut a = (m * decay + phi * phi.transpose() * input) * h;
        for i in 0..5 {
            a[(i, i)] += 1.0;
        }
        let want = a.cholesky().expect("spd").solve(&b);
        let mut lower = [[0.0; 5]; 5];
        shifted_lower(&mut lower, &m, decay, input, &phi, h);
        let ones = [1.0; 5];
        let (mut lc, mut ll) = (lower, lower);
        let inv = factor_cholesky(&mut lc).expect("spd");
        let cholesky = back_substitute(&lc, forward_substitute(&lc, &b, &inv), &inv);
        let inv_d = factor_ldl(&mut ll).expect("spd");
        let mut y = forward_substitute(&ll, &b, &ones);
        for (yi, r) in y.iter_mut().zip(&inv_d) {
            *yi *= r;
        }
        let ldl = back_substitute(&ll, y, &ones);
        let dispatched = solve_shifted(&m, decay, input, &phi, h, &b).expect("spd");
        for (name, got) in [
            ("cholesky", cholesky),
            ("ldl", ldl),
            ("solve_shifted", dispatched),
        ] {
            assert!((got - want).norm() < 1e-12, "{name}: {got} vs {want}");
        }
    }
}
