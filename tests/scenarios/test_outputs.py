"""Streamed runs: chunked files equal the in-memory run, incremental metrics equal the batch
ones, an interrupted run leaves a readable file marked incomplete, and the resource check."""

from __future__ import annotations

import dataclasses
import os
import pickle
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import scenarios.runner as runner
from adaptive.signal_file import read_signals
from analysis.metrics import tracking_metrics
from scenarios.cli import main
from scenarios.figures import FigureJob, FigureProcess, draw, draw_all
from scenarios.outputs import (
    OutputOptions,
    ResourceLimitError,
    build_loops,
    check_limits,
    estimate_run,
    run_to_files,
)
from scenarios.runner import setup_scenario, simulate
from scenarios.scenario import load_scenario

N = 1500                                                  # three chunks of 500 steps


@pytest.fixture(scope="module")
def setup():
    sc = dataclasses.replace(load_scenario("example1"), duration=N * 1e-3)
    return setup_scenario(sc)


@pytest.fixture(scope="module")
def loop(setup):
    return build_loops(setup, ["adrc"])["adrc"]


@pytest.fixture(scope="module")
def memory_runs(setup, loop):
    return simulate(loop, setup), simulate(loop, setup, floor=True)


def test_segments_join_seamlessly(setup, loop, memory_runs, monkeypatch) -> None:
    # simulate() computes the inputs SEGMENT_STEPS steps at a time; with segments of 1000
    # steps (1000 + 500) the run equals one loop.run over the whole-run input arrays.
    monkeypatch.setattr(runner, "SEGMENT_STEPS", 1000)
    segmented = simulate(loop, setup)
    whole = loop.run(loop.initial_state(setup.ref[0]), setup.ref, setup.base.values,
                     setup.noise, setup.plant.p(), setup.nominal.to_vector(),
                     setup.plant.k_dist(), loop.controller.params())
    assert segmented.t.size == whole.n_samples == N
    for name, sig in whole.signals.items():
        np.testing.assert_array_equal(segmented.signals[name], sig, err_msg=name)
        np.testing.assert_array_equal(memory_runs[0].signals[name], sig, err_msg=name)


