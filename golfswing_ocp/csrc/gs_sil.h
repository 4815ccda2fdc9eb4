/* Software-in-the-loop backend: the hardware interface on the generated plant. */
#ifndef GS_SIL_H
#define GS_SIL_H

#include <stdint.h>

#include "gs_loop.h"

/* An injected sensor fault (tests). */
enum gs_fault_kind {
    GS_FAULT_NAN = 1,   /* the channel reads NaN at `tick` only */
    GS_FAULT_OFFSET = 2, /* `value` is added to the channel from `tick` on (an encoder slip) */
    GS_FAULT_STUCK = 3,  /* the channel holds the value it had at `tick` from then on */
    GS_FAULT_IO = 4      /* read_sensors reports an I/O error from `tick` on (channel: the failed device) */
};

typedef struct {
    int64_t kind;
    int64_t channel;
    int64_t tick;
    double value;
} gs_fault;

/* A software-in-the-loop run. Every pointer may be NULL (noise off, no lateness, no faults,
 * the robot's baked parameter vector, the problem file's limits, no log file, no timing). */
typedef struct {
    int64_t n_ticks;         /* 1..GS_MAX_TICKS; the controller runs the first GS_RUN_TICKS of them */
    int64_t realtime;        /* 1: sleep on CLOCK_MONOTONIC; 0: virtual clock, no sleeping */
    const double *noise;     /* 3 per tick (Fn, TX, TY), added to the force samples */
    int64_t n_noise;         /* ticks of noise given */
    const int64_t *late_ns;  /* virtual clock: time each tick's work takes until its command */
    int64_t n_late;
    const gs_fault *faults;
    int64_t n_faults;
    const double *p;         /* the plant's model parameter vector (GS_NP) */
    const gs_limits *limits;
    const char *log_path;
    int64_t *wake_ns;        /* n_ticks each */
    int64_t *done_ns;
    int64_t *release_ns;
    double *x_final;         /* GS_NX: the plant state at the end */
    gs_row *rows;            /* min(n_ticks, GS_RUN_TICKS) log rows; NULL: allocated (before the loop), freed */
} gs_sil_options;

/* Run the loop on the plant. Returns 0 (swing complete, or a short run), 1 (safe stop), -1 (n_ticks
 * outside 1..GS_MAX_TICKS, a fault of no known kind or channel or at a tick beyond the controller's
 * min(n_ticks, GS_RUN_TICKS), no memory, or the log's I/O; errno set). */
int gs_sil_run(const gs_sil_options *opt, gs_report *rep);
/* Sizes the Python loader checks against its own view of the build. */
int64_t gs_sil_abi(int64_t what);

#endif /* GS_SIL_H */
