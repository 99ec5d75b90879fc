"""The ``gimbal`` command: regenerate the model, run scenarios, fit disturbances, analyse.

The CLI is the only place that writes result files; it uses the Agg backend for plots.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import sys
import tempfile
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .defaults import CAMPAIGN_BATCH, MAX_DURATION_S

__all__ = ["main", "build_parser"]

log = logging.getLogger("gimbal")
#: Scaled condition number above which a fit's coefficients are reported as not identifiable.
ILL_CONDITIONED = 1e6
#: What a Ctrl-C leaves, per sub-command (a command may say more once it has started).
_KEPT_ON_INTERRUPT = {
    "regenerate": "the model cache is unchanged (an unfinished build is never used)",
    "run": "nothing was written",
    "train": "the cached nets are unchanged (an unfinished fit is not kept)",
    "reproduce": "the runs finished so far are complete in their folders; a run that was "
                 "going is marked interrupted in its run.json",
    "fit-disturbance": "no table was written",
    "analyze": "the report is incomplete: run it again",
    "tune": "every finished trial is kept in the study: the same command resumes",
    "list": "nothing was written",
    "export-controller": "the export folder is incomplete: run it again",
    "export-plant": "no FMU was written (an unfinished one is never left in place)",
    "rt": "the processes' logs in --out hold every tick they finished; no rt.json",
}
#: Nesting of :func:`main` (``gimbal reproduce`` calls it for each step).
_DEPTH = 0
#: How Python shows warnings (:func:`_show_warning` keeps it for the others).
_SHOW_WARNING = warnings.showwarning


class _Outputs:
    """The folders a command creates: checked before any work, removed again if the command
    fails while they are still empty."""

    def __init__(self) -> None:
        self.created: list[Path] = []

    def folder(self, path: Path, option: str) -> Path:
        """Create (or accept) the folder ``path`` and check that it can be written.

        Raises
        ------
        ParameterError
            Naming ``option`` if ``path`` or a parent is a file, or the folder cannot be made
            or written.
        """
        from codegen.validation import ParameterError

        for parent in (path, *path.parents):
            if parent.exists():
                if not parent.is_dir():
                    where = "is a file" if parent == path else f"lies below {parent}, a file"
                    raise ParameterError(f"{option} {path}: {where}, not a folder")
                break
        missing = [p for p in (path, *path.parents) if not p.exists()]
        try:
            path.mkdir(parents=True, exist_ok=True)
            self.created += reversed(missing)
            with tempfile.TemporaryFile(dir=path):
                pass
        except OSError as exc:
            raise ParameterError(f"{option} {path}: cannot write there "
                                 f"({exc.strerror or exc})") from None
        return path

    def file(self, path: Path, option: str) -> Path:
        """Check an output file: not a folder, in a folder that can be written."""
        from codegen.validation import ParameterError

        if path.is_dir():
            raise ParameterError(f"{option} {path}: is a folder, not a file")
        self.folder(path.parent, option)
        return path

    def remove_empty(self) -> None:
        """Remove the created folders that are still empty (deepest first)."""
        for folder in reversed(self.created):
            try:
                folder.rmdir()
            except OSError:
                break


def _agg_backend() -> None:
    """Plots go to files (Agg), without importing matplotlib before a figure is drawn."""
    if "matplotlib" in sys.modules:
        import matplotlib

        matplotlib.use("Agg")
    else:
        os.environ["MPLBACKEND"] = "Agg"


def _check_cache(outputs: _Outputs) -> None:
    """The cache folder (``$GIMBAL_CACHE_DIR``) must be a folder that can be written."""
    from codegen import cache_root

    outputs.folder(cache_root(), "cache folder ($GIMBAL_CACHE_DIR)")


def _regenerate(args: argparse.Namespace) -> int:
    from codegen import build_model, load_params

    params = load_params(args.table)
    out = args.outputs.folder(Path(args.out), "--out")
    _check_cache(args.outputs)
    model = build_model(force=args.force)
    info = model.info
    folder = Path(info["folder"])
    shutil.copy2(folder / "eq1_matrices.md", out / "eq1_matrices.md")
    zero2, rest = np.zeros(2), np.zeros(12)
    M, _ = model.mass_bias(zero2, zero2, rest, params)
    tilted = np.array([0.3, -0.2, 1.0, *np.zeros(9)])
    angles = np.deg2rad([[a, e] for a in (-45, 0, 30) for e in (-20, 0, 15)])
    grav = np.abs(model.inverse(angles, np.zeros_like(angles), np.zeros_like(angles), tilted,
                                params)[0]).max()
    summary = {
        "table": params.source,
        "cache_entry": str(folder),
        "built_now": info["built_now"],
        "backend": model.backend,
        "derivation_s": info["derivation_s"],
        "casadi_build_s": info["casadi_build_s"],
        "compile_s": info["compile_s"],
        "sympy_ops": info["sympy_ops"],
        "casadi_instructions": info["casadi_instructions"],
        "mass_matrix_at_zero_kg_m2": M.tolist(),
        "max_gravity_torque_tilted_base_Nm": float(grav),
        "matrices_markdown": str(out / "eq1_matrices.md"),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    state = "built now" if info["built_now"] else "cache hit (valid, up to date)"
    print(f"Gimbal model, Eq. 1 ({state})")
    print(f"  table           : {params.source}")
    print(f"  cache entry     : {folder}")
    print(f"  backend         : {model.backend}")
    print(f"  derivation      : {info['derivation_s']:.3f} s sympy, "
          f"{info['casadi_build_s']:.3f} s CasADi, {info['compile_s']:.2f} s gcc")
    ops = info["sympy_ops"]
    print("  sympy ops       : " + ", ".join(f"{k}_hat {ops[k]}" for k in "FRDG"))
    print("  CasADi instr.   : " + ", ".join(
        f"{k} {v}" for k, v in info["casadi_instructions"].items()))
    print(f"  M(q=0) [kg m^2] : {np.array2string(M, precision=6)}")
    print(f"  gravity torque, tilted base, 9 poses: max {grav:.2e} N m (balanced geometry)")
    print(f"  wrote           : {out / 'eq1_matrices.md'}, {out / 'summary.json'}")
    return 0


class _Progress:
    """A one-line text progress bar on stderr, redrawn between compiled chunks."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled

    def __call__(self, name: str, done: int, total: int) -> None:
        if not self.enabled:
            return
        width = 30
        filled = int(width * done / max(total, 1))
        end = "\n" if done >= total else ""
        sys.stderr.write(f"\r  {name:10s} [{'#' * filled}{'.' * (width - filled)}] "
                         f"{100 * done / max(total, 1):5.1f}%{end}")
        sys.stderr.flush()


