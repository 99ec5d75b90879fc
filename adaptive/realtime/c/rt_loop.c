/* The real-time controller loop: the exported controller step (gimbal_ctrl.h) once per tick.
 *
 * Tick k: sleep until t0 + k dt (clock_nanosleep, TIMER_ABSTIME on CLOCK_MONOTONIC), wait
 * for sample k (futex or spin), step the controller on it, publish the command (tagged k;
 * the hardware applies it at tick k + delay, the discrete mode's computation delay). A
 * command published after t0 + (k + 1) dt missed its deadline. Woken late with newer
 * samples waiting, the loop takes the newest and counts the skipped ones as missed (policy
 * "newest sample"; the hardware holds its last torque meanwhile). No sample k within
 * HW_TIMEOUT ticks of waking for it (default 2): the hardware is lost; a zero-torque command
 * flagged SAFE is published and the loop stops (the fault is latched: the controller's
 * state is stale once samples were missed, so it does not resume by itself). Lockstep mode: no sleeping, each sample waited for (at most one second).
 *
 * usage: rt_loop SHM N LOCKSTEP WAIT CPU PRIORITY HW_TIMEOUT LIVE_REF INPUTS LOG
 * INPUTS: float64 init[GIMBAL_N_IN] (the inputs gimbal_ctrl_init starts from), ref[N][2].
 * LIVE_REF 1: the reference is the newest in the shared reference slot instead of ref[k];
 * the loop starts once the reference source has written its first.
 * LOG columns: see CTRL_COLUMNS. Prints one JSON line at the end. */
#define _GNU_SOURCE
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "gimbal_ctrl.h"
#include "gimbal_hw.h"
#include "rt_log.h"
#include "rt_params.h"

/* tick of the sample used, wake lateness, exchange latency, step time, command time after
 * its deadline (> 0: missed), count of the parameter vector in effect (0: the export's),
 * then the inputs and the outputs of the step */
#define CTRL_FIXED 6
#define CTRL_COLUMNS (CTRL_FIXED + GIMBAL_N_IN + GIMBAL_N_OUT)

