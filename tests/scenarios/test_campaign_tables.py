"""The campaign key covers every input of a result, the results table's journal and its
repairs, the new targets, --ids, --scheduler, nets, and the figures' marks and units."""

from __future__ import annotations

import json
import textwrap

import h5py
import numpy as np
import pytest
from campaign_fixtures import SMALL, write_campaign

from adaptive import loop as loop_module
from adaptive.nn import MlpCompensator, save_compensator
from codegen.validation import ParameterError
from scenarios import campaign as campaign_module
from scenarios import training
from scenarios.campaign import load_campaign
from scenarios.campaign_exec import check_scheduler, parse_ids, run_campaign
from scenarios.campaign_results import JOURNAL_FILE, RESULTS_FILE, ResultsTable, read_results
from scenarios.campaign_runs import METRICS, RunRecord, prepare_run

REPO_SCENARIOS = campaign_module.SCENARIO_DIR


def _user_tables(tmp_path, psi=-0.1, mass=1.138, gain=50.0):
    """Copies of the shipped hardware, parameter and controller tables with one number set,
    and a scenario naming the first two by path."""
    hw = (REPO_SCENARIOS.parent / "adaptive/tables/paper_hardware.toml").read_text()
    assert "psi_a_dot = -0.1\n" in hw
    (tmp_path / "hw.toml").write_text(hw.replace("psi_a_dot = -0.1\n", f"psi_a_dot = {psi}\n"))
    params = (REPO_SCENARIOS.parent / "codegen/tables/paper.toml").read_text()
    assert "mass = 1.138" in params
    (tmp_path / "params.toml").write_text(params.replace("mass = 1.138", f"mass = {mass}"))
    ctrl = (REPO_SCENARIOS.parent / "adaptive/tables/controllers.toml").read_text()
    assert "omega_o = 50.0" in ctrl
    (tmp_path / "controllers.toml").write_text(ctrl.replace("omega_o = 50.0",
                                                            f"omega_o = {gain}", 1))
    sc = (REPO_SCENARIOS / "example1.toml").read_text()
    sc = sc.replace('hardware = "paper_hardware"', f'hardware = "{tmp_path / "hw.toml"}"')
    sc = sc.replace('params = "paper"', f'params = "{tmp_path / "params.toml"}"', 1)
    assert str(tmp_path / "hw.toml") in sc and str(tmp_path / "params.toml") in sc
    (tmp_path / "user.toml").write_text(sc)


def _digest(tmp_path, monkeypatch, text=SMALL, **tables):
    _user_tables(tmp_path, **tables)
    monkeypatch.setattr(campaign_module, "CONTROLLERS_TABLE", tmp_path / "controllers.toml")
    return load_campaign(write_campaign(
        tmp_path, text.replace('scenario = "example1"', 'scenario = "user.toml"'))).digest


def test_the_key_covers_every_input_of_a_result(tmp_path, monkeypatch):
    base = _digest(tmp_path, monkeypatch)
    assert _digest(tmp_path, monkeypatch) == base                  # deterministic
    assert _digest(tmp_path, monkeypatch, psi=-0.3) != base         # hardware table contents
    assert _digest(tmp_path, monkeypatch, mass=1.2) != base         # parameter table contents
    assert _digest(tmp_path, monkeypatch, gain=55.0) != base        # controllers.toml
    assert _digest(tmp_path, monkeypatch, SMALL.replace("duration_s = 0.5",
                                                        "duration_s = 0.4")) != base
    _user_tables(tmp_path)                                          # the scenario file
    (tmp_path / "user.toml").write_text((tmp_path / "user.toml").read_text().replace(
        "noise_seed = 7", "noise_seed = 8"))
    changed = load_campaign(write_campaign(tmp_path, SMALL.replace(
        'scenario = "example1"', 'scenario = "user.toml"'))).digest
    assert changed != base
    # the code of the run: every file of the loop's own cache key, and a change of one
    sources = campaign_module.code_sources()
    assert set(p.resolve() for p in loop_module.LOOP_SOURCES) <= set(sources)
    assert REPO_SCENARIOS / "campaign_runs.py" in sources
    # every project module a run's code imports, found here from the imports themselves
    closure = loop_module._source_closure([REPO_SCENARIOS / "campaign_runs.py",
                                           REPO_SCENARIOS / "campaign.py"])
    assert set(closure) <= set(sources)
    assert {REPO_SCENARIOS.parent / "adaptive" / "base_motion.py",
            REPO_SCENARIOS / "training.py"} <= set(sources)
    extra = tmp_path / "code.py"
    extra.write_text("x = 1\n")
    monkeypatch.setattr(campaign_module, "code_sources", lambda: (*sources, extra))
    first = _digest(tmp_path, monkeypatch)
    extra.write_text("x = 2\n")
    assert _digest(tmp_path, monkeypatch) != first


