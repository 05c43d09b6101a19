"""Raw framing of the bench tools: byte-identical to pymavlink, decodable, walkable."""

from __future__ import annotations

import math
import struct

from pymavlink.dialects.v20 import common as mavlink

from tools import mavframe as mf

CASES = [
    ("HEARTBEAT", {"type": 2, "autopilot": 12, "base_mode": 129, "custom_mode": 0x03040000,
                   "system_status": 4, "mavlink_version": 3}),
    ("LOCAL_POSITION_NED", {"time_boot_ms": 123456, "x": 1.5, "y": -2.0, "z": -10.0,
                            "vx": 0.25, "vy": 0.0, "vz": 0.0}),
    ("SET_POSITION_TARGET_LOCAL_NED", {"time_boot_ms": 99, "target_system": 1,
                                       "target_component": 1, "coordinate_frame": 1,
                                       "type_mask": 0x0C3F, "afx": 0.5, "afy": -0.5,
                                       "afz": 0.0}),
    ("COMMAND_LONG", {"target_system": 1, "target_component": 1, "command": 176,
                      "param1": 1.0, "param2": 6.0}),
    ("PARAM_SET", {"target_system": 1, "target_component": 191, "param_id": b"FXT_OBS_K1",
                   "param_value": 2.5, "param_type": 9}),
    ("STATUSTEXT", {"severity": 6, "text": b"hello"}),
    ("SYS_STATUS", {"load": 500, "voltage_battery": 12000, "battery_remaining": 80}),
]


def pymavlink_frame(name: str, fields: dict, seq: int, sysid: int, compid: int) -> bytes:
    cls = mf.message_class(name)
    args = {}
    for fname, ftype in zip(cls.fieldnames, cls.fieldtypes):
        args[fname] = fields.get(fname, b"" if ftype == "char" else 0)
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq
    return bytes(cls(**args).pack(mav))


def test_v2_frames_are_byte_identical_to_pymavlink() -> None:
    for i, (name, fields) in enumerate(CASES):
        assert mf.encode(name, fields, 200 + i, 1, 191) == pymavlink_frame(
            name, fields, 200 + i, 1, 191), name


def test_v1_frames_decode_with_pymavlink() -> None:
    for name, fields in CASES[:5]:
        frame = mf.encode(name, fields, 7, 3, 4, version=1)
        assert frame[0] == mf.MAGIC_V1
        parser = mavlink.MAVLink(None)
        msgs = parser.parse_buffer(frame)
        assert msgs is not None and len(msgs) == 1, name
        m = msgs[0]
        assert m.get_type() == name and m.get_srcSystem() == 3 and m.get_srcComponent() == 4


def test_non_finite_floats_survive_the_encoder() -> None:
    frame = mf.encode("LOCAL_POSITION_NED", {"time_boot_ms": 1, "x": math.nan,
                                             "y": math.inf, "z": -1e30}, 0, 1, 1)
    m = mavlink.MAVLink(None).parse_buffer(frame)[0]
    assert math.isnan(m.x) and m.y == math.inf and m.z == struct.unpack("<f", struct.pack(
        "<f", -1e30))[0]


def test_iter_frames_walks_v1_v2_and_signed_frames() -> None:
    a = mf.encode("HEARTBEAT", CASES[0][1], 1, 1, 1)
    b = mf.encode("COMMAND_LONG", CASES[3][1], 2, 9, 8, version=1)
    cls = mf.message_class("LOCAL_POSITION_NED")
    c = mf.frame_v2(cls.id, cls.crc_extra, mf.pack_payload(cls, CASES[1][1]), 3, 1, 1,
                    incompat=mf.IFLAG_SIGNED, signature=bytes(range(13)))
    frames = list(mf.iter_frames(a + b + c))
    assert [(f[0], f[1], f[2]) for f in frames] == [(0, 1, 1), (76, 9, 8), (32, 1, 1)]
    (t,) = mf.field(frames[2][3], struct.Struct("<I"), 0)
    assert t == 123456
    # A frame that runs past the datagram ends the walk without raising.
    assert [f[0] for f in mf.iter_frames(a + c[:-5])] == [0]
    assert list(mf.iter_frames(b"\x00garbage")) == []


def test_field_reads_truncated_payloads_as_zero_padded() -> None:
    frame = mf.encode("SET_POSITION_TARGET_LOCAL_NED", {"time_boot_ms": 5}, 0, 1, 1)
    (_, _, _, payload), = list(mf.iter_frames(frame))
    assert len(payload) < 53  # MAVLink 2 dropped the trailing zeros
    assert mf.field(payload, struct.Struct("<HBBB"), 48) == (0, 0, 0, 0)
    assert mf.truncate(bytes(5)) == b"\x00"
