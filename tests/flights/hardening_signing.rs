//! MAVLink 2 signing (issue: hardening): key files, persistent timestamps, a signed SITL
//! flight, the unsigned-telemetry policy, and PARAM_SET from a pymavlink client that is
//! signed, unsigned, signed with another key, or replayed. The key never shows up in logs,
//! errors, reports or the parameter file.
//!
//! What needs a signature: every inbound frame that can change fxtrack's state. Today that
//! is PARAM_SET only (checked by the pilot, and by the link unless unsigned telemetry is
//! accepted): fxtrack acts on no inbound COMMAND_LONG and ignores SETUP_SIGNING (a new key
//! only comes from the key file), which the sans-IO test below pins down.

use crate::common;

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use crate::common::fake_px4::{FakePx4, pilot_with, rx};
use crate::common::{Flight, fly};
use fxtrack::link::messages::{
    CommandLong, Inbound, ParamId, ParamRequest, ParamType, SetupSigning, Target, cmd,
};
use fxtrack::link::signing::{
    SigningConfig, SigningError, SigningKey, TICKS_PER_SECOND, TimestampStore, timestamp_now,
};
use fxtrack::params::Settings;
use fxtrack::sitl::project_root;
use fxtrack::trajectory::Trajectory;
use fxtrack::vehicle::Phase;

/// 32 fresh random key bytes.
fn key_bytes() -> [u8; 32] {
    use std::io::Read;
    let mut key = [0u8; 32];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut key))
        .expect("random key");
    key
}

/// Writes a raw key file with `mode`.
fn write_key(path: &Path, key: &[u8; 32], mode: u32) {
    use std::os::unix::fs::OpenOptionsExt;
    let _ = std::fs::remove_file(path);
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(mode)
        .open(path)
        .expect("key file");
    f.write_all(key).expect("write key");
}

/// Every spelling of the key that could leak into text: hex either case, the byte list of
/// `{:?}`, and the raw bytes.
fn leaks(text: &[u8], key: &[u8; 32]) -> Vec<&'static str> {
    let lower: String = key.iter().map(|b| format!("{b:02x}")).collect();
    let upper = lower.to_uppercase();
    let list = format!("{:?}", &key[..6]);
    let list = &list[1..list.len() - 1];
    let mut found = Vec::new();
    let contains = |needle: &[u8]| text.windows(needle.len()).any(|w| w == needle);
    if contains(&lower.as_bytes()[..16]) || contains(&upper.as_bytes()[..16]) {
        found.push("hex");
    }
    if contains(list.as_bytes()) {
        found.push("byte list");
    }
    if contains(&key[..12]) {
        found.push("raw bytes");
    }
    found
}

/// A directory that `fly` does not wipe (it clears the flight's own scratch directory).
fn key_dir(name: &str) -> PathBuf {
    common::scratch(&format!("keys-{name}"))
}

