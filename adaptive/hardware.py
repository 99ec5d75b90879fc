"""Plant hardware tables (TOML): motors, Eq. 7 disturbance, encoders and end stops.

Tables live in ``adaptive/tables/`` (use them by name) or anywhere (use a path); they are
read, merged and checked with the same helpers as the rigid-body tables
(:mod:`codegen.validation`), and every key is required. Layout: ``description``,
``[motor.azimuth]``, ``[motor.elevation]`` (:class:`~adaptive.motor.MotorParams` fields),
``[disturbance]`` (:class:`~adaptive.disturbance.DisturbanceParams`), ``[encoder]``
(``counts_per_rev``, ``noise_std_deg``) and ``[end_stop]`` (``stiffness`` [N m/rad],
``damping`` [N m s/rad]).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from codegen import validation as check
from codegen.params import UnusualScaleWarning
from codegen.validation import ParameterError, merge_tables, read_table, table_path

from .disturbance import DisturbanceParams
from .motor import MotorParams, motors_from_table, unit_problems

__all__ = ["EncoderParams", "EndStopParams", "PlantHardware", "load_hardware", "TABLE_DIR"]

TABLE_DIR = Path(__file__).resolve().parent / "tables"
_SECTIONS = {"description", "allow_unusual_scale", "motor", "disturbance", "encoder",
             "end_stop"}


@dataclass(frozen=True)
class EncoderParams:
    """Joint angle sensors: quantisation and optional white noise."""

    counts_per_rev: int
    """Resolution [counts per revolution], e.g. 2**19."""
    noise_std: float
    """Standard deviation of the white measurement noise [rad] (table: ``noise_std_deg``)."""

    @property
    def resolution(self) -> float:
        """Quantisation step [rad]."""
        return 2.0 * math.pi / self.counts_per_rev


@dataclass(frozen=True)
class EndStopParams:
    """Field-of-regard end stops: a spring-damper that only pushes back into the FOR."""

    stiffness: float
    """Contact stiffness [N m/rad]."""
    damping: float
    """Contact damping [N m s/rad]."""


@dataclass(frozen=True)
class PlantHardware:
    """Everything of the plant that is not the rigid-body model."""

    motors: tuple[MotorParams, MotorParams]
    """Motor of the azimuth and of the elevation axis."""
    disturbance: DisturbanceParams
    """Eq. 7 coefficients and per-axis scale factors."""
    encoder: EncoderParams
    """Angle sensors (both axes)."""
    end_stop: EndStopParams
    """End stops (both axes)."""
    source: str
    """File names the hardware came from."""


def load_hardware(table: str | Path = "paper_hardware",
                  overrides: Mapping[str, Any] | None = None) -> PlantHardware:
    """Load and validate a hardware table, optionally with entries replaced by ``overrides``.

    Parameters
    ----------
    table : str or Path
        A table name in ``adaptive/tables`` or a path to a ``.toml`` file.
    overrides : mapping, optional
        Entries in the table's layout that replace the table's, e.g.
        ``{"disturbance": {"scale": {"azimuth": 2.0, "elevation": 3.0}}}`` (Example 2).

    Returns
    -------
    PlantHardware

    Raises
    ------
    ParameterError
        On a missing or unknown key or an out-of-range value (naming file and field).
    """
    path = table_path(table, TABLE_DIR, "hardware table")
    raw = read_table(path)
    source = path.name + (" + overrides" if overrides else "")
    if overrides:
        raw = merge_tables(raw, overrides)
    check.require_keys(raw, _SECTIONS, source)
    check.string(raw["description"], f"{source}: description")
    allow_unusual = check.boolean(raw["allow_unusual_scale"], f"{source}: allow_unusual_scale")
    motors = motors_from_table(raw["motor"], f"{source}: motor")
    for axis, motor in motors.items():
        for field, text in unit_problems(motor):
            message = f"{source}: motor.{axis}.{field}: {text}"
            if not allow_unusual:
                raise ParameterError(f"{message} (set allow_unusual_scale = true to run it "
                                     "anyway)")
            warnings.warn_explicit(UnusualScaleWarning(
                f"UNUSUAL SCALE accepted because allow_unusual_scale = true: {message}"),
                UnusualScaleWarning, str(path), check.field_line(path, f"motor.{axis}.{field}"),
                module=__name__)
    disturbance = DisturbanceParams.from_dict(raw["disturbance"], f"{source}: disturbance")
    enc = raw["encoder"]
    check.require_keys(enc, {"counts_per_rev", "noise_std_deg"}, source, section="encoder")
    counts = check.integer(enc["counts_per_rev"], f"{source}: encoder.counts_per_rev", 2, 2**32)
    noise = check.number(enc["noise_std_deg"], f"{source}: encoder.noise_std_deg", 0.0,
                         unit="deg")
    stop = raw["end_stop"]
    check.require_keys(stop, {"stiffness", "damping"}, source, section="end_stop")
    return PlantHardware(
        motors=(motors["azimuth"], motors["elevation"]),
        disturbance=disturbance,
        encoder=EncoderParams(counts, math.radians(noise)),
        end_stop=EndStopParams(
            check.number(stop["stiffness"], f"{source}: end_stop.stiffness", 0.0, lo_open=True,
                         unit="N m/rad"),
            check.number(stop["damping"], f"{source}: end_stop.damping", 0.0,
                         unit="N m s/rad")),
        source=source,
    )
