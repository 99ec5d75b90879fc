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

The assist term passes the runtime-assurance monitor (:mod:`adaptive.controllers.monitor`)
before it acts: its bounds end ``p_ctrl``, and the loop updates it once per step
(:meth:`AssistedAdrc.sample`, before the step's evaluations). Beside the assisted ESO runs the
**legacy ESO**, the legacy ADRC's own (same gains), fed the whole applied command: it
estimates the disturbance the legacy ADRC would face, which the monitor's benefit check
compares with what the assist leaves, and while the monitor holds the assist off the assisted
ESO is set to it, so the command is the legacy ADRC's exactly. State vector: the ADRC's, the
estimator's, the legacy ESO's, the monitor's. A variant gives its raw term through
:meth:`AssistedAdrc.raw_assist`.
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
from .adrc import AdrcConfig, AdrcController, eso_flow, eso_sample
from .base import Timing
from .monitor import MONITOR_SIGNALS, AssistMonitor, MonitorConfig

__all__ = ["AssistedAdrc", "AssistedConfig", "ESTIMATE_SIGNALS"]

#: Signals every assisted controller reports: the estimator's outputs (each shape (2,)).
ESTIMATE_SIGNALS = ("r_hat", "rd_hat", "rdd_hat")
#: The legacy ESO's disturbance estimate (shape (2,)) [rad/s^2].
LEGACY_SIGNAL = "z3_legacy"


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
    """ADRC + estimator + monitor; subclasses implement :meth:`raw_assist`.

    Parameters
    ----------
    config : AssistedConfig
    model : GimbalModel
    torque_limit : ndarray, shape (2,)
        Largest drive torques [N m].
    timing : Timing
    encoder : EncoderParams
        The encoders the estimator reads (its measurement noise, :mod:`adaptive.estimator`).

    Notes
    -----
    ``p_ctrl = [ADRC gains (18), the variant's own (:meth:`own_params`), the monitor's]``;
    state: the ADRC's, the estimator's, the monitor's (:attr:`sampled_states`).
    """

    #: Name of the signal that reports the applied assist term (set by the variants).
    term_signal = "assist"
    #: The raw term is an acceleration added before the CTM (else a torque after it).
    term_is_acceleration = False

    def __init__(self, config: AssistedConfig, model: GimbalModel,
                 torque_limit: NDArray[np.float64], timing: Timing,
                 encoder: EncoderParams) -> None:
        super().__init__(config.adrc, model, torque_limit, timing)
        self.assisted_config = config
        self.model = model
        self.encoder = encoder
        self.estimator = KinematicEstimator(EstimatorConfig.from_encoder(
            encoder, timing.dt, config.estimator_model, config.estimator_bandwidth_hz))
        self.n_adrc_states = len(self.state_names)
        self.n_adrc_params = len(self.param_names)
        self.n_legacy = self.n_adrc_states + len(self.estimator.state_names)
        """Index of the legacy ESO's states (``zl1, zl2, zl3`` per axis, then its delay
        buffer of the whole applied command: the same layout as the ADRC's ``z`` and
        buffer)."""
        legacy = ("zl1_a", "zl1_e", "zl2_a", "zl2_e", "zl3_a", "zl3_e", *(
            f"ul_delay{k}_{ax}" for k in range(self.delay) for ax in "ae"))
        self.state_names = self.state_names + self.estimator.state_names + legacy
        self.signal_names = self.signal_names + ESTIMATE_SIGNALS + (LEGACY_SIGNAL,)
        self.monitor_config = MonitorConfig.off()
        """The runtime-assurance bounds (written into ``p_ctrl`` by :meth:`params`; the
        runner sets them from the scenario's ``[monitor]`` table, off without one)."""
        self.monitor = AssistMonitor((), False, self.torque_limit, timing.dt)
        self.sampled_states: tuple[int, ...] = ()

    def _add_monitor(self, inputs: tuple[str, ...] = (), blend: bool = False) -> None:
        """Append the monitor's states, signals and parameters (after the variant's own:
        the variants call this at the end of their ``__init__``)."""
        self.monitor = AssistMonitor(inputs, blend, self.torque_limit, self.timing.dt)
        n = len(self.state_names)
        self.sampled_states = tuple(range(n, n + len(self.monitor.state_names)))
        self.n_monitor_param = len(self.param_names)
        self.state_names = self.state_names + self.monitor.state_names
        self.signal_names = self.signal_names + (self.term_signal, *MONITOR_SIGNALS)
        self.param_names = self.param_names + self.monitor.param_names

    def own_params(self) -> NDArray[np.float64]:
        """The variant's entries of ``p_ctrl`` between the ADRC's and the monitor's."""
        return np.zeros(0)

    def envelope(self) -> NDArray[np.float64] | None:
        """Minima and maxima of the checked inputs (None: no envelope check)."""
        return None

    def params(self) -> NDArray[np.float64]:
        """ADRC gains, the variant's entries, the monitor's bounds."""
        return np.concatenate([super().params(), self.own_params(),
                               self.monitor.params(self.monitor_config, self.envelope())])

    def monitor_params(self, p_ctrl: ca.SX) -> ca.SX:
        """The monitor's part of ``p_ctrl``."""
        return p_ctrl[self.n_monitor_param:]

    def monitor_state(self, xc: ca.SX) -> ca.SX:
        """The monitor's part of the controller state."""
        return xc[self.sampled_states[0]:]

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
        n_est = len(self.estimator.state_names)
        x[self.n_adrc_states:self.n_adrc_states + n_est] = self.estimator.initial_state(y0)
        x[self.n_legacy:self.n_legacy + 2] = y0
        x[self.sampled_states[0]:] = self.monitor.initial_state()
        return x

    def estimates(self, xc: ca.SX, y: ca.SX | None) -> tuple[ca.SX, ca.SX, ca.SX]:
        """``(r, r_dot, r_ddot)`` of both axes as the assist sees them (module docstring)."""
        xe = xc[self.n_adrc_states:self.n_adrc_states + len(self.estimator.state_names)]
        if self.timing.mode == "discrete":
            if y is None:
                raise ValueError(f"{self.name}: the discrete estimator needs the measurement")
            xe = self.estimator.update(xe, y)
        return self.estimator.estimates(xe)

    def estimate_signals(self, xc: ca.SX, y: ca.SX | None) -> dict[str, ca.SX]:
        """:data:`ESTIMATE_SIGNALS` by name."""
        return dict(zip(ESTIMATE_SIGNALS, self.estimates(xc, y), strict=True))

    def raw_assist(self, u: ca.SX, xc: ca.SX, y: ca.SX | None, base: ca.SX, p_nom: ca.SX,
                   p_ctrl: ca.SX, truth: Mapping[str, ca.SX] | None = None
                   ) -> tuple[ca.SX, ca.SX, ca.SX | None, dict[str, ca.SX]]:
        """The variant's term before the monitor: ``(term, torque, inputs, signals)``.

        ``term`` (shape (2,)) is an acceleration [rad/s^2] if :attr:`term_is_acceleration`,
        else a torque [N m]; ``torque`` is the joint torque it stands for [N m] (what the
        monitor bounds); ``inputs`` what a network reads (None without one). The base
        class has no term (zero).
        """
        return ca.SX.zeros(2), ca.SX.zeros(2), None, self.estimate_signals(xc, y)

    def assist(self, u: ca.SX, xc: ca.SX, y: ca.SX | None, base: ca.SX, p_nom: ca.SX,
               p_ctrl: ca.SX, truth: Mapping[str, ca.SX] | None = None
               ) -> tuple[ca.SX | None, ca.SX | None, dict[str, ca.SX]]:
        """The raw term through the monitor's gate (its authority in ``xc``)."""
        term, _, _, signals = self.raw_assist(u, xc, y, base, p_nom, p_ctrl, truth)
        applied = self.monitor.gate(self.monitor_state(xc), self.monitor_params(p_ctrl), term)
        signals[self.term_signal] = applied
        signals[LEGACY_SIGNAL] = xc[self.n_legacy + 4:self.n_legacy + 6]
        return (applied, None, signals) if self.term_is_acceleration else (None, applied,
                                                                            signals)

    def sample(self, xc: ca.SX, y: ca.SX, ref: ca.SX, base: ca.SX, p_nom: ca.SX,
               p_ctrl: ca.SX, truth: Mapping[str, ca.SX] | None = None
               ) -> tuple[ca.SX, dict[str, ca.SX]]:
        """The monitor's decision at this sample: the controller state with the monitor's
        part updated, and its signals (the loop calls this once per step, first)."""
        p_mon = self.monitor_params(p_ctrl)
        xm_before = xm = self.monitor_state(xc)
        if self.monitor.blend:
            xm = self.monitor.blend_step(xm, self.weights_version(p_ctrl), p_mon)
        head = xc[:self.sampled_states[0]]
        xc1 = ca.vertcat(head, xm)
        u = self.acceleration_command(xc1, p_ctrl)
        ctm_base = self.ctm_base(base)
        term, torque, inputs, _ = self.raw_assist(u, xc1, y, ctm_base, p_nom, p_ctrl, truth)
        term_before, torque_before = term, torque
        if self.monitor.blend:
            seen = self.monitor.acting_before(xm_before, self.weights_version(p_ctrl))
            term_before, torque_before, _, _ = self.raw_assist(
                u, ca.vertcat(head, seen), y, ctm_base, p_nom, p_ctrl, truth)
        M, _ = self.mass_bias(xc[0:2], xc[2:4], ctm_base, p_nom)

        def accel(t: ca.SX) -> ca.SX:
            return t if self.term_is_acceleration else ca.solve(M, t)

        b0 = ca.vertcat(*(g.b0 for g in self.symbolic_gains(p_ctrl)))
        found = xc[self.n_legacy + 4:self.n_legacy + 6]
        xm_next, signals = self.monitor.decide(xm, p_mon, ref - y, torque, inputs,
                                               found + b0 * accel(term), found, torque_before)
        # Bumpless: a change of the applied term by the monitor (authority, blend) enters
        # z3 at once, so the command is continuous; held off, the assisted ESO's z3 (and its
        # buffer) is the legacy one's, so the command is the legacy ADRC's.
        change = accel(self.monitor.gate(xm_next, p_mon, term)
                       - self.monitor.gate(xm_before, p_mon, term_before))
        # (z1, z2 stay the assisted ESO's: they track the encoder with less lag than the
        # legacy ESO's, which face the whole disturbance)
        off = p_mon[0] * (xm_next[0] == 0)
        z3 = xc[8:10] + p_mon[0] * b0 * change
        tail = ca.vertcat(z3, xc[10:10 + 2 * self.delay])
        legacy = xc[self.n_legacy + 4:self.n_legacy + 6 + 2 * self.delay]
        tail = ca.vertcat(*(ca.if_else(off, legacy[i], tail[i]) for i in range(tail.numel())))
        return ca.vertcat(head[:8], tail, head[10 + 2 * self.delay:], xm_next), signals

    def weights_version(self, p_ctrl: ca.SX) -> ca.SX:
        """Version of the weights in ``p_ctrl`` (variants that blend weights)."""
        raise NotImplementedError(f"{self.name} has no weights to blend")

    def extra_rhs(self, xc: ca.SX, y: ca.SX, p_ctrl: ca.SX,
                  signals: Mapping[str, ca.SX]) -> ca.SX:
        """Continuous mode: the estimator's Kalman-Bucy equations, the legacy ESO (Eq. 4)
        fed the whole applied command; the monitor's states are held over the step
        (:meth:`sample` updates them)."""
        n_est = len(self.estimator.state_names)
        xe = xc[self.n_adrc_states:self.n_adrc_states + n_est]
        zl = xc[self.n_legacy:self.n_legacy + 6]
        return ca.vertcat(self.estimator.rhs(xe, y),
                          eso_flow(zl, y, signals["u_total"], self.symbolic_gains(p_ctrl)),
                          ca.SX.zeros(len(self.sampled_states)))

    def extra_update(self, xc: ca.SX, y: ca.SX, p_ctrl: ca.SX,
                     signals: Mapping[str, ca.SX]) -> ca.SX:
        """Discrete mode: the estimator's fixed-gain step, the legacy ESO's step fed the whole
        command that is acting (its own delay buffer); the monitor's states as
        :meth:`sample` left them."""
        n_est = len(self.estimator.state_names)
        xe = xc[self.n_adrc_states:self.n_adrc_states + n_est]
        z, new_buf = eso_sample(xc[self.n_legacy:self.n_legacy + 6],
                                xc[self.n_legacy + 6:self.n_legacy + 6 + 2 * self.delay], y,
                                signals["u_total"], self.symbolic_gains(p_ctrl),
                                self.timing.dt, self.delay)
        return ca.vertcat(self.estimator.update(xe, y), z, new_buf, self.monitor_state(xc))
