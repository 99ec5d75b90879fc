"""MAVLink gimbal-device bridge: the reference from ``GIMBAL_DEVICE_SET_ATTITUDE``, the measured
attitude back as ``GIMBAL_DEVICE_ATTITUDE_STATUS`` (and ``HEARTBEAT``).

Frames (docs/model_conventions.md): the camera frame ``m`` is the base frame ``b`` turned by
``Rz(psi_a) Ry(theta_m)``. MAVLink's gimbal quaternion in the vehicle frame is taken as the
rotation ``b -> m`` (Hamilton, ``[w, x, y, z]``), decomposed Z-Y-X: yaw -> ``psi_a``, pitch
-> ``theta_m``. The two-axis gimbal refuses, with the reason sent back as ``STATUSTEXT`` and
logged, what it cannot do: a roll (angle or rate), yaw in the earth frame (it tracks joint
angles, not an attitude in the world), retract, angles outside the field of regard, and a
message with neither a quaternion nor rates. A NaN quaternion with finite rates is rate
control: the reference moves at ``angular_velocity_z`` (yaw) and ``_y`` (pitch), integrated
here; ``NEUTRAL`` is the reference 0, as is the reference until the first setpoint
(written when the bridge attaches: the loop starts then). The status carries the encoder
angles of the newest sample (its ``time_boot_ms``: the sample's tick times the period, in
ms from tick 0), rates NaN (not measured).

Run as ``python -m adaptive.realtime.mavlink SHM URL STATUS_HZ DURATION AZ_LIMIT EL_LIMIT
LOG`` (started by ``gimbal rt --mavlink URL``).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["Setpoint", "attitude_setpoint", "mavlink2", "quaternion", "yaw_pitch_roll",
           "run_bridge"]

#: MAVLink GIMBAL_DEVICE_FLAGS (common.xml).
RETRACT, NEUTRAL, ROLL_LOCK, PITCH_LOCK, YAW_LOCK = 1, 2, 4, 8, 16
YAW_IN_VEHICLE_FRAME, YAW_IN_EARTH_FRAME = 32, 64
#: A roll below this is taken as none [rad] (a float32 quaternion's rounding).
ROLL_TOLERANCE = 1e-4


def quaternion(psi_a: float, theta_m: float) -> NDArray[np.float64]:
    """``[w, x, y, z]`` of ``Rz(psi_a) Ry(theta_m)``."""
    cz, sz = math.cos(psi_a / 2), math.sin(psi_a / 2)
    cy, sy = math.cos(theta_m / 2), math.sin(theta_m / 2)
    return np.array([cz * cy, -sz * sy, cz * sy, sz * cy])


def yaw_pitch_roll(q: NDArray[np.float64]) -> tuple[float, float, float]:
    """Z-Y-X angles [rad] of the unit quaternion ``[w, x, y, z]`` (normalised here)."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    return yaw, pitch, roll


@dataclass(frozen=True)
class Setpoint:
    """What a ``GIMBAL_DEVICE_SET_ATTITUDE`` asks: angles, rates, or a refusal."""

    angles: NDArray[np.float64] | None = None
    """``[psi_a, theta_m]`` [rad] to track."""
    rates: NDArray[np.float64] | None = None
    """``[psi_a_dot, theta_m_dot]`` [rad/s] to move the reference at."""
    refused: str = ""
    """Why the gimbal cannot do it (empty: accepted)."""


