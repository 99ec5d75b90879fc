"""Adaptation in a scenario: NN-ADRC roles, their weights, the plant switch, the online trainer.

A scenario's ``[learning]`` table names **roles**: NN-ADRC run under its own name with its
own weights plan (``nn_adrc_old``: one net throughout; ``nn_adrc_offline``: the paper's switch
to an offline-retrained net at ``switch.t_s``; ``nn_adrc_online``: the
:class:`~adaptive.nn.OnlineTrainer` from the start net on). ``weights`` names a training
scenario (``training`` for Example 1, ``training_example2``): the net is trained on it by
:func:`scenarios.training.train` with ``gimbal train``'s settings, or the valid cached net of
the same data, settings and seed is reused. ``[switch]`` changes the plant's parameters and
Eq. 7 scale at ``t_s`` for every controller.

Each run's :class:`~scenarios.schedule.InputSchedule` carries these changes into the rollout
(:func:`scenarios.runner.simulate`), and :class:`AdaptationMetrics` measures, chunk by chunk,
``mte_deg_adapted`` (the MTE from ``learning.adapted_from_s`` to the end) and ``recovery_s``
(the time after the plant switch until the MTE over a sliding 1 s window that lies wholly after
the switch is back within :data:`RECOVERY_TOLERANCE` of its value over the second before it).
"""

from __future__ import annotations

import functools
import hashlib
import logging
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from adaptive.controllers import NnAdrcController
from adaptive.hardware import load_hardware
from adaptive.loop import ClosedLoop
from adaptive.plant import GimbalPlant
from adaptive.results import AXES
from codegen import load_params

from .schedule import InputChange, InputSchedule

if TYPE_CHECKING:           # torch: imported by the functions that train, load or adapt a net
    from adaptive.nn import OnlineTrainer, TrainingConfig
    from adaptive.nn.mlp import MlpCompensator

    from .scenario import Scenario

__all__ = ["AdaptationMetrics", "RECOVERY_TOLERANCE", "RECOVERY_WINDOW_S", "TRAIN_SEED",
           "adaptation_block", "load_role_net", "make_schedule", "never_acted",
           "online_trainer", "resolve_weights", "switched_plant", "train_config",
           "train_scenario_net"]

log = logging.getLogger(__name__)
#: Recovery: the sliding-window MTE within this factor of its pre-switch value.
RECOVERY_TOLERANCE = 1.2
#: Length of the sliding MTE window for the recovery time [s].
RECOVERY_WINDOW_S = 1.0
#: ``gimbal train``'s seed, so that roles and the command share cached nets.
TRAIN_SEED = 0


def train_config() -> TrainingConfig:
    """``gimbal train``'s defaults (stride 10, at most 200 LM iterations), shared by roles."""
    from adaptive.nn import LmConfig, TrainingConfig

    return TrainingConfig(stride=10, lm=LmConfig(max_iter=200))


def train_scenario_net(scenario: Scenario) -> Path:
    """The net of the training ``scenario`` as given (its controllers table and timing
    included): trained on its run with ``gimbal train``'s settings and seed, or the valid
    cached net of the same data reused. ``nn/latest.json`` (``gimbal run``'s default net) is
    left as it was: a role's or a benchmark's net is not the user's last ``gimbal train``."""
    from .training import collect_training_set, nn_cache_dir, train

    data, _ = collect_training_set(scenario)
    pointer = nn_cache_dir() / "latest.json"
    before = pointer.read_bytes() if pointer.is_file() else None
    net = train(data, train_config(), TRAIN_SEED)
    if before is not None:
        pointer.write_bytes(before)
    log.info("%s net %s: %s", scenario.name, "reused" if net.reused else "trained",
             net.weights)
    return net.weights


@functools.lru_cache(maxsize=8)
def _trained(name: str, file_sha: str) -> Path:
    from .scenario import load_scenario

    log.info("training set from %s (%s)", name, file_sha[:12])
    return train_scenario_net(load_scenario(name))


def resolve_weights(ref: str, nets: Mapping[str, str | Path] | None = None) -> Path:
    """The weights file of a role's ``weights`` entry.

    ``nets`` maps training-scenario names to weights files to use instead (tests, or nets
    already trained); otherwise a ``.safetensors`` path is used as is and a training
    scenario's net is trained or reused from the cache (memoised per process).
    """
    if nets and ref in nets:
        return Path(nets[ref])
    if ref.endswith(".safetensors"):
        return Path(ref)
    from .scenario import SCENARIO_DIR

    sha = hashlib.sha256((SCENARIO_DIR / f"{ref}.toml").read_bytes()).hexdigest()
    return _trained(ref, sha)


