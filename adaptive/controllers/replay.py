"""Closed-loop replay: the tracking error a candidate net would give, predicted from a data window.

The online trainer's held-out test (:mod:`adaptive.nn.online`) is open loop: it asks whether a
candidate net fits the compensation the latest data needed. In closed loop the net also changes
the motion it is judged on (its inputs are estimates of that motion), so a net that fits well
can still make the loop worse. :class:`ClosedLoopReplay` predicts that before the net acts,
from what the controller measured over the window, with its own nominal model:

- the controller is NN-ADRC itself, sampled at ``dt`` (its discrete law; a continuous-mode
  controller's TD filter factor is raised to ``dt`` where it is below, as the shipped tables'
  discrete section does), with the monitor's checks off (the prediction is of the net's own
  effect) and its blend of new weights kept;
- the plant is the controller's nominal model at rest base, ``qdd = M^-1 (tau + h) + f_k``:
  through the CTM this is ``qdd = u + du + f_k``, so the CTM's base feed and model drop out;
- ``f_k`` is the acceleration the nominal model did not account for over the window, from
  the data: the measured acceleration minus the command (the negative of the training
  target ``u_applied + du_nn - r_ddot``), held as an input whatever the replayed motion does.

The replay starts at the window's first reading, at rest in the controller's estimator and
ESO, runs the running net for ``warmup_s`` (the start transient) and then forks: the running
net, and the candidate installed as the loop would install it (blended in over the monitor's
``blend_s``, in one step without), over the rest of the window. Their mean and peak
``|ref - q|`` are the prediction. One step is a CasADi function of the controller's own
``sample`` and ``update``; a replay of ``n`` steps is its ``mapaccum`` (CasADi's virtual
machine, no code generation).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from .nn_adrc import NnAdrcController

__all__ = ["ClosedLoopReplay", "ReplayPrediction"]


@dataclass(frozen=True)
class _Sampled:
    """The timing of the replayed controller (a :class:`~adaptive.controllers.base.Timing`)."""

    dt: float
    mode: str = "discrete"
    delay_steps: int = 0


@dataclass(frozen=True)
class ReplayPrediction:
    """Predicted tracking error over the fork's span, per axis [rad]."""

    mte_old: NDArray[np.float64]
    mte_new: NDArray[np.float64]
    peak_old: NDArray[np.float64]
    peak_new: NDArray[np.float64]

    def worst_ratio(self) -> float:
        """The largest of the candidate's mean and peak errors over the running net's."""
        ratios = np.concatenate([self.mte_new / np.maximum(self.mte_old, 1e-15),
                                 self.peak_new / np.maximum(self.peak_old, 1e-15)])
        return float(np.max(ratios))


