"""The MAVLink bridge: the attitude mapping against closed forms, and a run driven by a
pymavlink client that streams Example 1's sines and checks the status it gets back."""

from __future__ import annotations

import json
import math
import shutil
import socket
import threading
import time

import numpy as np
import pytest

from adaptive.realtime.launch import CTRL_FIXED, RtOptions, read_log
from adaptive.realtime.mavlink import (
    NEUTRAL,
    RETRACT,
    YAW_IN_EARTH_FRAME,
    YAW_IN_VEHICLE_FRAME,
    attitude_setpoint,
    mavlink2,
    quaternion,
    yaw_pitch_roll,
)

LIMITS = np.radians([45.0, 20.0])
NAN3 = (math.nan,) * 3


def test_quaternion_is_the_rotation_of_the_model_frames():
    psi, theta = 0.4, -0.25
    w, x, y, z = quaternion(psi, theta)
    # the rotation matrix of q against Rz(psi) Ry(theta) (docs/model_conventions.md)
    rq = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                   [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                   [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    rz = np.array([[math.cos(psi), -math.sin(psi), 0], [math.sin(psi), math.cos(psi), 0],
                   [0, 0, 1]])
    ry = np.array([[math.cos(theta), 0, math.sin(theta)], [0, 1, 0],
                   [-math.sin(theta), 0, math.cos(theta)]])
    np.testing.assert_allclose(rq, rz @ ry, atol=1e-15)
    np.testing.assert_allclose(yaw_pitch_roll(quaternion(psi, theta)), (psi, theta, 0.0),
                               atol=1e-15)


def test_setpoints_accepted_and_refused_with_a_reason():
    q = quaternion(0.2, -0.1)
    sp = attitude_setpoint(YAW_IN_VEHICLE_FRAME, q, NAN3, LIMITS)
    np.testing.assert_allclose(sp.angles, [0.2, -0.1], atol=1e-15)
    rolled = np.array([math.cos(0.05), math.sin(0.05), 0.0, 0.0])     # 0.1 rad about x
    assert "roll" in attitude_setpoint(0, rolled, NAN3, LIMITS).refused
    assert "earth frame" in attitude_setpoint(YAW_IN_EARTH_FRAME, q, NAN3, LIMITS).refused
    assert "RETRACT" in attitude_setpoint(RETRACT, q, NAN3, LIMITS).refused
    far = attitude_setpoint(0, quaternion(0.0, math.radians(25.0)), NAN3, LIMITS)
    assert "elevation 25 deg is outside the field of regard +-20 deg" in far.refused
    np.testing.assert_array_equal(attitude_setpoint(NEUTRAL, q, NAN3, LIMITS).angles, 0.0)
    rate = attitude_setpoint(0, (math.nan,) * 4, (0.0, 0.3, -0.2), LIMITS)
    np.testing.assert_array_equal(rate.rates, [-0.2, 0.3])           # [yaw, pitch] rates
    assert "roll rate" in attitude_setpoint(0, (math.nan,) * 4, (0.1, 0, 0), LIMITS).refused
    assert "NaN" in attitude_setpoint(0, (math.nan,) * 4, NAN3, LIMITS).refused


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.skipif(shutil.which("cc") is None or shutil.which("make") is None,
                    reason="needs make and a C compiler")
def test_client_streams_example1_and_reads_the_recorded_angles(tmp_path):
    pytest.importorskip("pymavlink")
    mavutil = mavlink2()
    from scenarios import load_scenario
    from scenarios.rt import run_rt
    from scenarios.runner import setup_scenario

    duration, port = 1.0, _free_port()
    scenario = load_scenario("example1").with_duration(duration, "test")
    reference = setup_scenario(scenario).reference
    got: dict[str, list] = {"status": [], "text": [], "sent": []}

    def client(stop: threading.Event) -> None:
        conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255,
                                          dialect="common")
        t_start = time.monotonic()
        next_send = t_start
        roll_sent = False
        while not stop.is_set():
            now = time.monotonic()
            if now >= next_send:
                # one the gimbal must refuse, once the bridge is surely up (it answers)
                if not roll_sent and len(got["status"]) >= 5:
                    q = [math.cos(0.05), math.sin(0.05), 0.0, 0.0]
                    roll_sent = True
                else:
                    r = reference(np.array([now - t_start]))[0]
                    q = quaternion(r[0], r[1]).tolist()
                    got["sent"].append(yaw_pitch_roll(np.array(q, np.float32).astype(float))[:2])
                conn.mav.gimbal_device_set_attitude_send(1, 154, YAW_IN_VEHICLE_FRAME, q,
                                                         *NAN3)
                next_send += 0.01                          # 100 Hz
            msg = conn.recv_match(blocking=True, timeout=0.002)
            if msg is None:
                continue
            if msg.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS":
                got["status"].append((msg.time_boot_ms, list(msg.q)))
            elif msg.get_type() == "STATUSTEXT":
                got["text"].append(msg.text)

    stop = threading.Event()
    thread = threading.Thread(target=client, args=(stop,))
    r = run_rt(scenario, "adrc", tmp_path, options=RtOptions(
        priority=0, cpus=(-1, -1), timeout_ticks=500, hardware_timeout_ticks=500),
        mavlink=f"udpin:127.0.0.1:{port}", status_hz=50.0,
        on_start=lambda procs: thread.start())
    time.sleep(0.1)
    stop.set()
    thread.join()
    assert r["mavlink"]["returncode"] == 0, r["mavlink"]
    hw = read_log(tmp_path / "hardware_log.bin")
    # every status is the encoder angles the hardware read at its tick (float32 quaternion)
    assert len(got["status"]) >= 10
    for ms, q in got["status"]:
        yaw, pitch, _ = yaw_pitch_roll(np.array(q))
        np.testing.assert_allclose([yaw, pitch], hw[ms, 2:4], atol=2e-6)
    # the controller tracked the streamed sines: each reference it used was one sent
    ctrl = read_log(tmp_path / "controller_log.bin")
    used = np.unique(ctrl[:, CTRL_FIXED + 2:CTRL_FIXED + 4], axis=0)
    sent = np.array(got["sent"])
    moved = used[np.any(used != 0.0, axis=1)]
    assert moved.shape[0] > 20
    dist = np.abs(moved[:, None, :] - sent[None, :, :]).max(axis=2).min(axis=1)
    assert dist.max() < 1e-6
    refusals = [json.loads(line) for line in (tmp_path / "mavlink_log.jsonl").open()
                if "refused" in line]
    assert len(refusals) == 1 and "roll" in refusals[0]["reason"]
    assert any("roll" in t for t in got["text"])
