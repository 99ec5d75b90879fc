"""The compiled rollout: a C loop over the generated control step, called by ctypes.

``loop_run`` first evaluates ``loop_consts``: the parts of the step that depend on the run
constants alone (products of gains, ``delta^(1 - alpha)`` of fal, ..., found by
``casadi.extract_parametric``), once per call instead of once per step. It then steps the
generated ``loop_step`` (the step with those parts as an extra input) ``n`` times, reading
the reference, base
motion and noise rows in place (the start and end samples of step ``k`` are rows ``k`` and
``k + 1`` of the same arrays, so nothing is copied or repeated), writing one output row per
step and checking each row against the divergence bounds as it goes: a run stops at the
first bad sample, in C. ctypes releases the GIL for the call, so runs of independent
variants proceed in parallel on threads (:meth:`CompiledRollout.__call__` is thread-safe:
every call gets its own work arrays).
"""

from __future__ import annotations

import ctypes
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np
from numpy.typing import NDArray

__all__ = ["split_constant_parts", "driver_source", "rollout_sizes", "CompiledRollout",
           "BoundRollout", "RunStatus", "STEP_INPUTS", "python_steps"]

#: The step's inputs before its run constants, with their per-sample widths.
STEP_INPUTS = ("X", "ref0", "ref1", "base0", "base1", "noise")
_INT_P = ctypes.POINTER(ctypes.c_longlong)

#: ``status`` codes of ``loop_run``
OK, BAD_SIGNAL, BAD_STATE, STEP_FAILED = 0, 1, 2, 3


def split_constant_parts(*functions: ca.Function) -> tuple[ca.Function, ...]:
    """``functions`` (each with the step's inputs first, :data:`STEP_INPUTS` then the run
    constants, maybe followed by its own) as ``(loop_consts, *functions')``: the parts of all
    of them that depend only on the run constants, and each function taking those as the
    input ``hoisted`` after the run constants (before its own extra inputs).
    ``f'(..., consts, loop_consts(consts), extra)`` equals ``f(..., consts, extra)``."""
    first = functions[0]
    n_base = first.n_in()
    sx = first.sx_in()
    consts = sx[len(STEP_INPUTS):]
    extras = [f.sx_in()[n_base:] for f in functions]
    outs = [f.call([*sx, *extra]) for f, extra in zip(functions, extras, strict=True)]
    sizes = [o.numel() for group in outs for o in group]
    flat, symbols, parts = ca.extract_parametric(
        ca.vertcat(*(ca.vec(o) for group in outs for o in group)), ca.vertcat(*consts))
    hoisted = ca.vertcat(*symbols) if symbols else ca.SX(0, 1)
    const_fn = ca.Function("loop_consts", consts, [ca.vertcat(*parts) if parts else ca.SX(0, 1)],
                           first.name_in()[len(STEP_INPUTS):], ["hoisted"], {"cse": True})
    pieces = iter(ca.vertsplit(flat, list(np.cumsum([0, *sizes]))))
    split = []
    for f, extra, group in zip(functions, extras, outs, strict=True):
        res = [ca.reshape(next(pieces), o.shape) for o in group]
        split.append(ca.Function(f.name(), [*sx, hoisted, *extra], res,
                                 [*first.name_in(), "hoisted", *f.name_in()[n_base:]],
                                 f.name_out(), {"cse": True}))
    return (const_fn, *split)


