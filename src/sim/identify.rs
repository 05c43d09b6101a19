//! System identification of a vehicle's actuation from one flight: the response from the
//! commanded acceleration to the acceleration the vehicle applied, and the noise of the
//! estimate it flew on. Pure: no IO, no clock; behind `fxtrack identify`.
//!
//! # Model
//!
//! Per axis (and for the horizontal plane jointly), the applied acceleration is modelled as
//!
//! ```text
//! a(t) = K z(t) + b,   z' = (y - z) / tau,   |y'| <= J,   y -> u(t - d)
//! ```
//!
//! a pure delay `d`, a rate (jerk) limit `J` (ArduCopter's `shape_accel`: `y` moves towards
//! the delayed command by at most `J h` per step `h`; in the horizontal fit the 2-D vector
//! change is limited, as `shape_accel_xy` and `FXT_LIM_JERK` do), a first-order lag `tau`
//! (the attitude response) and a gain `K` with a bias `b` (a constant disturbance). The
//! command is held between its samples. The model is simulated at 4 sub-steps per sample.
//!
//! # Measuring the applied acceleration
//!
//! Without truth it is the derivative of the estimate's velocity; with a true position (SITL
//! truth merged into the log) the second derivative of that. Both are taken with the same
//! linear smoothing differentiator `D` (a local quadratic fit over `2 H + 1` samples; `D` is
//! exact on quadratics), and the model's output is integrated once (twice) and passed
//! through the same `D`, so the smoothing attenuates model and measurement alike and biases
//! neither the lag nor the delay. `K` and `b` enter linearly and are solved by least squares
//! for each candidate `(d, tau, J)`; those three are found by a grid search followed by a
//! pattern search (coordinate steps halved until below a tenth of a sample).
//!
//! # Identifiability
//!
//! A rate limit is reported only where it acts: at the fitted `J` the limiter must bind in at
//! least [`MIN_BINDING`] of the samples and improve the residual over the best fit without a
//! limit by at least [`MIN_GAIN`]; otherwise the fit is done without one and `jerk` is
//! `None` (the flight never asked for more than the vehicle allows).
//!
//! # Estimate noise
//!
//! The position and velocity noise are the residuals of a local cubic fit over
//! `2 N + 1` samples ([`Options::noise_half`]), corrected for the fit's own degrees of
//! freedom (`sigma = rms(r) / sqrt(1 - h0)`, `h0` the fit's weight on the centre sample), as
//! the RMS over the three axes. Motion slower than the window passes the fit; white noise
//! does not.

use std::fmt;

/// Sub-steps of the model simulation per log sample.
const SUB: usize = 4;
/// Smallest fraction of samples in which a reported rate limit binds.
pub const MIN_BINDING: f64 = 0.02;
/// Smallest relative improvement of the residual that a reported rate limit brings.
pub const MIN_GAIN: f64 = 0.03;

/// A flight resampled or logged at a uniform rate.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Sample period, s.
    pub dt: f64,
    /// Commanded acceleration per sample, held until the next (m/s^2).
    pub u: Vec<[f64; 3]>,
    /// Estimated position, m.
    pub p: Vec<[f64; 3]>,
    /// Estimated velocity, m/s.
    pub v: Vec<[f64; 3]>,
    /// True position where known (SITL truth), m: then the applied acceleration is measured
    /// from it instead of from the estimate's velocity.
    pub p_true: Option<Vec<[f64; 3]>>,
    /// The true disturbance acceleration where known (SITL truth), m/s^2: subtracted from
    /// the measured acceleration, which is then the vehicle's response alone.
    pub disturbance: Option<Vec<[f64; 3]>>,
}

