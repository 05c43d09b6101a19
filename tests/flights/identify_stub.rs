//! `fxtrack identify`'s fit (the pure [`fxtrack::sim::identify`]) on a stub flight whose
//! actuation is known (issue 22): the PX4 personality on the point mass answers an
//! acceleration setpoint as PX4 SIH does, horizontally after a 0.12 s dead time then with a
//! 0.06 s lag, vertically with the lag alone, with gain 1 and no rate limit, inside the tilt
//! limit. The fit measures the applied acceleration from the stub's truth (true position
//! less the true disturbance) and must find: delay + lag within 0.12-0.18 s horizontally,
//! gain within 5 % of 1, no rate limit, and a residual under 5 % of the signal; vertically a
//! dead time under 0.04 s, from a fit good enough for `identify` to write it
//! (`FXT_KF_ACT_DLY_Z`: residual at most 50 %); on the estimate's velocity with white noise
//! of 0.05 m/s, the estimate noise within 30 % of it.

use crate::common::{Flight, fly};
use fxtrack::control::config::Scheme;
use fxtrack::sim::identify::{self, Options, Sample, Series};
use fxtrack::trajectory::Trajectory;

fn samples(o: &crate::common::Outcome, truth: bool) -> Vec<Sample> {
    let arr = |v: &fxtrack::control::types::Vec3| [v[0], v[1], v[2]];
    o.records
        .iter()
        .filter(|r| r.phase == "tracking")
        .filter_map(|r| {
            Some((
                r.vehicle_time?,
                arr(&r.output.u),
                arr(&r.state.p),
                arr(&r.state.v),
                if truth {
                    Some(arr(r.p_true.as_ref()?))
                } else {
                    None
                },
                if truth {
                    Some(arr(r.delta_true.as_ref()?))
                } else {
                    None
                },
            ))
        })
        .collect()
}

#[test]
fn identify_recovers_the_px4_stubs_known_actuation() {
    let mut f = Flight::new("identify-px4", Trajectory::Paper, Some(20.0), 25.0).stub(&[
        "--model",
        "pointmass",
        "--disturbance",
        "paper",
        "--vel-noise",
        "0.05",
        "--seed",
        "5",
    ]);
    f.settings.controller = f.settings.controller.with_scheme(Scheme::Pid);
    let o = fly(f);
    assert!(o.report.succeeded(), "{:?}", o.report.phases);
    let s = Series::resample(&samples(&o, true)).expect("resample");
    let fit = identify::identify(&s, &Options::default()).expect("fit");
    let h = fit.horizontal;
    println!("PX4 stub, truth: {h:?}");
    assert!(fit.disturbance_removed);
    assert!((0.12..=0.18).contains(&(h.delay + h.lag)), "{h:?}");
    assert_eq!(h.jerk, None, "{h:?}");
    for g in h.gain {
        assert!((g - 1.0).abs() <= 0.05, "{h:?}");
    }
    assert!(h.relative() < 0.05, "{h:?}");
    let z = fit.axes[2];
    println!("PX4 stub, truth, vertical: {z:?}");
    assert!(z.delay < 0.04, "{z:?}");
    assert!(z.rms <= 0.5 * z.signal_rms, "{z:?}");
    // From the noisy estimate alone: the velocity noise is found.
    let s = Series::resample(&samples(&o, false)).expect("resample");
    let fit = identify::identify(&s, &Options::default()).expect("fit");
    println!(
        "PX4 stub, estimate: {:?}, vel sd {}",
        fit.horizontal, fit.vel_sd
    );
    assert!((fit.vel_sd - 0.05).abs() <= 0.3 * 0.05, "{}", fit.vel_sd);
}
