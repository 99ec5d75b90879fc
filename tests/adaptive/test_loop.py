"""Tests of adaptive.loop: compiled rollout vs Python loop, disturbance rejection, end stops,
divergence detection, seeding and LoopConfig validation."""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from adaptive.base_motion import synthetic_flight
from adaptive.controllers import AdrcConfig, AdrcController
from adaptive.hardware import TABLE_DIR, load_hardware
from adaptive.loop import ClosedLoop, LoopConfig
from adaptive.plant import GimbalPlant
from codegen.validation import merge_tables, read_table
from scenarios.runner import make_controller, run_scenario, setup_scenario, simulate
from scenarios.scenario import load_scenario

DT = 1e-3
RES = 2 * math.pi / 2**19  # encoder resolution of paper_hardware.toml [rad]
N_TERMS = 37  # Eq. 7 coefficients per axis; k_dist = [k_az (37), k_el (37), scale (2)]
CONTROLLER_TABLES = read_table(TABLE_DIR / "controllers.toml")


def adrc_table(mode: str) -> dict:
    table = CONTROLLER_TABLES["adrc"]
    if mode == "discrete":
        table = merge_tables(table, CONTROLLER_TABLES["adrc_discrete"])
    return table


def make_loop(model, params, mode: str, **config) -> ClosedLoop:
    """The shipped ADRC on the paper hardware with ``params`` as the true plant."""
    plant = GimbalPlant(model, params, load_hardware("paper_hardware"))
    cfg = LoopConfig(**{"dt": DT, "mode": mode, "delay_steps": 1, "substeps": 0, **config})
    ctrl = AdrcController(AdrcConfig.from_dict(adrc_table(mode), "controllers.toml [adrc]"),
                          model, plant.torque_limits, cfg)
    return ClosedLoop(plant, ctrl, cfg)


def bias_only(t_da: float, t_dm: float) -> np.ndarray:
    """Eq. 7 vector with only the bias k37 on each axis, scales 1."""
    k = np.zeros(2 * N_TERMS + 2)
    k[N_TERMS - 1], k[2 * N_TERMS - 1] = t_da, t_dm
    k[2 * N_TERMS:] = 1.0
    return k


# -- compiled chunked rollout == Python step-by-step loop ---------------------------------------
@pytest.mark.parametrize("mode", ["continuous", "discrete"])
def test_compiled_rollout_equals_python_loop(model, paper, rng, mode):
    n = 300  # chunk 128 does not divide it: chunks of 128, 128 and 44 steps
    loop = make_loop(model, paper, mode, chunk=128)
    t = np.arange(n + 1) * DT
    ref = np.deg2rad(np.column_stack([5 * np.sin(2 * np.pi * t), 3 * np.sin(3 * np.pi * t + 1)]))
    base = synthetic_flight(n * DT, DT, seed=2, intensity=2.0).values[: n + 1]
    noise = rng.normal(0.0, 2e-5, (n, 2))
    p_nom = paper.ideal().to_vector()
    k_dist = loop.plant.k_dist()
    x0 = loop.initial_state(ref[0], q0=np.deg2rad([0.5, -0.3]))
    gains = loop.controller.params()
    a = loop.run(x0, ref, base, noise, paper.to_vector(), p_nom, k_dist, gains, compiled=True)
    b = loop.run(x0, ref, base, noise, paper.to_vector(), p_nom, k_dist, gains, compiled=False)
    assert a.status == b.status == "ok"
    assert a.t.shape == b.t.shape == (n,)
    assert set(a.signals) == set(b.signals)
    for name in a.signals:
        np.testing.assert_allclose(a.signals[name], b.signals[name], rtol=1e-12, atol=1e-12,
                                   err_msg=name)
    np.testing.assert_allclose(a.final_state, b.final_state, rtol=1e-12, atol=1e-12)
    # the run is not trivial: the base moves, noise reaches the encoders, Eq. 7 acts
    s = a.signals
    assert np.abs(s["y"] - s["q"]).max() > 2 * RES
    assert np.abs(s["tau_dist"]).max() > 1e-2
    assert np.abs(s["q"][:, 0]).max() > np.deg2rad(4.0)
    # the torque timing: continuous acts at once, discrete one sample late (delay_steps = 1)
    lim = loop.plant.torque_limits
    ctm_sat = np.clip(s["tau_ctm"], -lim, lim)
    if mode == "continuous":
        np.testing.assert_allclose(s["tau_cmd"], ctm_sat, rtol=0, atol=1e-12)
    else:
        np.testing.assert_array_equal(s["tau_cmd"][0], [0.0, 0.0])
        np.testing.assert_allclose(s["tau_cmd"][1:], ctm_sat[:-1], rtol=0, atol=1e-12)


