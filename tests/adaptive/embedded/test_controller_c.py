"""The C export of a discrete controller: equal to the simulated loop's controller.

Each controller (a small random net for NN-ADRC, the monitor switched on for the assisted
ones, without the benefit check, so that its record moves: held off first, then armed) is
run in the compiled discrete loop; its inputs and commands are
recorded and replayed through the compiled export (``make check``). The recording comes from
the loop, the C code from the controller's own functions: the two meet only in the numbers.
"""

from __future__ import annotations

import ctypes
import dataclasses
import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

from adaptive.controllers import MonitorConfig
from adaptive.embedded.controller_c import (
    MATH_FUNCTIONS,
    build_export,
    controller_step,
    single_precision_source,
    write_sources,
)
from adaptive.embedded.powers import without_constant_powers
from adaptive.embedded.recording import read_recording, replay_error, write_recording
from adaptive.embedded.sil import CController
from adaptive.nn.mlp import MlpCompensator
from scenarios import load_scenario
from scenarios.export import (
    DOUBLE_TOLERANCE,
    discrete_scenario,
    record_run,
    single_precision_bound,
)
from scenarios.runner import make_controller, setup_scenario
from scenarios.schedule import InputChange, InputSchedule

pytestmark = pytest.mark.skipif(shutil.which("make") is None or shutil.which("cc") is None,
                                reason="needs make and a C compiler")

CONTROLLERS = ("adrc", "nn_adrc", "ctm_adrc")
DURATION_S = 0.6           # the monitor arms after its 0.2 s dwell and blends in over 0.2 s


@pytest.fixture(scope="module")
def setup():
    scenario = load_scenario("example1_imu").with_duration(DURATION_S, "test")
    return setup_scenario(discrete_scenario(scenario))


def _random_net(layout, seed, y_std=2.0):
    """Flat parameters of a random net of about ``y_std`` rad/s^2 (seeded)."""
    theta = 0.3 * np.random.default_rng(seed).standard_normal(layout.size)
    theta[layout.block("x_mean")] = 0.0
    theta[layout.block("x_std")] = [0.1, 0.1, 0.5, 0.5, 20.0, 20.0]
    theta[layout.block("y_mean")] = 0.0
    theta[layout.block("y_std")] = y_std
    return theta


def _controller(setup, name):
    ctrl = make_controller(name, setup, untrained=True)
    if name != "adrc":      # (the random net is no benefit: the benefit check would drop it)
        ctrl.monitor_config = MonitorConfig.from_dict({"benefit_ratio": 0.0}, "test monitor")
    if name == "nn_adrc":
        ctrl.set_compensator(MlpCompensator.from_flat(ctrl.layout, _random_net(ctrl.layout, 3)))
    return ctrl


@pytest.fixture(scope="module")
def recorded(setup):
    """name -> (step, recording) of each controller's run."""
    return {name: record_run(setup, _controller(setup, name))[:2] for name in CONTROLLERS}


def _export(step, rec, folder, precision, tolerance):
    write_sources(step, folder, precision, np.asarray(rec.meta["init_inputs"]), "test",
                  tolerance)
    write_recording(folder, rec)
    build_export(folder)
    return subprocess.run(["make", "-s", "-C", str(folder), "check"], capture_output=True,
                          text=True, check=False)


def _undefined(folder):
    out = subprocess.run(["nm", "-u", str(folder / "gimbal_ctrl_eval.o"),
                          str(folder / "gimbal_ctrl.o")], capture_output=True, text=True,
                         check=True).stdout
    return {ln.split()[-1] for ln in out.splitlines() if ln.strip().startswith("U")}


@pytest.mark.parametrize("name", CONTROLLERS)
def test_double_export_replays_the_simulation(recorded, tmp_path, name):
    step, rec = recorded[name]
    proc = _export(step, rec, tmp_path, "double", DOUBLE_TOLERANCE)
    assert proc.returncode == 0, proc.stderr
    assert "replay_max_rel_err" in proc.stdout
    # the monitor's record moves in the recording (its authority ramps 0 -> 1; held off
    # first, NN-ADRC runs on the legacy ESO's z3)
    if name != "adrc":
        j = step.output_names.index("rta_gate_authority")
        assert rec.outputs[0, j] == 0.0 and rec.outputs[-1, j] == 1.0
    # libm: only the allowed functions (sincos: gcc's fusion of sin and cos)
    allowed = {*MATH_FUNCTIONS, "sincos", "gimbal_ctrl_eval", "gimbal_ctrl_x0", "memcpy"}
    assert _undefined(tmp_path) <= allowed - {"pow"}      # the fal's powers are roots


