"""Real-time loop: exchange latency and jitter of the two wait mechanisms, side by side.

Run ``python benchmarks/rt_exchange.py [--duration 2] [--repeat 2] [--load 0]``. In one
process, alternately, ``gimbal rt example1 --controller adrc`` (real time, 1 kHz) is run
with the controller waiting for the hardware's sample by a futex (it sleeps in the kernel
until the hardware's write wakes it) and by spinning on the sequence counter. Printed per
mode: exchange latency (sample written -> seen), wake-up jitter, deadline misses and late
samples, and the ratio spin / futex. ``--load N`` starts N busy-looping processes beside the
loop (at normal priority) to show how load changes the numbers. The machine is shared:
compare the ratios, measured in the same run, rather than absolute numbers.
"""

from __future__ import annotations

import argparse
import multiprocessing
import tempfile
from pathlib import Path

from adaptive.realtime.launch import RtOptions
from scenarios import load_scenario
from scenarios.rt import run_rt


def _burn() -> None:
    while True:
        pass


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--load", type=int, default=0, help="busy processes beside the loop")
    args = ap.parse_args()
    scenario = load_scenario("example1").with_duration(args.duration, "--duration")
    burners = [multiprocessing.Process(target=_burn, daemon=True) for _ in range(args.load)]
    for b in burners:
        b.start()
    results: dict[str, list[dict]] = {"futex": [], "spin": []}
    try:
        for _ in range(args.repeat):
            for mode in results:
                with tempfile.TemporaryDirectory() as tmp:
                    opts = RtOptions(wait=mode, hardware_timeout_ticks=1000,
                                     timeout_ticks=1000)
                    results[mode].append(run_rt(scenario, "adrc", Path(tmp), options=opts))
    finally:
        for b in burners:
            b.terminate()
    print(f"load: {args.load} busy processes; {args.repeat} x {args.duration} s per mode")
    keys = ("exchange_latency_us", "period_jitter_us")
    for mode, runs in results.items():
        for r in runs:
            cells = "  ".join(f"{k.split('_')[0]} p50 {r[k]['p50']:7.1f} p99 {r[k]['p99']:7.1f} "
                              f"max {r[k]['max']:8.1f}" for k in keys)
            print(f"{mode:6s} {cells}  misses {r['deadline_misses']:4d}  late "
                  f"{r['late_samples']:4d}")
    for k in keys:
        for q in ("p50", "p99"):
            f = sum(r[k][q] for r in results["futex"]) / args.repeat
            s = sum(r[k][q] for r in results["spin"]) / args.repeat
            print(f"{k} {q}: spin / futex = {s / f:.2f}")


if __name__ == "__main__":
    main()
