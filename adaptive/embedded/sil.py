"""Software in the loop: the exported C controller, compiled, closing the simulated loop.

:class:`CController` calls ``libgimbal_ctrl.so`` of an export folder through ctypes (its
structs mirrored from ``layout.json``). :func:`run_sil` steps the project's plant with it:
the loop's own discrete step (:attr:`adaptive.loop.ClosedLoop.step`, the same plant step,
computation delay and signals as every simulation) around a stand-in controller whose state
is the command, which the C controller writes before each step. The encoders are read by
the plant's own ``measure`` and the IMU's base signals are those the simulation's
controller saw (the scenario's same noise), so only the controller differs.
"""

from __future__ import annotations

import ctypes
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from ..loop import DIVERGENCE_BOUNDS, ClosedLoop, LoopConfig
from ..plant import GimbalPlant

__all__ = ["CController", "HeldCommand", "run_sil"]

_CTYPES = {"double": ctypes.c_double, "single": ctypes.c_float}


class CController:
    """The export's library (``make libgimbal_ctrl.so`` in ``folder``) behind numpy calls."""

    def __init__(self, folder: Path) -> None:
        layout = json.loads((folder / "layout.json").read_text())
        self.layout = layout
        real = _CTYPES[layout["precision"]]
        self.dtype = np.float64 if layout["precision"] == "double" else np.float32
        n_x, n_p, n_theta = len(layout["state"]), len(layout["params"]), layout["n_theta"]
        self.n_theta = n_theta
        self.n_in, self.n_out = len(layout["inputs"]), len(layout["outputs"])
        sz = {k: max(1, v) for k, v in layout["work"].items()}

        class State(ctypes.Structure):
            _fields_ = [("x", real * n_x), ("x_next", real * n_x),
                        ("arg", ctypes.c_void_p * sz["arg"]),
                        ("res", ctypes.c_void_p * sz["res"]), ("iw", ctypes.c_int * sz["iw"]),
                        ("w", real * sz["w"])]

        class Params(ctypes.Structure):
            _fields_ = [("p", (real * n_p) * 2), ("active", ctypes.c_int),
                        ("reading", ctypes.c_int),
                        *([("theta", (real * n_theta) * 2), ("slot", (ctypes.c_int * 2) * 2)]
                          if n_theta else [])]

        self._lib = ctypes.CDLL(str(folder / "libgimbal_ctrl.so"))
        self.state, self.params = State(), Params()
        self._lib.gimbal_ctrl_params_default(ctypes.byref(self.params))
        self._in = (real * self.n_in)()
        self._out = (real * self.n_out)()

    def init(self, first: NDArray[np.float64]) -> None:
        """``gimbal_ctrl_init`` from the first inputs."""
        self._in[:] = [float(v) for v in first]
        self._lib.gimbal_ctrl_init(ctypes.byref(self.state), ctypes.byref(self.params),
                                   self._in)

    def step(self, inputs: NDArray[np.float64]) -> NDArray[np.float64]:
        """``gimbal_ctrl_step``: the outputs of one sample (as float64)."""
        self._in[:] = [float(v) for v in inputs]
        self._lib.gimbal_ctrl_step(ctypes.byref(self.state), ctypes.byref(self.params),
                                   self._in, self._out)
        return np.array(self._out[:], dtype=np.float64)

    def set_params(self, p: NDArray[np.float64]) -> int:
        """``gimbal_ctrl_set_params`` (0: taken, acting from the next step)."""
        arr = np.ascontiguousarray(p, dtype=self.dtype)
        return int(self._lib.gimbal_ctrl_set_params(
            ctypes.byref(self.params), arr.ctypes.data_as(ctypes.c_void_p), arr.size))

    def install_weights(self, theta: NDArray[np.float64], revertible: bool = True) -> int:
        """``gimbal_ctrl_install_weights`` (0: taken, blended in from the next step; 2: the
        previous net is still in use)."""
        arr = np.ascontiguousarray(theta, dtype=self.dtype)
        return int(self._lib.gimbal_ctrl_install_weights(
            ctypes.byref(self.params), ctypes.byref(self.state),
            arr.ctypes.data_as(ctypes.c_void_p), arr.size, int(revertible)))

    def restore_weights(self) -> int:
        """``gimbal_ctrl_restore_weights`` (0: taken, from the next step)."""
        return int(self._lib.gimbal_ctrl_restore_weights(ctypes.byref(self.params)))

    def acting_weights(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``theta`` and ``theta_prev`` of the active buffer (copies of their slots)."""
        slot = self.params.slot[self.params.active]
        return (np.array(self.params.theta[slot[0]][:]),
                np.array(self.params.theta[slot[1]][:]))


class HeldCommand:
    """A stand-in controller for the loop: its state is the torque command, written from
    outside before each step (the loop's discrete step delays and applies it)."""

    name = "external"
    state_names: tuple[str, ...] = ("tau_now_a", "tau_now_e")
    signal_names: tuple[str, ...] = ()
    param_names: tuple[str, ...] = ()

    def initial_state(self, y0: NDArray[np.float64], ref0: NDArray[np.float64]
                      ) -> NDArray[np.float64]:
        """No command yet."""
        return np.zeros(2)

    def params(self) -> NDArray[np.float64]:
        """No parameters."""
        return np.zeros(0)

    def structure(self) -> dict[str, Any]:
        """Its name only."""
        return {"name": self.name}

    def config_dict(self) -> dict[str, Any]:
        """Nothing to configure."""
        return {}

    def rhs(self, *args: Any, **kwargs: Any) -> Any:
        """A sampled command has no continuous form."""
        raise ValueError("HeldCommand runs in discrete timing only")

    def update(self, xc: ca.SX, y: ca.SX, ref: ca.SX, base: ca.SX, p_nom: ca.SX,
               p_ctrl: ca.SX) -> tuple[ca.SX, ca.SX, dict[str, ca.SX]]:
        """The command as written, held."""
        return xc, xc, {}


def run_sil(controller: CController, plant: GimbalPlant, config: LoopConfig,
            ref: NDArray[np.float64], base: NDArray[np.float64], noise: NDArray[np.float64],
            p_true: NDArray[np.float64], p_nom: NDArray[np.float64],
            k_dist: NDArray[np.float64], init_inputs: NDArray[np.float64],
            sink: Callable[[int, dict[str, NDArray[np.float64]]], None],
            block: int = 1000) -> int:
    """Close the loop over ``n = len(noise)`` samples with the C controller.

    Parameters
    ----------
    controller : CController
    plant : GimbalPlant
    config : LoopConfig
        The discrete timing of the simulation.
    ref, base, noise
        The scenario's inputs as :meth:`adaptive.loop.ClosedLoop.run` takes them
        (shapes (n + 1, 2), (n + 1, 12), (n, 2) or (n, 14) with an IMU).
    p_true, k_dist : ndarray
        Plant parameters and Eq. 7 coefficients.
    p_nom : ndarray
        Unused by the plant; the loop step takes it.
    init_inputs : ndarray
        The inputs ``gimbal_ctrl_init`` starts from.
    sink : callable
        ``sink(start, signals)`` per block of samples (the loop's signals).

    Returns
    -------
    int
        Samples run (fewer than ``n`` if the loop left the divergence bounds).
    """
    base_noise = noise.shape[1] == 14
    loop = ClosedLoop(plant, HeldCommand(), config, base_noise=base_noise)
    step = loop.step
    xp_sym, nz_sym = ca.SX.sym("xp", plant.n_states), ca.SX.sym("noise", 2)
    measure = ca.Function("measure", [xp_sym, nz_sym], [plant.measure(xp_sym, nz_sym)])
    n_p, reads_base = plant.n_states, controller.n_in > 4
    x = loop.initial_state(ref[0])
    controller.init(init_inputs)
    n = noise.shape[0]
    rows = np.empty((min(block, n), 2 * len(loop.signal_names)))
    bounds = np.repeat([DIVERGENCE_BOUNDS.get(name, np.inf)
                        for name in loop.signal_names], 2)
    done = 0
    for k in range(n):
        y = np.asarray(measure(x[:n_p], noise[k, 0:2])).ravel()
        u = np.r_[y, ref[k], base[k] + noise[k, 2:14]] if reads_base else np.r_[y, ref[k]]
        x[n_p:n_p + 2] = controller.step(u)[0:2]
        x_next, out = step(x, ref[k], ref[k + 1], base[k], base[k + 1], noise[k], p_true,
                           p_nom, k_dist, np.zeros(0))
        row = np.asarray(out).ravel()
        if not (np.isfinite(row).all() and (np.abs(row) <= bounds).all()):
            break
        rows[k % block] = row
        x = np.asarray(x_next).ravel()
        done = k + 1
        if done % block == 0 or done == n:
            m = (done - 1) % block + 1
            sink(done - m, {name: rows[:m, 2 * j:2 * j + 2].copy()
                            for j, name in enumerate(loop.signal_names)})
    if done < n and done % block:
        m = done % block
        sink(done - m, {name: rows[:m, 2 * j:2 * j + 2].copy()
                        for j, name in enumerate(loop.signal_names)})
    return done
