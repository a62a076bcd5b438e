"""QP backends behind one call: the per-step problem of the dual-mode MPC.

At every control step the controller of Section III solves the QP (33)/(36)

    minimise_w   w' H w + f' w     subject to   A w <= b,

where the Hessian ``H = blkdiag(S_c, W S_cinf, S_s)`` of (36) and the stacked
constraint matrix ``A = F_w`` of (37)-(38) are constant, and only the right-hand
side ``b = t - F_x x - F_r r`` changes from step to step (``f`` is zero for the
controller; it is supported for completeness).  This module builds the solver
data once and re-solves for a new ``b``:

``make_qp_solver(H, A, backend=...)`` returns a :class:`QPSolver` whose
``solve(b)`` returns a :class:`QPSolution`.  Backends (:data:`BACKENDS`):

``"daqp"``
    Persistent ``daqp.Model`` workspace (Cholesky of ``H`` and ``A R^-1`` computed
    once), warm-started: each solve updates only the upper bounds and re-solves
    from the previous working set (the controller's default).
``"daqp-cold"``
    ``daqp.solve`` one-shot each call (no warm start, full setup per call).
``"clarabel"``
    Clarabel's Python API directly; data in CSC built once, per step only
    ``solver.update(b=...)`` (supported in the installed clarabel 0.11.1; presolve
    is disabled so that updates are always allowed) and an interior-point solve.
``"cvxpy-clarabel"``
    A cvxpy ``Problem`` built once with ``Parameter`` s for ``b`` and ``f``
    (DPP, so re-solves skip canonicalisation), solved by CLARABEL; the
    baseline of the timing benchmark.

Guards against DAQP's silent failures (found on the installed daqp 0.11.0)
--------------------------------------------------------------------------
``daqp.Model.update`` fails silently or leaves the workspace corrupt in ways
that the next ``solve`` does not report:

* an array of the wrong length is *ignored* (the bit of the update mask is not
  set) and ``update`` still returns 0; the next ``solve`` returns exitflag 1 on
  the previous bounds;
* a NaN bound is accepted (returns 0) and ``solve`` reports exitflag 1 with a NaN
  solution;
* a bound below ``-1e30`` (DAQP's infinity, so "upper < lower") makes ``update``
  return -1, and from then on the workspace is corrupt: later updates return 0,
  ``solve`` returns exitflag 1 with ``w = 0`` violating the constraints, even
  after a working-set reset; only a new ``setup`` repairs it;
* the model keeps pointers to the caller's arrays, so changing the array in place
  without calling ``update`` silently solves the old (or a mixed) problem;
* ``fval`` is returned as 0 whenever the workspace was set up without ``f``.

Hence the ``"daqp"`` backend: checks ``b`` (shape, finiteness; a bad ``b``
raises ``ValueError``) before every call and copies it into an owned buffer
that is the only array ever handed to the workspace; checks the return code of
``update`` and the exit flag of ``solve``; recomputes the objective; and then
verifies the warm solution *for the new b* with one mat-vec:
primal feasibility ``A w - b <= tol_i`` row by row and a zero duality gap
``|lam'(b - A w)| <= gap_rtol (1 + |J|)``.  Together with stationarity
(``2 H w + f + A' lam = 0``, exact by construction of DAQP's solve on the
workspace's constant ``H``, ``A``; checked explicitly when ``f`` is passed)
these are the KKT conditions, so a stale or corrupt result cannot pass.  On any
failure the workspace is rebuilt by a fresh ``setup`` and the problem is solved
cold; the solution then says so in ``fallback``.  The row tolerance is
``tol_i = verify_factor * primal_tol * ||A_i R^-1||_2 + 1e-9``: DAQP accepts
a point when each *normalised* row ``A_i R^-1 / ||A_i R^-1||`` is violated by
at most ``primal_tol`` (``R' R = 2 H``), which in the units of ``b`` is
``primal_tol * ||A_i R^-1||``.

Rows of ``A`` that are identically zero (a constraint that does not depend on
``w``, e.g. a steady-state row when c_inf is switched off) are removed from the
solver data and checked directly (``b_i >= -1e-9``, else ``"infeasible"``):
DAQP treats them as "immutable", its update returns -1 when such a bound turns
negative and the next solve still reports exitflag 1 with ``w = 0``.

Infeasible problems come back with ``success=False``, ``status="infeasible"``
and ``w`` filled with NaN, on every backend.
"""

