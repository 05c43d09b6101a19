"""The baseline's control law in numpy: AFXDO observer + quadratic critic (VLR) with the
``pd`` feedforward and output limits, flight values (spec: src/control/spec.md).

This is what a user would write without fxtrack, kept apart from the MAVLink loop of
``baseline_controller.py`` so it can be unit-tested. Frame: local NED (z down), SI units,
``f0_v = 0`` (the autopilot compensates gravity), so the command ``u`` is the kinematic
acceleration setpoint itself.

Discretisation (the same choices as fxtrack's core, so the two can be compared):

* observer, per error channel: ``e^`` propagates by explicit Euler with the previous step's
  derivative (built with the command actually applied), then ``Delta^`` and the gains advance
  with the newest ``e~ = e - e^``; a ``k1 |e~|^chi`` step that would overshoot ``e~`` by more
  than its own size lands on ``e~ = 0`` instead (explicit-Euler guard for large errors);
* critic filters integrated exactly for a regressor held over the step,
  ``M+ = exp(-c dt) M + (1 - exp(-c dt)) / c Phi Phi'`` (likewise ``N``); weights by the
  semi-implicit step ``W+ = (I + dt Y M+)^-1 (W - dt Y N+)`` with ``numpy.linalg.solve``;
* limits on the kinematic acceleration: vertical (up positive) within
  [-a_down_max, a_up_max], horizontal magnitude within ``min(a_h_max, (g + a_up) tan(tilt))``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

try:
    import numpy as np
except ImportError as e:  # fail loudly: the baseline is numpy code by design
    raise SystemExit(
        "the baseline controller needs numpy: target/sitl-venv/bin/pip install -r "
        f"sitl/requirements-bench.txt ({e})") from e

GRAVITY = 9.80665
#: Index pairs (j, k), j <= k, of the 21 quadratic monomials e_j e_k, row by row.
PAIRS = [(j, k) for j in range(6) for k in range(j, 6)]
_J = np.array([j for j, _ in PAIRS])
_K = np.array([k for _, k in PAIRS])
_ROWS = np.arange(len(PAIRS))


@dataclass(frozen=True)
class Gains:
    """Flight values of the spec (K = I, Q = I, R = I, ...)."""

    kp: float = 1.0
    kv: float = 1.0
    q: float = 1.0
    r_ctrl: float = 1.0
    alpha: float = 2.0
    beta: float = 5.0 / 11.0
    k1: float = 10.0
    k2: float = 5.0
    l1: float = 0.01
    l2: float = 0.01
    mu1: float = 0.001
    mu2: float = 0.001
    r_obs: float = 1.0
    eps: float = 0.003
    lambda_max: float = 0.1
    y0: float = 5.0
    delta: float = 2.1
    c: float = 1.0
    w_max: float = 1e3
    warm_start: bool = True
    a_h_max: float = 5.0
    a_up_max: float = 4.0
    a_down_max: float = 4.0
    tilt_max: float = math.radians(45.0)


def error_dynamics(g: Gains) -> np.ndarray:
    """``A = [[0, I], [-K_p, -K_v]]`` of the compensated ``pd`` error system."""
    a = np.zeros((6, 6))
    a[0:3, 3:6] = np.eye(3)
    a[3:6, 0:3] = -g.kp * np.eye(3)
    a[3:6, 3:6] = -g.kv * np.eye(3)
    return a


def input_matrix() -> np.ndarray:
    """``g = [0; I3]``."""
    b = np.zeros((6, 3))
    b[3:6, :] = np.eye(3)
    return b


def lyapunov(a: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Solves ``A'P + PA + Q = 0`` (A Hurwitz) by vectorisation."""
    n = a.shape[0]
    big = np.kron(np.eye(n), a.T) + np.kron(a.T, np.eye(n))
    p = np.linalg.solve(big, -q.reshape(-1, order="F")).reshape((n, n), order="F")
    return 0.5 * (p + p.T)


