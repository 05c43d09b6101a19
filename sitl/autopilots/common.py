"""What the ArduCopter and PX4 SITL runners share: the reference, the link recorder, processes.

The reference here is the same function fxtrack flies (src/trajectory.rs and the smoothstep
blend of src/pilot/plan.rs), so the autopilot's own position controller can be handed the
very same path; ``tests`` check the two agree on a recorded fxtrack log.
"""

from __future__ import annotations

import csv
import math
import os
import shutil
import signal
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Callable, Iterator


@dataclass(frozen=True)
class Reference:
    """A named fxtrack trajectory relative to its start point, in local NED."""

    kind: str  # figure8, circle or hover
    size: float = 2.0  # figure8: half-length along x; circle: radius (m)
    period: float = 20.0  # s
    blend: float = 2.0  # s, smoothstep blend-in from rest

    def raw(self, t: float) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        """p, v, a of the trajectory itself (z-up built-ins at altitude 0: z = 0)."""
        t = max(t, 0.0)
        a = self.size
        w = 2.0 * math.pi / self.period
        if self.kind == "figure8":
            s, c = math.sin(w * t), math.cos(w * t)
            s2, c2 = math.sin(2 * w * t), math.cos(2 * w * t)
            return (
                (a * s, 0.5 * a * s2, 0.0),
                (a * w * c, a * w * c2, 0.0),
                (-a * w * w * s, -2.0 * a * w * w * s2, 0.0),
            )
        if self.kind == "circle":
            s, c = math.sin(w * t), math.cos(w * t)
            return (
                (a * (c - 1.0), a * s, 0.0),
                (-a * w * s, a * w * c, 0.0),
                (-a * w * w * c, -a * w * w * s, 0.0),
            )
        if self.kind == "hover":
            return ((0.0, 0.0, 0.0),) * 3
        raise ValueError(f"unknown trajectory {self.kind!r}: figure8, circle or hover")

    def at(self, t: float, origin: tuple[float, float, float]) -> tuple[tuple[float, ...], ...]:
        """``origin + b(t/T) r(t)`` with its derivatives, as fxtrack's plan blends it."""
        p, v, acc = self.raw(t)
        if self.blend <= 0.0:
            b, db, ddb = 1.0, 0.0, 0.0
        else:
            s = t / self.blend
            if s <= 0.0:
                b, db, ddb = 0.0, 0.0, 0.0
            elif s >= 1.0:
                b, db, ddb = 1.0, 0.0, 0.0
            else:
                b = 10 * s**3 - 15 * s**4 + 6 * s**5
                db = (30 * s**2 - 60 * s**3 + 30 * s**4) / self.blend
                ddb = (60 * s - 180 * s**2 + 120 * s**3) / self.blend**2
        pos = tuple(o + x * b for o, x in zip(origin, p))
        vel = tuple(x * db + y * b for x, y in zip(p, v))
        acc2 = tuple(x * ddb + 2 * y * db + z * b for x, y, z in zip(p, v, acc))
        return pos, vel, acc2


class CsvLog:
    """A CSV file written row by row, flushed on close."""

    def __init__(self, path: Path, columns: list[str]) -> None:
        self.path = path
        self._f: IO[str] = path.open("w", newline="")
        self._w = csv.writer(self._f)
        self._w.writerow(columns)

    def row(self, *values: Any) -> None:
        """Writes one row (floats with 5 decimals)."""
        self._w.writerow([f"{v:.5f}" if isinstance(v, float) else v for v in values])

    def close(self) -> None:
        """Flushes and closes the file."""
        self._f.close()


@dataclass
class LinkState:
    """What the recorder has seen of the autopilot (read by the flight script)."""

    heartbeat: Any = None
    t_boot: float = 0.0
    lpn: Any = None
    origin: tuple[float, float, float] | None = None
    acks: dict[int, int] = field(default_factory=dict)
    params: dict[str, float] = field(default_factory=dict)
    texts: list[str] = field(default_factory=list)
    truth: tuple[float, ...] | None = None


