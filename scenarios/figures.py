"""The figures of a ``gimbal run``, drawn in this process or split with a forked child.

Drawing is pure Python (matplotlib) and holds the GIL, so after a long run its figures
(0.8 s for a controller's four) are the one part left that uses one core of two. With
``workers = 2`` every other figure is drawn by a child process forked for the purpose (it
starts with matplotlib imported and gets its jobs' data, the min/max envelopes, through a
pipe). The files are the same either way: a figure is a
function of its data (tested byte for byte).

Importing matplotlib takes about as long as a short run itself. :class:`FigureProcess` forks
a child when a run starts: it imports matplotlib while the run goes on, then draws the run's
figures on two processes (itself and a child of its own), so that the run's process never
imports matplotlib.
"""

from __future__ import annotations

import importlib
import logging
import multiprocessing
import signal
import threading
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar, cast

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["FigureJob", "FigureProcess", "RUN_PLOTS", "draw", "draw_all", "save_all"]

log = logging.getLogger(__name__)
_T = TypeVar("_T")


@dataclass(frozen=True)
class FigureJob:
    """One figure of a run: what to draw, from what, and where to save it."""

    kind: str
    """``"torques"`` (one controller), ``"tracking"``, ``"error"`` or ``"mte_windows"``."""
    views: Mapping[str, Any]
    """Envelope view (:class:`~adaptive.results.SimResult`) per controller (``torques``: one)."""
    path: Path
    """PNG file to write."""
    metrics: Mapping[str, Any] | None = None
    """Per controller metrics (``error``: the MTE in the legend)."""
    windows: Mapping[str, Sequence[Mapping[str, Any]]] | None = None
    """Per controller MTE windows (``mte_windows``)."""
    switch_s: float | None = None
    """Time of a plant switch to mark [s] (``tracking``, ``error``)."""
    updates: Mapping[str, Sequence[float]] | None = None
    """Times new online weights act, per controller (``tracking``, ``error``)."""


