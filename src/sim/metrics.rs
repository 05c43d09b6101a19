//! Run metrics with one definition everywhere (spec "Metrics"): `sim --json`, flight
//! summaries and `fxtrack report` all compute them here from [`LogRecord`]s.
//!
//! Metrics are accumulated in one pass ([`MetricsAccumulator`]), so a one-hour run needs
//! no stored history. Integrals use the left rectangle rule over the logged samples:
//! `int f dt ~ sum_k f(t_k) (t_{k+1} - t_k)`, the rule the control step itself uses
//! (the command of step `k` holds until step `k+1`).

use serde::{Deserialize, Serialize};

use crate::control::types::{StepOutput, Vec3, Vec6, Weights};
use crate::flightlog::record::LogRecord;

/// How metrics are computed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MetricOptions {
    /// Diagonal of `Q` in `J`.
    pub q: Vec6,
    /// Diagonal of `R` in `J`.
    pub r: Vec3,
    /// Band of the position settle time, m.
    pub pos_band: f64,
    /// Band of the velocity settle time, m/s.
    pub vel_band: f64,
    /// Fraction of `max |Delta|` per channel that bands the disturbance-estimate settle.
    pub delta_band_fraction: f64,
    /// A signal that enters its band in the last `tail` seconds counts as never settled.
    pub tail: f64,
    /// `J_10` integrates over `[0, partial_horizon]`.
    pub partial_horizon: f64,
    /// RMS errors are taken over this window of `t` (whole run when `None`).
    pub rms_window: Option<(f64, f64)>,
    /// Observer exponents `(alpha, beta)` for the theoretical settling time.
    pub exponents: (f64, f64),
}

impl Default for MetricOptions {
    fn default() -> Self {
        Self {
            q: Vec6::repeat(1.0),
            r: Vec3::repeat(1.0),
            pos_band: 0.1,
            vel_band: 0.1,
            delta_band_fraction: 0.05,
            tail: 2.0,
            partial_horizon: 10.0,
            rms_window: None,
            exponents: (2.0, 5.0 / 11.0),
        }
    }
}

/// The metrics of one run (field names are the `--json` keys).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Settle time of `Delta - Delta^` per velocity channel, s (`None` = never or unknown).
    pub settle_delta: [Option<f64>; 3],
    /// Settle time of the position error per axis, s.
    pub settle_pos: [Option<f64>; 3],
    /// Settle time of the velocity error per axis, s.
    pub settle_vel: [Option<f64>; 3],
    /// Position error at the last sample, m.
    pub e_p_final: [f64; 3],
    /// `J = int (e'Qe + v_q'R v_q) dt` over the run.
    #[serde(rename = "J")]
    pub j: f64,
    /// `J` over `[0, partial_horizon]`.
    #[serde(rename = "J_10")]
    pub j_10: f64,
    /// The `e'Qe` part of `J`.
    #[serde(rename = "J_e")]
    pub j_e: f64,
    /// The `v_q'R v_q` part of `J`.
    #[serde(rename = "J_v")]
    pub j_v: f64,
    /// RMS of `|e_p|` over the RMS window, m.
    pub rms_pos: f64,
    /// RMS of `|e_v|` over the RMS window, m/s.
    pub rms_vel: f64,
    /// Peak `|u|` per channel, m/s^2.
    pub u_peak: [f64; 3],
    /// RMS of `u` per channel, m/s^2.
    pub u_rms: [f64; 3],
    /// Control energy `int |u|^2 dt`.
    pub energy: f64,
    /// Critic weights at the last sample.
    #[serde(rename = "W_final")]
    pub w_final: Vec<f64>,
    /// The paper's theoretical settling time `2 (1/(1-beta) + 1/(alpha-1))`, s.
    pub theoretical_settle: f64,
    /// Duration covered by the samples, s.
    pub duration: f64,
    /// Number of samples.
    pub samples: usize,
}

