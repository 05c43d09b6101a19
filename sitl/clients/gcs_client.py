#!/usr/bin/env python3
"""A pymavlink ground-station client for fxtrack's parameter protocol and telemetry.

For tests and for people: it talks to one component (fxtrack is 191) either directly on
fxtrack's own ``--gcs`` link or through an autopilot that forwards (PX4 with MAVLink
forwarding, ArduPilot, the SITL stub's ground-station port), runs a sequence of actions and
prints ONE JSON object with the results on stdout.

    python sitl/clients/gcs_client.py --connect udpout:127.0.0.1:14550 \\
        --target-system 1 --target-component 191 \\
        list read-id FXT_OBS_K1 set FXT_OBS_K1 12 listen 5

Actions, run in order:

``list``
    PARAM_REQUEST_LIST; collect every PARAM_VALUE until all indices ``0..count-1`` arrived.
    Missing indices after a pause are requested one by one with PARAM_REQUEST_READ by index,
    as QGroundControl does; the LIST itself is re-sent when nothing at all comes back.
``list-until TEXT``
    Complete lists back to back until a STATUSTEXT from the target contains TEXT (a load
    test: the control loop must not notice); a list cut short by that text is reported as
    interrupted, not failed.
``read-id NAME`` / ``read-index N``
    PARAM_REQUEST_READ, retried.
``set NAME VALUE [--type real32|int32]``
    PARAM_SET, then wait for the PARAM_VALUE echo; re-sent up to ``--retries`` times
    ``--retry-interval`` s apart like MAVProxy. An echo with another value is the server's
    refusal and ends the action (``result`` ``rejected``); STATUSTEXTs that arrive meanwhile
    are reported. Without ``--type`` the type learned from an earlier list or read is used,
    else REAL32.
``listen SECONDS [--until TEXT]``
    Record HEARTBEAT, NAMED_VALUE_FLOAT, DEBUG_VECT and STATUSTEXT from the target component
    for SECONDS (wall), or until a STATUSTEXT containing TEXT: counts, names, value ranges and
    rates, in wall time and in vehicle time (message stamps; for heartbeats and texts the
    newest ``time_boot_ms`` seen from the target system).
``wait-text TEXT`` / ``sleep-vehicle SECONDS``
    Wait for a STATUSTEXT from the target containing TEXT, or until the vehicle's clock
    advanced by SECONDS (useful against a lockstep simulator that runs faster than real time).

Before the first action the client sends its own HEARTBEAT (GCS: type 6, autopilot 8) and
waits for the target's heartbeat; it keeps sending one per second throughout. Integer
parameters travel in the float field: byte-wise on PX4 systems, as a C cast on ArduPilot
systems (``--encoding``).

Exit codes: 0 every action succeeded; 1 protocol failure (no heartbeat, no answer, incomplete
or inconsistent list, timeout); 3 every request was answered but a set was refused; 2 bad
arguments.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import struct
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Callable

os.environ.setdefault("MAVLINK20", "1")

MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8
MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9
TYPE_NAMES = {
    1: "UINT8", 2: "INT8", 3: "UINT16", 4: "INT16", 5: "UINT32", 6: "INT32", 7: "UINT64",
    8: "INT64", 9: "REAL32", 10: "REAL64",
}
TYPES = {"real32": MAV_PARAM_TYPE_REAL32, "int32": MAV_PARAM_TYPE_INT32}
# MAVProxy's tolerance when it compares an echoed REAL32 with the value it set.
ECHO_TOLERANCE = 1e-5
TELEMETRY = ("HEARTBEAT", "NAMED_VALUE_FLOAT", "DEBUG_VECT", "STATUSTEXT")

EXIT_OK, EXIT_PROTOCOL, EXIT_USAGE, EXIT_REJECTED = 0, 1, 2, 3


class UsageError(Exception):
    """A bad action list (exit code 2)."""


# -- pure helpers (unit-tested without sockets) -----------------------------------------------


def is_integer_type(param_type: int) -> bool:
    """Whether a MAV_PARAM_TYPE travels as an integer in the float field."""
    return param_type in (1, 2, 3, 4, 5, 6)


def encode_int(value: int, encoding: str) -> float:
    """The float that carries integer ``value``: the int32 bits as float bits (PX4) or the
    number itself (ArduPilot)."""
    if encoding == "px4":
        return struct.unpack("<f", struct.pack("<i", value))[0]
    return float(value)


def decode_int(raw: bytes | float, encoding: str) -> int | None:
    """The integer in a PARAM_VALUE's float field (``raw``: its 4 wire bytes, or the float);
    ``None`` when an ArduPilot value is not a whole number."""
    data = raw if isinstance(raw, (bytes, bytearray)) else struct.pack("<f", raw)
    if encoding == "px4":
        return int(struct.unpack("<i", bytes(data))[0])
    value = struct.unpack("<f", bytes(data))[0]
    if not math.isfinite(value) or value != math.floor(value):
        return None
    return int(value)


def echo_matches(sent: float | int, echoed: float | int | None, integer: bool) -> bool:
    """Whether an echoed value confirms a set (integers exactly, reals within 1e-5 relative
    to the float32 of what was sent)."""
    if echoed is None:
        return False
    if integer:
        return int(sent) == int(echoed)
    want = struct.unpack("<f", struct.pack("<f", float(sent)))[0]
    return abs(float(echoed) - want) <= ECHO_TOLERANCE * max(1.0, abs(want))


@dataclass
class Action:
    """One parsed action."""

    kind: str
    args: list[str] = field(default_factory=list)
    options: dict[str, str] = field(default_factory=dict)


# action -> (positional argument names, allowed options)
GRAMMAR: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "list": ((), ()),
    "list-until": (("TEXT",), ()),
    "read-id": (("NAME",), ()),
    "read-index": (("N",), ()),
    "set": (("NAME", "VALUE"), ("--type",)),
    "listen": (("SECONDS",), ("--until",)),
    "wait-text": (("TEXT",), ()),
    "sleep-vehicle": (("SECONDS",), ()),
}


def parse_actions(tokens: list[str]) -> list[Action]:
    """Splits the command line's action words into actions; raises UsageError."""
    actions: list[Action] = []
    i = 0
    while i < len(tokens):
        kind = tokens[i]
        if kind not in GRAMMAR:
            raise UsageError(f"unknown action {kind!r} (one of {', '.join(GRAMMAR)})")
        names, allowed = GRAMMAR[kind]
        i += 1
        args = tokens[i:i + len(names)]
        if len(args) < len(names):
            raise UsageError(f"{kind} needs {' '.join(names)}")
        i += len(names)
        options: dict[str, str] = {}
        while i < len(tokens) and tokens[i].startswith("--"):
            opt = tokens[i]
            if opt not in allowed or i + 1 >= len(tokens):
                raise UsageError(f"{kind}: bad option {opt!r}")
            options[opt[2:]] = tokens[i + 1]
            i += 2
        action = Action(kind, args, options)
        check_action(action)
        actions.append(action)
    if not actions:
        raise UsageError("no action given")
    return actions


