"""The closed loop: plant and controller composed into one step function, rolled out in chunks.

One control step of length ``dt`` is a CasADi function

    X_next, out = step(X, ref0, ref1, base0, base1, noise, p_true, p_nom, k_dist, p_ctrl)

with ``X`` the plant state, the controller state and (discrete mode) the computation-delay
buffer; ``ref0/ref1`` and ``base0/base1`` the reference and base motion at the start and end
of the step (linearly interpolated inside it); ``noise`` the encoder noise of the step (with an
IMU, ``base_noise = True``, also the IMU's error of the 12 base signals the controller sees);
and the
true-plant parameters, the controller's nominal parameters, the Eq. 7 coefficients and the
controller parameter vector (gains, network weights) as inputs, so that none of them needs a
recompile. Two timing modes:

``continuous``
    The controller's differential equations (Eq. 2, Eq. 4) are integrated with the plant in the
    same fixed-step RK4 (ODE4) and act without sample delay, as in the paper's Simulink model.
    The controller output is an algebraic function of the states at every RK4 stage, so there
    is no algebraic loop to break.
``discrete``
    A sampled controller: at each ``t_k`` it reads the encoders, computes a torque command and
    updates its discrete TD and ESO; the command reaches the drives ``delay_steps`` samples
    later and is held (zero-order hold) over the step, as on an embedded target.

In both modes the plant is integrated by RK4 with ``substeps`` sub-steps per control step
(enough for the current loops' poles, :func:`adaptive.motor.stable_substeps`).

A run is the step rolled out ``chunk`` steps at a time by ``mapaccum``, generated as C,
compiled and cached like the model; code outside the compiled chunk (divergence checks,
progress, later the online NN trainer) acts between chunks. :meth:`ClosedLoop.run` with
``compiled=False`` instead calls the step function once per step from Python: the readable
reference, equal to the compiled rollout to rounding.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from codegen import cache
from codegen import validation as check

from .controllers.base import Controller
from .plant import GimbalPlant

__all__ = ["LoopConfig", "ClosedLoop", "RolloutOutput", "ChunkSink", "DIVERGENCE_BOUNDS",
           "TIMING_MODES", "TIMING_LIMITS"]

log = logging.getLogger(__name__)
_HERE = Path(__file__).resolve().parent
#: Sources whose content defines the generated loop (part of its cache key).
LOOP_SOURCES = tuple(sorted([*_HERE.glob("*.py"), *(_HERE / "controllers").glob("*.py")]))
#: gcc flags for the loop: -O2 and -O3 ran no faster than -O1 here and compile far longer.
LOOP_CFLAGS = ("-O1", "-fPIC", "-shared")
#: A run stops when a signal leaves these bounds (or is not finite): name -> max |value|.
DIVERGENCE_BOUNDS = {"q": 2 * np.pi, "qd": 100.0, "z3": 1e6, "current": 1e3}
#: The timing modes of :class:`LoopConfig`.
TIMING_MODES = ("continuous", "discrete")
#: Allowed ranges of the :class:`LoopConfig` fields (``dt`` in (lo, hi] s, the counts in
#: [lo, hi]); scenario files are checked against the same numbers.
TIMING_LIMITS: dict[str, tuple[float, float]] = {
    "dt": (0.0, 0.1), "delay_steps": (0, 100), "substeps": (0, 1000), "chunk": (1, 100_000)}


@dataclass(frozen=True)
class LoopConfig:
    """Timing of the closed loop."""

    dt: float
    """Control step [s] (the paper: 1e-3)."""
    mode: str
    """``"continuous"`` (reproduces the paper) or ``"discrete"`` (embedded target)."""
    delay_steps: int
    """Computation delay of the discrete mode [samples] (ignored in continuous mode)."""
    substeps: int
    """RK4 sub-steps per control step; 0 picks the plant's stable count."""
    chunk: int = 500
    """Steps per compiled rollout call."""

    def __post_init__(self) -> None:
        lo, hi = TIMING_LIMITS["dt"]
        check.number(self.dt, "LoopConfig.dt", lo, hi, lo_open=True, unit="s")
        check.choice(self.mode, "LoopConfig.mode", TIMING_MODES)
        for name in ("delay_steps", "substeps", "chunk"):
            lo, hi = TIMING_LIMITS[name]
            check.integer(getattr(self, name), f"LoopConfig.{name}", int(lo), int(hi))