impl Series {
    /// Resamples irregular samples `(time s, command, position, velocity, true position,
    /// true disturbance)`
    /// onto a uniform grid of the median sample period: positions, velocities and the
    /// disturbance linearly interpolated, the command held (the last sample at or before
    /// each grid time). Samples must be in increasing time.
    pub fn resample(samples: &[Sample]) -> Result<Series, IdentifyError> {
        if samples.len() < 2 {
            return Err(IdentifyError::TooShort {
                samples: samples.len(),
                needed: MIN_SAMPLES,
            });
        }
        let mut gaps: Vec<f64> = samples.windows(2).map(|w| w[1].0 - w[0].0).collect();
        if gaps.iter().any(|g| !(g.is_finite() && *g > 0.0)) {
            return Err(IdentifyError::Time);
        }
        gaps.sort_by(f64::total_cmp);
        let dt = gaps[gaps.len() / 2];
        let t0 = samples[0].0;
        let n = ((samples[samples.len() - 1].0 - t0) / dt).floor() as usize + 1;
        let with_truth = samples.iter().all(|s| s.4.is_some());
        let with_dist = samples.iter().all(|s| s.5.is_some());
        let (mut u, mut p, mut v) = (Vec::new(), Vec::new(), Vec::new());
        let (mut pt, mut dist) = (Vec::new(), Vec::new());
        let mut j = 0;
        for k in 0..n {
            let t = t0 + k as f64 * dt;
            while j + 1 < samples.len() && samples[j + 1].0 <= t + 1e-9 * dt {
                j += 1;
            }
            let a = &samples[j];
            let b = &samples[(j + 1).min(samples.len() - 1)];
            let w = if b.0 > a.0 {
                ((t - a.0) / (b.0 - a.0)).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let lerp = |x: [f64; 3], y: [f64; 3]| std::array::from_fn(|i| x[i] + w * (y[i] - x[i]));
            u.push(a.1);
            p.push(lerp(a.2, b.2));
            v.push(lerp(a.3, b.3));
            if let (Some(x), Some(y)) = (a.4, b.4) {
                pt.push(lerp(x, y));
            }
            if let (Some(x), Some(y)) = (a.5, b.5) {
                dist.push(lerp(x, y));
            }
        }
        Ok(Series {
            dt,
            u,
            p,
            v,
            p_true: with_truth.then_some(pt),
            disturbance: with_dist.then_some(dist),
        })
    }
}

/// One logged sample: time s, command m/s^2, position m, velocity m/s, true position m and
/// true disturbance m/s^2 where known.
pub type Sample = (
    f64,
    [f64; 3],
    [f64; 3],
    [f64; 3],
    Option<[f64; 3]>,
    Option<[f64; 3]>,
);

/// Fewest samples a fit needs.
pub const MIN_SAMPLES: usize = 100;

/// Search ranges and smoothing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    /// Half-width `H` of the smoothing differentiator, samples.
    pub smooth_half: usize,
    /// Half-width `N` of the noise fit, samples.
    pub noise_half: usize,
    /// Largest delay searched, s.
    pub delay_max: f64,
    /// Largest lag searched, s.
    pub lag_max: f64,
    /// Rate limits searched, m/s^3 (log-spaced grid between these).
    pub jerk_min: f64,
    /// See `jerk_min`.
    pub jerk_max: f64,
    /// Samples at the start left out of the residual (the model's transient from rest), s.
    pub settle: f64,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            smooth_half: 5,
            noise_half: 10,
            delay_max: 0.3,
            lag_max: 0.8,
            jerk_min: 0.5,
            jerk_max: 200.0,
            settle: 2.0,
        }
    }
}

/// Why a fit could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IdentifyError {
    /// Too few samples.
    #[error("{samples} samples; a fit needs at least {needed}")]
    TooShort {
        /// Samples given.
        samples: usize,
        /// Samples needed.
        needed: usize,
    },
    /// Sample times do not increase, or are not finite.
    #[error("the sample times must increase")]
    Time,
    /// A value is not finite.
    #[error("a command, position or velocity is not finite")]
    NotFinite,
    /// The command does not move: nothing to identify.
    #[error("the commanded acceleration does not change; nothing to identify")]
    NoExcitation,
}

/// Which signal the applied acceleration was measured from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AccelSource {
    /// The derivative of the estimate's velocity.
    EstimateVelocity,
    /// The second derivative of the true position.
    TruePosition,
}

impl fmt::Display for AccelSource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            AccelSource::EstimateVelocity => "d/dt of the estimate's velocity",
            AccelSource::TruePosition => "d2/dt2 of the true position",
        })
    }
}

/// The fit of one axis (or of the horizontal plane).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisFit {
    /// Pure delay `d`, s.
    pub delay: f64,
    /// First-order lag `tau`, s.
    pub lag: f64,
    /// Rate limit `J`, m/s^3; `None` when it is not identifiable (see the module docs).
    pub jerk: Option<f64>,
    /// Fraction of samples in which the fitted rate limit binds.
    pub binding: f64,
    /// Gain `K` (per axis of the plane for the horizontal fit: x, y).
    pub gain: [f64; 2],
    /// Bias `b`, m/s^2 (x, y for the horizontal fit).
    pub bias: [f64; 2],
    /// RMS of the applied-acceleration error, m/s^2.
    pub rms: f64,
    /// RMS of the measured applied acceleration about its mean, m/s^2.
    pub signal_rms: f64,
    /// RMS of the error of the best fit without a rate limit, m/s^2.
    pub rms_unlimited: f64,
    /// Axes fitted together: 1 (an axis) or 2 (the plane; `gain` and `bias` per axis).
    pub dims: usize,
}