def driver_source(step: ca.Function, consts: ca.Function,
                  ref_flow: ca.Function | None = None, ref_rk4: ca.Function | None = None
                  ) -> str:
    """C source of ``loop_run`` for the generated ``loop_step`` and ``loop_consts``
    (:func:`split_constant_parts`); with ``loop_ref_flow`` and ``loop_ref_rk4`` (the
    reference-driven states' grid by their flow and its validity, and by RK4), each step
    first computes the grid by the flow, by RK4 only where the flow is not valid, and
    passes it to ``loop_step`` as its last input."""
    fns = [f for f in (step, consts, ref_flow, ref_rk4) if f is not None]
    z = rollout_sizes(consts, step)
    n_x, n_out, n_ref, n_base, n_noise, n_const = (
        z[k] for k in ("n_x", "n_out", "n_ref", "n_base", "n_noise", "n_const"))
    n_hoist = max(consts.nnz_out(0), 1)
    k_hoist = len(STEP_INPUTS) + n_const
    declare = "".join(f"int {f.name()}(const double** arg, double** res, casadi_int* iw, "
                      "double* w, int mem);\n" for f in fns)
    grid, grid_setup = "", ""
    if ref_flow is not None and ref_rk4 is not None:
        grid_setup = (f"  double grid[{ref_flow.nnz_out(0)}], valid = 0;\n"
                      f"  arg[{k_hoist + 1}] = grid;\n")
        grid = f"""    res[0] = grid;
    res[1] = &valid;
    if (loop_ref_flow(arg, res, iw, w, 0)) {{ *status = {STEP_FAILED}; return k; }}
    if (valid == 0.0 && loop_ref_rk4(arg, res, iw, w, 0)) {{
      *status = {STEP_FAILED}; return k;
    }}
"""
    return f"""/* Rollout loop over the generated closed-loop step (see adaptive/rollout.py). */
#include <math.h>
#include <string.h>
typedef long long int casadi_int;
{declare}
/* Steps x (updated in place) n times; returns the number of good output rows. */
casadi_int loop_run(casadi_int n, double* x, const double* ref, const double* base,
                    const double* noise, const double** consts, double* out,
                    const double* bound, double* x_next, casadi_int* iw, double* w,
                    casadi_int* status) {{
  const double* arg[{max(max(f.sz_arg() for f in fns), 1)}] = {{0}};
  double* res[{max(max(f.sz_res() for f in fns), 2)}] = {{0}};
  double hoisted[{n_hoist}];
{grid_setup}  *status = {OK};
  for (int j = 0; j < {n_const}; ++j) arg[j] = consts[j];
  res[0] = hoisted;
  if (loop_consts(arg, res, iw, w, 0)) {{ *status = {STEP_FAILED}; return 0; }}
  for (int j = 0; j < {n_const}; ++j) arg[{len(STEP_INPUTS)} + j] = consts[j];
  arg[{k_hoist}] = hoisted;
  for (casadi_int k = 0; k < n; ++k) {{
    double* y = out + k * {n_out};
    arg[0] = x;
    arg[1] = ref + k * {n_ref};
    arg[2] = ref + (k + 1) * {n_ref};
    arg[3] = base + k * {n_base};
    arg[4] = base + (k + 1) * {n_base};
    arg[5] = noise + k * {n_noise};
{grid}    res[0] = x_next;
    res[1] = y;
    if (loop_step(arg, res, iw, w, 0)) {{ *status = {STEP_FAILED}; return k; }}
    for (int j = 0; j < {n_out}; ++j)
      if (!(isfinite(y[j]) && fabs(y[j]) <= bound[j])) {{ *status = {BAD_SIGNAL}; return k; }}
    int finite = 1;
    for (int j = 0; j < {n_x}; ++j) finite &= isfinite(x_next[j]) != 0;
    memcpy(x, x_next, {n_x} * sizeof(double));
    if (!finite) {{ *status = {BAD_STATE}; return k + 1; }}
  }}
  return n;
}}
"""


def rollout_sizes(consts: ca.Function, step: ca.Function, others: Sequence[ca.Function] = ()
                  ) -> dict[str, int]:
    """What :class:`CompiledRollout` needs to know of the generated functions (row widths,
    the number of run constants, work-vector lengths), as plain data for a cache manifest."""
    fns = (step, consts, *others)
    return {"n_x": step.nnz_in(0), "n_out": step.nnz_out(1), "n_ref": step.nnz_in(1),
            "n_base": step.nnz_in(3), "n_noise": step.nnz_in(5), "n_const": consts.n_in(),
            "sz_w": max(*(f.sz_w() for f in fns), 1), "sz_iw": max(*(f.sz_iw() for f in fns), 1)}


@dataclass(frozen=True)
class RunStatus:
    """What one ``loop_run`` call did."""

    kept: int
    """Output rows computed and within bounds."""
    code: int
    """0 ok, 1 a signal out of bounds at row ``kept``, 2 the state at sample ``kept`` not
    finite, 3 the step function failed at row ``kept``."""


def python_steps(step: ca.Function, n: int, x: NDArray[np.float64], ref: NDArray[np.float64],
                 base: NDArray[np.float64], noise: NDArray[np.float64],
                 consts: list[NDArray[np.float64]], out: NDArray[np.float64],
                 bound: NDArray[np.float64]) -> RunStatus:
    """What ``loop_run`` does, from Python: ``n`` evaluations of ``step`` (the function before
    :func:`split_constant_parts`, on the same rows), the same checks and status codes; ``x``
    is overwritten with the state after the last good step."""
    for k in range(n):
        x_next, y = step(x, ref[k], ref[k + 1], base[k], base[k + 1], noise[k], *consts)
        out[k] = np.asarray(y).ravel()
        if not np.all(np.isfinite(out[k]) & (np.abs(out[k]) <= bound)):
            return RunStatus(k, BAD_SIGNAL)
        x[:] = np.asarray(x_next).ravel()
        if not np.isfinite(x).all():
            return RunStatus(k + 1, BAD_STATE)
    return RunStatus(n, OK)


