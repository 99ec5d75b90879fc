"""Figure-returning plots of closed-loop runs: tracking, tracking error and torques.

Every function builds its figure with the object-oriented API and returns the
:class:`matplotlib.figure.Figure`; none calls ``plt.show()``. Close figures with
``plt.close(fig)`` when done. Angles are drawn in degrees, torques in N m, time in s.

Line order (useful when inspecting ``ax.lines``):

* :func:`plot_tracking` -- per subplot, the reference first (once per distinct reference
  signal, normally once), then one angle line per controller in the order given;
* :func:`plot_error` -- one error line per controller, in the order given; with ``metrics``
  then, per controller, its ``+-MTE`` pair (dashed) and its floor pair (dotted);
* :func:`plot_torques` -- motor, disturbance and stop torque.

End-stop contact onsets are marked with ``x`` markers on each controller's curve (a scatter
collection, so they do not appear in ``ax.lines``); in :func:`plot_torques` the contact
intervals are shaded.

Figures are titled with the scenario, the timing mode and the controllers, read from the
results' ``meta`` (as :func:`scenarios.runner.simulate` fills it).

A min/max envelope view of a long run (:meth:`analysis.streaming.Envelope.view`, marked by
``meta["envelope_bin_s"]``) is drawn as the band between each bin's min and max
(:func:`~matplotlib.axes.Axes.fill_between`, edged with the line's width, in
``ax.collections``): the pixels a line through the bins' min and max would cover, at a
fraction of its rendering time. Its line in ``ax.lines`` (same order, colour, style and
legend entry) then holds no data.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.typing import ColorType
from numpy.typing import NDArray

from adaptive.results import AXES, SimResult

__all__ = ["plot_error", "plot_torques", "plot_tracking", "plot_window_mte"]

#: Torque channels drawn by :func:`plot_torques`, with their legend labels.
_TORQUES: tuple[tuple[str, str], ...] = (("tau_motor", "motor"), ("tau_dist", "disturbance"),
                                         ("tau_stop", "end stop"))


def _as_mapping(results: Mapping[str, SimResult] | SimResult) -> dict[str, SimResult]:
    """Accept one result (named after its controller) or a name -> result mapping."""
    if isinstance(results, SimResult):
        name = str(results.meta.get("controller", "result"))
        return {name: results}
    if not isinstance(results, Mapping) or not results:
        raise TypeError(f"results must be a SimResult or a non-empty mapping of controller "
                        f"name to SimResult, got {results!r:.80}")
    for name, res in results.items():
        if not isinstance(res, SimResult):
            raise TypeError(f"results[{name!r}] is a {type(res).__name__}, expected SimResult")
    return dict(results)


def _axis_indices(axis: str | None) -> list[int]:
    """Column indices of the requested gimbal axis, or of both."""
    if axis is None:
        return list(range(len(AXES)))
    if axis not in AXES:
        raise ValueError(f"axis must be one of {AXES} or None, got {axis!r}")
    return [AXES.index(axis)]


def _axes_for(n: int, ax: Axes | Sequence[Axes] | None, ylabel_hint: str) -> tuple[Figure,
                                                                                  list[Axes]]:
    """Create ``n`` stacked subplots sharing time, or validate the caller's axes."""
    if ax is None:
        fig, grid = plt.subplots(n, 1, sharex=True, squeeze=False,
                                 figsize=(8.0, 3.0 * n), layout="constrained")
        return fig, [a for a in grid[:, 0]]
    axes = [ax] if isinstance(ax, Axes) else list(ax)
    if len(axes) != n or not all(isinstance(a, Axes) for a in axes):
        raise ValueError(f"{ylabel_hint} needs {n} Axes for the requested axis selection, "
                         f"got {ax!r}")
    root = axes[0].get_figure(root=True)
    if not isinstance(root, Figure):
        raise ValueError("the given Axes do not belong to a Figure")
    return root, axes


def _title(fig: Figure, runs: Mapping[str, SimResult], what: str) -> None:
    """Suptitle naming what is drawn, the scenario, the timing mode and the controllers."""
    meta = next(iter(runs.values())).meta
    parts = [what]
    if meta.get("scenario"):
        parts.append(str(meta["scenario"]))
    timing = meta.get("timing")
    if isinstance(timing, Mapping) and timing.get("mode"):
        parts.append(f"{timing['mode']} timing")
    parts.append(", ".join(runs))
    fig.suptitle(" | ".join(parts))


def _label(name: str, result: SimResult) -> str:
    """Legend label: the controller name, flagged if the run diverged."""
    return f"{name} (diverged)" if result.diverged else name


def _onsets(result: SimResult, col: int) -> NDArray[np.intp]:
    """Sample indices of end-stop contact onsets on axis ``col``.

    From the 0 -> 1 transitions of the ``contact`` channel if present (a contact at the first
    sample counts), otherwise from ``end_stop`` events (nearest sample at or after the time).
    """
    if "contact" in result.signals:
        c = np.asarray(result.signals["contact"])[:, col] > 0.5
        prev = np.concatenate([[False], c[:-1]])
        return np.flatnonzero(c & ~prev)
    times = [float(e["t"]) for e in result.events
             if e.get("kind") == "end_stop" and e.get("axis") == AXES[col] and "t" in e]
    idx = np.searchsorted(result.t, np.asarray(times, dtype=np.float64))
    return idx[idx < result.t.size].astype(np.intp)


