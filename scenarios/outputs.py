"""Output files of ``gimbal run``, streamed while the run goes: memory bounded by a constant.

Per controller ``<name>``, all written chunk by chunk as the loop computes them:

``<name>.h5``
    Every signal at full rate (:mod:`adaptive.signal_file`: HDF5, chunked, compressed, with
    names, units and metadata; marked incomplete until the run ends).
``<name>.csv``, ``<name>_residual_log.csv``
    The signals and the Eq. 7 fitting log (``t, q, qd, tau_res``) as CSV: at full rate for
    runs up to :data:`FULL_CSV_MAX_S`, every ``csv_every``-th sample beyond (``csv = "auto"``),
    or as chosen (``"full"``, ``"decimated"``, ``"none"``).
``<name>_mte_windows.csv``
    The MTE of each ``mte_window_s`` window (soak runs: drift of the tracking error).
``<name>_floor.h5``
    The floor run's signals, only with ``floor_signals`` (its metrics are always computed).

Figures are drawn from min/max envelopes (:class:`analysis.streaming.Envelope`, 2000 bins),
so a one-hour run gives its figures in about a second. Runs longer than
:data:`FULL_CSV_MAX_S` use threads (``threads``): the files are written on a worker thread
while the loop computes the next block, and a floor run that writes no signals runs on a
second thread alongside its run. :func:`estimate_run` predicts
the memory and disk a run needs, and :func:`check_limits` refuses one that does not fit.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import resource
import shutil
import threading
import time
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adaptive.csv_text import format_rows
from adaptive.loop import ClosedLoop
from adaptive.results import AXES, SimResult, csv_header
from adaptive.signal_file import COMPRESSIONS, SignalWriter, bytes_per_sample
from analysis.streaming import (
    BlockSink,
    Envelope,
    MetricsAccumulator,
    ThreadSink,
    fan_out,
    window_drift,
)

from .adaptation import AdaptationMetrics, adaptation_block, make_schedule
from .runner import SEGMENT_STEPS, ScenarioSetup, make_controller, monitor_block, simulate

__all__ = ["write_updates", "CSV_MODES", "FULL_CSV_MAX_S", "OutputOptions", "RunEstimate",
           "ResourceLimitError",
           "StreamedRun", "build_loops", "estimate_run", "check_limits", "run_to_files",
           "peak_rss_bytes", "cpu_time_s", "resources_summary"]

CSV_MODES = ("auto", "full", "decimated", "none")
#: ``csv = "auto"`` writes full-rate CSV for runs up to this length [s], decimated beyond.
FULL_CSV_MAX_S = 60.0
#: Columns of the Eq. 7 fitting log (read by :func:`analysis.disturbance_fit.fit_eq7_csv`).
RESIDUAL_HEADER = ["t_s", "psi_a_rad", "theta_m_rad", "psi_a_dot_rad_s", "theta_m_dot_rad_s",
                   "tau_res_a_Nm", "tau_res_m_Nm"]
#: Channels kept as envelopes for the figures (``err`` = ref - q).
PLOT_CHANNELS = ("ref", "q", "err", "tau_motor", "tau_dist", "tau_stop", "contact")
#: Measured sizes used by :func:`estimate_run`: HDF5 file / raw float64 per compression
#: (gzip 0.63, lzf 0.65 measured on the soak scenario, rounded up; none 1.0 plus the index),
#: and bytes per CSV value (``%.10g`` and a comma: 12-17).
H5_RATIO = {"gzip": 0.75, "lzf": 0.75, "none": 1.02}
CSV_VALUE_BYTES = 17
#: Memory of a run beyond the process at the estimate and the stream buffers: matplotlib
#: figures, the compiled loop, HDF5 caches (measured 60-110 MB, rounded up) [bytes].
FIXED_OVERHEAD = 200 * 2**20


class _Stopped(Exception):
    """A floor run on its own thread stopped because its run raised."""


class ResourceLimitError(ValueError):
    """A run would need more memory or disk than allowed; the message gives the figures."""


@dataclass(frozen=True)
class OutputOptions:
    """What ``gimbal run`` writes."""

    csv: str = "auto"
    """``"auto"`` (full rate up to :data:`FULL_CSV_MAX_S`, decimated beyond), ``"full"``,
    ``"decimated"`` or ``"none"``."""
    csv_every: int = 10
    """Decimation of the CSV files: every n-th sample [-] (10: 100 Hz at 1 ms)."""
    mte_window_s: float = 10.0
    """Length of the MTE windows [s]."""
    floor_signals: bool = False
    """Also write the floor run's signals (``<name>_floor.h5``)."""
    threads: bool | None = None
    """Use worker threads (the same results and files): a compiled floor run that writes no
    signals runs alongside its run, and a run's files, if uncompressed, are written and its
    metrics accumulated while the loop computes the next block
    (:class:`analysis.streaming.ThreadSink`). None (default): for runs longer than
    :data:`FULL_CSV_MAX_S` (shorter ones, with their full-rate CSV and gzip, were measured
    10-15 % slower in wall time with them); False: one thread, the floor after its run."""
    h5_compression: str = "auto"
    """HDF5 filter of the signal files: ``"auto"`` (``"gzip"`` up to :data:`FULL_CSV_MAX_S`,
    ``"none"`` beyond: gzip alone would cost more than the rollout), or a key of
    :data:`adaptive.signal_file.COMPRESSIONS`."""

    def __post_init__(self) -> None:
        if self.csv not in CSV_MODES:
            raise ValueError(f"csv = {self.csv!r}; allowed: {list(CSV_MODES)}")
        if isinstance(self.csv_every, bool) or not isinstance(self.csv_every, int) or not (
                1 <= self.csv_every <= 1_000_000):
            raise ValueError(f"csv_every = {self.csv_every!r} must be an integer in [1, 1e6]")
        if self.h5_compression != "auto" and self.h5_compression not in COMPRESSIONS:
            raise ValueError(f"h5_compression = {self.h5_compression!r}; allowed: "
                             f"{['auto', *COMPRESSIONS]}")
        if not (math.isfinite(self.mte_window_s) and self.mte_window_s > 0):
            raise ValueError(f"mte_window_s = {self.mte_window_s!r} must be > 0 [s]")
        if self.threads not in (None, True, False):
            raise ValueError(f"threads = {self.threads!r}; allowed: None, True, False")

    def threaded(self, duration: float) -> bool:
        """Whether a run of ``duration`` [s] uses worker threads (resolves None)."""
        return self.threads if self.threads is not None else duration > FULL_CSV_MAX_S

    def compression(self, duration: float) -> str:
        """The HDF5 filter of a run of ``duration`` [s] (resolves ``"auto"``)."""
        if self.h5_compression != "auto":
            return self.h5_compression
        return "gzip" if duration <= FULL_CSV_MAX_S else "none"

    def csv_step(self, duration: float) -> int | None:
        """Every how many samples a CSV row is written (None: no CSV)."""
        if self.csv == "none":
            return None
        if self.csv == "full" or (self.csv == "auto" and duration <= FULL_CSV_MAX_S):
            return 1
        return self.csv_every


