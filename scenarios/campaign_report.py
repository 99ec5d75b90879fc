"""A campaign's report: ``summary.json`` and the figures, from its results table.

Figures (PNG, in the output folder):

* ``mte_cdf.png``: the MTE distribution of each controller per axis, with the tolerance;
* ``mte_vs_<name>.png``: the MTE against each varied quantity;
* for a campaign with two numeric grids (e.g. ``gain_sweep``): ``heatmap_mte_<controller>.png``
  (median MTE per grid cell, one panel per axis and value of the other grids; cells whose
  runs failed, diverged or were not run are marked each in its own way, named in the
  legend) and, where the
  ADRC's gains are on the grid, ``heatmap_<margin>.png`` of the linear loop's phase margin,
  gain margin and delay margin (:func:`scenarios.campaign_results.grid_margins`), whose
  numbers also go to ``summary.json`` under ``margins``;
* for a campaign of variants with the ADRC (e.g. ``faults``), no figure but the ratios of
  each controller to the ADRC under each fault in ``summary.json`` under ``fault_ratios``
  (:func:`scenarios.fault_report.fault_ratios`).
"""

from __future__ import annotations

import hashlib
import itertools
import json
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .campaign import Campaign, Variable
from .campaign_results import RESULTS_FILE, CampaignResults, grid_margins, read_results, summarize
from .fault_report import fault_ratios

__all__ = ["write_report", "drawn_report", "report_digest", "variable_label", "MARGIN_MAPS"]

#: Margin heat maps: summary key, colour-bar label, factor from the summary's unit.
MARGIN_MAPS = (("phase_margin_deg", "phase margin [deg]", 1.0),
               ("gain_margin_db", "smaller gain margin [dB]", 1.0),
               ("delay_margin_s", "delay margin [ms]", 1e3))
_AXES = ("azimuth", "elevation")
#: The code that turns a results table into the report (its digest covers them).
_REPORT_SOURCES = (Path(__file__).resolve(),
                   Path(__file__).resolve().parent / "campaign_results.py",
                   Path(__file__).resolve().parent / "fault_report.py",
                   Path(__file__).resolve().parents[1] / "analysis" / "campaign_plots.py")


def _heat_axes(campaign: Campaign) -> tuple[Variable, Variable, list[Variable]] | None:
    numeric = [v for v in campaign.grids if v.numeric]
    if len(numeric) < 2:
        return None
    x, y = numeric[0], numeric[1]
    return x, y, [v for v in campaign.grids if v not in (x, y)]


#: Units of controller-table entries (gains of the bandwidth form, the TD).
_GAIN_UNITS = {"omega_o": "rad/s", "omega_c": "rad/s", "r": "rad/s^2", "h0": "s",
               "delta": "rad", "b0": "-"}     # b0: control-gain estimate, per unit
_MOTOR_UNITS = {"resistance": "Ohm", "inductance": "H", "k_t": "N m/A", "k_e": "V s/rad",
                "v_max": "V", "i_max": "A", "current_bandwidth": "rad/s"}
_SUFFIX_UNITS = {"_deg": "deg", "_s": "s", "_hz": "Hz", "_mm": "mm", "_deg_s2": "deg/s^2"}


def _unit(target: str) -> str:
    kind, *rest = target.split(".")
    last = rest[-1] if rest else kind
    if kind == "params":
        return ("kg" if rest[0] in ("m_a", "m_m") else "kg m^2" if rest[0].startswith("J_")
                else "mm")
    if kind == "controller":
        return _GAIN_UNITS.get(last, "")
    if kind == "motor":
        return _MOTOR_UNITS[last]
    if kind == "duration":
        return "s"
    if kind in ("reference", "base_motion") and len(rest) == 2:
        last = rest[0]
    return next((u for suffix, u in sorted(_SUFFIX_UNITS.items(), key=lambda x: -len(x[0]))
                 if last.endswith(suffix)), "")


def variable_label(v: Variable) -> str:
    """Axis label of a varied quantity with its unit: ``omega_o [rad/s]``, ``m_m [x
    nominal]``; names and plain numbers (seeds, Eq. 7 factors) without one."""
    if not v.numeric:
        return v.name
    unit = "x nominal" if v.how == "factor" else _unit(v.targets[0])
    if v.how == "offset" and unit:
        unit = f"+{unit}"
    return f"{v.name} [{unit}]" if unit else v.name


