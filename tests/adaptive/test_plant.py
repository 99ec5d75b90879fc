"""Tests of adaptive.plant.GimbalPlant: motor and Eq. 7 torques in the dynamics, encoder
quantisation, end stops (CasADi Functions built from the plant's SX expressions)."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from adaptive.disturbance import eq7_basis_numpy
from adaptive.hardware import load_hardware
from adaptive.plant import PLANT_SIGNALS, GimbalPlant

SCALE = np.array([2.0, 3.0])  # Eq. 7 scale factors (Example 2), to see that they act


@pytest.fixture(scope="module")
def plant(model, paper) -> GimbalPlant:
    """The paper's full (non-ideal, coupled) parameters with the paper hardware."""
    hw = load_hardware("paper_hardware", overrides={
        "disturbance": {"scale": {"azimuth": float(SCALE[0]), "elevation": float(SCALE[1])}}})
    return GimbalPlant(model, paper, hw)


@pytest.fixture(scope="module")
def rhs(plant) -> ca.Function:
    x, i = ca.SX.sym("x", 8), ca.SX.sym("i_cmd", 2)
    base, p, k = ca.SX.sym("base", 12), ca.SX.sym("p", 27), ca.SX.sym("k_dist", 76)
    k_t = ca.DM([m.k_t for m in plant.hardware.motors])
    x_dot, sig = plant.rhs(x, i * k_t, base, p, k)       # torque command for current i
    dqdd_dcur = ca.jacobian(sig["qdd"], x[4:6])
    return ca.Function("plant_rhs", [x, i, base, p, k],
                       [x_dot, *(sig[n] for n in PLANT_SIGNALS), dqdd_dcur],
                       ["x", "i_cmd", "base", "p", "k_dist"],
                       ["x_dot", *PLANT_SIGNALS, "dqdd_dcur"])


def random_base(rng: np.random.Generator) -> np.ndarray:
    """Base motion of flight size: attitude, rates, angular and linear accelerations."""
    scale = np.array([0.2, 0.2, 3.0, 0.8, 0.8, 0.8, 3.0, 3.0, 3.0, 2.0, 2.0, 2.0])
    return rng.uniform(-1.0, 1.0, 12) * scale


