"""Table III against a tuned baseline: Example 1 (base not fed), both timing modes.

For the shipped ADRC, a tuned one (``--tuned DIR/controllers.toml`` of ``gimbal tune``) and
that tuning mistuned (observers at half their bandwidth, ``b0`` doubled), each with its own
net (``gimbal train``'s recipe on the ``training`` scenario run with that table, continuous
mode), prints the MTE of ``adrc``, ``nn_adrc`` and ``ctm_adrc`` and the ADRC's floor, and
writes them to ``--json``. The cache's ``nn/latest.json`` (``gimbal run``'s default net) is
left as it was.

    python benchmarks/table3_tuned.py --tuned runs/tune_example1/controllers.toml
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from adaptive.nn import LmConfig, TrainingConfig
from codegen.validation import read_table
from scenarios import load_scenario
from scenarios.runner import run_scenario
from scenarios.training import collect_training_set, nn_cache_dir, train
from scenarios.tune_outputs import toml_text


def mistuned(table: Path, folder: Path) -> Path:
    """``table`` with each axis's ``omega_o`` halved and ``b0`` doubled, written in ``folder``."""
    raw = read_table(table)
    for ax in ("azimuth", "elevation"):
        entry = raw["adrc"][ax]
        raw["adrc"][ax] = {**entry, "omega_o": entry["omega_o"] / 2, "b0": entry["b0"] * 2}
    path = folder / "mistuned.toml"
    path.write_text(toml_text(raw, f"{table} with omega_o / 2 and b0 x 2"))
    return path


def main() -> None:
    """Train the three nets, run the rows, print and write them."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--tuned", required=True, help="controllers.toml of a gimbal tune")
    ap.add_argument("--json", help="write the numbers to this file")
    args = ap.parse_args()
    latest = nn_cache_dir() / "latest.json"
    saved = latest.read_text() if latest.is_file() else None
    out: dict[str, dict] = {}
    try:
        with tempfile.TemporaryDirectory() as tmp:
            tables = {"shipped": load_scenario("example1").controllers_table,
                      "tuned": Path(args.tuned), "mistuned": mistuned(Path(args.tuned),
                                                                      Path(tmp))}
            for label, table in tables.items():
                sc = load_scenario("training").with_controllers_table(table, "--tuned")
                data, _ = collect_training_set(sc)
                net = train(data, TrainingConfig(stride=10, lm=LmConfig(max_iter=200)), 0)
                out[label] = {"weights": str(net.weights)}
                for mode in ("continuous", "discrete"):
                    ex = load_scenario("example1").with_controllers_table(
                        table, "--tuned").with_changes(timing={"mode": mode})
                    runs = run_scenario(ex, ["adrc", "nn_adrc", "ctm_adrc"],
                                        weights=net.weights)
                    row = {c: r.metrics["mte_deg"] for c, r in runs.items()}
                    row["floor"] = runs["adrc"].metrics["floor_mte_deg"]
                    out[label][mode] = row
                    print(label, mode, " ".join(
                        f"{c} {v['azimuth']:.4f}/{v['elevation']:.4f}" for c, v in row.items()),
                        flush=True)
    finally:
        if saved is not None:
            latest.write_text(saved)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
