"""Metrics and plot views of a run computed chunk by chunk, in memory bounded by a constant.

A long run hands its signals to sinks one compiled chunk at a time
(:data:`adaptive.loop.ChunkSink`: ``sink(start, signals)`` with the index of the chunk's first
sample and name -> (m, 2) arrays). The sinks here keep only running sums, extrema and a fixed
number of bins, so a one-hour run costs the same memory as a ten-second one:

* :class:`MetricsAccumulator` gives the dict of :func:`analysis.metrics.tracking_metrics`
  (same keys, same definitions: extrema, counts, settling and contact times exactly, means and
  RMS values to rounding, since they sum chunk by chunk instead of pairwise over the whole
  array), plus the MTE per time window (``window_s``) for soak runs;
* :class:`Envelope` keeps the min/max of chosen channels in a fixed number of time bins and
  returns them as a :class:`~adaptive.results.SimResult` the plot functions draw directly: a
  line through each bin's min and max covers exactly the pixels of the full-rate line;
* :class:`BlockSink` joins the rollout's small chunks into large blocks for the other sinks.
"""

from __future__ import annotations

import math
import queue
import threading
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adaptive.results import AXES, SimResult

__all__ = ["MetricsAccumulator", "Envelope", "BlockSink", "ThreadSink", "fan_out",
           "window_drift"]

Signals = dict[str, NDArray[np.float64]]


def fan_out(*sinks: Any) -> Any:
    """One chunk sink that calls each of ``sinks`` in turn (``None`` entries are skipped)."""
    active = [s for s in sinks if s is not None]

    def sink(start: int, signals: Signals) -> None:
        for s in active:
            s(start, signals)

    return sink


class BlockSink:
    """Chunk sink joining consecutive chunks into blocks of at least ``block`` samples.

    The compiled rollout hands over 500-step chunks; the output sinks (metrics, envelopes,
    HDF5, CSV, the ``tau_res`` evaluation) cost mostly per call at that size, so they see the
    same samples in the same order in far fewer calls. A worker thread does not pay here:
    the sinks hold the GIL and the rollout, which releases it, then waits to get it back
    after every chunk (measured: 1.5x the wall time of this synchronous join on a loaded
    two-core machine).

    Parameters
    ----------
    sink : callable
        ``sink(start, signals)`` (:data:`adaptive.loop.ChunkSink`).
    block : int, optional
        Samples per call of ``sink`` (default 10 000; :meth:`close` passes the rest).
    """

    def __init__(self, sink: Callable[[int, Signals], None], block: int = 10_000) -> None:
        self.sink, self.block = sink, block
        self._pending: list[tuple[int, Signals]] = []
        self._size = 0

    def __call__(self, start: int, signals: Signals) -> None:
        """Add the chunk of samples ``start ..``; pass a block on when it is full."""
        self._pending.append((start, signals))
        self._size += next(iter(signals.values())).shape[0] if signals else 0
        if self._size >= self.block:
            self.close()

    def close(self) -> None:
        """Pass on what is pending (every chunk received reaches ``sink``)."""
        pending, self._pending, self._size = self._pending, [], 0
        if not pending:
            return
        start, first = pending[0]
        self.sink(start, first if len(pending) == 1 else {
            k: np.concatenate([c[k] for _, c in pending]) for k in first})


class ThreadSink:
    """Chunk sink handing each block to ``sink`` on a worker thread, in order.

    For sinks that spend their time in code that releases the GIL (file writes, the
    compiled CSV formatter, numpy on whole blocks; h5py does not): the loop computes the
    next block meanwhile. At most ``depth`` blocks wait (memory stays bounded; a full queue
    makes the caller wait). An exception in ``sink`` is raised again by the next call or by
    :meth:`close`; the blocks after it are dropped.

    Parameters
    ----------
    sink : callable
        ``sink(start, signals)`` (:data:`adaptive.loop.ChunkSink`).
    depth : int, optional
        Blocks that may wait for the worker (default 2).
    """

    def __init__(self, sink: Callable[[int, Signals], None], depth: int = 2) -> None:
        self.sink = sink
        self._queue: queue.Queue[tuple[int, Signals] | None] = queue.Queue(maxsize=depth)
        self._error: BaseException | None = None        # to raise in the caller, once
        self._failed = False                            # the worker drops what follows
        self._thread = threading.Thread(target=self._work, name="sink-writer", daemon=True)
        self._thread.start()

    def _work(self) -> None:
        while (item := self._queue.get()) is not None:
            if not self._failed:
                try:
                    self.sink(*item)
                except BaseException as exc:            # raised in the caller's thread
                    self._failed, self._error = True, exc

    def _raise(self) -> None:
        if self._error is not None:
            error, self._error = self._error, None
            raise error

    def __call__(self, start: int, signals: Signals) -> None:
        """Queue the block of samples ``start ..`` for the worker."""
        self._raise()
        self._queue.put((start, signals))

    def close(self) -> None:
        """Wait until the worker has passed on every queued block; raise its error, if any."""
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join()
        self._raise()


