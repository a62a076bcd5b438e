/*
 * cmd_mpc.c: the online step of the dual-mode MPC (see cmd_mpc.h), written by cmdlib.export.
 *
 * This file is the same for every design; the design's numbers are in cmd_mpc_data.c.  Each
 * block mirrors a part of cmdlib's Python controller, which stays the specification:
 *   load and check the point z = [x; r]        DualModeMPC._load
 *   b, the MAS test, the control law (32)      DualModeMPC.step
 *   warm solve, verification, cold re-solve    cmdlib.qp.daqp.DAQPWarmSolver
 *   the stored working sets                    cmdlib.controller.start_table.StartTable
 *   the safe action                            DualModeMPC._safe_w
 */
#ifdef CMD_MPC_TIMING
#define _POSIX_C_SOURCE 199309L
#include <time.h>
#endif
#include <math.h>
#include <string.h>

#include "api.h"
#include "utils.h"
#include "cmd_mpc.h"
#include "cmd_mpc_data.h"

#if defined(DAQP_SINGLE_PRECISION) != CMD_EXPORT_SINGLE
#error "cmd_mpc_data.c was exported for the other precision (see DAQP_SINGLE_PRECISION in the Makefile)"
#endif

/* ------------------------------------------------------------------ DAQP workspace */
/* The buffers DAQP's setup_daqp would allocate (allocate_daqp_workspace, _ldp), static. */
#define WS_N (CMD_NW + 1)
static DAQPSettings settings;
static DAQPWorkspace work;
static DAQPProblem qp;
static c_float ws_lam[WS_N], ws_lam_star[WS_N], ws_D[WS_N], ws_xldl[WS_N], ws_zldl[WS_N];
static c_float ws_L[WS_N * (WS_N + 1) / 2];
static c_float ws_u[CMD_NW], ws_xold[CMD_NW];
static int ws_WS[WS_N], ws_prox_mask[CMD_NW];
static c_float ws_scaling[CMD_M], ws_M[CMD_NW * CMD_M], ws_Mu[CMD_M], ws_dupper[CMD_M], ws_dlower[CMD_M];
static c_float ws_Rinv[WS_N * CMD_NW / 2];
static int ws_sense[CMD_M];
static int zero_sense[CMD_M], start_sense[CMD_M];
static c_float b_upper[CMD_M], b_lower[CMD_M];     /* the QP's b (upper bounds); -inf */
static c_float res_x[CMD_NW], res_lam[CMD_M];
static int ready;                                   /* a set-up workspace (Python: _model is not None) */

/* ------------------------------------------------------------------ controller state */
static c_float z[CMD_NZ];                           /* [x; r_{k+1}; ...; r_{k+n_r+1}] */
static c_float b[CMD_M], w[CMD_NW];
static c_float prev_w[CMD_NW], prev_r[CMD_NRP];
static int has_prev, prev_is_zero;                  /* _prev_w is None / is the zero vector */
static c_float u_last[CMD_NU];                      /* returned on bad input */
static int initialised;

/* Fresh workspace for the loaded b: what DAQPWarmSolver._setup does with a new daqp.Model. */
static int setup_workspace(void)
{
    int i, flag;
    memset(&work, 0, sizeof work);                  /* daqp.Model allocates it with calloc */
    daqp_default_settings(&settings);
    settings.primal_tol = CMD_PRIMAL_TOL;           /* cmdlib.qp.DAQPSettings.daqp_dict() */
    settings.dual_tol = CMD_DUAL_TOL;
    settings.iter_limit = CMD_ITER_LIMIT;
    settings.eps_prox = CMD_EPS_PROX;
    work.settings = &settings;
    /* allocate_daqp_workspace(work, n, 0) */
    work.n = CMD_NW;
    work.lam = ws_lam; work.lam_star = ws_lam_star; work.WS = ws_WS;
    work.D = ws_D; work.xldl = ws_xldl; work.zldl = ws_zldl; work.L = ws_L;
    memset(ws_u, 0, sizeof ws_u);
    work.u = ws_u; work.x = work.u; work.xold = ws_xold;
    memset(ws_prox_mask, 0, sizeof ws_prox_mask);
    work.prox_mask = ws_prox_mask;
    work.outer_iter = 1;
    reset_daqp_workspace(&work);
    /* allocate_daqp_ldp(work, n, m, 0, H given, no f) */
    work.scaling = ws_scaling; work.M = ws_M; work.Mu = ws_Mu;
    work.dupper = ws_dupper; work.dlower = ws_dlower; work.sense = ws_sense; work.Rinv = ws_Rinv;
    for (i = 0; i < CMD_M; i++) b_lower[i] = -DAQP_INF;
    qp.n = CMD_NW; qp.m = CMD_M; qp.ms = 0;
#if CMD_EXPORT_SINGLE
    /* float cannot factorise 2H (its condition number is far beyond 1/FLT_EPSILON): DAQP takes
       the factor R computed in double (problem_type 2: H given as R, packed by rows) */
    qp.H = (c_float *)cmd_R; qp.problem_type = 2;
#else
    qp.H = (c_float *)cmd_H2; qp.problem_type = 0;  /* factorised here, as the Python package does */
#endif
    qp.f = NULL; qp.A = (c_float *)cmd_Fw;
    qp.bupper = b_upper; qp.blower = b_lower; qp.sense = zero_sense;
    qp.break_points = NULL; qp.nh = 0;
    /* setup_daqp_ldp: form the LDP */
    flag = daqp_update_ldp(DAQP_UPDATE_M | DAQP_UPDATE_d | DAQP_UPDATE_sense | DAQP_UPDATE_Rinv, &work, &qp);
    if (flag >= 0 && work.n_prox > 0) flag = DAQP_EXIT_NONCONVEX;  /* 2H > 0 was checked at export */
    ready = flag >= 0;
    return flag < 0 ? flag : 1;
}