def check_action(a: Action) -> None:
    """Parses the numbers of an action early, so a typo fails before anything is sent."""
    try:
        if a.kind == "read-index":
            if int(a.args[0]) < 0:
                raise ValueError
        elif a.kind == "set":
            float(a.args[1])
            if len(a.args[0]) > 16:
                raise UsageError(f"parameter id {a.args[0]!r} is longer than 16 characters")
            if a.options.get("type", "real32") not in TYPES:
                raise UsageError(f"--type must be one of {', '.join(TYPES)}")
            if a.options.get("type") == "int32" and float(a.args[1]) != int(float(a.args[1])):
                raise UsageError(f"{a.args[1]} is not an integer")
        elif a.kind in ("listen", "sleep-vehicle"):
            if float(a.args[0]) < 0:
                raise ValueError
        elif a.kind == "read-id" and len(a.args[0]) > 16:
            raise UsageError(f"parameter id {a.args[0]!r} is longer than 16 characters")
    except ValueError as e:
        raise UsageError(f"{a.kind}: bad number in {a.args}") from e


@dataclass
class Sample:
    """One recorded telemetry message."""

    wall: float
    vehicle: float | None
    kind: str
    name: str
    values: list[float]
    extra: dict[str, Any] = field(default_factory=dict)


def rate(times: list[float]) -> float | None:
    """Messages per second over a list of increasing stamps (None with fewer than 2)."""
    if len(times) < 2 or times[-1] <= times[0]:
        return None
    return (len(times) - 1) / (times[-1] - times[0])


