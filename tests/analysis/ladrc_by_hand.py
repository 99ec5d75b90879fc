"""The linear ADRC loop written out by hand, for checking analysis.linear_loop independently.

Continuous: the LADRC's feedback part in closed form, ``u = C_r r - C_y y`` with

    C_y(s) = ((kp l1 + kd l2 + l3) s^2 + (kp l2 + kd l3) s + kp l3)
             / (b0 s (s^2 + (l1 + kd) s + (l2 + kd l1 + kp)))

(eliminate z from the ESO with ``u`` substituted: a textbook result, e.g. Tian and Gao's
frequency-domain LADRC), and the axis plant ``b wi / (s^2 (s + wi))``. Discrete: one sample
of the sampled loop as plain statements (zero-order-hold plant by the matrix exponential of
the augmented system, forward-Euler ESO told the command that acts now, ``delay`` samples of
computation delay), so that the closed-loop map is read off by applying it.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import scipy.linalg
from scipy.optimize import brentq


def feedback_controller(s: np.ndarray, gains: tuple[float, float, float], kp: float, kd: float,
                        b0: float) -> np.ndarray:
    """``C_y(s)`` of the linear ADRC (closed form of the module docstring)."""
    l1, l2, l3 = gains
    num = (kp * l1 + kd * l2 + l3) * s**2 + (kp * l2 + kd * l3) * s + kp * l3
    return num / (b0 * s * (s**2 + (l1 + kd) * s + (l2 + kd * l1 + kp)))


def axis_plant(s: np.ndarray, b: float, wi: float | None) -> np.ndarray:
    """``b / s^2``, behind the current loop's lag ``wi / (s + wi)`` if ``wi`` is given."""
    lag = 1.0 if wi is None else wi / (s + wi)
    return b * lag / s**2


def continuous_loop(gains: tuple[float, float, float], kp: float, kd: float, b0: float,
                    wi: float | None, k: float = 1.0) -> Callable[[np.ndarray], np.ndarray]:
    """``w -> k C_y(jw) P(jw)``: the loop broken at the plant input, plant gain ``k b0``."""
    def loop(w: np.ndarray) -> np.ndarray:
        s = 1j * np.asarray(w, dtype=float)
        return k * feedback_controller(s, gains, kp, kd, b0) * axis_plant(s, 1.0, wi)

    return loop


def margins(loop: Callable[[np.ndarray], np.ndarray]) -> dict[str, float]:
    """Gain margins ``lower``/``upper`` (0/inf if none), the smallest phase margin ``pm``
    [deg] at its crossover ``wgc`` [rad/s], and ``ms`` of a continuous loop: phase crossovers
    by root finding on Im L = 0 with Re L < 0, gain crossovers on |L| = 1, Ms on a dense
    grid."""
    w = np.geomspace(1e-2, 1e6, 200_001)
    lw = loop(w)

    def roots(f: Callable[[float], float], sign: np.ndarray) -> list[float]:
        idx = np.flatnonzero(np.sign(sign[:-1]) != np.sign(sign[1:]))
        return [brentq(f, w[i], w[i + 1], xtol=1e-14 * w[i]) for i in idx]

    factors = np.array([-1.0 / loop(x).real for x in roots(lambda x: loop(x).imag, lw.imag)
                        if loop(x).real < 0])
    crossings = [(((math.degrees(np.angle(loop(x))) + 360.0) % 360.0) - 180.0, x)
                 for x in roots(lambda x: abs(loop(x)) - 1.0, np.abs(lw) - 1.0)]
    pm, wgc = min(crossings)
    return {"lower": factors[factors < 1].max() if np.any(factors < 1) else 0.0,
            "upper": factors[factors > 1].min() if np.any(factors > 1) else math.inf,
            "pm": pm, "wgc": wgc, "ms": float(np.max(1.0 / np.abs(1.0 + lw)))}


def zoh_plant(b: float, wi: float | None, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact sampled plant, state ``[q, qd]`` or ``[q, qd, a]`` (``a`` the lagged command)."""
    if wi is None:
        a = np.array([[0.0, 1.0], [0.0, 0.0]])
        bb = np.array([0.0, b])
    else:
        a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, b], [0.0, 0.0, -wi]])
        bb = np.array([0.0, 0.0, wi])
    n = a.shape[0]
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n], aug[:n, n] = a, bb
    e = scipy.linalg.expm(aug * dt)
    return e[:n, :n], e[:n, n]


class SampledLoop:
    """The sampled ADRC loop, state ``[plant, z1, z2, z3, buffer (oldest first)]``."""

    def __init__(self, gains: tuple[float, float, float], kp: float, kd: float, b0: float,
                 b: float, wi: float | None, dt: float, delay: int) -> None:
        self.l, self.kp, self.kd, self.b0, self.dt, self.delay = gains, kp, kd, b0, dt, delay
        self.ad, self.bd = zoh_plant(b, wi, dt)
        self.n_p = self.ad.shape[0]
        self.n = self.n_p + 3 + delay

    def step(self, x: np.ndarray, r: float) -> tuple[np.ndarray, float, float]:
        """One sample: next state, the measured angle and the command computed."""
        l1, l2, l3 = self.l
        xp, (z1, z2, z3), buf = x[:self.n_p], x[self.n_p:self.n_p + 3], x[self.n_p + 3:]
        y = xp[0]
        u = (self.kp * (r - z1) - self.kd * z2 - z3) / self.b0
        acting = buf[0] if self.delay else u
        e = y - z1
        z = [z1 + self.dt * (z2 + l1 * e),
             z2 + self.dt * (z3 + self.b0 * acting + l2 * e),
             z3 + self.dt * l3 * e]
        nxt = np.concatenate([self.ad @ xp + self.bd * acting, z, [*buf[1:], u][:self.delay]])
        return nxt, y, u

    def matrix(self) -> np.ndarray:
        """The closed-loop map (r = 0), column by column."""
        return np.column_stack([self.step(e, 0.0)[0] for e in np.eye(self.n)])

    def step_response(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``y`` and ``u`` over ``n`` samples after a unit reference step at sample 0."""
        x = np.zeros(self.n)
        ys, us = np.empty(n), np.empty(n)
        for k in range(n):
            x, ys[k], us[k] = self.step(x, 1.0)
        return ys, us