class ClosedLoopReplay:
    """Replays a data window through NN-ADRC and its nominal model (module docstring).

    Parameters
    ----------
    controller : NnAdrcController
        The controller that runs (its gains, estimator, network layout and output clip).
    p_nom : ndarray
        The controller's nominal parameters (what its CTM uses).
    p_ctrl : ndarray
        Its parameter vector (gains; the weights in it are replaced per replay).
    warmup_s : float
        Span of the window run with the running net before the fork [s].
    """

    def __init__(self, controller: NnAdrcController, p_nom: NDArray[np.float64],
                 p_ctrl: NDArray[np.float64], warmup_s: float = 0.2) -> None:
        dt = controller.timing.dt
        cfg = controller.assisted_config
        az, el = cfg.adrc.azimuth, cfg.adrc.elevation
        adrc = dataclasses.replace(cfg.adrc, azimuth=dataclasses.replace(az, h0=max(az.h0, dt)),
                                   elevation=dataclasses.replace(el, h0=max(el.h0, dt)))
        twin = NnAdrcController(dataclasses.replace(cfg, adrc=adrc),  # type: ignore[arg-type]
                                controller.model, controller.torque_limit, _Sampled(dt),
                                controller.encoder, controller.layout)
        p = np.asarray(p_ctrl, dtype=float).copy()
        for name in ("h0_a", "h0_e"):            # the gains are read from p_ctrl
            i = twin.param_names.index(name)
            p[i] = max(p[i], dt)
        twin.output_bound = controller.output_bound
        self.controller = twin
        self.dt = dt
        self.warmup = max(1, int(round(warmup_s / dt)))
        self.p_nom = np.asarray(p_nom, dtype=float)
        p[twin.n_monitor_param + twin.monitor.param_names.index("rta_enabled")] = 0.0
        self._p_ctrl = p
        self._step = self._build_step()
        self._rollouts: dict[int, ca.Function] = {}

    def _build_step(self) -> ca.Function:
        c = self.controller
        nx = len(c.state_names)
        X = ca.SX.sym("X", nx + 4)
        u = ca.SX.sym("u", 4)                       # ref (2), unmodelled acceleration f (2)
        p_ctrl = ca.SX.sym("p_ctrl", len(self._p_ctrl))
        p_nom = ca.SX.sym("p_nom", len(self.p_nom))
        xc, q, qd = X[:nx], X[nx:nx + 2], X[nx + 2:]
        ref, f = u[0:2], u[2:4]
        base = ca.SX.zeros(12)
        xc1, _ = c.sample(xc, q, ref, base, p_nom, p_ctrl)
        xc2, tau, _ = c.update(xc1, q, ref, base, p_nom, p_ctrl)
        M, h = c.mass_bias(q, qd, base, p_nom)
        qdd = ca.solve(M, tau + h) + f
        dt = self.dt
        X2 = ca.vertcat(xc2, q + dt * qd + 0.5 * dt**2 * qdd, qd + dt * qdd)
        return ca.Function("replay_step", [X, u, p_ctrl, p_nom], [X2, ref - q])

    def _rollout(self, n: int) -> ca.Function:
        if n not in self._rollouts:                   # a window length recurs: keep it
            self._rollouts[n] = self._step.mapaccum("replay", n)
        return self._rollouts[n]

    def _p(self, theta: NDArray[np.float64], prev: NDArray[np.float64] | None = None
           ) -> NDArray[np.float64]:
        """``p_ctrl`` with ``theta`` acting, or (``prev`` given) installed after ``prev`` as
        the loop would: blended in over the monitor's ``blend_s`` (one step without one)."""
        c = self.controller
        p = self._p_ctrl.copy()
        n, k = c.layout.size, c.n_theta
        p[k:k + n] = theta
        p[k + n:k + 2 * n] = theta if prev is None else prev
        if prev is not None:
            p[k + 2 * n] += 1.0                     # a new version: the blend starts
        return p

    def _run(self, X0: Any, u: NDArray[np.float64], p_ctrl: NDArray[np.float64]
             ) -> tuple[Any, NDArray[np.float64]]:
        n = u.shape[0]
        X, e = self._rollout(n)(X0, u.T, p_ctrl, self.p_nom)
        return X[:, -1], np.asarray(e).T

    def predict(self, theta_old: NDArray[np.float64], theta_new: NDArray[np.float64],
                ref: NDArray[np.float64], y: NDArray[np.float64],
                unmodelled: NDArray[np.float64]) -> ReplayPrediction:
        """Predicted tracking errors of the running net and the candidate.

        Parameters
        ----------
        theta_old, theta_new : ndarray
            Flat parameters of the running net and of the candidate.
        ref, y : ndarray, shape (n, 2)
            Reference and encoder readings over the window [rad] (``y[0]`` starts the
            replay).
        unmodelled : ndarray, shape (n, 2)
            The acceleration the nominal model left out at each step [rad/s^2].

        Raises
        ------
        ValueError
            If the window is not longer than the warm-up.
        """
        n = len(ref)
        if n <= self.warmup:
            raise ValueError(f"replay: {n} steps, more than the {self.warmup} of the warm-up "
                             "needed")
        c = self.controller
        xc0 = c.initial_state(np.asarray(y[0], dtype=float), np.asarray(ref[0], dtype=float))
        X0 = np.concatenate([xc0, y[0], np.zeros(2)])
        u = np.hstack([ref, unmodelled])
        running = self._p(theta_old)
        Xf, _ = self._run(X0, u[:self.warmup], running)
        _, e_old = self._run(Xf, u[self.warmup:], running)
        _, e_new = self._run(Xf, u[self.warmup:], self._p(theta_new, theta_old))
        a_old, a_new = np.abs(e_old), np.abs(e_new)
        bad = ~np.isfinite(a_new)
        if bad.any():                       # a candidate that diverges in the replay
            a_new[bad] = np.inf
        return ReplayPrediction(a_old.mean(axis=0), a_new.mean(axis=0), a_old.max(axis=0),
                                a_new.max(axis=0))
