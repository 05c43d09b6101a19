"""Autopilot parameters: declared once (id, type, default, range, unit), served over MAVLink.

Pure: no pymavlink. The wire encoding of integer parameters follows the autopilot:
PX4 encodes them byte-wise (the int32 bits reinterpreted as the float ``param_value``),
ArduPilot by a C cast (``param_value = float(value)``). REAL32 parameters are plain floats.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Iterable

# MAV_PARAM_TYPE values.
UINT8, INT8, UINT16, INT16, UINT32, INT32, REAL32 = 1, 2, 3, 4, 5, 6, 9
_INT_TYPES = {UINT8: ("<B", 1), INT8: ("<b", 1), UINT16: ("<H", 2), INT16: ("<h", 2),
              UINT32: ("<I", 4), INT32: ("<i", 4)}

BYTEWISE = "bytewise"
C_CAST = "c_cast"


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: ``name`` (at most 16 characters), MAV_PARAM_TYPE, default, inclusive
    range, optional set of allowed values, unit and description."""

    name: str
    ptype: int
    default: float
    min: float
    max: float
    unit: str
    description: str
    allowed: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if len(self.name) > 16:
            raise ValueError(f"parameter id longer than 16 characters: {self.name}")

    def valid(self, value: float) -> bool:
        if not math.isfinite(value) or value < self.min or value > self.max:
            return False
        if self.ptype != REAL32 and value != int(value):
            return False
        return self.allowed is None or value in self.allowed


class ParamTable:
    """Values of a fixed, ordered set of parameters (indices stable for the whole run)."""

    def __init__(self, specs: Iterable[ParamSpec], encoding: str) -> None:
        self.specs = list(specs)
        self.encoding = encoding
        self._index = {s.name: i for i, s in enumerate(self.specs)}
        self._values = {s.name: float(s.default) for s in self.specs}

    def __len__(self) -> int:
        return len(self.specs)

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def names(self) -> list[str]:
        return [s.name for s in self.specs]

    def index(self, name: str) -> int | None:
        return self._index.get(name)

    def spec(self, name: str) -> ParamSpec | None:
        i = self._index.get(name)
        return None if i is None else self.specs[i]

    def set(self, name: str, value: float) -> bool:
        """Set ``name`` to ``value`` if it is within the declared range; return success."""
        spec = self.spec(name)
        if spec is None or not spec.valid(value):
            return False
        self._values[name] = float(value)
        return True

    # -- wire encoding ---------------------------------------------------------------------

    def encode(self, name: str) -> tuple[float, int]:
        """(param_value, param_type) for a PARAM_VALUE of ``name``."""
        spec = self.specs[self._index[name]]
        value = self._values[name]
        if spec.ptype == REAL32:
            return value, REAL32
        if self.encoding == C_CAST:
            return float(int(value)), spec.ptype
        fmt, size = _INT_TYPES[spec.ptype]
        raw = struct.pack(fmt, int(value)) + b"\0" * (4 - size)
        return struct.unpack("<f", raw)[0], spec.ptype

    def decode(self, wire_value: float, wire_type: int) -> float | None:
        """Value carried by a PARAM_SET, or None if it cannot be decoded."""
        if wire_type == REAL32 or wire_type not in _INT_TYPES:
            return float(wire_value) if wire_type == REAL32 else None
        if self.encoding == C_CAST:
            if not math.isfinite(wire_value):
                return None
            return float(round(wire_value))
        fmt, size = _INT_TYPES[wire_type]
        raw = struct.pack("<f", wire_value)
        return float(struct.unpack(fmt, raw[:size])[0])
