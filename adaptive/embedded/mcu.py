"""Does an exported controller fit the microcontroller? Measured on an emulated Cortex-M4F.

:func:`measure_mcu` cross-compiles a single-precision controller export (the ``gimbal_ctrl.h``
contract) for the STM32F405's Cortex-M4F (:mod:`adaptive.embedded.mcu_build`), runs one
``gimbal_ctrl_step`` per sample of the export's recording in unicorn
(:mod:`adaptive.embedded.mcu_emulator`), and compares every output with a host build (gcc) of
the same sources and driver. It reports the instructions of each step, two cycle estimates
(:mod:`adaptive.embedded.mcu_cycles`: zero wait states, and flash without ART cache hits, the
one to hold against the period), flash and RAM from the ELF's sections and the stack a run
used.
"""

from __future__ import annotations

import json
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .mcu_build import build_host, build_mcu, toolchain_missing
from .mcu_emulator import FLASH_BASE, FLASH_SIZE, RAM_BASE, RAM_SIZE, CallCost, Cortexm4Emulator

__all__ = ["CPU_HZ", "McuProfile", "measure_mcu", "memory_footprint", "profile_mcu",
           "toolchain_available"]

#: STM32F405 core clock [Hz].
CPU_HZ = 168e6

_METHOD = (
    "Cross-compiled with zig cc (clang) for thumb-freestanding-eabihf, cortex_m4+vfp4d16sp, "
    "hard float, -O2 -ffp-contract=off -fno-math-errno, --gc-sections (sqrtf/fabsf as "
    "vsqrt/vabs.f32; fminf/fmaxf/memcpy and soft-float helpers from zig's compiler_rt); run in "
    "unicorn's Cortex-M4 model on the recording's inputs (float32), one gimbal_ctrl_step per "
    "sample after gimbal_ctrl_init on its init_inputs. Instructions counted per basic block "
    "(Capstone). Cycles: Cortex-M4 TRM counts per instruction class (ALU/MUL 1, LDR/STR 2, "
    "LDM/STM/PUSH/POP 1+N, taken branch 1+2, VADD/VMUL.F32 1, VMLA/VFMA 3, VDIV/VSQRT 14, "
    "VLDR/VSTR 2, SDIV 12); cycles_per_step_estimate: flash at 168 MHz with 5 wait states and "
    "no ART cache hits (a block takes max(its cycles, 6 cycles per 16 code bytes), +5 per taken "
    "transfer and per data read from flash); cycles_zero_wait: all fetches hit the ART "
    "accelerator. Flash: .text+.rodata+.ARM.exidx+.data; RAM: .data+.bss+the stack a run used "
    "(painted stack). Host twin: gcc with the same driver and language flags.")


@dataclass(frozen=True)
class McuProfile:
    """Everything one MCU measurement found."""

    outputs: NDArray[np.float32]
    """Outputs of each emulated step [n_steps, GIMBAL_N_OUT]."""
    instructions: NDArray[np.int64]
    """Instructions of each step."""
    cycles_flash: NDArray[np.float64]
    """Cycles of each step, flash without ART cache hits (the estimate to hold)."""
    cycles_zero_wait: NDArray[np.int64]
    """Cycles of each step at zero wait states."""
    dt: float
    """Control period of the recording [s]."""
    flash_bytes: int
    """Flash image: .text + .rodata + .ARM.exidx + the .data load image."""
    ram_bytes: int
    """Static RAM (.data + .bss) plus the deepest stack use."""
    stack_bytes: int
    """Deepest stack use of the run (init and steps)."""
    sections: dict[str, int]
    """Size of each allocated section [bytes]."""
    outputs_equal_host: bool
    """Whether every output of every step equals the host build's (NaN equal to NaN)."""
    max_abs_diff_host: float
    """Largest output difference from the host build."""
    worst_step_classes: dict[str, int]
    """Instructions of each class in the step with the most cycles."""
    worst_step_functions: dict[str, int]
    """Instructions of each function in that step."""
    unclassified: tuple[str, ...]
    """Executed instructions of no class of the cycle table (charged 1 cycle)."""

    def report(self) -> dict[str, Any]:
        """The measurement as the export's ``report.json`` takes it (``mcu``).

        Returns
        -------
        dict
            ``instructions_per_step`` and ``cycles_per_step_estimate`` (flash, no ART hits)
            and ``cycles_zero_wait`` as ``{median, max}``, ``period_fraction_max`` (worst
            step's cycles over one period at 168 MHz), ``flash_bytes``, ``ram_bytes``,
            ``stack_bytes``, ``outputs_equal_host``, ``max_abs_diff_host``,
            ``unclassified_instructions`` (charged 1 cycle each) and ``method``.
        """
        return {
            "instructions_per_step": _median_max(self.instructions),
            "cycles_per_step_estimate": _median_max(self.cycles_flash),
            "cycles_zero_wait": _median_max(self.cycles_zero_wait),
            "period_fraction_max": float(self.cycles_flash.max() / (CPU_HZ * self.dt)),
            "flash_bytes": self.flash_bytes,
            "ram_bytes": self.ram_bytes,
            "stack_bytes": self.stack_bytes,
            "outputs_equal_host": self.outputs_equal_host,
            "max_abs_diff_host": self.max_abs_diff_host,
            "unclassified_instructions": list(self.unclassified),
            "method": _METHOD,
        }


