"""Stage 5: one data file = one experiment; the loader, the runner and the ``gimbal`` CLI."""

from typing import TYPE_CHECKING

from codegen.lazy_names import lazy_names

if TYPE_CHECKING:
    from .campaign import Campaign, discover_campaigns, load_campaign
    from .campaign_exec import run_campaign
    from .campaign_report import write_report
    from .campaign_results import read_results
    from .outputs import OutputOptions, estimate_run, run_to_files
    from .runner import ControllerRun, ScenarioSetup, run_scenario, setup_scenario, simulate
    from .scenario import Scenario, discover, load_scenario
    from .tune import TuneSettings, run_tuning

# Imported on first use: `gimbal --help` must not pay for the campaign stack (Dask), the
# tuner (optuna) or the figures (matplotlib).
__getattr__, __dir__ = lazy_names(__name__, {
    "campaign": ("Campaign", "discover_campaigns", "load_campaign"),
    "campaign_exec": ("run_campaign",),
    "campaign_report": ("write_report",),
    "campaign_results": ("read_results",),
    "outputs": ("OutputOptions", "estimate_run", "run_to_files"),
    "runner": ("ControllerRun", "ScenarioSetup", "run_scenario", "setup_scenario", "simulate"),
    "scenario": ("Scenario", "discover", "load_scenario"),
    "tune": ("TuneSettings", "run_tuning"),
})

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
