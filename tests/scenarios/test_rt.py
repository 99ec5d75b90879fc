"""``gimbal rt`` end to end: the hardware simulator and the controller loop as two processes.

No test asserts a time: the equality tests run in lockstep (each side waits for the other);
the real-time test checks what holds whatever the timing (the controller reads exactly what
the hardware published, the hardware applies exactly what the controller wrote, the counts
of late samples match the logs); the kill tests check the watchdogs' tick arithmetic.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import time

import h5py
import numpy as np
import pytest
from random_nets import random_net_file  # the shared random net file

from adaptive.base_motion import BASE_NAMES
from adaptive.realtime.launch import CTRL_FIXED, RtOptions, read_log
from scenarios import load_scenario
from scenarios.cli import main
from scenarios.rt import run_rt

pytestmark = pytest.mark.skipif(shutil.which("make") is None or shutil.which("cc") is None
                                or not os.path.isdir("/dev/shm"),
                                reason="needs make, a C compiler and POSIX shared memory")

LOCKSTEP = RtOptions(lockstep=True, priority=0, cpus=(-1, -1))


@pytest.fixture(scope="module")
def net_file(tmp_path_factory):
    """A random net (seeded) fed the base motion, of a few rad/s^2."""
    return random_net_file(tmp_path_factory.mktemp("net"), 11)


def _scenario(name: str, duration: float):
    return load_scenario(name).with_duration(duration, "test")


@pytest.mark.parametrize("controller", ["adrc", "ctm_adrc"])
def test_lockstep_run_equals_the_simulation(controller, tmp_path):
    r = run_rt(_scenario("example1", 0.3), controller, tmp_path, options=LOCKSTEP)
    n, d = 300, 1
    eq = r["equal_to_simulation"]
    assert eq["ticks_compared"] == n - d       # every command that acted in the simulation
    assert eq["inputs_max_rel_err"] <= 1e-12 and eq["outputs_max_rel_err"] <= 1e-12
    assert r["late_samples"] == 0 and r["deadline_misses"] == 0
    for axis, sim in r["sim_mte_deg"].items():
        assert r["mte_deg"][axis] == pytest.approx(sim, rel=1e-9)
    assert r["replay"]["encoder_max_abs_diff_rad"] <= 1e-12
    with h5py.File(tmp_path / f"{controller}.h5") as f:
        assert f["signals/q"].shape == (n, 2) and f.attrs["status"] == "ok"
    assert json.loads((tmp_path / "rt.json").read_text())["ticks"] == n


def test_nn_adrc_with_imu_channels_equals_the_simulation(net_file, tmp_path):
    r = run_rt(_scenario("example1_imu", 0.2), "nn_adrc", tmp_path, weights=net_file,
               options=LOCKSTEP)
    eq = r["equal_to_simulation"]
    assert eq["ticks_compared"] == 199 and eq["equal"]
    ctrl = read_log(tmp_path / "controller_log.bin")
    layout = json.loads((tmp_path / "build" / "controller" / "layout.json").read_text())
    assert layout["inputs"][4:] == [f"imu_{b}" for b in BASE_NAMES]
    assert ctrl.shape[1] == CTRL_FIXED + len(layout["inputs"]) + len(layout["outputs"])
    assert np.abs(ctrl[:, CTRL_FIXED + 4:CTRL_FIXED + 16]).max() > 0   # the IMU was read


def test_real_time_exchange_delivers_what_each_side_wrote(tmp_path):
    options = RtOptions(hardware_timeout_ticks=200, timeout_ticks=200, keep_awake=True)
    started: list = []
    r = run_rt(_scenario("example1", 0.3), "adrc", tmp_path, options=options,
               on_start=lambda procs: started.extend(procs.keepers))
    assert len(started) == 2 and all(k.returncode is not None for k in started)
    hw = read_log(tmp_path / "hardware_log.bin")
    ctrl = read_log(tmp_path / "controller_log.bin")
    assert hw.shape[0] == 300 and r["watchdogs"]["controller_lost_tick"] == -1
    ticks = ctrl[:, 0].astype(int)
    assert np.all(np.diff(ticks) >= 1)
    # the encoders the controller stepped on are those the hardware read at that tick
    np.testing.assert_array_equal(ctrl[:, CTRL_FIXED:CTRL_FIXED + 2], hw[ticks, 2:4])
    # a fresh torque at tick j is the command computed from sample j - 1
    fresh = np.flatnonzero(hw[:, 6] == 1)
    by_tick = dict(zip(ticks, ctrl[:, CTRL_FIXED + 4:CTRL_FIXED + 6], strict=True))
    for j in fresh:
        np.testing.assert_array_equal(hw[j, 4:6], by_tick[j - 1])
    assert r["late_samples"] == 299 - fresh.size     # ticks 1..299 without a fresh command
    eq = r["equal_to_simulation"]
    assert eq["ticks_compared"] == 0 or eq["equal"]
    if r["late_samples"] == 0 and np.all(np.diff(ticks) == 1):   # nothing missed: all equal
        assert eq["ticks_compared"] == 299
        for axis, sim in r["sim_mte_deg"].items():
            assert r["mte_deg"][axis] == pytest.approx(sim, rel=1e-9)
    for key in ("period_jitter_us", "exchange_latency_us", "controller_step_us"):
        assert set(r[key]) == {"p50", "p99", "max"}
        assert 0 <= r[key]["p50"] <= r[key]["p99"] <= r[key]["max"]


def _kill_after(side: str, ticks: int, seen: dict, hold_other: bool = False):
    """Kill ``side`` once it logged ``ticks``; ``hold_other``: stop the other process
    around the kill (a lockstep run is too fast to be caught otherwise: the hardware then
    waits for the stopped controller's command, well within its one-second limit)."""
    def kill(procs):
        proc, other = ((procs.hardware, procs.controller) if side == "hardware"
                       else (procs.controller, procs.hardware))
        end = time.monotonic() + 30
        while procs.ticks_done(side) < ticks and time.monotonic() < end:
            time.sleep(0.001)
        if hold_other:
            os.kill(other.pid, signal.SIGSTOP)
        os.kill(proc.pid, signal.SIGKILL)
        seen["at"] = procs.ticks_done(side)
        if hold_other:
            os.kill(other.pid, signal.SIGCONT)
    return kill


@pytest.mark.parametrize("options", [LOCKSTEP, RtOptions(hardware_timeout_ticks=100)],
                         ids=["lockstep", "real_time"])
def test_hardware_killed_controller_goes_safe(options, tmp_path):
    seen: dict = {}
    r = run_rt(_scenario("example1", 2.0), "adrc", tmp_path, options=options,
               on_start=_kill_after("hardware", 100, seen, hold_other=options.lockstep))
    hw = read_log(tmp_path / "hardware_log.bin")
    ctrl = read_log(tmp_path / "controller_log.bin")
    assert r["hardware"]["returncode"] == -signal.SIGKILL
    assert r["controller_process"]["status"] == "hardware lost"
    # the first sample that never came is the one after the last the hardware published;
    # the hardware logs a tick after publishing its sample, so a kill in between leaves
    # one published sample unlogged
    lost = r["watchdogs"]["hardware_lost_tick"]
    assert lost == ctrl[-1, 0] + 1 and lost - hw.shape[0] in (0, 1)
    assert 100 <= hw.shape[0] < 2000
    assert r["watchdogs"]["hardware_silent_us"] > 0


def test_controller_killed_hardware_commands_zero(tmp_path):
    seen: dict = {}
    timeout = 20
    r = run_rt(_scenario("example1", 1.0), "adrc", tmp_path,
               options=RtOptions(timeout_ticks=timeout, hardware_timeout_ticks=500),
               on_start=_kill_after("controller", 200, seen))
    hw = read_log(tmp_path / "hardware_log.bin")
    assert r["controller_process"]["returncode"] == -signal.SIGKILL
    assert hw.shape[0] == 1000                       # the hardware ran to the end
    lost = r["watchdogs"]["controller_lost_tick"]
    last_fresh = int(np.flatnonzero(hw[:, 6] == 1)[-1])
    # the first tick served on time after `timeout` ticks without a fresh command
    due = last_fresh + timeout + 1
    dt_ns = 1e6
    assert lost >= due and lost > seen["at"] and hw[lost, 0] < dt_ns
    assert np.all(hw[due:lost, 0] >= dt_ns)
    np.testing.assert_array_equal(hw[lost:, 4:6], 0.0)      # zero torque from then on
    assert np.all(hw[lost:, 7] == 1) and np.all(hw[:lost, 7] == 0)
    assert r["hardware"]["status"] == "controller lost"


def test_cli_rt_writes_rt_json_and_checks_options(tmp_path, capsys):
    out = tmp_path / "rt"
    assert main(["rt", "example1", "--controller", "adrc", "--duration", "0.1",
                 "--lockstep", "--priority", "0", "--out", str(out)]) == 0
    assert "equal to the simulation over 99 ticks: True" in capsys.readouterr().out
    assert json.loads((out / "rt.json").read_text())["lockstep"] is True
    assert main(["rt", "example1", "--controller", "adrc", "--priority", "120",
                 "--out", str(tmp_path / "bad")]) == 2
    assert "--priority" in capsys.readouterr().err
    assert main(["rt", "example2_switch", "--controller", "adrc", "--out",
                 str(tmp_path / "switch")]) == 2
    assert "plant switch" in capsys.readouterr().err
    assert main(["rt", "example1", "--controller", "adrc", "--mavlink", "tcp:1.2.3.4:5",
                 "--out", str(tmp_path / "url")]) == 2
    assert "--mavlink" in capsys.readouterr().err
