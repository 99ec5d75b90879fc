"""The real closed loop linearised: CasADi Jacobians of ``ClosedLoop.step`` at equilibria.

The full nonlinear step (Eq. 1 plant, motors and current loops, Eq. 7, end stops, ADRC with
the CTM, RK4 sub-steps, the computation-delay buffers) is differentiated with respect to the
loop state ``X`` at a fixed point ``X* = step(X*)`` for a constant reference and a constant
(frozen) base motion. The eigenvalues of ``A = dX_next/dX`` are those of the discrete
closed-loop map over one control step; the loop is locally stable when the spectral radius
is below 1.

The encoder quantiser ``floor(q / res + 1/2) res`` has zero derivative almost everywhere, so
through it the loop would look open. The linearisation therefore uses the same loop with
``GimbalPlant(quantize=False)`` (:func:`identity_measurement_loop`): the identical step code
with the identity measurement ``y = q`` and no noise.

:func:`linear_prediction` gives what the per-axis linear analysis of
:mod:`analysis.linear_loop` predicts for these eigenvalues: its closed-loop poles mapped
through the loop's integrator (the RK4 one-step polynomial ``R(h p)^n`` for the continuous
mode, the sampled poles themselves for the discrete one), plus the two modes that analysis
leaves out because they do not take part in the feedback: the tracking differentiator's
double pole (``-1/h0``, or the eigenvalues of the discrete TD step) and the current PI's
cancelled armature mode ``-R/L``. :func:`match_eigenvalues` pairs the two sets.
"""

from __future__ import annotations

import dataclasses
import weakref
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import control as ct
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment

from adaptive.adrc_blocks import AdrcGains
from adaptive.loop import ClosedLoop

from .linear_loop import adrc_closed_loop, axis_plant

__all__ = [
    "LoopLinearisation",
    "axis_mechanics",
    "identity_measurement_loop",
    "loop_state_names",
    "linearise_closed_loop",
    "linear_prediction",
    "match_eigenvalues",
    "plant_gain_ratio",
    "rk4_factor",
]


def identity_measurement_loop(loop: ClosedLoop) -> ClosedLoop:
    """The same loop (plant, controller, timing) with the encoder quantiser bypassed."""
    plant = dataclasses.replace(loop.plant, quantize=False)
    return ClosedLoop(plant, loop.controller, loop.config)


def loop_state_names(loop: ClosedLoop) -> tuple[str, ...]:
    """Names of the entries of the loop state ``X``: plant, controller, delay buffer."""
    buffer = tuple(f"tau_delay{k}_{ax}" for k in range(loop.delay) for ax in "ae")
    return (*loop.plant.state_names, *loop.controller.state_names, *buffer)


def rk4_factor(p: ArrayLike, h: float, n: int) -> NDArray[np.complex128]:
    """One control step of classical RK4 on ``x' = p x``: ``R(h p)^n``, ``n`` sub-steps of ``h``.

    ``R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24``; for a linear system RK4 maps each eigenvalue
    ``p`` of the continuous dynamics to this eigenvalue of the step.
    """
    z = h * np.asarray(p, dtype=complex)
    return np.asarray((1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24) ** n, dtype=np.complex128)


@dataclass(frozen=True)
class LoopLinearisation:
    """The closed-loop step linearised at one operating point."""

    label: str
    """What the operating point is (plant, angles, base motion)."""
    mode: str
    """Timing mode of the loop, ``"continuous"`` or ``"discrete"``."""
    q_ref: NDArray[np.float64]
    """Reference angles held constant [rad]."""
    base: NDArray[np.float64]
    """Frozen base motion (MODEL.md order)."""
    x: NDArray[np.float64]
    """The fixed point ``X* = step(X*)``."""
    residual: float
    """``max |step(X*) - X*|`` reached by the Newton iteration."""
    a: NDArray[np.float64]
    """``dX_next / dX`` at ``X*``, shape ``(n_x, n_x)``."""
    eigenvalues: NDArray[np.complex128]
    """Eigenvalues of :attr:`a`, largest magnitude first."""
    state_names: tuple[str, ...]
    """Names of the entries of ``X``."""

    @property
    def spectral_radius(self) -> float:
        """Largest eigenvalue magnitude [-]; below 1: locally stable."""
        return float(np.abs(self.eigenvalues).max())

    @property
    def stable(self) -> bool:
        """Locally asymptotically stable (spectral radius < 1)."""
        return self.spectral_radius < 1.0


