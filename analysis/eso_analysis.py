"""The extended state observer (Eq. 4-5) linearised: gains, poles, bandwidth, transfer functions.

In its linear zone ``|e| <= delta`` Han's ``fal`` (Eq. 5) is ``e / delta^(1 - alpha)``, so the
nonlinear ESO of Eq. (4) is exactly the linear observer with gains

    l1 = beta01,   l2 = beta02 delta^(alpha1 - 1),   l3 = beta03 delta^(alpha2 - 1)

and characteristic polynomial ``s^3 + l1 s^2 + l2 s + l3``. Outside the zone a sinusoidal error
of amplitude ``A`` sees the describing-function gain ``N(A)`` of fal (:func:`fal_describing_gain`),
which falls like ``A^(alpha - 1)``: the ESO slows down for large errors
(:func:`eso_bandwidth_vs_amplitude`). The reference design is Gao's bandwidth-parameterised
linear ESO, ``l = (3 wo, 3 wo^2, wo^3)``, a triple pole at ``-wo`` (:func:`linear_eso`).
The discrete ESO is the forward-Euler step of :func:`adaptive.adrc_blocks.eso_step`,
``z+ = (I + h A) z + h B [y, u]``; :func:`discrete_eso_gains` places its three poles at
``exp(-wo h)``.

The equivalent bandwidth of a third-order ESO is ``l3^(1/3)``, the geometric mean of its pole
magnitudes (it is ``wo`` for the triple pole). The ``-3 dB`` bandwidth of a transfer function
from ``y`` or ``u`` to an estimate is where its gain has fallen 3 dB below its low-frequency
asymptote ``c w^k`` (``k = 0`` for a low-pass such as ``y -> z1``, ``k = 1`` for the
differentiating ``y -> z2``, ``k = 2`` for ``y -> z3``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import control as ct
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import brentq

from adaptive.adrc_blocks import AdrcGains, fal

from ._json import json_complex, json_number
from .frequency import frequency_response

__all__ = [
    "EsoLinearisation",
    "fal_describing_gain",
    "linearise_eso",
    "linear_eso",
    "discrete_eso_gains",
    "eso_bandwidth_vs_amplitude",
    "asymptotic_bandwidth",
    "pole_damping",
]

#: Input and output names of the ESO state-space model.
ESO_INPUTS = ("y", "u")
ESO_OUTPUTS = ("z1", "z2", "z3")
_QUAD_POINTS = 2048  # samples of one period for the describing-function integral


def fal_describing_gain(amplitude: ArrayLike, alpha: float, delta: float) -> NDArray[np.float64]:
    """Describing-function gain of ``fal`` (Eq. 5) for a sinusoidal input of amplitude ``A``.

    ``N(A) = 1/(pi A) int_0^2pi fal(A sin t, alpha, delta) sin t dt``: the gain of the
    fundamental. ``N(A) = delta^(alpha - 1)`` (the slope at 0) for ``A <= delta``; for
    ``A >> delta`` it approaches the pure power law's
    ``A^(alpha - 1) (2 / sqrt(pi)) Gamma(1 + alpha/2) / Gamma(3/2 + alpha/2)``.

    Parameters
    ----------
    amplitude : array_like
        Error amplitudes ``A`` [rad], > 0.
    alpha, delta : float
        fal exponent [-] and linear-zone half width [rad], Eq. (5).

    Returns
    -------
    ndarray
        ``N(A)`` [rad^(alpha - 1)], the shape of ``amplitude``.
    """
    a = np.atleast_1d(np.asarray(amplitude, dtype=float))
    if np.any(~(a > 0)):
        raise ValueError(f"fal_describing_gain: amplitudes must be > 0, got {a[~(a > 0)]}")
    # midpoint rule over one period: spectrally accurate for the smooth part, O(n^-2) at the
    # two kinks |e| = delta
    t = (np.arange(_QUAD_POINTS) + 0.5) * (2 * math.pi / _QUAD_POINTS)
    e = a[:, None] * np.sin(t)[None, :]
    f = np.asarray(fal(ca.DM(e), alpha, delta))
    gain = (f * np.sin(t)[None, :]).mean(axis=1) * 2.0 / a
    linear = a <= delta
    gain[linear] = delta ** (alpha - 1.0)
    return gain.reshape(np.shape(amplitude))



def pole_damping(poles: ArrayLike, dt: float | None = None
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Natural frequency [rad/s] and damping ratio [-] of continuous or discrete poles.

    A discrete pole ``z`` is read through ``s = ln(z) / dt``; ``z = 0`` (deadbeat) gives
    ``wn = inf``, ``zeta = 1``.
    """
    p = np.asarray(poles, dtype=complex)
    if dt is not None:
        with np.errstate(divide="ignore"):
            p = np.where(np.abs(p) > 1e-300, np.log(p + 0j) / dt, -np.inf)
    wn = np.abs(p)
    with np.errstate(invalid="ignore"):
        zeta = np.where(np.isfinite(wn), -p.real / np.where(wn > 0, wn, 1.0), 1.0)
    return wn, zeta