@pytest.mark.parametrize("name", CONTROLLERS)
def test_single_export_within_its_bound(recorded, tmp_path, name):
    step, rec = recorded[name]
    bound, storage = single_precision_bound(step, rec)
    proc = _export(step, rec, tmp_path, "single", bound)
    assert proc.returncode == 0, proc.stderr
    # float32 throughout: every libm call is the f variant, nothing promoted to double
    # (the Makefile builds single with -Wdouble-promotion)
    assert "warning" not in proc.stderr
    libm = _undefined(tmp_path) - {"gimbal_ctrl_eval", "gimbal_ctrl_x0", "memcpy"}
    assert libm and all(f.endswith("f") and f[:-1] in (*MATH_FUNCTIONS, "sincos")
                        for f in libm)
    # the measured error is of float32's order, well above double's
    err = float(proc.stdout.split('"replay_max_rel_err": ')[1].split(",")[0])
    assert 1e-9 < err <= bound
    assert storage < bound


@pytest.mark.parametrize("precision", ["double", "single"])
def test_changed_gain_fails_the_check(recorded, tmp_path, precision):
    step, rec = recorded["adrc"]
    bound = DOUBLE_TOLERANCE if precision == "double" else single_precision_bound(step, rec)[0]
    k = step.param_names.index("beta01_a")
    changed = step.defaults.copy()
    changed[k] *= 1.02
    proc = _export(dataclasses.replace(step, defaults=changed), rec, tmp_path, precision,
                   bound)
    assert proc.returncode != 0
    assert "check FAILED" in proc.stderr


def test_command_delay_of_two_samples(tmp_path):
    """The recorded command is the loop's ``tau_cmd`` shifted by the delay: with two samples
    of delay a wrong shift would fail the 1e-12 replay."""
    scenario = load_scenario("example1_imu").with_duration(0.2, "test")
    setup = setup_scenario(discrete_scenario(scenario).with_changes(timing={"delay_steps": 2}))
    step, rec, _ = record_run(setup, make_controller("adrc", setup))
    assert step.delay_steps == 2 and rec.inputs.shape[0] == setup.n - 2
    proc = _export(step, rec, tmp_path, "double", DOUBLE_TOLERANCE)
    assert proc.returncode == 0, proc.stderr


def test_recording_round_trip(recorded, tmp_path):
    step, rec = recorded["ctm_adrc"]
    write_recording(tmp_path, rec)
    back = read_recording(tmp_path)
    assert np.array_equal(back.inputs, rec.inputs) and np.array_equal(back.outputs, rec.outputs)
    assert back.input_names == step.input_names and back.output_names == step.output_names
    raw = np.fromfile(tmp_path / "recording.bin", dtype="<f8")
    assert raw.size == rec.inputs.shape[0] * (len(step.input_names) + len(step.output_names))


def test_inputs_are_what_the_controller_reads(recorded, setup):
    """Encoders, reference and (the CTM fed by the IMU) the 12 base signals; the recorded
    base channels are the base plus the IMU's error, as the loop adds it."""
    step, rec = recorded["adrc"]
    assert step.input_names[:4] == ("enc_az", "enc_el", "ref_az", "ref_el")
    assert len(step.input_names) == 16 and step.reads_base
    n = rec.inputs.shape[0]
    assert np.allclose(rec.inputs[:, 4:], setup.base.values[:n] + setup.imu_error[:n],
                       rtol=0, atol=1e-15)


