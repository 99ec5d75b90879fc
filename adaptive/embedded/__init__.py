"""The discrete controller exported as C: one control step in C99 for an embedded target.

:mod:`~adaptive.embedded.controller_c` builds the step from the controller's own CasADi
functions and writes the C sources; :mod:`~adaptive.embedded.recording` the recording that
proves them equal to the simulation; :mod:`~adaptive.embedded.sil` runs the compiled C in
the simulated loop. :mod:`~adaptive.embedded.fmu` writes the true plant as an FMI 2.0
co-simulation FMU; :mod:`~adaptive.embedded.mcu` measures a single-precision export on an
emulated Cortex-M4F.
"""

from typing import TYPE_CHECKING

from codegen.lazy_names import lazy_names

if TYPE_CHECKING:
    from .controller_c import ControllerStep, build_export, controller_step, write_sources
    from .mcu import measure_mcu, toolchain_available
    from .recording import Recording, read_recording, replay_error, write_recording
    from .sil import CController, run_sil

__getattr__, __dir__ = lazy_names(__name__, {
    "controller_c": ("ControllerStep", "build_export", "controller_step", "write_sources"),
    "mcu": ("measure_mcu", "toolchain_available"),
    "recording": ("Recording", "read_recording", "replay_error", "write_recording"),
    "sil": ("CController", "run_sil"),
})

__all__ = ["CController", "ControllerStep", "Recording", "build_export", "controller_step",
           "measure_mcu", "read_recording", "replay_error", "run_sil", "toolchain_available",
           "write_recording", "write_sources"]
