"""Per-axis DC (brushless, torque-mode) motor with a PI current loop, as pure CasADi functions.

The paper's plant block is "composed of *Gimbal Dynamics* and the DC motor model" (Sec. III.A,
Fig. 5). This module is that motor model for one axis: an RL armature with back-emf driven by a
PI current controller whose output voltage is limited by the supply, behind a torque-to-current
command with a current limit::

    tau_cmd --current_command--> i_cmd (|i_cmd| <= i_max)
    V_u = kp (i_cmd - i) + ki xi,   V = clip(V_u, -v_max, v_max)
    L di/dt = V - R i - k_e omega,  dxi/dt = i_cmd - i  (frozen while V saturates with the error)
    tau = k_t i                     (motor_torque)

PI gains by pole-zero cancellation, ``kp = L w_c``, ``ki = R w_c``: the PI zero ``-ki/kp = -R/L``
cancels the armature pole, so the unsaturated loop is ``i/i_cmd = w_c / (s + w_c)`` from rest.
The functions take and return CasADi ``SX``/``MX`` scalars or plain floats (no Python ``if`` on a
signal), so they compose into the closed-loop ``ca.Function`` that RK4 integrates together with
the mechanics; :func:`stable_substeps` gives the RK4 sub-step count that the electrical poles need.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from codegen import validation as check

__all__ = [
    "MotorParams",
    "RK4_STABILITY_LIMIT",
    "current_command",
    "current_loop_matrices",
    "motor_rhs",
    "motor_torque",
    "motor_voltage",
    "motors_from_table",
    "stable_substeps",
    "unit_problems",
    "KT_KE_RATIO",
    "TIME_CONSTANT_S",
    "voltage_saturated",
]

#: Where the classical RK4 stability region crosses the negative real axis: |R(z)| = 1 at
#: z = -2.785293563... for R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24.
RK4_STABILITY_LIMIT = 2.785293563405282

Signal = TypeVar("Signal", float, ca.SX, ca.MX, ca.DM)

#: Allowed (exclusive lower, inclusive upper) range and unit of each field, in SI.
_RANGES: dict[str, tuple[float, float, str]] = {
    "resistance": (0.0, 1.0e3, "ohm"),
    "inductance": (0.0, 1.0, "H"),
    "k_t": (0.0, 100.0, "N m/A"),
    "k_e": (0.0, 100.0, "V s/rad"),
    "v_max": (0.0, 1.0e3, "V"),
    "i_max": (0.0, 1.0e3, "A"),
    "current_bandwidth": (0.0, 1.0e6, "rad/s"),
}


#: Plausible ``k_t / k_e`` [-]: equal in SI for one winding convention (per-phase against
#: line-to-line values differ by up to 3/2). ``k_e`` in V/krpm gives 1/105, ``k_t`` in
#: mN m/A 1000 times.
KT_KE_RATIO = (0.5, 2.0)
#: Plausible armature time constant ``L / R`` [s] of a gimbal motor; ``L`` written in mH
#: where H is expected makes it 1000 times too long.
TIME_CONSTANT_S = (1e-5, 0.1)


def unit_problems(motor: MotorParams) -> list[tuple[str, str]]:
    """Unit mistakes seen by consistency: ``(field, what is wrong and the likely mistake)``.

    Each field passes its own range; together they must make a motor: ``k_t`` [N m/A] and
    ``k_e`` [V s/rad] agree within :data:`KT_KE_RATIO` (both are the flux linkage in SI), and
    ``L / R`` lies within :data:`TIME_CONSTANT_S`.
    """
    out = []
    ratio = motor.k_t / motor.k_e
    lo, hi = KT_KE_RATIO
    if not lo <= ratio <= hi:
        likely = "k_e in V/krpm or V/rpm, or k_t in mN m/A?"
        out.append(("k_e", f"k_t = {motor.k_t:g} N m/A and k_e = {motor.k_e:g} V s/rad differ "
                           f"by a factor {ratio:.3g} (allowed [{lo:g}, {hi:g}]: both are the "
                           f"flux linkage in SI): {likely}"))
    tau = motor.electrical_time_constant
    lo, hi = TIME_CONSTANT_S
    if not lo <= tau <= hi:
        likely = "inductance in mH written as H?" if tau > hi else "inductance in uH as mH?"
        out.append(("inductance", f"L / R = {motor.inductance:g} H / {motor.resistance:g} ohm "
                                  f"= {tau:.3g} s outside [{lo:g}, {hi:g}] s: {likely}"))
    return out


def _checked(values: Mapping[str, Any], where: str) -> dict[str, float]:
    """Every field of ``values`` as a float in its range (errors name ``where.field``)."""
    return {name: check.number(values[name], f"{where}.{name}", lo, hi, lo_open=True,
                               unit=unit)
            for name, (lo, hi, unit) in _RANGES.items()}


@dataclass(frozen=True)
class MotorParams:
    """Electrical parameters and limits of one joint motor with its PI current loop, in SI.

    Raises
    ------
    ParameterError
        If a field is not a finite number in its allowed range (the message names the field,
        the value and the range).
    """

    resistance: float
    """Armature (phase-to-phase equivalent) resistance R [ohm], in (0, 1e3]."""
    inductance: float
    """Armature inductance L [H], in (0, 1]."""
    k_t: float
    """Torque constant [N m/A]: motor torque ``tau = k_t i``; in (0, 100]."""
    k_e: float
    """Back-emf constant [V s/rad]: emf ``k_e omega`` at joint rate omega; in (0, 100]."""
    v_max: float
    """Voltage limit of the drive (supply) [V]: ``|V| <= v_max``; in (0, 1e3]."""
    i_max: float
    """Current limit [A]: ``|i_cmd| <= i_max``; in (0, 1e3]."""
    current_bandwidth: float
    """Current-loop bandwidth w_c [rad/s]: unsaturated ``i/i_cmd = w_c/(s + w_c)``; (0, 1e6]."""

    def __post_init__(self) -> None:
        values = {name: getattr(self, name) for name in _RANGES}
        for name, value in _checked(values, "MotorParams").items():
            object.__setattr__(self, name, value)

    @property
    def kp(self) -> float:
        """Proportional gain of the current PI ``kp = L w_c`` [V/A]."""
        return self.inductance * self.current_bandwidth

    @property
    def ki(self) -> float:
        """Integral gain of the current PI ``ki = R w_c`` [V/(A s)]."""
        return self.resistance * self.current_bandwidth

    @property
    def torque_limit(self) -> float:
        """Largest torque the current limit allows, ``k_t i_max`` [N m]."""
        return self.k_t * self.i_max

    @property
    def electrical_time_constant(self) -> float:
        """Open-loop armature time constant ``L/R`` [s]."""
        return self.inductance / self.resistance

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = "<dict>") -> MotorParams:
        """Build from a table (SI values keyed by field name); every field is required.

        Parameters
        ----------
        d : Mapping[str, Any]
            One axis's table, e.g. the ``[motor.azimuth]`` section of a hardware table.
        source : str
            Where the table came from (file and table name), used in error messages.

        Raises
        ------
        ParameterError
            On a missing or unknown key or an invalid value; the message names source and field.
        """
        check.require_keys(d, [f.name for f in dataclasses.fields(cls)], source)
        return cls(**_checked(d, source))

    def to_dict(self) -> dict[str, float]:
        """Table form (field name -> SI value); ``from_dict(to_dict())`` round-trips exactly."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


