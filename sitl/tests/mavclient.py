"""Test and bench helpers: start the stub as a subprocess and talk to it like a companion.

``Client`` is a minimal pymavlink peer on an ephemeral loopback port (``udpin:127.0.0.1:0``);
the stub is started with ``--connection udpout:127.0.0.1:<that port>`` so nothing uses a fixed
port. ``Stub`` wraps the subprocess: it reads the ``ready`` line, and on exit the ``summary``
line, and makes sure the process is gone after the test.
"""

from __future__ import annotations

import json
import math
import os
import select
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterator

os.environ.setdefault("MAVLINK20", "1")
try:
    from pymavlink import mavutil
except ImportError as e:  # fail loudly: the suite must never silently skip
    raise ImportError(
        "pymavlink is not installed: create the venv with `python3 -m venv target/sitl-venv "
        "&& target/sitl-venv/bin/pip install -r sitl/requirements.txt` and run the tests "
        "with target/sitl-venv/bin/python -m pytest sitl/tests") from e

mavlink = mavutil.mavlink

SITL_DIR = Path(__file__).resolve().parents[1]
ACCEL_ONLY = 0x0C3F
PX4_OFFBOARD = (6, 0)


class Client:
    """A MAVLink peer (companion 1/191 by default) bound to an ephemeral loopback UDP port."""

    def __init__(self, sysid: int = 1, compid: int = 191,
                 signing_key: bytes | None = None) -> None:
        self.conn: Any = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=sysid,
                                                    source_component=compid)
        self.port: int = self.conn.port.getsockname()[1]
        self.mav: Any = self.conn.mav
        self.mav.robust_parsing = True
        if signing_key is not None:
            self.conn.setup_signing(signing_key, sign_outgoing=True)
        self.sysid, self.compid = sysid, compid

    def recv(self, timeout: float) -> list[Any]:
        """Messages that arrive within ``timeout`` s (at least one datagram if any arrives)."""
        r, _, _ = select.select([self.conn.port], [], [], max(0.0, timeout))
        out: list[Any] = []
        if not r:
            return out
        while True:
            try:
                data, addr = self.conn.port.recvfrom(65535)
            except BlockingIOError:
                break
            self.conn.clients.add(addr)
            self.conn.clients_last_alive[addr] = time.time()
            for m in self.mav.parse_buffer(data) or []:
                if m.get_type() != "BAD_DATA":
                    out.append(m)
        return out

    def messages(self, deadline: float) -> Iterator[Any]:
        """Yield messages until the wall-clock ``deadline`` (time.monotonic)."""
        while time.monotonic() < deadline:
            for m in self.recv(deadline - time.monotonic()):
                yield m

    def wait_for(self, mtype: str, timeout: float = 5.0,
                 cond: Callable[[Any], bool] = lambda m: True) -> Any:
        deadline = time.monotonic() + timeout
        for m in self.messages(deadline):
            if m.get_type() == mtype and cond(m):
                return m
        raise AssertionError(f"no {mtype} within {timeout} s")

    # -- sending ----------------------------------------------------------------------------

    def accel(self, a: tuple[float, float, float], frame: int = 1, mask: int = ACCEL_ONLY,
              target: tuple[int, int] = (1, 1), time_boot_ms: int = 0) -> None:
        self.mav.set_position_target_local_ned_send(
            time_boot_ms, target[0], target[1], frame, mask, 0, 0, 0, 0, 0, 0,
            a[0], a[1], a[2], 0, 0)

    def setpoint(self, mask: int, pos: tuple[float, float, float] = (0, 0, 0),
                 vel: tuple[float, float, float] = (0, 0, 0),
                 acc: tuple[float, float, float] = (0, 0, 0), frame: int = 1) -> None:
        self.mav.set_position_target_local_ned_send(
            0, 1, 1, frame, mask, *pos, *vel, *acc, 0, 0)

    def command(self, cmd: int, *params: float, target: tuple[int, int] = (1, 1)) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(target[0], target[1], cmd, 0, *p)

    def set_mode_px4(self, main: int, sub: int = 0) -> None:
        self.command(176, 1, main, sub)

    def set_mode_ardupilot(self, number: int) -> None:
        self.command(176, 1, number)

    def arm(self, force: float = 0.0) -> None:
        self.command(400, 1, force)

    def close(self) -> None:
        self.conn.close()


