"""Baseline offboard controller: the fxtrack control loop as a user would write it in Python.

    python sitl/bench/baseline_controller.py --connection udpin:127.0.0.1:PORT [--duration 60]
        [--trajectory hover] [--hold 1.2] [--timeout 30] [--sysid 1] [--compid 191]
        [--reply-to-all]

A plain ``mavutil.mavlink_connection('udpin:...')`` loop with the law of
``tools/baseline_law.py`` (AFXDO + quadratic critic with VLR, ``pd`` feedforward, flight
values, Riccati warm start, limits 5 m/s^2 horizontal, 4 vertical, tilt 45 deg): wait for
the first autopilot HEARTBEAT and lock onto its address and system id; answer each
LOCAL_POSITION_NED from it with one acceleration-only SET_POSITION_TARGET_LOCAL_NED
(type_mask 0x0C3F, LOCAL_NED, time_boot_ms of the estimate); hover on the first estimate's
position; stream for ``--hold`` s of vehicle time (observer and critic frozen), then
COMMAND_LONG DO_SET_MODE (param1 1, param2 6 = PX4 OFFBOARD), retried after 1, 2, 4, ... s
until the vehicle's heartbeat shows OFFBOARD; learn while in OFFBOARD; if the heartbeat
shows another mode after OFFBOARD, stop sending setpoints for good. Own HEARTBEAT at 1 Hz
(type 18, autopilot 8). ``dt`` comes from the estimates' time_boot_ms.

pymavlink's ``udpin`` neither says who sent a message nor sends to one peer: it writes
every message to every address that ever sent it a datagram. So this loop reads the
connection's socket itself (``recvfrom`` + ``conn.mav.parse_buffer``, one datagram at a
time), drops everything that is not from the locked address and ids, and sends to the
locked address only. ``--reply-to-all`` keeps pymavlink's write (``conn.mav.send``) to show
what a naive loop does under foreign traffic.

Exits 0 after ``--duration`` s in OFFBOARD, on SIGTERM or when the vehicle left OFFBOARD, 1 if no
vehicle appeared within ``--timeout`` s or OFFBOARD was never confirmed, 2 on bad
arguments. One JSON summary line on stdout at exit.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import select
import signal
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
# 6x6 and 21x21 systems: BLAS worker threads would only add wake-ups to every step.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from pymavlink import mavutil  # noqa: E402

from tools.baseline_law import Baseline, Gains, np  # noqa: E402

mavlink = mavutil.mavlink
PX4_OFFBOARD = 0x00060000
ACCEL_ONLY = 0x0C3F
DT_MAX = 0.5


class Pilot:
    """Protocol state of the loop: hold stream, OFFBOARD request with backoff, tracking.

    Fed with the locked vehicle's messages; returns the messages to send. Time is the
    vehicle's (time_boot_ms) for the protocol and wall time only for ``offboard_since``.
    """

    def __init__(self, mav: Any, vsys: int, vcomp: int, hold: float) -> None:
        self.mav, self.vsys, self.vcomp, self.hold = mav, vsys, vcomp, hold
        self.law = Baseline(Gains())
        self.hover: Any = None
        self.last_ms: int | None = None
        self.next_request_ms = math.inf
        self.backoff = 1.0
        self.offboard_since: float | None = None
        self.left = False
        self.stats = {"estimates": 0, "setpoints": 0, "ignored_foreign": 0,
                      "rejected_estimates": 0, "mode_requests": 0}

    def handle(self, m: Any, now: float) -> list[Any]:
        kind = m.get_type()
        if kind == "HEARTBEAT":
            if m.custom_mode == PX4_OFFBOARD and self.offboard_since is None:
                self.offboard_since = now
            elif m.custom_mode != PX4_OFFBOARD and self.offboard_since is not None:
                self.left = True  # someone else took over: never command again
            return []
        if kind != "LOCAL_POSITION_NED" or self.left:
            return []
        self.stats["estimates"] += 1
        pos = np.array([m.x, m.y, m.z])
        vel = np.array([m.vx, m.vy, m.vz])
        if self.hover is None:
            if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
                self.stats["rejected_estimates"] += 1
                return []
            self.hover = pos.copy()
            self.next_request_ms = m.time_boot_ms + self.hold * 1000.0
        dt = (m.time_boot_ms - self.last_ms) / 1000.0 if self.last_ms is not None else 0.0
        engaged = self.offboard_since is not None and 0.0 < dt <= DT_MAX
        zero = np.zeros(3)
        # A non-positive or stale dt re-anchors the observer (not engaged) for this step.
        u = self.law.step(pos, vel, self.hover, zero, zero, dt if engaged else 1e-3, engaged)
        if u is None:
            self.stats["rejected_estimates"] += 1
            return []
        self.last_ms = m.time_boot_ms
        out = [self.mav.set_position_target_local_ned_encode(
            m.time_boot_ms, self.vsys, self.vcomp, mavlink.MAV_FRAME_LOCAL_NED, ACCEL_ONLY,
            0, 0, 0, 0, 0, 0, float(u[0]), float(u[1]), float(u[2]), 0, 0)]
        self.stats["setpoints"] += 1
        if self.offboard_since is None and m.time_boot_ms >= self.next_request_ms:
            self.stats["mode_requests"] += 1
            out.append(self.mav.command_long_encode(
                self.vsys, self.vcomp, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0))
            self.next_request_ms = m.time_boot_ms + self.backoff * 1000.0
            self.backoff = min(self.backoff * 2.0, 8.0)
        return out


def receive(conn: Any, timeout: float) -> list[tuple[Any, Any]]:
    """Messages of the datagrams that arrive within ``timeout`` s, with their sender.

    Reads the socket itself (pymavlink's ``udpin`` does not say who sent a message) and
    keeps ``conn.clients`` up to date like pymavlink does, for ``--reply-to-all``."""
    out: list[tuple[Any, Any]] = []
    r, _, _ = select.select([conn.port], [], [], timeout)
    if not r:
        return out
    while True:
        try:
            data, sender = conn.port.recvfrom(65535)
        except BlockingIOError:
            return out
        conn.clients.add(sender)
        conn.clients_last_alive[sender] = time.time()
        out.extend((m, sender) for m in parse_datagram(conn.mav, data))


def parse_datagram(mav: Any, data: bytes) -> list[Any]:
    """The messages of one datagram. A UDP frame never spans datagrams, so whatever an
    earlier (truncated) datagram left in pymavlink's stream parser is dropped first: it
    would otherwise swallow the start of this one, e.g. the vehicle's next estimate."""
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = mavlink.HEADER_LEN_V1 + 2
    mav.have_prefix_error = False
    try:
        msgs = mav.parse_buffer(data) or []
    except mavlink.MAVError:
        return []
    return [m for m in msgs if m.get_type() != "BAD_DATA"]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--connection", required=True, help="udpin:HOST:PORT (pymavlink string)")
    p.add_argument("--duration", type=float, default=60.0, help="seconds in OFFBOARD")
    p.add_argument("--trajectory", default="hover", choices=("hover",))
    p.add_argument("--hold", type=float, default=1.2,
                   help="setpoint stream before the OFFBOARD request, vehicle s")
    p.add_argument("--timeout", type=float, default=30.0,
                   help="wait for a vehicle heartbeat, then for OFFBOARD, wall s")
    p.add_argument("--sysid", type=int, default=None,
                   help="own system id (default: the vehicle's)")
    p.add_argument("--compid", type=int, default=191)
    p.add_argument("--reply-to-all", action="store_true",
                   help="send through pymavlink's udpin write (to every past sender)")
    ns = p.parse_args(argv)
    if not (ns.duration > 0 and ns.hold >= 0 and ns.timeout > 0):
        p.error("--duration and --timeout must be > 0, --hold >= 0")
    if not ns.connection.startswith("udpin:"):
        p.error("--connection must be udpin:HOST:PORT")

    stop = {"flag": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(flag=True))
    conn: Any = mavutil.mavlink_connection(ns.connection, source_system=ns.sysid or 1,
                                           source_component=ns.compid)
    conn.mav.robust_parsing = True

    # 1. Wait for the vehicle: the first autopilot heartbeat fixes its address and ids.
    start = time.monotonic()
    vehicle = None
    while vehicle is None:
        if stop["flag"] or time.monotonic() - start > ns.timeout:
            return finish({}, "no vehicle heartbeat", 1)
        for m, sender in receive(conn, 0.2):
            if m.get_type() == "HEARTBEAT" and m.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
                vehicle = (sender, m.get_srcSystem(), m.get_srcComponent())
                break
    addr, vsys, vcomp = vehicle
    if ns.sysid is None:
        conn.mav.srcSystem = vsys
    pilot = Pilot(conn.mav, vsys, vcomp, ns.hold)

    def send(msg: Any) -> None:
        if ns.reply_to_all:
            conn.mav.send(msg)
        else:
            conn.port.sendto(msg.pack(conn.mav), addr)

    # 2. Stream, switch, track.
    locked = time.monotonic()
    next_hb = locked
    while not stop["flag"] and not pilot.left:
        now = time.monotonic()
        if pilot.offboard_since is not None and now - pilot.offboard_since >= ns.duration:
            return finish(pilot.stats, "duration reached", 0)
        if pilot.offboard_since is None and now - locked > ns.timeout:
            return finish(pilot.stats, "OFFBOARD never confirmed", 1)
        if now >= next_hb:
            send(conn.mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                           mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                           mavlink.MAV_STATE_ACTIVE))
            next_hb += 1.0
        for m, sender in receive(conn, max(0.0, min(0.05, next_hb - now))):
            if sender != addr or m.get_srcSystem() != vsys or m.get_srcComponent() != vcomp:
                pilot.stats["ignored_foreign"] += 1
                continue
            for out in pilot.handle(m, time.monotonic()):
                send(out)
    return finish(pilot.stats, "left OFFBOARD" if pilot.left else "terminated", 0)


def finish(stats: dict[str, int], reason: str, code: int) -> int:
    print(json.dumps({"event": "summary", "reason": reason, "exit_code": code, **stats}),
          flush=True)
    return code


if __name__ == "__main__":
    sys.exit(main())
