"""Named CasADi functions of Eq. 1: matrices, mass/bias, forward dynamics and the CTM.

All functions take the parameter vector ``p`` as an input, so the same functions evaluate
the true plant, the ideal CTM and any distorted parameter set. The 12x12 system of Eq. 1 is
solved by its structure instead of a general factorisation:

1. ``N @ R_hat = 0`` (:attr:`codegen.eom.EOM.N`) reduces it to the 2x2 joint-space system
   ``M(q) qdd = h + T`` with ``M = N F_hat`` symmetric positive definite and ``h = N D_hat``;
   the 2x2 system is solved in closed form.
2. The reactions follow by block substitution in ``R_hat`` (each block is a rotation or a
   signed unit selector), in the order F_a/m, M_am, F_a/b, M_ab.

Both are exact; the structure they rely on is checked on the symbolic matrices when the
functions are built.
"""

from __future__ import annotations

import casadi as ca
import sympy as sp

from .eom import EOM
from .to_casadi import sympy_to_sx

__all__ = ["build_functions"]


def _check_structure(eom: EOM) -> None:
    """Raise if ``R_hat`` lost the block structure the substitution below relies on."""
    R = eom.R
    checks = {
        "R[0:3, 3:10] == 0": R[0:3, 3:10] == sp.zeros(3, 7),
        "R[3:6, 3:6] == 0": R[3:6, 3:6] == sp.zeros(3, 3),
        "R[3:6, 6:8] == -[e_x e_z]": R[3:6, 6:8] == sp.Matrix([[-1, 0], [0, 0], [0, -1]]),
        "R[3:6, 8:10] == 0": R[3:6, 8:10] == sp.zeros(3, 2),
        "R[6:9, 3:6] == -I": R[6:9, 3:6] == -sp.eye(3),
        "R[6:9, 6:10] == 0": R[6:9, 6:10] == sp.zeros(3, 4),
        "R[9:12, 8:10] == -[e_x e_y]": R[9:12, 8:10] == sp.Matrix([[-1, 0], [0, -1], [0, 0]]),
        "R[0:3, 0:3] orthogonal": sp.simplify(R[0:3, 0:3] * R[0:3, 0:3].T) == sp.eye(3),
    }
    broken = [name for name, ok in checks.items() if not ok]
    if broken:
        raise RuntimeError(f"Eq. 1 reaction matrix lost its block structure: {broken}")


def _reactions(R: ca.SX, rhs: ca.SX) -> ca.SX:
    """Solve ``R @ lam = rhs`` (12 rows, 10 unknowns, consistent) by block substitution."""
    F_am = R[0:3, 0:3].T @ rhs[0:3]                   # R[0:3,0:3] is orthogonal
    t_m = R[3:6, 0:3] @ F_am - rhs[3:6]
    M_am = ca.vertcat(t_m[0], t_m[2])                 # rows 3 and 5; row 4 is the y balance
    F_ab = R[6:9, 0:3] @ F_am - rhs[6:9]
    first = ca.vertcat(F_am, F_ab, M_am)
    t_a = R[9:12, 0:8] @ first - rhs[9:12]
    return ca.vertcat(first, t_a[0], t_a[1])


def _matrix(exprs: list[ca.SX], rows: int, cols: int) -> ca.SX:
    # sympy flattens row-major, CasADi reshapes column-major.
    return ca.reshape(ca.vertcat(*exprs), cols, rows).T


def build_functions(eom: EOM) -> dict[str, ca.Function]:
    """Translate Eq. 1 to SX and build the named model functions.

    Parameters
    ----------
    eom : EOM
        The symbolic model from :func:`codegen.eom.derive_eom`.

    Returns
    -------
    dict of str to casadi.Function
        ``matrices(q, qd, base, p) -> (F, R, D, G)``;
        ``mass_bias(q, qd, base, p) -> (M, h)``;
        ``forward(q, qd, tau, base, p) -> (qdd, reactions)``;
        ``inverse(q, qd, qdd, base, p) -> (tau, reactions)`` (the Computed Torque Model);
        ``forward_qdd`` and ``inverse_tau``: the same without the reactions (for loops).
    """
    _check_structure(eom)
    q, qd, tau, qdd = (ca.SX.sym(n, 2) for n in ("q", "qd", "tau", "qdd"))
    base = ca.SX.sym("base", 12)
    p = ca.SX.sym("p", eom.p.shape[0])
    sym_map = {}
    for sym_vec, sx in ((eom.q, q), (eom.qd, qd), (eom.base, base), (eom.p, p)):
        for k, s in enumerate(sym_vec):
            sym_map[s] = sx[k]
    mats = [eom.F, eom.R, eom.D, eom.G, eom.N]
    flat = sympy_to_sx([e for m in mats for e in m], sym_map)
    out, start = [], 0
    for m in mats:
        out.append(_matrix(flat[start:start + len(m)], *m.shape))
        start += len(m)
    F, R, D, G, N = out

    M = N @ F
    h = N @ D
    det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]

    def solve2(b: ca.SX) -> ca.SX:
        return ca.vertcat(M[1, 1] * b[0] - M[0, 1] * b[1], M[0, 0] * b[1] - M[1, 0] * b[0]) / det

    qdd_fwd = solve2(h + tau)
    lam_fwd = _reactions(R, D + G @ tau - F @ qdd_fwd)
    tau_inv = M @ qdd - h
    lam_inv = _reactions(R, D + G @ tau_inv - F @ qdd)

    opts = {"cse": True}
    ins3 = [q, qd, base, p]
    names3 = ["q", "qd", "base", "p"]
    fwd_in = [q, qd, tau, base, p]
    fwd_names = ["q", "qd", "tau", "base", "p"]
    inv_in = [q, qd, qdd, base, p]
    inv_names = ["q", "qd", "qdd", "base", "p"]
    return {
        "matrices": ca.Function("matrices", ins3, [F, R, D, G], names3,
                                ["F", "R", "D", "G"], opts),
        "mass_bias": ca.Function("mass_bias", ins3, [M, h], names3, ["M", "h"], opts),
        "forward": ca.Function("forward", fwd_in, [qdd_fwd, lam_fwd], fwd_names,
                               ["qdd", "reactions"], opts),
        "inverse": ca.Function("inverse", inv_in, [tau_inv, lam_inv], inv_names,
                               ["tau", "reactions"], opts),
        "forward_qdd": ca.Function("forward_qdd", fwd_in, [qdd_fwd], fwd_names, ["qdd"], opts),
        "inverse_tau": ca.Function("inverse_tau", inv_in, [tau_inv], inv_names, ["tau"], opts),
    }
