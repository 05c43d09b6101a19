"""MAVLink links of the stub: pymavlink connections with fault injection in both directions.

Each ``Link`` owns one pymavlink connection (any ``mavutil.mavlink_connection`` string; for
``udpout`` the socket is bound to an ephemeral local port at once so the port can be
reported). Outgoing frames are packed by the link's own ``MAVLink`` object (its sequence
numbers, its signing state) and pass through an outbound ``DelayLine``; incoming datagrams pass
through an inbound one before they are parsed. A delay line drops each datagram independently
with probability ``drop`` and delays the rest by ``latency`` plus a uniform 0..``jitter``,
keeping their order (a datagram never overtakes an earlier one). Delays run on the stub's
simulation clock, so lockstep and sped-up runs see the same link as real time does.

Nothing here decides anything about the vehicle; ``vehicle.py`` does.
"""

from __future__ import annotations

import math
import os
import random
import socket
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable

os.environ.setdefault("MAVLINK20", "1")
try:
    from pymavlink import mavutil  # noqa: E402
except ImportError as e:  # pragma: no cover - exercised only on a broken install
    raise SystemExit(
        "fxsitl needs pymavlink: create the venv with "
        "`python3 -m venv target/sitl-venv && target/sitl-venv/bin/pip install -r "
        f"sitl/requirements.txt` ({e})") from e

mavlink = mavutil.mavlink

MSG_ID_SET_POSITION_TARGET_LOCAL_NED = 84
UDP_MAX = 65535


def scan_msgids(data: bytes) -> list[int]:
    """Message ids of the MAVLink 1/2 frames in a datagram, without parsing or CRC checks.

    Used to notice a setpoint on the wire even when fault injection drops it (the controller
    did answer; the link lost it). Stops at the first byte that is not a frame start.
    """
    ids: list[int] = []
    i, n = 0, len(data)
    while i < n:
        stx = data[i]
        if stx == 0xFD and i + 10 <= n:
            length, incompat = data[i + 1], data[i + 2]
            ids.append(data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16)
            i += 12 + length + (13 if incompat & 1 else 0)
        elif stx == 0xFE and i + 6 <= n:
            length = data[i + 1]
            ids.append(data[i + 5])
            i += 8 + length
        else:
            break
    return ids


@dataclass(frozen=True)
class LinkFaults:
    """Fault injection of one direction: drop probability, latency and jitter (sim s)."""

    drop: float = 0.0
    latency: float = 0.0
    jitter: float = 0.0

    @property
    def active(self) -> bool:
        return self.drop > 0.0 or self.latency > 0.0 or self.jitter > 0.0


class DelayLine:
    """Order-keeping delay queue with random loss. Times are simulation seconds."""

    def __init__(self, faults: LinkFaults, rng: random.Random) -> None:
        self.faults = faults
        self.rng = rng
        self.queue: deque[tuple[float, bytes, str | None]] = deque()
        self.last_release = -math.inf
        self.dropped = 0

    def push(self, now: float, data: bytes, tag: str | None = None) -> bool:
        """Queue ``data``; False if the fault model dropped it."""
        f = self.faults
        if not f.active:
            self.queue.append((now, data, tag))
            return True
        if f.drop > 0.0 and self.rng.random() < f.drop:
            self.dropped += 1
            return False
        delay = f.latency + (self.rng.random() * f.jitter if f.jitter > 0.0 else 0.0)
        release = max(now + delay, self.last_release)
        self.last_release = release
        self.queue.append((release, data, tag))
        return True

    def pop_due(self, now: float) -> list[tuple[bytes, str | None]]:
        out: list[tuple[bytes, str | None]] = []
        q = self.queue
        while q and q[0][0] <= now + 1e-9:
            _, data, tag = q.popleft()
            out.append((data, tag))
        return out

    def next_due(self) -> float | None:
        return self.queue[0][0] if self.queue else None

    def clear(self) -> None:
        self.queue.clear()


