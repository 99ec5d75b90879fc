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
    substeps = 0                           # integration steps per control step, 0 = automatic
    scheme = "etdrk4"                      # optional: "etdrk4" (default) or "rk4" (checking)
    ref_scheme = "flow"                    # optional: the TD by its flow (default) or "rk4"

    [reference]                            # scenarios.signals
    kind = "sine"
    ...

    [base_motion]                          # adaptive.base_motion.base_motion_from_config
    kind = "synthetic"
    ...

    [sensors]
    noise_seed = 7                         # encoder noise stream (std from the hardware table)
    imu = {...}                            # optional: the controllers see the base through an
                                           # IMU (adaptive.imu.ImuModel fields)

    [controller_overrides]                 # optional entries replacing controllers.toml ones

Optional sections for adaptation (:mod:`scenarios.adaptation`)::

    [switch]                               # the plant changes at t_s (a rollout-input change)
    t_s = 3.0
    params_overrides = ["example2_distorted"]
    disturbance_scale = [2.0, 3.0]

    [learning]                             # NN-ADRC roles run under their own names
    adapted_from_s = 5.0                   # mte_deg_adapted: MTE from here to the end
    [learning.nn_adrc_online]
    controller = "nn_adrc"
    weights = "training"                   # training scenario (or .safetensors file)
    online = true                          # trained online ([online], OnlineConfig)
    switch = { t_s = 3.0, weights = "training_example2" }   # optional: offline net switch

    [online]                               # adaptive.nn.OnlineConfig fields, detector table

Optional runtime assurance of the assisted controllers: without the table they run
unmonitored, as in the paper; with it (every key optional; defaults in
:class:`adaptive.controllers.monitor.MonitorConfig`)::

    [monitor]
    enabled = true
    error_bound_deg = [0.5, 0.5]           # |ref - encoder| per axis [deg]
    size_share = 0.4                       # assist torque / drive torque limit
    rate_share_per_s = 20.0                # its change [torque limit per s]
    envelope_margin = 0.25                 # net inputs beyond the training range [range]
    dwell_s = 0.1                          # checks held before (re-)arming [s]
    blend_s = 0.05                         # authority ramp and weight blend [s]
    max_trips = 3                          # then the assist is off for the run

Optional sensor faults (:mod:`scenarios.faults`: a stuck encoder, an encoder spike, IMU
dropout, bias step and gyro scale error)::

    [faults]
    encoder_stuck = { t_s = 2.0, duration_s = 0.05, axis = "azimuth" }
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from adaptive.controllers import CONTROLLERS, MonitorConfig
from adaptive.hardware import TABLE_DIR as HARDWARE_TABLES
from adaptive.imu import ImuModel
from adaptive.loop import REF_SCHEMES, SCHEMES, TIMING_LIMITS, TIMING_MODES
from codegen import validation as check
from codegen.params import TABLE_DIR as PARAM_TABLES
from codegen.validation import ParameterError, merge_tables, read_table

from .defaults import MAX_DURATION_S

__all__ = ["Scenario", "load_scenario", "discover", "training_scenarios", "check_timing",
           "check_duration", "check_controllers_table", "SCENARIO_DIR", "MAX_DURATION_S",
           "CONTROLLERS_TABLE"]

SCENARIO_DIR = Path(__file__).resolve().parent
#: The shipped controller configurations (``adaptive/tables/controllers.toml``).
CONTROLLERS_TABLE = HARDWARE_TABLES / "controllers.toml"
_TOP = {"description", "duration_s", "controllers", "plant", "nominal", "timing", "reference",
        "base_motion", "sensors", "controller_overrides"}
#: Keys a section may leave out, with their defaults.
_OPTIONAL = {"timing": {"scheme": "etdrk4", "ref_scheme": "flow"}}
#: Top-level sections a scenario may leave out.
_OPTIONAL_SECTIONS = {"controller_overrides", "switch", "learning", "online", "monitor",
                      "faults"}
