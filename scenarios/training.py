"""The NN training job (paper Fig. 6): training data from a scenario run, LM fit, stored weights.

1. **Data** (:func:`collect_training_set`): the training scenario is run with NN-ADRC carrying
   no network (:meth:`~adaptive.controllers.NnAdrcController.null_theta`), which is exactly the
   calibrated ADRC with the encoder-based estimator riding along, so the inputs are what the
   network will see at run time: the estimates ``(r, r_dot, r_ddot)`` of both axes. The target
   is the paper's compensating acceleration ``Delta r_ddot = u_applied - r_ddot_hat``: the
   acceleration command the CTM turned into torque (after saturation) minus the plant's
   estimated acceleration. Training is offline, so that estimate is the estimator's
   Rauch-Tung-Striebel smoother over the logged encoder samples (same design; it uses the
   future, and has no lag: 0.04 rad/s^2 RMS error on the training run against 1 rad/s^2 for
   the causal filter, see README); the inputs stay causal, as at run time. The first
   :data:`SETTLE_S` seconds (the estimator and the TD starting from rest) are left out.
   The set is stored as NPZ with its metadata (scenario and its file hash, seeds, timing,
   envelope) and a content hash.
2. **Fit** (:func:`adaptive.nn.fit_compensator`): subsampling, train/validation split,
   Levenberg-Marquardt with early stopping, seeded.
3. **Store**: the weights are kept in the cache, ``$GIMBAL_CACHE_DIR/nn/<key>/`` (default
   ``~/.cache/gimbal-adrc/nn/``), keyed by the training set's content hash, the training
   settings and the seed, so the same command reuses a valid trained net instead of training
   again; ``nn/latest.json`` names the weights written last, which ``gimbal run`` uses when
   no ``--weights`` is given.
"""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adaptive.controllers import NnAdrcController
from adaptive.nn import (
    PAPER_INPUTS,
    PAPER_OUTPUTS,
    MlpCompensator,
    TrainingConfig,
    TrainingReport,
    WeightsFileError,
    fit_compensator,
    load_compensator,
    save_compensator,
)
from adaptive.results import SimResult
from codegen import cache
from codegen.params import ParameterError

from .runner import make_controller, setup_scenario, simulate
from .scenario import Scenario

__all__ = ["TrainingSet", "TrainedNet", "collect_training_set", "train", "default_weights",
           "nn_cache_dir", "SETTLE_S", "TORQUE_FRACTION"]

log = logging.getLogger(__name__)
#: Start of each run left out of the training set [s] (estimator and TD transients).
SETTLE_S = 0.5
#: Largest share of a drive's torque limit the training run may use (the issue's 80 %).
TORQUE_FRACTION = 0.8
WEIGHTS_FILE = "weights.safetensors"
#: What a cached net holds (part of its key): a net cached before the input envelope was
#: stored with the weights has another key and is trained again.
NET_CONTENTS = ("weights", "normalisation", "input_envelope")


def nn_cache_dir() -> Path:
    """Folder of the trained networks: ``<cache root>/nn``."""
    return cache.cache_root() / "nn"


