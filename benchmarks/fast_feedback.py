"""What a user waits for around the compiled loop: the CLI's start, a short run, a campaign.

Run ``python benchmarks/fast_feedback.py [--repeat 5] [--runs 64] [--no-campaign]
[--compare /path/to/other/checkout]``. Every figure is a fresh ``python -m scenarios.cli``
process of this checkout, timed end to end, next to its reference measured in the same run
and its goal:

1. ``gimbal --help`` and ``gimbal list`` against ``python -c "import numpy"`` (goal: 2x);
2. a warm ``gimbal run example1 --controllers adrc`` (10 s simulated, every default output)
   against its compiled rollout (``resources.json``) and the goal of 1.0 s;
3. ``gimbal campaign robustness --runs N`` cold (fresh processes, loops compiled on disk) with
   ``--workers 2`` against ``--workers 0`` (goal: 1.7x the throughput), each with its
   ``run_campaign`` part apart (the report's figures are drawn serially in both), and a
   resume with nothing left to run (goal: 2 s).

Python runs as installed: it caches the modules' bytecode (in a temporary
``PYTHONPYCACHEPREFIX``, so no checkout is written to; ``PYTHONDONTWRITEBYTECODE`` is
dropped), and the first repetition fills that cache. The medians of ``--repeat`` interleaved
repetitions are printed (the campaign: ``--repeat``
of at most 2), with the spread. ``--compare`` times the same commands of another checkout
(e.g. the main branch) side by side. The machine is shared: read the ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: Where the subprocesses cache their bytecode (set by :func:`main`).
PYCACHE: dict[str, str] = {}


def timed(cmd: Sequence[str], root: Path) -> tuple[float, str]:
    """Wall time [s] and standard output of ``cmd`` run in ``root`` with its code."""
    env = dict(os.environ, PYTHONPATH=str(root), MPLBACKEND="Agg", **PYCACHE)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    t0 = time.perf_counter()
    out = subprocess.run(list(cmd), cwd=root, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if out.returncode not in (0, 3):
        raise RuntimeError(f"{' '.join(cmd)} failed ({out.returncode}): {out.stderr[-2000:]}")
    return wall, out.stdout


def gimbal(*args: str) -> list[str]:
    """The ``gimbal`` command of the checkout a :func:`timed` call runs in."""
    return [sys.executable, "-m", "scenarios.cli", *args]


def spread(values: Sequence[float]) -> str:
    """Median and range, in seconds."""
    return f"{statistics.median(values):6.2f} s ({min(values):.2f}-{max(values):.2f})"


def start_up(roots: dict[str, Path], repeat: int) -> dict[str, dict[str, list[float]]]:
    """Interleaved wall times of import numpy, --help and list, per checkout."""
    times: dict[str, dict[str, list[float]]] = {n: {} for n in roots}
    commands = {"import numpy": [sys.executable, "-c", "import numpy"],
                "gimbal --help": gimbal("--help"), "gimbal list": gimbal("list")}
    for root in roots.values():                 # fills the bytecode cache
        for cmd in commands.values():
            timed(cmd, root)
    for _ in range(repeat):
        for name, root in roots.items():
            for what, cmd in commands.items():
                times[name].setdefault(what, []).append(timed(cmd, root)[0])
    return times


def short_run(roots: dict[str, Path], repeat: int, tmp: Path) -> dict[str, dict[str, list[float]]]:
    """Warm ``gimbal run example1 --controllers adrc``: wall time, in-process time, rollout."""
    times: dict[str, dict[str, list[float]]] = {n: {} for n in roots}
    for name, root in roots.items():       # warm: the loops compiled, the cache read once
        timed(gimbal("run", "example1", "--controllers", "adrc", "--quiet", "--out",
                     str(tmp / name)), root)
    for _ in range(repeat):
        for name, root in roots.items():
            wall, _ = timed(gimbal("run", "example1", "--controllers", "adrc", "--quiet",
                                   "--out", str(tmp / name)), root)
            res = json.loads((tmp / name / "resources.json").read_text())
            for what, value in (("end to end", wall), ("in process", res["wall_total_s"]),
                                ("rollout", res["rollout_total_s"])):
                times[name].setdefault(what, []).append(value)
    return times


def campaign(roots: dict[str, Path], repeat: int, runs: int, tmp: Path
             ) -> dict[str, dict[str, list[float]]]:
    """Cold campaigns with 0 and 2 workers, and a resume, per checkout."""
    times: dict[str, dict[str, list[float]]] = {n: {} for n in roots}
    for name, root in roots.items():            # the loops compiled, the bytecode cached
        for workers in ("0", "2"):
            timed(gimbal("campaign", "robustness", "--runs", "4", "--workers", workers,
                         "--out", str(tmp / f"{name}_warm_{workers}")), root)
    for k in range(repeat):
        for name, root in roots.items():
            for workers in ("0", "2"):
                out = tmp / f"{name}_{workers}_{k}"
                wall, text = timed(gimbal("campaign", "robustness", "--runs", str(runs),
                                          "--workers", workers, "--out", str(out)), root)
                times[name].setdefault(f"workers {workers}", []).append(wall)
                rate = re.search(r"([\d.]+) runs/s", text)
                if rate is None:
                    raise RuntimeError(f"no rate in the output of the campaign: {text}")
                times[name].setdefault(f"workers {workers} runs/s", []).append(
                    float(rate[1]))
            wall, _ = timed(gimbal("campaign", "robustness", "--runs", str(runs),
                                   "--workers", "2", "--out", str(tmp / f"{name}_2_{k}")),
                            root)
            times[name].setdefault("resume", []).append(wall)
    return times


def main() -> None:
    """Measure and print every figure next to its reference and goal."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="repetitions (median printed)")
    parser.add_argument("--runs", type=int, default=64, help="campaign runs")
    parser.add_argument("--no-campaign", action="store_true", help="skip the campaigns")
    parser.add_argument("--compare", type=Path, help="another checkout, timed side by side")
    args = parser.parse_args()
    roots = {"this": ROOT}
    if args.compare is not None:
        roots["compare"] = args.compare.resolve()
    load = os.getloadavg()[0]
    print(f"fast feedback, {args.repeat} repetitions, load average {load:.1f} on "
          f"{os.cpu_count()} cores; checkouts: "
          + ", ".join(f"{n} = {r}" for n, r in roots.items()))
    with tempfile.TemporaryDirectory() as tmp_dir:
        tmp = Path(tmp_dir)
        PYCACHE["PYTHONPYCACHEPREFIX"] = str(tmp / "pycache")
        start = start_up(roots, args.repeat)
        print("\nstart-up (goal: within 2x of import numpy)")
        for name in roots:
            t = start[name]
            ref = statistics.median(t["import numpy"])
            for what in ("import numpy", "gimbal --help", "gimbal list"):
                ratio = statistics.median(t[what]) / ref
                print(f"  {name:8s} {what:14s} {spread(t[what])}  {ratio:4.2f}x numpy")
        run = short_run(roots, args.repeat, tmp)
        print("\nwarm `gimbal run example1 --controllers adrc`, 10 s simulated, all outputs "
              "(goal: 1.0 s end to end)")
        for name in roots:
            t = run[name]
            ratio = statistics.median(t["end to end"]) / statistics.median(t["rollout"])
            for what in ("end to end", "in process", "rollout"):
                print(f"  {name:8s} {what:11s} {spread(t[what])}")
            print(f"  {name:8s} end to end / rollout {ratio:.0f}x")
        if args.no_campaign:
            return
        reps = min(args.repeat, 2)
        camp = campaign(roots, reps, args.runs, tmp)
        print(f"\n`gimbal campaign robustness --runs {args.runs}` cold, {reps} repetitions "
              "(goal: --workers 2 at 1.7x the throughput of --workers 0; resume 2 s)")
        for name in roots:
            t = camp[name]
            for what in ("workers 0", "workers 2", "resume"):
                print(f"  {name:8s} {what:10s} {spread(t[what])}")
            for workers in ("0", "2"):
                rates = t[f"workers {workers} runs/s"]
                print(f"  {name:8s} workers {workers}, the runs (cluster start included): "
                      f"{statistics.median(rates):6.2f} runs/s ({min(rates):.2f}-"
                      f"{max(rates):.2f})")
            ratio = statistics.median(t["workers 0"]) / statistics.median(t["workers 2"])
            runs_ratio = (statistics.median(t["workers 2 runs/s"])
                          / statistics.median(t["workers 0 runs/s"]))
            print(f"  {name:8s} throughput --workers 2 / --workers 0: {ratio:.2f}x end to "
                  f"end, {runs_ratio:.2f}x the runs")


if __name__ == "__main__":
    main()
