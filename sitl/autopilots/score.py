"""Scores a flight against a real autopilot SITL by the vehicle's TRUE position.

Pure (no pymavlink, no sockets): it reads the CSV files a real-SITL run leaves behind and
compares the simulator's ground truth with the reference the controller was flying.

Files of a run (all times: ``wall`` = receive time in s since the epoch, ``t_boot`` = the
autopilot's time_boot_ms / 1000):

- ``flight.csv``: the reference and what was commanded. fxtrack's own flight log (columns
  ``t``, ``t_vehicle``, ``pd_x..``, ``u_x..``) or, for the autopilot's own controller, the
  harness's setpoint log with the same columns (``u_*`` then holds the acceleration
  feed-forward sent).
- ``truth.csv``: ``wall, t_boot, n, e, d`` the simulator's true position in the local NED frame
  of the autopilot's EKF origin (ArduPilot SIM_STATE, PX4 SIH HIL_STATE_QUATERNION), or
  ``wall, lat_e7, lon_e7, alt_m`` with the origin in ``origin.json`` (``lat_e7``, ``lon_e7``,
  ``alt_m``).
- ``estimate.csv``: ``wall, t_boot, x, y, z, vx, vy, vz``: LOCAL_POSITION_NED, the estimate
  the controller flies on.
- ``attitude.csv`` (optional): ``wall, t_boot, roll, pitch, yaw`` in rad.

The score of a run, over a window of the flight time ``t`` (tracking starts at ``t = 0``):
true RMS and max of ``|p_true - p_d|`` (horizontal and 3-D), the estimate's own error
``|p_est - p_true|`` (the floor no controller flying on that estimate can beat), the tracking
error as the controller saw it, tilt RMS and max, and the power of the commanded acceleration
above 0.5 Hz (an oscillation shows up there first).
"""

from __future__ import annotations

import bisect
import csv
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Iterable, Sequence

#: ArduPilot's LOCATION_SCALING_FACTOR: metres per 1e-7 degree of latitude.
SCALE_E7 = 0.011131884502145034


class ScoreError(Exception):
    """A run's files cannot be scored (missing, empty, or not covering the window)."""


@dataclass(frozen=True)
class Series:
    """Samples ``values[i]`` (a tuple per sample) at strictly increasing times ``t[i]``."""

    t: list[float]
    values: list[tuple[float, ...]]

    @staticmethod
    def build(rows: Iterable[tuple[float, tuple[float, ...]]]) -> "Series":
        """Sorts by time and drops repeated stamps (the later sample wins)."""
        by_t: dict[float, tuple[float, ...]] = {}
        for t, v in rows:
            if math.isfinite(t) and all(math.isfinite(x) for x in v):
                by_t[t] = v
        ts = sorted(by_t)
        return Series(ts, [by_t[t] for t in ts])

    def at(self, t: float) -> tuple[float, ...] | None:
        """Linear interpolation at ``t``; None outside the samples or across a gap > 0.5 s."""
        i = bisect.bisect_left(self.t, t)
        if i < len(self.t) and self.t[i] == t:
            return self.values[i]
        if i == 0 or i >= len(self.t):
            return None
        t0, t1 = self.t[i - 1], self.t[i]
        if t1 - t0 > 0.5:
            return None
        w = (t - t0) / (t1 - t0)
        a, b = self.values[i - 1], self.values[i]
        return tuple(x + w * (y - x) for x, y in zip(a, b))


def read_csv(path: Path) -> list[dict[str, str]]:
    """The rows of a CSV file with a header; ScoreError if it is missing or empty."""
    if not path.is_file():
        raise ScoreError(f"{path}: missing")
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ScoreError(f"{path}: no rows")
    return rows


def _f(row: dict[str, str], key: str) -> float:
    v = row.get(key, "")
    return float(v) if v not in ("", None) else math.nan


def geodetic_to_ned(
    lat_e7: float, lon_e7: float, alt_m: float, origin: tuple[float, float, float]
) -> tuple[float, float, float]:
    """Flat-earth NED of a WGS84 point (1e-7 deg, 1e-7 deg, m AMSL) from ``origin`` (same
    units), as ArduPilot's Location::get_distance_NED computes it."""
    lat0, lon0, alt0 = origin
    lon_scale = max(math.cos(math.radians((lat0 + lat_e7) * 0.5e-7)), 0.01)
    return (
        (lat_e7 - lat0) * SCALE_E7,
        (lon_e7 - lon0) * SCALE_E7 * lon_scale,
        -(alt_m - alt0),
    )


