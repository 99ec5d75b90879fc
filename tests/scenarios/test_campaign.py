"""Campaign files, draws, how a draw enters the run, the results table, summary and resume
(serial, in-process; the distributed runs are in test_campaign_dask.py)."""

from __future__ import annotations

import json
import math
import textwrap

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


def test_draws_are_a_pure_function_of_seed_and_id(small, tmp_path):
    again = load_campaign(write_campaign(tmp_path))
    assert [small.draw(i) for i in range(8)] == [again.draw(i) for i in range(8)]
    # the grid: run i takes point i mod 2
    assert [small.draw(i)["omega_o"] for i in range(4)] == [50.0, 80.0, 50.0, 80.0]
    for i in range(50):
        d = small.draw(i)
        assert 0.9 <= d["m_m"] <= 1.1 and -2.0 <= d["Gm_z_mm"] <= 2.0
        assert 0.5 <= d["eq7_az"] <= 2.0 and 0 <= d["flight_seed"] <= 1000
    # adding a variable leaves the other draws unchanged; another seed changes them
    extra = load_campaign(write_campaign(tmp_path, SMALL + textwrap.dedent("""
        [vary.noise_seed]
        target = "sensors.noise_seed"
        how = "value"
        distribution = "integers"
        low = 0
        high = 99
        """), "extra"))
    assert all({k: v for k, v in extra.draw(i).items() if k != "noise_seed"} == small.draw(i)
               for i in range(8))
    other = load_campaign(write_campaign(tmp_path, SMALL.replace("seed = 11", "seed = 12"),
                                         "other"))
    assert other.draw(3)["m_m"] != small.draw(3)["m_m"]
    assert other.digest != small.digest != extra.digest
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
        mte = res.metrics["adrc"]["mte_deg"][i]
        if bad:
            assert "triangle inequality" in res.message[i] and np.isnan(mte).all()
        else:
            assert np.all((mte > 1e-4) & (mte < 1.0))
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
    ok = np.array([s == "ok" for s in res.status])
    mte = res.metrics["adrc"]["mte_deg"]
    az = summary["controllers"]["adrc"]["mte_deg"]["azimuth"]
    assert az["p50"] == pytest.approx(np.median(mte[ok, 0]), rel=1e-12)
    assert az["max"] == mte[ok, 0].max()
    within = ok & (np.nan_to_num(mte[:, 0], nan=9) <= 0.2)
    assert az["share_within_tolerance"] == within.sum() / 8
    assert summary["completed"] == ok.sum() and summary["errors"] == 8 - ok.sum()
    assert {f["run_id"] for f in summary["failed"]} == set(np.flatnonzero(~ok))
    assert summary["missing"] == []
    assert json.loads((out / "summary.json").read_text()) == summary
    for fig in summary["figures"]:
        assert (out / fig).stat().st_size > 1000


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
    outcome = run_campaign(small, out, workers=0, batch_size=3)
    assert outcome.skipped == [0, 1, 2] and sorted(outcome.ran) == [3, 4, 5, 6, 7]
    a, b = read_results(out / RESULTS_FILE), read_results(serial[0] / RESULTS_FILE)
    assert list(a.run_id) == list(range(8)) and a.status == b.status
    np.testing.assert_array_equal(a.metrics["adrc"]["mte_deg"], b.metrics["adrc"]["mte_deg"])
    # nothing left: a third call runs nothing
    assert run_campaign(small, out, workers=0).ran == []


def test_a_table_of_another_campaign_is_refused(small, serial, tmp_path):
    other = load_campaign(write_campaign(tmp_path, SMALL.replace("seed = 11", "seed = 3")))
    with pytest.raises(ParameterError, match="holds results of another campaign"):
        ResultsTable(serial[0] / RESULTS_FILE, other)
    with h5py.File(serial[0] / RESULTS_FILE, "r") as f:
        assert f.attrs["campaign_hash"] == small.digest


def test_summary_of_requested_ids_reports_missing(small, serial):
    res = read_results(serial[0] / RESULTS_FILE)
    s = summarize(small, res, list(range(10)))
    assert s["missing"] == [8, 9] and s["runs"] == 10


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
    ('target = "params.m_m"', 'target = "plant.m_m"', "vary.m_m.target = 'plant.m_m': unknown target kind 'plant'"),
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
    ('target = "scale.azimuth"', 'target = "motor.azimuth.k_t"', "motor constants shape the compiled loop"),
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
