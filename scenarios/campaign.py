"""Campaign files: many runs of one scenario over what is not known exactly, or over gains.

A campaign (TOML, validated like a scenario; unknown or missing keys are errors naming the
file and the field) names a base scenario, the controllers, and what varies::

    description = "..."
    scenario = "example1"          # base scenario: name or path (relative to this file)
    controllers = ["adrc"]         # controllers, or the base scenario's [learning] roles
    runs = 200                     # run ids 0 .. runs-1
    seed = 2026                    # campaign seed
    tolerance_deg = [0.15, 0.15]   # MTE bound [azimuth, elevation] for the share within it
    duration_s = 10.0              # optional: replaces the scenario's duration
    weights = "net.safetensors"    # optional: nn_adrc's net (default: the last gimbal train)
    nets = { training = "a.safetensors" }   # optional: the roles' training scenarios' nets
    scenario_nets = { example1 = ["training", "training_example2"] }   # optional: nn_adrc's
                                   # net per base scenario: [its own, the other plant's]
                                   # (one for every scenario nn_adrc runs on)
    monitor = { error_bound_deg = [0.5, 0.5] }   # optional: every run's [monitor] table

    [vary.m_m]                     # one table per varied quantity; its name is its column
    target = "params.m_m"          # or a list of targets set to the same value
    how = "factor"                 # factor (x nominal), offset (+ nominal) or value
    distribution = "normal"        # uniform, loguniform, normal, integers, choice
    mean = 1.0
    std = 0.02
    low = 0.94                     # normal: optional bounds (truncated by redrawing;
    high = 1.06                    # at least 5 % of the probability inside them)

    [vary.omega_o]
    target = ["controller.adrc.azimuth.omega_o", "controller.adrc.elevation.omega_o"]
    how = "value"
    grid = [25.0, 50.0, 100.0]     # a grid instead of a distribution

Targets (:data:`TARGET_KINDS`; values in the units of the tables they replace):

``scenario``
    The base scenario itself (grid or choice of scenario names).
``variant``
    A grid of the file's ``[variants.<name>]`` (faults, harmful nets, online injection,
    switches; :mod:`scenarios.campaign_variants`), each run on each of its scenarios.
``params.<field>`` / ``params.<field>.<x|y|z>`` / ``params.<J_a|J_m>.<xx|yy|zz|xy|xz|yz>``
    Rigid-body parameters of the true plant (kg, mm, kg m^2); the controllers keep their
    nominal model, so this is model uncertainty.
``plant.<params|hardware>`` / ``nominal.params``
    The scenario's tables themselves: a grid or choice of table names or ``.toml`` paths
    (relative to the campaign file).
``scale.<azimuth|elevation>``
    The Eq. 7 disturbance factors.
``motor.<azimuth|elevation>.<field>``
    Motor constants (:class:`adaptive.motor.MotorParams`, SI).
``encoder.noise_std_deg``
    Encoder noise standard deviation [deg].
``timing.<mode|dt_s|delay_steps|substeps|scheme|ref_scheme>`` / ``duration``
    The scenario's timing table and the run length [s] (each value checked like the
    scenario's own).
``reference.<key>`` / ``reference.<key>.<azimuth|elevation>``
    Entries of the reference table (a two-axis entry as a whole or one axis of it).
``base_motion.<key>`` / ``sensors.noise_seed``
    Entries of the base-motion table (any but ``kind``: seed, intensity, a flight log's
    ``start_s`` window, ...), the encoder-noise seed.
``controller.<name>.<key>`` / ``controller.<name>.<axis>.<key>``
    Entries of a controller's configuration (``controllers.toml`` after the scenario's
    overrides), e.g. the ADRC's ``omega_o``, ``omega_c`` or ``b0``: inputs of the compiled
    loop (``p_ctrl``), so a gain sweep compiles once. The assisted controllers (NN-ADRC,
    CTM-ADRC) run the ``adrc`` table's gains, so ``controller.adrc.*`` changes them too;
    ``controller.<assisted>.adrc.<...>`` names the same entry as ``controller.adrc.<...>``.

Targets that shape the generated loop (motors, timing, duration, tables, names) take a grid
or a choice: each distinct value compiles (and caches) its own loop. Seeds and step counts
take whole numbers.

Run ``i`` takes grid point ``i mod G`` (``G`` the product of the grid sizes, the first grid
varying slowest) and draws each distribution from its own generator seeded
``[seed, i, crc32(name)]``: a pure function of the campaign seed, the run index and the
variable's name, so any run can be re-run alone by its id and adding a variable leaves the
others' draws unchanged.

The campaign's key (:attr:`Campaign.digest`, the results table's ``campaign_hash``) covers
everything that changes a result: the file (not its run count or description), the
scenarios, the contents of every parameter, hardware and base-motion file they or the
targets name, ``controllers.toml``, the digests of the nets, and the code that computes a
run (:func:`code_sources`: the modules a run imports, found from the imports).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from adaptive.controllers import CONTROLLERS, MonitorConfig
from adaptive.hardware import TABLE_DIR as HARDWARE_TABLES
from adaptive.loop import REF_SCHEMES, SCHEMES, TIMING_MODES
from codegen import validation as check
from codegen.params import TABLE_DIR as PARAM_TABLES
from codegen.validation import ParameterError, read_table

from .campaign_variants import CASE_SEP, Variant, load_variants, split_case
from .scenario import SCENARIO_DIR, Scenario, check_duration, check_timing, load_scenario

__all__ = ["Campaign", "Variable", "load_campaign", "discover_campaigns", "code_sources",
           "scenario_digest", "table_ref",
           "CAMPAIGN_DIR", "TARGET_KINDS", "DISTRIBUTIONS", "MAX_RUNS", "CONTROLLERS_TABLE"]

CAMPAIGN_DIR = SCENARIO_DIR / "campaigns"
#: The shipped controller defaults (part of the campaign key).
CONTROLLERS_TABLE = HARDWARE_TABLES / "controllers.toml"
#: The first part of a target and what it changes.
TARGET_KINDS = ("scenario", "variant", "params", "plant", "nominal", "scale", "motor", "encoder",
                "timing", "duration", "reference", "base_motion", "sensors", "controller")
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
_TOP_OPTIONAL = {"duration_s", "weights", "nets", "scenario_nets", "monitor", "variants"}
_VECTORS = {"r_ab", "r_ma", "r_Ga", "r_Gm"}
_TENSORS = {"J_a", "J_m"}
_SCALARS = {"m_a", "m_m"}
_TENSOR_INDEX = {"xx": (0, 0), "yy": (1, 1), "zz": (2, 2), "xy": (0, 1), "xz": (0, 2),
                 "yz": (1, 2)}
_AXES = ("azimuth", "elevation")
_MOTOR_FIELDS = ("resistance", "inductance", "k_t", "k_e", "v_max", "i_max",
                 "current_bandwidth")
#: Timing entries: value type; all of them shape the compiled loop.
_TIMING = {"mode": "string", "scheme": "string", "ref_scheme": "string", "dt_s": "number",
           "delay_steps": "integer", "substeps": "integer"}
_TIMING_CHOICES = {"mode": TIMING_MODES, "scheme": SCHEMES, "ref_scheme": REF_SCHEMES}
#: Table targets: the scenario section and entry, and the folder of the shipped tables.
_TABLES = {"plant.params": PARAM_TABLES, "plant.hardware": HARDWARE_TABLES,
           "nominal.params": PARAM_TABLES}
#: A truncated normal redraws at most this often before the draw is refused.
_MAX_REDRAWS = 1000
#: Least probability of a truncated normal inside its bounds: all redraws then miss with
#: probability (1 - 0.05)^1000 < 1e-22.
_MIN_NORMAL_MASS = 0.05


@dataclass(frozen=True)
class _Target:
    """What a target takes: ``number``, ``integer`` or ``string`` values, and whether only a
    finite set (grid or choice) is allowed (it shapes the compiled loop)."""

    text: str
    value: str
    finite: bool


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
    numeric: bool = True
    """Numbers (not names: scenarios, tables, timing modes)."""

    @property
    def values(self) -> tuple[Any, ...] | None:
        """The finite set of values (grid or choice), else ``None``."""
        return tuple(self.spec["values"]) if "values" in self.spec else None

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
    """Controllers or roles of the base scenario (``[learning]``)."""
    runs: int
    """Number of runs of the file (ids ``0 .. runs-1``)."""
    seed: int
    tolerance_deg: tuple[float, float]
    """MTE bound [deg] per axis of the share of runs within tolerance."""
    variables: tuple[Variable, ...]
    digest: str
    """Hash of everything that fixes the runs' results (keys the results for resuming)."""
    weights: Path | None = None
    """The net of ``nn_adrc`` (resolved when the campaign runs it), else ``None``."""
    nets: dict[str, Path] = field(default_factory=dict)
    """The roles' nets: training-scenario name (or file) -> weights file, resolved once."""
    variants: dict[str, Variant] = field(default_factory=dict)
    """The ``[variants.<name>]`` tables (:mod:`scenarios.campaign_variants`)."""
    monitor: dict[str, Any] | None = None
    """Every run's ``[monitor]`` table (a variant's replaces it), or None: the scenarios'."""
    scenario_nets: dict[str, tuple[Path, Path]] = field(default_factory=dict)
    """``nn_adrc``'s nets per base scenario: its own and the other plant's weights file."""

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

        Raises
        ------
        ValueError
            If ``run_id`` is out of range, or a truncated normal finds no draw inside its
            bounds (the message names the file and the variable).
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
                try:
                    values[v.name] = v.draw(self.seed, int(run_id))
                except ValueError as exc:
                    raise ValueError(f"{self.path.name}: {exc}") from None
        return {v.name: values[v.name] for v in self.variables}


