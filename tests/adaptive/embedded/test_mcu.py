"""MCU measurement: the emulated Cortex-M4F runs a contract-following export as the host does,
counts the instructions and cycles a hand-derived program takes, and sizes flash and RAM as the
ELF's section headers say.

The export under test is a fixture of the ``gimbal_ctrl.h`` contract: a CasADi single-precision
step of an ESO with fal (sqrt, if_else) and a 6-20-20-2 ReLU MLP, wrapped in the contract's
API, with a recording of seeded inputs.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import json
import re
import struct
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from adaptive.embedded import mcu_sources
from adaptive.embedded.mcu import measure_mcu, memory_footprint, profile_mcu
from adaptive.embedded.mcu_build import cross_compile, toolchain_missing

MISSING = toolchain_missing()
needs_toolchain = pytest.mark.skipif(MISSING is not None, reason=MISSING or "")

N_STATE, N_IN, N_OUT = 6, 4, 3
LAYERS = (6, 20, 20, 2)
N_WEIGHTS = sum((a + 1) * b for a, b in zip(LAYERS[:-1], LAYERS[1:], strict=True))
N_PARAMS = N_WEIGHTS + 4  # + beta1, beta2, beta3, b0
DT = 1e-3


def fixture_step() -> ca.Function:
    """(x[6], p[N_PARAMS], in[4]) -> (x_next[6], out[2]): two-axis ESO with fal (sqrt, pow),
    a sin/cos term and a ReLU MLP."""
    x, p, u_in = ca.SX.sym("x", N_STATE), ca.SX.sym("p", N_PARAMS), ca.SX.sym("in", N_IN)
    beta1, beta2, beta3, b0 = (p[N_WEIGHTS + i] for i in range(4))
    delta = 0.01
    errors, x_next, features = [], [], []
    for axis in range(2):
        z1, z2, z3 = x[3 * axis], x[3 * axis + 1], x[3 * axis + 2]
        e = z1 - u_in[axis]
        fal = ca.if_else(ca.fabs(e) > delta, ca.sqrt(ca.fabs(e)) * ca.sign(e),
                         e / np.sqrt(delta))
        fal3 = ca.if_else(ca.fabs(e) > delta, ca.power(ca.fabs(e), 0.25) * ca.sign(e),
                          e / delta**0.75)
        gravity = 0.1 * ca.sin(u_in[axis]) * ca.cos(u_in[1 - axis])
        x_next += [z1 + DT * (z2 - beta1 * e), z2 + DT * (z3 - beta2 * fal + gravity),
                   z3 - DT * beta3 * fal3]
        errors.append(u_in[2 + axis] - z1)
        features += [e, z2]
    features += errors
    h, k = ca.vertcat(*features), 0
    for a, b in zip(LAYERS[:-1], LAYERS[1:], strict=True):
        w = ca.reshape(p[k:k + a * b], b, a)
        h = w @ h + p[k + a * b:k + a * b + b]
        k += (a + 1) * b
        if b != LAYERS[-1]:
            h = ca.fmax(0, h)
    out = [(40.0 * errors[i] - 9.0 * x[3 * i + 1] - x[3 * i + 2]) / b0 + h[i] for i in range(2)]
    # A diagnostic output of libm alone: a 1-ulp difference of sinf, cosf or powf shows in it
    # (sin and cos of one angle: gcc fuses them into glibc's sincosf unless told not to).
    angle = 50 * u_in[0]
    out.append(ca.sin(angle) * ca.cos(angle) + ca.power(ca.fabs(u_in[1]), 0.75))
    return ca.Function("fixture_step", [x, p, u_in], [ca.vertcat(*x_next), ca.vertcat(*out)])


HEADER = """\
#ifndef GIMBAL_CTRL_H
#define GIMBAL_CTRL_H
typedef {real} gimbal_real;
#define GIMBAL_N_STATE {n_state}
#define GIMBAL_N_PARAMS {n_params}
#define GIMBAL_N_IN {n_in}
#define GIMBAL_N_OUT {n_out}
typedef struct {{ gimbal_real x[GIMBAL_N_STATE]; }} gimbal_ctrl_state;
typedef struct {{ gimbal_real p[2][GIMBAL_N_PARAMS]; volatile int active; }} gimbal_ctrl_params;
typedef struct {{ gimbal_real psi_meas, theta_meas, psi_ref, theta_ref; }} gimbal_ctrl_inputs;
typedef struct {{ gimbal_real u_psi, u_theta, libm_check; }} gimbal_ctrl_outputs;
_Static_assert(sizeof(gimbal_ctrl_inputs) == GIMBAL_N_IN * sizeof(gimbal_real), "flat inputs");
_Static_assert(sizeof(gimbal_ctrl_outputs) == GIMBAL_N_OUT * sizeof(gimbal_real), "flat outputs");
void gimbal_ctrl_params_default(gimbal_ctrl_params *params);
void gimbal_ctrl_init(gimbal_ctrl_state *state, const gimbal_ctrl_params *params,
                      const gimbal_ctrl_inputs *first);
