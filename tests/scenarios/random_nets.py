"""A seeded random net of a few rad/s^2 saved as a weights file, for tests of the export and
the real-time loop that need a net but not a trained one."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from adaptive.nn.io import save_compensator
from adaptive.nn.mlp import MlpCompensator
from scenarios import load_scenario
from scenarios.runner import make_controller, setup_scenario


def random_net_file(folder: Path, seed: int) -> Path:
    """``folder/net.safetensors``: random weights (``seed``), inputs scaled to the gimbal's
    motion, output std 2 rad/s^2, marked as trained with the base fed (like the IMU nets)."""
    setup = setup_scenario(load_scenario("example1_imu").with_duration(0.01, "test"))
    layout = make_controller("nn_adrc", setup, untrained=True).layout
    theta = 0.3 * np.random.default_rng(seed).standard_normal(layout.size)
    theta[layout.block("x_mean")] = 0.0
    theta[layout.block("x_std")] = [0.1, 0.1, 0.5, 0.5, 20.0, 20.0]
    theta[layout.block("y_mean")] = 0.0
    theta[layout.block("y_std")] = 2.0
    path = folder / "net.safetensors"
    save_compensator(path, MlpCompensator.from_flat(layout, theta), {"feed_base_motion": True})
    return path
