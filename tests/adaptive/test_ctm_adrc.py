"""CTM-ADRC's torque difference against the model's inverse dynamics, per axis and per variant."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from adaptive.controllers import CtmAdrcConfig, CtmAdrcController, IdealCtmAdrcController
from adaptive.hardware import TABLE_DIR, load_hardware
from adaptive.loop import LoopConfig
from codegen.validation import read_table

LIMITS = np.array([50.0, 50.0])        # far above the commands here: no saturation
CONTINUOUS = LoopConfig(dt=1e-3, mode="continuous", delay_steps=1, substeps=0)
GAINS = [0.3, 0.8]                     # different per axis


@pytest.fixture(scope="module")
def nominal(paper):
    """A CTM model whose mass matrix and bias torques depend on the angles and rates (products
    of inertia, CoG offsets), so that where the second CTM is evaluated shows."""
    j_m = paper.J_m.copy()
    j_m[0, 1] = j_m[1, 0] = -3e-4
    j_m[1, 2] = j_m[2, 1] = 2e-4
    return paper.replace(J_m=j_m, r_Gm=[0.003, -0.0445, -0.01], r_Ga=[0.0, -0.005, 0.05])


@pytest.fixture(scope="module", params=[CtmAdrcController, IdealCtmAdrcController])
def controller(request, model):
    table = {**read_table(TABLE_DIR / "controllers.toml")["ctm_adrc"], "dtau_gain": GAINS}
    table.pop("base", None)
    table["adrc"] = read_table(TABLE_DIR / "controllers.toml")["adrc"]
    config = CtmAdrcConfig.from_dict(table, "test [ctm_adrc]")
    return request.param(config, model, LIMITS, CONTINUOUS,
                         load_hardware("paper_hardware").encoder)


def test_torque_difference_is_the_gain_times_the_two_ctms(controller, model, nominal, rng):
    """``dtau_j = g_j (T1 - T2)_j`` with ``T1`` the inverse dynamics at the TD's profile and the
    ADRC's command and ``T2`` at the plant's motion: the estimator's states (continuous mode),
    or the true motion for the ideal variant; the torque command is ``T1 + dtau``."""
    n_c = len(controller.state_names)
    xc_num = np.concatenate([rng.uniform(-0.1, 0.1, 2), rng.uniform(-0.5, 0.5, 2),
                             rng.uniform(-0.1, 0.1, 2), rng.uniform(-0.5, 0.5, 2),
                             rng.uniform(-5.0, 5.0, 2), rng.uniform(-0.2, 0.2, n_c - 10)])
    xc_num[list(controller.sampled_states)] = controller.monitor.armed_state()
    n = controller.estimator.n
    xe = xc_num[10:]
    truth_num = {"q": rng.uniform(-0.3, 0.3, 2), "qd": rng.uniform(-1, 1, 2),
                 "qdd": rng.uniform(-20, 20, 2)}
    xc, base, p = ca.SX.sym("xc", n_c), ca.SX.sym("base", 12), ca.SX.sym("p", 27)
    truth = {k: ca.SX.sym(k, 2) for k in truth_num}
    p_ctrl = controller.params()
    _, _, sig = controller.command(xc, base, p, ca.SX(p_ctrl), ca.SX.sym("y", 2), truth)
    f = ca.Function("cmd", [xc, base, p, *truth.values()],
                    [sig["u"], sig["dtau_ctm"], sig["tau_ctm"]])
    base_num = np.zeros(12)          # the shipped table does not feed the base to the CTM
    u, dtau, tau = (np.asarray(v).ravel() for v in f(xc_num, base_num, nominal.to_vector(),
                                                      *truth_num.values()))
    v1, v2 = xc_num[0:2], xc_num[2:4]
    if isinstance(controller, IdealCtmAdrcController):
        r, rd, rdd = truth_num["q"], truth_num["qd"], truth_num["qdd"]
    else:
        r, rd, rdd = xe[[0, n]], xe[[1, n + 1]], xe[[2, n + 2]]
    t1 = model.inverse(v1, v2, u, base_num, nominal)[0]
    t2 = model.inverse(r, rd, rdd, base_num, nominal)[0]
    assert np.all(np.abs(t1 - t2) > 1e-3)
    # the model's M(q) and h(q, qd) matter here: the same acceleration at the TD's profile
    at_profile = model.inverse(v1, v2, rdd, base_num, nominal)[0]
    assert np.all(np.abs(at_profile - t2) > 1e-6)      # vs the 1e-10 relative tolerance
    k = controller.param_names.index("dtau_gain_a")
    np.testing.assert_allclose(p_ctrl[k:k + 2], GAINS)
    np.testing.assert_allclose(dtau, np.array(GAINS) * (t1 - t2), rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(tau, t1 + dtau, rtol=1e-10, atol=1e-14)


def test_discrete_assist_reads_the_posterior_of_the_current_sample(model, nominal, rng):
    """Sampled, the second CTM sees the estimator's posterior at ``t_k`` (the fixed-gain step
    ``x = F x_prev + K (y_k - (F x_prev)_0)`` per axis with this sample's encoder angle), not
    the state stored from the previous sample."""
    from codegen.validation import merge_tables

    tables = read_table(TABLE_DIR / "controllers.toml")
    table = {**tables["ctm_adrc"], "dtau_gain": GAINS,
             "adrc": merge_tables(tables["adrc"], tables["adrc_discrete"])}
    table.pop("base", None)
    timing = LoopConfig(dt=1e-3, mode="discrete", delay_steps=1, substeps=0)
    ctrl = CtmAdrcController(CtmAdrcConfig.from_dict(table, "test"), model, LIMITS, timing,
                             load_hardware("paper_hardware").encoder)
    n_c, n, est = len(ctrl.state_names), ctrl.estimator.n, ctrl.estimator
    n_a = ctrl.n_adrc_states
    xc_num = np.concatenate([rng.uniform(-0.1, 0.1, n_a), rng.uniform(-0.2, 0.2, n_c - n_a)])
    xc_num[list(ctrl.sampled_states)] = ctrl.monitor.armed_state()
    y_num = rng.uniform(-0.1, 0.1, 2)
    xc, y, p = ca.SX.sym("xc", n_c), ca.SX.sym("y", 2), ca.SX.sym("p", 27)
    _, _, sig = ctrl.command(xc, ca.SX.zeros(12), p, ca.SX(ctrl.params()), y)
    f = ca.Function("cmd", [xc, y, p], [sig["u"], sig["dtau_ctm"],
                                        *(sig[k] for k in ("r_hat", "rd_hat", "rdd_hat"))])
    u, dtau, *hat = (np.asarray(v).ravel() for v in f(xc_num, y_num, nominal.to_vector()))
    post = np.empty((2, n))
    for j in range(2):
        prior = est.F @ xc_num[n_a + j * n:n_a + (j + 1) * n]
        post[j] = prior + est.K * (y_num[j] - prior[0])
    for k in range(3):
        np.testing.assert_allclose(hat[k], post[:, k], rtol=1e-10, atol=1e-12)
    t1 = model.inverse(xc_num[0:2], xc_num[2:4], u, np.zeros(12), nominal)[0]
    t2 = model.inverse(post[:, 0], post[:, 1], post[:, 2], np.zeros(12), nominal)[0]
    np.testing.assert_allclose(dtau, np.array(GAINS) * (t1 - t2), rtol=1e-10, atol=1e-14)
