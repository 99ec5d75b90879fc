"""Classical ADRC building blocks for one gimbal axis as pure functions (paper Sec. III-A).

Every signal function is written with CasADi operations only (``ca.if_else``, ``ca.fabs``,
``ca.sign``, ``ca.sqrt``, ``ca.fmax``), so the same code accepts Python floats, ``ca.DM``,
``ca.SX`` and ``ca.MX``. Gains are held by :class:`AdrcGains` (validated Python floats) or, in
a compiled loop, by :class:`SymbolicGains`: the same fields as entries of a CasADi parameter
vector (:data:`GAIN_VECTOR_FIELDS`), so new gains need no recompile. Only the fal exponents
stay numbers, because they select the generated code (square roots for 1/2 and 1/4). With
float inputs a result may come back as a float or as a 1x1 ``ca.DM`` (``ca.if_else`` returns
``DM``); use ``float(...)`` when a Python float is needed.

Blocks (paper equation numbers):

- :func:`fal`: Eq. (5); :func:`fhan`: Han's discrete time-optimal synthesis function [1]_.
- :func:`td_rhs`, :func:`td_step`: tracking differentiator (TG), Eq. (2), continuous / discrete;
  :func:`td_flow`: the continuous TD advanced over an interval (exponential Rosenbrock-Euler).
- :func:`eso_rhs`, :func:`eso_step`: extended state observer, Eq. (4), continuous / discrete.
- :func:`wsef`: weighted state error feedback, Eq. (6).
- :func:`eso_linear_matrices`, :func:`eso_poles`: Eq. (4) linearised in the fal linear zone.

References
----------
.. [1] J. Han, "From PID to active disturbance rejection control," IEEE Transactions on
   Industrial Electronics, vol. 56, no. 3, pp. 900-906, 2009.
.. [2] Z. Gao, "Scaling and bandwidth-parameterization based controller tuning," Proc.
   American Control Conference, pp. 4989-4996, 2003.
"""

from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any, Self, TypeAlias, TypeVar, cast

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from codegen import validation as check

__all__ = [
    "AdrcGains",
    "GAIN_VECTOR_FIELDS",
    "Gains",
    "Signal",
    "SymbolicGains",
    "fal",
    "fhan",
    "td_rhs",
    "td_step",
    "td_flow",
    "td_saturated",
    "eso_rhs",
    "eso_step",
    "wsef",
    "eso_linear_matrices",
    "eso_poles",
]

Signal: TypeAlias = float | ca.DM | ca.SX | ca.MX
"""A scalar signal: a Python float, or a 1x1 CasADi ``DM``, ``SX`` or ``MX``."""
S = TypeVar("S", float, ca.DM, ca.SX, ca.MX)  # the Signal of one call: SX and MX never mix

_POSITIVE = ("r", "h0", "beta01", "beta02", "beta03", "delta", "b0", "k1", "k2")
#: Gains of one axis in the order of its block of a controller parameter vector.
GAIN_VECTOR_FIELDS: tuple[str, ...] = _POSITIVE
_EXPONENTS = ("alpha1", "alpha2")


def _checked(name: str, value: Any, where: str) -> float:
    """``value`` as a float in the range of gain ``name`` (errors name ``where.name``)."""
    if name in _EXPONENTS:
        return check.number(value, f"{where}.{name}", 0.0, 1.0, lo_open=True)
    return check.number(value, f"{where}.{name}", 0.0, lo_open=True)