def _cells(campaign: Campaign, res: CampaignResults, rows: NDArray[np.intp], ctrl: str
           ) -> tuple[dict[str, NDArray[np.float64]], dict[str, NDArray[np.str_]]]:
    """Median MTE per (y, x) cell, per axis and combination of the other grids, and each
    cell's mark: ``failed`` (a run raised), ``diverged``, ``not run`` or ``""``."""
    axes = _heat_axes(campaign)
    assert axes is not None
    x, y, others = axes
    mte = res.metrics[ctrl]["mte_deg"][rows]
    status = np.array([res.metrics[ctrl]["status"][i] for i in rows], dtype=object)
    vals = {v.name: res.values[v.name][rows] for v in campaign.grids}
    panels, marks = {}, {}
    shape = (len(y.spec["values"]), len(x.spec["values"]))
    for combo in itertools.product(*(o.spec["values"] for o in others)):
        sel = np.ones(rows.size, dtype=bool)
        for o, value in zip(others, combo, strict=True):
            sel &= vals[o.name] == value
        for j, axis in enumerate(_AXES):
            z = np.full(shape, np.nan)
            mark = np.full(shape, "", dtype=object)
            for (iy, vy), (ix, vx) in itertools.product(enumerate(y.spec["values"]),
                                                        enumerate(x.spec["values"])):
                cell = sel & (vals[y.name] == vy) & (vals[x.name] == vx)
                outcomes = set(status[cell])
                if not cell.any():
                    mark[iy, ix] = "not run"
                elif "error" in outcomes:
                    mark[iy, ix] = "failed"
                elif "diverged" in outcomes:
                    mark[iy, ix] = "diverged"
                else:
                    z[iy, ix] = float(np.median(mte[cell, j]))
            label = ", ".join([*(f"{o.name} {c}" for o, c in zip(others, combo, strict=True)),
                               axis])
            panels[label], marks[label] = z, mark.astype(str)
    return panels, marks


def _margin_panels(campaign: Campaign, margins: dict[str, Any], key: str, factor: float
                   ) -> tuple[dict[str, NDArray[np.float64]], dict[str, NDArray[np.str_]]]:
    """The margin ``key`` per (y, x) cell, per axis and combination of the other grids (as
    :func:`_cells`), labelled with the points' timing mode."""
    axes = _heat_axes(campaign)
    assert axes is not None
    x, y, others = axes
    panels, marks = {}, {}
    shape = (len(y.spec["values"]), len(x.spec["values"]))
    for combo in itertools.product(*(o.spec["values"] for o in others)):
        mine = [p for p in margins["points"]
                if all(p[o.name] == c for o, c in zip(others, combo, strict=True))]
        modes = "/".join(sorted({p["mode"] for p in mine if "mode" in p}))
        for axis in _AXES:
            z = np.full(shape, np.nan)
            mark = np.full(shape, "not run", dtype=object)
            for p in mine:
                at = y.spec["values"].index(p[y.name]), x.spec["values"].index(p[x.name])
                if axis not in p:
                    mark[at] = "failed"
                elif not p[axis]["stable"]:
                    mark[at] = "unstable"
                elif p[axis][key] is None:
                    mark[at] = "undefined"
                else:
                    z[at], mark[at] = p[axis][key] * factor, ""
            label = ", ".join([*(f"{o.name} {c}" for o, c in zip(others, combo, strict=True)),
                               f"{axis} ({modes})"])
            panels[label], marks[label] = z, mark.astype(str)
    return panels, marks