void gimbal_ctrl_step(gimbal_ctrl_state *state, gimbal_ctrl_params *params,
                      const gimbal_ctrl_inputs *in, gimbal_ctrl_outputs *out);
int gimbal_ctrl_set_params(gimbal_ctrl_params *params, const gimbal_real *p, int n);
#endif
"""

WRAPPER = """\
#include <string.h>
#include "gimbal_ctrl.h"
int fixture_step(const gimbal_real **arg, gimbal_real **res, long long *iw, gimbal_real *w,
                 int mem);
static const gimbal_real default_p[GIMBAL_N_PARAMS] = {{{table}}};

void gimbal_ctrl_params_default(gimbal_ctrl_params *params) {{
  memcpy(params->p[0], default_p, sizeof default_p);
  memcpy(params->p[1], default_p, sizeof default_p);
  params->active = 0;
}}

void gimbal_ctrl_init(gimbal_ctrl_state *state, const gimbal_ctrl_params *params,
                      const gimbal_ctrl_inputs *first) {{
  int i;
  (void)params;
  for (i = 0; i < GIMBAL_N_STATE; ++i) state->x[i] = 0;
  state->x[0] = first->psi_meas;
  state->x[3] = first->theta_meas;
}}

void gimbal_ctrl_step(gimbal_ctrl_state *state, gimbal_ctrl_params *params,
                      const gimbal_ctrl_inputs *in, gimbal_ctrl_outputs *out) {{
  gimbal_real next[GIMBAL_N_STATE], w[{sz_w}];
  const gimbal_real *arg[{sz_arg}] = {{state->x, params->p[params->active], &in->psi_meas}};
  gimbal_real *res[{sz_res}] = {{next, &out->u_psi}};
  fixture_step(arg, res, 0, w, 0);
  memcpy(state->x, next, sizeof next);
}}

