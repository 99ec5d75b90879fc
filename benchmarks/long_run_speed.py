"""End-to-end ``gimbal run`` against the compiled rollout's own time, for a long run.

Run ``python benchmarks/long_run_speed.py [--scenario soak] [--seconds 300]``. In one process,
on the same scenario:

1. **rollout**: the compiled chunked rollout alone, run and floor run one after the other,
   segment by segment with the inputs computed outside the timer and the chunks dropped (a
   no-op sink);
2. **end to end**: ``gimbal run`` itself (``scenarios.cli.main``): inputs, rollout, the HDF5
   signal file, CSV (decimated beyond 60 s), residual log, incremental metrics, MTE windows,
   envelopes and figures, metrics.json; by default the floor run goes on a second thread
   alongside the run;
3. **end to end, one thread**: the same with ``--one-thread``.

and prints each, as wall time and as CPU time of the process (all its threads and its
ended children, which draw some figures; the CPU time is what to compare on a machine shared
with other jobs), their ratios, the peak resident
memory and the output sizes per simulated minute. The three are run ``--repeat`` times,
interleaved, and the best of each is kept. The loop is compiled (or loaded from the cache)
before anything is timed.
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
from scenarios.outputs import cpu_time_s, peak_rss_bytes
from scenarios.runner import SEGMENT_STEPS, ScenarioSetup, make_controller, setup_scenario
from scenarios.scenario import load_scenario


def rollout_only(loop: ClosedLoop, setup: ScenarioSetup, floor: bool
                 ) -> tuple[float, float, float]:
    """Wall and CPU seconds in ``loop.run`` (no-op sink), wall seconds computing the inputs."""
    plant = setup.plant
    k_dist = plant.k_dist() * (0.0 if floor else 1.0)
    consts = (plant.p(), setup.nominal.to_vector(), k_dist, loop.controller.params())
    x = loop.initial_state(setup.ref[0])
    t_run = t_cpu = t_in = 0.0
    for k0 in range(0, setup.n, SEGMENT_STEPS):
        k1 = min(k0 + SEGMENT_STEPS, setup.n)
        t0 = time.perf_counter()
        ref, base, noise = setup.inputs(k0, k1, floor)
        t1, c1 = time.perf_counter(), time.process_time()
        out = loop.run(x, ref, base, noise, *consts, sink=lambda s, sig: None, start_step=k0)
        t_run += time.perf_counter() - t1
        t_cpu += time.process_time() - c1
        t_in += t1 - t0
        x = out.final_state
    return t_run, t_cpu, t_in


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="soak", help="scenario (default soak)")
    parser.add_argument("--seconds", type=float, default=300.0, help="simulated time [s]")
    parser.add_argument("--repeat", type=int, default=2, help="interleaved repetitions")
    args = parser.parse_args()
    scenario = dataclasses.replace(load_scenario(args.scenario), duration=args.seconds)
    setup = setup_scenario(scenario)
    loop = ClosedLoop(setup.plant, make_controller("adrc", setup), setup.loop_config)
    loop.compiled_rollout(loop.pattern([setup.plant.p(), setup.nominal.to_vector(),
                                        setup.plant.k_dist()]))   # compile or load first
    roll: list[tuple[float, float, float, float]] = []
    e2e: dict[str, list[tuple[float, float]]] = {"threads": [], "one": []}
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeat):
            run, floor = rollout_only(loop, setup, False), rollout_only(loop, setup, True)
            roll.append((run[0] + floor[0], run[1] + floor[1], run[2] + floor[2], run[1]))
            for mode, extra in (("threads", []), ("one", ["--one-thread"])):
                out = Path(tmp) / f"{mode}{rep}"
                t0, c0 = time.perf_counter(), cpu_time_s()
                code = gimbal(["run", args.scenario, "--duration", f"{args.seconds:g}",
                               "--controllers", "adrc", "--out", str(out), "--quiet", *extra])
                e2e[mode].append((time.perf_counter() - t0, cpu_time_s() - c0))
                if mode == "threads":
                    res = json.loads((out / "resources.json").read_text())
    sizes = res["file_bytes"]
    wall_roll, cpu_roll = min(r[0] for r in roll), min(r[1] for r in roll)
    minutes = args.seconds / 60.0
    print(f"{args.scenario}, {args.seconds:g} s simulated, best of {args.repeat} "
          f"(exit code {code})")
    print(f"  compiled rollout alone (run + floor): wall {wall_roll:8.2f} s, CPU "
          f"{cpu_roll:8.2f} s ({args.seconds / cpu_roll:6.1f} x real time on CPU time); "
          f"the run alone {min(r[3] for r in roll):.2f} s CPU")
    for mode, label in (("threads", "gimbal run end to end               "),
                        ("one", "gimbal run --one-thread             ")):
        wall_e2e, cpu_e2e = min(e[0] for e in e2e[mode]), min(e[1] for e in e2e[mode])
        print(f"  {label}: wall {wall_e2e:8.2f} s, CPU {cpu_e2e:8.2f} s "
              f"({args.seconds / cpu_e2e:6.1f} x real time on CPU time): ratio to the rollout "
              f"wall {wall_e2e / wall_roll:.2f}, CPU {cpu_e2e / cpu_roll:.2f}")
    print(f"  inside gimbal run (last, wall)      : {json.dumps(res['wall_s']['adrc'])}")
    print(f"  peak resident memory                : {peak_rss_bytes() / 2**20:.0f} MB")
    for name, size in sorted(sizes.items()):
        print(f"  {name:28s} {size / 2**20 / minutes:8.2f} MB per simulated minute")


if __name__ == "__main__":
    main()
