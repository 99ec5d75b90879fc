"""Linear ADRC loop against closed forms: textbook margins, the ideal reference response,
scale invariance, the b/b0 interval against the gain margins, and unstable tunings."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest
from scipy.optimize import brentq

from adaptive.motor import MotorParams
from analysis.linear_loop import (
    axis_plant,
    linear_adrc_loop,
    loop_margins,
    stable_gain_interval,
)

DOUBLE_INTEGRATOR = ct.tf([1.0], [1.0, 0.0, 0.0])
MOTOR = MotorParams(resistance=2.5, inductance=1e-3, k_t=0.2, k_e=0.2, v_max=24.0, i_max=2.5,
                    current_bandwidth=2 * math.pi * 500)


def test_textbook_loop_k_over_s_s1_s2():
    """L = 1/(s (s+1) (s+2)): phase crossover at sqrt(2) with |L| = 1/6 (gm = 6)."""
    m = loop_margins(ct.tf([1.0], [1.0, 3.0, 2.0, 0.0]))
    assert m.gain_margins == (0.0, pytest.approx(6.0, rel=1e-9))
    assert m.gain_interval == (0.0, pytest.approx(6.0, rel=1e-8))
    wc = brentq(lambda w: w * math.sqrt(w**2 + 1) * math.sqrt(w**2 + 4) - 1.0, 0.1, 1.0)
    pm = 90.0 - math.degrees(math.atan(wc) + math.atan(wc / 2))
    assert m.crossover_rad_s == pytest.approx(wc, rel=1e-9)
    assert m.phase_margin_deg == pytest.approx(pm, rel=1e-9)
    assert m.delay_margin_s == pytest.approx(math.radians(pm) / wc, rel=1e-9)
    w = np.geomspace(1e-2, 1e2, 200001)
    s = 1j * w
    ms = np.max(np.abs(1.0 / (1.0 + 1.0 / (s * (s + 1) * (s + 2)))))
    assert m.ms == pytest.approx(ms, rel=1e-7)


def test_textbook_loop_k_over_s_s1_has_no_finite_gain_margin():
    """L = 1/(s (s+1)): crossover at w^2 = (sqrt 5 - 1)/2, pm = 90 - atan(w) deg, gm = inf."""
    m = loop_margins(ct.tf([1.0], [1.0, 1.0, 0.0]))
    wc = math.sqrt((math.sqrt(5) - 1) / 2)
    assert m.phase_margin_deg == pytest.approx(90.0 - math.degrees(math.atan(wc)), rel=1e-9)
    assert m.gain_margins == (0.0, math.inf)
    assert m.gain_interval == (0.0, math.inf)


def test_textbook_discrete_loop():
    """L(z) = K T / (z (z - 1)): the poles reach |z| = 1 at K T = 1, at z = exp(+-j pi/3)."""
    k, t = 0.5 / 0.01, 0.01                        # K T = 0.5
    m = loop_margins(ct.tf([k * t], [1.0, -1.0, 0.0], t))
    assert m.gain_margins[1] == pytest.approx(2.0, rel=1e-6)
    assert m.gain_interval[1] == pytest.approx(2.0, rel=1e-8)
    theta = 2 * math.asin(k * t / 2)                # |L| = K T / (2 sin(theta / 2)) = 1
    pm = 90.0 - math.degrees(1.5 * theta)          # arg L = -theta - (pi/2 + theta/2)
    assert m.phase_margin_deg == pytest.approx(pm, rel=1e-6)
    assert m.crossover_rad_s == pytest.approx(theta / t, rel=1e-6)


@pytest.mark.parametrize("ratio", [2.0, 5.0, 20.0])
def test_ideal_reference_response_is_omega_c_squared_over_s_plus_omega_c_squared(ratio):
    wc = 20.0
    res = linear_adrc_loop(omega_c=wc, omega_o=ratio * wc, b0=1.0, plant=DOUBLE_INTEGRATOR)
    t_ry = res.closed_loop[0, 0]
    for w in (0.3, 5.0, 20.0, 100.0, 1e3):
        s = 1j * w
        assert complex(t_ry(s)) == pytest.approx(wc**2 / (s + wc) ** 2, rel=1e-8, abs=1e-12)
    assert res.bandwidth_rad_s == pytest.approx(wc * math.sqrt(math.sqrt(2) - 1), rel=1e-8)
    assert res.stable and res.failing == ()


def test_margins_depend_only_on_the_bandwidth_ratio():
    base = linear_adrc_loop(omega_c=10.0, omega_o=50.0, b0=2.0, plant=2.0 * DOUBLE_INTEGRATOR)
    for scale in (3.0, 40.0):
        r = linear_adrc_loop(omega_c=10.0 * scale, omega_o=50.0 * scale, b0=2.0,
                             plant=2.0 * DOUBLE_INTEGRATOR)
        assert r.phase_margin_deg == pytest.approx(base.phase_margin_deg, rel=1e-8)
        np.testing.assert_allclose(r.gain_margins, base.gain_margins, rtol=1e-8)
        assert r.ms == pytest.approx(base.ms, rel=1e-6)
        assert r.delay_margin_s == pytest.approx(base.delay_margin_s / scale, rel=1e-8)
        assert r.crossover_rad_s == pytest.approx(base.crossover_rad_s * scale, rel=1e-8)
    # the margins do change with the ratio
    other = linear_adrc_loop(omega_c=10.0, omega_o=20.0, b0=2.0, plant=2.0 * DOUBLE_INTEGRATOR)
    assert abs(other.phase_margin_deg - base.phase_margin_deg) > 5.0


@pytest.mark.parametrize(("dt", "delay"), [(None, 0), (1e-3, 0), (1e-3, 1), (1e-3, 3)])
def test_b_ratio_interval_ends_are_the_gain_margins(dt, delay):
    res = linear_adrc_loop(omega_c=100.0, omega_o=50.0, b0=1.0, plant=axis_plant(MOTOR),
                           dt=dt, delay_steps=delay)
    lo, hi = res.b_ratio_stable
    assert 0.0 < lo < 1.0 < hi < math.inf
    np.testing.assert_allclose((lo, hi), res.gain_margins, rtol=1e-6)
    # the ends are where a closed-loop pole sits on the stability boundary
    for end in (lo, hi):
        edge = linear_adrc_loop(100.0, 50.0, 1.0, end * axis_plant(MOTOR), dt, delay)
        radius = (np.abs(edge.closed_loop_poles).max() if dt
                  else edge.closed_loop_poles.real.max())
        assert radius == pytest.approx(1.0 if dt else 0.0, abs=1e-6)


def test_delay_and_lag_shrink_the_margins():
    plain = linear_adrc_loop(100.0, 50.0, 1.0, DOUBLE_INTEGRATOR)
    lag = linear_adrc_loop(100.0, 50.0, 1.0, axis_plant(MOTOR))
    delayed = linear_adrc_loop(100.0, 50.0, 1.0, axis_plant(MOTOR), dt=1e-3, delay_steps=1)
    assert plain.gain_margins[1] > lag.gain_margins[1] > delayed.gain_margins[1]
    assert plain.phase_margin_deg > lag.phase_margin_deg > delayed.phase_margin_deg


def test_unstable_tuning_is_reported_not_raised():
    res = linear_adrc_loop(100.0, 50.0, 1.0, axis_plant(MOTOR), dt=1e-3, delay_steps=12)
    assert not res.stable
    assert res.b_ratio_stable is None
    assert any("unstable" in f for f in res.failing)
    assert np.abs(res.closed_loop_poles).max() > 1.0
    assert stable_gain_interval(res.loop) is None
    assert "no b/b0 in [0.0001, 10000] stabilises it" in res.failing[0]


def test_mismatched_plant_gain_says_where_it_would_be_stable():
    """b = 5 b0 lies above the upper margin (3.72 at b = b0): stable again for factors in
    about [0.2498, 3.724] / 5 (read on the coarse grid of the message)."""
    res = linear_adrc_loop(100.0, 50.0, 1.0, 5.0 * axis_plant(MOTOR))
    assert not res.stable and res.b_ratio_stable is None
    msg = res.failing[0]
    lo, hi = (float(v) for v in msg.split("about [")[1].rstrip("]").split(", "))
    ref = linear_adrc_loop(100.0, 50.0, 1.0, axis_plant(MOTOR)).b_ratio_stable
    assert ref[0] / 5 <= lo < 1.13 * ref[0] / 5 and ref[1] / 5 / 1.13 < hi <= ref[1] / 5


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="delay_steps"):
        linear_adrc_loop(10.0, 50.0, 1.0, DOUBLE_INTEGRATOR, dt=None, delay_steps=1)
    with pytest.raises(ValueError, match="continuous-time SISO"):
        linear_adrc_loop(10.0, 50.0, 1.0, ct.c2d(DOUBLE_INTEGRATOR, 0.01))