def discover_campaigns() -> list[str]:
    """Names of the campaigns shipped in ``scenarios/campaigns/``."""
    return sorted(p.stem for p in CAMPAIGN_DIR.glob("*.toml"))


def code_sources() -> tuple[Path, ...]:
    """The source files whose code computes a campaign run (part of the campaign key): every
    project module that the run (``campaign_runs``) and the campaign's loading import,
    transitively (which holds the compiled loop's own key,
    :data:`adaptive.loop.LOOP_SOURCES`), and the model generator, the nets and the metrics,
    which they reach by file or by name."""
    from adaptive import loop

    root = SCENARIO_DIR.parent
    files = {*loop._source_closure([SCENARIO_DIR / "campaign_runs.py",
                                    SCENARIO_DIR / "campaign.py"]),
             *(root / "codegen").glob("*.py"), *(root / "adaptive" / "nn").glob("*.py"),
             root / "analysis" / "metrics.py"}
    return tuple(sorted(Path(f).resolve() for f in files))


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


def _is_number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def _entry_type(key: str, nominal: Any) -> str | None:
    """The value type of a scenario table's entry ``key``: ``integer`` (the seeds, the only
    whole-number entries of these tables), ``number`` (also a two-axis list of numbers, or
    a real number written as ``1``), ``string``; ``None`` if it cannot vary."""
    if isinstance(nominal, bool):
        return None
    if isinstance(nominal, int):
        return "integer" if key.endswith("seed") else "number"
    if isinstance(nominal, float) or (isinstance(nominal, list) and len(nominal) == 2
                                      and all(_is_number(x) for x in nominal)):
        return "number"
    return "string" if isinstance(nominal, str) else None