def asymptotic_bandwidth(sys: ct.LTI, w_max: float | None = None) -> float:
    """Lowest frequency [rad/s] where ``|G|`` is 3 dB below its low-frequency asymptote.

    The asymptote ``c w^k`` is read off the response far below every pole (``k`` rounded to
    an integer, so ``y -> z2`` is compared with a differentiator; ``c`` extrapolated to
    ``w -> 0``). Returns
    ``nan`` if the gain never falls that far below ``w_max`` (default: 1000 times the
    largest pole magnitude, or the Nyquist frequency of a discrete system).
    """
    dt = sys.dt if sys.isdtime(strict=True) else None
    s_poles = np.asarray(ct.poles(sys), dtype=complex)
    if dt is not None:
        s_poles = np.log(s_poles[np.abs(s_poles) > 1e-12] + 0j) / dt
    mags = np.abs(s_poles[np.abs(s_poles) > 1e-9])
    scale = mags.min() if mags.size else 1.0
    top = math.pi / dt if dt is not None else 1e3 * (mags.max() if mags.size else 1.0)
    top = min(top, w_max) if w_max is not None else top
    w0 = 1e-3 * scale    # lower, and the response drowns in cancellation (|G| ~ w^k)

    def gain(w: float) -> float:
        return float(np.abs(frequency_response(sys, w)[0]))

    k = round(math.log(gain(2 * w0) / gain(w0)) / math.log(2.0))
    # |G|^2 is a function of w^2, so |G| / (c w^k) = 1 + O(w^2): one Richardson step in w^2
    c = (4.0 * gain(w0) / w0**k - gain(2 * w0) / (2 * w0) ** k) / 3.0

    def excess_db(w: float) -> float:
        return 20.0 * math.log10(gain(w) / (c * w**k)) + 3.0103

    grid = np.geomspace(w0, top, 600)
    values = 20.0 * np.log10(np.abs(frequency_response(sys, grid)) / (c * grid**k)) + 3.0103
    below = np.flatnonzero(values < 0)
    if below.size == 0:
        return float("nan")
    i = below[0]
    return float(brentq(excess_db, grid[i - 1], grid[i], xtol=1e-12 * grid[i]))