/// The paper's theoretical settling time (eq. 16 with unit gain, both stages `T1 + T2`).
pub fn theoretical_settle(alpha: f64, beta: f64) -> f64 {
    2.0 * (1.0 / (1.0 - beta) + 1.0 / (alpha - 1.0))
}

/// Tracks the settle time of one signal against a band known from the start (position
/// and velocity): only the last sample at or above the band can be the answer, so three
/// numbers are all it keeps, and a sample costs two comparisons.
#[derive(Debug, Clone, Copy)]
struct BandSettle {
    band: f64,
    /// Some sample was at or above the band (NaN counts as infinite).
    ever_out: bool,
    /// The newest sample was at or above the band.
    last_out: bool,
    /// Time of the sample that followed the newest one at or above the band.
    after_out: f64,
}

impl BandSettle {
    fn new(band: f64) -> Self {
        Self {
            band,
            ever_out: false,
            last_out: false,
            after_out: f64::NAN,
        }
    }

    fn push(&mut self, t: f64, magnitude: f64) {
        if self.last_out {
            self.after_out = t;
        }
        // A NaN magnitude is out of band (as an infinite one); a NaN band is handled once,
        // in `settle`.
        #[allow(clippy::neg_cmp_op_on_partial_ord)]
        let out = !(magnitude < self.band);
        self.last_out = out;
        self.ever_out |= out;
    }

    /// Settle time from a run that started at `t0` and ended at `t_end`.
    fn settle(&self, t0: f64, t_end: f64, tail: f64) -> Option<f64> {
        // Nothing is at or above a NaN band.
        let settle = if !self.ever_out || self.band.is_nan() {
            t0
        } else if self.last_out {
            return None; // out of band at the last sample
        } else {
            self.after_out
        };
        settled(settle, t0, t_end, tail)
    }
}

/// `Some(settle - t0)` unless the signal settled only in the last `tail` seconds.
fn settled(settle: f64, t0: f64, t_end: f64, tail: f64) -> Option<f64> {
    if settle > t_end - tail {
        None
    } else {
        Some(settle - t0)
    }
}

/// Tracks the settle time of one signal against a band fixed at the end of the run (the
/// disturbance band, a fraction of the final max |Delta|).
///
/// Keeps the suffix maxima of `|signal|`: after the run, the last time the signal was at
/// or above any threshold is the newest kept sample at or above it. Each sample comes with
/// a floor the final band cannot fall below (the fraction of the max |Delta| so far); a
/// sample under it can never be the answer and is not kept, so once the estimate has
/// converged a sample costs a comparison. Above the floor a slowly decaying signal adds
/// one entry per sample, none exceeding an earlier one; only simulations know the true
/// `Delta`.
#[derive(Debug, Clone, Default)]
struct SettleTracker {
    /// `(|signal|, time of the sample that followed it)` of the kept samples, values
    /// strictly decreasing bottom to top.
    stack: Vec<(f64, f64)>,
    /// The top is the newest sample, which has no successor yet (its time is NaN).
    top_is_newest: bool,
}

impl SettleTracker {
    fn push(&mut self, t: f64, magnitude: f64, floor: f64) {
        if self.top_is_newest {
            // The newest sample now has a successor.
            if let Some(top) = self.stack.last_mut() {
                top.1 = t;
            }
            self.top_is_newest = false;
        }
        let m = if magnitude.is_nan() {
            f64::INFINITY
        } else {
            magnitude
        };
        if m < floor {
            return;
        }
        while let Some(&(v, _)) = self.stack.last() {
            if v <= m {
                self.stack.pop();
            } else {
                break;
            }
        }
        self.stack.push((m, f64::NAN));
        self.top_is_newest = true;
    }

