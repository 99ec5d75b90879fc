"""Cost of the stuck-encoder hold flag: the loop built with ``hold_encoder`` against the plain one.

Run ``python benchmarks/hold_encoder.py [--duration 10] [--repeat 3]``. In one process, side by
side, the ADRC on ``example1`` in both timing modes is run

1. **plain**: the loop every scenario without a stuck-encoder fault runs;
2. **hold**: the loop of a scenario with ``[faults] encoder_stuck`` (two more noise columns
   and two more states), its hold flags all zero, so it computes the same run.

Both loops are compiled (and cached) first; the best of ``--repeat`` compiled rollouts is
timed, and the ratio hold / plain printed with the largest difference of the two runs'
signals (zero: the flag, when clear, changes nothing).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from adaptive.loop import ClosedLoop
from scenarios import load_scenario
from scenarios.runner import make_controller, setup_scenario


def best_rollout(setup, hold: bool, repeat: int):  # type: ignore[no-untyped-def]
    """(best wall time [s], signals) of the compiled rollout of the whole run."""
    ctrl = make_controller("adrc", setup)
    loop = ClosedLoop(setup.plant, ctrl, setup.loop_config, hold_encoder=hold)
    ref, base, noise = setup.inputs(0, setup.n)
    if hold:
        noise = np.hstack([noise, np.zeros((setup.n, 2))])
    args = (loop.initial_state(ref[0]), ref, base, noise, setup.plant.p(),
            setup.nominal.to_vector(), setup.plant.k_dist(), ctrl.params())
    loop.run(*args)                                     # compile or load, warm up
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = loop.run(*args)
        best = min(best, time.perf_counter() - t0)
    assert out is not None
    return best, out.signals


def main() -> None:
    """Print the hold loop's rollout time against the plain loop's, per timing mode."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    for mode in ("continuous", "discrete"):
        sc = load_scenario("example1").with_duration(args.duration, "--duration")
        setup = setup_scenario(sc.with_changes(timing={"mode": mode}))
        t_plain, s_plain = best_rollout(setup, False, args.repeat)
        t_hold, s_hold = best_rollout(setup, True, args.repeat)
        diff = max(float(np.max(np.abs(s_plain[k] - s_hold[k]))) for k in s_plain)
        print(f"{mode:10s}: plain {t_plain:.3f} s, hold {t_hold:.3f} s, hold / plain "
              f"{t_hold / t_plain:.3f}; largest signal difference {diff:.3g}")


if __name__ == "__main__":
    main()
