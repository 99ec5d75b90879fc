"""The fault campaign's report: each controller against the ADRC under the same fault.

For a campaign that varies variants (:mod:`scenarios.campaign_variants`) and runs ``adrc``,
:func:`fault_ratios` gives per variant and assisted controller the worst ratio over its runs
(scenarios x timing modes) and both axes of

* ``peak_meas``: the peak measured error (10 ms sliding mean of ``|ref - y|``,
  :mod:`analysis.fault_metrics`),
* ``peak_true``: the same of the true error ``|ref - q|``,
* ``mte``: the MTE,

to the ADRC's in the same run, with the slowest time from the fault to the first monitor
trip (None: no trip) and the most trips; and the worst of each ratio over the campaign. A
controller that diverged where the ADRC did not counts as an infinite ratio; a run whose ADRC
did not finish is left out (counted).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .campaign import Campaign
from .campaign_results import CampaignResults
from .campaign_variants import split_case

__all__ = ["fault_ratios", "fault_lines", "RATIOS", "RATIO_LIMIT"]

#: Ratio name -> metric of the results table.
RATIOS = {"peak_meas": "peak_err_meas_deg", "peak_true": "peak_err_true_deg",
          "mte": "mte_deg"}
#: The bound the ratios are judged against (printed beside them).
RATIO_LIMIT = 1.1


def _number(x: float) -> float | None:
    return None if math.isnan(x) else float(x)


def fault_ratios(campaign: Campaign, res: CampaignResults, rows: NDArray[np.intp]
                 ) -> dict[str, Any] | None:
    """The ratios block of ``summary.json`` (None for a campaign without variants or ADRC)."""
    var = next((v for v in campaign.variables if "variant" in v.targets), None)
    if var is None or "adrc" not in campaign.controllers:
        return None
    cases = res.values[var.name][rows]
    adrc = res.metrics["adrc"]
    out: dict[str, Any] = {"limit": RATIO_LIMIT, "variants": {}}
    worst: dict[str, dict[str, Any]] = {}
    for name in campaign.variants:
        mine = np.array([split_case(str(c))[0] == name for c in cases], dtype=bool)
        block: dict[str, Any] = {}
        for ctrl in (c for c in campaign.controllers if c != "adrc"):
            m = res.metrics[ctrl]
            entry: dict[str, Any] = {"runs": 0, "adrc_not_finished": 0}
            ratios = {k: -math.inf for k in RATIOS}
            first, trips = -math.inf, 0.0
            at: dict[str, str] = {}
            for r in rows[mine]:
                if adrc["status"][r] != "ok":
                    entry["adrc_not_finished"] += 1
                    continue
                entry["runs"] += 1
                case = f"{res.values[var.name][r]} run {int(res.run_id[r])}"
                for key, metric in RATIOS.items():
                    x = (np.inf if m["status"][r] != "ok"
                         else float(np.max(m[metric][r] / adrc[metric][r])))
                    if x > ratios[key]:
                        ratios[key], at[key] = x, case
                n_trips, t_first = m["monitor_trips"][r]
                if np.isfinite(t_first):
                    first = max(first, float(t_first))
                if np.isfinite(n_trips):
                    trips = max(trips, float(n_trips))
            entry.update({k: None if v == -math.inf else _number(v)
                          for k, v in ratios.items()})
            entry["worst_run"] = at
            entry["first_trip_after_fault_s_max"] = first if np.isfinite(first) else None
            entry["trips_max"] = int(trips)
            block[ctrl] = entry
            for key in RATIOS:
                value = ratios[key]
                if value > worst.get(key, {"ratio": -math.inf})["ratio"]:
                    worst[key] = {"ratio": value, "variant": name, "controller": ctrl,
                                  "run": at.get(key)}
        out["variants"][name] = block
    out["worst"] = {k: {**w, "ratio": None if w["ratio"] == -math.inf else _number(w["ratio"])}
                    for k, w in worst.items()}
    return out


def _fmt(x: float | None) -> str:
    return "  n/a" if x is None else f"{x:5.2f}" if math.isfinite(x) else "  inf"


def fault_lines(block: dict[str, Any]) -> list[str]:
    """The ratios as printed lines (one per variant and controller, then the worst)."""
    lines = [f"  {'fault':22s} {'controller':10s} peak(meas) peak(true)   MTE  "
             "first trip [ms]  trips  worst peak(meas) in (ratios to the ADRC; worst over "
             "runs and axes; trip times and counts: the largest over runs)"]
    for name, block_v in block["variants"].items():
        for ctrl, e in block_v.items():
            first = e["first_trip_after_fault_s_max"]
            flag = " >" if any((e[k] or 0.0) > block["limit"] for k in RATIOS) else "  "
            lines.append(f"{flag}{name:22s} {ctrl:10s}      {_fmt(e['peak_meas'])}      "
                         f"{_fmt(e['peak_true'])} {_fmt(e['mte'])}  "
                         f"{'-' if first is None else f'{1e3 * first:.0f}':>15s}  "
                         f"{e['trips_max']:5d}  {e['worst_run'].get('peak_meas', '-')}")
    for key, w in block["worst"].items():
        lines.append(f"  worst {key} ratio {_fmt(w['ratio'])}: {w['controller']} under "
                     f"{w['variant']} ({w['run']}); limit {block['limit']:g}")
    return lines
