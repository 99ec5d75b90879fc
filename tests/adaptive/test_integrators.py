"""Tests of adaptive.integrators: phi functions, ETDRK4 exactness and its RK4 limit."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import scipy.linalg

from adaptive.integrators import StiffBlock, etdrk4, phi_functions, rk4

# the unsaturated current loop of paper_hardware.toml's azimuth motor, [i, xi]
L, R, WC = 1e-3, 2.5, 2 * math.pi * 500
A_UNSAT = np.array([[-(L * WC + R) / L, R * WC / L], [-1.0, 0.0]])
A_SAT = np.array([[-R / L, 0.0], [-1.0, 0.0]])


def evaluate(expr: ca.SX, x: ca.SX, x0: np.ndarray) -> np.ndarray:
    return np.asarray(ca.Function("f", [x], [expr])(x0)).ravel()


def test_phi_functions_match_their_series():
    z = 1e-3 * A_UNSAT                                   # |eigenvalues| up to 3.1
    e, p1, p2, p3 = phi_functions(z)
    np.testing.assert_allclose(e, scipy.linalg.expm(z), rtol=1e-12, atol=1e-12)
    series = [sum(np.linalg.matrix_power(z, j) / math.factorial(j + k) for j in range(40))
              for k in (1, 2, 3)]
    for got, want in zip((p1, p2, p3), series, strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-13)
    # phi_k(0) = 1/k! (singular Z: the saturated block has a zero eigenvalue)
    for k, m in enumerate(phi_functions(np.zeros((2, 2)))):
        np.testing.assert_array_equal(m, np.eye(2) / math.factorial(k))


def test_etdrk4_is_exact_for_a_linear_block_with_constant_forcing():
    # x' = A x + b, b constant: x(h) = e^{hA} x0 + h phi1(hA) b for any step h
    x = ca.SX.sym("x", 2)
    b = np.array([WC * 0.7, 0.7])                         # a held current command of 0.7 A
    x0 = np.array([0.1, -2e-4])
    for h in (1e-3, 1e-2):
        step = etdrk4(lambda v, th: ca.mtimes(ca.DM(A_UNSAT), v) + b, x,
                      lambda v, th: [StiffBlock((0, 1), (A_UNSAT,), ca.SX(0))], 1, h)
        e, p1, _, _ = phi_functions(h * A_UNSAT)
        np.testing.assert_allclose(evaluate(step, x, x0), e @ x0 + h * p1 @ b, rtol=1e-12)
    # the steady state is the commanded current, reached exactly (RK4 at h = 1 ms is unstable)
    step = etdrk4(lambda v, th: ca.mtimes(ca.DM(A_UNSAT), v) + b, x,
                  lambda v, th: [StiffBlock((0, 1), (A_UNSAT,), ca.SX(0))], 1, 1e-3)
    f = ca.Function("f", [x], [step])
    v = x0
    for _ in range(50):
        v = np.asarray(f(v)).ravel()
    np.testing.assert_allclose(v[0], 0.7, rtol=1e-12)


def test_etdrk4_mode_picks_the_matrix_and_stays_consistent_if_wrong():
    # f is the saturated dynamics; mode 1 (A_SAT) makes N constant: exact. Mode 0 (A_UNSAT)
    # is the wrong linear part; N = f - A x absorbs the difference (stable, close).
    x = ca.SX.sym("x", 2)
    b = np.array([(24.0 - 0.5) / L, 0.0])
    x0 = np.array([0.3, 1e-3])

    def f(v: ca.SX, th: float) -> ca.SX:
        return ca.mtimes(ca.DM(A_SAT), v) + b

    exact = scipy.linalg.expm(1e-3 * np.block([[A_SAT, b[:, None]], [np.zeros((1, 3))]]))
    want = exact[:2, :2] @ x0 + exact[:2, 2]
    for mode, rtol in ((1, 1e-12), (0, 0.2)):
        blocks = [StiffBlock((0, 1), (A_UNSAT, A_SAT), ca.SX(mode))]
        got = evaluate(etdrk4(f, x, lambda v, th, b=blocks: b, 1, 1e-3), x, x0)
        np.testing.assert_allclose(got, want, rtol=rtol)


def test_etdrk4_without_blocks_is_classical_rk4():
    x = ca.SX.sym("x", 3)

    def f(v: ca.SX, th: float) -> ca.SX:   # nonlinear, time-varying
        return ca.vertcat(v[1], -ca.sin(v[0]) + 0.3 * th, v[0] * v[1] - v[2] ** 2)

    x0 = np.array([0.4, -0.2, 0.1])
    for n_sub in (1, 3):
        a = evaluate(etdrk4(f, x, lambda v, th: [], n_sub, 0.05), x, x0)
        b = evaluate(rk4(f, x, n_sub, h=0.05), x, x0)
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-16)
