"""The real-autopilot bench: fxtrack and the autopilot's own position controller on the same
references against ArduCopter SITL or PX4 SIH, scored by the simulator's true position.

    cd sitl && python3 -m autopilots.bench ardupilot --tree ~/ardupilot
    cd sitl && python3 -m autopilots.bench px4 --tree ~/PX4-Autopilot --build ~/PX4-Autopilot/build/px4_sitl_default
    cd sitl && python3 -m autopilots.bench ardupilot --tree DIR --traces ../tests/fixtures/real-traces/ardupilot

Each flight starts the autopilot afresh (new parameters and storage), waits for its EKF,
takes off, hands over to the controller under test, then stops every process by its PID.
The table (markdown) and ``results.json`` go to ``--out``; every flight keeps its files
(truth, estimate, attitude, the autopilot's target, fxtrack's log and console) in its own
folder there. Real time: the autopilots run at speed-up 1. Exit code 0 when every flight
produced a score, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import traceback
from dataclasses import dataclass
from pathlib import Path

from .common import Reference
from .score import ScoreError, score_dir


@dataclass(frozen=True)
class Cell:
    """A reference and the conditions it is flown in."""

    name: str
    ref: Reference
    duration: float
    wind: tuple[float, float, float] | None = None  # speed m/s, direction deg, turbulence


CELLS = {
    # Blend-in times: the shortest that keep the start within 2.4 m/s^3 of jerk (ArduCopter
    # shapes at 5 m/s^3; a 2 s blend of the fast figure asks for 21.6 m/s^3).
    "gentle": Cell("figure-8 r 2 m T 20 s", Reference("figure8", 2.0, 20.0, 4.0), 40.0),
    "fast": Cell("figure-8 r 3 m T 12 s", Reference("figure8", 3.0, 12.0, 6.0), 40.0),
    "wind": Cell("figure-8 r 2 m T 20 s, wind 5 m/s turb 1", Reference("figure8", 2.0, 20.0, 4.0), 40.0, (5.0, 45.0, 1.0)),
    "circle": Cell("circle r 2 m T 20 s", Reference("circle", 2.0, 20.0, 4.0), 40.0),
    "hover": Cell("hover", Reference("hover", blend=2.0), 30.0),
}
WINDOW_START = 6.0
ROOT = Path(__file__).resolve().parents[2]


def controller_args(name: str, extra: list[str]) -> list[str] | None:
    """fxtrack's arguments for a controller name; None for the autopilot's own."""
    if name == "own":
        return None
    if name == "default":
        return list(extra)
    return ["--scheme", name, *extra]


def fly_ardupilot(args: argparse.Namespace, cell: Cell, controller: str, run: Path) -> int:
    """One ArduCopter flight; returns fxtrack's exit code (0 for the own controller)."""
    from . import arducopter as apm

    ap = apm.ArduCopter(apm.ApOptions(Path(args.tree), args.instance), run)
    rc = 0
    try:
        ap.wait_ready()
        fx = controller_args(controller, args.set)
        ap.set_param("GUID_OPTIONS", 0.0 if fx is None else float(args.guid_options))
        if cell.wind is not None:
            for name, v in zip(("SIM_WIND_SPD", "SIM_WIND_DIR", "SIM_WIND_TURB"), cell.wind):
                ap.set_param(name, v)
        for kv in args.ap_param:
            k, v = kv.split("=", 1)
            ap.set_param(k, float(v))
        ap.take_off()
        if fx is None:
            apm.fly_own(ap, cell.ref, cell.duration)
        else:
            rc = apm.fly_fxtrack(ap, Path(args.fxtrack), cell.ref, cell.duration, fx)
    finally:
        ap.close()
    return rc


def fly_px4(args: argparse.Namespace, cell: Cell, controller: str, run: Path) -> int:
    """One PX4 SIH flight; returns fxtrack's exit code (0 for the own controller)."""
    from . import px4

    v = px4.Px4(px4.Px4Options(Path(args.tree), Path(args.build), args.instance), run)
    rc = 0
    try:
        v.wait_ready()
        fx = controller_args(controller, args.set)
        for kv in args.ap_param:
            k, val = kv.split("=", 1)
            v.set_param(k, float(val))
        if cell.wind is not None:
            v.set_wind(*cell.wind)
        if fx is None:
            v.take_off()
            px4.fly_own(v, cell.ref, cell.duration)
        else:
            rc = px4.fly_fxtrack(v, Path(args.fxtrack), cell.ref, cell.duration, fx)
    finally:
        v.close()
    return rc


