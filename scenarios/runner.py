"""Run a scenario: build plant, controllers and inputs from its file, simulate, measure.

Every run also measures its **floor**: the same loop with zero joint disturbance, the base at
rest and no sensor noise. What remains is the error that the controller structure and timing
alone cause; no disturbance compensator can go below it.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adaptive.base_motion import BaseMotion, at_rest, base_motion_from_config
from adaptive.controllers import CONTROLLERS, Controller
from adaptive.hardware import TABLE_DIR as HARDWARE_TABLES
from adaptive.hardware import load_hardware
from adaptive.loop import ClosedLoop, LoopConfig
from adaptive.plant import GimbalPlant
from adaptive.results import AXES, SimResult
from analysis.metrics import tracking_metrics
from codegen import GimbalParams, build_model, load_params
from codegen.validation import ParameterError, merge_tables, read_table

from .scenario import Scenario, check_timing, check_whole_steps
from .signals import reference_from_config

__all__ = ["ScenarioSetup", "ControllerRun", "setup_scenario", "make_controller",
           "simulate", "run_scenario", "controller_table"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ScenarioSetup:
    """Everything a scenario defines, loaded and in SI."""

    scenario: Scenario
    plant: GimbalPlant
    nominal: GimbalParams
    loop_config: LoopConfig
    t: NDArray[np.float64]
    """Step times including the final one, shape (n + 1,) [s]."""
    ref: NDArray[np.float64]
    """Reference at ``t``, shape (n + 1, 2) [rad]."""
    base: BaseMotion
    noise: NDArray[np.float64]
    """Encoder noise per step, shape (n, 2) [rad]."""


@dataclass
class ControllerRun:
    """One controller on one scenario: the run, its floor run and their metrics."""

    result: SimResult
    floor: SimResult
    metrics: dict[str, Any]


def setup_scenario(scenario: Scenario) -> ScenarioSetup:
    """Load the plant, the nominal model and the inputs a scenario names."""
    src = scenario.path.name
    model = build_model()
    params = load_params(scenario.plant["params"], overrides=scenario.plant["params_overrides"])
    scale = scenario.plant["disturbance_scale"]
    hardware = load_hardware(scenario.plant["hardware"], overrides={
        "disturbance": {"scale": {"azimuth": float(scale[0]), "elevation": float(scale[1])}}})
    plant = GimbalPlant(model, params, hardware)
    nominal = load_params(scenario.nominal["params"])
    if scenario.nominal["ideal"]:
        nominal = nominal.ideal()
    tm = scenario.timing
    dt = check_timing(tm, src)  # again: with_changes may have replaced entries
    loop_config = LoopConfig(dt=dt, mode=tm["mode"], delay_steps=tm["delay_steps"],
                             substeps=tm["substeps"])
    n = check_whole_steps(scenario.duration, dt, src)
    t = np.arange(n + 1, dtype=np.float64) * dt
    ref = reference_from_config(scenario.reference, t, src, params.for_limits)
    base = base_motion_from_config(scenario.base_motion, dt, scenario.duration, params.g,
                                   f"{src}: base_motion", base_dir=scenario.path.parent)
    if len(base) < n + 1:
        raise ParameterError(f"{src}: base motion covers {base.duration:.3f} s, the scenario "
                             f"needs {scenario.duration:.3f} s")
    rng = np.random.default_rng(scenario.sensors["noise_seed"])
    noise = rng.normal(0.0, hardware.encoder.noise_std, (n, 2))
    return ScenarioSetup(scenario, plant, nominal, loop_config, t, ref, base, noise)


def controller_table(name: str, scenario: Scenario) -> dict[str, Any]:
    """The controller's configuration: shipped defaults, their discrete-mode entries if the
    scenario runs discrete, then the scenario's own overrides."""
    defaults = read_table(HARDWARE_TABLES / "controllers.toml")
    if name not in defaults:
        raise ParameterError(f"controllers.toml has no configuration for {name!r}")
    table = defaults[name]
    if scenario.timing["mode"] == "discrete":
        table = merge_tables(table, defaults.get(f"{name}_discrete", {}))
    return merge_tables(table, scenario.controller_overrides.get(name, {}))


