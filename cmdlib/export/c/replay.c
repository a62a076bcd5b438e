/*
 * replay.c: step the exported controller through a recorded trace and time every step.
 *
 *   ./replay TRACE OUT
 *
 * TRACE (text):  "cmd-trace 1", then "N REPEATS RUN_LENGTH", then N lines of CMD_NSTATE state values
 *                followed by CMD_NBLK * CMD_NPOSE preview values (r_{k+1} first), any
 *                strtod format (cmdlib writes hexadecimal floats, exact).
 * OUT (text):    "cmd-replay 1", "N REPEATS", then one line per step: the CMD_NU torques
 *                (hexadecimal), status, iterations, in_mas, used_safe_action, clipped,
 *                fallback, hinted, excess, cost, and the step's wall-clock time in ns for
 *                every repeat.
 *
 * The steps are replayed REPEATS times, each time from a reset controller (as a closed loop
 * starts; with RUN_LENGTH > 0 also before every RUN_LENGTH-th step), after one untimed step; a
 * step's time is read with clock_gettime(CLOCK_MONOTONIC) around cmd_mpc_step.  Exit status 0,
 * or 1 with one line on stderr.
 */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "cmd_mpc.h"
#include "cmd_mpc_data.h"

#define NIN (CMD_NSTATE + CMD_NBLK * CMD_NPOSE)

static int fail(const char *what, const char *detail)
{
    fprintf(stderr, "replay: %s%s%s\n", what, detail ? ": " : "", detail ? detail : "");
    return 1;
}

static long long ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (long long)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

int main(int argc, char **argv)
{
    FILE *f;
    char magic[32];
    int version, n, repeats, run_length, k, r, i, flag;
    c_float *in, *u;
    cmd_mpc_info *info;
    long long *t;
    if (argc != 3) return fail("usage: replay TRACE OUT", NULL);
    if (!(f = fopen(argv[1], "r"))) return fail("cannot read", argv[1]);
    if (fscanf(f, "%31s %d %d %d %d", magic, &version, &n, &repeats, &run_length) != 5
        || strcmp(magic, "cmd-trace") || version != 1 || n < 1 || repeats < 1 || run_length < 0)
        return fail("not a cmd-trace 1 file", argv[1]);
    in = malloc(sizeof *in * (size_t)n * NIN);
    u = malloc(sizeof *u * (size_t)n * CMD_NU);
    info = malloc(sizeof *info * (size_t)n);
    t = malloc(sizeof *t * (size_t)n * repeats);
    if (!in || !u || !info || !t) return fail("out of memory", NULL);
    for (k = 0; k < n * NIN; k++) {
        char word[64];
        if (fscanf(f, "%63s", word) != 1) return fail("trace ends early", argv[1]);
        in[k] = (c_float)strtod(word, NULL);
    }
    fclose(f);
    if ((flag = cmd_mpc_init()) != 0) return fail("cmd_mpc_init failed", NULL);
    {
        c_float u0[CMD_NU];
        cmd_mpc_step(in, in + CMD_NSTATE, u0, NULL);    /* untimed: first touch of the data */
    }
    for (r = 0; r < repeats; r++) {
        for (k = 0; k < n; k++) {
            const c_float *x = in + (size_t)k * NIN;
            cmd_mpc_info scratch;
            c_float u_scratch[CMD_NU];
            long long t0;
            if (k == 0 || (run_length > 0 && k % run_length == 0)) cmd_mpc_reset();
            t0 = ns();
            cmd_mpc_step(x, x + CMD_NSTATE, r ? u_scratch : u + (size_t)k * CMD_NU, r ? &scratch : info + k);
            t[(size_t)k * repeats + r] = ns() - t0;
        }
    }
    if (!(f = fopen(argv[2], "w"))) return fail("cannot write", argv[2]);
    fprintf(f, "cmd-replay 1\n%d %d\n", n, repeats);
    for (k = 0; k < n; k++) {
        const cmd_mpc_info *s = info + k;
        for (i = 0; i < CMD_NU; i++) fprintf(f, "%a ", (double)u[(size_t)k * CMD_NU + i]);
        fprintf(f, "%d %d %d %d %d %d %d %a %a", s->status, s->iterations, s->in_mas, s->used_safe_action,
                s->clipped, s->fallback, s->hinted, (double)s->excess, (double)s->cost);
        for (r = 0; r < repeats; r++) fprintf(f, " %lld", t[(size_t)k * repeats + r]);
        fputc('\n', f);
    }
    if (fclose(f)) return fail("cannot write", argv[2]);
    free(in); free(u); free(info); free(t);
    return 0;
}