@dataclass(frozen=True, kw_only=True)
class AdrcGains:
    """ADRC gains for one axis (paper Sec. III-A, Eqs. 2-6), in SI units.

    All fields are keyword-only. ``alpha1`` and ``alpha2`` default to the paper's values
    (0.5 and 0.25, following Han [1]_); :meth:`from_dict` nevertheless requires every key.

    Raises
    ------
    ParameterError
        If a field is not a finite real number in its allowed range.
    """

    r: float
    """TD speed factor [rad/s^2]: the acceleration bound of the transient profile, Eq. (2)."""
    h0: float
    """TD filter factor [s]: the ``h`` of :func:`fhan` (usually >= the step ``h``), Eq. (2)."""
    beta01: float
    """ESO gain on the linear error ``e = z1 - y`` [1/s], Eq. (4)."""
    beta02: float
    """ESO gain on ``fal(e, alpha1, delta)`` [rad^(1-alpha1)/s^2], Eq. (4)."""
    beta03: float
    """ESO gain on ``fal(e, alpha2, delta)`` [rad^(1-alpha2)/s^3], Eq. (4)."""
    alpha1: float = 0.5
    """fal exponent of the ``z2`` channel [-], in (0, 1], Eqs. (4)-(5)."""
    alpha2: float = 0.25
    """fal exponent of the ``z3`` channel [-], in (0, 1], Eqs. (4)-(5)."""
    delta: float
    """Half width of the fal linear zone [rad], > 0, Eq. (5)."""
    b0: float
    """Control gain scale [-] from ``u`` [rad/s^2] to the plant acceleration, Eqs. (4), (6)."""
    k1: float
    """WSEF position-error gain [1/s^2], Eq. (6)."""
    k2: float
    """WSEF velocity-error gain [1/s], Eq. (6)."""

    def __post_init__(self) -> None:
        """Coerce every field to float and check its range."""
        for f in fields(self):
            object.__setattr__(self, f.name, _checked(f.name, getattr(self, f.name), "AdrcGains"))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str) -> Self:
        """Build gains from a mapping (e.g. a TOML table) holding exactly the field names.

        Parameters
        ----------
        d : Mapping[str, Any]
            One value per field of :class:`AdrcGains`, in SI units. Every field, including
            ``alpha1`` and ``alpha2``, must be present: nothing defaults silently.
        source : str
            Where ``d`` came from (file and table name), quoted in error messages.

        Returns
        -------
        AdrcGains
            The validated gains.

        Raises
        ------
        ParameterError
            On a missing or unknown key, or a value that is not a number in its range (naming
            ``source`` and the key).
        """
        names = [f.name for f in fields(cls)]
        check.require_keys(d, names, source)
        return cls(**{n: _checked(n, d[n], source) for n in names})

    def to_dict(self) -> dict[str, float]:
        """Return the gains as a plain ``dict`` (the inverse of :meth:`from_dict`)."""
        return asdict(self)

    def to_vector(self) -> NDArray[np.float64]:
        """The gains in :data:`GAIN_VECTOR_FIELDS` order (a block of a parameter vector)."""
        return np.array([getattr(self, name) for name in GAIN_VECTOR_FIELDS])

    def symbolic(self, vector: ca.SX | ca.MX) -> "SymbolicGains":
        """Gains read from ``vector`` (:data:`GAIN_VECTOR_FIELDS` order), exponents from self."""
        if vector.numel() != len(GAIN_VECTOR_FIELDS):
            raise ValueError(f"gain vector has {vector.numel()} entries, expected "
                             f"{len(GAIN_VECTOR_FIELDS)} ({', '.join(GAIN_VECTOR_FIELDS)})")
        values = {name: vector[k] for k, name in enumerate(GAIN_VECTOR_FIELDS)}
        return SymbolicGains(**values, alpha1=self.alpha1, alpha2=self.alpha2)

    @classmethod
    def from_bandwidth(
        cls,
        omega_o: float,
        omega_c: float,
        r: float,
        h0: float,
        delta: float,
        b0: float,
        *,
        alpha1: float = 0.5,
        alpha2: float = 0.25,
    ) -> Self:
        """Bandwidth parameterisation (Gao [2]_) adapted to the fal-ESO of Eq. (4).

        Gao's linear ESO puts its three poles at ``-omega_o`` with ``l1 = 3 omega_o``,
        ``l2 = 3 omega_o^2``, ``l3 = omega_o^3``, and the PD law puts both closed-loop poles at
        ``-omega_c`` with ``k1 = omega_c^2``, ``k2 = 2 omega_c``. In the fal linear zone
        ``|e| <= delta`` Eq. (5) gives ``fal(e, alpha, delta) = e / delta^(1 - alpha)``, so the
        effective linear gains of Eq. (4) are ``beta01``, ``beta02 / delta^(1 - alpha1)`` and
        ``beta03 / delta^(1 - alpha2)``. This method compensates that scaling:

        - ``beta01 = 3 omega_o``
        - ``beta02 = 3 omega_o^2 delta^(1 - alpha1)``
        - ``beta03 = omega_o^3 delta^(1 - alpha2)``

        so the ESO linearised in its linear zone (:func:`eso_linear_matrices`) has a triple
        pole at ``-omega_o``. Outside the zone the fal gains are lower (``|e|^alpha <
        |e| / delta^(1 - alpha)`` for ``|e| > delta``), so large errors converge more gently.

        Parameters
        ----------
        omega_o : float
            Observer bandwidth [rad/s], > 0.
        omega_c : float
            Controller (WSEF) bandwidth [rad/s], > 0.
        r, h0, delta, b0 : float
            TD speed factor [rad/s^2] and filter factor [s] (Eq. 2), fal linear-zone half width
            [rad] (Eq. 5) and control gain scale [-] (Eqs. 4, 6), as the fields.
        alpha1, alpha2 : float, optional
            fal exponents [-], the paper's 0.5 and 0.25 by default.

        Returns
        -------
        AdrcGains
            The validated gains.

        Raises
        ------
        ParameterError
            If ``omega_o`` or ``omega_c`` is not > 0, or a resulting gain is out of range.

        Examples
        --------
        >>> g = AdrcGains.from_bandwidth(100.0, 20.0, r=400.0, h0=1e-3, delta=0.01, b0=1.0)
        >>> g.beta01, g.k1, g.k2
        (300.0, 400.0, 40.0)
        """
        owner = "AdrcGains.from_bandwidth"
        for name, value in (("omega_o", omega_o), ("omega_c", omega_c), ("delta", delta),
                            ("alpha1", alpha1), ("alpha2", alpha2)):
            _checked(name, value, owner)
        return cls(
            r=r,
            h0=h0,
            beta01=3.0 * omega_o,
            beta02=3.0 * omega_o**2 * delta ** (1.0 - alpha1),
            beta03=omega_o**3 * delta ** (1.0 - alpha2),
            alpha1=alpha1,
            alpha2=alpha2,
            delta=delta,
            b0=b0,
            k1=omega_c**2,
            k2=2.0 * omega_c,
        )


