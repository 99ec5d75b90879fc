"""Figures of a campaign: MTE distributions, MTE against each varied quantity, grid heat maps.

The functions take plain arrays (a results table's columns, see
:mod:`scenarios.campaign_results`) and return a ``Figure``; they never show it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure
from numpy.typing import NDArray

__all__ = ["plot_mte_cdf", "plot_mte_against", "plot_heatmaps", "MARK_STYLES"]

_AXES = ("azimuth", "elevation")


def plot_mte_cdf(mte: Mapping[str, NDArray[np.float64]], tolerance_deg: Sequence[float],
                 runs: int, title: str = "") -> Figure:
    """Empirical CDF of the MTE per controller, one panel per axis.

    Parameters
    ----------
    mte : mapping of str to ndarray, shape (N, 2)
        MTE [deg] per run of each controller (``nan`` for runs that did not complete: they
        count in the denominator, so the curve tops out at the share completed).
    tolerance_deg : (float, float)
        Tolerance per axis [deg], drawn as a vertical line.
    runs : int
        Number of runs requested (the CDF's denominator).
    title : str
        Figure title (campaign name).
    """
    fig, axs = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for j, ax in enumerate(axs):
        for name, values in mte.items():
            v = np.sort(values[:, j][np.isfinite(values[:, j])])
            share = np.arange(1, v.size + 1) / max(runs, 1)
            ax.step(v, share, where="post", label=f"{name} ({v.size}/{runs} completed)")
        ax.axvline(tolerance_deg[j], color="k", ls="--", lw=1,
                   label=f"tolerance {tolerance_deg[j]:g} deg")
        ax.set_xlabel(f"{_AXES[j]} MTE [deg]")
        ax.set_ylabel("share of runs")
        ax.set_ylim(0, 1.02)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
    fig.suptitle(f"{title}: MTE distribution".strip(": "))
    return fig


def plot_mte_against(values: NDArray[np.generic], name: str,
                     mte: Mapping[str, NDArray[np.float64]], title: str = "") -> Figure:
    """MTE per run against one varied quantity, per controller, one panel per axis.

    ``values`` are numbers or category names (e.g. scenarios: drawn at their index); ``name``
    is the axis label, with its unit. Runs that did not complete (``nan``) are marked at the
    bottom with ``x``.
    """
    fig, axs = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    numeric = values.dtype.kind in "fiu"
    if numeric:
        x = values.astype(float)
        labels: list[str] = []
    else:
        labels = sorted({str(v) for v in values})
        x = np.array([labels.index(str(v)) for v in values], dtype=float)
    for j, ax in enumerate(axs):
        for ctrl, m in mte.items():
            ok = np.isfinite(m[:, j])
            pts = ax.plot(x[ok], m[ok, j], ".", alpha=0.6, label=ctrl)[0]
            if (~ok).any():
                low = np.nanmin(m[:, j]) if ok.any() else 0.0
                ax.plot(x[~ok], np.full((~ok).sum(), low), "x", color=pts.get_color(),
                        label=f"{ctrl}: not completed")
        ax.set_xlabel(name)
        ax.set_ylabel(f"{_AXES[j]} MTE [deg]")
        if labels:
            ax.set_xticks(range(len(labels)), labels)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"{title}: MTE against {name}".strip(": "))
    return fig


#: How a marked heat-map cell is drawn: face colour, hatch, text.
MARK_STYLES: dict[str, tuple[str, str, str]] = {
    "not run": ("white", "", "-"),
    "failed": ("0.25", "xx", "E"),
    "diverged": ("tab:red", "//", "D"),
    "unstable": ("tab:red", "//", "U"),
    "undefined": ("0.7", "..", "?"),
}


def plot_heatmaps(x: Sequence[float], y: Sequence[float], panels: Mapping[str, NDArray[np.float64]],
                  x_label: str, y_label: str, value_label: str, title: str = "",
                  log: bool = False, marks: Mapping[str, NDArray[np.str_]] | None = None
                  ) -> Figure:
    """Heat maps of one quantity over a 2-D grid, one panel per entry of ``panels``.

    Parameters
    ----------
    x, y : sequence of float
        Grid values of the columns and rows.
    panels : mapping of str to ndarray, shape (len(y), len(x))
        The quantity per cell (``nan`` where there is none).
    x_label, y_label, value_label : str
        Axis and colour-bar labels (with units).
    log : bool
        Logarithmic colour scale (MTE over decades).
    marks : mapping of str to ndarray of str, optional
        Per panel and cell why it has no value: a key of :data:`MARK_STYLES` (``not run``,
        ``failed``, ``diverged``, ``unstable``, ``undefined``) or ``""``. Each kind is drawn
        in its own colour, hatch and letter, named in the legend; a ``nan`` cell without a
        mark is left blank.
    """
    from matplotlib.colors import LogNorm, Normalize
    from matplotlib.patches import Patch, Rectangle

    n = len(panels)
    cols = min(n, 2)
    rows = -(-n // cols)
    fig, axs = plt.subplots(rows, cols, figsize=(5.2 * cols, 4.2 * rows), squeeze=False,
                            constrained_layout=True)
    finite = np.concatenate([v[np.isfinite(v)].ravel() for v in panels.values()] + [[]])
    positive = finite[finite > 0]
    if log and positive.size:
        norm: Normalize = LogNorm(positive.min(), positive.max())
    else:
        norm = Normalize(*(finite.min(), finite.max()) if finite.size else (0.0, 1.0))
    used: set[str] = set()
    for ax, (label, z) in zip(axs.ravel(), panels.items(), strict=False):
        im = ax.imshow(np.ma.masked_invalid(z), origin="lower", norm=norm, aspect="auto",
                       cmap="viridis")
        mark = (marks or {}).get(label, np.full(z.shape, ""))
        for (i, k), v in np.ndenumerate(z):
            kind = str(mark[i, k])
            if kind:
                face, hatch, text = MARK_STYLES[kind]
                used.add(kind)
                ax.add_patch(Rectangle((k - 0.5, i - 0.5), 1, 1, facecolor=face, hatch=hatch,
                                       edgecolor="0.5", lw=0.5, label=f"_cell {kind}"))
                ax.text(k, i, text, ha="center", va="center", fontsize=8,
                        color="w" if face in ("0.25", "tab:red") else "k")
            elif np.isfinite(v):
                ax.text(k, i, f"{v:.3g}", ha="center", va="center", fontsize=7, color="w")
        ax.set_xticks(range(len(x)), [f"{v:g}" for v in x])
        ax.set_yticks(range(len(y)), [f"{v:g}" for v in y])
        ax.set_xlabel(x_label)
        ax.set_ylabel(y_label)
        ax.set_title(label, fontsize=10)
        fig.colorbar(im, ax=ax, label=value_label)
    for ax in axs.ravel()[n:]:
        ax.set_visible(False)
    if used:
        fig.legend(handles=[Patch(facecolor=MARK_STYLES[k][0], hatch=MARK_STYLES[k][1],
                                  edgecolor="0.5", label=f"{MARK_STYLES[k][2]}: {k}")
                            for k in MARK_STYLES if k in used],
                   loc="outside lower center", ncols=len(used), fontsize=8)
    fig.suptitle(title)
    return fig