def _learning_block(per_controller: dict[str, Any]) -> dict[str, Any]:
    """``decrease_pct`` / ``ceiling_pct`` against ADRC, printed and for metrics.json."""
    from .train_job import learning_summary

    block = learning_summary(per_controller)
    if block and len(per_controller) > 1:
        def pct(v: float | None) -> str:
            return "n/a" if v is None else f"{v:.1f} %"

        ceiling = block["ceiling_pct"]
        print(f"  ceiling (ADRC - floor) / ADRC: az {pct(ceiling['azimuth'])}, el "
              f"{pct(ceiling['elevation'])}")
        for name, dec in block["decrease_pct"].items():
            if name != "adrc":
                print(f"  {name:14s} decrease vs adrc: az {pct(dec['azimuth'])}, el "
                      f"{pct(dec['elevation'])}")
        if "undefined_axes" in block:
            print(f"  no percentages on {', '.join(block['undefined_axes'])}: ADRC's MTE is 0 "
                  "there (the run is too short for a comparison)")
    return block


def _run(args: argparse.Namespace) -> int:
    _agg_backend()
    from .figures import FigureProcess

    with FigureProcess() as figures:    # imports matplotlib in a child while the run goes on
        return _run_with(args, figures)


def _run_with(args: argparse.Namespace, figures: Any) -> int:
    from .outputs import OutputOptions, build_loops, check_limits, cpu_time_s, estimate_run
    from .run_status import STATUS_FILE, RunFolder
    from .runner import setup_scenario
    from .scenario import load_scenario

    wall0, cpu0 = time.perf_counter(), cpu_time_s()
    _check_run_options(args)
    scenario = load_scenario(args.scenario, max_duration=args.max_duration)
    timing = {k: v for k, v in (("mode", args.mode), ("scheme", args.scheme),
                                ("ref_scheme", args.ref_scheme)) if v}
    if timing:
        scenario = scenario.with_changes(timing=timing)
    if args.duration is not None:
        scenario = scenario.with_duration(args.duration, "--duration", args.max_duration)
    if args.controllers_table is not None:
        scenario = scenario.with_controllers_table(args.controllers_table, "--controllers-table")
    controllers = _controllers(args.controllers, list(scenario.controllers),
                               list(scenario.roles))
    if args.weights is not None and "nn_adrc" not in controllers:
        from codegen.validation import ParameterError

        roles = [c for c in controllers if c in scenario.roles]
        raise ParameterError(
            f"--weights {args.weights}: no controller of this run loads it (controllers "
            f"{', '.join(controllers)}); only nn_adrc takes --weights"
            + (f", and roles ({', '.join(roles)}) load the nets {scenario.path.name}'s "
               "[learning] table names" if roles else ""))
    options = OutputOptions(csv=args.csv, csv_every=args.csv_every,
                            mte_window_s=args.mte_window, floor_signals=args.floor_signals,
                            threads=False if args.one_thread else None,
                            h5_compression=args.h5_compression)
    out = args.outputs.folder(Path(args.out or f"runs/{scenario.name}"), "--out")
    _check_cache(args.outputs)
    print(f"gimbal run {scenario.name} ({scenario.timing['mode']}, {scenario.duration:g} s): "
          f"{', '.join(controllers)} -> {out}")
    progress = _Progress(enabled=not args.quiet and sys.stderr.isatty())
    setup = setup_scenario(scenario)
    loops = build_loops(setup, controllers, weights=args.weights)
    estimate = estimate_run(setup, loops, options)
    check_limits(estimate, out, args.max_memory_gb, args.max_disk_gb)
    print(f"  estimate: {estimate.describe()}")
    folder = RunFolder(out)
    removed = folder.start(scenario.name, controllers, scenario.duration)
    if removed:
        print(f"  removed the previous run's {', '.join(p.name for p in removed)}")
    args.kept = (f"{out / STATUS_FILE} marks the folder interrupted; each <controller>.h5 holds "
                 "every sample computed before the stop (complete = False)")
    try:
        code = _run_outputs(args, scenario, setup, loops, options, out, estimate, progress,
                            wall0, cpu0, figures)
    except KeyboardInterrupt:
        folder.finish("interrupted", "Ctrl-C")
        raise
    except BaseException as exc:
        folder.finish("failed", f"{type(exc).__name__}: {exc}")
        raise
    folder.finish("diverged" if code == 3 else "ok")
    return code


