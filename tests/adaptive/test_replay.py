"""The closed-loop replay reproduces the loop it replays, and ranks candidate nets as the loop does.

A discrete NN-ADRC loop without computation delay is the replay's own controller, so replaying
one of its runs with the acceleration the nominal model left out taken from the run's true
``qdd`` must give back the run's tracking error (up to the encoders' quantisation and noise,
which the replay does not have); with a candidate installed at the fork, the same holds against
a run that installs it at that step.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

from adaptive.controllers.replay import ClosedLoopReplay
from adaptive.nn.mlp import MlpCompensator
from scenarios import load_scenario
from scenarios.runner import make_controller, setup_scenario, simulate
from scenarios.schedule import InputChange, InputSchedule

K0, K1 = 300, 1300                 # the replayed window (steps)


def _net(layout, seed: int, gain: float) -> MlpCompensator:
    """A random net whose outputs are of the order of ``gain`` [rad/s^2] (seeded)."""
    rng = np.random.default_rng(seed)
    theta = 0.3 * rng.standard_normal(layout.size)
    theta[layout.block("x_mean")] = 0.0
    theta[layout.block("x_std")] = [0.1, 0.1, 0.5, 0.5, 20.0, 20.0]
    theta[layout.block("y_mean")] = 0.0
    theta[layout.block("y_std")] = gain
    return MlpCompensator.from_flat(layout, theta)


@pytest.fixture(scope="module")
def setup():
    sc = dataclasses.replace(load_scenario("example1"), duration=1.5)
    return setup_scenario(sc.with_changes(timing={"mode": "discrete", "delay_steps": 0}))


def _run(setup, net, candidate=None, at=None):
    ctrl = make_controller("nn_adrc", setup, untrained=True)
    ctrl.set_compensator(net)
    schedule = None
    if candidate is not None:
        schedule = InputSchedule([InputChange(at, "candidate",
                                              theta=candidate.flat_parameters())],
                                 install=ctrl.install_weights, restore=ctrl.restore_weights)
    result = simulate(setup.loop(ctrl), setup, schedule=schedule)
    assert result.status == "ok"
    return ctrl, result.signals


def _window(s):
    sel = slice(K0, K1)
    unmodelled = s["qdd"][sel] - (s["u_applied"][sel] + s["du_nn"][sel])
    return s["ref"][sel], s["y"][sel], unmodelled


@pytest.fixture(scope="module")
def running(setup):
    layout = make_controller("nn_adrc", setup, untrained=True).layout
    net = _net(layout, 1, 2.0)
    ctrl, s = _run(setup, net)
    return net, ctrl, s


def test_the_replay_of_a_run_gives_back_its_tracking_error(setup, running):
    net, ctrl, s = running
    replay = ClosedLoopReplay(ctrl, setup.nominal.to_vector(), ctrl.params())
    pred = replay.predict(ctrl.theta_, ctrl.theta_, *_window(s))
    actual = np.abs(s["ref"] - s["q"])[K0 + replay.warmup:K1]
    np.testing.assert_allclose(pred.mte_old, actual.mean(axis=0), rtol=0.03)
    np.testing.assert_allclose(pred.peak_old, actual.max(axis=0), rtol=0.05)
    np.testing.assert_array_equal(pred.mte_new, pred.mte_old)      # the same net twice
    assert pred.worst_ratio() == 1.0


@pytest.mark.parametrize("factor", [-1.0, 6.0])
def test_the_replay_predicts_a_candidate_installed_at_the_fork(setup, running, factor):
    net, ctrl, s = running
    bad = MlpCompensator.from_flat(net.layout, net.flat_parameters())
    with_bad = bad.flat_parameters()
    with_bad[net.layout.block("y_std")] *= abs(factor)
    if factor < 0:
        for name in (f"W{net.layout.n_layers}", f"b{net.layout.n_layers}"):
            with_bad[net.layout.block(name)] *= -1
    bad = MlpCompensator.from_flat(net.layout, with_bad)
    replay = ClosedLoopReplay(ctrl, setup.nominal.to_vector(), ctrl.params())
    fork = K0 + replay.warmup
    _, s_bad = _run(setup, net, bad, at=fork)
    pred = replay.predict(ctrl.theta_, bad.flat_parameters(), *_window(s))
    actual = np.abs(s_bad["ref"] - s_bad["q"])[fork:K1]
    np.testing.assert_allclose(pred.mte_new, actual.mean(axis=0), rtol=0.1)
    assert pred.worst_ratio() > 1.05                    # a worse net: the trainer rejects it


def test_the_compiled_replay_equals_its_python_loop(setup, running):
    from adaptive.rollout import python_steps

    net, ctrl, s = running
    compiled = ClosedLoopReplay(ctrl, setup.nominal.to_vector(), ctrl.params())
    other = _net(net.layout, 2, 4.0).flat_parameters()
    a = compiled.predict(ctrl.theta_, other, *_window(s))
    compiled._rollout = functools.partial(python_steps, compiled._build_step(),
                                          bound=np.full(2, np.inf))
    b = compiled.predict(ctrl.theta_, other, *_window(s))
    for name in ("mte_old", "mte_new", "peak_old", "peak_new"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-10)
