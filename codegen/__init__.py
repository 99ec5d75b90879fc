"""Stage 1-2: parameter tables -> symbolic Eq. 1 -> CasADi model functions.

The public interface is the one MODEL.md fixes::

    from codegen import load_params, build_model
    params = load_params("paper")
    model = build_model()
    qdd, reactions = model.forward(q, qd, tau, base, params)
    tau, reactions = model.inverse(q, qd, qdd, base, params)
    F, R, D, G = model.matrices(q, qd, base, params)
"""

from typing import TYPE_CHECKING

from .lazy_names import lazy_names

if TYPE_CHECKING:
    from .cache import cache_root
    from .eom import BASE_NAMES, EOM, REACTION_NAMES, derive_eom
    from .model import CompilerMissingWarning, GimbalModel, build_model
    from .params import (
        PARAM_NAMES,
        GimbalParams,
        NonphysicalInertiaWarning,
        ParameterError,
        UnusualScaleWarning,
        available_tables,
        load_params,
    )

# Imported on first use: the derivation (sympy) and the compiled model (casadi) cost a second
# that reading a parameter table or a scenario does not need.
__getattr__, __dir__ = lazy_names(__name__, {
    "cache": ("cache_root",),
    "eom": ("BASE_NAMES", "EOM", "REACTION_NAMES", "derive_eom"),
    "model": ("CompilerMissingWarning", "GimbalModel", "build_model"),
    "params": ("PARAM_NAMES", "GimbalParams", "NonphysicalInertiaWarning", "ParameterError",
               "UnusualScaleWarning", "available_tables", "load_params"),
})

__all__ = [
    "BASE_NAMES",
    "EOM",
    "PARAM_NAMES",
    "REACTION_NAMES",
    "CompilerMissingWarning",
    "GimbalModel",
    "GimbalParams",
    "NonphysicalInertiaWarning",
    "ParameterError",
    "UnusualScaleWarning",
    "available_tables",
    "build_model",
    "cache_root",
    "derive_eom",
    "load_params",
]
