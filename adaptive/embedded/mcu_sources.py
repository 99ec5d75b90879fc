"""C sources of the MCU measurement: linker script, C library headers, libm, driver, host main.

Written into the build folder by :mod:`adaptive.embedded.mcu_build`.
"""

__all__ = ["DRIVER_C", "HOST_MAIN_C", "LIBC_HEADERS", "LINKER_SCRIPT", "MCU_LIBM_C",
           "STACK_RESERVE"]

#: Stack reserved by the linker script [bytes]; the measurement reports the part a run uses.
STACK_RESERVE = 16 * 1024

#: Linker script; ``{roots}`` are the symbols kept, ``{stack}`` the stack reserved [bytes].
LINKER_SCRIPT = """\
/* STM32F405: 1 MB flash, 128 KB SRAM1+2. No vector table or startup code: the emulator loads
   each section at its run address and calls the driver's functions itself. */
EXTERN({roots})
MEMORY {{
  FLASH (rx) : ORIGIN = 0x08000000, LENGTH = 1024K
  RAM (rwx)  : ORIGIN = 0x20000000, LENGTH = 128K
}}
SECTIONS {{
  .text : {{ *(.text*) }} > FLASH
  .rodata : ALIGN(4) {{ *(.rodata*) }} > FLASH
  .ARM.exidx : {{ *(.ARM.exidx*) }} > FLASH
  .data : ALIGN(4) {{ *(.data*) }} > RAM AT > FLASH
  .bss (NOLOAD) : ALIGN(4) {{ *(.bss*) *(COMMON) }} > RAM
  .stack (NOLOAD) : ALIGN(8) {{
    _stack_bottom = .;
    . = . + {stack};
    _stack_top = .;
  }} > RAM
}}
"""

#: The C library headers a bare-metal controller may include (a controller needs no more).
LIBC_HEADERS = {
    "math.h": """\
#ifndef MCU_MATH_H
#define MCU_MATH_H
#define MCU_MATH_PAIR(name) float name##f(float); double name(double);
#define MCU_MATH_PAIR2(name) float name##f(float, float); double name(double, double);
MCU_MATH_PAIR(sqrt) MCU_MATH_PAIR(fabs) MCU_MATH_PAIR(floor) MCU_MATH_PAIR(ceil)
MCU_MATH_PAIR(round) MCU_MATH_PAIR(trunc) MCU_MATH_PAIR(sin) MCU_MATH_PAIR(cos)
MCU_MATH_PAIR(tan) MCU_MATH_PAIR(asin) MCU_MATH_PAIR(acos) MCU_MATH_PAIR(atan)
MCU_MATH_PAIR(sinh) MCU_MATH_PAIR(cosh) MCU_MATH_PAIR(tanh) MCU_MATH_PAIR(exp)
MCU_MATH_PAIR(exp2) MCU_MATH_PAIR(log) MCU_MATH_PAIR(log2) MCU_MATH_PAIR(log10)
MCU_MATH_PAIR2(fmin) MCU_MATH_PAIR2(fmax) MCU_MATH_PAIR2(copysign) MCU_MATH_PAIR2(fmod)
MCU_MATH_PAIR2(pow) MCU_MATH_PAIR2(atan2) MCU_MATH_PAIR2(hypot)
float fmaf(float, float, float);
#undef MCU_MATH_PAIR
#undef MCU_MATH_PAIR2
/* zig cc compiles freestanding code, which calls even sqrtf by name: the FPU's instructions. */
#define sqrtf(x) __builtin_sqrtf(x)
#define fabsf(x) __builtin_fabsf(x)
#define fabs(x) __builtin_fabs(x)
#define fmaf(x, y, z) __builtin_fmaf(x, y, z)
#define INFINITY (__builtin_inff())
#define NAN (__builtin_nanf(""))
#define HUGE_VAL (__builtin_huge_val())
#define HUGE_VALF (__builtin_huge_valf())
#define isnan(x) __builtin_isnan(x)
#define isinf(x) __builtin_isinf(x)
#define isfinite(x) __builtin_isfinite(x)
#define signbit(x) __builtin_signbit(x)
#endif
""",
    "string.h": """\
#ifndef MCU_STRING_H
#define MCU_STRING_H
#include <stddef.h>
void *memcpy(void *, const void *, size_t); void *memmove(void *, const void *, size_t);
void *memset(void *, int, size_t); int memcmp(const void *, const void *, size_t);
#endif
""",
    "assert.h": """\
#ifndef MCU_ASSERT_H
#define MCU_ASSERT_H
#define assert(e) ((void)0)
#define static_assert _Static_assert
#endif
""",
    "stdlib.h": """\
#ifndef MCU_STDLIB_H
#define MCU_STDLIB_H
#include <stddef.h>
int abs(int);
#endif
""",
}