@dataclass(frozen=True)
class SymbolicGains:
    """One axis's gains as signals (entries of a controller parameter vector ``p_ctrl``).

    The fields of :class:`AdrcGains` with the same meaning and units, each a 1x1 CasADi
    expression (typed ``Any``: an ``SX`` or ``MX`` entry, matching the block's signals);
    built by :meth:`AdrcGains.symbolic`. ``alpha1`` and ``alpha2`` remain numbers: they shape
    the generated code.
    """

    r: Any
    """TD speed factor [rad/s^2], Eq. (2)."""
    h0: Any
    """TD filter factor [s], Eq. (2)."""
    beta01: Any
    """ESO linear gain [1/s], Eq. (4)."""
    beta02: Any
    """ESO gain on fal(e, alpha1) [rad^(1-alpha1)/s^2], Eq. (4)."""
    beta03: Any
    """ESO gain on fal(e, alpha2) [rad^(1-alpha2)/s^3], Eq. (4)."""
    delta: Any
    """fal linear-zone half width [rad], Eq. (5)."""
    b0: Any
    """Control gain scale [-], Eqs. (4), (6)."""
    k1: Any
    """WSEF position-error gain [1/s^2], Eq. (6)."""
    k2: Any
    """WSEF velocity-error gain [1/s], Eq. (6)."""
    alpha1: float
    """fal exponent of the z2 channel [-], Eqs. (4)-(5)."""
    alpha2: float
    """fal exponent of the z3 channel [-], Eqs. (4)-(5)."""


Gains: TypeAlias = AdrcGains | SymbolicGains
"""Numeric or symbolic gains of one axis: what the signal blocks accept."""


