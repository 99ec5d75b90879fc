"""One campaign run from its id, and the batch of runs that is one task of a campaign.

:func:`run_batch` is the only function a worker executes: it takes the campaign and a list of
run ids and returns one :class:`RunRecord` per id. Everything a run depends on comes from the
campaign and the id (:meth:`scenarios.campaign.Campaign.draw`), so a run gives the same row
serially, on any worker and when re-run alone.

A run never raises: a draw that the tables refuse, a controller that cannot be built or a
simulation that fails is recorded with ``status = "error"`` and the message; a diverging
simulation with ``status = "diverged"`` and the divergence message. Metrics are reported only
for runs that reached the end (``nan`` otherwise).

The compiled loop is shaped by the controller's structure, the motors, the end stops, the
FOR limits and the timing, not by the plant parameters, the Eq. 7 coefficients or the gains
(those are inputs). Each worker process keeps the loops it built (:data:`LOOP_CACHE_SIZE`)
and runs the batch's draws of the same shape and length through one of them in one batched
rollout (:meth:`adaptive.loop.ClosedLoop.run_batch`, the draws' ``p_true``, ``k_dist``,
``p_ctrl``, inputs and noise stacked, on the worker's threads); the compiled code itself is
shared on disk by all workers (``$GIMBAL_CACHE_DIR``). Runs longer than
:data:`scenarios.runner.SEGMENT_STEPS` steps stream instead (memory bounded by a constant).
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from adaptive.controllers import Controller, NnAdrcController
from adaptive.loop import ClosedLoop
from adaptive.plant import GimbalPlant
from adaptive.results import AXES
from analysis.fault_metrics import FAULT_METRICS, FaultMetrics
from analysis.streaming import MetricsAccumulator, fan_out

from .campaign import _TABLES, _TENSOR_INDEX, Campaign, Variable, _changed, table_ref
from .campaign_variants import Variant, split_case
from .runner import (
    SEGMENT_STEPS,
    ScenarioSetup,
    controller_table,
    make_controller,
    setup_scenario,
    simulate,
)
from .scenario import Scenario
from .schedule import InputSchedule

__all__ = ["RunRecord", "run_batch", "run_one", "prepare_run", "cached_loop", "preload_loops",
           "METRICS", "LOOP_CACHE_SIZE", "STATUSES"]

#: Per-controller metrics of a run, each a pair: per axis (``analysis.metrics.tracking_metrics``),
#: then the peak errors and the monitor's trips (:data:`analysis.fault_metrics.FAULT_METRICS`).
METRICS = ("mte_deg", "max_err_deg", "rms_err_deg", "peak_torque_Nm", "end_stop_contacts",
           *FAULT_METRICS)
#: Per-axis metrics of :class:`analysis.streaming.MetricsAccumulator`.
_TRACKING = METRICS[:5]
#: Run outcomes: reached the end, stopped by the divergence check, raised.
STATUSES = ("ok", "diverged", "error")
#: Closed loops kept per worker process.
LOOP_CACHE_SIZE = 8
_LOOPS: dict[str, ClosedLoop] = {}
_COMPONENT = {"x": 0, "y": 1, "z": 2}
#: Targets that change a section of the scenario itself.
_SECTION_KINDS = ("timing", "reference", "base_motion", "sensors", "plant", "nominal")


@dataclass
class RunRecord:
    """The outcome of one campaign run (one row of the results table)."""

    run_id: int
    values: dict[str, Any]
    """Drawn value per varied quantity (file units)."""
    status: str
    """``ok``, ``diverged`` (any controller) or ``error``."""
    message: str = ""
    controllers: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Per controller: ``status``, ``message`` and each of :data:`METRICS` as
    ``[azimuth, elevation]`` (``nan`` unless the run reached the end)."""


def _set_path(table: dict[str, Any], path: list[str], value: Any) -> None:
    for key in path[:-1]:
        table = table.setdefault(key, {})
    table[path[-1]] = value


