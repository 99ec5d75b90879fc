"""Table III against a tuned baseline: Examples 1 and 2, both timing modes, IMU-fed and not.

For each ADRC table -- ``legacy`` (the shipped one), ``tuned`` (``--tuned``, the
``controllers.toml`` of ``gimbal tune``) and ``mistuned`` (the tuned one with every observer
at half its bandwidth and ``b0`` doubled) -- and each case (example, configuration of
``gimbal reproduce``: IMU-fed or base not fed, timing mode), the ADRC's own net is trained on
the example's training scenario run with that table in the case's mode (``--net-mode`` for
another; :func:`scenarios.adaptation.train_scenario_net`: ``gimbal train``'s settings,
cached), and the case's scenario runs ``adrc`` (with its floor), ``nn_adrc`` with that net,
``ctm_adrc`` and, on Example 2, the ``nn_adrc_old`` role (the Example-1 net of the same table
and mode, as Table IV runs it). The training scenarios are the ones ``gimbal reproduce`` and
the scenarios' roles name: the configuration's Example-1 net, and the net Example 2's offline
switch goes to. A training run its checks refuse (a drive above its share of the torque
limit, ...) is printed and recorded under the case's ``refused``, and the controllers that
need that net are left out. Prints one line per case and table and writes everything to
``--json``.

    python benchmarks/table3_tuned.py --tuned runs/tune_example1/controllers.toml \\
        --json runs/table3_tuned.json
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

from codegen.validation import ParameterError, read_table
from scenarios import load_scenario
from scenarios.adaptation import train_scenario_net
from scenarios.reproduce import CONFIGURATIONS, Configuration
from scenarios.runner import run_scenario, setup_scenario
from scenarios.tune_outputs import toml_text

EXAMPLES = ("example1", "example2")
MODES = ("continuous", "discrete")
TABLES = ("legacy", "tuned", "mistuned")
#: Controllers run besides ``adrc`` (whose floor is the case's floor).
ASSISTED = ("nn_adrc", "ctm_adrc")


def mistuned(table: Path, folder: Path) -> Path:
    """``table`` with each axis's ``omega_o`` halved and ``b0`` doubled, written in ``folder``."""
    raw = read_table(table)
    for ax in ("azimuth", "elevation"):
        entry = raw["adrc"][ax]
        raw["adrc"][ax] = {**entry, "omega_o": entry["omega_o"] / 2, "b0": entry["b0"] * 2}
    path = folder / "mistuned.toml"
    path.write_text(toml_text(raw, f"{table} with omega_o / 2 and b0 x 2"))
    return path


def own_net(example: str, config: Configuration) -> str:
    """The training scenario of the net trained on ``example``'s plant in ``config``: the
    configuration's Example-1 net, or the net Example 2's offline-switch role goes to."""
    if example == "example1":
        return config.example1_net
    roles = load_scenario(f"{example}{config.suffix}").roles
    return next(r["switch"]["weights"] for r in roles.values() if "switch" in r)


def train_nets(table: Path, config: Configuration, mode: str, examples: list[str]
               ) -> tuple[dict[str, Path], dict[str, str]]:
    """The nets of ``table`` in ``mode`` for ``examples`` (and the Example-1 net, which
    Example 2's ``nn_adrc_old`` role runs), by training scenario, and the training runs
    refused (a drive above its share of the torque limit, ...) with their messages."""
    nets, refused = {}, {}
    for name in dict.fromkeys(own_net(e, config) for e in ("example1", *examples)):
        try:
            nets[name] = train_scenario_net(load_scenario(name).with_controllers_table(
                table, "--tuned").with_changes(timing={"mode": mode}))
        except ParameterError as exc:
            refused[name] = str(exc)
            print(f"no {name} net: {exc}", flush=True)
    return nets, refused


def run_case(example: str, config: Configuration, mode: str, table: Path,
             nets: dict[str, Path]) -> dict[str, Any]:
    """MTE and floor of the case's controllers; ``nets`` maps training scenarios to this
    table's and mode's nets (the roles' too); a controller whose net is missing is left
    out."""
    sc = load_scenario(f"{example}{config.suffix}").with_controllers_table(
        table, "--tuned").with_changes(timing={"mode": mode})
    setup = setup_scenario(sc)
    own = nets.get(own_net(example, config))
    assisted = [c for c in ASSISTED if own is not None or c != "nn_adrc"]
    roles = [r for r in sc.roles if sc.roles[r]["weights"] in nets and "switch" not in
             sc.roles[r] and not sc.roles[r]["online"]]
    runs = run_scenario(sc, ["adrc"], setup=setup)
    runs.update(run_scenario(sc, [*assisted, *roles], setup=setup, with_floor=False,
                             weights=own, nets=nets))
    row: dict[str, Any] = {c: r.metrics["mte_deg"] for c, r in runs.items()}
    row["floor"] = runs["adrc"].metrics["floor_mte_deg"]
    row["status"] = {c: r.metrics["status"] for c, r in runs.items()}
    return row


def main() -> None:
    """Train the nets each case needs, run the cases, print and write them."""
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tuned", required=True, help="controllers.toml of a gimbal tune")
    ap.add_argument("--examples", default=",".join(EXAMPLES))
    ap.add_argument("--configs", default=",".join(c.suffix or "base" for c in CONFIGURATIONS),
                    help="configurations by suffix (_imu) or base (not fed)")
    ap.add_argument("--modes", default=",".join(MODES))
    ap.add_argument("--tables", default=",".join(TABLES))
    ap.add_argument("--net-mode", choices=["run", *MODES], default="run",
                    help="timing mode of the nets' training runs (default: the case's)")
    ap.add_argument("--json", help="write the numbers to this file")
    args = ap.parse_args()
    by_name = {c.suffix or "base": c for c in CONFIGURATIONS}
    configs = [by_name[c] for c in args.configs.split(",")]
    examples, modes = args.examples.split(","), args.modes.split(",")
    t0 = time.perf_counter()
    out: dict[str, Any] = {"tuned": args.tuned, "cases": []}
    with tempfile.TemporaryDirectory() as tmp:
        paths = {"legacy": load_scenario("example1").controllers_table,
                 "tuned": Path(args.tuned), "mistuned": mistuned(Path(args.tuned), Path(tmp))}
        for label in args.tables.split(","):
            for config in configs:
                for mode in modes:
                    net_mode = mode if args.net_mode == "run" else args.net_mode
                    nets, refused = train_nets(paths[label], config, net_mode, examples)
                    for example in examples:
                        row = run_case(example, config, mode, paths[label], nets)
                        case = {"example": example, "config": config.suffix or "base",
                                "mode": mode, "table": label, "row": row,
                                "net_mode": net_mode, "refused": refused,
                                "nets": {k: str(v) for k, v in nets.items()}}
                        out["cases"].append(case)
                        print(f"{example}{config.suffix} {mode} {label}: " + " ".join(
                            f"{c} {v['azimuth']:.4f}/{v['elevation']:.4f}"
                            for c, v in row.items() if c != "status")
                            + f" ({time.perf_counter() - t0:.0f} s)", flush=True)
                        if args.json:     # written as it goes: a stopped run keeps its cases
                            Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
