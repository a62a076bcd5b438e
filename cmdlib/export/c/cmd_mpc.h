/*
 * cmd_mpc.h: the dual-mode MPC of Watson et al. (2019), Section III, exported by cmdlib.
 *
 * One design, fixed at export time (cmd_mpc_data.c holds its data; its comment header names
 * the settings and the design's fingerprint).  The controller is allocation-free: every
 * buffer, the DAQP workspace included, is static, so its RAM is what `size` reports.
 *
 *   cmd_mpc_init()    sets the DAQP workspace up (factorises 2H, forms A R^-1); call once.
 *   cmd_mpc_reset()   forgets the previous solution and working set (start of a run).
 *   cmd_mpc_step()    one control step: torques for the measured state and the preview.
 *
 * cmd_mpc_step does what cmdlib.controller.DualModeMPC.step does: b = t - F_z [x; r]; if
 * b >= -IN_MAS_TOL (the state is in the MAS for this preview) u = -K x + P r without a QP;
 * otherwise the QP (36) is solved by DAQP, warm-started from the previous working set (or
 * from the stored working set nearest the point, when no QP was solved since the last reset
 * or since steps in the MAS), the solution is verified (row feasibility with the per-row
 * tolerances, zero duality gap) and re-solved cold from a fresh workspace when the check or
 * the solver fails; if that fails too the safe action (the previous plan shifted) is
 * applied.  The input is clipped to the torque limit, and its excess before the clip is
 * reported.
 */
#ifndef CMD_MPC_H
#define CMD_MPC_H

#ifdef __cplusplus
extern "C" {
#endif

#include "types.h"   /* DAQP: c_float is double, or float with -DDAQP_SINGLE_PRECISION */

/* Status of a step (cmd_mpc_info.status); the Python wrapper maps them to cmdlib's names. */
enum {
    CMD_OPTIMAL = 0,             /* the QP (or the MAS shortcut) gave the optimum */
    CMD_INFEASIBLE = 1,
    CMD_UNBOUNDED = 2,
    CMD_ITERATION_LIMIT = 3,
    CMD_TIME_LIMIT = 4,
    CMD_NUMERICAL_ERROR = 5,
    CMD_VERIFICATION_FAILED = 6,
    CMD_BAD_INPUT = -1,          /* a non-finite state or preview: nothing computed */
    CMD_NOT_INITIALISED = -2
};

typedef struct {
    int status;            /* CMD_*: of the QP when used_safe_action is set */
    int daqp_exitflag;     /* DAQP's exit flag of the last solve (0 without a solve) */
    int iterations;        /* DAQP iterations, warm and cold attempts summed */
    int in_mas;            /* w = 0 was feasible: no QP solved */
    int used_safe_action;  /* the solve failed: the shifted previous plan was applied */
    int clipped;           /* excess > CMD_INPUT_LIMIT_TOL: the input was clipped */
    int fallback;          /* the warm attempt was rejected and the QP solved cold */
    int hinted;            /* the solve started from a stored working set */
    c_float excess;        /* max_i |u_i| - torque limit before the clip, N m */
    c_float cost;          /* w' H w */
    double solve_time_s;   /* with -DCMD_MPC_TIMING (POSIX clock): the QP solve */
    double step_time_s;    /* with -DCMD_MPC_TIMING: the whole step */
} cmd_mpc_info;

/* Set the solver up.  Returns 0, or DAQP's negative setup flag. */
int cmd_mpc_init(void);

/* Forget the previous solution and DAQP's working set. */
void cmd_mpc_reset(void);

/*
 * One control step.
 *   state    CMD_NSTATE values: the model's full state (paper order x, y, phi, theta_p,
 *            v_x, v_y, phi_dot, theta_p_dot for the CMD)
 *   preview  CMD_NBLK x CMD_NPOSE values, row-major: r_{k+1}, ..., r_{k+n_r+1}, each
 *            [r_x, r_y, r_phi]
 *   u        CMD_NU torques written (N m), within the torque limit
 *   info     may be NULL
 * Returns info->status.  A non-finite state or preview returns CMD_BAD_INPUT, writes the
 * previous step's torques (zeros after init) and changes nothing else.
 */
int cmd_mpc_step(const c_float *state, const c_float *preview, c_float *u, cmd_mpc_info *info);

/* The decision vector w = [c_hat; c_inf; slacks] of the last step (CMD_NW values). */
const c_float *cmd_mpc_solution(void);

/* Sizes of the exported design (the Python wrapper checks them against its manifest). */
int cmd_mpc_size(int which);
enum { CMD_SIZE_NSTATE, CMD_SIZE_NU, CMD_SIZE_NBLK, CMD_SIZE_NPOSE, CMD_SIZE_NW, CMD_SIZE_M,
       CMD_SIZE_NT, CMD_SIZE_SINGLE };

#ifdef __cplusplus
}
#endif

#endif /* CMD_MPC_H */
