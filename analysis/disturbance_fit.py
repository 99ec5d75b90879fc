"""Least-squares identification of the Eq. 7 joint-disturbance coefficients from a logged run.

The paper's coefficients k1_x..k37_x "are determined by curve fitting using data from the
experimental set-up" (Sec. IV, Eq. 7). This module is that fit: per axis, linear least squares
of the torque residual on the 37 Eq. 7 terms of :mod:`adaptive.disturbance`.

Log format (CSV, comma separated, one header line; lines starting with ``#`` are comments,
extra columns are ignored)::

    t_s                 time [s], strictly increasing
    psi_a_rad           azimuth angle [rad]
    theta_m_rad         elevation angle [rad]
    psi_a_dot_rad_s     azimuth rate [rad/s]
    theta_m_dot_rad_s   elevation rate [rad/s]
    tau_res_a_Nm        azimuth torque residual [N m]
    tau_res_m_Nm        elevation torque residual [N m]

The torque residual is the ideal model's inverse-dynamics torque (the CTM of Eq. 1 at the
measured angles, rates and accelerations) minus the measured motor torque: since the joint
disturbance adds to the motor torque (MODEL.md), that difference is the T_dx to explain.

Numerics: the regressor's columns differ by orders of magnitude (a bias of 1 next to
``psi_a_dot^2 theta_m_dot^2`` of 1e3), so each column is scaled to unit RMS before
``numpy.linalg.lstsq`` and the solution is unscaled afterwards. The reported condition
number is that of the scaled regressor; ``rank < 37`` means the excitation does not separate
all terms (for example constant angles make ``psi_a``, ``psi_a^2`` and the bias collinear), and
is reported with a :class:`RankDeficientFitWarning`, never accepted silently.
"""

from __future__ import annotations

import csv
import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from adaptive.disturbance import AXES, EQ7_TERM_NAMES, N_TERMS, eq7_basis_numpy

__all__ = [
    "CSV_COLUMNS",
    "Eq7Fit",
    "RankDeficientFitWarning",
    "fit_eq7",
    "fit_eq7_csv",
    "fit_eq7_file",
    "read_log_csv",
    "write_fit_table",
]

#: Required CSV columns, in the documented order.
CSV_COLUMNS: tuple[str, ...] = ("t_s", "psi_a_rad", "theta_m_rad", "psi_a_dot_rad_s",
                                "theta_m_dot_rad_s", "tau_res_a_Nm", "tau_res_m_Nm")

#: Coefficients whose null-space component exceeds this are reported as not identifiable.
_NULL_TOL = 1e-8


class RankDeficientFitWarning(UserWarning):
    """The excitation does not identify all 37 Eq. 7 terms (scaled regressor rank < 37)."""


@dataclass(frozen=True)
class Eq7Fit:
    """Result of one axis's Eq. 7 fit.

    Attributes are read-only numpy arrays where shaped.
    """

    coefficients: NDArray[np.float64]
    """Fitted k1..k37, shape (37,) [N m per unit of each term] (EQ7_TERM_NAMES order)."""
    standard_errors: NDArray[np.float64]
    """Standard error of each coefficient, shape (37,), same units; inf if not identifiable."""
    identifiable: NDArray[np.bool_]
    """Whether each coefficient is determined by the data (False: in the regressor null space)."""
    r2: float
    """Coefficient of determination 1 - SS_res/SS_tot [-] (nan if the residual is constant)."""
    rms_residual: float
    """RMS of the fit residual ``tau_res - Phi k`` [N m]."""
    condition_number: float
    """2-norm condition number of the column-scaled regressor [-] (inf if rank deficient)."""
    rank: int
    """Numerical rank of the column-scaled regressor (37 means all terms identifiable)."""
    n_samples: int
    """Number of samples used."""

    @property
    def full_rank(self) -> bool:
        """True when all 37 terms are identifiable (``rank == 37``)."""
        return self.rank == N_TERMS

    def as_dict(self) -> dict[str, float]:
        """Coefficients keyed by Eq. 7 term name."""
        return {n: float(v) for n, v in zip(EQ7_TERM_NAMES, self.coefficients, strict=True)}


def _readonly(a: NDArray) -> NDArray:
    a = np.array(a)
    a.setflags(write=False)
    return a