def summarize(samples: list[Sample]) -> dict[str, Any]:
    """Counts, value ranges and rates per stream (kind/name) of recorded samples."""
    streams: dict[str, list[Sample]] = {}
    for s in samples:
        streams.setdefault(f"{s.kind}/{s.name}" if s.name else s.kind, []).append(s)
    out: dict[str, Any] = {}
    for key, ss in streams.items():
        vt = [s.vehicle for s in ss if s.vehicle is not None]
        entry: dict[str, Any] = {
            "count": len(ss),
            "rate_wall": rate([s.wall for s in ss]),
            "rate_vehicle": rate(vt) if vt == sorted(vt) else None,
        }
        if ss[0].values:
            cols = list(zip(*(s.values for s in ss)))
            entry["finite"] = all(math.isfinite(v) for c in cols for v in c)
            entry["min"] = [min(c) if all(math.isfinite(v) for v in c) else None for c in cols]
            entry["max"] = [max(c) if all(math.isfinite(v) for v in c) else None for c in cols]
            entry["last"] = [finite_or_none(v) for v in ss[-1].values]
        out[key] = entry
    return out


def finite_or_none(v: float) -> float | None:
    """JSON has no NaN or infinity."""
    return v if math.isfinite(v) else None


def sample_json(s: Sample) -> dict[str, Any]:
    """A sample as JSON (non-finite values as null)."""
    return {
        "wall": round(s.wall, 6),
        "vehicle": s.vehicle,
        "values": [finite_or_none(v) for v in s.values],
        **s.extra,
    }


# -- the session (IO) -------------------------------------------------------------------------

RECEIVE_BUFFER = 4 * 1024 * 1024


def grow_receive_buffer(conn: Any) -> int | None:
    """Asks for a 4 MiB UDP receive buffer (the kernel caps it at net.core.rmem_max).

    A vehicle forwarding a lockstep simulator's telemetry sends thousands of datagrams per
    second; the default buffer holds a few hundred, so a Python client descheduled for a
    tenth of a second would lose PARAM_VALUEs. Returns the size granted (None: not UDP)."""
    port = getattr(conn, "port", None)
    if not isinstance(port, socket.socket) or port.type != socket.SOCK_DGRAM:
        return None
    try:
        port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)
        return int(port.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))
    except OSError:
        return None



