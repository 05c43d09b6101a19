"""Pure dynamics: no sockets. Closed forms and physical invariants of both airframe models."""

from __future__ import annotations

import math

import pytest

from fxsitl.dynamics import (G, MOTORS_ACCEL, MOTORS_IDLE, MOTORS_OFF, ActuationResponse,
                             ActuatorCommand, Disturbance, PointMass, PointMassParams, RigidBody,
                             RigidBodyParams, ThrustLimits, accel_to_thrust, limit_accel, px4_accel,
                             paper_force_ned)


def accel(a: tuple[float, float, float], yaw: float = 0.0) -> ActuatorCommand:
    return ActuatorCommand(MOTORS_ACCEL, a, yaw)


def run(plant: PointMass | RigidBody, cmd: ActuatorCommand, seconds: float,
        period: float = 0.02) -> None:
    for _ in range(int(round(seconds / period))):
        plant.advance(period, cmd)


# -- hover -----------------------------------------------------------------------------------


def test_pointmass_zero_acceleration_hovers_in_place() -> None:
    pm = PointMass(PointMassParams(), Disturbance(), (3.0, -2.0, -10.0), on_ground=False)
    run(pm, accel((0.0, 0.0, 0.0)), 20.0)
    assert pm.pos == pytest.approx((3.0, -2.0, -10.0), abs=1e-12)
    assert pm.vel == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)


def test_rigidbody_zero_acceleration_hovers_in_place() -> None:
    rb = RigidBody(RigidBodyParams(), Disturbance(), (1.0, 2.0, -5.0), on_ground=False)
    run(rb, accel((0.0, 0.0, 0.0)), 5.0)
    assert rb.pos == pytest.approx((1.0, 2.0, -5.0), abs=1e-6)
    assert max(abs(a) for a in rb.state().euler) < 1e-6


# -- constant acceleration: closed forms -----------------------------------------------------


def test_constant_acceleration_matches_closed_form_with_drag() -> None:
    """No lag: v' = a - Pi v, so v = a/Pi (1 - e^-Pi t), x = a/Pi t - a/Pi^2 (1 - e^-Pi t)."""
    pi, a, t = 0.01, (1.5, -0.8, -0.6), 4.0
    pm = PointMass(PointMassParams(lag=0.0, drag=pi), Disturbance(), (0.0, 0.0, -50.0), False)
    run(pm, accel(a), t)
    for i in range(3):
        v = a[i] / pi * (1 - math.exp(-pi * t))
        x = a[i] / pi * t - a[i] / pi ** 2 * (1 - math.exp(-pi * t))
        assert pm.vel[i] == pytest.approx(v, abs=1e-9)
        assert pm.pos[i] - (0.0, 0.0, -50.0)[i] == pytest.approx(x, abs=1e-9)


def test_constant_acceleration_matches_closed_form_with_lag() -> None:
    """Lag tau, no drag: v = a (t - tau (1 - e^-t/tau)), x = a (t^2/2 - tau t + tau^2 (1 - e^-t/tau))."""
    tau, a, t = 0.05, (2.0, 1.0, -1.0), 3.0
    pm = PointMass(PointMassParams(lag=tau, drag=0.0), Disturbance(), (0.0, 0.0, -50.0), False)
    run(pm, accel(a), t)
    e = math.exp(-t / tau)
    for i in range(3):
        assert pm.vel[i] == pytest.approx(a[i] * (t - tau * (1 - e)), abs=1e-8)
        x = a[i] * (t * t / 2 - tau * t + tau * tau * (1 - e))
        assert pm.pos[i] - (0.0, 0.0, -50.0)[i] == pytest.approx(x, abs=1e-8)


def test_negative_down_acceleration_climbs() -> None:
    pm = PointMass(PointMassParams(), Disturbance(), (0.0, 0.0, -10.0), False)
    run(pm, accel((0.0, 0.0, -1.0)), 1.0)
    assert pm.pos[2] < -10.3


