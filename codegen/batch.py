"""Batched evaluation of the compiled model: one C loop over many states, called by ctypes.

CasADi's own ``Function.map`` of an external function spends about 2 us per state converting
and dispatching arguments; the generated C itself needs about 0.1 us. So the compiled library
also carries, for every model function ``NAME``, a loop ``NAME_batch`` that evaluates it for
``n`` states laid out row by row (state ``k`` of an input starts at ``k * stride``; a stride of
0 broadcasts one vector to all states), and :class:`BatchFunction` calls that loop on numpy
arrays without copies.
"""

from __future__ import annotations

import ctypes
from collections.abc import Iterable

import casadi as ca
import numpy as np
from numpy.typing import NDArray

__all__ = ["batch_source", "BatchFunction"]

_DOUBLE_P = ctypes.POINTER(ctypes.c_double)


def batch_source(functions: Iterable[ca.Function]) -> str:
    """C source of the ``NAME_batch`` loops for the given (dense, generated) functions."""
    lines = ["/* Batch loops over the CasADi-generated functions (see codegen/batch.py). */",
             "typedef long long int casadi_int;", ""]
    for fn in functions:
        name = fn.name()
        lines += [
            f"int {name}(const double** arg, double** res, casadi_int* iw, double* w, int mem);",
            f"int {name}_batch(casadi_int n, const double** in, const casadi_int* in_stride,",
            "                double** out, const casadi_int* out_stride, casadi_int* iw,",
            "                double* w) {",
            f"  const double* arg[{max(fn.sz_arg(), 1)}] = {{0}};",
            f"  double* res[{max(fn.sz_res(), 1)}] = {{0}};",
            "  for (casadi_int k = 0; k < n; ++k) {",
            f"    for (int j = 0; j < {fn.n_in()}; ++j) arg[j] = in[j] + k * in_stride[j];",
            f"    for (int j = 0; j < {fn.n_out()}; ++j) res[j] = out[j] + k * out_stride[j];",
            f"    if ({name}(arg, res, iw, w, 0)) return 1;",
            "  }",
            "  return 0;",
            "}",
            "",
        ]
    return "\n".join(lines)


class BatchFunction:
    """``NAME_batch`` of a compiled library, evaluated on row-major numpy arrays.

    Parameters
    ----------
    library : ctypes.CDLL
        The compiled model library.
    function : casadi.Function
        The function (for its name, input and output sizes and work-vector sizes).
    """

    def __init__(self, library: ctypes.CDLL, function: ca.Function) -> None:
        self.name = function.name()
        self._fn = getattr(library, f"{self.name}_batch")
        self._fn.restype = ctypes.c_int
        self.n_in, self.n_out = function.n_in(), function.n_out()
        self.size_in = [function.nnz_in(k) for k in range(self.n_in)]
        self.size_out = [function.nnz_out(k) for k in range(self.n_out)]
        self._w = np.zeros(max(function.sz_w(), 1))
        self._iw = np.zeros(max(function.sz_iw(), 1), dtype=np.int64)

    def __call__(self, n: int, inputs: list[NDArray[np.float64]]) -> list[NDArray[np.float64]]:
        """Evaluate for ``n`` states.

        Parameters
        ----------
        n : int
            Number of states.
        inputs : list of ndarray
            One per input: shape ``(size,)`` (broadcast) or ``(n, size)``.

        Returns
        -------
        list of ndarray
            One per output, shape ``(n, size)`` (CasADi's column-major entry order).
        """
        arrays = [np.ascontiguousarray(a, dtype=np.float64) for a in inputs]
        outs = [np.empty((n, size)) for size in self.size_out]
        in_ptr = (_DOUBLE_P * self.n_in)(*(a.ctypes.data_as(_DOUBLE_P) for a in arrays))
        in_stride = (ctypes.c_longlong * self.n_in)(
            *(0 if a.ndim == 1 else size for a, size in zip(arrays, self.size_in, strict=True)))
        out_ptr = (_DOUBLE_P * self.n_out)(*(o.ctypes.data_as(_DOUBLE_P) for o in outs))
        out_stride = (ctypes.c_longlong * self.n_out)(*self.size_out)
        status = self._fn(ctypes.c_longlong(n), in_ptr, in_stride, out_ptr, out_stride,
                          self._iw.ctypes.data_as(ctypes.POINTER(ctypes.c_longlong)),
                          self._w.ctypes.data_as(_DOUBLE_P))
        if status != 0:
            raise RuntimeError(f"{self.name}_batch failed with status {status}")
        return outs
