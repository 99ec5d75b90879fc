"""Start the hardware and controller processes, wait for them, read what they logged.

Each process logs one row per tick into a memory-mapped file (``c/rt_log.h``), so a process
killed with SIGKILL leaves every row it finished; each prints one JSON line of its outcome
when it ends normally. The shared-memory object is named after this process and removed
when both have ended.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["WAIT_MODES", "RtOptions", "RtProcesses", "ProcessOutcome", "read_log",
           "HW_COLUMNS", "CTRL_FIXED"]

#: ``--wait`` -> gimbal_hw_wait (how a side waits for the other's write).
WAIT_MODES = {"futex": 0, "spin": 1}
#: Columns of the hardware log (hw_sim.c): wake lateness [ns], publish time [ns], encoders
#: (2), torque applied (2), fresh command (0/1), safe state (0/1), q (2), qd (2).
HW_COLUMNS = 12
#: Fixed columns of the controller log (rt_loop.c) before its inputs and outputs: tick of
#: the sample, wake lateness, exchange latency, step time, command time after the deadline
#: [ns], count of the parameter vector in effect (0: the export's).
CTRL_FIXED = 6


@dataclass(frozen=True)
class RtOptions:
    """How the two processes run."""

    lockstep: bool = False
    """No real time: each side waits for the other's write of every tick (replays, tests)."""
    wait: str = "spin"
    """How a side waits for the other's write (:data:`WAIT_MODES`)."""
    cpus: tuple[int, int] = (0, 1)
    """CPUs the hardware and the controller are pinned to (-1: not pinned)."""
    priority: int = 50
    """SCHED_FIFO priority of both processes (0: the normal scheduler)."""
    live_reference: bool = False
    """The controller tracks the newest reference in the shared slot (a bridge writes it)
    instead of the scenario's."""
    keep_awake: bool = False
    """A SCHED_IDLE busy loop on each pinned CPU during the run (no idle vCPU)."""
    timeout_ticks: int = 5
    """Ticks without a fresh command after which the hardware commands zero torque."""
    hardware_timeout_ticks: int = 2
    """Ticks the controller waits for a sample (from its wake-up) before it declares the
    hardware lost and commands zero torque."""

    def __post_init__(self) -> None:
        if self.wait not in WAIT_MODES:
            raise ValueError(f"wait = {self.wait!r}; allowed: {sorted(WAIT_MODES)}")
        if not 0 <= self.priority <= 99:
            raise ValueError(f"priority = {self.priority}; allowed: 0 .. 99")
        for name in ("timeout_ticks", "hardware_timeout_ticks"):
            if not 1 <= getattr(self, name) <= 10_000:
                raise ValueError(f"{name} = {getattr(self, name)}; allowed: 1 .. 10000")


def read_log(path: Path) -> NDArray[np.float64]:
    """The rows a process committed to its log (possibly fewer than it was sized for)."""
    raw = np.fromfile(path, dtype=np.float64)
    rows, cols = int(raw[0]), int(raw[1])
    return raw[2:2 + rows * cols].reshape(rows, cols)


@dataclass(frozen=True)
class ProcessOutcome:
    """One process's end: its exit code (negative: the signal that ended it), its JSON line
    (empty if it printed none), its standard error and its log rows."""

    returncode: int
    report: dict[str, Any]
    stderr: str
    rows: NDArray[np.float64]


class RtProcesses:
    """The hardware and controller processes of one run (started on construction).

    Parameters
    ----------
    hardware, controller : Path
        The programs (:mod:`~adaptive.realtime.build`).
    folder : Path
        Where their input and log files are.
    n : int
        Ticks to run.
    delay : int
        Computation delay [ticks].
    n_noise : int
        Noise columns of the hardware's inputs (2, or 14 with an IMU).
    options : RtOptions
    keep_awake : Path, optional
        The keep-awake program, started on each pinned CPU with ``options.keep_awake``.
    """

    def __init__(self, hardware: Path, controller: Path, folder: Path, n: int, delay: int,
                 n_noise: int, options: RtOptions, keep_awake: Path | None = None) -> None:
        self.shm = f"/gimbal_rt_{os.getpid()}_{time.monotonic_ns()}"
        self.folder = folder
        self.keepers = [subprocess.Popen([str(keep_awake), str(cpu)])
                        for cpu in options.cpus
                        if options.keep_awake and keep_awake is not None and cpu >= 0]
        wait = str(WAIT_MODES[options.wait])
        common = [str(int(options.lockstep)), wait]
        hw_cpu, ctrl_cpu = options.cpus
        self.hardware = subprocess.Popen(
            [str(hardware), self.shm, str(n), str(delay), str(options.timeout_ticks),
             *common, str(hw_cpu), str(options.priority), str(n_noise),
             str(folder / "hardware_inputs.bin"), str(folder / "hardware_log.bin")],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.controller = subprocess.Popen(
            [str(controller), self.shm, str(n), *common, str(ctrl_cpu),
             str(options.priority), str(options.hardware_timeout_ticks),
             str(int(options.live_reference)), str(folder / "controller_inputs.bin"),
             str(folder / "controller_log.bin")],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def ticks_done(self, side: str) -> int:
        """Rows the ``"hardware"`` or ``"controller"`` process has logged so far."""
        path = self.folder / f"{side}_log.bin"
        if not path.is_file() or path.stat().st_size < 16:
            return 0
        return int(np.fromfile(path, dtype=np.float64, count=1)[0])

    def wait(self, timeout: float) -> tuple[ProcessOutcome, ProcessOutcome]:
        """Wait for both processes (kill what is left after ``timeout`` s); their outcomes
        (hardware, controller)."""
        outcomes = []
        end = time.monotonic() + timeout
        try:
            for side, proc in (("hardware", self.hardware), ("controller", self.controller)):
                try:
                    out, err = proc.communicate(timeout=max(end - time.monotonic(), 0.1))
                except subprocess.TimeoutExpired:
                    proc.kill()
                    out, err = proc.communicate()
                    err += f"\n{side} process killed after the {timeout:.0f} s time limit"
                line = [ln for ln in out.splitlines() if ln.startswith("{")]
                path = self.folder / f"{side}_log.bin"
                rows = read_log(path) if path.is_file() else np.zeros((0, 0))
                outcomes.append(ProcessOutcome(proc.returncode,
                                               json.loads(line[-1]) if line else {}, err, rows))
        except BaseException:           # Ctrl-C or an error here: no process is left running
            self.stop()
            raise
        finally:
            self._end_keepers()
        return outcomes[0], outcomes[1]

    def _end_keepers(self) -> None:
        for keeper in self.keepers:
            keeper.kill()
            keeper.wait()
        for name in (self.shm, f"{self.shm}_params"):
            with contextlib.suppress(FileNotFoundError):
                os.unlink(f"/dev/shm{name}")

    def stop(self) -> None:
        """Kill every process of the run and remove the shared object (after an error)."""
        for proc in (self.hardware, self.controller):
            proc.kill()
            proc.wait()
        self._end_keepers()
