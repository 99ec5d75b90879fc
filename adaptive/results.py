"""Simulation results: a time axis plus named signal channels, saved as NPZ and CSV."""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["SimResult", "AXES", "csv_header", "CSV_FORMAT", "SIGNAL_UNITS", "TRUTH_SIGNALS"]

AXES = ("azimuth", "elevation")
#: Number format of every CSV value written by the toolkit.
CSV_FORMAT = "%.10g"
#: Unit and meaning of each channel (SI; per axis, [azimuth, elevation]).
SIGNAL_UNITS: dict[str, tuple[str, str]] = {
    "ref": ("rad", "position reference"),
    "q": ("rad", "true joint angle"),
    "qd": ("rad/s", "true joint rate"),
    "qdd": ("rad/s^2", "true joint acceleration"),
    "y": ("rad", "encoder reading"),
    "tau_cmd": ("N m", "torque command after saturation"),
    "tau_motor": ("N m", "motor torque"),
    "tau_dist": ("N m", "Eq. 7 joint disturbance"),
    "tau_stop": ("N m", "end-stop torque"),
    "current": ("A", "motor current"),
    "contact": ("1", "end-stop contact flag (0/1)"),
    "u": ("rad/s^2", "WSEF acceleration command (Eq. 6)"),
    "u_applied": ("rad/s^2", "acceleration the saturated torque stands for"),
    "z3": ("rad/s^2", "ESO total-disturbance estimate (Eq. 4)"),
    "v1": ("rad", "TD position (Eq. 2)"),
    "v2": ("rad/s", "TD rate (Eq. 2)"),
    "tau_ctm": ("N m", "CTM torque before saturation"),
    "tau_res": ("N m", "Eq. 7 residual: nominal CTM torque at the true motion - motor torque"),
}
#: Channels only a simulator has: the plant's state, accelerations, torques, currents, voltages
#: and end-stop contacts (``adaptive.plant.PLANT_SIGNALS``), and the runner's ``tau_res``
#: derived from them. Hardware measures the encoders ``y``, the IMU (inside the controller) and
#: the controller's own signals; nothing that decides at run time may read these.
TRUTH_SIGNALS = frozenset({"q", "qd", "qdd", "tau_motor", "tau_dist", "tau_stop", "current",
                           "voltage", "contact", "tau_res"})
#: Unit as written in a CSV column name (``rad/s^2`` -> ``rad_s2``, as in the flight logs).
_CSV_UNIT = {"rad": "rad", "rad/s": "rad_s", "rad/s^2": "rad_s2", "N m": "Nm", "A": "A"}


def csv_header(names: list[str] | tuple[str, ...]) -> list[str]:
    """CSV column names of the time axis and the channels ``names``: one column per axis, the
    unit last (``t_s``, ``q_azimuth_rad``, ``tau_cmd_elevation_Nm``; none for a 0/1 flag or
    a channel without a listed unit)."""
    def column(name: str, axis: str) -> str:
        unit = _CSV_UNIT.get(SIGNAL_UNITS.get(name, ("", ""))[0])
        return f"{name}_{axis}_{unit}" if unit else f"{name}_{axis}"

    return ["t_s"] + [column(n, a) for n in names for a in AXES]


@dataclass
class SimResult:
    """One closed-loop run.

    Attributes
    ----------
    t : ndarray, shape (N,)
        Sample times [s] (the start of each control step).
    signals : dict of str to ndarray
        Channels of shape (N, 2) ordered ``[azimuth, elevation]``, in SI: ``ref`` (position
        reference [rad]), ``q`` (true angles [rad]), ``qd`` [rad/s], ``y`` (encoder angles
        [rad]), ``tau_cmd`` (torque command after saturation [N m]), ``tau_motor``,
        ``tau_dist`` (Eq. 7), ``tau_stop`` [N m], ``current`` [A], ``contact`` (0/1 end-stop
        flag), and the controller's own channels (e.g. ``u``, ``z3``, ``v1``, ``v2``).
    meta : dict
        Scenario, controller name and configuration, timing mode, seed, and so on.
    status : str
        ``"ok"`` or ``"diverged"``.
    message : str
        For a diverged run: when and which signal left its bounds.
    events : list of dict
        Notable events, e.g. end-stop contacts ``{"kind": "end_stop", "axis": ..., "t": ...}``.
    """

    t: NDArray[np.float64]
    signals: dict[str, NDArray[np.float64]]
    meta: dict[str, Any] = field(default_factory=dict)
    status: str = "ok"
    message: str = ""
    events: list[dict[str, Any]] = field(default_factory=list)

    def __post_init__(self) -> None:
        n = self.t.shape[0]
        for name, arr in self.signals.items():
            if arr.shape[0] != n:
                raise ValueError(f"signal {name!r} has {arr.shape[0]} samples, t has {n}")

    @property
    def diverged(self) -> bool:
        """True if the run stopped early because a signal left its bounds."""
        return self.status == "diverged"

    @property
    def error(self) -> NDArray[np.float64]:
        """Tracking error ``ref - q`` [rad], shape (N, 2)."""
        return self.signals["ref"] - self.signals["q"]

    def to_npz(self, path: str | Path) -> Path:
        """Write all channels, the time axis and the metadata (as JSON) to ``path``."""
        path = Path(path)
        meta = json.dumps({"meta": self.meta, "status": self.status, "message": self.message,
                           "events": self.events}, default=str)
        arrays: dict[str, Any] = {"t": self.t, **self.signals, "_meta": np.array(meta)}
        np.savez_compressed(path, **arrays)
        return path

    @classmethod
    def from_npz(cls, path: str | Path) -> SimResult:
        """Read a result written by :meth:`to_npz`."""
        with np.load(Path(path), allow_pickle=False) as data:
            info = json.loads(str(data["_meta"]))
            signals = {k: data[k] for k in data.files if k not in ("t", "_meta")}
            return cls(t=data["t"], signals=signals, meta=info["meta"], status=info["status"],
                       message=info["message"], events=info["events"])

    def to_csv(self, path: str | Path) -> Path:
        """Write the channels as CSV, one column per axis (``q_azimuth_rad``, ...)."""
        path = Path(path)
        names = list(self.signals)
        block = np.column_stack([self.t] + [self.signals[n] for n in names])
        with path.open("w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(csv_header(names))
            writer.writerows(np.char.mod(CSV_FORMAT, block).tolist())
        return path
