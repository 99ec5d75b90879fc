"""Closed-loop linearisation: the Jacobian of ClosedLoop.step with a double-integrator plant
against its analytic linearisation (both timing modes), unstable loops, the quantiser guard,
and the real gimbal loop against the linear analysis's prediction."""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest

from adaptive.adrc_blocks import AdrcGains
from adaptive.controllers import AdrcConfig, AdrcController
from adaptive.loop import ClosedLoop, LoopConfig
from analysis.closed_loop_linear import (
    axis_mechanics,
    identity_measurement_loop,
    linear_prediction,
    linearise_closed_loop,
    match_eigenvalues,
    plant_gain_ratio,
    rk4_factor,
)

J = 0.004          # inertia of the test plant [kg m^2]
DT = 1e-3
N_SUB = 2
GAINS = (AdrcGains.from_bandwidth(60.0, 25.0, r=500.0, h0=1e-3, delta=0.002, b0=1.3),
         AdrcGains.from_bandwidth(90.0, 40.0, r=800.0, h0=2e-3, delta=0.003, b0=0.8))


@dataclasses.dataclass(frozen=True)
class DoubleIntegratorPlant:
    """Test double of GimbalPlant: q'' = tau / J per axis, identity measurement."""

    quantize: bool = False
    n_states = 4
    state_names = ("q_a", "q_e", "qd_a", "qd_e")
    torque_limits = np.array([1e3, 1e3])

    def p(self):
        return np.zeros(1)

    def k_dist(self):
        return np.zeros(1)

    def substeps(self, dt):
        return N_SUB

    def initial_state(self, q0=None):
        x = np.zeros(4)
        if q0 is not None:
            x[:2] = q0
        return x

    def measure(self, x, noise):
        return x[0:2] + noise

    def rhs(self, x, tau, base, p, k_dist):
        qdd = tau / J
        zero = ca.SX.zeros(2)
        signals = {"qdd": qdd, "tau_motor": tau, "tau_dist": zero, "tau_stop": zero,
                   "current": zero, "contact": zero}
        return ca.vertcat(x[2:4], qdd), signals


class _Model:
    """The CTM of the test plant: M = J I, no bias torque."""

    def __init__(self):
        q, qd, base, p = (ca.SX.sym(n, k) for n, k in (("q", 2), ("qd", 2), ("b", 12),
                                                       ("p", 1)))
        self.symbolic = {"mass_bias": ca.Function("mb", [q, qd, base, p],
                                                  [J * ca.SX.eye(2), ca.SX.zeros(2)])}


def make_loop(mode: str, delay: int = 1, gains: tuple[AdrcGains, ...] = GAINS) -> ClosedLoop:
    # the classical RK4 scheme, whose step matrix is rk4_matrix of the analytic one
    cfg = LoopConfig(dt=DT, mode=mode, delay_steps=delay, substeps=N_SUB, scheme="rk4")
    plant = DoubleIntegratorPlant()
    ctrl = AdrcController(AdrcConfig(*gains, feed_base_motion=False), _Model(),
                          plant.torque_limits, cfg)
    return ClosedLoop(plant, ctrl, cfg)


def linearise(loop: ClosedLoop, q_ref=(0.1, -0.05)):
    return linearise_closed_loop(loop, np.array(q_ref), np.zeros(12), np.zeros(1), np.zeros(1),
                                 np.zeros(1), loop.controller.params())


def eso_linear(g: AdrcGains) -> tuple[float, float, float]:
    """Eq. 4 in the fal linear zone: fal(e) = e delta^(alpha - 1)."""
    return (g.beta01, g.beta02 * g.delta ** (g.alpha1 - 1), g.beta03 * g.delta ** (g.alpha2 - 1))


