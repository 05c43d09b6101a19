//! The binary's error texts for bad input: each names what failed and each cause once (no
//! repeated `os error`, no `:0:` locations, no empty names), and exits with code 2; a link
//! that fails exits with code 3 (README, exit codes), never as bad arguments.

mod common;

use std::path::{Path, PathBuf};

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("target")
        .join("test-scratch")
        .join(format!("cli-errors-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

/// Runs `fxtrack ARGS` in `dir`; returns (exit code, stderr).
fn run(dir: &Path, args: &[&str]) -> (Option<i32>, String) {
    let (code, _, err) = common::run_fxtrack(dir, args);
    (code, err)
}

fn count(haystack: &str, needle: &str) -> usize {
    haystack
        .to_lowercase()
        .matches(&needle.to_lowercase())
        .count()
}

/// Exit code 2, every `once` text exactly once, none of `never`.
fn check(dir: &Path, args: &[&str], once: &[&str], never: &[&str]) {
    let (code, err) = run(dir, args);
    assert_eq!(code, Some(2), "{args:?}: exit code {code:?}, stderr {err}");
    for text in once {
        assert_eq!(
            count(&err, text),
            1,
            "{args:?}: {text:?} not once in: {err}"
        );
    }
    for text in never {
        assert_eq!(count(&err, text), 0, "{args:?}: {text:?} in: {err}");
    }
    // Whatever the case, no cause is printed twice in a row.
    let line = err.lines().find(|l| l.contains("error")).unwrap_or(&err);
    let parts: Vec<&str> = line.split(": ").collect();
    for w in parts.windows(2) {
        assert_ne!(w[0], w[1], "{args:?}: repeated cause in {line}");
    }
}

#[test]
fn missing_files_name_the_file_and_the_cause_once() {
    let dir = scratch("missing");
    check(
        &dir,
        &["report", "/nonexistent.csv"],
        &["/nonexistent.csv", "No such file or directory"],
        &[],
    );
    check(
        &dir,
        &["fly", "--trajectory", "csv:/nonexistent.csv"],
        &["/nonexistent.csv", "No such file or directory"],
        &[],
    );
    check(
        &dir,
        &["fly", "--config", "/nonexistent.toml"],
        &["/nonexistent.toml", "No such file or directory"],
        &[],
    );
}

#[test]
fn bad_csv_logs_state_the_cause_once() {
    let dir = scratch("csv");
    std::fs::write(dir.join("bad.csv"), b"\xff\xfe,t\n1,2\n").expect("write");
    check(&dir, &["report", "bad.csv"], &["bad.csv:1", "UTF-8"], &[]);
    // A valid header (from a real log) and a short row.
    let log = dir.join("log.csv");
    let w = fxtrack::flightlog::LogWriter::create(&log).expect("create");
    w.finish().expect("finish");
    let header = std::fs::read_to_string(&log).expect("read");
    std::fs::write(dir.join("short.csv"), format!("{header}1,2,3\n")).expect("write");
    check(
        &dir,
        &["report", "short.csv"],
        &["short.csv:2", "3 fields"],
        &["CSV error", "record 1 ("],
    );
    // A log with only its header has nothing to report.
    check(
        &dir,
        &["report", "log.csv"],
        &["log.csv", "no records"],
        &[],
    );
}

#[test]
fn trajectory_errors_have_real_locations_and_names() {
    let dir = scratch("trajectory");
    std::fs::write(dir.join("headeronly.csv"), "t,x,y,z\n").expect("write");
    check(
        &dir,
        &["fly", "--trajectory", "csv:headeronly.csv"],
        &["headeronly.csv", "at least two samples"],
        &[":0:", ":0"],
    );
    check(
        &dir,
        &["fly", "--trajectory", "csv:"],
        &["no file name"],
        &[":0:", "No such file"],
    );
    check(
        &dir,
        &["fly", "--trajectory", "bogus"],
        &["\"bogus\"", "unknown trajectory"],
        &["--trajectory:0"],
    );
}

#[test]
fn a_file_in_place_of_the_log_directory_is_named() {
    let dir = scratch("logdir");
    std::fs::write(dir.join("out"), "").expect("write");
    for log_dir in ["out", "out/sub"] {
        check(
            &dir,
            &[
                "fly",
                "--connection",
                "udpin:127.0.0.1:0",
                "--log-dir",
                log_dir,
            ],
            &["out exists and is not a directory"],
            &["os error 17", "File exists"],
        );
    }
    check(
        &dir,
        &["sim", "--duration", "0.1", "--out", "out/sim"],
        &["out exists and is not a directory"],
        &["os error 17", "File exists"],
    );
}

#[test]
fn bad_durations_are_refused_before_flying() {
    let dir = scratch("duration");
    for (value, why) in [
        ("-5", "negative"),
        ("nan", "not a finite number"),
        ("inf", "not a finite number"),
        ("1e9", "longer than a day"),
        ("ten", "not a number"),
    ] {
        check(
            &dir,
            &["fly", &format!("--duration={value}")],
            &[why, "--duration"],
            &[],
        );
    }
    // The configuration refuses the same values with the same words.
    std::fs::write(dir.join("c.toml"), "[trajectory]\nduration = -5\n").expect("write");
    check(
        &dir,
        &["fly", "--config", "c.toml"],
        &["c.toml:2", "negative", "trajectory.duration"],
        &[],
    );
}

#[test]
fn a_link_that_cannot_be_opened_exits_with_the_link_code() {
    let dir = scratch("link");
    let device = "/dev/fxtrack-no-such-serial-device";
    let (code, err) = run(
        &dir,
        &[
            "fly",
            "--connection",
            &format!("serial:{device}:57600"),
            "--log-dir",
            "logs",
        ],
    );
    assert_eq!(code, Some(3), "exit code {code:?}, stderr {err}");
    let line = err
        .lines()
        .find(|l| l.starts_with("fxtrack: error:"))
        .unwrap_or_else(|| panic!("no error line in: {err}"));
    assert!(line.contains("cannot open"), "{line}");
    assert_eq!(count(line, device), 1, "{line}");
    assert!(
        line.contains("No such file or directory"),
        "the cause is named: {line}"
    );
    // The same command with a malformed connection string is a bad argument: 2.
    check(
        &dir,
        &["fly", "--connection", "bogus:nowhere", "--log-dir", "logs"],
        &["bogus:nowhere"],
        &[],
    );
}