def report_digest(campaign: Campaign, res: CampaignResults, ids: list[int]) -> str:
    """SHA-256 (first 16 hex digits) of what the report of the runs ``ids`` is drawn from: the
    campaign, the table's rows of those runs, the report's code and matplotlib's version."""
    rows = res.rows(ids)
    h = hashlib.sha256()
    for path in _REPORT_SOURCES:
        h.update(path.read_bytes())
    h.update(json.dumps([campaign.digest, metadata.version("matplotlib"), sorted(ids),
                         [res.status[i] for i in rows], [res.message[i] for i in rows]]
                        ).encode())
    h.update(res.run_id[rows].tobytes())
    for name in sorted(res.values):
        col = res.values[name][rows]
        h.update(name.encode())
        h.update(col.tobytes() if col.dtype.kind == "f" else json.dumps(col.tolist()).encode())
    for ctrl in res.controllers:
        for key, value in sorted(res.metrics[ctrl].items()):
            h.update(f"{ctrl}/{key}".encode())
            h.update(json.dumps([value[i] for i in rows]).encode() if isinstance(value, list)
                     else np.ascontiguousarray(value[rows]).tobytes())
    return h.hexdigest()[:16]


def drawn_report(campaign: Campaign, out: Path, ids: list[int]) -> dict[str, Any] | None:
    """The summary in ``out`` if its report was drawn from what the report of the runs
    ``ids`` would be drawn from now (:func:`report_digest`) and its figures are in place;
    else ``None``. Imports no matplotlib."""
    out = Path(out)
    return _drawn_report(out, report_digest(campaign, read_results(out / RESULTS_FILE), ids))


def _drawn_report(out: Path, digest: str) -> dict[str, Any] | None:
    """The summary in ``out`` if it was written from the same digest and its figures exist."""
    try:
        summary = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(summary, dict) or summary.get("report_digest") != digest:
        return None
    if not all((out / name).is_file() for name in summary.get("figures", [])):
        return None
    return summary


def write_report(campaign: Campaign, out: Path, ids: list[int]) -> dict[str, Any]:
    """Write ``summary.json`` and the figures of the runs ``ids`` from ``out/results.h5``;
    returns the summary.

    The figures are saved on two processes (:func:`scenarios.figures.save_all`). Drawing
    them takes seconds; a report already written from the same rows, code and
    matplotlib version (``summary.json``'s ``report_digest``, see :func:`report_digest`) with
    all its figures in place is returned as it is, not drawn again.
    """
    out = Path(out)
    res = read_results(out / RESULTS_FILE)
    digest = report_digest(campaign, res, ids)
    drawn = _drawn_report(out, digest)
    if drawn is not None:
        return drawn
    import matplotlib.pyplot as plt

    from analysis.campaign_plots import plot_heatmaps, plot_mte_against, plot_mte_cdf

    from .figures import save_all

    summary = summarize(campaign, res, ids)
    summary["report_digest"] = digest
    rows = res.rows(ids)
    mte = {c: res.metrics[c]["mte_deg"][rows] for c in campaign.controllers}
    figures = [(plot_mte_cdf(mte, campaign.tolerance_deg, len(ids), campaign.name), "mte_cdf")]
    for v in campaign.variables:
        figures.append((plot_mte_against(res.values[v.name][rows], variable_label(v), mte,
                                         campaign.name), f"mte_vs_{v.name}"))
    axes = _heat_axes(campaign)
    if axes is not None:
        x, y, _ = axes
        for ctrl in campaign.controllers:
            panels, marks = _cells(campaign, res, rows, ctrl)
            figures.append((plot_heatmaps(x.spec["values"], y.spec["values"], panels,
                                          variable_label(x), variable_label(y),
                                          "median MTE [deg]", f"{campaign.name}: {ctrl} MTE",
                                          log=True, marks=marks), f"heatmap_mte_{ctrl}"))
        margins = grid_margins(campaign)
        if margins is not None:
            summary["margins"] = margins
            for key, label, factor in MARGIN_MAPS:
                panels, marks = _margin_panels(campaign, margins, key, factor)
                figures.append((plot_heatmaps(
                    x.spec["values"], y.spec["values"], panels, variable_label(x),
                    variable_label(y), label, f"{campaign.name}: linear ADRC loop, {label}",
                    marks=marks), f"heatmap_{key}"))
    faults = fault_ratios(campaign, res, rows)
    if faults is not None:
        summary["fault_ratios"] = faults
    save_all([(fig, out / f"{stem}.png") for fig, stem in figures], dpi=100)
    for fig, _ in figures:
        plt.close(fig)
    summary["figures"] = [f"{stem}.png" for _, stem in figures]
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
