"""Bad input a user gives the ``gimbal`` command, class by class: each error names its source
(the option, or the scenario file and field), comes before any simulation, and leaves no
empty output folder behind."""

from __future__ import annotations

import tempfile

import pytest

from codegen.validation import ParameterError
from scenarios.cli import build_parser, main
from scenarios.scenario import MAX_DURATION_S, SCENARIO_DIR, load_scenario

EXAMPLE1 = (SCENARIO_DIR / "example1.toml").read_text()


def scenario_file(tmp_path, old: str, new: str):
    assert old in EXAMPLE1, old
    path = tmp_path / "user.toml"
    path.write_text(EXAMPLE1.replace(old, new, 1))
    return path


def error_of(capsys, argv: list[str]) -> str:
    """Run the command, expect exit code 2, return the one-line error."""
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err
    return err


# -- every command-line override is validated like the field it replaces, named as the option --
@pytest.mark.parametrize(("args", "message"), [
    (["--duration", "0"], "--duration = 0.0 out of range (0, inf) s"),
    (["--duration", "-1"], "--duration = -1.0 out of range (0, inf) s"),
    (["--duration", "nan"], "--duration = nan must be finite"),
    (["--duration", "inf"], "--duration = inf must be finite"),
    (["--duration", "1e9"], "--duration = 1000000000.0 out of range (0, 3600] s: a longer run "
                            "needs the limit raised explicitly (gimbal run --max-duration"),
    (["--duration", "5000", "--max-duration", "4000"], "--duration = 5000.0 out of range (0, "
                                                         "4000] s"),
    (["--duration", "0.0005"], "--duration = 0.0005 is not a whole number of steps of "
                               "timing.dt_s = 0.001"),
    (["--max-duration", "0"], "--max-duration = 0.0 out of range (0, inf) s"),
    (["--csv-every", "0"], "--csv-every = 0 out of range [1, 1e+06]"),
    (["--mte-window", "-1"], "--mte-window = -1.0 out of range (0, inf) s"),
    (["--max-memory-gb", "nan"], "--max-memory-gb = nan must be finite"),
    (["--max-disk-gb", "0"], "--max-disk-gb = 0.0 out of range (0, inf) GB"),
    (["--controllers", "adrcc"], "--controllers = 'adrcc'; allowed: ['adrc'"),
    (["--controllers", ","], "--controllers ',': no controller named"),
])
def test_run_options_are_checked_and_named(tmp_path, capsys, args, message):
    out = tmp_path / "out"
    err = error_of(capsys, ["run", "example1", "--out", str(out), *args])
    assert err.startswith("gimbal run: error: ") and message in err, err
    assert not out.exists()


@pytest.mark.parametrize(("args", "message"), [
    (["--duration", "0"], "--duration = 0.0 out of range (0, inf) s"),
    (["--duration", "0.0005"], "--duration = 0.0005 is not a whole number of steps"),
    (["--stride", "0"], "--stride = 0 out of range [1, 1e+06]"),
    (["--max-iter", "-5"], "--max-iter = -5 out of range [1, 100000]"),
    (["--seed", "-1"], "--seed = -1 out of range [0, inf)"),
])
def test_train_options_are_checked_and_named(tmp_path, capsys, args, message):
    out = tmp_path / "train"
    err = error_of(capsys, ["train", "--out", str(out), *args])
    assert err.startswith("gimbal train: error: ") and message in err, err
    assert not out.exists()


def test_fit_options_are_checked_and_named(tmp_path, capsys):
    log = tmp_path / "log.csv"
    log.write_text("t_s\n")
    err = error_of(capsys, ["fit-disturbance", str(log), "--ridge", "-1"])
    assert "--ridge = -1.0 out of range [0, inf)" in err
    err = error_of(capsys, ["fit-disturbance", str(log), "--out", str(tmp_path)])
    assert f"--out {tmp_path}: is a folder, not a file" in err


