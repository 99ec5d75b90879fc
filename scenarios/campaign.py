"""Campaign files: many runs of one scenario over what is not known exactly, or over gains.

A campaign (TOML, validated like a scenario; unknown or missing keys are errors naming the
file and the field) names a base scenario, the controllers, and what varies::

    description = "..."
    scenario = "example1"          # base scenario: name or path (relative to this file)
    controllers = ["adrc"]
    runs = 200                     # run ids 0 .. runs-1
    seed = 2026                    # campaign seed
    tolerance_deg = [0.15, 0.15]   # MTE bound [azimuth, elevation] for the share within it
    duration_s = 10.0              # optional: replaces the scenario's duration

    [vary.m_m]                     # one table per varied quantity; its name is its column
    target = "params.m_m"          # or a list of targets set to the same value
    how = "factor"                 # factor (x nominal), offset (+ nominal) or value
    distribution = "normal"        # uniform, loguniform, normal, integers, choice
    mean = 1.0
    std = 0.02
    low = 0.94                     # normal: optional bounds (truncated by redrawing)
    high = 1.06

    [vary.omega_o]
    target = ["controller.adrc.azimuth.omega_o", "controller.adrc.elevation.omega_o"]
    how = "value"
    grid = [25.0, 50.0, 100.0]     # a grid instead of a distribution

Targets (:data:`TARGET_KINDS`; values in the units of the tables they replace):

``scenario``
    The base scenario itself (grid or choice of scenario names).
``params.<field>`` / ``params.<field>.<x|y|z>`` / ``params.<J_a|J_m>.<xx|yy|zz|xy|xz|yz>``
    Rigid-body parameters of the true plant (kg, mm, kg m^2); the controllers keep their
    nominal model, so this is model uncertainty.
``scale.<azimuth|elevation>``
    The Eq. 7 disturbance factors.
``motor.<azimuth|elevation>.<field>``
    Motor constants (:class:`adaptive.motor.MotorParams`, SI). They shape the generated loop,
    so each distinct value compiles (and caches) its own loop: grid or choice only.
``encoder.noise_std_deg``
    Encoder noise standard deviation [deg].
``base_motion.<key>`` / ``sensors.noise_seed``
    Entries of the scenario's tables: base-motion seed or intensity, a flight log's
    ``start_s`` (a window of the log), the encoder-noise seed.
``controller.<name>.<key>`` / ``controller.<name>.<axis>.<key>``
    Entries of a controller's configuration (``controllers.toml`` after the scenario's
    overrides), e.g. the ADRC's ``omega_o``, ``omega_c`` or ``b0``: inputs of the compiled
    loop (``p_ctrl``), so a gain sweep compiles once. The assisted controllers (NN-ADRC,
    CTM-ADRC) run the ``adrc`` table's gains, so ``controller.adrc.*`` changes them too.

Run ``i`` takes grid point ``i mod G`` (``G`` the product of the grid sizes, the first grid
varying slowest) and draws each distribution from its own generator seeded
``[seed, i, crc32(name)]``: a pure function of the campaign seed, the run index and the
variable's name, so any run can be re-run alone by its id and adding a variable leaves the
others' draws unchanged.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from adaptive.controllers import CONTROLLERS
from adaptive.hardware import TABLE_DIR as HARDWARE_TABLES
from codegen import validation as check
from codegen.validation import ParameterError, read_table

from .scenario import SCENARIO_DIR, Scenario, load_scenario

__all__ = ["Campaign", "Variable", "load_campaign", "discover_campaigns", "CAMPAIGN_DIR",
           "TARGET_KINDS", "DISTRIBUTIONS", "MAX_RUNS"]

CAMPAIGN_DIR = SCENARIO_DIR / "campaigns"
#: The first part of a target and what it changes.
TARGET_KINDS = ("scenario", "params", "scale", "motor", "encoder", "base_motion", "sensors",
                "controller")
#: Distributions and their keys (besides ``target`` and ``how``): required, optional.
DISTRIBUTIONS: dict[str, tuple[set[str], set[str]]] = {
    "uniform": ({"low", "high"}, set()),
    "loguniform": ({"low", "high"}, set()),
    "normal": ({"mean", "std"}, {"low", "high"}),
    "integers": ({"low", "high"}, set()),
    "choice": ({"values"}, set()),
}
HOWS = ("factor", "offset", "value")
#: Largest run count of a campaign file.
MAX_RUNS = 10_000_000
_TOP = {"description", "scenario", "controllers", "runs", "seed", "tolerance_deg", "vary"}
_VECTORS = {"r_ab", "r_ma", "r_Ga", "r_Gm"}
_TENSORS = {"J_a", "J_m"}
_SCALARS = {"m_a", "m_m"}
_TENSOR_INDEX = {"xx": (0, 0), "yy": (1, 1), "zz": (2, 2), "xy": (0, 1), "xz": (0, 2),
                 "yz": (1, 2)}
_AXES = ("azimuth", "elevation")
_MOTOR_FIELDS = ("resistance", "inductance", "k_t", "k_e", "v_max", "i_max",
                 "current_bandwidth")
#: A truncated normal redraws at most this often before the draw is refused.
_MAX_REDRAWS = 1000


@dataclass(frozen=True)
class Variable:
    """One varied quantity of a campaign (a ``[vary.<name>]`` table)."""

    name: str
    """Column name in the results."""
    targets: tuple[str, ...]
    """Dotted targets set to the drawn value (see the module docstring)."""
    how: str
    """``factor`` (times the nominal value), ``offset`` (added to it) or ``value``."""
    kind: str
    """``grid`` or a distribution name (:data:`DISTRIBUTIONS`)."""
    spec: dict[str, Any]
    """The distribution's keys (``low``, ``high``, ``mean``, ``std``, ``values``) or
    ``{"values": grid}``."""

    @property
    def values(self) -> tuple[Any, ...] | None:
        """The finite set of values (grid or choice), else ``None``."""
        return tuple(self.spec["values"]) if "values" in self.spec else None

    @property
    def numeric(self) -> bool:
        """Numbers (not scenario names)."""
        return self.targets != ("scenario",)

    def draw(self, seed: int, run_id: int) -> float | int | str:
        """This variable's draw for run ``run_id`` (distributions only)."""
        rng = np.random.default_rng([seed, run_id, zlib.crc32(self.name.encode())])
        s = self.spec
        if self.kind == "choice":
            return s["values"][int(rng.integers(len(s["values"])))]
        if self.kind == "integers":
            return int(rng.integers(s["low"], s["high"], endpoint=True))
        if self.kind == "uniform":
            return float(rng.uniform(s["low"], s["high"]))
        if self.kind == "loguniform":
            return float(math.exp(rng.uniform(math.log(s["low"]), math.log(s["high"]))))
        lo, hi = s.get("low", -math.inf), s.get("high", math.inf)
        for _ in range(_MAX_REDRAWS):
            x = float(rng.normal(s["mean"], s["std"]))
            if lo <= x <= hi:
                return x
        raise ValueError(f"vary.{self.name}: no normal draw inside [{lo}, {hi}] in "
                         f"{_MAX_REDRAWS} tries (run {run_id})")


