"""Tests for the pure ADRC blocks (paper Sec. III-A, Eqs. 2-6) in ``adaptive.adrc_blocks``."""

import dataclasses
import math
import re
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import scipy.linalg

import adaptive
from adaptive.adrc_blocks import (
    AdrcGains,
    eso_linear_matrices,
    eso_poles,
    eso_rhs,
    eso_step,
    fal,
    fhan,
    td_flow,
    td_rhs,
    td_saturated,
    td_step,
    wsef,
)
from codegen.validation import ParameterError

H = 1e-3  # sampling period of the paper [s]
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def rng() -> np.random.Generator:
    """Seeded generator for sampling loops."""
    return np.random.default_rng(20240607)


def gains(omega_o: float = 100.0, **kw: float) -> AdrcGains:
    """Bandwidth-parameterised gains used across the tests."""
    args = dict(omega_c=20.0, r=400.0, h0=H, delta=0.01, b0=2.0)
    args.update(kw)
    return AdrcGains.from_bandwidth(omega_o, **args)


def function(kind: type, n_in: int, block, name: str = "f") -> ca.Function:
    """Wrap ``block(*scalars) -> tuple`` into a CasADi Function of ``n_in`` scalars (SX or MX)."""
    xs = [kind.sym(f"x{i}") for i in range(n_in)]
    out = block(*xs)
    out = out if isinstance(out, tuple) else (out,)
    return ca.Function(name, xs, [ca.vertcat(*out)])


def as_array(out) -> np.ndarray:
    """Flatten a float / DM / tuple result to a float array."""
    out = out if isinstance(out, tuple) else (out,)
    return np.array([float(o) for o in out])


def test_adaptive_is_this_repository() -> None:
    """Guard against the unrelated PyPI ``adaptive`` package shadowing ours."""
    assert Path(adaptive.__file__).resolve().is_relative_to(REPO)


# ----------------------------------------------------------------------------- fal, Eq. (5)
@pytest.mark.parametrize(("alpha", "delta"), [(0.5, 0.01), (0.25, 0.01), (0.75, 0.2), (1.0, 0.1)])
def test_fal_odd_continuous_and_closed_form(alpha: float, delta: float, rng) -> None:
    f = function(ca.SX, 1, lambda e: fal(e, alpha, delta))
    e = np.concatenate([rng.uniform(-3 * delta, 3 * delta, 200), rng.uniform(-2.0, 2.0, 50)])
    val = np.array(f.map(e.size)(e[None, :])).ravel()
    np.testing.assert_array_equal(np.array(f.map(e.size)(-e[None, :])).ravel(), -val)  # odd
    inside = np.abs(e) <= delta
    np.testing.assert_allclose(val[inside], e[inside] / delta ** (1 - alpha), rtol=1e-14)
    np.testing.assert_allclose(
        val[~inside], np.abs(e[~inside]) ** alpha * np.sign(e[~inside]), rtol=1e-14
    )
    for edge in (delta, -delta):  # left and right limits at +-delta
        left = float(fal(np.nextafter(edge, -np.inf), alpha, delta))
        right = float(fal(np.nextafter(edge, np.inf), alpha, delta))
        assert abs(left - right) < 1e-12
        assert abs(left - math.copysign(delta**alpha, edge)) < 1e-12


def test_fal_exact_values() -> None:
    # delta = 2^-4, alpha = 1/4: delta^(1-alpha) = 1/8, so the numbers are exact in binary.
    assert float(fal(0.03125, 0.25, 0.0625)) == 0.25
    assert float(fal(-0.03125, 0.25, 0.0625)) == -0.25
    assert float(fal(16.0, 0.25, 0.0625)) == 2.0
    assert float(fal(-0.25, 0.5, 0.01)) == -0.5
    assert float(fal(0.0, 0.5, 0.01)) == 0.0