@dataclass
class TrainingSet:
    """``{(r, r_dot, r_ddot) of both axes -> Delta r_ddot of both axes}`` with its origin."""

    X: NDArray[np.float64]
    """Inputs, shape (N, 6), :data:`adaptive.nn.PAPER_INPUTS` order [rad, rad/s, rad/s^2]."""
    Y: NDArray[np.float64]
    """Targets ``Delta r_ddot``, shape (N, 2) [rad/s^2]."""
    meta: dict[str, Any] = field(default_factory=dict)
    """Scenario, its file hash, seeds, timing, envelope, estimator errors."""

    @property
    def content_hash(self) -> str:
        """SHA-256 of the data and the signal names."""
        h = hashlib.sha256()
        h.update(json.dumps([PAPER_INPUTS, PAPER_OUTPUTS]).encode())
        for a in (self.X, self.Y):
            h.update(np.ascontiguousarray(a, dtype="<f8").tobytes())
        return h.hexdigest()

    def save(self, path: str | Path) -> Path:
        """Write ``X``, ``Y``, the names and the metadata (JSON, with the content hash)."""
        path = Path(path)
        meta = {**self.meta, "content_sha256": self.content_hash}
        np.savez_compressed(path, X=self.X, Y=self.Y, input_names=np.array(PAPER_INPUTS),
                            output_names=np.array(PAPER_OUTPUTS), meta=np.array(json.dumps(meta)))
        return path

    @classmethod
    def load(cls, path: str | Path) -> TrainingSet:
        """Read a set written by :meth:`save`; a set whose content hash fails is refused."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as d:
                X, Y, meta = d["X"], d["Y"], json.loads(str(d["meta"]))
                names = (tuple(d["input_names"].tolist()), tuple(d["output_names"].tolist()))
        except (OSError, KeyError, ValueError) as exc:
            raise ValueError(f"{path}: not a training set ({exc})") from None
        if names != (PAPER_INPUTS, PAPER_OUTPUTS):
            raise ValueError(f"{path}: signals {names} differ from {PAPER_INPUTS, PAPER_OUTPUTS}")
        out = cls(X, Y, meta)
        if meta.get("content_sha256") != out.content_hash:
            raise ValueError(f"{path}: content hash does not match its data (damaged file)")
        return out


def _envelope(result: SimResult) -> dict[str, Any]:
    """Peak angle, rate, acceleration [deg, deg/s, deg/s^2] and torque [N m] per axis."""
    s = result.signals
    return {"max_angle_deg": np.rad2deg(np.abs(s["q"]).max(0)).tolist(),
            "max_rate_deg_s": np.rad2deg(np.abs(s["qd"]).max(0)).tolist(),
            "max_accel_deg_s2": np.rad2deg(np.abs(s["qdd"]).max(0)).tolist(),
            "max_ref_accel_deg_s2": np.rad2deg(np.abs(np.gradient(
                np.gradient(s["ref"], result.t, axis=0), result.t, axis=0)).max(0)).tolist(),
            "peak_torque_Nm": np.abs(s["tau_cmd"]).max(0).tolist()}


def estimation_errors(result: SimResult, settle_s: float = SETTLE_S) -> dict[str, list[float]]:
    """RMS error of the estimates against the simulator's truth per signal and axis
    (after ``settle_s``) [rad, rad/s, rad/s^2]."""
    keep = result.t >= settle_s
    s = result.signals
    return {name: np.sqrt(np.mean((s[est][keep] - s[true][keep]) ** 2, axis=0)).tolist()
            for name, est, true in (("r", "r_hat", "q"), ("rd", "rd_hat", "qd"),
                                    ("rdd", "rdd_hat", "qdd"))}


def collect_training_set(scenario: Scenario,
                         progress: Callable[[int, int], None] | None = None
                         ) -> tuple[TrainingSet, SimResult]:
    """Run ``scenario`` with the ADRC (+ estimator) and build the training set (module doc).

    Raises
    ------
    ParameterError
        If the run diverges, the reference asks more acceleration than a TD's speed factor
        ``r`` passes undistorted, or the run uses more than :data:`TORQUE_FRACTION` of a
        drive's torque limit.
    """
    setup = setup_scenario(scenario)
    controller = make_controller("nn_adrc", setup, untrained=True)
    if not isinstance(controller, NnAdrcController):
        raise TypeError("nn_adrc must be an NnAdrcController")
    loop = setup.loop(controller)
    result = simulate(loop, setup, progress=progress)
    src = scenario.path.name
    if result.diverged:
        raise ParameterError(f"{src}: the training run diverged: {result.message}")
    env = _envelope(result)
    limits = setup.plant.torque_limits
    for j, axis in enumerate(("azimuth", "elevation")):
        r_td = controller.gains[j].r
        if np.deg2rad(env["max_ref_accel_deg_s2"][j]) > r_td:
            raise ParameterError(f"{src}: the {axis} reference needs "
                                 f"{env['max_ref_accel_deg_s2'][j]:.0f} deg/s^2, more than the "
                                 f"TD's r = {r_td:g} rad/s^2 passes undistorted")
        if env["peak_torque_Nm"][j] > TORQUE_FRACTION * limits[j]:
            raise ParameterError(f"{src}: the training run needs {env['peak_torque_Nm'][j]:.3f} "
                                 f"N m on {axis}, above {TORQUE_FRACTION:.0%} of the drive's "
                                 f"{limits[j]:g} N m; shrink the envelope")
    s = result.signals
    keep = result.t >= SETTLE_S
    X = np.hstack([s["r_hat"], s["rd_hat"], s["rdd_hat"]])[keep]
    smoothed = controller.estimator.smooth(s["y"])[:, :, 2]
    Y = (s["u_applied"] - smoothed)[keep]
    meta = {"scenario": scenario.name, "scenario_file": str(scenario.path),
            "scenario_sha256": hashlib.sha256(scenario.path.read_bytes()).hexdigest(),
            "duration_s": scenario.duration, "settle_s": SETTLE_S,
            "timing": dict(scenario.timing), "base_motion": dict(scenario.base_motion),
            "noise_seed": scenario.sensors["noise_seed"], "imu": scenario.sensors.get("imu"),
            "controller": controller.config_dict(), "envelope": env,
            "estimator_rms": estimation_errors(result),
            "target_rdd_rms_error": np.sqrt(np.mean(
                (smoothed[keep] - s["qdd"][keep]) ** 2, axis=0)).tolist(),
            "target": "u_applied - RTS-smoothed r_ddot estimate (Fig. 6)"}
    return TrainingSet(X, Y, meta), result


@dataclass
class TrainedNet:
    """What :func:`train` returns."""

    weights: Path
    """The weights file in the cache."""
    model: MlpCompensator
    metadata: dict[str, Any]
    """Metadata stored with the weights (training set, settings, losses)."""
    training_set: TrainingSet
    reused: bool
    """True if a valid cached net was used instead of training."""
    report: TrainingReport | None
    """The fit's report (None when reused)."""


