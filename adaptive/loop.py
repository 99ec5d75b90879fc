"""The closed loop: plant and controller composed into one step function, rolled out in C.

One control step of length ``dt`` is a CasADi function

    X_next, out = step(X, ref0, ref1, base0, base1, noise, p_true, p_nom, k_dist, p_ctrl)

with ``X`` the plant state, the controller state and (discrete mode) the computation-delay
buffer; ``ref0/ref1`` and ``base0/base1`` the reference and base motion at the start and end
of the step (linearly interpolated inside it); ``noise`` the encoder noise of the step (with an
IMU, ``base_noise = True``, also the IMU's error of the 12 base signals the controller sees);
and the true-plant parameters, the controller's nominal parameters, the Eq. 7 coefficients and the
controller parameter vector (gains, network weights) as inputs, so that none of them needs a
recompile. A loop built with ``hold_encoder`` (a stuck-encoder fault, :mod:`scenarios.faults`)
has two more noise columns, a hold flag per axis, and keeps the last encoder reading in its
state: where a flag is set the controller reads that value instead of the encoder's (a loop
without it is the same code as before). Two timing modes:

``continuous``
    The controller's differential equations (Eq. 2, Eq. 4) are integrated with the plant and
    act without sample delay, as in the paper's Simulink model. The controller output is an
    algebraic function of the states at every stage, so there is no algebraic loop to break.
``discrete``
    A sampled controller: at each ``t_k`` it reads the encoders, computes a torque command and
    updates its discrete TD and ESO; the command reaches the drives ``delay_steps`` samples
    later and is held (zero-order hold) over the step, as on an embedded target.

Two integration schemes (:mod:`adaptive.integrators`):

``etdrk4`` (default)
    One exponential RK4 step per control step: the current loops' stiff linear part
    (:meth:`GimbalPlant.stiff_blocks`, unsaturated or voltage-limited by the mode at the step's
    start) is integrated exactly, the rest with four evaluations. In continuous mode the
    controller states driven by the reference alone (found from the structure of the
    controller's equations, e.g. the ADRC's tracking differentiator, whose fhan makes it the
    stiffest part of the loop) are advanced first, on their own, and enter the evaluations
    as known signals: by the controller's own flow map where it has one (``ref_scheme =
    "flow"``; the TD's :func:`~adaptive.adrc_blocks.td_flow`, exact in fhan's linear zone)
    and by RK4 in ``ref_substeps`` sub-steps in the steps where the flow reports itself
    inexact (the C loop branches, so only those steps pay for RK4) or always
    (``ref_scheme = "rk4"``).
``rk4``
    Everything by classical RK4 (ODE4) in ``substeps`` sub-steps per control step, enough for
    the current loops' poles (:func:`adaptive.motor.stable_substeps`): the earlier scheme, kept
    for checking (four times finer, it is the accuracy reference of the tests and benchmark).

A run is the step compiled to C together with a loop over steps (:mod:`adaptive.rollout`),
cached like the model and called ``chunk`` steps at a time; code outside the compiled chunk
(progress, later the online NN trainer) acts between chunks, and the C loop stops at the first
sample that leaves the divergence bounds. :meth:`ClosedLoop.run_batch` runs independent variants
on threads (the C loop runs without the GIL). :meth:`ClosedLoop.run` with ``compiled=False``
instead calls the step function once per step from Python: the readable reference, equal to
the compiled rollout to rounding.
"""

from __future__ import annotations

import ast
import contextlib
import functools
import hashlib
import json
import logging
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from codegen import cache
from codegen import validation as check

from .controllers.base import Controller
from .integrators import StiffBlock, etdrk4, rk4
from .plant import GimbalPlant
from .rollout import (
    BAD_SIGNAL,
    BAD_STATE,
    OK,
    CompiledRollout,
    driver_source,
    python_steps,
    rollout_sizes,
    split_constant_parts,
)

__all__ = ["LoopConfig", "ClosedLoop", "RolloutOutput", "ChunkSink", "DIVERGENCE_BOUNDS",
           "TIMING_MODES", "TIMING_LIMITS", "LOOP_CFLAGS", "SCHEMES", "REF_SCHEMES"]

log = logging.getLogger(__name__)
_HERE = Path(__file__).resolve().parent
_PROJECT = _HERE.parent
_TYPE_CHECKING = ("TYPE_CHECKING", "typing.TYPE_CHECKING")


def _module_file(name: str) -> Path | None:
    """The project file of module ``name`` (``None`` for a third-party or builtin one)."""
    base = _PROJECT.joinpath(*name.split("."))
    return next((f for f in (base.with_suffix(".py"), base / "__init__.py") if f.is_file()),
                None)


def _imported_names(path: Path) -> list[str]:
    """Modules ``path`` imports (also inside functions), ``from m import x`` giving ``m`` and
    ``m.x`` (a submodule or not); imports under ``if TYPE_CHECKING:`` run no code and are
    left out."""
    parts = path.relative_to(_PROJECT).with_suffix("").parts
    package = list(parts[:-1])
    names: list[str] = []
    todo: list[ast.AST] = [ast.parse(path.read_text(), str(path))]
    while todo:
        node = todo.pop()
        if isinstance(node, ast.If) and ast.unparse(node.test) in _TYPE_CHECKING:
            todo += node.orelse
            continue
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package[:len(package) - node.level + 1] if node.level else []
            mod = ".".join([*base, *([node.module] if node.module else [])])
            names += [mod, *(f"{mod}.{a.name}" for a in node.names)]
        todo += ast.iter_child_nodes(node)
    return names


