//! `fxtrack sweep` end to end (issue 15, item 4): the same bytes with one thread and two,
//! the merge of two shards equal to the unsharded run, refusals of overlapping, missing and
//! foreign shards, and clear errors for bad grid input.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("target")
        .join("test-scratch")
        .join(format!("sweep-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

fn fxtrack(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fxtrack"))
        .args(args)
        .output()
        .expect("run fxtrack")
}

/// A small sweep: 2 schemes x 2 gains x 2 scenarios x 3 seeds = 24 runs of 8 s.
fn sweep(out: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "sweep",
        "--scheme",
        "afxdo-adp,pid",
        "--set",
        "FXT_OBS_K2=2,5",
        "--seeds",
        "1..3",
        "--scenario",
        "pos-noise=0.02,vel-noise=0.05",
        "--scenario",
        "lag=0.15,drop=0.05",
        "--duration",
        "8",
        "--window",
        "2,8",
        "--out",
        out.to_str().expect("utf-8 path"),
    ];
    args.extend_from_slice(extra);
    let o = fxtrack(&args);
    assert!(
        o.status.success(),
        "sweep {extra:?} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).expect("read output")
}

#[test]
fn threads_and_shards_give_the_same_runs() {
    let dir = scratch("det");
    let (one, two) = (dir.join("j1.jsonl"), dir.join("j2.jsonl"));
    let o1 = sweep(&one, &["-j", "1"]);
    sweep(&two, &["-j", "2"]);
    let text = read(&one);
    assert_eq!(text.lines().count(), 24);
    assert_eq!(text, read(&two), "-j1 and -j2 differ");
    // Noise and loss really act: the seeds of one group differ.
    let rms: Vec<f64> = text
        .lines()
        .take(3)
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).expect("json");
            assert!(v["error"].is_null(), "{l}");
            v["rms_pos_true"].as_f64().expect("rms")
        })
        .collect();
    assert!(rms[0] != rms[1] && rms[1] != rms[2], "{rms:?}");
    // The summary has one row per scheme x setting x scenario.
    let table = String::from_utf8_lossy(&o1.stdout);
    assert_eq!(
        table
            .lines()
            .filter(|l| l.starts_with("| afxdo-adp") || l.starts_with("| pid"))
            .count(),
        8,
        "{table}"
    );

    let (s1, s2, merged) = (
        dir.join("s1.jsonl"),
        dir.join("s2.jsonl"),
        dir.join("merged.jsonl"),
    );
    sweep(&s1, &["--shard", "1/2"]);
    sweep(&s2, &["--shard", "2/2", "-j", "1"]);
    assert_eq!(read(&s1).lines().count(), 12);
    let m = fxtrack(&[
        "sweep",
        "merge",
        s2.to_str().expect("path"),
        s1.to_str().expect("path"),
        "--out",
        merged.to_str().expect("path"),
    ]);
    assert!(m.status.success(), "{}", String::from_utf8_lossy(&m.stderr));
    assert_eq!(
        read(&merged),
        text,
        "merged shards differ from the unsharded run"
    );
    assert_eq!(
        String::from_utf8_lossy(&m.stdout),
        table,
        "the merge's summary differs"
    );

    // Overlap, absence, and a different sweep are refused with a reason.
    let refuse = |files: &[&Path], want: &str| {
        let mut args = vec!["sweep", "merge"];
        args.extend(files.iter().map(|p| p.to_str().expect("path")));
        let bad = dir.join("bad.jsonl");
        args.extend(["--out", bad.to_str().expect("path")]);
        let o = fxtrack(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "merge {files:?} accepted");
        assert!(err.contains(want), "merge {files:?}: {err}");
    };
    refuse(&[&s1, &s1], "overlapping");
    refuse(&[&s1], "missing");
    let other = dir.join("other.jsonl");
    sweep(&other, &["--shard", "2/2", "--set", "FXT_BLEND_T=1"]);
    refuse(&[&s1, &other], "different sweeps");
}

#[test]
fn bad_grid_input_is_refused_clearly() {
    let dir = scratch("bad");
    let out = dir.join("x.jsonl");
    let out = out.to_str().expect("path");
    for (args, want) in [
        (vec!["--seeds", "3..1"], "empty range"),
        (vec!["--set", "nosuch=1,2"], "no such parameter"),
        (vec!["--set", "FXT_OBS_K2=1,x"], "k2=x"),
        (vec!["--scenario", "bogus=1"], "unknown option"),
        (vec!["--scenario", "pos-noise=-1"], "must be >= 0"),
        (vec!["--scheme", "nope"], "unknown scheme"),
        (vec!["--shard", "3/2"], "K/N"),
        (vec!["--rate", "7"], "whole number of integration steps"),
    ] {
        let mut a = vec!["sweep", "--duration", "1", "--out", out];
        a.extend(args.iter().copied());
        let o = fxtrack(&a);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?} accepted");
        assert!(err.contains(want), "{args:?}: {err}");
    }
}

#[test]
fn sim_and_sweep_default_to_the_configuration_s_scheme() {
    // The flight defaults fly kf-adp; the paper preset is the paper's afxdo-adp. Without
    // --scheme, `sim` and `sweep` run what the configuration names, not a fixed scheme.
    let dir = scratch("default-scheme");
    for (preset, want) in [("flight", "| kf-adp |"), ("paper", "| afxdo-adp |")] {
        let o = fxtrack(&["sim", "--preset", preset, "--duration", "0.5"]);
        let text = String::from_utf8_lossy(&o.stdout);
        assert!(o.status.success(), "sim --preset {preset}: {text}");
        assert!(text.contains(want), "sim --preset {preset}: {text}");
    }
    let out = dir.join("runs.jsonl");
    let o = fxtrack(&[
        "sweep",
        "--duration",
        "1",
        "--window",
        "0,1",
        "--out",
        out.to_str().expect("utf-8 path"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let lines = read(&out);
    assert_eq!(lines.lines().count(), 1, "{lines}");
    assert!(lines.contains("\"scheme\":\"kf-adp\""), "{lines}");
}
