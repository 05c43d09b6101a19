"""Pure vehicle dynamics of the SITL stub: the paper's point mass and a PX4-SIH-like rigid body.

No IO and no clock: time is an argument and every model is advanced explicitly with
``advance(duration, command)``. Deterministic for a given sequence of calls.

Frames and units (everywhere in this file):
  * local NED: x north, y east, z down, metres, m/s, m/s^2. Flat ground at z = 0, so z > 0
    would be below ground.
  * body FRD (rigid body only): x forward, y right, z down; quaternion (w, x, y, z) rotates
    body vectors into NED.
  * "kinematic acceleration" = what the autopilot is asked to produce on top of gravity:
    a = 0 hovers, a_z < 0 climbs (PX4 and ArduPilot compensate gravity themselves).
  * thrust is normalised to the vehicle's maximum collective thrust (1.0 = all rotors full).

Two models share one interface (``Plant``):
  * ``PointMass`` is the paper's plant (eq. 47-49) in NED: p' = v, v' = a_applied + Delta,
    Delta = -Pi v + wp(t)/m (drag not divided by m, as printed). a_applied is the commanded
    kinematic acceleration after PX4's thrust and tilt limits and a first-order lag.
  * ``RigidBody`` is a 6-DOF quadrotor close to PX4's SIH: 4 rotors with first-order motor lag,
    linear drag, angular damping, PX4's mapping of an acceleration setpoint to a thrust vector,
    and the attitude (P) and rate (PID) loops of ``attitude.py`` running at the physics step.

An optional ``wind.Wind`` (mean wind plus Dryden gusts, advanced at the physics step and held
over each step) adds the force D w to F(t): D = ``wind_drag`` on the point mass (whose -Pi v
stays as it is), the rigid body's own linear drag on the air-relative velocity v - w.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

from .attitude import AttitudeRateController, quat_from_body_z_yaw
from .wind import Wind

#: Standard gravity, m/s^2 (PX4's CONSTANTS_ONE_G).
G = 9.80665

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

ZERO3: Vec3 = (0.0, 0.0, 0.0)


# --------------------------------------------------------------------------------------------
# Disturbance
# --------------------------------------------------------------------------------------------


def paper_force_ned(t: float) -> Vec3:
    """The paper's Table 2 external force wp(t), newtons, mapped from its z-up frame to NED.

    wp(t) = [sin4t + cos2t - sin t; cos4t + sin2t - cos t; sin3t cos2t - cos t] (z up);
    NED = (paper x, paper y, -paper z). ``t`` is the stub's simulation time in seconds.
    """
    wx = math.sin(4.0 * t) + math.cos(2.0 * t) - math.sin(t)
    wy = math.cos(4.0 * t) + math.sin(2.0 * t) - math.cos(t)
    wz = math.sin(3.0 * t) * math.cos(2.0 * t) - math.cos(t)
    return (wx, wy, -wz)


@dataclass(frozen=True)
class Disturbance:
    """External force acting on the airframe (newtons, NED); divided by the mass by the models.

    ``kind`` is ``none``, ``paper`` (Table 2 force) or ``wind`` (constant ``wind`` force).
    """

    kind: str = "none"
    wind: Vec3 = ZERO3

    @staticmethod
    def parse(text: str) -> "Disturbance":
        """Parse the CLI form ``none``, ``paper`` or ``wind:N,E,D`` (newtons, NED)."""
        if text == "none":
            return Disturbance("none")
        if text == "paper":
            return Disturbance("paper")
        if text.startswith("wind:"):
            parts = text[len("wind:"):].split(",")
            if len(parts) != 3:
                raise ValueError("wind needs three components: wind:N,E,D")
            vals = tuple(float(p) for p in parts)
            if not all(math.isfinite(v) for v in vals):
                raise ValueError("wind components must be finite")
            return Disturbance("wind", (vals[0], vals[1], vals[2]))
        raise ValueError(f"unknown disturbance {text!r} (none, paper, wind:N,E,D)")

    def force(self, t: float) -> Vec3:
        """Force at simulation time ``t`` (s), newtons, NED."""
        if self.kind == "paper":
            return paper_force_ned(t)
        if self.kind == "wind":
            return self.wind
        return ZERO3


# --------------------------------------------------------------------------------------------
# Actuator command and PX4's acceleration -> thrust mapping
# --------------------------------------------------------------------------------------------

MOTORS_OFF = "off"
MOTORS_IDLE = "idle"
MOTORS_ACCEL = "accel"


@dataclass(frozen=True)
class ActuatorCommand:
    """What the flight stack asks of the airframe until the next command.

    ``motors``: ``off`` (disarmed, no thrust), ``idle`` (armed on the ground, minimum thrust)
    or ``accel`` (track the kinematic NED acceleration ``accel``, m/s^2).
    ``yaw``: heading setpoint, rad (NED, 0 = north). ``yaw_rate``: feed-forward, rad/s.
    """

    motors: str = MOTORS_OFF
    accel: Vec3 = ZERO3
    yaw: float = 0.0
    yaw_rate: float = 0.0


@dataclass
class AttitudeResponse:
    """The lag of the flight stack's attitude loop between the acceleration it asks for and
    the tilt that produces it: a first-order response with time constant ``tc`` s on the
    horizontal components of an ``accel`` command (vertical thrust passes unchanged).

    ArduCopter: the attitude controller's input shaping ``ATC_INPUT_TC`` (0.15 s default;
    measured on ArduCopter SITL: the achieved acceleration PSCN.AN follows the shaped target
    PSCN.DAN with a single lag of 0.15 s, 10-14 % RMS residual). PX4: its attitude and rate
    loops (about 0.15 s measured on SIH, together with the airframe's own lag). Used by the
    personalities on the point mass only; the rigid body has its own attitude loops.
    ``tc`` <= 0: no lag. Pure; the state resets to the command whenever the motors are not
    flying an acceleration.
    """

    tc: float = 0.0
    state: tuple[float, float] | None = None

    def apply(self, cmd: ActuatorCommand, dt: float) -> ActuatorCommand:
        """The command after the lag over the next ``dt`` s (exact discretisation)."""
        if self.tc <= 0.0 or cmd.motors != MOTORS_ACCEL:
            self.state = None
            return cmd
        ax, ay, az = cmd.accel
        if self.state is None:
            self.state = (ax, ay)
        else:
            k = 1.0 - math.exp(-max(dt, 0.0) / self.tc)
            sx, sy = self.state
            self.state = (sx + k * (ax - sx), sy + k * (ay - sy))
        return ActuatorCommand(cmd.motors, (self.state[0], self.state[1], az), cmd.yaw,
                               cmd.yaw_rate)


@dataclass
class ActuationResponse:
    """Dead time then first-order lag, per NED axis, between the acceleration a flight stack
    is asked for and the one its airframe produces: a_i(t) follows the command of
    t - ``delay[i]`` with time constant ``tc[i]`` s (0 = none). PX4's personality uses it,
    fitted to PX4 SIH's recorded traces: on the point mass the whole response
    (``px4.RESPONSE_DELAY`` and friends), on the rigid body, whose attitude loops make the
    rest, a dead time alone (``px4.RIGID_RESPONSE_DELAY``).

    The command is piecewise constant (one per ``apply``, held for its ``dt``); the delayed
    lag is integrated exactly across the instants where a delayed command takes over, and the
    command returned is the *mean* of the response over the next ``dt`` s, so the velocity
    the point mass gains over the period is the continuous model's whatever the period (the
    dead time is not rounded to whole periods). Before the first command the input is taken
    to have been that command (steady state). Pure and deterministic: time is the sum of the
    ``dt`` passed; the state resets whenever the motors are not flying an acceleration or
    ``active`` is off.
    """

    delay: Vec3 = ZERO3
    tc: Vec3 = ZERO3
    active: bool = True
    #: Lag state per axis (the response at ``clock``), None when reset.
    state: list[float] | None = None
    #: (time issued, command) of the commands still needed, oldest first.
    history: list[tuple[float, Vec3]] = field(default_factory=list)
    clock: float = 0.0

    def reset(self) -> None:
        """Forget the history (the next command starts in steady state)."""
        self.state = None
        self.history.clear()

    def apply(self, cmd: ActuatorCommand, dt: float) -> ActuatorCommand:
        """The command the airframe flies over the next ``dt`` s (see the class docstring)."""
        if not self.active or cmd.motors != MOTORS_ACCEL:
            self.reset()
            return cmd
        dt = max(dt, 0.0)
        t0 = self.clock
        if self.state is None:
            self.state = list(cmd.accel)
            self.history = []
        self.history.append((t0, cmd.accel))
        out = [0.0, 0.0, 0.0]
        for i in range(3):
            out[i] = self._axis(i, t0, dt)
        self.clock = t0 + dt
        # Keep the newest command already in force at clock - max(delay) and all later ones.
        oldest = self.clock - max(self.delay)
        h = self.history
        while len(h) > 1 and h[1][0] <= oldest + _EPS:
            h.pop(0)
        return ActuatorCommand(cmd.motors, (out[0], out[1], out[2]), cmd.yaw, cmd.yaw_rate)

    def _axis(self, i: int, t0: float, dt: float) -> float:
        """Advance axis ``i``'s lag state over [t0, t0 + dt); the mean response over it."""
        assert self.state is not None
        d, tc = self.delay[i], self.tc[i]
        h = self.history
        j = 0
        while j + 1 < len(h) and h[j + 1][0] + d <= t0 + _EPS:
            j += 1
        s = self.state[i]
        end = t0 + dt
        t = t0
        total = 0.0
        while t < end - _EPS:
            nxt = h[j + 1][0] + d if j + 1 < len(h) else math.inf
            seg_end = min(nxt, end)
            span = seg_end - t
            u = h[j][1][i]
            if tc > 0.0:
                e = math.exp(-span / tc)
                total += u * span + (s - u) * tc * (1.0 - e)
                s = u + (s - u) * e
            else:
                total += u * span
                s = u
            t = seg_end
            if nxt <= end + _EPS:
                j += 1
        if dt <= _EPS:
            # No time passes: the response now (the delayed command after the lag state).
            return s
        self.state[i] = s
        return total / dt


