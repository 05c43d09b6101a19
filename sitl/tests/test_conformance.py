"""Conformance of the stub's personalities with real autopilots (issue 22).

Each trace in ``TRACES`` is a recording from a real autopilot in the format of
tests/fixtures/real-traces/ (``t,cmd_x,cmd_y,cmd_z,target_x,target_y,target_z,applied_x,
applied_y,applied_z``, NED m/s^2; every row has the command in force at ``t``, the target and
applied columns may be empty on rows where the autopilot logged nothing). The recorded
commands are replayed through the stub's personality on the point mass, exactly as the stub's
main loop runs them (setpoint, tick, control, physics advance per estimate period), and the
stub's shaped target and applied acceleration are compared to the autopilot's own, after a
warm-up, as the RMS of the error over the RMS of the real signal:

* ``target``: ArduCopter's jerk-limited desired acceleration (dataflash PSCN/PSCE ``DA*``)
  against the stub's ``ArduCopter.shaped_accel()``; horizontal (x, y together) and vertical.
* ``applied``: the achieved horizontal acceleration (PSCN/PSCE ``A*``) against the point
  mass's applied acceleration (the personality's attitude response, ATC_INPUT_TC).
  The vertical achieved acceleration is not compared: the vertical commands of these flights
  are tiny (RMS 0.004-0.035 m/s^2) and ArduCopter's logged AD is dominated by its
  altitude loop's noise (RMS of TAD - AD about 0.9 of TAD).

A trace is one ``Trace`` line; the lead's step and chirp recordings of tests/fixtures/
real-traces/ are added the same way. A stub that flies the command without ArduCopter's
jerk limit (an idealised vehicle) misses the tolerances; ``test_an_idealised_stub_fails``
proves that the comparison can fail.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import pytest

from fxsitl.ardupilot import ArduCopter
from fxsitl.autopilot import Autopilot, Estimate, SetpointMsg, StartState
from fxsitl.dynamics import G, Plant, limit_accel
from fxsitl.vehicle import Config, build_autopilot, build_plant

FIXTURES = Path(__file__).resolve().parents[2] / "tests" / "fixtures"

#: SET_POSITION_TARGET_LOCAL_NED type mask: acceleration only, yaw and yaw rate ignored.
ACCEL_ONLY_MASK = 0b110000111111
FRAME_LOCAL_NED = 1


@dataclass(frozen=True)
class Trace:
    """One recorded trace and what the stub must match on it.

    ``path`` under tests/fixtures; ``autopilot`` the personality (``ardupilot`` or ``px4``);
    ``params`` set on the personality before the replay (as the real flight had them);
    ``target_tol`` / ``applied_tol``: largest RMS error as a fraction of the real signal's
    RMS; ``warmup`` s of the trace left out of the comparison (the stub starts from rest).
    """

    path: str
    autopilot: str
    params: dict[str, float] = field(default_factory=dict)
    target_tol: float = 0.05
    applied_tol: float = 0.15
    warmup: float = 3.0


#: The recorded traces. Measured on the traces below (the stub at this commit): target
#: horizontal 0.5 % (c) and 1.0 % (a), vertical 1.4 % (a; c's vertical target is 1 mm/s^2 RMS
#: and passes on the absolute bound); applied horizontal 9.4 % (c) and 14.5 % (a). The
#: applied error is mostly the attitude response's shape: a single 0.15 s lag fits
#: ArduCopter's PSCN.AN to 10-14 % at best (no delay, no second pole does better).
TRACES = [
    # ArduCopter SITL, fxtrack flight default (oscillating, commanded jerk up to 17 m/s^3).
    Trace("real-ardupilot/trace-a.csv", "ardupilot", {"GUID_OPTIONS": 48}),
    # ArduCopter SITL, fxtrack pid (gentle figure-8 with command noise).
    Trace("real-ardupilot/trace-c.csv", "ardupilot", {"GUID_OPTIONS": 48}),
    # Steps and chirps through GUIDED recorded by sitl/autopilots (bench --traces). Looser:
    # the target comes from the dataflash log on the boot clock, matched to commands stamped
    # with the last boot time the harness heard (up to a 20 ms offset; measured 3.5-3.8 % on
    # the steps, 7-8 % on the chirps, 7 % vertical), and the applied acceleration is the
    # central difference of SIM_STATE's 50 Hz true velocity, not ArduCopter's own estimate
    # (18-25 % horizontal). The vertical traces leave the horizontal axes unexcited: their
    # applied horizontal acceleration is that difference's noise, not compared.
    *(
        Trace(f"real-traces/ardupilot/{sig}-{ax}.csv", "ardupilot", {"GUID_OPTIONS": 48},
              target_tol=0.10, applied_tol=0.30 if ax != "z" else math.inf, warmup=0.5)
        for sig in ("step", "chirp")
        for ax in "xyz"
    ),
]


@dataclass
class Row:
    """One trace row: time, command, and the real target and applied acceleration (None
    where not logged)."""

    t: float
    cmd: tuple[float, float, float]
    target: tuple[float, float, float] | None
    applied: tuple[float, float, float] | None


def read_trace(path: Path) -> list[Row]:
    """Parse a trace CSV (header checked)."""
    want = ["t", "cmd_x", "cmd_y", "cmd_z", "target_x", "target_y", "target_z", "applied_x",
            "applied_y", "applied_z"]
    rows: list[Row] = []
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        assert header == want, f"{path}: header {header}, expected {want}"

        def vec(cells: list[str]) -> tuple[float, float, float] | None:
            if all(c == "" for c in cells):
                return None
            x, y, z = (float(c) for c in cells)
            return (x, y, z)

        for r in reader:
            cmd = vec(r[1:4])
            assert cmd is not None, f"{path}: a row without a command"
            rows.append(Row(float(r[0]), cmd, vec(r[4:7]), vec(r[7:10])))
    assert rows, f"{path}: no rows"
    return rows


@dataclass
class Replay:
    """The stub's response at the end of each estimate period: time, target, applied."""

    t: list[float]
    target: list[tuple[float, float, float]]
    applied: list[tuple[float, float, float]]

    def at(self, which: str, t: float) -> tuple[float, float, float]:
        """Linear interpolation of ``target`` or ``applied`` at ``t``."""
        series = self.target if which == "target" else self.applied
        import bisect
        i = bisect.bisect_right(self.t, t)
        if i <= 0:
            return series[0]
        if i >= len(self.t):
            return series[-1]
        t0, t1 = self.t[i - 1], self.t[i]
        w = (t - t0) / (t1 - t0)
        a, b = series[i - 1], series[i]
        return (a[0] + w * (b[0] - a[0]), a[1] + w * (b[1] - a[1]), a[2] + w * (b[2] - a[2]))


