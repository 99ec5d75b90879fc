"""``gimbal rt``: a scenario's exported controller in a real-time loop beside the hardware.

:func:`run_rt` runs the scenario in ``discrete`` timing (the simulation the run is judged
against), writes and builds the C export of its controller and the hardware simulator of its
plant, feeds each process its side of the inputs (the controller the reference, the hardware
the base motion and the sensor noise), runs both, and writes into the output folder:

- ``<controller>.h5``: the run's signals (:class:`adaptive.signal_file.SignalWriter`, as
  ``gimbal run``): the plant stepped again under the torques the hardware applied (the same
  step function as the hardware process), with the encoder readings checked against the
  hardware's;
- ``rt.json``: timing statistics (wake jitter, exchange latency, step time, in us),
  deadline misses and late samples, the watchdogs' records, the MTE of the run and of the
  simulation, and how far the samples the controller read and the commands it wrote are
  from the simulation's (over the ticks before the first late or skipped sample).
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adaptive.embedded.controller_c import build_export, write_sources
from adaptive.embedded.sil import run_sil
from adaptive.realtime.build import build_controller, build_hardware, build_keep_awake
from adaptive.realtime.launch import CTRL_FIXED, ProcessOutcome, RtOptions, RtProcesses
from adaptive.realtime.plant_c import write_plant_sources
from adaptive.signal_file import SignalWriter
from analysis.streaming import MetricsAccumulator, fan_out
from codegen import validation as check
from codegen.validation import ParameterError

from .export import DOUBLE_TOLERANCE, EXPORTABLE, discrete_scenario, record_run
from .runner import make_controller, setup_scenario
from .scenario import Scenario

__all__ = ["MISS_POLICY", "run_rt", "percentiles_us"]

log = logging.getLogger(__name__)

#: What happens on a missed deadline (rt.json ``miss_policy``).
MISS_POLICY = ("hardware: a tick whose command has not arrived holds the last torque applied "
               "(a late sample); controller: woken late, it steps on the newest sample and "
               "counts the skipped ones as missed deadlines")
#: Relative tolerance of "equal to the simulation" (the C step against the simulation's
#: compiled step: both double, no fused multiply-add; rounding only).
EQUAL_RTOL = 1e-9


def percentiles_us(values_ns: NDArray[np.float64]) -> dict[str, float]:
    """``{p50, p99, max}`` of ``|values_ns|`` in microseconds (NaN for no values)."""
    if values_ns.size == 0:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan")}
    v = np.abs(np.asarray(values_ns, dtype=float)) / 1e3
    return {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)),
            "max": float(v.max())}


class _AppliedTorques:
    """The torques the hardware applied, as a controller for :func:`run_sil`: the loop
    delays what call ``k`` returns by ``delay`` steps, so call ``k`` returns the torque
    applied at ``k + delay``."""

    n_in = 4

    def __init__(self, applied: NDArray[np.float64], delay: int) -> None:
        self._next = np.vstack([applied[delay:], np.zeros((delay, 2))])
        self._k = 0

    def init(self, first: NDArray[np.float64]) -> None:
        self._k = 0

    def step(self, inputs: NDArray[np.float64]) -> NDArray[np.float64]:
        out = self._next[self._k]
        self._k += 1
        return out


def _equality(ctrl: NDArray[np.float64], hw: NDArray[np.float64], rec_in: NDArray[np.float64],
              rec_out: NDArray[np.float64], n_in: int, delay: int) -> dict[str, Any]:
    """Samples the controller read and commands it wrote against the simulation's.

    The run is the simulation as long as every torque the hardware applied was the fresh
    command of its tick and the controller stepped on every sample: compared are the ticks
    before the first late sample (hardware) or skipped sample (controller); after it the
    two loops differ by design.
    """
    ticks = ctrl[:, 0].astype(int)
    late = np.flatnonzero(hw[delay:, 6] != 1) + delay
    first_late = int(late[0]) if late.size else hw.shape[0]
    skipped = np.flatnonzero(np.diff(ticks, prepend=-1) != 1)
    upto = min(int(np.searchsorted(ticks, first_late)), rec_in.shape[0],
               int(skipped[0]) if skipped.size else ctrl.shape[0])
    got_in = ctrl[:upto, CTRL_FIXED:CTRL_FIXED + n_in]
    got_out = ctrl[:upto, CTRL_FIXED + n_in:]
    scale_in = np.maximum(np.abs(rec_in[:upto]).max(axis=0, initial=0.0), 1e-300)
    scale_out = np.maximum(np.abs(rec_out[:upto]).max(axis=0, initial=0.0), 1e-300)
    err_in = float((np.abs(got_in - rec_in[:upto]) / scale_in).max(initial=0.0))
    err_out = float((np.abs(got_out - rec_out[:upto]) / scale_out).max(initial=0.0))
    return {"ticks_compared": upto, "first_late_tick": first_late if late.size else None,
            "inputs_max_rel_err": err_in, "outputs_max_rel_err": err_out,
            "rtol": EQUAL_RTOL,
            "equal": bool(upto > 0 and err_in <= EQUAL_RTOL and err_out <= EQUAL_RTOL)}


def _write_inputs(folder: Path, *arrays: NDArray[np.float64]) -> None:
    np.concatenate([np.ascontiguousarray(a, dtype=np.float64).ravel() for a in arrays])\
        .tofile(folder)


def run_rt(scenario: Scenario, name: str, out: Path, weights: str | Path | None = None,
           options: RtOptions | None = None, on_start: Any = None, mavlink: str | None = None,
           status_hz: float = 50.0) -> dict[str, Any]:
    """Run controller ``name`` on ``scenario`` in real time against the hardware simulator.

    Parameters
    ----------
    scenario : Scenario
        Run in ``discrete`` timing (its ``dt_s``, ``delay_steps`` and duration).
    name : str
        One of :data:`scenarios.export.EXPORTABLE`.
    out : Path
        Output folder (created).
    weights : str or Path, optional
        The net of ``nn_adrc`` (default as ``gimbal run``).
    options : RtOptions, optional
        How the processes run (default: real time, spin waits, pinned, SCHED_FIFO 50).
    on_start : callable, optional
        ``on_start(processes)`` called once both processes are started (the kill tests wait
        for ticks in it and signal a process; a MAVLink client is started in it).
    mavlink : str, optional
        A pymavlink connection string (``udpin:HOST:PORT``, ``udpout:HOST:PORT``): the
        reference comes from ``GIMBAL_DEVICE_SET_ATTITUDE`` through the bridge
        (:mod:`adaptive.realtime.mavlink`), which sends the attitude status at ``status_hz``;
        the run is then not compared with a simulation (its reference is not the
        scenario's).
    status_hz : float
        Rate of ``GIMBAL_DEVICE_ATTITUDE_STATUS`` [Hz].

    Returns
    -------
    dict
        ``rt.json``'s content.
    """
    if name not in EXPORTABLE:
        raise ParameterError(f"--controller {name!r}; allowed: {list(EXPORTABLE)}")
    options = options or RtOptions()
    if scenario.switch or scenario.roles:
        raise ParameterError(f"{scenario.path.name}: gimbal rt needs a scenario without a "
                             "plant switch or [learning] roles (the hardware simulator's "
                             "plant and the controller's weights are fixed for the run)")
    setup = setup_scenario(discrete_scenario(scenario))
    if setup.hold_encoder:
        raise ParameterError(f"{scenario.path.name}: gimbal rt does not run a stuck-encoder "
                             "fault (the hardware simulator's encoders do not stick)")
    controller = make_controller(name, setup, weights)
    step, rec, sim_mte = record_run(setup, controller)
    out.mkdir(parents=True, exist_ok=True)
    build = out / "build"
    init = np.asarray(rec.meta["init_inputs"])
    write_sources(step, build / "controller", "double", init,
                  f"{setup.scenario.name}, {name}", DOUBLE_TOLERANCE)
    build_export(build / "controller", "libgimbal_ctrl.a")
    write_plant_sources(setup.plant, setup.loop_config, build / "hardware")
    hw_exe = build_hardware(build / "hardware")
    ctrl_exe = build_controller(build / "controller")
    n, d, plant = setup.n, setup.loop_config.delay_steps, setup.plant
    ref, base, noise = setup.inputs(0, n)
    x0 = setup.loop(controller).initial_state(ref[0])[:plant.n_states]
    _write_inputs(out / "hardware_inputs.bin", base, noise, x0)
    _write_inputs(out / "controller_inputs.bin", init, ref[:n])
    if mavlink is not None:
        options = replace(options, live_reference=True)
    procs = RtProcesses(hw_exe, ctrl_exe, out, n, d, noise.shape[1], options,
                        build_keep_awake() if options.keep_awake else None)
    bridge = None if mavlink is None else _start_bridge(
        procs.shm, mavlink, status_hz, n * setup.loop_config.dt, plant.params.for_limits,
        out / "mavlink_log.jsonl")
    try:
        if on_start is not None:
            on_start(procs)
        hw, ctrl = procs.wait(timeout=60.0 + 5 * n * setup.loop_config.dt)
    except BaseException:
        procs.stop()
        if bridge is not None:
            bridge.kill()
        raise
    report = _report(setup.scenario.name, name, options, hw, ctrl, sim_mte, rec,
                     len(step.input_names), d)
    if bridge is not None:
        _, err = bridge.communicate(timeout=30)
        report["mavlink"] = {"url": mavlink, "status_hz": status_hz,
                             "returncode": bridge.returncode,
                             **({"stderr": err.strip()[-2000:]} if err.strip() else {})}
        report["sim_mte_deg"] = report["equal_to_simulation"] = None
        ref = _used_reference(ctrl.rows, n, init[2:4])
    report["mte_deg"] = _replay(out / f"{name}.h5", setup, hw, ref, base, noise, x0,
                                report)
    (out / "rt.json").write_text(json.dumps(report, indent=1) + "\n")
    return report


def _start_bridge(shm: str, url: str, status_hz: float, duration: float,
                  limits: NDArray[np.float64], log_path: Path) -> subprocess.Popen[str]:
    """The MAVLink bridge process (this checkout's package first on its path)."""
    root = str(Path(__file__).resolve().parents[1])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [root, *filter(None, [os.environ.get("PYTHONPATH")])])}
    return subprocess.Popen(
        [sys.executable, "-m", "adaptive.realtime.mavlink", shm, url, repr(status_hz),
         repr(duration), *(repr(float(v)) for v in limits), str(log_path)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)


def _used_reference(ctrl: NDArray[np.float64], n: int, start: NDArray[np.float64]
                    ) -> NDArray[np.float64]:
    """The reference the controller tracked per tick, shape (n + 1, 2) (held over ticks it
    skipped or did not reach)."""
    ref = np.full((n + 1, 2), np.nan)
    ref[0] = start
    ref[ctrl[:, 0].astype(int)] = ctrl[:, CTRL_FIXED + 2:CTRL_FIXED + 4]
    for k in range(1, n + 1):
        if np.isnan(ref[k, 0]):
            ref[k] = ref[k - 1]
    return ref


def _report(scenario: str, name: str, options: RtOptions, hw: ProcessOutcome,
            ctrl: ProcessOutcome, sim_mte: dict[str, float], rec: Any, n_in: int, delay: int
            ) -> dict[str, Any]:
    c = ctrl.rows if ctrl.rows.size else np.zeros((0, CTRL_FIXED))
    return {
        "scenario": scenario, "controller": name, "lockstep": options.lockstep,
        "wait": options.wait, "ticks": int(hw.rows.shape[0]),
        "controller_steps": int(c.shape[0]),
        # lockstep: no periodic wake-up, so no jitter to report
        "period_jitter_us": None if options.lockstep else percentiles_us(c[:, 1]),
        "hardware_jitter_us": None if options.lockstep else percentiles_us(hw.rows[:, 0]),
        "deadline_misses": int(ctrl.report.get("deadline_misses", np.sum(c[:, 4] > 0))),
        "late_samples": int(hw.report.get("late_samples", -1)),
        "exchange_latency_us": percentiles_us(c[:, 2]),
        "controller_step_us": percentiles_us(c[:, 3]),
        "miss_policy": MISS_POLICY,
        "watchdogs": {
            "hardware_lost_tick": ctrl.report.get("hardware_lost_tick"),
            # time from the last sample the hardware wrote to the controller's safe command
            "hardware_silent_us": ctrl.report.get("hardware_silent_us"),
            "controller_lost_tick": hw.report.get("controller_lost_tick"),
            "controller_timeout_ticks": options.timeout_ticks,
            "hardware_timeout_ticks": options.hardware_timeout_ticks},
        "hardware": {"returncode": hw.returncode, **hw.report,
                     **({"stderr": hw.stderr.strip()} if hw.stderr.strip() else {})},
        "controller_process": {"returncode": ctrl.returncode, **ctrl.report,
                               **({"stderr": ctrl.stderr.strip()} if ctrl.stderr.strip()
                                  else {})},
        "sim_mte_deg": dict(sim_mte),
        "equal_to_simulation": _equality(c, hw.rows, rec.inputs, rec.outputs, n_in, delay)
        if c.size and hw.rows.size else {"ticks_compared": 0, "equal": False},
    }


def _replay(path: Path, setup: Any, hw: ProcessOutcome, ref: NDArray[np.float64],
            base: NDArray[np.float64], noise: NDArray[np.float64], x0: NDArray[np.float64],
            report: dict[str, Any]) -> dict[str, float]:
    """Signals of the ticks the hardware ran into ``path``; the run's MTE [deg]."""
    rows = hw.rows
    m = rows.shape[0]
    if m == 0:
        return {}
    config = setup.loop_config
    loop_inputs = (ref[:m + 1], base[:m + 1], noise[:m])
    acc = MetricsAccumulator(config.dt)
    writer = None
    collected: dict[str, list[NDArray[np.float64]]] = {}

    def keep(start: int, signals: dict[str, NDArray[np.float64]]) -> None:
        nonlocal writer
        if writer is None:
            writer = SignalWriter(path, tuple(signals), config.dt,
                                  {"scenario": setup.scenario.name, "mode": "rt"},
                                  compression="none")
        writer(start, signals)
        collected.setdefault("y", []).append(signals["y"])

    plant = setup.plant
    done = run_sil(_AppliedTorques(rows[:, 4:6], config.delay_steps),  # type: ignore[arg-type]
                   plant, config, *loop_inputs, plant.p(),
                   setup.nominal.to_vector(), plant.k_dist(), x0[:2], fan_out(keep, acc))
    y = np.vstack(collected["y"]) if collected else np.zeros((0, 2))
    report["replay"] = {"ticks": done, "encoder_max_abs_diff_rad": float(
        np.abs(y - rows[:done, 2:4]).max(initial=0.0))}
    if writer is not None:
        writer.close("ok" if done == m else "diverged", "", [], acc.result() if acc.n else {})
    return dict(acc.result()["mte_deg"]) if acc.n else {}


def rt_command(args: Any, out: Path) -> int:
    """``gimbal rt`` (:mod:`scenarios.cli`): run, print a summary; exit code 1 when a process
    failed or a watchdog fired."""
    from .scenario import load_scenario

    options = RtOptions(
        lockstep=args.lockstep, wait=args.wait, keep_awake=args.keep_awake,
        priority=check.integer(args.priority, "--priority", 0, 99),
        timeout_ticks=check.integer(args.timeout_ticks, "--timeout-ticks", 1, 10_000),
        hardware_timeout_ticks=check.integer(args.hardware_timeout_ticks,
                                             "--hardware-timeout-ticks", 1, 10_000))
    scenario = load_scenario(args.scenario)
    if args.duration is not None:
        scenario = scenario.with_duration(args.duration, "--duration")
    if args.mavlink is not None and not args.mavlink.startswith(("udpin:", "udpout:")):
        raise ParameterError(f"--mavlink {args.mavlink!r}: give udpin:HOST:PORT or "
                             "udpout:HOST:PORT")
    status_hz = check.number(args.status_hz, "--status-hz", 0.1, 1000.0)
    try:
        r = run_rt(scenario, args.controller, out, args.weights, options,
                   mavlink=args.mavlink, status_hz=status_hz)
    except RuntimeError as exc:            # a build failure
        print(f"gimbal rt: {exc}", file=sys.stderr)
        return 1
    jitter = r["period_jitter_us"]
    timing = ("lockstep" if jitter is None else
              f"jitter p99 {jitter['p99']:.1f} us, {r['deadline_misses']} deadline misses, "
              f"{r['late_samples']} late samples")
    mte = ", ".join(f"{a} {r['mte_deg'].get(a, float('nan')):.6g} / {v:.6g}"
                    for a, v in (r["sim_mte_deg"] or {}).items())
    eq = r["equal_to_simulation"]
    if eq is None:
        mte = ", ".join(f"{a} {v:.6g}" for a, v in r["mte_deg"].items())
        print(f"{out}: {args.controller}, {r['ticks']} ticks, {timing}; reference from "
              f"MAVLink; MTE [deg]: {mte}")
    else:
        print(f"{out}: {args.controller}, {r['ticks']} ticks, {timing}; equal to the "
              f"simulation over {eq['ticks_compared']} ticks: {eq['equal']}; MTE rt / "
              f"simulation [deg]: {mte}")
    for side in ("hardware", "controller_process"):
        info = r[side]
        if info.get("sched_fifo") not in (None, "not asked") and not isinstance(
                info.get("sched_fifo"), int):
            print(f"note: {side}: no SCHED_FIFO ({info['sched_fifo']}); ran on the normal "
                  "scheduler", file=sys.stderr)
    failed = (r["hardware"]["returncode"] != 0 or r["controller_process"]["returncode"] != 0
              or r["watchdogs"]["hardware_lost_tick"] not in (None, -1)
              or r["watchdogs"]["controller_lost_tick"] not in (None, -1))
    return 1 if failed else 0