def care(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Solves ``A'P + PA + Q - P B R^-1 B' P = 0`` by Newton-Kleinman from ``K = 0``
    (valid because A is Hurwitz)."""
    r_inv = np.linalg.inv(r)
    p = lyapunov(a, q)
    for _ in range(100):
        k = r_inv @ b.T @ p
        nxt = lyapunov(a - b @ k, q + k.T @ r @ k)
        done = np.max(np.abs(nxt - p)) <= 1e-13 * max(1.0, np.max(np.abs(nxt)))
        p = nxt
        if done:
            break
    residual = a.T @ p + p @ a + q - p @ b @ r_inv @ b.T @ p
    if np.max(np.abs(residual)) > 1e-8:
        raise ArithmeticError("Riccati iteration did not converge")
    return p


def weights_of(p: np.ndarray) -> np.ndarray:
    """Quadratic-basis weights of ``V = e'Pe``: ``W_jj = P_jj``, ``W_jk = 2 P_jk``."""
    return np.array([p[j, k] if j == k else p[j, k] + p[k, j] for j, k in PAIRS])


def riccati_weights(g: Gains) -> np.ndarray:
    """The warm start: the ideal critic of the nominal error system."""
    p = care(error_dynamics(g), input_matrix(), g.q * np.eye(6), g.r_ctrl * np.eye(3))
    return weights_of(p)


def basis(e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``sigma(e)`` (21) and its gradient (21 x 6)."""
    sigma = e[_J] * e[_K]
    grad = np.zeros((len(PAIRS), 6))
    grad[_ROWS, _J] = e[_K]
    grad[_ROWS, _K] += e[_J]
    return sigma, grad


def sat(s: np.ndarray, eps: float) -> np.ndarray:
    """``sat(s / eps)``, or ``sign(s)`` for ``eps = 0``."""
    return np.clip(s / eps, -1.0, 1.0) if eps > 0 else np.sign(s)


def chi(abs_s: np.ndarray, g: Gains) -> np.ndarray:
    return np.where(abs_s > 1.0, g.alpha, np.where(abs_s < 1.0, g.beta, 0.5 * (g.alpha + g.beta)))


@dataclass
class Afxdo:
    """AFXDO (eq. 10-11), per error channel, with the spec's flight hardening."""

    g: Gains
    started: bool = False
    e_hat: np.ndarray = field(default_factory=lambda: np.zeros(6))
    e_tilde: np.ndarray = field(default_factory=lambda: np.zeros(6))
    delta_hat: np.ndarray = field(default_factory=lambda: np.zeros(6))
    lambda1: np.ndarray = field(default_factory=lambda: np.zeros(6))
    lambda2: np.ndarray = field(default_factory=lambda: np.zeros(6))
    known: np.ndarray = field(default_factory=lambda: np.zeros(6))

    def update(self, e: np.ndarray, dt: float, engaged: bool) -> np.ndarray:
        """Takes the measured error; returns ``Delta^`` (6). While not engaged the estimate
        re-anchors on the measurement and nothing adapts."""
        g = self.g
        if not self.started or not engaged:
            self.started = True
            self.e_hat = e.copy()
            self.e_tilde = np.zeros(6)
            return self.delta_hat
        prev = self.e_tilde
        pa = np.abs(prev)
        corr = dt * g.k1 * pa ** chi(pa, g) * np.sign(prev)
        corr = np.where(np.abs(corr) > 2.0 * pa, prev, corr)
        self.e_hat = self.e_hat + corr + dt * (
            self.known + self.delta_hat + self.lambda1 * g.r_obs * sat(prev, g.eps))
        et = e - self.e_hat
        a = np.abs(et)
        s = sat(et, g.eps)
        ah = np.abs(g.r_obs * s)
        self.delta_hat = self.delta_hat + dt * (g.k2 * ah ** chi(a, g) * s + self.lambda2 * s)
        gexp = 1.0 - 2.0 * g.beta
        self.lambda1 = np.minimum(self.lambda1 + dt * (g.l1 * a ** gexp + g.mu1), g.lambda_max)
        self.lambda2 = np.minimum(self.lambda2 + dt * (g.l2 * ah ** gexp + g.mu2), g.lambda_max)
        self.e_tilde = et
        return self.delta_hat


@dataclass
class Critic:
    """Critic-only ADP (eq. 22-30), quadratic basis, VLR learning rate."""

    g: Gains
    w: np.ndarray = field(default_factory=lambda: np.zeros(21))
    m: np.ndarray = field(default_factory=lambda: np.zeros((21, 21)))
    n: np.ndarray = field(default_factory=lambda: np.zeros(21))

    def __post_init__(self) -> None:
        self.a = error_dynamics(self.g)
        if self.g.warm_start:
            self.w = riccati_weights(self.g)

    def policy(self, grad: np.ndarray) -> np.ndarray:
        """``v_q = -1/2 R^-1 g' grad_sigma' W`` (eq. 26)."""
        return -0.5 / self.g.r_ctrl * (grad.T @ self.w)[3:6]

    def step(self, e: np.ndarray, dt: float, engaged: bool) -> np.ndarray:
        """Learns from this step when engaged; returns ``v_q`` with the updated weights."""
        g = self.g
        _, grad = basis(e)
        if engaged:
            v_q = self.policy(grad)
            e_dot = self.a @ e
            e_dot[3:6] += v_q
            phi = grad @ e_dot
            psi = g.q * float(e @ e) + g.r_ctrl * float(v_q @ v_q)
            decay = math.exp(-g.c * dt)
            inp = (1.0 - decay) / g.c
            self.m = decay * self.m + inp * np.outer(phi, phi)
            self.n = decay * self.n + (inp * psi) * phi
            h = dt * g.y0 * math.exp(-float(e @ e) / (g.delta * g.delta))
            w = np.linalg.solve(np.eye(21) + h * self.m, self.w - h * self.n)
            self.w = np.clip(w, -g.w_max, g.w_max)
        return self.policy(grad)


def limit(a: np.ndarray, g: Gains) -> np.ndarray:
    """Output limits on a NED kinematic acceleration (up = -z)."""
    up = min(max(-a[2], -g.a_down_max), g.a_up_max)
    h = a[0:2]
    h_max = min(g.a_h_max, (GRAVITY + up) * math.tan(g.tilt_max))
    hn = math.hypot(h[0], h[1])
    if hn > h_max:
        h = h * (h_max / hn)
    return np.array([h[0], h[1], -up])


@dataclass
class Baseline:
    """One control step per estimate: ``u = u_f + v_q - Delta^_v``, limited."""

    g: Gains = field(default_factory=Gains)

    def __post_init__(self) -> None:
        self.observer = Afxdo(self.g)
        self.critic = Critic(self.g)

    def step(self, p: np.ndarray, v: np.ndarray, p_d: np.ndarray, v_d: np.ndarray,
             a_d: np.ndarray, dt: float, engaged: bool) -> np.ndarray | None:
        """The limited NED acceleration for this estimate, or None when an input or the
        result is not finite (the caller then sends nothing and the state is unchanged)."""
        e = np.concatenate([p - p_d, v - v_d])
        if not (np.all(np.isfinite(e)) and np.all(np.isfinite(a_d)) and math.isfinite(dt)
                and dt > 0):
            return None
        saved = (self.observer.__dict__.copy(), self.critic.__dict__.copy())
        dhat = self.observer.update(e, dt, engaged)
        v_q = self.critic.step(e, dt, engaged)
        u_f = a_d - self.g.kp * e[0:3] - self.g.kv * e[3:6]
        u = limit(u_f + v_q - dhat[3:6], self.g)
        if not np.all(np.isfinite(u)) or not np.all(np.isfinite(self.critic.w)):
            self.observer.__dict__.update(saved[0])
            self.critic.__dict__.update(saved[1])
            return None
        self.observer.known = np.concatenate([e[3:6], u - a_d])
        return u