class _CsvSink:
    """Chunk sink writing every ``every``-th sample's row of ``columns(signals)`` to CSV."""

    def __init__(self, path: Path, header: list[str], every: int, dt: float,
                 columns: Callable[[dict[str, NDArray[np.float64]]], list[NDArray[np.float64]]]
                 ) -> None:
        self.path, self.every, self.dt, self.columns = path, every, dt, columns
        self.fh = path.open("wb")
        self.fh.write((",".join(header) + "\n").encode())

    def __call__(self, start: int, signals: dict[str, NDArray[np.float64]]) -> None:
        m = signals["q"].shape[0]
        rows = slice(-start % self.every, m, self.every)
        k = np.arange(m)[rows]
        if not k.size:
            return
        t = (start + k).astype(np.float64) * self.dt
        self.fh.write(format_rows(np.column_stack([t] + [c[rows] for c in self.columns(signals)])))

    def close(self) -> None:
        self.fh.close()


@dataclass(frozen=True)
class RunEstimate:
    """Predicted resources of a ``gimbal run`` (:func:`estimate_run`)."""

    steps: int
    """Control steps per run."""
    runs: int
    """Simulations (controllers and their floor runs)."""
    memory_bytes: int
    """Peak resident memory of the process [bytes]."""
    disk_bytes: int
    """Output files [bytes]."""
    files: dict[str, int] = field(default_factory=dict)
    """Predicted size per output file [bytes]."""

    def describe(self) -> str:
        """One line: steps, memory and disk in MB."""
        return (f"{self.runs} run(s) of {self.steps} steps: about "
                f"{self.memory_bytes / 2**20:.0f} MB of memory, "
                f"{self.disk_bytes / 2**20:.0f} MB of disk")


