"""Inputs that used to pass without a word: each is now refused or warned about, naming the
option, field or file, and what a user should expect instead."""

from __future__ import annotations

import dataclasses
import json
import logging
import warnings

import numpy as np
import pytest

from codegen.params import NonphysicalInertiaWarning
from codegen.validation import ParameterError
from scenarios.adaptation import adaptation_block, make_schedule, never_acted
from scenarios.cli import main
from scenarios.runner import (
    _check_base_feed,
    _trained_feed,
    make_controller,
    setup_scenario,
)
from scenarios.scenario import SCENARIO_DIR, load_scenario
from scenarios.train_job import learning_summary


# -- a run too short for a comparison ---------------------------------------------------------
def test_learning_summary_numbers_and_an_axis_without_a_baseline():
    metrics = {"adrc": {"mte_deg": {"azimuth": 0.2, "elevation": 0.0},
                        "floor_mte_deg": {"azimuth": 0.05, "elevation": 0.0}},
               "ctm_adrc": {"mte_deg": {"azimuth": 0.1, "elevation": 0.0},
                            "floor_mte_deg": {"azimuth": 0.04, "elevation": 0.0}}}
    block = learning_summary(metrics)
    assert block["ceiling_pct"]["azimuth"] == pytest.approx(75.0, rel=1e-12)
    assert block["decrease_pct"]["ctm_adrc"]["azimuth"] == pytest.approx(50.0, rel=1e-12)
    assert block["ceiling_reached"]["ctm_adrc"]["azimuth"] == pytest.approx(2 / 3, rel=1e-12)
    assert block["decrease_pct"]["adrc"]["azimuth"] == 0.0
    assert block["ceiling_pct"]["elevation"] is None
    assert block["decrease_pct"]["ctm_adrc"]["elevation"] is None
    assert block["ceiling_reached"]["ctm_adrc"]["elevation"] is None
    assert block["undefined_axes"] == ["elevation"]
    assert "undefined_axes" not in learning_summary(
        {"adrc": {**metrics["adrc"], "mte_deg": {"azimuth": 0.2, "elevation": 0.1},
                  "floor_mte_deg": {"azimuth": 0.05, "elevation": 0.02}}})


def test_one_step_run_has_no_percentages_instead_of_a_crash(tmp_path, capsys):
    out = tmp_path / "one"
    assert main(["run", "example1", "--controllers", "adrc,ctm_adrc", "--duration", "0.001",
                 "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "ceiling (ADRC - floor) / ADRC: az n/a, el n/a" in printed
    assert ("no percentages on azimuth, elevation: ADRC's MTE is 0 there (the run is too "
            "short for a comparison)") in printed
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["ceiling_pct"] == {"azimuth": None, "elevation": None}
    assert metrics["controllers"]["adrc"]["mte_deg"] == {"azimuth": 0.0, "elevation": 0.0}


# -- --weights that nothing loads -------------------------------------------------------------
@pytest.mark.parametrize(("scenario", "controllers", "message"), [
    ("example1", "adrc", "--weights /no/such.safetensors: no controller of this run loads it "
                         "(controllers adrc); only nn_adrc takes --weights"),
    ("example2", "adrc,nn_adrc_old",
     "--weights /no/such.safetensors: no controller of this run loads it (controllers adrc, "
     "nn_adrc_old); only nn_adrc takes --weights, and roles (nn_adrc_old) load the nets "
     "example2.toml's [learning] table names"),
])
def test_weights_that_no_controller_loads_are_refused(tmp_path, capsys, scenario, controllers,
                                                     message):
    out = tmp_path / "out"
    assert main(["run", scenario, "--controllers", controllers, "--weights",
                 "/no/such.safetensors", "--duration", "0.1", "--out", str(out)]) == 2
    assert capsys.readouterr().err.strip() == f"gimbal run: error: {message}"
    assert not out.exists()


# -- online updates the run ends before ---------------------------------------------------------
def test_accepted_updates_past_the_end_never_acted():
    meta = {"timing": {"dt_s": 0.001},
            "online": {"updates": 4, "accepted": 3},
            "online_updates": [
                {"status": "accepted", "t_active_s": 2.0},       # acts in the run
                {"status": "accepted", "t_active_s": 2.999},     # the last step acts
                {"status": "accepted", "t_active_s": 3.0},       # at the end: never
                {"status": "rejected", "t_active_s": None},
            ]}
    assert [r["t_active_s"] for r in never_acted(meta, 3.0)] == [3.0]
    assert [r["t_active_s"] for r in never_acted(meta, 2.0)] == [2.0, 2.999, 3.0]
    scenario = load_scenario("example2_switch")
    block = adaptation_block(dataclasses.replace(scenario, duration=3.0),
                             _Bins(), meta)
    assert block["online"]["accepted_never_acted"] == 1
    assert block["online"]["accepted"] == 3               # the trainer's own count is kept


class _Bins:
    """An AdaptationMetrics stand-in: the summary of nothing."""

    def summary(self, *args):
        return {}


# -- switches beyond the run ---------------------------------------------------------------------
def test_a_switch_beyond_the_run_is_warned_about_and_its_tables_not_loaded(caplog):
    sc = load_scenario("example2_switch").with_duration(2.0, "--duration")
    with caplog.at_level(logging.WARNING, logger="scenarios.runner"), \
            warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        setup = setup_scenario(sc)
        loop = setup.loop(make_controller("adrc", setup))
        assert make_schedule("adrc", loop, setup, floor=False) is None
    assert ("example2_switch.toml: switch.t_s = 3 s lies beyond the run's 2 s: it never "
            "happens in this run") in caplog.text
    assert not [w for w in seen if issubclass(w.category, NonphysicalInertiaWarning)]
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="scenarios.runner"):   # at the last step:
        setup = setup_scenario(load_scenario("example2_switch").with_duration(3.0, "--duration"))
        loop = setup.loop(make_controller("adrc", setup))
        assert make_schedule("adrc", loop, setup, floor=False) is None  # never applied either
    assert "switch.t_s = 3 s lies beyond the run's 3 s" in caplog.text
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="scenarios.runner"):
        setup_scenario(load_scenario("example2_switch").with_duration(3.001, "--duration"))
    assert "lies beyond" not in caplog.text


