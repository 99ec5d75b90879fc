"""Stage 5: one data file = one experiment; the loader, the runner and the ``gimbal`` CLI."""

from .campaign import Campaign, discover_campaigns, load_campaign
from .campaign_exec import run_campaign
from .campaign_report import write_report
from .campaign_results import read_results
from .outputs import OutputOptions, estimate_run, run_to_files
from .runner import ControllerRun, ScenarioSetup, run_scenario, setup_scenario, simulate
from .scenario import Scenario, discover, load_scenario
from .tune import TuneSettings, run_tuning

__all__ = [
    "Campaign",
    "ControllerRun",
    "OutputOptions",
    "Scenario",
    "ScenarioSetup",
    "TuneSettings",
    "discover",
    "discover_campaigns",
    "estimate_run",
    "load_campaign",
    "load_scenario",
    "read_results",
    "run_campaign",
    "run_scenario",
    "run_to_files",
    "run_tuning",
    "setup_scenario",
    "simulate",
    "write_report",
]
