//! `fxtrack tune --push` end to end: a real fxtrack service flies the SITL stub (parked in
//! an estimate blackout, serving parameters) with its own `--gcs` link; the `fxtrack` binary
//! tunes two gains on a small problem and pushes them over MAVLink; a pymavlink ground
//! station (`sitl/clients/gcs_client.py`) reads them back; the library client pushes an
//! out-of-range value, which fxtrack refuses with a STATUSTEXT that the result carries.
//! Needs Python with pymavlink (target/sitl-venv, built on first use): fails loudly without.

use crate::common;

use std::time::Duration;

use serde_json::{Value, json};

use crate::common::{Flight, fly, run_gcs_client, scratch};
use fxtrack::params::client::{Outcome, PushConfig, Wanted, WireKind, push};
use fxtrack::trajectory::Trajectory;

/// Simulated seconds without estimates (25 s of wall time at the stub's 5x pace): the tune,
/// the push and the read-back all happen while fxtrack waits for the vehicle's estimates.
const PARK: f64 = 125.0;

fn tuned_values(stdout: &str) -> Vec<(String, f64)> {
    stdout
        .lines()
        .filter(|l| l.starts_with("FXT_"))
        .filter_map(|l| {
            let (k, v) = l.split_once(" = ")?;
            Some((k.to_owned(), v.trim().parse().ok()?))
        })
        .collect()
}

#[test]
fn tune_pushes_its_result_and_a_refusal_is_reported_with_its_reason() {
    let dir = scratch("tune-push-out");
    let out_file = dir.join("tuned.toml");
    let mut f = Flight::new(
        "tune-push",
        Trajectory::Hover { altitude: 0.0 },
        Some(4.0),
        PARK + 10.0,
    )
    .stub(&["--blackout", &format!("0:{PARK}")]);
    f.fxtrack_gcs = Some("udpin:127.0.0.1:0".into());
    f.wall_limit = 120.0;
    let out = out_file.clone();
    f.client = Some(Box::new(move |ports| {
        let port = ports.fxtrack_gcs.expect("fxtrack's gcs link");
        std::thread::spawn(move || {
            let connection = format!("udpout:127.0.0.1:{port}");
            let o = std::process::Command::new(env!("CARGO_BIN_EXE_fxtrack"))
                .args([
                    "tune",
                    "--param",
                    "FXT_KF_DELAY=0:0.2",
                    "--param",
                    "FXT_FF_KV_XY=0.5:3",
                    "--scenario",
                    "pos-noise=0.02,vel-noise=0.05,est-delay=0.05",
                    "--seeds",
                    "1..2",
                    "--iterations",
                    "4",
                    "--duration",
                    "10",
                    "--window",
                    "3,10",
                    "-j",
                    "1",
                    "--out",
                ])
                .arg(&out)
                .args(["--push", &connection, "--push-wait", "20"])
                .env_remove("RUST_LOG")
                .output()
                .expect("fxtrack tune runs");
            let tune = json!({
                "exit": o.status.code(),
                "stdout": String::from_utf8_lossy(&o.stdout),
                "stderr": String::from_utf8_lossy(&o.stderr),
            });
            let read = run_gcs_client(
                port,
                &[
                    "--target-system",
                    "1",
                    "read-id",
                    "FXT_KF_DELAY",
                    "read-id",
                    "FXT_FF_KV_XY",
                ]
                .map(String::from),
            );
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .expect("runtime");
            let items = vec![
                Wanted::new("FXT_OBS_K1", 5000.0, WireKind::Real).expect("wanted"),
                Wanted::new("FXT_OBS_K2", 3.5, WireKind::Real).expect("wanted"),
            ];
            let config = PushConfig {
                heartbeat_wait: Duration::from_secs(10),
                ..PushConfig::default()
            };
            let refused = match rt.block_on(push(&connection, items, config)) {
                Ok(r) => json!({
                    "system": r.system_id,
                    "lines": r.results.iter().map(|x| x.line()).collect::<Vec<_>>(),
                    "k1": format!("{:?}", r.results[0].outcome),
                    "k1_refused_text": match &r.results[0].outcome {
                        Outcome::Refused { kept, texts } => json!({"kept": kept, "texts": texts}),
                        _ => Value::Null,
                    },
                    "k2_applied": r.results[1].applied(),
                    "failed": r.failed(),
                }),
                Err(e) => json!({"error": format!("{e:#}")}),
            };
            json!({"tune": tune, "read": read, "refused": refused})
        })
    }));
    let o = fly(f);
    let c = o.client.as_ref().expect("client ran");
    let tune = &c["tune"];
    let stdout = tune["stdout"].as_str().unwrap_or_default();
    println!("tune stdout:\n{stdout}\nstderr:\n{}", tune["stderr"]);
    assert_eq!(tune["exit"], 0, "tune --push succeeds");
    let values = tuned_values(stdout);
    assert_eq!(values.len(), 2, "{values:?}");
    for (id, _) in &values {
        assert!(
            stdout
                .lines()
                .any(|l| l.starts_with(&format!("push: {id} = ")) && l.ends_with(": applied")),
            "{id} pushed: {stdout}"
        );
    }
    assert!(stdout.contains("push: 2 of 2 applied"), "{stdout}");
    assert!(stdout.contains("push: fxtrack is system 1"), "{stdout}");
    // The file written has the same values.
    let file = std::fs::read_to_string(&out_file).expect("tuned.toml");
    assert!(file.contains("kf_delay = "), "{file}");

    // Read back by a ground station: what tune printed, at the wire's precision.
    let read = &c["read"];
    assert_eq!(read["exit"], 0, "{read}");
    for (i, (id, v)) in values.iter().enumerate() {
        let a = &read["out"]["actions"][i];
        assert_eq!(a["ok"], true, "{a}");
        assert_eq!(a["id"].as_str(), Some(id.as_str()), "{a}");
        assert_eq!(
            a["value"].as_f64().map(|x| x as f32),
            Some(*v as f32),
            "{id} read back: {a}"
        );
    }

    let refused = &c["refused"];
    assert_eq!(refused["system"], 1, "{refused}");
    assert_eq!(refused["k1_refused_text"]["kept"], 10.0, "{refused}");
    let texts = refused["k1_refused_text"]["texts"].to_string();
    assert!(
        texts.contains("FXT_OBS_K1 rejected") && texts.contains("> max 1000"),
        "the reason is reported: {refused}"
    );
    assert_eq!(refused["k2_applied"], true, "the next parameter still goes");
    assert_eq!(refused["failed"], 1);
    let changes = values
        .iter()
        .filter(|(id, v)| match id.as_str() {
            "FXT_KF_DELAY" => *v != 0.0,
            "FXT_FF_KV_XY" => *v != 1.0,
            _ => true,
        })
        .count();
    assert_eq!(
        o.report.counts.param_changes,
        changes as u64 + 1,
        "the tuned changes and K2, not the refused K1: {:?}",
        o.report.counts
    );
}

