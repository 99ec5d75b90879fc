"""NN compensator training: Levenberg–Marquardt vs Adam (and MINPACK's LM), same data, one run.

Run ``python benchmarks/nn_training.py [--data FILE.npz] [--threads 1] [--repeats 1]``.
Trains the paper's 6 -> 20 -> 20 -> 2 ReLU net on the same subsampled data, the same
train/validation split, the same normalisation and the same initial weights with

- ``fit_compensator`` (trainlm-style LM, early stopping after 6 rising validation losses),
- Adam (full batch, lr 1e-2 then 1e-3, early stopping with a patience of 200 epochs),
- ``scipy.optimize.least_squares(method="lm")`` (MINPACK ``lmder``) on the same residuals and the
  same closed-form Jacobian, given as many Jacobian evaluations as LM used,

and prints the best validation loss (MSE of the normalised outputs; 1 = predicting the mean) and
the wall time of each, then the cost of one whole LM iteration and of its parts for N = 2000
and 5000 samples: the Jacobian by the closed form (``mlp_jacobian``) and by ``torch.func``
(``vmap(jacrev)``), ``J^T J`` and the damped Cholesky solve, and MINPACK's QR-based step on the
same Jacobian.

The data set: ``--data FILE`` (an NPZ with ``X`` (N, 6) and ``Y`` (N, 2) at 1 kHz, e.g. the
training set of ``gimbal train``), or by default a synthetic regression shaped like the gimbal
problem: chirped, amplitude-varying sines on both axes (r, r_dot, r_ddot) and targets made of
viscous and Coulomb (tanh) friction, hardening cable springs, cross-axis products and a bias,
divided by an inertia, plus measurement-like noise; 30 s at 1 kHz.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import scipy.optimize
import torch
from timing import best_of
from torch.func import jacrev, vmap

from adaptive.nn import (
    LmConfig,
    MlpCompensator,
    TrainingConfig,
    fit_compensator,
    levenberg_marquardt,
    lm_step,
    mlp_jacobian,
    mlp_normalised,
    split_samples,
)


def synthetic_gimbal_data(seconds: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(r, r_dot, r_ddot of both axes) -> friction/spring-like accelerations, at 1 kHz."""
    rng = np.random.default_rng(seed)
    dt = 1e-3
    t = np.arange(int(round(seconds / dt))) * dt
    X = np.empty((len(t), 6))
    for axis, (a0, a1) in enumerate(((np.deg2rad(5), np.deg2rad(15)),
                                     (np.deg2rad(2), np.deg2rad(10)))):
        f = 0.5 + 2.0 * t / seconds  # 0.5 -> 2.5 Hz
        amp = a0 + (a1 - a0) * 0.5 * (1 - np.cos(2 * np.pi * t / seconds * (2 + axis)))
        phase = 2 * np.pi * np.cumsum(f) * dt + axis
        X[:, axis] = amp * np.sin(phase)
        X[:, 2 + axis] = np.gradient(X[:, axis], dt)
        X[:, 4 + axis] = np.gradient(X[:, 2 + axis], dt)
    ra, re, rda, rde = X[:, 0], X[:, 1], X[:, 2], X[:, 3]
    Ta = (-0.1 * rda - 0.02 * np.tanh(50 * rda) - 0.15 * ra - 2.0 * ra**3
          + 0.01 * rda * rde + 0.05 * re * ra + 0.025)
    Te = (-0.075 * rde - 0.015 * np.tanh(50 * rde) - 0.2 * re - 3.0 * re**3
          + 0.01 * rda**2 + 0.04)
    Y = np.stack([Ta / 0.005, Te / 0.003], axis=1)
    return X, Y + 0.01 * Y.std(axis=0) * rng.normal(size=Y.shape)