#[test]
fn key_files_open_to_others_are_refused_and_errors_never_show_the_key() {
    let dir = key_dir("files");
    let key = key_bytes();
    let path = dir.join("key.bin");
    for mode in [0o644, 0o640, 0o604, 0o660] {
        write_key(&path, &key, mode);
        let e = SigningKey::from_file(&path).expect_err("refused");
        assert!(
            matches!(e, SigningError::Permissions { .. }),
            "{mode:o}: {e}"
        );
        let msg = e.to_string();
        assert!(msg.contains("chmod 600"), "{msg}");
        assert!(leaks(msg.as_bytes(), &key).is_empty(), "{msg}");
        assert!(leaks(format!("{e:?}").as_bytes(), &key).is_empty());
    }
    write_key(&path, &key, 0o600);
    let k = SigningKey::from_file(&path).expect("private key file accepted");
    assert_eq!(format!("{k:?}"), "SigningKey(<redacted>)");
    let cfg = SigningConfig::from_key_file(&path, 0).expect("config");
    assert!(leaks(format!("{cfg:?}").as_bytes(), &key).is_empty());
    // Wrong sizes: refused without echoing the content.
    let short = dir.join("short.bin");
    std::fs::write(&short, &key[..31]).expect("write");
    std::fs::set_permissions(&short, std::os::unix::fs::PermissionsExt::from_mode(0o600))
        .expect("chmod");
    let e = SigningKey::from_file(&short).expect_err("31 bytes");
    assert!(matches!(e, SigningError::Format { len: 31, .. }), "{e}");
    assert!(leaks(e.to_string().as_bytes(), &key).is_empty());
    // No parameter can carry it: the table has no key or signing entry.
    assert!(
        fxtrack::params::PARAMS
            .iter()
            .all(|p| !p.id.contains("KEY") && !p.id.contains("SIGN") && !p.key.contains("sign")),
        "a parameter about signing"
    );
    // A SETUP_SIGNING message's Debug redacts its key too.
    let setup = SetupSigning {
        target: Target {
            system: 1,
            component: 191,
        },
        secret_key: key,
        initial_timestamp: 1,
    };
    assert!(leaks(format!("{setup:?}").as_bytes(), &key).is_empty());

    // The binary refuses the open file and says why, without the key.
    write_key(&path, &key, 0o644);
    let out = Command::new(env!("CARGO_BIN_EXE_fxtrack"))
        .args(["fly", "--connection", "udpin:127.0.0.1:0", "--signing-key"])
        .arg(&path)
        .arg("--log-dir")
        .arg(dir.join("logs"))
        .current_dir(&dir)
        .output()
        .expect("fxtrack runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("chmod 600"), "{stderr}");
    assert!(leaks(&out.stderr, &key).is_empty() && leaks(&out.stdout, &key).is_empty());
}

#[test]
fn signing_timestamps_survive_restarts_and_never_go_backwards() {
    let dir = key_dir("timestamps");
    let path = dir.join("key.timestamp");
    let wall = timestamp_now();
    let store = TimestampStore::open(&path, wall).expect("open");
    let mut last = 0;
    // Strictly increasing even when the wall clock stands still or steps back.
    for w in [wall, wall, wall - 5 * TICKS_PER_SECOND, wall + 1, wall] {
        let t = store.next(w).expect("next");
        assert!(t > last, "{t} after {last}");
        last = t;
    }
    // A clean restart with the clock set back an hour starts after the last one used.
    drop(store);
    let hour = 3600 * TICKS_PER_SECOND;
    let store = TimestampStore::open(&path, wall - hour).expect("reopen");
    let t = store.next(wall - hour).expect("next");
    assert!(t > last, "{t} after {last} across a restart");
    last = t;
    for _ in 0..1000 {
        last = last.max(store.next(wall - hour).expect("next"));
    }
    // A crash (no shutdown write): the on-disk reservation is still ahead of every
    // timestamp handed out.
    std::mem::forget(store);
    let store = TimestampStore::open(&path, wall - hour).expect("reopen after a crash");
    let t = store.next(wall - hour).expect("next");
    assert!(t > last, "{t} after {last} across a crash");
    drop(store);
    // The same through the configuration fxtrack uses, with the real clock.
    let key_path = dir.join("key.bin");
    write_key(&key_path, &key_bytes(), 0o600);
    let a = SigningConfig::from_key_file(&key_path, 0).expect("config");
    let first: Vec<u64> = (0..100)
        .map(|_| a.timestamps.next(timestamp_now()).expect("next"))
        .collect();
    drop(a);
    let b = SigningConfig::from_key_file(&key_path, 0).expect("config again");
    let again = b.timestamps.next(timestamp_now()).expect("next");
    assert!(first.windows(2).all(|w| w[1] > w[0]));
    assert!(again > *first.last().expect("some"));
}

#[test]
fn unsigned_setup_signing_and_commands_change_nothing_and_unsigned_param_set_is_dropped() {
    let mut p = pilot_with(
        Settings::flight(),
        Trajectory::Hover { altitude: 0.0 },
        None,
        true,
    );
    let mut v = FakePx4::new();
    v.engage(&mut p, 1.0);
    let now = v.now();
    let before = p.counts();
    let sent = v.setpoints.len();
    let commands = v.commands.len();
    // Commands that would end the flight if fxtrack obeyed them, and a key change.
    for c in [cmd::DO_SET_MODE, cmd::COMPONENT_ARM_DISARM, cmd::NAV_LAND] {
        let command = CommandLong {
            target: Target {
                system: 1,
                component: 191,
            },
            command: c,
            confirmation: 0,
            params: [0.0, 4.0, 3.0, 0.0, 0.0, 0.0, 0.0],
        };
        p.handle_received(now, &rx(Inbound::Command(command)), true);
    }
    let setup = SetupSigning {
        target: Target {
            system: 1,
            component: 191,
        },
        secret_key: [9; 32],
        initial_timestamp: 0,
    };
    p.handle_received(now, &rx(Inbound::SetupSigning(setup)), true);
    // An unsigned PARAM_SET (as if unsigned telemetry were accepted on the link).
    let set = ParamRequest::Set {
        target: Target {
            system: 1,
            component: 191,
        },
        id: ParamId::new("FXT_TLM_RATE").expect("id"),
        value: 3.0,
        ty: ParamType::Real32,
    };
    p.handle_received(now, &rx(Inbound::Param(set)), true);
    v.fly(&mut p, 1.0);
    assert_eq!(p.phase(), Phase::Tracking);
    assert_eq!(
        v.commands.len(),
        commands,
        "fxtrack answered with a command"
    );
    assert_eq!(v.setpoints.len(), sent + 50);
    let after = p.counts();
    assert_eq!(after.unsigned_dropped, before.unsigned_dropped + 1);
    assert_eq!(after.param_changes, 0);
    // The same PARAM_SET with a verified signature applies.
    let mut signed = rx(Inbound::Param(set));
    signed.header.signed = true;
    p.handle_received(v.now(), &signed, true);
    assert_eq!(p.counts().param_changes, 1);
}

/// Runs the pymavlink PARAM_SET client against a signed flight; returns the outcome, the
/// client's result and the captured logs.
fn signed_param_flight(
    name: &str,
    key: &[u8; 32],
    accept_unsigned_telemetry: bool,
) -> (common::Outcome, serde_json::Value, String, PathBuf) {
    let dir = key_dir(name);
    let key_path = dir.join("key.bin");
    let wrong_path = dir.join("wrong.bin");
    write_key(&key_path, key, 0o600);
    write_key(&wrong_path, &key_bytes(), 0o600);
    let params = dir.join("params.toml");
    let mut child = Command::new(common::python())
        .arg(project_root().join("sitl/clients/hardening_param_client.py"))
        .arg("--key")
        .arg(&key_path)
        .arg("--wrong-key")
        .arg(&wrong_path)
        .args(["--param", "FXT_TLM_RATE", "--values", "5,3,7,2"])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("client starts");
    let mut lines = BufReader::new(child.stdout.take().expect("stdout")).lines();
    let ready: serde_json::Value =
        serde_json::from_str(&lines.next().expect("ready line").expect("read")).expect("json");
    let port = ready["port"].as_u64().expect("port");
    let mut f = Flight::new(name, Trajectory::Hover { altitude: 0.0 }, Some(60.0), 65.0)
        .stub(&["--signing-key"])
        .stub(&[key_path.to_str().expect("utf-8 path")]);
    f.signing_key = Some(key_path);
    f.accept_unsigned_telemetry = accept_unsigned_telemetry;
    f.fxtrack_gcs = Some(format!("udpout:127.0.0.1:{port}"));
    f.params_file = Some(params.clone());
    f.client = Some(Box::new(move |_ports| {
        std::thread::spawn(move || {
            let result = lines
                .map_while(Result::ok)
                .find_map(|l| serde_json::from_str::<serde_json::Value>(&l).ok())
                .unwrap_or(serde_json::Value::Null);
            let _ = child.wait();
            result
        })
    }));
    let (o, logs) = common::capture_logs(|| fly(f));
    let result = o.client.clone().expect("client ran");
    (o, result, logs, params)
}

fn check_signed_param_flight(name: &str, accept_unsigned_telemetry: bool) {
    let key = key_bytes();
    let (o, result, logs, params) = signed_param_flight(name, &key, accept_unsigned_telemetry);
    let gcs = o.report.gcs_link.clone().expect("gcs link");
    println!("client: {result}");
    println!("vehicle link: {:?}", o.report.vehicle_link);
    println!("gcs link: {gcs:?}");
    println!("pilot: {:?}", o.report.counts);
    // The signed flight works end to end: nothing on the vehicle link was refused by
    // either side, and with unsigned frames refused every frame fxtrack used was signed.
    assert!(o.report.succeeded(), "{:?}", o.report.phases);
    let v = o.report.vehicle_link.clone();
    assert_eq!((v.bad_signature, v.replayed, v.unsigned_dropped), (0, 0, 0));
    let stub = o.stub.summary.clone().expect("stub summary");
    assert_eq!(
        stub["bad_signatures"], 0,
        "the stub refused fxtrack's signatures"
    );
    // PARAM_SET: signed ones apply, the unsigned, wrong-key and replayed ones do not.
    assert_eq!(result["ok"], true, "{result}");
    assert_eq!(o.report.counts.param_changes, 2);
    assert!(gcs.bad_signature >= 1, "{gcs:?}");
    assert!(gcs.replayed >= 1, "{gcs:?}");
    if accept_unsigned_telemetry {
        assert_eq!(gcs.unsigned_dropped, 0);
        assert_eq!(o.report.counts.unsigned_dropped, 1, "the pilot dropped it");
    } else {
        assert!(gcs.unsigned_dropped >= 1, "the link dropped it: {gcs:?}");
        assert_eq!(o.report.counts.unsigned_dropped, 0);
    }
    let stored = std::fs::read_to_string(&params).expect("params file");
    assert!(stored.contains("FXT_TLM_RATE = 2"), "{stored}");
    // The key appears nowhere: logs at TRACE, the report, the parameter file.
    assert!(logs.len() > 1000, "logs captured: {} bytes", logs.len());
    assert!(leaks(logs.as_bytes(), &key).is_empty(), "key in the logs");
    let report = serde_json::to_string(&o.report).expect("report json");
    assert!(leaks(report.as_bytes(), &key).is_empty());
    assert!(leaks(stored.as_bytes(), &key).is_empty());
}

#[test]
fn signed_flight_and_param_set_policy() {
    check_signed_param_flight("signed-params", false);
}

#[test]
fn signed_flight_and_param_set_policy_with_unsigned_telemetry_accepted() {
    check_signed_param_flight("signed-params-unsigned-ok", true);
}

#[test]
fn vehicle_telemetry_must_be_signed_with_our_key_unless_configured() {
    let dir = key_dir("telemetry");
    let key_path = dir.join("key.bin");
    let other_path = dir.join("other.bin");
    write_key(&key_path, &key_bytes(), 0o600);
    write_key(&other_path, &key_bytes(), 0o600);
    let run = |name: &str, stub_key: Option<&Path>, accept: bool| {
        let mut f = Flight::new(name, Trajectory::Hover { altitude: 0.0 }, Some(3.0), 8.0);
        if let Some(k) = stub_key {
            f = f.stub(&["--signing-key", k.to_str().expect("utf-8")]);
        }
        f.signing_key = Some(key_path.clone());
        f.accept_unsigned_telemetry = accept;
        // A refused vehicle is never identified, so only the wall clock ends that session
        // (3 s: hundreds of frames to drop at the stub's pace); an accepted one flies to its
        // end under the default hang guard.
        if !accept {
            f.wall_limit = 3.0;
        }
        fly(f)
    };
    // An unsigned vehicle: every frame dropped, the vehicle never identified.
    let o = run("telemetry-unsigned", None, false);
    println!("unsigned vehicle: {:?}", o.report.vehicle_link);
    assert!(o.report.autopilot.is_none(), "{:?}", o.report.phases);
    assert!(o.report.vehicle_link.unsigned_dropped > 0);
    assert_eq!(o.report.vehicle_link.delivered, 0);
    // A vehicle signing with another key: the same.
    let o = run("telemetry-other-key", Some(&other_path), false);
    println!("other key: {:?}", o.report.vehicle_link);
    assert!(o.report.autopilot.is_none(), "{:?}", o.report.phases);
    assert!(o.report.vehicle_link.bad_signature > 0);
    assert_eq!(o.report.vehicle_link.delivered, 0);
    // Unsigned telemetry accepted by configuration: the unsigned vehicle flies.
    let o = run("telemetry-unsigned-accepted", None, true);
    assert!(o.report.succeeded(), "{:?}", o.report.phases);
}