@dataclass(frozen=True)
class Campaign:
    """A validated campaign file."""

    name: str
    """File stem, e.g. ``robustness``."""
    path: Path
    description: str
    scenarios: dict[str, Scenario]
    """The base scenario(s) by name: one, or the values of a ``scenario`` grid or choice."""
    base: str
    """Name of the base scenario (the ``scenario`` field)."""
    controllers: tuple[str, ...]
    runs: int
    """Number of runs of the file (ids ``0 .. runs-1``)."""
    seed: int
    tolerance_deg: tuple[float, float]
    """MTE bound [deg] per axis of the share of runs within tolerance."""
    variables: tuple[Variable, ...]
    digest: str
    """Hash of everything that fixes the runs' results (keys the results for resuming)."""

    @property
    def grids(self) -> tuple[Variable, ...]:
        """The grid variables, in file order (the first varies slowest)."""
        return tuple(v for v in self.variables if v.kind == "grid")

    @property
    def grid_size(self) -> int:
        """Number of grid points ``G`` (1 without grids)."""
        return math.prod(len(v.spec["values"]) for v in self.grids)

    def draw(self, run_id: int) -> dict[str, Any]:
        """The values of run ``run_id``: its grid point and its draws (variable name -> value).

        A pure function of the file's contents and ``run_id``.
        """
        if not (isinstance(run_id, int | np.integer) and 0 <= run_id < MAX_RUNS):
            raise ValueError(f"{self.path.name}: run id {run_id!r} must be in [0, {MAX_RUNS})")
        grids = self.grids
        point = next(itertools.islice(
            itertools.product(*(v.spec["values"] for v in grids)),
            int(run_id) % self.grid_size, None)) if grids else ()
        values = dict(zip((v.name for v in grids), point, strict=True))
        for v in self.variables:
            if v.kind != "grid":
                values[v.name] = v.draw(self.seed, int(run_id))
        return {v.name: values[v.name] for v in self.variables}