#: Time tolerance of ``ActuationResponse`` (s): instants closer than this coincide.
_EPS = 1e-9


@dataclass(frozen=True)
class ThrustLimits:
    """Thrust and tilt limits of PX4's position controller output, normalised thrust units.

    ``hover``: collective thrust that balances gravity; ``max``/``min``: MPC_THR_MAX /
    MPC_THR_MIN; ``tilt_max``: MPC_TILTMAX_AIR, rad.
    """

    hover: float = 0.5
    max: float = 1.0
    min: float = 0.12
    tilt_max: float = math.radians(45.0)


def accel_to_thrust(a: Vec3, lim: ThrustLimits) -> Vec3:
    """PX4's mapping of a kinematic acceleration setpoint to a normalised thrust vector (NED).

    body_z = normalize(-a_x, -a_y, g), tilt-limited to ``tilt_max``; collective thrust
    (a_z h/g - h) / cos(tilt) (negative = upwards), at least ``min`` upwards; then the
    vertical component is limited to [min, max] and the horizontal one to what ``max`` leaves
    (vertical priority). The returned vector points where the thrust pushes (up = negative z).
    """
    bx, by, bz = -a[0], -a[1], G
    n = math.sqrt(bx * bx + by * by + bz * bz)
    bx, by, bz = bx / n, by / n, bz / n
    horiz = math.hypot(bx, by)
    if bz < math.cos(lim.tilt_max) and horiz > 0.0:
        s = math.sin(lim.tilt_max) / horiz
        bx, by, bz = bx * s, by * s, math.cos(lim.tilt_max)
    h = lim.hover
    collective = (a[2] * h / G - h) / bz
    collective = min(collective, -lim.min)
    tx, ty, tz = bx * collective, by * collective, bz * collective
    tz = min(max(tz, -lim.max), -lim.min)
    room = math.sqrt(max(lim.max * lim.max - tz * tz, 0.0))
    th = math.hypot(tx, ty)
    if th > room:
        s = room / th
        tx, ty = tx * s, ty * s
    return (tx, ty, tz)