def load_role_net(path: Path, controller: NnAdrcController) -> MlpCompensator:
    """Load a net for ``controller`` (its inputs, outputs and layout are checked)."""
    from adaptive.nn import load_compensator

    model, _ = load_compensator(path, expect_inputs=controller.input_names,
                                expect_outputs=controller.output_names,
                                expect_layout=controller.layout)
    return model


def switched_plant(plant: GimbalPlant, plant_table: Mapping[str, Any],
                   switch: Mapping[str, Any]) -> GimbalPlant:
    """The plant after ``[switch]``: the scenario's parameter table with the switch's
    overrides and its Eq. 7 scale (same model and hardware otherwise)."""
    params = load_params(plant_table["params"],
                         overrides=[*plant_table["params_overrides"],
                                    *switch["params_overrides"]])
    scale = switch["disturbance_scale"]
    hardware = load_hardware(plant_table["hardware"], overrides={
        "disturbance": {"scale": {"azimuth": float(scale[0]), "elevation": float(scale[1])}}})
    return GimbalPlant(plant.model, params, hardware, quantize=plant.quantize)


def online_trainer(ctrl: NnAdrcController, setup: Any, initial: MlpCompensator,
                   inject: Callable[[MlpCompensator, int], MlpCompensator] | None = None
                   ) -> OnlineTrainer:
    """The scenario's online trainer (its ``[online]`` table) for NN-ADRC ``ctrl`` from the
    net ``initial``: the estimator's smoother for its targets and, with ``replay_s > 0``,
    the closed-loop replay of its candidates on the scenario's nominal model; ``inject``
    as :class:`~adaptive.nn.OnlineTrainer`'s (fault injection)."""
    from adaptive.nn import OnlineConfig, OnlineTrainer
    from adaptive.nn.online import rts_smoother

    scenario = setup.scenario
    config = OnlineConfig.from_dict(scenario.online, f"{scenario.path.name}: online")
    replay = None
    if config.replay_s > 0:
        from adaptive.controllers.replay import ClosedLoopReplay

        replay = ClosedLoopReplay(ctrl, setup.nominal.to_vector(), ctrl.params())
    est = ctrl.estimator
    return OnlineTrainer(config, setup.loop_config.dt, initial,
                         smoother=rts_smoother(est.F, est.K, est.C_rts), replay=replay,
                         inject=inject)


def make_schedule(name: str, loop: ClosedLoop, setup: Any, floor: bool,
                  nets: Mapping[str, str | Path] | None = None) -> InputSchedule | None:
    """The input schedule of controller (or role) ``name`` on the scenario of ``setup``
    (a :class:`~scenarios.runner.ScenarioSetup`); None if nothing changes during the run."""
    scenario = setup.scenario
    dt = setup.loop_config.dt
    changes: list[InputChange] = []
    # a change at or after the run's end is never applied (setup_scenario warns of it): its
    # tables are not even loaded
    if scenario.switch and int(round(scenario.switch["t_s"] / dt)) < setup.n:
        new = switched_plant(setup.plant, scenario.plant, scenario.switch)
        changes.append(InputChange(int(round(scenario.switch["t_s"] / dt)), "plant switch",
                                   p_true=new.p(), k_dist=new.k_dist()))
    role = scenario.roles.get(name)
    trainer = None
    install = restore = None
    ctrl = loop.controller
    if role is not None:
        if not isinstance(ctrl, NnAdrcController):
            raise TypeError(f"role {name}: controller {ctrl.name} has no network")
        install, restore = ctrl.install_weights, ctrl.restore_weights
        if "switch" in role and int(round(role["switch"]["t_s"] / dt)) < setup.n:
            net = load_role_net(resolve_weights(role["switch"]["weights"], nets), ctrl)
            changes.append(InputChange(int(round(role["switch"]["t_s"] / dt)), "weights switch",
                                       theta=net.flat_parameters()))
        if role["online"] and not floor:
            initial = load_role_net(resolve_weights(role["weights"], nets), ctrl)
            trainer = online_trainer(ctrl, setup, initial)
    if not changes and trainer is None:
        return None
    return InputSchedule(changes, trainer, install, floor=floor, restore=restore)