def fit_eq7(q: ArrayLike, qd: ArrayLike, tau_res: ArrayLike, rcond: float | None = None,
            ridge: float = 0.0) -> Eq7Fit:
    """Fit the 37 Eq. 7 coefficients of one axis by (optionally ridge-regularised) least squares.

    Minimises ``|Phi_s b - tau_res|^2 / N + ridge |b|^2`` over the coefficients ``b`` of the
    column-scaled regressor ``Phi_s = Phi / c`` (``c_j`` = RMS of column j), then returns
    ``k = b / c``. With unit-RMS columns, ``ridge`` is relative to the regressor's mean-square
    scale (1e-8..1e-4 are mild).

    Parameters
    ----------
    q : ArrayLike, shape (N, 2)
        Angles ``[psi_a, theta_m]`` [rad].
    qd : ArrayLike, shape (N, 2)
        Rates ``[psi_a_dot, theta_m_dot]`` [rad/s].
    tau_res : ArrayLike, shape (N,)
        Torque residual of this axis [N m].
    rcond : float or None
        Relative singular-value cut-off of the scaled regressor, as in ``numpy.linalg.lstsq``
        (None: machine precision times max(N, 37)).
    ridge : float
        Tikhonov weight [-], >= 0. When positive, a rank deficiency is still reported in
        ``rank`` but not warned about (the regularisation picks the solution).

    Returns
    -------
    Eq7Fit
        Coefficients, standard errors, R^2, RMS residual, condition number and rank.

    Raises
    ------
    ValueError
        On mismatched shapes, fewer than 38 samples, non-finite data or a negative ``ridge``.

    Warns
    -----
    RankDeficientFitWarning
        If ``ridge == 0`` and the scaled regressor has rank < 37.
    """
    y = np.asarray(tau_res, dtype=np.float64)
    q_arr = np.asarray(q, dtype=np.float64)
    if q_arr.ndim != 2 or y.shape != (q_arr.shape[0],):
        raise ValueError(f"fit_eq7: q must be (N, 2) and tau_res (N,), got {q_arr.shape} and "
                         f"{y.shape}")
    if not (math.isfinite(ridge) and ridge >= 0.0):
        raise ValueError(f"fit_eq7: ridge = {ridge!r} must be finite and >= 0")
    phi = eq7_basis_numpy(q_arr, qd)
    n = y.size
    if n <= N_TERMS:
        raise ValueError(f"fit_eq7: {n} samples; more than {N_TERMS} are needed")
    if not (np.all(np.isfinite(phi)) and np.all(np.isfinite(y))):
        raise ValueError("fit_eq7: q, qd and tau_res must be finite")

    col_rms = np.sqrt(np.mean(phi**2, axis=0))
    col_rms[col_rms == 0.0] = 1.0          # an all-zero column stays zero (rank deficient)
    phi_s = phi / col_rms
    # Statistics from the SVD of the scaled regressor; the solve itself is numpy's lstsq.
    s, vt = np.linalg.svd(phi_s, full_matrices=False)[1:]
    cutoff = (np.finfo(np.float64).eps * max(phi_s.shape) if rcond is None else rcond) * s[0]
    rank = int(np.sum(s > cutoff))
    cond = float(s[0] / s[-1]) if s[-1] > 0 else math.inf
    if ridge > 0.0:
        # Tikhonov as an augmented least-squares problem [Phi_s; sqrt(N ridge) I] b = [y; 0].
        a_aug = np.vstack([phi_s, math.sqrt(n * ridge) * np.eye(N_TERMS)])
        b = np.linalg.lstsq(a_aug, np.concatenate([y, np.zeros(N_TERMS)]), rcond=rcond)[0]
        cov_diag = s**2 / (s**2 + n * ridge) ** 2      # Cov(b) = sigma^2 V diag(.) V^T
        dof = n - float(np.sum(s**2 / (s**2 + n * ridge)))
    else:
        b = np.linalg.lstsq(phi_s, y, rcond=rcond)[0]  # minimum-norm if rank deficient
        keep = s > cutoff
        cov_diag = np.where(keep, 1.0 / np.where(keep, s, 1.0) ** 2, 0.0)
        dof = float(n - rank)
    residual = y - phi_s @ b
    ss_res = float(residual @ residual)
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - ss_res / ss_tot if ss_tot > 0.0 else math.nan
    sigma2 = ss_res / dof if dof > 0 else math.nan
    se_scaled = np.sqrt(sigma2 * ((vt.T**2) @ cov_diag))

    null = vt[rank:].T                     # (37, 37 - rank) basis of the null space
    identifiable = np.linalg.norm(null, axis=1) <= _NULL_TOL if null.size else \
        np.ones(N_TERMS, dtype=bool)
    se = np.where(identifiable | (ridge > 0.0), se_scaled / col_rms, math.inf)
    if rank < N_TERMS and ridge == 0.0:
        names = [EQ7_TERM_NAMES[j] for j in np.flatnonzero(~identifiable)]
        warnings.warn(f"fit_eq7: the excitation identifies only {rank} of {N_TERMS} Eq. 7 "
                      f"terms (scaled condition number {cond:.3g}); not identifiable: {names}",
                      RankDeficientFitWarning, stacklevel=2)
    return Eq7Fit(coefficients=_readonly(b / col_rms), standard_errors=_readonly(se),
                  identifiable=_readonly(identifiable), r2=r2,
                  rms_residual=math.sqrt(ss_res / n), condition_number=cond, rank=rank,
                  n_samples=n)


