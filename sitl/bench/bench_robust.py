"""Robustness matrix: every scheme against the SITL stub over a grid of estimate errors,
link faults, plant mismatch and wind, scored against the stub's truth (issue 13, item 3).

    python3 sitl/bench/bench_robust.py [--quick] [--models pointmass,rigidbody,ap-pointmass]
        [--schemes kf-adp,...] [--cells clean,white-mid,...] [--seeds K] [--jobs N]
        [--json FILE] [--out DIR] [--no-build] [--keep-logs] [--render JSON]
        [--config FILE] [--set KEY=VALUE ...]

Standard library only; run it with the system ``python3``. It builds ``cargo build
--release`` (unless ``--no-build``), sets up ``target/sitl-venv`` the way ``bench_all.py``
does, then flies, for every model x cell x scheme x seed, one lockstep demo flight

    target/release/fxtrack demo --scheme S --no-compare --model M --out DIR \\
        --stub-arg=--seed=N --stub-arg=--OPT=VALUE ...

(the demo's own stub options: PX4, paper trajectory, paper disturbance, lockstep, 20 s;
model ``ap-pointmass``, opt-in: the point mass with the stub's ArduCopter personality,
``--autopilot ardupilot``, which shapes the acceleration setpoints as ArduCopter does;
the cell's options are appended, so they win; ``--config FILE`` and ``--set KEY=VALUE``
go to every demo, e.g. to fly the output of ``fxtrack tune``). Runs are independent (own ``--out``, ephemeral
ports) and ``--jobs N`` flies N at once.

Cells (stub options added to the demo's; W = ``--pos-noise 0.02 --vel-noise 0.05``, the
"GPS-like" white level of the issue's targets):

==============  ======================================================  ============
cell            stub options                                            noisy
==============  ======================================================  ============
clean           none (exact estimates)                                  no
white-lo        --pos-noise 0.005 --vel-noise 0.02                      yes
white-mid       W (--pos-noise 0.02 --vel-noise 0.05)                   yes
white-hi        --pos-noise 0.05 --vel-noise 0.1                        yes
gm-lo           --pos-gm 0.005,0.5 --vel-gm 0.02,0.5                    yes
gm-mid          --pos-gm 0.02,0.5 --vel-gm 0.05,0.5                     yes
gm-hi           --pos-gm 0.05,0.5 --vel-gm 0.1,0.5                      yes
delay20         W + --est-delay 0.02                                    yes
delay30         W + --est-delay 0.03                                    yes
delay50         W + --est-delay 0.05                                    yes
link            W + --latency-ms 10 --jitter-ms 10                      yes
lag             --lag 0.15 (point mass only; its default is 0.05)       no
lag-w           W + --lag 0.15 (point mass only)                        yes
mass            --mass 2.6 (point mass, nominal 2.0), 1.3 (rigid, 1.0)  no
mass-w          W + the same mass                                       yes
wind            --wind=3,2,0 (m/s NED; mean wind force, plus the paper  no
                disturbance)
wind-w          W + --wind=3,2,0                                        yes
gust            --wind=3,0,0 --gust 1.0 (Dryden)                        no
gust-w          W + --wind=3,0,0 --gust 1.0                             yes
==============  ======================================================  ============

The colored cells carry Gauss-Markov noise of the same standard deviations as the white
cells of the same level (TAU = 0.5 s), alone, so that "colored noise of the same size" is
compared with white noise of that size. The delay and link cells add their fault to W
(a delay without noise is not a realistic estimate). Each plant/wind cell is flown both
exact (what the fault alone does) and with W (the "-w" twin: the fault as a real vehicle
sees it).

Scores, from ``DIR/<scheme>/flight.csv`` (the rows of phase "tracking" or "ending" from the
first "tracking" row; time t - t0 from that row; left-rectangle integration over the time
to the next row, as fxtrack's own metrics), over the window 6 s <= t - t0 < 20 s:

- ``rms``: RMS of the true position error |ptrue - pd| (m), time weighted;
- ``energy``: the integral of ||u||^2 dt (m^2/s^3), u the command sent (``u_x..z``);
- ``smooth``: RMS over the window's rows of |u_k - u_(k-1)| (m/s^2 per step; the stub's
  estimate period, 20 ms), u_(k-1) the previous tracking row.

The demo's stdout line "tracking: RMS position X m" (also truth based) is kept as
``rms_demo`` and compared (a mismatch is reported on stderr and in the JSON). Lockstep
misses while fxtrack was in OFFBOARD (from ``events.jsonl``) are counted per run: a loaded
machine shows up there, not silently in the figures. So is a slow start (``tracking_start_s``
from the demo's "phases:" line, flagged on stderr past 0.3 s): before tracking the stub runs
free, and in the wind cells the vehicle drifts meanwhile, so their figures can vary a little
with the machine's load (seen once: rigid body wind, afxdo-adp, 1.35 m against 1.16 m).

Output on stdout: the matrix (rows cell x model, one column per scheme; each entry
``rms / E / S``: the mean RMS in m over the seeds (``mean (worst)`` with more than one seed),
E = mean energy / pid's mean energy in the same cell and model, S = the same ratio of
smoothness; pid's own entry gives its absolute energy and smoothness instead, "-" where pid
was not flown), then the targets of the issue for kf-adp (the flight default), each with the
measured value (the mean over seeds) and "met"/"missed". Raw results: ``--json`` (default
``target/bench/bench_robust.json``, ``bench_robust-quick.json`` with ``--quick``). The
flight logs are deleted after scoring unless ``--keep-logs`` (about 2 MB a run); the demo's
stdout stays in ``<out>/<model>/<cell>/s<seed>/<scheme>.stdout``.

``--quick``: the point mass, cells clean, white-mid, gm-mid, delay30, schemes kf-adp,
afxdo-adp and pid (12 flights). Exit 0 when every run completed (a missed target is a
result), 1 when a run failed, 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import re
import shlex
import shutil
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

SITL = Path(__file__).resolve().parents[1]
if str(SITL) not in sys.path:
    sys.path.insert(0, str(SITL))

from bench import common  # noqa: E402  (standard library only; never bench_all)
from bench.common import ROOT  # noqa: E402

SCHEMES = ["kf-adp", "afxdo-adp", "fido-adp", "eso-adp", "adpfrl", "adpvlr", "adp2",
           "afxdo-nolearn", "pid"]
MODELS = ["pointmass", "rigidbody"]
#: Opt-in models (``--models``): the point mass flown by the stub's ArduCopter personality
#: (demo ``--autopilot ardupilot``: acceleration setpoints shaped with PSC_JERK_XY/Z = 5 m/s^3
#: at 400 Hz, ANGLE_MAX, ATC_INPUT_TC lag; GUID_OPTIONS as the stub's default, 0: horizontal
#: position and velocity stabilised around the integrated path, as ArduCopter does). Its cells
#: are the point mass's.
EXTRA_MODELS = {"ap-pointmass": ("pointmass", "ardupilot")}
ALL_MODELS = MODELS + list(EXTRA_MODELS)
WINDOW = (6.0, 20.0)
DEFAULT_MASS = {"pointmass": 2.6, "rigidbody": 1.3,  # nominal 2.0 and 1.0, +30 %
                "ap-pointmass": 2.6}
W = ["--pos-noise=0.02", "--vel-noise=0.05"]
QUICK_CELLS = ["clean", "white-mid", "gm-mid", "delay30"]
QUICK_SCHEMES = ["kf-adp", "afxdo-adp", "pid"]
TARGET_SCHEME = "kf-adp"
RUN_TIMEOUT_S = 600.0
SLOW_START_S = 0.3  # typical 0.03-0.1 s; more: the stub ran free longer before tracking


@dataclass(frozen=True)
class Cell:
    """One condition of the grid: stub options per model (a model absent: not flown)."""

    name: str
    desc: str
    args: dict[str, list[str]]
    noisy: bool


def _both(args: list[str]) -> dict[str, list[str]]:
    return {m: list(args) for m in ALL_MODELS}


def _white(p: float, v: float) -> list[str]:
    return [f"--pos-noise={p}", f"--vel-noise={v}"]


def _gm(p: float, v: float) -> list[str]:
    return [f"--pos-gm={p},0.5", f"--vel-gm={v},0.5"]


LEVELS = {"lo": (0.005, 0.02), "mid": (0.02, 0.05), "hi": (0.05, 0.1)}


def make_cells() -> list[Cell]:
    cells = [Cell("clean", "exact estimates", _both([]), False)]
    for lv, (p, v) in LEVELS.items():
        cells.append(Cell(f"white-{lv}", f"white {p}/{v}", _both(_white(p, v)), True))
    for lv, (p, v) in LEVELS.items():
        cells.append(Cell(f"gm-{lv}", f"colored {p}/{v}, tau 0.5 s", _both(_gm(p, v)), True))
    for ms in (20, 30, 50):
        cells.append(Cell(f"delay{ms}", f"W + est. delay {ms} ms",
                          _both(W + [f"--est-delay={ms / 1000}"]), True))
    cells.append(Cell("link", "W + link 10 ms, jitter 10 ms",
                      _both(W + ["--latency-ms=10", "--jitter-ms=10"]), True))
    lag = ["--lag=0.15"]
    pm = ["pointmass", "ap-pointmass"]
    cells.append(Cell("lag", "actuation lag 0.15 s", {m: lag for m in pm}, False))
    cells.append(Cell("lag-w", "W + actuation lag 0.15 s", {m: W + lag for m in pm}, True))
    mass = {m: [f"--mass={DEFAULT_MASS[m]}"] for m in ALL_MODELS}
    cells.append(Cell("mass", "mass +30 %", mass, False))
    cells.append(Cell("mass-w", "W + mass +30 %", {m: W + a for m, a in mass.items()}, True))
    wind = ["--wind=3,2,0"]
    cells.append(Cell("wind", "wind 3,2,0 m/s", _both(wind), False))
    cells.append(Cell("wind-w", "W + wind 3,2,0 m/s", _both(W + wind), True))
    gust = ["--wind=3,0,0", "--gust=1.0"]
    cells.append(Cell("gust", "wind 3,0,0 + gust 1.0", _both(gust), False))
    cells.append(Cell("gust-w", "W + wind 3,0,0 + gust 1.0", _both(W + gust), True))
    return cells


CELLS = make_cells()
CELL_BY_NAME = {c.name: c for c in CELLS}


# --------------------------------------------------------------------------------------
# Scoring (pure; tested on a synthetic flight.csv)


def _f(row: dict[str, str], key: str) -> float | None:
    try:
        v = float(row[key])
    except (KeyError, TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def tracked_rows(csv_path: Path) -> list[dict[str, str]]:
    """The rows of phase tracking/ending from the first tracking row on, in order."""
    out: list[dict[str, str]] = []
    started = False
    with open(csv_path, newline="") as f:
        for row in csv.DictReader(f):
            phase = row.get("phase")
            if not started and phase == "tracking":
                started = True
            if started and phase in ("tracking", "ending"):
                out.append(row)
    return out


def score_rows(rows: list[dict[str, str]],
               window: tuple[float, float] = WINDOW) -> dict[str, Any]:
    """rms (truth), energy and smooth over ``window`` (s from the first row) of
    :func:`tracked_rows`' output; None where the window holds nothing usable."""
    parsed = []
    for row in rows:
        t = _f(row, "t")
        u = [_f(row, f"u_{a}") for a in "xyz"]
        pd = [_f(row, f"pd_{a}") for a in "xyz"]
        pt = [_f(row, f"ptrue_{a}") for a in "xyz"]
        if t is None:
            continue
        parsed.append((t, None if None in u else u, None if None in pd or None in pt
                       else sum((a - b) ** 2 for a, b in zip(pt, pd))))
    res: dict[str, Any] = {"rms": None, "energy": None, "smooth": None, "window_rows": 0,
                           "no_truth_rows": 0}
    if not parsed:
        return res
    t0 = parsed[0][0]
    e2_sum = e2_time = energy = 0.0
    du2_sum, du_n = 0.0, 0
    energy_ok = True
    for k, (t, u, e2) in enumerate(parsed):
        rel = t - t0
        if not in_window(window, rel):
            continue
        res["window_rows"] += 1
        dt = parsed[k + 1][0] - t if k + 1 < len(parsed) else 0.0
        if e2 is None:
            res["no_truth_rows"] += 1
        else:
            e2_sum += e2 * dt
            e2_time += dt
        if u is None:
            energy_ok = False
        else:
            energy += sum(x * x for x in u) * dt
            prev = parsed[k - 1][1] if k > 0 else None
            if prev is not None:
                du2_sum += sum((a - b) ** 2 for a, b in zip(u, prev))
                du_n += 1
    if res["window_rows"] == 0:
        return res
    res["rms"] = math.sqrt(e2_sum / e2_time) if e2_time > 0 else None
    res["energy"] = energy if energy_ok else None
    res["smooth"] = math.sqrt(du2_sum / du_n) if du_n else None
    return res


