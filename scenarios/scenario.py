"""Scenario files: one TOML file = one experiment (plant, controller model, timing, inputs).

Layout (every key required; unknown keys are errors naming the file and the field)::

    description = "..."
    duration_s = 10.0
    controllers = ["adrc"]                 # run by default; the CLI may choose others

    [plant]
    params = "paper"                       # codegen table (name or path)
    params_overrides = ["example2_distorted"]   # [] or table names applied in order
    hardware = "paper_hardware"            # adaptive table
    disturbance_scale = [1.0, 1.0]         # Eq. 7 factors [azimuth, elevation]

    [nominal]                              # the controllers' model (CTM)
    params = "paper"
    ideal = true                           # drop products of inertia (the paper's ideal CTM)

    [timing]
    mode = "continuous"                    # or "discrete"
    dt_s = 0.001
    delay_steps = 1                        # discrete mode computation delay [samples]
    substeps = 0                           # RK4 sub-steps per step, 0 = automatic

    [reference]                            # scenarios.signals
    kind = "sine"
    ...

    [base_motion]                          # adaptive.base_motion.base_motion_from_config
    kind = "synthetic"
    ...

    [sensors]
    noise_seed = 7                         # encoder noise stream (std from the hardware table)

    [controller_overrides]                 # optional entries replacing controllers.toml ones
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from adaptive.loop import TIMING_LIMITS, TIMING_MODES
from codegen import validation as check
from codegen.validation import ParameterError, merge_tables, read_table

__all__ = ["Scenario", "load_scenario", "discover", "check_timing", "check_whole_steps",
           "SCENARIO_DIR"]

SCENARIO_DIR = Path(__file__).resolve().parent
_TOP = {"description", "duration_s", "controllers", "plant", "nominal", "timing", "reference",
        "base_motion", "sensors", "controller_overrides"}
_SECTIONS = {
    "plant": {"params", "params_overrides", "hardware", "disturbance_scale"},
    "nominal": {"params", "ideal"},
    "timing": {"mode", "dt_s", "delay_steps", "substeps"},
    "sensors": {"noise_seed"},
}


@dataclass(frozen=True)
class Scenario:
    """A validated scenario file (tables still in file units; loaders convert them)."""

    name: str
    """File stem, e.g. ``example1``."""
    path: Path
    """The file."""
    description: str
    duration: float
    """Length of the run [s]."""
    controllers: tuple[str, ...]
    """Controllers run by default."""
    plant: dict[str, Any]
    nominal: dict[str, Any]
    timing: dict[str, Any]
    reference: dict[str, Any]
    base_motion: dict[str, Any]
    sensors: dict[str, Any]
    controller_overrides: dict[str, Any] = field(default_factory=dict)

    def with_changes(self, **sections: Mapping[str, Any]) -> Scenario:
        """A copy with the given sections' entries replaced (e.g. ``timing={"mode": ...}``)."""
        data = {k: getattr(self, k) for k in self.__dataclass_fields__}
        for key, value in sections.items():
            if key not in data or not isinstance(data[key], dict):
                raise ValueError(f"{self.path.name}: no section {key!r} to change")
            data[key] = merge_tables(data[key], value)
        return Scenario(**data)


def check_timing(timing: Mapping[str, Any], src: str) -> float:
    """Check a ``[timing]`` table's values (the ranges of :class:`adaptive.loop.LoopConfig`);
    returns ``dt_s`` [s]."""
    check.choice(timing["mode"], f"{src}: timing.mode", TIMING_MODES)
    lo, hi = TIMING_LIMITS["dt"]
    dt = check.number(timing["dt_s"], f"{src}: timing.dt_s", lo, hi, lo_open=True, unit="s")
    for key in ("delay_steps", "substeps"):
        lo, hi = TIMING_LIMITS[key]
        check.integer(timing[key], f"{src}: timing.{key}", int(lo), int(hi))
    return dt


def check_whole_steps(duration: float, dt: float, where: str) -> int:
    """Number of steps ``dt`` [s] in ``duration`` [s]; an error unless it is a whole number."""
    steps = duration / dt
    if abs(steps - round(steps)) > 1e-9 * steps:
        raise ParameterError(f"{where}: duration_s = {duration!r} is not a whole number of steps "
                             f"of timing.dt_s = {dt!r}")
    return int(round(steps))


def discover() -> list[str]:
    """Names of the scenarios shipped in ``scenarios/``."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def load_scenario(name: str | Path) -> Scenario:
    """Load and validate a scenario by name (``example1``) or path.

    Raises
    ------
    ParameterError
        If the file is missing or a key is missing, unknown or out of range.
    """
    path = Path(name)
    if not (path.suffix == ".toml" and path.is_file()):
        path = SCENARIO_DIR / f"{name}.toml"
        if not path.is_file():
            raise ParameterError(f"no scenario {str(name)!r}; shipped: {discover()}")
    raw = read_table(path)
    src = path.name
    check.require_keys(raw, _TOP - {"controller_overrides"}, src,
                       optional={"controller_overrides"})
    for section, keys in _SECTIONS.items():
        check.require_keys(raw[section], keys, src, section=section)
    description = check.string(raw["description"], f"{src}: description")
    duration = check.number(raw["duration_s"], f"{src}: duration_s", 0.0, 3600.0, lo_open=True,
                            unit="s")
    ctrls = raw["controllers"]
    if not isinstance(ctrls, list) or not ctrls or not all(isinstance(c, str) for c in ctrls):
        raise ParameterError(f"{src}: controllers = {ctrls!r} must be a non-empty list of names")
    check.numbers(raw["plant"]["disturbance_scale"], f"{src}: plant.disturbance_scale", 2,
                  ("azimuth", "elevation"), lo=0.0)
    overrides_list = raw["plant"]["params_overrides"]
    if not isinstance(overrides_list, list) or not all(isinstance(t, str) for t in overrides_list):
        raise ParameterError(f"{src}: plant.params_overrides = {overrides_list!r} must be a list "
                             "of table names")
    check.boolean(raw["nominal"]["ideal"], f"{src}: nominal.ideal")
    dt = check_timing(raw["timing"], src)
    check_whole_steps(duration, dt, src)
    check.integer(raw["sensors"]["noise_seed"], f"{src}: sensors.noise_seed", 0)
    overrides = raw.get("controller_overrides", {})
    if not isinstance(overrides, Mapping):
        raise ParameterError(f"{src}: controller_overrides = {overrides!r} must be a table")
    return Scenario(name=path.stem, path=path, description=description,
                    duration=duration, controllers=tuple(ctrls),
                    plant=dict(raw["plant"]), nominal=dict(raw["nominal"]),
                    timing=dict(raw["timing"]), reference=dict(raw["reference"]),
                    base_motion=dict(raw["base_motion"]), sensors=dict(raw["sensors"]),
                    controller_overrides=dict(overrides))
