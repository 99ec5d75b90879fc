"""``gimbal reproduce --out DIR``: the paper end to end, Tables III and IV beside its numbers.

1. The nets: the Example-1 net (``training`` scenario) and the Example-2 net
   (``training_example2``), trained with ``gimbal train``'s settings or reused from the cache
   when a valid net of the same data, settings and seed is there
   (:func:`scenarios.adaptation.resolve_weights`).
2. ``example1`` with ADRC, CTM-ADRC and NN-ADRC (Example-1 net) -> ``DIR/example1``.
3. ``example2`` with its five controllers (ADRC, CTM-ADRC, the old net, the paper's offline
   switch at 3 s, the online trainer) -> ``DIR/example2``.
4. ``example2_switch`` (the plant switches at 3 s; only the online trainer adapts) ->
   ``DIR/example2_switch``.

Each run is ``gimbal run`` (``metrics.json``, signals, figures in its folder). Then Tables III
and IV (MTE and % decrease against ADRC per controller and axis, the paper's azimuth numbers
beside them, the online controller's adapted MTE and the switch scenario's recovery time) are
printed and written to ``DIR/tables.md`` and ``DIR/tables.json``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from analysis.adaptation_report import PAPER_TABLE_III, PAPER_TABLE_IV, paper_table

from .adaptation import resolve_weights

__all__ = ["reproduce", "STEPS"]

#: (scenario, controllers or None for the scenario's own) in the order they run.
STEPS: tuple[tuple[str, list[str] | None], ...] = (
    ("example1", ["adrc", "ctm_adrc", "nn_adrc"]),
    ("example2", None),
    ("example2_switch", None),
)


def _notes(metrics: dict[str, Any]) -> dict[str, str]:
    notes = {}
    for name, m in metrics.items():
        parts = []
        if "mte_deg_adapted" in m:
            a, w = m["mte_deg_adapted"], m["adapted_window_s"]
            parts.append(f"adapted ({w[0]:g}-{w[1]:g} s) az {a['azimuth']:.4f} / el "
                         f"{a['elevation']:.4f}")
        if "recovery_s" in m:
            rec = m["recovery_s"]
            parts.append("recovery " + " / ".join(
                "never" if rec[ax] is None else f"{rec[ax]:.1f} s" for ax in rec))
        if "online" in m:
            o = m["online"]
            parts.append(f"{o['accepted']}/{o['updates']} updates accepted")
        notes[name] = "; ".join(parts)
    return notes


def reproduce(out: Path, run: Callable[[list[str]], int], quiet: bool = False) -> dict[str, Any]:
    """Run the steps above; ``run(argv)`` is ``gimbal``'s entry point (one ``gimbal run``).

    Returns the tables as data (also written to ``DIR/tables.json``).

    Raises
    ------
    RuntimeError
        If a run fails (its exit code and scenario are named).
    """
    t0 = time.perf_counter()
    n_steps = 1 + len(STEPS)
    print(f"[1/{n_steps}] NN compensators (trained, or reused from the cache)", flush=True)
    nets = {name: resolve_weights(name) for name in ("training", "training_example2")}
    for name, path in nets.items():
        print(f"  {name}: {path}")
    metrics: dict[str, dict[str, Any]] = {}
    for i, (scenario, controllers) in enumerate(STEPS, start=2):
        print(f"[{i}/{n_steps}] {scenario} ({time.perf_counter() - t0:.0f} s so far)",
              flush=True)
        argv = ["run", scenario, "--out", str(out / scenario), "--weights",
                str(nets["training"])]
        if controllers:
            argv += ["--controllers", ",".join(controllers)]
        if quiet:
            argv.append("--quiet")
        code = run(argv)
        if code not in (0,):
            raise RuntimeError(f"gimbal {' '.join(argv)} exited with code {code}")
        metrics[scenario] = json.loads((out / scenario / "metrics.json").read_text())
    tables = {
        "table_iii": paper_table("Table III: Example 1", metrics["example1"]["controllers"],
                                 PAPER_TABLE_III),
        "table_iv": paper_table("Table IV: Example 2", metrics["example2"]["controllers"],
                                PAPER_TABLE_IV, extra=_notes(metrics["example2"]["controllers"])),
        "switch": paper_table("Example 2 switch at 3 s (no paper counterpart)",
                              metrics["example2_switch"]["controllers"], {},
                              extra=_notes(metrics["example2_switch"]["controllers"])),
    }
    text = "\n\n".join(tables.values()) + "\n"
    print("\n" + text)
    (out / "tables.md").write_text(text)
    data = {"tables_markdown": tables, "wall_s": time.perf_counter() - t0,
            "nets": {k: str(v) for k, v in nets.items()},
            "metrics": {k: v["controllers"] for k, v in metrics.items()}}
    (out / "tables.json").write_text(json.dumps(data, indent=2))
    print(f"wrote {out}/tables.md, tables.json and {', '.join(s for s, _ in STEPS)}/ "
          f"({time.perf_counter() - t0:.0f} s)")
    return data
