"""Stability report of a scenario's ADRC tuning: ESO, linear loop, real loop; JSON and Markdown.

:func:`analyse_stability` gathers, for both axes and both timing modes (continuous, and
discrete with the scenario's sample time and computation delay):

1. the ESO linearised (:mod:`analysis.eso_analysis`): poles, damping, bandwidths, transfer
   functions, and the bandwidth against the estimation-error amplitude;
2. the linear loop (:mod:`analysis.linear_loop`) on ``axis_plant`` (``b/s^2`` with the CTM,
   current-loop lag): margins, Ms, bandwidths, ``b/b0`` interval, sweeps over ``b/b0``,
   ``omega_o`` and ``omega_c``;
3. the real closed-loop step linearised (:mod:`analysis.closed_loop_linear`) at rest at several
   angles inside the FOR, on the scenario's plant and on a comparison plant (Example 2's, or
   Example 1's when the scenario is Example 2), base at rest and frozen at the sample of the
   scenario's base motion with the largest angular rate; compared with item 2's prediction.

:func:`write_stability_report` writes ``report.md``, the PNG figures and ``analysis.json``
(every number of the report; complex numbers as ``[re, im]``, ``null`` for an infinite or
undefined value). An unstable tuning is reported with the margins that fail, not raised.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

from adaptive.adrc_blocks import AdrcGains
from adaptive.loop import ClosedLoop

from ._json import json_complex
from .closed_loop_linear import (
    LoopLinearisation,
    linear_prediction,
    linearise_closed_loop,
    match_eigenvalues,
    plant_gain_ratio,
)
from .eso_analysis import EsoLinearisation, eso_bandwidth_vs_amplitude, linearise_eso
from .linear_loop import (
    LinearLoopResult,
    adrc_loop_from_gains,
    axis_plant,
    gain_sweep,
    margin_sweep,
)
from .stability_plots import (
    plot_eso_bandwidth,
    plot_eso_poles,
    plot_loop_bode,
    plot_loop_eigenvalues,
    plot_loop_nyquist,
    plot_margins_vs_bandwidth,
    plot_margins_vs_gain,
)

if TYPE_CHECKING:
    from scenarios.runner import ScenarioSetup
    from scenarios.scenario import Scenario

__all__ = ["StabilityReport", "analyse_stability", "report_json", "write_stability_report"]

AXES = ("azimuth", "elevation")
MODES = ("continuous", "discrete")
#: Reference angles [deg] of the real-loop operating points (inside the +-45 / +-20 deg FOR).
ANGLES_DEG = ((0.0, 0.0), (30.0, 10.0), (-40.0, -15.0))
#: Plant-gain factors b/b0 of the margin-against-mismatch sweep.
GAIN_RATIOS = np.geomspace(0.1, 10.0, 121)


@dataclass(frozen=True)
class StabilityReport:
    """Everything :func:`write_stability_report` writes (see the module docstring)."""

    scenario: str
    """Name of the analysed scenario (its plant, controller table and timing)."""
    comparison: str
    """Scenario whose plant is the comparison plant of the real-loop linearisation."""
    timing: dict[str, Any]
    """``dt_s``, ``delay_steps`` (discrete mode) and the scenario's own ``mode``."""
    gains: dict[str, tuple[AdrcGains, AdrcGains]]
    """Per mode, the azimuth and elevation gains."""
    eso: dict[str, dict[str, EsoLinearisation]]
    """Per mode and axis, the ESO in its linear zone (discrete: forward Euler at ``dt``)."""
    eso_amplitude: dict[str, dict[str, NDArray[np.float64]]]
    """Per axis, :func:`~analysis.eso_analysis.eso_bandwidth_vs_amplitude`."""
    loops: dict[str, dict[str, LinearLoopResult]]
    """Per mode and axis, the linear loop on ``axis_plant`` with ``b = b0``."""
    gain_sweeps: dict[str, dict[str, dict[str, NDArray[np.float64]]]]
    """Per mode and axis, :func:`~analysis.linear_loop.gain_sweep` over :data:`GAIN_RATIOS`."""
    bandwidth_sweeps: dict[str, dict[str, dict[str, dict[str, NDArray[np.float64]]]]]
    """``{"omega_o" | "omega_c": {mode: {axis: margin_sweep output}}}``."""
    comparison_b: dict[str, float]
    """Per axis, ``b/b0`` of the comparison plant (diagonal of ``M_true^-1 M_nom`` at 0)."""
    closed_loop: list[LoopLinearisation]
    """All real-loop operating points; the first is the reference point."""
    prediction_distance: list[float]
    """Per operating point, the largest distance to its paired predicted eigenvalue."""
    predictions: dict[str, NDArray[np.complex128]]
    """Per mode, item 2's predicted step eigenvalues for the scenario's plant (its ``b/b0``
    from :func:`~analysis.closed_loop_linear.plant_gain_ratio`)."""
    without_eq7: dict[str, tuple[LoopLinearisation, float]]
    """Per mode, the reference point with ``k_dist = 0`` and its distance to the prediction."""


