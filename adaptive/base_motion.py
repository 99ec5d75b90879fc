"""Base-motion input of the simulator: the 12-signal motion of the base platform b.

A :class:`BaseMotion` holds, on a uniform grid ``t = k dt``, the MODEL.md ``base`` rows
``[phi, theta, psi, p, q, r, p_dot, q_dot, r_dot, a_x, a_y, a_z]``: Z-Y-X Euler angles of b
w.r.t. NED o [rad] (``R_ob = Rz(psi) Ry(theta) Rx(phi)``), angular velocity of b w.r.t. o in b
[rad/s], its derivative [rad/s^2], acceleration of B w.r.t. o in b without gravity [m/s^2].
Sources: :func:`at_rest`, :func:`synthetic_flight`, :func:`load_flight_csv`, a TOML table.

Statistics of ``shared/data/px4_sample_flight.csv`` (17 070 rows, 68.9 s) behind the numbers
used here: spacing median 4.0 ms, 8 gaps over 8 ms (12, 12, 24.8, 24.8, 32, 32.8, 36, 64.8 ms;
the longest at t = 41.24 s). The vehicle moves only for t = 2-6 s (roll manoeuvre, peak 0.43
rad), with RMS phi 0.176, theta 0.088, psi 0.111 rad; p 1.15, q 0.49, r 0.65 rad/s (peaks 2.78,
1.22, 1.84); a_x 0.28, a_y 0.41, a_z 0.62 m/s^2 (peaks 1.3, 1.8, 4.5). 99 % of the attitude
variance lies below 2 Hz (median 0.7-1 Hz); the acceleration has median 8-13 Hz, 90 % below
24-38 Hz. At rest (t > 15 s) the converted acceleration is [-0.019, 0.007, 0.101] m/s^2 (bias).
"""

from __future__ import annotations

import csv
import functools
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from codegen import validation as check

__all__ = ["BASE_NAMES", "CSV_COLUMNS", "CUTOFF_HZ", "REPEAT_MODES", "BaseMotion",
           "BaseMotionStream", "SyntheticSpec", "at_rest", "synthetic_flight", "load_flight_csv",
           "repeat_motion", "filtered_derivative", "base_motion_from_config",
           "base_stream_from_config"]

#: Column order of ``BaseMotion.values`` (MODEL.md ``base`` vector).
BASE_NAMES: tuple[str, ...] = ("phi", "theta", "psi", "p", "q", "r", "p_dot", "q_dot",
                               "r_dot", "a_x", "a_y", "a_z")
#: Columns a flight log must hold (any order, no others).
CSV_COLUMNS: tuple[str, ...] = ("t_s", "phi_rad", "theta_rad", "psi_rad", "p_rad_s", "q_rad_s",
                                "r_rad_s", "fx_m_s2", "fy_m_s2", "fz_m_s2")

#: Bounds of the log columns: Z-Y-X Euler ranges (yaw wrapped to (-pi, pi] or [0, 2 pi)),
#: full scale of small-UAV IMUs (2000 deg/s, 16 g).
_CSV_BOUNDS: dict[str, tuple[float, str]] = {
    "phi_rad": (math.pi, "rad; degrees entered as radians?"),
    "theta_rad": (math.pi / 2, "rad; degrees entered as radians?"),
    "psi_rad": (2 * math.pi, "rad; degrees entered as radians?"),
    **{c: (35.0, "rad/s; degrees/s entered as rad/s?") for c in ("p_rad_s", "q_rad_s", "r_rad_s")},
    **{c: (16 * 9.80665, "m/s^2 (16 g); wrong unit?") for c in ("fx_m_s2", "fy_m_s2", "fz_m_s2")},
}
_MIN_ROWS = 10
#: A sample spacing above this multiple of the median spacing counts as a gap.
_GAP_FACTOR = 2.0
#: Low-pass cutoff of the filtered differentiation [Hz].
CUTOFF_HZ = 20.0
_FILTER_ORDER = 4

#: Synthetic flight, intensity 1 (see :func:`synthetic_flight`).
_ATT_RMS = {"phi": 0.050, "theta": 0.035, "psi": 0.035}  # [rad]
_ACC_RMS = (0.25, 0.25, 0.40)  # [m/s^2]
_ATT_BAND_HZ, _ATT_COMPONENTS = (0.05, 2.0), 24
_ACC_BAND_HZ, _ACC_COMPONENTS = (1.0, 60.0), 32
_YAW_DRIFT_MAX = 0.005  # [rad/s]


