"""The runtime-assurance monitor in the compiled loop: every check trips at the sample its bound
is crossed and gates the assist in that step, re-arming after the dwell, disabling after
repeated trips, the blended weight switch, harmful nets against the ADRC alone, the record in
the metrics and the ``[monitor]`` table's checks.

One short training run gives a well-behaved net; its output scaled or negated, NaN weights
and narrowed bounds are entries of ``p_ctrl``, so every case reuses one compiled loop per
timing mode.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from adaptive.controllers import MonitorConfig
from adaptive.nn import LmConfig, TrainingConfig
from codegen.validation import ParameterError
from scenarios import load_scenario
from scenarios import training as training_mod
from scenarios.runner import make_controller, monitor_block, setup_scenario, simulate
from scenarios.schedule import InputChange, InputSchedule
from scenarios.training import collect_training_set, train

DT = 1e-3
SWITCH = 500                 # sample of the weight installs (after the monitor has armed)


@pytest.fixture(scope="module")
def net(tmp_path_factory):
    """A net trained on 12 s of the training scenario with a short LM run (private cache)."""
    folder = tmp_path_factory.mktemp("nn")
    mp = pytest.MonkeyPatch()
    mp.setattr(training_mod, "nn_cache_dir", lambda: folder)
    scenario = dataclasses.replace(load_scenario("training"), duration=12.0)
    data, _ = collect_training_set(scenario)
    weights = train(data, TrainingConfig(stride=5, lm=LmConfig(max_iter=40)), seed=0).weights
    yield weights
    mp.undo()


def _setup(duration: float, mode: str = "continuous"):
    scenario = dataclasses.replace(load_scenario("example1"), duration=duration)
    if mode != "continuous":
        scenario = scenario.with_changes(timing={"mode": mode})
    return setup_scenario(scenario)


@pytest.fixture(scope="module")
def short():
    return _setup(1.0)


def scaled(theta, layout, factor):
    """The net's output times ``factor`` (its output normalisation scaled)."""
    out = np.array(theta)
    out[layout.block("y_mean")] *= factor
    out[layout.block("y_std")] *= abs(factor)
    if factor < 0:
        for name in (f"W{layout.n_layers}", f"b{layout.n_layers}"):
            out[layout.block(name)] *= -1
    return out


def run(setup, net, monitor=None, factor=1.0, installs=(), controller="nn_adrc",
        compiled=True):
    """One run with ``[monitor]`` entries ``monitor``, the net's output times ``factor`` and
    weights installed at ``(sample, theta)`` of ``installs``."""
    ctrl = make_controller(controller, setup, weights=net)
    ctrl.monitor_config = MonitorConfig.from_dict(monitor or {}, "test monitor")
    if factor != 1.0:
        ctrl.theta_ = scaled(ctrl.theta_, ctrl.layout, factor)
    schedule = None
    if installs:
        schedule = InputSchedule([InputChange(k, "test", theta=th) for k, th in installs],
                                 install=ctrl.install_weights,
                                 restore=ctrl.restore_weights)
    result = simulate(setup.loop(ctrl), setup, schedule=schedule, compiled=compiled)
    assert result.status == "ok"
    return result, ctrl


def trips(result):
    return [e for e in result.events if e["kind"] == "monitor_trip"]


def first_trip(result):
    events = trips(result)
    assert events, "the monitor did not trip"
    return events[0], int(round(events[0]["t"] / DT))


def gated_at(result, k):
    """The assist is off at sample ``k`` and was acting the sample before."""
    s = result.signals
    assert s["rta_gate"][k - 1, 0] > 0 and s["rta_gate"][k, 0] == 0.0
    np.testing.assert_array_equal(s["du_nn"][k], [0.0, 0.0])


def test_error_trip_fires_at_the_first_crossing_and_gates_in_that_step(net, short):
    bound = np.deg2rad(0.06)
    result, _ = run(short, net, {"error_bound_deg": [0.06, 0.06]})
    event, k = first_trip(result)
    s = result.signals
    err = np.abs(s["ref"] - s["y"])        # the measured error, not the true angle's
    armed = int(np.flatnonzero(s["rta_gate"][:, 0] > 0)[0])
    crossed = armed + int(np.flatnonzero((err[armed:] > bound).any(axis=1))[0])
    assert k == crossed and event["cause"] == "error"
    j = ("azimuth", "elevation").index(event["axis"])
    assert event["value"] == pytest.approx(err[k, j], rel=1e-12)
    assert event["bound"] == pytest.approx(bound, rel=1e-12)
    gated_at(result, k)
    # the record in metrics.json
    block = monitor_block(make_controller("nn_adrc", short, weights=net), result)["monitor"]
    assert block["n_trips"] == len(trips(result)) and block["trips"][0]["t"] == event["t"]


