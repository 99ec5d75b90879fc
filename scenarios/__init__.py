"""Stage 5: one data file = one experiment; the loader, the runner and the ``gimbal`` CLI."""

from .runner import ControllerRun, ScenarioSetup, run_scenario, setup_scenario, simulate
from .scenario import Scenario, discover, load_scenario

__all__ = [
    "ControllerRun",
    "Scenario",
    "ScenarioSetup",
    "discover",
    "load_scenario",
    "run_scenario",
    "setup_scenario",
    "simulate",
]
