"""The recording an export is checked against: per sample the controller's inputs and the
simulation's outputs, as ``recording.bin`` (little-endian float64, row-major
``[n_samples, n_in + n_out]``) and ``recording.json`` (column names, ``n_samples``, ``dt``).

:func:`replay_error` is the comparison ``check.c`` makes, for the Python side (the tests and
the software-in-the-loop run).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["Recording", "read_recording", "replay_error", "write_recording"]

_BIN, _JSON = "recording.bin", "recording.json"


@dataclass(frozen=True)
class Recording:
    """Inputs and outputs of the controller at each sample of a run."""

    inputs: NDArray[np.float64]
    """Shape (n, n_in), the export's input order."""
    outputs: NDArray[np.float64]
    """Shape (n, n_out): what the simulation's controller computed."""
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    dt: float
    """Sampling step [s]."""
    meta: Mapping[str, Any]
    """Where the recording comes from (scenario, controller, timing, the initial inputs)."""


def write_recording(folder: Path, rec: Recording) -> None:
    """``recording.bin`` and ``recording.json`` in ``folder``."""
    n = rec.inputs.shape[0]
    if rec.inputs.shape != (n, len(rec.input_names)) or rec.outputs.shape != (
            n, len(rec.output_names)):
        raise ValueError(f"recording: inputs {rec.inputs.shape} and outputs "
                         f"{rec.outputs.shape} do not match {len(rec.input_names)} input and "
                         f"{len(rec.output_names)} output names over {n} samples")
    rows = np.hstack([rec.inputs, rec.outputs]).astype("<f8")
    (folder / _BIN).write_bytes(rows.tobytes(order="C"))
    (folder / _JSON).write_text(json.dumps({
        "columns": [*rec.input_names, *rec.output_names], "n_inputs": len(rec.input_names),
        "n_outputs": len(rec.output_names), "n_samples": n, "dt_s": rec.dt,
        "dtype": "little-endian float64, row-major [n_samples, n_inputs + n_outputs]",
        **rec.meta}, indent=1) + "\n")


def read_recording(folder: Path) -> Recording:
    """The recording in ``folder`` (:func:`write_recording`)."""
    meta = json.loads((folder / _JSON).read_text())
    n_in, n_out, n = meta.pop("n_inputs"), meta.pop("n_outputs"), meta.pop("n_samples")
    rows = np.fromfile(folder / _BIN, dtype="<f8")
    if rows.size != n * (n_in + n_out):
        raise ValueError(f"{folder / _BIN}: {rows.size} values, {_JSON} says {n} samples of "
                         f"{n_in + n_out}")
    rows = rows.reshape(n, n_in + n_out)
    names = meta.pop("columns")
    dt = meta.pop("dt_s")
    meta.pop("dtype")
    return Recording(rows[:, :n_in], rows[:, n_in:], tuple(names[:n_in]), tuple(names[n_in:]),
                     float(dt), meta)


def replay_error(computed: NDArray[np.float64], recorded: NDArray[np.float64],
                 names: Sequence[str] | None = None) -> tuple[float, str]:
    """Largest relative error of ``computed`` against ``recorded`` (both (n, n_out)) and the
    output it is at: per column ``max |c - s| / max |s|`` (``/ 1`` for an all-zero column),
    as ``check.c`` computes it (NaN counts as the worst)."""
    scale = np.abs(recorded).max(axis=0)
    scale[scale == 0] = 1.0
    err = np.abs(computed - recorded).max(axis=0) / scale
    err[~np.isfinite(np.abs(computed - recorded)).all(axis=0)] = np.inf
    j = int(np.argmax(err))
    return float(err[j]), (names[j] if names is not None else str(j))
