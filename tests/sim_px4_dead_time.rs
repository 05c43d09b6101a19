//! PX4's actuation dead time in the offline simulator: a vehicle that answers a setpoint
//! 0.12 s late and then with a 0.06 s lag, with SIH's linear drag (1/s), as fitted to the PX4
//! SIH step and chirp recordings in tests/fixtures/real-traces/px4. Modelled as a 0.15 s lag
//! alone (the PX4 default before), the loop oscillates at about 1.3 Hz, as it did on PX4
//! SIH; with the dead time modelled (the PX4 profile now) it does not, and it tracks. On an
//! estimate whose velocity carries a wandering bias (as PX4 SIH's EKF2 does), the adaptive
//! noise model halves the error the fixed one leaves.

use fxtrack::control::config::Scheme;
use fxtrack::params::{Settings, profile};
use std::sync::Arc;

use fxtrack::control::types::Vec3;
use fxtrack::sim::recorded::EstimateError;
use fxtrack::sim::{SimSpec, realism::Realism, run};
use fxtrack::trajectory::Trajectory;
use fxtrack::trajectory_config::TrajectoryConfig;

/// The true RMS position error over 6-40 s and the command's step-to-step RMS change (the
/// simulator's "command smoothness", m/s^2 per step) of the figure-8 on the PX4-like vehicle.
fn fly(settings: &Settings) -> (f64, f64) {
    fly_on(settings, None)
}

/// [`fly`] with a recorded estimate error added to every estimate.
fn fly_on(settings: &Settings, est_error: Option<Arc<EstimateError>>) -> (f64, f64) {
    let mut spec = SimSpec::flight(settings.controller);
    spec.trajectory = Trajectory::from_spec("figure8", &TrajectoryConfig::default())
        .expect("figure8")
        .0;
    spec.dt = 0.002;
    spec.duration = 40.0;
    spec.true_rms_window = (6.0, 40.0);
    let mut r = Realism::default();
    for (k, v) in [
        ("rate", "50"),
        ("lag", "0.06"),
        // The setpoint's horizontal part acts 0.12 s after it arrives.
        ("dead-time-xy", "0.12"),
        ("drag", "1"),
        ("force", "off"),
    ] {
        r.set(k, v).expect(k);
    }
    spec.realism = r;
    spec.est_error = est_error;
    let cfg = spec.controller.with_scheme(Scheme::KfAdp);
    let out = run(&spec, &cfg, None).expect("the simulation runs");
    (out.truth.rms_pos_true, out.truth.du_rms)
}

#[test]
fn px4_s_dead_time_modelled_stops_the_oscillation_a_lag_alone_causes() {
    let flight = Settings::flight();
    let (px4, changed) = profile::apply(&flight, profile::PX4, &[]);
    assert!(
        changed.iter().any(|(id, _)| *id == "FXT_KF_ACT_DELAY"),
        "{changed:?}"
    );
    let (rms_px4, du_px4) = fly(&px4);

    // The former PX4 default: the response as a 0.15 s lag, no dead time.
    let mut lag_only = flight;
    lag_only.controller.observer.kf_act_lag = 0.15;
    let (rms_lag, du_lag) = fly(&lag_only);
    println!(
        "dead time modelled: {rms_px4:.4} m, du {du_px4:.4}; lag only: {rms_lag:.4} m, du {du_lag:.4}"
    );

    // Measured: lag only 0.058 m with du 0.42 m/s^2 per step (a 1.3 Hz oscillation of
    // about 2.5 m/s^2); modelled 0.013 m with du 0.030 (the figure's own command changes).
    assert!(
        du_lag > 0.2,
        "the lag-only model no longer oscillates: {du_lag}"
    );
    assert!(
        du_px4 < 0.05,
        "oscillating with the dead time modelled: {du_px4}"
    );
    assert!(rms_px4 < 0.025, "tracking {rms_px4}");
    assert!(rms_px4 < 0.5 * rms_lag, "{rms_px4} vs {rms_lag}");
}

#[test]
fn the_reference_is_previewed_by_the_dead_time_not_left_behind() {
    // The same dead time told to the filter as an estimate delay (FXT_KF_DELAY) keeps the
    // loop calm but compares the state at the time the command acts with the reference of
    // now: the vehicle trails the figure by the dead time (about v * 0.12 s).
    let flight = Settings::flight();
    let (px4, _) = profile::apply(&flight, profile::PX4, &[]);
    let mut as_estimate_delay = px4;
    as_estimate_delay.controller.observer.kf_delay = px4.controller.observer.kf_act_delay;
    as_estimate_delay.controller.observer.kf_act_delay = 0.0;
    let (rms_preview, _) = fly(&px4);
    let (rms_behind, du) = fly(&as_estimate_delay);
    println!("previewed {rms_preview:.4} m; as an estimate delay {rms_behind:.4} m");
    assert!(du < 0.05, "{du}");
    assert!(
        rms_preview < 0.4 * rms_behind,
        "{rms_preview} vs {rms_behind}"
    );
}

