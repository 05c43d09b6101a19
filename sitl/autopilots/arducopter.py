"""One flight against ArduCopter SITL built from ArduPilot's source, scored by SIM_STATE.

The autopilot runs with fresh parameters and storage (``-w`` in an empty folder per flight);
the harness is the ground station on SERIAL0 (TCP 5760 + 10 I, which ArduCopter SITL waits
for): it sets parameters, records SIM_STATE (truth), LOCAL_POSITION_NED, ATTITUDE and
POSITION_TARGET_LOCAL_NED, and takes off in GUIDED. The controller under test talks on
SERIAL1 (TCP 5762 + 10 I): fxtrack (``fly``), or the harness itself streaming the same
reference to ArduPilot's own position controller as position + velocity + acceleration
setpoints (type mask 0x0C00), or a recorded excitation (step, chirp) for the traces.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import common
from .common import Processes, Recorder, Reference, wait_for
from .score import geodetic_to_ned

#: SITL's default test location (CMAC, Canberra), lat, lon, alt AMSL, heading.
HOME = "-35.363261,149.165230,584,353"
GUIDED = 4
TAKEOFF_ALT = 10.0


@dataclass
class ApOptions:
    """Where ArduCopter is and how to fly it."""

    tree: Path  # ArduPilot source tree with build/sitl/bin/arducopter
    instance: int = 0
    ap_params: dict[str, float] = field(default_factory=dict)  # set before takeoff

    @property
    def binary(self) -> Path:
        """The SITL executable."""
        return self.tree / "build" / "sitl" / "bin" / "arducopter"

    @property
    def defaults(self) -> Path:
        """The copter defaults ArduPilot's own autotest uses."""
        return self.tree / "Tools" / "autotest" / "default_params" / "copter.parm"

    def port(self, serial: int) -> int:
        """TCP port of SERIALn for this instance."""
        return 5760 + 10 * self.instance + serial + (1 if serial else 0)


def _truth(msg: Any, st: Any) -> tuple[float, ...] | None:
    if st.origin is None:
        return None
    lat = msg.lat_int if getattr(msg, "lat_int", 0) else msg.lat * 1e7
    lon = msg.lon_int if getattr(msg, "lon_int", 0) else msg.lon * 1e7
    n, e, d = geodetic_to_ned(float(lat), float(lon), msg.alt, st.origin)
    return (n, e, d, msg.vn, msg.ve, msg.vd)


def _attitude(msg: Any) -> tuple[float, float, float]:
    return (msg.roll, msg.pitch, msg.yaw)