def _scenario_of(campaign: Campaign, by_target: dict[str, tuple[Variable, Any]]) -> Scenario:
    """The run's scenario: the chosen base (or the variant's) with the scenario-level targets
    applied (timing, duration, reference, base motion, sensors, tables), then the variant's
    faults, switch and monitor (or the campaign's monitor)."""
    name = by_target["scenario"][1] if "scenario" in by_target else campaign.base
    variant = None
    if "variant" in by_target:
        vname, name = split_case(by_target["variant"][1])
        variant = campaign.variants[vname]
    sc = campaign.scenarios[name]
    sections: dict[str, dict[str, Any]] = {}
    duration = None
    for target, (var, value) in by_target.items():
        kind, *rest = target.split(".")
        if target in _TABLES:
            value = table_ref(value, campaign.path.parent)
        if kind == "duration":
            duration = _changed(sc.duration, var.how, value)
        elif kind in _SECTION_KINDS:
            changes = sections.setdefault(kind, {})
            current = changes.get(rest[0], getattr(sc, kind)[rest[0]])
            if len(rest) == 2:                  # one axis of a two-axis entry
                current = list(current)
                j = AXES.index(rest[1])
                current[j] = _changed(current[j], var.how, value)
                changes[rest[0]] = current
            else:
                changes[rest[0]] = _changed(current, var.how, value)
    if sections:
        sc = sc.with_changes(**sections)
    if duration is not None:
        sc = sc.with_duration(duration, f"{campaign.path.name}: duration")
    if variant is not None:
        return variant.scenario(sc, campaign.monitor)
    if campaign.monitor is not None:
        return dataclasses.replace(sc, monitor=dict(campaign.monitor))
    return sc


def _variant(campaign: Campaign, values: dict[str, Any]) -> Variant | None:
    """The run's variant, if the campaign varies them."""
    case = next((values[v.name] for v in campaign.variables if "variant" in v.targets), None)
    return None if case is None else campaign.variants[split_case(case)[0]]


def _nn_adrc(setup: ScenarioSetup, campaign: Campaign, variant: Variant | None
             ) -> Controller:
    """``nn_adrc`` with the scenario's net of ``scenario_nets`` (the other plant's for an
    ``other_plant`` variant), made harmful by the variant's ``net``; with an online variant
    the net is clipped at the trainer's output bound."""
    from .adaptation import load_role_net
    from .fault_nets import harmful_net

    own, other = campaign.scenario_nets[setup.scenario.name]
    spec = variant.net if variant is not None else None
    path = other if spec is not None and spec["kind"] == "other_plant" else own
    controller = make_controller("nn_adrc", setup, path)
    assert isinstance(controller, NnAdrcController)
    if spec is not None and spec["kind"] != "other_plant":
        net = harmful_net(load_role_net(path, controller), spec)
        controller.set_compensator(net, {**controller.weights_meta_, "harm": spec})
    if variant is not None and variant.inject is not None:
        controller.output_bound = float(setup.scenario.online["output_bound"])
    return controller


def _online_schedule(campaign: Campaign, setup: ScenarioSetup, loop: ClosedLoop,
                     variant: Variant, base: InputSchedule | None) -> InputSchedule:
    """The online variant's schedule: the scenario's trainer from ``nn_adrc``'s net, every
    candidate replaced by the injected net and accepted untested, beside ``base``'s fixed
    changes."""
    from .adaptation import load_role_net, online_trainer
    from .fault_nets import harmful_net

    ctrl = loop.controller
    assert isinstance(ctrl, NnAdrcController) and variant.inject is not None
    own, other = campaign.scenario_nets[setup.scenario.name]
    start = load_role_net(own, ctrl)
    spec = variant.inject
    injected = (load_role_net(other, ctrl) if spec["kind"] == "other_plant"
                else harmful_net(start, spec))
    trainer = online_trainer(ctrl, setup, start, inject=lambda candidate, index: injected)
    return InputSchedule(base.changes if base is not None else [], trainer,
                         ctrl.install_weights, restore=ctrl.restore_weights)


