"""Campaign files, draws, how a draw enters the run, the results table, summary and resume
(serial, in-process; the distributed runs are in test_campaign_dask.py)."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
import textwrap
import zlib
from pathlib import Path

import h5py
import numpy as np
import pytest
from campaign_fixtures import SMALL, write_campaign  # the shared small campaign

from codegen.validation import ParameterError
from scenarios.campaign import load_campaign
from scenarios.campaign_exec import run_campaign
from scenarios.campaign_report import write_report
from scenarios.campaign_results import RESULTS_FILE, ResultsTable, read_results, summarize
from scenarios.campaign_runs import prepare_run, run_one
from scenarios.scenario import load_scenario


def test_draws_follow_the_documented_generators(small, tmp_path):
    """Each distribution draws from default_rng([seed, run id, crc32(name)]), the module
    docstring's contract, derived here independently of Variable.draw."""
    def rng(i, name):
        return np.random.default_rng([11, i, zlib.crc32(name.encode())])

    for i in range(8):
        d = small.draw(i)
        assert d["Gm_z_mm"] == rng(i, "Gm_z_mm").uniform(-2.0, 2.0)
        assert d["eq7_az"] == pytest.approx(math.exp(rng(i, "eq7_az").uniform(
            math.log(0.5), math.log(2.0))), rel=1e-15)
        assert d["flight_seed"] == rng(i, "flight_seed").integers(0, 1000, endpoint=True)
        assert d["Ja_zz"] == [1.0, 1.01, 0.9][rng(i, "Ja_zz").integers(3)]
        g = rng(i, "m_m")
        first = next(x for x in (g.normal(1.0, 0.05) for _ in range(100)) if 0.9 <= x <= 1.1)
        assert d["m_m"] == first
    # the grid: run i takes point i mod 2
    assert [small.draw(i)["omega_o"] for i in range(4)] == [50.0, 80.0, 50.0, 80.0]
    # two variables of the same distribution draw from their own streams
    twin = load_campaign(write_campaign(tmp_path, SMALL + textwrap.dedent("""
        [vary.Gm_x_mm]
        target = "params.r_Gm.x"
        how = "offset"
        distribution = "uniform"
        low = -2.0
        high = 2.0
        """), "twin"))
    assert all(twin.draw(i)["Gm_x_mm"] != twin.draw(i)["Gm_z_mm"] for i in range(8))
    # adding a variable leaves the other draws unchanged; another seed changes them
    assert all({k: v for k, v in twin.draw(i).items() if k != "Gm_x_mm"} == small.draw(i)
               for i in range(8))
    other = load_campaign(write_campaign(tmp_path, SMALL.replace("seed = 11", "seed = 12"),
                                         "other"))
    assert other.draw(3)["m_m"] != small.draw(3)["m_m"]
    assert other.digest != small.digest != twin.digest
    # the run count and the description do not change the hash (resume with --runs)
    more = load_campaign(write_campaign(tmp_path, SMALL.replace("runs = 8", "runs = 16")
                                        .replace("test campaign", "renamed"), "more"))
    assert more.digest == small.digest


def test_truncated_normal_and_loguniform_distributions(tmp_path):
    text = SMALL.replace("std = 0.05", "std = 1.0")
    c = load_campaign(write_campaign(tmp_path, text))
    m = np.array([c.draw(i)["m_m"] for i in range(400)])
    assert m.min() >= 0.9 and m.max() <= 1.1
    # normal(1, 1) truncated to [0.9, 1.1] is close to uniform there: mean 1, std 0.2/sqrt(12)
    assert abs(m.mean() - 1.0) < 0.01 and abs(m.std() - 0.2 / math.sqrt(12)) < 0.01
    z = np.log(np.array([c.draw(i)["eq7_az"] for i in range(400)]))
    assert abs(z.mean()) < 0.08 and abs(z.std() - 2 * math.log(2) / math.sqrt(12)) < 0.04


