"""``gimbal train`` and the learning-assisted parts of ``gimbal run`` (file outputs, tables).

``gimbal train --scenario training --out DIR`` collects the training set
(:func:`scenarios.training.collect_training_set`), fits the compensator by
Levenberg-Marquardt with a progress line (iteration, training and validation loss, damping),
and writes into ``DIR``: ``weights.safetensors`` (also kept in the cache and named by
``nn/latest.json``, see :mod:`scenarios.training`), ``training_set.npz``, ``loss_curve.png``
and ``training.json`` (data, envelope, estimator errors, losses, timing).
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from analysis.metrics import improvement_percent

from .scenario import load_scenario

__all__ = ["run_train_job", "learning_summary", "plot_loss_curve"]


class _LmProgress:
    """One redrawn line per LM iteration on ``stream`` (a log line per 10 if not a tty)."""

    def __init__(self, stream: TextIO, max_iter: int) -> None:
        self.stream, self.max_iter = stream, max_iter
        self.tty = stream.isatty()
        self.t0 = time.perf_counter()

    def __call__(self, it: int, train_loss: float, val_loss: float, mu: float) -> None:
        line = (f"  LM {it:4d}/{self.max_iter} | train {train_loss:.4e} | val {val_loss:.4e} "
                f"| mu {mu:.1e} | {time.perf_counter() - self.t0:6.1f} s")
        if self.tty:
            self.stream.write("\r" + line)
        elif it % 10 == 0:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        """End the redrawn line."""
        if self.tty:
            self.stream.write("\n")


def plot_loss_curve(train_loss: np.ndarray, val_loss: np.ndarray, best: int, path: Path) -> Path:
    """Training and validation MSE (normalised units) per LM iteration, best marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.semilogy(train_loss, label="training")
    if len(val_loss):
        ax.semilogy(val_loss, label="validation")
    ax.axvline(best, color="k", linestyle=":", label=f"best (iteration {best})")
    ax.set_xlabel("LM iteration")
    ax.set_ylabel("MSE (normalised outputs)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run_train_job(scenario_name: str, out: Path, seed: int, max_iter: int, stride: int,
                  duration: float | None = None, mode: str | None = None,
                  reuse: bool = True, stream: TextIO | None = None) -> dict[str, Any]:
    """The ``gimbal train`` job; returns what it writes to ``training.json``.

    Progress goes to ``stream`` (default ``sys.stderr``)."""
    from adaptive.nn import LmConfig, TrainingConfig  # torch: only when training

    from .training import collect_training_set, train

    scenario = load_scenario(scenario_name)
    if mode:
        scenario = scenario.with_changes(timing={"mode": mode})
    if duration is not None:
        scenario = scenario.with_duration(duration, "--duration")
    out.mkdir(parents=True, exist_ok=True)
    print(f"gimbal train {scenario.name} ({scenario.timing['mode']}, {scenario.duration:g} s) "
          f"-> {out}")
    t0 = time.perf_counter()
    data, _ = collect_training_set(scenario)
    t_data = time.perf_counter() - t0
    print(f"  training set: {data.X.shape[0]} samples ({t_data:.1f} s), content "
          f"{data.content_hash[:12]}")

    config = TrainingConfig(stride=stride, lm=LmConfig(max_iter=max_iter))
    progress = _LmProgress(stream or sys.stderr, max_iter)
    net = train(data, config, seed, callback=progress, reuse=reuse)
    progress.close()
    meta = net.metadata
    print(f"  {'reused cached net' if net.reused else 'trained'}: {net.weights}")
    print(f"  train loss {meta['train_loss']:.4e}, val loss {meta['val_loss']:.4e} "
          f"(iteration {meta['best_iteration']}, {meta['stop_reason']}, "
          f"{meta['training_time_s']:.1f} s)")
    shutil.copy2(net.weights, out / "weights.safetensors")
    data.save(out / "training_set.npz")
    curve_file = net.weights.parent / "loss_curve.json"
    if curve_file.is_file():
        shutil.copy2(curve_file, out / "loss_curve.json")
        curve = json.loads(curve_file.read_text())
        plot_loss_curve(np.array(curve["train_loss"]), np.array(curve["val_loss"]),
                        meta["best_iteration"], out / "loss_curve.png")
    summary = {"scenario": scenario.name, "weights": str(out / "weights.safetensors"),
               "cached_weights": str(net.weights), "reused": net.reused,
               "data_collection_s": t_data, "training_set": data.meta,
               "training_set_sha256": data.content_hash, "n_samples": int(data.X.shape[0]),
               **{k: v for k, v in meta.items() if k not in ("scenario",)}}
    (out / "training.json").write_text(json.dumps(summary, indent=2, default=str))
    print(f"  wrote {out}/weights.safetensors, training_set.npz, loss_curve.png, training.json")
    return summary


def learning_summary(metrics: Mapping[str, Mapping[str, Any]], baseline: str = "adrc"
                     ) -> dict[str, Any]:
    """``decrease_pct`` (per controller and axis, % MTE decrease against ``baseline``),
    ``ceiling_pct`` ((MTE_baseline - floor) / MTE_baseline per axis, the most any
    compensator can take off) and ``ceiling_reached`` (decrease / ceiling) for metrics.json.

    On an axis where the baseline's MTE is 0 (a run of a step or two: the error starts at 0)
    no percentage exists: those entries are None, and ``undefined_axes`` lists the axes."""
    if baseline not in metrics:
        return {}
    base = metrics[baseline]["mte_deg"]
    floor = metrics[baseline]["floor_mte_deg"]
    axes = list(base)
    undefined = [ax for ax in axes if not base[ax] > 0.0]

    def percent(ax: str, mte: float) -> float | None:
        return None if ax in undefined else improvement_percent(base[ax], mte)

    ceiling = {ax: percent(ax, floor[ax]) for ax in axes}
    decrease = {name: {ax: percent(ax, m["mte_deg"][ax]) for ax in axes}
                for name, m in metrics.items()}
    reached = {name: {ax: None if v is None or c is None else v / c if c > 0 else float("nan")
                      for ax, v, c in ((ax, d[ax], ceiling[ax]) for ax in axes)}
               for name, d in decrease.items()}
    out = {"baseline": baseline, "decrease_pct": decrease, "ceiling_pct": ceiling,
           "ceiling_reached": reached}
    if undefined:
        out["undefined_axes"] = undefined
    return out
