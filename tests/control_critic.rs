//! The critic: the quadratic basis on the `pd` error system converges to the Riccati
//! solution under persistent excitation, and the discrete learning update at flight rates
//! matches a fine-step reference.

use fxtrack::control::Controller;
use fxtrack::control::basis::Quadratic;
use fxtrack::control::config::{BasisKind, ControllerConfig, Feedforward, LearnerKind};
use fxtrack::control::learner::AnyLearner;
use fxtrack::control::types::{Engagement, Reference, StateEstimate, StepInput, Vec3, Vec6};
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
    let mut cfg = fxtrack::params::Settings::flight().controller;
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

fn axis_config() -> ControllerConfig {
    let mut cfg = config();
    cfg.critic.basis = BasisKind::QuadraticAxis;
    cfg
}

#[test]
fn per_axis_critic_converges_to_the_per_axis_riccati_solution() {
    // The same persistent excitation and run as the 21-term test above, learned from W = 0.
    let cfg = axis_config();
    let p = riccati_by_integration(1.0, 1.0);
    let w = learn(&cfg, 0.01, 400.0, &[400.0]).pop().expect("recorded");
    assert_eq!(w.len(), 9);
    let mut worst: f64 = 0.0;
    for a in 0..3 {
        let ideal = [p[(a, a)], 2.0 * p[(a, a + 3)], p[(a + 3, a + 3)]];
        let scale = ideal.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        for (k, &pi) in ideal.iter().enumerate() {
            let wi = w[3 * a + k];
            let err = (wi - pi).abs() / pi.abs().max(0.1 * scale);
            worst = worst.max(err);
            assert!(
                err < 0.02,
                "axis {a} weight {k}: learned {wi:.5}, Riccati {pi:.5} ({:.2} %)",
                100.0 * err
            );
        }
    }
    println!(
        "per-axis critic vs Riccati: worst relative error {:.3} %",
        100.0 * worst
    );
}

/// The weights of the 21-term basis that belong to axis `a`'s three monomials.
fn axis_block_of_21(w: &[f64], a: usize) -> [f64; 3] {
    let p = Quadratic::matrix_of(w);
    [p[(a, a)], 2.0 * p[(a, a + 3)], p[(a + 3, a + 3)]]
}

#[test]
fn per_axis_and_21_term_critics_learn_identically_on_one_excited_axis() {
    // Excitation on one axis only: the 21-term critic's regressor has no cross-axis entries,
    // its M is the axis block, and both laws must step the same (warm start and from zero).
    for warm in [false, true] {
        for axis in 0..3 {
            let mut c21 = config();
            c21.critic.warm_start = warm;
            let mut c9 = axis_config();
            c9.critic.warm_start = warm;
            let mut l21 = AnyLearner::new(&c21).expect("21");
            let mut l9 = AnyLearner::new(&c9).expect("9");
            let mut worst: f64 = 0.0;
            for k in 0..5000 {
                let t = k as f64 * 0.02;
                let x = excitation(t);
                let mut e = Vec6::zeros();
                e[axis] = x[axis];
                e[axis + 3] = x[axis + 3];
                let s21 = l21.step(&e, 0.02, Engagement::Engaged, &c21).expect("21");
                let s9 = l9.step(&e, 0.02, Engagement::Engaged, &c9).expect("9");
                for a in 0..3 {
                    let b = axis_block_of_21(s21.w.as_slice(), a);
                    for (bj, wj) in b.iter().zip(&s9.w.as_slice()[3 * a..3 * a + 3]) {
                        worst = worst.max((bj - wj).abs() / (1.0 + bj.abs()));
                    }
                }
                assert!((s21.v_q - s9.v_q).amax() < 1e-9, "v_q at step {k}");
                assert!((s21.value - s9.value).abs() < 1e-9 * (1.0 + s21.value.abs()));
            }
            assert!(
                worst < 1e-9,
                "axis {axis} warm {warm}: weights differ by {worst:e}"
            );
        }
    }
}

/// A 20 s closed loop on a double integrator `v' = u + d` (explicit Euler at the control
/// step), holding the origin from `p0`: the applied commands.
fn closed_loop(cfg: ControllerConfig, p0: Vec3, d: Vec3) -> Vec<Vec3> {
    let mut ctl = Controller::new(cfg).expect("controller");
    let (mut p, mut v) = (p0, Vec3::zeros());
    let dt = 0.02;
    (0..1000)
        .map(|_| {
            let out = ctl
                .step(&StepInput {
                    state: StateEstimate { p, v },
                    reference: Reference::hold(Vec3::zeros()),
                    dt,
                    engagement: Engagement::Engaged,
                })
                .expect("step");
            p += v * dt;
            v += (out.u + d) * dt;
            out.u
        })
        .collect()
}

#[test]
fn per_axis_and_21_term_closed_loops_agree_where_they_should() {
    let flight = |basis| {
        let mut cfg = fxtrack::params::Settings::flight().controller;
        cfg.critic.basis = basis;
        cfg.critic.warm_start = true;
        cfg
    };
    let worst = |a: &[Vec3], b: &[Vec3]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).amax())
            .fold(0.0f64, f64::max)
    };
    // No learning (Y0 = 0): both policies are the Riccati feedback, on every axis at once.
    let (mut c21, mut c9) = (
        flight(BasisKind::Quadratic),
        flight(BasisKind::QuadraticAxis),
    );
    c21.critic.y0 = 0.0;
    c9.critic.y0 = 0.0;
    let p0 = Vec3::new(-5.0, 3.0, 2.0);
    let d = Vec3::new(0.5, -0.3, 0.2);
    let u21 = closed_loop(c21, p0, d);
    let u9 = closed_loop(c9, p0, d);
    let peak = u21.iter().map(|u| u.amax()).fold(0.0f64, f64::max);
    println!(
        "no learning: max |u21 - u9| = {:e} (peak |u| {peak:.2})",
        worst(&u21, &u9)
    );
    assert!(peak > 1.0, "the run must command something");
    assert!(worst(&u21, &u9) < 1e-9);
    // Learning on, one axis moved and disturbed: the decoupled case. From W = 0, so that the
    // weights do move (warm-started at P on a matched plant the Bellman residual is ~0).
    let cold = |basis| {
        let mut cfg = flight(basis);
        cfg.critic.warm_start = false;
        cfg
    };
    for axis in 0..3 {
        let mut p0 = Vec3::zeros();
        p0[axis] = 3.0;
        let mut d = Vec3::zeros();
        d[axis] = 0.5;
        let u21 = closed_loop(cold(BasisKind::Quadratic), p0, d);
        let u9 = closed_loop(cold(BasisKind::QuadraticAxis), p0, d);
        let mut frozen = cold(BasisKind::QuadraticAxis);
        frozen.critic.y0 = 0.0;
        let learned = worst(&u9, &closed_loop(frozen, p0, d));
        println!(
            "learning, axis {axis}: max |u21 - u9| = {:e}, learning moved u by {learned:.3}",
            worst(&u21, &u9)
        );
        assert!(learned > 1e-2, "the critic must learn in this run");
        assert!(worst(&u21, &u9) < 1e-9, "axis {axis}");
    }
}