def test_a_draw_enters_the_plant_scenario_and_controller(small):
    values = dict(small.draw(0), Gm_z_mm=1.5, m_m=1.04, eq7_az=0.7, flight_seed=5,
                  omega_o=80.0, Ja_zz=1.0)
    setup, ctrls = prepare_run(small, values)
    ref = load_scenario("example1")
    from scenarios.runner import setup_scenario

    nominal = setup_scenario(ref)
    p, p0 = setup.plant.params, nominal.plant.params
    assert p.r_Gm[2] == pytest.approx(p0.r_Gm[2] + 1.5e-3, abs=1e-15)     # mm on the file side
    assert p.m_m == pytest.approx(1.04 * 1.138, rel=1e-15)
    assert p.m_a == p0.m_a and setup.nominal.m_m == p0.m_m                  # CTM keeps nominal
    assert setup.plant.hardware.disturbance.scale[0] == pytest.approx(0.7)
    assert setup.plant.hardware.disturbance.scale[1] == 1.0
    assert setup.scenario.base_motion["seed"] == 5
    assert setup.n == 500
    gains = ctrls["adrc"].gains
    assert gains[0].beta01 == pytest.approx(3 * 80.0) and gains[1].beta01 == pytest.approx(240.0)
    assert gains[0].k1 == pytest.approx(100.0**2)                            # omega_c untouched


def test_serial_campaign_records_every_run_once(small, serial):
    out, outcome = serial
    res = read_results(out / RESULTS_FILE)
    assert sorted(outcome.ran) == list(range(8)) and outcome.skipped == []
    assert list(res.run_id) == list(range(8))
    for i in range(8):
        bad = small.draw(i)["Ja_zz"] == 0.9
        assert res.status[i] == ("error" if bad else "ok"), res.message[i]
        assert res.metrics["adrc"]["status"][i] == res.status[i]
        mte = res.metrics["adrc"]["mte_deg"][i]
        if bad:
            assert "triangle inequality" in res.message[i] and np.isnan(mte).all()
        else:       # the row's MTE is the mean |ref - q| of the run's own signals
            from scenarios.campaign_runs import cached_loop
            from scenarios.runner import simulate

            setup, ctrls = prepare_run(small, small.draw(i))
            run = simulate(cached_loop(setup, ctrls["adrc"]), setup,
                           p_ctrl=ctrls["adrc"].params())
            by_hand = np.rad2deg(np.abs(run.signals["ref"] - run.signals["q"])).mean(axis=0)
            np.testing.assert_allclose(mte, by_hand, rtol=1e-9)
            assert np.all(mte > 1e-4)           # a real tracking error, not a zero row
        assert res.values["m_m"][i] == small.draw(i)["m_m"]


def test_rerunning_one_id_reproduces_its_row(small, serial):
    res = read_results(serial[0] / RESULTS_FILE)
    ok = [i for i in range(8) if res.status[i] == "ok"]
    i = ok[-1]
    record = run_one(small, i)
    assert record.status == "ok"
    for m in ("mte_deg", "max_err_deg", "rms_err_deg", "peak_torque_Nm"):
        assert record.controllers["adrc"][m] == list(res.metrics["adrc"][m][i]), m


def test_summary_matches_the_table(small, serial):
    out, outcome = serial
    summary = write_report(small, out, outcome.ids)
    res = read_results(out / RESULTS_FILE)
    ok = np.array([s == "ok" for s in res.status])    # the figures: test_campaign_tables
    assert summary["completed"] == ok.sum() and summary["errors"] == 8 - ok.sum()
    assert {f["run_id"] for f in summary["failed"]} == set(np.flatnonzero(~ok))
    assert summary["missing"] == []
    assert json.loads((out / "summary.json").read_text()) == summary
    for fig in summary["figures"]:
        assert (out / fig).stat().st_size > 1000


def test_report_is_drawn_again_only_when_its_rows_changed(small, serial, tmp_path,
                                                         monkeypatch):
    import shutil

    import scenarios.figures

    out, outcome = serial
    shutil.copy(out / RESULTS_FILE, tmp_path / RESULTS_FILE)
    saved: list[str] = []
    save_all = scenarios.figures.save_all
    monkeypatch.setattr(scenarios.figures, "save_all", lambda figures, dpi: (
        saved.extend(p.name for _, p in figures), save_all(figures, dpi)))
    first = write_report(small, tmp_path, outcome.ids)
    drawn = len(saved)
    assert drawn == len(first["figures"]) >= 3
    assert write_report(small, tmp_path, outcome.ids) == first and len(saved) == drawn
    # other rows (a subset of the runs) are another report
    fewer = write_report(small, tmp_path, outcome.ids[:5])
    assert len(saved) == 2 * drawn and fewer["runs"] == 5
    assert fewer["report_digest"] != first["report_digest"]
    write_report(small, tmp_path, outcome.ids)
    assert len(saved) == 3 * drawn
    # a changed value in the table: drawn again, with the new number in the summary
    ok = read_results(tmp_path / RESULTS_FILE).status.index("ok")
    with h5py.File(tmp_path / RESULTS_FILE, "r+") as f:
        rows = f["rows"][:]
        rows["adrc/mte_deg"][rows["run_id"] == ok] = [5.0, 5.0]
        f["rows"][...] = rows
    changed = write_report(small, tmp_path, outcome.ids)
    assert len(saved) == 4 * drawn
    assert changed["controllers"]["adrc"]["mte_deg"]["azimuth"]["max"] == 5.0
    # a figure removed by hand is drawn again
    (tmp_path / changed["figures"][0]).unlink()
    write_report(small, tmp_path, outcome.ids)
    assert len(saved) == 5 * drawn and (tmp_path / changed["figures"][0]).is_file()


