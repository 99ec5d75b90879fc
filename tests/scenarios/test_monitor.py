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
    """A net trained on 24 s of the training scenario with a short LM run (private cache):
    one that removes most of the disturbance it was trained on, as the monitor asks."""
    folder = tmp_path_factory.mktemp("nn")
    mp = pytest.MonkeyPatch()
    mp.setattr(training_mod, "nn_cache_dir", lambda: folder)
    scenario = dataclasses.replace(load_scenario("training"), duration=24.0)
    data, _ = collect_training_set(scenario)
    weights = train(data, TrainingConfig(stride=5, lm=LmConfig(max_iter=80)), seed=0).weights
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
    result, _ = run(short, net, {"error_bound_deg": [0.06, 0.06], "benefit_ratio": 0.0})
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
    result, ctrl = run(short, net, {"size_share": 0.1, "benefit_ratio": 0.0})
    event, k = first_trip(result)
    assert event["cause"] == "size"
    s = result.signals
    j = ("azimuth", "elevation").index(event["axis"])
    bound = 0.1 * short.plant.torque_limits[j]
    assert event["bound"] == pytest.approx(bound, rel=1e-12) and event["value"] > bound

    assert s["rta_gate"][k - 1, 0] == 1.0 and np.all(
        np.abs(_assist_torque(model, short, s, k - 1)) <= 0.1 * short.plant.torque_limits)
    gated_at(result, k)


def test_envelope_trip_when_an_input_leaves_the_training_range(net, short):
    ctrl = make_controller("nn_adrc", short, weights=net)
    assert ctrl.envelope_ is not None                     # stored with the trained weights
    hi = np.deg2rad(4.5)                                  # the 5 deg reference passes it
    ctrl.envelope_ = ctrl.envelope_.copy()
    ctrl.envelope_[:, 0] = [-hi, hi]
    ctrl.monitor_config = MonitorConfig.from_dict({"envelope_margin": 0.0, "benefit_ratio": 0.0},
                                                 "test")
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


def test_rate_trip_when_an_encoder_spike_kicks_the_net(net, model):
    """The rate check bounds the net's own motion: a 0.2 deg encoder spike kicks the
    estimator's acceleration, and the net's term with it, in the spike's sample."""
    spike = 500
    scenario = dataclasses.replace(load_scenario("example1"), duration=0.7)
    setup = setup_scenario(dataclasses.replace(scenario, faults={
        "encoder_spike": {"t_s": spike * DT, "deg": 0.2, "axis": "both"}}))
    result, _ = run(setup, net, {"error_bound_deg": [2.0, 2.0], "size_share": 1.0})
    event, k = first_trip(result)
    assert event["cause"] == "rate" and spike <= k <= spike + 1
    s = result.signals
    armed = int(np.flatnonzero(s["rta_gate"][:, 0] == 1.0)[0])
    torque = np.array([_assist_torque(model, setup, s, i) for i in range(armed, k)])
    bound = MonitorConfig().rate_share_per_s * DT * setup.plant.torque_limits
    assert np.all(np.abs(np.diff(torque, axis=0)) <= bound * (1 + 1e-9))
    j = ("azimuth", "elevation").index(event["axis"])
    assert event["bound"] == pytest.approx(bound[j], rel=1e-12) and event["value"] > bound[j]
    gated_at(result, k)


def test_a_weight_switch_is_bumpless_and_not_a_rate_trip(net, short):
    """New weights at once (blend_s = 0) or blended: the command does not step (the change
    enters z3), and the rate check, which bounds the net's own motion, does not trip."""
    ctrl = make_controller("nn_adrc", short, weights=net)
    negated = scaled(ctrl.theta_, ctrl.layout, -1.0)
    wide = {"error_bound_deg": [2.0, 2.0], "rollback_s": 0.0, "benefit_ratio": 0.0}
    jump, _ = run(short, net, {**wide, "blend_s": 0.0}, installs=[(SWITCH, negated)])
    assert not trips(jump)
    tau = jump.signals["tau_cmd"]
    typical = np.median(np.abs(np.diff(tau[SWITCH - 100:SWITCH], axis=0)), axis=0)
    assert np.all(np.abs(tau[SWITCH] - tau[SWITCH - 1]) <= 5 * typical)
    du = jump.signals["du_nn"]
    assert np.all(np.abs(du[SWITCH] + du[SWITCH - 1]) < 0.1 * np.abs(du[SWITCH - 1]))
    # blended over 100 ms the switch moves the term by 1/100 of the difference per step
    smooth, _ = run(short, net, {**wide, "blend_s": 0.1}, installs=[(SWITCH, negated)])
    assert not trips(smooth)
    du = smooth.signals["du_nn"]
    diff = 2 * np.abs(du[SWITCH - 1])                         # new - old ~ -2 old
    steps = np.abs(np.diff(du[SWITCH - 1:SWITCH + 110], axis=0))
    assert np.all(steps.max(axis=0) < 0.025 * diff)
    assert np.all(np.abs(du[SWITCH + 110]) > 0.5 * np.abs(du[SWITCH - 1]))  # it did switch
    np.testing.assert_allclose(smooth.signals["rta_gate"][SWITCH:SWITCH + 100, 1],
                               np.arange(1, 101) / 100, rtol=1e-9)