def _run_outputs(args: argparse.Namespace, scenario: Any, setup: Any, loops: dict[str, Any],
                 options: Any, out: Path, estimate: Any, progress: _Progress, wall0: float,
                 cpu0: float, figures: Any) -> int:
    """The runs of ``gimbal run`` into ``out`` with their summary files and figures (drawn
    by ``figures``, a :class:`~scenarios.figures.FigureProcess`)."""
    from analysis.metrics import metrics_table

    from .figures import FigureJob
    from .outputs import cpu_time_s, resources_summary, run_to_files

    runs = run_to_files(setup, loops, out, options, compiled=not args.python_loop,
                        progress=progress)
    per_controller: dict[str, Any] = {}
    summary: dict[str, Any] = {"scenario": scenario.name, "description": scenario.description,
               "timing": dict(scenario.timing), "duration_s": scenario.duration,
               "controllers": per_controller}
    for name, run in runs.items():
        per_controller[name] = run.metrics
        m = run.metrics
        print(f"  {name:10s} MTE az {m['mte_deg']['azimuth']:.4f} deg, el "
              f"{m['mte_deg']['elevation']:.4f} deg | floor az "
              f"{m['floor_mte_deg']['azimuth']:.4f}, el {m['floor_mte_deg']['elevation']:.4f} | "
              f"max az {m['max_err_deg']['azimuth']:.3f}, el {m['max_err_deg']['elevation']:.3f}"
              f" | end-stop contacts {sum(m['end_stop_contacts'].values())} | {m['status']}")
        if run.result.message:
            print(f"    {run.result.message}")
    views = {name: run.envelope for name, run in runs.items()}
    switch_s = scenario.switch.get("t_s") if scenario.switch else None
    updates = {n: r.result.meta["online"]["activations_t_s"] for n, r in runs.items()
               if "online" in r.result.meta}
    jobs = [FigureJob("tracking", views, out / "tracking.png", switch_s=switch_s,
                      updates=updates),
            FigureJob("error", views, out / "error.png", switch_s=switch_s, updates=updates,
                      metrics={n: r.metrics for n, r in runs.items()}),
            *(FigureJob("torques", {n: r.envelope}, out / f"{n}_torques.png")
              for n, r in runs.items())]
    if any(len(run.windows) > 1 for run in runs.values()):
        jobs.append(FigureJob("mte_windows", views, out / "mte_windows.png",
                              windows={n: r.windows for n, r in runs.items()}))
    figures.draw_all(jobs)
    summary.update(_learning_block(per_controller))
    _adaptation_outputs(scenario, runs, out)
    (out / "metrics.json").write_text(json.dumps(summary, indent=2))
    if "adrc" in runs and len(runs) > 1:
        (out / "metrics.md").write_text(metrics_table(per_controller) + "\n")
    resources = resources_summary(estimate, runs, time.perf_counter() - wall0,
                                  cpu_time_s() - cpu0)
    (out / "resources.json").write_text(json.dumps(resources, indent=2))
    step = options.csv_step(scenario.duration)
    csv_note = ("no CSV" if step is None else "CSV at full rate" if step == 1
                else f"CSV every {step}th sample (full rate in the .h5)")
    print(f"  wrote {out}/metrics.json, resources.json, <controller>.h5 (all signals, full "
          f"rate), {csv_note}, _residual_log.csv, _mte_windows.csv, figures")
    alongside = any(run.wall_s["floor_alongside"] for run in runs.values())
    print(f"  peak memory {resources['peak_rss_bytes'] / 2**20:.0f} MB; wall time "
          f"{resources['wall_total_s']:.1f} s, CPU time {resources['cpu_total_s']:.1f} s; "
          f"compiled rollout (run and floor{', on two threads' if alongside else ''}) "
          f"{resources['rollout_total_s']:.1f} s")
    return 3 if any(run.diverged for run in runs.values()) else 0


def _adaptation_outputs(scenario: Any, runs: dict[str, Any], out: Path) -> None:
    """Print the adaptation metrics and draw each online trainer's residual and detector."""
    from .adaptation import never_acted

    switch_s = scenario.switch.get("t_s") if scenario.switch else None
    for name, run in runs.items():
        m = run.metrics
        if "mte_deg_adapted" in m:
            a, w = m["mte_deg_adapted"], m["adapted_window_s"]
            line = (f"  {name:16s} adapted MTE ({w[0]:g}-{w[1]:g} s) az {a['azimuth']:.4f}, "
                    f"el {a['elevation']:.4f} deg")
            if "recovery_s" in m:
                rec = m["recovery_s"]
                line += " | recovery " + ", ".join(
                    f"{ax[:2]} {'never' if v is None else f'{v:.1f} s'}" for ax, v in rec.items())
            print(line)
        meta = run.result.meta
        if "online" in meta:
            o = meta["online"]
            never = never_acted(meta, scenario.duration)
            idle = (f" ({len(never)} never acted: the run ended first)" if never
                    else "")
            print(f"  {name:16s} online: {o['updates']} updates, {o['accepted']} accepted"
                  f"{idle}, {o['rejected']} rejected, {o['failed']} failed, {o['late']} late; "
                  f"{o['detector_alarms']} alarms; compute {1e3 * (o['compute_s_mean'] or 0):.0f}"
                  f" ms mean, span/compute >= {o['span_over_compute_min'] or 0:.0f}x")
            if never:
                log.warning("%s: %d accepted update(s) would act at %s s, at or after the "
                            "run's end (%g s): latency_s = %g s reaches past it", name,
                            len(never), ", ".join(f"{r['t_active_s']:g}" for r in never),
                            scenario.duration, o["latency_s"])
            import matplotlib.pyplot as plt

            from analysis.adaptation_report import plot_online

            fig = plot_online(meta["online_trace"], switch_s,
                              f"{scenario.name} {name}: NN residual and change detector")
            fig.savefig(out / f"{name}_online.png", dpi=110)
            plt.close(fig)


def _check_run_options(args: argparse.Namespace) -> None:
    """Each numeric option of ``gimbal run`` checked like a table field, named as the option."""
    from codegen import validation as check

    check.number(args.max_duration, "--max-duration", 0.0, lo_open=True, unit="s")
    check.integer(args.csv_every, "--csv-every", 1, 1_000_000)
    check.number(args.mte_window, "--mte-window", 0.0, lo_open=True, unit="s")
    check.number(args.max_memory_gb, "--max-memory-gb", 0.0, lo_open=True, unit="GB")
    check.number(args.max_disk_gb, "--max-disk-gb", 0.0, lo_open=True, unit="GB")


def _controllers(option: list[str] | None, default: list[str],
                 roles: list[str] | None = None) -> list[str]:
    """The ``--controllers`` names (comma separated, repeatable), each a known controller or
    one of the scenario's NN-ADRC ``roles``."""
    from adaptive.controllers import CONTROLLERS
    from codegen import validation as check

    if not option:
        return default
    names = [c.strip() for group in option for c in group.split(",") if c.strip()]
    if not names:
        raise check.ParameterError(f"--controllers {','.join(option)!r}: no controller named")
    return [check.choice(c, "--controllers", [*CONTROLLERS, *(roles or [])]) for c in names]


def _train(args: argparse.Namespace) -> int:
    from codegen import validation as check

    from .train_job import run_train_job

    check.integer(args.seed, "--seed", 0)
    check.integer(args.max_iter, "--max-iter", 1, 100_000)
    check.integer(args.stride, "--stride", 1, 1_000_000)
    args.outputs.folder(Path(args.out), "--out")
    _check_cache(args.outputs)
    run_train_job(args.scenario, Path(args.out), args.seed, args.max_iter, args.stride,
                  duration=args.duration, mode=args.mode, reuse=not args.retrain)
    return 0


