"""Position references for scenarios: per-axis sines and amplitude- and frequency-swept
chirps (degrees at the edge, radians inside)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from codegen import validation as check

__all__ = ["reference_from_config", "chirp", "REFERENCE_KINDS"]

REFERENCE_KINDS: dict[str, tuple[str, ...]] = {
    "sine": ("kind", "amplitude_deg", "frequency_hz", "offset_deg", "phase_deg"),
    "chirp": ("kind", "amplitude_deg", "frequency_hz", "max_accel_deg_s2", "fade_in_s",
              "offset_deg"),
}


def _pair(cfg: Mapping[str, Any], key: str, source: str, **bounds: Any) -> NDArray[np.float64]:
    return check.numbers(cfg[key], f"{source}: reference.{key}", 2, ("azimuth", "elevation"),
                         **bounds)


def _ramps(cfg: Mapping[str, Any], key: str, source: str, **bounds: Any
           ) -> list[NDArray[np.float64]]:
    """``[[start, end] of azimuth, [start, end] of elevation]``."""
    value = cfg[key]
    where = f"{source}: reference.{key}"
    if not isinstance(value, list) or len(value) != 2:
        raise check.ParameterError(f"{where} must be [[start, end] of azimuth, [start, end] of "
                                   f"elevation], got {value!r}")
    return [check.numbers(v, f"{where}[{j}]", 2, ("start", "end"), **bounds)
            for j, v in enumerate(value)]


def chirp(t: NDArray[np.float64], amplitude: tuple[float, float],
          frequency: tuple[float, float], max_accel: float, duration: float,
          fade_in: float = 0.0) -> NDArray[np.float64]:
    """One axis of an amplitude- and frequency-swept sine [rad].

    ``r(t) = A(t) sin(phi(t))`` with the frequency ``f(t)`` and the amplitude ramped linearly
    from the first to the second value over ``[0, duration]``, ``phi = 2 pi int f dt``, and the
    amplitude
    capped so that the acceleration amplitude ``A (2 pi f)^2`` never exceeds ``max_accel``;
    over the first ``fade_in`` seconds the amplitude rises from 0 by a smoothstep
    ``3 s^2 - 2 s^3``, so the reference starts at rest instead of with a rate step.

    Parameters
    ----------
    t : ndarray, shape (N,)
        Times [s] since the start of the sweep (any window of it: a run streamed in segments
        evaluates one window at a time).
    amplitude : (float, float)
        Amplitude at the start and at the end [rad].
    frequency : (float, float)
        Frequency at the start and at the end [Hz].
    max_accel : float
        Largest acceleration amplitude ``A Omega^2`` [rad/s^2].
    duration : float
        Length of the sweep [s] (the scenario's duration).
    fade_in : float
        Length of the fade-in [s] (0: none).
    """
    if not duration > 0:
        raise ValueError(f"chirp: duration = {duration!r} must be > 0")
    s = t / duration
    f = frequency[0] + s * (frequency[1] - frequency[0])
    phase = 2 * np.pi * (frequency[0] * t + 0.5 * (frequency[1] - frequency[0]) * t**2 / duration)
    amp = amplitude[0] + s * (amplitude[1] - amplitude[0])
    omega2 = np.maximum((2 * np.pi * f) ** 2, 1e-12)
    fade = np.clip(t / fade_in, 0.0, 1.0) if fade_in > 0 else np.ones_like(t)
    window = fade * fade * (3.0 - 2.0 * fade)
    return window * np.minimum(amp, max_accel / omega2) * np.sin(phase)


def reference_from_config(cfg: Mapping[str, Any], t: NDArray[np.float64], source: str,
                          for_limits: NDArray[np.float64], duration: float | None = None
                          ) -> NDArray[np.float64]:
    """Evaluate a reference table at the times ``t`` [s]; returns (len(t), 2) [rad].

    ``{kind = "sine", amplitude_deg = [A_a, A_e], frequency_hz = [f_a, f_e],
    offset_deg = [o_a, o_e], phase_deg = [p_a, p_e]}`` gives
    ``offset + A sin(2 pi f t + phase)`` per axis (the paper's Example 1: 5 deg at 1 Hz).
    ``{kind = "chirp", amplitude_deg = [[a0, a1], [e0, e1]], frequency_hz = [[...], [...]],
    max_accel_deg_s2 = [a, e], fade_in_s, offset_deg = [o_a, o_e]}`` gives :func:`chirp`
    per axis plus the offset (the NN training runs, Sec. IV), swept over ``duration`` [s]
    (the scenario's; required for a chirp, since ``t`` may be one window of the run).

    Raises
    ------
    ParameterError
        On an unknown kind, a missing or unknown key, or a reference that leaves the field of
        regard ``for_limits`` [rad] (the message names the axis and the limit).
    """
    kind = check.choice(cfg.get("kind"), f"{source}: reference.kind", REFERENCE_KINDS)
    check.require_keys(cfg, REFERENCE_KINDS[kind], source, section="reference")
    off = np.deg2rad(_pair(cfg, "offset_deg", source))
    if kind == "sine":
        amp = np.deg2rad(_pair(cfg, "amplitude_deg", source))
        freq = _pair(cfg, "frequency_hz", source, lo=0.0, unit="Hz")
        phase = np.deg2rad(_pair(cfg, "phase_deg", source))
        ref = off + amp * np.sin(2 * np.pi * freq * t[:, None] + phase)
        reach = np.abs(off) + np.abs(amp)
    else:
        amps = [np.deg2rad(a) for a in _ramps(cfg, "amplitude_deg", source, lo=0.0,
                                              unit="deg")]
        freqs = _ramps(cfg, "frequency_hz", source, lo=0.0, lo_open=True, unit="Hz")
        acc = np.deg2rad(_pair(cfg, "max_accel_deg_s2", source, lo=0.0, lo_open=True,
                               unit="deg/s^2"))
        fade = check.number(cfg["fade_in_s"], f"{source}: reference.fade_in_s", 0.0, 60.0,
                            unit="s")
        if duration is None:
            raise ValueError(f"{source}: a chirp reference needs the scenario's duration")
        ref = off + np.column_stack([chirp(t, (amps[j][0], amps[j][1]),
                                           (freqs[j][0], freqs[j][1]), float(acc[j]),
                                           duration, fade)
                                     for j in range(2)])
        reach = np.abs(off) + np.array([a.max() for a in amps])
    for j, axis in enumerate(("azimuth", "elevation")):
        if reach[j] > for_limits[j]:
            raise check.ParameterError(
                f"{source}: reference reaches {np.rad2deg(reach[j]):.3g} deg on {axis}, beyond "
                f"its field of regard +-{np.rad2deg(for_limits[j]):.3g} deg")
    return ref
