"""Adaptation in the closed loop: plant switch, online trainer, latency, failures, records.

Short runs of Example 2 (and the switch scenario) with a cheap stand-in for the trained nets
(a seeded random net with plausible normalisation); the NN-ADRC loop is compiled once (its
weights are inputs), and with ``latency_steps`` a multiple of the loop chunk no other rollout
length is compiled.
"""

from __future__ import annotations

import dataclasses
import json
import warnings

import numpy as np
import pytest

from adaptive.nn import TRAINER_SIGNALS, MlpCompensator, load_compensator, save_compensator
from adaptive.nn import online as online_mod
from adaptive.results import TRUTH_SIGNALS
from codegen.params import NonphysicalInertiaWarning
from codegen.validation import ParameterError
from scenarios import adaptation
from scenarios.cli import main
from scenarios.runner import run_scenario
from scenarios.scenario import SCENARIO_DIR, load_scenario
from scenarios.schedule import InputSchedule

pytestmark = pytest.mark.filterwarnings("ignore::codegen.params.NonphysicalInertiaWarning")
DT = 1e-3
# timeout_s: the one wall-clock decision, out of reach so no result depends on the machine's load
TEST_ONLINE = {"window_s": 1.0, "min_window_s": 0.5, "period_s": 0.5, "latency_steps": 500,
               "max_iter": 3, "trainable": "output_layer", "settle_s": 0.2, "timeout_s": 600.0,
               "detector": {"drift": 0.5, "threshold": 16.0, "calib_samples": 50}}


@pytest.fixture(scope="module")
def net_file(tmp_path_factory):
    """A seeded random net, normalised like Example 2's signals (a poor compensator)."""
    model = MlpCompensator(seed=3)
    a, w = np.deg2rad(5.0), 2 * np.pi
    model.set_normalisation(np.zeros(6), [a, a, a * w, a * w, a * w * w, a * w * w],
                            np.zeros(2), [0.5, 0.5])
    path = tmp_path_factory.mktemp("nets") / "net.safetensors"
    save_compensator(path, model, {"what": "test stand-in"})
    return path


@pytest.fixture(scope="module")
def nets(net_file):
    return {name: net_file for name in ("training", "training_example2", "training_imu",
                                        "training_example2_imu")}


def short(name: str, duration: float, **online: object):
    sc = load_scenario(name)
    table = {**sc.online, **TEST_ONLINE, **online}
    # the trainer's own timing, without the monitor's start hold and weight blend
    return dataclasses.replace(sc, duration=duration, online=table,
                               monitor={"enabled": False, "blend_s": 0.0})


def online_run(nets, duration=3.0, scenario="example2", **online):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NonphysicalInertiaWarning)
        return run_scenario(short(scenario, duration, **online), ["nn_adrc_online"],
                            with_floor=False, nets=nets)["nn_adrc_online"]


def initial_prediction(run, net_file):
    """The start net's output along the run's estimates [rad/s^2]."""
    s = run.result.signals
    model, _ = load_compensator(net_file)
    return model.predict(np.hstack([s["r_hat"], s["rd_hat"], s["rdd_hat"]]))


@pytest.fixture(scope="module")
def run_a(nets):
    return online_run(nets)


def test_new_weights_act_exactly_latency_steps_after_their_data(run_a, net_file):
    meta = run_a.result.meta
    accepted = [r for r in meta["online_updates"] if r["status"] == "accepted"]
    assert accepted, [r["reason"] for r in meta["online_updates"]]
    first = accepted[0]
    k_act = round(first["t_active_s"] / DT)
    assert k_act == round(first["t_data_end_s"] / DT) + 500
    assert meta["input_changes"][0] == {"t_s": pytest.approx(k_act * DT),
                                        "what": f"online update {first['index']}"}
    # The loop ran the start net up to the step before, and another net from that step on.
    du = run_a.result.signals["du_nn"]
    pred = initial_prediction(run_a, net_file)
    np.testing.assert_allclose(du[:k_act], pred[:k_act], rtol=0, atol=1e-9)
    assert np.abs(du[k_act] - pred[k_act]).max() > 1e-6
    # Every update is recorded, accepted or not, with its held-out losses and compute time.
    for r in meta["online_updates"]:
        assert r["status"] in ("accepted", "rejected", "failed", "rolled back")
        assert r["status"] == "rolled back" or (r["compute_s"] > 0 and r["n_holdout"] > 0)
        if r["status"] == "accepted":
            assert r["holdout_loss_new"] < 0.98 * r["holdout_loss_old"]
    assert run_a.metrics["online"]["accepted"] == len(accepted)


