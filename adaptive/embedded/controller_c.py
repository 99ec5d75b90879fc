"""One control step of a discrete controller as C99 sources, from its own CasADi functions.

The closed loop (:class:`adaptive.loop.ClosedLoop`, ``discrete`` timing) evaluates the
controller once per sample: the runtime-assurance monitor's ``sample`` (its decision at the
step's start; controllers without a monitor have none), then ``update`` (TD, ESO, WSEF, the
CTM on the nominal model, the estimator, the net, the saturation). :func:`controller_step`
composes the same two calls into one CasADi function

    x_next, out = gimbal_ctrl_eval(x, u, p, p_nom[, theta, theta_prev])

over the controller state ``x``, what it measures ``u = [encoder angles, reference, (the IMU's
base signals)]``, the tunable parameters ``p`` (``p_ctrl`` without the net's weights: gains,
monitor bounds, the weights' version), the nominal model ``p_nom`` (fixed on a gimbal: a
constant table in flash) and, for a controller with a net, its two weight sets (the acting
``theta`` and the previous ``theta_prev`` that a blend needs: the C wrapper passes pointers
to two weight slots, which are the double buffer of the weights,
:class:`WeightSlots`), with ``out = [torque command, the monitor's record]``. Nothing
in it is written by hand, so a change of a controller or of the monitor carries over to the
next export; the fal's constant powers become square roots
(:func:`~adaptive.embedded.powers.without_constant_powers`, equal to rounding).
:func:`write_sources` generates C from it with CasADi's code generator and wraps it in the
API of ``gimbal_ctrl.h`` (templates in ``templates/``): static work memory sized at compile
time, no allocation, a double-buffered parameter vector ``p`` and two weight slots.

The command the step returns is the one the loop puts into its computation delay: it reaches
the drives ``delay_steps`` samples later (the caller's timing; the export does not delay).
"""

from __future__ import annotations

import json
import math
import re
import string
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from ..base_motion import BASE_NAMES
from ..controllers.base import Controller, Timing
from .powers import without_constant_powers

__all__ = ["ControllerStep", "PRECISIONS", "WeightSlots", "build_export", "controller_step",
           "write_sources", "single_precision_source", "input_units", "output_units",
           "nominal_names"]

#: ``--precision`` -> the C type of ``gimbal_real``.
PRECISIONS = {"double": "double", "single": "float"}
_TEMPLATES = Path(__file__).resolve().parent / "templates"
_AXES = ("az", "el")
#: Names of the two entries of the monitor's record signals (MONITOR_SIGNALS); other signals
#: are per axis.
_COMPONENTS = {"rta_gate": ("authority", "blend"), "rta_trip": ("code", "value"),
               "rta_bound": ("bound", "trips")}
_BASE_UNITS = ("rad",) * 3 + ("rad/s",) * 3 + ("rad/s^2",) * 3 + ("m/s^2",) * 3
_OUTPUT_UNITS = {"tau_az": "N m", "tau_el": "N m", "rta_gate_authority": "1",
                 "rta_gate_blend": "1", "rta_trip_code": "code", "rta_trip_value": "SI",
                 "rta_bound_bound": "SI", "rta_bound_trips": "count"}
#: The libm functions the generated step may call (the CTM's trigonometry; pow only for a
#: fal exponent that is no multiple of 1/4; tanh/exp for a net's activation; fmin/fmax/fabs/
#: sqrt of the saturations, norms and the fal's roots).
MATH_FUNCTIONS = ("sin", "cos", "tanh", "pow", "sqrt", "fabs", "fmin", "fmax", "floor",
                  "exp")


@dataclass(frozen=True)
class WeightSlots:
    """Where a net's weights sit in the export: what ``gimbal_ctrl_install_weights`` writes
    and what its guard reads (indices into ``p`` and into the controller state)."""

    theta: NDArray[np.float64]
    """The exported net (``theta`` and ``theta_prev`` of the configuration, equal)."""
    version_param: int
    """Index of ``weights_version`` in ``p`` (an install counts it up)."""
    rollback_param: int
    """Index of ``rta_rollback_s`` in ``p`` (an install sets it, as ``install_weights``)."""
    rollback_s: float
    """The ``rta_rollback_s`` of a revertible install (0 for one that is not) [s]."""
    blend_state: int
    """Index of ``rta_blend`` in the state (the new net's weight in the term)."""
    version_state: int
    """Index of ``rta_version`` in the state (the version the step last saw)."""
    age_state: int
    """Index of ``rta_age_s`` in the state (time since the weights arrived)."""