def test_set_params_double_buffered(recorded, tmp_path):
    step, rec = recorded["adrc"]
    write_sources(step, tmp_path, "double", np.asarray(rec.meta["init_inputs"]), "test", 1e-12)
    build_export(tmp_path, "libgimbal_ctrl.so")
    c = CController(tmp_path)
    c.init(np.asarray(rec.meta["init_inputs"]))
    for k in range(50):
        out = c.step(rec.inputs[k])
        assert out[:2] == pytest.approx(rec.outputs[k, :2], rel=1e-14, abs=1e-300)
    changed = step.defaults.copy()
    changed[step.param_names.index("b0_a")] *= 2.0
    assert c.set_params(changed[:-1]) == -1           # wrong length: refused
    assert c.params.active == 0
    # a step (interrupted) reading the other buffer: refused, nothing written
    c.params.reading = 1
    assert c.set_params(changed) == 1
    assert c.params.active == 0
    c.params.reading = -1
    assert c.set_params(changed) == 0
    assert c.params.active == 1
    assert list(c.params.p[0]) == pytest.approx(step.defaults, rel=0, abs=0)   # kept as was
    assert list(c.params.p[1]) == pytest.approx(changed, rel=0, abs=0)
    after = c.step(rec.inputs[50])                  # the new gain acts at this step
    assert abs(after[0] - rec.outputs[50, 0]) > 1e-3 * abs(rec.outputs[50, 0])
    assert c.params.reading == -1


def test_single_precision_source():
    src = "a1=1.5000000000000000e-03;\na2=casadi_fabs(a1);\na3=sin(a1)*pow(a2,2.);a4=1e5;"
    out = single_precision_source(src)
    assert out == ("a1=1.5000000000000000e-03f;\na2=casadi_fabs(a1);\n"
                   "a3=sinf(a1)*powf(a2,2.f);a4=1e5f;")


def test_initial_state_is_the_controllers(recorded, setup):
    """The generated initial state equals ``controller.initial_state`` at a reading."""
    ctrl = _controller(setup, "ctm_adrc")
    step = controller_step(ctrl, setup.nominal.to_vector(), setup.loop_config)
    y0, r0 = np.array([0.01, -0.02]), np.array([0.03, 0.04])
    u = np.r_[y0, r0, np.zeros(12)]
    assert np.asarray(step.init(u)).ravel() == pytest.approx(ctrl.initial_state(y0, r0),
                                                             rel=0, abs=1e-15)


def test_refuses_continuous_and_oracle(setup):
    continuous = setup_scenario(load_scenario("example1_imu").with_duration(0.01, "test"))
    ctrl = make_controller("adrc", continuous)
    with pytest.raises(ValueError, match="only a discrete"):
        controller_step(ctrl, continuous.nominal.to_vector(), continuous.loop_config)
    oracle = make_controller("ctm_adrc_ideal", setup)
    with pytest.raises(ValueError, match="true motion"):
        controller_step(oracle, setup.nominal.to_vector(), setup.loop_config)


def test_state_struct_matches_ctypes_mirror(recorded, tmp_path):
    """The ctypes mirror of the state struct has the C size (a C probe prints sizeof)."""
    step, rec = recorded["nn_adrc"]
    write_sources(step, tmp_path, "single", np.asarray(rec.meta["init_inputs"]), "t", 1.0)
    build_export(tmp_path, "libgimbal_ctrl.so")
    probe = tmp_path / "probe.c"
    probe.write_text('#include <stdio.h>\n#include "gimbal_ctrl.h"\nint main(void){printf('
                     '"%zu %zu\\n", sizeof(gimbal_ctrl_state), sizeof(gimbal_ctrl_params));'
                     'return 0;}\n')
    subprocess.run(["cc", "-std=c99", "-o", str(tmp_path / "probe"), str(probe)], check=True,
                   cwd=tmp_path)
    sizes = subprocess.run([str(tmp_path / "probe")], capture_output=True, text=True,
                           check=True).stdout.split()
    probe.unlink()
    c = CController(tmp_path)
    assert [int(s) for s in sizes] == [ctypes.sizeof(c.state), ctypes.sizeof(c.params)]
    # parameters in RAM: two buffers of the tunable floats, two slots of the 618 weights,
    # active, reading and the four slot indices (the nominal model is in flash)
    assert int(sizes[1]) == 4 * (2 * len(step.param_names) + 2 * 618) + 4 * (2 + 4)
    assert replay_error(rec.outputs, rec.outputs)[0] == 0.0


