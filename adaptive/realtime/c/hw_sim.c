/* The hardware simulator: the project's true plant behind the hardware interface (gimbal_hw.h).
 *
 * Once per tick k (due at t0 + k dt, clock_nanosleep on CLOCK_MONOTONIC): take the newest
 * command, read the encoders of state x_k (with the scenario's noise) and the IMU, publish
 * the sample, then step the plant (Eq. 1, motors, Eq. 7, end stops: loop_step, C generated
 * by CasADi from the simulation's own step) over the tick under the torque due at k: the
 * command computed from sample k - delay. A tick whose command is missing holds the last
 * torque applied (a late sample). No fresh command for more than `timeout` ticks, seen at a
 * tick served on time: the controller is lost and the drives get zero torque for the rest
 * of the run (the safe state, latched).
 *
 * Lockstep mode (tests, replays): no sleeping; tick k waits for the command of sample
 * k - 1 (at most one second) before it is taken.
 *
 * usage: hw_sim SHM N DELAY TIMEOUT LOCKSTEP WAIT CPU PRIORITY N_NOISE INPUTS LOG
 * INPUTS: float64 base[(N+1)][12], noise[N][N_NOISE] (encoders, then the IMU's errors),
 * x0[RT_N_X]. LOG columns: see HW_COLUMNS. Prints one JSON line at the end. */
#define _GNU_SOURCE
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>

#include "gimbal_hw.h"
#include "hw_plant.h"
#include "hw_plant_constants.h"
#include "rt_log.h"

/* wake lateness, publish time, encoders (2), torque applied (2), fresh, safe, q (2), qd (2) */
#define HW_COLUMNS 12
#define RING 64

static double *read_inputs(const char *path, long n, int n_noise)
{
    long count = (n + 1) * 12 + n * n_noise + RT_N_X;
    double *v = malloc((size_t)count * sizeof(double));
    FILE *f = fopen(path, "rb");
    if (v == NULL || f == NULL || fread(v, sizeof(double), (size_t)count, f) != (size_t)count) {
        fprintf(stderr, "hw_sim: cannot read %ld values from %s\n", count, path);
        exit(2);
    }
    fclose(f);
    return v;
}

