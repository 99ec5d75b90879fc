"""Running a campaign: batches of runs as tasks on dask.distributed, or serially in-process.

:func:`run_campaign` splits the runs still missing from the results table into batches of
``batch_size`` ids (one task each, :func:`scenarios.campaign_runs.run_batch`) and either

* starts a :class:`distributed.LocalCluster` of ``workers`` single-threaded worker processes
  on 127.0.0.1 (the default),
* connects to a running cluster by the scheduler's address (``scheduler``: a cluster
  started with Dask's own ``dask scheduler`` and ``dask worker`` commands, on any machines
  that have this package and the compiled-code cache folder or a compiler), or
* runs the batches one after the other in this process (``workers = 0``), with identical
  results.

The driver writes each task's rows to the table as the task completes, so progress survives
an interruption, and a later call with the same campaign and table runs only the ids that the
table does not hold. A worker that dies mid-task has its task rerun by Dask (the scheduler's
``allowed-failures``); the table refuses a run id it already holds, so a rerun never writes a
run twice. A task that still fails (a worker killed too often) is reported with its ids as
missing, and a resumed call runs them.
"""

from __future__ import annotations

import logging
import re
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from codegen import validation as check

from .campaign import Campaign
from .campaign_results import RESULTS_FILE, ResultsTable
from .campaign_runs import RunRecord, run_batch
from .defaults import CAMPAIGN_BATCH as DEFAULT_BATCH  # runs per task

__all__ = ["run_campaign", "CampaignProgress", "CampaignOutcome", "local_client", "dask_client",
           "check_scheduler", "parse_ids", "DEFAULT_BATCH", "MAX_WORKERS"]

log = logging.getLogger(__name__)
MAX_WORKERS = 1024
_ADDRESS = re.compile(r"(?:(?:tcp|tls|ucx|ws|wss)://)?(?:\[[0-9A-Fa-f:.]+\]|[\w.-]+):\d{1,5}")
_ID_RANGE = re.compile(r"(\d+)(?:-(\d+))?")


@dataclass
class CampaignProgress:
    """What a progress callback is told after each finished task."""

    total: int
    """Runs requested."""
    skipped: int
    """Runs already in the table when the call began (resumed)."""
    done: int = 0
    """Runs recorded by this call (completed, diverged or raised)."""
    failed: int = 0
    """Of ``done``, runs that diverged or raised."""
    lost: int = 0
    """Runs of tasks that failed as a whole (reported missing, resumable)."""
    started: float = field(default_factory=time.perf_counter)
    finished: float | None = None
    """When the last task was recorded (``perf_counter``), ``None`` before the first."""

    @property
    def rate(self) -> float:
        """Runs recorded per second of this call [1/s]."""
        end = time.perf_counter() if self.finished is None else self.finished
        return self.done / max(end - self.started, 1e-9)

    def line(self) -> str:
        """One line of text: done/total, failed, rate."""
        done = self.skipped + self.done
        text = (f"{done}/{self.total} runs ({self.skipped} resumed), {self.failed} failed, "
                f"{self.rate:.2f} runs/s")
        return text + (f", {self.lost} lost" if self.lost else "")


@dataclass
class CampaignOutcome:
    """What :func:`run_campaign` did."""

    ids: list[int]
    """The run ids requested."""
    ran: list[int]
    """Ids recorded by this call, in completion order."""
    skipped: list[int]
    """Ids already in the table."""
    lost: dict[int, str]
    """Ids of tasks that failed as a whole, with the message."""
    progress: CampaignProgress
    table: Path
    notes: list[str] = field(default_factory=list)
    """What was repaired when the table was opened (e.g. an incomplete journal line)."""


@contextmanager
def local_client(workers: int) -> Iterator[Any]:
    """A ``distributed.Client`` on a fresh LocalCluster of ``workers`` single-threaded worker
    processes on 127.0.0.1 (no dashboard), closed on exit."""
    import dask
    from distributed import Client, LocalCluster

    # The nannies set MALLOC_TRIM_THRESHOLD_ in the workers, which pins glibc's mmap
    # threshold: every large numpy temporary (the synthetic base motion's) is then mapped and
    # faulted in afresh, and a run took 1.5x as long on a worker as in-process.
    with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}), \
            LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                         host="127.0.0.1", dashboard_address=None,
                         silence_logs=logging.WARNING) as cluster:
        with Client(cluster) as client:
            yield client


