/* A per-tick log of doubles in a memory-mapped file: it survives the process being killed.
 * Layout: header of RT_LOG_HEADER doubles (rows written, columns), then the rows. */
#ifndef RT_LOG_H
#define RT_LOG_H

#include <stdint.h>

#define RT_LOG_HEADER 2

typedef struct {
    double *base;
    int64_t cols, rows_max;
} rt_log;

/* Create `path` for `rows_max` rows of `cols` doubles, touched (no page fault later);
 * 0 on success. */
int rt_log_open(rt_log *log, const char *path, int64_t rows_max, int64_t cols);
/* Row `k` to fill; rt_log_commit(k) then counts rows 0..k as written. */
double *rt_log_row(rt_log *log, int64_t k);
void rt_log_commit(rt_log *log, int64_t k);

#endif
