"""NN-ADRC (paper Sec. III-B, Fig. 7): the legacy ADRC plus a neural compensating acceleration.

``torque = CTM(u0 + Delta r_ddot_NN)``: the MLP (:mod:`adaptive.nn`) maps the estimated
``(r, r_dot, r_ddot)`` of both axes to the compensating accelerations ``Delta r_ddot`` that
the training runs measured (Fig. 6), and they are added to the ADRC's acceleration command
``u0`` before the CTM. The MLP is written in CasADi (:func:`adaptive.nn.casadi_mlp`) and its
flat parameter vector (weights and normalisation) is the tail of the controller parameter
vector ``p_ctrl``, so new weights (a retrained or online-updated net) need no recompile.

The ESO is fed the ADRC's part of the command only (``u0`` after saturation, ``eso_input =
"adrc"``): with ``qdd = u0 + du + f`` the ESO's model ``qdd = u + z3`` then puts into ``z3``
what the NN leaves, ``du + f``, which is zero for a perfect net. Fed the whole command
(``eso_input = "total"``, entry ``eso_assist_share = 1`` of ``p_ctrl``) the ESO would
estimate ``f`` itself and the ADRC would cancel it a second time on top of the NN (the test
suite shows the difference on a short run).

With no weights (:meth:`NnAdrcController.null_theta`) the network outputs exactly zero and
the controller is the legacy ADRC with an estimator riding along: the training runs use it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from codegen import GimbalModel

from ..hardware import EncoderParams
from ..nn.layout import PAPER_INPUTS, PAPER_OUTPUTS, MlpLayout, casadi_mlp
from .assisted import AssistedAdrc, AssistedConfig
from .base import Timing

if TYPE_CHECKING:                       # torch is imported only where a network is used
    from ..nn.mlp import MlpCompensator

__all__ = ["NnAdrcConfig", "NnAdrcController"]

_ESO_INPUTS = ("adrc", "total")


class NnAdrcConfig(AssistedConfig):
    """Configuration of NN-ADRC: the assisted ADRC plus ``eso_input`` (``"adrc"``/``"total"``)."""

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str,
                  own: frozenset[str] = frozenset({"eso_input"})) -> NnAdrcConfig:
        """Read ``{adrc, estimator, eso_input}``."""
        cfg = super().from_dict(d, source, own)
        if cfg.extra["eso_input"] not in _ESO_INPUTS:
            raise ValueError(f"{source}: eso_input = {cfg.extra['eso_input']!r}; allowed: "
                             f"{list(_ESO_INPUTS)}")
        return cls(cfg.adrc, cfg.estimator_model, cfg.estimator_bandwidth_hz, cfg.extra)


class NnAdrcController(AssistedAdrc):
    """ADRC + CTM with the MLP's compensating acceleration (Fig. 7).

    Parameters
    ----------
    config : NnAdrcConfig
    model, torque_limit, timing, encoder
        As :class:`~adaptive.controllers.assisted.AssistedAdrc`.
    layout : MlpLayout, optional
        Network shape (default the paper's 6 -> 20 -> 20 -> 2).

    Notes
    -----
    ``p_ctrl = [ADRC gains (18), eso_assist_share, theta (layout.size)]``. Inputs in
    :data:`adaptive.nn.PAPER_INPUTS` order, outputs :data:`adaptive.nn.PAPER_OUTPUTS`.
    """

    name = "nn_adrc"

    def __init__(self, config: NnAdrcConfig, model: GimbalModel,
                 torque_limit: NDArray[np.float64], timing: Timing, encoder: EncoderParams,
                 layout: MlpLayout | None = None) -> None:
        super().__init__(config, model, torque_limit, timing, encoder)
        self.layout = layout or MlpLayout()
        self.signal_names = self.signal_names + ("du_nn",)
        self.param_names = self.param_names + ("eso_assist_share",) + tuple(
            f"theta{k}" for k in range(self.layout.size))
        self.theta_: NDArray[np.float64] = self.null_theta(self.layout)
        self.weights_meta_: dict[str, Any] = {"weights": "none (zero compensator)"}
        self.output_bound: float | None = None
        """Clip of each compensating acceleration [rad/s^2] (None: unbounded); set before the
        loop is built (it shapes the generated code). The online trainer sets it, so that no
        net it proposes can command more than its bound anywhere."""

    @staticmethod
    def null_theta(layout: MlpLayout) -> NDArray[np.float64]:
        """A network whose output is exactly zero (``y_std = 0``; ``x_std = 1``)."""
        theta = np.zeros(layout.size)
        theta[layout.block("x_std")] = 1.0
        return theta

    def set_compensator(self, compensator: MlpCompensator,
                        metadata: Mapping[str, Any] | None = None) -> None:
        """Use a trained network (its flat parameters go into :meth:`params`)."""
        if compensator.layout != self.layout:
            raise ValueError(f"{self.name}: network layout {compensator.layout} does not match "
                             f"the controller's {self.layout}")
        self.theta_ = np.asarray(compensator.flat_parameters(), dtype=float)
        self.weights_meta_ = dict(metadata or {})

    @property
    def input_names(self) -> tuple[str, ...]:
        """What the network reads, in order."""
        return PAPER_INPUTS

    @property
    def output_names(self) -> tuple[str, ...]:
        """What the network gives, in order."""
        return PAPER_OUTPUTS

    def params(self) -> NDArray[np.float64]:
        """ADRC gains, the ESO's share of the NN term (0 or 1), the network's parameters."""
        share = 1.0 if self.assisted_config.extra["eso_input"] == "total" else 0.0
        return np.concatenate([super().params(), [share], self.theta_])

    def eso_assist_share(self, p_ctrl: ca.SX) -> ca.SX:
        """``p_ctrl`` entry: 0 feeds the ESO the ADRC's part, 1 the whole command."""
        return p_ctrl[self.n_adrc_params]

    def structure(self) -> dict[str, Any]:
        """The assisted structure plus the network shape (not its weights)."""
        return {**super().structure(), "layout": self.layout.to_dict(),
                **({"output_bound": self.output_bound} if self.output_bound is not None else {})}

    def assist(self, u: ca.SX, xc: ca.SX, y: ca.SX | None, base: ca.SX, p_nom: ca.SX,
               p_ctrl: ca.SX, truth: Mapping[str, ca.SX] | None = None
               ) -> tuple[ca.SX | None, ca.SX | None, dict[str, ca.SX]]:
        """``du = MLP(r, r_dot, r_ddot; theta)`` with ``theta`` read from ``p_ctrl`` (clipped
        to ``+-output_bound`` if set)."""
        signals = self.estimate_signals(xc, y)
        x = ca.vertcat(signals["r_hat"], signals["rd_hat"], signals["rdd_hat"])
        theta = p_ctrl[self.n_adrc_params + 1:self.n_adrc_params + 1 + self.layout.size]
        du = casadi_mlp(x, theta, self.layout)
        if self.output_bound is not None:
            du = ca.fmin(ca.fmax(du, -self.output_bound), self.output_bound)
        signals["du_nn"] = du
        return du, None, signals