class Stub:
    """The stub as a subprocess (cwd ``sitl/``), started with ``args``."""

    def __init__(self, args: list[str], python: str = sys.executable) -> None:
        self.args = args
        self.proc = subprocess.Popen([python, "-m", "fxsitl", *args], cwd=SITL_DIR,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        if not line:
            err = self.proc.stderr.read() if self.proc.stderr else ""
            raise AssertionError(f"stub exited before ready: rc={self.proc.wait()} {err}")
        self.ready = json.loads(line)
        self.summary: dict[str, Any] | None = None
        self.stderr = ""

    def wait(self, timeout: float = 30.0) -> int:
        out, err = self.proc.communicate(timeout=timeout)
        self.stderr = err
        for line in out.splitlines():
            if line.strip():
                obj = json.loads(line)
                if obj.get("event") == "summary":
                    self.summary = obj
        return self.proc.returncode

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate()


def read_events(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def read_truth(path: Path) -> list[dict[str, Any]]:
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    rows = []
    for line in lines[1:]:
        vals = line.split(",")
        row: dict[str, Any] = {}
        for k, v in zip(header, vals):
            row[k] = v if k == "mode" else (int(v) if k in ("armed", "offboard") else float(v))
        rows.append(row)
    return rows


def answer_loop(client: Client, stub: Stub, policy: Callable[[Any, Client], None],
                timeout: float = 30.0) -> list[Any]:
    """Answer every LOCAL_POSITION_NED immediately with ``policy(msg, client)`` until the stub
    exits; returns every message received."""
    seen: list[Any] = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if stub.proc.poll() is not None:
            # Drain what is left.
            seen.extend(client.recv(0.05))
            break
        for m in client.recv(0.05):
            seen.append(m)
            if m.get_type() == "LOCAL_POSITION_NED":
                policy(m, client)
    return seen


def offboard_after(t_switch: float, accel: Callable[[float], tuple[float, float, float]],
                   main: int = 6, ardupilot: bool = False) -> Callable[[Any, Client], None]:
    """Policy: stream ``accel(t)`` for every estimate, request OFFBOARD/GUIDED once at
    ``t_switch`` (estimate time, s) -- the command goes out before that estimate's setpoint."""
    state = {"sent": False}

    def policy(m: Any, c: Client) -> None:
        t = m.time_boot_ms / 1000.0
        if not state["sent"] and t >= t_switch:
            state["sent"] = True
            if ardupilot:
                c.set_mode_ardupilot(4)
            else:
                c.set_mode_px4(main)
        a = accel(t)
        if all(math.isfinite(x) for x in a):
            c.accel(a)

    return policy


class Script:
    """Policy for ``answer_loop``: at every estimate (time t = time_boot_ms / 1000) run the due
    scheduled actions (once each, in time order), then answer with ``setpoint(t, client)``
    (default: a zero acceleration setpoint). Keeps the estimates it saw in ``estimates``."""

    def __init__(self, actions: list[tuple[float, Callable[[Client], None]]] | None = None,
                 setpoint: Callable[[float, Client], None] | None = None) -> None:
        self.actions = sorted(actions or [], key=lambda a: a[0])
        self.setpoint = setpoint if setpoint is not None else (
            lambda t, c: c.accel((0.0, 0.0, 0.0)))
        self.estimates: list[Any] = []

    def __call__(self, m: Any, c: Client) -> None:
        t = m.time_boot_ms / 1000.0
        self.estimates.append(m)
        while self.actions and t >= self.actions[0][0] - 1e-9:
            _, action = self.actions.pop(0)
            action(c)
        self.setpoint(t, c)
