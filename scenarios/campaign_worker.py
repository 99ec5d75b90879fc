"""The worker plugin of a campaign: each Dask worker loads the campaign's loops at its start.

Without it, a worker's first task imports the project, builds the controllers and loads the
compiled loops, and the task's arguments are unpickled (importing the project) on the worker's
event loop (``event loop unresponsive`` for seconds, heartbeats missed). :class:`LoopPreload`
does that work when the plugin is registered (and on every worker that joins later), in a
thread of the worker, so that the event loop stays responsive and the tasks find the loops
loaded (:func:`scenarios.campaign_runs.preload_loops`). The campaign travels pickled and is
unpickled in that thread too: unpickling it imports the project.

This module imports only ``distributed`` (a campaign on a cluster imports it anyway).
"""

from __future__ import annotations

import asyncio
import logging
import pickle
import time
from typing import Any

from distributed.diagnostics.plugin import WorkerPlugin

__all__ = ["LoopPreload"]

log = logging.getLogger(__name__)


def _preload(payload: bytes) -> tuple[int, float]:
    """Unpickle the campaign and load its loops; (loops loaded, seconds)."""
    t0 = time.perf_counter()
    from .campaign_runs import preload_loops

    return preload_loops(pickle.loads(payload)), time.perf_counter() - t0


class LoopPreload(WorkerPlugin):
    """Load a campaign's loops on each worker before its tasks, off the event loop.

    Parameters
    ----------
    campaign : Campaign
        The campaign whose tasks the workers will run.
    """

    def __init__(self, campaign: Any) -> None:
        self.name = f"gimbal-loops-{campaign.digest}"
        self.payload = pickle.dumps(campaign)

    async def setup(self, worker: Any) -> None:
        """Run :func:`_preload` in a thread; the event loop serves the scheduler meanwhile.

        A failure is logged and left to the tasks, whose runs record it as their error.
        """
        try:
            loops, seconds = await asyncio.get_running_loop().run_in_executor(
                None, _preload, self.payload)
        except Exception as exc:
            log.warning("worker %s: the campaign's loops were not preloaded (%s: %s); the "
                        "first task loads them", worker.address, type(exc).__name__, exc)
            return
        log.info("worker %s: %d loops loaded in %.1f s", worker.address, loops, seconds)
