"""Base motion and noise computed window by window: the same rows as the whole run; looped and
mirrored flight logs."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from adaptive.base_motion import (
    BaseMotionStream,
    base_stream_from_config,
    load_flight_csv,
    repeat_motion,
    synthetic_flight,
)
from scenarios.runner import NOISE_BLOCK, setup_scenario
from scenarios.scenario import load_scenario

G = 9.80665
DATA = Path(__file__).resolve().parents[2] / "scenarios" / "data"


def test_synthetic_windows_equal_the_whole_grid() -> None:
    cfg = {"kind": "synthetic", "seed": 3, "intensity": 1.0}
    stream = base_stream_from_config(cfg, 1e-3, 50.0, G, "s.toml")
    whole = synthetic_flight(50.0, 1e-3, 3).values
    assert stream.n == whole.shape[0] == 50_001
    np.testing.assert_array_equal(stream.window(0, stream.n), whole)   # blocks of 20 000 rows
    np.testing.assert_array_equal(stream.window(12_345, 31_000), whole[12_345:31_000])
    with pytest.raises(ValueError, match=r"window \[0, 50002\) outside"):
        stream.window(0, 50_002)


def _log():
    return load_flight_csv(DATA / "px4_sample_flight.csv", dt=1e-3, g=G, max_gap=0.1)


def test_mirror_is_the_log_run_backward() -> None:
    log = _log()
    n0 = len(log)
    stream = repeat_motion(log, 3 * n0, "mirror")
    v = stream.window(0, 3 * n0)
    period = 2 * (n0 - 1)
    np.testing.assert_array_equal(v[:n0], log.values)                 # forward pass
    back = v[n0 - 1:period + 1]                                       # backward pass
    np.testing.assert_array_equal(back[:, [0, 1, 2, 6, 7, 8, 9, 10, 11]],
                                  log.values[::-1][:, [0, 1, 2, 6, 7, 8, 9, 10, 11]])
    np.testing.assert_array_equal(back[1:-1, 3:6], -log.values[::-1][1:-1, 3:6])  # rates flip
    np.testing.assert_array_equal(v[period:period + n0], log.values)  # forward again
    # Angles are continuous at the seams: no step larger than inside the log.
    step = np.abs(np.diff(v[:, 0:3], axis=0)).max()
    assert step <= np.abs(np.diff(log.values[:, 0:3], axis=0)).max()


def test_loop_repeats_and_none_refuses() -> None:
    log = _log()
    n0 = len(log)
    looped = repeat_motion(log, 2 * n0 + 10, "loop").window(n0 - 5, 2 * n0 + 10)
    np.testing.assert_array_equal(looped[5:5 + n0], log.values)
    np.testing.assert_array_equal(looped[:5], log.values[-5:])
    with pytest.raises(ValueError, match='set repeat = "loop" or "mirror"'):
        repeat_motion(log, n0 + 1, "none")
    cfg = {"kind": "flight_csv", "path": "px4_sample_flight.csv", "start_s": 0.0,
           "max_gap_s": 0.1, "repeat": "backwards"}
    with pytest.raises(ValueError, match=r"s.toml.repeat = 'backwards'; allowed: \['loop', 'mirror', 'none'\]"):
        base_stream_from_config(cfg, 1e-3, 100.0, G, "s.toml", base_dir=DATA)
    cfg["repeat"] = "mirror"
    stream = base_stream_from_config(cfg, 1e-3, 100.0, G, "s.toml", base_dir=DATA)
    assert isinstance(stream, BaseMotionStream) and stream.n == 100_001
    assert "mirror" in stream.source


def test_noise_windows_equal_the_whole_run(tmp_path) -> None:
    from adaptive.hardware import TABLE_DIR

    text = (TABLE_DIR / "paper_hardware.toml").read_text()
    hw = tmp_path / "noisy.toml"
    hw.write_text(text.replace("noise_std_deg = 0.0 ", "noise_std_deg = 0.002 "))
    sc = dataclasses.replace(load_scenario("example1"), duration=140.0)
    setup = setup_scenario(sc.with_changes(plant={"hardware": str(hw)}))
    whole = setup.noise_window(0, setup.n)
    assert whole.shape == (140_000, 2)
    a, b = NOISE_BLOCK - 7, 2 * NOISE_BLOCK + 3                     # across two block edges
    np.testing.assert_array_equal(setup.noise_window(a, b), whole[a:b])
    assert whole.std() == pytest.approx(np.deg2rad(0.002), rel=0.01)
    assert abs(np.corrcoef(whole[:-1, 0], whole[1:, 0])[0, 1]) < 0.01
