"""The latency bench: bookkeeping helpers, a run against the echo controller, and its
verdicts on controllers that die, stay silent or stop half-way."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest

from bench import bench_latency as bench

SITL = Path(__file__).resolve().parents[1]
ECHO = f"{sys.executable} {SITL / 'tools' / 'echo_controller.py'}"


def echo_cmd(*extra: str) -> str:
    return " ".join([ECHO, "--connection udpin:127.0.0.1:{port} --duration {duration}",
                     *extra])


def test_slots_and_time_boot_ms_are_a_bijection() -> None:
    for rate in (1, 7, 30, 50, 250, 333, 999, 1000):
        seen = set()
        for k in range(0, 5 * rate):
            ms = bench.slot_ms(k, rate)
            assert bench.slot_of(ms, rate) == k
            seen.add(ms)
        assert len(seen) == 5 * rate
    assert bench.slot_of(bench.BOOT_MS0 + 1, 50) == -1  # between two 20 ms slots
    assert bench.slot_of(0, 50) == -1


def test_percentiles_are_nearest_rank_in_microseconds() -> None:
    p = bench.percentiles([1000 * i for i in range(1, 101)])
    assert (p["p50"], p["p90"], p["p99"], p["max"], p["n"]) == (50.0, 90.0, 99.0, 100.0, 100)
    assert bench.percentiles([])["p50"] is None


def test_cpu_ticks_of_a_live_and_a_missing_process() -> None:
    user, system = bench.proc_cpu_ticks(os.getpid())
    assert user >= 0 and system >= 0
    assert bench.proc_cpu_ticks(2**22 + 12345) is None


def test_measures_the_echo_controller_with_background(tmp_path: Path) -> None:
    out = tmp_path / "b.json"
    rc = bench.main(["--controller-cmd", echo_cmd(), "--rate", "250", "--background",
                     "0,2000", "--duration", "1.5", "--json", str(out), "--log-dir",
                     str(tmp_path)])
    assert rc == 0
    runs = json.loads(out.read_text())["runs"]
    assert [(r["rate_hz"], r["background_hz"]) for r in runs] == [(250, 0), (250, 2000)]
    for r in runs:
        assert r["ok"], r["error"]
        # Timing figures (loss, latency, skipped slots, achieved rates) measure the machine
        # the test shares: printed here, judged by the bench itself, not asserted.
        print(f"bench {r['rate_hz']} Hz, background {r['background_hz']} Hz: "
              f"{r['estimates']} estimates, {r['lost']} lost, "
              f"{r['bench_skipped_slots']} slots skipped, latency {r['latency_us']}, "
              f"background achieved {r.get('background_achieved_hz')} Hz")
        assert r["estimates"] + r["bench_skipped_slots"] >= 375 - 1
        # Loss on loopback is the load's doing up to a point; a quarter lost is a bug.
        assert r["lost"] <= r["estimates"] // 4
        assert r["setpoints"] + r["lost"] == r["estimates"]
        lat = r["latency_us"]
        assert 0 < lat["p50"] <= lat["p99"] <= lat["max"]
        assert r["first_10s_us"]["n"] + r["last_10s_us"]["n"] <= r["setpoints"]
        assert r["first_10s_us"]["n"] > 0 and r["last_10s_us"]["n"] > 0
        assert r["cpu"]["per_step_us"] >= 0 and r["cpu"]["bench_core_percent"] > 0
        assert r["controller_heartbeat"]["type"] == 18
        assert r["mode_requests"] == 1 and r["mode_rejected"] == 0
        assert r["misdirected"] == 0 and r["foreign_answered"] == 0
        assert r["controller_rc"] is None  # still running at the end: the bench stopped it
    assert runs[0]["background_sent"] == 0
    assert runs[1]["background_sent"] > 0 and runs[1]["background_achieved_hz"] > 0


def test_a_controller_that_exits_fails_the_run(capsys: pytest.CaptureFixture[str],
                                               tmp_path: Path) -> None:
    cmd = f"{sys.executable} -c 'import sys; sys.exit(3)' {{port}}"
    rc = bench.main(["--controller-cmd", cmd, "--rate", "50", "--background", "0",
                     "--duration", "1", "--warmup-timeout", "10", "--log-dir", str(tmp_path)])
    assert rc == 1
    out = capsys.readouterr().out
    assert "controller exited with code 3" in out and "| 50 | 0 |" in out


def test_a_silent_controller_fails_in_bounded_time_and_is_killed(tmp_path: Path) -> None:
    pidfile = tmp_path / "pid"
    cmd = (f"{sys.executable} -c 'import os, sys, time; open(sys.argv[1], \"w\")"
           f".write(str(os.getpid())); time.sleep(120)' {pidfile} {{port}}")
    r = bench.run_one(bench.RunConfig(log_dir=tmp_path, rate=50, background=0, duration=1.0,
                                      controller_cmd=cmd, warmup_timeout=1.5))
    assert not r["ok"] and "no OFFBOARD within 1.5 s (no setpoint received)" in r["error"]
    pid = int(pidfile.read_text())
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


def test_a_controller_that_stops_mid_window_fails_the_run(tmp_path: Path) -> None:
    r = bench.run_one(bench.RunConfig(log_dir=tmp_path, rate=100, background=0, duration=3.0,
                                      controller_cmd=echo_cmd().replace(
                                          "--duration {duration}", "--duration 0.5"),
                                      warmup_timeout=10))
    assert not r["ok"] and r["error"] == "controller exited with code 0"


def test_bad_arguments_exit_2() -> None:
    for args in (["--controller-cmd", "true"], ["--rate", "2000"], ["--duration", "0"],
                 ["--background", "x"]):
        with pytest.raises(SystemExit) as e:
            bench.main(args)
        assert e.value.code == 2, args


def test_a_controller_that_cannot_start_fails_the_run(tmp_path: Path) -> None:
    r = bench.run_one(bench.RunConfig(log_dir=tmp_path, rate=50, background=0, duration=1.0,
                                      controller_cmd="/nonexistent/fxtrack {port}"))
    assert not r["ok"] and r["error"].startswith("cannot start the controller")


def test_mode_requests_are_decoded_safely() -> None:
    nan, inf = float("nan"), float("inf")
    assert bench.px4_mode_of(1, 6, 0) == bench.PX4_OFFBOARD
    assert bench.px4_mode_of(129, 6, 0) == bench.PX4_OFFBOARD
    assert bench.px4_mode_of(1, 4, 3) == bench.PX4_HOLD
    assert bench.px4_mode_of(1, 4, 6) == bench.PX4_LAND
    for bad in ((0, 6, 0), (nan, 6, 0), (1, inf, 0), (1, 6, nan), (1, 2, 0), (1, 4, 2)):
        assert bench.px4_mode_of(*bad) is None, bad
