"""The plant FMU (adaptive/embedded/fmu.py): FMI 2.0 validity and equality to the loop's plant.

The reference is the project's own closed loop in the discrete mode without delay, stepped
from Python (CasADi's virtual machine, ``compiled=False``) with a pass-through controller
built here from the scenario's timing: the plant the simulation steps, under the same held
torques and base motion. The FMU is its generated C behind fmi2 calls, driven by fmpy.
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")
from fmpy.fmi2 import FMU2Slave  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

from adaptive.embedded.torque_input import TorqueInput  # noqa: E402
from adaptive.loop import ClosedLoop, LoopConfig  # noqa: E402
from scenarios.cli import main  # noqa: E402
from scenarios.export_plant import export_plant  # noqa: E402
from scenarios.runner import setup_scenario  # noqa: E402
from scenarios.scenario import load_scenario  # noqa: E402

OUTPUTS = ["encoder_az", "encoder_el", "psi_a", "theta_m", "psi_a_dot", "theta_m_dot"]
#: FMU against the Python loop, absolute [rad], [rad/s] (the issue's 1e-9).
ATOL = 1e-9


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """example1's FMU and set-up (exported once for the module)."""
    out = tmp_path_factory.mktemp("fmu") / "example1.fmu"
    scenario = load_scenario("example1")
    return {"fmu": export_plant(scenario, out), "setup": setup_scenario(scenario)}


def torque_loop(setup: Any) -> ClosedLoop:
    """The scenario's loop timing, discrete without delay, torque = reference input."""
    tm = setup.loop_config
    return ClosedLoop(setup.plant, TorqueInput(),
                      LoopConfig(tm.dt, "discrete", 0, tm.substeps, scheme=tm.scheme))


def reference(setup: Any, tau: np.ndarray, base: np.ndarray, q0: np.ndarray | None = None
              ) -> dict[str, np.ndarray]:
    """The loop's plant under torques ``tau`` (n, 2) and base ``base`` (n + 1, 12): encoder
    readings, angles and rates at the n + 1 step times."""
    loop = torque_loop(setup)
    n = tau.shape[0]
    p = setup.plant.p()
    run = loop.run(loop.initial_state(np.zeros(2), q0), np.vstack([tau, tau[-1:]]), base,
                   np.zeros((n, 2)), p, p, setup.plant.k_dist(), np.zeros(0), compiled=False)
    assert run.status == "ok", run.message
    x_end = run.final_state
    cols = {"encoder": run.signals["y"], "angle": run.signals["q"], "rate": run.signals["qd"]}
    enc_end = setup.plant.hardware.encoder.resolution
    last = {"encoder": np.floor(x_end[0:2] / enc_end + 0.5) * enc_end, "angle": x_end[0:2],
            "rate": x_end[2:4]}
    out = {k: np.vstack([v, last[k]]) for k, v in cols.items()}
    for name in ("contact", "tau_motor", "tau_dist"):
        out[name] = run.signals[name]
    return out


def fmu_columns(rows: np.ndarray) -> dict[str, np.ndarray]:
    """The FMU's outputs grouped as :func:`reference` groups them."""
    pair = {"encoder": ("encoder_az", "encoder_el"), "angle": ("psi_a", "theta_m"),
            "rate": ("psi_a_dot", "theta_m_dot")}
    return {k: np.column_stack([rows[a], rows[b]]) for k, (a, b) in pair.items()}


def torque_signal(t: np.ndarray) -> np.ndarray:
    """Steps and sines on both axes [N m] (within the drives' 0.5 / 0.3 N m)."""
    az = 0.02 * np.sin(2 * np.pi * 1.5 * t) + np.where(t >= 0.5, 0.01, 0.0) \
        - np.where(t >= 1.6, 0.025, 0.0)
    el = 0.015 * np.sin(2 * np.pi * 3.0 * t + 0.3) + np.where(t >= 1.0, -0.008, 0.0)
    return np.column_stack([az, el])


