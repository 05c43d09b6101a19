//! The critic: the quadratic basis on the `pd` error system converges to the Riccati
//! solution under persistent excitation, and the discrete learning update at flight rates
//! matches a fine-step reference.

use fxtrack::control::basis::Quadratic;
use fxtrack::control::config::{BasisKind, ControllerConfig, Feedforward, LearnerKind};
use fxtrack::control::learner::AnyLearner;
use fxtrack::control::types::{Engagement, Vec6};
use nalgebra::{SMatrix, SVector};

type M6 = SMatrix<f64, 6, 6>;

/// A persistently exciting error signal: incommensurate sinusoids in every channel.
fn excitation(t: f64) -> Vec6 {
    Vec6::from_fn(|i, _| {
        let f = 0.37 + 0.23 * i as f64;
        (f * t).sin() + 0.5 * (2.9 * f * t + i as f64).cos()
    })
}

/// The Riccati solution by integrating the Riccati differential equation to steady state
/// (independent of the library's Newton-Kleinman solver).
fn riccati_by_integration(kp: f64, kv: f64) -> M6 {
    let mut a = M6::zeros();
    let mut s = M6::zeros(); // g R^-1 g' with R = I
    for i in 0..3 {
        a[(i, i + 3)] = 1.0;
        a[(i + 3, i)] = -kp;
        a[(i + 3, i + 3)] = -kv;
        s[(i + 3, i + 3)] = 1.0;
    }
    let q = M6::identity();
    let f = |p: &M6| a.transpose() * p + p * a + q - p * s * p;
    let mut p = M6::zeros();
    let h = 1e-3;
    for _ in 0..60_000 {
        let k1 = f(&p);
        let k2 = f(&(p + k1 * (h / 2.0)));
        let k3 = f(&(p + k2 * (h / 2.0)));
        let k4 = f(&(p + k3 * h));
        p += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
    }
    p
}

fn config() -> ControllerConfig {
    let mut cfg = ControllerConfig::flight();
    cfg.feedforward.structure = Feedforward::Pd;
    cfg.critic.basis = BasisKind::Quadratic;
    cfg.critic.learner = LearnerKind::Vlr;
    cfg.critic.warm_start = false;
    cfg
}

fn learn(cfg: &ControllerConfig, dt: f64, duration: f64, record_at: &[f64]) -> Vec<Vec<f64>> {
    let mut learner = AnyLearner::new(cfg).expect("learner");
    let steps = (duration / dt).round() as usize;
    let mut out = Vec::new();
    let mut next = 0;
    for k in 0..=steps {
        let t = k as f64 * dt;
        let step = learner
            .step(&excitation(t), dt, Engagement::Engaged, cfg)
            .expect("step");
        if next < record_at.len() && (t - record_at[next]).abs() < 0.5 * dt {
            out.push(step.w.as_slice().to_vec());
            next += 1;
        }
    }
    out
}

#[test]
fn quadratic_critic_converges_to_riccati() {
    let cfg = config();
    let p = riccati_by_integration(1.0, 1.0);
    let ideal: SVector<f64, 21> = Quadratic::weights_of(&p);
    let w = learn(&cfg, 0.01, 400.0, &[400.0]).pop().expect("recorded");
    let scale = ideal.amax();
    let mut worst: f64 = 0.0;
    for (i, (&wi, &pi)) in w.iter().zip(ideal.iter()).enumerate() {
        // Relative to the entry where it is significant, to the largest entry otherwise.
        let err = (wi - pi).abs() / pi.abs().max(0.1 * scale);
        worst = worst.max(err);
        assert!(
            err < 0.02,
            "weight {i}: learned {wi:.5}, Riccati {pi:.5} ({:.2} %)",
            100.0 * err
        );
    }
    println!(
        "quadratic critic vs Riccati: worst relative error {:.3} %",
        100.0 * worst
    );
    // The spec's reference values per axis.
    assert!(
        (p[(0, 0)] - 1.3784).abs() < 1e-4
            && (p[(0, 3)] - 0.4142).abs() < 1e-4
            && (p[(3, 3)] - 0.6818).abs() < 1e-4
    );
}

#[test]
fn learning_update_is_accurate_at_flight_rates() {
    // Tolerance (relative to the weight norm, against a dt = 0.1 ms reference, on a 20 s
    // transient from W = 0): the implicit step is first order, so the error is largest early
    // in the transient: at most 6 % at t = 2 s and 2 % from t = 5 s on, for every control
    // rate from 30 to 250 Hz (measured at 50 Hz: 3.3 % at 2 s, 0.2 % at 20 s).
    let cfg = config();
    let times = [2.0, 5.0, 10.0, 20.0];
    let reference = learn(&cfg, 1e-4, 20.0, &times);
    for dt in [1.0 / 30.0, 0.02, 0.004] {
        let coarse = learn(&cfg, dt, 20.0, &times);
        // 1/30 s does not land on the record times exactly; compare where it does.
        for (k, (c, r)) in coarse.iter().zip(&reference).enumerate() {
            let diff: f64 = c
                .iter()
                .zip(r)
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f64>()
                .sqrt();
            let norm: f64 = r.iter().map(|b| b * b).sum::<f64>().sqrt();
            println!(
                "dt = {dt:.4} s, t = {:>4} s: |W - W_ref| / |W_ref| = {:.3} %",
                times[k],
                100.0 * diff / norm
            );
            let bound = if times[k] < 5.0 { 0.06 } else { 0.02 };
            assert!(
                diff / norm < bound,
                "dt = {dt}: {:.2} % at t = {}",
                100.0 * diff / norm,
                times[k]
            );
        }
    }
}

#[test]
fn explicit_euler_would_diverge_where_the_implicit_step_does_not() {
    // The stiffness the implicit step handles: dt Y lambda_max(M) far above 2 at 30 Hz with
    // the paper's Y0 = 100.
    let mut cfg = config();
    cfg.critic.y0 = 100.0;
    cfg.critic.learner = LearnerKind::Frl;
    let w = learn(&cfg, 1.0 / 30.0, 60.0, &[60.0])
        .pop()
        .expect("recorded");
    assert!(w.iter().all(|x| x.is_finite() && x.abs() < 100.0), "{w:?}");
    let mut learner = AnyLearner::new(&cfg).expect("learner");
    for k in 0..1800 {
        learner
            .step(
                &excitation(k as f64 / 30.0),
                1.0 / 30.0,
                Engagement::Engaged,
                &cfg,
            )
            .expect("step");
    }
    let (m_max, _) = learner.filter_magnitudes();
    // lambda_max(M) >= max entry of a PSD matrix.
    let stiffness = (1.0 / 30.0) * cfg.critic.y0 * m_max;
    println!("dt Y0 max|M| = {stiffness:.1} (explicit Euler needs < 2)");
    assert!(stiffness > 2.0);
}
