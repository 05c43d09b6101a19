"""Seeded generator of hostile MAVLink traffic for the hardening tests (``hostile.py``).

:class:`Generator` yields ``(category, socket_index, datagram)`` forever; the bytes depend on
the seed and the options only (never on time), so a seed reproduces a stream exactly. The
first ``len(categories)`` datagrams cover every category once (in a seeded order), so even a
short run exercises all of them; after that categories are drawn uniformly, except floods,
which start with a small probability and then emit a burst of 50-500 datagrams.

Categories (``VALID`` ones are well-formed frames that pymavlink decodes; the rest are
broken on purpose):

* ``random_bytes``: noise, 1-300 bytes (sometimes up to 4 KiB), often starting with a
  MAVLink 1/2 magic byte;
* ``truncated``: a valid frame cut short;
* ``bad_crc``: a valid frame with a corrupted checksum;
* ``wrong_length``: the length byte disagrees with the bytes present, or a payload longer
  than the message allows with a correct checksum over it;
* ``unknown_msgid``: message ids no dialect defines, with a checksum over a random CRC_EXTRA;
* ``bad_signature``: a valid frame flagged signed with a random 13-byte signature;
* ``mavlink1``: valid MAVLink 1 frames (HEARTBEAT, LOCAL_POSITION_NED, COMMAND_LONG,
  PARAM_SET, ATTITUDE), also from the vehicle's system id;
* ``extreme_position``: LOCAL_POSITION_NED with NaN (several bit patterns), infinities,
  +-1e30, float32 extremes, extreme time_boot_ms, from the vehicle's ids and others;
* ``param_set``: PARAM_SET for the target component or all, with NaN / infinite / huge values
  to real fxtrack ids, and any value to random, 16-character or non-ASCII ids;
* ``command_long``: random and dangerous commands (DO_SET_MODE, ARM/DISARM with force values,
  TAKEOFF, LAND, REBOOT, SET_MESSAGE_INTERVAL, ...) with random or non-finite parameters,
  mostly from foreign systems;
* ``set_position_target``: SET_POSITION_TARGET_LOCAL_NED with random masks, frames, values;
* ``foreign_autopilot_heartbeat``: autopilot HEARTBEATs (PX4, ArduPilot, other) from other
  system ids;
* ``spoof_heartbeat``: HEARTBEATs with the vehicle's own system and component id (1/1)
  claiming Hold, POSCTL, Land, OFFBOARD or random modes, disarmed or armed: the target must
  ignore them because they do not come from the locked peer's address;
* ``spoof_estimate``: plausible LOCAL_POSITION_NED with the vehicle's ids, offset by metres;
* ``flood``: a burst of identical valid frames (spoofed estimates or heartbeats, ATTITUDE,
  PARAM_REQUEST_LIST, PARAM_REQUEST_READ, REQUEST_MESSAGE) from one socket.
"""

from __future__ import annotations

import random
import re
import struct
from dataclasses import dataclass
from typing import Any, Iterator

from tools import mavframe as mf

CATEGORIES = (
    "random_bytes", "truncated", "bad_crc", "wrong_length", "unknown_msgid", "bad_signature",
    "mavlink1", "extreme_position", "param_set", "command_long", "set_position_target",
    "foreign_autopilot_heartbeat", "spoof_heartbeat", "spoof_estimate", "flood")
#: Categories whose every datagram is one well-formed frame.
VALID = frozenset({
    "mavlink1", "extreme_position", "param_set", "command_long", "set_position_target",
    "foreign_autopilot_heartbeat", "spoof_heartbeat", "spoof_estimate", "flood"})

#: Real fxtrack parameter ids: only ever sent with non-finite or absurd values.
FXTRACK_PARAMS = (
    "FXT_OBS_K1", "FXT_OBS_K2", "FXT_OBS_EPS", "FXT_OBS_LAM_MAX", "FXT_ADP_Y0", "FXT_ADP_C",
    "FXT_ADP_DELTA", "FXT_ADP_W_MAX", "FXT_FF_KP_XY", "FXT_FF_KV_Z", "FXT_LIM_A_H",
    "FXT_LIM_A_UP", "FXT_LIM_A_DOWN", "FXT_LIM_TILT", "FXT_LIM_EN", "FXT_LAW", "FXT_DT_MAX",
    "FXT_DT_MIN", "FXT_FS_STALE_T", "FXT_PRESTREAM", "FXT_EST_RATE", "FXT_TLM_RATE")

