"""``gimbal export-controller`` end to end: the folder it writes builds and checks itself, and
the C controller closing the simulated loop gives the simulation's tracking error."""

from __future__ import annotations

import json
import shutil
import subprocess

import pytest
from random_nets import random_net_file  # the shared random net file

from scenarios import load_scenario
from scenarios.cli import main
from scenarios.export import DOUBLE_TOLERANCE, export_controller

pytestmark = pytest.mark.skipif(shutil.which("make") is None or shutil.which("cc") is None,
                                reason="needs make and a C compiler")


@pytest.fixture(scope="module")
def net_file(tmp_path_factory):
    """A random net (seeded) fed the base motion, of a few rad/s^2."""
    return random_net_file(tmp_path_factory.mktemp("net"), 5)


def test_cli_single_nn_adrc_export_checks(net_file, tmp_path, capsys):
    out = tmp_path / "export"
    code = main(["export-controller", "example1_imu", "--controller", "nn_adrc", "--weights",
                 str(net_file), "--precision", "single", "--duration", "0.3",
                 "--bench-steps", "20000", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    for name in ("gimbal_ctrl.h", "gimbal_ctrl.c", "main.c", "check.c", "Makefile",
                 "README.md", "recording.bin", "recording.json", "report.json"):
        assert (out / name).is_file(), name
    subprocess.run(["make", "-s", "-C", str(out), "clean"], check=True)
    subprocess.run(["make", "-s", "-C", str(out)], check=True, capture_output=True)
    proc = subprocess.run(["make", "-s", "-C", str(out), "check"], capture_output=True,
                          text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    report = json.loads((out / "report.json").read_text())
    assert 0 < report["replay_max_rel_err"] <= report["replay_tolerance"]
    for axis in ("azimuth", "elevation"):
        assert abs(report["sil_mte_deg"][axis] - report["sim_mte_deg"][axis]) <= 2e-3
    ns = report["host_step_ns"]
    assert 0 < ns["median"] <= ns["p99"] <= ns["max"]
    assert report["host_bench_steps"] == 20000
    assert "mcu" not in report or set(report["mcu"]) >= {"flash_bytes", "ram_bytes"}
    assert subprocess.run([str(out / "example")], capture_output=True, check=False
                          ).returncode == 0


def test_double_sil_gives_the_simulations_mte(tmp_path):
    scenario = load_scenario("example1_imu").with_duration(0.4, "test")
    report = export_controller(scenario, "ctm_adrc", tmp_path / "x", "double", bench_steps=0)
    assert report["replay_max_rel_err"] <= DOUBLE_TOLERANCE
    for axis in ("azimuth", "elevation"):
        assert report["sim_mte_deg"][axis] > 1e-3                  # a real tracking error
        assert report["sil_mte_deg"][axis] == pytest.approx(report["sim_mte_deg"][axis],
                                                            rel=0, abs=1e-9)


@pytest.mark.parametrize(("args", "message"), [
    (["example2_switch", "--controller", "adrc"], "plant switch"),
    (["example1_imu", "--controller", "ctm_adrc_ideal"], "invalid choice"),
    (["example1_imu", "--controller", "adrc", "--bench-steps", "-1"], "--bench-steps"),
])
def test_export_errors_name_the_option(tmp_path, capsys, args, message):
    try:
        code = main(["export-controller", *args, "--out", str(tmp_path / "o")])
    except SystemExit as exc:                  # argparse's own errors
        code = exc.code
    assert code == 2
    assert message in capsys.readouterr().err


def test_export_refuses_a_foreign_folder(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("mine")
    code = main(["export-controller", "example1_imu", "--controller", "adrc", "--duration",
                 "0.05", "--out", str(tmp_path)])
    assert code == 2
    assert "--out" in capsys.readouterr().err
    assert (tmp_path / "notes.txt").read_text() == "mine"
