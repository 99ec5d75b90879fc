"""Fixed-step integrators for the closed loop, written over CasADi symbols.

``f(x, theta)`` is a right-hand side in symbols; ``theta`` in [0, 1] is the position within
the control step (it interpolates the reference and the base motion). Two schemes:

:func:`rk4`
    Classical RK4 (ODE4) in ``n_sub`` equal sub-steps. Its real-axis stability ends at
    ``lam h = 2.785``, so the 500 Hz current loops alone need four sub-steps per 1 ms.
:func:`etdrk4`
    Exponential time-differencing RK4 for ``x' = A x + N(x, t)`` (Cox and Matthews [1]_, with
    Krogstad's stages [2]_, which reduce less in order when ``N`` varies within the step):
    the stiff linear part ``A`` (a few small blocks, :class:`StiffBlock`) is integrated
    exactly through ``exp(h A)`` and the ``phi`` functions, the rest ``N = f - A x`` by an
    RK4-like combination of four evaluations of ``f``. It is exact for constant ``N`` (a held
    current command reaches its steady state exactly) and equals classical RK4 on the
    states outside the blocks. A block may have several matrices (modes, e.g. a voltage
    limit that removes the PI from the current loop); the mode at the start of the step picks
    one, and ``N`` absorbs the difference if the mode changes within the step.

References
----------
.. [1] S. M. Cox and P. C. Matthews, "Exponential time differencing for stiff systems,"
   J. Comput. Phys. 176, 430-455, 2002 (Eq. 26-29).
.. [2] S. Krogstad, "Generalized integrating factor methods for stiff PDEs," J. Comput. Phys.
   203, 72-88, 2005; tableau as in M. Hochbruck and A. Ostermann, "Exponential
   integrators," Acta Numerica 19, 209-286, 2010.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import NDArray

__all__ = ["StiffBlock", "rk4", "etdrk4", "phi_functions"]

Rhs = Callable[[ca.SX, float], ca.SX]


@dataclass(frozen=True)
class StiffBlock:
    """A stiff linear part ``A`` of the right-hand side acting on a few states."""

    index: tuple[int, ...]
    """State indices the block acts on (rows and columns of ``A``)."""
    matrices: tuple[NDArray[np.float64], ...]
    """``A`` per mode, each ``(len(index), len(index))`` [1/s]."""
    mode: ca.SX
    """Mode number (0, 1, ...) as a symbolic function of the step's start values."""


def phi_functions(z: NDArray[np.float64]) -> list[NDArray[np.float64]]:
    """``[exp(Z), phi1(Z), phi2(Z), phi3(Z)]`` with ``phi_k(Z) = sum_j Z^j / (j + k)!``.

    Read off the first block row of the exponential of the augmented matrix
    ``[[Z, I, 0, 0], [0, 0, I, 0], [0, 0, 0, I], [0, 0, 0, 0]]`` (exact for singular ``Z``).
    """
    import scipy.linalg  # imported here: a quarter second that reading a scenario need not pay

    n = z.shape[0]
    aug = np.zeros((4 * n, 4 * n))
    aug[:n, :n] = z
    for k in range(3):
        aug[k * n:(k + 1) * n, (k + 1) * n:(k + 2) * n] = np.eye(n)
    top = scipy.linalg.expm(aug)[:n]
    return [top[:, k * n:(k + 1) * n] for k in range(4)]


def rk4(f: Rhs, x: ca.SX, n_sub: int, theta0: float = 0.0, span: float = 1.0,
        h: float = 1.0) -> ca.SX:
    """Classical RK4 over ``theta`` in ``[theta0, theta0 + span]`` in ``n_sub`` sub-steps.

    ``h`` is the time length of the whole span [s] (the sub-step is ``h / n_sub``).
    """
    dth, hs = span / n_sub, h / n_sub
    for k in range(n_sub):
        th = theta0 + k * dth
        k1 = f(x, th)
        k2 = f(x + hs / 2 * k1, th + dth / 2)
        k3 = f(x + hs / 2 * k2, th + dth / 2)
        k4 = f(x + hs * k3, th + dth)
        x = x + hs / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