def test_constant_powers_become_roots():
    """Quarter-multiple exponents as products of roots, within 2 ulp of pow; others kept."""
    x = ca.SX.sym("x", 3)
    f = ca.Function("f", [x], [ca.vertcat(ca.fabs(x[0]) ** 0.75, x[1] ** 1.5,
                                          ca.fabs(x[2]) ** 0.3, x[0] ** 0.25 * x[1])])
    g = without_constant_powers(f)
    ops = [g.instruction_id(k) for k in range(g.n_instructions())]
    assert ops.count(ca.OP_CONSTPOW) == 1                   # only the 0.3
    v = np.random.default_rng(1).uniform(0.0, 10.0, (500, 3))
    a, b = (np.asarray(h(v.T)).T for h in (f, g))
    assert np.all(np.abs(a - b) <= 4 * np.finfo(float).eps * np.abs(a))
    neg = np.asarray(g([-1.0, -1.0, -1.0])).ravel()
    assert neg[0] == 1.0 and np.isnan(neg[1]) and np.isnan(neg[3])  # as pow of x < 0


# -- new weights through the C API ---------------------------------------------------------
INSTALL_AT = 300            # armed (0.1 s dwell) and blended in (0.05 s) long before


def _scheduled_run(setup, changes):
    """nn_adrc's recording with ``changes`` installed by the simulation's schedule."""
    ctrl = _controller(setup, "nn_adrc")
    schedule = InputSchedule(changes, install=ctrl.install_weights,
                             restore=ctrl.restore_weights)
    step, rec, _ = record_run(setup, ctrl, schedule)
    return ctrl, step, rec


def _library(step, rec, folder):
    write_sources(step, folder, "double", np.asarray(rec.meta["init_inputs"]), "test", 1e-12)
    build_export(folder, "libgimbal_ctrl.so")
    c = CController(folder)
    c.init(np.asarray(rec.meta["init_inputs"]))
    return c


def _replay(c, rec, actions):
    """Outputs of the C controller over the recording; ``actions[k](c)`` runs before step k."""
    out = np.empty_like(rec.outputs)
    for k in range(rec.inputs.shape[0]):
        if k in actions:
            actions[k](c)
        out[k] = c.step(rec.inputs[k])
    return out


def _slots(c):
    return c.params.active, [list(r) for r in c.params.slot]


def test_p_nom_is_a_constant_and_the_weights_two_slots(recorded):
    """p holds the tunable numbers only: p_ctrl without theta and theta_prev; the nominal
    model and the net are inputs of their own."""
    step, _ = recorded["nn_adrc"]
    n = step.weights.theta.size
    assert step.step.name_in() == ["x", "u", "p", "p_nom", "theta", "theta_prev"]
    assert step.step.size1_in(4) == step.step.size1_in(5) == n == 618  # 6-20-20-2 + scales
    # gains, share, version, the monitor's 18 numbers, its envelope of the 6 inputs
    assert len(step.param_names) == 18 + 1 + 1 + 18 + 2 * 6
    assert not any(m.startswith("theta") or m.startswith("p_nom") for m in step.param_names)
    assert step.nominal.size == 27
    assert step.param_names[step.weights.version_param] == "weights_version"
    assert step.weights.rollback_s == MonitorConfig().rollback_s
    adrc, _ = recorded["adrc"]
    assert adrc.weights is None and adrc.step.name_in() == ["x", "u", "p", "p_nom"]


