"""Campaign variants: named changes of a run (a fault, a harmful net, a switch), each on its
own scenarios.

A campaign file may hold ``[variants.<name>]`` tables and vary them with the ``variant``
target (a grid of variant names)::

    [variants.encoder_stuck]
    scenarios = ["example1", "example1_imu"]      # the base scenarios it runs on
    faults = { encoder_stuck = { t_s = 2.0, duration_s = 0.05, axis = "both" } }

    [variants.net_negated]
    scenarios = ["example1", "example2"]
    net = { kind = "scaled", factor = -1.0 }     # nn_adrc's net (scenarios.fault_nets)

    [variants.online_x10]
    scenarios = ["example2"]                     # scenarios with an [online] table
    online = { inject = { kind = "scaled", factor = 10.0 } }

    [variants.switch_x2]
    scenarios = ["example2"]
    switch = { t_s = 2.0, params_overrides = ["example2_distorted"],
               disturbance_scale = [4.0, 6.0] }

Keys (all optional but ``scenarios``):

``faults``
    A scenario ``[faults]`` table (:mod:`scenarios.faults`), checked on each of the scenarios.
``net``
    ``nn_adrc``'s net made harmful (:mod:`scenarios.fault_nets`; ``other_plant``: the
    scenario's other-plant net of the campaign's ``scenario_nets``).
``online``
    ``nn_adrc`` runs the online trainer of the scenario's ``[online]`` table (its output
    bound clips the net), and every fitted candidate is replaced by ``inject`` (a ``net``
    table applied to the start net) and accepted without its tests
    (:class:`adaptive.nn.OnlineTrainer` ``inject``).
``switch``
    A plant switch (a scenario ``[switch]`` table), for every controller.
``monitor``
    A ``[monitor]`` table replacing the campaign's (and the scenario's).

A grid over variants runs each variant on each of its scenarios: the values become
``<variant>@<scenario>`` (:data:`CASE_SEP`), the results' column holds them, and the run's
scenario is the case's. The **fault time** of a case (the start of the time to the first
monitor trip) is its earliest sensor fault, else its switch, else 0 (a net acts from the
start; an online injection from its first activation, recorded by the trainer).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from adaptive.controllers import MonitorConfig
from codegen import validation as check
from codegen.validation import ParameterError

from .fault_nets import check_net_spec
from .faults import SensorFaults
from .scenario import Scenario

__all__ = ["Variant", "load_variants", "split_case", "CASE_SEP", "VARIANT_KEYS"]

#: Separates a variant's name and its scenario in a case (``encoder_stuck@example1``).
CASE_SEP = "@"
VARIANT_KEYS = {"faults", "net", "online", "switch", "monitor"}


@dataclass(frozen=True)
class Variant:
    """One ``[variants.<name>]`` table, checked."""

    name: str
    scenarios: tuple[str, ...]
    faults: dict[str, Any] = field(default_factory=dict)
    net: dict[str, Any] | None = None
    """The harmful net spec (:func:`scenarios.fault_nets.check_net_spec`), or None."""
    inject: dict[str, Any] | None = None
    """The online variant's injected net spec, or None (no online trainer)."""
    switch: dict[str, Any] = field(default_factory=dict)
    monitor: dict[str, Any] | None = None

    def scenario(self, sc: Scenario, monitor: Mapping[str, Any] | None) -> Scenario:
        """``sc`` with this variant's faults, switch and monitor (else ``monitor``, the
        campaign's table, else the scenario's own)."""
        table = self.monitor if self.monitor is not None else monitor
        changed = dataclasses.replace(
            sc, faults=dict(self.faults) or sc.faults, switch=dict(self.switch) or sc.switch,
            monitor=dict(table) if table is not None else sc.monitor)
        return changed

    def fault_time(self, sc: Scenario) -> float:
        """When the fault starts on ``sc`` [s] (see the module docstring)."""
        faults = SensorFaults.from_dict(sc.faults, sc.path.name, float(sc.timing["dt_s"]),
                                        sc.duration, "imu" in sc.sensors)
        if faults is not None:
            return faults.first_step * float(sc.timing["dt_s"])
        return float(sc.switch["t_s"]) if self.switch else 0.0


def split_case(case: str) -> tuple[str, str]:
    """``(variant, scenario)`` of a case value."""
    variant, _, scenario = case.partition(CASE_SEP)
    return variant, scenario


def load_variants(raw: Any, src: str, scenarios: Mapping[str, Scenario],
                  controllers: tuple[str, ...]) -> dict[str, Variant]:
    """The ``variants`` table of a campaign file, each checked on its scenarios (``scenarios``
    holds them, loaded with the campaign's duration).

    Raises
    ------
    ParameterError
        An unknown key, a scenario not loaded, a fault, net, switch or monitor table that
        its scenarios refuse (the message names the file and the field).
    """
    from .scenario import _check_adaptation

    if not isinstance(raw, Mapping) or not raw:
        raise ParameterError(f"{src}: variants = {raw!r} must hold [variants.<name>] tables")
    out: dict[str, Variant] = {}
    for name, table in raw.items():
        section = f"variants.{name}"
        where = f"{src}: {section}"
        if CASE_SEP in name:
            raise ParameterError(f"{where}: a variant's name may not hold {CASE_SEP!r}")
        check.require_keys(table, {"scenarios"}, src, section=section, optional=VARIANT_KEYS)
        names = table["scenarios"]
        if not isinstance(names, list) or not names or len(set(names)) != len(names):
            raise ParameterError(f"{where}.scenarios = {names!r} must be a non-empty list of "
                                 "distinct scenario names")
        net = (check_net_spec(table["net"], src, f"{section}.net") if "net" in table
               else None)
        inject = None
        if "online" in table:
            check.require_keys(table["online"], {"inject"}, src, section=f"{section}.online")
            inject = check_net_spec(table["online"]["inject"], src,
                                    f"{section}.online.inject")
        if (net is not None or inject is not None) and "nn_adrc" not in controllers:
            raise ParameterError(f"{where}: net and online change nn_adrc, which the campaign "
                                 f"does not run (controllers {list(controllers)})")
        if "monitor" in table:
            if not isinstance(table["monitor"], Mapping):
                raise ParameterError(f"{where}.monitor = {table['monitor']!r} must be a table")
            MonitorConfig.from_dict(table["monitor"], f"{where}.monitor")
        for i, ref in enumerate(names):
            sc = scenarios[ref]
            dt = float(sc.timing["dt_s"])
            at = f"{where} on {ref}"
            SensorFaults.from_dict(table.get("faults", {}), at, dt, sc.duration,
                                   "imu" in sc.sensors)
            if "switch" in table:
                _check_adaptation({"switch": table["switch"]}, at, dt, sc.duration)
            if inject is not None and not sc.online:
                raise ParameterError(f"{where}.scenarios[{i}] = {ref!r} has no [online] table "
                                     "for the online variant's trainer")
        out[name] = Variant(name, tuple(names), dict(table.get("faults", {})), net, inject,
                            dict(table.get("switch", {})),
                            dict(table["monitor"]) if "monitor" in table else None)
    return out