#: sinf, cosf and powf in single precision with the FPU only, as newlib's float libm on a
#: Cortex-M4F (compiler_rt's musl versions evaluate in double: soft-float there). Linked into
#: both builds, so the host twin computes the same values. Against glibc: sinf/cosf within
#: 2 ulp, powf within 1 ulp for |y| <= 1.5 (the fal's exponents), 3 ulp for integer |y| <= 5.
MCU_LIBM_C = """\
/* sinf, cosf, powf in float: Cephes' polynomials for sinf/cosf; powf = 2^(y log2 x) with the
   rounding errors of y e and y log2(m) kept by fmaf. C99 Annex F special cases. */
#include <math.h>

/* |x| = j pi/4 + r with j even, |r| <= pi/4 (Cody-Waite in three parts: |x| < 8192; beyond,
   the reduction in double). */
static float reduce(float x, int *octant) {
  float a = fabsf(x);
  if (a >= 8192.0f) {
    double d = a;
    int j = (int)(d * 1.2732395447351628);
    j += j & 1;
    *octant = j;
    return (float)(d - j * 0.78539816339744831);
  }
  int j = (int)(a * 1.27323954473516f);
  j += j & 1;
  float y = (float)j;
  *octant = j;
  return ((a - y * 0.78515625f) - y * 2.4187564849853515625e-4f) - y * 3.77489497744594108e-8f;
}

static float sin_poly(float r) {
  float z = r * r;
  return ((-1.9515295891e-4f * z + 8.3321608736e-3f) * z - 1.6666654611e-1f) * z * r + r;
}

static float cos_poly(float r) {
  float z = r * r;
  return ((2.443315711809948e-5f * z - 1.388731625493765e-3f) * z + 4.166664568298827e-2f)
         * z * z - 0.5f * z + 1.0f;
}

float sinf(float x) {
  if (!isfinite(x)) return x - x;
  int j;
  float r = reduce(x, &j);
  float s = (j & 2) ? cos_poly(r) : sin_poly(r);
  if (j & 4) s = -s;
  return x < 0.0f ? -s : s;
}

float cosf(float x) {
  if (!isfinite(x)) return x - x;
  int j;
  float r = reduce(x, &j);
  float c = (j & 2) ? -sin_poly(r) : cos_poly(r);
  return (j & 4) ? -c : c;
}

static int is_integer(float y) {
  return isfinite(y) && (fabsf(y) >= 8388608.0f || y == (float)(int)y);
}

static int is_odd_integer(float y) {
  return is_integer(y) && fabsf(y) < 16777216.0f && ((int)y & 1);
}

/* x = 2^e m, m in [sqrt(1/2), sqrt(2)), x finite > 0: returns log2 m by atanh's series. */
static float log2_mantissa(float x, int *e) {
  union { float f; unsigned u; } v;
  int k = 0;
  v.f = x;
  if (v.u < 0x00800000u) { v.f *= 8388608.0f; k = -23; }
  k += (int)(v.u >> 23) - 127;
  v.u = (v.u & 0x007fffffu) | 0x3f800000u;
  if (v.f > 1.41421356f) { v.f *= 0.5f; k += 1; }
  *e = k;
  float t = (v.f - 1.0f) / (v.f + 1.0f), t2 = t * t;
  float s = t2 * (1.0f / 3 + t2 * (1.0f / 5 + t2 * (1.0f / 7 + t2 * (1.0f / 9))));
  return 2.88539008f * (t + t * s);
}

/* 2^f for |f| <= ~0.5 (Taylor to degree 7), times 2^n. */
static float exp2_scaled(float f, int n) {
  float r = 1.0f + f * (0.693147181f + f * (0.240226507f + f * (0.0555041087f + f * (
            9.61812911e-3f + f * (1.33335581e-3f + f * (1.54035304e-4f + f * 1.52527338e-5f))))));
  union { float f; unsigned u; } scale;
  for (; n > 127; n -= 127) r *= 1.70141183e38f;
  for (; n < -126; n += 126) r *= 1.17549435e-38f;
  scale.u = (unsigned)(n + 127) << 23;
  return r * scale.f;
}

float powf(float x, float y) {
  if (y == 0.0f || x == 1.0f || (x == -1.0f && isinf(y))) return 1.0f;
  if (isnan(x) || isnan(y)) return x + y;
  int odd = is_odd_integer(y);
  if (x == 0.0f || isinf(x)) {
    float r = (y < 0.0f) == (x == 0.0f) ? INFINITY : 0.0f;
    return odd && signbit(x) ? -r : r;
  }
  if (isinf(y)) return (fabsf(x) < 1.0f) == (y > 0.0f) ? 0.0f : INFINITY;
  if (x < 0.0f && !is_integer(y)) return NAN;
  int e;
  float lm = log2_mantissa(fabsf(x), &e);
  float p = y * (float)e, q = y * lm, v = p + q;
  float low = fmaf(y, (float)e, -p) + fmaf(y, lm, -q);  /* the products' rounding errors */
  float r;
  if (v > 300.0f) {
    r = INFINITY;
  } else if (v < -300.0f) {
    r = 0.0f;
  } else {
    int n = (int)v;
    if (v - (float)n > 0.5f) n += 1;
    else if (v - (float)n < -0.5f) n -= 1;
    r = exp2_scaled((p - (float)n) + (q + low), n);
  }
  return odd && x < 0.0f ? -r : r;
}
"""

