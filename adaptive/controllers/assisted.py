"""What NN-ADRC and CTM-ADRC share: the legacy ADRC plus an encoder-based estimator.

Both assisted controllers (paper Sec. III-B, III-C, Figs. 7 and 8) keep the classical ADRC
(:class:`~adaptive.controllers.adrc.AdrcController`, same gains) and add a term through its
:meth:`~adaptive.controllers.adrc.AdrcController.assist` hook. The term needs the gimbal's
angles, rates and accelerations, which a real gimbal does not measure beyond its encoders, so
both carry a :class:`~adaptive.estimator.KinematicEstimator` whose states follow the ADRC's
in the controller state vector. In ``continuous`` mode the estimator's differential equations
are integrated with everything else and the assist reads its states; in ``discrete`` mode
the assist reads the posterior of the current sample, built from encoder samples up to
``t_k`` only: nothing in it depends on the torque being computed, so there is no algebraic
loop (the acceleration it holds is that of the previous sample interval).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from codegen import GimbalModel
from codegen.validation import require_keys

from ..estimator import EstimatorConfig, KinematicEstimator
from ..hardware import EncoderParams
from .adrc import AdrcConfig, AdrcController
from .base import Timing

__all__ = ["AssistedAdrc", "AssistedConfig", "ESTIMATE_SIGNALS"]

#: Signals every assisted controller reports: the estimator's outputs (each shape (2,)).
ESTIMATE_SIGNALS = ("r_hat", "rd_hat", "rdd_hat")


@dataclass(frozen=True)
class AssistedConfig:
    """Configuration shared by the assisted controllers."""

    adrc: AdrcConfig
    """The legacy ADRC that is assisted (the ``[adrc]`` table, unchanged)."""
    estimator_model: str
    """Kinematic model of the estimator (:data:`adaptive.estimator.ESTIMATOR_MODELS`)."""
    estimator_bandwidth_hz: float
    """Bandwidth of the estimator [Hz] (:class:`adaptive.estimator.EstimatorConfig`)."""
    extra: dict[str, Any]
    """The variant's own entries (checked by the variant)."""

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str,
                  own: frozenset[str] = frozenset()) -> AssistedConfig:
        """Read ``{adrc = {...}, estimator = {model, bandwidth_hz}, <own keys>}``."""
        require_keys(d, {"adrc", "estimator", *own}, source)
        est = d["estimator"]
        require_keys(est, {"model", "bandwidth_hz"}, f"{source}.estimator")
        bw = est["bandwidth_hz"]
        if isinstance(bw, bool) or not isinstance(bw, int | float):
            raise ValueError(f"{source}.estimator: bandwidth_hz = {bw!r} must be a number [Hz]")
        return cls(AdrcConfig.from_dict(d["adrc"], f"{source}.adrc"), str(est["model"]),
                   float(bw), {k: d[k] for k in own})

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form; :meth:`from_dict` of it gives an equal object."""
        return {"adrc": self.adrc.to_dict(), **self.extra,
                "estimator": {"model": self.estimator_model,
                              "bandwidth_hz": self.estimator_bandwidth_hz}}


class AssistedAdrc(AdrcController):
    """ADRC + estimator; subclasses implement :meth:`assist` (the base adds nothing).

    Parameters
    ----------
    config : AssistedConfig
    model : GimbalModel
    torque_limit : ndarray, shape (2,)
        Largest drive torques [N m].
    timing : Timing
    encoder : EncoderParams
        The encoders the estimator reads (its measurement noise, :mod:`adaptive.estimator`).
    """

    def __init__(self, config: AssistedConfig, model: GimbalModel,
                 torque_limit: NDArray[np.float64], timing: Timing,
                 encoder: EncoderParams) -> None:
        super().__init__(config.adrc, model, torque_limit, timing)
        self.assisted_config = config
        self.estimator = KinematicEstimator(EstimatorConfig.from_encoder(
            encoder, timing.dt, config.estimator_model, config.estimator_bandwidth_hz))
        self.n_adrc_states = len(self.state_names)
        self.n_adrc_params = len(self.param_names)
        self.state_names = self.state_names + self.estimator.state_names
        self.signal_names = self.signal_names + ESTIMATE_SIGNALS

    @classmethod
    def build(cls, config: AssistedConfig, plant: Any, timing: Timing) -> AssistedAdrc:
        """The controller for a :class:`~adaptive.plant.GimbalPlant` (its encoders)."""
        return cls(config, plant.model, plant.torque_limits, timing, plant.hardware.encoder)

    def config_dict(self) -> dict[str, Any]:
        """The configuration as plain data."""
        return self.assisted_config.to_dict()

    def structure(self) -> dict[str, Any]:
        """The ADRC's structure plus the estimator's design (its gains are constants; the
        variants' own numbers are in ``p_ctrl``)."""
        return {**super().structure(), "estimator": self.estimator.config.to_dict()}

    def initial_state(self, y0: NDArray[np.float64], ref0: NDArray[np.float64]
                      ) -> NDArray[np.float64]:
        """The ADRC's initial state; the estimator at the first measurement, at rest."""
        x = super().initial_state(y0, ref0)
        x[self.n_adrc_states:] = self.estimator.initial_state(y0)
        return x

    def estimates(self, xc: ca.SX, y: ca.SX | None) -> tuple[ca.SX, ca.SX, ca.SX]:
        """``(r, r_dot, r_ddot)`` of both axes as the assist sees them (module docstring)."""
        xe = xc[self.n_adrc_states:]
        if self.timing.mode == "discrete":
            if y is None:
                raise ValueError(f"{self.name}: the discrete estimator needs the measurement")
            xe = self.estimator.update(xe, y)
        return self.estimator.estimates(xe)

    def estimate_signals(self, xc: ca.SX, y: ca.SX | None) -> dict[str, ca.SX]:
        """:data:`ESTIMATE_SIGNALS` by name."""
        return dict(zip(ESTIMATE_SIGNALS, self.estimates(xc, y), strict=True))

    def assist(self, u: ca.SX, xc: ca.SX, y: ca.SX | None, base: ca.SX, p_nom: ca.SX,
               p_ctrl: ca.SX, truth: Mapping[str, ca.SX] | None = None
               ) -> tuple[ca.SX | None, ca.SX | None, dict[str, ca.SX]]:
        """No assist, only the estimates (subclasses add their term)."""
        return None, None, self.estimate_signals(xc, y)

    def extra_rhs(self, xc: ca.SX, y: ca.SX) -> ca.SX:
        """Continuous mode: the estimator's Kalman-Bucy equations."""
        return self.estimator.rhs(xc[self.n_adrc_states:], y)

    def extra_update(self, xc: ca.SX, y: ca.SX) -> ca.SX:
        """Discrete mode: the estimator's fixed-gain step."""
        return self.estimator.update(xc[self.n_adrc_states:], y)