# -- drag ------------------------------------------------------------------------------------


def test_pointmass_drag_terminal_velocity() -> None:
    """A constant force F on the hovering point mass: v -> F/(m Pi) (drag not divided by m)."""
    m, pi, f = 2.0, 0.01, 0.1
    pm = PointMass(PointMassParams(mass=m, drag=pi, step=0.05), Disturbance("wind", (f, 0, 0)),
                   (0.0, 0.0, -10.0), False)
    t = 600.0
    pm.advance(t, accel((0.0, 0.0, 0.0)))
    v_term = f / (m * pi)
    assert v_term == pytest.approx(5.0)
    assert pm.vel[0] == pytest.approx(v_term * (1 - math.exp(-pi * t)), rel=1e-9)
    assert pm.vel[0] == pytest.approx(v_term, rel=0.01)


def test_rigidbody_drag_terminal_velocity() -> None:
    """SIH drag 1 N/(m/s) on 1 kg: a horizontal force F gives v -> F / k within seconds."""
    rb = RigidBody(RigidBodyParams(), Disturbance("wind", (0.0, 0.6, 0.0)), (0.0, 0.0, -10.0),
                   False)
    run(rb, accel((0.0, 0.0, 0.0)), 12.0)
    assert rb.vel[1] == pytest.approx(0.6, abs=1e-3)
    assert abs(rb.vel[0]) < 1e-6


# -- disturbance -----------------------------------------------------------------------------


@pytest.mark.parametrize("t", [0.0, 0.37, 1.0, 2.5, 13.9])
def test_paper_disturbance_is_table2_force_in_ned(t: float) -> None:
    wx = math.sin(4 * t) + math.cos(2 * t) - math.sin(t)
    wy = math.cos(4 * t) + math.sin(2 * t) - math.cos(t)
    wz = math.sin(3 * t) * math.cos(2 * t) - math.cos(t)
    assert paper_force_ned(t) == pytest.approx((wx, wy, -wz), abs=1e-15)
    pm = PointMass(PointMassParams(mass=2.0), Disturbance("paper"), (0, 0, -10), False, t=t)
    assert pm.disturbance_accel() == pytest.approx((wx / 2, wy / 2, -wz / 2), abs=1e-15)


def test_disturbance_includes_drag_on_velocity() -> None:
    pm = PointMass(PointMassParams(mass=2.0, lag=0.0), Disturbance("paper"), (0, 0, -10), False)
    run(pm, accel((1.0, 0.0, 0.0)), 2.0)
    f = paper_force_ned(pm.t)
    d = pm.disturbance_accel()
    for i in range(3):
        assert d[i] == pytest.approx(-0.01 * pm.vel[i] + f[i] / 2.0, abs=1e-12)


def test_disturbance_parse() -> None:
    assert Disturbance.parse("wind:1,-2,0.5").force(3.0) == (1.0, -2.0, 0.5)
    assert Disturbance.parse("none").force(1.0) == (0.0, 0.0, 0.0)
    for bad in ("wind:1,2", "gust", "wind:a,b,c"):
        with pytest.raises(ValueError):
            Disturbance.parse(bad)


# -- limits ----------------------------------------------------------------------------------


def test_tilt_limit_keeps_vertical_and_caps_horizontal() -> None:
    lim = ThrustLimits(hover=0.5, max=1.0, min=0.12, tilt_max=math.radians(45))
    a = limit_accel((100.0, 0.0, 0.0), lim)
    assert a[0] == pytest.approx(G * math.tan(math.radians(45)), rel=1e-9)
    assert a[2] == pytest.approx(0.0, abs=1e-9)
    # Inside the limits nothing changes.
    assert limit_accel((1.0, -2.0, 0.5), lim) == pytest.approx((1.0, -2.0, 0.5), abs=1e-12)


