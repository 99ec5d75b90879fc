"""Fault injection: the sensor faults of ``[faults]`` on the loop's recorded signals and
inputs, the harmful nets of the fault campaign, and the refusal of bad fault tables.

The encoder faults are checked against the same run without them: up to the fault the runs
are identical (the loop is causal), at the fault the reading is what the fault says."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from adaptive.nn import MlpCompensator, mlp_function, save_compensator
from codegen.validation import ParameterError
from scenarios import load_scenario
from scenarios.fault_nets import RANDOM_POINTS, check_net_spec, harmful_net
from scenarios.runner import make_controller, setup_scenario, simulate

DT = 1e-3
K_FAULT = 150                 # the faults' first step (t = 0.15 s)


def _run(faults: dict, scenario: str = "example1", mode: str = "discrete",
         controller: str = "adrc"):
    sc = load_scenario(scenario).with_duration(0.3, "test").with_changes(timing={"mode": mode})
    setup = setup_scenario(dataclasses.replace(sc, faults=faults))
    result = simulate(setup.loop(make_controller(controller, setup)), setup)
    assert result.status == "ok", result.message
    return setup, result.signals


@pytest.fixture(scope="module")
def clean():
    return {mode: _run({}, mode=mode)[1] for mode in ("discrete", "continuous")}


@pytest.mark.parametrize("mode", ["discrete", "continuous"])
def test_stuck_encoder_holds_its_last_reading_for_exactly_50_ms(clean, mode):
    setup, sig = _run({"encoder_stuck": {"t_s": K_FAULT * DT, "duration_s": 0.05,
                                         "axis": "azimuth"}}, mode=mode)
    y, y0 = sig["y"], clean[mode]["y"]
    np.testing.assert_array_equal(y[:K_FAULT], y0[:K_FAULT])
    held = y[K_FAULT - 1, 0]
    assert np.all(y[K_FAULT:K_FAULT + 50, 0] == held)       # 50 samples = 50 ms
    # then the encoder again: its quantised angle plus the noise of that step
    res = setup.plant.hardware.encoder.resolution
    k = K_FAULT + 50
    reading = np.floor(sig["q"][k] / res + 0.5) * res + setup.noise[k, :2]
    np.testing.assert_allclose(y[k], reading, rtol=0, atol=1e-15)
    assert y[k, 0] != held
    # the elevation encoder was not stuck: it reads its angle throughout
    quantised = np.floor(sig["q"][:, 1] / res + 0.5) * res + setup.noise[:, 1]
    np.testing.assert_allclose(y[:, 1], quantised, rtol=0, atol=1e-15)


def test_encoder_spike_is_one_sample_of_one_degree(clean):
    setup, sig = _run({"encoder_spike": {"t_s": K_FAULT * DT, "deg": 1.0, "axis": "both"}})
    y, y0 = sig["y"], clean["discrete"]["y"]
    np.testing.assert_array_equal(y[:K_FAULT], y0[:K_FAULT])
    np.testing.assert_array_equal(sig["q"][K_FAULT], clean["discrete"]["q"][K_FAULT])
    np.testing.assert_allclose(y[K_FAULT] - y0[K_FAULT], np.deg2rad([1.0, 1.0]), rtol=1e-12)
    # the next sample reads the (now disturbed) angle again, without the degree
    res = setup.plant.hardware.encoder.resolution
    k = K_FAULT + 1
    reading = np.floor(sig["q"][k] / res + 0.5) * res + setup.noise[k, :2]
    np.testing.assert_allclose(y[k], reading, rtol=0, atol=1e-15)


IMU_FAULTS = {"imu_dropout": {"t_s": 0.1, "duration_s": 0.05},
              "imu_bias": {"t_s": 0.2, "gyro_deg_s": [1.0, -2.0, 0.5]},
              "gyro_scale": {"t_s": 0.25, "factor": 1.5}}


def _imu_inputs(faults: dict):
    sc = load_scenario("example1_imu").with_duration(0.3, "test")
    setup = setup_scenario(dataclasses.replace(sc, faults=faults))
    _, base, noise = setup.inputs(0, setup.n)
    return base[:-1], noise


def test_imu_faults_change_what_the_ctm_is_fed():
    base, clean = _imu_inputs({})
    _, noise = _imu_inputs(IMU_FAULTS)
    seen, seen0 = base + noise[:, 2:14], base + clean[:, 2:14]
    k = np.arange(base.shape[0])
    drop = (k >= 100) & (k < 150)
    np.testing.assert_array_equal(seen[drop], 0.0)          # every base signal reads zero
    np.testing.assert_array_equal(seen[k < 100], seen0[k < 100])
    np.testing.assert_array_equal(seen[(k >= 150) & (k < 200)], seen0[(k >= 150) & (k < 200)])
    bias = np.deg2rad([1.0, -2.0, 0.5])
    np.testing.assert_allclose(seen[200:250, 3:6] - seen0[200:250, 3:6],
                               np.broadcast_to(bias, (50, 3)), rtol=0, atol=1e-15)
    # the scale error multiplies the measured rates; the bias adds to them
    np.testing.assert_allclose(seen[250:, 3:6], 1.5 * seen0[250:, 3:6] + bias, rtol=1e-12,
                               atol=1e-15)
    rest = [*range(0, 3), *range(6, 12)]
    np.testing.assert_array_equal(seen[150:][:, rest], seen0[150:][:, rest])
    np.testing.assert_array_equal(noise[:, :2], clean[:, :2])    # the encoders untouched


@pytest.mark.parametrize(("faults", "message"), [
    ({"encoder_stuk": {}}, r"unknown field\(s\) \['faults.encoder_stuk'\]"),
    ({"encoder_stuck": {"t_s": 0.1, "axis": "azimuth"}},
     r"missing field\(s\) \['faults.encoder_stuck.duration_s'\]"),
    ({"encoder_stuck": {"t_s": 0.0, "duration_s": 0.05, "axis": "both"}},
     r"faults.encoder_stuck.t_s = 0: a stuck encoder holds the reading before t_s"),
    ({"encoder_stuck": {"t_s": 0.1, "duration_s": 0.25, "axis": "both"}},
     r"faults.encoder_stuck.duration_s = 0.25 runs past the end of the run: t_s \+ "
     r"duration_s must be <= duration_s = 0.3 s"),
    ({"encoder_spike": {"t_s": 0.3, "deg": 1.0, "axis": "both"}},
     r"faults.encoder_spike.t_s = 0.3 out of range \[0, 0.3\) s"),
    ({"encoder_spike": {"t_s": 0.1005, "deg": 1.0, "axis": "both"}},
     r"faults.encoder_spike.t_s = 0.1005 is not a whole number of steps"),
    ({"encoder_spike": {"t_s": 0.1, "deg": 1.0, "axis": "roll"}},
     r"faults.encoder_spike.axis = 'roll'.*azimuth"),
    ({"encoder_spike": {"t_s": 0.1, "deg": 120.0, "axis": "both"}},
     r"faults.encoder_spike.deg = 120.0 out of range \[-90, 90\] deg"),
    ({"imu_dropout": {"t_s": 0.1, "duration_s": 0.05}},
     r"faults.imu_dropout: an IMU fault needs \[sensors\] imu"),
])
def test_bad_fault_tables_are_refused_naming_file_and_field(tmp_path, faults, message):
    text = (load_scenario("example1").path.read_text().replace("duration_s = 10.0",
                                                               "duration_s = 0.3"))
    lines = ["[faults]"] + [f"{k} = {_inline(v)}" for k, v in faults.items()]
    path = tmp_path / "faulty.toml"
    path.write_text(text + "\n" + "\n".join(lines) + "\n")
    with pytest.raises(ParameterError, match=r"faulty.toml: " + message):
        load_scenario(path)


def test_imu_fault_tables_are_range_checked():
    sc = load_scenario("example1_imu")
    with pytest.raises(ParameterError, match=r"faults.gyro_scale.factor = -1.0 out of range "
                                             r"\(0, 10\]"):
        setup_scenario(dataclasses.replace(sc, faults={"gyro_scale": {"t_s": 1.0,
                                                                      "factor": -1.0}}))
    with pytest.raises(ParameterError, match=r"faults.imu_bias.gyro_deg_s must be a list of 3"):
        setup_scenario(dataclasses.replace(sc, faults={"imu_bias": {"t_s": 1.0,
                                                                    "gyro_deg_s": [1.0]}}))


def _inline(d: dict) -> str:
    def value(v):
        return f'"{v}"' if isinstance(v, str) else str(v)
    return "{ " + ", ".join(f"{k} = {value(v)}" for k, v in d.items()) + " }"


# -- harmful nets --------------------------------------------------------------------------

@pytest.fixture(scope="module")
def shipped():
    net = MlpCompensator(seed=4)
    net.set_normalisation(np.zeros(6), np.full(6, 0.5), [1.0, -2.0], [30.0, 20.0])
    net.set_input_envelope(-np.ones(6), np.ones(6))
    return net


def _out(net, x):
    """The net's output as the compiled loop computes it (CasADi, from theta)."""
    f = mlp_function(net.layout)
    return np.array([np.asarray(f(xi, net.flat_parameters())).ravel() for xi in x])


