"""One flight against PX4 SITL with its SIH simulator (no Gazebo), scored by SIH's truth.

PX4 starts with fresh parameters and storage (``-w`` into an empty folder per flight). The
harness is the ground station on PX4's GCS link (PX4 sends to UDP 14550; the harness listens
there) and records HIL_STATE_QUATERNION (SIH's ground truth), LOCAL_POSITION_NED and the
target. The controller under test uses PX4's offboard link (PX4 sends to UDP 14540 + N):
fxtrack arms, takes off and enters OFFBOARD itself (``--arm``), or the harness takes off with
NAV_TAKEOFF and streams the same reference to PX4's own position controller as position +
velocity + acceleration setpoints in OFFBOARD.

This PX4 (SIH of 2024) has no wind model: the wind cell is ArduPilot's only.
"""

from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from . import common
from .common import Processes, Recorder, Reference, wait_for
from .score import geodetic_to_ned

OFFBOARD = 6 << 16
TAKEOFF_ALT = 5.0
#: Parameters of integer type (PX4 packs them byte-wise into PARAM_SET's float).
INT_PARAMS = {"COM_RCL_EXCEPT", "NAV_RCL_ACT", "COM_RC_IN_MODE", "NAV_DLL_ACT", "COM_OBL_RC_ACT", "COM_DISARM_PRFLT"}


@dataclass
class Px4Options:
    """Where PX4 is."""

    tree: Path
    build: Path
    instance: int = 0

    @property
    def binary(self) -> Path:
        """The px4 executable."""
        return self.build / "bin" / "px4"


def _quat_tilt(q: list[float]) -> tuple[float, float, float]:
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def _truth(msg: Any, st: Any) -> tuple[float, ...] | None:
    if st.origin is None:
        return None
    n, e, d = geodetic_to_ned(float(msg.lat), float(msg.lon), msg.alt / 1000.0, st.origin)
    return (n, e, d, msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0)


class Px4:
    """A running PX4 SIH with the harness's ground-station link."""

    def __init__(self, opts: Px4Options, run_dir: Path) -> None:
        from pymavlink import mavutil

        self.mavutil = mavutil
        self.opts = opts
        self.run_dir = run_dir
        self.procs = Processes()
        if not opts.binary.is_file():
            raise FileNotFoundError(f"{opts.binary}: build PX4 SITL first (see docs/real-autopilots.md)")
        root = run_dir / "px4"
        root.mkdir(parents=True, exist_ok=True)
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{14550 + opts.instance}", source_system=255, source_component=190
        )
        self.procs.start(
            "px4",
            [str(opts.binary), "-i", str(opts.instance), "-d", "-w", str(root), str(opts.build / "etc")],
            cwd=root, log=run_dir / "px4.log",
            env={"PX4_SYS_AUTOSTART": "10040", "PX4_SIMULATOR": "sihsim", "PX4_SIM_MODEL": "sihsim_quadx"},
        )
        self.rec = Recorder(self.conn, run_dir, "HIL_STATE_QUATERNION", _truth, lambda m: _quat_tilt(list(m.attitude_quaternion)))
        self.rec.start()
        wait_for("PX4's heartbeat", lambda: self.rec.state.heartbeat is not None, 60)
        self.sysid = self.rec.state.heartbeat.get_srcSystem()
        for msg_id, hz in ((115, 50), (32, 50), (85, 50), (49, 1)):
            self.command(511, msg_id, 1e6 / hz)

    def command(self, cmd: int, *params: float) -> None:
        """COMMAND_LONG to the autopilot."""
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(self.opts.instance + 1, 1, cmd, 0, *p)

    def set_param(self, name: str, value: float, timeout: float = 5.0) -> None:
        """PARAM_SET (integers packed byte-wise) until PX4 echoes the value."""
        if name in INT_PARAMS:
            wire = struct.unpack("<f", struct.pack("<i", int(value)))[0]
            ptype = 6
        else:
            wire, ptype = value, 9
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.conn.mav.param_set_send(self.opts.instance + 1, 1, name.encode(), wire, ptype)
            t0 = time.monotonic()
            while time.monotonic() - t0 < 0.5:
                got = self.rec.state.params.get(name)
                if got is not None and (got == wire or abs(got - wire) < 1e-5):
                    return
                time.sleep(0.05)
        raise TimeoutError(f"PX4 did not confirm {name}={value}")

    def set_wind(self, speed: float, direction: float, turbulence: float) -> None:
        """This SIH has no wind model."""
        raise RuntimeError("PX4 SIH of this version has no wind model")

    def wait_ready(self) -> None:
        """Waits for an EKF origin and a position estimate, then for the ground checks."""
        wait_for("an EKF origin", lambda: self.rec.state.origin is not None, 90, 0.5)
        wait_for("a position estimate", lambda: self.rec.state.lpn is not None, 60, 0.5)
        # No RC in SITL: let OFFBOARD run without one (the documented SITL exceptions).
        self.set_param("COM_RCL_EXCEPT", 4)
        self.set_param("NAV_RCL_ACT", 0)
        self.set_param("NAV_DLL_ACT", 0)

    def armed(self) -> bool:
        """Whether the heartbeat says armed."""
        hb = self.rec.state.heartbeat
        return hb is not None and bool(hb.base_mode & 128)

    def take_off(self) -> None:
        """Arm (retrying while preflight checks settle) and NAV_TAKEOFF to TAKEOFF_ALT."""
        self.set_param("MIS_TAKEOFF_ALT", TAKEOFF_ALT)
        deadline = time.monotonic() + 120
        while not self.armed():
            if time.monotonic() > deadline:
                raise TimeoutError("PX4 refused to arm for 120 s (see statustext.log)")
            self.command(400, 1)
            time.sleep(2.0)
        lpn = lambda: self.rec.state.lpn  # noqa: E731
        start = -lpn().z
        deadline = time.monotonic() + 60
        # NAV_TAKEOFF again while the vehicle has not started climbing (a command sent in
        # the same second as the arming can be dropped).
        # Done when the climb has stopped above 2 m (PX4 SIH's estimate settles somewhat
        # below MIS_TAKEOFF_ALT).
        settled = 0
        while settled < 4:
            if time.monotonic() > deadline:
                raise TimeoutError("timed out after 60 s waiting for the takeoff climb")
            if -lpn().z < start + 0.2:
                self.command(22, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
            settled = settled + 1 if -lpn().z > 2.0 and abs(lpn().vz) < 0.15 else 0
            time.sleep(1.0)
        time.sleep(3.0)

    def close(self) -> None:
        """Stops the recorder and PX4."""
        self.rec.close()
        self.procs.stop_all()
        try:
            self.conn.close()
        except Exception:
            pass


def _offboard_link(v: Px4) -> Any:
    """A connection on PX4's offboard link (PX4 sends to 14540 + N), its heartbeat heard."""
    conn = v.mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{14540 + v.opts.instance}", source_system=255, source_component=191
    )
    conn.wait_heartbeat(timeout=10)
    return conn