def test_size_trip_at_the_first_torque_above_its_share(net, short, model):
    result, ctrl = run(short, net, {"size_share": 0.1})
    event, k = first_trip(result)
    assert event["cause"] == "size"
    s = result.signals
    j = ("azimuth", "elevation").index(event["axis"])
    bound = 0.1 * short.plant.torque_limits[j]
    assert event["bound"] == pytest.approx(bound, rel=1e-12) and event["value"] > bound

    def torque(i):                       # M(v1) du of the acting (full-authority) term
        q, qd = s["v1"][i], s["v2"][i]
        zero = model.inverse(q, qd, np.zeros(2), np.zeros(12), short.nominal)[0]
        return np.abs(model.inverse(q, qd, s["du_nn"][i], np.zeros(12), short.nominal)[0]
                      - zero)

    assert s["rta_gate"][k - 1, 0] == 1.0 and np.all(torque(k - 1) <= 0.1
                                                     * short.plant.torque_limits)
    gated_at(result, k)


def test_envelope_trip_when_an_input_leaves_the_training_range(net, short):
    ctrl = make_controller("nn_adrc", short, weights=net)
    assert ctrl.envelope_ is not None                     # stored with the trained weights
    hi = np.deg2rad(4.5)                                  # the 5 deg reference passes it
    ctrl.envelope_ = ctrl.envelope_.copy()
    ctrl.envelope_[:, 0] = [-hi, hi]
    ctrl.monitor_config = MonitorConfig.from_dict({"envelope_margin": 0.0}, "test")
    result = simulate(short.loop(ctrl), short)
    event, k = first_trip(result)
    r = result.signals["r_hat"][:, 0]
    armed = int(np.flatnonzero(result.signals["rta_gate"][:, 0] > 0)[0])
    assert event == {**event, "cause": "envelope", "input": "r_a", "axis": "azimuth"}
    assert k == armed + int(np.flatnonzero(r[armed:] > hi)[0])
    assert event["value"] == pytest.approx(r[k], rel=1e-12)
    assert event["bound"] == pytest.approx(hi, rel=1e-12)
    gated_at(result, k)


def test_nan_weights_never_reach_the_torque(net, short):
    ctrl = make_controller("nn_adrc", short, weights=net)
    bad = ctrl.theta_.copy()
    bad[ctrl.layout.block(f"b{ctrl.layout.n_layers}")][1] = np.nan   # (a hidden ReLU, fmax,
    # would drop a NaN)
    result, _ = run(short, net, installs=[(SWITCH, bad)])
    event, k = first_trip(result)
    assert (k, event["cause"], event["value"]) == (SWITCH, "non_finite", None)
    s = result.signals
    assert np.isfinite(s["du_nn"]).all() and np.isfinite(s["tau_cmd"]).all()
    np.testing.assert_array_equal(s["du_nn"][SWITCH:], 0.0)      # and it never re-arms
    assert len(trips(result)) == 1


def test_rate_jump_trips_rearms_after_the_dwell_and_blending_does_not_trip(net, short):
    ctrl = make_controller("nn_adrc", short, weights=net)
    negated = scaled(ctrl.theta_, ctrl.layout, -1.0)
    wide = {"error_bound_deg": [2.0, 2.0], "rollback_s": 0.0}   # the rate check alone
    jump, _ = run(short, net, {**wide, "blend_s": 0.0}, installs=[(SWITCH, negated)])
    event, k = first_trip(jump)
    assert (k, event["cause"]) == (SWITCH, "rate")
    gated_at(jump, k)
    gate = jump.signals["rta_gate"][:, 0]
    # every check holds from SWITCH + 1 on: armed again after dwell_s = 0.1 s, in one step
    np.testing.assert_array_equal(gate[SWITCH:SWITCH + 100], 0.0)
    assert gate[SWITCH + 100] == 1.0 and len(trips(jump)) == 1
    # blended over 50 ms the same switch moves the term by 1/50 of the difference per step
    smooth, _ = run(short, net, wide, installs=[(SWITCH, negated)])
    assert not trips(smooth)
    du = smooth.signals["du_nn"]
    diff = 2 * np.abs(du[SWITCH - 1])                         # new - old ~ -2 old
    steps = np.abs(np.diff(du[SWITCH - 1:SWITCH + 60], axis=0))
    assert np.all(steps.max(axis=0) < 0.05 * diff)
    assert np.all(np.abs(du[SWITCH + 60]) > 0.5 * np.abs(du[SWITCH - 1]))   # it did switch
    np.testing.assert_allclose(smooth.signals["rta_gate"][SWITCH:SWITCH + 50, 1],
                               np.arange(1, 51) / 50, rtol=1e-9)