@dataclass(frozen=True)
class EsoLinearisation:
    """The ESO (Eq. 4) as a linear observer: gains, poles, bandwidths and its LTI model."""

    gains: tuple[float, float, float]
    """Equivalent linear gains ``(l1 [1/s], l2 [1/s^2], l3 [1/s^3])``."""
    b0: float
    """Control gain scale [-] of the ``u`` input, Eq. (4)."""
    dt: float | None
    """Sampling period [s] of the discrete (forward-Euler) ESO, ``None`` for continuous."""
    char_poly: NDArray[np.float64]
    """Characteristic polynomial, highest power first (in ``s`` or in ``z``)."""
    poles: NDArray[np.complex128]
    """Poles [rad/s] (continuous) or in the z-plane (discrete), sorted by real part."""
    natural_freq_rad_s: NDArray[np.float64]
    """Natural frequency of each pole [rad/s]."""
    damping: NDArray[np.float64]
    """Damping ratio of each pole [-]."""
    bandwidth_rad_s: float
    """Equivalent bandwidth [rad/s]: ``l3^(1/3)`` (continuous) or the geometric mean of the
    poles' natural frequencies (discrete)."""
    system: ct.StateSpace
    """Inputs ``y`` [rad], ``u`` [rad/s^2]; outputs ``z1, z2, z3``; all states output."""

    def to_dict(self) -> dict[str, Any]:
        """Every number as plain JSON data (``null`` for inf/nan, complex as ``[re, im]``)."""
        n = json_number
        return {"poles": json_complex(self.poles), "bandwidth_rad_s": n(self.bandwidth_rad_s),
                "gains": list(self.gains), "b0": self.b0, "dt_s": self.dt,
                "char_poly": self.char_poly.tolist(), "damping": [n(v) for v in self.damping],
                "natural_freq_rad_s": [n(v) for v in self.natural_freq_rad_s],
                "tf_bandwidth_rad_s": {k: n(v) for k, v in self.tf_bandwidths().items()}}

    def transfer_function(self, inp: str, out: str) -> ct.TransferFunction:
        """SISO transfer function from input ``"y"`` or ``"u"`` to output ``"z1".."z3"``."""
        return ct.tf(self.system[ESO_OUTPUTS.index(out), ESO_INPUTS.index(inp)])

    def tf_bandwidths(self) -> dict[str, float]:
        """``-3 dB`` bandwidth [rad/s] of each of the six transfer functions, by name
        ``"y->z1"`` ... ``"u->z3"`` (:func:`asymptotic_bandwidth`)."""
        return {f"{i}->{o}": asymptotic_bandwidth(self.system[ESO_OUTPUTS.index(o),
                                                              ESO_INPUTS.index(i)])
                for i in ESO_INPUTS for o in ESO_OUTPUTS}


def _eso(l1: float, l2: float, l3: float, b0: float, dt: float | None) -> EsoLinearisation:
    a = np.array([[-l1, 1.0, 0.0], [-l2, 0.0, 1.0], [-l3, 0.0, 0.0]])
    b = np.array([[l1, 0.0], [l2, b0], [l3, 0.0]])
    if dt is not None:
        a, b = np.eye(3) + dt * a, dt * b
    poly = np.real(np.poly(a))
    poles = np.roots(poly).astype(np.complex128)
    poles = poles[np.argsort(poles.real, kind="stable")]
    wn, zeta = pole_damping(poles, dt)
    bw = float(l3 ** (1 / 3)) if dt is None else float(np.exp(np.mean(np.log(wn))))
    sys = ct.ss(a, b, np.eye(3), np.zeros((3, 2)), dt if dt is not None else 0,
                inputs=list(ESO_INPUTS), outputs=list(ESO_OUTPUTS))
    return EsoLinearisation((l1, l2, l3), b0, dt, poly, poles, wn, zeta, bw, sys)


def linearise_eso(gains: AdrcGains, dt: float | None = None,
                  amplitude: float | None = None) -> EsoLinearisation:
    """The nonlinear ESO of Eq. (4) as a linear observer.

    Parameters
    ----------
    gains : AdrcGains
        ESO gains ``beta01..03``, ``alpha1``, ``alpha2``, ``delta``, ``b0``.
    dt : float, optional
        Sampling period [s]: the forward-Euler discrete ESO of ``eso_step``.
    amplitude : float, optional
        Estimation-error amplitude [rad]: fal replaced by its describing-function gain at this
        amplitude; ``None`` (or ``<= delta``) is the linear zone, fal slope ``delta^(alpha-1)``.

    Returns
    -------
    EsoLinearisation
    """
    amp = gains.delta if amplitude is None else amplitude
    n1 = float(fal_describing_gain(amp, gains.alpha1, gains.delta))
    n2 = float(fal_describing_gain(amp, gains.alpha2, gains.delta))
    return _eso(gains.beta01, gains.beta02 * n1, gains.beta03 * n2, gains.b0, dt)


