//! The controller's contract: limits are never exceeded, finite inputs give finite outputs,
//! invalid inputs are refused with the state untouched, gain changes are bumpless and
//! structural changes are refused while engaged.

use fxtrack::control::config::{ControllerConfig, Scheme};
use fxtrack::control::types::{Engagement, Reference, StateEstimate, StepInput, Vec3};
use fxtrack::control::{Controller, ControllerError, StepError};
use proptest::prelude::*;

fn input(p: Vec3, v: Vec3, r: Reference, dt: f64) -> StepInput {
    StepInput {
        state: StateEstimate { p, v },
        reference: r,
        dt,
        engagement: Engagement::Engaged,
    }
}

fn vec3(range: f64) -> impl Strategy<Value = Vec3> {
    (-range..range, -range..range, -range..range).prop_map(|(x, y, z)| Vec3::new(x, y, z))
}

fn scheme() -> impl Strategy<Value = Scheme> {
    prop::sample::select(Scheme::ALL.to_vec())
}

/// Steps `c` along a wandering random sequence of inputs.
fn drive(
    c: &mut Controller,
    steps: &[(Vec3, Vec3, Vec3, Vec3, f64)],
) -> Vec<(fxtrack::control::types::StepOutput, StepInput)> {
    let mut out = Vec::new();
    for &(p, v, rp, rv, dt) in steps {
        let inp = input(
            p,
            v,
            Reference {
                p: rp,
                v: rv,
                a: Vec3::new(0.3, -0.2, 0.1),
            },
            dt,
        );
        out.push((c.step(&inp).expect("finite input steps"), inp));
    }
    out
}

fn steps_strategy() -> impl Strategy<Value = Vec<(Vec3, Vec3, Vec3, Vec3, f64)>> {
    prop::collection::vec(
        (
            vec3(50.0),
            vec3(20.0),
            vec3(50.0),
            vec3(10.0),
            0.001..0.1f64,
        ),
        1..60,
    )
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]

    #[test]
    fn finite_inputs_give_finite_outputs(s in scheme(), steps in steps_strategy(), paper in any::<bool>()) {
        let base = if paper { ControllerConfig::paper() } else { fxtrack::params::Settings::flight().controller };
        let mut c = Controller::new(base.with_scheme(s)).expect("valid");
        for (out, _) in drive(&mut c, &steps) {
            prop_assert!(out.u.iter().chain(out.delta_hat.iter()).chain(out.v_q.iter()).all(|x| x.is_finite()));
            prop_assert!(out.lambda1.iter().chain(out.lambda2.iter()).all(|x| x.is_finite()));
            prop_assert!(out.w.as_slice().iter().all(|x| x.is_finite()) && out.cost.is_finite());
        }
    }

    #[test]
    fn limits_are_never_exceeded(s in scheme(), steps in steps_strategy()) {
        let cfg = fxtrack::params::Settings::flight().controller.with_scheme(s);
        let l = cfg.limits;
        let g = cfg.model.gravity;
        let mut c = Controller::new(cfg).expect("valid");
        let mut last: Option<Vec3> = None;
        for (out, inp) in drive(&mut c, &steps) {
            // Flight frame: NED, no drift, so u is the kinematic acceleration.
            let a = out.u;
            let up = -a.z;
            prop_assert!(up <= l.a_up_max + 1e-9 && up >= -l.a_down_max - 1e-9, "vertical {up}");
            let h = a.xy().norm();
            prop_assert!(h <= l.a_h_max + 1e-9, "horizontal {h}");
            prop_assert!((h / (g + up)).atan() <= l.tilt_max + 1e-9, "tilt");
            if let (Some(prev), true) = (last, l.jerk_max > 0.0) {
                prop_assert!((a - prev).norm() <= l.jerk_max * inp.dt + 1e-9);
            }
            last = Some(a);
        }
    }

    #[test]
    fn invalid_input_is_refused_and_changes_nothing(s in scheme(), steps in steps_strategy(), which in 0usize..6, bad in prop::sample::select(vec![f64::NAN, f64::INFINITY, f64::NEG_INFINITY])) {
        let mut c = Controller::new(fxtrack::params::Settings::flight().controller.with_scheme(s)).expect("valid");
        drive(&mut c, &steps);
        let twin = c.clone();
        let (p, v, rp, rv, dt) = steps[0];
        let mut inp = input(p, v, Reference { p: rp, v: rv, a: Vec3::zeros() }, dt);
        match which {
            0 => inp.state.p.x = bad,
            1 => inp.state.v.y = bad,
            2 => inp.reference.p.z = bad,
            3 => inp.reference.v.x = bad,
            4 => inp.reference.a.y = bad,
            _ => inp.dt = bad,
        }
        let err = c.step(&inp).expect_err("refused");
        let is_input_error = matches!(err, StepError::NonFiniteInput { .. } | StepError::InvalidDt { .. });
        prop_assert!(is_input_error, "{err}");
        // Unchanged: the next valid step is bit-identical to the twin's.
        let good = input(p, v, Reference { p: rp, v: rv, a: Vec3::zeros() }, dt);
        let mut twin = twin;
        prop_assert_eq!(c.step(&good).expect("valid"), twin.step(&good).expect("valid"));
    }
}

