"""CTM-ADRC (paper Sec. III-C, Fig. 8): the legacy ADRC plus a second CTM on the plant outputs.

The first CTM turns the ADRC's command into ``T1 = M(v1) u - h(v1, v2)``; the second is fed
the plant's motion, ``T2 = M(r) r_ddot - h(r, r_dot)``, which for a nominal model close to the
plant is the torque that actually acted, motor plus joint disturbance. The command is
``T1 + g dT`` with ``dT = T1 - T2`` (the paper: ``g = 1``).

Two variants:

``ctm_adrc``
    ``r, r_dot, r_ddot`` from the encoder-based estimator (what hardware can do).
``ctm_adrc_ideal``
    the paper's ideal one with the plant's true angles, rates and acceleration (an oracle).
    In this plant the drives' current loops make the acceleration a function of the plant
    state (the currents), not of the torque being computed, so there is no algebraic loop to
    solve: the loop reads it at every RK4 stage (continuous) or sample (discrete).

Why a gain ``g`` on ``dT``. With ``T2 ~ tau_motor + T_d`` and ``tau_motor`` following the
command, the loop is ``tau = (1 + g) T1 - g (tau_motor + T_d)``: in equilibrium
``tau = T1 - g / (1 + g) T_d`` (half the disturbance at ``g = 1``, the rest is left to the
ESO). In continuous mode the current loop (bandwidth ``omega_i``) makes this a first-order
lag with pole ``-(1 + g) omega_i``, stable for every ``g >= 0``. Sampled (``dt``, one sample
of computation delay), the motor torque at ``t_k`` follows the command computed at
``t_{k-2}`` through the current loop's step response ``a = exp(-omega_i dt)``:
``tau_m,k = a tau_m,k-1 + (1 - a) tau_{k-2}`` and ``tau_k = -g tau_m,k + ...`` give
``z^2 - a z + g (1 - a) = 0``, poles at ``|z| = sqrt(g (1 - a))`` near ``+-j``: a ring at a
quarter of the sampling rate. With the 500 Hz current loops (``a = 0.04``) ``g = 1`` puts
them at ``|z| = 0.98`` (the edge of stability: a 250 Hz ring decaying over ~50 samples, which
the noise keeps excited); ``g = 0.5`` at 0.69 (1 % in 13 samples). The estimated variant adds
the estimator's lag. The shipped tables use ``g = 1`` in continuous mode (the paper) and
``g = 0.5`` in discrete mode; ``g`` is part of ``p_ctrl``. The test suite checks that the
discrete loop with ``g = 0.5`` keeps the torque's 250 Hz content at the ADRC's level while
``g = 1`` rings.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from codegen import GimbalModel

from ..hardware import EncoderParams
from .assisted import AssistedAdrc, AssistedConfig
from .base import Timing

__all__ = ["CtmAdrcConfig", "CtmAdrcController", "IdealCtmAdrcController"]


class CtmAdrcConfig(AssistedConfig):
    """Configuration of CTM-ADRC: the assisted ADRC plus ``dtau_gain = [g_a, g_e]``."""

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str,
                  own: frozenset[str] = frozenset({"dtau_gain"})) -> CtmAdrcConfig:
        """Read ``{adrc, estimator, dtau_gain}``."""
        cfg = super().from_dict(d, source, own)
        g = cfg.extra["dtau_gain"]
        if (not isinstance(g, list) or len(g) != 2 or not all(
                isinstance(v, int | float) and not isinstance(v, bool) and 0 <= v <= 1
                for v in g)):
            raise ValueError(f"{source}: dtau_gain = {g!r} must be two numbers in [0, 1] "
                             "[azimuth, elevation]")
        return cls(cfg.adrc, cfg.estimator_model, cfg.estimator_bandwidth_hz,
                   {"dtau_gain": [float(v) for v in g]})


class CtmAdrcController(AssistedAdrc):
    """ADRC + CTM with the second CTM's torque difference on estimated signals (Fig. 8).

    Notes
    -----
    ``p_ctrl = [ADRC gains (18), g_a, g_e, monitor bounds]``.
    """

    name = "ctm_adrc"
    term_signal = "dtau_ctm"

    def __init__(self, config: CtmAdrcConfig, model: GimbalModel,
                 torque_limit: NDArray[np.float64], timing: Timing,
                 encoder: EncoderParams) -> None:
        super().__init__(config, model, torque_limit, timing, encoder)
        self.param_names = self.param_names + ("dtau_gain_a", "dtau_gain_e")
        self._add_monitor()

    def own_params(self) -> NDArray[np.float64]:
        """The two ``dT`` gains."""
        return np.asarray(self.assisted_config.extra["dtau_gain"], dtype=float)

    def plant_motion(self, xc: ca.SX, y: ca.SX | None,
                     truth: Mapping[str, ca.SX] | None) -> tuple[ca.SX, ca.SX, ca.SX]:
        """``(r, r_dot, r_ddot)`` fed to the second CTM: the estimates."""
        return self.estimates(xc, y)

    def raw_assist(self, u: ca.SX, xc: ca.SX, y: ca.SX | None, base: ca.SX, p_nom: ca.SX,
                   p_ctrl: ca.SX, truth: Mapping[str, ca.SX] | None = None
                   ) -> tuple[ca.SX, ca.SX, ca.SX | None, dict[str, ca.SX]]:
        """``dtau = g (T1 - T2)`` (module docstring), a torque already."""
        signals = self.estimate_signals(xc, y)
        v1, v2 = xc[0:2], xc[2:4]
        M1, h1 = self.mass_bias(v1, v2, base, p_nom)
        r, rd, rdd = self.plant_motion(xc, y, truth)
        M2, h2 = self.mass_bias(r, rd, base, p_nom)
        gain = p_ctrl[self.n_adrc_params:self.n_adrc_params + 2]
        dtau = gain * ((M1 @ u - h1) - (M2 @ rdd - h2))
        return dtau, dtau, None, signals


class IdealCtmAdrcController(CtmAdrcController):
    """The paper's ideal CTM-ADRC: the second CTM sees the plant's true motion (an oracle)."""

    name = "ctm_adrc_ideal"
    reads_truth = True

    def plant_motion(self, xc: ca.SX, y: ca.SX | None,
                     truth: Mapping[str, ca.SX] | None) -> tuple[ca.SX, ca.SX, ca.SX]:
        """The true ``(q, qd, qdd)`` the loop passes in."""
        if truth is None:
            raise ValueError(f"{self.name} needs the loop to pass the plant's true motion")
        return truth["q"], truth["qd"], truth["qdd"]