def _mark_contacts(ax: Axes, t: NDArray[np.float64], y: NDArray[np.float64],
                   idx: NDArray[np.intp], color: ColorType, labelled: bool) -> bool:
    """Put ``x`` markers at the contact onsets; return True once the legend entry exists."""
    if idx.size == 0:
        return labelled
    ax.scatter(t[idx], y[idx], marker="x", s=40, color=color, zorder=3,
               label=None if labelled else "end-stop contact")
    return True


def _trace(a: Axes, result: SimResult, y: NDArray[np.float64], **style: Any) -> ColorType:
    """Draw ``y`` against ``result.t`` (a line, or an envelope view's min/max band); return
    its colour."""
    if result.meta.get("envelope_bin_s") is None:
        (line,) = a.plot(result.t, y, **style)
        return line.get_color()
    (line,) = a.plot([], [], **style)           # colour, style and legend entry of the band
    a.fill_between(result.t[0::2], y[0::2], y[1::2], facecolor=line.get_color(),
                   edgecolor=line.get_color(), linewidth=line.get_linewidth(),
                   zorder=line.get_zorder())
    return line.get_color()


def _channel_deg(result: SimResult, name: str, col: int) -> NDArray[np.float64]:
    """One axis of an angle channel, converted to degrees."""
    if name not in result.signals:
        raise ValueError(f"result has no {name!r} channel; present: {sorted(result.signals)}")
    return np.rad2deg(np.asarray(result.signals[name], dtype=np.float64)[:, col])


def plot_tracking(results: Mapping[str, SimResult] | SimResult, axis: str | None = None,
                  ax: Axes | Sequence[Axes] | None = None) -> Figure:
    """Reference and true angle against time, for one or several controllers.

    Parameters
    ----------
    results : mapping of str to SimResult, or SimResult
        Controller name to run (legend labels); a single result is named after
        ``meta["controller"]``.
    axis : {"azimuth", "elevation"} or None, optional
        The gimbal axis to draw; None (default) draws both, in two subplots.
    ax : Axes or sequence of Axes, optional
        Axes to draw into: one for a single gimbal axis, two for both. New ones by default.

    Returns
    -------
    Figure
        The figure; y in [deg], x in [s].

    Raises
    ------
    ValueError
        For an unknown axis, a wrong number of Axes, or a missing ``ref``/``q`` channel.
    TypeError
        If ``results`` is not a SimResult or a mapping of them.
    """
    runs = _as_mapping(results)
    cols = _axis_indices(axis)
    fig, axes = _axes_for(len(cols), ax, "plot_tracking")
    for a, col in zip(axes, cols, strict=True):
        drawn: list[tuple[NDArray[np.float64], NDArray[np.float64]]] = []
        for name, res in runs.items():
            ref = _channel_deg(res, "ref", col)
            if not any(t.shape == res.t.shape and np.array_equal(t, res.t)
                       and np.array_equal(r, ref) for t, r in drawn):
                label = "reference" if not drawn else f"reference ({name})"
                _trace(a, res, ref, color="k", linestyle="--", linewidth=1.0, label=label)
                drawn.append((res.t, ref))
        labelled = False
        for name, res in runs.items():
            q = _channel_deg(res, "q", col)
            color = _trace(a, res, q, label=_label(name, res))
            labelled = _mark_contacts(a, res.t, q, _onsets(res, col), color, labelled)
        a.set_title(AXES[col])
        a.set_ylabel(f"{AXES[col]} angle [deg]")
        a.grid(True, alpha=0.3)
        a.legend(loc="best")
    axes[-1].set_xlabel("time [s]")
    if ax is None:
        _title(fig, runs, "tracking")
    return fig


