"""What `gimbal tune` evaluates: the search space, the conditions and one trial's figures.

A **trial** is one ADRC tuning: per axis the observer and controller bandwidths ``omega_o``,
``omega_c`` [rad/s] and the control-gain estimate ``b0`` [-] (optionally the TD's ``r``
[rad/s^2] and ``h0`` [s]), the other entries (``delta``) as in the scenario's controller
table. Its **objectives** are the MTE over a set of conditions and a robustness measure; its
**constraints** come from the linear analysis (:mod:`analysis.robustness`) and from the
simulations (time at the torque limit, divergence).

**Conditions** (:func:`build_conditions`): the scenario itself; ``draws`` draws of a campaign's
uncertainty (default the shipped ``robustness`` campaign: masses, CoGs, inertias, Eq. 7 scale,
other flights, encoder noise; draw ``i`` is the campaign's run ``i``, seeded by the campaign
file) applied to the scenario; and Example 2's plant (its distorted parameters and Eq. 7 scale)
under the scenario's inputs. Gains, plant parameters, Eq. 7 and inputs are inputs of the
compiled loop, so all trials of all conditions of one timing mode run through one compiled
loop (:meth:`adaptive.loop.ClosedLoop.run_batch`, a condition's trials stacked in ``p_ctrl``).

- MTE objective [deg]: the mean over conditions and both axes of the MTE (mean
  ``|reference - angle|``); a diverged run counts as :data:`DIVERGED_MTE_DEG`.
- Robustness objective [-]: the largest peak sensitivity ``Ms`` over both axes and both timing
  modes (lower is more robust).
- Constraints, per axis and mode (:data:`analysis.robustness.CONSTRAINTS`), and ``diverged``.
  A trial whose linear loop is unstable in a mode is not simulated.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adaptive.adrc_blocks import AdrcGains
from adaptive.results import AXES
from analysis.robustness import (
    CONSTRAINTS,
    AxisRobustness,
    RobustnessLimits,
    axis_robustness,
    constraint_values,
    encoder_noise_std,
    excess,
)
from analysis.streaming import MetricsAccumulator
from codegen import validation as check
from codegen.validation import ParameterError

from .campaign import Campaign, _target, load_campaign, scenario_digest
from .campaign_runs import cached_loop, prepare_run
from .runner import ScenarioSetup, controller_table, make_controller, setup_scenario
from .scenario import Scenario, load_scenario

__all__ = ["Condition", "TuningProblem", "TrialResult", "SearchSpace", "build_conditions",
           "evaluate_trials", "trial_gains", "constraint_names", "MODES", "DIVERGED_MTE_DEG",
           "AXIS_PARAMS", "TD_PARAMS", "floor_mte"]

MODES = ("continuous", "discrete")
#: MTE [deg] a diverged run counts with (far above any working tuning's).
DIVERGED_MTE_DEG = 10.0
#: Tuned entries per axis, and the TD's (with ``--tune-td``).
AXIS_PARAMS = ("omega_o", "omega_c", "b0")
TD_PARAMS = ("r", "h0")
#: Torque command counted as at the limit above this share of the limit.
_AT_LIMIT = 1.0 - 1e-9


@dataclass(frozen=True)
class SearchSpace:
    """Log-uniform ranges of the tuned entries (the same for both axes)."""

    omega_o: tuple[float, float] = (20.0, 1000.0)
    """Observer bandwidth [rad/s]: from below the legacy 50 rad/s to where the 1 kHz
    forward-Euler ESO leaves its stable range (omega_o dt ~ 1)."""
    omega_c: tuple[float, float] = (20.0, 300.0)
    """Controller (WSEF) bandwidth [rad/s]: up to where the discrete loop's 1-sample delay
    leaves no phase margin."""
    b0: tuple[float, float] = (0.5, 2.0)
    """Control-gain estimate [-] (1 is the CTM's own model)."""
    r: tuple[float, float] = (200.0, 20000.0)
    """TD speed factor [rad/s^2] (``--tune-td``; a 5 deg, 1 Hz reference needs 197)."""
    h0: tuple[float, float] = (1e-4, 5e-3)
    """TD filter factor [s] (``--tune-td``); discrete mode takes at least ``dt``."""

    def ranges(self, td: bool, dt: float, mode: str) -> dict[str, tuple[float, float]]:
        """The search ranges by trial parameter name (``omega_o_azimuth``, ...)."""
        names = AXIS_PARAMS + (TD_PARAMS if td else ())
        out = {}
        for axis in AXES:
            for name in names:
                lo, hi = getattr(self, name)
                if name == "h0" and mode == "discrete":
                    lo = max(lo, dt)
                out[f"{name}_{axis}"] = (lo, hi)
        return out


@dataclass(frozen=True)
class Condition:
    """One condition a trial is simulated under (picklable: a worker builds its set-up)."""

    name: str
    """``nominal``, ``draw<i>`` or ``example2_plant``; ``<name>_floor`` for a floor run."""
    scenario: Scenario
    campaign: str | None = None
    """Campaign whose run ``draw`` supplies the uncertainty, else ``None``."""
    draw: int = 0
    floor: bool = False
    """No Eq. 7 disturbance, base at rest, no noise (the floor run)."""
    campaign_digest: str = ""
    """The campaign's :attr:`scenarios.campaign.Campaign.digest` when the conditions were
    built (a worker refuses a campaign file changed since)."""

    def identity(self) -> dict[str, Any]:
        """Plain data of what fixes this condition's runs (the scenario by its contents)."""
        return {"name": self.name, "scenario": scenario_digest(self.scenario),
                "campaign": self.campaign, "campaign_digest": self.campaign_digest,
                "draw": self.draw, "floor": self.floor}


def build_conditions(scenario: Scenario, draws: int, campaign: str = "robustness",
                     example2_plant: bool = True) -> list[Condition]:
    """The scenario, ``draws`` uncertainty draws of ``campaign`` and Example 2's plant.

    Raises
    ------
    ParameterError
        If ``draws`` is out of range (naming ``--draws``), the campaign cannot be loaded, or
        it varies a quantity the scenario does not have (e.g. a flight log's base motion has
        no seed; naming ``--draws`` and the target).
    """
    check.integer(draws, "--draws", 0, 1000)
    out = [Condition("nominal", scenario)]
    if draws:
        camp = load_campaign(campaign)
        _CAMPAIGNS[(campaign, camp.digest)] = camp
        check.integer(draws, "--draws", 0, camp.runs)
        for v in camp.variables:
            for t in v.targets:
                try:
                    _target(t, f"{camp.path.name}: vary.{v.name}.target", scenario)
                except ParameterError as exc:
                    raise ParameterError(f"--draws {draws}: {exc}; the draws of campaign "
                                         f"{campaign!r} cannot apply to it (use --draws 0)"
                                         ) from None
        out += [Condition(f"draw{i}", scenario, campaign, i, campaign_digest=camp.digest)
                for i in range(draws)]
    if example2_plant:
        ex2 = load_scenario("example2")
        plant = {k: ex2.plant[k] for k in ("params_overrides", "disturbance_scale")}
        out.append(Condition("example2_plant", scenario.with_changes(plant=plant)))
    return out


_CAMPAIGNS: dict[tuple[str, str], Campaign] = {}
_SETUPS: dict[str, ScenarioSetup] = {}


def _campaign(name: str, digest: str) -> Campaign:
    """The campaign ``name`` as it was when the conditions were built (loading hashes the code
    and tables: once per process and campaign state).

    Raises
    ------
    ParameterError
        If the campaign's file, tables or code changed since (another digest).
    """
    if (name, digest) not in _CAMPAIGNS:
        camp = load_campaign(name)
        if camp.digest != digest:
            raise ParameterError(f"campaign {name!r} changed while gimbal tune ran (key "
                                 f"{camp.digest}, the conditions were built with {digest})")
        if len(_CAMPAIGNS) >= 4:
            _CAMPAIGNS.pop(next(iter(_CAMPAIGNS)))
        _CAMPAIGNS[(name, digest)] = camp
    return _CAMPAIGNS[(name, digest)]


def _setup(cond: Condition) -> ScenarioSetup:
    """The condition's set-up, cached in this process by the condition's contents (inputs are
    the expensive part)."""
    sc = cond.scenario
    key = json.dumps(cond.identity(), sort_keys=True)
    if key not in _SETUPS:
        if cond.campaign is None:
            setup = setup_scenario(sc)
        else:
            camp = dataclasses.replace(_campaign(cond.campaign, cond.campaign_digest),
                                       scenarios={sc.name: sc}, base=sc.name,
                                       controllers=("adrc",))
            setup = prepare_run(camp, camp.draw(cond.draw))[0]
        if len(_SETUPS) > 32:
            _SETUPS.pop(next(iter(_SETUPS)))
        _SETUPS[key] = setup
    return _SETUPS[key]


@dataclass(frozen=True)
class TuningProblem:
    """Everything a trial's evaluation needs (picklable, sent to Dask workers)."""

    scenario: Scenario
    """The tuned scenario (its timing mode is the simulated one)."""
    conditions: tuple[Condition, ...]
    limits: RobustnessLimits
    td: bool
    """The TD's ``r`` and ``h0`` are tuned too."""

    def base_tables(self) -> dict[str, dict[str, Any]]:
        """The scenario's ``adrc`` table per timing mode (shipped or user table, overrides)."""
        return {m: controller_table("adrc", self.scenario.with_changes(timing={"mode": m}))
                for m in MODES}


def trial_gains(params: dict[str, float], table: dict[str, Any], td: bool,
                own_h0: bool = False) -> tuple[AdrcGains, AdrcGains]:
    """Both axes' gains of a trial: the tuned entries in the bandwidth form, the rest from
    ``table`` (an ``adrc`` controller table in the bandwidth form).

    ``own_h0`` keeps the table's TD filter factor ``h0`` (the timing mode that was not tuned:
    the written table keeps its own, e.g. discrete mode's ``h0 = dt``; only the tuned mode's
    simulations see the TD)."""
    out = []
    for axis in AXES:
        base = table[axis]
        check.require_keys(base, {"omega_o", "omega_c", "r", "h0", "delta", "b0"},
                           f"[adrc].{axis} (gimbal tune needs the bandwidth form)")
        names = [k for k in AXIS_PARAMS + (TD_PARAMS if td else ())
                 if not (own_h0 and k == "h0")]
        values = {k: float(base[k]) for k in ("omega_o", "omega_c", "r", "h0", "delta", "b0")}
        values.update({k: float(params[f"{k}_{axis}"]) for k in names})
        out.append(AdrcGains.from_bandwidth(**values))
    return out[0], out[1]


@dataclass
class TrialResult:
    """The figures of one trial (:func:`evaluate_trials`)."""

    mte_deg: float
    """MTE objective [deg] (mean over conditions and axes)."""
    ms: float
    """Robustness objective: the largest Ms over axes and modes [-] (inf if unstable)."""
    constraints: dict[str, float]
    """``<mode>.<axis>.<constraint>``, ``sim.<axis>.torque_limit_time`` and ``diverged`` ->
    value (``<= 0`` met; :func:`constraint_names`)."""
    mte_by_condition: dict[str, list[float]]
    """Condition -> [azimuth, elevation] MTE [deg] (nan when not simulated)."""
    at_limit: list[float]
    """Per axis, the largest share over conditions of samples at the torque limit [-]."""
    robustness: dict[str, dict[str, dict[str, Any]]]
    """Mode -> axis -> :meth:`AxisRobustness.to_dict`."""
    simulated: bool

    @property
    def feasible(self) -> bool:
        """Every constraint met."""
        return all(v <= 0.0 for v in self.constraints.values())

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON data (nan and inf as ``None``)."""
        def n(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        return {"mte_deg": n(self.mte_deg), "ms": n(self.ms), "feasible": self.feasible,
                "constraints": {k: n(v) for k, v in self.constraints.items()},
                "mte_by_condition_deg": {k: [n(x) for x in v]
                                         for k, v in self.mte_by_condition.items()},
                "torque_limit_share": [n(x) for x in self.at_limit],
                "robustness": self.robustness, "simulated": self.simulated}


def _robustness(problem: TuningProblem, gains: dict[str, tuple[AdrcGains, AdrcGains]],
                setup: ScenarioSetup) -> dict[str, list[AxisRobustness]]:
    """Per mode, both axes' :func:`analysis.robustness.axis_robustness` on the scenario's
    plant (the CTM's inertia at q = 0, its drives and encoder)."""
    import casadi as ca

    hw = setup.plant.hardware
    noise = encoder_noise_std(hw.encoder.counts_per_rev, hw.encoder.noise_std)
    mass, _ = setup.plant.model.symbolic["mass_bias"](ca.DM.zeros(2), ca.DM.zeros(2),
                                                     ca.DM.zeros(12),
                                                     ca.DM(setup.nominal.to_vector()))
    inertia = np.diag(np.asarray(ca.DM(mass), dtype=float))
    lc = setup.loop_config
    return {m: [axis_robustness(gains[m][j], hw.motors[j], float(inertia[j]),
                                float(setup.plant.torque_limits[j]), noise, lc.dt,
                                m == "discrete", lc.delay_steps) for j in range(2)]
            for m in MODES}


def _simulate(conditions: Sequence[Condition], p_ctrls: NDArray[np.float64]
              ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """MTE [deg] and share at the torque limit, shape (trials, conditions, 2), and whether a
    run diverged, (trials, conditions): each condition's trials in one batched rollout."""
    from .campaign_runs import _threads

    n_t, n_c = p_ctrls.shape[0], len(conditions)
    mte = np.full((n_t, n_c, 2), np.nan)
    at_limit = np.zeros((n_t, n_c, 2))
    diverged = np.zeros((n_t, n_c), dtype=bool)
    for c, cond in enumerate(conditions):
        setup = _setup(cond)
        loop = cached_loop(setup, make_controller("adrc", setup))
        ref, base, noise = setup.inputs(0, setup.n, floor=cond.floor)
        k_dist = setup.plant.k_dist() * (0.0 if cond.floor else 1.0)
        runs = loop.run_batch(loop.initial_state(ref[0]), ref, base, noise, setup.plant.p(),
                              setup.nominal.to_vector(), k_dist, p_ctrls, workers=_threads())
        lim = setup.plant.torque_limits
        for t, run in enumerate(runs):
            if run.status != "ok" or run.n_samples < setup.n:
                diverged[t, c] = True
                mte[t, c] = DIVERGED_MTE_DEG
                continue
            s = run.signals
            acc = MetricsAccumulator(setup.loop_config.dt)
            acc(0, s)
            mte[t, c] = [acc.result()["mte_deg"][axis] for axis in AXES]
            at_limit[t, c] = (np.abs(s["tau_cmd"]) >= _AT_LIMIT * lim).mean(axis=0)
    return mte, at_limit, diverged


def evaluate_trials(problem: TuningProblem, trials: Sequence[dict[str, float]]
                    ) -> list[TrialResult]:
    """Objectives, constraints and details of each trial (one Dask task, or in-process).

    The linear analysis first; trials stable in both modes are then simulated under every
    condition, all of them through one batched rollout per condition.
    """
    tables = problem.base_tables()
    setup = _setup(problem.conditions[0])
    mode = problem.scenario.timing["mode"]
    results: list[TrialResult] = []
    p_rows: list[NDArray[np.float64]] = []
    for params in trials:
        gains = {m: trial_gains(params, tables[m], problem.td, own_h0=m != mode)
                 for m in MODES}
        rob = _robustness(problem, gains, setup)
        cons = {f"{m}.{axis}.{k}": v for m in MODES for j, axis in enumerate(AXES)
                for k, v in constraint_values(rob[m][j], problem.limits).items()}
        stable = all(r.stable for m in MODES for r in rob[m])
        ms = max(r.ms for m in MODES for r in rob[m]) if stable else math.inf
        cons.update({f"sim.{axis}.torque_limit_time": 1.0 for axis in AXES})
        results.append(TrialResult(
            DIVERGED_MTE_DEG, ms, {**cons, "diverged": 1.0},
            {c.name: [math.nan, math.nan] for c in problem.conditions}, [math.nan, math.nan],
            {m: {ax: rob[m][j].to_dict() for j, ax in enumerate(AXES)} for m in MODES},
            stable))
        if stable:
            p_rows.append(np.concatenate([g.to_vector() for g in gains[mode]]))
    sim = [r for r in results if r.simulated]
    if not sim:
        return results
    mte, at_limit, diverged = _simulate(problem.conditions, np.stack(p_rows))
    for i, r in enumerate(sim):
        r.mte_deg = float(mte[i].mean())
        r.mte_by_condition = {c.name: [float(v) for v in mte[i, k]]
                              for k, c in enumerate(problem.conditions)}
        r.at_limit = [float(v) for v in at_limit[i].max(axis=0)]
        for j, axis in enumerate(AXES):
            r.constraints[f"sim.{axis}.torque_limit_time"] = excess(
                r.at_limit[j], problem.limits.torque_limit_share)
        r.constraints["diverged"] = 1.0 if diverged[i].any() else -1.0
    return results


def constraint_names() -> list[str]:
    """The constraint keys of :attr:`TrialResult.constraints`, in a fixed order."""
    return ([f"{m}.{a}.{c}" for m in MODES for a in AXES for c in CONSTRAINTS]
            + [f"sim.{a}.torque_limit_time" for a in AXES] + ["diverged"])


def floor_mte(problem: TuningProblem, trials: Sequence[dict[str, float]]
              ) -> list[list[float]]:
    """Per trial the floor MTE [deg] [azimuth, elevation] of the scenario: the same loop with
    no Eq. 7 disturbance, the base at rest and no noise (what no compensator can remove)."""
    tables = problem.base_tables()
    mode = problem.scenario.timing["mode"]
    p = np.stack([np.concatenate([g.to_vector() for g in trial_gains(t, tables[mode],
                                                                     problem.td)])
                  for t in trials])
    cond = Condition("nominal_floor", problem.scenario, floor=True)
    mte = _simulate([cond], p)[0]
    return [[float(v) for v in mte[i, 0]] for i in range(len(trials))]
