"""Campaign throughput: runs per second of 10 s Example-1 runs, serial, 1 and 2 workers.

Run ``python benchmarks/campaign_throughput.py [--runs 24] [--batch-size 4] [--repeat 1]``.
In one process, side by side, the ``robustness`` campaign (Example 1, 10 s per run, one
controller) is run

1. **serial**: ``--workers 0``, in this process;
2. **1 worker** and **2 workers**: a dask.distributed LocalCluster of that many
   single-threaded worker processes (``scenarios.campaign_exec.local_client``).

Each mode first warms up (cluster start, imports and loop loading on every worker, timed
separately as the cold start) with a few runs into a throw-away folder, then runs the first
``--runs`` ids into a fresh folder; the rate is those runs over that wall time. The ratios
to serial show what the workers add on this machine (2 cores shared with whatever else runs:
measure on an idle machine for absolute numbers).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from scenarios.campaign import load_campaign
from scenarios.campaign_exec import local_client, run_campaign


def measure(workers: int, runs: int, batch_size: int, root: Path) -> tuple[float, float]:
    """(cold-start seconds, runs per second) of one mode."""
    campaign = load_campaign("robustness")
    t0 = time.perf_counter()
    if workers == 0:
        run_campaign(campaign, root / "warm", runs=1, workers=0)
        cold = time.perf_counter() - t0
        t1 = time.perf_counter()
        run_campaign(campaign, root / "timed", runs=runs, workers=0, batch_size=batch_size)
        return cold, runs / (time.perf_counter() - t1)
    with local_client(workers) as client:
        client.wait_for_workers(workers, timeout=300)
        run_campaign(campaign, root / "warm", runs=2 * workers, client=client, batch_size=1)
        cold = time.perf_counter() - t0
        t1 = time.perf_counter()
        run_campaign(campaign, root / "timed", runs=runs, client=client, batch_size=batch_size)
        return cold, runs / (time.perf_counter() - t1)


def main() -> None:
    """Print the runs per second of each mode and the ratios to serial."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=24, help="timed runs per mode")
    parser.add_argument("--batch-size", type=int, default=4, help="runs per task")
    parser.add_argument("--repeat", type=int, default=1, help="repeat the three modes")
    args = parser.parse_args()
    print(f"robustness campaign, 10 s Example-1 runs, {args.runs} runs per mode, "
          f"batches of {args.batch_size}")
    print(f"{'mode':10s} {'cold start':>11s} {'runs/s':>8s} {'vs serial':>10s}")
    for _ in range(args.repeat):
        rates = {}
        for workers in (0, 1, 2):
            with tempfile.TemporaryDirectory() as tmp:
                cold, rate = measure(workers, args.runs, args.batch_size, Path(tmp))
            rates[workers] = rate
            name = "serial" if workers == 0 else f"{workers} worker" + "s" * (workers > 1)
            print(f"{name:10s} {cold:9.1f} s {rate:8.2f} {rate / rates[0]:9.2f}x", flush=True)


if __name__ == "__main__":
    main()