def _mode_setup(setup: ScenarioSetup, mode: str) -> ScenarioSetup:
    scenario = setup.scenario.with_changes(timing={"mode": mode})
    return dataclasses.replace(setup, scenario=scenario,
                               loop_config=dataclasses.replace(setup.loop_config, mode=mode))


def analyse_stability(scenario: Scenario, comparison: Scenario, sweep_points: int = 9
                      ) -> StabilityReport:
    """Analyse a scenario's ADRC tuning (items 1-3 of the module docstring).

    Parameters
    ----------
    scenario : Scenario
        Plant, controller table (with its overrides) and timing to analyse.
    comparison : Scenario
        Supplies the comparison plant (parameters and Eq. 7) for the real-loop linearisation.
    sweep_points : int
        Points of the ``omega_o`` and ``omega_c`` sweeps (each from 1/4 to 4 times the tuning).

    Returns
    -------
    StabilityReport
    """
    from scenarios.runner import make_controller, setup_scenario

    if comparison.name == scenario.name:
        raise ValueError(f"analyse_stability: the comparison plant must come from another "
                         f"scenario than {scenario.name!r}")

    base_setup = setup_scenario(scenario)
    other = setup_scenario(comparison)
    timing = {"mode": scenario.timing["mode"], "dt_s": base_setup.loop_config.dt,
              "delay_steps": base_setup.loop_config.delay_steps}
    dt, delay = timing["dt_s"], timing["delay_steps"]
    gains, eso, loops, gsw = {}, {}, {}, {}
    bsw: dict[str, dict[str, dict[str, dict[str, NDArray[np.float64]]]]] = {
        "omega_o": {}, "omega_c": {}}
    lins: list[LoopLinearisation] = []
    distances: list[float] = []
    predictions: dict[str, NDArray[np.complex128]] = {}
    without: dict[str, tuple[LoopLinearisation, float]] = {}
    comparison_b: dict[str, float] = {}
    factors = np.geomspace(0.25, 4.0, sweep_points)
    motors = base_setup.plant.hardware.motors
    frozen = _frozen_base(base_setup)
    for mode in MODES:
        setup = _mode_setup(base_setup, mode)
        ctrl = make_controller("adrc", setup)
        g = ctrl.gains                                          # type: ignore[attr-defined]
        gains[mode] = g
        mdt = dt if mode == "discrete" else None
        mdelay = delay if mode == "discrete" else 0
        eso[mode] = {ax: linearise_eso(g[j], dt=mdt) for j, ax in enumerate(AXES)}
        loops[mode] = {ax: adrc_loop_from_gains(g[j], axis_plant(motors[j]), mdt, mdelay)
                       for j, ax in enumerate(AXES)}
        gsw[mode] = {ax: gain_sweep(loops[mode][ax], GAIN_RATIOS) for ax in AXES}
        for key in ("omega_o", "omega_c"):
            bsw[key][mode] = {}
            for j, ax in enumerate(AXES):
                wo, wc = eso[MODES[0]][ax].bandwidth_rad_s, math.sqrt(g[j].k1)
                grid_o, grid_c = ([wo * factors], [wc]) if key == "omega_o" else (
                    [wo], [wc * factors])
                bsw[key][mode][ax] = margin_sweep(g[j], axis_plant(motors[j]),
                                                  np.ravel(grid_o), np.ravel(grid_c), mdt,
                                                  mdelay)
        # the real loop, on both plants
        for name, plant_setup in ((scenario.name, setup), (comparison.name, other)):
            # the same plant with the encoder quantiser bypassed (identity measurement)
            plant = dataclasses.replace(plant_setup.plant, quantize=False)
            loop = ClosedLoop(plant, ctrl, setup.loop_config)
            p_true, k_dist = plant.p(), plant.k_dist()
            p_nom, p_ctrl = setup.nominal.to_vector(), ctrl.params()
            ratio = plant_gain_ratio(loop, p_true, p_nom, np.zeros(2), np.zeros(12))
            b = (float(ratio[0, 0]), float(ratio[1, 1]))
            predicted = linear_prediction(loop, g, b)
            if name == comparison.name:
                comparison_b = dict(zip(AXES, b, strict=True))
            else:
                predictions[mode] = predicted
            for q_deg in ANGLES_DEG:
                for base_label, base in (("base at rest", np.zeros(12)), frozen):
                    label = (f"{name} plant, {mode}, q = ({q_deg[0]:g}, {q_deg[1]:g}) deg, "
                             f"{base_label}")
                    lin = linearise_closed_loop(loop, np.deg2rad(q_deg), base, p_true, p_nom,
                                                k_dist, p_ctrl, label)
                    lins.append(lin)
                    distances.append(float(match_eigenvalues(lin.eigenvalues, predicted)[2]
                                           .max()))
            if name == scenario.name:
                lin0 = linearise_closed_loop(loop, np.zeros(2), np.zeros(12), p_true, p_nom,
                                             np.zeros_like(k_dist), p_ctrl,
                                             f"{name} plant, {mode}, q = 0, no Eq. 7")
                d0 = float(match_eigenvalues(lin0.eigenvalues, predictions[mode])[2].max())
                without[mode] = (lin0, d0)
    amp = np.geomspace(0.1, 1e3, 60)                     # in units of each axis's delta
    eso_amp = {ax: eso_bandwidth_vs_amplitude(g, amp * g.delta)
               for ax, g in zip(AXES, gains[MODES[0]], strict=True)}
    # the reference point first: the scenario's plant and mode, q = 0, base at rest
    first = next(k for k, lin in enumerate(lins) if lin.label.startswith(
        f"{scenario.name} plant, {timing['mode']}, q = (0, 0) deg, base at rest"))
    order = [first] + [k for k in range(len(lins)) if k != first]
    return StabilityReport(scenario.name, comparison.name, timing, gains, eso, eso_amp, loops,
                           gsw, bsw, comparison_b, [lins[k] for k in order],
                           [distances[k] for k in order], predictions, without)


