"""``gimbal export-controller``: a scenario's discrete controller as C, with its proof.

:func:`export_controller` runs the scenario in ``discrete`` timing, records what its
controller read and computed at each sample, writes the C export of the same controller
(:mod:`adaptive.embedded.controller_c`), builds it, replays the recording through it
(``make check``), closes the simulated loop with the compiled C (software in the loop,
:mod:`adaptive.embedded.sil`), times the step on this host and writes ``report.json``.

Tolerances of the replay (relative, per output column, :func:`adaptive.embedded.replay_error`):
``double`` 1e-12; ``single`` :func:`single_precision_bound`.
"""

from __future__ import annotations

import importlib.util
import json
import logging
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adaptive.controllers import Controller
from adaptive.embedded.controller_c import (
    ControllerStep,
    build_export,
    controller_step,
    write_sources,
)
from adaptive.embedded.recording import Recording, replay_error, write_recording
from analysis.streaming import MetricsAccumulator
from codegen.validation import ParameterError

from .runner import ScenarioSetup, make_controller, setup_scenario, simulate
from .scenario import Scenario
from .schedule import InputSchedule

__all__ = ["EXPORTABLE", "DOUBLE_TOLERANCE", "BENCH_STEPS", "discrete_scenario",
           "export_controller", "float32_storage_replay", "record_run",
           "single_precision_bound"]

log = logging.getLogger(__name__)

#: Controllers ``gimbal export-controller`` exports (the oracle ``ctm_adrc_ideal`` reads the
#: plant's true motion, which no gimbal measures).
EXPORTABLE = ("adrc", "nn_adrc", "ctm_adrc")
#: Replay tolerance of the double-precision export (relative).
DOUBLE_TOLERANCE = 1e-12
#: Steps the host benchmark times (the recording repeated).
BENCH_STEPS = 1_000_000
#: float32's unit roundoff.
_EPS32 = 2.0 ** -24


def discrete_scenario(scenario: Scenario) -> Scenario:
    """``scenario`` in discrete timing (its own delay and step), checked for what the export
    cannot follow."""
    if scenario.switch or scenario.roles:
        raise ParameterError(f"{scenario.path.name}: export-controller needs a scenario "
                             "without a plant switch or [learning] roles (its recording and "
                             "software-in-the-loop run have fixed plant and weights)")
    return scenario.with_changes(timing={"mode": "discrete"})


def record_run(setup: ScenarioSetup, controller: Controller,
               schedule: InputSchedule | None = None
               ) -> tuple[ControllerStep, Recording, dict[str, float]]:
    """Run ``controller`` (built for ``setup``, discrete) on ``setup`` and record it.

    ``schedule`` (optional) changes the weights during the run (new nets installed at given
    samples, :mod:`scenarios.schedule`); the step's configuration is the run's start, and
    the recording's ``changes`` list what the schedule applied, as ``[sample, label]``.

    Returns
    -------
    step : ControllerStep
        The controller's sample as CasADi functions.
    recording : Recording
        Per sample: the encoder readings (``y``, as the controller saw them), the reference,
        the base motion the IMU gave (the base plus the scenario's IMU error, the same noise
        the loop added) and the command the simulation computed (the ``tau_cmd`` that reached
        the drives ``delay_steps`` samples later; the last ``delay_steps`` samples, whose
        command never acted, are left out) with the monitor's record.
    mte : dict
        The simulation's MTE per axis [deg].
    """
    if setup.hold_encoder:
        raise ParameterError(f"{setup.scenario.path.name}: export-controller does not "
                             "replay a stuck-encoder fault")
    loop = setup.loop(controller)
    acc = MetricsAccumulator(setup.loop_config.dt)
    result = simulate(loop, setup, sink=acc, schedule=schedule)
    if result.status != "ok":
        raise RuntimeError(f"{setup.scenario.name} / {controller.name}: {result.message}")
    p_nom = setup.nominal.to_vector()
    step = controller_step(controller, p_nom, setup.loop_config)
    sig, d, n = result.signals, loop.delay, setup.n
    ref, base, noise = setup.inputs(0, n)
    seen = base[:n] + noise[:, 2:14] if setup.imu is not None else base[:n]
    parts = [sig["y"], sig["ref"], *([seen] if step.reads_base else [])]
    inputs = np.hstack(parts)[:n - d]
    outputs = np.hstack([sig["tau_cmd"][d:], *(sig[k][:n - d] for k in step.record_signals)])
    x0 = loop.initial_state(ref[0])
    init = np.r_[x0[:2], ref[0], seen[0] if step.reads_base else np.zeros(0)]
    meta = {"scenario": setup.scenario.name, "controller": controller.name,
            "delay_steps": d, "init_inputs": init.tolist(),
            "changes": [list(c) for c in (schedule.applied if schedule is not None else [])],
            "note": "inputs at sample k, outputs: the command computed at k (it acts from "
                    "k + delay_steps) and the monitor's record at k"}
    rec = Recording(inputs, outputs, step.input_names, step.output_names,
                    setup.loop_config.dt, meta)
    return step, rec, acc.result()["mte_deg"]


