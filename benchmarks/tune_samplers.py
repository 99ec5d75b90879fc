"""Which sampler `gimbal tune` should use: each on the same tuning problem, side by side.

Runs every sampler of :data:`scenarios.tune.SAMPLERS` (or ``--samplers``) for ``--trials``
trials with ``--seeds`` seeds on a shortened Example 1 (``--duration`` s, ``--draws``
uncertainty draws plus Example 2's plant), and prints per sampler and seed the best feasible
MTE objective after a quarter, half and all of the trials, the share of feasible trials and
the wall time. Timings are those of this machine under its current load (printed).

    python benchmarks/tune_samplers.py --trials 96 --seeds 2 --duration 4
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
import time
from pathlib import Path

from scenarios import load_scenario
from scenarios.tune import SAMPLERS, TuneSettings, completed_trials, run_tuning


def best_after(trials: list, n: int) -> float:
    """Lowest MTE objective of the feasible trials among the first ``n`` [deg]."""
    vals = [t.user_attrs["result"]["mte_deg"] for t in trials[:n]
            if t.user_attrs["result"]["feasible"]]
    return min(vals, default=math.nan)


def main() -> None:
    """Run the comparison and print its table (and ``--json`` the numbers)."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--samplers", default=",".join(SAMPLERS))
    ap.add_argument("--trials", type=int, default=96)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--duration", type=float, default=4.0)
    ap.add_argument("--draws", type=int, default=1)
    ap.add_argument("--json", help="write the numbers to this file")
    args = ap.parse_args()
    sc = load_scenario("example1").with_duration(args.duration, "--duration")
    print(f"load average at start: {os.getloadavg()}")
    rows = []
    for name in args.samplers.split(","):
        for seed in range(args.seeds):
            settings = TuneSettings(sc, trials=args.trials, seed=seed, sampler=name,
                                    draws=args.draws)
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                study = run_tuning(settings, Path(tmp))
                wall = time.perf_counter() - t0
                trials = completed_trials(study)
            n = len(trials)
            row = {"sampler": name, "seed": seed, "wall_s": wall,
                   "best_quarter": best_after(trials, n // 4),
                   "best_half": best_after(trials, n // 2), "best_all": best_after(trials, n),
                   "feasible_share": sum(t.user_attrs["result"]["feasible"]
                                         for t in trials) / n}
            rows.append(row)
            print(f"{name:7s} seed {seed}: best feasible MTE after {n // 4}/{n // 2}/{n} trials "
                  f"{row['best_quarter']:.4f} / {row['best_half']:.4f} / {row['best_all']:.4f} "
                  f"deg, feasible {100 * row['feasible_share']:.0f} %, {wall:.0f} s", flush=True)
    print(f"load average at end: {os.getloadavg()}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
