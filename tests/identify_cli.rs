//! `fxtrack identify` (issue 22) on a real ArduCopter SITL flight: 20 s of fxtrack's own log
//! of the flight default oscillating on ArduCopter (tests/fixtures/real-ardupilot/flight-a.csv,
//! see its README). ArduCopter shapes the command with PSC_JERK_XY = 5 m/s^3 (a 2-D vector
//! limit at 400 Hz) and its attitude controller follows with ATC_INPUT_TC = 0.15 s.
//!
//! What the excerpt supports: the commands change far faster than 5 m/s^3, so the limiter
//! binds in almost every sample and the applied acceleration ramps from one turn to the
//! next; that fixes the rate limit of the applied acceleration (`K J`, asserted within
//! 4-6 m/s^3) but not the gain and the limit apart. Delay and lag trade against each other
//! along those ramps; their sum is asserted within 0.12-0.25 s (0.15 s input shaping plus the
//! rate loops and the estimate's latency) and the lag within 0.05-0.25 s. The written file
//! must load as fxtrack's own parameter file. (The gentle flights c and g of the same
//! recording are not used: their commands rarely exceed the limit and the applied
//! acceleration, 0.2 m/s^2 RMS, is dominated by what the model does not hold, so no limit is
//! identified there; `fxtrack identify` says so.)

use std::path::PathBuf;
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn scratch(name: &str) -> PathBuf {
    let dir = root()
        .join("target")
        .join("test-scratch")
        .join(format!("identify-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

/// `ID = value` lines of a parameter file.
fn values(text: &str) -> Vec<(String, f64)> {
    text.lines()
        .filter(|l| !l.starts_with('#') && l.contains('='))
        .map(|l| {
            let (k, v) = l.split_once('=').expect("=");
            (k.trim().to_string(), v.trim().parse().expect("a number"))
        })
        .collect()
}

fn get(v: &[(String, f64)], id: &str) -> f64 {
    v.iter()
        .find(|(k, _)| k == id)
        .unwrap_or_else(|| panic!("{id} not written: {v:?}"))
        .1
}

#[test]
fn identify_finds_arducopters_jerk_limit_and_lag_on_the_real_flight() {
    let dir = scratch("real");
    let out = dir.join("identified.toml");
    let log = root().join("tests/fixtures/real-ardupilot/flight-a.csv");
    let started = std::time::Instant::now();
    let run = Command::new(env!("CARGO_BIN_EXE_fxtrack"))
        .args(["identify", log.to_str().expect("path"), "--out"])
        .arg(&out)
        .output()
        .expect("run fxtrack");
    let took = started.elapsed();
    let stdout = String::from_utf8_lossy(&run.stdout);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stdout}\n{stderr}");
    println!("{stdout}");
    assert!(stdout.contains("xy "), "{stdout}");
    assert!(stdout.contains("estimate noise"), "{stdout}");
    let text = std::fs::read_to_string(&out).expect("parameter file");
    let v = values(&text);
    // FXT_LIM_JERK = K J x 0.8 (the default margin).
    let kj = get(&v, "FXT_LIM_JERK") / 0.8;
    assert!((4.0..=6.0).contains(&kj), "K J = {kj}\n{stdout}");
    let lag = get(&v, "FXT_KF_ACT_LAG");
    let delay = get(&v, "FXT_KF_ACT_DELAY");
    assert!((0.05..=0.25).contains(&lag), "lag {lag}\n{stdout}");
    assert!(
        (0.12..=0.25).contains(&(lag + delay)),
        "lag + delay {}\n{stdout}",
        lag + delay
    );
    // ArduCopter holds the height itself: the vertical fit explains too little to say.
    assert!(!v.iter().any(|(k, _)| k == "FXT_KF_ACT_DLY_Z"), "{text}");
    assert!(stdout.contains("FXT_KF_ACT_DLY_Z not written"), "{stdout}");
    // EKF output: smooth, well under the defaults (0.02 m, 0.05 m/s).
    assert!(get(&v, "FXT_KF_POS_SD") < 0.01, "{text}");
    assert!(get(&v, "FXT_KF_VEL_SD") < 0.01, "{text}");
    // A 20 s log in well under 2 s (release build; a debug build is slower).
    if !cfg!(debug_assertions) {
        assert!(took.as_secs_f64() < 2.0, "took {took:?}");
    }
    // fxtrack reads the file as its own parameter file (`fly` loads it as `params_file`).
    let list = Command::new(env!("CARGO_BIN_EXE_fxtrack"))
        .args(["params", "--file"])
        .arg(&out)
        .args(["get", "FXT_KF_ACT_LAG"])
        .output()
        .expect("run fxtrack params");
    let listed = String::from_utf8_lossy(&list.stdout);
    assert!(
        list.status.success(),
        "{listed}\n{}",
        String::from_utf8_lossy(&list.stderr)
    );
    assert!(listed.contains("FXT_KF_ACT_LAG"), "{listed}");
}

#[test]
fn identify_refuses_a_log_without_flown_samples() {
    let dir = scratch("short");
    let log = root().join("tests/fixtures/real-ardupilot/flight-a.csv");
    let text = std::fs::read_to_string(&log).expect("fixture");
    let short: String = text.lines().take(40).map(|l| format!("{l}\n")).collect();
    let path = dir.join("short.csv");
    std::fs::write(&path, short).expect("write");
    let run = Command::new(env!("CARGO_BIN_EXE_fxtrack"))
        .args(["identify", path.to_str().expect("path")])
        .output()
        .expect("run fxtrack");
    assert_eq!(run.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("usable samples"), "{stderr}");
}
