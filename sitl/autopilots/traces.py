"""Turns a recorded excitation flight into a small trace fixture.

A trace is one CSV with columns ``t, cmd_x, cmd_y, cmd_z, target_x, target_y, target_z,
applied_x, applied_y, applied_z`` at the command rate: the acceleration commanded (NED,
m/s^2), the autopilot's own acceleration target after its shaping (ArduCopter: the desired
acceleration of its position controller in its dataflash log, PSCN/PSCE/PSCD ``DAN, DAE,
DAD``; empty for PX4, which does not shape; POSITION_TARGET_LOCAL_NED only echoes the
command) and the acceleration the vehicle really had (the central difference of the
simulator's true velocity). ``t`` starts at the first command.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

from .score import Series, read_csv


def _f(r: dict[str, str], k: str) -> float:
    v = r.get(k, "")
    return float(v) if v else math.nan


def applied_acceleration(truth_rows: list[dict[str, str]]) -> Series:
    """The true acceleration (NED) by central differences of the true velocity, in wall time."""
    vel = Series.build((_f(r, "wall"), (_f(r, "vn"), _f(r, "ve"), _f(r, "vd"))) for r in truth_rows)
    out = []
    for i in range(1, len(vel.t) - 1):
        dt = vel.t[i + 1] - vel.t[i - 1]
        if 0.0 < dt < 0.2:
            out.append((vel.t[i], tuple((b - a) / dt for a, b in zip(vel.values[i - 1], vel.values[i + 1]))))
    return Series.build(out)


def shaped_target(run: Path) -> Series | None:
    """ArduCopter's desired acceleration (NED) from the dataflash log the SITL left in
    ``run/ardupilot/logs``, on the autopilot's boot clock; None without a log."""
    logs = sorted((run / "ardupilot" / "logs").glob("*.BIN"))
    if not logs:
        return None
    from pymavlink import DFReader

    df = DFReader.DFReader_binary(str(logs[-1]))
    axes: dict[int, dict[str, float]] = {}
    while (m := df.recv_msg()) is not None:
        kind = m.get_type()
        if kind in ("PSCN", "PSCE", "PSCD"):
            axes.setdefault(m.TimeUS, {})[kind[-1]] = getattr(m, "DA" + kind[-1])
    return Series.build(
        (us / 1e6, (a["N"], a["E"], a["D"])) for us, a in axes.items() if len(a) == 3
    )


def write_trace(run: Path, dest: Path) -> int:
    """Writes ``dest`` from a run folder (command.csv, truth.csv, the dataflash log if any);
    returns the rows written."""
    cmds = read_csv(run / "command.csv")
    target = shaped_target(run)
    applied = applied_acceleration(read_csv(run / "truth.csv"))
    t0 = _f(cmds[0], "wall")
    n = 0
    with dest.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", "cmd_x", "cmd_y", "cmd_z", "target_x", "target_y", "target_z", "applied_x", "applied_y", "applied_z"])
        for r in cmds:
            wall = _f(r, "wall")
            tg = target.at(_f(r, "t_boot")) if target is not None else None
            ap = applied.at(wall)
            if ap is None:
                continue
            w.writerow(
                [f"{wall - t0:.3f}"]
                + [f"{_f(r, k):.4f}" for k in ("cmd_x", "cmd_y", "cmd_z")]
                + ([f"{x:.4f}" for x in tg] if tg is not None else ["", "", ""])
                + [f"{x:.4f}" for x in ap]
            )
            n += 1
    return n