def continuous_matrix() -> np.ndarray:
    """d/dt of X = [q(2), qd(2), v1(2), v2(2), z1(2), z2(2), z3(2)], by hand."""
    a = np.zeros((14, 14))
    for j, g in enumerate(GAINS):
        q, qd, v1, v2, z1, z2, z3 = (j + 2 * k for k in range(7))
        l1, l2, l3 = eso_linear(g)
        u = np.zeros(14)                          # u = (k1 (v1 - z1) + k2 (v2 - z2) - z3)/b0
        u[[v1, z1, v2, z2, z3]] = np.array([g.k1, -g.k1, g.k2, -g.k2, -1.0]) / g.b0
        a[q, qd] = 1.0
        a[qd] = u                                  # the CTM makes q'' = u exactly
        a[v1, v2] = 1.0                            # fhan linear zone: -(v1 - r)/h0^2 - 2 v2/h0
        a[v2, v1], a[v2, v2] = -1.0 / g.h0**2, -2.0 / g.h0
        a[z1, z2], a[z1, z1], a[z1, q] = 1.0, -l1, l1
        a[z2] = g.b0 * u
        a[z2, z3] += 1.0
        a[z2, z1] -= l2
        a[z2, q] += l2
        a[z3, z1], a[z3, q] = -l3, l3
    return a


def discrete_matrix() -> np.ndarray:
    """X+ for X = [q, qd, v1, v2, z1, z2, z3, u_ctrl_buf (2), tau_loop_buf (2)], delay 1."""
    n = 18
    a = np.zeros((n, n))
    h = DT
    for j, g in enumerate(GAINS):
        q, qd, v1, v2, z1, z2, z3, ub, tb = (j + 2 * k for k in range(9))
        l1, l2, l3 = eso_linear(g)
        u = np.zeros(n)
        u[[v1, z1, v2, z2, z3]] = np.array([g.k1, -g.k1, g.k2, -g.k2, -1.0]) / g.b0
        # plant: the held torque of the loop buffer, integrated exactly (RK4 is exact here)
        a[q, q], a[q, qd], a[q, tb] = 1.0, h, h**2 / 2 / J
        a[qd, qd], a[qd, tb] = 1.0, h / J
        # Han's discrete TD in its linear zone
        a[v1, v1], a[v1, v2] = 1.0, h
        a[v2, v1], a[v2, v2] = -h / g.h0**2, 1.0 - 2 * h / g.h0
        # forward-Euler ESO fed the command acting now (the controller's own buffer)
        a[z1, z1], a[z1, z2], a[z1, q] = 1.0 - h * l1, h, h * l1
        a[z2, z2], a[z2, z3], a[z2, z1], a[z2, q], a[z2, ub] = 1.0, h, -h * l2, h * l2, h * g.b0
        a[z3, z3], a[z3, z1], a[z3, q] = 1.0, -h * l3, h * l3
        a[ub] = u                                  # the new command enters both buffers
        a[tb] = J * u
    return a


def rk4_matrix(a: np.ndarray, h: float, n: int) -> np.ndarray:
    m = h * a
    r = np.eye(a.shape[0]) + m + m @ m / 2 + m @ m @ m / 6 + m @ m @ m @ m / 24
    return np.linalg.matrix_power(r, n)


@pytest.fixture(scope="module")
def loops():
    return {mode: make_loop(mode) for mode in ("continuous", "discrete")}


def test_jacobian_equals_analytic_linearisation_continuous(loops):
    lin = linearise(loops["continuous"])
    assert lin.residual < 1e-12
    np.testing.assert_allclose(lin.x[:2], [0.1, -0.05], atol=1e-12)       # q* = reference
    expected = rk4_matrix(continuous_matrix(), DT / N_SUB, N_SUB)
    np.testing.assert_allclose(lin.a, expected, rtol=1e-10, atol=1e-10)
    assert lin.state_names[:4] == DoubleIntegratorPlant.state_names


def test_jacobian_equals_analytic_linearisation_discrete(loops):
    lin = linearise(loops["discrete"])
    assert lin.residual < 1e-12
    np.testing.assert_allclose(lin.a, discrete_matrix(), rtol=1e-10, atol=1e-10)
    assert len(lin.state_names) == 18 and lin.state_names[-1] == "tau_delay0_e"