def _frozen_base(setup: ScenarioSetup) -> tuple[str, NDArray[np.float64]]:
    """The base-motion sample with the largest angular rate, and its label."""
    values = setup.base.values
    k = int(np.argmax(np.linalg.norm(values[:, 3:6], axis=1)))
    return f"base frozen at t = {k * setup.loop_config.dt:.3f} s", values[k].copy()


# -- serialisation ---------------------------------------------------------------------------
def report_json(report: StabilityReport) -> dict[str, Any]:
    """The report's numbers as plain data (the content of ``analysis.json``)."""
    mode = report.timing["mode"]
    axes: dict[str, Any] = {}
    for j, ax in enumerate(AXES):
        eso = report.eso[MODES[0]][ax].to_dict()
        eso["discrete"] = report.eso["discrete"][ax].to_dict()
        eso["bandwidth_vs_amplitude"] = {k: v.tolist()
                                         for k, v in report.eso_amplitude[ax].items()}
        axes[ax] = {"gains": {m: report.gains[m][j].to_dict() for m in MODES}, "eso": eso,
                    "loop": report.loops[mode][ax].to_dict(),
                    "loop_by_mode": {m: report.loops[m][ax].to_dict() for m in MODES},
                    "comparison_plant_b_ratio": report.comparison_b[ax]}
    ref = report.closed_loop[0]
    points = [{"label": lin.label, "mode": lin.mode,
               "q_deg": np.degrees(lin.q_ref).tolist(), "base": lin.base.tolist(),
               "spectral_radius": lin.spectral_radius, "stable": lin.stable,
               "fixed_point_residual": lin.residual, "max_distance_to_prediction": d,
               "eigenvalues": json_complex(lin.eigenvalues)}
              for lin, d in zip(report.closed_loop, report.prediction_distance, strict=True)]
    closed = {"spectral_radius": ref.spectral_radius, "eigenvalues": json_complex(ref.eigenvalues),
              "operating_point": ref.label,
              "worst_spectral_radius": max(p["spectral_radius"] for p in points),
              "quantiser": "bypassed (GimbalPlant(quantize=False): y = q, no noise)",
              "operating_points": points,
              "prediction": {m: json_complex(v) for m, v in report.predictions.items()},
              "without_eq7": {m: {"spectral_radius": lin.spectral_radius,
                                  "max_distance_to_prediction": d}
                              for m, (lin, d) in report.without_eq7.items()}}
    return {"scenario": report.scenario, "comparison_plant": report.comparison,
            "timing": report.timing, "axes": axes, "closed_loop": closed}


# -- Markdown and files ----------------------------------------------------------------------
def _f(x: float | None, fmt: str = ".3g") -> str:
    return "-" if x is None or not math.isfinite(x) else format(x, fmt)


