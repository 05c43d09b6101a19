//! Observers on known signals: AFXDO, FIDO and ESO track a sinusoidal disturbance; the
//! settling time for initial estimates 0, 5, 20 and 50 is measured and reported; bounded
//! gains keep the discrete estimate accurate.

use fxtrack::control::config::{ControllerConfig, ObserverKind};
use fxtrack::control::observer::{DisturbanceObserver, Observer};
use fxtrack::control::types::{Engagement, Vec6};

/// The disturbance on every velocity channel, m/s^2 (max |d| = 1.5).
fn d(t: f64) -> f64 {
    (2.0 * t).sin() + 0.5 * (5.0 * t).cos()
}

/// The error it produces with no control: `e_v' = d`, `e_p' = e_v`, from rest.
fn e(t: f64) -> Vec6 {
    let ev = (1.0 - (2.0 * t).cos()) / 2.0 + 0.1 * (5.0 * t).sin();
    let ep = t / 2.0 - (2.0 * t).sin() / 4.0 + 0.02 * (1.0 - (5.0 * t).cos());
    Vec6::new(ep, ep, ep, ev, ev, ev)
}

/// Runs an observer for `duration` s at `dt`; returns the settle time of `d - dhat` against
/// 5 % of max |d| (spec definition: first time after which it stays in the band; `None` if
/// it leaves the band in the last 2 s) and the largest error over the last 5 s.
fn run(kind: ObserverKind, dhat0: f64, dt: f64, duration: f64) -> (Option<f64>, f64) {
    let mut gains = ControllerConfig::paper().observer;
    gains.kind = kind;
    gains.dhat0 = dhat0;
    let mut obs = Observer::new(&gains);
    let band = 0.05 * 1.5;
    let steps = (duration / dt).round() as usize;
    let mut last_out = None;
    let mut tail_max: f64 = 0.0;
    for k in 0..=steps {
        let t = k as f64 * dt;
        let out = obs.update(&e(t), dt, Engagement::Engaged, &gains);
        // Known part of the error dynamics: the velocity rows feed the position rows.
        let ev = e(t);
        obs.set_known_dynamics(&Vec6::new(ev[3], ev[4], ev[5], 0.0, 0.0, 0.0));
        let err = (d(t) - out.delta_hat[3]).abs();
        if err >= band {
            last_out = Some(t);
        }
        if t >= duration - 5.0 {
            tail_max = tail_max.max(err);
        }
    }
    let settle = match last_out {
        None => Some(0.0),
        Some(t) if t + dt > duration - 2.0 => None,
        Some(t) => Some(t + dt),
    };
    (settle, tail_max)
}

#[test]
fn afxdo_and_fido_track_a_sinusoid() {
    // dt = 0.1 ms approximates the continuous-time law the paper analyses.
    for (kind, tail_bound) in [
        (ObserverKind::Afxdo, 0.075),
        (ObserverKind::Fido, 0.075),
        (ObserverKind::Eso, 1.0),
    ] {
        let (settle, tail) = run(kind, 0.0, 1e-4, 20.0);
        println!("{kind:?}: settle {settle:?} s, max |d - dhat| over the last 5 s = {tail:.4}");
        assert!(tail < tail_bound, "{kind:?} tail error {tail}");
        if kind != ObserverKind::Eso {
            // The linear ESO (w0 = 8) lags the 5 rad/s component too much to enter a 5 %
            // band; the sliding-mode observers settle almost at once.
            let settle = settle.expect("settles");
            assert!(settle < 0.5, "{kind:?} settles in {settle} s");
        }
    }
}

