"""The numpy baseline controller: its law (Riccati warm start, observer, critic, limits) and
its closed loop over loopback against the latency bench's vehicle and against fxsitl."""

from __future__ import annotations

import csv
import math
import socket
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

try:
    import numpy as np
except ImportError as e:  # fail loudly, never skip
    raise ImportError(
        "the baseline tests need numpy: target/sitl-venv/bin/pip install -r "
        "sitl/requirements-bench.txt") from e

from bench import bench_latency as bench
from mavclient import Stub
from tools.baseline_law import (PAIRS, Baseline, Critic, Gains, basis, care, error_dynamics,
                                input_matrix, limit, riccati_weights)

SITL = Path(__file__).resolve().parents[1]
BASELINE = SITL / "bench" / "baseline_controller.py"


def baseline_cmd(*extra: str) -> str:
    return " ".join([sys.executable, str(BASELINE),
                     "--connection udpin:127.0.0.1:{port} --duration {duration}", *extra])


def test_warm_start_is_the_riccati_solution_of_the_spec() -> None:
    g = Gains()
    p = care(error_dynamics(g), input_matrix(), np.eye(6), np.eye(3))
    for i in range(3):  # spec: per axis P = [[1.3784, 0.4142], [0.4142, 0.6818]]
        assert abs(p[i, i] - 1.3784) < 1e-4
        assert abs(p[i, i + 3] - 0.4142) < 1e-4
        assert abs(p[i + 3, i + 3] - 0.6818) < 1e-4
    w = riccati_weights(g)
    assert Critic(g).w.tolist() == w.tolist()
    # V = W' sigma(e) = e'Pe for any e, and grad V = 2 P e.
    e = np.array([0.3, -1.2, 2.0, 0.1, -0.5, 0.7])
    sigma, grad = basis(e)
    assert abs(w @ sigma - e @ p @ e) < 1e-12
    assert np.allclose(grad.T @ w, 2 * p @ e, atol=1e-12)
    assert len(PAIRS) == 21
    # Spec reference cost: sum e0' P e0 = 51.80 for the paper's initial errors.
    e0 = np.array([-5.0, 3.0, 2.0, 0.0, -math.pi, -2.7])
    assert abs(e0 @ p @ e0 - 51.80) < 0.01


def test_riccati_weights_are_a_fixed_point_of_the_learning_law() -> None:
    # With the ideal weights the Bellman residual is zero for every e, so M W + N = 0 and
    # the semi-implicit step leaves W where it is, however rich the excitation.
    critic = Critic(Gains())
    w0 = critic.w.copy()
    rng = np.random.default_rng(1)
    for _ in range(500):
        critic.step(rng.normal(0, 1.5, 6), 0.02, engaged=True)
    assert np.abs(critic.m).max() > 1.0  # it did learn from something
    assert np.abs(critic.w - w0).max() < 1e-9


def test_critic_moves_towards_riccati_from_a_perturbed_start() -> None:
    g = replace(Gains(), y0=5.0)
    critic = Critic(g)
    target = critic.w.copy()
    critic.w = target * 1.3
    rng = np.random.default_rng(2)
    before = np.linalg.norm(critic.w - target)
    for _ in range(3000):
        critic.step(rng.normal(0, 1.0, 6), 0.02, engaged=True)
    assert np.linalg.norm(critic.w - target) < 0.2 * before


def simulate_hover(rate: int, seconds: float, dist) -> tuple[np.ndarray, float]:
    law = Baseline(Gains())
    dt = 1.0 / rate
    p, v = np.array([0.5, -0.3, -10.2]), np.zeros(3)
    p_d, zero = np.array([0.0, 0.0, -10.0]), np.zeros(3)
    errs, worst = [], 0.0
    for k in range(int(seconds * rate)):
        t = k * dt
        u = law.step(p, v, p_d, zero, zero, dt, engaged=k > 0)
        assert u is not None
        for i in range(10):  # the plant integrated finer than the control rate
            h = dt / 10
            v = v + h * (u + dist(t + i * h))
            p = p + h * v
        if t > 4.0:
            errs.append(law.observer.delta_hat[3:6] - dist(t))
            worst = max(worst, float(np.linalg.norm(p - p_d)))
    return np.sqrt(np.mean(np.square(errs), axis=0)), worst


def test_observer_tracks_a_sinusoidal_disturbance_in_closed_loop() -> None:
    def dist(t: float) -> np.ndarray:
        return np.array([math.sin(t), 0.5 * math.cos(2 * t), 0.3 * math.sin(3 * t) + 0.2])

    rms, worst = simulate_hover(50, 12.0, dist)
    # |Delta| up to 1 m/s^2: the estimate follows it within 0.1 m/s^2 RMS, the hover within
    # 0.1 m, where the PD feedforward alone would be off by about 1 m.
    assert np.all(rms < 0.1), rms
    assert worst < 0.1


def test_limits_clamp_horizontal_vertical_and_tilt() -> None:
    g = Gains()
    a = limit(np.array([30.0, 40.0, 0.0]), g)
    assert abs(math.hypot(a[0], a[1]) - 5.0) < 1e-9 and a[2] == 0.0
    assert limit(np.array([0.0, 0.0, -20.0]), g)[2] == -4.0  # climb (NED up = -z)
    assert limit(np.array([0.0, 0.0, 20.0]), g)[2] == 4.0
    a = limit(np.array([5.0, 0.0, 4.0]), g)  # descending: less thrust, so less tilt
    assert math.atan2(math.hypot(a[0], a[1]), 9.80665 - a[2]) <= math.radians(45) + 1e-12
    inside = np.array([1.0, -1.0, 0.5])
    assert np.array_equal(limit(inside, g), inside)