    /// Settle time against `band` (at or above every floor pushed), from a run that
    /// started at `t0` and ended at `t_end`.
    fn settle(&self, band: f64, t0: f64, t_end: f64, tail: f64) -> Option<f64> {
        let settle = match self.stack.iter().rposition(|&(v, _)| v >= band) {
            None => t0,
            // Out of band at the last sample.
            Some(i) if i + 1 == self.stack.len() && self.top_is_newest => return None,
            Some(i) => self.stack[i].1,
        };
        settled(settle, t0, t_end, tail)
    }
}

/// What the accumulator keeps of the previous sample (what its integrals need).
#[derive(Debug, Clone, Copy)]
struct Sample {
    t: f64,
    e: Vec6,
    /// The position error the RMS is judged by: the truth's where known, else `e_p`.
    ep: Vec3,
    v_q: Vec3,
    u: Vec3,
}

/// Accumulates [`Metrics`] one record at a time.
#[derive(Debug, Clone)]
pub struct MetricsAccumulator {
    opts: MetricOptions,
    prev: Option<Sample>,
    w_last: Weights,
    t0: Option<f64>,
    settle_delta: [SettleTracker; 3],
    delta_max: [f64; 3],
    delta_known: bool,
    settle_pos: [BandSettle; 3],
    settle_vel: [BandSettle; 3],
    j_e: f64,
    j_v: f64,
    j_10: f64,
    sum_ep2: f64,
    sum_ev2: f64,
    rms_time: f64,
    u_peak: [f64; 3],
    u_sq_time: [f64; 3],
    time: f64,
    samples: usize,
}

impl MetricsAccumulator {
    /// A new accumulator.
    pub fn new(opts: MetricOptions) -> Self {
        Self {
            opts,
            prev: None,
            w_last: Weights::default(),
            t0: None,
            settle_delta: Default::default(),
            delta_max: [0.0; 3],
            delta_known: false,
            settle_pos: [BandSettle::new(opts.pos_band); 3],
            settle_vel: [BandSettle::new(opts.vel_band); 3],
            j_e: 0.0,
            j_v: 0.0,
            j_10: 0.0,
            sum_ep2: 0.0,
            sum_ev2: 0.0,
            rms_time: 0.0,
            u_peak: [0.0; 3],
            u_sq_time: [0.0; 3],
            time: 0.0,
            samples: 0,
        }
    }

    /// Adds the next record (records must come in time order).
    ///
    /// The RMS position error is judged by the truth where the record has it (SITL): the
    /// controller's own error is computed from the estimate it was fed (or, with the Kalman
    /// observer, filtered).
    pub fn push(&mut self, rec: &LogRecord) {
        let ep = rec.p_true.map(|p| p - rec.reference.p);
        self.push_parts(rec.t, &rec.output, rec.delta_true.as_ref(), ep);
    }

    /// Adds the next sample from its parts: what [`MetricsAccumulator::push`] reads of a
    /// record, without building one.
    pub fn push_output(&mut self, t: f64, output: &StepOutput, delta_true: Option<&Vec3>) {
        self.push_parts(t, output, delta_true, None);
    }

    fn push_parts(
        &mut self,
        t: f64,
        output: &StepOutput,
        delta_true: Option<&Vec3>,
        ep_true: Option<Vec3>,
    ) {
        self.t0.get_or_insert(t);
        if let Some(prev) = self.prev.take() {
            self.integrate(&prev, (t - prev.t).max(0.0));
        }
        let e = output.e;
        for i in 0..3 {
            self.settle_pos[i].push(t, e[i].abs());
            self.settle_vel[i].push(t, e[i + 3].abs());
            self.u_peak[i] = self.u_peak[i].max(output.u[i].abs());
        }
        if let Some(delta) = delta_true {
            self.delta_known = true;
            // The final band `fraction * max |Delta|` is at least `fraction * max |Delta|`
            // so far (the max only grows, rounding is monotone). A negative or NaN fraction
            // floors at 0, which drops nothing (magnitudes are >= 0, NaN counts as inf).
            let fraction = self.opts.delta_band_fraction.max(0.0);
            for i in 0..3 {
                self.delta_max[i] = self.delta_max[i].max(delta[i].abs());
                let floor = fraction * self.delta_max[i];
                self.settle_delta[i].push(t, (delta[i] - output.delta_hat[i]).abs(), floor);
            }
        }
        self.samples += 1;
        self.prev = Some(Sample {
            t,
            e,
            ep: ep_true.unwrap_or_else(|| e.fixed_rows::<3>(0).into_owned()),
            v_q: output.v_q,
            u: output.u,
        });
        // Only the weights in use: the rest are zero and never read.
        let n = output.w.len.min(output.w.values.len());
        self.w_last.values[..n].copy_from_slice(&output.w.values[..n]);
        self.w_last.len = n;
    }

