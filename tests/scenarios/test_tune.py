"""gimbal tune: the optimiser on an analytic problem, constraints, resume, outputs, the CLI."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from adaptive.results import AXES
from codegen.validation import ParameterError
from scenarios.cli import main
from scenarios.scenario import load_scenario
from scenarios.tune import TuneSettings, completed_trials, load_study, run_tuning
from scenarios.tune_outputs import choose, controllers_table, pareto_front, toml_text
from scenarios.tuning import MODES, SearchSpace, TrialResult, constraint_names

REPO = Path(__file__).resolve().parents[2]
#: The analytic problem's unconstrained optimum and the constraint's bound.
OPTIMUM = {"omega_o": 300.0, "omega_c": 80.0, "b0": 1.2}
OMEGA_O_MAX = 200.0       # omega_o_azimuth above it is infeasible


def _span(name: str) -> float:
    lo, hi = getattr(SearchSpace(), name)
    return math.log(hi / lo)


def analytic(params_list: list[dict[str, float]]) -> list[TrialResult]:
    """MTE = 0.01 + the sum of squared log-distances to OPTIMUM, each over its search range's
    log-width; omega_o_azimuth <= 200 is required, so the constrained optimum has
    omega_o_azimuth = 200 and the rest at OPTIMUM."""
    out = []
    for p in params_list:
        f = 0.01 + sum((math.log(p[f"{k}_{ax}"] / v) / _span(k)) ** 2
                       for k, v in OPTIMUM.items() for ax in AXES)
        cons = dict.fromkeys(constraint_names(), -1.0)
        cons["continuous.azimuth.delay_margin"] = (p["omega_o_azimuth"] - OMEGA_O_MAX) / 100
        out.append(TrialResult(f, 1.0 + 1.0 / p["omega_c_azimuth"], cons,
                               {"nominal": [f, f]}, [0.0, 0.0], {}, True))
    return out


def _settings(**kw) -> TuneSettings:
    sc = load_scenario("example1").with_duration(kw.pop("duration", 0.5), "test")
    return TuneSettings(sc, **{"draws": 0, "example2_plant": False, **kw})


def test_tpe_finds_the_constrained_optimum_of_an_analytic_problem(tmp_path) -> None:
    study = run_tuning(_settings(trials=1, seed=3, batch_size=8), tmp_path, evaluate=analytic)
    # the unconstrained optimum, infeasible and better than anything feasible, is a trial
    study.enqueue_trial({f"{k}_{ax}": v for k, v in OPTIMUM.items() for ax in AXES})
    study = run_tuning(_settings(trials=160, seed=3, batch_size=8), tmp_path,
                       evaluate=analytic)
    trials = completed_trials(study)
    assert trials[1].user_attrs["result"]["mte_deg"] == pytest.approx(0.01)
    assert not trials[1].user_attrs["result"]["feasible"]
    best = choose(trials)
    assert best.params["omega_o_azimuth"] <= OMEGA_O_MAX          # never an infeasible one
    # the constrained optimum: omega_o_azimuth on its bound, the others at OPTIMUM
    assert best.params["omega_o_azimuth"] == pytest.approx(OMEGA_O_MAX, rel=0.1)
    for key, value in OPTIMUM.items():
        for ax in AXES:
            if (key, ax) != ("omega_o", "azimuth"):
                assert best.params[f"{key}_{ax}"] == pytest.approx(value, rel=0.25), key
    # the objective is bounded by the constrained optimum's (0.0208) and by its largest value
    # on the box the parameters were just found in (0.141); TPE reaches 0.027-0.053 in 160
    # trials depending on the optuna version (CMA-ES 0.030, random search 0.18)
    floor = 0.01 + (math.log(OMEGA_O_MAX / OPTIMUM["omega_o"]) / _span("omega_o")) ** 2
    box = 0.01 + (math.log(0.9 * OMEGA_O_MAX / OPTIMUM["omega_o"]) / _span("omega_o")) ** 2 + \
        sum(len(AXES) * (math.log(0.75) / _span(k)) ** 2 for k in OPTIMUM) - \
        (math.log(0.75) / _span("omega_o")) ** 2
    mte = best.user_attrs["result"]["mte_deg"]
    assert floor <= mte <= box
    assert mte == pytest.approx(analytic([best.params])[0].mte_deg, rel=1e-12)  # as stored
    # random search with the same budget does worse (the sampler learns)
    rnd = run_tuning(_settings(trials=160, seed=3, batch_size=8, sampler="random"),
                     tmp_path / "random", evaluate=analytic)
    assert choose(completed_trials(rnd)).user_attrs["result"]["mte_deg"] > 2 * mte


def test_choice_and_front_skip_infeasible_trials() -> None:
    class T:
        def __init__(self, n, mte, ms, feasible):
            self.number, self.params = n, {}
            self.user_attrs = {"result": {"mte_deg": mte, "ms": ms, "feasible": feasible,
                                          "simulated": True}}

    trials = [T(0, 0.01, 1.5, False), T(1, 0.05, 2.0, True), T(2, 0.08, 1.4, True),
              T(3, 0.06, 2.1, True), T(4, 0.02, 1.3, False)]
    assert choose(trials).number == 1
    assert [t.number for t in pareto_front(trials)] == [2, 1]
    assert choose(trials[:1]) is None


def test_an_interrupted_batch_is_finished_and_the_tuning_ends_as_an_uninterrupted_one(
        tmp_path) -> None:
    import optuna

    settings = _settings(trials=24, seed=5, batch_size=4)
    whole = completed_trials(run_tuning(settings, tmp_path / "whole", evaluate=analytic))
    calls = []

    def stopped_in_the_third_batch(params):
        calls.append(len(params))
        if len(calls) == 3:                              # Ctrl-C while the batch evaluates
            raise KeyboardInterrupt
        return analytic(params)

    with pytest.raises(KeyboardInterrupt):
        run_tuning(settings, tmp_path / "part", evaluate=stopped_in_the_third_batch)
    lines: list[str] = []
    resumed = run_tuning(settings, tmp_path / "part", evaluate=analytic,
                         progress=lambda state: lines.append(state.line()))
    states = [t.state for t in resumed.get_trials(deepcopy=False)]
    assert states == [optuna.trial.TrialState.COMPLETE] * 24   # the 4 asked ones finished
    # two batches were told before the stop: 8 resumed, then 4 finished + 3 batches of 4
    assert [line.split(",")[0] for line in lines] == [f"{n}/24 trials (8 resumed)"
                                                      for n in (16, 20, 24)]
    again = completed_trials(resumed)
    assert [t.params for t in again] == [t.params for t in whole]
    assert [t.values for t in again] == [t.values for t in whole]


class _Stopped(BaseException):
    """What a kill looks like to the study: the process ends between two journal records."""


def _stop(monkeypatch, where: str) -> None:
    """Make a tuning stop at a given point of its third batch (batch size 4), or of its first
    ask (the enqueued trial)."""
    import optuna

    study_cls = optuna.study.Study
    ask, tell, set_attr = study_cls.ask, study_cls.tell, study_cls.set_user_attr
    calls = {"ask": 0, "tell": 0, "attr": 0}

    def stopping_ask(self, fixed_distributions=None):
        calls["ask"] += 1
        target = {"first ask, one parameter": 1, "ask, no parameter": 10,
                  "ask, one parameter": 10}.get(where)
        if calls["ask"] == target:
            keep = 0 if where == "ask, no parameter" else 1
            ask(self, dict(list(fixed_distributions.items())[:keep]))
            raise _Stopped
        return ask(self, fixed_distributions)

    def stopping_tell(self, *a, **kw):
        calls["tell"] += 1
        if where == "between two tells" and calls["tell"] == 10:
            raise _Stopped
        return tell(self, *a, **kw)

    def stopping_set_attr(self, key, value):
        if key == "asked":
            calls["attr"] += 1
            if where == "asked, not recorded" and calls["attr"] == 3:
                raise _Stopped
        return set_attr(self, key, value)

    monkeypatch.setattr(study_cls, "ask", stopping_ask)
    monkeypatch.setattr(study_cls, "tell", stopping_tell)
    monkeypatch.setattr(study_cls, "set_user_attr", stopping_set_attr)


@pytest.mark.parametrize("where", ["first ask, one parameter", "ask, no parameter",
                                   "ask, one parameter", "asked, not recorded",
                                   "between two tells"])
def test_a_tuning_stopped_at_any_point_of_a_batch_resumes_to_the_uninterrupted_result(
        tmp_path, monkeypatch, where) -> None:
    import optuna

    settings = _settings(trials=16, seed=5, batch_size=4)
    whole = completed_trials(run_tuning(settings, tmp_path / "whole", evaluate=analytic))
    with monkeypatch.context() as m:
        _stop(m, where)
        with pytest.raises(_Stopped):
            run_tuning(settings, tmp_path / "part", evaluate=analytic)
    resumed = run_tuning(settings, tmp_path / "part", evaluate=analytic)
    states = [t.state for t in resumed.get_trials(deepcopy=False)]
    assert states.count(optuna.trial.TrialState.COMPLETE) == 16
    assert optuna.trial.TrialState.RUNNING not in states
    again = completed_trials(resumed)
    assert [t.params for t in again] == [t.params for t in whole]
    assert [t.values for t in again] == [t.values for t in whole]


def test_a_study_of_other_settings_is_refused(tmp_path) -> None:
    run_tuning(_settings(trials=2, seed=1, batch_size=2), tmp_path, evaluate=analytic)
    with pytest.raises(ValueError, match=r"other settings \(seed differ\)"):
        run_tuning(_settings(trials=2, seed=2, batch_size=2), tmp_path, evaluate=analytic)


def _tune_cmd(out: Path, *extra: str, trials: int = 6) -> list[str]:
    return ["tune", "example1", "--trials", str(trials), "--batch-size", "3", "--duration",
            "0.3", "--draws", "1", "--phase-margin", "25", "--seed", "4", "--out", str(out),
            "--quiet", *extra]


def test_tune_writes_a_table_that_analyze_accepts_and_that_meets_the_limits(
        tmp_path, capsys) -> None:
    out = tmp_path / "tune"
    assert main(_tune_cmd(out)) == 0
    data = json.loads((out / "tune.json").read_text())
    assert data["trials_complete"] == 6 and data["conditions"] == ["nominal", "draw0",
                                                                   "example2_plant"]
    chosen = data["chosen"]
    assert chosen["result"]["feasible"]
    # the first trial is the scenario's tuning, measured on the same conditions
    assert data["legacy"]["number"] == 0 and data["legacy"]["params"]["omega_o_azimuth"] == 50
    # the same command again gives the same numbers
    assert main(_tune_cmd(tmp_path / "again")) == 0
    again = json.loads((tmp_path / "again" / "tune.json").read_text())
    assert again["trials"] == data["trials"]
    for name in ("controllers.toml", "pareto.png", "pareto.csv", "report.md"):
        assert (out / name).stat().st_size > 0
    assert "Chosen tuning" in (out / "report.md").read_text()
    ana = tmp_path / "analysis"
    assert main(["analyze", "--controllers-table", str(out / "controllers.toml"), "--points",
                 "2", "--out", str(ana)]) == 0
    report = json.loads((ana / "analysis.json").read_text())
    for mode in MODES:
        for ax in AXES:
            lp = report["axes"][ax]["loop_by_mode"][mode]
            mine = chosen["result"]["robustness"][mode][ax]
            assert lp["phase_margin_deg"] == pytest.approx(mine["phase_margin_deg"], rel=1e-9)
            assert lp["phase_margin_deg"] >= 25.0
            assert min(lp["gain_margins_db"]) >= 6.0
            assert lp["delay_margin_s"] >= 2 * 1e-3
            lo, hi = lp["b_ratio_stable"]
            assert lo <= 0.5 and hi >= 2.0
            assert lp["b_ratio_stable"] == pytest.approx(mine["b_ratio_stable"], rel=1e-6)
    # gimbal run with the table runs the tuned gains
    run = tmp_path / "run"
    assert main(["run", "example1", "--controllers-table", str(out / "controllers.toml"),
                 "--duration", "0.3", "--out", str(run), "--quiet", "--csv", "none"]) == 0
    mte = json.loads((run / "metrics.json").read_text())["controllers"]["adrc"]["mte_deg"]
    nominal = chosen["result"]["mte_by_condition_deg"]["nominal"]
    assert [mte["azimuth"], mte["elevation"]] == pytest.approx(nominal, rel=1e-9)


def test_the_written_table_holds_the_chosen_gains(tmp_path) -> None:
    settings = _settings(trials=1)
    params = {"omega_o_azimuth": 120.0, "omega_c_azimuth": 60.0, "b0_azimuth": 1.1,
              "omega_o_elevation": 90.0, "omega_c_elevation": 70.0, "b0_elevation": 0.9}
    path = tmp_path / "c.toml"
    path.write_text(toml_text(controllers_table(settings, params), "header"))
    sc = settings.scenario.with_controllers_table(path, "--controllers-table")
    from scenarios.runner import make_controller, setup_scenario

    ctrl = make_controller("adrc", setup_scenario(sc))
    az, el = ctrl.gains
    assert az.k1 == pytest.approx(60.0**2) and az.beta01 == pytest.approx(3 * 120.0)
    assert el.b0 == pytest.approx(0.9) and el.k2 == pytest.approx(2 * 70.0)
    assert make_controller("nn_adrc", setup_scenario(sc), untrained=True).gains[0].b0 == \
        pytest.approx(1.1)      # the assisted controllers run the tuned ADRC
    disc = make_controller("adrc", setup_scenario(sc.with_changes(timing={"mode": "discrete"})))
    assert disc.gains[0].h0 == 1e-3 and disc.gains[0].k1 == pytest.approx(3600.0)


@pytest.mark.parametrize("tuned_mode", MODES)
def test_a_tuned_td_is_written_as_it_was_evaluated_in_both_modes(tmp_path, tuned_mode) -> None:
    """With --tune-td the TD's r enters both modes and its h0 the tuned mode only: the other
    mode keeps its own filter factor (the shipped 0.2 ms continuous, 1 ms = dt discrete), in
    the written table and in what the trial's evaluation ran."""
    from scenarios.runner import make_controller, setup_scenario
    from scenarios.tuning import TuningProblem, trial_gains

    settings = _settings(trials=1, td=True)
    settings = TuneSettings(settings.scenario.with_changes(timing={"mode": tuned_mode}),
                            trials=1, td=True, draws=0, example2_plant=False)
    params = {f"{k}_{ax}": v for ax in AXES for k, v in
              {"omega_o": 120.0, "omega_c": 60.0, "b0": 1.1, "r": 5000.0, "h0": 0.0015}.items()}
    path = tmp_path / "c.toml"
    path.write_text(toml_text(controllers_table(settings, params), "header"))
    sc = settings.scenario.with_controllers_table(path, "--controllers-table")
    tables = TuningProblem(settings.scenario, (), settings.limits, True).base_tables()
    own_h0 = {"continuous": 2e-4, "discrete": 1e-3}
    for mode in MODES:
        run = sc.with_changes(timing={"mode": mode})
        written = make_controller("adrc", setup_scenario(run)).gains
        evaluated = trial_gains(params, tables[mode], True, own_h0=mode != tuned_mode)
        for g, e in zip(written, evaluated, strict=True):
            assert g.r == pytest.approx(5000.0) and e.r == pytest.approx(5000.0)
            h0 = 0.0015 if mode == tuned_mode else own_h0[mode]
            assert g.h0 == pytest.approx(h0) and e.h0 == pytest.approx(h0)
            assert g.beta01 == pytest.approx(e.beta01) == pytest.approx(360.0)


