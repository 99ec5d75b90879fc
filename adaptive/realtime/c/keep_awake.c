/* Keeps one CPU from going idle while the loop runs: a busy loop pinned to CPU, at
 * SCHED_IDLE (it runs only when nothing else on that CPU wants to).
 *
 * On a virtual machine an idle vCPU is handed back to the host, and the timer that wakes
 * the loop then waits for the host to run that vCPU again; measured on the project's
 * machine, that is where the loop's millisecond wake-ups came from (README "Real time").
 * The launcher ends this process when the run is over; it also ends when the launcher does.
 *
 * usage: keep_awake CPU */
#define _GNU_SOURCE
#include <sched.h>
#include <signal.h>
#include <sys/prctl.h>
#include <stdio.h>
#include <stdlib.h>
#include <unistd.h>

int main(int argc, char **argv)
{
    cpu_set_t set;
    struct sched_param sp = {.sched_priority = 0};
    if (argc != 2) {
        fprintf(stderr, "usage: keep_awake CPU\n");
        return 2;
    }
    prctl(PR_SET_PDEATHSIG, SIGKILL);
    if (getppid() == 1)
        return 0;                 /* the launcher is gone already */
    CPU_ZERO(&set);
    CPU_SET(atoi(argv[1]), &set);
    if (sched_setaffinity(0, sizeof set, &set) != 0 || sched_setscheduler(0, SCHED_IDLE, &sp))
        perror("keep_awake");
    for (;;)
        __builtin_ia32_pause();
}
