"""HDF5 signal files: exact round trip, units and metadata inside, incomplete marking."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from adaptive.results import SimResult
from adaptive.signal_file import SignalWriter, read_signals, write_signals


def test_round_trip_is_exact_and_self_describing(tmp_path, rng) -> None:
    n = 23_456                                               # more than two HDF5 chunks
    t = np.arange(n, dtype=np.float64) * 1e-3
    signals = {"q": rng.standard_normal((n, 2)), "tau_motor": rng.standard_normal((n, 2)),
               "mystery": rng.standard_normal((n, 2))}
    result = SimResult(t, signals, {"controller": "adrc", "timing": {"dt_s": 1e-3}},
                       events=[{"kind": "end_stop", "axis": "azimuth", "t": 1.5}])
    path = write_signals(result, tmp_path / "r.h5", metrics={"mte_deg": {"azimuth": 0.1}})
    got = read_signals(path)
    np.testing.assert_array_equal(got.t, t)
    assert list(got.signals) == ["q", "tau_motor", "mystery"]
    for k, v in signals.items():
        np.testing.assert_array_equal(got.signals[k], v)
    assert got.events == result.events and got.meta["controller"] == "adrc"
    assert got.meta["complete"] and got.meta["metrics"] == {"mte_deg": {"azimuth": 0.1}}
    assert got.meta["units"] == {"q": "rad", "tau_motor": "N m", "mystery": "unspecified"}
    with h5py.File(path) as f:                               # what other tools see
        assert f["signals/q"].compression == "gzip" and f["signals/q"].chunks == (10_000, 2)
        assert list(f["signals/q"].attrs["columns"]) == ["azimuth", "elevation"]
        assert f["t"].attrs["unit"] == "s"


def test_exception_marks_the_file_incomplete(tmp_path) -> None:
    block = {"q": np.ones((300, 2))}
    with pytest.raises(RuntimeError), SignalWriter(tmp_path / "x.h5", ["q"], 0.01, {},
                                                    rows=500) as w:
        for k in range(5):
            w(300 * k, {"q": block["q"] * k})
        raise RuntimeError("disk on fire")
    got = read_signals(tmp_path / "x.h5")
    assert not got.meta["complete"] and got.status == "interrupted"
    assert "disk on fire" in got.message
    np.testing.assert_array_equal(got.signals["q"][:, 0], np.repeat(np.arange(5.0), 300))
    np.testing.assert_allclose(got.t[-1], 1499 * 0.01)
    with pytest.raises(ValueError, match="chunk starts at sample 0, expected 300"):
        with SignalWriter(tmp_path / "y.h5", ["q"], 0.01, {}) as w:
            w(0, block)
            w(0, block)
    other = tmp_path / "other.h5"
    h5py.File(other, "w").close()
    with pytest.raises(ValueError, match="not a 'gimbal-adrc signals' file"):
        read_signals(other)


def test_killed_writer_leaves_a_readable_incomplete_file(tmp_path) -> None:
    # A process killed outright (SIGKILL: no exception handler, no close) after writing three
    # chunks of 10 000 samples and starting a fourth: the file opens, says it is incomplete
    # and holds the three flushed chunks.
    import subprocess
    import sys

    path = tmp_path / "killed.h5"
    code = f"""
import os, signal
import numpy as np
from adaptive.signal_file import SignalWriter
w = SignalWriter({str(path)!r}, ["q", "tau_motor"], 1e-3, {{"run": "killed"}})
for k in range(35):
    w(1000 * k, {{"q": np.full((1000, 2), float(k)), "tau_motor": np.ones((1000, 2))}})