int gimbal_ctrl_set_params(gimbal_ctrl_params *params, const gimbal_real *p, int n) {{
  int inactive = 1 - params->active;
  if (n != GIMBAL_N_PARAMS) return -1;
  memcpy(params->p[inactive], p, sizeof params->p[inactive]);
  params->active = inactive;
  return 0;
}}
"""


def write_fixture_export(folder: Path, real: str, n_samples: int) -> np.ndarray:
    """A contract-following export in ``folder``; returns the recording [n, N_IN + N_OUT]."""
    folder.mkdir(parents=True)
    step = fixture_step()
    gen = ca.CodeGenerator("fixture_step.c", {"casadi_real": real, "with_header": False})
    gen.add(step)
    gen.generate(str(folder) + "/")
    # As the export does: single-precision libm names (CasADi writes the double ones).
    code = folder / "fixture_step.c"
    code.write_text(re.sub(r"\b(sqrt|sin|cos|pow|fabs|fmax|fmin)\(", r"\1f(", code.read_text()))
    rng = np.random.default_rng(20261220)
    params = np.concatenate([rng.normal(0.0, 0.3, N_WEIGHTS), [300.0, 3e4, 1e6, 50.0]])
    (folder / "gimbal_ctrl.h").write_text(HEADER.format(
        real=real, n_state=N_STATE, n_params=N_PARAMS, n_in=N_IN, n_out=N_OUT))
    table = ", ".join(f"{v:.9g}" for v in params.astype(np.float32))
    (folder / "gimbal_ctrl.c").write_text(WRAPPER.format(
        table=table, sz_w=max(step.sz_w(), 1), sz_arg=step.sz_arg(), sz_res=step.sz_res()))
    (folder / "main.c").write_text("#error main.c is not part of the library\n")

    t = np.arange(n_samples) * DT
    inputs = np.column_stack([0.02 * np.sin(9 * t), 0.01 * np.cos(5 * t),
                              np.full_like(t, 0.005), -0.004 + 0.003 * np.sin(3 * t)])
    inputs[:, :2] += rng.normal(0.0, 2e-3, (n_samples, 2))  # noise across fal's delta
    init_inputs = [0.05, -0.03, 0.0, 0.0]  # the state starts away from the first sample's
    x = np.zeros(N_STATE)
    x[0], x[3] = init_inputs[0], init_inputs[1]
    outputs = np.empty((n_samples, N_OUT))
    for k, row in enumerate(inputs):
        x_next, out = step(x, params.astype(np.float32), row)
        x, outputs[k] = np.asarray(x_next).ravel(), np.asarray(out).ravel()
    recording = np.column_stack([inputs, outputs])
    recording.astype("<f8").tofile(folder / "recording.bin")
    (folder / "recording.json").write_text(json.dumps({
        "columns": ["psi_meas", "theta_meas", "psi_ref", "theta_ref", "u_psi", "u_theta",
                    "libm_check"],
        "n_samples": n_samples, "dt_s": DT, "init_inputs": init_inputs}))
    return recording


@pytest.fixture(scope="module")
def fixture_export(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray]:
    folder = tmp_path_factory.mktemp("mcu") / "export"
    return folder, write_fixture_export(folder, "float", n_samples=120)


@needs_toolchain
def test_emulated_steps_equal_the_host_build_and_follow_the_recording(fixture_export, tmp_path):
    folder, recording = fixture_export
    profile = profile_mcu(folder, build_dir=tmp_path)
    assert profile.outputs_equal_host and profile.max_abs_diff_host == 0.0
    # The driver really runs the step: float32 outputs follow the float64 simulation's.
    np.testing.assert_allclose(profile.outputs, recording[:, N_IN:], rtol=2e-3, atol=2e-3)
    assert np.ptp(recording[:, N_IN]) > 0.5  # outputs that move, not a constant both agree on
    # A 6-20-20-2 MLP takes at least its 6*20+20*20+20*2 products and as many loads of weights.
    assert profile.worst_step_classes["fp_alu"] + profile.worst_step_classes.get("fp_mac", 0) \
        >= 560
    assert profile.worst_step_classes["fp_div_sqrt"] >= 2  # the two fal square roots
    assert profile.unclassified == ()
    # Single precision runs on the FPU: no soft-float double helper in the step.
    assert not [f for f in profile.worst_step_functions if f.startswith("__aeabi_d")]
    assert {"sinf", "cosf", "powf", "fixture_step"} <= set(profile.worst_step_functions)
    assert profile.cycles_zero_wait.min() >= profile.instructions.min()
    assert np.all(profile.cycles_flash >= profile.cycles_zero_wait)
    # Flash holds the default parameter table once, RAM its two buffers and the driver's I/O.
    assert profile.sections[".rodata"] >= 4 * N_PARAMS
    assert profile.sections[".bss"] >= 2 * 4 * N_PARAMS + 4 * (N_STATE + N_IN + N_OUT)
    assert 0 < profile.stack_bytes < mcu_sources.STACK_RESERVE


@needs_toolchain
def test_measure_mcu_reports_the_contract_keys(fixture_export, tmp_path):
    folder, _ = fixture_export
    report = measure_mcu(folder, n_steps=10, build_dir=tmp_path)
    assert {"instructions_per_step", "cycles_per_step_estimate", "flash_bytes", "ram_bytes",
            "outputs_equal_host", "method"} <= set(report)
    assert set(report["instructions_per_step"]) == {"median", "max"}
    assert report["instructions_per_step"]["median"] <= report["instructions_per_step"]["max"]
    assert report["period_fraction_max"] == pytest.approx(
        report["cycles_per_step_estimate"]["max"] / 168e3)
    json.dumps(report)  # goes into report.json as it is


@needs_toolchain
def test_a_double_precision_export_is_refused(tmp_path):
    folder = tmp_path / "double"
    write_fixture_export(folder, "double", n_samples=3)
    with pytest.raises(ValueError, match=r"gimbal_real is 8 bytes.*--precision single"):
        measure_mcu(folder, build_dir=tmp_path / "build")


def test_n_steps_out_of_range_is_refused(fixture_export, monkeypatch):
    folder, _ = fixture_export
    monkeypatch.setattr("adaptive.embedded.mcu.toolchain_missing", lambda: None)
    with pytest.raises(ValueError, match=r"n_steps = 121: need 1 <= n_steps <= 120"):
        measure_mcu(folder, n_steps=121)


def test_a_missing_toolchain_names_the_packages_and_the_install(monkeypatch, fixture_export):
    import importlib.util

    real_find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name: None if name in ("ziglang", "unicorn") else
                        real_find_spec(name))
    reason = toolchain_missing()
    assert reason is not None and "ziglang, unicorn" in reason and '-e ".[test]"' in reason
    with pytest.raises(RuntimeError, match=r"missing Python packages ziglang, unicorn \(pip install"):
        measure_mcu(fixture_export[0])


LOOP_S = """\
    .syntax unified
    .thumb
    .text
    .global loop_adds
    .type loop_adds, %function
    .thumb_func
