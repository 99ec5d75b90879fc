"""Rollout inputs that change during a run: plant switches, weight switches, the online trainer.

The compiled loop takes the true-plant parameters ``p_true``, the Eq. 7 coefficients
``k_dist`` and the controller parameter vector ``p_ctrl`` as inputs of each chunk
(:meth:`adaptive.loop.ClosedLoop.run`), so a change of any of them at step ``k`` is a new value
from the chunk that starts at ``k`` on: :func:`scenarios.runner.simulate` splits its chunks at
the change times. An :class:`InputSchedule` holds

- fixed changes known before the run (:class:`InputChange`): Example 2's plant switch at
  ``t = 3 s`` (``example2_switch``), the paper's switch to an offline-retrained net
  (``nn_adrc_offline``);
- optionally an :class:`~adaptive.nn.OnlineTrainer`, whose accepted updates take effect at
  steps it decides while the run goes (the decision step plus its latency). With a trainer the
  run stops at every chunk boundary, where the trainer decides, so that no activation is
  passed over.

The network weights are part of NN-ADRC's ``p_ctrl``; the schedule writes them with the
controller's :meth:`~adaptive.controllers.NnAdrcController.install_weights`, which keeps the
acting ones beside them so that the monitor blends the new ones in. When the monitor rolls new
weights back in the loop (a trip soon after they arrived: ``rta_gate``'s blend drops to 0),
the schedule sees it in the chunk's signals, records it, tells the trainer, and restores the
previous weights in ``p_ctrl`` at the next piece
(:meth:`~adaptive.controllers.NnAdrcController.restore_weights`), before any new install.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:                       # torch: imported only by runs with a trainer
    from adaptive.nn import OnlineTrainer

__all__ = ["InputChange", "InputSchedule"]


@dataclass(frozen=True)
class InputChange:
    """New rollout inputs from step ``step`` on (None: unchanged)."""

    step: int
    label: str
    """What changes, for the record and the plots (e.g. ``"plant switch"``)."""
    p_true: NDArray[np.float64] | None = None
    k_dist: NDArray[np.float64] | None = None
    theta: NDArray[np.float64] | None = None
    """New network parameters (written into ``p_ctrl`` by the schedule's ``install``)."""


class InputSchedule:
    """Changes of ``p_true``, ``k_dist`` and the network part of ``p_ctrl`` over a run.

    Parameters
    ----------
    changes : list of InputChange
        Fixed changes (any order).
    trainer : OnlineTrainer, optional
        The online trainer; it also receives the measured channels of every chunk
        (:meth:`sink`).
    install : callable, optional
        ``install(p_ctrl, theta, revertible) -> p_ctrl`` with new network parameters (needed
        for weight changes; :meth:`adaptive.controllers.NnAdrcController.install_weights`).
    restore : callable, optional
        ``restore(p_ctrl) -> p_ctrl`` after an in-loop rollback
        (:meth:`adaptive.controllers.NnAdrcController.restore_weights`; needed with
        ``install``).
    floor : bool
        A floor run: ``k_dist`` changes are ignored (it stays zero) and no trainer runs.

    Attributes
    ----------
    applied : list of (int, str)
        Step and label of every change applied, in order (for the record and the plots).
    """

    def __init__(self, changes: list[InputChange], trainer: OnlineTrainer | None = None,
                 install: Callable[[NDArray[np.float64], NDArray[np.float64], bool],
                                   NDArray[np.float64]] | None = None,
                 floor: bool = False,
                 restore: Callable[[NDArray[np.float64]], NDArray[np.float64]] | None = None
                 ) -> None:
        if any(c.theta is not None for c in changes) or trainer is not None:
            if install is None or restore is None:
                raise ValueError("weight changes need install and restore (how the weights "
                                 "enter p_ctrl)")
        self.changes = sorted(changes, key=lambda c: c.step)
        self.trainer = None if floor else trainer
        self.install = install
        self.restore = restore
        self.floor = floor
        self.applied: list[tuple[int, str]] = []
        self._blend_last = 1.0
        self._restore_due = False

    def horizon(self, k: int, chunk: int, end: int) -> int:
        """The end of the next piece of run from step ``k``: the next change, or the next chunk
        boundary if a trainer decides there, at most ``end``."""
        nxt = [end] + [c.step for c in self.changes if c.step > k]
        if self.trainer is not None:
            nxt.append((k // chunk + 1) * chunk)
            act = self.trainer.next_activation(k)
            if act is not None:
                nxt.append(act)
        return min(nxt)

    def apply(self, k: int, p_true: NDArray[np.float64], k_dist: NDArray[np.float64],
              p_ctrl: NDArray[np.float64]
              ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The inputs in effect from step ``k`` on, given those before it."""
        if self._restore_due:
            assert self.restore is not None                  # a rollback needs weights
            p_ctrl = self.restore(p_ctrl)
            self._restore_due = False
        for c in self.changes:
            if c.step != k:
                continue
            if c.p_true is not None:
                p_true = np.asarray(c.p_true, dtype=float)
            if c.k_dist is not None and not self.floor:
                k_dist = np.asarray(c.k_dist, dtype=float)
            if c.theta is not None:
                p_ctrl = self._with_theta(p_ctrl, c.theta)
            self.applied.append((k, c.label))
        if self.trainer is not None:
            theta = self.trainer.activate(k)
            if theta is not None:
                p_ctrl = self._with_theta(p_ctrl, theta,
                                          revertible=not self.trainer.activating_rollback)
                self.applied.append((k, f"online update {self.trainer.activations[-1][1]}"))
        return p_true, k_dist, p_ctrl

    def _with_theta(self, p_ctrl: NDArray[np.float64], theta: NDArray[np.float64],
                    revertible: bool = True) -> NDArray[np.float64]:
        assert self.install is not None                  # checked in __init__
        return self.install(p_ctrl, theta, revertible)

    def watch(self, start: int, signals: dict[str, NDArray[np.float64]]) -> None:
        """Look for an in-loop rollback in a chunk (``rta_gate``'s blend dropping to 0)."""
        gate = signals.get("rta_gate")
        if gate is None or self.install is None or len(gate) == 0:
            return
        blend = gate[:, 1]
        before = np.concatenate([[self._blend_last], blend[:-1]])
        hits = np.flatnonzero((blend == 0.0) & (before > 0.0))
        self._blend_last = float(blend[-1])
        if hits.size:
            k = start + int(hits[0])
            self.applied.append((k, "rollback (monitor trip)"))
            self._restore_due = True
            if self.trainer is not None:
                self.trainer.rolled_back(k)

    def sink(self) -> Callable[[int, dict[str, NDArray[np.float64]]], None] | None:
        """The schedule's chunk sink: the rollback watch (:meth:`watch`) and the trainer, which
        is passed the measured signals only (:data:`adaptive.nn.TRAINER_SIGNALS`; no
        simulator truth); None if neither has anything to do."""
        trainer = self.trainer
        if trainer is None and self.install is None:
            return None
        names: tuple[str, ...] = ()
        if trainer is not None:
            from adaptive.nn import TRAINER_SIGNALS
            names = TRAINER_SIGNALS

        def measured(start: int, signals: dict[str, NDArray[np.float64]]) -> None:
            self.watch(start, signals)
            if trainer is not None:
                trainer(start, {n: signals[n] for n in names})

        return measured
