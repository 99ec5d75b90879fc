"""Start-up cost: the ``gimbal`` command and the loop side import no torch."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _modules_after(code: str) -> set[str]:
    out = subprocess.run([sys.executable, "-c", code + "\nimport sys\nprint(*sys.modules)"],
                         cwd=ROOT, capture_output=True, text=True, check=True)
    return set(out.stdout.split())


def test_cli_and_controllers_do_not_import_torch() -> None:
    mods = _modules_after("import scenarios.cli, adaptive.controllers, adaptive.nn.layout\n"
                          "from adaptive.nn import MlpLayout, casadi_mlp, PAPER_INPUTS")
    assert "scenarios.cli" in mods and "adaptive.controllers.nn_adrc" in mods
    assert "torch" not in mods
    assert "safetensors" not in mods


def test_a_run_without_a_network_does_not_import_torch(tmp_path) -> None:
    mods = _modules_after("from scenarios.cli import main\n"
                          f"assert main(['run', 'example1', '--duration', '0.05', '--quiet', "
                          f"'--controllers', 'adrc', '--out', {str(tmp_path)!r}]) == 0")
    assert "scenarios.adaptation" in mods and "torch" not in mods


def test_listing_and_reading_a_scenario_with_a_trainer_do_not_import_torch() -> None:
    # example2 has an [online] table: its settings are checked, the trainer is not imported
    mods = _modules_after("from scenarios.cli import main\n"
                          "from scenarios import load_scenario\n"
                          "assert load_scenario('example2').name == 'example2'\n"
                          "assert main(['list']) == 0")
    assert "adaptive.nn.online_config" in mods
    assert "adaptive.nn.online" not in mods and "torch" not in mods


def test_lazy_nn_names_still_resolve() -> None:
    mods = _modules_after("from adaptive.nn import MlpCompensator, load_compensator\n"
                          "import adaptive.nn as nn\n"
                          "assert nn.MlpCompensator is MlpCompensator\n"
                          "assert 'fit_compensator' in dir(nn)\n"
                          "assert all(hasattr(nn, k) for k in nn.__all__)")
    assert "torch" in mods