def test_a_table_of_a_changed_hardware_table_is_refused(tmp_path, monkeypatch):
    _user_tables(tmp_path)
    text = SMALL.replace('scenario = "example1"', 'scenario = "user.toml"')
    old = load_campaign(write_campaign(tmp_path, text))
    out = tmp_path / "out"
    out.mkdir()
    with ResultsTable(out / RESULTS_FILE, old):
        pass
    _user_tables(tmp_path, psi=-0.3)
    new = load_campaign(write_campaign(tmp_path, text))
    with pytest.raises(ParameterError) as err:
        ResultsTable(out / RESULTS_FILE, new)
    assert f"{out / RESULTS_FILE}: holds results of another campaign (hash '{old.digest}'" in \
        str(err.value) and "their tables" in str(err.value) and "another --out" in str(err.value)


def _record(campaign, run_id, status="ok", mte=(0.1, 0.2)):
    values = campaign.draw(run_id)
    metrics = {m: [float("nan"), float("nan")] for m in METRICS}
    metrics["mte_deg"] = list(mte)
    return RunRecord(run_id, values, status, "" if status == "ok" else "boom",
                     {c: {"status": status, "message": "", **metrics}
                      for c in campaign.controllers})


def test_the_summary_of_a_table_of_known_rows(small, tmp_path):
    """Five completed runs of azimuth MTE 0.05 .. 0.45 deg (elevation 0.1), one diverged,
    one error, one missing, tolerance 0.2 deg: the figures by hand."""
    from scenarios.campaign_results import summarize

    path = tmp_path / RESULTS_FILE
    with ResultsTable(path, small) as t:
        t.append([_record(small, i, mte=(az, 0.1))
                  for i, az in enumerate((0.05, 0.1, 0.15, 0.25, 0.45))])
        t.append([_record(small, 5, "diverged", (float("nan"),) * 2),
                  _record(small, 6, "error", (float("nan"),) * 2)])
    with ResultsTable(path, small):
        pass
    s = summarize(small, read_results(path), list(range(8)))
    assert (s["runs"], s["completed"], s["diverged"], s["errors"]) == (8, 5, 1, 1)
    assert s["missing"] == [7] and [f["run_id"] for f in s["failed"]] == [5, 6]
    adrc = s["controllers"]["adrc"]
    az, el = adrc["mte_deg"]["azimuth"], adrc["mte_deg"]["elevation"]
    assert az["p50"] == pytest.approx(0.15) and az["max"] == pytest.approx(0.45)
    assert az["p95"] == pytest.approx(0.25 + 0.8 * (0.45 - 0.25))   # linear, at rank 3.8
    assert az["mean"] == pytest.approx(0.2)
    assert az["share_within_tolerance"] == 3 / 8 and el["share_within_tolerance"] == 5 / 8
    assert adrc["share_within_tolerance_both"] == 3 / 8 and adrc["completed"] == 5