# -- controller parameters are rollout inputs ------------------------------------------------------
def test_gains_are_inputs_of_the_compiled_loop(model, paper, rng):
    """Another tuning runs on the same compiled code (same cache key) through ``p_ctrl`` and
    gives exactly what a loop built for that tuning gives; wrong-length vectors are refused."""
    n = 300
    loop = make_loop(model, paper, "continuous", chunk=128)  # rollouts of the test above
    table = adrc_table("continuous")
    other_table = {**table, "azimuth": {**table["azimuth"], "omega_o": 80.0, "r": 1500.0},
                   "elevation": {**table["elevation"], "omega_c": 60.0, "b0": 1.2}}
    other = AdrcController(AdrcConfig.from_dict(other_table, "test"), model,
                           loop.plant.torque_limits, loop.config)
    other_loop = ClosedLoop(loop.plant, other, loop.config)
    assert other_loop.digest() == loop.digest()
    assert not np.array_equal(other.params(), loop.controller.params())
    t = np.arange(n + 1) * DT
    ref = np.deg2rad(np.column_stack([5 * np.sin(2 * np.pi * t), 3 * np.sin(3 * np.pi * t)]))
    base = synthetic_flight(n * DT, DT, seed=3).values[: n + 1]
    noise = rng.normal(0.0, 2e-5, (n, 2))
    args = (ref, base, noise, paper.to_vector(), paper.ideal().to_vector(), loop.plant.k_dist())
    x0 = loop.initial_state(ref[0])
    via_input = loop.run(x0, *args, other.params())
    own = other_loop.run(x0, *args, other.params(), compiled=False)
    shipped = loop.run(x0, *args, loop.controller.params())
    for name in own.signals:
        np.testing.assert_allclose(via_input.signals[name], own.signals[name], rtol=1e-12,
                                   atol=1e-12, err_msg=name)
    # the input is live: the two tunings track differently (by far more than rounding)
    assert np.abs(shipped.signals["q"] - via_input.signals["q"]).max() > 1e-5
    assert other.param_names[:2] == ("r_a", "h0_a") and len(other.param_names) == 18
    with pytest.raises(ValueError, match=r"p_ctrl of adrc must have shape \(18,\)"):
        loop.run(x0, *args, other.params()[:9])


# -- step disturbance rejection on the nominal plant ----------------------------------------------
@pytest.fixture(scope="module")
def nominal_step(model, paper):
    """Constant reference, base at rest, ideal plant = ideal CTM; a bias torque switched on as a
    step at t = 1 s (the second segment continues from the first one's final state)."""
    ideal = paper.ideal()
    loop = make_loop(model, ideal, "continuous")  # the example1 timing (cached rollout)
    q_ref = np.deg2rad([2.0, 1.0])
    p = ideal.to_vector()

    def segment(x0, n, k_dist):
        return loop.run(x0, np.tile(q_ref, (n + 1, 1)), np.zeros((n + 1, 12)),
                        np.zeros((n, 2)), p, p, k_dist, loop.controller.params())

    quiet = segment(loop.initial_state(q_ref), 1000, bias_only(0.0, 0.0))
    step = segment(quiet.final_state, 2000, bias_only(0.05, 0.03))
    return q_ref, quiet, step


def test_adrc_rejects_step_bias_to_zero_steady_state_error(nominal_step):
    q_ref, quiet, step = nominal_step
    assert quiet.status == step.status == "ok"
    e_quiet = quiet.signals["ref"] - quiet.signals["q"]
    e_step = step.signals["ref"] - step.signals["q"]
    # settled before the step: the error is the encoder quantisation only
    assert np.abs(e_quiet[-300:]).max() < 1.0 * RES
    # the step is felt: a positive bias pushes the angle above the reference
    early = e_step[:200]
    assert early.min(axis=0).max() < -100 * RES
    np.testing.assert_array_less(-early.min(axis=0), np.deg2rad(0.5))
    # and rejected: zero steady-state error (to the encoder resolution) on both axes
    assert np.abs(e_step[-1000:]).max() < 1.0 * RES
    np.testing.assert_allclose(step.signals["q"][-1], q_ref, rtol=0, atol=RES)