# ------------------------------------------------------------------------ fhan / TD, Eq. (2)
def run_td_step(amplitude: float, r: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Run td_step (h0 = h = H) from rest at 0 towards ``amplitude`` for ``n`` steps."""
    g = gains(r=r, h0=H)
    s, v = ca.SX.sym("s", 2), ca.SX.sym("v")
    f = ca.Function("td", [s, v], [ca.vertcat(*td_step(s[0], s[1], v, g, H))])
    out = np.array(f.mapaccum(n)([0.0, 0.0], amplitude))  # 2 x n, column k = step k + 1
    return out[0], out[1]


@pytest.mark.parametrize(
    ("amplitude", "r"), [(1.0, 400.0), (0.1, 400.0), (0.0873, 400.0), (0.5, 100.0), (0.3, 1000.0)]
)
def test_td_step_time_optimal_arrival(amplitude: float, r: float) -> None:
    t_star = 2.0 * math.sqrt(amplitude / r)  # continuous bang-bang time, rest to rest
    n = int(t_star / H) + 30
    v1, v2 = run_td_step(amplitude, r, n)
    settled = np.abs(v1 - amplitude) <= 1e-9 * amplitude
    k = int(np.argmax(settled))
    assert settled[k:].all()  # it arrives and stays (finite-step convergence)
    t_arrive = (k + 1) * H
    # Bound: an Euler double integrator with |v2'| <= r needs at least t_star, and fhan's
    # terminal two-step deadbeat plus rounding to the grid adds at most 2 steps (3 h margin).
    assert t_star - 1e-12 <= t_arrive <= t_star + 3 * H
    # Velocity peak of the continuous solution is sqrt(A r); one step adds at most r h.
    assert np.max(np.abs(v2)) <= math.sqrt(amplitude * r) + r * H
    # The discrete deadbeat ending may cross A by a fraction of r h^2 (measured max r h^2/8);
    # the continuous Eq. (2) would not overshoot at all.
    assert np.max(v1) <= amplitude + r * H**2 / 8 * (1 + 1e-6)


def test_td_step_no_overshoot_on_grid_aligned_step() -> None:
    v1, v2 = run_td_step(1.0, 400.0, 130)  # t_star = 0.1 s = 100 steps exactly
    assert np.max(v1) <= 1.0 * (1 + 1e-9)
    assert abs(int(np.argmax(np.abs(v1 - 1.0) <= 1e-9)) + 1 - 100) <= 1
    assert np.max(np.abs(v2)) == pytest.approx(20.0, abs=1e-12)  # sqrt(A r)


def test_fhan_branches_closed_form() -> None:
    r, h = 400.0, 1e-3  # d = 0.4, d0 = 4e-4
    assert float(fhan(-1.0, 0.0, r, h)) == r  # far below the target: full acceleration
    assert float(fhan(1.0, 0.0, r, h)) == -r
    # |y| <= d0 and |a| <= d: a = x2 + y/h, fhan = -r a / d
    x1, x2 = 1e-4, 0.05
    a = x2 + (x1 + h * x2) / h
    assert float(fhan(x1, x2, r, h)) == pytest.approx(-r * a / (r * h), rel=1e-14)
    # |y| > d0 and |a| <= d: a = x2 + (a0 - d)/2 sign(y)
    x1, x2 = -1e-3, 0.3
    y = x1 + h * x2
    a = x2 + 0.5 * (math.sqrt((r * h) ** 2 + 8 * r * abs(y)) - r * h) * math.copysign(1, y)
    assert abs(a) <= r * h
    assert float(fhan(x1, x2, r, h)) == pytest.approx(-a / h, rel=1e-13)


def test_td_step_is_euler_of_td_rhs(rng) -> None:
    g = gains(r=250.0, h0=5e-3)
    for v1, v2, v in rng.uniform(-1.0, 1.0, (50, 3)):
        dv1, dv2 = td_rhs(v1, v2, v, g)
        n1, n2 = td_step(v1, v2, v, g, H)
        assert float(n1) == v1 + H * float(dv1)
        assert float(n2) == pytest.approx(v2 + H * float(dv2), rel=1e-15, abs=1e-15)
        assert float(dv2) == float(fhan(v1 - v, v2, 250.0, 5e-3))
        assert abs(float(dv2)) <= 250.0


# Continuous TD advanced by td_flow: r = 2000 rad/s^2, h0 = 0.2 ms (the shipped gains).
FLOW = gains(r=2000.0, h0=2e-4)
D_FLOW = 2000.0 * 2e-4                   # fhan's d = r h0 [rad/s]; d0 = h0 d [rad]


def td_fine(v1: float, v2: float, v0: float, v_end: float, h: float, n: int = 4000
            ) -> tuple[float, float]:
    """The continuous TD (td_rhs) over h by classical RK4 in n sub-steps, the reference
    linear from v0 to v_end: an independent reference for td_flow."""
    f = ca.Function("td", [x := ca.SX.sym("x", 2), v := ca.SX.sym("v")],
                    [ca.vertcat(*td_rhs(x[0], x[1], v, FLOW))])
    z, hs = np.array([v1, v2]), h / n
    for k in range(n):
        t = k * hs
        at = [v0 + (v_end - v0) * (t + c * hs) / h for c in (0.0, 0.5, 1.0)]
        k1 = np.asarray(f(z, at[0])).ravel()
        k2 = np.asarray(f(z + hs / 2 * k1, at[1])).ravel()
        k3 = np.asarray(f(z + hs / 2 * k2, at[1])).ravel()
        k4 = np.asarray(f(z + hs * k3, at[2])).ravel()
        z = z + hs / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return float(z[0]), float(z[1])


def flow(v1: float, v2: float, v0: float, v_end: float, h: float) -> tuple[float, float]:
    a, b = td_flow(v1, v2, v0, v_end, FLOW, h)
    return float(a), float(b)


def test_td_flow_is_exact_in_fhans_linear_zone() -> None:
    # linear zone: x1' = x2 - rho, x2' = -(x1 / h0^2 + 2 x2 / h0), solved by the matrix
    # exponential of the affine system (scipy), for a step far longer than h0
    h0, h, rho = 2e-4, 1e-3, 0.2
    v1, v2, v0 = 0.01 + 1e-5, 0.15, 0.01
    assert float(td_saturated(v1, v2, v0, FLOW)) == 0
    aug = np.array([[0.0, 1.0, -rho], [-1 / h0**2, -2 / h0, 0.0], [0.0, 0.0, 0.0]])
    x1, x2, _ = scipy.linalg.expm(h * aug) @ np.array([v1 - v0, v2, 1.0])
    got = flow(v1, v2, v0, v0 + rho * h, h)
    assert got[0] == pytest.approx(x1 + v0 + rho * h, abs=1e-15)
    assert got[1] == pytest.approx(x2, rel=1e-12, abs=1e-14)
    # and it agrees with the fine RK4 of td_rhs (the zone is kept: no kink is crossed)
    assert got == pytest.approx(td_fine(v1, v2, v0, v0 + rho * h, h), rel=1e-9, abs=1e-12)


def test_td_flow_is_exact_in_fhans_saturated_zone() -> None:
    # far below the target: fhan = +r over the whole step, x2 grows by r h, x1 quadratically
    r, h = 2000.0, 1e-4
    v1, v2, v = -0.5, 0.0, 0.0
    assert float(td_saturated(v1, v2, v, FLOW)) == 1
    assert float(fhan(v1 - v, v2, r, 2e-4)) == r
    got = flow(v1, v2, v, v, h)
    assert got == pytest.approx((v1 + r * h**2 / 2, v2 + r * h), rel=1e-14)
    assert float(td_saturated(*got, v, FLOW)) == 1             # still saturated at the end


@pytest.mark.parametrize("rate", [0.6, -1.3, 5.0])
def test_td_flow_is_second_order_and_stable_in_the_square_root_zone(rate: float) -> None:
    # tracking a ramp faster than d = r h0 keeps |y| > d0: the square-root zone
    assert abs(rate) > D_FLOW
    y_eq = abs(rate) * (abs(rate) + D_FLOW) / (2 * 2000.0)   # the zone's equilibrium |y|
    x1 = -math.copysign(y_eq, rate) - 2e-4 * rate
    v1, v2 = x1, rate * 1.02                                  # near it, not on it
    assert float(td_saturated(v1, v2, 0.0, FLOW)) == 0
    errors = []
    for h in (5e-4, 1e-4, 5e-5, 2.5e-5):
        want = td_fine(v1, v2, 0.0, rate * h, h, n=2000)
        errors.append(abs(flow(v1, v2, 0.0, rate * h, h)[1] - want[1]))
    assert errors[0] < 1e-5                      # half a control step: ~4e-6 rad/s at most
    # local error of a second-order method: O(h^3), 8x per halving once h << h0 (allow 5.5x)
    assert errors[1] / errors[2] > 5.5 and errors[2] / errors[3] > 5.5
    # a step 25x h0 in one go (explicit RK4 in one step blows up) lands on the fine solution
    big = flow(v1, v2, 0.0, rate * 5e-3, 5e-3)
    want = td_fine(v1, v2, 0.0, rate * 5e-3, 5e-3)
    assert abs(big[0] - want[0]) < 1e-7 and abs(big[1] - want[1]) < 1e-6 * abs(rate)


def test_td_saturated_marks_where_fhan_is_at_its_bound(rng) -> None:
    for x1, x2 in rng.uniform(-2e-4, 2e-4, (400, 2)) * np.array([1.0, 5e3]):
        at_bound = abs(float(fhan(x1, x2, 2000.0, 2e-4))) >= 2000.0 * (1 - 1e-12)
        assert bool(float(td_saturated(x1, x2, 0.0, FLOW))) == at_bound


# ----------------------------------------------------------------------------- ESO, Eq. (4)
def simulate_eso(
    g: AdrcGains, u_of_t, n: int, d: float = 3.0, b: float = 2.0, x0: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """eso_step on x'' = d + b u, the plant integrated exactly under zero-order-hold u."""
    f = function(ca.SX, 5, lambda z1, z2, z3, y, u: eso_step(z1, z2, z3, y, u, g, H))
    z = np.zeros(3)
    x, v = x0, 0.0
    zs, xs = [], []
    for k in range(n):
        u = u_of_t(k * H)
        z = np.array(f(*z, x, u)).ravel()
        acc = d + b * u
        x, v = x + H * v + 0.5 * H**2 * acc, v + H * acc
        zs.append(z)
        xs.append((x, v, d, acc))
    return np.array(zs), np.array(xs)


@pytest.mark.parametrize("x0", [0.0, 0.05])  # 0.05 rad starts outside the linear zone (delta)
def test_eso_converges_on_double_integrator(x0: float) -> None:
    g = gains(100.0, b0=2.0)
    z, x = simulate_eso(g, lambda t: 0.5, 1500, x0=x0)
    np.testing.assert_allclose(z[-1, 2], 3.0, atol=1e-9)  # z3 -> d
    np.testing.assert_allclose(z[-1, 0], x[-1, 0], atol=1e-12)  # z1 -> x
    # Forward Euler against the exact ZOH plant: z2 -> v + h/2 (d + b u) (midpoint velocity).
    np.testing.assert_allclose(z[-1, 1], x[-1, 1] + 0.5 * H * x[-1, 3], atol=1e-9)


def test_eso_error_shrinks_with_bandwidth() -> None:
    def u_of_t(t: float) -> float:
        return 0.5 * math.sin(2 * math.pi * 2.0 * t)

    stats = {}
    for omega_o in (50.0, 150.0):
        z, x = simulate_eso(gains(omega_o, b0=2.0), u_of_t, 1000)
        e1, e3 = np.abs(z[:, 0] - x[:, 0]), np.abs(z[:, 2] - x[:, 2])
        t_settle = (np.nonzero(e3 > 0.06)[0].max() + 1) * H  # 2 % of d = 3 rad/s^2
        stats[omega_o] = (e1.max(), t_settle, e3[-200:].max())
    (p_lo, t_lo, f_lo), (p_hi, t_hi, f_hi) = stats[50.0], stats[150.0]
    assert p_hi < 0.2 * p_lo  # linear theory: peak z1 error ~ d / omega_o^2 -> ratio 1/9
    assert t_hi < 0.5 * t_lo  # linear theory: settling time ~ 1 / omega_o -> ratio 1/3
    # Remaining z3 error is the O(h) Euler/ZOH bias b h |u'| / 2 <= 6.3e-3, not bandwidth.
    assert f_lo < 0.01 and f_hi < 0.01


@pytest.mark.parametrize("omega_o", [10.0, 100.0, 300.0, 1000.0])
def test_linearised_eso_poles(omega_o: float) -> None:
    g = gains(omega_o)
    a, b, c = eso_linear_matrices(g)
    # Characteristic polynomial (s + omega_o)^3, exact to rounding.
    np.testing.assert_allclose(
        np.poly(a), [1.0, 3 * omega_o, 3 * omega_o**2, omega_o**3], rtol=1e-12
    )
    # A triple root is only computable to ~eps^(1/3) ~ 6e-6 relative (measured <= 8.5e-6).
    for poles in (eso_poles(g), np.linalg.eigvals(a)):
        np.testing.assert_allclose(poles, -omega_o, rtol=5e-5)
    np.testing.assert_array_equal(c, np.eye(3))
    assert b.shape == (3, 2) and b[1, 1] == g.b0


@pytest.mark.parametrize("e0", [0.0, 0.004, -0.009])  # inside the linear zone delta = 0.01
def test_linearised_eso_matches_jacobian(e0: float) -> None:
    g = gains(120.0, alpha1=0.6, alpha2=0.3, delta=0.01)
    z, w = ca.SX.sym("z", 3), ca.SX.sym("w", 2)  # w = (y, u)
    rhs = ca.vertcat(*eso_rhs(z[0], z[1], z[2], w[0], w[1], g))
    jac = ca.Function("eso_jac", [z, w], [ca.jacobian(rhs, z), ca.jacobian(rhs, w)])
    ja, jb = (np.array(m) for m in jac([0.3 + e0, -0.2, 1.5], [0.3, 0.7]))
    a, b, _ = eso_linear_matrices(g)
    np.testing.assert_allclose(ja, a, rtol=1e-12)
    np.testing.assert_allclose(jb, b, rtol=1e-12)


def test_eso_rhs_as_printed() -> None:
    g = gains(100.0, b0=2.0)
    z1, z2, z3, y, u = 0.52, -0.3, 1.2, 0.5, 0.25  # e = 0.02 > delta: nonlinear branch
    e = z1 - y
    got = as_array(eso_rhs(z1, z2, z3, y, u, g))
    want = [
        z2 - g.beta01 * e,  # linear in e, as printed in Eq. (4)
        z3 + g.b0 * u - g.beta02 * math.sqrt(e),
        -g.beta03 * e**0.25,
    ]
    np.testing.assert_allclose(got, want, rtol=1e-13)
    step = as_array(eso_step(z1, z2, z3, y, u, g, H))
    np.testing.assert_allclose(step, np.array([z1, z2, z3]) + H * got, rtol=1e-15)


# ---------------------------------------------------------------------------- WSEF, Eq. (6)
def test_wsef_closed_form() -> None:
    g = dataclasses.replace(gains(), k1=400.0, k2=40.0, b0=2.0)
    u0, u = wsef(0.1, 0.5, 0.09, 0.25, 3.0, g)
    assert float(u0) == pytest.approx(400.0 * 0.01 + 40.0 * 0.25, rel=1e-14)  # 14
    assert float(u) == pytest.approx((14.0 - 3.0) / 2.0, rel=1e-14)
    x = ca.SX.sym("x", 5)  # v1, v2, z1, z2, z3
    j = ca.Function("j", [x], [ca.jacobian(wsef(*ca.vertsplit(x), g)[1], x)])(np.zeros(5))
    np.testing.assert_allclose(np.array(j).ravel(), [200.0, 20.0, -200.0, -20.0, -0.5])


# ----------------------------------------------------------------------------- AdrcGains
def test_from_bandwidth_values() -> None:
    g = AdrcGains.from_bandwidth(100.0, 20.0, r=400.0, h0=H, delta=0.01, b0=1.5)
    assert (g.beta01, g.k1, g.k2, g.b0) == (300.0, 400.0, 40.0, 1.5)
    assert g.beta02 == pytest.approx(3e4 * 0.01**0.5, rel=1e-15)
    assert g.beta03 == pytest.approx(1e6 * 0.01**0.75, rel=1e-15)
    assert (g.alpha1, g.alpha2) == (0.5, 0.25)


@pytest.mark.parametrize(
    ("field", "value", "fragment"),
    [
        ("r", 0.0, "out of range (0, inf)"),
        ("h0", -1e-3, "out of range (0, inf)"),
        ("beta02", -1.0, "out of range (0, inf)"),
        ("delta", math.inf, "finite"),
        ("b0", math.nan, "finite"),
        ("k2", 0.0, "out of range (0, inf)"),
        ("alpha1", 1.5, "out of range (0, 1]"),
        ("alpha2", 0.0, "out of range (0, 1]"),
    ],
)
def test_gains_validation_names_field(field: str, value: float, fragment: str) -> None:
    d = gains().to_dict()
    d[field] = value
    with pytest.raises(ValueError, match=rf"AdrcGains\.{field} .*{re.escape(fragment)}"):
        AdrcGains(**d)
    with pytest.raises(ParameterError, match=rf"AdrcGains\.{field} = '1\.0' must be a number"):
        AdrcGains(**{**gains().to_dict(), field: "1.0"})


def test_gains_frozen_and_alpha_one_allowed() -> None:
    g = dataclasses.replace(gains(), alpha1=1.0)
    assert g.alpha1 == 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.r = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError, match="omega_o"):
        AdrcGains.from_bandwidth(0.0, 20.0, r=400.0, h0=H, delta=0.01, b0=1.0)


def test_from_dict_round_trip_and_key_errors() -> None:
    g = gains()
    d = g.to_dict()
    assert AdrcGains.from_dict(d, "table.toml[adrc.azimuth]") == g
    with pytest.raises(ValueError, match=r"table\.toml\[x\].*unknown.*'beta04'"):
        AdrcGains.from_dict({**d, "beta04": 1.0}, "table.toml[x]")
    missing = {k: v for k, v in d.items() if k != "alpha2"}
    with pytest.raises(ValueError, match=r"table\.toml\[x\].*missing.*'alpha2'"):
        AdrcGains.from_dict(missing, "table.toml[x]")
    with pytest.raises(ValueError, match=r"table\.toml\[x\]\.k1 = -1\.0 out of range"):
        AdrcGains.from_dict({**d, "k1": -1.0}, "table.toml[x]")


# ------------------------------------------------------------------- SX / MX / float twins
def blocks(g: AdrcGains) -> dict[str, tuple[int, object]]:
    """Each block as (number of scalar inputs, callable)."""
    return {
        "fal": (1, lambda e: fal(e, g.alpha1, g.delta)),
        "fhan": (2, lambda a, b: fhan(a, b, g.r, g.h0)),
        "td_rhs": (3, lambda *s: td_rhs(*s, g)),
        "td_step": (3, lambda *s: td_step(*s, g, H)),
        "eso_rhs": (5, lambda *s: eso_rhs(*s, g)),
        "eso_step": (5, lambda *s: eso_step(*s, g, H)),
        "wsef": (5, lambda *s: wsef(*s, g)),
    }


@pytest.mark.parametrize("name", list(blocks(gains())))
def test_sx_mx_float_twins(name: str, rng) -> None:
    g = gains(80.0, r=300.0, h0=4e-3, delta=0.02)
    n_in, block = blocks(g)[name]
    f_sx, f_mx = function(ca.SX, n_in, block), function(ca.MX, n_in, block)
    # Small and large scales, so every if_else branch (fal zone, fhan zones) is visited.
    for scale in (1e-4, 1e-2, 1.0):
        for x in rng.uniform(-scale, scale, (40, n_in)):
            ref = as_array(block(*x))
            dm = as_array(block(*[ca.DM(v) for v in x]))
            np.testing.assert_allclose(np.array(f_sx(*x)).ravel(), ref, rtol=1e-13, atol=1e-15)
            np.testing.assert_allclose(np.array(f_mx(*x)).ravel(), ref, rtol=1e-13, atol=1e-15)
            np.testing.assert_allclose(dm, ref, rtol=1e-13, atol=1e-15)


def test_composed_step_generates_c(tmp_path: Path) -> None:
    """TD + ESO + WSEF compose into one SX Function that CasADi can emit as C."""
    g = gains()
    s = ca.SX.sym("s", 5)  # v1, v2, z1, z2, z3
    y, ref = ca.SX.sym("y"), ca.SX.sym("ref")
    _, u = wsef(s[0], s[1], s[2], s[3], s[4], g)
    v_next = td_step(s[0], s[1], ref, g, H)
    z_next = eso_step(s[2], s[3], s[4], y, u, g, H)
    step = ca.Function(
        "adrc_step",
        [s, y, ref],
        [ca.vertcat(*v_next, *z_next), u],
        ["s", "y", "ref"],
        ["s_next", "u"],
    )
    out = step(s=[0.0, 0.0, 0.0, 0.0, 0.0], y=0.0, ref=0.1)
    assert float(out["u"]) == 0.0 and float(out["s_next"][1]) == pytest.approx(g.r * H)
    cg = ca.CodeGenerator("adrc_step.c", {"with_header": True})
    cg.add(step)
    cg.generate(f"{tmp_path}/")  # an absolute prefix: nothing lands in the working directory
    assert "adrc_step" in (tmp_path / "adrc_step.c").read_text()
    assert (tmp_path / "adrc_step.h").is_file()