def _export_controller(args: argparse.Namespace) -> int:
    from codegen import validation as check

    from .export import export_controller
    from .scenario import load_scenario

    check.integer(args.bench_steps, "--bench-steps", 0, 10**9)
    out = args.outputs.folder(Path(args.out), "--out")
    scenario = load_scenario(args.scenario)
    if args.duration is not None:
        scenario = scenario.with_duration(args.duration, "--duration")
    try:
        report = export_controller(scenario, args.controller, out, args.precision,
                                   args.weights, args.bench_steps)
    except RuntimeError as exc:          # a build, check or software-in-the-loop failure
        print(f"gimbal export-controller: {exc}", file=sys.stderr)
        return 1
    mte = ", ".join(f"{axis} {report['sim_mte_deg'][axis]:.6g} / "
                    f"{report['sil_mte_deg'][axis]:.6g}" for axis in report["sim_mte_deg"])
    print(f"{out}: {args.controller} ({args.precision}), replay error "
          f"{report['replay_max_rel_err']:.3g} (tolerance {report['replay_tolerance']:.3g}); "
          f"MTE simulation / C in the loop [deg]: {mte}")
    return 0


def _rt(args: argparse.Namespace) -> int:
    from .rt import rt_command

    return rt_command(args, args.outputs.folder(Path(args.out), "--out"))


def _reproduce(args: argparse.Namespace) -> int:
    from .reproduce import reproduce

    out = args.outputs.folder(Path(args.out), "--out")
    _check_cache(args.outputs)
    reproduce(out, main, quiet=args.quiet)
    return 0


def _fit(args: argparse.Namespace) -> int:
    from analysis.disturbance_fit import fit_eq7_file, write_fit_table
    from codegen import validation as check

    from .run_status import STATUS_FILE, read_status

    check.number(args.ridge, "--ridge", 0.0)
    check.integer(args.every, "--every", 1, 1_000_000)
    args.outputs.file(Path(args.out), "--out")
    status = read_status(Path(args.log).parent)
    if (status is not None and status.get("complete") is False and not args.allow_incomplete
            and Path(args.log).suffix.lower() not in (".h5", ".hdf5")):
        raise check.ParameterError(
            f"{args.log}: its folder's {STATUS_FILE} says the run did not finish (status "
            f"{status.get('status')!r}): its log ends early. Fit what it holds with "
            "--allow-incomplete")
    fits = fit_eq7_file(args.log, ridge=args.ridge, every=args.every,
                        allow_incomplete=args.allow_incomplete)
    for axis, fit in fits.items():
        print(f"{axis:9s}: r2 = {fit.r2:.6f}, rms residual = {fit.rms_residual:.3g} N m, "
              f"rank {fit.rank}/37, scaled condition number {fit.condition_number:.3g}, "
              f"N = {fit.n_samples}")
        if fit.condition_number > ILL_CONDITIONED:
            print(f"  warning: {axis} regressor is ill-conditioned (> {ILL_CONDITIONED:g}): the "
                  "excitation does not separate the 37 terms, so individual coefficients are "
                  "not identifiable even though the fit explains the data; excite the axes "
                  "with different frequencies and amplitudes", file=sys.stderr)
    path = write_fit_table(fits, args.out, source=str(args.log))
    print(f"wrote {path}")
    return 0


def _export_plant(args: argparse.Namespace) -> int:
    from .export_plant import export_plant
    from .scenario import load_scenario

    scenario = load_scenario(args.scenario)
    out = args.outputs.file(Path(args.out), "--out")
    fmu = export_plant(scenario, out)
    print(f"gimbal export-plant {scenario.name} -> {fmu.path}: FMI 2.0 co-simulation, "
          f"{fmu.model_identifier}, communication step {fmu.dt:g} s (or a whole multiple), "
          f"{fmu.scheme} with {fmu.n_sub} step(s) per control step")
    return 0


def _analyze(args: argparse.Namespace) -> int:
    _agg_backend()
    from analysis.stability_report import analyse_stability, report_json, write_stability_report
    from codegen import validation as check

    from .scenario import load_scenario

    check.integer(args.points, "--points", 2, 1000)
    scenario = load_scenario(args.scenario)
    if args.controllers_table is not None:
        scenario = scenario.with_controllers_table(args.controllers_table, "--controllers-table")
    args.outputs.folder(Path(args.out), "--out")
    _check_cache(args.outputs)
    compare = args.compare or ("example1" if scenario.name == "example2" else "example2")
    report = analyse_stability(scenario, load_scenario(compare), sweep_points=args.points)
    written = write_stability_report(report, args.out)
    data = report_json(report)
    print(f"gimbal analyze {scenario.name} (comparison plant: {compare}) -> {args.out}")
    def num(x: float | None, fmt: str, scale: float = 1.0) -> str:
        return "-" if x is None else format(scale * x, fmt)    # null: infinite or undefined

    for mode in ("continuous", "discrete"):
        for axis, ax in data["axes"].items():
            lp = ax["loop_by_mode"][mode]
            lo, hi = lp["gain_margins_db"]
            interval = lp["b_ratio_stable"]
            span = ("unstable" if interval is None
                    else f"[{num(interval[0], '.3f')}, {num(interval[1], '.3f')}]")
            print(f"  {axis:9s} {mode:10s} GM -{num(lo, '.2f')}/+{num(hi, '.2f')} dB, PM "
                  f"{num(lp['phase_margin_deg'], '.1f')} deg, delay margin "
                  f"{num(lp['delay_margin_s'], '.2f', 1e3)} ms, Ms {num(lp['ms'], '.2f')}, "
                  f"b/b0 {span}"
                  + ("" if not lp["failing"] else f"  FAILS: {'; '.join(lp['failing'])}"))
    cl = data["closed_loop"]
    unstable = sum(not p["stable"] for p in cl["operating_points"])
    print(f"  real loop: spectral radius {cl['spectral_radius']:.6f} ({cl['operating_point']}); "
          f"worst over {len(cl['operating_points'])} operating points "
          f"{cl['worst_spectral_radius']:.6f}"
          + (f"; UNSTABLE at {unstable} of them" if unstable else ""))
    print(f"  wrote {', '.join(p.name for p in written)}")
    return 0


def _campaign(args: argparse.Namespace) -> int:
    _agg_backend()
    from .figures import FigureProcess

    # the report is drawn by a child forked now (before Dask's threads), which imports
    # matplotlib while the runs go on
    with FigureProcess(("analysis.campaign_plots", "scenarios.campaign_report")) as figures:
        return _campaign_with(args, figures)