def plot_error(results: Mapping[str, SimResult] | SimResult, axis: str | None = None,
               ax: Axes | Sequence[Axes] | None = None,
               metrics: Mapping[str, Mapping[str, Any]] | None = None) -> Figure:
    """Tracking error ``ref - q`` against time, for one or several controllers.

    Parameters
    ----------
    results : mapping of str to SimResult, or SimResult
        Controller name to run (legend labels); a single result is named after
        ``meta["controller"]``.
    axis : {"azimuth", "elevation"} or None, optional
        The gimbal axis to draw; None (default) draws both, in two subplots.
    ax : Axes or sequence of Axes, optional
        Axes to draw into: one for a single gimbal axis, two for both. New ones by default.
    metrics : mapping of str to dict, optional
        Controller name to its metrics (``mte_deg`` and ``floor_mte_deg`` per axis, as
        :func:`scenarios.runner.run_scenario` gives them): each controller's ``+-MTE`` and
        floor are drawn as horizontal lines and quoted in the legend.

    Returns
    -------
    Figure
        The figure; error in [deg], time in [s].

    Raises
    ------
    ValueError
        For an unknown axis, a wrong number of Axes, a missing ``ref``/``q`` channel, or a
        controller without metrics.
    TypeError
        If ``results`` is not a SimResult or a mapping of them.
    """
    runs = _as_mapping(results)
    cols = _axis_indices(axis)
    missing = sorted(set(runs) - set(metrics)) if metrics is not None else []
    if missing:
        raise ValueError(f"metrics has no entry for {missing}; given: {sorted(metrics or {})}")
    fig, axes = _axes_for(len(cols), ax, "plot_error")
    for a, col in zip(axes, cols, strict=True):
        labelled = False
        colors = {}
        for name, res in runs.items():
            err = (_channel_deg(res, "err", col) if "err" in res.signals     # an envelope
                   else _channel_deg(res, "ref", col) - _channel_deg(res, "q", col))
            colors[name] = _trace(a, res, err, label=_label(name, res))
            labelled = _mark_contacts(a, res.t, err, _onsets(res, col), colors[name], labelled)
        for name, m in ({} if metrics is None else {n: metrics[n] for n in runs}).items():
            for key, style, what in (("mte_deg", "--", "MTE"), ("floor_mte_deg", ":", "floor")):
                level = float(m[key][AXES[col]])
                for sign in (1.0, -1.0):
                    a.axhline(sign * level, color=colors[name], linestyle=style,
                              linewidth=1.0,
                              label=f"{name} {what} {level:.4f} deg" if sign > 0 else None)
        a.set_title(AXES[col])
        a.set_ylabel(f"{AXES[col]} error [deg]")
        a.grid(True, alpha=0.3)
        a.legend(loc="best")
    axes[-1].set_xlabel("time [s]")
    if ax is None:
        _title(fig, runs, "tracking error")
    return fig


def plot_torques(result: SimResult, ax: Sequence[Axes] | None = None) -> Figure:
    """Motor, disturbance (Eq. 7) and end-stop torques of one run, per gimbal axis.

    Parameters
    ----------
    result : SimResult
        The run, with ``tau_motor``, ``tau_dist`` and ``tau_stop`` channels [N m]; contact
        intervals are shaded when a ``contact`` channel is present.
    ax : sequence of two Axes, optional
        Axes for azimuth and elevation; new ones by default.

    Returns
    -------
    Figure
        Two subplots (azimuth, elevation); torque in [N m], time in [s].

    Raises
    ------
    ValueError
        If a torque channel is missing or ``ax`` does not hold two Axes.
    TypeError
        If ``result`` is not a SimResult.
    """
    if not isinstance(result, SimResult):
        raise TypeError(f"result must be a SimResult, got {type(result).__name__}")
    for name, _ in _TORQUES:
        if name not in result.signals:
            raise ValueError(f"result has no {name!r} channel; present: "
                             f"{sorted(result.signals)}")
    fig, axes = _axes_for(len(AXES), ax, "plot_torques")
    t = np.asarray(result.t, dtype=np.float64)
    for col, a in enumerate(axes):
        for name, label in _TORQUES:
            _trace(a, result, np.asarray(result.signals[name], dtype=np.float64)[:, col],
                   label=label)
        if "contact" in result.signals:
            c = np.asarray(result.signals["contact"])[:, col] > 0.5
            edges = np.diff(np.concatenate([[0], c.astype(np.int8), [0]]))
            starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
            for k, (i0, i1) in enumerate(zip(starts, stops, strict=True)):
                t1 = t[i1] if i1 < t.size else t[-1]
                a.axvspan(t[i0], t1, color="tab:red", alpha=0.15,
                          label="end-stop contact" if k == 0 else None)
        a.set_title(AXES[col])
        a.set_ylabel(f"{AXES[col]} torque [N m]")
        a.grid(True, alpha=0.3)
        a.legend(loc="best")
    axes[-1].set_xlabel("time [s]")
    if ax is None:
        name = str(result.meta.get("controller", "result"))
        _title(fig, {name: result}, "torques")
    return fig


def plot_window_mte(windows: Mapping[str, Sequence[Mapping[str, Any]]]) -> Figure:
    """MTE of each time window against time, per gimbal axis and controller (soak runs).

    Parameters
    ----------
    windows : mapping of str to list of dict
        Controller name to its windows (:meth:`analysis.streaming.MetricsAccumulator.windows`:
        ``t0_s``, ``t1_s``, ``mte_deg`` per axis).

    Returns
    -------
    Figure
        Two subplots (azimuth, elevation); MTE in [deg] at the windows' mid times [s].
    """
    fig, axes = _axes_for(len(AXES), None, "plot_window_mte")
    for col, a in enumerate(axes):
        for name, rows in windows.items():
            mid = [0.5 * (float(w["t0_s"]) + float(w["t1_s"])) for w in rows]
            mte = [float(w["mte_deg"][AXES[col]]) for w in rows]
            a.plot(mid, mte, marker=".", label=name)
        a.set_title(AXES[col])
        a.set_ylabel(f"{AXES[col]} MTE per window [deg]")
        a.grid(True, alpha=0.3)
        a.legend(loc="best")
    axes[-1].set_xlabel("time [s]")
    return fig