def simulate(fmu_path: Path, t: np.ndarray, tau: np.ndarray, **kwargs: Any) -> np.ndarray:
    signals = np.zeros(t.size, dtype=[("time", float), ("tau_az", float), ("tau_el", float)])
    signals["time"], signals["tau_az"], signals["tau_el"] = t, tau[:, 0], tau[:, 1]
    return fmpy.simulate_fmu(str(fmu_path), stop_time=float(t[-1]), input=signals,
                             output=OUTPUTS, **kwargs)


def started(fmu_path: Path) -> tuple[FMU2Slave, dict[str, int]]:
    """An FMU instance out of initialisation, and the value references by name."""
    md = fmpy.read_model_description(str(fmu_path))
    slave = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(str(fmu_path)),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="plant")
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    return slave, {v.name: v.valueReference for v in md.modelVariables}


def test_fmu_is_valid_fmi2_cosimulation(exported: dict[str, Any]) -> None:
    fmu, setup = exported["fmu"], exported["setup"]
    assert validate_fmu(str(fmu.path)) == []
    md = fmpy.read_model_description(str(fmu.path))
    assert md.fmiVersion == "2.0" and md.guid == fmu.guid
    assert md.coSimulation.modelIdentifier == "gimbal_plant_example1"
    assert md.coSimulation.canInterpolateInputs
    assert float(md.defaultExperiment.stepSize) == setup.loop_config.dt
    by_name = {v.name: v for v in md.modelVariables}
    assert [v.valueReference for v in md.modelVariables] == list(range(22))
    assert [v.name for v in md.modelVariables if v.causality == "output"] == OUTPUTS
    assert (by_name["tau_az"].unit, by_name["tau_az"].variability) == ("N.m", "discrete")
    assert (by_name["base_p"].unit, by_name["base_a_z"].unit) == ("rad/s", "m/s2")
    assert by_name["encoder_el"].unit == "rad" and by_name["psi_a_dot"].unit == "rad/s"
    assert all(float(v.start) == 0.0 for v in md.modelVariables if v.causality == "input")
    names = set(zipfile.ZipFile(fmu.path).namelist())
    assert {"modelDescription.xml", "binaries/linux64/gimbal_plant_example1.so",
            "sources/fmu_plant.c", "sources/gimbal_plant_model.c", "sources/fmi2Functions.h",
            "resources/base_motion.csv"} <= names


def test_base_motion_resource_is_the_scenarios_flight(exported: dict[str, Any]) -> None:
    """resources/base_motion.csv: the scenario's 10 s of base motion, columns named as the
    FMU's inputs, readable as an fmpy input signal."""
    fmu, setup = exported["fmu"], exported["setup"]
    folder = fmpy.extract(str(fmu.path))
    table = fmpy.read_csv(str(Path(folder) / "resources" / "base_motion.csv"))
    md = fmpy.read_model_description(str(fmu.path))
    assert list(table.dtype.names) == ["time", *(v.name for v in md.modelVariables
                                                 if v.name.startswith("base_"))]
    assert table.size == setup.n + 1
    assert np.allclose(table["time"], setup.t, rtol=1e-9, atol=0)
    want = setup.base_stream.window(0, setup.n + 1)
    got = np.column_stack([table[name] for name in table.dtype.names[1:]])
    assert np.allclose(got, want, rtol=1e-9, atol=1e-12)
    assert np.ptp(want[:, 3]) > 0.1                # the flight rolls (p varies)


