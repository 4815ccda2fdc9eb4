/* Software-in-the-loop backend: the three hardware functions on the generated plant period.
 *
 * The plant is the model's RK4 step under the motor driver's PI loop, one controller period
 * per call of the generated plant-period Function (the same Function the Python closed loop
 * is composed of). A command latches; the plant advances one period with it when the next
 * sample is read, so reads between two commands are repeatable (the loop's first read
 * initialises the controller). The brake flag stops the driver's command at 0; the brake
 * itself is not modelled (the driver decelerates the arm at its torque limit).
 *
 * Time: in real time, CLOCK_MONOTONIC; otherwise a virtual clock that the loop's sleep sets
 * and each tick's injected work time (late_ns) advances, so deadline misses are
 * deterministic in tests.
 */
#define _POSIX_C_SOURCE 200809L

#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "gs_generated.h"
#include "gs_config.h"
#include "gs_sil.h"

typedef struct {
    const gs_sil_options *opt;
    double x[GS_NX], integ, force[3], tau_mean, cmd;
    int64_t brake, pending, period, late_period, now_ns;
    double held[GS_NCH];
    int64_t have_held[GS_NCH];
} sil_state;

static void plant_period(sil_state *S)
{
    const casadi_real *arg[GS_PLANT_SZ_ARG + 1] = {S->x, &S->integ, &S->cmd, S->opt->p ? S->opt->p : gs_robot_p};
    double x_next[GS_NX], integ_next;
    casadi_real *res[GS_PLANT_SZ_RES + 1] = {x_next, &integ_next, S->force, &S->tau_mean, 0, 0};
    casadi_int iw[GS_PLANT_SZ_IW + 1];
    casadi_real w[GS_PLANT_SZ_W + 1];
    GS_PLANT_PERIOD(arg, res, iw, w, 0);
    memcpy(S->x, x_next, sizeof x_next);
    S->integ = integ_next;
}

static void counts(const sil_state *S, double *theta_counts, double *beta_counts)
{
    const casadi_real *arg[GS_COUNTS_SZ_ARG + 1] = {S->x};
    casadi_real *res[GS_COUNTS_SZ_RES + 1] = {theta_counts, beta_counts};
    casadi_int iw[GS_COUNTS_SZ_IW + 1];
    casadi_real w[GS_COUNTS_SZ_W + 1];
    GS_SENSOR_COUNTS(arg, res, iw, w, 0);
}

static void apply_faults(sil_state *S, gs_sensors *s)
{
    for (int64_t i = 0; i < S->opt->n_faults; ++i) {
        const gs_fault *f = &S->opt->faults[i];
        if (S->period < f->tick) continue; /* kind, channel and tick checked by gs_sil_run */
        double *v = &s->v[f->channel];
        if (f->kind == GS_FAULT_NAN && S->period == f->tick) {
            *v = NAN;
        } else if (f->kind == GS_FAULT_OFFSET) {
            *v += f->value;
        } else if (f->kind == GS_FAULT_STUCK) {
            if (!S->have_held[f->channel]) {
                S->held[f->channel] = *v;
                S->have_held[f->channel] = 1;
            }
            *v = S->held[f->channel];
        }
    }
}

static int io_failed(const sil_state *S)
{
    for (int64_t i = 0; i < S->opt->n_faults; ++i)
        if (S->opt->faults[i].kind == GS_FAULT_IO && S->period >= S->opt->faults[i].tick) return 1;
    return 0;
}

static int sil_read_sensors(void *ctx, gs_sensors *s)
{
    sil_state *S = ctx;
    if (S->pending) { /* the plant runs the period that the last command started */
        plant_period(S);
        S->pending = 0;
        ++S->period;
    }
    if (io_failed(S)) return -1;
    counts(S, &s->v[GS_CH_THETA_COUNTS], &s->v[GS_CH_BETA_COUNTS]);
    const double *n = (S->opt->noise && S->period < S->opt->n_noise) ? &S->opt->noise[3 * S->period] : 0;
    for (int j = 0; j < 3; ++j) s->v[GS_CH_FN + j] = S->force[j] + (n ? n[j] : 0.0);
    s->v[GS_CH_TAU1] = S->tau_mean;
    apply_faults(S, s);
    return 0;
}

