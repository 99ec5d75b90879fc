"""Stage 3-4: the plant, the controllers and the closed loop.

``GimbalPlant`` (Eq. 1 + motors + Eq. 7 + end stops + encoders), the controllers in
``adaptive.controllers`` and ``ClosedLoop``, which composes them into one compiled step.
"""

from typing import TYPE_CHECKING

from codegen.lazy_names import lazy_names

if TYPE_CHECKING:
    from .base_motion import (
        BaseMotion,
        BaseMotionStream,
        at_rest,
        load_flight_csv,
        repeat_motion,
        synthetic_flight,
    )
    from .controllers import CONTROLLERS, AdrcConfig, AdrcController, Controller
    from .hardware import PlantHardware, load_hardware
    from .loop import ClosedLoop, LoopConfig
    from .plant import GimbalPlant
    from .results import SimResult
    from .signal_file import SignalWriter, read_signals, write_signals

# Imported on first use: a command that reads a scenario needs neither scipy.signal (base
# motion) nor python-control (the estimator's design) nor h5py (signal files).
__getattr__, __dir__ = lazy_names(__name__, {
    "base_motion": ("BaseMotion", "BaseMotionStream", "at_rest", "load_flight_csv",
                    "repeat_motion", "synthetic_flight"),
    "controllers": ("CONTROLLERS", "AdrcConfig", "AdrcController", "Controller"),
    "hardware": ("PlantHardware", "load_hardware"),
    "loop": ("ClosedLoop", "LoopConfig"),
    "plant": ("GimbalPlant",),
    "results": ("SimResult",),
    "signal_file": ("SignalWriter", "read_signals", "write_signals"),
})

__all__ = [
    "AdrcConfig",
    "AdrcController",
    "BaseMotion",
    "BaseMotionStream",
    "CONTROLLERS",
    "ClosedLoop",
    "Controller",
    "GimbalPlant",
    "LoopConfig",
    "PlantHardware",
    "SignalWriter",
    "SimResult",
    "at_rest",
    "load_flight_csv",
    "load_hardware",
    "read_signals",
    "repeat_motion",
    "synthetic_flight",
    "write_signals",
]