def test_analyze_options_are_checked_and_named(tmp_path, capsys):
    err = error_of(capsys, ["analyze", "--points", "1", "--out", str(tmp_path / "a")])
    assert err == "gimbal analyze: error: --points = 1 out of range [2, 1000]"
    blocker = tmp_path / "file"
    blocker.write_text("")
    err = error_of(capsys, ["analyze", "--out", str(blocker)])
    assert err == f"gimbal analyze: error: --out {blocker}: is a file, not a folder"


def test_run_length_bound_is_raised_only_explicitly(tmp_path):
    long = scenario_file(tmp_path, "duration_s = 10.0", "duration_s = 7200.0")
    with pytest.raises(ParameterError, match=r"user\.toml: duration_s = 7200\.0 out of range "
                                             r"\(0, 3600\] s: a longer run needs the limit"):
        load_scenario(long)
    assert load_scenario(long, max_duration=7200.0).duration == 7200.0
    sc = load_scenario("example1")
    assert sc.with_duration(5000.0, "--duration", max_duration=7200.0).duration == 5000.0
    with pytest.raises(ParameterError, match="--duration = 5000.0 out of range"):
        sc.with_duration(5000.0, "--duration")
    assert MAX_DURATION_S == 3600.0


# -- output and cache folders: checked before any simulation, never a traceback ---------------
def test_out_that_is_a_file_or_lies_below_one(tmp_path, capsys):
    blocker = tmp_path / "results"
    blocker.write_text("not a folder")
    err = error_of(capsys, ["run", "example1", "--out", str(blocker)])
    assert err == f"gimbal run: error: --out {blocker}: is a file, not a folder"
    err = error_of(capsys, ["run", "example1", "--out", str(blocker / "ex1")])
    assert err == (f"gimbal run: error: --out {blocker / 'ex1'}: lies below {blocker}, a file, "
                   "not a folder")
    err = error_of(capsys, ["regenerate", "--out", str(blocker / "model")])
    assert err.startswith(f"gimbal regenerate: error: --out {blocker / 'model'}: lies below")


def test_out_that_cannot_be_written(tmp_path, capsys, monkeypatch):
    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(tempfile, "TemporaryFile", refuse)
    out = tmp_path / "a" / "b"
    err = error_of(capsys, ["run", "example1", "--out", str(out)])
    assert err == f"gimbal run: error: --out {out}: cannot write there (Permission denied)"
    assert not (tmp_path / "a").exists()  # the folders it made for the check are gone again


def test_cache_folder_that_is_a_file(tmp_path, capsys, monkeypatch):
    blocker = tmp_path / "cache"
    blocker.write_text("")
    monkeypatch.setenv("GIMBAL_CACHE_DIR", str(blocker))
    err = error_of(capsys, ["run", "example1", "--out", str(tmp_path / "out")])
    assert f"cache folder ($GIMBAL_CACHE_DIR) {blocker}: is a file, not a folder" in err
    assert not (tmp_path / "out").exists()


def test_failed_run_leaves_no_empty_folder(tmp_path, capsys):
    # the flight log is looked for when the inputs are set up, after the folder was made
    text = EXAMPLE1.replace('kind = "synthetic"\nseed = 1\nintensity = 1.0',
                            'kind = "flight_csv"\npath = "missing.csv"\nstart_s = 0.0\n'
                            'max_gap_s = 0.1')
    path = tmp_path / "flight.toml"
    path.write_text(text)
    out = tmp_path / "runs" / "flight"
    err = error_of(capsys, ["run", str(path), "--duration", "0.1", "--out", str(out)])
    assert "flight.toml: base_motion.path = 'missing.csv': no such file" in err
    assert not (tmp_path / "runs").exists()