def _assisted_base(name: str, sc: Scenario) -> str | None:
    """The controller an assisted controller (NN-ADRC, CTM-ADRC) runs, else ``None``."""
    table = {**read_table(sc.controllers_table).get(name, {}),
             **sc.controller_overrides.get(name, {})}
    return str(table["base"]) if "base" in table else None


def _target(target: Any, where: str, sc: Scenario) -> _Target:
    """What a target names in scenario ``sc`` (the message names the field if nothing)."""
    text = check.string(target, where)
    parts = text.split(".")
    kind, rest = parts[0], parts[1:]
    if kind not in TARGET_KINDS:
        raise ParameterError(f"{where} = {text!r}: unknown target kind {kind!r}; allowed: "
                             f"{list(TARGET_KINDS)}")
    found: _Target | None = None
    if kind in ("scenario", "variant") and not rest:
        found = _Target(text, "string", True)
    elif kind == "duration" and not rest:
        found = _Target(text, "number", True)
    elif kind in ("plant", "nominal") and text in _TABLES:
        found = _Target(text, "string", True)
    elif kind == "params" and len(rest) in (1, 2):
        f = rest[0]
        if ((f in _SCALARS and len(rest) == 1)
                or (f in _VECTORS and rest[1:] in (["x"], ["y"], ["z"]))
                or (f in _TENSORS and len(rest) == 2 and rest[1] in _TENSOR_INDEX)):
            found = _Target(text, "number", False)
    elif kind == "scale" and len(rest) == 1 and rest[0] in _AXES:
        found = _Target(text, "number", False)
    elif kind == "motor" and len(rest) == 2 and rest[0] in _AXES and rest[1] in _MOTOR_FIELDS:
        found = _Target(text, "number", True)
    elif kind == "encoder" and rest == ["noise_std_deg"]:
        found = _Target(text, "number", False)
    elif kind == "timing" and len(rest) == 1 and rest[0] in _TIMING:
        found = _Target(text, _TIMING[rest[0]], True)
    elif kind in ("base_motion", "sensors", "reference") and rest and rest[0] != "kind":
        section = getattr(sc, kind)
        nominal = section.get(rest[0])
        value = (_entry_type(rest[0], nominal) if kind != "sensors" or rest[0] == "noise_seed"
                 else None)
        if len(rest) == 2 and kind == "reference" and rest[1] in _AXES:
            value = "number" if isinstance(nominal, list) and value == "number" else None
        elif len(rest) != 1:
            value = None
        if value is not None:
            found = _Target(text, value, value == "string")
    elif kind == "controller" and len(rest) >= 2 and rest[0] in CONTROLLERS:
        from .runner import controller_table  # e.g. the ADRC an assisted controller runs

        base = _assisted_base(rest[0], sc)
        if base is not None and len(rest) >= 3 and rest[1] == "adrc":
            rest = [base, *rest[2:]]            # the ADRC it runs is the base's table
            text = ".".join([kind, *rest])
        entry: Any = controller_table(rest[0], sc)
        for p in rest[1:]:
            entry = entry.get(p) if isinstance(entry, Mapping) else None
        if _is_number(entry):
            found = _Target(text, "number", False)
    if found is None:
        raise ParameterError(f"{where} = {text!r}: no such quantity in scenario "
                             f"{sc.name!r} (see scenarios.campaign for the target forms)")
    return found


