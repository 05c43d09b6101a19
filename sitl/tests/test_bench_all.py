"""bench_all.py's table and parsers on canned data (the quick mode's plan, no real bench
runs), so that the one-command benchmark cannot rot unnoticed."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import pytest

from bench import bench_all as ba

DEMO_STDOUT = """fxtrack demo: PX4-flavour SITL stub (pointmass), lockstep, paper disturbance
== afxdo-adp (RMS over 6-20 s of tracking)
   phases: wait_estimate@0.00s -> prestream@0.00s -> tracking@0.07s -> done@0.93s
   final: done (end of trajectory: vehicle holding or landing)
   tracking: RMS position 0.0255 m, RMS velocity 0.0480 m/s over 20.0 s
   settle pos (s) 1.96/3.84/0.00, vel 2.56/4.42/2.28, disturbance 2.34/never/never
   cost J = 0.515 (J_e 0.378, J_v 0.137), energy 139.6
   latency estimate -> setpoint: p50 22.5 us, p99 55.5 us, max 94.0 us (1062 steps)
"""


def lat_run(rate: int, bg: int, p50: float, p99: float, mx: float, cpu: float,
            first_p50: float | None = None, last_p50: float | None = None,
            ok: bool = True, error: str | None = None) -> dict[str, Any]:
    return {"rate_hz": rate, "background_hz": bg, "ok": ok, "error": error,
            "estimates": 750, "lost": 0,
            "latency_us": {"p50": p50, "p99": p99, "max": mx},
            "first_10s_us": {"p50": first_p50 if first_p50 is not None else p50, "p99": p99},
            "last_10s_us": {"p50": last_p50 if last_p50 is not None else p50, "p99": p99},
            "cpu": {"per_step_us": cpu + 5, "sched_per_step_us": cpu},
            "rss_kb_start": 10240, "rss_kb_end": 11264,
            "loadavg_start": [1.0, 1.0, 1.0], "loadavg_end": [1.5, 1.0, 1.0]}


def canned() -> dict[str, Any]:
    plan = ba.make_plan(True, set())
    return {
        "machine": {"date": "2026-12-15 02:00", "quick": True, "nproc": 2,
                    "cpu_model": "Test CPU", "mem_gib": 23.6, "kernel": "Linux 6",
                    "rustc": "rustc 1.95.0", "commit": "abc1234",
                    "load_start": [1.25, 1.0, 0.5], "load_end": [2.0, 1.5, 1.0]},
        "plan": {"step_cases": plan.step_cases, "sim_cases": plan.sim_cases},
        "criterion": {"load": ([1.0], [1.2]), "results": {
            "control_step/afxdo-adp/quadratic": {"median_ns": 5200.0, "low_ns": 5000.0,
                                                 "high_ns": 5400.0},
            "control_step/afxdo-adp/gaussian": {"median_ns": 3100.0, "low_ns": 3000.0,
                                                "high_ns": 3300.0},
            "control_step/pid": {"median_ns": 281.0, "low_ns": 270.0, "high_ns": 290.0},
            "learning_update/quadratic": {"median_ns": 4500.0, "low_ns": 1, "high_ns": 2},
            "sim_20s_dt1ms/flight/afxdo-adp": {"median_ns": 150e6, "low_ns": 1, "high_ns": 2}}},
        "instructions": {"load": ([1.0], [1.0]), "n": [200, 1200], "sim_ms": [200, 1200],
                         "cases": {"step/afxdo-adp/quadratic": {"per_step": 33546.0},
                                   "step/pid": {"per_step": 1204.0},
                                   "sim/flight/afxdo-adp": {"per_step": 38869.0}}},
        "latency": {"controllers": {
            "fxtrack": {"runs": [lat_run(250, 0, 90.0, 150.0, 900.0, 100.0),
                                 lat_run(250, 10000, 50.0, 3700.0, 4000.0, 300.0,
                                         first_p50=50.0, last_p50=80.0)]},
            "echo": {"runs": [{**lat_run(250, 0, 60.0, 300.0, 500.0, 50.0), "ok": False,
                               "error": "controller exited with code 1",
                               "max_send_gap_ms": 312.0}]},
            "baseline": {"runs": [lat_run(250, 0, 540.0, 2000.0, 4000.0, 500.0),
                                  lat_run(250, 10000, 800.0, 4000.0, 6000.0, 1500.0,
                                          ok=False, error="controller exited with code 1")]}}},
        "offline": {"contexts": {"flight preset": {
            "load_start": [1.0], "load_end": [1.0],
            "schemes": {"afxdo-adp": {"rms_pos": 0.019, "rms_pos_whole": 1.16,
                                      "energy": 79.3, "j": 51.8},
                        "pid": {"rms_pos": 0.294, "rms_pos_whole": 1.17, "energy": 80.8,
                                "j": 50.3}}}}},
        "sitl": {"contexts": {"rigidbody": {
            "load_start": [1.0], "load_end": [1.0],
            "schemes": {"afxdo-adp": {"rms_pos": 0.284, "energy": 422.4, "j": 6.07},
                        "pid": {"rms_pos": 1.55, "energy": 326.7, "j": 52.6},
                        "eso-adp": {"error": "fxtrack demo exited 1 (final failsafe)"}}}}},
    }


def rows_by_case(table: str) -> dict[str, list[str]]:
    out = {}
    for line in table.splitlines()[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        out[f"{cells[0]} :: {cells[1]}"] = cells
    return out


def test_the_quick_table_of_canned_data() -> None:
    table = ba.render(canned())
    lines = table.splitlines()
    assert lines[0] == "| area | case | result | target | verdict | load (1 min) |"
    assert all(line.count("|") == 7 for line in lines), "one table, six columns per row"
    rows = rows_by_case(table)

    assert rows["machine :: CPU"][2] == "2 x Test CPU, 23.6 GiB"
    assert rows["machine :: date (UTC)"][2] == "2026-12-15 02:00"
    assert "start 1.25 / 1.00 / 0.50; end 2.00 / 1.50 / 1.00" in rows[
        "machine :: load average (1/5/15 min)"][2]
    assert rows["machine :: mode"][2].startswith("quick")

    step = rows["control step :: afxdo-adp/quadratic"]
    assert step[2] == ("5.20 us median (criterion) [5.00 us .. 5.40 us]; "
                       "33,546 instructions")
    assert step[3:] == ["<= 1 us", "missed (5.2x)", "1.0 -> 1.2"]
    assert rows["control step :: pid"][4] == "met"
    assert rows["control step :: pid"][2].startswith("281 ns median")
    # A case without an instruction count still shows its wall time.
    assert rows["control step :: afxdo-adp/gaussian"][2].endswith("; - instructions")
    assert rows["learning update :: learner step, quadratic (21)"][2] == \
        "4.50 us median; - instructions"

    sim = rows["sim throughput :: flight/afxdo-adp 20 s, dt 1 ms"]
    assert sim[2].startswith("133x real time (150 ms per 20 s run); 38,869 instructions")
    assert "777 M per run" in sim[2]
    assert sim[4] == "missed (75x short)"

    fx0 = rows["latency :: fxtrack 250 Hz, bg 0/s"]
    assert fx0[2].startswith("p50 90.0 / p99 150 / max 900 us")
    assert "CPU 100 us/step" in fx0[2] and "RSS 10.0 -> 11.0 MiB" in fx0[2]
    assert fx0[3:5] == ["p99 <= 200 us, no growth", "p99 met, no growth"]
    assert fx0[5] == "1.0 -> 1.5"
    fx1 = rows["latency :: fxtrack 250 Hz, bg 10000/s"]
    assert fx1[4] == "p99 missed (18.5x), growth"  # p50 50 -> 80 us is growth
    b1 = rows["latency :: baseline 250 Hz, bg 10000/s"]
    assert "FAILED: controller exited with code 1" in b1[2] and b1[3] == ""

    echo = rows["latency :: echo 250 Hz, bg 0/s"]
    assert echo[2].endswith("FAILED: controller exited with code 1 (the bench itself went "
                            "silent for 312 ms, past the 200 ms stale timeout: a correct "
                            "failsafe)") and echo[4] == "floor"
    r0 = rows["fxtrack / baseline :: 250 Hz, bg 0/s"]
    assert r0[2] == "p50 0.17x, p99 0.075x, max 0.23x, CPU/step 0.20x"

    assert rows["tracking offline :: flight preset afxdo-adp"][2] == \
        "RMS 6-20 s 0.0190 m (whole run 1.16 m), energy 79.3, J 51.8"
    off = rows["tracking offline :: flight preset afxdo-adp / pid"]
    assert off[2] == "RMS 0.065x, energy 0.98x, J 1.0x" and off[4] == "met"
    sitl = rows["tracking SITL :: rigidbody afxdo-adp / pid"]
    assert sitl[2] == "RMS 0.18x, energy 1.3x, J 0.12x"
    assert sitl[4] == "missed (energy)"
    assert rows["tracking SITL :: rigidbody eso-adp"][2] == \
        "failed: fxtrack demo exited 1 (final failsafe)"


def test_skipped_and_failed_sections_say_so() -> None:
    res = canned()
    res["criterion"] = {"skipped": "--skip"}
    res["instructions"] = {"skipped": "valgrind is not installed"}
    res["latency"] = {"error": "no runs from fxtrack", "controllers": {}}
    del res["sitl"]
    rows = rows_by_case(ba.render(res))
    assert rows["control step :: all"][2] == ("criterion skipped: --skip; "
                                              "instructions skipped: valgrind is not installed")
    assert rows["latency :: all"][2] == "failed: no runs from fxtrack"
    assert rows["tracking SITL :: all"][2] == "not run"
    assert "tracking offline :: flight preset afxdo-adp / pid" in rows
    res = canned()
    res["instructions"] = {"skipped": "valgrind is not installed"}
    rows = rows_by_case(ba.render(res))
    assert rows["instructions :: callgrind"][2] == "skipped: valgrind is not installed"
    assert rows["control step :: pid"][2].endswith("; - instructions")


def test_number_formatting() -> None:
    assert ba.fmt_num(33546.0) == "33,546" and ba.fmt_num(12.345) == "12.3"
    assert ba.fmt_num(0.01903) == "0.0190"
    assert ba.fmt_num(None) == "-" and ba.fmt_num(float("nan")) == "-"
    assert ba.fmt_ns(281.4) == "281 ns" and ba.fmt_ns(5234.0) == "5.23 us"
    assert ba.fmt_load(([1.04], [1.06])) == "1.0"
    assert ba.fmt_load(([1.0], [2.0])) == "1.0 -> 2.0"
    assert ba.fmt_load(None) == "-" and ba.fmt_load([2.5, 1.0, 1.0]) == "2.5"
    assert ba.fmt_load([[1.0, 1, 1], [3.0, 1, 1]]) == "1.0 -> 3.0"
    assert ba.fmt_load((None, [3.0])) == "3.0"
    assert ba.ratio(1.0, 0.0) is None and ba.ratio(1.0, 4.0) == 0.25


def test_growth_verdict_tolerates_noise_but_not_drift() -> None:
    assert ba.growth_ok({"first_10s_us": {"p50": 90.0}, "last_10s_us": {"p50": 99.0}})
    assert not ba.growth_ok({"first_10s_us": {"p50": 90.0}, "last_10s_us": {"p50": 120.0}})
    assert ba.growth_ok({"first_10s_us": {"p50": 1000.0}, "last_10s_us": {"p50": 1150.0}})
    assert ba.growth_ok({}) is None


def test_parsers() -> None:
    stderr = "==12== Events    : Ir\n==12== Collected : 169209568\n==12==\n"
    assert ba.parse_collected(stderr) == 169209568
    assert ba.parse_collected("valgrind: no such file") is None
    assert ba.per_step(35026278, 169209568, 1000, 5000) == pytest.approx(33545.8225)
    assert ba.per_step(None, 5, 1, 2) is None
    d = ba.parse_demo(DEMO_STDOUT)
    assert (d["rms_pos"], d["rms_vel"], d["j"], d["j_e"], d["j_v"], d["energy"]) == (
        0.0255, 0.048, 0.515, 0.378, 0.137, 139.6)
    assert (d["latency_p50_us"], d["latency_p99_us"], d["final"]) == (22.5, 55.5, "done")
    assert ba.parse_demo("nothing")["rms_pos"] is None


def test_windowed_rms_reads_the_log_columns(tmp_path: Path) -> None:
    f = tmp_path / "log.csv"
    rows = ["t,ep_x,ep_y,ep_z,phase"]
    rows += [f"{t},{3.0 if 6 <= t <= 20 else 100.0},4,0,sim" for t in range(0, 25)]
    rows.append("bad,1,1,1,sim")
    f.write_text("\n".join(rows) + "\n")
    assert ba.windowed_rms(f, (6.0, 20.0)) == pytest.approx(5.0)
    assert ba.windowed_rms(f, (100.0, 200.0)) is None


def test_criterion_results_only_take_this_runs_estimates(tmp_path: Path) -> None:
    def write(case: str, median: float, age: float) -> None:
        d = tmp_path / case.replace("/", "_") / "new"
        d.mkdir(parents=True)
        (d / "benchmark.json").write_text(json.dumps({"full_id": case, "throughput": None}))
        est = d / "estimates.json"
        est.write_text(json.dumps({"median": {"point_estimate": median, "confidence_interval":
                                              {"lower_bound": median - 1,
                                               "upper_bound": median + 1}},
                                   "mean": {"point_estimate": median + 0.5}}))
        t = time.time() - age
        os.utime(est, (t, t))

    write("control_step/pid", 281.0, 0)
    write("control_step/old", 999.0, 3600)
    got = ba.criterion_results(tmp_path, time.time() - 60)
    assert list(got) == ["control_step/pid"]
    assert got["control_step/pid"]["median_ns"] == 281.0
    assert got["control_step/pid"]["low_ns"] == 280.0
    assert ba.criterion_results(tmp_path / "missing", 0) == {}


def test_quick_plan_is_small_and_full_plan_covers_the_issue() -> None:
    q, f = ba.make_plan(True, set()), ba.make_plan(False, set())
    assert q.rates == [250] and q.latency_duration == 3.0
    assert q.sitl_models == ["pointmass"] and q.sitl_schemes == ["afxdo-adp", "pid"]
    assert f.rates == [50, 250, 1000] and f.backgrounds == [0, 10000]
    assert f.latency_duration == 60.0 and "baseline" in f.controllers
    assert set(f.sitl_schemes) == set(ba.SCHEMES) and f.sitl_models == ["pointmass",
                                                                        "rigidbody"]
    assert set(f.step_cases) == set(ba.STEP_CASES)
    assert q.sweep_runs == 50 and f.sweep_runs == 1000
    assert set(ba.FAST_STEP_TARGETS_NS) <= set(f.step_cases)
    assert set(ba.FAST_SIM_TARGETS_X) <= set(f.sim_cases)
    assert ba.make_plan(True, set(), 7.0).latency_duration == 7.0


def test_render_prints_the_table_of_a_saved_document(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]
                                                      ) -> None:
    doc = tmp_path / "bench_all.json"
    doc.write_text(json.dumps(canned()))  # tuples come back as lists
    assert ba.main(["--render", str(doc)]) == 0
    assert capsys.readouterr().out.strip() == ba.render(canned())


def test_bad_arguments_exit_2() -> None:
    for args in (["--skip", "nothing"], ["--latency-duration", "0"],
                 ["--render", "/nonexistent/bench_all.json"]):
        with pytest.raises(SystemExit) as e:
            ba.main(args)
        assert e.value.code == 2, args


def test_robust_section_rows() -> None:
    res = canned()
    res["robust"] = {"elapsed_s": 70.0,
                     "machine": {"load_start": [1.0, 1, 1], "load_end": [2.0, 1, 1]},
                     "runs": [{"model": "pointmass"}, {"model": "pointmass", "error": "x"}],
                     "targets": [{"target": "pointmass white-mid: RMS <= 0.0400 m",
                                  "measured": "0.0428 m", "verdict": "missed"}],
                     "error": "1 of 2 flights failed"}
    rows = rows_by_case(ba.render(res))
    assert rows["robustness :: matrix"][2] == \
        "2 flights, 1 failed, 70.0 s (matrix below the table)"
    assert rows["robustness :: matrix"][5] == "1.0 -> 2.0"
    # A failed flight does not hide the targets of the others.
    assert rows["robustness :: pointmass white-mid"][2:5] == ["0.0428 m", "RMS <= 0.0400 m",
                                                              "missed"]
    res["robust"] = {"skipped": "--skip"}
    assert rows_by_case(ba.render(res))["robustness :: all"][2] == "skipped: --skip"
    del res["robust"]
    assert rows_by_case(ba.render(res))["robustness :: all"][2] == "not run"
    assert "robust" in ba.SECTIONS


def test_fast_offline_rows_judge_the_issue_targets() -> None:
    res = canned()
    crit = res["criterion"]["results"]
    crit["control_step/kf-adp/quadratic-axis"] = {"median_ns": 283.0, "low_ns": 1, "high_ns": 2}
    crit["control_step/afxdo-nolearn"] = {"median_ns": 330.0, "low_ns": 1, "high_ns": 2}
    crit["sim_20s_dt1ms/flight/kf-adp"] = {"median_ns": 7.5e6, "low_ns": 1, "high_ns": 2}
    crit["sim_20s_dt1ms/paper/afxdo-adp"] = {"median_ns": 25e6, "low_ns": 1, "high_ns": 2}
    res["instructions"]["cases"]["step/kf-adp/quadratic-axis"] = {"per_step": 3805.0}
    res["sweep"] = {"runs": 1000, "seconds": 20.0, "scenario": ba.SWEEP_SCENARIO,
                    "threads": 2, "wall_s": 21.5, "cpu_s": 40.2,
                    "load_start": [1.0], "load_end": [2.0]}
    rows = rows_by_case(ba.render(res))
    kf = rows["fast offline :: step kf-adp/quadratic-axis (flight default)"]
    assert kf[2:5] == ["283 ns median; 3,805 instructions", "<= 500 ns", "met"]
    assert rows["fast offline :: step afxdo-nolearn (afxdo-nolearn)"][4] == "missed (1.10x)"
    gauss = rows["fast offline :: step afxdo-adp/gaussian (paper preset, Gaussian critic)"]
    assert gauss[3:5] == ["<= 1.00 us", "missed (3.10x)"]
    flight = rows["fast offline :: sim flight/kf-adp"]
    assert flight[2:5] == ["2,667x real time", ">= 2,000x", "met"]
    assert rows["fast offline :: sim paper/afxdo-adp"][4] == "missed (1.25x short)"
    sweep = rows[f"fast offline :: sweep {ba.SWEEP_SCENARIO}"]
    assert sweep[2] == "1,000 runs of 20 s: 21.5 s wall, 40.2 s CPU on 2 threads"
    assert sweep[3:] == ["1,000 runs <= 20 s", "missed (1.1x)", "1.0 -> 2.0"]
    # The quick plan's smaller sweep is shown but not judged against the 1,000-run target.
    res["sweep"] = {**res["sweep"], "runs": 50, "wall_s": 1.0}
    sweep = rows_by_case(ba.render(res))[f"fast offline :: sweep {ba.SWEEP_SCENARIO}"]
    assert sweep[4] == "- (50 runs, not the target's 1,000)"
    res["sweep"] = {"error": "fxtrack sweep exited 2: bad option"}
    assert rows_by_case(ba.render(res))["fast offline :: sweep"][2] == \
        "failed: fxtrack sweep exited 2: bad option"
