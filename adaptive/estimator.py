"""Encoder-based estimation of angle, rate and acceleration: a kinematic Kalman filter per axis.

A real gimbal measures its angles (encoders), not its accelerations, so everything that needs
``r_dot`` and ``r_ddot`` (the NN compensator's inputs, its training targets, the second CTM of
CTM-ADRC) reads them from this estimator, never from the simulator's truth.

Model, per axis (the same for both): a chain of ``n`` integrators driven by white noise,

* ``constant_acceleration`` (n = 3): ``x = [r, r_dot, r_ddot]``, white jerk;
* ``constant_jerk`` (n = 4): ``x = [r, r_dot, r_ddot, r_dddot]``, white snap;

measured ``y = r + v``. Noise model (:meth:`EstimatorConfig.from_encoder`): the measurement
variance is the encoder's quantisation variance ``res^2 / 12`` plus its white-noise variance
``noise_std^2``; the process noise is the spectral density ``q`` [rad^2 s^(1 - 2n)] of the
white input, set by the chosen bandwidth ``omega_0 = (q / (R dt))^(1 / (2n))``, the
frequency at which the filter trusts the model and the encoder equally.

Two twins of one design:

``discrete``
    filterpy's :class:`~filterpy.kalman.KalmanFilter` with ``F = expm(A dt)``, ``H = [1 0 ..]``,
    ``Q = Q_continuous_white_noise(n, dt, q)`` (the exact discretisation of the white input)
    and ``R``; its steady-state gain ``K`` (from the discrete Riccati equation, checked against
    filterpy's iteration) runs as the fixed-gain filter
    ``x_k = F x_{k-1} + K (y_k - H F x_{k-1})`` inside the compiled loop.
``continuous``
    ``x' = A x + L (y - C x)`` with ``L`` from the continuous Riccati equation (python-control's
    ``ct.lqe`` design, tested equal) for the same ``q`` and the measurement noise density
    ``R dt`` (white noise of variance ``R`` sampled at ``dt``), integrated by the loop's RK4
    with the plant.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from codegen.validation import require_keys

from .hardware import EncoderParams

if TYPE_CHECKING:
    from filterpy.kalman import KalmanFilter

__all__ = ["ESTIMATOR_MODELS", "EstimatorConfig", "KinematicEstimator", "filterpy_filter"]

#: Model name -> number of states per axis.
ESTIMATOR_MODELS = {"constant_acceleration": 3, "constant_jerk": 4}


@dataclass(frozen=True)
class EstimatorConfig:
    """Design of the per-axis kinematic Kalman filter."""

    model: str
    """``"constant_acceleration"`` or ``"constant_jerk"`` (:data:`ESTIMATOR_MODELS`)."""
    dt: float
    """Sampling step of the encoders [s]."""
    measurement_var: float
    """Variance of one encoder sample ``R`` [rad^2] (quantisation + white noise)."""
    bandwidth_hz: float
    """Filter bandwidth ``omega_0 / 2 pi`` [Hz]; sets the process noise density ``q``."""

    def __post_init__(self) -> None:
        if self.model not in ESTIMATOR_MODELS:
            raise ValueError(f"estimator model = {self.model!r}; allowed: "
                             f"{sorted(ESTIMATOR_MODELS)}")
        for name in ("dt", "measurement_var", "bandwidth_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"estimator {name} = {value!r} must be a finite number > 0")
        if self.bandwidth_hz * self.dt > 0.25:
            raise ValueError(f"estimator bandwidth_hz = {self.bandwidth_hz:g} Hz is above a "
                             f"quarter of the sampling rate {1 / self.dt:g} Hz")

    @classmethod
    def from_encoder(cls, encoder: EncoderParams, dt: float, model: str,
                     bandwidth_hz: float) -> EstimatorConfig:
        """Measurement variance from the encoder: ``res^2 / 12 + noise_std^2`` [rad^2]."""
        var = encoder.resolution ** 2 / 12.0 + encoder.noise_std ** 2
        return cls(model=model, dt=dt, measurement_var=var, bandwidth_hz=bandwidth_hz)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], encoder: EncoderParams, dt: float,
                  source: str) -> EstimatorConfig:
        """Read ``{model, bandwidth_hz}`` (the noise comes from ``encoder``)."""
        require_keys(d, {"model", "bandwidth_hz"}, source)
        bw = d["bandwidth_hz"]
        if isinstance(bw, bool) or not isinstance(bw, int | float):
            raise ValueError(f"{source}: bandwidth_hz = {bw!r} must be a number [Hz]")
        try:
            return cls.from_encoder(encoder, dt, str(d["model"]), float(bw))
        except ValueError as exc:
            raise ValueError(f"{source}: {exc}") from None

    @property
    def n(self) -> int:
        """States per axis."""
        return ESTIMATOR_MODELS[self.model]

    @property
    def process_psd(self) -> float:
        """Spectral density ``q`` of the white input [rad^2 s^(1 - 2n)]."""
        w0 = 2 * np.pi * self.bandwidth_hz
        return float(w0 ** (2 * self.n) * self.measurement_var * self.dt)

    def to_dict(self) -> dict[str, Any]:
        """Plain data (for metadata and cache keys)."""
        return {"model": self.model, "dt": self.dt, "measurement_var": self.measurement_var,
                "bandwidth_hz": self.bandwidth_hz}


def _chain(n: int) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Integrator chain ``A`` (n x n), noise input ``G`` (n x 1) and output ``C`` (1 x n)."""
    A = np.eye(n, k=1)
    G = np.zeros((n, 1))
    G[-1, 0] = 1.0
    C = np.zeros((1, n))
    C[0, 0] = 1.0
    return A, G, C


