"""The outputs of `gimbal tune`: the chosen tuning as a controllers table, the Pareto front as a
figure and a table, ``tune.json`` and a short report.

The **chosen** tuning is the feasible trial (every constraint met) with the lowest MTE
objective; the **Pareto front** is the set of feasible trials that no other feasible trial
beats in both the MTE objective and the robustness measure (the largest ``Ms``). The written
``controllers.toml`` is the scenario's controllers table with the ``[adrc]`` axes replaced by
the chosen tuning in the bandwidth form (and, with a tuned TD in discrete mode, the
``[adrc_discrete]`` filter factor), so ``gimbal run --controllers-table`` and ``gimbal analyze
--controllers-table`` read it like the shipped one.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
from matplotlib.figure import Figure

from adaptive.results import AXES
from codegen.validation import read_table

from .tune import TuneSettings, completed_trials, scenario_params
from .tuning import MODES, TuningProblem, floor_mte, trial_gains

__all__ = ["choose", "pareto_front", "controllers_table", "toml_text", "plot_pareto",
           "write_outputs", "number_text", "OUTPUT_FILES"]

OUTPUT_FILES = ("controllers.toml", "tune.json", "pareto.png", "pareto.csv", "report.md")


def _result(t: Any) -> dict[str, Any]:
    return dict(t.user_attrs["result"])


def choose(trials: list[Any]) -> Any | None:
    """The feasible trial of lowest MTE objective (the first such by number), or ``None``."""
    feasible = [t for t in trials if _result(t)["feasible"]]
    return min(feasible, key=lambda t: (_result(t)["mte_deg"], t.number), default=None)


def pareto_front(trials: list[Any]) -> list[Any]:
    """The feasible trials not dominated in (MTE objective, largest Ms), by rising Ms."""
    pts = [(t, _result(t)["mte_deg"], _result(t)["ms"]) for t in trials
           if _result(t)["feasible"]]
    front = [p for p in pts if not any(
        (q[1] <= p[1] and q[2] <= p[2]) and (q[1] < p[1] or q[2] < p[2]) for q in pts)]
    return [p[0] for p in sorted(front, key=lambda p: (p[2], p[1]))]


def controllers_table(settings: TuneSettings, params: dict[str, float]) -> dict[str, Any]:
    """The scenario's controllers table with the tuning of ``params`` in ``[adrc]``."""
    sc = settings.scenario
    table = read_table(sc.controllers_table)
    problem = TuningProblem(sc, (), settings.limits, settings.td)
    base = problem.base_tables()["continuous"]
    adrc = dict(table["adrc"])
    discrete = dict(table.get("adrc_discrete", {}))
    tuned_mode = sc.timing["mode"]
    for axis in AXES:
        entry = {k: float(base[axis][k]) for k in ("omega_o", "omega_c", "r", "h0", "delta",
                                                    "b0")}
        for key, value in params.items():
            name, ax = key.rsplit("_", 1)
            if ax != axis:
                continue
            if name == "h0" and tuned_mode == "discrete":
                discrete[axis] = {**discrete.get(axis, {}), "h0": float(value)}
            else:
                entry[name] = float(value)
        adrc[axis] = entry
    table["adrc"] = adrc
    if discrete:
        table["adrc_discrete"] = discrete
    table["description"] = (f"ADRC tuned by gimbal tune on {sc.name} ({tuned_mode} timing); "
                            f"other controllers as in {sc.controllers_table.name}")
    return table


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"toml_text: cannot write {v!r}")


def toml_text(table: dict[str, Any], header: str = "") -> str:
    """A controllers table as TOML: top-level values, then one ``[section]`` per table with
    its entries (nested tables inline, as in ``adaptive/tables/controllers.toml``)."""
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    lines += [f"{k} = {_value(v)}" for k, v in table.items() if not isinstance(v, dict)]
    for name, section in table.items():
        if isinstance(section, dict):
            lines += ["", f"[{name}]"] + [f"{k} = {_value(v)}" for k, v in section.items()]
    return "\n".join(lines) + "\n"


