"""Builds of an exported controller for the MCU measurement: Cortex-M4F ELF and host twin.

Both builds compile the export's library (every ``*.c`` of its folder except ``main.c`` and
``check.c``) with the same driver (``DRIVER_C`` of :mod:`adaptive.embedded.mcu_sources`):
``mcu_init`` sets the default parameters and initialises the state from the inputs in
``mcu_in`` (the recording's ``init_inputs``); each ``mcu_step`` runs one ``gimbal_ctrl_step``
from ``mcu_in`` to ``mcu_out``.

- Cortex-M4F: ``python -m ziglang cc`` (clang) for ``thumb-freestanding-eabihf``, CPU
  ``cortex_m4+vfp4d16sp`` (the FPv4-SP-D16 FPU, hard-float ABI), ``-O2``, sections collected
  by ``--gc-sections`` and the linker script ``LINKER_SCRIPT`` (STM32F405 map). A bare-metal
  target has no C library: ``LIBC_HEADERS`` declare the functions a controller may use; their
  ``math.h`` maps ``sqrtf`` and ``fabsf`` to clang's builtins (zig compiles freestanding code,
  which would call them), which ``-fno-math-errno`` makes the FPU's ``vsqrt.f32`` and
  ``vabs.f32`` (as arm-none-eabi-gcc emits them). zig's compiler_rt (linked by default)
  supplies the rest of libm (``fminf``/``fmaxf``, ...), ``memcpy``/``memset`` and the
  soft-float helpers of any double-precision arithmetic. ``MCU_LIBM_C`` supplies ``sinf``,
  ``cosf`` and ``powf`` in single precision: compiler_rt has no ``powf``, and its (musl)
  ``sinf``/``cosf`` evaluate in double, soft-float on the M4F, where a firmware would link
  newlib's float versions.
- Host: gcc with the same language flags, the same driver and ``MCU_LIBM_C`` (both builds
  evaluate the same functions; glibc's for the rest); a small ``main`` (``HOST_MAIN_C``)
  streams float32 inputs through the driver and writes the outputs.

Both builds use ``-ffp-contract=off``: without it clang fuses ``a * b + c`` into ``vfma.f32``
(one rounding) where gcc on x86-64 rounds twice, and the outputs would differ by rounding.
"""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

from .mcu_sources import (
    DRIVER_C,
    HOST_MAIN_C,
    LIBC_HEADERS,
    LINKER_SCRIPT,
    MCU_LIBM_C,
    STACK_RESERVE,
)

__all__ = ["COMMON_FLAGS", "HOST_FLAGS", "MCU_FLAGS", "build_host", "build_mcu", "cross_compile",
           "library_sources", "toolchain_missing"]

#: Python packages of the measurement (import name -> distribution name).
_PACKAGES = {"ziglang": "ziglang", "unicorn": "unicorn", "capstone": "capstone",
             "elftools": "pyelftools"}
#: Language and floating-point flags of both builds.
COMMON_FLAGS = ["-std=c99", "-O2", "-ffp-contract=off", "-fno-math-errno"]
#: Host-only: gcc would fuse sinf and cosf of one angle into glibc's sincosf, bypassing the
#: shared single-precision libm (MCU_LIBM_C).
HOST_FLAGS = ["-fno-builtin-sinf", "-fno-builtin-cosf", "-fno-builtin-powf"]
#: Target flags of the Cortex-M4F build.
MCU_FLAGS = ["-target", "thumb-freestanding-eabihf", "-mcpu=cortex_m4+vfp4d16sp",
             "-mfloat-abi=hard", "-fomit-frame-pointer", "-ffunction-sections",
             "-fdata-sections", "-fno-unwind-tables", "-fno-asynchronous-unwind-tables"]

#: Symbols the linker keeps (``--gc-sections`` drops what they do not reach).
_DRIVER_ROOTS = ("mcu_init mcu_step mcu_set_params mcu_install_weights "
                 "mcu_restore_weights mcu_sizes")


def toolchain_missing() -> str | None:
    """Why the MCU measurement cannot run here, or ``None`` if it can.

    Returns
    -------
    str or None
        The missing Python packages (and the host C compiler) with the command that installs
        them.
    """
    missing = [dist for module, dist in _PACKAGES.items()
               if importlib.util.find_spec(module) is None]
    reasons = []
    if missing:
        reasons.append(f"missing Python packages {', '.join(missing)} "
                       "(pip install -c constraints.txt -e \".[test]\" installs them)")
    if shutil.which("gcc") is None:
        reasons.append("no gcc on the PATH for the host build")
    return "MCU measurement: " + "; ".join(reasons) if reasons else None