def motors_from_table(table: Mapping[str, Any], source: str = "<dict>") -> dict[str, MotorParams]:
    """Both axes' motors from a ``{"azimuth": {...}, "elevation": {...}}`` table.

    Raises
    ------
    ParameterError
        On a missing or unknown axis or any invalid motor table (message names source and field).
    """
    axes = ("azimuth", "elevation")
    check.require_keys(table, axes, source)
    return {a: MotorParams.from_dict(table[a], f"{source}.{a}") for a in axes}


def _clip(x: Signal, limit: float) -> Signal:
    """``x`` limited to ``[-limit, limit]`` with CasADi operations (float in, float out)."""
    return ca.fmax(ca.fmin(x, limit), -limit)


def _select(cond: Any, if_true: Any, if_false: Any) -> Any:
    """``ca.if_else`` that gives a float back when every input is a number."""
    out = ca.if_else(cond, if_true, if_false)
    if isinstance(out, ca.DM) and not any(isinstance(v, ca.SX | ca.MX | ca.DM)
                                          for v in (if_true, if_false)):
        return float(out)
    return out


def current_command(tau_cmd: Signal, motor: MotorParams) -> tuple[Signal, Signal]:
    """Torque command to current command, clipped to the current limit.

    Parameters
    ----------
    tau_cmd : float or ca.SX or ca.MX
        Commanded joint torque [N m] (e.g. the CTM output ``T_ac`` or ``T_ec``, Fig. 5).
    motor : MotorParams
        The axis's motor.

    Returns
    -------
    i_cmd : same type as ``tau_cmd``
        Current command ``clip(tau_cmd / k_t, -i_max, i_max)`` [A].
    tau_sat : same type as ``tau_cmd``
        Torque actually commanded after saturation, ``k_t i_cmd`` [N m].
    """
    i_cmd = _clip(tau_cmd / motor.k_t, motor.i_max)
    return i_cmd, motor.k_t * i_cmd


