"""ESO linearisation against closed forms: triple pole, fal slope, describing function,
discrete pole placement, transfer-function bandwidths, and the twin test against eso_step."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from scipy.special import gamma

from adaptive.adrc_blocks import AdrcGains, eso_step, fal
from analysis.eso_analysis import (
    discrete_eso_gains,
    eso_bandwidth_vs_amplitude,
    fal_describing_gain,
    linear_eso,
    linearise_eso,
    pole_damping,
)

DELTA = 0.002


def gains(omega_o: float, b0: float = 1.0) -> AdrcGains:
    return AdrcGains.from_bandwidth(omega_o, 100.0, r=2000.0, h0=2e-4, delta=DELTA, b0=b0)


@pytest.mark.parametrize("omega_o", [10.0, 50.0, 400.0])
def test_bandwidth_parameterised_eso_has_a_triple_pole_at_minus_omega_o(omega_o):
    ref = linear_eso(omega_o, b0=1.0)
    np.testing.assert_allclose(ref.char_poly, np.poly([-omega_o] * 3), rtol=1e-12)
    # a triple root is only recovered to eps^(1/3) relative
    np.testing.assert_allclose(ref.poles, -omega_o, rtol=3e-5)
    np.testing.assert_allclose(ref.damping, 1.0, atol=1e-8)
    assert ref.bandwidth_rad_s == pytest.approx(omega_o, rel=1e-12)
    # the fal-ESO tuned by from_bandwidth is the same observer in its linear zone
    fal_eso = linearise_eso(gains(omega_o))
    np.testing.assert_allclose(fal_eso.gains, (3 * omega_o, 3 * omega_o**2, omega_o**3),
                               rtol=1e-12)


@pytest.mark.parametrize("alpha", [0.25, 0.5, 0.8])
def test_fal_linearised_at_zero_has_slope_delta_to_alpha_minus_one(alpha):
    e = ca.SX.sym("e")
    slope = ca.Function("d", [e], [ca.jacobian(fal(e, alpha, DELTA), e)])
    expected = DELTA ** (alpha - 1.0)
    assert float(slope(0.0)) == pytest.approx(expected, rel=1e-14)
    # describing function: the slope itself for any amplitude inside the linear zone
    np.testing.assert_allclose(fal_describing_gain([1e-6, 0.5 * DELTA, DELTA], alpha, DELTA),
                               expected, rtol=1e-14)


@pytest.mark.parametrize("alpha", [0.25, 0.5])
def test_fal_describing_function_tends_to_the_power_law_closed_form(alpha):
    # N(A) of |e|^alpha sign(e): A^(alpha-1) (2/sqrt(pi)) Gamma(1+alpha/2) / Gamma(3/2+alpha/2)
    amp = 1e4 * DELTA
    closed = amp ** (alpha - 1) * 2 / math.sqrt(math.pi) * gamma(1 + alpha / 2) / gamma(
        1.5 + alpha / 2)
    assert float(fal_describing_gain(amp, alpha, DELTA)) == pytest.approx(closed, rel=1e-5)
    # continuous at the zone edge and decreasing beyond it
    near = fal_describing_gain([DELTA, 1.001 * DELTA, 2 * DELTA, 10 * DELTA], alpha, DELTA)
    assert near[1] == pytest.approx(near[0], rel=2e-3)
    assert near[0] > near[1] > near[2] > near[3]


def test_equivalent_bandwidth_against_error_amplitude():
    g = gains(50.0)
    res = eso_bandwidth_vs_amplitude(g, [0.5 * DELTA, 1e4 * DELTA])
    assert res["bandwidth_rad_s"][0] == pytest.approx(50.0, rel=1e-12)
    # far outside the zone l3 scales with (A/delta)^(alpha2 - 1) times the power-law constant
    a2 = g.alpha2
    c = 2 / math.sqrt(math.pi) * gamma(1 + a2 / 2) / gamma(1.5 + a2 / 2)
    expected = 50.0 * (c * 1e4 ** (a2 - 1)) ** (1 / 3)
    assert res["bandwidth_rad_s"][1] == pytest.approx(expected, rel=1e-5)


@pytest.mark.parametrize(("omega_o", "dt"), [(50.0, 1e-3), (300.0, 1e-3), (100.0, 5e-4)])
def test_discrete_eso_designed_for_exp_minus_omega_o_t_has_those_poles(omega_o, dt):
    l1, l2, l3 = discrete_eso_gains(omega_o, dt)
    a1, a2 = 0.5, 0.25
    g = AdrcGains(r=1.0, h0=dt, beta01=l1, beta02=l2 * DELTA ** (1 - a1),
                  beta03=l3 * DELTA ** (1 - a2), alpha1=a1, alpha2=a2, delta=DELTA, b0=1.0,
                  k1=1.0, k2=1.0)
    eso = linearise_eso(g, dt=dt)
    zp = math.exp(-omega_o * dt)
    np.testing.assert_allclose(eso.char_poly, np.poly([zp] * 3), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(eso.poles, zp, atol=3e-5)
    wn, zeta = pole_damping([zp], dt)
    assert wn[0] == pytest.approx(omega_o, rel=1e-12) and zeta[0] == pytest.approx(1.0)


def test_linearised_eso_is_the_jacobian_of_eso_step():
    """Twin test: the linear model equals CasADi's Jacobian of the nonlinear block at e = 0."""
    g, h = gains(80.0, b0=1.3), 1e-3
    z, y, u = ca.SX.sym("z", 3), ca.SX.sym("y"), ca.SX.sym("u")
    nxt = ca.vertcat(*eso_step(z[0], z[1], z[2], y, u, g, h))
    jac = ca.Function("j", [z, y, u], [ca.jacobian(nxt, z), ca.jacobian(nxt, ca.vertcat(y, u))])
    a, b = (np.array(m) for m in jac([0.01, 0.2, -3.0], 0.01, 0.5))  # z1 = y: linear zone
    eso = linearise_eso(g, dt=h)
    np.testing.assert_allclose(eso.system.A, a, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(eso.system.B, b, rtol=1e-12, atol=1e-15)


def test_eso_transfer_functions_and_their_bandwidths():
    wo, b0 = 50.0, 2.0
    eso = linear_eso(wo, b0)
    # u -> z3 = -b0 wo^3 / (s + wo)^3: -3 dB at wo sqrt(2^(1/3) - 1)
    bw = eso.tf_bandwidths()
    cube = wo * math.sqrt(2 ** (1 / 3) - 1)     # where |wo^3 / (s + wo)^3| = 1/sqrt(2)
    assert bw["u->z3"] == pytest.approx(cube, rel=1e-8)
    # y -> z3 = wo^3 s^2 / (s + wo)^3 and u -> z1 = b0 s / (s + wo)^3: the same against their
    # asymptotes s^2 and b0 s / wo^3
    assert bw["y->z3"] == pytest.approx(cube, rel=1e-8)
    assert bw["u->z1"] == pytest.approx(cube, rel=1e-8)
    for w in (1.0, 30.0, 500.0):
        s = 1j * w
        g_uz3 = complex(eso.transfer_function("u", "z3")(s))
        assert g_uz3 == pytest.approx(-b0 * wo**3 / (s + wo) ** 3, rel=1e-9)
        g_yz1 = complex(eso.transfer_function("y", "z1")(s))
        assert g_yz1 == pytest.approx((3 * wo * s**2 + 3 * wo**2 * s + wo**3) / (s + wo) ** 3,
                                      rel=1e-9)
    # with y = b0 u / s^2 (no disturbance) z3 = 0 and z1 = y, z2 = y': the estimates are exact
    s = 7j
    y = b0 / s**2
    z = [complex(eso.system[i, 0](s)) * y + complex(eso.system[i, 1](s)) for i in range(3)]
    np.testing.assert_allclose(z, [y, s * y, 0.0], atol=1e-12)


def test_slowest_pole_against_error_amplitude():
    """Outside the linear zone fal's gains fall and the triple pole splits: the slowest pole is
    the smallest root of s^3 + l1 s^2 + l2 N2(A) s + l3 N3(A), below the equivalent bandwidth
    (the poles' geometric mean), and the linear zone's triple pole is omega_o."""
    g = gains(50.0)
    amps = np.array([0.5, 10.0, 1e3]) * DELTA
    res = eso_bandwidth_vs_amplitude(g, amps)
    assert res["slowest_pole_rad_s"][0] == pytest.approx(50.0, rel=1e-4)   # triple root
    for k, a in enumerate(amps[1:], start=1):
        n2 = float(fal_describing_gain(a, g.alpha1, DELTA)) * DELTA ** (1 - g.alpha1)
        n3 = float(fal_describing_gain(a, g.alpha2, DELTA)) * DELTA ** (1 - g.alpha2)
        roots = np.roots([1.0, 150.0, 3 * 50.0**2 * n2, 50.0**3 * n3])
        assert res["slowest_pole_rad_s"][k] == pytest.approx(np.abs(roots).min(), rel=1e-9)
        assert res["slowest_pole_rad_s"][k] < 0.6 * res["bandwidth_rad_s"][k]
    assert np.all(np.diff(res["slowest_pole_rad_s"]) < 0)
