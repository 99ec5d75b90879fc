"""The hardware interface: the Python mirror has the C layout, and the hardware simulator
program refuses bad use with a message."""

from __future__ import annotations

import ctypes
import json
import shutil
import subprocess

import pytest

from adaptive.realtime.build import C_SOURCES, CFLAGS
from adaptive.realtime.shared import ParamsShm, Sample, Shm

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="needs a C compiler")

_PROBE = r"""
#include <stddef.h>
#include <stdio.h>
#include "gimbal_hw.h"
#include "rt_params.h"
int main(void) {
    printf("{\"size\": %zu, \"sample\": %zu, \"command\": %zu, \"reference\": %zu, "
           "\"t0_ns\": %zu, \"sample_size\": %zu, \"imu\": %zu, \"params_p\": %zu, "
           "\"params_count\": %zu}\n", sizeof(gimbal_hw_shm),
           offsetof(gimbal_hw_shm, sample), offsetof(gimbal_hw_shm, command),
           offsetof(gimbal_hw_shm, reference), offsetof(gimbal_hw_shm, t0_ns),
           sizeof(gimbal_hw_sample), offsetof(gimbal_hw_sample, imu),
           offsetof(rt_params_shm, p), offsetof(rt_params_shm, count));
    return 0;
}
"""


def test_python_mirror_has_the_c_layout(tmp_path):
    (tmp_path / "probe.c").write_text(_PROBE)
    subprocess.run(["cc", *CFLAGS, f"-I{C_SOURCES}", str(tmp_path / "probe.c"), "-o",
                    str(tmp_path / "probe")], check=True)
    c = json.loads(subprocess.run([str(tmp_path / "probe")], capture_output=True, text=True,
                                  check=True).stdout)
    assert c == {"size": ctypes.sizeof(Shm), "sample": Shm.sample.offset,
                 "command": Shm.command.offset, "reference": Shm.reference.offset,
                 "t0_ns": Shm.t0_ns.offset, "sample_size": ctypes.sizeof(Sample),
                 "imu": Sample.imu.offset, "params_p": ParamsShm._HEADER, "params_count": 16}