def prepare_run(campaign: Campaign, values: dict[str, Any]
                ) -> tuple[ScenarioSetup, dict[str, Controller]]:
    """The scenario set-up and the controllers of one draw (``values`` from
    :meth:`Campaign.draw`).

    Raises
    ------
    ParameterError
        If a drawn value is refused by the tables it enters (named file and field).
    """
    by_target = {t: (v, values[v.name]) for v in campaign.variables for t in v.targets}
    sc = _scenario_of(campaign, by_target)
    sections: dict[str, dict[str, Any]] = {}
    scale = [float(s) for s in sc.plant["disturbance_scale"]]
    hardware: dict[str, Any] = {}
    params: dict[str, Any] = {}
    for target, (var, value) in by_target.items():
        kind, *rest = target.split(".")
        if kind == "scale":
            j = AXES.index(rest[0])
            scale[j] = _changed(scale[j], var.how, value)
        elif kind == "controller":
            nominal: Any = controller_table(rest[0], sc)
            for key in rest[1:]:
                nominal = nominal[key]
            overrides = sections.setdefault("controller_overrides", {})
            _set_path(overrides, rest, _changed(float(nominal), var.how, value))
        elif kind in ("motor", "encoder", "params"):
            (hardware if kind != "params" else params)[target] = (var.how, value)
    sections.setdefault("plant", {})["disturbance_scale"] = scale
    setup = setup_scenario(sc.with_changes(**sections))
    if hardware:
        setup = _with_hardware(setup, hardware)
    if params:
        setup = _with_params(setup, params)
    variant = _variant(campaign, values)
    controllers = {c: _nn_adrc(setup, campaign, variant) if c == "nn_adrc" and
                   campaign.scenario_nets else
                   make_controller(c, setup, campaign.weights, nets=campaign.nets)
                   for c in campaign.controllers}
    return setup, controllers


def _with_hardware(setup: ScenarioSetup, changes: dict[str, tuple[str, float]]
                   ) -> ScenarioSetup:
    """The set-up with the drawn motor constants and encoder noise (hardware overrides on
    the scenario's table and Eq. 7 scale, :meth:`ScenarioSetup.with_hardware`)."""
    hw = setup.plant.hardware
    overrides: dict[str, Any] = {}
    for target, (how, value) in changes.items():
        kind, *rest = target.split(".")
        if kind == "motor":
            motor = hw.motors[AXES.index(rest[0])]
            _set_path(overrides, ["motor", *rest], _changed(getattr(motor, rest[1]), how, value))
        else:
            nominal = math.degrees(hw.encoder.noise_std)
            _set_path(overrides, ["encoder", "noise_std_deg"], _changed(nominal, how, value))
    new = setup.with_hardware(overrides)
    return dataclasses.replace(new, noise_std=float(new.plant.hardware.encoder.noise_std))


def _with_params(setup: ScenarioSetup, changes: dict[str, tuple[str, float]]) -> ScenarioSetup:
    p = setup.plant.params
    new: dict[str, Any] = {}
    for target, (how, value) in changes.items():
        _, fname, *comp = target.split(".")
        current = new.get(fname, np.array(getattr(p, fname), dtype=float, copy=True))
        if not comp:
            new[fname] = _changed(float(current), how, value)
            continue
        if fname.startswith("J_"):
            i, j = _TENSOR_INDEX[comp[0]]
            current[i, j] = current[j, i] = _changed(current[i, j], how, value)
        else:                                   # lengths: the file gives mm
            k = _COMPONENT[comp[0]]
            mm = value if how == "factor" else value * 1e-3
            current[k] = _changed(current[k], how, mm)
        new[fname] = current
    plant = GimbalPlant(setup.plant.model, p.replace(**new), setup.plant.hardware)
    return dataclasses.replace(setup, plant=plant)


