"""``gimbal reproduce --out DIR``: the paper end to end, Tables III and IV beside its numbers.

Two configurations (:data:`CONFIGURATIONS`), each the same three runs:

- **IMU-fed** (first: what a stabilised gimbal measures): the base motion measured by an IMU
  and fed to every controller's CTM, nets from the IMU training scenarios (``training_imu``,
  ``training_example2_imu``); scenarios ``example1_imu``, ``example2_imu``,
  ``example2_switch_imu``.
- **base not fed** (the paper's set-up): nets from ``training`` and ``training_example2``;
  scenarios ``example1``, ``example2``, ``example2_switch``.

1. The nets: every training scenario a configuration names (its Example-1 net and its
   scenarios' roles' weights), trained with ``gimbal train``'s settings or reused from the
   cache when a valid net of the same data, settings and seed is there
   (:func:`scenarios.adaptation.resolve_weights`).
2. Per configuration, :data:`STEPS`: Example 1 with ADRC, CTM-ADRC and NN-ADRC (the
   configuration's Example-1 net), Example 2 with its five controllers (ADRC, CTM-ADRC, the old
   net, the paper's offline switch at 3 s, the online trainer) and the switch scenario (the
   plant switches at 3 s; only the online trainer adapts), each -> ``DIR/<scenario>``.

Each run is ``gimbal run`` (``metrics.json``, signals, figures in its folder). Then Tables III
and IV (MTE and % decrease against ADRC per controller and axis, the paper's azimuth numbers
beside them, the online controller's adapted MTE and the switch scenario's recovery time) of
both configurations, the IMU-fed one first, are printed and written to ``DIR/tables.md`` and
``DIR/tables.json``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from analysis.adaptation_report import PAPER_TABLE_III, PAPER_TABLE_IV, paper_table

from .adaptation import resolve_weights
from .scenario import load_scenario

__all__ = ["reproduce", "STEPS", "CONFIGURATIONS", "Configuration"]


@dataclass(frozen=True)
class Configuration:
    """One configuration of the tables."""

    suffix: str
    """Appended to each step's scenario name (``"_imu"``: ``example1_imu``, ...)."""
    example1_net: str
    """Training scenario of the net plain ``nn_adrc`` runs with (``--weights``)."""
    label: str
    """Added to the tables' titles (empty: the titles as they stand)."""

    def scenarios(self) -> list[str]:
        """The configuration's scenarios in the order they run."""
        return [f"{name}{self.suffix}" for name, _ in STEPS]

    def nets(self) -> list[str]:
        """Training scenarios whose nets the runs use: the Example-1 net, then the roles'
        weights (start nets and offline switches), each once."""
        refs = [self.example1_net]
        for name in self.scenarios():
            for role in load_scenario(name).roles.values():
                refs += [role["weights"], *([role["switch"]["weights"]] if "switch" in role
                                            else [])]
        return list(dict.fromkeys(refs))


#: (scenario, controllers or None for the scenario's own) in the order they run.
STEPS: tuple[tuple[str, list[str] | None], ...] = (
    ("example1", ["adrc", "ctm_adrc", "nn_adrc"]),
    ("example2", None),
    ("example2_switch", None),
)
#: The IMU-fed configuration first, then the paper's (base not fed).
CONFIGURATIONS: tuple[Configuration, ...] = (
    Configuration("_imu", "training_imu", "IMU-fed CTM"),
    Configuration("", "training", ""),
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


def _tables(config: Configuration, metrics: dict[str, dict[str, Any]]) -> dict[str, str]:
    """Tables III, IV and the switch table of one configuration, keyed ``table_iii<suffix>``."""
    def title(text: str, scenario: str) -> str:
        return f"{text}, {config.label} ({scenario})" if config.label else text

    e1, e2, sw = (metrics[s]["controllers"] for s in config.scenarios())
    s1, s2, s3 = config.scenarios()
    return {
        f"table_iii{config.suffix}": paper_table(title("Table III: Example 1", s1), e1,
                                                 PAPER_TABLE_III),
        f"table_iv{config.suffix}": paper_table(title("Table IV: Example 2", s2), e2,
                                                PAPER_TABLE_IV, extra=_notes(e2)),
        f"switch{config.suffix}": paper_table(
            title("Example 2 switch at 3 s (no paper counterpart)", s3), sw, {},
            extra=_notes(sw)),
    }


def reproduce(out: Path, run: Callable[[list[str]], int], quiet: bool = False) -> dict[str, Any]:
    """Run the steps above; ``run(argv)`` is ``gimbal``'s entry point (one ``gimbal run``).

    Returns the tables as data (also written to ``DIR/tables.json``).

    Raises
    ------
    RuntimeError
        If a run fails (its exit code and scenario are named).
    """
    t0 = time.perf_counter()
    runs = [(c, s, ctrls) for c in CONFIGURATIONS
            for s, (_, ctrls) in zip(c.scenarios(), STEPS, strict=True)]
    n_steps = 1 + len(runs)
    print(f"[1/{n_steps}] NN compensators (trained, or reused from the cache)", flush=True)
    names = list(dict.fromkeys(n for c in CONFIGURATIONS for n in c.nets()))
    nets = {name: resolve_weights(name) for name in names}
    for name, path in nets.items():
        print(f"  {name}: {path}")
    metrics: dict[str, dict[str, Any]] = {}
    for i, (config, scenario, controllers) in enumerate(runs, start=2):
        print(f"[{i}/{n_steps}] {scenario} ({time.perf_counter() - t0:.0f} s so far)",
              flush=True)
        argv = ["run", scenario, "--out", str(out / scenario)]
        if controllers:
            argv += ["--controllers", ",".join(controllers)]
        if "nn_adrc" in (controllers or load_scenario(scenario).controllers):
            argv += ["--weights", str(nets[config.example1_net])]   # roles load their own
        if quiet:
            argv.append("--quiet")
        code = run(argv)
        if code not in (0,):
            raise RuntimeError(f"gimbal {' '.join(argv)} exited with code {code}")
        metrics[scenario] = json.loads((out / scenario / "metrics.json").read_text())
    tables = {k: v for c in CONFIGURATIONS for k, v in _tables(c, metrics).items()}
    text = "\n\n".join(tables.values()) + "\n"
    print("\n" + text)
    (out / "tables.md").write_text(text)
    data = {"tables_markdown": tables, "wall_s": time.perf_counter() - t0,
            "nets": {k: str(v) for k, v in nets.items()},
            "metrics": {k: v["controllers"] for k, v in metrics.items()}}
    (out / "tables.json").write_text(json.dumps(data, indent=2))
    print(f"wrote {out}/tables.md, tables.json and {', '.join(s for _, s, _ in runs)}/ "
          f"({time.perf_counter() - t0:.0f} s)")
    return data
