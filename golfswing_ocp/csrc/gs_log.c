/* The run's log as a golfswing-log/1 CSV (SPEC 6), written after the loop (stdio allocates). */
#include <stdio.h>

#include "gs_generated.h"
#include "gs_config.h"
#include "gs_loop.h"

/* theta, beta from the counts: the generated sensor law, the one the controller uses */
static void angles(const gs_row *row, double *theta, double *beta)
{
    const casadi_real *arg[GS_ANGLES_SZ_ARG + 1] = {&row->v[GS_CH_THETA_COUNTS], &row->v[GS_CH_BETA_COUNTS]};
    casadi_real *res[GS_ANGLES_SZ_RES + 1] = {theta, beta};
    casadi_int iw[GS_ANGLES_SZ_IW + 1];
    casadi_real w[GS_ANGLES_SZ_W + 1];
    GS_SENSOR_ANGLES(arg, res, iw, w, 0);
}

int gs_log_write(const char *path, const gs_row *rows, const gs_report *rep, const char *mode,
                 const char *angle_quantiser)
{
    FILE *f = fopen(path, "w");
    if (!f) return -1;
    fprintf(f, "# format: golfswing-log/1\n");
    fprintf(f, "# sample_rate_hz: %s\n", GS_SAMPLE_RATE_HZ_TEXT);
    fprintf(f, "# subject: %s\n", GS_SUBJECT);
    fprintf(f, "# golfer: %s\n", GS_GOLFER);
    fprintf(f, "# club: %s\n", GS_CLUB);
    fprintf(f, "# note: impedance control, golfswing codegen C loop (%s)\n", mode);
    fprintf(f, "# b_m: %s\n", GS_B_M_TEXT);
    fprintf(f, "# ms_kg: %s\n", GS_MS_KG_TEXT);
    fprintf(f, "# theta_counts_per_rev: %d\n", GS_THETA_COUNTS_PER_REV);
    fprintf(f, "# beta_counts_per_rev: %d\n", GS_BETA_COUNTS_PER_REV);
    /* tau1 of a row is the driver's torque averaged over the period that ends at the row */
    fprintf(f, "# tau1_sampling: averaged\n");
    /* the force samples as the backend delivers them (the SIL plant: the impedance file's) */
    fprintf(f, "# force_sampling: %s\n", GS_FORCE_SAMPLING);
    /* theta, beta are the counts times the angle per count: their quantiser is the counters' */
    fprintf(f, "# angle_quantiser: %s\n", angle_quantiser ? angle_quantiser : "unknown");
    fprintf(f, "# stop_reason: %s\n", gs_reason_name(rep->reason));
    fprintf(f, "# stop_code: %lld\n", (long long)rep->reason);
    fprintf(f, "# stop_tick: %lld\n", (long long)rep->stop_tick);
    fprintf(f, "# stop_channel: %s\n", gs_channel_name(rep->channel));
    fprintf(f, "# ticks_run: %lld\n", (long long)rep->ticks_run);
    fprintf(f, "# deadline_misses: %lld\n", (long long)rep->deadline_misses);
    fprintf(f, "# max_missed_streak: %lld\n", (long long)rep->max_streak);
    fprintf(f, "t,theta,beta,tau1,omega_ref,Fn,TX,TY\n");
    for (int64_t i = 0; i < rep->n_logged; ++i) {
        const gs_row *r = &rows[i];
        double theta, beta;
        angles(r, &theta, &beta);
        /* 17 significant digits: every double round-trips */
        fprintf(f, "%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g\n", GS_TS * (double)r->tick, theta, beta,
                r->v[GS_CH_TAU1], r->omega_ref, r->v[GS_CH_FN], r->v[GS_CH_TX], r->v[GS_CH_TY]);
    }
    return fclose(f) == 0 ? 0 : -1;
}
