"""The fast loop (etdrk4 scheme, C rollout, batches, cache key) against the references.

The accuracy bounds are issue 10's: the MTE of the default scheme within 1e-4 deg of a run at
4x finer time steps (the classical RK4 in 16 sub-steps per 1 ms, here through the Python step
loop, so no compile), and within 5e-4 deg when a drive's voltage limit saturates.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from adaptive import loop as loop_module
from adaptive.adrc_blocks import td_saturated
from adaptive.loop import ClosedLoop, LoopConfig
from codegen import cache
from scenarios.runner import make_controller, setup_scenario, simulate
from scenarios.scenario import load_scenario

#: Drive voltage limits [V] at which azimuth is at its limit about half of the first second.
STRESS = {"motor": {"azimuth": {"v_max": 0.93}, "elevation": {"v_max": 1.63}}}


def short_setup(mode: str, seconds: float = 1.0):
    sc = load_scenario("example1").with_changes(timing={"mode": mode})
    return setup_scenario(dataclasses.replace(sc, duration=seconds))


def loop_for(setup, **config) -> ClosedLoop:
    cfg = dataclasses.replace(setup.loop_config, **config)
    return ClosedLoop(setup.plant, make_controller("adrc", setup), cfg)


def mte_deg(result) -> np.ndarray:
    assert result.status == "ok", result.message
    return np.rad2deg(np.abs(result.signals["ref"] - result.signals["q"]).mean(axis=0))


@pytest.mark.parametrize(("mode", "stress", "bound"), [
    ("continuous", False, 1e-4), ("discrete", False, 1e-4),
    ("continuous", True, 5e-4), ("discrete", True, 5e-4)])
def test_default_scheme_matches_a_4x_finer_reference(mode, stress, bound):
    setup = short_setup(mode)
    if stress:
        setup = setup.with_hardware(STRESS)
    fast = simulate(loop_for(setup), setup)
    fine = simulate(loop_for(setup, scheme="rk4", substeps=16), setup, compiled=False)
    assert loop_for(setup).config.scheme == "etdrk4"
    np.testing.assert_array_less(np.abs(mte_deg(fast) - mte_deg(fine)), bound)
    # and pointwise: the angles agree to a small part of the tracking error itself
    err = np.abs(fine.signals["ref"] - fine.signals["q"]).max()
    np.testing.assert_allclose(fast.signals["q"], fine.signals["q"], rtol=0, atol=0.05 * err)
    if stress:
        v_max = np.array([STRESS["motor"][a]["v_max"] for a in ("azimuth", "elevation")])
        at_limit = np.abs(fine.signals["voltage"]) >= v_max * (1 - 1e-9)
        assert 0.3 < at_limit[:, 0].mean() < 0.7          # the stress really saturates
        assert np.all(np.abs(fine.signals["voltage"]) <= v_max)      # the limit holds


def test_reference_driven_states_are_the_tracking_differentiator():
    loop = loop_for(short_setup("continuous", 0.01))
    names = [loop.controller.state_names[k] for k in loop.reference_states]
    assert names == ["v1_a", "v1_e", "v2_a", "v2_e"]
    assert loop.n_ref_sub == 6
    assert loop.uses_flow                          # the ADRC's TD has its own flow map
    assert not loop_for(short_setup("continuous", 0.01), ref_scheme="rk4").uses_flow
    assert loop_for(short_setup("discrete", 0.01)).reference_states == ()


@pytest.fixture(scope="module")
def step_runs():
    """0.3 s of Example 1 with a 3 deg azimuth reference step at 0.1 s (fhan saturates: the
    flow is not valid there and the C loop takes the RK4 grid), by the flow scheme compiled
    and in Python, and by the 4x finer reference (RK4 in 16 sub-steps, Python)."""
    setup = short_setup("continuous", 0.3)
    ref = setup.ref.copy()
    ref[100:, 0] += np.deg2rad(3.0)
    n = setup.n
    args = (ref, setup.base.values[: n + 1], setup.noise, setup.plant.p(),
            setup.nominal.to_vector(), setup.plant.k_dist())
    out = {}
    for label, cfg, compiled in (("flow", {}, True), ("flow python", {}, False),
                                 ("fine", {"scheme": "rk4", "substeps": 16}, False)):
        loop = loop_for(setup, **cfg)
        out[label] = loop.run(loop.initial_state(ref[0]), *args, loop.controller.params(),
                              compiled=compiled)
        assert out[label].status == "ok"
    return ref, out


def test_flow_steps_with_their_rk4_fallback_compiled_equal_the_python_step(step_runs):
    ref, out = step_runs
    g = make_controller("adrc", short_setup("continuous", 0.01)).gains[0]
    s = out["flow"].signals
    saturated = [float(td_saturated(a, b, r, g)) for a, b, r in
                 zip(s["v1"][:, 0], s["v2"][:, 0], ref[:-1, 0], strict=True)]
    assert 3 <= sum(saturated) < 100                  # the step saturates fhan for a while
    for name, want in out["flow python"].signals.items():
        np.testing.assert_allclose(s[name], want, rtol=1e-12, atol=1e-12, err_msg=name)


def test_continuous_batch_with_flow_fallbacks_equals_single_runs(step_runs):
    # the branching C loop on threads: each variant takes the RK4 grid where its own fhan
    # saturates (a step of 3 deg, and one of 6 deg in the second variant)
    ref, out = step_runs
    setup = short_setup("continuous", 0.3)
    loop = loop_for(setup)
    refs = np.stack([ref, ref])
    refs[1, 100:, 0] += np.deg2rad(3.0)
    n = setup.n
    args = (setup.base.values[: n + 1], setup.noise, setup.plant.p(),
            setup.nominal.to_vector(), setup.plant.k_dist(), loop.controller.params())
    x0 = loop.initial_state(ref[0])
    batch = loop.run_batch(x0, refs, *args, workers=2)
    np.testing.assert_array_equal(batch[0].signals["q"], out["flow"].signals["q"])
    single = loop.run(x0, refs[1], *args)
    for name in single.signals:
        np.testing.assert_array_equal(batch[1].signals[name], single.signals[name], err_msg=name)
    assert not np.allclose(batch[1].signals["q"], batch[0].signals["q"])


def test_flow_scheme_meets_the_accuracy_bound_through_a_reference_step(step_runs):
    _, out = step_runs
    fast, fine = out["flow"], out["fine"]
    # azimuth, the stepped axis (the 1 s runs above bound both axes without a step; over
    # 0.3 s elevation's MTE is mostly the first steps' transient)
    assert abs(mte_deg(fast)[0] - mte_deg(fine)[0]) < 1e-4
    err = np.abs(fine.signals["ref"] - fine.signals["q"]).max()
    np.testing.assert_allclose(fast.signals["q"], fine.signals["q"], rtol=0, atol=0.002 * err)
    # the TD profile through the step: within 0.5 % of the step of the reference's (1.7e-4
    # rad at most, in the switch from saturation to the linear zone)
    np.testing.assert_allclose(fast.signals["v1"], fine.signals["v1"], rtol=0,
                               atol=0.005 * np.deg2rad(3.0))


def test_batch_equals_single_runs():
    setup = short_setup("discrete", 0.3)
    loop = loop_for(setup)
    n = setup.n
    base = setup.base.values[: n + 1]
    k = np.tile(setup.plant.k_dist(), (3, 1))
    k[:, -2:] *= np.array([[0.5], [1.0], [3.0]])
    rng = np.random.default_rng(5)
    noise = rng.normal(0.0, 1e-5, (3, n, 2))
    x0 = loop.initial_state(setup.ref[0])
    p, p_nom = setup.plant.p(), setup.nominal.to_vector()
    # gains are variants too: a faster azimuth observer in the third (no recompile)
    gains = np.tile(loop.controller.params(), (3, 1))
    names = loop.controller.param_names
    gains[2, names.index("beta01_a")] *= 1.5
    batch = loop.run_batch(x0, setup.ref, base, noise, p, p_nom, k, gains, workers=2)
    assert len(batch) == 3
    for i, got in enumerate(batch):
        want = loop.run(x0, setup.ref, base, noise[i], p, p_nom, k[i], gains[i])
        assert got.status == want.status == "ok"
        for name in want.signals:
            np.testing.assert_array_equal(got.signals[name], want.signals[name], err_msg=name)
        np.testing.assert_array_equal(got.final_state, want.final_state)
    # the variants differ: a larger Eq. 7 scale is a larger disturbance torque
    td = [np.abs(r.signals["tau_dist"]).max() for r in batch]
    assert td[0] < td[1] < td[2]
    with pytest.raises(ValueError, match="different variant counts"):
        loop.run_batch(x0, setup.ref, base, noise[:2], p, p_nom, k, gains)


def test_cache_key_covers_flags_cpu_and_zero_pattern(monkeypatch):
    loop = loop_for(short_setup("discrete", 0.01))
    consts = [loop.plant.p(), np.ones(27), loop.plant.k_dist(), loop.controller.params()]
    pattern = loop.pattern(consts)
    key = loop.digest(pattern)
    assert loop.digest(pattern) == key
    assert loop.digest(None) != key
    k_more = consts[2].copy()
    k_more[np.flatnonzero(k_more == 0)[0]] = 1e-3
    assert loop.digest(loop.pattern([consts[0], consts[1], k_more, consts[3]])) != key
    # the gains are inputs: another tuning, same key
    assert loop.pattern([*consts[:3], 2 * consts[3]]) == pattern
    # how the TD is advanced shapes the code
    cont = short_setup("continuous", 0.01)
    assert loop_for(cont).digest(pattern) != loop_for(cont, ref_scheme="rk4").digest(pattern)
    # -march=native: the CPU is part of the key
    assert "-march=native" in loop_module.LOOP_CFLAGS
    monkeypatch.setattr(cache, "cpu_id", lambda: "another-cpu")
    assert loop.digest(pattern) != key
    # without CPU-specific flags the CPU is not, but the flags are
    generic = tuple(f for f in loop_module.LOOP_CFLAGS if f != "-march=native")
    monkeypatch.setattr(loop_module, "LOOP_CFLAGS", generic)
    k_generic = loop.digest(pattern)
    assert k_generic != key
    monkeypatch.setattr(cache, "cpu_id", lambda: "a-third-cpu")
    assert loop.digest(pattern) == k_generic


def test_cpu_id_is_stable_and_in_the_compiler_identity():
    assert cache.cpu_id() == cache.cpu_id()
    native = cache.compiler_identity(["-O2", "-march=native"])
    plain = cache.compiler_identity(["-O2"])
    assert native["cpu"] == cache.cpu_id() and plain["cpu"] == ""
    assert native["flags"] == ["-O2", "-march=native"]


def test_structural_zeros_give_the_general_loops_results():
    setup = short_setup("discrete", 0.2)
    special = simulate(loop_for(setup), setup)
    general = simulate(loop_for(setup, structural_zeros=False), setup)
    for name in special.signals:
        np.testing.assert_allclose(special.signals[name], general.signals[name], rtol=1e-12,
                                   atol=1e-12, err_msg=name)


@pytest.mark.parametrize(("change", "field"), [
    ({"scheme": "euler"}, "LoopConfig.scheme"), ({"ref_substeps": -1}, "LoopConfig.ref_substeps"),
    ({"ref_scheme": "exact"}, "LoopConfig.ref_scheme")])
def test_scheme_config_validation(change, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        LoopConfig(dt=1e-3, mode="continuous", delay_steps=1, substeps=0, **change)


def test_scenario_timing_scheme_is_optional_and_reaches_the_loop():
    sc = load_scenario("example1")
    assert sc.timing["scheme"] == "etdrk4" and sc.timing["ref_scheme"] == "flow"
    changed = sc.with_changes(timing={"scheme": "rk4", "ref_scheme": "rk4"})
    setup = setup_scenario(dataclasses.replace(changed, duration=0.01))
    assert setup.loop_config.scheme == "rk4" and setup.loop_config.ref_scheme == "rk4"
    with pytest.raises(ValueError, match="timing.ref_scheme"):
        setup_scenario(dataclasses.replace(sc.with_changes(timing={"ref_scheme": "exact"}),
                                           duration=0.01))


def test_run_refuses_noise_of_another_width():
    # the C loop reads the noise rows in place: a 14-column (IMU) array on a 2-column loop
    # would be misread, so it is refused
    setup = short_setup("discrete", 0.01)
    loop = loop_for(setup)
    n = setup.n
    args = (setup.plant.p(), setup.nominal.to_vector(), setup.plant.k_dist(),
            loop.controller.params())
    x0 = loop.initial_state(setup.ref[0])
    with pytest.raises(ValueError, match=r"noise \(10, 2\)"):
        loop.run(x0, setup.ref, setup.base.values[: n + 1], np.zeros((n, 14)), *args)
    with pytest.raises(ValueError, match="variant 0"):
        loop.run_batch(x0, setup.ref, setup.base.values[: n + 1], np.zeros((2, n, 14)), *args)


def test_run_sink_blocks_are_the_runs_samples_as_views_and_survive_an_exception():
    setup = short_setup("discrete", 0.3)
    loop = loop_for(setup, chunk=50)                    # chunk is not in the cache key
    n = setup.n
    args = (setup.ref, setup.base.values[: n + 1], setup.noise, setup.plant.p(),
            setup.nominal.to_vector(), setup.plant.k_dist(), loop.controller.params())
    x0 = loop.initial_state(setup.ref[0])
    whole = loop.run(x0, *args)

    def collect(**kw):
        calls = []
        loop.run(x0, *args, sink=lambda start, sig: calls.append((start, sig)), **kw)
        return calls

    per_chunk, blocks = collect(), collect(sink_block=120)
    assert [c[0] for c in per_chunk] == list(range(0, n, 50))
    assert [c[0] for c in blocks] == [0, 150]               # >= 120 samples each, then the rest
    for calls in (per_chunk, blocks):
        for name, want in whole.signals.items():
            got = np.concatenate([sig[name] for _, sig in calls])
            np.testing.assert_array_equal(got, want, err_msg=name)
    q, qd = blocks[0][1]["q"], blocks[0][1]["qd"]
    assert q.base is not None and q.base is qd.base and not q.flags.writeable  # views

    def stop(done, total):
        if done >= 200:
            raise KeyboardInterrupt
    calls = []
    with pytest.raises(KeyboardInterrupt):
        loop.run(x0, *args, progress=stop, sink=lambda s, sig: calls.append((s, sig)),
                 sink_block=1000)
    assert [c[0] for c in calls] == [0] and calls[0][1]["q"].shape == (200, 2)
    np.testing.assert_array_equal(calls[0][1]["q"], whole.signals["q"][:200])