def thrust_to_accel(thrust: Vec3, hover: float) -> Vec3:
    """Kinematic acceleration (NED, m/s^2) produced by a normalised thrust vector plus gravity."""
    k = G / hover
    return (thrust[0] * k, thrust[1] * k, G + thrust[2] * k)


def px4_accel(a: Vec3, lim: ThrustLimits) -> Vec3:
    """Kinematic acceleration PX4's mapping actually produces for the setpoint ``a``.

    With the decoupled mapping (body_z from (-a_x, -a_y, g)) the horizontal part comes out
    scaled by (g - a_z)/g when a_z != 0; this is what the rigid body flies.
    """
    return thrust_to_accel(accel_to_thrust(a, lim), lim.hover)


def limit_accel(a: Vec3, lim: ThrustLimits) -> Vec3:
    """The setpoint ``a`` limited to what the thrust and tilt limits allow (point mass).

    Inside the feasible set the acceleration is applied exactly (the paper's plant v' = u + Delta);
    outside, vertical has priority: the specific thrust a - g e3 is clamped vertically to the
    [min, max] thrust, then its horizontal part to tilt_max and to what max thrust leaves.
    """
    k = G / lim.hover
    t_max, t_min = lim.max * k, lim.min * k
    tz = min(max(a[2] - G, -t_max), -t_min)
    h = math.hypot(a[0], a[1])
    h_max = min(-tz * math.tan(lim.tilt_max), math.sqrt(max(t_max * t_max - tz * tz, 0.0)))
    ax, ay = a[0], a[1]
    if h > h_max:
        s = h_max / h
        ax, ay = ax * s, ay * s
    return (ax, ay, tz + G)


