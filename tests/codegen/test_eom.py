"""Symbolic identities of the derived Eq. 1 (exact, in sympy)."""

from __future__ import annotations

import pytest
import sympy as sp

from codegen import derive_eom


@pytest.fixture(scope="module")
def eom():
    return derive_eom()


def test_shapes(eom) -> None:
    assert eom.F.shape == (12, 2)
    assert eom.R.shape == (12, 10)
    assert eom.D.shape == (12, 1)
    assert eom.G.shape == (12, 2)


def test_reaction_free_rows_annihilate_reactions(eom) -> None:
    assert sp.simplify(eom.N * eom.R) == sp.zeros(2, 10)
    assert sp.simplify(eom.N * eom.G) == sp.eye(2)


def test_mass_matrix_symmetric(eom) -> None:
    M = eom.N * eom.F
    assert sp.simplify(M[0, 1] - M[1, 0]) == 0


def test_torques_enter_only_where_the_motors_act(eom) -> None:
    # T_e acts on m about y_m (row 5) and reacts on a (rows 10-12); T_a acts on a about z_a.
    G = eom.G
    assert G[:, 0].T == sp.Matrix([[0] * 11 + [1]])
    assert G[4, 1] == 1 and all(G[i, 1] == 0 for i in range(9) if i != 4)


def test_fixed_base_upright_elevation_inertia(eom) -> None:
    # Pure elevation rotation on a base at rest, g = 0, CoG on the axis: J_m,yy theta_ddot = T_e.
    M = eom.N * eom.F
    rest = {s: 0 for s in eom.base}
    yy = next(s for s in eom.p if s.name == "J_m_yy")
    gm = [s for s in eom.p if s.name.startswith("r_Gm")]
    off = [s for s in eom.p if s.name in ("J_m_xy", "J_m_yz")]
    subs = {**rest, **{s: 0 for s in gm + off}}
    assert sp.simplify(M[1, 1].xreplace(subs) - yy) == 0
