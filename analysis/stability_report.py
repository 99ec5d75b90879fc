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
from scipy.optimize import linear_sum_assignment

from adaptive.adrc_blocks import AdrcGains
from adaptive.loop import ClosedLoop

from ._json import json_complex, json_number
from .closed_loop_linear import (
    LoopLinearisation,
    axis_mechanics,
    linear_prediction,
    linearise_closed_loop,
    match_eigenvalues,
    plant_gain_ratio,
)
from .eso_analysis import (
    EsoLinearisation,
    eso_bandwidth_vs_amplitude,
    linear_eso,
    linearise_eso,
)
from .linear_loop import (
    LinearLoopResult,
    adrc_loop_from_gains,
    axis_plant,
    gain_sweep,
    margin_sweep,
)
from .stability_markdown import report_markdown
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

__all__ = ["RealLoopPoint", "StabilityReport", "analyse_stability", "report_json",
           "write_stability_report"]

AXES = ("azimuth", "elevation")
MODES = ("continuous", "discrete")
#: Reference angles [deg] of the real-loop operating points (inside the +-45 / +-20 deg FOR).
ANGLES_DEG = ((0.0, 0.0), (30.0, 10.0), (-40.0, -15.0))
#: Plant-gain factors b/b0 of the margin-against-mismatch sweep.
GAIN_RATIOS = np.geomspace(0.1, 10.0, 121)


@dataclass(frozen=True)
class RealLoopPoint:
    """One linearised operating point of the real loop with the linear analysis's predictions."""

    lin: LoopLinearisation
    """The linearised step (eigenvalues, fixed point)."""
    b: NDArray[np.float64]
    """Per axis ``b/b0`` at this point (:func:`~analysis.closed_loop_linear.plant_gain_ratio`)."""
    damping: NDArray[np.float64]
    """Per axis own-axis damping [1/s] (:func:`~analysis.closed_loop_linear.axis_mechanics`)."""
    stiffness: NDArray[np.float64]
    """Per axis own-axis stiffness [1/s^2]."""
    predicted: NDArray[np.complex128]
    """Item 2's eigenvalues on ``b/s^2`` (with the lag), paired with :attr:`lin`'s."""
    predicted_mechanics: NDArray[np.complex128]
    """The same with the axis's own damping and stiffness in the plant, paired likewise."""

    @property
    def distance(self) -> float:
        """Largest distance between a real eigenvalue and its partner in :attr:`predicted`."""
        return float(np.abs(self.lin.eigenvalues - self.predicted).max())

    @property
    def distance_mechanics(self) -> float:
        """Largest distance to :attr:`predicted_mechanics`."""
        return float(np.abs(self.lin.eigenvalues - self.predicted_mechanics).max())


def _paired(lin: LoopLinearisation, predicted: NDArray[np.complex128]
            ) -> NDArray[np.complex128]:
    """``predicted`` reordered to pair with ``lin.eigenvalues`` (least total distance)."""
    rows, cols = linear_sum_assignment(np.abs(lin.eigenvalues[:, None] - predicted[None, :]))
    out = np.empty_like(predicted)
    out[rows] = predicted[cols]
    return out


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
    closed_loop: list[RealLoopPoint]
    """All real-loop operating points; the first is the reference point (the scenario's plant
    and mode, q = 0, base at rest)."""
    without_eq7: dict[str, tuple[LoopLinearisation, float]]
    """Per mode, the reference point with ``k_dist = 0`` and its distance to the prediction."""


def _mode_setup(setup: ScenarioSetup, mode: str) -> ScenarioSetup:
    scenario = setup.scenario.with_changes(timing={"mode": mode})
    return dataclasses.replace(setup, scenario=scenario,
                               loop_config=dataclasses.replace(setup.loop_config, mode=mode))


