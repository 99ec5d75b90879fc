"""`gimbal tune`: the optimiser over :mod:`scenarios.tuning`'s trials, with a stored study.

The study is an optuna study in ``DIR/study.journal`` (optuna's append-only journal file: a
trial's result is one appended record, so a process killed at any moment leaves every
finished trial readable). Trials are asked and told in batches of ``batch_size``: a batch is
evaluated at once (its trials stacked in the batched rollouts, or split over Dask workers)
and each trial is told as a whole. A stopped tuning resumes with the same command: the trials
of a fully asked batch that were running (asked but not told) are evaluated and told first;
a batch stopped while its trials were asked is failed and asked again; the tuning runs until
``trials`` trials are complete.

Reproducibility: the sampler of each batch is seeded by ``[seed, completed trials]``, so what
it proposes is a pure function of the seed and the finished trials; a resumed tuning finishes
the interrupted batch's trials with the parameters they were asked with (or asks the batch
again from the same seed and history, if it stopped while asking), and ends with the
same trials as an uninterrupted one (tested). The first trial is the scenario's own tuning (the
legacy ADRC), so the baseline is measured on the same conditions.

Samplers (:data:`SAMPLERS`; chosen by measurement, see the README's "Tuning"): ``tpe``
(optuna's multivariate TPE on the MTE, constrained), ``tpe-mo`` (the same on both objectives),
``gp`` (optuna's Gaussian-process sampler on the MTE, constrained), ``nsga2`` (NSGA-II on both
objectives, constrained), ``cmaes`` (CMA-ES on the MTE with a penalty for each violated
constraint: CMA-ES takes no constraints) and ``random``. The Pareto front is read from the
trials whichever sampler made them.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from adaptive.results import AXES
from analysis.robustness import RobustnessLimits
from codegen import validation as check
from codegen.validation import ParameterError

from .scenario import Scenario
from .tuning import (
    AXIS_PARAMS,
    TD_PARAMS,
    SearchSpace,
    TrialResult,
    TuningProblem,
    build_conditions,
    evaluate_trials,
)

__all__ = ["TuneSettings", "TuneProgress", "run_tuning", "load_study", "completed_trials",
           "scenario_params", "sampler_constraints", "SAMPLERS", "MULTI_OBJECTIVE",
           "STUDY_FILE", "DEFAULT_BATCH", "PENALTY"]

log = logging.getLogger(__name__)
SAMPLERS = ("tpe", "tpe-mo", "gp", "nsga2", "cmaes", "random")
#: Samplers that search the two objectives (MTE, robustness) for a front; the others minimise
#: the MTE under the constraints (the front is then read from their trials).
MULTI_OBJECTIVE = ("tpe-mo", "nsga2")
STUDY_FILE = "study.journal"
#: Trials per batch: enough variants for the batched rollout's threads, few enough that the
#: sampler learns between batches.
DEFAULT_BATCH = 8
#: CMA-ES's penalty [deg] per unit of violated constraint (the constraints are relative).
PENALTY = 1.0
_STUDY = "gimbal-tune"
_ASKED = "asked"          # study attribute: the trial numbers of the last fully asked batch


@dataclass(frozen=True)
class TuneSettings:
    """What fixes a tuning's trials (stored with the study; a resume must match)."""

    scenario: Scenario
    trials: int = 200
    """Complete trials to reach."""
    seed: int = 0
    """Sampler seed (the conditions' draws are seeded by their campaign file)."""
    sampler: str = "tpe"
    batch_size: int = DEFAULT_BATCH
    draws: int = 3
    """Uncertainty draws of the ``robustness`` campaign among the conditions."""
    example2_plant: bool = True
    """Example 2's plant is a condition."""
    td: bool = False
    """Tune the TD's ``r`` and ``h0`` too."""
    limits: RobustnessLimits = field(default_factory=RobustnessLimits)
    space: SearchSpace = field(default_factory=SearchSpace)

    def __post_init__(self) -> None:
        """Check the options (errors name them)."""
        check.integer(self.trials, "--trials", 1, 100_000)
        check.integer(self.seed, "--seed", 0, 2**32 - 1)
        check.choice(self.sampler, "--sampler", SAMPLERS)
        check.integer(self.batch_size, "--batch-size", 1, 1024)
        check.integer(self.draws, "--draws", 0, 1000)

    def identity(self) -> dict[str, Any]:
        """Plain data of everything but the trial count (a resume may raise it): the options,
        each condition by its contents (the scenario's tables and files, the uncertainty
        campaign's key, Example 2's plant) and the code that evaluates a trial."""
        from adaptive.loop import _source_closure

        from .campaign import code_sources

        sc = self.scenario
        code = hashlib.sha256()
        for path in sorted({*code_sources(), *_source_closure([Path(__file__).resolve()])}):
            code.update(path.read_bytes())
        conditions = build_conditions(sc, self.draws, example2_plant=self.example2_plant)
        return {"scenario": str(sc.path), "duration_s": sc.duration, "timing": sc.timing,
                "conditions": [c.identity() for c in conditions], "code": code.hexdigest(),
                "controllers_table": str(sc.controllers_table),
                "controllers_table_sha256": hashlib.sha256(
                    sc.controllers_table.read_bytes()).hexdigest(),
                "seed": self.seed, "sampler": self.sampler, "batch_size": self.batch_size,
                "draws": self.draws, "example2_plant": self.example2_plant, "td": self.td,
                "limits": self.limits.to_dict(),
                "space": {k: list(v) for k, v in self.space.__dict__.items()}}

    def problem(self) -> TuningProblem:
        """The trials' evaluation problem (conditions built here)."""
        conds = build_conditions(self.scenario, self.draws, example2_plant=self.example2_plant)
        return TuningProblem(self.scenario, tuple(conds), self.limits, self.td)


