"""New controller parameters from another process: taken at a tick boundary without the loop
waiting, kept when the writer is killed, and a restarted writer is picked up.

The check is independent of timing: the controller's own step (CasADi, the export's
source) replayed over the samples the loop consumed, with each row's parameter vector,
gives the commands the compiled loop wrote.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from adaptive.embedded.controller_c import controller_step
from adaptive.realtime.launch import CTRL_FIXED, RtOptions, read_log
from scenarios import load_scenario
from scenarios.export import discrete_scenario
from scenarios.rt import run_rt
from scenarios.runner import make_controller, setup_scenario

pytestmark = pytest.mark.skipif(shutil.which("cc") is None or shutil.which("make") is None,
                                reason="needs make and a C compiler")
ROOT = Path(__file__).resolve().parents[3]

_WRITER = """
import sys, time
import numpy as np
from adaptive.realtime.launch import read_log
from adaptive.realtime.shared import ParamsShm
shm, log, wait, values = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
slot = ParamsShm(shm)
after = read_log(log).shape[0] + wait          # `wait` ticks from now
while read_log(log).shape[0] < after:
    slot.beat()
    time.sleep(0.001)
slot.write(np.array(values.split(","), dtype=float))
while sys.argv[5] == "stay":
    slot.beat()
    time.sleep(0.01)
"""


def _writer(procs, wait: int, p, stay: bool) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "-c", _WRITER, procs.shm,
                             str(procs.folder / "controller_log.bin"), str(wait),
                             ",".join(repr(float(v)) for v in p), "stay" if stay else "go"],
                            env=env)


def test_writer_killed_and_restarted_while_the_loop_runs(tmp_path):
    scenario = load_scenario("example1").with_duration(4.0, "test")
    setup = setup_scenario(discrete_scenario(scenario))
    controller = make_controller("adrc", setup)
    step = controller_step(controller, setup.nominal.to_vector(), setup.loop_config)
    p0 = step.defaults
    p1, p2 = p0.copy(), p0.copy()
    k1 = list(step.param_names).index("k1_a")
    p1[k1] *= 1.2
    p2[k1] *= 0.9
    writers: dict = {}

    def on_start(procs):
        writers["first"] = _writer(procs, 100, p1, stay=True)
        end = time.monotonic() + 20
        log = procs.folder / "controller_log.bin"
        while time.monotonic() < end and not (log.is_file() and read_log(log).shape[0]
                                               and read_log(log)[-1, 5] >= 1):
            time.sleep(0.002)
        writers["first"].send_signal(signal.SIGKILL)     # mid-run, after its one vector
        writers["first"].wait()
        writers["second"] = _writer(procs, 100, p2, stay=False)

    r = run_rt(scenario, "adrc", tmp_path, options=RtOptions(
        priority=0, cpus=(-1, -1), timeout_ticks=500, hardware_timeout_ticks=500),
        on_start=on_start)
    writers["second"].wait(timeout=30)
    ctrl = read_log(tmp_path / "controller_log.bin")
    counts = ctrl[:, 5].astype(int)
    assert r["hardware"]["ticks"] == 4000 and ctrl[-1, 0] == 3999   # the loop went on
    assert set(np.unique(counts)) == {0, 1, 2} and np.all(np.diff(counts) >= 0)
    assert writers["first"].returncode == -signal.SIGKILL
    info = json.loads((tmp_path / "rt.json").read_text())["controller_process"]
    assert info["params_updates"] == 2 and info["params_count"] == 2
    # the commands are the controller's step with each row's vector, on the samples it read
    n_in = len(step.input_names)
    init = np.r_[0.0, 0.0, setup.reference(np.zeros(1))[0]]
    x = np.asarray(step.init(init)).ravel()
    by_count = {0: p0, 1: p1, 2: p2}
    for row, count in zip(ctrl, counts, strict=True):
        x_next, out = step.step(x, row[CTRL_FIXED:CTRL_FIXED + n_in],
                                *step.parameter_inputs(by_count[count]))
        np.testing.assert_allclose(np.asarray(out).ravel(), row[CTRL_FIXED + n_in:],
                                   rtol=1e-12, atol=1e-300)
        x = np.asarray(x_next).ravel()