@contextmanager
def dask_client(workers: int, scheduler: str | None) -> Iterator[Any]:
    """A ``distributed.Client``: on a fresh local cluster of ``workers`` processes
    (:func:`local_client`), or connected to the running scheduler at ``scheduler``; closed on
    exit.

    Raises
    ------
    ParameterError
        Naming ``--scheduler`` if it cannot be reached.
    """
    if scheduler is None:
        with local_client(workers) as client:
            yield client
        return
    from distributed import Client

    try:
        client = Client(scheduler, timeout="20s")
    except (OSError, TimeoutError) as exc:
        raise check.ParameterError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
    with client:
        yield client


def _batches(ids: list[int], size: int) -> list[list[int]]:
    return [ids[k:k + size] for k in range(0, len(ids), size)]


def check_scheduler(address: str) -> str:
    """A Dask scheduler address: ``[tcp|tls|ucx|ws|wss]://HOST:PORT`` or ``HOST:PORT``.

    Raises
    ------
    ParameterError
        Naming ``--scheduler`` and the expected form.
    """
    if not _ADDRESS.fullmatch(address):
        raise check.ParameterError(
            f"--scheduler {address!r}: not a scheduler address; expected tcp://HOST:PORT "
            "(e.g. tcp://10.0.0.5:8786, as `dask scheduler` prints it)")
    return address


def parse_ids(text: str, runs: int) -> list[int]:
    """Run ids from ``--ids`` text such as ``3,7,10-12`` (sorted, each once), each in
    ``[0, runs)``.

    Raises
    ------
    ParameterError
        Naming ``--ids``, the bad part and the campaign's run range.
    """
    ids: set[int] = set()
    for part in text.split(","):
        m = _ID_RANGE.fullmatch(part.strip())
        if m is None:
            raise check.ParameterError(f"--ids {text!r}: {part.strip()!r} is not a run id or "
                                       "a range a-b (e.g. --ids 3,7,10-12)")
        lo, hi = int(m[1]), int(m[2] if m[2] is not None else m[1])
        if lo > hi or hi >= runs:
            raise check.ParameterError(f"--ids {text!r}: {part.strip()!r} is outside the "
                                       f"campaign's runs 0-{runs - 1}")
        ids.update(range(lo, hi + 1))
    return sorted(ids)


def _preflight(campaign: Campaign) -> None:
    """Build every controller on the nominal base scenario: a net that cannot be loaded or a
    table that refuses the controller fails the campaign here, not in every run."""
    from .runner import make_controller, setup_scenario

    setup = setup_scenario(campaign.scenarios[campaign.base])
    # with scenario_nets, nn_adrc's net is a scenario's own (the base's, else the first)
    own = next(iter(campaign.scenario_nets.values()), (campaign.weights,))[0]
    weights = campaign.scenario_nets.get(campaign.base, (own,))[0]
    for name in campaign.controllers:
        try:
            make_controller(name, setup, weights if name == "nn_adrc" else campaign.weights,
                            nets=campaign.nets)
        except (ValueError, FileNotFoundError) as exc:
            raise check.ParameterError(f"{campaign.path.name}: controller {name} cannot be "
                                       f"built on the base scenario: {exc}") from None


