"""Tests of adaptive.controllers: the CTM with saturation, AdrcConfig tables, AdrcController."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from adaptive.adrc_blocks import AdrcGains, eso_step, td_step, wsef
from adaptive.controllers import AdrcConfig, AdrcController
from adaptive.controllers.base import ctm_with_saturation
from adaptive.hardware import TABLE_DIR
from adaptive.loop import LoopConfig
from codegen.validation import read_table

LIMITS = np.array([0.5, 0.375])  # k_t i_max of paper_hardware.toml [N m]
SHIPPED = read_table(TABLE_DIR / "controllers.toml")["adrc"]
CONTINUOUS = LoopConfig(dt=1e-3, mode="continuous", delay_steps=1, substeps=0)
DISCRETE = LoopConfig(dt=1e-3, mode="discrete", delay_steps=1, substeps=0)


@pytest.fixture(scope="module", params=["ideal", "coupled"])
def nominal(request, paper):
    """The paper's ideal CTM model, and a coupled one (products of inertia, CoG offsets)."""
    if request.param == "ideal":
        return paper.ideal()
    j_m = paper.J_m.copy()
    j_m[0, 1] = j_m[1, 0] = -3e-4
    j_m[1, 2] = j_m[2, 1] = 2e-4
    return paper.replace(J_m=j_m, r_Gm=[0.003, -0.0445, -0.01], r_Ga=[0.0, -0.005, 0.05])


@pytest.fixture(scope="module")
def ctm(model) -> ca.Function:
    q, qd, u = ca.SX.sym("q", 2), ca.SX.sym("qd", 2), ca.SX.sym("u", 2)
    base, p = ca.SX.sym("base", 12), ca.SX.sym("p", 27)
    tau, tau_sat, u_applied = ctm_with_saturation(model.symbolic["mass_bias"], q, qd, u, base,
                                                  p, LIMITS)
    return ca.Function("ctm", [q, qd, u, base, p], [tau, tau_sat, u_applied])


def eval_ctm(ctm, q, qd, u, base, nominal):
    return [np.asarray(v).ravel() for v in ctm(q, qd, u, base, nominal.to_vector())]


def random_state(rng):
    return rng.uniform(-0.5, 0.5, 2) * [0.7, 0.3], rng.uniform(-1.0, 1.0, 2)


# -- CTM with saturation ---------------------------------------------------------------------------
def test_ctm_below_limits_is_the_inverse_dynamics(ctm, model, nominal, rng):
    for k in range(20):
        q, qd = random_state(rng)
        u = rng.uniform(-30.0, 30.0, 2)
        base = np.zeros(12) if k % 2 else rng.uniform(-0.5, 0.5, 12)
        tau, tau_sat, u_applied = eval_ctm(ctm, q, qd, u, base, nominal)
        expected, _ = model.inverse(q, qd, u, base, nominal)
        assert np.all(np.abs(expected) < LIMITS)
        np.testing.assert_allclose(tau, expected, rtol=1e-12, atol=1e-14)
        np.testing.assert_array_equal(tau_sat, tau)
        np.testing.assert_array_equal(u_applied, u)


def test_ctm_above_limits_clips_and_reports_the_applied_acceleration(ctm, model, nominal, rng):
    coupled = nominal.J_m[0, 1] != 0.0
    for _ in range(20):
        q, qd = random_state(rng)
        base = rng.uniform(-0.5, 0.5, 12)
        u = np.array([rng.choice([-1, 1]) * rng.uniform(120.0, 400.0), rng.uniform(-20, 20)])
        tau, tau_sat, u_applied = eval_ctm(ctm, q, qd, u, base, nominal)
        np.testing.assert_allclose(tau, model.inverse(q, qd, u, base, nominal)[0], rtol=1e-12)
        assert abs(tau[0]) > LIMITS[0] and abs(tau[1]) < LIMITS[1]
        np.testing.assert_array_equal(tau_sat, np.clip(tau, -LIMITS, LIMITS))
        assert tau_sat[0] == np.sign(tau[0]) * LIMITS[0]
        # round trip: the nominal forward dynamics of tau_sat is u_applied
        qdd, _ = model.forward(q, qd, tau_sat, base, nominal)
        np.testing.assert_allclose(u_applied, qdd, rtol=1e-12, atol=1e-12)
        assert abs(u_applied[0]) < abs(u[0])
        assert np.sign(u_applied[0] - u[0]) == -np.sign(u[0])
        if coupled:  # the clipped azimuth torque changes the elevation acceleration too
            assert abs(u_applied[1] - u[1]) > 1e-3
        else:
            assert u_applied[1] == pytest.approx(u[1], abs=1e-12)


