"""The real-autopilot bench's scoring and reference, checked on synthetic runs and on flights
recorded on real ArduCopter SITL (tests/fixtures/real-sitl)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

from autopilots import score
from autopilots.common import Reference
from autopilots.score import Series, geodetic_to_ned, score_dir, score_run
from autopilots.traces import write_trace
from autopilots.common import excitation

FIXTURES = Path(__file__).resolve().parents[2] / "tests" / "fixtures" / "real-sitl"


def _write(path: Path, header: list[str], rows: list[list[float]]) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)


def _synthetic_run(tmp_path: Path, offset: tuple[float, float, float], lag_s: float = 0.0) -> Path:
    """A run whose truth is the reference shifted by ``offset``, the estimate the truth plus
    2 cm north, sampled at 50 Hz; boot time = wall - 1000."""
    ref = Reference("figure8", 2.0, 20.0)
    flight, truth, est = [], [], []
    for k in range(0, 50 * 30):
        t = k / 50.0
        wall = 1000.0 + t
        p, _, a = ref.at(t, (0.0, 0.0, -10.0))
        flight.append([t, wall - 1000.0, *p, *a])
        q, _, _ = ref.at(t - lag_s, (0.0, 0.0, -10.0))
        tp = [q[i] + offset[i] for i in range(3)]
        truth.append([wall, wall - 1000.0, *tp, 0, 0, 0])
        est.append([wall, wall - 1000.0, tp[0] + 0.02, tp[1], tp[2], 0, 0, 0])
    _write(tmp_path / "flight.csv", ["t", "t_vehicle", "pd_x", "pd_y", "pd_z", "u_x", "u_y", "u_z"], flight)
    _write(tmp_path / "truth.csv", ["wall", "t_boot", "n", "e", "d", "vn", "ve", "vd"], truth)
    _write(tmp_path / "estimate.csv", ["wall", "t_boot", "x", "y", "z", "vx", "vy", "vz"], est)
    return tmp_path


def test_a_constant_offset_scores_as_its_length(tmp_path: Path) -> None:
    run = _synthetic_run(tmp_path, (0.03, -0.04, 0.0))
    s = score_dir(run, (6.0, 25.0))
    assert s.true_rms == pytest.approx(0.05, abs=1e-6)
    assert s.true_max == pytest.approx(0.05, abs=1e-6)
    assert s.est_err_rms == pytest.approx(0.02, abs=1e-6)
    assert s.samples == 19 * 50 + 1


def test_a_late_vehicle_is_scored_by_where_it_truly_is(tmp_path: Path) -> None:
    # 0.2 s behind on a path at up to ~0.9 m/s: the error is of order 0.1 m, not 0.
    s = score_dir(_synthetic_run(tmp_path, (0.0, 0.0, 0.0), lag_s=0.2), (6.0, 25.0))
    assert 0.08 < s.true_rms < 0.2


def test_the_window_must_meet_the_truth(tmp_path: Path) -> None:
    run = _synthetic_run(tmp_path, (0.0, 0.0, 0.0))
    with pytest.raises(score.ScoreError):
        score_dir(run, (40.0, 60.0))


def test_series_interpolates_and_refuses_gaps() -> None:
    s = Series.build([(0.0, (0.0,)), (1.0, (2.0,)), (0.5, (1.0,)), (3.0, (5.0,))])
    assert s.at(0.25) == (0.5,)
    assert s.at(2.0) is None  # across a 2 s gap
    assert s.at(-1.0) is None


def test_geodetic_projection_matches_ardupilot_scaling() -> None:
    origin = (-353632610.0, 1491652299.0, 584.0)
    n, e, d = geodetic_to_ned(-353632610.0 + 1000, 1491652299.0 + 1000, 594.0, origin)
    assert n == pytest.approx(11.1319, abs=1e-3)
    assert e == pytest.approx(11.1319 * math.cos(math.radians(-35.3632610)), abs=1e-3)
    assert d == pytest.approx(-10.0)


def test_highpass_power_sees_an_oscillation_and_not_a_slow_path() -> None:
    dt = 0.02
    slow = [math.sin(2 * math.pi * 0.05 * k * dt) for k in range(2000)]
    fast = [math.sin(2 * math.pi * 1.2 * k * dt) for k in range(2000)]
    assert score._highpass_power(slow, dt) < 0.01
    assert score._highpass_power(fast, dt) == pytest.approx(0.5, rel=0.1)


@pytest.mark.parametrize(
    "flight, measured",
    [
        # The true RMS the original bench measured on these flights (its own script).
        ("ardupilot-figure8-kfadp-limjerk4", 0.050),
        ("ardupilot-figure8-pid", 0.094),
    ],
)
def test_recorded_real_flights_score_as_measured_when_flown(flight: str, measured: float) -> None:
    s = score_dir(FIXTURES / flight, (6.0, 40.0))
    assert s.true_rms == pytest.approx(measured, rel=0.12)
    # The estimate's own error is the floor, and well below the tracking error here.
    assert 0.01 < s.est_err_rms < s.true_rms
    assert s.samples > 1600


def test_the_harness_reference_is_the_one_fxtrack_flew() -> None:
    """fxtrack's logged reference on the real flight equals the harness's figure-8 from the
    same start point, on the vehicle's clock (so the autopilot's own controller is handed the
    same path). fxtrack holds its hover point first, then starts the figure from its estimate."""
    ref = Reference("figure8", 2.0, 20.0, blend=2.0)
    rows = list(csv.DictReader((FIXTURES / "ardupilot-figure8-pid" / "flight.csv").open()))
    hold = float(rows[0]["pd_x"])
    start = next(i for i, r in enumerate(rows) if float(r["pd_x"]) != hold)
    origin = tuple(float(rows[start][f"pd_{c}"]) for c in "xyz")
    t0 = float(rows[start]["t_vehicle"])
    worst = 0.0
    for r in rows[start::5]:
        p, _, _ = ref.at(float(r["t_vehicle"]) - t0, origin)
        worst = max(worst, max(abs(p[i] - float(r[f"pd_{c}"])) for i, c in enumerate("xyz")))
    assert worst < 2e-4  # the log's 4 decimals


def test_a_trace_joins_command_target_and_true_acceleration(tmp_path: Path) -> None:
    cmd, target, truth = [], [], []
    for k in range(500):
        t = k / 50.0
        u = excitation("step", t)
        cmd.append([1000.0 + t, t, t, u, 0.0, 0.0])
        target.append([1000.0 + t, t, 0, 0, 0, 0, 0, 0, 0, u, 0.0, 0.0])
        truth.append([1000.0 + t, t, 0, 0, 0, 0.5 * t, 0.0, 0.0])  # 0.5 m/s^2 north
    _write(tmp_path / "command.csv", ["wall", "t_boot", "t", "cmd_x", "cmd_y", "cmd_z"], cmd)
    _write(tmp_path / "ptarget.csv", ["wall", "t_boot", "type_mask", "x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz"], target)
    _write(tmp_path / "truth.csv", ["wall", "t_boot", "n", "e", "d", "vn", "ve", "vd"], truth)
    n = write_trace(tmp_path, tmp_path / "trace.csv")
    rows = list(csv.DictReader((tmp_path / "trace.csv").open()))
    assert n == len(rows) > 450
    assert all(float(r["applied_x"]) == pytest.approx(0.5, abs=1e-6) for r in rows)
    # Without the autopilot's dataflash log there is no shaped target (POSITION_TARGET
    # only echoes the command).
    assert all(r["target_x"] == "" for r in rows)


def test_the_step_excitation_ends_where_it_started() -> None:
    dt = 0.001
    v = p = 0.0
    for k in range(int(9.0 / dt)):
        v += excitation("step", k * dt) * dt
        p += v * dt
    assert abs(v) < 1e-2 and abs(p) < 0.05


def test_an_oscillating_vehicle_shows_in_the_true_acceleration_power(tmp_path: Path) -> None:
    calm = score_dir(_synthetic_run(tmp_path, (0.0, 0.0, 0.0)), (6.0, 25.0))
    # The synthetic truth velocity is 0: no power at all.
    assert calm.accel_hf_power == pytest.approx(0.0, abs=1e-12)
    rows = list(csv.DictReader((tmp_path / "truth.csv").open()))
    for r in rows:
        t = float(r["wall"]) - 1000.0
        r["vn"] = str(0.1 * math.sin(2 * math.pi * 1.2 * t))  # +-0.75 m/s^2 at 1.2 Hz
    _write(tmp_path / "truth.csv", list(rows[0].keys()), [list(r.values()) for r in rows])
    shaky = score_dir(tmp_path, (6.0, 25.0))
    w = 2 * math.pi * 1.2
    assert shaky.accel_hf_power == pytest.approx((0.1 * w) ** 2 / 2, rel=0.1)


def test_the_chart_draws_one_bar_per_flight_scaled_to_its_error() -> None:
    import xml.dom.minidom

    from autopilots.chart import chart

    rows = [
        {"cell": "gentle", "controller": c, "true_rms": v, "est_err_rms": 0.02}
        for c, v in (("own", 0.08), ("default", 0.04), ("pid", 0.09))
    ]
    svg = xml.dom.minidom.parseString(chart([("ArduCopter", rows)]))
    bars = [r for r in svg.getElementsByTagName("rect") if r.getAttribute("fill") in ("#8c8c8c", "#1f77b4", "#ff7f0e") and r.getAttribute("width") != "12"]
    assert len(bars) == 3
    h = [float(b.getAttribute("height")) for b in bars]
    assert h[0] / h[1] == pytest.approx(2.0, rel=1e-3)  # 0.08 against 0.04


def test_the_estimate_error_is_estimate_minus_truth_at_each_estimate(tmp_path: Path) -> None:
    """``autopilots.esterror``: the rows ``fxtrack sim --est-error`` replays are the estimate
    minus the truth interpolated at the estimate's receive time, from its first estimate on;
    truth without velocities is refused."""
    from autopilots import esterror

    with (tmp_path / "truth.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["wall", "t_boot", "n", "e", "d", "vn", "ve", "vd"])
        for k in range(0, 101):
            t = 100.0 + 0.1 * k
            w.writerow([t, t, 1.0 * (t - 100.0), 0.0, -5.0, 1.0, 0.0, 0.0])
    with (tmp_path / "estimate.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["wall", "t_boot", "x", "y", "z", "vx", "vy", "vz"])
        for k in range(0, 40):
            t = 100.05 + 0.2 * k
            # 0.1 m ahead on x, velocity 0.25 m/s too fast.
            w.writerow([t, t, (t - 100.0) + 0.1, 0.0, -5.0, 1.25, 0.0, 0.0])
    rows = esterror.estimate_error(tmp_path)
    assert rows[0][0] == 0.0 and len(rows) == 40
    for r in rows:
        assert r[1] == pytest.approx(0.1, abs=1e-9)
        assert r[4] == pytest.approx(0.25, abs=1e-9)
        assert r[2] == r[3] == r[5] == r[6] == 0.0
    out = tmp_path / "err.csv"
    esterror.write(rows, out)
    assert out.read_text().splitlines()[0] == ",".join(esterror.COLUMNS)
    assert esterror.main([str(tmp_path), str(out), "--start", "2", "--end", "4"]) == 0
    assert len(out.read_text().splitlines()) == 1 + 11  # 2.0, 2.2, ..., 4.0 s
    with (tmp_path / "truth.csv").open("w", newline="") as f:
        csv.writer(f).writerows([["wall", "t_boot", "n", "e", "d"], [100.0, 100.0, 0, 0, 0]])
    assert esterror.main([str(tmp_path), str(out)]) == 2