@dataclass
class TuneProgress:
    """What the progress callback is told after each batch."""

    total: int
    resumed: int
    """Complete trials found in the study when the call began."""
    done: int = 0
    """Trials completed by this call."""
    feasible: int = 0
    """Feasible trials in the study."""
    best_mte_deg: float = math.nan
    """Lowest MTE objective of a feasible trial [deg]."""

    def line(self) -> str:
        """One line: trials, feasible, best."""
        return (f"{self.resumed + self.done}/{self.total} trials ({self.resumed} resumed), "
                f"{self.feasible} feasible, best MTE {self.best_mte_deg:.4f} deg")


def _optuna() -> Any:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna


def sampler_constraints(r: TrialResult) -> dict[str, float]:
    """The constraints the sampler sees: per kind the worst over axes and modes (fewer
    constraint models for the GP sampler; the feasibility is the same)."""
    out: dict[str, float] = {}
    for key, value in r.constraints.items():
        kind = key.rsplit(".", 1)[-1]
        out[kind] = max(out.get(kind, -math.inf), value)
    return out


def _sampler(name: str, seed: int, settings: TuneSettings) -> Any:
    optuna = _optuna()
    s = optuna.samplers
    if name in ("tpe", "tpe-mo"):
        return s.TPESampler(seed=seed, multivariate=True,
                            n_startup_trials=2 * settings.batch_size)
    if name == "gp":
        return s.GPSampler(seed=seed,
                           n_startup_trials=2 * settings.batch_size)
    if name == "nsga2":
        return s.NSGAIISampler(seed=seed,
                               population_size=max(4, 2 * settings.batch_size))
    if name == "cmaes":
        return s.CmaEsSampler(seed=seed, popsize=max(4, settings.batch_size),
                              warn_independent_sampling=False)
    return s.RandomSampler(seed=seed)


def _directions(sampler: str) -> list[str]:
    return ["minimize", "minimize"] if sampler in MULTI_OBJECTIVE else ["minimize"]


def _storage(out: Path) -> Any:
    optuna = _optuna()
    from optuna.storages.journal import JournalFileBackend

    return optuna.storages.JournalStorage(JournalFileBackend(str(out / STUDY_FILE)))


