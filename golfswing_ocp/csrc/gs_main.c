/* gs_sil: one software-in-the-loop swing through the 1 kHz loop, its log and its timing.
 *
 *   gs_sil --log FILE [--force] [--realtime] [--ticks N] [--timing FILE] [--mlock] [--fifo PRIO]
 *          [--cpu N] [--fault KIND:CHANNEL:TICK[:VALUE]]...
 *
 * The controller runs the swing (GS_RUN_TICKS ticks, the target file's run.duration_s) and then
 * commands 0 with the brake; the loop keeps its period to the end of the run, --ticks N
 * (default GS_RUN_TICKS, at most GS_MAX_TICKS), so that a longer run measures the timing.
 * --log is required: the run's golfswing-log/1 file is written only where the user says, and an
 * existing FILE (or --timing FILE) is replaced only with --force. --realtime sleeps with
 * clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME), with the thread's timer slack at 1 ns on
 * Linux (default: virtual clock, as fast as it computes). --mlock locks all memory (mlockall),
 * --fifo runs under SCHED_FIFO at PRIO, --cpu pins the process to one CPU: what a robot's run
 * needs (the last two usually need root or CAP_SYS_NICE). --fault injects a sensor fault of the
 * SIL backend (gs_sil.h): KIND nan, offset (VALUE: counts, N or N m added), stuck or io_error,
 * at a TICK the envelope checks (below both --ticks and GS_RUN_TICKS; a later one is refused).
 *
 * Every option is checked in full before anything is allocated or written. Exit status: 0 the
 * run ended without a fault (swing_complete, or short_run when --ticks ends before the swing),
 * 1 a safe stop, 2 bad usage or a failed set-up (a message on stderr).
 */
#define _GNU_SOURCE

#include <errno.h>
#include <limits.h>
#include <math.h>
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>
#ifdef __linux__
#include <sys/prctl.h>
#endif

#include "gs_generated.h"
#include "gs_config.h"
#include "gs_sil.h"

#define GS_MAX_FAULTS 16

static const char usage[] =
    "usage: gs_sil --log FILE [--force] [--realtime] [--ticks N] [--timing FILE] [--mlock] [--fifo PRIO]\n"
    "              [--cpu N] [--fault KIND:CHANNEL:TICK[:VALUE]]...\n";

static int cmp_i64(const void *a, const void *b)
{
    const int64_t x = *(const int64_t *)a, y = *(const int64_t *)b;
    return (x > y) - (x < y);
}