def float32_storage_replay(step: ControllerStep, rec: Recording) -> NDArray[np.float64]:
    """The step in double precision with its state, inputs and parameters rounded to
    float32 at every sample: the outputs a float build gets from storage alone."""
    def f32(v: Any) -> NDArray[np.float64]:
        return np.asarray(v, dtype=np.float64).ravel().astype(np.float32).astype(np.float64)

    init = np.asarray(rec.meta["init_inputs"])
    x = f32(step.init(init))
    params = [f32(v) for v in step.parameter_inputs()]
    out = np.empty_like(rec.outputs)
    for k in range(rec.inputs.shape[0]):
        x_next, y = step.step(x, f32(rec.inputs[k]), *params)
        out[k] = np.asarray(y).ravel()
        x = f32(x_next)
    return out


def single_precision_bound(step: ControllerStep, rec: Recording) -> tuple[float, float]:
    """Replay tolerance of the single-precision export and the storage error it scales.

    A float build rounds what it stores (state, inputs, parameters) to float32 at every
    sample, and each operation of the step to float32. The first part is measured: the same
    step in double with only the storage rounded (:func:`float32_storage_replay`), compared
    with the recording, gives ``e_s``. The operations' rounding propagates through the same
    dynamics (the controller's filters carry it from sample to sample as they carry the
    stored values' rounding); each operation adds at most one unit roundoff to its operands',
    the stored values having one each: the step's longest chain of operations from the
    stored values to an output (``depth``, counted in the step's instructions) rounds at
    most ``depth`` times. Bound: ``(1 + depth) e_s``, and at least ``(1 + depth) eps32``.
    """
    err, _ = replay_error(float32_storage_replay(step, rec), rec.outputs)
    depth = _chain_depth(step)
    return (1 + depth) * max(err, _EPS32), err


def _chain_depth(step: ControllerStep) -> int:
    """Longest chain of dependent operations in the step's instructions (inputs at depth 0)."""
    import casadi as ca

    f = step.step
    depth: dict[int, int] = {}
    longest = 0
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        if op in (ca.OP_INPUT, ca.OP_CONST, ca.OP_PARAMETER):
            d = 0
        else:
            d = 1 + max((depth.get(i, 0) for i in f.instruction_input(k)), default=0)
        for o in f.instruction_output(k):
            depth[o] = d
        longest = max(longest, d)
    return longest


def _run_make(folder: Path, target: str) -> dict[str, Any]:
    """``make -C folder target`` whose program prints one JSON line; that line parsed."""
    proc = subprocess.run(["make", "-s", "-C", str(folder), target], capture_output=True,
                          text=True, check=False)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"make -C {folder} {target} failed:\n{proc.stdout}{proc.stderr}")
    out: dict[str, Any] = {}
    for ln in lines:
        out.update(json.loads(ln))
    return out


def _sil_mte(folder: Path, setup: ScenarioSetup, init: NDArray[np.float64]) -> dict[str, float]:
    """MTE per axis [deg] of the loop closed by the compiled export (software in the loop)."""
    from adaptive.embedded.sil import CController, run_sil

    build_export(folder, "libgimbal_ctrl.so")
    plant, n = setup.plant, setup.n
    ref, base, noise = setup.inputs(0, n)
    acc = MetricsAccumulator(setup.loop_config.dt)
    done = run_sil(CController(folder), plant, setup.loop_config, ref, base, noise,
                   plant.p(), setup.nominal.to_vector(), plant.k_dist(), init, acc)
    if done < n:
        raise RuntimeError(f"software in the loop diverged at sample {done}")
    return dict(acc.result()["mte_deg"])


