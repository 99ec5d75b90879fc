"""`gimbal campaign` killed for real: ``kill -9`` of the client (serial and with a local
cluster, its workers killed with it) at several moments, and a real SIGINT; the resumed
table equals the uninterrupted one bit for bit."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from scenarios.campaign_exec import run_campaign
from scenarios.campaign_results import JOURNAL_FILE, RESULTS_FILE, read_results
from scenarios.cli import main

REPO = Path(__file__).resolve().parents[2]
COLUMNS = ("mte_deg", "max_err_deg", "rms_err_deg", "peak_torque_Nm", "end_stop_contacts")


def _start(small, out, workers):
    return subprocess.Popen(
        [sys.executable, "-m", "scenarios.cli", "campaign", str(small.path), "--out", str(out),
         "--workers", str(workers), "--batch-size", "1", "--quiet"], cwd=REPO,
        env=dict(os.environ, PYTHONPATH=str(REPO)), stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, start_new_session=True)


def _rows_written(out):
    journal = out / JOURNAL_FILE
    return journal.read_bytes().count(b"\n") - 1 if journal.exists() else 0


def _wait_for_rows(proc, out, k):
    deadline = time.monotonic() + 120
    while _rows_written(out) < k and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)


def assert_equal_tables(a, b):
    assert list(a.run_id) == list(b.run_id)
    assert a.status == b.status and a.message == b.message
    for name in b.values:
        np.testing.assert_array_equal(a.values[name], b.values[name])
    for m in COLUMNS:
        np.testing.assert_array_equal(a.metrics["adrc"][m], b.metrics["adrc"][m])


@pytest.mark.parametrize(("workers", "rows"), [(0, 1), (0, 5), (2, 2)])
def test_kill_9_of_the_client_then_resume_equals_an_uninterrupted_run(small, serial, tmp_path,
                                                                       capsys, workers, rows):
    out = tmp_path / "out"
    proc = _start(small, out, workers)
    try:
        _wait_for_rows(proc, out, rows)
        os.killpg(proc.pid, signal.SIGKILL)       # the client and its cluster, mid-write
    finally:
        proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read() if proc.stderr else ""
    reference = read_results(serial[0] / RESULTS_FILE)
    if rows == 5:   # the resume (serial, in-process) reports the uninterrupted run's counts
        code = main(["campaign", str(small.path), "--out", str(out), "--workers", "0",
                     "--quiet"])
        printed = capsys.readouterr().out
        errors = reference.status.count("error")
        assert code == 3                           # the deliberate error rows are failures
        assert (f"completed {8 - errors}, diverged 0, errors {errors}, missing 0") in printed
    else:
        run_campaign(small, out, workers=0)
    assert_equal_tables(read_results(out / RESULTS_FILE), reference)


def test_a_real_sigint_exits_130_with_one_line_saying_what_was_kept(small, serial, tmp_path):
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "scenarios.cli", "campaign", str(small.path), "--out", str(out),
         "--workers", "0", "--batch-size", "1", "--quiet"], cwd=REPO,
        env=dict(os.environ, PYTHONPATH=str(REPO)), stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)
    _wait_for_rows(proc, out, 2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    if proc.returncode == 3:                      # the campaign finished before the signal
        pytest.skip("the 8 runs ended before SIGINT arrived")
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("gimbal campaign: interrupted; "), err
    kept = len(read_results(out / RESULTS_FILE).run_id)
    assert kept >= 2
    assert f"keeps {kept} complete rows" in lines[0]
    done = sum(s != "error" for s in read_results(out / RESULTS_FILE).status)
    assert f"{8 - done} of the 8 requested runs are left" in lines[0]
    run_campaign(small, out, workers=0)
    assert_equal_tables(read_results(out / RESULTS_FILE), read_results(serial[0] / RESULTS_FILE))
