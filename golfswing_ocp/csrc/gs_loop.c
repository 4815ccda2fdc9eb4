/* The 1 kHz periodic loop: sample, check, control, command, account for the deadline.
 *
 * Releases are absolute (t0 + k * period) so that a late tick does not shift every later one;
 * in real time the loop sleeps with clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME). Nothing
 * here allocates memory, does I/O other than through the hardware interface, or takes a lock:
 * the log rows and timing arrays are the caller's, allocated and touched before the run.
 *
 * Safety envelope: a NaN/infinite or out-of-range sample, an encoder jump, a stuck sensor, a
 * command beyond its limit, a streak of missed deadlines or an I/O error makes a safe stop:
 * from then on every tick writes command 0 with the brake, and the controller no longer runs.
 * The loop itself keeps its period to the end of the run (a watchdog of the brake, and so
 * that the timing of the whole run is measured). The end of the swing (swing_ticks) ends the
 * controller's work the same way, without a fault: reason GS_SWING_COMPLETE; a run shorter than
 * the swing ends with GS_SHORT_RUN. The log holds the ticks whose controller
 * command was sent to the driver, so everything before the stop is intact.
 */
#define _POSIX_C_SOURCE 200809L

#include <errno.h>
#include <math.h>
#include <string.h>
#include <time.h>

#include "gs_generated.h"
#include "gs_config.h"
#include "gs_loop.h"

double gs_golfer_torque(int64_t k)
{
    /* the profile's own law past its end: no torque (params.TorqueProfile, right = 0) */
    return (k >= 0 && k < GS_TORQUE_TABLE_LEN) ? gs_torque_table[k] : 0.0;
}

const char *gs_reason_name(int64_t reason)
{
    switch (reason) {
    case GS_RUNNING: return "running";
    case GS_SWING_COMPLETE: return "swing_complete";
    case GS_STOP_SENSOR_NAN: return "sensor_nan";
    case GS_STOP_SENSOR_RANGE: return "sensor_range";
    case GS_STOP_ENCODER_JUMP: return "encoder_jump";
    case GS_STOP_SENSOR_STUCK: return "sensor_stuck";
    case GS_STOP_COMMAND_LIMIT: return "command_limit";
    case GS_STOP_DEADLINE_STREAK: return "deadline_streak";
    case GS_STOP_HW_ERROR: return "hw_error";
    case GS_SHORT_RUN: return "short_run";
    default: return "unknown";
    }
}

const char *gs_channel_name(int64_t channel)
{
    static const char *const names[GS_NCH] = {"theta_counts", "beta_counts", "Fn", "TX", "TY", "tau1"};
    return (channel >= 0 && channel < GS_NCH) ? names[channel] : "none";
}

void gs_limits_default(gs_limits *L)
{
    static const double lo[GS_NCH] = GS_CH_MIN, hi[GS_NCH] = GS_CH_MAX, step[GS_NCH] = GS_CH_MAX_STEP;
    memcpy(L->ch_min, lo, sizeof lo);
    memcpy(L->ch_max, hi, sizeof hi);
    memcpy(L->max_step, step, sizeof step);
    L->stuck_mask = GS_STUCK_MASK;
    L->stuck_ticks = GS_STUCK_TICKS;
    L->stuck_min_command = GS_STUCK_MIN_COMMAND;
    L->omega_ref_max = GS_OMEGA_REF_MAX;
    L->deadline_ns = GS_DEADLINE_NS;
    L->max_missed_streak = GS_MAX_MISSED_STREAK;
}

/* ---------------------------------------------------------------------------------------- */
/* The safety checks of one sample                                                          */
/* ---------------------------------------------------------------------------------------- */
typedef struct {
    gs_sensors prev;
    int have_prev;
    int64_t unchanged[GS_NCH];
} safety_state;

