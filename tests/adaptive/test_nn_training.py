"""Training the compensator (adaptive.nn.training): subsampling, split, normalisation, seeds."""

import numpy as np
import pytest

from adaptive.nn import LmConfig, TrainingConfig, fit_compensator, split_samples


def gimbal_like(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Smooth 1 kHz-like signals (r, rd, rdd of two axes) -> spring/friction-like accelerations."""
    t = np.arange(n) * 1e-3
    X = np.empty((n, 6))
    for axis, (amp, f) in enumerate(((0.2, 1.3), (0.1, 2.1))):
        w = 2 * np.pi * f * (1 + 0.3 * np.sin(0.7 * t + axis))
        ph = np.cumsum(w) * 1e-3
        X[:, axis] = amp * np.sin(ph)
        X[:, 2 + axis] = amp * w * np.cos(ph)
        X[:, 4 + axis] = -amp * w**2 * np.sin(ph)
    Y = np.stack([-3.0 * X[:, 0] - 0.8 * np.tanh(20 * X[:, 2]) + 0.05 * X[:, 4],
                  -4.0 * X[:, 1] ** 3 * 50 - 0.6 * np.tanh(20 * X[:, 3]) + 0.3 * X[:, 0]], axis=1)
    return X, Y + 1e-3 * rng.normal(size=Y.shape)


@pytest.fixture(scope="module")
def data():
    return gimbal_like(6000, np.random.default_rng(5))


SMALL = TrainingConfig(stride=10, hidden=(10, 10), lm=LmConfig(max_iter=30))


def test_training_is_reproducible_with_the_same_seed(data) -> None:
    X, Y = data
    a, ra = fit_compensator(X, Y, SMALL, seed=1)
    b, rb = fit_compensator(X, Y, SMALL, seed=1)
    c, _ = fit_compensator(X, Y, SMALL, seed=2)
    np.testing.assert_array_equal(a.flat_parameters(), b.flat_parameters())
    np.testing.assert_array_equal(ra.train_loss, rb.train_loss)
    assert not np.array_equal(a.flat_parameters(), c.flat_parameters())


def test_fit_learns_the_regression_and_reports_consistently(data) -> None:
    X, Y = data
    seen = []
    model, rep = fit_compensator(X, Y, SMALL, seed=0, callback=lambda *a: seen.append(a))
    # 6000 samples at stride 10 -> 600, 15 % of them (90) held out.
    assert (rep.n_samples, rep.n_train, rep.n_val, rep.stride) == (6000, 510, 90, 10)
    # From about the targets' variance to < 3 % of it.
    assert rep.val_loss[0] > 0.5 and rep.val_loss[rep.best_iteration] < 0.03
    # The best iterate: no other reaches a validation loss lower by more than min_rel_decrease.
    assert rep.val_loss[rep.best_iteration] <= np.nanmin(rep.val_loss) * (1 + 1e-9)
    assert len(seen) == len(rep.train_loss) and seen[-1][0] == len(rep.train_loss) - 1
    # val_rms is in SI: mean over outputs of (rms / y_std)^2 is the normalised validation MSE.
    y_std = model.y_std_.numpy()
    assert np.mean((np.array(rep.val_rms) / y_std) ** 2) == pytest.approx(
        rep.val_loss[rep.best_iteration], rel=1e-9)
    # The model maps raw inputs to raw outputs: its error on all the data is of the same size.
    rms_all = np.sqrt(np.mean((model.predict(X) - Y) ** 2, axis=0))
    np.testing.assert_allclose(rms_all, rep.val_rms, rtol=0.5)
    d = rep.to_dict()
    assert d["best_iteration"] == rep.best_iteration and len(d["mu"]) == len(rep.mu)


def test_normalisation_comes_from_the_subsampled_training_data(data) -> None:
    X, Y = data
    cfg = TrainingConfig(stride=7, val_fraction=0.0, hidden=(4,), lm=LmConfig(max_iter=1))
    model, rep = fit_compensator(X, Y, cfg, seed=0)
    np.testing.assert_allclose(model.x_mean_.numpy(), X[::7].mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(model.x_std_.numpy(), X[::7].std(axis=0), rtol=1e-12)
    np.testing.assert_allclose(model.y_std_.numpy(), Y[::7].std(axis=0), rtol=1e-12)
    assert rep.n_val == 0 and np.isnan(rep.val_loss).all()


def test_normalisation_leaves_the_validation_split_out(data) -> None:
    X, Y = data
    Xs, Ys = X[::7], Y[::7]
    # The validation rows get far-off values: any share of them in the statistics shows.
    train_idx, val_idx = split_samples(len(Xs), 0.3, 4)
    assert len(val_idx) == round(0.3 * len(Xs)) and len(train_idx) + len(val_idx) == len(Xs)
    Xs, Ys = Xs.copy(), Ys.copy()
    Xs[val_idx] += 100.0
    Ys[val_idx] *= 30.0
    Xl, Yl = np.repeat(Xs, 7, axis=0), np.repeat(Ys, 7, axis=0)   # stride 7 gives Xs back
    cfg = TrainingConfig(stride=7, val_fraction=0.3, hidden=(4,), lm=LmConfig(max_iter=1))
    model, rep = fit_compensator(Xl, Yl, cfg, seed=4)
    assert rep.n_val == len(val_idx)
    t = Xs[train_idx], Ys[train_idx]
    np.testing.assert_allclose(model.x_mean_.numpy(), t[0].mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(model.x_std_.numpy(), t[0].std(axis=0), rtol=1e-12)
    np.testing.assert_allclose(model.y_mean_.numpy(), t[1].mean(axis=0), rtol=1e-12,
                               atol=1e-12 * np.abs(t[1]).max())
    np.testing.assert_allclose(model.y_std_.numpy(), t[1].std(axis=0), rtol=1e-12)
    # Validation rows in the statistics would move the input means by 30 (0.3 * 100).
    assert np.all(np.abs(model.x_mean_.numpy() - Xs.mean(axis=0)) > 10.0)


def test_constant_input_is_recorded_not_divided_by_zero(data) -> None:
    X, Y = data
    X = X.copy()
    X[:, 1] = 0.3  # elevation held still
    model, rep = fit_compensator(X, Y, SMALL, seed=0)
    assert rep.constant_inputs == ("r_e",)
    assert model.x_std_[1] == 1.0 and np.isfinite(rep.train_loss).all()


def test_warm_start_with_a_prior_stays_near_the_previous_weights(data) -> None:
    X, Y = data
    base, _ = fit_compensator(X, Y, SMALL, seed=0)
    Y2 = Y * np.array([1.5, 0.7])  # a changed disturbance
    w_base = base.weights_.detach().numpy().copy()
    free, _ = fit_compensator(X, Y2, SMALL, seed=0, init=base)
    held, _ = fit_compensator(
        X, Y2, TrainingConfig(stride=10, hidden=(10, 10),
                              lm=LmConfig(max_iter=30, prior_weight=1e4)), seed=0, init=base)
    np.testing.assert_array_equal(free.x_mean_.numpy(), base.x_mean_.numpy())  # kept
    moved_free = np.linalg.norm(free.weights_.detach().numpy() - w_base)
    moved_held = np.linalg.norm(held.weights_.detach().numpy() - w_base)
    assert moved_held < 0.1 * moved_free
    np.testing.assert_array_equal(base.weights_.detach().numpy(), w_base)  # init untouched


@pytest.mark.parametrize("change, message", [
    ({"X": np.full((100, 6), np.nan)}, r"X has 600 non-finite values \(first at sample 0, column 0\)"),
    ({"Y": np.zeros((99, 2))}, "X has 100 samples, Y has 99"),
    ({"X": np.zeros(100)}, "X and Y must be 2-D"),
    ({"config": TrainingConfig(stride=10)}, "8 training samples after stride 10"),
])
def test_bad_data_is_refused(change, message) -> None:
    args = {"X": np.random.default_rng(0).normal(size=(100, 6)),
            "Y": np.random.default_rng(1).normal(size=(100, 2)), "config": TrainingConfig()}
    args.update(change)
    with pytest.raises(ValueError, match=message):
        fit_compensator(args["X"], args["Y"], args["config"], seed=0)


@pytest.mark.parametrize("kwargs, message", [
    ({"stride": 0}, "TrainingConfig.stride must be an integer >= 1"),
    ({"val_fraction": 0.9}, r"TrainingConfig.val_fraction must be in \[0, 0.5\]"),
    ({"hidden": (20, -1)}, "MlpLayout.hidden must be a tuple of positive integers"),
])
def test_config_validation(kwargs, message) -> None:
    with pytest.raises(ValueError, match=message):
        TrainingConfig(**kwargs)


def test_prior_without_init_is_refused(data) -> None:
    X, Y = data
    with pytest.raises(ValueError, match="prior_weight > 0 needs init"):
        fit_compensator(X, Y, TrainingConfig(lm=LmConfig(prior_weight=1.0)), seed=0)
