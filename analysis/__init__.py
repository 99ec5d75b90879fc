"""Stage 6: everything that reads results or linearises the step functions: metrics, plots,
the Eq. 7 fit, and the ESO, loop and closed-loop stability analysis."""

from .disturbance_fit import Eq7Fit, fit_eq7, fit_eq7_csv, write_fit_table
from .eso_analysis import (
    EsoLinearisation,
    discrete_eso_gains,
    eso_bandwidth_vs_amplitude,
    fal_describing_gain,
    linear_eso,
    linearise_eso,
)
from .frequency import frequency_response
from .linear_loop import (
    LinearLoopResult,
    LoopMargins,
    adrc_loop_from_gains,
    axis_plant,
    linear_adrc_loop,
    loop_margins,
    margin_sweep,
    stable_gain_interval,
)
from .metrics import improvement_percent, metrics_table, mte, tracking_metrics
from .plots import plot_error, plot_torques, plot_tracking

__all__ = [
    "EsoLinearisation",
    "Eq7Fit",
    "LinearLoopResult",
    "LoopMargins",
    "adrc_loop_from_gains",
    "axis_plant",
    "discrete_eso_gains",
    "eso_bandwidth_vs_amplitude",
    "fal_describing_gain",
    "frequency_response",
    "linear_adrc_loop",
    "linear_eso",
    "linearise_eso",
    "loop_margins",
    "margin_sweep",
    "stable_gain_interval",
    "fit_eq7",
    "fit_eq7_csv",
    "improvement_percent",
    "metrics_table",
    "mte",
    "plot_error",
    "plot_torques",
    "plot_tracking",
    "tracking_metrics",
    "write_fit_table",
]
