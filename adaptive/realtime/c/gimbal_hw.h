/* The hardware interface of the real-time loop: what a gimbal gives and takes per tick.
 *
 * Two processes share one POSIX shared-memory object (shm_open + mmap): the hardware side (a
 * driver of the real gimbal, or the project's hardware simulator hw_sim.c) and the
 * controller side (rt_loop.c). Each direction is one slot guarded by a sequence counter
 * (a seqlock: odd while written, so a reader never sees a torn sample and neither side
 * waits for the other's lock):
 *
 *   hardware -> controller  gimbal_hw_sample:  tick, timestamp, encoder angles, IMU
 *   controller -> hardware  gimbal_hw_command: tick of the sample it answers, torques
 *   a reference source -> controller  gimbal_hw_reference: the angles to track (written
 *                           by a bridge such as the MAVLink one, when the run takes a live
 *                           reference; the controller reads the newest without waiting)
 *
 * Times are CLOCK_MONOTONIC nanoseconds; angles rad, rates rad/s, accelerations rad/s^2 and
 * m/s^2, torques N m (SI). Tick k is due at t0_ns + k * dt_ns (t0 set by the hardware side).
 * README.md "Real time" says what a driver must do and guarantee. */
#ifndef GIMBAL_HW_H
#define GIMBAL_HW_H

#include <stdatomic.h>
#include <stdint.h>

#define GIMBAL_HW_MAGIC 0x4742484du   /* "GBHM" */
#define GIMBAL_HW_VERSION 1u
#define GIMBAL_HW_N_IMU 12
/* command flags */
#define GIMBAL_HW_CMD_SAFE 1          /* the controller lost the hardware: zero torque */

typedef struct {
    int64_t tick;                 /* sample number k (0, 1, ...) */
    int64_t t_ns;                 /* when the encoders were read */
    double enc[2];                /* encoder angles psi_a, theta_m [rad] */
    double imu[GIMBAL_HW_N_IMU];  /* base motion as the IMU measures it (MODEL.md order) */
} gimbal_hw_sample;

typedef struct {
    int64_t tick;                 /* the sample this command was computed from */
    int64_t t_ns;                 /* when it was written */
    double tau[2];                /* torque commands of the az and el drives [N m] */
    int64_t flags;                /* GIMBAL_HW_CMD_* */
} gimbal_hw_command;

typedef struct {
    int64_t count;                /* references written so far (1, 2, ...) */
    int64_t t_ns;                 /* when it was written */
    double ref[2];                /* psi_a, theta_m to track [rad] */
} gimbal_hw_reference;

typedef struct {
    _Atomic uint32_t seq;         /* seqlock counter, also the futex word */
    uint32_t pad;
    gimbal_hw_sample value;
} gimbal_hw_sample_slot;

typedef struct {
    _Atomic uint32_t seq;
    uint32_t pad;
    gimbal_hw_command value;
} gimbal_hw_command_slot;

typedef struct {
    uint32_t magic, version;
    int64_t dt_ns;                /* tick period */
    _Atomic int64_t t0_ns;        /* due time of tick 0; 0 until the hardware side starts */
    _Atomic int32_t controller_ready;
    _Atomic int32_t hardware_done;
    gimbal_hw_sample_slot sample;
    gimbal_hw_command_slot command;
    struct {
        _Atomic uint32_t seq;
        uint32_t pad;
        gimbal_hw_reference value;
    } reference;
} gimbal_hw_shm;

/* How a reader waits for the other side's next write. */
typedef enum { GIMBAL_HW_WAIT_FUTEX = 0, GIMBAL_HW_WAIT_SPIN = 1 } gimbal_hw_wait;

int64_t gimbal_hw_now_ns(void);
/* Sleep until absolute CLOCK_MONOTONIC time t_ns (clock_nanosleep, TIMER_ABSTIME). */
void gimbal_hw_sleep_until(int64_t t_ns);
/* Create (hardware side) or open (controller side) the shared object; NULL on error
 * (errno set). */
gimbal_hw_shm *gimbal_hw_create(const char *name, int64_t dt_ns);
gimbal_hw_shm *gimbal_hw_open(const char *name);
void gimbal_hw_publish_sample(gimbal_hw_shm *shm, const gimbal_hw_sample *s);
void gimbal_hw_publish_command(gimbal_hw_shm *shm, const gimbal_hw_command *c);
/* The latest sample / command (a consistent copy). */
void gimbal_hw_read_sample(gimbal_hw_shm *shm, gimbal_hw_sample *s);
void gimbal_hw_read_command(gimbal_hw_shm *shm, gimbal_hw_command *c);
void gimbal_hw_publish_reference(gimbal_hw_shm *shm, const gimbal_hw_reference *r);
void gimbal_hw_read_reference(gimbal_hw_shm *shm, gimbal_hw_reference *r);
/* Wait until the latest sample's / command's tick is >= min_tick, at most until
 * deadline_ns; 0 with *s / *c filled, -1 on timeout (*s / *c then the latest, maybe old). */
int gimbal_hw_wait_sample(gimbal_hw_shm *shm, int64_t min_tick, int64_t deadline_ns,
                          gimbal_hw_wait how, gimbal_hw_sample *s);
int gimbal_hw_wait_command(gimbal_hw_shm *shm, int64_t min_tick, int64_t deadline_ns,
                           gimbal_hw_wait how, gimbal_hw_command *c);
/* Real-time setup of the calling process: lock memory, pin to `cpu` (< 0: no pinning),
 * SCHED_FIFO at `priority` (0: none). Writes what worked into `report` as JSON fields. */
void gimbal_hw_realtime(int cpu, int priority, char *report, int size);

#endif
