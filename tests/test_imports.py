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


def test_cli_imports_none_of_the_heavy_stacks() -> None:
    # `gimbal --help` pays only for what building the parser needs
    mods = _modules_after("import scenarios.cli\nscenarios.cli.build_parser()")
    assert "scenarios.cli" in mods
    heavy = {"control", "torch", "dask", "distributed", "optuna", "matplotlib", "sympy",
             "scipy.signal", "casadi", "h5py"}
    assert heavy.isdisjoint(mods), sorted(heavy & mods)


def test_lazy_package_names_resolve_to_their_modules() -> None:
    # every public name of a lazy package is its submodule's object, and dir() lists it
    code = ("import importlib\n"
            "for pkg in ('codegen', 'adaptive', 'analysis', 'scenarios'):\n"
            "    p = importlib.import_module(pkg)\n"
            "    assert set(p.__all__) <= set(dir(p)), pkg\n"
            "    for name in p.__all__:\n"
            "        value = getattr(p, name)\n"
            "        mod = getattr(value, '__module__', None)\n"
            "        assert mod is None or mod.startswith(pkg) or not callable(value), name\n"
            "from adaptive import ClosedLoop\n"
            "from adaptive.loop import ClosedLoop as direct\n"
            "assert ClosedLoop is direct\n"
            "try:\n"
            "    from scenarios import no_such_name\n"
            "except ImportError as exc:\n"
            "    assert 'no_such_name' in str(exc)\n"
            "else:\n"
            "    raise AssertionError('no ImportError')\n")
    mods = _modules_after(code)
    assert "scenarios.tune" in mods and "analysis.stability_report" in mods


def test_a_run_draws_its_figures_without_importing_matplotlib_here(tmp_path) -> None:
    # the forked figure process imports matplotlib and draws; this process never imports it
    mods = _modules_after("from scenarios.cli import main\n"
                          f"assert main(['run', 'example1', '--duration', '0.05', '--quiet', "
                          f"'--controllers', 'adrc', '--out', {str(tmp_path)!r}]) == 0")
    assert "scenarios.figures" in mods and "matplotlib" not in mods
    for name in ("tracking.png", "error.png", "adrc_torques.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name


def test_building_an_assisted_controller_imports_no_python_control() -> None:
    # the estimator's Kalman-Bucy gain comes from scipy's CARE solver, without python-control
    mods = _modules_after("from scenarios.runner import make_controller, setup_scenario\n"
                          "from scenarios.scenario import load_scenario\n"
                          "setup = setup_scenario(load_scenario('example1'))\n"
                          "assert make_controller('ctm_adrc', setup, None).estimator.n == 3")
    assert "adaptive.estimator" in mods
    assert "control" not in mods and "matplotlib" not in mods