def cached_loop(setup: ScenarioSetup, controller: Controller) -> ClosedLoop:
    """The closed loop of ``controller`` on ``setup`` from this process's cache (built on
    first use; the key is what shapes the generated code, not the inputs ``p_true``,
    ``k_dist``, ``p_ctrl``)."""
    plant = setup.plant
    hw = plant.hardware
    key = json.dumps({"motors": [asdict(m) for m in hw.motors], "end_stop": asdict(hw.end_stop),
                      "encoder": hw.encoder.counts_per_rev, "quantize": plant.quantize,
                      "for": plant.params.for_limits.tolist(), "controller": controller.name,
                      "structure": controller.structure(),
                      "torque_limit": plant.torque_limits.tolist(),
                      "loop": asdict(setup.loop_config), "imu": setup.imu is not None,
                      "hold_encoder": setup.hold_encoder},
                     sort_keys=True, default=str)
    if key not in _LOOPS:
        while len(_LOOPS) >= LOOP_CACHE_SIZE:
            _LOOPS.pop(next(iter(_LOOPS)))
        _LOOPS[key] = setup.loop(controller)
    return _LOOPS[key]


def preload_loops(campaign: Campaign) -> int:
    """Load into this process's cache the loops of the campaign's base scenario (the loops
    of most campaigns' runs: their draws change the loops' inputs, not their code); returns
    how many.

    A Dask worker calls it before its first task (:mod:`scenarios.campaign_worker`).
    """
    setup = setup_scenario(campaign.scenarios[campaign.base])
    for name in campaign.controllers:
        cached_loop(setup, make_controller(name, setup, campaign.weights, nets=campaign.nets))
    return len(campaign.controllers)


def _nan_metrics() -> dict[str, list[float]]:
    return {m: [math.nan, math.nan] for m in METRICS}


def _threads() -> int | None:
    """Threads for the batched rollout: a Dask worker's own thread count (workers are one
    per core), else every CPU of this process (``None``)."""
    if "distributed" not in sys.modules:   # not on a worker; importing it costs a second
        return None
    from distributed import get_worker

    try:
        return int(get_worker().state.nthreads)
    except ValueError:
        return None


def _metrics_of(status: str, message: str, acc: MetricsAccumulator, faults: FaultMetrics,
                fault_s: float) -> dict[str, Any]:
    metrics = _nan_metrics()
    if status == "ok":
        m = acc.result()
        metrics = {k: [float(m[k]["azimuth"]), float(m[k]["elevation"])] for k in _TRACKING}
        metrics.update(faults.result(fault_s))
    return {"status": status, "message": message, **metrics}


def _error(exc: Exception) -> dict[str, Any]:
    return {"status": "error", "message": f"{type(exc).__name__}: {exc}", **_nan_metrics()}


