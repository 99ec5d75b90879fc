"""Levenberg–Marquardt (adaptive.nn.lm): the step, damping, prior, early stopping, vs GD."""

import dataclasses

import numpy as np
import pytest
import torch

from adaptive.nn import (
    LmConfig,
    MlpCompensator,
    MlpLayout,
    levenberg_marquardt,
    lm_step,
    mlp_jacobian,
    mlp_normalised,
)


def linear(w: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """A linear model y = x @ w (one output), whose LM problems have closed-form answers."""
    return (x @ w)[..., None]


@pytest.fixture
def linear_problem(rng):
    A = rng.normal(size=(50, 4))
    w_true = np.array([1.0, -2.0, 0.5, 3.0])
    y = A @ w_true + 0.1 * rng.normal(size=50)
    return torch.as_tensor(A), torch.as_tensor(y[:, None])


def test_lm_step_is_the_damped_normal_equations(rng) -> None:
    J, e = rng.normal(size=(30, 7)), rng.normal(size=30)
    for mu in (1e-6, 1e-1, 1e3):
        expected = np.linalg.solve(J.T @ J + mu * np.eye(7), J.T @ e)
        got = lm_step(torch.as_tensor(J), torch.as_tensor(e), mu).numpy()
        np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-14)
    # Limits: mu -> 0 is Gauss-Newton (least squares), mu -> inf is a gradient step J^T e / mu.
    gn = np.linalg.lstsq(J, e, rcond=None)[0]
    np.testing.assert_allclose(lm_step(torch.as_tensor(J), torch.as_tensor(e), 1e-12).numpy(),
                               gn, rtol=1e-8)
    np.testing.assert_allclose(lm_step(torch.as_tensor(J), torch.as_tensor(e), 1e9).numpy(),
                               J.T @ e / 1e9, rtol=1e-6)


def test_lm_on_linear_model_reaches_least_squares(linear_problem) -> None:
    A, y = linear_problem
    res = levenberg_marquardt(linear, torch.zeros(4, dtype=torch.float64), A, y,
                              LmConfig(max_iter=20))
    w_ls = np.linalg.lstsq(A.numpy(), y.numpy()[:, 0], rcond=None)[0]
    np.testing.assert_allclose(res.weights.numpy(), w_ls, rtol=1e-9)
    # mu starts at 1e-3 and the model is linear: the first step is nearly Gauss-Newton.
    e_ls = y.numpy()[:, 0] - A.numpy() @ w_ls
    assert res.train_loss[1] == pytest.approx(float(e_ls @ e_ls) / 50, rel=1e-6)
    np.testing.assert_allclose(res.mu[:3], [1e-3, 1e-3, 1e-4])  # mu_dec after each accepted step


def test_prior_term_gives_the_ridge_solution_around_previous_weights(linear_problem) -> None:
    A, y = linear_problem
    w_prev = torch.tensor([0.0, 0.0, 5.0, 5.0], dtype=torch.float64)
    lam = 40.0
    res = levenberg_marquardt(linear, w_prev.clone(), A, y,
                              LmConfig(max_iter=50, prior_weight=lam), w_prior=w_prev)
    An, yn, wp = A.numpy(), y.numpy()[:, 0], w_prev.numpy()
    ridge = np.linalg.solve(An.T @ An + lam * np.eye(4), An.T @ yn + lam * wp)
    np.testing.assert_allclose(res.weights.numpy(), ridge, rtol=1e-8)
    w_ls = np.linalg.lstsq(An, yn, rcond=None)[0]
    assert np.linalg.norm(ridge - wp) < 0.8 * np.linalg.norm(w_ls - wp)  # the prior pulls
    with pytest.raises(ValueError, match="prior_weight > 0 needs w_prior"):
        levenberg_marquardt(linear, w_prev, A, y, LmConfig(prior_weight=1.0))


