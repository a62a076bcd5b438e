"""The clarabel backends: ``"clarabel"`` (its own API, data updated in place) and ``"cvxpy-clarabel"``.

``"cvxpy-clarabel"`` is the baseline of the timing benchmark: a cvxpy ``Problem`` built
once with ``Parameter`` s, solved by CLARABEL.  cvxpy is imported only when that backend is
built (it is slow to import and not needed by the controller).
"""

from __future__ import annotations

from dataclasses import dataclass

import clarabel
import numpy as np
import scipy.sparse

from cmdlib.qp.base import Outcome, QPSolver, check_count, check_positive

__all__ = ["ClarabelSettings", "ClarabelSolver", "CvxpyClarabelSolver"]

# Clarabel SolverStatus names -> normalised status.
_CLARABEL_STATUSES = {"Solved": "optimal", "AlmostSolved": "optimal_inaccurate", "PrimalInfeasible": "infeasible",
                      "AlmostPrimalInfeasible": "infeasible", "DualInfeasible": "unbounded",
                      "AlmostDualInfeasible": "unbounded", "MaxIterations": "iteration_limit",
                      "MaxTime": "time_limit", "NumericalError": "numerical_error",
                      "InsufficientProgress": "numerical_error", "CallbackTerminated": "numerical_error",
                      "Unsolved": "numerical_error"}

# cvxpy problem statuses -> normalised status.
_CVXPY_STATUSES = {"optimal": "optimal", "optimal_inaccurate": "optimal_inaccurate", "infeasible": "infeasible",
                   "infeasible_inaccurate": "infeasible", "unbounded": "unbounded",
                   "unbounded_inaccurate": "unbounded", "user_limit": "iteration_limit",
                   "solver_error": "numerical_error"}


@dataclass(frozen=True)
class ClarabelSettings:
    """Settings of the ``"clarabel"`` and ``"cvxpy-clarabel"`` backends.

    Clarabel's defaults except the termination tolerances, tightened from 1e-8 so that the
    well-conditioned part of ``w`` agrees with DAQP; directions of ``w`` with tiny weight (slacks
    weighted 1e-5) are resolved only to ~tol / weight by an interior-point method: compare those
    through the objective.
    """

    tol_gap_abs: float = 1e-9
    tol_gap_rel: float = 1e-9
    tol_feas: float = 1e-9
    max_iter: int = 200                # interior-point iterations

    def __post_init__(self):
        check_positive(self, ("tol_gap_abs", "tol_gap_rel", "tol_feas"))
        check_count("max_iter", self.max_iter)

    def clarabel_dict(self) -> dict:
        """The settings as clarabel ``DefaultSettings`` attribute names."""
        return {
            "tol_gap_abs": float(self.tol_gap_abs), "tol_gap_rel": float(self.tol_gap_rel),
            "tol_feas": float(self.tol_feas), "max_iter": int(self.max_iter),
        }


class ClarabelSolver(QPSolver):
    """``"clarabel"``: clarabel's own API; CSC data built once; ``update(b=...)``.

    ``P = triu(2 H)`` (clarabel minimises ``0.5 w' P w + q' w``), one
    nonnegative cone ``b - A w >= 0``.  Presolve is disabled so that no row is
    ever removed and ``is_data_update_allowed()`` holds; each step then costs
    ``update(b=b)`` plus an interior-point solve (no warm start exists).
    """

    backend = "clarabel"

    def __init__(self, H, A, settings):
        super().__init__(H, A, settings)
        self._P = scipy.sparse.csc_matrix(np.triu(2.0 * self._H))
        self._Acsc = scipy.sparse.csc_matrix(self._A)
        self._cones = [clarabel.NonnegativeConeT(self._m_solver)]
        st = clarabel.DefaultSettings()
        st.verbose = False
        st.presolve_enable = False
        st.chordal_decomposition_enable = False
        for key, value in settings.clarabel_dict().items():
            setattr(st, key, value)
        self._st = st
        self._solver = clarabel.DefaultSolver(self._P, self._f, self._Acsc, self._b, self._cones, st)
        if not self._solver.is_data_update_allowed():  # pragma: no cover - presolve is off
            raise RuntimeError("clarabel does not allow data updates with these settings")

    def _solve_loaded(self) -> Outcome:
        if self._f_dirty:
            self._solver.update(q=self._f, b=self._b)
            self._f_dirty = False
        else:
            self._solver.update(b=self._b)
        sol = self._solver.solve()
        raw = str(sol.status)
        status = _CLARABEL_STATUSES.get(raw, "numerical_error")
        if status not in ("optimal", "optimal_inaccurate"):
            return self._failed(status, raw, sol.iterations)
        return (np.asarray(sol.x, dtype=float), float(sol.obj_val), status, raw, int(sol.iterations), "")


class CvxpyClarabelSolver(QPSolver):
    """``"cvxpy-clarabel"``: a DPP cvxpy Problem with Parameters b, f; CLARABEL.

    Objective ``quad_form(w, psd_wrap(H)) + f' w`` (``psd_wrap`` because ``H``
    is already checked positive definite), constraint ``A w <= b``.  Built once;
    each solve sets the parameters and calls ``Problem.solve`` with
    ``warm_start=True`` (cvxpy then reuses the clarabel solver via its update).
    """

    backend = "cvxpy-clarabel"

    def __init__(self, H, A, settings):
        super().__init__(H, A, settings)
        import cvxpy as cp   # heavy import: only when this backend is used

        self._cp = cp
        self._w = cp.Variable(self.n)
        self._bpar = cp.Parameter(self._m_solver)
        self._fpar = cp.Parameter(self.n)
        self._bpar.value = self._b
        self._fpar.value = self._f
        objective = cp.quad_form(self._w, cp.psd_wrap(self._H)) + self._fpar @ self._w
        self._problem = cp.Problem(cp.Minimize(objective), [self._A @ self._w <= self._bpar])
        if not self._problem.is_dpp():  # pragma: no cover - DPP by construction
            raise RuntimeError("the cvxpy problem is not DPP")
        self._opts = settings.clarabel_dict()

    def _solve_loaded(self) -> Outcome:
        cp = self._cp
        self._bpar.value = self._b
        self._fpar.value = self._f
        self._f_dirty = False
        try:
            self._problem.solve(solver=cp.CLARABEL, warm_start=True, **self._opts)
        except cp.error.SolverError as exc:
            return self._failed("numerical_error", f"SolverError: {exc}", 0)
        raw = str(self._problem.status)
        status = _CVXPY_STATUSES.get(raw, "numerical_error")
        stats = self._problem.solver_stats
        iterations = int(stats.num_iters) if stats is not None and stats.num_iters else 0
        if status not in ("optimal", "optimal_inaccurate") or self._w.value is None:
            return self._failed(status, raw, iterations)
        return (np.array(self._w.value, dtype=float), float(self._problem.value), status, raw, iterations, "")