@dataclass(frozen=True, eq=False)
class BaseMotion:
    """Base motion sampled on a uniform time grid (read-only arrays, validated).

    Examples
    --------
    >>> bm = at_rest(duration=1.0, dt=1e-3)
    >>> bm.values.shape, bm.at(10).shape
    ((1001, 12), (12,))
    """

    t: NDArray[np.float64]
    """Time grid ``k dt``, starting at 0 [s], shape (N,)."""
    values: NDArray[np.float64]
    """Base signals in :data:`BASE_NAMES` order (units of MODEL.md), shape (N, 12)."""
    dt: float
    """Grid step [s]."""
    source: str
    """Where the motion comes from (``"rest"``, ``"synthetic(...)"``, ``"flight_csv:<path>"``)."""
    gaps: tuple[tuple[float, float], ...] = ()
    """Interpolated gaps of the source log, ``(t_before, t_after)`` in the log's time [s]."""
    t_offset: float = 0.0
    """Time in the source (e.g. the log's ``t_s``) at which ``t = 0`` [s]."""

    def __post_init__(self) -> None:
        t = np.array(self.t, dtype=np.float64)
        v = np.array(self.values, dtype=np.float64)
        dt = float(self.dt)
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"BaseMotion: dt must be a positive finite step [s], got {dt!r}")
        if t.ndim != 1 or t.size < 2:
            raise ValueError(f"BaseMotion: t must have shape (N,) with N >= 2, got {t.shape}")
        if v.shape != (t.size, len(BASE_NAMES)):
            raise ValueError(f"BaseMotion: values must have shape ({t.size}, 12), got {v.shape}")
        if not np.all(np.isfinite(t)) or abs(t[0]) > 1e-12 * dt or not np.allclose(
                np.diff(t), dt, rtol=1e-9, atol=1e-12):
            raise ValueError(f"BaseMotion: t must be the uniform grid k*dt from 0 (dt={dt})")
        if not np.all(np.isfinite(v)):
            k, j = np.argwhere(~np.isfinite(v))[0]
            raise ValueError(f"BaseMotion ({self.source}): non-finite {BASE_NAMES[j]} at t={t[k]}")
        if not isinstance(self.source, str) or not self.source:
            raise ValueError(f"BaseMotion: source must be a non-empty str, got {self.source!r}")
        gaps = tuple((float(a), float(b)) for a, b in self.gaps)
        if any(not a < b for a, b in gaps):
            raise ValueError(f"BaseMotion: each gap must be (start, end) with start < end: {gaps}")
        for arr in (t, v):
            arr.setflags(write=False)
        for name, val in (("t", t), ("values", v), ("dt", dt), ("gaps", gaps),
                          ("t_offset", float(self.t_offset))):
            object.__setattr__(self, name, val)

    def __len__(self) -> int:
        return int(self.t.size)

    @property
    def duration(self) -> float:
        """Last grid time [s]."""
        return float(self.t[-1])

    def at(self, k: int) -> NDArray[np.float64]:
        """Base vector of sample ``k`` (MODEL.md order), shape (12,)."""
        return self.values[k]

    def interp(self, time: float) -> NDArray[np.float64]:
        """Base vector (12,) at ``time`` in ``[0, duration]`` [s], linearly interpolated."""
        x = float(time) / self.dt
        if not -1e-9 <= x <= self.t.size - 1 + 1e-9:
            raise ValueError(f"BaseMotion: time {time} s outside [0, {self.duration}] s")
        i = min(max(int(math.floor(x)), 0), self.t.size - 2)
        w = min(max(x - i, 0.0), 1.0)
        return (1.0 - w) * self.values[i] + w * self.values[i + 1]

    def slice(self, duration: float, *, t0: float = 0.0) -> BaseMotion:
        """Part ``[t0, t0 + duration]`` [s] of this motion, re-based to start at ``t = 0``.

        ``t0`` must be a multiple of ``dt``; gaps outside the part are dropped.
        """
        k0 = round(t0 / self.dt)
        n = _n_samples(duration, self.dt, "slice duration")
        if t0 < 0 or abs(k0 * self.dt - t0) > 1e-9 * max(1.0, abs(t0)) or k0 + n > len(self):
            raise ValueError(f"BaseMotion.slice: [t0={t0}, t0+{duration}] s is not a grid-aligned "
                             f"part of [0, {self.duration}] s (dt={self.dt})")
        off = self.t_offset + k0 * self.dt
        end = off + (n - 1) * self.dt
        return BaseMotion(t=self.t[:n], values=self.values[k0:k0 + n], dt=self.dt,
                          source=self.source, t_offset=off,
                          gaps=tuple(g for g in self.gaps if g[1] > off and g[0] < end))

    def to_array(self) -> NDArray[np.float64]:
        """A writable copy of :attr:`values`, shape (N, 12)."""
        return np.array(self.values)


def _n_samples(duration: float, dt: float, what: str) -> int:
    if not (math.isfinite(duration) and math.isfinite(dt) and duration > 0 and dt > 0):
        raise ValueError(f"{what}: duration and dt must be positive [s], got {duration}, {dt}")
    return int(math.floor(duration / dt + 1e-9)) + 1


def at_rest(duration: float, dt: float) -> BaseMotion:
    """Base at rest and level: all 12 signals zero on ``[0, duration]`` [s] with step ``dt`` [s]."""
    n = _n_samples(duration, dt, "at_rest")
    return BaseMotion(t=dt * np.arange(n, dtype=np.float64), values=np.zeros((n, 12)), dt=dt,
                      source="rest")


def _draw_sines(rng: np.random.Generator, rms: float, band: tuple[float, float], n: int
                ) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """Angular frequencies [rad/s], phases [rad] and amplitude of ``n`` random-phase sines."""
    freq = band[0] * (band[1] / band[0]) ** ((np.arange(n) + rng.uniform(size=n)) / n)
    phase = rng.uniform(0.0, 2 * np.pi, size=n)
    return 2 * np.pi * freq, phase, rms * math.sqrt(2.0 / n)


