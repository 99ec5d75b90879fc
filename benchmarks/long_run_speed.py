"""End-to-end ``gimbal run`` against the compiled rollout's own time, for a long run.

Run ``python benchmarks/long_run_speed.py [--scenario soak] [--seconds 300]``. In one process,
on the same scenario:

1. **rollout**: the compiled chunked rollout alone, run and floor run, segment by segment with
   the inputs computed outside the timer and the chunks dropped (a no-op sink);
2. **end to end**: ``gimbal run`` itself (``scenarios.cli.main``): inputs, rollout, the HDF5
   signal file, CSV (decimated beyond 60 s), residual log, incremental metrics, MTE windows,
   envelopes and figures, metrics.json;

and prints both times, their ratio, the parts of the end-to-end time (inputs, sinks,
figures), the peak resident memory and the output sizes per simulated minute. The loop is
compiled (or loaded from the cache) before anything is timed.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path

from adaptive.loop import ClosedLoop
from scenarios.cli import main as gimbal
from scenarios.outputs import peak_rss_bytes
from scenarios.runner import SEGMENT_STEPS, ScenarioSetup, make_controller, setup_scenario
from scenarios.scenario import load_scenario


def rollout_only(loop: ClosedLoop, setup: ScenarioSetup, floor: bool) -> tuple[float, float]:
    """Seconds in ``loop.run`` (no-op sink) and seconds computing the inputs."""
    plant = setup.plant
    k_dist = plant.k_dist() * (0.0 if floor else 1.0)
    consts = (plant.p(), setup.nominal.to_vector(), k_dist, loop.controller.params())
    x = loop.initial_state(setup.ref[0])
    t_run = t_in = 0.0
    for k0 in range(0, setup.n, SEGMENT_STEPS):
        k1 = min(k0 + SEGMENT_STEPS, setup.n)
        t0 = time.perf_counter()
        ref, base, noise = setup.inputs(k0, k1, floor)
        t1 = time.perf_counter()
        out = loop.run(x, ref, base, noise, *consts, sink=lambda s, sig: None, start_step=k0)
        t_run += time.perf_counter() - t1
        t_in += t1 - t0
        x = out.final_state
    return t_run, t_in


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="soak", help="scenario (default soak)")
    parser.add_argument("--seconds", type=float, default=300.0, help="simulated time [s]")
    args = parser.parse_args()
    scenario = dataclasses.replace(load_scenario(args.scenario), duration=args.seconds)
    setup = setup_scenario(scenario)
    loop = ClosedLoop(setup.plant, make_controller("adrc", setup), setup.loop_config)
    loop.rollout(loop.config.chunk)                                # compile or load first
    t_sim, t_in = rollout_only(loop, setup, floor=False)
    t_floor, t_in_floor = rollout_only(loop, setup, floor=True)
    t_roll = t_sim + t_floor
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        t0 = time.perf_counter()
        code = gimbal(["run", args.scenario, "--duration", f"{args.seconds:g}", "--controllers",
                       "adrc", "--out", str(out), "--quiet"])
        t_e2e = time.perf_counter() - t0
        res = json.loads((out / "resources.json").read_text())
        sizes = res["file_bytes"]
    minutes = args.seconds / 60.0
    walls = res["wall_s"]["adrc"]
    rest = t_e2e - walls["run"] - walls["floor"]
    print(f"{args.scenario}, {args.seconds:g} s simulated (exit code {code})")
    print(f"  compiled rollout alone : {t_roll:8.2f} s  (run {t_sim:.2f} s + floor "
          f"{t_floor:.2f} s; {args.seconds / t_roll:6.1f} x real time)")
    print(f"  gimbal run end to end  : {t_e2e:8.2f} s  (run {walls['run']:.2f} s + floor "
          f"{walls['floor']:.2f} s + setup, figures, metrics {rest:.2f} s)")
    print(f"  ratio end to end / rollout : {t_e2e / t_roll:.2f}")
    print(f"  of which computing inputs  : {t_in + t_in_floor:.2f} s (base motion, reference)")
    print(f"  peak resident memory       : {peak_rss_bytes() / 2**20:.0f} MB")
    for name, size in sorted(sizes.items()):
        print(f"  {name:28s} {size / 2**20 / minutes:8.2f} MB per simulated minute")


if __name__ == "__main__":
    main()
