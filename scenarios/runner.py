"""Run a scenario: build plant, controllers and inputs from its file, simulate, measure.

Every run also measures its **floor**: the same loop with zero joint disturbance, the base at
rest and no sensor noise. What remains is the error that the controller structure and timing
alone cause; no disturbance compensator can go below it.

Runs of any length take memory bounded by a constant: the inputs (reference, base motion,
encoder noise) are computed segment by segment (:meth:`ScenarioSetup.inputs`), the loop
hands each compiled chunk's signals to a sink, and the metrics are accumulated chunk by chunk
(:class:`analysis.streaming.MetricsAccumulator`). A short run keeps its samples in memory
through the same path (``keep=True``).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adaptive.base_motion import BaseMotion, BaseMotionStream, base_stream_from_config
from adaptive.controllers import (
    CONTROLLERS,
    AssistedAdrc,
    Controller,
    MonitorConfig,
    NnAdrcController,
)
from adaptive.hardware import load_hardware
from adaptive.imu import ImuModel
from adaptive.loop import ChunkSink, ClosedLoop, LoopConfig
from adaptive.plant import GimbalPlant
from adaptive.results import AXES, SimResult
from analysis.streaming import MetricsAccumulator, fan_out
from codegen import GimbalParams, build_model, load_params
from codegen.validation import ParameterError, merge_tables, read_table

from .faults import SensorFaults
from .scenario import Scenario, check_duration, check_timing
from .schedule import InputSchedule
from .signals import reference_from_config

__all__ = ["ScenarioSetup", "ControllerRun", "setup_scenario", "make_controller",
           "controller_source",
           "simulate", "run_scenario", "controller_table", "monitor_block", "SEGMENT_STEPS",
           "NOISE_BLOCK",
           "DERIVED_FROM"]

log = logging.getLogger(__name__)
#: Steps whose inputs are computed at once by :func:`simulate` (a multiple of the loop chunk).
SEGMENT_STEPS = 20_000
#: Encoder noise is drawn in blocks of this many steps, block ``b`` from the generator seeded
#: ``[noise_seed, b]``, so any window of a run's noise is computed without the rest.
NOISE_BLOCK = 65_536
#: The loop's signals from which :func:`simulate` derives ``tau_res`` and the end-stop events.
DERIVED_FROM = ("q", "qd", "qdd", "tau_motor", "contact")


@functools.lru_cache(maxsize=2)
def _noise_block(seed: int, b: int, std: float) -> NDArray[np.float64]:
    """Encoder noise block ``b`` (:data:`NOISE_BLOCK` steps, read-only): cached, because a
    run's segments are shorter than a block and ask for each block several times."""
    draw = np.random.default_rng([seed, b]).normal(0.0, std, (NOISE_BLOCK, 2))
    draw.flags.writeable = False
    return draw


