/* The 1 kHz periodic loop of the impedance controller with its safety envelope. */
#ifndef GS_LOOP_H
#define GS_LOOP_H

#include <stdint.h>

#include "gs_hw.h"

/* Why the controller stopped commanding. GS_SWING_COMPLETE and GS_SHORT_RUN end a run without
 * a fault; codes 1-7 are safe stops. */
enum gs_reason {
    GS_RUNNING = -1,
    GS_SWING_COMPLETE = 0,       /* the controller ran the whole swing (swing_ticks); then the brake */
    GS_STOP_SENSOR_NAN = 1,      /* a channel is NaN or infinite */
    GS_STOP_SENSOR_RANGE = 2,    /* a channel is outside its range */
    GS_STOP_ENCODER_JUMP = 3,    /* a counter changed faster than the robot can move */
    GS_STOP_SENSOR_STUCK = 4,    /* a channel is bit-identical while the arm is commanded to move */
    GS_STOP_COMMAND_LIMIT = 5,   /* the controller's command is beyond its limit (or NaN) */
    GS_STOP_DEADLINE_STREAK = 6, /* too many consecutive missed deadlines */
    GS_STOP_HW_ERROR = 7,        /* the hardware interface reported an I/O error */
    GS_SHORT_RUN = 8             /* the run's n_ticks ended before the swing did (no fault) */
};

/* Thresholds of the safety envelope (defaults: gs_limits_default, from the problem file).
 * Every field is 8 bytes so that the layout is the same from ctypes. */
typedef struct {
    double ch_min[GS_NCH];      /* range of each channel, in its units */
    double ch_max[GS_NCH];
    double max_step[GS_NCH];    /* largest |change| between two samples; <= 0: not checked */
    int64_t stuck_mask;         /* bit c set: channel c is checked for a stuck value */
    int64_t stuck_ticks;        /* this many unchanged samples in a row is a stuck sensor */
    double stuck_min_command;   /* ... while |last command| >= this (rad/s) */
    double omega_ref_max;       /* |command| limit (rad/s) */
    int64_t deadline_ns;        /* a command later than this after its release is a miss */
    int64_t max_missed_streak;  /* this many misses in a row stop the robot */
} gs_limits;

/* What a run did. */
typedef struct {
    int64_t reason;          /* enum gs_reason */
    int64_t channel;         /* the offending channel (enum gs_channel) or -1 */
    int64_t stop_tick;       /* tick of the stop (swing_ticks at the swing's end, n_ticks if short) */
    int64_t n_logged;        /* rows in the log: ticks whose controller command was sent */
    int64_t ticks_run;       /* ticks the loop went through (it keeps braking after a stop) */
    int64_t deadline_misses; /* ticks whose command was later than deadline_ns */
    int64_t max_streak;      /* longest run of consecutive misses */
} gs_report;

/* One log row: the sample and the command of one tick. */
typedef struct {
    int64_t tick;
    double v[GS_NCH];
    double omega_ref;
} gs_row;

typedef struct {
    int64_t n_ticks;     /* ticks the loop runs, keeping its period (timing, and the brake's watchdog) */
    int64_t swing_ticks; /* ticks the controller commands: the swing; from then on command 0, brake */
    int64_t period_ns;   /* the controller period */
    int64_t start_delay_ns; /* first release = read_time + this */
    const gs_limits *limits;
    /* Sleep until an absolute time on the hardware clock. NULL: clock_nanosleep on
     * CLOCK_MONOTONIC with TIMER_ABSTIME (the real-time loop); the software-in-the-loop backend
     * passes its virtual clock here so that runs in tests are fast and deterministic. */
    void (*sleep_until)(void *ctx, int64_t t_ns);
    void *sleep_ctx;
    gs_row *rows;        /* min(n_ticks, swing_ticks) rows, allocated and touched before the run */
    int64_t *wake_ns;    /* n_ticks: time read after each wake-up, or NULL */
    int64_t *done_ns;    /* n_ticks: time read after each command, or NULL */
    int64_t *release_ns; /* n_ticks: each release time, or NULL */
} gs_loop_config;

void gs_limits_default(gs_limits *limits);
/* Run the loop. Returns 0 when it ended without a fault (swing complete, or a short run), 1 after
 * a safe stop. Allocates nothing. */
int gs_loop_run(const gs_hw *hw, const gs_loop_config *cfg, gs_report *rep);
/* The golfer's shoulder torque tau1h at tick k (the generated table, 0 past its end). */
double gs_golfer_torque(int64_t k);
const char *gs_reason_name(int64_t reason);
const char *gs_channel_name(int64_t channel);
/* Write the logged rows as a golfswing-log/1 CSV (SPEC 6). `angle_quantiser` is what the angle
 * counters do: "floor" (a counter: the count below), "round" (the nearest count), or NULL for
 * "unknown" (SPEC 6's default). Returns 0, or -1 (errno set). */
int gs_log_write(const char *path, const gs_row *rows, const gs_report *rep, const char *mode,
                 const char *angle_quantiser);

#endif /* GS_LOOP_H */