def test_report_figures_saved_by_a_forked_child_are_the_same_files(small, serial, tmp_path):
    import shutil
    import threading

    out, outcome = serial
    for where in ("split", "here"):
        (tmp_path / where).mkdir()
        shutil.copy(out / RESULTS_FILE, tmp_path / where / RESULTS_FILE)
    # split between two processes in a process of one thread (pytest's may run others)
    code = ("import json, sys, threading\n"
            "from pathlib import Path\n"
            "from scenarios.campaign import load_campaign\n"
            "from scenarios.campaign_report import write_report\n"
            "assert threading.active_count() == 1\n"
            "write_report(load_campaign(sys.argv[1]), Path(sys.argv[2]), json.loads(sys.argv[3]))")
    root = Path(__file__).resolve().parents[2]
    subprocess.run([sys.executable, "-c", code, str(small.path), str(tmp_path / "split"),
                    json.dumps(outcome.ids)], cwd=root, check=True,
                   env=dict(os.environ, PYTHONPATH=str(root)))
    split = json.loads((tmp_path / "split" / "summary.json").read_text())
    stop = threading.Event()
    other = threading.Thread(target=stop.wait)   # another thread: save_all does not fork
    other.start()
    try:
        here = write_report(small, tmp_path / "here", outcome.ids)
    finally:
        stop.set()
        other.join()
    assert split == here and len(split["figures"]) >= 3
    for name in split["figures"]:
        assert ((tmp_path / "split" / name).read_bytes()
                == (tmp_path / "here" / name).read_bytes()), name


def test_resume_after_interruption_runs_only_the_rest(small, serial, tmp_path):
    out = tmp_path / "resumed"
    out.mkdir()
    calls = []

    def interrupt(state):
        calls.append(state.done)
        if state.done >= 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_campaign(small, out, workers=0, batch_size=3, progress=interrupt)
    first = read_results(out / RESULTS_FILE)
    assert list(first.run_id) == [0, 1, 2]          # the interrupted table opens, 1 task kept
    errors = [i for i in range(3) if first.status[i] == "error"]
    assert errors and len(errors) < 3
    outcome = run_campaign(small, out, workers=0, batch_size=3)
    # the ok rows are kept, the error rows are retried with the rest
    assert outcome.skipped == [i for i in range(3) if i not in errors]
    assert sorted(outcome.ran) == [*errors, 3, 4, 5, 6, 7]
    a, b = read_results(out / RESULTS_FILE), read_results(serial[0] / RESULTS_FILE)
    assert list(a.run_id) == list(range(8)) and a.status == b.status
    np.testing.assert_array_equal(a.metrics["adrc"]["mte_deg"], b.metrics["adrc"]["mte_deg"])
    # only the error rows left: they are retried, unless kept
    assert sorted(run_campaign(small, out, workers=0).ran) == [
        i for i in range(8) if b.status[i] == "error"]
    assert run_campaign(small, out, workers=0, retry_errors=False).ran == []


def test_a_table_of_another_campaign_is_refused(small, serial, tmp_path):
    other = load_campaign(write_campaign(tmp_path, SMALL.replace("seed = 11", "seed = 3")))
    with pytest.raises(ParameterError, match="holds results of another campaign"):
        ResultsTable(serial[0] / RESULTS_FILE, other)
    with h5py.File(serial[0] / RESULTS_FILE, "r") as f:
        assert f.attrs["campaign_hash"] == small.digest


