/* New controller parameters from another process (an online trainer): one shared slot.
 *
 * The controller creates the object (`<shm name>_params`, sized for its GIMBAL_N_PARAMS
 * values) and, at a tick boundary, takes a vector whose `count` is new: a consistent copy
 * (seqlock; a vector being written is left for the next tick) handed to
 * gimbal_ctrl_set_params, acting from that tick's step. It never waits for the writer, and
 * a writer that dies leaves the last vector taken in effect. */
#ifndef RT_PARAMS_H
#define RT_PARAMS_H

#include <stdatomic.h>
#include <stdint.h>

#define RT_PARAMS_MAGIC 0x47425052u   /* "GBPR" */

typedef struct {
    uint32_t magic;
    _Atomic uint32_t seq;         /* seqlock counter of p and count */
    int64_t n;                    /* values in p */
    int64_t count;                /* vectors written so far (0: none) */
    _Atomic int64_t heartbeat_ns; /* the writer's last sign of life (CLOCK_MONOTONIC) */
    double p[];                   /* the parameter vector, gimbal_ctrl.h order */
} rt_params_shm;

/* Create `name` for n values; NULL on error. */
rt_params_shm *rt_params_create(const char *name, int64_t n);
/* A vector newer than `have` copied into `out` (n values): its count, or 0 if there is none
 * or it is being written. */
int64_t rt_params_take(rt_params_shm *shm, int64_t have, double *out);

#endif
