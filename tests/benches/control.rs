//! Criterion benches of the control core: one control step per observer and basis, the PID
//! baseline, the learning update alone (learner step, and the critic's weight law without
//! the basis), and offline simulation throughput (the paper's 20 s scenario at dt = 1 ms).
//!
//! `cargo bench --bench control -- --noplot`; `sitl/bench/bench_all.py` runs it and reads the
//! medians from `target/criterion/<group>/<case>/new/estimates.json`. The same cases are
//! counted in instructions by `tests/benches/instructions.rs` under callgrind.

mod cases;

use std::hint::black_box;

use criterion::{Criterion, SamplingMode, Throughput, criterion_group, criterion_main};
use fxtrack::control::config::Scheme;
use fxtrack::control::learner::{AnyLearner, FilteredCritic, LearningLaw};
use fxtrack::control::types::Engagement;
use fxtrack::sim::run;
use nalgebra::SVector;

fn control_step(c: &mut Criterion) {
    let data = cases::inputs(cases::RING);
    let mut group = c.benchmark_group("control_step");
    for (label, scheme, basis) in cases::STEP_CASES {
        let mut ctl = cases::controller(scheme, basis);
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
    for (label, basis) in cases::BASES {
        let mut cfg = cases::flight_config();
        cfg.critic.basis = basis;
        let mut learner = AnyLearner::new(&cfg).expect("learner");
        let errors: Vec<_> = (0..cases::RING).map(cases::learner_error).collect();
        let mut k = 0;
        group.bench_function(label, |b| {
            b.iter(|| {
                k = (k + 1) % errors.len();
                black_box(
                    learner
                        .step(black_box(&errors[k]), cases::DT, Engagement::Engaged, &cfg)
                        .expect("learn"),
                )
            })
        });
    }
    group.finish();
}

/// The critic's weight law alone (filters, implicit Cholesky step, commit), without the
/// basis evaluation: the part of the learning update that grows with `P^3`.
fn critic_law<const P: usize>(c: &mut Criterion, label: &str) {
    let cfg = cases::flight_config();
    let data = cases::regressors::<P>(cases::RING);
    let mut law = FilteredCritic::<P>::new(SVector::zeros());
    let mut k = 0;
    c.benchmark_group("critic_law").bench_function(label, |b| {
        b.iter(|| {
            k = (k + 1) % data.len();
            let (phi, e2) = &data[k];
            let u = law
                .propose(black_box(phi), *e2, *e2, cases::DT, &cfg.critic)
                .expect("spd");
            law.commit(&u);
            black_box(law.critic_weights()[0])
        })
    });
}

fn critic_laws(c: &mut Criterion) {
    critic_law::<21>(c, "quadratic21");
    critic_law::<15>(c, "gaussian15");
}

fn sim_throughput(c: &mut Criterion) {
    let mut group = c.benchmark_group("sim_20s_dt1ms");
    // A run takes tenths of a second: flat sampling (the same iteration count per sample)
    // keeps ten samples at ten runs instead of linear sampling's 55.
    group.sampling_mode(SamplingMode::Flat);
    group.sample_size(10);
    for preset in cases::SIM_PRESETS {
        let spec = cases::sim_spec(preset, 20.0).expect("known preset");
        // One element = one simulated step: criterion's elements/s / 1000 is the
        // simulated seconds per wall second.
        group.throughput(Throughput::Elements(
            (spec.duration / spec.dt).round() as u64 + 1,
        ));
        // The flight default (kf-adp) on the flight preset; the paper's scheme and the PID on
        // both.
        let schemes: &[Scheme] = if preset == "flight" {
            &[Scheme::KfAdp, Scheme::AfxdoAdp, Scheme::Pid]
        } else {
            &[Scheme::AfxdoAdp, Scheme::Pid]
        };
        // As `fxtrack sim` without a log, `sweep` and `tune` run it: no sink, so no log
        // record is built.
        for &scheme in schemes {
            let cfg = spec.controller.with_scheme(scheme);
            group.bench_function(format!("{preset}/{}", scheme.name()), |b| {
                b.iter(|| black_box(run(&spec, &cfg, None).expect("sim")))
            });
        }
    }
    group.finish();
}

criterion_group!(
    benches,
    control_step,
    learning_update,
    critic_laws,
    sim_throughput
);
criterion_main!(benches);
