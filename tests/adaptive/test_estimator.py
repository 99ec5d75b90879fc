"""Kinematic Kalman estimator: filterpy twin, Riccati gains, polynomial convergence, smoother."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from adaptive.estimator import EstimatorConfig, KinematicEstimator, filterpy_filter
from adaptive.hardware import load_hardware

DT = 1e-3


@pytest.fixture(scope="module")
def encoder():
    return load_hardware("paper_hardware").encoder


@pytest.fixture(scope="module", params=["constant_acceleration", "constant_jerk"])
def estimator(request, encoder):
    return KinematicEstimator(EstimatorConfig.from_encoder(encoder, DT, request.param, 40.0))


def test_noise_model_from_encoder(encoder):
    """R = res^2 / 12 + noise_std^2 with res = 2 pi / counts."""
    cfg = EstimatorConfig.from_encoder(encoder, DT, "constant_acceleration", 40.0)
    res = 2 * np.pi / 524288
    assert cfg.measurement_var == pytest.approx(res**2 / 12 + encoder.noise_std**2, rel=1e-12)
    assert cfg.process_psd == pytest.approx((2 * np.pi * 40.0) ** 6 * cfg.measurement_var * DT)


def test_bad_config_is_refused(encoder):
    with pytest.raises(ValueError, match="allowed"):
        EstimatorConfig.from_encoder(encoder, DT, "constant_velocity", 40.0)
    with pytest.raises(ValueError, match="quarter of the sampling rate"):
        EstimatorConfig.from_encoder(encoder, DT, "constant_acceleration", 400.0)
    with pytest.raises(ValueError, match="bandwidth_hz"):
        EstimatorConfig.from_dict({"model": "constant_acceleration", "bandwidth_hz": "fast"},
                                  encoder, DT, "controllers.toml [nn_adrc]")


def test_compiled_discrete_filter_equals_filterpy(estimator, rng):
    """The CasADi fixed-gain step (rolled out by mapaccum, as in the loop) equals filterpy's
    KalmanFilter predict/update from the steady-state covariance, sample by sample (filterpy
    iterates its covariance, which stays at the Riccati solution to ~1e-7 relative; the
    acceleration amplifies that, hence rtol 1e-5)."""
    n, N = estimator.n, 400
    t = np.arange(N) * DT
    y = np.column_stack([0.05 * np.sin(2 * np.pi * 1.3 * t), 0.03 * np.cos(2 * np.pi * 0.7 * t)])
    y = y + rng.normal(0, 2e-5, y.shape)
    xe, yk = ca.SX.sym("xe", 2 * n), ca.SX.sym("y", 2)
    step = ca.Function("kf", [xe, yk], [estimator.update(xe, yk)])
    x0 = estimator.initial_state(y[0])
    xs = np.asarray(step.mapaccum("kf_roll", N)(x0, y.T)).T          # (N, 2n)
    for j in range(2):
        kf = filterpy_filter(estimator.config, x0[j * n:(j + 1) * n])
        ref = []
        for k in range(N):
            kf.predict()
            kf.update(y[k, j])
            ref.append(kf.x.ravel().copy())
        np.testing.assert_allclose(xs[:, j * n:(j + 1) * n], np.array(ref), rtol=1e-5,
                                   atol=1e-9)
    np.testing.assert_allclose(estimator.filter(y).reshape(N, -1), xs, rtol=1e-10, atol=1e-12)


def test_continuous_gain_gives_butterworth_poles(estimator):
    """For an integrator chain with white input, the Kalman-Bucy poles are the Butterworth
    pattern of radius (q / R_c)^(1/2n) = omega_0 (an independent closed form)."""
    n = estimator.n
    w0 = 2 * np.pi * estimator.config.bandwidth_hz
    poles = np.linalg.eigvals(estimator.A - np.outer(estimator.L, np.eye(n)[0]))
    k = np.arange(n)
    butter = w0 * np.exp(1j * np.pi * (2 * k + n + 1) / (2 * n))
    # the Riccati solver works at q / R_c ~ 1e15, which leaves ~1e-4 relative
    np.testing.assert_allclose(np.sort_complex(poles), np.sort_complex(butter), rtol=1e-3)


def test_continuous_gain_is_python_controls_lqe(estimator):
    """The twin: ct.lqe for the same chain, process and measurement noise densities."""
    import control as ct

    n, cfg = estimator.n, estimator.config
    G = np.zeros((n, 1))
    G[-1, 0] = 1.0
    L, _, _ = ct.lqe(estimator.A, G, np.eye(n)[:1], np.array([[cfg.process_psd]]),
                     np.array([[cfg.measurement_var * cfg.dt]]))
    np.testing.assert_allclose(estimator.L, np.asarray(L).ravel(), rtol=1e-10)


@pytest.mark.parametrize("mode", ["discrete", "continuous"])
def test_estimates_converge_to_a_polynomial(encoder, mode):
    """A quadratic is in the constant-acceleration model's null space of error: after the
    transient both twins give its angle, rate and acceleration to rounding."""
    est = KinematicEstimator(EstimatorConfig.from_encoder(encoder, DT, "constant_acceleration",
                                                          40.0))
    N = 600
    t = np.arange(N + 1) * DT
    c0, c1, c2 = np.array([0.01, -0.02]), np.array([0.3, 0.1]), np.array([2.0, -1.5])
    r = c0 + c1 * t[:, None] + c2 * t[:, None] ** 2
    rd, rdd = c1 + 2 * c2 * t[:, None], np.broadcast_to(2 * c2, r.shape)
    xe = ca.SX.sym("xe", 6)
    if mode == "discrete":
        x = est.filter(r)
        got = x[-1]
    else:  # RK4 of x' = A x + L (y(t) - x0) with the exact y(t) at the stages
        tt = ca.SX.sym("t")
        y_t = ca.DM(c0) + ca.DM(c1) * tt + ca.DM(c2) * tt**2
        f = ca.Function("f", [xe, tt], [est.rhs(xe, y_t)])
        x = est.initial_state(r[0])
        for k in range(N):
            tk = t[k]
            k1 = np.asarray(f(x, tk)).ravel()
            k2 = np.asarray(f(x + DT / 2 * k1, tk + DT / 2)).ravel()
            k3 = np.asarray(f(x + DT / 2 * k2, tk + DT / 2)).ravel()
            k4 = np.asarray(f(x + DT * k3, tk + DT)).ravel()
            x = x + DT / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        got = x.reshape(2, 3)
        r, rd = r[1:], rd[1:]                 # the continuous state is at t_N
    np.testing.assert_allclose(got[:, 0], r[-1], atol=1e-9)
    np.testing.assert_allclose(got[:, 1], rd[-1], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(got[:, 2], rdd[-1], rtol=1e-4, atol=1e-4)


def test_smoother_removes_the_filter_lag(encoder, rng):
    """On a 2 Hz sine measured through a 19-bit encoder the RTS smoother's acceleration error
    is a fraction of the causal filter's (which lags)."""
    est = KinematicEstimator(EstimatorConfig.from_encoder(encoder, DT, "constant_acceleration",
                                                          40.0))
    t = np.arange(3000) * DT
    w = 2 * np.pi * 2.0
    q = 0.1 * np.sin(w * t)
    res = encoder.resolution
    y = np.column_stack([np.floor(q / res + 0.5) * res] * 2)
    acc = -0.1 * w**2 * np.sin(w * t)
    keep = t > 0.5
    err_f = np.sqrt(np.mean((est.filter(y)[keep, 0, 2] - acc[keep]) ** 2))
    err_s = np.sqrt(np.mean((est.smooth(y)[keep, 0, 2] - acc[keep]) ** 2))
    assert err_s < 0.2 * err_f
    assert err_s < 0.05 * np.sqrt(np.mean(acc**2))