def test_trainer_exception_leaves_the_loop_on_the_last_good_weights(nets, net_file,
                                                                   monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("trainer crashed")

    monkeypatch.setattr(online_mod, "fit_output_layer", broken)
    run = online_run(nets)
    assert run.result.status == "ok" and run.result.t.shape == (3000,)
    updates = run.result.meta["online_updates"]
    assert updates and all(r["status"] == "failed" and "trainer crashed" in r["reason"]
                           for r in updates)
    np.testing.assert_allclose(run.result.signals["du_nn"], initial_prediction(run, net_file),
                               rtol=0, atol=1e-9)
    assert run.metrics["online"]["failed"] == len(updates)


def test_same_seed_gives_identical_metrics_trainer_included(run_a, nets):
    run_b = online_run(nets)
    strip = ("compute_s", "late")
    for key in ("mte_deg", "max_err_deg", "rms_err_deg", "mte_deg_adapted"):
        assert run_a.metrics.get(key) == run_b.metrics.get(key)
    ra, rb = ([{k: v for k, v in r.items() if k not in strip} for r in run.result.meta[
        "online_updates"]] for run in (run_a, run_b))
    assert ra and json.dumps(ra) == json.dumps(rb)
    np.testing.assert_array_equal(run_a.result.signals["q"], run_b.result.signals["q"])


def test_plant_switch_is_a_rollout_input_change_at_its_step():
    sc = load_scenario("example2_switch")
    sc = dataclasses.replace(sc, duration=2.0, switch={**sc.switch, "t_s": 1.0})
    base = dataclasses.replace(load_scenario("example1"), duration=2.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NonphysicalInertiaWarning)
        sw = run_scenario(sc, ["adrc"], with_floor=False)["adrc"]
    ex1 = run_scenario(base, ["adrc"], with_floor=False)["adrc"]
    a, b = sw.result.signals["tau_dist"], ex1.result.signals["tau_dist"]
    np.testing.assert_array_equal(a[:1000], b[:1000])          # Example 1 up to the switch
    # Example 2's Eq. 7 from the switch on: twice / three times Example 1's at the same state
    # is not exact (the motion differs after the switch), but the disturbance grows at once.
    assert np.abs(a[1000:1100]).mean() > 1.5 * np.abs(b[1000:1100]).mean()
    assert sw.result.meta["input_changes"] == [{"t_s": 1.0, "what": "plant switch"}]
    assert "recovery_s" in sw.metrics and sw.metrics["pre_switch_mte_deg"]["azimuth"] > 0


@pytest.mark.parametrize(("old", "new", "named"), [
    ("adapted_from_s = 5.0", "adapted_from_s = 50.0", "learning.adapted_from_s = 50.0"),
    ('controller = "nn_adrc"\nweights = "training"              # the Example-1 net '
     '(training.toml)', 'controller = "adrc"\nweights = "training"',
     "learning.nn_adrc_old.controller"),
    ('switch = { t_s = 3.0, weights = "training_example2" }',
     'switch = { t_s = 30.0, weights = "training_example2" }', "switch.t_s = 30.0"),
    ('switch = { t_s = 3.0, weights = "training_example2" }',
     'switch = { t_s = 3.0, weights = "nope" }', "switch.weights = 'nope'"),
    ("window_s = 5.0", "window_s = -1.0", "online: window_s = -1.0"),
    ("latency_steps = 200", "latency_steps = 0.1", "online: latency_steps = 0.1"),
    ('trainable = "output_layer"', 'trainable = "some"', "online: trainable"),
    ("threshold = 16.0", "threshold = 0.0", "online: detector.threshold"),
    ("decimation = 10\n", "", "missing field(s) ['decimation']"),
    ("probation_s = 1.0", "probation_s = 9.0", "probation_s = 9.0 must not exceed window_s"),
    ("online = true\n", "online = 1\n", "learning.nn_adrc_online.online = 1"),
])
def test_bad_adaptation_fields_are_named(tmp_path, old, new, named):
    text = (SCENARIO_DIR / "example2.toml").read_text()
    assert old in text, old
    path = tmp_path / "broken.toml"
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(ParameterError) as err:
        load_scenario(path)
    assert "broken.toml" in str(err.value) and named in str(err.value)


def test_switch_scenario_run_writes_updates_and_figures(tmp_path, monkeypatch, nets):
    monkeypatch.setattr(adaptation, "resolve_weights", lambda ref, nets_=None: nets[ref])
    path = tmp_path / "sw.toml"
    text = (SCENARIO_DIR / "example2_switch.toml").read_text()
    for key, value in TEST_ONLINE.items():
        if key != "detector":
            text = "\n".join(f"{key} = {json.dumps(value)}" if line.startswith(f"{key} =")
                             else line for line in text.splitlines())
    path.write_text(text.replace("t_s = 3.0", "t_s = 1.0"))
    out = tmp_path / "out"
    code = main(["run", str(path), "--controllers", "adrc,nn_adrc_online", "--duration", "2",
                 "--out", str(out), "--quiet", "--csv", "none"])
    assert code == 0
    m = json.loads((out / "metrics.json").read_text())["controllers"]
    assert set(m["nn_adrc_online"]["recovery_s"]) == {"azimuth", "elevation"}
    rows = (out / "nn_adrc_online_updates.csv").read_text().splitlines()
    assert rows[0].startswith("index,trigger,t_data_end_s") and len(rows) >= 2
    assert (out / "nn_adrc_online_online.png").stat().st_size > 0
    assert (out / "error.png").stat().st_size > 0


def test_fast_smoother_equals_the_estimators_rts_smoother():
    from adaptive.nn.online import rts_smoother
    from scenarios.runner import make_controller, setup_scenario

    setup = setup_scenario(dataclasses.replace(load_scenario("example1"), duration=0.5))
    est = make_controller("nn_adrc", setup, untrained=True).estimator
    t = np.arange(3000) * DT
    y = (np.column_stack([0.087 * np.sin(2 * np.pi * t), 0.05 * np.cos(2 * np.pi * 1.3 * t)])
         + np.random.default_rng(0).normal(0.0, 1e-5, (3000, 2)))
    ref = est.smooth(y)[:, :, 2]
    got = rts_smoother(est.F, est.K, est.C_rts)(y)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-8 * np.abs(ref).max())


