"""Weights files of the NN compensator: safetensors with the layout, signal names and metadata.

A file holds one float64 tensor per block of :class:`~adaptive.nn.mlp.MlpLayout` (``x_mean``,
``x_std``, ``y_mean``, ``y_std``, ``W1``, ``b1``, ...) and, in the safetensors header, these
string entries:

``format``          ``"gimbal-adrc/mlp-compensator"``
``format_version``  ``"1"``
``layout``          JSON ``{"n_in": 6, "hidden": [20, 20], "n_out": 2}``
``inputs``          JSON list of the input signal names, e.g. ``["r_a", "r_e", ...]``
``outputs``         JSON list of the output signal names
``theta_sha256``    SHA-256 of the flat vector ``theta`` (float64, little-endian)
``metadata``        JSON object of free metadata (training scenario, seed, data hash, losses)
``input_envelope``  optional: JSON ``{"min": [...], "max": [...]}``, the smallest and largest
                    value of each input in the training data (SI), which the runtime-assurance
                    monitor checks the net's inputs against; files written before it was
                    stored load without it

Loading checks all of it and refuses, with :class:`WeightsFileError` naming the file and the
problem, a file that is truncated or not safetensors, of another format or version, with a
missing or unparsable header entry, missing or extra tensors (e.g. no normalisation), wrong
dtypes or shapes, non-finite values, a standard deviation <= 0, tensors changed after saving
(hash), or other signal names or layout than the caller expects. Nothing loads silently.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save_file

from .mlp import MlpCompensator, MlpLayout

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "WeightsFileError",
    "load_compensator",
    "save_compensator",
    "theta_digest",
]

FORMAT = "gimbal-adrc/mlp-compensator"
"""The ``format`` entry every compensator weights file carries."""

FORMAT_VERSION = 1
"""The file format version this code writes and reads."""

_HEADER_KEYS = ("format", "format_version", "layout", "inputs", "outputs", "theta_sha256",
                "metadata")


class WeightsFileError(ValueError):
    """A compensator weights file that cannot be used; the message names the file and why."""


def theta_digest(theta: np.ndarray) -> str:
    """SHA-256 (hex) of a flat parameter vector as float64 little-endian bytes."""
    return hashlib.sha256(np.ascontiguousarray(theta, dtype="<f8").tobytes()).hexdigest()


def save_compensator(path: str | os.PathLike[str], model: MlpCompensator,
                     metadata: Mapping[str, Any]) -> Path:
    """Write ``model`` and ``metadata`` to a safetensors file (atomically: temp file + rename).

    Parameters
    ----------
    path : path-like
        Destination (``.safetensors``); its folder is created if missing.
    model : MlpCompensator
    metadata : mapping
        Free JSON-serialisable metadata (finite numbers only), e.g. ``{"scenario":
        "training", "seed": 0, "data_sha256": ..., "val_loss": ...}``.

    Returns
    -------
    Path
        The written file.
    """
    path = Path(path)
    try:
        meta_json = json.dumps(dict(metadata), allow_nan=False, sort_keys=True)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"metadata for {path} is not JSON-serialisable with finite numbers: "
                         f"{exc}") from exc
    theta = model.flat_parameters()
    if not np.all(np.isfinite(theta)):
        raise ValueError(f"refusing to save non-finite weights to {path}")
    layout = model.layout
    tensors = {name: torch.as_tensor(theta[layout.block(name)].reshape(layout.block_shape(name)))
               for name in layout.block_names()}
    header = {
        "format": FORMAT,
        "format_version": str(FORMAT_VERSION),
        "layout": json.dumps(layout.to_dict()),
        "inputs": json.dumps(list(model.input_names)),
        "outputs": json.dumps(list(model.output_names)),
        "theta_sha256": theta_digest(theta),
        "metadata": meta_json,
    }
    if model.input_envelope_ is not None:
        header["input_envelope"] = json.dumps({"min": model.input_envelope_[0].tolist(),
                                               "max": model.input_envelope_[1].tolist()})
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    save_file(tensors, str(tmp), metadata=header)
    # safetensors creates its files owner-only (0600); give weights the usual mode (umask).
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    os.replace(tmp, path)
    return path


#: Leading bytes of files given as weights by mistake, and what they are.
_OTHER_FORMATS = ((b"PK\x03\x04", "a zip archive: a PyTorch .pt/.pth or a NumPy .npz file"),
                  (b"\x93NUMPY", "a NumPy .npy file"),
                  (b"\x80", "a Python pickle: a PyTorch file"),
                  (b"\x89HDF\r\n\x1a\n", "an HDF5 file"))


def _other_format(path: Path) -> str:
    """What a file that fails to open as safetensors is, if its first bytes tell ("" if
    not)."""
    with path.open("rb") as fh:
        head = fh.read(8)
    return next((what for magic, what in _OTHER_FORMATS if head.startswith(magic)), "")


def load_compensator(
    path: str | os.PathLike[str],
    expect_inputs: Sequence[str] | None = None,
    expect_outputs: Sequence[str] | None = None,
    expect_layout: MlpLayout | None = None,
    device: str | torch.device = "cpu",
) -> tuple[MlpCompensator, dict[str, Any]]:
    """Read a weights file written by :func:`save_compensator`, checking everything.

    Parameters
    ----------
    path : path-like
    expect_inputs, expect_outputs : sequence of str, optional
        Signal names the caller feeds and reads; a file with other names (or another order)
        is refused.
    expect_layout : MlpLayout, optional
        Network shape the caller needs (e.g. the one a compiled loop was built for).
    device : str or torch.device, optional

    Returns
    -------
    model : MlpCompensator
    metadata : dict
        The free metadata given to :func:`save_compensator`.

    Raises
    ------
    FileNotFoundError
        No such file.
    WeightsFileError
        Any damage or mismatch listed in the module docstring.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such compensator weights file")

    def fail(problem: str) -> WeightsFileError:
        return WeightsFileError(f"{path}: {problem}")

    try:
        with safe_open(str(path), framework="pt") as f:
            header = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 (not a dict)
    except (SafetensorError, OSError) as exc:
        other = _other_format(path)
        if other:
            raise fail(f"not a safetensors file (got {other}?); weights files are written "
                       "by `gimbal train` (save_compensator)") from exc
        raise fail(f"not a readable safetensors file (truncated or corrupted?): {exc}") from exc

    if header.get("format") != FORMAT:
        raise fail(f"not a compensator weights file (format {header.get('format')!r}, "
                   f"expected {FORMAT!r})")
    if header.get("format_version") != str(FORMAT_VERSION):
        raise fail(f"format version {header.get('format_version')!r}; this code reads "
                   f"version {FORMAT_VERSION}")
    missing = [k for k in _HEADER_KEYS if k not in header]
    if missing:
        raise fail(f"header entries {missing} are missing")
    parsed: dict[str, Any] = {}
    for key in ("layout", "inputs", "outputs", "metadata"):
        try:
            parsed[key] = json.loads(header[key])
        except json.JSONDecodeError as exc:
            raise fail(f"header entry {key!r} is not valid JSON: {exc}") from exc
    try:
        lay = parsed["layout"]
        layout = MlpLayout(n_in=lay["n_in"], hidden=tuple(lay["hidden"]), n_out=lay["n_out"])
    except (KeyError, TypeError, ValueError) as exc:
        raise fail(f"invalid layout {header['layout']}: {exc}") from exc
    if expect_layout is not None and layout != expect_layout:
        raise fail(f"layout {layout} differs from the expected {expect_layout}")

    names = set(layout.block_names())
    absent = [n for n in layout.block_names() if n not in tensors]
    if absent:
        what = "normalisation " if set(absent) & {"x_mean", "x_std", "y_mean", "y_std"} else ""
        raise fail(f"missing {what}tensors {absent}")
    extra = sorted(set(tensors) - names)
    if extra:
        raise fail(f"unexpected tensors {extra} for layout {layout}")
    theta = np.empty(layout.size)
    for name in layout.block_names():
        t = tensors[name]
        if t.dtype != torch.float64:
            raise fail(f"tensor {name!r} has dtype {t.dtype}, expected torch.float64")
        if tuple(t.shape) != layout.block_shape(name):
            raise fail(f"tensor {name!r} has shape {tuple(t.shape)}, the layout {layout} "
                       f"needs {layout.block_shape(name)}")
        values = t.numpy().reshape(-1)
        if not np.all(np.isfinite(values)):
            raise fail(f"tensor {name!r} has non-finite values")
        if name.endswith("_std") and np.any(values <= 0.0):
            raise fail(f"normalisation {name!r} has entries <= 0: {values.tolist()}")
        theta[layout.block(name)] = values
    if theta_digest(theta) != header["theta_sha256"]:
        raise fail("content hash mismatch: the tensors differ from what was saved "
                   "(corrupted or edited)")

    for what, stored, expected, n in (("inputs", parsed["inputs"], expect_inputs, layout.n_in),
                                      ("outputs", parsed["outputs"], expect_outputs,
                                       layout.n_out)):
        if (not isinstance(stored, list) or len(stored) != n
                or not all(isinstance(s, str) for s in stored)):
            raise fail(f"header entry {what!r} must list {n} signal names, got {stored!r}")
        if expected is not None and list(expected) != stored:
            raise fail(f"{what} are {stored}, the caller expects {list(expected)}")
    if not isinstance(parsed["metadata"], dict):
        raise fail(f"header entry 'metadata' must be a JSON object, got {parsed['metadata']!r}")
    model = MlpCompensator.from_flat(layout, theta, device=device,
                                     input_names=parsed["inputs"], output_names=parsed["outputs"])
    if "input_envelope" in header:
        try:
            env = json.loads(header["input_envelope"])
            model.set_input_envelope(env["min"], env["max"])
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
            raise fail(f"invalid input_envelope {header['input_envelope']}: {exc}") from exc
    return model, parsed["metadata"]