def cpu_time_s() -> float:
    """CPU time of this process and of its children that have ended [s] (user + system; a
    long run's figures are partly drawn by a child)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def peak_rss_bytes() -> int:
    """Peak resident memory of this process so far [bytes] (``getrusage``, Linux KiB)."""
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


def _current_rss_bytes() -> int:
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:                     # not Linux: the peak so far bounds the current size
        return peak_rss_bytes()


def build_loops(setup: ScenarioSetup, controllers: list[str],
                weights: str | Path | None = None,
                nets: Mapping[str, str | Path] | None = None) -> dict[str, ClosedLoop]:
    """The closed loop of each controller (nothing is compiled until it runs); ``weights``
    is the network file of ``nn_adrc``, ``nets`` those of the roles' training scenarios
    (see :func:`scenarios.runner.make_controller`)."""
    return {name: setup.loop(make_controller(name, setup, weights, nets=nets))
            for name in controllers}


def estimate_run(setup: ScenarioSetup, loops: dict[str, ClosedLoop],
                 options: OutputOptions) -> RunEstimate:
    """Predict the peak memory and the disk use of :func:`run_to_files`.

    Memory: the process as it is now, the stream buffers (a segment of inputs and the
    synthetic base motion's temporaries, for the run and, with ``threads``, its floor at the
    same time; the blocks on their way to the files; the envelopes) and
    :data:`FIXED_OVERHEAD`; none of it grows with the run length. Disk: the signal files at
    :data:`H5_RATIO` of their raw size, CSV rows at :data:`CSV_VALUE_BYTES` per value.
    """
    n = setup.n
    step = options.csv_step(setup.scenario.duration)
    files: dict[str, int] = {}
    buffers = 0
    for name, loop in loops.items():
        names = (*loop.signal_names, "tau_res")
        raw = bytes_per_sample(names) * n
        ratio = H5_RATIO[options.compression(setup.scenario.duration)]
        files[f"{name}.h5"] = int(ratio * raw)
        if options.floor_signals:
            files[f"{name}_floor.h5"] = int(ratio * raw)
        if step is not None:
            rows = -(-n // step)
            files[f"{name}.csv"] = rows * CSV_VALUE_BYTES * len(csv_header(names))
            files[f"{name}_residual_log.csv"] = rows * CSV_VALUE_BYTES * len(RESIDUAL_HEADER)
        files[f"{name}_mte_windows.csv"] = 64 * (1 + int(n * setup.loop_config.dt
                                                         / options.mte_window_s))
        # blocks of a segment: being collected, joined, queued for the writer thread
        # (ThreadSink's depth 2) and being written
        buffers = max(buffers, 5 * bytes_per_sample(names) * SEGMENT_STEPS)
    threads = 2 if options.threaded(setup.scenario.duration) else 1   # run and floor at once
    inputs = threads * 8 * (SEGMENT_STEPS + 1) * (2 + 12 + 2 + 1) * 3  # inputs + conversions
    synthetic = threads * 8 * 20_000 * 24 * 5                          # one window's sines
    envelopes = len(loops) * len(PLOT_CHANNELS) * 2000 * 2 * 2 * 8
    memory = _current_rss_bytes() + inputs + synthetic + buffers + envelopes + FIXED_OVERHEAD
    runs = len(loops) * 2
    return RunEstimate(n, runs, int(memory), int(sum(files.values())), files)


def check_limits(estimate: RunEstimate, out: Path, max_memory_gb: float,
                 max_disk_gb: float) -> None:
    """Refuse a run whose estimate exceeds the limits or what the machine has free.

    Raises
    ------
    ResourceLimitError
        Naming the estimate, the limit, what is available and the option that raises it.
    """
    mem_limit, disk_limit = max_memory_gb * 2**30, max_disk_gb * 2**30
    problems = []
    if estimate.memory_bytes > mem_limit:
        problems.append(f"memory {estimate.memory_bytes / 2**30:.2f} GB > limit "
                        f"{max_memory_gb:g} GB (raise it with --max-memory-gb)")
    if estimate.disk_bytes > disk_limit:
        problems.append(f"disk {estimate.disk_bytes / 2**30:.2f} GB > limit {max_disk_gb:g} GB "
                        "(raise it with --max-disk-gb, or write less: --csv decimated|none)")
    folder = out if out.exists() else next((p for p in out.parents if p.exists()), Path("."))
    free = shutil.disk_usage(folder).free
    if estimate.disk_bytes > free:
        problems.append(f"disk {estimate.disk_bytes / 2**30:.2f} GB > {free / 2**30:.2f} GB "
                        f"free in {folder}")
    available = _mem_available()
    if available is not None and estimate.memory_bytes > available:
        problems.append(f"memory {estimate.memory_bytes / 2**30:.2f} GB > "
                        f"{available / 2**30:.2f} GB available on this machine")
    if problems:
        files = ", ".join(f"{k} {v / 2**20:.0f} MB" for k, v in estimate.files.items())
        raise ResourceLimitError(f"refusing the run: {estimate.describe()}; "
                                 + "; ".join(problems) + f". Files: {files}")


def _mem_available() -> int | None:
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


@dataclass
class StreamedRun:
    """One controller's streamed run: where it went and what was measured on the way."""

    name: str
    metrics: dict[str, Any]
    """:func:`analysis.metrics.tracking_metrics` layout, plus ``floor_mte_deg``, ``status``,
    ``mte_drift`` (:func:`analysis.streaming.window_drift`)."""
    windows: list[dict[str, Any]]
    """MTE per window (:meth:`analysis.streaming.MetricsAccumulator.windows`)."""
    envelope: SimResult
    """Min/max view of the run for plotting (:meth:`analysis.streaming.Envelope.view`)."""
    files: dict[str, Path]
    """Written files by role."""
    wall_s: dict[str, float]
    """Wall time of the run and of its floor run [s], and their parts (``run_rollout_s``,
    ``run_inputs_s``, ``run_sinks_s``, ``floor_...``: see :func:`scenarios.runner.simulate`);
    ``floor_alongside`` (1.0 if the floor ran on a second thread alongside the run, else 0.0)
    and ``floor_waited_s`` (from the end of the run to the end of its floor). With threads,
    ``run_sinks_s`` is the loop's thread's part (joining, ``tau_res``, queueing the blocks);
    the files are written meanwhile on the worker thread."""
    result: SimResult
    """Status, message, events and metadata (no samples)."""

    @property
    def diverged(self) -> bool:
        """True if the run stopped early because a signal left its bounds."""
        return self.result.diverged


