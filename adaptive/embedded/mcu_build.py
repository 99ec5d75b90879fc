"""Builds of an exported controller for the MCU measurement: Cortex-M4F ELF and host twin.

Both builds compile the export's library (every ``*.c`` of its folder except ``main.c`` and
``check.c``) with the same driver (:data:`DRIVER_C`): ``mcu_init`` sets the default parameters
and initialises the state from the inputs in ``mcu_in``; each ``mcu_step`` runs one
``gimbal_ctrl_step`` from ``mcu_in`` to ``mcu_out``.

- Cortex-M4F: ``python -m ziglang cc`` (clang) for ``thumb-freestanding-eabihf``, CPU
  ``cortex_m4+vfp4d16sp`` (the FPv4-SP-D16 FPU, hard-float ABI), ``-O2``, sections collected
  by ``--gc-sections`` and the linker script :data:`LINKER_SCRIPT` (STM32F405 map). A bare-metal
  target has no C library: :data:`LIBC_HEADERS` declare the few functions a controller may use,
  ``-fno-math-errno`` lets clang emit ``sqrtf`` and ``fabsf`` as the FPU's ``vsqrt.f32`` and
  ``vabs.f32``, and zig's compiler_rt (linked by default) supplies ``fminf``/``fmaxf``,
  ``memcpy``/``memset`` and the soft-float helpers of any double-precision arithmetic.
- Host: gcc with the same language flags; a small ``main`` streams float32 inputs through the
  driver and writes the outputs.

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

__all__ = ["COMMON_FLAGS", "DRIVER_C", "HOST_MAIN_C", "LIBC_HEADERS", "LINKER_SCRIPT",
           "MCU_FLAGS", "STACK_RESERVE", "build_host", "build_mcu", "cross_compile",
           "library_sources", "toolchain_missing"]

#: Python packages of the measurement (import name -> distribution name).
_PACKAGES = {"ziglang": "ziglang", "unicorn": "unicorn", "capstone": "capstone",
             "elftools": "pyelftools"}
#: Stack reserved by the linker script [bytes]; the measurement reports the part a run uses.
STACK_RESERVE = 16 * 1024

#: Language and floating-point flags of both builds.
COMMON_FLAGS = ["-std=c99", "-O2", "-ffp-contract=off", "-fno-math-errno"]
#: Target flags of the Cortex-M4F build.
MCU_FLAGS = ["-target", "thumb-freestanding-eabihf", "-mcpu=cortex_m4+vfp4d16sp",
             "-mfloat-abi=hard", "-fomit-frame-pointer", "-ffunction-sections",
             "-fdata-sections", "-fno-unwind-tables", "-fno-asynchronous-unwind-tables"]

#: Symbols the linker keeps (``--gc-sections`` drops what they do not reach).
_DRIVER_ROOTS = "mcu_init mcu_step mcu_set_params mcu_sizes"

#: Linker script; ``{roots}`` are the symbols kept, ``{stack}`` the stack reserved [bytes].
LINKER_SCRIPT = """\
/* STM32F405: 1 MB flash, 128 KB SRAM1+2. No vector table or startup code: the emulator loads
   each section at its run address and calls the driver's functions itself. */
EXTERN({roots})
MEMORY {{
  FLASH (rx) : ORIGIN = 0x08000000, LENGTH = 1024K
  RAM (rwx)  : ORIGIN = 0x20000000, LENGTH = 128K
}}
SECTIONS {{
  .text : {{ *(.text*) }} > FLASH
  .rodata : ALIGN(4) {{ *(.rodata*) }} > FLASH
  .ARM.exidx : {{ *(.ARM.exidx*) }} > FLASH
  .data : ALIGN(4) {{ *(.data*) }} > RAM AT > FLASH
  .bss (NOLOAD) : ALIGN(4) {{ *(.bss*) *(COMMON) }} > RAM
  .stack (NOLOAD) : ALIGN(8) {{
    _stack_bottom = .;
    . = . + {stack};
    _stack_top = .;
  }} > RAM
}}
"""

#: The C library headers a bare-metal controller may include (a controller needs no more).
LIBC_HEADERS = {
    "math.h": """\