def test_eso_z3_converges_to_disturbance_acceleration(model, paper, nominal_step):
    q_ref, quiet, step = nominal_step
    # x'' = x3 + b0 u with b0 = 1 and the CTM cancelling M and h: x3 = M(q)^-1 [T_da, T_dm]
    M, h = model.mass_bias(q_ref, np.zeros(2), np.zeros(12), paper.ideal())
    np.testing.assert_allclose(h, 0.0, atol=1e-12)  # balanced, at rest: no bias torque
    expected = np.linalg.solve(M, [0.05, 0.03])
    assert np.all(expected > 0)
    z3 = step.signals["z3"]
    np.testing.assert_allclose(z3[-500:].mean(axis=0), expected, rtol=0.01)
    np.testing.assert_allclose(z3[-1], expected, rtol=0.03)
    # before the step there was nothing to estimate
    np.testing.assert_array_less(np.abs(quiet.signals["z3"][-300:].mean(axis=0)),
                                 0.01 * expected)
    # and the steady command cancels the bias: tau_cmd = -T_d
    np.testing.assert_allclose(step.signals["tau_cmd"][-500:].mean(axis=0), [-0.05, -0.03],
                               rtol=0.01)


# -- end stop --------------------------------------------------------------------------------------
def test_end_stop_contact_is_recorded_and_pushes_back(model):
    """18 deg elevation reference plus an elevation bias above the drive's torque limit: the
    ADRC saturates and the gimbal ends up on the +20 deg stop."""
    sc = load_scenario("example1")
    sc = dataclasses.replace(
        sc, duration=0.5, base_motion={"kind": "rest"},
        reference=dict(sc.reference, amplitude_deg=[0.0, 0.0], offset_deg=[0.0, 18.0]))
    setup = setup_scenario(sc)
    hw = load_hardware("paper_hardware", overrides={"disturbance": {"elevation": {"bias": 0.5}}})
    plant = GimbalPlant(model, setup.plant.params, hw)
    assert plant.torque_limits[1] < 0.5
    setup = dataclasses.replace(setup, plant=plant)
    loop = ClosedLoop(plant, make_controller("adrc", setup), setup.loop_config)
    result = simulate(loop, setup)
    assert result.status == "ok"
    s = result.signals
    lim = plant.params.for_limits[1]
    assert lim == pytest.approx(np.deg2rad(20.0))
    contact = s["contact"][:, 1]
    assert set(np.unique(contact)) == {0.0, 1.0}
    assert not s["contact"][:, 0].any()
    first = int(np.argmax(contact > 0.5))
    assert result.events == [{"kind": "end_stop", "axis": "elevation",
                              "t": pytest.approx(result.t[first])}]
    assert 0.01 < result.events[0]["t"] < 0.3
    # contact is exactly "beyond the limit"; no stop torque inside the field of regard
    beyond = s["q"][:, 1] > lim
    np.testing.assert_array_equal(contact > 0.5, beyond)
    np.testing.assert_array_equal(s["tau_stop"][~beyond], 0.0)
    # beyond +20 deg the stop torque is negative (pushes back), never pulls
    assert np.all(s["tau_stop"][beyond, 1] <= 0.0)
    assert s["tau_stop"][beyond, 1].min() < -0.1
    # the gimbal rests on the stop: bias = drive limit + stop spring (penetration ~0.05 deg)
    q_end, tau_end = s["q"][-1, 1], s["tau_stop"][-1, 1]
    assert 0.0 < q_end - lim < np.deg2rad(0.5)
    np.testing.assert_allclose(s["tau_cmd"][-1, 1], -plant.torque_limits[1], rtol=1e-9)
    np.testing.assert_allclose(s["tau_dist"][-1, 1] + s["tau_motor"][-1, 1] + tau_end, 0.0,
                               atol=1e-3)
    np.testing.assert_allclose(tau_end, -hw.end_stop.stiffness * (q_end - lim), rtol=0.05)


