"""Production Eq. 1 model against the independent oracle (Kane + numeric Newton-Euler).

Two groups of tests:

* ``test_oracle_self_consistency_*`` check the oracle on its own (Kane against Newton-Euler,
  energy, gravity potential, frame set-up); they need no production model.
* ``test_model_*`` compare ``codegen.build_model()`` (the session fixture ``model`` of
  ``tests/conftest.py``) with the oracle on 300 random states over 30 parameter sets.

All random data come from seeded ``numpy.random.Generator`` objects.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import oracle  # tests/codegen/oracle.py; pytest puts this folder (no __init__.py) on sys.path
import pytest
from numpy.typing import NDArray

from codegen import load_params
from codegen.params import GimbalParams, NonphysicalInertiaWarning

FloatArray = NDArray[np.float64]
SEED = 20240613
N_PARAM_SETS = 30
N_STATES_PER_SET = 10
RTOL = 1e-9


# --------------------------------------------------------------------------------------------
# Random data
# --------------------------------------------------------------------------------------------
def random_rotation(rng: np.random.Generator) -> FloatArray:
    """Uniformly random proper rotation matrix (QR of a Gaussian matrix, signs fixed)."""
    Q, R = np.linalg.qr(rng.standard_normal((3, 3)))
    Q = Q @ np.diag(np.sign(np.diag(R)))
    if np.linalg.det(Q) < 0:
        Q[:, 0] = -Q[:, 0]
    return Q


def random_inertia(rng: np.random.Generator) -> FloatArray:
    """Physical inertia tensor of order 1e-3 kg m^2 with products of inertia [kg m^2]."""
    i1, i2 = rng.uniform(0.5e-3, 4e-3, size=2)
    lo, hi = abs(i1 - i2), i1 + i2
    i3 = rng.uniform(lo + 0.05 * (hi - lo), hi - 0.05 * (hi - lo))  # strict triangle
    Q = random_rotation(rng)
    J = Q @ np.diag([i1, i2, i3]) @ Q.T
    return 0.5 * (J + J.T)


def random_params(rng: np.random.Generator, base: GimbalParams) -> GimbalParams:
    """Random masses (0.2-2 kg), offsets (CoG +-30 mm, joints +-60 mm), tensors, gravity."""
    return base.replace(
        g=float(rng.uniform(5.0, 15.0)),
        m_a=float(rng.uniform(0.2, 2.0)), m_m=float(rng.uniform(0.2, 2.0)),
        r_ab=rng.uniform(-0.06, 0.06, 3), r_ma=rng.uniform(-0.06, 0.06, 3),
        r_Ga=rng.uniform(-0.03, 0.03, 3), r_Gm=rng.uniform(-0.03, 0.03, 3),
        J_a=random_inertia(rng), J_m=random_inertia(rng),
    )


def random_base(rng: np.random.Generator) -> FloatArray:
    """Attitude +-30 deg, rates +-3 rad/s, angular acc. +-20 rad/s^2, acc. +-20 m/s^2."""
    return np.concatenate([
        rng.uniform(-np.deg2rad(30), np.deg2rad(30), 3),
        rng.uniform(-3.0, 3.0, 3),
        rng.uniform(-20.0, 20.0, 3),
        rng.uniform(-20.0, 20.0, 3),
    ])


@dataclass(frozen=True)
class Case:
    """One random state: parameters, joint state, torques, test accelerations, base motion."""

    params: GimbalParams
    q: FloatArray
    qd: FloatArray
    tau: FloatArray
    qdd: FloatArray
    base: FloatArray


def make_cases(seed: int, n_sets: int, n_states: int) -> list[Case]:
    """Random cases: ``n_sets`` parameter sets (the first is the paper table) x ``n_states``."""
    rng = np.random.default_rng(seed)
    paper = load_params("paper")
    cases = []
    for i in range(n_sets):
        params = paper if i == 0 else random_params(rng, paper)
        for _ in range(n_states):
            cases.append(Case(
                params=params,
                q=rng.uniform(-np.deg2rad(60), np.deg2rad(60), 2),
                qd=rng.uniform(-3.0, 3.0, 2),
                tau=rng.uniform(-0.5, 0.5, 2),
                qdd=rng.uniform(-50.0, 50.0, 2),
                base=random_base(rng),
            ))
    return cases


def rel_err(value: FloatArray, ref: FloatArray) -> float:
    """``max|value - ref| / max|ref|`` (infinity norms, one physical group at a time)."""
    value, ref = np.asarray(value, dtype=float).ravel(), np.asarray(ref, dtype=float).ravel()
    return float(np.max(np.abs(value - ref)) / max(np.max(np.abs(ref)), 1e-300))


def reaction_errs(value: FloatArray, ref: FloatArray) -> tuple[float, float]:
    """Relative errors of the reaction forces (entries 0-5) and moments (entries 6-9)."""
    return rel_err(value[:6], ref[:6]), rel_err(value[6:], ref[6:])


@pytest.fixture(scope="module")
def cases() -> list[Case]:
    """300 seeded random states over 30 parameter sets (paper table first)."""
    return make_cases(SEED, N_PARAM_SETS, N_STATES_PER_SET)


@pytest.fixture(scope="module")
def distorted() -> GimbalParams:
    """Example 2's deliberately non-physical table (its warning silenced here)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NonphysicalInertiaWarning)
        return load_params("paper", overrides="example2_distorted")


