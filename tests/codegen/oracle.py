"""Independent test oracle for the two-axis gimbal dynamics (MODEL.md conventions).

Two derivations that share no code with the production model (``codegen``):

* **Kane** (:func:`kane_oracle`): the joint accelerations come from
  ``sympy.physics.mechanics.KanesMethod`` for the two-DOF system (azimuth ``psi_a`` about
  ``z_b``, elevation ``theta_m`` about ``y_a``) on a base with prescribed motion. The result
  is ``M(q) qdd = f(q, qd, base, p) + tau``, derived once, lambdified to numpy and cached.
* **Newton-Euler** (:func:`newton_euler`): a direct numeric recursion in numpy that, given
  ``q, qd, qdd``, returns the ten joint reactions of Eq. 1 and the joint torques that the
  Euler equations imply.

Plus :func:`energy`, the kinetic and gravitational potential energy of the two bodies, for
energy-conservation checks. The parameter vector is assembled here from the fields of
:class:`codegen.params.GimbalParams` (``g, m_a, m_m, r_ab, r_ma, r_Ga, r_Gm, J_a, J_m``), not
from ``GimbalParams.to_vector``, so that the oracle does not inherit its ordering.

Conventions (MODEL.md): ``q, qd, qdd, tau`` are ``[azimuth, elevation]``; ``base`` is
``[phi, theta, psi, p, q, r, p_dot, q_dot, r_dot, a_x, a_y, a_z]`` (rad, rad/s, rad/s^2,
m/s^2, with ``a`` the acceleration of B without gravity, in b); reactions are
``[F_a/m (x,y,z) in a, F_a/b (x,y,z) in a, M_amx, M_amz (in m, about M), M_abx, M_aby
(in a, about A)]`` in N and N m.

References
----------
Leblebicioglu, Atesoglu, Cakmakci, NN-assisted ADRC of a two-axis gimbal, Eq. (1).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import sympy as sp
from numpy.typing import ArrayLike, NDArray
from sympy.physics import mechanics as me

__all__ = [
    "ParamsLike",
    "KaneOracle",
    "kane_oracle",
    "mass_forcing",
    "numeric_forward",
    "numeric_inverse",
    "newton_euler",
    "energy",
    "param_vector",
    "rot_x",
    "rot_y",
    "rot_z",
]

FloatArray = NDArray[np.float64]


class ParamsLike(Protocol):
    """What the oracle reads from a parameter object (``codegen.params.GimbalParams``), SI."""

    @property
    def g(self) -> float: ...
    @property
    def m_a(self) -> float: ...
    @property
    def m_m(self) -> float: ...
    @property
    def r_ab(self) -> ArrayLike: ...
    @property
    def r_ma(self) -> ArrayLike: ...
    @property
    def r_Ga(self) -> ArrayLike: ...
    @property
    def r_Gm(self) -> ArrayLike: ...
    @property
    def J_a(self) -> ArrayLike: ...
    @property
    def J_m(self) -> ArrayLike: ...


# --------------------------------------------------------------------------------------------
# Rotations (MODEL.md: right-handed, R_ob = Rz(psi) Ry(theta) Rx(phi) maps b-vectors to o)
# --------------------------------------------------------------------------------------------
def rot_x(t: float) -> FloatArray:
    """Rotation matrix about x by ``t`` [rad]."""
    c, s = np.cos(t), np.sin(t)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(t: float) -> FloatArray:
    """Rotation matrix about y by ``t`` [rad]."""
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(t: float) -> FloatArray:
    """Rotation matrix about z by ``t`` [rad]."""
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def param_vector(params: ParamsLike) -> FloatArray:
    """Oracle parameter vector, built field by field from a ``GimbalParams``.

    Parameters
    ----------
    params : ParamsLike
        Parameters in SI (a ``GimbalParams`` or any object with the fields ``g, m_a, m_m,
        r_ab, r_ma, r_Ga, r_Gm, J_a, J_m``).

    Returns
    -------
    ndarray, shape (27,)
        ``[g, m_a, m_m, r_ab(3), r_ma(3), r_Ga(3), r_Gm(3), J_a(xx,yy,zz,xy,xz,yz),
        J_m(xx,yy,zz,xy,xz,yz)]`` [SI].
    """
    out = [float(params.g), float(params.m_a), float(params.m_m)]
    for name in ("r_ab", "r_ma", "r_Ga", "r_Gm"):
        out.extend(np.asarray(getattr(params, name), dtype=float).reshape(3))
    for name in ("J_a", "J_m"):
        J = np.asarray(getattr(params, name), dtype=float).reshape(3, 3)
        out.extend([J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[0, 2], J[1, 2]])
    return np.array(out, dtype=np.float64)


# --------------------------------------------------------------------------------------------
# Kane's method (sympy.physics.mechanics)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class KaneOracle:
    """Lambdified Kane equations ``M(q) qdd = f(q, qd, base, p) + tau``.

    Attributes
    ----------
    mass : callable
        ``mass(q1, q2, u1, u2, *base12, *p27) -> (2, 2)`` mass matrix [kg m^2].
    forcing : callable
        Same arguments, returns the (2, 1) generalized forcing at zero joint torque [N m].
    torque_jacobian : sympy.Matrix
        ``d(forcing)/d(T_a, T_e)`` of the symbolic forcing; the identity if the joint torques
        enter as generalized forces one to one.
    dcm_ob : sympy.Matrix
        ``o.dcm(b)`` as built by sympy (maps b-components to o-components), for checking the
        base orientation against ``Rz(psi) Ry(theta) Rx(phi)``.
    base_symbols : tuple of sympy.Symbol
        The 12 base symbols, in the order of ``base``.
    """

    mass: Callable[..., FloatArray]
    forcing: Callable[..., FloatArray]
    torque_jacobian: sp.Matrix
    dcm_ob: sp.Matrix
    base_symbols: tuple[sp.Symbol, ...]


def _dyadic(frame: me.ReferenceFrame, J: sp.Matrix) -> me.Dyadic:
    """Inertia dyadic whose matrix in ``frame`` is exactly ``J`` (entry (i, j) = J[i, j])."""
    axes = (frame.x, frame.y, frame.z)
    out = 0 * (frame.x | frame.x)
    for i in range(3):
        for j in range(3):
            out += J[i, j] * (axes[i] | axes[j])
    return out


def _sym_tensor(prefix: str) -> tuple[sp.Matrix, list[sp.Symbol]]:
    names = ("xx", "yy", "zz", "xy", "xz", "yz")
    s = dict(zip(names, sp.symbols([f"{prefix}_{n}" for n in names], real=True), strict=True))
    J = sp.Matrix([[s["xx"], s["xy"], s["xz"]],
                   [s["xy"], s["yy"], s["yz"]],
                   [s["xz"], s["yz"], s["zz"]]])
    return J, [s[n] for n in names]


@functools.lru_cache(maxsize=1)
def kane_oracle() -> KaneOracle:
    """Derive the gimbal equations with ``KanesMethod`` (once per process) and lambdify them.

    The base b moves with prescribed motion: its attitude enters through constant Euler
    symbols (only gravity sees it), its angular velocity ``[p, q, r]`` (in b) is set directly
    on the frame as time functions whose derivatives are replaced by ``p_dot, q_dot, r_dot``,
    and the acceleration of B is set directly to ``[a_x, a_y, a_z]`` (in b).

    Returns
    -------
    KaneOracle
        The lambdified mass matrix and forcing, and symbolic checks of the set-up.
    """
    t = me.dynamicsymbols._t
    q1, q2, u1, u2 = me.dynamicsymbols("psi_a theta_m u_a u_e")
    wx, wy, wz = me.dynamicsymbols("w_x w_y w_z")
    phi, theta, psi = sp.symbols("phi theta psi", real=True)
    wxs, wys, wzs = sp.symbols("p q r", real=True)
    dwx, dwy, dwz = sp.symbols("p_dot q_dot r_dot", real=True)
    ax, ay, az = sp.symbols("a_x a_y a_z", real=True)
    T_a, T_e = sp.symbols("T_a T_e", real=True)
    g, m_a, m_m = sp.symbols("g m_a m_m", positive=True)
    r = {n: sp.Matrix(sp.symbols(f"{n}_x {n}_y {n}_z", real=True))
         for n in ("r_ab", "r_ma", "r_Ga", "r_Gm")}
    J_a, J_a_syms = _sym_tensor("J_a")
    J_m, J_m_syms = _sym_tensor("J_m")

    o = me.ReferenceFrame("o")
    b = me.ReferenceFrame("b")
    b.orient_body_fixed(o, (psi, theta, phi), "ZYX")
    b.set_ang_vel(o, wx * b.x + wy * b.y + wz * b.z)
    a = me.ReferenceFrame("a")
    a.orient_axis(b, b.z, q1)
    a.set_ang_vel(b, u1 * b.z)
    m = me.ReferenceFrame("m")
    m.orient_axis(a, a.y, q2)
    m.set_ang_vel(a, u2 * a.y)

    def vec(frame: me.ReferenceFrame, comp: sp.Matrix) -> me.Vector:
        return comp[0] * frame.x + comp[1] * frame.y + comp[2] * frame.z

    B = me.Point("B")
    B.set_vel(o, 0)  # irrelevant: only partial velocities (u-coefficients) and accelerations
    B.set_acc(o, ax * b.x + ay * b.y + az * b.z)
    A = B.locatenew("A", vec(b, r["r_ab"]))
    M = A.locatenew("M", vec(a, r["r_ma"]))
    Ga = A.locatenew("Ga", vec(a, r["r_Ga"]))
    Gm = M.locatenew("Gm", vec(m, r["r_Gm"]))
    for point, parent, frame in ((A, B, b), (M, A, a), (Ga, A, a), (Gm, M, m)):
        point.v2pt_theory(parent, o, frame)
        point.a2pt_theory(parent, o, frame)

    body_a = me.RigidBody("a", Ga, a, m_a, (_dyadic(a, J_a), Ga))
    body_m = me.RigidBody("m", Gm, m, m_m, (_dyadic(m, J_m), Gm))
    loads = [
        (a, T_a * a.z - T_e * m.y),  # motor torque T_a on a; reaction of the elevation motor
        (m, T_e * m.y),
        (Ga, m_a * g * o.z),  # NED: gravity points along +z_o
        (Gm, m_m * g * o.z),
    ]
    kane = me.KanesMethod(o, q_ind=[q1, q2], u_ind=[u1, u2],
                          kd_eqs=[q1.diff(t) - u1, q2.diff(t) - u2])
    kane.kanes_equations([body_a, body_m], loads)

    qs, us = sp.symbols("q_1 q_2", real=True), sp.symbols("u_1 u_2", real=True)
    to_plain = {wx.diff(t): dwx, wy.diff(t): dwy, wz.diff(t): dwz}
    to_plain2 = {wx: wxs, wy: wys, wz: wzs, q1: qs[0], q2: qs[1], u1: us[0], u2: us[1]}
    MM = me.msubs(me.msubs(kane.mass_matrix, to_plain), to_plain2)
    ff = me.msubs(me.msubs(kane.forcing, to_plain), to_plain2)
    leftover = (MM.free_symbols | ff.free_symbols) - {t}
    bad = [s for s in MM.atoms(sp.Derivative) | ff.atoms(sp.Derivative)]
    if bad:
        raise RuntimeError(f"unsubstituted derivatives in the Kane equations: {bad}")
    torque_jac = ff.jacobian([T_a, T_e])
    f0 = ff.subs({T_a: 0, T_e: 0})

    base_syms = (phi, theta, psi, wxs, wys, wzs, dwx, dwy, dwz, ax, ay, az)
    p_syms = [g, m_a, m_m, *r["r_ab"], *r["r_ma"], *r["r_Ga"], *r["r_Gm"], *J_a_syms,
              *J_m_syms]
    args = [*qs, *us, *base_syms, *p_syms]
    unknown = leftover - set(args) - {T_a, T_e}
    if unknown:
        raise RuntimeError(f"unexpected symbols in the Kane equations: {unknown}")
    mass_fn = sp.lambdify(args, MM, modules="numpy", cse=True)
    forcing_fn = sp.lambdify(args, f0, modules="numpy", cse=True)
    return KaneOracle(mass=mass_fn, forcing=forcing_fn, torque_jacobian=torque_jac,
                      dcm_ob=o.dcm(b), base_symbols=base_syms)


def _args(q: ArrayLike, qd: ArrayLike, base: ArrayLike, params: ParamsLike) -> list[float]:
    q, qd, base = (np.asarray(x, dtype=float) for x in (q, qd, base))
    if q.shape != (2,) or qd.shape != (2,) or base.shape != (12,):
        raise ValueError(f"expected q, qd of shape (2,) and base of shape (12,), got "
                         f"{q.shape}, {qd.shape}, {base.shape}")
    return [*q, *qd, *base, *param_vector(params)]


def mass_forcing(q: ArrayLike, qd: ArrayLike, base: ArrayLike,
                 params: ParamsLike) -> tuple[FloatArray, FloatArray]:
    """Kane mass matrix and zero-torque forcing at one state.

    Parameters
    ----------
    q, qd : array_like, shape (2,)
        Joint angles [rad] and rates [rad/s], ``[azimuth, elevation]``.
    base : array_like, shape (12,)
        Base motion (MODEL.md order).
    params : codegen.params.GimbalParams
        Parameters in SI.

    Returns
    -------
    M : ndarray, shape (2, 2)
        Mass matrix [kg m^2].
    f : ndarray, shape (2,)
        Forcing at zero joint torque [N m]; the equations are ``M qdd = f + tau``.
    """
    k = kane_oracle()
    args = _args(q, qd, base, params)
    M = np.asarray(k.mass(*args), dtype=float).reshape(2, 2)
    f = np.asarray(k.forcing(*args), dtype=float).reshape(2)
    return M, f


def numeric_forward(q: ArrayLike, qd: ArrayLike, tau: ArrayLike, base: ArrayLike,
                    params: ParamsLike) -> FloatArray:
    """Joint accelerations from the Kane equations, ``qdd = M^-1 (f + tau)``.

    Parameters
    ----------
    q, qd : array_like, shape (2,)
        Joint angles [rad] and rates [rad/s].
    tau : array_like, shape (2,)
        Total joint torques ``[T_a, T_e]`` [N m].
    base : array_like, shape (12,)
        Base motion (MODEL.md order).
    params : codegen.params.GimbalParams
        Parameters in SI.

    Returns
    -------
    ndarray, shape (2,)
        ``[psi_a_ddot, theta_m_ddot]`` [rad/s^2].
    """
    M, f = mass_forcing(q, qd, base, params)
    return np.linalg.solve(M, f + np.asarray(tau, dtype=float).reshape(2))


def numeric_inverse(q: ArrayLike, qd: ArrayLike, qdd: ArrayLike, base: ArrayLike,
                    params: ParamsLike) -> FloatArray:
    """Joint torques from the Kane equations, ``tau = M qdd - f``.

    Parameters
    ----------
    q, qd, qdd : array_like, shape (2,)
        Joint angles [rad], rates [rad/s] and accelerations [rad/s^2].
    base : array_like, shape (12,)
        Base motion (MODEL.md order).
    params : codegen.params.GimbalParams
        Parameters in SI.

    Returns
    -------
    ndarray, shape (2,)
        ``[T_a, T_e]`` [N m].
    """
    M, f = mass_forcing(q, qd, base, params)
    return M @ np.asarray(qdd, dtype=float).reshape(2) - f


# --------------------------------------------------------------------------------------------
# Numeric Newton-Euler and energy (numpy only)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Kinematics:
    R_ob: FloatArray
    R_ba: FloatArray
    R_am: FloatArray
    w_b: FloatArray  # omega_b/o in b
    w_a: FloatArray  # omega_a/o in a
    w_m: FloatArray  # omega_m/o in m


def _rotations_rates(q: FloatArray, qd: FloatArray, base: FloatArray) -> _Kinematics:
    R_ob = rot_z(base[2]) @ rot_y(base[1]) @ rot_x(base[0])
    R_ba, R_am = rot_z(q[0]), rot_y(q[1])
    w_b = base[3:6]
    w_a = R_ba.T @ w_b + np.array([0.0, 0.0, qd[0]])
    w_m = R_am.T @ w_a + np.array([0.0, qd[1], 0.0])
    return _Kinematics(R_ob, R_ba, R_am, w_b, w_a, w_m)


def newton_euler(q: ArrayLike, qd: ArrayLike, qdd: ArrayLike, base: ArrayLike,
                 params: ParamsLike) -> tuple[FloatArray, FloatArray]:
    """Joint reactions and joint torques from a numeric Newton-Euler recursion.

    Kinematics run outward (b -> a -> m); Newton's law ``m a_G = F + m g`` and Euler's law
    about the centre of gravity ``J alpha + omega x (J omega) = sum of moments`` (in each
    body's frame) then run inward (m, then a).

    Parameters
    ----------
    q, qd, qdd : array_like, shape (2,)
        Joint angles [rad], rates [rad/s] and accelerations [rad/s^2].
    base : array_like, shape (12,)
        Base motion (MODEL.md order).
    params : codegen.params.GimbalParams
        Parameters in SI.

    Returns
    -------
    reactions : ndarray, shape (10,)
        ``[F_a/m (in a), F_a/b (in a), M_amx, M_amz, M_abx, M_aby]`` [N, N m].
    tau : ndarray, shape (2,)
        ``[T_a, T_e]`` [N m]: the z_a component of the moment b exerts on a about A, and
        the y_m component of the moment a exerts on m about M, that these accelerations need.
    """
    q, qd, qdd, base = (np.asarray(x, dtype=float) for x in (q, qd, qdd, base))
    k = _rotations_rates(q, qd, base)
    g_o = np.array([0.0, 0.0, float(params.g)])
    r_ab, r_ma, r_Ga, r_Gm = (np.asarray(getattr(params, n), dtype=float)
                              for n in ("r_ab", "r_ma", "r_Ga", "r_Gm"))
    J_a, J_m = np.asarray(params.J_a, dtype=float), np.asarray(params.J_m, dtype=float)
    m_a, m_m = float(params.m_a), float(params.m_m)

    # angular accelerations: alpha_child = alpha_parent + qdd e + omega_child x (qd e)
    al_b = base[6:9]
    e3, e2 = np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])
    al_a = k.R_ba.T @ al_b + qdd[0] * e3 + np.cross(k.w_a, qd[0] * e3)
    al_m = k.R_am.T @ al_a + qdd[1] * e2 + np.cross(k.w_m, qd[1] * e2)

    def carry(acc: FloatArray, al: FloatArray, w: FloatArray, rr: FloatArray) -> FloatArray:
        return acc + np.cross(al, rr) + np.cross(w, np.cross(w, rr))

    acc_A_b = carry(base[9:12], al_b, k.w_b, r_ab)
    acc_A_a = k.R_ba.T @ acc_A_b
    acc_M_a = carry(acc_A_a, al_a, k.w_a, r_ma)
    acc_Ga_a = carry(acc_A_a, al_a, k.w_a, r_Ga)
    acc_Gm_m = carry(k.R_am.T @ acc_M_a, al_m, k.w_m, r_Gm)
    g_b = k.R_ob.T @ g_o
    g_a = k.R_ba.T @ g_b
    g_m = k.R_am.T @ g_a

    # body m: forces a->m at M; moment a->m about M
    F_am_m = m_m * (acc_Gm_m - g_m)
    M_am_m = J_m @ al_m + np.cross(k.w_m, J_m @ k.w_m) + np.cross(r_Gm, F_am_m)
    F_am_a = k.R_am @ F_am_m
    M_am_a = k.R_am @ M_am_m
    # body a: forces b->a at A, -F_am at M; moments b->a about A, -M_am
    F_ba_a = m_a * (acc_Ga_a - g_a) + F_am_a
    M_ba_a = (J_a @ al_a + np.cross(k.w_a, J_a @ k.w_a) + np.cross(r_Ga, F_ba_a)
              + M_am_a + np.cross(r_ma - r_Ga, F_am_a))
    reactions = np.concatenate([F_am_a, F_ba_a, [M_am_m[0], M_am_m[2], M_ba_a[0], M_ba_a[1]]])
    return reactions, np.array([M_ba_a[2], M_am_m[1]])


def energy(q: ArrayLike, qd: ArrayLike, base: ArrayLike, params: ParamsLike,
           v_B: ArrayLike = (0.0, 0.0, 0.0)) -> tuple[float, float]:
    """Kinetic and gravitational potential energy of the bodies a and m.

    Parameters
    ----------
    q, qd : array_like, shape (2,)
        Joint angles [rad] and rates [rad/s].
    base : array_like, shape (12,)
        Base motion; only the attitude ``phi, theta, psi`` and the rates ``p, q, r`` are used.
    params : codegen.params.GimbalParams
        Parameters in SI.
    v_B : array_like, shape (3,)
        Velocity of the base point B with respect to o, in b [m/s].

    Returns
    -------
    kinetic : float
        ``sum(m |v_G|^2 / 2 + omega . J omega / 2)`` [J].
    potential : float
        ``-sum(m g z_G)`` with ``z_G`` the o-frame (down) coordinate of each centre of
        gravity relative to B [J].
    """
    q, qd, base = (np.asarray(x, dtype=float) for x in (q, qd, base))
    k = _rotations_rates(q, qd, base)
    r_ab, r_ma, r_Ga, r_Gm = (np.asarray(getattr(params, n), dtype=float)
                              for n in ("r_ab", "r_ma", "r_Ga", "r_Gm"))
    J_a, J_m = np.asarray(params.J_a, dtype=float), np.asarray(params.J_m, dtype=float)
    m_a, m_m = float(params.m_a), float(params.m_m)
    v_A_a = k.R_ba.T @ (np.asarray(v_B, dtype=float) + np.cross(k.w_b, r_ab))
    v_Ga_a = v_A_a + np.cross(k.w_a, r_Ga)
    v_Gm_m = k.R_am.T @ (v_A_a + np.cross(k.w_a, r_ma)) + np.cross(k.w_m, r_Gm)
    kinetic = 0.5 * (m_a * v_Ga_a @ v_Ga_a + k.w_a @ J_a @ k.w_a
                     + m_m * v_Gm_m @ v_Gm_m + k.w_m @ J_m @ k.w_m)
    p_Ga_o = k.R_ob @ (r_ab + k.R_ba @ r_Ga)
    p_Gm_o = k.R_ob @ (r_ab + k.R_ba @ (r_ma + k.R_am @ r_Gm))
    potential = -float(params.g) * (m_a * p_Ga_o[2] + m_m * p_Gm_o[2])
    return float(kinetic), float(potential)
