"""The linearised ADRC as a two-degree-of-freedom linear controller: loop margins and robustness.

In the fal and fhan linear zones one ADRC channel (Eqs. 4-6) is the linear ADRC

    z1' = z2 + l1 (y - z1),  z2' = z3 + b0 u + l2 (y - z1),  z3' = l3 (y - z1)    (Eq. 4)
    u   = (kp (r - z1) - kd z2 - z3) / b0                  (Eq. 6 with the TD at v1 = r, v2 = 0)

with ``kp = k1``, ``kd = k2``; Gao's bandwidth form is ``l = (3 wo, 3 wo^2, wo^3)``,
``kp = wc^2``, ``kd = 2 wc``. Written as ``u = C_r r - C_y y`` it drives the plant the
controller sees: with the CTM in place the axis is ``b/s^2`` (``b = 1`` when the CTM's model
is right; ``b0`` is the ESO's estimate of it) behind the current loop's lag ``wi / (s + wi)``
(:func:`axis_plant`).

The discrete loop samples the controller at ``dt`` (forward-Euler ESO, as ``eso_step``), drives
the zero-order-hold plant (``ct.c2d``) through ``delay_steps`` samples of computation delay, and
its ESO is told the delayed command, as in :class:`adaptive.controllers.AdrcController`.

The loop is broken at the plant input, ``L = C_y P`` (delay included). Its three integrators
(two in the plant, one in the ESO's ``z3``) make it conditionally stable: a lower and an upper
gain margin bound the interval of plant-gain factors ``b`` (about the analysed ``b = 1``;
named ``b/b0``, the same for the shipped ``b0 = 1``) in which the loop is stable. The
interval is found from the closed-loop roots (:func:`stable_gain_interval`) and agrees with the
margins read from ``ct.stability_margins``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import control as ct
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize_scalar

from adaptive.adrc_blocks import AdrcGains
from adaptive.motor import MotorParams

from ._json import json_complex, json_number
from .eso_analysis import asymptotic_bandwidth, linearise_eso
from .frequency import frequency_response

__all__ = [
    "LinearLoopResult",
    "linear_adrc_loop",
    "adrc_closed_loop",
    "adrc_loop_from_gains",
    "adrc_loop_margins",
    "axis_plant",
    "LoopMargins",
    "loop_margins",
    "stable_gain_interval",
    "gain_sweep",
    "margin_sweep",
]

_GAIN_RANGE = (1e-4, 1e4)  # factors searched for the b/b0 stability interval


def axis_plant(motor: MotorParams | None = None, b: float = 1.0, damping: float = 0.0,
               stiffness: float = 0.0) -> ct.TransferFunction:
    """The plant one ADRC channel sees with the CTM in place: ``b wi / (s^2 (s + wi))``.

    Parameters
    ----------
    motor : MotorParams, optional
        The axis's drive; its current-loop bandwidth ``wi`` [rad/s] is the lag
        ``i / i_cmd = wi / (s + wi)`` (pole-zero cancelling PI, :mod:`adaptive.motor`).
        ``None``: no lag.
    b : float
        Plant acceleration per commanded acceleration [-] (1 with an exact CTM).
    damping, stiffness : float
        The axis's own linearised mechanics left after the CTM, ``qdd = b u - damping qd -
        stiffness q`` [1/s], [1/s^2] (Eq. 7 friction and springs, gravity; see
        :func:`analysis.closed_loop_linear.axis_mechanics`); 0 for the ideal ``b/s^2``.

    Returns
    -------
    ct.TransferFunction
        From the acceleration command ``u`` [rad/s^2] to the angle [rad]:
        ``b wi / ((s + wi)(s^2 + damping s + stiffness))``.
    """
    mech = ct.tf([b], [1.0, damping, stiffness])
    if motor is None:
        return mech
    wi = motor.current_bandwidth
    return ct.tf([wi], [1.0, wi]) * mech


def _controller(gains: Sequence[float], kp: float, kd: float, b0: float, dt: float | None,
                delay: int) -> ct.StateSpace:
    """Linear ADRC, inputs ``(r, y)``, output ``u``; discrete: forward Euler + delay buffer."""
    l1, l2, l3 = gains
    a = np.array([[-l1, 1.0, 0.0], [-l2, 0.0, 1.0], [-l3, 0.0, 0.0]])
    ly = np.array([[l1], [l2], [l3]])
    e2 = np.array([[0.0], [1.0], [0.0]])                   # where b0 u enters the ESO
    k = np.array([[kp, kd, 1.0]]) / b0                       # u = kp/b0 r - k z
    dr = np.array([[kp / b0, 0.0]])
    if dt is None:
        ac = a - b0 * e2 @ k
        bc = np.hstack([e2 * kp, ly])
        return ct.ss(ac, bc, -k, dr, inputs=["r", "y"], outputs=["u"])
    if delay == 0:
        ac = np.eye(3) + dt * (a - b0 * e2 @ k)
        bc = dt * np.hstack([e2 * kp, ly])
        return ct.ss(ac, bc, -k, dr, dt, inputs=["r", "y"], outputs=["u"])
    n = 3 + delay
    ac = np.zeros((n, n))
    ac[:3, :3] = np.eye(3) + dt * a
    ac[:3, 3:4] = dt * b0 * e2                              # the ESO sees the oldest command
    ac[3:-1, 4:] = np.eye(delay - 1)                         # the buffer shifts
    ac[-1, :3] = -k[0]                                       # and takes the new command
    bc = np.zeros((n, 2))
    bc[:3, 1:2] = dt * ly
    bc[-1, 0] = kp / b0
    cc = np.hstack([-k, np.zeros((1, delay))])
    return ct.ss(ac, bc, cc, dr, dt, inputs=["r", "y"], outputs=["u"])


def _gain_stability(loop: ct.LTI) -> Callable[[float], bool]:
    """``k ->`` is ``1/(1 + k L)`` stable, decided by the roots (eigenvalues of ``A - k B C``)."""
    ss = ct.ss(loop)
    a, b, c, d = (np.asarray(m, dtype=float) for m in (ss.A, ss.B, ss.C, ss.D))
    discrete = ss.isdtime(strict=True)

    def stable(k: float) -> bool:
        ev = np.linalg.eigvals(a - k * b @ c / (1.0 + k * d[0, 0]))
        return bool(np.all(np.abs(ev) < 1.0) if discrete else np.all(ev.real < 0.0))

    return stable


def _stable_factors(loop: ct.LTI) -> str:
    """Where on a log grid of plant-gain factors an unstable loop would be stable, in words."""
    grid = np.geomspace(*_GAIN_RANGE, 161)
    stable = _gain_stability(loop)
    ok = np.array([stable(float(k)) for k in grid])
    if not ok.any():
        return f"no b/b0 in [{_GAIN_RANGE[0]:g}, {_GAIN_RANGE[1]:g}] stabilises it"
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(int), [0]])))
    runs = [f"[{grid[a]:.3g}, {grid[b - 1]:.3g}]" for a, b in zip(edges[::2], edges[1::2],
                                                                     strict=True)]
    return "stable for b/b0 in about " + ", ".join(runs)


def stable_gain_interval(loop: ct.LTI, gain_range: tuple[float, float] = _GAIN_RANGE
                         ) -> tuple[float, float] | None:
    """Interval of gain factors ``k`` around 1 for which ``1 / (1 + k L)`` is stable.

    Decided by the closed-loop roots (eigenvalues of ``A - k B C`` of a state-space
    realisation of ``L``), on a log grid refined by bisection to 1e-10 relative. Returns
    ``None`` if ``k = 1`` itself is unstable; an end at ``gain_range`` is returned as
    ``0`` or ``inf``.
    """
    stable = _gain_stability(loop)
    if not stable(1.0):
        return None

    def edge(inside: float, outside: float) -> float:
        lo, hi = math.log(inside), math.log(outside)
        while abs(hi - lo) > 1e-10:
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if stable(math.exp(mid)) else (lo, mid)
        return math.exp(0.5 * (lo + hi))

    grid_lo = np.geomspace(1.0, gain_range[0], 81)
    grid_hi = np.geomspace(1.0, gain_range[1], 81)
    lower, upper = 0.0, math.inf
    for prev, kk in zip(grid_lo[:-1], grid_lo[1:], strict=True):
        if not stable(kk):
            lower = edge(prev, kk)
            break
    for prev, kk in zip(grid_hi[:-1], grid_hi[1:], strict=True):
        if not stable(kk):
            upper = edge(prev, kk)
            break
    return lower, upper


@dataclass(frozen=True)
class LinearLoopResult:
    """Margins and robustness of one linear ADRC loop (:func:`linear_adrc_loop`).

    Gain factors are plain ratios, ``*_db`` their values in dB; a lower gain margin is the
    factor (< 1) by which the plant gain may fall, an upper one (> 1) by which it may rise.
    """

    dt: float | None
    """Sampling period [s] of the discrete loop, ``None`` for continuous."""
    delay_steps: int
    """Computation delay [samples] of the discrete loop."""
    plant: ct.LTI
    """The plant the controller drives, as given (continuous) or ZOH-discretised."""
    controller: ct.StateSpace
    """Linear ADRC, inputs ``(r, y)``, output ``u`` (discrete: with its delay buffer)."""
    loop: ct.LTI
    """Loop transfer function ``L`` broken at the plant input (delay included)."""
    closed_loop: ct.StateSpace
    """Inputs ``(r, d)`` (``d`` an acceleration disturbance at the plant input), outputs
    ``(y, u)``."""
    closed_loop_poles: NDArray[np.complex128]
    """Poles of :attr:`closed_loop` ([rad/s], or z-plane)."""
    stable: bool
    """Closed loop stable (decided by its poles)."""
    gain_margins: tuple[float, float]
    """(lower, upper) gain margin factors from ``ct.stability_margins`` (0 / inf if none)."""
    phase_margin_deg: float
    """Smallest phase margin over the gain crossovers [deg] (``inf`` if none)."""
    crossover_rad_s: float
    """Gain-crossover frequency of the smallest phase margin [rad/s]."""
    delay_margin_s: float
    """Smallest extra loop delay that destabilises, ``min(pm_i / w_gc_i)`` [s]."""
    ms: float
    """Peak sensitivity ``max |1 / (1 + L)|`` [-]."""
    bandwidth_rad_s: float
    """``-3 dB`` bandwidth of ``y / r`` [rad/s]."""
    disturbance_peak: float
    """``max |y / d|`` over frequency [rad per rad/s^2 = s^2]."""
    disturbance_peak_rad_s: float
    """Frequency of :attr:`disturbance_peak` [rad/s]."""
    b_ratio_stable: tuple[float, float] | None
    """Interval of plant-gain factors ``b/b0`` with a stable closed loop (closed-loop roots);
    ``None`` when the loop is unstable at ``b = b0``."""
    failing: tuple[str, ...] = field(default=())
    """What fails, in words (empty for a stable loop with positive margins)."""

    @property
    def gain_margins_db(self) -> tuple[float, float]:
        """(lower, upper) gain margins [dB], both as positive distances from 0 dB."""
        lo, hi = self.gain_margins
        return (-20.0 * math.log10(lo) if lo > 0 else math.inf,
                20.0 * math.log10(hi) if math.isfinite(hi) else math.inf)

    @property
    def gain_margin_db(self) -> float:
        """The smaller of the two gain margins [dB]."""
        return min(self.gain_margins_db)

    def to_dict(self) -> dict[str, Any]:
        """Every number as plain JSON data (``null`` for inf/nan, complex as ``[re, im]``)."""
        lo, hi = self.gain_margins
        n = json_number
        return {"gain_margin_db": n(self.gain_margin_db),
                "gain_margins_db": [n(v) for v in self.gain_margins_db],
                "gain_margins": [n(lo), n(hi)], "phase_margin_deg": n(self.phase_margin_deg),
                "crossover_rad_s": n(self.crossover_rad_s),
                "delay_margin_s": n(self.delay_margin_s), "ms": n(self.ms),
                "bandwidth_rad_s": n(self.bandwidth_rad_s),
                "disturbance_peak_s2": n(self.disturbance_peak),
                "disturbance_peak_rad_s": n(self.disturbance_peak_rad_s),
                "disturbance_gain_1hz_s2": n(self.disturbance_gain(2 * math.pi)),
                "b_ratio_stable": (None if self.b_ratio_stable is None
                                   else [n(v) for v in self.b_ratio_stable]),
                "stable": self.stable, "failing": list(self.failing),
                "closed_loop_poles": json_complex(self.closed_loop_poles),
                "dt_s": self.dt, "delay_steps": self.delay_steps}

    def disturbance_gain(self, w: float) -> float:
        """``|y / d|`` at ``w`` [rad/s]: angle per unit input acceleration disturbance."""
        return float(np.abs(frequency_response(self.closed_loop[0, 1], np.array([w]))[0]))


def _frequency_grid(sys: ct.LTI) -> NDArray[np.float64]:
    top = math.pi / sys.dt if sys.isdtime(strict=True) else 1e6
    return np.geomspace(1e-2, top * (1 - 1e-9), 1000)


def adrc_loop_from_gains(gains: AdrcGains, plant: ct.LTI, dt: float | None = None,
                         delay_steps: int = 0) -> LinearLoopResult:
    """:func:`linear_adrc_loop` for the configured nonlinear ADRC, in its linear zones.

    The ESO gains are those of :func:`analysis.eso_analysis.linearise_eso` (fal slope
    ``delta^(alpha-1)``), the PD gains ``kp = k1``, ``kd = k2`` (Eq. 6).
    """
    eso = linearise_eso(gains)
    return _analyse(eso.gains, gains.k1, gains.k2, gains.b0, plant, dt, delay_steps)


def adrc_loop_margins(gains: AdrcGains, plant: ct.LTI, dt: float | None = None,
                      delay_steps: int = 0) -> tuple[LoopMargins, ct.StateSpace]:
    """The margins of :func:`adrc_loop_from_gains` without its other figures, and the closed
    loop's response to measurement noise: the cheap path for many tunings
    (:mod:`analysis.robustness`).

    Returns
    -------
    LoopMargins
        Of the loop broken at the plant input (``gain_interval`` is ``None`` when the loop is
        unstable at the analysed plant).
    ct.StateSpace
        From a measurement noise ``n`` [rad] added to ``y`` to the command ``u`` [rad/s^2],
        ``-C_y / (1 + C_y P)`` (discrete: sampled, with the delay).
    """
    eso = linearise_eso(gains)
    ctrl, p, loop, _ = _interconnect(eso.gains, gains.k1, gains.k2, gains.b0, plant, dt,
                                     delay_steps)
    noise = ct.feedback(ct.ss(ctrl[0, 1]), p, sign=1)      # u = C[0, 1] (P u + n)
    return loop_margins(loop), noise


def linear_adrc_loop(omega_c: float, omega_o: float, b0: float, plant: ct.LTI,
                     dt: float | None = None, delay_steps: int = 0) -> LinearLoopResult:
    """Margins of the bandwidth-parameterised linear ADRC on a user's plant.

    ESO gains ``(3 wo, 3 wo^2, wo^3)``, control law ``u = (wc^2 (r - z1) - 2 wc z2 - z3)/b0``.

    Parameters
    ----------
    omega_c, omega_o : float
        Controller and observer bandwidths [rad/s].
    b0 : float
        The controller's plant-gain estimate [-].
    plant : ct.LTI
        Continuous SISO plant from ``u`` [rad/s^2] to ``y`` [rad] (e.g. ``ct.tf(1, [1, 0, 0])``
        or :func:`axis_plant`).
    dt : float, optional
        Sampling period [s]: sampled controller (forward-Euler ESO), ZOH plant.
    delay_steps : int
        Computation delay [samples] (discrete only).

    Returns
    -------
    LinearLoopResult

    Examples
    --------
    >>> import control as ct
    >>> res = linear_adrc_loop(omega_c=20.0, omega_o=100.0, b0=1.0,
    ...                        plant=ct.tf([1.0], [1, 0, 0]))
    >>> round(res.phase_margin_deg, 1), res.stable
    (41.2, True)
    """
    return _analyse((3 * omega_o, 3 * omega_o**2, omega_o**3), omega_c**2, 2 * omega_c, b0,
                    plant, dt, delay_steps)


def adrc_closed_loop(gains: AdrcGains, plant: ct.LTI, dt: float | None = None,
                     delay_steps: int = 0) -> ct.StateSpace:
    """The linearised ADRC's closed loop only (no margins): inputs ``(r, d)``, outputs ``(y, u)``.

    As :func:`adrc_loop_from_gains`, for when only its poles are needed.
    """
    eso = linearise_eso(gains)
    return _interconnect(eso.gains, gains.k1, gains.k2, gains.b0, plant, dt, delay_steps)[3]


def _interconnect(eso_gains: Sequence[float], kp: float, kd: float, b0: float, plant: ct.LTI,
                  dt: float | None, delay_steps: int
                  ) -> tuple[ct.StateSpace, ct.StateSpace, ct.StateSpace, ct.StateSpace]:
    """Controller, (discretised, delayed) plant, loop ``L`` and closed loop."""
    if plant.isdtime(strict=True) or plant.ninputs != 1 or plant.noutputs != 1:
        raise ValueError("linear_adrc_loop: plant must be a continuous-time SISO system")
    if dt is None and delay_steps:
        raise ValueError(f"linear_adrc_loop: delay_steps = {delay_steps} needs a sample time dt")
    if delay_steps < 0 or (dt is not None and not dt > 0):
        raise ValueError(f"linear_adrc_loop: dt = {dt!r} must be > 0 and delay_steps = "
                         f"{delay_steps!r} >= 0")
    ctrl = _controller(eso_gains, kp, kd, b0, dt, delay_steps)
    p = ct.ss(plant) if dt is None else ct.c2d(ct.ss(plant), dt, "zoh")
    if delay_steps:
        p = ct.series(ct.ss(ct.tf([1.0], [1.0] + [0.0] * delay_steps, dt)), p)
    p = ct.ss(p, inputs=["w"], outputs=["y"])
    loop = ct.series(p, -ctrl[0, 1])                     # w -> y -> -C_y: L = C_y P
    junction = ct.summing_junction(["u", "d"], "w")
    cl = ct.interconnect([ctrl, p, junction], inplist=["r", "d"], outlist=["y", "u"])
    return ctrl, p, loop, cl


def _analyse(eso_gains: Sequence[float], kp: float, kd: float, b0: float, plant: ct.LTI,
             dt: float | None, delay_steps: int) -> LinearLoopResult:
    ctrl, p, loop, cl = _interconnect(eso_gains, kp, kd, b0, plant, dt, delay_steps)
    poles = np.asarray(ct.poles(cl), dtype=complex)
    stable = bool(np.all(np.abs(poles) < 1) if dt else np.all(poles.real < 0))

    m = loop_margins(loop)
    w = _frequency_grid(loop)
    t_ry, t_yd = cl[0, 0], cl[0, 1]
    yd = np.abs(frequency_response(t_yd, w))
    k = int(np.argmax(yd))
    bandwidth = asymptotic_bandwidth(t_ry)
    failing = []
    if not stable:
        worst = poles[np.argmax(np.abs(poles) if dt else poles.real)]
        failing.append(f"closed loop unstable at b = b0 (pole {worst:.4g}); the margins read "
                       f"from L do not apply; {_stable_factors(loop)}")
    if m.phase_margin_deg <= 0:
        failing.append(f"phase margin {m.phase_margin_deg:.2f} deg <= 0")
    lower, upper = m.gain_margins
    if not lower < 1 < upper:
        failing.append(f"gain margins {lower:.3g}, {upper:.3g} do not bracket 1")
    return LinearLoopResult(dt, delay_steps, p, ctrl, loop, cl, poles, stable, m.gain_margins,
                            m.phase_margin_deg, m.crossover_rad_s, m.delay_margin_s, m.ms,
                            bandwidth, float(yd[k]), float(w[k]), m.gain_interval,
                            tuple(failing))


@dataclass(frozen=True)
class LoopMargins:
    """Classical margins of a SISO loop transfer function (:func:`loop_margins`)."""

    gain_margins: tuple[float, float]
    """(lower, upper) gain margin factors: the nearest phase-crossover gains below and above 1
    (0 / inf if there is none on that side)."""
    phase_margin_deg: float
    """Smallest phase margin over the gain crossovers [deg] (``inf`` without a crossover)."""
    crossover_rad_s: float
    """Gain-crossover frequency of the smallest phase margin [rad/s]."""
    delay_margin_s: float
    """``min(pm_i / w_gc_i)`` over the gain crossovers [s] (0 if a phase margin is <= 0)."""
    ms: float
    """Peak sensitivity ``max |1 / (1 + L)|`` [-]."""
    gain_interval: tuple[float, float] | None
    """Stable interval of gain factors from the closed-loop roots (:func:`stable_gain_interval`)."""


def loop_margins(loop: ct.LTI) -> LoopMargins:
    """Gain margins (lower and upper), phase and delay margins, Ms and the stable gain interval.

    Crossovers come from ``ct.stability_margins(returnall=True)``: its polynomial method for a
    continuous loop; for a discrete one dense frequency data of the loop up to the Nyquist
    frequency (the polynomial method loses accuracy on high-order discrete loops, and
    python-control would fall back to data of its own choosing with a warning).

    Parameters
    ----------
    loop : ct.LTI
        SISO loop transfer function ``L`` for negative feedback, continuous or discrete.

    Returns
    -------
    LoopMargins
    """
    w = _frequency_grid(loop)
    discrete = loop.isdtime(strict=True)
    data = ct.frd(frequency_response(loop, w), w, smooth=True) if discrete else loop
    gm, pm, _, _, wgc, _ = ct.stability_margins(data, returnall=True)
    gm = np.atleast_1d(np.asarray(gm, dtype=float))
    gm = gm[np.isfinite(gm) & (gm > 0)]
    lower = float(gm[gm < 1].max()) if np.any(gm < 1) else 0.0
    upper = float(gm[gm > 1].min()) if np.any(gm > 1) else math.inf
    pm = np.atleast_1d(np.asarray(pm, dtype=float))
    wgc = np.atleast_1d(np.asarray(wgc, dtype=float))
    if pm.size:
        i = int(np.argmin(pm))
        phase_margin, crossover = float(pm[i]), float(wgc[i])
        delay_margin = float(np.min(np.where(pm > 0, np.deg2rad(pm), 0.0) / wgc))
    else:
        phase_margin, crossover, delay_margin = math.inf, math.nan, math.inf
    return LoopMargins((lower, upper), phase_margin, crossover, delay_margin,
                       _peak_sensitivity(loop, w), stable_gain_interval(loop))


def _peak_sensitivity(loop: ct.LTI, w: NDArray[np.float64]) -> float:
    """``max |1/(1 + L)|``: the grid's best point, refined between its neighbours."""
    dist = np.abs(1.0 + frequency_response(loop, w))
    i = int(np.argmin(dist))
    lo, hi = w[max(i - 1, 0)], w[min(i + 1, w.size - 1)]
    def dist_at(x: float) -> float:
        return float(np.abs(1.0 + frequency_response(loop, np.array([x]))[0]))

    best = minimize_scalar(dist_at, bounds=(lo, hi), method="bounded",
                           options={"xatol": 1e-10 * hi})
    return 1.0 / min(float(best.fun), float(dist[i]))