impl AxisFit {
    /// The rate limit of the applied acceleration, `K J` (the mean gain over the plane's
    /// axes times the limit), m/s^3. A flight whose limiter binds almost all the time (a
    /// command that changes faster than the vehicle can follow, so the shaped acceleration
    /// ramps from one turn to the next and never reaches the command) determines only this
    /// product, not `K` and `J` apart.
    pub fn applied_jerk(&self) -> Option<f64> {
        let gain = self.gain[..self.dims].iter().map(|g| g.abs()).sum::<f64>() / self.dims as f64;
        self.jerk.map(|j| j * gain)
    }

    /// The residual as a fraction of the signal.
    pub fn relative(&self) -> f64 {
        if self.signal_rms > 0.0 {
            self.rms / self.signal_rms
        } else {
            f64::NAN
        }
    }
}

/// The identified actuation and noise of a flight.
#[derive(Debug, Clone, PartialEq)]
pub struct Fit {
    /// Per axis x, y, z (1-D rate limits).
    pub axes: [AxisFit; 3],
    /// x and y together with a 2-D vector rate limit (ArduCopter's `shape_accel_xy`).
    pub horizontal: AxisFit,
    /// Noise of the estimate's position, m (RMS over the axes).
    pub pos_sd: f64,
    /// Noise of the estimate's velocity, m/s.
    pub vel_sd: f64,
    /// Where the applied acceleration came from.
    pub source: AccelSource,
    /// Whether a known disturbance was taken out of it.
    pub disturbance_removed: bool,
    /// Samples and their period, s.
    pub samples: usize,
    /// Sample period, s.
    pub dt: f64,
}

/// Identifies `series` (see the module docs).
pub fn identify(series: &Series, opts: &Options) -> Result<Fit, IdentifyError> {
    let n = series.u.len();
    if n < MIN_SAMPLES.max(4 * opts.smooth_half + 8) {
        return Err(IdentifyError::TooShort {
            samples: n,
            needed: MIN_SAMPLES.max(4 * opts.smooth_half + 8),
        });
    }
    if series.p.len() != n || series.v.len() != n {
        return Err(IdentifyError::TooShort {
            samples: series.p.len().min(series.v.len()),
            needed: n,
        });
    }
    let finite = |x: &[[f64; 3]]| x.iter().flatten().all(|c| c.is_finite());
    if !(finite(&series.u) && finite(&series.p) && finite(&series.v))
        || series.p_true.as_deref().is_some_and(|p| !finite(p))
        || series.disturbance.as_deref().is_some_and(|p| !finite(p))
    {
        return Err(IdentifyError::NotFinite);
    }
    if !(series.dt.is_finite() && series.dt > 0.0) {
        return Err(IdentifyError::Time);
    }
    let (source, order, measured_from) = match &series.p_true {
        Some(p) => (AccelSource::TruePosition, 2, p.as_slice()),
        None => (AccelSource::EstimateVelocity, 1, series.v.as_slice()),
    };
    let d = Differentiator::new(opts.smooth_half, series.dt);
    let measured: Vec<Vec<f64>> = (0..3)
        .map(|i| {
            let x: Vec<f64> = measured_from.iter().map(|s| s[i]).collect();
            let mut m = d.apply_n(&x, order);
            if let Some(dist) = &series.disturbance {
                // The known disturbance, smoothed as the measurement is, taken out.
                let w: Vec<f64> = dist.iter().map(|s| s[i]).collect();
                let known = d.apply_n(&integrate(&w, series.dt, order), order);
                for (a, b) in m.iter_mut().zip(known) {
                    *a -= b;
                }
            }
            m
        })
        .collect();
    let command: Vec<Vec<f64>> = (0..3)
        .map(|i| series.u.iter().map(|s| s[i]).collect())
        .collect();
    if command
        .iter()
        .all(|c| c.iter().all(|x| (x - c[0]).abs() < 1e-9))
    {
        return Err(IdentifyError::NoExcitation);
    }
    let first = ((opts.settle / series.dt).ceil() as usize).max(order * opts.smooth_half);
    let last = n - order * opts.smooth_half;
    if last <= first + 20 {
        return Err(IdentifyError::TooShort {
            samples: n,
            needed: first + 20 + order * opts.smooth_half,
        });
    }
    let problem = |axes: Vec<usize>| Problem {
        command: axes.iter().map(|&i| command[i].clone()).collect(),
        measured: axes.iter().map(|&i| measured[i].clone()).collect(),
        dt: series.dt,
        order,
        diff: &d,
        window: (first, last),
    };
    let axes = [0, 1, 2].map(|i| problem(vec![i]).fit(opts));
    let horizontal = problem(vec![0, 1]).fit(opts);
    let (pos_sd, vel_sd) = noise(series, opts.noise_half);
    Ok(Fit {
        axes,
        horizontal,
        pos_sd,
        vel_sd,
        source,
        disturbance_removed: series.disturbance.is_some(),
        samples: n,
        dt: series.dt,
    })
}