    /// Left-rectangle integration of the sample `rec` over `dt`.
    fn integrate(&mut self, rec: &Sample, dt: f64) {
        let o = rec;
        let ce: f64 = (0..6).map(|i| self.opts.q[i] * o.e[i] * o.e[i]).sum();
        let cv: f64 = (0..3).map(|i| self.opts.r[i] * o.v_q[i] * o.v_q[i]).sum();
        self.j_e += ce * dt;
        self.j_v += cv * dt;
        let t0 = self.t0.unwrap_or(rec.t);
        let horizon_end = t0 + self.opts.partial_horizon;
        let covered = (horizon_end.min(rec.t + dt) - rec.t).clamp(0.0, dt);
        self.j_10 += (ce + cv) * covered;
        let in_window = match self.opts.rms_window {
            None => true,
            Some((a, b)) => rec.t - t0 >= a && rec.t - t0 < b,
        };
        if in_window {
            self.sum_ep2 += o.ep.norm_squared() * dt;
            self.sum_ev2 += o.e.fixed_rows::<3>(3).norm_squared() * dt;
            self.rms_time += dt;
        }
        for i in 0..3 {
            self.u_sq_time[i] += o.u[i] * o.u[i] * dt;
        }
        self.time += dt;
    }

    /// The metrics of everything pushed so far.
    pub fn finish(&self) -> Metrics {
        let t0 = self.t0.unwrap_or(0.0);
        let last = self.prev.as_ref();
        let t_end = last.map_or(t0, |r| r.t);
        let tail = self.opts.tail;
        let banded = |trackers: &[BandSettle; 3]| -> [Option<f64>; 3] {
            std::array::from_fn(|i| trackers[i].settle(t0, t_end, tail))
        };
        let settle_delta = if self.delta_known {
            std::array::from_fn(|i| {
                let band = self.opts.delta_band_fraction * self.delta_max[i];
                self.settle_delta[i].settle(band, t0, t_end, tail)
            })
        } else {
            [None; 3]
        };
        let rms = |sum: f64| {
            if self.rms_time > 0.0 {
                (sum / self.rms_time).sqrt()
            } else {
                0.0
            }
        };
        let (alpha, beta) = self.opts.exponents;
        Metrics {
            settle_delta,
            settle_pos: banded(&self.settle_pos),
            settle_vel: banded(&self.settle_vel),
            e_p_final: last.map_or([0.0; 3], |r| [r.e[0], r.e[1], r.e[2]]),
            j: self.j_e + self.j_v,
            j_10: self.j_10,
            j_e: self.j_e,
            j_v: self.j_v,
            rms_pos: rms(self.sum_ep2),
            rms_vel: rms(self.sum_ev2),
            u_peak: self.u_peak,
            u_rms: self.u_sq_time.map(|s| {
                if self.time > 0.0 {
                    (s / self.time).sqrt()
                } else {
                    0.0
                }
            }),
            energy: self.u_sq_time.iter().sum(),
            w_final: last.map_or_else(Vec::new, |_| self.w_last.as_slice().to_vec()),
            theoretical_settle: theoretical_settle(alpha, beta),
            duration: t_end - t0,
            samples: self.samples,
        }
    }
}