from __future__ import annotations

import abc
import dataclasses
import math
import time
from dataclasses import dataclass

import clarabel
import daqp
import numpy as np
import scipy.linalg
import scipy.sparse

__all__ = [
    "BACKENDS",
    "STATUSES",
    "ClarabelSettings",
    "DAQPSettings",
    "QPSolution",
    "QPSolver",
    "benchmark_backends",
    "make_qp_solver",
]

#: Valid backend names of :func:`make_qp_solver`.
BACKENDS = ("daqp", "daqp-cold", "clarabel", "cvxpy-clarabel")

#: Normalised statuses of :class:`QPSolution` (``success`` iff ``"optimal"``).
STATUSES = (
    "optimal",
    "optimal_inaccurate",
    "infeasible",
    "unbounded",
    "iteration_limit",
    "time_limit",
    "numerical_error",
    "verification_failed",
)

# Absolute tolerance on b for rows of A that are identically zero (0 <= b_i).
_ZERO_ROW_TOL = 1e-9
# Absolute floor (units of b) added to the per-row verification tolerance.
_VERIFY_ABS_TOL = 1e-9

# DAQP exit flags (daqp/include/constants.h) -> (text, normalised status).
_DAQP_EXITFLAGS = {
    2: ("soft optimal", "optimal"),
    1: ("optimal", "optimal"),
    -1: ("infeasible", "infeasible"),
    -2: ("cycling", "numerical_error"),
    -3: ("unbounded", "unbounded"),
    -4: ("iteration limit", "iteration_limit"),
    -5: ("nonconvex", "numerical_error"),
    -6: ("overdetermined initial active set", "numerical_error"),
    -7: ("time limit", "time_limit"),
}

# Clarabel SolverStatus names -> normalised status.
_CLARABEL_STATUSES = {
    "Solved": "optimal",
    "AlmostSolved": "optimal_inaccurate",
    "PrimalInfeasible": "infeasible",
    "AlmostPrimalInfeasible": "infeasible",
    "DualInfeasible": "unbounded",
    "AlmostDualInfeasible": "unbounded",
    "MaxIterations": "iteration_limit",
    "MaxTime": "time_limit",
    "NumericalError": "numerical_error",
    "InsufficientProgress": "numerical_error",
    "CallbackTerminated": "numerical_error",
    "Unsolved": "numerical_error",
}

# cvxpy problem statuses -> normalised status.
_CVXPY_STATUSES = {
    "optimal": "optimal",
    "optimal_inaccurate": "optimal_inaccurate",
    "infeasible": "infeasible",
    "infeasible_inaccurate": "infeasible",
    "unbounded": "unbounded",
    "unbounded_inaccurate": "unbounded",
    "user_limit": "iteration_limit",
    "solver_error": "numerical_error",
}