int cmd_mpc_init(void)
{
    int flag;
    memset(b_upper, 0, sizeof b_upper);
    memset(u_last, 0, sizeof u_last);
    flag = setup_workspace();
    initialised = 1;
    cmd_mpc_reset();
    return ready ? 0 : flag;
}

void cmd_mpc_reset(void)
{
    has_prev = 0;
    prev_is_zero = 0;
    /* DAQPWarmSolver.reset: clear the working set, or rebuild a workspace that is not usable */
    qp.sense = zero_sense;
    if (!ready || daqp_update_ldp(DAQP_UPDATE_sense, &work, &qp) < 0) setup_workspace();
}

/* ------------------------------------------------------------------ small linear algebra */
static c_float dot(const c_float *a, const c_float *x, int n)
{
    c_float s = 0;
    int j;
    for (j = 0; j < n; j++) s += a[j] * x[j];
    return s;
}

#if CMD_EXPORT_SINGLE
/* w' H w = |R w|^2 / 2 with 2H = R'R (R packed by rows, computed in double at export) */
static c_float quadratic(const c_float *v)
{
    c_float s = 0;
    int i, disp;
    for (i = 0, disp = 0; i < CMD_NW; disp += CMD_NW - i, i++) {
        c_float ri = dot(cmd_R + disp, v + i, CMD_NW - i);
        s += ri * ri;
    }
    return (c_float)0.5 * s;
}
#else
/* w' H w with H = (2H) / 2 (exact: scaling by 2 is exact) */
static c_float quadratic(const c_float *v)
{
    c_float s = 0;
    int i;
    for (i = 0; i < CMD_NW; i++) s += v[i] * dot(cmd_H2 + (size_t)i * CMD_NW, v, CMD_NW);
    return (c_float)0.5 * s;
}
#endif

static int status_of(int exitflag)
{
    switch (exitflag) {
    case 1: case 2: return CMD_OPTIMAL;
    case -1: return CMD_INFEASIBLE;
    case -3: return CMD_UNBOUNDED;
    case -4: return CMD_ITERATION_LIMIT;
    case -7: return CMD_TIME_LIMIT;
    default: return CMD_NUMERICAL_ERROR;
    }
}

/* ------------------------------------------------------------------ stored working sets */
#if CMD_NT > 0
/* The stored working set nearest z (StartTable.working_set) into start_sense; 0 beyond the radius. */
static int table_hint(void)
{
    c_float q[CMD_NZ], current[CMD_NY];
    float q32[CMD_NZ], best = INFINITY;
    c_float dist = 0;
    int i, j, k, bi = 0;
    for (i = 0; i < CMD_NZ; i++) q[i] = z[i];
    for (j = 0; j < CMD_NY; j++) {                       /* relative_point */
        current[j] = q[cmd_tab_pose[j]];
        q[cmd_tab_pose[j]] = 0;
    }
    for (k = CMD_NX; k < CMD_NZ; k += CMD_NY)
        for (j = 0; j < CMD_NY; j++) q[k + j] -= current[j];
    for (i = 0; i < CMD_NZ; i++) {
        q[i] /= cmd_tab_scale[i];
        q32[i] = (float)q[i];
    }
    for (i = 0; i < CMD_NT; i++) {                       /* nearest: |p|^2 - 2 p.q in float */
        const c_float *p = cmd_tab_points + (size_t)i * CMD_NZ;
        float acc = 0, s;
        for (j = 0; j < CMD_NZ; j++) acc += (float)p[j] * q32[j];
        s = cmd_tab_sq[i] - 2.0f * acc;
        if (s < best) { best = s; bi = i; }
    }
    for (j = 0; j < CMD_NZ; j++) {                       /* its exact distance */
        c_float d = cmd_tab_points[(size_t)bi * CMD_NZ + j] - q[j];
        dist += d * d;
    }
    if (!(sqrt(dist) <= CMD_TAB_RADIUS)) return 0;
    for (i = 0; i < CMD_M; i++)
        start_sense[i] = (cmd_tab_active[(size_t)bi * CMD_NT_BYTES + (i >> 3)] >> (i & 7)) & 1;
    return 1;
}
#endif

