"""Estimate errors of the published position/velocity (sitl/README.md, "Estimate errors and wind").

Pure: no IO and no clock; the publish time ``t`` (s) is an argument and every random draw
comes from a ``random.Random`` stream handed in (one stream per model, so enabling one
never shifts another's draws). Per axis, at the k-th published estimate (dt_k = t_k - t_{k-1}):

  * ``GaussMarkov`` (colored noise): b_k = phi b_{k-1} + SIGMA sqrt(1 - phi^2) w_k,
    phi = exp(-dt_k / TAU), b_0 ~ N(0, SIGMA^2) (stationary from the start);
  * ``RandomWalk`` (position drift): d_0 = 0, d_k = d_{k-1} + SIGMA sqrt(dt_k) w_k;
  * ``DelayLine`` (estimator latency): the true state of t - DELAY, linearly interpolated
    between the recorded states, the first recorded state before t = DELAY.

The white noise of --pos-noise/--vel-noise stays in vehicle.py (its stream and draw order are
unchanged); ``EstimateErrors`` ties the three models above together for the main loop.
"""

from __future__ import annotations

import math
import random
from collections import deque
from typing import Sequence

Vec3 = tuple[float, float, float]

#: s: a delayed time this close to a recorded one takes that state exactly.
SNAP = 1e-9


class GaussMarkov:
    """First-order Gauss-Markov process per axis; three draws per ``sample``."""

    def __init__(self, sigma: float, tau: float, rng: random.Random) -> None:
        if not (math.isfinite(sigma) and sigma >= 0.0):
            raise ValueError("Gauss-Markov sigma must be finite and >= 0")
        if not (math.isfinite(tau) and tau > 0.0):
            raise ValueError("Gauss-Markov tau must be finite and > 0")
        self.sigma, self.tau, self.rng = sigma, tau, rng
        self.b: Vec3 | None = None
        self.t_prev = 0.0

    def sample(self, t: float) -> Vec3:
        """The error at publish time ``t`` (s); times must not decrease."""
        g, s = self.rng.gauss, self.sigma
        if self.b is None:
            self.b = (g(0.0, s), g(0.0, s), g(0.0, s))
        else:
            dt = max(0.0, t - self.t_prev)
            phi = math.exp(-dt / self.tau)
            k = s * math.sqrt(max(0.0, -math.expm1(-2.0 * dt / self.tau)))
            b = self.b
            self.b = (phi * b[0] + k * g(0.0, 1.0), phi * b[1] + k * g(0.0, 1.0),
                      phi * b[2] + k * g(0.0, 1.0))
        self.t_prev = t
        return self.b


class RandomWalk:
    """Random walk per axis, SIGMA in units per sqrt(s); three draws per ``sample`` after
    the first (which is 0 and draws nothing)."""

    def __init__(self, sigma: float, rng: random.Random) -> None:
        if not (math.isfinite(sigma) and sigma >= 0.0):
            raise ValueError("drift sigma must be finite and >= 0")
        self.sigma, self.rng = sigma, rng
        self.d: Vec3 | None = None
        self.t_prev = 0.0

    def sample(self, t: float) -> Vec3:
        """The drift at publish time ``t`` (s); times must not decrease."""
        if self.d is None:
            self.d = (0.0, 0.0, 0.0)
        else:
            k = self.sigma * math.sqrt(max(0.0, t - self.t_prev))
            g, d = self.rng.gauss, self.d
            self.d = (d[0] + k * g(0.0, 1.0), d[1] + k * g(0.0, 1.0), d[2] + k * g(0.0, 1.0))
        self.t_prev = t
        return self.d


class DelayLine:
    """Bounded history of true (t, pos, vel) states answering "the state at t - delay".

    ``record`` must be called with increasing times, ``at`` with non-decreasing ones; states
    older than needed are dropped, and the deque's bound ceil(delay / min_step) + 3 holds
    every state that can still be needed when records are at least ``min_step`` s apart.
    """

    def __init__(self, delay: float, min_step: float) -> None:
        if not (math.isfinite(delay) and delay >= 0.0):
            raise ValueError("delay must be finite and >= 0")
        if not (math.isfinite(min_step) and min_step > 0.0):
            raise ValueError("min_step must be finite and > 0")
        self.delay = delay
        self.hist: deque[tuple[float, Vec3, Vec3]] = deque(
            maxlen=int(math.ceil(delay / min_step)) + 3)

    def record(self, t: float, pos: Vec3, vel: Vec3) -> None:
        if self.hist and t <= self.hist[-1][0]:
            # Same instant recorded again (or time went backwards): keep the newest state.
            if t == self.hist[-1][0]:
                self.hist[-1] = (t, pos, vel)
            return
        self.hist.append((t, pos, vel))

    def at(self, t: float) -> tuple[Vec3, Vec3]:
        """The recorded truth at ``t - delay`` (interpolated; the oldest state before it)."""
        h = self.hist
        if not h:
            raise ValueError("no state recorded yet")
        target = t - self.delay
        # Within SNAP of a recorded time that state is returned as it is (float times).
        while len(h) >= 2 and h[1][0] <= target + SNAP:
            h.popleft()
        t0, p0, v0 = h[0]
        if target <= t0 + SNAP or len(h) == 1:
            return p0, v0
        t1, p1, v1 = h[1]
        f = (target - t0) / (t1 - t0)
        return (_lerp(p0, p1, f), _lerp(v0, v1, f))


def _lerp(a: Vec3, b: Vec3, f: float) -> Vec3:
    return (a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f, a[2] + (b[2] - a[2]) * f)


def _add(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


class EstimateErrors:
    """The delay, colored noise and drift of one run; each part is off when not configured.

    ``rngs``: three independent streams, for the position Gauss-Markov, the velocity
    Gauss-Markov and the drift, in that order. Off parts add nothing (not even 0.0), so a run
    without them publishes exactly what it did before they existed.
    """

    def __init__(self, pos_gm: tuple[float, float] | None, vel_gm: tuple[float, float] | None,
                 pos_drift: float, delay: float, min_step: float,
                 rngs: Sequence[random.Random]) -> None:
        if len(rngs) != 3:
            raise ValueError("need three random streams")
        self.pos_gm = GaussMarkov(pos_gm[0], pos_gm[1], rngs[0]) if pos_gm else None
        self.vel_gm = GaussMarkov(vel_gm[0], vel_gm[1], rngs[1]) if vel_gm else None
        self.drift = RandomWalk(pos_drift, rngs[2]) if pos_drift > 0.0 else None
        self.delay = DelayLine(delay, min_step) if delay > 0.0 else None

    def record(self, t: float, pos: Vec3, vel: Vec3) -> None:
        """Remember the true state at ``t`` (only needed with a delay)."""
        if self.delay is not None:
            self.delay.record(t, pos, vel)

    def truth(self, t: float, pos: Vec3, vel: Vec3) -> tuple[Vec3, Vec3]:
        """What the estimator reports as its base at publish time ``t``: the true state of
        ``t - delay`` (``pos``/``vel``, the truth at ``t``, without a delay)."""
        if self.delay is None:
            return pos, vel
        return self.delay.at(t)

    def add(self, t: float, pos: Vec3, vel: Vec3) -> tuple[Vec3, Vec3]:
        """``pos``/``vel`` plus the colored noise and drift of the estimate published at t."""
        if self.pos_gm is not None:
            pos = _add(pos, self.pos_gm.sample(t))
        if self.drift is not None:
            pos = _add(pos, self.drift.sample(t))
        if self.vel_gm is not None:
            vel = _add(vel, self.vel_gm.sample(t))
        return pos, vel
