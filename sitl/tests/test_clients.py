"""Off-the-shelf client logic: pymavlink's own high-level helpers (the ones MAVProxy-style
tools use) must decode the stub's modes and drive it, for both autopilots. Free running."""

from __future__ import annotations

import time
from typing import Any

import pytest

from mavclient import Stub, mavutil


def _connect(args: list[str]) -> tuple[Any, Stub]:
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255,
                                      source_component=190)
    port = conn.port.getsockname()[1]
    stub = Stub(["--connection", f"udpout:127.0.0.1:{port}", "--gcs", "none",
                 "--speed", "4", "--duration", "60", *args])
    assert conn.wait_heartbeat(timeout=5) is not None
    return conn, stub


def _wait_mode(conn: Any, name: str, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if conn.flightmode == name:
            return
    raise AssertionError(f"mode {conn.flightmode!r}, wanted {name!r}")


def _close(conn: Any, stub: Stub) -> None:
    stub.proc.terminate()
    stub.wait(timeout=10)
    stub.kill()
    conn.close()


@pytest.mark.parametrize("autopilot,start,change", [
    ("px4", "LOITER", "POSCTL"),        # pymavlink calls PX4's AUTO.LOITER "LOITER"
    ("ardupilot", "LOITER", "GUIDED"),
])
def test_pymavlink_decodes_and_sets_modes(autopilot: str, start: str, change: str) -> None:
    conn, stub = _connect(["--autopilot", autopilot])
    try:
        _wait_mode(conn, start)
        assert conn.motors_armed()
        assert change in conn.mode_mapping()
        conn.set_mode(change)
        _wait_mode(conn, change)
        conn.param_fetch_all()
        deadline = time.monotonic() + 5
        want = 14 if autopilot == "px4" else 4
        while time.monotonic() < deadline and len(conn.params) < want:
            conn.recv_match(blocking=True, timeout=0.2)
        assert len(conn.params) == want
    finally:
        _close(conn, stub)


def test_pymavlink_arms_and_disarms_ardupilot_on_the_ground() -> None:
    conn, stub = _connect(["--autopilot", "ardupilot", "--start", "landed:0,0"])
    try:
        _wait_mode(conn, "STABILIZE")
        assert not conn.motors_armed()
        conn.arducopter_arm()
        conn.motors_armed_wait()
        conn.arducopter_disarm()
        conn.motors_disarmed_wait()
    finally:
        _close(conn, stub)