/// Metrics of a whole series of records.
pub fn compute(records: &[LogRecord], opts: MetricOptions) -> Metrics {
    let mut acc = MetricsAccumulator::new(opts);
    records.iter().for_each(|r| acc.push(r));
    acc.finish()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::types::{Reference, StateEstimate, StepOutput, Weights};

    fn record(t: f64, ep_x: f64, delta: Option<f64>, dhat: f64) -> LogRecord {
        let mut e = Vec6::zeros();
        e[0] = ep_x;
        LogRecord {
            t,
            reference: Reference::hold(Vec3::zeros()),
            state: StateEstimate {
                p: Vec3::zeros(),
                v: Vec3::zeros(),
            },
            output: StepOutput {
                u: Vec3::new(1.0, 0.0, 0.0),
                u_unlimited: Vec3::zeros(),
                limited: false,
                e,
                delta_hat: Vec3::new(dhat, 0.0, 0.0),
                lambda1: Vec6::zeros(),
                lambda2: Vec6::zeros(),
                u_f: Vec3::zeros(),
                u_q: Vec3::zeros(),
                v_q: Vec3::zeros(),
                w: Weights::default(),
                value: 0.0,
                cost: 0.0,
                cost_e: 0.0,
                cost_v: 0.0,
            },
            vehicle_time: None,
            delta_true: delta.map(|d| Vec3::new(d, 0.0, 0.0)),
            p_true: None,
            phase: String::new(),
            supervisor: String::new(),
        }
    }

    #[test]
    fn settle_time_follows_the_definition() {
        // |e| = 1 until t = 3, then 0.05: settles at the first sample after the last
        // out-of-band one. A late excursion makes it never settle.
        let recs: Vec<_> = (0..=100)
            .map(|k| {
                let t = k as f64 * 0.1;
                record(t, if t < 3.0 { 1.0 } else { 0.05 }, None, 0.0)
            })
            .collect();
        let m = compute(&recs, MetricOptions::default());
        assert!((m.settle_pos[0].expect("settles") - 3.0).abs() < 1e-9);
        assert_eq!(m.settle_pos[1], Some(0.0));
        let mut late = recs.clone();
        late[95].output.e[0] = 1.0; // t = 9.5, inside the last 2 s
        assert_eq!(compute(&late, MetricOptions::default()).settle_pos[0], None);
        late[95].output.e[0] = 0.05;
        late[100].output.e[0] = 1.0; // out of band at the end
        assert_eq!(compute(&late, MetricOptions::default()).settle_pos[0], None);
        let mut mid = recs;
        mid[60].output.e[0] = -0.5; // t = 6.0
        assert!(
            (compute(&mid, MetricOptions::default()).settle_pos[0].expect("settles") - 6.1).abs()
                < 1e-9
        );
    }

    #[test]
    fn settle_trackers_agree_with_the_definition_on_a_slow_decay() {
        // |e| decays monotonically through the band over 100 000 samples, |Delta - Delta^|
        // too (the disturbance tracker keeps one entry per sample), with a late excursion
        // on one channel.
        let n = 100_000;
        let recs: Vec<_> = (0..=n)
            .map(|k| {
                let t = k as f64 * 0.01;
                let mut r = record(
                    t,
                    0.5 * (-t / 300.0).exp(),
                    Some(1.0),
                    1.0 - (-t / 300.0).exp(),
                );
                if k == 90_000 {
                    r.output.e[4] = 0.2;
                }
                r
            })
            .collect();
        let mut acc = MetricsAccumulator::new(MetricOptions::default());
        recs.iter().for_each(|r| acc.push(r));
        // The definition: the first sample after the last one at or above the band.
        let naive = |f: &dyn Fn(&LogRecord) -> f64, band: f64| {
            let last = recs.iter().rposition(|r| f(r) >= band);
            last.map_or(Some(0.0), |i| recs.get(i + 1).map(|r| r.t))
        };
        let m = acc.finish();
        let pos = naive(&|r| r.output.e[0].abs(), 0.1).expect("settles");
        assert!((m.settle_pos[0].expect("settles") - pos).abs() < 1e-9);
        let vel = naive(&|r| r.output.e[4].abs(), 0.1).expect("settles");
        assert!((m.settle_vel[1].expect("settles") - vel).abs() < 1e-9);
        let delta = naive(&|r| (1.0 - r.output.delta_hat[0]).abs(), 0.05).expect("settles");
        assert!((m.settle_delta[0].expect("settles") - delta).abs() < 1e-9);
    }

    #[test]
    fn the_banded_and_the_suffix_maxima_trackers_agree() {
        // Pseudo-random signals around the band, with NaN samples and runs that end in and
        // out of band: both trackers implement the same definition.
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let band = 0.1;
        let mut outcomes = [0usize; 3];
        for run in 0..400 {
            let (mut banded, mut maxima, mut floored) = (
                BandSettle::new(band),
                SettleTracker::default(),
                SettleTracker::default(),
            );
            let len = 1 + run % 50;
            let decay = next() * 0.3;
            for k in 0..len {
                let t = 0.5 + k as f64 * 0.01;
                let m = if next() < 0.02 {
                    f64::NAN
                } else {
                    0.2 * next() * (-(k as f64) * decay).exp()
                };
                banded.push(t, m);
                maxima.push(t, m, f64::NEG_INFINITY);
                // A floor that rises to the band: what it drops cannot be the answer.
                floored.push(t, m, band * (k + 1) as f64 / len as f64);
            }
            let t_end = 0.5 + (len - 1) as f64 * 0.01;
            for tail in [0.0, 0.05] {
                let a = banded.settle(0.5, t_end, tail);
                assert_eq!(a, maxima.settle(band, 0.5, t_end, tail), "run {run}");
                assert_eq!(a, floored.settle(band, 0.5, t_end, tail), "run {run}");
                outcomes[match a {
                    None => 0,
                    Some(0.0) => 1,
                    Some(_) => 2,
                }] += 1;
            }
        }
        // Every kind of outcome occurred.
        assert!(outcomes.iter().all(|&n| n > 10), "{outcomes:?}");
        // A NaN band: nothing is at or above it, NaN samples included.
        let (mut banded, mut maxima) = (BandSettle::new(f64::NAN), SettleTracker::default());
        for (k, m) in [1.0, f64::NAN, 0.0, f64::NAN].into_iter().enumerate() {
            banded.push(k as f64, m);
            maxima.push(k as f64, m, f64::NEG_INFINITY);
        }
        assert_eq!(banded.settle(0.0, 3.0, 0.0), Some(0.0));
        assert_eq!(maxima.settle(f64::NAN, 0.0, 3.0, 0.0), Some(0.0));
    }

    #[test]
    fn integrals_use_the_left_rule_and_delta_band_scales() {
        let recs: Vec<_> = (0..=10)
            .map(|k| {
                record(
                    k as f64,
                    2.0,
                    Some(if k == 0 { 4.0 } else { 1.0 }),
                    if k < 4 { 0.0 } else { 1.0 },
                )
            })
            .collect();
        let m = compute(
            &recs,
            MetricOptions {
                tail: 0.0,
                ..MetricOptions::default()
            },
        );
        // e'Qe = 4 over 10 s.
        assert!((m.j - 40.0).abs() < 1e-12 && (m.j_10 - 40.0).abs() < 1e-12);
        assert!((m.energy - 10.0).abs() < 1e-12 && (m.rms_pos - 2.0).abs() < 1e-12);
        // Band 5 % of max |Delta| = 0.2; error 1 until k = 3, 0 from k = 4.
        assert_eq!(m.settle_delta[0], Some(4.0));
        assert_eq!(m.samples, 11);
        assert!((m.theoretical_settle - 17.0 / 3.0).abs() < 1e-12);
    }
}