def _estimate(plant: Plant, ap: Autopilot) -> Estimate:
    st = plant.state()
    a = plant.applied_accel(ap.last_cmd)
    d = plant.disturbance_accel()
    return Estimate(st.pos, st.vel, (a[0] + d[0], a[1] + d[1], a[2] + d[2]), st.euler[2],
                    st.on_ground)


def replay(rows: list[Row], autopilot: str, params: dict[str, float], period: float = 0.02,
           tweak: Callable[[Autopilot], None] | None = None) -> Replay:
    """Fly the trace's commands through the stub's ``autopilot`` personality on the point mass
    (the stub's defaults), one estimate period at a time, the grid aligned to the first
    command; each period takes the latest command at or before its start."""
    cfg = Config(autopilot=autopilot, model="pointmass",
                 start=StartState("airborne", (0.0, 0.0, -10.0)))
    plant = build_plant(cfg)
    ap = build_autopilot(cfg)
    for name, value in params.items():
        assert ap.params.set(name, value), f"{autopilot}: parameter {name} refused"
    if tweak is not None:
        tweak(ap)
    t0 = rows[0].t
    est = _estimate(plant, ap)
    ap.set_mode("GUIDED" if autopilot == "ardupilot" else "OFFBOARD", t0, est, "command")
    out = Replay([], [], [])
    i = 0
    n = int(math.floor((rows[-1].t - t0) / period))
    for k in range(n):
        now = t0 + k * period
        while i + 1 < len(rows) and rows[i + 1].t <= now + 1e-9:
            i += 1
        est = _estimate(plant, ap)
        msg = SetpointMsg(1, 1, FRAME_LOCAL_NED, ACCEL_ONLY_MASK, (0.0, 0.0, 0.0),
                          (0.0, 0.0, 0.0), rows[i].cmd, 0.0, 0.0)
        result, why = ap.handle_setpoint(msg, now, est)
        assert result == "accepted", f"setpoint {result}: {why}"
        ap.tick(now, est)
        cmd = ap.control(now, est, period)
        plant.advance(period, cmd)
        if isinstance(ap, ArduCopter):
            shaped = ap.shaped_accel()
            assert shaped is not None, "the acceleration-only path is not flying"
            target = shaped
        else:
            target = limit_accel(ap.last_accel_setpoint(), plant.p.limits)  # type: ignore[attr-defined]
        out.t.append(now + period)
        out.target.append(target)
        out.applied.append(plant.applied_accel(cmd))
    return out


@dataclass(frozen=True)
class Errors:
    """Relative RMS errors (error RMS / real signal RMS) and the real signals' RMS."""

    target_xy: float
    target_z: float
    applied_xy: float
    signal_xy: float
    signal_z: float