def library_sources(export_dir: Path) -> list[Path]:
    """The controller library's sources: every ``*.c`` of the folder but ``main.c``/``check.c``.

    Raises
    ------
    FileNotFoundError
        If the folder has no ``gimbal_ctrl.h`` or no library source.
    """
    export_dir = Path(export_dir)
    if not (export_dir / "gimbal_ctrl.h").is_file():
        raise FileNotFoundError(f"{export_dir}: no gimbal_ctrl.h (not a controller export)")
    sources = sorted(p for p in export_dir.glob("*.c") if p.name not in ("main.c", "check.c"))
    if not sources:
        raise FileNotFoundError(f"{export_dir}: no library source (*.c but main.c, check.c)")
    return sources


def cross_compile(sources: list[Path], elf: Path, include_dirs: tuple[Path, ...] = (),
                  entry: str | None = None) -> Path:
    """Compile and link C or assembly sources into a Cortex-M4F ELF (``LINKER_SCRIPT``).

    Parameters
    ----------
    sources : list of Path
        ``.c`` and ``.s`` files.
    elf : Path
        The ELF to write; the linker script and the C library headers go beside it.
    include_dirs : tuple of Path
        Further ``-I`` folders.
    entry : str, optional
        The one function to keep instead of the driver's (for sources without the driver).

    Returns
    -------
    Path
        ``elf``.

    Raises
    ------
    RuntimeError
        If compiling or linking fails: the compiler's messages, and the undefined symbols
        named (a function the bare-metal build does not provide).
    """
    build = Path(elf).parent
    headers = build / "mcu_include"
    headers.mkdir(parents=True, exist_ok=True)
    for name, text in LIBC_HEADERS.items():
        (headers / name).write_text(text)
    (build / "mcu.ld").write_text(LINKER_SCRIPT.format(roots=entry or _DRIVER_ROOTS,
                                                           stack=STACK_RESERVE))
    includes = [f"-I{d}" for d in (*include_dirs, headers)]
    command = [sys.executable, "-m", "ziglang", "cc", *MCU_FLAGS, *COMMON_FLAGS, *includes,
               "-T", str(build / "mcu.ld"), "-Wl,--gc-sections", *map(str, sources),
               "-o", str(elf)]
    _run(command, build, "cross-compiling for the Cortex-M4F")
    return Path(elf)


def build_mcu(export_dir: Path, build: Path) -> Path:
    """Cross-compile the export's library with the driver into ``build/mcu.elf``.

    Parameters
    ----------
    export_dir : Path
        A controller export (``gimbal_ctrl.h`` and the library's ``*.c``).
    build : Path
        Build folder (created).

    Returns
    -------
    Path
        The ELF.
    """
    build.mkdir(parents=True, exist_ok=True)
    (build / "mcu_driver.c").write_text(DRIVER_C)
    (build / "mcu_libm.c").write_text(MCU_LIBM_C)
    return cross_compile([build / "mcu_driver.c", build / "mcu_libm.c",
                          *library_sources(export_dir)],
                         build / "mcu.elf", include_dirs=(Path(export_dir),))


def build_host(export_dir: Path, build: Path) -> Path:
    """Build the host twin ``build/mcu_host`` with gcc (same driver, same language flags).

    Parameters
    ----------
    export_dir : Path
        A controller export.
    build : Path
        Build folder (created).

    Returns
    -------
    Path
        The executable: ``mcu_host INPUTS OUTPUTS``.
    """
    build.mkdir(parents=True, exist_ok=True)
    (build / "mcu_driver.c").write_text(DRIVER_C)
    (build / "mcu_libm.c").write_text(MCU_LIBM_C)
    (build / "host_main.c").write_text(HOST_MAIN_C)
    gcc = shutil.which("gcc")
    if gcc is None:
        raise RuntimeError("MCU measurement: no gcc on the PATH for the host build")
    executable = build / "mcu_host"
    _run([gcc, *COMMON_FLAGS, *HOST_FLAGS, f"-I{export_dir}", str(build / "host_main.c"),
          str(build / "mcu_driver.c"), str(build / "mcu_libm.c"),
          *map(str, library_sources(export_dir)),
          "-o", str(executable), "-lm"], build, "building the host twin")
    return executable


def _run(command: list[str], cwd: Path, what: str) -> None:
    proc = subprocess.run(command, cwd=cwd, capture_output=True, text=True, check=False,
                          env={**os.environ, "LC_ALL": "C"})
    if proc.returncode == 0:
        return
    undefined = sorted(set(re.findall(r"undefined symbol: (\S+)", proc.stderr)))
    hint = (f"\nundefined symbols: {', '.join(undefined)} (a bare-metal build provides only "
            "the functions of its math.h/string.h and zig's compiler_rt)" if undefined else "")
    raise RuntimeError(f"{what} failed (exit {proc.returncode}): {' '.join(command)}\n"
                       f"{proc.stderr.strip()}{hint}")