def _stream_one(loop: ClosedLoop, setup: ScenarioSetup, out: Path, name: str,
                options: OutputOptions, floor: bool, compiled: bool,
                progress: Callable[[int, int], None] | None, timings: dict[str, float],
                nets: Mapping[str, str | Path] | None = None
                ) -> tuple[SimResult, MetricsAccumulator, Envelope, dict[str, Path],
                           AdaptationMetrics]:
    t0 = time.perf_counter()
    dt = setup.loop_config.dt
    acc = MetricsAccumulator(dt, window_s=None if floor else options.mte_window_s)
    adapt = AdaptationMetrics(dt, setup.n)
    env = Envelope(setup.n, dt, PLOT_CHANNELS)
    names = (*loop.signal_names, "tau_res")
    files: dict[str, Path] = {}
    adapting = bool(setup.scenario.switch or setup.scenario.roles)  # else no adaptation block
    sinks: list[Any] = [acc] if floor else [acc, adapt if adapting else None, env]
    csvs: list[_CsvSink] = []
    writer = None
    if not floor or options.floor_signals:
        stem = f"{name}_floor" if floor else name
        files["signals"] = out / f"{stem}.h5"
        meta = {"scenario": setup.scenario.name, "controller": name, "floor": floor,
                "duration_s": setup.scenario.duration}
        writer = SignalWriter(files["signals"], names, dt, meta,
                              compression=options.compression(setup.scenario.duration))
        sinks.insert(0, writer)
    step = None if floor else options.csv_step(setup.scenario.duration)
    if step is not None:
        files["csv"], files["residual_log"] = out / f"{name}.csv", out / f"{name}_residual_log.csv"
        csvs = [_CsvSink(files["csv"], csv_header(names), step, dt,
                         lambda s: [s[k] for k in names]),
                _CsvSink(files["residual_log"], RESIDUAL_HEADER, step, dt,
                         lambda s: [s["q"], s["qd"], s["tau_res"]])]
    schedule = make_schedule(name, loop, setup, floor, nets)
    # The files are written on a worker thread while the loop computes the next block; not
    # beside an online trainer (it decides between chunks), nor into a compressed HDF5 file
    # (h5py holds the GIL while it compresses, and the loop would wait for it).
    threaded = (writer is not None and options.threaded(setup.scenario.duration)
                and options.compression(setup.scenario.duration) == "none"
                and (schedule is None or schedule.trainer is None))
    consumers = fan_out(*sinks, *csvs)
    background = ThreadSink(consumers) if threaded else None
    blocks = BlockSink(background if background is not None else consumers)
    bare = writer is None and floor     # a floor scored for its MTE: only what that needs

    def close() -> None:
        blocks.close()
        if background is not None:
            background.close()

    try:
        result = simulate(loop, setup, floor=floor, compiled=compiled, progress=progress,
                          sink=blocks, keep=False, timings=timings, schedule=schedule,
                          derived=not bare,
                          channels=MetricsAccumulator.CHANNELS if bare else None)
        close()
    except BaseException as exc:
        with contextlib.suppress(Exception):        # every chunk received goes to the file;
            close()                                 # the first error is the one raised
        if writer is not None:
            writer.close("interrupted", f"{type(exc).__name__}: {exc}", complete=False)
        raise
    finally:
        for c in csvs:
            c.close()
    if writer is not None:
        metrics = acc.result() if acc.n else {}
        writer.close(result.status, result.message, result.events, metrics)
    if "online_updates" in result.meta:
        files["updates"] = write_updates(out / f"{name}_updates.csv", result.meta["online_updates"])
        files["updates_json"] = out / f"{name}_updates.json"
        files["updates_json"].write_text(json.dumps(
            {"summary": result.meta["online"], "updates": result.meta["online_updates"]},
            indent=2))
    timings["wall_s"] = time.perf_counter() - t0
    return result, acc, env, files, adapt