def _simulate_batch(campaign: Campaign,
                    items: list[tuple[ScenarioSetup, str, Controller, Variant | None]]
                    ) -> list[dict[str, Any]]:
    """Metrics of each (set-up, controller name, controller).

    Pairs that share a compiled loop and a run length go through one batched rollout
    (:meth:`adaptive.loop.ClosedLoop.run_batch`, the variants on this worker's threads);
    runs longer than :data:`scenarios.runner.SEGMENT_STEPS` steps, and runs with an input
    schedule (a plant switch, a role's weights switch or online trainer:
    :func:`scenarios.adaptation.make_schedule`), stream segment by segment
    (:func:`scenarios.runner.simulate`), which keeps memory bounded.
    """
    from .adaptation import make_schedule

    out: list[dict[str, Any] | None] = [None] * len(items)
    groups: dict[tuple[int, int], list[int]] = {}
    fault_s: list[float] = []
    # the loops stay referenced here: a loop evicted from the cache and collected could
    # otherwise pass its id on to another loop of this batch
    loops: dict[int, ClosedLoop] = {}
    for i, (setup, name, controller, variant) in enumerate(items):
        fault_s.append(variant.fault_time(setup.scenario) if variant is not None else 0.0)
        try:
            loop = loops[i] = cached_loop(setup, controller)
            schedule = make_schedule(name, loop, setup, False, campaign.nets)
            if name == "nn_adrc" and variant is not None and variant.inject is not None:
                schedule = _online_schedule(campaign, setup, loop, variant, schedule)
        except Exception as exc:   # recorded, never stops the campaign
            out[i] = _error(exc)
            continue
        if setup.n > SEGMENT_STEPS or schedule is not None:
            acc, faults = MetricsAccumulator(setup.loop_config.dt), FaultMetrics(
                setup.loop_config.dt)
            try:
                res = simulate(loop, setup, sink=fan_out(acc, faults), keep=False,
                               p_ctrl=controller.params(), schedule=schedule)
                if schedule is not None and schedule.trainer is not None and fault_s[i] == 0:
                    acts = schedule.trainer.activations   # the injection acts from the first
                    fault_s[i] = acts[0][0] * setup.loop_config.dt if acts else math.inf
                out[i] = _metrics_of(res.status, res.message, acc, faults, fault_s[i])
            except Exception as exc:
                out[i] = _error(exc)
            continue
        groups.setdefault((id(loop), setup.n), []).append(i)
    for members in groups.values():
        setups = [items[i][0] for i in members]
        loop = loops[members[0]]
        try:
            inputs = [s.inputs(0, s.n) for s in setups]
            runs = loop.run_batch(
                np.stack([loop.initial_state(s.reference(np.zeros(1))[0]) for s in setups]),
                np.stack([r for r, _, _ in inputs]), np.stack([b for _, b, _ in inputs]),
                np.stack([n for _, _, n in inputs]),
                np.stack([s.plant.p() for s in setups]),
                np.stack([s.nominal.to_vector() for s in setups]),
                np.stack([s.plant.k_dist() for s in setups]),
                np.stack([items[i][2].params() for i in members]), workers=_threads())
        except Exception as exc:
            for i in members:
                out[i] = _error(exc)
            continue
        for i, s, run in zip(members, setups, runs, strict=True):
            acc, faults = MetricsAccumulator(s.loop_config.dt), FaultMetrics(s.loop_config.dt)
            if run.n_samples:
                acc(0, run.signals)
                faults(0, run.signals)
            out[i] = _metrics_of(run.status, run.message, acc, faults, fault_s[i])
    return [o for o in out if o is not None]  # every index was filled


def run_batch(campaign: Campaign, run_ids: list[int]) -> list[RunRecord]:
    """Run the campaign's runs ``run_ids`` (one task); one record per id, in order.

    Every run's controllers go through one :func:`_simulate_batch` call, so the runs of a
    task share the batched rollouts. Never raises for a failing run (see the module
    docstring).
    """
    records: list[RunRecord] = []
    pending: list[RunRecord] = []
    items: list[tuple[ScenarioSetup, str, Controller, Variant | None]] = []
    for run_id in run_ids:
        record = RunRecord(int(run_id), {v.name: math.nan if v.numeric else ""
                                         for v in campaign.variables}, "ok")
        records.append(record)
        try:
            record.values = values = campaign.draw(int(run_id))
            setup, controllers = prepare_run(campaign, values)
        except Exception as exc:
            record.status, record.message = "error", f"{type(exc).__name__}: {exc}"
            record.controllers = {c: {"status": "error", "message": record.message,
                                      **_nan_metrics()} for c in campaign.controllers}
            continue
        pending.append(record)
        variant = _variant(campaign, values)
        items += [(setup, c, controllers[c], variant) for c in campaign.controllers]
    results = _simulate_batch(campaign, items)
    n = len(campaign.controllers)
    for k, record in enumerate(pending):
        mine = results[k * n:(k + 1) * n]
        record.controllers = dict(zip(campaign.controllers, mine, strict=True))
        statuses = {r["status"] for r in mine}
        record.status = "error" if "error" in statuses else (
            "diverged" if "diverged" in statuses else "ok")
        record.message = "; ".join(f"{c}: {r['message']}" for c, r in
                                   record.controllers.items() if r["message"])
    return records


def run_one(campaign: Campaign, run_id: int) -> RunRecord:
    """Re-run one run alone by its id (the same record as inside any batch)."""
    return run_batch(campaign, [run_id])[0]