def _finite(name: str, block: NDArray[np.float64], start: int, dt: float) -> None:
    bad = ~np.isfinite(block)
    if bad.any():
        k = int(np.argmax(bad.any(axis=1)))
        raise ValueError(f"channel {name!r} is not finite at t = {float(start + k) * dt!r} s")


class MetricsAccumulator:
    """Chunk sink computing :func:`analysis.metrics.tracking_metrics` incrementally.

    Parameters
    ----------
    dt : float
        Sample step [s]; sample ``k`` is at ``t = k dt`` (as in :class:`SimResult`).
    settle_tol_deg : float, optional
        Settling band half-width [deg] (default 0.05, as ``tracking_metrics``).
    start : float, optional
        Score only the samples with ``t >= start`` [s].
    window_s : float or None, optional
        Also keep the MTE of each window ``[i w, (i + 1) w)`` of this length [s]
        (:meth:`windows`); whole samples per window.
    """

    CHANNELS = ("ref", "q", "tau_motor", "current", "contact")
    """The channels the metrics read."""

    def __init__(self, dt: float, settle_tol_deg: float = 0.05, start: float = 0.0,
                 window_s: float | None = None) -> None:
        if not settle_tol_deg > 0:
            raise ValueError(f"settling tolerance must be > 0, got {settle_tol_deg!r}")
        if not math.isfinite(start):
            raise ValueError(f"start must be a finite time [s], got {start!r}")
        self.dt, self.tol, self.start = float(dt), float(settle_tol_deg), float(start)
        self.window_steps = None if window_s is None else max(1, round(window_s / dt))
        self.n_total = 0                        # samples received
        self.n = 0                              # samples with t >= start
        self.first_k: int | None = None         # first sample with t >= start
        z = np.zeros(len(AXES))
        self.sum_abs, self.sum_sq, self.sum_tau_sq = z.copy(), z.copy(), z.copy()
        self.max_abs, self.max_tau, self.max_cur = z.copy(), z.copy(), z.copy()
        self.last_out = np.full(len(AXES), -1, dtype=np.int64)   # last k with |err| >= tol
        self.contacts = np.zeros(len(AXES), dtype=np.int64)
        self.first_contact: list[float | None] = [None] * len(AXES)
        self.contact_prev = np.zeros(len(AXES), dtype=bool)
        self.win_sum: dict[int, NDArray[np.float64]] = {}
        self.win_n: dict[int, int] = {}

    def __call__(self, start: int, signals: Signals) -> None:
        """Add the chunk of samples ``start .. start + m - 1``."""
        if start != self.n_total:
            raise ValueError(f"MetricsAccumulator: chunk starts at sample {start}, expected "
                             f"{self.n_total} (chunks must arrive in order)")
        for name in self.CHANNELS:
            if name not in signals:
                raise ValueError(f"result has no {name!r} channel; channels present: "
                                 f"{sorted(signals)}")
        m = signals["q"].shape[0]
        if m == 0:
            return
        # Axis-major copies: numpy reduces a (2, m) array along its rows 10-20x faster than
        # an (m, 2) one along its columns (the finiteness check too).
        copies = [np.ascontiguousarray(signals[c].T) for c in self.CHANNELS]
        for name, c in zip(self.CHANNELS, copies, strict=True):
            if not np.isfinite(c).all():
                _finite(name, signals[name], start, self.dt)
        ref, q, tau, cur, con = copies
        err = ref - q                           # (not in place: a copy may be a view)
        np.rad2deg(err, out=err)
        abs_err = np.abs(err)
        contact = con > 0.5
        onset = contact.copy()                  # contact onsets: 0 -> 1 from the last sample
        onset[:, 0] &= ~self.contact_prev
        onset[:, 1:] &= ~contact[:, :-1]
        self.contact_prev = contact[:, -1]
        self.n_total += m
        if self.window_steps is not None:
            self._windows(start, abs_err)
        skip = self._skipped(start, m)          # t = k dt grows with k: the kept samples
        if skip == m:                           # are the block's tail
            return
        if self.first_k is None:
            self.first_k = start + skip
        if skip:
            err, abs_err, tau, cur = err[:, skip:], abs_err[:, skip:], tau[:, skip:], cur[:, skip:]
            onset = onset[:, skip:]
        self.n += m - skip
        self.sum_abs += abs_err.sum(axis=1)
        self.sum_sq += (err * err).sum(axis=1)
        self.sum_tau_sq += (tau * tau).sum(axis=1)
        self.max_abs = np.maximum(self.max_abs, abs_err.max(axis=1))
        self.max_tau = np.maximum(self.max_tau, np.maximum(tau.max(axis=1), -tau.min(axis=1)))
        self.max_cur = np.maximum(self.max_cur, np.maximum(cur.max(axis=1), -cur.min(axis=1)))
        k0 = start + skip                       # sample index of the first kept row
        out = abs_err >= self.tol
        has_out = out.any(axis=1)
        last = out.shape[1] - 1 - np.argmax(out[:, ::-1], axis=1)
        self.last_out = np.where(has_out, k0 + last, self.last_out)
        count = np.count_nonzero(onset, axis=1)
        for j in np.flatnonzero(count):
            if self.first_contact[j] is None:
                self.first_contact[j] = float(k0 + int(np.argmax(onset[j]))) * self.dt
        self.contacts += count

    def _skipped(self, start: int, m: int) -> int:
        """How many of the block's first samples lie before ``start`` [s]."""
        if float(start) * self.dt >= self.start:
            return 0
        t = (start + np.arange(m)).astype(np.float64) * self.dt
        return int(np.count_nonzero(t < self.start))

    def _windows(self, start: int, abs_err: NDArray[np.float64]) -> None:
        """Add the block's |error| (axis-major, (2, m)) to the sums of its windows."""
        assert self.window_steps is not None
        w, m = self.window_steps, abs_err.shape[1]
        first, last = start // w, (start + m - 1) // w
        edges = np.arange(first, last + 1) * w - start      # window starts within the block
        edges[0] = 0
        sums = np.add.reduceat(abs_err, edges, axis=1)
        counts = np.diff(np.append(edges, m))
        for i, c in enumerate(counts):
            self.win_sum[first + i] = self.win_sum.get(first + i, 0.0) + sums[:, i]
            self.win_n[first + i] = self.win_n.get(first + i, 0) + int(c)

    def _settling(self, j: int) -> float | None:
        assert self.first_k is not None
        last = int(self.last_out[j])
        if last < 0:
            return float(self.first_k) * self.dt
        return None if last == self.n_total - 1 else float(last + 1) * self.dt

    def result(self) -> dict[str, dict[str, Any]]:
        """The :func:`analysis.metrics.tracking_metrics` dict of the samples received.

        Raises
        ------
        ValueError
            If no sample lies at or after ``start``.
        """
        if self.n == 0:
            last = (self.n_total - 1) * self.dt if self.n_total else None
            raise ValueError(f"no samples at or after start = {self.start!r} s (run ends at "
                             f"{last!r} s)")

        def axes(values: Sequence[Any]) -> dict[str, Any]:
            return dict(zip(AXES, values, strict=True))

        n = self.n
        return {
            "mte_deg": axes([float(v) for v in self.sum_abs / n]),
            "max_err_deg": axes([float(v) for v in self.max_abs]),
            "rms_err_deg": axes([float(v) for v in np.sqrt(self.sum_sq / n)]),
            "settling_s": axes([self._settling(j) for j in range(len(AXES))]),
            "rms_torque_Nm": axes([float(v) for v in np.sqrt(self.sum_tau_sq / n)]),
            "peak_torque_Nm": axes([float(v) for v in self.max_tau]),
            "peak_current_A": axes([float(v) for v in self.max_cur]),
            "end_stop_contacts": axes([int(v) for v in self.contacts]),
            "first_contact_s": axes(self.first_contact),
        }

    def windows(self) -> list[dict[str, Any]]:
        """MTE per window: ``[{"t0_s", "t1_s", "samples", "mte_deg": {axis: deg}}, ...]``.

        Raises
        ------
        ValueError
            If the accumulator was built without ``window_s``.
        """
        if self.window_steps is None:
            raise ValueError("MetricsAccumulator was built without window_s")
        w = self.window_steps
        return [{"t0_s": float(i * w) * self.dt, "t1_s": float((i + 1) * w) * self.dt,
                 "samples": self.win_n[i],
                 "mte_deg": dict(zip(AXES, (float(v) for v in self.win_sum[i] / self.win_n[i]),
                                     strict=True))}
                for i in sorted(self.win_sum)]