def test_open_loop_response_equals_the_loops_plant(exported: dict[str, Any]) -> None:
    """Steps and sines on both axes for 2.5 s from nonzero start angles, base at rest."""
    fmu, setup = exported["fmu"], exported["setup"]
    dt, n = setup.loop_config.dt, 2500
    t = dt * np.arange(n + 1)
    tau = torque_signal(t)
    q0 = np.array([0.1, -0.05])
    rows = simulate(fmu.path, t, tau, output_interval=dt,
                    start_values={"psi_a_start": q0[0], "theta_m_start": q0[1]})
    assert np.array_equal(rows["time"], t)
    base = np.zeros((n + 1, 12))
    ref = reference(setup, tau[:-1], base, q0)
    got = fmu_columns(rows)
    for key in ("encoder", "angle", "rate"):
        assert np.max(np.abs(got[key] - ref[key])) < ATOL, key
    # not vacuous: both axes moved by far more than an encoder count and both torque signs
    res = setup.plant.hardware.encoder.resolution
    assert np.ptp(ref["angle"], axis=0).min() > 1e3 * res
    assert np.abs(got["encoder"][0] - q0).max() <= res / 2
    # the encoder is the angle rounded to its counts (the table's 2^19 per revolution)
    assert np.max(np.abs(got["encoder"] - got["angle"])) <= res / 2 * (1 + 1e-9)
    assert np.allclose(got["encoder"] / res, np.round(got["encoder"] / res), atol=1e-6)


def test_base_motion_inputs_with_derivatives_equal_the_loops_base_interpolation(
        exported: dict[str, Any]) -> None:
    """The scenario's flight over 1 s as inputs with their slope over each step: the FMU
    moves the base linearly over the step, as the loop does between its samples."""
    fmu, setup = exported["fmu"], exported["setup"]
    dt, n = setup.loop_config.dt, 1000
    base = setup.base_stream.window(0, n + 1)
    tau = torque_signal(dt * np.arange(n + 1))[:-1]
    slave, vr = started(fmu.path)
    base_vr = [vr[name] for name in vr if name.startswith("base_")]
    out_vr = [vr[name] for name in OUTPUTS]
    rows = [slave.getReal(out_vr)]
    for k in range(n):
        slave.setReal([vr["tau_az"], vr["tau_el"]], list(tau[k]))
        slave.setReal(base_vr, list(base[k]))
        slave.setRealInputDerivatives(base_vr, [1] * 12, list((base[k + 1] - base[k]) / dt))
        slave.doStep(currentCommunicationPoint=k * dt, communicationStepSize=dt)
        rows.append(slave.getReal(out_vr))
    slave.terminate()
    slave.freeInstance()
    got = np.array(rows)
    ref = reference(setup, tau, base)
    assert np.max(np.abs(got[:, 2:4] - ref["angle"])) < ATOL
    assert np.max(np.abs(got[:, 4:6] - ref["rate"])) < ATOL
    assert np.max(np.abs(got[:, 0:2] - ref["encoder"])) < ATOL
    # the flight matters: the same torques with the base held differ by far more
    held = reference(setup, tau, np.tile(base[0], (n + 1, 1)))
    assert np.max(np.abs(held["rate"] - ref["rate"])) > 1e3 * ATOL


def test_end_stop_in_the_fmu(exported: dict[str, Any]) -> None:
    """A constant 0.3 N m drives the azimuth into its +45 deg stop (50 N m/rad), base at rest:
    it comes to rest where the stop's spring holds motor and joint-disturbance torque, and
    equals the loop's plant throughout."""
    fmu, setup = exported["fmu"], exported["setup"]
    dt, n = setup.loop_config.dt, 1500
    t = dt * np.arange(n + 1)
    tau = np.column_stack([np.full(t.size, 0.3), np.zeros(t.size)])
    rows = simulate(fmu.path, t, tau, output_interval=dt)
    ref = reference(setup, tau[:-1], np.zeros((n + 1, 12)))
    got = fmu_columns(rows)
    assert np.max(np.abs(got["angle"] - ref["angle"])) < ATOL
    assert np.max(np.abs(got["rate"] - ref["rate"])) < ATOL
    lim = setup.plant.params.for_limits[0]
    assert ref["contact"][-1, 0] == 1.0 and np.abs(got["rate"][-1, 0]) < 1e-6
    # at rest on the stop: k (q - lim) = tau_motor + tau_dist, the motor at its 0.3 N m
    spring = setup.plant.hardware.end_stop.stiffness * (got["angle"][-1, 0] - lim)
    held = ref["tau_motor"][-1, 0] + ref["tau_dist"][-1, 0]
    assert ref["tau_motor"][-1, 0] == pytest.approx(0.3, rel=1e-6)
    assert spring == pytest.approx(held, rel=1e-4)
    assert 0.0 < spring < 0.3                       # friction takes part of the push


