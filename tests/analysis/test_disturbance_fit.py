"""Tests of analysis.disturbance_fit: recovery of known Eq. 7 coefficients, CSV checks, rank."""

from __future__ import annotations

import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest

from adaptive.disturbance import EQ7_TERM_NAMES, DisturbanceParams, eq7_basis_numpy
from analysis.disturbance_fit import (
    CSV_COLUMNS,
    RankDeficientFitWarning,
    fit_eq7,
    fit_eq7_csv,
    read_log_csv,
    write_fit_table,
)

N = 4000
DT = 1e-3


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def multisine(rng: np.random.Generator, t: np.ndarray, amp: float, n: int = 5) -> np.ndarray:
    """Sum of n sines, incommensurate frequencies 0.3-7 Hz, random phases, peak ~amp."""
    f = rng.uniform(0.3, 7.0, n)
    ph = rng.uniform(0, 2 * np.pi, n)
    a = rng.uniform(0.5, 1.0, n)
    return amp / a.sum() * (a[:, None] * np.sin(2 * np.pi * f[:, None] * t + ph[:, None])).sum(0)


def excitation(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Angles and rates as independent multi-sines (rich: all 37 terms separable)."""
    t = DT * np.arange(N)
    q = np.column_stack([multisine(rng, t, 0.6), multisine(rng, t, 0.3)]) + [0.05, -0.02]
    qd = np.column_stack([multisine(rng, t, 8.0), multisine(rng, t, 6.0)])
    return q, qd


def true_coefficients(rng: np.random.Generator, phi: np.ndarray) -> np.ndarray:
    """Random coefficients, each term contributing ~0.01 N m RMS."""
    return 0.01 * rng.normal(size=37) / np.sqrt(np.mean(phi**2, axis=0))


def test_exact_recovery_without_noise(rng: np.random.Generator) -> None:
    q, qd = excitation(rng)
    phi = eq7_basis_numpy(q, qd)
    k = true_coefficients(rng, phi)
    fit = fit_eq7(q, qd, phi @ k)
    assert fit.rank == 37 and fit.full_rank and fit.identifiable.all()
    np.testing.assert_allclose(fit.coefficients, k, rtol=1e-6)
    assert np.max(np.abs(fit.coefficients / k - 1)) < 1e-9        # measured ~1e-12
    assert fit.r2 > 1 - 1e-12
    assert fit.rms_residual < 1e-12
    assert 1.0 < fit.condition_number < 1e5
    assert fit.n_samples == N
    assert fit.as_dict()["bias"] == fit.coefficients[-1]


def test_recovery_with_noise(rng: np.random.Generator) -> None:
    q, qd = excitation(rng)
    phi = eq7_basis_numpy(q, qd)
    k = true_coefficients(rng, phi)
    sigma = 1e-4                                                   # [N m]
    y = phi @ k + sigma * rng.normal(size=N)
    fit = fit_eq7(q, qd, y)
    assert fit.r2 > 0.999
    assert fit.rms_residual == pytest.approx(sigma * np.sqrt((N - 37) / N), rel=0.05)
    z = (fit.coefficients - k) / fit.standard_errors               # standardised errors
    assert np.max(np.abs(z)) < 5.0
    assert 0.8 < np.mean(np.abs(z) < 2.0) <= 1.0                   # ~95 % for Gaussian noise
    # the errors are small relative to each term's contribution to the torque
    col_rms = np.sqrt(np.mean(phi**2, axis=0))
    assert np.max(np.abs(fit.coefficients - k) * col_rms) < 0.05 * 0.01
    # a mild ridge changes little on a well-conditioned problem
    fit_r = fit_eq7(q, qd, y, ridge=1e-10)
    np.testing.assert_allclose(fit_r.coefficients * col_rms, fit.coefficients * col_rms,
                               atol=1e-6)


def test_rank_deficient_excitation_is_reported(rng: np.random.Generator) -> None:
    t = DT * np.arange(N)
    q = np.column_stack([np.full(N, 0.2), np.full(N, 0.1)])       # constant angles
    qd = np.column_stack([multisine(rng, t, 8.0), multisine(rng, t, 6.0)])
    y = 0.02 * qd[:, 0] + 0.005 + 1e-4 * rng.normal(size=N)
    with pytest.warns(RankDeficientFitWarning, match=r"identifies only \d+ of 37.*psi_a"):
        fit = fit_eq7(q, qd, y)
    assert fit.rank < 37 and not fit.full_rank
    assert fit.condition_number > 1e12
    names = {n for n, ok in zip(EQ7_TERM_NAMES, fit.identifiable, strict=True) if not ok}
    assert {"psi_a", "theta_m", "psi_a_sq", "bias"} <= names
    assert np.all(np.isinf(fit.standard_errors[~fit.identifiable]))
    assert np.all(np.isfinite(fit.coefficients))
    # with a ridge the solution is unique: rank still reported, no warning
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fit_r = fit_eq7(q, qd, y, ridge=1e-8)
    assert fit_r.rank == fit.rank
    assert np.all(np.isfinite(fit_r.standard_errors))


def test_zero_axis_is_rank_deficient(rng: np.random.Generator) -> None:
    q, qd = excitation(rng)
    q[:, 1] = 0.0
    qd[:, 1] = 0.0                                                 # elevation locked
    with pytest.warns(RankDeficientFitWarning):
        fit = fit_eq7(q, qd, 0.02 * qd[:, 0])
    assert fit.rank == 11                      # 4 azimuth singles, their 6 pairs, the bias
    assert not fit.identifiable[EQ7_TERM_NAMES.index("theta_m_dot")]


def test_argument_errors(rng: np.random.Generator) -> None:
    q, qd = excitation(rng)
    with pytest.raises(ValueError, match="tau_res"):
        fit_eq7(q, qd, np.zeros(N - 1))
    with pytest.raises(ValueError, match="ridge"):
        fit_eq7(q, qd, np.zeros(N), ridge=-1.0)
    with pytest.raises(ValueError, match="samples"):
        fit_eq7(q[:30], qd[:30], np.zeros(30))
    bad = np.zeros(N)
    bad[7] = np.nan
    with pytest.raises(ValueError, match="finite"):
        fit_eq7(q, qd, bad)


# --- CSV round trip ---------------------------------------------------------------------------

def _write_csv(path: Path, cols: dict[str, np.ndarray]) -> Path:
    names = list(cols)
    data = np.column_stack([cols[c] for c in names])
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.17g")
    return path


def _log(rng: np.random.Generator, noise: float = 0.0) -> tuple[dict[str, np.ndarray],
                                                                np.ndarray, np.ndarray]:
    q, qd = excitation(rng)
    phi = eq7_basis_numpy(q, qd)
    k_a, k_m = true_coefficients(rng, phi), true_coefficients(rng, phi)
    cols = {"t_s": DT * np.arange(N), "psi_a_rad": q[:, 0], "theta_m_rad": q[:, 1],
            "psi_a_dot_rad_s": qd[:, 0], "theta_m_dot_rad_s": qd[:, 1],
            "tau_res_a_Nm": phi @ k_a + noise * rng.normal(size=N),
            "tau_res_m_Nm": phi @ k_m + noise * rng.normal(size=N)}
    return cols, k_a, k_m


def test_csv_fit_and_toml_table(rng: np.random.Generator, tmp_path: Path) -> None:
    cols, k_a, k_m = _log(rng)
    cols["extra_column"] = np.zeros(N)                             # ignored
    path = _write_csv(tmp_path / "run.csv", cols)
    fits = fit_eq7_csv(path)
    np.testing.assert_allclose(fits["azimuth"].coefficients, k_a, rtol=1e-6)
    np.testing.assert_allclose(fits["elevation"].coefficients, k_m, rtol=1e-6)
    out = write_fit_table(fits, tmp_path / "fit.toml", source=str(path))
    with out.open("rb") as fh:
        doc = tomllib.load(fh)
    params = DisturbanceParams.from_dict(doc["disturbance"], str(out))
    np.testing.assert_array_equal(params.k_azimuth, fits["azimuth"].coefficients)
    np.testing.assert_array_equal(params.k_elevation, fits["elevation"].coefficients)
    np.testing.assert_array_equal(params.scale, [1.0, 1.0])
    with pytest.raises(ValueError, match="exactly the keys"):
        write_fit_table({"azimuth": fits["azimuth"]}, tmp_path / "x.toml")


def test_csv_missing_column_named(rng: np.random.Generator, tmp_path: Path) -> None:
    cols, _, _ = _log(rng)
    del cols["theta_m_dot_rad_s"]
    path = _write_csv(tmp_path / "short.csv", cols)
    with pytest.raises(ValueError, match=r"short\.csv.*missing column.*theta_m_dot_rad_s"):
        fit_eq7_csv(path)


@pytest.mark.parametrize(("column", "value", "match"), [
    ("psi_a_rad", "nan", r"line 6, column psi_a_rad: 'nan' is not finite"),
    ("tau_res_m_Nm", "inf", r"line 6, column tau_res_m_Nm: 'inf' is not finite"),
    ("theta_m_rad", "abc", r"line 6, column theta_m_rad: 'abc' is not a number"),
    ("t_s", "0.0", r"line 6, column t_s: time 0\.0 does not increase"),
])
def test_csv_bad_value_named(column: str, value: str, match: str, tmp_path: Path) -> None:
    lines = [",".join(CSV_COLUMNS)]
    lines += [",".join([f"{0.001 * r}"] + ["0.1"] * 6) for r in range(10)]
    j = CSV_COLUMNS.index(column)
    fields = lines[5].split(",")                                  # data row 5 = line 6
    fields[j] = value
    lines[5] = ",".join(fields)
    path = tmp_path / "bad.csv"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"bad\.csv, " + match):
        read_log_csv(path)


def test_csv_structure_errors(tmp_path: Path) -> None:
    p = tmp_path / "empty.csv"
    p.write_text("# only a comment\n")
    with pytest.raises(ValueError, match="empty.csv: empty file"):
        read_log_csv(p)
    p.write_text(",".join(CSV_COLUMNS) + "\n")
    with pytest.raises(ValueError, match="no data rows"):
        read_log_csv(p)
    p.write_text(",".join(CSV_COLUMNS) + "\n0,1,2\n")
    with pytest.raises(ValueError, match="line 2: 3 fields, expected 7"):
        read_log_csv(p)
