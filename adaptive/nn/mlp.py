"""The NN compensator: a small ReLU MLP with its normalisation, in torch and in CasADi.

The paper's network (Sec. IV): 6 inputs (r, r_dot, r_ddot of both axes), two hidden layers of 20
neurons with ``poslin`` (ReLU) transfer functions, and 2 linear outputs (the compensating
accelerations Delta r_ddot of both axes, Fig. 6-7). Inputs and outputs are normalised per
feature with the training split's mean and standard deviation, and that normalisation is part
of the model (stored with the weights), so ``forward`` maps raw inputs in SI to raw outputs in SI.

Everything the network computes is one flat vector ``theta`` in one documented order
(:class:`MlpLayout`)::

    theta = [x_mean (n_in), x_std (n_in), y_mean (n_out), y_std (n_out),
             W1 (h1 x n_in, row-major), b1 (h1), W2 (h2 x h1), b2 (h2), ..., W_L (n_out x h_L), b_L]

The first ``layout.n_norm`` entries are the normalisation, the rest (``layout.weights``) the
trainable weights. The same forward pass is written twice, once in torch
(:meth:`MlpCompensator.forward`, trained with LM or Adam) and once in CasADi operations
(:func:`casadi_mlp`, in :mod:`adaptive.nn.layout` with :class:`MlpLayout`, which import no
torch) with ``theta`` a symbolic input, so the compiled closed loop takes new
weights as data and never recompiles; a test pins the two together to 1e-12.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from .layout import PAPER_INPUTS, PAPER_OUTPUTS, MlpLayout, casadi_mlp, mlp_function

__all__ = [
    "PAPER_INPUTS",
    "PAPER_OUTPUTS",
    "MlpCompensator",
    "MlpLayout",
    "casadi_mlp",
    "mlp_function",
    "mlp_jacobian",
    "mlp_normalised",
]


def mlp_normalised(weights: torch.Tensor, xn: torch.Tensor, layout: MlpLayout) -> torch.Tensor:
    """Forward pass in normalised units, as a pure function of the flat trainable weights.

    This is the function LM differentiates (with ``torch.func``) and Adam trains.

    Parameters
    ----------
    weights : torch.Tensor, shape (layout.n_weights,)
        ``theta[layout.weights]``.
    xn : torch.Tensor, shape (..., n_in)
        Normalised inputs ``(x - x_mean) / x_std``.
    layout : MlpLayout

    Returns
    -------
    torch.Tensor, shape (..., n_out)
        Normalised outputs.
    """
    h = xn
    for k, shape in enumerate(layout.layer_shapes, start=1):
        W = weights[layout.weight_block(f"W{k}")].reshape(shape)
        b = weights[layout.weight_block(f"b{k}")]
        h = h @ W.T + b
        if k < layout.n_layers:
            h = torch.relu(h)
    return h


def mlp_jacobian(weights: torch.Tensor, xn: torch.Tensor, layout: MlpLayout) -> torch.Tensor:
    """Jacobian of :func:`mlp_normalised` over a batch, by back-propagation written out.

    Row ``n * n_out + o`` is d y_o(x_n) / d weights, the order LM stacks the errors in. It
    equals ``vmap(jacrev(mlp_normalised))`` (a test pins them to 1e-12) and is 6-8x faster
    for the paper's net, because it forms each layer's block as one outer product instead of
    scattering per-sample gradients into the flat vector (``benchmarks/nn_training.py``).

    Parameters
    ----------
    weights : torch.Tensor, shape (layout.n_weights,)
    xn : torch.Tensor, shape (N, n_in)
        Normalised inputs.
    layout : MlpLayout

    Returns
    -------
    torch.Tensor, shape (N * n_out, layout.n_weights)
    """
    N, n_out = xn.shape[0], layout.n_out
    Ws = [weights[layout.weight_block(f"W{k}")].reshape(shape)
          for k, shape in enumerate(layout.layer_shapes, start=1)]
    layer_in, masks = [xn], []
    h = xn
    for k, W in enumerate(Ws[:-1], start=1):
        a = h @ W.T + weights[layout.weight_block(f"b{k}")]
        mask = (a > 0).to(a.dtype)  # ReLU'(a), 0 at a = 0 as torch's relu backward
        h = a * mask
        masks.append(mask)
        layer_in.append(h)
    # d[n, o, j] = d y_o / d a_j of the current layer's pre-activation a, output layer first.
    d = torch.eye(n_out, dtype=xn.dtype, device=xn.device).expand(N, n_out, n_out)
    blocks: list[torch.Tensor] = []
    for k in range(layout.n_layers - 1, -1, -1):
        dW = d[:, :, :, None] * layer_in[k][:, None, None, :]
        blocks = [dW.reshape(N, n_out, -1), d, *blocks]
        if k > 0:
            d = (d @ Ws[k]) * masks[k - 1][:, None, :]
    return torch.cat(blocks, dim=2).reshape(N * n_out, layout.n_weights)


class MlpCompensator(torch.nn.Module):
    """The NN compensator: normalise, ReLU MLP, un-normalise (float64).

    Parameters
    ----------
    layout : MlpLayout, optional
        Network shape (default the paper's 6 -> 20 -> 20 -> 2).
    seed : int or torch.Generator, optional
        Source of the initial weights, uniform in +-1/sqrt(fan_in) per layer (torch's
        ``nn.Linear`` default); the global RNG is never used. Default seed 0.
    device : str or torch.device, optional
        Where the tensors live (default CPU).
    input_names, output_names : sequence of str, optional
        Signal names of the inputs and outputs, stored in weight files and checked on load.
        Default the paper's (:data:`PAPER_INPUTS`, :data:`PAPER_OUTPUTS`), which only fit
        layouts with 6 inputs and 2 outputs; other layouts must name their signals.

    Attributes
    ----------
    weights_ : torch.nn.Parameter, shape (layout.n_weights,)
        The trainable weights, ``theta[layout.weights]``.
    x_mean_, x_std_, y_mean_, y_std_ : torch.Tensor (buffers)
        Input and output normalisation (SI units of each signal).
    input_envelope_ : ndarray, shape (2, n_in), or None
        Smallest and largest value of each input in the data the net was trained on (SI
        units of each input; None if unknown), set by training and stored with the weights:
        the runtime-assurance monitor treats inputs outside it as out of distribution.
    """

    x_mean_: torch.Tensor
    x_std_: torch.Tensor
    y_mean_: torch.Tensor
    y_std_: torch.Tensor

    def __init__(
        self,
        layout: MlpLayout | None = None,
        seed: int | torch.Generator = 0,
        device: str | torch.device = "cpu",
        input_names: Sequence[str] | None = None,
        output_names: Sequence[str] | None = None,
    ) -> None:
        super().__init__()
        self.layout = MlpLayout() if layout is None else layout
        self.input_names = _names("input_names", input_names, PAPER_INPUTS, self.layout.n_in)
        self.output_names = _names("output_names", output_names, PAPER_OUTPUTS,
                                   self.layout.n_out)
        gen = seed if isinstance(seed, torch.Generator) else torch.Generator().manual_seed(seed)
        init = torch.empty(self.layout.n_weights, dtype=torch.float64)
        for k, (_, fan_in) in enumerate(self.layout.layer_shapes, start=1):
            for name in (f"W{k}", f"b{k}"):
                s = self.layout.weight_block(name)
                bound = 1.0 / np.sqrt(fan_in)
                init[s] = (torch.rand(s.stop - s.start, generator=gen, dtype=torch.float64)
                           * 2.0 - 1.0) * bound
        self.weights_ = torch.nn.Parameter(init.to(device))
        n_in, n_out, f64 = self.layout.n_in, self.layout.n_out, torch.float64
        self.register_buffer("x_mean_", torch.zeros(n_in, dtype=f64, device=device))
        self.register_buffer("x_std_", torch.ones(n_in, dtype=f64, device=device))
        self.register_buffer("y_mean_", torch.zeros(n_out, dtype=f64, device=device))
        self.register_buffer("y_std_", torch.ones(n_out, dtype=f64, device=device))
        self.input_envelope_: NDArray[np.float64] | None = None

    def set_input_envelope(self, lo: ArrayLike, hi: ArrayLike) -> None:
        """Set :attr:`input_envelope_`: per-input minimum ``lo`` and maximum ``hi`` [SI].

        Raises
        ------
        ValueError
            Not ``n_in`` finite numbers each, or some ``lo > hi``.
        """
        env = np.array([np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)])
        if env.shape != (2, self.layout.n_in) or not np.all(np.isfinite(env)):
            raise ValueError(f"input envelope must be {self.layout.n_in} finite minima and "
                             f"maxima, got {lo!r} and {hi!r}")
        if np.any(env[0] > env[1]):
            raise ValueError(f"input envelope has a minimum above its maximum for inputs "
                             f"{np.array(self.input_names)[env[0] > env[1]].tolist()}")
        self.input_envelope_ = env

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Raw inputs (..., n_in) [SI] -> raw outputs (..., n_out) [SI]."""
        yn = mlp_normalised(self.weights_, self.normalise_inputs(x), self.layout)
        return yn * self.y_std_ + self.y_mean_

    def normalise_inputs(self, x: torch.Tensor) -> torch.Tensor:
        """(x - x_mean) / x_std."""
        return (x - self.x_mean_) / self.x_std_

    def normalise_outputs(self, y: torch.Tensor) -> torch.Tensor:
        """(y - y_mean) / y_std."""
        return (y - self.y_mean_) / self.y_std_

    def set_normalisation(self, x_mean: ArrayLike, x_std: ArrayLike, y_mean: ArrayLike,
                          y_std: ArrayLike) -> None:
        """Set the input and output normalisation (std must be finite and > 0)."""
        for name, value, n in (("x_mean", x_mean, self.layout.n_in),
                               ("x_std", x_std, self.layout.n_in),
                               ("y_mean", y_mean, self.layout.n_out),
                               ("y_std", y_std, self.layout.n_out)):
            arr = np.asarray(value, dtype=np.float64)
            if arr.shape != (n,) or not np.all(np.isfinite(arr)):
                raise ValueError(f"{name} must be {n} finite numbers, got {arr!r}")
            if name.endswith("std") and np.any(arr <= 0.0):
                raise ValueError(f"{name} must be > 0, got {arr!r}")
            buffer: torch.Tensor = getattr(self, f"{name}_")
            buffer.copy_(torch.as_tensor(arr))

    def predict(self, x: ArrayLike) -> NDArray[np.float64]:
        """NumPy in, NumPy out: raw inputs (..., n_in) -> raw outputs (..., n_out), no grad."""
        with torch.no_grad():
            xt = torch.as_tensor(np.asarray(x, dtype=np.float64), device=self.weights_.device)
            return self.forward(xt).cpu().numpy()

    def flat_parameters(self) -> NDArray[np.float64]:
        """The flat vector ``theta`` (normalisation, then weights), see :class:`MlpLayout`."""
        with torch.no_grad():
            parts = [self.x_mean_, self.x_std_, self.y_mean_, self.y_std_, self.weights_]
            return torch.cat([p.detach().cpu() for p in parts]).numpy().copy()

    def load_flat_(self, theta: ArrayLike) -> MlpCompensator:
        """Overwrite normalisation and weights from a flat vector ``theta`` (in place).

        Raises
        ------
        ValueError
            Wrong length, non-finite entries or a std <= 0.
        """
        th = np.asarray(theta, dtype=np.float64)
        L = self.layout
        if th.shape != (L.size,):
            raise ValueError(f"theta must have shape ({L.size},) for {L}, got {th.shape}")
        if not np.all(np.isfinite(th)):
            raise ValueError(f"theta has non-finite entries at {np.flatnonzero(~np.isfinite(th))}")
        self.set_normalisation(*(th[L.block(n)] for n in ("x_mean", "x_std", "y_mean", "y_std")))
        with torch.no_grad():
            self.weights_.copy_(torch.as_tensor(th[L.weights]))
        return self

    @classmethod
    def from_flat(cls, layout: MlpLayout, theta: ArrayLike, device: str | torch.device = "cpu",
                  input_names: Sequence[str] | None = None,
                  output_names: Sequence[str] | None = None) -> MlpCompensator:
        """A compensator built from a flat vector ``theta`` of ``layout``."""
        model = cls(layout, seed=0, device=device, input_names=input_names,
                    output_names=output_names)
        return model.load_flat_(theta)


def _names(what: str, names: Sequence[str] | None, paper: tuple[str, ...],
           n: int) -> tuple[str, ...]:
    if names is None:
        if len(paper) != n:
            raise ValueError(f"{what} must be given for a layout with {n} of them "
                             f"(the default {list(paper)} has {len(paper)})")
        return paper
    out = tuple(str(s) for s in names)
    if len(out) != n or len(set(out)) != n:
        raise ValueError(f"{what} must be {n} distinct names, got {list(out)}")
    return out