# -- divergence ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def unstable_setup():
    """Discrete ADRC with omega_o = 3000 rad/s at dt = 1 ms: h omega_o = 3 > 2, outside the
    forward-Euler ESO's stability region (adrc_blocks.eso_step)."""
    sc = load_scenario("example1").with_changes(timing={"mode": "discrete"})
    sc = dataclasses.replace(sc, duration=0.1, controller_overrides={
        "adrc": {"azimuth": {"omega_o": 3000.0}, "elevation": {"omega_o": 3000.0}}})
    return setup_scenario(sc)


def test_unstable_tuning_diverges_and_truncates(unstable_setup):
    setup = unstable_setup
    n = setup.noise.shape[0]
    ctrl = make_controller("adrc", setup)
    loop = ClosedLoop(setup.plant, ctrl, dataclasses.replace(setup.loop_config, chunk=5))
    compiled = simulate(loop, setup, compiled=True)
    python = simulate(loop, setup, compiled=False)
    for r in (compiled, python):
        assert r.status == "diverged" and r.diverged
        assert "diverged at t = " in r.message and "z3" in r.message
        k = len(r.t)
        assert 5 < k < n
        assert f"t = {k * DT:.4f} s" in r.message
        for name, sig in r.signals.items():
            assert np.all(np.isfinite(sig)), name
        assert np.abs(r.signals["z3"]).max() <= 1e6
    assert len(compiled.t) == len(python.t) == 14
    assert compiled.message == python.message
    # u_applied = u + M^-1 (tau_sat - tau) cancels two terms of the size of u (~1e5 here):
    # equal to the rounding of those terms (gcc's one reciprocal for repeated divisions)
    scale = {"u_applied": np.abs(compiled.signals["u"]).max()}
    for name in compiled.signals:
        np.testing.assert_allclose(compiled.signals[name], python.signals[name], rtol=1e-12,
                                   atol=1e-12 * max(1.0, scale.get(name, 1.0)), err_msg=name)


def test_diverged_final_state_is_the_state_at_the_divergence(unstable_setup):
    # Whatever the chunking, the returned state is the loop state at the first bad sample,
    # so a run can be inspected (or continued) from where it went wrong.
    setup = unstable_setup
    ctrl = make_controller("adrc", setup)
    finals = []
    for chunk, compiled in ((5, True), (8, True), (5, False)):
        loop = ClosedLoop(setup.plant, ctrl, dataclasses.replace(setup.loop_config, chunk=chunk))
        x0 = loop.initial_state(setup.ref[0])
        n = setup.noise.shape[0]
        out = loop.run(x0, setup.ref, setup.base.values[: n + 1], setup.noise, setup.plant.p(),
                       setup.nominal.to_vector(), setup.plant.k_dist(), ctrl.params(),
                       compiled=compiled)
        assert out.status == "diverged"
        finals.append(out.final_state)
    # atol: rounding of the ~1e6-sized diverged states (u_applied in the delay buffer is a
    # cancellation of such terms); a state one sample off differs by ~1e5
    for other in finals[1:]:
        np.testing.assert_allclose(other, finals[0], rtol=1e-12,
                                   atol=1e-12 * np.abs(finals[0]).max())


# -- seeding ---------------------------------------------------------------------------------------
def test_same_seed_gives_identical_metrics():
    sc = dataclasses.replace(load_scenario("example1"), duration=1.0)
    a = run_scenario(sc)["adrc"]
    b = run_scenario(sc)["adrc"]
    assert a.metrics == b.metrics
    np.testing.assert_array_equal(a.result.signals["q"], b.result.signals["q"])
    assert a.metrics["status"] == "ok"
    # the run is not trivial: the disturbance, not the timing floor, makes most of the error
    for axis in ("azimuth", "elevation"):
        assert 0.0 < a.metrics["floor_mte_deg"][axis] < 0.5 * a.metrics["mte_deg"][axis]