def test_summary_of_requested_ids_reports_missing(small, serial):
    """Ids 2..11 requested, 2..7 in the table: shares over the 10 requested runs."""
    res = read_results(serial[0] / RESULTS_FILE)
    ids = list(range(2, 12))
    s = summarize(small, res, ids)
    assert s["missing"] == [8, 9, 10, 11] and s["runs"] == 10
    ok = [i for i in range(2, 8) if res.status[i] == "ok"]
    assert s["completed"] == len(ok) and s["errors"] == 6 - len(ok) and len(ok) >= 2
    mte = res.metrics["adrc"]["mte_deg"]
    for j, axis in enumerate(("azimuth", "elevation")):
        a = s["controllers"]["adrc"]["mte_deg"][axis]
        within = sum(mte[i, j] <= 0.2 for i in ok)
        assert within >= 1
        assert a["share_within_tolerance"] == pytest.approx(within / 10, abs=1e-12)
        assert a["max"] == max(mte[i, j] for i in ok)
    both = sum(bool((mte[i] <= 0.2).all()) for i in ok)
    assert s["controllers"]["adrc"]["share_within_tolerance_both"] == pytest.approx(both / 10)
    assert {f["run_id"] for f in s["failed"]} == set(range(2, 8)) - set(ok)
    # tolerances that every run meets on azimuth and only the best run on elevation
    tol = (max(mte[i, 0] for i in ok), min(mte[i, 1] for i in ok))
    s = summarize(dataclasses.replace(small, tolerance_deg=tol), res, ids)
    c = s["controllers"]["adrc"]
    assert c["mte_deg"]["azimuth"]["share_within_tolerance"] == pytest.approx(len(ok) / 10)
    assert c["mte_deg"]["elevation"]["share_within_tolerance"] == pytest.approx(1 / 10)
    assert c["share_within_tolerance_both"] == pytest.approx(1 / 10)


def test_shipped_campaigns_load():
    rob, sweep = load_campaign("robustness"), load_campaign("gain_sweep")
    assert rob.runs == 200 and rob.grid_size == 1 and rob.controllers == ("adrc",)
    assert sweep.grid_size == 60 and sweep.runs == 60
    assert set(sweep.scenarios) == {"example1", "example2"}
    assert {sweep.draw(i)["scenario"] for i in range(60)} == {"example1", "example2"}


