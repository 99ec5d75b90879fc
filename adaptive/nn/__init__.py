"""The NN compensator (Sec. III-B, Fig. 6-7): MLP in torch and CasADi, LM training, weight files.

``MlpCompensator`` (6 -> 20 -> 20 -> 2 ReLU, float64, normalisation stored with the weights) and
its CasADi twin ``casadi_mlp`` over one flat parameter vector (``MlpLayout``);
``levenberg_marquardt`` / ``lm_step`` (trainlm-style adaptive damping on ``torch.func``
Jacobians); ``fit_compensator`` (subsample, split, normalise, LM with early stopping);
``save_compensator`` / ``load_compensator`` (safetensors with layout, signal names, metadata);
``OnlineTrainer`` (windowed warm-started LM between compiled chunks, with a CUSUM change
detector ``ResidualDetector``, held-out acceptance and a latency model).
"""

from .detector import DetectorConfig, ResidualDetector, cusum
from .io import FORMAT_VERSION, WeightsFileError, load_compensator, save_compensator
from .lm import LmConfig, LmResult, levenberg_marquardt, lm_step
from .mlp import (
    PAPER_INPUTS,
    PAPER_OUTPUTS,
    MlpCompensator,
    MlpLayout,
    casadi_mlp,
    mlp_function,
    mlp_jacobian,
    mlp_normalised,
)
from .online import TRAINER_SIGNALS, OnlineConfig, OnlineTrainer, UpdateRecord
from .training import TrainingConfig, TrainingReport, fit_compensator, split_samples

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
    "mlp_function",
    "mlp_jacobian",
    "mlp_normalised",
    "save_compensator",
    "split_samples",
]