def test_controller_ctm_uses_td_states_and_base_only_if_fed(model, nominal, rng):
    """tau_ctm = inverse(v1, v2, u, base or 0, nominal) with u from the WSEF (Eq. 6)."""
    base = rng.uniform(-0.5, 0.5, 12)
    xc_num = np.concatenate([rng.uniform(-0.1, 0.1, 2), rng.uniform(-0.5, 0.5, 2),
                             rng.uniform(-0.1, 0.1, 2), rng.uniform(-0.5, 0.5, 2),
                             rng.uniform(-5.0, 5.0, 2)])
    for feed in (False, True):
        cfg = AdrcConfig.from_dict({**SHIPPED, "feed_base_motion": feed}, "test")
        ctrl = AdrcController(cfg, model, LIMITS, CONTINUOUS)
        xc, b, p = ca.SX.sym("xc", 10), ca.SX.sym("base", 12), ca.SX.sym("p", 27)
        _, _, sig = ctrl.command(xc, b, p, ca.SX(ctrl.params()))
        f = ca.Function("cmd", [xc, b, p], [sig["u"], sig["tau_ctm"], sig["v1"], sig["z3"]])
        u, tau, v1, z3 = (np.asarray(v).ravel() for v in f(xc_num, base, nominal.to_vector()))
        v1n, v2n, z1n, z2n, z3n = xc_num.reshape(5, 2)
        np.testing.assert_array_equal(v1, v1n)
        np.testing.assert_array_equal(z3, z3n)
        for j, g in enumerate(ctrl.gains):
            expected_u = (g.k1 * (v1n[j] - z1n[j]) + g.k2 * (v2n[j] - z2n[j]) - z3n[j]) / g.b0
            assert u[j] == pytest.approx(expected_u, rel=1e-12)
            assert u[j] == pytest.approx(float(wsef(v1n[j], v2n[j], z1n[j], z2n[j], z3n[j],
                                                    g)[1]), rel=1e-12)
        ctm_base = base if feed else np.zeros(12)
        np.testing.assert_allclose(tau, model.inverse(v1n, v2n, u, ctm_base, nominal)[0],
                                   rtol=1e-12, atol=1e-14)


def test_discrete_update_feeds_the_eso_the_delayed_acceleration(model, paper, rng):
    """With delay_steps = 1 the ESO sees the applied acceleration of the previous sample
    (the one acting on the plant) and stores the current one."""
    cfg = AdrcConfig.from_dict({**SHIPPED, "azimuth": {**SHIPPED["azimuth"], "h0": 1e-3},
                                "elevation": {**SHIPPED["elevation"], "h0": 1e-3}}, "test")
    ctrl = AdrcController(cfg, model, LIMITS, DISCRETE)
    assert ctrl.state_names[10:] == ("u_delay0_a", "u_delay0_e")
    xc, y, ref = ca.SX.sym("xc", 12), ca.SX.sym("y", 2), ca.SX.sym("ref", 2)
    b, p = ca.SX.sym("base", 12), ca.SX.sym("p", 27)
    xn, tau_sat, sig = ctrl.update(xc, y, ref, b, p, ca.SX(ctrl.params()))
    f = ca.Function("upd", [xc, y, ref, b, p], [xn, sig["u_applied"]])
    x_num = np.concatenate([rng.uniform(-0.01, 0.01, 10), [7.0, -3.0]])
    y_num, ref_num = rng.uniform(-0.01, 0.01, 2), rng.uniform(-0.02, 0.02, 2)
    xn_num, ua = (np.asarray(v).ravel() for v in f(x_num, y_num, ref_num, np.zeros(12),
                                                    paper.ideal().to_vector()))
    v1, v2, z1, z2, z3 = x_num[:10].reshape(5, 2)
    for j, g in enumerate(ctrl.gains):
        np.testing.assert_allclose([xn_num[j], xn_num[2 + j]],
                                   [float(v) for v in td_step(v1[j], v2[j], ref_num[j], g, 1e-3)],
                                   rtol=1e-12)
        expected = eso_step(z1[j], z2[j], z3[j], y_num[j], x_num[10 + j], g, 1e-3)
        np.testing.assert_allclose(xn_num[4 + j:10:2], [float(v) for v in expected], rtol=1e-12)
    np.testing.assert_array_equal(xn_num[10:], ua)


