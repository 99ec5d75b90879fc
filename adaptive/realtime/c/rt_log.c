/* rt_log.h: the file is sized and touched up front, each committed row counted in the header. */
#include "rt_log.h"

#include <fcntl.h>
#include <string.h>
#include <sys/mman.h>
#include <unistd.h>

int rt_log_open(rt_log *log, const char *path, int64_t rows_max, int64_t cols)
{
    size_t size = (size_t)(RT_LOG_HEADER + rows_max * cols) * sizeof(double);
    int fd = open(path, O_CREAT | O_TRUNC | O_RDWR, 0644);
    void *p;
    if (fd < 0)
        return -1;
    if (ftruncate(fd, (off_t)size) != 0) {
        close(fd);
        return -1;
    }
    p = mmap(NULL, size, PROT_READ | PROT_WRITE, MAP_SHARED, fd, 0);
    close(fd);
    if (p == MAP_FAILED)
        return -1;
    memset(p, 0, size);
    log->base = (double *)p;
    log->cols = cols;
    log->rows_max = rows_max;
    log->base[1] = (double)cols;
    return 0;
}

double *rt_log_row(rt_log *log, int64_t k)
{
    return log->base + RT_LOG_HEADER + k * log->cols;
}

void rt_log_commit(rt_log *log, int64_t k)
{
    __atomic_thread_fence(__ATOMIC_RELEASE);   /* the row before its count */
    log->base[0] = (double)(k + 1);
}