def discover_campaigns() -> list[str]:
    """Names of the campaigns shipped in ``scenarios/campaigns/``."""
    return sorted(p.stem for p in CAMPAIGN_DIR.glob("*.toml"))


def _resolve(name: str | Path) -> Path:
    path = Path(name)
    if path.suffix == ".toml" and path.is_file():
        return path
    shipped = CAMPAIGN_DIR / f"{name}.toml"
    if shipped.is_file():
        return shipped
    raise ParameterError(f"no campaign {str(name)!r}: not a .toml file and not one of the "
                         f"shipped campaigns {discover_campaigns()}")


def _scenario(ref: Any, where: str, base_dir: Path, duration: float | None) -> Scenario:
    name = check.string(ref, where)
    local = base_dir / name
    try:
        sc = load_scenario(local if local.suffix == ".toml" and local.is_file() else name)
    except ParameterError as exc:
        raise ParameterError(f"{where}: {exc}") from None
    if duration is not None:
        sc = sc.with_duration(duration, f"{where.split(':')[0]}: duration_s")
    return sc


def _check_target(target: Any, where: str, sc: Scenario, finite: bool) -> str:
    """A target must name something the scenarios have (the message names the field)."""
    text = check.string(target, where)
    parts = text.split(".")
    kind = parts[0]
    if kind not in TARGET_KINDS:
        raise ParameterError(f"{where} = {text!r}: unknown target kind {kind!r}; allowed: "
                             f"{list(TARGET_KINDS)}")
    ok = False
    if kind == "scenario":
        ok = len(parts) == 1
    elif kind == "params" and len(parts) in (2, 3):
        f = parts[1]
        ok = ((f in _SCALARS and len(parts) == 2)
              or (f in _VECTORS and len(parts) == 3 and parts[2] in ("x", "y", "z"))
              or (f in _TENSORS and len(parts) == 3 and parts[2] in _TENSOR_INDEX))
    elif kind == "scale":
        ok = len(parts) == 2 and parts[1] in _AXES
    elif kind == "motor":
        ok = len(parts) == 3 and parts[1] in _AXES and parts[2] in _MOTOR_FIELDS
        if ok and not finite:
            raise ParameterError(f"{where} = {text!r}: motor constants shape the compiled "
                                 "loop (one compile per distinct value); use a grid or a "
                                 "choice, not a continuous distribution")
    elif kind == "encoder":
        ok = parts[1:] == ["noise_std_deg"]
    elif kind in ("base_motion", "sensors"):
        section = sc.base_motion if kind == "base_motion" else sc.sensors
        ok = len(parts) == 2 and parts[1] in section and parts[1] not in ("kind", "path")
    elif kind == "controller" and len(parts) >= 3:
        ok = parts[1] in CONTROLLERS      # e.g. the ADRC that an assisted controller runs
        if ok:
            from .runner import controller_table

            entry: Any = controller_table(parts[1], sc)
            for p in parts[2:]:
                ok = ok and isinstance(entry, Mapping) and p in entry
                entry = entry.get(p) if isinstance(entry, Mapping) else None
            ok = ok and isinstance(entry, int | float) and not isinstance(entry, bool)
    if not ok:
        raise ParameterError(f"{where} = {text!r}: no such quantity in scenario "
                             f"{sc.name!r} (see scenarios.campaign for the target forms)")
    return text