def test_a_roles_weight_switch_beyond_the_run_is_named(caplog):
    with caplog.at_level(logging.WARNING, logger="scenarios.runner"), warnings.catch_warnings():
        warnings.simplefilter("ignore", NonphysicalInertiaWarning)
        setup_scenario(load_scenario("example2").with_duration(2.5, "--duration"))
    assert ("example2.toml: learning.nn_adrc_offline.switch.t_s = 3 s lies beyond the run's "
            "2.5 s") in caplog.text


# -- nets trained with another base feed -------------------------------------------------------
def test_a_net_trained_with_the_base_fed_warns_on_a_loop_without_it(caplog):
    setup = setup_scenario(load_scenario("example1").with_duration(0.1, "--duration"))
    ctrl = make_controller("nn_adrc", setup, untrained=True)
    assert ctrl.config.feed_base_motion is False
    assert _trained_feed({"feed_base_motion": True}) is True
    assert _trained_feed({"scenario": "training_imu"}) is True      # older files: by name
    assert _trained_feed({"scenario": "training"}) is False
    assert _trained_feed({"scenario": "someone_elses"}) is None
    with caplog.at_level(logging.WARNING, logger="scenarios.runner"):
        _check_base_feed({"scenario": "training"}, ctrl, SCENARIO_DIR / "w.safetensors",
                         setup.scenario)
        _check_base_feed({"scenario": "x"}, ctrl, SCENARIO_DIR / "w.safetensors",
                         setup.scenario)
    assert caplog.text == ""
    with caplog.at_level(logging.WARNING, logger="scenarios.runner"):
        _check_base_feed({"scenario": "training_imu", "feed_base_motion": True}, ctrl,
                         SCENARIO_DIR / "w.safetensors", setup.scenario)
    assert ("w.safetensors: the net was trained with the base motion fed to the CTM (an IMU) "
            "(training scenario training_imu) but runs without the base motion fed to the CTM "
            "on example1.toml") in caplog.text
    imu = setup_scenario(load_scenario("example1_imu").with_duration(0.1, "--duration"))
    fed = make_controller("nn_adrc", imu, untrained=True)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="scenarios.runner"):
        _check_base_feed({"feed_base_motion": False, "scenario": "training"}, fed,
                         SCENARIO_DIR / "w.safetensors", imu.scenario)
    assert "trained without the base motion fed to the CTM" in caplog.text
    assert "but runs with the base motion fed to the CTM (an IMU) on example1_imu" in caplog.text


