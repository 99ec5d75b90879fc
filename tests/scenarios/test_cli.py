"""The gimbal command end to end: regenerate, run (files and metrics.json layout), fit, list."""

from __future__ import annotations

import json

import numpy as np
import pytest

from adaptive.signal_file import read_signals
from scenarios.cli import main


def test_regenerate_writes_matrices_and_summary(tmp_path, capsys) -> None:
    assert main(["regenerate", "--out", str(tmp_path)]) == 0
    text = (tmp_path / "eq1_matrices.md").read_text()
    assert "## F_hat (12x2)" in text and "## D_hat (12x1)" in text
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["max_gravity_torque_tilted_base_Nm"] < 1e-15
    M = np.array(summary["mass_matrix_at_zero_kg_m2"])
    # At q = 0 both CoGs lie on the azimuth axis: M_aa = J_a,zz + J_m,zz, M_ee = J_m,yy.
    np.testing.assert_allclose(np.diag(M), [0.002 + 0.004, 0.003], rtol=1e-12)
    assert "cache entry" in capsys.readouterr().out


def test_run_writes_results_metrics_and_plots(tmp_path, capsys) -> None:
    out = tmp_path / "ex1"
    code = main(["run", "example1", "--controllers", "adrc", "--duration", "0.5", "--out",
                 str(out), "--quiet", "--mte-window", "0.1"])
    assert code == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["scenario"] == "example1"
    adrc = metrics["controllers"]["adrc"]
    for key in ("mte_deg", "max_err_deg", "rms_err_deg", "floor_mte_deg"):
        assert set(adrc[key]) == {"azimuth", "elevation"}
    result = read_signals(out / "adrc.h5")
    assert result.meta["complete"] and result.meta["units"]["q"] == "rad"
    err = np.rad2deg(np.abs(result.signals["ref"] - result.signals["q"]))
    np.testing.assert_allclose(adrc["mte_deg"]["azimuth"], err[:, 0].mean(), rtol=1e-12)
    assert result.t.shape == (500,)
    # Five windows of 100 samples: their mean MTE is the run's MTE (CSV: 10 digits).
    windows = np.loadtxt(out / "adrc_mte_windows.csv", delimiter=",", skiprows=1, ndmin=2)
    np.testing.assert_array_equal(windows[:, 2], 100)
    np.testing.assert_allclose(windows[:, 3].mean(), adrc["mte_deg"]["azimuth"], rtol=1e-9)
    np.testing.assert_allclose(windows[1, 3], err[100:200, 0].mean(), rtol=1e-9)
    header = (out / "adrc.csv").read_text().splitlines()[0].split(",")
    assert header[:3] == ["t_s", "ref_azimuth_rad", "ref_elevation_rad"]
    for png in ("tracking.png", "error.png", "adrc_torques.png", "mte_windows.png"):
        assert (out / png).stat().st_size > 10_000
    assert "MTE az" in capsys.readouterr().out


def test_fit_recovers_coefficients_from_residual_log(tmp_path) -> None:
    # The residual log of a run is the fitting tool's input; with the true plant equal to the
    # ideal model (paper table without products of inertia is not exact, so compare the fitted
    # torque, not the coefficients, which a single-frequency run cannot separate).
    out = tmp_path / "ex1"
    assert main(["run", "example1", "--duration", "2", "--out", str(out), "--quiet"]) == 0
    table = tmp_path / "fit.toml"
    assert main(["fit-disturbance", str(out / "adrc_residual_log.csv"), "--out",
                 str(table)]) == 0
    import tomllib

    from adaptive.disturbance import DisturbanceParams, joint_disturbance
    from adaptive.hardware import load_hardware

    fitted = DisturbanceParams.from_dict(tomllib.loads(table.read_text())["disturbance"], "fit")
    truth = load_hardware().disturbance
    result = read_signals(out / "adrc.h5")
    q, qd = result.signals["q"], result.signals["qd"]
    for k in range(0, q.shape[0], 97):
        got = joint_disturbance(q[k], qd[k], fitted.k_azimuth, fitted.k_elevation, fitted.scale)
        want = joint_disturbance(q[k], qd[k], truth.k_azimuth, truth.k_elevation, truth.scale)
        np.testing.assert_allclose(got, want, rtol=0, atol=2e-4)


def test_list_and_errors(capsys) -> None:
    assert main(["list"]) == 0
    assert "example1" in capsys.readouterr().out
    assert main(["run", "no_such_scenario"]) == 2
    assert "no scenario 'no_such_scenario'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["run", "example1", "--mode", "sideways"])


def test_fit_from_the_signal_file_equals_the_fit_from_the_csv_log(tmp_path, capsys) -> None:
    from analysis.disturbance_fit import fit_eq7_file

    out = tmp_path / "ex1"
    assert main(["run", "example1", "--duration", "2", "--out", str(out), "--quiet",
                 "--controllers", "adrc"]) == 0
    # runs <= 60 s log the residual at full rate (%.10g text): both fits see the same samples
    from_h5, from_csv = fit_eq7_file(out / "adrc.h5"), fit_eq7_file(out / "adrc_residual_log.csv")
    for axis in ("azimuth", "elevation"):
        a, b = from_h5[axis], from_csv[axis]
        assert a.n_samples == b.n_samples == 2000
        assert a.rms_residual == pytest.approx(b.rms_residual, rel=1e-6, abs=1e-12)
        assert a.r2 == pytest.approx(b.r2, abs=1e-9)
    assert fit_eq7_file(out / "adrc.h5", every=10)["azimuth"].n_samples == 200
    table = tmp_path / "fit_h5.toml"
    assert main(["fit-disturbance", str(out / "adrc.h5"), "--every", "2", "--out",
                 str(table)]) == 0
    assert "N = 1000" in capsys.readouterr().out and table.exists()
    # a signal file without the residual says which channels it has
    from adaptive.signal_file import read_signals, write_signals

    part = read_signals(out / "adrc.h5", names=["q", "qd"])
    write_signals(part, tmp_path / "no_res.h5")
    with pytest.raises(ValueError, match=r"no_res\.h5: no channel\(s\) \['tau_res'\]"):
        fit_eq7_file(tmp_path / "no_res.h5")
    assert main(["fit-disturbance", str(out / "adrc.h5"), "--every", "0"]) == 2
    assert "--every" in capsys.readouterr().err
