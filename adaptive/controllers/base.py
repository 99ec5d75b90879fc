"""What every controller provides to the closed loop (a Protocol) and shared helpers."""

from __future__ import annotations

from typing import Any, Protocol

import casadi as ca
import numpy as np
from numpy.typing import NDArray

__all__ = ["Controller", "Timing", "ctm_with_saturation"]


class Timing(Protocol):
    """The part of the loop configuration a controller needs."""

    @property
    def mode(self) -> str:
        """``"continuous"`` or ``"discrete"``."""
        ...

    @property
    def dt(self) -> float:
        """Control step [s]."""
        ...

    @property
    def delay_steps(self) -> int:
        """Computation delay of the discrete mode [samples]."""
        ...


class Controller(Protocol):
    """A controller as the closed loop composes it.

    A controller is a pair of pure functions over its own state vector ``xc`` (in CasADi
    symbols): ``rhs`` for the ``continuous`` timing mode (its differential equations,
    integrated by RK4 together with the plant) and ``update`` for the ``discrete`` mode (one
    sampled step). Both see only sensor outputs ``y`` (encoder angles), the position
    reference and the base motion, and return the joint torque command after saturation.

    Its tunable numbers (gains, later network weights) are the **controller parameter
    vector** ``p_ctrl``, an input of the compiled loop like the plant parameters: a new
    tuning or new weights need no recompile. :meth:`params` gives the vector of the
    configuration; :meth:`structure` everything else that shapes the generated code (it keys
    the loop cache).
    """

    name: str
    state_names: tuple[str, ...]
    signal_names: tuple[str, ...]
    param_names: tuple[str, ...]

    def initial_state(self, y0: NDArray[np.float64], ref0: NDArray[np.float64]
                      ) -> NDArray[np.float64]:
        """Controller state at t = 0 from the first measurement and reference [rad]."""
        ...

    def params(self) -> NDArray[np.float64]:
        """The controller parameter vector of this configuration (``param_names`` order)."""
        ...

    def structure(self) -> dict[str, Any]:
        """Plain data fixing the generated code apart from ``p_ctrl`` (a cache-key part)."""
        ...

    def rhs(self, xc: ca.SX, y: ca.SX, ref: ca.SX, base: ca.SX, p_nom: ca.SX, p_ctrl: ca.SX
            ) -> tuple[ca.SX, ca.SX, dict[str, ca.SX]]:
        """``(xc_dot, tau_cmd, signals)`` for the continuous mode."""
        ...

    def update(self, xc: ca.SX, y: ca.SX, ref: ca.SX, base: ca.SX, p_nom: ca.SX,
               p_ctrl: ca.SX) -> tuple[ca.SX, ca.SX, dict[str, ca.SX]]:
        """``(xc_next, tau_cmd, signals)`` for one step of the discrete mode."""
        ...

    def config_dict(self) -> dict[str, Any]:
        """The configuration as plain data (for metadata and round trips)."""
        ...


def ctm_with_saturation(mass_bias: ca.Function, q: ca.SX, qd: ca.SX, u: ca.SX, base: ca.SX,
                        p_nom: ca.SX, torque_limit: NDArray[np.float64],
                        extra_torque: ca.SX | None = None) -> tuple[ca.SX, ca.SX, ca.SX]:
    """Computed Torque Model (Fig. 2) with the drives' torque limits.

    ``tau = M(q) u - h(q, qd, base) (+ extra_torque)`` is the inverse of Eq. 1 for the nominal
    parameters (plus, for CTM-ADRC, Fig. 8, a torque added after the CTM). The command is
    clipped to ``+-torque_limit``; ``u_applied = u + M^-1 (tau_sat - tau)`` is the
    acceleration command ``u`` after saturation, what the ESO must be told was applied (it
    equals ``u`` whenever nothing saturates; ``extra_torque`` is not part of it).

    Returns
    -------
    tau : ca.SX, shape (2,)
        CTM torque before saturation [N m].
    tau_sat : ca.SX, shape (2,)
        Torque command after saturation [N m].
    u_applied : ca.SX, shape (2,)
        Acceleration command after saturation [rad/s^2].
    """
    M, h = mass_bias(q, qd, base, p_nom)
    tau = M @ u - h
    if extra_torque is not None:
        tau = tau + extra_torque
    lim = ca.DM(torque_limit)
    tau_sat = ca.fmax(ca.fmin(tau, lim), -lim)
    return tau, tau_sat, u + ca.solve(M, tau_sat - tau)