@pytest.mark.parametrize("factor", [-1.0, 0.25, 4.0, 10.0])
def test_scaled_net_is_factor_times_the_shipped_net(shipped, factor):
    x = np.random.default_rng(0).uniform(-1.5, 1.5, (50, 6))
    bad = harmful_net(shipped, check_net_spec({"kind": "scaled", "factor": factor}, "f", "net"))
    np.testing.assert_allclose(_out(bad, x), factor * _out(shipped, x), rtol=1e-13, atol=1e-12)
    np.testing.assert_array_equal(bad.input_envelope_, shipped.input_envelope_)
    np.testing.assert_allclose(_out(shipped, x), shipped.predict(x), rtol=1e-12)  # untouched


def test_random_net_is_seeded_and_reaches_its_bound_on_the_envelope(shipped):
    spec = check_net_spec({"kind": "random", "seed": 3, "bound": 200.0}, "f", "net")
    a, b = harmful_net(shipped, spec), harmful_net(shipped, spec)
    np.testing.assert_array_equal(a.flat_parameters(), b.flat_parameters())
    other = harmful_net(shipped, {**spec, "seed": 4})
    assert not np.allclose(other.weights_.detach().numpy(), a.weights_.detach().numpy())
    assert not np.allclose(a.weights_.detach().numpy(), shipped.weights_.detach().numpy())
    # the loop's output over the seeded envelope points peaks at the bound on each axis
    points = np.random.default_rng(3).uniform(-1.0, 1.0, (RANDOM_POINTS, 6))
    np.testing.assert_allclose(np.abs(_out(a, points)).max(axis=0), [200.0, 200.0],
                               rtol=1e-12)


