"""Energy invariants of the generated dynamics under fixed-step RK4 (base at rest, tau = 0)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from codegen.frames import R_am, R_ba, R_ob


def rk4_rollout(model, params, base, x0: np.ndarray, h: float, steps: int) -> np.ndarray:
    """States [q, qd] after each of ``steps`` RK4 steps of the free (tau = 0) gimbal."""
    fwd = model.symbolic["forward_qdd"]
    x = ca.SX.sym("x", 4)
    p = ca.SX.sym("p", params.to_vector().size)
    zero = ca.DM.zeros(2)

    def f(s):
        return ca.vertcat(s[2:4], fwd(s[0:2], s[2:4], zero, base, p))

    k1 = f(x)
    k2 = f(x + h / 2 * k1)
    k3 = f(x + h / 2 * k2)
    k4 = f(x + h * k3)
    step = ca.Function("step", [x, p], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    roll = step.mapaccum("roll", steps, [0], [0])
    return np.asarray(roll(x0, params.to_vector())).T


def numeric(R) -> callable:
    import sympy as sp

    t = sp.Symbol("t")
    return sp.lambdify(t, R(t), "numpy")


ROT_Z, ROT_Y = numeric(R_ba), numeric(R_am)


def energy(model, params, base, states: np.ndarray) -> np.ndarray:
    """Kinetic (1/2 qd' M qd, base at rest) plus gravity potential -sum m g z_o of the CoGs."""
    n = states.shape[0]
    kin = np.empty(n)
    pot = np.empty(n)
    Rob = np.array(R_ob(*base[:3]).evalf(), dtype=float)
    for k, s in enumerate(states):
        Mk, _ = model.mass_bias(s[:2], s[2:], base, params)
        kin[k] = 0.5 * s[2:] @ Mk @ s[2:]
        Rba, Ram = ROT_Z(s[0]), ROT_Y(s[1])
        r_ga = Rob @ (params.r_ab + Rba @ params.r_Ga)
        r_gm = Rob @ (params.r_ab + Rba @ (params.r_ma + Ram @ params.r_Gm))
        pot[k] = -params.g * (params.m_a * r_ga[2] + params.m_m * r_gm[2])
    return kin + pot


@pytest.mark.parametrize("gravity", [False, True])
def test_energy_conserved_and_drift_fourth_order(model, paper, gravity) -> None:
    base = np.zeros(12)
    if gravity:
        base[:3] = [0.2, -0.15, 0.4]          # a tilted (but resting) base
        params = paper.replace(r_Ga=[0.004, -0.01, 0.0575], r_Gm=[0.003, -0.0445, -0.01])
    else:
        params = paper.replace(g=0.0, r_Ga=[0.004, -0.01, 0.0575])
    x0 = np.array([0.1, -0.2, 4.0, -6.0])      # fast enough to exercise every velocity term
    duration = 4.0
    drifts = []
    for h in (2e-3, 1e-3):
        states = rk4_rollout(model, params, base, x0, h, int(round(duration / h)))
        picks = states[:: int(round(0.05 / h))]
        e = energy(model, params, base, np.vstack([x0, picks]))
        scale = np.abs(e).max()
        drifts.append(np.abs(e - e[0]).max() / scale)
    # Exact dynamics conserve energy; RK4 error goes as h^4 (ratio 16 for h/2).
    assert drifts[1] < 1e-8, drifts
    assert drifts[0] / drifts[1] > 10.0, drifts


def test_energy_test_detects_wrong_physics(model, paper) -> None:
    # Control for the test above: a base that keeps turning feeds energy in, so the same
    # measurement must see a large change (otherwise the energy test could not fail).
    base = np.zeros(12)
    base[8] = 5.0                                # r_dot: yaw acceleration of the base
    params = paper.replace(g=0.0)
    x0 = np.array([0.1, -0.2, 4.0, -6.0])
    states = rk4_rollout(model, params, base, x0, 1e-3, 1000)
    e = energy(model, params, np.zeros(12), np.vstack([x0, states[::50]]))
    assert np.abs(e - e[0]).max() / np.abs(e).max() > 1e-3
