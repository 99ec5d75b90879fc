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
        return run_scenario(sc)["adrc"]


def test_example1_matches_the_paper_baseline(example1):
    m = example1.metrics
    assert m["status"] == "ok"
    assert example1.result.t.shape == (10_000,)
    assert m["mte_deg"]["azimuth"] == pytest.approx(0.09, rel=0.20)
    # the structure-and-timing floor leaves room for a disturbance compensator
    assert m["floor_mte_deg"]["azimuth"] <= 0.02
    assert m["floor_mte_deg"]["elevation"] <= 0.02
    for axis in AXES:
        assert m["floor_mte_deg"][axis] < 0.5 * m["mte_deg"][axis]
        assert m["end_stop_contacts"][axis] == 0


def test_example2_matches_the_paper_baseline(example2):
    m = example2.metrics
    assert m["status"] == "ok"
    assert m["mte_deg"]["azimuth"] == pytest.approx(0.16, rel=0.25)


def test_example2_is_harder_than_example1(example1, example2):
    for axis in AXES:
        assert example2.metrics["mte_deg"][axis] > example1.metrics["mte_deg"][axis]
