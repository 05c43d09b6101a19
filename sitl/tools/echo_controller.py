"""A minimal offboard controller on raw sockets: the latency floor of ``bench_latency.py``.

    python -m tools.echo_controller --connection udpin:127.0.0.1:PORT [--duration S]

Same wire contract as fxtrack (see ``bench_latency.py``): locks onto the address of the first
autopilot HEARTBEAT, ignores every other address, answers each LOCAL_POSITION_NED at once
with one acceleration-only SET_POSITION_TARGET_LOCAL_NED carrying the estimate's
time_boot_ms (a PD hover on the first estimate's position), streams for ``--hold`` s of
vehicle time, requests OFFBOARD (retried each second until the heartbeat confirms it), stops
sending setpoints for good once the heartbeat shows another mode, and sends its own
HEARTBEAT at 1 Hz. No observer, no critic, no pymavlink parsing: what is left of the
bench's latency with this controller is the bench's own and the kernel's.

Exits 0 after ``--duration`` s in OFFBOARD (or when OFFBOARD was lost), 1 if no vehicle
heartbeat arrived within ``--timeout`` s.
"""

from __future__ import annotations

import argparse
import math
import select
import socket
import struct
import sys
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tools import mavframe as mf  # noqa: E402

PX4_OFFBOARD = 0x00060000
_SP = mf.message_class("SET_POSITION_TARGET_LOCAL_NED")
_CMD = mf.message_class("COMMAND_LONG")
_HB = mf.message_class("HEARTBEAT")
_LPN = struct.Struct("<Iffffff")
_HB_FIELDS = struct.Struct("<IBBBBB")


def parse_udpin(conn: str) -> tuple[str, int]:
    """``udpin:HOST:PORT`` -> ``(HOST, PORT)``."""
    kind, host, port = conn.split(":")
    if kind != "udpin":
        raise ValueError(f"only udpin:HOST:PORT is supported, got {conn!r}")
    return host, int(port)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--connection", required=True, help="udpin:HOST:PORT")
    p.add_argument("--duration", type=float, default=60.0, help="seconds in OFFBOARD")
    p.add_argument("--hold", type=float, default=1.2, help="setpoint stream before OFFBOARD, s")
    p.add_argument("--timeout", type=float, default=30.0, help="wait for a vehicle, s")
    p.add_argument("--sysid", type=int, default=1)
    p.add_argument("--compid", type=int, default=191)
    ns = p.parse_args(argv)

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(parse_udpin(ns.connection))
    sock.setblocking(False)
    peer = None
    seq = 0
    first_est_ms = None
    hover: tuple[float, float, float] | None = None
    offboard_since = None
    left_offboard = False
    last_request = -math.inf
    next_hb = time.monotonic()
    start = time.monotonic()

    def send(msgid_cls: object, payload: bytes) -> None:
        nonlocal seq
        sock.sendto(mf.frame_v2(msgid_cls.id, msgid_cls.crc_extra, payload, seq, ns.sysid,
                                ns.compid), peer)
        seq += 1

    while True:
        now = time.monotonic()
        if peer is None and now - start > ns.timeout:
            return 1
        if offboard_since is not None and now - offboard_since > ns.duration or left_offboard:
            return 0
        if peer is not None and now >= next_hb:
            send(_HB, _HB.unpacker.pack(0, 18, 8, 0, 4, 3))
            next_hb += 1.0
        r, _, _ = select.select([sock], [], [], 0.05)
        if not r:
            continue
        while True:
            try:
                data, addr = sock.recvfrom(65535)
            except BlockingIOError:
                break
            if peer is not None and addr != peer:
                continue
            for msgid, sysid, _compid, payload in mf.iter_frames(data):
                if msgid == 0:
                    custom, _typ, autopilot = mf.field(payload, _HB_FIELDS, 0)[:3]
                    if peer is None and autopilot != 8:
                        peer = addr
                        next_hb = time.monotonic()
                    if peer == addr:
                        if custom == PX4_OFFBOARD and offboard_since is None:
                            offboard_since = time.monotonic()
                        elif custom != PX4_OFFBOARD and offboard_since is not None:
                            left_offboard = True
                elif msgid == 32 and peer is not None and not left_offboard:
                    t, x, y, z, vx, vy, vz = mf.field(payload, _LPN, 0)
                    if not all(math.isfinite(v) for v in (x, y, z, vx, vy, vz)):
                        continue
                    if hover is None:
                        hover, first_est_ms = (x, y, z), t
                    a = [-(pi - hi) - vi for pi, hi, vi in zip((x, y, z), hover, (vx, vy, vz))]
                    a = [max(-4.0, min(4.0, ai)) for ai in a]
                    send(_SP, _SP.unpacker.pack(t, 0, 0, 0, 0, 0, 0, a[0], a[1], a[2], 0, 0,
                                                0x0C3F, sysid, 1, 1))
                    streamed = (t - (first_est_ms or t)) / 1000.0
                    if (offboard_since is None and streamed >= ns.hold
                            and t / 1000.0 - last_request >= 1.0):
                        last_request = t / 1000.0
                        send(_CMD, _CMD.unpacker.pack(1, 6, 0, 0, 0, 0, 0, 176, sysid, 1, 0))


if __name__ == "__main__":
    sys.exit(main())