def _net_output(theta, layout, s, k):
    """The net of parameters ``theta`` on the recorded inputs of samples ``k`` (numpy)."""
    from adaptive.nn.mlp import MlpCompensator

    model = MlpCompensator.from_flat(layout, theta)
    x = np.hstack([s["r_hat"], s["rd_hat"], s["rdd_hat"]])[k]
    return model.predict(x)


#: The error check alone, which the net doubled crosses 20-40 ms after it acts (its peak
#: error 0.32 / 0.33 deg against the net's own 0.13 / 0.05 deg).
ERROR_ONLY = {"error_bound_deg": [0.2, 0.2], "size_share": 1.0, "rate_share_per_s": 1e6,
              "envelope_margin": 10.0}


def test_a_trip_soon_after_new_weights_rolls_them_back_in_that_sample(net, short):
    ctrl = make_controller("nn_adrc", short, weights=net)
    good = ctrl.theta_
    bad = scaled(good, ctrl.layout, 2.0)
    result, _ = run(short, net, {**ERROR_ONLY, "blend_s": 0.0}, installs=[(SWITCH, bad)])
    event, k = first_trip(result)
    assert SWITCH < k < SWITCH + 1000                       # within rollback_s = 1 s
    s = result.signals
    blend = s["rta_gate"][:, 1]
    np.testing.assert_array_equal(blend[SWITCH:k], 1.0)     # the new net acted (blend_s = 0)
    np.testing.assert_array_equal(blend[k:], 0.0)           # rolled back at the trip, for good
    # once armed again, the term is the previous net's on the inputs it sees
    after = k + np.flatnonzero(s["rta_gate"][k:, 0] == 1.0)
    assert after.size > 100
    np.testing.assert_allclose(s["du_nn"][after], _net_output(good, ctrl.layout, s, after),
                               rtol=1e-9, atol=1e-12)
    before = np.arange(SWITCH, k)
    np.testing.assert_allclose(s["du_nn"][before], _net_output(bad, ctrl.layout, s, before),
                               rtol=1e-9, atol=1e-12)