def test_sensor_noise_seed_changes_results(tmp_path):
    text = (TABLE_DIR / "paper_hardware.toml").read_text()
    assert "noise_std_deg = 0.0 " in text
    hw_path = tmp_path / "noisy_hardware.toml"
    hw_path.write_text(text.replace("noise_std_deg = 0.0 ", "noise_std_deg = 0.002 "))
    sc = dataclasses.replace(load_scenario("example1"), duration=1.0)
    sc = sc.with_changes(plant={"hardware": str(hw_path)})
    setup = setup_scenario(sc)
    assert setup.noise.std() == pytest.approx(math.radians(0.002), rel=0.05)
    a = run_scenario(sc, with_floor=False)["adrc"]
    b = run_scenario(sc, with_floor=False)["adrc"]
    c = run_scenario(sc.with_changes(sensors={"noise_seed": 8}), with_floor=False)["adrc"]
    assert a.metrics == b.metrics
    np.testing.assert_array_equal(a.result.signals["y"], b.result.signals["y"])
    assert a.metrics["mte_deg"] != c.metrics["mte_deg"]
    assert np.abs(a.result.signals["q"] - c.result.signals["q"]).max() > RES
    # noise changes the run but not its character
    for axis in ("azimuth", "elevation"):
        assert c.metrics["mte_deg"][axis] == pytest.approx(a.metrics["mte_deg"][axis], rel=0.2)


# -- LoopConfig validation -------------------------------------------------------------------------
@pytest.mark.parametrize(("change", "field"), [
    ({"dt": 0.0}, "LoopConfig.dt"),
    ({"dt": 0.5}, "LoopConfig.dt"),
    ({"mode": "hybrid"}, "LoopConfig.mode"),
    ({"delay_steps": -1}, "LoopConfig.delay_steps"),
    ({"delay_steps": 101}, "LoopConfig.delay_steps"),
    ({"substeps": 1001}, "LoopConfig.substeps"),
    ({"chunk": 0}, "LoopConfig.chunk"),
])
def test_loop_config_validation_names_the_field(change, field):
    good = {"dt": DT, "mode": "continuous", "delay_steps": 1, "substeps": 0}
    LoopConfig(**good)
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        LoopConfig(**{**good, **change})


def test_run_rejects_mismatched_input_shapes(model, paper):
    loop = make_loop(model, paper, "continuous")
    x0 = loop.initial_state(np.zeros(2))
    p = paper.to_vector()
    with pytest.raises(ValueError, match="ref must be"):
        loop.run(x0, np.zeros((10, 2)), np.zeros((11, 12)), np.zeros((10, 2)), p, p,
                 loop.plant.k_dist(), loop.controller.params())


# -- cache key -------------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["continuous", "discrete"])
def test_cache_key_hashes_every_project_module_that_builds_a_loop(mode):
    """Every project function that runs while a controller is built and its loop's step (and
    the C loop's parts) is generated lies in a file of LOOP_SOURCES, for every controller:
    a module left out would let a warm cache keep running its old code. Recorded by a
    profiler hook, independently of how LOOP_SOURCES is derived."""
    import adaptive
    from adaptive.controllers import CONTROLLERS
    from adaptive.loop import LOOP_SOURCES
    from adaptive.rollout import driver_source, split_constant_parts
    from scenarios.runner import controller_source, controller_table

    root = str(Path(adaptive.__file__).resolve().parents[1])

    scenario = load_scenario("example1").with_changes(timing={"mode": mode})
    setup = setup_scenario(scenario)
    hashed = {str(p) for p in LOOP_SOURCES}
    for name, (config_cls, controller_cls) in CONTROLLERS.items():
        config = config_cls.from_dict(controller_table(name, scenario),
                                      controller_source(name, scenario))
        ran: set[str] = set()

        def record(frame, event, arg, ran=ran):
            if event == "call":
                ran.add(frame.f_code.co_filename)

        sys.setprofile(record)
        try:
            if hasattr(controller_cls, "build"):
                ctrl = controller_cls.build(config, setup.plant, setup.loop_config)
            else:
                ctrl = controller_cls(config, setup.plant.model, setup.plant.torque_limits,
                                      setup.loop_config)
            loop = ClosedLoop(setup.plant, ctrl, setup.loop_config)
            # what ClosedLoop.compiled_rollout generates, short of calling the C compiler
            pattern = loop.pattern((setup.plant.p(), setup.nominal.to_vector(),
                                    setup.plant.k_dist()))
            consts, *fns = split_constant_parts(*(loop.specialized_step(pattern, f)
                                                  for f in loop._step_parts or (loop.step,)))
            driver_source(fns[-1], consts, *fns[:-1])
        finally:
            sys.setprofile(None)
        project = {f for f in ran if f.startswith(root) and "/tests/" not in f}
        assert project, name
        assert project <= hashed, (name, sorted(project - hashed))
    assert any(p.name == "layout.py" and p.parent.name == "nn" for p in LOOP_SOURCES)