def tilt_from_accel(a: Vec3, yaw: float) -> tuple[float, float]:
    """Roll and pitch (rad) of a vehicle whose thrust produces kinematic acceleration ``a``."""
    tx, ty, tz = a[0], a[1], a[2] - G
    n = math.sqrt(tx * tx + ty * ty + tz * tz)
    if n < 1e-9:
        return 0.0, 0.0
    q = quat_from_body_z_yaw((-tx / n, -ty / n, -tz / n), yaw)
    r, p, _ = quat_to_euler(q)
    return r, p


# --------------------------------------------------------------------------------------------
# Small vector and quaternion helpers (plain floats: this is the per-step hot path)
# --------------------------------------------------------------------------------------------


def quat_to_euler(q: Quat) -> Vec3:
    """Roll, pitch, yaw (rad, ZYX convention) of a body->NED quaternion (w, x, y, z)."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    sp = 2.0 * (w * y - z * x)
    pitch = math.asin(max(-1.0, min(1.0, sp)))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (roll, pitch, yaw)


def quat_from_yaw(yaw: float) -> Quat:
    """Level attitude with heading ``yaw`` (rad)."""
    return (math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw))


def quat_rotate(q: Quat, v: Vec3) -> Vec3:
    """Rotate body vector ``v`` into NED with body->NED quaternion ``q``."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 * (q_vec x v); v' = v + w t + q_vec x t
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


# --------------------------------------------------------------------------------------------
# Plant interface
# --------------------------------------------------------------------------------------------


@dataclass
class PlantState:
    """Snapshot of the true vehicle state at time ``t`` (s). NED metres, m/s; angles rad."""

    t: float
    pos: Vec3
    vel: Vec3
    euler: Vec3
    rates: Vec3
    on_ground: bool


class Plant(Protocol):
    """The vehicle as the stub's main loop sees it."""

    t: float
    mass: float
    #: Speed (m/s) of the last touchdown since the flag was last cleared, or None.
    impact_speed: float | None

    def state(self) -> PlantState: ...

    def applied_accel(self, cmd: ActuatorCommand) -> Vec3:
        """Acceleration the flight stack produces now (NED, m/s^2), disturbance excluded."""
        ...

    def disturbance_accel(self) -> Vec3:
        """True lumped disturbance acceleration Delta now (NED, m/s^2)."""
        ...

    def advance(self, duration: float, cmd: ActuatorCommand) -> None: ...


# --------------------------------------------------------------------------------------------
# Point mass (paper eq. 47-49)
# --------------------------------------------------------------------------------------------


@dataclass
class PointMassParams:
    """Parameters of the point-mass plant.

    ``mass`` kg (the paper's m = 2); ``drag`` Pi in 1/s (Pi = 0.01 I, applied as -Pi v without
    dividing by m, as printed); ``lag`` s, time constant of the first-order response of the
    applied acceleration to the (limited) setpoint, 0 = none; ``step`` s, fixed RK4 step.
    """

    mass: float = 2.0
    drag: float = 0.01
    lag: float = 0.05
    limits: ThrustLimits = field(default_factory=ThrustLimits)
    step: float = 0.002
    yaw_p: float = 2.8
    yaw_rate_max: float = math.radians(200.0)