# --------------------------------------------------------------------------------------------
# Oracle self-consistency (no production model needed)
# --------------------------------------------------------------------------------------------
def test_oracle_self_consistency_base_orientation() -> None:
    """Sympy's ZYX body-fixed base frame is R_ob = Rz(psi) Ry(theta) Rx(phi) of MODEL.md."""
    k = oracle.kane_oracle()
    phi, theta, psi = k.base_symbols[:3]
    rng = np.random.default_rng(SEED + 1)
    for _ in range(5):
        ang = rng.uniform(-np.pi, np.pi, 3)
        R = np.array(k.dcm_ob.subs({phi: ang[0], theta: ang[1], psi: ang[2]}), dtype=float)
        R_ref = oracle.rot_z(ang[2]) @ oracle.rot_y(ang[1]) @ oracle.rot_x(ang[0])
        np.testing.assert_allclose(R, R_ref, rtol=0, atol=1e-14)
    # Rz is right-handed: x turned by +90 deg about z is y
    np.testing.assert_allclose(oracle.rot_z(np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(oracle.rot_y(np.pi / 2) @ [0, 0, 1], [1, 0, 0], atol=1e-15)


def test_oracle_self_consistency_torques_enter_one_to_one() -> None:
    """T_a and T_e are the generalized forces of psi_a and theta_m (forcing Jacobian = I)."""
    jac = oracle.kane_oracle().torque_jacobian
    assert jac.shape == (2, 2)
    assert all(jac[i, j] == (1 if i == j else 0) for i in range(2) for j in range(2))


def test_oracle_self_consistency_kane_vs_newton_euler(cases: list[Case]) -> None:
    """Kane's accelerations satisfy the Newton-Euler equations with the applied torques.

    Newton-Euler, fed the Kane accelerations, must need exactly the applied torques; and
    for arbitrary accelerations, Kane's inverse torques equal the Newton-Euler ones.
    """
    worst = 0.0
    for c in cases:
        qdd = oracle.numeric_forward(c.q, c.qd, c.tau, c.base, c.params)
        _, tau_ne = oracle.newton_euler(c.q, c.qd, qdd, c.base, c.params)
        # the torques are O(0.5 N m), the accelerations' torque terms can be much larger
        scale = max(np.max(np.abs(c.tau)), 1e-3)
        worst = max(worst, float(np.max(np.abs(tau_ne - c.tau))) / scale)
        tau_kane = oracle.numeric_inverse(c.q, c.qd, c.qdd, c.base, c.params)
        _, tau_ne2 = oracle.newton_euler(c.q, c.qd, c.qdd, c.base, c.params)
        worst = max(worst, rel_err(tau_kane, tau_ne2))
    assert worst < 1e-10


def test_oracle_self_consistency_mass_matrix_is_kinetic_energy_hessian(
        cases: list[Case]) -> None:
    """With the base at rest, T = qd^T M qd / 2 exactly (M from Kane, T from velocities)."""
    e1, e2 = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    for c in cases[::7]:
        base = np.zeros(12)
        base[:3] = c.base[:3]
        M, _ = oracle.mass_forcing(c.q, c.qd, base, c.params)

        def kin(v: FloatArray, c: Case = c, base: FloatArray = base) -> float:
            return oracle.energy(c.q, v, base, c.params)[0]

        M_e = np.array([[2 * kin(e1), kin(e1 + e2) - kin(e1) - kin(e2)],
                        [kin(e1 + e2) - kin(e1) - kin(e2), 2 * kin(e2)]])
        assert rel_err(M, M_e) < 1e-12
        assert np.all(np.linalg.eigvalsh(M) > 0)


def test_oracle_self_consistency_gravity_is_minus_potential_gradient(
        cases: list[Case]) -> None:
    """Base at rest, qd = 0: Kane's forcing equals -dV/dq (central differences)."""
    h = 1e-5
    for c in cases[N_STATES_PER_SET::11]:  # random tables: the paper's is statically balanced
        base = np.zeros(12)
        base[:3] = c.base[:3]
        _, f = oracle.mass_forcing(c.q, np.zeros(2), base, c.params)
        grad = np.empty(2)
        for i in range(2):
            dq = np.zeros(2)
            dq[i] = h
            v_plus = oracle.energy(c.q + dq, np.zeros(2), base, c.params)[1]
            v_minus = oracle.energy(c.q - dq, np.zeros(2), base, c.params)[1]
            grad[i] = (v_plus - v_minus) / (2 * h)
        assert rel_err(f, -grad) < 1e-7
        assert np.max(np.abs(f)) > 1e-3  # gravity torques are not trivially zero here


def test_oracle_self_consistency_base_acceleration_equals_gravity(cases: list[Case]) -> None:
    """Accelerating B by -R_ob^T [0, 0, g] without gravity is the same as gravity at rest."""
    for c in cases[::13]:
        base_g = c.base.copy()
        base_g[9:] = 0.0
        no_g = c.params.replace(g=0.0)
        R_ob = oracle.rot_z(c.base[2]) @ oracle.rot_y(c.base[1]) @ oracle.rot_x(c.base[0])
        base_a = base_g.copy()
        base_a[9:] = -R_ob.T @ np.array([0.0, 0.0, c.params.g])
        qdd_g = oracle.numeric_forward(c.q, c.qd, c.tau, base_g, c.params)
        qdd_a = oracle.numeric_forward(c.q, c.qd, c.tau, base_a, no_g)
        assert rel_err(qdd_a, qdd_g) < 1e-12
        r_g, _ = oracle.newton_euler(c.q, c.qd, qdd_g, base_g, c.params)
        r_a, _ = oracle.newton_euler(c.q, c.qd, qdd_a, base_a, no_g)
        assert max(reaction_errs(r_a, r_g)) < 1e-12


def test_oracle_self_consistency_base_yaw_spin_is_azimuth_motion(cases: list[Case]) -> None:
    """With g = 0 and A at B, a base spin r about z_b only adds r to the azimuth rate.

    The bodies then move exactly as with the base at rest and azimuth rate ``qd_a + r``, so
    ``qdd_a`` drops by ``r_dot`` and every reaction (in a and m) is unchanged.
    """
    for c in cases[::17]:
        params = c.params.replace(g=0.0, r_ab=np.zeros(3))
        spin = np.zeros(12)
        spin[:3], spin[5], spin[8] = c.base[:3], c.base[5], c.base[8]
        rest = np.zeros(12)
        qd_rel = c.qd + np.array([c.base[5], 0.0])
        qdd_spin = oracle.numeric_forward(c.q, c.qd, c.tau, spin, params)
        qdd_rest = oracle.numeric_forward(c.q, qd_rel, c.tau, rest, params)
        assert rel_err(qdd_spin + np.array([c.base[8], 0.0]), qdd_rest) < 1e-12
        r_spin, _ = oracle.newton_euler(c.q, c.qd, qdd_spin, spin, params)
        r_rest, _ = oracle.newton_euler(c.q, qd_rel, qdd_rest, rest, params)
        assert max(reaction_errs(r_spin, r_rest)) < 1e-12


def _rk4_energy_run(params: GimbalParams, base: FloatArray, tau: FloatArray,
                    x0: FloatArray, dt: float, n: int) -> tuple[float, float, float]:
    """RK4 of [q, qd, work]; returns (E(0), E(T), work done by tau) [J]."""
    def rhs(x: FloatArray) -> FloatArray:
        qdd = oracle.numeric_forward(x[:2], x[2:4], tau, base, params)
        return np.concatenate([x[2:4], qdd, [tau @ x[2:4]]])

    x = np.concatenate([x0, [0.0]])
    e0 = sum(oracle.energy(x[:2], x[2:4], base, params))
    for _ in range(n):
        k1 = rhs(x)
        k2 = rhs(x + 0.5 * dt * k1)
        k3 = rhs(x + 0.5 * dt * k2)
        k4 = rhs(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return e0, sum(oracle.energy(x[:2], x[2:4], base, params)), float(x[4])


@pytest.mark.parametrize("gravity", [False, True])
def test_oracle_self_consistency_energy_conserved(gravity: bool) -> None:
    """Base at rest (tilted), tau = 0: T + V is conserved over a 1 s RK4 run (dt = 1 ms)."""
    rng = np.random.default_rng(SEED + 2)
    params = random_params(rng, load_params("paper"))
    if not gravity:
        params = params.replace(g=0.0)
    base = np.zeros(12)
    base[:3] = np.deg2rad([20.0, -15.0, 40.0])
    x0 = np.array([0.3, -0.4, 2.5, -3.0])
    e0, e1, _ = _rk4_energy_run(params, base, np.zeros(2), x0, 1e-3, 1000)
    kin0 = oracle.energy(x0[:2], x0[2:], base, params)[0]
    assert abs(e1 - e0) < 1e-9 * kin0


def test_oracle_self_consistency_work_energy() -> None:
    """Base at rest, constant tau: the energy gained equals the work of tau (RK4, 0.5 s)."""
    rng = np.random.default_rng(SEED + 3)
    params = random_params(rng, load_params("paper"))
    base = np.zeros(12)
    base[:3] = np.deg2rad([-10.0, 25.0, 5.0])
    tau = np.array([0.3, -0.2])
    e0, e1, work = _rk4_energy_run(params, base, tau, np.array([0.1, 0.2, -1.0, 1.5]),
                                   1e-3, 500)
    assert abs(work) > 1e-2
    assert abs((e1 - e0) - work) < 1e-7 * abs(work)  # RK4 truncation ~4e-9


# --------------------------------------------------------------------------------------------
# Production model against the oracle
# --------------------------------------------------------------------------------------------
def _vec(x: object) -> FloatArray:
    return np.asarray(x, dtype=float).ravel()


def test_model_forward_accelerations_match_kane(model, cases: list[Case]) -> None:
    """model.forward accelerations equal Kane's on 300 random states (rtol 1e-9)."""
    for c in cases:
        qdd, _ = model.forward(c.q, c.qd, c.tau, c.base, c.params)
        ref = oracle.numeric_forward(c.q, c.qd, c.tau, c.base, c.params)
        assert rel_err(_vec(qdd), ref) < RTOL, (c, _vec(qdd), ref)


def test_model_forward_reactions_match_newton_euler(model, cases: list[Case]) -> None:
    """model.forward reactions equal numeric Newton-Euler at the forward accelerations."""
    for c in cases:
        qdd, reactions = model.forward(c.q, c.qd, c.tau, c.base, c.params)
        ref, _ = oracle.newton_euler(c.q, c.qd, _vec(qdd), c.base, c.params)
        e_force, e_moment = reaction_errs(_vec(reactions), ref)
        assert e_force < RTOL and e_moment < RTOL, (c, _vec(reactions), ref)


def test_model_inverse_torques_match_kane(model, cases: list[Case]) -> None:
    """model.inverse torques equal M qdd - f from Kane; reactions equal Newton-Euler's."""
    for c in cases:
        tau, reactions = model.inverse(c.q, c.qd, c.qdd, c.base, c.params)
        ref = oracle.numeric_inverse(c.q, c.qd, c.qdd, c.base, c.params)
        assert rel_err(_vec(tau), ref) < RTOL, (c, _vec(tau), ref)
        ref_r, _ = oracle.newton_euler(c.q, c.qd, c.qdd, c.base, c.params)
        assert max(reaction_errs(_vec(reactions), ref_r)) < RTOL, (c, _vec(reactions), ref_r)


def test_model_matrices_residual_with_oracle_solution(model, cases: list[Case]) -> None:
    """[F R] x = D + G tau holds row by row for x = (Kane qdd, Newton-Euler reactions)."""
    for c in cases:
        F, R, D, G = (np.asarray(m, dtype=float) for m in model.matrices(
            c.q, c.qd, c.base, c.params))
        assert F.shape == (12, 2) and R.shape == (12, 10) and G.shape == (12, 2)
        D = D.reshape(12)
        qdd = oracle.numeric_forward(c.q, c.qd, c.tau, c.base, c.params)
        reac, _ = oracle.newton_euler(c.q, c.qd, qdd, c.base, c.params)
        residual = F @ qdd + R @ reac - D - G @ c.tau
        row_scale = (np.abs(F) @ np.abs(qdd) + np.abs(R) @ np.abs(reac) + np.abs(D)
                     + np.abs(G) @ np.abs(c.tau))
        assert np.all(np.abs(residual) <= RTOL * np.maximum(row_scale, 1e-12)), (
            c, residual, row_scale)


@pytest.mark.parametrize("which", ["paper", "example2_distorted"])
def test_model_shipped_tables_match_oracle(model, which: str, distorted: GimbalParams) -> None:
    """The shipped tables (incl. Example 2's non-physical Jxy) agree with the oracle too."""
    params = load_params("paper") if which == "paper" else distorted
    rng = np.random.default_rng(SEED + 4)
    for _ in range(20):
        q, qd = rng.uniform(-0.8, 0.8, 2), rng.uniform(-3.0, 3.0, 2)
        tau, base = rng.uniform(-0.5, 0.5, 2), random_base(rng)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NonphysicalInertiaWarning)
            qdd, reactions = model.forward(q, qd, tau, base, params)
        assert rel_err(_vec(qdd), oracle.numeric_forward(q, qd, tau, base, params)) < RTOL
        ref, _ = oracle.newton_euler(q, qd, _vec(qdd), base, params)
        assert max(reaction_errs(_vec(reactions), ref)) < RTOL
