"""Online trainer: compute time of one update against the span of data it learns from.

Run ``python benchmarks/online_update.py [--repeats 5] [--threads 1]``. Feeds an
:class:`adaptive.nn.OnlineTrainer` with the settings of ``scenarios/example2.toml``'s
``[online]`` (and, side by side, the same with ``trainable = "all"``) synthetic chunks shaped
like Example 2 at 1 kHz (two 5 deg sines, a friction-and-coupling target twice what the start
net learnt, estimator-like noise), with the estimator's RTS smoother of the NN-ADRC
configuration, and prints per update the window span, the compute time and their ratio (the
issue asks for at least 10x). The smoother alone is timed against the estimator's Python loop.
Nothing here is asserted: the numbers depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
import warnings

import numpy as np
import torch

from adaptive.nn import LmConfig, OnlineConfig, OnlineTrainer, TrainingConfig, fit_compensator
from adaptive.nn.online import rts_smoother

DT = 1e-3
CHUNK = 500


def _inputs(k: np.ndarray) -> np.ndarray:
    t = k * DT
    w = 2 * np.pi * np.array([1.0, 1.37])
    a = np.deg2rad(5.0)
    s, c = np.sin(w * t[:, None]), np.cos(w * t[:, None])
    return np.hstack([a * s, a * w * c, -a * w**2 * s])


def _truth(X: np.ndarray, gain: float) -> np.ndarray:
    return gain * np.column_stack([3.0 * np.tanh(20 * X[:, 2]) + 40 * X[:, 1],
                                   -2.0 * np.tanh(20 * X[:, 3]) + 30 * X[:, 0] * X[:, 1] + 1.0])


def main() -> None:
    """Time the updates of 10 s of synthetic chunks."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    warnings.simplefilter("ignore")
    from scenarios import load_scenario
    from scenarios.runner import make_controller, setup_scenario

    scenario = load_scenario("example2")
    est = make_controller("nn_adrc", setup_scenario(dataclasses.replace(
        scenario, duration=0.1)), untrained=True).estimator
    smoother = rts_smoother(est.F, est.K, est.C_rts)
    y = _inputs(np.arange(5500))[:, 0:2]
    t0 = time.perf_counter()
    est.smooth(y)
    t1 = time.perf_counter()
    smoother(y)
    t2 = time.perf_counter()
    print(f"RTS smoother over 5.5 s: Python loop {1e3 * (t1 - t0):.1f} ms, lfilter "
          f"{1e3 * (t2 - t1):.1f} ms ({(t1 - t0) / (t2 - t1):.0f}x)")
    X = _inputs(np.arange(0, 20_000, 20))
    start, _ = fit_compensator(X, _truth(X, 1.0), TrainingConfig(
        stride=1, val_fraction=0.15, lm=LmConfig(max_iter=25)), seed=0)
    base = OnlineConfig.from_dict(scenario.online, "example2.toml: online")
    for trainable in ("output_layer", "all"):
        cfg = dataclasses.replace(base, trainable=trainable, timeout_s=60.0, probation_s=0.0)
        for rep in range(args.repeats):
            trainer = OnlineTrainer(cfg, DT, start, smoother=smoother)
            rng = np.random.default_rng(rep)
            for k0 in range(0, 10_000, CHUNK):
                k = np.arange(k0, k0 + CHUNK)
                Xc = _inputs(k)
                du = trainer.model_.predict(Xc) if trainer.model_ is not None else 0 * Xc[:, :2]
                sig = {"r_hat": Xc[:, 0:2], "rd_hat": Xc[:, 2:4], "rdd_hat": Xc[:, 4:6],
                       "y": Xc[:, 0:2], "ref": Xc[:, 0:2], "du_nn": du,
                       "u_applied": _truth(Xc, 2.0) + Xc[:, 4:6] - du
                       + rng.normal(0.0, 0.3, (CHUNK, 2))}
                trainer(k0, sig)
                nxt = trainer.next_activation(k0 + CHUNK - 1)
                if nxt is not None:
                    trainer.activate(nxt)
            recs = [r for r in trainer.records if r.n_train > 0]
            spans = np.array([r.t_data_end_s - r.window_start_s for r in recs])
            comp = np.array([r.compute_s for r in recs])
            print(f"{trainable:12s} repeat {rep}: {len(recs)} updates, span {spans.min():.1f}-"
                  f"{spans.max():.1f} s, compute median {1e3 * np.median(comp):.0f} ms (max "
                  f"{1e3 * comp.max():.0f}), span/compute min {np.min(spans / comp):.0f}x, "
                  f"median {np.median(spans / comp):.0f}x")


if __name__ == "__main__":
    main()
