"""Symbolic Newton-Euler equations of the two-axis gimbal on a moving base (Eq. 1).

The derivation follows MODEL.md exactly. Twelve scalar equations are written as residuals
``res(x, T) = 0`` (inertial terms minus applied forces and moments), six for the inner gimbal m
and six for the outer gimbal a; within a body: Newton in the body frame, then Euler about the
centre of gravity in the body frame. Eq. 1,

    F_hat @ qdd + R_hat @ reactions = D_hat + G_hat @ T,

is read off the residuals, which are linear in the unknowns:
``F_hat = d res/d qdd``, ``R_hat = d res/d reactions``, ``G_hat = -d res/d T`` and
``D_hat = -res(qdd = 0, reactions = 0, T = 0)``.

Every parameter stays a symbol, so one derivation serves every parameter table.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import sympy as sp

from .frames import R_am, R_ba, R_ob, skew
from .params import PARAM_NAMES

__all__ = ["EOM", "derive_eom", "BASE_NAMES", "REACTION_NAMES"]

#: Order of the base-motion vector (MODEL.md).
BASE_NAMES = ("phi", "theta", "psi", "p", "q", "r", "p_dot", "q_dot", "r_dot", "a_x", "a_y",
              "a_z")
#: Order of the reaction vector (MODEL.md).
REACTION_NAMES = ("F_am_x", "F_am_y", "F_am_z", "F_ab_x", "F_ab_y", "F_ab_z", "M_amx", "M_amz",
                  "M_abx", "M_aby")


@dataclass(frozen=True)
class EOM:
    """Eq. 1 as sympy matrices in symbols only (no numbers from any table).

    Attributes
    ----------
    q, qd, qdd, tau : sympy.Matrix
        Joint angles ``[psi_a, theta_m]`` [rad], rates [rad/s], accelerations [rad/s^2] and
        total joint torques ``[T_a, T_e]`` [N m], each 2x1.
    base : sympy.Matrix
        Base motion, 12x1, order :data:`BASE_NAMES`.
    p : sympy.Matrix
        Parameters, 27x1, order :data:`codegen.params.PARAM_NAMES`.
    reactions : sympy.Matrix
        Joint reactions, 10x1, order :data:`REACTION_NAMES`.
    F, R, D, G : sympy.Matrix
        ``F_hat`` (12x2), ``R_hat`` (12x10), ``D_hat`` (12x1, no joint disturbance), ``G_hat``
        (12x2) of Eq. 1.
    N : sympy.Matrix
        2x12 row combinations that annihilate the reactions, ``N @ R_hat = 0`` and
        ``N @ G_hat = I``: row 0 is the moment balance of bodies a and m about the azimuth
        axis, row 1 that of body m about the elevation axis. They reduce Eq. 1 to
        ``M(q) qdd = h(q, qd, base) + T`` with ``M = N F_hat`` and ``h = N D_hat``.
    seconds : float
        Wall time the derivation took [s] (reported by ``gimbal regenerate``).
    """

    q: sp.Matrix
    qd: sp.Matrix
    qdd: sp.Matrix
    tau: sp.Matrix
    base: sp.Matrix
    p: sp.Matrix
    reactions: sp.Matrix
    F: sp.Matrix
    R: sp.Matrix
    D: sp.Matrix
    G: sp.Matrix
    N: sp.Matrix
    seconds: float


def _sym3(J: list[sp.Symbol]) -> sp.Matrix:
    xx, yy, zz, xy, xz, yz = J
    return sp.Matrix([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])


def derive_eom() -> EOM:
    """Derive Eq. 1 for the two-axis gimbal by Newton-Euler (MODEL.md conventions).

    Returns
    -------
    EOM
        The symbolic matrices and their symbols.

    References
    ----------
    Leblebicioglu, Atesoglu, Cakmakci, "NN based active disturbance rejection controller for
    a multi-axis gimbal system", Sec. II, Eq. 1; Atesoglu et al. [19] for the model.
    """
    start = time.perf_counter()
    psi_a, theta_m = sp.symbols("psi_a theta_m", real=True)
    qd = sp.Matrix(sp.symbols("psi_a_dot theta_m_dot", real=True))
    qdd = sp.Matrix(sp.symbols("psi_a_ddot theta_m_ddot", real=True))
    tau = sp.Matrix(sp.symbols("T_a T_e", real=True))
    base = sp.Matrix(sp.symbols(" ".join(BASE_NAMES), real=True))
    p = sp.Matrix(sp.symbols(" ".join(PARAM_NAMES), real=True))
    lam = sp.Matrix(sp.symbols(" ".join(REACTION_NAMES), real=True))

    phi, theta, psi = base[0:3]
    w_b = sp.Matrix(base[3:6])          # omega_b/o in b
    al_b = sp.Matrix(base[6:9])         # its derivative, in b
    a_B = sp.Matrix(base[9:12])         # acceleration of B, in b, without gravity
    g = p[0]
    m_a, m_m = p[1], p[2]
    r_ab, r_ma, r_Ga, r_Gm = (sp.Matrix(p[3 + 3 * k:6 + 3 * k]) for k in range(4))
    J_a = _sym3(list(p[15:21]))
    J_m = _sym3(list(p[21:27]))
    e_y = sp.Matrix([0, 1, 0])
    e_z = sp.Matrix([0, 0, 1])

    Rba = R_ba(psi_a)
    Ram = R_am(theta_m)
    g_b = R_ob(phi, theta, psi).T * sp.Matrix([0, 0, g])
    g_a = Rba.T * g_b
    g_m = Ram.T * g_a

    # Angular velocity and acceleration of a (in a) and m (in m). d/dt of a frame's own
    # components equals the inertial derivative minus omega x (.), hence the cross terms.
    w_a = Rba.T * w_b + qd[0] * e_z
    al_a = Rba.T * al_b + qdd[0] * e_z + qd[0] * w_a.cross(e_z)
    w_m = Ram.T * w_a + qd[1] * e_y
    al_m = Ram.T * al_a + qdd[1] * e_y + qd[1] * w_m.cross(e_y)

    def rigid(acc_origin: sp.Matrix, al: sp.Matrix, w: sp.Matrix, r: sp.Matrix) -> sp.Matrix:
        return acc_origin + al.cross(r) + w.cross(w.cross(r))

    a_A = Rba.T * rigid(a_B, al_b, w_b, r_ab)      # in a
    a_M = rigid(a_A, al_a, w_a, r_ma)              # in a
    a_Ga = rigid(a_A, al_a, w_a, r_Ga)             # in a
    a_Gm = rigid(Ram.T * a_M, al_m, w_m, r_Gm)     # in m

    F_am = sp.Matrix(lam[0:3])                     # a on m at M, in a
    F_ab = sp.Matrix(lam[3:6])                     # b on a at A, in a
    M_am = sp.Matrix([lam[6], tau[1], lam[7]])     # a on m about M, in m
    M_ab = sp.Matrix([lam[8], lam[9], tau[0]])     # b on a about A, in a
    F_am_m = Ram.T * F_am

    newton_m = m_m * a_Gm - F_am_m - m_m * g_m
    euler_m = J_m * al_m + w_m.cross(J_m * w_m) - M_am - (-r_Gm).cross(F_am_m)
    newton_a = m_a * a_Ga - F_ab + F_am - m_a * g_a
    euler_a = (J_a * al_a + w_a.cross(J_a * w_a) - M_ab + Ram * M_am
               - (-r_Ga).cross(F_ab) - (r_ma - r_Ga).cross(-F_am))
    res = sp.Matrix.vstack(newton_m, euler_m, newton_a, euler_a)

    zero = {s: 0 for s in (*qdd, *lam, *tau)}
    F = res.jacobian(qdd)
    R = res.jacobian(lam)
    G = -res.jacobian(tau)
    D = -res.xreplace(zero)

    # Reaction-free combinations (moment balances about the joint axes): see EOM.N.
    zeros = sp.zeros(1, 3)
    n_el = sp.Matrix.hstack(e_y.T * skew(r_Gm), e_y.T, zeros, zeros)
    n_az = sp.Matrix.hstack(e_z.T * (Ram * skew(r_Gm) + skew(r_ma) * Ram), e_z.T * Ram,
                            e_z.T * skew(r_Ga), e_z.T)
    N = sp.Matrix.vstack(n_az, n_el)
    return EOM(q=sp.Matrix([psi_a, theta_m]), qd=qd, qdd=qdd, tau=tau, base=base, p=p,
               reactions=lam, F=F, R=R, D=D, G=G, N=N, seconds=time.perf_counter() - start)
