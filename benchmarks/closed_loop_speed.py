"""Closed-loop speed and accuracy: the exponential scheme against the classical RK4 scheme.

Run ``python benchmarks/closed_loop_speed.py``. Everything is measured side by side in one
process on the same inputs:

1. **Speed**, 10 s of Example 1 (ADRC + CTM) through :meth:`ClosedLoop.run`, per timing mode
   and scheme (``rk4``: the earlier classical RK4 in 4 sub-steps; ``etdrk4 rk4-TD``: the
   exponential scheme with the TD by RK4 sub-steps in every step; ``etdrk4``: the default,
   the TD by its flow map, RK4 only where fhan saturates),
   single runs on one core (this thread pinned to the last CPU; best of ``--repeat``, wall
   and thread-CPU time) and batches of ``--batch`` variants (Eq. 7 scales from 0.5 to 2)
   through :meth:`ClosedLoop.run_batch` on 1 thread and on every CPU, in runs per second and
   per second per core.
2. **Accuracy**: the MTE of every shipped scenario (its first ``--accuracy-seconds``, 10 s:
   the soak scenarios run an hour) and of a voltage-saturation stress scenario (Example 1
   with the drives limited to 0.93 V / 1.63 V, so that azimuth saturates about a third of the
   time), both modes, against a reference run at 4x finer time steps (``rk4`` with 16
   sub-steps per 1 ms step).

The machine is shared: read the ratios, which are measured in the same process a few
milliseconds apart, rather than the absolute numbers.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from typing import Any

import numpy as np

from adaptive.loop import ClosedLoop
from scenarios.runner import ScenarioSetup, make_controller, setup_scenario, simulate
from scenarios.scenario import discover, load_scenario

#: Drive voltage limits of the stress scenario [V]: azimuth saturates ~1/3 of the time.
STRESS_V_MAX = {"azimuth": 0.93, "elevation": 1.63}
SCHEMES = {"old rk4": {"scheme": "rk4", "substeps": 0},
           "etdrk4 rk4-TD": {"scheme": "etdrk4", "ref_scheme": "rk4"},
           "new etdrk4": {"scheme": "etdrk4"}}
REFERENCE = {"scheme": "rk4", "substeps": 16}


def loop_for(setup: ScenarioSetup, **config: Any) -> ClosedLoop:
    """The ADRC loop of a set-up with its timing changed by ``config``."""
    cfg = dataclasses.replace(setup.loop_config, **config)
    return dataclasses.replace(setup, loop_config=cfg).loop(make_controller("adrc", setup))


def inputs(setup: ScenarioSetup, loop: ClosedLoop) -> tuple[np.ndarray, ...]:
    """The run's inputs: reference, base motion, noise, p_true, p_nom, k_dist, p_ctrl."""
    n = setup.n
    return (setup.ref, setup.base.values[: n + 1], setup.noise, setup.plant.p(),
            setup.nominal.to_vector(), setup.plant.k_dist(), loop.controller.params())


def time_single(loop: ClosedLoop, setup: ScenarioSetup, repeat: int) -> tuple[float, float]:
    """Best wall and thread-CPU time of one run [s], this thread on one CPU."""
    args = inputs(setup, loop)
    x0 = loop.initial_state(setup.ref[0])
    loop.run(x0, *args)                                   # build / load outside the timing
    wall = cpu = np.inf
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.thread_time()
        loop.run(x0, *args)
        wall = min(wall, time.perf_counter() - t0)
        cpu = min(cpu, time.thread_time() - c0)
    return wall, cpu


