"""PX4-style multicopter position/velocity cascade (P on position, PID on velocity). Pure.

This is the law the autopilot runs in its own modes (POSCTL, Hold, Land, Takeoff, ArduPilot
LOITER/BRAKE/GUIDED position targets) and for position or velocity offboard setpoints:

    v_sp = v_ff + K_pos (p_sp - p)                      (axes with a position target)
    v_sp constrained to |v_sp,xy| <= xy_max, -up_max <= v_sp,z <= down_max
    a    = a_ff + K_vel,P (v_sp - v) + integral(K_vel,I (v_sp - v)) - K_vel,D (dv/dt - a_ff)

Frame: local NED, SI units. Output: kinematic acceleration setpoint (gravity is added by the
airframe model), limited horizontally and vertically; the integrator only grows while the
output is not saturated in the direction of the error (anti-windup), and is reset by ``reset``
whenever the law is not in control. The D term acts on the measured acceleration as in PX4,
relative to the feed-forward (i.e. on the derivative of the velocity error when the reference
accelerates at a_ff), so that a braking or trajectory feed-forward is not fought by it; without
feed-forward it is PX4's -D dv/dt. The law never sees parameter names: the autopilot builds
``PosVelGains`` from its parameter table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

Vec3 = tuple[float, float, float]
Opt3 = tuple[float | None, float | None, float | None]

NONE3: Opt3 = (None, None, None)


@dataclass(frozen=True)
class PosVelGains:
    """Cascade gains: position P (1/s), velocity P (1/s), I (1/s^2), D (dimensionless)."""

    xy_p: float = 0.95
    z_p: float = 1.0
    xy_vel_p: float = 1.8
    xy_vel_i: float = 0.4
    xy_vel_d: float = 0.2
    z_vel_p: float = 4.0
    z_vel_i: float = 2.0
    z_vel_d: float = 0.0


#: PX4 defaults (MPC_XY_P, MPC_Z_P, MPC_XY_VEL_{P,I,D}_ACC, MPC_Z_VEL_{P,I,D}_ACC).
PX4_GAINS = PosVelGains()
#: ArduCopter defaults (PSC_POSXY_P, PSC_POSZ_P, PSC_VELXY_{P,I,D}, PSC_VELZ_P, ACCZ I folded in).
ARDUPILOT_GAINS = PosVelGains(xy_p=1.0, z_p=1.0, xy_vel_p=2.0, xy_vel_i=1.0, xy_vel_d=0.5,
                              z_vel_p=5.0, z_vel_i=1.0, z_vel_d=0.0)


@dataclass(frozen=True)
class Limits:
    """Velocity limits (m/s; MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP/DN) and acceleration limits
    (m/s^2) of the output; ``acc_xy_max`` defaults to g tan(45 deg)."""

    xy_vel_max: float = 12.0
    up_vel_max: float = 3.0
    down_vel_max: float = 1.5
    acc_xy_max: float = 9.80665
    acc_up_max: float = 9.80665
    acc_down_max: float = 7.0


@dataclass(frozen=True)
class Targets:
    """Per-axis targets in NED; ``None`` = axis not controlled at that level."""

    pos: Opt3 = NONE3
    vel: Opt3 = NONE3
    acc: Opt3 = NONE3


@dataclass
class PositionController:
    """The cascade above with its integrator state."""

    gains: PosVelGains = PX4_GAINS
    limits: Limits = field(default_factory=Limits)
    integ: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])

    def reset(self) -> None:
        """Zero the velocity integrators (call when the law is not in control)."""
        self.integ = [0.0, 0.0, 0.0]

    def update(self, pos: Vec3, vel: Vec3, vel_dot: Vec3, tg: Targets, dt: float,
               limits: Limits | None = None) -> Vec3:
        """One control update. ``vel_dot`` is the measured acceleration (NED m/s^2) for the D
        term; ``dt`` s (clamped to [0, 0.1]). Returns the kinematic acceleration setpoint."""
        g = self.gains
        lim = limits or self.limits
        dt = min(max(dt, 0.0), 0.1)
        kp = (g.xy_p, g.xy_p, g.z_p)
        kv = (g.xy_vel_p, g.xy_vel_p, g.z_vel_p)
        ki = (g.xy_vel_i, g.xy_vel_i, g.z_vel_i)
        kd = (g.xy_vel_d, g.xy_vel_d, g.z_vel_d)
        vel_sp: list[float | None] = [None, None, None]
        for i in range(3):
            ps, vs = tg.pos[i], tg.vel[i]
            if ps is not None or vs is not None:
                v = vs if vs is not None else 0.0
                if ps is not None:
                    v += kp[i] * (ps - pos[i])
                vel_sp[i] = v
        # Velocity constraints (horizontal norm, vertical up/down).
        vx, vy = vel_sp[0], vel_sp[1]
        if vx is not None and vy is not None:
            n = math.hypot(vx, vy)
            if n > lim.xy_vel_max:
                vel_sp[0], vel_sp[1] = vx * lim.xy_vel_max / n, vy * lim.xy_vel_max / n
        else:
            for i in (0, 1):
                vi = vel_sp[i]
                if vi is not None:
                    vel_sp[i] = max(-lim.xy_vel_max, min(lim.xy_vel_max, vi))
        vz = vel_sp[2]
        if vz is not None:
            vel_sp[2] = max(-lim.up_vel_max, min(lim.down_vel_max, vz))
        acc = [0.0, 0.0, 0.0]
        err = [0.0, 0.0, 0.0]
        for i in range(3):
            ff = tg.acc[i] or 0.0
            vs = vel_sp[i]
            if vs is None:
                acc[i] = ff
                self.integ[i] = 0.0
                continue
            err[i] = vs - vel[i]
            acc[i] = ff + kv[i] * err[i] + self.integ[i] - kd[i] * (vel_dot[i] - ff)
        # Output limits and anti-windup.
        sat = [False, False, False]
        h = math.hypot(acc[0], acc[1])
        if h > lim.acc_xy_max:
            s = lim.acc_xy_max / h
            acc[0], acc[1] = acc[0] * s, acc[1] * s
            sat[0] = sat[1] = True
        if acc[2] < -lim.acc_up_max:
            acc[2], sat[2] = -lim.acc_up_max, True
        elif acc[2] > lim.acc_down_max:
            acc[2], sat[2] = lim.acc_down_max, True
        for i in range(3):
            if vel_sp[i] is None:
                continue
            if not sat[i] or err[i] * acc[i] < 0.0:
                self.integ[i] += ki[i] * err[i] * dt
                bound = lim.acc_xy_max if i < 2 else lim.acc_up_max
                self.integ[i] = max(-bound, min(bound, self.integ[i]))
        return (acc[0], acc[1], acc[2])


class BrakeHold:
    """Brake to a stop, then hold the position where the vehicle stopped.

    PX4's Hold/POSCTL and ArduPilot's LOITER/BRAKE and GUIDED-timeout all look like this from
    outside. Like their trajectory generators, the brake follows a velocity reference that
    starts at the current velocity and ramps to zero at ``decel_xy`` / ``decel_z`` (m/s^2, with
    that deceleration as feed-forward), so the velocity loop only sees small errors; once the
    reference is zero the position is latched and held. Horizontal and vertical groups latch
    independently. ``latch`` sets the held position directly.
    """

    def __init__(self, decel_xy: float = 3.0, decel_z: float = 2.0) -> None:
        self.decel_xy = decel_xy
        self.decel_z = decel_z
        self.xy: tuple[float, float] | None = None
        self.z: float | None = None
        self.v_xy: tuple[float, float] | None = None
        self.v_z: float | None = None

    def reset(self) -> None:
        self.xy = None
        self.z = None
        self.v_xy = None
        self.v_z = None

    def latch(self, pos: Vec3) -> None:
        self.xy = (pos[0], pos[1])
        self.z = pos[2]

    def targets(self, pos: Vec3, vel: Vec3, dt: float = 0.02) -> Targets:
        """Targets for this control step (``dt`` s)."""
        px: float | None = None
        py: float | None = None
        vx: float | None = None
        vy: float | None = None
        ax = ay = 0.0
        if self.xy is None:
            if self.v_xy is None:
                self.v_xy = (vel[0], vel[1])
            sx, sy = self.v_xy
            speed = math.hypot(sx, sy)
            dv = self.decel_xy * dt
            if speed <= dv:
                self.xy = (pos[0], pos[1])
            else:
                k = (speed - dv) / speed
                self.v_xy = (sx * k, sy * k)
                vx, vy = self.v_xy
                ax, ay = -self.decel_xy * sx / speed, -self.decel_xy * sy / speed
        if self.xy is not None:
            px, py = self.xy
        pz: float | None = None
        vz: float | None = None
        az = 0.0
        if self.z is None:
            if self.v_z is None:
                self.v_z = vel[2]
            dv = self.decel_z * dt
            if abs(self.v_z) <= dv:
                self.z = pos[2]
            else:
                sign = 1.0 if self.v_z > 0 else -1.0
                self.v_z -= sign * dv
                vz, az = self.v_z, -sign * self.decel_z
        if self.z is not None:
            pz = self.z
        return Targets(pos=(px, py, pz), vel=(vx, vy, vz),
                       acc=(None if px is not None else ax, None if py is not None else ay,
                            None if pz is not None else az))


# --------------------------------------------------------------------------------------------
# ArduCopter's kinematic input shaping (AP_Math/control.cpp, AC_PosControl.cpp)
# --------------------------------------------------------------------------------------------

#: ArduCopter's main loop rate (SCHED_LOOP_RATE default), Hz: the shaping runs once per loop.
ARDUCOPTER_LOOP_HZ = 400.0


def shape_accel_xy(cmd: tuple[float, float], accel: tuple[float, float], jerk_max: float,
                   dt: float) -> tuple[float, float]:
    """ArduPilot's ``shape_accel_xy``: move the 2-D acceleration target ``accel`` towards
    ``cmd`` with the vector change limited to ``jerk_max * dt`` (m/s^3, s). Pure."""
    dx, dy = cmd[0] - accel[0], cmd[1] - accel[1]
    n = math.hypot(dx, dy)
    lim = jerk_max * dt
    if jerk_max > 0.0 and n > lim:
        dx, dy = dx * lim / n, dy * lim / n
    return (accel[0] + dx, accel[1] + dy)


def shape_accel(cmd: float, accel: float, jerk_max: float, dt: float) -> float:
    """ArduPilot's 1-D ``shape_accel``: ``accel`` towards ``cmd`` by at most ``jerk_max * dt``."""
    if jerk_max <= 0.0:
        return cmd
    lim = jerk_max * dt
    return accel + max(-lim, min(lim, cmd - accel))