#: float32 bit patterns: quiet/signalling/negative NaNs, infinities, extremes, tiny values.
EXTREME_BITS = (0x7FC00000, 0xFFC00000, 0x7F800001, 0x7FBFFFFF, 0xFFFFFFFF, 0x7F800000,
                0xFF800000, 0x7F7FFFFF, 0xFF7FFFFF, 0x00000001, 0x80000000, 0x7149F2CA,
                0xF149F2CA)  # ... 1e30 and -1e30
EXTREME_FLOATS = (float("nan"), float("inf"), float("-inf"), 1e30, -1e30, 3.4e38, -3.4e38,
                  1e20, -1e20)
COMMANDS = (176, 176, 176, 400, 400, 22, 21, 20, 246, 511, 512, 520, 11, 300, 31000)
PX4_MODES = (0x03040000, 0x00030000, 0x06040000, 0x00060000, 0x00010000, 0x05040000)
_WORD = struct.Struct("<I")
# Ids of every dialect pymavlink ships (common, ardupilotmega, development, ...): "unknown"
# must be unknown whichever dialect the target was built with.
_KNOWN_IDS = frozenset(mf.all_dialect_ids())


@dataclass(frozen=True)
class Options:
    """What the generator aims at: the vehicle's ids (to spoof) and the target's ids."""

    vehicle_sysid: int = 1
    vehicle_compid: int = 1
    target_compid: int = 191
    sockets: int = 3
    categories: tuple[str, ...] = CATEGORIES


def float_offsets(cls: Any) -> dict[str, int]:
    """Payload byte offset of each float field of a pymavlink message class."""
    out, off = {}, 0
    for (count, code), name in zip(re.findall(r"(\d*)([a-zA-Z?])",
                                              cls.unpacker.format.lstrip("<")),
                                   cls.ordered_fieldnames):
        if code == "f":
            out[name] = off
        off += struct.calcsize("<" + count + code)
    return out


