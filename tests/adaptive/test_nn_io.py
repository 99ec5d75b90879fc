"""Compensator weights files (adaptive.nn.io): round trip and every kind of damage refused."""

import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors import safe_open
from safetensors.torch import save_file

from adaptive.nn import (
    PAPER_INPUTS,
    MlpCompensator,
    MlpLayout,
    WeightsFileError,
    load_compensator,
    save_compensator,
)

META = {"scenario": "training", "seed": 3, "data_sha256": "ab" * 32, "val_loss": 1.5e-3,
        "losses": [0.9, 0.1]}


@pytest.fixture
def saved(tmp_path, rng) -> tuple[Path, MlpCompensator]:
    layout = MlpLayout()
    theta = rng.normal(size=layout.size)
    theta[layout.block("x_std")] = rng.uniform(0.5, 2.0, 6)
    theta[layout.block("y_std")] = rng.uniform(0.5, 2.0, 2)
    model = MlpCompensator.from_flat(layout, theta)
    return save_compensator(tmp_path / "nn.safetensors", model, META), model


def rewrite(src: Path, dst: Path, tensors=None, header=None) -> Path:
    """Copy a weights file with some tensors or header entries replaced (None deletes)."""
    with safe_open(str(src), framework="pt") as f:
        t = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118
        h = dict(f.metadata())
    for store, changes in ((t, tensors or {}), (h, header or {})):
        for k, v in changes.items():
            if v is None:
                store.pop(k)
            else:
                store[k] = v
    save_file(t, str(dst), metadata=h)
    return dst


def test_round_trip_gives_identical_outputs_and_metadata(saved, rng) -> None:
    path, model = saved
    loaded, meta = load_compensator(path, expect_inputs=PAPER_INPUTS,
                                    expect_layout=MlpLayout())
    assert meta == META
    np.testing.assert_array_equal(loaded.flat_parameters(), model.flat_parameters())
    x = rng.normal(size=(100, 6))
    np.testing.assert_array_equal(loaded.predict(x), model.predict(x))
    assert loaded.input_names == model.input_names and loaded.output_names == model.output_names
    assert not path.with_name(path.name + ".tmp").exists()
    # Readable like any other output (safetensors alone writes 0600), under the process umask.
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask


def test_round_trip_keeps_other_layouts_and_names(tmp_path, rng) -> None:
    layout = MlpLayout(n_in=9, hidden=(5, 3), n_out=2)
    names = [*PAPER_INPUTS, "p_b", "q_b", "r_b"]
    model = MlpCompensator(layout, seed=1, input_names=names)
    path = save_compensator(tmp_path / "sub" / "nn9.safetensors", model, {})
    loaded, meta = load_compensator(path, expect_inputs=names)
    assert loaded.layout == layout and list(loaded.input_names) == names and meta == {}
    np.testing.assert_array_equal(loaded.flat_parameters(), model.flat_parameters())


def _truncated(p: Path, d: Path) -> Path:
    d.write_bytes(p.read_bytes()[:-37])
    return d


def _garbage(p: Path, d: Path) -> Path:
    d.write_bytes(b"\x00\x01not a safetensors file at all")
    return d


def _flipped(p: Path, d: Path) -> Path:
    data = bytearray(p.read_bytes())
    data[-100] ^= 0x40  # one bit of one weight, past the header
    d.write_bytes(bytes(data))
    return d


L = MlpLayout()
DAMAGE = {
    "truncated": (_truncated, r"not a readable safetensors file \(truncated or corrupted\?\)"),
    "garbage": (_garbage, "not a readable safetensors file"),
    "flipped bit": (_flipped, "content hash mismatch"),
    "other format": (lambda p, d: rewrite(p, d, header={"format": "something-else"}),
                     "not a compensator weights file .format 'something-else'"),
    "no header": (lambda p, d: rewrite(p, d, header={"format": None}),
                  "not a compensator weights file .format None"),
    "version": (lambda p, d: rewrite(p, d, header={"format_version": "2"}),
                "format version '2'; this code reads version 1"),
    "missing key": (lambda p, d: rewrite(p, d, header={"theta_sha256": None}),
                    r"header entries \['theta_sha256'\] are missing"),
    "bad json": (lambda p, d: rewrite(p, d, header={"inputs": "[r_a,"}),
                 "header entry 'inputs' is not valid JSON"),
    "bad layout": (lambda p, d: rewrite(p, d, header={"layout": json.dumps({"n_in": 6})}),
                   "invalid layout"),
    "no normalisation": (lambda p, d: rewrite(p, d, tensors={"x_std": None}),
                         r"missing normalisation tensors \['x_std'\]"),
    "missing weights": (lambda p, d: rewrite(p, d, tensors={"b3": None}),
                        r"missing tensors \['b3'\]"),
    "extra tensor": (lambda p, d: rewrite(p, d, tensors={"W4": torch.zeros(2, 2, dtype=torch.float64)}),
                     r"unexpected tensors \['W4'\]"),
    "wrong shape": (lambda p, d: rewrite(p, d, tensors={"W2": torch.zeros(20, 19, dtype=torch.float64)}),
                    r"tensor 'W2' has shape \(20, 19\), the layout .* needs \(20, 20\)"),
    "layout vs shapes": (lambda p, d: rewrite(p, d, header={"layout": json.dumps({"n_in": 6, "hidden": [20, 10], "n_out": 2})}),
                         r"tensor 'W2' has shape \(20, 20\), .* needs \(10, 20\)"),
    "wrong dtype": (lambda p, d: rewrite(p, d, tensors={"b1": torch.zeros(20, dtype=torch.float32)}),
                    "tensor 'b1' has dtype torch.float32, expected torch.float64"),
    "non-finite": (lambda p, d: rewrite(p, d, tensors={"b2": torch.full((20,), float("nan"), dtype=torch.float64)}),
                   "tensor 'b2' has non-finite values"),
    "zero std": (lambda p, d: rewrite(p, d, tensors={"y_std": torch.tensor([1.0, 0.0], dtype=torch.float64)}),
                 r"normalisation 'y_std' has entries <= 0"),
    "input count": (lambda p, d: rewrite(p, d, header={"inputs": json.dumps(["a", "b"])}),
                    "header entry 'inputs' must list 6 signal names"),
    "metadata not an object": (lambda p, d: rewrite(p, d, header={"metadata": json.dumps([1, 2])}),
                               r"header entry 'metadata' must be a JSON object, got \[1, 2\]"),
}