def _finite_values(raw: Any, where: str, value: str) -> list[Any]:
    if not isinstance(raw, list) or not raw:
        raise ParameterError(f"{where} = {raw!r} must be a non-empty list")
    if value == "string":
        values: list[Any] = [check.string(v, f"{where}[{i}]") for i, v in enumerate(raw)]
    elif value == "integer":
        values = [check.integer(v, f"{where}[{i}]", 0) for i, v in enumerate(raw)]
    else:
        values = [check.number(v, f"{where}[{i}]") for i, v in enumerate(raw)]
    if len(set(values)) != len(values):
        raise ParameterError(f"{where} = {values!r} repeats a value")
    return values


def _check_values(v: Variable, where: str, scenarios: Mapping[str, Scenario],
                  base_dir: Path, variants: Mapping[str, Variant]) -> Variable:
    """Check a finite variable's values where the scenario would (timing, duration, table
    names: the message names the campaign's field; table values stay as written, see
    :func:`table_ref`); variant names become their cases (``<variant>@<scenario>``)."""
    key = "grid" if v.kind == "grid" else "values"
    values = list(v.spec["values"])
    if "variant" in v.targets:
        if v.kind != "grid" or len(v.targets) != 1:
            raise ParameterError(f"{where}: target \"variant\" takes a grid of variant names "
                                 "and no other target")
        for i, x in enumerate(values):
            check.choice(x, f"{where}.grid[{i}]", list(variants))
        values = [f"{x}{CASE_SEP}{sc}" for x in values for sc in variants[x].scenarios]
        scenarios = {sc: scenarios[sc] for sc in {split_case(c)[1] for c in values}}
    for t in v.targets:
        kind, *rest = t.split(".")
        for i, x in enumerate(values):
            at = f"{where}.{key}[{i}]"
            if t in _TABLES:
                what = "hardware table" if t == "plant.hardware" else "parameter table"
                check.table_path(table_ref(x, base_dir), _TABLES[t], what, where=at)
            for sc in scenarios.values():
                if kind == "timing":
                    if rest[0] in _TIMING_CHOICES:
                        check.choice(x, at, _TIMING_CHOICES[rest[0]])
                    new = _changed(sc.timing[rest[0]], v.how, x)
                    dt = check_timing({**sc.timing, rest[0]: new}, f"{at} (timing.{rest[0]})")
                    check_duration(sc.duration, f"{at}: {sc.name}'s duration_s", dt, None)
                elif kind == "duration":
                    check_duration(_changed(sc.duration, v.how, x), at,
                                   float(sc.timing["dt_s"]))
    return Variable(v.name, v.targets, v.how, v.kind, {"values": values}, v.numeric)


