r"""Online dual-mode MPC of Section III: one QP (36) per sample and the control law (32).

Per step only the right-hand side of the QP is formed (two matrix-vector products), the QP is
solved and the law (32) evaluated; everything else was computed by
:func:`cmdlib.controller.design_controller`.  The input before the safety clip is measured
(``StepResult.excess``), so a bad solution shows there and not only in the clipped ``u``.

Safe action (a solve that fails, or a backend that raises): the previous step's actual
perturbations :math:`\underline c = \hat{\underline c} + L_r \underline r`, shifted one step
with :math:`c_\infty` appended (feasible for the nominal model: dual-mode recursive
feasibility), mapped back with the current preview, slacks the smallest that make the softened
rows hold; without a previous solution the unconstrained law (:math:`w = 0`).  After
:math:`n_c` failures in a row the plan is the terminal law with :math:`c_\infty`.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from cmdlib.controller.design import ControllerDesign
from cmdlib.controller.layout import shift_matrix
from cmdlib.model import REFERENCE_NAMES
from cmdlib.qp import make_qp_solver

__all__ = ["INPUT_LIMIT_TOL", "IN_MAS_TOL", "StepResult", "DualModeMPC"]

logger = logging.getLogger(__name__)

#: Torque limits are never exceeded by more than this (N m).
INPUT_LIMIT_TOL = 1e-9
#: Tolerance of the QP-free membership test F_x x + F_r r <= t (MAS check).
IN_MAS_TOL = 1e-9


@dataclass(frozen=True, eq=False)
class StepResult:
    """Result of one controller step (32)-(36).

    ``u`` is the applied input, within the torque limit; ``excess`` measures the controller's
    own input (the law (32) from the QP's solution, or from the safe action) before that safety
    clip, so a QP that returns a bad solution shows there, not in ``u``.  ``c_hat``, ``c_inf``
    and ``slack`` are read-only views of the step's decision vector w.
    """

    u: np.ndarray              # (4,) applied torques, N m: u = -K x + P r + c_hat_0 (32), clipped to the limit
    c_hat: np.ndarray          # (4 n_c,) optimised perturbations, feedforward coordinates
    c0: np.ndarray             # (4,) first perturbation applied, c_hat_0 + (L_r r)_0
    c_inf: np.ndarray          # (4,) constant tail perturbation (zeros without c_inf)
    slack: np.ndarray          # (n_s,)
    cost: float                # QP objective J = w' H w (36)
    status: str                # solver status, prefixed "safe-action:" when the safe action was used
    success: bool
    iterations: int
    solve_time_s: float        # the QP solve only
    step_time_s: float         # the whole step: right-hand side, solve, control law
    in_mas: bool               # F_x x + F_r r <= t: w = 0 (the unconstrained law) is feasible
    used_safe_action: bool
    excess: float              # max_i |u_i| - tau_max before the clip, N m (<= 0 within the limit)

    @property
    def clipped(self) -> bool:
        """The input had to be clipped: ``excess > INPUT_LIMIT_TOL`` (logged)."""
        return self.excess > INPUT_LIMIT_TOL


@dataclass(frozen=True)
class _FailedSolve:
    """Stand-in QP solution for a backend that raised."""

    status: str
    w: None = None
    objective: float = math.nan
    success: bool = False
    iterations: int = 0
    solve_time_s: float = math.nan


class DualModeMPC:
    """Online dual-mode MPC: one QP (36) per sample, control law (32) (module docstring).

    Parameters
    ----------
    design : ControllerDesign
        From :func:`design_controller`.
    backend : str
        QP backend of :func:`cmdlib.qp.make_qp_solver` (:data:`cmdlib.qp.BACKENDS`).
    solver_options : dict, optional
        Backend settings passed to :func:`cmdlib.qp.make_qp_solver`.
    skip_qp_in_mas : bool
        Return ``w = 0`` without a solve where it is feasible (it is then the exact optimum);
        False always solves (for benchmarks of the solver itself).
    start_table : StartTable, optional
        Working sets for a QP with no previous QP to warm-start from (:mod:`~cmdlib.controller.start_table`).

    Notes
    -----
    :meth:`step` takes the model's full state and the pose preview ``[r_x, r_y, r_phi]``; a
    design on a subsystem (the TWIP's) reads its states and reference columns from them.

    Examples
    --------
    >>> import numpy as np
    >>> from cmdlib.controller import DualModeMPC, design_controller, paper_settings
    >>> mpc = DualModeMPC(design_controller(paper_settings()))
    >>> at_rest = mpc.step(np.zeros(8), np.zeros(3))          # in the MAS: no QP, w = 0
    >>> at_rest.in_mas, at_rest.iterations, float(np.abs(at_rest.u).max())
    (True, 0, 0.0)
    >>> x = np.zeros(8); x[5] = 2.0                            # 2 m/s sideways (Fig 9)
    >>> res = mpc.step(x, np.zeros(3))
    >>> res.success, res.in_mas, res.excess <= 1e-9           # the QP kept the torque limit
    (True, False, True)
    """

    def __init__(self, design: ControllerDesign, *, backend: str = "daqp",
                 solver_options: dict[str, Any] | None = None, skip_qp_in_mas: bool = True,
                 start_table: Any = None) -> None:
        self.design = design
        self.backend = backend
        self.skip_qp_in_mas = bool(skip_qp_in_mas)
        if start_table is not None:
            start_table.check(design)                   # built for this design's QP, else ValueError
        self.start_table = start_table
        self._zero_w = np.zeros(design.H.shape[0])
        self._zero_w.flags.writeable = False
        self.solver = make_qp_solver(design.H, design.F_w, backend=backend, **(solver_options or {}))
        d = design
        lay = d.layout.model
        n_x, n_y = lay.n_x, lay.n_y
        self._n_u = lay.n_u
        self._n_state = lay.n_model_states
        # a subsystem design reads its states from the model's full state, and the columns it tracks from
        # the pose preview [r_x, r_y, r_phi] (a model's reference states are pose states, ModelLayout)
        n_pose = len(REFERENCE_NAMES)
        self._states = None if lay.is_full else np.asarray(lay.state_indices)
        self._columns = (None if lay.reference_state_indices == tuple(range(n_pose))
                         else np.asarray(lay.reference_state_indices))
        self._n_preview_columns = n_pose
        m = d.t.shape[0]
        self._n_blocks = d.layout.n_r + 1
        n_rp = n_y * self._n_blocks
        # stacked [x; r] buffer with views, so b and u each cost one mat-vec
        self._z = np.zeros(n_x + n_rp)
        self._z_x = self._z[:n_x]
        self._z_r = self._z[n_x:]
        self._z_r2 = self._z_r.reshape(self._n_blocks, n_y)
        self._F_z = np.ascontiguousarray(np.hstack([d.F_x, d.F_r]))      # (m, 8 + 3 (n_r + 1))
        self._U_z = np.ascontiguousarray(np.hstack([-d.K, d.P]))         # (4, 8 + 3 (n_r + 1))
        self._b = np.empty(m)
        self._tmp = np.empty(m)
        self._Lr0 = np.ascontiguousarray(d.L_r[:lay.n_u])
        self._tau = d.settings.limits.torque
        # safe-action data: columns of F_w acting on (c_hat, c_inf), row lists per slack column
        self._F_cw = np.ascontiguousarray(d.F_w[:, :d.w_s.start])
        self._slack_rows = [np.nonzero(d.slack_map[:, j])[0] for j in range(d.n_s)]
        self._D_c = shift_matrix(d.settings.n_c, lay.n_u, hold_last=False)
        self.reset()

    def reset(self) -> None:
        """Forget the previous solution (used by the safe action and warm start)."""
        self._prev_w: np.ndarray | None = None
        self._prev_r: np.ndarray | None = None
        self.solver.reset()

    def _load(self, x: Any, r_preview: Any) -> None:
        """Copy x and the preview into the stacked buffer [x; r], checking shapes."""
        x = np.asarray(x, dtype=float)
        n_x, n_y = self._n_state, self._n_preview_columns
        if x.shape != (n_x,):
            raise ValueError(f"x must have shape ({n_x},), got {x.shape}")
        r = np.asarray(r_preview, dtype=float)
        if r.shape not in ((self._n_blocks, n_y), (n_y,)):
            raise ValueError(f"r_preview must have shape ({self._n_blocks}, {n_y}) or ({n_y},), got {r.shape}")
        if self._states is not None:
            x = x[self._states]
        if self._columns is not None:
            r = r[..., self._columns]
        self._z_x[:] = x
        self._z_r2[:] = r              # a (n_y,) vector broadcasts: constant preview
        if not math.isfinite(self._z.sum()) and not np.all(np.isfinite(self._z)):
            raise ValueError("x and r_preview must be finite")

    def parameter(self, x: Any, r_preview: Any) -> np.ndarray:
        """The stacked point ``z = [x; r_{k+1}; ...; r_{k+n_r+1}]`` the QP's b depends on (a copy).

        ``b = t - [F_x F_r] z``; ``x`` holds the design's states (a subsystem design's own).
        Same arguments and checks as :meth:`step`.
        """
        self._load(x, r_preview)
        return self._z.copy()

    def _expand_c_hat(self, v: np.ndarray) -> np.ndarray:
        """Full perturbation correction (4 n_c,) from the QP's c_hat columns (identity here;
        a move-blocked controller expands its blocks)."""
        return v

    def _reduce_c_hat(self, c_hat: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`_expand_c_hat` (a least-squares fit for a blocked controller)."""
        return c_hat

    def _safe_w(self, r: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Shifted previous solution (or w = 0), slacks set minimal; see the module docstring."""
        d = self.design
        w = np.zeros(d.n_w)
        if self._prev_w is not None:
            c_prev = self._expand_c_hat(self._prev_w[d.w_c_hat]) + d.L_r @ self._prev_r
            c_inf = self._prev_w[d.w_c_inf]
            c_new = self._D_c @ c_prev
            if d.layout.use_c_inf:
                c_new[-self._n_u:] = c_inf
            w[d.w_c_hat] = self._reduce_c_hat(c_new - d.L_r @ r)
            w[d.w_c_inf] = c_inf
        if d.n_s:
            viol = self._F_cw @ w[:d.w_s.start] - b
            s = w[d.w_s]
            for j, rows in enumerate(self._slack_rows):
                s[j] = max(0.0, float(viol[rows].max()))
        return w

    def _clip(self, u: np.ndarray, status: str) -> float:
        """Clip ``u`` to the torque limit in place; returns its excess ``max |u_i| - tau`` before the clip."""
        tau = self._tau
        excess = max(abs(v) for v in u.tolist()) - tau
        if excess > 0:
            if excess > INPUT_LIMIT_TOL:
                logger.warning("input exceeds the torque limit by %.3g N m (%s): clipped", excess, status)
            np.clip(u, -tau, tau, out=u)
        return excess

    def step(self, x: Any, r_preview: Any) -> StepResult:
        """Compute the control input for state ``x`` and reference preview ``r_preview``.

        When ``w = 0`` is feasible (the state is in the MAS for this preview) the QP's
        optimum is ``w = 0`` exactly and, with ``skip_qp_in_mas`` (default), no QP is solved.

        Parameters
        ----------
        x : (8,) array_like
            Measured state x_k (the model's full state: (7,) for the TWIP).
        r_preview : (n_r + 1, 3) or (3,) array_like
            [r_{k+1}, ..., r_{k+n_r+1}] (18); a (3,) vector is a constant preview.  The pose
            references ``[r_x, r_y, r_phi]`` (for a CMD design, ``n_y = 3`` columns; a subsystem
            design reads its reference columns, ``(r_y, r_phi)`` for the TWIP).
        """
        t0 = time.perf_counter()
        d = self.design
        self._load(x, r_preview)
        z, r = self._z, self._z_r
        b = self._b
        np.matmul(self._F_z, z, out=self._tmp)          # F_x x + F_r r
        np.subtract(d.t, self._tmp, out=b)
        in_mas = bool(b.min() >= -IN_MAS_TOL)

        if in_mas and self.skip_qp_in_mas:
            # w = 0 is feasible and H > 0 with no linear term: it is the exact optimum, so the
            # QP is not solved ("computing nearly instantly once x in S_MAS", Section IV-A).
            u = self._U_z @ z                             # -K x + P r   (32)
            excess = self._clip(u, "in the MAS")
            self._prev_w = self._zero_w
            self._prev_r = r.copy()
            step_time = time.perf_counter() - t0
            zw = self._zero_w
            return StepResult(
                u=u, c_hat=zw[d.w_c_hat], c0=self._Lr0 @ r, c_inf=np.zeros(self._n_u), slack=zw[d.w_s], cost=0.0,
                status="optimal", success=True, iterations=0, solve_time_s=0.0, step_time_s=step_time,
                in_mas=True, used_safe_action=False, excess=excess)

        start = None
        if self.start_table is not None and (self._prev_w is None or self._prev_w is self._zero_w):
            start = self.start_table.working_set(z)      # no working set of a previous QP: the stored one
        try:
            sol = self.solver.solve(b) if start is None else self.solver.solve(b, start=start)
        except Exception as exc:  # a backend crash is a failed solve: safe action, keep running
            logger.exception("QP backend %s raised", self.backend)
            sol = _FailedSolve(f"error:{type(exc).__name__}")
        w = sol.w
        ok = bool(sol.success) and w is not None and math.isfinite(float(np.sum(w)))
        status = str(sol.status)
        if ok:
            w = np.array(w, dtype=float)
            cost = float(sol.objective)
        else:
            logger.warning("QP solve failed (backend %s, status %s): applying the safe action", self.backend, status)
            w = self._safe_w(r, b)
            cost = float(w @ d.H @ w)
            status = f"safe-action:{status}"

        c_hat = w[d.w_c_hat]
        u = self._U_z @ z                                 # -K x + P r   (32)
        u += c_hat[:self._n_u]
        excess = self._clip(u, status)
        step_time = time.perf_counter() - t0

        w.flags.writeable = False                          # result views of w are read-only
        self._prev_w = w
        self._prev_r = r.copy()
        c0 = c_hat[:self._n_u] + self._Lr0 @ r
        return StepResult(
            u=u, c_hat=c_hat, c0=c0, c_inf=w[d.w_c_inf] if d.layout.use_c_inf else np.zeros(self._n_u),
            slack=w[d.w_s], cost=cost, status=status, success=ok,
            iterations=int(sol.iterations), solve_time_s=float(sol.solve_time_s), step_time_s=step_time,
            in_mas=in_mas, used_safe_action=not ok, excess=excess)