@pytest.mark.parametrize(("old", "new", "message"), [
    ("runs = 8", "runs = 7", "small.toml: runs = 7 must be a multiple of the grid's 2 points"),
    ("runs = 8", "runs = 0", "small.toml: runs = 0 out of range"),
    ("seed = 11", "seed = -1", "small.toml: seed = -1 out of range"),
    ("tolerance_deg = [0.2, 0.2]", "tolerance_deg = [0.2]", "small.toml: tolerance_deg must be a list of 2"),
    ('scenario = "example1"', 'scenario = "nope"', "small.toml: scenario: no scenario 'nope'"),
    ('controllers = ["adrc"]', 'controllers = ["pid"]', "small.toml: controllers[0] = 'pid'"),
    ("duration_s = 0.5", "duration_s = 0.0003", "small.toml: duration_s = 0.0003 is not a whole number"),
    ('target = "params.m_m"', 'target = "params.m_x"', "small.toml: vary.m_m.target = 'params.m_x': no such quantity"),
    ('target = "params.m_m"', 'target = "model.m_m"', "vary.m_m.target = 'model.m_m': unknown target kind 'model'"),
    ('target = "params.m_m"', 'target = "plant.m_m"', "vary.m_m.target = 'plant.m_m': no such quantity in scenario 'example1'"),
    ('target = "base_motion.seed"', 'target = "base_motion.seeds"', "vary.flight_seed.target = 'base_motion.seeds': no such quantity"),
    ('"controller.adrc.azimuth.omega_o"', '"controller.adrc.azimuth.beta01"', "vary.omega_o.target = 'controller.adrc.azimuth.beta01': no such quantity"),
    ('how = "factor"\ndistribution = "normal"', 'how = "times"\ndistribution = "normal"', "small.toml: vary.m_m.how = 'times'; allowed"),
    ('distribution = "normal"', 'distribution = "gauss"', "small.toml: vary.m_m.distribution = 'gauss'; allowed"),
    ("std = 0.05", "std = 0.0", "small.toml: vary.m_m.std = 0.0 out of range (0, inf)"),
    ("std = 0.05", "sigma = 0.05", "small.toml: unknown field(s) ['vary.m_m.sigma']"),
    ("low = 0.9\n", "low = 1.2\n", "small.toml: vary.m_m.low = 1.2 out of range (-inf, 1]"),
    ("low = 0.5\nhigh = 2.0", "low = 0.0\nhigh = 2.0", "small.toml: vary.eq7_az.low = 0.0 out of range (0, inf)"),
    ("grid = [50.0, 80.0]", "grid = [50.0, 50.0]", "small.toml: vary.omega_o.grid = [50.0, 50.0] repeats a value"),
    ("grid = [50.0, 80.0]", "grid = []", "small.toml: vary.omega_o.grid = [] must be a non-empty list"),
    ("low = 0\nhigh = 1000", "low = 0\nhigh = 1000.5", "small.toml: vary.flight_seed.high = 1000.5 must be a whole number"),
    ('target = "scale.azimuth"', 'target = "params.m_m"', "vary.eq7_az.target 'params.m_m' is already set by vary.m_m"),
    ('target = "scale.azimuth"', 'target = "motor.azimuth.k_t"', "vary.eq7_az.target = ['motor.azimuth.k_t']: shapes the compiled loop"),
    ('target = "scale.azimuth"', 'target = "timing.dt_s"', "vary.eq7_az.target = ['timing.dt_s']: shapes the compiled loop"),
    ('target = "scale.azimuth"', 'target = "duration"', "vary.eq7_az.target = ['duration']: shapes the compiled loop"),
    ('target = "scale.azimuth"', 'target = "reference.kind"', "vary.eq7_az.target = 'reference.kind': no such quantity"),
    ('target = "scale.azimuth"', 'target = "reference.amplitude_deg.roll"', "vary.eq7_az.target = 'reference.amplitude_deg.roll': no such quantity"),
    ('target = "scale.azimuth"', 'target = "timing.dt"', "vary.eq7_az.target = 'timing.dt': no such quantity"),
    ('target = "base_motion.seed"', 'target = "base_motion.kind"', "vary.flight_seed.target = 'base_motion.kind': no such quantity"),
    ('target = "base_motion.seed"', 'target = "timing.substeps"', "vary.flight_seed.target = ['timing.substeps']: shapes the compiled loop"),
    ('target = "base_motion.seed"', 'target = ["base_motion.seed", "plant.hardware"]', "vary.flight_seed.target = ['base_motion.seed', 'plant.hardware']: mixes names and numbers"),
    ("grid = [50.0, 80.0]", "grid = [50.0, 80.0]\n[vary.dt]\ntarget = \"timing.dt_s\"\nhow = \"value\"\ngrid = [0.001, 0.0015]", "small.toml: vary.dt.grid[1]: example1's duration_s = 0.5 is not a whole number of steps of timing.dt_s = 0.0015"),
    ("grid = [50.0, 80.0]", "grid = [50.0, 80.0]\n[vary.dt]\ntarget = \"timing.dt_s\"\nhow = \"value\"\ngrid = [0.001, -1.0]", "small.toml: vary.dt.grid[1] (timing.dt_s): timing.dt_s = -1.0 out of range"),
    ("grid = [50.0, 80.0]", "grid = [50.0, 80.0]\n[vary.mode]\ntarget = \"timing.mode\"\nhow = \"value\"\ngrid = [\"continuous\", \"sampled\"]", "small.toml: vary.mode.grid[1] = 'sampled'; allowed"),
    ("grid = [50.0, 80.0]", "grid = [50.0, 80.0]\n[vary.T]\ntarget = \"duration\"\nhow = \"value\"\ngrid = [0.5, 0.0005]", "small.toml: vary.T.grid[1] = 0.0005 is not a whole number of steps"),
    ("grid = [50.0, 80.0]", "grid = [50.0, 80.0]\n[vary.hw]\ntarget = \"plant.hardware\"\nhow = \"value\"\ngrid = [\"paper_hardware\", \"nope\"]", "small.toml: vary.hw.grid[1] = 'nope': no hardware table 'nope'"),
    ("grid = [50.0, 80.0]", "grid = [50.0, 80.0]\n[vary.hw]\ntarget = \"plant.hardware\"\nhow = \"factor\"\ngrid = [\"paper_hardware\"]", "small.toml: vary.hw: ['plant.hardware'] take names: a grid or choice, with how = \"value\""),
    ('how = "value"\ndistribution = "integers"', 'how = "factor"\ndistribution = "integers"', "vary.flight_seed: ['base_motion.seed'] take how = \"value\" and whole numbers"),
    ('how = "factor"\ndistribution = "normal"', 'how = "factor"\nweights = 3\ndistribution = "normal"', "small.toml: unknown field(s) ['vary.m_m.weights']"),
])
def test_bad_campaign_fields_are_refused_naming_file_and_field(tmp_path, old, new, message):
    assert old in SMALL, old
    with pytest.raises(ParameterError) as err:
        load_campaign(write_campaign(tmp_path, SMALL.replace(old, new, 1)))
    assert message in str(err.value), str(err.value)