_ROLE_KEYS = {"controller", "weights", "online"}
_SECTIONS = {
    "plant": {"params", "params_overrides", "hardware", "disturbance_scale"},
    "nominal": {"params", "ideal"},
    "timing": {"mode", "dt_s", "delay_steps", "substeps"},
}
#: Required keys of [sensors]; ``imu`` (:class:`adaptive.imu.ImuModel`) is optional.
_SENSORS = {"noise_seed"}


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
    switch: dict[str, Any] = field(default_factory=dict)
    """Plant switch (``t_s``, ``params_overrides``, ``disturbance_scale``), or empty."""
    learning: dict[str, Any] = field(default_factory=dict)
    """``adapted_from_s`` and the NN-ADRC roles by name, or empty."""
    online: dict[str, Any] = field(default_factory=dict)
    """The online trainer's table (:class:`adaptive.nn.OnlineConfig`), or empty."""
    faults: dict[str, Any] = field(default_factory=dict)
    """The sensor faults (:mod:`scenarios.faults`), or empty."""
    monitor: dict[str, Any] | None = None
    """The runtime-assurance table (:class:`adaptive.controllers.MonitorConfig`; an empty
    table: its defaults), or None without one (no monitoring)."""
    controllers_table: Path = CONTROLLERS_TABLE
    """The controller configurations the scenario's overrides apply to (the shipped
    ``controllers.toml``, or a user's table: ``gimbal run --controllers-table``)."""

    @property
    def roles(self) -> dict[str, dict[str, Any]]:
        """The NN-ADRC roles of ``[learning]`` (name -> table)."""
        return {k: v for k, v in self.learning.items() if k != "adapted_from_s"}

    def with_duration(self, duration: Any, where: str,
                      max_duration: float = MAX_DURATION_S) -> Scenario:
        """A copy running ``duration`` [s], checked like ``duration_s`` (``where`` names the
        option or field that set it, e.g. ``"--duration"``)."""
        value = check_duration(duration, where, float(self.timing["dt_s"]), max_duration)
        return dataclasses.replace(self, duration=value)

    def with_controllers_table(self, path: str | Path, where: str) -> Scenario:
        """A copy whose controllers come from the table ``path`` (checked by
        :func:`check_controllers_table`; ``where`` names the option, e.g.
        ``"--controllers-table"``)."""
        return dataclasses.replace(self, controllers_table=check_controllers_table(path, where))

    def with_changes(self, **sections: Mapping[str, Any]) -> Scenario:
        """A copy with the given sections' entries replaced (e.g. ``timing={"mode": ...}``)."""
        data = {k: getattr(self, k) for k in self.__dataclass_fields__}
        for key, value in sections.items():
            if key not in data or not isinstance(data[key], dict):
                raise ValueError(f"{self.path.name}: no section {key!r} to change")
            data[key] = merge_tables(data[key], value)
        return Scenario(**data)


def check_controllers_table(path: str | Path, where: str) -> Path:
    """A controllers table file (the layout of ``adaptive/tables/controllers.toml``): an
    existing TOML file whose ``[adrc]`` table is present.

    Raises
    ------
    ParameterError
        Naming ``where`` and the file when it is missing, not TOML or has no ``[adrc]``.
    """
    p = Path(path)
    if not p.is_file():
        raise ParameterError(f"{where} {path}: no such file (a controllers table in the layout "
                             f"of {CONTROLLERS_TABLE.name})")
    try:
        raw = read_table(p)
    except ParameterError as exc:
        raise ParameterError(f"{where}: {exc}") from None
    if not isinstance(raw.get("adrc"), Mapping):
        raise ParameterError(f"{where} {path}: has no [adrc] table (found: "
                             f"{sorted(k for k, v in raw.items() if isinstance(v, Mapping))})")
    return p.resolve()


def check_timing(timing: Mapping[str, Any], src: str) -> float:
    """Check a ``[timing]`` table's values (the ranges of :class:`adaptive.loop.LoopConfig`);
    returns ``dt_s`` [s]."""
    check.choice(timing["mode"], f"{src}: timing.mode", TIMING_MODES)
    lo, hi = TIMING_LIMITS["dt"]
    dt = check.number(timing["dt_s"], f"{src}: timing.dt_s", lo, hi, lo_open=True, unit="s")
    for key in ("delay_steps", "substeps"):
        lo, hi = TIMING_LIMITS[key]
        check.integer(timing[key], f"{src}: timing.{key}", int(lo), int(hi))
    if "scheme" in timing:
        check.choice(timing["scheme"], f"{src}: timing.scheme", SCHEMES)
    if "ref_scheme" in timing:
        check.choice(timing["ref_scheme"], f"{src}: timing.ref_scheme", REF_SCHEMES)
    return dt


def _whole_steps(duration: float, dt: float, field: str) -> int:
    steps = duration / dt
    if abs(steps - round(steps)) > 1e-9 * steps:
        raise ParameterError(f"{field} = {duration!r} is not a whole number of steps "
                             f"of timing.dt_s = {dt!r}")
    return int(round(steps))