class CompiledRollout:
    """``loop_run`` of a compiled loop library, on numpy arrays.

    Parameters
    ----------
    library : Path
        The shared library holding ``loop_consts``, ``loop_step`` and ``loop_run``.
    sizes : dict
        :func:`rollout_sizes` of the functions it was generated from (kept in the cache
        manifest, so that a cached loop is used without building its functions again).
    bound : ndarray, shape (n_out,)
        Largest allowed ``|out[j]|`` per output entry (``inf``: only finiteness is checked).
    """

    def __init__(self, library: Path, sizes: dict[str, int], bound: NDArray[np.float64]
                 ) -> None:
        self._lib = ctypes.CDLL(str(library))
        self._fn = self._lib.loop_run
        self._fn.restype = ctypes.c_longlong
        # raw addresses: converting each array to a ctypes pointer per call costs microseconds
        self._fn.argtypes = [ctypes.c_longlong, *([ctypes.c_void_p] * 10), _INT_P]
        self.n_x, self.n_out = sizes["n_x"], sizes["n_out"]
        self.n_ref, self.n_base, self.n_noise = sizes["n_ref"], sizes["n_base"], sizes["n_noise"]
        self.n_const = sizes["n_const"]
        self._sz_w, self._sz_iw = sizes["sz_w"], sizes["sz_iw"]
        self._bound = np.ascontiguousarray(bound, dtype=np.float64)
        if self._bound.shape != (self.n_out,):
            raise ValueError(f"CompiledRollout: {self.n_out} bounds expected, got "
                             f"{self._bound.shape}")

    def bind(self, consts: list[NDArray[np.float64]]) -> BoundRollout:
        """A caller of ``loop_run`` for one run's constants, with its own work arrays (one per
        run, so runs on several threads do not share them)."""
        if len(consts) != self.n_const:
            raise ValueError(f"CompiledRollout: {self.n_const} constant inputs expected, "
                             f"got {len(consts)}")
        return BoundRollout(self, [np.ascontiguousarray(c, dtype=np.float64) for c in consts])

    def __call__(self, n: int, x: NDArray[np.float64], ref: NDArray[np.float64],
                 base: NDArray[np.float64], noise: NDArray[np.float64],
                 consts: list[NDArray[np.float64]], out: NDArray[np.float64]) -> RunStatus:
        """Run ``n`` steps from ``x`` (see :meth:`BoundRollout.__call__`)."""
        return self.bind(consts)(n, x, ref, base, noise, out)


class BoundRollout:
    """:class:`CompiledRollout` bound to one run's constants and work arrays."""

    def __init__(self, roll: CompiledRollout, consts: list[NDArray[np.float64]]) -> None:
        self.roll = roll
        self._consts = consts                                  # kept alive for the pointers
        self._const_p = (ctypes.c_void_p * max(len(consts), 1))(
            *(c.ctypes.data for c in consts))
        self._x_next = np.empty(roll.n_x)
        self._w = np.empty(roll._sz_w)
        self._iw = np.empty(roll._sz_iw, dtype=np.int64)
        self._status = ctypes.c_longlong(0)

    def __call__(self, n: int, x: NDArray[np.float64], ref: NDArray[np.float64],
                 base: NDArray[np.float64], noise: NDArray[np.float64],
                 out: NDArray[np.float64]) -> RunStatus:
        """Run ``n`` steps from ``x`` (overwritten with the state after the last good step).

        ``ref`` and ``base`` hold at least ``n + 1`` rows, ``noise`` and ``out`` at least
        ``n``; all C-contiguous float64 with the loop's row widths (row ``k`` = sample ``k``).
        """
        r = self.roll
        for name, a, rows, width in (("x", x, 1, r.n_x), ("ref", ref, n + 1, r.n_ref),
                                     ("base", base, n + 1, r.n_base),
                                     ("noise", noise, n, r.n_noise), ("out", out, n, r.n_out)):
            if (a.dtype != np.float64 or not a.flags.c_contiguous
                    or a.size < rows * width or (a.ndim == 2 and a.shape[1] != width)):
                raise ValueError(f"CompiledRollout: {name} must be C-contiguous float64 with "
                                 f"{rows} rows of {width}, got {a.dtype} {a.shape}")
        kept = r._fn(n, x.ctypes.data, ref.ctypes.data, base.ctypes.data, noise.ctypes.data,
                     ctypes.addressof(self._const_p), out.ctypes.data, r._bound.ctypes.data,
                     self._x_next.ctypes.data, self._iw.ctypes.data, self._w.ctypes.data,
                     ctypes.byref(self._status))
        return RunStatus(int(kept), int(self._status.value))
