"""Tests of the scenario files, their loader and the runner's controller tables."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from adaptive.nn import MlpCompensator, save_compensator
from codegen.validation import ParameterError
from scenarios.runner import controller_table, run_scenario, setup_scenario
from scenarios.scenario import SCENARIO_DIR, discover, load_scenario

EXAMPLE1 = (SCENARIO_DIR / "example1.toml").read_text()


def test_discover_lists_the_shipped_scenarios():
    names = discover()
    assert {"example1", "example2"} <= set(names)
    assert names == sorted(names)


@pytest.mark.filterwarnings("ignore::codegen.params.NonphysicalInertiaWarning")  # example2
@pytest.mark.parametrize("name", discover())
def test_every_scenario_runs_briefly(name, tmp_path):
    sc = load_scenario(name)
    assert sc.name == name and sc.path == SCENARIO_DIR / f"{name}.toml"
    short = dataclasses.replace(sc, duration=0.2)
    nets = {}
    if sc.roles:                 # NN-ADRC roles: a seeded stand-in for their trained nets
        net = MlpCompensator(seed=0)
        save_compensator(tmp_path / "net.safetensors", net, {})
        nets = {r["weights"]: tmp_path / "net.safetensors" for r in sc.roles.values()}
        nets.update({r["switch"]["weights"]: tmp_path / "net.safetensors"
                     for r in sc.roles.values() if "switch" in r})
    runs = run_scenario(short, nets=nets)
    assert set(runs) == set(sc.controllers)
    for run in runs.values():
        assert run.result.status == "ok", run.result.message
        assert run.floor.status == "ok"
        assert run.result.t.shape == (200,)
        assert run.result.meta["timing"]["mode"] == sc.timing["mode"]
        assert run.result.meta["floor"] is False and run.floor.meta["floor"] is True
        for metric in ("mte_deg", "max_err_deg", "rms_err_deg", "floor_mte_deg"):
            for axis in ("azimuth", "elevation"):
                value = run.metrics[metric][axis]
                assert math.isfinite(value) and 0.0 <= value < 1.0, (metric, axis, value)
        for sig in run.result.signals.values():
            assert np.all(np.isfinite(sig))
        assert not run.result.events  # nobody touches an end stop tracking 5 deg


def write(tmp_path, text: str, name: str = "broken"):
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


def replaced(old: str, new: str) -> str:
    assert old in EXAMPLE1, old
    return EXAMPLE1.replace(old, new, 1)


@pytest.mark.parametrize(("text", "named"), [
    ("bogus_key = 3\n" + EXAMPLE1, "bogus_key"),
    (replaced("dt_s = 0.001\n", ""), "dt_s"),
    (replaced("[sensors]\nnoise_seed = 7", "[sensors]\nnoise_seed = 7\nnoise_std = 1.0"),
     "noise_std"),
    (replaced("disturbance_scale = [1.0, 1.0]", "disturbance_scale = [1.0, -2.0]"),
     "disturbance_scale"),
    (replaced("disturbance_scale = [1.0, 1.0]", "disturbance_scale = [1.0]"),
     "disturbance_scale"),
    (replaced("disturbance_scale = [1.0, 1.0]", 'disturbance_scale = ["x", 1.0]'),
     "disturbance_scale"),
    (replaced("duration_s = 10.0", "duration_s = -1.0"), "duration_s"),
    (replaced("noise_seed = 7", "noise_seed = -7"), "noise_seed"),
    (replaced("ideal = true", 'ideal = "yes"'), "ideal"),
    (replaced("dt_s = 0.001", "dt_s = 0.5"), r"timing\.dt_s = 0\.5 out of range \(0, 0\.1\] s"),
    (replaced("delay_steps = 1", "delay_steps = 1.7"), r"timing\.delay_steps = 1\.7"),
    (replaced("substeps = 0", 'substeps = "3"'), r"timing\.substeps = '3'"),
    (replaced("duration_s = 10.0", "duration_s = true"), "duration_s = True"),
    (replaced("duration_s = 10.0", "duration_s = 0.0206"), "not a whole number of steps"),
    (replaced("disturbance_scale = [1.0, 1.0]", "disturbance_scale = [true, 1.0]"),
     "disturbance_scale"),
    (replaced('mode = "continuous"', 'mode = "hybrid"'),
     r"broken\.toml: timing\.mode = 'hybrid'; allowed: \['continuous', 'discrete'\]"),
    (replaced("delay_steps = 1", "delay_steps = 101"),
     r"broken\.toml: timing\.delay_steps = 101 out of range \[0, 100\]"),
], ids=["unknown_top", "missing_dt", "unknown_sensor", "negative_scale", "short_scale",
        "string_scale", "negative_duration", "negative_seed", "string_ideal", "dt_range",
        "fractional_delay", "string_substeps", "bool_duration", "duration_not_multiple",
        "bool_scale", "mode", "delay_range"])
def test_loader_errors_name_file_and_field(tmp_path, text, named):
    path = write(tmp_path, text)
    with pytest.raises(ParameterError, match=named) as info:
        load_scenario(path)
    assert "broken.toml" in str(info.value)


def test_missing_timing_key_names_the_section(tmp_path):
    path = write(tmp_path, replaced("delay_steps = 1\n", ""))
    with pytest.raises(ParameterError, match=r"broken\.toml: missing field\(s\) \['timing\.delay_steps'\]"):
        load_scenario(path)


@pytest.mark.parametrize(("old", "new", "pattern"), [
    ("offset_deg = [0.0, 0.0]", "offset_deg = [0.0, 30.0]",
     r"broken\.toml: reference reaches 35 deg on elevation.*20 deg"),
    ("amplitude_deg = [5.0, 5.0]", "amplitude_deg = [50.0, 5.0]",
     r"broken\.toml: reference reaches 50 deg on azimuth.*45 deg"),
], ids=["reference_elevation", "reference_azimuth"])
def test_setup_errors_name_file_and_field(tmp_path, old, new, pattern):
    """Values the loader keeps as written and the setup checks (timing, reference vs FOR)."""
    sc = load_scenario(write(tmp_path, replaced(old, new)))
    with pytest.raises(ValueError, match=pattern):
        setup_scenario(dataclasses.replace(sc, duration=0.01))


def test_unknown_scenario_lists_the_shipped_ones():
    with pytest.raises(ParameterError, match="example1"):
        load_scenario("no_such_scenario")


def test_controller_table_applies_discrete_entries_only_in_discrete_mode():
    sc = load_scenario("example1")
    assert sc.timing["mode"] == "continuous"
    cont = controller_table("adrc", sc)
    disc = controller_table("adrc", sc.with_changes(timing={"mode": "discrete"}))
    assert cont["azimuth"]["h0"] == cont["elevation"]["h0"] == 0.0002
    assert disc["azimuth"]["h0"] == disc["elevation"]["h0"] == 0.001
    for axis in ("azimuth", "elevation"):  # everything else untouched
        assert {k: v for k, v in disc[axis].items() if k != "h0"} == {
            k: v for k, v in cont[axis].items() if k != "h0"}
    assert disc["feed_base_motion"] == cont["feed_base_motion"] is False
    # the scenario's own overrides come last, in either mode
    over = sc.with_changes(timing={"mode": "discrete"},
                           controller_overrides={"adrc": {"elevation": {"h0": 0.004}}})
    table = controller_table("adrc", over)
    assert table["elevation"]["h0"] == 0.004 and table["azimuth"]["h0"] == 0.001
    with pytest.raises(ParameterError, match="fuzzy_adrc"):
        controller_table("fuzzy_adrc", sc)
    # an assisted controller carries the ADRC it assists, as that one runs in this mode
    assisted = controller_table("ctm_adrc", over)
    assert assisted["adrc"] == table and assisted["dtau_gain"] == [0.5, 0.5]
    assert controller_table("ctm_adrc", sc)["dtau_gain"] == [1.0, 1.0]


def test_with_changes_rejects_unknown_sections():
    sc = load_scenario("example1")
    with pytest.raises(ValueError, match="no section 'timingg'"):
        sc.with_changes(timingg={"mode": "discrete"})
    assert sc.with_changes(timing={"mode": "discrete"}).timing["dt_s"] == 0.001
