"""Compile the two processes of the real-time loop: the hardware simulator and the controller.

``hw_sim`` links the generated plant (:mod:`~adaptive.realtime.plant_c`) with the hardware
interface; ``rt_loop`` links the controller export's ``libgimbal_ctrl.a`` (its public API,
``gimbal_ctrl.h``) with it. Both are built with the export's floating-point flags (no fused
multiply-add: products and sums rounded as in the simulation). A program is cached under
the project's cache folder, keyed by the digest of everything it is built from.
"""

from __future__ import annotations

import hashlib
import shutil
import subprocess
from collections.abc import Sequence
from pathlib import Path

from codegen import cache_root

__all__ = ["C_SOURCES", "CFLAGS", "build_hardware", "build_controller", "build_keep_awake"]

#: The hardware interface's sources (``gimbal_hw.h``: README "Real time").
C_SOURCES = Path(__file__).resolve().parent / "c"
CFLAGS = ("-O2", "-std=c11", "-ffp-contract=off", "-Wall", "-Wextra",
          "-Wno-unused-parameter")
_COMMON = ("gimbal_hw.c", "rt_log.c")


def _compile(name: str, sources: Sequence[Path], includes: Sequence[Path],
             libraries: Sequence[Path] = ()) -> Path:
    """``cc`` of ``sources`` into the cache (reused when the inputs are unchanged)."""
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        raise RuntimeError("gimbal rt needs a C compiler (gcc or cc) on the PATH")
    digest = hashlib.sha256(" ".join(CFLAGS).encode())
    headers = [h for folder in includes for h in sorted(folder.glob("*.h"))]
    for path in (*sources, *headers, *libraries):
        digest.update(path.name.encode() + path.read_bytes())
    exe = cache_root() / "rt" / digest.hexdigest()[:20] / name
    if exe.is_file():
        return exe
    exe.parent.mkdir(parents=True, exist_ok=True)
    partial = exe.with_name(name + ".partial")
    cmd = [cc, *CFLAGS, *(f"-I{i}" for i in includes), *map(str, sources),
           *map(str, libraries), "-o", str(partial), "-lm", "-lrt"]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"compiling {name} failed:\n{proc.stderr[-3000:]}")
    partial.replace(exe)
    return exe


def build_hardware(plant_folder: Path) -> Path:
    """The hardware simulator of the plant sources in ``plant_folder``."""
    return _compile("hw_sim", [C_SOURCES / "hw_sim.c", *(C_SOURCES / s for s in _COMMON),
                               plant_folder / "hw_plant.c"], [C_SOURCES, plant_folder])


def build_controller(export_folder: Path) -> Path:
    """The controller loop around the export in ``export_folder`` (``libgimbal_ctrl.a``
    built there)."""
    return _compile("rt_loop", [C_SOURCES / "rt_loop.c", C_SOURCES / "rt_params.c",
                                *(C_SOURCES / s for s in _COMMON)],
                    [C_SOURCES, export_folder], [export_folder / "libgimbal_ctrl.a"])


def build_keep_awake() -> Path:
    """The idle-time busy loop that keeps a CPU out of its idle state (``c/keep_awake.c``)."""
    return _compile("keep_awake", [C_SOURCES / "keep_awake.c"], [])