def compare(rows: list[Row], rep: Replay, warmup: float) -> Errors:
    """The stub's replay against the real autopilot's logged target and applied acceleration
    on the logged rows after ``warmup`` s."""
    start = rows[0].t + warmup
    sums = {"txy": [0.0, 0.0], "tz": [0.0, 0.0], "axy": [0.0, 0.0]}
    count = 0
    for r in rows:
        if r.t < start or r.t > rep.t[-1]:
            continue
        if r.target is not None:
            s = rep.at("target", r.t)
            sums["txy"][0] += (s[0] - r.target[0]) ** 2 + (s[1] - r.target[1]) ** 2
            sums["txy"][1] += r.target[0] ** 2 + r.target[1] ** 2
            sums["tz"][0] += (s[2] - r.target[2]) ** 2
            sums["tz"][1] += r.target[2] ** 2
            count += 1
        if r.applied is not None:
            s = rep.at("applied", r.t)
            sums["axy"][0] += (s[0] - r.applied[0]) ** 2 + (s[1] - r.applied[1]) ** 2
            sums["axy"][1] += r.applied[0] ** 2 + r.applied[1] ** 2
    assert count >= 50, f"only {count} logged samples to compare"

    def rel(k: str) -> float:
        e, s = sums[k]
        if s == 0.0:
            # An axis the trace does not excite (a step on x has no vertical target): the
            # stub must stay within 1 cm/s^2 RMS of that zero.
            return 0.0 if e / count < 1e-4 else math.inf
        return math.sqrt(e / s)

    return Errors(rel("txy"), rel("tz"), rel("axy"), math.sqrt(sums["txy"][1] / (2 * count)),
                  math.sqrt(sums["tz"][1] / count))


@pytest.mark.parametrize("trace", TRACES, ids=[t.path for t in TRACES])
def test_stub_matches_the_real_autopilot(trace: Trace) -> None:
    """The recorded commands through the stub: target and applied acceleration within the
    trace's tolerances of the real autopilot's."""
    rows = read_trace(FIXTURES / trace.path)
    err = compare(rows, replay(rows, trace.autopilot, trace.params), trace.warmup)
    print(f"{trace.path}: {err}")
    assert err.target_xy <= trace.target_tol, err
    # A vertical target of a few mm/s^2 is compared absolutely (RMS 1 cm/s^2 or less).
    assert err.target_z <= trace.target_tol or err.target_z * err.signal_z < 0.01, err
    assert err.applied_xy <= trace.applied_tol, err


def test_an_idealised_stub_fails() -> None:
    """Without ArduCopter's jerk limit and attitude lag (the command flown as it comes) the
    stub misses the tolerances on the real trace: the conformance test can fail."""
    trace = TRACES[0]
    rows = read_trace(FIXTURES / trace.path)

    def idealise(ap: Autopilot) -> None:
        real = ap.param  # type: ignore[attr-defined]
        ap.param = lambda name: 1e9 if name.startswith("PSC_JERK") else (  # type: ignore[attr-defined]
            0.0 if name == "ATC_INPUT_TC" else real(name))

    err = compare(rows, replay(rows, trace.autopilot, trace.params, tweak=idealise),
                  trace.warmup)
    assert err.target_xy > 3 * trace.target_tol, err
    assert err.applied_xy > trace.applied_tol, err


def test_px4_point_mass_answers_about_0_15_s_late() -> None:
    """PX4 personality on the point mass: a horizontal acceleration step reaches 63 % of its
    size 0.12-0.2 s later (PX4 SIH measured about 0.15 s), and a step beyond the tilt limit
    settles at g tan(MPC_TILTMAX_AIR)."""
    rows = [Row(0.0, (0.0, 0.0, 0.0), None, None), Row(0.5, (1.0, 0.0, 0.0), None, None),
            Row(3.0, (1.0, 0.0, 0.0), None, None)]
    rep = replay(rows, "px4", {}, period=0.004)
    t63 = next(t for t, a in zip(rep.t, rep.applied) if a[0] >= 0.632) - 0.5
    assert 0.12 <= t63 <= 0.2, t63
    rows = [Row(0.0, (0.0, 0.0, 0.0), None, None), Row(0.2, (30.0, 0.0, 0.0), None, None),
            Row(3.0, (30.0, 0.0, 0.0), None, None)]
    rep = replay(rows, "px4", {})
    assert rep.applied[-1][0] == pytest.approx(G * math.tan(math.radians(45.0)), rel=0.02)


def test_ardupilot_step_is_jerk_and_lean_limited() -> None:
    """ArduCopter personality: a horizontal acceleration step is followed at PSC_JERK_XY
    (5 m/s^3) and settles at g tan(ANGLE_MAX = 30 deg) when it asks for more."""
    rows = [Row(0.0, (0.0, 0.0, 0.0), None, None), Row(0.2, (2.0, 0.0, 0.0), None, None),
            Row(2.0, (2.0, 0.0, 0.0), None, None)]
    rep = replay(rows, "ardupilot", {"GUID_OPTIONS": 48})
    # 2 m/s^2 at 5 m/s^3 takes 0.4 s: half way at 0.2 s after the step.
    mid = rep.at("target", 0.4)
    assert mid[0] == pytest.approx(1.0, abs=0.06), mid
    assert rep.at("target", 0.7)[0] == pytest.approx(2.0, abs=1e-6)
    rows = [Row(0.0, (0.0, 0.0, 0.0), None, None), Row(0.2, (9.0, 0.0, 0.0), None, None),
            Row(6.0, (9.0, 0.0, 0.0), None, None)]
    rep = replay(rows, "ardupilot", {"GUID_OPTIONS": 48})
    assert rep.applied[-1][0] == pytest.approx(G * math.tan(math.radians(30.0)), rel=0.02)