def _power(x: S, alpha: float) -> S:
    """``x ** alpha`` for ``x > 0``; the paper's exponents 1/2 and 1/4 as square roots.

    ``pow`` costs several times a square root in generated C, and the closed loop evaluates
    fal four times per RK4 stage.
    """
    if alpha == 0.5:
        return cast(S, ca.sqrt(x))
    if alpha == 0.25:
        return cast(S, ca.sqrt(ca.sqrt(x)))
    return cast(S, x**alpha)


def fal(e: S, alpha: float, delta: float | Any) -> S:
    """Han's nonlinear gain function ``fal``, Eq. (5).

    ``fal(e) = e / delta^(1 - alpha)`` for ``|e| <= delta`` and ``|e|^alpha sign(e)`` otherwise.
    It is odd and continuous (both branches equal ``delta^alpha`` at ``|e| = delta``). The outer
    branch is evaluated on ``max(|e|, delta)`` so that neither branch nor its derivative is
    singular at ``e = 0`` (``ca.if_else`` evaluates both branches).

    Parameters
    ----------
    e : Signal
        Error [rad].
    alpha, delta : float
        Exponent [-], in (0, 1], and linear-zone half width [rad], > 0.

    Returns
    -------
    Signal
        ``fal(e, alpha, delta)`` [rad^alpha].

    Examples
    --------
    >>> float(fal(0.25, 0.5, 0.01))
    0.5
    """
    inner = e / delta ** (1.0 - alpha)
    outer = ca.sign(e) * _power(ca.fmax(ca.fabs(e), delta), alpha)
    return cast(S, ca.if_else(ca.fabs(e) <= delta, inner, outer))


def fhan(x1: S, x2: S, r: float | Any, h: float | Any) -> S:
    """Han's discrete time-optimal synthesis function ``fhan`` [1]_.

    With ``d = r h``, ``d0 = h d``, ``y = x1 + h x2``, ``a0 = sqrt(d^2 + 8 r |y|)``::

        a    = x2 + (a0 - d)/2 sign(y)   if |y| > d0   else   x2 + y/h
        fhan = -r sign(a)                if |a| > d    else   -r a/d

    Used as ``v2+ = v2 + h fhan(v1 - v, v2, r, h)`` with ``v1+ = v1 + h v2``, it drives the
    discrete double integrator to ``(v, 0)`` in (close to) the minimum number of steps with
    ``|fhan| <= r``, ending with a two-step deadbeat in its linear zone ``|a| <= d``; it is the
    discrete counterpart of ``-r sign(x1 + x2 |x2| / (2 r))`` in Eq. (2). The deadbeat ending
    can cross the target by a small fraction of ``r h^2`` (at most ``r h^2 / 8`` in the tests'
    sweep); the continuous Eq. (2) has no overshoot.

    Parameters
    ----------
    x1, x2 : Signal
        Position error ``v1 - v`` [rad] and velocity ``v2`` [rad/s].
    r, h : float
        Acceleration bound (speed factor) [rad/s^2] and filter factor [s], both > 0.

    Returns
    -------
    Signal
        Acceleration [rad/s^2], bounded by ``r`` in magnitude.
    """
    d = r * h
    a = _fhan_zone(x1, x2, r, h)[1]
    return cast(S, ca.if_else(ca.fabs(a) > d, -r * ca.sign(a), -r * a / d))


def _fhan_zone(x1: S, x2: S, r: float | Any, h: float | Any) -> tuple[S, S, S]:
    """fhan's ``y``, ``a`` and ``a0`` (see :func:`fhan`). ``a0`` is taken at
    ``max(|y|, d0)``: the same ``a`` (the square root only serves ``|y| > d0``), and
    ``2 r / a0 <= 2 / (3 h)`` everywhere (:func:`td_flow` divides by ``2 r / a0 - 1 / h``)."""
    d = r * h
    d0 = h * d
    y = x1 + h * x2
    a0 = ca.sqrt(d * d + 8.0 * r * ca.fmax(ca.fabs(y), d0))
    a = ca.if_else(ca.fabs(y) > d0, x2 + 0.5 * (a0 - d) * ca.sign(y), x2 + y / h)
    return cast(S, y), cast(S, a), cast(S, a0)