@dataclass(frozen=True)
class ControllerStep:
    """The controller's sample as CasADi functions, with the names of every vector entry."""

    controller: str
    """Controller name (``adrc``, ``nn_adrc``, ``ctm_adrc``)."""
    step: ca.Function
    """``gimbal_ctrl_eval(x, u, p, p_nom[, theta, theta_prev]) -> (x_next, out)`` (module
    docstring)."""
    init: ca.Function
    """``gimbal_ctrl_x0(u) -> x0``: the controller's initial state from the first inputs."""
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    param_names: tuple[str, ...]
    """Names of ``p``: the controller's parameters without the net's weights."""
    defaults: NDArray[np.float64]
    """``p`` of the configuration (``controller.params()`` without the weights)."""
    nominal: NDArray[np.float64]
    """``p_nom``: the nominal model's parameters (a constant of the export)."""
    dt: float
    """Sampling step [s]."""
    delay_steps: int
    """Samples between a command and the drives in the simulated loop."""
    record_signals: tuple[str, ...]
    """The loop signals after the command in ``out`` (the monitor's record), in order."""
    weights: WeightSlots | None = None
    """The net's weight slots (None: a controller without a net)."""

    def parameter_inputs(self, p: NDArray[np.float64] | None = None
                         ) -> tuple[NDArray[np.float64], ...]:
        """The step's inputs after ``x, u`` for ``p`` (default :attr:`defaults`): ``p``,
        ``p_nom`` and (a net) the exported weights as ``theta`` and ``theta_prev``."""
        p = self.defaults if p is None else p
        nets = (self.weights.theta,) * 2 if self.weights is not None else ()
        return (p, self.nominal, *nets)

    @property
    def reads_base(self) -> bool:
        """The step reads the IMU's base signals (the CTM is fed the base motion)."""
        return len(self.input_names) > 4


def _signal_fields(name: str) -> tuple[str, str]:
    """Field names of the two entries of loop signal ``name``."""
    parts = _COMPONENTS.get(name, _AXES)
    return (f"{name}_{parts[0]}", f"{name}_{parts[1]}")


def input_units(step: ControllerStep) -> tuple[str, ...]:
    """Unit of each input, in :attr:`ControllerStep.input_names` order."""
    return ("rad",) * 4 + (_BASE_UNITS if step.reads_base else ())


def output_units(step: ControllerStep) -> tuple[str, ...]:
    """Unit of each output, in :attr:`ControllerStep.output_names` order."""
    return tuple(_OUTPUT_UNITS.get(n, "SI") for n in step.output_names)