def test_missing_and_unknown_top_level_fields(tmp_path):
    with pytest.raises(ParameterError, match=r"small.toml: missing field\(s\) \['seed'\]"):
        load_campaign(write_campaign(tmp_path, SMALL.replace("seed = 11\n", "")))
    with pytest.raises(ParameterError, match=r"unknown field\(s\) \['workers'\]"):
        load_campaign(write_campaign(tmp_path, "workers = 2\n" + SMALL))
    with pytest.raises(ParameterError, match="no campaign 'nope'"):
        load_campaign("nope")


@pytest.mark.parametrize(("args", "message"), [
    (["--workers", "-1"], "--workers = -1 out of range [0, 1024]"),
    (["--runs", "0"], "--runs = 0 out of range [1, 1e+07]"),
    (["--batch-size", "0"], "--batch-size = 0 out of range [1, 100000]"),
])
def test_campaign_options_are_checked_and_named(tmp_path, capsys, small, args, message):
    from scenarios.cli import main

    out = tmp_path / "out"
    assert main(["campaign", str(small.path), "--out", str(out), *args]) == 2
    err = capsys.readouterr().err
    assert f"gimbal campaign: error: {message}" in err, err
    assert not out.exists()                      # no empty folder left behind


def test_streamed_runs_equal_the_batched_rollout(small, serial, monkeypatch):
    """Runs longer than SEGMENT_STEPS stream through scenarios.runner.simulate instead of
    the batched rollout; the two paths give the same metrics (means to rounding: the stream
    sums chunk by chunk)."""
    import scenarios.campaign_runs as runs

    res = read_results(serial[0] / RESULTS_FILE)
    ok = [i for i in range(8) if res.status[i] == "ok"][:2]
    monkeypatch.setattr(runs, "SEGMENT_STEPS", 100)
    for record in runs.run_batch(small, ok):
        i = list(res.run_id).index(record.run_id)
        for m in ("mte_deg", "max_err_deg", "rms_err_deg", "peak_torque_Nm"):
            np.testing.assert_allclose(record.controllers["adrc"][m],
                                       res.metrics["adrc"][m][i], rtol=1e-12, err_msg=m)


def test_a_gain_grid_on_an_assisted_controllers_adrc_changes_its_gains(tmp_path):
    """controller.ctm_adrc.adrc.* is the ADRC that ctm_adrc runs (controller.adrc.*): a grid on
    it changes the observer gain beta01 = 3 omega_o (Eq. 3's bandwidth form)."""
    path = write_campaign(tmp_path, textwrap.dedent("""\
        description = "t"
        scenario = "example1"
        controllers = ["ctm_adrc"]
        runs = 2
        seed = 0
        tolerance_deg = [0.1, 0.1]
        duration_s = 0.05
        [vary.w]
        target = "controller.ctm_adrc.adrc.azimuth.omega_o"
        how = "value"
        grid = [25.0, 400.0]
        """), "assisted")
    c = load_campaign(path)
    for i, omega_o in enumerate((25.0, 400.0)):
        gains = prepare_run(c, c.draw(i))[1]["ctm_adrc"].gains
        assert gains[0].beta01 == pytest.approx(3 * omega_o, rel=1e-12)
        assert gains[1].beta01 == pytest.approx(3 * 100.0, rel=1e-12)  # elevation untouched
    # the same quantity under both spellings is set twice: refused
    both = path.read_text() + textwrap.dedent("""\
        [vary.v]
        target = "controller.adrc.azimuth.omega_o"
        how = "value"
        grid = [30.0]
        """)
    with pytest.raises(ParameterError, match="already set by vary.w"):
        load_campaign(write_campaign(tmp_path, both, "both"))