#: ``sink(start, signals)``: called once per chunk with the index of the chunk's first sample
#: and its signals (name -> (m, 2) array), in order; the arrays are the sink's to keep.
ChunkSink = Callable[[int, dict[str, NDArray[np.float64]]], None]


@dataclass
class RolloutOutput:
    """What :meth:`ClosedLoop.run` returns: samples up to the end or to a divergence.

    With a ``sink`` the samples went to the sink and ``t`` and ``signals`` are empty;
    ``n_samples`` counts them either way.
    """

    t: NDArray[np.float64]
    signals: dict[str, NDArray[np.float64]]
    final_state: NDArray[np.float64]
    status: str
    message: str
    n_samples: int = 0


class ClosedLoop:
    """Plant + controller + timing, as one step function and its compiled rollout.

    Parameters
    ----------
    plant : GimbalPlant
    controller : Controller
    config : LoopConfig
    base_noise : bool, optional
        The controller sees the base motion through an IMU: ``noise`` then has 14 columns,
        the encoders' 2 and the IMU's error of the 12 base signals
        (:func:`adaptive.imu.ImuModel.error`), added to what the controller is given.
    """

    def __init__(self, plant: GimbalPlant, controller: Controller, config: LoopConfig,
                 base_noise: bool = False) -> None:
        self.plant = plant
        self.controller = controller
        self.config = config
        self.base_noise = base_noise
        self.n_noise = 14 if base_noise else 2
        self.n_sub = config.substeps or plant.substeps(config.dt)
        self.delay = config.delay_steps if config.mode == "discrete" else 0
        self.n_x = plant.n_states + len(controller.state_names) + 2 * self.delay
        self.signal_names = ("ref", "q", "qd", "qdd", "y", "tau_cmd", "tau_motor", "tau_dist",
                             "tau_stop", "current", "contact", *controller.signal_names)
        self.step = self._build_step()
        self._rollouts: dict[int, ca.Function] = {}

    # -- construction --------------------------------------------------------------------
    def _symbols(self) -> dict[str, ca.SX]:
        n_p = self.plant.p().size
        return {"X": ca.SX.sym("X", self.n_x), "ref0": ca.SX.sym("ref0", 2),
                "ref1": ca.SX.sym("ref1", 2), "base0": ca.SX.sym("base0", 12),
                "base1": ca.SX.sym("base1", 12), "noise": ca.SX.sym("noise", self.n_noise),
                "p_true": ca.SX.sym("p_true", n_p), "p_nom": ca.SX.sym("p_nom", n_p),
                "k_dist": ca.SX.sym("k_dist", self.plant.k_dist().size),
                "p_ctrl": ca.SX.sym("p_ctrl", len(self.controller.param_names))}

    def _build_step(self) -> ca.Function:
        """The control step as one SX function (outputs sampled at the start of the step)."""
        s = self._symbols()
        plant, ctrl = self.plant, self.controller
        n_p = plant.n_states
        dt, n_sub = self.config.dt, self.n_sub
        h = dt / n_sub

        theta = ca.SX.sym("theta")                       # position within the step, 0..1
        ref_t = s["ref0"] + theta * (s["ref1"] - s["ref0"])
        base_t = s["base0"] + theta * (s["base1"] - s["base0"])
        xp = s["X"][:n_p]
        xc = s["X"][n_p:n_p + len(ctrl.state_names)]
        y = plant.measure(xp, s["noise"][0:2])
        if self.base_noise:    # the controller sees the base through its IMU
            base_c, base_c0 = base_t + s["noise"][2:14], s["base0"] + s["noise"][2:14]
        else:
            base_c, base_c0 = base_t, s["base0"]
        truth = (self._truth(xp, base_t if self.config.mode == "continuous" else s["base0"], s)
                 if getattr(ctrl, "reads_truth", False) else {})
        if self.config.mode == "continuous":
            xc_dot, tau, sig_c = ctrl.rhs(xc, y, ref_t, base_c, s["p_nom"], s["p_ctrl"],
                                          **truth)
            xp_dot, sig_p = plant.rhs(xp, tau, base_t, s["p_true"], s["k_dist"])
            deriv = ca.Function("deriv", [s["X"], theta, *self._const_in(s)],
                                [ca.vertcat(xp_dot, xc_dot)])
            x_next = self._rk4(deriv, s["X"], self._const_in(s), n_sub, h)
        else:
            xc_next, tau_now, sig_c = ctrl.update(xc, y, s["ref0"], base_c0, s["p_nom"],
                                                s["p_ctrl"], **truth)
            buf = s["X"][n_p + len(ctrl.state_names):]
            tau = buf[0:2] if self.delay else tau_now
            new_buf = ca.vertcat(buf[2:], tau_now) if self.delay else ca.SX(0, 1)
            xp_dot, sig_p = plant.rhs(xp, tau, base_t, s["p_true"], s["k_dist"])
            held = ca.SX.sym("held", 2)
            xs = ca.SX.sym("xs", n_p)
            xs_dot, _ = plant.rhs(xs, held, base_t, s["p_true"], s["k_dist"])
            deriv = ca.Function("deriv", [xs, theta, held, *self._const_in(s)], [xs_dot])
            xp_next = self._rk4(deriv, xp, [tau, *self._const_in(s)], n_sub, h)
            x_next = ca.vertcat(xp_next, xc_next, new_buf)
        signals = {"ref": s["ref0"], "q": xp[0:2], "qd": xp[2:4], "y": y, "tau_cmd": tau,
                   **sig_p, **sig_c}
        out = ca.vertcat(*(signals[n] for n in self.signal_names))
        out = ca.substitute(out, theta, ca.SX(0))
        names = list(s)
        return ca.Function("loop_step", list(s.values()), [x_next, out], names,
                           ["X_next", "out"], {"cse": True})

    def _truth(self, xp: ca.SX, base: ca.SX, s: dict[str, ca.SX]) -> dict[str, Any]:
        """The plant's true ``q, qd, qdd`` for an oracle controller (``reads_truth``).

        The acceleration depends on the plant state only (the motor currents are states),
        not on the torque command being computed, so reading it closes no algebraic loop.
        """
        _, sig = self.plant.rhs(xp, ca.SX.zeros(2), base, s["p_true"], s["k_dist"])
        return {"truth": {"q": xp[0:2], "qd": xp[2:4], "qdd": sig["qdd"]}}

    def _const_in(self, s: dict[str, ca.SX]) -> list[ca.SX]:
        return [s[k] for k in ("ref0", "ref1", "base0", "base1", "noise", "p_true", "p_nom",
                               "k_dist", "p_ctrl")]

    @staticmethod
    def _rk4(deriv: ca.Function, x: ca.SX, extra: list[ca.SX], n_sub: int, h: float) -> ca.SX:
        """Classical RK4 (ODE4) over one control step in ``n_sub`` sub-steps of length ``h``.

        ``deriv(x, theta, *extra)`` is the right-hand side, ``theta`` in [0, 1] the position
        within the control step (it interpolates the reference and the base motion).
        """
        dth = 1.0 / n_sub
        for k in range(n_sub):
            th = k * dth
            k1 = deriv(x, th, *extra)
            k2 = deriv(x + h / 2 * k1, th + dth / 2, *extra)
            k3 = deriv(x + h / 2 * k2, th + dth / 2, *extra)
            k4 = deriv(x + h * k3, th + dth, *extra)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    def initial_state(self, ref0: NDArray[np.float64],
                      q0: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """Plant at rest (at ``q0``), controller initialised from the first measurement."""
        xp = self.plant.initial_state(q0)
        xc = self.controller.initial_state(xp[:2], np.asarray(ref0, dtype=float))
        return np.concatenate([xp, xc, np.zeros(2 * self.delay)])

    # -- compiled rollout --------------------------------------------------------------------
    def digest(self, chunk: int) -> str:
        """Cache key of the compiled rollout: sources, plant constants, controller structure
        and timing (not the inputs: parameters, Eq. 7 coefficients, gains, weights)."""
        h = hashlib.sha256()
        for path in LOOP_SOURCES:
            h.update(path.read_bytes())
        hw = self.plant.hardware
        desc = {"model": self.plant.model.info.get("digest", self.plant.model.backend),
                "motors": [asdict(m) for m in hw.motors],
                "encoder_counts": hw.encoder.counts_per_rev, "quantize": self.plant.quantize,
                "end_stop": asdict(hw.end_stop), "for": self.plant.params.for_limits.tolist(),
                "controller": self.controller.name, "ctrl": self.controller.structure(),
                "loop": asdict(self.config), "n_sub": self.n_sub, "chunk": chunk,
                "base_noise": self.base_noise,
                "torque_limit": self.plant.torque_limits.tolist()}
        h.update(json.dumps(desc, sort_keys=True, default=str).encode())
        return h.hexdigest()[:16]

    def _rollout_function(self, chunk: int) -> ca.Function:
        """``chunk`` steps of :attr:`step` by ``mapaccum``.

        Inputs ``(X0, ref (2, chunk+1), base (12, chunk+1), noise (2 or 14, chunk), p_true, p_nom,
        k_dist, p_ctrl)``: each sample and each constant crosses the Python-C boundary once; the
        start/end views of the step sequences and the repeated constants are formed inside.
        """
        acc = self.step.mapaccum("steps", chunk, [0], [0])
        x0 = ca.MX.sym("X0", self.n_x)
        ref = ca.MX.sym("ref", 2, chunk + 1)
        base = ca.MX.sym("base", 12, chunk + 1)
        noise = ca.MX.sym("noise", self.n_noise, chunk)
        consts = [ca.MX.sym(n, self.step.size1_in(n))
                  for n in ("p_true", "p_nom", "k_dist", "p_ctrl")]
        xs, ys = acc(x0, ref[:, :chunk], ref[:, 1:], base[:, :chunk], base[:, 1:], noise,
                     *(ca.repmat(c, 1, chunk) for c in consts))
        return ca.Function("loop_rollout", [x0, ref, base, noise, *consts], [xs, ys],
                           ["X0", "ref", "base", "noise", "p_true", "p_nom", "k_dist", "p_ctrl"],
                           ["X", "out"])

    def rollout(self, chunk: int) -> ca.Function:
        """The compiled ``chunk``-step rollout (built, compiled and cached on first use)."""
        if chunk in self._rollouts:
            return self._rollouts[chunk]
        roll = self._rollout_function(chunk)

        def build(folder: Path) -> dict[str, Any]:
            roll.save(str(folder / "loop_rollout.casadi"))
            return cache.compile_c([roll], folder, "loop_rollout", LOOP_CFLAGS)

        entry, built = cache.load_or_build(self.digest(chunk), build, kind="loops")
        if entry.manifest.get("compiled"):
            fn = ca.external("loop_rollout", str(entry.path("loop_rollout.so")))
        else:
            log.warning("no compiled loop in %s; using the serialized rollout", entry.folder)
            fn = ca.Function.load(str(entry.path("loop_rollout.casadi")))
        log.info("loop rollout (%d steps) %s from %s", chunk, "built" if built else "cached",
                 entry.folder)
        self._rollouts[chunk] = fn
        return fn

    # -- running -------------------------------------------------------------------------
    def run(self, x0: NDArray[np.float64], ref: NDArray[np.float64],
            base: NDArray[np.float64], noise: NDArray[np.float64], p_true: NDArray[np.float64],
            p_nom: NDArray[np.float64], k_dist: NDArray[np.float64],
            p_ctrl: NDArray[np.float64], compiled: bool = True,
            progress: Callable[[int, int], None] | None = None, *,
            sink: ChunkSink | None = None, start_step: int = 0) -> RolloutOutput:
        """Simulate ``n = len(noise)`` control steps.

        Parameters
        ----------
        x0 : ndarray, shape (n_x,)
            Initial loop state (:meth:`initial_state`).
        ref : ndarray, shape (n + 1, 2)
            Position references at the step times [rad].
        base : ndarray, shape (n + 1, 12)
            Base motion at the step times (MODEL.md order).
        noise : ndarray, shape (n, 2) or (n, 14)
            Encoder noise per step [rad]; with ``base_noise`` then the IMU's error of the
            base signals (MODEL.md order).
        p_true, p_nom : ndarray, shape (27,)
            Plant and controller-model parameter vectors.
        k_dist : ndarray, shape (76,)
            Eq. 7 coefficients and scales of the plant.
        p_ctrl : ndarray, shape (len(controller.param_names),)
            Controller parameter vector (``controller.params()`` for its configuration).
        compiled : bool
            Compiled chunked rollout (default) or the Python step-by-step reference loop.
        progress : callable, optional
            Called as ``progress(done, total)`` between chunks.
        sink : callable, optional
            ``sink(start, signals)`` receives each chunk's samples as it is computed (index of
            its first sample, name -> (m, 2) arrays) instead of the run keeping them, so
            memory does not grow with the run (:data:`ChunkSink`).
        start_step : int
            Index of the first step when this run continues an earlier one at
            ``t = start_step dt``: shifts the sample indices given to ``sink``, the returned
            ``t`` and the time in a divergence message.

        Returns
        -------
        RolloutOutput
            Samples at the start of each step; on divergence only those before it, with
            ``status = "diverged"``, a message naming the time and the signal, and the loop
            state at the first diverged sample as ``final_state``.
        """
        n = noise.shape[0]
        if ref.shape != (n + 1, 2) or base.shape != (n + 1, 12):
            raise ValueError(f"run: ref must be ({n + 1}, 2) and base ({n + 1}, 12), got "
                             f"{ref.shape} and {base.shape}")
        p_ctrl = np.asarray(p_ctrl, dtype=float)
        n_ctrl = len(self.controller.param_names)
        if p_ctrl.shape != (n_ctrl,):
            raise ValueError(f"run: p_ctrl of {self.controller.name} must have shape ({n_ctrl},) "
                             f"({', '.join(self.controller.param_names)}), got {p_ctrl.shape}")
        chunk = min(self.config.chunk, n) if compiled else 1
        kept: list[NDArray[np.float64]] = []
        x = np.asarray(x0, dtype=float)
        done = 0
        status, message = "ok", ""
        while done < n:
            m = min(chunk, n - done)
            window = slice(done, done + m + 1)
            if compiled:
                xs, ys = self.rollout(m)(x, ref[window].T, base[window].T,
                                         noise[done:done + m].T, p_true, p_nom, k_dist,
                                         p_ctrl)
            else:
                xs, ys = self.step(x, ref[done], ref[done + 1], base[done], base[done + 1],
                                   noise[done], p_true, p_nom, k_dist, p_ctrl)
            xs, ys = np.asarray(xs), np.asarray(ys)
            block = ys.T
            bad = self._first_divergence(block, xs.T, done)
            if bad is not None:
                k, what = bad
                block = block[: k - done]
                status = "diverged"
                message = (f"simulation diverged at t = {(start_step + k) * self.config.dt:.4f}"
                           f" s: {what}; kept the {k} samples before it")
                x = xs[:, k - done - 1] if k > done else x     # the state at sample k
            if sink is None:
                kept.append(block)
            elif block.shape[0]:
                sink(start_step + done, {name: block[:, 2 * j:2 * j + 2]
                                         for j, name in enumerate(self.signal_names)})
            if bad is not None:
                log.error(message)
                done = bad[0]
                break
            x = xs[:, -1]
            done += m
            if progress is not None:
                progress(done, n)
        data = np.vstack(kept) if kept else np.zeros((0, 2 * len(self.signal_names)))
        signals = {name: data[:, 2 * j:2 * j + 2] for j, name in enumerate(self.signal_names)}
        t = (start_step + np.arange(data.shape[0], dtype=np.float64)) * self.config.dt
        return RolloutOutput(t, signals, x, status, message, done)

    def _first_divergence(self, ys: NDArray[np.float64], xs: NDArray[np.float64],
                          offset: int) -> tuple[int, str] | None:
        """First sample (absolute index) where a signal is non-finite or out of bounds."""
        worst: tuple[int, str] | None = None
        for j, name in enumerate(self.signal_names):
            block = ys[:, 2 * j:2 * j + 2]
            limit = DIVERGENCE_BOUNDS.get(name, np.inf)
            bad = ~np.isfinite(block) | (np.abs(block) > limit)
            rows = np.flatnonzero(bad.any(axis=1))
            if rows.size and (worst is None or offset + rows[0] < worst[0]):
                r = rows[0]
                axis = "azimuth" if bad[r, 0] else "elevation"
                value = block[r, 0 if bad[r, 0] else 1]
                bound = "not finite" if not np.isfinite(value) else f"|{value:.4g}| > {limit:g}"
                worst = (offset + r, f"{name} ({axis}) {bound}")
        rows = np.flatnonzero(~np.isfinite(xs).all(axis=1))
        if rows.size and (worst is None or offset + rows[0] + 1 < worst[0]):
            worst = (offset + rows[0] + 1, "loop state not finite")
        return worst