def _campaign_with(args: argparse.Namespace, figures: Any) -> int:
    from .campaign import load_campaign
    from .campaign_exec import CampaignProgress, check_scheduler, parse_ids, run_campaign
    from .campaign_report import drawn_report, write_report
    from .campaign_results import RESULTS_FILE, ResultsTable

    if not args.verbose:    # Dask's scheduler and nannies log every connection at INFO
        # distributed's import sets its loggers' levels from this (it is imported only when
        # a cluster is started); the logger's own level for an import that came before
        os.environ["DASK_LOGGING__DISTRIBUTED"] = "warning"
        logging.getLogger("distributed").setLevel(logging.WARNING)
    if args.scheduler is not None:
        check_scheduler(args.scheduler)
    try:
        campaign = load_campaign(args.campaign, weights=args.weights)
    except KeyboardInterrupt:   # e.g. while a role's net is trained
        print("gimbal campaign: interrupted before any run; nothing written", file=sys.stderr)
        return 130
    n = campaign.runs if args.runs is None else args.runs
    ids = parse_ids(args.ids, n) if args.ids is not None else None
    out = args.outputs.folder(Path(args.out or f"runs/campaign_{campaign.name}"), "--out")
    _check_cache(args.outputs)
    where = (f"scheduler {args.scheduler}" if args.scheduler else
             "serial, in-process" if args.workers == 0 else
             f"local cluster of {args.workers} worker processes")
    what = f"{n} runs" if ids is None else f"{len(ids)} chosen runs"
    print(f"gimbal campaign {campaign.name} (hash {campaign.digest}): {what} of "
          f"{', '.join(campaign.controllers)}, batches of {args.batch_size}, {where} -> {out}")
    tty = sys.stderr.isatty() and not args.quiet
    last = [0.0]

    def progress(state: CampaignProgress) -> None:
        now = time.perf_counter()
        if args.quiet or (not tty and now - last[0] < 5.0 and
                          state.skipped + state.done + state.lost < state.total):
            return
        last[0] = now
        sys.stderr.write(("\r  " if tty else "  ") + state.line() + ("" if tty else "\n"))
        sys.stderr.flush()

    try:
        outcome = run_campaign(campaign, out, runs=args.runs, ids=ids, workers=args.workers,
                               scheduler=args.scheduler, batch_size=args.batch_size,
                               retry_errors=not args.keep_errors, progress=progress)
    except KeyboardInterrupt:
        if tty:
            sys.stderr.write("\n")
        requested = set(range(n) if ids is None else ids)
        with ResultsTable(out / RESULTS_FILE, campaign) as table:
            kept, left = len(table), len(requested - table.done)
        print(f"gimbal campaign: interrupted; {out / RESULTS_FILE} keeps {kept} complete "
              f"rows, {left} of the {len(requested)} requested runs are left: the same "
              "command resumes", file=sys.stderr)
        return 130
    if tty:
        sys.stderr.write("\n")
    for note in outcome.notes:
        print(f"  repaired: {note}", file=sys.stderr)
    summary = (drawn_report(campaign, out, outcome.ids)
               or figures.call(write_report, campaign, out, outcome.ids))
    print(f"  {outcome.progress.line()}; this call ran {len(outcome.ran)}, resumed "
          f"{len(outcome.skipped)}")
    print(f"  completed {summary['completed']}, diverged {summary['diverged']}, errors "
          f"{summary['errors']}, missing {len(summary['missing'])}")
    def fmt(v: float | None) -> str:
        return "n/a" if v is None else f"{v:.4f}"

    for ctrl, c in summary["controllers"].items():
        for axis, a in c["mte_deg"].items():
            print(f"  {ctrl:10s} {axis:9s} MTE p50 {fmt(a['p50'])}, p95 {fmt(a['p95'])}, max "
                  f"{fmt(a['max'])} deg; within {summary['tolerance_deg'][axis]:g} deg: "
                  f"{100 * a['share_within_tolerance']:.1f} %")
        print(f"  {ctrl:10s} both axes within tolerance: "
              f"{100 * c['share_within_tolerance_both']:.1f} %")
    if "fault_ratios" in summary:
        from .fault_report import fault_lines

        print("\n".join(fault_lines(summary["fault_ratios"])))
    for f in summary["failed"][:5]:
        print(f"  run {f['run_id']} {f['status']}: {f['message']}")
    if len(summary["failed"]) > 5:
        print(f"  ... {len(summary['failed']) - 5} more failed runs in summary.json")
    print(f"  wrote {out}/results.h5, summary.json, {len(summary['figures'])} figures")
    if summary["missing"] or summary["errors"]:
        print(f"gimbal campaign: {summary['errors']} runs raised an error and "
              f"{len(summary['missing'])} are missing (diverged runs are results); the same "
              "command retries them", file=sys.stderr)
        return 3
    return 0


