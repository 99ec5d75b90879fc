"""The NN compensator's shape and its CasADi forward pass: what the closed loop needs, no torch.

The paper's network (Sec. IV): 6 inputs (r, r_dot, r_ddot of both axes), two hidden layers of 20
neurons with ``poslin`` (ReLU) transfer functions, and 2 linear outputs (the compensating
accelerations Delta r_ddot of both axes, Fig. 6-7). Everything the network computes is one flat
vector ``theta`` in the order of :class:`MlpLayout` (see :mod:`adaptive.nn.mlp`);
:func:`casadi_mlp` evaluates it in CasADi operations with ``theta`` a symbolic input, so the
compiled closed loop takes new weights as data and never recompiles. This module does not
import torch, so building and running loops (every ``gimbal`` command) does not pay torch's
start-up; the torch twin and training live in :mod:`adaptive.nn.mlp` and beside it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TypeVar

import casadi as ca
import numpy as np

__all__ = [
    "PAPER_INPUTS",
    "PAPER_OUTPUTS",
    "MlpLayout",
    "casadi_mlp",
    "mlp_function",
]

PAPER_INPUTS: tuple[str, ...] = ("r_a", "r_e", "rd_a", "rd_e", "rdd_a", "rdd_e")
"""The paper's input layout: reference angle [rad], rate [rad/s], acceleration [rad/s^2] of
azimuth (a) and elevation (e), Fig. 6."""

PAPER_OUTPUTS: tuple[str, ...] = ("drdd_a", "drdd_e")
"""The paper's outputs: compensating accelerations Delta r_ddot [rad/s^2] of both axes."""


@dataclass(frozen=True)
class MlpLayout:
    """Shape of the MLP and the order of its flat parameter vector ``theta``.

    Parameters
    ----------
    n_in : int
        Number of inputs (the paper: 6).
    hidden : tuple of int
        Neurons per hidden layer, each followed by ReLU (the paper: (20, 20)).
    n_out : int
        Number of linear outputs (the paper: 2).
    """

    n_in: int = 6
    """Number of inputs."""
    hidden: tuple[int, ...] = (20, 20)
    """Neurons per hidden ReLU layer."""
    n_out: int = 2
    """Number of linear outputs."""
    _blocks: dict[str, slice] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if isinstance(self.hidden, list):
            object.__setattr__(self, "hidden", tuple(self.hidden))
        for name, value in (("n_in", self.n_in), ("n_out", self.n_out)):
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
                raise ValueError(f"MlpLayout.{name} must be a positive integer, got {value!r}")
        if not isinstance(self.hidden, tuple) or not all(
            isinstance(h, int | np.integer) and not isinstance(h, bool) and h >= 1
            for h in self.hidden
        ):
            raise ValueError(
                f"MlpLayout.hidden must be a tuple of positive integers, got {self.hidden!r}"
            )
        blocks: dict[str, slice] = {}
        pos = 0
        for name, n in (("x_mean", self.n_in), ("x_std", self.n_in),
                        ("y_mean", self.n_out), ("y_std", self.n_out)):
            blocks[name] = slice(pos, pos + n)
            pos += n
        for k, (rows, cols) in enumerate(self.layer_shapes, start=1):
            blocks[f"W{k}"] = slice(pos, pos + rows * cols)
            pos += rows * cols
            blocks[f"b{k}"] = slice(pos, pos + rows)
            pos += rows
        object.__setattr__(self, "_blocks", blocks)

    @property
    def layer_shapes(self) -> tuple[tuple[int, int], ...]:
        """(rows, cols) of each weight matrix W_k, input layer first."""
        sizes = (self.n_in, *self.hidden, self.n_out)
        return tuple((sizes[k + 1], sizes[k]) for k in range(len(sizes) - 1))

    @property
    def n_layers(self) -> int:
        """Number of affine layers (hidden layers + the output layer)."""
        return len(self.hidden) + 1

    @property
    def n_norm(self) -> int:
        """Length of the normalisation block at the start of ``theta``."""
        return 2 * (self.n_in + self.n_out)

    @property
    def n_weights(self) -> int:
        """Number of trainable weights and biases."""
        return sum(r * c + r for r, c in self.layer_shapes)

    @property
    def size(self) -> int:
        """Length of the flat parameter vector ``theta``."""
        return self.n_norm + self.n_weights

    @property
    def weights(self) -> slice:
        """Slice of ``theta`` holding the trainable weights (all W_k and b_k)."""
        return slice(self.n_norm, self.size)

    def block(self, name: str) -> slice:
        """Slice of ``theta`` for one block.

        Parameters
        ----------
        name : str
            ``"x_mean"``, ``"x_std"``, ``"y_mean"``, ``"y_std"``, ``"W1"``, ``"b1"``, ...

        Returns
        -------
        slice
        """
        if name not in self._blocks:
            raise KeyError(f"MlpLayout has no block {name!r}; blocks are {list(self._blocks)}")
        return self._blocks[name]

    def block_names(self) -> tuple[str, ...]:
        """Names of the blocks in ``theta`` order."""
        return tuple(self._blocks)

    def block_shape(self, name: str) -> tuple[int, ...]:
        """Shape of one block (matrices (rows, cols), vectors (n,))."""
        if name.startswith("W"):
            return self.layer_shapes[int(name[1:]) - 1]
        s = self.block(name)
        return (s.stop - s.start,)

    def weight_block(self, name: str) -> slice:
        """Slice of one weight block inside the trainable part ``theta[layout.weights]``."""
        s = self.block(name)
        if s.start < self.n_norm:
            raise KeyError(f"{name!r} is a normalisation block, not a trainable weight")
        return slice(s.start - self.n_norm, s.stop - self.n_norm)

    def to_dict(self) -> dict[str, object]:
        """The layout as plain data (JSON-ready)."""
        return {"n_in": self.n_in, "hidden": list(self.hidden), "n_out": self.n_out}