def _enter_offboard(v: Px4, conn: Any, hold: Callable[[], None], rate: float) -> None:
    """Streams ``hold`` for 1.5 s (PX4 wants a stream before OFFBOARD), then requests
    OFFBOARD, streaming on, until the heartbeat shows it (10 s at most)."""
    for _ in range(int(1.5 * rate)):
        hold()
        time.sleep(1 / rate)
    deadline = time.monotonic() + 10
    while v.rec.state.heartbeat.custom_mode != OFFBOARD:
        if time.monotonic() > deadline:
            raise TimeoutError("PX4 did not enter OFFBOARD")
        conn.mav.command_long_send(v.opts.instance + 1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)
        for _ in range(int(0.5 * rate)):
            hold()
            time.sleep(1 / rate)


def fly_own(v: Px4, ref: Reference, duration: float, rate: float = 50.0) -> None:
    """PX4's own position controller flies ``ref`` in OFFBOARD (pos + vel + acc, 0x0C00)."""
    conn = _offboard_link(v)
    lpn = v.rec.state.lpn
    origin = (lpn.x, lpn.y, lpn.z)
    sys_id = v.opts.instance + 1

    def send(p: tuple[float, ...], vel: tuple[float, ...], a: tuple[float, ...]) -> None:
        conn.mav.set_position_target_local_ned_send(0, sys_id, 1, 1, 0x0C00, *p, *vel, *a, 0, 0)

    try:
        _enter_offboard(v, conn, lambda: send(origin, (0, 0, 0), (0, 0, 0)), rate)
        common.stream_reference(v.run_dir / "flight.csv", send, lambda: v.rec.state.t_boot,
                                ref, origin, duration, rate)
    finally:
        conn.close()


def fly_fxtrack(v: Px4, fxtrack: Path, ref: Reference, duration: float, args: list[str]) -> int:
    """``fxtrack fly --arm`` on PX4's offboard link; returns its exit code."""
    return common.fly_fxtrack(v.run_dir, fxtrack, f"udpin:127.0.0.1:{14540 + v.opts.instance}", ref, duration, args, arm=True, timeout=duration + 180)


def excite(v: Px4, signal: str, axis: int, rate: float = 50.0) -> None:
    """Acceleration-only setpoints in OFFBOARD exciting one axis (:func:`common.excitation`);
    logged to ``command.csv``."""
    conn = _offboard_link(v)
    sys_id = v.opts.instance + 1

    def send(a: list[float]) -> None:
        conn.mav.set_position_target_local_ned_send(0, sys_id, 1, 1, 0x0C3F, 0, 0, 0, 0, 0, 0, *a, 0, 0)

    try:
        _enter_offboard(v, conn, lambda: send([0.0, 0.0, 0.0]), rate)
        common.stream_excitation(v.run_dir / "command.csv", send, lambda: v.rec.state.t_boot,
                                 signal, axis, rate)
    finally:
        conn.close()