def _tune(args: argparse.Namespace) -> int:
    _agg_backend()
    from analysis.robustness import RobustnessLimits
    from codegen import validation as check

    from .campaign_exec import check_scheduler
    from .scenario import load_scenario
    from .tune import STUDY_FILE, TuneProgress, TuneSettings, run_tuning
    from .tune_outputs import number_text, write_outputs

    if not args.verbose:
        import distributed  # noqa: F401  (its import sets its loggers' levels)

        logging.getLogger("distributed").setLevel(logging.WARNING)
    if args.controller != "adrc":
        raise check.ParameterError(f"--controller {args.controller!r}: gimbal tune tunes the "
                                   "ADRC's gains (the assisted controllers run them); allowed: "
                                   "['adrc']")
    if args.scheduler is not None:
        check_scheduler(args.scheduler)
    b_lo, b_hi = _pair(args.b_ratio, "--b-ratio")
    limits = RobustnessLimits(
        phase_margin_deg=check.number(args.phase_margin, "--phase-margin", 0.0, 90.0,
                                      hi_open=True, unit="deg"),
        gain_margin_db=check.number(args.gain_margin, "--gain-margin", 0.0, 60.0, unit="dB"),
        delay_margin_samples=check.number(args.delay_margin, "--delay-margin", 0.0, 1000.0,
                                          unit="samples"),
        b_ratio_range=(check.number(b_lo, "--b-ratio (low end)", 0.0, 1.0, lo_open=True),
                       check.number(b_hi, "--b-ratio (high end)", 1.0, 1000.0)),
        torque_noise_share=check.number(args.torque_noise, "--torque-noise", 0.0, 100.0,
                                        lo_open=True, unit="%") / 100.0,
        torque_limit_share=check.number(args.torque_limit_time, "--torque-limit-time", 0.0,
                                        100.0, unit="%") / 100.0)
    scenario = load_scenario(args.scenario)
    if args.mode:
        scenario = scenario.with_changes(timing={"mode": args.mode})
    if args.duration is not None:
        scenario = scenario.with_duration(args.duration, "--duration")
    if args.controllers_table is not None:
        scenario = scenario.with_controllers_table(args.controllers_table, "--controllers-table")
    settings = TuneSettings(scenario, trials=args.trials, seed=args.seed, sampler=args.sampler,
                            batch_size=args.batch_size, draws=args.draws,
                            example2_plant=not args.no_example2, td=args.tune_td, limits=limits)
    out = args.outputs.folder(Path(args.out), "--out")
    _check_cache(args.outputs)
    where = (f"scheduler {args.scheduler}" if args.scheduler else
             "in-process" if args.workers == 0 else f"{args.workers} local Dask workers")
    print(f"gimbal tune {scenario.name} ({scenario.timing['mode']}, {scenario.duration:g} s): "
          f"{args.trials} trials, sampler {args.sampler}, seed {args.seed}, {where} -> {out}")
    args.kept = (f"every finished trial is kept in {out / STUDY_FILE}: the same command "
                 "resumes")
    t0 = time.perf_counter()

    def progress(state: TuneProgress) -> None:
        if not args.quiet:
            print(f"  {state.line()} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr,
                  flush=True)

    study = run_tuning(settings, out, workers=args.workers, scheduler=args.scheduler,
                       progress=progress)
    data = write_outputs(settings, study, out)
    chosen, legacy = data["chosen"], data["legacy"]
    for label, d in (("chosen", chosen), ("scenario's tuning", legacy)):
        if d is None:
            continue
        r = d["result"]
        nominal = r["mte_by_condition_deg"]["nominal"]
        print(f"  {label} (trial {d['number']}, {'feasible' if r['feasible'] else 'infeasible'}"
              f"): " + ", ".join(f"{k} = {v:.4g}" for k, v in d["params"].items()))
        floor = d["floor_mte_deg"]
        print(f"    MTE objective {number_text(r['mte_deg'], '.4f')} deg, largest Ms "
              f"{number_text(r['ms'], '.2f', 'inf (unstable)')}; {scenario.name} MTE az / el "
              f"{number_text(nominal[0], '.4f')} / {number_text(nominal[1], '.4f')} deg, floor "
              f"{number_text(floor[0], '.4f')} / {number_text(floor[1], '.4f')} deg")
    print(f"  {data['trials_complete']} trials, {data['feasible']} feasible, Pareto front "
          f"{len(data['pareto'])}; {time.perf_counter() - t0:.0f} s")
    print(f"  wrote {out}/controllers.toml, tune.json, pareto.png, pareto.csv, report.md")
    return 0


def _pair(text: str, option: str) -> tuple[float, float]:
    """``"LO,HI"`` as two floats (errors name ``option``)."""
    from codegen.validation import ParameterError

    parts = text.split(",")
    try:
        lo, hi = (float(p) for p in parts)
    except ValueError:
        raise ParameterError(f"{option} {text!r}: expected two numbers LO,HI (e.g. 0.5,2)"
                             ) from None
    return lo, hi