class Link:
    """One MAVLink link of the vehicle (offboard or GCS)."""

    def __init__(self, name: str, spec: str, sysid: int, compid: int,
                 faults: LinkFaults, rng_out: random.Random, rng_in: random.Random,
                 signing_key: bytes | None = None, allow_unsigned: bool = False,
                 link_id: int = 0) -> None:
        self.name = name
        self.spec = spec
        self.conn: Any = mavutil.mavlink_connection(spec, source_system=sysid,
                                                    source_component=compid)
        self._bind_ephemeral()
        self.datagram_framed = isinstance(self.conn, mavutil.mavudp)
        self.mav: Any = self.conn.mav
        self.mav.robust_parsing = True
        # Route the MAVLink object's writes through the outbound delay line.
        self.mav.file = self
        self.out = DelayLine(faults, rng_out)
        self.inb = DelayLine(faults, rng_in)
        self._tag: str | None = None
        self._now = 0.0
        self.bad_frames = 0
        self.bad_signatures = 0
        self.io_errors = 0
        self.datagrams_in = 0
        self.datagrams_out = 0
        if signing_key is not None:
            allow: Callable[[Any, int], bool] = lambda _mav, _msgid: allow_unsigned
            self.conn.setup_signing(signing_key, sign_outgoing=True,
                                    allow_unsigned_callback=allow, link_id=link_id)

    def _bind_ephemeral(self) -> None:
        """Bind a udpout socket now (port 0) so its local port is known before sending."""
        port = getattr(self.conn, "port", None)
        if isinstance(port, socket.socket) and not getattr(self.conn, "udp_server", True):
            host = self.conn.destination_addr[0]
            local = "127.0.0.1" if host.startswith("127.") or host == "localhost" else ""
            port.bind((local, 0))

    @property
    def local_port(self) -> int | None:
        port = getattr(self.conn, "port", None)
        if isinstance(port, socket.socket):
            try:
                return int(port.getsockname()[1])
            except OSError:
                return None
        return None

    def fileno(self) -> int | None:
        fd = getattr(self.conn, "fd", None)
        return fd if isinstance(fd, int) and fd >= 0 else None

    # -- outgoing ---------------------------------------------------------------------------

    def send(self, msg: Any, now: float, tag: str | None = None) -> None:
        """Pack ``msg`` with this link's sequence/signing and queue it (``tag`` labels it)."""
        self._tag = tag
        self._now = now
        self.mav.send(msg)
        self._tag = None

    def write(self, buf: bytes) -> None:
        """Called by pymavlink's ``MAVLink.send`` with a packed frame."""
        self.out.push(self._now, bytes(buf), self._tag)

    def send_raw(self, buf: bytes, now: float) -> None:
        """Queue an already packed frame unchanged (forwarding)."""
        self.out.push(now, bytes(buf), "forward")

    def flush(self, now: float) -> list[str | None]:
        """Put every due outbound datagram on the wire; return their tags."""
        tags = []
        for data, tag in self.out.pop_due(now):
            self.conn.write(data)
            self.datagrams_out += 1
            tags.append(tag)
        return tags

    # -- incoming ---------------------------------------------------------------------------

    def poll(self, now: float) -> list[int]:
        """Read every waiting datagram into the inbound delay line.

        Returns the message ids seen on the wire (before fault injection)."""
        seen: list[int] = []
        while True:
            try:
                data = self.conn.recv(UDP_MAX)
            except OSError:
                # pymavlink already turns EAGAIN/ECONNREFUSED into "no data"; anything else
                # is counted (summary ``io_errors``) and the link is polled again next time.
                self.io_errors += 1
                break
            if not data:
                break
            if isinstance(data, str):
                data = data.encode("latin-1")
            self.datagrams_in += 1
            seen.extend(scan_msgids(data))
            self.inb.push(now, bytes(data))
        return seen

    def due(self, now: float) -> list[bytes]:
        return [d for d, _ in self.inb.pop_due(now)]

    def parse(self, data: bytes) -> list[Any]:
        """Decode a datagram; malformed frames are counted and left out.

        On UDP a frame never spans datagrams, so whatever a previous datagram left in the
        parser (a truncated frame) is discarded first instead of swallowing this one."""
        if self.datagram_framed and len(self.mav.buf) > self.mav.buf_index:
            self.bad_frames += 1
            self.mav.buf = bytearray()
            self.mav.buf_index = 0
            self.mav.expected_length = mavlink.HEADER_LEN_V1 + 2
            self.mav.have_prefix_error = False
        try:
            msgs = self.mav.parse_buffer(data) or []
        except mavlink.MAVError:
            self.bad_frames += 1
            return []
        good = []
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self.bad_frames += 1
                if "signature" in str(getattr(m, "reason", "")).lower():
                    self.bad_signatures += 1
                continue
            good.append(m)
        return good

    def next_due(self) -> float | None:
        a, b = self.out.next_due(), self.inb.next_due()
        if a is None:
            return b
        return a if b is None else min(a, b)

    def close(self) -> None:
        try:
            self.conn.close()
        except OSError:
            pass
