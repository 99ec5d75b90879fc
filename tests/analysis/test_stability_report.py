"""`gimbal analyze` end to end on the shipped tuning: files, the analysis.json layout, and its
numbers checked against closed forms and against each other."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from analysis.linear_loop import axis_plant, linear_adrc_loop
from codegen.params import NonphysicalInertiaWarning
from scenarios.cli import main

AXES = ("azimuth", "elevation")
FIGURES = ("eso_poles", "eso_bandwidth", "bode", "nyquist", "margins_gain", "margins_omega_o",
           "margins_omega_c", "eigenvalues")


@pytest.fixture(scope="module")
def analysis_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("analysis")
    # the comparison plant is Example 2's, whose inertia table is non-physical: said loudly
    with pytest.warns(NonphysicalInertiaWarning, match="example2_distorted"):
        code = main(["analyze", "--scenario", "example1", "--points", "2", "--out", str(out)])
    assert code == 0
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


def test_loop_numbers_are_consistent(analysis_dir):
    data = json.loads((analysis_dir / "analysis.json").read_text())
    for ax in AXES:
        by_mode = data["axes"][ax]["loop_by_mode"]
        assert data["axes"][ax]["loop"] == by_mode["continuous"]      # example1 is continuous
        for mode in ("continuous", "discrete"):
            lp = by_mode[mode]
            assert lp["stable"] and lp["failing"] == []
            lo, hi = lp["b_ratio_stable"]
            np.testing.assert_allclose([lo, hi], lp["gain_margins"], rtol=1e-6)
            assert lp["gain_margin_db"] == min(lp["gain_margins_db"])
            assert lp["gain_margins_db"][0] == pytest.approx(
                -20 * math.log10(lp["gain_margins"][0]), rel=1e-12)
            assert lp["delay_margin_s"] == pytest.approx(
                math.radians(lp["phase_margin_deg"]) / lp["crossover_rad_s"], rel=1e-9)
        assert by_mode["discrete"]["delay_steps"] == 1
        # sampling and the computation delay cost margin
        assert by_mode["discrete"]["gain_margins"][1] < by_mode["continuous"]["gain_margins"][1]
        assert by_mode["discrete"]["phase_margin_deg"] < by_mode["continuous"]["phase_margin_deg"]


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


def test_sweeps_are_in_the_json(analysis_dir):
    sw = json.loads((analysis_dir / "analysis.json").read_text())["sweeps"]
    gain = sw["b_ratio"]["continuous"]["azimuth"]
    ratio = np.array(gain["ratio"])
    stable = np.array(gain["stable"]) > 0.5
    lo, hi = json.loads((analysis_dir / "analysis.json").read_text())[
        "axes"]["azimuth"]["loop"]["b_ratio_stable"]
    np.testing.assert_array_equal(stable, (ratio > lo) & (ratio < hi))
    assert len(sw["omega_o"]["discrete"]["elevation"]["omega_o_rad_s"]) == 2


def test_unstable_loop_serialises_with_what_fails():
    res = linear_adrc_loop(100.0, 50.0, 1.0, axis_plant(), dt=1e-3, delay_steps=12)
    d = res.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["stable"] is False and d["b_ratio_stable"] is None
    assert any("unstable" in f for f in d["failing"])
