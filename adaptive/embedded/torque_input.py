"""A controller that passes its reference input through as the torque command.

The closed loop's discrete step with this controller and no computation delay is the plant
over one control step under a held torque command: the plant step of every discrete run,
taken from the loop itself rather than written again. The plant FMU
(:mod:`adaptive.embedded.fmu`) is generated from it, and an open-loop run of the loop with it
is the FMU's reference.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

__all__ = ["TorqueInput"]


class TorqueInput:
    """Stateless "controller" whose torque command is the loop's reference ``ref`` [N m].

    It has no state, no parameters and no signals; in the ``discrete`` mode with
    ``delay_steps = 0`` the loop applies ``ref`` at the start of each step and holds it over
    the step (zero-order hold), as it holds a real controller's command.
    """

    name = "torque_input"
    state_names: tuple[str, ...] = ()
    signal_names: tuple[str, ...] = ()
    param_names: tuple[str, ...] = ()

    def initial_state(self, y0: NDArray[np.float64], ref0: NDArray[np.float64]
                      ) -> NDArray[np.float64]:
        """No state: an empty vector."""
        return np.zeros(0)

    def params(self) -> NDArray[np.float64]:
        """No parameters: an empty vector."""
        return np.zeros(0)

    def structure(self) -> dict[str, Any]:
        """The code depends on nothing but the name."""
        return {"name": self.name}

    def rhs(self, xc: ca.SX, y: ca.SX, ref: ca.SX, base: ca.SX, p_nom: ca.SX, p_ctrl: ca.SX
            ) -> tuple[ca.SX, ca.SX, dict[str, ca.SX]]:
        """``(no state derivative, tau = ref, no signals)``."""
        return ca.SX(0, 1), ref, {}

    def update(self, xc: ca.SX, y: ca.SX, ref: ca.SX, base: ca.SX, p_nom: ca.SX,
               p_ctrl: ca.SX) -> tuple[ca.SX, ca.SX, dict[str, ca.SX]]:
        """``(no state, tau = ref, no signals)``."""
        return ca.SX(0, 1), ref, {}

    def config_dict(self) -> dict[str, Any]:
        """No configuration."""
        return {}