def fmt(x: float, digits: int = 3) -> str:
    """A number for the table ('-' when missing)."""
    return "-" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def record_traces(args: argparse.Namespace) -> int:
    """Step and chirp on each axis through GUIDED (ArduPilot) or OFFBOARD (PX4)."""
    out = Path(args.traces)
    out.mkdir(parents=True, exist_ok=True)
    for signal in ("step", "chirp"):
        for axis in (0, 1, 2):
            run = Path(args.out) / f"trace-{signal}-{'xyz'[axis]}"
            run.mkdir(parents=True, exist_ok=True)
            print(f"recording {signal} on {'xyz'[axis]} in {run}", flush=True)
            if args.autopilot == "ardupilot":
                from . import arducopter as apm

                ap = apm.ArduCopter(apm.ApOptions(Path(args.tree), args.instance), run)
                try:
                    ap.wait_ready()
                    ap.set_param("GUID_OPTIONS", float(args.guid_options))
                    ap.take_off()
                    apm.excite(ap, signal, axis)
                finally:
                    ap.close()
            else:
                from . import px4

                v = px4.Px4(px4.Px4Options(Path(args.tree), Path(args.build), args.instance), run)
                try:
                    v.wait_ready()
                    v.take_off()
                    px4.excite(v, signal, axis)
                finally:
                    v.close()
            from .traces import write_trace

            write_trace(run, out / f"{signal}-{'xyz'[axis]}.csv")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Command line: see the module docs."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("autopilot", choices=["ardupilot", "px4"])
    p.add_argument("--tree", required=True, help="the autopilot's source tree (ArduPilot: with build/sitl/bin/arducopter)")
    p.add_argument("--build", default="", help="PX4: its build folder (bin/px4, etc/); default TREE/build/px4_sitl_default")
    p.add_argument("--fxtrack", default=str(ROOT / "target" / "release" / "fxtrack"), help="the fxtrack binary (default: the repository's release build)")
    p.add_argument("--cells", default="gentle,fast,wind", help=f"comma list of {','.join(CELLS)}")
    p.add_argument("--controllers", default="own,default,pid", help="own (the autopilot's), default (fxtrack's), or a fxtrack scheme")
    p.add_argument("--set", action="append", default=[], metavar="K=V", help="passed to fxtrack as --set K=V")
    p.add_argument("--ap-param", action="append", default=[], metavar="K=V", help="autopilot parameter set before takeoff")
    p.add_argument("--guid-options", type=int, default=48, help="ArduPilot GUID_OPTIONS for fxtrack's flights")
    p.add_argument("--repeat", type=int, default=1, help="flights per cell and controller")
    p.add_argument("--instance", type=int, default=0, help="SITL instance (ports and system id)")
    p.add_argument("--window-end", type=float, default=0.0, help="end of the scored window, s (default: the cell's duration)")
    p.add_argument("--out", default=str(ROOT / "out" / "real-sitl"), help="folder for the flights and the table (default: out/real-sitl of the repository)")
    p.add_argument("--traces", default="", help="record step and chirp traces into this folder instead of the table")
    args = p.parse_args(argv)
    args.set = [x for kv in args.set for x in ("--set", kv)]
    if args.autopilot == "px4" and not args.build:
        args.build = str(Path(args.tree) / "build" / "px4_sitl_default")
    if args.traces:
        return record_traces(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    failed = 0
    fly = fly_ardupilot if args.autopilot == "ardupilot" else fly_px4
    for cell_key in args.cells.split(","):
        cell = CELLS[cell_key]
        for controller in args.controllers.split(","):
            for k in range(args.repeat):
                run = out / f"{cell_key}-{controller}-{k}"
                run.mkdir(parents=True, exist_ok=True)
                print(f"flying {cell.name} with {controller} (run {k}) in {run}", flush=True)
                row = {"cell": cell_key, "controller": controller, "run": k}
                try:
                    row["exit"] = fly(args, cell, controller, run)
                    end = args.window_end or cell.duration
                    row.update(score_dir(run, (WINDOW_START, end)).as_dict())
                except (ScoreError, TimeoutError, OSError, RuntimeError) as e:
                    failed += 1
                    row["error"] = f"{type(e).__name__}: {e}"
                    traceback.print_exc()
                results.append(row)
                print(json.dumps(row), flush=True)
                (out / "results.json").write_text(json.dumps(results, indent=1))
    print(table(results, args.autopilot))
    (out / "table.md").write_text(table(results, args.autopilot))
    return 1 if failed else 0


def table(results: list[dict], autopilot: str) -> str:
    """The markdown table of the results."""
    lines = [
        f"| cell | controller | true RMS m | true max m | estimate error RMS m | tilt RMS deg | tilt max deg | accel power > 0.5 Hz | exit |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in results:
        name = {"own": f"{autopilot}'s own", "default": "fxtrack default"}.get(r["controller"], f"fxtrack {r['controller']}")
        if "error" in r:
            lines.append(f"| {r['cell']} | {name} | failed: {r['error']} | | | | | | |")
            continue
        lines.append(
            f"| {r['cell']} | {name} | {fmt(r['true_rms'])} | {fmt(r['true_max'])} | {fmt(r['est_err_rms'])} "
            f"| {fmt(r['tilt_rms_deg'], 1)} | {fmt(r['tilt_max_deg'], 1)} | {fmt(r['accel_hf_power'], 4)} | {r.get('exit', '')} |"
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