def check_duration(value: Any, where: str, dt: float,
                   max_duration: float | None = MAX_DURATION_S) -> float:
    """A run length [s]: a number in ``(0, max_duration]`` and a whole number of steps ``dt``.

    ``where`` is ``"<file>: duration_s"`` or the option that set it (``"--duration"``);
    ``max_duration = None`` sets no upper bound (a duration already accepted upstream).
    """
    limit = (None if max_duration is None else
             check.number(max_duration, "max_duration", 0.0, lo_open=True, unit="s"))
    duration = check.number(value, where, 0.0, lo_open=True, unit="s")
    if limit is not None and duration > limit:
        raise ParameterError(f"{where} = {value!r} out of range (0, {limit:g}] s: a longer run "
                             "needs the limit raised explicitly (gimbal run --max-duration, "
                             "load_scenario(max_duration=...))")
    _whole_steps(duration, dt, where)
    return duration


def _table_refs(raw: Mapping[str, Any], src: str) -> None:
    """Every table the scenario names must exist (the message names the field)."""
    plant, nominal = raw["plant"], raw["nominal"]
    check.table_path(plant["params"], PARAM_TABLES, where=f"{src}: plant.params")
    for i, name in enumerate(plant["params_overrides"]):
        check.table_path(name, PARAM_TABLES, where=f"{src}: plant.params_overrides[{i}]")
    check.table_path(plant["hardware"], HARDWARE_TABLES, "hardware table",
                     where=f"{src}: plant.hardware")
    check.table_path(nominal["params"], PARAM_TABLES, where=f"{src}: nominal.params")


def discover() -> list[str]:
    """Names of the scenarios shipped in ``scenarios/``."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def load_scenario(name: str | Path, max_duration: float = MAX_DURATION_S) -> Scenario:
    """Load and validate a scenario by name (``example1``) or path.

    ``max_duration`` [s] bounds ``duration_s`` (raise it on purpose for long runs).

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
    check.require_keys(raw, _TOP - _OPTIONAL_SECTIONS, src, optional=_OPTIONAL_SECTIONS)
    for section, keys in _SECTIONS.items():
        optional = _OPTIONAL.get(section, {})
        if isinstance(raw[section], Mapping):
            raw[section] = {**optional, **raw[section]}
        check.require_keys(raw[section], keys, src, section=section, optional=set(optional))
    description = check.string(raw["description"], f"{src}: description")
    ctrls = raw["controllers"]
    if not isinstance(ctrls, list) or not ctrls:
        raise ParameterError(f"{src}: controllers = {ctrls!r} must be a non-empty list of names")
    dt = check_timing(raw["timing"], src)
    duration = check_duration(raw["duration_s"], f"{src}: duration_s", dt, max_duration)
    roles = _check_adaptation(raw, src, dt, duration)
    for i, ctrl in enumerate(ctrls):
        check.choice(ctrl, f"{src}: controllers[{i}]", [*CONTROLLERS, *roles])
    check.numbers(raw["plant"]["disturbance_scale"], f"{src}: plant.disturbance_scale", 2,
                  ("azimuth", "elevation"), lo=0.0)
    overrides_list = raw["plant"]["params_overrides"]
    if not isinstance(overrides_list, list) or not all(isinstance(t, str) for t in overrides_list):
        raise ParameterError(f"{src}: plant.params_overrides = {overrides_list!r} must be a list "
                             "of table names")
    _table_refs(raw, src)
    check.boolean(raw["nominal"]["ideal"], f"{src}: nominal.ideal")
    check.require_keys(raw["sensors"], _SENSORS, src, section="sensors", optional={"imu"})
    check.integer(raw["sensors"]["noise_seed"], f"{src}: sensors.noise_seed", 0)
    if "imu" in raw["sensors"]:
        try:
            ImuModel.from_dict(raw["sensors"]["imu"], f"{src}: sensors.imu")
        except ValueError as exc:
            raise ParameterError(str(exc)) from None
    overrides = raw.get("controller_overrides", {})
    if not isinstance(overrides, Mapping):
        raise ParameterError(f"{src}: controller_overrides = {overrides!r} must be a table")
    for ctrl in overrides:
        check.choice(ctrl, f"{src}: controller_overrides.{ctrl}", CONTROLLERS)
    monitor = raw.get("monitor")
    if monitor is not None:
        if not isinstance(monitor, Mapping):
            raise ParameterError(f"{src}: monitor = {monitor!r} must be a table")
        MonitorConfig.from_dict(monitor, f"{src}: monitor")
    faults = raw.get("faults", {})
    from .faults import SensorFaults

    SensorFaults.from_dict(faults, src, dt, duration, "imu" in raw["sensors"])
    return Scenario(name=path.stem, path=path, description=description,
                    duration=duration, controllers=tuple(ctrls),
                    plant=dict(raw["plant"]), nominal=dict(raw["nominal"]),
                    timing=dict(raw["timing"]), reference=dict(raw["reference"]),
                    base_motion=dict(raw["base_motion"]), sensors=dict(raw["sensors"]),
                    controller_overrides=dict(overrides), switch=dict(raw.get("switch", {})),
                    learning=dict(raw.get("learning", {})), online=dict(raw.get("online", {})),
                    faults=dict(faults), monitor=None if monitor is None else dict(monitor))