class AdaptationMetrics:
    """Chunk sink: tracking error in bins of ``bin_s`` for adapted-MTE and recovery metrics.

    Parameters
    ----------
    dt : float
        Control step [s].
    n : int
        Steps of the run.
    bin_s : float
        Bin length [s] (the resolution of the windows).
    """

    def __init__(self, dt: float, n: int, bin_s: float = 0.1) -> None:
        self.dt = dt
        self.bin = max(1, int(round(bin_s / dt)))
        n_bins = -(-n // self.bin)
        self.sums = np.zeros((n_bins, len(AXES)))
        self.counts = np.zeros(n_bins)

    def __call__(self, start: int, signals: Mapping[str, NDArray[np.float64]]) -> None:
        """Add one chunk's |ref - q| [rad]."""
        err = np.abs(signals["ref"] - signals["q"])
        idx = (start + np.arange(err.shape[0])) // self.bin
        np.add.at(self.sums, idx, err)
        np.add.at(self.counts, idx, 1.0)

    def mte_deg(self, t0: float, t1: float) -> dict[str, float]:
        """MTE over ``[t0, t1)`` [deg] (bin resolution)."""
        b0, b1 = int(round(t0 / (self.bin * self.dt))), int(round(t1 / (self.bin * self.dt)))
        c = self.counts[b0:b1].sum()
        m = np.rad2deg(self.sums[b0:b1].sum(axis=0) / max(c, 1.0))
        return {ax: float(m[j]) for j, ax in enumerate(AXES)}

    def sliding_deg(self, window_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """MTE over the window ending at each bin edge: times [s] and (n, 2) values [deg]."""
        w = max(1, int(round(window_s / (self.bin * self.dt))))
        cs = np.vstack([np.zeros((1, len(AXES))), np.cumsum(self.sums, axis=0)])
        cc = np.concatenate([[0.0], np.cumsum(self.counts)])
        ends = np.arange(w, len(self.counts) + 1)
        mte = (cs[ends] - cs[ends - w]) / np.maximum(cc[ends] - cc[ends - w], 1.0)[:, None]
        t = np.asarray(ends * (self.bin * self.dt), dtype=np.float64)
        return t, np.asarray(np.rad2deg(mte), dtype=np.float64)

    def summary(self, duration: float, adapted_from_s: float | None,
                switch_s: float | None) -> dict[str, Any]:
        """``mte_deg_adapted`` with its window, and ``recovery_s`` per axis after a switch
        (None if the window never comes back within the tolerance)."""
        out: dict[str, Any] = {}
        if adapted_from_s is not None and adapted_from_s < duration:
            out["mte_deg_adapted"] = self.mte_deg(adapted_from_s, duration)
            out["adapted_window_s"] = [adapted_from_s, duration]
        if switch_s is not None and switch_s + RECOVERY_WINDOW_S <= duration:
            t, mte = self.sliding_deg(RECOVERY_WINDOW_S)
            pre = self.mte_deg(switch_s - RECOVERY_WINDOW_S, switch_s)
            after = t >= switch_s + RECOVERY_WINDOW_S - 1e-9
            rec: dict[str, float | None] = {}
            for j, ax in enumerate(AXES):
                ok = np.flatnonzero(after & (mte[:, j] <= RECOVERY_TOLERANCE * pre[ax]))
                rec[ax] = float(t[ok[0]] - switch_s) if ok.size else None
            peak = {ax: float(mte[after | (t > switch_s), j].max()) for j, ax in enumerate(AXES)}
            out.update(recovery_s=rec, pre_switch_mte_deg=pre, post_switch_peak_mte_deg=peak,
                       recovery_rule=f"sliding {RECOVERY_WINDOW_S:g} s MTE wholly after the "
                                     f"switch <= {RECOVERY_TOLERANCE:g} x the second before it")
        return out


def adaptation_block(scenario: Any, acc: AdaptationMetrics, meta: Mapping[str, Any]
                     ) -> dict[str, Any]:
    """The adaptation entries of a controller's ``metrics.json`` (empty for a scenario with
    neither a plant switch nor roles): adapted MTE, recovery, applied changes, trainer."""
    if not scenario.switch and not scenario.roles:
        return {}
    out = acc.summary(scenario.duration, scenario.learning.get("adapted_from_s"),
                      scenario.switch.get("t_s") if scenario.switch else None)
    for key in ("input_changes", "online"):
        if key in meta:
            out[key] = meta[key]
    if "online" in meta:
        out["online"] = {**meta["online"],
                         "accepted_never_acted": len(never_acted(meta, scenario.duration))}
    return out


def never_acted(meta: Mapping[str, Any], duration: float) -> list[dict[str, Any]]:
    """The online trainer's accepted updates whose weights would act at or after the run's
    end (``latency_steps`` reaching past it): they never acted."""
    dt = float(meta["timing"]["dt_s"])
    return [r for r in meta.get("online_updates", [])
            if r["status"] == "accepted" and r["t_active_s"] is not None
            and r["t_active_s"] > duration - 0.5 * dt]