DRIVER_C = """\
/* MCU measurement driver: the emulator (or host_main.c) writes mcu_in, calls mcu_init once,
   then mcu_step once per sample and reads mcu_out. */
#include "gimbal_ctrl.h"

const int mcu_sizes[3] = {GIMBAL_N_IN, GIMBAL_N_OUT, (int)sizeof(gimbal_real)};
gimbal_ctrl_inputs mcu_in;
gimbal_ctrl_outputs mcu_out;
static gimbal_ctrl_state mcu_state;
static gimbal_ctrl_params mcu_params;

void mcu_init(void) {
  gimbal_ctrl_params_default(&mcu_params);
  gimbal_ctrl_init(&mcu_state, &mcu_params, &mcu_in);
}

void mcu_step(void) { gimbal_ctrl_step(&mcu_state, &mcu_params, &mcu_in, &mcu_out); }

/* Linked so that flash counts the parameter and weight updates a trainer would call. */
int mcu_set_params(const gimbal_real *p) {
  return gimbal_ctrl_set_params(&mcu_params, p, GIMBAL_N_PARAMS);
}

int mcu_install_weights(const gimbal_real *theta, int revertible) {
#if GIMBAL_N_THETA > 0
  return gimbal_ctrl_install_weights(&mcu_params, &mcu_state, theta, GIMBAL_N_THETA,
                                     revertible);
#else
  (void)theta; (void)revertible;
  return -1;                           /* no net */
#endif
}

int mcu_restore_weights(void) {
#if GIMBAL_N_THETA > 0
  return gimbal_ctrl_restore_weights(&mcu_params);
#else
  return -1;
#endif
}
"""

HOST_MAIN_C = """\
/* Host twin of the emulator: argv[1] holds the inputs of mcu_init, then those of each step
   ([1 + n, GIMBAL_N_IN] of gimbal_real); argv[2] gets the outputs ([n, GIMBAL_N_OUT]). */
#include <stdio.h>
#include "gimbal_ctrl.h"

extern gimbal_ctrl_inputs mcu_in;
extern gimbal_ctrl_outputs mcu_out;
void mcu_init(void);
void mcu_step(void);

int main(int argc, char **argv) {
  if (argc != 3) return 2;
  FILE *in = fopen(argv[1], "rb"), *out = fopen(argv[2], "wb");
  if (!in || !out) return 2;
  if (fread(&mcu_in, sizeof mcu_in, 1, in) != 1) return 2;
  mcu_init();
  while (fread(&mcu_in, sizeof mcu_in, 1, in) == 1) {
    mcu_step();
    if (fwrite(&mcu_out, sizeof mcu_out, 1, out) != 1) return 3;
  }
  fclose(in);
  return fclose(out) != 0;
}
"""
