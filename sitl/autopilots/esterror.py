"""Extracts a real autopilot's estimate error from a real-SITL flight, for replay offline.

The error is the autopilot's published estimate (``estimate.csv``: LOCAL_POSITION_NED) minus
the simulator's true state (``truth.csv``: SIM_STATE or HIL_STATE_QUATERNION), at each
estimate's receive time, in local NED. ``fxtrack sim --est-error FILE`` adds it to every
estimate of an offline run, so a controller can be tried on the estimate errors a real
autopilot has (an EKF's slow wander, its velocity bias) without flying it again.

Usage: ``python3 -m autopilots.esterror RUN_DIR OUT.csv [--start S] [--end S]`` (times in s
from the run's first estimate; default: all of the run where the truth covers it). Truth
without velocities (lat/lon only) cannot give a velocity error and is refused.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

from .score import ScoreError, Series, _f, load_truth, read_csv

COLUMNS = ["t", "ex", "ey", "ez", "evx", "evy", "evz"]


def estimate_error(run: Path, start: float = 0.0, end: float = float("inf")) -> list[list[float]]:
    """Rows ``t, ex, ey, ez, evx, evy, evz`` of the run in ``run`` (t from its first
    estimate)."""
    est_rows = read_csv(run / "estimate.csv")
    truth_rows = read_csv(run / "truth.csv")
    if "vn" not in truth_rows[0]:
        raise ScoreError(f"{run / 'truth.csv'}: no true velocity (vn, ve, vd)")
    truth_p = load_truth(truth_rows, None)
    truth_v = Series.build(
        (_f(r, "wall"), (_f(r, "vn"), _f(r, "ve"), _f(r, "vd"))) for r in truth_rows
    )
    est = Series.build(
        (_f(r, "wall"), (_f(r, "x"), _f(r, "y"), _f(r, "z"), _f(r, "vx"), _f(r, "vy"),
                         _f(r, "vz")))
        for r in est_rows
    )
    if not est.t:
        raise ScoreError(f"{run / 'estimate.csv'}: no estimates")
    t0 = est.t[0]
    out: list[list[float]] = []
    for t, e in zip(est.t, est.values):
        rel = t - t0
        if rel < start or rel > end:
            continue
        p, v = truth_p.at(t), truth_v.at(t)
        if p is None or v is None:
            continue
        out.append([rel, *(e[i] - p[i] for i in range(3)), *(e[3 + i] - v[i] for i in range(3))])
    if len(out) < 2:
        raise ScoreError(f"{run}: the truth covers fewer than 2 estimates")
    return out


def write(rows: list[list[float]], path: Path) -> None:
    """Writes the rows with the header ``fxtrack sim --est-error`` reads."""
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for r in rows:
            w.writerow([f"{r[0]:.4f}", *(f"{x:.5f}" for x in r[1:])])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="a real-SITL flight's folder")
    ap.add_argument("out", type=Path, help="the CSV to write")
    ap.add_argument("--start", type=float, default=0.0, help="first second kept")
    ap.add_argument("--end", type=float, default=float("inf"), help="last second kept")
    ns = ap.parse_args(argv)
    try:
        rows = estimate_error(ns.run, ns.start, ns.end)
    except ScoreError as e:
        print(f"esterror: {e}", file=sys.stderr)
        return 2
    write(rows, ns.out)
    span = rows[-1][0] - rows[0][0]
    print(f"{ns.out}: {len(rows)} estimates over {span:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
