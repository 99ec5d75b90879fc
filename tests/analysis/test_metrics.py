"""Tests of analysis.metrics against closed forms on synthetic SimResults."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from adaptive.results import AXES, SimResult
from analysis.metrics import (
    METRIC_NAMES,
    contact_onsets,
    improvement_percent,
    metrics_table,
    mte,
    settling_time,
    tracking_metrics,
)

DEG = math.pi / 180.0


def make_result(t: np.ndarray, err_deg: np.ndarray, *, ref_deg: np.ndarray | None = None,
                tau: np.ndarray | None = None, current: np.ndarray | None = None,
                contact: np.ndarray | None = None, status: str = "ok") -> SimResult:
    """A SimResult whose tracking error ref - q is ``err_deg`` [deg], shape (N, 2)."""
    n = t.size
    if ref_deg is None:  # a non-trivial reference, so the test sees ref - q and not -q
        ref_deg = np.column_stack([5.0 * np.sin(2 * np.pi * t), 3.0 * np.cos(2 * np.pi * t)])
    ref = ref_deg * DEG
    q = ref - err_deg * DEG
    zeros = np.zeros((n, 2))
    signals = {
        "ref": ref, "q": q, "qd": zeros, "y": q, "tau_cmd": zeros,
        "tau_motor": zeros if tau is None else tau, "tau_dist": zeros, "tau_stop": zeros,
        "current": zeros if current is None else current,
        "contact": zeros if contact is None else contact.astype(float),
        "u": zeros, "z3": zeros,
    }
    return SimResult(t=t, signals=signals, meta={"controller": "test"}, status=status,
                     message="q left bounds at t = 1 s" if status == "diverged" else "")


def sine_result(amp: tuple[float, float], n_per_period: int, periods: int = 3,
                freq: float = 2.0) -> tuple[SimResult, np.ndarray]:
    """Error A_az sin(wt), A_el cos(wt) over whole periods, n_per_period samples each."""
    n = n_per_period * periods
    t = np.arange(n) / (n_per_period * freq)
    w = 2 * np.pi * freq
    err = np.column_stack([amp[0] * np.sin(w * t), amp[1] * np.cos(w * t)])
    return make_result(t, err), t


# --- MTE, RMS, max ------------------------------------------------------------------------


def test_mte_of_sine_is_2a_over_pi():
    amp = (0.7, 0.25)
    res, _ = sine_result(amp, n_per_period=100_000)
    m = mte(res)
    assert set(m) == set(AXES)
    for axis, a in zip(AXES, amp, strict=True):
        assert m[axis] == pytest.approx(2 * a / math.pi, rel=1e-9, abs=0)
        assert mte(res, axis) == m[axis]


def test_mte_discrete_closed_form_at_paper_step():
    """At dt = 1 ms, 1 Hz: the sample mean of |sin(2 pi k/N)| is exactly 2 cot(pi/N) / N."""
    n = 1000
    res, _ = sine_result((1.0, 1.0), n_per_period=n, periods=5, freq=1.0)
    expected = 2.0 / math.tan(math.pi / n) / n
    assert mte(res, "azimuth") == pytest.approx(expected, rel=1e-12)
    assert mte(res, "elevation") == pytest.approx(expected, rel=1e-12)


def test_rms_and_max_of_sine():
    amp = (0.7, 0.25)
    res, _ = sine_result(amp, n_per_period=1000)
    m = tracking_metrics(res)
    for axis, a in zip(AXES, amp, strict=True):
        assert m["rms_err_deg"][axis] == pytest.approx(a / math.sqrt(2), rel=1e-9)
        assert m["max_err_deg"][axis] == pytest.approx(a, rel=1e-9)
        assert m["mte_deg"][axis] == pytest.approx(mte(res, axis), rel=1e-15)


def test_start_restricts_the_window():
    t = np.arange(2000) * 1e-3
    err = np.where(t[:, None] < 1.0, [[1.0, -2.0]], [[0.1, -0.3]])
    res = make_result(t, err)
    assert mte(res, start=1.0) == pytest.approx({"azimuth": 0.1, "elevation": 0.3})
    assert mte(res) == pytest.approx({"azimuth": 0.55, "elevation": 1.15})
    m = tracking_metrics(res, start=1.0)
    assert m["max_err_deg"] == pytest.approx({"azimuth": 0.1, "elevation": 0.3})


# --- settling -------------------------------------------------------------------------------


def test_settling_of_exponential_decay():
    dt, e0, tau, tol = 1e-3, 2.0, 0.1, 0.05
    t = np.arange(3000) * dt
    err = np.column_stack([e0 * np.exp(-t / tau), -3 * e0 * np.exp(-t / (2 * tau))])
    m = tracking_metrics(make_result(t, err), settle_tol_deg=tol)
    assert abs(m["settling_s"]["azimuth"] - tau * math.log(e0 / tol)) <= dt
    assert abs(m["settling_s"]["elevation"] - 2 * tau * math.log(3 * e0 / tol)) <= dt


def test_settling_never_and_always():
    t = np.arange(500) * 1e-3
    err = np.column_stack([np.full(t.size, 1.0), np.full(t.size, 0.01)])
    m = tracking_metrics(make_result(t, err), settle_tol_deg=0.05)
    assert m["settling_s"] == {"azimuth": None, "elevation": 0.0}
    # A late excursion resets the settling time to the sample after it.
    e = np.zeros(t.size)
    e[300] = 0.2
    assert settling_time(t, e, 0.05) == pytest.approx(t[301])
    with pytest.raises(ValueError, match="> 0"):
        settling_time(t, e, 0.0)


# --- effort and contacts --------------------------------------------------------------------


def test_effort_metrics():
    res, t = sine_result((0.1, 0.1), n_per_period=1000)
    tau = np.column_stack([0.8 * np.sin(4 * np.pi * t), np.full(t.size, -0.3)])
    cur = np.column_stack([np.full(t.size, 0.5), -1.5 * np.abs(np.sin(4 * np.pi * t))])
    res.signals["tau_motor"] = tau
    res.signals["current"] = cur
    m = tracking_metrics(res)
    assert m["rms_torque_Nm"]["azimuth"] == pytest.approx(0.8 / math.sqrt(2), rel=1e-9)
    assert m["rms_torque_Nm"]["elevation"] == pytest.approx(0.3, rel=1e-12)
    assert m["peak_torque_Nm"] == pytest.approx({"azimuth": 0.8, "elevation": 0.3}, rel=1e-9)
    assert m["peak_current_A"] == pytest.approx({"azimuth": 0.5, "elevation": 1.5}, rel=1e-9)


def test_contact_onsets_counted():
    t = np.arange(5) * 0.1
    contact = np.column_stack([[0, 1, 1, 0, 1], [0, 0, 0, 0, 0]])
    res = make_result(t, np.zeros((5, 2)), contact=contact)
    m = tracking_metrics(res)
    assert m["end_stop_contacts"] == {"azimuth": 2, "elevation": 0}
    assert m["first_contact_s"] == {"azimuth": pytest.approx(0.1), "elevation": None}
    np.testing.assert_allclose(contact_onsets(res)["azimuth"], [0.1, 0.4])
    # Windowing: the contact in progress at start = 0.2 s is not a new onset.
    m2 = tracking_metrics(res, start=0.2)
    assert m2["end_stop_contacts"]["azimuth"] == 1
    assert m2["first_contact_s"]["azimuth"] == pytest.approx(0.4)


def test_contact_at_first_sample_is_an_onset():
    t = np.arange(4) * 0.1
    contact = np.column_stack([[1, 1, 0, 1], [1, 0, 1, 0]])
    m = tracking_metrics(make_result(t, np.zeros((4, 2)), contact=contact))
    assert m["end_stop_contacts"] == {"azimuth": 2, "elevation": 2}
    assert m["first_contact_s"] == {"azimuth": 0.0, "elevation": 0.0}


# --- layout and validation ------------------------------------------------------------------


def test_layout_is_json_serialisable():
    res, _ = sine_result((0.7, 0.25), n_per_period=200)
    m = tracking_metrics(res)
    assert tuple(m) == METRIC_NAMES
    for name in METRIC_NAMES:
        assert tuple(m[name]) == AXES
        for v in m[name].values():
            assert v is None or type(v) in (float, int)
    assert json.loads(json.dumps(m, allow_nan=False)) == m


def test_diverged_run_is_refused_unless_allowed():
    res, _ = sine_result((0.7, 0.25), n_per_period=200)
    res.status = "diverged"
    res.message = "q left bounds at t = 1 s"
    with pytest.raises(ValueError, match="diverged"):
        tracking_metrics(res)
    with pytest.raises(ValueError, match="diverged"):
        mte(res)
    assert tracking_metrics(res, allow_diverged=True)["mte_deg"] == mte(res, allow_diverged=True)


@pytest.mark.parametrize("case, match", [
    ("missing", "no 'current' channel"),
    ("nan", "not finite at t = "),
    ("late_start", "no samples at or after start"),
    ("bad_axis", "axis must be one of"),
    ("shape", r"shape \(10,\), expected \(N, 2\)"),
])
def test_bad_inputs_raise(case, match):
    t = np.arange(10) * 1e-3
    res = make_result(t, np.zeros((10, 2)))
    with pytest.raises(ValueError, match=match):
        if case == "missing":
            del res.signals["current"]
            tracking_metrics(res)
        elif case == "nan":
            res.signals["q"][3, 1] = np.nan
            mte(res)
        elif case == "late_start":
            tracking_metrics(res, start=1.0)
        elif case == "bad_axis":
            mte(res, "roll")
        else:
            res.signals["q"] = res.signals["q"][:, 0]
            mte(res)


# --- % decrease and tables ------------------------------------------------------------------


def test_improvement_percent_scalar_and_dict():
    assert improvement_percent(0.09, 0.02) == pytest.approx(77.7777777777, rel=1e-10)
    assert improvement_percent(0.16, 0.023) == pytest.approx(85.625)
    assert improvement_percent(0.1, 0.2) == pytest.approx(-100.0)
    d = improvement_percent({"azimuth": 0.09, "elevation": 0.1},
                            {"azimuth": 0.05, "elevation": 0.1})
    assert d == pytest.approx({"azimuth": 100 * 0.04 / 0.09, "elevation": 0.0})


@pytest.mark.parametrize("base, new, exc, match", [
    (0.0, 0.02, ValueError, "non-positive baseline"),
    (-0.1, 0.02, ValueError, "non-positive baseline"),
    (float("nan"), 0.02, ValueError, "finite positive"),
    (0.1, float("inf"), ValueError, "new value must be finite"),
    ({"azimuth": 0.1}, 0.02, TypeError, "must be one too"),
    (0.1, {"azimuth": 0.1}, TypeError, "must be one too"),
    ({"azimuth": 0.1}, {"elevation": 0.1}, ValueError, "keys differ"),
])
def test_improvement_percent_errors(base, new, exc, match):
    with pytest.raises(exc, match=match):
        improvement_percent(base, new)


def _rows() -> dict[str, dict]:
    def row(az: float, el: float) -> dict:
        return {"mte_deg": {"azimuth": az, "elevation": el},
                "settling_s": {"azimuth": 0.5, "elevation": None}}
    return {"adrc": row(0.09, 0.16), "nn_adrc": row(0.02, 0.023), "ctm_adrc": row(0.05, 0.095)}


def test_metrics_table_contents():
    table = metrics_table(_rows())
    lines = table.strip().splitlines()
    assert len(lines) == 6  # header, rule, 2 MTE rows, 2 % rows
    assert all(name in lines[0] for name in ("adrc", "nn_adrc", "ctm_adrc"))
    assert lines[2].split("|")[2:5] == [" 0.0900 ", " 0.0200 ", " 0.0500 "]
    assert "MTE [deg], azimuth" in lines[2] and "elevation" in lines[3]
    assert "77.8%" in lines[4] and "44.4%" in lines[4] and "\u2014" in lines[4]
    assert "85.6%" in lines[5] and "40.6%" in lines[5]
    assert all(line.count("|") == 5 for line in lines)


def test_metrics_table_other_baseline_metric_and_errors():
    table = metrics_table(_rows(), metric="settling_s", baseline="nn_adrc")
    assert "settling [s]" in table and "n/a" in table and "0.500" in table
    assert "vs nn_adrc" in table
    with pytest.raises(ValueError, match="baseline 'pid'"):
        metrics_table(_rows(), baseline="pid")
    with pytest.raises(ValueError, match="no metric 'rms_err_deg'"):
        metrics_table(_rows(), metric="rms_err_deg")