class ArduCopter:
    """A running ArduCopter SITL with the harness's ground-station link."""

    def __init__(self, opts: ApOptions, run_dir: Path) -> None:
        from pymavlink import mavutil  # imported here so `--help` works without it

        self.mavutil = mavutil
        self.opts = opts
        self.run_dir = run_dir
        self.procs = Processes()
        work = run_dir / "ardupilot"
        work.mkdir(parents=True, exist_ok=True)
        if not opts.binary.is_file():
            raise FileNotFoundError(f"{opts.binary}: build ArduCopter SITL first (see docs/real-autopilots.md)")
        self._start(work)
        self.conn = self._connect(opts.port(0))
        self.rec = Recorder(self.conn, run_dir, "SIM_STATE", _truth, _attitude)
        self.rec.start()
        wait_for("ArduCopter's heartbeat", lambda: self.rec.state.heartbeat is not None, 30)
        for msg_id, hz in ((108, 50), (32, 50), (85, 50), (30, 50), (49, 1)):
            self.command(511, msg_id, 1e6 / hz)

    def _start(self, work: Path, tries: int = 10) -> None:
        """Starts ArduCopter, again while its ports are still held by the previous flight
        (its sockets linger in TIME_WAIT for up to a minute and it binds without reuse)."""
        log = self.run_dir / "arducopter.log"
        argv = [str(self.opts.binary), "--model", "+", "--speedup", "1", "-I", str(self.opts.instance),
                "--home", HOME, "--defaults", str(self.opts.defaults), "-w"]
        for _ in range(tries):
            p = self.procs.start("arducopter", argv, cwd=work, log=log)
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline and "bind failed" not in log.read_text(errors="replace"):
                time.sleep(0.2)
            if "bind failed" not in log.read_text(errors="replace"):
                return
            self.procs.stop_all()
            self.procs.children.remove(("arducopter", p))
            time.sleep(10.0)
        raise OSError(f"ArduCopter could not bind its ports (see {log})")

    def _connect(self, port: int) -> Any:
        deadline = time.monotonic() + 30
        while True:
            try:
                return self.mavutil.mavlink_connection(
                    f"tcp:127.0.0.1:{port}", source_system=255, source_component=190,
                    autoreconnect=False,
                )
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)

    def command(self, cmd: int, *params: float) -> None:
        """COMMAND_LONG to the autopilot (sysid 1, compid 1)."""
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, 1, cmd, 0, *p)

    def set_param(self, name: str, value: float, timeout: float = 5.0) -> None:
        """PARAM_SET until the echo carries ``value``."""
        st = self.rec.state
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.conn.mav.param_set_send(1, 1, name.encode(), value, 9)
            t0 = time.monotonic()
            while time.monotonic() - t0 < 0.5:
                if abs(st.params.get(name, math.nan) - value) < 1e-4:
                    return
                time.sleep(0.05)
        raise TimeoutError(f"ArduCopter did not confirm {name}={value}")

    def mode(self) -> int | None:
        """The current custom mode."""
        hb = self.rec.state.heartbeat
        return None if hb is None else hb.custom_mode

    def armed(self) -> bool:
        """Whether the heartbeat says armed."""
        hb = self.rec.state.heartbeat
        return hb is not None and bool(hb.base_mode & 128)

    def altitude(self) -> float:
        """Height above the EKF origin from LOCAL_POSITION_NED (m, up)."""
        lpn = self.rec.state.lpn
        return -lpn.z if lpn is not None else 0.0

    def wait_ready(self) -> None:
        """Waits until the EKF has an origin and a position estimate."""
        wait_for("an EKF origin", lambda: self.rec.state.origin is not None, 90, 0.5)
        wait_for("a position estimate", lambda: self.rec.state.lpn is not None, 60, 0.5)

    def take_off(self) -> None:
        """GUIDED, arm (retrying while pre-arm checks settle), NAV_TAKEOFF, hover settled."""
        self.command(176, 1, GUIDED)
        wait_for("GUIDED", lambda: self.mode() == GUIDED, 10)
        deadline = time.monotonic() + 120
        while not self.armed():
            if time.monotonic() > deadline:
                raise TimeoutError("ArduCopter refused to arm for 120 s (see statustext.log)")
            self.command(400, 1)
            time.sleep(2.0)
        self.command(22, 0, 0, 0, 0, 0, 0, TAKEOFF_ALT)
        wait_for("the takeoff climb", lambda: self.altitude() > TAKEOFF_ALT - 0.3, 60)
        time.sleep(5.0)

    def close(self) -> None:
        """Stops the recorder and the autopilot."""
        self.rec.close()
        try:
            self.conn.close()
        except Exception:
            pass
        self.procs.stop_all()


def fly_own(ap: ArduCopter, ref: Reference, duration: float, rate: float = 50.0) -> None:
    """ArduPilot's own position controller flies ``ref``: pos + vel + acc setpoints on
    SERIAL1 at ``rate`` Hz; the setpoints go to ``flight.csv`` in fxtrack's column names."""
    conn = ap._connect(ap.opts.port(1))
    lpn = ap.rec.state.lpn

    def send(p: tuple[float, ...], v: tuple[float, ...], a: tuple[float, ...]) -> None:
        conn.mav.set_position_target_local_ned_send(0, 1, 1, 1, 0x0C00, *p, *v, *a, 0, 0)

    try:
        common.stream_reference(ap.run_dir / "flight.csv", send, lambda: ap.rec.state.t_boot,
                                ref, (lpn.x, lpn.y, lpn.z), duration, rate)
    finally:
        conn.close()


def fly_fxtrack(ap: ArduCopter, fxtrack: Path, ref: Reference, duration: float, args: list[str]) -> int:
    """``fxtrack fly`` on SERIAL1; its flight log becomes ``flight.csv``. Returns its exit code."""
    return common.fly_fxtrack(ap.run_dir, fxtrack, f"tcpout:127.0.0.1:{ap.opts.port(1)}", ref, duration, args, arm=False, timeout=duration + 120)


def excite(ap: ArduCopter, signal: str, axis: int, rate: float = 50.0) -> None:
    """Acceleration-only setpoints (mask 0x0C3F) on SERIAL1 exciting one axis
    (:func:`common.excitation`); logged to ``command.csv``."""
    conn = ap._connect(ap.opts.port(1))

    def send(a: list[float]) -> None:
        conn.mav.set_position_target_local_ned_send(0, 1, 1, 1, 0x0C3F, 0, 0, 0, 0, 0, 0, *a, 0, 0)

    try:
        common.stream_excitation(ap.run_dir / "command.csv", send, lambda: ap.rec.state.t_boot,
                                 signal, axis, rate)
    finally:
        conn.close()