class PointMass:
    """The paper's point-mass quadrotor in NED with PX4 thrust/tilt limits and a setpoint lag.

    State: position p, velocity v, applied acceleration a (the lag state), heading yaw.
    Dynamics over one step with the limited command u held constant:
    a' = (u - a)/lag, v' = a - Pi v + F(t)/m, p' = v; RK4 with a fixed step.
    On the ground (z = 0) the vehicle rests (no sliding) until it is commanded to fly and the
    net vertical acceleration points up; reaching z = 0 from above is a touchdown that stops it
    (``impact_speed``).
    """

    def __init__(self, params: PointMassParams, disturbance: Disturbance,
                 pos: Vec3, on_ground: bool, yaw: float = 0.0, t: float = 0.0,
                 wind: Wind | None = None, wind_drag: float = 0.5) -> None:
        self.p = params
        self.dist = disturbance
        #: Wind (air velocity, NED m/s): adds the force wind_drag * w to the disturbance.
        self.wind = wind
        self.wind_drag = wind_drag
        self.mass = params.mass
        self.t = t
        self.pos: Vec3 = (pos[0], pos[1], 0.0 if on_ground else pos[2])
        self.vel: Vec3 = ZERO3
        self.yaw = yaw
        self.yaw_rate = 0.0
        self.on_ground = on_ground
        self.impact_speed: float | None = None
        self._touched = False
        # Start in steady state: hovering (a = 0) or resting with motors off.
        self.acc: Vec3 = (0.0, 0.0, G) if on_ground else ZERO3

    # -- interface -------------------------------------------------------------------------

    def state(self) -> PlantState:
        roll, pitch = tilt_from_accel(self.acc, self.yaw)
        return PlantState(self.t, self.pos, self.vel, (roll, pitch, self.yaw),
                          (0.0, 0.0, self.yaw_rate), self.on_ground)

    def target_accel(self, cmd: ActuatorCommand) -> Vec3:
        """Limited acceleration the command asks for (before the lag), NED m/s^2."""
        if cmd.motors == MOTORS_ACCEL:
            return limit_accel(cmd.accel, self.p.limits)
        if cmd.motors == MOTORS_IDLE:
            return thrust_to_accel((0.0, 0.0, -self.p.limits.min), self.p.limits.hover)
        return (0.0, 0.0, G)

    def applied_accel(self, cmd: ActuatorCommand) -> Vec3:
        if self.p.lag <= 0.0:
            return self.target_accel(cmd)
        return self.acc

    def disturbance_accel(self) -> Vec3:
        return self._delta(self.t, self.vel)

    def advance(self, duration: float, cmd: ActuatorCommand) -> None:
        """Advance by ``duration`` s with ``cmd`` held constant (fixed steps, last one partial)."""
        u = self.target_accel(cmd)
        flying = cmd.motors == MOTORS_ACCEL
        self._touched = False
        remaining = duration
        h = self.p.step
        while remaining > 1e-12:
            dt = h if remaining > h * (1.0 + 1e-9) else remaining
            self._step(dt, u, flying)
            if self.wind is not None:
                self.wind.advance(dt)  # held over each step, sampled at its start
            remaining -= dt
        self._yaw(duration, cmd)

    # -- internals -------------------------------------------------------------------------

    def _delta(self, t: float, v: Vec3) -> Vec3:
        """Delta = -Pi v + (F(t) + D w)/m (NED, m/s^2); D w only with a wind."""
        f = self.dist.force(t)
        if self.wind is not None:
            w, dw = self.wind.velocity, self.wind_drag
            f = (f[0] + dw * w[0], f[1] + dw * w[1], f[2] + dw * w[2])
        pi, m = self.p.drag, self.mass
        return (-pi * v[0] + f[0] / m, -pi * v[1] + f[1] / m, -pi * v[2] + f[2] / m)

    def _step(self, h: float, u: Vec3, flying: bool) -> None:
        t0 = self.t
        lag = self.p.lag
        if self.on_ground:
            a_now = u if lag <= 0.0 else self.acc
            d = self._delta(t0, ZERO3)
            if not flying or self._touched or a_now[2] + d[2] >= 0.0:
                # Resting on the ground: the ground carries the vehicle, friction holds it.
                if lag > 0.0:
                    k = math.exp(-h / lag)
                    a = self.acc
                    self.acc = (u[0] + (a[0] - u[0]) * k, u[1] + (a[1] - u[1]) * k,
                                u[2] + (a[2] - u[2]) * k)
                self.vel = ZERO3
                self.t = t0 + h
                return
            self.on_ground = False
        if lag > 0.0:
            self._rk4_lag(h, u)
        else:
            self._rk4_nolag(h, u)
        self.t = t0 + h
        if self.pos[2] >= 0.0 and self.vel[2] >= 0.0:
            self._touchdown()

    def _rk4_lag(self, h: float, u: Vec3) -> None:
        """RK4 on (p, v, a) with a' = (u - a)/lag."""
        inv = 1.0 / self.p.lag
        p0, v0, a0, t0 = self.pos, self.vel, self.acc, self.t

        def f(v: Vec3, a: Vec3, t: float) -> tuple[Vec3, Vec3]:
            d = self._delta(t, v)
            return ((a[0] + d[0], a[1] + d[1], a[2] + d[2]),
                    ((u[0] - a[0]) * inv, (u[1] - a[1]) * inv, (u[2] - a[2]) * inv))

        k1v, k1a = f(v0, a0, t0)
        v2, a2 = _add(v0, k1v, h / 2), _add(a0, k1a, h / 2)
        k2v, k2a = f(v2, a2, t0 + h / 2)
        v3, a3 = _add(v0, k2v, h / 2), _add(a0, k2a, h / 2)
        k3v, k3a = f(v3, a3, t0 + h / 2)
        v4, a4 = _add(v0, k3v, h), _add(a0, k3a, h)
        k4v, k4a = f(v4, a4, t0 + h)
        # p' = v, so the position stages are the velocity samples.
        self.pos = _rk4_sum(p0, v0, v2, v3, v4, h)
        self.vel = _rk4_sum(v0, k1v, k2v, k3v, k4v, h)
        self.acc = _rk4_sum(a0, k1a, k2a, k3a, k4a, h)

    def _rk4_nolag(self, h: float, u: Vec3) -> None:
        """RK4 on (p, v) with the applied acceleration equal to ``u``."""
        p0, v0, t0 = self.pos, self.vel, self.t

        def dv(v: Vec3, t: float) -> Vec3:
            d = self._delta(t, v)
            return (u[0] + d[0], u[1] + d[1], u[2] + d[2])

        k1v = dv(v0, t0)
        v2 = _add(v0, k1v, h / 2)
        k2v = dv(v2, t0 + h / 2)
        v3 = _add(v0, k2v, h / 2)
        k3v = dv(v3, t0 + h / 2)
        v4 = _add(v0, k3v, h)
        k4v = dv(v4, t0 + h)
        self.pos = _rk4_sum(p0, v0, v2, v3, v4, h)
        self.vel = _rk4_sum(v0, k1v, k2v, k3v, k4v, h)
        self.acc = u

    def _touchdown(self) -> None:
        # The command of this advance was made for flight: no bounce before the next one.
        self._touched = True
        self.impact_speed = math.sqrt(sum(c * c for c in self.vel))
        self.pos = (self.pos[0], self.pos[1], 0.0)
        self.vel = ZERO3
        self.on_ground = True

    def _yaw(self, duration: float, cmd: ActuatorCommand) -> None:
        """Heading: P tracking of the yaw setpoint plus rate feed-forward, rate-limited."""
        if cmd.motors != MOTORS_ACCEL or self.on_ground:
            self.yaw_rate = 0.0
            return
        err = _wrap_pi(cmd.yaw - self.yaw)
        rate = self.p.yaw_p * err + cmd.yaw_rate
        lim = self.p.yaw_rate_max
        rate = max(-lim, min(lim, rate))
        if abs(rate * duration) > abs(err) and cmd.yaw_rate == 0.0:
            rate = err / duration if duration > 0 else 0.0
        self.yaw = _wrap_pi(self.yaw + rate * duration)
        self.yaw_rate = rate


