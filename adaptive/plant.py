"""The true plant: Eq. 1 gimbal dynamics + DC motors + Eq. 7 joint disturbance + end stops.

State ``x = [psi_a, theta_m, psi_a_dot, theta_m_dot, i_a, i_e, xi_a, xi_e]`` (angles [rad],
rates [rad/s], armature currents [A], PI integrator states [A s]). The plant is written as a
right-hand side in CasADi symbols, ``x_dot = f(x, tau_cmd, base, p, k_dist)``, so the closed
loop can integrate it together with the controller, linearise it and compile it. The rigid-body
parameters ``p`` and the Eq. 7 coefficients ``k_dist`` are inputs: one compiled loop serves the
paper's plant and Example 2's distorted one.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from codegen import GimbalModel, GimbalParams

from .disturbance import joint_disturbance
from .hardware import PlantHardware
from .integrators import StiffBlock
from .motor import (
    current_command,
    current_loop_matrices,
    motor_rhs,
    motor_torque,
    motor_voltage,
    stable_substeps,
    voltage_saturated,
)

__all__ = ["GimbalPlant", "PLANT_STATE_NAMES", "PLANT_SIGNALS"]

PLANT_STATE_NAMES = ("psi_a", "theta_m", "psi_a_dot", "theta_m_dot", "i_a", "i_e", "xi_a",
                     "xi_e")
#: Signals :meth:`GimbalPlant.rhs` reports besides the derivative (each shape (2,)).
PLANT_SIGNALS = ("qdd", "tau_motor", "tau_dist", "tau_stop", "current", "voltage", "contact")


@dataclass(frozen=True)
class GimbalPlant:
    """The simulated gimbal (the "non-ideal plant" of Fig. 5).

    Parameters
    ----------
    model : GimbalModel
        The generated Eq. 1 functions.
    params : GimbalParams
        True rigid-body parameters (the plant, not the controller's nominal model).
    hardware : PlantHardware
        Motors, Eq. 7 coefficients, encoders and end stops.
    quantize : bool
        Quantise the encoder angles (default). ``False`` gives the identity measurement
        ``y = q + noise``: the quantiser's derivative is zero almost everywhere, so a loop
        linearised through it would look open (``analysis.closed_loop_linear`` uses this).
    """

    model: GimbalModel
    params: GimbalParams
    hardware: PlantHardware
    quantize: bool = True

    n_states = len(PLANT_STATE_NAMES)
    state_names = PLANT_STATE_NAMES

    @property
    def torque_limits(self) -> NDArray[np.float64]:
        """Largest motor torque per axis, ``k_t i_max`` [N m]."""
        return np.array([m.torque_limit for m in self.hardware.motors])

    def substeps(self, dt: float) -> int:
        """RK4 sub-steps per control step that integrate the current loops stably."""
        return stable_substeps(list(self.hardware.motors), dt)

    def p(self) -> NDArray[np.float64]:
        """Rigid-body parameter vector of the true plant."""
        return self.params.to_vector()

    def k_dist(self) -> NDArray[np.float64]:
        """Eq. 7 coefficient vector ``[k_az (37), k_el (37), scale (2)]``."""
        return self.hardware.disturbance.to_vector()

    def initial_state(self, q0: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """State at rest at angles ``q0`` [rad] (default zero), motors unpowered."""
        x = np.zeros(self.n_states)
        if q0 is not None:
            x[:2] = q0
        return x

    def end_stop_torque(self, q: ca.SX, qd: ca.SX) -> tuple[ca.SX, ca.SX]:
        """Stop torque per axis and a 0/1 contact flag, FOR limits of the parameter table.

        Beyond ``|q| > limit`` a spring-damper ``-k (q -+ limit) - c qd`` acts, clipped so that
        it only ever pushes back into the field of regard (a bumper does not pull).
        """
        k, c = self.hardware.end_stop.stiffness, self.hardware.end_stop.damping
        lim = ca.DM(self.params.for_limits)
        upper = ca.fmin(0, -k * (q - lim) - c * qd)
        lower = ca.fmax(0, -k * (q + lim) - c * qd)
        tau = ca.if_else(q > lim, upper, ca.if_else(q < -lim, lower, 0))
        contact = ca.if_else(ca.fabs(q) > lim, 1, 0)
        return tau, contact

    def rhs(self, x: ca.SX, tau_cmd: ca.SX, base: ca.SX, p: ca.SX, k_dist: ca.SX
            ) -> tuple[ca.SX, dict[str, ca.SX]]:
        """Time derivative of the plant state (Eq. 1 with motor, Eq. 7 and stop torques).

        Parameters
        ----------
        x : ca.SX, shape (8,)
            Plant state (:data:`PLANT_STATE_NAMES`).
        tau_cmd : ca.SX, shape (2,)
            Torque commands to the two drives [N m]; each drive turns its command into a
            current command clipped to its current limit.
        base : ca.SX, shape (12,)
            Base motion (MODEL.md order).
        p : ca.SX, shape (27,)
            True rigid-body parameters.
        k_dist : ca.SX, shape (76,)
            Eq. 7 coefficients and scales.

        Returns
        -------
        x_dot : ca.SX, shape (8,)
        signals : dict of str to ca.SX
            :data:`PLANT_SIGNALS`: accelerations, motor, disturbance and stop torques,
            currents, applied voltages and contact flags.
        """
        q, qd, cur, xi = x[0:2], x[2:4], x[4:6], x[6:8]
        motors = self.hardware.motors
        tau_m = ca.vertcat(*(motor_torque(cur[j], motors[j]) for j in range(2)))
        t_da, t_dm = joint_disturbance(q, qd, k_dist[0:37], k_dist[37:74], k_dist[74:76])
        tau_d = ca.vertcat(t_da, t_dm)
        tau_s, contact = self.end_stop_torque(q, qd)
        qdd = self.model.symbolic["forward_qdd"](q, qd, tau_m + tau_d + tau_s, base, p)
        di, dxi, volt = [], [], []
        for j in range(2):
            i_c, _ = current_command(tau_cmd[j], motors[j])
            d_i, d_xi = motor_rhs(cur[j], xi[j], i_c, qd[j], motors[j])
            di.append(d_i)
            dxi.append(d_xi)
            volt.append(motor_voltage(cur[j], xi[j], i_c, motors[j])[0])
        x_dot = ca.vertcat(qd, qdd, *di, *dxi)
        signals = {"qdd": qdd, "tau_motor": tau_m, "tau_dist": tau_d, "tau_stop": tau_s,
                   "current": cur, "voltage": ca.vertcat(*volt), "contact": contact}
        return x_dot, signals

    def stiff_blocks(self, x: ca.SX, tau_cmd: ca.SX) -> list[StiffBlock]:
        """The current loops' linear parts, for an exponential integrator.

        Per axis the block acts on ``[i, xi]`` with the unsaturated (mode 0) or the
        voltage-saturated (mode 1) matrix of :func:`adaptive.motor.current_loop_matrices`;
        the mode is that of state ``x`` under torque command ``tau_cmd``.
        """
        blocks = []
        for j, motor in enumerate(self.hardware.motors):
            i_c, _ = current_command(tau_cmd[j], motor)
            mode = voltage_saturated(x[4 + j], x[6 + j], i_c, motor)
            blocks.append(StiffBlock((4 + j, 6 + j), current_loop_matrices(motor), mode))
        return blocks

    def measure(self, x: ca.SX, noise: ca.SX) -> ca.SX:
        """Encoder outputs: angles quantised to the encoder resolution, plus ``noise`` [rad].

        The controller sees only these, never the simulator's true angles. With
        ``quantize = False`` the angles pass unquantised (for linearisation).
        """
        if not self.quantize:
            return x[0:2] + noise
        res = self.hardware.encoder.resolution
        return ca.floor(x[0:2] / res + 0.5) * res + noise