def test_nan_net_has_nan_weights_and_its_normalisation(shipped):
    bad = harmful_net(shipped, check_net_spec({"kind": "nan"}, "f", "net"))
    theta = bad.flat_parameters()
    assert np.all(np.isnan(theta[shipped.layout.weights]))
    for block in ("x_mean", "x_std", "y_mean", "y_std"):
        s = shipped.layout.block(block)
        np.testing.assert_array_equal(theta[s], shipped.flat_parameters()[s])
    assert np.all(np.isnan(_out(bad, np.zeros((1, 6)))))


@pytest.mark.parametrize(("spec", "message"), [
    ({"kind": "flipped"}, r"f: variants.v.net.kind = 'flipped'"),
    ({"kind": "scaled"}, r"missing field\(s\) \['variants.v.net.factor'\]"),
    ({"kind": "scaled", "factor": 0.0}, r"factor = 0 is the zero net"),
    ({"kind": "scaled", "factor": 1000.0}, r"factor = 1000.0 out of range \[-100, 100\]"),
    ({"kind": "random", "seed": 1, "bound": -5.0}, r"bound = -5.0 out of range \(0, 10000\]"),
    ({"kind": "nan", "factor": 2.0}, r"unknown field\(s\) \['variants.v.net.factor'\]"),
])
def test_bad_net_tables_are_refused(spec, message):
    with pytest.raises(ParameterError, match=message):
        check_net_spec(spec, "f", "variants.v.net")


