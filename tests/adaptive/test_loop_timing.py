"""Exact tests of the closed loop's timing, with stub controllers whose answers are closed-form.

The loop's promises are checked here without any tuning in between: RK4 in the continuous mode
integrates a polynomial of time exactly (so interpolated reference and base motion integrate to
the trapezoid value, their squares and cubes to Simpson's), the controller state is advanced
by the documented scheme (``n_sub`` RK4 sub-steps, one-step factor ``R(z)^n_sub``; in the
``etdrk4`` scheme the stub's states see no measurement, so they are the reference-driven states
integrated by RK4 in ``n_ref_sub`` sub-steps), outputs are sampled at the start of the step,
and the discrete mode delivers each command exactly ``delay_steps`` samples after it was
computed, into the plant, in both schemes.

The stubs satisfy the :class:`adaptive.controllers.Controller` protocol; their cache key
holds a hash of this file, so an edited stub never reuses a stale compiled loop.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import pytest

from adaptive.hardware import load_hardware
from adaptive.loop import ClosedLoop, LoopConfig
from adaptive.plant import GimbalPlant

DT = 1e-3
#: Decay rate of the stub's linear test equation x' = LAM x [1/s] (z = LAM h is not small).
LAM = -400.0
_SOURCE_SHA = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:16]


class _Stub:
    """What both stubs share: one parameter in ``p_ctrl``, a cache key from this file."""

    name = "stub"
    PARAM = 0.0
    param_names: tuple[str, ...] = ("param",)

    def params(self) -> np.ndarray:
        return np.array([self.PARAM])

    def structure(self) -> dict[str, Any]:
        return {"stub": type(self).__name__, "source": _SOURCE_SHA}

    def config_dict(self) -> dict[str, Any]:
        return self.structure()

    def initial_state(self, y0: np.ndarray, ref0: np.ndarray) -> np.ndarray:
        return np.zeros(len(self.state_names))


class IntegratorStub(_Stub):
    """Continuous mode: integrates ref, ref^2, ref^3, the base motion and x' = LAM x
    (``LAM`` read from ``p_ctrl``).

    It commands no torque, and reports the reference it sees (at the output sample time).
    """

    name = "stub_integrator"
    PARAM = LAM
    state_names = ("i1_a", "i1_e", "i2_a", "i2_e", "i3_a", "i3_e",
                   *(f"ib{j}" for j in range(12)), "x_a", "x_e")
    signal_names = ("ref_seen",)

    def initial_state(self, y0: np.ndarray, ref0: np.ndarray) -> np.ndarray:
        x = np.zeros(len(self.state_names))
        x[-2:] = [1.0, -2.0]
        return x

    def rhs(self, xc: ca.SX, y: ca.SX, ref: ca.SX, base: ca.SX, p_nom: ca.SX, p_ctrl: ca.SX
            ) -> tuple[ca.SX, ca.SX, dict[str, ca.SX]]:
        xc_dot = ca.vertcat(ref, ref**2, ref**3, base, p_ctrl[0] * xc[-2:])
        return xc_dot, ca.SX.zeros(2), {"ref_seen": ref}

    def update(self, *args: Any) -> tuple[ca.SX, ca.SX, dict[str, ca.SX]]:
        raise NotImplementedError("the integrator stub runs in the continuous mode only")


class DelayStub(_Stub):
    """Discrete mode: commands ``PARAM * ref`` at each sample (gain [N m/rad] read from
    ``p_ctrl``) and counts its samples."""

    name = "stub_delay"
    PARAM = 0.1
    state_names = ("k_a", "k_e")
    signal_names = ("tau_now", "count")

    def rhs(self, *args: Any) -> tuple[ca.SX, ca.SX, dict[str, ca.SX]]:
        raise NotImplementedError("the delay stub runs in the discrete mode only")

    def update(self, xc: ca.SX, y: ca.SX, ref: ca.SX, base: ca.SX, p_nom: ca.SX, p_ctrl: ca.SX
               ) -> tuple[ca.SX, ca.SX, dict[str, ca.SX]]:
        tau = p_ctrl[0] * ref
        return xc + 1, tau, {"tau_now": tau, "count": xc}


def _loop(model, paper, ctrl, **config) -> ClosedLoop:
    plant = GimbalPlant(model, paper.ideal(), load_hardware("paper_hardware"))
    cfg = LoopConfig(**{"dt": DT, "mode": "continuous", "delay_steps": 1, "substeps": 0,
                        **config})
    return ClosedLoop(plant, ctrl, cfg)


def _run(loop: ClosedLoop, ref: np.ndarray, base: np.ndarray, compiled: bool):
    """Run with the plant balanced and undisturbed: it rests unless the stub commands torque."""
    n = ref.shape[0] - 1
    x0 = loop.initial_state(ref[0])
    p = loop.plant.p()
    k_dist = np.zeros(loop.plant.k_dist().size)
    return loop.run(x0, ref, base, np.zeros((n, 2)), p, p, k_dist, loop.controller.params(),
                    compiled=compiled)


# -- continuous mode: RK4 integrates polynomials of time exactly ---------------------------------
SCHEMES = ("rk4", "etdrk4")


@pytest.fixture(scope="module")
def integrated(model, paper):
    """30 steps of random piecewise-linear reference and base motion, both rollouts, both
    schemes."""
    rng = np.random.default_rng(7)
    n = 30
    ref = rng.uniform(-1.0, 1.0, (n + 1, 2))
    base = rng.uniform(-1.0, 1.0, (n + 1, 12))
    out = {}
    for scheme in SCHEMES:
        for substeps in (0, 1):
            loop = _loop(model, paper, IntegratorStub(), substeps=substeps, chunk=12,
                         scheme=scheme)
            out[scheme, substeps] = (loop, _run(loop, ref, base, compiled=True),
                                     _run(loop, ref, base, compiled=False))
    return ref, base, out


@pytest.mark.parametrize("scheme", SCHEMES)
@pytest.mark.parametrize("substeps", [0, 1])
@pytest.mark.parametrize("compiled", [True, False])
def test_rk4_integrates_interpolated_inputs_to_the_trapezoid_value(integrated, scheme, substeps,
                                                                    compiled):
    ref, base, out = integrated
    loop, a, b = out[scheme, substeps]
    run = a if compiled else b
    assert run.status == "ok"
    n_ctrl = len(IntegratorStub.state_names)
    xc = run.final_state[loop.plant.n_states:loop.plant.n_states + n_ctrl]
    r0, r1 = ref[:-1], ref[1:]
    # exact integrals over each step of the linearly interpolated r(t), summed over the run
    trapezoid = DT * (r0 + r1).sum(axis=0) / 2
    square = DT * (r0**2 + r0 * r1 + r1**2).sum(axis=0) / 3
    cube = DT * ((r0 + r1) * (r0**2 + r1**2)).sum(axis=0) / 4
    base_trap = DT * (base[:-1] + base[1:]).sum(axis=0) / 2
    np.testing.assert_allclose(xc[0:2], trapezoid, rtol=0, atol=1e-12)
    np.testing.assert_allclose(xc[2:4], square, rtol=0, atol=1e-12)
    np.testing.assert_allclose(xc[4:6], cube, rtol=0, atol=1e-12)
    np.testing.assert_allclose(xc[6:18], base_trap, rtol=0, atol=1e-12)
    # a second-order step (the midpoint rule, exact for r itself) misses r^2 by
    # DT (r1 - r0)^2 / 12 per step, eight orders of magnitude above the tolerance
    assert np.abs(DT * (((r0 + r1) / 2) ** 2).sum(axis=0) - square).min() > 1e-4


@pytest.mark.parametrize("scheme", SCHEMES)
@pytest.mark.parametrize("substeps", [0, 1])
def test_controller_state_follows_the_rk4_one_step_factor(integrated, scheme, substeps):
    """x' = LAM x over one control step in n sub-steps of RK4 is R(z)^n, z = LAM dt / n."""
    ref, _, out = integrated
    loop, a, b = out[scheme, substeps]
    if scheme == "rk4":
        n_sub = loop.n_sub
        assert n_sub == (4 if substeps == 0 else 1)  # the paper hardware's 500 Hz current loop
    else:
        # no stub state sees the measurement: all are integrated on their own (6 sub-steps)
        assert loop.reference_states == tuple(range(len(IntegratorStub.state_names)))
        assert loop.n_sub == 1
        n_sub = loop.n_ref_sub
        assert n_sub == 6
    z = LAM * DT / n_sub
    factor = (1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24) ** n_sub
    n = ref.shape[0] - 1
    expected = np.array([1.0, -2.0]) * factor**n
    for run in (a, b):
        np.testing.assert_allclose(run.final_state[-2:], expected, rtol=1e-12, atol=0)
    # the exact solution differs by far more than the tolerance: an exact or a lower-order
    # step, or the wrong number of sub-steps, fails
    assert abs(np.exp(LAM * DT * n) / factor**n - 1) > 1e-7
    for other in {max(n_sub // 2, 1), 2 * n_sub} - {n_sub}:
        zo = LAM * DT / other
        assert abs(((1 + zo + zo**2 / 2 + zo**3 / 6 + zo**4 / 24) ** other / factor) ** n
                   - 1) > 1e-8


def test_outputs_are_sampled_at_the_start_of_the_step(integrated):
    ref, _, out = integrated
    for _, a, b in out.values():
        for run in (a, b):
            np.testing.assert_array_equal(run.signals["ref_seen"], ref[:-1])
            np.testing.assert_array_equal(run.signals["ref"], ref[:-1])
            assert run.t[0] == 0.0 and run.t[-1] == pytest.approx((ref.shape[0] - 2) * DT)
            np.testing.assert_array_equal(run.signals["tau_cmd"], 0.0)


# -- discrete mode: each command arrives exactly delay_steps samples later -----------------------
@pytest.mark.parametrize("scheme", SCHEMES)
@pytest.mark.parametrize("delay", [0, 1, 3])
def test_discrete_command_arrives_delay_steps_samples_later(model, paper, delay, scheme):
    n, k0 = 12, 4
    ref = np.zeros((n + 1, 2))
    ref[k0] = [0.02, -0.03]          # one command pulse, computed at sample k0
    ref[k0 + 2] = [-0.01, 0.005]     # and a second one, two samples later
    loop = _loop(model, paper, DelayStub(), mode="discrete", delay_steps=delay, chunk=5,
                 scheme=scheme)
    assert loop.n_x == loop.plant.n_states + 2 + 2 * delay
    runs = [_run(loop, ref, np.zeros((n + 1, 12)), compiled=c) for c in (False, True)]
    for run in runs:
        s = run.signals
        assert run.status == "ok"
        np.testing.assert_array_equal(s["count"][:, 0], np.arange(n))
        np.testing.assert_array_equal(s["tau_now"], DelayStub.PARAM * ref[:-1])
        # what the drives receive at sample k is the command of sample k - delay
        delivered = np.zeros((n, 2))
        delivered[delay:] = DelayStub.PARAM * ref[:n - delay]
        np.testing.assert_array_equal(s["tau_cmd"], delivered)
        # and the plant feels it then, not earlier: the current is exactly zero up to the
        # sample at which the first pulse is delivered, and moves during that step
        k1 = k0 + delay + 1
        np.testing.assert_array_equal(s["current"][:k1], 0.0)
        np.testing.assert_array_equal(s["q"][:k1], 0.0)
        assert np.all(np.abs(s["current"][k1]) > 1e-4)
        assert np.all(np.abs(s["q"][k1]) > 0.0)
    for name in runs[0].signals:
        np.testing.assert_allclose(runs[0].signals[name], runs[1].signals[name], rtol=1e-12,
                                   atol=1e-15, err_msg=name)
