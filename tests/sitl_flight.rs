//! End-to-end flights of fxtrack against the SITL stub (issue: offboard flight): tracking
//! accuracy with the paper disturbance, ArduPilot GUIDED, mode refusal and retry, takeover,
//! estimate blackout, NaN estimates and the sign of vertical acceleration.

mod common;

use common::{Flight, fly};
use fxtrack::control::config::Scheme;
use fxtrack::trajectory::Trajectory;

#[test]
fn px4_paper_trajectory_pointmass_tracks_within_25_cm() {
    let run = |scheme: Scheme| {
        let mut f = Flight::new(
            &format!("paper-pointmass-{}", scheme.name()),
            Trajectory::Paper,
            Some(20.0),
            25.0,
        )
        .stub(&["--model", "pointmass", "--disturbance", "paper"]);
        f.settings.controller = f.settings.controller.with_scheme(scheme);
        fly(f)
    };
    let adp = run(Scheme::AfxdoAdp);
    let pid = run(Scheme::Pid);
    let (rms_adp, rms_pid) = (adp.rms_position(6.0, 20.0), pid.rms_position(6.0, 20.0));
    println!(
        "pointmass, paper disturbance, RMS position error 6-20 s: afxdo-adp {rms_adp:.4} m, pid {rms_pid:.4} m"
    );
    println!("latency afxdo-adp: {:?}", adp.report.latency);
    assert!(adp.report.succeeded(), "{:?}", adp.report.phases);
    assert!(rms_adp <= 0.25, "afxdo-adp RMS {rms_adp}");
    assert_eq!(adp.stub.code, Some(0));
}

#[test]
fn px4_paper_trajectory_rigidbody_tracks_within_50_cm() {
    let run = |scheme: Scheme| {
        let mut f = Flight::new(
            &format!("paper-rigidbody-{}", scheme.name()),
            Trajectory::Paper,
            Some(20.0),
            25.0,
        )
        .stub(&["--model", "rigidbody", "--disturbance", "paper"]);
        f.settings.controller = f.settings.controller.with_scheme(scheme);
        fly(f)
    };
    let adp = run(Scheme::AfxdoAdp);
    let pid = run(Scheme::Pid);
    let (rms_adp, rms_pid) = (adp.rms_position(6.0, 20.0), pid.rms_position(6.0, 20.0));
    println!(
        "rigidbody, paper disturbance, RMS position error 6-20 s: afxdo-adp {rms_adp:.4} m, pid {rms_pid:.4} m"
    );
    assert!(adp.report.succeeded(), "{:?}", adp.report.phases);
    assert!(rms_adp <= 0.5, "afxdo-adp RMS {rms_adp}");
}
