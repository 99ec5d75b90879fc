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
``sample`` and ``update``, compiled to C once per controller structure (cached under the
cache root, ``replay/``, keyed by a hash of the serialised function; without a C compiler
CasADi's virtual machine evaluates it); a replay of ``n`` steps is its ``mapaccum``.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from codegen import cache

from ..rollout import (
    CompiledRollout,
    RunStatus,
    driver_source,
    python_steps,
    rollout_sizes,
    split_constant_parts,
)
from .nn_adrc import NnAdrcController

__all__ = ["ClosedLoopReplay", "ReplayPrediction"]

#: Flags of the replay step's C (it runs a few thousand steps per update: no -march, so that
#: a cache entry is portable between machines).
REPLAY_CFLAGS = ("-O2", "-fPIC", "-shared")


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
        self._rollout = self._compiled(self._build_step())

    def _build_step(self) -> ca.Function:
        """One replay step with the compiled rollout's inputs
        (:data:`adaptive.rollout.STEP_INPUTS`): the reference in ``ref0``, the unmodelled
        acceleration in ``base0``, then the run constants ``p_ctrl`` and ``p_nom``; its
        output ``ref - q``."""
        c = self.controller
        nx = len(c.state_names)
        X = ca.SX.sym("X", nx + 4)
        ref, ref1 = ca.SX.sym("ref0", 2), ca.SX.sym("ref1", 2)
        f, f1 = ca.SX.sym("base0", 2), ca.SX.sym("base1", 2)
        noise = ca.SX.sym("noise", 1)
        p_ctrl = ca.SX.sym("p_ctrl", len(self._p_ctrl))
        p_nom = ca.SX.sym("p_nom", len(self.p_nom))
        xc, q, qd = X[:nx], X[nx:nx + 2], X[nx + 2:]
        base = ca.SX.zeros(12)
        xc1, _ = c.sample(xc, q, ref, base, p_nom, p_ctrl)
        xc2, tau, _ = c.update(xc1, q, ref, base, p_nom, p_ctrl)
        M, h = c.mass_bias(q, qd, base, p_nom)
        qdd = ca.solve(M, tau + h) + f
        dt = self.dt
        X2 = ca.vertcat(xc2, q + dt * qd + 0.5 * dt**2 * qdd, qd + dt * qdd)
        return ca.Function("loop_step", [X, ref, ref1, f, f1, noise, p_ctrl, p_nom],
                           [X2, ref - q], {"cse": True})

    @staticmethod
    def _compiled(step: ca.Function) -> Callable[..., RunStatus]:
        """A rollout of ``step``: :class:`~adaptive.rollout.CompiledRollout` over its C from
        the cache (built on first use), or a Python loop over ``step`` without a compiler."""
        digest = hashlib.sha256((step.serialize() + repr(REPLAY_CFLAGS)).encode()).hexdigest()
        consts, core = split_constant_parts(step)

        def build(folder: Path) -> dict[str, Any]:
            meta = cache.compile_c([consts, core], folder, "replay", REPLAY_CFLAGS,
                                   extra_source=driver_source(core, consts))
            return {**meta, "sizes": rollout_sizes(consts, core)}

        entry, _ = cache.load_or_build(digest[:32], build, kind="replay")
        if entry.manifest.get("compiled"):
            return CompiledRollout(entry.path("replay.so"), entry.manifest["sizes"],
                                   np.full(2, np.inf))
        return functools.partial(python_steps, step, bound=np.full(2, np.inf))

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

    def _run(self, X0: NDArray[np.float64], u: NDArray[np.float64],
             p_ctrl: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``len(u)`` steps from ``X0``: the state after them and ``ref - q`` per step
        (infinite from a step whose output or state is not finite on)."""
        n = len(u)
        x = np.array(X0, dtype=float)
        rows = np.vstack([u, u[-1:]])                  # the rollout reads row k + 1 too
        ref, f = np.ascontiguousarray(rows[:, 0:2]), np.ascontiguousarray(rows[:, 2:4])
        out = np.full((n, 2), np.inf)
        status = self._rollout(n, x, ref, f, np.zeros((n, 1)), [p_ctrl, self.p_nom], out)
        out[status.kept:] = np.inf
        return x, out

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
        return ReplayPrediction(a_old.mean(axis=0), a_new.mean(axis=0), a_old.max(axis=0),
                                a_new.max(axis=0))