def test_a_truncated_normal_without_probability_inside_its_bounds_is_refused(tmp_path):
    """low = high = mean holds no probability: refused at load, naming file and field; a
    draw that fails anyway becomes an error row of its run, naming the file."""
    text = SMALL.replace("low = 0.9\nhigh = 1.1", "low = 1.0\nhigh = 1.0")
    with pytest.raises(ParameterError, match=r"small.toml: vary.m_m: .*\[low, high\] = "
                                             r"\[1.0, 1.0\]"):
        load_campaign(write_campaign(tmp_path, text))
    # N(1, 0.05) on [1.0, 1.001]: Phi(0.02) - Phi(0) = 0.008 of the mass, below the floor
    with pytest.raises(ParameterError, match="vary.m_m"):
        load_campaign(write_campaign(tmp_path, SMALL.replace("low = 0.9\nhigh = 1.1",
                                                             "low = 1.0\nhigh = 1.001")))
    c = load_campaign(write_campaign(tmp_path))
    broken = dataclasses.replace(c, variables=tuple(
        dataclasses.replace(v, spec={**v.spec, "low": 1.0, "high": 1.0}) if v.name == "m_m"
        else v for v in c.variables))
    record = run_one(broken, 3)
    assert record.status == "error" and "small.toml: vary.m_m" in record.message
    assert math.isnan(record.values["m_m"]) and set(record.values) == {v.name for v in
                                                                        c.variables}
    assert all(r["status"] == "error" for r in record.controllers.values())


def test_margin_maps_follow_each_grid_point_and_panel(tmp_path):
    """The margins of a grid point are those of its own gains in its own timing mode (a
    timing.mode grid), not of another run's random draws; one panel per combination of the
    grids beyond the map's two axes."""
    from adaptive.adrc_blocks import AdrcGains
    from analysis.linear_loop import adrc_loop_from_gains, axis_plant
    from scenarios.campaign_report import _margin_panels
    from scenarios.campaign_results import grid_margins
    from scenarios.runner import setup_scenario

    c = load_campaign(write_campaign(tmp_path, textwrap.dedent("""\
        description = "t"
        scenario = "example1"
        controllers = ["adrc"]
        runs = 8
        seed = 0
        tolerance_deg = [0.1, 0.1]
        duration_s = 0.05
        [vary.mode]
        target = "timing.mode"
        how = "value"
        grid = ["continuous", "discrete"]
        [vary.omega_c]
        target = ["controller.adrc.azimuth.omega_c", "controller.adrc.elevation.omega_c"]
        how = "value"
        grid = [60.0, 100.0]
        [vary.omega_o]
        target = ["controller.adrc.azimuth.omega_o", "controller.adrc.elevation.omega_o"]
        how = "value"
        grid = [50.0, 80.0]
        [vary.b0]
        target = "controller.adrc.azimuth.b0"
        how = "factor"
        distribution = "uniform"
        low = 0.5
        high = 0.6
        """), "modes"))
    margins = grid_margins(c)
    assert margins is not None and len(margins["points"]) == 8
    motor = setup_scenario(load_scenario("example1")).plant.hardware.motors[0]
    for p in margins["points"]:
        discrete = p["mode"] == "discrete"
        gains = AdrcGains.from_bandwidth(omega_o=p["omega_o"], omega_c=p["omega_c"],
                                         r=2000.0, h0=1e-3 if discrete else 2e-4,
                                         delta=0.002, b0=1.0)      # b0 nominal, not drawn
        ref = adrc_loop_from_gains(gains, axis_plant(motor), 1e-3 if discrete else None,
                                   1 if discrete else 0)
        assert p["azimuth"]["phase_margin_deg"] == pytest.approx(ref.phase_margin_deg,
                                                                rel=1e-9)
    assert {p["mode"] for p in margins["points"]} == {"continuous", "discrete"}
    panels, marks = _margin_panels(c, margins, "phase_margin_deg", 1.0)
    assert sorted(panels) == sorted(f"mode {m}, {ax} ({m})" for m in ("continuous", "discrete")
                                    for ax in ("azimuth", "elevation"))
    assert all((marks[k] == "").all() and np.isfinite(z).all() for k, z in panels.items())
    cont, disc = panels["mode continuous, azimuth (continuous)"], panels[
        "mode discrete, azimuth (discrete)"]
    assert not np.allclose(cont, disc)          # the sampled loop has less phase margin