def _variable(name: str, raw: Any, src: str, scenarios: dict[str, Scenario]) -> Variable:
    where = f"{src}: vary.{name}"
    if not isinstance(raw, Mapping):
        raise ParameterError(f"{where} must be a table")
    if "grid" in raw:
        kind, keys, optional = "grid", {"target", "how", "grid"}, set[str]()
    else:
        kind = check.choice(raw.get("distribution"), f"{where}.distribution", DISTRIBUTIONS)
        req, optional = DISTRIBUTIONS[kind]
        keys = {"target", "how", "distribution", *req}
    check.require_keys(raw, keys, src, section=f"vary.{name}", optional=optional)
    how = check.choice(raw["how"], f"{where}.how", HOWS)
    targets_raw = raw["target"] if isinstance(raw["target"], list) else [raw["target"]]
    if not targets_raw:
        raise ParameterError(f"{where}.target = [] names no quantity")
    finite = kind in ("grid", "choice")
    targets = []
    for t in targets_raw:
        for sc in scenarios.values():
            text = _check_target(t, f"{where}.target", sc, finite)
        targets.append(text)
    symbolic = {t.split(".")[0] for t in targets} & {"scenario"}
    integral = {t for t in targets if t in ("sensors.noise_seed", "base_motion.seed")}
    if symbolic and (len(targets) > 1 or how != "value" or not finite):
        raise ParameterError(f"{where}: the scenario target takes a grid or choice of names, "
                             "alone, with how = \"value\"")
    if integral and (how != "value" or kind not in ("grid", "choice", "integers")):
        raise ParameterError(f"{where}: seeds ({sorted(integral)}) take how = \"value\" and "
                             "whole numbers (grid, choice or integers)")
    spec: dict[str, Any] = {}
    if kind in ("grid", "choice"):
        key = "grid" if kind == "grid" else "values"
        values = raw[key]
        if not isinstance(values, list) or not values:
            raise ParameterError(f"{where}.{key} = {values!r} must be a non-empty list")
        if symbolic:
            values = [check.string(v, f"{where}.{key}[{i}]") for i, v in enumerate(values)]
        elif integral:
            values = [check.integer(v, f"{where}.{key}[{i}]", 0) for i, v in enumerate(values)]
        else:
            values = [check.number(v, f"{where}.{key}[{i}]") for i, v in enumerate(values)]
        if len(set(values)) != len(values):
            raise ParameterError(f"{where}.{key} = {values!r} repeats a value")
        spec["values"] = values
    elif kind == "integers":
        first = check.integer(raw["low"], f"{where}.low", 0)
        spec = {"low": first, "high": check.integer(raw["high"], f"{where}.high", first)}
    elif kind in ("uniform", "loguniform"):
        lo = check.number(raw["low"], f"{where}.low", 0.0 if kind == "loguniform" else None,
                          lo_open=kind == "loguniform")
        spec = {"low": lo, "high": check.number(raw["high"], f"{where}.high", lo,
                                                lo_open=True)}
    else:
        spec = {"mean": check.number(raw["mean"], f"{where}.mean"),
                "std": check.number(raw["std"], f"{where}.std", 0.0, lo_open=True)}
        if "low" in raw:
            spec["low"] = check.number(raw["low"], f"{where}.low", hi=spec["mean"])
        if "high" in raw:
            spec["high"] = check.number(raw["high"], f"{where}.high", spec["mean"])
    return Variable(name, tuple(targets), how, kind, spec)