def gain_sweep(res: LinearLoopResult, ratios: ArrayLike) -> dict[str, NDArray[np.float64]]:
    """Phase margin and Ms of the loop with the plant gain scaled by each factor ``b/b0``.

    Stability from the closed-loop roots; phase margin and Ms read on a dense frequency grid
    (crossovers interpolated in log frequency), which is accurate to plotting resolution.

    Parameters
    ----------
    res : LinearLoopResult
        The loop at ``b = b0``.
    ratios : array_like
        Plant-gain factors ``b/b0`` [-].

    Returns
    -------
    dict
        ``ratio``, ``stable`` (1/0), ``phase_margin_deg``, ``ms``.
    """
    w = _frequency_grid(res.loop)
    resp = frequency_response(res.loop, w)
    stable = _gain_stability(res.loop)
    ks = np.asarray(ratios, dtype=float)
    pm = np.full(ks.size, np.inf)
    ms = np.empty(ks.size)
    ok = np.empty(ks.size)
    for n, k in enumerate(ks):
        kl = k * resp
        ms[n] = 1.0 / np.abs(1.0 + kl).min()
        ok[n] = float(stable(float(k)))
        lm = np.log(np.abs(kl))
        for i in np.flatnonzero(lm[:-1] * lm[1:] < 0):
            f = lm[i] / (lm[i] - lm[i + 1])
            c = kl[i] + f * (kl[i + 1] - kl[i])
            margin = 180.0 + np.degrees(np.angle(c))
            pm[n] = min(pm[n], margin - 360.0 if margin > 180.0 else margin)
    return {"ratio": ks, "stable": ok, "phase_margin_deg": pm, "ms": ms}