def in_window(window: tuple[float, float], rel: float) -> bool:
    """The window is half open, [a, b), like fxtrack's metrics (with a float tolerance:
    log times are sums of 20 ms steps)."""
    return window[0] - 1e-9 <= rel < window[1] - 1e-9


def score_flight(csv_path: Path, window: tuple[float, float] = WINDOW) -> dict[str, Any]:
    return score_rows(tracked_rows(csv_path), window)


def offboard_misses(events_path: Path) -> int | None:
    """Lockstep misses while the vehicle was in OFFBOARD (events.jsonl); None if unreadable."""
    try:
        lines = events_path.read_text().splitlines()
    except OSError:
        return None
    inside, n = False, 0
    for line in lines:
        try:
            ev = json.loads(line)
        except ValueError:
            continue
        if ev.get("event") == "mode":
            inside = ev.get("to") == "OFFBOARD"
        elif ev.get("event") == "lockstep_miss" and inside:
            n += 1
    return n


_RMS_RE = re.compile(r"tracking: RMS position ([-0-9.e+]+) m")


def parse_demo_rms(stdout: str) -> float | None:
    m = _RMS_RE.search(stdout)
    return float(m.group(1)) if m else None


_START_RE = re.compile(r"tracking@([0-9.]+)s")


def parse_tracking_start(stdout: str) -> float | None:
    """Wall seconds from the demo's start to tracking (its "phases:" line). Before tracking
    the stub runs free (Hold): with wind the vehicle drifts meanwhile, so a slow start (a
    loaded machine) changes a wind cell's initial state; the noise-free cells hold still."""
    m = _START_RE.search(stdout)
    return float(m.group(1)) if m else None


