"""A run's folder says whether its files come from one finished run: run.json, the previous
run's files removed, a real Ctrl-C (SIGINT) ending in one line, and fits of unfinished runs."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from adaptive.signal_file import read_signals
from scenarios.cli import main
from scenarios.run_status import STATUS_FILE, RunFolder, read_status

REPO = Path(__file__).resolve().parents[2]


def test_rerun_removes_the_previous_runs_files_and_marks_the_folder(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["run", "example1", "--duration", "0.2", "--out", str(out), "--quiet"]
    assert main([*argv, "--controllers", "adrc,ctm_adrc"]) == 0
    first = read_status(out)
    assert first is not None and first["complete"] and first["status"] == "ok"
    assert {"adrc.h5", "ctm_adrc.h5", "metrics.json", "metrics.md", "error.png"} <= set(
        first["files"])
    (out / "notes.txt").write_text("mine")                  # no run wrote it: it stays
    capsys.readouterr()
    assert main([*argv, "--controllers", "adrc"]) == 0
    assert "removed the previous run's" in capsys.readouterr().out
    second = read_status(out)
    assert second is not None and second["controllers"] == ["adrc"]
    # the other controller's files and the two-controller table are gone, not left beside
    assert not (out / "ctm_adrc.h5").exists() and not (out / "metrics.md").exists()
    assert "ctm_adrc.h5" not in second["files"] and "adrc.h5" in second["files"]
    assert (out / "notes.txt").read_text() == "mine" and "notes.txt" not in second["files"]
    assert set(second["files"]) == {p.name for p in out.iterdir()} - {STATUS_FILE, "notes.txt"}


def test_failed_run_marks_its_folder_failed(tmp_path):
    folder = RunFolder(tmp_path)
    folder.start("example1", ["adrc"], 1.0)
    running = read_status(tmp_path)
    assert running is not None and running["status"] == "running" and not running["complete"]
    (tmp_path / "adrc.h5").write_bytes(b"partial")
    folder.finish("failed", "RuntimeError: boom")
    status = read_status(tmp_path)
    assert status is not None
    assert (status["status"], status["complete"], status["message"], status["files"]) == (
        "failed", False, "RuntimeError: boom", ["adrc.h5"])
    folder.finish("diverged")
    assert read_status(tmp_path)["complete"] is True          # type: ignore[index]


def test_ctrl_c_ends_a_long_run_in_one_line_and_marks_the_folder(tmp_path):
    # A real SIGINT to `gimbal run` on a one-hour run (the longest a scenario takes: several
    # seconds of wall time on an idle machine), sent once its signal file exists, into
    # the folder of a finished run: exit 130, one line on stderr, no traceback; run.json says
    # interrupted; the partial .h5 holds its samples, marked incomplete; no old metrics.json.
    out = tmp_path / "long"
    assert main(["run", "example1", "--duration", "0.2", "--out", str(out), "--quiet"]) == 0
    assert (out / "metrics.json").is_file()
    proc = subprocess.Popen([sys.executable, "-m", "scenarios.cli", "run", "example1",
                             "--duration", "3600", "--out", str(out), "--quiet"], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        for _ in range(6000):                       # until the run has started writing
            status = read_status(out)
            if (status is not None and status["status"] == "running"
                    and (out / "adrc.h5").is_file()):
                break
            if proc.poll() is not None:
                break
            time.sleep(0.05)
        time.sleep(0.2)                             # a few chunks into the run
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    assert stderr.strip().splitlines() == [
        f"gimbal run: interrupted (Ctrl-C); {out / STATUS_FILE} marks the folder interrupted; "
        "each <controller>.h5 holds every sample computed before the stop (complete = False)"]
    status = read_status(out)
    assert status is not None
    assert (status["status"], status["complete"], status["duration_s"]) == (
        "interrupted", False, 3600.0)
    assert "adrc.h5" in status["files"] and not (out / "metrics.json").exists()
    run = read_signals(out / "adrc.h5")
    assert not run.meta["complete"] and run.status == "interrupted"
    assert 0 < run.t.size < 3_600_000 and "KeyboardInterrupt" in run.message


def test_fit_refuses_an_unfinished_run_unless_allowed(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "example1", "--duration", "1", "--out", str(out), "--quiet"]) == 0
    status = json.loads((out / STATUS_FILE).read_text())
    (out / STATUS_FILE).write_text(json.dumps({**status, "complete": False,
                                               "status": "interrupted"}))
    table = tmp_path / "fit.toml"
    capsys.readouterr()
    assert main(["fit-disturbance", str(out / "adrc_residual_log.csv"), "--out",
                 str(table)]) == 2
    assert ("adrc_residual_log.csv: its folder's run.json says the run did not finish "
            "(status 'interrupted')") in capsys.readouterr().err
    assert not table.exists()
    assert main(["fit-disturbance", str(out / "adrc_residual_log.csv"), "--out", str(table),
                 "--allow-incomplete"]) == 0
    assert table.is_file()


def test_fit_refuses_an_incomplete_signal_file_unless_allowed(tmp_path, capsys):
    import numpy as np

    from adaptive.signal_file import SignalWriter

    rng = np.random.default_rng(4)
    path = tmp_path / "cut.h5"
    n = 3000
    q = rng.uniform(-0.2, 0.2, (n, 2))
    with pytest.raises(KeyboardInterrupt), SignalWriter(
            path, ["q", "qd", "tau_res"], 1e-3, {"duration_s": 10.0}) as w:
        w(0, {"q": q, "qd": rng.uniform(-1, 1, (n, 2)), "tau_res": rng.normal(0, 1e-3, (n, 2))})
        raise KeyboardInterrupt
    table = tmp_path / "fit.toml"
    assert main(["fit-disturbance", str(path), "--out", str(table)]) == 2
    err = capsys.readouterr().err
    assert ("cut.h5: the run did not finish (complete = False, status 'interrupted': "
            "KeyboardInterrupt: ); it holds 2.999 s of 10 s. Fit what it holds with "
            "--allow-incomplete") in err
    assert main(["fit-disturbance", str(path), "--out", str(table), "--allow-incomplete"]) == 0
    assert "N = 3000" in capsys.readouterr().out


def test_a_folder_without_run_json_loses_only_its_summary_files(tmp_path):
    # a folder an older version wrote: its metrics.json and resources.json would pass for
    # the new run's; its signals and a user's files stay until the run rewrites them
    for name in ("metrics.json", "resources.json", "adrc.h5", "notes.txt"):
        (tmp_path / name).write_text("old")
    removed = RunFolder(tmp_path).start("example1", ["adrc"], 1.0)
    assert sorted(p.name for p in removed) == ["metrics.json", "resources.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adrc.h5", "notes.txt", STATUS_FILE]