def load_study(out: Path) -> Any:
    """The stored study of a tuning folder.

    Raises
    ------
    ParameterError
        If ``out`` holds no study.
    """
    if not (Path(out) / STUDY_FILE).is_file():
        raise ParameterError(f"{out}: no {STUDY_FILE} (not a gimbal tune folder)")
    try:
        return _optuna().load_study(study_name=_STUDY, storage=_storage(Path(out)))
    except KeyError:            # the journal is there, the study's first record not yet
        raise ParameterError(f"{out}: {STUDY_FILE} holds no study (yet)") from None


def completed_trials(study: Any) -> list[Any]:
    """The study's complete trials, in trial-number order."""
    optuna = _optuna()
    return sorted(study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,)),
                  key=lambda t: t.number)


def _open(settings: TuneSettings, out: Path, first: dict[str, float]) -> Any:
    """Create the study, or load it and check it was made with the same settings."""
    optuna = _optuna()
    identity = json.loads(json.dumps(settings.identity(), default=str))
    storage = _storage(out)
    names = [s.study_name for s in optuna.get_all_study_summaries(storage)]
    if _STUDY in names:
        study = optuna.load_study(study_name=_STUDY, storage=storage)
        stored = study.user_attrs.get("settings")
        if stored != identity:
            diff = sorted(k for k in identity if stored is None or stored.get(k) != identity[k])
            raise ParameterError(
                f"--out {out}: its {STUDY_FILE} holds a tuning with other settings "
                f"({', '.join(diff)} differ); use another --out or the same options")
        return study
    study = optuna.create_study(study_name=_STUDY, storage=storage,
                                directions=_directions(settings.sampler))
    study.set_user_attr("settings", identity)
    study.enqueue_trial(first)
    return study


def _distributions(settings: TuneSettings) -> dict[str, Any]:
    optuna = _optuna()
    sc = settings.scenario
    ranges = settings.space.ranges(settings.td, float(sc.timing["dt_s"]), sc.timing["mode"])
    return {k: optuna.distributions.FloatDistribution(lo, hi, log=True)
            for k, (lo, hi) in ranges.items()}


def scenario_params(problem: TuningProblem, td: bool) -> dict[str, float]:
    """The scenario's own tuning as trial parameters (the first trial)."""
    table = problem.base_tables()[problem.scenario.timing["mode"]]
    names = AXIS_PARAMS + (TD_PARAMS if td else ())
    return {f"{k}_{axis}": float(table[axis][k]) for axis in AXES for k in names}


def _values(settings: TuneSettings, r: TrialResult) -> list[float]:
    if settings.sampler == "cmaes":
        return [r.mte_deg + PENALTY * sum(max(v, 0.0) for v in r.constraints.values())]
    if settings.sampler in MULTI_OBJECTIVE:
        return [r.mte_deg, min(r.ms, 1e6)]
    return [r.mte_deg]


def _evaluate(problem: TuningProblem, params: list[dict[str, float]], client: Any,
              workers: int) -> list[TrialResult]:
    """In-process, or split over the Dask client's workers (one task per share)."""
    if client is None:
        return evaluate_trials(problem, params)
    n = max(1, min(workers or len(client.scheduler_info()["workers"]), len(params)))
    shares = [list(a) for a in np.array_split(np.arange(len(params)), n) if len(a)]
    futures = [client.submit(evaluate_trials, problem, [params[i] for i in idx], pure=False)
               for idx in shares]
    out: list[TrialResult] = []
    for f in futures:
        out += f.result()
    return out