def test_step_size_multiple_of_dt_substeps_and_others_are_refused(
        exported: dict[str, Any], capsys: pytest.CaptureFixture[str]) -> None:
    fmu, setup = exported["fmu"], exported["setup"]
    dt, n = setup.loop_config.dt, 400
    t = dt * np.arange(n + 1)
    tau = torque_signal(t)
    # four control steps per doStep (the input table on the 4 ms grid: no input events between)
    rows = simulate(fmu.path, t[::4], tau[::4], output_interval=4 * dt)
    # torques held over the 4 ms communication step: the loop sees every fourth value held
    held = np.repeat(tau[:-1:4], 4, axis=0)
    ref = reference(setup, held, np.zeros((n + 1, 12)))
    assert np.max(np.abs(fmu_columns(rows)["angle"] - ref["angle"][::4])) < ATOL
    slave, _ = started(fmu.path)
    for h in (1.5 * dt, 0.5 * dt, 0.0, -dt):
        with pytest.raises(Exception, match="fmi2DoStep failed"):
            slave.doStep(currentCommunicationPoint=0.0, communicationStepSize=h)
        assert f"communicationStepSize = {h:.17g} s" in capsys.readouterr().out
    slave.doStep(currentCommunicationPoint=0.0, communicationStepSize=dt)  # still usable
    slave.terminate()
    slave.freeInstance()


def test_divergence_stops_the_fmu_where_the_loop_stops(
        exported: dict[str, Any], capsys: pytest.CaptureFixture[str]) -> None:
    """A base yaw acceleration of 2e4 rad/s^2 spins the azimuth joint past the loop's
    100 rad/s bound within milliseconds: the FMU refuses the step the loop stops at and keeps
    the last good state and time."""
    fmu, setup = exported["fmu"], exported["setup"]
    dt, n = setup.loop_config.dt, 50
    base = np.zeros((n + 1, 12))
    base[:, 8] = 2e4
    loop = torque_loop(setup)
    p = setup.plant.p()
    run = loop.run(loop.initial_state(np.zeros(2)), np.zeros((n + 1, 2)), base,
                   np.zeros((n, 2)), p, p, setup.plant.k_dist(), np.zeros(0), compiled=False)
    assert run.status == "diverged" and "qd (azimuth)" in run.message
    k_bad = run.n_samples                       # the first sample out of bounds
    assert 3 <= k_bad < n
    slave, vr = started(fmu.path)
    slave.setReal([vr["base_r_dot"]], [2e4])
    for k in range(k_bad - 1):
        slave.doStep(currentCommunicationPoint=k * dt, communicationStepSize=dt)
    with pytest.raises(Exception, match="fmi2DoStep failed"):
        slave.doStep(currentCommunicationPoint=(k_bad - 1) * dt, communicationStepSize=dt)
    said = capsys.readouterr().out
    assert f"diverged at t = {k_bad * dt:.17g} s: |psi_a_dot| > 100" in said
    assert slave.getRealStatus(fmpy.fmi2.fmi2LastSuccessfulTime) == pytest.approx((k_bad - 1) * dt)
    last = slave.getReal([vr["psi_a"], vr["psi_a_dot"]])
    assert np.array_equal(last, [run.signals["q"][-1, 0], run.signals["qd"][-1, 0]])
    assert abs(last[1]) < 100.0
    slave.freeInstance()