class _LinearOps:
    """The ETDRK4 matrix functions of every block, applied to symbolic vectors.

    Each block's matrices are selected by its mode once (entry by entry), then applied as
    plain products: the mode is fixed over the step.
    """

    def __init__(self, blocks: Sequence[StiffBlock], n: int, h: float) -> None:
        self.blocks = blocks
        self.n = n
        names = ("A", "E2", "P1h", "P2h", "E", "P1", "P2", "F1", "F2", "F3")
        self.selected: list[dict[str, ca.SX]] = []
        for b in blocks:
            per_mode = []
            for a in b.matrices:
                e2, p1h, p2h, _ = phi_functions(h / 2 * a)
                e, p1, p2, p3 = phi_functions(h * a)
                per_mode.append(dict(zip(names, (a, e2, p1h, p2h, e, p1, p2, p1 - 3 * p2 + 4 * p3,
                                                 p2 - 2 * p3, -p2 + 4 * p3), strict=True)))
            chosen = {}
            for name in names:
                m = ca.SX(ca.DM(per_mode[-1][name]))
                for k in range(len(per_mode) - 2, -1, -1):
                    m = ca.if_else(b.mode == k, ca.DM(per_mode[k][name]), m)
                chosen[name] = m
            self.selected.append(chosen)
        #: the same functions of A = 0, for the states outside every block
        self.scalar = dict(zip(names, (0.0, 1.0, 1.0, 0.5, 1.0, 1.0, 0.5, 1 / 6, 1 / 6, 1 / 6),
                               strict=True))

    def apply(self, name: str, v: ca.SX) -> ca.SX:
        """Matrix function ``name`` of the step (``A``, ``E2`` = exp(hA/2), ``P1h``, ``P2h`` =
        phi1, phi2 (hA/2), ``E``, ``P1``, ``P2``, ``F1..F3``) times ``v``."""
        out = [v[k] * self.scalar[name] for k in range(self.n)]
        for b, chosen in zip(self.blocks, self.selected, strict=True):
            res = ca.mtimes(chosen[name], ca.vertcat(*(v[k] for k in b.index)))
            for r, k in enumerate(b.index):
                out[k] = res[r]
        return ca.vertcat(*out)


def etdrk4(f: Rhs, x: ca.SX, blocks: Callable[[ca.SX, float], Sequence[StiffBlock]],
           n_sub: int, h: float) -> ca.SX:
    """ETDRK4 over the control step (``theta`` 0 to 1) in ``n_sub`` steps.

    Parameters
    ----------
    f : callable
        ``f(x, theta)``, the full right-hand side (the linear parts included).
    x : ca.SX
        State at the start of the control step.
    blocks : callable
        ``blocks(x, theta)``: the stiff linear parts (disjoint index sets) with their modes
        at state ``x`` and time ``theta``; evaluated at the start of each step.
    n_sub : int
        Steps per control step.
    h : float
        Length of the control step [s].

    Returns
    -------
    ca.SX
        State at the end of the control step.
    """
    hs, dth = h / n_sub, 1.0 / n_sub
    for k in range(n_sub):
        th = k * dth
        ops = _LinearOps(blocks(x, th), x.numel(), hs)

        def nonlinear(v: ca.SX, theta: float, ops: _LinearOps = ops) -> ca.SX:
            return f(v, theta) - ops.apply("A", v)

        n_u = nonlinear(x, th)
        e2x = ops.apply("E2", x)
        a = e2x + hs / 2 * ops.apply("P1h", n_u)
        n_a = nonlinear(a, th + dth / 2)
        # Krogstad's stages b and c (Cox-Matthews' own gave 1.4x the MTE error on Example 1)
        b = a + hs * ops.apply("P2h", n_a - n_u)
        n_b = nonlinear(b, th + dth / 2)
        c = ops.apply("E", x) + hs * ops.apply("P1", n_u) + 2 * hs * ops.apply("P2", n_b - n_u)
        n_c = nonlinear(c, th + dth)
        x = (ops.apply("E", x) + hs * (ops.apply("F1", n_u) + 2 * ops.apply("F2", n_a + n_b)
                                       + ops.apply("F3", n_c)))
    return x
