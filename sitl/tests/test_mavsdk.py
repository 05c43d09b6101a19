"""MAVSDK itself against the stub: its example flows for both personalities.

The flows (mavsdk_flows.py) run in a separate environment, ``target/sitl-interop-venv``, built
here from ``sitl/requirements-interop.txt`` on first use (pip; rebuilt when that file changes;
serialised with a lock file so parallel runs do not race). A failing build fails the test,
it never skips. The stub listens on an ephemeral port (``udpin:127.0.0.1:0``) and MAVSDK
sends to it (``udpout://``), so no fixed port is used.
"""

from __future__ import annotations

import fcntl
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from mavclient import SITL_DIR, Stub

ROOT = SITL_DIR.parent
REQS = SITL_DIR / "requirements-interop.txt"
VENV = ROOT / "target" / "sitl-interop-venv"
FLOWS = Path(__file__).resolve().parent / "mavsdk_flows.py"


def interop_python() -> Path:
    """The interop venv's interpreter, building the venv if missing or out of date."""
    want = REQS.read_text()
    python, stamp = VENV / "bin" / "python", VENV / "fxtrack-requirements.txt"
    VENV.parent.mkdir(parents=True, exist_ok=True)
    with open(VENV.parent / "sitl-interop-venv.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if python.exists() and stamp.exists() and stamp.read_text() == want:
            return python
        for cmd in ([sys.executable, "-m", "venv", "--clear", str(VENV)],
                    [str(python), "-m", "pip", "install", "-q", "-r", str(REQS)]):
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
            assert r.returncode == 0, f"{' '.join(cmd)} failed:\n{r.stdout}\n{r.stderr}"
        stamp.write_text(want)
        return python


def run_flow(autopilot: str, flow: str, extra: list[str] = ()) -> list[dict[str, Any]]:
    python = interop_python()
    stub = Stub(["--autopilot", autopilot, "--start", "landed:0,0", "--connection",
                 "udpin:127.0.0.1:0", "--gcs", "none", "--speed", "2", "--duration", "200",
                 *extra])
    try:
        port = stub.ready["link_port"]
        r = subprocess.run([str(python), str(FLOWS), "--url", f"udpout://127.0.0.1:{port}",
                            "--autopilot", autopilot, "--flow", flow],
                           capture_output=True, text=True, timeout=120)
        lines = [json.loads(x) for x in r.stdout.splitlines() if x.startswith("{")]
        assert r.returncode == 0, f"{flow} failed:\n{r.stdout}\n{r.stderr[-3000:]}"
        assert stub.proc.poll() is None, "stub exited during the flow"
    finally:
        stub.kill()
    assert lines[-1] == {"flow": flow, "ok": True}
    return lines


def pick(lines: list[dict[str, Any]], key: str) -> Any:
    found = [x[key] for x in lines if key in x]
    assert found, f"no {key!r} in {lines}"
    return found[0]


ALL_OK = {"is_gyrometer_calibration_ok": True, "is_accelerometer_calibration_ok": True,
          "is_magnetometer_calibration_ok": True, "is_local_position_ok": True,
          "is_global_position_ok": True, "is_home_position_ok": True, "is_armable": True}


@pytest.mark.parametrize("autopilot,kind", [("px4", "1"), ("ardupilot", "2")])
def test_mavsdk_telemetry_health_and_home(autopilot: str, kind: str) -> None:
    # ArduPilot SITL's default home (CMAC, Canberra), to see --home reach MAVSDK; the "="
    # form because argparse would take a leading "-35" for an option.
    lines = run_flow(autopilot, "telemetry", ["--home=-35.363261,149.165230,584"])
    assert pick(lines, "autopilot") == kind          # MAVSDK Autopilot enum: 1 Px4, 2 ArduPilot
    assert pick(lines, "health") == ALL_OK
    lat, lon, alt, rel = pick(lines, "home")
    assert (lat, lon, rel) == (pytest.approx(-35.363261, abs=1e-7),
                               pytest.approx(149.16523, abs=1e-7), 0.0)
    assert alt == pytest.approx(584.0, abs=0.01)
    assert pick(lines, "position")[:2] == [pytest.approx(lat, abs=1e-7),
                                           pytest.approx(lon, abs=1e-7)]
    assert pick(lines, "gps") == [12, 3]             # 12 satellites, 3D fix
    volts, remaining = pick(lines, "battery")
    assert volts == pytest.approx(16.8, abs=0.05) and 99.0 <= remaining <= 100.0
    assert pick(lines, "landed_state") == "ON_GROUND" and pick(lines, "in_air") is False


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_mavsdk_takeoff_and_land(autopilot: str) -> None:
    lines = run_flow(autopilot, "takeoff_and_land")
    # PX4: MIS_TAKEOFF_ALT read (2.5 default) and set; ArduPilot: MAVSDK keeps it (2.0).
    assert pick(lines, "takeoff_alt") == (2.5 if autopilot == "px4" else 2.0)
    assert pick(lines, "takeoff_alt_set") == 4.0
    if autopilot == "px4":
        assert pick(lines, "rtl_alt") == 60.0
    else:
        assert pick(lines, "rtl_alt_error") == "PARAMETER_ERROR"  # as on a real ArduCopter
    assert pick(lines, "climbed_to") > 3.7           # the 4 m set above, not the default
    # The watcher may or may not see the ON_GROUND before arming, depending on timing.
    states = pick(lines, "landed_states")
    assert states in (["TAKING_OFF", "IN_AIR", "LANDING", "ON_GROUND"],
                      ["ON_GROUND", "TAKING_OFF", "IN_AIR", "LANDING", "ON_GROUND"])


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_mavsdk_offboard_position_ned(autopilot: str) -> None:
    lines = run_flow(autopilot, "offboard_position_ned")
    assert pick(lines, "offboard_active") is True
    n, e, d = pick(lines, "reached")
    assert abs(n - 5.0) < 0.3 and abs(e) < 0.3 and abs(d + 5.0) < 0.3
    assert abs(pick(lines, "heading") - 90.0) < 5.0
    assert pick(lines, "landed") is True
