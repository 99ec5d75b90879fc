"""Classical ADRC with the Computed Torque Model (paper Sec. III-A, Fig. 5).

Per axis: tracking differentiator (Eq. 2, Han's fhan form), nonlinear ESO with fal (Eqs. 4-5)
and WSEF (Eq. 6) give the acceleration command ``u``. The CTM (the nominal model's inverse
dynamics, both axes together) turns ``u`` and the TD's ``v1, v2`` into motor torques. The ESO
is fed the acceleration that the torque actually applied (after saturation) stands for.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from codegen import GimbalModel
from codegen import validation as check

from ..adrc_blocks import (
    GAIN_VECTOR_FIELDS,
    AdrcGains,
    SymbolicGains,
    eso_rhs,
    eso_step,
    td_flow,
    td_rhs,
    td_saturated,
    td_step,
    wsef,
)
from .base import Timing, ctm_with_saturation

__all__ = ["AdrcConfig", "AdrcController", "eso_flow", "eso_sample", "gains_from_table"]

_BANDWIDTH_KEYS = {"omega_o", "omega_c", "r", "h0", "delta", "b0"}


def gains_from_table(d: Mapping[str, Any], source: str) -> AdrcGains:
    """Gains of one axis: every :class:`AdrcGains` field, or the bandwidth form.

    The bandwidth form holds exactly ``omega_o, omega_c, r, h0, delta, b0`` and is expanded by
    :meth:`AdrcGains.from_bandwidth` (ESO poles at ``-omega_o``, WSEF poles at ``-omega_c``).
    """
    if "omega_o" in d:
        check.require_keys(d, _BANDWIDTH_KEYS, f"{source} (bandwidth form)")
        values = {k: check.number(d[k], f"{source}.{k}", 0.0, lo_open=True)
                  for k in _BANDWIDTH_KEYS}
        try:
            return AdrcGains.from_bandwidth(**values)
        except check.ParameterError as exc:
            raise check.ParameterError(f"{source} (bandwidth form): {exc}") from None
    return AdrcGains.from_dict(d, source)


def eso_flow(z: ca.SX, y: ca.SX, u: ca.SX, gains: tuple[SymbolicGains, SymbolicGains]
             ) -> ca.SX:
    """Eq. 4 of both axes as differential equations, on ``z = [z1_a, z1_e, z2_a, z2_e, z3_a,
    z3_e]`` fed ``u`` (shape (2,)): ``z_dot`` in the same order."""
    d = [eso_rhs(z[j], z[2 + j], z[4 + j], y[j], u[j], gains[j]) for j in range(2)]
    return ca.vertcat(*(d[j][i] for i in range(3) for j in range(2)))


def eso_sample(z: ca.SX, buf: ca.SX, y: ca.SX, u: ca.SX,
               gains: tuple[SymbolicGains, SymbolicGains], h: float, delay: int
               ) -> tuple[ca.SX, ca.SX]:
    """Han's discrete ESO of both axes over one step (``z`` as in :func:`eso_flow`), fed the
    command that is acting: the oldest of the ``delay`` samples in ``buf`` (``u``, this
    sample's, without a delay). Returns ``(z_next, buf_next)``, ``u`` entering the buffer."""
    acting = buf[0:2] if delay else u
    nxt = [eso_step(z[j], z[2 + j], z[4 + j], y[j], acting[j], gains[j], h) for j in range(2)]
    new_buf = ca.vertcat(buf[2:], u) if delay else ca.SX(0, 1)
    return ca.vertcat(*(nxt[j][i] for i in range(3) for j in range(2))), new_buf


@dataclass(frozen=True)
class AdrcConfig:
    """Configuration of the classical ADRC (both axes)."""

    azimuth: AdrcGains
    """Gains of the azimuth channel."""
    elevation: AdrcGains
    """Gains of the elevation channel."""
    feed_base_motion: bool
    """Feed the measured base motion to the CTM (the paper's ideal CTM does not)."""

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str) -> AdrcConfig:
        """Read ``{feed_base_motion, azimuth = {...}, elevation = {...}}``."""
        check.require_keys(d, {"feed_base_motion", "azimuth", "elevation"}, source)
        feed = check.boolean(d["feed_base_motion"], f"{source}.feed_base_motion")
        return cls(gains_from_table(d["azimuth"], f"{source}.azimuth"),
                   gains_from_table(d["elevation"], f"{source}.elevation"), feed)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form; :meth:`from_dict` of it gives an equal object."""
        return {"feed_base_motion": self.feed_base_motion, "azimuth": self.azimuth.to_dict(),
                "elevation": self.elevation.to_dict()}


class AdrcController:
    """ADRC + ideal CTM, the paper's legacy controller.

    Parameters
    ----------
    config : AdrcConfig
        Gains of both channels and whether the CTM sees the base motion.
    model : GimbalModel
        The generated model (its ``mass_bias`` function is the CTM).
    torque_limit : ndarray, shape (2,)
        Largest torque the drives deliver [N m]; commands are clipped to it.
    timing : Timing
        Loop timing (mode, dt, computation delay in steps for the discrete mode).

    Notes
    -----
    State per axis: TD ``v1, v2``, ESO ``z1, z2, z3``; in the discrete mode also the applied
    accelerations of the last ``delay_steps`` samples, so that the ESO sees the command that
    is acting on the plant, not the one still waiting in the computation delay. Assisted
    variants append their own states (the estimator's) after these.

    Parameter vector ``p_ctrl``: the azimuth gains, then the elevation gains, each in
    :data:`adaptive.adrc_blocks.GAIN_VECTOR_FIELDS` order (``r, h0, beta01, beta02, beta03,
    delta, b0, k1, k2``). The fal exponents are part of :meth:`structure`.
    """

    name = "adrc"
    #: The loop passes the plant's true ``q, qd, qdd`` (an oracle: the ideal CTM-ADRC only).
    reads_truth = False
    #: The states :meth:`reference_flow` advances (the TD's ``v1_a, v1_e, v2_a, v2_e``).
    reference_flow_states = (0, 1, 2, 3)

    def __init__(self, config: AdrcConfig, model: GimbalModel,
                 torque_limit: NDArray[np.float64], timing: Timing) -> None:
        self.config = config
        self.gains = (config.azimuth, config.elevation)
        self.mass_bias = model.symbolic["mass_bias"]
        self.torque_limit = np.asarray(torque_limit, dtype=float)
        self.timing = timing
        self.delay = timing.delay_steps if timing.mode == "discrete" else 0
        for axis, g in zip(("azimuth", "elevation"), self.gains, strict=True):
            if timing.mode == "discrete" and g.h0 < timing.dt:
                raise ValueError(
                    f"ADRC {axis}: h0 = {g.h0:g} s is below the sampling step dt = "
                    f"{timing.dt:g} s; Han's discrete TD chatters then (use h0 >= dt)")
        core = ("v1_a", "v1_e", "v2_a", "v2_e", "z1_a", "z1_e", "z2_a", "z2_e", "z3_a", "z3_e")
        buffer = tuple(f"u_delay{k}_{ax}" for k in range(self.delay) for ax in "ae")
        self.state_names: tuple[str, ...] = core + buffer
        self.signal_names: tuple[str, ...] = ("u", "u_applied", "z3", "v1", "v2", "tau_ctm")
        self.param_names: tuple[str, ...] = tuple(
            f"{field}_{ax}" for ax in "ae" for field in GAIN_VECTOR_FIELDS)

    def config_dict(self) -> dict[str, Any]:
        """The configuration as plain data."""
        return self.config.to_dict()

    def params(self) -> NDArray[np.float64]:
        """Both axes' gains as the controller parameter vector (azimuth first)."""
        return np.concatenate([g.to_vector() for g in self.gains])

    def structure(self) -> dict[str, Any]:
        """What shapes the generated code besides ``p_ctrl``: name, exponents, base feed."""
        return {"name": self.name, "feed_base_motion": self.config.feed_base_motion,
                "alpha": [[g.alpha1, g.alpha2] for g in self.gains],
                "param_names": list(self.param_names)}

    def symbolic_gains(self, p_ctrl: ca.SX) -> tuple[SymbolicGains, SymbolicGains]:
        """The two axes' gains read from the first ``2 x 9`` entries of ``p_ctrl``."""
        n = len(GAIN_VECTOR_FIELDS)
        return (self.gains[0].symbolic(p_ctrl[0:n]), self.gains[1].symbolic(p_ctrl[n:2 * n]))

    def initial_state(self, y0: NDArray[np.float64], ref0: NDArray[np.float64]
                      ) -> NDArray[np.float64]:
        """TD at the first reference and at rest, ESO at the first measurement, no history."""
        x = np.zeros(len(self.state_names))
        x[0:2] = ref0
        x[4:6] = y0
        return x

    def command(self, xc: ca.SX, base: ca.SX, p_nom: ca.SX, p_ctrl: ca.SX,
                y: ca.SX | None = None, truth: Mapping[str, ca.SX] | None = None
                ) -> tuple[ca.SX, ca.SX, dict[str, ca.SX]]:
        """WSEF (Eq. 6) per axis, the assist, then the CTM: ``(tau_sat, u_eso, signals)``.

        The CTM turns ``u + du`` into torque and adds ``dtau`` (:meth:`assist`). ``u_eso``,
        what the ESO is fed, is the ADRC's own command ``u`` after saturation: the assist's
        share is left out, so that ``z3`` estimates what the assist leaves instead of
        cancelling a disturbance the assist already cancels (Fig. 7). When the total
        saturates, both shares are scaled by the same factor ``lim / |tau|`` per axis, so the
        ESO never hears of a command of the opposite sign to the one the ADRC gave.
        """
        v1, v2, z3 = xc[0:2], xc[2:4], xc[8:10]
        u = self.acceleration_command(xc, p_ctrl)
        ctm_base = self.ctm_base(base)
        du, dtau, extra = self.assist(u, xc, y, ctm_base, p_nom, p_ctrl, truth)
        tau, tau_sat, u_applied = ctm_with_saturation(
            self.mass_bias, v1, v2, u if du is None else u + du, ctm_base, p_nom,
            self.torque_limit, dtau)
        u_eso = u_applied
        if du is not None or dtau is not None:
            M, h = self.mass_bias(v1, v2, ctm_base, p_nom)
            lim = ca.DM(self.torque_limit)
            scale = lim / ca.fmax(ca.fabs(tau), lim)
            share = self.eso_assist_share(p_ctrl)
            u_eso = share * u_applied + (1 - share) * ca.solve(M, scale * (M @ u - h) + h)
            # what the whole applied torque stands for: the legacy ADRC's ESO input
            extra["u_total"] = ca.solve(M, tau_sat + h)
        signals = {"u": u, "u_applied": u_eso, "z3": z3, "v1": v1, "v2": v2,
                   "tau_ctm": tau, **extra}
        return tau_sat, u_eso, signals

    def acceleration_command(self, xc: ca.SX, p_ctrl: ca.SX) -> ca.SX:
        """The WSEF's acceleration command ``u`` of both axes (Eq. 6) [rad/s^2]."""
        gains = self.symbolic_gains(p_ctrl)
        return ca.vertcat(*(wsef(xc[j], xc[2 + j], xc[4 + j], xc[6 + j], xc[8 + j],
                                 gains[j])[1] for j in range(2)))

    def ctm_base(self, base: ca.SX) -> ca.SX:
        """The base motion the CTM sees (zero unless ``feed_base_motion``)."""
        return base if self.config.feed_base_motion else ca.SX.zeros(12)

    def assist(self, u: ca.SX, xc: ca.SX, y: ca.SX | None, base: ca.SX, p_nom: ca.SX,
               p_ctrl: ca.SX, truth: Mapping[str, ca.SX] | None = None
               ) -> tuple[ca.SX | None, ca.SX | None, dict[str, ca.SX]]:
        """Hook of the assisted variants (NN-ADRC, CTM-ADRC): ``(du, dtau, signals)``.

        ``du`` [rad/s^2] (or None) is added to the ADRC's acceleration command before the CTM
        (Fig. 7), ``dtau`` [N m] (or None) to its torque after it (Fig. 8); ``base`` is what the CTM
        sees; ``truth`` the plant's true motion for controllers with :attr:`reads_truth`.
        The classical ADRC adds nothing.
        """
        return None, None, {}

    def eso_assist_share(self, p_ctrl: ca.SX) -> ca.SX | float:
        """Share of the assist's acceleration the ESO is told of: 0 (the ADRC's part only)."""
        return 0.0

    def extra_rhs(self, xc: ca.SX, y: ca.SX, p_ctrl: ca.SX,
                  signals: Mapping[str, ca.SX]) -> ca.SX:
        """Derivative of the variant's own states (after the ADRC's; ``signals`` those of
        :meth:`command`); none here."""
        return ca.SX(0, 1)

    def extra_update(self, xc: ca.SX, y: ca.SX, p_ctrl: ca.SX,
                     signals: Mapping[str, ca.SX]) -> ca.SX:
        """Next value of the variant's own states (discrete mode); none here."""
        return ca.SX(0, 1)

    def rhs(self, xc: ca.SX, y: ca.SX, ref: ca.SX, base: ca.SX, p_nom: ca.SX, p_ctrl: ca.SX,
            truth: Mapping[str, ca.SX] | None = None) -> tuple[ca.SX, ca.SX, dict[str, ca.SX]]:
        """Continuous mode: Eq. 2 and Eq. 4 as differential equations."""
        gains = self.symbolic_gains(p_ctrl)
        tau_sat, u_applied, signals = self.command(xc, base, p_nom, p_ctrl, y, truth)
        dv = [td_rhs(xc[j], xc[2 + j], ref[j], gains[j]) for j in range(2)]
        return (ca.vertcat(*(dv[j][i] for i in range(2) for j in range(2)),
                           eso_flow(xc[4:10], y, u_applied, gains),
                           self.extra_rhs(xc, y, p_ctrl, signals)), tau_sat, signals)

    def reference_flow(self, xr: ca.SX, ref0: ca.SX, ref1: ca.SX, p_ctrl: ca.SX, h: float
                       ) -> tuple[ca.SX, ca.SX]:
        """Continuous mode: the TD (Eq. 2) over ``h`` [s], the reference linear from ``ref0``
        to ``ref1`` (:func:`~adaptive.adrc_blocks.td_flow`), on ``xr`` = the states of
        :attr:`reference_flow_states`; and 1 where neither axis's fhan is saturated at the
        start or the end (the flow is then exact or of order 2), else 0.
        """
        gains = self.symbolic_gains(p_ctrl)
        nxt = [td_flow(xr[j], xr[2 + j], ref0[j], ref1[j], gains[j], h) for j in range(2)]
        v1, v2 = [n[0] for n in nxt], [n[1] for n in nxt]
        saturated = [td_saturated(xr[j], xr[2 + j], ref0[j], gains[j]) for j in range(2)] + [
            td_saturated(v1[j], v2[j], ref1[j], gains[j]) for j in range(2)]
        return ca.vertcat(*v1, *v2), 1 - ca.mmax(ca.vertcat(*saturated))

    def update(self, xc: ca.SX, y: ca.SX, ref: ca.SX, base: ca.SX, p_nom: ca.SX,
               p_ctrl: ca.SX, truth: Mapping[str, ca.SX] | None = None
               ) -> tuple[ca.SX, ca.SX, dict[str, ca.SX]]:
        """Discrete mode: Han's discrete TD and ESO, one step of ``timing.dt``."""
        h = self.timing.dt
        gains = self.symbolic_gains(p_ctrl)
        tau_sat, u_applied, signals = self.command(xc, base, p_nom, p_ctrl, y, truth)
        v = [td_step(xc[j], xc[2 + j], ref[j], gains[j], h) for j in range(2)]
        z, new_buf = eso_sample(xc[4:10], xc[10:10 + 2 * self.delay], y, u_applied, gains, h,
                                self.delay)
        return (ca.vertcat(*(v[j][i] for i in range(2) for j in range(2)), z, new_buf,
                           self.extra_update(xc, y, p_ctrl, signals)), tau_sat, signals)