def draw(job: FigureJob) -> Path:
    """Draw and save one figure (dpi 110); return its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from analysis.adaptation_report import mark_events
    from analysis.plots import plot_error, plot_torques, plot_tracking, plot_window_mte

    if job.kind == "torques":
        fig = plot_torques(next(iter(job.views.values())))
    elif job.kind == "tracking":
        fig = mark_events(plot_tracking(job.views), job.switch_s, job.updates or {})
    elif job.kind == "error":
        fig = mark_events(plot_error(job.views, metrics=job.metrics), job.switch_s,
                          job.updates or {})
    elif job.kind == "mte_windows":
        fig = plot_window_mte(job.windows or {})
    else:
        raise ValueError(f"figure kind {job.kind!r}; allowed: torques, tracking, error, "
                         "mte_windows")
    fig.savefig(job.path, dpi=110)
    plt.close(fig)
    return job.path


def _ignore_ctrl_c() -> None:
    """The child leaves a Ctrl-C to its parent, which stops it (no second traceback)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def draw_all(jobs: Sequence[FigureJob], workers: int = 1) -> list[Path]:
    """Draw every job: all here (``workers = 1``), or every other one in a forked child
    (``workers = 2``; call it with no other threads running)."""
    if workers < 2 or len(jobs) < 2:
        return [draw(job) for job in jobs]
    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("fork"),
                             initializer=_ignore_ctrl_c) as pool:
        theirs = [pool.submit(draw, job) for job in jobs[1::2]]
        mine = [draw(job) for job in jobs[0::2]]
        done = [f.result() for f in theirs]
    paths = []
    for k in range(len(jobs)):
        paths.append(mine[k // 2] if k % 2 == 0 else done[k // 2])
    return paths


def _serve(modules: tuple[str, ...], conn: Any, parents_end: Any) -> None:
    """A figure process: leave Ctrl-C to the parent, import the plotting modules, then run
    each ``(fn, args)`` received and send back ``(True, result)`` or ``(False, exception)``,
    until the parent closes its end of the pipe or ends (even by ``kill -9``)."""
    parents_end.close()     # the fork's copy: the parent's end closes only with the parent
    _ignore_ctrl_c()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot  # noqa: F401

    for name in modules:
        importlib.import_module(name)
    while True:
        try:
            fn, args = conn.recv()
        except EOFError:
            return
        try:
            reply = (True, fn(*args))
        except Exception as exc:
            reply = (False, exc)
        conn.send(reply)


#: What a figure process imports at its start, for ``gimbal run``'s figures.
RUN_PLOTS = ("analysis.plots", "analysis.adaptation_report")


class FigureProcess:
    """A child process, forked when this is made, that imports matplotlib while the caller
    works and later draws what it is given (:meth:`draw_all`, :meth:`call`).

    Forked only if this process runs no other thread (a lock held by another thread would
    stay held in the child); otherwise everything is drawn here, in the same files.
    Use it as a context manager: the child ends on exit (also one still importing, if
    nothing was drawn).

    Parameters
    ----------
    modules : tuple of str
        Modules the child imports at its start besides ``matplotlib.pyplot``.
    """

    def __init__(self, modules: tuple[str, ...] = RUN_PLOTS) -> None:
        self._child: Any = None
        self._conn: Any = None
        if threading.active_count() == 1:
            ctx = multiprocessing.get_context("fork")
            self._conn, theirs = ctx.Pipe()
            self._child = ctx.Process(target=_serve, args=(modules, theirs, self._conn),
                                      name="gimbal-figures")
            self._child.start()
            theirs.close()

    @property
    def forked(self) -> bool:
        """Whether the child was forked (else the figures are drawn in this process)."""
        return self._child is not None

    def call(self, fn: Callable[..., _T], *args: Any) -> _T:
        """``fn(*args)`` in the child (here if it was not forked); its result, or its
        exception raised here.

        Raises
        ------
        RuntimeError
            If the child ended without an answer.
        """
        if self._child is None:
            return fn(*args)
        self._conn.send((fn, args))
        try:
            ok, value = self._conn.recv()
        except EOFError:
            raise RuntimeError(f"the figure process ended (exit code {self._child.exitcode})"
                               f" while running {fn.__name__}") from None
        if not ok:
            raise value
        return cast(_T, value)

    def draw_all(self, jobs: Sequence[FigureJob]) -> list[Path]:
        """Draw every job (on two processes); return the paths, in the order of ``jobs``."""
        return self.call(draw_all, list(jobs), 2 if self.forked else 1)

    def close(self) -> None:
        """End the child: it is idle (or still importing) between calls."""
        if self._child is not None:
            self._conn.close()
            self._child.terminate()
            self._child.join()
            self._child = None

    def __enter__(self) -> FigureProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _save(figures: Sequence[tuple[Figure, Path]], dpi: float) -> None:
    """The forked child of :func:`save_all`: leave Ctrl-C to the parent, save its share."""
    _ignore_ctrl_c()
    for fig, path in figures:
        fig.savefig(path, dpi=dpi)


def save_all(figures: Sequence[tuple[Figure, Path]], dpi: float) -> None:
    """Save each figure to its path: every other one by a child forked for the purpose (if
    this process runs no other thread), the rest here. The files are the same either way.

    Saving (layout and rendering) is most of a figure's cost; the figures are made here, and
    the child gets them by the fork.
    """
    child = None
    if len(figures) > 1 and threading.active_count() == 1:
        child = multiprocessing.get_context("fork").Process(target=_save,
                                                            args=(figures[1::2], dpi))
        child.start()
    try:
        for fig, path in figures[0::2] if child is not None else figures:
            fig.savefig(path, dpi=dpi)
    finally:
        if child is not None:
            child.join()
    if child is not None and child.exitcode != 0:
        log.warning("the figure process ended with exit code %s; saving %s here",
                    child.exitcode, ", ".join(p.name for _, p in figures[1::2]))
        for fig, path in figures[1::2]:
            fig.savefig(path, dpi=dpi)