def filterpy_filter(config: EstimatorConfig, x0: NDArray[np.float64] | None = None
                    ) -> KalmanFilter:
    """The discrete design as a filterpy :class:`KalmanFilter` (one axis).

    ``P`` starts at the steady-state posterior covariance, so that ``predict`` gives the
    steady-state prior and the gain is constant from the first step: the compiled fixed-gain
    filter's. :attr:`KinematicEstimator.P_prior` holds the prior.
    """
    # imported here: filterpy and scipy.linalg cost a second that reading a scenario need not pay
    import scipy.linalg
    from filterpy.common import Q_continuous_white_noise
    from filterpy.kalman import KalmanFilter

    n = config.n
    A, _, C = _chain(n)
    kf = KalmanFilter(dim_x=n, dim_z=1)
    kf.F = scipy.linalg.expm(A * config.dt)
    kf.H = C.copy()
    kf.Q = Q_continuous_white_noise(dim=n, dt=config.dt, spectral_density=config.process_psd)
    kf.R = np.array([[config.measurement_var]])
    P_prior = scipy.linalg.solve_discrete_are(kf.F.T, kf.H.T, kf.Q, kf.R)
    K = P_prior @ kf.H.T / (kf.H @ P_prior @ kf.H.T + kf.R)[0, 0]
    kf.P = (np.eye(n) - K @ kf.H) @ P_prior
    kf.x = np.zeros((n, 1)) if x0 is None else np.asarray(x0, dtype=float).reshape(n, 1)
    return kf


