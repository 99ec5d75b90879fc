"""Position references for scenarios: per-axis sines (degrees at the edge, radians inside)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["reference_from_config", "REFERENCE_KINDS"]

REFERENCE_KINDS: dict[str, tuple[str, ...]] = {
    "sine": ("kind", "amplitude_deg", "frequency_hz", "offset_deg", "phase_deg"),
}


def _pair(cfg: Mapping[str, Any], key: str, source: str) -> NDArray[np.float64]:
    value = cfg[key]
    if (not isinstance(value, list) or len(value) != 2
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)):
        raise ValueError(f"{source}: reference.{key} must be [azimuth, elevation] numbers, "
                         f"got {value!r}")
    arr = np.array(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{source}: reference.{key} = {value!r} must be finite")
    return arr


def reference_from_config(cfg: Mapping[str, Any], t: NDArray[np.float64], source: str,
                          for_limits: NDArray[np.float64]) -> NDArray[np.float64]:
    """Evaluate a reference table on the time grid ``t`` [s]; returns (len(t), 2) [rad].

    ``{kind = "sine", amplitude_deg = [A_a, A_e], frequency_hz = [f_a, f_e],
    offset_deg = [o_a, o_e], phase_deg = [p_a, p_e]}`` gives
    ``offset + A sin(2 pi f t + phase)`` per axis (the paper's Example 1: 5 deg at 1 Hz).

    Raises
    ------
    ValueError
        On an unknown kind, a missing or unknown key, or a reference that leaves the field of
        regard ``for_limits`` [rad] (the message names the axis and the limit).
    """
    kind = cfg.get("kind")
    if kind not in REFERENCE_KINDS:
        raise ValueError(f"{source}: reference.kind = {kind!r}; allowed: "
                         f"{sorted(REFERENCE_KINDS)}")
    keys = REFERENCE_KINDS[kind]
    missing, unknown = [k for k in keys if k not in cfg], sorted(set(cfg) - set(keys))
    if missing or unknown:
        raise ValueError(f"{source}: reference ({kind}) needs exactly {list(keys)}; missing "
                         f"{missing}, unknown {unknown}")
    amp = np.deg2rad(_pair(cfg, "amplitude_deg", source))
    freq = _pair(cfg, "frequency_hz", source)
    if np.any(freq < 0):
        raise ValueError(f"{source}: reference.frequency_hz = {freq.tolist()} must be >= 0")
    off = np.deg2rad(_pair(cfg, "offset_deg", source))
    phase = np.deg2rad(_pair(cfg, "phase_deg", source))
    ref = off + amp * np.sin(2 * np.pi * freq * t[:, None] + phase)
    reach = np.abs(off) + np.abs(amp)
    for j, axis in enumerate(("azimuth", "elevation")):
        if reach[j] > for_limits[j]:
            raise ValueError(
                f"{source}: reference reaches {np.rad2deg(reach[j]):.3g} deg on {axis}, beyond "
                f"its field of regard +-{np.rad2deg(for_limits[j]):.3g} deg")
    return ref