def toolchain_available() -> bool:
    """Whether the cross-compiler, emulator and host compiler are installed (see
    :func:`adaptive.embedded.mcu_build.toolchain_missing` for what is missing)."""
    return toolchain_missing() is None


def measure_mcu(export_dir: Path, n_steps: int | None = None,
                build_dir: Path | None = None) -> dict[str, Any]:
    """Measure a single-precision controller export on an emulated STM32F405 (Cortex-M4F).

    Parameters
    ----------
    export_dir : Path
        A folder that follows the export contract: ``gimbal_ctrl.h`` with
        ``typedef float gimbal_real``, the library's ``*.c``, ``recording.bin`` and
        ``recording.json`` (``n_samples``, ``dt_s``; ``init_inputs``, the inputs of
        ``gimbal_ctrl_init``, default the first sample's).
    n_steps : int, optional
        Steps to run, from the recording's start (default: all of its samples).
    build_dir : Path, optional
        Where to build (kept); default a temporary folder, removed afterwards.

    Returns
    -------
    dict
        :meth:`McuProfile.report`.

    Raises
    ------
    RuntimeError
        If the toolchain is missing (the reason names the packages and the install command),
        a build fails, or a step faults in the emulator.
    ValueError
        If the export is not single precision, the recording does not match the header, or
        ``n_steps`` is out of range.
    """
    return profile_mcu(export_dir, n_steps, build_dir).report()


def profile_mcu(export_dir: Path, n_steps: int | None = None,
                build_dir: Path | None = None) -> McuProfile:
    """The measurement of :func:`measure_mcu` with its per-step arrays and breakdowns.

    Parameters
    ----------
    export_dir, n_steps, build_dir
        As :func:`measure_mcu`.

    Returns
    -------
    McuProfile
    """
    reason = toolchain_missing()
    if reason is not None:
        raise RuntimeError(reason)
    export_dir = Path(export_dir)
    if build_dir is None:
        with tempfile.TemporaryDirectory(prefix="gimbal-mcu-") as tmp:
            return _profile(export_dir, n_steps, Path(tmp))
    return _profile(export_dir, n_steps, Path(build_dir))


def memory_footprint(elf: Path) -> tuple[int, int, dict[str, int]]:
    """Flash and static RAM of a linked ELF from its section headers.

    Parameters
    ----------
    elf : Path
        An ELF linked for the map of :mod:`adaptive.embedded.mcu_emulator`.

    Returns
    -------
    flash : int
        Allocated sections in flash plus the load image of initialised RAM sections [bytes].
    static_ram : int
        Allocated sections in RAM except the reserved ``.stack`` [bytes].
    sections : dict of str to int
        Size of each allocated section.
    """
    from elftools.elf.elffile import ELFFile

    flash = ram = 0
    sections = {}
    with open(elf, "rb") as stream:
        for s in ELFFile(stream).iter_sections():
            if not s["sh_flags"] & 0x2 or not s["sh_size"]:  # SHF_ALLOC
                continue
            address, size = s["sh_addr"], s["sh_size"]
            sections[s.name] = size
            if FLASH_BASE <= address < FLASH_BASE + FLASH_SIZE:
                flash += size
            elif RAM_BASE <= address < RAM_BASE + RAM_SIZE and s.name != ".stack":
                ram += size
                if s["sh_type"] == "SHT_PROGBITS":  # initialised: its image lies in flash
                    flash += size
    return flash, ram, sections