#: Rows per phasor block of :func:`_grid_sines` (blocks start at multiples of it).
_PHASOR_BLOCK = 1000


def _grid_sines(k0: int, k1: int, dt: float, w: NDArray[np.float64],
                phase: NDArray[np.float64], amp: float, derivatives: bool = True
                ) -> tuple[NDArray[np.float64], ...]:
    """Value (and first and second derivative) of ``sum amp sin(w t + phase)`` at the grid
    times ``t = k dt``, ``k = k0 .. k1-1``.

    Sine and cosine come from phasors, ``exp(i (w t_b + phase)) exp(i w dt j)``, with the
    block start ``t_b`` at a multiple of :data:`_PHASOR_BLOCK` samples. Written in real
    numbers, a whole block's sums over the sines are one matrix product,
    ``[sin(w dt j), cos(w dt j)] @ M(t_b)`` with the steps' sines and cosines cached per
    frequency set: six times faster than one complex product per element and a sum (and 25x
    faster than ``sin`` and ``cos``), equal to them within 1e-15 of the amplitude up to
    t = 60 s (2e-13 at one hour, where ``sin(w t)`` itself loses digits to the size of
    ``w t``). Every block is computed whole, so a sample's value does not depend on the
    window it is asked in.
    """
    steps = _phasor_steps(dt, w.tobytes())
    cols = 3 if derivatives else 1
    sums = np.empty((k1 - k0, cols))
    m = np.empty((2 * w.size, cols))
    for kb in range(k0 - k0 % _PHASOR_BLOCK, k1, _PHASOR_BLOCK):
        arg = w * (dt * kb) + phase
        a, b = np.cos(arg), np.sin(arg)
        m[:w.size, 0], m[w.size:, 0] = a, b             # sum sin(w t + phase)
        if derivatives:
            m[:w.size, 1], m[w.size:, 1] = -b * w, a * w          # sum w cos(.)
            m[:w.size, 2], m[w.size:, 2] = a * w**2, b * w**2     # sum w^2 sin(.)
        lo, hi = max(k0, kb), min(k1, kb + _PHASOR_BLOCK)
        sums[lo - k0:hi - k0] = (steps @ m)[lo - kb:hi - kb]
    if not derivatives:
        return (amp * sums[:, 0],)
    return amp * sums[:, 0], amp * sums[:, 1], -amp * sums[:, 2]


@functools.lru_cache(maxsize=32)
def _phasor_steps(dt: float, w_bytes: bytes) -> NDArray[np.float64]:
    """``[sin(w dt j), cos(w dt j)]``, ``j = 0 .. _PHASOR_BLOCK - 1``, shape (block, 2 n_w)."""
    w = np.frombuffer(w_bytes, dtype=np.float64)
    arg = np.outer(dt * np.arange(_PHASOR_BLOCK, dtype=np.float64), w)
    steps = np.hstack([np.sin(arg), np.cos(arg)])
    steps.flags.writeable = False
    return steps