int main(int argc, char **argv)
{
    static casadi_real w[RT_SZ_W];
    static casadi_int iw[RT_SZ_IW];
    const casadi_real *arg[RT_SZ_ARG] = {0};
    casadi_real *res[RT_SZ_RES] = {0};
    double x[RT_N_X], x_next[RT_N_X], out[RT_N_STEP_OUT], zero_noise[RT_N_LOOP_NOISE] = {0};
    double ring_tau[RING][2], tau[2] = {0.0, 0.0};
    int64_t ring_tick[RING];
    char rt[256];
    const char *status = "ok";
    long n, k, late = 0, fresh_count = 0, controller_lost = -1, last_fresh = -1;
    int delay, timeout, lockstep, n_noise, bad = -1;
    gimbal_hw_wait how;
    gimbal_hw_shm *shm;
    rt_log log;
    double *inputs, *base, *noise;
    int64_t t0, dt_ns = (int64_t)llround(RT_DT * 1e9), last_seen = -1;

    if (argc != 12) {
        fprintf(stderr, "usage: hw_sim SHM N DELAY TIMEOUT LOCKSTEP WAIT CPU PRIORITY "
                        "N_NOISE INPUTS LOG\n");
        return 2;
    }
    n = atol(argv[2]);
    delay = atoi(argv[3]);
    timeout = atoi(argv[4]);
    lockstep = atoi(argv[5]);
    how = (gimbal_hw_wait)atoi(argv[6]);
    n_noise = atoi(argv[9]);
    inputs = read_inputs(argv[10], n, n_noise);
    base = inputs;
    noise = inputs + (n + 1) * 12;
    memcpy(x, noise + n * n_noise, sizeof x);
    for (k = 0; k < RING; ++k)
        ring_tick[k] = -1;
    if (rt_log_open(&log, argv[11], n, HW_COLUMNS) != 0) {
        fprintf(stderr, "hw_sim: cannot create %s: %s\n", argv[11], strerror(errno));
        return 2;
    }
    shm = gimbal_hw_create(argv[1], dt_ns);
    if (shm == NULL) {
        fprintf(stderr, "hw_sim: shm_open %s: %s\n", argv[1], strerror(errno));
        return 2;
    }
    gimbal_hw_realtime(atoi(argv[7]), atoi(argv[8]), rt, sizeof rt);
    for (k = 0; atomic_load(&shm->controller_ready) == 0; ++k) {
        if (k > 10000) {
            fprintf(stderr, "hw_sim: no controller attached within 10 s\n");
            shm_unlink(argv[1]);
            return 3;
        }
        gimbal_hw_sleep_until(gimbal_hw_now_ns() + 1000000);
    }
    t0 = gimbal_hw_now_ns() + 20000000;    /* both sides start 20 ms from now */
    atomic_store(&shm->t0_ns, t0);

    for (k = 0; k < n; ++k) {
        gimbal_hw_command c;
        gimbal_hw_sample s;
        double *row = rt_log_row(&log, k);
        int64_t due = t0 + k * dt_ns, wake;
        int fresh = 0, j;
        if (!lockstep)
            gimbal_hw_sleep_until(due);
        wake = gimbal_hw_now_ns();
        if (lockstep && k > 0 && controller_lost < 0
            && gimbal_hw_wait_command(shm, k - 1, wake + 1000000000LL, how, &c) != 0) {
            controller_lost = k;
            status = "controller lost";
        }
        gimbal_hw_read_command(shm, &c);
        if (c.tick > last_seen) {             /* a new command: keep it for its tick */
            last_seen = c.tick;
            last_fresh = k;
            ring_tick[c.tick % RING] = c.tick;
            ring_tau[c.tick % RING][0] = c.tau[0];
            ring_tau[c.tick % RING][1] = c.tau[1];
        }
        if (k >= delay) {
            long due_tick = k - delay;
            if (ring_tick[due_tick % RING] == due_tick) {
                tau[0] = ring_tau[due_tick % RING][0];
                tau[1] = ring_tau[due_tick % RING][1];
                fresh = 1;
                ++fresh_count;
            } else {
                ++late;                         /* hold the last torque applied */
            }
        }
        /* counted only on ticks served on time: ticks this process runs late, back to
         * back, to catch up after it was itself held up leave the controller no time */
        if (controller_lost < 0 && k - (last_fresh < 0 ? 0 : last_fresh) > timeout
            && (lockstep || wake - due < dt_ns)) {
            controller_lost = k;
            status = "controller lost";
        }
        if (controller_lost >= 0) {
            tau[0] = tau[1] = 0.0;
            fresh = 0;
        }
        /* the sample of tick k: encoders of x_k with their noise, the IMU */
        arg[0] = x;
        arg[1] = noise + k * n_noise;
        res[0] = s.enc;
        hw_measure(arg, res, iw, w, 0);
        for (j = 0; j < GIMBAL_HW_N_IMU; ++j)
            s.imu[j] = base[k * 12 + j] + (n_noise >= 14 ? noise[k * n_noise + 2 + j] : 0.0);
        s.tick = k;
        s.t_ns = gimbal_hw_now_ns();
        gimbal_hw_publish_sample(shm, &s);
        /* the plant over the tick under tau (the pass-through controller's "reference") */
        arg[0] = x;
        arg[1] = tau;
        arg[2] = tau;
        arg[3] = base + k * 12;
        arg[4] = base + (k + 1) * 12;
        arg[5] = zero_noise;
        arg[6] = RT_P_TRUE;
        arg[7] = RT_P_TRUE;
        arg[8] = RT_K_DIST;
        res[0] = x_next;
        res[1] = out;
        loop_step(arg, res, iw, w, 0);
        row[0] = (double)(wake - due);
        row[1] = (double)s.t_ns;
        row[2] = s.enc[0];
        row[3] = s.enc[1];
        row[4] = tau[0];
        row[5] = tau[1];
        row[6] = fresh;
        row[7] = controller_lost >= 0;
        memcpy(row + 8, x, 4 * sizeof(double));
        rt_log_commit(&log, k);
        for (j = 0; j < RT_N_X; ++j) {
            if (!isfinite(x_next[j]) || fabs(x_next[j]) > RT_X_BOUND[j]) {
                bad = j;
                break;
            }
        }
        if (bad >= 0) {
            status = "diverged";
            ++k;
            break;
        }
        memcpy(x, x_next, sizeof x);
    }
    atomic_store(&shm->hardware_done, 1);
    printf("{\"side\": \"hardware\", \"status\": \"%s\", \"ticks\": %ld, \"late_samples\": %ld, "
           "\"fresh_commands\": %ld, \"controller_lost_tick\": %ld, \"diverged_state\": %d, "
           "%s}\n", status, k, late, fresh_count, controller_lost, bad, rt);
    fflush(stdout);
    return 0;
}
