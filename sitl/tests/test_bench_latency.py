"""bench_latency.py against a controller that, like fxtrack, fails safe and exits once the
bench stops streaming after the window; and the per-process probes it reads."""

from __future__ import annotations

import os
import shlex
import sys
from pathlib import Path

from bench import bench_latency as bench

ECHO = Path(__file__).resolve().parents[1] / "tools" / "echo_controller.py"


def echo_then_exit(duration: float, code: int) -> str:
    inner = (f"{shlex.quote(sys.executable)} {shlex.quote(str(ECHO))} "
             f"--connection udpin:127.0.0.1:{{port}} --duration {duration}; exit {code}")
    return f"sh -c {shlex.quote(inner)}"


def test_an_exit_after_the_window_is_not_a_death(tmp_path: Path) -> None:
    # Window 1 s, grace 2 s: the echo leaves about 0.5 s after the window and exits 1, as
    # fxtrack does when it commands Hold on stale estimates.
    r = bench.run_one(bench.RunConfig(log_dir=tmp_path, rate=100, background=0, duration=1.0,
                                      controller_cmd=echo_then_exit(1.5, 1),
                                      warmup_timeout=10, grace=2.0))
    assert r["ok"], r["error"]
    assert r["controller_exit_after_window"] == 1
    assert r["setpoints"] == r["estimates"] >= 90
    # CPU is read at the window's end, with the wall clock, both probes present.
    assert r["cpu"]["per_step_us"] >= 0 and r["cpu"]["sched_per_step_us"] >= 0
    assert r["rss_kb_start"] > 0 and r["rss_kb_end"] > 0


def test_an_exit_inside_the_window_still_fails_the_run(tmp_path: Path) -> None:
    r = bench.run_one(bench.RunConfig(log_dir=tmp_path, rate=100, background=0, duration=3.0,
                                      controller_cmd=echo_then_exit(0.5, 1),
                                      warmup_timeout=10))
    assert not r["ok"] and r["error"] == "controller exited with code 1"
    assert r["controller_exit_after_window"] is None


def test_the_longest_silence_of_the_estimate_stream() -> None:
    sends = [0, 10, 20, 0, 0, 50, 60, 0]  # slots 3 and 4 skipped, slot 7 never sent
    assert bench.max_send_gap(sends, 1, 8) == 30
    assert bench.max_send_gap(sends, 5, 7) == 10
    assert bench.max_send_gap(sends, 3, 5) == 0


def test_process_probes() -> None:
    assert (bench.proc_sched_ns(os.getpid()) or 0) > 0
    assert (bench.proc_rss_kb(os.getpid()) or 0) > 1000
    missing = 2**22 + 12345
    assert bench.proc_sched_ns(missing) is None and bench.proc_rss_kb(missing) is None