def _loop_rows(report: StabilityReport) -> list[str]:
    rows = ["| axis | mode | GM low [dB] (b/b0) | GM high [dB] (b/b0) | PM [deg] | crossover "
            "[rad/s] | delay margin [ms] | Ms | bandwidth y/r [rad/s] | max y/d [s^2] | "
            "b/b0 stable (roots) | status |", "|" + "---|" * 12]
    for mode in MODES:
        for ax in AXES:
            r = report.loops[mode][ax]
            (lo_db, hi_db), (lo, hi) = r.gain_margins_db, r.gain_margins
            interval = ("none (unstable)" if r.b_ratio_stable is None
                        else f"[{_f(r.b_ratio_stable[0], '.4f')}, "
                             f"{_f(r.b_ratio_stable[1], '.4f')}]")
            status = "stable" if not r.failing else "; ".join(r.failing)
            label = mode if mode == "continuous" else (
                f"discrete ({r.delay_steps} sample delay)")
            rows.append(
                f"| {ax} | {label} | {_f(lo_db, '.2f')} ({_f(lo, '.4f')}) | {_f(hi_db, '.2f')} "
                f"({_f(hi, '.4f')}) | {_f(r.phase_margin_deg, '.2f')} | "
                f"{_f(r.crossover_rad_s, '.1f')} | {_f(1e3 * r.delay_margin_s, '.3f')} | "
                f"{_f(r.ms, '.3f')} | {_f(r.bandwidth_rad_s, '.1f')} | "
                f"{_f(r.disturbance_peak, '.3g')} | {interval} | {status} |")
    return rows


def _markdown(report: StabilityReport, figures: dict[str, str]) -> str:
    mode = report.timing["mode"]
    lines = [f"# Stability analysis: {report.scenario}", "",
             f"Scenario `{report.scenario}` (timing mode `{mode}`; discrete analysis at "
             f"dt = {1e3 * report.timing['dt_s']:g} ms with {report.timing['delay_steps']} "
             "sample(s) of computation delay). Every number is also in `analysis.json`.", "",
             "## 1. ESO, linearised (Eq. 4-5)", "",
             "In the fal linear zone |e| <= delta the ESO is linear with gains l1 = beta01, "
             "l2 = beta02 delta^(alpha1-1), l3 = beta03 delta^(alpha2-1). Equivalent bandwidth "
             "= l3^(1/3); -3 dB bandwidths relative to each transfer function's low-frequency "
             "asymptote.", "",
             "| axis | mode | l1, l2, l3 | poles | damping | bandwidth [rad/s] | -3 dB y->z1, "
             "y->z2, y->z3, u->z3 [rad/s] |", "|" + "---|" * 7]
    for m in MODES:
        for ax in AXES:
            e = report.eso[m][ax]
            bw = e.tf_bandwidths()
            tf_bw = ", ".join(_f(bw[k], ".1f") for k in ("y->z1", "y->z2", "y->z3", "u->z3"))
            poles = ", ".join(f"{p.real:.4g}{p.imag:+.2g}j" for p in e.poles)
            lines.append(f"| {ax} | {m} | {', '.join(f'{v:.4g}' for v in e.gains)} | {poles} | "
                         f"{', '.join(f'{v:.3f}' for v in e.damping)} | "
                         f"{e.bandwidth_rad_s:.2f} | "
                         f"{tf_bw} |")
    lines += ["", "Outside the linear zone fal's describing-function gain falls like "
              "A^(alpha-1): the ESO slows down for large estimation errors.", "",
              f"![ESO poles]({figures['eso_poles']})", "",
              f"![ESO bandwidth]({figures['eso_bandwidth']})", "",
              "## 2. Loop, linearised (two-degree-of-freedom linear ADRC)", "",
              "Plant as the controller sees it with the CTM in place: b wi/(s^2 (s + wi)), "
              "b = b0, wi = current-loop bandwidth. Loop broken at the plant input. Gain "
              "margins are factors on the plant gain (b/b0); the b/b0 interval is found from "
              "the closed-loop roots.", ""]
    lines += _loop_rows(report)
    lines += ["", f"Comparison plant `{report.comparison}`: b/b0 = "
              + ", ".join(f"{ax} {report.comparison_b[ax]:.4f}" for ax in AXES)
              + " (diagonal of M_true^-1 M_nom at q = 0).", "",
              f"![Bode]({figures['bode']})", "", f"![Nyquist]({figures['nyquist']})", "",
              f"![margins vs b/b0]({figures['margins_gain']})", "",
              f"![margins vs omega_o]({figures['margins_omega_o']})", "",
              f"![margins vs omega_c]({figures['margins_omega_c']})", "",
              "## 3. The real closed loop, linearised", "",
              "CasADi Jacobian of the full closed-loop step (Eq. 1 plant, motors and current "
              "loops, Eq. 7, end stops, ADRC with CTM, RK4 sub-steps, delay buffers) at its "
              "fixed point for a held reference and a frozen base. **The encoder quantiser is "
              "bypassed** (`GimbalPlant(quantize=False)`: identity measurement y = q, no "
              "noise): its derivative is zero almost everywhere, through it the loop would "
              "look open.", "",
              "| operating point | spectral radius | stable | fixed-point residual | max "
              "distance to item-2 prediction |", "|---|---|---|---|---|"]
    for lin, d in zip(report.closed_loop, report.prediction_distance, strict=True):
        lines.append(f"| {lin.label} | {lin.spectral_radius:.6f} | {lin.stable} | "
                     f"{lin.residual:.1e} | {d:.4f} |")
    ref = report.closed_loop[0]
    slow = -math.log(ref.spectral_radius) / report.timing["dt_s"]
    lines += ["", "Item 2 predicts the step eigenvalues as its closed-loop poles mapped through "
              "the loop's RK4 (continuous) or taken as they are (discrete), plus the two TD "
              "modes and the current PI's cancelled armature mode -R/L. Without the Eq. 7 "
              "disturbance the real loop matches that prediction closely:", ""]
    for m, (lin, d) in report.without_eq7.items():
        lines.append(f"- {m}: k_dist = 0, spectral radius {lin.spectral_radius:.6f}, largest "
                     f"distance to the prediction {d:.2g}")
    lines += ["", "With Eq. 7 the slowest mode moves towards z = 1 (reference point: spectral "
              f"radius {ref.spectral_radius:.6f}, time constant {1e3 / slow:.1f} ms, "
              f"{slow:.1f} rad/s): the viscous friction and cable springs are part of the real "
              "plant's linearisation but not of b/s^2; the ESO has to estimate them as "
              "disturbance, and its finite bandwidth leaves a slow mode near the friction "
              "pole c/J. The remaining small differences come from the back-emf in the current "
              "loop, the inertial coupling of the axes, and, in discrete mode, the plant's RK4 "
              "against the exact zero-order hold.", "",
              f"![eigenvalues]({figures['eigenvalues']})", ""]
    return "\n".join(lines)


