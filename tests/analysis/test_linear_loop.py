"""Linear ADRC loop against closed forms: textbook margins, the ideal reference response,
scale invariance, the b/b0 interval against the gain margins, and unstable tunings."""

from __future__ import annotations

import math

import control as ct
import ladrc_by_hand
import numpy as np
import pytest
from scipy.optimize import brentq

from adaptive.adrc_blocks import AdrcGains
from adaptive.motor import MotorParams
from analysis.frequency import frequency_response
from analysis.linear_loop import (
    axis_plant,
    gain_sweep,
    linear_adrc_loop,
    loop_margins,
    margin_sweep,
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


# -- against the loop written out by hand (ladrc_by_hand) -------------------------------------------
WI = MOTOR.current_bandwidth
GAINS = AdrcGains.from_bandwidth(50.0, 100.0, r=2000.0, h0=2e-4, delta=0.002, b0=1.3)


def _hand_loop(wc, wo, b0, k=1.0):
    """``k C_y P`` of Gao's LADRC on the axis plant, from the closed form."""
    return ladrc_by_hand.continuous_loop((3 * wo, 3 * wo**2, wo**3), wc**2, 2 * wc, b0, WI, k)


def _hand_margins(loop):
    m = ladrc_by_hand.margins(loop)
    return m["lower"], m["upper"], m["pm"], m["ms"]


@pytest.mark.parametrize("delay", [0, 2, 3])
def test_discrete_loop_is_the_sampled_adrc_written_out_by_hand(delay):
    """The sampled loop (ZOH plant with lag, forward-Euler ESO told the command that acts now,
    ``delay`` samples late) equals the statements of ladrc_by_hand sample by sample; with two
    or more samples of delay the ESO must see the oldest buffered command, not the newest."""
    wc, wo, b0, dt = 100.0, 50.0, 1.3, 1e-3
    res = linear_adrc_loop(wc, wo, b0, axis_plant(MOTOR), dt=dt, delay_steps=delay)
    hand = ladrc_by_hand.SampledLoop((3 * wo, 3 * wo**2, wo**3), wc**2, 2 * wc, b0, 1.0, WI,
                                     dt, delay)
    y, u = hand.step_response(400)
    t = np.arange(400) * dt
    out = ct.forced_response(res.closed_loop, t, np.vstack([np.ones(400), np.zeros(400)]))
    np.testing.assert_allclose(out.outputs[0], y, rtol=0, atol=1e-9)
    np.testing.assert_allclose(out.outputs[1], u, rtol=0, atol=1e-9 * np.abs(u).max())
    assert np.abs(y[-50:] - 1.0).max() < 0.02                      # and it tracks the step


def test_continuous_loop_is_the_closed_form_ladrc():
    res = linear_adrc_loop(100.0, 50.0, 1.3, axis_plant(MOTOR))
    loop = _hand_loop(100.0, 50.0, 1.3)
    lower, upper, pm, ms = _hand_margins(loop)
    w = np.geomspace(1.0, 1e4, 9)
    np.testing.assert_allclose(frequency_response(res.loop, w), loop(w), rtol=1e-9)
    np.testing.assert_allclose(res.gain_margins, (lower, upper), rtol=1e-7)
    assert res.phase_margin_deg == pytest.approx(pm, abs=1e-6)
    assert res.ms == pytest.approx(ms, rel=1e-6)


def test_margin_sweep_numbers_are_the_closed_form_margins():
    """Every grid point of margin_sweep: the smaller gain margin in dB (a positive distance
    from 0 dB, here the lower margin's), phase margin, Ms and the stable b/b0 interval against
    the closed form; rows are omega_c, columns omega_o."""
    wos, wcs = [25.0, 50.0, 100.0], [60.0, 100.0]
    sw = margin_sweep(GAINS, axis_plant(MOTOR), wos, wcs)
    assert sw["gain_margin_db"].shape == (2, 3)
    for i, wc in enumerate(wcs):
        for j, wo in enumerate(wos):
            lower, upper, pm, ms = _hand_margins(_hand_loop(wc, wo, 1.3))
            assert 0 < lower < 1 < upper < math.inf
            gm_db = min(-20 * math.log10(lower), 20 * math.log10(upper))
            assert gm_db > 5.0
            assert sw["gain_margin_db"][i, j] == pytest.approx(gm_db, rel=1e-7)
            assert sw["phase_margin_deg"][i, j] == pytest.approx(pm, abs=1e-6)
            assert sw["ms"][i, j] == pytest.approx(ms, rel=1e-6)
            assert sw["b_ratio_low"][i, j] == pytest.approx(lower, rel=1e-7)
            assert sw["b_ratio_high"][i, j] == pytest.approx(upper, rel=1e-7)
            wgc = ladrc_by_hand.margins(_hand_loop(wc, wo, 1.3))["wgc"]
            assert sw["delay_margin_s"][i, j] == pytest.approx(math.radians(pm) / wgc, rel=1e-6)


def test_discrete_margin_sweep_interval_ends_are_on_the_unit_circle():
    """The sampled loop by hand with the plant gain at an end of the reported b/b0 interval
    has its largest pole on |z| = 1, and the gain margin in dB is the nearer end's distance."""
    sw = margin_sweep(GAINS, axis_plant(MOTOR), [25.0, 100.0], [100.0], dt=1e-3, delay_steps=2)
    for j, wo in enumerate((25.0, 100.0)):
        ends = sw["b_ratio_low"][0, j], sw["b_ratio_high"][0, j]
        assert 0 < ends[0] < 1 < ends[1]
        for b in ends:
            hand = ladrc_by_hand.SampledLoop((3 * wo, 3 * wo**2, wo**3), 100.0**2, 200.0, 1.3,
                                             b, WI, 1e-3, 2)
            radius = np.abs(np.linalg.eigvals(hand.matrix())).max()
            assert radius == pytest.approx(1.0, abs=1e-7)
        gm_db = min(-20 * math.log10(ends[0]), 20 * math.log10(ends[1]))
        assert sw["gain_margin_db"][0, j] == pytest.approx(gm_db, rel=1e-5)


def test_gain_sweep_is_the_loop_with_the_plant_gain_scaled():
    """Ms and phase margin at b/b0 = k are those of k L (closed form), and the loop is stable
    exactly inside the margins."""
    res = linear_adrc_loop(100.0, 50.0, 1.3, axis_plant(MOTOR))
    ratios = np.array([0.2, 0.5, 1.0, 2.0, 3.0, 6.0])
    sw = gain_sweep(res, ratios)
    lower, upper, *_ = _hand_margins(_hand_loop(100.0, 50.0, 1.3))
    np.testing.assert_array_equal(sw["stable"], (ratios > lower) & (ratios < upper))
    for n, k in enumerate(ratios):
        # gain_sweep reads a 1000-point grid (1.9 % apart): its Ms is 0.4 % low at k = 6, where
        # the peak is sharp
        _, _, pm, ms = _hand_margins(_hand_loop(100.0, 50.0, 1.3, k))
        assert sw["ms"][n] == pytest.approx(ms, rel=1e-2), k
        assert sw["phase_margin_deg"][n] == pytest.approx(pm, abs=0.05), k
    assert sw["ms"].max() > 2 * sw["ms"][2]                     # Ms does change with k