def table_ref(ref: str, base_dir: Path) -> str:
    """A table value of a campaign (``plant.params``, ...) as a run reads it: a ``.toml`` file
    beside the campaign file (``base_dir``) by its absolute path, else as written (a shipped
    table's name or a path). The campaign keeps the spelling as written (its key and its
    results' ``values`` columns do not depend on where the folder lies)."""
    local = base_dir / ref
    return str(local.resolve()) if local.suffix == ".toml" and local.is_file() else ref


def _changed(nominal: Any, how: str, value: Any) -> Any:
    """``value`` applied to ``nominal`` (``factor``, ``offset`` or ``value``); a two-axis list
    has it applied to each entry."""
    if isinstance(nominal, list):
        return [_changed(x, how, value) for x in nominal]
    return nominal * value if how == "factor" else nominal + value if how == "offset" else value


def _variable(name: str, raw: Any, src: str, scenarios: dict[str, Scenario],
              base_dir: Path, variants: Mapping[str, Variant]) -> Variable:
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
    targets = [[_target(t, f"{where}.target", sc) for sc in scenarios.values()][0]
               for t in targets_raw]
    value_types = {t.value for t in targets}
    text = [t.text for t in targets]
    if len(value_types) > 1:
        raise ParameterError(f"{where}.target = {text}: mixes names and numbers "
                             f"({sorted(value_types)}); one variable sets one kind of value")
    value = value_types.pop()
    if value == "string" and (how != "value" or not finite):
        raise ParameterError(f"{where}: {text} take names: a grid or choice, with how = "
                             "\"value\"")
    if value == "integer" and (how != "value" or kind not in ("grid", "choice", "integers")):
        raise ParameterError(f"{where}: {text} take how = \"value\" and whole numbers (grid, "
                             "choice or integers)")
    shaping = [t.text for t in targets if t.finite]
    if shaping and not finite:
        raise ParameterError(f"{where}.target = {shaping}: shapes the compiled loop (one "
                             "compile per distinct value); use a grid or a choice, not a "
                             "continuous distribution")
    spec: dict[str, Any] = {}
    if finite:
        key = "grid" if kind == "grid" else "values"
        spec["values"] = _finite_values(raw[key], f"{where}.{key}", value)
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
        lo, hi = spec.get("low", -math.inf), spec.get("high", math.inf)
        mass = _normal_cdf(hi, spec["mean"], spec["std"]) - _normal_cdf(lo, spec["mean"],
                                                                        spec["std"])
        if mass < _MIN_NORMAL_MASS:
            raise ParameterError(
                f"{where}: normal(mean = {spec['mean']}, std = {spec['std']}) has "
                f"{mass:.3g} of its probability inside [low, high] = [{lo}, {hi}]; at least "
                f"{_MIN_NORMAL_MASS} is needed to draw it (widen the bounds or the std)")
    var = Variable(name, tuple(text), how, kind, spec, value != "string")
    return _check_values(var, where, scenarios, base_dir, variants) if finite else var