class _StepJacobian:
    """``step`` and ``dstep/dX`` of one loop as a CasADi function (built once per loop)."""

    def __init__(self, loop: ClosedLoop) -> None:
        step = loop.step
        args = [ca.SX.sym(step.name_in(k), step.sparsity_in(k)) for k in range(step.n_in())]
        x_next = step(*args)[0]
        self.fn = ca.Function("step_jac", args, [x_next, ca.jacobian(x_next, args[0])])
        self.names = [step.name_in(k) for k in range(step.n_in())]

    def __call__(self, x: NDArray[np.float64], inputs: dict[str, NDArray[np.float64]]
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        out = self.fn(x, *(inputs[n] for n in self.names[1:]))
        return np.asarray(out[0]).ravel(), np.asarray(out[1])


#: One Jacobian function per loop object, built on first use.
_JACOBIANS: weakref.WeakKeyDictionary[ClosedLoop, _StepJacobian] = weakref.WeakKeyDictionary()


def linearise_closed_loop(loop: ClosedLoop, q_ref: ArrayLike, base: ArrayLike,
                          p_true: ArrayLike, p_nom: ArrayLike, k_dist: ArrayLike,
                          p_ctrl: ArrayLike, label: str = "", tol: float = 1e-12,
                          max_iter: int = 40) -> LoopLinearisation:
    """Fixed point of the closed-loop step and its Jacobian, for a held reference and base.

    Parameters
    ----------
    loop : ClosedLoop
        A loop whose plant has ``quantize = False`` (:func:`identity_measurement_loop`).
    q_ref : array_like, shape (2,)
        Reference angles [rad], held.
    base : array_like, shape (12,)
        Base motion, frozen (MODEL.md order).
    p_true, p_nom, k_dist, p_ctrl : array_like
        The step's parameter inputs (plant, CTM model, Eq. 7, controller).
    label : str
        Name of the operating point, kept in the result.
    tol, max_iter : optional
        Newton tolerance on ``max |step(X) - X|`` and iteration limit.

    Returns
    -------
    LoopLinearisation
        Also when the fixed point is not reached: then :attr:`residual` says how far off it
        is (the eigenvalues belong to the last iterate).

    Raises
    ------
    ValueError
        If the loop still quantises its encoders.
    """
    if loop.plant.quantize:
        raise ValueError("linearise_closed_loop: the encoder quantiser has zero derivative; "
                         "linearise identity_measurement_loop(loop) (GimbalPlant(quantize="
                         "False)) instead")
    q_ref = np.asarray(q_ref, dtype=float)
    base = np.asarray(base, dtype=float)
    inputs = {"ref0": q_ref, "ref1": q_ref, "base0": base, "base1": base,
              "noise": np.zeros(2), "p_true": np.asarray(p_true, dtype=float),
              "p_nom": np.asarray(p_nom, dtype=float), "k_dist": np.asarray(k_dist, dtype=float),
              "p_ctrl": np.asarray(p_ctrl, dtype=float)}
    jac = _JACOBIANS.get(loop)
    if jac is None:
        jac = _JACOBIANS[loop] = _StepJacobian(loop)
    x = loop.initial_state(q_ref, q0=q_ref)
    residual = np.inf
    for _ in range(max_iter):
        x_next, a = jac(x, inputs)
        f = x_next - x
        residual = float(np.abs(f).max())
        if residual < tol:
            break
        x = x - np.linalg.solve(a - np.eye(x.size), f)
    x_next, a = jac(x, inputs)
    residual = float(np.abs(x_next - x).max())
    ev = np.linalg.eigvals(a).astype(np.complex128)
    ev = ev[np.argsort(-np.abs(ev), kind="stable")]
    return LoopLinearisation(label, loop.config.mode, q_ref, base, x, residual, a, ev,
                             loop_state_names(loop))


def linear_prediction(loop: ClosedLoop, gains: Sequence[AdrcGains],
                      b: ArrayLike = (1.0, 1.0), damping: ArrayLike = (0.0, 0.0),
                      stiffness: ArrayLike = (0.0, 0.0)) -> NDArray[np.complex128]:
    """The step eigenvalues that the per-axis linear analysis predicts for ``loop``.

    Per axis: the closed-loop poles of the linearised ADRC
    (:func:`analysis.linear_loop.adrc_closed_loop`) on
    :func:`analysis.linear_loop.axis_plant` (plant gain ``b``, and optionally the axis's own
    linearised ``damping`` and ``stiffness``, :func:`axis_mechanics`), the TD's two modes and
    the current PI's cancelled armature mode ``-R/L``; continuous poles are mapped through the
    loop's RK4 (:func:`rk4_factor`; with the ``etdrk4`` scheme the current-loop modes map
    exactly, ``exp(p dt)``, and the TD through its own RK4 sub-steps). Left out, by
    construction: the axes' coupling (inertial and through Eq. 7), the back-emf, and
    (discrete mode) the difference between the exact zero-order hold and the plant's RK4.

    Parameters
    ----------
    loop : ClosedLoop
        The loop (timing, sub-steps, delay, motors).
    gains : sequence of AdrcGains
        The azimuth and elevation gains of its ADRC.
    b, damping, stiffness : array_like, shape (2,)
        Per axis: plant acceleration per commanded acceleration [-], and the own-axis
        mechanics ``qdd = b u - damping qd - stiffness q`` [1/s], [1/s^2].

    Returns
    -------
    ndarray of complex
        ``n_x`` eigenvalues of the predicted one-step map.
    """
    cfg = loop.config
    h = cfg.dt / loop.n_sub
    b, damping, stiffness = (np.asarray(v, dtype=float) for v in (b, damping, stiffness))
    etd = cfg.scheme == "etdrk4"
    out = []
    for j, (g, motor) in enumerate(zip(gains, loop.plant.hardware.motors, strict=True)):
        plant = axis_plant(motor, float(b[j]), float(damping[j]), float(stiffness[j]))
        # etdrk4 integrates the current loop's linear part exactly (the armature mode and the
        # current-loop pole map to exp(p dt)), the rest by RK4 over each of the n_sub steps
        armature = (np.exp([-motor.resistance / motor.inductance * cfg.dt]) if etd else
                    rk4_factor([-motor.resistance / motor.inductance], h, loop.n_sub))
        if cfg.mode == "continuous":
            p = np.asarray(ct.poles(adrc_closed_loop(g, plant)), dtype=complex)
            poles = rk4_factor(p, h, loop.n_sub)
            if etd:
                stiff = np.abs(p) > 0.5 * motor.current_bandwidth
                poles = np.where(stiff, np.exp(p * cfg.dt), poles)
                # the TD sees only the reference: integrated on its own in n_ref_sub steps
                td = rk4_factor([-1.0 / g.h0] * 2, cfg.dt / loop.n_ref_sub, loop.n_ref_sub)
            else:
                td = rk4_factor([-1.0 / g.h0] * 2, h, loop.n_sub)
        else:
            poles = np.asarray(ct.poles(adrc_closed_loop(g, plant, cfg.dt, loop.delay)))
            dt = cfg.dt     # Han's discrete TD in its linear zone (fhan = -x1/h0^2 - 2 x2/h0)
            td = np.linalg.eigvals(np.array([[1.0, dt], [-dt / g.h0**2, 1.0 - 2 * dt / g.h0]]))
        out += [poles, td, armature]
    return np.concatenate(out).astype(np.complex128)


def axis_mechanics(loop: ClosedLoop, lin: LoopLinearisation, p_true: ArrayLike,
                   k_dist: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Each axis's own linearised mechanics at an operating point: damping and stiffness.

    ``damping_j = -d qdd_j / d qd_j``, ``stiffness_j = -d qdd_j / d q_j`` of the plant's
    right-hand side (Eq. 1 with the motor torque held, Eq. 7, end stops, base motion) at the
    fixed point of ``lin``: what the ESO has to estimate beyond ``b/s^2``. The Eq. 7 viscous
    friction and cable springs dominate (azimuth ``0.1 / 0.006 = 16.7 1/s`` and
    ``0.15 / 0.006 = 25 1/s^2`` at rest).

    Returns
    -------
    damping, stiffness : ndarray, shape (2,)
        [1/s], [1/s^2].
    """
    plant = loop.plant
    x = ca.SX.sym("x", plant.n_states)
    _, signals = plant.rhs(x, ca.SX.zeros(2), ca.SX(ca.DM(lin.base)),
                           ca.SX(ca.DM(np.asarray(p_true))), ca.SX(ca.DM(np.asarray(k_dist))))
    jac = ca.Function("dqdd", [x], [ca.jacobian(signals["qdd"], x[0:4])])
    d = np.asarray(jac(lin.x[:plant.n_states]))
    return -np.array([d[0, 2], d[1, 3]]), -np.array([d[0, 0], d[1, 1]])


def plant_gain_ratio(loop: ClosedLoop, p_true: ArrayLike, p_nom: ArrayLike, q: ArrayLike,
                     base: ArrayLike) -> NDArray[np.float64]:
    """``M_true(q)^-1 M_nom(q)``: plant acceleration per CTM-commanded acceleration (2x2).

    The CTM applies ``tau = M_nom u - h_nom``; the plant answers ``qdd = M_true^-1 (tau + h)``,
    so its diagonal is the ``b/b0`` each ADRC channel meets (1 with an exact model) and its
    off-diagonal the inertial coupling the per-axis analysis leaves out.
    """
    model = loop.plant.model
    qd = np.zeros(2)
    m_true, _ = model.mass_bias(q, qd, base, np.asarray(p_true, dtype=float))
    m_nom, _ = model.mass_bias(q, qd, base, np.asarray(p_nom, dtype=float))
    return np.asarray(np.linalg.solve(m_true, m_nom), dtype=np.float64)


def match_eigenvalues(actual: ArrayLike, predicted: ArrayLike
                      ) -> tuple[NDArray[np.complex128], NDArray[np.complex128],
                                 NDArray[np.float64]]:
    """Pair two eigenvalue sets of equal size so that the total distance is least.

    Returns
    -------
    actual, predicted : ndarray of complex
        Both sets reordered so that entry ``k`` of one pairs with entry ``k`` of the other,
        sorted by decreasing magnitude of ``actual``.
    distance : ndarray
        ``|actual - predicted|`` per pair.
    """
    a = np.asarray(actual, dtype=complex)
    p = np.asarray(predicted, dtype=complex)
    if a.shape != p.shape:
        raise ValueError(f"match_eigenvalues: {a.size} actual against {p.size} predicted")
    rows, cols = linear_sum_assignment(np.abs(a[:, None] - p[None, :]))
    a, p = a[rows], p[cols]
    order = np.argsort(-np.abs(a), kind="stable")
    return a[order], p[order], np.abs(a[order] - p[order])
