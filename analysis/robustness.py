"""Robustness of one ADRC tuning per axis and timing mode, and the limits a tuning must meet.

:func:`axis_robustness` reads, from the linear loop of :mod:`analysis.linear_loop` (the
linearised ADRC on the plant it sees with the CTM in place, ``b = 1`` behind the current loop,
broken at the plant input), the phase margin, both gain margins, the delay margin in samples,
the peak sensitivity ``Ms``, the interval of ``b/b0`` in which the loop stays stable, and the
RMS torque the encoder's noise causes through the closed loop. :class:`RobustnessLimits` holds
the limits with their reasons; :func:`constraint_values` turns a tuning's figures into the
numbers an optimiser keeps at or below zero (``> 0`` violates).

Torque noise. The encoder reads ``y = q + n`` with ``n`` white, of variance
``res^2 / 12 + sigma^2`` (quantisation step ``res`` [rad], extra noise ``sigma`` [rad]), once
per sample ``dt``. Its effect on the acceleration command is ``T n`` with the closed loop's
``T = -C_y / (1 + C_y P)`` (the ADRC has integral action, so ``C_y`` alone is unbounded at
low frequency); the RMS is ``sqrt(var * sum_k h_k^2)`` for the sampled loop (its impulse
response ``h``, exact, from the discrete Lyapunov equation) and ``sqrt(var * dt * ||T||_2^2)``
for the continuous one (the sampled-and-held noise as white noise of density ``var dt``). The
CTM turns it into torque with the axis's inertia.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import control as ct
import numpy as np
import scipy.linalg

from adaptive.adrc_blocks import AdrcGains
from adaptive.motor import MotorParams

from .linear_loop import adrc_loop_margins, axis_plant

__all__ = ["AxisRobustness", "RobustnessLimits", "axis_robustness", "constraint_values",
           "encoder_noise_std", "excess", "CONSTRAINTS"]

#: The constraints of the linear analysis (:func:`constraint_values`, per axis and mode).
CONSTRAINTS = ("phase_margin", "gain_margin_low", "gain_margin_high", "delay_margin",
               "b_ratio_low", "b_ratio_high", "torque_noise")


@dataclass(frozen=True)
class RobustnessLimits:
    """What a tuning must meet on every axis in every timing mode (``gimbal tune``).

    The defaults are the classical single-loop requirements, chosen so that the shipped
    legacy tuning is close to them (it misses only the phase margin in discrete mode,
    28.3 deg on elevation).
    """

    phase_margin_deg: float = 30.0
    """Least phase margin [deg]. 30 deg is the lower end of the usual 30-60 deg range
    (Åström and Murray, *Feedback Systems*, Sec. 10.3): below it the step response rings
    (overshoot above ~40 %) and ``Ms`` exceeds ~2."""
    gain_margin_db: float = 6.0
    """Least lower and upper gain margin [dB] each: the loop gain may halve or double. The
    loop has three integrators, so it has a lower and an upper margin."""
    delay_margin_samples: float = 2.0
    """Least delay margin [samples of ``dt``]: two more samples of delay (a computation that
    overruns, a bus transfer, jitter) must not destabilise, in either timing mode."""
    b_ratio_range: tuple[float, float] = (0.5, 2.0)
    """Range of the plant gain ``b`` [-] (``b = 1`` when the CTM's inertia is right; written
    ``b/b0`` as for the shipped ``b0 = 1``) the stable interval must contain: the true inertia
    may be half to twice the CTM's (a table from CAD without cables and payload; Example 2's
    plant has 0.96-0.99). Its ends are the lower and upper gain margins again (0.5, 2: 6 dB),
    whatever ``b0``."""
    torque_noise_share: float = 0.01
    """Largest RMS torque from encoder noise as a share of the axis's torque limit [-]: it
    reaches the motor through the 500 Hz current loop (heating, audible noise) and eats into
    the headroom; 1 % of the limit is the order of a drive's current resolution. The legacy
    tuning has 0.02-0.05 %, so this bounds only much faster observers."""
    torque_limit_share: float = 0.01
    """Largest share of samples with the torque command at the drive limit [-], the worst
    condition: a saturated loop is not the linear loop the margins describe, and its ESO is
    told only the clipped command. 1 % of a 10 s run allows the start-up transient."""

    def __post_init__(self) -> None:
        """Check every limit's range (errors name the field)."""
        from codegen import validation as check

        check.number(self.phase_margin_deg, "phase_margin_deg", 0.0, 90.0, hi_open=True)
        check.number(self.gain_margin_db, "gain_margin_db", 0.0, 60.0)
        check.number(self.delay_margin_samples, "delay_margin_samples", 0.0, 1000.0)
        lo, hi = self.b_ratio_range
        check.number(lo, "b_ratio_range[0]", 0.0, 1.0, lo_open=True)
        check.number(hi, "b_ratio_range[1]", 1.0, 1000.0)
        check.number(self.torque_noise_share, "torque_noise_share", 0.0, 1.0, lo_open=True)
        check.number(self.torque_limit_share, "torque_limit_share", 0.0, 1.0)

    def to_dict(self) -> dict[str, Any]:
        """Plain data (``b_ratio_range`` as a list)."""
        d = asdict(self)
        d["b_ratio_range"] = list(self.b_ratio_range)
        return d