static int sil_write_command(void *ctx, double omega_ref, int brake)
{
    sil_state *S = ctx;
    S->cmd = brake ? 0.0 : omega_ref;
    S->brake = brake;
    S->pending = 1;
    if (!S->opt->realtime && S->late_period != S->period) { /* the tick's work took late_ns */
        S->late_period = S->period;
        if (S->opt->late_ns && S->period < S->opt->n_late) S->now_ns += S->opt->late_ns[S->period];
    }
    return 0;
}

static int64_t monotonic_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

static int64_t sil_read_time_ns(void *ctx)
{
    sil_state *S = ctx;
    return S->opt->realtime ? monotonic_ns() : S->now_ns;
}

static void virtual_sleep_until(void *ctx, int64_t t_ns)
{
    sil_state *S = ctx;
    if (S->now_ns < t_ns) S->now_ns = t_ns;
}

int64_t gs_sil_abi(int64_t what)
{
    switch (what) {
    case 0: return (int64_t)sizeof(gs_sil_options);
    case 1: return (int64_t)sizeof(gs_report);
    case 2: return (int64_t)sizeof(gs_limits);
    case 3: return (int64_t)sizeof(gs_fault);
    case 4: return GS_NX;
    case 5: return GS_NP;
    case 6: return GS_NCH;
    case 7: return GS_MAX_TICKS;
    default: return -1;
    }
}

int gs_sil_run(const gs_sil_options *opt, gs_report *rep)
{
    sil_state S;
    gs_limits limits;
    if (opt->n_ticks < 1 || opt->n_ticks > GS_MAX_TICKS) { /* checked before anything is allocated */
        errno = EINVAL;
        return -1;
    }
    /* a fault the envelope would never see (beyond the controller's ticks) is refused, not ignored */
    const int64_t checked = opt->n_ticks < GS_RUN_TICKS ? opt->n_ticks : GS_RUN_TICKS;
    for (int64_t i = 0; i < opt->n_faults; ++i) {
        const gs_fault *f = &opt->faults[i];
        if (f->kind < GS_FAULT_NAN || f->kind > GS_FAULT_IO || f->channel < 0 || f->channel >= GS_NCH ||
            f->tick < 0 || f->tick >= checked) {
            errno = EINVAL;
            return -1;
        }
    }
    memset(&S, 0, sizeof S);
    S.opt = opt;
    S.late_period = -1;
    memcpy(S.x, gs_robot_x0, sizeof S.x);
    if (opt->limits) limits = *opt->limits;
    else gs_limits_default(&limits);

    /* all memory of the run, allocated and touched before the loop starts; only the swing's
     * ticks are logged */
    const size_t n_rows = (size_t)(opt->n_ticks < GS_RUN_TICKS ? opt->n_ticks : GS_RUN_TICKS);
    gs_row *rows = opt->rows ? opt->rows : calloc(n_rows, sizeof *rows);
    if (!rows) return -1;
    memset(rows, 0, n_rows * sizeof *rows); /* touched: no page faults inside the loop */

    const gs_hw hw = {&S, sil_read_sensors, sil_write_command, sil_read_time_ns};
    const gs_loop_config cfg = {
        .n_ticks = opt->n_ticks,
        .swing_ticks = GS_RUN_TICKS,
        .period_ns = GS_PERIOD_NS,
        .start_delay_ns = opt->realtime ? GS_PERIOD_NS : 0,
        .limits = &limits,
        .sleep_until = opt->realtime ? NULL : virtual_sleep_until,
        .sleep_ctx = &S,
        .rows = rows,
        .wake_ns = opt->wake_ns,
        .done_ns = opt->done_ns,
        .release_ns = opt->release_ns,
    };
    int status = gs_loop_run(&hw, &cfg, rep);
    if (opt->x_final) memcpy(opt->x_final, S.x, sizeof S.x);
    if (opt->log_path && gs_log_write(opt->log_path, rows, rep, opt->realtime ? "sil, real time" : "sil, virtual clock",
                                      GS_SIL_ANGLE_QUANTISER) != 0)
        status = -1;
    if (!opt->rows) free(rows);
    return status;
}