def motor_voltage(i: Signal, xi: Signal, i_cmd: Signal, motor: MotorParams
                  ) -> tuple[Signal, Signal]:
    """PI current-controller voltage, before and after the supply limit.

    Parameters
    ----------
    i : float or ca.SX or ca.MX
        Armature current [A].
    xi : float or ca.SX or ca.MX
        PI integrator state, the integral of the current error [A s].
    i_cmd : float or ca.SX or ca.MX
        Current command [A].
    motor : MotorParams
        The axis's motor.

    Returns
    -------
    v : same type as the inputs
        Applied voltage ``clip(v_unsat, -v_max, v_max)`` [V].
    v_unsat : same type as the inputs
        Unlimited PI output ``kp (i_cmd - i) + ki xi`` [V].
    """
    v_unsat = motor.kp * (i_cmd - i) + motor.ki * xi
    return _clip(v_unsat, motor.v_max), v_unsat


def motor_rhs(i: Signal, xi: Signal, i_cmd: Signal, omega: Signal, motor: MotorParams,
              anti_windup: bool = True) -> tuple[Signal, Signal]:
    """Time derivatives of the armature current and the PI integrator.

    ``L di/dt = V - R i - k_e omega`` with ``V`` from :func:`motor_voltage`, and
    ``dxi/dt = i_cmd - i``, except that (conditional integration) the integrator stops while
    the voltage is saturated in the direction of the error (``V_u > v_max`` and error > 0, or
    ``V_u < -v_max`` and error < 0). Integration therefore only raises ``ki xi`` while
    ``ki xi < v_max - kp e <= v_max``, so ``|ki xi| <= max(v_max, |ki xi(0)|)`` (up to one step's
    worth of integration in a discrete scheme) however long the saturation lasts.

    Parameters
    ----------
    i : float or ca.SX or ca.MX
        Armature current [A].
    xi : float or ca.SX or ca.MX
        PI integrator state [A s].
    i_cmd : float or ca.SX or ca.MX
        Current command [A], normally from :func:`current_command`.
    omega : float or ca.SX or ca.MX
        Joint rate (``psi_a_dot`` or ``theta_m_dot``) [rad/s]; direct drive, no gearbox.
    motor : MotorParams
        The axis's motor.
    anti_windup : bool
        Conditional integration on (default). ``False`` integrates the error always (the
        plain PI, kept for comparison in tests).

    Returns
    -------
    di_dt : same type as the inputs
        Current derivative [A/s].
    dxi_dt : same type as the inputs
        Integrator derivative [A].
    """
    error = i_cmd - i
    v, v_unsat = motor_voltage(i, xi, i_cmd, motor)
    di_dt = (v - motor.resistance * i - motor.k_e * omega) / motor.inductance
    if not anti_windup:
        return di_dt, error
    winding_up = ca.logic_or(ca.logic_and(v_unsat > motor.v_max, error > 0),
                             ca.logic_and(v_unsat < -motor.v_max, error < 0))
    dxi_dt = _select(winding_up, 0.0 * error, error)
    return di_dt, dxi_dt


