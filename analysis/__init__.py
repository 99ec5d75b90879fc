"""Stage 6: everything that reads results or linearises the step functions: metrics, plots,
the Eq. 7 fit, and the ESO, loop and closed-loop stability analysis."""

from typing import TYPE_CHECKING

from codegen.lazy_names import lazy_names

if TYPE_CHECKING:
    from .closed_loop_linear import (
        LoopLinearisation,
        axis_mechanics,
        identity_measurement_loop,
        linear_prediction,
        linearise_closed_loop,
        loop_state_names,
        match_eigenvalues,
        plant_gain_ratio,
        rk4_factor,
    )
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
        adrc_closed_loop,
        adrc_loop_from_gains,
        adrc_loop_margins,
        axis_plant,
        gain_sweep,
        linear_adrc_loop,
        loop_margins,
        margin_sweep,
        stable_gain_interval,
    )
    from .metrics import improvement_percent, metrics_table, mte, tracking_metrics
    from .plots import plot_error, plot_torques, plot_tracking, plot_window_mte
    from .robustness import AxisRobustness, RobustnessLimits, axis_robustness, constraint_values
    from .stability_markdown import report_markdown
    from .stability_plots import (
        plot_eso_bandwidth,
        plot_eso_poles,
        plot_loop_bode,
        plot_loop_eigenvalues,
        plot_loop_nyquist,
        plot_margins_vs_bandwidth,
        plot_margins_vs_gain,
    )
    from .stability_report import (
        RealLoopPoint,
        StabilityReport,
        analyse_stability,
        report_json,
        write_stability_report,
    )
    from .streaming import Envelope, MetricsAccumulator, window_drift

# Imported on first use: the linear analysis imports python-control (and matplotlib), which a
# run that only computes its metrics does not need.
__getattr__, __dir__ = lazy_names(__name__, {
    "closed_loop_linear": ("LoopLinearisation", "axis_mechanics", "identity_measurement_loop",
                           "linear_prediction", "linearise_closed_loop", "loop_state_names",
                           "match_eigenvalues", "plant_gain_ratio", "rk4_factor"),
    "disturbance_fit": ("Eq7Fit", "fit_eq7", "fit_eq7_csv", "write_fit_table"),
    "eso_analysis": ("EsoLinearisation", "discrete_eso_gains", "eso_bandwidth_vs_amplitude",
                     "fal_describing_gain", "linear_eso", "linearise_eso"),
    "frequency": ("frequency_response",),
    "linear_loop": ("LinearLoopResult", "LoopMargins", "adrc_closed_loop", "adrc_loop_from_gains",
                    "adrc_loop_margins", "axis_plant", "gain_sweep", "linear_adrc_loop",
                    "loop_margins", "margin_sweep", "stable_gain_interval"),
    "metrics": ("improvement_percent", "metrics_table", "mte", "tracking_metrics"),
    "plots": ("plot_error", "plot_torques", "plot_tracking", "plot_window_mte"),
    "robustness": ("AxisRobustness", "RobustnessLimits", "axis_robustness", "constraint_values"),
    "stability_markdown": ("report_markdown",),
    "stability_plots": ("plot_eso_bandwidth", "plot_eso_poles", "plot_loop_bode",
                        "plot_loop_eigenvalues", "plot_loop_nyquist", "plot_margins_vs_bandwidth",
                        "plot_margins_vs_gain"),
    "stability_report": ("RealLoopPoint", "StabilityReport", "analyse_stability", "report_json",
                         "write_stability_report"),
    "streaming": ("Envelope", "MetricsAccumulator", "window_drift"),
})

__all__ = [
    "AxisRobustness",
    "Envelope",
    "Eq7Fit",
    "EsoLinearisation",
    "LinearLoopResult",
    "LoopLinearisation",
    "LoopMargins",
    "MetricsAccumulator",
    "RealLoopPoint",
    "RobustnessLimits",
    "StabilityReport",
    "adrc_closed_loop",
    "adrc_loop_from_gains",
    "adrc_loop_margins",
    "analyse_stability",
    "axis_robustness",
    "axis_mechanics",
    "axis_plant",
    "constraint_values",
    "discrete_eso_gains",
    "eso_bandwidth_vs_amplitude",
    "fal_describing_gain",
    "fit_eq7",
    "fit_eq7_csv",
    "frequency_response",
    "gain_sweep",
    "identity_measurement_loop",
    "improvement_percent",
    "linear_adrc_loop",
    "linear_eso",
    "linear_prediction",
    "linearise_closed_loop",
    "linearise_eso",
    "loop_margins",
    "loop_state_names",
    "margin_sweep",
    "match_eigenvalues",
    "metrics_table",
    "mte",
    "plant_gain_ratio",
    "plot_error",
    "plot_eso_bandwidth",
    "plot_eso_poles",
    "plot_loop_bode",
    "plot_loop_eigenvalues",
    "plot_loop_nyquist",
    "plot_margins_vs_bandwidth",
    "plot_margins_vs_gain",
    "plot_torques",
    "plot_tracking",
    "plot_window_mte",
    "report_json",
    "report_markdown",
    "rk4_factor",
    "stable_gain_interval",
    "tracking_metrics",
    "window_drift",
    "write_fit_table",
    "write_stability_report",
]
