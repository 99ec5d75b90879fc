"""Change detector on the NN compensator's residual: a one-sided CUSUM of its standardised energy.

The residual of the running compensator is ``e = Delta r_ddot - NN(r, r_dot, r_ddot)`` per
axis [rad/s^2]: zero for a perfect net, a stationary noise while the plant and disturbance do
not change. After a change (new disturbance, new mass properties) the net no longer matches
and ``e`` grows. The detector calibrates the mean ``m`` and standard deviation ``s`` per axis
over the first ``calib_samples`` samples it sees with the current net, then runs Page's CUSUM
on the standardised energy

    g_k = mean_axes(((e_k - m) / s)^2) - 1,      S_k = max(0, S_{k-1} + g_k - drift),

and raises an alarm when ``S_k > threshold``. ``g`` has zero mean while the residual keeps its
calibrated statistics; a shift of the mean by ``d`` standard deviations raises its mean by
``d^2 / 2`` (both axes) and a larger variance raises it too, so both kinds of change are seen,
and only a worse residual can alarm. The last sample at which ``S`` was zero is the
change-point estimate (the CUSUM's maximum-likelihood change time): the online trainer drops
the data before it. For independent Gaussian residuals ``g`` has unit variance and the mean
run length to a false alarm at ``drift = 0.5`` grows like ``exp(threshold)`` (Siegmund's
approximation); real residuals are correlated, so the scenario sets the threshold and the test
suite measures the false-alarm rate on a long stationary sequence.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from codegen import validation as check

__all__ = ["DetectorConfig", "ResidualDetector", "cusum"]


@dataclass(frozen=True)
class DetectorConfig:
    """Settings of :class:`ResidualDetector`."""

    drift: float = 0.5
    """CUSUM allowance subtracted from each standardised-energy sample (> 0)."""
    threshold: float = 16.0
    """Alarm level of the CUSUM statistic (> 0)."""
    calib_samples: int = 100
    """Samples that calibrate the residual's mean and std after every (re)start (>= 10)."""

    def __post_init__(self) -> None:
        check.number(self.drift, "DetectorConfig.drift", 0.0, lo_open=True)
        check.number(self.threshold, "DetectorConfig.threshold", 0.0, lo_open=True)
        check.integer(self.calib_samples, "DetectorConfig.calib_samples", 10)


def cusum(g: NDArray[np.float64], drift: float, threshold: float, s0: float = 0.0
          ) -> tuple[NDArray[np.float64], list[int]]:
    """Page's one-sided CUSUM ``S_k = max(0, S_{k-1} + g_k - drift)``, restarted at 0 after
    each alarm (``S_k > threshold``).

    Parameters
    ----------
    g : ndarray, shape (n,)
        Increments (zero mean before a change).
    drift, threshold : float
        Allowance and alarm level.
    s0 : float
        Statistic before the first sample.

    Returns
    -------
    S : ndarray, shape (n,)
        The statistic after each sample (the value that alarmed, before the restart).
    alarms : list of int
        Indices of the alarming samples.
    """
    S = np.empty(len(g))
    s = float(s0)
    alarms = []
    for k, gk in enumerate(np.asarray(g, dtype=float).tolist()):
        s = max(0.0, s + gk - drift)
        S[k] = s
        if s > threshold:
            alarms.append(k)
            s = 0.0
    return S, alarms


@dataclass
class ResidualDetector:
    """Stateful CUSUM detector over residual samples of both axes (module docstring).

    Feed it with :meth:`update`; :meth:`restart` after new weights take effect. The trace of
    the statistic (sample index, ``S``) is kept for the run's plots.
    """

    config: DetectorConfig
    mean_: NDArray[np.float64] = field(default_factory=lambda: np.zeros(2))
    std_: NDArray[np.float64] = field(default_factory=lambda: np.ones(2))
    calibrated_: bool = False
    stat_: float = 0.0
    last_zero_: int = 0
    _calib: list[NDArray[np.float64]] = field(default_factory=list)
    trace_k: list[int] = field(default_factory=list)
    trace_s: list[float] = field(default_factory=list)
    alarms_: list[int] = field(default_factory=list)

    def restart(self, k: int) -> None:
        """Forget the calibration and the statistic; calibrate again from sample ``k`` on."""
        self.calibrated_ = False
        self.stat_ = 0.0
        self.last_zero_ = k
        self._calib = []

    def update(self, k: NDArray[np.int64], e: NDArray[np.float64]) -> int | None:
        """Process residual samples ``e`` (m, 2) [rad/s^2] taken at step indices ``k`` (m,).

        Returns
        -------
        int or None
            The change-point estimate (step index of the last sample with ``S = 0``) at the
            first alarm in these samples, else None. After an alarm the statistic restarts
            from zero with the same calibration, so a residual that stays bad alarms again;
            every alarm's sample index is kept in ``alarms_``.
        """
        e = np.asarray(e, dtype=float).reshape(-1, 2)
        k = np.asarray(k, dtype=np.int64)
        if not self.calibrated_:
            need = self.config.calib_samples - sum(len(c) for c in self._calib)
            self._calib.append(e[:need])
            e, k = e[need:], k[need:]
            if sum(len(c) for c in self._calib) < self.config.calib_samples:
                return None
            ref = np.vstack(self._calib)
            self.mean_ = ref.mean(axis=0)
            self.std_ = np.maximum(ref.std(axis=0), 1e-12)
            self.calibrated_ = True
        if len(e) == 0:
            return None
        g = np.mean(((e - self.mean_) / self.std_) ** 2, axis=1) - 1.0
        S, alarms = cusum(g, self.config.drift, self.config.threshold, self.stat_)
        self.trace_k.extend(k.tolist())
        self.trace_s.extend(S.tolist())
        first: int | None = None
        zero = S == 0.0
        for a in alarms:
            before = np.flatnonzero(zero[:a])
            change = int(k[before[-1]]) if before.size else self.last_zero_
            if first is None:
                first = change
            self.alarms_.append(int(k[a]))
            zero[a] = True                       # the statistic restarts after an alarm
        last = np.flatnonzero(zero)
        if last.size:
            self.last_zero_ = int(k[last[-1]])
        self.stat_ = 0.0 if alarms and alarms[-1] == len(g) - 1 else float(S[-1])
        return first
