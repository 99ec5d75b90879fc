"""IMU model: seeded noise of the stated size and bandwidth; only the controller sees it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from adaptive.imu import ImuModel
from scenarios import load_scenario
from scenarios.runner import make_controller, setup_scenario

SPEC = {"gyro_noise_std_deg_s": 0.07, "accel_noise_std_m_s2": 0.015,
        "attitude_noise_std_deg": 0.05, "bandwidth_hz": 100.0, "seed": 11}
DT = 1e-3


def test_error_statistics_match_the_stated_noise_and_filter():
    """On a base at rest the error is the noise itself: attitude white with its std; rates and
    accelerations white noise through the first-order low-pass, whose output variance is
    sigma^2 (1 - a) / (1 + a) with a = exp(-2 pi f_c dt)."""
    imu = ImuModel.from_dict(SPEC, "test")
    err = imu.error(np.zeros((200_000, 12)), DT)
    a = math.exp(-2 * math.pi * 100.0 * DT)
    gain = math.sqrt((1 - a) / (1 + a))
    np.testing.assert_allclose(err[:, 0:3].std(0), np.deg2rad(0.05), rtol=0.02)
    np.testing.assert_allclose(err[:, 3:6].std(0), np.deg2rad(0.07) * gain, rtol=0.02)
    np.testing.assert_allclose(err[:, 9:12].std(0), 0.015 * gain, rtol=0.02)
    np.testing.assert_allclose(err.mean(0), 0.0, atol=3e-3 * np.abs(err).max())
    np.testing.assert_array_equal(imu.error(np.zeros((1000, 12)), DT),
                                  imu.error(np.zeros((1000, 12)), DT))      # seeded


def test_bandwidth_lags_a_ramp_by_its_time_constant():
    """A rate ramp seen through the filter lags by a / (1 - a) dt in steady state (the
    pole-matched discrete filter: 1.14 ms at 100 Hz and 1 kHz, the analog one's 1.59 ms)."""
    imu = ImuModel.from_dict({**SPEC, "gyro_noise_std_deg_s": 0.0}, "test")
    base = np.zeros((2000, 12))
    base[:, 3] = 2.0 * np.arange(2000) * DT                     # p = 2 t [rad/s]
    err = imu.error(base, DT)
    a = math.exp(-2 * math.pi * 100.0 * DT)
    lag = a / (1 - a) * DT                                       # discrete first-order lag [s]
    assert err[-1, 3] == pytest.approx(-2.0 * lag, rel=1e-6)
    assert lag == pytest.approx(1 / (2 * math.pi * 100.0), rel=0.35)


def test_bad_imu_tables_are_refused():
    with pytest.raises(ValueError, match="bandwidth_hz"):
        ImuModel.from_dict({**SPEC, "bandwidth_hz": 0.0}, "example1_imu.toml: sensors.imu")
    with pytest.raises(ValueError, match="seed"):
        ImuModel.from_dict({**SPEC, "seed": -1}, "x")
    with pytest.raises(ValueError, match="missing"):
        ImuModel.from_dict({k: v for k, v in SPEC.items() if k != "seed"}, "x")
    with pytest.raises(ValueError, match="Nyquist"):
        ImuModel.from_dict({**SPEC, "bandwidth_hz": 600.0}, "x").error(np.zeros((5, 12)), DT)


def test_only_the_controller_sees_the_imu_error(rng):
    """One step of the IMU loop with base b and IMU error e commands what the plain loop
    commands for base b + e, while the plant's dynamics see b."""
    setup = setup_scenario(load_scenario("example1_imu"))
    assert setup.noise.shape == (setup.n, 14)
    ctrl = make_controller("adrc", setup)
    assert ctrl.config.feed_base_motion
    imu_loop = setup.loop(ctrl)
    from adaptive.loop import ClosedLoop

    plain = ClosedLoop(setup.plant, ctrl, setup.loop_config)
    x = imu_loop.initial_state(setup.ref[0])
    x[2:4] = [0.3, -0.2]
    b = setup.base.values[100]
    e = setup.imu_error[100] * 50                                 # large enough to matter
    common = (setup.ref[0], setup.ref[1])
    consts = (setup.plant.p(), setup.nominal.to_vector(), setup.plant.k_dist(), ctrl.params())
    _, out_imu = imu_loop.step(x, *common, b, b, np.concatenate([[0, 0], e]), *consts)
    _, out_pl = plain.step(x, *common, b + e, b + e, np.zeros(2), *consts)
    k = list(imu_loop.signal_names).index("tau_cmd")
    np.testing.assert_allclose(np.asarray(out_imu)[2 * k:2 * k + 2],
                               np.asarray(out_pl)[2 * k:2 * k + 2], rtol=1e-12, atol=1e-15)
    # the plant's acceleration at the start of the step (a function of its state and the
    # base, not of the command) is the true-base one: the plant never sees the IMU error
    q = list(imu_loop.signal_names).index("qdd")
    _, out_true = plain.step(x, *common, b, b, np.zeros(2), *consts)
    qdd = [np.asarray(o)[2 * q:2 * q + 2].ravel() for o in (out_imu, out_true, out_pl)]
    np.testing.assert_allclose(qdd[0], qdd[1], rtol=1e-12, atol=1e-12)
    assert np.abs(qdd[0] - qdd[2]).max() > 1e-6