@pytest.mark.parametrize(("scenario", "grid", "missing"), [
    ('scenario = "example1"', "", "example1"),
    ('scenario = "example1"', '[vary.sc]\ntarget = "scenario"\nhow = "value"\n'
                              'grid = ["example1", "example2"]\n', "example2")])
def test_scenario_nets_must_name_every_scenario_nn_adrc_runs_on(tmp_path, scenario, grid,
                                                                missing):
    """Refused at load (before any net is trained), not as an error in every run."""
    text = scenario + "\n" + textwrap.dedent("""\
        description = "t"
        controllers = ["nn_adrc"]
        runs = 2
        seed = 0
        tolerance_deg = [0.1, 0.1]
        scenario_nets = { example1 = ["training", "training_example2"] }
        [vary.m]
        target = "params.m_m"
        how = "factor"
        distribution = "uniform"
        low = 0.99
        high = 1.01
        """) + grid
    if missing == "example1":
        text = text.replace("scenario_nets = { example1", "scenario_nets = { example2")
    with pytest.raises(ParameterError, match=rf"nets.toml: nn_adrc runs on \['{missing}'\], "
                                             "which scenario_nets does not name"):
        load_campaign(write_campaign(tmp_path, text, "nets"))


def test_a_real_entry_written_as_a_whole_number_takes_draws(tmp_path):
    """intensity = 1 in a scenario file is a real number: a factor draw applies to it; the
    seeds stay whole numbers."""
    from scenarios.scenario import SCENARIO_DIR

    (tmp_path / "user.toml").write_text((SCENARIO_DIR / "example1.toml").read_text().replace(
        "intensity = 1.0", "intensity = 1"))
    text = textwrap.dedent("""\
        description = "t"
        scenario = "user.toml"
        controllers = ["adrc"]
        runs = 2
        seed = 0
        tolerance_deg = [0.1, 0.1]
        [vary.i]
        target = "base_motion.intensity"
        how = "factor"
        distribution = "uniform"
        low = 0.5
        high = 1.5
        """)
    c = load_campaign(write_campaign(tmp_path, text, "whole"))
    drawn = c.draw(1)["i"]
    setup, _ = prepare_run(c, c.draw(1))
    assert setup.scenario.base_motion["intensity"] == pytest.approx(drawn, rel=1e-15)
    with pytest.raises(ParameterError, match=r"base_motion.seed'\] take how = \"value\""):
        load_campaign(write_campaign(tmp_path, text.replace("base_motion.intensity",
                                                            "base_motion.seed"), "seed"))


def test_motor_and_encoder_draws_enter_the_hardware_with_the_eq7_scale(tmp_path):
    from scenarios.runner import setup_scenario

    c = load_campaign(write_campaign(tmp_path, textwrap.dedent("""\
        description = "t"
        scenario = "example1"
        controllers = ["adrc"]
        runs = 2
        seed = 0
        tolerance_deg = [0.1, 0.1]
        duration_s = 0.05
        [vary.vmax]
        target = "motor.elevation.v_max"
        how = "factor"
        grid = [0.9]
        [vary.noise]
        target = "encoder.noise_std_deg"
        how = "value"
        distribution = "uniform"
        low = 0.001
        high = 0.002
        [vary.eq7]
        target = "scale.azimuth"
        how = "factor"
        distribution = "uniform"
        low = 0.5
        high = 2.0
        """), "hw"))
    nominal = setup_scenario(load_scenario("example1")).plant.hardware
    d = c.draw(1)
    setup, _ = prepare_run(c, d)
    hw = setup.plant.hardware
    assert hw.motors[1].v_max == pytest.approx(0.9 * nominal.motors[1].v_max, rel=1e-15)
    assert hw.motors[0].v_max == nominal.motors[0].v_max
    assert setup.noise_std == pytest.approx(math.radians(d["noise"]), rel=1e-12)
    assert hw.encoder.noise_std == setup.noise_std
    assert hw.disturbance.scale[0] == pytest.approx(d["eq7"] * nominal.disturbance.scale[0])
    assert hw.disturbance.scale[1] == nominal.disturbance.scale[1]