def plot_pareto(trials: list[Any], chosen: Any | None, legacy: Any | None,
                ax: Any = None) -> Figure:
    """MTE objective against the largest Ms: every trial, the front, the chosen and the
    scenario's own tuning."""
    if ax is None:
        fig, ax = plt.subplots(figsize=(6.4, 4.4))
    else:
        fig = ax.figure
    sim = [t for t in trials if _result(t)["simulated"] and math.isfinite(_result(t)["ms"] or
                                                                          math.inf)]
    for feasible, style in ((False, {"color": "0.7", "marker": "x", "label": "infeasible"}),
                            (True, {"color": "C0", "marker": "o", "label": "feasible"})):
        pts = [t for t in sim if _result(t)["feasible"] == feasible]
        ax.scatter([_result(t)["ms"] for t in pts], [_result(t)["mte_deg"] for t in pts],
                   s=14, **style)
    front = pareto_front(trials)
    if front:
        ax.plot([_result(t)["ms"] for t in front], [_result(t)["mte_deg"] for t in front],
                "C1-", lw=1.5, label="Pareto front")
    for t, style in ((legacy, {"color": "k", "marker": "s", "label": "scenario's tuning"}),
                     (chosen, {"color": "C3", "marker": "*", "label": "chosen"})):
        if t is not None and _result(t)["simulated"]:
            ax.scatter([_result(t)["ms"]], [_result(t)["mte_deg"]], s=90, zorder=5, **style)
    ms = [_result(t)["ms"] for t in sim]
    if ms and max(ms) > 4.0:                    # far outliers: keep the front readable
        ax.set_xlim(min(ms) - 0.1, 4.0)
    ax.set_yscale("log")
    ax.set_xlabel("robustness: largest Ms over axes and modes [-]")
    ax.set_ylabel("MTE over the conditions [deg]")
    ax.set_title("gimbal tune: MTE against robustness")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def number_text(x: float | None, fmt: str, missing: str = "n/a") -> str:
    """``x`` formatted by ``fmt``, or ``missing`` for a figure that ``tune.json`` holds as
    ``None`` (nan or inf: an unstable or unsimulated trial)."""
    return missing if x is None else format(x, fmt)


def _margins_rows(result: dict[str, Any]) -> list[str]:
    rows = ["| axis | mode | PM [deg] | GM low / high [dB] | delay margin [samples] | Ms | "
            "b/b0 stable | torque noise [% of limit] |", "|---|---|---|---|---|---|---|---|"]
    for mode in MODES:
        for axis in AXES:
            r = result["robustness"][mode][axis]
            none = "inf" if r["stable"] else "unstable"    # a stable loop's None is inf

            def f(x: float | None, fmt: str, none: str = none) -> str:
                return number_text(x, fmt, none)

            b = r["b_ratio_stable"]
            share = r["torque_noise_share"]
            rows.append(
                f"| {axis} | {mode} | {f(r['phase_margin_deg'], '.1f')} | "
                f"{f(r['gain_margins_db'][0], '.2f')} / {f(r['gain_margins_db'][1], '.2f')} | "
                f"{f(r['delay_margin_samples'], '.2f')} | {f(r['ms'], '.2f')} | "
                + ("unstable" if b is None else f"[{f(b[0], '.3f')}, {f(b[1], '.3f')}]")
                + f" | {f(None if share is None else 100 * share, '.3f')} |")
    return rows


