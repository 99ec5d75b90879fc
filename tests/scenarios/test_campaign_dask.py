"""Campaigns on real dask.distributed clusters on 127.0.0.1: a LocalCluster of two worker
processes (distributed equals serial exactly; a worker killed mid-campaign loses and
duplicates no run), and a scheduler and two workers started with Dask's own commands as
separate processes, reached by ``gimbal campaign --scheduler``."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from scenarios.campaign_exec import run_campaign
from scenarios.campaign_results import RESULTS_FILE, read_results
from scenarios.cli import main

REPO = Path(__file__).resolve().parents[2]
COLUMNS = ("mte_deg", "max_err_deg", "rms_err_deg", "peak_torque_Nm", "end_stop_contacts")


@pytest.fixture(scope="module")
def serial_table(serial):
    """The serial run's table (the reference every distributed run must equal)."""
    return read_results(serial[0] / RESULTS_FILE)


@pytest.fixture(scope="module")
def client():
    """A LocalCluster of 2 single-threaded worker processes, closed after the module."""
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster, Client(cluster) as c:
        c.wait_for_workers(2, timeout=120)
        yield c


def assert_same_rows(a, b):
    assert list(a.run_id) == list(b.run_id)
    assert a.status == b.status and a.message == b.message
    for name in b.values:
        np.testing.assert_array_equal(a.values[name], b.values[name])
    for m in COLUMNS:       # exactly: the same compiled code on the same inputs
        np.testing.assert_array_equal(a.metrics["adrc"][m], b.metrics["adrc"][m])


def test_distributed_results_equal_serial_results(small, serial_table, client, tmp_path):
    outcome = run_campaign(small, tmp_path, client=client, batch_size=3)
    assert sorted(outcome.ran) == list(range(8)) and outcome.lost == {}
    assert_same_rows(read_results(tmp_path / RESULTS_FILE), serial_table)


def test_preloaded_workers_hold_the_loops_before_a_task_and_give_the_same_rows(
        small, serial_table, client, tmp_path):
    from scenarios.campaign_worker import LoopPreload

    def loops_held() -> int:
        from scenarios import campaign_runs

        return len(campaign_runs._LOOPS)

    client.restart()                                    # fresh worker processes
    assert set(client.run(loops_held).values()) == {0}
    client.register_plugin(LoopPreload(small))
    assert set(client.run(loops_held).values()) == {1}  # adrc's loop, before any task
    outcome = run_campaign(small, tmp_path / "preloaded", client=client, batch_size=3)
    assert sorted(outcome.ran) == list(range(8)) and outcome.lost == {}
    assert_same_rows(read_results(tmp_path / "preloaded" / RESULTS_FILE), serial_table)
    client.restart()
    outcome = run_campaign(small, tmp_path / "plain", client=client, batch_size=3,
                           preload=False)
    assert sorted(outcome.ran) == list(range(8))
    assert_same_rows(read_results(tmp_path / "plain" / RESULTS_FILE), serial_table)


def test_cli_against_a_scheduler_and_workers_started_with_dask_commands(small, serial_table,
                                                                        tmp_path, capsys):
    from distributed import Client

    env = dict(os.environ, PYTHONPATH=str(REPO))
    sched_file = tmp_path / "scheduler.json"
    procs = [subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host",
                               "127.0.0.1", "--port", "0", "--no-dashboard",
                               "--scheduler-file", str(sched_file)], cwd=REPO, env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert sched_file.exists(), "dask scheduler did not start within 60 s"
        address = json.loads(sched_file.read_text())["address"]
        for _ in range(2):
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "dask", "worker", address, "--nthreads", "1",
                 "--host", "127.0.0.1", "--no-dashboard"], cwd=REPO, env=env,
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        with Client(address, timeout="30s") as c:
            c.wait_for_workers(2, timeout=120)
        out = tmp_path / "out"
        assert main(["campaign", str(small.path), "--scheduler", address, "--out", str(out),
                     "--batch-size", "2", "--quiet"]) == 3   # the small campaign's error rows
        printed = capsys.readouterr().out
        assert f"scheduler {address}" in printed and "this call ran 8, resumed 0" in printed
        assert_same_rows(read_results(out / RESULTS_FILE), serial_table)
        summary = json.loads((out / "summary.json").read_text())
        assert summary["runs"] == 8 and summary["missing"] == []
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=10)


def test_a_worker_killed_mid_campaign_loses_and_duplicates_no_run(small, serial_table, client,
                                                                  tmp_path):
    killed: list[int] = []

    def kill_one(state):
        if killed:
            return
        pids = client.run(os.getpid)
        deadline = time.monotonic() + 10
        while not (busy := [w for w, keys in client.processing().items()
                            if keys and w in pids]) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert busy, "no worker had a task in flight to kill"
        os.kill(pids[busy[0]], signal.SIGKILL)           # mid-task: Dask must rerun it
        killed.append(pids[busy[0]])

    outcome = run_campaign(small, tmp_path, client=client, batch_size=1, progress=kill_one)
    assert killed and outcome.lost == {}
    assert sorted(outcome.ran) == list(range(8))          # each id recorded exactly once
    table = read_results(tmp_path / RESULTS_FILE)
    assert len(table.run_id) == 8
    assert_same_rows(table, serial_table)
