"""Writers for the ground-truth CSV and the protocol-event JSON Lines log.

Both are plain files flushed at exit (the events file also after every line so that a test
reading it while the stub runs sees complete lines). Non-finite floats are written as ``nan``
in the CSV and as ``null`` in JSON (JSON has no NaN).
"""

from __future__ import annotations

import json
import math
from typing import Any, TextIO

from .dynamics import PlantState, Vec3

TRUTH_HEADER = ("t,x,y,z,vx,vy,vz,roll,pitch,yaw,acmd_x,acmd_y,acmd_z,aapp_x,aapp_y,aapp_z,"
                "dist_x,dist_y,dist_z,mode,armed,offboard")


def _f(x: float) -> str:
    return f"{x:.6f}" if math.isfinite(x) else "nan"


class TruthWriter:
    """One CSV row per physics output (estimate period): sim time s, NED state, Euler angles
    rad, last accepted acceleration setpoint, applied acceleration, true disturbance Delta
    (m/s^2, NED), mode name, armed 0/1, offboard 0/1."""

    def __init__(self, path: str) -> None:
        self.fh: TextIO = open(path, "w", encoding="ascii", newline="\n")
        self.fh.write(TRUTH_HEADER + "\n")
        self.rows = 0

    def row(self, st: PlantState, acmd: Vec3, aapp: Vec3, dist: Vec3, mode: str, armed: bool,
            offboard: bool) -> None:
        vals = (st.t, *st.pos, *st.vel, *st.euler, *acmd, *aapp, *dist)
        self.fh.write(",".join(_f(v) for v in vals)
                      + f",{mode},{int(armed)},{int(offboard)}\n")
        self.rows += 1

    def close(self) -> None:
        self.fh.flush()
        self.fh.close()


def clean(value: Any) -> Any:
    """Make a value JSON-safe: non-finite floats become None, tuples lists."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (list, tuple)):
        return [clean(v) for v in value]
    if isinstance(value, dict):
        return {k: clean(v) for k, v in value.items()}
    return value


class EventLog:
    """JSON Lines: one object per protocol event with ``t`` (sim s), ``wall`` (s since start)
    and ``event``. Without a path it only counts."""

    def __init__(self, path: str | None) -> None:
        self.fh: TextIO | None = open(path, "w", encoding="utf-8") if path else None
        self.count = 0

    def write(self, event: dict[str, Any], wall: float) -> None:
        self.count += 1
        if self.fh is None:
            return
        obj = {"t": event.get("t"), "wall": round(wall, 6), "event": event.get("event")}
        obj.update({k: v for k, v in event.items() if k not in obj})
        self.fh.write(json.dumps(clean(obj), allow_nan=False) + "\n")
        self.fh.flush()

    def close(self) -> None:
        if self.fh is not None:
            self.fh.flush()
            self.fh.close()