def test_estimates_read_each_axis_of_either_model(estimator):
    """A polynomial of degree n - 1 (a cubic for the constant-jerk model) lies in the model's
    null space of error: after the transient the compiled step and ``estimates`` (what the
    assisted controllers read) give each axis's own angle, rate and acceleration, the two axes
    made different so that reading the elevation's states at the wrong offset shows."""
    n, N = estimator.n, 600
    t = np.arange(N) * DT
    coef = np.array([[0.01, 0.3, 2.0, 4.0], [-0.02, -0.1, -1.5, -3.0]])[:, :n]   # per axis
    powers = np.arange(n)
    r = (coef[:, None, :] * t[None, :, None] ** powers).sum(-1).T               # (N, 2)
    rd = (coef[:, None, 1:] * powers[1:] * t[None, :, None] ** (powers[1:] - 1)).sum(-1).T
    rdd = (coef[:, None, 2:] * (powers[2:] * (powers[2:] - 1))
           * t[None, :, None] ** (powers[2:] - 2)).sum(-1).T
    xe, yk = ca.SX.sym("xe", 2 * n), ca.SX.sym("y", 2)
    step = ca.Function("kf", [xe, yk], [estimator.update(xe, yk)])
    xs = np.asarray(step.mapaccum("kf_roll", N)(estimator.initial_state(r[0]), r.T))
    read = ca.Function("est", [xe], list(estimator.estimates(xe)))
    got = [np.asarray(v).ravel() for v in read(xs[:, -1])]
    np.testing.assert_allclose(got[0], r[-1], rtol=0, atol=1e-9)
    np.testing.assert_allclose(got[1], rd[-1], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(got[2], rdd[-1], rtol=1e-4, atol=1e-4)
    assert abs(rdd[-1, 0] - rdd[-1, 1]) > 1.0