def training_scenarios() -> list[str]:
    """The shipped training scenarios (``training*.toml``): the nets a role may name."""
    return [name for name in discover() if name.startswith("training")]


def _weights_ref(value: Any, where: str) -> str:
    """A role's weights: a shipped training scenario's name or a ``.safetensors`` file
    (checked when the scenario loads, before any run)."""
    ref = check.string(value, where)
    if ref.endswith(".safetensors"):
        if not Path(ref).is_file():
            raise ParameterError(f"{where} = {ref!r}: no such weights file")
    elif ref not in training_scenarios():
        kind = "a scenario, but not a training scenario" if ref in discover() else "unknown"
        raise ParameterError(f"{where} = {ref!r} ({kind}): name a shipped training scenario "
                             f"{training_scenarios()} or a .safetensors file")
    return ref


def _check_adaptation(raw: Mapping[str, Any], src: str, dt: float, duration: float
                      ) -> list[str]:
    """Check ``[switch]``, ``[learning]`` and ``[online]``; return the role names."""
    def switch_time(value: Any, where: str) -> float:
        t = check.number(value, where, 0.0, duration, lo_open=True, hi_open=True, unit="s")
        _whole_steps(t, dt, where)
        return t

    if "switch" in raw:
        sw = raw["switch"]
        check.require_keys(sw, {"t_s", "params_overrides", "disturbance_scale"}, src,
                           section="switch")
        switch_time(sw["t_s"], f"{src}: switch.t_s")
        names = sw["params_overrides"]
        if not isinstance(names, list) or not all(isinstance(t, str) for t in names):
            raise ParameterError(f"{src}: switch.params_overrides = {names!r} must be a list of "
                                 "table names")
        for i, table in enumerate(names):
            check.table_path(table, PARAM_TABLES, where=f"{src}: switch.params_overrides[{i}]")
        check.numbers(sw["disturbance_scale"], f"{src}: switch.disturbance_scale", 2,
                      ("azimuth", "elevation"), lo=0.0)
    learning = raw.get("learning", {})
    if not isinstance(learning, Mapping):
        raise ParameterError(f"{src}: learning = {learning!r} must be a table")
    roles = [k for k in learning if k != "adapted_from_s"]
    if roles:
        if "adapted_from_s" not in learning:
            raise ParameterError(f"{src}: missing field(s) ['learning.adapted_from_s']")
        check.number(learning["adapted_from_s"], f"{src}: learning.adapted_from_s", 0.0,
                     duration, hi_open=True, unit="s")
    online = False
    for role in roles:
        where = f"{src}: learning.{role}"
        table = learning[role]
        check.require_keys(table, _ROLE_KEYS, src, section=f"learning.{role}",
                           optional={"switch"})
        if role in CONTROLLERS:
            raise ParameterError(f"{where}: a role may not reuse the controller name {role!r}")
        check.choice(table["controller"], f"{where}.controller", ["nn_adrc"])
        _weights_ref(table["weights"], f"{where}.weights")
        online |= check.boolean(table["online"], f"{where}.online")
        if "switch" in table:
            check.require_keys(table["switch"], {"t_s", "weights"}, src,
                               section=f"learning.{role}.switch")
            switch_time(table["switch"]["t_s"], f"{where}.switch.t_s")
            _weights_ref(table["switch"]["weights"], f"{where}.switch.weights")
    if online and "online" not in raw:
        raise ParameterError(f"{src}: a role has online = true but there is no [online] table")
    if "online" in raw:
        from adaptive.nn import OnlineConfig

        try:
            OnlineConfig.from_dict(raw["online"], f"{src}: online")
        except ValueError as exc:
            raise ParameterError(str(exc)) from None
    return roles