def _digest(raw: Mapping[str, Any], scenarios: Mapping[str, Scenario]) -> str:
    """Hash of the file (not its run count or description), the scenarios' tables and the
    controller defaults: what fixes each run's result."""
    content = {k: v for k, v in raw.items() if k not in ("runs", "description")}
    tables = {name: {k: getattr(sc, k) for k in sc.__dataclass_fields__
                     if k not in ("path", "description")}
              for name, sc in sorted(scenarios.items())}
    controllers = read_table(HARDWARE_TABLES / "controllers.toml")
    blob = json.dumps({"campaign": content, "scenarios": tables, "controllers": controllers},
                      sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def load_campaign(name: str | Path) -> Campaign:
    """Load and validate a campaign by name (``robustness``) or path.

    Raises
    ------
    ParameterError
        If the file is missing, a key is missing or unknown, a value is out of range, or a
        target names nothing in the base scenario (the message names the file and field).
    """
    path = _resolve(name)
    raw = read_table(path)
    src = path.name
    check.require_keys(raw, _TOP, src, optional={"duration_s"})
    description = check.string(raw["description"], f"{src}: description")
    duration = raw.get("duration_s")
    ctrls = raw["controllers"]
    if not isinstance(ctrls, list) or not ctrls:
        raise ParameterError(f"{src}: controllers = {ctrls!r} must be a non-empty list of names")
    controllers = tuple(check.choice(c, f"{src}: controllers[{i}]", CONTROLLERS)
                        for i, c in enumerate(ctrls))
    if len(set(controllers)) != len(controllers):
        raise ParameterError(f"{src}: controllers = {ctrls!r} repeats a name")
    base = _scenario(raw["scenario"], f"{src}: scenario", path.parent, duration)
    scenarios = {str(raw["scenario"]): base}
    vary = raw["vary"]
    if not isinstance(vary, Mapping) or not vary:
        raise ParameterError(f"{src}: vary must hold at least one [vary.<name>] table")
    for name_, table in vary.items():
        if isinstance(table, Mapping) and table.get("target") == "scenario":
            values = table.get("grid", table.get("values", []))
            for i, ref in enumerate(values if isinstance(values, list) else []):
                key = "grid" if "grid" in table else "values"
                scenarios[str(ref)] = _scenario(ref, f"{src}: vary.{name_}.{key}[{i}]",
                                                path.parent, duration)
    variables = tuple(_variable(n, t, src, scenarios) for n, t in vary.items())
    seen: dict[str, str] = {}
    for v in variables:
        for t in v.targets:
            if t in seen:
                raise ParameterError(f"{src}: vary.{v.name}.target {t!r} is already set by "
                                     f"vary.{seen[t]}")
            seen[t] = v.name
    runs = check.integer(raw["runs"], f"{src}: runs", 1, MAX_RUNS)
    grid = math.prod(len(v.spec["values"]) for v in variables if v.kind == "grid")
    if runs % grid:
        raise ParameterError(f"{src}: runs = {runs} must be a multiple of the grid's "
                             f"{grid} points (run i takes grid point i mod {grid})")
    tol = check.numbers(raw["tolerance_deg"], f"{src}: tolerance_deg", 2, _AXES, lo=0.0,
                        lo_open=True)
    campaign = Campaign(
        name=path.stem, path=path, description=description, scenarios=scenarios,
        base=str(raw["scenario"]), controllers=controllers, runs=runs,
        seed=check.integer(raw["seed"], f"{src}: seed", 0), tolerance_deg=(tol[0], tol[1]),
        variables=variables, digest=_digest(raw, scenarios))
    return campaign
