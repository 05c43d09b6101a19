//! `fxtrack tune` (issue 15, item 5): the objective is deterministic whatever the thread
//! count, Nelder-Mead improves it on a small problem, bad `--param` input is refused with a
//! clear error, and the configuration file written loads back with the tuned values.

use std::path::PathBuf;
use std::process::Command;

use clap::Parser;
use fxtrack::cli::tune::{Problem, TuneArgs, config_text, optimise, parse_bound};
use fxtrack::cli::{Cli, Command as Sub};

fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("target")
        .join("test-scratch")
        .join(format!("tune-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

fn args(extra: &[&str]) -> TuneArgs {
    let mut argv = vec!["fxtrack", "tune"];
    argv.extend_from_slice(extra);
    match Cli::parse_from(argv).command {
        Sub::Tune(a) => a,
        other => panic!("parsed {other:?}"),
    }
}

/// A small problem: 2 scenarios x 2 seeds of 8 s, from a config with a sluggish observer.
fn small(dir: &std::path::Path, jobs: &str) -> TuneArgs {
    let config = dir.join("slow.toml");
    std::fs::write(
        &config,
        "preset = \"flight\"\n[observer]\nkf_jerk_psd = 0.01\n",
    )
    .expect("config");
    let config = config.to_str().expect("path").to_string();
    args(&[
        "--config",
        &config,
        "--param",
        "FXT_KF_JERK_PSD=0.01:1000:log",
        "--seeds",
        "1..2",
        "--scenario",
        "nominal",
        "--scenario",
        "pos-noise=0.02,vel-noise=0.05",
        "--duration",
        "8",
        "--window",
        "3,8",
        "-j",
        jobs,
    ])
}

#[test]
fn the_objective_is_deterministic_whatever_the_thread_count() {
    let dir = scratch("determinism");
    let one = Problem::from_args(&small(&dir, "1")).expect("problem");
    let two = Problem::from_args(&small(&dir, "2")).expect("problem");
    assert_eq!(one.reference_energy, two.reference_energy);
    for x in [0.0, 0.3, 0.77, 1.0] {
        let (s1, _) = one.settings_at(&[x]);
        let (s2, _) = two.settings_at(&[x]);
        let (e1, e1b, e2) = (one.evaluate(&s1), one.evaluate(&s1), two.evaluate(&s2));
        assert_eq!(e1, e1b, "x = {x}: repeat differs");
        assert_eq!(e1, e2, "x = {x}: -j1 and -j2 differ");
        assert_eq!(e1.failed, 0);
        assert!(e1.objective.is_finite() && e1.objective > 0.0);
    }
    // The defaults' energy ratio to themselves is 1, so J = p95 + w.
    let base = one.evaluate(&one.base);
    assert!((base.energy_ratio - 1.0).abs() < 1e-12, "{base:?}");
    assert!((base.objective - (base.p95_rms + 0.05)).abs() < 1e-12);
    // Different gains give a different objective (the gains do reach the runs).
    let (lo, _) = one.settings_at(&[0.0]);
    let (hi, _) = one.settings_at(&[1.0]);
    assert_ne!(one.evaluate(&lo).objective, one.evaluate(&hi).objective);
}

#[test]
fn nelder_mead_improves_a_sluggish_observer_and_the_config_loads_back() {
    let dir = scratch("improve");
    let problem = Problem::from_args(&small(&dir, "2")).expect("problem");
    let tuned = optimise(problem.clone(), 6).expect("optimise");
    assert!(
        tuned.after.objective < 0.9 * tuned.before.objective,
        "before {:?} after {:?}",
        tuned.before,
        tuned.after
    );
    let (def, v) = tuned.values[0];
    assert_eq!(def.id, "FXT_KF_JERK_PSD");
    assert!((0.01..=1000.0).contains(&v) && v > 0.01, "{v}");
    // The reported figure is the tuned settings' objective.
    let mut s = problem.base;
    (def.write)(&mut s, v);
    assert_eq!(problem.evaluate(&s), tuned.after);
    // The file loads with the crate's own loader and gives the tuned value exactly.
    let text = config_text(&problem, &tuned, "test");
    let file = dir.join("tuned.toml");
    std::fs::write(&file, &text).expect("write");
    let loaded = fxtrack::config::load(&file).expect("the written config loads");
    assert_eq!((def.read)(&loaded.settings), v, "{text}");
    assert!(text.contains("# before (defaults): J = "), "{text}");
    assert!(text.contains("# after (tuned):     J = "), "{text}");
}

#[test]
fn bad_param_input_is_refused() {
    for (bad, says) in [
        ("FXT_NOPE=1:2", "no such parameter"),
        ("FXT_KF_JERK_PSD", "expected KEY=LO:HI"),
        ("FXT_KF_JERK_PSD=1", "expected LO:HI"),
        ("FXT_KF_JERK_PSD=5:1", "must be below"),
        ("FXT_KF_JERK_PSD=1:x", "not a number"),
        ("FXT_KF_JERK_PSD=1:2:lin", "is not `log`"),
        (
            "FXT_KF_JERK_PSD=-1:2",
            "outside what FXT_KF_JERK_PSD accepts",
        ),
        ("FXT_KF_ACT_LAG=0:0.3:log", "LO > 0"),
        ("FXT_KF_LEAD=0:1", "only real-valued"),
    ] {
        let e = parse_bound(bad).expect_err(bad).to_string();
        assert!(e.contains(says), "{bad:?}: {e}");
    }
    let ok = parse_bound("kf_jerk_psd=1:300:log").expect("short names work");
    assert!(ok.log && ok.lo == 1.0 && ok.hi == 300.0);
    assert!((ok.value(ok.coord(30.0)) - 30.0).abs() < 1e-9);
    // The binary exits non-zero and names the problem; a duplicate is refused too.
    for argv in [
        vec!["tune", "--param", "FXT_KF_JERK_PSD=5:1"],
        vec![
            "tune",
            "--param",
            "FXT_KF_SLEW=1:2",
            "--param",
            "kf_slew=1:3",
        ],
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_fxtrack"))
            .args(&argv)
            .output()
            .expect("run");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{argv:?} accepted");
        assert!(err.contains("--param"), "{argv:?}: {err}");
    }
}

#[test]
fn the_binary_writes_a_config_that_gives_the_printed_values() {
    let dir = scratch("binary");
    let out_file = dir.join("t.toml");
    let out = Command::new(env!("CARGO_BIN_EXE_fxtrack"))
        .args([
            "tune",
            "--param",
            "FXT_KF_JERK_PSD=1:300:log",
            "--param",
            "FXT_KF_ACT_LAG=0:0.3",
            "--seeds",
            "1",
            "--scenario",
            "lag=0.15",
            "--duration",
            "6",
            "--window",
            "2,6",
            "--iterations",
            "3",
            "--out",
            out_file.to_str().expect("path"),
        ])
        .output()
        .expect("run");
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("tune: iteration 2/3, best J "), "{stderr}");
    let loaded = fxtrack::config::load(&out_file).expect("loads");
    for (id, def) in [
        (
            "FXT_KF_JERK_PSD",
            parse_bound("FXT_KF_JERK_PSD=1:2").expect("b").def,
        ),
        (
            "FXT_KF_ACT_LAG",
            parse_bound("FXT_KF_ACT_LAG=0:1").expect("b").def,
        ),
    ] {
        let printed: f64 = stdout
            .lines()
            .find_map(|l| l.strip_prefix(&format!("{id} = ")))
            .unwrap_or_else(|| panic!("{id} not printed: {stdout}"))
            .parse()
            .expect("number");
        assert_eq!((def.read)(&loaded.settings), printed, "{id}");
    }
}