def td_rhs(v1: S, v2: S, v: S, gains: Gains) -> tuple[S, S]:
    """Tracking differentiator right-hand side (continuous mode), Eq. (2) with :func:`fhan`.

    ``v1' = v2``, ``v2' = fhan(v1 - v, v2, r, h0)``; integrate it together with the plant
    (e.g. RK4).

    Parameters
    ----------
    v1, v2 : Signal
        Transient profile (filtered reference) [rad] and its derivative [rad/s].
    v : Signal
        Reference input (``psi_ac`` or ``theta_mc``) [rad].
    gains : Gains
        Uses ``r`` [rad/s^2] and ``h0`` [s].

    Returns
    -------
    v1_dot, v2_dot : Signal
        [rad/s], [rad/s^2].
    """
    return v2, fhan(v1 - v, v2, gains.r, gains.h0)


def td_step(v1: S, v2: S, v: S, gains: Gains, h: float) -> tuple[S, S]:
    """Tracking differentiator, Han's discrete form of Eq. (2) [1]_.

    ``v1+ = v1 + h v2``, ``v2+ = v2 + h fhan(v1 - v, v2, r, h0)``. With ``h0 = h`` a step of
    size ``A`` from rest settles exactly (to rounding) within about ``2 sqrt(A / r) + 2 h``,
    with ``|v2| <= sqrt(A r)`` and an overshoot of at most ``r h^2 / 8`` (see :func:`fhan`);
    ``h0 > h`` gives a smoother, slower profile.

    Parameters
    ----------
    v1, v2 : Signal
        Profile [rad] and its derivative [rad/s] at step ``k``.
    v : Signal
        Reference input [rad].
    gains : Gains
        Uses ``r`` [rad/s^2] and ``h0`` [s].
    h : float
        Sampling period [s].

    Returns
    -------
    v1_next, v2_next : Signal
        [rad], [rad/s].
    """
    return v1 + h * v2, v2 + h * fhan(v1 - v, v2, gains.r, gains.h0)


def _phi1(z: S) -> S:
    """``(exp(z) - 1) / z`` (1 at z = 0), accurate near 0 through ``expm1``."""
    small = ca.fabs(z) < 1e-300
    return cast(S, ca.if_else(small, 1.0, ca.expm1(z) / ca.if_else(small, 1.0, z)))


def td_saturated(v1: S, v2: S, v: S, gains: Gains) -> S:
    """1 where fhan of the TD at ``(v1 - v, v2)`` is in its saturated zone ``|a| > d`` (its
    output is ``-+r``), else 0: where :func:`td_flow` stops being exact."""
    a = _fhan_zone(v1 - v, v2, gains.r, gains.h0)[1]
    return cast(S, ca.fabs(a) > gains.r * gains.h0)