/* ------------------------------------------------------------------ the QP */
/* DAQPWarmSolver._outcome: accept (x, lam) only if it is optimal for the loaded b. */
static int outcome(const DAQPResult *res, c_float *fval)
{
    c_float gap = 0, worst = -INFINITY;
    int i;
    if (status_of(res->exitflag) != CMD_OPTIMAL) return status_of(res->exitflag);
    *fval = quadratic(res_x);
    for (i = 0; i < CMD_M; i++) {
        c_float r = dot(cmd_Fw + (size_t)i * CMD_NW, res_x, CMD_NW) - b_upper[i];
        c_float v = r - cmd_row_tol[i];
        gap += res_lam[i] * r;
        if (v > worst || v != v) worst = v;
    }
    if (!(worst <= 0)) return CMD_VERIFICATION_FAILED;
    if (!(fabs(gap) <= CMD_GAP_RTOL * (1 + fabs(*fval)))) return CMD_VERIFICATION_FAILED;
    return CMD_OPTIMAL;
}

/* DAQPWarmSolver._solve_loaded for b_upper (hint: start from start_sense). */
static int solve(int hint, c_float *fval, cmd_mpc_info *info)
{
    DAQPResult res;
    int flag, status;
    res.x = res_x;
    res.lam = res_lam;
    info->iterations = 0;
    if (ready) {
        if (hint) qp.sense = start_sense;
        flag = daqp_update_ldp(hint ? DAQP_UPDATE_d | DAQP_UPDATE_sense : DAQP_UPDATE_d, &work, &qp);
        if (flag >= 0) {
            daqp_solve(&res, &work);
            info->iterations = res.iter;
            info->daqp_exitflag = res.exitflag;
            status = outcome(&res, fval);
            if (status == CMD_OPTIMAL) return status;
        }
        info->fallback = 1;
    }
    flag = setup_workspace();                           /* cold, from a fresh workspace */
    if (!ready) {
        info->daqp_exitflag = flag;
        return status_of(flag);
    }
    daqp_solve(&res, &work);
    info->iterations += res.iter;
    info->daqp_exitflag = res.exitflag;
    return outcome(&res, fval);
}

/* DualModeMPC._safe_w: the previous plan shifted (c_inf appended), slacks minimal. */
static void safe_w(void)
{
    c_float c_prev[CMD_NCHAT];
    int i, j, k;
    memset(w, 0, sizeof w);
    if (has_prev) {
        for (i = 0; i < CMD_NCHAT; i++)
            c_prev[i] = prev_w[i] + dot(cmd_Lr + (size_t)i * CMD_NRP, prev_r, CMD_NRP);
        for (i = 0; i < CMD_NCHAT - CMD_NU; i++) w[i] = c_prev[i + CMD_NU];
        for (i = CMD_NCHAT - CMD_NU; i < CMD_NCHAT; i++)
            w[i] = CMD_USE_CINF ? prev_w[CMD_W_CINF + i - (CMD_NCHAT - CMD_NU)] : 0;
        for (i = 0; i < CMD_NCHAT; i++) w[i] -= dot(cmd_Lr + (size_t)i * CMD_NRP, z + CMD_NX, CMD_NRP);
        for (i = CMD_W_CINF; i < CMD_W_S; i++) w[i] = prev_w[i];
    }
    for (j = 0; j < CMD_NS; j++) {
        c_float s = 0;
        for (k = cmd_slack_ptr[j]; k < cmd_slack_ptr[j + 1]; k++) {
            int row = cmd_slack_rows[k];
            c_float viol = dot(cmd_Fw + (size_t)row * CMD_NW, w, CMD_W_S) - b[row];
            if (viol > s) s = viol;
        }
        w[CMD_W_S + j] = s;
    }
}

/* ------------------------------------------------------------------ the step */
#ifdef CMD_MPC_TIMING
static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}
#endif

