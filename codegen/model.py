"""The gimbal model behind the MODEL.md interface: ``build_model()`` and ``GimbalModel``.

``build_model`` derives Eq. 1 once per cache key, stores the CasADi functions serialized and
compiled to C (see :mod:`codegen.cache`), and returns a :class:`GimbalModel` that evaluates
them on numpy arrays, one state or a batch of states per call.
"""

from __future__ import annotations

import ctypes
import functools
import json
import logging
import time
import warnings
from pathlib import Path
from typing import Any, Literal

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import cache
from .batch import BatchFunction, batch_source
from .params import GimbalParams, as_vector

__all__ = ["GimbalModel", "build_model", "Backend", "CompilerMissingWarning", "FUNCTION_NAMES"]

log = logging.getLogger(__name__)
Backend = Literal["auto", "compiled", "serialized", "memory"]
_HERE = Path(__file__).resolve().parent
#: Files whose content defines the generated functions (the cache key hashes them).
DERIVATION_SOURCES = tuple(_HERE / n for n in ("frames.py", "eom.py", "to_casadi.py",
                                               "functions.py", "model.py", "params.py",
                                               "batch.py"))
LIB_STEM = "gimbal_model"
SO_FILE = f"{LIB_STEM}.so"
#: gcc flags of the fast path. -O2 compiles the ~600-instruction functions in a few seconds.
CFLAGS = ("-O2", "-fPIC", "-shared")
#: The functions of the model (:func:`codegen.functions.build_functions` builds them), by name.
FUNCTION_NAMES = ("matrices", "mass_bias", "forward", "inverse", "forward_qdd", "inverse_tau")


class CompilerMissingWarning(UserWarning):
    """No C compiler was found; the serialized (interpreted) functions are used instead."""


def _write_matrices_markdown(eom: Any, path: Path) -> dict[str, int]:
    """Write F, R, D, G of Eq. 1 entry by entry in LaTeX; return their sympy op counts."""
    import sympy as sp  # the derivation's imports (a second) only when the model is built

    from .eom import BASE_NAMES, REACTION_NAMES

    lines = [
        "# Eq. 1 of the two-axis gimbal, as derived",
        "",
        "`F_hat qdd + R_hat reactions = D_hat + G_hat T` (MODEL.md). Unknowns "
        "`x = [psi_a_ddot, theta_m_ddot | " + ", ".join(REACTION_NAMES) + "]`; rows: Newton "
        "(in m), Euler about G_m (in m), Newton (in a), Euler about G_a (in a). Base-motion "
        "symbols: " + ", ".join(BASE_NAMES) + ". Only nonzero entries are listed.",
        "",
    ]
    ops = {}
    for name, mat in (("F", eom.F), ("R", eom.R), ("D", eom.D), ("G", eom.G)):
        ops[name] = int(sum(sp.count_ops(e) for e in mat))
        lines += [f"## {name}_hat ({mat.shape[0]}x{mat.shape[1]}), {ops[name]} operations", ""]
        for i in range(mat.shape[0]):
            for j in range(mat.shape[1]):
                if mat[i, j] != 0:
                    idx = f"{i + 1}" if mat.shape[1] == 1 else f"{i + 1},{j + 1}"
                    lines.append(f"- $\\hat{{{name}}}_{{{idx}}} = {sp.latex(mat[i, j])}$")
        lines.append("")
    path.write_text("\n".join(lines))
    return ops


def _build_entry(folder: Path) -> dict[str, Any]:
    """Derive, translate, serialize and compile the model into ``folder``."""
    from .eom import derive_eom
    from .functions import build_functions

    eom = derive_eom()
    t0 = time.perf_counter()
    funcs = build_functions(eom)
    t_casadi = time.perf_counter() - t0
    for name, fn in funcs.items():
        fn.save(str(folder / f"{name}.casadi"))
    ops = _write_matrices_markdown(eom, folder / "eq1_matrices.md")
    return {
        "derivation_s": round(eom.seconds, 4),
        "casadi_build_s": round(t_casadi, 4),
        **cache.compile_c(funcs.values(), folder, LIB_STEM, CFLAGS,
                          extra_source=batch_source(funcs.values())),
        "sympy_ops": ops,
        "casadi_instructions": {n: int(f.n_instructions()) for n, f in funcs.items()},
    }