def test_lm_fits_a_small_regression_where_gradient_descent_does_not() -> None:
    layout = MlpLayout(n_in=1, hidden=(8,), n_out=1)
    x = torch.linspace(-2.0, 2.0, 100, dtype=torch.float64)[:, None]
    y = torch.sin(2.0 * x) + 0.3 * x  # variance 0.63: a constant predictor has MSE 0.63

    def predict(w, xx):
        return mlp_normalised(w, xx, layout)

    w0 = MlpCompensator(layout, seed=0, input_names=["x"],
                        output_names=["y"]).weights_.detach().clone()
    budget = 10
    res = levenberg_marquardt(predict, w0, x, y, LmConfig(max_iter=budget, min_grad=0.0))
    assert len(res.train_loss) <= budget + 1              # at most as many Jacobians as GD
    assert res.train_loss[-1] < 1e-3
    # Plain gradient descent on the same sum of squares, same number of Jacobians, with steps
    # around the stability limit 2 / lambda_max(J^T J) of the start (larger ones diverge).
    J0 = mlp_jacobian(w0, x, layout)
    lam_max = float(torch.linalg.eigvalsh(J0.T @ J0)[-1])
    for fac in (0.5, 1.0, 1.9):
        w = w0.clone()
        for _ in range(budget):
            e = (y - predict(w, x)).reshape(-1)
            w = w + fac / lam_max * (mlp_jacobian(w, x, layout).T @ e)
        mse = float(torch.mean((y - predict(w, x)) ** 2))
        assert mse > 0.1, (fac, mse)


def test_early_stopping_returns_the_best_validation_weights(linear_problem) -> None:
    A, y = linear_problem
    w0 = torch.zeros(4, dtype=torch.float64)
    calls = []
    # Validation targets of the opposite sign: every step that fits the training data makes the
    # validation loss worse, so the start (iteration 0) stays best and 6 failures stop LM.
    res = levenberg_marquardt(linear, w0, A, y, LmConfig(max_iter=100, mu=10.0, mu_dec=0.9),
                              X_val=A, Y_val=-y, callback=lambda *a: calls.append(a))
    assert res.stop_reason == "max_fail"
    assert res.best_iteration == 0 and len(res.train_loss) == 7
    assert torch.equal(res.weights, w0)
    assert np.all(np.diff(res.val_loss) > 0) and np.all(np.diff(res.train_loss) < 0)
    assert [c[0] for c in calls] == list(range(7))
    np.testing.assert_array_equal([c[1] for c in calls], res.train_loss)
    np.testing.assert_array_equal([c[2] for c in calls], res.val_loss)
    np.testing.assert_array_equal([c[3] for c in calls], res.mu)


def test_stops_at_mu_max_when_no_step_decreases_the_loss(linear_problem) -> None:
    A, y = linear_problem
    w_ls = torch.as_tensor(np.linalg.lstsq(A.numpy(), y.numpy()[:, 0], rcond=None)[0])
    # From the least-squares solution a step can lower the loss only by rounding (relative
    # 1e-16 here), far below min_rel_decrease = 1e-10: every trial mu is rejected.
    res = levenberg_marquardt(linear, w_ls, A, y, LmConfig(min_grad=0.0, mu_max=1e4))
    assert res.stop_reason == "mu_max" and res.best_iteration == 0
    assert len(res.train_loss) == 1 and torch.equal(res.weights, w_ls)
    res = levenberg_marquardt(linear, w_ls, A, y, LmConfig(min_grad=1e-6))
    assert res.stop_reason == "min_grad"


def test_a_step_needs_a_relative_decrease_above_rounding() -> None:
    # y = x w on x = (1, 1), y = (2, 0): loss (2 - w)^2 + w^2 = 2 + 2 (w - 1)^2, minimum at 1.
    X = torch.ones(2, 1, dtype=torch.float64)
    Y = torch.tensor([[2.0], [0.0]], dtype=torch.float64)
    cfg = LmConfig(min_grad=0.0, mu_max=1e4, max_iter=5)
    # At the minimum the gradient is exactly 0, the step exactly 0: the loss stays equal.
    exact = levenberg_marquardt(linear, torch.ones(1, dtype=torch.float64), X, Y, cfg)
    assert exact.stop_reason == "mu_max" and len(exact.train_loss) == 1
    # 1e-6 off the minimum the step gains 2e-12 of a loss of 2: a real decrease (1e4 times the
    # rounding of these sums), but a relative 1e-12 < min_rel_decrease = 1e-10.
    w0 = torch.tensor([1.0 + 1e-6], dtype=torch.float64)
    tiny = levenberg_marquardt(linear, w0, X, Y, cfg)
    assert tiny.stop_reason == "mu_max" and len(tiny.train_loss) == 1
    assert torch.equal(tiny.weights, w0)
    # With the threshold at 0 that decrease counts (a plain '<', as trainlm compares).
    plain = levenberg_marquardt(linear, w0, X, Y, dataclasses.replace(cfg, min_rel_decrease=0.0))
    assert plain.best_iteration >= 1 and abs(float(plain.weights[0]) - 1.0) < 1e-8