os.kill(os.getpid(), signal.SIGKILL)
"""
    proc = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[2])
    assert proc.returncode == -9
    got = read_signals(path)
    assert not got.meta["complete"] and got.status == "running"
    assert got.meta["run"] == "killed" and got.t.size == 30_000
    np.testing.assert_array_equal(got.signals["q"][:, 1], np.repeat(np.arange(30.0), 1000))


@pytest.mark.parametrize("compression", ["gzip", "lzf", "none"])
def test_every_filter_stores_the_same_float64_samples(tmp_path, rng, compression) -> None:
    n = 12_345
    q = rng.standard_normal((n, 2))
    path = tmp_path / f"{compression}.h5"
    with SignalWriter(path, ["q"], 1e-3, {}, compression=compression) as w:
        w(0, {"q": q[:7000]})
        w(7000, {"q": q[7000:]})
        w.close()
    np.testing.assert_array_equal(read_signals(path).signals["q"], q)
    with h5py.File(path) as f:
        assert f.attrs["compression"] == compression
        assert f["signals/q"].dtype == np.float64
        assert f["signals/q"].compression == (None if compression == "none" else compression)
    with pytest.raises(ValueError, match=r"compression = 'zstd'; allowed: \['gzip', 'lzf'"):
        SignalWriter(tmp_path / "z.h5", ["q"], 1e-3, {}, compression="zstd")


def _finished_file(tmp_path: Path, n: int = 25_000) -> Path:
    path = tmp_path / "run.h5"
    with SignalWriter(path, ["q"], 1e-3, {}, compression="none") as w:
        w(0, {"q": np.ones((n, 2))})
        w.close()
    return path


def test_truncated_file_is_refused_at_once_with_its_length(tmp_path) -> None:
    # A finished file cut short (an interrupted copy): SWMR reading would retry its metadata
    # forever; the superblock's recorded length tells it apart before any HDF5 call.
    full = _finished_file(tmp_path)
    size = full.stat().st_size
    cut = tmp_path / "cut.h5"
    cut.write_bytes(full.read_bytes()[:size // 2])
    with pytest.raises(ValueError, match=rf"cut\.h5: truncated HDF5 file \({size // 2} of the "
                                         rf"{size} bytes"):
        read_signals(cut)
    # a killed writer's file (still marked open for writing) cut short: the same refusal
    code = f"""
import os, signal
import numpy as np
from adaptive.signal_file import SignalWriter
w = SignalWriter({str(tmp_path / 'killed.h5')!r}, ["q"], 1e-3, {{}}, rows=1000)
for k in range(20):
    w(1000 * k, {{"q": np.ones((1000, 2))}})
os.kill(os.getpid(), signal.SIGKILL)
"""
    import subprocess
    import sys

    subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[2],
                   check=False)
    killed = (tmp_path / "killed.h5").read_bytes()
    (tmp_path / "killed_cut.h5").write_bytes(killed[:3000])
    with pytest.raises(ValueError, match=r"killed_cut\.h5: truncated HDF5 file \(3000 of"):
        read_signals(tmp_path / "killed_cut.h5")
    assert read_signals(tmp_path / "killed.h5").t.size == 20_000   # the whole one still reads


@pytest.mark.parametrize(("make", "message"), [
    (lambda p: p.write_bytes(b""), r"bad\.h5: empty file \(0 bytes\), not a signal file"),
    (lambda p: p.write_text("t_s,q\n0,1\n"), r"bad\.h5: not an HDF5 file \(no HDF5 signature"),
    (lambda p: p.mkdir(), r"bad\.h5: is a folder, not a signal file"),
])
def test_files_that_are_no_hdf5_name_themselves(tmp_path, make, message) -> None:
    make(tmp_path / "bad.h5")
    with pytest.raises(ValueError, match=message):
        read_signals(tmp_path / "bad.h5")


def test_missing_file_says_no_such_file(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match=r"^\S*gone\.h5: no such file$"):
        read_signals(tmp_path / "gone.h5")


def test_damaged_inside_is_an_unreadable_file_not_a_hang(tmp_path) -> None:
    # Same length, its object headers overwritten: a plain HDF5 error naming the file.
    full = _finished_file(tmp_path)
    data = bytearray(full.read_bytes())
    data[48:4096] = bytes(4096 - 48)
    full.write_bytes(bytes(data))
    with pytest.raises(ValueError, match=r"run\.h5: unreadable HDF5 file"):
        read_signals(full)


def test_a_reader_of_the_running_file_does_not_fail_the_run(tmp_path) -> None:
    # Another process reads the file while the run goes and still holds it open when the run
    # ends: closing (which rewrites the outcome attributes) succeeds, and the file is complete.
    import subprocess
    import sys

    path = tmp_path / "live.h5"
    w = SignalWriter(path, ["q"], 1e-3, {}, rows=100)
    w(0, {"q": np.full((500, 2), 2.0)})
    reader = subprocess.Popen(
        [sys.executable, "-c", "import sys\nfrom adaptive.signal_file import open_for_reading\n"
         f"f = open_for_reading({str(path)!r})\nprint(f['t'].shape[0], flush=True)\n"
         "sys.stdin.read()"],
        cwd=Path(__file__).resolve().parents[2], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
        text=True)
    try:
        assert reader.stdout is not None and reader.stdout.readline().strip() == "500"
        w(500, {"q": np.full((200, 2), 3.0)})
        w.close()
    finally:
        reader.communicate("")
    got = read_signals(path)
    assert got.meta["complete"] and got.t.size == 700
    np.testing.assert_array_equal(got.signals["q"][499:501, 0], [2.0, 3.0])
