"""The NN compensator's network (adaptive.nn.mlp): theta layout, CasADi twin, Jacobian twin."""

import casadi as ca
import numpy as np
import pytest
import torch
from torch.func import jacrev, vmap

from adaptive.nn import (
    PAPER_INPUTS,
    MlpCompensator,
    MlpLayout,
    casadi_mlp,
    mlp_function,
    mlp_jacobian,
    mlp_normalised,
)

PAPER = MlpLayout()


def random_model(rng: np.random.Generator, layout: MlpLayout = PAPER) -> MlpCompensator:
    """A model with random weights and a non-trivial normalisation."""
    theta = rng.normal(size=layout.size)
    theta[layout.block("x_std")] = rng.uniform(0.2, 3.0, layout.n_in)
    theta[layout.block("y_std")] = rng.uniform(0.2, 3.0, layout.n_out)
    names = None if layout.n_in == 6 and layout.n_out == 2 else (
        [f"in{i}" for i in range(layout.n_in)], [f"out{i}" for i in range(layout.n_out)])
    if names is None:
        return MlpCompensator.from_flat(layout, theta)
    return MlpCompensator.from_flat(layout, theta, input_names=names[0], output_names=names[1])


def numpy_forward(theta: np.ndarray, x: np.ndarray, layout: MlpLayout) -> np.ndarray:
    """Independent forward pass that reads theta in the documented order, by hand."""
    n_in, n_out = layout.n_in, layout.n_out
    pos = 0

    def take(n: int) -> np.ndarray:
        nonlocal pos
        out = theta[pos:pos + n]
        pos += n
        return out

    x_mean, x_std, y_mean, y_std = take(n_in), take(n_in), take(n_out), take(n_out)
    h = (x - x_mean) / x_std
    sizes = [n_in, *layout.hidden, n_out]
    for k in range(len(sizes) - 1):
        W = take(sizes[k + 1] * sizes[k]).reshape(sizes[k + 1], sizes[k])  # row-major
        b = take(sizes[k + 1])
        h = h @ W.T + b
        if k < len(sizes) - 2:
            h = np.maximum(h, 0.0)
    assert pos == layout.size
    return h * y_std + y_mean


def test_paper_layout_size_and_blocks_tile_theta() -> None:
    # 6*20+20 + 20*20+20 + 20*2+2 = 602 weights, + 2*(6+2) = 16 normalisation entries.
    assert (PAPER.n_weights, PAPER.n_norm, PAPER.size) == (602, 16, 618)
    covered = np.zeros(PAPER.size, dtype=int)
    for name in PAPER.block_names():
        s = PAPER.block(name)
        covered[s] += 1
        assert s.stop - s.start == int(np.prod(PAPER.block_shape(name)))
    assert np.all(covered == 1)
    assert PAPER.block("W1") == slice(16, 136) and PAPER.weights == slice(16, 618)


@pytest.mark.parametrize("layout", [PAPER, MlpLayout(n_in=3, hidden=(7,), n_out=4),
                                    MlpLayout(n_in=9, hidden=(5, 6, 4), n_out=2)])
def test_forward_reads_theta_in_documented_order(rng, layout) -> None:
    model = random_model(rng, layout)
    x = rng.normal(size=(64, layout.n_in)) * 2.0
    np.testing.assert_allclose(model.predict(x), numpy_forward(model.flat_parameters(), x, layout),
                               rtol=1e-12, atol=1e-12)


def test_casadi_mlp_equals_torch_forward(rng) -> None:
    model = random_model(rng)
    x = rng.normal(size=(200, 6)) * 3.0
    y_torch = model.predict(x)
    theta = model.flat_parameters()
    f_sx = mlp_function(PAPER)
    xm, thm = ca.MX.sym("x", 6), ca.MX.sym("theta", PAPER.size)
    f_mx = ca.Function("f", [xm, thm], [casadi_mlp(xm, thm, PAPER)])
    batch_sx = np.array(f_sx.map(len(x))(x.T, theta)).T
    batch_mx = np.array(f_mx.map(len(x))(x.T, theta)).T
    # The outputs are O(1..10); 1e-12 is round-off of two different operation orders.
    np.testing.assert_allclose(batch_sx, y_torch, rtol=0, atol=1e-12)
    np.testing.assert_allclose(batch_mx, y_torch, rtol=0, atol=1e-12)
    # Some hidden units must be off for the ReLU to have been exercised.
    with torch.no_grad():
        a1 = model.normalise_inputs(torch.as_tensor(x)) @ torch.as_tensor(
            theta[PAPER.block("W1")].reshape(20, 6)).T
    assert 0.2 < float((a1 > 0).double().mean()) < 0.8


