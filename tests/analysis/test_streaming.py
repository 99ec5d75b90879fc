"""Incremental metrics and envelopes against the batch functions on the same samples."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from numpy.typing import NDArray

from adaptive.results import SimResult
from analysis.metrics import tracking_metrics
from analysis.streaming import BlockSink, Envelope, MetricsAccumulator, ThreadSink, window_drift

DT = 1e-3


def _result(rng: np.random.Generator, n: int) -> SimResult:
    """Random signals with a decaying error, end-stop contacts (one at the first sample) and
    an error that settles, so every metric has something to find."""
    t = np.arange(n, dtype=np.float64) * DT
    ref = 0.1 * np.sin(2 * np.pi * np.outer(t, [1.0, 1.3]))
    err = np.deg2rad(0.3) * np.exp(-t / 0.4)[:, None] * rng.standard_normal((n, 2))
    contact = np.zeros((n, 2))
    contact[0:3, 1] = 1.0
    for k in rng.choice(n - 20, 6, replace=False):
        contact[k:k + rng.integers(1, 15), 0] = 1.0
    signals = {"ref": ref, "q": ref - err, "tau_motor": rng.normal(0, 0.1, (n, 2)),
               "current": rng.normal(0, 1.0, (n, 2)), "contact": contact}
    return SimResult(t, signals)


def _feed(sink, result: SimResult, sizes) -> None:
    start = 0
    for m in sizes:
        sink(start, {k: v[start:start + m] for k, v in result.signals.items()})
        start += m
    assert start == result.t.size


def _chunks(rng: np.random.Generator, n: int) -> list[int]:
    sizes = []
    while sum(sizes) < n:
        sizes.append(int(min(rng.integers(1, 700), n - sum(sizes))))
    return sizes


@pytest.mark.parametrize("start", [0.0, 0.2537, 1.4])
def test_incremental_metrics_equal_batch(start: float) -> None:
    rng = np.random.default_rng(5)
    result = _result(rng, 3001)
    batch = tracking_metrics(result, start=start)
    acc = MetricsAccumulator(DT, start=start)
    _feed(acc, result, _chunks(rng, 3001))
    inc = acc.result()
    assert list(inc) == list(batch)
    # Extrema, counts, settling and contact times are exact; sums differ in order only:
    # chunk sums instead of numpy's pairwise sum (rounding, well below 1e-12 relative).
    for key in ("max_err_deg", "settling_s", "peak_torque_Nm", "peak_current_A",
                "end_stop_contacts", "first_contact_s"):
        assert inc[key] == batch[key], key
    for key in ("mte_deg", "rms_err_deg", "rms_torque_Nm"):
        for axis in ("azimuth", "elevation"):
            assert inc[key][axis] == pytest.approx(batch[key][axis], rel=1e-12, abs=0), key
    if start == 0.0:
        assert inc["end_stop_contacts"]["elevation"] == 1
        assert inc["first_contact_s"]["elevation"] == 0.0
        assert inc["settling_s"]["azimuth"] is not None


def test_incremental_never_settles_and_no_samples() -> None:
    rng = np.random.default_rng(2)
    result = _result(rng, 500)
    result.signals["q"][-1] += np.deg2rad(1.0)                 # last sample outside the band
    acc = MetricsAccumulator(DT)
    _feed(acc, result, [250, 250])
    assert acc.result()["settling_s"] == tracking_metrics(result)["settling_s"]
    assert acc.result()["settling_s"] == {"azimuth": None, "elevation": None}
    late = MetricsAccumulator(DT, start=10.0)
    _feed(late, result, [500])
    with pytest.raises(ValueError, match="no samples at or after start"):
        late.result()
    with pytest.raises(ValueError, match="chunk starts at sample 7, expected 0"):
        MetricsAccumulator(DT)(7, result.signals)


def test_window_mte_and_drift() -> None:
    rng = np.random.default_rng(3)
    result = _result(rng, 2500)
    acc = MetricsAccumulator(DT, window_s=0.5)
    _feed(acc, result, _chunks(rng, 2500))
    windows = acc.windows()
    err = np.rad2deg(np.abs(result.signals["ref"] - result.signals["q"]))
    assert [w["samples"] for w in windows] == [500] * 5
    for i, w in enumerate(windows):
        assert w["t0_s"] == pytest.approx(0.5 * i)
        assert w["mte_deg"]["elevation"] == pytest.approx(err[500 * i:500 * (i + 1), 1].mean(),
                                                          rel=1e-12)
    # A window MTE growing by exactly 0.01 deg per window of 0.5 s: 72 deg/h.
    lin = [{"t0_s": 0.5 * i, "t1_s": 0.5 * (i + 1),
            "mte_deg": {"azimuth": 0.1 + 0.01 * i, "elevation": 0.2}} for i in range(8)]
    drift = window_drift(lin)
    assert drift["azimuth"]["slope_deg_per_h"] == pytest.approx(72.0, rel=1e-9)
    assert drift["elevation"]["slope_deg_per_h"] == pytest.approx(0.0, abs=1e-9)
    assert drift["azimuth"]["first_deg"] == pytest.approx(0.11)      # window 0 left out
    assert drift["azimuth"]["slope_stderr_deg_per_h"] == pytest.approx(0.0, abs=1e-9)
    # Scatter about the line: +-e alternating on 7 windows (mid times 0.75 .. 3.75 s) gives
    # the textbook standard error sqrt(sum r^2 / (n - 2) / sum (t - t_mean)^2).
    e = 0.001
    noisy = [dict(w, mte_deg={"azimuth": 0.1 + e * (-1) ** i, "elevation": 0.2})
             for i, w in enumerate(lin)]
    r = np.array([e * (-1) ** i for i in range(1, 8)])
    mid = (np.arange(1, 8) * 0.5 + 0.25) / 3600
    fit = np.polyfit(mid, 0.1 + r, 1)
    res = 0.1 + r - np.polyval(fit, mid)
    want = np.sqrt(res @ res / 5 / np.sum((mid - mid.mean()) ** 2))
    assert window_drift(noisy)["azimuth"]["slope_stderr_deg_per_h"] == pytest.approx(want)
    assert window_drift(lin[:3]) == {"azimuth": None, "elevation": None}


def test_envelope_holds_each_bins_extrema() -> None:
    rng = np.random.default_rng(4)
    result = _result(rng, 1003)
    env = Envelope(1003, DT, ("q", "err"), bins=10)
    _feed(env, result, _chunks(rng, 1003))
    view = env.view()
    width = 101                                                 # ceil(1003 / 10)
    assert view.t.size == 2 * 10
    err = result.signals["ref"] - result.signals["q"]
    for b in range(10):
        rows = slice(b * width, (b + 1) * width)
        np.testing.assert_array_equal(view.signals["q"][2 * b], result.signals["q"][rows].min(0))
        np.testing.assert_array_equal(view.signals["q"][2 * b + 1],
                                      result.signals["q"][rows].max(0))
        np.testing.assert_array_equal(view.signals["err"][2 * b + 1], err[rows].max(0))
        assert view.t[2 * b] == pytest.approx(b * width * DT)
    short = Envelope(50, DT, ("q",), bins=100)                 # one sample per bin: the samples
    _feed(short, SimResult(result.t[:50], {k: v[:50] for k, v in result.signals.items()}),
          [20, 30])
    np.testing.assert_array_equal(short.view().signals["q"], result.signals["q"][:50])


def test_block_sink_joins_chunks_in_order() -> None:
    got: list[tuple[int, list[float]]] = []

    def sink(start: int, signals: dict) -> None:
        got.append((start, signals["q"][:, 0].tolist()))

    blocks = BlockSink(sink, block=20)
    for k in range(0, 30, 10):
        blocks(k, {"q": np.column_stack([np.arange(k, k + 10.0)] * 2)})
    assert [s for s, _ in got] == [0]           # one block of 20 so far, 10 pending
    blocks.close()
    # Two chunks of 10 joined into one block of 20, the rest at close; every sample in order.
    assert [s for s, _ in got] == [0, 20]
    assert [v for _, vals in got for v in vals] == list(np.arange(30.0))


def test_thread_sink_passes_every_block_in_order_on_its_thread() -> None:
    seen: list[tuple[int, float, str]] = []

    def sink(start: int, signals: dict) -> None:
        seen.append((start, float(signals["q"][0, 0]), threading.current_thread().name))

    background = ThreadSink(sink, depth=1)
    for k in range(20):
        background(10 * k, {"q": np.full((10, 2), float(k))})
    background.close()
    assert [(s, v) for s, v, _ in seen] == [(10 * k, float(k)) for k in range(20)]
    assert {name for _, _, name in seen} == {"sink-writer"}
    background.close()                          # closing twice is harmless


def test_thread_sink_raises_the_sinks_error_in_the_caller() -> None:
    calls: list[int] = []

    def sink(start: int, signals: dict) -> None:
        calls.append(start)
        if start == 10:
            raise OSError("disk full")

    background = ThreadSink(sink)
    background(0, {"q": np.zeros((10, 2))})
    background(10, {"q": np.zeros((10, 2))})
    with pytest.raises(OSError, match="disk full"):     # by a later call or by close
        for k in range(20, 200, 10):
            background(k, {"q": np.zeros((10, 2))})
        background.close()
    background.close()
    assert calls[:2] == [0, 10] and all(c <= 10 for c in calls)   # nothing after the error


def _constant_error_run(n: int, err_deg: NDArray[np.float64]) -> SimResult:
    """A run whose tracking error is ``err_deg`` (n, 2) [deg], no torque, no contact."""
    t = np.arange(n, dtype=np.float64) * DT
    zero = np.zeros((n, 2))
    return SimResult(t, {"ref": zero, "q": -np.deg2rad(err_deg), "tau_motor": zero,
                         "current": zero, "contact": zero.copy()})


@pytest.mark.parametrize("sizes", [[100, 300], [250, 150], [251, 149], [400]])
def test_window_starts_with_the_sample_at_start(sizes) -> None:
    """``start`` on a sample time keeps that sample, wherever the chunks split: an error of
    1 deg on samples 250 .. 399 and 101 deg on sample 250 only give an MTE of
    (101 + 149) / 150 deg and a maximum of 101 deg from start = 0.25 s."""
    err = np.zeros((400, 2))
    err[250:] = 1.0
    err[250, 0] = 101.0
    result = _constant_error_run(400, err)
    acc = MetricsAccumulator(DT, start=250 * DT)
    _feed(acc, result, sizes)
    inc = acc.result()
    assert inc["mte_deg"]["azimuth"] == pytest.approx(250.0 / 150.0, rel=1e-12)
    assert inc["mte_deg"]["elevation"] == pytest.approx(1.0, rel=1e-12)
    assert inc["max_err_deg"]["azimuth"] == pytest.approx(101.0, rel=1e-12)
    batch = tracking_metrics(result, start=250 * DT)
    assert inc["mte_deg"]["azimuth"] == pytest.approx(batch["mte_deg"]["azimuth"], rel=1e-12)
    assert inc["settling_s"] == batch["settling_s"]


@pytest.mark.parametrize("sizes", [[100, 300], [105, 295], [103, 2, 295], [101, 1, 1, 297]])
def test_contact_spanning_chunk_boundaries_counts_once(sizes) -> None:
    """One contact over samples 100 .. 104 on azimuth and two on elevation (200 .. 209 and
    300), split by the chunks in every way: counted one and two times, onsets at 0.1 s and
    0.2 s."""
    result = _constant_error_run(400, np.zeros((400, 2)))
    contact = result.signals["contact"]
    contact[100:105, 0] = 1.0
    contact[200:210, 1] = 1.0
    contact[300, 1] = 1.0
    acc = MetricsAccumulator(DT)
    _feed(acc, result, sizes)
    inc = acc.result()
    assert inc["end_stop_contacts"] == {"azimuth": 1, "elevation": 2}
    assert inc["first_contact_s"]["azimuth"] == pytest.approx(0.1)
    assert inc["first_contact_s"]["elevation"] == pytest.approx(0.2)
    # a chunk starting in the middle of a contact after a start that cut it: not an onset
    late = MetricsAccumulator(DT, start=0.102)
    _feed(late, result, sizes)
    assert late.result()["end_stop_contacts"] == {"azimuth": 0, "elevation": 2}
