"""The online trainer's decisions on scripted chunks, each one derived by hand from its rules.

The nets are constant (a one-unit MLP with zero weights outputs its ``y_mean``), the needed
compensation ``T`` is piecewise constant per axis and the estimator noise is a square wave of
+-SIGMA on the decimated samples, so every number the trainer compares is a small dyadic
fraction: the detector's statistic, its alarms and change points, the held-out errors and the
probation's tracking-error ratios follow from the documented rules by hand (the comments), with
no rounding to shift a decision. The fit is scripted: it returns the next net of a list and
records the data it was given.

Rules used (``adaptive/nn/online.py``, ``adaptive/nn/detector.py``): the detector calibrates
on the first ``calib_samples`` decimated residuals ``e = u_applied - rdd_hat`` after each
activation (and at the start), then runs ``S = max(0, S + g - drift)`` with
``g = mean_axes(((e - m) / s)^2) - 1``, alarms at ``S > threshold`` and restarts ``S`` at 0;
the change point is the last sample with ``S = 0``. At each chunk end an update starts if none
is pending or on probation and the schedule is due or an alarm came, with the window from
``max(kd - window, change point)`` if it spans ``min_window_s``; the newest
``holdout_fraction`` is held out; accepted if ``max |output| <= output_bound`` and held-out
MSE ``< (1 - accept_margin)`` times the running net's; it acts ``latency_steps`` later; then
for ``probation_s`` the mean ``|ref - q|`` per axis is compared with the span before: if
either axis is worse by more than ``rollback_margin`` the previous net returns after the
latency.
"""

from __future__ import annotations

from collections.abc import Callable
from types import SimpleNamespace

import numpy as np
import pytest

from adaptive.nn import DetectorConfig, MlpCompensator, MlpLayout, OnlineConfig, OnlineTrainer

DT = 1e-3
CHUNK = 500
SIGMA = 0.25
SPIKE_K = 3500                  # the one step at which the input r_a is 1 (0 elsewhere)
LAYOUT = MlpLayout(n_in=6, hidden=(1,), n_out=2)


def net(out_a: float, out_e: float, spike: float = 0.0) -> MlpCompensator:
    """Outputs (out_a, out_e + spike * relu(r_a)) [rad/s^2]."""
    theta = np.zeros(LAYOUT.size)
    theta[LAYOUT.block("x_std")] = 1.0
    theta[LAYOUT.block("y_mean")] = [out_a, out_e]
    theta[LAYOUT.block("y_std")] = 1.0
    theta[LAYOUT.block("W1")] = [1.0, 0, 0, 0, 0, 0]
    theta[LAYOUT.block("W2")] = [0.0, spike]
    return MlpCompensator.from_flat(LAYOUT, theta)


def inputs(k: np.ndarray) -> np.ndarray:
    X = np.zeros((len(k), 6))
    X[k == SPIKE_K, 0] = 1.0
    return X