def test_casadi_mlp_rejects_wrong_shapes() -> None:
    with pytest.raises(ValueError, match=r"theta must have shape \(618, 1\)"):
        casadi_mlp(ca.SX.sym("x", 6), ca.SX.sym("t", 617), PAPER)
    with pytest.raises(ValueError, match=r"x must have shape \(6, 1\)"):
        casadi_mlp(ca.SX.sym("x", 5), ca.SX.sym("t", 618), PAPER)


def test_closed_form_jacobian_equals_torch_func(rng) -> None:
    model = random_model(rng)
    w = model.weights_.detach().clone()
    xn = torch.as_tensor(rng.normal(size=(40, 6)))
    J = mlp_jacobian(w, xn, PAPER)
    ref = vmap(jacrev(lambda w_, x_: mlp_normalised(w_, x_, PAPER)), in_dims=(None, 0))(w, xn)
    assert J.shape == (80, 602)
    np.testing.assert_allclose(J.numpy(), ref.reshape(80, 602).numpy(), rtol=0, atol=1e-12)


def test_flat_round_trip_and_validation(rng) -> None:
    model = random_model(rng)
    theta = model.flat_parameters()
    copy = MlpCompensator.from_flat(PAPER, theta)
    np.testing.assert_array_equal(copy.flat_parameters(), theta)
    x = rng.normal(size=(10, 6))
    np.testing.assert_array_equal(copy.predict(x), model.predict(x))
    with pytest.raises(ValueError, match=r"theta must have shape \(618,\)"):
        copy.load_flat_(theta[:-1])
    bad = theta.copy()
    bad[100] = np.nan
    with pytest.raises(ValueError, match=r"non-finite entries at \[100\]"):
        copy.load_flat_(bad)
    bad = theta.copy()
    bad[PAPER.block("y_std")] = [1.0, 0.0]
    with pytest.raises(ValueError, match="y_std must be > 0"):
        copy.load_flat_(bad)


def test_init_is_seeded_float64_and_leaves_global_rng_alone() -> None:
    state = torch.random.get_rng_state()
    a, b, c = MlpCompensator(seed=3), MlpCompensator(seed=3), MlpCompensator(seed=4)
    assert torch.equal(torch.random.get_rng_state(), state)
    np.testing.assert_array_equal(a.flat_parameters(), b.flat_parameters())
    assert not np.array_equal(a.flat_parameters(), c.flat_parameters())
    assert a.weights_.dtype == torch.float64 and a.weights_.device.type == "cpu"
    # torch's Linear default: W1 uniform in +-1/sqrt(6), W2 in +-1/sqrt(20).
    w = a.flat_parameters()
    assert np.abs(w[PAPER.block("W1")]).max() <= 1 / np.sqrt(6)
    assert np.abs(w[PAPER.block("W2")]).max() <= 1 / np.sqrt(20)
    assert a.input_names == PAPER_INPUTS


def test_layout_and_names_validation() -> None:
    with pytest.raises(ValueError, match="MlpLayout.hidden must be a tuple of positive"):
        MlpLayout(hidden=(20, 0))
    with pytest.raises(ValueError, match="MlpLayout.n_in must be a positive integer"):
        MlpLayout(n_in=0)
    with pytest.raises(ValueError, match="input_names must be given for a layout with 9"):
        MlpCompensator(MlpLayout(n_in=9))
    with pytest.raises(ValueError, match="input_names must be 6 distinct names"):
        MlpCompensator(input_names=["a"] * 6)