def test_install_through_the_c_api_equals_the_simulations_install(setup, recorded, tmp_path):
    """New weights installed before sample INSTALL_AT by gimbal_ctrl_install_weights give the
    outputs of the simulation whose schedule installs them at that sample (1e-12); installs
    while the previous net is still read (blend, rollback window) are refused untouched."""
    layout = _controller(setup, "nn_adrc").layout
    new = _random_net(layout, 11, y_std=3.0)
    ctrl, step, rec = _scheduled_run(setup, [InputChange(INSTALL_AT, "new net", theta=new)])
    assert rec.meta["changes"] == [[INSTALL_AT, "new net"]]
    blend = rec.outputs[:, step.output_names.index("rta_gate_blend")]
    # the blend: dt / blend_s = 1/50 at the install, complete 50 samples on, no rollback
    assert blend[INSTALL_AT - 1] == 1.0 and blend[INSTALL_AT] == pytest.approx(0.02, rel=1e-12)
    assert blend[INSTALL_AT + 49] == 1.0 and blend.min() > 0.0
    # the new net changes the command (against the run without the install)
    _, plain = recorded["nn_adrc"]
    tau = slice(0, 2)
    assert np.abs(rec.outputs[INSTALL_AT:, tau] - plain.outputs[INSTALL_AT:, tau]).max() > (
        1e-3 * np.abs(plain.outputs[:, tau]).max())
    assert np.array_equal(rec.outputs[:INSTALL_AT], plain.outputs[:INSTALL_AT])

    c = _library(step, rec, tmp_path)
    old = step.weights.theta
    seen = {}

    def install(c):
        assert c.install_weights(new[:-1]) == -1                   # wrong length
        assert c.install_weights(new) == 0
        seen["after"] = _slots(c)

    def refused(c):
        before, weights = _slots(c), c.acting_weights()
        assert c.install_weights(old) == 2                           # blend, rollback window
        assert _slots(c) == before
        assert all(np.array_equal(a, b) for a, b in zip(c.acting_weights(), weights,
                                                     strict=True))

    def set_version(c):
        p = np.array(c.params.p[c.params.active][:])
        p[step.weights.version_param] += 1.0
        assert c.set_params(p) == -2                                 # only installs count it

    out = _replay(c, rec, {INSTALL_AT: install, INSTALL_AT + 10: refused,
                           INSTALL_AT + 120: refused, INSTALL_AT + 121: set_version})
    err, where = replay_error(out, rec.outputs, step.output_names)
    assert err <= DOUBLE_TOLERANCE, where
    # slot 1 took the new net and is theta, slot 0 (the exported net) theta_prev
    assert seen["after"] == (1, [[0, 0], [1, 0]])
    theta, previous = c.acting_weights()
    assert np.array_equal(theta, new) and np.array_equal(previous, old)
    version = step.weights.version_param
    assert c.params.p[1][version] == c.params.p[0][version] + 1.0 == 1.0
    # new gains keep the weights' slots
    p = np.array(c.params.p[1][:])
    p[step.param_names.index("b0_a")] *= 2.0
    assert c.set_params(p) == 0 and _slots(c) == (0, [[1, 0], [1, 0]])


def test_rollback_then_restore_flips_back(setup, tmp_path):
    """A net that trips the monitor within rollback_s is rolled back in the loop; the
    simulation restores theta at the next piece (RESTORE_AT), the C API at the same sample
    by pointing theta at theta_prev's slot: equal outputs, and the exported net acts in both
    slots' names again."""
    layout = _controller(setup, "nn_adrc").layout
    wild = _random_net(layout, 11, y_std=400.0)                # trips within its blend
    restore_at = INSTALL_AT + 150
    ctrl, step, rec = _scheduled_run(setup, [InputChange(INSTALL_AT, "wild net", theta=wild),
                                             InputChange(restore_at, "boundary")])
    blend = rec.outputs[:, step.output_names.index("rta_gate_blend")]
    rolled = int(np.flatnonzero(blend == 0.0)[0])
    assert INSTALL_AT <= rolled < INSTALL_AT + 50                  # during its blend
    assert [k for k, label in rec.meta["changes"] if label.startswith("rollback")] == [rolled]
    assert (blend[rolled:] == 0.0).all()         # rolled back, the exported net's term

    c = _library(step, rec, tmp_path)
    old = step.weights.theta

    def restore(c):
        assert c.install_weights(old) == 2       # rolled back: refused before a restore
        assert c.restore_weights() == 0

    out = _replay(c, rec, {INSTALL_AT: lambda c: c.install_weights(wild),
                           restore_at: restore})
    err, where = replay_error(out, rec.outputs, step.output_names)
    assert err <= DOUBLE_TOLERANCE, where
    active, slot = _slots(c)
    assert slot[active] == [0, 0]                # theta and theta_prev: the exported net
    assert all(np.array_equal(w, old) for w in c.acting_weights())
    # the next install is taken (the free slot 1 holds the wild net, read by nobody)
    assert c.install_weights(wild) == 0 and _slots(c)[1][c.params.active] == [1, 0]