@pytest.mark.parametrize("kind", list(DAMAGE))
def test_damaged_file_is_refused_with_its_message(saved, tmp_path, kind) -> None:
    path, _ = saved
    damage, message = DAMAGE[kind]
    bad = damage(path, tmp_path / "bad.safetensors")
    with pytest.raises(WeightsFileError, match=message) as info:
        load_compensator(bad)
    assert str(info.value).startswith(f"{bad}: ")


def test_other_input_layout_than_expected_is_refused(saved) -> None:
    path, _ = saved
    swapped = ["r_e", "r_a", "rd_a", "rd_e", "rdd_a", "rdd_e"]
    with pytest.raises(WeightsFileError, match=r"inputs are \['r_a', 'r_e'.*the caller expects \['r_e', 'r_a'"):
        load_compensator(path, expect_inputs=swapped)
    with pytest.raises(WeightsFileError, match="outputs are"):
        load_compensator(path, expect_outputs=["x", "y"])
    with pytest.raises(WeightsFileError, match="layout .* differs from the expected"):
        load_compensator(path, expect_layout=MlpLayout(hidden=(10, 10)))


def test_missing_file_and_unsavable_metadata(tmp_path, saved) -> None:
    _, model = saved
    with pytest.raises(FileNotFoundError, match="no such compensator weights file"):
        load_compensator(tmp_path / "absent.safetensors")
    with pytest.raises(ValueError, match="not JSON-serialisable with finite numbers"):
        save_compensator(tmp_path / "x.safetensors", model, {"loss": float("nan")})
    with pytest.raises(ValueError, match="not JSON-serialisable"):
        save_compensator(tmp_path / "x.safetensors", model, {"arr": np.zeros(2)})


def test_non_finite_weights_are_not_saved(tmp_path, saved) -> None:
    _, model = saved
    with torch.no_grad():
        model.weights_[5] = float("inf")          # e.g. a diverged fit
    dest = tmp_path / "diverged.safetensors"
    with pytest.raises(ValueError, match=f"refusing to save non-finite weights to {dest}"):
        save_compensator(dest, model, META)
    assert not dest.exists() and not dest.with_name(dest.name + ".tmp").exists()


def test_input_envelope_is_trained_saved_and_optional(tmp_path, saved, rng) -> None:
    from adaptive.nn import TrainingConfig, fit_compensator
    from adaptive.nn.lm import LmConfig

    X = rng.uniform([-1, -2, -3, -4, -5, -6], [1, 2, 3, 4, 5, 6], (400, 6))
    Y = np.column_stack([np.sin(X[:, 0]), X[:, 1] * X[:, 2]])
    model, _ = fit_compensator(X, Y, TrainingConfig(stride=1, lm=LmConfig(max_iter=2)), 0)
    np.testing.assert_array_equal(model.input_envelope_, [X.min(axis=0), X.max(axis=0)])
    path = save_compensator(tmp_path / "env.safetensors", model, META)
    loaded, _ = load_compensator(path)
    np.testing.assert_array_equal(loaded.input_envelope_, model.input_envelope_)
    # a warm start on narrower data keeps the start net's wider envelope
    warm, _ = fit_compensator(X[:, :] * 0.5, Y, TrainingConfig(
        stride=1, lm=LmConfig(max_iter=1, prior_weight=1.0)), 0, init=loaded)
    np.testing.assert_array_equal(warm.input_envelope_, model.input_envelope_)
    # a file written without an envelope loads without one; a damaged entry is refused
    old, _ = load_compensator(saved[0])
    assert old.input_envelope_ is None
    bad = rewrite(path, tmp_path / "bad.safetensors",
                  header={"input_envelope": json.dumps({"min": [0.0] * 6, "max": [-1.0] * 6})})
    with pytest.raises(WeightsFileError, match="input_envelope.*minimum above its maximum"):
        load_compensator(bad)
