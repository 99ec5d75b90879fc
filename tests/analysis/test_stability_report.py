"""`gimbal analyze` end to end on the shipped tuning: files, the analysis.json layout, and its
numbers checked against closed forms and against each other."""

from __future__ import annotations

import contextlib
import io
import json
import math

import ladrc_by_hand
import numpy as np
import pytest

from adaptive.adrc_blocks import AdrcGains
from analysis.linear_loop import axis_plant, linear_adrc_loop
from scenarios.cli import main

AXES = ("azimuth", "elevation")
FIGURES = ("eso_poles", "eso_bandwidth", "bode", "nyquist", "margins_gain", "margins_omega_o",
           "margins_omega_c", "eigenvalues")


@pytest.fixture(scope="module")
def analysis_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("analysis")
    # the comparison plant is Example 2's, whose inertia table is non-physical: said in one line
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = main(["analyze", "--scenario", "example1", "--points", "2", "--out", str(out)])
    assert code == 0
    notes = [line for line in err.getvalue().splitlines() if "INERTIA" in line]
    assert len(notes) == 1 and notes[0].startswith(
        "note: NON-PHYSICAL INERTIA on purpose in the shipped example2_distorted.toml"), notes
    return out


def test_writes_report_figures_and_strict_json(analysis_dir):
    for name in FIGURES:
        assert (analysis_dir / f"{name}.png").stat().st_size > 10_000, name
    text = (analysis_dir / "report.md").read_text()
    assert "quantiser is bypassed" in text
    for name in FIGURES:
        assert f"({name}.png)" in text
    data = json.loads((analysis_dir / "analysis.json").read_text())
    json.dumps(data, allow_nan=False)                        # no inf/nan: strict JSON
    assert set(data["axes"]) == set(AXES)
    for ax in AXES:
        assert {"poles", "bandwidth_rad_s"} <= set(data["axes"][ax]["eso"])
        assert {"gain_margin_db", "phase_margin_deg", "delay_margin_s", "ms",
                "b_ratio_stable"} <= set(data["axes"][ax]["loop"])
    assert {"spectral_radius", "eigenvalues"} <= set(data["closed_loop"])


def test_eso_numbers_are_the_tables_bandwidths(analysis_dir):
    data = json.loads((analysis_dir / "analysis.json").read_text())
    for ax, wo in (("azimuth", 50.0), ("elevation", 100.0)):    # controllers.toml omega_o
        eso = data["axes"][ax]["eso"]
        poles = np.array([complex(*p) for p in eso["poles"]])
        np.testing.assert_allclose(poles, -wo, rtol=3e-5)
        assert eso["bandwidth_rad_s"] == pytest.approx(wo, rel=1e-12)
        np.testing.assert_allclose(eso["char_poly"], [1, 3 * wo, 3 * wo**2, wo**3], rtol=1e-12)
        # the bandwidth-form table is Gao's reference design in the fal linear zone
        np.testing.assert_allclose(eso["reference_design"]["gains"], eso["gains"], rtol=1e-12)
        # forward Euler at 1 ms: poles 1 - omega_o dt
        disc = np.array([complex(*p) for p in eso["discrete"]["poles"]])
        np.testing.assert_allclose(disc, 1 - wo * 1e-3, atol=1e-5)
        # u -> z3 = -b0 wo^3 / (s + wo)^3
        assert eso["tf_bandwidth_rad_s"]["u->z3"] == pytest.approx(
            wo * math.sqrt(2 ** (1 / 3) - 1), rel=1e-8)


def _linear_gains(d):
    """The fal-ESO table in its linear zone: ``(l1, l2, l3), kp, kd, b0`` (Eqs. 4-6)."""
    g = AdrcGains(**d)
    eso = (g.beta01, g.beta02 * g.delta ** (g.alpha1 - 1), g.beta03 * g.delta ** (g.alpha2 - 1))
    return eso, g.k1, g.k2, g.b0


def _current_bandwidths():
    from scenarios import load_scenario
    from scenarios.runner import setup_scenario

    return [m.current_bandwidth for m in setup_scenario(load_scenario("example1")).plant
            .hardware.motors]


def test_loop_numbers_are_the_hand_written_loops(analysis_dir):
    """Each axis's continuous margins against the closed form of the LADRC loop
    (ladrc_by_hand: phase and gain crossovers found on C_y P itself), and the discrete ones
    by the sampled loop written out by hand: at each end of the reported b/b0 interval its
    largest pole is on the unit circle."""
    data = json.loads((analysis_dir / "analysis.json").read_text())
    for ax, wi in zip(AXES, _current_bandwidths(), strict=True):
        by_mode = data["axes"][ax]["loop_by_mode"]
        assert data["axes"][ax]["loop"] == by_mode["continuous"]      # example1 is continuous
        cont = by_mode["continuous"]
        eso, kp, kd, b0 = _linear_gains(data["axes"][ax]["gains"]["continuous"])
        hand = ladrc_by_hand.margins(ladrc_by_hand.continuous_loop(eso, kp, kd, b0, wi))
        assert cont["stable"] and cont["failing"] == []
        np.testing.assert_allclose(cont["gain_margins"], [hand["lower"], hand["upper"]],
                                   rtol=1e-7)
        np.testing.assert_allclose(cont["b_ratio_stable"], [hand["lower"], hand["upper"]],
                                   rtol=1e-7)
        assert cont["gain_margin_db"] == pytest.approx(
            min(-20 * math.log10(hand["lower"]), 20 * math.log10(hand["upper"])), rel=1e-7)
        assert cont["gain_margin_db"] > 6.0
        assert cont["phase_margin_deg"] == pytest.approx(hand["pm"], abs=1e-6)
        assert cont["crossover_rad_s"] == pytest.approx(hand["wgc"], rel=1e-8)
        assert cont["ms"] == pytest.approx(hand["ms"], rel=1e-6)
        disc = by_mode["discrete"]
        assert disc["stable"] and disc["delay_steps"] == 1 and disc["dt_s"] == pytest.approx(1e-3)
        eso, kp, kd, b0 = _linear_gains(data["axes"][ax]["gains"]["discrete"])
        for b in disc["b_ratio_stable"]:
            loop = ladrc_by_hand.SampledLoop(eso, kp, kd, b0, b, wi, 1e-3, 1)
            assert np.abs(np.linalg.eigvals(loop.matrix())).max() == pytest.approx(1.0,
                                                                                  abs=1e-7)
        np.testing.assert_allclose(disc["gain_margins"], disc["b_ratio_stable"], rtol=1e-5)
        # sampling and the computation delay cost margin
        assert disc["gain_margins"][1] < cont["gain_margins"][1]
        assert disc["phase_margin_deg"] < cont["phase_margin_deg"] - 0.3


