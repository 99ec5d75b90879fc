"""Stage 1-2: parameter tables -> symbolic Eq. 1 -> CasADi model functions (MODEL.md interface)."""

from .params import (
    PARAM_NAMES,
    GimbalParams,
    NonphysicalInertiaWarning,
    ParameterError,
    available_tables,
    load_params,
)

__all__ = [
    "PARAM_NAMES",
    "GimbalParams",
    "NonphysicalInertiaWarning",
    "ParameterError",
    "available_tables",
    "load_params",
]
