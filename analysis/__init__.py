"""Stage 6: everything that reads results: metrics, plots and the Eq. 7 fit."""

from .disturbance_fit import Eq7Fit, fit_eq7, fit_eq7_csv, write_fit_table
from .metrics import improvement_percent, metrics_table, mte, tracking_metrics
from .plots import plot_error, plot_torques, plot_tracking

__all__ = [
    "Eq7Fit",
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
