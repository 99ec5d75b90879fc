"""Adaptation figures and the paper's tables: events on error plots, the online trainer's
residual and detector statistic, Tables III and IV beside the paper's numbers.

Figures are the analogues of the paper's Figs. 12 and 13 (tracking error of each controller
in Example 2) with the plant switch and every accepted online update marked, and the NN's
compensation residual with the CUSUM statistic (:mod:`adaptive.nn.detector`) below it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from .metrics import improvement_percent

__all__ = ["mark_events", "plot_online", "paper_table", "PAPER_TABLE_III", "PAPER_TABLE_IV",
           "PAPER_ROWS"]

#: The paper's Table III (Example 1), azimuth only as printed: MTE [deg] and % decrease
#: against ADRC (None: not printed).
PAPER_TABLE_III: dict[str, tuple[float | None, float | None]] = {
    "adrc": (0.09, None), "ctm_adrc": (0.05, 37.0), "nn_adrc": (0.02, 76.0)}
#: The paper's Table IV (Example 2), azimuth as printed: the old net's NN-ADRC is given only as
#: a decrease (35.3 %), the retrained one after the switch as 0.023 deg (85.4 %).
PAPER_TABLE_IV: dict[str, tuple[float | None, float | None]] = {
    "adrc": (0.16, None), "ctm_adrc": (0.095, 40.8), "nn_adrc_old": (None, 35.3),
    "nn_adrc_offline": (0.023, 85.4)}
#: Which paper row each of our controllers stands beside.
PAPER_ROWS = {"nn_adrc_online": "nn_adrc_offline"}


def mark_events(fig: Figure, switch_s: float | None,
                updates: Mapping[str, Sequence[float]]) -> Figure:
    """Draw the plant switch (dashed) and when each controller's new weights act (accepted
    updates and rollbacks: black ticks at the
    top of every subplot, one line style per controller) into ``fig``."""
    styles = ["-", "--", ":", "-."]
    for ax in fig.axes:
        if switch_s is not None:
            ax.axvline(switch_s, color="k", linestyle="--", linewidth=1.0,
                       label="plant switch" if ax is fig.axes[0] else None)
        for i, (name, times) in enumerate(updates.items()):
            for j, t in enumerate(times):
                ax.axvline(t, ymin=0.92, ymax=1.0, color="k", linestyle=styles[i % 4],
                           linewidth=1.5,
                           label=(f"{name}: new weights act" if j == 0 and ax is fig.axes[0]
                                  else None))
    if fig.axes:
        fig.axes[0].legend(fontsize=6, loc="upper right", ncol=2, framealpha=0.6)
    return fig


def plot_online(trace: Mapping[str, Any], switch_s: float | None = None,
                title: str = "") -> Figure:
    """The NN residual the detector sees per axis [rad/s^2] and the CUSUM statistic with
    its alarm level, alarms and weight activations (times in s)."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    t = np.asarray(trace["t_s"])
    e = np.asarray(trace["residual"]).reshape(-1, 2)
    for j, (ax, name) in enumerate(zip(axes[:2], ("azimuth", "elevation"), strict=True)):
        ax.plot(t, e[:, j], linewidth=0.6)
        ax.set_ylabel(f"{name} residual\n[rad/s^2]")
        ax.grid(True, alpha=0.3)
    ax = axes[2]
    ts, stat = np.asarray(trace["stat_t_s"], dtype=float), np.asarray(trace["stat"], dtype=float)
    if ts.size > 2:                    # no line across the calibrations after new weights
        gap = np.flatnonzero(np.diff(ts) > 1.5 * np.median(np.diff(ts))) + 1
        ts, stat = np.insert(ts, gap, np.nan), np.insert(stat, gap, np.nan)
    ax.semilogy(ts, np.maximum(stat, 1e-3), linewidth=0.8, label="CUSUM statistic")
    ax.axhline(trace["threshold"], color="r", linestyle=":", label="alarm level")
    for k, ta in enumerate(trace["alarms_t_s"]):
        ax.axvline(ta, color="r", alpha=0.4, linewidth=0.8, label="alarm" if k == 0 else None)
    ax.set_ylabel("statistic")
    ax.set_xlabel("t [s]")
    ax.grid(True, alpha=0.3)
    for a in axes:
        for k, ta in enumerate(trace["activations_t_s"]):
            a.axvline(ta, color="g", alpha=0.5, linewidth=0.8,
                      label="new weights act" if (k == 0 and a is ax) else None)
        if switch_s is not None:
            a.axvline(switch_s, color="k", linestyle="--", linewidth=1.0,
                      label="plant switch" if a is ax else None)
    ax.legend(fontsize=7, loc="upper right")
    fig.suptitle(title or "online trainer: NN residual and change detector")
    fig.tight_layout()
    return fig


def paper_table(title: str, metrics: Mapping[str, Mapping[str, Any]],
                paper: Mapping[str, tuple[float | None, float | None]], key: str = "mte_deg",
                extra: Mapping[str, str] | None = None) -> str:
    """A Markdown table: our MTE and % decrease against ADRC per controller and axis, beside
    the paper's azimuth MTE and decrease (``PAPER_ROWS`` maps a controller to the paper row it
    stands beside); ``extra`` adds a note per controller (adapted MTE, recovery time)."""
    lines = [f"### {title}", "",
             "| controller | MTE az [deg] | MTE el [deg] | decrease az | decrease el | "
             "paper MTE az | paper decrease az | note |",
             "|---|---|---|---|---|---|---|---|"]
    base = metrics.get("adrc", {}).get(key)
    for name, m in metrics.items():
        ours = m[key]
        dec = improvement_percent(base, ours) if base else None
        p_mte, p_dec = paper.get(PAPER_ROWS.get(name, name), (None, None))
        cells = [name, f"{ours['azimuth']:.4f}", f"{ours['elevation']:.4f}",
                 "-" if dec is None or name == "adrc" else f"{dec['azimuth']:.1f} %",
                 "-" if dec is None or name == "adrc" else f"{dec['elevation']:.1f} %",
                 "-" if p_mte is None else f"{p_mte:g}",
                 "-" if p_dec is None else f"{p_dec:g} %", (extra or {}).get(name, "")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
