"""NN-ADRC's compensating acceleration: an independent NumPy forward pass of the flat ``theta``
read from ``p_ctrl``, its clip, the ESO's share, and the estimator inputs it reads."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from adaptive.controllers import NnAdrcConfig, NnAdrcController
from adaptive.hardware import TABLE_DIR, load_hardware
from adaptive.loop import LoopConfig
from codegen.validation import read_table

LIMITS = np.array([50.0, 50.0])        # far above the commands here: no saturation
CONTINUOUS = LoopConfig(dt=1e-3, mode="continuous", delay_steps=1, substeps=0)


def make(model, eso_input: str = "adrc") -> NnAdrcController:
    tables = read_table(TABLE_DIR / "controllers.toml")
    table = {**tables["nn_adrc"], "adrc": tables["adrc"], "eso_input": eso_input}
    table.pop("base", None)
    return NnAdrcController(NnAdrcConfig.from_dict(table, "test [nn_adrc]"), model, LIMITS,
                            CONTINUOUS, load_hardware("paper_hardware").encoder)


def numpy_mlp(x, theta, layout):
    """Row-major W_k, ReLU hidden layers, normalised inputs and outputs (MlpLayout order)."""
    def blk(name):
        return theta[layout.block(name)]

    h = (x - blk("x_mean")) / blk("x_std")
    for k, (rows, cols) in enumerate(layout.layer_shapes, start=1):
        h = blk(f"W{k}").reshape(rows, cols) @ h + blk(f"b{k}")
        if k < layout.n_layers:
            h = np.maximum(h, 0.0)
    return h * blk("y_std") + blk("y_mean")


@pytest.mark.parametrize("bound", [None, 0.5])
def test_compensating_acceleration_is_the_network_of_the_estimates(model, paper, rng, bound):
    ctrl = make(model)
    ctrl.output_bound = bound
    lay = ctrl.layout
    theta = rng.normal(0.0, 1.0, lay.size)
    theta[lay.block("x_std")] = rng.uniform(0.5, 2.0, lay.n_in)
    theta[lay.block("y_mean")] = [1.5, -1.5]           # one output above, one below the clip
    theta[lay.block("y_std")] = [0.2, 0.3]
    ctrl.theta_ = theta
    n_c, n = len(ctrl.state_names), ctrl.estimator.n
    xc_num = np.concatenate([rng.uniform(-0.1, 0.1, 10), rng.uniform(-1.0, 1.0, n_c - 10)])
    xc_num[list(ctrl.sampled_states)] = ctrl.monitor.armed_state()    # the assist acting
    xc, p = ca.SX.sym("xc", n_c), ca.SX.sym("p", 27)
    _, _, sig = ctrl.command(xc, ca.SX.zeros(12), p, ca.SX(ctrl.params()), ca.SX.sym("y", 2))
    f = ca.Function("cmd", [xc, p], [sig["du_nn"], sig["u"], sig["u_applied"], sig["tau_ctm"]])
    du, u, u_eso, tau = (np.asarray(v).ravel() for v in f(xc_num, paper.ideal().to_vector()))
    xe = xc_num[10:]
    x = np.concatenate([xe[[0, n]], xe[[1, n + 1]], xe[[2, n + 2]]])   # PAPER_INPUTS order
    want = numpy_mlp(x, theta, lay)
    if bound is not None:
        assert want[0] > bound and want[1] < -bound
        want = np.clip(want, -bound, bound)
    np.testing.assert_allclose(du, want, rtol=1e-10, atol=1e-12)
    # the CTM acts on u + du; the ESO is told the ADRC's part only (eso_input = "adrc")
    np.testing.assert_allclose(u_eso, u, rtol=1e-10, atol=1e-12)
    q, qd = xc_num[0:2], xc_num[2:4]
    np.testing.assert_allclose(tau, model.inverse(q, qd, u + du, np.zeros(12),
                                                  paper.ideal())[0], rtol=1e-10, atol=1e-14)


def test_total_eso_input_tells_the_eso_the_whole_command(model, paper, rng):
    ctrl = make(model, "total")
    theta = ctrl.null_theta(ctrl.layout)
    theta[ctrl.layout.block("y_mean")] = [2.0, -3.0]          # a constant du
    ctrl.theta_ = theta
    assert ctrl.params()[ctrl.n_adrc_params] == 1.0
    assert make(model).params()[ctrl.n_adrc_params] == 0.0
    n_c = len(ctrl.state_names)
    xc, p = ca.SX.sym("xc", n_c), ca.SX.sym("p", 27)
    _, _, sig = ctrl.command(xc, ca.SX.zeros(12), p, ca.SX(ctrl.params()), ca.SX.sym("y", 2))
    f = ca.Function("cmd", [xc, p], [sig["u"], sig["u_applied"]])
    xc_num = rng.uniform(-0.1, 0.1, n_c)
    xc_num[list(ctrl.sampled_states)] = ctrl.monitor.armed_state()
    u, u_eso = (np.asarray(v).ravel() for v in f(xc_num, paper.ideal().to_vector()))
    np.testing.assert_allclose(u_eso, u + [2.0, -3.0], rtol=1e-10)