def time_batch(loop: ClosedLoop, setup: ScenarioSetup, n_var: int, workers: int,
               repeat: int) -> tuple[float, float]:
    """Best wall and process-CPU time [s] of a batch of ``n_var`` Eq. 7 scale variants."""
    ref, base, noise, p_true, p_nom, k_dist, p_ctrl = inputs(setup, loop)
    k = np.tile(k_dist, (n_var, 1))
    k[:, -2:] *= np.linspace(0.5, 2.0, n_var)[:, None]
    x0 = loop.initial_state(setup.ref[0])
    loop.run_batch(x0, ref, base, noise, p_true, p_nom, k[:1], p_ctrl, workers=1)
    wall = cpu = np.inf
    for _ in range(max(1, repeat // 2)):
        t0, c0 = time.perf_counter(), time.process_time()
        loop.run_batch(x0, ref, base, noise, p_true, p_nom, k, p_ctrl, workers=workers)
        wall = min(wall, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    return wall, cpu


def mte(setup: ScenarioSetup, **config: Any) -> np.ndarray:
    """MTE per axis [deg] of the ADRC run of ``setup`` with the timing changed by config."""
    result = simulate(loop_for(setup, **config), setup)
    if result.status != "ok":
        raise RuntimeError(f"{setup.scenario.name}: {result.message}")
    return np.rad2deg(np.abs(result.signals["ref"] - result.signals["q"]).mean(axis=0))


def speed(args: argparse.Namespace) -> None:
    cpus = sorted(os.sched_getaffinity(0))
    print(f"Speed: {args.seconds:g} s of Example 1, ADRC + CTM; single runs on CPU {cpus[-1]} "
          f"(best of {args.repeat}), batches of {args.batch} Eq. 7 scale variants on 1 and "
          f"{len(cpus)} threads. x real time from wall / thread-CPU time; runs/s per core from "
          "CPU time")
    print(f"{'mode':11s} {'scheme':13s} {'us/step':>8s} {'x real time':>12s} {'(CPU)':>7s} "
          f"{'ratio':>6s} | {'batch 1 thr runs/s':>18s} {'per core':>9s} | "
          f"{f'{len(cpus)} thr runs/s':>13s} {'per core':>9s}")
    for mode in ("continuous", "discrete"):
        scenario = load_scenario("example1").with_changes(timing={"mode": mode})
        setup = setup_scenario(dataclasses.replace(scenario, duration=args.seconds))
        n = setup.n
        first = None
        for label, config in SCHEMES.items():
            loop = loop_for(setup, **config)
            os.sched_setaffinity(0, {cpus[-1]})
            try:
                wall, cpu = time_single(loop, setup, args.repeat)
                w1, c1 = time_batch(loop, setup, args.batch, 1, args.repeat)
            finally:
                os.sched_setaffinity(0, cpus)
            wn, cn = time_batch(loop, setup, args.batch, len(cpus), args.repeat)
            first = first or cpu
            print(f"{mode:11s} {label:13s} {cpu / n * 1e6:8.2f} {args.seconds / wall:12.0f} "
                  f"{args.seconds / cpu:7.0f} {first / cpu:6.2f} | {args.batch / w1:18.1f} "
                  f"{args.batch / c1:9.1f} | {args.batch / wn:13.1f} {args.batch / cn:9.1f}")


def accuracy(args: argparse.Namespace) -> None:
    print(f"\nAccuracy: MTE [deg] over the first {args.accuracy_seconds:g} s of each scenario "
          f"and its difference to the reference (rk4, {REFERENCE['substeps']} sub-steps = 4x "
          "finer), azimuth / elevation")
    cases: list[tuple[str, str, ScenarioSetup]] = []
    for mode in ("continuous", "discrete"):
        for name in discover():
            scenario = load_scenario(name).with_changes(timing={"mode": mode})
            scenario = dataclasses.replace(
                scenario, duration=min(scenario.duration, args.accuracy_seconds))
            cases.append((name, mode, setup_scenario(scenario)))
        stress = setup_scenario(load_scenario("example1").with_changes(timing={"mode": mode}))
        stress = stress.with_hardware({"motor": {a: {"v_max": v}
                                                 for a, v in STRESS_V_MAX.items()}})
        cases.append(("stress_voltage", mode, stress))
    print(f"{'scenario':16s} {'mode':11s} {'reference MTE':>19s} "
          + " ".join(f"{'d ' + label:>23s}" for label in SCHEMES))
    for name, mode, setup in cases:
        ref = mte(setup, **REFERENCE)
        diffs = [mte(setup, **config) - ref for config in SCHEMES.values()]
        print(f"{name:16s} {mode:11s} {ref[0]:9.5f} {ref[1]:9.5f} "
              + " ".join(f"{d[0]:+11.2e} {d[1]:+11.2e}" for d in diffs))
    loop = loop_for(cases[-1][2])
    result = simulate(loop, cases[-1][2])
    sat = (np.abs(result.signals["voltage"]) >= np.array(list(STRESS_V_MAX.values())) * 0.999999)
    print(f"stress_voltage: the voltage is at its limit {sat[:, 0].mean():.0%} (azimuth) and "
          f"{sat[:, 1].mean():.0%} (elevation) of the time (discrete mode)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="simulated time [s]")
    parser.add_argument("--repeat", type=int, default=5, help="timed repetitions")
    parser.add_argument("--batch", type=int, default=16, help="variants per batch")
    parser.add_argument("--accuracy-seconds", type=float, default=10.0,
                        help="longest scenario run of the accuracy table [s] (soak: 3600 s)")
    parser.add_argument("--no-accuracy", action="store_true", help="only the speed table")
    parser.add_argument("--no-speed", action="store_true", help="only the accuracy table")
    args = parser.parse_args()
    if not args.no_speed:
        speed(args)
    if not args.no_accuracy:
        accuracy(args)


if __name__ == "__main__":
    main()
