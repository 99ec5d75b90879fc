"""The exported controller in a real-time loop beside the hardware, in two processes.

:mod:`~adaptive.realtime.plant_c` writes the hardware simulator's physics as C (the
simulation's own plant step); :mod:`~adaptive.realtime.build` compiles the hardware
simulator and the controller loop (``c/``: the hardware interface ``gimbal_hw.h``, the
shared-memory exchange, ``hw_sim.c``, ``rt_loop.c``); :mod:`~adaptive.realtime.launch` starts
them and reads their logs.
"""

from typing import TYPE_CHECKING

from codegen.lazy_names import lazy_names

if TYPE_CHECKING:
    from .build import build_controller, build_hardware
    from .launch import RtOptions, RtProcesses, read_log
    from .plant_c import write_plant_sources

__getattr__, __dir__ = lazy_names(__name__, {
    "build": ("build_controller", "build_hardware"),
    "launch": ("RtOptions", "RtProcesses", "read_log"),
    "plant_c": ("write_plant_sources",),
})

__all__ = ["RtOptions", "RtProcesses", "build_controller", "build_hardware", "read_log",
           "write_plant_sources"]