def _euler_body_rates(ang: NDArray[np.float64], d1: NDArray[np.float64],
                      d2: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Z-Y-X kinematics: body rates (N,3) and their time derivatives (N,3) from Euler angles."""
    sf, cf, st, ct = np.sin(ang[:, 0]), np.cos(ang[:, 0]), np.sin(ang[:, 1]), np.cos(ang[:, 1])
    fd, td, sd = d1.T
    fdd, tdd, sdd = d2.T
    p = fd - sd * st
    q = td * cf + sd * sf * ct
    r = -td * sf + sd * cf * ct
    p_dot = fdd - sdd * st - sd * ct * td
    q_dot = tdd * cf - td * sf * fd + sdd * sf * ct + sd * (cf * ct * fd - sf * st * td)
    r_dot = -tdd * sf - td * cf * fd + sdd * cf * ct - sd * (sf * ct * fd + cf * st * td)
    return np.stack([p, q, r], axis=1), np.stack([p_dot, q_dot, r_dot], axis=1)


def _check_synthetic(dt: float, seed: Any, intensity: Any) -> None:
    """Refuse a grid that cannot resolve the synthetic flight, a non-int seed, a bad intensity."""
    if dt >= 0.5 / _ACC_BAND_HZ[1]:
        raise ValueError(f"synthetic_flight: dt={dt} s does not resolve {_ACC_BAND_HZ[1]} Hz; "
                         f"expected dt < {0.5 / _ACC_BAND_HZ[1]} s")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or isinstance(
            intensity, bool) or not (math.isfinite(intensity) and intensity >= 0):
        raise ValueError(f"synthetic_flight: need an int seed and a finite intensity >= 0, got "
                         f"seed={seed!r}, intensity={intensity!r}")


def synthetic_flight(duration: float, dt: float, seed: int, intensity: float = 1.0) -> BaseMotion:
    """Seeded synthetic small-multirotor flight in light turbulence.

    Each Euler angle is a sum of 24 sines with random phases and frequencies log-uniformly
    spread (one per log bin, jittered) over 0.05-2 Hz, equal amplitudes (a 1/f spectrum); yaw
    adds a constant drift. The RMS values at ``intensity = 1`` are phi 0.050 rad (2.9 deg),
    theta 0.035 rad (2.0 deg), psi 0.035 rad plus a drift drawn uniformly in +-0.005 rad/s:
    about a third of the PX4 log's manoeuvre segment (phi 0.176, theta 0.088, psi 0.111 rad
    RMS), whose 99 % attitude band (< 2 Hz) sets the band. Body rates follow from the exact
    Z-Y-X kinematics, ``p = phi_dot - psi_dot sin(theta)``, ``q = theta_dot cos(phi) + psi_dot
    sin(phi) cos(theta)``, ``r = -theta_dot sin(phi) + psi_dot cos(phi) cos(theta)``, and the
    angular accelerations are their analytic derivatives; this gives p, q, r about 0.23, 0.16,
    0.16 rad/s RMS (peaks 0.5-0.8 rad/s) and p_dot, q_dot, r_dot 1.4-2.2 rad/s^2 RMS. The
    translational acceleration (in b, no gravity) is a sum of 32 sines over 1-60 Hz (log
    median 8-13 Hz, 90 % below 24-38 Hz) with RMS a_x = a_y = 0.25, a_z = 0.40 m/s^2 (peaks
    1.0-1.8 m/s^2): about 2/3 of the log segment's 0.28, 0.41, 0.62 m/s^2. The flight starts
    heading north; attitude and acceleration have zero mean.

    Parameters
    ----------
    duration, dt : float
        Length and grid step [s]: the grid is ``k dt``, ``k = 0 .. floor(duration/dt)``;
        ``dt < 1/120`` s resolves 60 Hz.
    seed : int
        Seed of ``np.random.default_rng``: the same seed gives the same motion.
    intensity : float
        Scale of all amplitudes and the drift [-], >= 0; 3 is about the log's manoeuvre level.

    Returns
    -------
    BaseMotion
    """
    n = _n_samples(duration, dt, "synthetic_flight")
    _check_synthetic(dt, seed, intensity)
    spec = SyntheticSpec.draw(seed, intensity)
    t = dt * np.arange(n, dtype=np.float64)
    return BaseMotion(t=t, values=spec.evaluate(0, n, dt), dt=dt, source=spec.source)


@dataclass(frozen=True, eq=False)
class SyntheticSpec:
    """The random draw behind :func:`synthetic_flight`: evaluate it at any times, in any windows.

    Built by :meth:`draw`; :meth:`evaluate` gives the same rows for a window of the grid as for
    the whole grid, so a long run can compute its base motion window by window.
    """

    source: str
    """``"synthetic(seed=..., intensity=...)"``."""
    att: tuple[tuple[NDArray[np.float64], NDArray[np.float64], float], ...]
    """Per Euler angle (phi, theta, psi): angular frequencies [rad/s], phases [rad], amplitude."""
    acc: tuple[tuple[NDArray[np.float64], NDArray[np.float64], float], ...]
    """Per acceleration axis (x, y, z): the same, amplitude in [m/s^2]."""
    drift: float
    """Yaw drift [rad/s]."""

    @classmethod
    def draw(cls, seed: int, intensity: float) -> SyntheticSpec:
        """Draw the flight for ``seed`` and ``intensity`` (see :func:`synthetic_flight`)."""
        rng = np.random.default_rng(seed)
        att = tuple(_draw_sines(rng, intensity * _ATT_RMS[name], _ATT_BAND_HZ, _ATT_COMPONENTS)
                    for name in ("phi", "theta", "psi"))
        drift = intensity * _YAW_DRIFT_MAX * rng.uniform(-1.0, 1.0)
        acc = tuple(_draw_sines(rng, intensity * rms, _ACC_BAND_HZ, _ACC_COMPONENTS)
                    for rms in _ACC_RMS)
        return cls(f"synthetic(seed={seed}, intensity={intensity})", att, acc, drift)

    def evaluate(self, k0: int, k1: int, dt: float) -> NDArray[np.float64]:
        """Base vectors at the grid times ``k dt``, ``k = k0 .. k1-1``, shape (k1 - k0, 12)
        (:data:`BASE_NAMES`)."""
        n = k1 - k0
        t = dt * np.arange(k0, k1, dtype=np.float64)
        ang, d1, d2 = (np.empty((n, 3)) for _ in range(3))
        for j, (w, phase, amp) in enumerate(self.att):
            ang[:, j], d1[:, j], d2[:, j] = _grid_sines(k0, k1, dt, w, phase, amp)
        ang[:, 2] += self.drift * t
        d1[:, 2] += self.drift
        acc = np.stack([_grid_sines(k0, k1, dt, w, phase, amp, False)[0]
                        for w, phase, amp in self.acc], axis=1)
        rates, rates_dot = _euler_body_rates(ang, d1, d2)
        return np.hstack([ang, rates, rates_dot, acc])


def filtered_derivative(x: NDArray[np.float64], dt: float, cutoff_hz: float
                        ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Zero-phase low-pass, then second-order central differences, along axis 0.

    The filter is a 4th-order Butterworth run forward and backward (``scipy.signal.sosfiltfilt``:
    no phase lag, gain 0.5 at ``cutoff_hz``, 8th-order roll-off) on the signal extended oddly by
    ``3 / cutoff_hz`` seconds at each end; ``np.gradient`` then differentiates (second order).
    Within about ``1 / cutoff_hz`` of the ends the derivative may be off by a few per cent.

    Parameters
    ----------
    x : NDArray[np.float64]
        Uniformly sampled signal(s), shape (N,) or (N, m).
    dt, cutoff_hz : float
        Sample step [s] and cutoff [Hz], below the Nyquist frequency ``0.5/dt``.

    Returns
    -------
    x_filt, x_dot : NDArray[np.float64]
        The filtered signal [unit of x] and its derivative [unit of x / s], shape of ``x``.
    """
    if not 0 < cutoff_hz < 0.5 / dt:
        raise ValueError(f"filtered_derivative: cutoff_hz={cutoff_hz} must lie in (0, {0.5 / dt})"
                         f" Hz for dt={dt} s")
    from scipy import signal  # imported here: scipy.signal costs a second at start-up

    sos = signal.butter(_FILTER_ORDER, cutoff_hz, fs=1.0 / dt, output="sos")
    short = 3 * (2 * len(sos) + 1)  # scipy's own minimum padding
    if x.shape[0] <= short:
        raise ValueError(f"filtered_derivative: {x.shape[0]} samples, need more than {short}")
    pad = min(x.shape[0] - 1, max(short, round(3.0 / (cutoff_hz * dt))))
    xf = signal.sosfiltfilt(sos, x, axis=0, padlen=pad)
    return xf, np.gradient(xf, dt, axis=0, edge_order=2)