def train_adam(model: MlpCompensator, Xt, Yt, Xv, Yv, max_epochs: int, patience: int,
               t_mark: float) -> tuple[float, int, float, float]:
    """Full-batch Adam with early stopping.

    Returns (best val MSE, its epoch, wall time [s], best val MSE within ``t_mark`` seconds).
    """
    opt = torch.optim.Adam([model.weights_], lr=1e-2)
    sched = torch.optim.lr_scheduler.MultiStepLR(opt, milestones=[max_epochs // 2], gamma=0.1)
    w = model.weights_
    best, best_epoch, at_mark = np.inf, 0, np.inf
    t0 = time.perf_counter()
    for epoch in range(1, max_epochs + 1):
        opt.zero_grad()
        loss = torch.mean((Yt - mlp_normalised(w, Xt, model.layout)) ** 2)
        loss.backward()
        opt.step()
        sched.step()
        with torch.no_grad():
            val = float(torch.mean((Yv - mlp_normalised(w, Xv, model.layout)) ** 2))
        if val < best:
            best, best_epoch = val, epoch
            if time.perf_counter() - t0 <= t_mark:
                at_mark = best
        elif epoch - best_epoch >= patience:
            break
    return best, best_epoch, time.perf_counter() - t0, at_mark


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", help="NPZ file with X (N, 6) and Y (N, 2) at 1 kHz")
    parser.add_argument("--seconds", type=float, default=30.0, help="synthetic data length [s]")
    parser.add_argument("--stride", type=int, default=10, help="subsampling stride")
    parser.add_argument("--seed", type=int, default=0, help="split, init and data seed")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--adam-epochs", type=int, default=20000, help="Adam epoch budget")
    parser.add_argument("--repeats", type=int, default=1,
                        help="repeat LM and Adam, report the shortest wall time of each")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    if args.data:
        with np.load(args.data) as f:
            X, Y = f["X"], f["Y"]
        source = args.data
    else:
        X, Y = synthetic_gimbal_data(args.seconds, args.seed)
        source = f"synthetic gimbal-shaped regression, {args.seconds:g} s at 1 kHz"
    config = TrainingConfig(stride=args.stride)
    print(f"data: {source}; {len(X)} samples, stride {args.stride}; torch threads "
          f"{torch.get_num_threads()}")

    # --- LM (ours) -------------------------------------------------------------------------
    t_lm = np.inf
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        lm_model, rep = fit_compensator(X, Y, config, seed=args.seed)
        t_lm = min(t_lm, time.perf_counter() - t0)
    n_it = len(rep.train_loss) - 1
    print(f"  {'method':34s} {'best val MSE':>12s} {'train MSE':>10s} {'iters':>6s} "
          f"{'wall [s]':>9s}")
    print(f"  {'LM (fit_compensator, trainlm)':34s} {rep.val_loss[rep.best_iteration]:12.3e} "
          f"{rep.train_loss[rep.best_iteration]:10.3e} {n_it:6d} {t_lm:9.2f}   "
          f"stop: {rep.stop_reason}, best iter {rep.best_iteration}, "
          f"{np.diff(rep.wall_time_s).mean() * 1e3:.1f} ms/iter, n_train {rep.n_train}")

    # The same split, normalisation and initial weights for the others.
    Xs, Ys = X[:: args.stride], Y[:: args.stride]
    train_idx, val_idx = split_samples(len(Xs), config.val_fraction, args.seed)
    layout = lm_model.layout

    def fresh() -> MlpCompensator:
        m = MlpCompensator(layout, seed=torch.Generator().manual_seed(args.seed))
        m.set_normalisation(lm_model.x_mean_, lm_model.x_std_, lm_model.y_mean_, lm_model.y_std_)
        return m

    ref = fresh()
    with torch.no_grad():
        Xt = ref.normalise_inputs(torch.as_tensor(Xs[train_idx]))
        Yt = ref.normalise_outputs(torch.as_tensor(Ys[train_idx]))
        Xv = ref.normalise_inputs(torch.as_tensor(Xs[val_idx]))
        Yv = ref.normalise_outputs(torch.as_tensor(Ys[val_idx]))

    # --- Adam ------------------------------------------------------------------------------
    t_adam = np.inf
    for _ in range(args.repeats):
        best, epoch, t_run, at_lm = train_adam(fresh(), Xt, Yt, Xv, Yv, args.adam_epochs,
                                               patience=200, t_mark=t_lm)
        t_adam = min(t_adam, t_run)
    print(f"  {'Adam (full batch, lr 1e-2/1e-3)':34s} {best:12.3e} {'':>10s} {epoch:6d} "
          f"{t_adam:9.2f}   best epoch {epoch}; best val MSE within LM's wall time "
          f"{at_lm:.3e}")

    # --- MINPACK LM on the same residuals and Jacobian ---------------------------------------
    w0 = ref.weights_.detach().numpy().copy()
    n_res = Yt.numel()

    def residuals(w: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return (mlp_normalised(torch.as_tensor(w), Xt, layout) - Yt).reshape(-1).numpy()

    def jacobian(w: np.ndarray) -> np.ndarray:
        return mlp_jacobian(torch.as_tensor(w), Xt, layout).numpy()

    t0 = time.perf_counter()
    sol = scipy.optimize.least_squares(residuals, w0, jac=jacobian, method="lm",
                                       max_nfev=max(2 * n_it, 20))
    t_mp = time.perf_counter() - t0
    with torch.no_grad():
        val_mp = float(torch.mean((Yv - mlp_normalised(torch.as_tensor(sol.x), Xv, layout)) ** 2))
    print(f"  {'scipy least_squares(method=lm)':34s} {val_mp:12.3e} "
          f"{2 * sol.cost / n_res:10.3e} {sol.njev:6d} {t_mp:9.2f}   "
          f"{sol.nfev} residual / {sol.njev} Jacobian evaluations, no early stopping "
          f"(final weights)")
    lm_val = rep.val_loss[rep.best_iteration]
    print(f"  ratios to LM: Adam wall time {t_adam / t_lm:.1f}, val loss {best / lm_val:.1f} "
          f"({at_lm / lm_val:.1f} at LM's wall time); MINPACK wall time {t_mp / t_lm:.1f}, "
          f"val loss {val_mp / lm_val:.2f}")

    # --- One LM iteration's parts ------------------------------------------------------------
    print(f"one LM iteration, {layout.n_in} -> {layout.hidden} -> {layout.n_out} "
          f"({layout.n_weights} weights), milliseconds (best of 3):")
    print(f"  {'N':>5s} {'whole iteration':>16s} {'J closed form':>14s} {'J torch.func':>13s} "
          f"{'JtJ':>7s} {'chol solve':>11s} {'MINPACK QR':>11s}")
    per_sample = vmap(jacrev(lambda w, x: mlp_normalised(w, x, layout)), in_dims=(None, 0))
    w = ref.weights_.detach().clone()
    for n in (2000, 5000):
        # The whole LM iteration (Jacobian, J^T J, every trial mu, validation-free) on n samples
        # of the data itself, 10 iterations from the same start.
        step = max(1, len(X) // n)
        with torch.no_grad():
            xd = ref.normalise_inputs(torch.as_tensor(X[::step][:n]))
            yd = ref.normalise_outputs(torch.as_tensor(Y[::step][:n]))
        res = levenberg_marquardt(lambda w_, x_: mlp_normalised(w_, x_, layout), w, xd, yd,
                                  LmConfig(max_iter=10, min_grad=0.0),
                                  jacobian=lambda w_, x_: mlp_jacobian(w_, x_, layout))
        t_it = (res.wall_time_s[-1] - res.wall_time_s[0]) / (len(res.wall_time_s) - 1)
        xn = torch.as_tensor(np.random.default_rng(1).normal(size=(n, layout.n_in)))
        J = mlp_jacobian(w, xn, layout)
        e = torch.as_tensor(np.random.default_rng(2).normal(size=J.shape[0]))
        t_cf = best_of(lambda: mlp_jacobian(w, xn, layout))  # noqa: B023
        t_tf = best_of(lambda: per_sample(w, xn))  # noqa: B023
        t_jtj = best_of(lambda: J.T @ J)  # noqa: B023
        JtJ, g = J.T @ J, J.T @ e
        t_sol = best_of(lambda: lm_step_from_normal(JtJ, g))  # noqa: B023
        Jn = J.numpy()
        t_qr = best_of(lambda: np.linalg.qr(Jn, mode="r"))  # noqa: B023
        print(f"  {len(xd):5d} {t_it * 1e3:16.1f} {t_cf * 1e3:14.1f} {t_tf * 1e3:13.1f} "
              f"{t_jtj * 1e3:7.1f} {t_sol * 1e3:11.1f} {t_qr * 1e3:11.1f}")
        assert torch.allclose(lm_step(J, e, 1e-2), torch.linalg.solve(
            JtJ + 1e-2 * torch.eye(JtJ.shape[0], dtype=JtJ.dtype), g))


def lm_step_from_normal(JtJ: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    """The damped solve LM does per trial mu, timed apart from forming J^T J."""
    A = JtJ + 1e-2 * torch.eye(JtJ.shape[0], dtype=JtJ.dtype)
    return torch.cholesky_solve(g[:, None], torch.linalg.cholesky(A))


if __name__ == "__main__":
    main()