def test_a_row_is_written_once_and_an_error_row_is_replaced(small, tmp_path):
    path = tmp_path / RESULTS_FILE
    with ResultsTable(path, small) as t:
        assert [r.run_id for r in t.append([_record(small, 3), _record(small, 5, "error")])] \
            == [3, 5]
        # a duplicate of a result is not written; an error row is replaced by its retry
        again = t.append([_record(small, 3, mte=(9.0, 9.0)), _record(small, 5, mte=(0.3, 0.4))])
        assert [r.run_id for r in again] == [5]
        assert t.done == {3, 5} and t.errors == set()
    lines = (tmp_path / JOURNAL_FILE).read_bytes().splitlines()
    assert len(lines) == 4                           # header + 3 complete rows, none dropped
    with ResultsTable(path, small) as t:              # reopened: compacted from the journal
        assert len(t) == 2 and t.done == {3, 5}
    res = read_results(path)
    assert list(res.run_id) == [3, 5] and res.status == ["ok", "ok"]
    np.testing.assert_array_equal(res.metrics["adrc"]["mte_deg"], [[0.1, 0.2], [0.3, 0.4]])
    assert (tmp_path / JOURNAL_FILE).read_bytes().count(b"\n") == 1


@pytest.mark.parametrize(("ids", "message"), [
    ([8], r"--ids '8': '8' is outside the campaign's runs 0-7"),
    ([-1], r"--ids '-1': '-1' is not a run id"),
    ([], r"--ids '': '' is not a run id")])
def test_run_ids_given_to_the_api_are_checked_like_the_options(small, tmp_path, ids, message):
    with pytest.raises(ParameterError, match=message):
        run_campaign(small, tmp_path, ids=ids, workers=0)
    assert not (tmp_path / RESULTS_FILE).exists()


def test_a_table_whose_journal_was_deleted_takes_new_rows(small, tmp_path):
    path = tmp_path / RESULTS_FILE
    with ResultsTable(path, small) as t:
        t.append([_record(small, 1)])
    with ResultsTable(path, small):                   # compacted into results.h5
        pass
    (tmp_path / JOURNAL_FILE).unlink()
    with ResultsTable(path, small) as t:
        assert t.done == {1}
        t.append([_record(small, 2)])
    with ResultsTable(path, small) as t:              # the new row replayed from the journal
        assert t.done == {1, 2}
    assert list(read_results(path).run_id) == [1, 2]


def test_an_incomplete_journal_line_is_dropped_and_a_damaged_one_refused(small, tmp_path):
    path = tmp_path / RESULTS_FILE
    with ResultsTable(path, small) as t:
        t.append([_record(small, 1), _record(small, 2)])
    journal = tmp_path / JOURNAL_FILE
    data = journal.read_bytes()
    journal.write_bytes(data[:-40])                  # the last row cut by a kill
    (tmp_path / ".results.h5.partial").write_bytes(b"half a compaction")
    with ResultsTable(path, small) as t:
        assert t.done == {1}
        assert any("dropped an incomplete last row" in n and str(journal) in n
                   for n in t.notes)
        assert any("removed an unfinished compaction" in n for n in t.notes)
    assert not (tmp_path / ".results.h5.partial").exists()
    assert list(read_results(path).run_id) == [1]
    # a damaged line before the last: refused, nothing changed
    with ResultsTable(path, small) as t:
        t.append([_record(small, 4), _record(small, 6)])
    lines = journal.read_bytes().split(b"\n")
    lines[1] = lines[1][:30]
    journal.write_bytes(b"\n".join(lines))
    before = path.read_bytes()
    with pytest.raises(ParameterError, match=rf"{JOURNAL_FILE}: line 2 is damaged .*nothing "
                                             "changed"):
        ResultsTable(path, small)
    assert path.read_bytes() == before