class KinematicEstimator:
    """Per-axis Kalman filter of ``r, r_dot, r_ddot`` from the encoder angles (both axes).

    Parameters
    ----------
    config : EstimatorConfig
        Model, noise and bandwidth.

    Attributes
    ----------
    F, K : ndarray
        Discrete transition matrix and steady-state (posterior) gain, shape (n, n), (n,).
    P_prior : ndarray
        Steady-state prior covariance (the discrete Riccati equation's solution).
    A, L : ndarray
        Continuous system matrix and Kalman-Bucy gain, shape (n, n), (n,).

    Notes
    -----
    State layout in a controller's state vector: ``[x_azimuth (n), x_elevation (n)]``.
    """

    def __init__(self, config: EstimatorConfig) -> None:
        import scipy.linalg  # imported here: a quarter second that reading a scenario need not pay

        self.config = config
        n = config.n
        kf = filterpy_filter(config)
        P_post = kf.P
        P_prior = kf.F @ P_post @ kf.F.T + kf.Q
        S = float((kf.H @ P_prior @ kf.H.T + kf.R)[0, 0])
        self.F: NDArray[np.float64] = kf.F
        self.K: NDArray[np.float64] = (P_prior @ kf.H.T / S).ravel()
        self.P_prior: NDArray[np.float64] = P_prior
        # steady-state Rauch-Tung-Striebel gain, for offline (non-causal) smoothing
        self.C_rts: NDArray[np.float64] = P_post @ kf.F.T @ np.linalg.inv(P_prior)
        A, G, C = _chain(n)
        # ct.lqe's design, by the CARE solver it uses without slycot: python-control imports
        # matplotlib, a second for a run that draws in another process
        Qc, Rc = np.array([[config.process_psd]]), np.array([[config.measurement_var * config.dt]])
        X = scipy.linalg.solve_continuous_are(A.T, C.T, G @ Qc @ G.T, Rc)
        L = np.linalg.solve(Rc, C @ X).T
        self.A: NDArray[np.float64] = A
        self.L: NDArray[np.float64] = np.asarray(L, dtype=float).ravel()
        self.n = n
        self.state_names: tuple[str, ...] = tuple(
            f"kf{k}_{ax}" for ax in "ae" for k in range(n))

    def initial_state(self, y0: NDArray[np.float64]) -> NDArray[np.float64]:
        """At the first measurement, at rest."""
        x = np.zeros(2 * self.n)
        x[0], x[self.n] = y0[0], y0[1]
        return x

    def estimates(self, xe: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
        """``(r, r_dot, r_ddot)`` of both axes, each shape (2,), from the filter state."""
        n = self.n
        return (ca.vertcat(xe[0], xe[n]), ca.vertcat(xe[1], xe[n + 1]),
                ca.vertcat(xe[2], xe[n + 2]))

    def update(self, xe: ca.SX, y: ca.SX) -> ca.SX:
        """Discrete fixed-gain step: posterior at ``k`` from the posterior at ``k-1`` and
        the encoder sample ``y_k`` (both axes)."""
        F, K, n = ca.DM(self.F), ca.DM(self.K), self.n
        parts = []
        for j in range(2):
            prior = F @ xe[j * n:(j + 1) * n]
            parts.append(prior + K * (y[j] - prior[0]))
        return ca.vertcat(*parts)

    def rhs(self, xe: ca.SX, y: ca.SX) -> ca.SX:
        """Continuous twin: ``x' = A x + L (y - x_0)`` per axis."""
        A, L, n = ca.DM(self.A), ca.DM(self.L), self.n
        parts = []
        for j in range(2):
            x = xe[j * n:(j + 1) * n]
            parts.append(A @ x + L * (y[j] - x[0]))
        return ca.vertcat(*parts)

    def filter(self, y: NDArray[np.float64]) -> NDArray[np.float64]:
        """Run the discrete fixed-gain filter over samples ``y`` (N, 2) [rad] in numpy.

        Returns the posterior estimates, shape (N, 2, n): ``[..., 0]`` angle [rad],
        ``[..., 1]`` rate [rad/s], ``[..., 2]`` acceleration [rad/s^2].
        """
        y = np.asarray(y, dtype=float)
        out = np.empty((y.shape[0], 2, self.n))
        x = np.zeros((2, self.n))
        x[:, 0] = y[0]
        for k in range(y.shape[0]):
            prior = x @ self.F.T
            x = prior + np.outer(y[k] - prior[:, 0], self.K)
            out[k] = x
        return out

    def smooth(self, y: NDArray[np.float64]) -> NDArray[np.float64]:
        """Steady-state Rauch-Tung-Striebel smoother over samples ``y`` (N, 2) [rad].

        Offline only (it uses the future): ``x_s[k] = x_f[k] + C (x_s[k+1] - F x_f[k])`` with
        ``C = P F^T P_prior^-1``. Returns the smoothed estimates like :meth:`filter`.
        """
        xf = self.filter(y)
        xs = xf.copy()
        for k in range(len(y) - 2, -1, -1):
            xs[k] = xf[k] + (xs[k + 1] - xf[k] @ self.F.T) @ self.C_rts.T
        return xs
