"""InputSchedule's rollback watch: it reads the monitor's blend in each chunk, tells the trainer
the step of the rollback and restores the weights at the next piece, before any install."""

from __future__ import annotations

import numpy as np

from scenarios.schedule import InputChange, InputSchedule


class Trainer:
    """What the schedule asks of a trainer, recording the rollbacks it is told of."""

    def __init__(self) -> None:
        self.told: list[int] = []
        self.activating_rollback = False

    def rolled_back(self, k: int) -> None:
        self.told.append(k)

    def activate(self, k: int) -> None:
        return None

    def __call__(self, start, signals) -> None:
        pass


def gate(blend: list[float]) -> dict[str, np.ndarray]:
    b = np.asarray(blend, dtype=float)
    return {"rta_gate": np.column_stack([np.ones_like(b), b])}


def test_a_rollback_is_seen_across_chunks_told_once_and_restored_before_an_install():
    calls: list[str] = []
    trainer = Trainer()
    sched = InputSchedule([InputChange(20, "w", theta=np.ones(1))], trainer,  # type: ignore
                          install=lambda p, th, rev: calls.append("install") or p + 10,
                          restore=lambda p: calls.append("restore") or p + 1)
    sched.watch(0, gate([1.0, 1.0, 0.02, 0.04]))      # new weights blending in: no rollback
    sched.watch(4, gate([0.06, 0.0, 0.0]))            # the blend drops to 0 at step 5
    sched.watch(7, gate([0.0, 0.0]))                  # and stays there: no second rollback
    assert trainer.told == [5]
    assert sched.applied == [(5, "rollback (monitor trip)")]
    # the first piece after it restores; at the change's step the restore precedes the install
    _, _, p = sched.apply(20, np.zeros(1), np.zeros(1), np.zeros(1))
    assert calls == ["restore", "install"] and p[0] == 11
    _, _, p = sched.apply(21, np.zeros(1), np.zeros(1), np.zeros(1))
    assert calls == ["restore", "install"] and p[0] == 0       # restored once only


def test_a_rollback_on_a_chunk_boundary_and_none_without_weights():
    trainer = Trainer()
    sched = InputSchedule([], trainer, install=lambda p, th, rev: p,  # type: ignore
                          restore=lambda p: p)
    sched.watch(0, gate([0.5, 1.0]))
    sched.watch(2, gate([0.0, 0.0]))                  # the first sample of a chunk
    assert trainer.told == [2]
    plain = InputSchedule([InputChange(3, "plant", p_true=np.ones(1))])
    plain.watch(0, gate([1.0, 0.0]))                  # no weights: nothing to roll back
    assert plain.applied == []