#[test]
fn a_velocity_bias_in_the_estimate_moves_the_noise_model_and_halves_the_error() {
    // PX4 SIH's EKF2 velocity disagrees with its own position by 0.2-0.3 m/s for tens of
    // seconds: here 0.25 m/s on x flipping every 8 s, 0.15 m/s on y every 5 s, no position
    // error at all.
    let samples: Vec<_> = (0..=2000)
        .map(|k| {
            let t = k as f64 * 0.02;
            let sx = if ((t / 8.0) as u64).is_multiple_of(2) {
                1.0
            } else {
                -1.0
            };
            let sy = if ((t / 5.0) as u64).is_multiple_of(2) {
                1.0
            } else {
                -1.0
            };
            (t, Vec3::zeros(), Vec3::new(0.25 * sx, 0.15 * sy, 0.0))
        })
        .collect();
    let bias = Arc::new(EstimateError::from_samples(&samples).expect("a recording"));
    let (px4, _) = profile::apply(&Settings::flight(), profile::PX4, &[]);
    assert!(px4.controller.observer.kf_adapt);
    let mut fixed = px4;
    fixed.controller.observer.kf_adapt = false;
    let (rms_adapt, du_adapt) = fly_on(&px4, Some(bias.clone()));
    let (rms_fixed, du_fixed) = fly_on(&fixed, Some(bias));
    println!("adaptive {rms_adapt:.4} m du {du_adapt:.4}; fixed {rms_fixed:.4} m du {du_fixed:.4}");
    // Measured: adaptive 0.204 m, du 0.049; fixed 0.432 m, du 0.136.
    assert!(rms_adapt < 0.6 * rms_fixed, "{rms_adapt} vs {rms_fixed}");
    assert!(du_adapt < 0.5 * du_fixed, "{du_adapt} vs {du_fixed}");
}

/// The true RMS error of each axis over 6-20 s of the paper scenario on the stub's PX4
/// response (0.12 s dead time then 0.06 s lag horizontally, the lag alone vertically).
fn paper_axes(settings: &Settings) -> Vec3 {
    let mut spec = SimSpec::flight(settings.controller);
    spec.duration = 20.0;
    let mut r = Realism::default();
    for (k, v) in [("rate", "50"), ("lag", "0.06"), ("dead-time-xy", "0.12")] {
        r.set(k, v).expect(k);
    }
    spec.realism = r;
    let cfg = spec.controller.with_scheme(Scheme::KfAdp);
    let (mut sq, mut n) = (Vec3::zeros(), 0);
    run(
        &spec,
        &cfg,
        Some(&mut |rec: &fxtrack::flightlog::LogRecord| {
            if (6.0..=20.0).contains(&rec.t) {
                let e = rec.state.p - rec.reference.p;
                sq += e.component_mul(&e);
                n += 1;
            }
        }),
    )
    .expect("the simulation runs");
    (sq / n as f64).map(f64::sqrt)
}

#[test]
fn thrust_is_not_given_the_horizontal_dead_time() {
    // PX4 SIH's vertical response has no dead time (thrust needs no tilt first): the PX4
    // profile leaves FXT_KF_ACT_DLY_Z at 0. Before it had its own parameter, the vertical
    // axis was predicted over the horizontal 0.12 s and tracked worse.
    let (px4, _) = profile::apply(&Settings::flight(), profile::PX4, &[]);
    assert_eq!(px4.controller.observer.kf_act_delay_z, 0.0);
    let split = paper_axes(&px4);
    let mut same = px4;
    same.controller.observer.kf_act_delay_z = same.controller.observer.kf_act_delay;
    let shared = paper_axes(&same);
    println!(
        "vertical error: own dead time {:.4} m, the horizontal one {:.4} m; horizontal {:.4} / {:.4} m",
        split.z, shared.z, split.x, shared.x
    );
    // Measured: 0.0135 against 0.0241 m; x unchanged (0.0499 m).
    assert!(split.z < 0.7 * shared.z, "{split:?} vs {shared:?}");
    assert!((split.x - shared.x).abs() < 1e-9, "{split:?} vs {shared:?}");
}
