"""Tests of adaptive.motor: PI current loop, saturation, anti-windup, RK4 sub-stepping."""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest

from adaptive.hardware import TABLE_DIR
from adaptive.motor import (
    RK4_STABILITY_LIMIT,
    MotorParams,
    current_command,
    motor_rhs,
    motor_torque,
    motor_voltage,
    motors_from_table,
    stable_substeps,
)
from codegen.validation import read_table

TABLE = read_table(TABLE_DIR / "paper_hardware.toml")["motor"]
AZ = MotorParams.from_dict(TABLE["azimuth"], "default [azimuth]")
EL = MotorParams.from_dict(TABLE["elevation"], "default [elevation]")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20240611)


def rk4_map(motor: MotorParams, h: float, n_steps: int, anti_windup: bool = True) -> ca.Function:
    """``n_steps`` RK4 steps of size h of the motor states x = [i, xi] under inputs u = [i_cmd,
    omega] (one column per step); returns the states after each step, shape (2, n_steps)."""
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 2)

    def f(z: ca.SX) -> ca.SX:
        return ca.vertcat(*motor_rhs(z[0], z[1], u[0], u[1], motor, anti_windup=anti_windup))

    k1 = f(x)
    k2 = f(x + h / 2 * k1)
    k3 = f(x + h / 2 * k2)
    k4 = f(x + h * k3)
    step = ca.Function("step", [x, u], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)],
                       ["x", "u"], ["x_next"])
    return step.mapaccum(n_steps)


def simulate(motor: MotorParams, h: float, i_cmd: np.ndarray, omega: np.ndarray,
             x0: tuple[float, float] = (0.0, 0.0), anti_windup: bool = True) -> np.ndarray:
    """States (2, N) after each step for per-step inputs i_cmd (N,), omega (N,)."""
    F = rk4_map(motor, h, i_cmd.size, anti_windup)
    return np.array(F(ca.DM(x0), ca.DM(np.vstack([i_cmd, omega]))))


# --- parameters -------------------------------------------------------------------------------

def test_defaults_sized_for_the_gimbal() -> None:
    for m in (AZ, EL):
        assert m.torque_limit >= 0.3                    # peak torque of the brief
        assert m.kp == pytest.approx(m.inductance * m.current_bandwidth, rel=1e-15)
        assert m.ki == pytest.approx(m.resistance * m.current_bandwidth, rel=1e-15)
        assert m.electrical_time_constant == pytest.approx(4e-4)
        # R i_max + k_e * 11 rad/s (FOR sweep) leaves voltage headroom
        assert m.resistance * m.i_max + m.k_e * 11.0 < 0.5 * m.v_max
    assert set(motors_from_table(TABLE)) == {"azimuth", "elevation"}


def test_round_trip_and_errors() -> None:
    assert MotorParams.from_dict(AZ.to_dict()) == AZ
    bad = dict(TABLE["azimuth"], inductance=-1.0)
    with pytest.raises(ValueError, match=r"tbl\.toml\.inductance = -1\.0 out of range \(0, 1\] H"):
        MotorParams.from_dict(bad, "tbl.toml")
    with pytest.raises(ValueError, match="tbl.toml: missing .*'k_e'"):
        MotorParams.from_dict({k: v for k, v in TABLE["azimuth"].items() if k != "k_e"},
                              "tbl.toml")
    with pytest.raises(ValueError, match="tbl.toml: unknown .*'gear_ratio'"):
        MotorParams.from_dict(dict(TABLE["azimuth"], gear_ratio=1.0), "tbl.toml")
    with pytest.raises(ValueError, match="v_max = nan"):
        dataclasses.replace(AZ, v_max=math.nan)
    with pytest.raises(ValueError, match="MotorParams.k_t = '0.2' must be a number"):
        dataclasses.replace(AZ, k_t="0.2")
    with pytest.raises(ValueError, match=r"tbl\.toml: missing field\(s\) \['elevation'\]"):
        motors_from_table({"azimuth": TABLE["azimuth"]}, "tbl.toml")


# --- pure functions: numbers and CasADi twins -------------------------------------------------

def test_current_command_clips() -> None:
    i_max, k_t = AZ.i_max, AZ.k_t
    assert current_command(0.1, AZ) == pytest.approx((0.1 / k_t, 0.1))
    assert current_command(10.0, AZ) == (i_max, k_t * i_max)
    assert current_command(-10.0, AZ) == (-i_max, -k_t * i_max)
    tau = ca.SX.sym("tau")
    f = ca.Function("cc", [tau], list(current_command(tau, AZ)))
    for t in (-1.0, -0.3, 0.0, 0.2, 0.7):
        i_c, t_s = f(t)
        assert float(i_c) == pytest.approx(np.clip(t / k_t, -i_max, i_max), abs=1e-15)
        assert float(t_s) == pytest.approx(k_t * np.clip(t / k_t, -i_max, i_max), abs=1e-15)
    assert motor_torque(2.0, AZ) == pytest.approx(2.0 * k_t)


