"""PX4-like multicopter attitude (P) and body-rate (PID) control for the rigid-body model. Pure.

Conventions: quaternions (w, x, y, z) rotate body FRD vectors into NED; body rates rad/s in
FRD; the output is a normalised torque per axis (1 = the full differential of every rotor, see
``dynamics.mix``). Gains are PX4's multicopter defaults (MC_ROLL_P, MC_ROLLRATE_P, ...).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


def quat_from_body_z_yaw(body_z: Vec3, yaw: float) -> Quat:
    """Attitude whose body z axis is ``body_z`` (unit, NED) with heading ``yaw`` (rad).

    Same construction as PX4's bodyzToAttitude: body x is orthogonal to body z and lies in the
    vertical plane of the desired heading; body y completes the right-handed frame.
    """
    zx, zy, zz = body_z
    ycx, ycy = -math.sin(yaw), math.cos(yaw)
    # body_x = y_C x body_z
    xx = ycy * zz
    xy = -ycx * zz
    xz = ycx * zy - ycy * zx
    if zz < 0.0:
        xx, xy, xz = -xx, -xy, -xz
    n = math.sqrt(xx * xx + xy * xy + xz * xz)
    if n < 1e-9:
        xx, xy, xz, n = 0.0, 0.0, 1.0, 1.0
    xx, xy, xz = xx / n, xy / n, xz / n
    # body_y = body_z x body_x
    yx = zy * xz - zz * xy
    yy = zz * xx - zx * xz
    yz = zx * xy - zy * xx
    return _quat_from_columns((xx, xy, xz), (yx, yy, yz), (zx, zy, zz))


def _quat_from_columns(cx: Vec3, cy: Vec3, cz: Vec3) -> Quat:
    """Quaternion of the rotation matrix with columns ``cx``, ``cy``, ``cz``."""
    r00, r10, r20 = cx
    r01, r11, r21 = cy
    r02, r12, r22 = cz
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif r00 > r11 and r00 > r22:
        s = math.sqrt(1.0 + r00 - r11 - r22) * 2.0
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif r11 > r22:
        s = math.sqrt(1.0 + r11 - r00 - r22) * 2.0
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = math.sqrt(1.0 + r22 - r00 - r11) * 2.0
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    if q[0] < 0.0:
        q = (-q[0], -q[1], -q[2], -q[3])
    return q


def quat_conj_mul(a: Quat, b: Quat) -> Quat:
    """conj(a) (x) b: the rotation from ``a`` to ``b`` expressed in a's frame."""
    aw, ax, ay, az = a[0], -a[1], -a[2], -a[3]
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


@dataclass(frozen=True)
class AttitudeGains:
    """PX4 multicopter defaults. Attitude P in 1/s, rate limits rad/s, rate PID on rad/s."""

    att_p: Vec3 = (6.5, 6.5, 2.8)
    rate_max: Vec3 = (math.radians(220.0), math.radians(220.0), math.radians(200.0))
    rate_p: Vec3 = (0.15, 0.15, 0.2)
    rate_i: Vec3 = (0.2, 0.2, 0.1)
    rate_d: Vec3 = (0.003, 0.003, 0.0)
    rate_int_lim: Vec3 = (0.3, 0.3, 0.3)


class AttitudeRateController:
    """Attitude P loop (quaternion error) feeding a body-rate PID loop with D on measurement.

    ``update`` takes the attitude and its setpoint, the body rates and a yaw-rate
    feed-forward (rad/s about NED down) and returns normalised torques (roll, pitch, yaw).
    The integrators are clamped to ``rate_int_lim`` and reset with ``reset`` (on the ground).
    """

    def __init__(self, gains: AttitudeGains | None = None) -> None:
        self.g = gains or AttitudeGains()
        self.integ = [0.0, 0.0, 0.0]
        self.w_prev: Vec3 | None = None

    def reset(self) -> None:
        """Forget integrators and the derivative history (vehicle not flying)."""
        self.integ = [0.0, 0.0, 0.0]
        self.w_prev = None

    def update(self, q: Quat, q_sp: Quat, w: Vec3, yaw_rate_ff: float, dt: float) -> Vec3:
        g = self.g
        qe = quat_conj_mul(q, q_sp)
        sign = 2.0 if qe[0] >= 0.0 else -2.0
        rate_sp = [sign * qe[1] * g.att_p[0], sign * qe[2] * g.att_p[1],
                   sign * qe[3] * g.att_p[2]]
        if yaw_rate_ff != 0.0:
            # NED down axis expressed in body: third row of R(q).
            qw, qx, qy, qz = q
            dz = (2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx),
                  1.0 - 2.0 * (qx * qx + qy * qy))
            for i in range(3):
                rate_sp[i] += yaw_rate_ff * dz[i]
        for i in range(3):
            lim = g.rate_max[i]
            rate_sp[i] = max(-lim, min(lim, rate_sp[i]))
        w_prev = self.w_prev if self.w_prev is not None else w
        out = [0.0, 0.0, 0.0]
        for i in range(3):
            err = rate_sp[i] - w[i]
            dw = (w[i] - w_prev[i]) / dt if dt > 0.0 else 0.0
            out[i] = g.rate_p[i] * err + self.integ[i] - g.rate_d[i] * dw
            lim = g.rate_int_lim[i]
            self.integ[i] = max(-lim, min(lim, self.integ[i] + g.rate_i[i] * err * dt))
        self.w_prev = w
        return (out[0], out[1], out[2])
