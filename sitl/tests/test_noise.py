"""Estimate errors and wind (sitl/README.md): statistics of the pure models, their wiring into
the dynamics and the vehicle, the command line, and one end-to-end run of the stub.

Statistical checks use fixed seeds and tolerances of several standard errors of the estimate
(stated next to each), so they are deterministic and still fail if a model is wrong.
"""

from __future__ import annotations

import math
import random
import statistics
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest

from mavclient import Client, Stub, read_truth
from fxsitl.cli import parse_config
from fxsitl.dynamics import (MOTORS_ACCEL, ActuatorCommand, Disturbance, PointMass,
                             PointMassParams, RigidBody, RigidBodyParams)
from fxsitl.errors import DelayLine, EstimateErrors, GaussMarkov, RandomWalk
from fxsitl.truth import TRUTH_HEADER
from fxsitl.wind import DrydenGust, DrydenParams, FirstOrder, SecondOrder, Wind

HOVER = ActuatorCommand(MOTORS_ACCEL, (0.0, 0.0, 0.0))


def autocorr(xs: list[float], lag: int) -> float:
    """Sample autocorrelation coefficient at ``lag`` samples."""
    m = statistics.fmean(xs)
    d = [x - m for x in xs]
    var = sum(x * x for x in d) / len(d)
    cov = sum(d[i] * d[i + lag] for i in range(len(d) - lag)) / (len(d) - lag)
    return cov / var


# -- Gauss-Markov ----------------------------------------------------------------------------


def test_gauss_markov_stationary_std_and_lag_tau_autocorrelation() -> None:
    sigma, tau, dt, n = 0.4, 0.2, 0.02, 40_000   # 800 s = 4000 tau
    gm = GaussMarkov(sigma, tau, random.Random(11))
    xs = [gm.sample(k * dt) for k in range(n)]
    for axis in range(3):
        a = [x[axis] for x in xs]
        # Std error of the std ~ sqrt(tau / T) ~ 1.6 %: tolerance 5 %.
        assert statistics.pstdev(a) == pytest.approx(sigma, rel=0.05)
        # Lag tau = 10 samples: exp(-1) = 0.368, std error ~ 0.02: tolerance 0.05.
        assert autocorr(a, 10) == pytest.approx(math.exp(-1.0), abs=0.05)
        assert autocorr(a, 30) == pytest.approx(math.exp(-3.0), abs=0.05)


def test_gauss_markov_is_stationary_from_the_first_sample_with_irregular_steps() -> None:
    """b_0 ~ N(0, SIGMA^2) and the std stays SIGMA whatever the spacing of the samples."""
    sigma, tau = 1.5, 0.3
    firsts, later = [], []
    for seed in range(1500):
        rng = random.Random(seed)
        gm = GaussMarkov(sigma, tau, rng)
        firsts.append(gm.sample(0.0)[0])
        t = 0.0
        for _ in range(5):
            t += rng.uniform(0.001, 0.5)
            b = gm.sample(t)
        later.append(b[1])
    # 1500 samples: std error of the std ~ 1.8 %: tolerance 6 %.
    assert statistics.pstdev(firsts) == pytest.approx(sigma, rel=0.06)
    assert statistics.pstdev(later) == pytest.approx(sigma, rel=0.06)
    assert abs(statistics.fmean(firsts)) < 0.15


def test_gauss_markov_rejects_bad_parameters() -> None:
    for sigma, tau in ((-1.0, 1.0), (1.0, 0.0), (math.nan, 1.0), (1.0, math.inf)):
        with pytest.raises(ValueError):
            GaussMarkov(sigma, tau, random.Random(1))


# -- drift -----------------------------------------------------------------------------------


