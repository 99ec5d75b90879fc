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

The term passes the runtime-assurance monitor (:mod:`adaptive.controllers.monitor`), which
checks the net's inputs against the envelope of its training data (stored with the weights)
and blends new weights in: ``p_ctrl`` holds the previous weights beside the current ones and a
version counter (:meth:`NnAdrcController.install_weights`).
"""

from __future__ import annotations

import logging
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

log = logging.getLogger(__name__)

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
    ``p_ctrl = [ADRC gains (18), eso_assist_share, theta (layout.size), theta_prev
    (layout.size), weights_version, monitor bounds]``. Inputs in
    :data:`adaptive.nn.PAPER_INPUTS` order, outputs :data:`adaptive.nn.PAPER_OUTPUTS`.
    """

    name = "nn_adrc"
    term_signal = "du_nn"
    term_is_acceleration = True

    def __init__(self, config: NnAdrcConfig, model: GimbalModel,
                 torque_limit: NDArray[np.float64], timing: Timing, encoder: EncoderParams,
                 layout: MlpLayout | None = None) -> None:
        super().__init__(config, model, torque_limit, timing, encoder)
        self.layout = layout or MlpLayout()
        self.param_names = self.param_names + ("eso_assist_share",) + tuple(
            f"theta{k}" for k in range(self.layout.size)) + tuple(
            f"theta_prev{k}" for k in range(self.layout.size)) + ("weights_version",)
        self.n_theta = self.n_adrc_params + 1
        """Index of ``theta`` in ``p_ctrl`` (``theta_prev`` follows it, then the version)."""
        self._add_monitor(PAPER_INPUTS, blend=True)
        self.theta_: NDArray[np.float64] = self.null_theta(self.layout)
        self.envelope_: NDArray[np.float64] | None = None
        """The net's input envelope (minima, maxima; None: unknown, no envelope check)."""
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
        self.envelope_ = compensator.input_envelope_
        self.weights_meta_ = dict(metadata or {})
        if self.envelope_ is None:
            log.info("%s: the weights carry no input envelope; the monitor's envelope check "
                     "is off", self.name)

    @property
    def input_names(self) -> tuple[str, ...]:
        """What the network reads, in order."""
        return PAPER_INPUTS

    @property
    def output_names(self) -> tuple[str, ...]:
        """What the network gives, in order."""
        return PAPER_OUTPUTS

    def own_params(self) -> NDArray[np.float64]:
        """The ESO's share of the NN term (0 or 1), the network's parameters (twice: no blend
        in progress), weights version 0."""
        share = 1.0 if self.assisted_config.extra["eso_input"] == "total" else 0.0
        return np.concatenate([[share], self.theta_, self.theta_, [0.0]])

    def envelope(self) -> NDArray[np.float64] | None:
        """The net's input envelope (:attr:`envelope_`)."""
        return self.envelope_

    def install_weights(self, p_ctrl: NDArray[np.float64], theta: NDArray[np.float64],
                        revertible: bool = True) -> NDArray[np.float64]:
        """``p_ctrl`` with new network parameters ``theta``, blended in by the monitor: the
        acting ones become ``theta_prev`` and the version counts up. A new install during a
        blend starts from the net being blended in. ``revertible = False`` (weights that
        come back after a rollback) keeps the monitor from rolling them back to
        ``theta_prev`` (its ``rollback_s`` is 0 until the next install)."""
        out = np.array(p_ctrl, dtype=float)
        n, k = self.layout.size, self.n_theta
        out[k + n:k + 2 * n] = out[k:k + n]
        out[k:k + n] = theta
        out[k + 2 * n] += 1.0
        out[self.n_monitor_param + self.monitor.param_names.index("rta_rollback_s")] = (
            self.monitor_config.rollback_s if revertible else 0.0)
        return out

    def restore_weights(self, p_ctrl: NDArray[np.float64]) -> NDArray[np.float64]:
        """``p_ctrl`` after the monitor rolled new weights back: ``theta`` becomes
        ``theta_prev`` (the net acting since the rollback), the version unchanged, so that the
        next :meth:`install_weights` blends in from it."""
        out = np.array(p_ctrl, dtype=float)
        n, k = self.layout.size, self.n_theta
        out[k:k + n] = out[k + n:k + 2 * n]
        return out

    def weights_version(self, p_ctrl: ca.SX) -> ca.SX:
        """The ``weights_version`` entry of ``p_ctrl``."""
        return p_ctrl[self.n_theta + 2 * self.layout.size]

    def eso_assist_share(self, p_ctrl: ca.SX) -> ca.SX:
        """``p_ctrl`` entry: 0 feeds the ESO the ADRC's part, 1 the whole command."""
        return p_ctrl[self.n_adrc_params]

    def structure(self) -> dict[str, Any]:
        """The assisted structure plus the network shape (not its weights)."""
        return {**super().structure(), "layout": self.layout.to_dict(),
                **({"output_bound": self.output_bound} if self.output_bound is not None else {})}

    def raw_assist(self, u: ca.SX, xc: ca.SX, y: ca.SX | None, base: ca.SX, p_nom: ca.SX,
                   p_ctrl: ca.SX, truth: Mapping[str, ca.SX] | None = None
                   ) -> tuple[ca.SX, ca.SX, ca.SX | None, dict[str, ca.SX]]:
        """``du = MLP(r, r_dot, r_ddot; theta)`` with ``theta`` read from ``p_ctrl``, blended
        with ``theta_prev`` while new weights come in (clipped to ``+-output_bound`` if
        set); its torque ``M(v1) du`` at the CTM's inertia."""
        signals = self.estimate_signals(xc, y)
        x = ca.vertcat(signals["r_hat"], signals["rd_hat"], signals["rdd_hat"])
        n, k = self.layout.size, self.n_theta
        new = casadi_mlp(x, p_ctrl[k:k + n], self.layout)
        old = casadi_mlp(x, p_ctrl[k + n:k + 2 * n], self.layout)
        b = self.monitor.blend_weight(self.monitor_state(xc))
        du = ca.if_else(b >= 1, new, (1 - b) * old + b * new)
        if self.output_bound is not None:
            du = ca.fmin(ca.fmax(du, -self.output_bound), self.output_bound)
        M, _ = self.mass_bias(xc[0:2], xc[2:4], base, p_nom)
        return du, M @ du, x, signals