def test_thrust_limits_cap_climb_and_descent() -> None:
    lim = ThrustLimits(hover=0.5, max=1.0, min=0.12)
    assert limit_accel((0.0, 0.0, -30.0), lim)[2] == pytest.approx(-G, rel=1e-9)  # 2x hover
    assert limit_accel((0.0, 0.0, 30.0), lim)[2] == pytest.approx(G * (1 - 0.12 / 0.5))
    t = accel_to_thrust((0.0, 0.0, 0.0), lim)
    assert t == pytest.approx((0.0, 0.0, -0.5))


# -- rigid body attitude ---------------------------------------------------------------------


@pytest.mark.parametrize("a_h", [0.5, 2.0, 5.0])
def test_rigidbody_steady_tilt_matches_horizontal_acceleration(a_h: float) -> None:
    """tan(tilt) = a_h / g once the attitude loop has settled (tolerance 0.1 deg)."""
    rb = RigidBody(RigidBodyParams(), Disturbance(), (0.0, 0.0, -20.0), False)
    run(rb, accel((a_h, 0.0, 0.0)), 3.0)
    roll, pitch, yaw = rb.state().euler
    assert math.degrees(-pitch) == pytest.approx(math.degrees(math.atan(a_h / G)), abs=0.1)
    assert abs(roll) < 1e-6
    rb2 = RigidBody(RigidBodyParams(), Disturbance(), (0.0, 0.0, -20.0), False)
    run(rb2, accel((0.0, a_h, 0.0)), 3.0)
    assert math.degrees(rb2.state().euler[0]) == pytest.approx(
        math.degrees(math.atan(a_h / G)), abs=0.1)
    # The kinematic acceleration it produces is the command (thrust + gravity).
    assert rb2.applied_accel(accel((0.0, a_h, 0.0)))[1] == pytest.approx(a_h, abs=0.01)


def test_rigidbody_tilt_is_limited() -> None:
    rb = RigidBody(RigidBodyParams(), Disturbance(), (0.0, 0.0, -50.0), False)
    run(rb, accel((30.0, 0.0, 0.0)), 1.5)
    assert math.degrees(-rb.state().euler[1]) == pytest.approx(45.0, abs=0.5)


def test_rigidbody_tracks_yaw_setpoint() -> None:
    rb = RigidBody(RigidBodyParams(), Disturbance(), (0.0, 0.0, -10.0), False)
    run(rb, accel((0.0, 0.0, 0.0), yaw=0.8), 6.0)
    assert rb.state().euler[2] == pytest.approx(0.8, abs=0.01)


def _fall_speed(height: float, c: float) -> float:
    """Speed after falling ``height`` from rest with v' = g - c v (closed form, bisection)."""
    lo, hi = 0.0, 10.0
    for _ in range(100):
        t = 0.5 * (lo + hi)
        x = G / c * t - G / c ** 2 * (1 - math.exp(-c * t))
        lo, hi = (t, hi) if x < height else (lo, t)
    return G / c * (1 - math.exp(-c * lo))


def test_rigidbody_flies_px4_decoupled_mapping() -> None:
    """PX4's body_z = normalize(-a_x, -a_y, g): with a_z != 0 the horizontal acceleration comes
    out scaled by (g - a_z)/g (the point mass, by contrast, applies the setpoint exactly)."""
    lim = ThrustLimits(hover=0.5)
    a = (2.0, 0.0, -1.0)
    assert px4_accel(a, lim) == pytest.approx((2.0 * (G + 1.0) / G, 0.0, -1.0), abs=1e-9)
    assert limit_accel(a, lim) == pytest.approx(a, abs=1e-12)
    rb = RigidBody(RigidBodyParams(), Disturbance(), (0.0, 0.0, -20.0), False)
    run(rb, accel(a), 2.0)
    assert rb.applied_accel(accel(a)) == pytest.approx(px4_accel(a, rb.limits), abs=0.01)


# -- ground ----------------------------------------------------------------------------------


