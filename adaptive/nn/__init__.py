"""The NN compensator (Sec. III-B, Fig. 6-7): MLP in torch and CasADi, LM training, weight files.

``MlpCompensator`` (6 -> 20 -> 20 -> 2 ReLU, float64, normalisation stored with the weights) and
its CasADi twin ``casadi_mlp`` over one flat parameter vector (``MlpLayout``);
``levenberg_marquardt`` / ``lm_step`` (trainlm-style adaptive damping on ``torch.func``
Jacobians); ``fit_compensator`` (subsample, split, normalise, LM with early stopping);
``save_compensator`` / ``load_compensator`` (safetensors with layout, signal names, metadata);
``OnlineTrainer`` (windowed warm-started LM between compiled chunks, with a CUSUM change
detector ``ResidualDetector``, held-out acceptance and a latency model).

The layout, the CasADi forward pass, the detector and the online settings import without
torch; the torch parts (network, training, weight files, the trainer) are imported when one of
their names is first used.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from codegen.lazy_names import lazy_names

from .detector import DetectorConfig, ResidualDetector, cusum
from .layout import PAPER_INPUTS, PAPER_OUTPUTS, MlpLayout, casadi_mlp, mlp_function
from .online_config import OnlineConfig

if TYPE_CHECKING:
    from .io import FORMAT_VERSION, WeightsFileError, load_compensator, save_compensator
    from .lm import LmConfig, LmHistory, LmResult, levenberg_marquardt, lm_step
    from .mlp import MlpCompensator, mlp_jacobian, mlp_normalised
    from .online import TRAINER_SIGNALS, OnlineTrainer, UpdateRecord
    from .training import TrainingConfig, TrainingReport, fit_compensator, split_samples

# The torch side, imported on first use: building and running loops needs only the layout and
# the CasADi forward pass, and importing torch costs seconds and hundreds of MB.
__getattr__, __dir__ = lazy_names(__name__, {
    "io": ("FORMAT_VERSION", "WeightsFileError", "load_compensator", "save_compensator"),
    "lm": ("LmConfig", "LmHistory", "LmResult", "levenberg_marquardt", "lm_step"),
    "mlp": ("MlpCompensator", "mlp_jacobian", "mlp_normalised"),
    "online": ("TRAINER_SIGNALS", "OnlineTrainer", "UpdateRecord"),
    "training": ("TrainingConfig", "TrainingReport", "fit_compensator", "split_samples"),
})

__all__ = [
    "FORMAT_VERSION",
    "TRAINER_SIGNALS",
    "DetectorConfig",
    "OnlineConfig",
    "OnlineTrainer",
    "ResidualDetector",
    "UpdateRecord",
    "cusum",
    "PAPER_INPUTS",
    "PAPER_OUTPUTS",
    "LmConfig",
    "LmHistory",
    "LmResult",
    "MlpCompensator",
    "MlpLayout",
    "TrainingConfig",
    "TrainingReport",
    "WeightsFileError",
    "casadi_mlp",
    "fit_compensator",
    "levenberg_marquardt",
    "lm_step",
    "load_compensator",
    "mlp_jacobian",
    "mlp_function",
    "mlp_normalised",
    "save_compensator",
    "split_samples",
]