static int check_finite_and_range(const gs_limits *L, const gs_sensors *s, int64_t *channel)
{
    for (int c = 0; c < GS_NCH; ++c) {
        if (!isfinite(s->v[c])) {
            *channel = c;
            return GS_STOP_SENSOR_NAN;
        }
    }
    for (int c = 0; c < GS_NCH; ++c) {
        if (s->v[c] < L->ch_min[c] || s->v[c] > L->ch_max[c]) {
            *channel = c;
            return GS_STOP_SENSOR_RANGE;
        }
    }
    return GS_RUNNING;
}

static int check_sample(const gs_limits *L, safety_state *st, const gs_sensors *s, double last_cmd,
                        int64_t *channel)
{
    int r = check_finite_and_range(L, s, channel);
    if (r != GS_RUNNING) return r;
    if (st->have_prev) {
        for (int c = 0; c < GS_NCH; ++c) {
            if (L->max_step[c] > 0 && fabs(s->v[c] - st->prev.v[c]) > L->max_step[c]) {
                *channel = c;
                return GS_STOP_ENCODER_JUMP;
            }
        }
    }
    const int moving = fabs(last_cmd) >= L->stuck_min_command;
    for (int c = 0; c < GS_NCH; ++c) {
        if (!((L->stuck_mask >> c) & 1)) continue;
        /* bit-identical: a live sensor under motion always changes (noise, quantisation) */
        st->unchanged[c] = (st->have_prev && moving && s->v[c] == st->prev.v[c]) ? st->unchanged[c] + 1 : 0;
        if (st->unchanged[c] >= L->stuck_ticks) {
            *channel = c;
            return GS_STOP_SENSOR_STUCK;
        }
    }
    st->prev = *s;
    st->have_prev = 1;
    return GS_RUNNING;
}

/* ---------------------------------------------------------------------------------------- */
/* The generated controller                                                                 */
/* ---------------------------------------------------------------------------------------- */
static int controller_init(const gs_sensors *s, double z[GS_NZ])
{
    const casadi_real *arg[GS_CTRL_INIT_SZ_ARG + 1] = {&s->v[GS_CH_THETA_COUNTS], &s->v[GS_CH_BETA_COUNTS]};
    casadi_real *res[GS_CTRL_INIT_SZ_RES + 1] = {z};
    casadi_int iw[GS_CTRL_INIT_SZ_IW + 1];
    casadi_real w[GS_CTRL_INIT_SZ_W + 1];
    return GS_CTRL_INIT(arg, res, iw, w, 0);
}

static int controller_step(const gs_sensors *s, double tau1h, const double z[GS_NZ], double *omega_ref,
                           double z_next[GS_NZ])
{
    static const double Ts = GS_TS; /* the sample time the Kalman gain was designed for */
    const casadi_real *arg[GS_CTRL_STEP_SZ_ARG + 1] = {
        &Ts, &s->v[GS_CH_THETA_COUNTS], &s->v[GS_CH_BETA_COUNTS], &s->v[GS_CH_FN],
        &s->v[GS_CH_TX], &s->v[GS_CH_TY], &tau1h, z};
    casadi_real *res[GS_CTRL_STEP_SZ_RES + 1] = {omega_ref, z_next};
    casadi_int iw[GS_CTRL_STEP_SZ_IW + 1];
    casadi_real w[GS_CTRL_STEP_SZ_W + 1];
    return GS_CTRL_STEP(arg, res, iw, w, 0);
}

/* ---------------------------------------------------------------------------------------- */
/* The loop                                                                                 */
/* ---------------------------------------------------------------------------------------- */
static void sleep_until_monotonic(void *ctx, int64_t t_ns)
{
    (void)ctx;
    struct timespec ts = {.tv_sec = (time_t)(t_ns / 1000000000), .tv_nsec = (long)(t_ns % 1000000000)};
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) == EINTR) {
    }
}

static void stop(gs_report *rep, int64_t reason, int64_t channel, int64_t tick)
{
    if (rep->reason != GS_RUNNING) return; /* the first cause is the one reported */
    rep->reason = reason;
    rep->channel = channel;
    rep->stop_tick = tick;
}