def _normal_cdf(x: float, mean: float, std: float) -> float:
    return 0.5 * (1.0 + math.erf((x - mean) / (std * math.sqrt(2.0))))


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _table_contents(scenarios: Mapping[str, Scenario], variables: tuple[Variable, ...],
                    base_dir: Path) -> dict[str, Any]:
    """Every table and data file the runs read, by reference as written, with its contents (a
    changed user table changes the key even under the same name); ``base_dir`` is the
    campaign file's folder."""
    refs: dict[str, Path] = {}
    for sc in scenarios.values():
        plant = sc.plant
        for ref in [plant["params"], *plant["params_overrides"], sc.nominal["params"],
                    *sc.switch.get("params_overrides", [])]:
            refs[f"params:{ref}"] = check.table_path(ref, PARAM_TABLES)
        refs[f"hardware:{plant['hardware']}"] = check.table_path(plant["hardware"],
                                                                 HARDWARE_TABLES,
                                                                 "hardware table")
        if "path" in sc.base_motion:
            refs[f"base_motion:{sc.name}"] = sc.path.parent / sc.base_motion["path"]
    for v in variables:
        for t in v.targets:
            if t in _TABLES:
                for ref in v.spec["values"]:
                    refs[f"{t}:{ref}"] = check.table_path(table_ref(ref, base_dir), _TABLES[t])
            elif t == "base_motion.path":
                for sc in scenarios.values():
                    for ref in v.spec["values"]:
                        refs[f"base_motion:{sc.name}:{ref}"] = sc.path.parent / ref
    return {k: (read_table(p) if p.suffix == ".toml" else _sha256(p) if p.is_file()
                else "missing") for k, p in sorted(refs.items())}


def _scenario_fields(sc: Scenario) -> dict[str, Any]:
    """A scenario's tables (not its file's path or description)."""
    return {k: getattr(sc, k) for k in sc.__dataclass_fields__ if k not in ("path",
                                                                           "description")}


