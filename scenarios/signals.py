"""Position references for scenarios: per-axis sines (degrees at the edge, radians inside)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from codegen import validation as check

__all__ = ["reference_from_config", "REFERENCE_KINDS"]

REFERENCE_KINDS: dict[str, tuple[str, ...]] = {
    "sine": ("kind", "amplitude_deg", "frequency_hz", "offset_deg", "phase_deg"),
}


def _pair(cfg: Mapping[str, Any], key: str, source: str, **bounds: Any) -> NDArray[np.float64]:
    return check.numbers(cfg[key], f"{source}: reference.{key}", 2, ("azimuth", "elevation"),
                         **bounds)


def reference_from_config(cfg: Mapping[str, Any], t: NDArray[np.float64], source: str,
                          for_limits: NDArray[np.float64]) -> NDArray[np.float64]:
    """Evaluate a reference table on the time grid ``t`` [s]; returns (len(t), 2) [rad].

    ``{kind = "sine", amplitude_deg = [A_a, A_e], frequency_hz = [f_a, f_e],
    offset_deg = [o_a, o_e], phase_deg = [p_a, p_e]}`` gives
    ``offset + A sin(2 pi f t + phase)`` per axis (the paper's Example 1: 5 deg at 1 Hz).

    Raises
    ------
    ParameterError
        On an unknown kind, a missing or unknown key, or a reference that leaves the field of
        regard ``for_limits`` [rad] (the message names the axis and the limit).
    """
    kind = check.choice(cfg.get("kind"), f"{source}: reference.kind", REFERENCE_KINDS)
    check.require_keys(cfg, REFERENCE_KINDS[kind], source, section="reference")
    amp = np.deg2rad(_pair(cfg, "amplitude_deg", source))
    freq = _pair(cfg, "frequency_hz", source, lo=0.0, unit="Hz")
    off = np.deg2rad(_pair(cfg, "offset_deg", source))
    phase = np.deg2rad(_pair(cfg, "phase_deg", source))
    ref = off + amp * np.sin(2 * np.pi * freq * t[:, None] + phase)
    reach = np.abs(off) + np.abs(amp)
    for j, axis in enumerate(("azimuth", "elevation")):
        if reach[j] > for_limits[j]:
            raise check.ParameterError(
                f"{source}: reference reaches {np.rad2deg(reach[j]):.3g} deg on {axis}, beyond "
                f"its field of regard +-{np.rad2deg(for_limits[j]):.3g} deg")
    return ref
