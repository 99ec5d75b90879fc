"""Shared fixtures: a seeded RNG, an isolated model cache, the paper's parameters."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")

REPO = Path(__file__).resolve().parents[1]


def pytest_configure(config: pytest.Config) -> None:
    # One model cache for the whole session, inside the (ignored) repository cache folder,
    # so the suite never touches the user's cache and builds the model at most once.
    os.environ.setdefault("GIMBAL_CACHE_DIR", str(REPO / ".cache" / "test-cache"))


@pytest.fixture(autouse=True)
def _fresh_warning_memory():
    """Each test sees the non-physical-inertia warning afresh (it is given once per process)."""
    from codegen import params

    saved = set(params._WARNED)
    params._WARNED.clear()
    yield
    params._WARNED.clear()
    params._WARNED.update(saved)


@pytest.fixture(autouse=True, scope="session")
def _torch_one_thread():
    """torch on one thread: on this shared 2-core machine two OpenMP threads make the small
    matrix products of NN training up to 25x slower (benchmarks/nn_training.py); restored after."""
    import torch

    saved = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(saved)


@pytest.fixture
def rng() -> np.random.Generator:
    """A fresh, seeded generator per test."""
    return np.random.default_rng(20261213)


@pytest.fixture(scope="session")
def model():
    """The compiled model (built once per session if the cache is cold)."""
    from codegen import build_model

    return build_model()


@pytest.fixture(scope="session")
def paper():
    """The paper's parameter table, in SI."""
    from codegen import load_params

    return load_params("paper")
