"""Lockstep semantics: reproducibility with a seed, misses and the fall-back to free running."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable

import pytest

from conftest import Flight
from mavclient import Client, Script, Stub

Fly = Callable[..., Flight]


def pd_client() -> Script:
    """A deterministic controller: PD on the (noisy) estimate towards a moving point."""

    def answer(t: float, c: Client) -> None:
        m = script.estimates[-1]
        ref = (1.0 * t, 0.5, -12.0)
        a = tuple(-1.2 * (p - r) - 1.8 * v
                  for p, r, v in zip((m.x, m.y, m.z), ref, (m.vx, m.vy, m.vz)))
        c.accel(a)  # type: ignore[arg-type]

    script = Script([(1.5, lambda c: c.set_mode_px4(6))], answer)
    return script


@pytest.mark.parametrize("model", ["pointmass", "rigidbody"])
def test_same_seed_gives_byte_identical_truth(fly: Fly, tmp_path: Path, model: str) -> None:
    args = ["--model", model, "--disturbance", "paper", "--pos-noise", "0.05",
            "--vel-noise", "0.02", "--duration", "4", "--seed", "42"]
    runs = [fly(args, pd_client()) for _ in range(2)]
    files = sorted(tmp_path.glob("truth*.csv"))
    assert len(files) == 2
    a, b = (p.read_bytes() for p in files)
    assert a == b and len(a) > 10_000
    # The controller did fly it (OFFBOARD from 1.5 s), so the log is not trivially constant.
    assert runs[0].truth[-1]["mode"] == "OFFBOARD" and runs[0].truth[-1]["x"] > 1.5
    strip = [[{k: v for k, v in e.items() if k != "wall"} for e in r.events] for r in runs]
    assert strip[0] == strip[1]


def test_other_seed_gives_other_noise(fly: Fly, tmp_path: Path) -> None:
    base = ["--pos-noise", "0.05", "--duration", "1"]
    fly(base + ["--seed", "1"], pd_client())
    fly(base + ["--seed", "2"], pd_client())
    a, b = (p.read_bytes() for p in sorted(tmp_path.glob("truth*.csv")))
    assert a != b


def test_misses_fall_back_to_free_running_and_reengage(fly: Fly) -> None:
    """The companion goes quiet for estimates in [1.0, 1.5): three misses, then the stub runs
    free at --speed; answers again from 1.5 s on re-engage the lockstep."""
    def answer(t: float, c: Client) -> None:
        if not 1.0 <= t < 1.5:
            c.accel((0.0, 0.0, 0.0))

    # The timeout is wall time: 0.5 s, so that a Python companion on a loaded machine is
    # never late by accident and the only misses are the deliberate ones (sim-time stamps).
    f = fly(["--lockstep-timeout", "0.5", "--speed", "2", "--duration", "2.5"],
            Script(setpoint=answer))
    kinds = [e["event"] for e in f.events if e["event"].startswith("lockstep")]
    assert kinds == ["lockstep_engaged", "lockstep_miss", "lockstep_miss", "lockstep_miss",
                     "lockstep_free", "lockstep_engaged"]
    misses = f.of("lockstep_miss")
    assert [e["t"] for e in misses] == [1.0, 1.02, 1.04]
    assert [e["consecutive"] for e in misses] == [1, 2, 3]
    assert f.summary["lockstep_misses"] == 3
    again = f.of("lockstep_engaged")[-1]
    assert 1.5 <= again["t"] < 1.6
    assert f.summary["sim_time"] == 2.5 and f.rc == 0


def test_without_a_controller_the_clock_still_moves(tmp_path: Path) -> None:
    """Lockstep but nobody answers: free running at --speed from the start."""
    c = Client()
    stub = Stub(["--connection", f"udpout:127.0.0.1:{c.port}", "--gcs", "none", "--lockstep",
                 "--duration", "2", "--speed", "8"])
    try:
        t0 = time.monotonic()
        rc = stub.wait(timeout=20)
        wall = time.monotonic() - t0
    finally:
        stub.kill()
        c.close()
    assert rc == 0 and stub.summary is not None
    assert stub.summary["sim_time"] == 2.0 and stub.summary["lockstep_misses"] == 0
    assert wall >= 2.0 / 8 * 0.9


def test_free_running_paces_to_speed(tmp_path: Path) -> None:
    c = Client()
    stub = Stub(["--connection", f"udpout:127.0.0.1:{c.port}", "--gcs", "none",
                 "--duration", "2", "--speed", "4"])
    try:
        seen: list[Any] = []
        t0 = time.monotonic()
        while stub.proc.poll() is None and time.monotonic() - t0 < 20:
            seen.extend(c.recv(0.05))
        rc = stub.wait()
        wall = time.monotonic() - t0
    finally:
        stub.kill()
        c.close()
    assert rc == 0
    # 2 simulated seconds at 4x real time: never faster than the pace (0.5 s); how much
    # slower depends on the machine's load, so that side is printed, not asserted.
    print(f"free running at 4x: 2 simulated s in {wall:.2f} s wall")
    assert wall >= 0.45
    lpn = [m for m in seen if m.get_type() == "LOCAL_POSITION_NED"]
    assert len(lpn) == 101 and lpn[-1].time_boot_ms == 2000
