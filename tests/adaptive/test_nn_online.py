"""Online trainer and change detector on synthetic chunks (no closed loop: fast and exact)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from adaptive.nn import (
    DetectorConfig,
    LmConfig,
    MlpCompensator,
    OnlineConfig,
    OnlineTrainer,
    ResidualDetector,
    TrainingConfig,
    cusum,
    fit_compensator,
)
from codegen.validation import ParameterError

DT = 1e-3
CHUNK = 500


def config(**changes: object) -> OnlineConfig:
    base = OnlineConfig(window_s=2.0, min_window_s=1.0, holdout_fraction=0.25, val_fraction=0.0,
                        decimation=10, period_s=1.0, latency_steps=100, max_iter=8, mu=1e-3,
                        prior_weight=1e-3, accept_margin=0.0, output_bound=100.0,
                        timeout_s=60.0, settle_s=0.0, seed=3, trainable="output_layer",
                        detector=DetectorConfig(drift=0.5, threshold=16.0, calib_samples=150))
    return dataclasses.replace(base, **changes)


def inputs(k: np.ndarray) -> np.ndarray:
    """Estimated (r, r_dot, r_ddot) of both axes along two incommensurate sines [SI]."""
    t = k * DT
    w = 2 * np.pi * np.array([1.0, 1.37])
    a = np.deg2rad(5.0)
    r = a * np.sin(w * t[:, None])
    return np.hstack([r, a * w * np.cos(w * t[:, None]), -a * w**2 * np.sin(w * t[:, None])])


def truth(X: np.ndarray, gain: float) -> np.ndarray:
    """The compensating acceleration the plant needs [rad/s^2]: friction-like plus coupling."""
    return gain * np.column_stack([3.0 * np.tanh(20 * X[:, 2]) + 40 * X[:, 1],
                                   -2.0 * np.tanh(20 * X[:, 3]) + 30 * X[:, 0] * X[:, 1] + 1.0])


def chunk(trainer: OnlineTrainer, start: int, m: int, gain: float,
          err: float = 0.0) -> dict[str, np.ndarray]:
    """Signals as NN-ADRC would log them with the trainer's running net in the loop."""
    k = np.arange(start, start + m)
    X = inputs(k)
    du = trainer.model_.predict(X) if trainer.model_ is not None else np.zeros((m, 2))
    rdd = X[:, 4:6]
    noise = np.random.default_rng(start).normal(0.0, 0.3, (m, 2))   # estimator noise
    return {"r_hat": X[:, 0:2], "rd_hat": X[:, 2:4], "rdd_hat": rdd, "y": X[:, 0:2],
            "ref": X[:, 0:2] + err,
            "du_nn": du, "u_applied": truth(X, gain) + rdd - du + noise}


@pytest.fixture(scope="module")
def net() -> MlpCompensator:
    """A net fitted offline to the gain-1 plant (the 'Example-1 net')."""
    X = inputs(np.arange(0, 20_000, 20))
    model, _ = fit_compensator(X, truth(X, 1.0), TrainingConfig(
        stride=1, val_fraction=0.15, lm=LmConfig(max_iter=25)), seed=0)
    return model