class Recorder(threading.Thread):
    """Reads one pymavlink connection in a thread: keeps the latest state and logs truth,
    estimate, attitude and the autopilot's position target to CSV in ``run_dir``.

    ``truth_of(msg, state)`` turns a truth message into local NED position and velocity
    (six numbers, or None); its type is
    ``truth_type``.
    """

    def __init__(
        self,
        conn: Any,
        run_dir: Path,
        truth_type: str,
        truth_of: Callable[[Any, LinkState], tuple[float, ...] | None],
        attitude_of: Callable[[Any], tuple[float, float, float] | None],
    ) -> None:
        super().__init__(daemon=True)
        self.conn = conn
        self.state = LinkState()
        self.truth_type = truth_type
        self.truth_of = truth_of
        self.attitude_of = attitude_of
        self.stop = threading.Event()
        self.lock = threading.Lock()
        self.truth = CsvLog(
            run_dir / "truth.csv", ["wall", "t_boot", "n", "e", "d", "vn", "ve", "vd"]
        )
        self.estimate = CsvLog(
            run_dir / "estimate.csv", ["wall", "t_boot", "x", "y", "z", "vx", "vy", "vz"]
        )
        self.attitude = CsvLog(run_dir / "attitude.csv", ["wall", "t_boot", "roll", "pitch", "yaw"])
        self.target = CsvLog(
            run_dir / "ptarget.csv",
            ["wall", "t_boot", "type_mask", "x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz"],
        )
        self.texts = (run_dir / "statustext.log").open("w")

    def run(self) -> None:
        """The reading loop (until ``stop``)."""
        while not self.stop.is_set():
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.2)
            except Exception as e:  # a closed socket at the end
                if not self.stop.is_set():
                    self.texts.write(f"recorder: {e}\n")
                return
            if msg is None:
                continue
            self.handle(msg, time.time())

    def handle(self, msg: Any, wall: float) -> None:
        """Updates the state and the logs with one message."""
        kind = msg.get_type()
        st = self.state
        with self.lock:
            if hasattr(msg, "time_boot_ms"):
                st.t_boot = msg.time_boot_ms / 1000.0
            if kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                st.heartbeat = msg
            elif kind == "LOCAL_POSITION_NED":
                st.lpn = msg
                self.estimate.row(
                    f"{wall:.4f}", st.t_boot, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz
                )
            elif kind == "GPS_GLOBAL_ORIGIN":
                st.origin = (float(msg.latitude), float(msg.longitude), msg.altitude / 1000.0)
            elif kind == "COMMAND_ACK":
                st.acks[msg.command] = msg.result
            elif kind == "PARAM_VALUE":
                st.params[msg.param_id] = msg.param_value
            elif kind == "STATUSTEXT":
                st.texts.append(msg.text)
                self.texts.write(f"{wall:.3f} {msg.text}\n")
                self.texts.flush()
            elif kind == "POSITION_TARGET_LOCAL_NED":
                self.target.row(
                    f"{wall:.4f}", st.t_boot, msg.type_mask, msg.x, msg.y, msg.z,
                    msg.vx, msg.vy, msg.vz, msg.afx, msg.afy, msg.afz,
                )
            if kind == self.truth_type:
                ned = self.truth_of(msg, st)
                if ned is not None:
                    st.truth = ned
                    self.truth.row(f"{wall:.4f}", st.t_boot, *ned)
                att = self.attitude_of(msg)
                if att is not None:
                    self.attitude.row(f"{wall:.4f}", st.t_boot, *att)

    def close(self) -> None:
        """Stops the thread and closes the logs."""
        self.stop.set()
        self.join(timeout=2.0)
        for log in (self.truth, self.estimate, self.attitude, self.target):
            log.close()
        self.texts.close()


def wait_for(what: str, cond: Callable[[], bool], timeout: float, every: float = 0.1) -> None:
    """Polls ``cond`` until it holds; TimeoutError naming ``what`` otherwise."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(every)
    raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}")


class Processes:
    """Child processes started in their own process groups, each stopped by its PID."""

    def __init__(self) -> None:
        self.children: list[tuple[str, subprocess.Popen[bytes]]] = []

    def start(self, name: str, argv: list[str], cwd: Path, log: Path, env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
        """Starts ``argv`` in ``cwd`` with output to ``log``."""
        out = log.open("wb")
        p = subprocess.Popen(
            argv, cwd=cwd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            env={**os.environ, **(env or {})}, start_new_session=True,
        )
        self.children.append((name, p))
        return p

    def stop_all(self) -> None:
        """SIGTERM each child's group by PID, then SIGKILL what is left after 5 s."""
        for _, p in self.children:
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + 5.0
        for _, p in self.children:
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait()


