"""Tracking and effort metrics of a closed-loop run, and the paper's MTE comparison tables.

The paper compares controllers by the mean tracking error (MTE) of each gimbal axis and by the
"% decrease" of the MTE relative to the legacy ADRC (Sec. IV, Tables III and IV). This module
computes that measure from a :class:`adaptive.results.SimResult`, together with a few companion
metrics (peak and RMS error, start-up settling time, control effort, end-stop contacts).

Conventions
-----------
* Signals inside a result are SI (rad, N m, A); angles leave this module in **degrees**.
* The tracking error is ``ref - q`` (reference minus the *true* angle, not the encoder reading).
* All statistics are taken over the samples with ``t >= start``. The simulator samples at a
  fixed control step and ``t`` holds the start of each step, so every sample stands for one
  step of equal length and the sample mean is the time mean (rectangle rule). This is the
  paper's ``mean(abs(e))`` of a fixed-step run.
* A diverged run is truncated, and its metrics would flatter the controller; they are refused
  unless ``allow_diverged=True`` is passed explicitly.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, overload

import numpy as np
from numpy.typing import NDArray

from adaptive.results import AXES, SimResult

__all__ = [
    "METRIC_NAMES",
    "contact_onsets",
    "improvement_percent",
    "metrics_table",
    "mte",
    "settling_time",
    "tracking_metrics",
]

#: Keys of :func:`tracking_metrics`, in output order; each value is a per-axis dict.
METRIC_NAMES: tuple[str, ...] = ("mte_deg", "max_err_deg", "rms_err_deg", "settling_s",
                                 "rms_torque_Nm", "peak_torque_Nm", "peak_current_A",
                                 "end_stop_contacts", "first_contact_s")

#: Row labels of :func:`metrics_table` for the metrics that have a conventional short name.
_LABELS: dict[str, str] = {
    "mte_deg": "MTE [deg]", "max_err_deg": "max error [deg]", "rms_err_deg": "RMS error [deg]",
    "settling_s": "settling [s]", "rms_torque_Nm": "RMS torque [N m]",
    "peak_torque_Nm": "peak torque [N m]", "peak_current_A": "peak current [A]",
    "end_stop_contacts": "end-stop contacts", "first_contact_s": "first contact [s]",
}


def _channel(result: SimResult, name: str) -> NDArray[np.float64]:
    """Return channel ``name`` as a float (N, 2) array, checking presence, shape and finiteness."""
    if name not in result.signals:
        raise ValueError(f"result has no {name!r} channel; channels present: "
                         f"{sorted(result.signals)}")
    arr = np.asarray(result.signals[name], dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != len(AXES):
        raise ValueError(f"channel {name!r} has shape {arr.shape}, expected (N, {len(AXES)})")
    bad = ~np.isfinite(arr)
    if bad.any():
        k = int(np.argmax(bad.any(axis=1)))
        raise ValueError(f"channel {name!r} is not finite at t = {float(result.t[k])!r} s")
    return arr


def _window(result: SimResult, start: float, allow_diverged: bool) -> NDArray[np.bool_]:
    """Boolean mask of the samples with ``t >= start``, after checking the run may be scored."""
    if result.diverged and not allow_diverged:
        raise ValueError(f"result diverged ({result.message!r}); its metrics cover a truncated "
                         "run. Pass allow_diverged=True to score it anyway")
    if not math.isfinite(start):
        raise ValueError(f"start must be a finite time [s], got {start!r}")
    t = np.asarray(result.t, dtype=np.float64)
    mask = t >= start
    if not mask.any():
        last = float(t[-1]) if t.size else None
        raise ValueError(f"no samples at or after start = {start!r} s (run ends at {last!r} s)")
    return mask


def _error_deg(result: SimResult) -> NDArray[np.float64]:
    """Tracking error ``ref - q`` [deg], shape (N, 2)."""
    return np.rad2deg(_channel(result, "ref") - _channel(result, "q"))


def _per_axis(values: Any) -> dict[str, Any]:
    """Map a length-2 sequence to ``{"azimuth": v0, "elevation": v1}``."""
    return dict(zip(AXES, values, strict=True))


def settling_time(t: NDArray[np.float64], err: NDArray[np.float64], tol: float) -> float | None:
    """Start-up settling time of one error signal.

    Definition: the earliest sample time ``t[k]`` such that ``|err[j]| < tol`` for every
    ``j >= k`` up to the end of the record. The result is therefore a sample time: it lies
    within one sample after the continuous-time crossing of the last excursion.

    Parameters
    ----------
    t : ndarray, shape (N,)
        Sample times [s].
    err : ndarray, shape (N,)
        Error samples, in the unit of ``tol``.
    tol : float
        Settling band half-width (> 0), in the unit of ``err``.

    Returns
    -------
    float or None
        Settling time [s]; ``t[0]`` if the error is inside the band throughout, ``None`` if the
        last sample is still outside the band (the run never settles).

    Raises
    ------
    ValueError
        If ``tol`` is not positive or the arrays do not match.
    """
    if not tol > 0:
        raise ValueError(f"settling tolerance must be > 0, got {tol!r}")
    t = np.asarray(t, dtype=np.float64)
    err = np.asarray(err, dtype=np.float64)
    if t.shape != err.shape or t.ndim != 1 or t.size == 0:
        raise ValueError(f"t and err must be equal non-empty 1-D arrays, got shapes "
                         f"{t.shape} and {err.shape}")
    outside = np.flatnonzero(np.abs(err) >= tol)
    if outside.size == 0:
        return float(t[0])
    last = int(outside[-1])
    return None if last == t.size - 1 else float(t[last + 1])


def contact_onsets(result: SimResult, start: float = 0.0) -> dict[str, NDArray[np.float64]]:
    """Times of the end-stop contact onsets per axis.

    An onset is a 0 -> 1 transition of the ``contact`` channel. The state before the first
    sample is taken as "no contact", so a run that starts in contact counts one onset at
    ``t[0]``. A contact already in progress at ``start`` is not counted again.

    Parameters
    ----------
    result : SimResult
        The run, with a ``contact`` channel (0/1 per axis).
    start : float, optional
        Only onsets at ``t >= start`` [s] are returned.

    Returns
    -------
    dict of str to ndarray
        ``{"azimuth": times, "elevation": times}`` [s], each sorted ascending.
    """
    contact = _channel(result, "contact") > 0.5
    prev = np.vstack([np.zeros((1, len(AXES)), dtype=bool), contact[:-1]])
    onset = contact & ~prev
    t = np.asarray(result.t, dtype=np.float64)
    keep = t >= start
    return _per_axis([t[onset[:, i] & keep] for i in range(len(AXES))])


def tracking_metrics(result: SimResult, settle_tol_deg: float = 0.05, start: float = 0.0, *,
                     allow_diverged: bool = False) -> dict[str, dict[str, Any]]:
    """Tracking, effort and end-stop metrics of one run, per axis, in degrees at the edge.

    Parameters
    ----------
    result : SimResult
        The run. Needs the channels ``ref``, ``q`` [rad], ``tau_motor`` [N m], ``current`` [A]
        and ``contact`` (0/1).
    settle_tol_deg : float, optional
        Half-width of the settling band [deg]; default 0.05 deg.
    start : float, optional
        Metrics use only the samples with ``t >= start`` [s] (default: the whole run), e.g. to
        skip the start-up transient or to score the part after a disturbance switch.
    allow_diverged : bool, optional
        Score a diverged (truncated) run instead of raising.

    Returns
    -------
    dict
        ``{metric: {"azimuth": value, "elevation": value}}`` with the metrics, in this order:

        * ``mte_deg`` -- mean tracking error, mean of ``|ref - q|`` [deg] (the paper's MTE);
        * ``max_err_deg`` -- largest ``|ref - q|`` [deg];
        * ``rms_err_deg`` -- RMS of ``ref - q`` [deg];
        * ``settling_s`` -- start-up settling time [s] (absolute run time, ``>= start``): the
          first sample time after which ``|ref - q| < settle_tol_deg`` for the rest of the run,
          or ``None`` if the error is still outside the band at the last sample
          (see :func:`settling_time`);
        * ``rms_torque_Nm`` -- RMS of the motor torque ``tau_motor`` [N m] (control effort);
        * ``peak_torque_Nm`` -- largest ``|tau_motor|`` [N m];
        * ``peak_current_A`` -- largest ``|current|`` [A];
        * ``end_stop_contacts`` -- number of contact onsets (0 -> 1 transitions of
          ``contact``, see :func:`contact_onsets`), an int;
        * ``first_contact_s`` -- time of the first onset [s], or ``None``.

        Values are built-in ``float``, ``int`` or ``None``, so the dict is JSON-serialisable
        as it stands (this is the layout of ``metrics.json``).

    Raises
    ------
    ValueError
        If a channel is missing, misshaped or not finite, no sample lies at or after
        ``start``, ``settle_tol_deg`` is not positive, or the run diverged and
        ``allow_diverged`` is false.
    """
    mask = _window(result, start, allow_diverged)
    t = np.asarray(result.t, dtype=np.float64)[mask]
    err = _error_deg(result)[mask]
    tau = _channel(result, "tau_motor")[mask]
    cur = _channel(result, "current")[mask]
    onsets = contact_onsets(result, start)
    abs_err = np.abs(err)
    out: dict[str, dict[str, Any]] = {
        "mte_deg": _per_axis([float(v) for v in abs_err.mean(axis=0)]),
        "max_err_deg": _per_axis([float(v) for v in abs_err.max(axis=0)]),
        "rms_err_deg": _per_axis([float(v) for v in np.sqrt(np.mean(err**2, axis=0))]),
        "settling_s": _per_axis([settling_time(t, err[:, i], settle_tol_deg)
                                 for i in range(len(AXES))]),
        "rms_torque_Nm": _per_axis([float(v) for v in np.sqrt(np.mean(tau**2, axis=0))]),
        "peak_torque_Nm": _per_axis([float(v) for v in np.abs(tau).max(axis=0)]),
        "peak_current_A": _per_axis([float(v) for v in np.abs(cur).max(axis=0)]),
        "end_stop_contacts": {a: int(onsets[a].size) for a in AXES},
        "first_contact_s": {a: (float(onsets[a][0]) if onsets[a].size else None) for a in AXES},
    }
    return out


@overload
def mte(result: SimResult, axis: None = None, *, start: float = 0.0,
        allow_diverged: bool = False) -> dict[str, float]: ...
@overload
def mte(result: SimResult, axis: str, *, start: float = 0.0,
        allow_diverged: bool = False) -> float: ...
def mte(result: SimResult, axis: str | None = None, *, start: float = 0.0,
        allow_diverged: bool = False) -> float | dict[str, float]:
    """Mean tracking error, the paper's MTE (Sec. IV, Tables III/IV).

    Parameters
    ----------
    result : SimResult
        The run, with ``ref`` and ``q`` channels [rad].
    axis : {"azimuth", "elevation"} or None, optional
        One axis, or both (default).
    start : float, optional
        Average over the samples with ``t >= start`` [s] only.
    allow_diverged : bool, optional
        Score a diverged (truncated) run instead of raising.

    Returns
    -------
    float or dict of str to float
        Mean of ``|ref - q|`` [deg]; a dict ``{"azimuth": ..., "elevation": ...}`` if ``axis``
        is None.

    Raises
    ------
    ValueError
        For an unknown axis, and as :func:`tracking_metrics`.
    """
    if axis is not None and axis not in AXES:
        raise ValueError(f"axis must be one of {AXES} or None, got {axis!r}")
    mask = _window(result, start, allow_diverged)
    values = _per_axis([float(v) for v in np.abs(_error_deg(result)[mask]).mean(axis=0)])
    return values if axis is None else values[axis]


def _improvement(base: float, new: float) -> float:
    """Scalar "% decrease" with argument checks."""
    base = float(base)
    new = float(new)
    if not (math.isfinite(base) and base > 0):
        raise ValueError(f"baseline must be a finite positive number, got {base!r}; the % "
                         "decrease is undefined for a non-positive baseline")
    if not math.isfinite(new):
        raise ValueError(f"new value must be finite, got {new!r}")
    return 100.0 * (base - new) / base


@overload
def improvement_percent(mte_baseline: float, mte_new: float) -> float: ...
@overload
def improvement_percent(mte_baseline: Mapping[str, float],
                        mte_new: Mapping[str, float]) -> dict[str, float]: ...
def improvement_percent(mte_baseline: float | Mapping[str, float],
                        mte_new: float | Mapping[str, float]) -> float | dict[str, float]:
    """The paper's "% decrease" of the MTE relative to a baseline controller.

    ``100 (base - new) / base``: positive when the new controller tracks better, negative
    when it tracks worse (Tables III and IV use the legacy ADRC as the baseline).

    Parameters
    ----------
    mte_baseline : float or mapping of str to float
        Baseline MTE [deg] (any unit, the same as ``mte_new``), > 0; or a per-axis mapping.
    mte_new : float or mapping of str to float
        MTE of the controller under test, matching ``mte_baseline`` in type and keys.

    Returns
    -------
    float or dict of str to float
        The decrease [%]; a dict with the same keys for mapping inputs.

    Raises
    ------
    ValueError
        If a baseline value is not finite and positive, a new value is not finite, or the
        mappings' keys differ.
    TypeError
        If one argument is a mapping and the other is not.

    Examples
    --------
    >>> round(improvement_percent(0.09, 0.02), 2)
    77.78
    """
    if isinstance(mte_baseline, Mapping):
        if not isinstance(mte_new, Mapping):
            raise TypeError(f"mte_baseline is a mapping, so mte_new must be one too, got "
                            f"{type(mte_new).__name__}")
        if set(mte_baseline) != set(mte_new):
            raise ValueError(f"keys differ: baseline {sorted(mte_baseline)}, "
                             f"new {sorted(mte_new)}")
        return {k: _improvement(mte_baseline[k], mte_new[k]) for k in mte_baseline}
    if isinstance(mte_new, Mapping):
        raise TypeError(f"mte_new is a mapping, so mte_baseline must be one too, got "
                        f"{type(mte_baseline).__name__}")
    return _improvement(mte_baseline, mte_new)


def _fmt(value: Any) -> str:
    """Format a number to 3 significant digits (``0.0200``, ``77.8``, ``100``); None as n/a."""
    if value is None:
        return "n/a"
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return str(int(value))
    text = f"{float(value):#.3g}"
    return text[:-1] if text.endswith(".") else text


def metrics_table(rows: Mapping[str, Mapping[str, Any]], metric: str = "mte_deg",
                  baseline: str = "adrc") -> str:
    """Markdown table of one metric per controller, with the % decrease vs a baseline.

    The layout follows the paper's Tables III/IV: one column per controller (in the order of
    ``rows``, the baseline included), one row per axis with the metric, then one row per axis
    with the % decrease relative to ``baseline`` (see :func:`improvement_percent`). Numbers
    have 3 significant digits; the baseline's own decrease is shown as an em dash, and an
    undefined decrease (missing value, or a non-positive baseline value) as ``n/a``.

    Parameters
    ----------
    rows : mapping of str to dict
        Controller name to its :func:`tracking_metrics` dict.
    metric : str, optional
        Key of the metric to tabulate; default ``"mte_deg"``.
    baseline : str, optional
        Name (a key of ``rows``) of the reference controller; default ``"adrc"``.

    Returns
    -------
    str
        The Markdown table, ending in a newline.

    Raises
    ------
    ValueError
        If ``baseline`` is not a key of ``rows``, or a controller lacks the metric or an axis.
    """
    if baseline not in rows:
        raise ValueError(f"baseline {baseline!r} is not among the controllers {list(rows)}")
    for name, metrics in rows.items():
        if metric not in metrics:
            raise ValueError(f"controller {name!r} has no metric {metric!r}; "
                             f"available: {sorted(metrics)}")
        missing = [a for a in AXES if a not in metrics[metric]]
        if missing:
            raise ValueError(f"controller {name!r}, metric {metric!r} lacks axes {missing}")
    names = list(rows)
    label = _LABELS.get(metric, metric)
    lines = ["| | " + " | ".join(f"**{n}**" for n in names) + " |",
             "|---|" + "---|" * len(names)]
    for axis in AXES:
        cells = [_fmt(rows[n][metric][axis]) for n in names]
        lines.append(f"| **{label}, {axis}** | " + " | ".join(cells) + " |")
    for axis in AXES:
        base = rows[baseline][metric][axis]
        cells = []
        for n in names:
            new = rows[n][metric][axis]
            if n == baseline:
                cells.append("\u2014")
            elif base is None or new is None or not float(base) > 0:
                cells.append("n/a")
            else:
                cells.append(_fmt(improvement_percent(float(base), float(new))) + "%")
        lines.append(f"| **% decrease vs {baseline}, {axis}** | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