def test_a_columnar_table_with_unequal_columns_is_refused_naming_them(small, tmp_path):
    path = tmp_path / RESULTS_FILE
    with h5py.File(path, "w") as f:
        f.attrs["campaign_hash"] = small.digest
        f["run_id"] = np.arange(8)
        f["status"] = np.array(["ok"] * 8, dtype=object).astype(h5py.string_dtype())
        f["adrc/mte_deg"] = np.zeros((4, 2))
    with pytest.raises(ParameterError) as err:
        ResultsTable(path, small)
    text = str(err.value)
    assert str(path) in text and "unequal lengths" in text
    assert "4 rows: adrc/mte_deg" in text and "8 rows: run_id, status" in text
    assert "nothing changed" in text


def test_a_folder_another_campaign_writes_into_is_refused(small, tmp_path):
    with ResultsTable(tmp_path / RESULTS_FILE, small), \
            pytest.raises(ParameterError, match="another gimbal campaign is writing"):
        ResultsTable(tmp_path / RESULTS_FILE, small)


@pytest.mark.parametrize(("text", "ids"), [("3", [3]), ("7,3,3", [3, 7]),
                                           ("0,10-12", [0, 10, 11, 12]), ("15", [15])])
def test_ids_are_parsed(text, ids):
    assert parse_ids(text, 16) == ids


@pytest.mark.parametrize(("text", "message"), [
    ("16", "--ids '16': '16' is outside the campaign's runs 0-15"),
    ("3-1", "--ids '3-1': '3-1' is outside"),
    ("a", "--ids 'a': 'a' is not a run id or a range a-b"),
    ("1,,2", "--ids '1,,2': '' is not a run id"),
    ("-1", "--ids '-1': '-1' is not a run id"),
])
def test_bad_ids_are_refused_naming_the_option_and_range(text, message):
    with pytest.raises(ParameterError) as err:
        parse_ids(text, 16)
    assert message in str(err.value)


@pytest.mark.parametrize("address", ["tcp://10.0.0.5:8786", "127.0.0.1:8786",
                                     "tls://head.example:8786", "tcp://[::1]:8786"])
def test_scheduler_addresses(address):
    assert check_scheduler(address) == address


def test_a_bad_scheduler_is_refused_naming_the_option(tmp_path, capsys, small):
    from scenarios.cli import main

    out = tmp_path / "out"
    assert main(["campaign", str(small.path), "--scheduler", "not-an-address", "--out",
                 str(out)]) == 2
    err = capsys.readouterr().err
    assert ("--scheduler 'not-an-address': not a scheduler address; expected "
            "tcp://HOST:PORT") in err
    assert not out.exists()


def test_chosen_ids_run_alone(small, serial, tmp_path):
    outcome = run_campaign(small, tmp_path, ids=[2, 5, 6], workers=0)
    assert sorted(outcome.ran) == [2, 5, 6] and outcome.ids == [2, 5, 6]
    a, b = read_results(tmp_path / RESULTS_FILE), read_results(serial[0] / RESULTS_FILE)
    assert list(a.run_id) == [2, 5, 6]
    np.testing.assert_array_equal(a.metrics["adrc"]["mte_deg"],
                                  b.metrics["adrc"]["mte_deg"][[2, 5, 6]])


def test_nn_adrc_without_a_net_fails_early_naming_what_to_do(tmp_path, monkeypatch, capsys):
    from scenarios.cli import main

    monkeypatch.setattr(training, "nn_cache_dir", lambda: tmp_path / "nn")
    path = write_campaign(tmp_path, SMALL.replace('["adrc"]', '["adrc", "nn_adrc"]'))
    out = tmp_path / "out"
    assert main(["campaign", str(path), "--out", str(out), "--workers", "0"]) == 2
    err = capsys.readouterr().err
    assert "small.toml: controller nn_adrc needs a trained net (no trained NN compensator" in err
    assert "gimbal train --scenario training" in err and "gimbal campaign --weights FILE" in err
    assert not out.exists()
    with pytest.raises(ParameterError, match="--weights = 'nope.safetensors': no such"):
        load_campaign(path, weights="nope.safetensors")
    with pytest.raises(ParameterError, match="weights is the net of nn_adrc, which the "):
        load_campaign(write_campaign(tmp_path, f'weights = "{path}"\n' + SMALL, "w"))