@pytest.mark.parametrize(("args", "message"), [
    (["--trials", "0"], "--trials = 0 out of range [1, 100000]"),
    (["--b-ratio", "0.5"], "--b-ratio '0.5': expected two numbers LO,HI (e.g. 0.5,2)"),
    (["--b-ratio", "0.5,0.9"], "--b-ratio (high end) = 0.9 out of range [1, 1000]"),
    (["--phase-margin", "90"], "--phase-margin = 90.0 out of range [0, 90) deg"),
    (["--controller", "nn_adrc"], "--controller 'nn_adrc': gimbal tune tunes the ADRC's gains"),
    (["--controllers-table", "missing.toml"], "--controllers-table missing.toml: no such file"),
    (["--draws", "-1"], "--draws = -1 out of range [0, 1000]"),
])
def test_bad_options_are_refused_naming_the_option(tmp_path, capsys, args, message) -> None:
    assert main(["tune", "example1", "--out", str(tmp_path / "t"), *args]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "t").exists()


def _without_numbers(data: dict) -> list:
    """The trials in order without their numbers (a resumed study numbers its re-asked
    trials after the failed ones)."""
    return [{k: v for k, v in t.items() if k != "number"} for t in data["trials"]]


def test_a_killed_tuning_resumes_to_the_uninterrupted_result(tmp_path) -> None:
    """A real interruption: the command is killed (SIGKILL) once trials are stored."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    small = ("--draws", "0", "--no-example2", "--batch-size", "2")
    cmd = [sys.executable, "-m", "scenarios.cli",
           *_tune_cmd(tmp_path / "killed", *small, trials=8)]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    journal = tmp_path / "killed" / "study.journal"
    deadline = time.monotonic() + 300
    def stored() -> int:
        try:
            return len(completed_trials(load_study(journal.parent)))
        except ParameterError:          # not created yet, or its first record not written
            return 0

    while time.monotonic() < deadline and proc.poll() is None:
        if stored() >= 3:
            break
        time.sleep(0.1)
    assert proc.poll() is None, "the tuning ended before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    kept = len(completed_trials(load_study(journal.parent)))
    assert 3 <= kept < 8
    assert subprocess.run(cmd, env=env, capture_output=True).returncode == 0
    assert main(_tune_cmd(tmp_path / "whole", *small, trials=8)) == 0
    a = json.loads((tmp_path / "killed" / "tune.json").read_text())
    b = json.loads((tmp_path / "whole" / "tune.json").read_text())
    assert a["trials_complete"] == b["trials_complete"] == 8
    assert _without_numbers(a) == _without_numbers(b)
    assert a["chosen"]["params"] == b["chosen"]["params"]
    assert a["chosen"]["result"] == b["chosen"]["result"]


def test_a_tuning_on_dask_workers_equals_the_in_process_one(tmp_path) -> None:
    small = ("--draws", "0", "--no-example2")
    assert main(_tune_cmd(tmp_path / "serial", *small)) == 0
    assert main(_tune_cmd(tmp_path / "dask", *small, "--workers", "2")) == 0
    a = json.loads((tmp_path / "serial" / "tune.json").read_text())
    b = json.loads((tmp_path / "dask" / "tune.json").read_text())
    assert a["trials"] == b["trials"]          # exactly: the same code on the same inputs


def test_the_conditions_and_the_study_are_keyed_by_the_scenarios_contents(tmp_path) -> None:
    """Two scenarios of one name and file that differ in a table give other set-ups and
    another tuning identity (a resume would mix two problems)."""
    from scenarios.tuning import Condition, _setup

    base = _settings().scenario
    delayed = base.with_changes(timing={"delay_steps": 2})
    assert _setup(Condition("nominal", delayed)).loop_config.delay_steps == 2
    assert _setup(Condition("nominal", base)).loop_config.delay_steps == \
        base.timing["delay_steps"] != 2
    ident = _settings().identity()
    scaled = base.with_changes(plant={"disturbance_scale": [0.5, 1.0]},
                               reference={"amplitude_deg": [1.0, 1.0]})
    assert TuneSettings(scaled, draws=0, example2_plant=False).identity() != ident
    assert _settings().identity() == ident
    run_tuning(_settings(trials=2, batch_size=2), tmp_path, evaluate=analytic)
    with pytest.raises(ValueError, match=r"other settings \(conditions differ\)"):
        run_tuning(TuneSettings(scaled, trials=2, batch_size=2, draws=0,
                                example2_plant=False), tmp_path, evaluate=analytic)


def test_draws_on_a_scenario_without_the_campaigns_quantities_are_refused() -> None:
    """The robustness campaign draws the base motion's seed, which a flight log lacks:
    refused before any trial, naming --draws and the target."""
    from codegen.validation import ParameterError
    from scenarios.tuning import build_conditions

    flight = load_scenario("example1_flight")
    with pytest.raises(ParameterError, match=r"--draws 3: .*base_motion\.seed.*"
                                             r"example1_flight.*--draws 0"):
        build_conditions(flight, 3)
    assert [c.name for c in build_conditions(flight, 0)] == ["nominal", "example2_plant"]


def test_an_unstable_scenario_tuning_still_gets_its_report(tmp_path, capsys) -> None:
    """The scenario's own tuning (trial 0) with omega_o = 5000 rad/s: its forward-Euler ESO
    is unstable in discrete mode (omega_o dt = 5 > 1), so it is not simulated and its figures
    are missing; the outputs are written all the same, the missing ones as n/a / unstable."""
    from adaptive.hardware import TABLE_DIR

    table = tmp_path / "c.toml"
    table.write_text((TABLE_DIR / "controllers.toml").read_text().replace("omega_o = 50.0",
                                                                          "omega_o = 5000.0"))
    out = tmp_path / "tune"
    assert main(_tune_cmd(out, "--controllers-table", str(table), "--draws", "0",
                          "--no-example2", trials=6)) == 0
    data = json.loads((out / "tune.json").read_text())
    legacy = data["legacy"]["result"]
    assert not legacy["simulated"] and legacy["ms"] is None
    assert not legacy["robustness"]["discrete"]["azimuth"]["stable"]
    report = (out / "report.md").read_text()
    section = report.split("## The scenario's own tuning")[1]
    assert "largest Ms inf (unstable)" in section and "| nominal | n/a | n/a |" in section
    row = next(line for line in section.splitlines() if line.startswith("| azimuth | discrete"))
    assert "unstable" in row and "inf" not in row      # its missing margins are not inf
    assert (out / "controllers.toml").is_file()
    assert "largest Ms inf (unstable)" in capsys.readouterr().out