def _list(args: argparse.Namespace) -> int:
    from adaptive.controllers import CONTROLLERS

    from .campaign import discover_campaigns
    from .scenario import discover, load_scenario

    for name in discover():
        sc = load_scenario(name)
        print(f"{name:18s} {sc.timing['mode']:10s} {sc.duration:6.1f} s  {sc.description}")
    print(f"campaigns: {', '.join(discover_campaigns())}")
    print(f"controllers: {', '.join(sorted(CONTROLLERS))}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """Argument parser of the ``gimbal`` command (one sub-command per job)."""
    parser = argparse.ArgumentParser(prog="gimbal", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    sub = parser.add_subparsers(dest="command", required=True)
    regen = sub.add_parser("regenerate", help="derive Eq. 1, generate and compile the model")
    regen.add_argument("--table", default="paper", help="parameter table (name or .toml path)")
    regen.add_argument("--force", action="store_true", help="rebuild even if the cache is valid")
    regen.add_argument("--out", default="runs/model", help="folder for the readable matrices")
    regen.set_defaults(func=_regenerate)
    run = sub.add_parser("run", help="run a scenario and write results, metrics and plots")
    run.add_argument("scenario", help="scenario name (see `gimbal list`) or .toml path")
    run.add_argument("--controllers", action="append",
                     help="controllers to run, comma separated (default: the scenario's)")
    run.add_argument("--out", help="output folder (default runs/<scenario>)")
    run.add_argument("--mode", choices=["continuous", "discrete"], help="override the timing")
    run.add_argument("--scheme", choices=["etdrk4", "rk4"],
                     help="integration scheme (default etdrk4; rk4: the classical sub-stepped "
                          "RK4, for checking)")
    run.add_argument("--ref-scheme", choices=["flow", "rk4"],
                     help="etdrk4, continuous mode: the TD by its flow map (default) or by RK4 "
                          "sub-steps in every step (for checking)")
    run.add_argument("--duration", type=float, help="override the duration [s]")
    run.add_argument("--max-duration", type=float, default=MAX_DURATION_S,
                     help=f"refuse longer runs (default {MAX_DURATION_S:g} s; raise it on purpose)")
    run.add_argument("--python-loop", action="store_true",
                     help="use the plain Python step loop instead of the compiled rollout")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument("--csv", choices=["auto", "full", "decimated", "none"], default="auto",
                     help="CSV outputs: auto = full rate up to 60 s, decimated beyond (default)")
    run.add_argument("--csv-every", type=int, default=10,
                     help="decimated CSV: every n-th sample (default 10)")
    run.add_argument("--h5-compression", choices=["auto", "gzip", "lzf", "none"],
                     default="auto",
                     help="HDF5 filter of <controller>.h5: auto = gzip up to 60 s, none beyond "
                          "(default; uncompressed files are 1.6x larger, gzip costs more CPU "
                          "than the rollout)")
    run.add_argument("--mte-window", type=float, default=10.0,
                     help="length of the per-window MTE [s] (default 10)")
    run.add_argument("--floor-signals", action="store_true",
                     help="also write the floor run's signals (<controller>_floor.h5)")
    run.add_argument("--one-thread", action="store_true",
                     help="no worker threads (used beyond 60 s by default): the floor run "
                          "after its run, the files written between the loop's blocks (the "
                          "same results; for one core)")
    run.add_argument("--max-memory-gb", type=float, default=2.0,
                     help="refuse a run estimated to need more memory (default 2)")
    run.add_argument("--max-disk-gb", type=float, default=5.0,
                     help="refuse a run estimated to write more (default 5)")
    run.add_argument("--weights", help="nn_adrc network file (default: the last `gimbal train`)")
    run.add_argument("--controllers-table", metavar="FILE",
                     help="controller configurations (the layout of adaptive/tables/"
                          "controllers.toml, e.g. a `gimbal tune` result) instead of the "
                          "shipped ones; the scenario's overrides still apply")
    run.set_defaults(func=_run)
    tr = sub.add_parser("train", help="train the NN compensator (data run + LM fit)")
    tr.add_argument("--scenario", default="training", help="training scenario (name or path)")
    tr.add_argument("--out", default="runs/train", help="output folder (default runs/train)")
    tr.add_argument("--seed", type=int, default=0, help="split and initial-weight seed")
    tr.add_argument("--max-iter", type=int, default=200, help="LM iterations at most")
    tr.add_argument("--stride", type=int, default=10, help="keep every N-th sample")
    tr.add_argument("--mode", choices=["continuous", "discrete"], help="override the timing")
    tr.add_argument("--duration", type=float, help="override the duration [s]")
    tr.add_argument("--retrain", action="store_true", help="train even if a cached net fits")
    tr.set_defaults(func=_train)
    rep = sub.add_parser("reproduce", help="the paper end to end: nets, Examples 1 and 2, the "
                         "switch scenario, Tables III and IV beside the paper's numbers")
    rep.add_argument("--out", default="runs/reproduce", help="output folder")
    rep.add_argument("--quiet", action="store_true", help="no progress bars")
    rep.set_defaults(func=_reproduce)
    fit = sub.add_parser("fit-disturbance",
                         help="least-squares fit of the Eq. 7 coefficients from a logged run")
    fit.add_argument("log", help="CSV log (columns: see analysis.disturbance_fit) or a run's "
                     "signal file (.h5: its full-rate q, qd and tau_res)")
    fit.add_argument("--every", type=int, default=1,
                     help="use every N-th sample (default 1; e.g. 10 for an hour of a run)")
    fit.add_argument("--out", default="eq7_fit.toml", help="TOML file to write")
    fit.add_argument("--ridge", type=float, default=0.0, help="ridge regularisation (0: none)")
    fit.add_argument("--allow-incomplete", action="store_true",
                     help="fit the signal file of a run that did not finish (refused by "
                          "default: its samples end early)")
    fit.set_defaults(func=_fit)
    ana = sub.add_parser("analyze", help="stability report of the ADRC tuning: linearised "
                         "ESO, loop margins, b/b0 interval, real closed-loop eigenvalues")
    ana.add_argument("--scenario", default="example1",
                     help="scenario whose plant, controller table and timing are analysed")
    ana.add_argument("--compare", help="scenario supplying the comparison plant (default: "
                     "example2, or example1 when analysing example2)")
    ana.add_argument("--points", type=int, default=9,
                     help="points of the omega_o and omega_c margin sweeps")
    ana.add_argument("--out", default="runs/analysis", help="output folder")
    ana.add_argument("--controllers-table", metavar="FILE",
                     help="analyse the ADRC gains of this controllers table (e.g. a `gimbal "
                          "tune` result) instead of the shipped one")
    ana.set_defaults(func=_analyze)
    camp = sub.add_parser("campaign", help="Monte Carlo or grid campaign of runs on "
                          "dask.distributed (local cluster by default): results table, "
                          "summary.json, figures; resumes into the same --out")
    camp.add_argument("campaign", help="campaign name (see `gimbal list`) or .toml path")
    camp.add_argument("--out", help="output folder (default runs/campaign_<name>)")
    camp.add_argument("--workers", type=int, default=2,
                      help="worker processes of the local cluster (default 2; 0 = serial "
                      "in this process, identical results)")
    camp.add_argument("--scheduler", help="address of a running Dask scheduler "
                      "(tcp://host:8786) instead of a local cluster")
    camp.add_argument("--runs", type=int, help="run only the first N run ids")
    camp.add_argument("--ids", help="run only these run ids, e.g. 3,7,10-12")
    camp.add_argument("--weights", help="nn_adrc network file (default: the campaign file's "
                      "weights, else the last `gimbal train`)")
    camp.add_argument("--keep-errors", action="store_true",
                      help="do not retry the runs whose row is an error (retried by default)")
    camp.add_argument("--batch-size", type=int, default=CAMPAIGN_BATCH,
                      help=f"runs per task (default {CAMPAIGN_BATCH})")
    camp.add_argument("--quiet", action="store_true", help="no progress lines")
    camp.set_defaults(func=_campaign)
    tune = sub.add_parser("tune", help="tune the ADRC bandwidths for the least MTE over a set "
                          "of conditions under robustness constraints; resumes into the same "
                          "--out")
    tune.add_argument("scenario", help="scenario name (see `gimbal list`) or .toml path")
    tune.add_argument("--controller", default="adrc", help="controller to tune (adrc)")
    tune.add_argument("--trials", type=int, default=200, help="complete trials (default 200)")
    tune.add_argument("--seed", type=int, default=0, help="sampler seed (default 0)")
    tune.add_argument("--sampler", default="tpe",
                      choices=["tpe", "tpe-mo", "gp", "nsga2", "cmaes", "random"],
                      help="optimiser (default tpe: see the README's Tuning section)")
    tune.add_argument("--batch-size", type=int, default=8,
                      help="trials evaluated together (default 8)")
    tune.add_argument("--workers", type=int, default=0,
                      help="local Dask worker processes (default 0: in this process)")
    tune.add_argument("--scheduler", help="address of a running Dask scheduler "
                      "(tcp://host:8786) instead")
    tune.add_argument("--mode", choices=["continuous", "discrete"],
                      help="timing mode of the simulations (default: the scenario's)")
    tune.add_argument("--duration", type=float, help="override the duration [s]")
    tune.add_argument("--draws", type=int, default=3,
                      help="uncertainty draws of the robustness campaign among the conditions "
                      "(default 3)")
    tune.add_argument("--no-example2", action="store_true",
                      help="leave Example 2's plant out of the conditions")
    tune.add_argument("--tune-td", action="store_true", help="also tune the TD's r and h0")
    tune.add_argument("--controllers-table", metavar="FILE",
                      help="start from this controllers table instead of the shipped one")
    tune.add_argument("--phase-margin", type=float, default=30.0,
                      help="least phase margin [deg] (default 30)")
    tune.add_argument("--gain-margin", type=float, default=6.0,
                      help="least lower and upper gain margin [dB] (default 6)")
    tune.add_argument("--delay-margin", type=float, default=2.0,
                      help="least delay margin [samples] (default 2)")
    tune.add_argument("--b-ratio", default="0.5,2",
                      help="b/b0 range the stable interval must contain (default 0.5,2)")
    tune.add_argument("--torque-noise", type=float, default=1.0,
                      help="largest RMS torque from encoder noise [%% of the limit] (default 1)")
    tune.add_argument("--torque-limit-time", type=float, default=1.0,
                      help="largest time at the torque limit [%% of the run] (default 1)")
    tune.add_argument("--out", required=True, help="output folder (holds the study)")
    tune.add_argument("--quiet", action="store_true", help="no progress lines")
    tune.set_defaults(func=_tune)
    exp = sub.add_parser("export-controller", help="a scenario's discrete controller as C99 "
                         "sources, checked against a recording of its simulation")
    exp.add_argument("scenario", help="scenario name (see `gimbal list`) or .toml path")
    exp.add_argument("--controller", required=True, choices=["adrc", "nn_adrc", "ctm_adrc"])
    exp.add_argument("--weights", help="nn_adrc network file (default: the last `gimbal train`)")
    exp.add_argument("--precision", choices=["double", "single"], default="double",
                     help="gimbal_real of the C code (default double)")
    exp.add_argument("--duration", type=float, help="override the recording's duration [s]")
    exp.add_argument("--bench-steps", type=int, default=1_000_000,
                     help="steps of the host timing in report.json (default 1e6; 0: none)")
    exp.add_argument("--out", required=True, help="export folder")
    exp.set_defaults(func=_export_controller)
    plant = sub.add_parser("export-plant", help="the scenario's true plant as an FMI 2.0 "
                         "co-simulation FMU (torques and base motion in, encoder angles out)")
    plant.add_argument("scenario", help="scenario name (see `gimbal list`) or .toml path")
    plant.add_argument("--out", required=True, help="FMU file to write (FILE.fmu)")
    plant.set_defaults(func=_export_plant)
    rt = sub.add_parser("rt", help="the exported controller in a real-time loop beside the "
                        "hardware simulator (two processes, shared memory)")
    rt.add_argument("scenario", help="scenario name (see `gimbal list`) or .toml path")
    rt.add_argument("--controller", required=True, choices=["adrc", "nn_adrc", "ctm_adrc"])
    rt.add_argument("--weights", help="nn_adrc network file (default: the last `gimbal train`)")
    rt.add_argument("--duration", type=float, help="override the duration [s]")
    rt.add_argument("--out", required=True, help="output folder (signals, rt.json, logs)")
    rt.add_argument("--lockstep", action="store_true",
                    help="no real time: each side waits for the other every tick")
    rt.add_argument("--wait", choices=["spin", "futex"], default="spin",
                    help="how a process waits for the other's sample or command (default "
                    "spin: the lower latency measured)")
    rt.add_argument("--priority", type=int, default=50,
                    help="SCHED_FIFO priority, 0: normal scheduling (default 50)")
    rt.add_argument("--keep-awake", action="store_true", help="a SCHED_IDLE busy loop on "
                    "each pinned CPU during the run: no idle vCPU (fewer late wake-ups on a VM)")
    rt.add_argument("--timeout-ticks", type=int, default=5, help="ticks without a command "
                    "after which the hardware commands zero torque (default 5)")
    rt.add_argument("--hardware-timeout-ticks", type=int, default=2, help="ticks without a "
                    "sample after which the controller commands zero torque (default 2)")
    rt.add_argument("--mavlink", metavar="URL", help="take the reference from MAVLink "
                    "GIMBAL_DEVICE_SET_ATTITUDE and send the attitude status: udpin:HOST:PORT "
                    "or udpout:HOST:PORT")
    rt.add_argument("--status-hz", type=float, default=50.0,
                    help="GIMBAL_DEVICE_ATTITUDE_STATUS rate with --mavlink (default 50)")
    rt.set_defaults(func=_rt)
    lst = sub.add_parser("list", help="list the shipped scenarios, campaigns and controllers")
    lst.set_defaults(func=_list)
    for command in sub.choices.values():  # -v after the sub-command too: `gimbal run x -v`
        command.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                             help="log progress details")
    return parser


def _show_warning(message: Warning | str, category: type[Warning], filename: str,
                  lineno: int, file: Any = None, line: str | None = None) -> None:
    """A table warning (non-physical inertia, unusual scale) as one line naming the table
    and line; other warnings as Python shows them."""
    from codegen.params import NonphysicalInertiaWarning, UnusualScaleWarning

    if not issubclass(category, (NonphysicalInertiaWarning, UnusualScaleWarning)):
        _SHOW_WARNING(message, category, filename, lineno, file, line)
        return
    if " on purpose in the shipped " in str(message):
        print(f"note: {message}", file=sys.stderr if file is None else file)
        return
    where = f"{filename}:{lineno}: " if filename.endswith(".toml") else ""
    print(f"warning: {where}{message}", file=sys.stderr if file is None else file)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``gimbal`` console command."""
    args = build_parser().parse_args(argv)
    shown_by, warnings.showwarning = warnings.showwarning, _show_warning
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    args.outputs = _Outputs()
    args.kept = _KEPT_ON_INTERRUPT.get(args.command, "nothing was written")
    global _DEPTH
    _DEPTH += 1
    try:
        return int(args.func(args))
    except (ValueError, FileNotFoundError) as exc:   # includes WeightsFileError
        args.outputs.remove_empty()
        print(f"gimbal {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        args.outputs.remove_empty()
        if _DEPTH > 1:          # a step of `gimbal reproduce`: the outer command says it
            raise
        print(f"gimbal {args.command}: interrupted (Ctrl-C); {args.kept}", file=sys.stderr)
        return 130
    except BaseException:
        args.outputs.remove_empty()
        raise
    finally:
        _DEPTH -= 1
        warnings.showwarning = shown_by     # a library caller's warnings are its own again


if __name__ == "__main__":
    sys.exit(main())