def write_outputs(settings: TuneSettings, study: Any, out: Path) -> dict[str, Any]:
    """Write :data:`OUTPUT_FILES` into ``out`` and return ``tune.json``'s data.

    Raises
    ------
    ValueError
        If no trial is feasible (``tune.json`` and the figure are written, no table).
    """
    import optuna

    problem = settings.problem()
    trials = completed_trials(study)
    failed = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.FAIL,))
    chosen = choose(trials)
    first = scenario_params(problem, settings.td)
    legacy = next((t for t in trials if t.params == first), None)
    front = pareto_front(trials)
    floors = floor_mte(problem, [t.params for t in (chosen, legacy) if t is not None])
    mode = settings.scenario.timing["mode"]
    tables = problem.base_tables()

    def described(t: Any, floor: list[float] | None) -> dict[str, Any]:
        gains = {m: [g.to_dict() for g in trial_gains(t.params, tables[m], settings.td,
                                                      own_h0=m != mode)]
                 for m in MODES}
        return {"number": t.number, "params": t.params, "result": _result(t),
                "gains": {m: dict(zip(AXES, g, strict=True)) for m, g in gains.items()},
                "floor_mte_deg": floor}

    data: dict[str, Any] = {
        "settings": json.loads(json.dumps(settings.identity(), default=str)),
        "trials_requested": settings.trials, "trials_complete": len(trials),
        "trials_failed": len(failed),
        "conditions": [c.name for c in problem.conditions],
        "feasible": sum(_result(t)["feasible"] for t in trials),
        "chosen": described(chosen, floors[0]) if chosen is not None else None,
        "legacy": (described(legacy, floors[-1]) if legacy is not None else None),
        "pareto": [{"number": t.number, "mte_deg": _result(t)["mte_deg"],
                    "ms": _result(t)["ms"], "params": t.params} for t in front],
        "trials": [{"number": t.number, "params": t.params, **_result(t)} for t in trials],
    }
    (out / "tune.json").write_text(json.dumps(data, indent=1))
    fig = plot_pareto(trials, chosen, legacy)
    fig.savefig(out / "pareto.png", dpi=110)
    plt.close(fig)
    names = sorted(first) if not trials else list(trials[0].params)
    lines = ["trial,mte_deg,ms_max," + ",".join(names)]
    lines += [f"{t.number},{_result(t)['mte_deg']:.6g},{_result(t)['ms']:.6g},"
              + ",".join(f"{t.params[k]:.6g}" for k in names) for t in front]
    (out / "pareto.csv").write_text("\n".join(lines) + "\n")
    if chosen is None:
        _report(settings, data, out)
        raise ValueError(f"gimbal tune: none of the {len(trials)} trials meets every "
                         f"constraint; see {out / 'tune.json'} (raise --trials or relax a "
                         "limit)")
    table = controllers_table(settings, chosen.params)
    header = (f"Written by gimbal tune ({settings.sampler}, seed {settings.seed}, trial "
              f"{chosen.number} of {len(trials)}) on {settings.scenario.name}, {mode} timing.\n"
              "Every constraint of tune.json holds in both timing modes.")
    (out / "controllers.toml").write_text(toml_text(table, header))
    _report(settings, data, out)
    return data


def _report(settings: TuneSettings, data: dict[str, Any], out: Path) -> None:
    sc = settings.scenario
    lines = [f"# gimbal tune: {sc.name} ({sc.timing['mode']} timing, {sc.duration:g} s)", "",
             f"Sampler `{settings.sampler}`, seed {settings.seed}: "
             f"{data['trials_complete']} trials complete ({data['trials_failed']} failed), "
             f"{data['feasible']} feasible. Conditions: "
             f"{', '.join(data['conditions'])}. Tuned: per axis omega_o, omega_c, b0"
             + (" and the TD's r, h0" if settings.td else "") + ".", "",
             "Limits (both axes, both timing modes): "
             + ", ".join(f"{k} = {v}" for k, v in settings.limits.to_dict().items()) + ".", ""]
    for key, title in (("chosen", "Chosen tuning"), ("legacy", "The scenario's own tuning")):
        d = data[key]
        if d is None:
            lines += [f"## {title}", "", "none", ""]
            continue
        r = d["result"]
        gains = ", ".join(f"{k} = {v:.4g}" for k, v in d["params"].items())
        nominal, floor = r["mte_by_condition_deg"]["nominal"], d["floor_mte_deg"]
        lines += [f"## {title} (trial {d['number']}{'' if r['feasible'] else ', infeasible'})",
                  "", gains, "",
                  f"MTE objective {number_text(r['mte_deg'], '.4f')} deg, largest Ms "
                  f"{number_text(r['ms'], '.2f', 'inf (unstable)')}; nominal condition MTE "
                  f"azimuth / elevation {number_text(nominal[0], '.4f')} / "
                  f"{number_text(nominal[1], '.4f')} deg, floor "
                  f"{number_text(floor[0], '.4f')} / {number_text(floor[1], '.4f')} deg.", "",
                  "| condition | MTE az [deg] | MTE el [deg] |", "|---|---|---|"]
        lines += [f"| {c} | {number_text(v[0], '.4f')} | {number_text(v[1], '.4f')} |"
                  for c, v in r["mte_by_condition_deg"].items()]
        lines += [""] + _margins_rows(r) + [""]
        if not r["feasible"]:
            bad = [k for k, v in r["constraints"].items() if v is None or v > 0]
            lines += [f"Violated: {', '.join(bad)}.", ""]
    lines += [f"Pareto front: {len(data['pareto'])} trials (pareto.csv, pareto.png).", ""]
    (out / "report.md").write_text("\n".join(lines))