def test_weights_enter_the_runs_and_the_key(tmp_path):
    nets = []
    for seed in (0, 1):
        net = MlpCompensator(seed=seed)
        nets.append(tmp_path / f"net{seed}.safetensors")
        save_compensator(nets[-1], net, {})
    text = SMALL.replace('["adrc"]', '["nn_adrc"]').replace("runs = 8", "runs = 2")
    a = load_campaign(write_campaign(tmp_path, f'weights = "net0.safetensors"\n{text}'))
    b = load_campaign(write_campaign(tmp_path, text, "b"), weights=nets[1])
    assert a.weights == nets[0].resolve() and b.weights == nets[1].resolve()
    assert a.digest != b.digest
    # the same file name with another net in it: another key
    nets[0].write_bytes(nets[1].read_bytes())
    again = load_campaign(a.path)
    assert again.weights == a.weights and again.digest != a.digest
    nets[0].write_bytes(b"")
    save_compensator(nets[0], MlpCompensator(seed=0), {})
    _, ctrls = prepare_run(a, a.draw(3))
    theta = MlpCompensator(seed=0).flat_parameters()
    k = ctrls["nn_adrc"].param_names.index("theta0")
    np.testing.assert_array_equal(ctrls["nn_adrc"].params()[k:k + theta.size], theta)


def test_roles_run_with_their_nets(tmp_path):
    net = tmp_path / "net.safetensors"
    save_compensator(net, MlpCompensator(seed=0), {})
    text = textwrap.dedent(f"""\
        description = "roles"
        scenario = "example2"
        controllers = ["nn_adrc_old"]
        runs = 2
        seed = 1
        tolerance_deg = [0.2, 0.2]
        duration_s = 0.2
        nets = {{ training = "{net}" }}

        [vary.eq7_az]
        target = "scale.azimuth"
        how = "factor"
        grid = [1.0, 2.0]
        """)
    c = load_campaign(write_campaign(tmp_path, text, "roles"))
    assert c.nets == {"training": net.resolve()}
    out = run_campaign(c, tmp_path / "out", workers=0)
    res = read_results(tmp_path / "out" / RESULTS_FILE)
    assert sorted(out.ran) == [0, 1] and res.status == ["ok", "ok"], res.message
    mte = res.metrics["nn_adrc_old"]["mte_deg"]
    assert mte[1, 0] > mte[0, 0] > 0        # twice the Eq. 7 disturbance on azimuth
    with pytest.raises(ParameterError, match=r"nets \['other'\] are used by no role"):
        load_campaign(write_campaign(tmp_path, text.replace(
            "nets = {", 'nets = { other = "' + str(net) + '", '), "roles2"))


