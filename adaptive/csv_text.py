"""CSV text of float64 blocks, every value as ``%.10g``: compiled, with a Python fallback.

Formatting is most of what a long run's CSV costs: Python's ``%`` (like C's ``printf``) takes
about 190 ns per value. C++17's ``std::to_chars`` with the general format and a precision of
10 writes the same characters (correctly rounded, the same switch to an exponent, the same
trailing zeros dropped) in about 70 ns, so :func:`format_rows` uses a small C++ library built
on first use and cached like the model (:mod:`codegen.cache`, kind ``csv``). Without a C++
compiler, or if the build fails, it formats with ``%`` instead, and the text is the same.
"""

from __future__ import annotations

import ctypes
import functools
import logging
import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from codegen.cache import compiler_identity, load_or_build, source_digest

from .results import CSV_FORMAT

__all__ = ["format_rows", "compiled_formatter"]

log = logging.getLogger(__name__)

#: At most this many characters per value and its separator (``-1.234567891e-308,``: 18).
_VALUE_CHARS = 24
_FLAGS = ["-O2", "-std=c++17", "-shared", "-fPIC"]
_SOURCE = r"""
// Rows of a row-major float64 block as CSV text, each value as printf's %.10g
// (see adaptive/csv_text.py); non-finite values as Python writes them.
#include <charconv>
#include <cmath>
#include <cstdint>
#include <cstring>

extern "C" int64_t gimbal_csv_rows(const double* x, int64_t rows, int64_t cols, char* out) {
  char* p = out;
  for (int64_t i = 0; i < rows; ++i) {
    for (int64_t j = 0; j < cols; ++j) {
      const double v = x[i * cols + j];
      if (std::isfinite(v)) {
        p = std::to_chars(p, p + 23, v, std::chars_format::general, 10).ptr;
      } else {
        const char* s = std::isnan(v) ? "nan" : (v > 0 ? "inf" : "-inf");
        const size_t n = std::strlen(s);
        std::memcpy(p, s, n);
        p += n;
      }
      *p++ = j + 1 < cols ? ',' : '\n';
    }
  }
  return p - out;
}
"""


def _build(folder: Path) -> dict[str, Any]:
    cxx = shutil.which("g++") or shutil.which("c++")
    if not cxx:
        return {"compiled": False, "compiler_error": "no C++ compiler found"}
    (folder / "csv_rows.cc").write_text(_SOURCE)
    t0 = time.perf_counter()
    proc = subprocess.run([cxx, *_FLAGS, "csv_rows.cc", "-o", "csv_rows.so"], cwd=folder,
                          capture_output=True, text=True, check=False)
    ok = proc.returncode == 0
    return {"compiled": ok, "compiler": cxx, "compile_s": round(time.perf_counter() - t0, 3),
            "compiler_error": "" if ok else proc.stderr[-2000:]}


@functools.lru_cache(maxsize=1)
def compiled_formatter() -> Any:
    """The compiled ``gimbal_csv_rows`` (built and cached on first use), or None without it."""
    identity = {**compiler_identity(_FLAGS), "cxx": shutil.which("g++") or shutil.which("c++")}
    digest = source_digest([Path(__file__)], identity)
    try:
        entry, _ = load_or_build(digest, _build, kind="csv")
    except OSError as exc:                      # e.g. a read-only cache: format in Python
        log.warning("CSV formatter not built (%s); formatting in Python", exc)
        return None
    if not entry.manifest.get("compiled"):
        log.warning("no compiled CSV formatter in %s (%s); formatting in Python",
                    entry.folder, entry.manifest.get("compiler_error", ""))
        return None
    fn = ctypes.CDLL(str(entry.path("csv_rows.so"))).gimbal_csv_rows
    fn.restype = ctypes.c_int64
    fn.argtypes = [ctypes.c_void_p, ctypes.c_int64, ctypes.c_int64, ctypes.c_void_p]
    return fn


def format_rows(block: NDArray[np.float64], compiled: bool = True) -> bytes:
    """The rows of ``block`` (shape (rows, cols)) as CSV text: values as ``%.10g``
    (:data:`adaptive.results.CSV_FORMAT`) separated by commas, each row ended by a newline.

    ``compiled=False`` formats with Python's ``%`` (the same text; the reference)."""
    x = np.ascontiguousarray(block, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError(f"format_rows: need a 2-d block, got shape {x.shape}")
    rows, cols = x.shape
    if rows == 0 or cols == 0:
        return b""
    fn = compiled_formatter() if compiled else None
    if fn is None:
        row = ",".join([CSV_FORMAT] * cols) + "\n"
        return ((row * rows) % tuple(x.ravel().tolist())).encode()
    out = np.empty(rows * cols * _VALUE_CHARS, dtype=np.uint8)
    n = fn(x.ctypes.data, rows, cols, out.ctypes.data)
    return out[:n].tobytes()
