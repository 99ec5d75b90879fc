"""Stage 5: one data file = one experiment; the loader, the runner and the ``gimbal`` CLI."""

from .outputs import OutputOptions, estimate_run, run_to_files
from .runner import ControllerRun, ScenarioSetup, run_scenario, setup_scenario, simulate
from .scenario import Scenario, discover, load_scenario

__all__ = [
    "ControllerRun",
    "OutputOptions",
    "Scenario",
    "ScenarioSetup",
    "discover",
    "estimate_run",
    "load_scenario",
    "run_scenario",
    "run_to_files",
    "setup_scenario",
    "simulate",
]
