"""Sensor faults as scenario data: the optional ``[faults]`` table.

Every entry is optional; times are whole control steps, angles in degrees::

    [faults]
    encoder_stuck = { t_s = 2.0, duration_s = 0.05, axis = "azimuth" }  # held at the last reading
    encoder_spike = { t_s = 2.0, deg = 1.0, axis = "azimuth" }          # one sample off by deg
    imu_dropout = { t_s = 2.0, duration_s = 0.5 }   # the CTM's 12 base signals read zero
    imu_bias = { t_s = 2.0, gyro_deg_s = [0.5, 0.5, 0.5] }  # added to the measured rates
    gyro_scale = { t_s = 2.0, factor = 1.2 }        # measured rates times factor from t_s on

``axis`` is ``azimuth``, ``elevation`` or ``both``. The IMU faults need ``[sensors] imu``.

The faults enter the loop through its inputs: the base motion is known before the run, so the
spike, the dropout, the bias and the scale error are changes of the encoder noise and of the
IMU's error (:meth:`SensorFaults.apply`); a stuck encoder needs the value it holds, which the
loop keeps (:class:`adaptive.loop.ClosedLoop` with ``hold_encoder``: one hold flag per axis
as two more noise columns, set over the stuck steps). The IMU error is held over a control step
while the truth is interpolated inside it, so in continuous mode a dropout reads zero at each
step's start and within the base's change over one step inside it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from codegen import validation as check
from codegen.validation import ParameterError

__all__ = ["SensorFaults", "FAULT_KINDS", "MAX_SPIKE_DEG", "MAX_GYRO_BIAS_DEG_S",
           "GYRO_SCALE_RANGE"]

#: Keys of each fault kind (all required) and whether it needs the IMU.
FAULT_KINDS: dict[str, tuple[set[str], bool]] = {
    "encoder_stuck": ({"t_s", "duration_s", "axis"}, False),
    "encoder_spike": ({"t_s", "deg", "axis"}, False),
    "imu_dropout": ({"t_s", "duration_s"}, True),
    "imu_bias": ({"t_s", "gyro_deg_s"}, True),
    "gyro_scale": ({"t_s", "factor"}, True),
}
#: Largest encoder spike [deg] (beyond it the reading is no longer a glitch of this gimbal).
MAX_SPIKE_DEG = 90.0
#: Largest gyroscope bias step per axis [deg/s].
MAX_GYRO_BIAS_DEG_S = 100.0
#: Allowed gyroscope scale factors (a sign flip is a wiring fault, not a scale error).
GYRO_SCALE_RANGE = (0.0, 10.0)
_AXES = {"azimuth": (0,), "elevation": (1,), "both": (0, 1)}


@dataclass(frozen=True)
class _Window:
    start: int
    """First faulty step."""
    stop: int
    """Step after the last faulty one (the run's end for a step change)."""
    axes: tuple[int, ...] = (0, 1)


@dataclass(frozen=True)
class SensorFaults:
    """A validated ``[faults]`` table, in steps and SI."""

    stuck: _Window | None = None
    spike: tuple[_Window, float] | None = None
    """Step and axes of the spike, its size [rad]."""
    dropout: _Window | None = None
    bias: tuple[int, NDArray[np.float64]] | None = None
    """First step and the gyroscope bias (3,) [rad/s]."""
    scale: tuple[int, float] | None = None
    """First step and the gyroscope scale factor."""

    @property
    def hold_encoder(self) -> bool:
        """A stuck encoder: the loop needs its hold flags (:class:`adaptive.loop.ClosedLoop`)."""
        return self.stuck is not None

    @property
    def first_step(self) -> int:
        """The earliest fault's first step."""
        starts = [w.start for w in (self.stuck, self.dropout) if w is not None]
        starts += [self.spike[0].start] if self.spike else []
        starts += [f[0] for f in (self.bias, self.scale) if f is not None]
        return min(starts)

    @classmethod
    def from_dict(cls, raw: Any, src: str, dt: float, duration: float, imu: bool
                  ) -> SensorFaults | None:
        """Read a ``[faults]`` table (None for an empty one).

        Raises
        ------
        ParameterError
            An unknown or missing key, a value out of range, a time off the step grid or
            outside the run, or an IMU fault without ``[sensors] imu`` (naming ``src`` and
            the field).
        """
        if not isinstance(raw, Mapping):
            raise ParameterError(f"{src}: faults = {raw!r} must be a table")
        check.require_keys(raw, set(), src, section="faults", optional=set(FAULT_KINDS))
        n = int(round(duration / dt))
        out: dict[str, Any] = {}
        for kind, entry in raw.items():
            where = f"{src}: faults.{kind}"
            keys, needs_imu = FAULT_KINDS[kind]
            if not isinstance(entry, Mapping):
                raise ParameterError(f"{where} = {entry!r} must be a table of {sorted(keys)}")
            check.require_keys(entry, keys, src, section=f"faults.{kind}")
            if needs_imu and not imu:
                raise ParameterError(f"{where}: an IMU fault needs [sensors] imu (the "
                                     "scenario's controllers do not read an IMU)")
            start = _step(entry["t_s"], f"{where}.t_s", dt, duration)
            stop = n
            if "duration_s" in entry:
                stop = start + _step(entry["duration_s"], f"{where}.duration_s", dt, None)
                if stop > n:
                    raise ParameterError(
                        f"{where}.duration_s = {entry['duration_s']!r} runs past the end of "
                        f"the run: t_s + duration_s must be <= duration_s = {duration:g} s")
            axes = (_AXES[check.choice(entry["axis"], f"{where}.axis", list(_AXES))]
                    if "axis" in entry else (0, 1))
            window = _Window(start, stop, axes)
            if kind == "encoder_stuck":
                if start == 0:
                    raise ParameterError(f"{where}.t_s = 0: a stuck encoder holds the reading "
                                         "before t_s; allowed: (0, duration_s) s")
                out["stuck"] = window
            elif kind == "encoder_spike":
                deg = check.number(entry["deg"], f"{where}.deg", -MAX_SPIKE_DEG, MAX_SPIKE_DEG,
                                   unit="deg")
                out["spike"] = (_Window(start, start + 1, axes), float(np.deg2rad(deg)))
            elif kind == "imu_dropout":
                out["dropout"] = window
            elif kind == "imu_bias":
                bias = check.numbers(entry["gyro_deg_s"], f"{where}.gyro_deg_s", 3,
                                     ("p", "q", "r"), lo=-MAX_GYRO_BIAS_DEG_S,
                                     hi=MAX_GYRO_BIAS_DEG_S)
                out["bias"] = (start, np.deg2rad(np.asarray(bias, dtype=float)))
            else:
                lo, hi = GYRO_SCALE_RANGE
                out["scale"] = (start, check.number(entry["factor"], f"{where}.factor", lo, hi,
                                                    lo_open=True))
        return cls(**out) if out else None

    def apply(self, k0: int, encoder: NDArray[np.float64], imu: NDArray[np.float64] | None,
              base: NDArray[np.float64] | None) -> NDArray[np.float64]:
        """The noise columns of steps ``k0 ..`` with the faults: the encoders' (m, 2) with the
        spike, the IMU's error (m, 12) of the measured ``base`` (m, 12; both None without an
        IMU) with the dropout, bias and scale error, and the hold flags (m, 2) with a stuck
        encoder."""
        m = encoder.shape[0]
        k = np.arange(k0, k0 + m)
        enc = np.array(encoder, dtype=float)
        if self.spike is not None:
            window, size = self.spike
            rows = (k >= window.start) & (k < window.stop)
            for j in window.axes:
                enc[rows, j] += size
        parts = [enc]
        if imu is not None:
            assert base is not None
            err = np.array(imu, dtype=float)
            if self.scale is not None:        # measured rates times the factor
                rows = k >= self.scale[0]
                err[rows, 3:6] = self.scale[1] * (base[rows, 3:6] + err[rows, 3:6]) \
                    - base[rows, 3:6]
            if self.bias is not None:
                err[k >= self.bias[0], 3:6] += self.bias[1]
            if self.dropout is not None:      # every measured base signal reads zero
                rows = (k >= self.dropout.start) & (k < self.dropout.stop)
                err[rows] = -base[rows]
            parts.append(err)
        if self.stuck is not None:
            flags = np.zeros((m, 2))
            rows = (k >= self.stuck.start) & (k < self.stuck.stop)
            for j in self.stuck.axes:
                flags[rows, j] = 1.0
            parts.append(flags)
        return np.hstack(parts)


def _step(value: Any, where: str, dt: float, before: float | None) -> int:
    """A time [s] in ``[0, before)`` (``before`` None: a length, ``> 0``) as a whole number
    of steps ``dt``."""
    t = (check.number(value, where, 0.0, before, hi_open=True, unit="s") if before is not None
         else check.number(value, where, 0.0, lo_open=True, unit="s"))
    steps = t / dt
    if abs(steps - round(steps)) > 1e-9 * max(steps, 1.0):
        raise ParameterError(f"{where} = {value!r} is not a whole number of steps of "
                             f"timing.dt_s = {dt!r}")
    return int(round(steps))