#[test]
fn settling_time_versus_initial_estimate() {
    // Reported, not assumed constant. The paper claims AFXDO settles in a fixed time
    // independent of the initial estimate. As printed with r = 1, |h~|^chi = 1, so
    // Delta^ slews at exactly k2 + lambda2 per second whatever the exponent: the settle
    // time grows with the initial error, and AFXDO and FIDO differ only in e~.
    let gains = ControllerConfig::paper().observer;
    let mut table = Vec::new();
    for dhat0 in [0.0, 5.0, 20.0, 50.0] {
        let (afxdo, _) = run(ObserverKind::Afxdo, dhat0, 1e-4, 20.0);
        let (fido, _) = run(ObserverKind::Fido, dhat0, 1e-4, 20.0);
        let (afxdo_ms, _) = run(ObserverKind::Afxdo, dhat0, 1e-3, 20.0);
        println!(
            "dhat0 = {dhat0:>4}: AFXDO settles at {afxdo:?} s, FIDO at {fido:?} s (dt = 0.1 ms); AFXDO at dt = 1 ms: {afxdo_ms:?}"
        );
        table.push((dhat0, afxdo, fido));
    }
    // Within the paper's theoretical 17/3 s from the moderate starts.
    for &(dhat0, afxdo, fido) in &table[..3] {
        for (name, t) in [("AFXDO", afxdo), ("FIDO", fido)] {
            let t = t.unwrap_or(f64::INFINITY);
            assert!(
                t <= 17.0 / 3.0,
                "{name} from dhat0 = {dhat0} settles at {t} s"
            );
        }
    }
    // The slew bound of the printed law: no faster than (|dhat0| - max|d|) / (k2 + lambda2),
    // with lambda2 < 0.3 over this run.
    for &(dhat0, afxdo, _) in &table {
        let lower = (dhat0 - 1.5_f64).max(0.0) / (gains.k2 + 0.3);
        assert!(
            afxdo.unwrap_or(f64::INFINITY) >= lower,
            "dhat0 = {dhat0}: {afxdo:?} beats the slew bound {lower}"
        );
    }
    // Settling grows with the initial error (the fixed-time claim does not hold).
    let s5 = table[1].1.unwrap_or(f64::INFINITY);
    let s20 = table[2].1.unwrap_or(f64::INFINITY);
    assert!(s20 > s5, "settle from 20 ({s20}) vs from 5 ({s5})");
}

#[test]
fn bounded_gains_keep_the_discrete_estimate_accurate() {
    // At dt = 1 ms the printed gains grow without bound (mu > 0) and lambda1 h~ opens a
    // dead zone of width ~lambda1 r around e~ = 0, in which Delta^ stops correcting: the
    // error widens over the run. Bounding lambda keeps it small.
    let (_, unbounded) = run(ObserverKind::Afxdo, 0.0, 1e-3, 20.0);
    let mut gains = ControllerConfig::paper().observer;
    gains.lambda_max = Some(0.01);
    let mut obs = Observer::new(&gains);
    let mut bounded: f64 = 0.0;
    for k in 0..=20_000 {
        let t = k as f64 * 1e-3;
        let out = obs.update(&e(t), 1e-3, Engagement::Engaged, &gains);
        let ev = e(t);
        obs.set_known_dynamics(&Vec6::new(ev[3], ev[4], ev[5], 0.0, 0.0, 0.0));
        if t >= 15.0 {
            bounded = bounded.max((d(t) - out.delta_hat[3]).abs());
        }
    }
    println!(
        "dt = 1 ms, last 5 s: max error {unbounded:.4} unbounded vs {bounded:.4} with lambda <= 0.01"
    );
    assert!(bounded < 0.04, "{bounded}");
    assert!(
        bounded < 0.5 * unbounded,
        "bounding must help: {bounded} vs {unbounded}"
    );
}

#[test]
fn flight_rate_tracking_with_flight_defaults() {
    // At 50 Hz with the flight hardening (k2 = 5, eps = 0.003, bounded gains) the estimate
    // still settles and stays within 10 % of the disturbance amplitude.
    let mut gains = fxtrack::params::Settings::flight().controller.observer;
    gains.kind = ObserverKind::Afxdo;
    let mut obs = Observer::new(&gains);
    let dt = 0.02;
    let mut worst: f64 = 0.0;
    for k in 0..=1000 {
        let t = k as f64 * dt;
        let out = obs.update(&e(t), dt, Engagement::Engaged, &gains);
        let ev = e(t);
        obs.set_known_dynamics(&Vec6::new(ev[3], ev[4], ev[5], 0.0, 0.0, 0.0));
        if t > 5.0 {
            worst = worst.max((d(t) - out.delta_hat[3]).abs());
        }
    }
    println!("50 Hz flight defaults: max |d - dhat| after 5 s = {worst:.4}");
    // The disturbance changes at up to 4.5 m/s^3 against a slew of k2 = 5: within 13 %.
    assert!(worst < 0.2, "{worst}");
}