def controller_step(controller: Controller, p_nom: NDArray[np.float64], timing: Timing,
                    p_ctrl: NDArray[np.float64] | None = None) -> ControllerStep:
    """The discrete controller's sample as one CasADi function (module docstring).

    Parameters
    ----------
    controller : Controller
        A controller of a ``discrete`` loop that reads only what a gimbal measures.
    p_nom : ndarray, shape (27,)
        The controller's nominal model parameters (the CTM's), a constant of the export.
    timing : Timing
        The loop timing the controller was built for (``discrete``).
    p_ctrl : ndarray, optional
        Controller parameter vector of the configuration (default ``controller.params()``).

    Raises
    ------
    ValueError
        For a continuous-mode timing, a controller that reads the plant's true motion, or
        parameters with a blend of two nets in progress.
    """
    if timing.mode != "discrete":
        raise ValueError(f"export of {controller.name}: the timing mode is {timing.mode!r}; "
                         "only a discrete (sampled) controller can be exported")
    if getattr(controller, "reads_truth", False):
        raise ValueError(f"export of {controller.name}: it reads the plant's true motion (an "
                         "oracle), which no gimbal measures")
    n_x = len(controller.state_names)
    p_nom = np.asarray(p_nom, dtype=float)
    p_ctrl = controller.params() if p_ctrl is None else np.asarray(p_ctrl, dtype=float)
    theta_at = _theta_block(controller)
    x = ca.SX.sym("x", n_x)
    y, ref, base = ca.SX.sym("y", 2), ca.SX.sym("ref", 2), ca.SX.sym("base", 12)
    pn = ca.SX.sym("p_nom", p_nom.size)
    if theta_at is None:
        pc = p = ca.SX.sym("p", p_ctrl.size)
        nets: list[ca.SX] = []
        kept = np.arange(p_ctrl.size)
    else:                   # p_ctrl = [p[:k], theta, theta_prev, p[k:]]
        k, n = theta_at
        p = ca.SX.sym("p", p_ctrl.size - 2 * n)
        nets = [ca.SX.sym("theta", n), ca.SX.sym("theta_prev", n)]
        pc = ca.vertcat(p[:k], *nets, p[k:])
        kept = np.r_[0:k, k + 2 * n:p_ctrl.size]
    sample = getattr(controller, "sample", None)      # as ClosedLoop._sample, then update
    xs, record = sample(x, y, ref, base, pn, pc) if sample is not None else (x, {})
    x_next, tau, _ = controller.update(xs, y, ref, base, pn, pc)
    out = ca.vertcat(tau, *record.values())
    reads_base = bool(ca.depends_on(ca.vertcat(x_next, out), base))
    if not reads_base:
        x_next, out = ca.substitute([x_next, out], [base], [ca.SX.zeros(12)])
    u = ca.vertcat(y, ref, base) if reads_base else ca.vertcat(y, ref)
    step = without_constant_powers(ca.Function(
        "gimbal_ctrl_eval", [x, u, p, pn, *nets], [x_next, out],
        ["x", "u", "p", "p_nom", *(["theta", "theta_prev"] if nets else [])],
        ["x_next", "out"], {"cse": True}))
    inputs = (*(f"enc_{a}" for a in _AXES), *(f"ref_{a}" for a in _AXES),
              *((f"imu_{b}" for b in BASE_NAMES) if reads_base else ()))
    outputs = (*(f"tau_{a}" for a in _AXES), *(f for k in record for f in _signal_fields(k)))
    names = tuple(controller.param_names[i] for i in kept)
    return ControllerStep(
        controller.name, step, _initial_state_function(controller, u.numel()),
        tuple(controller.state_names), inputs, outputs, names, p_ctrl[kept], p_nom,
        float(timing.dt), int(timing.delay_steps), tuple(record),
        None if theta_at is None else _weight_slots(controller, p_ctrl, theta_at, names))


def _theta_block(controller: Controller) -> tuple[int, int] | None:
    """Start and length of ``theta`` in ``p_ctrl`` (``theta_prev`` right after it), or None
    for a controller without a net."""
    names = controller.param_names
    if "theta0" not in names:
        return None
    k = names.index("theta0")
    n = sum(1 for m in names if re.fullmatch(r"theta\d+", m))
    expected = (*(f"theta{i}" for i in range(n)), *(f"theta_prev{i}" for i in range(n)))
    if names[k:k + 2 * n] != expected:
        raise ValueError(f"export of {controller.name}: theta and theta_prev are not two "
                         "adjacent blocks of its parameter vector")
    return k, n


def _weight_slots(controller: Controller, p_ctrl: NDArray[np.float64],
                  theta_at: tuple[int, int], names: tuple[str, ...]) -> WeightSlots:
    """The :class:`WeightSlots` of a controller with a net (``install_weights`` and the
    monitor's blend states)."""
    k, n = theta_at
    theta, previous = p_ctrl[k:k + n], p_ctrl[k + n:k + 2 * n]
    if not np.array_equal(theta, previous):
        raise ValueError(f"export of {controller.name}: its parameters hold a blend of two "
                         "nets in progress (theta != theta_prev); export one net")
    rollback = float(cast(Any, controller).install_weights(p_ctrl, theta, True)[
        controller.param_names.index("rta_rollback_s")])
    state = controller.state_names
    return WeightSlots(theta.copy(), names.index("weights_version"),
                       names.index("rta_rollback_s"), rollback, state.index("rta_blend"),
                       state.index("rta_version"), state.index("rta_age_s"))