def margin_sweep(gains: AdrcGains, plant: ct.LTI, omega_o: ArrayLike, omega_c: ArrayLike,
                 dt: float | None = None, delay_steps: int = 0
                 ) -> dict[str, NDArray[np.float64]]:
    """Margins of the linear ADRC over a grid of observer and controller bandwidths.

    Parameters
    ----------
    gains : AdrcGains
        Supplies ``b0`` (the bandwidths replace the other gains, Gao's form).
    plant : ct.LTI
        Continuous plant (:func:`axis_plant`).
    omega_o, omega_c : array_like
        Observer and controller bandwidths [rad/s].
    dt, delay_steps : optional
        As :func:`linear_adrc_loop`.

    Returns
    -------
    dict
        ``omega_o_rad_s``, ``omega_c_rad_s`` (1-D) and arrays of shape
        ``(len(omega_c), len(omega_o))``: ``phase_margin_deg``, ``gain_margin_db`` (the smaller),
        ``delay_margin_s``, ``ms``, ``b_ratio_low``, ``b_ratio_high`` (nan when unstable).
    """
    keys = ("phase_margin_deg", "gain_margin_db", "delay_margin_s", "ms", "b_ratio_low",
            "b_ratio_high")
    wos = np.atleast_1d(np.asarray(omega_o, dtype=float))
    wcs = np.atleast_1d(np.asarray(omega_c, dtype=float))
    out = {k: np.full((wcs.size, wos.size), np.nan) for k in keys}
    for i, wc in enumerate(wcs):
        for j, wo in enumerate(wos):
            # margins only: the loop of linear_adrc_loop without its other figures
            loop = _interconnect((3 * wo, 3 * wo**2, wo**3), wc**2, 2 * wc, gains.b0, plant, dt,
                                 delay_steps)[2]
            m = loop_margins(loop)
            if m.gain_interval is None:                      # unstable at b = b0
                continue
            lo, hi = m.gain_margins
            out["phase_margin_deg"][i, j] = m.phase_margin_deg
            out["gain_margin_db"][i, j] = min(-20 * math.log10(lo) if lo > 0 else math.inf,
                                              20 * math.log10(hi))
            out["delay_margin_s"][i, j] = m.delay_margin_s
            out["ms"][i, j] = m.ms
            out["b_ratio_low"][i, j], out["b_ratio_high"][i, j] = m.gain_interval
    return {"omega_o_rad_s": wos, "omega_c_rad_s": wcs, **out}