def run_to_files(setup: ScenarioSetup, loops: dict[str, ClosedLoop], out: Path,
                 options: OutputOptions, compiled: bool = True,
                 progress: Callable[[str, int, int], None] | None = None,
                 nets: Mapping[str, str | Path] | None = None) -> dict[str, StreamedRun]:
    """Run each loop and its floor run on the scenario, streaming the outputs into ``out``.

    Scenarios with a plant switch or NN-ADRC roles run with their input schedules
    (:mod:`scenarios.adaptation`); an online trainer's records go to
    ``<name>_updates.csv`` and ``<name>_updates.json``.

    Returns
    -------
    dict of str to StreamedRun
        Per controller: metrics (incremental, equal to the batch metrics), MTE windows and
        their drift, the plotting envelope, the files and the wall times.
    """
    out.mkdir(parents=True, exist_ok=True)
    runs = {}
    for name, loop in loops.items():
        def report(done: int, total: int, label: str = name) -> None:
            if progress is not None:
                progress(label, done, total)

        t_run: dict[str, float] = {}
        t_floor: dict[str, float] = {}
        tc = time.perf_counter()
        if compiled:                     # build or load the loop before the clocks start
            loop.compiled_rollout(loop.pattern([setup.plant.p(), setup.nominal.to_vector(),
                                                setup.plant.k_dist()]))
        # A floor scored for its MTE alone shares nothing with its run but the compiled loop
        # (each run binds its own work arrays, and the C loop releases the GIL): it runs on a
        # second thread alongside (its run's progress is the one shown). A floor that writes
        # its signals evaluates tau_res with the model's shared work arrays, so it runs after.
        alongside = (compiled and options.threaded(setup.scenario.duration)
                     and not options.floor_signals)
        stop = threading.Event()

        def report_floor(done: int, total: int, label: str = f"{name} floor",
                         stop: threading.Event = stop, shown: bool = not alongside) -> None:
            if stop.is_set():
                raise _Stopped(f"{label}: stopped because its run stopped")
            if shown:
                report(done, total, label)

        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="floor") as pool:
            t0 = time.perf_counter()
            job = (pool.submit(_stream_one, loop, setup, out, name, options, True, compiled,
                               report_floor, t_floor, nets) if alongside else None)
            try:
                result, acc, env, files, adapt = _stream_one(loop, setup, out, name, options,
                                                             False, compiled, report, t_run,
                                                             nets)
                t1 = time.perf_counter()
                floor, floor_acc, _, floor_files, _ = (
                    job.result() if job is not None else
                    _stream_one(loop, setup, out, name, options, True, compiled, report_floor,
                                t_floor, nets))
            except BaseException:
                stop.set()                  # the floor stops at its next chunk
                raise
        t2 = time.perf_counter()
        metrics: dict[str, Any] = acc.result()
        metrics["floor_mte_deg"] = floor_acc.result()["mte_deg"]
        metrics.update(adaptation_block(setup.scenario, adapt, result.meta))
        metrics.update(monitor_block(loop.controller, result))
        metrics["status"] = result.status
        if result.message:
            metrics["message"] = result.message
        windows = acc.windows()
        metrics["mte_drift"] = window_drift(windows)
        files["mte_windows"] = out / f"{name}_mte_windows.csv"
        _write_windows(files["mte_windows"], windows)
        if "signals" in floor_files:
            files["floor_signals"] = floor_files["signals"]
        view = env.view(result.meta, result.status, result.message)
        wall = {"compile_s": t0 - tc, "run": t1 - t0, "floor": t_floor.pop("wall_s"),
                "floor_alongside": float(alongside), "floor_waited_s": t2 - t1,
                **{f"run_{k}": v for k, v in t_run.items() if k != "wall_s"},
                **{f"floor_{k}": v for k, v in t_floor.items()}}
        runs[name] = StreamedRun(name, metrics, windows, view, files, wall, result)
    return runs