def test_closed_loop_numbers(analysis_dir):
    cl = json.loads((analysis_dir / "analysis.json").read_text())["closed_loop"]
    ev = np.array([complex(*p) for p in cl["eigenvalues"]])
    assert cl["spectral_radius"] == pytest.approx(np.abs(ev).max(), rel=1e-12)
    assert 0.9 < cl["spectral_radius"] < 1.0
    assert cl["operating_point"].startswith("example1 plant, continuous, q = (0, 0) deg")
    points = cl["operating_points"]
    assert len(points) == 2 * 2 * 3 * 2              # plants x modes x angles x bases
    assert all(p["stable"] and p["fixed_point_residual"] < 1e-10 for p in points)
    assert cl["worst_spectral_radius"] == max(p["spectral_radius"] for p in points)
    for mode in ("continuous", "discrete"):
        assert cl["without_eq7"][mode]["max_distance_to_prediction"] < 3e-3
    # with each axis's own damping and stiffness in item 2's plant the prediction holds at
    # every point; on b/s^2 alone it misses the slow modes that Eq. 7's friction sets
    for p in points:
        assert p["max_distance_to_prediction_with_mechanics"] < 3e-3, p["label"]
        assert p["max_distance_to_prediction"] > 0.02, p["label"]
        assert len(p["predicted"]) == len(p["eigenvalues"])
    ref = points[0]
    np.testing.assert_allclose(ref["damping_1_s"], [0.1 / 0.006, 0.075 / 0.003], rtol=2e-4)


def test_sweep_numbers_are_the_hand_written_loops(analysis_dir):
    """The b/b0 sweep: stable exactly inside the interval, its phase margin and Ms at each
    factor k those of k C_y P (closed form; the sweep reads a 1000-point grid, 1.9 % apart:
    Ms within 1 %, the phase margin within 0.05 deg); the omega_o sweep (the tuning's omega_o
    times 1/4 and 4, --points 2) against the closed form of Gao's LADRC at those bandwidths."""
    data = json.loads((analysis_dir / "analysis.json").read_text())
    sw = data["sweeps"]
    wi = _current_bandwidths()[0]
    gain = sw["b_ratio"]["continuous"]["azimuth"]
    ratio = np.array(gain["ratio"])
    lo, hi = data["axes"]["azimuth"]["loop"]["b_ratio_stable"]
    np.testing.assert_array_equal(np.array(gain["stable"]) > 0.5, (ratio > lo) & (ratio < hi))
    eso, kp, kd, b0 = _linear_gains(data["axes"]["azimuth"]["gains"]["continuous"])
    picks = [0, 40, 60, 80, 100]                              # k = 0.1, 0.46, 1, 2.15, 4.6
    for n in picks:
        hand = ladrc_by_hand.margins(ladrc_by_hand.continuous_loop(eso, kp, kd, b0, wi,
                                                                   ratio[n]))
        assert gain["ms"][n] == pytest.approx(hand["ms"], rel=1e-2), ratio[n]
        assert gain["phase_margin_deg"][n] == pytest.approx(hand["pm"], abs=0.05), ratio[n]
    assert gain["ms"][100] > 2 * gain["ms"][60]
    om = sw["omega_o"]["continuous"]["azimuth"]
    wo_table = 50.0                                                 # controllers.toml
    np.testing.assert_allclose(om["omega_o_rad_s"], [wo_table / 4, wo_table * 4], rtol=1e-9)
    (wc,) = om["omega_c_rad_s"]
    assert wc == pytest.approx(math.sqrt(kp), rel=1e-12)
    for j, wo in enumerate(om["omega_o_rad_s"]):
        hand = ladrc_by_hand.margins(ladrc_by_hand.continuous_loop(
            (3 * wo, 3 * wo**2, wo**3), wc**2, 2 * wc, b0, wi))
        gm_db = min(-20 * math.log10(hand["lower"]), 20 * math.log10(hand["upper"]))
        assert om["gain_margin_db"][0][j] == pytest.approx(gm_db, rel=1e-7)
        assert om["b_ratio_low"][0][j] == pytest.approx(hand["lower"], rel=1e-7)
        assert om["b_ratio_high"][0][j] == pytest.approx(hand["upper"], rel=1e-7)
        assert om["phase_margin_deg"][0][j] == pytest.approx(hand["pm"], abs=1e-6)
        assert om["ms"][0][j] == pytest.approx(hand["ms"], rel=1e-6)


def test_unstable_loop_serialises_with_what_fails():
    res = linear_adrc_loop(100.0, 50.0, 1.0, axis_plant(), dt=1e-3, delay_steps=12)
    d = res.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["stable"] is False and d["b_ratio_stable"] is None
    assert any("unstable" in f for f in d["failing"])