def linear_eso(omega_o: float, b0: float, dt: float | None = None) -> EsoLinearisation:
    """Gao's bandwidth-parameterised linear ESO ``l = (3 wo, 3 wo^2, wo^3)`` (reference design).

    Continuous: a triple pole at ``-omega_o``. With ``dt`` the same gains in the forward-Euler
    step (poles ``1 - omega_o dt``); :func:`discrete_eso_gains` designs for ``exp(-wo dt)``.
    """
    return _eso(3.0 * omega_o, 3.0 * omega_o**2, omega_o**3, b0, dt)


def discrete_eso_gains(omega_o: float, dt: float) -> tuple[float, float, float]:
    """Gains of the forward-Euler ESO whose three poles all lie at ``z = exp(-omega_o dt)``.

    The step matrix is ``I + dt A(l)``, whose eigenvalues are ``1 + dt p`` for the poles ``p``
    of ``A(l)``; putting ``p = -c`` thrice with ``c = (1 - exp(-omega_o dt)) / dt`` gives
    ``l = (3 c, 3 c^2, c^3)``. Use them as ``beta01 = l1``, ``beta02 = l2 delta^(1-alpha1)``,
    ``beta03 = l3 delta^(1-alpha2)``.

    Parameters
    ----------
    omega_o : float
        Desired observer bandwidth [rad/s], > 0.
    dt : float
        Sampling period [s], > 0.

    Returns
    -------
    l1, l2, l3 : float
        [1/s], [1/s^2], [1/s^3].
    """
    if not (omega_o > 0 and dt > 0):
        raise ValueError(f"discrete_eso_gains: omega_o = {omega_o!r} rad/s and dt = {dt!r} s "
                         "must be > 0")
    c = -math.expm1(-omega_o * dt) / dt
    return 3.0 * c, 3.0 * c**2, c**3


def eso_bandwidth_vs_amplitude(gains: AdrcGains, amplitudes: ArrayLike
                               ) -> dict[str, NDArray[np.float64]]:
    """Effective ESO gains and bandwidth against the estimation-error amplitude.

    Parameters
    ----------
    gains : AdrcGains
        ESO gains (Eq. 4).
    amplitudes : array_like
        Error amplitudes ``A`` [rad].

    Returns
    -------
    dict
        ``amplitude_rad``; ``gain_z2``, ``gain_z3``: fal describing-function gains relative to
        the linear zone (1 for ``A <= delta``); ``bandwidth_rad_s``: equivalent bandwidth
        ``l3(A)^(1/3)``; ``slowest_pole_rad_s``: magnitude of the slowest pole.
    """
    amps = np.atleast_1d(np.asarray(amplitudes, dtype=float))
    lin = linearise_eso(gains)
    rel2 = fal_describing_gain(amps, gains.alpha1, gains.delta) * gains.delta ** (1 - gains.alpha1)
    rel3 = fal_describing_gain(amps, gains.alpha2, gains.delta) * gains.delta ** (1 - gains.alpha2)
    bw = np.empty_like(amps)
    slow = np.empty_like(amps)
    for k in range(amps.size):
        poles = np.roots([1.0, lin.gains[0], lin.gains[1] * rel2[k], lin.gains[2] * rel3[k]])
        bw[k] = (lin.gains[2] * rel3[k]) ** (1 / 3)
        slow[k] = np.abs(poles).min()
    return {"amplitude_rad": amps, "gain_z2": rel2, "gain_z3": rel3, "bandwidth_rad_s": bw,
            "slowest_pole_rad_s": slow}