def read_log_csv(path: str | Path) -> dict[str, NDArray[np.float64]]:
    """Read and validate a disturbance log (format in the module docstring).

    Parameters
    ----------
    path : str or Path
        The CSV file.

    Returns
    -------
    dict[str, NDArray[np.float64]]
        One array per column of :data:`CSV_COLUMNS`, each shape (N,).

    Raises
    ------
    ValueError
        If the file has no header or no data, a required column is missing, a row has the
        wrong number of fields, a value is not a finite number, or ``t_s`` does not increase;
        the message names the file, the column and the line.
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path}: is a folder, not a CSV log")
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            lines = [(no, line) for no, line in enumerate(fh, start=1)
                     if line.strip() and not line.lstrip().startswith("#")]
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such file") from None
    except UnicodeDecodeError as exc:
        from adaptive.signal_file import HDF5_SIGNATURE

        what = ("an HDF5 file: a run's signal file is read by its .h5 suffix"
                if path.read_bytes()[:8] == HDF5_SIGNATURE else "a binary file?")
        raise ValueError(f"{path}: not a text CSV log (byte {exc.object[exc.start]:#04x} at "
                         f"offset {exc.start} is not UTF-8; {what})") from None
    if not lines:
        raise ValueError(f"{path}: empty file; expected a header with columns {CSV_COLUMNS}")
    rows = list(csv.reader(line for _, line in lines))
    header = [h.strip() for h in rows[0]]
    missing = [c for c in CSV_COLUMNS if c not in header]
    if missing:
        raise ValueError(f"{path}, line {lines[0][0]}: missing column(s) {missing}; "
                         f"required: {list(CSV_COLUMNS)}")
    if len(rows) == 1:
        raise ValueError(f"{path}: no data rows after the header")
    index = {c: header.index(c) for c in CSV_COLUMNS}
    data = {c: np.empty(len(rows) - 1) for c in CSV_COLUMNS}
    for r, ((line_no, _), row) in enumerate(zip(lines[1:], rows[1:], strict=True)):
        if len(row) != len(header):
            raise ValueError(f"{path}, line {line_no}: {len(row)} fields, expected "
                             f"{len(header)} (header {header})")
        for c, j in index.items():
            try:
                v = float(row[j])
            except ValueError:
                raise ValueError(f"{path}, line {line_no}, column {c}: {row[j]!r} is not a "
                                 f"number") from None
            if not math.isfinite(v):
                raise ValueError(f"{path}, line {line_no}, column {c}: {row[j]!r} is not "
                                 f"finite")
            data[c][r] = v
    bad = np.flatnonzero(np.diff(data["t_s"]) <= 0)
    if bad.size:
        raise ValueError(f"{path}, line {lines[bad[0] + 2][0]}, column t_s: time "
                         f"{float(data['t_s'][bad[0] + 1])!r} does not increase")
    return data


def fit_eq7_csv(path: str | Path, rcond: float | None = None,
                ridge: float = 0.0) -> dict[str, Eq7Fit]:
    """Fit both axes from a log file (see :func:`read_log_csv` and :func:`fit_eq7`).

    Returns
    -------
    dict[str, Eq7Fit]
        ``{"azimuth": fit of tau_res_a_Nm, "elevation": fit of tau_res_m_Nm}``.
    """
    return _fit_axes(*_csv_arrays(path), rcond, ridge)


def _csv_arrays(path: str | Path, every: int = 1
                ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``q, qd, tau_res`` (each (N, 2)) of a CSV log, every ``every``-th row."""
    d = {k: v[::every] for k, v in read_log_csv(path).items()}
    return (np.column_stack([d["psi_a_rad"], d["theta_m_rad"]]),
            np.column_stack([d["psi_a_dot_rad_s"], d["theta_m_dot_rad_s"]]),
            np.column_stack([d["tau_res_a_Nm"], d["tau_res_m_Nm"]]))