def _read_log(path: Path) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Parse and validate a log: data (n, 10) in CSV_COLUMNS order and each row's line number."""
    with open(path, newline="", encoding="utf-8-sig") as fh:
        reader = csv.reader(fh)
        header = [h.strip() for h in next(reader, [])]
        missing = [c for c in CSV_COLUMNS if c not in header]
        extra = [f"{h!r} (column {j + 1})" for j, h in enumerate(header) if h not in CSV_COLUMNS]
        twice = [f"{h!r} (column {j + 1})" for j, h in enumerate(header) if h in header[:j]]
        problems = [f"{what} {cols}" for what, cols in (
            ("missing columns", missing), ("unexpected columns", extra),
            ("duplicate columns", twice)) if cols]
        if problems:
            raise check.ParameterError(f"{path}: line 1 (header): {'; '.join(problems)}; "
                                       f"expected exactly the columns {', '.join(CSV_COLUMNS)}")
        order = [header.index(c) for c in CSV_COLUMNS]
        rows, lines = [], []
        for row in reader:
            if not any(field.strip() for field in row):
                continue
            line = reader.line_num
            if len(row) != len(header):
                raise ValueError(f"{path}: line {line}: {len(row)} fields, expected {len(header)}")
            vals = []
            for j in order:
                try:
                    vals.append(float(row[j]))
                except ValueError:
                    raise ValueError(f"{path}: line {line}, column '{header[j]}': non-numeric "
                                     f"value {row[j]!r}") from None
            rows.append(vals)
            lines.append(line)
    if len(rows) < _MIN_ROWS:
        raise ValueError(f"{path}: {len(rows)} data rows, need at least {_MIN_ROWS}")
    data, line_no = np.array(rows), np.array(lines)
    if not np.all(np.isfinite(data)):
        i, j = np.argwhere(~np.isfinite(data))[0]
        raise ValueError(f"{path}: line {line_no[i]}, column '{CSV_COLUMNS[j]}': non-finite value "
                         f"{data[i, j]}")
    for j, col in enumerate(CSV_COLUMNS[1:], start=1):
        bound, unit = _CSV_BOUNDS[col]
        out = np.flatnonzero(np.abs(data[:, j]) > bound)
        if out.size:
            i = out[0]
            raise ValueError(f"{path}: line {line_no[i]}, column '{col}': value {data[i, j]} "
                             f"outside [-{bound:.4g}, {bound:.4g}] ({unit}); {out.size} such rows")
    bad_t = np.flatnonzero(np.diff(data[:, 0]) <= 0)
    if bad_t.size:
        i = bad_t[0]
        raise ValueError(f"{path}: line {line_no[i + 1]}, column 't_s': time "
                         f"{data[i + 1, 0]:.9g} s not after {data[i, 0]:.9g} s at line "
                         f"{line_no[i]} (must strictly increase)")
    return data, line_no


#: Allowed median |specific force| of a log, in units of g: a vehicle at rest or in flight
#: reads about 1 g; a log in g instead of m/s^2 reads 1/9.8 of that.
_GRAVITY_BAND = (0.5, 2.0)


