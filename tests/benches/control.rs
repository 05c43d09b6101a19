//! Criterion benches of the control core: one control step per observer and basis, the PID
//! baseline, the learning update alone, and offline simulation throughput.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use fxtrack::control::Controller;
use fxtrack::control::config::{BasisKind, ControllerConfig, Scheme};
use fxtrack::control::learner::AnyLearner;
use fxtrack::control::types::{Engagement, Reference, StateEstimate, StepInput, Vec3, Vec6};
use fxtrack::sim::{SimSpec, simulate};

fn inputs(n: usize) -> Vec<StepInput> {
    (0..n)
        .map(|k| {
            let t = k as f64 * 0.02;
            StepInput {
                state: StateEstimate {
                    p: Vec3::new(t.sin(), t.cos(), -1.0),
                    v: Vec3::new(t.cos(), -t.sin(), 0.1),
                },
                reference: Reference::hold(Vec3::zeros()),
                dt: 0.02,
                engagement: Engagement::Engaged,
            }
        })
        .collect()
}

fn control_step(c: &mut Criterion) {
    let data = inputs(1024);
    let mut group = c.benchmark_group("control_step");
    for (label, scheme, basis) in [
        (
            "afxdo-adp/quadratic",
            Scheme::AfxdoAdp,
            BasisKind::Quadratic,
        ),
        ("afxdo-adp/gaussian", Scheme::AfxdoAdp, BasisKind::Gaussian),
        ("fido-adp/quadratic", Scheme::FidoAdp, BasisKind::Quadratic),
        ("fido-adp/gaussian", Scheme::FidoAdp, BasisKind::Gaussian),
        ("eso-adp/quadratic", Scheme::EsoAdp, BasisKind::Quadratic),
        ("eso-adp/gaussian", Scheme::EsoAdp, BasisKind::Gaussian),
        ("adp2/quadratic", Scheme::Adp2, BasisKind::Quadratic),
        ("afxdo-nolearn", Scheme::AfxdoNolearn, BasisKind::Quadratic),
        ("pid", Scheme::Pid, BasisKind::Quadratic),
    ] {
        let mut cfg = ControllerConfig::flight().with_scheme(scheme);
        cfg.critic.basis = basis;
        let mut ctl = Controller::new(cfg).expect("valid config");
        let mut k = 0;
        group.bench_function(label, |b| {
            b.iter(|| {
                k = (k + 1) % data.len();
                black_box(ctl.step(black_box(&data[k])).expect("step"))
            })
        });
    }
    group.finish();
}

fn learning_update(c: &mut Criterion) {
    let mut group = c.benchmark_group("learning_update");
    for basis in [BasisKind::Quadratic, BasisKind::Gaussian] {
        let mut cfg = ControllerConfig::flight();
        cfg.critic.basis = basis;
        let mut learner = AnyLearner::new(&cfg).expect("learner");
        let mut t = 0.0f64;
        group.bench_function(format!("{basis:?}").to_lowercase(), |b| {
            b.iter(|| {
                t += 0.02;
                let e = Vec6::new(t.sin(), t.cos(), 0.3, -0.2 * t.sin(), 0.1, 0.05);
                black_box(
                    learner
                        .step(black_box(&e), 0.02, Engagement::Engaged, &cfg)
                        .expect("learn"),
                )
            })
        });
    }
    group.finish();
}

fn sim_throughput(c: &mut Criterion) {
    let mut group = c.benchmark_group("sim_paper_20s_dt1ms");
    group.sample_size(10);
    let spec = SimSpec::paper();
    group.bench_function("afxdo-adp", |b| {
        b.iter(|| black_box(simulate(&spec, Scheme::AfxdoAdp, |_| {}).expect("sim")))
    });
    group.finish();
}

criterion_group!(benches, control_step, learning_update, sim_throughput);
criterion_main!(benches);