@dataclass(frozen=True)
class AxisRobustness:
    """The robustness figures of one axis in one timing mode (:func:`axis_robustness`)."""

    stable: bool
    """Closed loop stable on the analysed plant."""
    phase_margin_deg: float
    """Smallest phase margin [deg]."""
    gain_margins_db: tuple[float, float]
    """(lower, upper) gain margins [dB], distances from 0 dB (inf where none)."""
    delay_margin_samples: float
    """Delay margin [samples of ``dt``]."""
    ms: float
    """Peak sensitivity [-]."""
    b_ratio_stable: tuple[float, float] | None
    """Interval of ``b/b0`` with a stable loop [-] (``None`` when unstable)."""
    torque_noise_Nm: float
    """RMS motor torque from encoder noise [N m]."""
    torque_noise_share: float
    """:attr:`torque_noise_Nm` over the axis's torque limit [-]."""

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON data (``None`` for inf and nan)."""
        def n(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        return {"stable": self.stable, "phase_margin_deg": n(self.phase_margin_deg),
                "gain_margins_db": [n(v) for v in self.gain_margins_db],
                "delay_margin_samples": n(self.delay_margin_samples), "ms": n(self.ms),
                "b_ratio_stable": (None if self.b_ratio_stable is None
                                   else [n(v) for v in self.b_ratio_stable]),
                "torque_noise_Nm": n(self.torque_noise_Nm),
                "torque_noise_share": n(self.torque_noise_share)}


def encoder_noise_std(counts_per_rev: int, noise_std: float) -> float:
    """Standard deviation of one encoder reading [rad]: quantisation ``res / sqrt(12)`` with
    ``res = 2 pi / counts_per_rev`` [rad], and the extra white noise ``noise_std`` [rad]."""
    res = 2.0 * math.pi / counts_per_rev
    return math.sqrt(res**2 / 12.0 + noise_std**2)


def _noise_gain(sys: ct.StateSpace, dt: float) -> float:
    """RMS output of ``sys`` per unit RMS of white sampled noise at its input (see the module
    docstring); inf if ``sys`` is unstable."""
    a, b, c, d = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    if sys.isdtime(strict=True):
        if np.max(np.abs(np.linalg.eigvals(a))) >= 1.0:
            return math.inf
        p = scipy.linalg.solve_discrete_lyapunov(a, b @ b.T, method="bilinear")
        return float(math.sqrt(float(d[0, 0] ** 2 + (c @ p @ c.T)[0, 0])))
    if np.max(np.linalg.eigvals(a).real) >= 0.0 or d[0, 0] != 0.0:
        return math.inf
    p = scipy.linalg.solve_continuous_lyapunov(a, -b @ b.T)
    return float(math.sqrt(dt * float((c @ p @ c.T)[0, 0])))


def axis_robustness(gains: AdrcGains, motor: MotorParams, inertia: float, torque_limit: float,
                    noise_std: float, dt: float, discrete: bool, delay_steps: int = 0
                    ) -> AxisRobustness:
    """Margins, ``b/b0`` interval and encoder torque noise of one axis's ADRC.

    Parameters
    ----------
    gains : AdrcGains
        The axis's gains (linearised in the fal linear zone).
    motor : MotorParams
        The axis's drive (its current-loop lag is part of the plant).
    inertia : float
        The CTM's inertia of the axis at the analysed point [kg m^2] (torque per command).
    torque_limit : float
        The drive's torque limit [N m].
    noise_std : float
        Standard deviation of one encoder reading [rad] (:func:`encoder_noise_std`).
    dt : float
        Sample time [s]: the controller's in discrete mode, the encoder's in both.
    discrete : bool
        Sampled controller with ``delay_steps`` samples of computation delay, or continuous.
    delay_steps : int
        Computation delay [samples] (discrete only).

    Returns
    -------
    AxisRobustness
    """
    m, noise = adrc_loop_margins(gains, axis_plant(motor), dt if discrete else None,
                                delay_steps if discrete else 0)
    stable = m.gain_interval is not None
    lo, hi = m.gain_margins
    gm = (-20.0 * math.log10(lo) if lo > 0 else math.inf,
          20.0 * math.log10(hi) if math.isfinite(hi) else math.inf)
    interval = (None if m.gain_interval is None
                else (m.gain_interval[0] / gains.b0, m.gain_interval[1] / gains.b0))
    u_noise = noise_std * _noise_gain(noise, dt) if stable else math.inf
    torque = inertia * u_noise
    return AxisRobustness(stable, m.phase_margin_deg, gm, m.delay_margin_s / dt, m.ms, interval,
                          torque, torque / torque_limit)


def constraint_values(rob: AxisRobustness, limits: RobustnessLimits) -> dict[str, float]:
    """Each of :data:`CONSTRAINTS` as a number that is ``<= 0`` when met, ``> 0`` when not.

    Each is the shortfall relative to its limit (``(limit - value) / limit``, or the excess
    ``(value - limit) / limit``), so the values of different constraints are comparable; an
    unstable loop violates every margin with 1.

    Parameters
    ----------
    rob : AxisRobustness
        The axis's figures in one mode.
    limits : RobustnessLimits

    Returns
    -------
    dict
        Constraint name -> value [-].
    """
    out: dict[str, float] = {}
    if not rob.stable or rob.b_ratio_stable is None:
        for name in CONSTRAINTS[:6]:
            out[name] = 1.0
    else:
        b_lo, b_hi = rob.b_ratio_stable
        req_lo, req_hi = limits.b_ratio_range
        out["phase_margin"] = _short(rob.phase_margin_deg, limits.phase_margin_deg)
        out["gain_margin_low"] = _short(rob.gain_margins_db[0], limits.gain_margin_db)
        out["gain_margin_high"] = _short(rob.gain_margins_db[1], limits.gain_margin_db)
        out["delay_margin"] = _short(rob.delay_margin_samples, limits.delay_margin_samples)
        out["b_ratio_low"] = (b_lo - req_lo) / req_lo          # the interval starts below
        out["b_ratio_high"] = (req_hi - b_hi) / req_hi         # and ends above the range
    out["torque_noise"] = excess(rob.torque_noise_share, limits.torque_noise_share)
    return out


def _short(value: float, limit: float) -> float:
    """``(limit - value) / limit`` (``<= 0`` when ``value >= limit``), finite."""
    if limit <= 0.0:
        return -1.0 if value >= limit else 1.0
    if not math.isfinite(value):
        return -1.0 if value > 0 else 1.0
    return (limit - value) / limit


def excess(value: float, limit: float) -> float:
    """``(value - limit) / max(limit, 1e-3)`` (``<= 0`` when ``value <= limit``), finite."""
    if not math.isfinite(value):
        return 1e3
    return (value - limit) / max(limit, 1e-3)