#[test]
fn invalid_dt_is_refused() {
    let mut c = Controller::new(fxtrack::params::Settings::flight().controller).expect("valid");
    let r = Reference::hold(Vec3::zeros());
    for dt in [0.0, -0.01, 0.6, f64::NAN] {
        assert!(
            matches!(
                c.step(&input(Vec3::zeros(), Vec3::zeros(), r, dt)),
                Err(StepError::InvalidDt { .. })
            ),
            "dt {dt}"
        );
    }
}

#[test]
fn identical_inputs_give_bit_identical_outputs() {
    let run = || {
        let mut c = Controller::new(ControllerConfig::paper()).expect("valid");
        (0..2000)
            .map(|k| {
                let t = k as f64 * 0.001;
                let x = StateEstimate {
                    p: Vec3::new(t.sin(), 0.5 * t, -t.cos()),
                    v: Vec3::new(t.cos(), 0.5, t.sin()),
                };
                let inp = StepInput {
                    state: x,
                    reference: Reference::hold(Vec3::zeros()),
                    dt: 0.001,
                    engagement: Engagement::Engaged,
                };
                c.step(&inp).expect("step")
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(run(), run());
}

#[test]
fn gain_change_is_bumpless() {
    // With the learner off, the output after a K_v change differs from the unchanged twin
    // by exactly what the new gain implies: -dK_v e_v. Observer state survives. (Limits
    // off: they would clip the difference.)
    let mut cfg = fxtrack::params::Settings::flight()
        .controller
        .with_scheme(Scheme::AfxdoNolearn);
    cfg.limits.enabled = false;
    let mut a = Controller::new(cfg).expect("valid");
    let ramp = |k: usize| {
        let t = k as f64 * 0.02;
        input(
            Vec3::new(0.1 * t, -0.2, 0.05),
            Vec3::new(0.3, 0.1 * t.sin(), -0.1),
            Reference::hold(Vec3::zeros()),
            0.02,
        )
    };
    for k in 0..100 {
        a.step(&ramp(k)).expect("step");
    }
    let mut b = a.clone();
    let mut new = cfg;
    new.feedforward.kv *= 1.5;
    let re = b
        .update_config(new, Engagement::Engaged)
        .expect("gains may change in flight");
    assert_eq!(re, Default::default(), "nothing re-initialised");
    let (oa, ob) = (
        a.step(&ramp(100)).expect("a"),
        b.step(&ramp(100)).expect("b"),
    );
    let ev = Vec3::new(oa.e[3], oa.e[4], oa.e[5]);
    let expected = -0.5 * cfg.feedforward.kv.component_mul(&ev);
    assert!(
        ((ob.u - oa.u) - expected).norm() < 1e-12,
        "jump {:?} vs {:?}",
        ob.u - oa.u,
        expected
    );
    assert_eq!(oa.delta_hat, ob.delta_hat);

    // With the learner on, the critic state survives too. A new k1 changes e^ and so the
    // next Delta^ step, which is bounded by one step's slew dt (k2 + lambda_max); the new
    // learning rate changes the weights by a small amount.
    let mut cfg = fxtrack::params::Settings::flight().controller;
    cfg.limits.enabled = false;
    let mut a = Controller::new(cfg).expect("valid");
    for k in 0..100 {
        a.step(&ramp(k)).expect("step");
    }
    let mut b = a.clone();
    let mut new = cfg;
    new.critic.y0 *= 2.0;
    new.observer.k1 *= 2.0;
    b.update_config(new, Engagement::Engaged).expect("gains");
    let (oa, ob) = (
        a.step(&ramp(100)).expect("a"),
        b.step(&ramp(100)).expect("b"),
    );
    let bound = 0.02 * (new.observer.k2 + 0.1) * 3f64.sqrt() + 0.01;
    assert!(
        (ob.u - oa.u).norm() < bound,
        "{:?} vs bound {bound}",
        ob.u - oa.u
    );
}

#[test]
fn structural_change_refused_while_engaged() {
    let cfg = fxtrack::params::Settings::flight().controller;
    let mut c = Controller::new(cfg).expect("valid");
    for s in [Scheme::Pid, Scheme::EsoAdp, Scheme::Adp2] {
        let err = c
            .update_config(cfg.with_scheme(s), Engagement::Engaged)
            .expect_err("refused");
        assert!(
            matches!(err, ControllerError::StructuralWhileEngaged { .. }),
            "{err}"
        );
    }
    let mut basis = cfg;
    basis.critic.basis = fxtrack::control::config::BasisKind::Gaussian;
    assert!(c.update_config(basis, Engagement::Engaged).is_err());
    // Allowed when not in control, and it re-initialises deliberately.
    let re = c
        .update_config(cfg.with_scheme(Scheme::EsoAdp), Engagement::Frozen)
        .expect("allowed");
    assert!(re.observer && !re.learner && !re.law);
    let re = c
        .update_config(basis.with_scheme(Scheme::EsoAdp), Engagement::Frozen)
        .expect("allowed");
    assert!(re.learner);
    let re = c
        .update_config(cfg.with_scheme(Scheme::Pid), Engagement::Frozen)
        .expect("allowed");
    assert!(re.law);
}

#[test]
fn frozen_does_not_adapt() {
    let cfg = fxtrack::params::Settings::flight().controller;
    let mut c = Controller::new(cfg).expect("valid");
    let x = |k: usize| {
        input(
            Vec3::new(1.0, -1.0, 0.5),
            Vec3::new(0.2 * (k as f64).sin(), 0.0, 0.0),
            Reference::hold(Vec3::zeros()),
            0.02,
        )
    };
    let mut last = None;
    for k in 0..50 {
        let mut inp = x(k);
        inp.engagement = Engagement::Frozen;
        let out = c.step(&inp).expect("step");
        if let Some((w, l1, d)) = last {
            assert_eq!(out.w, w);
            assert_eq!(out.lambda1, l1);
            assert_eq!(out.delta_hat, d);
        }
        assert_eq!(out.cost, 0.0, "no cost accrues while frozen");
        last = Some((out.w, out.lambda1, out.delta_hat));
    }
}

/// Replaying a flight flown by someone else: a vehicle `v' = a + d` driven by an external
/// command `a` (not fxtrack's) with a constant disturbance `d`. Open loop with the recorded
/// command, the observers estimate `d`; fed their own (unflown) output instead, they cannot.
#[test]
fn open_loop_steps_estimate_the_disturbance_of_a_flight_flown_by_another_controller() {
    let d = Vec3::new(0.8, -0.5, 0.3);
    let dt = 0.02;
    for scheme in [Scheme::KfAdp, Scheme::AfxdoAdp, Scheme::EsoAdp] {
        let mut cfg = fxtrack::params::Settings::flight()
            .controller
            .with_scheme(scheme);
        // The flown vehicle has no lag: the recorded command is what it flew.
        cfg.observer.kf_act_lag = 0.0;
        let mut open = Controller::new(cfg).expect("valid");
        let mut own = Controller::new(cfg).expect("valid");
        let (mut p, mut v) = (Vec3::zeros(), Vec3::zeros());
        let (mut est_open, mut est_own) = (Vec3::zeros(), Vec3::zeros());
        for k in 0..1500 {
            let t = k as f64 * dt;
            // Another controller's command: a PD on hold plus a wobble, not cancelling d.
            let a = -1.5 * p - 1.2 * v + Vec3::new((0.7 * t).sin(), 0.0, (0.3 * t).cos()) * 0.5;
            let inp = input(p, v, Reference::hold(Vec3::zeros()), dt);
            est_open = open.step_open_loop(&inp, &a).expect("finite").delta_hat;
            est_own = own.step(&inp).expect("finite").delta_hat;
            let acc = a + d;
            p += v * dt + acc * (0.5 * dt * dt);
            v += acc * dt;
        }
        assert!(
            (est_open - d).norm() < 0.05,
            "{}: open loop {est_open:?} vs {d:?}",
            scheme.name()
        );
        assert!(
            (est_own - d).norm() > 0.3,
            "{}: own output {est_own:?}",
            scheme.name()
        );
    }
}

#[test]
fn open_loop_refuses_a_non_finite_applied_command() {
    let mut c = Controller::new(fxtrack::params::Settings::flight().controller).expect("valid");
    let inp = input(
        Vec3::zeros(),
        Vec3::zeros(),
        Reference::hold(Vec3::zeros()),
        0.02,
    );
    let err = c
        .step_open_loop(&inp, &Vec3::new(f64::NAN, 0.0, 0.0))
        .expect_err("NaN applied");
    assert!(matches!(err, StepError::NonFiniteInput { .. }), "{err}");
}
