//! `.tlog` files written by pymavlink's own logger (`setup_logfile`, as MAVProxy records):
//! fxtrack reads them with its link framer and codec, `fxtrack report` plots them and
//! `fxtrack replay` runs them through the controller; corrupt and truncated copies give a
//! warning with the skipped byte count, garbage a clear error, never a panic.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use fxtrack::flightlog::tlog;

/// Writes a .tlog with pymavlink: a sender (system 1, component 1) streams `n` pairs of
/// LOCAL_POSITION_NED (50 Hz in vehicle time, a slow climb) and an acceleration-only
/// SET_POSITION_TARGET_LOCAL_NED to a `tcpin` connection whose `setup_logfile` records them
/// (pymavlink logs what a stream connection receives; its UDP receive path does not log).
fn pymavlink_tlog(dir: &Path, n: usize) -> PathBuf {
    let path = dir.join("pymavlink.tlog");
    let script = r#"
import sys
from pymavlink import mavutil
path, n = sys.argv[1], int(sys.argv[2])
rx = mavutil.mavlink_connection("tcpin:127.0.0.1:0")
port = rx.listen.getsockname()[1]
rx.setup_logfile(path)
tx = mavutil.mavlink_connection("tcp:127.0.0.1:%d" % port, source_system=1, source_component=1)
got = 0
for i in range(n):
    t = i * 20
    tx.mav.local_position_ned_send(t, 0.01 * i, 0.0, -0.02 * i, 0.5, 0.0, -1.0)
    tx.mav.set_position_target_local_ned_send(t, 1, 1, mavutil.mavlink.MAV_FRAME_LOCAL_NED,
        0x0C3F, 0, 0, 0, 0, 0, 0, 0.1, 0.0, -0.2, 0, 0)
    for _ in range(2):
        if rx.recv_match(blocking=True, timeout=2) is not None:
            got += 1
rx.logfile.close()
rx.close()
print(got)
"#;
    let out = Command::new(common::python())
        .arg("-c")
        .arg(script)
        .arg(&path)
        .arg(n.to_string())
        .output()
        .expect("python runs");
    assert!(
        out.status.success(),
        "pymavlink tlog writer failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let got: usize = String::from_utf8_lossy(&out.stdout)
        .trim()
        .parse()
        .expect("count");
    assert_eq!(got, 2 * n, "pymavlink received every frame");
    path
}

fn fxtrack(dir: &Path, args: &[&str]) -> (Option<i32>, String, String) {
    common::run_fxtrack(dir, args)
}

#[test]
fn pymavlink_logs_are_read_reported_and_replayed() {
    let dir = common::scratch("tlog-pymavlink");
    let path = pymavlink_tlog(&dir, 300);
    let s = tlog::read(&path).expect("reads");
    assert_eq!(s.frames, 600);
    assert_eq!(s.skipped_bytes, 0);
    assert_eq!(s.estimates.len(), 300);
    assert_eq!(s.targets.len(), 300);
    let last = s.estimates[299].value;
    assert_eq!(last.time_us, 299 * 20_000);
    assert!((last.p.z - (-0.02 * 299.0)).abs() < 1e-4, "{:?}", last.p);
    let a = s.targets[0].value.accel.expect("acceleration setpoint");
    assert!((a.x - 0.1).abs() < 1e-6 && (a.z + 0.2).abs() < 1e-6);

    let (code, out, err) = fxtrack(&dir, &["report", "pymavlink.tlog", "--out", "report"]);
    assert_eq!(code, Some(0), "report: {out}{err}");
    assert!(dir.join("report/position.png").exists(), "{out}");
    assert!(dir.join("report/summary.md").exists());

    let (code, out, err) = fxtrack(&dir, &["replay", "pymavlink.tlog", "--out", "replay"]);
    assert_eq!(code, Some(0), "replay: {out}{err}");
    // The observer flies each step with the setpoint logged before the next estimate: every
    // step but the last (after which the log ends) has one.
    assert!(
        out.contains("298 with a recorded acceleration setpoint"),
        "{out}"
    );
    let (_, rows) =
        fxtrack::flightlog::read_log(dir.join("replay/replay.csv")).expect("replay csv");
    assert_eq!(rows.len(), 299, "one step per estimate after the first");
    // The climb is steady, so the observer sees a disturbance and says so (finite, nonzero).
    let dhat = rows.last().expect("rows").output.delta_hat;
    assert!(
        dhat.iter().all(|x| x.is_finite()) && dhat.norm() > 0.0,
        "{dhat:?}"
    );
    assert!(dir.join("replay/disturbance.png").exists());
    assert!(dir.join("replay/control.png").exists());
}

#[test]
fn corrupt_and_truncated_logs_warn_with_the_skipped_bytes() {
    let dir = common::scratch("tlog-corrupt");
    let path = pymavlink_tlog(&dir, 100);
    let clean = std::fs::read(&path).expect("read");
    let p = tlog::parse(&clean);
    // Garbage in the middle, and the last record cut in half.
    let mid = p.records[100].start - 8;
    let mut bytes = clean[..mid].to_vec();
    bytes.extend_from_slice(&[0xFD, 0xFE, 0x00, 0x42, 0xFD, 0x13, 0x37]);
    bytes.extend_from_slice(&clean[mid..clean.len() - 10]);
    std::fs::write(dir.join("corrupt.tlog"), &bytes).expect("write");
    let s = tlog::read(&dir.join("corrupt.tlog")).expect("reads");
    assert_eq!(s.frames, 199);
    let last_record = (p.records[199].len + 8) as u64;
    assert_eq!(s.skipped_bytes, 7 + last_record - 10);
    let (code, out, err) = fxtrack(&dir, &["replay", "corrupt.tlog", "--out", "replay"]);
    assert_eq!(code, Some(0), "replay: {out}{err}");
    assert!(
        err.contains(&format!("skipped {} bytes", s.skipped_bytes)),
        "{err}"
    );
    // Garbage only: a clear error, exit 2.
    std::fs::write(dir.join("garbage.tlog"), [0xFDu8; 300]).expect("write");
    let (code, _, err) = fxtrack(&dir, &["report", "garbage.tlog"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("garbage.tlog: no MAVLink frame in 300 bytes"),
        "{err}"
    );
}