loop_adds:                  @ r0 = n >= 1 iterations; returns n, s0 += n * s1
    movs r1, #0
1:  adds r1, r1, #1
    vadd.f32 s0, s0, s1
    subs r0, r0, #1
    bne 1b
    mov r0, r1
    bx lr
    .global sum_table
    .type sum_table, %function
    .thumb_func
sum_table:                  @ three data reads from flash: a literal and two table words
    ldr r1, =table
    ldr r0, [r1]
    ldr r2, [r1, #4]
    add r0, r0, r2
    bx lr
    .global select
    .type select, %function
    .thumb_func
select:                     @ r0 == 0 ? 1 : 2 in an IT block
    cmp r0, #0
    ite eq
    moveq r1, #1
    movne r1, #2
    mov r0, r1
    bx lr
    .section .rodata
table:
    .word 40, 2
"""


@pytest.fixture(scope="module")
def loop_elf(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("loop")
    (folder / "loop.s").write_text(LOOP_S)
    return cross_compile([folder / "loop.s"], folder / "loop.elf", entry="loop_adds")


@needs_toolchain
@pytest.mark.parametrize("n", [1, 2, 7, 100])
def test_instruction_and_cycle_counts_of_a_hand_counted_loop(loop_elf, n):
    from adaptive.embedded.mcu_emulator import Cortexm4Emulator

    # From the disassembly: movs; n x (adds, vadd.f32, subs, bne); mov; bx lr.
    # Cycles: 1 + 4 n + 2 (n - 1) taken bne + 2 + 2 (bx lr taken) = 6 n + 3.
    # Flash, no ART hits (blocks: entry 12 bytes/5 cycles, loop 10/4, exit 4/2): the entry
    # block ends taken (max(7, 4.5) + 5) when n > 1, else falls through (max(5, 4.5)); each
    # further taken loop max(6, 3.75) + 5, the last loop falls through (max(4, 3.75)), the exit
    # returns (max(4, 1.5) + 5).
    emulator = Cortexm4Emulator(loop_elf)
    result, cost = emulator.call("loop_adds", (n,))
    assert result == n
    assert cost.instructions == 4 * n + 3
    assert cost.core_cycles == 6 * n + 3
    assert cost.classes == {"alu": 2 * n + 2, "fp_alu": n, "branch": n + 1}
    expected_flash = 5 + 9 if n == 1 else 12 + 11 * (n - 2) + 4 + 9
    assert cost.flash_cycles == pytest.approx(expected_flash)
    assert cost.flash_reads == 0
    assert cost.functions == {"loop_adds": 4 * n + 3}


@needs_toolchain
def test_data_reads_from_flash_are_counted(loop_elf):
    from adaptive.embedded.mcu_emulator import Cortexm4Emulator

    result, cost = Cortexm4Emulator(loop_elf).call("sum_table")
    assert result == 42
    assert cost.flash_reads == 3
    # 5 instructions of 2 bytes: ldr x3 (2 cycles each), add 1, bx 1 + 2 taken; flash:
    # max(10, 6 * 10 / 16) + 5 for the return + 3 reads x 5 wait states.
    assert cost.instructions == 5
    assert cost.core_cycles == 3 * 2 + 1 + 1 + 2
    assert cost.flash_cycles == pytest.approx(10 + 5 + 15)


@needs_toolchain
@pytest.mark.parametrize("argument, result", [(0, 1), (5, 2)])
def test_an_it_block_counts_the_instruction_whose_condition_fails(loop_elf, argument, result):
    from adaptive.embedded.mcu_emulator import Cortexm4Emulator

    # cmp, ite, moveq, movne, mov, bx: 6 either way (the failed one issues as a NOP, 1 cycle);
    # cycles 6 + 2 for the taken return.
    value, cost = Cortexm4Emulator(loop_elf).call("select", (argument,))
    assert value == result
    assert cost.instructions == 6 and cost.core_cycles == 8


SIZES_C = """\
const float table[100] = {1.0f};
int initialised[10] = {1, 2, 3, 4, 5, 6, 7, 8, 9, 10};
float buffer[50];
float use(int i) { buffer[i] = table[i] * (float)initialised[i]; return buffer[i]; }
"""


def section_headers(elf: Path) -> list[tuple[str, int, int, int]]:
    """(name, type, flags, size) of each section: an ELF32 little-endian reader of its own."""
    data = elf.read_bytes()
    assert data[:4] == b"\x7fELF" and data[4] == 1 and data[5] == 1
    shoff, = struct.unpack_from("<I", data, 0x20)
    shentsize, shnum, shstrndx = struct.unpack_from("<HHH", data, 0x2E)
    rows = [struct.unpack_from("<IIIIIIIIII", data, shoff + i * shentsize) for i in range(shnum)]
    names = rows[shstrndx][4]
    return [(data[names + r[0]:data.index(b"\0", names + r[0])].decode(), r[1], r[2], r[5])
            for r in rows]


@needs_toolchain
def test_flash_and_ram_match_the_section_headers(tmp_path):
    (tmp_path / "sizes.c").write_text(SIZES_C)
    elf = cross_compile([tmp_path / "sizes.c"], tmp_path / "sizes.elf", entry="use")
    flash, static_ram, sections = memory_footprint(elf)
    by_name = {name: (kind, flags, size) for name, kind, flags, size in section_headers(elf)}
    # Closed forms: the three arrays are the only data; the stack is reserved, not counted.
    assert by_name[".rodata"][2] == 400 and by_name[".data"][2] == 40
    assert by_name[".bss"][2] == 200 and by_name[".stack"][2] == mcu_sources.STACK_RESERVE
    text = by_name[".text"][2]
    exidx = by_name.get(".ARM.exidx", (0, 0, 0))[2]
    assert flash == text + 400 + exidx + 40  # size's text + data for an embedded image
    assert static_ram == 40 + 200
    assert sections[".text"] == text


LIBM_C = """\
#include <math.h>
float ax[256], ay[256], r_pow[256], r_sin[256], r_cos[256];
void libm_all(int n) {
  for (int i = 0; i < n; ++i) {
    r_pow[i] = powf(ax[i], ay[i]);
    r_sin[i] = sinf(ax[i]);
    r_cos[i] = cosf(ax[i]);
  }
}
"""


def ulps(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance in float32 units in the last place (0 for two NaNs or two zeros)."""
    def ordered(v: np.ndarray) -> np.ndarray:
        i = v.astype(np.float32).view(np.int32).astype(np.int64)
        return np.where(i < 0, -(i & 0x7FFFFFFF), i)
    d = np.abs(ordered(a) - ordered(b))
    return np.where(np.isnan(a) & np.isnan(b), 0, np.where(np.isnan(a) | np.isnan(b), 2**31, d))


@needs_toolchain
def test_the_bare_metal_libm_equals_its_host_twin_and_is_within_2_ulp_of_glibc(tmp_path, rng):
    import subprocess

    from adaptive.embedded.mcu_build import COMMON_FLAGS, HOST_FLAGS
    from adaptive.embedded.mcu_emulator import Cortexm4Emulator

    (tmp_path / "mcu_libm.c").write_text(mcu_sources.MCU_LIBM_C)
    (tmp_path / "libm_all.c").write_text(LIBM_C)
    elf = cross_compile([tmp_path / "mcu_libm.c", tmp_path / "libm_all.c"],
                        tmp_path / "libm.elf", entry="libm_all")
    subprocess.run(["gcc", *COMMON_FLAGS, *HOST_FLAGS, "-shared", "-fPIC", "mcu_libm.c", "-o", "twin.so",
                    "-lm"], cwd=tmp_path, check=True)
    inf, nan = np.inf, np.nan
    special = [(0.0, -1.0), (-0.0, -3.0), (-0.0, 3.0), (-0.0, 2.0), (-0.0, -0.5), (inf, -2.0),
               (-inf, 3.0), (-inf, -3.0), (-inf, 0.5), (-1.0, inf), (-2.0, inf), (-0.5, inf),
               (0.5, -inf), (-2.0, 3.0), (-2.0, 0.5), (nan, 0.0), (1.0, nan), (nan, 2.0),
               (2.0, 0.5), (1e-30, 0.25), (1e-42, 0.5), (3.0, 200.0), (0.1, 300.0)]
    x = np.concatenate([[a for a, _ in special], 10 ** rng.uniform(-7, 1, 110),
                        rng.uniform(-10, 10, 100), rng.uniform(-2e4, 2e4, 23)]).astype(np.float32)
    y = np.concatenate([[b for _, b in special], rng.choice([0.25, 0.5, 0.75, 1.5], 110),
                        rng.integers(-5, 6, 123)]).astype(np.float32)
    emulator = Cortexm4Emulator(elf)
    emulator.write("ax", x.tobytes())
    emulator.write("ay", y.tobytes())
    emulator.call("libm_all", (len(x),))
    glibc = ctypes.CDLL(ctypes.util.find_library("m"))
    twin = ctypes.CDLL(str(tmp_path / "twin.so"))
    for name, n_args in (("powf", 2), ("sinf", 1), ("cosf", 1)):
        got = np.frombuffer(emulator.read(f"r_{name[:3]}", 4 * len(x)), dtype=np.float32)
        results = []
        for lib in (twin, glibc):
            fn = getattr(lib, name)
            fn.restype, fn.argtypes = ctypes.c_float, (ctypes.c_float,) * n_args
            args = zip(x, y, strict=True) if n_args == 2 else ((a,) for a in x)
            results.append(np.array([fn(*a) for a in args], dtype=np.float32))
        host, reference = results
        assert np.all(ulps(got, host) == 0), name  # the host twin computes the same bits
        error = ulps(got, reference)
        if name == "powf":
            # fal's exponents to 1 ulp; integer ones up to 5 carry log2's error times |y|.
            fal = np.abs(y) <= 1.5
            assert error[fal].max() <= 1 and error.max() <= 3
            k = len(special)  # C99 Annex F's special cases exactly, signed zeros included
            assert np.all(error[:k] == 0)
            number = ~np.isnan(reference[:k])
            assert np.array_equal(np.signbit(got[:k][number]), np.signbit(reference[:k][number]))
        else:
            assert error.max() <= 2, (name, x[error > 2])



DEEP_C = """\
int deep(int n) {
  volatile char buffer[1000];
  for (int i = 0; i < 1000; ++i) buffer[i] = (char)i;
  return buffer[n];
}
"""


@needs_toolchain
def test_the_stack_peak_covers_a_known_local_array(tmp_path):
    from adaptive.embedded.mcu_emulator import Cortexm4Emulator

    (tmp_path / "deep.c").write_text(DEEP_C)
    emulator = Cortexm4Emulator(cross_compile([tmp_path / "deep.c"], tmp_path / "deep.elf",
                                              entry="deep"))
    result, _ = emulator.call("deep", (999,))
    assert result == 999 % 256  # char is unsigned in the AAPCS
    # The array, plus at most the alignment and a few saved registers.
    assert 1000 <= emulator.stack_peak() <= 1000 + 32


@pytest.mark.parametrize("meta, message", [
    ({"n_samples": 120}, r"recording.json: needs the fields 'n_samples' and 'dt_s'"),
    ({"n_samples": 0, "dt_s": 1e-3}, r"n_samples = 0 and dt_s = 0.001; need >= 1 and > 0"),
    ({"n_samples": 11, "dt_s": 1e-3}, r"recording.bin: 840 float64 values are not n_samples = 11"),
    pytest.param({"n_samples": 7, "dt_s": 1e-3},
                 r"recording.bin: 120 columns, not GIMBAL_N_IN \+ GIMBAL_N_OUT = 7",
                 marks=needs_toolchain),
])
def test_a_recording_that_does_not_match_is_refused(fixture_export, tmp_path, monkeypatch, meta,
                                                     message):
    import shutil

    folder = tmp_path / "export"
    shutil.copytree(fixture_export[0], folder)
    (folder / "recording.json").write_text(json.dumps(meta))
    monkeypatch.setattr("adaptive.embedded.mcu.toolchain_missing", lambda: None)
    with pytest.raises(ValueError, match=message):
        measure_mcu(folder)