def _key(data: TrainingSet, config: TrainingConfig, seed: int) -> str:
    desc = {"data": data.content_hash, "config": asdict(config), "seed": seed,
            "contents": NET_CONTENTS}
    return hashlib.sha256(json.dumps(desc, sort_keys=True, default=str).encode()).hexdigest()[:16]


def train(data: TrainingSet, config: TrainingConfig, seed: int,
          callback: Callable[[int, float, float, float], None] | None = None,
          reuse: bool = True) -> TrainedNet:
    """Fit the compensator on ``data`` (or reuse the cached net of the same key).

    The weights go to ``nn_cache_dir()/<key>/weights.safetensors`` with their metadata, and
    ``nn_cache_dir()/latest.json`` points at them.
    """
    key = _key(data, config, seed)
    folder = nn_cache_dir() / key
    path = folder / WEIGHTS_FILE
    if reuse and path.is_file():
        try:
            model, meta = load_compensator(path, expect_inputs=PAPER_INPUTS,
                                           expect_outputs=PAPER_OUTPUTS)
            if meta.get("training_set_sha256") == data.content_hash:
                _write_latest(path)
                return TrainedNet(path, model, meta, data, True, None)
        except (WeightsFileError, ValueError) as exc:
            log.warning("cached weights %s unusable (%s); training again", path, exc)
    t0 = time.perf_counter()
    model, report = fit_compensator(data.X, data.Y, config, seed, callback)
    elapsed = time.perf_counter() - t0
    best = report.best_iteration
    meta = {"training_set_sha256": data.content_hash, "scenario": data.meta.get("scenario"),
            "scenario_sha256": data.meta.get("scenario_sha256"),
            "noise_seed": data.meta.get("noise_seed"),
            "base_motion": data.meta.get("base_motion"), "seed": seed, "key": key,
            "feed_base_motion": (data.meta.get("controller") or {}).get(
                "adrc", {}).get("feed_base_motion"),
            "config": json.loads(json.dumps(asdict(config), default=str)),
            "training_time_s": elapsed, "iterations": int(len(report.train_loss) - 1),
            "best_iteration": int(best), "stop_reason": report.stop_reason,
            "train_loss": float(report.train_loss[best]),
            "val_loss": float(report.val_loss[best]) if len(report.val_loss) else None,
            "val_rms_rad_s2": list(report.val_rms), "n_samples": report.n_samples,
            "n_train": report.n_train, "n_val": report.n_val}
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    save_compensator(path, model, {k: v for k, v in meta.items() if v is not None})
    data.save(folder / "training_set.npz")
    (folder / "loss_curve.json").write_text(json.dumps({
        "train_loss": report.train_loss.tolist(), "val_loss": report.val_loss.tolist(),
        "mu": report.mu.tolist()}))
    _write_latest(path)
    return TrainedNet(path, model, meta, data, False, report)


def _write_latest(path: Path) -> None:
    nn_cache_dir().mkdir(parents=True, exist_ok=True)
    (nn_cache_dir() / "latest.json").write_text(json.dumps({"weights": str(path)}))


def default_weights() -> Path:
    """The weights ``gimbal train`` wrote last, or an error saying which command to run."""
    pointer = nn_cache_dir() / "latest.json"
    hint = "run `gimbal train --scenario training` first, or pass --weights FILE"
    if not pointer.is_file():
        raise FileNotFoundError(f"no trained NN compensator in {nn_cache_dir()}: {hint}")
    try:
        path = Path(json.loads(pointer.read_text())["weights"])
    except (ValueError, KeyError, TypeError):
        raise FileNotFoundError(f"{pointer} is damaged: {hint}") from None
    if not path.is_file():
        raise FileNotFoundError(f"{pointer} names {path}, which is gone: {hint}")
    return path