/* p50, p99 and max of the wake-up latency (wake - release), in us */
static void print_latency(const int64_t *wake, const int64_t *rel, int64_t n)
{
    if (n < 1) return;
    int64_t *lat = malloc((size_t)n * sizeof *lat);
    if (!lat) {
        fprintf(stderr, "gs_sil: no memory for the latency statistics\n");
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

/* ---------------------------------------------------------------------------------------- */
/* Parsing: every option in full, a message for every refusal                               */
/* ---------------------------------------------------------------------------------------- */
/* A whole decimal number in lo..hi: an optional '-', digits, nothing else. Returns 0, -1 (not
 * a number) or -2 (out of range), each after its message. */
static int parse_int(const char *opt, const char *text, long long lo, long long hi, long long *out)
{
    const char *digits = text[0] == '-' ? text + 1 : text;
    char *end = NULL;
    errno = 0;
    const long long v = (digits[0] >= '0' && digits[0] <= '9') ? strtoll(text, &end, 10) : 0;
    if (end == NULL || *end != '\0') {
        fprintf(stderr, "gs_sil: %s '%s': not a whole number\n", opt, text);
        return -1;
    }
    if (errno == ERANGE || v < lo || v > hi) {
        fprintf(stderr, "gs_sil: %s %s: out of range %lld..%lld\n", opt, text, lo, hi);
        return -2;
    }
    *out = v;
    return 0;
}

static int parse_fault(const char *text, gs_fault *f)
{
    static const char *const kinds[] = {"", "nan", "offset", "stuck", "io_error"};
    char buf[128];
    if (strlen(text) >= sizeof buf) {
        fprintf(stderr, "gs_sil: --fault '%.40s...': too long\n", text);
        return -1;
    }
    strcpy(buf, text);
    char *kind = buf, *channel = strchr(kind, ':'), *tick = channel ? strchr(channel + 1, ':') : NULL;
    char *value = tick ? strchr(tick + 1, ':') : NULL;
    if (!channel || !tick) {
        fprintf(stderr, "gs_sil: --fault '%s': expected KIND:CHANNEL:TICK[:VALUE]\n", text);
        return -1;
    }
    *channel++ = '\0', *tick++ = '\0';
    if (value) *value++ = '\0';
    memset(f, 0, sizeof *f);
    for (int64_t k = GS_FAULT_NAN; k <= GS_FAULT_IO; ++k)
        if (!strcmp(kind, kinds[k])) f->kind = k;
    if (!f->kind) {
        fprintf(stderr, "gs_sil: --fault '%s': unknown kind '%s' (nan, offset, stuck, io_error)\n", text, kind);
        return -1;
    }
    f->channel = -1;
    for (int64_t c = 0; c < GS_NCH; ++c)
        if (!strcmp(channel, gs_channel_name(c))) f->channel = c;
    if (f->channel < 0) {
        fprintf(stderr, "gs_sil: --fault '%s': unknown channel '%s' (theta_counts, beta_counts, Fn, TX, TY, tau1)\n",
                text, channel);
        return -1;
    }
    long long t;
    if (parse_int("--fault TICK", tick, 0, GS_MAX_TICKS - 1, &t) != 0) return -1;
    f->tick = t;
    if ((f->kind == GS_FAULT_OFFSET) != (value != NULL)) {
        fprintf(stderr, "gs_sil: --fault '%s': %s\n", text,
                value ? "only an offset takes a VALUE" : "an offset needs its VALUE (KIND:CHANNEL:TICK:VALUE)");
        return -1;
    }
    if (value) {
        char *end = NULL;
        errno = 0;
        f->value = strtod(value, &end);
        if (end == value || *end != '\0' || errno == ERANGE || !isfinite(f->value)) {
            fprintf(stderr, "gs_sil: --fault '%s': VALUE '%s' is not a finite number\n", text, value);
            return -1;
        }
    }
    return 0;
}

/* An output file, checked before any work: its folder exists and is writable, it is no
 * directory, and an existing file is replaced only with --force. Nothing is created here. */
static int check_output(const char *opt, const char *path, int force)
{
    struct stat st;
    if (path[0] == '\0') {
        fprintf(stderr, "gs_sil: %s: an empty file name\n", opt);
        return -1;
    }
    if (stat(path, &st) == 0) {
        if (S_ISDIR(st.st_mode)) {
            fprintf(stderr, "gs_sil: %s %s: is a directory, not a file name\n", opt, path);
            return -1;
        }
        if (!force) {
            fprintf(stderr, "gs_sil: %s %s: the file exists (give --force to replace it)\n", opt, path);
            return -1;
        }
        if (access(path, W_OK) != 0) {
            fprintf(stderr, "gs_sil: %s %s: cannot replace it: %s\n", opt, path, strerror(errno));
            return -1;
        }
        return 0;
    }
    if (errno != ENOENT) {
        fprintf(stderr, "gs_sil: %s %s: %s\n", opt, path, strerror(errno));
        return -1;
    }
    /* the folder: everything up to the last '/' ("." without one) */
    char dir[4096];
    const char *slash = strrchr(path, '/');
    const size_t len = slash ? (size_t)(slash - path) : 1;
    if (len >= sizeof dir) {
        fprintf(stderr, "gs_sil: %s %s: the path is too long\n", opt, path);
        return -1;
    }
    if (!slash) strcpy(dir, ".");
    else if (len == 0) strcpy(dir, "/");
    else memcpy(dir, path, len), dir[len] = '\0';
    if (stat(dir, &st) != 0 || !S_ISDIR(st.st_mode)) {
        fprintf(stderr, "gs_sil: %s %s: the folder %s does not exist\n", opt, path, dir);
        return -1;
    }
    if (access(dir, W_OK | X_OK) != 0) {
        fprintf(stderr, "gs_sil: %s %s: the folder %s is not writable\n", opt, path, dir);
        return -1;
    }
    return 0;
}

typedef struct {
    gs_sil_options opt;
    gs_fault faults[GS_MAX_FAULTS];
    const char *fault_text[GS_MAX_FAULTS];
    const char *log_path, *timing_path;
    int force, lock, help;
    long long fifo, cpu;
} cli_args;

static int parse_args(int argc, char **argv, cli_args *a)
{
    memset(a, 0, sizeof *a);
    a->opt.n_ticks = GS_RUN_TICKS;
    a->cpu = -1;
    for (int i = 1; i < argc; ++i) {
        const char *o = argv[i];
        if (!strcmp(o, "--help") || !strcmp(o, "-h")) {
            a->help = 1;
            return 0;
        }
        if (!strcmp(o, "--realtime")) a->opt.realtime = 1;
        else if (!strcmp(o, "--mlock")) a->lock = 1;
        else if (!strcmp(o, "--force")) a->force = 1;
        else if (!strcmp(o, "--ticks") || !strcmp(o, "--log") || !strcmp(o, "--timing") || !strcmp(o, "--fifo") ||
                 !strcmp(o, "--cpu") || !strcmp(o, "--fault")) {
            if (i + 1 >= argc) {
                fprintf(stderr, "gs_sil: %s needs a value\n%s", o, usage);
                return -1;
            }
            const char *v = argv[++i];
            long long n;
            if (!strcmp(o, "--ticks")) {
                const int r = parse_int(o, v, 1, GS_MAX_TICKS, &n);
                if (r == -2 && v[0] != '-')
                    fprintf(stderr, "gs_sil: the most ticks a run takes is GS_MAX_TICKS (gs_config.h): %.0f s at "
                                    "the loop's rate, 24 bytes of timing a tick\n", (double)GS_MAX_TICKS * GS_TS);
                if (r != 0) return -1;
                a->opt.n_ticks = n;
            } else if (!strcmp(o, "--log")) {
                a->log_path = v;
            } else if (!strcmp(o, "--timing")) {
                a->timing_path = v;
            } else if (!strcmp(o, "--fifo")) {
                const int lo = sched_get_priority_min(SCHED_FIFO), hi = sched_get_priority_max(SCHED_FIFO);
                if (parse_int(o, v, lo, hi, &n) != 0) return -1; /* the message names the range */
                a->fifo = n;
            } else if (!strcmp(o, "--cpu")) {
                const long conf = sysconf(_SC_NPROCESSORS_CONF);
                const long long hi = (conf > 0 && conf <= CPU_SETSIZE ? conf : CPU_SETSIZE) - 1;
                if (parse_int(o, v, LLONG_MIN, LLONG_MAX, &n) != 0) return -1;
                if (n < 0 || n > hi) { /* a CPU this machine does not have: say which it has */
                    fprintf(stderr, "gs_sil: --cpu %s: no such CPU: this machine has %lld (0..%lld); pin to one "
                                    "of them, e.g. the last, --cpu %lld, or leave --cpu out (the scheduler "
                                    "chooses)\n", v, hi + 1, hi, hi);
                    return -1;
                }
                a->cpu = n;
            } else {
                if (a->opt.n_faults >= GS_MAX_FAULTS) {
                    fprintf(stderr, "gs_sil: --fault: at most %d faults\n", GS_MAX_FAULTS);
                    return -1;
                }
                if (parse_fault(v, &a->faults[a->opt.n_faults]) != 0) return -1;
                a->fault_text[a->opt.n_faults++] = v;
            }
        } else {
            fprintf(stderr, "gs_sil: unknown argument '%s'\n%s", o, usage);
            return -1;
        }
    }
    if (!a->log_path) {
        fprintf(stderr, "gs_sil: give --log FILE, where to write the run's golfswing-log/1 file\n%s", usage);
        return -1;
    }
    if (check_output("--log", a->log_path, a->force) != 0) return -1;
    if (a->timing_path) {
        if (!strcmp(a->timing_path, a->log_path)) {
            fprintf(stderr, "gs_sil: --timing %s: the same file as --log\n", a->timing_path);
            return -1;
        }
        if (check_output("--timing", a->timing_path, a->force) != 0) return -1;
    }
    /* a fault at a tick whose sample the envelope never checks would silently not happen: the
     * envelope checks the controller's ticks only (the swing, and no more than the run's) */
    const int64_t checked = a->opt.n_ticks < GS_RUN_TICKS ? a->opt.n_ticks : GS_RUN_TICKS;
    for (int64_t i = 0; i < a->opt.n_faults; ++i) {
        if (a->faults[i].tick >= checked) {
            fprintf(stderr,
                    "gs_sil: --fault '%s': tick %lld is beyond the run: the envelope checks ticks 0..%lld "
                    "(the swing is %d ticks, GS_RUN_TICKS; this run %lld, --ticks)\n",
                    a->fault_text[i], (long long)a->faults[i].tick, (long long)(checked - 1), GS_RUN_TICKS,
                    (long long)a->opt.n_ticks);
            return -1;
        }
    }
    a->opt.faults = a->faults;
    a->opt.log_path = a->log_path;
    return 0;
}

/* ---------------------------------------------------------------------------------------- */
/* The process set-up of a real-time run                                                    */
/* ---------------------------------------------------------------------------------------- */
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
            const int err = errno;
            fprintf(stderr, "gs_sil: --cpu %d: sched_setaffinity: %s%s\n", cpu, strerror(err),
                    err == EINVAL ? " (the CPU is offline or outside this process's allowed set: its cpuset, "
                                    "container limit or taskset; `taskset -pc $$` lists the allowed ones)" : "");
            return -1;
        }
    }
    if (fifo > 0) {
        struct sched_param sp = {.sched_priority = fifo};
        if (sched_setscheduler(0, SCHED_FIFO, &sp) != 0) {
            fprintf(stderr, "gs_sil: --fifo %d: sched_setscheduler: %s\n", fifo, strerror(errno));
            return -1;
        }
    }
    return 0;
}

