"""Joint disturbance torques of Eq. 7: friction and cable torques as a 37-term regression.

Eq. 7 (Sec. IV) gives, for each joint x in {a, m} (azimuth, elevation)::

    T_dx = k1_x theta_m_dot + k2_x theta_m + ... + k34_x psi_a_dot^2 theta_m^2
           + k35_x psi_a_dot^2 theta_m_dot^2 + k36_x theta_m_dot^2 theta_m^2 + k37_x

whose terms are "single and dual combinations of theta_m, theta_m_dot, psi_a, psi_a_dot,
theta_m^2, psi_a^2, theta_m_dot^2, psi_a_dot^2" plus a state-independent bias k37.

Term order (k index = position + 1; :data:`EQ7_TERM_NAMES`)
----------------------------------------------------------
Singles, k1..k8 (``s1..s8``)::

    k1 theta_m_dot   k2 theta_m   k3 psi_a_dot     k4 psi_a
    k5 psi_a^2       k6 psi_a_dot^2   k7 theta_m^2   k8 theta_m_dot^2

Pairs, k9..k36: all 28 unordered pairs ``s_i s_j`` (i < j) in lexicographic order of (i, j),
i.e. ``itertools.combinations(singles, 2)``: k9 = s1 s2, k10 = s1 s3, ..., k15 = s1 s8,
k16 = s2 s3, ..., k34 = s6 s7, k35 = s6 s8, k36 = s7 s8. Bias: k37 = 1.

This order reproduces every position the paper prints: k1 = theta_m_dot, k2 = theta_m,
k34 = psi_a_dot^2 theta_m^2, k35 = psi_a_dot^2 theta_m_dot^2, k36 = theta_m_dot^2 theta_m^2
(the same product as s7 s8), k37 = bias. The last three pairs of a lexicographic enumeration
are (s6, s7), (s6, s8), (s7, s8), which forces s6 = psi_a_dot^2, s7 = theta_m^2,
s8 = theta_m_dot^2; s3..s5 are not printed and are our choice (rate before angle, as k1/k2).
A pair name joins the two single names with ``__`` (e.g. ``psi_a_dot_sq__theta_m_sq``), so each
name is a bare TOML key.

Pairs include the cubic terms ``psi_a psi_a^2 = psi_a^3`` (hardening cable spring) and
``theta_m_dot theta_m_dot^2`` (rate-cubed drag), the odd terms a friction/cable model needs.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from codegen import validation as check

__all__ = [
    "AXES",
    "EQ7_SINGLE_NAMES",
    "EQ7_TERM_NAMES",
    "N_TERMS",
    "DisturbanceParams",
    "eq7_basis",
    "eq7_basis_numpy",
    "joint_disturbance",
]

#: Axis names of the coefficient tables, in the order ``[azimuth, elevation]`` (MODEL.md).
AXES: tuple[str, str] = ("azimuth", "elevation")

#: Names of the eight single terms s1..s8 (k1..k8).
EQ7_SINGLE_NAMES: tuple[str, ...] = (
    "theta_m_dot", "theta_m", "psi_a_dot", "psi_a",
    "psi_a_sq", "psi_a_dot_sq", "theta_m_sq", "theta_m_dot_sq",
)

#: The 37 Eq. 7 term names; ``EQ7_TERM_NAMES[j]`` multiplies coefficient ``k(j+1)``.
EQ7_TERM_NAMES: tuple[str, ...] = (
    *EQ7_SINGLE_NAMES,
    *(f"{a}__{b}" for a, b in itertools.combinations(EQ7_SINGLE_NAMES, 2)),
    "bias",
)

#: Number of Eq. 7 terms per axis.
N_TERMS = len(EQ7_TERM_NAMES)

_TERM_INDEX = {name: j for j, name in enumerate(EQ7_TERM_NAMES)}
_PAIRS = tuple(itertools.combinations(range(len(EQ7_SINGLE_NAMES)), 2))


def _is_casadi(*values: Any) -> bool:
    return any(isinstance(v, ca.SX | ca.MX | ca.DM) for v in values)


def _to_casadi(value: Any) -> Any:
    """CasADi types pass through; numbers and arrays become ``ca.DM``."""
    if _is_casadi(value):
        return value
    return ca.DM(np.asarray(value, dtype=np.float64))


def _terms(psi_a: Any, theta_m: Any, psi_a_dot: Any, theta_m_dot: Any, one: Any) -> list[Any]:
    """The 37 terms as a list (works for CasADi scalars and numpy arrays alike)."""
    singles = [theta_m_dot, theta_m, psi_a_dot, psi_a,
               psi_a * psi_a, psi_a_dot * psi_a_dot, theta_m * theta_m, theta_m_dot * theta_m_dot]
    return [*singles, *(singles[i] * singles[j] for i, j in _PAIRS), one]


def eq7_basis(psi_a: Any, theta_m: Any, psi_a_dot: Any, theta_m_dot: Any) -> Any:
    """Eq. 7 regressor: the 37 terms at one state, in the order of :data:`EQ7_TERM_NAMES`.

    Parameters
    ----------
    psi_a : float or ca.SX or ca.MX
        Azimuth angle [rad].
    theta_m : float or ca.SX or ca.MX
        Elevation angle [rad].
    psi_a_dot : float or ca.SX or ca.MX
        Azimuth rate [rad/s].
    theta_m_dot : float or ca.SX or ca.MX
        Elevation rate [rad/s].

    Returns
    -------
    ca.SX or ca.MX or ca.DM, shape (37, 1); or NDArray[np.float64], shape (37,)
        A CasADi column (``ca.vertcat``) if any input is a CasADi type, else a numpy vector.
        Term units are products of rad and rad/s; the bias entry is 1.
    """
    if _is_casadi(psi_a, theta_m, psi_a_dot, theta_m_dot):
        return ca.vertcat(*_terms(psi_a, theta_m, psi_a_dot, theta_m_dot, 1.0))
    return np.array(_terms(float(psi_a), float(theta_m), float(psi_a_dot), float(theta_m_dot),
                           1.0), dtype=np.float64)


def eq7_basis_numpy(q: ArrayLike, qd: ArrayLike) -> NDArray[np.float64]:
    """Eq. 7 regressor for many samples (vectorised; the fitting matrix).

    Parameters
    ----------
    q : ArrayLike, shape (N, 2) or (2,)
        Joint angles ``[psi_a, theta_m]`` per sample [rad].
    qd : ArrayLike, shape (N, 2) or (2,)
        Joint rates ``[psi_a_dot, theta_m_dot]`` per sample [rad/s].

    Returns
    -------
    NDArray[np.float64], shape (N, 37) or (37,)
        Row n holds the 37 terms at sample n (columns in :data:`EQ7_TERM_NAMES` order).

    Raises
    ------
    ValueError
        If the shapes are not (N, 2) / (2,) or differ between ``q`` and ``qd``.
    """
    q_arr = np.asarray(q, dtype=np.float64)
    qd_arr = np.asarray(qd, dtype=np.float64)
    if q_arr.shape != qd_arr.shape or q_arr.shape[-1:] != (2,) or q_arr.ndim > 2:
        raise ValueError(f"eq7_basis_numpy: q and qd must both have shape (N, 2) or (2,), "
                         f"got {q_arr.shape} and {qd_arr.shape}")
    terms = _terms(q_arr[..., 0], q_arr[..., 1], qd_arr[..., 0], qd_arr[..., 1],
                   np.ones(q_arr.shape[:-1]))
    return np.stack(terms, axis=-1)


def joint_disturbance(q: Any, qd: Any, k_az: Any, k_el: Any, scale: Any) -> tuple[Any, Any]:
    """Joint disturbance torques ``T_da``, ``T_dm`` of Eq. 7.

    ``T_da = scale[0] * k_az . phi(q, qd)`` and ``T_dm = scale[1] * k_el . phi(q, qd)``, with
    ``phi`` from :func:`eq7_basis`. They add to the motor torques ``T_a``, ``T_e`` (MODEL.md).

    Parameters
    ----------
    q : ArrayLike or ca.SX or ca.MX, shape (2,)
        ``[psi_a, theta_m]`` [rad].
    qd : ArrayLike or ca.SX or ca.MX, shape (2,)
        ``[psi_a_dot, theta_m_dot]`` [rad/s].
    k_az, k_el : ArrayLike or ca.SX or ca.MX, shape (37,)
        Coefficients ``k1_a..k37_a`` and ``k1_m..k37_m`` [N m per unit of each term].
    scale : ArrayLike or ca.SX or ca.MX, shape (2,)
        Per-axis factors ``[azimuth, elevation]`` [-] (Example 2: ``[2, 3]``).

    Returns
    -------
    T_da, T_dm : float, or CasADi scalars if any input is symbolic
        Azimuth and elevation disturbance torques [N m].
    """
    if _is_casadi(q, qd, k_az, k_el, scale):
        q_c, qd_c, k_a, k_m, s_c = (ca.vec(_to_casadi(v)) for v in (q, qd, k_az, k_el, scale))
        phi = eq7_basis(q_c[0], q_c[1], qd_c[0], qd_c[1])
        return s_c[0] * ca.dot(k_a, phi), s_c[1] * ca.dot(k_m, phi)
    phi = eq7_basis_numpy(q, qd)
    s = np.asarray(scale, dtype=np.float64).reshape(2)
    return (float(s[0] * np.dot(np.asarray(k_az, dtype=np.float64).reshape(N_TERMS), phi)),
            float(s[1] * np.dot(np.asarray(k_el, dtype=np.float64).reshape(N_TERMS), phi)))


@dataclass(frozen=True)
class DisturbanceParams:
    """Eq. 7 coefficients of both joints and their scale factors, in SI.

    Table form (:meth:`from_dict` / :meth:`to_dict`; TOML under e.g. ``[disturbance]``)::

        unlisted_terms_zero = true           # required: terms not listed are 0 (sparse)
        scale = { azimuth = 1.0, elevation = 1.0 }

        [disturbance.azimuth]                # term name -> coefficient [N m per term unit]
        psi_a_dot = 0.02
        psi_a = 0.03
        bias = 0.005

        [disturbance.elevation]
        ...

    With ``unlisted_terms_zero = false`` all 37 terms must be listed for both axes; with
    ``true`` omitted terms are zero. The key is required either way, so a table can never
    drop a term by accident. Term names are those of :data:`EQ7_TERM_NAMES`.

    Raises
    ------
    ValueError
        If a coefficient vector is not shape (37,) and finite, or ``scale`` not shape (2,),
        finite and >= 0 (the message names the field).
    """

    k_azimuth: NDArray[np.float64]
    """Coefficients k1_a..k37_a of T_da, shape (37,) [N m per unit of each term]."""
    k_elevation: NDArray[np.float64]
    """Coefficients k1_m..k37_m of T_dm, shape (37,) [N m per unit of each term]."""
    scale: NDArray[np.float64]
    """Factors ``[azimuth, elevation]`` multiplying T_da, T_dm [-] (Example 2: [2, 3])."""

    def __post_init__(self) -> None:
        for name, shape in (("k_azimuth", (N_TERMS,)), ("k_elevation", (N_TERMS,)),
                            ("scale", (2,))):
            try:
                arr = np.array(getattr(self, name), dtype=np.float64)
            except (TypeError, ValueError):
                raise ValueError(f"DisturbanceParams.{name} must be numeric, got "
                                 f"{getattr(self, name)!r}") from None
            if arr.shape != shape:
                raise ValueError(f"DisturbanceParams.{name} has shape {arr.shape}; "
                                 f"expected {shape}")
            bad = np.flatnonzero(~np.isfinite(arr))
            if bad.size:
                raise ValueError(f"DisturbanceParams.{name}[{bad[0]}] = {float(arr[bad[0]])!r} "
                                 f"is not finite")
            if name == "scale" and np.any(arr < 0):
                raise ValueError(f"DisturbanceParams.scale = {arr.tolist()} must be >= 0")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def coefficients(self, axis: str) -> NDArray[np.float64]:
        """Coefficient vector (37,) of ``axis`` ("azimuth" or "elevation")."""
        if axis not in AXES:
            raise ValueError(f"axis {axis!r} is not one of {AXES}")
        return self.k_azimuth if axis == "azimuth" else self.k_elevation

    def to_vector(self) -> NDArray[np.float64]:
        """``[k_azimuth (37), k_elevation (37), scale (2)]``, shape (76,): a CasADi input."""
        return np.concatenate([self.k_azimuth, self.k_elevation, self.scale])

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = "<dict>") -> DisturbanceParams:
        """Build from the table form described in the class docstring.

        Parameters
        ----------
        d : Mapping[str, Any]
            The table (keys ``unlisted_terms_zero``, ``scale``, ``azimuth``, ``elevation``).
        source : str
            Where the table came from (file and table name), used in error messages.

        Raises
        ------
        ParameterError
            On a missing or unknown key, an unknown term name, a missing term when
            ``unlisted_terms_zero`` is false, or a non-numeric value; the message names the
            source and the field.
        """
        check.require_keys(d, {"unlisted_terms_zero", "scale", *AXES}, source)
        sparse = check.boolean(d["unlisted_terms_zero"], f"{source}.unlisted_terms_zero")
        check.require_keys(d["scale"], AXES, source, section="scale")
        scale = [check.number(d["scale"][a], f"{source}.scale.{a}", 0.0) for a in AXES]
        coeffs = {a: _coefficients(d[a], sparse, source, a) for a in AXES}
        return cls(coeffs["azimuth"], coeffs["elevation"], np.array(scale))

    def to_dict(self, sparse: bool = True) -> dict[str, Any]:
        """Table form; ``from_dict(to_dict())`` reproduces the object exactly.

        Parameters
        ----------
        sparse : bool
            True (default) lists only the nonzero coefficients, with
            ``unlisted_terms_zero = true``; False lists all 37 per axis.
        """
        out: dict[str, Any] = {
            "unlisted_terms_zero": sparse,
            "scale": {a: float(s) for a, s in zip(AXES, self.scale, strict=True)},
        }
        for axis in AXES:
            k = self.coefficients(axis)
            out[axis] = {n: float(v) for n, v in zip(EQ7_TERM_NAMES, k, strict=True)
                         if not sparse or v != 0.0}
        return out


def _coefficients(table: Any, sparse: bool, source: str, axis: str) -> NDArray[np.float64]:
    """One axis's Eq. 7 table (term name -> coefficient) as the vector of 37."""
    try:
        check.require_keys(table, EQ7_TERM_NAMES, source, section=axis, partial=sparse)
    except check.ParameterError as exc:  # name the term list, and how to drop terms on purpose
        raise check.ParameterError(f"{exc} (Eq. 7 terms: adaptive.disturbance.EQ7_TERM_NAMES; "
                                   "unlisted terms are zero only with unlisted_terms_zero = "
                                   "true)") from None
    k = np.zeros(N_TERMS)
    for name, value in table.items():
        k[_TERM_INDEX[name]] = check.number(value, f"{source}.{axis}.{name}")
    return k