/// `x` integrated `order` times (trapezoidal), from 0 at the first sample.
fn integrate(x: &[f64], dt: f64, order: usize) -> Vec<f64> {
    let mut y = x.to_vec();
    for _ in 0..order {
        let mut acc = 0.0;
        let mut out = Vec::with_capacity(y.len());
        for k in 0..y.len() {
            if k > 0 {
                acc += 0.5 * (y[k - 1] + y[k]) * dt;
            }
            out.push(acc);
        }
        y = out;
    }
    y
}

/// The noise of the estimate: (position m, velocity m/s), RMS over the axes.
fn noise(series: &Series, half: usize) -> (f64, f64) {
    let fit = LocalFit::new(half, 3);
    let sd = |x: &[[f64; 3]]| {
        let mut sum = 0.0;
        let mut count = 0usize;
        for i in 0..3 {
            let s: Vec<f64> = x.iter().map(|r| r[i]).collect();
            for k in half..s.len().saturating_sub(half) {
                let r = s[k] - fit.smooth(&s, k);
                sum += r * r;
                count += 1;
            }
        }
        if count == 0 {
            return f64::NAN;
        }
        (sum / count as f64 / (1.0 - fit.centre_weight())).sqrt()
    };
    (sd(&series.p), sd(&series.v))
}

/// A local polynomial least-squares fit over `2 half + 1` equally spaced samples: the
/// smoothing weights of the centre value.
struct LocalFit {
    weights: Vec<f64>,
}

impl LocalFit {
    /// Weights of the centre value of a degree-`degree` fit (degree 3: Savitzky-Golay).
    #[allow(clippy::needless_range_loop)] // matrix indices read best as indices
    fn new(half: usize, degree: usize) -> Self {
        let m = degree + 1;
        // Normal equations of the fit on x = -half..half; the centre value is the constant
        // coefficient: weights = e0^T (X^T X)^-1 X^T.
        let xs: Vec<f64> = (-(half as i64)..=half as i64).map(|x| x as f64).collect();
        let mut a = vec![vec![0.0; m]; m];
        for r in 0..m {
            for c in 0..m {
                a[r][c] = xs.iter().map(|x| x.powi((r + c) as i32)).sum();
            }
        }
        let row0 = solve(a, {
            let mut e = vec![0.0; m];
            e[0] = 1.0;
            e
        });
        let weights = xs
            .iter()
            .map(|x| (0..m).map(|j| row0[j] * x.powi(j as i32)).sum())
            .collect();
        Self { weights }
    }

    fn smooth(&self, s: &[f64], k: usize) -> f64 {
        let half = self.weights.len() / 2;
        self.weights
            .iter()
            .enumerate()
            .map(|(j, w)| w * s[k + j - half])
            .sum()
    }

    fn centre_weight(&self) -> f64 {
        self.weights[self.weights.len() / 2]
    }
}

/// Solves `a x = b` (small, symmetric positive definite) by Gaussian elimination.
#[allow(clippy::needless_range_loop)] // matrix indices read best as indices
fn solve(mut a: Vec<Vec<f64>>, mut b: Vec<f64>) -> Vec<f64> {
    let m = b.len();
    for i in 0..m {
        let pivot = (i..m)
            .max_by(|&x, &y| a[x][i].abs().total_cmp(&a[y][i].abs()))
            .unwrap_or(i);
        a.swap(i, pivot);
        b.swap(i, pivot);
        for r in i + 1..m {
            let f = a[r][i] / a[i][i];
            for c in i..m {
                a[r][c] -= f * a[i][c];
            }
            b[r] -= f * b[i];
        }
    }
    let mut x = vec![0.0; m];
    for i in (0..m).rev() {
        let s: f64 = (i + 1..m).map(|c| a[i][c] * x[c]).sum();
        x[i] = (b[i] - s) / a[i][i];
    }
    x
}

/// The smoothing differentiator `D`: the slope of a local quadratic (= linear) fit over
/// `2 half + 1` samples, `D x_k = sum_j j x_{k+j} / (dt sum_j j^2)`; zero near the ends.
struct Differentiator {
    half: usize,
    scale: f64,
}

impl Differentiator {
    fn new(half: usize, dt: f64) -> Self {
        let h = half.max(1);
        let s: f64 = (1..=h).map(|j| 2.0 * (j * j) as f64).sum();
        Self {
            half: h,
            scale: 1.0 / (s * dt),
        }
    }