def _fit_axes(q: NDArray[np.float64], qd: NDArray[np.float64], tau: NDArray[np.float64],
              rcond: float | None, ridge: float) -> dict[str, Eq7Fit]:
    return {axis: fit_eq7(q, qd, tau[:, j], rcond=rcond, ridge=ridge)
            for j, axis in enumerate(AXES)}


def fit_eq7_file(path: str | Path, rcond: float | None = None, ridge: float = 0.0,
                 every: int = 1, allow_incomplete: bool = False) -> dict[str, Eq7Fit]:
    """Fit both axes from a run's log: a CSV log (:func:`read_log_csv`) or a signal file
    (``.h5``/``.hdf5``, :func:`adaptive.signal_file.read_signals`: its full-rate ``q``,
    ``qd`` and ``tau_res``; a long run's CSV residual log is decimated), using every
    ``every``-th sample.

    A signal file of a run that did not finish (``complete = False``: interrupted, killed or
    still running) is refused unless ``allow_incomplete``, since its samples end early.

    Returns
    -------
    dict[str, Eq7Fit]
        ``{"azimuth": ..., "elevation": ...}``.

    Raises
    ------
    ValueError
        For an unreadable log, or an incomplete run's signal file without
        ``allow_incomplete`` (the message says how far the run got).
    """
    path = Path(path)
    if not (isinstance(every, int) and every >= 1):
        raise ValueError(f"fit_eq7_file: every = {every!r} must be an integer >= 1")
    if path.suffix.lower() not in (".h5", ".hdf5"):
        return _fit_axes(*_csv_arrays(path, every), rcond, ridge)
    from adaptive.signal_file import read_signals

    run = read_signals(path, names=("q", "qd", "tau_res"), every=every)
    if not (run.meta["complete"] or allow_incomplete):
        total = run.meta.get("duration_s")
        of = f" of {total:g} s" if isinstance(total, (int, float)) else ""
        raise ValueError(f"{path}: the run did not finish (complete = False, status "
                         f"{run.status!r}{': ' + run.message if run.message else ''}); it holds "
                         f"{run.t[-1] if run.t.size else 0.0:g} s{of}. Fit what it holds "
                         "with --allow-incomplete (allow_incomplete=True)")
    s = run.signals
    return _fit_axes(s["q"], s["qd"], s["tau_res"], rcond, ridge)


def write_fit_table(fits: Mapping[str, Eq7Fit], path: str | Path, table: str = "disturbance",
                    source: str = "") -> Path:
    """Write the fitted coefficients as a TOML table in the DisturbanceParams format.

    All 37 terms are written per axis (``unlisted_terms_zero = false``), with ``scale`` 1,
    each line commented with its k index and standard error; the fit statistics head the file.
    ``DisturbanceParams.from_dict(tomllib.load(f)[table])`` reads it back exactly.

    Parameters
    ----------
    fits : Mapping[str, Eq7Fit]
        ``{"azimuth": ..., "elevation": ...}``, e.g. from :func:`fit_eq7_csv`.
    path : str or Path
        Output file (overwritten).
    table : str
        Name of the TOML table (a bare key).
    source : str
        Optional description of the data (written as a comment).

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    ValueError
        If ``fits`` does not hold exactly the two axes.
    """
    if set(fits) != set(AXES):
        raise ValueError(f"write_fit_table: fits must have exactly the keys {list(AXES)}, "
                         f"got {sorted(fits)}")
    out = ["# Eq. 7 joint-disturbance coefficients fitted by analysis.disturbance_fit"]
    if source:
        out.append(f"# data: {source}")
    for axis in AXES:
        f = fits[axis]
        out.append(f"# {axis}: N = {f.n_samples}, r2 = {f.r2:.6g}, rms residual = "
                   f"{f.rms_residual:.3g} N m, rank = {f.rank}/{N_TERMS}, "
                   f"scaled condition number = {f.condition_number:.3g}")
    out += ["", f"[{table}]", "unlisted_terms_zero = false",
            "scale = { azimuth = 1.0, elevation = 1.0 }"]
    for axis in AXES:
        out += ["", f"[{table}.{axis}]"]
        f = fits[axis]
        for j, name in enumerate(EQ7_TERM_NAMES):
            out.append(f"{name} = {float(f.coefficients[j])!r}  "
                       f"# k{j + 1}, se {float(f.standard_errors[j]):.3g}")
    path = Path(path)
    path.write_text("\n".join(out) + "\n", encoding="utf-8")
    return path