def test_a_later_install_blends_in_from_the_net_acting_after_a_rollback(net, short):
    ctrl = make_controller("nn_adrc", short, weights=net)
    good = ctrl.theta_
    bad, half = scaled(good, ctrl.layout, 2.0), scaled(good, ctrl.layout, 0.5)
    second = 900
    result, _ = run(short, net, {**ERROR_ONLY, "rollback_s": 0.2},
                    installs=[(SWITCH, bad), (second, half)])
    _, k = first_trip(result)
    assert k < second
    s = result.signals
    b = s["rta_gate"][second:second + 10, 1]
    np.testing.assert_allclose(b, np.arange(1, 11) / 50, rtol=1e-9)
    idx = np.arange(second, second + 10)
    want = ((1 - b)[:, None] * _net_output(good, ctrl.layout, s, idx)
            + b[:, None] * _net_output(half, ctrl.layout, s, idx))
    auth = s["rta_gate"][idx, 0][:, None]
    np.testing.assert_allclose(s["du_nn"][idx], auth * want, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("case", ["late trip", "not revertible"])
def test_no_rollback_after_rollback_s_or_for_weights_that_came_back(net, short, case):
    ctrl = make_controller("nn_adrc", short, weights=net)
    bad = scaled(ctrl.theta_, ctrl.layout, 2.0)
    cfg = {**ERROR_ONLY, "blend_s": 0.0,
           "rollback_s": 0.01 if case == "late trip" else 1.0}
    ctrl.monitor_config = MonitorConfig.from_dict(cfg, "test")
    schedule = InputSchedule([InputChange(SWITCH, "test", theta=bad)],
                             install=lambda p, th, rev: ctrl.install_weights(
                                 p, th, rev and case != "not revertible"),
                             restore=ctrl.restore_weights)
    result = simulate(short.loop(ctrl), short, schedule=schedule)
    _, k = first_trip(result)
    assert k > SWITCH + 10
    np.testing.assert_array_equal(result.signals["rta_gate"][SWITCH:, 1], 1.0)
    assert not any("rollback" in what for _, what in schedule.applied)


def test_repeated_trips_disable_the_assist_for_the_run(net, short):
    ctrl = make_controller("nn_adrc", short, weights=net)
    negated = scaled(ctrl.theta_, ctrl.layout, -1.0)
    result, ctrl = run(short, net, {"blend_s": 0.0, "max_trips": 2, "rollback_s": 0.0,
                                    "error_bound_deg": [2.0, 2.0]},
                       installs=[(300, negated), (SWITCH, ctrl.theta_)])
    assert [int(round(e["t"] / DT)) for e in trips(result)] == [300, SWITCH]
    np.testing.assert_array_equal(result.signals["rta_gate"][SWITCH:, 0], 0.0)
    block = monitor_block(ctrl, result)["monitor"]
    assert block["disabled_at_s"] == pytest.approx(SWITCH * DT)
    assert [e["trip"] for e in block["trips"]] == [1, 2]


@pytest.mark.parametrize("mode", ["continuous", "discrete"])
def test_compiled_loop_equals_python_step_through_trips(net, mode):
    setup = _setup(0.6, mode)
    a, _ = run(setup, net, {"error_bound_deg": [0.06, 0.06], "dwell_s": 0.05})
    b, _ = run(setup, net, {"error_bound_deg": [0.06, 0.06], "dwell_s": 0.05}, compiled=False)
    assert len(trips(a)) >= 1 and trips(a) == trips(b)
    for name in a.signals:
        np.testing.assert_allclose(a.signals[name], b.signals[name], rtol=1e-12, atol=1e-12,
                                   err_msg=name)


@pytest.fixture(scope="module")
def harm():
    return _setup(3.0)


def _peak_mte(result):
    err = np.rad2deg(np.abs(result.signals["ref"] - result.signals["y"]))
    return err.max(axis=0), err.mean(axis=0)


@pytest.mark.parametrize("factor", [4.0, -1.0])
def test_a_harmful_net_stays_near_the_adrc_alone(net, harm, factor):
    """With the error bound at 1.2 x the ADRC's own peak error in the scenario."""
    adrc = simulate(harm.loop(make_controller("adrc", harm)), harm)
    adrc_peak, adrc_mte = _peak_mte(adrc)
    bound = {"error_bound_deg": (1.2 * adrc_peak).tolist()}
    guarded, _ = run(harm, net, bound, factor=factor)
    free, _ = run(harm, net, {**bound, "enabled": False}, factor=factor)
    peak, mte = _peak_mte(guarded)
    _, free_mte = _peak_mte(free)
    assert trips(guarded) and not trips(free)
    # measured: x4 MTE 1.11 / 1.09 and peak 1.21 / 1.66 of the ADRC's (unguarded 30 / 77
    # and 37 / 71); negated 1.05 / 1.09 and 1.21 / 1.32 (unguarded MTE 2.1 / 1.7)
    assert np.all(mte <= 1.15 * adrc_mte) and np.all(peak <= 1.7 * adrc_peak)
    assert np.any(free_mte > 1.5 * adrc_mte)            # what the monitor prevented


def test_a_well_behaved_net_does_not_trip_and_keeps_its_gain(net, harm):
    guarded, _ = run(harm, net)
    free, _ = run(harm, net, {"enabled": False})
    assert not trips(guarded)
    _, mte = _peak_mte(guarded)
    _, free_mte = _peak_mte(free)
    adrc = simulate(harm.loop(make_controller("adrc", harm)), harm)
    assert np.all(free_mte < 0.7 * _peak_mte(adrc)[1])         # the net helps
    assert np.all(mte <= 1.05 * free_mte)                     # the monitor keeps that


def test_ctm_adrc_dtau_is_gated_too(short):
    result, _ = run(short, None, {"error_bound_deg": [0.06, 0.06]}, controller="ctm_adrc")
    event, k = first_trip(result)
    assert event["cause"] == "error"
    s = result.signals
    assert s["rta_gate"][k - 1, 0] > 0 and s["rta_gate"][k, 0] == 0.0
    np.testing.assert_array_equal(s["dtau_ctm"][k], [0.0, 0.0])


@pytest.mark.parametrize(("entry", "message"), [
    ("colour = 1", "unknown"),
    ("size_share = 1.5", "monitor.size_share"),
    ("error_bound_deg = [0.5]", "monitor.error_bound_deg"),
    ("max_trips = 0", "monitor.max_trips"),
    ("dwell_s = -1.0", "monitor.dwell_s"),
])
def test_monitor_table_errors_name_the_file_and_field(tmp_path, entry, message):
    text = load_scenario("example1").path.read_text() + f"\n[monitor]\n{entry}\n"
    path = tmp_path / "mine.toml"
    path.write_text(text)
    with pytest.raises(ParameterError, match=f"mine.toml.*{message}"):
        load_scenario(path)
    ok = tmp_path / "ok.toml"
    ok.write_text(load_scenario("example1").path.read_text()
                  + "\n[monitor]\nerror_bound_deg = [0.3, 0.2]\n")
    cfg = MonitorConfig.from_dict(load_scenario(ok).monitor, "ok")
    assert cfg.error_bound == pytest.approx(tuple(np.deg2rad([0.3, 0.2])))
    assert cfg.size_share == MonitorConfig().size_share