def _mean_squares(x, w, k0):
    """First-order average of ``x**2`` with weight ``w`` from sample ``k0`` on (zero before)."""
    out = np.zeros_like(x)
    m = np.zeros(x.shape[1])
    for k in range(k0, len(x)):
        m = m + w * (x[k] ** 2 - m)
        out[k] = m
    return out


def test_benefit_trip_when_the_assist_leaves_more_than_it_finds(net, short):
    """A negated net installed while armed doubles the disturbance the legacy ESO finds; the
    trip names the RMS the assist leaves and the bound (``tau = 20 ms``: the averages then
    forget the samples before the net armed, which the signals do not show raw)."""
    ctrl = make_controller("nn_adrc", short, weights=net)
    negated = scaled(ctrl.theta_, ctrl.layout, -1.0)
    cfg = {"benefit_tau_s": 0.02, "blend_s": 0.0, "rollback_s": 0.0,
           "error_bound_deg": [2.0, 2.0], "size_share": 1.0, "rate_share_per_s": 1e6}
    late = 700
    result, ctrl = run(short, net, cfg, installs=[(late, negated)])
    event, k = first_trip(result)
    assert event["cause"] == "benefit" and late <= k < late + 20
    s = result.signals
    armed = int(np.flatnonzero(s["rta_gate"][:, 0] == 1.0)[0])
    assert armed < late - 340                      # 17 averaging times before the install
    b0 = np.array([g.b0 for g in ctrl.gains])
    w = DT / 0.02
    left = _mean_squares(s["z3_legacy"] + b0 * s["du_nn"], w, armed)
    found = _mean_squares(s["z3_legacy"], w, armed)
    j = ("azimuth", "elevation").index(event["axis"])
    default = MonitorConfig()
    floor = np.array(default.benefit_floor)
    bound = np.sqrt(default.benefit_ratio ** 2 * found + floor ** 2)
    # at the trip sample the term is gated already: its raw value is the negated net's
    raw = -_net_output(ctrl.theta_, ctrl.layout, s, np.array([k]))[0]
    left_k = (1 - w) * left[k - 1] + w * (s["z3_legacy"][k] + b0 * raw) ** 2
    assert event["value"] == pytest.approx(np.sqrt(left_k[j]), rel=1e-6)
    assert event["bound"] == pytest.approx(bound[k, j], rel=1e-6)
    assert np.all(np.sqrt(left[armed:k]) <= bound[armed:k] * (1 + 1e-9))
    gated_at(result, k)


def _assist_torque(model, setup, s, i):
    """``M(v1) du`` of the applied term at sample ``i`` (the CTM's torque of it) [N m]."""
    q, qd = s["v1"][i], s["v2"][i]
    zero = model.inverse(q, qd, np.zeros(2), np.zeros(12), setup.nominal)[0]
    return model.inverse(q, qd, s["du_nn"][i], np.zeros(12), setup.nominal)[0] - zero


def test_a_trip_hands_over_to_the_legacy_adrc_without_a_step(net, short, model):
    """Held off, the assisted ESO's ``z3`` is the legacy ESO's, so the torque command moves at
    the trip by a small part of the assist torque it loses (what the two ESOs' lags differ by;
    measured 16 % / 2 % here), not by all of it."""
    result, _ = run(short, net, {**ERROR_ONLY, "error_bound_deg": [0.06, 0.06]})
    event, k = first_trip(result)
    s = result.signals
    off = s["rta_gate"][:, 0] == 0.0
    assert off[k]
    np.testing.assert_array_equal(s["z3"][off], s["z3_legacy"][off])
    lost = np.abs(_assist_torque(model, short, s, k - 1))
    jump = np.abs(s["tau_cmd"][k] - s["tau_cmd"][k - 1])
    assert np.all(lost > 0.01) and np.all(jump <= 0.25 * lost)


