"""Hostile-traffic generator for fxtrack's hardening tests (loopback only).

    python sitl/clients/hostile.py --target 127.0.0.1:PORT [--count 100000] [--duration 10]
        [--seed 1] [--sockets 3] [--categories a,b,...] [--vehicle-sysid 1]
        [--target-compid 191] [--dump FILE] [--dry-run]

Sends ``--count`` datagrams (MAVLink frames, broken frames, noise; see
``tools/hostile_gen.py`` for the categories) to ``--target`` from ``--sockets`` UDP sockets,
each bound to its own ephemeral loopback port, so every frame comes from an address that is
not the vehicle's: spoofed HEARTBEATs and estimates with the vehicle's own system id 1 must
be ignored by a target that locked onto its peer's address. Paced evenly so the count is
spread over ``--duration`` seconds (floods go out as back-to-back bursts and the pace then
catches up) to be done after 90 % of it; it stops at the count, or at the duration even if
the count was not reached.
The bytes depend only on ``--seed`` and the options (``digest`` in the summary is the
SHA-256 of the stream: socket index byte, 4-byte length, datagram, in order).

``--dump FILE`` writes that same stream to FILE (a replayable fixture); ``--dry-run``
generates and digests without sending (no ``--target`` needed). The target must be a
loopback address (127.0.0.0/8 or ::1): this tool never sends anywhere else.

Prints one JSON line: ``{"event": "summary", "sent", "complete", "elapsed_s", "counts"
(per category), "bytes", "digest", "seed", "ports", "send_errors", "rate_hz"}``.
Exit code 0 when ``--count`` datagrams were sent, 3 when the duration ran out first,
2 on bad arguments, 1 if a socket could not be opened.
"""

from __future__ import annotations

import argparse
import hashlib
import ipaddress
import json
import socket
import struct
import sys
import time
from pathlib import Path
from typing import Any, BinaryIO

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tools.hostile_gen import CATEGORIES, Generator, Options  # noqa: E402

_LEN = struct.Struct("<BI")
PACE_SHARE = 0.9


def loopback_target(spec: str) -> tuple[str, int]:
    """``HOST:PORT`` with a loopback HOST (IPv6 as ``[::1]:PORT``)."""
    host, sep, port = spec.rpartition(":")
    if not sep:
        raise argparse.ArgumentTypeError("HOST:PORT")
    host = host.strip("[]")
    if host == "localhost":
        host = "127.0.0.1"
    try:
        addr = ipaddress.ip_address(host)
        p = int(port)
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"{spec!r}: {e}") from e
    if not addr.is_loopback:
        raise argparse.ArgumentTypeError(f"{host} is not a loopback address")
    if not 1 <= p <= 65535:
        raise argparse.ArgumentTypeError(f"port {p} out of range")
    return str(addr), p


def run(gen: Generator, count: int, duration: float, sockets: list[socket.socket],
        target: tuple[str, int] | None, dump: BinaryIO | None) -> dict[str, Any]:
    """Sends (or, without ``target``, only generates) ``count`` datagrams paced over
    ``duration`` s; returns the summary."""
    counts = {c: 0 for c in gen.o.categories}
    digest = hashlib.sha256()
    sent = nbytes = errors = 0
    # Paced to finish at 90 % of the duration: the rest is slack for a loaded machine, so
    # the hard bound only cuts a run that really cannot keep up.
    rate = count / (PACE_SHARE * duration)
    start = time.monotonic()
    deadline = start + duration
    complete = True
    while sent < count:
        now = time.monotonic()
        if now >= deadline:
            complete = False
            break
        due = start + sent / rate
        if target is not None and due > now + 0.001:  # sleep in >= 1 ms steps: cheap
            time.sleep(min(due - now, deadline - now))
        for cat, idx, data in gen.next_datagrams():
            if sent >= count:
                break
            head = _LEN.pack(idx, len(data))
            digest.update(head)
            digest.update(data)
            if dump is not None:
                dump.write(head + data)
            if target is not None:
                try:
                    sockets[idx].sendto(data, target)
                except OSError:
                    errors += 1  # e.g. ENOBUFS under a flood: counted, not fatal
            counts[cat] += 1
            sent += 1
            nbytes += len(data)
    elapsed = time.monotonic() - start
    return {"event": "summary", "sent": sent, "complete": complete and sent >= count,
            "elapsed_s": round(elapsed, 3), "counts": counts, "bytes": nbytes,
            "digest": digest.hexdigest(), "send_errors": errors,
            "rate_hz": round(sent / elapsed, 1) if elapsed > 0 else None}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--target", type=loopback_target, default=None,
                   help="HOST:PORT of the target (loopback only)")
    p.add_argument("--count", type=int, default=100_000, help="datagrams to send")
    p.add_argument("--duration", type=float, default=10.0,
                   help="seconds to spread them over, and the hard time bound")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--sockets", type=int, default=3, help="source sockets (1..64)")
    p.add_argument("--categories", default=",".join(CATEGORIES),
                   help="comma list of categories (default: all)")
    p.add_argument("--vehicle-sysid", type=int, default=1, help="system id to spoof")
    p.add_argument("--vehicle-compid", type=int, default=1, help="component id to spoof")
    p.add_argument("--target-compid", type=int, default=191,
                   help="component id of the target (fxtrack) for commands and parameters")
    p.add_argument("--dump", type=Path, default=None, help="write the stream here")
    p.add_argument("--dry-run", action="store_true", help="generate without sending")
    ns = p.parse_args(argv)
    cats = tuple(c for c in ns.categories.split(",") if c)
    unknown = [c for c in cats if c not in CATEGORIES]
    if unknown or not cats:
        p.error(f"unknown categories {unknown}; known: {', '.join(CATEGORIES)}")
    if not 1 <= ns.count <= 100_000_000:
        p.error("--count must be within 1..1e8")
    if not 0 < ns.duration <= 3600:
        p.error("--duration must be within (0, 3600] s")
    if not 1 <= ns.sockets <= 64:
        p.error("--sockets must be within 1..64")
    for name in ("vehicle_sysid", "vehicle_compid", "target_compid"):
        if not 0 <= getattr(ns, name) <= 255:
            p.error(f"--{name.replace('_', '-')} must be within 0..255")
    if ns.target is None and not ns.dry_run:
        p.error("--target is required unless --dry-run")

    gen = Generator(ns.seed, Options(vehicle_sysid=ns.vehicle_sysid,
                                     vehicle_compid=ns.vehicle_compid,
                                     target_compid=ns.target_compid, sockets=ns.sockets,
                                     categories=cats))
    socks: list[socket.socket] = []
    try:
        if not ns.dry_run:
            family = socket.AF_INET6 if ":" in ns.target[0] else socket.AF_INET
            for _ in range(ns.sockets):
                s = socket.socket(family, socket.SOCK_DGRAM)
                s.bind((ns.target[0], 0))
                socks.append(s)
        dump = open(ns.dump, "wb") if ns.dump else None
        try:
            summary = run(gen, ns.count, ns.duration, socks,
                          None if ns.dry_run else ns.target, dump)
        finally:
            if dump is not None:
                dump.close()
        summary.update(seed=ns.seed, ports=[s.getsockname()[1] for s in socks])
    except OSError as e:
        print(json.dumps({"event": "error", "error": str(e)}), flush=True)
        return 1
    finally:
        for s in socks:
            s.close()
    print(json.dumps(summary), flush=True)
    return 0 if summary["complete"] else 3


if __name__ == "__main__":
    sys.exit(main())
