"""Generated model functions: round trips, Eq. 1 residual, backends, batches, gravity."""

from __future__ import annotations

import numpy as np
import pytest

from codegen import build_model


def random_states(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    return {
        "q": rng.uniform(-1.0, 1.0, (n, 2)),
        "qd": rng.uniform(-3.0, 3.0, (n, 2)),
        "tau": rng.uniform(-0.5, 0.5, (n, 2)),
        "base": np.hstack([rng.uniform(-0.5, 0.5, (n, 3)), rng.uniform(-3, 3, (n, 3)),
                           rng.uniform(-20, 20, (n, 3)), rng.uniform(-20, 20, (n, 3))]),
    }


def random_params(rng: np.random.Generator, paper, n: int) -> list:
    out = []
    for _ in range(n):
        J = []
        for _body in range(2):
            A = rng.normal(size=(3, 3))
            Q, _ = np.linalg.qr(A)
            # Principal moments from second moments of mass A, B, C > 0 obey the triangle
            # inequality by construction: I_x = B + C, I_y = A + C, I_z = A + B.
            a, b, c = rng.uniform(0.5e-3, 2.5e-3, 3)
            moments = np.array([b + c, a + c, a + b])
            J.append(Q @ np.diag(moments) @ Q.T)
        out.append(paper.replace(
            m_a=rng.uniform(0.2, 2.0), m_m=rng.uniform(0.2, 2.0),
            r_Ga=rng.uniform(-0.03, 0.03, 3), r_Gm=rng.uniform(-0.03, 0.03, 3),
            r_ma=paper.r_ma + rng.uniform(-0.01, 0.01, 3), J_a=J[0], J_m=J[1]))
    return out


def test_forward_satisfies_eq1(model, paper, rng) -> None:
    for params in random_params(rng, paper, 20):
        s = random_states(rng, 1)
        q, qd, tau, base = (s[k][0] for k in ("q", "qd", "tau", "base"))
        qdd, lam = model.forward(q, qd, tau, base, params)
        F, R, D, G = model.matrices(q, qd, base, params)
        lhs = F @ qdd + R @ lam
        rhs = D + G @ tau
        np.testing.assert_allclose(lhs, rhs, rtol=0, atol=1e-12 * (1 + np.abs(rhs).max()))
        # The structured solve equals a general dense solve of the 12x12 system.
        x = np.linalg.solve(np.hstack([F, R]), rhs)
        np.testing.assert_allclose(np.concatenate([qdd, lam]), x, rtol=1e-9, atol=1e-12)


def test_round_trips(model, paper, rng) -> None:
    s = random_states(rng, 200)
    qdd, lam_f = model.forward(s["q"], s["qd"], s["tau"], s["base"], paper)
    tau, lam_i = model.inverse(s["q"], s["qd"], qdd, s["base"], paper)
    np.testing.assert_allclose(tau, s["tau"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(lam_i, lam_f, rtol=1e-10, atol=1e-10)
    qdd2, _ = model.forward(s["q"], s["qd"], tau, s["base"], paper)
    np.testing.assert_allclose(qdd2, qdd, rtol=1e-10, atol=1e-9)


def test_backends_agree(model, paper, rng) -> None:
    s = random_states(rng, 100)
    serialized = build_model("serialized")
    memory = build_model("memory")
    assert model.backend == "compiled"
    outs = [m.forward(s["q"], s["qd"], s["tau"], s["base"], paper) for m in
            (model, serialized, memory)]
    for other in outs[1:]:
        for a, b in zip(outs[0], other, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    mats = [m.matrices(s["q"][0], s["qd"][0], s["base"][0], paper) for m in (model, memory)]
    for a, b in zip(*mats, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14)


def test_batch_equals_single_calls(model, paper, rng) -> None:
    s = random_states(rng, 7)
    qdd, lam = model.forward(s["q"], s["qd"], s["tau"], s["base"], paper)
    F, R, D, G = model.matrices(s["q"], s["qd"], s["base"], paper)
    assert qdd.shape == (7, 2) and lam.shape == (7, 10)
    assert F.shape == (7, 12, 2) and R.shape == (7, 12, 10) and D.shape == (7, 12)
    for k in range(7):
        one = model.forward(s["q"][k], s["qd"][k], s["tau"][k], s["base"][k], paper)
        np.testing.assert_allclose(qdd[k], one[0], rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(lam[k], one[1], rtol=1e-14, atol=1e-14)
        Fk, _, Dk, _ = model.matrices(s["q"][k], s["qd"][k], s["base"][k], paper)
        np.testing.assert_allclose(F[k], Fk, rtol=1e-14, atol=1e-16)
        np.testing.assert_allclose(D[k], Dk, rtol=1e-14, atol=1e-16)


def test_bad_shapes_rejected(model, paper) -> None:
    with pytest.raises(ValueError, match=r"input 'base' must have shape \(12,\)"):
        model.forward([0, 0], [0, 0], [0, 0], np.zeros(11), paper)


def test_balanced_geometry_has_no_gravity_torque(model, paper, rng) -> None:
    # Table I puts G_m on the elevation axis and the combined CoG on the azimuth axis.
    n = 300
    q = np.column_stack([rng.uniform(-np.pi, np.pi, n), rng.uniform(-np.pi / 2, np.pi / 2, n)])
    base = np.zeros((n, 12))
    base[:, :3] = rng.uniform(-np.pi / 3, np.pi / 3, (n, 3))
    tau, lam = model.inverse(q, np.zeros((n, 2)), np.zeros((n, 2)), base, paper)
    np.testing.assert_allclose(tau, 0.0, atol=1e-16)
    # ...while the joints still carry the weight: |F_a/b| = (m_a + m_m) g.
    np.testing.assert_allclose(np.linalg.norm(lam[:, 3:6], axis=1),
                               (paper.m_a + paper.m_m) * paper.g, rtol=1e-12)


def test_offset_cog_gravity_torque_closed_form(model, paper) -> None:
    # Gm_z = -0.01 m (Example 2), base level: holding torque T_e = m_m g Gm_z sin(theta_m).
    params = paper.replace(r_Gm=[0.0, -0.0445, -0.01])
    theta = np.linspace(-0.4, 0.4, 9)
    q = np.column_stack([np.full(9, 0.3), theta])
    tau, _ = model.inverse(q, np.zeros((9, 2)), np.zeros((9, 2)), np.zeros(12), params)
    np.testing.assert_allclose(tau[:, 1], params.m_m * params.g * -0.01 * np.sin(theta),
                               rtol=1e-12, atol=1e-16)
    np.testing.assert_allclose(tau[:, 0], 0.0, atol=1e-15)


def test_base_yaw_acceleration_reaction_closed_form(model, paper) -> None:
    # Joints locked (qdd = 0), base spins up about z_b with r_dot: the azimuth motor must give
    # T_a = I_zz,A r_dot, with I_zz,A the inertia of a+m about the azimuth axis (here J_a,zz +
    # J_m,zz at theta_m = 0, both CoGs on the axis).
    base = np.zeros(12)
    base[8] = 7.0
    tau, _ = model.inverse([0.0, 0.0], [0.0, 0.0], [0.0, 0.0], base, paper.ideal())
    np.testing.assert_allclose(tau[0], (paper.J_a[2, 2] + paper.J_m[2, 2]) * 7.0, rtol=1e-12)
    np.testing.assert_allclose(tau[1], 0.0, atol=1e-15)


def test_batched_parameters_per_state(model, paper, rng) -> None:
    # A batch may carry its own parameter vector per state (Monte Carlo over tables).
    params = random_params(rng, paper, 5)
    s = random_states(rng, 5)
    P = np.stack([p.to_vector() for p in params])
    qdd, lam = model.forward(s["q"], s["qd"], s["tau"], s["base"], P)
    memory = build_model("memory")
    for k, p in enumerate(params):
        one = memory.forward(s["q"][k], s["qd"][k], s["tau"][k], s["base"][k], p)
        np.testing.assert_allclose(qdd[k], one[0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(lam[k], one[1], rtol=1e-12, atol=1e-12)
