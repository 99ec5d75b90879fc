"""A campaign's report: ``summary.json`` and the figures, from its results table.

Figures (PNG, in the output folder):

* ``mte_cdf.png``: the MTE distribution of each controller per axis, with the tolerance;
* ``mte_vs_<name>.png``: the MTE against each varied quantity;
* for a campaign with two numeric grids (e.g. ``gain_sweep``): ``heatmap_mte_<controller>.png``
  (median MTE per grid cell, one panel per axis and value of the other grids) and, where the
  ADRC's gains are on the grid, ``heatmap_<margin>.png`` of the linear loop's phase margin,
  gain margin and delay margin (:func:`scenarios.campaign_results.grid_margins`), whose
  numbers also go to ``summary.json`` under ``margins``.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .campaign import Campaign, Variable
from .campaign_results import RESULTS_FILE, CampaignResults, grid_margins, read_results, summarize

__all__ = ["write_report", "MARGIN_MAPS"]

#: Margin heat maps: summary key, colour-bar label, factor from the summary's unit.
MARGIN_MAPS = (("phase_margin_deg", "phase margin [deg]", 1.0),
               ("gain_margin_db", "smaller gain margin [dB]", 1.0),
               ("delay_margin_s", "delay margin [ms]", 1e3))
_AXES = ("azimuth", "elevation")


def _heat_axes(campaign: Campaign) -> tuple[Variable, Variable, list[Variable]] | None:
    numeric = [v for v in campaign.grids if v.numeric]
    if len(numeric) < 2:
        return None
    x, y = numeric[0], numeric[1]
    return x, y, [v for v in campaign.grids if v not in (x, y)]


def _cells(campaign: Campaign, res: CampaignResults, rows: NDArray[np.intp], ctrl: str
           ) -> dict[str, NDArray[np.float64]]:
    """Median MTE per (y, x) cell, per axis and combination of the other grids."""
    axes = _heat_axes(campaign)
    assert axes is not None
    x, y, others = axes
    mte = res.metrics[ctrl]["mte_deg"][rows]
    vals = {v.name: res.values[v.name][rows] for v in campaign.grids}
    panels = {}
    for combo in itertools.product(*(o.spec["values"] for o in others)):
        sel = np.ones(rows.size, dtype=bool)
        for o, value in zip(others, combo, strict=True):
            sel &= vals[o.name] == value
        for j, axis in enumerate(_AXES):
            z = np.full((len(y.spec["values"]), len(x.spec["values"])), np.nan)
            for (iy, vy), (ix, vx) in itertools.product(enumerate(y.spec["values"]),
                                                        enumerate(x.spec["values"])):
                cell = sel & (vals[y.name] == vy) & (vals[x.name] == vx)
                m = mte[cell, j]
                if m.size and np.isfinite(m).all():
                    z[iy, ix] = float(np.median(m))
            label = ", ".join([*(f"{o.name} {c}" for o, c in zip(others, combo, strict=True)),
                               axis])
            panels[label] = z
    return panels


def _margin_panels(campaign: Campaign, margins: dict[str, Any], key: str, factor: float
                   ) -> dict[str, NDArray[np.float64]]:
    axes = _heat_axes(campaign)
    assert axes is not None
    x, y, _ = axes
    panels = {}
    for axis in _AXES:
        z = np.full((len(y.spec["values"]), len(x.spec["values"])), np.nan)
        for p in margins["points"]:
            if axis not in p or not p[axis]["stable"] or p[axis][key] is None:
                continue
            z[y.spec["values"].index(p[y.name]), x.spec["values"].index(p[x.name])] = (
                p[axis][key] * factor)
        panels[f"{axis} ({margins['mode']})"] = z
    return panels


def write_report(campaign: Campaign, out: Path, ids: list[int]) -> dict[str, Any]:
    """Write ``summary.json`` and the figures of the runs ``ids`` from ``out/results.h5``;
    returns the summary."""
    import matplotlib.pyplot as plt

    from analysis.campaign_plots import plot_heatmaps, plot_mte_against, plot_mte_cdf

    out = Path(out)
    res = read_results(out / RESULTS_FILE)
    summary = summarize(campaign, res, ids)
    rows = res.rows(ids)
    mte = {c: res.metrics[c]["mte_deg"][rows] for c in campaign.controllers}
    figures = [(plot_mte_cdf(mte, campaign.tolerance_deg, len(ids), campaign.name), "mte_cdf")]
    for v in campaign.variables:
        figures.append((plot_mte_against(res.values[v.name][rows], v.name, mte, campaign.name),
                        f"mte_vs_{v.name}"))
    axes = _heat_axes(campaign)
    if axes is not None:
        x, y, _ = axes
        for ctrl in campaign.controllers:
            figures.append((plot_heatmaps(x.spec["values"], y.spec["values"],
                                          _cells(campaign, res, rows, ctrl), x.name, y.name,
                                          "median MTE [deg]", f"{campaign.name}: {ctrl} MTE "
                                          "(x: diverged, failed or not run)", log=True),
                            f"heatmap_mte_{ctrl}"))
        margins = grid_margins(campaign)
        if margins is not None:
            summary["margins"] = margins
            for key, label, factor in MARGIN_MAPS:
                figures.append((plot_heatmaps(
                    x.spec["values"], y.spec["values"],
                    _margin_panels(campaign, margins, key, factor), x.name, y.name, label,
                    f"{campaign.name}: linear ADRC loop, {label} (x: unstable)"),
                    f"heatmap_{key}"))
    summary["figures"] = []
    for fig, stem in figures:
        fig.savefig(out / f"{stem}.png", dpi=100)
        plt.close(fig)
        summary["figures"].append(f"{stem}.png")
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
