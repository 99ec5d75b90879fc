"""Tests of analysis.plots: figure structure and plotted data equal to the input in degrees."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.figure import Figure

from adaptive.results import AXES, SimResult
from analysis.plots import plot_error, plot_torques, plot_tracking

N = 400


@pytest.fixture(autouse=True)
def _no_show_no_leaks(monkeypatch):
    """plt.show must never be called, and every test closes the figures it made."""
    def _show(*args, **kwargs):
        raise AssertionError("library code called plt.show()")

    monkeypatch.setattr(plt, "show", _show)
    before = set(plt.get_fignums())
    yield
    leaked = set(plt.get_fignums()) - before
    for num in leaked:
        plt.close(num)
    assert not leaked, f"figures left open: {sorted(leaked)}"


def make_result(rng: np.random.Generator, *, contact: np.ndarray | None = None,
                scale: float = 1.0) -> SimResult:
    t = np.arange(N) * 1e-3
    ref = np.column_stack([np.deg2rad(5.0) * np.sin(2 * np.pi * t),
                           np.deg2rad(3.0) * np.cos(2 * np.pi * t)])
    q = ref - scale * np.deg2rad(0.1) * rng.standard_normal((N, 2))
    signals = {"ref": ref, "q": q, "qd": np.zeros((N, 2)),
               "tau_motor": rng.standard_normal((N, 2)),
               "tau_dist": 0.1 * rng.standard_normal((N, 2)),
               "tau_stop": np.zeros((N, 2)),
               "contact": np.zeros((N, 2)) if contact is None else contact}
    return SimResult(t=t, signals=signals, meta={"controller": "adrc"})


@pytest.fixture
def runs(rng) -> dict[str, SimResult]:
    return {"adrc": make_result(rng), "nn_adrc": make_result(rng, scale=0.2)}


def test_plot_tracking_both_axes(runs):
    fig = plot_tracking(runs)
    assert isinstance(fig, Figure)
    assert len(fig.axes) == 2
    for col, ax in enumerate(fig.axes):
        assert len(ax.lines) == 3  # one shared reference, then one line per controller
        ref = runs["adrc"].signals["ref"][:, col]
        np.testing.assert_allclose(ax.lines[0].get_ydata(), np.rad2deg(ref), rtol=1e-14)
        for k, (name, res) in enumerate(runs.items(), start=1):
            np.testing.assert_allclose(ax.lines[k].get_xdata(), res.t)
            np.testing.assert_allclose(ax.lines[k].get_ydata(),
                                       np.rad2deg(res.signals["q"][:, col]), rtol=1e-14)
            assert ax.lines[k].get_label() == name
        assert "[deg]" in ax.get_ylabel() and AXES[col] in ax.get_ylabel()
        legend = ax.get_legend()
        assert legend is not None
        assert {t.get_text() for t in legend.get_texts()} == {"reference", "adrc", "nn_adrc"}
    assert fig.axes[-1].get_xlabel() == "time [s]"
    plt.close(fig)
    assert fig.number not in plt.get_fignums()


def test_plot_tracking_one_axis_and_given_ax(runs):
    fig = plot_tracking(runs, axis="elevation")
    assert len(fig.axes) == 1
    np.testing.assert_allclose(fig.axes[0].lines[2].get_ydata(),
                               np.rad2deg(runs["nn_adrc"].signals["q"][:, 1]))
    plt.close(fig)
    fig2, ax = plt.subplots()
    out = plot_tracking(runs, axis="azimuth", ax=ax)
    assert out is fig2 and len(ax.lines) == 3
    np.testing.assert_allclose(ax.lines[1].get_ydata(),
                               np.rad2deg(runs["adrc"].signals["q"][:, 0]))
    plt.close(fig2)


def test_plot_tracking_single_result_and_distinct_references(rng):
    one = make_result(rng)
    fig = plot_tracking(one, axis="azimuth")
    assert [ln.get_label() for ln in fig.axes[0].lines] == ["reference", "adrc"]
    plt.close(fig)
    other = make_result(rng)
    other.signals["ref"] = 2 * other.signals["ref"]
    fig = plot_tracking({"a": one, "b": other}, axis="azimuth")
    labels = [ln.get_label() for ln in fig.axes[0].lines]
    assert labels == ["reference", "reference (b)", "a", "b"]
    plt.close(fig)


def test_plot_error_data_in_degrees(runs):
    fig = plot_error(runs)
    assert len(fig.axes) == 2
    for col, ax in enumerate(fig.axes):
        assert len(ax.lines) == len(runs)
        for k, res in enumerate(runs.values()):
            expected = np.rad2deg(res.signals["ref"][:, col] - res.signals["q"][:, col])
            np.testing.assert_allclose(ax.lines[k].get_ydata(), expected, rtol=1e-12,
                                       atol=1e-15)
        assert "error [deg]" in ax.get_ylabel()
    plt.close(fig)
    fig = plot_error(runs, axis="azimuth")
    assert len(fig.axes) == 1
    plt.close(fig)


def test_contacts_are_marked(rng):
    contact = np.zeros((N, 2))
    contact[100:150, 0] = 1.0
    contact[300:, 0] = 1.0
    res = make_result(rng, contact=contact)
    fig = plot_tracking({"adrc": res})
    az, el = fig.axes
    assert len(az.lines) == 2  # markers do not add lines
    assert len(az.collections) == 1 and len(el.collections) == 0
    offsets = np.asarray(az.collections[0].get_offsets())
    np.testing.assert_allclose(offsets[:, 0], res.t[[100, 300]])
    np.testing.assert_allclose(offsets[:, 1], np.rad2deg(res.signals["q"][[100, 300], 0]))
    assert "end-stop contact" in [t.get_text() for t in az.get_legend().get_texts()]
    plt.close(fig)

    # Without a contact channel, end_stop events are used.
    del res.signals["contact"]
    res.events = [{"kind": "end_stop", "axis": "elevation", "t": 0.2}]
    fig = plot_error({"adrc": res})
    assert len(fig.axes[0].collections) == 0 and len(fig.axes[1].collections) == 1
    np.testing.assert_allclose(np.asarray(fig.axes[1].collections[0].get_offsets())[:, 0],
                               [0.2])
    plt.close(fig)


def test_plot_torques(rng):
    contact = np.zeros((N, 2))
    contact[50:60, 1] = 1.0
    contact[390:, 1] = 1.0
    res = make_result(rng, contact=contact)
    fig = plot_torques(res)
    assert len(fig.axes) == 2
    for col, ax in enumerate(fig.axes):
        assert [ln.get_label() for ln in ax.lines] == ["motor", "disturbance", "end stop"]
        for k, name in enumerate(("tau_motor", "tau_dist", "tau_stop")):
            np.testing.assert_array_equal(ax.lines[k].get_ydata(), res.signals[name][:, col])
        assert "[N m]" in ax.get_ylabel()
    assert len(fig.axes[0].patches) == 0 and len(fig.axes[1].patches) == 2
    plt.close(fig)


@pytest.mark.parametrize("call, exc, match", [
    (lambda r: plot_tracking(r, axis="roll"), ValueError, "axis must be one of"),
    (lambda r: plot_error(r, ax=plt.gca()), ValueError, "needs 2 Axes"),
    (lambda r: plot_tracking([r]), TypeError, "mapping of controller"),
    (lambda r: plot_torques({"a": r}), TypeError, "must be a SimResult"),
])
def test_bad_arguments(rng, call, exc, match):
    res = make_result(rng)
    before = set(plt.get_fignums())
    with pytest.raises(exc, match=match):
        call(res)
    for num in set(plt.get_fignums()) - before:  # the plt.gca() case made one
        plt.close(num)


def test_figures_name_scenario_mode_and_controller_and_the_error_plot_shows_mte(runs):
    for res in runs.values():
        res.meta.update(scenario="example9", timing={"mode": "discrete"})
    fig = plot_tracking(runs)
    assert fig.get_suptitle() == f"tracking | example9 | discrete timing | {', '.join(runs)}"
    plt.close(fig)
    metrics = {name: {"mte_deg": {"azimuth": 0.1 + k, "elevation": 0.2 + k},
                      "floor_mte_deg": {"azimuth": 0.01, "elevation": 0.02}}
               for k, name in enumerate(runs)}
    fig = plot_error(runs, metrics=metrics)
    assert fig.get_suptitle().startswith("tracking error | example9 | discrete timing")
    for col, ax in enumerate(fig.axes):
        axis = ("azimuth", "elevation")[col]
        levels = [line.get_ydata()[0] for line in ax.lines[len(runs):]]
        expected = [s * m[key][axis] for m in metrics.values()
                    for key in ("mte_deg", "floor_mte_deg") for s in (1, -1)]
        np.testing.assert_allclose(levels, expected, rtol=0, atol=1e-15)
        labels = ax.get_legend_handles_labels()[1]
        name = next(iter(runs))
        assert f"{name} MTE {metrics[name]['mte_deg'][axis]:.4f} deg" in labels
    plt.close(fig)
    with pytest.raises(ValueError, match="metrics has no entry"):
        plot_error(runs, metrics={})