int main(int argc, char **argv)
{
    static gimbal_ctrl_state state;
    static gimbal_ctrl_params params;
    static double p_shared[GIMBAL_N_PARAMS];
    static gimbal_real p_new[GIMBAL_N_PARAMS];
    char p_name[256];
    rt_params_shm *pshm;
    long p_updates = 0;
    int64_t p_count = 0, got;
    gimbal_real in[GIMBAL_N_IN], out[GIMBAL_N_OUT];
    double init[GIMBAL_N_IN], *ref;
    char rt[256];
    const char *status = "ok";
    long n, k, rows = 0, misses = 0, skipped = 0, hw_lost = -1;
    int lockstep, hw_timeout, live_ref, i;
    gimbal_hw_wait how;
    gimbal_hw_shm *shm;
    rt_log log;
    FILE *f;
    int64_t t0, dt_ns, silent_ns = -1;

    if (argc != 11) {
        fprintf(stderr, "usage: rt_loop SHM N LOCKSTEP WAIT CPU PRIORITY HW_TIMEOUT LIVE_REF "
                        "INPUTS LOG\n");
        return 2;
    }
    n = atol(argv[2]);
    lockstep = atoi(argv[3]);
    how = (gimbal_hw_wait)atoi(argv[4]);
    hw_timeout = atoi(argv[7]);
    live_ref = atoi(argv[8]);
    ref = malloc((size_t)n * 2 * sizeof(double));
    f = fopen(argv[9], "rb");
    if (ref == NULL || f == NULL || fread(init, sizeof(double), GIMBAL_N_IN, f) != GIMBAL_N_IN
        || fread(ref, sizeof(double), (size_t)n * 2, f) != (size_t)n * 2) {
        fprintf(stderr, "rt_loop: cannot read the inputs %s\n", argv[9]);
        return 2;
    }
    fclose(f);
    if (rt_log_open(&log, argv[10], n, CTRL_COLUMNS) != 0) {
        fprintf(stderr, "rt_loop: cannot create %s: %s\n", argv[10], strerror(errno));
        return 2;
    }
    for (k = 0; (shm = gimbal_hw_open(argv[1])) == NULL; ++k) {
        if (k > 10000) {
            fprintf(stderr, "rt_loop: no hardware at %s: %s\n", argv[1], strerror(errno));
            return 3;
        }
        gimbal_hw_sleep_until(gimbal_hw_now_ns() + 1000000);
    }
    dt_ns = shm->dt_ns;
    snprintf(p_name, sizeof p_name, "%s_params", argv[1]);
    pshm = rt_params_create(p_name, GIMBAL_N_PARAMS);
    if (pshm == NULL) {
        fprintf(stderr, "rt_loop: shm_open %s: %s\n", p_name, strerror(errno));
        return 2;
    }
    gimbal_ctrl_params_default(&params);
    for (i = 0; i < GIMBAL_N_IN; ++i)
        in[i] = (gimbal_real)init[i];
    gimbal_ctrl_init(&state, &params, (const gimbal_ctrl_inputs *)in);
    for (k = 0; live_ref; ++k) {            /* the reference source writes its first */
        gimbal_hw_reference r;
        gimbal_hw_read_reference(shm, &r);
        if (r.count > 0)
            break;
        if (k > 10000) {
            fprintf(stderr, "rt_loop: no reference source wrote a reference within 10 s\n");
            return 3;
        }
        gimbal_hw_sleep_until(gimbal_hw_now_ns() + 1000000);
    }
    gimbal_hw_realtime(atoi(argv[5]), atoi(argv[6]), rt, sizeof rt);
    atomic_store(&shm->controller_ready, 1);
    while ((t0 = atomic_load(&shm->t0_ns)) == 0)
        gimbal_hw_sleep_until(gimbal_hw_now_ns() + 100000);

    for (k = 0; k < n; ++k) {
        gimbal_hw_sample s;
        gimbal_hw_command c;
        double *row;
        int64_t due = t0 + k * dt_ns, wake, seen, done, deadline;
        if (!lockstep)
            gimbal_hw_sleep_until(due);
        wake = gimbal_hw_now_ns();
        deadline = wake + (lockstep ? 1000000000LL : hw_timeout * dt_ns);
        if (gimbal_hw_wait_sample(shm, k, deadline, how, &s) != 0) {
            hw_lost = k;                       /* the safe state: zero torque, flagged */
            silent_ns = gimbal_hw_now_ns() - s.t_ns;   /* since the last sample written */
            memset(&c, 0, sizeof c);
            c.tick = k;
            c.t_ns = gimbal_hw_now_ns();
            c.flags = GIMBAL_HW_CMD_SAFE;
            gimbal_hw_publish_command(shm, &c);
            status = "hardware lost";
            break;
        }
        seen = gimbal_hw_now_ns();
        if (s.tick >= n)
            break;
        if (s.tick > k) {                      /* woken late: the newest sample */
            skipped += s.tick - k;
            misses += s.tick - k;
            k = s.tick;
            due = t0 + k * dt_ns;
        }
        in[0] = (gimbal_real)s.enc[0];
        in[1] = (gimbal_real)s.enc[1];
        if (live_ref) {
            gimbal_hw_reference r;
            gimbal_hw_read_reference(shm, &r);
            in[2] = (gimbal_real)r.ref[0];
            in[3] = (gimbal_real)r.ref[1];
        } else {
            in[2] = (gimbal_real)ref[2 * k];
            in[3] = (gimbal_real)ref[2 * k + 1];
        }
        for (i = 4; i < GIMBAL_N_IN; ++i)
            in[i] = (gimbal_real)s.imu[i - 4];
        if ((got = rt_params_take(pshm, p_count, p_shared)) > 0) {   /* tick boundary */
            for (i = 0; i < GIMBAL_N_PARAMS; ++i)
                p_new[i] = (gimbal_real)p_shared[i];
            if (gimbal_ctrl_set_params(&params, p_new, GIMBAL_N_PARAMS) == 0) {
                p_count = got;
                ++p_updates;
            }
        }
        gimbal_ctrl_step(&state, &params, (const gimbal_ctrl_inputs *)in,
                         (gimbal_ctrl_outputs *)out);
        c.tick = k;
        c.tau[0] = out[0];
        c.tau[1] = out[1];
        c.flags = 0;
        c.t_ns = gimbal_hw_now_ns();
        gimbal_hw_publish_command(shm, &c);
        done = c.t_ns;
        if (!lockstep && done > due + dt_ns)
            ++misses;
        row = rt_log_row(&log, rows);
        row[0] = (double)k;
        row[1] = (double)(wake - due);
        row[2] = (double)(seen - s.t_ns);
        row[3] = (double)(done - seen);
        row[4] = lockstep ? 0.0 : (double)(done - (due + dt_ns));   /* lockstep: no deadline */
        row[5] = (double)p_count;
        for (i = 0; i < GIMBAL_N_IN; ++i)
            row[CTRL_FIXED + i] = in[i];
        for (i = 0; i < GIMBAL_N_OUT; ++i)
            row[CTRL_FIXED + GIMBAL_N_IN + i] = out[i];
        rt_log_commit(&log, rows);
        ++rows;
    }
    printf("{\"side\": \"controller\", \"status\": \"%s\", \"steps\": %ld, "
           "\"deadline_misses\": %ld, \"skipped_samples\": %ld, \"hardware_lost_tick\": %ld, "
           "\"hardware_silent_us\": %.1f, \"params_updates\": %ld, \"params_count\": %lld, "
           "%s}\n", status, rows, misses, skipped, hw_lost,
           silent_ns < 0 ? -1.0 : silent_ns / 1e3, p_updates, (long long)p_count, rt);
    fflush(stdout);
    return 0;
}