def test_timing_reference_base_motion_duration_and_table_targets(tmp_path):
    _user_tables(tmp_path, psi=-0.3)
    text = textwrap.dedent("""\
        description = "targets"
        scenario = "example1"
        controllers = ["adrc"]
        runs = 4
        seed = 1
        tolerance_deg = [0.2, 0.2]
        duration_s = 0.5

        [vary.mode]
        target = "timing.mode"
        how = "value"
        grid = ["continuous", "discrete"]

        [vary.hw]
        target = "plant.hardware"
        how = "value"
        grid = ["paper_hardware", "hw.toml"]

        [vary.amp]
        target = "reference.amplitude_deg.elevation"
        how = "factor"
        distribution = "uniform"
        low = 0.5
        high = 1.5

        [vary.freq]
        target = "reference.frequency_hz"
        how = "value"
        distribution = "uniform"
        low = 0.5
        high = 2.0

        [vary.intensity]
        target = "base_motion.intensity"
        how = "offset"
        distribution = "uniform"
        low = -0.5
        high = 0.5

        [vary.T]
        target = "duration"
        how = "factor"
        distribution = "choice"
        values = [0.4, 0.6]
        """)
    c = load_campaign(write_campaign(tmp_path, text, "targets"))
    assert c.variables[1].spec["values"] == ["paper_hardware", "hw.toml"]     # as written
    assert not c.variables[0].numeric and c.variables[2].numeric
    for i in range(4):
        d = c.draw(i)
        setup, _ = prepare_run(c, d)
        sc = setup.scenario
        assert sc.timing["mode"] == ["continuous", "discrete"][i // 2]
        assert setup.loop_config.mode == sc.timing["mode"]
        assert sc.plant["hardware"] == ("paper_hardware" if d["hw"] == "paper_hardware"
                                        else str(tmp_path / "hw.toml"))
        assert sc.reference["amplitude_deg"] == [5.0, 5.0 * d["amp"]]
        assert sc.reference["frequency_hz"] == [d["freq"], d["freq"]]
        assert sc.base_motion["intensity"] == pytest.approx(1.0 + d["intensity"], abs=1e-15)
        assert sc.duration == pytest.approx(0.5 * d["T"], rel=1e-12)
        assert setup.n == round(0.5 * d["T"] / 1e-3)
    assert json.dumps(c.draw(0))  # names and numbers, as the table stores them
    # the campaign folder moved elsewhere: the same key (the tables by spelling and contents)
    moved = tmp_path / "moved"
    moved.mkdir()
    for name in ("hw.toml", "targets.toml"):
        (moved / name).write_bytes((tmp_path / name).read_bytes())
    assert load_campaign(moved / "targets.toml").digest == c.digest
    (moved / "hw.toml").write_text((moved / "hw.toml").read_text().replace(
        "psi_a_dot = -0.3", "psi_a_dot = -0.2"))
    assert load_campaign(moved / "targets.toml").digest != c.digest


def test_heat_map_cells_not_run_failed_and_diverged_look_different(small):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.colors import to_rgba
    from matplotlib.patches import Rectangle

    from analysis.campaign_plots import MARK_STYLES, plot_heatmaps

    z = np.array([[0.1, np.nan, np.nan, np.nan]])
    marks = np.array([["", "not run", "failed", "diverged"]])
    fig = plot_heatmaps([25, 50, 100, 150], [1.0], {"azimuth": z}, "omega_o [rad/s]",
                        "omega_c [rad/s]", "median MTE [deg]", log=True,
                        marks={"azimuth": marks})
    ax = fig.axes[0]
    cells = {p.get_label().removeprefix("_cell "): p for p in ax.patches
             if isinstance(p, Rectangle) and p.get_label().startswith("_cell")}
    assert set(cells) == {"not run", "failed", "diverged"}
    looks = {k: (to_rgba(p.get_facecolor()), p.get_hatch()) for k, p in cells.items()}
    assert len(set(looks.values())) == 3
    assert looks["not run"][0] == to_rgba(MARK_STYLES["not run"][0])
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend == ["-: not run", "E: failed", "D: diverged"]
    assert ax.get_xlabel() == "omega_o [rad/s]" and ax.get_ylabel() == "omega_c [rad/s]"
    assert fig.axes[1].get_ylabel() == "median MTE [deg]"            # the colour bar


def test_axis_labels_carry_units(small):
    from scenarios.campaign_report import variable_label

    labels = {v.name: variable_label(v) for v in small.variables}
    assert labels == {"omega_o": "omega_o [rad/s]", "m_m": "m_m [x nominal]",
                      "Gm_z_mm": "Gm_z_mm [+mm]", "eq7_az": "eq7_az [x nominal]",
                      "flight_seed": "flight_seed", "Ja_zz": "Ja_zz [x nominal]"}
