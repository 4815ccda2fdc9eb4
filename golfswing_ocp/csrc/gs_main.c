/* gs_sil: one software-in-the-loop swing through the 1 kHz loop, its log and its timing.
 *
 *   gs_sil [--realtime] [--ticks N] [--log FILE] [--timing FILE] [--mlock] [--fifo PRIO] [--cpu N]
 *
 * --realtime sleeps with clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME), with the thread's
 * timer slack at 1 ns on Linux (default: virtual clock, as fast as it computes). --mlock locks all memory (mlockall), --fifo runs under
 * SCHED_FIFO at PRIO, --cpu pins the process to one CPU: what a robot's run needs (the last
 * two usually need root or CAP_SYS_NICE). Exit status: 0 completed, 1 safe stop, 2 bad usage
 * or set-up failure.
 */
#define _GNU_SOURCE

#include <errno.h>
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#ifdef __linux__
#include <sys/prctl.h>
#endif

#include "gs_generated.h"
#include "gs_config.h"
#include "gs_sil.h"

static int cmp_i64(const void *a, const void *b)
{
    const int64_t x = *(const int64_t *)a, y = *(const int64_t *)b;
    return (x > y) - (x < y);
}

/* p50, p99 and max of the wake-up latency (wake - release), in us */
static void print_latency(const int64_t *wake, const int64_t *rel, int64_t n)
{
    int64_t *lat = malloc((size_t)n * sizeof *lat);
    if (!lat || n < 1) {
        free(lat);
        return;
    }
    for (int64_t i = 0; i < n; ++i) lat[i] = wake[i] - rel[i];
    qsort(lat, (size_t)n, sizeof *lat, cmp_i64);
    printf("wake-up latency (us): p50 %.1f  p99 %.1f  max %.1f  over %lld ticks\n", (double)lat[n / 2] / 1e3,
           (double)lat[(n * 99) / 100] / 1e3, (double)lat[n - 1] / 1e3, (long long)n);
    free(lat);
}

static int write_timing(const char *path, const int64_t *rel, const int64_t *wake, const int64_t *done, int64_t n)
{
    FILE *f = fopen(path, "w");
    if (!f) return -1;
    fprintf(f, "release_ns,wake_ns,done_ns\n");
    for (int64_t i = 0; i < n; ++i)
        fprintf(f, "%lld,%lld,%lld\n", (long long)rel[i], (long long)wake[i], (long long)done[i]);
    return fclose(f) == 0 ? 0 : -1;
}

static int setup_realtime(int realtime, int lock, int fifo, int cpu)
{
#ifdef __linux__
    /* a normal thread's timer slack (50 us by default) would delay every wake-up by up to that */
    if (realtime && prctl(PR_SET_TIMERSLACK, 1UL, 0UL, 0UL, 0UL) != 0) {
        fprintf(stderr, "gs_sil: PR_SET_TIMERSLACK: %s\n", strerror(errno));
        return -1;
    }
#else
    (void)realtime;
#endif
    if (lock && mlockall(MCL_CURRENT | MCL_FUTURE) != 0) {
        fprintf(stderr, "gs_sil: mlockall: %s\n", strerror(errno));
        return -1;
    }
    if (cpu >= 0) {
        cpu_set_t set;
        CPU_ZERO(&set);
        CPU_SET(cpu, &set);
        if (sched_setaffinity(0, sizeof set, &set) != 0) {
            fprintf(stderr, "gs_sil: sched_setaffinity(%d): %s\n", cpu, strerror(errno));
            return -1;
        }
    }
    if (fifo > 0) {
        struct sched_param sp = {.sched_priority = fifo};
        if (sched_setscheduler(0, SCHED_FIFO, &sp) != 0) {
            fprintf(stderr, "gs_sil: SCHED_FIFO %d: %s\n", fifo, strerror(errno));
            return -1;
        }
    }
    return 0;
}

int main(int argc, char **argv)
{
    gs_sil_options opt;
    memset(&opt, 0, sizeof opt);
    opt.n_ticks = GS_RUN_TICKS;
    const char *log_path = "swing_log.csv", *timing_path = NULL;
    int lock = 0, fifo = 0, cpu = -1;
    for (int i = 1; i < argc; ++i) {
        const char *a = argv[i];
        const int more = i + 1 < argc;
        if (!strcmp(a, "--realtime")) opt.realtime = 1;
        else if (!strcmp(a, "--mlock")) lock = 1;
        else if (!strcmp(a, "--ticks") && more) opt.n_ticks = strtoll(argv[++i], NULL, 10);
        else if (!strcmp(a, "--log") && more) log_path = argv[++i];
        else if (!strcmp(a, "--timing") && more) timing_path = argv[++i];
        else if (!strcmp(a, "--fifo") && more) fifo = atoi(argv[++i]);
        else if (!strcmp(a, "--cpu") && more) cpu = atoi(argv[++i]);
        else {
            fprintf(stderr, "usage: %s [--realtime] [--ticks N] [--log FILE] [--timing FILE] [--mlock] "
                            "[--fifo PRIO] [--cpu N]\n", argv[0]);
            return 2;
        }
    }
    if (opt.n_ticks < 1) {
        fprintf(stderr, "gs_sil: --ticks must be >= 1\n");
        return 2;
    }
    const size_t n = (size_t)opt.n_ticks;
    int64_t *wake = calloc(n, sizeof *wake), *done = calloc(n, sizeof *done), *rel = calloc(n, sizeof *rel);
    if (!wake || !done || !rel || setup_realtime((int)opt.realtime, lock, fifo, cpu) != 0) return 2;
    opt.wake_ns = wake, opt.done_ns = done, opt.release_ns = rel;
    opt.log_path = log_path;

    gs_report rep;
    const int status = gs_sil_run(&opt, &rep);
    if (status < 0) {
        fprintf(stderr, "gs_sil: run failed (memory or writing %s: %s)\n", log_path, strerror(errno));
        return 2;
    }
    printf("%s emulating %s: %s (code %lld) at tick %lld, channel %s; %lld rows logged to %s\n", GS_SUBJECT,
           GS_GOLFER, gs_reason_name(rep.reason), (long long)rep.reason, (long long)rep.stop_tick,
           gs_channel_name(rep.channel), (long long)rep.n_logged, log_path);
    printf("deadline misses: %lld (longest streak %lld, deadline %lld us)\n", (long long)rep.deadline_misses,
           (long long)rep.max_streak, (long long)(GS_DEADLINE_NS / 1000));
    if (opt.realtime) print_latency(wake, rel, rep.ticks_run);
    if (timing_path && write_timing(timing_path, rel, wake, done, rep.ticks_run) != 0) {
        fprintf(stderr, "gs_sil: writing %s: %s\n", timing_path, strerror(errno));
        return 2;
    }
    free(wake), free(done), free(rel);
    return status;
}