_LOG_RE = re.compile(r"^\s*log: (.+flight\.csv)\s*$", re.M)


def find_flight_log(stdout: str, demo_out: Path) -> Path | None:
    """The demo's flight log: the path of its "log:" line, else the one
    ``demo_out/*/flight.csv``. (The demo names the directory after the scheme's label, which
    is not always the name asked for: ``--scheme adpvlr`` flies as "afxdo-adp".)"""
    m = _LOG_RE.search(stdout)
    if m and Path(m.group(1)).exists():
        return Path(m.group(1))
    found = sorted(demo_out.glob("*/flight.csv"))
    return found[0] if len(found) == 1 else None


def crosscheck_ok(rms: float | None, rms_demo: float | None) -> bool | None:
    """Our RMS and the demo's agree (the demo prints 3 significant digits)."""
    if rms is None or rms_demo is None:
        return None
    return abs(rms - rms_demo) <= 0.01 * max(abs(rms_demo), 1e-3) + 1e-4


# --------------------------------------------------------------------------------------
# Aggregation, targets, tables (pure)


def _mean(xs: list[float]) -> float | None:
    return sum(xs) / len(xs) if xs else None


def aggregate(runs: list[dict[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    """``summary[model][cell][scheme]``: mean/worst RMS, mean energy and smoothness over
    the completed seeds, ``n`` completed, ``failed`` the others."""
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in runs:
        groups.setdefault((r["model"], r["cell"], r["scheme"]), []).append(r)
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for (model, cell, scheme), rs in groups.items():
        ok = [r for r in rs if not r.get("error")]
        rms = [r["rms"] for r in ok]
        out.setdefault(model, {}).setdefault(cell, {})[scheme] = {
            "rms_mean": _mean(rms), "rms_worst": max(rms) if rms else None,
            "energy_mean": _mean([r["energy"] for r in ok]),
            "smooth_mean": _mean([r["smooth"] for r in ok]),
            "n": len(ok), "failed": len(rs) - len(ok),
            "errors": sorted({r["error"] for r in rs if r.get("error")})}
    return out


def _get(summary: dict[str, Any], model: str, cell: str, scheme: str) -> dict[str, Any] | None:
    s = ((summary.get(model) or {}).get(cell) or {}).get(scheme)
    return s if s and s.get("n") else None


def fmt_entry(s: dict[str, Any] | None, pid: dict[str, Any] | None, is_pid: bool,
              failed_note: bool = True) -> str:
    if s is None:
        return "-"
    rms = common.fmt_num(s["rms_mean"])
    if s["n"] > 1 or s.get("failed"):
        rms += f" ({common.fmt_num(s['rms_worst'])})"
    if is_pid:
        body = f"{rms} / E {common.fmt_num(s['energy_mean'])} / S {common.fmt_num(s['smooth_mean'])}"
    else:
        e = common.ratio(s["energy_mean"], pid["energy_mean"]) if pid else None
        sm = common.ratio(s["smooth_mean"], pid["smooth_mean"]) if pid else None
        body = f"{rms} / {common.fmt_num(e)} / {common.fmt_num(sm)}"
    if failed_note and s.get("failed"):
        body += f" [{s['failed']} failed]"
    return body


def render_matrix(doc: dict[str, Any]) -> str:
    summary = doc.get("summary") or aggregate(doc.get("runs") or [])
    plan = doc.get("plan") or {}
    schemes = plan.get("schemes") or SCHEMES
    cells = plan.get("cells") or [c.name for c in CELLS]
    models = plan.get("models") or MODELS
    head = ["cell", "model", "stub options (+ demo: paper disturbance)"] + schemes
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for cname in cells:
        cell = CELL_BY_NAME.get(cname)
        for model in models:
            if cell is None or model not in cell.args:
                continue
            if not (summary.get(model) or {}).get(cname):
                continue
            pid = _get(summary, model, cname, "pid")
            entries = []
            for sch in schemes:
                raw = ((summary.get(model) or {}).get(cname) or {}).get(sch)
                if raw and not raw.get("n"):
                    entries.append(f"failed ({raw.get('failed')})")
                else:
                    entries.append(fmt_entry(_get(summary, model, cname, sch), pid,
                                             sch == "pid"))
            opts = " ".join(cell.args[model]) or "none"
            lines.append("| " + " | ".join([cname, model, opts] + entries) + " |")
    return "\n".join(lines)


def evaluate_targets(summary: dict[str, Any], scheme: str = TARGET_SCHEME
                     ) -> list[dict[str, Any]]:
    """The issue's targets for ``scheme`` that the summary can judge: target, measured,
    verdict ("met"/"missed"); targets whose cells were not flown are left out."""
    out: list[dict[str, Any]] = []

    def rms(model: str, cell: str) -> float | None:
        s = _get(summary, model, cell, scheme)
        return s["rms_mean"] if s else None

    def add(target: str, measured: str, ok: bool) -> None:
        out.append({"target": target, "measured": measured,
                    "verdict": "met" if ok else "missed"})

    for model, cell, bound in (("pointmass", "white-lo", 0.03), ("pointmass", "white-mid", 0.04),
                               ("pointmass", "white-hi", 0.08),
                               ("rigidbody", "white-mid", 0.18),
                               ("pointmass", "clean", 0.018 * 1.2),
                               ("rigidbody", "clean", 0.30 * 1.2)):
        v = rms(model, cell)
        if v is not None:
            add(f"{model} {cell}: RMS <= {common.fmt_num(bound)} m", f"{common.fmt_num(v)} m",
                v <= bound)
    for model in MODELS:
        for lv in LEVELS:
            w, g = rms(model, f"white-{lv}"), rms(model, f"gm-{lv}")
            if w is not None and g is not None:
                add(f"{model} gm-{lv}: RMS <= 1.5 x white-{lv}",
                    f"{common.fmt_num(g)} m vs {common.fmt_num(w)} m ({common.fmt_num(g / w)}x)",
                    g <= 1.5 * w)
        w, d = rms(model, "white-mid"), rms(model, "delay30")
        if w is not None and d is not None:
            add(f"{model} delay30: RMS <= 1.5 x white-mid",
                f"{common.fmt_num(d)} m vs {common.fmt_num(w)} m ({common.fmt_num(d / w)}x)",
                d <= 1.5 * w)
    for model in MODELS:
        for cell in CELLS:
            if not cell.noisy:
                continue
            s, p = _get(summary, model, cell.name, scheme), _get(summary, model, cell.name,
                                                                  "pid")
            if s is None or p is None:
                continue
            e = common.ratio(s["energy_mean"], p["energy_mean"])
            sm = common.ratio(s["smooth_mean"], p["smooth_mean"])
            if e is None or sm is None:
                continue
            ok_e, ok_s = e <= 1.2, sm <= 1.0
            out.append({"target": f"{model} {cell.name}: energy <= 1.2 x pid, "
                                  "smoothness <= pid",
                        "measured": f"E {common.fmt_num(e)}x, S {common.fmt_num(sm)}x",
                        "verdict": "met" if ok_e and ok_s else "missed (" + ", ".join(
                            x for x, ok in (("energy", ok_e), ("smoothness", ok_s))
                            if not ok) + ")"})
    return out


def render_targets(targets: list[dict[str, Any]], scheme: str = TARGET_SCHEME) -> str:
    lines = [f"| target ({scheme}, mean over seeds) | measured | verdict |",
             "| --- | --- | --- |"]
    for t in targets:
        lines.append(f"| {t['target']} | {t['measured']} | {t['verdict']} |")
    if not targets:
        lines.append("| (no target cell was flown) | - | - |")
    return "\n".join(lines)


def render(doc: dict[str, Any]) -> str:
    """Both tables and a header line of a result document."""
    summary = doc.get("summary") or aggregate(doc.get("runs") or [])
    m = doc.get("machine") or {}
    plan = doc.get("plan") or {}
    runs = doc.get("runs") or []
    bad_x = sum(1 for r in runs if r.get("crosscheck_ok") is False)
    misses = sum(r.get("offboard_misses") or 0 for r in runs)
    head = (f"Robustness matrix, {m.get('date', '-')} UTC, {m.get('nproc', '-')} x "
            f"{m.get('cpu_model', '-')}, fxtrack {m.get('commit', '-')}; "
            f"{plan.get('seeds', 1)} seed(s) per cell, {plan.get('jobs', 1)} job(s)"
            f"{'; QUICK (not for quoting)' if plan.get('quick') else ''}; "
            f"{len(runs)} runs, {sum(1 for r in runs if r.get('error'))} failed, "
            f"{misses} lockstep misses in OFFBOARD, {bad_x} RMS cross-check mismatches"
            f"{'; ' + format(doc['elapsed_s'], '.0f') + ' s' if doc.get('elapsed_s') else ''}"
            ".\nEntry: RMS 6-20 s of |ptrue - pd| in m (worst seed in parentheses) / energy "
            "ratio to pid / smoothness ratio to pid; pid: RMS / E energy (m^2/s^3) / S "
            "smoothness (m/s^2 per step). W = --pos-noise 0.02 --vel-noise 0.05.")
    return "\n\n".join([head, render_matrix({**doc, "summary": summary}),
                        render_targets(evaluate_targets(summary))])


def merge_docs(docs: list[dict[str, Any]]) -> dict[str, Any]:
    """One document of several runs of the bench: the runs keyed by (model, cell, scheme,
    seed), later documents replacing earlier ones; the plan the union (canonical order);
    machine, date and elapsed time of the first, summed elapsed time."""
    if len(docs) == 1:
        return docs[0]
    runs: dict[tuple[str, str, str, int], dict[str, Any]] = {}
    for d in docs:
        for r in d.get("runs") or []:
            runs[(r["model"], r["cell"], r["scheme"], r["seed"])] = r
    plans = [d.get("plan") or {} for d in docs]

    def union(key: str, order: list[str]) -> list[str]:
        got = {x for pl in plans for x in pl.get(key) or []}
        return [x for x in order if x in got]

    plan = {"models": union("models", ALL_MODELS), "schemes": union("schemes", SCHEMES),
            "cells": union("cells", [c.name for c in CELLS]),
            "seeds": max(int(pl.get("seeds") or 1) for pl in plans),
            "jobs": plans[0].get("jobs", 1), "quick": any(pl.get("quick") for pl in plans)}
    elapsed = sum(float(d.get("elapsed_s") or 0.0) for d in docs)
    return {**docs[0], "plan": plan, "runs": list(runs.values()), "summary": None,
            "elapsed_s": elapsed or None}


# --------------------------------------------------------------------------------------
# Running


def parse_list(value: str, allowed: list[str], what: str) -> list[str]:
    """A comma list, every item in ``allowed`` (order of ``allowed``); ValueError else."""
    items = [x.strip() for x in value.split(",") if x.strip()]
    if not items:
        raise ValueError(f"--{what}: empty list")
    bad = [x for x in items if x not in allowed]
    if bad:
        raise ValueError(f"--{what}: unknown {', '.join(bad)} (known: {', '.join(allowed)})")
    return [x for x in allowed if x in items]


def plan_runs(models: list[str], cells: list[str], schemes: list[str], seeds: int,
              demo_args: list[str] | None = None) -> list[dict[str, Any]]:
    """Every flight of the matrix; ``demo_args`` (``--config FILE``, ``--set K=V``) go to
    every demo."""
    jobs = []
    for model in models:
        for cname in cells:
            cell = CELL_BY_NAME[cname]
            if model not in cell.args:
                continue
            for seed in range(1, seeds + 1):
                for scheme in schemes:
                    jobs.append({"model": model, "cell": cname, "scheme": scheme,
                                 "seed": seed, "stub_args": [f"--seed={seed}"]
                                 + cell.args[model],
                                 "demo_args": list(demo_args or [])})
    return jobs


def demo_cmd(exe: str, job: dict[str, Any], out: Path) -> list[str]:
    """The demo flight of ``job`` (an ``EXTRA_MODELS`` name: its airframe and autopilot)."""
    model, autopilot = EXTRA_MODELS.get(job["model"], (job["model"], "px4"))
    return [exe, "demo", "--scheme", job["scheme"], "--no-compare", "--model", model,
            "--autopilot", autopilot,
            "--out", str(out)] + list(job.get("demo_args", [])) + [
                f"--stub-arg={a}" for a in job["stub_args"]]


def run_dir(out: Path, job: dict[str, Any]) -> Path:
    return out / job["model"] / job["cell"] / f"s{job['seed']}"


def fly(job: dict[str, Any], exe: str, out: Path, env: dict[str, str],
        keep_logs: bool) -> dict[str, Any]:
    d = run_dir(out, job)
    demo_out = d / job["scheme"]
    shutil.rmtree(demo_out, ignore_errors=True)
    demo_out.mkdir(parents=True, exist_ok=True)
    cmd = demo_cmd(exe, job, demo_out)
    res: dict[str, Any] = {k: job[k] for k in ("model", "cell", "scheme", "seed", "stub_args")}
    t0 = time.time()
    try:
        r = subprocess.run(cmd, cwd=ROOT, env=env, text=True, capture_output=True,
                           timeout=RUN_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        res.update(error="fxtrack demo timed out", wall_s=round(time.time() - t0, 1))
        return res
    except OSError as e:
        res.update(error=f"fxtrack demo: {e}", wall_s=0.0)
        return res
    res["wall_s"] = round(time.time() - t0, 1)
    res["rc"] = r.returncode
    (d / f"{job['scheme']}.stdout").write_text(r.stdout + "\n--- stderr\n" + r.stderr)
    res["rms_demo"] = parse_demo_rms(r.stdout)
    res["tracking_start_s"] = parse_tracking_start(r.stdout)
    m = re.search(r"final: (\S+)", r.stdout)
    res["final"] = m.group(1) if m else None
    flight = find_flight_log(r.stdout, demo_out)
    if flight is not None:
        try:
            res.update(score_flight(flight))
        except (OSError, csv.Error) as e:
            res["error"] = f"flight.csv unreadable: {e}"
    res["offboard_misses"] = (offboard_misses(flight.parent / "events.jsonl")
                              if flight is not None else None)
    res["crosscheck_ok"] = crosscheck_ok(res.get("rms"), res["rms_demo"])
    if r.returncode != 0:
        res["error"] = f"fxtrack demo exited {r.returncode} (final {res['final']})"
    elif not res.get("error") and (res.get("rms") is None or res.get("energy") is None
                                   or res.get("smooth") is None):
        res["error"] = "no scorable tracking window in flight.csv"
    if not keep_logs and not res.get("error"):
        shutil.rmtree(demo_out, ignore_errors=True)
    return res


def run_matrix(jobs: list[dict[str, Any]], exe: str, out: Path, python: Path | None,
               n_jobs: int = 1, keep_logs: bool = False,
               on_result: Any = None) -> list[dict[str, Any]]:
    """Fly ``jobs`` (``plan_runs``), ``n_jobs`` at once; results in the jobs' order."""
    env = dict(os.environ)
    if python is not None:
        env["FXTRACK_PYTHON"] = str(python)
    results: list[dict[str, Any] | None] = [None] * len(jobs)
    lock = threading.Lock()
    done = [0]

    def one(i: int) -> None:
        r = fly(jobs[i], exe, out, env, keep_logs)
        results[i] = r
        with lock:
            done[0] += 1
            rms = common.fmt_num(r.get("rms"))
            note = f" ERROR {r['error']}" if r.get("error") else ""
            if r.get("crosscheck_ok") is False:
                note += f" (demo RMS {r.get('rms_demo')} differs)"
            if (r.get("tracking_start_s") or 0.0) > SLOW_START_S:
                note += f" (slow start: tracking at {r['tracking_start_s']} s)"
            if r.get("offboard_misses"):
                note += f" ({r['offboard_misses']} lockstep misses)"
            common.log(f"[{done[0]}/{len(jobs)}] {r['model']} {r['cell']} s{r['seed']} "
                   f"{r['scheme']}: rms {rms} m, {r.get('wall_s')} s{note}")
            if on_result is not None:
                on_result([x for x in results if x is not None])

    with ThreadPoolExecutor(max_workers=max(1, n_jobs)) as pool:
        list(pool.map(one, range(len(jobs))))
    return [r for r in results if r is not None]


def build() -> None:
    r = common.run(["cargo", "build", "--release"], timeout=3600)
    if r.returncode != 0:
        raise RuntimeError("cargo build --release failed:\n" + r.stderr[-3000:])


def bench(models: list[str], cells: list[str], schemes: list[str], seeds: int, jobs: int,
          out: Path, python: Path | None, quick: bool, keep_logs: bool = False,
          jpath: Path | None = None, demo_args: list[str] | None = None) -> dict[str, Any]:
    """Fly the matrix and return its result document (written to ``jpath`` as it goes)."""
    doc: dict[str, Any] = {
        "bench": "fxtrack bench_robust", "version": 1, "machine": common.machine_info(quick),
        "plan": {"models": models, "cells": cells, "schemes": schemes, "seeds": seeds,
                 "jobs": jobs, "quick": quick, "window_s": list(WINDOW),
                 "demo_args": list(demo_args or [])},
        "cells": {c.name: {"desc": c.desc, "args": c.args, "noisy": c.noisy}
                  for c in CELLS if c.name in cells}}
    plan = plan_runs(models, cells, schemes, seeds, demo_args)
    common.log(f"bench_robust: {len(plan)} flights, {jobs} at a time")
    t0 = time.time()

    def partial(done: list[dict[str, Any]]) -> None:
        if jpath is not None:
            jpath.write_text(json.dumps({**doc, "runs": done}, indent=1) + "\n")

    doc["runs"] = run_matrix(plan, common.fxtrack_exe(), out, python, jobs, keep_logs, partial)
    doc["machine"]["load_end"] = common.loadavg()
    doc["elapsed_s"] = round(time.time() - t0, 1)
    doc["summary"] = aggregate(doc["runs"])
    doc["targets"] = evaluate_targets(doc["summary"])
    doc["tables"] = {"all": render(doc)}
    if jpath is not None:
        jpath.write_text(json.dumps(doc, indent=1) + "\n")
    return doc


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true",
                   help=f"point mass, cells {','.join(QUICK_CELLS)}, schemes "
                        f"{','.join(QUICK_SCHEMES)}")
    p.add_argument("--models", default=None,
                   help=f"comma list of {','.join(ALL_MODELS)} (default {','.join(MODELS)})")
    p.add_argument("--schemes", default=None, help=f"comma list of {','.join(SCHEMES)}")
    p.add_argument("--cells", default=None,
                   help=f"comma list of {','.join(c.name for c in CELLS)}")
    p.add_argument("--seeds", type=int, default=1, help="seeds per cell (1..K; default 1)")
    p.add_argument("--jobs", type=int, default=1, help="demo flights at once (default 1)")
    p.add_argument("--out", type=Path, default=ROOT / "target" / "bench" / "robust",
                   help="flight directory (default target/bench/robust)")
    p.add_argument("--json", type=Path, default=None, help="result document")
    p.add_argument("--no-build", action="store_true", help="skip cargo build --release")
    p.add_argument("--keep-logs", action="store_true", help="keep every flight's logs")
    p.add_argument("--config", type=Path, default=None,
                   help="configuration file for every demo (fxtrack demo --config), e.g. "
                        "the output of fxtrack tune")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="parameter override for every demo (fxtrack demo --set); repeatable")
    p.add_argument("--render", type=Path, nargs="+", default=None, metavar="JSON",
                   help="only print the tables of earlier result documents (several: merged, "
                        "a later run of the same flight replacing an earlier one)")
    ns = p.parse_args(argv)
    if ns.render is not None:
        try:
            doc = merge_docs([json.loads(f.read_text()) for f in ns.render])
        except (OSError, ValueError, KeyError, TypeError) as e:
            p.error(f"--render: {e}")
        print(render(doc))
        return 0
    try:
        models = parse_list(ns.models, ALL_MODELS, "models") if ns.models else (
            ["pointmass"] if ns.quick else list(MODELS))
        schemes = parse_list(ns.schemes, SCHEMES, "schemes") if ns.schemes else (
            list(QUICK_SCHEMES) if ns.quick else list(SCHEMES))
        cells = parse_list(ns.cells, [c.name for c in CELLS], "cells") if ns.cells else (
            list(QUICK_CELLS) if ns.quick else [c.name for c in CELLS])
    except ValueError as e:
        p.error(str(e))
    demo_args: list[str] = []
    if ns.config is not None:
        if not ns.config.is_file():
            p.error(f"--config {ns.config}: no such file")
        demo_args += ["--config", str(ns.config.resolve())]
    for kv in ns.set:
        if "=" not in kv:
            p.error(f"--set {kv!r}: expected KEY=VALUE")
        demo_args += ["--set", kv]
    if not 1 <= ns.seeds <= 100:
        p.error("--seeds must be in 1..100")
    if not 1 <= ns.jobs <= 64:
        p.error("--jobs must be in 1..64")
    if not plan_runs(models, cells, schemes, 1):
        p.error("no flight: none of the cells applies to the models chosen")
    out: Path = ns.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    jpath = ns.json or ROOT / "target" / "bench" / (
        "bench_robust-quick.json" if ns.quick else "bench_robust.json")
    jpath.parent.mkdir(parents=True, exist_ok=True)
    try:
        if not ns.no_build:
            build()
        python = common.ensure_venv()
    except (RuntimeError, subprocess.SubprocessError, OSError) as e:
        print(f"bench_robust: setup failed: {e}", file=sys.stderr)
        return 1
    if not Path(common.fxtrack_exe()).exists():
        print(f"bench_robust: {common.fxtrack_exe()} missing (build it or drop --no-build)",
              file=sys.stderr)
        return 1
    doc = bench(models, cells, schemes, ns.seeds, ns.jobs, out, python, ns.quick,
                ns.keep_logs, jpath, demo_args)
    print(doc["tables"]["all"])
    print(f"\n(results: {jpath}; {doc['elapsed_s']:.0f} s)")
    return 1 if any(r.get("error") for r in doc["runs"]) else 0


if __name__ == "__main__":
    sys.exit(main())