class GimbalModel:
    """Evaluates the generated Eq. 1 functions (MODEL.md "The model's interface in code").

    Parameters
    ----------
    functions : dict of str to casadi.Function
        The functions of :data:`FUNCTION_NAMES`.
    symbolic : dict of str to casadi.Function
        Their SX versions (for composing into larger CasADi graphs).
    backend : str
        What ``functions`` are: ``"compiled"``, ``"serialized"`` or ``"memory"``.
    info : dict
        Build metadata (timings, sizes, cache folder).

    Notes
    -----
    A batch is evaluated in one call: by a C loop over the states for the compiled backend
    (:mod:`codegen.batch`), by ``casadi.Function.map`` otherwise.

    Every method accepts one state (``q`` of shape (2,), ``base`` (12,), ``params`` a
    :class:`~codegen.params.GimbalParams` or a vector) or a batch (leading axis N on any of
    the arrays; the others are broadcast). ``tau`` is the total joint torque: motor plus the
    joint disturbance of Eq. 7, which the caller adds.
    """

    def __init__(self, functions: dict[str, ca.Function], symbolic: dict[str, ca.Function],
                 backend: str, info: dict[str, Any],
                 batch: dict[str, BatchFunction] | None = None) -> None:
        self.functions = functions
        self.batch = batch or {}
        self._shapes = {
            name: ([fn.size1_in(k) for k in range(fn.n_in())], fn.name_in(),
                   [(fn.size1_out(k), fn.size2_out(k)) for k in range(fn.n_out())])
            for name, fn in functions.items()}
        self.symbolic = symbolic
        self.backend = backend
        self.info = info
        self._maps: dict[tuple[str, int], ca.Function] = {}

    def __repr__(self) -> str:
        return f"GimbalModel(backend={self.backend!r}, cache={self.info.get('folder')!r})"

    def _call(self, name: str, *args: ArrayLike | GimbalParams) -> list[NDArray[np.float64]]:
        arrays = [as_vector(a) if isinstance(a, GimbalParams) else np.asarray(a, np.float64)
                  for a in args]
        fn = self.functions[name]
        sizes_in, names_in, shapes_out = self._shapes[name]
        batch = {a.shape[0] for a in arrays if a.ndim == 2}
        for a, n, label in zip(arrays, sizes_in, names_in, strict=True):
            if a.shape[-1] != n or a.ndim > 2:
                raise ValueError(f"{name}: input {label!r} must have shape ({n},) or (N, {n}), "
                                 f"got {a.shape}")
        if len(batch) > 1:
            raise ValueError(f"{name}: batched inputs disagree on N: {sorted(batch)}")
        if name in self.batch:
            n = batch.pop() if batch else 1
            outs = self.batch[name](n, arrays)
            # CasADi's map layout: output of state j in columns j*c .. j*c + c - 1.
            return [o.reshape(n, c, r).transpose(2, 0, 1).reshape(r, n * c)
                    for o, (r, c) in zip(outs, shapes_out, strict=True)]
        if not batch:
            return [r.full() for r in fn(*arrays)]
        n = batch.pop()
        key = (name, n)
        if key not in self._maps:
            self._maps[key] = self.functions[name].map(n, "serial")
        cols = [a.T if a.ndim == 2 else a.reshape(-1, 1) for a in arrays]
        return [r.full() for r in self._maps[key](*cols)]

    @staticmethod
    def _rows(out: NDArray[np.float64], batched: bool) -> NDArray[np.float64]:
        return out.T.copy() if batched else out.ravel()

    def _batched(self, *args: ArrayLike | GimbalParams) -> bool:
        return any(not isinstance(a, GimbalParams) and np.ndim(a) == 2 for a in args)

    def forward(self, q: ArrayLike, qd: ArrayLike, tau: ArrayLike, base: ArrayLike,
                params: GimbalParams | ArrayLike
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Forward dynamics: solve Eq. 1 for accelerations and reactions.

        Parameters
        ----------
        q, qd, tau : array_like, shape (2,) or (N, 2)
            Angles [rad], rates [rad/s], total joint torques [N m], order [azimuth, elevation].
        base : array_like, shape (12,) or (N, 12)
            Base motion (MODEL.md order).
        params : GimbalParams or array_like
            Parameters (or their vector, shape (27,) or (N, 27)).

        Returns
        -------
        qdd : ndarray, shape (2,) or (N, 2)
            ``[psi_a_ddot, theta_m_ddot]`` [rad/s^2].
        reactions : ndarray, shape (10,) or (N, 10)
            MODEL.md order [N, N m].
        """
        b = self._batched(q, qd, tau, base, params)
        qdd, lam = self._call("forward", q, qd, tau, base, params)
        return self._rows(qdd, b), self._rows(lam, b)

    def inverse(self, q: ArrayLike, qd: ArrayLike, qdd: ArrayLike, base: ArrayLike,
                params: GimbalParams | ArrayLike
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Computed Torque Model: solve Eq. 1 for the joint torques and reactions.

        Parameters
        ----------
        q, qd, qdd : array_like, shape (2,) or (N, 2)
            Angles [rad], rates [rad/s], accelerations [rad/s^2].
        base : array_like, shape (12,) or (N, 12)
            Base motion (MODEL.md order).
        params : GimbalParams or array_like
            Parameters (the nominal ones for the paper's ideal CTM).

        Returns
        -------
        tau : ndarray, shape (2,) or (N, 2)
            ``[T_a, T_e]`` [N m] that produce ``qdd``.
        reactions : ndarray, shape (10,) or (N, 10)
        """
        b = self._batched(q, qd, qdd, base, params)
        tau, lam = self._call("inverse", q, qd, qdd, base, params)
        return self._rows(tau, b), self._rows(lam, b)

    def matrices(self, q: ArrayLike, qd: ArrayLike, base: ArrayLike,
                 params: GimbalParams | ArrayLike) -> tuple[NDArray[np.float64], ...]:
        """Eq. 1 evaluated: ``F (12,2), R (12,10), D (12,), G (12,2)`` (D without T_d).

        With batched inputs each output gains a leading axis N.
        """
        b = self._batched(q, qd, base, params)
        F, R, D, G = self._call("matrices", q, qd, base, params)
        if not b:
            return F, R, D.ravel(), G
        n = D.shape[1]
        return (F.reshape(12, n, 2).transpose(1, 0, 2), R.reshape(12, n, 10).transpose(1, 0, 2),
                D.T.copy(), G.reshape(12, n, 2).transpose(1, 0, 2))

    def mass_bias(self, q: ArrayLike, qd: ArrayLike, base: ArrayLike,
                  params: GimbalParams | ArrayLike
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Joint-space form of Eq. 1, ``M(q) qdd = h(q, qd, base) + tau`` (one state).

        Returns
        -------
        M : ndarray, shape (2, 2)
            Mass matrix [kg m^2].
        h : ndarray, shape (2,)
            Bias torque (velocity products, base motion, gravity) [N m].
        """
        M, h = self._call("mass_bias", q, qd, base, params)
        return M, h.ravel()


def _load_functions(entry: cache.CacheEntry, backend: str
                    ) -> tuple[dict[str, ca.Function], dict[str, ca.Function], str]:
    symbolic = {n: ca.Function.load(str(entry.path(f"{n}.casadi"))) for n in FUNCTION_NAMES}
    if backend == "serialized":
        return symbolic, symbolic, "serialized"
    if entry.manifest.get("compiled"):
        so = str(entry.path(SO_FILE))
        return {n: ca.external(n, so) for n in FUNCTION_NAMES}, symbolic, "compiled"
    reason = entry.manifest.get("compiler_error") or "no C compiler found"
    msg = (f"no compiled model in {entry.folder} ({reason}); using the serialized CasADi "
           "functions, which are slower")
    if backend == "compiled":
        raise RuntimeError(msg)
    warnings.warn(msg, CompilerMissingWarning, stacklevel=3)
    return symbolic, symbolic, "serialized"


@functools.lru_cache(maxsize=8)
def _load_model(folder: str, manifest_text: str, backend: str) -> GimbalModel:
    """Load a verified entry once per (folder, manifest, backend): a rebuilt entry reloads."""
    entry = cache.CacheEntry(Path(folder), json.loads(manifest_text))
    funcs, symbolic, used = _load_functions(entry, backend)
    info = dict(entry.manifest)
    info["folder"] = folder
    batch = None
    if used == "compiled":
        library = ctypes.CDLL(str(entry.path(SO_FILE)))
        batch = {n: BatchFunction(library, symbolic[n]) for n in FUNCTION_NAMES}
    log.info("gimbal model %s (%s backend) from %s", entry.manifest["digest"], used, folder)
    return GimbalModel(funcs, symbolic, used, info, batch)


def build_model(backend: Backend = "auto", force: bool = False) -> GimbalModel:
    """Return the gimbal model, deriving and compiling it only if no valid cache entry exists.

    Parameters
    ----------
    backend : {"auto", "compiled", "serialized", "memory"}
        ``"compiled"``: generated C loaded with ``casadi.external`` (fastest);
        ``"serialized"``: the saved CasADi functions (portable, no compiler);
        ``"memory"``: derived now, nothing read from or written to the cache;
        ``"auto"``: compiled if a compiler was found at build time, else serialized with a
        :class:`CompilerMissingWarning`.
    force : bool
        Rebuild the cache entry even if a valid one exists.

    Notes
    -----
    Each call re-verifies the cache entry against its manifest (hashing its files takes about
    a millisecond) and reuses the already loaded functions while the entry is unchanged.

    Returns
    -------
    GimbalModel

    Examples
    --------
    >>> from codegen import build_model, load_params
    >>> model = build_model()
    >>> tau, _ = model.inverse([0, 0], [0, 0], [0, 0], [0.0] * 12, load_params("paper"))
    >>> bool(abs(tau).max() < 1e-12)   # balanced geometry: no gravity torque
    True
    """
    if backend not in ("auto", "compiled", "serialized", "memory"):
        raise ValueError(f"backend must be auto, compiled, serialized or memory, got {backend!r}")
    if backend == "memory":
        from .eom import derive_eom
        from .functions import build_functions

        eom = derive_eom()
        funcs = build_functions(eom)
        return GimbalModel(funcs, funcs, "memory", {"derivation_s": eom.seconds})
    digest = cache.source_digest(DERIVATION_SOURCES, {"cflags": CFLAGS})
    entry, built = cache.load_or_build(digest, _build_entry, force=force)
    model = _load_model(str(entry.folder), json.dumps(entry.manifest, sort_keys=True), backend)
    model.info["built_now"] = built
    return model