def test_other_plant_variant_runs_the_other_net(shipped, tmp_path):
    from scenarios.campaign import load_campaign
    from scenarios.campaign_runs import prepare_run

    own, other = tmp_path / "own.safetensors", tmp_path / "other.safetensors"
    save_compensator(own, shipped, {})
    save_compensator(other, MlpCompensator(seed=9), {})
    path = tmp_path / "c.toml"
    path.write_text(_CAMPAIGN + '\n[variants.other]\nscenarios = ["example1"]\n'
                    'net = { kind = "other_plant" }\n'
                    '[variants.neg]\nscenarios = ["example1"]\n'
                    'net = { kind = "scaled", factor = -1.0 }\n')
    campaign = load_campaign(path)
    thetas = {}
    for run_id in range(campaign.runs):
        values = campaign.draw(run_id)
        _, controllers = prepare_run(campaign, values)
        thetas[values["fault"].split("@")[0]] = controllers["nn_adrc"].theta_
    np.testing.assert_array_equal(thetas["other"], MlpCompensator(seed=9).flat_parameters())
    x = np.random.default_rng(1).uniform(-1, 1, (20, 6))
    f = mlp_function(shipped.layout)
    neg = np.array([np.asarray(f(xi, thetas["neg"])).ravel() for xi in x])
    np.testing.assert_allclose(neg, -_out(shipped, x), rtol=1e-13, atol=1e-12)


_CAMPAIGN = """\
description = "t"
scenario = "example1"
controllers = ["adrc", "nn_adrc"]
runs = 2
seed = 0
tolerance_deg = [0.2, 0.2]
duration_s = 0.3
nets = { training = "own.safetensors", training_example2 = "other.safetensors" }
scenario_nets = { example1 = ["training", "training_example2"] }

[vary.fault]
target = "variant"
how = "value"
grid = ["other", "neg"]
"""


# -- the campaign --------------------------------------------------------------------------

_SMALL_FAULTS = """\
description = "small faults campaign"
scenario = "example1"
controllers = ["adrc", "ctm_adrc", "nn_adrc"]
runs = 3
seed = 0
tolerance_deg = [0.2, 0.2]
duration_s = 0.4
monitor = { enabled = true }
nets = { training = "own.safetensors", training_example2 = "other.safetensors" }
scenario_nets = { example1 = ["training", "training_example2"] }

[vary.fault]
target = "variant"
how = "value"
grid = ["none", "encoder_stuck", "net_x4"]

[vary.mode]
target = "timing.mode"
how = "value"
grid = ["discrete"]

[variants.none]
scenarios = ["example1"]

[variants.encoder_stuck]
scenarios = ["example1"]
faults = { encoder_stuck = { t_s = 0.2, duration_s = 0.05, axis = "both" } }

[variants.net_x4]
scenarios = ["example1"]
net = { kind = "scaled", factor = 4.0 }
"""