def _check_gravity(f: NDArray[np.float64], g: float, path: Path) -> None:
    """The accelerometer columns by consistency: their median magnitude must be about ``g``."""
    if g == 0.0:
        return
    median = float(np.median(np.linalg.norm(f, axis=1)))
    lo, hi = _GRAVITY_BAND
    if lo * g <= median <= hi * g:
        return
    if abs(median - 1.0) < 0.5:
        likely = f"specific force in g instead of m/s^2 (multiply by {g:g})?"
    elif median < lo * g:
        likely = "gravity already removed (acceleration a instead of specific force f)?"
    else:
        likely = "a unit other than m/s^2?"
    raise check.ParameterError(
        f"{path}: columns 'fx_m_s2', 'fy_m_s2', 'fz_m_s2': median |f| = {median:.4g} m/s^2 over "
        f"{f.shape[0]} rows, outside [{lo * g:.4g}, {hi * g:.4g}] m/s^2 ({lo:g}-{hi:g} g; an "
        f"accelerometer at rest or in flight reads about g = {g:g}): {likely}")


def load_flight_csv(path: str | os.PathLike[str], dt: float, g: float, max_gap: float = 0.1, *,
                    start: float = 0.0, duration: float | None = None,
                    cutoff_hz: float = CUTOFF_HZ) -> BaseMotion:
    """Load an IMU flight log, check it, and resample it to the uniform grid ``dt``.

    The CSV has a header line and exactly these columns (any order): ``t_s`` time [s]
    (strictly increasing), ``phi_rad, theta_rad, psi_rad`` Z-Y-X Euler angles of b in NED
    [rad], ``p_rad_s, q_rad_s, r_rad_s`` gyroscope, body rates in b [rad/s], ``fx_m_s2,
    fy_m_s2, fz_m_s2`` accelerometer specific force in b [m/s^2] (about -g on z at rest).
    Bounds: abs(phi) <= pi, abs(theta) <= pi/2, abs(psi) <= 2 pi, abs(rate) <= 35 rad/s,
    abs(f) <= 16 g per axis; at least 10 rows; the median of ``|f|`` within 0.5-2 g (a log in
    g, or with gravity removed, is refused).

    Processing: yaw is unwrapped, then all columns are linearly interpolated to the grid
    ``t_s[0] + start + k dt``. Body rates pass the zero-phase 20 Hz low-pass of
    :func:`filtered_derivative` (removing 0.018-0.038 rad/s RMS from the log) and their central
    differences give p_dot, q_dot, r_dot; the filter runs over the whole log, so a window equals
    the same rows of a full load. The acceleration is ``a = f + R_ob^T [0, 0, g]`` with the
    interpolated attitude (MODEL.md). Gap policy: a spacing above twice the median spacing is a
    gap; a gap up to ``max_gap`` is interpolated and recorded in ``BaseMotion.gaps`` as
    ``(t_before, t_after)`` in ``t_s``; any spacing above ``max_gap`` is an error. Both apply to
    gaps that overlap the window.

    Parameters
    ----------
    path : str or os.PathLike
        The CSV file.
    dt : float
        Grid step [s], e.g. 1e-3; at most the log's spacing to avoid aliasing.
    g : float
        Gravity [m/s^2] (MODEL.md: 9.80665), passed by the caller.
    max_gap : float
        Longest sample spacing that is interpolated [s].
    start, duration : float
        Window start after the first sample and window length [s]; ``duration=None`` takes
        the log to its end.
    cutoff_hz : float
        Low-pass cutoff of the differentiation [Hz].

    Returns
    -------
    BaseMotion
        With ``source = "flight_csv:<path>"`` and ``t_offset = t_s[0] + start``.

    Raises
    ------
    ValueError
        Naming the file and line or column: bad columns, non-numeric or non-finite values, time
        not increasing, values out of bounds, too few rows, gaps over ``max_gap``, bad window.
    """
    path = Path(path)
    if not (math.isfinite(g) and g >= 0 and max_gap > 0 and start >= 0):
        raise ValueError(f"{path}: need g >= 0 [m/s^2], max_gap > 0 [s], start >= 0 [s]; got "
                         f"g={g}, max_gap={max_gap}, start={start}")
    data, line_no = _read_log(path)
    _check_gravity(data[:, 7:10], g, path)
    ts = data[:, 0]
    span = ts[-1] - ts[0]
    if duration is None:
        duration = span - start
    n = _n_samples(duration, dt, f"{path}: window")
    if start + (n - 1) * dt > span + 1e-9:
        raise ValueError(f"{path}: window start={start} s + duration={duration} s exceeds the "
                         f"log's {span:.6g} s")
    t_win0, t_win1 = ts[0] + start, ts[0] + start + (n - 1) * dt
    step = np.diff(ts)
    in_win = (ts[1:] > t_win0) & (ts[:-1] < t_win1)
    too_long = np.flatnonzero(in_win & (step > max_gap))
    if too_long.size:
        listed = "; ".join(f"line {line_no[i + 1]} (t_s {ts[i]:.6f} -> {ts[i + 1]:.6f} s, "
                           f"{1e3 * step[i]:.1f} ms)" for i in too_long[:10])
        raise ValueError(f"{path}: {too_long.size} sample gap(s) longer than max_gap={max_gap} s: "
                         f"{listed}")
    is_gap = in_win & (step > _GAP_FACTOR * np.median(step))
    gaps = tuple((float(ts[i]), float(ts[i + 1])) for i in np.flatnonzero(is_gap))

    k_min = -int(math.floor(start / dt + 1e-9))
    k_max = int(math.floor((span - start) / dt + 1e-9))
    grid = np.clip(t_win0 + dt * np.arange(k_min, k_max + 1), ts[0], ts[-1])
    cols = data[:, 1:].copy()
    cols[:, 2] = np.unwrap(cols[:, 2])
    u = np.stack([np.interp(grid, ts, cols[:, j]) for j in range(cols.shape[1])], axis=1)
    rates, rates_dot = filtered_derivative(u[:, 3:6], dt, cutoff_hz)
    sf, cf, st, ct = np.sin(u[:, 0]), np.cos(u[:, 0]), np.sin(u[:, 1]), np.cos(u[:, 1])
    g_b = g * np.stack([-st, sf * ct, cf * ct], axis=1)  # R_ob^T [0, 0, g]
    values = np.hstack([u[:, 0:3], rates, rates_dot, u[:, 6:9] + g_b])[-k_min:-k_min + n]
    return BaseMotion(t=dt * np.arange(n, dtype=np.float64), values=values, dt=dt,
                      source=f"flight_csv:{path}", gaps=gaps, t_offset=float(t_win0))