def test_drift_starts_at_zero_and_its_variance_grows_as_sigma2_t() -> None:
    sigma, dt, steps, walks = 0.3, 0.1, 40, 1500
    at_half, at_end = [], []
    for seed in range(walks):
        rw = RandomWalk(sigma, random.Random(seed))
        assert rw.sample(0.0) == (0.0, 0.0, 0.0)
        for k in range(1, steps + 1):
            d = rw.sample(k * dt)
            if k == steps // 2:
                at_half.extend(d)
        at_end.extend(d)
    t_end = steps * dt
    # 4500 values each: std error of the variance ~ sqrt(2/4500) = 2.1 %: tolerance 7 %.
    assert statistics.pvariance(at_end, mu=0.0) == pytest.approx(sigma**2 * t_end, rel=0.07)
    assert statistics.pvariance(at_half, mu=0.0) == pytest.approx(sigma**2 * t_end / 2,
                                                                  rel=0.07)


# -- delay -----------------------------------------------------------------------------------


def _truth(t: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    return (t, 2.0 * t, -t * t), (1.0, 2.0, -2.0 * t)


def test_delay_returns_the_state_of_t_minus_delay() -> None:
    delay, step = 0.13, 0.02   # not a multiple of the step: interpolated
    dl = DelayLine(delay, step)
    for k in range(500):
        t = k * step
        dl.record(t, *_truth(t))
        pos, vel = dl.at(t)
        if t < delay:
            assert (pos, vel) == _truth(0.0)
        else:
            p_exp, v_exp = _truth(t - delay)
            # Linear interpolation: exact for the linear axes, within step^2/4 for t^2.
            assert pos[:2] == pytest.approx(p_exp[:2], abs=1e-12)
            assert pos[2] == pytest.approx(p_exp[2], abs=step * step / 4 + 1e-12)
            assert vel == pytest.approx(v_exp, abs=1e-12)
        assert len(dl.hist) <= math.ceil(delay / step) + 2
    assert dl.hist.maxlen == math.ceil(delay / step) + 3


def test_delay_of_whole_steps_returns_the_recorded_state_exactly() -> None:
    ee = EstimateErrors(None, None, 0.0, 0.1, 0.02, [random.Random(i) for i in range(3)])
    recorded = {}
    for k in range(100):
        t = k * 0.02
        st = _truth(t)
        recorded[k] = st
        ee.record(t, *st)
        assert ee.truth(t, *st) == recorded[max(0, k - 5)]


def test_no_errors_configured_passes_the_state_through_untouched() -> None:
    ee = EstimateErrors(None, None, 0.0, 0.0, 0.02, [random.Random(i) for i in range(3)])
    p, v = (1.0, -0.0, 3.0), (0.0, -0.0, 1.0)
    assert ee.truth(1.0, p, v) == (p, v) and ee.add(1.0, p, v) == (p, v)
    # Not even -0.0 + 0.0: the published floats are bit-identical to the truth.
    assert math.copysign(1.0, ee.add(1.0, p, v)[0][1]) == -1.0


# -- Dryden ----------------------------------------------------------------------------------


def test_dryden_low_altitude_parameters() -> None:
    p = DrydenParams.low_altitude(1.2, 50.0, 8.0)
    h_ft = 50.0 / 0.3048
    k = 0.177 + 0.000823 * h_ft
    assert p.sigma_w == 1.2
    assert p.sigma_u == p.sigma_v == pytest.approx(1.2 / k**0.4, rel=1e-12)
    assert p.length_w == pytest.approx(50.0, rel=1e-12)
    assert p.length_u == p.length_v == pytest.approx(h_ft / k**1.2 * 0.3048, rel=1e-12)
    assert p.time_constants() == pytest.approx((p.length_u / 8, p.length_v / 8, 50.0 / 8))
    low = DrydenParams.low_altitude(1.0, 0.5, 0.2)   # raised to 3 m and 1 m/s
    assert low.length_w == pytest.approx(3.0) and low.airspeed == 1.0


def test_dryden_component_stds_and_correlation_times() -> None:
    """Stds sigma_u, sigma_v, sigma_w; autocorrelation exp(-lag/T) for u and
    (1 - lag/(2T)) exp(-lag/T) for v and w, T = L/V (so at lag T: e^-1 and e^-1/2)."""
    params = DrydenParams.low_altitude(1.0, 3.0, 20.0)   # T_u = T_v ~ 1.1 s, T_w = 0.15 s
    gust = DrydenGust(params, 0.0, random.Random(5))
    dt, n = 0.025, 48_000                                 # 1200 s
    us, vs, ws = [], [], []
    for _ in range(n):
        u, v, w = gust.components()
        us.append(u)
        vs.append(v)
        ws.append(w)
        gust.advance(dt)
    tu, tv, tw = params.time_constants()
    # Std error of the std ~ sqrt(T/duration): 3 % (u, v), 1.1 % (w): tolerance 8 % / 4 %.
    assert statistics.pstdev(us) == pytest.approx(params.sigma_u, rel=0.08)
    assert statistics.pstdev(vs) == pytest.approx(params.sigma_v, rel=0.08)
    assert statistics.pstdev(ws) == pytest.approx(params.sigma_w, rel=0.04)
    for xs, tau, second in ((us, tu, False), (vs, tv, True), (ws, tw, True)):
        lag = round(tau / dt)
        x = lag * dt / tau
        expected = math.exp(-x) * ((1 - x / 2) if second else 1.0)
        assert autocorr(xs, lag) == pytest.approx(expected, abs=0.06), (tau, second)


@pytest.mark.parametrize("dt", [0.0005, 0.05])
def test_second_order_shape_has_unit_variance_at_any_step(dt: float) -> None:
    """The exact discretisation: the stationary std does not depend on the step."""
    tau = 0.02 if dt < 0.001 else 1.0
    so = SecondOrder(tau, random.Random(3))
    xs = []
    for _ in range(30_000):
        xs.append(so.value)
        so.advance(dt)
    # 30000 steps over 15 s or 1500 s = 750 or 1500 T: std error ~ 3 %: tolerance 8 %.
    assert statistics.pstdev(xs) == pytest.approx(1.0, rel=0.08)
    fo = FirstOrder(tau, random.Random(4))
    ys = []
    for _ in range(30_000):
        ys.append(fo.value)
        fo.advance(dt)
    assert statistics.pstdev(ys) == pytest.approx(1.0, rel=0.08)


def test_second_order_tiny_steps_are_finite() -> None:
    so = SecondOrder(50.0, random.Random(1))
    for _ in range(100):
        so.advance(1e-6)
    assert math.isfinite(so.value) and all(math.isfinite(c) for c in so._coef)


def test_gust_axes_follow_the_mean_wind_direction() -> None:
    """u along the horizontal mean wind, v to its right, w down; north with no mean wind."""
    east = Wind((0.0, 6.0, 0.0), 1.0, 10.0, random.Random(9))
    assert east.gust is not None
    u, v, w = east.gust.components()
    assert east.velocity == pytest.approx((-v, 6.0 + u, w), abs=1e-12)
    calm = Wind((0.0, 0.0, 0.0), 1.0, 10.0, random.Random(9))
    assert calm.gust is not None
    u, v, w = calm.gust.components()
    assert calm.velocity == pytest.approx((u, v, w), abs=1e-12)
    assert calm.gust.params.airspeed == 1.0 and east.gust.params.airspeed == 6.0


def test_mean_wind_alone_draws_nothing_and_is_constant() -> None:
    w = Wind((3.0, -2.0, 1.0), 0.0, 10.0, None)
    w.advance(0.5)
    assert w.gust is None and w.velocity == (3.0, -2.0, 1.0)


# -- the force on the airframe ---------------------------------------------------------------


def test_mean_wind_force_on_the_point_mass_is_d_times_w() -> None:
    m, d = 2.0, 0.5
    wind = Wind((3.0, -2.0, 1.0), 0.0, 10.0, None)
    pm = PointMass(PointMassParams(mass=m), Disturbance("wind", (0.2, 0.0, 0.0)),
                   (0.0, 0.0, -10.0), False, wind=wind, wind_drag=d)
    # At rest: Delta = (F_disturbance + D w)/m; the -Pi v drag is unchanged.
    assert pm.disturbance_accel() == pytest.approx(((0.2 + 1.5) / m, -1.0 / m, 0.5 / m),
                                                   abs=1e-15)
    pm.vel = (1.0, 0.0, 0.0)
    assert pm.disturbance_accel()[0] == pytest.approx((0.2 + 1.5) / m - 0.01, abs=1e-15)


def test_rigid_body_drag_acts_on_the_air_relative_velocity() -> None:
    """Hovering in a mean wind, the rigid body drifts until v = w (drag on v - w = 0)."""
    wind = Wind((1.5, -0.8, 0.0), 0.0, 10.0, None)
    rb = RigidBody(RigidBodyParams(), Disturbance(), (0.0, 0.0, -10.0), False, wind=wind)
    k, m = rb.p.drag, rb.mass
    assert rb.disturbance_accel() == pytest.approx((k * 1.5 / m, -k * 0.8 / m, 0.0), abs=1e-15)
    for _ in range(400):   # 8 s = 8 drag time constants m/k
        rb.advance(0.02, HOVER)
    assert rb.vel[0] == pytest.approx(1.5, abs=0.01)
    assert rb.vel[1] == pytest.approx(-0.8, abs=0.01)


def test_point_mass_without_wind_is_unchanged_by_the_wind_code() -> None:
    a = PointMass(PointMassParams(), Disturbance("paper"), (0.0, 0.0, -10.0), False)
    b = PointMass(PointMassParams(), Disturbance("paper"), (0.0, 0.0, -10.0), False,
                  wind=None, wind_drag=3.0)
    for _ in range(50):
        a.advance(0.02, HOVER)
        b.advance(0.02, HOVER)
    assert a.pos == b.pos and a.vel == b.vel


def test_gusts_move_the_point_mass_deterministically_per_seed() -> None:
    def fly(seed: int) -> tuple[float, float, float]:
        wind = Wind((4.0, 0.0, 0.0), 1.0, 10.0, random.Random(seed))
        pm = PointMass(PointMassParams(), Disturbance(), (0.0, 0.0, -10.0), False,
                       wind=wind, wind_drag=0.5)
        for _ in range(50):
            pm.advance(0.02, HOVER)
        return pm.vel
    assert fly(1) == fly(1)
    assert fly(1) != fly(2)


# -- determinism and independence in the vehicle ---------------------------------------------


def _vehicle(args: list[str], client: Client) -> Any:
    from fxsitl.vehicle import Vehicle
    return Vehicle(parse_config(["--connection", f"udpout:127.0.0.1:{client.port}",
                                 "--gcs", "none", *args]))


def _publish_errors(v: Any, steps: int) -> list[Any]:
    """The published-minus-true position/velocity the models add over ``steps`` periods."""
    out = []
    for k in range(steps):
        t = k * 0.02
        st = v.plant.state()
        v.est_errors.record(t, st.pos, st.vel)
        out.append(v.est_errors.add(t, *v.est_errors.truth(t, st.pos, st.vel)))
    return out


def test_enabling_one_model_never_shifts_another_models_draws(client: Client) -> None:
    base = ["--seed", "42", "--pos-noise", "0.1", "--pos-gm", "0.2,1"]
    plain = _vehicle(base, client)
    more = _vehicle(base + ["--gust", "2", "--wind", "3,0,0", "--vel-gm", "0.1,0.5",
                            "--pos-drift", "0.1"], client)
    try:
        # The white-noise stream and the link fault streams are where they always were.
        assert plain.noise_rng.getstate() == more.noise_rng.getstate()
        for a_, b_ in ((plain.offboard.link.out, more.offboard.link.out),
                       (plain.offboard.link.inb, more.offboard.link.inb)):
            assert a_.rng.getstate() == b_.rng.getstate()
        # The position Gauss-Markov draws are the same with gusts, drift and vel-GM on.
        a = [plain.est_errors.pos_gm.sample(k * 0.02) for k in range(20)]
        b = [more.est_errors.pos_gm.sample(k * 0.02) for k in range(20)]
        assert a == b
        assert plain.plant.wind is None and more.plant.wind is not None
    finally:
        plain.close()
        more.close()


def test_white_noise_draws_do_not_depend_on_the_new_options(client: Client) -> None:
    """Six white-noise draws per period from noise_rng, identical with gusts on or off."""
    seen: list[list[float]] = []
    for extra in ([], ["--gust", "1.5", "--wind", "2,2,0", "--est-delay", "0.1"]):
        v = _vehicle(["--seed", "9", "--pos-noise", "0.1", "--vel-noise", "0.1", *extra], client)
        try:
            before = v.noise_rng.getstate()
            rng = random.Random()
            rng.setstate(before)
            v._publish(0.0)
            draws = [rng.gauss(0.0, 0.1) for _ in range(6)]
            assert v.noise_rng.getstate() == rng.getstate()
            seen.append(draws)
        finally:
            v.close()
    assert seen[0] == seen[1]


def test_estimate_errors_are_deterministic_per_seed(client: Client) -> None:
    args = ["--pos-gm", "0.2,1", "--vel-gm", "0.1,0.5", "--pos-drift", "0.1",
            "--est-delay", "0.05"]
    runs = []
    for seed in ("3", "3", "4"):
        v = _vehicle(["--seed", seed, *args], client)
        try:
            runs.append(_publish_errors(v, 30))
        finally:
            v.close()
    assert runs[0] == runs[1]
    assert runs[0] != runs[2]


# -- command line ----------------------------------------------------------------------------


BAD = [
    ["--pos-gm", "0.1"], ["--pos-gm", "0.1,0"], ["--pos-gm", "-0.1,1"], ["--pos-gm", "nan,1"],
    ["--pos-gm", "0.1,1,2"], ["--vel-gm", "0.1,-1"], ["--vel-gm", "0.1,inf"],
    ["--pos-drift", "-1"], ["--pos-drift", "nan"], ["--est-delay", "-0.1"],
    ["--est-delay", "inf"], ["--wind", "1,2"], ["--wind", "1,2,nan"], ["--wind", "a,b,c"],
    ["--gust", "-1"], ["--gust", "inf"], ["--wind-drag", "-0.5"], ["--wind-drag", "nan"],
]


@pytest.mark.parametrize("args", BAD)
def test_bad_values_of_the_new_options_exit_2(args: list[str],
                                               capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        parse_config(args)
    assert e.value.code == 2
    assert "error" in capsys.readouterr().err


def test_new_options_parse_into_the_config_and_default_off() -> None:
    cfg = parse_config(["--pos-gm", "0.2,1.5", "--vel-gm", "0.05,0.3", "--pos-drift", "0.01",
                        "--est-delay", "0.08", "--wind", "3,-1,0.5", "--gust", "1.2",
                        "--wind-drag", "0.7"])
    assert cfg.pos_gm == (0.2, 1.5) and cfg.vel_gm == (0.05, 0.3)
    assert cfg.pos_drift == 0.01 and cfg.est_delay == 0.08
    assert cfg.wind == (3.0, -1.0, 0.5) and cfg.gust == 1.2 and cfg.wind_drag == 0.7
    assert parse_config(["--wind=-3,0,-1"]).wind == (-3.0, 0.0, -1.0)
    d = parse_config([])
    assert (d.pos_gm, d.vel_gm, d.pos_drift, d.est_delay, d.wind, d.gust, d.wind_drag) == (
        None, None, 0.0, 0.0, (0.0, 0.0, 0.0), 0.0, 0.5)


# -- end to end ------------------------------------------------------------------------------


Run = tuple[list[Any], list[dict]]


def _run_stubs(tmp_path: Path, runs: dict[str, list[str]]) -> dict[str, Run]:
    """Free-running stubs, 0.6 s sim each at 10x real time, started together (the start-up
    dominates): per name, the LOCAL_POSITION_NED messages seen and the truth rows."""
    started: list[tuple[str, Path, Client, Stub | None]] = []
    out: dict[str, Run] = {}
    try:
        for name in runs:
            started.append((name, tmp_path / f"{name}.csv", Client(), None))

        def start(item: tuple[str, Path, Client, Stub | None]) -> Stub:
            name, truth, c, _ = item
            return Stub(["--connection", f"udpout:127.0.0.1:{c.port}", "--gcs", "none",
                         "--duration", "0.6", "--speed", "10", "--truth", str(truth),
                         *runs[name]])

        with ThreadPoolExecutor(len(started)) as pool:
            futures = [pool.submit(start, item) for item in started]
        for i, fut in enumerate(futures):   # record every stub that started, then raise
            if fut.exception() is None:
                started[i] = (*started[i][:3], fut.result())
        for fut in futures:
            fut.result()
        msgs: dict[str, list[Any]] = {name: [] for name in runs}
        while any(st.proc.poll() is None for _, _, _, st in started if st is not None):
            for name, _, c, _ in started:
                msgs[name] += c.recv(0.01)
        for name, truth, c, stub in started:
            assert stub is not None
            msgs[name] += c.recv(0.2)
            rc = stub.wait(timeout=10)
            assert rc == 0, stub.stderr
            assert stub.summary is not None and stub.summary["exit_code"] == 0
            assert truth.read_text().splitlines()[0] == TRUTH_HEADER
            out[name] = ([m for m in msgs[name] if m.get_type() == "LOCAL_POSITION_NED"],
                         read_truth(truth))
    finally:
        for _, _, c, stub in started:
            if stub is not None:
                stub.kill()
            c.close()
    return out


def _errors(lpn: list[Any], truth: list[dict], shift: int = 0) -> list[tuple[float, ...]]:
    by_ms = {round(r["t"] * 1000): r for r in truth}
    out = []
    for m in lpn:
        r = by_ms[max(0, m.time_boot_ms - shift)]
        out.append((m.x - r["x"], m.y - r["y"], m.z - r["z"],
                    m.vx - r["vx"], m.vy - r["vy"], m.vz - r["vz"]))
    return out


def test_stub_gusts_move_the_truth_but_not_the_published_white_noise(tmp_path: Path) -> None:
    noise = ["--seed", "5", "--pos-noise", "0.05"]
    runs = _run_stubs(tmp_path, {"plain": noise, "gusty": noise + [
        "--wind", "4,0,0", "--gust", "1.5", "--wind-drag", "0.8"]})
    (lpn0, truth0), (lpn1, truth1) = runs["plain"], runs["gusty"]
    assert len(lpn0) >= 25 and len(lpn1) >= 25
    # Gusts changed the truth, not the published white noise (float32 + 6-decimal CSV).
    assert max(abs(a["vx"] - b["vx"]) for a, b in zip(truth0, truth1)) > 1e-3
    e0, e1 = _errors(lpn0, truth0), _errors(lpn1, truth1)
    n = min(len(e0), len(e1))
    assert n >= 25
    assert max(abs(a[i] - b[i]) for a, b in zip(e0[:n], e1[:n]) for i in range(3)) < 1e-4
    assert max(abs(a[0]) for a in e0) > 0.02


def test_stub_publishes_the_truth_of_t_minus_the_delay(tmp_path: Path) -> None:
    # A delay of 5 whole steps, all other errors off: published(t) = truth(t - 0.1).
    lpn2, truth2 = _run_stubs(tmp_path, {"delay": ["--est-delay", "0.1", "--wind", "2,1,0"]}
                              )["delay"]
    late = [m for m in lpn2 if m.time_boot_ms >= 100]
    assert max(abs(c) for e in _errors(late, truth2, shift=100) for c in e) < 1e-4
    assert max(abs(e[3]) for e in _errors(late, truth2)) > 1e-3
    # Before t = delay: the state at time 0.
    early = [m for m in lpn2 if m.time_boot_ms < 100]
    assert len(early) >= 4
    assert all((m.x, m.vx) == pytest.approx((truth2[0]["x"], truth2[0]["vx"]), abs=1e-5)
               for m in early)
    assert abs(truth2[4]["vx"] - truth2[0]["vx"]) > 1e-3


def test_stub_accepts_every_new_option_at_once(tmp_path: Path) -> None:
    lpn3, _ = _run_stubs(tmp_path, {"all": [
        "--pos-gm", "0.2,1", "--vel-gm", "0.1,0.5", "--pos-drift", "0.05", "--est-delay",
        "0.03", "--wind", "3,1,0", "--gust", "1", "--model", "rigidbody"]})["all"]
    assert len(lpn3) >= 25
    assert all(math.isfinite(v) for m in lpn3 for v in (m.x, m.y, m.z, m.vx, m.vy, m.vz))