int main(int argc, char **argv)
{
    cli_args a;
    if (parse_args(argc, argv, &a) != 0) return 2;
    if (a.help) {
        printf("%sthe swing: %d ticks; --ticks N: 1..%d (GS_MAX_TICKS); exit 0 swing_complete or short_run, "
               "1 a safe stop, 2 bad usage\n",
               usage, GS_RUN_TICKS, GS_MAX_TICKS);
        return 0;
    }
    /* the run's memory, before the set-up locks it (n_ticks is at most GS_MAX_TICKS) */
    const size_t n = (size_t)a.opt.n_ticks;
    int64_t *wake = calloc(n, sizeof *wake), *done = calloc(n, sizeof *done), *rel = calloc(n, sizeof *rel);
    int code = 2;
    if (!wake || !done || !rel) {
        fprintf(stderr, "gs_sil: no memory for %lld ticks of timing\n", (long long)a.opt.n_ticks);
        goto out;
    }
    if (setup_realtime((int)a.opt.realtime, a.lock, (int)a.fifo, (int)a.cpu) != 0) goto out;
    a.opt.wake_ns = wake, a.opt.done_ns = done, a.opt.release_ns = rel;

    gs_report rep;
    const int status = gs_sil_run(&a.opt, &rep);
    if (status < 0) {
        fprintf(stderr, "gs_sil: the run failed (no memory, or writing %s: %s)\n", a.log_path, strerror(errno));
        goto out;
    }
    printf("%s emulating %s: %s (code %lld) at tick %lld, channel %s; %lld rows logged to %s; %lld ticks run\n",
           GS_SUBJECT, GS_GOLFER, gs_reason_name(rep.reason), (long long)rep.reason, (long long)rep.stop_tick,
           gs_channel_name(rep.channel), (long long)rep.n_logged, a.log_path, (long long)rep.ticks_run);
    printf("deadline misses: %lld (longest streak %lld, deadline %lld us)\n", (long long)rep.deadline_misses,
           (long long)rep.max_streak, (long long)(GS_DEADLINE_NS / 1000));
    if (a.opt.realtime) print_latency(wake, rel, rep.ticks_run);
    if (a.timing_path && write_timing(a.timing_path, rel, wake, done, rep.ticks_run) != 0) {
        fprintf(stderr, "gs_sil: writing %s: %s\n", a.timing_path, strerror(errno));
        goto out;
    }
    code = status;
out:
    free(wake), free(done), free(rel);
    return code;
}