def _initial_state_function(controller: Controller, n_u: int) -> ca.Function:
    """``controller.initial_state(y0, ref0)`` as a CasADi function of the first inputs.

    The controllers start their states at copies of the first measurement and reference
    (an affine map): the map is read off at the unit vectors and checked at a second point.
    """
    def x0(y0: NDArray[np.float64], r0: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.asarray(controller.initial_state(y0, r0), dtype=float)

    z = np.zeros(2)
    c = x0(z, z)
    cols = [x0(e, z) - c for e in np.eye(2)] + [x0(z, e) - c for e in np.eye(2)]
    gain = np.column_stack(cols)
    probe_y, probe_r = np.array([0.3, -0.7]), np.array([-0.2, 0.45])
    if not np.allclose(x0(probe_y, probe_r), c + gain @ np.r_[probe_y, probe_r],
                       rtol=1e-12, atol=1e-12):
        raise ValueError(f"export of {controller.name}: its initial state is not an affine "
                         "function of the first measurement and reference")
    u = ca.SX.sym("u", n_u)
    return ca.Function("gimbal_ctrl_x0", [u], [ca.DM(c) + ca.DM(gain) @ u[0:4]], ["u"],
                       ["x0"])


# -- C sources ---------------------------------------------------------------------------
_FLOAT_LITERAL = re.compile(r"(?<![\w.])(\d+\.\d*(?:[eE][+-]?\d+)?|\d+[eE][+-]?\d+)(?![\w.])")
_MATH_CALL = re.compile(r"\b(" + "|".join(MATH_FUNCTIONS) + r")\(")


def single_precision_source(source: str) -> str:
    """Generated C in single precision throughout: CasADi's ``casadi_real = float`` keeps
    double literals and libm calls (every operation with them promoted to double); here the
    literals get an ``f`` suffix and the calls their ``f`` variants (``sinf`` ...)."""
    source = _FLOAT_LITERAL.sub(r"\1f", source)
    return _MATH_CALL.sub(r"\1f(", source)


def _c_number(v: float, precision: str) -> str:
    if math.isinf(v):
        return "INFINITY" if v > 0 else "-INFINITY"
    if math.isnan(v):
        raise ValueError("export: a parameter is NaN")
    text = repr(float(v))
    return f"{text}f" if precision == "single" else text


def _fields(names: Sequence[str], units: Sequence[str]) -> str:
    return "\n".join(f"    gimbal_real {n};  /* [{u}] */" for n, u in zip(names, units,
                                                                         strict=True))


def _table(values: Sequence[float], names: Sequence[str], precision: str) -> str:
    return "\n".join(f"    {_c_number(v, precision)},  /* {k}: {n} */"
                     for k, (v, n) in enumerate(zip(values, names, strict=True)))


def nominal_names(step: ControllerStep) -> tuple[str, ...]:
    """Names of the entries of ``p_nom`` (the project's parameter-vector order)."""
    return tuple(f"p_nom{k}" for k in range(step.nominal.size))


def _weight_indices(slots: WeightSlots, precision: str) -> str:
    """The ``#define``s the weight calls of ``gimbal_ctrl.c`` read."""
    return "\n".join((
        "/* Entries of p and of the state the weight calls read and write. */",
        f"#define GIMBAL_P_VERSION {slots.version_param}",
        f"#define GIMBAL_P_ROLLBACK {slots.rollback_param}",
        f"#define GIMBAL_X_BLEND {slots.blend_state}",
        f"#define GIMBAL_X_VERSION {slots.version_state}",
        f"#define GIMBAL_X_AGE {slots.age_state}",
        "/* rta_rollback_s of a revertible install [s]. */",
        f"#define GIMBAL_ROLLBACK_S {_c_number(slots.rollback_s, precision)}"))


def _render(name: str, **values: Any) -> str:
    return string.Template((_TEMPLATES / f"{name}.in").read_text()).substitute(
        {k: str(v) for k, v in values.items()})


def write_sources(step: ControllerStep, folder: Path, precision: str,
                  init_inputs: NDArray[np.float64], description: str,
                  tolerance: float) -> list[Path]:
    """Write the C export of ``step`` into ``folder`` (created if needed).

    Parameters
    ----------
    step : ControllerStep
    folder : Path
    precision : str
        ``"double"`` or ``"single"`` (:data:`PRECISIONS`).
    init_inputs : ndarray, shape (n_in,)
        The inputs ``check.c`` initialises the state from (the simulation's start).
    description : str
        One line naming the scenario and controller (into the sources' headers).
    tolerance : float
        Largest relative replay error ``make check`` accepts.

    Returns
    -------
    list of Path
        The files written.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision = {precision!r}; allowed: {sorted(PRECISIONS)}")
    folder.mkdir(parents=True, exist_ok=True)
    gen = ca.CodeGenerator("gimbal_ctrl_eval.c", {
        "with_header": True, "casadi_real": PRECISIONS[precision], "casadi_int": "int",
        "main": False, "mex": False, "with_mem": False, "verbose": False})
    gen.add(step.step)
    gen.add(step.init)
    gen.generate(f"{folder}/")
    generated = folder / "gimbal_ctrl_eval.c"
    if precision == "single":
        generated.write_text(single_precision_source(generated.read_text()))
    sizes = [max(f.sz_arg() for f in (step.step, step.init)),
             max(f.sz_res() for f in (step.step, step.init)),
             max(f.sz_iw() for f in (step.step, step.init)),
             max(f.sz_w() for f in (step.step, step.init))]
    n_in, n_out = len(step.input_names), len(step.output_names)
    slots = step.weights
    n_theta = 0 if slots is None else slots.theta.size
    common = {"DESCRIPTION": description, "PRECISION": precision,
              "REAL": PRECISIONS[precision], "N_STATE": len(step.state_names),
              "N_PARAMS": len(step.param_names), "N_NOMINAL": step.nominal.size,
              "N_THETA": n_theta, "N_IN": n_in, "N_OUT": n_out,
              **{f"SZ_{k}": max(1, v) for k, v in zip(("ARG", "RES", "IW", "W"), sizes,
                                                      strict=True)},
              "CASADI_SIZES": ", ".join(str(v) for v in sizes),
              "DT": repr(step.dt), "DELAY": step.delay_steps, "TOLERANCE": repr(tolerance)}
    files = {
        "gimbal_ctrl.h": _render(
            "gimbal_ctrl.h", **common,
            INPUT_FIELDS=_fields(step.input_names, input_units(step)),
            OUTPUT_FIELDS=_fields(step.output_names, output_units(step))),
        "gimbal_ctrl.c": _render(
            "gimbal_ctrl.c", **common,
            DEFAULT_PARAMS=_table(step.defaults.tolist(), step.param_names, precision),
            NOMINAL_PARAMS=_table(step.nominal.tolist(), nominal_names(step), precision),
            DEFAULT_THETA="" if slots is None else _table(
                slots.theta.tolist(), [f"theta{k}" for k in range(n_theta)], precision),
            WEIGHT_INDICES="" if slots is None else _weight_indices(slots, precision)),
        "main.c": _render("main.c", **common),
        "check.c": _render("check.c", **common, INIT_INPUTS=",\n    ".join(
            _c_number(v, "double") for v in init_inputs)),
        "Makefile": _render("Makefile", **common, WARN_SINGLE=(
            " -Wdouble-promotion" if precision == "single" else "")),
        "layout.json": json.dumps({
            "controller": step.controller, "precision": precision, "dt_s": step.dt,
            "delay_steps": step.delay_steps, "inputs": list(step.input_names),
            "input_units": list(input_units(step)), "outputs": list(step.output_names),
            "output_units": list(output_units(step)), "state": list(step.state_names),
            "params": list(step.param_names), "nominal": list(nominal_names(step)),
            "n_theta": n_theta,
            "work": dict(zip(("arg", "res", "iw", "w"), sizes, strict=True))}, indent=1) + "\n",
    }
    for name, text in files.items():
        (folder / name).write_text(text)
    return [generated, folder / "gimbal_ctrl_eval.h", *(folder / n for n in files)]


def build_export(folder: Path, target: str = "all", jobs: int = 1) -> str:
    """``make -C folder target``; the compiler's output, or a RuntimeError with it."""
    proc = subprocess.run(["make", "-s", "-j", str(jobs), "-C", str(folder), target],
                          capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"make -C {folder} {target} failed:\n{proc.stdout}{proc.stderr}")
    return proc.stdout