#ifndef MCU_MATH_H
#define MCU_MATH_H
float sqrtf(float); float fabsf(float); float fminf(float, float); float fmaxf(float, float);
float copysignf(float, float); float floorf(float); float ceilf(float); float roundf(float);
double sqrt(double); double fabs(double); double fmin(double, double);
double fmax(double, double); double copysign(double, double); double floor(double);
double ceil(double); double round(double);
#define INFINITY (__builtin_inff())
#define NAN (__builtin_nanf(""))
#define HUGE_VAL (__builtin_huge_val())
#define HUGE_VALF (__builtin_huge_valf())
#define isnan(x) __builtin_isnan(x)
#define isinf(x) __builtin_isinf(x)
#define isfinite(x) __builtin_isfinite(x)
#define signbit(x) __builtin_signbit(x)
#endif
""",
    "string.h": """\
#ifndef MCU_STRING_H
#define MCU_STRING_H
#include <stddef.h>
void *memcpy(void *, const void *, size_t); void *memmove(void *, const void *, size_t);
void *memset(void *, int, size_t); int memcmp(const void *, const void *, size_t);
#endif
""",
    "assert.h": """\
#ifndef MCU_ASSERT_H
#define MCU_ASSERT_H
#define assert(e) ((void)0)
#define static_assert _Static_assert
#endif
""",
    "stdlib.h": """\
#ifndef MCU_STDLIB_H
#define MCU_STDLIB_H
#include <stddef.h>
int abs(int);
#endif
""",
}

DRIVER_C = """\
/* MCU measurement driver: the emulator (or host_main.c) writes mcu_in, calls mcu_init once,
   then mcu_step once per sample and reads mcu_out. */
#include "gimbal_ctrl.h"

const int mcu_sizes[3] = {GIMBAL_N_IN, GIMBAL_N_OUT, (int)sizeof(gimbal_real)};
gimbal_ctrl_inputs mcu_in;
gimbal_ctrl_outputs mcu_out;
static gimbal_ctrl_state mcu_state;
static gimbal_ctrl_params mcu_params;

void mcu_init(void) {
  gimbal_ctrl_params_default(&mcu_params);
  gimbal_ctrl_init(&mcu_state, &mcu_params, &mcu_in);
}

void mcu_step(void) { gimbal_ctrl_step(&mcu_state, &mcu_params, &mcu_in, &mcu_out); }

/* Linked so that flash counts the parameter update a trainer would call. */
int mcu_set_params(const gimbal_real *p) {
  return gimbal_ctrl_set_params(&mcu_params, p, GIMBAL_N_PARAMS);
}
"""

HOST_MAIN_C = """\
/* Host twin of the emulator: streams argv[1] (inputs, [n, GIMBAL_N_IN] of gimbal_real)
   through the driver into argv[2] (outputs, [n, GIMBAL_N_OUT]). */
#include <stdio.h>
#include "gimbal_ctrl.h"

extern gimbal_ctrl_inputs mcu_in;
extern gimbal_ctrl_outputs mcu_out;
void mcu_init(void);
void mcu_step(void);

int main(int argc, char **argv) {
  if (argc != 3) return 2;
  FILE *in = fopen(argv[1], "rb"), *out = fopen(argv[2], "wb");
  if (!in || !out) return 2;
  long k = 0;
  while (fread(&mcu_in, sizeof mcu_in, 1, in) == 1) {
    if (k++ == 0) mcu_init();
    mcu_step();
    if (fwrite(&mcu_out, sizeof mcu_out, 1, out) != 1) return 3;
  }
  fclose(in);
  return fclose(out) != 0;
}
"""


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
        reasons.append(f"the Python packages {', '.join(missing)} are not installed "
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
    """Compile and link C or assembly sources into a Cortex-M4F ELF with :data:`LINKER_SCRIPT`.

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
    return cross_compile([build / "mcu_driver.c", *library_sources(export_dir)],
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
    (build / "host_main.c").write_text(HOST_MAIN_C)
    gcc = shutil.which("gcc")
    if gcc is None:
        raise RuntimeError("MCU measurement: no gcc on the PATH for the host build")
    executable = build / "mcu_host"
    _run([gcc, *COMMON_FLAGS, f"-I{export_dir}", str(build / "host_main.c"),
          str(build / "mcu_driver.c"), *map(str, library_sources(export_dir)),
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