def write_stability_report(report: StabilityReport, out_dir: str | Path) -> list[Path]:
    """Write ``report.md``, the PNG figures and ``analysis.json`` into ``out_dir``.

    Returns
    -------
    list of Path
        The files written.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    loops = {f"{ax}, {m}": report.loops[m][ax] for m in MODES for ax in AXES}
    gsw = {f"{ax}, {m}": report.gain_sweeps[m][ax] for m in MODES for ax in AXES}
    bsw = {key: {f"{ax}, {m}": report.bandwidth_sweeps[key][m][ax] for m in MODES for ax in AXES}
           for key in ("omega_o", "omega_c")}
    ref_mode = report.timing["mode"]
    shown = [lin for lin in report.closed_loop if lin.label.endswith("base at rest")
             and "q = (0, 0)" in lin.label]
    figs = {
        "eso_poles": plot_eso_poles({ax: report.eso[MODES[0]][ax] for ax in AXES},
                                    {ax: report.eso["discrete"][ax] for ax in AXES}),
        "eso_bandwidth": plot_eso_bandwidth(report.eso_amplitude,
                                            {ax: report.gains[MODES[0]][j].delta
                                             for j, ax in enumerate(AXES)}),
        "bode": plot_loop_bode(loops),
        "nyquist": plot_loop_nyquist(loops),
        "margins_gain": plot_margins_vs_gain(gsw),
        "margins_omega_o": plot_margins_vs_bandwidth(bsw["omega_o"], "omega_o_rad_s"),
        "margins_omega_c": plot_margins_vs_bandwidth(bsw["omega_c"], "omega_c_rad_s"),
        "eigenvalues": plot_loop_eigenvalues(shown, {ref_mode: report.predictions[ref_mode]}),
    }
    written = []
    names = {}
    for key, fig in figs.items():
        path = out / f"{key}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)
        names[key] = path.name
    (out / "report.md").write_text(_markdown(report, names))
    (out / "analysis.json").write_text(json.dumps(report_json(report), indent=1))
    return [out / "report.md", out / "analysis.json", *written]