@pytest.mark.parametrize("sym", [ca.SX, ca.MX])
@pytest.mark.parametrize("anti_windup", [True, False])
def test_rhs_numeric_matches_symbolic(sym: type, anti_windup: bool,
                                      rng: np.random.Generator) -> None:
    x = sym.sym("x", 4)
    f = ca.Function("rhs", [x], [ca.vertcat(*motor_rhs(x[0], x[1], x[2], x[3], EL,
                                                       anti_windup=anti_windup))])
    for _ in range(200):   # covers unsaturated and both saturated directions
        i, xi, i_cmd, omega = rng.uniform([-3, -6e-3, -3, -150], [3, 6e-3, 3, 150])
        num = motor_rhs(float(i), float(xi), float(i_cmd), float(omega), EL,
                        anti_windup=anti_windup)
        assert all(isinstance(v, float) for v in num)
        np.testing.assert_allclose(np.array(f([i, xi, i_cmd, omega])).ravel(), num,
                                   rtol=1e-12, atol=1e-12)


def test_voltage_limited(rng: np.random.Generator) -> None:
    for _ in range(200):
        i, xi, i_cmd, omega = rng.uniform([-3, -1e-2, -3, -150], [3, 1e-2, 3, 150])
        v, v_u = motor_voltage(i, xi, i_cmd, AZ)
        assert abs(v) <= AZ.v_max
        assert v == pytest.approx(np.clip(v_u, -AZ.v_max, AZ.v_max))
        di, _ = motor_rhs(i, xi, i_cmd, omega, AZ)   # L di/dt + R i + k_e w is the clipped V
        assert AZ.inductance * di + AZ.resistance * i + AZ.k_e * omega == pytest.approx(v)


# --- closed current loop integrated by RK4 ----------------------------------------------------

@pytest.mark.parametrize("motor", [AZ, EL], ids=["azimuth", "elevation"])
def test_unsaturated_step_is_first_order(motor: MotorParams) -> None:
    h, n = 1e-6, 4000                        # w_c h = 3e-3; 4 ms = 12.6 time constants
    x = simulate(motor, h, np.full(n, 1.0), np.zeros(n))
    t = h * np.arange(1, n + 1)
    err = np.max(np.abs(x[0] - (1.0 - np.exp(-motor.current_bandwidth * t))))
    assert err < 1e-4
    assert err < 1e-9                        # measured ~1e-13: pole-zero cancellation is exact
    v, _ = motor_voltage(x[0], x[1], 1.0, motor)
    assert np.max(np.abs(np.array(v))) < motor.v_max   # really unsaturated


def test_integral_action_rejects_back_emf() -> None:
    omega, i_cmd = 20.0, 1.0                 # k_e w = 4 V, well inside the 24 V limit
    x = simulate(AZ, 1e-5, np.full(3000, i_cmd), np.full(3000, omega))
    assert abs(x[0, -1] - i_cmd) < 1e-9
    # the integrator supplies R i + k_e w at steady state
    assert AZ.ki * x[1, -1] == pytest.approx(AZ.resistance * i_cmd + AZ.k_e * omega, rel=1e-9)


def _windup_run(anti_windup: bool) -> np.ndarray:
    """w = 100 rad/s throughout (back-emf 20 V). 100 ms of i_cmd = 2 A, which the 24 V limit
    cannot reach (V saturates, i -> (24 - 20)/2.5 = 1.6 A), then 100 ms of i_cmd = 1 A, which
    needs only 22.5 V."""
    n = 10000
    i_cmd = np.concatenate([np.full(n, 2.0), np.full(n, 1.0)])
    return simulate(AZ, 1e-5, i_cmd, np.full(2 * n, 100.0), anti_windup=anti_windup)


def _recovery_time(x: np.ndarray, n1: int, h: float = 1e-5, tol: float = 0.01) -> float:
    """Time after the command drop until |i - 1 A| stays below tol [s]."""
    late = np.flatnonzero(np.abs(x[0, n1:] - 1.0) > tol)
    return 0.0 if late.size == 0 else (late[-1] + 1) * h


