//! Runs the SITL stub's own pytest suite (`sitl/tests`) as part of `cargo test`, in the
//! project's bootstrapped Python environment, split over a few concurrent pytest processes.
//! Fails, never skips, when Python or pymavlink are missing.
//!
//! The suite spends most of its wall time waiting on simulated flights and sockets (on the
//! 2-core development machine: 170 s wall for 38 s of CPU), so its files are spread over
//! [`shards`] processes run at once, balanced by their measured durations. Every test file is
//! run exactly once whatever the shard count; the assertions inside the suite do not depend
//! on wall-clock windows (see sitl/README.md).

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

use fxtrack::sitl::project_root;

/// Measured wall seconds per test file (`pytest --durations=0`, summed per file, 2026-12-18,
/// loaded machine); files not listed weigh [`DEFAULT_WEIGHT`]. Only used to balance the
/// shards, never to decide what runs.
const WEIGHTS: &[(&str, f64)] = &[
    ("test_mavsdk.py", 58.0),
    ("test_protocol.py", 29.0),
    ("test_faults.py", 17.0),
    ("test_tools_baseline.py", 14.0),
    ("test_lockstep.py", 13.0),
    ("test_gcs_client.py", 13.0),
    ("test_tools_hostile.py", 11.5),
    ("test_tools_bench.py", 10.7),
    ("test_mavsdk_like.py", 9.8),
    ("test_noise.py", 7.3),
    ("test_cli.py", 6.5),
    ("test_bench_latency.py", 6.4),
    ("test_clients.py", 3.0),
];
const DEFAULT_WEIGHT: f64 = 2.0;

/// How many pytest processes run at once: `FXTRACK_PYTEST_SHARDS`, default 4.
fn shards() -> usize {
    std::env::var("FXTRACK_PYTEST_SHARDS")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
        .filter(|n| *n > 0)
        .unwrap_or(4)
}

fn weight(file: &Path) -> f64 {
    let name = file.file_name().and_then(|n| n.to_str()).unwrap_or("");
    WEIGHTS
        .iter()
        .find(|(n, _)| *n == name)
        .map_or(DEFAULT_WEIGHT, |(_, w)| *w)
}

/// The suite's test files, sorted by name.
fn test_files(root: &Path) -> Vec<PathBuf> {
    let dir = root.join("sitl/tests");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("read {}: {e}", dir.display()))
        .map(|entry| entry.expect("read_dir entry").path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("test_") && n.ends_with(".py"))
        })
        .collect();
    files.sort();
    files
}

/// Longest-first greedy assignment of files to `n` shards (deterministic); empty shards
/// are dropped.
fn partition(files: &[PathBuf], n: usize) -> Vec<Vec<PathBuf>> {
    let mut sorted: Vec<&PathBuf> = files.iter().collect();
    sorted.sort_by(|a, b| weight(b).total_cmp(&weight(a)).then(a.cmp(b)));
    let mut shards: Vec<(f64, Vec<PathBuf>)> = vec![(0.0, Vec::new()); n];
    for file in sorted {
        let lightest = shards
            .iter_mut()
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .expect("at least one shard");
        lightest.0 += weight(file);
        lightest.1.push(file.clone());
    }
    shards
        .into_iter()
        .map(|(_, f)| f)
        .filter(|f| !f.is_empty())
        .collect()
}

fn run_shard(python: &Path, root: &Path, files: &[PathBuf]) -> Output {
    Command::new(python)
        // The five slowest tests of each shard are listed at the end: where the time goes.
        .args([
            "-m",
            "pytest",
            "-q",
            "-p",
            "no:cacheprovider",
            "--durations=5",
        ])
        .args(files)
        .current_dir(root)
        .stdin(Stdio::null())
        .output()
        .expect("run pytest")
}

#[test]
fn partition_runs_every_file_exactly_once() {
    let files = test_files(&project_root());
    assert!(files.len() > 10, "found only {} test files", files.len());
    for n in [1, 2, 4, 64] {
        let mut joined: Vec<PathBuf> = partition(&files, n).into_iter().flatten().collect();
        joined.sort();
        assert_eq!(joined, files, "{n} shards");
    }
}

#[test]
fn sitl_pytest_suite_passes() {
    let python = common::python();
    let root = project_root();
    let files = test_files(&root);
    let parts = partition(&files, shards());
    let outputs: Vec<(Vec<PathBuf>, Output)> = std::thread::scope(|s| {
        let handles: Vec<_> = parts
            .iter()
            .map(|part| s.spawn(|| (part.clone(), run_shard(python, &root, part))))
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("shard thread"))
            .collect()
    });
    let mut failed = Vec::new();
    for (i, (part, out)) in outputs.iter().enumerate() {
        let names: Vec<_> = part
            .iter()
            .filter_map(|p| p.file_name().and_then(|n| n.to_str()))
            .collect();
        let stdout = String::from_utf8_lossy(&out.stdout);
        println!("== shard {i}: {}\n{stdout}", names.join(" "));
        eprintln!("{}", String::from_utf8_lossy(&out.stderr));
        // A shard that collected nothing must not pass silently.
        if !out.status.success() || !stdout.contains(" passed") {
            failed.push(format!(
                "shard {i} ({}): exit {:?}",
                names.join(" "),
                out.status.code()
            ));
        }
    }
    assert!(failed.is_empty(), "pytest failed: {failed:?}");
}
