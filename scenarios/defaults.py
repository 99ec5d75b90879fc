"""Defaults that the ``gimbal`` command shows in its help, in a module that imports nothing.

Building the argument parser needs them; importing the modules that use them (the scenario
loader, the campaign executor) would cost seconds of imports for ``gimbal --help``.
"""

__all__ = ["MAX_DURATION_S", "CAMPAIGN_BATCH"]

#: Longest run accepted unless raised explicitly (``load_scenario(max_duration=...)``,
#: ``gimbal run --max-duration``) [s]: an hour at 1 ms is 3.6 million steps.
MAX_DURATION_S = 3600.0
#: Runs per campaign task: enough to amortise the task overhead, few enough to balance the
#: workers.
CAMPAIGN_BATCH = 4
