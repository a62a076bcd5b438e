"""The QP interface shared by every backend: problem checks, the solution value, the solver base class.

:class:`QPSolver` solves ``min w' H w + f' w  s.t.  A w <= b`` (the QP (33)/(36) of the
paper) for a varying ``b``; a backend subclass implements ``_solve_loaded`` on the owned,
checked buffers.  Every call returns a frozen :class:`QPSolution` whose ``status`` is one of
:data:`STATUSES`.

Rows of ``A`` that are identically zero (a constraint that does not depend on
``w``, e.g. a steady-state row when c_inf is switched off) are removed from the
solver data and checked directly (``b_i >= -1e-9``, else ``"infeasible"``):
DAQP treats them as "immutable", its update returns -1 when such a bound turns
negative and the next solve still reports exitflag 1 with ``w = 0``.
"""

from __future__ import annotations

import abc
import math
import time
from dataclasses import dataclass

import numpy as np

__all__ = ["STATUSES", "Outcome", "QPSolution", "QPSolver", "validate_problem", "check_positive", "check_count"]

#: Normalised statuses of :class:`QPSolution` (``success`` iff ``"optimal"``).
STATUSES = ("optimal", "optimal_inaccurate", "infeasible", "unbounded", "iteration_limit", "time_limit",
            "numerical_error", "verification_failed")

# Absolute tolerance on b for rows of A that are identically zero (0 <= b_i).
_ZERO_ROW_TOL = 1e-9


def check_positive(settings, names) -> None:
    """Raise ``ValueError`` naming the field unless each of ``names`` is a finite number > 0."""
    for name in names:
        value = getattr(settings, name)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


def check_count(name, value) -> None:
    """Raise ``ValueError`` naming the field unless ``value`` is an integer >= 1."""
    if not (isinstance(value, (int, np.integer)) and value >= 1):
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")


@dataclass(frozen=True, slots=True)
class QPSolution:
    """Result of one :meth:`QPSolver.solve` call."""

    # (n,) minimiser of w' H w + f' w s.t. A w <= b.  A read-only NaN array when the backend returned no usable point
    # (infeasible, unbounded, error); the approximate point for "optimal_inaccurate".  Use it only when success is true
    w: np.ndarray
    objective: float  # w' H w + f' w at w (NaN when w is)
    status: str  # normalised status, one of :data:`STATUSES`
    raw_status: str  # the backend's own status text (DAQP exit flag, clarabel SolverStatus, cvxpy status)
    success: bool  # true iff status == "optimal"
    iterations: int  # solver iterations (summed over both attempts after a fallback)
    # wall-clock time of the whole solve call (time.perf_counter), including checks and any fallback
    solve_time_s: float
    backend: str  # name of the backend that produced the solution
    # empty if the first attempt was accepted; otherwise why the warm result was rejected and the problem re-solved cold
    # from a rebuilt workspace
    fallback: str = ""


#: What a backend's ``_solve_loaded`` returns: ``(w, objective, status, raw_status,
#: iterations, fallback)``; :meth:`QPSolver.solve` adds success, timing and the name.
Outcome = tuple


class QPSolver(abc.ABC):
    """Solver of ``min w' H w + f' w  s.t.  A w <= b`` for a varying ``b``.

    Build with :func:`make_qp_solver`; ``H`` and ``A`` are fixed at construction; one subclass
    per backend.  ``backend`` names it, ``n`` and ``m`` are the numbers of variables and of rows
    (zero rows included), ``settings`` the validated backend settings.
    """

    backend = ""

    def __init__(self, H, A, settings):
        H, A = validate_problem(H, A)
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
        self._start = None                      # working-set hint of this call (solver rows)
        self._nan_w = np.full(self.n, np.nan)
        self._nan_w.setflags(write=False)

    # -- public API ---------------------------------------------------------

    def solve(self, b, *, f=None, start=None) -> QPSolution:
        """Solve the QP for the finite right-hand side ``b`` (m,) of (38), linear term ``f`` (n,) or zero.

        ``start`` (m,) bool: rows to start from as the working set, in place of the previous
        solve's (a hint for an active-set backend: it changes the iterations, never the solution;
        the backends without a warm start ignore it).  ``success`` is true only for a solution the
        backend reported (and, for DAQP, this module verified) optimal.  ValueError if ``b`` or
        ``f`` has the wrong shape or a non-finite entry.
        """
        t0 = time.perf_counter()
        bad_row = self._load(b, f)
        self._start = None if start is None else self._load_start(start)
        if bad_row >= 0:
            w, obj, status, raw, iterations, fallback = (
                self._nan_w, math.nan, "infeasible", f"row {bad_row} of A is zero and b[{bad_row}] < 0", 0, "")
        else:
            w, obj, status, raw, iterations, fallback = self._solve_loaded()
        t1 = time.perf_counter()
        return QPSolution(w, obj, status, raw, status == "optimal", iterations, t1 - t0, self.backend, fallback)

    def reset(self) -> None:
        """Forget any warm-start information (a no-op for cold backends)."""

    def active_set(self) -> np.ndarray | None:
        """Rows with a positive multiplier at the last successful solve, (m,) bool; None if unknown.

        Only the DAQP backends report it (the working set DAQP ended with); the others return None.
        """
        return None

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

    def _load_start(self, start) -> np.ndarray:
        """Check a working-set hint ((m,) bool) and return it on the solver's rows."""
        start = np.asarray(start)
        if start.shape != (self.m,) or start.dtype != np.bool_:
            raise ValueError(f"start must be a bool array of shape ({self.m},), got {start.dtype} {start.shape}")
        return start if self._keep_rows is None else start[self._keep_rows]

    def _failed(self, status, raw_status, iterations, fallback="") -> Outcome:
        return (self._nan_w, math.nan, status, raw_status, int(iterations), fallback)

    @abc.abstractmethod
    def _solve_loaded(self) -> Outcome:
        """Solve for the loaded ``self._b``, ``self._f``; return an outcome tuple."""


def validate_problem(H, A):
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