def _source_closure(roots: Sequence[Path]) -> tuple[Path, ...]:
    """``roots`` and every project module they import, transitively, sorted."""
    seen: set[Path] = set()
    todo = list(roots)
    while todo:
        path = todo.pop()
        if path not in seen:
            seen.add(path)
            todo += [f for n in _imported_names(path) if (f := _module_file(n)) is not None]
    return tuple(sorted(seen))


@functools.cache
def loop_sources() -> tuple[Path, ...]:
    """Sources whose content defines the generated loop (part of its cache key): this module
    and every controller, with all project modules they import (e.g. the NN's
    ``casadi_mlp``), derived from the imports so that no file that generates loop code can be
    left out. Parsed on first use (``LOOP_SOURCES``): importing the module does not pay it."""
    return _source_closure([Path(__file__).resolve(),
                            *sorted((_HERE / "controllers").glob("*.py"))])


def __getattr__(name: str) -> Any:
    if name == "LOOP_SOURCES":
        return loop_sources()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

#: gcc flags for the loop (-O3: 5 % faster than -O2 in discrete mode, same compile time).
#: -fno-semantic-interposition lets gcc inline CasADi's generated
#: fmin/fmax/sign helpers and -fno-math-errno the square roots; -freciprocal-math turns the
#: repeated divisions by one gain (the TD's fhan) into one division and products;
#: -ffp-contract=off keeps products and sums rounded as the CasADi virtual machine rounds
#: them (no fused multiply-add), so the compiled loop equals the Python step loop. With
#: -march=native the CPU enters the cache key (codegen.cache.compiler_identity).
LOOP_CFLAGS = ("-O3", "-march=native", "-fno-semantic-interposition", "-fno-math-errno",
               "-freciprocal-math", "-ffp-contract=off", "-fPIC", "-shared")
#: Integration schemes (see the module docstring).
SCHEMES = ("etdrk4", "rk4")
#: How ``etdrk4`` advances the reference-driven controller states (LoopConfig.ref_scheme).
REF_SCHEMES = ("flow", "rk4")
#: A run stops when a signal leaves these bounds (or is not finite): name -> max |value|.
DIVERGENCE_BOUNDS = {"q": 2 * np.pi, "qd": 100.0, "z3": 1e6, "current": 1e3}
#: The timing modes of :class:`LoopConfig`.
TIMING_MODES = ("continuous", "discrete")
#: Allowed ranges of the :class:`LoopConfig` fields (``dt`` in (lo, hi] s, the counts in
#: [lo, hi]); scenario files are checked against the same numbers.
TIMING_LIMITS: dict[str, tuple[float, float]] = {
    "dt": (0.0, 0.1), "delay_steps": (0, 100), "substeps": (0, 1000), "chunk": (1, 100_000),
    "ref_substeps": (0, 1000)}
#: Run constants of the step, after the per-sample inputs.
CONSTANTS = ("p_true", "p_nom", "k_dist", "p_ctrl")
#: Run constants whose zero pattern may be compiled in (LoopConfig.structural_zeros); not
#: p_ctrl, which an online trainer changes during a run.
STRUCTURAL = ("p_true", "p_nom", "k_dist")
#: Which entries of the STRUCTURAL constants may be nonzero.
Pattern = tuple[tuple[bool, ...], ...]


@dataclass(frozen=True)
class LoopConfig:
    """Timing and integration of the closed loop."""

    dt: float
    """Control step [s] (the paper: 1e-3)."""
    mode: str
    """``"continuous"`` (reproduces the paper) or ``"discrete"`` (embedded target)."""
    delay_steps: int
    """Computation delay of the discrete mode [samples] (ignored in continuous mode)."""
    substeps: int
    """Integration steps per control step; 0 picks 1 (``etdrk4``) or the plant's stable RK4
    count (``rk4``)."""
    chunk: int = 500
    """Steps per compiled rollout call (between progress reports)."""
    scheme: str = "etdrk4"
    """``"etdrk4"`` (exponential RK4, fast) or ``"rk4"`` (classical RK4 on everything)."""
    ref_substeps: int = 0
    """``etdrk4``, continuous mode: RK4 sub-steps per control step of the reference-driven
    controller states (e.g. the TD), in every step (``ref_scheme = "rk4"``) or where their
    flow is not valid (``"flow"``); 0 picks 6 (8 and 16 change Example 1's MTE by < 4e-6
    deg, 4 by 4e-5 deg). Rounded up to a multiple of 2 ``substeps``."""
    ref_scheme: str = "flow"
    """``etdrk4``, continuous mode: ``"flow"`` advances the reference-driven controller states
    by the controller's own flow map when it has one (``reference_flow``: the ADRC's TD by
    :func:`adaptive.adrc_blocks.td_flow`, one step per half step), with the RK4 sub-steps only
    in the steps where the flow reports itself inexact (fhan saturated, i.e. transients);
    ``"rk4"``: always the RK4 sub-steps."""
    structural_zeros: bool = True
    """Compile which entries of ``p_true``, ``p_nom`` and ``k_dist`` are zero into the code
    (their values stay inputs; constants with other nonzeros get their own compiled loop,
    built on first use). False: one general loop for every value."""

    def __post_init__(self) -> None:
        lo, hi = TIMING_LIMITS["dt"]
        check.number(self.dt, "LoopConfig.dt", lo, hi, lo_open=True, unit="s")
        check.choice(self.mode, "LoopConfig.mode", TIMING_MODES)
        check.choice(self.scheme, "LoopConfig.scheme", SCHEMES)
        check.choice(self.ref_scheme, "LoopConfig.ref_scheme", REF_SCHEMES)
        for name in ("delay_steps", "substeps", "chunk", "ref_substeps"):
            lo, hi = TIMING_LIMITS[name]
            check.integer(getattr(self, name), f"LoopConfig.{name}", int(lo), int(hi))
        if not isinstance(self.structural_zeros, bool):
            raise ValueError(f"LoopConfig.structural_zeros = {self.structural_zeros!r} must be "
                             "true or false")


