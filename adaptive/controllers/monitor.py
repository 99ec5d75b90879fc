"""Runtime assurance for the assisted controllers: an in-loop monitor of the assist term.

The Simplex architecture (Seto, Krogh, Sha and Chutinan 1998; Sha 2001): a trusted controller,
an advanced one and a decision module that hands control back to the trusted one. Here the
trusted controller is the legacy ADRC and the advanced part is the assist term of NN-ADRC (the
network's compensating acceleration) or of CTM-ADRC (the second CTM's torque difference). The
monitor decides at every control step ``t_k``, inside the compiled loop, from what the
controller itself sees (the encoder reading ``y``, the reference, the estimator's signals and
its own command; never the simulator's true angle), and scales the assist term by its
**authority** ``a_k`` in [0, 1] in the same step: ``a_k = 0`` leaves the legacy ADRC's command.

Checks at each sample, in this order (the first failing one names the trip):

``non_finite``
    The raw assist term of either axis is NaN or infinite (it never reaches the torque: the
    gate selects zero instead of multiplying, and every evaluation of the term, also at the
    RK4 stages of the continuous mode, is guarded the same way).
``error``
    ``|ref - y| <= error_bound`` per axis [rad]: the measured tracking error.
``size``
    The assist term as a joint torque (NN-ADRC: ``M(v1) du``, the torque the CTM makes of
    it; CTM-ADRC: ``dT`` itself) ``<= size_share`` of the drive's torque limit, per axis.
``rate``
    Its change since the previous sample ``<= rate_share_per_s * dt`` of the torque limit
    (the net's own motion: a blend's steps are not counted, they enter bumplessly).
``benefit``
    The assist must leave less disturbance than it finds. The legacy ADRC's ESO runs beside
    the assisted one, fed the whole applied command, so its ``z3`` estimates the disturbance
    ``d`` the legacy ADRC faces; the assisted ESO would face ``d + b0 a`` (``a`` the term as
    an acceleration). Their mean squares over ``benefit_tau_s`` (first-order averages) must
    keep ``mean (d + b0 a)^2 <= benefit_ratio^2 mean d^2 + benefit_floor^2`` per axis: a
    negated net doubles ``d``, a net ``k`` times too large leaves ``(1 - k) d``. Evaluated
    whether or not the assist acts; gross harm trips at once (``harm_ratio`` over
    ``arm_tau_s``). Arming asks for a clear benefit, soon: the same
    comparison over ``arm_tau_s`` with ``arm_ratio`` and half the floor, on both axes
    throughout the dwell (a hysteresis: a harmful net is not armed where the disturbance is
    small, nor a net that leaves as much as it finds; an armed net is dropped only when it
    does harm).
``envelope``
    (a network) Each input within the envelope of the training data, widened on both sides by
    ``envelope_margin`` times its range (a weights file without an envelope: no check).

State machine. The monitor starts **held off** (authority 0): the assist joins once every
check (the benefit with half its floor) has held for ``dwell_s`` (the estimator's start
transient lies outside any training envelope). Armed, a failing check is a **trip**: the
authority drops to 0 at that sample. Held off, the assist is armed again once the checks
have held for ``dwell_s``; the authority then ramps up to 1 over ``blend_s``. After
``max_trips`` trips the assist stays off for the rest of the run. New network weights (a
version counter in ``p_ctrl``, :meth:`~adaptive.controllers.NnAdrcController.install_weights`)
are blended in over ``blend_s``: the term is ``(1 - b) NN(theta_prev) + b NN(theta)`` with
``b`` ramping from 0 to 1 in steps of ``dt / blend_s``.

**Bumpless transfer** (:meth:`~adaptive.controllers.assisted.AssistedAdrc.sample`). While
the authority is 0 the assisted ESO is the legacy one (its state copied), so the command is
the legacy ADRC's, with an ESO that has tracked the plant all along: a trip hands over
without the transient of an ESO that must first unlearn the assist. Any other change of the
applied term by the monitor (the authority's ramp, the blend of new weights) enters the
assisted ESO's ``z3`` in the same sample (``b0`` times the change), so the command does not
step; the assist's benefit then builds up as the ESO tracks the smaller disturbance.

**Rollback.** A trip within ``rollback_s`` of new weights arriving rolls them back in the
same sample: ``b`` drops to 0 and stays there, so once the assist is armed again it is the
previous net's (``b = 0`` happens only so: a new version starts at ``b = dt / blend_s``). The
online trainer reads it from ``rta_gate`` and restores the previous weights in ``p_ctrl``
(:meth:`~adaptive.controllers.NnAdrcController.restore_weights`).

All of it is CasADi over the controller state (the monitor's states are **sampled**: the loop
updates them once per step with :meth:`decide`, before the step's evaluations, and holds
them over the step, in both timing modes) and over ``p_ctrl`` (the bounds), so new bounds
need no recompile. The per-sample record is three signals: ``rta_gate = [authority,
blend]`` (after the sample's decision), ``rta_trip = [code, value]`` (code 0, or 1 + the
index in :attr:`AssistMonitor.checks` at a trip) and ``rta_bound = [bound of the trip,
trips so far]``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from codegen import validation as check

__all__ = ["AssistMonitor", "MonitorConfig", "MONITOR_SIGNALS"]

#: Signals the monitor adds to the loop's output (each shape (2,)).
MONITOR_SIGNALS = ("rta_gate", "rta_trip", "rta_bound")
_AXES = ("azimuth", "elevation")
#: Age of the weights a run starts with [s]: never new (finite, as every loop state).
_OLD_S = 1e9
#: Index of ``rta_blend`` in the monitor's state (``rta_version``, ``rta_age_s`` follow).
_BLEND = 14
#: Index of the envelope's minima in the monitor's parameters (the maxima follow them).
_LO = 18


@dataclass(frozen=True)
class MonitorConfig:
    """Bounds and timing of the runtime-assurance monitor (the ``[monitor]`` table), in SI.

    The defaults come from the legacy ADRC and the shipped nets on ``example1`` and
    ``example1_imu`` in both timing modes (README, Runtime assurance).
    """

    enabled: bool = True
    """Gate the assist (False: full authority throughout; non-finite terms still blocked)."""
    error_bound: tuple[float, float] = (float(np.deg2rad(0.5)), float(np.deg2rad(0.5)))
    """Largest measured tracking error ``|ref - y|`` per axis [rad] (file:
    ``error_bound_deg``, default 0.5 deg: about twice the legacy ADRC's peak, 0.23 deg)."""
    size_share: float = 0.8
    """Largest assist torque as a share of each drive's torque limit (the shipped nets reach
    0.21 on Example 1 and 0.41 on Example 2)."""
    rate_share_per_s: float = 40.0
    """Largest change of the assist torque [share of the torque limit per second]: 4 % per
    1 ms step (the shipped nets change by at most 0.2 % per step once started, Example 2's
    online nets without the base feed by up to 2 %)."""
    envelope_margin: float = 0.25
    """How far an input may leave its training envelope, as a share of its range."""
    dwell_s: float = 0.1
    """How long every check must hold before the assist is armed (again) [s]."""
    blend_s: float = 0.05
    """Ramp of the authority after arming and of new weights [s] (<= dt: one step)."""
    max_trips: int = 3
    """Trips after which the assist stays off for the rest of the run."""
    rollback_s: float = 1.0
    """A trip within this time of new weights arriving rolls them back (0: never) [s]."""
    benefit_ratio: float = 1.0
    """Largest RMS of the disturbance the assist leaves, as a share of the one it finds, over
    ``benefit_tau_s`` (0: no benefit check)."""
    benefit_tau_s: float = 0.5
    """Averaging time of the benefit check's mean squares [s]."""
    arm_ratio: float = 0.7
    """The benefit arming asks for: the RMS the assist leaves over ``arm_tau_s`` at most this
    share of the one it finds."""
    arm_tau_s: float = 0.1
    """Averaging time of the arming's benefit and of the gross-harm trip [s]."""
    harm_ratio: float = 1.0
    """An armed assist that leaves more than this share of what it finds over ``arm_tau_s``
    trips at once (a negated net leaves 2; new weights forced in negated then act for a few
    samples only)."""
    benefit_floor: tuple[float, float] = (8.0, 8.0)
    """RMS disturbance below which the benefit check always passes, per axis [rad/s^2]
    (file: ``benefit_floor_rad_s2``)."""

    @classmethod
    def off(cls) -> MonitorConfig:
        """No monitoring: the assist at full authority from the first sample and new weights
        acting in one step, as in the paper (non-finite terms are still blocked). What a
        scenario without a ``[monitor]`` table runs."""
        return cls(enabled=False, blend_s=0.0)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str) -> MonitorConfig:
        """Read a ``[monitor]`` table (every key optional; the defaults above).

        Raises
        ------
        ParameterError
            An unknown key or a value out of range, naming ``source`` and the field.
        """
        default = cls()
        keys = {"enabled", "error_bound_deg", "size_share", "rate_share_per_s",
                "envelope_margin", "dwell_s", "blend_s", "max_trips", "rollback_s",
                "benefit_ratio", "benefit_tau_s", "benefit_floor_rad_s2", "arm_ratio",
                "arm_tau_s", "harm_ratio"}
        check.require_keys(d, set(), source, optional=keys)
        error = (check.numbers(d["error_bound_deg"], f"{source}.error_bound_deg", 2, _AXES,
                               lo=0.0, hi=90.0, lo_open=True, unit="deg")
                 if "error_bound_deg" in d else np.rad2deg(default.error_bound))
        floor = (check.numbers(d["benefit_floor_rad_s2"], f"{source}.benefit_floor_rad_s2", 2,
                               _AXES, lo=0.0, hi=1e6, unit="rad/s^2")
                 if "benefit_floor_rad_s2" in d else default.benefit_floor)

        def num(key: str, lo: float, hi: float, unit: str = "", lo_open: bool = False
                ) -> float:
            if key not in d:
                return float(getattr(default, key))
            return check.number(d[key], f"{source}.{key}", lo, hi, lo_open=lo_open, unit=unit)

        return cls(
            enabled=check.boolean(d.get("enabled", True), f"{source}.enabled"),
            error_bound=(float(np.deg2rad(error[0])), float(np.deg2rad(error[1]))),
            size_share=num("size_share", 0.0, 1.0, lo_open=True),
            rate_share_per_s=num("rate_share_per_s", 0.0, 1e6, "1/s", lo_open=True),
            envelope_margin=num("envelope_margin", 0.0, 10.0),
            dwell_s=num("dwell_s", 0.0, 10.0, "s"),
            blend_s=num("blend_s", 0.0, 10.0, "s"),
            rollback_s=num("rollback_s", 0.0, 600.0, "s"),
            benefit_ratio=num("benefit_ratio", 0.0, 100.0),
            benefit_tau_s=num("benefit_tau_s", 0.0, 10.0, "s", lo_open=True),
            benefit_floor=(float(floor[0]), float(floor[1])),
            arm_ratio=num("arm_ratio", 0.0, 100.0),
            arm_tau_s=num("arm_tau_s", 0.0, 10.0, "s", lo_open=True),
            harm_ratio=num("harm_ratio", 0.0, 100.0),
            max_trips=check.integer(d.get("max_trips", default.max_trips),
                                    f"{source}.max_trips", 1, 1_000_000))

    def to_dict(self) -> dict[str, Any]:
        """The ``[monitor]`` table of this configuration (file units)."""
        out = asdict(self)
        out["error_bound_deg"] = [float(np.rad2deg(v)) for v in out.pop("error_bound")]
        out["benefit_floor_rad_s2"] = [float(v) for v in out.pop("benefit_floor")]
        return out