def scenario_digest(sc: Scenario) -> str:
    """Hash of what fixes a run of ``sc``: its tables and the contents of the files they
    name (parameter, hardware, controller and base-motion files)."""
    blob = json.dumps({"scenario": _scenario_fields(sc),
                       "files": _table_contents({sc.name: sc}, (), sc.path.parent),
                       "controllers": read_table(sc.controllers_table)},
                      sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _digest(raw: Mapping[str, Any], scenarios: Mapping[str, Scenario],
            variables: tuple[Variable, ...], nets: Mapping[str, Path], base_dir: Path) -> str:
    """The campaign key: the file (not its run count or description), the scenarios' tables,
    the contents of the files they name, the controller defaults, the nets' digests and the
    code that computes a run: what fixes each run's result."""
    content = {k: v for k, v in raw.items() if k not in ("runs", "description")}
    tables = {name: _scenario_fields(sc) for name, sc in sorted(scenarios.items())}
    code = hashlib.sha256()
    for path in code_sources():
        code.update(path.read_bytes())
    blob = json.dumps({"campaign": content, "scenarios": tables,
                       "files": _table_contents(scenarios, variables, base_dir),
                       "controllers": read_table(CONTROLLERS_TABLE),
                       "nets": {k: _sha256(p) for k, p in sorted(nets.items())},
                       "code": code.hexdigest()},
                      sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _weights_file(ref: Any, where: str, base_dir: Path) -> Path:
    text = check.string(ref, where)
    path = Path(text) if Path(text).is_absolute() else base_dir / text
    if not path.is_file():
        path = Path(text)
    if not path.is_file():
        raise ParameterError(f"{where} = {text!r}: no such weights file")
    return path.resolve()


def _nets(raw: Mapping[str, Any], src: str, base: Scenario, controllers: tuple[str, ...],
          weights: Any, base_dir: Path, scenario_nets: Mapping[str, list[str]]
          ) -> tuple[Path | None, dict[str, Path]]:
    """The nets the controllers run: ``nn_adrc``'s (``weights``, else the last ``gimbal
    train``; none with ``scenario_nets``), each role's training scenarios' and those
    ``scenario_nets`` names (``nets``, else trained or reused from the cache, once, here)."""
    from .adaptation import resolve_weights

    given = raw.get("nets", {})
    if not isinstance(given, Mapping):
        raise ParameterError(f"{src}: nets = {given!r} must be a table of training scenario "
                             "-> .safetensors file")
    files = {str(k): _weights_file(v, f"{src}: nets.{k}", base_dir) for k, v in given.items()}
    needed: set[str] = {ref for pair in scenario_nets.values() for ref in pair}
    for c in controllers:
        role = base.roles.get(c)
        if role is not None:
            needed |= {role["weights"], *([role["switch"]["weights"]] if "switch" in role
                                          else [])}
    unused = sorted(set(files) - needed)
    if unused:
        raise ParameterError(f"{src}: nets {unused} are used by no role of the controllers "
                             f"{list(controllers)}")
    nets = {ref: Path(resolve_weights(ref, files)).resolve() for ref in sorted(needed)}
    if "nn_adrc" not in controllers or scenario_nets:
        if weights is not None:
            raise ParameterError(f"{src}: weights is the net of nn_adrc, which the campaign "
                                 f"does not run (controllers {list(controllers)})")
        return None, nets
    if weights is not None:
        return weights, nets
    from .training import default_weights  # imports torch: only for nn_adrc's default net

    try:
        return default_weights().resolve(), nets
    except FileNotFoundError as exc:
        reason = str(exc).split(": run `gimbal train", 1)[0]
        raise ParameterError(
            f"{src}: controller nn_adrc needs a trained net ({reason}): run `gimbal train "
            "--scenario training` first, or name a net with weights = "
            "\"FILE.safetensors\" in the campaign file or `gimbal campaign --weights FILE`"
        ) from None


def load_campaign(name: str | Path, weights: str | Path | None = None) -> Campaign:
    """Load and validate a campaign by name (``robustness``) or path.

    ``weights`` (``gimbal campaign --weights``) replaces the file's ``weights`` entry.

    Raises
    ------
    ParameterError
        If the file is missing, a key is missing or unknown, a value is out of range, a
        target names nothing in the base scenario, or a net the controllers need is missing
        (the message names the file and field, or the option).
    """
    path = _resolve(name)
    raw = read_table(path)
    src = path.name
    check.require_keys(raw, _TOP, src, optional=_TOP_OPTIONAL)
    description = check.string(raw["description"], f"{src}: description")
    duration = raw.get("duration_s")
    base = _scenario(raw["scenario"], f"{src}: scenario", path.parent, duration)
    ctrls = raw["controllers"]
    if not isinstance(ctrls, list) or not ctrls:
        raise ParameterError(f"{src}: controllers = {ctrls!r} must be a non-empty list of names")
    controllers = tuple(check.choice(c, f"{src}: controllers[{i}]",
                                     [*CONTROLLERS, *base.roles])
                        for i, c in enumerate(ctrls))
    if len(set(controllers)) != len(controllers):
        raise ParameterError(f"{src}: controllers = {ctrls!r} repeats a name")
    scenarios = {str(raw["scenario"]): base}
    variants: dict[str, Variant] = {}
    if "variants" in raw:
        for name_, table in (raw["variants"].items() if isinstance(raw["variants"], Mapping)
                             else []):
            refs = table.get("scenarios", []) if isinstance(table, Mapping) else []
            for i, ref in enumerate(refs if isinstance(refs, list) else []):
                if str(ref) not in scenarios:
                    scenarios[str(ref)] = _scenario(
                        ref, f"{src}: variants.{name_}.scenarios[{i}]", path.parent, duration)
        variants = load_variants(raw["variants"], src, scenarios, controllers)
    monitor = raw.get("monitor")
    if monitor is not None:
        if not isinstance(monitor, Mapping):
            raise ParameterError(f"{src}: monitor = {monitor!r} must be a table")
        MonitorConfig.from_dict(monitor, f"{src}: monitor")
    scenario_nets = _scenario_nets(raw.get("scenario_nets", {}), src, controllers, variants)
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
    variables = tuple(_variable(n, t, src, scenarios, path.parent, variants)
                      for n, t in vary.items())
    targets = {t for v in variables for t in v.targets}
    if {"variant", "scenario"} <= targets:
        raise ParameterError(f"{src}: vary sets both the scenario and a variant, which names "
                             "its own scenarios; vary one of them")
    seen: dict[str, str] = {}
    for v in variables:
        for t in v.targets:
            if t in seen:
                raise ParameterError(f"{src}: vary.{v.name}.target {t!r} is already set by "
                                     f"vary.{seen[t]}")
            seen[t] = v.name
    if scenario_nets and "nn_adrc" in controllers and "variant" not in targets:
        runs_on = next((v.spec["values"] for v in variables if "scenario" in v.targets),
                       [str(raw["scenario"])])     # (a variant's scenarios are checked above)
        missing = [ref for ref in runs_on if scenarios[ref].name not in scenario_nets]
        if missing:
            raise ParameterError(f"{src}: nn_adrc runs on {missing}, which scenario_nets "
                                 "does not name")
    runs = check.integer(raw["runs"], f"{src}: runs", 1, MAX_RUNS)
    grid = math.prod(len(v.spec["values"]) for v in variables if v.kind == "grid")
    if runs % grid:
        raise ParameterError(f"{src}: runs = {runs} must be a multiple of the grid's "
                             f"{grid} points (run i takes grid point i mod {grid})")
    tol = check.numbers(raw["tolerance_deg"], f"{src}: tolerance_deg", 2, _AXES, lo=0.0,
                        lo_open=True)
    explicit = (_weights_file(str(weights), "--weights", Path.cwd()) if weights is not None else
                _weights_file(raw["weights"], f"{src}: weights", path.parent)
                if "weights" in raw else None)
    net, nets = _nets(raw, src, base, controllers, explicit, path.parent, scenario_nets)
    digest = _digest(raw, scenarios, variables,
                     {**nets, **({"nn_adrc": net} if net is not None else {})}, path.parent)
    return Campaign(
        name=path.stem, path=path, description=description, scenarios=scenarios,
        base=str(raw["scenario"]), controllers=controllers, runs=runs,
        seed=check.integer(raw["seed"], f"{src}: seed", 0), tolerance_deg=(tol[0], tol[1]),
        variables=variables, digest=digest, weights=net, nets=nets, variants=variants,
        monitor=None if monitor is None else dict(monitor),
        scenario_nets={k: (nets[a], nets[b]) for k, (a, b) in scenario_nets.items()})


def _scenario_nets(raw: Any, src: str, controllers: tuple[str, ...],
                   variants: Mapping[str, Variant]) -> dict[str, list[str]]:
    """The ``scenario_nets`` table: base scenario -> [its own net, the other plant's], each a
    training scenario or a ``.safetensors`` file; every scenario of a variant needs one when
    ``nn_adrc`` runs, and a variant's ``other_plant`` net needs it anyway."""
    from .scenario import _weights_ref

    if not isinstance(raw, Mapping):
        raise ParameterError(f"{src}: scenario_nets = {raw!r} must be a table of scenario -> "
                             "[own net, other plant's net]")
    out: dict[str, list[str]] = {}
    for name, pair in raw.items():
        where = f"{src}: scenario_nets.{name}"
        if not isinstance(pair, list) or len(pair) != 2:
            raise ParameterError(f"{where} = {pair!r} must be [own net, other plant's net] "
                                 "(training scenarios or .safetensors files)")
        out[str(name)] = [_weights_ref(ref, f"{where}[{i}]") for i, ref in enumerate(pair)]
    if "nn_adrc" in controllers and variants:
        for v in variants.values():
            missing = [sc for sc in v.scenarios if sc not in out]
            if missing:
                raise ParameterError(f"{src}: variants.{v.name} runs nn_adrc on {missing}, "
                                     "which scenario_nets does not name")
    return out
