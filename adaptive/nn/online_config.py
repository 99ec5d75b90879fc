"""Settings of the online recursive trainer (:class:`~adaptive.nn.online.OnlineTrainer`).

Kept apart from the trainer so that reading a scenario's ``[online]`` table (``gimbal list``,
``gimbal run`` of other controllers) does not import torch.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

from codegen import validation as check

from .detector import DetectorConfig

__all__ = ["OnlineConfig", "TRAINABLE"]

#: Choices of :attr:`OnlineConfig.trainable`.
TRAINABLE = ("all", "output_layer")

_FIELDS: dict[str, tuple[float, float | None, str]] = {
    # name: (lo, hi, unit or "int")
    "window_s": (0.1, 600.0, "s"), "min_window_s": (0.05, 600.0, "s"),
    "holdout_fraction": (0.05, 0.5, ""), "val_fraction": (0.0, 0.5, ""),
    "decimation": (1, 1000, "int"), "period_s": (0.0, 3600.0, "s"),
    "latency_steps": (0, 100_000, "int"), "max_iter": (1, 1000, "int"),
    "mu": (1e-12, 1e6, ""), "prior_weight": (0.0, 1e9, ""), "accept_margin": (0.0, 0.99, ""),
    "output_bound": (1e-6, 1e9, "rad/s^2"), "timeout_s": (1e-3, 3600.0, "s"),
    "settle_s": (0.0, 3600.0, "s"), "seed": (0, 2**31 - 1, "int"),
    "probation_s": (0.0, 600.0, "s"), "rollback_margin": (0.0, 10.0, ""),
}
#: Optional fields (a table may leave them out): name -> (lo, hi, unit).
_OPTIONAL: dict[str, tuple[float, float, str]] = {
    "replay_s": (0.0, 600.0, "s"), "replay_margin": (0.0, 10.0, ""),
}


@dataclass(frozen=True)
class OnlineConfig:
    """Settings of :class:`OnlineTrainer` (scenario table ``[online]``, module docstring)."""

    window_s: float
    """Span of the sliding data window [s]."""
    min_window_s: float
    """Least span of data (after a detected change) for an update [s]."""
    holdout_fraction: float
    """Newest share of the window held out for the acceptance test."""
    val_fraction: float
    """Share of the training part used for LM's early stopping (0: none)."""
    decimation: int
    """Keep every ``decimation``-th control step of the window."""
    period_s: float
    """Scheduled update period [s] (0: only on detector alarms)."""
    latency_steps: int
    """Control steps from the end of an update's data to its weights taking effect (L)."""
    max_iter: int
    """LM iterations per update."""
    mu: float
    """Initial LM damping."""
    prior_weight: float
    """Damping toward the running weights, ``lambda`` of ``lambda ||w - w_running||^2``."""
    accept_margin: float
    """Relative held-out error decrease an update must reach to be accepted."""
    output_bound: float
    """Largest |output| of an accepted net over its window, per axis [rad/s^2]."""
    timeout_s: float
    """Compute time after which an update is abandoned [s]."""
    settle_s: float
    """Start of the run not used for training or detection [s] (estimator transients)."""
    seed: int
    """Seeds each update's validation split (``seed + update index``)."""
    probation_s: float = 0.0
    """After new weights act, the tracking error over this span is compared with the span
    before; worse by more than ``rollback_margin`` rolls back (0: no probation) [s]."""
    rollback_margin: float = 0.1
    """Relative increase of the mean tracking error that rolls an update back."""
    replay_s: float = 0.0
    """Span of the closed-loop replay of each candidate that passes the held-out test: the
    newest ``replay_s`` of the window after a 0.2 s warm-up
    (:class:`~adaptive.controllers.replay.ClosedLoopReplay`; 0: no replay) [s]."""
    replay_margin: float = 0.0
    """A candidate whose predicted mean or peak tracking error, on either axis, exceeds the
    running net's by more than this share is rejected."""
    trainable: str = "all"
    """Weights an update changes: ``"all"`` or ``"output_layer"`` (the last layer only, on the
    running net's hidden features: a small, well-conditioned least-squares problem)."""
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    """The change detector's settings."""

    def __post_init__(self) -> None:
        check.choice(self.trainable, "OnlineConfig.trainable", TRAINABLE)
        for name, (lo, hi, unit) in {**_FIELDS, **_OPTIONAL}.items():
            where = f"OnlineConfig.{name}"
            if unit == "int":
                check.integer(getattr(self, name), where, int(lo), None if hi is None else int(hi))
            else:
                check.number(getattr(self, name), where, lo, hi, unit=unit)
        for short, long in (("min_window_s", "window_s"), ("probation_s", "window_s"),
                            ("replay_s", "window_s")):
            if getattr(self, short) > getattr(self, long):
                raise check.ParameterError(f"OnlineConfig.{short} = {getattr(self, short)} "
                                           f"must not exceed {long} = {getattr(self, long)}")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str) -> OnlineConfig:
        """Read a table with every field of this class and ``detector = {drift, threshold,
        calib_samples}``; errors name ``source`` and the field with its allowed range."""
        check.require_keys(d, {*_FIELDS, "trainable", "detector"}, source,
                           optional=set(_OPTIONAL))
        check.require_keys(d["detector"], {"drift", "threshold", "calib_samples"}, source,
                           section="detector")
        values: dict[str, Any] = {}
        for name, (lo, hi, unit) in _FIELDS.items():
            where = f"{source}: {name}"
            if unit == "int":
                values[name] = check.integer(d[name], where, int(lo),
                                             None if hi is None else int(hi))
            else:
                values[name] = check.number(d[name], where, lo, hi, unit=unit)
        for name, (lo, hi, unit) in _OPTIONAL.items():
            if name in d:
                values[name] = check.number(d[name], f"{source}: {name}", lo, hi, unit=unit)
        values["trainable"] = check.choice(d["trainable"], f"{source}: trainable", TRAINABLE)
        det = d["detector"]
        values["detector"] = DetectorConfig(
            drift=check.number(det["drift"], f"{source}: detector.drift", 0.0, lo_open=True),
            threshold=check.number(det["threshold"], f"{source}: detector.threshold", 0.0,
                                   lo_open=True),
            calib_samples=check.integer(det["calib_samples"],
                                        f"{source}: detector.calib_samples", 10))
        for short in ("min_window_s", "probation_s", "replay_s"):
            if values.get(short, 0.0) > values["window_s"]:
                raise check.ParameterError(f"{source}: {short} = {values[short]} must not "
                                           f"exceed window_s = {values['window_s']}")
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (:meth:`from_dict` of it gives an equal object)."""
        return asdict(self)
