/* rt_params.h: the shared slot and its non-blocking seqlock read. */
#include "rt_params.h"

#include <fcntl.h>
#include <string.h>
#include <sys/mman.h>
#include <unistd.h>

rt_params_shm *rt_params_create(const char *name, int64_t n)
{
    size_t size = sizeof(rt_params_shm) + (size_t)n * sizeof(double);
    int fd = shm_open(name, O_CREAT | O_EXCL | O_RDWR, 0600);
    rt_params_shm *shm;
    if (fd < 0)
        return NULL;
    if (ftruncate(fd, (off_t)size) != 0) {
        close(fd);
        return NULL;
    }
    shm = mmap(NULL, size, PROT_READ | PROT_WRITE, MAP_SHARED, fd, 0);
    close(fd);
    if (shm == MAP_FAILED)
        return NULL;
    memset(shm, 0, size);
    shm->n = n;
    atomic_thread_fence(memory_order_release);
    shm->magic = RT_PARAMS_MAGIC;
    return shm;
}

int64_t rt_params_take(rt_params_shm *shm, int64_t have, double *out)
{
    uint32_t a = atomic_load_explicit(&shm->seq, memory_order_acquire), b;
    int64_t count;
    if (a & 1u)
        return 0;
    count = shm->count;
    if (count <= have)
        return 0;
    memcpy(out, shm->p, (size_t)shm->n * sizeof(double));
    atomic_thread_fence(memory_order_acquire);
    b = atomic_load_explicit(&shm->seq, memory_order_relaxed);
    return a == b ? count : 0;
}