def test_a_negated_net_never_acts_and_leaves_the_adrc_alone(net, short):
    """The benefit check runs while the assist is held off (the legacy ESO's disturbance and
    the raw term), so a net that doubles the disturbance never joins; held off, NN-ADRC's
    command is the legacy ADRC's: the ADRC controller run alone gives the same torques."""
    result, _ = run(short, net, factor=-1.0)
    s = result.signals
    assert not trips(result)
    np.testing.assert_array_equal(s["rta_gate"][:, 0], 0.0)
    adrc = simulate(short.loop(make_controller("adrc", short)), short).signals
    np.testing.assert_allclose(s["tau_cmd"], adrc["tau_cmd"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(s["z3_legacy"], adrc["z3"], rtol=1e-12, atol=1e-10)


def _net_output(theta, layout, s, k):
    """The net of parameters ``theta`` on the recorded inputs of samples ``k`` (numpy)."""
    from adaptive.nn.mlp import MlpCompensator

    model = MlpCompensator.from_flat(layout, theta)
    x = np.hstack([s["r_hat"], s["rd_hat"], s["rdd_hat"]])[k]
    return model.predict(x)


#: The error check alone, which the net doubled crosses 20-40 ms after it acts (its peak
#: error 0.32 / 0.33 deg against the net's own 0.13 / 0.05 deg).
ERROR_ONLY = {"error_bound_deg": [0.2, 0.2], "size_share": 1.0, "rate_share_per_s": 1e6,
              "envelope_margin": 10.0, "benefit_ratio": 0.0}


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
    """NaN weights trip at once; the good net back re-arms after the dwell; the second trip
    (max_trips = 2) disables the assist for the rest of the run."""
    ctrl = make_controller("nn_adrc", short, weights=net)
    good = ctrl.theta_
    bad = good.copy()
    bad[ctrl.layout.block(f"b{ctrl.layout.n_layers}")][1] = np.nan
    result, ctrl = run(short, net, {"blend_s": 0.0, "max_trips": 2, "rollback_s": 0.0},
                       installs=[(300, bad), (400, good), (700, bad), (800, good)])
    assert [int(round(e["t"] / DT)) for e in trips(result)] == [300, 700]
    gate = result.signals["rta_gate"][:, 0]
    assert np.all(gate[300:500] == 0.0) and gate[650] == 1.0      # re-armed after the dwell
    np.testing.assert_array_equal(gate[700:], 0.0)
    block = monitor_block(ctrl, result)["monitor"]
    assert block["disabled_at_s"] == pytest.approx(0.7)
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


@pytest.mark.parametrize(("factor", "limit"), [(4.0, 1.1), (-1.0, 1.1), (2.0, 1.2)])
def test_a_harmful_net_stays_near_the_adrc_alone(net, harm, factor, limit):
    """With the monitor's defaults the benefit check keeps the net from acting: x4 and the
    negated net leave 9 and 4 times the disturbance's power. x2 leaves as much as it finds:
    armed where it passes the arming, it is not tripped (measured on this net: MTE 0.93 /
    0.96, peak 1.03 / 1.14 of the ADRC's)."""
    adrc = simulate(harm.loop(make_controller("adrc", harm)), harm)
    adrc_peak, adrc_mte = _peak_mte(adrc)
    guarded, _ = run(harm, net, factor=factor)
    free, _ = run(harm, net, {"enabled": False}, factor=factor)
    peak, mte = _peak_mte(guarded)
    free_peak, free_mte = _peak_mte(free)
    assert np.all(mte <= 1.1 * adrc_mte) and np.all(peak <= limit * adrc_peak)
    assert np.any(free_mte > 1.2 * adrc_mte) or np.any(free_peak > 1.2 * adrc_peak)


def test_a_well_behaved_net_does_not_trip_and_keeps_its_gain(net, harm):
    guarded, _ = run(harm, net)
    free, _ = run(harm, net, {"enabled": False})
    assert not trips(guarded)
    _, mte = _peak_mte(guarded)
    _, free_mte = _peak_mte(free)
    adrc = simulate(harm.loop(make_controller("adrc", harm)), harm)
    assert np.all(free_mte < 0.7 * _peak_mte(adrc)[1])         # the net helps
    # the monitor keeps that, but for its start: it arms after 0.2-0.26 s (measured 0.98 /
    # 1.06 of the free run's MTE over these 3 s)
    assert np.all(mte <= 1.08 * free_mte)


def test_ctm_adrc_dtau_is_gated_too(short):
    result, _ = run(short, None, {"error_bound_deg": [0.06, 0.06], "benefit_ratio": 0.0},
                    controller="ctm_adrc")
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
    shipped = load_scenario("example1").path.read_text().replace("[monitor]\nenabled = true\n",
                                                                  "")
    text = shipped + f"\n[monitor]\n{entry}\n"
    path = tmp_path / "mine.toml"
    path.write_text(text)
    with pytest.raises(ParameterError, match=f"mine.toml.*{message}"):
        load_scenario(path)
    ok = tmp_path / "ok.toml"
    ok.write_text(shipped + "\n[monitor]\nerror_bound_deg = [0.3, 0.2]\n")
    cfg = MonitorConfig.from_dict(load_scenario(ok).monitor, "ok")
    assert cfg.error_bound == pytest.approx(tuple(np.deg2rad([0.3, 0.2])))
    assert cfg.size_share == MonitorConfig().size_share
