"""bench_robust.py's scoring, tables, targets and argument errors on synthetic data (no
flights: the lead runs the real matrix), so that the robustness bench cannot rot unnoticed."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from bench import bench_robust as br

COLS = ["t", "pd_x", "pd_y", "pd_z", "ptrue_x", "ptrue_y", "ptrue_z", "u_x", "u_y", "u_z",
        "phase"]


def write_flight(path: Path, rows: list[dict[str, Any]]) -> Path:
    lines = [",".join(COLS)]
    for r in rows:
        lines.append(",".join(str(r.get(c, "")) for c in COLS))
    path.write_text("\n".join(lines) + "\n")
    return path


def synthetic(tmp_path: Path) -> Path:
    """Prestream rows (ignored), then tracking from t = 1.0 every 0.5 s to t0 + 21, then
    ending rows. Error 3,4,0 (|e| = 5) inside 6 <= t - t0 < 20, 100 outside; u_x = k
    (the row index from the first tracking row), so u changes by 1 per row."""
    rows: list[dict[str, Any]] = [
        {"t": 0.0, "ptrue_x": 50, "u_x": 99, "phase": "prestream"},
        {"t": 0.5, "ptrue_x": 50, "u_x": 99, "phase": "request_mode"}]
    for k in range(0, 45):
        rel = 0.5 * k
        inside = 6.0 <= rel < 20.0
        rows.append({"t": 1.0 + rel, "pd_x": 1.0, "pd_y": 2.0, "pd_z": -10.0,
                     "ptrue_x": 1.0 + (3.0 if inside else 100.0),
                     "ptrue_y": 2.0 + (4.0 if inside else 0.0), "ptrue_z": -10.0,
                     "u_x": float(k), "u_y": 0.0, "u_z": 0.0,
                     "phase": "tracking" if rel < 21.0 else "ending"})
    rows.append({"t": 30.0, "ptrue_x": 50, "u_x": 99, "phase": "done"})
    return write_flight(tmp_path / "flight.csv", rows)


def test_scores_the_window_of_tracking_time(tmp_path: Path) -> None:
    rows = br.tracked_rows(synthetic(tmp_path))
    assert rows[0]["phase"] == "tracking" and float(rows[0]["t"]) == 1.0
    assert rows[-1]["phase"] == "ending" and len(rows) == 45
    s = br.score_rows(rows)
    # Window rows: rel = 6.0, 6.5, ..., 19.5 (k = 12..39), each integrated over 0.5 s.
    assert s["window_rows"] == 28
    assert s["rms"] == pytest.approx(5.0)
    assert s["energy"] == pytest.approx(sum(k * k * 0.5 for k in range(12, 40)))
    assert s["smooth"] == pytest.approx(1.0)  # |u_k - u_(k-1)| = 1 every row
    assert s["no_truth_rows"] == 0
    assert br.score_flight(tmp_path / "flight.csv")["rms"] == pytest.approx(5.0)


def test_scores_weight_by_time_and_skip_rows_without_truth(tmp_path: Path) -> None:
    def row(t: float, ex: float, ux: float, truth: bool = True) -> dict[str, Any]:
        return {"t": t, "pd_x": 0, "pd_y": 0, "pd_z": 0, "ptrue_x": ex if truth else "",
                "ptrue_y": 0 if truth else "", "ptrue_z": 0 if truth else "", "u_x": ux,
                "u_y": 0, "u_z": 0, "phase": "tracking"}

    # t0 = 0; window [6, 20): rows at 6 (dt 1, e 1), 7 (dt 3, e 3), 10 (no truth, dt 15).
    f = write_flight(tmp_path / "f.csv", [row(0, 9, 0), row(6, 1, 2), row(7, 3, 5),
                                          row(10, 0, 1, truth=False), row(25, 9, 0)])
    s = br.score_flight(f)
    assert s["window_rows"] == 3 and s["no_truth_rows"] == 1
    assert s["rms"] == pytest.approx(math.sqrt((1 * 1 + 9 * 3) / 4))
    assert s["energy"] == pytest.approx(4 * 1 + 25 * 3 + 1 * 15)
    assert s["smooth"] == pytest.approx(math.sqrt((2 ** 2 + 3 ** 2 + 4 ** 2) / 3))
    # Nothing tracked, or nothing in the window.
    g = write_flight(tmp_path / "g.csv", [{"t": 0, "phase": "prestream"}])
    assert br.score_flight(g)["rms"] is None
    h = write_flight(tmp_path / "h.csv", [row(0, 1, 1), row(1, 1, 1)])
    assert br.score_flight(h) == {"rms": None, "energy": None, "smooth": None,
                                  "window_rows": 0, "no_truth_rows": 0}


def test_demo_line_crosscheck_and_offboard_misses(tmp_path: Path) -> None:
    out = "== kf-adp\n   tracking: RMS position 0.0428 m, RMS velocity 0.11 m/s over 20.0 s\n"
    assert br.parse_demo_rms(out) == 0.0428 and br.parse_demo_rms("nothing") is None
    assert br.crosscheck_ok(0.04281, 0.0428) and not br.crosscheck_ok(0.05, 0.0428)
    assert br.crosscheck_ok(None, 0.0428) is None
    ev = tmp_path / "events.jsonl"
    ev.write_text("\n".join(json.dumps(e) for e in [
        {"event": "lockstep_miss"},  # before OFFBOARD: not counted
        {"event": "mode", "from": "HOLD", "to": "OFFBOARD"},
        {"event": "lockstep_miss"}, {"event": "lockstep_miss"},
        {"event": "mode", "from": "OFFBOARD", "to": "HOLD"},
        {"event": "lockstep_miss"}]) + "\nnot json\n")
    assert br.offboard_misses(ev) == 2
    assert br.offboard_misses(tmp_path / "missing.jsonl") is None


def run(model: str, cell: str, scheme: str, seed: int, rms: float, energy: float,
        smooth: float, error: str | None = None) -> dict[str, Any]:
    r = {"model": model, "cell": cell, "scheme": scheme, "seed": seed, "rms": rms,
         "energy": energy, "smooth": smooth}
    if error:
        r["error"] = error
    return r


def canned_runs() -> list[dict[str, Any]]:
    pm = "pointmass"
    return [
        run(pm, "clean", "kf-adp", 1, 0.020, 50.0, 0.05),
        run(pm, "clean", "pid", 1, 0.300, 50.0, 0.04),
        run(pm, "white-mid", "kf-adp", 1, 0.030, 55.0, 0.30),
        run(pm, "white-mid", "kf-adp", 2, 0.050, 65.0, 0.50),
        run(pm, "white-mid", "pid", 1, 0.300, 50.0, 0.80),
        run(pm, "white-mid", "pid", 2, 0.320, 50.0, 0.80),
        run(pm, "white-mid", "eso-adp", 1, 0.1, 1.0, 1.0, error="fxtrack demo timed out"),
        run(pm, "gm-mid", "kf-adp", 1, 0.070, 40.0, 0.10),
        run(pm, "gm-mid", "pid", 1, 0.300, 50.0, 0.20),
        run("rigidbody", "white-mid", "kf-adp", 1, 0.170, 200.0, 1.0),
        run("rigidbody", "white-mid", "pid", 1, 1.5, 190.0, 2.0),
        run("rigidbody", "delay30", "kf-adp", 1, 0.250, 200.0, 1.0),
    ]


def test_aggregate_means_and_worst_over_seeds() -> None:
    s = br.aggregate(canned_runs())
    k = s["pointmass"]["white-mid"]["kf-adp"]
    assert k["n"] == 2 and k["failed"] == 0
    assert k["rms_mean"] == pytest.approx(0.040) and k["rms_worst"] == 0.050
    assert k["energy_mean"] == pytest.approx(60.0) and k["smooth_mean"] == pytest.approx(0.4)
    e = s["pointmass"]["white-mid"]["eso-adp"]
    assert e["n"] == 0 and e["failed"] == 1 and e["rms_mean"] is None
    assert e["errors"] == ["fxtrack demo timed out"]


def test_matrix_table() -> None:
    doc = {"runs": canned_runs(), "plan": {"models": br.MODELS, "schemes": [
        "kf-adp", "eso-adp", "pid"], "cells": ["clean", "white-mid", "gm-mid", "delay30"]}}
    table = br.render_matrix(doc)
    lines = table.splitlines()
    assert lines[0] == ("| cell | model | stub options (+ demo: paper disturbance) | kf-adp "
                        "| eso-adp | pid |")
    assert all(line.count("|") == 7 for line in lines)
    rows = {tuple(c.strip() for c in line.strip("|").split("|")[:2]):
            [c.strip() for c in line.strip("|").split("|")] for line in lines[2:]}
    assert list(rows) == [("clean", "pointmass"), ("white-mid", "pointmass"),
                          ("white-mid", "rigidbody"), ("gm-mid", "pointmass"),
                          ("delay30", "rigidbody")]
    wm = rows[("white-mid", "pointmass")]
    assert wm[2] == "--pos-noise=0.02 --vel-noise=0.05"
    assert wm[3] == "0.0400 (0.0500) / 1.20 / 0.500"  # two seeds: mean (worst)
    assert wm[4] == "failed (1)"
    assert wm[5] == "0.310 (0.320) / E 50.0 / S 0.800"
    assert rows[("clean", "pointmass")][3:] == ["0.0200 / 1.00 / 1.25", "-",
                                                "0.300 / E 50.0 / S 0.0400"]
    assert rows[("clean", "pointmass")][2] == "none"
    # No pid flown in the cell: ratios are "-".
    assert rows[("delay30", "rigidbody")][3] == "0.250 / - / -"


def test_targets_of_the_issue() -> None:
    t = {x["target"]: x for x in br.evaluate_targets(br.aggregate(canned_runs()))}
    assert t["pointmass white-mid: RMS <= 0.0400 m"]["verdict"] == "met"  # 0.040 exactly
    assert t["pointmass clean: RMS <= 0.0216 m"]["verdict"] == "met"
    assert t["rigidbody white-mid: RMS <= 0.180 m"]["measured"] == "0.170 m"
    assert t["pointmass gm-mid: RMS <= 1.5 x white-mid"]["verdict"] == "missed"  # 1.75x
    assert t["pointmass gm-mid: RMS <= 1.5 x white-mid"]["measured"] == \
        "0.0700 m vs 0.0400 m (1.75x)"
    d = t["rigidbody delay30: RMS <= 1.5 x white-mid"]  # 0.25 / 0.17 = 1.47
    assert (d["measured"], d["verdict"]) == ("0.250 m vs 0.170 m (1.47x)", "met")
    es = "energy <= 1.2 x pid, smoothness <= pid"
    assert t[f"pointmass white-mid: {es}"] == {"target": f"pointmass white-mid: {es}",
                                               "measured": "E 1.20x, S 0.500x",
                                               "verdict": "met"}
    assert t[f"pointmass gm-mid: {es}"]["verdict"] == "met"  # E 0.8x, S 0.5x
    assert t[f"rigidbody white-mid: {es}"]["verdict"] == "met"
    # Noise-free cells carry no energy target; unflown targets are left out.
    assert f"pointmass clean: {es}" not in t
    assert "pointmass white-lo: RMS <= 0.0300 m" not in t
    worse = canned_runs() + [run("pointmass", "white-hi", "kf-adp", 1, 0.09, 70.0, 0.9),
                             run("pointmass", "white-hi", "pid", 1, 0.3, 50.0, 0.8)]
    t = {x["target"]: x for x in br.evaluate_targets(br.aggregate(worse))}
    assert t["pointmass white-hi: RMS <= 0.0800 m"]["verdict"] == "missed"
    assert t[f"pointmass white-hi: {es}"]["verdict"] == "missed (energy, smoothness)"
    table = br.render_targets(br.evaluate_targets(br.aggregate(worse)))
    assert table.splitlines()[0] == "| target (kf-adp, mean over seeds) | measured | verdict |"
    assert "| pointmass white-hi: RMS <= 0.0800 m | 0.0900 m | missed |" in table
    assert "no target cell" in br.render_targets([])


def test_grid_covers_the_issue() -> None:
    names = [c.name for c in br.CELLS]
    assert len(names) == len(set(names))
    c = br.CELL_BY_NAME
    assert c["clean"].args == {"pointmass": [], "rigidbody": [], "ap-pointmass": []}
    assert not c["clean"].noisy
    assert c["white-lo"].args["pointmass"] == ["--pos-noise=0.005", "--vel-noise=0.02"]
    assert c["gm-hi"].args["rigidbody"] == ["--pos-gm=0.05,0.5", "--vel-gm=0.1,0.5"]
    assert c["delay30"].args["pointmass"] == br.W + ["--est-delay=0.03"]
    assert c["delay50"].args["pointmass"][-1] == "--est-delay=0.05"
    assert c["link"].args["rigidbody"] == br.W + ["--latency-ms=10", "--jitter-ms=10"]
    pm = ["pointmass", "ap-pointmass"]
    assert list(c["lag"].args) == pm and list(c["lag-w"].args) == pm
    assert c["mass"].args == {"pointmass": ["--mass=2.6"], "rigidbody": ["--mass=1.3"],
                              "ap-pointmass": ["--mass=2.6"]}
    assert c["wind"].args["pointmass"] == ["--wind=3,2,0"]
    assert c["gust-w"].args["rigidbody"] == br.W + ["--wind=3,0,0", "--gust=1.0"]
    assert all(x.noisy for x in br.CELLS if x.name.endswith("-w"))
    full = br.plan_runs(br.MODELS, names, br.SCHEMES, 2)
    assert len(full) == (len(names) * 2 - 2) * len(br.SCHEMES) * 2  # lag cells: pm only
    assert {j["seed"] for j in full} == {1, 2}
    j = next(x for x in full if x["cell"] == "wind" and x["model"] == "rigidbody")
    cmd = br.demo_cmd("fx", j, Path("/o"))
    assert cmd[:11] == ["fx", "demo", "--scheme", j["scheme"], "--no-compare", "--model",
                        "rigidbody", "--autopilot", "px4", "--out", "/o"]
    assert cmd[11:] == ["--stub-arg=--seed=1", "--stub-arg=--wind=3,2,0"]
    # The opt-in ArduPilot model: the point mass's cells, flown by the ArduCopter personality.
    ap = br.plan_runs(["ap-pointmass"], names, ["pid"], 1)
    assert len(ap) == len(names)
    j = next(x for x in ap if x["cell"] == "lag")
    assert br.demo_cmd("fx", j, Path("/o"))[5:9] == ["--model", "pointmass", "--autopilot",
                                                     "ardupilot"]
    assert set(br.SCHEMES) >= set(br.QUICK_SCHEMES) and "kf-adp" in br.SCHEMES


def test_lists_and_render(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert br.parse_list("pid,kf-adp", br.SCHEMES, "schemes") == ["kf-adp", "pid"]
    with pytest.raises(ValueError, match="unknown nope"):
        br.parse_list("pid,nope", br.SCHEMES, "schemes")
    doc = {"runs": canned_runs(), "machine": {"date": "2026-12-18 05:00", "nproc": 2},
           "plan": {"seeds": 2, "jobs": 2}, "elapsed_s": 12.0}
    f = tmp_path / "r.json"
    f.write_text(json.dumps(doc))
    assert br.main(["--render", str(f)]) == 0
    out = capsys.readouterr().out
    assert out.strip() == br.render(doc)
    assert "12 runs, 1 failed" in out and "| target (kf-adp" in out


def test_bad_arguments_exit_2() -> None:
    for args in (["--models", "quadcopter"], ["--schemes", "kf-adp,lqr"], ["--cells", ","],
                 ["--cells", "noise"], ["--seeds", "0"], ["--jobs", "0"],
                 ["--models", "rigidbody", "--cells", "lag"],
                 ["--render", "/nonexistent/bench_robust.json"], ["--seeds", "x"]):
        with pytest.raises(SystemExit) as e:
            br.main(args)
        assert e.value.code == 2, args


def test_tracking_start_from_the_phases_line() -> None:
    line = ("   phases: wait_estimate@0.00s -> prestream@0.00s -> request_mode@0.48s -> "
            "tracking@0.66s -> ending@2.22s -> done@2.22s\n")
    assert br.parse_tracking_start(line) == 0.66
    assert br.parse_tracking_start("no phases") is None


def test_finds_the_flight_log_under_the_demos_label(tmp_path: Path) -> None:
    (tmp_path / "afxdo-adp").mkdir()
    log = tmp_path / "afxdo-adp" / "flight.csv"
    log.write_text("t\n")
    out = f"== afxdo-adp\n   log: {log}\nreport: 9 figures\n"
    assert br.find_flight_log(out, tmp_path) == log
    assert br.find_flight_log("no log line", tmp_path) == log  # the one flight.csv
    (tmp_path / "pid").mkdir()
    (tmp_path / "pid" / "flight.csv").write_text("t\n")
    assert br.find_flight_log("no log line", tmp_path) is None  # ambiguous
    assert br.find_flight_log(out, tmp_path / "nothing") == log


def test_render_merges_several_documents(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    a = {"runs": [run("pointmass", "clean", "pid", 1, 0.3, 50.0, 0.04),
                  run("pointmass", "clean", "kf-adp", 1, 9.0, 50.0, 0.04, error="boom")],
         "plan": {"schemes": ["kf-adp", "pid"], "cells": ["clean"], "models": ["pointmass"]},
         "elapsed_s": 10.0}
    b = {"runs": [run("pointmass", "clean", "kf-adp", 1, 0.02, 60.0, 0.08),
                  run("pointmass", "clean", "eso-adp", 1, 0.1, 55.0, 0.04)],
         "plan": {"schemes": ["kf-adp", "eso-adp"], "cells": ["clean"],
                  "models": ["pointmass"]}, "elapsed_s": 5.0}
    m = br.merge_docs([a, b])
    assert m["plan"]["schemes"] == ["kf-adp", "eso-adp", "pid"] and m["elapsed_s"] == 15.0
    assert len(m["runs"]) == 3 and not any(r.get("error") for r in m["runs"])
    fa, fb = tmp_path / "a.json", tmp_path / "b.json"
    fa.write_text(json.dumps(a))
    fb.write_text(json.dumps(b))
    assert br.main(["--render", str(fa), str(fb)]) == 0
    out = capsys.readouterr().out
    assert "| clean | pointmass | none | 0.0200 / 1.20 / 2.00 | 0.100 / 1.10 / 1.00 | " \
        "0.300 / E 50.0 / S 0.0400 |" in out
    assert "3 runs, 0 failed" in out


def test_config_and_set_go_to_every_demo(tmp_path: Path) -> None:
    cfg = tmp_path / "tuned.toml"
    cfg.write_text('preset = "flight"\n')
    jobs = br.plan_runs(["pointmass"], ["clean", "delay30"], ["kf-adp"], 1,
                        ["--config", str(cfg), "--set", "FXT_KF_DELAY=0.03"])
    assert len(jobs) == 2
    for job in jobs:
        cmd = br.demo_cmd("fxtrack", job, tmp_path)
        i = cmd.index("--config")
        assert cmd[i + 1] == str(cfg)
        assert cmd[cmd.index("--set") + 1] == "FXT_KF_DELAY=0.03"
        # The stub's options stay after the demo's own.
        assert all(a.startswith("--stub-arg=") for a in cmd[i + 4:])
    assert "demo_args" not in br.plan_runs(["pointmass"], ["clean"], ["pid"], 1)[0] or \
        br.plan_runs(["pointmass"], ["clean"], ["pid"], 1)[0]["demo_args"] == []
    for args in (["--config", str(tmp_path / "missing.toml")], ["--set", "FXT_KF_DELAY"]):
        with pytest.raises(SystemExit) as e:
            br.main(args)
        assert e.value.code == 2, args
