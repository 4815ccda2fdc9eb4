/* gs_bench: time one call of the generated controller step in a tight loop.
 *
 *   gs_bench [REPEATS]
 *
 * The inputs are the samples of one software-in-the-loop swing (virtual clock), replayed
 * REPEATS times (default 2000) with the controller's own state carried along. Each call is
 * timed with clock_gettime(CLOCK_MONOTONIC); the timer's own cost (an empty timed region) is
 * measured the same way and printed beside it.
 */
#define _POSIX_C_SOURCE 200809L

#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "gs_generated.h"
#include "gs_config.h"
#include "gs_sil.h"

static inline int64_t now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

static int cmp_i64(const void *a, const void *b)
{
    const int64_t x = *(const int64_t *)a, y = *(const int64_t *)b;
    return (x > y) - (x < y);
}

static void stats(const char *what, int64_t *d, size_t n)
{
    qsort(d, n, sizeof *d, cmp_i64);
    printf("%s: median %lld ns  p99 %lld ns  min %lld ns  max %lld ns  (%zu calls)\n", what, (long long)d[n / 2],
           (long long)d[(n * 99) / 100], (long long)d[0], (long long)d[n - 1], n);
}

/* The controller's inputs of one swing: the samples the loop logged (rows: GS_RUN_TICKS). */
static int64_t record(gs_row *rows)
{
    gs_sil_options opt;
    gs_report rep;
    memset(&opt, 0, sizeof opt);
    opt.n_ticks = GS_RUN_TICKS;
    opt.rows = rows;
    if (gs_sil_run(&opt, &rep) < 0) return -1;
    return rep.n_logged;
}

/* the replays of one swing: a whole number, 1..MAX_REPEATS (16 bytes of timing a call: 144 MB
 * for a 450-tick swing at the most) */
#define MAX_REPEATS 20000L

int main(int argc, char **argv)
{
    long repeats = 2000;
    if (argc > 2) {
        fprintf(stderr, "usage: gs_bench [REPEATS]\n");
        return 2;
    }
    if (argc == 2) {
        char *end = NULL;
        errno = 0;
        repeats = (argv[1][0] >= '0' && argv[1][0] <= '9') ? strtol(argv[1], &end, 10) : 0;
        if (end == NULL || *end != '\0' || errno == ERANGE || repeats < 1 || repeats > MAX_REPEATS) {
            fprintf(stderr, "gs_bench: REPEATS '%s': not a whole number in 1..%ld\n", argv[1], MAX_REPEATS);
            return 2;
        }
    }
    gs_row *rows = calloc((size_t)GS_RUN_TICKS, sizeof *rows);
    const int64_t n = rows ? record(rows) : -1;
    if (n < 1) {
        fprintf(stderr, "gs_bench: no recorded swing\n");
        free(rows);
        return 2;
    }
    const size_t calls = (size_t)n * (size_t)repeats;
    int64_t *dt = malloc(calls * sizeof *dt), *empty = malloc(calls * sizeof *empty);
    if (!dt || !empty) {
        fprintf(stderr, "gs_bench: no memory for %zu timed calls\n", calls);
        free(dt), free(empty), free(rows);
        return 2;
    }
    static const double Ts = GS_TS;
    double z[GS_NZ], z_next[GS_NZ], cmd = 0.0, tau1h;
    volatile double sink = 0.0;
    const casadi_real *arg[GS_CTRL_STEP_SZ_ARG + 1];
    casadi_real *res[GS_CTRL_STEP_SZ_RES + 1] = {&cmd, z_next};
    casadi_int iw[GS_CTRL_STEP_SZ_IW + 1];
    casadi_real w[GS_CTRL_STEP_SZ_W + 1];
    size_t c = 0;
    for (long r = 0; r < repeats; ++r) {
        const casadi_real *iarg[GS_CTRL_INIT_SZ_ARG + 1] = {&rows[0].v[0], &rows[0].v[1]};
        casadi_real *ires[GS_CTRL_INIT_SZ_RES + 1] = {z};
        GS_CTRL_INIT(iarg, ires, iw, w, 0);
        for (int64_t k = 0; k < n; ++k, ++c) {
            const gs_row *row = &rows[k];
            tau1h = gs_golfer_torque(k);
            arg[0] = &Ts, arg[1] = &row->v[0], arg[2] = &row->v[1], arg[3] = &row->v[2];
            arg[4] = &row->v[3], arg[5] = &row->v[4], arg[6] = &tau1h, arg[7] = z;
            const int64_t t0 = now_ns();
            GS_CTRL_STEP(arg, res, iw, w, 0);
            const int64_t t1 = now_ns();
            memcpy(z, z_next, sizeof z);
            sink += cmd;
            const int64_t e0 = now_ns();
            const int64_t e1 = now_ns();
            dt[c] = t1 - t0;
            empty[c] = e1 - e0;
        }
    }
    printf("controller %s (%s on %s), %lld ticks x %ld repeats; checksum %.6f\n", GS_CTRL_STEP_NAME, GS_GOLFER,
           GS_SUBJECT, (long long)n, repeats, sink / (double)repeats);
    stats("controller step (timed)", dt, calls);
    stats("timer alone (empty region)", empty, calls);
    /* batch mean without per-call timers: the step's cost free of the timer's */
    const int64_t b0 = now_ns();
    for (long r = 0; r < repeats; ++r) {
        for (int64_t k = 0; k < n; ++k) {
            tau1h = gs_golfer_torque(k);
            arg[1] = &rows[k].v[0], arg[2] = &rows[k].v[1], arg[3] = &rows[k].v[2];
            arg[4] = &rows[k].v[3], arg[5] = &rows[k].v[4], arg[7] = z;
            GS_CTRL_STEP(arg, res, iw, w, 0);
            memcpy(z, z_next, sizeof z);
            sink += cmd;
        }
    }
    printf("controller step (batch mean): %.1f ns\n", (double)(now_ns() - b0) / (double)calls);
    free(dt), free(empty), free(rows);
    return 0;
}