def td_flow(v1: S, v2: S, v_start: S, v_end: S, gains: Gains, h: float | Any) -> tuple[S, S]:
    """The continuous TD (:func:`td_rhs`, Eq. 2) advanced over an interval of length ``h``.

    The reference moves linearly from ``v_start`` to ``v_end`` (rate ``rho``). In the error
    ``x1 = v1 - v``, ``x2 = v2`` the TD is ``x1' = x2 - rho``, ``x2' = fhan(x1, x2)``: affine
    in fhan's linear zone (a double pole at ``-1/h0``) and its saturated zone
    (``x2' = -+r``), and in the square-root zone ``|y| > d0`` a system with the poles
    ``-1/h0`` and ``-g'``, ``g' = 2 r / a0`` (``y = x1 + h0 x2`` then obeys
    ``y' = -rho - G(y)`` on its own). One exponential Rosenbrock-Euler step,
    ``x+ = x + h phi1(h J) f(x)`` with fhan's Jacobian ``J`` in the zone at the start, is
    therefore exact in the linear and saturated zones and of order 2 in the square-root zone,
    and stable for any ``h``: where explicit RK4 needs sub-steps of ``h0`` or less, this
    needs none for the poles, only for fhan's curvature.

    Parameters
    ----------
    v1, v2 : Signal
        Profile [rad] and its derivative [rad/s] at the start of the interval.
    v_start, v_end : Signal
        Reference at the start and the end of the interval [rad].
    gains : Gains
        Uses ``r`` [rad/s^2] and ``h0`` [s].
    h : float
        Length of the interval [s], > 0.

    Returns
    -------
    v1_next, v2_next : Signal
        [rad], [rad/s] at the end of the interval.
    """
    r, h0 = gains.r, gains.h0
    d = r * h0
    d0 = h0 * d
    rho = (v_end - v_start) / h
    x1, x2 = v1 - v_start, v2
    y, a, a0 = _fhan_zone(x1, x2, r, h0)
    linear = ca.fabs(y) <= d0
    saturated = ca.fabs(a) > d
    f1, f2 = x2 - rho, fhan(x1, x2, r, h0)
    # phi1(h J) per zone: J = [[0, 1], [0, 0]] (saturated), the double pole (linear),
    # the poles -1/h0 and -g' (square root, Sylvester's formula)
    z = -h / h0
    pa = _phi1(z)
    dpa = (z * ca.exp(z) - ca.expm1(z)) / (z * z)       # phi1'(z), z = -h/h0 is not small
    lin = (pa + h * dpa / h0, h * dpa, -h * dpa / (h0 * h0), pa - h * dpa / h0)
    g = 2.0 * r / a0
    pb = _phi1(-h * g)
    den = g - 1.0 / h0
    root = ((pa * g - pb / h0) / den, (pa - pb) / den, -g / h0 * (pa - pb) / den,
            (pb * g - pa / h0) / den)
    sat = (1.0, h / 2, 0.0, 1.0)
    p = [ca.if_else(saturated, s, ca.if_else(linear, lz, rz))
         for s, lz, rz in zip(sat, lin, root, strict=True)]
    x1_next = x1 + h * (p[0] * f1 + p[1] * f2)
    x2_next = x2 + h * (p[2] * f1 + p[3] * f2)
    return cast(S, x1_next + v_end), cast(S, x2_next)


def eso_rhs(z1: S, z2: S, z3: S, y: S, u: S, gains: Gains) -> tuple[S, S, S]:
    """Extended state observer right-hand side, Eq. (4) exactly as printed, ``e = z1 - y``::

        z1' = z2 - beta01 e                                  (linear in e, as printed)
        z2' = z3 + b0 u - beta02 fal(e, alpha1, delta)
        z3' = -beta03 fal(e, alpha2, delta)

    Parameters
    ----------
    z1, z2, z3 : Signal
        Estimated position [rad], velocity [rad/s] and total disturbance [rad/s^2].
    y, u : Signal
        Measured plant output (``psi_a`` or ``theta_m``) [rad], control input [rad/s^2].
    gains : Gains
        Uses ``beta01..03``, ``alpha1``, ``alpha2``, ``delta``, ``b0``.

    Returns
    -------
    z1_dot, z2_dot, z3_dot : Signal
        [rad/s], [rad/s^2], [rad/s^3].
    """
    e = z1 - y
    fe = fal(e, gains.alpha1, gains.delta)
    fe1 = fal(e, gains.alpha2, gains.delta)
    return (
        z2 - gains.beta01 * e,
        z3 + gains.b0 * u - gains.beta02 * fe,
        -gains.beta03 * fe1,
    )


def eso_step(z1: S, z2: S, z3: S, y: S, u: S, gains: Gains, h: float) -> tuple[S, S, S]:
    """Discrete ESO: forward Euler of Eq. (4) (Han's discrete ESO [1]_).

    ``z+ = z + h eso_rhs(z, y, u)``. In the linear zone the discrete poles are ``1 + h p``
    for the continuous poles ``p``, so for :meth:`AdrcGains.from_bandwidth` gains the step is
    stable when ``h omega_o < 2`` (well damped for ``h omega_o << 1``).

    Parameters
    ----------
    z1, z2, z3 : Signal
        Estimates at step ``k``: position [rad], velocity [rad/s], total disturbance [rad/s^2].
    y, u : Signal
        Measured output at step ``k`` [rad], control input over the step [rad/s^2].
    gains : Gains
        ESO gains, Eq. (4).
    h : float
        Sampling period [s].

    Returns
    -------
    z1_next, z2_next, z3_next : Signal
        Estimates at step ``k + 1``.
    """
    d1, d2, d3 = eso_rhs(z1, z2, z3, y, u, gains)
    return z1 + h * d1, z2 + h * d2, z3 + h * d3


