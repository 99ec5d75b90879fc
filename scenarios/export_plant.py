"""``gimbal export-plant``: a scenario's true plant as an FMI 2.0 co-simulation FMU.

The scenario gives the plant (rigid-body table and overrides, hardware table, Eq. 7 scale),
the control step and integration scheme, and the base motion that comes with the FMU as
``resources/base_motion.csv`` (its first :data:`BASE_CSV_MAX_S` seconds at most);
:func:`adaptive.embedded.fmu.write_plant_fmu` builds the FMU.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

from adaptive.embedded.fmu import PlantFmu, check_fmu_path, write_plant_fmu

from .runner import setup_scenario
from .scenario import Scenario

__all__ = ["export_plant", "model_identifier", "BASE_CSV_MAX_S"]

log = logging.getLogger(__name__)
#: Longest base motion written into the FMU [s] (a one-hour soak would be 0.7 GB of CSV).
BASE_CSV_MAX_S = 60.0


def model_identifier(scenario: Scenario) -> str:
    """``gimbal_plant_<scenario name>`` with characters outside ``[A-Za-z0-9_]`` as ``_``."""
    return "gimbal_plant_" + re.sub(r"\W", "_", scenario.name, flags=re.ASCII)


def export_plant(scenario: Scenario, out: Path) -> PlantFmu:
    """Write the FMU of ``scenario``'s true plant to ``out`` (a ``.fmu`` file).

    What a scenario has beyond its plant stays out of the FMU, with a warning where it
    changes the plant's behaviour: a plant switch (``[switch]``; the FMU is the plant before
    it) and sensor faults (``[faults]``; the FMU's encoders are fault-free). Encoder noise is
    off; the controllers, the reference and the IMU are not part of a plant.
    """
    out = check_fmu_path(out)
    setup = setup_scenario(scenario)
    src = scenario.path.name
    if scenario.switch:
        log.warning("%s: the FMU is the plant before the switch at t = %g s ([switch] is not "
                    "part of it)", src, float(scenario.switch["t_s"]))
    if scenario.faults:
        log.warning("%s: the FMU's encoders are fault-free ([faults] is not part of it)", src)
    loop = setup.loop_config
    n_base = setup.n + 1
    if setup.n * loop.dt > BASE_CSV_MAX_S:
        n_base = round(BASE_CSV_MAX_S / loop.dt) + 1
        log.warning("%s: resources/base_motion.csv holds the first %g s of the scenario's "
                    "%g s of base motion", src, BASE_CSV_MAX_S, setup.n * loop.dt)
    description = (f"True plant of scenario {scenario.name} ({scenario.description}): Eq. 1, "
                   "motors and current loops, Eq. 7, end stops, encoders (noise off); control "
                   f"step {loop.dt:g} s by {loop.scheme}")
    return write_plant_fmu(setup.plant, loop, out, model_identifier(scenario),
                           setup.base_stream.window(0, n_base), description,
                           stop_time=setup.n * loop.dt)