def _add(x: Vec3, k: Vec3, s: float) -> Vec3:
    """x + s k."""
    return (x[0] + s * k[0], x[1] + s * k[1], x[2] + s * k[2])


def _rk4_sum(x: Vec3, k1: Vec3, k2: Vec3, k3: Vec3, k4: Vec3, h: float) -> Vec3:
    """x + h/6 (k1 + 2 k2 + 2 k3 + k4)."""
    s = h / 6.0
    return (x[0] + s * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
            x[1] + s * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
            x[2] + s * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]))


def _wrap_pi(a: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


# --------------------------------------------------------------------------------------------
# Rigid body (PX4 SIH-like)
# --------------------------------------------------------------------------------------------


@dataclass
class RigidBodyParams:
    """SIH-like quadrotor: 4 rotors in X, FRD body, SI units.

    ``thrust_max`` N per rotor; ``torque_max`` N m yaw reaction torque per rotor at full thrust;
    ``arm`` m, roll and pitch moment arm of each rotor; ``inertia`` kg m^2 (diagonal);
    ``motor_tau`` s; ``drag`` N/(m/s) linear; ``ang_damping`` N m/(rad/s); ``step`` s.
    """

    mass: float = 1.0
    thrust_max: float = 5.0
    torque_max: float = 0.1
    arm: float = 0.2
    inertia: Vec3 = (0.025, 0.025, 0.03)
    motor_tau: float = 0.05
    drag: float = 1.0
    ang_damping: float = 0.025
    tilt_max: float = math.radians(45.0)
    thrust_min: float = 0.12
    step: float = 0.001

    @property
    def hover_thrust(self) -> float:
        """Normalised collective thrust that balances gravity."""
        return self.mass * G / (4.0 * self.thrust_max)


#: Rotor layout (FRD): (x sign, y sign, yaw-torque sign). Rotor at (x, y) with thrust T along
#: -z_body gives roll torque -y T and pitch torque x T; diagonal rotors spin the same way.
ROTORS: tuple[tuple[float, float, float], ...] = (
    (1.0, 1.0, 1.0),     # front right
    (-1.0, -1.0, 1.0),   # rear left
    (1.0, -1.0, -1.0),   # front left
    (-1.0, 1.0, -1.0),   # rear right
)


class RigidBody:
    """6-DOF quadrotor with PX4-like attitude and rate control, integrated at a fixed step.

    Translational: m v' = R(q) (0, 0, -sum T_i) + m g e3 - k_v v + F(t); p' = v.
    Rotational: J w' = M_rotors - k_w w - w x J w; q' = q (x) (0, w) / 2.
    Motors: u_i' = (u_cmd,i - u_i) / tau. Semi-implicit Euler at ``step`` (1 ms default).
    The lumped disturbance reported as Delta is (-k_v v + F)/m.
    """

    def __init__(self, params: RigidBodyParams, disturbance: Disturbance,
                 pos: Vec3, on_ground: bool, yaw: float = 0.0, t: float = 0.0,
                 wind: Wind | None = None) -> None:
        self.p = params
        self.dist = disturbance
        #: Wind (air velocity, NED m/s): the linear drag acts on v - w.
        self.wind = wind
        self.mass = params.mass
        self.t = t
        self.pos: Vec3 = (pos[0], pos[1], 0.0 if on_ground else pos[2])
        self.vel: Vec3 = ZERO3
        self.q: Quat = quat_from_yaw(yaw)
        self.w: Vec3 = ZERO3
        hover = 0.0 if on_ground else params.hover_thrust
        self.motors: list[float] = [hover] * 4
        self.on_ground = on_ground
        self.impact_speed: float | None = None
        self._touched = False
        self.limits = ThrustLimits(hover=params.hover_thrust, max=1.0, min=params.thrust_min,
                                   tilt_max=params.tilt_max)
        self.ctrl = AttitudeRateController()

    # -- interface -------------------------------------------------------------------------

    def state(self) -> PlantState:
        return PlantState(self.t, self.pos, self.vel, quat_to_euler(self.q), self.w,
                          self.on_ground)

    def applied_accel(self, cmd: ActuatorCommand) -> Vec3:
        """Thrust plus gravity, kinematic NED m/s^2 (= achieved acceleration minus Delta in
        flight; on the ground the ground reaction makes up the difference)."""
        return self._thrust_accel()

    def disturbance_accel(self) -> Vec3:
        return self._delta(self.t, self.vel)

    def advance(self, duration: float, cmd: ActuatorCommand) -> None:
        """Advance by ``duration`` s; the attitude setpoint is computed once from ``cmd``."""
        if cmd.motors == MOTORS_ACCEL:
            thr = accel_to_thrust(cmd.accel, self.limits)
            n = math.sqrt(thr[0] ** 2 + thr[1] ** 2 + thr[2] ** 2)
            q_sp = quat_from_body_z_yaw((-thr[0] / n, -thr[1] / n, -thr[2] / n), cmd.yaw)
            collective = n
        else:
            q_sp = self.q
            collective = self.p.thrust_min if cmd.motors == MOTORS_IDLE else 0.0
        active = cmd.motors == MOTORS_ACCEL
        self._touched = False
        remaining = duration
        h = self.p.step
        while remaining > 1e-12:
            dt = h if remaining > h * (1.0 + 1e-9) else remaining
            self._step(dt, q_sp, collective, cmd.yaw_rate, active)
            if self.wind is not None:
                self.wind.advance(dt)  # held over each step, sampled at its start
            remaining -= dt

    # -- internals -------------------------------------------------------------------------

    def _delta(self, t: float, v: Vec3) -> Vec3:
        """Delta = (F(t) - k_v (v - w))/m (NED, m/s^2); w = 0 without a wind."""
        f = self.dist.force(t)
        k, m = self.p.drag, self.mass
        if self.wind is not None:
            w = self.wind.velocity
            f = (f[0] + k * w[0], f[1] + k * w[1], f[2] + k * w[2])
        return ((f[0] - k * v[0]) / m, (f[1] - k * v[1]) / m, (f[2] - k * v[2]) / m)

    def _thrust_accel(self) -> Vec3:
        thrust = self.p.thrust_max * sum(self.motors)
        fx, fy, fz = quat_rotate(self.q, (0.0, 0.0, -thrust))
        m = self.mass
        return (fx / m, fy / m, fz / m + G)

    def _step(self, h: float, q_sp: Quat, collective: float, yaw_rate_ff: float,
              active: bool) -> None:
        p = self.p
        # Flight stack: attitude P + rate PID -> normalised torques -> mixer -> motor commands.
        if active and not self.on_ground:
            tau = self.ctrl.update(self.q, q_sp, self.w, yaw_rate_ff, h)
        else:
            self.ctrl.reset()
            tau = ZERO3
        cmds = mix(collective, tau) if active else [collective] * 4
        # Motors: exact first-order lag over the step.
        alpha = 1.0 - math.exp(-h / p.motor_tau)
        m = self.motors
        for i in range(4):
            m[i] += (cmds[i] - m[i]) * alpha
        # Forces and torques.
        t_i = [p.thrust_max * mi for mi in m]
        roll_t = p.arm * sum(-sy * ti for (sx, sy, sz), ti in zip(ROTORS, t_i))
        pitch_t = p.arm * sum(sx * ti for (sx, sy, sz), ti in zip(ROTORS, t_i))
        yaw_t = p.torque_max * sum(sz * mi for (sx, sy, sz), mi in zip(ROTORS, m))
        a_thr = self._thrust_accel()
        d = self._delta(self.t, self.vel)
        ax, ay, az = a_thr[0] + d[0], a_thr[1] + d[1], a_thr[2] + d[2]
        if self.on_ground:
            if not active or self._touched or az >= 0.0:
                # Resting on the ground, level, held by friction.
                self.vel = ZERO3
                self.w = ZERO3
                self.q = quat_from_yaw(quat_to_euler(self.q)[2])
                self.t += h
                return
            self.on_ground = False
        jx, jy, jz = p.inertia
        wx, wy, wz = self.w
        kd = p.ang_damping
        # w x (J w)
        cx = wy * jz * wz - wz * jy * wy
        cy = wz * jx * wx - wx * jz * wz
        cz = wx * jy * wy - wy * jx * wx
        wx += h * (roll_t - kd * wx - cx) / jx
        wy += h * (pitch_t - kd * wy - cy) / jy
        wz += h * (yaw_t - kd * wz - cz) / jz
        self.w = (wx, wy, wz)
        vx, vy, vz = self.vel
        vx += h * ax
        vy += h * ay
        vz += h * az
        self.vel = (vx, vy, vz)
        px, py, pz = self.pos
        self.pos = (px + h * vx, py + h * vy, pz + h * vz)
        self.q = _quat_integrate(self.q, self.w, h)
        self.t += h
        if self.pos[2] >= 0.0 and vz >= 0.0:
            self._touched = True
            self.impact_speed = math.sqrt(vx * vx + vy * vy + vz * vz)
            self.pos = (self.pos[0], self.pos[1], 0.0)
            self.vel = ZERO3
            self.w = ZERO3
            self.q = quat_from_yaw(quat_to_euler(self.q)[2])
            self.on_ground = True
            self.ctrl.reset()


def mix(collective: float, tau: Vec3) -> list[float]:
    """Quad-X mixer: normalised collective thrust and torques -> motor commands in [0, 1].

    u_i = c - y_i n_roll + x_i n_pitch + s_i n_yaw (signs from ``ROTORS``), so a normalised
    torque of 1 is the full differential of every rotor (4 arm T_max N m in roll and pitch,
    4 Q_max N m in yaw). When a command leaves [0, 1] the collective is shifted first so that
    the torques survive (attitude has priority over thrust, as in PX4's allocator), then clipped.
    """
    nx, ny, nz = tau
    u = [collective - sy * nx + sx * ny + sz * nz for sx, sy, sz in ROTORS]
    hi, lo = max(u), min(u)
    shift = 0.0
    if hi > 1.0:
        shift = 1.0 - hi
    elif lo < 0.0:
        shift = -lo
    return [min(1.0, max(0.0, ui + shift)) for ui in u]


def _quat_integrate(q: Quat, w: Vec3, h: float) -> Quat:
    """q (x) exp(w h / 2): exact rotation by the body rate held over the step, renormalised."""
    wx, wy, wz = w
    ang = math.sqrt(wx * wx + wy * wy + wz * wz) * h
    if ang < 1e-12:
        return q
    s = math.sin(0.5 * ang) / (ang / h)
    dw, dx, dy, dz = math.cos(0.5 * ang), wx * s, wy * s, wz * s
    a, b, c, d = q
    nw = a * dw - b * dx - c * dy - d * dz
    nx = a * dx + b * dw + c * dz - d * dy
    ny = a * dy - b * dz + c * dw + d * dx
    nz = a * dz + b * dy - c * dx + d * dw
    n = math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    return (nw / n, nx / n, ny / n, nz / n)
