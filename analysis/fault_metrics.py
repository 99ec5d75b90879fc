"""Chunk-by-chunk metrics of a run under a fault: peak errors and the monitor's trips.

:class:`FaultMetrics` is a chunk sink (:data:`adaptive.loop.ChunkSink`) that keeps

* the **peak error** per axis: the largest mean of the error over a sliding window of
  :data:`PEAK_WINDOW_S` (10 ms), of the measured error ``|ref - y|`` (what the gimbal sees; a
  one-sample encoder spike of 1 deg adds 0.1 deg to it, not 1 deg) and of the true error
  ``|ref - q|`` (for the report);
* the samples at which the runtime-assurance monitor tripped (``rta_trip`` code > 0, one
  sample per trip; none for a controller without a monitor).

Memory is bounded by the window and the trips.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

__all__ = ["FaultMetrics", "PEAK_WINDOW_S", "FAULT_METRICS"]

#: Length of the sliding window of the peak errors [s].
PEAK_WINDOW_S = 0.01
#: What :meth:`FaultMetrics.result` gives, each a pair: the peak measured and true errors
#: [azimuth, elevation] [deg], and ``monitor_trips`` = [trips in the run, time from the fault
#: to the first trip at or after it [s] (nan: none)].
FAULT_METRICS = ("peak_err_meas_deg", "peak_err_true_deg", "monitor_trips")


class FaultMetrics:
    """Peak errors and trips of one run (see the module docstring).

    Parameters
    ----------
    dt : float
        Control step [s].
    """

    def __init__(self, dt: float) -> None:
        self.dt = float(dt)
        self.window = max(1, int(round(PEAK_WINDOW_S / self.dt)))
        self._tail = {k: np.zeros((0, 2)) for k in ("meas", "true")}
        self._peak = {k: np.full(2, -np.inf) for k in ("meas", "true")}
        self.trips: list[int] = []
        """Sample index of every trip."""

    def __call__(self, start: int, signals: Mapping[str, NDArray[np.float64]]) -> None:
        """Add the chunk of samples ``start ..``."""
        for key, angle in (("meas", "y"), ("true", "q")):
            err = np.vstack([self._tail[key], np.abs(signals["ref"] - signals[angle])])
            if err.shape[0] >= self.window:
                cs = np.vstack([np.zeros((1, 2)), np.cumsum(err, axis=0)])
                means = (cs[self.window:] - cs[:-self.window]) / self.window
                self._peak[key] = np.maximum(self._peak[key], means.max(axis=0))
            self._tail[key] = err[-(self.window - 1):] if self.window > 1 else err[:0]
        if "rta_trip" in signals:
            self.trips += [start + int(k) for k in np.flatnonzero(signals["rta_trip"][:, 0] > 0.5)]

    def result(self, fault_s: float) -> dict[str, list[float]]:
        """The :data:`FAULT_METRICS` of the run so far, the fault acting from ``fault_s`` [s]."""
        after = [k for k in self.trips if k * self.dt >= fault_s - 0.5 * self.dt]
        first = after[0] * self.dt - fault_s if after else math.nan
        peak = {k: [float(np.rad2deg(v)) if np.isfinite(v) else math.nan for v in p]
                for k, p in self._peak.items()}
        return {"peak_err_meas_deg": peak["meas"], "peak_err_true_deg": peak["true"],
                "monitor_trips": [float(len(self.trips)), first]}