# -- every error names its source ------------------------------------------------------------
@pytest.mark.parametrize(("old", "new", "message"), [
    ('params = "paper"\nparams_overrides', 'params = "papr"\nparams_overrides',
     "user.toml: plant.params = 'papr': no parameter table 'papr': not a file and not one of "
     "the shipped tables ['example2_distorted', 'paper']"),
    ("params_overrides = []", 'params_overrides = ["paper", "distorted"]',
     "user.toml: plant.params_overrides[1] = 'distorted': no parameter table"),
    ('hardware = "paper_hardware"', 'hardware = "hardware.toml"',
     "user.toml: plant.hardware = 'hardware.toml': no hardware table 'hardware.toml'"),
    ('[nominal]\nparams = "paper"', '[nominal]\nparams = 3',
     "user.toml: nominal.params = 3: a parameter table is a name"),
    ('controllers = ["adrc"]', 'controllers = ["adrc", "nn_adrcc"]',
     "user.toml: controllers[1] = 'nn_adrcc'; allowed: ['adrc'"),
    ("[sensors]", "[controller_overrides.adrcc]\nfeed_base_motion = true\n\n[sensors]",
     "user.toml: controller_overrides.adrcc = 'adrcc'; allowed: ['adrc'"),
])
def test_scenario_references_name_the_file_and_field(tmp_path, old, new, message):
    with pytest.raises(ParameterError) as err:
        load_scenario(scenario_file(tmp_path, old, new))
    assert message in str(err.value)


@pytest.mark.parametrize(("override", "message"), [
    ("[controller_overrides.adrc.azimuth]\nh0 = 0.0001\n",
     "controllers.toml [adrc] + [adrc_discrete] + user.toml [controller_overrides.adrc]: ADRC "
     "azimuth: h0 = 0.0001 s is below the sampling step dt = 0.001 s"),
    ("[controller_overrides.adrc.elevation]\nomega_o = -1.0\n",
     "controllers.toml [adrc] + [adrc_discrete] + user.toml [controller_overrides.adrc]"
     ".elevation.omega_o = -1.0 out of range (0, inf)"),
])
def test_controller_errors_name_the_tables_they_come_from(tmp_path, override, message):
    from scenarios.runner import make_controller, setup_scenario

    path = scenario_file(tmp_path, "[sensors]", override + "\n[sensors]")
    sc = load_scenario(path).with_changes(timing={"mode": "discrete"})
    with pytest.raises(ParameterError) as err:
        make_controller("adrc", setup_scenario(sc.with_duration(0.01, "test")))
    assert str(err.value).startswith(message), str(err.value)


def test_regenerate_on_an_overrides_table_says_what_it_is(capsys):
    err = error_of(capsys, ["regenerate", "--table", "example2_distorted"])
    assert err.startswith("gimbal regenerate: error: example2_distorted.toml is an overrides "
                          "table, not a full parameter table")
    assert 'load_params("paper", overrides="example2_distorted")' in err
    assert 'params_overrides = ["example2_distorted"]' in err


# -- small things ------------------------------------------------------------------------------
@pytest.mark.parametrize("argv", [["-v", "list"], ["list", "-v"], ["run", "example1", "-v"],
                                  ["run", "example1", "--verbose"]])
def test_verbose_flag_before_or_after_the_subcommand(argv):
    assert build_parser().parse_args(argv).verbose is True
    quiet = [a for a in argv if a not in ("-v", "--verbose")]
    assert build_parser().parse_args(quiet).verbose is False


def test_csv_columns_carry_units():
    from adaptive.results import csv_header

    header = csv_header(["ref", "qd", "qdd", "tau_cmd", "current", "contact", "nn_out"])
    assert header == ["t_s", "ref_azimuth_rad", "ref_elevation_rad", "qd_azimuth_rad_s",
                      "qd_elevation_rad_s", "qdd_azimuth_rad_s2", "qdd_elevation_rad_s2",
                      "tau_cmd_azimuth_Nm", "tau_cmd_elevation_Nm", "current_azimuth_A",
                      "current_elevation_A", "contact_azimuth", "contact_elevation",
                      "nn_out_azimuth", "nn_out_elevation"]


def test_setup_checks_a_duration_set_around_the_loader():
    """dataclasses.replace bypasses the loader; the setup still refuses what no run can be."""
    import dataclasses

    from scenarios.runner import setup_scenario

    sc = dataclasses.replace(load_scenario("example1"), duration=-2.0)
    with pytest.raises(ParameterError, match=r"example1\.toml: duration_s = -2\.0 out of range"):
        setup_scenario(sc)