def test_streamed_files_equal_the_in_memory_run(setup, loop, memory_runs, tmp_path) -> None:
    result, floor = memory_runs
    runs = run_to_files(setup, {"adrc": loop}, tmp_path, OutputOptions(floor_signals=True))
    for path, want in ((tmp_path / "adrc.h5", result), (tmp_path / "adrc_floor.h5", floor)):
        got = read_signals(path)
        assert got.meta["complete"] and got.status == "ok"
        assert list(got.signals) == list(want.signals)
        np.testing.assert_array_equal(got.t, want.t)
        for name in want.signals:
            np.testing.assert_array_equal(got.signals[name], want.signals[name], err_msg=name)
        assert got.meta["units"]["tau_res"] == "N m"
    # Incremental metrics equal the batch metrics of the in-memory samples (to rounding of
    # the sums: chunk sums instead of numpy's pairwise sum).
    metrics = runs["adrc"].metrics
    batch = tracking_metrics(result)
    for key, per_axis in batch.items():
        for axis, value in per_axis.items():
            if value is None:  # e.g. no end-stop contact: no first-contact time
                assert metrics[key][axis] is None, (key, axis)
            else:
                assert metrics[key][axis] == pytest.approx(value, rel=1e-12, abs=0), (key, axis)
    assert metrics["floor_mte_deg"] == pytest.approx(tracking_metrics(floor)["mte_deg"],
                                                     rel=1e-12)
    assert read_signals(tmp_path / "adrc.h5").meta["metrics"]["mte_deg"] == {
        a: metrics["mte_deg"][a] for a in ("azimuth", "elevation")}
    # The residual log is the stream's q, qd and tau_res (full rate for a short run).
    log = np.loadtxt(tmp_path / "adrc_residual_log.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(log[:, 5:7], result.signals["tau_res"], rtol=1e-9, atol=1e-15)
    # tau_res is the joint disturbance when the CTM model is the plant: here it tracks tau_dist
    # up to the products of inertia the ideal CTM drops and the Eq. 1 base terms.
    rms = np.sqrt(np.mean((result.signals["tau_res"] - result.signals["tau_dist"]) ** 2))
    assert rms < 0.05 * np.sqrt(np.mean(result.signals["tau_dist"] ** 2))


def test_floor_scored_for_its_mte_only_gives_the_same_floor(setup, loop, memory_runs,
                                                              tmp_path) -> None:
    # Without --floor-signals the floor run computes no tau_res and no events and joins only
    # the metrics' channels: the same samples in the same blocks, so the same MTE exactly.
    floor = memory_runs[1]
    bare = simulate(loop, setup, floor=True, derived=False)
    assert "tau_res" not in bare.signals and bare.events == []
    for name, sig in bare.signals.items():
        np.testing.assert_array_equal(sig, floor.signals[name], err_msg=name)
    few = simulate(loop, setup, floor=True, derived=False, channels=("q", "ref"))
    assert list(few.signals) == ["q", "ref"]
    np.testing.assert_array_equal(few.signals["q"], floor.signals["q"])
    with pytest.raises(ValueError, match=r"lack \['contact', 'qd', 'qdd', 'tau_motor'\]"):
        simulate(loop, setup, channels=("q", "ref"))
    written = run_to_files(setup, {"adrc": loop}, tmp_path / "a",
                           OutputOptions(floor_signals=True, threads=True))["adrc"]
    with_file = written.metrics
    without = run_to_files(setup, {"adrc": loop}, tmp_path / "b",
                           OutputOptions(threads=True))["adrc"]
    # A floor that writes its signals runs after its run (tau_res shares the model's work
    # arrays), one scored for its MTE alone runs alongside on a second thread.
    assert written.wall_s["floor_alongside"] == 0.0 and without.wall_s["floor_alongside"] == 1.0
    assert without.metrics["floor_mte_deg"] == with_file["floor_mte_deg"]
    # The floor on its own thread, alongside the run, gives the same metrics as after it.
    after = run_to_files(setup, {"adrc": loop}, tmp_path / "c", OutputOptions(threads=False))
    assert after["adrc"].wall_s["floor_alongside"] == 0.0
    assert after["adrc"].metrics == without.metrics
    # The CSV rows are each sample's values formatted one by one with .10g.
    result = memory_runs[0]
    rows = np.column_stack([result.t] + [result.signals[k] for k in result.signals])
    want = "".join(",".join(f"{v:.10g}" for v in r) + "\n" for r in rows.tolist())
    text = (tmp_path / "b" / "adrc.csv").read_text()
    assert text.split("\n", 1)[1] == want


def test_decimated_csv_keeps_every_nth_sample(setup, loop, memory_runs, tmp_path) -> None:
    run_to_files(setup, {"adrc": loop}, tmp_path, OutputOptions(csv="decimated", csv_every=7,
                                                                threads=True,
                                                                h5_compression="none"))
    rows = np.loadtxt(tmp_path / "adrc.csv", delimiter=",", skiprows=1)
    result = memory_runs[0]
    got = read_signals(tmp_path / "adrc.h5")                 # uncompressed: the same samples
    for name, sig in result.signals.items():
        np.testing.assert_array_equal(got.signals[name], sig, err_msg=name)
    assert rows.shape[0] == -(-N // 7)
    np.testing.assert_allclose(rows[:, 0], result.t[::7], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(rows[:, 3:5], result.signals["q"][::7], rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("threads", [True, False])
def test_interrupted_run_leaves_an_incomplete_file(setup, loop, memory_runs, tmp_path,
                                                    threads) -> None:
    seen: dict[str, list[int]] = {"adrc": [], "adrc floor": []}

    def progress(name: str, done: int, total: int) -> None:
        seen[name].append(done)
        if name == "adrc" and done >= 1000:
            raise KeyboardInterrupt("stopped by the user")

    with pytest.raises(KeyboardInterrupt):        # the user's interrupt, not the floor's stop
        run_to_files(setup, {"adrc": loop}, tmp_path,   # uncompressed: the writer thread too
                     OutputOptions(threads=threads, h5_compression="none"),
                     progress=progress)
    assert not any(t.name.startswith("floor") for t in threading.enumerate())
    got = read_signals(tmp_path / "adrc.h5")
    assert not got.meta["complete"]
    assert got.status == "interrupted" and "stopped by the user" in got.message
    assert seen["adrc"] == [500, 1000] and got.t.size == 1000       # both finished chunks
    for name, sig in memory_runs[0].signals.items():
        np.testing.assert_array_equal(got.signals[name], sig[:1000], err_msg=name)
    # After the run the floor never started; alongside it, its progress is not shown.
    assert seen["adrc floor"] == []


def test_estimate_scales_and_refuses(setup, loop, tmp_path, capsys) -> None:
    opts = OutputOptions(csv="none", h5_compression="gzip", threads=True)
    short = estimate_run(setup, {"adrc": loop}, opts)
    long_setup = setup_scenario(dataclasses.replace(setup.scenario, duration=3600.0))
    long = estimate_run(long_setup, {"adrc": loop}, opts)
    # Disk grows with the run, memory does not (the process is the same, buffers are fixed).
    assert long.files["adrc.h5"] == pytest.approx(short.files["adrc.h5"] * 3600 / 1.5, rel=1e-6)
    assert abs(long.memory_bytes - short.memory_bytes) < 20 * 2**20
    with pytest.raises(ResourceLimitError, match=r"disk .* GB > limit 0.1 GB \(raise it with "
                                                 r"--max-disk-gb"):
        check_limits(long, tmp_path, max_memory_gb=100.0, max_disk_gb=0.1)
    check_limits(long, tmp_path, max_memory_gb=100.0, max_disk_gb=100.0)
    code = main(["run", "example1", "--duration", "3600", "--csv", "full", "--out",
                 str(tmp_path / "x"), "--quiet", "--max-disk-gb", "1"])
    assert code == 2
    err = capsys.readouterr().err
    assert "refusing the run" in err and "adrc.csv" in err and "--max-disk-gb" in err
    assert not (tmp_path / "x").exists()


def test_auto_compression_follows_the_run_length() -> None:
    opts = OutputOptions()
    assert not opts.threaded(60.0) and opts.threaded(60.001)      # threads for long runs
    assert OutputOptions(threads=True).threaded(1.0) and not OutputOptions(
        threads=False).threaded(3600.0)
    assert opts.compression(60.0) == "gzip" and opts.compression(60.001) == "none"
    assert OutputOptions(h5_compression="lzf").compression(3600.0) == "lzf"
    with pytest.raises(ValueError, match=r"h5_compression = 'fast'; allowed: \['auto', 'gzip'"):
        OutputOptions(h5_compression="fast")


def test_figures_drawn_with_a_forked_child_are_the_same_files(setup, loop, tmp_path) -> None:
    run = run_to_files(setup, {"adrc": loop}, tmp_path / "r", OutputOptions(threads=False))
    views = {"adrc": run["adrc"].envelope}
    wheres = ("one", "two", "early", "threads")
    for where in wheres:
        (tmp_path / where).mkdir()
    jobs = {where: [FigureJob("tracking", views, tmp_path / where / "tracking.png",
                              switch_s=0.5, updates={"adrc": [0.25]}),
                    FigureJob("error", views, tmp_path / where / "error.png",
                              metrics={"adrc": run["adrc"].metrics}),
                    FigureJob("torques", views, tmp_path / where / "adrc_torques.png")]
            for where in wheres}
    assert draw_all(jobs["one"], workers=1) == [j.path for j in jobs["one"]]
    assert draw_all(jobs["two"], workers=2) == [j.path for j in jobs["two"]]
    # forked before the jobs exist, in a process of one thread (pytest's may run others)
    (tmp_path / "jobs.pickle").write_bytes(pickle.dumps(jobs["early"]))
    code = ("import pickle, sys\n"
            "from scenarios.figures import FigureProcess\n"
            "with FigureProcess() as figures:\n"
            "    jobs = pickle.loads(open(sys.argv[1], 'rb').read())\n"
            "    assert figures.forked\n"
            "    assert figures.draw_all(jobs) == [j.path for j in jobs]\n")
    root = Path(__file__).resolve().parents[2]
    subprocess.run([sys.executable, "-c", code, str(tmp_path / "jobs.pickle")], cwd=root,
                   env=dict(os.environ, PYTHONPATH=str(root)), check=True)
    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    try:
        with FigureProcess() as figures:      # another thread runs: no fork, drawn here
            assert not figures.forked
            assert figures.draw_all(jobs["threads"]) == [j.path for j in jobs["threads"]]
    finally:
        stop.set()
        other.join()
    for where in wheres[1:]:
        for a, b in zip(jobs["one"], jobs[where], strict=True):
            assert a.path.read_bytes() == b.path.read_bytes(), (where, a.path.name)
    with pytest.raises(ValueError, match="figure kind 'bode'"):
        draw(FigureJob("bode", views, tmp_path / "x.png"))


def test_a_figure_process_ends_with_its_parent_killed(tmp_path) -> None:
    code = ("import os, signal\n"
            "from scenarios.figures import FigureProcess\n"
            "figures = FigureProcess()\n"
            "print(figures._child.pid, flush=True)\n"
            "os.kill(os.getpid(), signal.SIGKILL)\n")
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True,
                         text=True, env=dict(os.environ, PYTHONPATH=str(root)))
    assert out.returncode == -9
    child = int(out.stdout)
    deadline = time.monotonic() + 60          # it finishes its imports, then sees the EOF
    while Path(f"/proc/{child}").exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not Path(f"/proc/{child}").exists(), "the figure process outlived its parent"
