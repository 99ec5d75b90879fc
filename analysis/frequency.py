"""Frequency response of SISO state-space systems, vectorised over frequency.

python-control evaluates a state-space response one frequency at a time; the margin and
bandwidth searches of :mod:`analysis.linear_loop` and :mod:`analysis.eso_analysis` evaluate
thousands of frequencies per loop, so they use one batched linear solve instead.
"""

from __future__ import annotations

import control as ct
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["frequency_response"]


def frequency_response(sys: ct.LTI, w: ArrayLike) -> NDArray[np.complex128]:
    """Frequency response ``G(j w)`` (discrete: ``G(exp(j w dt))``) of a SISO system.

    Parameters
    ----------
    sys : ct.LTI
        SISO system, continuous or discrete (converted to state space).
    w : array_like
        Frequencies [rad/s]; none may sit on a pole.

    Returns
    -------
    ndarray of complex
        The response at each frequency, flattened.
    """
    ss = sys if isinstance(sys, ct.StateSpace) else ct.ss(sys)
    if ss.ninputs != 1 or ss.noutputs != 1:
        raise ValueError(f"frequency_response: SISO system expected, got {ss.noutputs} outputs "
                         f"and {ss.ninputs} inputs")
    freq = np.atleast_1d(np.asarray(w, dtype=float)).ravel()
    x = np.exp(1j * freq * ss.dt) if ss.isdtime(strict=True) else 1j * freq
    a, b, c = (np.asarray(m, dtype=float) for m in (ss.A, ss.B, ss.C))
    d = float(np.asarray(ss.D)[0, 0])
    n = a.shape[0]
    if n == 0:
        return np.full(freq.shape, d, dtype=np.complex128)
    m = x[:, None, None] * np.eye(n)[None] - a[None]
    rhs = np.broadcast_to(b[:, 0], (freq.size, n))[..., None].astype(complex)
    sol = np.linalg.solve(m, rhs)[..., 0]
    return np.asarray(sol @ c[0] + d, dtype=np.complex128)