def test_exported_plants_follow_the_scenario(tmp_path: Path,
                                             exported: dict[str, Any]) -> None:
    """example1_imu has example1's plant (the IMU is the controllers'): the same FMU;
    example2's distorted plant and x2/x3 disturbance: another one, equal to its own loop."""
    imu = export_plant(load_scenario("example1_imu"), tmp_path / "imu.fmu")
    assert imu.guid == exported["fmu"].guid
    ex2 = load_scenario("example2")
    fmu2 = export_plant(ex2, tmp_path / "example2.fmu")
    assert fmu2.guid != exported["fmu"].guid and validate_fmu(str(fmu2.path)) == []
    setup2 = setup_scenario(ex2)
    dt, n = setup2.loop_config.dt, 800
    t = dt * np.arange(n + 1)
    tau = torque_signal(t)
    got = fmu_columns(simulate(fmu2.path, t, tau, output_interval=dt))
    base = np.zeros((n + 1, 12))
    ref2 = reference(setup2, tau[:-1], base)
    assert np.max(np.abs(got["angle"] - ref2["angle"])) < ATOL
    # ...and differs from example1's plant under the same inputs
    ref1 = reference(exported["setup"], tau[:-1], base)
    assert np.max(np.abs(ref1["angle"] - ref2["angle"])) > 1e3 * ATOL


def test_rk4_scheme_and_another_control_step(tmp_path: Path) -> None:
    """example1 with classical RK4 at a 0.5 ms control step: the FMU takes the loop's stable
    RK4 sub-step count and steps in 0.5 ms."""
    scenario = load_scenario("example1").with_changes(timing={"scheme": "rk4", "dt_s": 0.0005})
    fmu = export_plant(scenario, tmp_path / "rk4.fmu")
    setup = setup_scenario(scenario)
    assert (fmu.dt, fmu.scheme) == (0.0005, "rk4")
    assert fmu.n_sub == setup.plant.substeps(0.0005) and fmu.n_sub > 1
    n = 600
    t = fmu.dt * np.arange(n + 1)
    tau = torque_signal(t)
    got = fmu_columns(simulate(fmu.path, t, tau, output_interval=fmu.dt))
    ref = reference(setup, tau[:-1], np.zeros((n + 1, 12)))
    assert np.max(np.abs(got["angle"] - ref["angle"])) < ATOL
    assert np.max(np.abs(got["rate"] - ref["rate"])) < ATOL


def test_reset_returns_to_the_start(exported: dict[str, Any]) -> None:
    fmu, dt = exported["fmu"], exported["setup"].loop_config.dt
    slave, vr = started(fmu.path)
    outputs = [vr[name] for name in OUTPUTS]

    def twenty_steps() -> list[float]:
        slave.setReal([vr["tau_az"], vr["tau_el"]], [0.05, -0.03])
        for k in range(20):
            slave.doStep(currentCommunicationPoint=k * dt, communicationStepSize=dt)
        return slave.getReal(outputs)

    first = twenty_steps()
    slave.reset()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    assert slave.getReal(outputs) == [0.0] * 6 and slave.getReal([vr["tau_az"]]) == [0.0]
    slave.exitInitializationMode()
    assert twenty_steps() == first and abs(first[4]) > 1e-3
    slave.terminate()
    slave.freeInstance()


def test_cli_export_plant(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sub" / "plant.fmu"
    assert main(["export-plant", "example1", "--out", str(out)]) == 0
    assert validate_fmu(str(out)) == []
    assert "FMI 2.0 co-simulation" in capsys.readouterr().out
    assert main(["export-plant", "example1", "--out", str(tmp_path / "plant.zip")]) == 2
    assert "--out" in capsys.readouterr().err and not (tmp_path / "plant.zip").exists()
