"""Raw MAVLink 1/2 framing without pymavlink's parser.

The benches must stay cheap (they measure the controller, not Python) and the hostile
generator must be able to build frames that are wrong on purpose (bad CRC, wrong length,
unknown id), so both frame bytes themselves here. Payload layouts and CRC_EXTRA values come
from pymavlink's generated message classes (``cls.unpacker``, ``cls.ordered_fieldnames``,
``cls.crc_extra``), so there is no second copy of the message definitions; the tests check
that these frames are byte-identical to pymavlink's own ``pack``.
"""

from __future__ import annotations

import os
import re
import struct
from typing import Any, Iterator, Mapping

os.environ.setdefault("MAVLINK20", "1")
try:
    from pymavlink.dialects.v20 import common as mavlink  # noqa: E402
    from pymavlink.generator.mavcrc import x25crc  # noqa: E402
except ImportError as e:  # fail loudly: a bench without pymavlink cannot run
    raise SystemExit(
        "sitl tools need pymavlink: `python3 -m venv target/sitl-venv && "
        f"target/sitl-venv/bin/pip install -r sitl/requirements.txt` ({e})") from e

try:
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx  # pymavlink's own fast path
except ImportError:  # pragma: no cover - fastcrc is pinned in requirements.txt
    _mcrf4xx = None

MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
#: MAVLink 2 incompat flag: the frame carries a 13-byte signature.
IFLAG_SIGNED = 0x01
V2_HEADER = 10
V1_HEADER = 6
SIGNATURE_LEN = 13

_HDR_V2 = struct.Struct("<BBBBBBBHB")
_HDR_V1 = struct.Struct("<BBBBBB")
_CRC = struct.Struct("<H")


def crc16(data: bytes) -> int:
    """CRC-16/MCRF4XX (MAVLink's X.25 checksum) of ``data``."""
    if _mcrf4xx is not None:
        return int(_mcrf4xx(data))
    return int(x25crc(data).crc)  # pragma: no cover


def message_class(name: str) -> Any:
    """pymavlink's class for a message name such as ``"LOCAL_POSITION_NED"``."""
    return getattr(mavlink, f"MAVLink_{name.lower()}_message")


def all_dialect_ids() -> set[int]:
    """Message ids defined by pymavlink's ``all`` dialect (every dialect it ships)."""
    from pymavlink.dialects.v20 import all as everything
    return set(everything.mavlink_map)


def pack_payload(cls: Any, fields: Mapping[str, Any]) -> bytes:
    """The full (untruncated) wire payload of ``cls`` with ``fields`` (missing fields 0).

    Char arrays take ``bytes`` (or ``str``, encoded as UTF-8); numeric fields must fit their
    wire type (``struct.error`` otherwise), floats may be NaN or infinite.
    """
    values = []
    for name, ftype in zip(cls.ordered_fieldnames, _wire_types(cls)):
        v = fields.get(name, b"" if ftype == "s" else 0)
        if ftype == "s" and isinstance(v, str):
            v = v.encode()
        values.append(v)
    return bytes(cls.unpacker.pack(*values))


def _wire_types(cls: Any) -> list[str]:
    cached = _TYPES.get(cls)
    if cached is None:
        # One struct code per ordered field; a count before 's' is a char array. Numeric
        # arrays are not needed by these tools and would misalign the fields: refuse them.
        codes = re.findall(r"(\d*)([a-zA-Z?])", cls.unpacker.format.lstrip("<"))
        if len(codes) != len(cls.ordered_fieldnames) or any(
                n and c != "s" for n, c in codes):
            raise ValueError(f"{cls.msgname}: numeric array fields are not supported")
        cached = [c for _, c in codes]
        _TYPES[cls] = cached
    return cached


_TYPES: dict[Any, list[str]] = {}


def truncate(payload: bytes) -> bytes:
    """MAVLink 2 payload truncation: trailing zero bytes dropped, at least one byte kept."""
    end = len(payload)
    while end > 1 and payload[end - 1] == 0:
        end -= 1
    return payload[:end]


def frame_v2(msgid: int, crc_extra: int, payload: bytes, seq: int, sysid: int, compid: int,
             *, truncated: bool = True, incompat: int = 0, compat: int = 0,
             signature: bytes = b"") -> bytes:
    """A MAVLink 2 frame. ``signature`` (13 bytes) is appended as is: with ``incompat``
    carrying :data:`IFLAG_SIGNED` it makes a (probably badly) signed frame."""
    p = truncate(payload) if truncated else payload
    hdr = _HDR_V2.pack(MAGIC_V2, len(p), incompat, compat, seq & 0xFF, sysid & 0xFF,
                       compid & 0xFF, msgid & 0xFFFF, (msgid >> 16) & 0xFF)
    crc = crc16(hdr[1:] + p + bytes((crc_extra & 0xFF,)))
    return hdr + p + _CRC.pack(crc) + signature


def frame_v1(msgid: int, crc_extra: int, payload: bytes, seq: int, sysid: int,
             compid: int) -> bytes:
    """A MAVLink 1 frame (no truncation; ``msgid`` < 256, no extension fields)."""
    hdr = _HDR_V1.pack(MAGIC_V1, len(payload), seq & 0xFF, sysid & 0xFF, compid & 0xFF,
                       msgid & 0xFF)
    crc = crc16(hdr[1:] + payload + bytes((crc_extra & 0xFF,)))
    return hdr + payload + _CRC.pack(crc)


def encode(name: str, fields: Mapping[str, Any], seq: int, sysid: int, compid: int,
           version: int = 2) -> bytes:
    """A valid frame of message ``name`` (MAVLink 2 truncated, or MAVLink 1)."""
    cls = message_class(name)
    payload = pack_payload(cls, fields)
    if version == 1:
        return frame_v1(cls.id, cls.crc_extra, payload, seq, sysid, compid)
    return frame_v2(cls.id, cls.crc_extra, payload, seq, sysid, compid)


def iter_frames(data: bytes) -> Iterator[tuple[int, int, int, bytes]]:
    """``(msgid, sysid, compid, payload)`` of each frame in a datagram, CRC not checked.

    Meant for the benches' own loopback traffic from a trusted peer: it stops at the first
    byte that is not a frame start or at a frame that runs past the datagram. The payload is
    as sent (MAVLink 2 may truncate trailing zeros: use :func:`field` to read it).
    """
    i, n = 0, len(data)
    while i < n:
        stx = data[i]
        if stx == MAGIC_V2 and i + V2_HEADER <= n:
            length, incompat = data[i + 1], data[i + 2]
            end = i + V2_HEADER + length + 2 + (SIGNATURE_LEN if incompat & IFLAG_SIGNED else 0)
            if end > n:
                return
            msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
            yield msgid, data[i + 5], data[i + 6], data[i + V2_HEADER:i + V2_HEADER + length]
            i = end
        elif stx == MAGIC_V1 and i + V1_HEADER <= n:
            length = data[i + 1]
            end = i + V1_HEADER + length + 2
            if end > n:
                return
            yield data[i + 5], data[i + 3], data[i + 4], data[i + V1_HEADER:i + V1_HEADER + length]
            i = end
        else:
            return


def field(payload: bytes, fmt: struct.Struct, offset: int) -> tuple[Any, ...]:
    """Unpacks ``fmt`` at ``offset`` of a possibly truncated payload (missing bytes are 0)."""
    end = offset + fmt.size
    if len(payload) >= end:
        return fmt.unpack_from(payload, offset)
    return fmt.unpack((payload + bytes(end - len(payload)))[offset:end])
