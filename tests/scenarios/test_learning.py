"""Learning-assisted control end to end: training data, NN-ADRC, CTM-ADRC, gimbal train/run.

One short training run and one compiled NN-ADRC loop (continuous) serve most tests; weights,
the ESO feed and the dT gain are entries of ``p_ctrl``, so changing them reuses the loop.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from adaptive.controllers import NnAdrcController
from adaptive.nn import LmConfig, TrainingConfig, load_compensator
from codegen.validation import read_table
from scenarios import load_scenario
from scenarios import training as training_mod
from scenarios.adaptation import train_scenario_net
from scenarios.cli import main
from scenarios.runner import make_controller, run_scenario, setup_scenario, simulate
from scenarios.training import TrainingSet, collect_training_set, default_weights, train
from scenarios.tune_outputs import toml_text

SHORT = 3.0          # [s] of Example 1 (a whole number of 500-step chunks)


@pytest.fixture(scope="module")
def nn_dir(tmp_path_factory):
    """A private folder for trained nets (the model and loop caches stay shared)."""
    folder = tmp_path_factory.mktemp("nn")
    mp = pytest.MonkeyPatch()
    mp.setattr(training_mod, "nn_cache_dir", lambda: folder)
    yield folder
    mp.undo()


@pytest.fixture(scope="module")
def trained(nn_dir):
    """A net trained on 12 s of the training scenario with a short LM run."""
    scenario = dataclasses.replace(load_scenario("training"), duration=12.0)
    data, result = collect_training_set(scenario)
    config = TrainingConfig(stride=5, lm=LmConfig(max_iter=40))
    return data, result, train(data, config, seed=0), config


@pytest.fixture(scope="module")
def example1():
    # unmonitored (the paper's structure): the shipped file runs with its monitor on
    return setup_scenario(dataclasses.replace(load_scenario("example1"), duration=SHORT,
                                              monitor=None))


def _run(setup, name, weights=None, p_ctrl=None, untrained=False):
    ctrl = make_controller(name, setup, weights, untrained=untrained)
    loop = setup.loop(ctrl)
    if p_ctrl is not None:
        ctrl.params = lambda: p_ctrl          # same structure, other numbers: same loop
    return simulate(loop, setup), ctrl, loop


def _mte(result):
    return np.rad2deg(np.abs(result.error)).mean(axis=0)


def test_training_set_inputs_targets_and_metadata(trained):
    data, result, _, _ = trained
    s = result.signals
    keep = result.t >= training_mod.SETTLE_S
    assert data.X.shape == (int(keep.sum()), 6) and data.Y.shape == (int(keep.sum()), 2)
    # inputs are the run-time estimates, in PAPER_INPUTS order; targets u_applied - r_ddot
    np.testing.assert_array_equal(data.X[:, 0:2], s["r_hat"][keep])
    np.testing.assert_array_equal(data.X[:, 4:6], s["rdd_hat"][keep])
    # the target against the simulator's true Delta r_ddot: the smoothed estimate is close
    true_target = (s["u_applied"] - s["qdd"])[keep]
    err = np.sqrt(np.mean((data.Y - true_target) ** 2, axis=0))
    assert np.all(err < 0.02 * np.sqrt(np.mean(true_target**2, axis=0)))
    meta = data.meta
    assert meta["scenario"] == "training" and len(meta["scenario_sha256"]) == 64
    assert np.all(np.array(meta["envelope"]["peak_torque_Nm"]) < 0.8 * np.array([0.5, 0.375]))
    # estimator errors: angle within a few encoder counts, acceleration far below its signal
    assert np.all(np.array(meta["estimator_rms"]["r"]) < 5 * 2 * np.pi / 524288)
    assert np.all(np.array(meta["estimator_rms"]["rdd"])
                  < 0.2 * np.sqrt(np.mean(s["qdd"][keep] ** 2, axis=0)))


def test_training_set_round_trip_and_damage(trained, tmp_path):
    data = trained[0]
    path = data.save(tmp_path / "set.npz")
    back = TrainingSet.load(path)
    np.testing.assert_array_equal(back.X, data.X)
    assert back.content_hash == data.content_hash and back.meta["scenario"] == "training"
    with np.load(path) as d:
        arrays = {k: d[k] for k in d.files}
    arrays["Y"] = arrays["Y"] + 1e-9
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(ValueError, match="content hash"):
        TrainingSet.load(tmp_path / "bad.npz")


def test_torque_envelope_is_enforced(nn_dir, monkeypatch):
    monkeypatch.setattr(training_mod, "TORQUE_FRACTION", 0.01)
    scenario = dataclasses.replace(load_scenario("training"), duration=1.0)
    with pytest.raises(ValueError, match=r"0.1\d\d N m on azimuth, above 1% of"):
        collect_training_set(scenario)


def test_cached_net_is_reused_and_default_weights(trained, nn_dir):
    data, _, net, config = trained
    assert not net.reused
    again = train(data, config, seed=0)
    assert again.reused and again.weights == net.weights
    np.testing.assert_array_equal(again.model.flat_parameters(), net.model.flat_parameters())
    assert default_weights() == net.weights
    (nn_dir / "latest.json").unlink()
    with pytest.raises(FileNotFoundError, match="gimbal train --scenario training"):
        default_weights()
    train(data, config, seed=0)                       # reused; writes the pointer again
    assert default_weights() == net.weights


def test_train_scenario_net_uses_the_scenario_as_given_and_keeps_latest(nn_dir, tmp_path):
    """The training run takes the scenario's controllers table and timing; gimbal train's
    settings and seed; the same call reuses the cached net; nn/latest.json is untouched."""
    short = dataclasses.replace(load_scenario("training"), duration=2.0)
    raw = read_table(short.controllers_table)
    raw["adrc"]["azimuth"] = {**raw["adrc"]["azimuth"], "omega_o": 100.0, "b0": 2.0}
    table = tmp_path / "controllers.toml"
    table.write_text(toml_text(raw, "azimuth observer at 100 rad/s, b0 = 2"))
    pointer = nn_dir / "latest.json"
    pointer.write_text('{"weights": "the user\'s last gimbal train"}')
    other = short.with_controllers_table(table, "test").with_changes(
        timing={"mode": "discrete"})
    shipped, net = train_scenario_net(short), train_scenario_net(other)
    assert pointer.read_text() == '{"weights": "the user\'s last gimbal train"}'
    assert net != shipped
    stamp = net.stat().st_mtime_ns
    assert train_scenario_net(other) == net and net.stat().st_mtime_ns == stamp   # reused
    _, meta = load_compensator(net)
    assert meta["seed"] == 0 and meta["config"]["stride"] == 10
    assert meta["config"]["lm"]["max_iter"] == 200
    data = TrainingSet.load(net.parent / "training_set.npz")
    az = data.meta["controller"]["adrc"]["azimuth"]
    assert az["beta01"] == pytest.approx(3 * 100.0) and az["b0"] == pytest.approx(2.0)
    assert data.meta["timing"]["mode"] == "discrete"


def test_untrained_nn_adrc_is_the_adrc(example1):
    adrc, _, _ = _run(example1, "adrc")
    null, ctrl, _ = _run(example1, "nn_adrc", untrained=True)
    np.testing.assert_allclose(null.signals["q"], adrc.signals["q"], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(null.signals["du_nn"], 0.0)
    assert isinstance(ctrl, NnAdrcController)


def test_nn_adrc_beats_adrc_on_both_axes_without_recompiling(trained, example1):
    net = trained[2]
    null, _, loop0 = _run(example1, "nn_adrc", untrained=True)
    result, ctrl, loop = _run(example1, "nn_adrc", net.weights)
    assert loop.digest() == loop0.digest()                # new weights, same compiled loop
    mte_adrc, mte_nn = _mte(null), _mte(result)
    assert np.all(mte_nn < 0.8 * mte_adrc), (mte_nn, mte_adrc)
    # the network inside the compiled loop is torch's, to rounding: unmonitored, the assist
    # has full authority from the first sample
    X = np.hstack([result.signals[k] for k in ("r_hat", "rd_hat", "rdd_hat")])
    np.testing.assert_array_equal(result.signals["rta_gate"], 1.0)
    np.testing.assert_allclose(result.signals["du_nn"], net.model.predict(X),
                               rtol=1e-12, atol=1e-12)
    # the ESO sees what the NN leaves (base motion, fit error): z3 below ADRC's estimate
    assert np.all(np.abs(result.signals["z3"]).mean(0) < 0.9 * np.abs(null.signals["z3"]).mean(0))


def test_eso_fed_the_whole_command_double_counts(trained, example1):
    """Fed u0 + du, the ESO estimates the disturbance the NN already cancels and the ADRC
    cancels it again: z3 follows -du and tracking is worse than with u0 only (Fig. 7)."""
    net = trained[2]
    good, ctrl, _ = _run(example1, "nn_adrc", net.weights)
    p = ctrl.params()
    p[ctrl.n_adrc_params] = 1.0                            # eso_assist_share
    bad, _, _ = _run(example1, "nn_adrc", net.weights, p_ctrl=p)
    keep = good.t > 1.0
    assert np.all(_mte(bad) > 1.25 * _mte(good))

    def corr(result):
        du, z3 = result.signals["du_nn"][keep], result.signals["z3"][keep]
        return np.array([np.corrcoef(du[:, j], z3[:, j])[0, 1] for j in range(2)])

    # fed u0 only, z3 is what the NN leaves (it follows du's sign); fed u0 + du, it turns
    # to -du (-0.77 / -0.98 for this short net, +0.92 / +0.42 fed u0 only)
    assert np.all(corr(bad) < -0.6) and np.all(corr(bad) < corr(good) - 1.0), (
        corr(bad), corr(good))


def test_discrete_ctm_adrc_gain_and_stability():
    """Sampled with one sample of delay, g = 1 leaves the dT loop with poles at |z| = 0.98
    (a lightly damped ring at a quarter of the sampling rate, 250 Hz); the shipped g = 0.5
    (|z| = 0.69) keeps the torque's 200-300 Hz content at the ADRC's level (g = 0 is the
    ADRC exactly) and still beats the ADRC."""
    sc = dataclasses.replace(load_scenario("example1"), duration=2.0)
    setup = setup_scenario(sc.with_changes(timing={"mode": "discrete"}))
    _, ctrl, _ = _run(setup, "ctm_adrc_ideal")
    k = ctrl.param_names.index("dtau_gain_a")
    assert ctrl.params()[k:k + 2].tolist() == [0.5, 0.5]
    p = ctrl.params()
    p[ctrl.param_names.index("rta_enabled")] = 0.0     # the dT loop itself, unguarded
    runs = {}
    for g in (0.0, 0.5, 1.0):
        p[k:k + 2] = g
        runs[g], _, _ = _run(setup, "ctm_adrc_ideal", p_ctrl=p.copy())
    np.testing.assert_array_equal(runs[0.0].signals["dtau_ctm"], 0.0)

    def ring(result):          # torque content at 200-300 Hz over the last second [N m]
        tau = result.signals["tau_cmd"][result.t >= 1.0, 0]
        spec = np.abs(np.fft.rfft(tau - tau.mean())) / len(tau)
        f = np.fft.rfftfreq(len(tau), setup.loop_config.dt)
        return np.sqrt(np.sum(spec[(f >= 200) & (f < 300)] ** 2))

    assert all(r.status == "ok" for r in runs.values())
    assert ring(runs[1.0]) > 3 * ring(runs[0.5])
    assert ring(runs[0.5]) < 1.5 * ring(runs[0.0])
    assert np.all(_mte(runs[0.5]) < 0.9 * _mte(runs[0.0]))


def test_cli_train_and_run_with_weights(nn_dir, tmp_path, capsys):
    out = tmp_path / "train"
    assert main(["train", "--duration", "2", "--max-iter", "3", "--out", str(out)]) == 0
    summary = json.loads((out / "training.json").read_text())
    assert summary["n_samples"] == 1500 and summary["iterations"] <= 3
    for name in ("weights.safetensors", "training_set.npz", "loss_curve.png"):
        assert (out / name).stat().st_size > 1000
    assert "LM" in capsys.readouterr().err
    run = tmp_path / "run"
    assert main(["run", "example1", "--controllers", "adrc,nn_adrc", "--duration", "0.5",
                 "--weights", str(out / "weights.safetensors"), "--out", str(run),
                 "--quiet"]) == 0
    metrics = json.loads((run / "metrics.json").read_text())
    adrc = metrics["controllers"]["adrc"]
    ceiling = metrics["ceiling_pct"]["azimuth"]
    mte, floor = adrc["mte_deg"]["azimuth"], adrc["floor_mte_deg"]["azimuth"]
    assert ceiling == pytest.approx(100 * (mte - floor) / mte, rel=1e-12)
    nn = metrics["controllers"]["nn_adrc"]["mte_deg"]["elevation"]
    assert metrics["decrease_pct"]["nn_adrc"]["elevation"] == pytest.approx(
        100 * (adrc["mte_deg"]["elevation"] - nn) / adrc["mte_deg"]["elevation"], rel=1e-12)
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes((out / "weights.safetensors").read_bytes()[:100])
    assert main(["run", "example1", "--controllers", "nn_adrc", "--duration", "0.5",
                 "--weights", str(bad), "--out", str(run), "--quiet"]) == 2
    assert str(bad) in capsys.readouterr().err


def test_run_scenario_passes_weights(trained, example1):
    runs = run_scenario(example1.scenario, ["nn_adrc"], with_floor=False, setup=example1,
                        weights=trained[2].weights)
    assert runs["nn_adrc"].result.meta["controller"] == "nn_adrc"


def test_chirp_windows_agree_with_the_whole_run():
    """A streamed run evaluates the reference window by window: the chirp is a function of
    absolute time (it once restarted in every window), and it respects its envelope."""
    setup = setup_scenario(load_scenario("training"))
    whole = setup.ref
    dt = setup.loop_config.dt
    k = np.arange(20_000, 20_501)
    np.testing.assert_array_equal(setup.reference(k * dt), whole[k])
    acc = np.gradient(np.gradient(whole, dt, axis=0), dt, axis=0)
    assert np.all(np.abs(acc).max(axis=0) < np.deg2rad(900.0) * 1.05)
    np.testing.assert_allclose(np.rad2deg(np.abs(whole).max(axis=0)), [12.0, 10.0], rtol=0.05)
    assert np.abs(whole[:5]).max() < 1e-6                       # starts at rest (fade-in)
