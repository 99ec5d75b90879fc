"""An IMU model: the base motion as a stabilised gimbal's controller would measure it.

The CTM can be fed the base motion (``feed_base_motion``), but a real gimbal measures it with
an inertial unit on the base (or the gyroscope on the inner ring), not perfectly. This model
gives the measurement error of the 12 MODEL.md base signals, added to the truth before the
controller sees it (:class:`adaptive.loop.ClosedLoop` with ``base_noise``):

* rates ``p, q, r`` (gyroscope) and accelerations ``a_x, a_y, a_z`` (accelerometer, gravity
  removed with the attitude): white noise of the given standard deviations, then a
  first-order low-pass of ``bandwidth_hz`` (the sensor's digital filter), causal;
* attitude ``phi, theta, psi`` (the attitude filter's output): white noise of the given std;
* angular accelerations: the first difference of the measured rates over one sample,
  low-passed by the same filter (an IMU does not measure them).

Seeded: the same seed gives the same error sequence. Noise numbers are per sample at the
loop rate; e.g. a MEMS gyroscope of 0.007 deg/s/sqrt(Hz) over a 100 Hz band gives 0.07 deg/s.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from codegen.validation import require_keys

__all__ = ["ImuModel"]

_KEYS = {"gyro_noise_std_deg_s", "accel_noise_std_m_s2", "attitude_noise_std_deg",
         "bandwidth_hz", "seed"}


@dataclass(frozen=True)
class ImuModel:
    """Noise and bandwidth of the base-motion measurement."""

    gyro_noise_std: float
    """White gyroscope noise per sample [rad/s] (table: ``gyro_noise_std_deg_s``)."""
    accel_noise_std: float
    """White accelerometer noise per sample [m/s^2]."""
    attitude_noise_std: float
    """White attitude error per sample [rad] (table: ``attitude_noise_std_deg``)."""
    bandwidth_hz: float
    """Cut-off of the first-order low-pass on rates and accelerations [Hz]."""
    seed: int
    """Seed of the noise stream."""

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str) -> ImuModel:
        """Read ``{gyro_noise_std_deg_s, accel_noise_std_m_s2, attitude_noise_std_deg,
        bandwidth_hz, seed}``; each error names the field and the allowed range."""
        require_keys(d, _KEYS, source)
        vals: dict[str, float] = {}
        for key in sorted(_KEYS - {"seed"}):
            v = d[key]
            ok = (not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(v)
                  and (v > 0 if key == "bandwidth_hz" else v >= 0))
            if not ok:
                raise ValueError(f"{source}: {key} = {v!r} must be a finite number "
                                 f"{'> 0' if key == 'bandwidth_hz' else '>= 0'}")
            vals[key] = float(v)
        seed = d["seed"]
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(f"{source}: seed = {seed!r} must be an integer >= 0")
        return cls(np.deg2rad(vals["gyro_noise_std_deg_s"]), vals["accel_noise_std_m_s2"],
                   np.deg2rad(vals["attitude_noise_std_deg"]), vals["bandwidth_hz"], seed)

    def error(self, base: NDArray[np.float64], dt: float) -> NDArray[np.float64]:
        """Measured minus true base signals, shape like ``base`` (N, 12), MODEL.md order."""
        if self.bandwidth_hz >= 0.5 / dt:
            raise ValueError(f"IMU bandwidth_hz = {self.bandwidth_hz:g} is not below the "
                             f"Nyquist frequency {0.5 / dt:g} Hz")
        from scipy import signal  # imported here: scipy.signal costs a second at start-up

        rng = np.random.default_rng(self.seed)
        n = base.shape[0]
        a = math.exp(-2 * math.pi * self.bandwidth_hz * dt)
        lp = ([1 - a], [1, -a])
        meas = np.empty_like(base)
        meas[:, 0:3] = base[:, 0:3] + rng.normal(0, self.attitude_noise_std, (n, 3))
        rates = base[:, 3:6] + rng.normal(0, self.gyro_noise_std, (n, 3))
        accel = base[:, 9:12] + rng.normal(0, self.accel_noise_std, (n, 3))
        zi = signal.lfilter_zi(*lp)
        for cols, raw in ((slice(3, 6), rates), (slice(9, 12), accel)):
            meas[:, cols] = np.column_stack([signal.lfilter(*lp, raw[:, j], zi=zi * raw[0, j])[0]
                                             for j in range(3)])
        d_rates = np.vstack([np.zeros((1, 3)), np.diff(meas[:, 3:6], axis=0) / dt])
        meas[:, 6:9] = np.column_stack([signal.lfilter(*lp, d_rates[:, j], zi=zi * d_rates[0, j])[0]
                                        for j in range(3)])
        return meas - base