def boot_to_wall(estimate_rows: Sequence[dict[str, str]]) -> Series:
    """The mapping from the autopilot's boot time to receive time, from rows that carry both."""
    return Series.build((_f(r, "t_boot"), (_f(r, "wall"),)) for r in estimate_rows)


def _highpass_power(x: Sequence[float], dt: float, fc: float = 0.5) -> float:
    """Mean square of ``x`` after a 2nd-order Butterworth high-pass at ``fc`` Hz (bilinear)."""
    if len(x) < 8 or dt <= 0.0:
        return math.nan
    k = math.tan(math.pi * fc * dt)
    q = math.sqrt(2.0)
    norm = 1.0 / (1.0 + q * k + k * k)
    b0, b1, b2 = norm, -2.0 * norm, norm
    a1, a2 = 2.0 * (k * k - 1.0) * norm, (1.0 - q * k + k * k) * norm
    x1 = x2 = y1 = y2 = 0.0
    out = []
    for v in x:
        y = b0 * v + b1 * x1 + b2 * x2 - a1 * y1 - a2 * y2
        x2, x1, y2, y1 = x1, v, y1, y
        out.append(y)
    tail = out[len(out) // 10 :]  # the filter's start-up transient left out
    return sum(y * y for y in tail) / len(tail)


@dataclass(frozen=True)
class Score:
    """The figures of one run over its window (m, deg, (m/s^2)^2)."""

    window: tuple[float, float]
    samples: int
    true_rms: float
    true_max: float
    true_rms_xy: float
    est_err_rms: float
    seen_rms: float
    tilt_rms_deg: float
    tilt_max_deg: float
    accel_hf_power: float
    cmd_hf_power: float

    def as_dict(self) -> dict[str, object]:
        """Plain values for JSON."""
        return asdict(self)


def score_run(
    flight: Sequence[dict[str, str]],
    truth: Series,
    estimate: Series,
    attitude: Series | None,
    boot_wall: Series,
    window: tuple[float, float],
    truth_vel: Series | None = None,
) -> Score:
    """Scores a run; ``truth``, ``estimate``, ``attitude`` and ``truth_vel`` (the true NED
    velocity) are stamped in wall time (NED metres, rad, m/s), ``flight`` rows in the
    vehicle's boot time (``t_vehicle``). ``accel_hf_power`` is the power above 0.5 Hz of the
    vehicle's true horizontal acceleration (the same measure whoever commands it),
    ``cmd_hf_power`` that of the commanded acceleration in the flight log."""
    lo, hi = window
    err2: list[float] = []
    err2_xy: list[float] = []
    est2: list[float] = []
    seen2: list[float] = []
    tilts: list[float] = []
    walls: list[float] = []
    u: list[list[float]] = [[], [], []]
    t_prev = None
    dts: list[float] = []
    for r in flight:
        t = _f(r, "t")
        if not (lo <= t <= hi):
            continue
        wall = boot_wall.at(_f(r, "t_vehicle"))
        if wall is None:
            continue
        p_true = truth.at(wall[0])
        if p_true is None:
            continue
        pd = (_f(r, "pd_x"), _f(r, "pd_y"), _f(r, "pd_z"))
        if not all(math.isfinite(v) for v in pd):
            continue
        walls.append(wall[0])
        d = [a - b for a, b in zip(p_true, pd)]
        err2.append(sum(x * x for x in d))
        err2_xy.append(d[0] * d[0] + d[1] * d[1])
        p_est = estimate.at(wall[0])
        if p_est is not None:
            e = [a - b for a, b in zip(p_est[:3], p_true)]
            est2.append(sum(x * x for x in e))
            s = [a - b for a, b in zip(p_est[:3], pd)]
            seen2.append(sum(x * x for x in s))
        if attitude is not None:
            att = attitude.at(wall[0])
            if att is not None:
                c = math.cos(att[0]) * math.cos(att[1])
                tilts.append(math.degrees(math.acos(max(-1.0, min(1.0, c)))))
        ux = [_f(r, k) for k in ("u_x", "u_y", "u_z")]
        if all(math.isfinite(v) for v in ux):
            for i in range(3):
                u[i].append(ux[i])
            if t_prev is not None:
                dts.append(t - t_prev)
            t_prev = t
    if len(err2) < 10:
        raise ScoreError(
            f"only {len(err2)} samples of the reference meet the truth in the window {lo}-{hi} s"
        )

    def rms(v: list[float]) -> float:
        return math.sqrt(sum(v) / len(v)) if v else math.nan

    dt = sorted(dts)[len(dts) // 2] if dts else 0.0
    hf_cmd = sum(_highpass_power(u[i], dt) for i in range(2)) if u[0] else math.nan
    hf = _true_accel_hf(truth_vel, walls[0], walls[-1]) if truth_vel is not None else math.nan
    return Score(
        window=window,
        samples=len(err2),
        true_rms=rms(err2),
        true_max=math.sqrt(max(err2)),
        true_rms_xy=rms(err2_xy),
        est_err_rms=rms(est2),
        seen_rms=rms(seen2),
        tilt_rms_deg=rms([x * x for x in tilts]),
        tilt_max_deg=max(tilts) if tilts else math.nan,
        accel_hf_power=hf,
        cmd_hf_power=hf_cmd,
    )


def _true_accel_hf(vel: Series, lo: float, hi: float, rate: float = 50.0) -> float:
    """High-pass power of the true horizontal acceleration over ``[lo, hi]`` (wall time):
    the velocity resampled at ``rate`` Hz and differenced."""
    n = int((hi - lo) * rate)
    samples = [vel.at(lo + k / rate) for k in range(n)]
    if any(v is None for v in samples) or n < 20:
        return math.nan
    acc = [[(b[i] - a[i]) * rate for a, b in zip(samples, samples[1:])] for i in range(2)]
    return sum(_highpass_power(acc[i], 1.0 / rate) for i in range(2))


def load_truth(rows: Sequence[dict[str, str]], origin: tuple[float, float, float] | None) -> Series:
    """Truth rows in either form: ``n, e, d`` already local, or ``lat_e7, lon_e7, alt_m``
    (converted from ``origin``, or from the first row when no origin is known)."""
    if "n" in rows[0]:
        return Series.build(
            (_f(r, "wall"), (_f(r, "n"), _f(r, "e"), _f(r, "d"))) for r in rows
        )
    if origin is None:
        first = rows[0]
        origin = (_f(first, "lat_e7"), _f(first, "lon_e7"), _f(first, "alt_m"))
    return Series.build(
        (_f(r, "wall"), geodetic_to_ned(_f(r, "lat_e7"), _f(r, "lon_e7"), _f(r, "alt_m"), origin))
        for r in rows
    )


def score_dir(run: Path, window: tuple[float, float], flight_name: str = "flight.csv") -> Score:
    """Scores the files a run left in ``run``."""
    flight = read_csv(run / flight_name)
    est_rows = read_csv(run / "estimate.csv")
    origin = None
    if (run / "origin.json").is_file():
        o = json.loads((run / "origin.json").read_text())
        origin = (float(o["lat_e7"]), float(o["lon_e7"]), float(o["alt_m"]))
    truth = load_truth(read_csv(run / "truth.csv"), origin)
    estimate = Series.build(
        (_f(r, "wall"), (_f(r, "x"), _f(r, "y"), _f(r, "z"))) for r in est_rows
    )
    truth_rows = read_csv(run / "truth.csv")
    truth_vel = Series.build(
        (_f(r, "wall"), (_f(r, "vn"), _f(r, "ve"))) for r in truth_rows
    ) if "vn" in truth_rows[0] else None
    att_path = run / "attitude.csv"
    attitude = None
    if att_path.is_file():
        attitude = Series.build(
            (_f(r, "wall"), (_f(r, "roll"), _f(r, "pitch"))) for r in read_csv(att_path)
        )
    return score_run(flight, truth, estimate, attitude, boot_to_wall(est_rows), window, truth_vel)
