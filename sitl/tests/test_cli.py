"""The command line contract: ready/summary lines, exit codes, signals, file output."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mavclient import SITL_DIR, Client, Stub, read_truth
from fxsitl.cli import parse_config
from fxsitl.truth import TRUTH_HEADER

REPO = SITL_DIR.parent


def run_cli(args: list[str], **kw: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "fxsitl", *args], cwd=SITL_DIR,
                          capture_output=True, text=True, timeout=30, **kw)  # type: ignore[call-overload]


BAD_ARGS = [
    ["--autopilot", "betaflight"],
    ["--model", "blimp"],
    ["--drop", "1.5"],
    ["--rate", "0"],
    ["--speed", "-1"],
    ["--lag", "nan"],
    ["--start", "airborne:0,0,5"],     # below ground
    ["--start", "landed:1,2,3"],
    ["--disturbance", "wind:1,2"],
    ["--blackout", "3:1"],
    ["--model", "rigidbody", "--mass", "3"],   # cannot hover on 4 x 5 N
    ["--allow-unsigned"],
    ["--reject-offboard", "-1"],
    ["--max-thrust", "1"],
    ["--sysid", "0"],
    ["--no-such-option"],
]


@pytest.mark.parametrize("args", BAD_ARGS)
def test_bad_arguments_are_rejected_by_the_parser(args: list[str],
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        parse_config(args)
    assert e.value.code == 2
    assert "error" in capsys.readouterr().err


@pytest.mark.parametrize("args", [BAD_ARGS[0], BAD_ARGS[6]])
def test_bad_arguments_exit_2(args: list[str]) -> None:
    r = run_cli(args + ["--gcs", "none", "--duration", "0.1"])
    assert r.returncode == 2, r.stderr
    assert r.stdout == ""


def test_good_arguments_parse() -> None:
    cfg = parse_config(["--autopilot", "ardupilot", "--model", "rigidbody", "--start",
                        "landed:1,2", "--blackout", "1:2", "--disturbance", "wind:1,0,0",
                        "--gcs", "none", "--latency-ms", "30"])
    assert cfg.autopilot == "ardupilot" and cfg.model == "rigidbody" and cfg.gcs is None
    assert cfg.start.pos == (1.0, 2.0, 0.0) and cfg.blackout == (1.0, 2.0)
    assert cfg.disturbance.force(0.0) == (1.0, 0.0, 0.0) and cfg.latency_ms == 30.0


def test_bad_signing_key_exit_2(tmp_path: Path) -> None:
    key = tmp_path / "short.key"
    key.write_bytes(b"x" * 31)
    assert run_cli(["--signing-key", str(key)]).returncode == 2


def test_other_errors_exit_1(tmp_path: Path) -> None:
    r = run_cli(["--gcs", "none", "--duration", "0.1",
                 "--truth", str(tmp_path / "missing-dir" / "t.csv")])
    assert r.returncode == 1 and "cannot start" in r.stderr


def test_ready_and_summary_lines_and_truth_header(tmp_path: Path) -> None:
    c = Client()
    truth = tmp_path / "t.csv"
    try:
        stub = Stub(["--connection", f"udpout:127.0.0.1:{c.port}", "--gcs", "none",
                     "--duration", "0.5", "--speed", "10", "--truth", str(truth)])
        assert set(stub.ready) == {"event", "link_port", "gcs_port"}
        assert stub.ready["event"] == "ready" and stub.ready["gcs_port"] is None
        # The reported port is the one the stub's datagrams come from.
        addr = None
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and addr is None:
            if select.select([c.conn.port], [], [], 0.5)[0]:
                _, addr = c.conn.port.recvfrom(65535)
        assert addr is not None and addr[1] == stub.ready["link_port"]
        assert stub.wait() == 0
    finally:
        stub.kill()
        c.close()
    s = stub.summary
    assert s is not None and s["exit_code"] == 0 and s["sim_time"] == 0.5
    for key in ("setpoints_accepted", "setpoints_rejected", "lockstep_misses", "wall_time",
                "sim_time", "mode_changes", "final"):
        assert key in s
    assert set(s["final"]) >= {"x", "y", "z", "vx", "vy", "vz", "mode", "armed"}
    lines = truth.read_text().splitlines()
    assert lines[0] == TRUTH_HEADER
    assert lines[0] == ("t,x,y,z,vx,vy,vz,roll,pitch,yaw,acmd_x,acmd_y,acmd_z,aapp_x,aapp_y,"
                        "aapp_z,dist_x,dist_y,dist_z,mode,armed,offboard")
    rows = read_truth(truth)
    assert len(rows) == 26 and rows[0]["t"] == 0.0 and rows[-1]["t"] == 0.5
    assert rows[0]["mode"] == "HOLD" and rows[0]["armed"] == 1 and rows[0]["z"] == -10.0


def test_gcs_port_reported(tmp_path: Path) -> None:
    c = Client()
    g = Client(255, 190)
    try:
        stub = Stub(["--connection", f"udpout:127.0.0.1:{c.port}",
                     "--gcs", f"udpout:127.0.0.1:{g.port}", "--duration", "0.2", "--speed", "10"])
        assert isinstance(stub.ready["gcs_port"], int)
        hb = g.wait_for("HEARTBEAT", timeout=5)
        assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
        assert stub.wait() == 0
    finally:
        stub.kill()
        c.close()
        g.close()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_flushes_and_exits_0(tmp_path: Path, sig: int) -> None:
    c = Client()
    truth, events = tmp_path / "t.csv", tmp_path / "e.jsonl"
    try:
        stub = Stub(["--connection", f"udpout:127.0.0.1:{c.port}", "--gcs", "none",
                     "--truth", str(truth), "--events", str(events), "--speed", "5"])
        c.wait_for("LOCAL_POSITION_NED", cond=lambda m: m.time_boot_ms >= 500)
        stub.proc.send_signal(sig)
        assert stub.wait(timeout=10) == 0
    finally:
        stub.kill()
        c.close()
    assert stub.summary is not None and stub.summary["exit_code"] == 0
    rows = read_truth(truth)
    assert len(rows) > 20 and rows[-1]["t"] >= 0.5
    assert truth.read_text().endswith("\n")


def test_runs_from_the_worktree_root_with_pythonpath() -> None:
    env = dict(os.environ, PYTHONPATH=str(SITL_DIR))
    r = subprocess.run([sys.executable, "-m", "fxsitl", "--gcs", "none", "--duration", "0.2",
                        "--speed", "20", "--connection", "udpout:127.0.0.1:9"],
                       cwd=REPO, env=env, capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    lines = [json.loads(x) for x in r.stdout.splitlines()]
    assert [x["event"] for x in lines] == ["ready", "summary"]


def test_udpin_on_port_0_reports_the_port_and_answers_the_first_peer() -> None:
    """The other way round: the stub listens on an ephemeral port, the companion connects to
    the reported ``link_port`` and gets telemetry once it has sent something."""
    stub = Stub(["--connection", "udpin:127.0.0.1:0", "--gcs", "none", "--duration", "1",
                 "--speed", "4"])
    port = stub.ready["link_port"]
    assert isinstance(port, int) and port > 0
    from mavclient import mavutil
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                      source_component=191)
    try:
        conn.mav.heartbeat_send(18, 8, 0, 0, 4)
        m = conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5)
        assert m is not None and m.get_srcSystem() == 1
        assert stub.wait() == 0
    finally:
        stub.kill()
        conn.close()
