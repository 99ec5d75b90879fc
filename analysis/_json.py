"""Plain-JSON forms of numbers: ``null`` for inf and nan, complex numbers as ``[re, im]``."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["json_number", "json_complex"]


def json_number(x: float) -> float | None:
    """``float(x)``, or ``None`` when it is infinite or nan (strict JSON has neither)."""
    return float(x) if math.isfinite(x) else None


def json_complex(values: ArrayLike) -> list[list[float]]:
    """Complex numbers as a list of ``[re, im]`` pairs."""
    return [[float(v.real), float(v.imag)] for v in np.atleast_1d(np.asarray(values, complex))]