def eq7(plant: GimbalPlant, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    phi = eq7_basis_numpy(q, qd)
    d = plant.hardware.disturbance
    return d.scale * np.array([d.coefficients("azimuth") @ phi, d.coefficients("elevation") @ phi])


def call(rhs: ca.Function, plant: GimbalPlant, x, i_cmd, base) -> dict[str, np.ndarray]:
    out = rhs(x=x, i_cmd=i_cmd, base=base, p=plant.p(), k_dist=plant.k_dist())
    return {k: np.asarray(v.full()).ravel() if k != "dqdd_dcur" else np.asarray(v.full())
            for k, v in out.items()}


# -- motor and Eq. 7 torques ----------------------------------------------------------------------
def test_motor_torque_and_eq7_enter_forward_dynamics_exactly(plant, rhs, model, paper, rng):
    lim = paper.for_limits
    k_t = np.array([m.k_t for m in plant.hardware.motors])
    for _ in range(20):
        q = rng.uniform(-0.9, 0.9, 2) * lim
        qd = rng.uniform(-2.0, 2.0, 2)
        cur = rng.uniform(-2.5, 2.5, 2)
        x = np.concatenate([q, qd, cur, rng.uniform(-1e-3, 1e-3, 2)])
        base = random_base(rng)
        out = call(rhs, plant, x, rng.uniform(-2.0, 2.0, 2), base)
        t_d = eq7(plant, q, qd)
        np.testing.assert_array_equal(out["tau_motor"], k_t * cur)
        np.testing.assert_allclose(out["tau_dist"], t_d, rtol=1e-12, atol=1e-15)
        np.testing.assert_array_equal(out["tau_stop"], [0.0, 0.0])
        np.testing.assert_array_equal(out["contact"], [0.0, 0.0])
        np.testing.assert_array_equal(out["current"], cur)
        expected, _ = model.forward(q, qd, k_t * cur + t_d, base, paper)
        np.testing.assert_allclose(out["qdd"], expected, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(out["x_dot"][0:2], qd)
        np.testing.assert_array_equal(out["x_dot"][2:4], out["qdd"])
        # the current acts through k_t and the mass matrix only: d qdd / d i = M^-1 diag(k_t)
        M, _ = model.mass_bias(q, qd, base, paper)
        np.testing.assert_allclose(out["dqdd_dcur"], np.linalg.solve(M, np.diag(k_t)),
                                   rtol=1e-10, atol=1e-12)
    assert abs(M[0, 1]) > 1e-6  # the paper's full parameters couple the axes


def test_stop_torque_enters_dynamics_beyond_the_limit(plant, rhs, model, paper, rng):
    lim = paper.for_limits
    q = np.array([lim[0] + 0.02, -lim[1] - 0.01])
    qd = np.array([0.3, -0.2])  # both penetrating further
    cur = np.array([0.5, -0.4])
    x = np.concatenate([q, qd, cur, [0.0, 0.0]])
    base = random_base(rng)
    out = call(rhs, plant, x, [0.0, 0.0], base)
    stop = plant.hardware.end_stop
    expected_stop = np.array([-stop.stiffness * 0.02 - stop.damping * 0.3,
                              stop.stiffness * 0.01 + stop.damping * 0.2])
    np.testing.assert_allclose(out["tau_stop"], expected_stop, rtol=1e-12)
    np.testing.assert_array_equal(out["contact"], [1.0, 1.0])
    k_t = np.array([m.k_t for m in plant.hardware.motors])
    total = k_t * cur + eq7(plant, q, qd) + expected_stop
    np.testing.assert_allclose(out["qdd"], model.forward(q, qd, total, base, paper)[0],
                               rtol=1e-12, atol=1e-12)


def test_current_loop_rhs(plant, rhs):
    """PI current loop: L di/dt = kp (i_c - i) + ki xi - R i - k_e w, dxi/dt = i_c - i, with
    the current command clipped to i_max."""
    for j, motor in enumerate(plant.hardware.motors):
        i, w = 2.0, 1.5
        xi = (motor.resistance * i + motor.k_e * w) / motor.ki  # PI output holds i steady
        x = np.zeros(8)
        x[4 + j], x[6 + j], x[2 + j] = i, xi, w
        for i_cmd, i_c in ((i, i), (2.2, 2.2), (10.0, motor.i_max), (-10.0, -motor.i_max)):
            cmd = np.zeros(2)
            cmd[j] = i_cmd
            out = call(rhs, plant, x, cmd, np.zeros(12))
            v = motor.kp * (i_c - i) + motor.ki * xi
            assert abs(v) < motor.v_max
            di = (v - motor.resistance * i - motor.k_e * w) / motor.inductance
            assert out["x_dot"][4 + j] == pytest.approx(di, rel=1e-12, abs=1e-9)
            assert out["x_dot"][6 + j] == pytest.approx(i_c - i, rel=1e-12, abs=1e-12)
        cmd = np.zeros(2)
        cmd[j] = i
        assert call(rhs, plant, x, cmd, np.zeros(12))["x_dot"][4 + j] == pytest.approx(
            0.0, abs=1e-9)


# -- encoder ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def measure(plant) -> ca.Function:
    x, noise = ca.SX.sym("x", 8), ca.SX.sym("noise", 2)
    return ca.Function("measure", [x, noise], [plant.measure(x, noise)])


def test_encoder_quantises_to_multiples_of_the_resolution(plant, measure, paper, rng):
    counts = plant.hardware.encoder.counts_per_rev
    assert counts == 2**19
    res = 2 * math.pi / counts
    assert plant.hardware.encoder.resolution == pytest.approx(res, rel=1e-15)
    for _ in range(200):
        x = np.concatenate([rng.uniform(-1, 1, 2) * paper.for_limits, rng.normal(size=6)])
        y = np.asarray(measure(x, [0.0, 0.0])).ravel()
        n = y / res
        np.testing.assert_allclose(n, np.round(n), rtol=0, atol=1e-6)
        assert np.all(np.abs(y - x[:2]) <= 0.5 * res * (1 + 1e-9))
        noise = rng.normal(0.0, 1e-4, 2)
        y_noisy = np.asarray(measure(x, noise)).ravel()
        np.testing.assert_allclose(y_noisy - y, noise, rtol=0, atol=1e-15)
    # rounding to the nearest count, symmetric about zero
    x = np.zeros(8)
    for q, count in ((2.4, 2), (2.6, 3), (-2.4, -2), (-2.6, -3), (0.3, 0), (1e5 + 0.7, 1e5 + 1)):
        x[0], x[1] = q * res, -q * res
        y = np.asarray(measure(x, [0.0, 0.0])).ravel()
        np.testing.assert_allclose(y / res, [count, -count], rtol=0, atol=1e-6)


# -- end stops -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def stop(plant) -> ca.Function:
    q, qd = ca.SX.sym("q", 2), ca.SX.sym("qd", 2)
    tau, contact = plant.end_stop_torque(q, qd)
    return ca.Function("stop", [q, qd], [tau, contact])


def eval_stop(stop: ca.Function, q, qd) -> tuple[np.ndarray, np.ndarray]:
    tau, contact = stop(q, qd)
    return np.asarray(tau).ravel(), np.asarray(contact).ravel()


def test_end_stop_torque_cases(plant, stop, paper):
    k, c = plant.hardware.end_stop.stiffness, plant.hardware.end_stop.damping
    assert (k, c) == (50.0, 0.5)
    lim = paper.for_limits
    np.testing.assert_allclose(np.rad2deg(lim), [45.0, 20.0])
    d = 0.01
    cases = [  # (offset from the limit in units of d [+: beyond], rate, expected torque)
        (-50.0, 3.0, 0.0),          # inside the FOR, moving fast: nothing
        (-1.0, 5.0, 0.0),           # just inside
        (0.0, 5.0, 0.0),            # exactly at the limit
        (1.0, 0.0, -k * d),         # beyond, at rest: spring pushes back
        (1.0, 0.5, -k * d - c * 0.5),   # penetrating further: spring + damper
        (1.0, -0.4, -k * d + c * 0.4),  # leaving slowly: still pushes back, less
        (1.0, -2.0, 0.0),           # leaving fast: the damper would pull, clipped to 0
    ]
    for off, rate, expected in cases:
        for sign in (1.0, -1.0):  # upper stop and (mirrored) lower stop
            q = sign * (lim + off * d) if off > -50 else sign * 0.5 * lim
            tau, contact = eval_stop(stop, q, sign * np.array([rate, rate]))
            np.testing.assert_allclose(tau, sign * expected, rtol=1e-12, atol=1e-15,
                                       err_msg=f"offset {off} d, rate {rate}, side {sign}")
            np.testing.assert_array_equal(contact, [float(off > 0)] * 2)


def test_end_stop_never_pulls(plant, stop, paper, rng):
    k, c = plant.hardware.end_stop.stiffness, plant.hardware.end_stop.damping
    lim = paper.for_limits
    for _ in range(500):
        q = rng.uniform(-1.3, 1.3, 2) * lim
        qd = rng.uniform(-5.0, 5.0, 2)
        tau, contact = eval_stop(stop, q, qd)
        beyond = np.abs(q) > lim
        np.testing.assert_array_equal(contact, beyond.astype(float))
        np.testing.assert_array_equal(tau[~beyond], 0.0)
        pen = np.abs(q) - lim
        # opposes the penetration (or is zero), never more than spring + damper
        assert np.all(tau[beyond] * np.sign(q[beyond]) <= 0.0)
        assert np.all(np.abs(tau[beyond]) <= k * pen[beyond] + c * np.abs(qd[beyond]) + 1e-12)
        unclipped = -k * (q - np.sign(q) * lim) - c * qd
        pushes = beyond & (unclipped * np.sign(q) < 0)
        np.testing.assert_allclose(tau[pushes], unclipped[pushes], rtol=1e-12)