def _axis_of(name: str) -> str:
    """The axis a network input belongs to (``r_a`` -> azimuth), or ``"-"``."""
    return {"a": "azimuth", "e": "elevation"}.get(name.rsplit("_", 1)[-1], "-")


class AssistMonitor:
    """The monitor's states, parameters and CasADi update for one assisted controller.

    Parameters
    ----------
    inputs : sequence of str
        Names of the network's inputs whose envelope is checked (empty: no envelope check).
    blend : bool
        Blend new weights in (a network; adds the ``rta_blend`` and ``rta_version`` states).
    torque_limit : ndarray, shape (2,)
        The drives' torque limits [N m] (the size and rate bounds are shares of them).
    dt : float
        Control step [s].

    Attributes
    ----------
    checks : tuple of dict
        What each trip code names: ``{"cause", "axis"}`` (and ``"input"`` for the envelope).
    """

    def __init__(self, inputs: Sequence[str], blend: bool, torque_limit: NDArray[np.float64],
                 dt: float) -> None:
        self.inputs = tuple(inputs)
        self.blend = blend
        self.torque_limit = np.asarray(torque_limit, dtype=float)
        self.dt = float(dt)
        self.state_names: tuple[str, ...] = (
            "rta_authority", "rta_armed", "rta_held_s", "rta_trips", "rta_prev_a",
            "rta_prev_e", "rta_left_a", "rta_left_e", "rta_found_a", "rta_found_e",
            "rta_left_fast_a", "rta_left_fast_e", "rta_found_fast_a", "rta_found_fast_e",
            *(("rta_blend", "rta_version", "rta_age_s") if blend else ()))
        self.param_names: tuple[str, ...] = (
            "rta_enabled", "rta_error_a", "rta_error_e", "rta_size_a", "rta_size_e",
            "rta_rate_a", "rta_rate_e", "rta_dwell_s", "rta_blend_s", "rta_max_trips",
            "rta_rollback_s", "rta_benefit_ratio", "rta_benefit_tau_s", "rta_floor_a",
            "rta_floor_e", "rta_arm_ratio", "rta_arm_tau_s", "rta_harm_ratio",
            *(f"rta_lo_{n}" for n in self.inputs), *(f"rta_hi_{n}" for n in self.inputs))
        self.checks: tuple[dict[str, str], ...] = (
            *({"cause": c, "axis": ax} for c in ("non_finite", "error", "size", "rate",
                                                 "benefit") for ax in _AXES),
            *({"cause": "envelope", "axis": _axis_of(n), "input": n} for n in self.inputs))

    def params(self, config: MonitorConfig, envelope: NDArray[np.float64] | None
               ) -> NDArray[np.float64]:
        """The monitor's part of ``p_ctrl`` (:attr:`param_names` order).

        ``envelope`` (shape (2, n_inputs): minima, maxima [SI]) is widened by
        ``config.envelope_margin`` times its range; None disables the envelope check.
        """
        lim = self.torque_limit
        n = len(self.inputs)
        if envelope is None:
            lo, hi = np.full(n, -np.inf), np.full(n, np.inf)
        else:
            env = np.asarray(envelope, dtype=float)
            if env.shape != (2, n):
                raise ValueError(f"monitor: envelope must have shape (2, {n}), got {env.shape}")
            pad = config.envelope_margin * (env[1] - env[0])
            lo, hi = env[0] - pad, env[1] + pad
        return np.concatenate([
            [float(config.enabled)], config.error_bound, config.size_share * lim,
            config.rate_share_per_s * lim, [config.dwell_s, config.blend_s,
                                            float(config.max_trips), config.rollback_s,
                                            config.benefit_ratio, config.benefit_tau_s],
            config.benefit_floor, [config.arm_ratio, config.arm_tau_s, config.harm_ratio],
            lo, hi])

    def initial_state(self) -> NDArray[np.float64]:
        """Held off, nothing held yet, no trips; weights of version 0 fully in (and not
        new: no rollback to an earlier net)."""
        x = np.zeros(len(self.state_names))
        if self.blend:
            x[_BLEND], x[_BLEND + 2] = 1.0, _OLD_S
        return x

    def armed_state(self) -> NDArray[np.float64]:
        """Armed with full authority (for evaluating the controller's command directly)."""
        x = self.initial_state()
        x[0:2] = 1.0
        return x

    def blend_step(self, xm: ca.SX, version: ca.SX, p: ca.SX) -> ca.SX:
        """The blend at this sample: one step ``dt / blend_s`` toward 1, from 0 when
        ``version`` (of the weights in ``p_ctrl``) differs from the state's (the ``k``-th
        sample of new weights has ``b = min(1, k dt / blend_s)``); a rolled-back blend
        (``b = 0``) stays 0 until the next version. The weights' age counts from 0."""
        step = self.dt / ca.fmax(p[8], self.dt)
        b_prev, version_prev, age_prev = xm[_BLEND], xm[_BLEND + 1], xm[_BLEND + 2]
        new = version != version_prev
        b = ca.if_else(new, ca.fmin(1.0, step),
                       ca.if_else(b_prev == 0, 0.0, ca.fmin(1.0, b_prev + step)))
        age = ca.if_else(new, 0.0, age_prev + self.dt)
        return ca.vertcat(xm[:_BLEND], b, version, age)

    def acting_before(self, xm: ca.SX, version: ca.SX) -> ca.SX:
        """The state ``xm`` of the previous sample as it reads with this sample's ``p_ctrl``:
        after an install (``version`` new) the net that acted is ``theta_prev``, blend 0
        (exact unless the install came in the middle of a blend)."""
        fresh = version != xm[_BLEND + 1]
        return ca.vertcat(xm[:_BLEND], ca.if_else(fresh, 0.0, xm[_BLEND]), xm[_BLEND + 1:])

    def blend_weight(self, xm: ca.SX) -> ca.SX:
        """Weight of the new net in the term (1 without blending)."""
        return xm[_BLEND] if self.blend else ca.SX(1.0)

    def gate(self, xm: ca.SX, p: ca.SX, term: ca.SX) -> ca.SX:
        """The assist term as applied: ``authority * term``, or exactly 0 where the authority
        is 0 or the term is not finite (a selection: NaN never reaches the result)."""
        auth = ca.if_else(p[0], xm[0], 1.0)
        return ca.vertcat(*(ca.if_else((auth > 0) * (ca.fabs(term[j]) < ca.inf),
                                       auth * term[j], 0.0) for j in range(term.numel())))

    def decide(self, xm: ca.SX, p: ca.SX, error: ca.SX, torque: ca.SX,
               inputs: ca.SX | None, left: ca.SX, found: ca.SX,
               torque_before: ca.SX | None = None) -> tuple[ca.SX, dict[str, ca.SX]]:
        """One sample of the monitor: its next state and its record.

        Parameters
        ----------
        xm : ca.SX
            The monitor's state (:attr:`state_names`; the blend already stepped).
        p : ca.SX
            The monitor's part of ``p_ctrl`` (:attr:`param_names`).
        error : ca.SX, shape (2,)
            Measured tracking error ``ref - y`` [rad].
        torque : ca.SX, shape (2,)
            The raw (ungated) assist term as a joint torque [N m].
        inputs : ca.SX or None
            The network's inputs (:attr:`inputs` order) [SI].
        left, found : ca.SX, shape (2,)
            The disturbance the raw assist would leave and the one the legacy ADRC's ESO
            estimates [rad/s^2] (the benefit check).
        torque_before : ca.SX, optional
            The raw term's torque at this sample under the previous sample's blend (default
            ``torque``): the rate check bounds how fast the net's output moves along the
            trajectory, not the steps of a blend, which enter the command bumplessly.

        Returns
        -------
        xm_next : ca.SX
        signals : dict of str to ca.SX
            :data:`MONITOR_SIGNALS`.
        """
        dt = self.dt
        finite = [ca.fabs(torque[j]) < ca.inf for j in range(2)]
        prev = xm[4:6]
        # first-order averages of the squares over benefit_tau_s (the trip) and arm_tau_s
        # (arming); a non-finite term leaves them as they were
        def average(mean: ca.SX, x: ca.SX, tau: ca.SX) -> ca.SX:
            w = dt / ca.fmax(tau, dt)
            return ca.vertcat(*(ca.if_else(ca.fabs(x[j]) < ca.inf,
                                           mean[j] + w * (x[j] ** 2 - mean[j]), mean[j])
                                for j in range(2)))

        mean_left, mean_found = average(xm[6:8], left, p[12]), average(xm[8:10], found, p[12])
        fast_left, fast_found = (average(xm[10:12], left, p[16]),
                                 average(xm[12:14], found, p[16]))
        allowed = p[11] ** 2 * mean_found + p[13:15] ** 2
        rows: list[tuple[ca.SX, ca.SX, ca.SX]] = [(f, ca.SX(0), ca.SX(0)) for f in finite]
        before = torque if torque_before is None else ca.vertcat(*(
            ca.if_else(ca.fabs(torque_before[j]) < ca.inf, torque_before[j], torque[j])
            for j in range(2)))            # (a non-finite previous net: the term's own step)
        moved = before - prev
        for values, bound in ((ca.fabs(error), p[1:3]), (ca.fabs(torque), p[3:5]),
                              (ca.fabs(moved), p[5:7] * dt)):
            rows += [(values[j] <= bound[j], values[j], bound[j]) for j in range(2)]
        # harm: sustained over benefit_tau_s, or gross over arm_tau_s (harm_ratio)
        fast_allowed = p[17] ** 2 * fast_found + p[13:15] ** 2
        for j in range(2):
            slow_ok, fast_ok = mean_left[j] <= allowed[j], fast_left[j] <= fast_allowed[j]
            rows.append(((p[11] == 0) + slow_ok * fast_ok > 0,
                         ca.if_else(fast_ok, ca.sqrt(mean_left[j]), ca.sqrt(fast_left[j])),
                         ca.if_else(fast_ok, ca.sqrt(allowed[j]), ca.sqrt(fast_allowed[j]))))
        n = len(self.inputs)
        lo, hi = p[_LO:_LO + n], p[_LO + n:_LO + 2 * n]
        for i in range(n):
            x = inputs[i] if inputs is not None else ca.SX(0)
            rows.append(((x >= lo[i]) * (x <= hi[i]), x, ca.if_else(x < lo[i], lo[i], hi[i])))
        ok = ca.SX(1)
        code, value, bound = ca.SX(0), ca.SX(0), ca.SX(0)
        for k, (passed, v, b) in enumerate(rows):
            first = ok * (1 - passed)          # the first failing check
            code += (k + 1) * first
            value += ca.if_else(first, v, 0.0)
            bound += ca.if_else(first, b, 0.0)
            ok = ok * passed
        enabled, armed_prev, trips_prev = p[0], xm[1], xm[3]
        # arming asks for a clear benefit, soon: arm_ratio over arm_tau_s with half the
        # floor (the module docstring's hysteresis)
        shown = ca.SX(1)
        for j in range(2):
            shown = shown * ((p[11] == 0) + (fast_left[j] <= p[15] ** 2 * fast_found[j]
                                             + 0.25 * p[13 + j] ** 2) > 0)
        held = ca.if_else(ok * shown, xm[2] + dt, 0.0)
        trip = enabled * armed_prev * (1 - ok)
        trips = trips_prev + trip
        rearm = (1 - armed_prev) * ok * (held >= p[7] - 0.5 * dt) * (trips < p[9])
        armed = armed_prev * ok + rearm
        auth = armed * ca.fmin(1.0, xm[0] + dt / ca.fmax(p[8], dt))
        new_prev = ca.vertcat(*(ca.if_else(finite[j], torque[j], prev[j]) for j in range(2)))
        tail = xm[_BLEND:]
        if self.blend:          # a trip while the weights are new rolls them back
            rollback = trip * (xm[_BLEND + 2] < p[10] - 0.5 * dt)
            tail = ca.vertcat(ca.if_else(rollback, 0.0, xm[_BLEND]), xm[_BLEND + 1:])
        xm_next = ca.vertcat(auth, armed, held, trips, new_prev, mean_left, mean_found,
                             fast_left, fast_found, tail)
        signals = {"rta_gate": ca.vertcat(ca.if_else(enabled, auth, 1.0),
                                          self.blend_weight(xm_next)),
                   "rta_trip": ca.vertcat(trip * code, ca.if_else(trip, value, 0.0)),
                   "rta_bound": ca.vertcat(ca.if_else(trip, bound, 0.0), trips)}
        return xm_next, signals

    def decode(self, signals: Mapping[str, NDArray[np.float64]], start: int, dt: float
               ) -> list[dict[str, Any]]:
        """The trips in a block of recorded signals (sample ``start`` first), as events
        ``{"kind": "monitor_trip", "t", "axis", "cause", "value", "bound", "trip"}`` (SI:
        s, rad, N m, the input's unit; ``input`` names the input of an envelope trip;
        ``value`` and ``bound`` are None for a non-finite term; ``trip`` counts from 1)."""
        trip, bound = signals["rta_trip"], signals["rta_bound"]
        events = []
        for k in np.flatnonzero(trip[:, 0] > 0.5):
            what = self.checks[int(round(trip[k, 0])) - 1]
            events.append({"kind": "monitor_trip", "t": float((start + k) * dt), **what,
                           "value": None if what["cause"] == "non_finite" else
                           float(trip[k, 1]),
                           "bound": None if what["cause"] == "non_finite" else
                           float(bound[k, 0]),
                           "trip": int(round(bound[k, 1]))})
        return events
