"""Figure-returning plots of the stability analysis: Bode, Nyquist, pole maps, sweeps.

Every function builds its figure with the object-oriented API and returns the
:class:`matplotlib.figure.Figure`; none calls ``plt.show()``. Frequencies in rad/s, gains in dB,
phases in degrees, error amplitudes in degrees.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure
from numpy.typing import NDArray

from .closed_loop_linear import LoopLinearisation
from .eso_analysis import EsoLinearisation
from .frequency import frequency_response
from .linear_loop import LinearLoopResult

__all__ = [
    "plot_loop_bode",
    "plot_loop_nyquist",
    "plot_eso_poles",
    "plot_eso_bandwidth",
    "plot_margins_vs_gain",
    "plot_margins_vs_bandwidth",
    "plot_loop_eigenvalues",
]


def _grid(res: LinearLoopResult) -> NDArray[np.float64]:
    top = np.pi / res.dt if res.dt else 1e5
    return np.geomspace(1.0, top * (1 - 1e-9), 1500)


def plot_loop_bode(results: Mapping[str, LinearLoopResult]) -> Figure:
    """Bode plot of each loop transfer function ``L`` (broken at the plant input)."""
    fig, (ax_m, ax_p) = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
    for label, res in results.items():
        w = _grid(res)
        resp = frequency_response(res.loop, w)
        line, = ax_m.semilogx(w, 20 * np.log10(np.abs(resp)), label=label)
        phase = np.degrees(np.unwrap(np.angle(resp)))
        phase -= 360.0 * np.ceil(phase[0] / 360.0)      # start in (-360, 0]: three integrators
        ax_p.semilogx(w, phase, color=line.get_color())
        ax_m.axvline(res.crossover_rad_s, color=line.get_color(), lw=0.6, ls=":")
    ax_m.axhline(0.0, color="k", lw=0.6)
    ax_p.axhline(-180.0, color="k", lw=0.6)
    ax_m.set_ylabel("|L| [dB]")
    ax_p.set_ylabel("arg L [deg]")
    ax_p.set_xlabel("frequency [rad/s]")
    ax_m.set_ylim(-60, 80)
    ax_m.legend(fontsize=8)
    ax_m.set_title("Loop transfer function at the plant input (dotted: gain crossover)")
    fig.tight_layout()
    return fig


def plot_loop_nyquist(results: Mapping[str, LinearLoopResult]) -> Figure:
    """Nyquist plot of each ``L`` near ``-1``, with the ``1/Ms`` circle of each loop."""
    fig, ax = plt.subplots(figsize=(6, 6))
    t = np.linspace(0, 2 * np.pi, 200)
    for label, res in results.items():
        w = _grid(res)
        resp = frequency_response(res.loop, w)
        line, = ax.plot(resp.real, resp.imag, label=f"{label} (Ms {res.ms:.2f})")
        ax.plot(resp.real, -resp.imag, color=line.get_color(), lw=0.6, ls="--")
        r = 1.0 / res.ms
        ax.plot(-1 + r * np.cos(t), r * np.sin(t), color=line.get_color(), lw=0.6, ls=":")
    ax.plot([-1], [0], "k+", ms=12)
    ax.set_xlim(-3, 1)
    ax.set_ylim(-2, 2)
    ax.set_aspect("equal")
    ax.set_xlabel("Re L")
    ax.set_ylabel("Im L")
    ax.legend(fontsize=8)
    ax.set_title("Nyquist (solid w > 0, dashed w < 0, dotted: distance 1/Ms)")
    fig.tight_layout()
    return fig


def plot_eso_poles(continuous: Mapping[str, EsoLinearisation],
                   discrete: Mapping[str, EsoLinearisation],
                   reference: Mapping[str, EsoLinearisation] | None = None) -> Figure:
    """ESO poles in the linear zone: s-plane (continuous) and z-plane (discrete).

    ``reference`` (label -> ESO, e.g. Gao's design at the same bandwidth) is drawn as circles
    in the s-plane.
    """
    fig, (ax_s, ax_z) = plt.subplots(1, 2, figsize=(10, 4.5))
    for label, eso in continuous.items():
        ax_s.plot(eso.poles.real, eso.poles.imag, "x", ms=9,
                  label=f"{label}: w_o {eso.bandwidth_rad_s:.0f} rad/s")
    for label, eso in (reference or {}).items():
        ax_s.plot(eso.poles.real, eso.poles.imag, "o", mfc="none", ms=12, label=label)
    ax_s.axvline(0, color="k", lw=0.6)
    ax_s.set_xlabel("Re s [rad/s]")
    ax_s.set_ylabel("Im s [rad/s]")
    ax_s.set_title("continuous ESO poles (linear zone)")
    ax_s.legend(fontsize=8)
    t = np.linspace(0, 2 * np.pi, 400)
    ax_z.plot(np.cos(t), np.sin(t), "k", lw=0.6)
    for label, eso in discrete.items():
        ax_z.plot(eso.poles.real, eso.poles.imag, "x", ms=9, label=label)
    ax_z.set_aspect("equal")
    ax_z.set_xlabel("Re z")
    ax_z.set_ylabel("Im z")
    ax_z.set_title("discrete ESO poles (forward Euler)")
    ax_z.legend(fontsize=8)
    fig.tight_layout()
    return fig


def plot_eso_bandwidth(curves: Mapping[str, Mapping[str, NDArray[np.float64]]],
                       delta: Mapping[str, float]) -> Figure:
    """Equivalent ESO bandwidth and slowest pole against the estimation-error amplitude.

    ``curves`` maps a label to :func:`analysis.eso_analysis.eso_bandwidth_vs_amplitude` output,
    ``delta`` the label to its fal linear-zone half width [rad] (drawn as a vertical line).
    """
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for label, c in curves.items():
        amp = np.degrees(c["amplitude_rad"])
        line, = ax.loglog(amp, c["bandwidth_rad_s"], label=f"{label}: l3^(1/3)")
        ax.loglog(amp, c["slowest_pole_rad_s"], color=line.get_color(), ls="--",
                  label=f"{label}: slowest pole")
        ax.axvline(np.degrees(delta[label]), color=line.get_color(), lw=0.6, ls=":")
    ax.set_xlabel("estimation-error amplitude |z1 - y| [deg]")
    ax.set_ylabel("bandwidth [rad/s]")
    ax.set_title("ESO bandwidth against error amplitude (fal describing function; dotted: delta)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def plot_margins_vs_gain(sweeps: Mapping[str, Mapping[str, NDArray[np.float64]]]) -> Figure:
    """Phase margin and Ms against the plant-gain factor ``b/b0``, from
    :func:`analysis.linear_loop.gain_sweep`; unstable factors are left blank."""
    fig, (ax_p, ax_m) = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
    for label, sw in sweeps.items():
        ok = sw["stable"] > 0.5
        pm = np.where(ok, sw["phase_margin_deg"], np.nan)
        ms = np.where(ok, sw["ms"], np.nan)
        line, = ax_p.semilogx(sw["ratio"], pm, label=label)
        ax_m.semilogx(sw["ratio"], ms, color=line.get_color())
    for ax in (ax_p, ax_m):
        ax.axvline(1.0, color="k", lw=0.6)
    ax_m.set_yscale("log")
    ax_p.set_ylabel("phase margin [deg]")
    ax_m.set_ylabel("Ms [-]")
    ax_m.set_xlabel("b / b0")
    ax_p.legend(fontsize=8)
    ax_p.set_title("Margins against plant-gain mismatch (blank: closed loop unstable)")
    fig.tight_layout()
    return fig


def plot_margins_vs_bandwidth(sweeps: Mapping[str, Mapping[str, NDArray[np.float64]]],
                              key: str) -> Figure:
    """Phase margin, smaller gain margin and Ms against ``omega_o`` or ``omega_c``.

    ``sweeps`` maps a label to :func:`analysis.linear_loop.margin_sweep` output over a
    one-point grid in the other bandwidth; ``key`` is ``"omega_o_rad_s"`` or
    ``"omega_c_rad_s"``.
    """
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 7))
    for label, sw in sweeps.items():
        x = sw[key]
        for ax, name in zip(axes, ("phase_margin_deg", "gain_margin_db", "ms"), strict=True):
            ax.semilogx(x, np.ravel(sw[name]), "o-", ms=3, label=label)
    for ax, name in zip(axes, ("phase margin [deg]", "gain margin [dB]", "Ms [-]"),
                        strict=True):
        ax.set_ylabel(name)
    axes[-1].set_xlabel(f"{'omega_o' if key.startswith('omega_o') else 'omega_c'} [rad/s]")
    axes[0].legend(fontsize=8)
    axes[0].set_title("Margins against the bandwidth (gaps: unstable)")
    fig.tight_layout()
    return fig


def plot_loop_eigenvalues(lins: Sequence[LoopLinearisation],
                          predicted: Mapping[str, NDArray[np.complex128]] | None = None
                          ) -> Figure:
    """Eigenvalues of the linearised real closed-loop step against the unit circle.

    Left: the whole disc; right: a zoom near ``z = 1`` where the slow modes sit.
    ``predicted`` (label -> eigenvalues) adds the linear analysis's prediction as circles.
    """
    fig, axes = plt.subplots(1, 2, figsize=(11, 5))
    t = np.linspace(0, 2 * np.pi, 600)
    for ax in axes:
        ax.plot(np.cos(t), np.sin(t), "k", lw=0.6)
        for lin in lins:
            ax.plot(lin.eigenvalues.real, lin.eigenvalues.imag, "x", ms=6,
                    label=f"{lin.label} (rho {lin.spectral_radius:.4f})")
        for label, ev in (predicted or {}).items():
            ax.plot(ev.real, ev.imag, "o", mfc="none", ms=8, label=f"predicted: {label}")
        ax.set_aspect("equal")
        ax.set_xlabel("Re z")
        ax.set_ylabel("Im z")
    axes[0].set_xlim(-1.1, 1.1)
    axes[0].set_ylim(-1.1, 1.1)
    axes[1].set_xlim(0.78, 1.01)
    axes[1].set_ylim(-0.115, 0.115)
    axes[0].set_title("closed-loop step eigenvalues")
    axes[1].set_title("zoom near z = 1")
    axes[1].legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    return fig