/* z = [x; r] from the full state and the pose preview (DualModeMPC._load); 0 if not finite. */
static int load(const c_float *state, const c_float *preview)
{
    int i, k;
    for (i = 0; i < CMD_NSTATE; i++) if (!isfinite(state[i])) return 0;
    for (i = 0; i < CMD_NBLK * CMD_NPOSE; i++) if (!isfinite(preview[i])) return 0;
    for (i = 0; i < CMD_NX; i++) z[i] = state[cmd_state_index[i]];
    for (k = 0; k < CMD_NBLK; k++)
        for (i = 0; i < CMD_NY; i++) z[CMD_NX + k * CMD_NY + i] = preview[k * CMD_NPOSE + cmd_ref_column[i]];
    return 1;
}

int cmd_mpc_step(const c_float *state, const c_float *preview, c_float *u, cmd_mpc_info *out)
{
    cmd_mpc_info scratch, *info = out ? out : &scratch;
    c_float bmin = INFINITY, excess = -INFINITY, cost = 0;
    int i, ok, status = CMD_OPTIMAL;
#ifdef CMD_MPC_TIMING
    double t0 = now(), t1 = t0, t2 = t0;
#endif
    memset(info, 0, sizeof *info);
    if (!initialised) {
        memset(u, 0, CMD_NU * sizeof *u);
        return info->status = CMD_NOT_INITIALISED;
    }
    if (!load(state, preview)) {
        memcpy(u, u_last, sizeof u_last);
        return info->status = CMD_BAD_INPUT;
    }
    for (i = 0; i < CMD_M; i++) {                        /* b = t - F_z z */
        b[i] = cmd_t[i] - dot(cmd_Fz + (size_t)i * CMD_NZ, z, CMD_NZ);
        if (b[i] < bmin) bmin = b[i];
    }
    info->in_mas = bmin >= -CMD_IN_MAS_TOL;
    if (info->in_mas) {                                  /* w = 0 is the optimum: no QP */
        memset(w, 0, sizeof w);
        prev_is_zero = 1;
    } else {
        int hint = 0;
#if CMD_NT > 0
        if (!has_prev || prev_is_zero) hint = table_hint();   /* no working set of a previous QP */
#endif
        info->hinted = hint;
        memcpy(b_upper, b, sizeof b);
#ifdef CMD_MPC_TIMING
        t1 = now();
#endif
        status = solve(hint, &cost, info);
#ifdef CMD_MPC_TIMING
        t2 = now();
#endif
        ok = status == CMD_OPTIMAL;
        if (ok) {
            c_float sum = 0;
            for (i = 0; i < CMD_NW; i++) sum += res_x[i];
            ok = isfinite(sum);
        }
        if (ok) {
            memcpy(w, res_x, sizeof w);
        } else {
            safe_w();
            cost = quadratic(w);
            info->used_safe_action = 1;
        }
        prev_is_zero = 0;
    }
    for (i = 0; i < CMD_NU; i++) {                       /* u = -K x + P r + c_hat_0   (32) */
        c_float a;
        u[i] = dot(cmd_Uz + (size_t)i * CMD_NZ, z, CMD_NZ) + w[i];
        a = fabs(u[i]);
        if (a > excess) excess = a;
    }
    excess -= CMD_TAU;
    if (excess > 0)
        for (i = 0; i < CMD_NU; i++) u[i] = u[i] > CMD_TAU ? CMD_TAU : (u[i] < -CMD_TAU ? -CMD_TAU : u[i]);
    memcpy(prev_w, w, sizeof w);
    memcpy(prev_r, z + CMD_NX, sizeof prev_r);
    has_prev = 1;
    memcpy(u_last, u, sizeof u_last);
    info->excess = excess;
    info->clipped = excess > CMD_INPUT_LIMIT_TOL;
    info->cost = cost;
#ifdef CMD_MPC_TIMING
    info->solve_time_s = t2 - t1;
    info->step_time_s = now() - t0;
#endif
    return info->status = status;
}

const c_float *cmd_mpc_solution(void)
{
    return w;
}

int cmd_mpc_size(int which)
{
    switch (which) {
    case CMD_SIZE_NSTATE: return CMD_NSTATE;
    case CMD_SIZE_NU: return CMD_NU;
    case CMD_SIZE_NBLK: return CMD_NBLK;
    case CMD_SIZE_NPOSE: return CMD_NPOSE;
    case CMD_SIZE_NW: return CMD_NW;
    case CMD_SIZE_M: return CMD_M;
    case CMD_SIZE_NT: return CMD_NT;
    case CMD_SIZE_SINGLE: return CMD_EXPORT_SINGLE;
    default: return -1;
    }
}