class Generator:
    """The hostile stream. ``next_datagrams()`` returns the next event: one datagram, or a
    flood burst of many, each as ``(category, socket_index, bytes)``."""

    def __init__(self, seed: int, options: Options = Options()) -> None:
        bad = [c for c in options.categories if c not in CATEGORIES]
        if bad or not options.categories:
            raise ValueError(f"unknown categories {bad}" if bad else "no categories")
        if options.sockets < 1:
            raise ValueError("at least one socket")
        self.rng = random.Random(seed)
        self.o = options
        self.seq = [0] * options.sockets
        first = list(options.categories)
        self.rng.shuffle(first)
        self.pending = first
        self.cats = [c for c in options.categories if c != "flood"]
        self.flood = "flood" in options.categories
        self.lpn = mf.message_class("LOCAL_POSITION_NED")
        self.lpn_floats = float_offsets(self.lpn)

    def __iter__(self) -> Iterator[tuple[str, int, bytes]]:
        while True:
            yield from self.next_datagrams()

    # -- drawing ------------------------------------------------------------------------------

    def next_datagrams(self) -> list[tuple[str, int, bytes]]:
        r = self.rng
        if self.pending:
            cat = self.pending.pop()
        elif self.flood and (not self.cats or r.random() < 0.001):
            cat = "flood"
        else:
            cat = r.choice(self.cats)
        sock = r.randrange(self.o.sockets)
        if cat == "flood":
            return [("flood", sock, d) for d in self._flood(sock)]
        return [(cat, sock, getattr(self, "_" + cat)(sock))]

    def _seq(self, sock: int) -> int:
        s = self.seq[sock]
        self.seq[sock] = (s + 1) & 0xFF
        return s

    def _foreign_sysid(self) -> int:
        s = self.rng.randrange(1, 256)
        return s if s != self.o.vehicle_sysid else 2

    def _any_valid(self, sock: int) -> bytes:
        """A valid frame of some kind, to be broken by the caller."""
        r = self.rng
        k = r.randrange(4)
        if k == 0:
            return self._spoof_heartbeat(sock)
        if k == 1:
            return self._spoof_estimate(sock)
        if k == 2:
            return self._command_long(sock)
        return self._param_set(sock)

    # -- broken frames --------------------------------------------------------------------------

    def _random_bytes(self, sock: int) -> bytes:
        r = self.rng
        n = r.randint(1, 300) if r.random() < 0.97 else r.randint(301, 4096)
        data = bytearray(r.randbytes(n))
        lead = r.random()
        if lead < 0.4:
            data[0] = mf.MAGIC_V2
        elif lead < 0.6:
            data[0] = mf.MAGIC_V1
        return bytes(data)

    def _truncated(self, sock: int) -> bytes:
        f = self._any_valid(sock)
        return f[:self.rng.randint(1, len(f) - 1)]

    def _bad_crc(self, sock: int) -> bytes:
        f = bytearray(self._any_valid(sock))
        flip = self.rng.randrange(1, 0x10000)
        f[-2] ^= flip & 0xFF
        f[-1] ^= flip >> 8
        return bytes(f)

    def _wrong_length(self, sock: int) -> bytes:
        r = self.rng
        if r.random() < 0.5:
            # The length byte claims more or fewer bytes than the datagram holds.
            f = bytearray(self._any_valid(sock))
            f[1] = (f[1] + r.choice((-5, -1, 1, 7, 100))) & 0xFF
            return bytes(f)
        # A payload longer than the message allows, with a correct checksum over it.
        name = r.choice(("HEARTBEAT", "COMMAND_LONG", "LOCAL_POSITION_NED", "PARAM_SET"))
        cls = mf.message_class(name)
        n = r.randint(cls.unpacker.size + 1, 255)
        payload = mf.pack_payload(cls, {}) + r.randbytes(n - cls.unpacker.size)
        sysid = self.o.vehicle_sysid if name in ("HEARTBEAT", "LOCAL_POSITION_NED") else (
            self._foreign_sysid())
        return mf.frame_v2(cls.id, cls.crc_extra, payload, self._seq(sock), sysid, 1,
                           truncated=False)

    def _unknown_msgid(self, sock: int) -> bytes:
        r = self.rng
        while True:
            msgid = r.choice((r.randrange(1 << 24), r.randrange(180, 230),
                              r.randrange(0x10000, 1 << 24)))
            if msgid not in _KNOWN_IDS:
                break
        payload = r.randbytes(r.randint(1, 64))
        return mf.frame_v2(msgid, r.randrange(256), payload, self._seq(sock),
                           r.choice((self.o.vehicle_sysid, self._foreign_sysid())),
                           r.randrange(256), truncated=False)

    def _bad_signature(self, sock: int) -> bytes:
        r = self.rng
        cls = mf.message_class("HEARTBEAT") if r.random() < 0.5 else self.lpn
        fields = ({"type": 2, "autopilot": 12, "base_mode": 129, "custom_mode": 0x03040000,
                   "system_status": 4, "mavlink_version": 3} if cls.id == 0 else
                  {"time_boot_ms": r.randrange(1 << 32), "x": 50.0, "z": -3.0})
        return mf.frame_v2(cls.id, cls.crc_extra, mf.pack_payload(cls, fields),
                           self._seq(sock), self.o.vehicle_sysid, self.o.vehicle_compid,
                           incompat=mf.IFLAG_SIGNED, signature=r.randbytes(13))

    # -- valid frames ---------------------------------------------------------------------------

    def _mavlink1(self, sock: int) -> bytes:
        r = self.rng
        k = r.randrange(5)
        sysid = r.choice((self.o.vehicle_sysid, self._foreign_sysid()))
        if k == 0:
            name, fields = "HEARTBEAT", {
                "type": 2, "autopilot": r.choice((12, 3)), "base_mode": 129,
                "custom_mode": r.choice(PX4_MODES), "system_status": 4, "mavlink_version": 3}
        elif k == 1:
            name, fields = "LOCAL_POSITION_NED", {
                "time_boot_ms": r.randrange(1 << 32), "x": r.uniform(-100, 100),
                "y": r.uniform(-100, 100), "z": r.uniform(-100, 0), "vx": r.choice(
                    EXTREME_FLOATS + (0.0,))}
        elif k == 2:
            name, fields = "COMMAND_LONG", {
                "target_system": self.o.vehicle_sysid, "target_component": r.choice(
                    (0, self.o.target_compid)), "command": r.choice(COMMANDS),
                "param1": 1.0, "param2": r.choice((6.0, 4.0, 21196.0, 2989.0))}
        elif k == 3:
            name, fields = "PARAM_SET", self._param_fields()
        else:
            name, fields = "ATTITUDE", {"time_boot_ms": r.randrange(1 << 32),
                                        "roll": r.uniform(-4, 4), "yaw": r.choice(
                                            EXTREME_FLOATS)}
        return mf.encode(name, fields, self._seq(sock), sysid, r.choice((1, 191, 0)),
                         version=1)

    def _extreme_position(self, sock: int) -> bytes:
        r = self.rng
        payload = bytearray(mf.pack_payload(self.lpn, {"time_boot_ms": r.choice(
            (0, 1, 0xFFFFFFFF, 0x7FFFFFFF, r.randrange(1 << 32)))}))
        forced = r.choice(list(self.lpn_floats))  # at least one field is extreme
        for name, off in self.lpn_floats.items():
            if name == forced or r.random() < 0.5:
                bits = r.choice(EXTREME_BITS)
            else:
                bits = _WORD.unpack(struct.pack("<f", r.uniform(-50, 50)))[0]
            _WORD.pack_into(payload, off, bits)
        sysid, compid = r.choice(((self.o.vehicle_sysid, self.o.vehicle_compid),
                                  (self._foreign_sysid(), 1),
                                  (self.o.vehicle_sysid, r.randrange(256))))
        return mf.frame_v2(self.lpn.id, self.lpn.crc_extra, bytes(payload), self._seq(sock),
                           sysid, compid)

    def _param_fields(self) -> dict[str, Any]:
        r = self.rng
        k = r.randrange(4)
        if k == 0:
            pid, value = r.choice(FXTRACK_PARAMS), r.choice(EXTREME_FLOATS)
        elif k == 1:  # exactly 16 characters: no NUL terminator on the wire
            pid = "".join(r.choice("ABCDEFGHIJKLMNOPQRSTUVWXYZ_0123456789") for _ in range(16))
            value = r.choice(EXTREME_FLOATS + (r.uniform(-1e6, 1e6),))
        elif k == 2:  # bytes that are not ASCII, or not UTF-8 at all
            pid = bytes(r.randrange(128, 256) for _ in range(r.randint(1, 16)))
            value = r.uniform(-10, 10)
        else:
            pid = "FXT_" + "".join(r.choice("ABCXYZ_19") for _ in range(r.randint(0, 12)))
            value = r.choice(EXTREME_FLOATS + (0.0, -1.0))
        return {"target_system": r.choice((self.o.vehicle_sysid, 0, r.randrange(256))),
                "target_component": r.choice((self.o.target_compid, 0, self.o.target_compid,
                                              r.randrange(256))),
                "param_id": pid, "param_value": value, "param_type": r.choice(
                    (9, 9, 6, 1, 10, 0, 255))}

    def _param_set(self, sock: int) -> bytes:
        r = self.rng
        return mf.encode("PARAM_SET", self._param_fields(), self._seq(sock),
                         r.choice((255, self._foreign_sysid(), self.o.vehicle_sysid)),
                         r.choice((190, 0, 1, r.randrange(256))))

    def _command_long(self, sock: int) -> bytes:
        r = self.rng
        command = r.choice(COMMANDS) if r.random() < 0.8 else r.randrange(1 << 16)
        params = [r.choice(EXTREME_FLOATS + (0.0, 1.0, 6.0, 4.0, 21196.0, 2989.0,
                                             r.uniform(-1e4, 1e4)))
                  for _ in range(7)]
        if command == 176 and r.random() < 0.5:
            params[:3] = [1.0, r.choice((6.0, 4.0, 3.0)), 0.0]
        fields = {f"param{i + 1}": v for i, v in enumerate(params)}
        fields.update(command=command, confirmation=r.randrange(256), target_system=r.choice(
            (self.o.vehicle_sysid, 0, r.randrange(256))), target_component=r.choice(
            (self.o.target_compid, self.o.vehicle_compid, 0, r.randrange(256))))
        src = self._foreign_sysid() if r.random() < 0.85 else self.o.vehicle_sysid
        return mf.encode("COMMAND_LONG", fields, self._seq(sock), src,
                         r.choice((190, 1, 191, r.randrange(256))))

    def _set_position_target(self, sock: int) -> bytes:
        r = self.rng
        fields: dict[str, Any] = {
            "time_boot_ms": r.randrange(1 << 32), "target_system": r.choice(
                (self.o.vehicle_sysid, 0)), "target_component": r.choice(
                (self.o.vehicle_compid, self.o.target_compid, 0)),
            "coordinate_frame": r.choice((1, 7, 8, 9, r.randrange(256))),
            "type_mask": r.choice((0x0C3F, 0x0DF8, 0xFFFF, 0, r.randrange(1 << 16)))}
        for name in ("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate"):
            fields[name] = r.choice(EXTREME_FLOATS + (r.uniform(-100, 100),) * 3)
        return mf.encode("SET_POSITION_TARGET_LOCAL_NED", fields, self._seq(sock),
                         r.choice((self._foreign_sysid(), self.o.vehicle_sysid)),
                         r.choice((191, 1, 190)))

    def _foreign_autopilot_heartbeat(self, sock: int) -> bytes:
        r = self.rng
        fields = {"type": r.choice((2, 2, 13, 1, r.randrange(256))),
                  "autopilot": r.choice((12, 3, 12, r.randrange(256))),
                  "base_mode": r.choice((129, 1, 0, r.randrange(256))),
                  "custom_mode": r.choice(PX4_MODES + (4, r.randrange(1 << 32))),
                  "system_status": r.randrange(9), "mavlink_version": 3}
        return mf.encode("HEARTBEAT", fields, self._seq(sock), self._foreign_sysid(),
                         r.choice((1, 1, r.randrange(256))))

    def _spoof_heartbeat(self, sock: int) -> bytes:
        r = self.rng
        fields = {"type": 2, "autopilot": 12, "base_mode": r.choice((129, 1, 0, 157)),
                  "custom_mode": r.choice(PX4_MODES + (r.randrange(1 << 32),)),
                  "system_status": r.choice((4, 3, 5, 6)), "mavlink_version": 3}
        return mf.encode("HEARTBEAT", fields, self._seq(sock), self.o.vehicle_sysid,
                         self.o.vehicle_compid)

    def _spoof_estimate(self, sock: int) -> bytes:
        r = self.rng
        fields = {"time_boot_ms": r.randrange(1 << 32), "x": r.uniform(-20, 20),
                  "y": r.uniform(-20, 20), "z": r.uniform(-30, 0), "vx": r.uniform(-5, 5),
                  "vy": r.uniform(-5, 5), "vz": r.uniform(-5, 5)}
        return mf.encode("LOCAL_POSITION_NED", fields, self._seq(sock), self.o.vehicle_sysid,
                         self.o.vehicle_compid)

    def _flood(self, sock: int) -> list[bytes]:
        r = self.rng
        n = r.randint(50, 500)
        k = r.randrange(6)
        if k == 0:
            make = self._spoof_heartbeat
        elif k == 1:
            make = self._spoof_estimate
        elif k == 2:
            src = self._foreign_sysid()

            def make(s: int) -> bytes:
                return mf.encode("ATTITUDE", {"time_boot_ms": 1, "roll": 0.1}, self._seq(s),
                                 src, 1)
        elif k == 3:
            def make(s: int) -> bytes:
                return mf.encode("PARAM_REQUEST_LIST", {
                    "target_system": self.o.vehicle_sysid,
                    "target_component": self.o.target_compid}, self._seq(s), 255, 190)
        elif k == 4:
            def make(s: int) -> bytes:
                return mf.encode("PARAM_REQUEST_READ", {
                    "target_system": self.o.vehicle_sysid, "target_component": 0,
                    "param_index": -1, "param_id": "FXT_OBS_K1"}, self._seq(s), 255, 190)
        else:
            def make(s: int) -> bytes:
                return mf.encode("COMMAND_LONG", {
                    "target_system": self.o.vehicle_sysid,
                    "target_component": self.o.target_compid, "command": 512,
                    "param1": 148.0}, self._seq(s), 255, 190)
        return [make(sock) for _ in range(n)]
