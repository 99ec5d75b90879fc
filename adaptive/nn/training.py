"""Training the NN compensator from a logged data set (Fig. 6): subsample, split, normalise, LM.

The training set is logged at the control rate (1 kHz), where neighbouring samples are nearly
identical: a Jacobian over all of them costs time and adds no information, so the data is
subsampled with a fixed ``stride`` first. The subsampled samples are split at random (seeded)
into training and validation sets, like MATLAB's ``dividerand``; the normalisation (mean and
standard deviation per feature) comes from the training split only, and the network is trained
in normalised units by :func:`~adaptive.nn.lm.levenberg_marquardt` with early stopping on the
validation loss. Losses are mean squared errors of the normalised outputs (dimensionless:
1.0 is the variance of the targets, i.e. a network that predicts the mean).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from .lm import LmConfig, LmHistory, levenberg_marquardt
from .mlp import MlpCompensator, MlpLayout, mlp_jacobian, mlp_normalised

__all__ = ["TrainingConfig", "TrainingReport", "fit_compensator", "split_samples"]

_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainingConfig:
    """Settings of :func:`fit_compensator`."""

    stride: int = 10
    """Keep every ``stride``-th sample of the logged data (10 at 1 kHz: one per 10 ms)."""
    val_fraction: float = 0.15
    """Fraction of the subsampled samples held out for validation, in [0, 0.5]; 0 disables
    early stopping (the last iterate is returned)."""
    hidden: tuple[int, ...] = (20, 20)
    """Neurons per hidden ReLU layer (the paper: two layers of 20)."""
    lm: LmConfig = field(default_factory=LmConfig)
    """Levenberg–Marquardt settings (trainlm's defaults)."""
    min_train_samples: int = 20
    """Fewer training samples than this after subsampling and splitting is an error."""

    def __post_init__(self) -> None:
        if isinstance(self.hidden, list):
            object.__setattr__(self, "hidden", tuple(self.hidden))
        if isinstance(self.stride, bool) or not isinstance(self.stride, int) or self.stride < 1:
            raise ValueError(f"TrainingConfig.stride must be an integer >= 1, got {self.stride!r}")
        vf = self.val_fraction
        if isinstance(vf, bool) or not isinstance(vf, int | float) or not 0.0 <= vf <= 0.5:
            raise ValueError(f"TrainingConfig.val_fraction must be in [0, 0.5], got {vf!r}")
        MlpLayout(hidden=self.hidden)  # validates the hidden sizes with MlpLayout's message
        if not isinstance(self.lm, LmConfig):
            raise TypeError(f"TrainingConfig.lm must be an LmConfig, got {type(self.lm)!r}")
        m = self.min_train_samples
        if isinstance(m, bool) or not isinstance(m, int) or m < 1:
            raise ValueError(f"TrainingConfig.min_train_samples must be an integer >= 1, got {m!r}")


@dataclass(frozen=True)
class TrainingReport(LmHistory):
    """What :func:`fit_compensator` did: its LM history (losses are MSEs of the normalised
    outputs; ``best_iteration`` is the one whose weights the returned model has) and the data
    it was trained on."""

    seed: int
    """Seed of the split and of the initial weights."""
    n_samples: int
    """Samples given (before subsampling)."""
    n_train: int
    """Training samples after subsampling and splitting."""
    n_val: int
    """Validation samples."""
    stride: int
    """Subsampling stride used."""
    constant_inputs: tuple[str, ...]
    """Inputs constant over the training split: their std was set to 1 (they carry no
    information, and a zero std would divide by zero)."""
    val_rms: tuple[float, ...]
    """RMS validation error per output of the returned model, in the outputs' SI units
    (training split's if there is no validation split)."""

    def to_dict(self) -> dict[str, object]:
        """Plain-data form (for ``training.json``)."""
        return {
            "train_loss": self.train_loss.tolist(),
            "val_loss": [None if np.isnan(v) else v for v in self.val_loss.tolist()],
            "mu": self.mu.tolist(),
            "wall_time_s": self.wall_time_s.tolist(),
            "best_iteration": self.best_iteration,
            "stop_reason": self.stop_reason,
            "seed": self.seed,
            "n_samples": self.n_samples,
            "n_train": self.n_train,
            "n_val": self.n_val,
            "stride": self.stride,
            "constant_inputs": list(self.constant_inputs),
            "val_rms": list(self.val_rms),
        }


def fit_compensator(
    X: ArrayLike,
    Y: ArrayLike,
    config: TrainingConfig,
    seed: int,
    callback: Callable[[int, float, float, float], None] | None = None,
    init: MlpCompensator | None = None,
    input_names: Sequence[str] | None = None,
    output_names: Sequence[str] | None = None,
) -> tuple[MlpCompensator, TrainingReport]:
    """Train an :class:`MlpCompensator` on ``X -> Y`` by Levenberg–Marquardt.

    Parameters
    ----------
    X : array_like, shape (N, n_in)
        Inputs in SI, logged at the control rate (the paper: r, r_dot, r_ddot of both axes).
    Y : array_like, shape (N, n_out)
        Targets in SI (the paper: Delta r_ddot of both axes [rad/s^2]).
    config : TrainingConfig
    seed : int
        Seeds the train/validation split and the initial weights; the same seed and data give
        identical weights.
    callback : callable (iteration, train_loss, val_loss, mu), optional
        Progress report after every LM iteration.
    init : MlpCompensator, optional
        Warm start: its layout, normalisation and weights are the starting point (its
        normalisation is kept, so the weights keep their meaning), and the prior term of
        ``config.lm.prior_weight`` pulls toward its weights. ``config.hidden`` must match.
    input_names, output_names : sequence of str, optional
        Signal names of the columns (default the paper's, see :class:`MlpCompensator`);
        with ``init`` they must equal its names.

    Returns
    -------
    model : MlpCompensator
        The trained network (weights of the best validation loss), float64, CPU, with the
        input envelope of ``X`` (all samples; with ``init``, joined with ``init``'s).
    report : TrainingReport

    Raises
    ------
    ValueError
        Shapes that do not match, non-finite data, too few samples, or an ``init`` whose
        layout or signal names differ.
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise TypeError(f"seed must be an integer, got {seed!r}")
    Xa, Ya = _check_data(X, Y)
    n_in, n_out = Xa.shape[1], Ya.shape[1]
    layout = MlpLayout(n_in=n_in, hidden=config.hidden, n_out=n_out)
    if init is not None:
        if init.layout != layout:
            raise ValueError(f"init has layout {init.layout}, the data and config give {layout}")
        for what, given, have in (("input_names", input_names, init.input_names),
                                  ("output_names", output_names, init.output_names)):
            if given is not None and tuple(given) != have:
                raise ValueError(f"{what} {list(given)} differ from init's {list(have)}")
    elif config.lm.prior_weight > 0.0:
        raise ValueError("TrainingConfig.lm.prior_weight > 0 needs init (the weights to stay near)")

    Xs, Ys = Xa[:: config.stride], Ya[:: config.stride]
    train_idx, val_idx = split_samples(len(Xs), config.val_fraction, int(seed))
    n_val = len(val_idx)
    if len(train_idx) < config.min_train_samples:
        raise ValueError(
            f"{len(train_idx)} training samples after stride {config.stride} and validation "
            f"fraction {config.val_fraction} (from {len(Xa)}); at least "
            f"{config.min_train_samples} are needed: give more data or a smaller stride")

    if init is None:
        model = MlpCompensator(layout, seed=torch.Generator().manual_seed(int(seed)),
                               input_names=input_names, output_names=output_names)
        x_mean, x_std = Xs[train_idx].mean(axis=0), Xs[train_idx].std(axis=0)
        y_mean, y_std = Ys[train_idx].mean(axis=0), Ys[train_idx].std(axis=0)
        const_x = x_std <= 1e-12 * (1.0 + np.abs(x_mean))
        const_y = y_std <= 1e-12 * (1.0 + np.abs(y_mean))
        if np.any(const_y):
            raise ValueError(f"outputs {list(np.array(model.output_names)[const_y])} are "
                             "constant over the training split: nothing to learn")
        x_std = np.where(const_x, 1.0, x_std)
        model.set_normalisation(x_mean, x_std, y_mean, y_std)
        constant = tuple(np.array(model.input_names)[const_x].tolist())
        if constant:
            _log.warning("inputs %s are constant over the training split; their std is set "
                         "to 1", list(constant))
    else:
        model = MlpCompensator.from_flat(layout, init.flat_parameters(),
                                         input_names=init.input_names,
                                         output_names=init.output_names)
        constant = ()
    lo, hi = Xa.min(axis=0), Xa.max(axis=0)
    if init is not None and init.input_envelope_ is not None:   # a warm start widens it
        lo, hi = np.minimum(lo, init.input_envelope_[0]), np.maximum(hi, init.input_envelope_[1])
    model.set_input_envelope(lo, hi)

    def tensors(idx: NDArray[np.intp]) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.no_grad():
            return (model.normalise_inputs(torch.as_tensor(Xs[idx])),
                    model.normalise_outputs(torch.as_tensor(Ys[idx])))

    Xt, Yt = tensors(train_idx)
    Xv, Yv = tensors(val_idx) if n_val > 0 else (None, None)
    w0 = model.weights_.detach().clone()

    def predict(w: torch.Tensor, xn: torch.Tensor) -> torch.Tensor:
        return mlp_normalised(w, xn, layout)

    def jacobian(w: torch.Tensor, xn: torch.Tensor) -> torch.Tensor:
        return mlp_jacobian(w, xn, layout)

    result = levenberg_marquardt(predict, w0, Xt, Yt, config.lm, Xv, Yv,
                                 w_prior=w0 if init is not None else None, callback=callback,
                                 jacobian=jacobian)
    with torch.no_grad():
        model.weights_.copy_(result.weights)
    idx = val_idx if n_val > 0 else train_idx
    rms = np.sqrt(np.mean((model.predict(Xs[idx]) - Ys[idx]) ** 2, axis=0))
    report = TrainingReport(
        **{f.name: getattr(result, f.name) for f in fields(LmHistory)},
        seed=int(seed), n_samples=len(Xa),
        n_train=len(train_idx), n_val=n_val, stride=config.stride,
        constant_inputs=constant, val_rms=tuple(float(v) for v in rms),
    )
    return model, report


def split_samples(n: int, val_fraction: float,
                  seed: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Seeded random train/validation split of ``n`` samples (MATLAB ``dividerand``).

    Parameters
    ----------
    n : int
        Number of (already subsampled) samples.
    val_fraction : float
        Fraction for validation; ``round(val_fraction * n)`` samples.
    seed : int

    Returns
    -------
    train_idx, val_idx : ndarray of int
        Sorted, disjoint, together ``range(n)``.
    """
    perm = np.random.default_rng(seed).permutation(n)
    n_val = int(round(val_fraction * n))
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])


def _check_data(X: ArrayLike, Y: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    Xa = np.asarray(X, dtype=np.float64)
    Ya = np.asarray(Y, dtype=np.float64)
    if Xa.ndim != 2 or Ya.ndim != 2:
        raise ValueError(f"X and Y must be 2-D (samples, features), got shapes {Xa.shape} "
                         f"and {Ya.shape}")
    if len(Xa) != len(Ya):
        raise ValueError(f"X has {len(Xa)} samples, Y has {len(Ya)}")
    for name, arr in (("X", Xa), ("Y", Ya)):
        bad = ~np.isfinite(arr)
        if bad.any():
            row, col = np.argwhere(bad)[0]
            raise ValueError(f"{name} has {int(bad.sum())} non-finite values (first at sample "
                             f"{row}, column {col})")
    return Xa, Ya