def test_non_finite_input_sends_nothing_and_keeps_the_state() -> None:
    law = Baseline(Gains())
    z = np.zeros(3)
    law.step(np.array([0.0, 0.0, -10.0]), z, np.array([0.0, 0.0, -10.0]), z, z, 0.02, False)
    before = (law.observer.e_hat.copy(), law.critic.w.copy())
    assert law.step(np.array([math.nan, 0.0, -10.0]), z, z, z, z, 0.02, True) is None
    assert np.array_equal(law.observer.e_hat, before[0])
    assert np.array_equal(law.critic.w, before[1])


def test_holds_a_hover_against_the_bench_vehicle_with_wind_and_background(tmp_path: Path) -> None:
    r = bench.run_one(bench.RunConfig(log_dir=tmp_path, rate=50, background=500, duration=3.0,
                                      controller_cmd=baseline_cmd(), warmup_timeout=20,
                                      wind=(0.5, -0.3, 0.2)))
    assert r["ok"], r["error"]
    # Real-time pacing on a loaded 2-core machine can miss a few periods or answers; the
    # behaviour under test is the hover and the protocol, not the scheduler.
    assert r["estimates"] >= 140 and r["lost"] <= 3 and r["duplicates"] == 0
    assert r["setpoint_masks"] and set(r["setpoint_masks"]) == {"0x0C3F/frame1"}
    assert r["mode_requests"] >= 1 and r["rejected_setpoints"] == 0
    assert r["controller_heartbeat"] == {"type": 18, "autopilot": 8, "compid": 191,
                                         "base_mode": 0, "system_status": 4}
    # Without compensation 0.6 m/s^2 of wind would push the point mass ~2.7 m in 3 s.
    assert r["hover_max_dev_m"] < 0.1
    # Background traffic from other systems and another address is ignored.
    assert r["background_sent"] > 500
    assert r["misdirected"] == 0 and r["foreign_answered"] == 0 and r["unmatched"] == 0


def test_naive_udpin_reply_is_caught_by_the_bench(tmp_path: Path) -> None:
    # pymavlink's udpin writes to every address that ever sent it something: the bench's
    # background socket then receives setpoints meant for the vehicle.
    r = bench.run_one(bench.RunConfig(log_dir=tmp_path, rate=50, background=500, duration=2.0,
                                      controller_cmd=baseline_cmd("--reply-to-all"),
                                      warmup_timeout=20))
    assert r["ok"], r["error"]
    assert r["misdirected"] > 50


def test_flies_fxsitl_through_the_paper_disturbance(tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ctrl = subprocess.Popen([sys.executable, str(BASELINE), "--connection",
                             f"udpin:127.0.0.1:{port}", "--duration", "60"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    truth = tmp_path / "truth.csv"
    stub = None
    try:
        stub = Stub(["--connection", f"udpout:127.0.0.1:{port}", "--gcs", "none",
                     "--lockstep", "--lockstep-timeout", "2", "--duration", "15",
                     "--disturbance", "paper", "--truth", str(truth)])
        assert stub.wait(timeout=120) == 0, stub.stderr
    finally:
        if stub is not None:
            stub.kill()
        ctrl.terminate()
        ctrl.communicate(timeout=10)
    s = stub.summary
    assert s is not None and s["final"]["mode"] == "OFFBOARD"
    assert s["setpoints_rejected"] == 0 and s["lockstep_misses"] == 0
    rows = list(csv.DictReader(truth.open()))
    late = [r for r in rows if float(r["t"]) >= 6.0]
    worst = max(math.dist((float(r["x"]), float(r["y"]), float(r["z"])), (0.0, 0.0, -10.0))
                for r in late)
    # The paper force is up to ~1.5 m/s^2 per axis on the 2 kg point mass. The PX4
    # personality answers as PX4 SIH does (0.12 s dead time, 0.06 s lags, drag 1/s), which
    # the baseline does not model: worst 0.16-0.29 m over six runs (it depends on where in
    # the stub's lockstep the baseline starts), against 0.038 m on the stub's former single
    # 0.15 s lag; the bound says it flies, not how well.
    assert worst < 0.35


def test_a_truncated_datagram_does_not_swallow_the_next_estimate() -> None:
    from pymavlink import mavutil

    from bench import baseline_controller
    from tools import mavframe as mf

    mav = mavutil.mavlink.MAVLink(None)
    mav.robust_parsing = True
    est = mf.encode("LOCAL_POSITION_NED", {"time_boot_ms": 7, "x": 1.0}, 0, 1, 1)
    hb = mf.encode("HEARTBEAT", {"type": 2, "autopilot": 12}, 0, 1, 1)
    assert baseline_controller.parse_datagram(mav, hb[:10]) == []
    msgs = baseline_controller.parse_datagram(mav, est)
    assert [(m.get_type(), m.time_boot_ms) for m in msgs] == [("LOCAL_POSITION_NED", 7)]