def drive(trainer: OnlineTrainer, n_chunks: int, gain_of: object,
          err_of: object = lambda tr: 1e-3) -> list[int]:
    """Feed chunks as the runner does: split where pending weights take effect.

    ``err_of(trainer)`` is the tracking error the running net gives [rad]."""
    k, changes = 0, []
    while k < n_chunks * CHUNK:
        end = (k // CHUNK + 1) * CHUNK
        nxt = trainer.next_activation(k)
        end = min(end, nxt) if nxt is not None else end
        trainer(k, chunk(trainer, k, end - k, gain_of(k), err_of(trainer)))  # type: ignore
        k = end
        if trainer.activate(k) is not None:
            changes.append(k)
    return changes


def test_detector_fires_on_a_step_not_on_stationary_noise() -> None:
    rng = np.random.default_rng(1)
    cfg = DetectorConfig(drift=0.5, threshold=16.0, calib_samples=500)
    # Long stationary sequence of the same noise: measured false-alarm rate.
    n = 200_000
    det = ResidualDetector(cfg)
    det.restart(0)
    det.update(np.arange(n), rng.normal(0.3, 0.05, (n, 2)))
    false_rate = len(det.alarms_) / n
    assert false_rate < 1e-4                      # < 1 alarm per 10,000 samples
    # A step of one standard deviation in the mean, same noise: alarms, soon after the step.
    det = ResidualDetector(cfg)
    det.restart(0)
    e = rng.normal(0.3, 0.05, (4000, 2))
    e[2000:] += 0.05
    change = det.update(np.arange(4000), e)
    assert change is not None and det.alarms_
    assert 2000 <= det.alarms_[0] < 2000 + 100
    assert abs(change - 2000) < 100               # the change-point estimate


def test_cusum_matches_its_recursion() -> None:
    g = np.array([1.0, 2.0, -5.0, 0.5, 3.0, 4.0, 1.0, 2.0, 6.0, 0.0, 3.0])
    S, alarms = cusum(g, 0.5, 5.0)
    # S_k = max(0, S_{k-1} + g_k - 0.5); after the alarm at 6.0 it restarts from 0, so the
    # next alarm needs 7.5 from scratch (without the restart: 6.5, 8, 13.5, ... all alarms).
    np.testing.assert_allclose(S, [0.5, 2.0, 0.0, 0.0, 2.5, 6.0, 0.5, 2.0, 7.5, 0.0, 2.5])
    assert alarms == [5, 8]
    S, alarms = cusum(g[:3], 0.5, 5.0, s0=3.0)
    np.testing.assert_allclose(S, [3.5, 5.0, 0.0])
    assert alarms == []


def test_detector_gives_the_same_alarms_however_the_samples_are_chunked() -> None:
    """Chunks ending on an alarm must not carry its statistic into the next chunk."""
    rng = np.random.default_rng(7)
    e = rng.normal(0.0, 0.1, (3000, 2))
    e[1000:] *= 3.0                                # a variance step: alarms keep coming
    cfg = DetectorConfig(drift=0.5, threshold=16.0, calib_samples=200)
    whole = ResidualDetector(cfg)
    change = whole.update(np.arange(3000), e)
    assert change is not None and len(whole.alarms_) >= 10
    cuts = [0, *[a + 1 for a in whole.alarms_], 3000]        # every chunk ends at an alarm
    parts = ResidualDetector(cfg)
    firsts = [parts.update(np.arange(lo, hi), e[lo:hi]) for lo, hi in zip(cuts[:-1], cuts[1:], strict=True)]
    assert parts.alarms_ == whole.alarms_
    np.testing.assert_allclose(parts.trace_s, whole.trace_s, rtol=1e-12)
    assert firsts[0] == change


def test_bad_config_fields_are_named() -> None:
    good = config().to_dict()
    good["detector"] = dataclasses.asdict(config().detector)
    OnlineConfig.from_dict(good, "s.toml [online]")
    with pytest.raises(ParameterError, match=r"s.toml \[online\]: decimation = 0 out of range"):
        OnlineConfig.from_dict({**good, "decimation": 0}, "s.toml [online]")
    with pytest.raises(ParameterError, match=r"detector.threshold = -1"):
        OnlineConfig.from_dict({**good, "detector": {**good["detector"], "threshold": -1}},
                               "s.toml [online]")
    with pytest.raises(ParameterError, match=r"missing field\(s\) \['period_s'\]"):
        OnlineConfig.from_dict({k: v for k, v in good.items() if k != "period_s"}, "s.toml")
    with pytest.raises(ParameterError, match=r"unknown field\(s\) \['windw_s'\]"):
        OnlineConfig.from_dict({**good, "windw_s": 1.0}, "s.toml")
    with pytest.raises(ParameterError, match="min_window_s"):
        OnlineConfig.from_dict({**good, "min_window_s": 5.0}, "s.toml")


def test_accepted_update_takes_effect_exactly_latency_steps_later(net: MlpCompensator) -> None:
    trainer = OnlineTrainer(config(latency_steps=137, trainable="all"), DT, net)
    changes = drive(trainer, 8, lambda k: 2.0)            # the plant needs twice the net
    accepted = [r for r in trainer.records if r.status == "accepted"]
    assert accepted, [r.reason for r in trainer.records]
    for rec, (k_act, idx) in zip(accepted, trainer.activations, strict=True):
        assert rec.index == idx
        assert k_act == round(rec.t_data_end_s / DT) + 137
        assert rec.t_active_s == pytest.approx(k_act * DT)
        assert rec.holdout_loss_new < rec.holdout_loss_old
    assert changes == [k for k, _ in trainer.activations]
    assert not np.array_equal(trainer.theta_, net.flat_parameters())


def test_update_that_raises_held_out_error_is_rejected(net: MlpCompensator) -> None:
    worse = MlpCompensator.from_flat(net.layout, net.flat_parameters())
    theta = worse.flat_parameters()
    theta[net.layout.weights] *= 1.3                       # a constructed, worse update

    def bad_fit(X, Y, cfg, seed, callback, init):          # type: ignore[no-untyped-def]
        _, report = fit_compensator(X, Y, dataclasses.replace(cfg, lm=dataclasses.replace(
            cfg.lm, max_iter=1)), seed, callback, init)
        return MlpCompensator.from_flat(net.layout, theta), report

    trainer = OnlineTrainer(config(), DT, net, fit=bad_fit)
    drive(trainer, 6, lambda k: 1.0)
    assert trainer.records and all(r.status == "rejected" for r in trainer.records)
    assert all(r.holdout_loss_new > r.holdout_loss_old for r in trainer.records)
    assert trainer.pending is None and not trainer.activations
    np.testing.assert_array_equal(trainer.theta_, net.flat_parameters())


def test_trainer_failure_keeps_last_good_weights(net: MlpCompensator) -> None:
    def broken(*args: object) -> None:
        raise RuntimeError("solver blew up")

    trainer = OnlineTrainer(config(), DT, net, fit=broken)
    drive(trainer, 6, lambda k: 2.0)                       # would want an update
    assert len(trainer.records) >= 2
    assert all(r.status == "failed" and "solver blew up" in r.reason for r in trainer.records)
    np.testing.assert_array_equal(trainer.theta_, net.flat_parameters())
    assert trainer.summary()["failed"] == len(trainer.records)


def test_detector_restarts_the_window_after_a_switch(net: MlpCompensator) -> None:
    # Updates only on alarms; the plant switches at step 3000.
    trainer = OnlineTrainer(config(period_s=0.0), DT, net)
    drive(trainer, 12, lambda k: 1.0 if k < 3000 else 2.5)
    assert trainer.detector.alarms_ and min(trainer.detector.alarms_) >= 3000
    first = trainer.records[0]
    assert first.trigger == "detector"
    # The window starts at the change-point estimate, not window_s before the decision.
    assert 2.5 <= first.window_start_s <= 3.0 and first.t_data_end_s - 2.0 < 2.5


def test_same_inputs_give_identical_updates(net: MlpCompensator) -> None:
    runs = []
    for _ in range(2):
        trainer = OnlineTrainer(config(), DT, net)
        drive(trainer, 6, lambda k: 2.0)
        runs.append(([dataclasses.replace(r, compute_s=0.0, late=False)
                      for r in trainer.records], trainer.theta_.copy()))
    assert runs[0][0] == runs[1][0]
    np.testing.assert_array_equal(runs[0][1], runs[1][1])


def test_update_that_worsens_tracking_in_closed_loop_is_rolled_back(net: MlpCompensator) -> None:
    # Every new net passes the held-out test but doubles the tracking error once it acts.
    trainer = OnlineTrainer(config(probation_s=0.5), DT, net)
    drive(trainer, 12, lambda k: 2.0, lambda tr: 1e-3 if tr.model_ is net else 2e-3)
    rolled = [r for r in trainer.records if r.status == "rolled back"]
    assert rolled and all("100 % above" in r.reason for r in rolled)
    assert trainer.summary()["rolled_back"] == len(rolled)
    # each rollback acts L steps after its probation ended and restores the start net
    acted = [r for r in rolled if r.t_active_s < 12 * CHUNK * DT]
    assert acted
    for r in acted:
        assert (round(r.t_active_s / DT), r.index) in trainer.activations
        assert round(r.t_active_s / DT) == round(r.t_data_end_s / DT) + 100
    assert trainer.pending is not None and trainer.pending[1] is net


def test_trainer_inputs_hold_no_simulator_truth(net: MlpCompensator) -> None:
    from adaptive.nn import TRAINER_SIGNALS
    from adaptive.plant import PLANT_SIGNALS
    from adaptive.results import TRUTH_SIGNALS

    assert {"q", "qd", "tau_res", *PLANT_SIGNALS} <= TRUTH_SIGNALS
    assert not set(TRAINER_SIGNALS) & TRUTH_SIGNALS
    assert {"y", "ref", "u_applied", "du_nn", "rdd_hat"} <= set(TRAINER_SIGNALS)
    trainer = OnlineTrainer(config(), DT, net)
    good = chunk(trainer, 0, CHUNK, 1.0)
    for name in ("q", "qd", "tau_res"):
        with pytest.raises(ValueError, match=rf"simulator truth \['{name}'\]"):
            trainer(0, {**good, name: np.zeros((CHUNK, 2))})
    with pytest.raises(ValueError, match=r"missing \['y'\]"):
        trainer(0, {k: v for k, v in good.items() if k != "y"})
    assert not trainer._buf                     # a refused chunk leaves nothing behind
    trainer(0, good)
    assert trainer._buf_k.size == CHUNK
