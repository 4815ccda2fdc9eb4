/* The hardware interface of the golfswing real-time loop: three functions.
 *
 * A robot backend implements them over its I/O (resolver and encoder counters, the load cell
 * and 6-D force sensor ADCs, the motor driver's velocity-command input, brake and torque
 * monitor); the software-in-the-loop backend (gs_sil.c) implements them on the generated
 * plant. None of them may block for long, allocate memory or take a lock that a
 * non-real-time thread holds: they run inside the 1 kHz loop.
 */
#ifndef GS_HW_H
#define GS_HW_H

#include <stdint.h>

/* The channels of one sample, in SPEC 5/6 units (counts, N, N m). */
enum gs_channel {
    GS_CH_THETA_COUNTS = 0, /* arm resolver, absolute counts (51,200 / rev on R) */
    GS_CH_BETA_COUNTS = 1,  /* club encoder, incremental counts from its zero (9,000 / rev on R) */
    GS_CH_FN = 2,           /* stopper load cell, compression >= 0 (N) */
    GS_CH_TX = 3,           /* 6-D sensor, face force on the club along the grip (N) */
    GS_CH_TY = 4,           /* 6-D sensor, face force on the club normal to the grip (N) */
    GS_CH_TAU1 = 5,         /* the motor driver's torque monitor, mean over the last period (N m) */
    GS_NCH = 6
};

typedef struct {
    double v[GS_NCH];
} gs_sensors;

typedef struct gs_hw {
    void *ctx; /* the backend's state, passed to each function */
    /* Latch one sample of every channel (the force channels anti-aliased over the period
     * before it). Returns 0, or non-zero when the I/O failed (the loop then stops safely). */
    int (*read_sensors)(void *ctx, gs_sensors *out);
    /* Send the velocity command (rad/s) to the driver; brake != 0 engages the brake (and the
     * command is 0). Returns 0, or non-zero when the I/O failed. */
    int (*write_command)(void *ctx, double omega_ref, int brake);
    /* Time in ns on the clock the loop sleeps on: CLOCK_MONOTONIC on a robot. */
    int64_t (*read_time_ns)(void *ctx);
} gs_hw;

#endif /* GS_HW_H */