def _with_b_ratio(res: LinearLoopResult, b0: float) -> LinearLoopResult:
    """``res`` (the loop on the nominal plant, ``b = 1``) with its stable interval of plant-gain
    factors expressed as ``b/b0`` (the same for the shipped ``b0 = 1``)."""
    if res.b_ratio_stable is None or b0 == 1.0:
        return res
    lo, hi = res.b_ratio_stable
    return dataclasses.replace(res, b_ratio_stable=(lo / b0, hi / b0))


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
    points: list[RealLoopPoint] = []
    without: dict[str, tuple[LoopLinearisation, float]] = {}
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
        loops[mode] = {ax: _with_b_ratio(adrc_loop_from_gains(g[j], axis_plant(motors[j]), mdt,
                                                              mdelay), g[j].b0)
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
        for name, plant_setup in ((scenario.name, setup), (comparison.name, other)):
            points += _real_loop_points(name, mode, plant_setup, setup, ctrl, frozen)
        without[mode] = _without_eq7(scenario.name, mode, setup, ctrl)
    amp = np.geomspace(0.1, 1e3, 60)                     # in units of each axis's delta
    eso_amp = {ax: eso_bandwidth_vs_amplitude(g, amp * g.delta)
               for ax, g in zip(AXES, gains[MODES[0]], strict=True)}
    # the reference point first: the scenario's plant and mode, q = 0, base at rest
    first = next(k for k, pt in enumerate(points) if pt.lin.label.startswith(
        f"{scenario.name} plant, {timing['mode']}, q = (0, 0) deg, base at rest"))
    order = [first] + [k for k in range(len(points)) if k != first]
    comparison_b = dict(zip(AXES, next(pt.b for pt in points
                                       if pt.lin.label.startswith(comparison.name)), strict=True))
    return StabilityReport(scenario.name, comparison.name, timing, gains, eso, eso_amp, loops,
                           gsw, bsw, {ax: float(v) for ax, v in comparison_b.items()},
                           [points[k] for k in order], without)


def _real_loop_points(name: str, mode: str, plant_setup: ScenarioSetup, setup: ScenarioSetup,
                      ctrl: Any, frozen: tuple[str, NDArray[np.float64]]
                      ) -> list[RealLoopPoint]:
    """Linearise the real loop (``plant_setup``'s plant, ``setup``'s controller and timing) at
    every angle of :data:`ANGLES_DEG`, base at rest and frozen, and predict each point."""
    # the same plant with the encoder quantiser bypassed (identity measurement)
    plant = dataclasses.replace(plant_setup.plant, quantize=False)
    loop = ClosedLoop(plant, ctrl, setup.loop_config)
    p_true, k_dist = plant.p(), plant.k_dist()
    p_nom, p_ctrl = setup.nominal.to_vector(), ctrl.params()
    out = []
    for q_deg in ANGLES_DEG:
        for base_label, base in (("base at rest", np.zeros(12)), frozen):
            label = f"{name} plant, {mode}, q = ({q_deg[0]:g}, {q_deg[1]:g}) deg, {base_label}"
            q = np.deg2rad(q_deg)
            lin = linearise_closed_loop(loop, q, base, p_true, p_nom, k_dist, p_ctrl, label)
            b = np.diag(plant_gain_ratio(loop, p_true, p_nom, q, base)).copy()
            damping, stiffness = axis_mechanics(loop, lin, p_true, k_dist)
            plain = _paired(lin, linear_prediction(loop, ctrl.gains, b))
            mech = _paired(lin, linear_prediction(loop, ctrl.gains, b, damping, stiffness))
            out.append(RealLoopPoint(lin, b, damping, stiffness, plain, mech))
    return out


def _without_eq7(name: str, mode: str, setup: ScenarioSetup, ctrl: Any
                 ) -> tuple[LoopLinearisation, float]:
    """The scenario's loop at rest at q = 0 with ``k_dist = 0``, against item 2 on ``b/s^2``."""
    plant = dataclasses.replace(setup.plant, quantize=False)
    loop = ClosedLoop(plant, ctrl, setup.loop_config)
    p_nom = setup.nominal.to_vector()
    lin = linearise_closed_loop(loop, np.zeros(2), np.zeros(12), plant.p(), p_nom,
                                np.zeros_like(plant.k_dist()), ctrl.params(),
                                f"{name} plant, {mode}, q = 0, no Eq. 7")
    b = np.diag(plant_gain_ratio(loop, plant.p(), p_nom, np.zeros(2), np.zeros(12)))
    dist = match_eigenvalues(lin.eigenvalues, linear_prediction(loop, ctrl.gains, b))[2]
    return lin, float(dist.max())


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
        eso["reference_design"] = _reference_eso(report, ax).to_dict()
        eso["bandwidth_vs_amplitude"] = {k: v.tolist()
                                         for k, v in report.eso_amplitude[ax].items()}
        axes[ax] = {"gains": {m: report.gains[m][j].to_dict() for m in MODES}, "eso": eso,
                    "loop": report.loops[mode][ax].to_dict(),
                    "loop_by_mode": {m: report.loops[m][ax].to_dict() for m in MODES},
                    "comparison_plant_b_ratio": report.comparison_b[ax]}
    ref = report.closed_loop[0]
    points = [{"label": pt.lin.label, "mode": pt.lin.mode,
               "q_deg": np.degrees(pt.lin.q_ref).tolist(), "base": pt.lin.base.tolist(),
               "spectral_radius": pt.lin.spectral_radius, "stable": pt.lin.stable,
               "fixed_point_residual": pt.lin.residual, "b_ratio": pt.b.tolist(),
               "damping_1_s": pt.damping.tolist(), "stiffness_1_s2": pt.stiffness.tolist(),
               "max_distance_to_prediction": pt.distance,
               "max_distance_to_prediction_with_mechanics": pt.distance_mechanics,
               "eigenvalues": json_complex(pt.lin.eigenvalues),
               "predicted": json_complex(pt.predicted),
               "predicted_with_mechanics": json_complex(pt.predicted_mechanics)}
              for pt in report.closed_loop]
    closed = {"spectral_radius": ref.lin.spectral_radius,
              "eigenvalues": json_complex(ref.lin.eigenvalues), "operating_point": ref.lin.label,
              "worst_spectral_radius": max(p["spectral_radius"] for p in points),
              "quantiser": "bypassed (GimbalPlant(quantize=False): y = q, no noise)",
              "operating_points": points,
              "without_eq7": {m: {"spectral_radius": lin.spectral_radius,
                                  "max_distance_to_prediction": d}
                              for m, (lin, d) in report.without_eq7.items()}}
    sweeps = {"b_ratio": {m: {ax: _arrays(report.gain_sweeps[m][ax]) for ax in AXES}
                          for m in MODES},
              **{key: {m: {ax: _arrays(report.bandwidth_sweeps[key][m][ax]) for ax in AXES}
                       for m in MODES} for key in ("omega_o", "omega_c")}}
    return {"scenario": report.scenario, "comparison_plant": report.comparison,
            "timing": report.timing, "axes": axes, "sweeps": sweeps, "closed_loop": closed}


def _reference_eso(report: StabilityReport, axis: str) -> EsoLinearisation:
    """Gao's bandwidth-parameterised linear ESO at the configured ESO's bandwidth."""
    eso = report.eso[MODES[0]][axis]
    return linear_eso(eso.bandwidth_rad_s, eso.b0)


def _arrays(d: dict[str, NDArray[np.float64]]) -> dict[str, Any]:
    """A sweep's arrays as lists, ``null`` where a value is not finite (unstable)."""
    return {k: np.vectorize(json_number, otypes=[object])(v).tolist() for k, v in d.items()}


# -- files ---------------------------------------------------------------------------------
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
    shown = [pt.lin for pt in report.closed_loop if pt.lin.label.endswith("base at rest")
             and "q = (0, 0)" in pt.lin.label]
    ref = report.closed_loop[0]
    figs = {
        "eso_poles": plot_eso_poles({ax: report.eso[MODES[0]][ax] for ax in AXES},
                                    {ax: report.eso["discrete"][ax] for ax in AXES},
                                    {f"{ax}: Gao's linear ESO": _reference_eso(report, ax)
                                     for ax in AXES}),
        "eso_bandwidth": plot_eso_bandwidth(report.eso_amplitude,
                                            {ax: report.gains[MODES[0]][j].delta
                                             for j, ax in enumerate(AXES)}),
        "bode": plot_loop_bode(loops),
        "nyquist": plot_loop_nyquist(loops),
        "margins_gain": plot_margins_vs_gain(gsw),
        "margins_omega_o": plot_margins_vs_bandwidth(bsw["omega_o"], "omega_o_rad_s"),
        "margins_omega_c": plot_margins_vs_bandwidth(bsw["omega_c"], "omega_c_rad_s"),
        "eigenvalues": plot_loop_eigenvalues(shown, {
            "b/s^2": ref.predicted, "with own-axis mechanics": ref.predicted_mechanics}),
    }
    written = []
    names = {}
    for key, fig in figs.items():
        path = out / f"{key}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)
        names[key] = path.name
    (out / "report.md").write_text(report_markdown(report, names))
    (out / "analysis.json").write_text(json.dumps(report_json(report), indent=1))
    return [out / "report.md", out / "analysis.json", *written]