def fxtrack_config(path: Path, connection: str, ref: Reference, duration: float, arm: bool, extra: str = "") -> None:
    """Writes the fxtrack configuration of one real-SITL flight (flight defaults otherwise)."""
    kind = ref.kind
    path.write_text(
        f"""# Written by sitl/autopilots for one flight: the flight defaults except these keys.
preset = "flight"
params_file = "{path.parent / 'fxtrack-params.toml'}"

[link]
vehicle = "{connection}"

[trajectory]
kind = "{kind}"
radius = {ref.size}
period = {ref.period}
altitude = 0.0
duration = {duration}

[flight]
arm = {'true' if arm else 'false'}
blend_time = {ref.blend}
end_action = "hold"

[log]
dir = "{path.parent}"
{extra}"""
    )


def fly_fxtrack(
    run_dir: Path, fxtrack: Path, connection: str, ref: Reference, duration: float,
    args: list[str], arm: bool, timeout: float,
) -> int:
    """``fxtrack fly`` on ``connection`` with the configuration of :func:`fxtrack_config`; its
    console goes to ``fxtrack.log`` and its flight log becomes ``flight.csv``. Returns its
    exit code."""
    cfg = run_dir / "fxtrack.toml"
    fxtrack_config(cfg, connection, ref, duration, arm=arm)
    with (run_dir / "fxtrack.log").open("wb") as out:
        rc = subprocess.call(
            [str(fxtrack), "fly", "--config", str(cfg), *args],
            stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, timeout=timeout,
        )
    logs = sorted(run_dir.glob("flight-*.csv"))
    if logs:
        shutil.copy(logs[-1], run_dir / "flight.csv")
    return rc


#: The columns of the setpoint log the autopilot's own controller leaves (fxtrack's names).
FLIGHT_COLUMNS = ["t", "t_vehicle", "pd_x", "pd_y", "pd_z", "vd_x", "vd_y", "vd_z", "u_x", "u_y", "u_z"]


def paced(rate: float, length: float) -> Iterator[float]:
    """Times ``t`` from 0 while ``t <= length``, one every ``1 / rate`` s of wall time (the
    grid kept: a late step does not shift the ones after it)."""
    t0 = time.monotonic()
    k = 0
    while (t := time.monotonic() - t0) <= length:
        yield t
        k += 1
        time.sleep(max(0.0, t0 + k / rate - time.monotonic()))


def stream_reference(
    path: Path, send: Callable[[tuple[float, ...], tuple[float, ...], tuple[float, ...]], None],
    t_boot: Callable[[], float], ref: Reference, origin: tuple[float, float, float],
    duration: float, rate: float = 50.0,
) -> None:
    """Sends ``ref`` from ``origin`` (position, velocity, acceleration) at ``rate`` Hz for its
    blend and ``duration``, logged to ``path`` in fxtrack's column names."""
    log = CsvLog(path, FLIGHT_COLUMNS)
    try:
        for t in paced(rate, duration + ref.blend):
            p, v, a = ref.at(t, origin)
            send(p, v, a)
            log.row(t, t_boot(), *p, *v, *a)
    finally:
        log.close()


def excitation(signal: str, t: float) -> float:
    """The excitation at ``t`` s (m/s^2): ``step`` is +1 for 1.5 s, -1 for 3 s, +1 for 1.5 s,
    then 0 (it ends near where it started); ``chirp`` is 0.6 sin of a sweep from 0.1 to
    1.5 Hz over 20 s, after 1 s at 0."""
    if signal == "step":
        if 1.0 <= t < 2.5 or 5.5 <= t < 7.0:
            return 1.0
        return -1.0 if 2.5 <= t < 5.5 else 0.0
    tc = t - 1.0
    f0, f1, span = 0.1, 1.5, 20.0
    if not 0.0 <= tc < span:
        return 0.0
    return 0.6 * math.sin(2 * math.pi * (f0 * tc + (f1 - f0) * tc * tc / (2 * span)))


def stream_excitation(
    path: Path, send: Callable[[list[float]], None], t_boot: Callable[[], float],
    signal: str, axis: int, rate: float = 50.0,
) -> None:
    """Acceleration-only commands exciting ``axis`` with :func:`excitation` (half the
    amplitude on z) at ``rate`` Hz, logged to ``path`` (``command.csv``)."""
    log = CsvLog(path, ["wall", "t_boot", "t", "cmd_x", "cmd_y", "cmd_z"])
    try:
        for t in paced(rate, 9.0 if signal == "step" else 22.0):
            cmd = [0.0, 0.0, 0.0]
            cmd[axis] = excitation(signal, t) * (0.5 if axis == 2 else 1.0)
            send(cmd)
            log.row(f"{time.time():.4f}", t_boot(), t, *cmd)
    finally:
        log.close()