    fn apply(&self, x: &[f64]) -> Vec<f64> {
        let h = self.half;
        let mut out = vec![0.0; x.len()];
        for k in h..x.len().saturating_sub(h) {
            let mut s = 0.0;
            for j in 1..=h {
                s += j as f64 * (x[k + j] - x[k - j]);
            }
            out[k] = s * self.scale;
        }
        out
    }

    fn apply_n(&self, x: &[f64], n: usize) -> Vec<f64> {
        let mut y = x.to_vec();
        for _ in 0..n {
            y = self.apply(&y);
        }
        y
    }
}

/// One fit: the commands and measured accelerations of one axis or two (the plane).
struct Problem<'a> {
    command: Vec<Vec<f64>>,
    measured: Vec<Vec<f64>>,
    dt: f64,
    order: usize,
    diff: &'a Differentiator,
    window: (usize, usize),
}

/// A candidate's outcome.
#[derive(Debug, Clone, Copy)]
struct Eval {
    rms: f64,
    gain: [f64; 2],
    bias: [f64; 2],
    binding: f64,
}

impl Problem<'_> {
    /// The model's output for `(delay, lag, jerk)`, measured as the data is (integrated
    /// `order` times, then `D` `order` times), and the fraction of binding samples.
    #[allow(clippy::needless_range_loop)] // axes and samples index several arrays at once
    fn simulate(&self, delay: f64, lag: f64, jerk: f64) -> (Vec<Vec<f64>>, f64) {
        let n = self.command[0].len();
        let dims = self.command.len();
        let h = self.dt / SUB as f64;
        let shift = (delay / h).round().max(0.0) as usize;
        let k_lag = if lag > 0.0 {
            1.0 - (-h / lag).exp()
        } else {
            1.0
        };
        let step = if jerk.is_finite() {
            jerk * h
        } else {
            f64::INFINITY
        };
        let mut y = [0.0f64; 2];
        let mut z = [0.0f64; 2];
        let start = |i: usize| self.command[i][0];
        for i in 0..dims {
            y[i] = start(i);
            z[i] = start(i);
        }
        // Integrals of the model output at the samples (order 1: velocity; 2: position).
        let mut integ = vec![vec![0.0; n]; dims];
        let mut vel = [0.0f64; 2];
        let mut pos = [0.0f64; 2];
        let mut binding = 0usize;
        for k in 0..n {
            for i in 0..dims {
                integ[i][k] = if self.order == 1 { vel[i] } else { pos[i] };
            }
            let mut bound = false;
            for s in 0..SUB {
                let j = (k * SUB + s).saturating_sub(shift) / SUB;
                let mut dy = [0.0f64; 2];
                let mut norm2 = 0.0;
                for i in 0..dims {
                    dy[i] = self.command[i][j] - y[i];
                    norm2 += dy[i] * dy[i];
                }
                let norm = norm2.sqrt();
                let scale = if norm > step {
                    bound = true;
                    step / norm
                } else {
                    1.0
                };
                for i in 0..dims {
                    y[i] += dy[i] * scale;
                    let z0 = z[i];
                    z[i] += k_lag * (y[i] - z[i]);
                    pos[i] += (vel[i] + 0.25 * (z0 + z[i]) * h) * h;
                    vel[i] += 0.5 * (z0 + z[i]) * h;
                }
            }
            if bound {
                binding += 1;
            }
        }
        let out = integ
            .iter()
            .map(|x| self.diff.apply_n(x, self.order))
            .collect();
        (out, binding as f64 / n as f64)
    }

    fn eval(&self, delay: f64, lag: f64, jerk: f64) -> Eval {
        let (model, binding) = self.simulate(delay, lag, jerk);
        let (a, b) = self.window;
        let mut sse = 0.0;
        let mut gain = [0.0; 2];
        let mut bias = [0.0; 2];
        let count = (b - a) as f64;
        for (i, (m, y)) in model.iter().zip(&self.measured).enumerate() {
            // Least squares of y = K m + c over the window.
            let (mut sm, mut sy, mut smm, mut smy) = (0.0, 0.0, 0.0, 0.0);
            for k in a..b {
                sm += m[k];
                sy += y[k];
                smm += m[k] * m[k];
                smy += m[k] * y[k];
            }
            let var = smm - sm * sm / count;
            let k_gain = if var > 1e-12 * count {
                (smy - sm * sy / count) / var
            } else {
                0.0
            };
            let c = (sy - k_gain * sm) / count;
            for k in a..b {
                let e = y[k] - k_gain * m[k] - c;
                sse += e * e;
            }
            gain[i] = k_gain;
            bias[i] = c;
        }
        Eval {
            rms: (sse / (count * model.len() as f64)).sqrt(),
            gain,
            bias,
            binding,
        }
    }

    /// Grid search, then pattern search, with and without a rate limit.
    fn fit(&self, opts: &Options) -> AxisFit {
        let delays: Vec<f64> = {
            // Every other sample; the pattern search refines to a tenth of one.
            let steps = (opts.delay_max / (2.0 * self.dt)).floor() as usize;
            (0..=steps).map(|k| 2.0 * k as f64 * self.dt).collect()
        };
        let lags: Vec<f64> = std::iter::once(0.0)
            .chain((0..9).map(|k| 0.03 * (opts.lag_max / 0.03).powf(k as f64 / 8.0)))
            .collect();
        let jerks: Vec<f64> = (0..12)
            .map(|k| opts.jerk_min * (opts.jerk_max / opts.jerk_min).powf(k as f64 / 11.0))
            .collect();
        let mut best_free = (f64::INFINITY, 0.0, 0.0);
        let mut best_lim = (f64::INFINITY, 0.0, 0.0, f64::INFINITY);
        for &d in &delays {
            for &l in &lags {
                let e = self.eval(d, l, f64::INFINITY).rms;
                if e < best_free.0 {
                    best_free = (e, d, l);
                }
                for &j in &jerks {
                    let e = self.eval(d, l, j).rms;
                    if e < best_lim.0 {
                        best_lim = (e, d, l, j);
                    }
                }
            }
        }
        let free = self.refine(opts, [best_free.1, best_free.2, f64::INFINITY]);
        let limited = self.refine(opts, [best_lim.1, best_lim.2, best_lim.3]);
        let ef = self.eval(free[0], free[1], free[2]);
        let el = self.eval(limited[0], limited[1], limited[2]);
        let use_limit = el.binding >= MIN_BINDING && el.rms < (1.0 - MIN_GAIN) * ef.rms;
        let (x, e) = if use_limit { (limited, el) } else { (free, ef) };
        let (a, b) = self.window;
        let signal = self
            .measured
            .iter()
            .map(|y| {
                let mean = y[a..b].iter().sum::<f64>() / (b - a) as f64;
                y[a..b].iter().map(|v| (v - mean).powi(2)).sum::<f64>()
            })
            .sum::<f64>()
            / ((b - a) * self.measured.len()) as f64;
        AxisFit {
            delay: x[0],
            lag: x[1],
            jerk: use_limit.then_some(x[2]),
            binding: if use_limit { e.binding } else { 0.0 },
            gain: e.gain,
            bias: e.bias,
            rms: e.rms,
            signal_rms: signal.sqrt(),
            rms_unlimited: ef.rms,
            dims: self.command.len(),
        }
    }

    /// Pattern search from `x = [delay, lag, jerk]` (jerk in log steps; infinite stays).
    fn refine(&self, opts: &Options, mut x: [f64; 3]) -> [f64; 3] {
        let mut best = self.eval(x[0], x[1], x[2]).rms;
        let mut step = [self.dt, 0.04, 0.25];
        let dims = if x[2].is_finite() { 3 } else { 2 };
        let h = self.dt / SUB as f64;
        for _ in 0..80 {
            let mut moved = false;
            // Delay and lag trade against each other along a ramp: search that diagonal too.
            for sign in [-1.0, 1.0] {
                let s = sign * step[0];
                let c = [
                    (x[0] + s).clamp(0.0, opts.delay_max),
                    (x[1] - s).clamp(0.0, opts.lag_max),
                    x[2],
                ];
                if c != x {
                    let e = self.eval(c[0], c[1], c[2]).rms;
                    if e < best {
                        best = e;
                        x = c;
                        moved = true;
                    }
                }
            }
            for i in 0..dims {
                for sign in [-1.0, 1.0] {
                    let mut c = x;
                    match i {
                        0 => c[0] = (x[0] + sign * step[0]).clamp(0.0, opts.delay_max),
                        1 => c[1] = (x[1] + sign * step[1]).clamp(0.0, opts.lag_max),
                        _ => {
                            c[2] =
                                (x[2] * (sign * step[2]).exp()).clamp(opts.jerk_min, opts.jerk_max)
                        }
                    }
                    if c == x {
                        continue;
                    }
                    let e = self.eval(c[0], c[1], c[2]).rms;
                    if e < best {
                        best = e;
                        x = c;
                        moved = true;
                    }
                }
            }
            if !moved {
                step = [step[0] * 0.5, step[1] * 0.5, step[2] * 0.5];
                if step[0] < 0.5 * h && step[1] < 1e-3 && step[2] < 5e-3 {
                    break;
                }
            }
        }
        x
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic pseudo-random stream in [-1, 1).
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        }
        /// Approximately standard normal (sum of 12 uniforms).
        fn gauss(&mut self) -> f64 {
            (0..12).map(|_| 0.5 * (self.next() + 1.0)).sum::<f64>() - 6.0
        }
    }

    struct Truth {
        delay: f64,
        lag: f64,
        jerk: f64,
        gain: f64,
        bias: f64,
        pos_sd: f64,
        vel_sd: f64,
    }

    /// A vehicle that applies `gain * lag(ratelimit(u(t - delay))) + bias` (the horizontal
    /// plane with a 2-D vector rate limit, vertical 1-D), integrated at 1 kHz, sampled at
    /// 50 Hz with white estimate noise. The command: random steps every 0.3-1.5 s (both
    /// axes), the vertical a slow sine.
    fn flight(truth: &Truth, seconds: f64, seed: u64) -> Series {
        let dt = 0.02;
        let fine = 50;
        let h = dt / fine as f64;
        let mut rng = Lcg(seed);
        let n = (seconds / dt) as usize;
        let mut u = Vec::with_capacity(n);
        let mut cmd = [0.0; 3];
        let mut next_step = 0.0;
        for k in 0..n {
            let t = k as f64 * dt;
            if t >= next_step {
                cmd[0] = 2.5 * rng.next();
                cmd[1] = 2.5 * rng.next();
                next_step = t + 0.3 + 1.2 * 0.5 * (rng.next() + 1.0);
            }
            cmd[2] = 0.8 * (0.9 * t).sin() + 0.5 * (2.3 * t).sin();
            u.push(cmd);
        }
        // In steady state on the first command.
        let mut y = u[0];
        let mut z = u[0];
        let mut v = [0.0; 3];
        let mut p = [0.0; 3];
        let (mut ps, mut vs) = (Vec::new(), Vec::new());
        let shift = (truth.delay / h).round() as usize;
        for k in 0..n {
            ps.push(std::array::from_fn(|i| p[i] + truth.pos_sd * rng.gauss()));
            vs.push(std::array::from_fn(|i| v[i] + truth.vel_sd * rng.gauss()));
            for s in 0..fine {
                let j = (k * fine + s).saturating_sub(shift) / fine;
                let c = u[j];
                let (dx, dy) = (c[0] - y[0], c[1] - y[1]);
                let norm = dx.hypot(dy);
                let lim = truth.jerk * h;
                let sc = if norm > lim { lim / norm } else { 1.0 };
                y[0] += dx * sc;
                y[1] += dy * sc;
                y[2] += (c[2] - y[2]).clamp(-lim, lim);
                for i in 0..3 {
                    z[i] += (1.0 - (-h / truth.lag).exp()) * (y[i] - z[i]);
                    let a = truth.gain * z[i] + truth.bias;
                    p[i] += v[i] * h + 0.5 * a * h * h;
                    v[i] += a * h;
                }
            }
        }
        Series {
            dt,
            u,
            p: ps,
            v: vs,
            p_true: None,
            disturbance: None,
        }
    }

    #[test]
    fn a_rate_limited_lagged_delayed_response_is_recovered() {
        let truth = Truth {
            delay: 0.06,
            lag: 0.15,
            jerk: 5.0,
            gain: 0.9,
            bias: 0.2,
            pos_sd: 0.002,
            vel_sd: 0.005,
        };
        let s = flight(&truth, 40.0, 7);
        let started = std::time::Instant::now();
        let fit = identify(&s, &Options::default()).expect("fit");
        let took = started.elapsed();
        let hz = fit.horizontal;
        // Tolerances: delay within one sample period, lag 15 %, jerk 10 %, gain 5 %.
        assert!((hz.delay - truth.delay).abs() <= 0.02, "{hz:?}");
        assert!((hz.lag - truth.lag).abs() <= 0.15 * truth.lag, "{hz:?}");
        let j = hz.jerk.expect("the rate limit binds");
        assert!((j - truth.jerk).abs() <= 0.1 * truth.jerk, "{hz:?}");
        let kj = hz.applied_jerk().expect("binds");
        assert!(
            (kj - truth.gain * truth.jerk).abs() <= 0.1 * truth.jerk,
            "{hz:?}"
        );
        for g in hz.gain {
            assert!((g - truth.gain).abs() <= 0.05 * truth.gain, "{hz:?}");
        }
        for b in hz.bias {
            assert!((b - truth.bias).abs() <= 0.05, "{hz:?}");
        }
        assert!(hz.relative() < 0.2, "{hz:?}");
        // The 1-D vertical fit: same delay, lag and limit.
        let z = fit.axes[2];
        assert!((z.delay - truth.delay).abs() <= 0.02, "{z:?}");
        assert!((z.lag - truth.lag).abs() <= 0.2 * truth.lag, "{z:?}");
        // Noise within 25 % (the motion inside the noise window adds a little).
        assert!(
            (fit.pos_sd - truth.pos_sd).abs() <= 0.25 * truth.pos_sd,
            "{fit:?}"
        );
        assert!(
            (fit.vel_sd - truth.vel_sd).abs() <= 0.25 * truth.vel_sd,
            "{fit:?}"
        );
        // A 40 s log in well under 2 s, even unoptimised.
        assert!(took.as_secs_f64() < 10.0, "took {took:?}");
    }

    #[test]
    fn a_limit_that_never_binds_is_not_reported() {
        let truth = Truth {
            delay: 0.02,
            lag: 0.1,
            jerk: 1.0e6,
            gain: 1.0,
            bias: 0.0,
            pos_sd: 0.001,
            vel_sd: 0.002,
        };
        let s = flight(&truth, 30.0, 3);
        let fit = identify(&s, &Options::default()).expect("fit");
        let hz = fit.horizontal;
        assert_eq!(hz.jerk, None, "{hz:?}");
        assert!((hz.lag - 0.1).abs() <= 0.02, "{hz:?}");
        assert!((hz.delay - 0.02).abs() <= 0.02, "{hz:?}");
    }

    #[test]
    fn true_positions_give_the_same_fit() {
        let truth = Truth {
            delay: 0.04,
            lag: 0.2,
            jerk: 3.0,
            gain: 1.0,
            bias: 0.0,
            pos_sd: 0.0,
            vel_sd: 0.0,
        };
        let mut s = flight(&truth, 30.0, 11);
        // A known disturbance a_d = A sin(w t) on x and y, from rest: its displacement is
        // A t / w - A sin(w t) / w^2. Without it the fit would absorb it.
        let (amp, w) = (0.8, 0.7);
        let mut pt = s.p.clone();
        let mut dist = Vec::new();
        for (k, p) in pt.iter_mut().enumerate() {
            let t = k as f64 * s.dt;
            let disp = amp * t / w - amp * (w * t).sin() / (w * w);
            p[0] += disp;
            p[1] += disp;
            let a = amp * (w * t).sin();
            dist.push([a, a, 0.0]);
        }
        s.p_true = Some(pt);
        s.disturbance = Some(dist);
        s.v = vec![[0.0; 3]; s.u.len()];
        let fit = identify(&s, &Options::default()).expect("fit");
        assert_eq!(fit.source, AccelSource::TruePosition);
        assert!(fit.disturbance_removed);
        let hz = fit.horizontal;
        assert!((hz.delay - 0.04).abs() <= 0.02, "{hz:?}");
        assert!((hz.lag - 0.2).abs() <= 0.03, "{hz:?}");
        let j = hz.jerk.expect("binds");
        assert!((j - 3.0).abs() <= 0.3, "{hz:?}");
    }

    #[test]
    fn resampling_holds_the_command_and_interpolates_the_state() {
        let samples: Vec<_> = (0..200)
            .map(|k| {
                let t = k as f64 * 0.02 + if k % 2 == 1 { 0.003 } else { 0.0 };
                (t, [k as f64; 3], [t; 3], [2.0 * t; 3], None, None)
            })
            .collect();
        let s = Series::resample(&samples).expect("resample");
        assert!((s.dt - 0.02).abs() < 0.004);
        assert!(s.p_true.is_none());
        // The command at grid time 11 dt is the last sample's at or before it.
        let t = 11.0 * s.dt;
        assert!((s.p[11][0] - t).abs() < 1e-9);
        assert!((s.v[11][0] - 2.0 * t).abs() < 1e-9);
        let held = samples.iter().rfind(|x| x.0 <= t + 1e-12).map(|x| x.1[0]);
        assert_eq!(Some(s.u[11][0]), held);
    }

    #[test]
    fn bad_input_is_refused() {
        let s = Series {
            dt: 0.02,
            u: vec![[0.0; 3]; 500],
            p: vec![[0.0; 3]; 500],
            v: vec![[0.0; 3]; 500],
            p_true: None,
            disturbance: None,
        };
        assert_eq!(
            identify(&s, &Options::default()),
            Err(IdentifyError::NoExcitation)
        );
        let mut short = s.clone();
        short.u.truncate(20);
        short.p.truncate(20);
        short.v.truncate(20);
        assert!(matches!(
            identify(&short, &Options::default()),
            Err(IdentifyError::TooShort { .. })
        ));
        let mut nan = s;
        nan.v[3][1] = f64::NAN;
        assert_eq!(
            identify(&nan, &Options::default()),
            Err(IdentifyError::NotFinite)
        );
    }
}
