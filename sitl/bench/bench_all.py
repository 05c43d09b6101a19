"""Every fxtrack benchmark in one command, printed as one markdown table.

    python3 sitl/bench/bench_all.py [--quick] [--json FILE] [--out DIR] [--no-build]
        [--skip criterion,instructions,latency,offline,sweep,sitl,robust]
        [--latency-duration S]

Run it from anywhere with the system ``python3`` (standard library only). It sets itself
up: ``cargo build --release`` and ``cargo bench --no-run`` for the two bench targets, then
the project's Python environment ``target/sitl-venv`` by the recipe of
``src/sitl.rs::ensure_python`` (``python3 -m venv`` + ``pip install -r
sitl/requirements-bench.txt``, stamped so that fxtrack reuses it) unless it is already
there. Then, in order:

- ``criterion``: ``cargo bench --bench control -- --noplot``: one control step per scheme
  and basis, the learning update (learner step; the critic's weight law alone), and the
  20 s paper scenario at dt = 1 ms (criterion medians; x real time = 20 s / median).
- ``instructions``: the same cases under ``valgrind --tool=callgrind``
  (``tests/benches/instructions.rs``), per step as ``(Ir(n2) - Ir(n1)) / (n2 - n1)``:
  exact where wall time on a shared machine is not.
- ``latency``: ``sitl/bench/bench_latency.py`` (the bench plays a PX4 vehicle over UDP loopback)
  against ``fxtrack fly``, the numpy baseline ``sitl/bench/baseline_controller.py`` and the
  do-nothing ``sitl/tools/echo_controller.py`` (this machine's floor): p50/p99/max at 50,
  250 and 1000 Hz, with and without 10,000 background messages/s, 60 s windows, growth
  between the first and the last 10 s, CPU per step; fxtrack / baseline ratios.
- ``offline``: ``fxtrack sim --compare`` on the paper trajectory with the paper disturbance,
  flight preset (NED) and paper preset: RMS position error (whole run and 6-20 s), control
  energy and cost J per scheme.
- ``sweep``: ``fxtrack sweep`` of 1,000 seeds of 20 s flights of the flight default with
  estimate noise on every core (50 with ``--quick``): wall and CPU time. Its target and those
  of the step and ``sim`` figures from the fast-offline-evaluation issue are the table's
  ``fast offline`` rows.
- ``sitl``: ``fxtrack demo --scheme S --no-compare`` per scheme against the stub (point
  mass and rigid body): RMS over 6-20 s of tracking, energy, J.
- ``robust``: ``sitl/bench/bench_robust.py``'s robustness matrix (every scheme over estimate
  noise, colored noise, estimate delay, link latency, slower actuation, mass mismatch, wind
  and gusts, both models; scored on the stub's truth). Its targets (kf-adp) are rows of the
  table; its matrix is printed after the table and kept in the JSON (``robust.table``).

``--quick`` is a smoke run of a few minutes: fewer cases, short criterion and latency
windows (250 Hz only, 3 s), SITL point mass only for afxdo-adp and pid, the robustness matrix
on its own ``--quick`` plan (point mass, 4 cells, kf-adp/afxdo-adp/pid). Its figures are
not for quoting. Results go to ``--out`` (default ``target/bench``) and ``--json``
(default ``<out>/bench_all.json``, ``bench_all-quick.json`` with ``--quick``). Exit code 0
when every section ran (a missed target is a result, not a failure), 1 when a section
failed, 2 on bad arguments.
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
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

SITL = Path(__file__).resolve().parents[1]
if str(SITL) not in sys.path:
    sys.path.insert(0, str(SITL))

# The helpers bench_robust.py shares, re-exported under their old names.
from bench.common import (ROOT, ensure_venv, fxtrack_exe, fmt_num, loadavg, log,  # noqa: E402,F401
                          machine_info, ratio, requirements_stamp, run)
SCHEMES = ["kf-adp", "afxdo-adp", "fido-adp", "eso-adp", "adpfrl", "adpvlr", "adp2", "afxdo-nolearn",
           "pid"]
SECTIONS = ["criterion", "instructions", "latency", "offline", "sweep", "sitl", "robust"]
STEP_CASES = ["kf-adp/quadratic-axis", "afxdo-adp/quadratic-axis", "afxdo-adp/quadratic", "afxdo-adp/gaussian",
              "fido-adp/quadratic", "fido-adp/gaussian", "eso-adp/quadratic", "eso-adp/gaussian",
              "adpfrl/quadratic", "adpfrl/gaussian", "adp2/quadratic", "adp2/gaussian",
              "afxdo-nolearn", "pid"]
SIM_CASES = ["paper/afxdo-adp", "paper/pid", "flight/kf-adp", "flight/afxdo-adp", "flight/pid"]
SIM_SECONDS = 20.0
RMS_WINDOW = (6.0, 20.0)

# Targets of the benchmark issue.
STEP_TARGET_NS = 1000.0
SIM_TARGET_X = 10_000.0
P99_TARGET_US = 200.0
STALE_MS = 200.0  # fxtrack's FXT_FS_STALE_T
RMS_RATIO_TARGET = 0.5
ENERGY_RATIO_TARGET = 1.1

# Targets of the fast-offline-evaluation issue (15): criterion medians of three control
# steps, x real time of two `sim` presets, and the wall time of a 1,000-run sweep.
FAST_STEP_TARGETS_NS = {"kf-adp/quadratic-axis": ("flight default", 500.0),
                        "afxdo-nolearn": ("afxdo-nolearn", 300.0),
                        "afxdo-adp/gaussian": ("paper preset, Gaussian critic", 1000.0)}
FAST_SIM_TARGETS_X = {"flight/kf-adp": 2000.0, "paper/afxdo-adp": 1000.0}
SWEEP_TARGET_S = 20.0
SWEEP_SCENARIO = "pos-noise=0.02,vel-noise=0.05"


@dataclass
class Plan:
    """What one invocation measures (``--quick`` shrinks every part)."""

    quick: bool
    criterion_filters: list[str]
    criterion_args: list[str]
    step_cases: list[str]
    learn_cases: list[str]
    sim_cases: list[str]
    step_n: tuple[int, int]
    sim_ms: tuple[int, int]
    controllers: list[str]
    rates: list[int]
    backgrounds: list[int]
    latency_duration: float
    echo_duration: float
    presets: list[str]
    sitl_models: list[str]
    sitl_schemes: list[str]
    sweep_runs: int = 1000
    skip: set[str] = field(default_factory=set)
    latency_nice: int | None = None


def make_plan(quick: bool, skip: set[str], latency_duration: float | None = None) -> Plan:
    if quick:
        dur = latency_duration or 3.0
        return Plan(
            quick=True,
            criterion_filters=["^(control_step/(afxdo-adp/quadratic|afxdo-adp/gaussian|pid)"
                               "|learning_update/quadratic|critic_law/quadratic21"
                               "|sim_20s_dt1ms/flight/afxdo-adp)$"],
            criterion_args=["--warm-up-time", "0.2", "--measurement-time", "0.5",
                            "--sample-size", "10"],
            step_cases=["afxdo-adp/quadratic", "afxdo-adp/gaussian", "pid"],
            learn_cases=["learn/quadratic", "law/quadratic"],
            sim_cases=["flight/afxdo-adp"], step_n=(200, 1200), sim_ms=(200, 1200),
            controllers=["fxtrack", "baseline"], rates=[250], backgrounds=[0, 10000],
            latency_duration=dur, echo_duration=dur, presets=["flight", "paper"],
            sitl_models=["pointmass"], sitl_schemes=["afxdo-adp", "pid"], sweep_runs=50,
            skip=skip)
    dur = latency_duration or 60.0
    return Plan(
        quick=False,
        criterion_filters=["^control_step/", "^learning_update/", "^critic_law/",
                           "^sim_20s_dt1ms/"],
        criterion_args=[], step_cases=list(STEP_CASES),
        learn_cases=["learn/quadratic", "learn/gaussian", "law/quadratic", "law/gaussian"],
        sim_cases=list(SIM_CASES), step_n=(1000, 5000), sim_ms=(1000, 3000),
        controllers=["fxtrack", "baseline", "echo"], rates=[50, 250, 1000],
        backgrounds=[0, 10000], latency_duration=dur, echo_duration=min(dur, 20.0),
        presets=["flight", "paper"], sitl_models=["pointmass", "rigidbody"],
        sitl_schemes=list(SCHEMES), skip=skip)


# --------------------------------------------------------------------------------------
# Small helpers (pure; tested on canned data)


def fmt_ns(ns: float | None) -> str:
    if ns is None:
        return "-"
    return f"{fmt_num(ns / 1000.0)} us" if ns >= 1000 else f"{fmt_num(ns)} ns"


def fmt_load(load: Any) -> str:
    """1-min load average of ``[1, 5, 15 min]``, or of a ``(start, end)`` pair of those
    (a list pair after a JSON round trip) as ``a -> b`` when it changed."""
    if not load:
        return "-"
    if isinstance(load[0], (list, tuple)) or load[0] is None:
        a, b = (list(load) + [None])[:2]
        if not a or not b:
            return fmt_load(a or b)
        a1, b1 = a[0], b[0]
        return f"{a1:.1f}" if abs(a1 - b1) < 0.05 else f"{a1:.1f} -> {b1:.1f}"
    return f"{load[0]:.1f}"


def parse_collected(stderr: str) -> int | None:
    """The instruction count of a callgrind run (``==PID== Collected : N``)."""
    m = re.search(r"Collected\s*:\s*([0-9]+)", stderr)
    return int(m.group(1)) if m else None


def per_step(ir1: int | None, ir2: int | None, n1: int, n2: int) -> float | None:
    if ir1 is None or ir2 is None or n2 <= n1:
        return None
    return (ir2 - ir1) / (n2 - n1)


_DEMO_PATTERNS = {
    "rms_pos": r"tracking: RMS position ([-0-9.e+]+) m",
    "rms_vel": r"RMS velocity ([-0-9.e+]+) m/s",
    "j": r"cost J = ([-0-9.e+]+)",
    "j_e": r"\(J_e ([-0-9.e+]+)",
    "j_v": r"J_v ([-0-9.e+]+)\)",
    "energy": r"energy ([-0-9.e+]+)",
    "latency_p50_us": r"latency estimate -> setpoint: p50 ([-0-9.e+]+) us",
    "latency_p99_us": r"p99 ([-0-9.e+]+) us",
}


def parse_demo(stdout: str) -> dict[str, Any]:
    """The figures ``fxtrack demo`` prints for its flight (RMS over 6-20 s of tracking)."""
    out: dict[str, Any] = {}
    for key, pat in _DEMO_PATTERNS.items():
        m = re.search(pat, stdout)
        out[key] = float(m.group(1)) if m else None
    m = re.search(r"final: (\S+)", stdout)
    out["final"] = m.group(1) if m else None
    return out


def windowed_rms(csv_path: Path, window: tuple[float, float]) -> float | None:
    """RMS of ``|e_p|`` over ``window`` (s) of a flight-log CSV (columns t, ep_x..ep_z)."""
    total, n = 0.0, 0
    with open(csv_path, newline="") as f:
        for row in csv.DictReader(f):
            try:
                t = float(row["t"])
                if not window[0] <= t <= window[1]:
                    continue
                e2 = sum(float(row[k]) ** 2 for k in ("ep_x", "ep_y", "ep_z"))
            except (KeyError, ValueError):
                continue
            total += e2
            n += 1
    return math.sqrt(total / n) if n else None


def criterion_results(root: Path, since: float) -> dict[str, dict[str, Any]]:
    """Criterion estimates written since ``since`` (epoch s), by full id, medians in ns."""
    out: dict[str, dict[str, Any]] = {}
    if not root.is_dir():
        return out
    for bench in root.rglob("new/benchmark.json"):
        est = bench.parent / "estimates.json"
        if not est.exists() or est.stat().st_mtime < since:
            continue
        try:
            meta = json.loads(bench.read_text())
            e = json.loads(est.read_text())
        except (OSError, ValueError):
            continue
        med = e.get("median", {})
        ci = med.get("confidence_interval", {})
        out[meta["full_id"]] = {
            "median_ns": med.get("point_estimate"),
            "low_ns": ci.get("lower_bound"), "high_ns": ci.get("upper_bound"),
            "mean_ns": e.get("mean", {}).get("point_estimate"),
            "throughput": meta.get("throughput")}
    return out


def growth_ok(run: dict[str, Any]) -> bool | None:
    """No growth: the last 10 s p50 is within max(10 us, 20 %) of the first 10 s p50."""
    f = (run.get("first_10s_us") or {}).get("p50")
    la = (run.get("last_10s_us") or {}).get("p50")
    if f is None or la is None:
        return None
    return la - f <= max(10.0, 0.2 * f)


def cpu_per_step(run: dict[str, Any]) -> float | None:
    cpu = run.get("cpu") or {}
    v = cpu.get("sched_per_step_us")
    return v if v is not None else cpu.get("per_step_us")


# --------------------------------------------------------------------------------------
# The table


def machine_rows(m: dict[str, Any]) -> list[list[str]]:
    mem = m.get("mem_gib")
    return [
        ["machine", "date (UTC)", m.get("date", "-"), "", "", fmt_load(m.get("load_start"))],
        ["machine", "CPU", f"{m.get('nproc', '-')} x {m.get('cpu_model', '-')}"
         f"{', ' + fmt_num(mem) + ' GiB' if mem else ''}", "", "", ""],
        ["machine", "software", f"{m.get('kernel', '-')}; {m.get('rustc', '-')}; "
         f"fxtrack {m.get('commit', '-')}", "", "", ""],
        ["machine", "load average (1/5/15 min)",
         f"start {' / '.join(f'{x:.2f}' for x in m.get('load_start') or [])}; "
         f"end {' / '.join(f'{x:.2f}' for x in m.get('load_end') or [])}", "", "", ""],
        ["machine", "mode", ("quick (smoke run, not for quoting)" if m.get("quick")
                             else "full") + (f"; latency runs under nice -n {m['nice']}"
                                             if m.get("nice") is not None else ""),
         "", "", ""],
    ]


def _instr(res: dict[str, Any], case: str) -> float | None:
    return ((res.get("instructions") or {}).get("cases") or {}).get(case, {}).get("per_step")


def _crit(res: dict[str, Any], full_id: str) -> dict[str, Any] | None:
    return ((res.get("criterion") or {}).get("results") or {}).get(full_id)


def _skipped(res: dict[str, Any], section: str) -> str | None:
    s = res.get(section)
    if s is None:
        return "not run"
    if s.get("skipped"):
        return f"skipped: {s['skipped']}"
    if s.get("error"):
        return f"failed: {s['error']}"
    return None


def compute_rows(res: dict[str, Any]) -> list[list[str]]:
    """Rows ``[area, case, result, target, verdict, load]`` of the one table."""
    rows = machine_rows(res.get("machine") or {})
    crit_load = (res.get("criterion") or {}).get("load")
    ins_load = (res.get("instructions") or {}).get("load")

    # Control step and learning update: criterion median (wall) + callgrind (exact).
    step_cases = (res.get("plan") or {}).get("step_cases", STEP_CASES)
    miss_c, miss_i = _skipped(res, "criterion"), _skipped(res, "instructions")
    if miss_c and miss_i:
        rows.append(["control step", "all", f"criterion {miss_c}; instructions {miss_i}",
                     "", "", ""])
    else:
        for case in step_cases:
            c = _crit(res, f"control_step/{case}")
            ins = _instr(res, f"step/{case}")
            med = c["median_ns"] if c else None
            ci = f" [{fmt_ns(c['low_ns'])} .. {fmt_ns(c['high_ns'])}]" if c else ""
            result = f"{fmt_ns(med)} median (criterion){ci}; {fmt_num(ins)} instructions"
            verdict = "-" if med is None else (
                "met" if med <= STEP_TARGET_NS else f"missed ({med / STEP_TARGET_NS:.1f}x)")
            rows.append(["control step", case, result, "<= 1 us", verdict,
                         fmt_load(crit_load)])
        for label, crit_id, ins_id in [
                ("learner step, quadratic (21)", "learning_update/quadratic", "learn/quadratic"),
                ("learner step, gaussian (15)", "learning_update/gaussian", "learn/gaussian"),
                ("critic law alone, P = 21", "critic_law/quadratic21", "law/quadratic"),
                ("critic law alone, P = 15", "critic_law/gaussian15", "law/gaussian")]:
            c, ins = _crit(res, crit_id), _instr(res, ins_id)
            if c is None and ins is None:
                continue
            rows.append(["learning update", label,
                         f"{fmt_ns(c['median_ns'] if c else None)} median; "
                         f"{fmt_num(ins)} instructions", "", "-", fmt_load(crit_load)])

    # Simulation throughput.
    sim_cases = (res.get("plan") or {}).get("sim_cases", SIM_CASES)
    for case in sim_cases:
        c = _crit(res, f"sim_20s_dt1ms/{case}")
        ins = _instr(res, f"sim/{case}")
        if c is None and ins is None:
            continue
        med = c["median_ns"] if c else None
        x = SIM_SECONDS / (med / 1e9) if med else None
        total = ins * (SIM_SECONDS * 1000 + 1) if ins else None
        ms = med / 1e6 if med else None
        mega = total / 1e6 if total else None
        result = (f"{fmt_num(x)}x real time ({fmt_num(ms)} ms per 20 s run); "
                  f"{fmt_num(ins)} instructions per 1 ms step, {fmt_num(mega)} M per run")
        verdict = "-" if x is None else ("met" if x >= SIM_TARGET_X
                                         else f"missed ({SIM_TARGET_X / x:.0f}x short)")
        rows.append(["sim throughput", f"{case} 20 s, dt 1 ms", result, ">= 10,000x",
                     verdict, fmt_load(crit_load)])
    rows.extend(fast_offline_rows(res))
    if miss_c and not miss_i:
        rows.append(["criterion", "all", miss_c, "", "", ""])
    if miss_i and not miss_c:
        rows.append(["instructions", "callgrind", miss_i, "", "", ""])
    if ins_load is not None and not miss_i:
        rows.append(["instructions", "callgrind", "per step = (Ir(n2) - Ir(n1)) / (n2 - n1), "
                     f"n = {res['instructions'].get('n')}, sim ms = "
                     f"{res['instructions'].get('sim_ms')}", "", "", fmt_load(ins_load)])

    # Latency.
    lat = res.get("latency")
    miss = _skipped(res, "latency")
    if miss:
        rows.append(["latency", "all", miss, "", "", ""])
    else:
        by: dict[tuple[str, int, int], dict[str, Any]] = {}
        for ctl, block in (lat.get("controllers") or {}).items():
            if block.get("error") and not block.get("runs"):
                rows.append(["latency", ctl, f"failed: {block['error']}", "", "", ""])
            for r in block.get("runs", []):
                by[(ctl, r["rate_hz"], r["background_hz"])] = r
        for (ctl, rate, bg), r in sorted(by.items(), key=lambda kv: (
                ["fxtrack", "baseline", "echo"].index(kv[0][0])
                if kv[0][0] in ("fxtrack", "baseline", "echo") else 9, kv[0][1], kv[0][2])):
            rows.append(latency_row(ctl, rate, bg, r))
        for (ctl, rate, bg), r in sorted(by.items(), key=lambda kv: (kv[0][1], kv[0][2])):
            if ctl != "fxtrack" or ("baseline", rate, bg) not in by:
                continue
            b = by[("baseline", rate, bg)]
            la, lb = r.get("latency_us") or {}, b.get("latency_us") or {}
            parts = [f"{k} {fmt_num(ratio(la.get(k), lb.get(k)), 2)}x"
                     for k in ("p50", "p99", "max")]
            parts.append(f"CPU/step {fmt_num(ratio(cpu_per_step(r), cpu_per_step(b)), 2)}x")
            rows.append(["fxtrack / baseline", f"{rate} Hz, bg {bg}/s", ", ".join(parts), "",
                         "-", fmt_load((r.get("loadavg_start"), b.get("loadavg_end")))])

    # Tracking.
    for section, label in (("offline", "tracking offline"), ("sitl", "tracking SITL")):
        miss = _skipped(res, section)
        if miss:
            rows.append([label, "all", miss, "", "", ""])
            continue
        for ctx, block in (res[section].get("contexts") or {}).items():
            rows.extend(tracking_rows(label, ctx, block))

    # Robustness matrix: its targets (the matrix itself is printed after the table).
    miss = _skipped(res, "robust")
    rb = res.get("robust") or {}
    runs = rb.get("runs") or []
    if miss and not runs:
        rows.append(["robustness", "all", miss, "", "", ""])
    elif rb:
        failed = sum(1 for r in runs if r.get("error"))
        rows.append(["robustness", "matrix", f"{len(runs)} flights, {failed} failed, "
                     f"{fmt_num(rb.get('elapsed_s'))} s (matrix below the table)", "", "-",
                     fmt_load(((rb.get("machine") or {}).get("load_start"),
                               (rb.get("machine") or {}).get("load_end")))])
        for t in rb.get("targets") or []:
            target, _, bound = t["target"].partition(": ")
            rows.append(["robustness", target, t["measured"], bound, t["verdict"], ""])
    return rows


def fast_offline_rows(res: dict[str, Any]) -> list[list[str]]:
    """The fast-offline-evaluation issue's targets, one row each: the figures are those of
    the control-step and sim rows above (criterion medians) and of the ``sweep`` section."""
    rows = []
    crit_load = fmt_load((res.get("criterion") or {}).get("load"))
    for case, (label, target) in FAST_STEP_TARGETS_NS.items():
        c = _crit(res, f"control_step/{case}")
        if c is None:
            continue
        med = c["median_ns"]
        verdict = "met" if med <= target else f"missed ({med / target:.2f}x)"
        rows.append(["fast offline", f"step {case} ({label})",
                     f"{fmt_ns(med)} median; {fmt_num(_instr(res, f'step/{case}'))} instructions",
                     f"<= {fmt_ns(target)}", verdict, crit_load])
    for case, target in FAST_SIM_TARGETS_X.items():
        c = _crit(res, f"sim_20s_dt1ms/{case}")
        if c is None:
            continue
        x = SIM_SECONDS / (c["median_ns"] / 1e9)
        verdict = "met" if x >= target else f"missed ({target / x:.2f}x short)"
        rows.append(["fast offline", f"sim {case}", f"{fmt_num(x)}x real time",
                     f">= {fmt_num(target)}x", verdict, crit_load])
    sw = res.get("sweep") or {}
    miss = _skipped(res, "sweep")
    if miss and not sw.get("wall_s"):
        rows.append(["fast offline", "sweep", miss, "", "", ""])
    elif sw.get("wall_s") is not None:
        runs, wall = sw.get("runs"), sw["wall_s"]
        result = (f"{runs:,} runs of {sw.get('seconds', SIM_SECONDS):g} s: "
                  f"{fmt_num(wall)} s wall, {fmt_num(sw.get('cpu_s'))} s CPU on "
                  f"{sw.get('threads', '-')} threads")
        if runs == 1000:
            verdict = "met" if wall <= SWEEP_TARGET_S else \
                f"missed ({wall / SWEEP_TARGET_S:.1f}x)"
        else:
            verdict = f"- ({runs:,} runs, not the target's 1,000)"
        rows.append(["fast offline", f"sweep {sw.get('scenario', '')}", result,
                     f"1,000 runs <= {SWEEP_TARGET_S:.0f} s", verdict,
                     fmt_load((sw.get("load_start"), sw.get("load_end")))])
    return rows


def latency_row(ctl: str, rate: int, bg: int, r: dict[str, Any]) -> list[str]:
    lat = r.get("latency_us") or {}
    f, la = r.get("first_10s_us") or {}, r.get("last_10s_us") or {}
    cpu = cpu_per_step(r)
    result = (f"p50 {fmt_num(lat.get('p50'))} / p99 {fmt_num(lat.get('p99'))} / "
              f"max {fmt_num(lat.get('max'))} us; first/last 10 s p50 {fmt_num(f.get('p50'))}"
              f"/{fmt_num(la.get('p50'))}, p99 {fmt_num(f.get('p99'))}/{fmt_num(la.get('p99'))}"
              f"; CPU {fmt_num(cpu)} us/step; lost {r.get('lost', '-')}/{r.get('estimates', '-')}")
    if r.get("rss_kb_start") and r.get("rss_kb_end"):
        result += f"; RSS {r['rss_kb_start'] / 1024:.1f} -> {r['rss_kb_end'] / 1024:.1f} MiB"
    if not r.get("ok"):
        result += f"; FAILED: {r.get('error')}"
        gap = r.get("max_send_gap_ms")
        if gap is not None and gap >= STALE_MS:
            result += (f" (the bench itself went silent for {fmt_num(gap)} ms, past the "
                       f"{STALE_MS:.0f} ms stale timeout: a correct failsafe)")
    target, verdict = "", "-"
    if ctl == "fxtrack":
        target = "p99 <= 200 us, no growth"
        p99 = lat.get("p99")
        g = growth_ok(r)
        if not r.get("ok") or p99 is None:
            verdict = "failed"
        else:
            v = ["p99 met" if p99 <= P99_TARGET_US else f"p99 missed ({p99 / P99_TARGET_US:.1f}x)",
                 "no growth" if g else ("growth" if g is not None else "growth ?")]
            verdict = ", ".join(v)
    elif ctl == "echo":
        verdict = "floor"
    return ["latency", f"{ctl} {rate} Hz, bg {bg}/s", result, target, verdict,
            fmt_load((r.get("loadavg_start"), r.get("loadavg_end")))]


def tracking_rows(label: str, ctx: str, block: dict[str, Any]) -> list[list[str]]:
    rows = []
    schemes = block.get("schemes") or {}
    load = fmt_load((block.get("load_start"), block.get("load_end")))
    for name, m in schemes.items():
        if m.get("error"):
            rows.append([label, f"{ctx} {name}", f"failed: {m['error']}", "", "", load])
            continue
        whole = m.get("rms_pos_whole")
        rows.append([label, f"{ctx} {name}",
                     f"RMS 6-20 s {fmt_num(m.get('rms_pos'))} m"
                     f"{'' if whole is None else f' (whole run {fmt_num(whole)} m)'}, "
                     f"energy {fmt_num(m.get('energy'))}, J {fmt_num(m.get('j'))}", "", "-",
                     load])
    a, p = schemes.get("afxdo-adp"), schemes.get("pid")
    if a and p and not a.get("error") and not p.get("error"):
        rr = ratio(a.get("rms_pos"), p.get("rms_pos"))
        er = ratio(a.get("energy"), p.get("energy"))
        ok_r = rr is not None and rr <= RMS_RATIO_TARGET
        ok_e = er is not None and er <= ENERGY_RATIO_TARGET
        verdict = ("met" if ok_r and ok_e else
                   "missed (" + ", ".join(x for x, ok in (("RMS", ok_r), ("energy", ok_e))
                                         if not ok) + ")")
        rows.append([label, f"{ctx} afxdo-adp / pid",
                     f"RMS {fmt_num(rr, 2)}x, energy {fmt_num(er, 2)}x, "
                     f"J {fmt_num(ratio(a.get('j'), p.get('j')), 2)}x",
                     "RMS <= 0.5x, energy <= 1.1x", verdict, load])
    return rows


def render(res: dict[str, Any]) -> str:
    """The one markdown table of a result document."""
    head = ["area", "case", "result", "target", "verdict", "load (1 min)"]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for row in compute_rows(res):
        lines.append("| " + " | ".join(c.replace("|", "/") for c in row) + " |")
    return "\n".join(lines)


# --------------------------------------------------------------------------------------
# Running the benches


def build(release: bool = True) -> dict[str, str]:
    """``cargo build --release`` (unless ``release`` is false) and the bench executables
    (``cargo bench --no-run``, which only reports them when they are fresh): name -> path."""
    if release:
        r = run(["cargo", "build", "--release"], timeout=3600)
        if r.returncode != 0:
            raise RuntimeError("cargo build --release failed:\n" + r.stderr[-3000:])
    r = run(["cargo", "bench", "--bench", "control", "--bench", "instructions", "--no-run",
             "--message-format=json-render-diagnostics"], timeout=3600)
    if r.returncode != 0:
        raise RuntimeError("cargo bench --no-run failed:\n" + r.stderr[-3000:])
    exes: dict[str, str] = {}
    for line in r.stdout.splitlines():
        try:
            msg = json.loads(line)
        except ValueError:
            continue
        if msg.get("reason") == "compiler-artifact" and msg.get("executable") and \
                "bench" in msg.get("target", {}).get("kind", []):
            exes[msg["target"]["name"]] = msg["executable"]
    return exes


def run_criterion(plan: Plan, out: Path) -> dict[str, Any]:
    home = out / "criterion"
    env = dict(os.environ, CRITERION_HOME=str(home))
    since = time.time() - 1
    load0 = loadavg()
    logs = []
    for flt in plan.criterion_filters:
        r = run(["cargo", "bench", "--bench", "control", "--", "--noplot",
                 *plan.criterion_args, flt], timeout=3600, env=env)
        logs.append(r.stdout[-2000:])
        if r.returncode != 0:
            return {"error": f"cargo bench failed ({flt}): {r.stderr[-500:]}",
                    "load": (load0, loadavg())}
    return {"results": criterion_results(home, since), "load": (load0, loadavg()),
            "home": str(home), "args": plan.criterion_args}


def callgrind(exe: str, case: str, n: int) -> int | None:
    r = run(["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null", exe, case,
             str(n)], timeout=1800)
    return parse_collected(r.stderr) if r.returncode == 0 else None


def run_instructions(plan: Plan, exe: str | None) -> dict[str, Any]:
    if shutil.which("valgrind") is None:
        return {"skipped": "valgrind is not installed"}
    if exe is None:
        return {"error": "no instructions bench executable"}
    load0 = loadavg()
    cases: dict[str, Any] = {}
    jobs = [(f"step/{c}", plan.step_n) for c in plan.step_cases]
    jobs += [(c, plan.step_n) for c in plan.learn_cases]
    jobs += [(f"sim/{c}", plan.sim_ms) for c in plan.sim_cases]
    for case, (n1, n2) in jobs:
        ir1, ir2 = callgrind(exe, case, n1), callgrind(exe, case, n2)
        cases[case] = {"n1": n1, "n2": n2, "ir1": ir1, "ir2": ir2,
                       "per_step": per_step(ir1, ir2, n1, n2)}
    return {"cases": cases, "n": list(plan.step_n), "sim_ms": list(plan.sim_ms),
            "load": (load0, loadavg())}


def controller_cmd(name: str, python: Path, out: Path) -> str:
    if name == "fxtrack":
        logs = out / "latency" / "fxtrack-logs"
        logs.mkdir(parents=True, exist_ok=True)
        return (f"{shlex.quote(str(ROOT / 'target/release/fxtrack'))} fly --connection "
                "udpin:127.0.0.1:{port} --trajectory hover --duration {duration} "
                f"--log-dir {shlex.quote(str(logs))}")
    script = SITL / "bench" / ("baseline_controller.py" if name == "baseline"
                     else "tools/echo_controller.py")
    return (f"{shlex.quote(str(python))} {shlex.quote(str(script))} "
            "--connection udpin:127.0.0.1:{port} --duration {duration}")


def run_latency(plan: Plan, python: Path, out: Path) -> dict[str, Any]:
    blocks: dict[str, Any] = {}
    failed = []
    for name in plan.controllers:
        dur = plan.echo_duration if name == "echo" else plan.latency_duration
        jf = out / "latency" / f"{name}.json"
        jf.parent.mkdir(parents=True, exist_ok=True)
        jf.unlink(missing_ok=True)
        # Children inherit the niceness: ``nice -n -10`` lifts bench and controller alike
        # above the other work of a shared machine (opt-in; root for negative values).
        nice = ["nice", "-n", str(plan.latency_nice)] if plan.latency_nice is not None else []
        cmd = [*nice, str(python), str(SITL / "bench" / "bench_latency.py"), "--controller-cmd",
               controller_cmd(name, python, out), "--rate", ",".join(map(str, plan.rates)),
               "--background", ",".join(map(str, plan.backgrounds)), "--duration", str(dur),
               "--json", str(jf), "--log-dir", str(out / "latency" / f"{name}-logs")]
        runs = len(plan.rates) * len(plan.backgrounds)
        try:
            r = run(cmd, timeout=runs * (dur + 60) + 60)
        except subprocess.TimeoutExpired:
            blocks[name] = {"error": "bench_latency.py timed out", "runs": []}
            failed.append(name)
            continue
        doc = json.loads(jf.read_text()) if jf.exists() else {}
        blocks[name] = {"runs": doc.get("runs", []), "rc": r.returncode,
                        "command": doc.get("controller_cmd")}
        if r.returncode != 0:
            blocks[name]["error"] = (f"bench_latency.py exited {r.returncode}"
                                     f"{': ' + r.stderr.strip()[-300:] if not doc else ''}")
            failed.append(name)
    res: dict[str, Any] = {"controllers": blocks, "duration_s": plan.latency_duration,
                           "nice": plan.latency_nice}
    if failed and all(not blocks[n].get("runs") for n in failed):
        res["error"] = f"no runs from {', '.join(failed)}"
    return res


def run_offline(plan: Plan, out: Path) -> dict[str, Any]:
    contexts: dict[str, Any] = {}
    for preset in plan.presets:
        d = out / "offline" / preset
        d.mkdir(parents=True, exist_ok=True)
        jf, cf = d / "sim.json", d / "sim.csv"
        load0 = loadavg()
        r = run([fxtrack_exe(), "sim", "--compare", "--preset", preset, "--json", str(jf),
                 "--csv", str(cf)], timeout=1800)
        if r.returncode != 0:
            return {"error": f"fxtrack sim --preset {preset} exited {r.returncode}: "
                             f"{r.stderr[-300:]}"}
        doc = json.loads(jf.read_text())
        schemes = {}
        order = [n for n in SCHEMES if n in doc["schemes"]]
        for name in order + sorted(set(doc["schemes"]) - set(order)):
            m = doc["schemes"][name]
            per = d / f"sim-{name}.csv"
            schemes[name] = {"rms_pos": windowed_rms(per, RMS_WINDOW) if per.exists() else None,
                             "rms_pos_whole": m["rms_pos"], "energy": m["energy"], "j": m["J"],
                             "j_e": m["J_e"], "j_v": m["J_v"]}
            per.unlink(missing_ok=True)  # 15 MB each; the JSON keeps the metrics
        contexts[f"{preset} preset"] = {"schemes": schemes, "load_start": load0,
                                        "load_end": loadavg(), "frame": doc.get("frame")}
    return {"contexts": contexts}


def run_sweep(plan: Plan, out: Path) -> dict[str, Any]:
    """``fxtrack sweep`` of ``plan.sweep_runs`` 20 s flights of the flight default (kf-adp at
    50 Hz) with estimate noise, on every core: wall time, and CPU time from the child's
    resource usage."""
    d = out / "sweep"
    d.mkdir(parents=True, exist_ok=True)
    jsonl = d / "sweep.jsonl"
    threads = os.cpu_count() or 1
    load0 = loadavg()
    cpu0 = os.times()
    t0 = time.perf_counter()
    r = run([fxtrack_exe(), "sweep", "--seeds", f"1..{plan.sweep_runs}", "--scenario",
             SWEEP_SCENARIO, "-j", str(threads), "--out", str(jsonl)], timeout=1800)
    wall = time.perf_counter() - t0
    cpu1 = os.times()
    if r.returncode != 0:
        return {"error": f"fxtrack sweep exited {r.returncode}: {r.stderr[-300:]}"}
    lines = [json.loads(x) for x in jsonl.read_text().splitlines() if x.strip()]
    failed = sum(1 for x in lines if x.get("error"))
    if len(lines) != plan.sweep_runs or failed:
        return {"error": f"fxtrack sweep wrote {len(lines)} runs, {failed} failed "
                         f"(asked for {plan.sweep_runs})"}
    cpu = (cpu1.children_user - cpu0.children_user) + (cpu1.children_system
                                                       - cpu0.children_system)
    return {"runs": len(lines), "seconds": SIM_SECONDS, "scenario": SWEEP_SCENARIO,
            "threads": threads, "wall_s": round(wall, 3), "cpu_s": round(cpu, 3),
            "load_start": load0, "load_end": loadavg()}


def run_robust(plan: Plan, python: Path, out: Path) -> dict[str, Any]:
    """``bench_robust.py``'s matrix in process (its full plan, or its ``--quick`` one)."""
    from bench import bench_robust as br  # imports bench.common, never this module

    if plan.quick:
        models, cells, schemes = ["pointmass"], list(br.QUICK_CELLS), list(br.QUICK_SCHEMES)
    else:
        models, cells, schemes = list(br.MODELS), [c.name for c in br.CELLS], list(br.SCHEMES)
    doc = br.bench(models, cells, schemes, 1, 1, out / "robust", python, plan.quick,
                   jpath=out / ("bench_robust-quick.json" if plan.quick
                                else "bench_robust.json"))
    doc["table"] = doc.pop("tables", {}).get("all")
    if any(r.get("error") for r in doc["runs"]):
        doc["error"] = (f"{sum(1 for r in doc['runs'] if r.get('error'))} of "
                        f"{len(doc['runs'])} flights failed")
    return doc


