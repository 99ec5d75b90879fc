"""Tests of adaptive.disturbance: Eq. 7 term order, CasADi/numpy twins, linearity, tables."""

from __future__ import annotations

import itertools

import casadi as ca
import numpy as np
import pytest

from adaptive.disturbance import (
    EQ7_SINGLE_NAMES,
    EQ7_TERM_NAMES,
    N_TERMS,
    DisturbanceParams,
    eq7_basis,
    eq7_basis_numpy,
    joint_disturbance,
)
from adaptive.hardware import TABLE_DIR
from codegen.validation import read_table


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(7)


def shipped_table() -> dict:
    """The [disturbance] section of the shipped hardware table."""
    return read_table(TABLE_DIR / "paper_hardware.toml")["disturbance"]


def _states(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    q = rng.uniform([-0.8, -0.35], [0.8, 0.35], size=(n, 2))
    qd = rng.uniform(-10.0, 10.0, size=(n, 2))
    return q, qd


def test_term_count_and_names() -> None:
    assert N_TERMS == 37 and len(set(EQ7_TERM_NAMES)) == 37
    assert len(EQ7_SINGLE_NAMES) == 8
    assert all(n.isidentifier() for n in EQ7_TERM_NAMES)      # bare TOML keys


def test_printed_positions_of_eq7() -> None:
    """k1, k2, k34, k35, k36, k37 as the paper prints them, checked on the values."""
    pa, tm, pad, tmd = 0.3, -0.2, 1.7, -2.3
    phi = eq7_basis(pa, tm, pad, tmd)
    k = {j + 1: phi[j] for j in range(37)}            # paper's 1-based index
    assert k[1] == tmd and k[2] == tm
    assert k[34] == pytest.approx(pad**2 * tm**2, rel=1e-15)
    assert k[35] == pytest.approx(pad**2 * tmd**2, rel=1e-15)
    assert k[36] == pytest.approx(tmd**2 * tm**2, rel=1e-15)
    assert k[37] == 1.0
    assert EQ7_TERM_NAMES[0] == "theta_m_dot" and EQ7_TERM_NAMES[1] == "theta_m"
    assert EQ7_TERM_NAMES[33:] == ("psi_a_dot_sq__theta_m_sq", "psi_a_dot_sq__theta_m_dot_sq",
                                   "theta_m_sq__theta_m_dot_sq", "bias")


def test_singles_and_all_pairs_distinct() -> None:
    """8 singles, then every unordered pair once (lexicographic), then the bias; with generic
    (irrational-ish) inputs all 37 values differ."""
    pa, tm, pad, tmd = 0.31, -0.17, 1.3, -2.9
    singles = [tmd, tm, pad, pa, pa**2, pad**2, tm**2, tmd**2]
    phi = eq7_basis(pa, tm, pad, tmd)
    np.testing.assert_allclose(phi[:8], singles, rtol=1e-15)
    np.testing.assert_allclose(phi[8:36], [a * b for a, b in itertools.combinations(singles, 2)],
                               rtol=1e-15)
    assert len(np.unique(np.round(phi, 14))) == 37
    names = [f"{a}__{b}" for a, b in itertools.combinations(EQ7_SINGLE_NAMES, 2)]
    assert list(EQ7_TERM_NAMES[8:36]) == names


@pytest.mark.parametrize("sym", [ca.SX, ca.MX])
def test_casadi_and_numpy_agree(sym: type, rng: np.random.Generator) -> None:
    x = sym.sym("x", 4)
    f = ca.Function("phi", [x], [eq7_basis(x[0], x[1], x[2], x[3])])
    assert f.size_out(0) == (37, 1)
    q, qd = _states(rng, 50)
    phi_np = eq7_basis_numpy(q, qd)
    assert phi_np.shape == (50, 37)
    for n in range(50):
        sym_val = np.array(f([q[n, 0], q[n, 1], qd[n, 0], qd[n, 1]])).ravel()
        np.testing.assert_allclose(sym_val, phi_np[n], rtol=1e-13, atol=0.0)
        np.testing.assert_allclose(eq7_basis(*q[n], *qd[n]), phi_np[n], rtol=1e-15)
    np.testing.assert_array_equal(eq7_basis_numpy(q[0], qd[0]), phi_np[0])
    with pytest.raises(ValueError, match="shape"):
        eq7_basis_numpy(q, qd[:, :1])


def test_joint_disturbance_linear_in_k_and_scaled(rng: np.random.Generator) -> None:
    q, qd = _states(rng, 1)
    q, qd = q[0], qd[0]
    k1, k2, k3, k4 = rng.normal(size=(4, 37))
    one = np.ones(2)
    ta1, tm1 = joint_disturbance(q, qd, k1, k2, one)
    ta2, tm2 = joint_disturbance(q, qd, k3, k4, one)
    ta, tm = joint_disturbance(q, qd, 2.0 * k1 - 0.5 * k3, 2.0 * k2 - 0.5 * k4, one)
    assert ta == pytest.approx(2.0 * ta1 - 0.5 * ta2, rel=1e-12)
    assert tm == pytest.approx(2.0 * tm1 - 0.5 * tm2, rel=1e-12)
    ts_a, ts_m = joint_disturbance(q, qd, k1, k2, np.array([2.0, 3.0]))   # Example 2 factors
    assert ts_a == pytest.approx(2.0 * ta1, rel=1e-15)
    assert ts_m == pytest.approx(3.0 * tm1, rel=1e-15)
    phi = eq7_basis_numpy(q, qd)
    assert ta1 == pytest.approx(k1 @ phi, rel=1e-14)
    # unit coefficient vectors pick single terms
    e2 = np.eye(37)[1]
    assert joint_disturbance(q, qd, e2, e2, one) == pytest.approx((q[1], q[1]))


def test_joint_disturbance_symbolic_twin(rng: np.random.Generator) -> None:
    q_s, qd_s = ca.SX.sym("q", 2), ca.SX.sym("qd", 2)
    ka, km, sc = ca.SX.sym("ka", 37), ca.SX.sym("km", 37), ca.SX.sym("s", 2)
    f = ca.Function("Td", [q_s, qd_s, ka, km, sc], list(joint_disturbance(q_s, qd_s, ka, km, sc)),
                    ["q", "qd", "k_az", "k_el", "scale"], ["T_da", "T_dm"])
    params = DisturbanceParams.from_dict(shipped_table(), "default")
    g = ca.Function("Td_p", [q_s, qd_s], list(joint_disturbance(
        q_s, qd_s, params.k_azimuth, params.k_elevation, params.scale)))
    for q, qd in zip(*_states(rng, 20), strict=True):
        expect = joint_disturbance(q, qd, params.k_azimuth, params.k_elevation, params.scale)
        out = f(q=q, qd=qd, k_az=params.k_azimuth, k_el=params.k_elevation, scale=params.scale)
        np.testing.assert_allclose([float(out["T_da"]), float(out["T_dm"])], expect, rtol=1e-12)
        np.testing.assert_allclose([float(v) for v in g(q, qd)], expect, rtol=1e-12)


# --- parameter table --------------------------------------------------------------------------

def test_shipped_friction_and_springs_oppose_motion() -> None:
    # Own-axis viscous friction and cable springs take energy out / pull back to centre:
    # dT/d(rate) < 0 and dT/d(angle) < 0 at the origin on each axis.
    p = DisturbanceParams.from_dict(shipped_table(), "shipped")
    idx = EQ7_TERM_NAMES.index
    assert p.k_azimuth[idx("psi_a_dot")] < 0 and p.k_azimuth[idx("psi_a")] < 0
    assert p.k_elevation[idx("theta_m_dot")] < 0 and p.k_elevation[idx("theta_m")] < 0
    # Power of the disturbance on the joints at Example 1's operating point is dissipative.
    w = 2 * np.pi * np.deg2rad(5.0)        # peak rate of 5 deg at 1 Hz, at the centre
    t_d = np.array(joint_disturbance(np.array([0.0, 0.0]), np.array([w, w]), p.k_azimuth,
                                     p.k_elevation, p.scale))
    bias = np.array([p.k_azimuth[-1], p.k_elevation[-1]])
    assert np.all((t_d - bias) * w < 0), t_d


def test_table_round_trip_and_sparse_rule() -> None:
    table = shipped_table()
    p = DisturbanceParams.from_dict(table, "t.toml")
    for sparse in (True, False):
        q = DisturbanceParams.from_dict(p.to_dict(sparse=sparse), "t.toml")
        np.testing.assert_array_equal(q.to_vector(), p.to_vector())
    assert p.to_vector().shape == (76,)
    dense = p.to_dict(sparse=False)
    assert len(dense["azimuth"]) == 37 and dense["unlisted_terms_zero"] is False
    # a sparse table without the explicit flag is refused
    strict = dict(table, unlisted_terms_zero=False)
    with pytest.raises(ValueError, match=r"t\.toml: missing field\(s\) \['azimuth\..*unlisted_terms_zero = true"):
        DisturbanceParams.from_dict(strict, "t.toml")
    with pytest.raises(ValueError, match=r"t\.toml: missing field\(s\) \['unlisted_terms_zero'\]"):
        DisturbanceParams.from_dict({k: v for k, v in table.items()
                                     if k != "unlisted_terms_zero"}, "t.toml")


@pytest.mark.parametrize(("change", "match"), [
    ({"azimuth": {"psi_a_dott": 0.1}}, r"t\.toml: unknown field\(s\) \['azimuth\.psi_a_dott'\].*EQ7_TERM_NAMES"),
    ({"elevation": {"bias": "0.1"}}, r"t\.toml\.elevation\.bias = '0\.1' must be a number"),
    ({"elevation": {"bias": float("inf")}}, r"elevation\.bias = inf"),
    ({"scale": {"azimuth": 2.0}}, r"t\.toml: missing field\(s\) \['scale\.elevation'\]"),
    ({"scale": {"azimuth": -2.0, "elevation": 3.0}}, r"t\.toml\.scale\.azimuth = -2\.0 out of range \[0, inf\)"),
    ({"unlisted_terms_zero": "yes"}, "unlisted_terms_zero = 'yes'"),
    ({"friction": {}}, r"t\.toml: unknown field\(s\) \['friction'\]"),
])
def test_table_errors_name_the_field(change: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        DisturbanceParams.from_dict(dict(shipped_table(), **change), "t.toml")


def test_dataclass_validation() -> None:
    k = np.zeros(37)
    with pytest.raises(ValueError, match=r"k_azimuth has shape \(36,\)"):
        DisturbanceParams(np.zeros(36), k, np.ones(2))
    with pytest.raises(ValueError, match=r"k_elevation\[3\] = nan"):
        DisturbanceParams(k, np.where(np.arange(37) == 3, np.nan, 0.0), np.ones(2))
    with pytest.raises(ValueError, match=r"scale has shape"):
        DisturbanceParams(k, k, np.ones(3))
    p = DisturbanceParams(k, k, [2.0, 3.0])
    assert not p.scale.flags.writeable
    with pytest.raises(ValueError, match="axis 'roll'"):
        p.coefficients("roll")


def test_joint_disturbance_mixed_numeric_and_symbolic(rng: np.random.Generator) -> None:
    """Numeric state with symbolic coefficients (as when k is a Function input p)."""
    q, qd = (v[0] for v in _states(rng, 1))
    ka, km = ca.MX.sym("ka", 37), ca.MX.sym("km", 37)
    f = ca.Function("Td", [ka, km], list(joint_disturbance(q, qd, ka, km, [2.0, 3.0])))
    k_a, k_m = rng.normal(size=(2, 37))
    expect = joint_disturbance(q, qd, k_a, k_m, [2.0, 3.0])
    np.testing.assert_allclose([float(v) for v in f(k_a, k_m)], expect, rtol=1e-12)