def attitude_setpoint(flags: int, q: Any, rates_xyz: Any, limits: NDArray[np.float64]
                      ) -> Setpoint:
    """The two-axis setpoint of one ``GIMBAL_DEVICE_SET_ATTITUDE`` (module docstring).

    Parameters
    ----------
    flags : int
        ``GIMBAL_DEVICE_FLAGS``.
    q : sequence of 4 float
        ``[w, x, y, z]``; all NaN: no attitude (rate control).
    rates_xyz : sequence of 3 float
        ``angular_velocity_x, _y, _z`` [rad/s]; NaN: none.
    limits : ndarray, shape (2,)
        Field-of-regard limits ``|psi_a|``, ``|theta_m|`` [rad].
    """
    if flags & RETRACT:
        return Setpoint(refused="RETRACT: this gimbal has no retracted position")
    if flags & YAW_IN_EARTH_FRAME or (flags & YAW_LOCK and not flags & YAW_IN_VEHICLE_FRAME):
        return Setpoint(refused="yaw in the earth frame: this gimbal tracks joint angles in "
                                "the vehicle frame (set YAW_IN_VEHICLE_FRAME)")
    if flags & NEUTRAL:
        return Setpoint(angles=np.zeros(2))
    q_arr = np.asarray(q, dtype=float)
    w = np.asarray(rates_xyz, dtype=float)
    if np.isfinite(w[0]) and abs(w[0]) > 0:
        return Setpoint(refused=f"roll rate {w[0]:.4g} rad/s: a two-axis gimbal cannot roll")
    if np.all(np.isfinite(q_arr)) and np.linalg.norm(q_arr) > 0:
        yaw, pitch, roll = yaw_pitch_roll(q_arr)
        if abs(roll) > ROLL_TOLERANCE:
            return Setpoint(refused=f"roll {math.degrees(roll):.3g} deg: a two-axis gimbal "
                                    "cannot roll")
        angles = np.array([yaw, pitch])
        outside = np.abs(angles) > limits
        if outside.any():
            axis = ("azimuth", "elevation")[int(np.argmax(outside))]
            j = int(np.argmax(outside))
            return Setpoint(refused=f"{axis} {math.degrees(angles[j]):.3g} deg is outside "
                                    f"the field of regard +-{math.degrees(limits[j]):.3g} deg")
        return Setpoint(angles=angles)
    if np.all(np.isfinite(w[1:])):
        return Setpoint(rates=np.array([w[2], w[1]]))
    return Setpoint(refused="neither a quaternion nor angular velocities (all NaN)")


def mavlink2() -> Any:
    """pymavlink's ``mavutil`` speaking MAVLink 2 (the gimbal-device messages have ids above
    255, which MAVLink 1 cannot carry); it must be the first import of pymavlink."""
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    return mavutil


def run_bridge(shm_name: str, url: str, status_hz: float, duration: float,
               limits: NDArray[np.float64], log_path: str) -> int:
    """Serve one run: setpoints in, status out, until ``duration`` s after tick 0.

    Writes ``log_path``: one JSON line per status sent (``tick``, ``q``) and per refusal
    (``refused``, ``reason``). Returns 0.
    """
    from .shared import HardwareShm

    mavutil = mavlink2()
    hw = HardwareShm(shm_name)
    conn = mavutil.mavlink_connection(url, source_system=1, dialect="common",
                                      source_component=mavutil.mavlink.MAV_COMP_ID_GIMBAL)
    mav = conn.mav
    ref, rates = np.zeros(2), np.zeros(2)
    hw.write_reference(ref)              # the loop starts once a first reference is there
    while hw.t0_ns == 0:
        time.sleep(0.001)
    dt = hw.dt
    end = hw.t0_ns + int(duration * 1e9)
    next_status = next_beat = last = time.monotonic_ns()
    with open(log_path, "w") as log:
        while (now := time.monotonic_ns()) < end:
            msg = conn.recv_match(type="GIMBAL_DEVICE_SET_ATTITUDE", blocking=True,
                                  timeout=0.002)
            now = time.monotonic_ns()
            if rates.any():
                ref = ref + rates * (now - last) * 1e-9
            last = now
            if msg is not None:
                sp = attitude_setpoint(msg.flags, msg.q, (msg.angular_velocity_x,
                                       msg.angular_velocity_y, msg.angular_velocity_z), limits)
                if sp.refused:
                    mav.statustext_send(mavutil.mavlink.MAV_SEVERITY_WARNING,
                                        f"gimbal: {sp.refused}"[:50].encode())
                    log.write(json.dumps({"refused": True, "reason": sp.refused}) + "\n")
                elif sp.angles is not None:
                    ref, rates = sp.angles, np.zeros(2)
                else:
                    rates = np.asarray(sp.rates)
                hw.write_reference(np.clip(ref, -limits, limits))
            if now >= next_beat:
                mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GIMBAL,
                                   mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                   mavutil.mavlink.MAV_STATE_ACTIVE)
                next_beat += 1_000_000_000
            if now >= next_status:
                s = hw.read_sample()
                if s.tick >= 0:
                    q = quaternion(s.enc[0], s.enc[1])
                    nan = float("nan")
                    mav.gimbal_device_attitude_status_send(
                        0, 0, int(round(s.tick * dt * 1e3)), YAW_IN_VEHICLE_FRAME,
                        [float(v) for v in q], nan, nan, nan, 0, nan, nan, 0)
                    log.write(json.dumps({"tick": int(s.tick), "q": q.tolist()}) + "\n")
                next_status += int(1e9 / status_hz)
    hw.close()
    return 0


if __name__ == "__main__":
    name, url, hz, dur, az, el, path = sys.argv[1:8]
    sys.exit(run_bridge(name, url, float(hz), float(dur), np.array([float(az), float(el)]),
                        path))