int gs_loop_run(const gs_hw *hw, const gs_loop_config *cfg, gs_report *rep)
{
    const gs_limits *L = cfg->limits;
    void (*sleep_until)(void *, int64_t) = cfg->sleep_until ? cfg->sleep_until : sleep_until_monotonic;
    safety_state st;
    gs_sensors s;
    double z[GS_NZ], z_next[GS_NZ], last_cmd = 0.0;
    int64_t streak = 0, ch = -1;

    memset(&st, 0, sizeof st);
    memset(rep, 0, sizeof *rep);
    rep->reason = GS_RUNNING;
    rep->channel = -1;
    rep->stop_tick = -1;

    /* the controller's state before the first tick, from the sample at rest */
    if (hw->read_sensors(hw->ctx, &s) != 0) {
        stop(rep, GS_STOP_HW_ERROR, -1, 0);
    } else {
        int r = check_finite_and_range(L, &s, &ch);
        if (r != GS_RUNNING) stop(rep, r, ch, 0);
        else if (controller_init(&s, z) != 0) stop(rep, GS_STOP_HW_ERROR, -1, 0);
    }

    const int64_t t0 = hw->read_time_ns(hw->ctx) + cfg->start_delay_ns;
    for (int64_t k = 0; k < cfg->n_ticks; ++k) {
        const int64_t release = t0 + k * cfg->period_ns;
        sleep_until(cfg->sleep_ctx, release);
        const int64_t t_wake = hw->read_time_ns(hw->ctx);
        double cmd = 0.0;
        if (k == cfg->swing_ticks) stop(rep, GS_SWING_COMPLETE, -1, k); /* the swing is over: brake */

        if (hw->read_sensors(hw->ctx, &s) != 0) {
            stop(rep, GS_STOP_HW_ERROR, -1, k);
        } else if (rep->reason == GS_RUNNING) {
            int r = check_sample(L, &st, &s, last_cmd, &ch);
            if (r != GS_RUNNING) stop(rep, r, ch, k);
            else if (controller_step(&s, gs_golfer_torque(k), z, &cmd, z_next) != 0) stop(rep, GS_STOP_HW_ERROR, -1, k);
            else if (!(fabs(cmd) <= L->omega_ref_max)) stop(rep, GS_STOP_COMMAND_LIMIT, -1, k); /* NaN too */
        }
        const int running = rep->reason == GS_RUNNING;
        if (hw->write_command(hw->ctx, running ? cmd : 0.0, !running) != 0) stop(rep, GS_STOP_HW_ERROR, -1, k);
        if (running) {
            memcpy(z, z_next, sizeof z);
            last_cmd = cmd;
            gs_row *row = &cfg->rows[rep->n_logged++];
            row->tick = k;
            memcpy(row->v, s.v, sizeof s.v);
            row->omega_ref = cmd;
        }
        const int64_t t_done = hw->read_time_ns(hw->ctx);

        if (t_done - release > L->deadline_ns) {
            ++rep->deadline_misses;
            if (++streak > rep->max_streak) rep->max_streak = streak;
            if (streak >= L->max_missed_streak) stop(rep, GS_STOP_DEADLINE_STREAK, -1, k);
        } else {
            streak = 0;
        }
        if (cfg->wake_ns) cfg->wake_ns[k] = t_wake;
        if (cfg->done_ns) cfg->done_ns[k] = t_done;
        if (cfg->release_ns) cfg->release_ns[k] = release;
        rep->ticks_run = k + 1;
    }
    hw->write_command(hw->ctx, 0.0, 1); /* the end of every run: command 0, brake on */
    if (rep->reason == GS_RUNNING) /* the ticks ran out at the swing's end, or before it */
        stop(rep, cfg->n_ticks >= cfg->swing_ticks ? GS_SWING_COMPLETE : GS_SHORT_RUN, -1, cfg->n_ticks);
    return (rep->reason == GS_SWING_COMPLETE || rep->reason == GS_SHORT_RUN) ? 0 : 1;
}