@pytest.mark.parametrize("model", ["pointmass", "rigidbody"])
def test_ground_contact_no_sinking_and_landing(model: str) -> None:
    start = (0.0, 0.0, -5.0)
    if model == "pointmass":
        plant: PointMass | RigidBody = PointMass(PointMassParams(lag=0.0), Disturbance(),
                                                 start, False)
    else:
        plant = RigidBody(RigidBodyParams(), Disturbance(), start, False)
    off = ActuatorCommand(MOTORS_OFF)
    max_z = -math.inf
    for _ in range(200):
        plant.advance(0.02, off)
        max_z = max(max_z, plant.pos[2])
    assert max_z <= 0.0
    assert plant.on_ground and plant.pos[2] == 0.0 and plant.vel == (0.0, 0.0, 0.0)
    assert plant.impact_speed is not None
    # Falling 5 m against linear drag k/m: v' = g - c v (pointmass c = Pi, rigid body c = k/m).
    c = 0.01 if model == "pointmass" else 1.0
    assert plant.impact_speed == pytest.approx(_fall_speed(5.0, c), rel=0.01)
    # Resting: idle thrust, a push from the wind does not make it slide or sink.
    plant.dist = Disturbance("wind", (0.3, 0.3, 0.5))
    run(plant, ActuatorCommand(MOTORS_IDLE), 2.0)
    assert plant.pos == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("model", ["pointmass", "rigidbody"])
def test_takes_off_from_ground_only_when_climbing(model: str) -> None:
    if model == "pointmass":
        plant: PointMass | RigidBody = PointMass(PointMassParams(), Disturbance(),
                                                 (0, 0, 0), True)
    else:
        plant = RigidBody(RigidBodyParams(), Disturbance(), (0, 0, 0), True)
    run(plant, accel((0.0, 0.0, 0.5)), 1.0)  # pushes down: stays
    assert plant.on_ground and plant.pos[2] == 0.0
    run(plant, accel((0.0, 0.0, -1.0)), 2.0)
    assert not plant.on_ground and plant.pos[2] < -1.0


# -- actuation response (dead time + lag) ----------------------------------------------------


@pytest.mark.parametrize("period", [0.02, 0.0075, 0.05])
def test_actuation_response_is_the_continuous_dead_time_and_lag(period: float) -> None:
    """A unit step through dead time d and lag tc: the mean held over each period integrates
    to the continuous response's velocity, t - d - tc (1 - exp(-(t - d)/tc)) after the dead
    time, whether or not d is a whole number of periods; the z axis has its own (none)."""
    d, tc = 0.12, 0.06
    r = ActuationResponse(delay=(d, 0.0, 0.0), tc=(tc, 0.0, 0.0))
    r.apply(accel((0.0, 0.0, 0.0)), period)  # steady state at rest
    v, t = 0.0, 0.0
    for _ in range(int(round(1.0 / period))):
        out = r.apply(accel((1.0, 0.0, 2.0)), period)
        assert out.accel[2] == pytest.approx(2.0)
        v += out.accel[0] * period
        t += period
        s = max(t - d, 0.0)
        want = s - tc * (1.0 - math.exp(-s / tc))
        assert v == pytest.approx(want, abs=1e-9), t
    assert len(r.history) <= int(d / period) + 2


def test_actuation_response_resets_off_the_acceleration_path() -> None:
    """Inactive or not flying an acceleration: the command passes and the history is
    forgotten, so the next acceleration starts in steady state (no delayed leftovers)."""
    r = ActuationResponse(delay=(0.1, 0.1, 0.0), tc=(0.05, 0.05, 0.05))
    r.apply(accel((1.0, 1.0, 0.0)), 0.02)
    idle = ActuatorCommand(MOTORS_IDLE)
    assert r.apply(idle, 0.02) == idle
    assert r.state is None and not r.history
    assert r.apply(accel((-1.0, 0.0, 0.0)), 0.02).accel == (-1.0, 0.0, 0.0)
    r.active = False
    assert r.apply(accel((3.0, 0.0, 0.0)), 0.02).accel == (3.0, 0.0, 0.0)