def _mcu_block(folder: Path) -> dict[str, Any] | None:
    """``adaptive.embedded.mcu.measure_mcu`` of the export, when that module and its
    toolchain are there (None otherwise; a failure of the measurement itself raises)."""
    if importlib.util.find_spec("adaptive.embedded.mcu") is None:
        return None
    from adaptive.embedded import mcu

    if not mcu.toolchain_available():
        log.warning("no MCU measurement in report.json: the cross toolchain is missing")
        return None
    return dict(mcu.measure_mcu(folder))


def export_controller(scenario: Scenario, name: str, out: Path, precision: str = "double",
                      weights: str | Path | None = None, bench_steps: int = BENCH_STEPS,
                      sil: bool = True) -> dict[str, Any]:
    """Write, build and check the C export of controller ``name`` on ``scenario``.

    Parameters
    ----------
    scenario : Scenario
        Run in ``discrete`` timing (its ``delay_steps`` and ``dt_s``).
    name : str
        One of :data:`EXPORTABLE`.
    out : Path
        Export folder (created; an existing export there is replaced).
    precision : str
        ``"double"`` or ``"single"``.
    weights : str or Path, optional
        The net of ``nn_adrc`` (default as ``gimbal run``: the last ``gimbal train``).
    bench_steps : int
        Steps the host benchmark times (0: no benchmark).
    sil : bool
        Run the software-in-the-loop comparison.

    Returns
    -------
    dict
        ``report.json``'s content.
    """
    if name not in EXPORTABLE:
        raise ParameterError(f"--controller {name!r}; allowed: {list(EXPORTABLE)}")
    setup = setup_scenario(discrete_scenario(scenario))
    step, rec, sim_mte = record_run(setup, make_controller(name, setup, weights))
    if precision == "single":
        tolerance, storage_err = single_precision_bound(step, rec)
    else:
        tolerance, storage_err = DOUBLE_TOLERANCE, None
    if out.is_dir() and any(out.iterdir()):
        if not (out / "layout.json").is_file():
            raise ParameterError(f"--out {out}: the folder holds files and no export; give "
                                 "an empty folder or an earlier export's")
        shutil.rmtree(out)
    desc = f"{setup.scenario.name}, {name}"
    write_sources(step, out, precision, np.asarray(rec.meta["init_inputs"]), desc, tolerance)
    write_recording(out, rec)
    from adaptive.embedded.readme import write_readme

    write_readme(out, step, precision, desc, tolerance)
    build_export(out)
    check = _run_make(out, "check")
    report: dict[str, Any] = {
        "scenario": setup.scenario.name, "controller": name, "precision": precision,
        "n_samples": rec.inputs.shape[0], "replay_max_rel_err": check["replay_max_rel_err"],
        "replay_tolerance": tolerance, "replay_worst_output":
            step.output_names[int(check["worst_output"])],
        **({"float32_storage_rel_err": storage_err} if storage_err is not None else {}),
        "sim_mte_deg": dict(sim_mte)}
    if sil:
        sil_mte = _sil_mte(out, setup, np.asarray(rec.meta["init_inputs"]))
        report["sil_mte_deg"] = sil_mte
        report["sil_minus_sim_mte_deg"] = {k: sil_mte[k] - sim_mte[k] for k in sim_mte}
    if bench_steps:
        bench = subprocess.run([str(out / "check_replay"), str(out / "recording.bin"),
                                repr(tolerance), str(bench_steps)], capture_output=True,
                               text=True, check=True)
        lines = [json.loads(ln) for ln in bench.stdout.splitlines() if "host_step_ns" in ln]
        report["host_step_ns"] = lines[0]["host_step_ns"]
        report["host_bench_steps"] = lines[0]["n_steps"]
        report["host_timer_overhead_ns"] = lines[0]["timer_overhead_ns"]
    (out / "report.json").write_text(json.dumps(report, indent=1) + "\n")
    mcu = _mcu_block(out) if precision == "single" else None   # the MCU build is float
    if mcu is not None:
        report["mcu"] = mcu
        (out / "report.json").write_text(json.dumps(report, indent=1) + "\n")
    return report
