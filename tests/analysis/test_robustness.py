"""Robustness figures and constraints of one ADRC tuning (analysis.robustness)."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest

from adaptive.adrc_blocks import AdrcGains
from adaptive.hardware import load_hardware
from analysis.linear_loop import adrc_loop_from_gains, axis_plant
from analysis.robustness import (
    RobustnessLimits,
    _noise_gain,
    axis_robustness,
    constraint_values,
    encoder_noise_std,
)
from codegen.validation import ParameterError

MOTOR = load_hardware("paper_hardware").motors[1]


def test_noise_gain_of_first_order_systems_is_the_closed_form() -> None:
    # discrete x+ = a x + b n, u = x: sum h_k^2 = b^2 / (1 - a^2)
    a, b, dt = 0.9, 0.3, 1e-3
    assert _noise_gain(ct.ss(a, b, 1.0, 0.0, dt), dt) == pytest.approx(
        b / math.sqrt(1 - a * a), rel=1e-12)
    # continuous k/(s + p): ||H||_2^2 = k^2 / (2 p), white noise of density dt
    k, p = 50.0, 20.0
    assert _noise_gain(ct.ss(-p, k, 1.0, 0.0), dt) == pytest.approx(
        math.sqrt(dt * k * k / (2 * p)), rel=1e-12)
    assert _noise_gain(ct.ss(1.01, 1.0, 1.0, 0.0, dt), dt) == math.inf


def test_encoder_noise_is_quantisation_and_noise() -> None:
    res = 2 * math.pi / 524288
    assert encoder_noise_std(524288, 0.0) == pytest.approx(res / math.sqrt(12), rel=1e-12)
    assert encoder_noise_std(524288, 1e-5) == pytest.approx(
        math.sqrt(res**2 / 12 + 1e-10), rel=1e-12)


@pytest.mark.parametrize("discrete", [False, True])
def test_margins_are_the_linear_loop_and_b_ratio_is_relative_to_b0(discrete) -> None:
    dt = 1e-3
    g = AdrcGains.from_bandwidth(100.0, 100.0, 2000.0, 1e-3, 0.002, 1.0)
    ref = adrc_loop_from_gains(g, axis_plant(MOTOR), dt if discrete else None, int(discrete))
    rob = axis_robustness(g, MOTOR, 0.003, 0.375, 3.46e-6, dt, discrete, 1)
    assert rob.phase_margin_deg == pytest.approx(ref.phase_margin_deg, rel=1e-12)
    assert rob.gain_margins_db == pytest.approx(ref.gain_margins_db, rel=1e-12)
    assert rob.delay_margin_samples == pytest.approx(ref.delay_margin_s / dt, rel=1e-12)
    assert rob.b_ratio_stable == pytest.approx(ref.b_ratio_stable, rel=1e-9)
    # the shipped elevation tuning (README): 30.1 deg continuous, 28.3 deg discrete
    assert rob.phase_margin_deg == pytest.approx(28.32 if discrete else 30.07, abs=0.01)
    # b0 = 2 on the same plant: the loop gain halves; the stable plant gains are those of
    # the b0 = 1 loop doubled, so the b/b0 interval (gains / b0) is the same
    g2 = AdrcGains.from_bandwidth(100.0, 100.0, 2000.0, 1e-3, 0.002, 2.0)
    rob2 = axis_robustness(g2, MOTOR, 0.003, 0.375, 3.46e-6, dt, discrete, 1)
    assert rob2.b_ratio_stable == pytest.approx(rob.b_ratio_stable, rel=1e-6)
    # torque noise: inertia times the command noise, as a share of the limit
    assert rob.torque_noise_share == pytest.approx(rob.torque_noise_Nm / 0.375, rel=1e-12)
    rob3 = axis_robustness(g, MOTOR, 0.006, 0.375, 3.46e-6, dt, discrete, 1)
    assert rob3.torque_noise_Nm == pytest.approx(2 * rob.torque_noise_Nm, rel=1e-12)


def test_constraints_signal_each_shortfall() -> None:
    g = AdrcGains.from_bandwidth(100.0, 100.0, 2000.0, 1e-3, 0.002, 1.0)
    rob = axis_robustness(g, MOTOR, 0.003, 0.375, 3.46e-6, 1e-3, True, 1)   # PM 28.32 deg
    met = constraint_values(rob, RobustnessLimits(phase_margin_deg=28.0))
    assert all(v <= 0 for v in met.values())
    missed = constraint_values(rob, RobustnessLimits(phase_margin_deg=30.0))
    assert missed["phase_margin"] == pytest.approx((30.0 - rob.phase_margin_deg) / 30.0)
    assert [k for k, v in missed.items() if v > 0] == ["phase_margin"]
    # upper gain margin 6.96 dB: a 7 dB requirement fails it and only it
    gm = constraint_values(rob, RobustnessLimits(phase_margin_deg=28.0, gain_margin_db=7.0))
    assert [k for k, v in gm.items() if v > 0] == ["gain_margin_high"]
    # the stable b/b0 interval [0.288, 2.228] does not contain [0.5, 2.5]
    br = constraint_values(rob, RobustnessLimits(phase_margin_deg=28.0,
                                                 b_ratio_range=(0.5, 2.5)))
    assert [k for k, v in br.items() if v > 0] == ["b_ratio_high"]
    noisy = constraint_values(rob, RobustnessLimits(phase_margin_deg=28.0,
                                                    torque_noise_share=1e-4))
    assert [k for k, v in noisy.items() if v > 0] == ["torque_noise"]
    # an unstable loop (observer far too fast for 1 kHz) violates every margin
    fast = AdrcGains.from_bandwidth(1900.0, 400.0, 2000.0, 1e-3, 0.002, 1.0)
    bad = axis_robustness(fast, MOTOR, 0.003, 0.375, 3.46e-6, 1e-3, True, 1)
    assert not bad.stable
    assert all(v > 0 for v in constraint_values(bad, RobustnessLimits()).values())


def test_limits_are_checked() -> None:
    with pytest.raises(ParameterError, match=r"phase_margin_deg = 95.0 out of range \[0, 90\)"):
        RobustnessLimits(phase_margin_deg=95.0)
    with pytest.raises(ParameterError, match=r"b_ratio_range\[1\] = 0.8 out of range"):
        RobustnessLimits(b_ratio_range=(0.5, 0.8))
    assert np.isclose(RobustnessLimits().to_dict()["b_ratio_range"], [0.5, 2.0]).all()