def wsef(v1: S, v2: S, z1: S, z2: S, z3: S, gains: Gains) -> tuple[S, S]:
    """Weighted state error feedback with disturbance rejection, Eq. (6).

    ``e1 = v1 - z1``, ``e2 = v2 - z2``, ``u0 = k1 e1 + k2 e2``, ``u = (u0 - z3) / b0``.

    Parameters
    ----------
    v1, v2 : Signal
        TD profile [rad] and its derivative [rad/s], Eq. (2).
    z1, z2, z3 : Signal
        ESO estimates [rad], [rad/s], [rad/s^2], Eq. (4).
    gains : Gains
        Uses ``k1`` [1/s^2], ``k2`` [1/s], ``b0`` [-].

    Returns
    -------
    u0, u : Signal
        PD acceleration (the CTM's reference acceleration) and the disturbance-compensated
        control, both [rad/s^2].
    """
    u0 = gains.k1 * (v1 - z1) + gains.k2 * (v2 - z2)
    return u0, (u0 - z3) / gains.b0


def eso_linear_matrices(
    gains: AdrcGains,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """State-space model of Eq. (4) linearised in the fal linear zone ``|e| <= delta``.

    There ``fal(e, alpha, delta) = e / delta^(1 - alpha)`` (Eq. 5) and Eq. (4) is exactly
    linear: ``z' = A z + B [y, u]^T``, output ``z = C z`` (all three estimates, ``D = 0``), with
    ``l1 = beta01``, ``l2 = beta02 / delta^(1 - alpha1)``, ``l3 = beta03 / delta^(1 - alpha2)``::

        A = [[-l1, 1, 0], [-l2, 0, 1], [-l3, 0, 0]]
        B = [[l1, 0], [l2, b0], [l3, 0]]
        C = I3

    The characteristic polynomial is ``s^3 + l1 s^2 + l2 s + l3``.

    Parameters
    ----------
    gains : AdrcGains
        ESO gains.

    Returns
    -------
    A, B, C : NDArray[np.float64]
        3x3 state matrix, 3x2 input matrix for inputs ``(y [rad], u [rad/s^2])`` and the
        3x3 identity output matrix (outputs ``z1, z2, z3``).
    """
    l1 = gains.beta01
    l2 = gains.beta02 / gains.delta ** (1.0 - gains.alpha1)
    l3 = gains.beta03 / gains.delta ** (1.0 - gains.alpha2)
    a = np.array([[-l1, 1.0, 0.0], [-l2, 0.0, 1.0], [-l3, 0.0, 0.0]])
    b = np.array([[l1, 0.0], [l2, gains.b0], [l3, 0.0]])
    return a, b, np.eye(3)


def eso_poles(gains: AdrcGains) -> NDArray[np.complex128]:
    """Poles [rad/s] of the ESO linearised in its linear zone (:func:`eso_linear_matrices`).

    Computed as the roots of ``s^3 + l1 s^2 + l2 s + l3``, sorted by real part. A triple pole
    (bandwidth parameterisation) is recovered only to about ``1e-5`` relative, the
    ``eps^(1/3)`` conditioning limit of a multiple root; its characteristic polynomial is
    exact to rounding.

    Parameters
    ----------
    gains : AdrcGains
        ESO gains.

    Returns
    -------
    NDArray[np.complex128]
        The three poles [rad/s].
    """
    a, _, _ = eso_linear_matrices(gains)
    coeffs = np.array([1.0, -a[0, 0], -a[1, 0], -a[2, 0]])
    poles = np.roots(coeffs).astype(np.complex128)
    return poles[np.argsort(poles.real, kind="stable")]