def _write_windows(path: Path, windows: list[dict[str, Any]]) -> None:
    rows = [f"{w['t0_s']:.10g},{w['t1_s']:.10g},{w['samples']},"
            + ",".join(f"{w['mte_deg'][a]:.10g}" for a in AXES) for w in windows]
    path.write_text("t0_s,t1_s,samples," + ",".join(f"mte_{a}_deg" for a in AXES) + "\n"
                    + "".join(r + "\n" for r in rows))


def resources_summary(estimate: RunEstimate, runs: dict[str, StreamedRun],
                      wall_total_s: float, cpu_total_s: float | None = None) -> dict[str, Any]:
    """The resources a run used next to the estimate (``resources.json``): ``rollout_total_s``
    adds the run's and the floor's rollout times, which overlap when the floor ran alongside
    (``floor_alongside`` in ``wall_s``); ``cpu_total_s`` is the process's CPU time, all
    threads."""
    sizes = {str(p.name): p.stat().st_size for run in runs.values() for p in run.files.values()
             if p.exists()}
    rollout = sum(run.wall_s.get("run_rollout_s", 0.0) + run.wall_s.get("floor_rollout_s", 0.0)
                  for run in runs.values())
    return {"estimate": asdict(estimate), "peak_rss_bytes": peak_rss_bytes(),
            "wall_total_s": wall_total_s, "cpu_total_s": cpu_total_s,
            "rollout_total_s": rollout,
            "wall_over_rollout": wall_total_s / rollout if rollout > 0 else None,
            "wall_s": {name: run.wall_s for name, run in runs.items()},
            "file_bytes": sizes}


def write_updates(path: Path, rows: list[dict[str, Any]]) -> Path:
    """The online trainer's update records as CSV (one row per update attempt, SI units)."""
    fields = list(rows[0]) if rows else ["index"]
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
    return path