@dataclass(frozen=True)
class ScenarioSetup:
    """Everything a scenario defines, loaded and in SI.

    The inputs are computed on demand, window by window (:meth:`inputs`); the whole-run
    arrays :attr:`t`, :attr:`ref`, :attr:`noise` and :attr:`base` are the same rows,
    materialised (and cached) on first use, for short runs and analysis.
    """

    scenario: Scenario
    plant: GimbalPlant
    nominal: GimbalParams
    loop_config: LoopConfig
    n: int
    """Number of control steps."""
    reference: Callable[[NDArray[np.float64]], NDArray[np.float64]]
    """Position reference at the given times [s] -> (len, 2) [rad] (checked against the FOR)."""
    base_stream: BaseMotionStream
    """Base motion over the ``n + 1`` step times."""
    noise_std: float
    """Encoder noise standard deviation [rad]."""
    noise_seed: int
    """Seed of the encoder noise (see :data:`NOISE_BLOCK`)."""
    imu: ImuModel | None = None
    """The IMU through which the controllers see the base, if the scenario has one."""
    faults: SensorFaults | None = None
    """The scenario's sensor faults (``[faults]``), if any."""

    @property
    def hold_encoder(self) -> bool:
        """A stuck-encoder fault: the loop takes hold flags (:mod:`scenarios.faults`)."""
        return self.faults is not None and self.faults.hold_encoder

    @property
    def n_noise(self) -> int:
        """Noise columns per step: the encoders' 2, with an IMU also its 12 base errors, with
        a stuck-encoder fault the 2 hold flags."""
        return (2 if self.imu is None else 14) + (2 if self.hold_encoder else 0)

    def loop(self, controller: Controller) -> ClosedLoop:
        """The closed loop of ``controller`` on this scenario's plant, timing and sensors."""
        return ClosedLoop(self.plant, controller, self.loop_config,
                          base_noise=self.imu is not None, hold_encoder=self.hold_encoder)

    @functools.cached_property
    def imu_error(self) -> NDArray[np.float64]:
        """The IMU's error of the base signals per step, shape (n, 12) (held in memory: the
        IMU's filters run over the whole run)."""
        if self.imu is None:
            raise ValueError(f"{self.scenario.path.name} has no IMU")
        return self.imu.error(self.base.values[:self.n], self.loop_config.dt)

    def noise_window(self, k0: int, k1: int, base: NDArray[np.float64] | None = None
                     ) -> NDArray[np.float64]:
        """Encoder noise of steps ``k0 .. k1-1``, shape (k1 - k0, 2) [rad]; with an IMU
        followed by its base errors (:attr:`imu_error`), shape (k1 - k0, 14); with sensor
        faults, those applied (:meth:`scenarios.faults.SensorFaults.apply`, the hold flags
        last). ``base``: the base motion of those steps if the caller has it already."""
        enc = self._encoder_noise(k0, k1)
        imu = None if self.imu is None else self.imu_error[k0:k1]
        if self.faults is not None:
            if imu is not None and base is None:
                base = self.base_stream.window(k0, k1)
            return self.faults.apply(k0, enc, imu, None if imu is None else base)
        return enc if imu is None else np.hstack([enc, imu])

    def _encoder_noise(self, k0: int, k1: int) -> NDArray[np.float64]:
        if self.noise_std == 0.0:
            return np.zeros((k1 - k0, 2))
        blocks = []
        for b in range(k0 // NOISE_BLOCK, (k1 - 1) // NOISE_BLOCK + 1 if k1 > k0 else 0):
            draw = _noise_block(self.noise_seed, b, self.noise_std)
            lo, hi = max(k0 - b * NOISE_BLOCK, 0), min(k1 - b * NOISE_BLOCK, NOISE_BLOCK)
            blocks.append(draw[lo:hi])
        return np.vstack(blocks) if blocks else np.zeros((0, 2))

    def inputs(self, k0: int, k1: int, floor: bool = False
               ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Loop inputs of steps ``k0 .. k1-1``: reference and base motion at the step times
        ``k0 .. k1`` (shapes (m + 1, 2), (m + 1, 12)) and the noise (m, 2), ``m = k1 - k0``.

        ``floor``: the base at rest and no noise (the floor run)."""
        if not 0 <= k0 < k1 <= self.n:
            raise ValueError(f"inputs: steps [{k0}, {k1}) outside [0, {self.n})")
        t = self.loop_config.dt * np.arange(k0, k1 + 1, dtype=np.float64)
        if floor:
            return self.reference(t), np.zeros((t.size, 12)), np.zeros((k1 - k0, self.n_noise))
        base = self.base_stream.window(k0, k1 + 1)
        return self.reference(t), base, self.noise_window(k0, k1, base[:-1])

    @functools.cached_property
    def t(self) -> NDArray[np.float64]:
        """Step times including the final one, shape (n + 1,) [s]."""
        return self.loop_config.dt * np.arange(self.n + 1, dtype=np.float64)

    @functools.cached_property
    def ref(self) -> NDArray[np.float64]:
        """Reference at :attr:`t`, shape (n + 1, 2) [rad]."""
        return self.reference(self.t)

    @functools.cached_property
    def base(self) -> BaseMotion:
        """Base motion at :attr:`t` (n + 1 samples)."""
        return self.base_stream.motion()

    @functools.cached_property
    def noise(self) -> NDArray[np.float64]:
        """Encoder noise per step, shape (n, 2) [rad] (with an IMU (n, 14), see
        :meth:`noise_window`)."""
        return self.noise_window(0, self.n)

    def with_hardware(self, overrides: dict[str, Any]) -> ScenarioSetup:
        """The same set-up on the scenario's hardware table with ``overrides`` applied on top,
        e.g. ``{"motor": {"azimuth": {"v_max": 0.93}}}`` (checked like the table itself)."""
        hardware = load_hardware(self.scenario.plant["hardware"],
                                 overrides=merge_tables(_scale_override(self.scenario), overrides))
        plant = GimbalPlant(self.plant.model, self.plant.params, hardware)
        return dataclasses.replace(self, plant=plant)


@dataclass
class ControllerRun:
    """One controller on one scenario: the run, its floor run and their metrics."""

    result: SimResult
    floor: SimResult
    metrics: dict[str, Any]


def _scale_override(scenario: Scenario) -> dict[str, Any]:
    """The scenario's Eq. 7 scale as a hardware-table override."""
    scale = scenario.plant["disturbance_scale"]
    return {"disturbance": {"scale": {"azimuth": float(scale[0]),
                                      "elevation": float(scale[1])}}}


def setup_scenario(scenario: Scenario) -> ScenarioSetup:
    """Load the plant, the nominal model and the inputs a scenario names."""
    src = scenario.path.name
    model = build_model()
    params = load_params(scenario.plant["params"], overrides=scenario.plant["params_overrides"])
    hardware = load_hardware(scenario.plant["hardware"], overrides=_scale_override(scenario))
    plant = GimbalPlant(model, params, hardware)
    nominal = load_params(scenario.nominal["params"])
    if scenario.nominal["ideal"]:
        nominal = nominal.ideal()
    tm = scenario.timing
    dt = check_timing(tm, src)  # again: with_changes may have replaced entries
    loop_config = LoopConfig(dt=dt, mode=tm["mode"], delay_steps=tm["delay_steps"],
                             substeps=tm["substeps"],
                             scheme=tm.get("scheme", "etdrk4"),
                             ref_scheme=tm.get("ref_scheme", "flow"))
    duration = check_duration(scenario.duration, f"{src}: duration_s", dt, max_duration=None)
    n = round(duration / dt)  # a whole number of steps: check_duration made sure
    reference_from_config(scenario.reference, np.zeros(1), src, params.for_limits,
                          scenario.duration)  # checks

    def reference(t: NDArray[np.float64]) -> NDArray[np.float64]:
        return reference_from_config(scenario.reference, t, src, params.for_limits,
                                     scenario.duration)

    base = base_stream_from_config(scenario.base_motion, dt, scenario.duration, params.g,
                                   f"{src}: base_motion", base_dir=scenario.path.parent)
    if base.n < n + 1:
        raise ParameterError(f"{src}: base motion covers {(base.n - 1) * dt:.3f} s, the "
                             f"scenario needs {scenario.duration:.3f} s")
    for where, t_s in _switches(scenario):
        if t_s >= duration:
            log.warning("%s: %s = %g s lies beyond the run's %g s: it never happens in this "
                        "run", src, where, t_s, duration)
    imu = None
    if "imu" in scenario.sensors:
        imu = ImuModel.from_dict(scenario.sensors["imu"], f"{src}: sensors.imu")
    faults = SensorFaults.from_dict(scenario.faults, src, dt, duration, imu is not None)
    return ScenarioSetup(scenario, plant, nominal, loop_config, n, reference, base,
                         float(hardware.encoder.noise_std), int(scenario.sensors["noise_seed"]),
                         imu, faults)


def _switches(scenario: Scenario) -> list[tuple[str, float]]:
    """The scenario's timed changes: the plant switch and the roles' weight switches
    (field, time [s])."""
    out = [("switch.t_s", float(scenario.switch["t_s"]))] if scenario.switch else []
    out += [(f"learning.{name}.switch.t_s", float(role["switch"]["t_s"]))
            for name, role in scenario.roles.items() if "switch" in role]
    return out


def controller_table(name: str, scenario: Scenario) -> dict[str, Any]:
    """The controller's configuration: shipped defaults, their discrete-mode entries if the
    scenario runs discrete, then the scenario's own overrides."""
    defaults = read_table(scenario.controllers_table)
    if name not in defaults:
        raise ParameterError(f"{scenario.controllers_table.name} has no configuration for "
                             f"{name!r}")
    table = defaults[name]
    if scenario.timing["mode"] == "discrete":
        table = merge_tables(table, defaults.get(f"{name}_discrete", {}))
    table = merge_tables(table, scenario.controller_overrides.get(name, {}))
    if "base" in table:    # an assisted controller: the ADRC it assists, as that one runs
        table = {**{k: v for k, v in table.items() if k != "base"},
                 "adrc": controller_table(str(table["base"]), scenario)}
    return table


def controller_source(name: str, scenario: Scenario) -> str:
    """Where a controller's configuration comes from, for error messages: the shipped table,
    its discrete-mode entries and the scenario's overrides, as far as they take part."""
    parts = [f"{scenario.controllers_table.name} [{name}]"]
    if (scenario.timing["mode"] == "discrete"
            and f"{name}_discrete" in read_table(scenario.controllers_table)):
        parts.append(f"[{name}_discrete]")
    if name in scenario.controller_overrides:
        parts.append(f"{scenario.path.name} [controller_overrides.{name}]")
    return " + ".join(parts)


def make_controller(name: str, setup: ScenarioSetup, weights: str | Path | None = None,
                    untrained: bool = False, nets: Mapping[str, str | Path] | None = None
                    ) -> Controller:
    """Build the named controller for a scenario (see ``adaptive.controllers.CONTROLLERS``).

    A controller with a network (``nn_adrc``) loads ``weights`` (default: the weights
    ``gimbal train`` wrote last, :func:`scenarios.training.default_weights`); ``untrained``
    gives it the zero network instead (the legacy ADRC plus the estimator). A role of the
    scenario's ``[learning]`` table is its ``controller`` with the role's start weights
    (:func:`scenarios.adaptation.resolve_weights`; ``nets`` replaces training scenarios'
    nets by files).
    """
    role = setup.scenario.roles.get(name)
    if role is not None:
        from .adaptation import resolve_weights

        name = role["controller"]
        weights = resolve_weights(role["weights"], nets)
    if name not in CONTROLLERS:
        raise ParameterError(f"unknown controller {name!r}; available: {sorted(CONTROLLERS)}")
    config_cls, controller_cls = CONTROLLERS[name]
    source = controller_source(name, setup.scenario)
    config = config_cls.from_dict(controller_table(name, setup.scenario), source)
    try:  # checks against the timing (e.g. the discrete TD's h0 >= dt) name the tables too
        if not hasattr(controller_cls, "build"):
            return controller_cls(config, setup.plant.model, setup.plant.torque_limits,
                                  setup.loop_config)
        controller = controller_cls.build(config, setup.plant, setup.loop_config)
    except ParameterError:
        raise
    except ValueError as exc:
        raise ParameterError(f"{source}: {exc}") from None
    # a zero net (training runs) needs no guard; the monitor is asked for by a [monitor] table
    if isinstance(controller, AssistedAdrc):
        controller.monitor_config = (
            MonitorConfig.off() if untrained or setup.scenario.monitor is None
            else MonitorConfig.from_dict(setup.scenario.monitor,
                                         f"{setup.scenario.path.name}: monitor"))
    if isinstance(controller, NnAdrcController) and not untrained:
        from adaptive.nn import load_compensator  # torch: only where a network is loaded

        from .training import default_weights

        path = Path(weights) if weights is not None else default_weights()
        model, meta = load_compensator(path, expect_inputs=controller.input_names,
                                       expect_outputs=controller.output_names,
                                       expect_layout=controller.layout)
        _check_base_feed(meta, controller, path, setup.scenario)
        controller.set_compensator(model, {**meta, "weights_file": str(path)})
        if role is not None and role["online"]:   # the trainer's nets act within its bound
            controller.output_bound = float(setup.scenario.online["output_bound"])
    return controller


def _trained_feed(meta: Mapping[str, Any]) -> bool | None:
    """Whether a net's training run fed the base motion to the CTM: its metadata's
    ``feed_base_motion``, or (older files) that of the shipped training scenario it names;
    None if unknown."""
    if isinstance(meta.get("feed_base_motion"), bool):
        return bool(meta["feed_base_motion"])
    from .scenario import discover, load_scenario

    name = meta.get("scenario")
    if not isinstance(name, str) or name not in discover():
        return None
    return bool(controller_table("nn_adrc", load_scenario(name))["adrc"]["feed_base_motion"])


def _check_base_feed(meta: Mapping[str, Any], controller: NnAdrcController, path: Path,
                     scenario: Scenario) -> None:
    """Warn when a net learnt with the base motion fed to the CTM runs without it, or the
    other way round: the residual it compensates is not the one of this loop."""
    trained = _trained_feed(meta)
    feed = controller.config.feed_base_motion
    if trained is None or trained == feed:
        return
    how = {True: "with the base motion fed to the CTM (an IMU)",
           False: "without the base motion fed to the CTM"}
    log.warning("%s: the net was trained %s (training scenario %s) but runs %s on %s: it "
                "compensates a residual this loop does not have", path, how[trained],
                meta.get("scenario", "?"), how[feed], scenario.path.name)


class _Collector:
    """A chunk sink that keeps every chunk (the in-memory run)."""

    def __init__(self) -> None:
        self.chunks: list[dict[str, NDArray[np.float64]]] = []

    def __call__(self, start: int, signals: dict[str, NDArray[np.float64]]) -> None:
        self.chunks.append(signals)

    def signals(self, names: tuple[str, ...]) -> dict[str, NDArray[np.float64]]:
        return {k: (np.vstack([c[k] for c in self.chunks]) if self.chunks
                    else np.zeros((0, len(AXES)))) for k in names}


def simulate(loop: ClosedLoop, setup: ScenarioSetup, floor: bool = False,
             compiled: bool = True, progress: Callable[[int, int], None] | None = None,
             sink: ChunkSink | None = None, keep: bool = True,
             timings: dict[str, float] | None = None,
             schedule: InputSchedule | None = None,
             p_ctrl: NDArray[np.float64] | None = None, derived: bool = True,
             channels: tuple[str, ...] | None = None) -> SimResult:
    """One run of ``loop`` on the scenario's inputs (``floor``: no disturbance, base at rest).

    The run goes segment by segment (:data:`SEGMENT_STEPS` steps of inputs at a time) and
    chunk by chunk. The chunks of each ``ClosedLoop.run`` call (a segment, or the piece of
    it up to the next scheduled change) come as one block (views of the loop's output rows,
    ``sink_block``); the block's signals, with
    the derived channel ``tau_res`` (the Eq. 7 residual: the nominal CTM's torque at the true
    motion minus the motor torque [N m], the joint disturbance that
    :func:`analysis.disturbance_fit.fit_eq7_csv` fits), go to ``sink``. An exception (e.g. a
    Ctrl-C) passes the chunks finished so far on before it propagates.

    Parameters
    ----------
    loop : ClosedLoop
    setup : ScenarioSetup
    floor : bool
        The floor run: zero Eq. 7 disturbance, base at rest, no encoder noise.
    compiled : bool
        Compiled chunked rollout (default) or the Python step loop.
    progress : callable, optional
        ``progress(done, total)`` between chunks.
    sink : callable, optional
        ``sink(start, signals)`` per block (:data:`adaptive.loop.ChunkSink`; at most
        :data:`SEGMENT_STEPS` samples).
    keep : bool
        Keep the samples in the returned result (default); ``False`` returns a result with
        no samples, for runs whose samples went to ``sink`` (memory bounded by a constant).
    timings : dict, optional
        Filled with the wall times [s] spent computing the inputs (``inputs_s``), in the
        compiled rollout itself (``rollout_s``: ``ClosedLoop.run`` less its sink calls) and
        in the sinks, ``tau_res`` and events included (``sinks_s``).
    schedule : InputSchedule, optional
        Changes of ``p_true``, ``k_dist`` and the weights in ``p_ctrl`` during the run
        (:mod:`scenarios.schedule`): the run is split at their steps, and with an online
        trainer at every chunk boundary (the trainer sees each chunk after the other sinks).
        What was applied and the trainer's records go into the result's metadata.
    p_ctrl : ndarray, optional
        Controller parameter vector (default ``loop.controller.params()``): one loop serves
        every tuning of its controller's structure (campaigns sweep gains this way).
    derived : bool
        Compute ``tau_res`` and the end-stop events (default). ``False`` for a run whose
        sinks need only the loop's own signals (a floor run scored for its MTE): the chunks
        and the result then have no ``tau_res`` and the result no events.
    channels : tuple of str, optional
        Join and pass on only these of the loop's signals (default: all), e.g. a floor run's
        :attr:`analysis.streaming.MetricsAccumulator.CHANNELS` with ``derived=False``; with
        ``derived`` they must include those ``tau_res`` needs (:data:`DERIVED_FROM`).

    Returns
    -------
    SimResult
        Metadata, status, message and end-stop events (and the samples if ``keep``).
    """
    if derived and channels is not None and not set(DERIVED_FROM) <= set(channels):
        raise ValueError(f"simulate: channels {list(channels)} lack "
                         f"{sorted(set(DERIVED_FROM) - set(channels))}, which tau_res and "
                         "the events need (or pass derived=False)")
    plant = setup.plant
    n = setup.n
    k_dist = np.zeros_like(plant.k_dist()) if floor else plant.k_dist()
    p_true, p_nom = plant.p(), setup.nominal.to_vector()
    p_ctrl = loop.controller.params() if p_ctrl is None else p_ctrl
    collector = _Collector() if keep else None
    events: list[dict[str, Any]] = []
    contact_prev = np.zeros(len(AXES), dtype=bool)
    # the schedule's own sink (the trainer, the rollback watch) reads the unfiltered channels
    schedule_sink = schedule.sink() if schedule is not None else None
    consumers = [c for c in (collector, sink) if c is not None]
    x = loop.initial_state(setup.reference(np.zeros(1))[0])
    monitor = loop.controller.monitor if isinstance(loop.controller, AssistedAdrc) else None
    out = None
    clock = {"inputs_s": 0.0, "rollout_s": 0.0, "sinks_s": 0.0}
    # an exception (a Ctrl-C) stops loop.run after it has passed its finished chunks on
    for k0 in range(0, n, SEGMENT_STEPS):
        k1 = min(k0 + SEGMENT_STEPS, n)
        t0 = time.perf_counter()
        ref, base, noise = setup.inputs(k0, k1, floor)
        clock["inputs_s"] += time.perf_counter() - t0

        def block(start: int, signals: dict[str, NDArray[np.float64]], k0: int = k0,
                  base: NDArray[np.float64] = base) -> None:
            nonlocal contact_prev
            t_block = time.perf_counter()
            every = signals
            if channels is not None:
                signals = {k: signals[k] for k in channels}
            if derived:
                m = signals["q"].shape[0]
                tau_ctm, _ = plant.model.inverse(signals["q"], signals["qd"],
                                                 signals["qdd"],
                                                 base[start - k0:start - k0 + m],
                                                 setup.nominal)
                signals["tau_res"] = np.asarray(tau_ctm) - signals["tau_motor"]
                contact = signals["contact"] > 0.5
                prev = np.vstack([contact_prev, contact[:-1]])
                for k, j in np.argwhere(contact & ~prev):
                    events.append({"kind": "end_stop", "axis": AXES[j],
                                   "t": float((start + k) * setup.loop_config.dt)})
                contact_prev = contact[-1]
            if monitor is not None and "rta_trip" in signals:
                events.extend(monitor.decode(signals, start, setup.loop_config.dt))
            for consumer in consumers:
                consumer(start, signals)
            if schedule_sink is not None:
                schedule_sink(start, {**every, **signals})
            clock["sinks_s"] += time.perf_counter() - t_block

        def seg_progress(done: int, total: int, k0: int = k0) -> None:
            if progress is not None:
                progress(k0 + done, n)

        a = k0
        while a < k1:
            b = k1
            if schedule is not None:
                p_true, k_dist, p_ctrl = schedule.apply(a, p_true, k_dist, p_ctrl)
                b = schedule.horizon(a, loop.config.chunk, k1)

            def piece_progress(done: int, total: int, a: int = a, k0: int = k0,
                               k1: int = k1) -> None:
                seg_progress(a - k0 + done, k1 - k0)

            # the chunks of one loop.run call reach the sinks as one block (tau_res is
            # evaluated once per block, the sinks are called once): same samples, in order
            t0, s0 = time.perf_counter(), clock["sinks_s"]
            out = loop.run(x, ref[a - k0:b - k0 + 1], base[a - k0:b - k0 + 1],
                           noise[a - k0:b - k0], p_true, p_nom, k_dist, p_ctrl,
                           compiled=compiled, progress=piece_progress, sink=block,
                           sink_block=b - a, start_step=a)
            clock["rollout_s"] += time.perf_counter() - t0 - (clock["sinks_s"] - s0)
            x = out.final_state
            if out.status != "ok":
                break
            a = b
        if out is not None and out.status != "ok":
            break
    assert out is not None                                  # n >= 1 (check_duration)
    if timings is not None:
        timings.update(clock)
    meta = {"scenario": setup.scenario.name, "controller": loop.controller.name,
            "controller_config": loop.controller.config_dict(),
            "timing": {"mode": loop.config.mode, "dt_s": loop.config.dt,
                       "delay_steps": loop.delay, "substeps": loop.n_sub,
                       "scheme": loop.config.scheme, "ref_substeps": loop.n_ref_sub,
                       "reference_states": "flow" if loop.uses_flow else (
                           "rk4" if loop.reference_states else "none")},
            "plant": plant.params.source, "hardware": plant.hardware.source,
            "nominal": setup.nominal.source,
            "base_motion": "rest" if floor else setup.base_stream.source, "floor": floor}
    if schedule is not None:
        meta["input_changes"] = [{"t_s": k * setup.loop_config.dt, "what": what}
                                 for k, what in schedule.applied]
        if schedule.trainer is not None:
            meta["online"] = schedule.trainer.summary()
            meta["online_updates"] = schedule.trainer.records_table()
            meta["online_trace"] = schedule.trainer.trace()
    names = loop.signal_names if channels is None else tuple(channels)
    names = (*names, "tau_res") if derived else names
    signals = collector.signals(names) if collector else {k: np.zeros((0, 2)) for k in names}
    n_kept = signals["q"].shape[0]
    t = np.arange(n_kept, dtype=np.float64) * setup.loop_config.dt
    result = SimResult(t, signals, meta, out.status, out.message, events)
    for event in events:
        if event["kind"] == "end_stop":
            log.warning("end stop touched: %s at t = %.4f s", event["axis"], event["t"])
        else:
            log.warning("monitor trip %d: %s %s at t = %.4f s (value %s, bound %s)",
                        event["trip"], event["cause"], event["axis"], event["t"],
                        event["value"], event["bound"])
    return result


def monitor_block(controller: Controller, result: SimResult) -> dict[str, Any]:
    """The runtime-assurance entries of a controller's ``metrics.json`` (empty for a
    controller without a monitor): the bounds, every trip (time [s], axis, cause, value and
    bound in SI) and when the assist was switched off for the run (``disabled_at_s``, None if
    never)."""
    if not isinstance(controller, AssistedAdrc):
        return {}
    cfg = controller.monitor_config
    trips = [{k: v for k, v in e.items() if k != "kind"} for e in result.events
             if e["kind"] == "monitor_trip"]
    last = [e["t"] for e in trips if e["trip"] >= cfg.max_trips]
    return {"monitor": {"config": cfg.to_dict(), "n_trips": len(trips), "trips": trips,
                        "disabled_at_s": last[0] if cfg.enabled and last else None}}


def run_scenario(scenario: Scenario, controllers: list[str] | None = None,
                 compiled: bool = True, with_floor: bool = True,
                 progress: Callable[[str, int, int], None] | None = None,
                 setup: ScenarioSetup | None = None,
                 weights: str | Path | None = None,
                 nets: Mapping[str, str | Path] | None = None) -> dict[str, ControllerRun]:
    """Run each controller on the scenario (and its floor); return runs and metrics.

    The samples are kept in memory (for long runs, :func:`scenarios.outputs.run_to_files`
    streams them to files instead). ``setup`` reuses an already loaded
    :func:`setup_scenario` of the same scenario.
    ``weights`` is the network file of ``nn_adrc`` (see :func:`make_controller`); ``nets``
    gives the roles' training scenarios' nets as files (:mod:`scenarios.adaptation`).
    Scenarios with a plant switch or roles add the adaptation metrics
    (:meth:`scenarios.adaptation.AdaptationMetrics.summary`, the online trainer's summary).
    """
    from .adaptation import AdaptationMetrics, adaptation_block, make_schedule

    setup = setup or setup_scenario(scenario)
    runs = {}
    for name in controllers or list(scenario.controllers):
        controller = make_controller(name, setup, weights, nets=nets)
        loop = setup.loop(controller)

        def report(done: int, total: int, name: str = name) -> None:
            if progress is not None:
                progress(name, done, total)

        acc = MetricsAccumulator(setup.loop_config.dt)
        adapt = AdaptationMetrics(setup.loop_config.dt, setup.n)

        result = simulate(loop, setup, compiled=compiled, progress=report,
                          sink=fan_out(acc, adapt if scenario.switch or scenario.roles
                                       else None),
                          schedule=make_schedule(name, loop, setup, False, nets))
        metrics: dict[str, Any] = acc.result()
        metrics.update(adaptation_block(scenario, adapt, result.meta))
        if with_floor:
            floor_acc = MetricsAccumulator(setup.loop_config.dt)
            floor = simulate(loop, setup, floor=True, compiled=compiled, sink=floor_acc,
                             schedule=make_schedule(name, loop, setup, True, nets))
            metrics["floor_mte_deg"] = floor_acc.result()["mte_deg"]
        else:
            floor = result
            metrics["floor_mte_deg"] = metrics["mte_deg"]
        metrics.update(monitor_block(controller, result))
        metrics["status"] = result.status
        if result.message:
            metrics["message"] = result.message
        runs[name] = ControllerRun(result, floor, metrics)
    return runs
