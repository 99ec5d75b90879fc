"""The hardware interface's shared memory from Python (``c/gimbal_hw.h`` mirrored by ctypes).

For processes beside the loop that are not real-time themselves: a reference source (the
MAVLink bridge writes the angles to track), a monitor reading the samples, a writer of new
controller parameters (:class:`ParamsShm`). Reads and
writes follow the seqlock protocol of ``gimbal_hw.c`` (on x86-64, whose stores are not
reordered with each other, ctypes' plain copies keep its order).
"""

from __future__ import annotations

import ctypes
import mmap
import time
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

__all__ = ["HardwareShm", "ParamsShm", "Sample", "Shm"]

MAGIC = 0x4742484D
VERSION = 1


class Sample(ctypes.Structure):
    """``gimbal_hw_sample``."""

    _fields_ = [("tick", ctypes.c_int64), ("t_ns", ctypes.c_int64),
                ("enc", ctypes.c_double * 2), ("imu", ctypes.c_double * 12)]


class _Command(ctypes.Structure):
    _fields_ = [("tick", ctypes.c_int64), ("t_ns", ctypes.c_int64),
                ("tau", ctypes.c_double * 2), ("flags", ctypes.c_int64)]


class _Reference(ctypes.Structure):
    _fields_ = [("count", ctypes.c_int64), ("t_ns", ctypes.c_int64),
                ("ref", ctypes.c_double * 2)]


def _slot(value: type[ctypes.Structure]) -> type[ctypes.Structure]:
    return type(f"{value.__name__}Slot", (ctypes.Structure,), {"_fields_": [
        ("seq", ctypes.c_uint32), ("pad", ctypes.c_uint32), ("value", value)]})


class Shm(ctypes.Structure):
    """``gimbal_hw_shm``."""

    _fields_ = [("magic", ctypes.c_uint32), ("version", ctypes.c_uint32),
                ("dt_ns", ctypes.c_int64), ("t0_ns", ctypes.c_int64),
                ("controller_ready", ctypes.c_int32), ("hardware_done", ctypes.c_int32),
                ("sample", _slot(Sample)), ("command", _slot(_Command)),
                ("reference", _slot(_Reference))]


class HardwareShm:
    """The shared object ``name`` (``/dev/shm/<name>``) of a running loop.

    Parameters
    ----------
    name : str
        The object's name as the processes were given it (``/gimbal_rt_...``).
    timeout : float
        Seconds to wait for the hardware side to create it.
    """

    def __init__(self, name: str, timeout: float = 10.0) -> None:
        path = Path("/dev/shm") / name.lstrip("/")
        end = time.monotonic() + timeout
        while True:
            if path.is_file() and path.stat().st_size >= ctypes.sizeof(Shm):
                with path.open("r+b") as f:
                    self._map = mmap.mmap(f.fileno(), ctypes.sizeof(Shm))
                self.shm = Shm.from_buffer(self._map)
                if self.shm.magic == MAGIC:
                    break
                del self.shm
                self._map.close()
            if time.monotonic() > end:
                raise TimeoutError(f"no hardware interface at {path} within {timeout} s")
            time.sleep(0.002)
        if self.shm.version != VERSION:
            raise ValueError(f"{path}: interface version {self.shm.version}, expected "
                             f"{VERSION}")

    @property
    def t0_ns(self) -> int:
        """Due time of tick 0 (0 until the hardware has started)."""
        return int(self.shm.t0_ns)

    @property
    def dt(self) -> float:
        """Tick period [s]."""
        return self.shm.dt_ns * 1e-9

    def read_sample(self) -> Sample:
        """The newest sample (a consistent copy)."""
        slot = self.shm.sample
        while True:
            a = slot.seq
            if a & 1:
                continue
            copy = Sample.from_buffer_copy(slot.value)
            if slot.seq == a:
                return copy

    def write_reference(self, ref: NDArray[np.float64]) -> None:
        """Publish the angles to track ``[psi_a, theta_m]`` [rad]."""
        slot = self.shm.reference
        value = _Reference(slot.value.count + 1, time.monotonic_ns(),
                           (ctypes.c_double * 2)(*map(float, ref)))
        s = slot.seq
        slot.seq = s + 1
        ctypes.memmove(ctypes.addressof(slot.value), ctypes.addressof(value),
                       ctypes.sizeof(value))
        slot.seq = s + 2

    def close(self) -> None:
        """Unmap (the object stays until the launcher removes it)."""
        del self.shm
        self._map.close()


class ParamsShm:
    """The controller's parameter slot (``c/rt_params.h``, object ``<shm name>_params``): a
    writer (an online trainer) hands it new vectors; the controller takes the newest at a
    tick boundary and never waits.

    Parameters
    ----------
    name : str
        The run's shared-object name (the slot is ``name + "_params"``).
    timeout : float
        Seconds to wait for the controller to create it.
    """

    _MAGIC = 0x47425052
    _HEADER = 32           # magic, seq (uint32 each), n, count, heartbeat_ns (int64 each)

    def __init__(self, name: str, timeout: float = 10.0) -> None:
        path = Path("/dev/shm") / (name.lstrip("/") + "_params")
        end = time.monotonic() + timeout
        while not (path.is_file() and path.stat().st_size >= self._HEADER
                   and int(np.fromfile(path, np.uint32, 1)[0]) == self._MAGIC):
            if time.monotonic() > end:
                raise TimeoutError(f"no parameter slot at {path} within {timeout} s")
            time.sleep(0.002)
        with path.open("r+b") as f:
            self._map = mmap.mmap(f.fileno(), 0)
        self._seq = ctypes.c_uint32.from_buffer(self._map, 4)
        self.n = int(ctypes.c_int64.from_buffer(self._map, 8).value)
        self._count = ctypes.c_int64.from_buffer(self._map, 16)
        self._beat = ctypes.c_int64.from_buffer(self._map, 24)
        self._p = (ctypes.c_double * self.n).from_buffer(self._map, self._HEADER)

    def write(self, p: NDArray[np.float64]) -> int:
        """Hand over the vector ``p`` (``n`` values, ``gimbal_ctrl.h`` order); its count."""
        p = np.ascontiguousarray(p, dtype=np.float64)
        if p.shape != (self.n,):
            raise ValueError(f"parameter vector of shape {p.shape}; the controller has "
                             f"{self.n}")
        s = self._seq.value
        self._seq.value = s + 1
        ctypes.memmove(self._p, p.ctypes.data, p.nbytes)
        self._count.value += 1
        self._seq.value = s + 2
        self.beat()
        return int(self._count.value)

    def beat(self) -> None:
        """The writer's sign of life."""
        self._beat.value = time.monotonic_ns()

    def close(self) -> None:
        """Unmap."""
        del self._seq, self._count, self._beat, self._p
        self._map.close()
