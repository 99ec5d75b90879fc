/* The shared-memory exchange of gimbal_hw.h: seqlocks, futex or spin waits, real-time setup. */
#define _GNU_SOURCE
#include "gimbal_hw.h"

#include <errno.h>
#include <fcntl.h>
#include <limits.h>
#include <linux/futex.h>
#include <sched.h>
#include <stdio.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <sys/syscall.h>
#include <time.h>
#include <unistd.h>

int64_t gimbal_hw_now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

void gimbal_hw_sleep_until(int64_t t_ns)
{
    struct timespec ts = {(time_t)(t_ns / 1000000000LL), (long)(t_ns % 1000000000LL)};
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) == EINTR) {
    }
}

static gimbal_hw_shm *map(const char *name, int flags)
{
    int fd = shm_open(name, flags, 0600);
    void *p;
    if (fd < 0)
        return NULL;
    if ((flags & O_CREAT) && ftruncate(fd, (off_t)sizeof(gimbal_hw_shm)) != 0) {
        close(fd);
        return NULL;
    }
    p = mmap(NULL, sizeof(gimbal_hw_shm), PROT_READ | PROT_WRITE, MAP_SHARED, fd, 0);
    close(fd);
    return p == MAP_FAILED ? NULL : (gimbal_hw_shm *)p;
}

gimbal_hw_shm *gimbal_hw_create(const char *name, int64_t dt_ns)
{
    gimbal_hw_shm *shm = map(name, O_CREAT | O_EXCL | O_RDWR);
    if (shm == NULL)
        return NULL;
    memset(shm, 0, sizeof *shm);
    shm->sample.value.tick = -1;
    shm->command.value.tick = -1;
    shm->dt_ns = dt_ns;
    shm->version = GIMBAL_HW_VERSION;
    atomic_thread_fence(memory_order_release);
    shm->magic = GIMBAL_HW_MAGIC;
    return shm;
}

gimbal_hw_shm *gimbal_hw_open(const char *name)
{
    gimbal_hw_shm *shm = map(name, O_RDWR);
    if (shm != NULL && (shm->magic != GIMBAL_HW_MAGIC || shm->version != GIMBAL_HW_VERSION)) {
        errno = EPROTO;
        return NULL;
    }
    return shm;
}

static void futex_wake(_Atomic uint32_t *word)
{
    syscall(SYS_futex, (uint32_t *)word, FUTEX_WAKE, INT_MAX, NULL, NULL, 0);
}

static void futex_wait(_Atomic uint32_t *word, uint32_t seen, int64_t timeout_ns)
{
    struct timespec ts = {(time_t)(timeout_ns / 1000000000LL), (long)(timeout_ns % 1000000000LL)};
    syscall(SYS_futex, (uint32_t *)word, FUTEX_WAIT, seen, &ts, NULL, 0);
}

/* Seqlock write of `size` bytes into `dst` guarded by `seq`; wakes futex waiters. */
static void seq_write(_Atomic uint32_t *seq, void *dst, const void *src, size_t size)
{
    uint32_t s = atomic_load_explicit(seq, memory_order_relaxed);
    atomic_store_explicit(seq, s + 1, memory_order_relaxed);
    atomic_thread_fence(memory_order_release);
    memcpy(dst, src, size);
    atomic_store_explicit(seq, s + 2, memory_order_release);
    futex_wake(seq);
}

/* Seqlock read; returns the (even) counter of the copy. */
static uint32_t seq_read(_Atomic uint32_t *seq, const void *src, void *dst, size_t size)
{
    for (;;) {
        uint32_t a = atomic_load_explicit(seq, memory_order_acquire), b;
        if (a & 1u)
            continue;
        memcpy(dst, src, size);
        atomic_thread_fence(memory_order_acquire);
        b = atomic_load_explicit(seq, memory_order_relaxed);
        if (a == b)
            return a;
    }
}

void gimbal_hw_publish_sample(gimbal_hw_shm *shm, const gimbal_hw_sample *s)
{
    seq_write(&shm->sample.seq, &shm->sample.value, s, sizeof *s);
}

void gimbal_hw_publish_command(gimbal_hw_shm *shm, const gimbal_hw_command *c)
{
    seq_write(&shm->command.seq, &shm->command.value, c, sizeof *c);
}

void gimbal_hw_read_sample(gimbal_hw_shm *shm, gimbal_hw_sample *s)
{
    (void)seq_read(&shm->sample.seq, &shm->sample.value, s, sizeof *s);
}

void gimbal_hw_read_command(gimbal_hw_shm *shm, gimbal_hw_command *c)
{
    (void)seq_read(&shm->command.seq, &shm->command.value, c, sizeof *c);
}

void gimbal_hw_publish_reference(gimbal_hw_shm *shm, const gimbal_hw_reference *r)
{
    seq_write(&shm->reference.seq, &shm->reference.value, r, sizeof *r);
}

void gimbal_hw_read_reference(gimbal_hw_shm *shm, gimbal_hw_reference *r)
{
    (void)seq_read(&shm->reference.seq, &shm->reference.value, r, sizeof *r);
}

/* Wait on one slot until its tick (the first int64 of the value) reaches min_tick. */
static int wait_slot(_Atomic uint32_t *seq, const void *src, void *dst, size_t size,
                     int64_t min_tick, int64_t deadline_ns, gimbal_hw_wait how)
{
    for (;;) {
        uint32_t s = seq_read(seq, src, dst, size);
        int64_t now;
        if (*(const int64_t *)dst >= min_tick)
            return 0;
        now = gimbal_hw_now_ns();
        if (now >= deadline_ns)
            return -1;
        if (how == GIMBAL_HW_WAIT_FUTEX)
            futex_wait(seq, s, deadline_ns - now);
        else
            __builtin_ia32_pause();
    }
}

int gimbal_hw_wait_sample(gimbal_hw_shm *shm, int64_t min_tick, int64_t deadline_ns,
                          gimbal_hw_wait how, gimbal_hw_sample *s)
{
    return wait_slot(&shm->sample.seq, &shm->sample.value, s, sizeof *s, min_tick,
                     deadline_ns, how);
}

int gimbal_hw_wait_command(gimbal_hw_shm *shm, int64_t min_tick, int64_t deadline_ns,
                           gimbal_hw_wait how, gimbal_hw_command *c)
{
    return wait_slot(&shm->command.seq, &shm->command.value, c, sizeof *c, min_tick,
                     deadline_ns, how);
}

void gimbal_hw_realtime(int cpu, int priority, char *report, int size)
{
    char pin[96] = "\"not asked\"", fifo[96] = "\"not asked\"", lock[96] = "true";
    if (mlockall(MCL_CURRENT | MCL_FUTURE) != 0)
        snprintf(lock, sizeof lock, "\"%s\"", strerror(errno));
    if (cpu >= 0) {
        cpu_set_t set;
        CPU_ZERO(&set);
        CPU_SET(cpu, &set);
        if (sched_setaffinity(0, sizeof set, &set) == 0)
            snprintf(pin, sizeof pin, "%d", cpu);
        else
            snprintf(pin, sizeof pin, "\"%s\"", strerror(errno));
    }
    if (priority > 0) {
        struct sched_param sp = {.sched_priority = priority};
        if (sched_setscheduler(0, SCHED_FIFO, &sp) == 0)
            snprintf(fifo, sizeof fifo, "%d", priority);
        else
            snprintf(fifo, sizeof fifo, "\"%s\"", strerror(errno));
    }
    snprintf(report, (size_t)size, "\"memory_locked\": %s, \"cpu\": %s, \"sched_fifo\": %s",
             lock, pin, fifo);
}