def run_sitl(plan: Plan, python: Path, out: Path) -> dict[str, Any]:
    contexts: dict[str, Any] = {}
    env = dict(os.environ, FXTRACK_PYTHON=str(python))
    for model in plan.sitl_models:
        schemes: dict[str, Any] = {}
        load0 = loadavg()
        for scheme in plan.sitl_schemes:
            d = out / "sitl" / model / scheme
            try:
                r = run([fxtrack_exe(), "demo", "--scheme", scheme, "--no-compare", "--model",
                         model, "--out", str(d)], timeout=600, env=env)
            except subprocess.TimeoutExpired:
                schemes[scheme] = {"error": "fxtrack demo timed out"}
                continue
            (d / "demo.stdout").parent.mkdir(parents=True, exist_ok=True)
            (d / "demo.stdout").write_text(r.stdout + "\n--- stderr\n" + r.stderr)
            m = parse_demo(r.stdout)
            if r.returncode != 0 or m["rms_pos"] is None:
                m["error"] = f"fxtrack demo exited {r.returncode} (final {m['final']})"
            schemes[scheme] = m
        contexts[model] = {"schemes": schemes, "load_start": load0, "load_end": loadavg()}
    return {"contexts": contexts}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="smoke run of a few minutes")
    p.add_argument("--out", type=Path, default=ROOT / "target" / "bench",
                   help="results directory (default target/bench)")
    p.add_argument("--json", type=Path, default=None, help="result document")
    p.add_argument("--no-build", action="store_true",
                   help="skip cargo build --release (the bench targets are still checked)")
    p.add_argument("--skip", default="", help=f"comma list of sections: {','.join(SECTIONS)}")
    p.add_argument("--latency-duration", type=float, default=None,
                   help="measured window per latency run, s (default 60, quick 3)")
    p.add_argument("--latency-nice", type=int, default=None, metavar="N",
                   help="run the latency bench (and so its controllers) under nice -n N")
    p.add_argument("--render", type=Path, default=None, metavar="JSON",
                   help="only print the table of an earlier result document")
    ns = p.parse_args(argv)
    if ns.render is not None:
        try:
            doc = json.loads(ns.render.read_text())
        except (OSError, ValueError) as e:
            p.error(f"--render: {e}")
        print(render(doc))
        if (doc.get("robust") or {}).get("table"):
            print("\n" + doc["robust"]["table"])
        return 0
    skip = {s for s in ns.skip.split(",") if s}
    if skip - set(SECTIONS):
        p.error(f"--skip: unknown section(s) {', '.join(sorted(skip - set(SECTIONS)))}")
    if ns.latency_duration is not None and not 0 < ns.latency_duration <= 3600:
        p.error("--latency-duration must be in (0, 3600]")
    if ns.latency_nice is not None and not -20 <= ns.latency_nice <= 19:
        p.error("--latency-nice must be in -20..19")
    plan = make_plan(ns.quick, skip, ns.latency_duration)
    plan.latency_nice = ns.latency_nice
    out: Path = ns.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    jpath = ns.json or out / ("bench_all-quick.json" if ns.quick else "bench_all.json")

    res: dict[str, Any] = {"bench": "fxtrack bench_all", "version": 1,
                           "machine": {**machine_info(ns.quick), "nice": ns.latency_nice},
                           "plan": {"step_cases": plan.step_cases, "sim_cases": plan.sim_cases,
                                    "rates": plan.rates, "backgrounds": plan.backgrounds,
                                    "latency_duration_s": plan.latency_duration,
                                    "latency_nice": plan.latency_nice}}
    t0 = time.time()
    exes: dict[str, str] = {}
    try:
        exes = build(release=not ns.no_build)
        python = ensure_venv()
    except (RuntimeError, subprocess.SubprocessError, OSError) as e:
        print(f"bench_all: setup failed: {e}", file=sys.stderr)
        return 1

    steps = [
        ("criterion", lambda: run_criterion(plan, out)),
        ("instructions", lambda: run_instructions(plan, exes.get("instructions"))),
        ("latency", lambda: run_latency(plan, python, out)),
        ("offline", lambda: run_offline(plan, out)),
        ("sweep", lambda: run_sweep(plan, out)),
        ("sitl", lambda: run_sitl(plan, python, out)),
        ("robust", lambda: run_robust(plan, python, out)),
    ]
    for name, fn in steps:
        if name in skip:
            res[name] = {"skipped": "--skip"}
            continue
        log(f"section {name}")
        try:
            res[name] = fn()
        except (subprocess.SubprocessError, OSError, ValueError, KeyError) as e:
            res[name] = {"error": f"{type(e).__name__}: {e}"}
        jpath.write_text(json.dumps(res, indent=1, default=str) + "\n")  # partial results
    res["machine"]["load_end"] = loadavg()
    res["elapsed_s"] = round(time.time() - t0, 1)
    res["rows"] = compute_rows(res)
    table = render(res)
    res["table"] = table
    jpath.write_text(json.dumps(res, indent=1, default=str) + "\n")
    print(table)
    if (res.get("robust") or {}).get("table"):
        print("\n" + res["robust"]["table"])
    print(f"\n(results: {jpath}; {res['elapsed_s']:.0f} s)")
    return 1 if any((res.get(s) or {}).get("error") for s in SECTIONS) else 0


if __name__ == "__main__":
    sys.exit(main())