#[test]
fn push_without_fxtrack_fails_loudly_after_the_wait() {
    // A bound UDP socket nobody answers on: no heartbeat comes.
    let silent = std::net::UdpSocket::bind("127.0.0.1:0").expect("bind");
    let port = silent.local_addr().expect("addr").port();
    let dir = scratch("tune-push-silent");
    let (code, stdout, stderr) = common::run_fxtrack(
        &dir,
        &[
            "tune",
            "--param",
            "FXT_FF_KV_XY=0.5:3",
            "--scenario",
            "nominal",
            "--seeds",
            "1",
            "--iterations",
            "1",
            "--duration",
            "8",
            "--window",
            "2,8",
            "--push",
            &format!("udpout:127.0.0.1:{port}"),
            "--push-wait",
            "0.5",
        ],
    );
    // A vehicle that never answers is a link failure (README, exit codes), not bad arguments.
    assert_eq!(code, Some(3), "{stdout}\n{stderr}");
    assert!(
        stderr.contains("no HEARTBEAT from component 191"),
        "{stderr}"
    );
    assert!(dir.join("tuned.toml").exists(), "the tuning is kept");
    let (code, _, stderr) = common::run_fxtrack(
        &dir,
        &["tune", "--param", "FXT_FF_KV_XY=0.5:3", "--push", "bogus:1"],
    );
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.contains("--push"), "{stderr}");
}