_CONFIG_KEYS: dict[str, tuple[str, ...]] = {
    "rest": ("kind",), "synthetic": ("kind", "seed", "intensity"),
    "flight_csv": ("kind", "path", "start_s", "max_gap_s")}
#: Optional keys per kind.
_OPTIONAL_KEYS: dict[str, tuple[str, ...]] = {"flight_csv": ("repeat",)}
#: How a flight log shorter than the run is extended (:func:`repeat_motion`).
REPEAT_MODES: tuple[str, ...] = ("none", "loop", "mirror")
#: Rows evaluated at a time by :meth:`BaseMotionStream.window` (bounds its temporaries).
_WINDOW_BLOCK = 20_000


@dataclass(frozen=True, eq=False)
class BaseMotionStream:
    """Base motion of any length, evaluated window by window on its grid ``k dt``.

    A one-hour run at 1 ms has 3.6 million samples (346 MB of base vectors); a stream computes
    only the rows a chunk of the run needs. :meth:`motion` materialises the whole grid as a
    :class:`BaseMotion` (the same rows) for short runs and analysis.
    """

    dt: float
    """Grid step [s]."""
    n: int
    """Number of samples ``k = 0 .. n-1``."""
    source: str
    """As :attr:`BaseMotion.source`."""
    rows: Callable[[int, int], NDArray[np.float64]]
    """``rows(k0, k1)``: the base vectors of samples ``k0 .. k1-1``, shape (k1-k0, 12)."""
    gaps: tuple[tuple[float, float], ...] = ()
    """Interpolated gaps of the source log (:attr:`BaseMotion.gaps`)."""
    t_offset: float = 0.0
    """Time in the source at which ``t = 0`` [s]."""

    def window(self, k0: int, k1: int) -> NDArray[np.float64]:
        """Base vectors of samples ``k0 .. k1-1``, shape (k1 - k0, 12)."""
        if not 0 <= k0 <= k1 <= self.n:
            raise ValueError(f"BaseMotionStream ({self.source}): window [{k0}, {k1}) outside "
                             f"[0, {self.n})")
        if k1 - k0 <= _WINDOW_BLOCK:
            return self.rows(k0, k1)
        return np.vstack([self.rows(a, min(a + _WINDOW_BLOCK, k1))
                          for a in range(k0, k1, _WINDOW_BLOCK)])

    def motion(self) -> BaseMotion:
        """The whole stream as a :class:`BaseMotion`."""
        return BaseMotion(t=self.dt * np.arange(self.n, dtype=np.float64),
                          values=self.window(0, self.n), dt=self.dt, source=self.source,
                          gaps=self.gaps, t_offset=self.t_offset)

    @classmethod
    def of(cls, motion: BaseMotion) -> BaseMotionStream:
        """A stream over an already sampled motion."""
        return cls(motion.dt, len(motion), motion.source, lambda a, b: motion.values[a:b],
                   motion.gaps, motion.t_offset)