def test_early_stopping_counts_failures_in_a_row_and_needs_a_real_improvement() -> None:
    """One weight w fits y = 1 from x = 1 (every step accepted, w rising toward 1); the
    validation prediction is g(w), a value chosen per LM iterate, so the validation loss g^2
    follows a script and the stopping rule can be followed by hand."""
    mu0, mu_dec, max_fail = 10.0, 0.9, 3
    # The iterates by the documented step delta = J^T e / (J^T J + mu) with J = 1, e = 1 - w.
    nodes, w, mu = [0.0], 0.0, mu0
    for _ in range(11):
        w += (1.0 - w) / (1.0 + mu)
        mu *= mu_dec
        nodes.append(w)
    g_of = np.array([1.0, 0.5, 0.875, 0.75, 0.25, 0.375, 0.25, 0.625, 0.5, 0.5, 0.5, 0.5])
    # val loss: 1, .25 best, .77 fail 1, .56 fail 2, .0625 best (count restarts), .14 fail 1,
    # .0625 equal to the best: fail 2 (no real improvement), .39 fail 3: stop at 7, best 4.

    def predict(wt: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        g = g_of[int(np.argmin(np.abs(np.array(nodes) - float(wt[0]))))]
        return (x[..., 0] * wt[0] + x[..., 1] * g)[..., None]

    def jacobian(wt: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        return x[:, :1]                               # d predict / dw on the training inputs

    X = torch.tensor([[1.0, 0.0]], dtype=torch.float64)
    Y = torch.tensor([[1.0]], dtype=torch.float64)
    Xv = torch.tensor([[0.0, 1.0]], dtype=torch.float64)
    Yv = torch.zeros(1, 1, dtype=torch.float64)
    res = levenberg_marquardt(predict, torch.zeros(1, dtype=torch.float64), X, Y,
                              LmConfig(mu=mu0, mu_dec=mu_dec, max_fail=max_fail, max_iter=11),
                              Xv, Yv, jacobian=jacobian)
    assert res.stop_reason == "max_fail" and len(res.train_loss) == 8
    assert res.best_iteration == 4
    np.testing.assert_allclose(res.val_loss, g_of[:8] ** 2, rtol=1e-12)
    np.testing.assert_allclose(res.weights.numpy(), [nodes[4]], rtol=1e-12)
    np.testing.assert_allclose(res.train_loss, (1.0 - np.array(nodes[:8])) ** 2, rtol=1e-9)


@pytest.mark.parametrize("kwargs, message", [
    ({"mu": 0.0}, "LmConfig.mu must be > 0"),
    ({"min_rel_decrease": 0.1}, r"LmConfig.min_rel_decrease must be in \[0, 1e-3\]"),
    ({"mu_dec": 1.5}, r"LmConfig.mu_dec must be in \(0, 1\)"),
    ({"mu_inc": 1.0}, "LmConfig.mu_inc must be > 1"),
    ({"mu_max": 1e-4}, "LmConfig.mu_max must be > mu"),
    ({"max_fail": 0}, "LmConfig.max_fail must be an integer >= 1"),
    ({"max_iter": 2.5}, "LmConfig.max_iter must be an integer >= 1"),
    ({"prior_weight": -1.0}, "LmConfig.prior_weight must be >= 0"),
    ({"goal": float("nan")}, "LmConfig.goal must be >= 0"),
])
def test_config_validation(kwargs, message) -> None:
    with pytest.raises(ValueError, match=message):
        LmConfig(**kwargs)
