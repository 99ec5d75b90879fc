"""One control step of a discrete controller as C99 sources, from its own CasADi functions.

The closed loop (:class:`adaptive.loop.ClosedLoop`, ``discrete`` timing) evaluates the
controller once per sample: the runtime-assurance monitor's ``sample`` (its decision at the
step's start; controllers without a monitor have none), then ``update`` (TD, ESO, WSEF, the
CTM on the nominal model, the estimator, the net, the saturation). :func:`controller_step`
composes the same two calls into one CasADi function

    x_next, out = gimbal_ctrl_eval(x, u, p)

over the controller state ``x``, what it measures ``u = [encoder angles, reference, (the IMU's
base signals)]`` and the parameter buffer ``p = [p_ctrl, p_nom]`` (gains, weights, monitor
bounds, the nominal model), with ``out = [torque command, the monitor's record]``. Nothing
in it is written by hand, so a change of a controller or of the monitor carries over to the
next export; the fal's constant powers become square roots
(:func:`~adaptive.embedded.powers.without_constant_powers`, equal to rounding).
:func:`write_sources` generates C from it with CasADi's code generator and wraps it in the
API of ``gimbal_ctrl.h`` (templates in ``templates/``): static work memory sized at compile
time, no allocation, a double-buffered parameter vector.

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
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from ..base_motion import BASE_NAMES
from ..controllers.base import Controller, Timing
from .powers import without_constant_powers

__all__ = ["ControllerStep", "PRECISIONS", "build_export", "controller_step", "write_sources",
           "single_precision_source", "input_units", "output_units"]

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
class ControllerStep:
    """The controller's sample as CasADi functions, with the names of every vector entry."""

    controller: str
    """Controller name (``adrc``, ``nn_adrc``, ``ctm_adrc``)."""
    step: ca.Function
    """``gimbal_ctrl_eval(x, u, p) -> (x_next, out)`` (module docstring)."""
    init: ca.Function
    """``gimbal_ctrl_x0(u) -> x0``: the controller's initial state from the first inputs."""
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    param_names: tuple[str, ...]
    defaults: NDArray[np.float64]
    """The parameter buffer of the configuration: ``controller.params()`` then ``p_nom``."""
    dt: float
    """Sampling step [s]."""
    delay_steps: int
    """Samples between a command and the drives in the simulated loop."""
    record_signals: tuple[str, ...]
    """The loop signals after the command in ``out`` (the monitor's record), in order."""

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
        The controller's nominal model parameters (the CTM's), default part of ``p``.
    timing : Timing
        The loop timing the controller was built for (``discrete``).
    p_ctrl : ndarray, optional
        Controller parameter vector of the default buffer (default ``controller.params()``).

    Raises
    ------
    ValueError
        For a continuous-mode timing or a controller that reads the plant's true motion.
    """
    if timing.mode != "discrete":
        raise ValueError(f"export of {controller.name}: the timing mode is {timing.mode!r}; "
                         "only a discrete (sampled) controller can be exported")
    if getattr(controller, "reads_truth", False):
        raise ValueError(f"export of {controller.name}: it reads the plant's true motion (an "
                         "oracle), which no gimbal measures")
    n_x, n_c = len(controller.state_names), len(controller.param_names)
    p_nom = np.asarray(p_nom, dtype=float)
    x = ca.SX.sym("x", n_x)
    y, ref, base = ca.SX.sym("y", 2), ca.SX.sym("ref", 2), ca.SX.sym("base", 12)
    p = ca.SX.sym("p", n_c + p_nom.size)
    pc, pn = p[:n_c], p[n_c:]
    sample = getattr(controller, "sample", None)      # as ClosedLoop._sample, then update
    xs, record = sample(x, y, ref, base, pn, pc) if sample is not None else (x, {})
    x_next, tau, _ = controller.update(xs, y, ref, base, pn, pc)
    out = ca.vertcat(tau, *record.values())
    reads_base = bool(ca.depends_on(ca.vertcat(x_next, out), base))
    if not reads_base:
        x_next, out = ca.substitute([x_next, out], [base], [ca.SX.zeros(12)])
    u = ca.vertcat(y, ref, base) if reads_base else ca.vertcat(y, ref)
    step = without_constant_powers(ca.Function(
        "gimbal_ctrl_eval", [x, u, p], [x_next, out], ["x", "u", "p"], ["x_next", "out"],
        {"cse": True}))
    inputs = (*(f"enc_{a}" for a in _AXES), *(f"ref_{a}" for a in _AXES),
              *((f"imu_{b}" for b in BASE_NAMES) if reads_base else ()))
    outputs = (*(f"tau_{a}" for a in _AXES), *(f for k in record for f in _signal_fields(k)))
    p_ctrl = controller.params() if p_ctrl is None else np.asarray(p_ctrl, dtype=float)
    return ControllerStep(
        controller.name, step, _initial_state_function(controller, u.numel()),
        tuple(controller.state_names), inputs, outputs,
        (*controller.param_names, *(f"p_nom{k}" for k in range(p_nom.size))),
        np.concatenate([p_ctrl, p_nom]), float(timing.dt),
        int(timing.delay_steps), tuple(record))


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
    common = {"DESCRIPTION": description, "PRECISION": precision,
              "REAL": PRECISIONS[precision], "N_STATE": len(step.state_names),
              "N_PARAMS": len(step.param_names), "N_IN": n_in, "N_OUT": n_out,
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
            DEFAULT_PARAMS=_table(step.defaults.tolist(), step.param_names, precision)),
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
            "params": list(step.param_names),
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