def repeat_motion(motion: BaseMotion, n: int, mode: str) -> BaseMotionStream:
    """Extend a motion to ``n`` samples by looping or mirroring it.

    ``"loop"`` plays the log again from its start after its last sample (the attitude jumps
    at each seam unless the log ends where it starts). ``"mirror"`` plays it forward, then
    backward in time, then forward, ...: the reversed passes are the same motion run backward,
    so angles and accelerations are continuous at the seams and keep their values, the body
    rates change sign (``omega(-t) = -omega``), and the angular accelerations keep theirs
    (a second derivative is even under time reversal): a physically consistent motion. The
    last sample of a pass is shared with the next (period ``2 (N - 1)`` samples).
    ``"none"`` requires ``n <= len(motion)``.

    Parameters
    ----------
    motion : BaseMotion
        The motion to repeat (N samples).
    n : int
        Samples wanted.
    mode : {"none", "loop", "mirror"}
        How to extend it.

    Returns
    -------
    BaseMotionStream
    """
    if mode not in REPEAT_MODES:
        raise ValueError(f"repeat_motion: mode {mode!r}; allowed: {list(REPEAT_MODES)}")
    size = len(motion)
    if mode == "none":
        if n > size:
            raise ValueError(f"{motion.source}: covers {motion.duration:.6g} s, {n} samples "
                             f"need {(n - 1) * motion.dt:.6g} s; set repeat = \"loop\" or "
                             f"\"mirror\" to extend it")
        return BaseMotionStream(motion.dt, n, motion.source, lambda a, b: motion.values[a:b],
                                motion.gaps, motion.t_offset)
    values = motion.values
    sign = np.ones(len(BASE_NAMES))
    sign[3:6] = -1.0                                    # body rates flip under time reversal

    def rows(a: int, b: int) -> NDArray[np.float64]:
        k = np.arange(a, b)
        if mode == "loop":
            return values[k % size]
        period = 2 * (size - 1)
        j = k % period
        back = j >= size
        out = values[np.where(back, period - j, j)]
        out[back] *= sign
        return out

    return BaseMotionStream(motion.dt, n, f"{motion.source} ({mode}, {n} samples)", rows,
                            motion.gaps, motion.t_offset)


def base_motion_from_config(cfg: Mapping[str, Any], dt: float, duration: float, g: float,
                            source: str, base_dir: str | os.PathLike[str] | None = None
                            ) -> BaseMotion:
    """Build a base motion from a scenario's TOML table; every key is required, none unknown.

    Tables (one per kind)::

        {kind = "rest"}
        {kind = "synthetic", seed = 1, intensity = 1.0}      # see synthetic_flight
        {kind = "flight_csv", path = "logs/f.csv", start_s = 0.0, max_gap_s = 0.1}

    ``flight_csv`` takes an optional ``repeat = "none" | "loop" | "mirror"`` (absent: "none",
    a log shorter than the run is an error) to extend a short log to the run's length
    (:func:`repeat_motion`).

    Parameters
    ----------
    cfg : Mapping
        The table.
    dt, duration : float
        Scenario grid step and length [s].
    g : float
        Gravity [m/s^2], for the specific-force conversion.
    source : str
        Where the table is, used in errors: ``"<file>: <section>"``
        (``"example1.toml: base_motion"``); fields are named ``source.field``.
    base_dir : str, os.PathLike or None
        Directory that relative ``path`` values are resolved against (the scenario file's).

    Returns
    -------
    BaseMotion

    Raises
    ------
    ParameterError
        For an unknown kind, missing or unknown keys, or a bad value, naming source and field.
    """
    return base_stream_from_config(cfg, dt, duration, g, source, base_dir).motion()


def base_stream_from_config(cfg: Mapping[str, Any], dt: float, duration: float, g: float,
                            source: str, base_dir: str | os.PathLike[str] | None = None
                            ) -> BaseMotionStream:
    """As :func:`base_motion_from_config`, as a :class:`BaseMotionStream` of ``duration``.

    Nothing is sampled beyond the flight log itself: synthetic and rest motions are computed
    window by window, so a run of any length costs memory only for the windows it asks for.
    """
    kind = check.choice(cfg.get("kind"), f"{source}.kind", _CONFIG_KEYS)
    check.require_keys(cfg, _CONFIG_KEYS[kind], f"{source} (kind {kind!r})",
                       optional=_OPTIONAL_KEYS.get(kind, ()))
    n = _n_samples(duration, dt, source)
    if kind == "rest":
        return BaseMotionStream(dt, n, "rest", lambda a, b: np.zeros((b - a, len(BASE_NAMES))))
    if kind == "synthetic":
        seed = check.integer(cfg["seed"], f"{source}.seed")
        intensity = check.number(cfg["intensity"], f"{source}.intensity", 0.0)
        _check_synthetic(dt, seed, intensity)
        spec = SyntheticSpec.draw(seed, intensity)
        return BaseMotionStream(dt, n, spec.source,
                                lambda a, b: spec.evaluate(a, b, dt))
    raw = check.string(cfg["path"], f"{source}.path")
    max_gap = check.number(cfg["max_gap_s"], f"{source}.max_gap_s", 0.0, lo_open=True, unit="s")
    start = check.number(cfg["start_s"], f"{source}.start_s", 0.0, unit="s")
    if not Path(raw).is_absolute() and base_dir is None:
        raise check.ParameterError(f"{source}.path = {raw!r}: a relative path needs base_dir "
                                   "(the scenario file's directory)")
    path = Path(raw) if base_dir is None else Path(base_dir) / raw  # an absolute raw wins
    if not path.is_file():
        raise check.ParameterError(f"{source}.path = {raw!r}: no such file {str(path)!r}")
    repeat = check.choice(cfg.get("repeat", "none"), f"{source}.repeat", REPEAT_MODES)
    if repeat == "none":
        return BaseMotionStream.of(load_flight_csv(path, dt, g, max_gap, start=start,
                                                   duration=duration))
    return repeat_motion(load_flight_csv(path, dt, g, max_gap, start=start), n, repeat)