# -- AdrcConfig tables -----------------------------------------------------------------------------
def test_config_round_trips_and_forms_agree():
    bandwidth = AdrcConfig.from_dict(SHIPPED, "controllers.toml [adrc]")
    full = bandwidth.to_dict()
    assert set(full) == {"feed_base_motion", "azimuth", "elevation"}
    assert "beta01" in full["azimuth"] and "omega_o" not in full["azimuth"]
    again = AdrcConfig.from_dict(full, "round trip")
    assert again == bandwidth
    assert again.to_dict() == full
    # the bandwidth form is Gao's parameterisation: ESO poles at -50 rad/s, WSEF at -100 rad/s
    az = bandwidth.azimuth
    assert (az.beta01, az.k1, az.k2) == pytest.approx((150.0, 1e4, 200.0))
    assert az.beta03 == pytest.approx(50.0**3 * 0.002**0.75, rel=1e-12)
    assert bandwidth.elevation.beta01 == pytest.approx(300.0)
    # a full-form table written by hand is accepted as well
    hand = {"feed_base_motion": True, "azimuth": full["azimuth"],
            "elevation": {"r": 500.0, "h0": 0.01, "beta01": 100.0, "beta02": 300.0,
                          "beta03": 1000.0, "alpha1": 0.5, "alpha2": 0.25, "delta": 0.01,
                          "b0": 1.0, "k1": 400.0, "k2": 40.0}}
    cfg = AdrcConfig.from_dict(hand, "hand")
    assert cfg.feed_base_motion is True
    assert cfg.elevation == AdrcGains(**hand["elevation"])


@pytest.mark.parametrize(("change", "named"), [
    (lambda d: d.update(feedforward=True), "feedforward"),
    (lambda d: d.pop("feed_base_motion"), "feed_base_motion"),
    (lambda d: d.update(feed_base_motion=1), "feed_base_motion"),
    (lambda d: d.pop("elevation"), "elevation"),
    (lambda d: d["azimuth"].update(k1=10.0), "'k1'"),
    (lambda d: d["azimuth"].pop("b0"), "'b0'"),
    (lambda d: d["elevation"].update(omega_o=-5.0), "omega_o"),
])
def test_config_rejects_bad_bandwidth_tables(change, named):
    d = {**SHIPPED, "azimuth": dict(SHIPPED["azimuth"]), "elevation": dict(SHIPPED["elevation"])}
    change(d)
    with pytest.raises(ValueError, match=named) as info:
        AdrcConfig.from_dict(d, "my.toml [adrc]")
    assert "my.toml [adrc]" in str(info.value)


@pytest.mark.parametrize(("change", "named"), [
    (lambda g: g.update(beta04=1.0), "'beta04'"),
    (lambda g: g.pop("alpha2"), "'alpha2'"),
    (lambda g: g.update(delta=0.0), "delta"),
])
def test_config_rejects_bad_full_tables(change, named):
    full = AdrcConfig.from_dict(SHIPPED, "x").to_dict()
    change(full["elevation"])
    with pytest.raises(ValueError, match=named) as info:
        AdrcConfig.from_dict(full, "my.toml [adrc]")
    assert "my.toml [adrc].elevation" in str(info.value)


def test_discrete_mode_requires_h0_at_least_dt(model):
    cfg = AdrcConfig.from_dict(SHIPPED, "controllers.toml [adrc]")
    assert cfg.azimuth.h0 == 2e-4 < DISCRETE.dt
    AdrcController(cfg, model, LIMITS, CONTINUOUS)  # fine for the continuous TD
    with pytest.raises(ValueError, match=r"h0 = 0\.0002 s is below the sampling step") as info:
        AdrcController(cfg, model, LIMITS, DISCRETE)
    assert "azimuth" in str(info.value)
    only_az = AdrcConfig.from_dict({**SHIPPED, "azimuth": {**SHIPPED["azimuth"], "h0": 1e-3}},
                                   "x")
    with pytest.raises(ValueError, match="ADRC elevation: h0"):
        AdrcController(only_az, model, LIMITS, DISCRETE)
    both = AdrcConfig.from_dict({**SHIPPED, "azimuth": {**SHIPPED["azimuth"], "h0": 1e-3},
                                 "elevation": {**SHIPPED["elevation"], "h0": 1e-3}}, "x")
    ctrl = AdrcController(both, model, LIMITS, DISCRETE)
    assert len(ctrl.state_names) == 12