@dataclass
class AccelShaper:
    """The acceleration-only path of ArduCopter's position controller in GUIDED.

    ``AC_PosControl::input_accel_NE_m`` / ``input_accel_U_m``, called once per 400 Hz loop:
    first ``update_pos_vel_accel`` advances the desired path (``pos``, ``vel``) with the
    current desired acceleration, then ``shape_accel_xy`` / ``shape_accel`` move the desired
    acceleration ``acc`` towards the command with the jerk limits ``PSC_JERK_XY`` (2-D vector)
    and ``PSC_JERK_Z``. ``advance`` runs the loops that fit into one stub control period.
    """

    pos: Vec3
    vel: Vec3
    acc: Vec3
    loop_hz: float = ARDUCOPTER_LOOP_HZ

    def advance(self, cmd: Vec3, jerk_xy: float, jerk_z: float, dt: float) -> None:
        """Run ``round(dt * loop_hz)`` (at least one) loops over ``dt`` s with ``cmd`` held."""
        n = max(1, int(round(dt * self.loop_hz)))
        h = dt / n
        (px, py, pz), (vx, vy, vz), (ax, ay, az) = self.pos, self.vel, self.acc
        for _ in range(n):
            px += vx * h + 0.5 * ax * h * h
            py += vy * h + 0.5 * ay * h * h
            pz += vz * h + 0.5 * az * h * h
            vx += ax * h
            vy += ay * h
            vz += az * h
            ax, ay = shape_accel_xy((cmd[0], cmd[1]), (ax, ay), jerk_xy, h)
            az = shape_accel(cmd[2], az, jerk_z, h)
        self.pos, self.vel, self.acc = (px, py, pz), (vx, vy, vz), (ax, ay, az)
