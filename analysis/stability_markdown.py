"""The Markdown text of the stability report (``report.md``), from a :class:`StabilityReport`.

Every number in it comes from the report object (and is also in ``analysis.json``); the text
says where each comes from and what the comparison between the linear analysis and the real
loop shows.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from .eso_analysis import linear_eso

if TYPE_CHECKING:
    from .stability_report import StabilityReport

__all__ = ["report_markdown"]

#: Eigenvalues of the reference point listed side by side (largest magnitude first).
SIDE_BY_SIDE = 14


def _f(x: float | None, fmt: str = ".3g") -> str:
    return "-" if x is None or not math.isfinite(x) else format(x, fmt)


def _z(v: complex) -> str:
    return f"{v.real:.5f} {'+' if v.imag >= 0 else '-'} {abs(v.imag):.5f}j"


def _eso_section(report: StabilityReport, figures: dict[str, str]) -> list[str]:
    lines = ["## 1. ESO, linearised (Eq. 4-5)", "",
             "In the fal linear zone |e| <= delta the ESO is linear with gains l1 = beta01, "
             "l2 = beta02 delta^(alpha1-1), l3 = beta03 delta^(alpha2-1). Equivalent bandwidth "
             "= l3^(1/3) (discrete: geometric mean of the poles' natural frequencies); -3 dB "
             "bandwidths relative to each transfer function's low-frequency asymptote.", "",
             "| axis | mode | l1, l2, l3 | poles | damping | bandwidth [rad/s] | -3 dB "
             "y->z1, y->z2, y->z3, u->z1, u->z2, u->z3 [rad/s] |", "|" + "---|" * 7]
    for mode, per_axis in report.eso.items():
        for ax, e in per_axis.items():
            bw = e.tf_bandwidths()
            tf_bw = ", ".join(_f(bw[k], ".1f") for k in
                              ("y->z1", "y->z2", "y->z3", "u->z1", "u->z2", "u->z3"))
            poles = ", ".join(f"{p.real:.4g}{p.imag:+.2g}j" for p in e.poles)
            lines.append(f"| {ax} | {mode} | {', '.join(f'{v:.4g}' for v in e.gains)} | "
                         f"{poles} | {', '.join(f'{v:.3f}' for v in e.damping)} | "
                         f"{e.bandwidth_rad_s:.2f} | {tf_bw} |")
    same = []
    for ax, e in next(iter(report.eso.values())).items():
        ref = linear_eso(e.bandwidth_rad_s, e.b0)
        same.append(f"{ax} {'is' if np.allclose(e.gains, ref.gains, rtol=1e-9) else 'is not'}")
    lines += ["", "Reference design: Gao's linear ESO at the same bandwidth, gains (3 wo, 3 wo^2, "
              "wo^3), a triple pole at -wo (circles in the pole map; `reference_design` in "
              "the JSON). In its linear zone the tuned ESO " + ", ".join(same)
              + " exactly that design.", "",
              "Outside the linear zone fal's describing-function gain falls like "
              "A^(alpha-1) and the ESO slows down for large estimation errors:", ""]
    for ax, c in report.eso_amplitude.items():
        amp, band = c["amplitude_rad"], c["bandwidth_rad_s"]
        picks = [int(np.argmin(np.abs(np.log(amp / amp[0] / f)))) for f in (1.0, 1e2, 1e3, 1e4)]
        lines.append(f"- {ax}: " + ", ".join(
            f"{band[k]:.1f} rad/s at |e| = {np.degrees(amp[k]):.3g} deg" for k in picks))
    lines += ["", f"![ESO poles]({figures['eso_poles']})", "",
              f"![ESO bandwidth]({figures['eso_bandwidth']})", ""]
    return lines


def _loop_section(report: StabilityReport, figures: dict[str, str]) -> list[str]:
    lines = ["## 2. Loop, linearised (two-degree-of-freedom linear ADRC)", "",
             "Plant as the controller sees it with the CTM in place: b wi/(s^2 (s + wi)), "
             "b = b0, wi = current-loop bandwidth; discrete: zero-order hold and the "
             "computation delay. Loop broken at the plant input. Gain margins are factors on "
             "the plant gain (b/b0); the b/b0 interval comes from the closed-loop roots.", "",
             "| axis | mode | GM low [dB] (b/b0) | GM high [dB] (b/b0) | PM [deg] | crossover "
             "[rad/s] | delay margin [ms] | Ms | bandwidth y/r [rad/s] | max y/d [s^2] | "
             "b/b0 stable (roots) | status |", "|" + "---|" * 12]
    for mode, per_axis in report.loops.items():
        for ax, r in per_axis.items():
            (lo_db, hi_db), (lo, hi) = r.gain_margins_db, r.gain_margins
            interval = ("none (unstable at b = b0)" if r.b_ratio_stable is None
                        else f"[{_f(r.b_ratio_stable[0], '.4f')}, "
                             f"{_f(r.b_ratio_stable[1], '.4f')}]")
            status = "stable" if not r.failing else "**" + "; ".join(r.failing) + "**"
            label = mode if r.dt is None else f"{mode} ({r.delay_steps} sample delay)"
            lines.append(
                f"| {ax} | {label} | {_f(lo_db, '.2f')} ({_f(lo, '.4f')}) | {_f(hi_db, '.2f')} "
                f"({_f(hi, '.4f')}) | {_f(r.phase_margin_deg, '.2f')} | "
                f"{_f(r.crossover_rad_s, '.1f')} | {_f(1e3 * r.delay_margin_s, '.3f')} | "
                f"{_f(r.ms, '.3f')} | {_f(r.bandwidth_rad_s, '.1f')} | "
                f"{_f(r.disturbance_peak, '.3g')} | {interval} | {status} |")
    lines += ["", f"Comparison plant `{report.comparison}`: b/b0 = "
              + ", ".join(f"{ax} {b:.4f}" for ax, b in report.comparison_b.items())
              + " (diagonal of M_true^-1 M_nom at q = 0).", "",
              f"![Bode]({figures['bode']})", "", f"![Nyquist]({figures['nyquist']})", "",
              f"![margins vs b/b0]({figures['margins_gain']})", "",
              f"![margins vs omega_o]({figures['margins_omega_o']})", "",
              f"![margins vs omega_c]({figures['margins_omega_c']})", ""]
    return lines


def _real_loop_section(report: StabilityReport, figures: dict[str, str]) -> list[str]:
    pts = report.closed_loop
    lines = ["## 3. The real closed loop, linearised", "",
             "CasADi Jacobian of the full closed-loop step (Eq. 1 plant, motors and current "
             "loops, Eq. 7, end stops, ADRC with CTM, RK4 sub-steps, delay buffers) at its "
             "fixed point for a held reference and a frozen base. **The encoder quantiser is "
             "bypassed** (`GimbalPlant(quantize=False)`: identity measurement y = q, no "
             "noise): its derivative is zero almost everywhere, through it the loop would "
             "look open.", "",
             "Prediction from item 2: its closed-loop poles mapped through the loop's RK4 "
             "(continuous mode) or as they are (discrete), plus the TD's two modes and the "
             "current PI's cancelled armature mode -R/L; once on b/s^2 (b from "
             "M_true^-1 M_nom at the point), once with each axis's own linearised damping c "
             "and stiffness k (qdd = b u - c qd - k q: Eq. 7 friction and springs, gravity).",
             "", "| operating point | spectral radius | stable | fixed-point residual | b/b0 "
             "(az, el) | c [1/s], k [1/s^2] (az; el) | distance to b/s^2 prediction | "
             "distance with mechanics |", "|" + "---|" * 8]
    for pt in pts:
        lin = pt.lin
        mech = "; ".join(f"{c:.2f}, {k:.2f}" for c, k in zip(pt.damping, pt.stiffness,
                                                             strict=True))
        lines.append(f"| {lin.label} | {lin.spectral_radius:.6f} | {lin.stable} | "
                     f"{lin.residual:.1e} | {pt.b[0]:.4f}, {pt.b[1]:.4f} | {mech} | "
                     f"{pt.distance:.4f} | {pt.distance_mechanics:.2g} |")
    ref = pts[0]
    lines += ["", f"Side by side at the reference point ({ref.lin.label}), largest first:", "",
              "| real eigenvalue | abs | predicted on b/s^2 | predicted with mechanics |",
              "|---|---|---|---|"]
    for k in range(min(SIDE_BY_SIDE, ref.lin.eigenvalues.size)):
        lines.append(f"| {_z(ref.lin.eigenvalues[k])} | {abs(ref.lin.eigenvalues[k]):.6f} | "
                     f"{_z(ref.predicted[k])} | {_z(ref.predicted_mechanics[k])} |")
    worst_plain = max(pt.distance for pt in pts)
    worst_mech = max(pt.distance_mechanics for pt in pts)
    slow = -math.log(ref.lin.spectral_radius) / report.timing["dt_s"]
    lines += ["", "What the difference is:", "",
              f"- On b/s^2 alone item 2 misses the real eigenvalues by up to "
              f"{worst_plain:.3g} over all points; with each axis's own damping and stiffness "
              f"in its plant the largest miss is {worst_mech:.2g}. The difference is the "
              "plant's own-axis mechanics, which the ESO estimates as part of the total "
              "disturbance with its finite bandwidth: at the reference point the slowest mode "
              f"has |z| = {ref.lin.spectral_radius:.6f} ({slow:.1f} rad/s), against damping c = "
              + ", ".join(f"{c:.1f}" for c in ref.damping) + " 1/s (az, el).",
              "- Without Eq. 7 (k_dist = 0) the real loop matches item 2 on b/s^2: "
              + "; ".join(f"{m}: spectral radius {lin.spectral_radius:.6f}, largest distance "
                          f"{d:.2g}" for m, (lin, d) in report.without_eq7.items()) + ".",
              "- What neither prediction holds: the coupling between the axes (inertial, and "
              "Eq. 7's cross terms), the back-emf inside the current loop and, in discrete "
              "mode, the plant's RK4 against the exact zero-order hold.", "",
              f"![eigenvalues]({figures['eigenvalues']})", ""]
    return lines


def report_markdown(report: StabilityReport, figures: dict[str, str]) -> str:
    """The text of ``report.md``.

    Parameters
    ----------
    report : StabilityReport
        The analysis (:func:`analysis.stability_report.analyse_stability`).
    figures : dict
        Figure key (``"eso_poles"``, ``"bode"``, ...) -> file name, relative to the report.

    Returns
    -------
    str
        Markdown.
    """
    t = report.timing
    head = [f"# Stability analysis: {report.scenario}", "",
            f"Scenario `{report.scenario}` (timing mode `{t['mode']}`; discrete analysis at "
            f"dt = {1e3 * t['dt_s']:g} ms with {t['delay_steps']} sample(s) of computation "
            "delay). Every number is also in `analysis.json`.", ""]
    return "\n".join(head + _eso_section(report, figures) + _loop_section(report, figures)
                     + _real_loop_section(report, figures))
