"""Tests of adaptive.base_motion: flight-log loading, gap policy, conversions, synthetic flight."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from adaptive.base_motion import (
    BASE_NAMES,
    CSV_COLUMNS,
    BaseMotion,
    at_rest,
    base_motion_from_config,
    filtered_derivative,
    load_flight_csv,
    synthetic_flight,
)

G = 9.80665
PX4_LOG = Path(__file__).resolve().parents[2] / "scenarios" / "data" / "px4_sample_flight.csv"
PHI, THETA, PSI, P, Q, R, PD, QD, RD, AX, AY, AZ = range(12)


def _rot(phi: float, theta: float, psi: float) -> np.ndarray:
    """R_ob = Rz(psi) Ry(theta) Rx(phi), written out independently of the module."""
    c, s = np.cos, np.sin
    rx = np.array([[1, 0, 0], [0, c(phi), -s(phi)], [0, s(phi), c(phi)]])
    ry = np.array([[c(theta), 0, s(theta)], [0, 1, 0], [-s(theta), 0, c(theta)]])
    rz = np.array([[c(psi), -s(psi), 0], [s(psi), c(psi), 0], [0, 0, 1]])
    return rz @ ry @ rx


def _write_log(path: Path, cols: dict[str, np.ndarray]) -> Path:
    names = list(cols)
    lines = [",".join(names)]
    lines += [",".join(format(float(cols[c][i]), ".17g") for c in names)
              for i in range(len(cols[names[0]]))]
    path.write_text("\n".join(lines) + "\n")
    return path


def _rest_columns(n: int, rng: np.random.Generator | None = None) -> dict[str, np.ndarray]:
    """A level log at rest, about 250 Hz (jittered when ``rng`` is given)."""
    step = np.full(n - 1, 0.004) if rng is None else rng.uniform(0.0035, 0.0045, n - 1)
    cols = {c: np.zeros(n) for c in CSV_COLUMNS}
    cols["t_s"] = np.concatenate([[0.0], np.cumsum(step)])
    cols["fz_m_s2"] = np.full(n, -G)
    return cols


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20240611)


@pytest.fixture(scope="module")
def px4() -> BaseMotion:
    return load_flight_csv(PX4_LOG, dt=1e-3, g=G, max_gap=0.1)


# ---------------------------------------------------------------- the shipped PX4 log


def test_px4_log_loads_with_its_gaps_recorded(px4: BaseMotion) -> None:
    assert len(px4) == 68880 and px4.dt == 1e-3 and px4.t_offset == 0.0
    assert px4.values.shape == (68880, 12) and np.all(np.isfinite(px4.values))
    assert "px4_sample_flight.csv" in px4.source
    np.testing.assert_allclose(px4.at(0)[:3], [0.051502, 0.116390, -0.588835], atol=1e-12)
    # 8 spacings over 8 ms (twice the 4 ms median), the 64.8 ms one among them
    assert len(px4.gaps) == 8
    assert (41.236801, 41.301594) in px4.gaps
    assert (0.0, 0.036) in px4.gaps
    spans = np.array([b - a for a, b in px4.gaps])
    assert spans.max() == pytest.approx(0.064793, abs=1e-9) and spans.min() > 0.008


def test_px4_log_signals(px4: BaseMotion) -> None:
    v, t = px4.values, px4.t
    active, rest = (t >= 2.0) & (t < 6.0), t > 15.0
    np.testing.assert_allclose(v[active, P:R + 1].std(axis=0), [1.15, 0.48, 0.64], rtol=0.05)
    # at rest the converted acceleration is the accelerometer bias only: the sign holds
    # (the opposite sign would give a_z = -2 g)
    np.testing.assert_allclose(v[rest, AX:].mean(axis=0), [-0.019, 0.007, 0.101], atol=0.01)
    assert np.abs(v[rest, AX:]).max() < 0.2
    # angular accelerations are the central-difference derivative of the (filtered) rates
    np.testing.assert_allclose(v[:, PD:RD + 1], np.gradient(v[:, P:R + 1], 1e-3, axis=0,
                                                            edge_order=2), atol=1e-9)
    # the 20 Hz filter leaves the gyro signal nearly untouched at the raw sample times
    raw = np.genfromtxt(PX4_LOG, delimiter=",", names=True)
    for j, col in zip((P, Q, R), ("p_rad_s", "q_rad_s", "r_rad_s"), strict=True):
        diff = np.interp(raw["t_s"], t, v[:, j]) - raw[col]
        assert np.sqrt(np.mean(diff**2)) < 0.02


def test_px4_gap_longer_than_max_gap_is_an_error_naming_the_line(px4: BaseMotion) -> None:
    with pytest.raises(ValueError, match=r"px4_sample_flight\.csv.*1 sample gap") as err:
        load_flight_csv(PX4_LOG, dt=1e-3, g=G, max_gap=0.05)
    assert "line 10244 (t_s 41.236801 -> 41.301594 s, 64.8 ms)" in str(err.value)
    with pytest.raises(ValueError, match=r"px4_sample_flight\.csv: 4 sample gap") as err:
        load_flight_csv(PX4_LOG, dt=1e-3, g=G, max_gap=0.03)
    for where in ("line 3 (t_s 0.000000 -> 0.036000 s", "line 11310", "line 12262", "line 10244"):
        assert where in str(err.value)


def test_px4_window_equals_the_rows_of_a_full_load(px4: BaseMotion) -> None:
    part = load_flight_csv(PX4_LOG, dt=1e-3, g=G, max_gap=0.03, start=2.0, duration=4.0)
    assert len(part) == 4001 and part.t_offset == pytest.approx(2.0) and part.gaps == ()
    np.testing.assert_allclose(part.values, px4.values[2000:6001], atol=1e-9)
    sliced = px4.slice(4.0, t0=2.0)
    np.testing.assert_array_equal(sliced.values, px4.values[2000:6001])
    assert sliced.t[0] == 0.0 and sliced.t_offset == pytest.approx(2.0) and sliced.gaps == ()
    near_gap = load_flight_csv(PX4_LOG, dt=1e-3, g=G, max_gap=0.1, start=41.0, duration=1.0)
    assert near_gap.gaps == ((41.236801, 41.301594),)
    assert px4.slice(1.0, t0=41.0).gaps == near_gap.gaps
    with pytest.raises(ValueError, match="exceeds the log.s 68.8792 s"):
        load_flight_csv(PX4_LOG, dt=1e-3, g=G, start=60.0, duration=10.0)



def test_gap_policy_boundaries_are_decided_as_documented(tmp_path: Path) -> None:
    """A spacing of exactly ``max_gap`` is interpolated, one ulp more is an error; a spacing of
    exactly twice the median is not a gap. Binary fractions keep every time exact in the CSV."""
    h = 2.0**-8                      # median spacing 3.90625 ms
    steps = np.full(40, h)
    steps[10] = 2 * h                # exactly twice the median: not a gap (line 13)
    steps[20] = 16 * h               # 62.5 ms: a gap (line 23)
    cols = _rest_columns(41)
    cols["t_s"] = np.concatenate([[0.0], np.cumsum(steps)])
    path = _write_log(tmp_path / "boundary.csv", cols)
    t_before = float(cols["t_s"][20])
    assert t_before == 21 * h and cols["t_s"][21] - t_before == 16 * h  # exact in binary
    bm = load_flight_csv(path, dt=1e-3, g=G, max_gap=16 * h)
    assert bm.gaps == ((t_before, t_before + 16 * h),)
    with pytest.raises(ValueError, match=r"1 sample gap\(s\) longer than max_gap=0.0624999"
                                         r".*line 23 \(t_s 0.082031 -> 0.144531 s, 62.5 ms\)"):
        load_flight_csv(path, dt=1e-3, g=G, max_gap=float(np.nextafter(16 * h, 0.0)))
    steps[10] = 2 * h + 2.0**-40     # just above twice the median: a gap
    cols["t_s"] = np.concatenate([[0.0], np.cumsum(steps)])
    bm = load_flight_csv(_write_log(tmp_path / "two.csv", cols), dt=1e-3, g=G, max_gap=16 * h)
    assert len(bm.gaps) == 2 and bm.gaps[0][0] == 10 * h
# ---------------------------------------------------------------- conversions on written logs


def test_tilted_body_at_rest_converts_to_zero_acceleration(tmp_path: Path, rng) -> None:
    n = 500
    cols = _rest_columns(n, rng)
    phi, theta, psi = 0.2, -0.3, 2.0
    f = -_rot(phi, theta, psi).T @ np.array([0.0, 0.0, G])  # what an accelerometer reads
    for col, val in zip(("phi_rad", "theta_rad", "psi_rad", "fx_m_s2", "fy_m_s2", "fz_m_s2"),
                        (phi, theta, psi, *f), strict=True):
        cols[col] = np.full(n, val)
    bm = load_flight_csv(_write_log(tmp_path / "tilted.csv", cols), dt=1e-3, g=G)
    np.testing.assert_allclose(bm.values[:, :3], np.tile([phi, theta, psi], (len(bm), 1)))
    np.testing.assert_allclose(bm.values[:, 3:], 0.0, atol=1e-9)
    assert abs(f[0] - G * np.sin(theta)) < 1e-12  # nose down: x reads +g sin(theta) < 0


def test_yaw_is_unwrapped_before_interpolation(tmp_path: Path) -> None:
    cols = _rest_columns(251)
    psi = 3.0 + 0.5 * cols["t_s"]  # crosses +pi at t = 0.28 s
    cols["psi_rad"] = np.angle(np.exp(1j * psi))
    cols["r_rad_s"] = np.full(251, 0.5)
    bm = load_flight_csv(_write_log(tmp_path / "yaw.csv", cols), dt=1e-3, g=G)
    np.testing.assert_allclose(bm.values[:, PSI], 3.0 + 0.5 * bm.t, atol=1e-12)
    np.testing.assert_allclose(bm.values[:, R], 0.5, atol=1e-9)
    np.testing.assert_allclose(bm.values[:, RD], 0.0, atol=1e-6)


def test_filtered_derivative_recovers_a_sine_despite_vibration() -> None:
    dt = 1e-3
    t = dt * np.arange(3001)
    w = 2 * np.pi * 2.0
    vib = 0.01 * np.sin(2 * np.pi * 150.0 * t)  # raw central differences add 8.1 per second
    xf, xd = filtered_derivative(np.sin(w * t + 0.7) + vib, dt, cutoff_hz=20.0)
    err = np.abs(xd - w * np.cos(w * t + 0.7))
    inner = slice(200, -200)
    assert err[inner].max() < 2e-4 * w
    assert err.max() < 0.06 * w  # a few per cent within 1/cutoff of the ends
    assert np.abs(xf[inner] - np.sin(w * t[inner] + 0.7)).max() < 2e-5
    assert np.abs(np.gradient(np.sin(w * t) + vib, dt)[inner] - w * np.cos(w * t[inner])).max() > 8
    with pytest.raises(ValueError, match="cutoff_hz=600"):
        filtered_derivative(t, dt, cutoff_hz=600.0)


def test_loader_derives_angular_acceleration_of_a_jittered_sine(tmp_path: Path, rng) -> None:
    cols = _rest_columns(1000, rng)  # about 4 s at 250 Hz
    w, amp = 2 * np.pi * 1.5, 0.5
    cols["q_rad_s"] = amp * np.sin(w * cols["t_s"])
    bm = load_flight_csv(_write_log(tmp_path / "sine.csv", cols), dt=1e-3, g=G)
    inner = (bm.t > 0.3) & (bm.t < bm.duration - 0.3)
    err = bm.values[inner, QD] - amp * w * np.cos(w * bm.t[inner])
    assert np.abs(err).max() < 1e-3 * amp * w
    assert np.abs(bm.values[inner, Q] - amp * np.sin(w * bm.t[inner])).max() < 1e-3 * amp


# ---------------------------------------------------------------- validation of logs

def _edit(cols: dict[str, np.ndarray], row: int, col: str, value: float) -> None:
    cols[col] = cols[col].copy()
    cols[col][row] = value


def _bad_log(kind: str, path: Path) -> Path:
    cols = _rest_columns(30)
    if kind == "missing column":
        del cols["q_rad_s"]
    elif kind == "misnamed column":
        cols["fz"] = cols.pop("fz_m_s2")
    elif kind == "nan":
        _edit(cols, 5, "theta_rad", np.nan)  # data row 5 is line 7
    elif kind == "time not increasing":
        _edit(cols, 10, "t_s", cols["t_s"][9])  # line 12
    elif kind == "degrees":
        _edit(cols, 3, "phi_rad", 22.0)  # line 5
    elif kind == "rate":
        _edit(cols, 4, "p_rad_s", 50.0)  # line 6
    elif kind == "long gap":
        cols["t_s"] = cols["t_s"] + np.where(np.arange(30) >= 13, 0.2, 0.0)  # before line 15
    elif kind == "too few rows":
        cols = {c: v[:5] for c, v in cols.items()}
    _write_log(path, cols)
    if kind == "non-numeric":
        lines = path.read_text().splitlines()
        fields = lines[8].split(",")
        fields[CSV_COLUMNS.index("r_rad_s")] = "abc"
        lines[8] = ",".join(fields)  # line 9
        path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize(("kind", "expected"), [
    ("missing column", r"line 1 \(header\): missing columns \['q_rad_s'\]; expected exactly"),
    ("misnamed column", r"missing columns \['fz_m_s2'\]; unexpected columns \[\"'fz' \(column 10\)"),
    ("nan", r"line 7, column 'theta_rad': non-finite value nan"),
    ("non-numeric", r"line 9, column 'r_rad_s': non-numeric value 'abc'"),
    ("time not increasing", r"line 12, column 't_s': time 0.036 s not after 0.036 s at line 11"),
    ("degrees", r"line 5, column 'phi_rad': value 22.0 outside \[-3.142, 3.142\].*degrees"),
    ("rate", r"line 6, column 'p_rad_s': value 50.0 outside \[-35, 35\]"),
    ("long gap", r"1 sample gap\(s\) longer than max_gap=0.1 s: line 15 \(t_s 0.048"),
    ("too few rows", r"5 data rows, need at least 10"),
])
def test_bad_logs_raise_naming_file_and_line(tmp_path: Path, kind: str, expected: str) -> None:
    path = _bad_log(kind, tmp_path / "bad_log.csv")
    with pytest.raises(ValueError, match=expected) as err:
        load_flight_csv(path, dt=1e-3, g=G, max_gap=0.1)
    assert str(err.value).startswith(str(path))


# ---------------------------------------------------------------- synthetic flight


@pytest.fixture(scope="module")
def flight() -> BaseMotion:
    return synthetic_flight(duration=5.0, dt=1e-3, seed=3)


def test_synthetic_rates_follow_euler_kinematics(flight: BaseMotion) -> None:
    dt, v = flight.dt, flight.values
    ang_dot = np.gradient(v[:, :3], dt, axis=0)[1:-1]
    phi, theta = v[1:-1, PHI], v[1:-1, THETA]
    fd, td, sd = ang_dot.T
    rates = np.stack([fd - np.sin(theta) * sd,
                      np.cos(phi) * td + np.sin(phi) * np.cos(theta) * sd,
                      -np.sin(phi) * td + np.cos(phi) * np.cos(theta) * sd], axis=1)
    np.testing.assert_allclose(v[1:-1, P:R + 1], rates, atol=2e-5)
    # independently: skew(omega_b) = R_ob^T dR_ob/dt
    for k in (100, 2345, 4900):
        rdot = (_rot(*v[k + 1, :3]) - _rot(*v[k - 1, :3])) / (2 * dt)
        omega = _rot(*v[k, :3]).T @ rdot
        np.testing.assert_allclose([omega[2, 1], omega[0, 2], omega[1, 0]], v[k, P:R + 1],
                                   atol=2e-5)
        np.testing.assert_allclose(omega + omega.T, 0.0, atol=2e-5)


def test_synthetic_angular_acceleration_is_the_derivative_of_the_rates(flight) -> None:
    fd = np.gradient(flight.values[:, P:R + 1], flight.dt, axis=0)[1:-1]
    scale = np.abs(flight.values[:, PD:RD + 1]).max()
    assert 1.0 < scale < 20.0
    np.testing.assert_allclose(flight.values[1:-1, PD:RD + 1], fd, atol=1e-4 * scale)


def test_synthetic_levels_match_the_documented_numbers() -> None:
    v = synthetic_flight(duration=200.0, dt=5e-3, seed=11).values
    rms = v.std(axis=0)
    np.testing.assert_allclose(rms[[PHI, THETA]], [0.050, 0.035], rtol=0.15)
    np.testing.assert_allclose(rms[AX:], [0.25, 0.25, 0.40], rtol=0.05)
    assert np.all((rms[P:R + 1] > 0.1) & (rms[P:R + 1] < 0.35))
    assert np.abs(v[:, P:R + 1]).max() < 1.2  # "body rates up to about 1 rad/s"
    assert 0.5 < np.abs(v[:, AX:]).max() < 2.5
    assert abs(v[-1, PSI] - v[0, PSI]) < 0.005 * 200 + 0.2  # bounded yaw drift


def test_synthetic_is_seeded_and_scales_with_intensity(flight: BaseMotion) -> None:
    again = synthetic_flight(duration=5.0, dt=1e-3, seed=3)
    np.testing.assert_array_equal(again.values, flight.values)
    other = synthetic_flight(duration=5.0, dt=1e-3, seed=4)
    assert np.abs(other.values - flight.values).max() > 0.01
    double = synthetic_flight(duration=5.0, dt=1e-3, seed=3, intensity=2.0)
    cols = [PHI, THETA, PSI, AX, AY, AZ]
    np.testing.assert_allclose(double.values[:, cols], 2 * flight.values[:, cols], rtol=1e-12)
    np.testing.assert_array_equal(synthetic_flight(1.0, 1e-3, 3, intensity=0.0).values, 0.0)
    with pytest.raises(ValueError, match="does not resolve 60"):
        synthetic_flight(duration=1.0, dt=0.01, seed=3)


# ---------------------------------------------------------------- the container


def test_at_rest_and_container_behaviour() -> None:
    bm = at_rest(duration=1.0, dt=1e-3)
    assert len(bm) == 1001 and bm.duration == pytest.approx(1.0) and bm.source == "rest"
    assert np.all(bm.to_array() == 0.0) and bm.at(500).shape == (12,) and len(BASE_NAMES) == 12
    with pytest.raises(ValueError, match="read-only"):
        bm.values[0, 0] = 1.0
    copy = bm.to_array()
    copy[0, 0] = 1.0  # a writable copy
    assert bm.values[0, 0] == 0.0


def test_interp_and_slice(flight: BaseMotion) -> None:
    mid = flight.interp(0.0025)
    np.testing.assert_allclose(mid, 0.5 * (flight.at(2) + flight.at(3)), rtol=1e-12)
    np.testing.assert_array_equal(flight.interp(5.0), flight.at(-1))
    part = flight.slice(1.0, t0=2.0)
    assert len(part) == 1001 and part.t_offset == pytest.approx(2.0)
    np.testing.assert_array_equal(part.values, flight.values[2000:3001])
    with pytest.raises(ValueError, match="outside"):
        flight.interp(5.1)
    with pytest.raises(ValueError, match="grid-aligned"):
        flight.slice(1.0, t0=4.5)
    with pytest.raises(ValueError, match="grid-aligned"):
        flight.slice(1.0, t0=0.0005)


@pytest.mark.parametrize(("change", "expected"), [
    ({"values": np.zeros((11, 11))}, r"shape \(11, 12\)"),
    ({"values": np.full((11, 12), np.nan)}, "non-finite phi"),
    ({"t": np.linspace(0.0, 0.011, 11)}, "uniform grid"),
    ({"dt": -1.0}, "positive"),
    ({"gaps": ((1.0, 0.5),)}, "start < end"),
    ({"source": ""}, "non-empty"),
])
def test_base_motion_validates(change: dict, expected: str) -> None:
    args = {"t": 1e-3 * np.arange(11), "values": np.zeros((11, 12)), "dt": 1e-3, "source": "x"}
    with pytest.raises(ValueError, match=expected):
        BaseMotion(**{**args, **change})


# ---------------------------------------------------------------- scenario configuration


def test_config_builds_each_kind(tmp_path: Path) -> None:
    rest = base_motion_from_config({"kind": "rest"}, dt=1e-3, duration=0.5, g=G, source="s.toml")
    np.testing.assert_array_equal(rest.values, at_rest(0.5, 1e-3).values)
    syn = base_motion_from_config({"kind": "synthetic", "seed": 7, "intensity": 0.5}, dt=1e-3,
                                  duration=0.5, g=G, source="s.toml")
    np.testing.assert_array_equal(syn.values, synthetic_flight(0.5, 1e-3, 7, 0.5).values)
    (tmp_path / "logs").mkdir()
    _write_log(tmp_path / "logs" / "rest.csv", _rest_columns(300))
    cfg = {"kind": "flight_csv", "path": "logs/rest.csv", "start_s": 0.2, "max_gap_s": 0.1}
    log = base_motion_from_config(cfg, dt=1e-3, duration=0.5, g=G, source="s.toml",
                                  base_dir=tmp_path)
    assert len(log) == 501 and log.t_offset == pytest.approx(0.2)
    assert str(tmp_path / "logs" / "rest.csv") in log.source
    np.testing.assert_allclose(log.values, 0.0, atol=1e-12)


@pytest.mark.parametrize(("cfg", "field"), [
    ({"kind": "wind"}, r"ex\.toml: base_motion\.kind = 'wind'; allowed: \['flight_csv', 'rest'"),
    ({"seed": 1}, r"base_motion\.kind = None; allowed"),
    ({"kind": "synthetic", "seed": 1}, r"missing field\(s\) \['intensity'\]"),
    ({"kind": "synthetic", "seed": 1, "intensity": 1.0, "amplitude": 2.0}, "'amplitude'"),
    ({"kind": "rest", "seed": 1}, r"unknown field\(s\) \['seed'\]"),
    ({"kind": "synthetic", "seed": "1", "intensity": 1.0}, r"base_motion\.seed = '1' must be a whole number"),
    ({"kind": "synthetic", "seed": 1, "intensity": -1.0}, r"base_motion\.intensity = -1\.0 out of range \[0, inf\)"),
    ({"kind": "flight_csv", "path": "x.csv", "start_s": 0.0}, r"\['max_gap_s'\]"),
    ({"kind": "flight_csv", "path": "none.csv", "start_s": 0.0, "max_gap_s": 0.1},
     r"base_motion\.path = 'none\.csv': no such file"),
    ({"kind": "flight_csv", "path": 3, "start_s": 0.0, "max_gap_s": 0.1}, r"base_motion\.path = 3 must be a string"),
    ({"kind": "flight_csv", "path": "x.csv", "start_s": 0.0, "max_gap_s": 0.0}, r"base_motion\.max_gap_s = 0\.0 out of range \(0, inf\) s"),
])
def test_config_errors_name_source_and_field(tmp_path: Path, cfg: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field) as err:
        base_motion_from_config(cfg, dt=1e-3, duration=0.5, g=G, source="ex.toml: base_motion",
                                base_dir=tmp_path)
    assert str(err.value).startswith("ex.toml: base_motion")


def test_config_relative_path_needs_base_dir() -> None:
    cfg = {"kind": "flight_csv", "path": "logs/f.csv", "start_s": 0.0, "max_gap_s": 0.1}
    with pytest.raises(ValueError, match="ex.toml.path = 'logs/f.csv': a relative path needs base_dir"):
        base_motion_from_config(cfg, dt=1e-3, duration=0.5, g=G, source="ex.toml")


@pytest.mark.parametrize(("scale", "likely"), [
    (1 / G, r"median \|f\| = 1 m/s\^2 .*specific force in g instead of m/s\^2"),
    (0.0, r"median \|f\| = 0 m/s\^2 .*gravity already removed"),
    (3.28084, r"median \|f\| = 32\.17 m/s\^2 .*a unit other than m/s\^2"),
])
def test_specific_force_unit_is_checked_by_its_median(tmp_path: Path, scale: float,
                                                      likely: str) -> None:
    """A log at rest reads |f| = g; one in g (or feet, or without gravity) passes the fixed
    16 g bound but not the median."""
    cols = _rest_columns(30)
    cols["fz_m_s2"] = cols["fz_m_s2"] * scale
    path = _write_log(tmp_path / "units.csv", cols)
    with pytest.raises(ValueError, match=r"units\.csv: columns 'fx_m_s2', 'fy_m_s2', 'fz_m_s2'"
                                         r": " + likely):
        load_flight_csv(path, dt=1e-3, g=G)
    assert load_flight_csv(path, dt=1e-3, g=0.0).values.shape == (117, 12)  # no gravity to match