def test_step_eigenvalues_are_rk4_images_of_the_designed_poles():
    """With b = b0 the ADRC poles are -omega_c (twice) and -omega_o (three times) per axis,
    the TD's -1/h0 (twice); the RK4 step maps each p to R(h p)^n."""
    matched = tuple(dataclasses.replace(g, b0=1.0) for g in GAINS)
    lin = linearise(make_loop("continuous", gains=matched))
    poles = []
    for wo, wc, g in ((60.0, 25.0, GAINS[0]), (90.0, 40.0, GAINS[1])):
        poles += [-wc] * 2 + [-wo] * 3 + [-1.0 / g.h0] * 2
    expected = rk4_factor(poles, DT / N_SUB, N_SUB)
    _, _, dist = match_eigenvalues(lin.eigenvalues, expected)
    assert dist.max() < 1e-4           # triple roots: eigenvalues to ~eps^(1/3)
    assert lin.spectral_radius == pytest.approx(float(rk4_factor([-25.0], DT / N_SUB, N_SUB)[0]
                                                      .real), rel=1e-6)


def test_unstable_loop_is_reported_not_raised():
    lin = linearise(make_loop("discrete", delay=16))       # 16 ms: beyond the delay margin
    assert lin.residual < 1e-12
    assert not lin.stable and lin.spectral_radius > 1.0


def test_quantised_loop_is_refused(model, paper):
    from adaptive.hardware import load_hardware
    from adaptive.plant import GimbalPlant

    plant = GimbalPlant(model, paper, load_hardware("paper_hardware"))
    cfg = LoopConfig(dt=DT, mode="continuous", delay_steps=0, substeps=0)
    loop = ClosedLoop(plant, AdrcController(AdrcConfig(*GAINS, feed_base_motion=False), model,
                                            plant.torque_limits, cfg), cfg)
    with pytest.raises(ValueError, match="quantize"):
        linearise_closed_loop(loop, np.zeros(2), np.zeros(12), plant.p(), paper.to_vector(),
                              plant.k_dist(), loop.controller.params())
    # the identity-measurement variant is the same loop otherwise, and it is not open
    ideal = identity_measurement_loop(loop)
    assert ideal.plant.quantize is False and ideal.n_x == loop.n_x
    lin = linearise_closed_loop(ideal, np.zeros(2), np.zeros(12), plant.p(),
                                paper.ideal().to_vector(), np.zeros_like(plant.k_dist()),
                                ideal.controller.params())
    assert lin.spectral_radius < 0.999
    # without Eq. 7 the real loop is what the per-axis linear analysis predicts
    predicted = linear_prediction(ideal, GAINS)
    _, _, dist = match_eigenvalues(lin.eigenvalues, predicted)
    assert dist.max() < 3e-3
    assert math.isclose(float(np.abs(predicted).max()), lin.spectral_radius, abs_tol=3e-3)
    # with Eq. 7 each axis's own mechanics at rest are its viscous friction and cable spring
    # over its inertia (paper_hardware.toml; M(0) = diag(0.002 + 0.004, 0.003) kg m^2)
    k_dist = plant.k_dist()
    lin7 = linearise_closed_loop(ideal, np.zeros(2), np.zeros(12), plant.p(),
                                 paper.ideal().to_vector(), k_dist, ideal.controller.params())
    damping, stiffness = axis_mechanics(ideal, lin7, plant.p(), k_dist)
    np.testing.assert_allclose(damping, [0.1 / 0.006, 0.075 / 0.003], rtol=2e-4)
    np.testing.assert_allclose(stiffness, [0.15 / 0.006, 0.2 / 0.003], rtol=2e-4)
    b = np.diag(plant_gain_ratio(ideal, plant.p(), paper.ideal().to_vector(), np.zeros(2),
                                 np.zeros(12)))
    np.testing.assert_allclose(b, 1.0, atol=1e-5)    # the CTM drops only the tiny products
    plain = match_eigenvalues(lin7.eigenvalues, linear_prediction(ideal, GAINS, b))[2]
    mech = match_eigenvalues(lin7.eigenvalues, linear_prediction(ideal, GAINS, b, damping,
                                                                 stiffness))[2]
    assert plain.max() > 0.02 and mech.max() < 3e-3
