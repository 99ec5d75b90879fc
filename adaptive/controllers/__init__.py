"""Controllers by name. Each module here registers its controller class in CONTROLLERS."""

from .adrc import AdrcConfig, AdrcController
from .base import Controller

#: name -> (configuration class, controller class)
CONTROLLERS = {"adrc": (AdrcConfig, AdrcController)}

__all__ = ["CONTROLLERS", "AdrcConfig", "AdrcController", "Controller"]
