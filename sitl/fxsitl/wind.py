"""Mean wind and Dryden turbulence of the SITL stub (sitl/README.md, "Estimate errors and wind").

Pure: no IO and no clock. Time advances only through ``advance(dt)``, and every random draw
comes from the ``random.Random`` stream handed in, so a run is reproducible per seed.

Model (MIL-F-8785C / MIL-HDBK-1797 low-altitude Dryden form):
  * altitude h = max(altitude above ground, 3 m), h_ft = h / 0.3048, fixed for the run;
  * intensities sigma_w = SIGMA_W, sigma_u = sigma_v = SIGMA_W / (0.177 + 0.000823 h_ft)^0.4;
  * scale lengths L_w = h, L_u = L_v = h_ft / (0.177 + 0.000823 h_ft)^1.2 ft;
  * airspeed V = max(|mean wind|, 1 m/s), fixed, so the process is stationary;
  * shaping filters H_u = sigma_u sqrt(2 L_u/(pi V)) / (1 + T_u s) and
    H_{v,w} = sigma sqrt(L/(pi V)) (1 + sqrt(3) T s) / (1 + T s)^2 with T = L / V.

Each component is simulated as a unit-variance process scaled by its sigma, discretised
exactly for any step (the stationary covariance P is known in closed form, and the discrete
process noise is P - Phi P Phi^T), and started from its stationary distribution. u is along
the mean wind's horizontal direction (north when that is zero), v horizontal to its right
(east for a north wind), w down.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

Vec3 = tuple[float, float, float]

FOOT = 0.3048           # m
MIN_ALTITUDE = 3.0      # m
MIN_AIRSPEED = 1.0      # m/s
SQRT3 = math.sqrt(3.0)

#: Stationary covariance (x1, x2) of the unit-variance second-order shape (see SecondOrder).
_P11, _P12, _P22 = 0.5, 0.25, 0.25


@dataclass(frozen=True)
class DrydenParams:
    """Intensities (m/s), scale lengths (m) and airspeed (m/s) of the Dryden model."""

    sigma_u: float
    sigma_v: float
    sigma_w: float
    length_u: float
    length_v: float
    length_w: float
    airspeed: float

    @staticmethod
    def low_altitude(sigma_w: float, altitude: float, airspeed: float) -> "DrydenParams":
        """The low-altitude form for vertical intensity ``sigma_w`` at ``altitude`` (m,
        raised to 3 m) and mean airspeed ``airspeed`` (m/s, raised to 1 m/s)."""
        h_ft = max(altitude, MIN_ALTITUDE) / FOOT
        k = 0.177 + 0.000823 * h_ft
        sigma_uv = sigma_w / k ** 0.4
        length_uv = h_ft / k ** 1.2 * FOOT
        return DrydenParams(sigma_uv, sigma_uv, sigma_w, length_uv, length_uv, h_ft * FOOT,
                            max(airspeed, MIN_AIRSPEED))

    def time_constants(self) -> Vec3:
        """T = L / V of the u, v and w filters, s."""
        v = self.airspeed
        return (self.length_u / v, self.length_v / v, self.length_w / v)


class FirstOrder:
    """Unit-variance first-order process 1/(1 + T s): x_k = phi x_{k-1} + sqrt(1-phi^2) w_k,
    phi = exp(-dt/T). Autocorrelation exp(-|lag|/T). One draw per ``advance``."""

    def __init__(self, tau: float, rng: random.Random) -> None:
        if not tau > 0.0:
            raise ValueError("time constant must be > 0")
        self.tau = tau
        self.rng = rng
        self.x = rng.gauss(0.0, 1.0)
        self._dt = -1.0
        self._phi = self._gain = 0.0

    @property
    def value(self) -> float:
        return self.x

    def advance(self, dt: float) -> None:
        if dt != self._dt:
            self._dt = dt
            self._phi = math.exp(-dt / self.tau)
            self._gain = math.sqrt(max(0.0, -math.expm1(-2.0 * dt / self.tau)))
        self.x = self._phi * self.x + self._gain * self.rng.gauss(0.0, 1.0)


class SecondOrder:
    """Unit-variance Dryden lateral/vertical shape (1 + sqrt(3) T s) / (1 + T s)^2.

    State x1' = a (n - x1), x2' = a (x1 - x2), a = 1/T, output y = sqrt(3) x1 + (1-sqrt(3)) x2;
    with white-noise intensity T the stationary covariance is P = [[1/2, 1/4], [1/4, 1/4]] and
    Var(y) = 1, autocorrelation (1 - |lag|/(2T)) exp(-|lag|/T). Exact step: Phi = e^{-a dt}
    [[1, 0], [a dt, 1]], process noise Q = P - Phi P Phi^T (Cholesky). Two draws per step.
    """

    def __init__(self, tau: float, rng: random.Random) -> None:
        if not tau > 0.0:
            raise ValueError("time constant must be > 0")
        self.tau = tau
        self.rng = rng
        z1, z2 = rng.gauss(0.0, 1.0), rng.gauss(0.0, 1.0)
        l11 = math.sqrt(_P11)
        l21 = _P12 / l11
        l22 = math.sqrt(_P22 - l21 * l21)
        self.x1 = l11 * z1
        self.x2 = l21 * z1 + l22 * z2
        self._dt = -1.0
        self._coef = (0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def value(self) -> float:
        return SQRT3 * self.x1 + (1.0 - SQRT3) * self.x2

    def _coefficients(self, dt: float) -> tuple[float, float, float, float, float]:
        c = dt / self.tau
        e = math.exp(-c)
        e2 = e * e
        one_minus_e2 = -math.expm1(-2.0 * c)
        q11 = _P11 * one_minus_e2
        q12 = _P12 * one_minus_e2 - e2 * c * _P11
        q22 = _P22 * one_minus_e2 - e2 * (c * c * _P11 + 2.0 * c * _P12)
        l11 = math.sqrt(max(q11, 0.0))
        l21 = q12 / l11 if l11 > 0.0 else 0.0
        l22 = math.sqrt(max(q22 - l21 * l21, 0.0))
        return (e, e * c, l11, l21, l22)

    def advance(self, dt: float) -> None:
        if dt != self._dt:
            self._dt = dt
            self._coef = self._coefficients(dt)
        e, ec, l11, l21, l22 = self._coef
        z1, z2 = self.rng.gauss(0.0, 1.0), self.rng.gauss(0.0, 1.0)
        x1, x2 = self.x1, self.x2
        self.x1 = e * x1 + l11 * z1
        self.x2 = ec * x1 + e * x2 + l21 * z1 + l22 * z2


class DrydenGust:
    """Dryden gust velocity (NED, m/s) with fixed parameters; five draws per ``advance``."""

    def __init__(self, params: DrydenParams, heading: float, rng: random.Random) -> None:
        self.params = params
        tu, tv, tw = params.time_constants()
        self.u = FirstOrder(tu, rng)
        self.v = SecondOrder(tv, rng)
        self.w = SecondOrder(tw, rng)
        self.cos_h, self.sin_h = math.cos(heading), math.sin(heading)

    def components(self) -> Vec3:
        """(u, v, w), m/s: along the mean wind, to its right, down."""
        p = self.params
        return (p.sigma_u * self.u.value, p.sigma_v * self.v.value, p.sigma_w * self.w.value)

    @property
    def velocity(self) -> Vec3:
        u, v, w = self.components()
        c, s = self.cos_h, self.sin_h
        return (u * c - v * s, u * s + v * c, w)

    def advance(self, dt: float) -> None:
        self.u.advance(dt)
        self.v.advance(dt)
        self.w.advance(dt)


class Wind:
    """Mean wind plus optional Dryden gusts: ``velocity`` now (NED, m/s), ``advance(dt)``.

    ``gust_sigma_w`` 0 = no gusts (and no random draws). ``altitude``: height above ground
    (m) used for the Dryden intensities and scale lengths (raised to 3 m).
    """

    def __init__(self, mean: Vec3, gust_sigma_w: float, altitude: float,
                 rng: random.Random | None) -> None:
        if not all(math.isfinite(c) for c in mean):
            raise ValueError("mean wind must be finite")
        if not (math.isfinite(gust_sigma_w) and gust_sigma_w >= 0.0):
            raise ValueError("gust intensity must be finite and >= 0")
        self.mean = (float(mean[0]), float(mean[1]), float(mean[2]))
        self.gust: DrydenGust | None = None
        if gust_sigma_w > 0.0:
            if rng is None:
                raise ValueError("gusts need a random stream")
            speed = math.sqrt(sum(c * c for c in self.mean))
            heading = math.atan2(self.mean[1], self.mean[0]) if (
                self.mean[0] != 0.0 or self.mean[1] != 0.0) else 0.0
            params = DrydenParams.low_altitude(gust_sigma_w, altitude, speed)
            self.gust = DrydenGust(params, heading, rng)
        self._update()

    def _update(self) -> None:
        m = self.mean
        if self.gust is None:
            self.velocity: Vec3 = m
        else:
            g = self.gust.velocity
            self.velocity = (m[0] + g[0], m[1] + g[1], m[2] + g[2])

    def advance(self, dt: float) -> None:
        """Advance the gust state by ``dt`` s (no-op without gusts)."""
        if self.gust is not None and dt > 0.0:
            self.gust.advance(dt)
            self._update()
