"""The paper-baseline calibration: classical ADRC on the full 10 s Examples 1 and 2.

The Eq. 7 coefficients (adaptive/tables/paper_hardware.toml) and the ADRC gains
(adaptive/tables/controllers.toml) are calibrated so that the legacy ADRC reproduces the
paper's baseline azimuth MTE: 0.09 deg in Example 1 and 0.16 deg in Example 2 (continuous
timing, as the paper's Simulink model).
"""

from __future__ import annotations

import warnings

import pytest

from codegen.params import NonphysicalInertiaWarning
from scenarios.runner import run_scenario
from scenarios.scenario import load_scenario

AXES = ("azimuth", "elevation")


@pytest.fixture(scope="module")
def example1():
    sc = load_scenario("example1")
    assert sc.duration == 10.0 and sc.timing["mode"] == "continuous"
    return run_scenario(sc)["adrc"]


@pytest.fixture(scope="module")
def example2():
    sc = load_scenario("example2")
    assert sc.duration == 10.0 and sc.timing["mode"] == "continuous"
    with warnings.catch_warnings():  # Example 2's distorted Jxy = 0.02 is non-physical
        warnings.simplefilter("ignore", NonphysicalInertiaWarning)
        return run_scenario(sc, ["adrc"])["adrc"]


def test_example1_matches_the_paper_baseline(example1):
    m = example1.metrics
    assert m["status"] == "ok"
    assert example1.result.t.shape == (10_000,)
    # the paper prints 0.09 deg: [0.085, 0.095]. Holding the reference over the RK4 step
    # instead of interpolating it gives 0.099 deg (and a 0.026 deg floor), so both bounds bite.
    assert m["mte_deg"]["azimuth"] == pytest.approx(0.09, abs=0.005)
    # the structure-and-timing floor leaves room for a disturbance compensator; both axes have
    # the same TD and WSEF gains and the same reference, so the same floor
    for axis in AXES:
        assert m["floor_mte_deg"][axis] <= 0.02
        assert m["floor_mte_deg"][axis] < 0.5 * m["mte_deg"][axis]
        assert m["end_stop_contacts"][axis] == 0
    assert m["floor_mte_deg"]["elevation"] == pytest.approx(m["floor_mte_deg"]["azimuth"],
                                                            rel=0.01)
    # the elevation ESO is twice as fast (100 against 50 rad/s): it leaves less of its
    # disturbance unrejected
    assert m["floor_mte_deg"]["elevation"] < m["mte_deg"]["elevation"] < m["mte_deg"]["azimuth"]


def test_example2_matches_the_paper_baseline(example2):
    m = example2.metrics
    assert m["status"] == "ok"
    # the paper prints 0.16 deg; the held-reference mistake above gives 0.176 deg
    assert m["mte_deg"]["azimuth"] == pytest.approx(0.16, abs=0.01)
    for axis in AXES:
        assert m["floor_mte_deg"][axis] <= 0.02
        assert m["end_stop_contacts"][axis] == 0
    assert m["floor_mte_deg"]["elevation"] < m["mte_deg"]["elevation"] < m["mte_deg"]["azimuth"]


def test_disturbance_error_scales_with_each_axis_disturbance_factor(example1, example2):
    """Example 2 scales the joint disturbance by 2 (azimuth) and 3 (elevation). The error
    above the floor is the unrejected disturbance, linear in it: it grows by the same factor
    per axis (the distorted plant adds about 1 %). Swapped or shared scales fail this, and so
    does a held reference (elevation ratio 3.25)."""
    for axis, factor in zip(AXES, (2.0, 3.0), strict=True):
        excess = [run.metrics["mte_deg"][axis] - run.metrics["floor_mte_deg"][axis]
                  for run in (example1, example2)]
        assert excess[1] / excess[0] == pytest.approx(factor, rel=0.04), axis


def test_example2_is_harder_than_example1(example1, example2):
    for axis in AXES:
        assert example2.metrics["mte_deg"][axis] > example1.metrics["mte_deg"][axis]