def voltage_saturated(i: Signal, xi: Signal, i_cmd: Signal, motor: MotorParams) -> Signal:
    """1 where the PI output is beyond the supply limit (``|V_u| > v_max``), else 0."""
    _, v_unsat = motor_voltage(i, xi, i_cmd, motor)
    return _select(ca.fabs(v_unsat) > motor.v_max, 1.0, 0.0)


def current_loop_matrices(motor: MotorParams
                          ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Linear part ``A`` of ``d[i, xi]/dt`` (see :func:`motor_rhs`), unsaturated and saturated.

    Unsaturated, ``L di/dt = kp (i_cmd - i) + ki xi - R i - k_e omega`` gives
    ``A = [[-(kp + R)/L, ki/L], [-1, 0]]`` with eigenvalues ``-w_c`` and ``-R/L``; with the
    voltage at its limit the PI drops out, ``A = [[-R/L, 0], [-1, 0]]``. The rest (command,
    back-emf, limit, anti-windup) is slow next to these and is left to the caller.

    Returns
    -------
    unsaturated, saturated : ndarray, shape (2, 2)
        Matrices acting on ``[i, xi]`` [1/s].
    """
    R, L = motor.resistance, motor.inductance
    unsat = np.array([[-(motor.kp + R) / L, motor.ki / L], [-1.0, 0.0]])
    sat = np.array([[-R / L, 0.0], [-1.0, 0.0]])
    return unsat, sat


def motor_torque(i: Signal, motor: MotorParams) -> Signal:
    """Motor torque on the joint, ``k_t i`` [N m] (``T_a`` or ``T_e`` in MODEL.md).

    Parameters
    ----------
    i : float or ca.SX or ca.MX
        Armature current [A].
    motor : MotorParams
        The axis's motor.
    """
    return motor.k_t * i


def stable_substeps(motor_list: Sequence[MotorParams], dt: float, target: float = 1.0) -> int:
    """Number of RK4 sub-steps per control step that resolves the electrical poles.

    Each motor adds two states whose linearisation has the real eigenvalues ``-w_c`` (closed
    current loop; the PI zero cancels ``-R/L`` only in the transfer function, the mode stays)
    and ``-R/L`` (the open armature, which is what is left while the voltage saturates). The
    electromechanical coupling ``k_t k_e / (J R)`` (a few rad/s here) and the gimbal mechanics
    are far slower, so ``lam = max(w_c, R/L)`` over all motors is the stiffest eigenvalue of
    the closed loop. Classical RK4 is stable on the real axis only for
    ``lam h <= 2.785`` (:data:`RK4_STABILITY_LIMIT`), and accurate for the decaying
    mode only well inside that (at ``lam h = 1`` the one-step factor is 0.375 against
    ``exp(-1)`` = 0.368). The returned ``n`` is the smallest with ``lam (dt/n) <= target``.

    Parameters
    ----------
    motor_list : Sequence[MotorParams]
        All motors integrated together (both axes).
    dt : float
        Control (sample) period [s]; the paper uses 1e-3 s (ODE4).
    target : float
        Largest allowed ``lam h_sub`` [-], in (0, 2.785]; default 1.0.

    Returns
    -------
    int
        Sub-steps per control step, >= 1.

    Raises
    ------
    ValueError
        If ``motor_list`` is empty, ``dt`` is not positive and finite, or ``target`` is out of
        range.

    Examples
    --------
    >>> m = MotorParams(resistance=2.5, inductance=1e-3, k_t=0.2, k_e=0.2, v_max=24.0,
    ...                 i_max=2.5, current_bandwidth=2 * math.pi * 500)
    >>> stable_substeps([m], 1e-3)
    4
    """
    motors = list(motor_list)
    if not motors:
        raise ValueError("stable_substeps: motor_list is empty; expected at least one motor")
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"stable_substeps: dt = {dt!r} must be positive and finite [s]")
    if not (0.0 < target <= RK4_STABILITY_LIMIT):
        raise ValueError(f"stable_substeps: target = {target!r} must be in "
                         f"(0, {RK4_STABILITY_LIMIT}]")
    lam = max(max(m.current_bandwidth, m.resistance / m.inductance) for m in motors)
    n = max(1, math.ceil(lam * dt / target))
    while n > 1 and lam * dt / (n - 1) <= target:  # guard against round-up of an exact ratio
        n -= 1
    while lam * dt / n > target:
        n += 1
    return n