_T = TypeVar("_T", ca.SX, ca.MX, ca.DM)
def casadi_mlp(x: _T, theta: _T, layout: MlpLayout) -> _T:
    """The compensator's forward pass in CasADi operations (raw in, raw out).

    Parameters
    ----------
    x : ca.SX, ca.MX or ca.DM, shape (n_in, 1)
        Raw inputs [SI].
    theta : ca.SX, ca.MX or ca.DM, shape (layout.size, 1)
        Flat parameter vector in :class:`MlpLayout` order, typically a symbolic input of the
        compiled loop (new weights need no recompile).
    layout : MlpLayout

    Returns
    -------
    same type as ``x``, shape (n_out, 1)
        Raw outputs; ReLU is ``ca.fmax(0, .)``. Equals :meth:`MlpCompensator.forward`.
    """
    if x.shape != (layout.n_in, 1):
        raise ValueError(f"x must have shape ({layout.n_in}, 1), got {x.shape}")
    if theta.shape != (layout.size, 1):
        raise ValueError(f"theta must have shape ({layout.size}, 1), got {theta.shape}")

    def blk(name: str) -> _T:
        return theta[layout.block(name)]

    h = (x - blk("x_mean")) / blk("x_std")
    for k, (rows, cols) in enumerate(layout.layer_shapes, start=1):
        # theta stores W row-major; CasADi reshapes column-major, hence the transpose.
        W = ca.reshape(blk(f"W{k}"), cols, rows).T
        h = ca.mtimes(W, h) + blk(f"b{k}")
        if k < layout.n_layers:
            h = ca.fmax(0, h)
    return h * blk("y_std") + blk("y_mean")


def mlp_function(layout: MlpLayout, name: str = "nn_compensator") -> ca.Function:
    """A named ``ca.Function`` ``(x[n_in], theta[size]) -> (y[n_out])`` of :func:`casadi_mlp`."""
    x = ca.SX.sym("x", layout.n_in)
    theta = ca.SX.sym("theta", layout.size)
    return ca.Function(name, [x, theta], [casadi_mlp(x, theta, layout)],
                       ["x", "theta"], ["y"])
