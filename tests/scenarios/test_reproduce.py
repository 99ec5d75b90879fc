"""``gimbal reproduce``: both configurations, their nets, run folders and tables.

The orchestration is tested with a stand-in for ``gimbal run`` (it writes a ``metrics.json``
of known numbers per scenario) and stand-in nets, so no net is trained and nothing is
simulated; one short end-to-end pass runs the real ``gimbal run`` on 0.2 s of each IMU-fed
scenario with a seeded stand-in net (the compiled loops are cached; the base-not-fed runs are
the same code on other scenario files, which the scenario smoke test runs).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from adaptive.nn import MlpCompensator, save_compensator
from analysis.adaptation_report import PAPER_TABLE_III, PAPER_TABLE_IV, paper_table
from scenarios import adaptation, reproduce
from scenarios.cli import main
from scenarios.runner import controller_table
from scenarios.scenario import load_scenario

pytestmark = pytest.mark.filterwarnings("ignore::codegen.params.NonphysicalInertiaWarning")
SCENARIOS = ["example1_imu", "example2_imu", "example2_switch_imu",
             "example1", "example2", "example2_switch"]
NETS = {"training_imu", "training_example2_imu", "training", "training_example2"}


def fake_metrics(scenario: str, controllers: list[str]) -> dict:
    """Per controller an MTE that names the scenario (IMU runs 1e-3 deg lower) and its row."""
    imu = scenario.endswith("_imu")
    out = {}
    for i, name in enumerate(controllers):
        mte = {"azimuth": 0.1 - 0.01 * i - (1e-3 if imu else 0.0),
               "elevation": 0.05 - 0.005 * i}
        out[name] = {"mte_deg": mte}
        if name.startswith("nn_adrc_"):
            out[name]["mte_deg_adapted"] = {"azimuth": 0.5 * mte["azimuth"],
                                            "elevation": 0.5 * mte["elevation"]}
            out[name]["adapted_window_s"] = [5.0, 10.0]
    return {"scenario": scenario, "controllers": out}


@pytest.fixture
def stand_ins(monkeypatch, tmp_path):
    """Weights named by training scenario; ``gimbal run`` replaced by a recorder."""
    resolved: list[str] = []

    def resolve(ref, nets=None):
        resolved.append(ref)
        return tmp_path / f"{ref}.safetensors"

    monkeypatch.setattr(reproduce, "resolve_weights", resolve)
    calls: list[list[str]] = []

    def run(argv):
        calls.append(argv)
        scenario = argv[1]
        out = tmp_path / "out" / scenario
        out.mkdir(parents=True)
        if "--controllers" in argv:
            ctrls = argv[argv.index("--controllers") + 1].split(",")
        else:
            ctrls = list(load_scenario(scenario).controllers)
        (out / "metrics.json").write_text(json.dumps(fake_metrics(scenario, ctrls)))
        return 0

    return resolved, calls, run


def test_both_configurations_run_with_their_own_nets(stand_ins, tmp_path, capsys):
    resolved, calls, run = stand_ins
    data = reproduce.reproduce(tmp_path / "out", run, quiet=True)
    assert [c[1] for c in calls] == SCENARIOS                  # the IMU-fed runs first
    assert set(resolved) == NETS and len(resolved) == len(NETS)  # each net resolved once
    for argv in calls:
        net = "training_imu" if argv[1].endswith("_imu") else "training"
        if argv[1].startswith("example1"):     # plain nn_adrc: the configuration's net
            assert argv[argv.index("--weights") + 1] == str(tmp_path / f"{net}.safetensors")
        else:                                  # roles only: they load their own nets
            assert "--weights" not in argv
        assert argv[argv.index("--out") + 1] == str(tmp_path / "out" / argv[1])
        assert "--quiet" in argv
    assert calls[0][calls[0].index("--controllers") + 1] == "adrc,ctm_adrc,nn_adrc"
    assert calls[3][calls[3].index("--controllers") + 1] == "adrc,ctm_adrc,nn_adrc"
    for scenario in SCENARIOS:
        assert (tmp_path / "out" / scenario / "metrics.json").is_file()
    assert set(data["metrics"]) == set(SCENARIOS)
    assert data["nets"] == {n: str(tmp_path / f"{n}.safetensors") for n in NETS}


def test_roles_of_the_imu_scenarios_name_the_imu_nets():
    imu, plain = reproduce.CONFIGURATIONS
    assert imu.nets() == ["training_imu", "training_example2_imu"]
    assert plain.nets() == ["training", "training_example2"]


def test_tables_of_both_configurations_imu_first_the_old_ones_unchanged(stand_ins, tmp_path):
    _, _, run = stand_ins
    data = reproduce.reproduce(tmp_path / "out", run, quiet=True)
    tables = data["tables_markdown"]
    assert list(tables) == ["table_iii_imu", "table_iv_imu", "switch_imu",
                            "table_iii", "table_iv", "switch"]
    text = (tmp_path / "out" / "tables.md").read_text()
    assert text == "\n\n".join(tables.values()) + "\n"
    assert text.index("Table III: Example 1, IMU-fed CTM (example1_imu)") < text.index(
        "### Table III: Example 1\n")
    # The base-not-fed tables are those gimbal reproduce printed before: same titles, rows.
    m = {s: fake_metrics(s, c)["controllers"] for s, c in (
        ("example1", ["adrc", "ctm_adrc", "nn_adrc"]),)}
    assert tables["table_iii"] == paper_table("Table III: Example 1", m["example1"],
                                              PAPER_TABLE_III)
    assert tables["table_iv"].startswith("### Table IV: Example 2\n")
    assert tables["switch"].startswith("### Example 2 switch at 3 s (no paper counterpart)\n")
    # Numbers: the IMU-fed nn_adrc row of Table III, 0.079 / 0.04 deg against 0.099 / 0.05.
    row = next(line for line in tables["table_iii_imu"].splitlines()
               if line.startswith("| nn_adrc |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1:7] == ["0.0790", "0.0400", "20.2 %", "20.0 %", "0.02", "76 %"]
    row4 = next(line for line in tables["table_iv_imu"].splitlines()
                if line.startswith("| nn_adrc_offline |"))
    assert "0.023 | 85.4 %" in row4 and "adapted (5-10 s) az 0.0345 / el 0.0175" in row4
    assert PAPER_TABLE_IV["nn_adrc_offline"] == (0.023, 85.4)


def test_a_failing_run_is_named(stand_ins, tmp_path):
    _, _, run = stand_ins

    def failing(argv):
        return 3 if argv[1] == "example2_imu" else run(argv)

    with pytest.raises(RuntimeError, match=r"gimbal run example2_imu .* exited with code 3"):
        reproduce.reproduce(tmp_path / "out", failing, quiet=True)


def test_end_to_end_on_short_runs(monkeypatch, tmp_path):
    """The real ``gimbal run`` of the IMU-fed steps (0.2 s each) with a seeded stand-in net:
    the tables read what the runs write."""
    net = MlpCompensator(seed=0)
    a, w = np.deg2rad(5.0), 2 * np.pi
    net.set_normalisation(np.zeros(6), [a, a, a * w, a * w, a * w * w, a * w * w],
                          np.zeros(2), [0.5, 0.5])
    path = save_compensator(tmp_path / "net.safetensors", net, {"what": "test stand-in"})
    resolved: list[str] = []

    def resolve(ref, nets=None):
        resolved.append(ref)
        return path

    monkeypatch.setattr(reproduce, "resolve_weights", resolve)
    monkeypatch.setattr(adaptation, "resolve_weights", resolve)
    monkeypatch.setattr(reproduce, "CONFIGURATIONS", reproduce.CONFIGURATIONS[:1])
    imu = SCENARIOS[:3]

    def short(argv):
        return main([*argv, "--duration", "0.2", "--csv", "none"])

    out = tmp_path / "out"
    data = reproduce.reproduce(out, short, quiet=True)
    assert set(resolved) == {"training_imu", "training_example2_imu"}
    assert list(data["tables_markdown"]) == ["table_iii_imu", "table_iv_imu", "switch_imu"]
    for scenario in imu:
        m = json.loads((out / scenario / "metrics.json").read_text())
        assert m["scenario"] == scenario
        ctrls = m["controllers"]
        assert ("nn_adrc" in ctrls) == scenario.startswith("example1")
        for c in ctrls.values():
            assert 0.0 < c["mte_deg"]["azimuth"] < 0.5
    assert "Table IV: Example 2, IMU-fed CTM (example2_imu)" in data["tables_markdown"][
        "table_iv_imu"]


@pytest.mark.parametrize("name", ["example2", "example2_switch", "training_example2"])
def test_imu_scenarios_are_their_base_scenarios_with_the_imu_fed_to_every_ctm(name):
    plain, imu = load_scenario(name), load_scenario(f"{name}_imu")
    ref = load_scenario("training_imu" if name.startswith("training") else "example1_imu")
    assert imu.sensors["imu"] == {**ref.sensors["imu"], "seed": imu.sensors["imu"]["seed"]}
    assert imu.controller_overrides == {"adrc": {"feed_base_motion": True}}
    for field in ("duration", "controllers", "plant", "nominal", "timing", "reference",
                  "base_motion", "switch"):
        assert getattr(imu, field) == getattr(plain, field), field
    # the IMU-fed trainer also replays its candidates in closed loop (README: biased where
    # the base is not fed)
    replay = {"replay_s", "replay_margin"}
    assert {k: v for k, v in imu.online.items() if k not in replay} == plain.online
    assert not replay & set(plain.online) and (not imu.online or replay <= set(imu.online))
    assert imu.sensors["noise_seed"] == plain.sensors["noise_seed"]
    for ctrl in imu.controllers:
        base = imu.roles[ctrl]["controller"] if ctrl in imu.roles else ctrl
        table = controller_table(base, imu)
        assert table.get("adrc", table)["feed_base_motion"] is True, ctrl
    # the roles are the base scenario's, their nets from the IMU training scenarios
    assert set(imu.roles) == set(plain.roles)
    for role, table in imu.roles.items():
        old = plain.roles[role]
        assert table["weights"] == f"{old['weights']}_imu"
        if "switch" in old:
            assert table["switch"] == {**old["switch"], "weights": f"{old['switch']['weights']}_imu"}