# -- files that are not weights -------------------------------------------------------------------
@pytest.mark.parametrize(("write", "what"), [
    (lambda p: __import__("torch").save({"W1": __import__("torch").zeros(3)}, p),
     "a zip archive: a PyTorch .pt/.pth or a NumPy .npz file"),
    (lambda p: np.savez(p, W1=np.zeros(3)), "a zip archive: a PyTorch .pt/.pth or a NumPy "
                                            ".npz file"),
    (lambda fh: np.save(fh, np.zeros(3)), "a NumPy .npy file"),
    (lambda fh: __import__("pickle").dump({"W1": 0.0}, fh), "a Python pickle: a PyTorch file"),
])
def test_other_formats_given_as_weights_say_what_they_are(tmp_path, write, what):
    from adaptive.nn import WeightsFileError, load_compensator

    path = tmp_path / "net.bin"
    with path.open("wb") as fh:
        write(fh)
    with pytest.raises(WeightsFileError) as err:
        load_compensator(path)
    assert str(err.value) == (f"{path}: not a safetensors file (got {what}?); weights files "
                              "are written by `gimbal train` (save_compensator)")
    path.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{\"a\": 1")      # cut safetensors
    with pytest.raises(WeightsFileError, match="not a readable safetensors file"):
        load_compensator(path)


# -- a weights plan that names no training scenario ------------------------------------------------
@pytest.mark.parametrize(("ref", "kind"), [("example1", "a scenario, but not a training "
                                                        "scenario"),
                                           ("trainin", "unknown")])
def test_a_role_naming_no_training_scenario_fails_when_the_file_loads(tmp_path, ref, kind):
    text = (SCENARIO_DIR / "example2_switch.toml").read_text()
    old = '[learning.nn_adrc_old]\ncontroller = "nn_adrc"\nweights = "training"'
    assert old in text
    path = tmp_path / "user.toml"
    path.write_text(text.replace(old, old.replace('"training"', f'"{ref}"')))
    with pytest.raises(ParameterError) as err:
        load_scenario(path)
    assert str(err.value) == (
        f"user.toml: learning.nn_adrc_old.weights = '{ref}' ({kind}): name a shipped training "
        "scenario ['training', 'training_example2', 'training_example2_imu', 'training_imu'] or a "
        ".safetensors file")


# -- Example 2's non-physical inertia: one line, once, when used -----------------------------------
def test_the_shipped_nonphysical_table_is_one_note_when_used_once_per_process(tmp_path, capsys):
    argv = ["--duration", "0.1", "--quiet", "--controllers", "adrc"]
    assert main(["run", "example2_switch", *argv, "--out", str(tmp_path / "a")]) == 0
    assert "INERTIA" not in capsys.readouterr().err           # Example 2's plant never ran
    assert main(["run", "example2", *argv, "--out", str(tmp_path / "b")]) == 0
    assert main(["run", "example2", *argv, "--out", str(tmp_path / "c")]) == 0
    err = capsys.readouterr().err.splitlines()
    notes = [line for line in err if "INERTIA" in line]
    assert len(notes) == 1, err
    assert notes[0].startswith("note: NON-PHYSICAL INERTIA on purpose in the shipped "
                               "example2_distorted.toml (allow_nonphysical_inertia = true): "
                               "paper.toml + example2_distorted.toml: azimuth.inertia = ")
    assert not [line for line in err if "inertia = {" in line or "Warning" in line]


def test_a_users_nonphysical_table_is_one_warning_naming_its_line(tmp_path, capsys):
    table = tmp_path / "mine.toml"
    table.write_text('description = "mine"\nallow_nonphysical_inertia = true\n\n'
                     '[azimuth]\ninertia = { xy = 0.02 }\n')
    text = (SCENARIO_DIR / "example1.toml").read_text().replace(
        "params_overrides = []", f'params_overrides = ["{table}"]', 1)
    scenario = tmp_path / "user.toml"
    scenario.write_text(text)
    assert main(["run", str(scenario), "--duration", "0.1", "--quiet",
                 "--out", str(tmp_path / "out")]) == 0
    err = [line for line in capsys.readouterr().err.splitlines() if "INERTIA" in line]
    assert err == [line for line in err if line.startswith(
        f"warning: {table}:5: NON-PHYSICAL INERTIA accepted because "
        "allow_nonphysical_inertia = true: ")] and len(err) == 1