class Session:
    """One MAVLink connection to the target: sends the GCS heartbeat, records telemetry and
    texts, and hands the messages it receives to the actions."""

    def __init__(self, args: argparse.Namespace) -> None:
        from pymavlink import mavutil  # imported late: --help and usage errors stay fast

        self.mavutil = mavutil
        self.args = args
        self.conn: Any = mavutil.mavlink_connection(
            args.connect, source_system=args.sysid, source_component=args.compid)
        self.conn.mav.robust_parsing = True
        self.rcvbuf = grow_receive_buffer(self.conn)
        self.ts, self.tc = args.target_system, args.target_component
        self.start = time.monotonic()
        self.next_heartbeat = 0.0
        self.vehicle_time: float | None = None
        self.samples: list[Sample] = []
        self.texts: list[dict[str, Any]] = []
        self.chunks: dict[int, dict[int, str]] = {}
        self.completed: Any = None  # the STATUSTEXT that completed the last text
        self.types: dict[str, int] = {}
        self.errors: list[str] = []

    def wall(self) -> float:
        return time.monotonic() - self.start

    def from_target(self, m: Any) -> bool:
        return ((self.ts == 0 or m.get_srcSystem() == self.ts)
                and m.get_srcComponent() == self.tc)

    def heartbeat(self) -> None:
        now = self.wall()
        if now >= self.next_heartbeat:
            self.next_heartbeat = now + 1.0
            self.conn.mav.heartbeat_send(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def pump(self, deadline: float, want: Callable[[Any], bool] | None = None) -> Any:
        """Receives until ``deadline`` (session wall time) or until a message satisfying
        ``want`` arrives (returned); records everything on the way."""
        while True:
            self.heartbeat()
            now = self.wall()
            if now >= deadline:
                return None
            wait = min(deadline, self.next_heartbeat) - now
            m = self.conn.recv_match(blocking=True, timeout=max(0.001, wait))
            if m is None or m.get_type() == "BAD_DATA":
                continue
            self.observe(m)
            if want is not None and want(m):
                return m

    def observe(self, m: Any) -> None:
        if self.ts != 0 and m.get_srcSystem() != self.ts:
            return
        kind = m.get_type()
        stamp: float | None = None
        if hasattr(m, "time_boot_ms"):
            stamp = m.time_boot_ms / 1000.0
        elif kind == "DEBUG_VECT":
            stamp = m.time_usec / 1e6
        if stamp is not None and (self.vehicle_time is None or stamp > self.vehicle_time):
            self.vehicle_time = stamp
        if not self.from_target(m) or kind not in TELEMETRY:
            return
        wall = self.wall()
        if kind == "HEARTBEAT":
            s = Sample(wall, self.vehicle_time, kind, "", [], {
                "type": m.type, "autopilot": m.autopilot, "base_mode": m.base_mode,
                "custom_mode": m.custom_mode, "system_status": m.system_status,
                "mavlink_version": m.mavlink_version, "system": m.get_srcSystem(),
                "component": m.get_srcComponent()})
        elif kind == "NAMED_VALUE_FLOAT":
            s = Sample(wall, stamp, kind, m.name, [float(m.value)])
        elif kind == "DEBUG_VECT":
            s = Sample(wall, stamp, kind, m.name, [float(m.x), float(m.y), float(m.z)])
        else:
            self.record_text(wall, m)
            s = Sample(wall, self.vehicle_time, kind, "", [], {"severity": m.severity,
                                                               "text": m.text})
        self.samples.append(s)

    def completes_text(self, m: Any, needle: str) -> bool:
        """True when ``m`` is the target's STATUSTEXT that completes a text (a whole one, or
        the last chunk of a chunked one) containing ``needle``."""
        return (m.get_type() == "STATUSTEXT" and self.from_target(m)
                and self.completed is m and bool(self.texts)
                and needle in self.texts[-1]["text"])

    def record_text(self, wall: float, m: Any) -> None:
        """Adds one text to ``texts``, reassembling MAVLink 2 chunks as a ground station does:
        frames with a non-zero ``id`` are joined in ``chunk_seq`` order until one shorter
        than 50 bytes (the NUL-terminated last chunk)."""
        chunk_id = getattr(m, "id", 0) or 0
        if chunk_id == 0:
            self.texts.append({"wall": round(wall, 6), "vehicle": self.vehicle_time,
                               "severity": m.severity, "text": m.text, "chunks": 1})
            self.completed = m
            return
        parts = self.chunks.setdefault(chunk_id, {})
        parts[int(m.chunk_seq)] = m.text
        if len(m.text.encode("utf-8")) < 50:
            del self.chunks[chunk_id]
            complete = all(i in parts for i in range(max(parts) + 1))
            self.texts.append({"wall": round(wall, 6), "vehicle": self.vehicle_time,
                               "severity": m.severity,
                               "text": "".join(parts[i] for i in sorted(parts)),
                               "chunks": len(parts), "complete": complete})
            self.completed = m

    def texts_since(self, wall: float) -> list[dict[str, Any]]:
        return [t for t in self.texts if t["wall"] >= wall]

    # -- parameter values ---------------------------------------------------------------------

    def raw_value(self, m: Any) -> bytes:
        """The 4 wire bytes of PARAM_VALUE.param_value (the first payload field), so that a
        byte-wise integer whose bits form a NaN survives without a float round trip."""
        buf = bytes(m.get_msgbuf())
        header = 10 if buf[:1] == b"\xfd" else 6
        length = buf[1] if len(buf) > 1 else 0
        # MAVLink 2 drops trailing zero bytes of the payload: what is missing is zero.
        data = buf[header:header + min(4, length)]
        return data + bytes(4 - len(data))

    def param_record(self, m: Any) -> dict[str, Any]:
        integer = is_integer_type(m.param_type)
        raw = self.raw_value(m)
        value: float | int | None
        if integer:
            value = decode_int(raw, self.args.encoding)
        else:
            value = float(m.param_value)
            if not math.isfinite(value):
                value = None
        self.types[m.param_id] = m.param_type
        return {
            "id": m.param_id,
            "value": value,
            "raw": finite_or_none(struct.unpack("<f", raw)[0]),
            "raw_hex": raw.hex(),
            "type": TYPE_NAMES.get(m.param_type, str(m.param_type)),
            "index": m.param_index,
            "count": m.param_count,
            "seq": m.get_seq(),
            "wall": round(self.wall(), 6),
            "vehicle": self.vehicle_time,
        }

    def is_param_value(self, m: Any) -> bool:
        return m.get_type() == "PARAM_VALUE" and self.from_target(m)

    # -- actions ------------------------------------------------------------------------------

    def connect(self) -> dict[str, Any]:
        t0 = self.wall()
        hb = self.pump(t0 + self.args.connect_timeout,
                       lambda m: m.get_type() == "HEARTBEAT" and self.from_target(m))
        if hb is None:
            return {"ok": False, "error": f"no HEARTBEAT from {self.ts}/{self.tc} within "
                                          f"{self.args.connect_timeout} s"}
        if self.ts == 0:
            self.ts = hb.get_srcSystem()
        return {"ok": True, "wall_s": round(self.wall() - t0, 6), "system": hb.get_srcSystem(),
                "component": hb.get_srcComponent(), "type": hb.type,
                "autopilot": hb.autopilot}

    def do_list(self, stop_text: str | None = None) -> dict[str, Any]:
        """One complete list; with ``stop_text``, a STATUSTEXT containing it ends the list
        early (``interrupted``)."""
        t0 = self.wall()
        interrupted = False

        def want(m: Any) -> bool:
            return self.is_param_value(m) or (
                stop_text is not None and self.completes_text(m, stop_text))

        v0 = self.vehicle_time
        retries, interval = self.args.retries, self.args.retry_interval
        got: dict[int, dict[str, Any]] = {}
        arrivals: list[int] = []
        again: list[dict[str, Any]] = []
        counts: set[int] = set()
        read_rounds = 0
        retried: list[int] = []
        deadline = t0 + self.args.list_timeout
        self.conn.mav.param_request_list_send(self.ts, self.tc)
        list_sends = 1
        last_rx = self.wall()
        while True:
            count = max(counts) if counts else None
            if count is not None and all(i in got for i in range(count)):
                break
            now = self.wall()
            if now >= deadline:
                break
            m = self.pump(min(deadline, last_rx + (interval if not got else self.args.gap)),
                          want)
            if m is not None and m.get_type() == "STATUSTEXT":
                interrupted = True
                break
            if m is not None:
                rec = self.param_record(m)
                counts.add(rec["count"])
                arrivals.append(rec["index"])
                if rec["index"] < rec["count"] and rec["index"] not in got:
                    got[rec["index"]] = rec
                else:
                    # Which copy is which tells a re-send (new sequence number) from a
                    # datagram delivered twice (same one).
                    again.append({"index": rec["index"], "seq": m.get_seq(),
                                  "first_seq": got.get(rec["index"], {}).get("seq"),
                                  "after": len(arrivals) - 1})
                last_rx = self.wall()
                continue
            # Silence.
            if not got:
                if list_sends > retries:
                    break
                self.conn.mav.param_request_list_send(self.ts, self.tc)
                list_sends += 1
            else:
                if read_rounds >= retries:
                    break
                count = max(counts)
                missing = [i for i in range(count) if i not in got]
                for i in missing:
                    self.conn.mav.param_request_read_send(self.ts, self.tc, b"", i)
                retried.extend(missing)
                read_rounds += 1
            last_rx = self.wall()
        count = max(counts) if counts else None
        missing = [i for i in range(count) if i not in got] if count is not None else []
        ids = [got[i]["id"] for i in sorted(got)]
        dup_ids = sorted({x for x in ids if ids.count(x) > 1})
        ok = (count is not None and not missing and len(counts) == 1 and not dup_ids
              and not interrupted)
        result: dict[str, Any] = {
            "action": "list",
            "ok": ok,
            "interrupted": interrupted,
            "count": count,
            "counts_seen": sorted(counts),
            "received": len(arrivals),
            "unique": len(got),
            "duplicates": len(arrivals) - len(got),
            "duplicate_ids": dup_ids,
            "repeated": again,
            "missing": missing,
            "retried_indices": retried,
            "list_requests": list_sends,
            "wall_s": round(self.wall() - t0, 6),
            "vehicle_start": v0,
            "vehicle_end": self.vehicle_time,
            "params": [got[i] for i in sorted(got)],
        }
        if interrupted:
            result["error"] = f"interrupted by a STATUSTEXT containing {stop_text!r}"
        elif not ok:
            result["error"] = ("no PARAM_VALUE" if count is None else
                               f"incomplete or inconsistent list: missing {missing}, "
                               f"counts {sorted(counts)}, duplicate ids {dup_ids}")
        return result

    def do_list_until(self, text: str) -> dict[str, Any]:
        t0 = self.wall()
        lists: list[dict[str, Any]] = []
        last: dict[str, Any] = {}
        while self.wall() < t0 + self.args.max_time:
            r = self.do_list(stop_text=text)
            if not r["interrupted"]:
                last = r
            # Per-list summaries; the parameters only of the last complete list.
            lists.append({k: v for k, v in r.items() if k != "params"})
            if r["interrupted"] or any(text in t["text"] for t in self.texts_since(t0)):
                break
            if not r["ok"]:
                break
        complete = [x for x in lists if not x["interrupted"]]
        seen = any(text in t["text"] for t in self.texts_since(t0))
        ok = bool(complete) and all(x["ok"] for x in complete) and seen
        result: dict[str, Any] = {
            "action": "list-until",
            "ok": ok,
            "complete": len(complete),
            "interrupted": any(x["interrupted"] for x in lists),
            "text_seen": seen,
            "wall_s": round(self.wall() - t0, 6),
            "lists": lists,
            "last_params": last.get("params", []),
        }
        if not ok:
            failed = [x for x in complete if not x["ok"]]
            result["error"] = (f"a list failed: {failed[0].get('error')}" if failed
                               else f"no STATUSTEXT containing {text!r}" if not seen
                               else "no complete list")
        return result

    def do_read(self, by_id: str | None, index: int | None) -> dict[str, Any]:
        t0 = self.wall()
        name = "read-id" if by_id is not None else "read-index"

        def want(m: Any) -> bool:
            if not self.is_param_value(m):
                return False
            return m.param_id == by_id if by_id is not None else m.param_index == index

        for attempt in range(1, self.args.retries + 1):
            if by_id is not None:
                self.conn.mav.param_request_read_send(self.ts, self.tc, by_id.encode(), -1)
            else:
                assert index is not None
                self.conn.mav.param_request_read_send(self.ts, self.tc, b"", index)
            m = self.pump(self.wall() + self.args.retry_interval, want)
            if m is not None:
                self.pump(self.wall() + self.args.text_grace)
                return {"action": name, "ok": True, "attempts": attempt,
                        "wall_s": round(self.wall() - t0, 6), **self.param_record(m),
                        "texts": self.texts_since(t0)}
        return {"action": name, "ok": False, "attempts": self.args.retries,
                "id": by_id, "index": index, "error": "no PARAM_VALUE",
                "texts": self.texts_since(t0)}

    def do_set(self, name: str, value_text: str, type_name: str | None) -> dict[str, Any]:
        t0 = self.wall()
        v0 = self.vehicle_time
        if type_name is not None:
            ptype = TYPES[type_name]
        else:
            ptype = self.types.get(name, MAV_PARAM_TYPE_REAL32)
        integer = is_integer_type(ptype)
        if integer:
            if float(value_text) != int(float(value_text)):
                return {"action": "set", "ok": False, "id": name, "result": "usage",
                        "error": f"{value_text} is not an integer for an integer parameter"}
            sent: float | int = int(float(value_text))
            wire = encode_int(int(sent), self.args.encoding)
        else:
            sent = float(value_text)
            wire = sent

        def want(m: Any) -> bool:
            return self.is_param_value(m) and m.param_id == name

        result: dict[str, Any] = {"action": "set", "id": name, "requested": sent,
                                  "type": TYPE_NAMES[ptype], "vehicle_sent": v0}
        for attempt in range(1, self.args.retries + 1):
            self.conn.mav.param_set_send(self.ts, self.tc, name.encode(), wire, ptype)
            m = self.pump(self.wall() + self.args.retry_interval, want)
            if m is None:
                continue
            rec = self.param_record(m)
            # Give a refusal's STATUSTEXT (queued after the echo) time to arrive.
            self.pump(self.wall() + self.args.text_grace)
            accepted = echo_matches(sent, rec["value"], integer)
            result.update({
                "ok": accepted,
                "result": "accepted" if accepted else "rejected",
                "attempts": attempt,
                "echo": rec["value"],
                "echo_type": rec["type"],
                "echo_index": rec["index"],
                "vehicle_echo": rec["vehicle"],
                "wall_s": round(self.wall() - t0, 6),
                "texts": self.texts_since(t0),
            })
            if not accepted:
                result["error"] = f"echo {rec['value']} != {sent}"
            return result
        result.update({"ok": False, "result": "no_echo", "attempts": self.args.retries,
                       "wall_s": round(self.wall() - t0, 6), "texts": self.texts_since(t0),
                       "error": f"no PARAM_VALUE echo after {self.args.retries} attempts"})
        return result

    def do_listen(self, seconds: float, until: str | None) -> dict[str, Any]:
        t0 = self.wall()
        first = len(self.samples)
        stopped_by = "time"
        if until is None:
            self.pump(t0 + seconds)
        else:
            m = self.pump(t0 + seconds, lambda m: self.completes_text(m, until))
            if m is not None:
                stopped_by = "text"
        window = self.samples[first:]
        heartbeats = [s for s in window if s.kind == "HEARTBEAT"]
        streams = {k: [sample_json(s) for s in window if f"{s.kind}/{s.name}" == k]
                   for k in {f"{s.kind}/{s.name}" for s in window
                             if s.kind in ("NAMED_VALUE_FLOAT", "DEBUG_VECT")}}
        ok = bool(window) and (until is None or stopped_by == "text")
        result = {
            "action": "listen",
            "ok": ok,
            "stopped_by": stopped_by,
            "wall_s": round(self.wall() - t0, 6),
            "summary": summarize(window),
            "names": sorted({s.name for s in window if s.name}),
            "heartbeats": [sample_json(s) for s in heartbeats],
            "texts": [t for t in self.texts if t["wall"] >= t0],
            "samples": streams,
        }
        if not ok:
            result["error"] = ("nothing received" if not window
                               else f"no STATUSTEXT containing {until!r}")
        return result

    def do_wait_text(self, text: str) -> dict[str, Any]:
        t0 = self.wall()
        m = self.pump(t0 + self.args.max_time, lambda m: self.completes_text(m, text))
        if m is None:
            return {"action": "wait-text", "ok": False, "text": text,
                    "error": "no such STATUSTEXT", "texts": self.texts_since(t0)}
        return {"action": "wait-text", "ok": True, "text": m.text,
                "wall_s": round(self.wall() - t0, 6), "vehicle": self.vehicle_time}

    def do_sleep_vehicle(self, seconds: float) -> dict[str, Any]:
        t0 = self.wall()
        if self.vehicle_time is None:
            self.pump(t0 + self.args.max_time, lambda m: self.vehicle_time is not None)
        if self.vehicle_time is None:
            return {"action": "sleep-vehicle", "ok": False, "error": "no vehicle time seen"}
        v0 = self.vehicle_time
        self.pump(t0 + self.args.max_time,
                  lambda m: self.vehicle_time is not None and self.vehicle_time >= v0 + seconds)
        ok = self.vehicle_time >= v0 + seconds
        result = {"action": "sleep-vehicle", "ok": ok, "vehicle_start": v0,
                  "vehicle_end": self.vehicle_time, "wall_s": round(self.wall() - t0, 6)}
        if not ok:
            result["error"] = "the vehicle clock stopped"
        return result

    def run(self, a: Action) -> dict[str, Any]:
        if a.kind == "list":
            return self.do_list()
        if a.kind == "list-until":
            return self.do_list_until(a.args[0])
        if a.kind == "read-id":
            return self.do_read(a.args[0], None)
        if a.kind == "read-index":
            return self.do_read(None, int(a.args[0]))
        if a.kind == "set":
            return self.do_set(a.args[0], a.args[1], a.options.get("type"))
        if a.kind == "listen":
            return self.do_listen(float(a.args[0]), a.options.get("until"))
        if a.kind == "wait-text":
            return self.do_wait_text(a.args[0])
        return self.do_sleep_vehicle(float(a.args[0]))

    def close(self) -> None:
        self.conn.close()


def exit_code(connect: dict[str, Any], results: list[dict[str, Any]]) -> int:
    """0 all good; 3 only refused sets; 1 anything unanswered or inconsistent."""
    if not connect.get("ok"):
        return EXIT_PROTOCOL
    failed = [r for r in results if not r.get("ok")]
    if not failed:
        return EXIT_OK
    if all(r.get("action") == "set" and r.get("result") == "rejected" for r in failed):
        return EXIT_REJECTED
    return EXIT_PROTOCOL


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="gcs_client.py",
        description="MAVLink ground-station client for fxtrack's parameters and telemetry "
                    "(prints one JSON object).",
        epilog="actions: list | list-until TEXT | read-id NAME | read-index N | set NAME VALUE [--type "
               "real32|int32] | listen SECONDS [--until TEXT] | wait-text TEXT | "
               "sleep-vehicle SECONDS")
    p.add_argument("--connect", required=True,
                   help="pymavlink connection string, e.g. udpout:127.0.0.1:14550")
    p.add_argument("--target-system", type=int, default=1, help="0 = the first one heard")
    p.add_argument("--target-component", type=int, default=191)
    p.add_argument("--sysid", type=int, default=255, help="our system id")
    p.add_argument("--compid", type=int, default=190, help="our component id")
    p.add_argument("--encoding", choices=("px4", "ardupilot"), default="px4",
                   help="integer parameter encoding: byte-wise (px4) or C cast (ardupilot)")
    p.add_argument("--retries", type=int, default=3, help="attempts per request")
    p.add_argument("--retry-interval", type=float, default=1.0, help="s between attempts")
    p.add_argument("--gap", type=float, default=0.5,
                   help="silence during a list after which missing indices are read, s")
    p.add_argument("--list-timeout", type=float, default=20.0, help="bound of one list, s")
    p.add_argument("--text-grace", type=float, default=0.2,
                   help="time to collect STATUSTEXTs after an answer, s")
    p.add_argument("--connect-timeout", type=float, default=10.0)
    p.add_argument("--max-time", type=float, default=60.0,
                   help="bound of wait-text, sleep-vehicle and list-until, s")
    p.add_argument("actions", nargs=argparse.REMAINDER, help="actions (see above)")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        actions = parse_actions(args.actions)
    except UsageError as e:
        parser.print_usage(sys.stderr)
        print(f"gcs_client.py: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    session = Session(args)
    results: list[dict[str, Any]] = []
    connect: dict[str, Any] = {"ok": False, "error": "interrupted"}
    try:
        connect = session.connect()
        if connect["ok"]:
            for a in actions:
                results.append(session.run(a))
    except KeyboardInterrupt:
        session.errors.append("interrupted")
    finally:
        session.close()
    code = exit_code(connect, results)
    if session.errors:
        code = EXIT_PROTOCOL
    out = {
        "ok": code == EXIT_OK,
        "exit_code": code,
        "connect": connect,
        "target": {"system": session.ts, "component": session.tc},
        "encoding": args.encoding,
        "receive_buffer": session.rcvbuf,
        "actions": results,
        "texts": session.texts,
        "errors": session.errors,
        "wall_s": round(session.wall(), 6),
    }
    json.dump(out, sys.stdout, allow_nan=False, default=str)
    sys.stdout.write("\n")
    sys.stdout.flush()
    return code


if __name__ == "__main__":
    sys.exit(main())