class Envelope:
    """Chunk sink keeping the min and max of some channels in ``bins`` time bins.

    Parameters
    ----------
    n_total : int
        Samples the run will have (sets the bin width, ``ceil(n_total / bins)`` samples).
    dt : float
        Sample step [s].
    channels : sequence of str
        Channels to keep; ``"err"`` is the tracking error ``ref - q`` [rad].
    bins : int, optional
        Number of bins (default 2000: finer than a figure's pixel columns).
    """

    def __init__(self, n_total: int, dt: float, channels: Sequence[str],
                 bins: int = 2000) -> None:
        if n_total < 1 or bins < 1:
            raise ValueError(f"Envelope: need n_total >= 1 and bins >= 1, got {n_total}, {bins}")
        self.dt, self.channels = float(dt), tuple(channels)
        self.width = -(-n_total // bins)
        n_bins = -(-n_total // self.width)
        self.lo = {c: np.full((n_bins, len(AXES)), np.inf) for c in self.channels}
        self.hi = {c: np.full((n_bins, len(AXES)), -np.inf) for c in self.channels}
        self.filled = np.zeros(n_bins, dtype=bool)

    def __call__(self, start: int, signals: Signals) -> None:
        """Fold the chunk of samples ``start ..`` into the bins."""
        m = signals["q"].shape[0]
        if m == 0:
            return
        idx = (start + np.arange(m)) // self.width
        first = np.flatnonzero(np.r_[True, np.diff(idx) > 0])
        bins = idx[first]
        self.filled[bins] = True
        for c in self.channels:
            x = signals["ref"] - signals["q"] if c == "err" else signals[c]
            self.lo[c][bins] = np.minimum(self.lo[c][bins], np.minimum.reduceat(x, first))
            self.hi[c][bins] = np.maximum(self.hi[c][bins], np.maximum.reduceat(x, first))

    def view(self, meta: dict[str, Any] | None = None, status: str = "ok",
             message: str = "") -> SimResult:
        """The envelope as a result to plot: per bin its min at the bin's start and its max
        half a bin later, with ``meta["envelope_bin_s"]`` the bin width [s]
        (:mod:`analysis.plots` draws it as a band); bins of one sample give the samples
        themselves (and no ``envelope_bin_s``)."""
        bins = np.flatnonzero(self.filled)
        t0 = bins.astype(np.float64) * self.width * self.dt
        if self.width == 1:
            return SimResult(t0, {c: self.lo[c][bins] for c in self.channels}, dict(meta or {}),
                             status, message)
        t = np.column_stack([t0, t0 + 0.5 * self.width * self.dt]).ravel()
        signals = {c: np.stack([self.lo[c][bins], self.hi[c][bins]], axis=1).reshape(-1, 2)
                   for c in self.channels}
        return SimResult(t, signals, {**(meta or {}), "envelope_bin_s": self.width * self.dt},
                         status, message)


def window_drift(windows: list[dict[str, Any]]) -> dict[str, dict[str, float] | None]:
    """Drift of the per-window MTE over a run, per axis.

    The first window holds the start-up transient and is left out; the rest give the
    least-squares slope of the MTE against the windows' mid times, in deg per hour, with its
    standard error (from the scatter of the windows about the line: a slope within about two
    standard errors of zero is no drift), the spread (min, max) and the first and last
    window. ``None`` for an axis with fewer than three windows after the first.

    Parameters
    ----------
    windows : list of dict
        :meth:`MetricsAccumulator.windows`.

    Returns
    -------
    dict
        ``{axis: {"slope_deg_per_h", "slope_stderr_deg_per_h", "first_deg", "last_deg",
        "min_deg", "max_deg"} or None}``.
    """
    rest = windows[1:]
    out: dict[str, dict[str, float] | None] = {}
    for axis in AXES:
        if len(rest) < 3:
            out[axis] = None
            continue
        mid = np.array([0.5 * (w["t0_s"] + w["t1_s"]) for w in rest]) / 3600.0
        mte = np.array([w["mte_deg"][axis] for w in rest])
        slope, icpt = np.polyfit(mid, mte, 1)
        resid = mte - (slope * mid + icpt)
        spread = float(np.sum((mid - mid.mean()) ** 2))
        stderr = math.sqrt(float(resid @ resid) / (mid.size - 2) / spread)
        out[axis] = {"slope_deg_per_h": float(slope), "slope_stderr_deg_per_h": stderr,
                     "first_deg": float(mte[0]),
                     "last_deg": float(mte[-1]), "min_deg": float(mte.min()),
                     "max_deg": float(mte.max())}
    return out