def noise(k: np.ndarray) -> np.ndarray:
    """+SIGMA on even decimated samples (k // 10 even), -SIGMA on odd ones, both axes."""
    return SIGMA * np.where((k // 10) % 2 == 0, 1.0, -1.0)[:, None] * np.ones(2)


def config(**changes: object) -> OnlineConfig:
    base = dict(window_s=2.0, min_window_s=0.5, holdout_fraction=0.2, val_fraction=0.0,
                decimation=10, period_s=0.0, latency_steps=200, max_iter=5, mu=1e-3,
                prior_weight=1e-3, accept_margin=0.2, output_bound=5.0, timeout_s=600.0,
                settle_s=0.0, seed=0, probation_s=0.5, rollback_margin=0.1, trainable="all",
                detector=DetectorConfig(drift=0.5, threshold=16.0, calib_samples=50))
    return OnlineConfig(**{**base, **changes})


class Script:
    """A plant ``T(k)``, tracking errors per running net, and the nets the fit returns."""

    def __init__(self, T: Callable[[np.ndarray], np.ndarray],
                 err: dict[str, tuple[float, float]], nets: dict[str, MlpCompensator],
                 returns: list[str]) -> None:
        self.T, self.err, self.nets = T, err, nets
        self.returns = list(returns)
        self.calls: list[tuple[np.ndarray, np.ndarray, str]] = []
        self.encoder: Callable[[np.ndarray], np.ndarray] = lambda k: inputs(k)[:, 0:2]

    def name(self, model: MlpCompensator | None) -> str:
        return next(n for n, m in self.nets.items() if m is model)

    def fit(self, X, Y, cfg, seed, callback, init):
        self.calls.append((X.copy(), Y.copy(), self.name(init)))
        return (self.nets[self.returns.pop(0)],
                SimpleNamespace(train_loss=np.array([1.0, 0.5]), best_iteration=1))

    def chunk(self, trainer: OnlineTrainer, start: int, m: int) -> dict[str, np.ndarray]:
        k = np.arange(start, start + m)
        X = inputs(k)
        du = trainer.model_.predict(X)
        err = np.broadcast_to(self.err[self.name(trainer.model_)], (m, 2))
        y = self.encoder(k)
        return {"r_hat": X[:, 0:2], "rd_hat": X[:, 2:4], "rdd_hat": X[:, 4:6], "y": y,
                "ref": y + err, "du_nn": du,
                "u_applied": self.T(k) + noise(k) + X[:, 4:6] - du}

    def run(self, trainer: OnlineTrainer, n_steps: int) -> list[tuple[int, int, int | None, str]]:
        """Feed chunks as the runner does (split where pending weights act); after each one
        (and its activation, if any): (step, records, pending activation step, running net)."""
        k, seen = 0, []
        while k < n_steps:
            end = (k // CHUNK + 1) * CHUNK
            nxt = trainer.next_activation(k)
            end = min(end, nxt) if nxt is not None else end
            trainer(k, self.chunk(trainer, k, end - k))
            k = end
            trainer.activate(k)
            pending = trainer.pending[0] if trainer.pending is not None else None
            seen.append((k, len(trainer.records), pending, self.name(trainer.model_)))
        return seen

    def holdout_mse(self, name: str, k0: int, kd: int, fraction: float) -> float:
        """Held-out MSE of a net (y_std = 1) over the newest ``fraction`` of a window."""
        k = np.arange(k0, kd, 10)
        k = k[-max(1, round(fraction * len(k))):]
        return float(np.mean((self.T(k) + noise(k) - self.nets[name].predict(inputs(k))) ** 2))


def steps(*pairs: tuple[int, int]) -> list[int]:
    return [k for lo, hi in pairs for k in range(lo, hi, CHUNK)]


def check_records(trainer: OnlineTrainer, script: Script, expected: list[dict]) -> None:
    assert len(trainer.records) == len(expected)
    for rec, want in zip(trainer.records, expected, strict=True):
        for key, value in want.items():
            got = getattr(rec, key)
            if isinstance(value, float):
                assert got == pytest.approx(value, rel=1e-12, abs=1e-12), (rec.index, key)
            elif key == "reason":
                assert value in got, (rec.index, got)
            else:
                assert got == value, (rec.index, key, got)


def test_detect_wait_train_reject_accept_rollback_and_rearm() -> None:
    def T(k: np.ndarray) -> np.ndarray:
        # T0 = (1, -1) (what N0 outputs), from 3250 T1 = (2, -1), from 7250 T2 = (2, 0).
        return np.column_stack([np.where(k < 3250, 1.0, 2.0), np.where(k < 7250, -1.0, 0.0)])

    nets = {"N0": net(1.0, -1.0), "M": net(1.0625, -1.0), "D": net(2.0, -1.0, spike=-10.0),
            "B": net(2.0, -1.0), "C": net(2.0, 0.0)}
    # Tracking error |ref - q| per axis while each net runs: B better in azimuth but 30 %
    # worse in elevation (rolled back); C 5 % worse in elevation (within the 10 % margin).
    err = {"N0": (1e-3, 1e-3), "B": (0.8e-3, 1.3e-3), "C": (0.9e-3, 1.05e-3)}
    script = Script(T, err, nets, ["M", "D", "B", "C"])
    trainer = OnlineTrainer(config(), DT, nets["N0"], fit=script.fit)
    seen = script.run(trainer, 10_000)

    # Decisions at every chunk end. Calibration on 0..490 (residual +-SIGMA: m = 0, s = SIGMA,
    # g = 0): no alarm, no schedule, nothing until the change at 3250. Then the azimuth residual
    # is 1 +- SIGMA = (4 +- 1) s, g = ((4 +- 1)^2 + 1) / 2 - 1 = 12 or 4: from 3250 (odd, g = 4)
    # S = 3.5, 15, 18.5 > 16: alarm at 3270, change point 3240 (the last S = 0). kd = 3500: the
    # window [3240, 3500) spans 260 < 500 steps: wait. kd = 4000: update 0 on [3240, 4000).
    # The alarms go on (g = 12, 4, 12: one every 30 steps) while N0 runs: updates 1 (4500) and
    # 2 (5000); 2 is accepted and acts at 5200 (latency 200); its probation [5200, 5700) ends
    # by the chunk end 6000: rollback, N0 back at 6200. The detector recalibrates at 6200 on
    # N0's residual (m = (1, 0)); T2 at 7250 gives the elevation the same g pattern: alarm at
    # 7270, change point 7240 (the window's start moves again: re-armed), kd = 7500 waits
    # (260 steps), update 4 at 8000 on [7240, 8000), accepted, acts at 8200, passes its
    # probation at 9000 (5 % < 10 %); C matches T2, so no alarm after its calibration.
    expected = ([(k, 0, None, "N0") for k in steps((500, 3501))]
                + [(4000, 1, None, "N0"), (4500, 2, None, "N0"), (5000, 3, 5200, "N0"),
                   (5200, 3, None, "B"), (5500, 3, None, "B"), (6000, 4, 6200, "B"),
                   (6200, 4, None, "N0")]
                + [(k, 4, None, "N0") for k in steps((6500, 7501))]
                + [(8000, 5, 8200, "N0"), (8200, 5, None, "C")]
                + [(k, 5, None, "C") for k in steps((8500, 10_001))])
    assert seen == expected

    # The alarms: every 30 steps while N0 runs against a changed T and is calibrated
    # (including 3990 and 4500, an alarm on a chunk's last sample and one on the next chunk's
    # first, which needs the statistic restarted at 0 across the boundary).
    assert trainer.detector.alarms_ == [*range(3270, 5200, 30), *range(7270, 8200, 30)]
    assert trainer.activations == [(5200, 2), (6200, 3), (8200, 4)]

    # The data of each update: from the change point, every 10th step up to the decision,
    # the oldest 80 % trained on (the newest 20 % held out), target u_applied + du_nn - rdd.
    windows = [(3240, 4000), (3240, 4500), (3240, 5000), (7240, 8000)]
    assert [c[2] for c in script.calls] == ["N0"] * 4        # the running net is the init
    for (X, Y, _), (k0, kd) in zip(script.calls, windows, strict=True):
        k = np.arange(k0, kd, 10)
        k = k[:len(k) - round(0.2 * len(k))]
        np.testing.assert_array_equal(X, inputs(k))
        np.testing.assert_allclose(Y, T(k) + noise(k), rtol=0, atol=1e-12)

    # Held-out errors (derived independently above) and the acceptance rule with its margin:
    # update 0 lowers the error by 10 %, less than the 20 % margin: rejected; update 1 would
    # pass (it equals B on the held-out part) but reaches |-11| > 5 at the spike: rejected;
    # B and C: accepted.
    hold = {i: (script.holdout_mse("N0", k0, kd, 0.2), script.holdout_mse(n, k0, kd, 0.2))
            for i, ((k0, kd), n) in enumerate(zip(windows, ["M", "D", "B", "C"], strict=True))}
    old0, new0 = hold[0]
    assert 0.8 * old0 < new0 < 0.95 * old0                    # inside the margin: the case
    assert hold[1][1] < 0.2 * hold[1][0]
    upd = dict(trigger="detector", iterations=1, train_loss_start=1.0, train_loss_end=0.5)
    check_records(trainer, script, [
        {**upd, "index": 0, "t_data_end_s": 4.0, "window_start_s": 3.24, "n_train": 61,
         "n_holdout": 15, "holdout_loss_old": old0, "holdout_loss_new": new0,
         "max_abs_output": 1.0625, "status": "rejected", "t_active_s": None,
         "reason": "held-out error not lowered"},
        {**upd, "index": 1, "t_data_end_s": 4.5, "window_start_s": 3.24, "n_train": 101,
         "n_holdout": 25, "holdout_loss_old": hold[1][0], "holdout_loss_new": hold[1][1],
         "max_abs_output": 11.0, "status": "rejected", "t_active_s": None,
         "reason": "exceeds the bound 5"},
        {**upd, "index": 2, "t_data_end_s": 5.0, "window_start_s": 3.24, "n_train": 141,
         "n_holdout": 35, "holdout_loss_old": hold[2][0], "holdout_loss_new": SIGMA**2,
         "max_abs_output": 2.0, "status": "accepted", "t_active_s": 5.2},
        {"index": 3, "trigger": "probation of update 2", "t_data_end_s": 6.0,
         "window_start_s": 5.2, "status": "rolled back", "t_active_s": 6.2,
         "reason": "tracking error 30 % above the 0.5 s before it acted"},
        {**upd, "index": 4, "t_data_end_s": 8.0, "window_start_s": 7.24, "n_train": 61,
         "n_holdout": 15, "holdout_loss_old": hold[3][0], "holdout_loss_new": SIGMA**2,
         "max_abs_output": 2.0, "status": "accepted", "t_active_s": 8.2},
    ])
    s = trainer.summary()
    assert (s["updates"], s["accepted"], s["rejected"], s["rolled_back"], s["failed"]) == (
        5, 2, 2, 1, 0)


def test_schedule_waits_for_probation_and_rolls_back_on_either_axis() -> None:
    def T(k: np.ndarray) -> np.ndarray:
        return np.column_stack([np.full(len(k), 2.0), np.full(len(k), -1.0)])

    nets = {"N0": net(1.0, -1.0), "B": net(2.0, -1.0), "M": net(1.0625, -1.0),
            "B2": net(2.0, -1.0)}
    # B: 50 % worse in azimuth, better in elevation: rolled back. B2: 5 % better on both.
    err = {"N0": (1e-3, 1e-3), "B": (1.5e-3, 0.5e-3), "B2": (0.95e-3, 0.95e-3)}
    script = Script(T, err, nets, ["B", "M", "B2", "M"])
    trainer = OnlineTrainer(config(period_s=1.0, probation_s=1.0), DT, nets["N0"],
                            fit=script.fit)
    seen = script.run(trainer, 6000)
    # The residual of N0 is constant from the start, so the detector (calibrated on it) stays
    # silent and only the schedule (kd - last decision >= 1000 steps) triggers. 1000: update
    # 0 on [0, 1000), accepted, acts at 1200, probation [1200, 2200): the schedule is due at
    # 2000 but waits; at 2500 the probation ends with azimuth 50 % worse: rollback (a
    # decision), N0 back at 2700 with no probation of its own; 3500: update 2 on [1500, 3500),
    # rejected (10 % < 20 %); 4500: update 3 on [2500, 4500), accepted, acts at 4700, the
    # schedule due at 5500 waits; 6000: the probation passes (-5 %) and update 4 follows at
    # once on [4000, 6000), rejected (worse than B2, which matches T).
    assert seen == [(500, 0, None, "N0"), (1000, 1, 1200, "N0"), (1200, 1, None, "B"),
                    (1500, 1, None, "B"), (2000, 1, None, "B"), (2500, 2, 2700, "B"),
                    (2700, 2, None, "N0"), (3000, 2, None, "N0"), (3500, 3, None, "N0"),
                    (4000, 3, None, "N0"), (4500, 4, 4700, "N0"), (4700, 4, None, "B2"),
                    (5000, 4, None, "B2"), (5500, 4, None, "B2"), (6000, 5, None, "B2")]
    assert trainer.detector.alarms_ == []
    assert trainer.activations == [(1200, 0), (2700, 1), (4700, 3)]
    assert [c[2] for c in script.calls] == ["N0", "N0", "N0", "B2"]
    sch = {"trigger": "schedule"}
    check_records(trainer, script, [
        {**sch, "index": 0, "t_data_end_s": 1.0, "window_start_s": 0.0, "n_train": 80,
         "n_holdout": 20, "status": "accepted", "t_active_s": 1.2},
        {"index": 1, "trigger": "probation of update 0", "t_data_end_s": 2.5,
         "window_start_s": 1.2, "status": "rolled back", "t_active_s": 2.7,
         "reason": "tracking error 50 % above the 1 s before it acted"},
        {**sch, "index": 2, "t_data_end_s": 3.5, "window_start_s": 1.5, "n_train": 160,
         "n_holdout": 40, "status": "rejected", "t_active_s": None,
         "holdout_loss_new": script.holdout_mse("M", 1500, 3500, 0.2),
         "holdout_loss_old": script.holdout_mse("N0", 1500, 3500, 0.2)},
        {**sch, "index": 3, "t_data_end_s": 4.5, "window_start_s": 2.5, "status": "accepted",
         "t_active_s": 4.7},
        {**sch, "index": 4, "t_data_end_s": 6.0, "window_start_s": 4.0, "status": "rejected",
         "holdout_loss_old": SIGMA**2},
    ])


def test_one_alarm_triggers_one_update() -> None:
    def T(k: np.ndarray) -> np.ndarray:
        # N0 matches T except for 3250..3279: three samples (g = 4, 12, 4 -> S = 18.5 > 16)
        # raise one alarm at 3270; the statistic restarts and stays at 0 after.
        return np.column_stack([np.where((k >= 3250) & (k < 3280), 2.0, 1.0),
                                np.full(len(k), -1.0)])

    nets = {"N0": net(1.0, -1.0), "M": net(1.0625, -1.0)}
    script = Script(T, {"N0": (1e-3, 1e-3)}, nets, ["M"])
    trainer = OnlineTrainer(config(), DT, nets["N0"], fit=script.fit)
    seen = script.run(trainer, 6000)
    assert trainer.detector.alarms_ == [3270]
    # kd = 3500 waits (window [3240, 3500) too short), 4000 updates (rejected: worse than N0),
    # and the alarm, used up, triggers nothing more.
    assert seen == ([(k, 0, None, "N0") for k in steps((500, 3501))]
                    + [(k, 1, None, "N0") for k in steps((4000, 6001))])
    check_records(trainer, script, [{"trigger": "detector", "t_data_end_s": 4.0,
                                     "window_start_s": 3.24, "status": "rejected"}])


def test_smoother_runs_over_the_window_and_its_start_up_margin() -> None:
    nets = {"N0": net(1.0, -1.0), "M": net(1.0625, -1.0)}
    script = Script(lambda k: np.tile([2.0, -1.0], (len(k), 1)), {"N0": (1e-3, 1e-3)}, nets,
                    ["M"])
    script.encoder = lambda k: 1e-6 * np.column_stack([k, 2 * k])     # encodes the step
    seen: list[np.ndarray] = []

    def smoother(y: np.ndarray) -> np.ndarray:
        seen.append(y.copy())
        return y - y[0]                      # depends on where its data starts

    trainer = OnlineTrainer(config(period_s=2.5), DT, nets["N0"], smoother=smoother,
                            fit=script.fit)
    script.run(trainer, 2500)
    # The update at 2500 learns from [500, 2500) (window 2 s); the smoother gets 0.5 s more
    # before it (SMOOTHER_MARGIN_S), so it starts at step 0: rdd(k) = y(k) - y(0).
    assert len(seen) == 1 and len(seen[0]) == 2500
    np.testing.assert_array_equal(seen[0], script.encoder(np.arange(2500)))
    k = np.arange(500, 2500, 10)[:160]
    X, Y, _ = script.calls[0]
    np.testing.assert_allclose(Y, np.array([2.0, -1.0]) + noise(k) - script.encoder(k),
                               rtol=0, atol=1e-12)


def test_samples_at_the_output_bound_count_both_signs() -> None:
    trainer = OnlineTrainer(config(output_bound=5.0), DT, net(1.0, -1.0))
    m = 400
    du = np.zeros((m, 2))
    du[:7, 0] = 5.0                      # clipped at +bound
    du[10:23, 1] = -5.0                  # clipped at -bound
    du[30:40, 0] = 4.9                   # inside
    zeros = np.zeros((m, 2))
    trainer(0, {"r_hat": zeros, "rd_hat": zeros, "rdd_hat": zeros, "y": zeros, "ref": zeros,
                "du_nn": du, "u_applied": noise(np.arange(m)) - du})
    assert trainer.summary()["samples_at_output_bound"] == 7 + 13


def test_a_monitor_rollback_acts_at_once_and_ends_the_probation() -> None:
    def T(k: np.ndarray) -> np.ndarray:
        return np.column_stack([np.full(len(k), 2.0), np.full(len(k), -1.0)])

    nets = {"N0": net(1.0, -1.0), "B": net(2.0, -1.0), "M": net(1.0625, -1.0)}
    # B's tracking error would pass its probation: only the monitor rolls it back
    err = {"N0": (1e-3, 1e-3), "B": (0.9e-3, 0.9e-3)}
    script = Script(T, err, nets, ["B", "M"])
    trainer = OnlineTrainer(config(period_s=1.0, probation_s=1.0), DT, nets["N0"],
                            fit=script.fit)
    k, seen = 0, []
    while k < 3000:
        end = min((k // CHUNK + 1) * CHUNK, trainer.next_activation(k) or 10**9)
        if k <= 1400 < end:
            trainer.rolled_back(1400)        # the schedule saw rta_gate's blend drop at 1400
        trainer(k, script.chunk(trainer, k, end - k))
        k = end
        trainer.activate(k)
        seen.append((k, len(trainer.records), script.name(trainer.model_)))
    # 1000: update 0 accepted, B acts at 1200 (on probation until 2200); at 1400 the monitor
    # rolls it back: N0 runs from 1400 with no activation of its own (the loop already runs
    # it), the probation is over, and the schedule counts from that decision: the next
    # update at 2500 (kd - 1400 >= 1000), on [500, 2500) with N0 as the running net.
    assert seen == [(500, 0, "N0"), (1000, 1, "N0"), (1200, 1, "B"), (1500, 2, "N0"),
                    (2000, 2, "N0"), (2500, 3, "N0"), (3000, 3, "N0")]
    assert trainer.activations == [(1200, 0)]
    assert [c[2] for c in script.calls] == ["N0", "N0"]
    check_records(trainer, script, [
        {"index": 0, "status": "accepted", "t_active_s": 1.2},
        {"index": 1, "trigger": "monitor trip after update 0", "status": "rolled back",
         "t_active_s": 1.4, "t_data_end_s": 1.4, "reason": "monitor tripped"},
        {"index": 2, "status": "rejected", "t_data_end_s": 2.5, "window_start_s": 0.5},
    ])


def test_a_probation_rollback_is_installed_as_not_revertible() -> None:
    from scenarios.schedule import InputSchedule

    def T(k: np.ndarray) -> np.ndarray:
        return np.column_stack([np.full(len(k), 2.0), np.full(len(k), -1.0)])

    nets = {"N0": net(1.0, -1.0), "B": net(2.0, -1.0)}
    err = {"N0": (1e-3, 1e-3), "B": (1.5e-3, 0.5e-3)}           # rolled back at 2500
    script = Script(T, err, nets, ["B"])
    trainer = OnlineTrainer(config(period_s=1.0, probation_s=1.0), DT, nets["N0"],
                            fit=script.fit)
    installs: list[tuple[int, bool]] = []
    sched = InputSchedule([], trainer, install=lambda p, th, rev: installs.append(
        (k, rev)) or p, restore=lambda p: p)
    k = 0
    while k < 3000:
        end = sched.horizon(k, CHUNK, 3000)
        trainer(k, script.chunk(trainer, k, end - k))
        k = end
        sched.apply(k, np.zeros(1), np.zeros(1), np.zeros(1))
    # B acts at 1200 (revertible by the monitor); N0 returns at 2700 and is not
    assert installs == [(1200, True), (2700, False)]


class Replay:
    """A closed-loop replay that predicts a given ratio per candidate and records its data."""

    warmup = 100

    def __init__(self, ratios: list[float]) -> None:
        self.ratios = list(ratios)
        self.calls: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def predict(self, theta_old, theta_new, ref, y, unmodelled):
        self.calls.append((ref, y, unmodelled))
        r = self.ratios.pop(0)
        one = np.ones(2)
        return SimpleNamespace(worst_ratio=lambda: r, mte_old=one, mte_new=r * one,
                               peak_old=one, peak_new=r * one)


def test_the_closed_loop_replay_decides_after_the_held_out_test() -> None:
    def T(k: np.ndarray) -> np.ndarray:
        return np.column_stack([np.full(len(k), 2.0), np.full(len(k), -1.0)])

    nets = {"N0": net(1.0, -1.0), "B": net(2.0, -1.0), "M": net(1.0625, -1.0)}
    err = {"N0": (1e-3, 1e-3), "B": (0.9e-3, 0.9e-3)}
    script = Script(T, err, nets, ["B", "M", "B"])
    # candidate 0 predicted 10 % worse (rejected, margin 5 %), candidate 1 (M) fails the
    # held-out test and is not replayed, candidate 2 predicted 4 % worse: accepted
    replay = Replay([1.10, 1.04])
    trainer = OnlineTrainer(config(period_s=1.0, probation_s=0.0, replay_s=0.4,
                                   replay_margin=0.05), DT, nets["N0"], fit=script.fit,
                            replay=replay)
    script.run(trainer, 3500)
    check_records(trainer, script, [
        {"index": 0, "status": "rejected", "replay_ratio": 1.10,
         "reason": "closed-loop replay: predicted tracking error +10 % (the margin 5 %)"},
        {"index": 1, "status": "rejected", "reason": "held-out error not lowered"},
        {"index": 2, "status": "accepted", "replay_ratio": 1.04, "t_active_s": 3.2,
         "reason": "closed-loop replay +4 %"},
    ])
    assert np.isnan(trainer.records[1].replay_ratio)
    # each replay is of the newest replay_s plus the warm-up before the decision: the
    # reference, the encoders and the unmodelled acceleration -(u_applied + du_nn - rdd)
    assert len(replay.calls) == 2
    k = np.arange(3000 - 500, 3000)
    ref, y, f = replay.calls[1]
    np.testing.assert_array_equal(y, script.encoder(k))
    np.testing.assert_allclose(ref - y, np.broadcast_to(err["N0"], (500, 2)))
    np.testing.assert_allclose(f, -(T(k) + noise(k)), rtol=0, atol=1e-12)


def test_a_replay_is_needed_and_fits_the_window() -> None:
    with pytest.raises(ValueError, match="replay_s > 0 needs a replay"):
        OnlineTrainer(config(replay_s=0.5), DT, net(1.0, -1.0))
    with pytest.raises(ValueError, match="replay_s = 3.0 must not exceed window_s = 2.0"):
        config(replay_s=3.0)


def test_an_activation_after_a_monitor_rollback_is_its_own_update() -> None:
    """Without a probation an update may wait for its activation while the monitor rolls the
    previous one back: the activation is still that update's, and new (revertible)."""
    def T(k: np.ndarray) -> np.ndarray:
        return np.column_stack([np.full(len(k), 2.0), np.full(len(k), -1.0)])

    nets = {"N0": net(1.0, -1.0), "B": net(2.0, -1.0), "C": net(1.5, -1.0)}
    err = {"N0": (1e-3, 1e-3), "B": (1e-3, 1e-3), "C": (1e-3, 1e-3)}
    script = Script(T, err, nets, ["B", "C"])
    # every candidate accepted untested (the fault-injection hook), acting 200 steps later
    trainer = OnlineTrainer(config(period_s=1.0, probation_s=0.0), DT, nets["N0"],
                            fit=script.fit, inject=lambda candidate, index: candidate)
    k = 0
    while k < 2500:
        end = min((k // CHUNK + 1) * CHUNK, trainer.next_activation(k) or 10**9)
        if k <= 2100 < end:
            trainer.rolled_back(2100)        # B, acting since 1200, rolled back by the monitor
        trainer(k, script.chunk(trainer, k, end - k))
        k = end
        trainer.activate(k)
    # records: 0 B accepted (decided at 1000), 1 C accepted (2000), 2 B's rollback (2100);
    # C acts at 2200 as update 1, with no probation, and the monitor may roll it back
    assert [r.status for r in trainer.records] == ["accepted", "accepted", "rolled back"]
    assert trainer.activations == [(1200, 0), (2200, 1)]
    assert script.name(trainer.model_) == "C"
    assert not trainer.activating_rollback