def make_controller(name: str, setup: ScenarioSetup) -> Controller:
    """Build the named controller for a scenario (see ``adaptive.controllers.CONTROLLERS``)."""
    if name not in CONTROLLERS:
        raise ParameterError(f"unknown controller {name!r}; available: {sorted(CONTROLLERS)}")
    config_cls, controller_cls = CONTROLLERS[name]
    config = config_cls.from_dict(controller_table(name, setup.scenario),
                                  f"controllers.toml [{name}]")
    return controller_cls(config, setup.plant.model, setup.plant.torque_limits,
                          setup.loop_config)


def _events(t: NDArray[np.float64], contact: NDArray[np.float64]) -> list[dict[str, Any]]:
    events = []
    for j, axis in enumerate(AXES):
        onsets = np.flatnonzero(np.diff(np.concatenate([[0.0], contact[:, j]])) > 0.5)
        events += [{"kind": "end_stop", "axis": axis, "t": float(t[k])} for k in onsets]
    return sorted(events, key=lambda e: e["t"])


def simulate(loop: ClosedLoop, setup: ScenarioSetup, floor: bool = False,
             compiled: bool = True, progress: Callable[[int, int], None] | None = None
             ) -> SimResult:
    """One run of ``loop`` on the scenario's inputs (``floor``: no disturbance, base at rest)."""
    plant = setup.plant
    n = setup.noise.shape[0]
    if floor:
        base = at_rest(setup.scenario.duration, setup.loop_config.dt).values[: n + 1]
        k_dist = np.zeros_like(plant.k_dist())
        noise = np.zeros_like(setup.noise)
    else:
        base = setup.base.values[: n + 1]
        k_dist = plant.k_dist()
        noise = setup.noise
    x0 = loop.initial_state(setup.ref[0])
    out = loop.run(x0, setup.ref, base, noise, plant.p(), setup.nominal.to_vector(), k_dist,
                   loop.controller.params(), compiled=compiled, progress=progress)
    meta = {"scenario": setup.scenario.name, "controller": loop.controller.name,
            "controller_config": loop.controller.config_dict(),
            "timing": {"mode": loop.config.mode, "dt_s": loop.config.dt,
                       "delay_steps": loop.delay, "substeps": loop.n_sub},
            "plant": plant.params.source, "hardware": plant.hardware.source,
            "nominal": setup.nominal.source, "base_motion": setup.base.source,
            "floor": floor}
    result = SimResult(out.t, out.signals, meta, out.status, out.message)
    result.events = _events(result.t, result.signals["contact"])
    for event in result.events:
        log.warning("end stop touched: %s at t = %.4f s", event["axis"], event["t"])
    return result


def run_scenario(scenario: Scenario, controllers: list[str] | None = None,
                 compiled: bool = True, with_floor: bool = True,
                 progress: Callable[[str, int, int], None] | None = None,
                 setup: ScenarioSetup | None = None) -> dict[str, ControllerRun]:
    """Run each controller on the scenario (and its floor); return runs and metrics.

    ``setup`` reuses an already loaded :func:`setup_scenario` of the same scenario.
    """
    setup = setup or setup_scenario(scenario)
    runs = {}
    for name in controllers or list(scenario.controllers):
        controller = make_controller(name, setup)
        loop = ClosedLoop(setup.plant, controller, setup.loop_config)

        def report(done: int, total: int, name: str = name) -> None:
            if progress is not None:
                progress(name, done, total)

        result = simulate(loop, setup, compiled=compiled, progress=report)
        floor = simulate(loop, setup, floor=True, compiled=compiled) if with_floor else result
        metrics: dict[str, Any] = tracking_metrics(result, allow_diverged=True)
        metrics["floor_mte_deg"] = tracking_metrics(floor, allow_diverged=True)["mte_deg"]
        metrics["status"] = result.status
        if result.message:
            metrics["message"] = result.message
        runs[name] = ControllerRun(result, floor, metrics)
    return runs
