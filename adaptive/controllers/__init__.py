"""Controllers by name. Each module here registers its controller class in CONTROLLERS."""

from typing import Any

from .adrc import AdrcConfig, AdrcController
from .assisted import AssistedAdrc, AssistedConfig
from .base import Controller
from .ctm_adrc import CtmAdrcConfig, CtmAdrcController, IdealCtmAdrcController
from .monitor import AssistMonitor, MonitorConfig
from .nn_adrc import NnAdrcConfig, NnAdrcController

#: name -> (configuration class, controller class)
CONTROLLERS: dict[str, tuple[Any, Any]] = {
    "adrc": (AdrcConfig, AdrcController),
    "nn_adrc": (NnAdrcConfig, NnAdrcController),
    "ctm_adrc": (CtmAdrcConfig, CtmAdrcController),
    "ctm_adrc_ideal": (CtmAdrcConfig, IdealCtmAdrcController),
}

__all__ = ["CONTROLLERS", "AdrcConfig", "AdrcController", "AssistMonitor", "AssistedAdrc",
           "AssistedConfig", "Controller", "CtmAdrcConfig", "CtmAdrcController",
           "IdealCtmAdrcController", "MonitorConfig", "NnAdrcConfig", "NnAdrcController"]