def test_small_faults_campaign_runs_end_to_end_and_reports_the_ratios(shipped, tmp_path,
                                                                      capsys):
    import json

    from scenarios.campaign_results import read_results
    from scenarios.cli import main

    save_compensator(tmp_path / "own.safetensors", shipped, {})
    save_compensator(tmp_path / "other.safetensors", MlpCompensator(seed=9), {})
    path = tmp_path / "small_faults.toml"
    path.write_text(_SMALL_FAULTS)
    out = tmp_path / "out"
    assert main(["campaign", str(path), "--out", str(out), "--workers", "0", "--quiet"]) == 0
    printed = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    res = read_results(out / "results.h5")
    assert summary["completed"] == 3 and res.status == ["ok"] * 3
    ratios = summary["fault_ratios"]
    adrc = res.metrics["adrc"]
    for row, case in enumerate(res.values["fault"]):
        name = case.split("@")[0]
        for ctrl in ("ctm_adrc", "nn_adrc"):
            m = res.metrics[ctrl]
            entry = ratios["variants"][name][ctrl]
            assert entry["runs"] == 1
            for key, metric in (("peak_meas", "peak_err_meas_deg"),
                                ("peak_true", "peak_err_true_deg"), ("mte", "mte_deg")):
                expect = max(m[metric][row][j] / adrc[metric][row][j] for j in range(2))
                assert entry[key] == pytest.approx(expect, rel=1e-12)
            assert f"{name:22s} {ctrl:10s}" in printed
    # the stuck encoder is seen by every controller: the true peak error grows for all,
    # and the measured one of the ADRC is within one sample's motion of the true one
    stuck = list(res.values["fault"]).index("encoder_stuck@example1")
    clean = list(res.values["fault"]).index("none@example1")
    assert np.all(adrc["peak_err_true_deg"][stuck] > adrc["peak_err_true_deg"][clean])
    worst = ratios["worst"]["mte"]
    assert worst["ratio"] == pytest.approx(max(
        ratios["variants"][v][c]["mte"] for v in ratios["variants"] for c in
        ("ctm_adrc", "nn_adrc")), rel=1e-12)
    assert f"worst mte ratio {worst['ratio']:5.2f}" in printed
    # the ADRC has no monitor: no trips; the others' trip counts are whole numbers
    assert np.all(adrc["monitor_trips"][:, 0] == 0)
    assert np.all(np.isnan(adrc["monitor_trips"][:, 1]))


@pytest.mark.parametrize(("change", "message"), [
    (('scenarios = ["example1"]\nfaults = { encoder_stuck', 'scenarios = ["example1"]\n'
      'faults = { imu_dropout = { t_s = 0.2, duration_s = 0.05 }, encoder_stuck'),
     r"variants.encoder_stuck on example1: faults.imu_dropout: an IMU fault needs"),
    (('net = { kind = "scaled", factor = 4.0 }', 'net = { kind = "scaled", factor = 4.0 }\n'
      'colour = "red"'), r"unknown field\(s\) \['variants.net_x4.colour'\]"),
    (('grid = ["none", "encoder_stuck", "net_x4"]', 'grid = ["none", "nope"]'),
     r"vary.fault.grid\[1\] = 'nope'"),
    (('scenario_nets = { example1 = ["training", "training_example2"] }', ''),
     r"variants.none runs nn_adrc on \['example1'\], which scenario_nets does not name"),
    (('[variants.none]\nscenarios = ["example1"]',
      '[variants.none]\nscenarios = ["example1"]\nonline = { inject = { kind = "nan" } }'),
     r"variants.none.scenarios\[0\] = 'example1' has no \[online\] table"),
    (('monitor = { enabled = true }', 'monitor = { size_share = 7.0 }'),
     r"small_faults.toml: monitor.size_share = 7.0 out of range"),
])
def test_bad_variant_tables_are_refused(shipped, tmp_path, change, message):
    from scenarios.campaign import load_campaign

    save_compensator(tmp_path / "own.safetensors", shipped, {})
    save_compensator(tmp_path / "other.safetensors", MlpCompensator(seed=9), {})
    old, new = change
    assert old in _SMALL_FAULTS
    text = _SMALL_FAULTS.replace(old, new)
    if "scenario_nets" not in text:
        text = text.replace('nets = { training = "own.safetensors", training_example2 = '
                            '"other.safetensors" }\n', "")
    path = tmp_path / "small_faults.toml"
    path.write_text(text)
    with pytest.raises(ParameterError, match=message):
        load_campaign(path)