def test_anti_windup_bounds_integrator_and_recovery() -> None:
    n1 = 10000
    aw, plain = _windup_run(True), _windup_run(False)
    # saturated phase: the current settles where the voltage limit puts it
    v_lim_current = (AZ.v_max - AZ.k_e * 100.0) / AZ.resistance
    assert aw[0, n1 - 1] == pytest.approx(v_lim_current, rel=1e-6)
    assert plain[0, n1 - 1] == pytest.approx(v_lim_current, rel=1e-6)
    # derived bound |ki xi| <= v_max (+ one sub-step of integration, |e| h <= 2 A * 1e-5 s)
    xi_bound = AZ.v_max / AZ.ki + 2.0 * 1e-5
    assert np.max(np.abs(aw[1])) <= xi_bound
    assert plain[1, n1 - 1] > 10 * xi_bound           # the plain PI winds up (measured 14x)
    # after the drop to a reachable command: anti-windup recovers within the loop's own
    # time scale, the plain PI stays saturated until its integrator unwinds (~66 ms here)
    t_aw, t_plain = _recovery_time(aw, n1), _recovery_time(plain, n1)
    assert t_aw < 3e-3                                # measured 1.9 ms (plain: 67.6 ms)
    assert t_plain > 50e-3
    assert np.min(aw[0, n1:] - 1.0) > -0.1            # small undershoot (measured -0.058 A)
    assert abs(aw[0, -1] - 1.0) < 1e-9


# --- RK4 sub-stepping -------------------------------------------------------------------------

def test_stable_substeps_smallest_n() -> None:
    lam = max(AZ.current_bandwidth, AZ.resistance / AZ.inductance,
              EL.current_bandwidth, EL.resistance / EL.inductance)
    for dt in (1e-4, 5e-4, 1e-3, 2e-3):
        for target in (0.5, 1.0, 2.0, RK4_STABILITY_LIMIT):
            n = stable_substeps([AZ, EL], dt, target)
            assert lam * dt / n <= target
            assert n == 1 or lam * dt / (n - 1) > target
    assert stable_substeps([AZ, EL], 1e-3) == 4
    # the open-loop R/L pole counts too when it is the faster one
    slow_loop = dataclasses.replace(AZ, current_bandwidth=100.0)   # R/L = 2500 rad/s
    assert stable_substeps([slow_loop], 1e-3) == 3
    for args in (([], 1e-3), ([AZ], 0.0), ([AZ], 1e-3, 3.0)):
        with pytest.raises(ValueError, match="stable_substeps"):
            stable_substeps(*args)


def test_rk4_with_substeps_stable_and_without_unstable() -> None:
    dt, n_ctrl = 1e-3, 30
    n_ok = stable_substeps([AZ, EL], dt)
    i_cmd = 0.01                           # small: the loop stays linear while diverging
    # n = 4: |lam| h = 0.785, converges to the command
    x = simulate(AZ, dt / n_ok, np.full(n_ctrl * n_ok, i_cmd), np.zeros(n_ctrl * n_ok))
    assert abs(x[0, -1] - i_cmd) < 1e-12 * max(1.0, i_cmd)
    # n = 1: |lam| h = w_c dt = 3.14 > 2.785 (RK4 factor 1.68 per step): the error explodes
    assert AZ.current_bandwidth * dt > RK4_STABILITY_LIMIT
    x1 = simulate(AZ, dt, np.full(n_ctrl, i_cmd), np.zeros(n_ctrl))
    err = np.abs(x1[0] - i_cmd)
    assert err[9] > 100 * i_cmd            # ~1.68^10 = 180 times the step
    assert np.all(np.diff(err[:10]) > 0)


@pytest.mark.parametrize(("old", "new", "pattern"), [
    ("k_e = 0.20 ", "k_e = 20.94 ",  # 0.2 V s/rad in V/krpm
     r"motor\.azimuth\.k_e: k_t = 0\.2 N m/A and k_e = 20\.94 V s/rad differ by a factor "
     r"0\.00955 .*k_e in V/krpm"),
    ("inductance = 1.0e-3", "inductance = 1.0",  # 1 mH written as 1 H
     r"motor\.azimuth\.inductance: L / R = 1 H / 2\.5 ohm = 0\.4 s outside .*in mH written "
     r"as H\?"),
])
def test_motor_unit_mistakes_are_caught_by_consistency(tmp_path, old, new, pattern) -> None:
    """Each value passes its own range; k_t against k_e and L against R do not."""
    from adaptive.hardware import load_hardware
    from codegen import ParameterError, UnusualScaleWarning

    text = (TABLE_DIR / "paper_hardware.toml").read_text()
    assert old in text
    path = tmp_path / "hw.toml"
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(ParameterError, match=r"^hw\.toml: " + pattern) as err:
        load_hardware(path)
    assert str(err.value).endswith("(set allow_unusual_scale = true to run it anyway)")
    path.write_text(path.read_text().replace("allow_unusual_scale = false",
                                             "allow_unusual_scale = true"))
    with pytest.warns(UnusualScaleWarning, match="UNUSUAL SCALE") as seen:
        load_hardware(path)
    line = path.read_text().splitlines()[seen[0].lineno - 1]
    assert seen[0].filename == str(path) and line.startswith(new.split(" =")[0])
