"""Cut the fixtures of tests/fixtures/real-ardupilot/ from a flight recorded on real ArduCopter
SITL (the folders of shared/data/real-sitl/ardupilot-figure8-r2-T20.tar.xz).

Two outputs, both from one flight folder and one window of the vehicle's clock (t_boot, s):

* ``trace``: the conformance trace format of tests/fixtures/real-traces/ (NED, SI):
  ``t,cmd_x,cmd_y,cmd_z,target_x,target_y,target_z,applied_x,applied_y,applied_z``. ``t`` s
  from the window's start; every row carries the acceleration command in force at ``t``
  (fxtrack's ``u_*``, stamped with its ``t_vehicle``); ``target_*`` is ArduCopter's
  jerk-limited desired acceleration (dataflash PSCN/PSCE/PSCD ``DAN, DAE, DAD``) and
  ``applied_*`` its achieved acceleration (``AN, AE, AD``), filled on the rows of its 10 Hz
  log samples and empty on the command rows. (POSITION_TARGET_LOCAL_NED's afx/afy/afz is not
  used: ArduCopter's GUIDED reports the received command there, ``get_target_accel``, not
  the shaped target.)
* ``flightlog``: the rows of fxtrack's ``fxtrack-flight.csv`` in the window, all columns
  kept (the reader checks the header) but the ones ``fxtrack identify`` does not read zeroed
  and numbers rounded to 6 significant digits, so 20 s stay well under 300 kB.

Needs pymavlink (DFReader) for ``trace``.
"""

from __future__ import annotations

import argparse
import bisect
import csv
import sys
from pathlib import Path

#: Columns of the flight log that ``fxtrack identify`` reads (the others are zeroed).
KEEP = ("t", "t_vehicle", "p_x", "p_y", "p_z", "v_x", "v_y", "v_z", "u_x", "u_y", "u_z",
        "uraw_x", "uraw_y", "uraw_z", "limited", "phase", "supervisor", "pd_x", "pd_y", "pd_z")


def _g6(text: str) -> str:
    """A number in 6 significant digits (text kept when it is not a number or is empty)."""
    try:
        return f"{float(text):.6g}"
    except ValueError:
        return text


def flightlog(folder: Path, t0: float, t1: float, out: Path) -> int:
    """Write the window [t0, t1) (vehicle clock) of the folder's flight log; returns rows."""
    with open(folder / "fxtrack-flight.csv", newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        rows = [r for r in reader if r[1] and t0 <= float(r[1]) < t1]
    keep = {header.index(k) for k in KEEP}
    # Optional groups (delta_*, ptrue_*, w_*) must stay all empty or all present.
    with open(out, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(header)
        for r in rows:
            w.writerow([_g6(c) if i in keep else ("" if c == "" else "0")
                        for i, c in enumerate(r)])
    return len(rows)


def trace(folder: Path, t0: float, t1: float, out: Path) -> int:
    """Write the conformance trace of the window [t0, t1) (vehicle clock); returns rows."""
    try:
        from pymavlink import DFReader
    except ImportError as e:  # pragma: no cover - the tool needs it
        raise SystemExit(f"pymavlink is needed to read the dataflash log: {e}")
    cmds: list[tuple[float, float, float, float]] = []
    with open(folder / "fxtrack-flight.csv", newline="") as f:
        for r in csv.DictReader(f):
            if r["t_vehicle"]:
                cmds.append((float(r["t_vehicle"]), float(r["u_x"]), float(r["u_y"]),
                             float(r["u_z"])))
    ct = [c[0] for c in cmds]
    log = DFReader.DFReader_binary(str(folder / "ardupilot-dataflash.BIN"))
    psc: dict[int, dict[str, tuple[float, float]]] = {}
    while True:
        m = log.recv_msg()
        if m is None:
            break
        kind = m.get_type()
        if kind in ("PSCN", "PSCE", "PSCD"):
            ax = kind[-1]
            psc.setdefault(m.TimeUS, {})[ax] = (getattr(m, "DA" + ax), getattr(m, "A" + ax))
    rows: list[tuple[float, list[str]]] = []
    for t, x, y, z in cmds:
        if t0 <= t < t1:
            rows.append((t, [f"{x:.6g}", f"{y:.6g}", f"{z:.6g}", "", "", "", "", "", ""]))
    for us, axes in psc.items():
        t = us / 1e6
        if not t0 <= t < t1 or set(axes) != {"N", "E", "D"}:
            continue
        i = bisect.bisect_right(ct, t) - 1
        if i < 0:
            continue
        _, x, y, z = cmds[i]
        tgt = [f"{axes[a][0]:.6g}" for a in "NED"]
        app = [f"{axes[a][1]:.6g}" for a in "NED"]
        rows.append((t, [f"{x:.6g}", f"{y:.6g}", f"{z:.6g}", *tgt, *app]))
    rows.sort(key=lambda r: r[0])
    with open(out, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["t", "cmd_x", "cmd_y", "cmd_z", "target_x", "target_y", "target_z",
                    "applied_x", "applied_y", "applied_z"])
        for t, cells in rows:
            w.writerow([f"{t - t0:.6f}", *cells])
    return len(rows)


def main(argv: list[str] | None = None) -> int:
    """Command line: ``real_excerpt.py trace|flightlog FOLDER T0 T1 OUT``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("kind", choices=("trace", "flightlog"))
    ap.add_argument("folder", type=Path)
    ap.add_argument("t0", type=float, help="window start, vehicle clock (t_boot) s")
    ap.add_argument("t1", type=float, help="window end, vehicle clock s")
    ap.add_argument("out", type=Path)
    a = ap.parse_args(argv)
    n = (trace if a.kind == "trace" else flightlog)(a.folder, a.t0, a.t1, a.out)
    print(f"{a.out}: {n} rows", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