#: ``sink(start, signals)``: called once per chunk with the index of the chunk's first sample
#: and its signals (name -> (m, 2) array, read-only views of the run's output rows), in
#: order; the arrays are the sink's to keep (nothing writes to them again).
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
    hold_encoder : bool, optional
        ``noise`` ends with a hold flag per axis (1: the encoder is stuck, the controller
        reads the last reading before the flag was set; 0: the encoder), and the loop state
        ends with the last reading (:attr:`n_x` counts it).
    """

    def __init__(self, plant: GimbalPlant, controller: Controller, config: LoopConfig,
                 base_noise: bool = False, hold_encoder: bool = False) -> None:
        self.base_noise = base_noise
        self.hold_encoder = hold_encoder
        self.n_noise = (14 if base_noise else 2) + (2 if hold_encoder else 0)
        self.plant = plant
        self.controller = controller
        self.config = config
        etd = config.scheme == "etdrk4"
        self.n_sub = config.substeps or (1 if etd else plant.substeps(config.dt))
        self.delay = config.delay_steps if config.mode == "discrete" else 0
        self.n_x = (plant.n_states + len(controller.state_names) + 2 * self.delay
                    + (2 if hold_encoder else 0))
        s = self._symbols()
        _, sig_p = plant.rhs(s["X"][:plant.n_states], ca.SX.sym("tau", 2), s["base0"],
                             s["p_true"], s["k_dist"])
        self.signal_names = ("ref", "q", "qd", "qdd", "y", "tau_cmd",
                             *(k for k in sig_p if k != "qdd"), *controller.signal_names)
        #: controller states integrated on their own (etdrk4, continuous; see the module doc)
        self.reference_states: tuple[int, ...] = ()
        self.n_ref_sub = 0
        if etd and config.mode == "continuous":
            self.reference_states = self._reference_driven_states()
            per_half = -(-(config.ref_substeps or 6) // (2 * self.n_sub))
            self.n_ref_sub = 2 * self.n_sub * per_half if self.reference_states else 0
        #: the reference-driven states advance by the controller's flow (RK4 where invalid)
        self.uses_flow = bool(
            self.reference_states and config.ref_scheme == "flow"
            and tuple(getattr(controller, "reference_flow_states", ())) == self.reference_states)
        #: compiled rollouts by zero pattern of the run constants (None: general code)
        self._compiled: dict[Pattern | None, CompiledRollout | None] = {}

    # -- construction --------------------------------------------------------------------
    @functools.cached_property
    def step(self) -> ca.Function:
        """The control step as one CasADi function (see the module docstring), built on first
        use: a loop whose compiled rollout is cached runs without it."""
        return self._build_step()

    def _symbols(self) -> dict[str, ca.SX]:
        n_p = self.plant.p().size
        return {"X": ca.SX.sym("X", self.n_x), "ref0": ca.SX.sym("ref0", 2),
                "ref1": ca.SX.sym("ref1", 2), "base0": ca.SX.sym("base0", 12),
                "base1": ca.SX.sym("base1", 12), "noise": ca.SX.sym("noise", self.n_noise),
                "p_true": ca.SX.sym("p_true", n_p), "p_nom": ca.SX.sym("p_nom", n_p),
                "k_dist": ca.SX.sym("k_dist", self.plant.k_dist().size),
                "p_ctrl": ca.SX.sym("p_ctrl", len(self.controller.param_names))}

    def _reference_driven_states(self) -> tuple[int, ...]:
        """Controller states whose equations see neither the measurement nor other states.

        The largest set ``S`` with ``d xc[S]/dt`` a function of ``xc[S]``, the reference, the
        base motion and the run constants only (structural dependence, fixed point); the
        sampled states (held over the step, see :meth:`_sample`) are not among them.
        """
        s = self._symbols()
        n_c = len(self.controller.state_names)
        xc, y = ca.SX.sym("xc", n_c), ca.SX.sym("y", 2)
        xp = ca.SX.sym("xp", self.plant.n_states)
        xc_dot, _, _ = self.controller.rhs(xc, y, s["ref0"], s["base0"], s["p_nom"], s["p_ctrl"],
                                           **self._truth(xp, s["base0"], s))
        keep = set(range(n_c)) - set(getattr(self.controller, "sampled_states", ()))
        changed = True
        while changed:
            changed = False
            for i in sorted(keep):
                outside = [xc[j] for j in range(n_c) if j not in keep]
                if ca.depends_on(xc_dot[i], ca.vertcat(y, xp, *outside)):
                    keep.discard(i)
                    changed = True
        return tuple(sorted(keep))

    def _build_step(self) -> ca.Function:
        """The control step as one SX function (outputs sampled at the start of the step)."""
        s = self._symbols()
        parts = self._step_parts
        if parts is not None:
            # the C loop's branch, as a selection: the same parts, so the same values
            flow_fn, rk4_fn, core_fn = parts
            sx = list(s.values())
            flow, ok = flow_fn.call(sx)
            (fine,) = rk4_fn.call(sx)
            x_next, out = core_fn.call([*sx, ca.if_else(ok, flow, fine)])
        else:
            grid = self._reference_grid(s, "rk4")[0] if self.reference_states else None
            x_next, out = self._outputs(s, grid)
        return ca.Function("loop_step", list(s.values()), [x_next, out], list(s),
                           ["X_next", "out"], {"cse": True})

    def _outputs(self, s: dict[str, ca.SX], grid: list[ca.SX] | None) -> tuple[ca.SX, ca.SX]:
        """``(X_next, out)`` of the step (continuous mode: on the reference-driven states'
        ``grid``)."""
        plant, ctrl = self.plant, self.controller
        n_p, n_c = plant.n_states, len(ctrl.state_names)
        xp, xc = s["X"][:n_p], s["X"][n_p:n_p + n_c]
        y = self._reading(s, xp)
        truth = self._truth(xp, s["base0"], s)
        xc, sig_s = self._sample(xc, y, s, truth)
        s = {**s, "X": ca.vertcat(xp, xc, s["X"][n_p + n_c:])}
        if self.config.mode == "continuous":
            _, tau, sig_c = ctrl.rhs(xc, y, s["ref0"], self._seen(s, "base0"), s["p_nom"],
                                     s["p_ctrl"], **truth)
            x_next = self._continuous_step(s, grid)
        else:
            xc_next, tau_now, sig_c = ctrl.update(xc, y, s["ref0"], self._seen(s, "base0"),
                                                  s["p_nom"], s["p_ctrl"], **truth)
            buf = s["X"][n_p + n_c:n_p + n_c + 2 * self.delay]
            tau = buf[0:2] if self.delay else tau_now
            new_buf = ca.vertcat(buf[2:], tau_now) if self.delay else ca.SX(0, 1)
            x_next = ca.vertcat(self._plant_step(s, xp, tau), xc_next, new_buf)
        if self.hold_encoder:          # the reading held over this step is the next "last"
            x_next = ca.vertcat(x_next[:self.n_x - 2], y)
        _, sig_p = plant.rhs(xp, tau, s["base0"], s["p_true"], s["k_dist"])
        signals = {"ref": s["ref0"], "q": xp[0:2], "qd": xp[2:4], "y": y, "tau_cmd": tau,
                   **sig_p, **sig_c, **sig_s}
        return x_next, ca.vertcat(*(signals[n] for n in self.signal_names))

    def _reading(self, s: dict[str, ca.SX], xp: ca.SX) -> ca.SX:
        """What the controller reads from the encoders: their measurement, or with
        ``hold_encoder`` the held last reading on the axes whose hold flag is set."""
        y = self.plant.measure(xp, s["noise"][0:2])
        if not self.hold_encoder:
            return y
        flags, held = s["noise"][self.n_noise - 2:], s["X"][self.n_x - 2:]
        return ca.vertcat(*(ca.if_else(flags[j] > 0.5, held[j], y[j]) for j in range(2)))

    def _sample(self, xc: ca.SX, y: ca.SX, s: dict[str, ca.SX], truth: dict[str, Any]
                ) -> tuple[ca.SX, dict[str, ca.SX]]:
        """The controller's sampled states (e.g. a runtime-assurance monitor) updated at the
        step's start, with their signals; they are held over the step (their equations in
        :meth:`~adaptive.controllers.base.Controller.rhs` are zero). Controllers without
        ``sample`` have none."""
        sample = getattr(self.controller, "sample", None)
        if sample is None:
            return xc, {}
        xc_s, signals = sample(xc, y, s["ref0"], self._seen(s, "base0"), s["p_nom"],
                               s["p_ctrl"], **truth)
        return xc_s, signals

    @staticmethod
    def _at(s: dict[str, ca.SX], name: str, theta: float) -> ca.SX:
        """Reference or base motion linearly interpolated at ``theta`` within the step."""
        return s[f"{name}0"] + theta * (s[f"{name}1"] - s[f"{name}0"])

    def _seen(self, s: dict[str, ca.SX], base: ca.SX | str) -> ca.SX:
        """The base motion as the controller sees it (through the IMU with ``base_noise``)."""
        b = s[base] if isinstance(base, str) else base
        return b + s["noise"][2:14] if self.base_noise else b

    def _truth(self, xp: ca.SX, base: ca.SX, s: dict[str, ca.SX]) -> dict[str, Any]:
        """The plant's true ``q, qd, qdd`` for an oracle controller (``reads_truth``).

        The acceleration depends on the plant state only (the motor currents are states),
        not on the torque command being computed, so reading it closes no algebraic loop.
        """
        if not getattr(self.controller, "reads_truth", False):
            return {}
        _, sig = self.plant.rhs(xp, ca.SX.zeros(2), base, s["p_true"], s["k_dist"])
        return {"truth": {"q": xp[0:2], "qd": xp[2:4], "qdd": sig["qdd"]}}

    def _stiff_blocks(self, xp: ca.SX, tau: ca.SX) -> list[StiffBlock]:
        """The plant's stiff linear parts (none for a plant without ``stiff_blocks``)."""
        blocks = getattr(self.plant, "stiff_blocks", None)
        return list(blocks(xp, tau)) if blocks is not None else []

    def _plant_step(self, s: dict[str, ca.SX], xp: ca.SX, tau: ca.SX) -> ca.SX:
        """Discrete mode: the plant over one step under the held torque command ``tau``."""
        plant, dt = self.plant, self.config.dt

        def f(x: ca.SX, th: float) -> ca.SX:
            return plant.rhs(x, tau, self._at(s, "base", th), s["p_true"], s["k_dist"])[0]

        if self.config.scheme == "rk4":
            return rk4(f, xp, self.n_sub, h=dt)
        return etdrk4(f, xp, lambda x, th: self._stiff_blocks(x, tau), self.n_sub, dt)

    def _full_rhs(self, s: dict[str, ca.SX], xp: ca.SX, xc: ca.SX, th: float
                  ) -> tuple[ca.SX, ca.SX, ca.SX]:
        """Continuous mode: ``(xp_dot, xc_dot, tau)`` of plant and controller at ``theta``."""
        plant, ctrl = self.plant, self.controller
        y = self._reading(s, xp)
        base = self._at(s, "base", th)
        xc_dot, tau, _ = ctrl.rhs(xc, y, self._at(s, "ref", th), self._seen(s, base),
                                  s["p_nom"], s["p_ctrl"], **self._truth(xp, base, s))
        xp_dot, _ = plant.rhs(xp, tau, base, s["p_true"], s["k_dist"])
        return xp_dot, xc_dot, tau

    def _scatter(self, xr: ca.SX, xo: ca.SX) -> ca.SX:
        """The controller state from its reference-driven part ``xr`` and the rest ``xo``."""
        n_c = len(self.controller.state_names)
        entries: list[Any] = [0] * n_c
        rest = [k for k in range(n_c) if k not in self.reference_states]
        for r, k in enumerate(self.reference_states):
            entries[k] = xr[r]
        for r, k in enumerate(rest):
            entries[k] = xo[r]
        return ca.vertcat(*entries)

    def _reference_grid(self, s: dict[str, ca.SX], method: str) -> tuple[list[ca.SX], ca.SX]:
        """The reference-driven controller states on the half-step grid (ETDRK4's stage
        times ``theta = k / (2 n_sub)``), from the step's start, by ``"rk4"`` (sub-steps) or
        ``"flow"`` (the controller's :meth:`reference_flow`, one per half step); and 1 where
        the method vouches for the whole step (always for ``"rk4"``)."""
        n_p, dt = self.plant.n_states, self.config.dt
        n_half = 2 * self.n_sub
        values = [ca.vertcat(*(s["X"][n_p + k] for k in self.reference_states))]
        valid: list[ca.SX] = []
        zeros_p = ca.SX.zeros(n_p)
        zeros_o = ca.SX.zeros(len(self.controller.state_names) - len(self.reference_states))

        def f_ref(v: ca.SX, th: float) -> ca.SX:
            xc_dot = self._full_rhs(s, zeros_p, self._scatter(v, zeros_o), th)[1]
            return xc_dot[list(self.reference_states)]

        for k in range(n_half):
            if method == "flow":
                nxt, ok = self.controller.reference_flow(  # type: ignore[attr-defined]
                    values[-1], self._at(s, "ref", k / n_half),
                    self._at(s, "ref", (k + 1) / n_half), s["p_ctrl"], dt / n_half)
                values.append(nxt)
                valid.append(ok)
            else:
                values.append(rk4(f_ref, values[-1], self.n_ref_sub // n_half, k / n_half,
                                  1 / n_half, dt / n_half))
        return values, ca.mmin(ca.vertcat(*valid)) if valid else ca.SX(1)

    def _continuous_step(self, s: dict[str, ca.SX], grid: list[ca.SX] | None) -> ca.SX:
        """Continuous mode: plant and controller equations over one step (``grid``: the
        reference-driven states on the half-step grid, :meth:`_reference_grid`)."""
        n_p, n_c, dt = self.plant.n_states, len(self.controller.state_names), self.config.dt
        x = s["X"][:n_p + n_c] if self.hold_encoder else s["X"]
        if self.config.scheme == "rk4":
            return rk4(lambda z, th: ca.vertcat(*self._full_rhs(s, z[:n_p], z[n_p:], th)[:2]),
                       x, self.n_sub, h=dt)
        rest = [k for k in range(n_c) if k not in self.reference_states]
        n_half = 2 * self.n_sub
        grid = grid or [ca.SX(0, 1)] * (n_half + 1)

        def split(z: ca.SX, th: float) -> tuple[ca.SX, ca.SX, ca.SX]:
            return self._full_rhs(s, z[:n_p], self._scatter(grid[round(th * n_half)], z[n_p:]),
                                  th)

        def f(z: ca.SX, th: float) -> ca.SX:
            xp_dot, xc_dot, _ = split(z, th)
            return ca.vertcat(xp_dot, xc_dot[rest])

        z0 = ca.vertcat(x[:n_p], *(x[n_p + k] for k in rest))
        z1 = etdrk4(f, z0, lambda z, th: self._stiff_blocks(z[:n_p], split(z, th)[2]),
                    self.n_sub, dt)
        return ca.vertcat(z1[:n_p], self._scatter(grid[-1], z1[n_p:]))

    @functools.cached_property
    def _step_parts(self) -> tuple[ca.Function, ca.Function, ca.Function] | None:
        """With the ``flow`` reference scheme, :attr:`step` in three functions for the C loop,
        all on :attr:`step`'s inputs: ``loop_ref_flow`` (the reference-driven states by their
        flow: grid and validity), ``loop_ref_rk4`` (the same grid by RK4) and ``loop_step``
        (the step given the grid as its last input ``ref_grid``). The loop calls the RK4
        part only where the flow is not valid; otherwise None. Built once, on first use (by
        :attr:`step` or by a compile)."""
        if not self.uses_flow:
            return None
        s = self._symbols()
        names, sx = list(s), list(s.values())
        flow, ok = self._reference_grid(s, "flow")
        fine, _ = self._reference_grid(s, "rk4")
        grid_sym = ca.SX.sym("ref_grid", len(self.reference_states) * (len(flow) - 1))
        grid = [flow[0], *ca.vertsplit(grid_sym, len(self.reference_states))]
        x_next, out = self._outputs(s, grid)
        return (ca.Function("loop_ref_flow", sx, [ca.vertcat(*flow[1:]), ok], names,
                            ["ref_grid", "valid"], {"cse": True}),
                ca.Function("loop_ref_rk4", sx, [ca.vertcat(*fine[1:])], names, ["ref_grid"],
                            {"cse": True}),
                ca.Function("loop_step", [*sx, grid_sym], [x_next, out], [*names, "ref_grid"],
                            ["X_next", "out"], {"cse": True}))

    def initial_state(self, ref0: NDArray[np.float64],
                      q0: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """Plant at rest (at ``q0``), controller initialised from the first measurement."""
        xp = self.plant.initial_state(q0)
        xc = self.controller.initial_state(xp[:2], np.asarray(ref0, dtype=float))
        held = xp[:2] if self.hold_encoder else np.zeros(0)
        return np.concatenate([xp, xc, np.zeros(2 * self.delay), held])

    # -- compiled rollout --------------------------------------------------------------------
    def digest(self, pattern: Pattern | None = None) -> str:
        """Cache key of the compiled loop: sources, plant constants, controller structure,
        timing, scheme, the constants' zero pattern, compiler, flags and (for -march=native)
        the CPU; not the inputs (parameters, Eq. 7 coefficients, gains, weights)."""
        h = hashlib.sha256()
        for path in loop_sources():
            h.update(path.read_bytes())
        hw = self.plant.hardware
        timing = {k: v for k, v in asdict(self.config).items() if k != "chunk"}
        desc = {"model": self.plant.model.info.get("digest", self.plant.model.backend),
                "motors": [asdict(m) for m in hw.motors],
                "encoder_counts": hw.encoder.counts_per_rev, "quantize": self.plant.quantize,
                "end_stop": asdict(hw.end_stop), "for": self.plant.params.for_limits.tolist(),
                "controller": self.controller.name, "ctrl": self.controller.structure(),
                "loop": timing, "n_sub": self.n_sub, "n_ref_sub": self.n_ref_sub,
                "torque_limit": self.plant.torque_limits.tolist(), "base_noise": self.base_noise,
                **({"hold_encoder": True} if self.hold_encoder else {}),
                "zeros": None if pattern is None else [
                    np.packbits(np.array(m, dtype=bool)).tobytes().hex() for m in pattern],
                "compiler": cache.compiler_identity(LOOP_CFLAGS)}
        h.update(json.dumps(desc, sort_keys=True, default=str).encode())
        return h.hexdigest()[:16]

    def _bounds(self) -> NDArray[np.float64]:
        return np.repeat([DIVERGENCE_BOUNDS.get(n, np.inf) for n in self.signal_names], 2)

    def pattern(self, consts: Sequence[NDArray[np.float64]]) -> Pattern | None:
        """Zero pattern of the run constants ``(p_true, p_nom, k_dist)`` that the compiled loop
        is specialised to (None with ``structural_zeros = False``)."""
        if not self.config.structural_zeros:
            return None
        return tuple(tuple(bool(v) for v in np.asarray(c) != 0)
                     for c in consts[:len(STRUCTURAL)])

    def specialized_step(self, pattern: Pattern | None,
                         step: ca.Function | None = None) -> ca.Function:
        """:attr:`step` (or ``step``, a function with its inputs first) with the constants'
        entries outside ``pattern`` replaced by zero."""
        step = self.step if step is None else step
        if pattern is None:
            return step
        sx = step.sx_in()
        args = list(sx)
        for name, mask in zip(STRUCTURAL, pattern, strict=True):
            k = step.index_in(name)
            args[k] = ca.vertcat(*(sx[k][j] if nz else 0 for j, nz in enumerate(mask)))
        return ca.Function(step.name(), sx, step.call(args), step.name_in(), step.name_out(),
                           {"cse": True})

    def compiled_rollout(self, pattern: Pattern | None = None) -> CompiledRollout | None:
        """The compiled step and C rollout loop for constants with nonzeros only in
        ``pattern`` (built, compiled and cached on first use; an already compiled loop whose
        pattern covers it is reused); None without a working C compiler."""
        for have, roll in self._compiled.items():
            if have is None or (pattern is not None and all(
                    all(h or not p for h, p in zip(hm, pm, strict=True))
                    for hm, pm in zip(have, pattern, strict=True))):
                return roll

        def build(folder: Path) -> dict[str, Any]:
            parts = self._step_parts or (self.step,)
            consts_fn, *fns = split_constant_parts(
                *(self.specialized_step(pattern, f) for f in parts))
            step, ref_fns = fns[-1], fns[:-1]
            for fn in (consts_fn, *fns):
                fn.save(str(folder / f"{fn.name()}.casadi"))
            meta = cache.compile_c([consts_fn, *fns], folder, "loop", LOOP_CFLAGS,
                                   driver_source(step, consts_fn, *ref_fns))
            return {**meta, "sizes": rollout_sizes(consts_fn, step, ref_fns)}

        entry, built = cache.load_or_build(self.digest(pattern), build, kind="loops")
        roll = None
        if entry.manifest.get("compiled"):
            roll = CompiledRollout(entry.path("loop.so"), entry.manifest["sizes"],
                                   self._bounds())
        else:
            log.warning("no compiled loop in %s (%s); using the Python step loop", entry.folder,
                        entry.manifest.get("compiler_error", ""))
        log.info("loop %s from %s", "built" if built else "cached", entry.folder)
        self._compiled[pattern] = roll
        return roll

    # -- running -------------------------------------------------------------------------
    def run(self, x0: NDArray[np.float64], ref: NDArray[np.float64],
            base: NDArray[np.float64], noise: NDArray[np.float64], p_true: NDArray[np.float64],
            p_nom: NDArray[np.float64], k_dist: NDArray[np.float64],
            p_ctrl: NDArray[np.float64], compiled: bool = True,
            progress: Callable[[int, int], None] | None = None, *,
            sink: ChunkSink | None = None, sink_block: int | None = None,
            start_step: int = 0) -> RolloutOutput:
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
            Compiled rollout (default) or the Python step-by-step reference loop.
        progress : callable, optional
            Called as ``progress(done, total)`` between chunks.
        sink : callable, optional
            ``sink(start, signals)`` receives each chunk's samples as it is computed (index of
            its first sample, name -> (m, 2) arrays) instead of the run keeping them, so
            memory does not grow with the run (:data:`ChunkSink`).
        sink_block : int, optional
            Give ``sink`` blocks of at least this many samples (consecutive chunks as one
            view, no copy; the rest at the end or at a divergence, and the finished samples
            when an exception stops the run) instead of one call per chunk.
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
        self._check_shapes(ref, base, noise, "run")
        consts = self._constants(p_true, p_nom, k_dist, p_ctrl, "run")
        roll = self.compiled_rollout(self.pattern(consts)) if compiled else None
        chunk = self.config.chunk if roll is not None else 1
        return self._rollout(roll, x0, ref, base, noise, consts, chunk, progress, sink,
                             sink_block or 1, start_step)

    def _check_shapes(self, ref: NDArray[np.float64], base: NDArray[np.float64],
                      noise: NDArray[np.float64], where: str) -> None:
        """The per-sample inputs' shapes (the C loop reads their rows in place)."""
        n = noise.shape[0]
        if (ref.shape != (n + 1, 2) or base.shape != (n + 1, 12)
                or noise.shape != (n, self.n_noise)):
            raise ValueError(f"{where}: ref must be ({n + 1}, 2), base ({n + 1}, 12) and noise "
                             f"({n}, {self.n_noise}), got {ref.shape}, {base.shape} and "
                             f"{noise.shape}")

    def _constants(self, p_true: NDArray[np.float64], p_nom: NDArray[np.float64],
                   k_dist: NDArray[np.float64], p_ctrl: NDArray[np.float64], where: str
                   ) -> list[NDArray[np.float64]]:
        p_ctrl = np.asarray(p_ctrl, dtype=np.float64)
        n_ctrl = len(self.controller.param_names)
        if p_ctrl.shape != (n_ctrl,):
            raise ValueError(f"{where}: p_ctrl of {self.controller.name} must have shape "
                             f"({n_ctrl},) ({', '.join(self.controller.param_names)}), got "
                             f"{p_ctrl.shape}")
        return [np.ascontiguousarray(c, dtype=np.float64) for c in (p_true, p_nom, k_dist)] + [
            np.ascontiguousarray(p_ctrl)]

    def _rollout(self, roll: CompiledRollout | None, x0: NDArray[np.float64],
                 ref: NDArray[np.float64], base: NDArray[np.float64],
                 noise: NDArray[np.float64], consts: list[NDArray[np.float64]], chunk: int,
                 progress: Callable[[int, int], None] | None, sink: ChunkSink | None,
                 sink_block: int, start_step: int) -> RolloutOutput:
        """Chunks of the compiled C loop (``roll``) or of Python steps (``roll`` None)."""
        n = noise.shape[0]
        ref, base, noise = (np.ascontiguousarray(a, dtype=np.float64) for a in (ref, base, noise))
        out = np.empty((n, 2 * len(self.signal_names)))
        x = np.array(x0, dtype=np.float64)
        bound = roll.bind(consts) if roll is not None else None
        done, bad, given = 0, None, 0

        def give(upto: int) -> None:
            """Rows ``given .. upto`` to the sink, as views (rows of ``out`` are written
            once, so the sink may keep them)."""
            nonlocal given
            if sink is None or upto <= given:
                return
            block = out[given:upto]
            block.flags.writeable = False
            first, given = given, upto
            sink(start_step + first, {name: block[:, 2 * j:2 * j + 2]
                                      for j, name in enumerate(self.signal_names)})

        try:
            while done < n:
                m = min(chunk, n - done)
                if bound is not None:
                    st = bound(m, x, ref[done:], base[done:], noise[done:], out[done:])
                    kept, code = st.kept, st.code
                else:
                    st = python_steps(self.step, m, x, ref[done:], base[done:], noise[done:],
                                      consts, out[done:], self._bounds())
                    kept, code = st.kept, st.code
                if code == BAD_SIGNAL:
                    bad = self._first_divergence(out[done + kept:done + kept + 1],
                                                 np.zeros((0, 0)), done + kept)
                elif code == BAD_STATE:
                    bad = (done + kept, "loop state not finite")
                elif code != OK:
                    raise RuntimeError(f"compiled loop step failed at sample {done + kept}")
                done += kept
                if bad is not None:
                    break
                if done - given >= sink_block:
                    give(done)
                if progress is not None:
                    progress(done, n)
        except BaseException:
            with contextlib.suppress(Exception):      # the finished samples reach the sink
                give(done)
            raise
        give(done)
        status, message = "ok", ""
        if bad is not None:
            status = "diverged"
            message = (f"simulation diverged at t = {(start_step + bad[0]) * self.config.dt:.4f}"
                       f" s: {bad[1]}; kept the {bad[0]} samples before it")
            log.error(message)
        data = out[:done] if sink is None else out[:0]
        signals = {name: data[:, 2 * j:2 * j + 2] for j, name in enumerate(self.signal_names)}
        t = (start_step + np.arange(data.shape[0], dtype=np.float64)) * self.config.dt
        return RolloutOutput(t, signals, x, status, message, done)

    def run_batch(self, x0: NDArray[np.float64], ref: NDArray[np.float64],
                  base: NDArray[np.float64], noise: NDArray[np.float64],
                  p_true: NDArray[np.float64], p_nom: NDArray[np.float64],
                  k_dist: NDArray[np.float64], p_ctrl: NDArray[np.float64],
                  workers: int | None = None) -> list[RolloutOutput]:
        """Run ``N`` independent variants of :meth:`run` in one call, on ``workers`` threads.

        Each argument has the shape :meth:`run` takes (shared by all variants) or that shape
        with a leading axis of length ``N`` (one per variant): e.g. ``p_true`` of shape
        ``(N, 27)`` for a parameter sweep, ``p_ctrl`` of shape ``(N, n_ctrl)`` for a gain
        sweep, ``noise`` of shape ``(N, n, 2)`` for seeds. The compiled C loop runs without
        the GIL, so the variants use all ``workers`` cores (default: every CPU this process
        may run on). One compiled loop serves all variants (the union of their zero
        patterns), and the results equal single :meth:`run` calls with it.
        """
        args = {"x0": x0, "ref": ref, "base": base, "noise": noise, "p_true": p_true,
                "p_nom": p_nom, "k_dist": k_dist, "p_ctrl": p_ctrl}
        arrays = {k: np.asarray(v, dtype=np.float64) for k, v in args.items()}
        ndim = {k: (2 if k in ("ref", "base", "noise") else 1) for k in args}
        for k, a in arrays.items():
            if a.ndim not in (ndim[k], ndim[k] + 1):
                raise ValueError(f"run_batch: {k} must have {ndim[k]} or {ndim[k] + 1} "
                                 f"dimensions, got shape {a.shape}")
        stacked = [k for k, a in arrays.items() if a.ndim == ndim[k] + 1]
        counts = {k: arrays[k].shape[0] for k in stacked}
        if len(set(counts.values())) > 1:
            raise ValueError(f"run_batch: the stacked inputs have different variant counts "
                             f"{counts}")
        n_var = next(iter(counts.values()), 1)

        def variant(i: int) -> list[NDArray[np.float64]]:
            return [arrays[k][i] if k in counts else arrays[k] for k in args]

        consts = []
        for i in range(n_var):
            p_true_i, p_nom_i, k_dist_i, p_ctrl_i = variant(i)[4:]
            consts.append(self._constants(p_true_i, p_nom_i, k_dist_i, p_ctrl_i,
                                          f"run_batch: variant {i}"))
        union: Pattern | None = None
        if self.config.structural_zeros:
            nonzero = [np.any([c[j] != 0 for c in consts], axis=0) for j in range(len(STRUCTURAL))]
            union = tuple(tuple(bool(v) for v in m) for m in nonzero)
        roll = self.compiled_rollout(union)

        def one(i: int) -> RolloutOutput:
            x, r, b, noise_i = variant(i)[:4]
            m = noise_i.shape[0]
            self._check_shapes(r, b, noise_i, f"run_batch: variant {i}")
            chunk = max(m, 1) if roll is not None else 1
            return self._rollout(roll, x, r, b, noise_i, consts[i], chunk, None, None, 1, 0)

        if roll is None:
            return [one(i) for i in range(n_var)]
        workers = workers or len(os.sched_getaffinity(0))
        with ThreadPoolExecutor(max_workers=max(1, min(workers, n_var))) as pool:
            return list(pool.map(one, range(n_var)))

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
        if xs.size:
            rows = np.flatnonzero(~np.isfinite(xs).all(axis=1))
            if rows.size and (worst is None or offset + rows[0] + 1 < worst[0]):
                worst = (offset + rows[0] + 1, "loop state not finite")
        return worst
