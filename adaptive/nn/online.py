"""Online recursive training of the NN compensator, between the compiled chunks of a run.

The paper switches to a net trained offline on new data once the disturbance has changed; its
conclusion asks for training on the latest data instead. :class:`OnlineTrainer` does that
while the loop runs. It is a chunk sink (:data:`adaptive.loop.ChunkSink`) that sees each
compiled chunk's signals as it is computed, and a source of new weights that the runner turns
into a new controller parameter vector ``p_ctrl`` at a chunk boundary (the weights are the tail
of NN-ADRC's ``p_ctrl``, so nothing recompiles).

Data
    A sliding window of the latest ``window_s`` seconds, every ``decimation``-th control step:
    inputs ``(r, r_dot, r_ddot)`` of both axes as the net sees them (the estimator's causal
    estimates) and the target ``Delta r_ddot = u_applied + du_nn - r_ddot`` (the acceleration
    the CTM turned into torque minus the achieved one, Fig. 6; with the net running its own
    output is part of the command). ``r_ddot`` of the target is ``smoother(y)`` over the
    window's encoder samples when a smoother is given (the estimator's RTS smoother: data up
    to the decision time only, so still causal for the update) or the causal estimate.
When
    On a schedule (every ``period_s``) and when the change detector
    (:class:`~adaptive.nn.detector.ResidualDetector`, on the residual of the running net) alarms;
    after an alarm the window starts at the detector's change-point estimate, so data from
    before the change is dropped. One update is in flight at a time, none during a probation.
    New weights taking effect (an update or a rollback) restart the detector: it calibrates
    on the new net's residual, alarms raised against the previous net no longer trigger, and
    the first alarm of the next change moves the window's start again.
How
    Warm-started Levenberg–Marquardt iterations (:func:`~adaptive.nn.training.fit_compensator`
    with ``init`` = the running net, its normalisation kept, at most ``max_iter`` iterations)
    on the older part of the window, with the prior ``prior_weight ||w - w_running||^2``.
Safety
    The newest ``holdout_fraction`` of the window is held out: the update is accepted only if
    its error there is below ``(1 - accept_margin)`` times the running net's, and if its output
    over the window stays within ``output_bound`` (the controller also clips the net's output
    to the bound), and, with ``replay_s > 0``, if its predicted closed-loop tracking error
    (:class:`~adaptive.controllers.replay.ClosedLoopReplay`: the newest ``replay_s`` of the
    window replayed through the controller and its nominal model, the unmodelled acceleration
    taken from the data) is not above the running net's by more than ``replay_margin``, mean
    or peak, on either axis. Otherwise the last good weights stay. An exception, non-finite
    weights or losses, or a compute time over ``timeout_s`` fail the update: recorded, the last good
    weights stay, and the control loop never stops. The held-out test is open loop; in
    closed loop new weights also change the motion they are judged on, so each accepted
    update is on probation for ``probation_s`` after it acts: if the mean measured tracking
    error ``|ref - y|`` (``y`` the encoder reading the controller sees) over that span exceeds
    the span before by more than ``rollback_margin``, the previous weights come back (after
    the same latency) and the rollback is recorded. A runtime-assurance monitor trip soon after
    new weights act rolls them back in the loop at once (:meth:`OnlineTrainer.rolled_back`).
Measured signals only
    Every decision reads what hardware has: the encoders, the controller's estimates and
    commands (which carry the IMU where the CTM is fed the base), the reference
    (:data:`TRAINER_SIGNALS`). A chunk holding a simulator-only channel
    (:data:`adaptive.results.TRUTH_SIGNALS`: the plant's true angle, rate, acceleration,
    torques, ``tau_res``) is refused; :meth:`scenarios.schedule.InputSchedule.sink` hands the
    trainer the measured channels alone.
Latency
    Weights computed from data up to step ``k`` take effect at step ``k + latency_steps``
    whatever the compute took, so reruns are bit-identical; the measured compute time is
    recorded beside each update and an update that took longer than the latency is counted and
    warned about as late (the timing claim stays checked). A timeout is the one decision that
    depends on the wall clock; it is a guard against a runaway fit and is recorded as such.

Every update, accepted or not, is an :class:`UpdateRecord` (``updates.csv`` / JSON).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import scipy.signal
import torch
from numpy.typing import NDArray

from ..results import TRUTH_SIGNALS
from .detector import ResidualDetector
from .lm import LmConfig, LmResult, levenberg_marquardt
from .mlp import MlpCompensator, MlpLayout, mlp_jacobian, mlp_normalised
from .online_config import OnlineConfig
from .training import TrainingConfig, fit_compensator, split_samples

__all__ = ["OnlineTrainer", "UpdateRecord", "TRAINER_SIGNALS", "fit_output_layer",
           "rts_smoother"]

log = logging.getLogger(__name__)
#: Chunk signals the trainer reads (each (m, 2)): NN-ADRC's estimates and commands, the
#: encoders and the reference; nothing only a simulator has (module docstring).
TRAINER_SIGNALS = ("r_hat", "rd_hat", "rdd_hat", "u_applied", "du_nn", "y", "ref")
#: Encoder history kept before the window so the smoother's start-up transient is cut off [s].
SMOOTHER_MARGIN_S = 0.5
@dataclass(frozen=True)
class UpdateRecord:
    """One update attempt (times in s, losses in the running net's normalised output units)."""

    index: int
    trigger: str
    """``"schedule"``, ``"detector"`` or both."""
    t_data_end_s: float
    """End of the data it learnt from (the decision time)."""
    t_active_s: float | None
    """When its weights took effect (None unless accepted)."""
    window_start_s: float
    n_train: int
    n_holdout: int
    iterations: int
    train_loss_start: float
    train_loss_end: float
    holdout_loss_old: float
    """Held-out MSE of the running (last good) net."""
    holdout_loss_new: float
    max_abs_output: float
    """Largest |output| of the new net over the window [rad/s^2]."""
    status: str
    """``"accepted"``, ``"rejected"``, ``"failed"`` or ``"rolled back"`` (a probation
    record: the previous weights return at ``t_active_s``)."""
    reason: str
    compute_s: float
    """Measured wall time of the update [s] (a record, never used for decisions)."""
    late: bool
    """``compute_s`` exceeded the latency budget."""
    replay_ratio: float = np.nan
    """The candidate's worst predicted tracking error (mean or peak, either axis) over the
    running net's in the closed-loop replay (NaN: not replayed)."""
    replay_s: float = 0.0
    """Wall time of the replay [s] (part of ``compute_s``)."""


class _Timeout(Exception):
    pass


def _lti(M: NDArray[np.float64]) -> Callable[[NDArray[np.float64]], NDArray[np.float64]]:
    """``v (N, n) -> x``, ``x_k = M x_{k-1} + v_k`` from rest, as ``scipy.signal.lfilter``s."""
    n = M.shape[0]
    tfs = []
    for j in range(n):
        e = np.eye(n)[:, j:j + 1]
        tfs.append(scipy.signal.ss2tf(M, e, M, e))      # (I - M z^-1)^-1 e_j

    def run(v: NDArray[np.float64]) -> NDArray[np.float64]:
        out = np.zeros_like(v)
        for j, (num, den) in enumerate(tfs):
            for i in range(n):
                out[:, i] += scipy.signal.lfilter(num[i], den, v[:, j])
        return out

    return run


def rts_smoother(F: NDArray[np.float64], K: NDArray[np.float64], C: NDArray[np.float64]
                 ) -> Callable[[NDArray[np.float64]], NDArray[np.float64]]:
    """The estimator's steady-state filter and RTS smoother as linear filters (C speed).

    Parameters
    ----------
    F, K, C : ndarray
        Transition (n, n), steady-state gain (n,) and RTS gain (n, n) of one axis
        (:class:`adaptive.estimator.KinematicEstimator` ``F``, ``K``, ``C_rts``).

    Returns
    -------
    callable
        ``y (N, 2) [rad] -> r_ddot (N, 2) [rad/s^2]``: the smoothed acceleration, equal to
        ``KinematicEstimator.smooth(y)[:, :, 2]`` (the same recursions, from the same start
        ``x = [y_0, 0, ...]``, written as transfer functions instead of a Python loop).
    """
    F, K, C = (np.asarray(a, dtype=float) for a in (F, K, C))
    n = F.shape[0]
    forward = _lti((np.eye(n) - np.outer(K, np.eye(n)[0])) @ F)   # posterior recursion
    backward = _lti(C)
    B = np.eye(n) - C @ F

    def smooth(y: NDArray[np.float64]) -> NDArray[np.float64]:
        out = np.empty((len(y), 2))
        for axis in range(2):
            x0 = np.zeros(n)
            x0[0] = y[0, axis]
            v = np.vstack([x0, np.outer(y[:, axis], K)])  # the start state, then K y_k
            xf = forward(v)[1:]
            u = (xf @ B.T)[::-1]
            u[0] = xf[-1]                                # x_s[N-1] = x_f[N-1]
            out[:, axis] = backward(u)[::-1][:, 2]
        return out

    return smooth


def fit_output_layer(X: NDArray[np.float64], Y: NDArray[np.float64], config: TrainingConfig,
                     seed: int, callback: Callable[[int, float, float, float], None] | None,
                     init: MlpCompensator | None) -> tuple[MlpCompensator, LmResult]:
    """Warm-started LM on the last layer of ``init`` only (same call as ``fit_compensator``).

    The hidden layers and the normalisation stay; the prior ``config.lm.prior_weight`` pulls
    the last layer toward ``init``'s. The result is an
    :class:`~adaptive.nn.lm.LmHistory`, as ``fit_compensator``'s report is.
    """
    if init is None:
        raise ValueError("trainable = 'output_layer' needs a running net to start from")
    layout = init.layout
    last = layout.n_layers
    lo = layout.weight_block(f"W{last}").start
    hi = layout.weight_block(f"b{last}").stop
    w_all = init.weights_.detach().clone()
    with torch.no_grad():
        Xn = init.normalise_inputs(torch.as_tensor(X))
        Yn = init.normalise_outputs(torch.as_tensor(Y))
    train_idx, val_idx = split_samples(len(Xn), config.val_fraction, int(seed))
    if len(train_idx) < config.min_train_samples:
        raise ValueError(f"{len(train_idx)} training samples, at least "
                         f"{config.min_train_samples} needed")

    def full(ws: torch.Tensor) -> torch.Tensor:
        return torch.cat([w_all[:lo], ws, w_all[hi:]])

    def predict(ws: torch.Tensor, xn: torch.Tensor) -> torch.Tensor:
        return mlp_normalised(full(ws), xn, layout)

    def jacobian(ws: torch.Tensor, xn: torch.Tensor) -> torch.Tensor:
        return mlp_jacobian(full(ws), xn, layout)[:, lo:hi]

    w0 = w_all[lo:hi].clone()
    has_val = len(val_idx) > 0
    result = levenberg_marquardt(predict, w0, Xn[train_idx], Yn[train_idx], config.lm,
                                 Xn[val_idx] if has_val else None,
                                 Yn[val_idx] if has_val else None,
                                 w_prior=w0 if config.lm.prior_weight > 0 else None,
                                 callback=callback, jacobian=jacobian)
    model = MlpCompensator.from_flat(layout, init.flat_parameters(),
                                     input_names=init.input_names,
                                     output_names=init.output_names)
    with torch.no_grad():
        model.weights_.copy_(full(result.weights))
    return model, result


class OnlineTrainer:
    """The online trainer: a chunk sink that proposes new weights (module docstring).

    Parameters
    ----------
    config : OnlineConfig
    dt : float
        Control step [s].
    initial : MlpCompensator or None
        The running net at step 0 (None: the zero compensator; the first update then fits a
        fresh net without prior).
    smoother : callable (y (N, 2)) -> r_ddot (N, 2), optional
        Acceleration estimate from the window's encoder samples for the targets (default: the
        causal ``rdd_hat`` signal).
    layout : MlpLayout, optional
        Network shape when ``initial`` is None (default the paper's).
    fit : callable, optional
        The fitting function (default :func:`~adaptive.nn.training.fit_compensator`; the tests
        pass one that raises).
    replay : ClosedLoopReplay, optional
        The closed-loop check of candidates (needed when ``config.replay_s > 0``).
    inject : callable, optional
        Fault injection only (the ``faults`` campaign): ``inject(candidate, index) -> net``
        replaces each fitted candidate, which is then accepted without its tests (status
        ``accepted``, reason ``fault injection: ...``); the probation still judges it.

    Attributes
    ----------
    model_ : MlpCompensator or None
        The last good (running or about to run) net.
    theta_ : ndarray
        Flat parameters of the net in effect now.
    records : list of UpdateRecord
    """

    def __init__(self, config: OnlineConfig, dt: float, initial: MlpCompensator | None,
                 smoother: Callable[[NDArray[np.float64]], NDArray[np.float64]] | None = None,
                 layout: MlpLayout | None = None,
                 fit: Callable[..., tuple[MlpCompensator, Any]] | None = None,
                 replay: Any = None,
                 inject: Callable[[MlpCompensator, int], MlpCompensator] | None = None) -> None:
        if config.replay_s > 0 and replay is None:
            raise ValueError("OnlineConfig.replay_s > 0 needs a replay (ClosedLoopReplay)")
        self.config = config
        self.replay = replay if config.replay_s > 0 else None
        self.dt = float(dt)
        self.layout = initial.layout if initial is not None else (layout or MlpLayout())
        self.model_ = initial
        self.theta_ = self._theta(initial)
        self.smoother = smoother
        self.fit = fit or (fit_compensator if config.trainable == "all" else fit_output_layer)
        self.records: list[UpdateRecord] = []
        self.inject = inject
        self.detector = ResidualDetector(config.detector)
        self.pending: tuple[int, MlpCompensator | None, int] | None = None
        """Step, net and record index of the activation to come (a monitor's rollback may be
        recorded after it, so the record is named, not taken as the last)."""
        self._probation: tuple[int, MlpCompensator | None, NDArray[np.float64], int] | None = None
        self._prev: MlpCompensator | None = None
        self.activations: list[tuple[int, int]] = []
        """(step, update index) of every activation."""
        self._buf: dict[str, NDArray[np.float64]] = {}
        self._buf_k = np.zeros(0, dtype=np.int64)
        self._floor_k = int(round(config.settle_s / self.dt))
        self._last_decision = 0
        self._alarm = False
        self._alarm_open = False
        self._dec_stride = config.decimation
        self._at_bound = 0
        self._trace_k: list[NDArray[np.int64]] = []
        self._trace_e: list[NDArray[np.float64]] = []

    # -- parameters ----------------------------------------------------------------------
    def _theta(self, model: MlpCompensator | None) -> NDArray[np.float64]:
        if model is not None:
            return np.asarray(model.flat_parameters(), dtype=float)
        theta = np.zeros(self.layout.size)
        theta[self.layout.block("x_std")] = 1.0      # y_std = 0: exactly zero output
        return theta

    def next_activation(self, k: int) -> int | None:
        """Step of the pending activation if it is after step ``k``, else None."""
        if self.pending is not None and self.pending[0] > k:
            return self.pending[0]
        return None

    def activate(self, k: int) -> NDArray[np.float64] | None:
        """At step ``k``: the new weights if an accepted update takes effect now, else None."""
        if self.pending is None or self.pending[0] != k:
            return None
        _, model, index = self.pending
        self.pending = None
        self._prev, rec = self.model_, self.records[index]
        if self.config.probation_s > 0 and rec.status == "accepted":
            n = int(round(self.config.probation_s / self.dt))
            before = self._buf["err"][(self._buf_k >= k - n) & (self._buf_k < k)]
            if len(before) == n:
                self._probation = (k + n, self._prev, before.mean(axis=0), rec.index)
        self.model_ = model
        self.theta_ = self._theta(model)
        self.activations.append((k, index))
        self.detector.restart(k)
        self._alarm = self._alarm_open = False     # those alarms were about the previous net
        return self.theta_

    def rolled_back(self, k: int) -> None:
        """The monitor rolled the newest weights back at step ``k``, in the loop (a trip soon
        after they acted): the previous net runs from ``k`` on. Recorded as a rollback that
        acted at once; its probation ends; the detector restarts on the previous net."""
        if not self.activations:
            return                               # not weights of this trainer's
        index = self.activations[-1][1]
        self._record_rollback(f"monitor trip after update {index}", k, k, k,
                              "the runtime-assurance monitor tripped; the previous weights "
                              "act at once")
        log.warning("online update %d rolled back by the monitor at t = %.3f s", index,
                    k * self.dt)
        self.model_ = self._prev
        self.theta_ = self._theta(self._prev)
        self._probation = None
        self.detector.restart(k)
        self._alarm = self._alarm_open = False
        self._last_decision = k

    def _record_rollback(self, trigger: str, kd: int, k_active: int, k_from: int,
                         reason: str) -> int:
        """Append the record of a rollback decided at ``kd`` on data from ``k_from``, acting at
        ``k_active``; its index."""
        index = len(self.records)
        self.records.append(UpdateRecord(
            index=index, trigger=trigger, t_data_end_s=kd * self.dt,
            t_active_s=k_active * self.dt, window_start_s=k_from * self.dt, n_train=0,
            n_holdout=0, iterations=0, train_loss_start=np.nan, train_loss_end=np.nan,
            holdout_loss_old=np.nan, holdout_loss_new=np.nan, max_abs_output=np.nan,
            status="rolled back", reason=reason, compute_s=0.0, late=False))
        return index

    @property
    def activating_rollback(self) -> bool:
        """The latest activation returns earlier weights (a probation's rollback): they are
        not new weights the monitor may roll back to the ones they replace."""
        return bool(self.activations) and \
            self.records[self.activations[-1][1]].status == "rolled back"

    # -- the sink ------------------------------------------------------------------------
    def __call__(self, start: int, signals: Mapping[str, NDArray[np.float64]]) -> None:
        """Take one chunk (steps ``start ..``), run the detector, maybe start an update.

        Raises
        ------
        ValueError
            If the chunk holds a simulator-only channel (:data:`~adaptive.results.TRUTH_SIGNALS`)
            or lacks one of :data:`TRAINER_SIGNALS`.
        """
        truth = sorted(TRUTH_SIGNALS & set(signals))
        missing = [n for n in TRAINER_SIGNALS if n not in signals]
        if truth or missing:
            raise ValueError(f"online trainer: a chunk must hold the measured signals "
                             f"{list(TRAINER_SIGNALS)} only; simulator truth {truth}, "
                             f"missing {missing}")
        m = signals["y"].shape[0]
        k = np.arange(start, start + m, dtype=np.int64)
        self._append(k, signals)
        self._at_bound += int(np.sum(np.abs(signals["du_nn"])
                                     >= self.config.output_bound * (1 - 1e-12)))
        self._check_probation(start + m)
        dec = (k % self._dec_stride == 0) & (k >= int(round(self.config.settle_s / self.dt)))
        if dec.any():
            resid = (signals["u_applied"] - signals["rdd_hat"])[dec]
            self._trace_k.append(k[dec])
            self._trace_e.append(resid)
            change = self.detector.update(k[dec], resid)
            if change is not None and not self._alarm_open:
                # The first alarm of a change moves the window's start; later alarms of the
                # same change (the residual stays bad until new weights act) only trigger.
                self._alarm_open = True
                self._floor_k = max(self._floor_k, change)
                log.info("online trainer: change detected at t = %.3f s (from t = %.3f s)",
                         k[dec][-1] * self.dt, change * self.dt)
            if change is not None:
                self._alarm = True
        self._maybe_update(start + m)

    def _check_probation(self, kd: int) -> None:
        """Roll the running update back if the tracking error rose over its probation."""
        if self._probation is None or kd < self._probation[0]:
            return
        k_end, prev, before, index = self._probation
        self._probation = None
        n = int(round(self.config.probation_s / self.dt))
        after = self._buf["err"][(self._buf_k >= k_end - n) & (self._buf_k < k_end)].mean(axis=0)
        worse = float(np.max(after / np.maximum(before, 1e-12))) - 1.0
        if worse <= self.config.rollback_margin or self.pending is not None:
            return
        k_active = kd + self.config.latency_steps
        record = self._record_rollback(
            f"probation of update {index}", kd, k_active, k_end - n,
            f"tracking error {100 * worse:.0f} % above the {self.config.probation_s:g} s "
            "before it acted")
        log.warning("online update %d rolled back at t = %.3f s: tracking error %.0f %% "
                    "higher", index, kd * self.dt, 100 * worse)
        self.pending = (k_active, prev, record)
        self._last_decision = kd

    def _append(self, k: NDArray[np.int64], signals: Mapping[str, NDArray[np.float64]]) -> None:
        keep_from = k[-1] + 1 - int(round((self.config.window_s + SMOOTHER_MARGIN_S) / self.dt))
        names = TRAINER_SIGNALS
        new = {n: np.asarray(signals[n], dtype=float) for n in names}
        new["err"] = np.abs(signals["ref"] - signals["y"])     # measured tracking error
        if not self._buf:
            self._buf = new
            self._buf_k = k
        else:
            self._buf = {n: np.vstack([self._buf[n], new[n]]) for n in new}
            self._buf_k = np.concatenate([self._buf_k, k])
        sel = self._buf_k >= keep_from
        self._buf = {n: v[sel] for n, v in self._buf.items()}
        self._buf_k = self._buf_k[sel]

    def _maybe_update(self, kd: int) -> None:
        cfg = self.config
        if self.pending is not None or self._probation is not None:
            return
        period = int(round(cfg.period_s / self.dt))
        scheduled = period > 0 and kd - self._last_decision >= period
        if not (scheduled or self._alarm):
            return
        k0 = max(kd - int(round(cfg.window_s / self.dt)), self._floor_k)
        if kd - k0 < int(round(cfg.min_window_s / self.dt)):
            return                                 # not enough data since the change yet
        trigger = "+".join(n for n, on in (("schedule", scheduled), ("detector", self._alarm))
                           if on)
        self._last_decision = kd
        self._alarm = False
        self._update(kd, k0, trigger)

    # -- one update ----------------------------------------------------------------------
    def _targets(self) -> NDArray[np.float64]:
        """``Delta r_ddot = u_applied + du_nn - r_ddot`` at every buffered step."""
        b = self._buf
        rdd = self.smoother(b["y"]) if self.smoother is not None else b["rdd_hat"]
        return np.asarray(b["u_applied"] + b["du_nn"] - rdd, dtype=float)

    def _data(self, k0: int, kd: int, target: NDArray[np.float64]
              ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        b, kb = self._buf, self._buf_k
        sel = (kb >= k0) & (kb < kd) & (kb % self._dec_stride == 0)
        X = np.hstack([b["r_hat"], b["rd_hat"], b["rdd_hat"]])[sel]
        return X, target[sel]

    def _replay(self, kd: int, new: MlpCompensator, target: NDArray[np.float64]) -> float:
        """The candidate's worst predicted tracking error ratio over the newest ``replay_s``
        (after the replay's warm-up) of the data up to ``kd``."""
        replay = self.replay
        assert replay is not None                  # _update asks only with a replay
        kb = self._buf_k
        n = int(round(self.config.replay_s / self.dt)) + replay.warmup
        sel = (kb >= kd - n) & (kb < kd)
        b = self._buf
        pred = replay.predict(self.theta_, new.flat_parameters(), b["ref"][sel], b["y"][sel],
                              -target[sel])
        return pred.worst_ratio()

    def _loss(self, model: MlpCompensator | None, X: NDArray[np.float64],
              Y: NDArray[np.float64], scale: NDArray[np.float64]) -> float:
        pred = model.predict(X) if model is not None else np.zeros_like(Y)
        return float(np.mean(((Y - pred) / scale) ** 2))

    def _update(self, kd: int, k0: int, trigger: str) -> None:
        cfg = self.config
        index = len(self.records)
        t_start = time.perf_counter()
        info: dict[str, Any] = {"n_train": 0, "n_holdout": 0, "iterations": 0,
                                "train_loss_start": np.nan, "train_loss_end": np.nan,
                                "holdout_loss_old": np.nan, "holdout_loss_new": np.nan,
                                "max_abs_output": np.nan}
        new: MlpCompensator | None = None
        replay_ratio, replay_s = np.nan, 0.0
        try:
            target = self._targets()
            X, Y = self._data(k0, kd, target)
            n_hold = max(1, int(round(cfg.holdout_fraction * len(X))))
            Xt, Yt, Xh, Yh = X[:-n_hold], Y[:-n_hold], X[-n_hold:], Y[-n_hold:]
            info.update(n_train=len(Xt), n_holdout=len(Xh))
            old = self.model_
            scale = (old.y_std_.numpy() if old is not None else np.maximum(Yt.std(axis=0), 1e-9))

            def watchdog(it: int, train: float, val: float, mu: float) -> None:
                if time.perf_counter() - t_start > cfg.timeout_s:
                    raise _Timeout(f"timeout: {time.perf_counter() - t_start:.3f} s > "
                                   f"{cfg.timeout_s:g} s after {it} iterations")

            prior = cfg.prior_weight if old is not None else 0.0
            tc = TrainingConfig(stride=1, val_fraction=cfg.val_fraction,
                                hidden=self.layout.hidden,
                                lm=LmConfig(max_iter=cfg.max_iter, mu=cfg.mu, prior_weight=prior))
            new, report = self.fit(Xt, Yt, tc, cfg.seed + index, watchdog, old)
            if self.inject is not None:
                new = self.inject(new, index)
            theta = new.flat_parameters()
            info.update(iterations=int(len(report.train_loss) - 1),
                        train_loss_start=float(report.train_loss[0]),
                        train_loss_end=float(report.train_loss[report.best_iteration]),
                        holdout_loss_old=self._loss(old, Xh, Yh, scale),
                        holdout_loss_new=self._loss(new, Xh, Yh, scale),
                        max_abs_output=float(np.max(np.abs(new.predict(X)))))
            if self.inject is not None:
                status, reason = "accepted", "fault injection: candidate replaced, tests skipped"
            elif not (np.all(np.isfinite(theta)) and np.isfinite(info["holdout_loss_new"])):
                status, reason = "failed", "non-finite weights or held-out loss"
            elif info["max_abs_output"] > cfg.output_bound:
                status, reason = "rejected", (f"output {info['max_abs_output']:.4g} rad/s^2 "
                                              f"exceeds the bound {cfg.output_bound:g}")
            elif info["holdout_loss_new"] >= (1 - cfg.accept_margin) * info["holdout_loss_old"]:
                status, reason = "rejected", "held-out error not lowered"
            else:
                status, reason = "accepted", "held-out error lowered"
                if self.replay is not None:
                    t_replay = time.perf_counter()
                    replay_ratio = self._replay(kd, new, target)
                    replay_s = time.perf_counter() - t_replay
                    if not replay_ratio <= 1 + cfg.replay_margin:      # NaN too
                        status, reason = "rejected", (
                            f"closed-loop replay: predicted tracking error "
                            f"{100 * (replay_ratio - 1):+.0f} % (the margin "
                            f"{100 * cfg.replay_margin:g} %)")
                    else:
                        reason += f"; closed-loop replay {100 * (replay_ratio - 1):+.0f} %"
        except _Timeout as exc:
            status, reason = "failed", str(exc)
        except Exception as exc:                  # a trainer failure never stops the loop
            status, reason = "failed", f"{type(exc).__name__}: {exc}"
        compute = time.perf_counter() - t_start
        late = compute > cfg.latency_steps * self.dt
        k_active = kd + cfg.latency_steps
        rec = UpdateRecord(index=index, trigger=trigger, t_data_end_s=kd * self.dt,
                           t_active_s=k_active * self.dt if status == "accepted" else None,
                           window_start_s=k0 * self.dt, status=status, reason=reason,
                           compute_s=compute, late=late, replay_ratio=replay_ratio,
                           replay_s=replay_s, **info)
        self.records.append(rec)
        if status == "failed":
            log.warning("online update %d at t = %.3f s failed (%s); the last good weights "
                        "stay", index, kd * self.dt, reason)
        if late:
            log.warning("online update %d at t = %.3f s took %.1f ms, more than the latency "
                        "budget of %.1f ms (late)", index, kd * self.dt, 1e3 * compute,
                        1e3 * cfg.latency_steps * self.dt)
        if status == "accepted" and new is not None:
            self.pending = (k_active, new, index)
            if cfg.latency_steps == 0:
                self.activate(k_active)

    # -- summary ---------------------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        """Counts, compute times and their ratio to the span of data learnt from."""
        recs = self.records
        done = [r for r in recs if r.n_train > 0]
        spans = np.array([r.t_data_end_s - r.window_start_s for r in done])
        comp = np.array([r.compute_s for r in done])
        ratio = spans / np.maximum(comp, 1e-12) if done else np.zeros(0)
        return {"updates": len(recs),
                "accepted": sum(r.status == "accepted" for r in recs),
                "rejected": sum(r.status == "rejected" for r in recs),
                "rolled_back": sum(r.status == "rolled back" for r in recs),
                "failed": sum(r.status == "failed" for r in recs),
                "late": sum(r.late for r in recs),
                "detector_alarms": len(self.detector.alarms_),
                "samples_at_output_bound": self._at_bound,
                "latency_s": self.config.latency_steps * self.dt,
                "compute_s_mean": float(comp.mean()) if done else None,
                "compute_s_max": float(comp.max()) if done else None,
                "window_span_s_mean": float(spans.mean()) if done else None,
                "span_over_compute_min": float(ratio.min()) if done else None,
                "span_over_compute_median": float(np.median(ratio)) if done else None,
                "activations_t_s": [k * self.dt for k, _ in self.activations]}

    def trace(self) -> dict[str, Any]:
        """For the plots: the residual the detector saw [rad/s^2], its statistic, the alarm
        level, the alarms and the activations (times in s)."""
        k = np.concatenate(self._trace_k) if self._trace_k else np.zeros(0, dtype=np.int64)
        e = np.vstack(self._trace_e) if self._trace_e else np.zeros((0, 2))
        det = self.detector
        return {"t_s": k * self.dt, "residual": e, "stat_t_s": np.asarray(det.trace_k) * self.dt,
                "stat": np.asarray(det.trace_s), "threshold": det.config.threshold,
                "alarms_t_s": [a * self.dt for a in det.alarms_],
                "activations_t_s": [a * self.dt for a, _ in self.activations]}

    def records_table(self) -> list[dict[str, Any]]:
        """The update records as plain rows (for ``updates.csv`` / JSON)."""
        return [asdict(r) for r in self.records]