def run_tuning(settings: TuneSettings, out: Path, *, workers: int = 0,
               scheduler: str | None = None,
               progress: Callable[[TuneProgress], None] | None = None,
               evaluate: Callable[[list[dict[str, float]]], list[TrialResult]] | None = None
               ) -> Any:
    """Run (or resume) the tuning into ``out`` until ``settings.trials`` trials are complete.

    Parameters
    ----------
    settings : TuneSettings
    out : Path
        Folder of the study (``study.journal``), created if missing.
    workers : int
        Local Dask worker processes; 0 evaluates in this process (the batched rollout uses
        the threads).
    scheduler : str, optional
        Address of a running Dask scheduler instead.
    progress : callable, optional
        Called with a :class:`TuneProgress` after every batch.
    evaluate : callable, optional
        Replaces :func:`scenarios.tuning.evaluate_trials` (in-process): trial parameters ->
        results, e.g. an analytic test problem.

    Returns
    -------
    optuna.Study
        The study (its complete trials carry ``user_attrs["result"]``, a
        :meth:`TrialResult.to_dict`).

    Raises
    ------
    ParameterError
        If ``out`` holds a study of other settings.
    KeyboardInterrupt
        With every finished trial kept in the study.
    """
    from contextlib import nullcontext

    from .campaign_exec import MAX_WORKERS, check_scheduler, dask_client

    optuna = _optuna()
    check.integer(workers, "--workers", 0, MAX_WORKERS)
    if scheduler is not None:
        check_scheduler(scheduler)
    problem = settings.problem()
    Path(out).mkdir(parents=True, exist_ok=True)
    study = _open(settings, Path(out), scenario_params(problem, settings.td))
    # A batch stopped before or while its trials were told: if all of it was asked, its
    # running trials were asked with the history the uninterrupted tuning had, so they are
    # evaluated (a pure function of their parameters) and told now, as it would have. A batch
    # stopped while it was asked is failed and asked again from the same seed and history
    # (the samplers ignore failed trials).
    asked = set(study.user_attrs.get(_ASKED, []))
    stale = []
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        if t.number in asked:
            stale.append(optuna.trial.Trial(study, t._trial_id))
            continue
        study.tell(t.number, state=optuna.trial.TrialState.FAIL)
        if "fixed_params" in t.system_attrs:           # the enqueued first trial
            study.enqueue_trial(t.system_attrs["fixed_params"])
    dists = _distributions(settings)
    state = TuneProgress(settings.trials, len(completed_trials(study)))
    distributed = workers > 0 or scheduler is not None
    with (dask_client(workers, scheduler) if distributed else nullcontext()) as client:
        if stale:
            log.info("finishing %d interrupted trials", len(stale))
            params = [t.params for t in stale]
            results = (evaluate(params) if evaluate is not None else
                       _evaluate(problem, params, client, workers))
            _tell(study, settings, stale, results)
            state.done = len(completed_trials(study)) - state.resumed
        _summarise(study, state)
        while True:
            done = len(completed_trials(study))
            if done >= settings.trials:
                break
            study.sampler = _sampler(settings.sampler,
                                     zlib.crc32(f"{settings.seed}:{done}".encode()), settings)
            batch = [study.ask(dists) for _ in range(min(settings.batch_size,
                                                         settings.trials - done))]
            study.set_user_attr(_ASKED, [t.number for t in batch])
            params = [t.params for t in batch]
            results = (evaluate(params) if evaluate is not None else
                       _evaluate(problem, params, client, workers))
            _tell(study, settings, batch, results)
            state.done += len(batch)
            _summarise(study, state)
            if progress is not None:
                progress(state)
    return study


def _tell(study: Any, settings: TuneSettings, trials: list[Any], results: list[Any]) -> None:
    """Store each trial's result, constraints and objective values in the study."""
    import warnings

    for t, r in zip(trials, results, strict=True):
        t.set_user_attr("result", r.to_dict())
        with warnings.catch_warnings():
            # A trial stopped while it was told may have its constraints stored already;
            # optuna keeps them (the same values: a trial's result is a function of its
            # parameters).
            warnings.filterwarnings("ignore", "The constraint value is ignored")
            for key, value in sampler_constraints(r).items():
                t.set_constraint(key, value)
        study.tell(t, _values(settings, r))


def _summarise(study: Any, state: TuneProgress) -> None:
    feasible = [t for t in completed_trials(study) if t.user_attrs["result"]["feasible"]]
    state.feasible = len(feasible)
    state.best_mte_deg = min((t.user_attrs["result"]["mte_deg"] for t in feasible),
                             default=math.nan)