# --------------------------------------------------------------------------
# Settings and results
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class DAQPSettings:
    """Settings of the ``"daqp"`` and ``"daqp-cold"`` backends.

    Parameters
    ----------
    primal_tol : float
        DAQP primal feasibility tolerance on the normalised rows of ``A R^-1``.
        1e-8 (DAQP's default is 1e-6) so that, for the ill-conditioned Hessians
        of (36) (slack weights 1e-5 .. 1e5), the solution matches an exact KKT
        solve to ~1e-12 and clarabel to 1e-6.
    dual_tol : float
        DAQP dual feasibility tolerance (DAQP default 1e-12).
    iter_limit : int
        Maximum number of active-set iterations (DAQP default 10000).
    eps_prox : float
        Proximal regularisation; 0 disables it (``H`` is checked to be positive
        definite when the solver is built), negative selects DAQP's automatic
        mode, positive forces proximal iterations.
    verify : bool
        Verify every DAQP solution for the current ``b`` (see the module
        docstring); costs one (m, n) mat-vec per solve.
    verify_factor : float
        Multiple of DAQP's own acceptance tolerance allowed on each row.
    verify_gap_rtol : float
        Allowed duality gap ``|lam'(b - A w)|`` relative to ``1 + |J|``.
    """

    primal_tol: float = 1e-8
    dual_tol: float = 1e-12
    iter_limit: int = 10000
    eps_prox: float = 0.0
    verify: bool = True
    verify_factor: float = 10.0
    verify_gap_rtol: float = 1e-7

    def __post_init__(self):
        for name in ("primal_tol", "dual_tol", "verify_factor", "verify_gap_rtol"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if not (isinstance(self.iter_limit, (int, np.integer)) and self.iter_limit >= 1):
            raise ValueError(f"iter_limit must be an integer >= 1, got {self.iter_limit!r}")
        if not (isinstance(self.eps_prox, (int, float)) and math.isfinite(self.eps_prox)):
            raise ValueError(f"eps_prox must be a finite number, got {self.eps_prox!r}")
        if not isinstance(self.verify, (bool, np.bool_)):
            raise ValueError(f"verify must be a bool, got {self.verify!r}")

    def daqp_dict(self) -> dict:
        """The settings understood by DAQP itself, as a dict."""
        return {
            "primal_tol": float(self.primal_tol),
            "dual_tol": float(self.dual_tol),
            "iter_limit": int(self.iter_limit),
            "eps_prox": float(self.eps_prox),
        }


@dataclass(frozen=True)
class ClarabelSettings:
    """Settings of the ``"clarabel"`` and ``"cvxpy-clarabel"`` backends.

    Defaults are clarabel's own except the gap/feasibility tolerances, tightened
    from 1e-8 to 1e-9 so that the well-conditioned part of ``w`` agrees with
    DAQP to 1e-6 on the controller's QPs.  Directions of ``w`` with tiny weight
    (slacks weighted 1e-5) are resolved only to ~tol / weight by an
    interior-point method; compare those through the objective.

    Parameters
    ----------
    tol_gap_abs, tol_gap_rel, tol_feas : float
        Clarabel's termination tolerances.
    max_iter : int
        Maximum number of interior-point iterations.
    """

    tol_gap_abs: float = 1e-9
    tol_gap_rel: float = 1e-9
    tol_feas: float = 1e-9
    max_iter: int = 200

    def __post_init__(self):
        for name in ("tol_gap_abs", "tol_gap_rel", "tol_feas"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if not (isinstance(self.max_iter, (int, np.integer)) and self.max_iter >= 1):
            raise ValueError(f"max_iter must be an integer >= 1, got {self.max_iter!r}")

    def clarabel_dict(self) -> dict:
        """The settings as clarabel ``DefaultSettings`` attribute names."""
        return {
            "tol_gap_abs": float(self.tol_gap_abs),
            "tol_gap_rel": float(self.tol_gap_rel),
            "tol_feas": float(self.tol_feas),
            "max_iter": int(self.max_iter),
        }


@dataclass(frozen=True, slots=True)
class QPSolution:
    """Result of one :meth:`QPSolver.solve` call.

    Attributes
    ----------
    w : (n,) ndarray
        Minimiser of ``w' H w + f' w`` s.t. ``A w <= b``.  A read-only NaN array
        when the backend returned no usable point (infeasible, unbounded,
        error); the approximate point for ``"optimal_inaccurate"``.  Use it
        only when ``success`` is true.
    objective : float
        ``w' H w + f' w`` at ``w`` (NaN when ``w`` is).
    status : str
        Normalised status, one of :data:`STATUSES`.
    raw_status : str
        The backend's own status text (DAQP exit flag, clarabel
        ``SolverStatus``, cvxpy status).
    success : bool
        True iff ``status == "optimal"``.
    iterations : int
        Solver iterations (summed over both attempts after a fallback).
    solve_time_s : float
        Wall-clock time of the whole ``solve`` call (``time.perf_counter``),
        including checks and any fallback.
    backend : str
        Name of the backend that produced the solution.
    fallback : str
        Empty if the first attempt was accepted; otherwise why the warm result
        was rejected and the problem re-solved cold from a rebuilt workspace.
    """

    w: np.ndarray
    objective: float
    status: str
    raw_status: str
    success: bool
    iterations: int
    solve_time_s: float
    backend: str
    fallback: str = ""


# --------------------------------------------------------------------------
# Solvers
# --------------------------------------------------------------------------

# What a backend's _solve_loaded returns: (w, objective, status, raw_status,
# iterations, fallback); QPSolver.solve adds success, timing and the name.
_Outcome = tuple


class QPSolver(abc.ABC):
    """Solver of ``min w' H w + f' w  s.t.  A w <= b`` for a varying ``b``.

    Build with :func:`make_qp_solver`; ``H`` and ``A`` are fixed at construction.
    Subclasses implement one backend each.

    Attributes
    ----------
    backend : str
        Backend name (one of :data:`BACKENDS`).
    n : int
        Number of decision variables.
    m : int
        Number of constraint rows (including identically zero rows).
    settings : DAQPSettings or ClarabelSettings
        The validated backend settings.
    """

    backend = ""

    def __init__(self, H, A, settings):
        H, A = _validate_problem(H, A)
        self.n = H.shape[0]
        self.m = A.shape[0]
        self.settings = settings
        self._H = H
        zero = ~(A != 0.0).any(axis=1)
        if zero.all():
            raise ValueError("A has no row that depends on w (all rows are zero)")
        if zero.any():
            self._zero_rows = np.flatnonzero(zero)
            self._keep_rows = np.flatnonzero(~zero)
            A = A[self._keep_rows]
        else:
            self._zero_rows = None
            self._keep_rows = None
        # A restricted to the rows passed to the backend (C-contiguous float64).
        self._A = np.ascontiguousarray(A)
        self._m_solver = self._A.shape[0]
        self._b = np.zeros(self._m_solver)      # owned right-hand side buffer
        self._f = np.zeros(self.n)              # owned linear term buffer
        self._f_given = False                   # this call passed f
        self._f_nonzero = False                 # the buffer holds a passed f
        self._f_dirty = False                   # f changed since the last solve
        self._nan_w = np.full(self.n, np.nan)
        self._nan_w.setflags(write=False)

    # -- public API ---------------------------------------------------------

    def solve(self, b, *, f=None) -> QPSolution:
        """Solve the QP for the right-hand side ``b`` (and linear term ``f``).

        Parameters
        ----------
        b : (m,) array_like
            Constraint right-hand side of (38); must be finite.
        f : (n,) array_like, optional
            Linear cost term (zero when omitted).

        Returns
        -------
        QPSolution
            ``success`` is true only for a solution the backend reported (and,
            for DAQP, this module verified) optimal.

        Raises
        ------
        ValueError
            If ``b`` or ``f`` has the wrong shape or a non-finite entry.
        """
        t0 = time.perf_counter()
        bad_row = self._load(b, f)
        if bad_row >= 0:
            w, obj, status, raw, iterations, fallback = (
                self._nan_w, math.nan, "infeasible",
                f"row {bad_row} of A is zero and b[{bad_row}] < 0", 0, "")
        else:
            w, obj, status, raw, iterations, fallback = self._solve_loaded()
        t1 = time.perf_counter()
        return QPSolution(w, obj, status, raw, status == "optimal", iterations, t1 - t0,
                          self.backend, fallback)

    def reset(self) -> None:
        """Forget any warm-start information (a no-op for cold backends)."""

    # -- helpers shared by the backends ---------------------------------------

    def _load(self, b, f) -> int:
        """Check ``b`` (and ``f``) and copy them into the owned buffers.

        Returns the index of a zero row of A whose b is negative, or -1.
        """
        b = np.asarray(b)
        if b.shape != (self.m,):
            raise ValueError(f"b must have shape ({self.m},), got {b.shape}")
        bad = -1
        if self._keep_rows is None:
            np.copyto(self._b, b)
        else:
            self._b[:] = b[self._keep_rows]
            neg = np.flatnonzero(b[self._zero_rows] < -_ZERO_ROW_TOL)
            if neg.size:
                bad = int(self._zero_rows[neg[0]])
        # One BLAS dot catches NaN and inf in the solver's b (it overflows only
        # for |b| > 1e154, when the exact test decides); zero rows were compared
        # above, where NaN fails the comparison but is caught here.
        if not math.isfinite(self._b.dot(self._b)) or self._keep_rows is not None:
            if not np.isfinite(b).all():
                where = np.flatnonzero(~np.isfinite(b))[:10].tolist()
                raise ValueError(f"b must be finite, got non-finite entries at indices {where}")
        if f is not None:
            f = np.asarray(f)
            if f.shape != (self.n,):
                raise ValueError(f"f must have shape ({self.n},), got {f.shape}")
            if not np.isfinite(f).all():
                raise ValueError("f must be finite")
            np.copyto(self._f, f)
            self._f_given = True
            self._f_nonzero = True
            self._f_dirty = True
        else:
            self._f_given = False
            if self._f_nonzero:
                self._f.fill(0.0)
                self._f_nonzero = False
                self._f_dirty = True
        return bad

    def _failed(self, status, raw_status, iterations, fallback="") -> _Outcome:
        return (self._nan_w, math.nan, status, raw_status, int(iterations), fallback)

    @abc.abstractmethod
    def _solve_loaded(self) -> _Outcome:
        """Solve for the loaded ``self._b``, ``self._f``; return an outcome tuple."""


# Raw status text per DAQP exit flag, formatted once.
_DAQP_RAW = {flag: f"DAQP exitflag {flag} ({text})" for flag, (text, _) in _DAQP_EXITFLAGS.items()}


def _daqp_text(exitflag: int) -> tuple[str, str]:
    """DAQP exit flag -> (raw status text, normalised status)."""
    if exitflag in _DAQP_EXITFLAGS:
        return _DAQP_RAW[exitflag], _DAQP_EXITFLAGS[exitflag][1]
    return f"DAQP exitflag {exitflag} (unknown)", "numerical_error"


class _DAQPBase(QPSolver):
    """Shared DAQP machinery: ``2 H``, verification, exit-flag mapping."""

    def __init__(self, H, A, settings):
        super().__init__(H, A, settings)
        # DAQP minimises 0.5 w' H_daqp w + f' w, so H_daqp = 2 H gives w' H w.
        self._H2 = np.ascontiguousarray(2.0 * self._H)
        # ||A_i R^-1||_2 with R' R = 2 H: the scale of DAQP's row acceptance test.
        L = np.linalg.cholesky(self._H2)
        LinvAT = scipy.linalg.solve_triangular(L, self._A.T, lower=True)
        row_scale = np.sqrt(np.einsum("ij,ij->j", LinvAT, LinvAT))
        s = self.settings
        self._row_tol = s.verify_factor * s.primal_tol * row_scale + _VERIFY_ABS_TOL
        # [A; H] stacked: one mat-vec gives both A w (check) and H w (objective).
        self._AH = np.ascontiguousarray(np.vstack([self._A, self._H]))
        self._y = np.empty(self._m_solver + self.n)
        self._r = self._y[: self._m_solver]        # views into _y
        self._Hx = self._y[self._m_solver:]
        self._daqp_settings = s.daqp_dict()

    def _check(self, x, lam, fval) -> str:
        """Empty if (x, lam) satisfies the KKT conditions for the loaded b, f; else why not.

        Expects ``self._r = A x`` (computed by :meth:`_outcome`).  Checks primal
        feasibility row by row, a zero duality gap ``lam'(b - A x)`` and, when
        ``f`` was passed, stationarity ``2 H x + f + A' lam = 0``.
        """
        r = self._r
        r -= self._b
        gap = abs(float(np.dot(lam, r)))
        r -= self._row_tol
        worst = float(r.max())
        if not worst <= 0.0:                       # also catches NaN
            i = int(np.argmax(r)) if math.isfinite(worst) else 0
            return (f"row {i} violated by {worst + self._row_tol[i]:.3e} "
                    f"(tolerance {self._row_tol[i]:.1e})")
        if not gap <= self.settings.verify_gap_rtol * (1.0 + abs(fval)):
            return f"duality gap lam'(b - A w) = {gap:.3e} (objective {fval:.6g})"
        if self._f_given:
            ATlam = self._A.T @ lam
            res = float(np.abs(2.0 * self._Hx + self._f + ATlam).max())
            scale = 1.0 + float(np.abs(self._f).max()) + float(np.abs(ATlam).max())
            if not res <= self.settings.verify_gap_rtol * scale:
                return f"stationarity residual 2 H w + f + A' lam = {res:.3e}"
        return ""

    def _outcome(self, x, exitflag, lam, iterations, fallback="") -> _Outcome:
        """Map a DAQP result to an outcome (verifying it if enabled).

        The objective is recomputed as ``x' H x + f' x``: ``daqp.Model.solve``
        returns ``fval = 0`` whenever the workspace was set up without a linear
        term (measured on daqp 0.11.0).
        """
        raw, status = _daqp_text(exitflag)
        if status != "optimal":
            return self._failed(status, raw, iterations, fallback)
        np.dot(self._AH, x, out=self._y)
        fval = float(np.dot(x, self._Hx))
        if self._f_nonzero:
            fval += float(np.dot(self._f, x))
        if self.settings.verify:
            why = self._check(x, lam, fval)
            if why:
                return self._failed("verification_failed", f"{raw}; {why}", iterations,
                                    fallback)
        return (x, fval, "optimal", raw, iterations, fallback)


class DAQPWarmSolver(_DAQPBase):
    """``"daqp"``: persistent, warm-started ``daqp.Model`` (updates bupper only).

    The workspace (factorisations of ``2H`` and ``A R^{-1}``) is set up once, at
    construction, so that its cost is a design-time cost and not the first
    control step's.  Each solve calls ``update(bupper=b)`` (and ``f`` when it
    changes) and re-solves from the previous working set.  Any failure of the warm attempt (negative return of
    ``update``, a non-positive exit flag, a failed verification) triggers a
    fresh ``setup`` and a cold solve, reported in :attr:`QPSolution.fallback`.
    """

    backend = "daqp"

    def __init__(self, H, A, settings):
        super().__init__(H, A, settings)
        self._with_f = False        # workspace set up with a linear term
        self._model = None
        self._empty_sense = np.zeros(self._m_solver, dtype=np.intc)
        self._setup()               # b = 0 here; every solve loads its own bupper

    def _setup(self) -> int:
        """(Re)build the workspace from scratch for the loaded b, f; return DAQP's flag."""
        model = daqp.Model()
        model.settings = self._daqp_settings
        flag, _ = model.setup(self._H2, self._f if self._with_f else None, self._A, self._b)
        self._model = model if flag >= 0 else None
        self._f_dirty = False
        return flag

    def reset(self) -> None:
        """Forget the warm start: the next solve starts from an empty working set.

        The factorised workspace is kept and only its working set is cleared
        (``update(sense=0)``, about 10 us); the next solve then equals a cold
        ``daqp.solve``.  A workspace that a failed update corrupted (see the module
        docstring) is never kept: every failure path rebuilds it with ``setup``, and
        if clearing the working set itself fails the workspace is rebuilt too.
        """
        if self._model is None or self._model.update(sense=self._empty_sense) < 0:
            self._setup()

    def _solve_loaded(self) -> _Outcome:
        if self._f_given and not self._with_f:
            self._with_f = True     # first linear term: rebuild with f (never undone)
            self._model = None
        model = self._model
        fallback = ""
        iterations = 0
        if model is not None:
            if self._f_dirty:
                flag = model.update(bupper=self._b, f=self._f)
                self._f_dirty = False
            else:
                flag = model.update(bupper=self._b)
            if flag < 0:
                fallback = f"daqp.Model.update returned {flag}"
            else:
                x, fval, exitflag, info = model.solve()
                iterations = info["iterations"]
                out = self._outcome(x, exitflag, info["lam"], iterations)
                if out[2] == "optimal":
                    return out
                fallback = f"warm attempt rejected ({out[2]}): {out[3]}"
        # Cold solve from a freshly built workspace.
        flag = self._setup()
        if self._model is None:
            raw, status = _daqp_text(flag)
            return self._failed(status, f"setup: {raw}", iterations, fallback)
        x, fval, exitflag, info = self._model.solve()
        if fallback:
            fallback += "; workspace rebuilt and solved cold"
        return self._outcome(x, exitflag, info["lam"], iterations + info["iterations"],
                             fallback)


class DAQPColdSolver(_DAQPBase):
    """``"daqp-cold"``: ``daqp.solve`` one-shot (setup and solve) at every call."""

    backend = "daqp-cold"

    def __init__(self, H, A, settings):
        super().__init__(H, A, settings)
        self._blower = np.full(self._m_solver, -1e30)
        self._sense = np.zeros(self._m_solver, dtype=np.intc)

    def _solve_loaded(self) -> _Outcome:
        x, fval, exitflag, info = daqp.solve(
            self._H2, self._f, self._A, self._b, self._blower, self._sense,
            **self._daqp_settings,
        )
        return self._outcome(x, exitflag, info["lam"], info["iterations"])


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
        self._solver = clarabel.DefaultSolver(self._P, self._f, self._Acsc, self._b,
                                              self._cones, st)
        if not self._solver.is_data_update_allowed():  # pragma: no cover - presolve is off
            raise RuntimeError("clarabel does not allow data updates with these settings")

    def _solve_loaded(self) -> _Outcome:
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
        return (np.asarray(sol.x, dtype=float), float(sol.obj_val), status, raw,
                int(sol.iterations), "")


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

    def _solve_loaded(self) -> _Outcome:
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
        return (np.array(self._w.value, dtype=float), float(self._problem.value), status,
                raw, iterations, "")


_SOLVER_CLASSES = {
    "daqp": (DAQPWarmSolver, DAQPSettings),
    "daqp-cold": (DAQPColdSolver, DAQPSettings),
    "clarabel": (ClarabelSolver, ClarabelSettings),
    "cvxpy-clarabel": (CvxpyClarabelSolver, ClarabelSettings),
}


def make_qp_solver(H, A, *, backend: str, **options) -> QPSolver:
    """Build a solver for ``min w' H w + f' w  s.t.  A w <= b`` (QP (33)/(36)).

    ``H`` and ``A`` are fixed here (validated and factorised once); each
    :meth:`QPSolver.solve` call passes only the new ``b`` of (38).

    Parameters
    ----------
    H : (n, n) array_like
        Symmetric positive definite Hessian (the objective is ``w' H w``, no
        factor 1/2).  Asymmetry up to 1e-10 relative is symmetrised away.
    A : (m, n) array_like
        Constraint matrix.
    backend : {"daqp", "daqp-cold", "clarabel", "cvxpy-clarabel"}
        Backend name, see :data:`BACKENDS` and the module docstring.
    **options
        Backend settings: fields of :class:`DAQPSettings` for the DAQP backends,
        of :class:`ClarabelSettings` for the clarabel ones.

    Returns
    -------
    QPSolver

    Raises
    ------
    ValueError
        For an unknown backend or option (the message lists the valid names), or
        invalid ``H`` / ``A``.
    """
    if backend not in _SOLVER_CLASSES:
        raise ValueError(f"unknown QP backend {backend!r}; valid backends: {', '.join(BACKENDS)}")
    cls, settings_cls = _SOLVER_CLASSES[backend]
    valid = [fld.name for fld in dataclasses.fields(settings_cls)]
    unknown = sorted(set(options) - set(valid))
    if unknown:
        raise ValueError(
            f"unknown option(s) {', '.join(unknown)} for backend {backend!r}; "
            f"valid options: {', '.join(valid)}"
        )
    return cls(H, A, settings_cls(**options))


def _validate_problem(H, A):
    """Check shapes, finiteness, symmetry and positive definiteness; return copies."""
    H = np.array(H, dtype=float, copy=True)
    A = np.array(A, dtype=float, copy=True)
    if H.ndim != 2 or H.shape[0] != H.shape[1] or H.shape[0] < 1:
        raise ValueError(f"H must be a square (n, n) matrix with n >= 1, got shape {H.shape}")
    n = H.shape[0]
    if A.ndim != 2 or A.shape[1] != n or A.shape[0] < 1:
        raise ValueError(f"A must have shape (m, {n}) with m >= 1, got {A.shape}")
    if not np.isfinite(H).all():
        raise ValueError("H must be finite")
    if not np.isfinite(A).all():
        raise ValueError("A must be finite")
    asym = float(np.abs(H - H.T).max())
    if asym > 1e-10 * max(float(np.abs(H).max()), 1e-300):
        raise ValueError(f"H must be symmetric, got max |H - H'| = {asym:.3e}")
    H = np.ascontiguousarray(0.5 * (H + H.T))
    try:
        np.linalg.cholesky(H)
    except np.linalg.LinAlgError:
        raise ValueError("H must be positive definite (Cholesky factorisation failed)") from None
    return H, np.ascontiguousarray(A)


def benchmark_backends(H, A, bs, backends=BACKENDS, **options_by_backend) -> dict:
    """Time each backend on a sequence of right-hand sides (like an MPC run).

    Parameters
    ----------
    H : (n, n) array_like
        Hessian, as for :func:`make_qp_solver`.
    A : (m, n) array_like
        Constraint matrix.
    bs : (N, m) array_like
        Right-hand sides, solved in order (warm starts carry over).
    backends : sequence of str
        Backend names.
    **options_by_backend
        Optional per-backend option dicts keyed by the backend name with "-"
        replaced by "_", e.g. ``daqp={"primal_tol": 1e-9}``.

    Returns
    -------
    dict
        ``{backend: {"median_s", "p99_s", "max_s", "mean_iterations",
        "max_iterations", "n_solves", "n_failed", "n_fallback"}}`` with
        per-solve wall-clock times from :attr:`QPSolution.solve_time_s`.
    """
    bs = np.asarray(bs, dtype=float)
    if bs.ndim != 2 or bs.shape[0] < 1:
        raise ValueError(f"bs must have shape (N, m) with N >= 1, got {bs.shape}")
    out = {}
    for name in backends:
        opts = options_by_backend.get(name.replace("-", "_"), {})
        solver = make_qp_solver(H, A, backend=name, **opts)
        times = np.empty(bs.shape[0])
        iters = np.empty(bs.shape[0])
        failed = fallback = 0
        for k, b in enumerate(bs):
            sol = solver.solve(b)
            times[k] = sol.solve_time_s
            iters[k] = sol.iterations
            failed += not sol.success
            fallback += bool(sol.fallback)
        out[name] = {
            "median_s": float(np.median(times)),
            "p99_s": float(np.percentile(times, 99)),
            "max_s": float(times.max()),
            "mean_iterations": float(iters.mean()),
            "max_iterations": int(iters.max()),
            "n_solves": int(bs.shape[0]),
            "n_failed": int(failed),
            "n_fallback": int(fallback),
        }
    return out
