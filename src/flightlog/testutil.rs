//! Synthetic flight logs for tests of the log and report layers (test builds only).

use std::f64::consts::PI;

use crate::control::types::{MAX_BASIS, Reference, StateEstimate, StepOutput, Vec3, Vec6, Weights};
use crate::flightlog::record::LogRecord;

/// A small deterministic generator (SplitMix64), so tests need no RNG crate.
pub(crate) struct SplitMix(pub u64);

impl SplitMix {
    pub(crate) fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[-1, 1)`.
    pub(crate) fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }
}

/// A paper-like run of `n` samples at step `dt`: every field of [`LogRecord`] is filled
/// with a plausible, time-varying value (errors that decay, an estimate that converges to
/// the true disturbance, growing gains, learning weights, a cumulative cost, phases).
/// `tau` sets how fast the errors decay, so two calls give two distinguishable schemes.
pub(crate) fn synthetic_log(n: usize, dt: f64, tau: f64, seed: u64) -> Vec<LogRecord> {
    let mut rng = SplitMix(seed);
    let e0 = Vec3::new(-5.0, 3.0, 2.0);
    let mut cost_e = 0.0;
    let mut cost_v = 0.0;
    let mut out = Vec::with_capacity(n);
    let duration = n as f64 * dt;
    for k in 0..n {
        let t = k as f64 * dt;
        let w1 = 0.1 * PI;
        let w2 = 0.2 * PI;
        let pd = Vec3::new(
            10.0 * (1.0 - (w1 * t).cos()),
            5.0 * (w2 * t).sin(),
            9.0 * (1.0 - (-0.3 * t).exp()),
        );
        let vd = Vec3::new(
            10.0 * w1 * (w1 * t).sin(),
            5.0 * w2 * (w2 * t).cos(),
            2.7 * (-0.3 * t).exp(),
        );
        let ad = Vec3::new(
            10.0 * w1 * w1 * (w1 * t).cos(),
            -5.0 * w2 * w2 * (w2 * t).sin(),
            -0.81 * (-0.3 * t).exp(),
        );
        let decay = (-t / tau).exp();
        let ep = e0 * decay * (2.0 * t).cos();
        let ev = e0 * (decay * (-(2.0 * t).cos() / tau - 2.0 * (2.0 * t).sin()));
        let delta = Vec3::new(
            (4.0 * t).sin() + (2.0 * t).cos() - t.sin(),
            (4.0 * t).cos() + (2.0 * t).sin() - t.cos(),
            (3.0 * t).sin() * (2.0 * t).cos() - t.cos(),
        ) / 2.0;
        let dhat = delta * (1.0 - (-t / 0.2).exp()) + Vec3::repeat(0.01 * rng.unit());
        let mut e = Vec6::zeros();
        e.fixed_rows_mut::<3>(0).copy_from(&ep);
        e.fixed_rows_mut::<3>(3).copy_from(&ev);
        let lambda1 = Vec6::from_fn(|i, _| 0.001 * t + 0.02 * (i as f64 + 1.0) * (1.0 - decay));
        let lambda2 = lambda1 * 1.5;
        let u_f = ad - ep - ev;
        let v_q = -ev * 0.3;
        let u_q = -dhat + v_q;
        let u_unlimited = u_f + u_q;
        let u = u_unlimited.map(|x| x.clamp(-8.0, 8.0));
        let limited = u != u_unlimited;
        let mut w = Weights {
            len: 15,
            ..Weights::default()
        };
        for (i, x) in w.values.iter_mut().take(15).enumerate() {
            *x = (i as f64 * 0.2 - 1.0) * (1.0 - (-t / 3.0).exp()) + 0.3 * decay * (5.0 * t).sin();
        }
        debug_assert!(w.len <= MAX_BASIS);
        let ce = e.norm_squared();
        let cv = v_q.norm_squared();
        let phase = if t < 1.0 {
            "hold"
        } else if t < 0.9 * duration {
            "tracking"
        } else {
            "released"
        };
        let supervisor = if (5.0..5.2).contains(&t) {
            "stale"
        } else {
            "ok"
        };
        let p = pd + ep;
        out.push(LogRecord {
            t,
            reference: Reference {
                p: pd,
                v: vd,
                a: ad,
            },
            state: StateEstimate { p, v: vd + ev },
            output: StepOutput {
                u,
                u_unlimited,
                limited,
                e,
                delta_hat: dhat,
                lambda1,
                lambda2,
                u_f,
                u_q,
                v_q,
                w,
                value: ce * 0.7,
                cost: cost_e + cost_v,
                cost_e,
                cost_v,
            },
            vehicle_time: Some(100.0 + t),
            delta_true: Some(delta),
            p_true: Some(p + Vec3::repeat(0.01 * rng.unit())),
            phase: phase.to_owned(),
            supervisor: supervisor.to_owned(),
        });
        cost_e += ce * dt;
        cost_v += cv * dt;
    }
    out
}

/// Every float of a record in column order (weights up to `w.len`), for bit comparisons.
pub(crate) fn floats(r: &LogRecord) -> Vec<f64> {
    let mut v = vec![r.t, r.vehicle_time.unwrap_or(f64::NAN)];
    let o = &r.output;
    for x in [
        &r.reference.p,
        &r.reference.v,
        &r.reference.a,
        &r.state.p,
        &r.state.v,
    ] {
        v.extend(x.iter());
    }
    v.extend(o.e.iter());
    v.extend(o.delta_hat.iter());
    v.extend(r.delta_true.unwrap_or(Vec3::repeat(f64::NAN)).iter());
    v.extend(r.p_true.unwrap_or(Vec3::repeat(f64::NAN)).iter());
    v.extend(o.lambda1.iter());
    v.extend(o.lambda2.iter());
    for x in [&o.u_f, &o.u_q, &o.v_q, &o.u, &o.u_unlimited] {
        v.extend(x.iter());
    }
    v.extend(o.w.as_slice());
    v.extend([o.value, o.cost, o.cost_e, o.cost_v]);
    v
}

/// A scratch directory under the system temp dir, removed on drop.
pub(crate) struct TempDir(pub std::path::PathBuf);

impl TempDir {
    /// A fresh, empty directory named after the test and the process.
    pub(crate) fn new(name: &str) -> Self {
        let path = std::env::temp_dir().join(format!("fxtrack-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&path);
        std::fs::create_dir_all(&path).expect("temp dir is writable");
        Self(path)
    }

    pub(crate) fn path(&self) -> &std::path::Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