def run_campaign(campaign: Campaign, out: Path, *, runs: int | None = None,
                 ids: list[int] | None = None, workers: int = 2,
                 scheduler: str | None = None, client: Any = None,
                 batch_size: int = DEFAULT_BATCH, retry_errors: bool = True,
                 progress: Callable[[CampaignProgress], None] | None = None,
                 preload: bool = True) -> CampaignOutcome:
    """Run the campaign's first ``runs`` ids (default: the file's count), or ``ids``, into
    ``out``.

    Parameters
    ----------
    campaign : Campaign
    out : Path
        Folder of the results table (``results.h5``, created with the folder if missing);
        runs it already holds are skipped.
    runs : int, optional
        Run ids ``0 .. runs-1`` (default ``campaign.runs``).
    ids : list of int, optional
        These run ids instead, each in ``[0, runs)`` (checked as :func:`parse_ids` checks
        ``--ids``; a repeated id runs once).
    workers : int
        Worker processes of the local cluster; 0 runs serially in this process.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``) instead of a local cluster.
    client : distributed.Client, optional
        An existing client to submit to (tests, notebooks); neither closed nor restarted.
    batch_size : int
        Runs per task.
    retry_errors : bool
        Run again the ids whose row is an ``error`` (default); ``False`` keeps those rows.
    progress : callable, optional
        Called with the :class:`CampaignProgress` after every task.
    preload : bool
        On a cluster, each worker loads the campaign's loops before its first task, in a
        thread (:class:`scenarios.campaign_worker.LoopPreload`; default); ``False`` leaves it
        to the first task. The results are the same.

    Raises
    ------
    ParameterError
        On a bad option (named), a table of another campaign in ``out``, or a controller
        that cannot be built on the base scenario (e.g. no trained net).
    KeyboardInterrupt
        After the rows recorded so far are compacted into the table (``outcome`` is then
        lost; the table holds them).
    """
    n = check.integer(runs if runs is not None else campaign.runs, "--runs", 1,
                      10_000_000)
    check.integer(workers, "--workers", 0, MAX_WORKERS)
    check.integer(batch_size, "--batch-size", 1, 100_000)
    if scheduler is not None:
        check_scheduler(scheduler)
    requested = (list(range(n)) if ids is None else
                 parse_ids(",".join(str(i) for i in ids), n))     # checked as --ids is
    _preflight(campaign)
    Path(out).mkdir(parents=True, exist_ok=True)
    with ResultsTable(Path(out) / RESULTS_FILE, campaign) as table:
        final = table.done if retry_errors else table.done | table.errors
        skipped = [i for i in requested if i in final]
        todo = [i for i in requested if i not in final]
        state = CampaignProgress(total=len(requested), skipped=len(skipped))
        outcome = CampaignOutcome(requested, [], skipped, {}, state, table.path, table.notes)

        def record(records: list[RunRecord]) -> None:
            written = table.append(records)
            outcome.ran += [r.run_id for r in written]
            state.done += len(written)
            state.failed += sum(r.status != "ok" for r in written)
            state.finished = time.perf_counter()
            if progress is not None:
                progress(state)

        batches = _batches(todo, batch_size)
        try:
            if client is None and scheduler is None and workers == 0:
                for batch in batches:
                    record(run_batch(campaign, batch))
            elif client is not None:
                _distribute(client, campaign, batches, record, outcome, preload)
            elif batches:                       # no cluster started for nothing to run
                with dask_client(workers, scheduler) as new_client:
                    _distribute(new_client, campaign, batches, record, outcome, preload)
        finally:
            table.compact()
    return outcome


def _distribute(client: Any, campaign: Campaign, batches: list[list[int]],
                record: Callable[[list[RunRecord]], None], outcome: CampaignOutcome,
                preload: bool) -> None:
    """Submit one task per batch and record each as it completes (after the workers loaded
    the loops, with ``preload``)."""
    from distributed import as_completed

    plugin = None
    if preload:
        from .campaign_worker import LoopPreload

        plugin = LoopPreload(campaign)
        client.register_plugin(plugin)
    futures = {client.submit(run_batch, campaign, batch, pure=False,
                             key=f"gimbal-campaign-{campaign.digest}-{batch[0]}-{batch[-1]}"
                             f"-{time.time_ns()}"): batch for batch in batches}
    try:
        for future in as_completed(futures):
            try:
                records = future.result()
            except Exception as exc:   # e.g. KilledWorker: its runs stay missing, resumable
                batch = futures[future]
                message = f"{type(exc).__name__}: {exc}"
                log.error("task of runs %d..%d failed: %s", batch[0], batch[-1], message)
                outcome.lost.update({i: message for i in batch})
                outcome.progress.lost += len(batch)
                continue
            record(records)
    finally:
        client.cancel(list(futures))
        if plugin is not None:  # workers that join the cluster later need not load these
            client.unregister_worker_plugin(plugin.name)
