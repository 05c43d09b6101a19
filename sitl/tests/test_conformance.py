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

* PX4 (SIH, OFFBOARD; no target, PX4 does not shape): the applied acceleration of the
  excited axis, vertical included, as the central difference of the true velocity on both
  sides (SIH's linear drag shows in it): the personality's dead time and lags and the plant's
  SIH drag (``fxsitl.px4.RESPONSE_*``, ``SIH_DRAG``).

The PX4 traces are replayed on the rigid body too (``--model rigidbody``, SIH's airframe
flying PX4's attitude and rate loops itself), through the dead time the personality adds
there (``fxsitl.px4.RIGID_RESPONSE_DELAY``), compared the same way.

A trace is one ``Trace`` line; the lead's step and chirp recordings of tests/fixtures/
real-traces/ are added the same way. A stub that flies the command without ArduCopter's
jerk limit (an idealised vehicle) misses the tolerances; ``test_an_idealised_stub_fails``
proves that the comparison can fail, ``test_px4_traces_miss_without_sih_dead_time_or_drag``
the same for PX4 and ``test_px4_rigid_body_misses_with_sih_s_whole_dead_time_or_without_drag``
for PX4 on the rigid body.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import pytest

from fxsitl.ardupilot import ArduCopter
from fxsitl.px4 import RESPONSE_DELAY, RIGID_RESPONSE_DELAY, SIH_DRAG
from fxsitl.autopilot import Autopilot, Estimate, SetpointMsg, StartState
from fxsitl.dynamics import G, Plant, RigidBody, limit_accel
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
    RMS; ``warmup`` s of the trace left out of the comparison (the stub starts from rest);
    ``applied``: what the real applied column is, and so what of the stub's it is compared
    with: ``plant`` (the autopilot's own achieved acceleration, ArduCopter's PSCN/PSCE
    ``A*``: the point mass's applied acceleration) or ``velocity`` (the central difference of
    the simulator's 50 Hz true velocity: the same difference of the point mass's velocity,
    so drag and disturbance count as they did in the recording); ``applied_axes`` the axes
    whose applied acceleration is compared, together (the excited ones: on the others the
    recording holds only the difference's noise); ``model`` the airframe model replayed
    (``pointmass`` or ``rigidbody``).
    """

    path: str
    autopilot: str
    params: dict[str, float] = field(default_factory=dict)
    target_tol: float = 0.05
    applied_tol: float = 0.15
    warmup: float = 3.0
    applied: str = "plant"
    applied_axes: str = "xy"
    model: str = "pointmass"

    @property
    def id(self) -> str:
        """The test id: the path, with the model when it is not the point mass."""
        return self.path if self.model == "pointmass" else f"{self.path}@{self.model}"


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
    # The same excitation through PX4 SITL with SIH in OFFBOARD (no target: PX4 does not
    # shape). The applied column is the central difference of SIH's 50 Hz true velocity
    # (HIL_STATE_QUATERNION, whose cm/s velocity makes that difference step in 0.25 m/s^2:
    # most of what the stub does not match is that noise; the residual to a 9-sample moving
    # average alone is 13 % (step-x), 23 % (chirp-x), 27 % (step-z), 38 % (chirp-z)), so it is
    # compared with the same difference of the stub's velocity, on the excited axis only.
    # Measured (px4.RESPONSE_* and SIH_DRAG, this commit): step x 17.5 %, y 18.3 %, z 26.7 %;
    # chirp x 25.2 %, y 29.1 %, z 38.1 % (the stub before it modelled SIH's dead time and
    # drag, a single 0.15 s lag and Pi = 0.01: 71-73 % on the steps, 49-53 % on the chirps).
    *(
        Trace(f"real-traces/px4/{sig}-{ax}.csv", "px4", applied_tol=tol, warmup=0.5,
              applied="velocity", applied_axes=ax)
        for (sig, ax), tol in {
            ("step", "x"): 0.20, ("step", "y"): 0.21, ("step", "z"): 0.30,
            ("chirp", "x"): 0.28, ("chirp", "y"): 0.32, ("chirp", "z"): 0.42,
        }.items()
    ),
    # The same PX4 traces on the rigid body, through px4.RIGID_RESPONSE_DELAY (0.025 s,
    # horizontal, before its attitude loop). Measured (this commit): step x 14.9 %, y 16.7 %,
    # z 26.6 %; chirp x 24.8 %, y 28.9 %, z 38.0 %. Without the added dead time (the body's own
    # loops alone): step x 17.1 %, y 18.5 %, chirp x 27.8 %, y 31.6 % (vertical unchanged: no
    # dead time there), inside these tolerances too: the body's loops already make most of
    # SIH's response, and the dead time buys 2-3 points (test_px4_rigid_body_answers_after_
    # its_dead_time holds it itself). The tolerances keep the point mass's margin, 2.5-4
    # points above the measurement.
    *(
        Trace(f"real-traces/px4/{sig}-{ax}.csv", "px4", applied_tol=tol, warmup=0.5,
              applied="velocity", applied_axes=ax, model="rigidbody")
        for (sig, ax), tol in {
            ("step", "x"): 0.18, ("step", "y"): 0.20, ("step", "z"): 0.29,
            ("chirp", "x"): 0.28, ("chirp", "y"): 0.32, ("chirp", "z"): 0.41,
        }.items()
    ),
]
PX4_TRACES = [t for t in TRACES if t.autopilot == "px4" and t.model == "pointmass"]
RIGID_TRACES = [t for t in TRACES if t.autopilot == "px4" and t.model == "rigidbody"]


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
    """The stub's response at the end of each estimate period: time, target, applied, true
    velocity."""

    t: list[float]
    target: list[tuple[float, float, float]]
    applied: list[tuple[float, float, float]]
    vel: list[tuple[float, float, float]] = field(default_factory=list)
    _velocity: list[tuple[float, float, float]] = field(default_factory=list, repr=False)

    def velocity_accel(self) -> list[tuple[float, float, float]]:
        """The central difference of ``vel`` (the ends one-sided), as the recordings'
        applied column is computed from the simulator's true velocity."""
        t, v, n = self.t, self.vel, len(self.t)
        out = []
        for i in range(n):
            a, b = max(i - 1, 0), min(i + 1, n - 1)
            dt = t[b] - t[a]
            out.append((0.0, 0.0, 0.0) if dt <= 0.0 else
                       ((v[b][0] - v[a][0]) / dt, (v[b][1] - v[a][1]) / dt,
                        (v[b][2] - v[a][2]) / dt))
        return out

    def at(self, which: str, t: float) -> tuple[float, float, float]:
        """Linear interpolation of ``target``, ``applied`` (the point mass's) or ``velocity``
        (``velocity_accel``) at ``t``."""
        if which == "velocity":
            if len(self._velocity) != len(self.t):
                self._velocity = self.velocity_accel()
            series = self._velocity
        else:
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
           tweak: Callable[[Autopilot], None] | None = None,
           drag: float | None = None, model: str = "pointmass") -> Replay:
    """Fly the trace's commands through the stub's ``autopilot`` personality on ``model``
    (the stub's defaults; ``drag``: the linear drag, 1/s, as ``--drag`` on the point mass,
    as ``RigidBodyParams.drag`` on the rigid body's 1 kg), one estimate period at a time,
    the grid aligned to the first command; each period takes the latest command at or before
    its start."""
    if drag is None and autopilot == "px4":
        # The PX4 traces were flown on SIH's airframe.
        drag = SIH_DRAG
    cfg = Config(autopilot=autopilot, model=model, drag=drag,
                 start=StartState("airborne", (0.0, 0.0, -10.0)))
    plant = build_plant(cfg)
    if isinstance(plant, RigidBody) and drag is not None:
        plant.p.drag = drag * plant.mass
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
            limits = (plant.limits if isinstance(plant, RigidBody)
                      else plant.p.limits)  # type: ignore[attr-defined]
            target = limit_accel(ap.last_accel_setpoint(), limits)  # type: ignore[attr-defined]
        out.t.append(now + period)
        out.target.append(target)
        out.applied.append(plant.applied_accel(cmd))
        out.vel.append(plant.state().vel)
    return out


@dataclass(frozen=True)
class Errors:
    """Relative RMS errors (error RMS / real signal RMS) and the real signals' RMS."""

    target_xy: float
    target_z: float
    #: The applied acceleration of ``Trace.applied_axes`` (x and y unless stated).
    applied_xy: float
    signal_xy: float
    signal_z: float


def compare(rows: list[Row], rep: Replay, warmup: float, applied: str = "plant",
            axes: str = "xy") -> Errors:
    """The stub's replay against the real autopilot's logged target and applied acceleration
    on the logged rows after ``warmup`` s; ``applied`` and ``axes`` are ``Trace.applied`` and
    ``Trace.applied_axes``."""
    start = rows[0].t + warmup
    sums = {"txy": [0.0, 0.0], "tz": [0.0, 0.0], "axy": [0.0, 0.0]}
    idx = ["xyz".index(c) for c in axes]
    n_applied = 0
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
            s = rep.at(applied, r.t)
            sums["axy"][0] += sum((s[i] - r.applied[i]) ** 2 for i in idx)
            sums["axy"][1] += sum(r.applied[i] ** 2 for i in idx)
            n_applied += 1
    assert max(count, n_applied) >= 50, f"only {max(count, n_applied)} samples to compare"

    def rel(k: str) -> float:
        e, s = sums[k]
        if s == 0.0:
            # An axis the trace does not excite (a step on x has no vertical target; PX4
            # logs no target at all): the stub must stay within 1 cm/s^2 RMS of that zero.
            n = n_applied if k.startswith("a") else count
            return 0.0 if e <= 1e-4 * n else math.inf
        return math.sqrt(e / s)

    def signal(k: str, axes: int) -> float:
        return math.sqrt(sums[k][1] / (axes * count)) if count else 0.0

    return Errors(rel("txy"), rel("tz"), rel("axy"), signal("txy", 2), signal("tz", 1))


@pytest.mark.parametrize("trace", TRACES, ids=[t.id for t in TRACES])
def test_stub_matches_the_real_autopilot(trace: Trace) -> None:
    """The recorded commands through the stub: target and applied acceleration within the
    trace's tolerances of the real autopilot's."""
    rows = read_trace(FIXTURES / trace.path)
    err = compare(rows, replay(rows, trace.autopilot, trace.params, model=trace.model),
                  trace.warmup, trace.applied, trace.applied_axes)
    print(f"{trace.id}: {err}")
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


@pytest.mark.parametrize("trace", PX4_TRACES, ids=[t.path for t in PX4_TRACES])
def test_px4_traces_miss_without_sih_dead_time_or_drag(trace: Trace) -> None:
    """The PX4 comparison can fail: the stub as it was before it modelled PX4 SIH (a single
    0.15 s lag, the paper's drag Pi = 0.01) misses every PX4 trace, without SIH's drag alone it
    misses every trace too, and without the dead time alone (lags and drag kept) it misses
    the horizontal ones by half their tolerance (the vertical response has no dead time)."""
    rows = read_trace(FIXTURES / trace.path)

    def err(tweak: Callable[[Autopilot], None] | None, drag: float | None) -> float:
        rep = replay(rows, trace.autopilot, trace.params, tweak=tweak, drag=drag)
        return compare(rows, rep, trace.warmup, trace.applied, trace.applied_axes).applied_xy

    def no_delay(ap: Autopilot) -> None:
        ap.attitude.delay = (0.0, 0.0, 0.0)  # type: ignore[attr-defined]

    def single_lag(ap: Autopilot) -> None:
        no_delay(ap)
        ap.attitude.tc = (0.15, 0.15, 0.0)  # type: ignore[attr-defined]

    assert err(None, None) <= trace.applied_tol
    assert err(single_lag, 0.01) > trace.applied_tol
    assert err(None, 0.01) > trace.applied_tol
    if trace.applied_axes != "z":
        assert err(no_delay, None) > 1.5 * trace.applied_tol


@pytest.mark.parametrize("trace", RIGID_TRACES, ids=[t.id for t in RIGID_TRACES])
def test_px4_rigid_body_misses_with_sih_s_whole_dead_time_or_without_drag(trace: Trace) -> None:
    """The comparison on the rigid body can fail: with SIH's whole 0.12 s dead time added on
    top of the body's own loops (the point mass's response, which the loops already make most
    of) it misses every horizontal trace by more than half its tolerance (39.6-70.9 %);
    without SIH's drag (the paper's 0.01 per s) it misses every trace (43-75 %)."""
    rows = read_trace(FIXTURES / trace.path)

    def err(tweak: Callable[[Autopilot], None] | None, drag: float | None) -> float:
        rep = replay(rows, trace.autopilot, trace.params, tweak=tweak, drag=drag,
                     model=trace.model)
        return compare(rows, rep, trace.warmup, trace.applied, trace.applied_axes).applied_xy

    def delay(d: float) -> Callable[[Autopilot], None]:
        def set_delay(ap: Autopilot) -> None:
            ap.attitude.delay = (d, d, 0.0)  # type: ignore[attr-defined]
        return set_delay

    assert err(None, None) <= trace.applied_tol
    assert err(None, 0.01) > trace.applied_tol
    if trace.applied_axes != "z":
        assert err(delay(RIGID_RESPONSE_DELAY + RESPONSE_DELAY), None) > 1.5 * trace.applied_tol


def test_px4_rigid_body_answers_after_its_dead_time() -> None:
    """PX4 personality on the rigid body: a horizontal acceleration step starts to tilt the
    body RIGID_RESPONSE_DELAY (0.025 s) later than the body's loops alone answer it, and
    reaches 63 % about 0.2 s after the step (SIH: 0.18 s); a vertical step is not delayed.
    The response is the personality's (applied only to the acceleration-only path): ArduPilot
    on the rigid body, and PX4 flying a position setpoint, add nothing."""
    rows = [Row(0.0, (0.0, 0.0, 0.0), None, None), Row(0.5, (1.0, 0.0, 0.0), None, None),
            Row(2.0, (1.0, 0.0, 0.0), None, None)]

    def t_reach(rep: Replay, axis: int, level: float) -> float:
        sign = 1.0 if level > 0 else -1.0
        return next(t for t, a in zip(rep.t, rep.applied) if sign * a[axis] >= sign * level)

    def no_delay(ap: Autopilot) -> None:
        ap.attitude.delay = (0.0, 0.0, 0.0)  # type: ignore[attr-defined]

    rep = replay(rows, "px4", {}, period=0.004, model="rigidbody")
    own = replay(rows, "px4", {}, period=0.004, model="rigidbody", tweak=no_delay)
    t63 = t_reach(rep, 0, 0.632) - 0.5
    assert 0.18 <= t63 <= 0.22, t63
    for level in (0.1, 0.3, 0.632, 0.9):
        shift = t_reach(rep, 0, level) - t_reach(own, 0, level)
        assert shift == pytest.approx(RIGID_RESPONSE_DELAY, abs=0.0045), (level, shift)
    rows = [Row(0.0, (0.0, 0.0, 0.0), None, None), Row(0.5, (0.0, 0.0, -0.5), None, None),
            Row(2.0, (0.0, 0.0, -0.5), None, None)]
    rep = replay(rows, "px4", {}, period=0.004, model="rigidbody")
    own = replay(rows, "px4", {}, period=0.004, model="rigidbody", tweak=no_delay)
    assert t_reach(rep, 2, -0.316) - 0.5 < 0.1
    assert [a[2] for a in rep.applied] == pytest.approx([a[2] for a in own.applied], abs=1e-9)

    cfg = Config(autopilot="ardupilot", model="rigidbody")
    assert not build_autopilot(cfg).attitude_enabled  # type: ignore[attr-defined]

    cfg = Config(autopilot="px4", model="rigidbody",
                 start=StartState("airborne", (0.0, 0.0, -10.0)))
    plant, ap = build_plant(cfg), build_autopilot(cfg)
    est = _estimate(plant, ap)
    ap.set_mode("OFFBOARD", 0.0, est, "command")
    position_only = 0b110111111000
    for k in range(20):
        now = 0.02 * k
        est = _estimate(plant, ap)
        msg = SetpointMsg(1, 1, FRAME_LOCAL_NED, position_only, (1.0, 0.0, -10.0),
                          (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0)
        assert ap.handle_setpoint(msg, now, est)[0] == "accepted"
        ap.tick(now, est)
        plant.advance(0.02, ap.control(now, est, 0.02))
        assert not ap.attitude.active  # type: ignore[attr-defined]
    assert plant.state().vel[0] > 0.0, "the position setpoint is not flying"


def test_px4_point_mass_answers_after_sih_dead_time_and_lag() -> None:
    """PX4 personality on the point mass: a horizontal acceleration step does nothing for the
    dead time (0.12 s) and then reaches 63 % of its size one lag (0.06 s) later, 0.18 s after
    the step; a vertical step has no dead time and reaches 63 % after 0.06 s; a step beyond
    the tilt limit settles at g tan(MPC_TILTMAX_AIR). (Applied = the thrust's acceleration,
    SIH's drag excluded.)"""
    rows = [Row(0.0, (0.0, 0.0, 0.0), None, None), Row(0.5, (1.0, 0.0, -0.5), None, None),
            Row(3.0, (1.0, 0.0, -0.5), None, None)]
    rep = replay(rows, "px4", {}, period=0.004)
    assert abs(rep.at("applied", 0.5 + 0.118)[0]) < 1e-3
    t63 = next(t for t, a in zip(rep.t, rep.applied) if a[0] >= 0.632) - 0.5
    assert 0.175 <= t63 <= 0.19, t63
    t63z = next(t for t, a in zip(rep.t, rep.applied) if a[2] <= -0.316) - 0.5
    assert 0.055 <= t63z <= 0.07, t63z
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
