"""Levenberg–Marquardt for small networks, on ``torch.func`` Jacobians (MATLAB ``trainlm`` style).

The paper trains its compensator with MATLAB's ``trainlm``. Each iteration solves

    (J^T J + mu I) delta = J^T e,      w <- w + delta,

where ``J = d f / d w`` is the Jacobian of the network outputs over all samples with respect to the
flattened trainable weights and ``e = y - f(w)`` the errors (MATLAB's ``E = T - Y``; the
Jacobian of the residuals ``f - y`` is the same ``J``). The damping ``mu`` adapts as in
``trainlm``: after an accepted step (the sum of squared errors decreased) ``mu <- mu * mu_dec``;
a rejected step is retried with ``mu <- mu * mu_inc`` until the loss decreases, and training
stops when ``mu`` would exceed ``mu_max``. With validation data the loop keeps the weights of
the best validation loss and stops after ``max_fail`` iterations in a row without improving it
(early stopping, trainlm's default 6).

A decrease counts only if it is real: a step is accepted, and a validation loss is a new best,
only if it is below ``(1 - min_rel_decrease)`` times the value it competes with (default 1e-10;
``trainlm`` compares with ``<``). A sum of m squares carries a relative rounding error up to
about m * eps (1e-12 for m = 5000 errors), so near a minimum a plain ``<`` accepts steps that
only round differently, and how many it accepts depends on the machine; a relative decrease of
1e-10 is far above that rounding and far below any decrease worth an iteration.

``J`` is by default computed per sample as ``vmap(jacrev(f))`` (one reverse pass per output,
batched over the samples), reshaped to (N * n_out, n_weights); a caller may pass a closed-form
Jacobian instead (the MLP's is :func:`~adaptive.nn.mlp.mlp_jacobian`, pinned to the torch.func
one by a test and 6-8x faster).

For the online trainer (issue 7) the loop takes a warm start ``w0`` and an optional prior
``lambda ||w - w_prior||^2`` that keeps new weights near the running ones; it enters the normal
equations as ``(J^T J + (lambda + mu) I) delta = J^T e + lambda (w_prior - w)``, which is LM on
the residuals stacked with ``sqrt(lambda) (w_prior - w)``.

Why an own loop rather than ``scipy.optimize.least_squares(method="lm")`` (MINPACK ``lmder``),
measured by ``benchmarks/nn_training.py`` (6 -> 20 -> 20 -> 2, 602 weights, 2550 training samples,
both fed the same closed-form Jacobian, one torch thread): MINPACK reaches the same validation loss
(1.61e-4 vs 1.64e-4; on a ``gimbal train`` set 2.79e-5 vs 2.63e-5) but takes 88 s against 4.3 s
(405 s against 39 s), because it factors the (N * n_out) x n_weights Jacobian by QR in every
iteration (0.4 s or more at N = 2000, against 40-80 ms for ``J^T J`` plus 3 ms per damped Cholesky
solve here) and needed more iterations on the synthetic set (54 Jacobians against 35). It also has
no validation-based early stopping (a callback can abort it but not return the best-validation
weights), and its damping is a trust radius in scaled variables, so the per-iteration ``mu`` log
that ``gimbal train`` shows has no counterpart. Forming ``J^T J`` squares the condition number of
the step; in float64, with the damping mu added, that has not limited any fit measured here.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray
from torch.func import jacrev, vmap

__all__ = ["LmConfig", "LmHistory", "LmResult", "levenberg_marquardt", "lm_step"]


@dataclass(frozen=True)
class LmConfig:
    """Settings of :func:`levenberg_marquardt` (defaults: MATLAB ``trainlm``'s)."""

    max_iter: int = 1000
    """Maximum number of accepted iterations (trainlm ``epochs``)."""
    mu: float = 1e-3
    """Initial damping (trainlm ``mu``)."""
    mu_dec: float = 0.1
    """Factor applied to mu after an accepted step, in (0, 1)."""
    mu_inc: float = 10.0
    """Factor applied to mu after a rejected step, > 1."""
    mu_max: float = 1e10
    """Training stops when mu would exceed this."""
    max_fail: int = 6
    """Early stopping: iterations in a row without a new best validation loss."""
    min_grad: float = 1e-7
    """Stop when 2 ||J^T e|| (the gradient of the sum of squared errors) falls below this."""
    goal: float = 0.0
    """Stop when the training loss (mean squared error) reaches this."""
    prior_weight: float = 0.0
    """lambda of the prior term lambda ||w - w_prior||^2 (0 = none); needs ``w_prior``."""
    min_rel_decrease: float = 1e-10
    """Least relative decrease of the objective that accepts a step, and of the validation
    loss that makes a new best (module docstring), in [0, 1e-3]."""

    def __post_init__(self) -> None:
        checks = [
            ("max_iter", self.max_iter, isinstance(self.max_iter, int) and self.max_iter >= 1,
             "an integer >= 1"),
            ("mu", self.mu, _finite(self.mu) and self.mu > 0.0, "> 0"),
            ("mu_dec", self.mu_dec, _finite(self.mu_dec) and 0.0 < self.mu_dec < 1.0, "in (0, 1)"),
            ("mu_inc", self.mu_inc, _finite(self.mu_inc) and self.mu_inc > 1.0, "> 1"),
            ("mu_max", self.mu_max, _finite(self.mu_max) and self.mu_max > self.mu, "> mu"),
            ("max_fail", self.max_fail, isinstance(self.max_fail, int) and self.max_fail >= 1,
             "an integer >= 1"),
            ("min_grad", self.min_grad, _finite(self.min_grad) and self.min_grad >= 0.0, ">= 0"),
            ("goal", self.goal, _finite(self.goal) and self.goal >= 0.0, ">= 0"),
            ("prior_weight", self.prior_weight,
             _finite(self.prior_weight) and self.prior_weight >= 0.0, ">= 0"),
            ("min_rel_decrease", self.min_rel_decrease,
             _finite(self.min_rel_decrease) and 0.0 <= self.min_rel_decrease <= 1e-3,
             "in [0, 1e-3]"),
        ]
        for name, value, ok, allowed in checks:
            if isinstance(value, bool) or not ok:
                raise ValueError(f"LmConfig.{name} must be {allowed}, got {value!r}")


def _finite(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and bool(np.isfinite(v))


@dataclass(frozen=True)
class LmHistory:
    """What one LM run did, per iteration (the arrays start at iteration 0, the start)."""

    train_loss: NDArray[np.float64]
    """Training mean squared error per iteration (without the prior term)."""
    val_loss: NDArray[np.float64]
    """Validation mean squared error per iteration (NaN without validation data)."""
    mu: NDArray[np.float64]
    """Damping used for the step that produced each iteration (iteration 0: the initial mu)."""
    wall_time_s: NDArray[np.float64]
    """Wall time since the start, per iteration [s] (a record, never used for decisions)."""
    best_iteration: int
    """Iteration whose weights are returned."""
    stop_reason: str
    """``"max_iter"``, ``"max_fail"``, ``"mu_max"``, ``"min_grad"`` or ``"goal"``."""


@dataclass(frozen=True)
class LmResult(LmHistory):
    """Outcome of :func:`levenberg_marquardt`: its history and the weights it returns."""

    weights: torch.Tensor
    """The returned weights: best validation loss if validation data was given, else the last."""


def lm_step(J: torch.Tensor, e: torch.Tensor, mu: float) -> torch.Tensor:
    """One Levenberg–Marquardt step ``delta = (J^T J + mu I)^{-1} J^T e``.

    Parameters
    ----------
    J : torch.Tensor, shape (m, n)
        Jacobian of the model outputs with respect to the weights.
    e : torch.Tensor, shape (m,)
        Errors ``y - f(w)``.
    mu : float
        Damping, > 0.

    Returns
    -------
    torch.Tensor, shape (n,)
        The step to add to the weights.
    """
    delta = _solve_damped(J.T @ J, J.T @ e, mu)
    if delta is None:
        raise ValueError(f"J^T J + mu I is not positive definite for mu = {mu}")
    return delta


def _solve_damped(JtJ: torch.Tensor, g: torch.Tensor, mu: float) -> torch.Tensor | None:
    A = JtJ + mu * torch.eye(JtJ.shape[0], dtype=JtJ.dtype, device=JtJ.device)
    L, info = torch.linalg.cholesky_ex(A)
    if int(info) != 0:
        return None
    return torch.cholesky_solve(g[:, None], L)[:, 0]


def levenberg_marquardt(
    predict: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    w0: torch.Tensor,
    X: torch.Tensor,
    Y: torch.Tensor,
    config: LmConfig,
    X_val: torch.Tensor | None = None,
    Y_val: torch.Tensor | None = None,
    w_prior: torch.Tensor | None = None,
    callback: Callable[[int, float, float, float], None] | None = None,
    jacobian: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None,
) -> LmResult:
    """Fit ``predict(w, X) ~ Y`` by Levenberg–Marquardt with trainlm's adaptive damping.

    Parameters
    ----------
    predict : callable (w, x) -> y
        Pure function of the flat weights ``w`` (n_w,) and inputs ``x`` (..., n_in), returning
        (..., n_out); it must accept one sample (``x`` of shape (n_in,)) for the per-sample
        Jacobian.
    w0 : torch.Tensor, shape (n_w,)
        Initial weights (a warm start is just ``w0`` = the running weights).
    X, Y : torch.Tensor, shapes (N, n_in), (N, n_out)
        Training data.
    config : LmConfig
    X_val, Y_val : torch.Tensor, optional
        Validation data for early stopping and for choosing the returned weights.
    w_prior : torch.Tensor, shape (n_w,), optional
        Centre of the prior term ``config.prior_weight * ||w - w_prior||^2``.
    callback : callable (iteration, train_loss, val_loss, mu), optional
        Called after iteration 0 and every accepted step (a progress bar).
    jacobian : callable (w, X) -> J, optional
        d predict / d w stacked as (N * n_out, n_w), sample-major; default
        ``vmap(jacrev(predict))`` from ``torch.func``. :func:`~adaptive.nn.mlp.mlp_jacobian`
        is the faster closed form for the MLP.

    Returns
    -------
    LmResult
    """
    if (X_val is None) != (Y_val is None):
        raise ValueError("give both X_val and Y_val or neither")
    lam = config.prior_weight
    keep = 1.0 - config.min_rel_decrease          # a value must fall below keep * the old one
    if lam > 0.0 and w_prior is None:
        raise ValueError("LmConfig.prior_weight > 0 needs w_prior (the weights to stay near)")
    if w_prior is not None and w_prior.shape != w0.shape:
        raise ValueError(f"w_prior has shape {tuple(w_prior.shape)}, w0 {tuple(w0.shape)}")
    start = time.perf_counter()
    if jacobian is None:
        per_sample = vmap(jacrev(predict), in_dims=(None, 0))

        def jacobian(w: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
            return per_sample(w, x).reshape(-1, w.numel())
    eye = torch.eye(w0.numel(), dtype=w0.dtype, device=w0.device)

    def errors(w: torch.Tensor) -> torch.Tensor:
        return (Y - predict(w, X)).reshape(-1)

    def objective(w: torch.Tensor, e: torch.Tensor) -> float:
        obj = float(e @ e)
        if lam > 0.0 and w_prior is not None:
            obj += lam * float((w - w_prior) @ (w - w_prior))
        return obj

    def val_mse(w: torch.Tensor) -> float:
        if X_val is None or Y_val is None:
            return float("nan")
        with torch.no_grad():
            return float(torch.mean((Y_val - predict(w, X_val)) ** 2))

    w = w0.detach().clone()
    mu = config.mu
    with torch.no_grad():
        e = errors(w)
    obj = objective(w, e)
    hist_t, hist_v, hist_mu = [float(e @ e) / e.numel()], [val_mse(w)], [mu]
    hist_wall = [time.perf_counter() - start]
    best_w, best_val, best_it, fails = w, hist_v[0], 0, 0
    if callback is not None:
        callback(0, hist_t[0], hist_v[0], mu)
    reason = "max_iter"
    for it in range(1, config.max_iter + 1):
        J = jacobian(w, X)
        JtJ, g = J.T @ J, J.T @ e
        if lam > 0.0 and w_prior is not None:
            JtJ, g = JtJ + lam * eye, g + lam * (w_prior - w)
        if 2.0 * float(torch.linalg.vector_norm(g)) < config.min_grad:
            reason = "min_grad"
            break
        accepted = False
        while mu <= config.mu_max:
            delta = _solve_damped(JtJ, g, mu)
            if delta is not None:
                w_try = w + delta
                with torch.no_grad():
                    e_try = errors(w_try)
                obj_try = objective(w_try, e_try)
                if obj_try < keep * obj:
                    accepted = True
                    hist_mu.append(mu)
                    w, e, obj = w_try, e_try, obj_try
                    mu *= config.mu_dec
                    break
            mu *= config.mu_inc
        if not accepted:
            reason = "mu_max"
            break
        hist_t.append(float(e @ e) / e.numel())
        hist_v.append(val_mse(w))
        hist_wall.append(time.perf_counter() - start)
        if callback is not None:
            callback(it, hist_t[-1], hist_v[-1], hist_mu[-1])
        if X_val is None:
            best_w, best_it = w, it
        elif hist_v[-1] < keep * best_val:
            best_w, best_val, best_it, fails = w, hist_v[-1], it, 0
        else:
            fails += 1
            if fails >= config.max_fail:
                reason = "max_fail"
                break
        if hist_t[-1] <= config.goal:
            reason = "goal"
            break
    return LmResult(
        weights=best_w.detach().clone(),
        train_loss=np.array(hist_t),
        val_loss=np.array(hist_v),
        mu=np.array(hist_mu),
        wall_time_s=np.array(hist_wall),
        best_iteration=best_it,
        stop_reason=reason,
    )
