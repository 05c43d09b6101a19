//! `fxtrack demo`, the README's main job, end to end through the binary: one flight of the
//! flight default against the SITL stub, its log where `--log-dir` puts it, the stub's truth
//! and the report under `--out`.

use std::path::Path;
use std::process::{Command, Output};

use crate::common;

/// `fxtrack demo --no-compare --out OUT --log-dir LOGS` with the test environment's Python.
fn demo(out: &Path, logs: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fxtrack"))
        .args(["demo", "--no-compare", "--out"])
        .arg(out)
        .arg("--log-dir")
        .arg(logs)
        .env("FXTRACK_PYTHON", common::python())
        .output()
        .expect("fxtrack runs")
}

#[test]
fn demo_flies_the_stub_and_writes_its_log_where_asked() {
    let _slot = common::flight_slot();
    let dir = common::scratch("demo_cli");
    let (out, logs) = (dir.join("out"), dir.join("logs"));
    let run = demo(&out, &logs);
    let stdout = String::from_utf8_lossy(&run.stdout);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stdout}\n{stderr}");

    let log = logs.join("kf-adp").join("flight.csv");
    assert!(
        stdout.contains(&format!("log: {}", log.display())),
        "{stdout}"
    );
    let (sidecar, records) = fxtrack::flightlog::read_log(&log).expect("the log reads back");
    let sidecar = sidecar.expect("a sidecar next to the log");
    assert_eq!(sidecar.scheme, "kf-adp");
    // 20 s of tracking at 50 Hz, with the stub's true position merged in.
    assert!(records.len() > 1000, "{} records", records.len());
    assert!(records.iter().any(|r| r.p_true.is_some()));
    assert!(out.join("kf-adp").join("truth.csv").exists());
    assert!(!out.join("kf-adp").join("flight.csv").exists());
    assert!(out.join("report").join("index.html").exists());

    // Tracked on the stub's truth (the README's figure is 0.042 m).
    let rms: f64 = stdout
        .lines()
        .find_map(|l| l.trim().strip_prefix("tracking: RMS position "))
        .and_then(|rest| rest.split(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no RMS line in\n{stdout}"));
    assert!(rms < 0.1, "RMS position {rms} m");
}

#[test]
fn a_log_that_cannot_be_written_loses_neither_the_summary_nor_the_report() {
    let _slot = common::flight_slot();
    let dir = common::scratch("demo_cli_unwritable");
    let (out, logs) = (dir.join("out"), dir.join("logs"));
    // A directory where the sidecar must go: its write fails however privileged the test
    // is, as a full disk would make it fail.
    let sidecar = logs.join("kf-adp").join("flight.json");
    std::fs::create_dir_all(sidecar.join("in-the-way")).expect("blocking directory");
    let run = demo(&out, &logs);
    let stdout = String::from_utf8_lossy(&run.stdout);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success(), "{stdout}\n{stderr}");
    assert_eq!(run.status.code(), Some(2), "{stdout}\n{stderr}");
    // The flight's figures, the failure and its cause, then the report all still come.
    assert!(stdout.contains("tracking: RMS position"), "{stdout}");
    assert!(
        stdout.contains(&format!("log: NOT WRITTEN ({}", sidecar.display())),
        "{stdout}"
    );
    assert!(stdout.contains("report: "), "{stdout}");
    assert!(out.join("report").join("index.html").exists());
    assert!(stderr.contains(&sidecar.display().to_string()), "{stderr}");
    // The records themselves were written before the sidecar was attempted.
    let records = fxtrack::flightlog::read_records(
        std::fs::File::open(logs.join("kf-adp").join("flight.csv")).expect("the CSV is there"),
        "flight.csv",
    )
    .expect("and reads");
    assert!(records.len() > 1000, "{} records", records.len());
    // No temporary file of the failed atomic write is left behind.
    let leftovers: Vec<_> = std::fs::read_dir(logs.join("kf-adp"))
        .expect("log dir")
        .map(|e| e.expect("entry").file_name())
        .filter(|n| n.to_string_lossy().contains(".tmp-"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}
