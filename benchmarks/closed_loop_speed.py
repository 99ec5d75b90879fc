"""Closed-loop speed: compiled chunked rollout vs the plain Python step loop, same run.

Run ``python benchmarks/closed_loop_speed.py``. Simulates ``--seconds`` of Example 1 (ADRC +
CTM, continuous timing) both ways on the same inputs, checks that they agree, and prints each
one's real-time factor (simulated time / wall time) and their ratio. The Python loop is timed
on a shorter horizon and scaled (it is linear in the number of steps).
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from adaptive.loop import ClosedLoop
from scenarios.runner import make_controller, setup_scenario
from scenarios.scenario import load_scenario


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="simulated time [s]")
    parser.add_argument("--python-seconds", type=float, default=1.0,
                        help="simulated time for the Python loop [s]")
    parser.add_argument("--mode", default="continuous", choices=["continuous", "discrete"])
    args = parser.parse_args()
    scenario = load_scenario("example1").with_changes(timing={"mode": args.mode})
    scenario = dataclasses.replace(scenario, duration=args.seconds)
    setup = setup_scenario(scenario)
    loop = ClosedLoop(setup.plant, make_controller("adrc", setup), setup.loop_config)
    n = setup.noise.shape[0]
    inputs = (setup.ref, setup.base.values[: n + 1], setup.noise, setup.plant.p(),
              setup.nominal.to_vector(), setup.plant.k_dist(), loop.controller.params())
    x0 = loop.initial_state(setup.ref[0])
    t0 = time.perf_counter()
    loop.rollout(loop.config.chunk)
    loop.rollout(n % loop.config.chunk or loop.config.chunk)
    t_build = time.perf_counter() - t0

    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        compiled = loop.run(x0, *inputs)
        best = min(best, time.perf_counter() - t0)
    m = int(round(args.python_seconds / setup.loop_config.dt))
    short = (setup.ref[: m + 1], setup.base.values[: m + 1], setup.noise[:m], *inputs[3:])
    t0 = time.perf_counter()
    reference = loop.run(x0, *short, compiled=False)
    t_python = (time.perf_counter() - t0) * n / m
    diff = max(np.abs(reference.signals[k] - compiled.signals[k][:m]).max()
               for k in reference.signals)

    rtf_c = args.seconds / best
    rtf_p = args.seconds / t_python
    print(f"Example 1, ADRC + CTM, {args.mode} timing, dt = {setup.loop_config.dt * 1e3:g} ms, "
          f"{loop.n_sub} RK4 sub-steps, {loop.step.n_instructions()} instructions per step")
    print(f"  compiled chunked rollout : {best * 1e3:8.1f} ms for {args.seconds:g} s  "
          f"-> {rtf_c:8.1f} x real time ({best / n * 1e6:.2f} us/step; build+compile "
          f"{t_build:.1f} s, cached afterwards)")
    print(f"  Python step loop         : {t_python * 1e3:8.1f} ms for {args.seconds:g} s  "
          f"-> {rtf_p:8.2f} x real time (timed on {args.python_seconds:g} s)")
    print(f"  ratio compiled / Python  : {t_python / best:8.1f}")
    print(f"  max |difference| over {m} steps: {diff:.2e}")


if __name__ == "__main__":
    main()