def _profile(export_dir: Path, n_steps: int | None, build: Path) -> McuProfile:
    rows, init, dt = _recording_inputs(export_dir, n_steps)
    elf = build_mcu(export_dir, build)
    emulator = Cortexm4Emulator(elf)
    n_in, n_out, real_size = (int(v) for v in np.frombuffer(emulator.read("mcu_sizes", 12),
                                                             dtype="<i4"))
    if real_size != 4:
        raise ValueError(f"{export_dir / 'gimbal_ctrl.h'}: gimbal_real is {real_size} bytes; "
                         "the MCU measurement takes a --precision single export (float)")
    if rows.shape[1] != n_in + n_out:
        raise ValueError(f"{export_dir / 'recording.bin'}: {rows.shape[1]} columns, not "
                         f"GIMBAL_N_IN + GIMBAL_N_OUT = {n_in + n_out} (gimbal_ctrl.h)")
    if init is not None and init.shape != (n_in,):
        raise ValueError(f"{export_dir / 'recording.json'}: init_inputs has {init.size} "
                         f"values, not GIMBAL_N_IN = {n_in}")
    inputs = np.ascontiguousarray(rows[:, :n_in], dtype="<f4")
    first = inputs[0] if init is None else init.astype("<f4")

    outputs = np.empty((len(inputs), n_out), dtype="<f4")
    instructions = np.empty(len(inputs), dtype=np.int64)
    zero_wait = np.empty(len(inputs), dtype=np.int64)
    flash_cycles = np.empty(len(inputs))
    worst, unclassified = CallCost(), set()
    emulator.write("mcu_in", first.tobytes())
    emulator.call("mcu_init")
    for k, row in enumerate(inputs):
        emulator.write("mcu_in", row.tobytes())
        _, cost = emulator.call("mcu_step")
        outputs[k] = np.frombuffer(emulator.read("mcu_out", 4 * n_out), dtype="<f4")
        instructions[k], zero_wait[k], flash_cycles[k] = (cost.instructions, cost.core_cycles,
                                                          cost.flash_cycles)
        worst = cost if cost.flash_cycles > worst.flash_cycles else worst
        unclassified |= cost.unclassified

    host = _host_outputs(export_dir, build, np.vstack([first, inputs]), n_out)
    equal = bool(np.array_equal(outputs, host, equal_nan=True))
    both = np.isfinite(outputs) & np.isfinite(host)
    diff = float(np.max(np.abs(outputs[both].astype(np.float64) - host[both]), initial=0.0))
    if not equal and diff == 0.0:
        diff = float("inf")  # the two differ in where their outputs are NaN or infinite
    flash, static_ram, sections = memory_footprint(elf)
    stack = emulator.stack_peak()
    return McuProfile(
        outputs=outputs, instructions=instructions, cycles_flash=flash_cycles,
        cycles_zero_wait=zero_wait, dt=dt, flash_bytes=flash,
        ram_bytes=static_ram + 8 * -(-stack // 8),  # the stack in AAPCS's 8-byte alignment
        stack_bytes=stack, sections=sections,
        outputs_equal_host=equal, max_abs_diff_host=diff,
        worst_step_classes=dict(worst.classes), worst_step_functions=dict(worst.functions),
        unclassified=tuple(sorted(unclassified)))


def _recording_inputs(export_dir: Path, n_steps: int | None
                      ) -> tuple[NDArray[Any], NDArray[Any] | None, float]:
    """The recording's rows [n_steps, columns] (float64), its ``init_inputs`` (None: start
    from the first row) and its period [s]."""
    meta_path, data_path = export_dir / "recording.json", export_dir / "recording.bin"
    meta = json.loads(meta_path.read_text())
    dt_key = next((key for key in ("dt_s", "dt") if key in meta), None)
    if "n_samples" not in meta or dt_key is None:
        raise ValueError(f"{meta_path}: needs the fields 'n_samples' and 'dt_s' (or 'dt')")
    n_samples, dt = int(meta["n_samples"]), float(meta[dt_key])
    if n_samples < 1 or not dt > 0:
        raise ValueError(f"{meta_path}: n_samples = {n_samples} and {dt_key} = {dt}; "
                         "need >= 1 and > 0")
    data = np.fromfile(data_path, dtype="<f8")
    if data.size % n_samples:
        raise ValueError(f"{data_path}: {data.size} float64 values are not n_samples = "
                         f"{n_samples} rows ({meta_path})")
    rows = data.reshape(n_samples, -1)
    init = np.asarray(meta["init_inputs"], dtype=np.float64) if "init_inputs" in meta else None
    if n_steps is None:
        return rows, init, dt
    if not 1 <= n_steps <= n_samples:
        raise ValueError(f"n_steps = {n_steps}: need 1 <= n_steps <= {n_samples} "
                         f"(the samples of {data_path})")
    return rows[:n_steps], init, dt


def _host_outputs(export_dir: Path, build: Path, inputs: NDArray[Any],
                  n_out: int) -> NDArray[np.float32]:
    """Outputs of the host twin: ``inputs`` holds the init inputs, then one row per step."""
    executable = build_host(export_dir, build)
    inputs.tofile(build / "inputs.f32")
    proc = subprocess.run([str(executable), "inputs.f32", "outputs.f32"], cwd=build,
                          capture_output=True, text=True, check=False)
    if proc.returncode:
        raise RuntimeError(f"{executable} failed (exit {proc.returncode}): {proc.stderr}")
    return np.fromfile(build / "outputs.f32", dtype="<f4").reshape(len(inputs) - 1, n_out)


def _median_max(values: NDArray[Any]) -> dict[str, float]:
    return {"median": float(np.median(values)), "max": float(values.max())}