def test_online_nets_act_within_their_output_bound(nets):
    run = online_run(nets, duration=1.0, output_bound=0.1)    # the net alone reaches 0.26
    du = run.result.signals["du_nn"]
    assert np.abs(du).max() <= 0.1 and np.isclose(np.abs(du).max(), 0.1)
    assert run.metrics["online"]["samples_at_output_bound"] == int(np.sum(np.abs(du) >= 0.1))


def trainer_run(nets, monkeypatch, nan_truth: bool, replay_s: float):
    """The IMU-fed Example 2's online role; every simulator-only channel of the chunks handed
    to the trainer replaced by NaN if ``nan_truth``. Returns the run, the trainer and the
    truth channels that were handed over."""
    original = InputSchedule.sink
    seen: dict = {"truth": set()}

    def sink(self):
        inner = original(self)
        seen["trainer"] = self.trainer

        def handed(start, signals):
            truth = TRUTH_SIGNALS & set(signals)
            seen["truth"] |= truth
            if nan_truth:           # a new dict: the other sinks keep the true values
                signals = {k: np.full_like(v, np.nan) if k in truth else v
                           for k, v in signals.items()}
            inner(start, signals)

        return handed if inner is not None else None

    monkeypatch.setattr(InputSchedule, "sink", sink)
    run = online_run(nets, scenario="example2_imu", replay_s=replay_s)
    monkeypatch.setattr(InputSchedule, "sink", original)
    return run, seen["trainer"], seen["truth"]


@pytest.mark.parametrize("replay_s", [0.0, 1.0])
def test_trainer_decides_the_same_with_every_truth_channel_nan(nets, monkeypatch, replay_s):
    run_t, trainer_t, handed = trainer_run(nets, monkeypatch, False, replay_s)
    run_n, trainer_n, _ = trainer_run(nets, monkeypatch, True, replay_s)
    # what the runner hands around holds the truth: the plant state, torques, tau_res
    assert {"q", "qd", "qdd", "tau_motor", "tau_dist", "current", "tau_res"} <= handed
    strip = ("compute_s", "late", "replay_s")
    recs_t, recs_n = ([{k: v for k, v in r.items() if k not in strip} for r in tr.records_table()]
                      for tr in (trainer_t, trainer_n))
    if replay_s:            # the closed-loop replay decided (on measured data only)
        assert any(np.isfinite(r["replay_ratio"]) for r in recs_t), recs_t
    else:
        assert any(r["status"] == "accepted" for r in recs_t), [r["reason"] for r in recs_t]
    assert json.dumps(recs_n) == json.dumps(recs_t)
    assert trainer_n.activations == trainer_t.activations
    np.testing.assert_array_equal(trainer_n.theta_, trainer_t.theta_)
    assert trainer_t.theta_.shape == (trainer_t.layout.size,) and np.all(np.isfinite(
        trainer_n.theta_))
    np.testing.assert_array_equal(run_n.result.signals["du_nn"], run_t.result.signals["du_nn"])
    assert run_n.result.meta["input_changes"] == run_t.result.meta["input_changes"]
    # the trainer's channels are real signals of the loop, none of them simulator truth
    assert set(TRAINER_SIGNALS) <= set(run_t.result.signals) - TRUTH_SIGNALS
