"""The HiGHS LP backend of :mod:`cmdlib.sets`, and :func:`maximise_linear` (the LP (39)).

All LPs go through HiGHS (``highspy``). Problems with many LPs over one polyhedron (the MAS,
redundancy removal, section polygons) keep one persistent HiGHS model of the *dual* LP
``min b'y s.t. A'y = c, y >= 0`` (:class:`SupportLP`): a new objective ``c`` only changes the
equality right-hand sides, a new row of ``A`` is a new column, and dropping a row fixes its
column at zero, so every solve is a warm-started dual simplex (its basis is ``n`` x ``n``, not
``m`` x ``m``).

LPs are solved in an orthonormal basis of the row space, which drops directions the
constraints never see (a common translation of positions and references, free decision
variables): they would make the set unbounded and the simplex bases singular. If HiGHS's dual
simplex still ends in an undecided status, the LP is re-solved cold with the primal simplex,
then with the interior-point method; a remaining failure raises ``RuntimeError``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import highspy
import numpy as np
from highspy._core import _Highs  # the bare C++ class: no Python callback plumbing, no banner

from .common import as_matrix, as_vector, normalise_rows, row_space_basis

__all__ = ["LPResult", "maximise_linear"]

_INF = highspy.kHighsInf
_MS = highspy.HighsModelStatus
_BASIS_LOWER = highspy.HighsBasisStatus.kLower
_DEFINITE_STATUSES = (_MS.kOptimal, _MS.kInfeasible, _MS.kUnbounded, _MS.kUnboundedOrInfeasible, _MS.kModelEmpty)
_FALLBACK_SOLVERS = (("simplex_strategy", 4, 1), ("solver", "ipm", "simplex"))


@dataclass(frozen=True, eq=False)
class LPResult:
    """Result of :func:`maximise_linear`."""

    value: float  # optimal value; +inf if unbounded, -inf if infeasible (max over the empty set)
    argmax: np.ndarray | None  # (n,) A maximiser; None unless status == "optimal"
    status: str  # "optimal", "infeasible", "unbounded" or HiGHS's description of another outcome
    success: bool  # true iff status == "optimal"
    unbounded: bool  # true iff the objective is unbounded above on a non-empty feasible set


# ---------------------------------------------------------------------------------------- HiGHS models
def _new_highs():
    h = _Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("presolve", "off")
    h.setOptionValue("solver", "simplex")
    return h


def _csr(A: np.ndarray):
    """Row-wise sparse triplets of ``A``: (starts, column indices, values)."""
    mask = A != 0.0
    counts = mask.sum(axis=1)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int32)
    return starts, np.nonzero(mask)[1].astype(np.int32), A[mask]


class SupportLP:
    """Persistent HiGHS model for ``max c'z s.t. A z <= b`` with ``z`` free, kept in dual form.

    The HiGHS model is ``min b'y s.t. A'y = c, y >= 0``: rows of ``A`` are its columns, ``c`` its
    equality right-hand side. The primal maximiser is the dual of the equality rows, and a
    primal recession direction is the dual ray when the dual model is infeasible. The primal
    polyhedron must be known to be non-empty (then "dual infeasible" means "unbounded").
    """

    def __init__(self, n: int):
        self.n = int(n)
        self._h = _new_highs()
        lp = highspy.HighsLp()
        lp.num_col_ = 0
        lp.num_row_ = self.n
        lp.row_lower_ = np.zeros(self.n)
        lp.row_upper_ = np.zeros(self.n)
        self._h.passModel(lp)
        self._ridx = np.arange(self.n, dtype=np.int32)
        self.n_rows = 0
        self.n_solves = 0
        self.n_fallbacks = 0
        self._A = np.empty((64, self.n))
        self._b = np.empty(64)
        self._active = np.empty(64, dtype=bool)

    def add_rows(self, A: np.ndarray, b: np.ndarray) -> None:
        """Append the rows ``A z <= b`` to the LP."""
        A = np.atleast_2d(A)
        k = A.shape[0]
        if k == 0:
            return
        while self.n_rows + k > self._A.shape[0]:
            grow = self._A.shape[0]
            self._A = np.vstack([self._A, np.empty((grow, self.n))])
            self._b = np.concatenate([self._b, np.empty(grow)])
            self._active = np.concatenate([self._active, np.empty(grow, dtype=bool)])
        self._A[self.n_rows:self.n_rows + k] = A
        self._b[self.n_rows:self.n_rows + k] = b
        self._active[self.n_rows:self.n_rows + k] = True
        starts, rows_idx, values = _csr(A)
        self._h.addCols(k, np.asarray(b, dtype=float), np.zeros(k), np.full(k, _INF), int(values.size), starts,
                        rows_idx, values)
        self.n_rows += k

    def set_active(self, k: int, active: bool) -> None:
        """Switch row ``k`` on or off (off: its dual variable, a column here, is fixed at zero)."""
        self._active[k] = active
        self._h.changeColBounds(int(k), 0.0, _INF if active else 0.0)

    def get_basis(self):
        """The current simplex basis (to warm-start a later, similar LP)."""
        return self._h.getBasis()

    def set_basis(self, basis) -> bool:
        """Restore a basis saved by get_basis (rows added since are nonbasic at zero)."""
        n_saved = len(basis.col_status)
        if n_saved > self.n_rows or not basis.valid:
            return False
        if n_saved < self.n_rows:
            basis.col_status = list(basis.col_status) + [_BASIS_LOWER] * (self.n_rows - n_saved)
        return self._h.setBasis(basis) == highspy.HighsStatus.kOk

    def dual_weights(self) -> np.ndarray:
        """Weights ``y >= 0`` on the rows from the last solve (the dual model's primal values)."""
        return np.asarray(self._h.getSolution().col_value, dtype=float)[: self.n_rows]

    def maximise(self, c: np.ndarray):
        """Return (kind, value, z, ray); kind in {"optimal", "unbounded"}."""
        c = np.asarray(c, dtype=float)
        self._h.changeRowsBounds(self.n, self._ridx, c, c)
        self._h.run()
        self.n_solves += 1
        status = self._h.getModelStatus()
        if status == _MS.kOptimal:
            value = self._h.getInfo().objective_function_value
            z = np.asarray(self._h.getSolution().row_dual, dtype=float)
            return "optimal", float(value), z, None
        if status in (_MS.kInfeasible, _MS.kUnboundedOrInfeasible):
            _, exists, values = self._h.getDualRay()
            ray = np.asarray(values, dtype=float) if exists else None
            return "unbounded", math.inf, None, ray
        if status == _MS.kModelEmpty:  # no rows at all: unbounded unless c = 0
            if np.any(c != 0.0):
                return "unbounded", math.inf, None, None
            return "optimal", 0.0, np.zeros(self.n), None
        return self._fallback(c, self._h.modelStatusToString(status))

    def _fallback(self, c: np.ndarray, reason: str):
        """Numerical failure of the warm dual solve: solve the primal LP from scratch."""
        self.n_fallbacks += 1
        self._h.clearSolver()  # the next warm solve starts from a fresh factorisation
        act = self._active[: self.n_rows]
        model = PrimalLP(self._A[: self.n_rows][act], self._b[: self.n_rows][act],
                         np.full(self.n, -np.inf), np.full(self.n, np.inf))
        status, value, z, _ = model.maximise(c)
        if status == "optimal":
            return "optimal", value, z, None
        if status == "unbounded":
            return "unbounded", math.inf, None, None
        raise RuntimeError(f"HiGHS support LP failed: {reason} (warm dual model), then {status} (fresh primal "
                           f"model); {self.n} variables, {int(act.sum())} rows")


class PrimalLP:
    """Persistent HiGHS model of ``max c'z s.t. A z <= b, lo <= z <= hi`` (rhs may change)."""

    def __init__(self, A: np.ndarray, b: np.ndarray, lower: np.ndarray, upper: np.ndarray):
        m, n = A.shape
        self.m, self.n = m, n
        self._h = _new_highs()
        lp = highspy.HighsLp()
        lp.num_col_ = n
        lp.num_row_ = 0
        lp.col_cost_ = np.zeros(n)
        lp.col_lower_ = np.where(np.isfinite(lower), lower, -_INF)
        lp.col_upper_ = np.where(np.isfinite(upper), upper, _INF)
        lp.sense_ = highspy.ObjSense.kMaximize
        self._h.passModel(lp)
        self._cidx = np.arange(n, dtype=np.int32)
        self._ridx = np.arange(m, dtype=np.int32)
        if m:
            starts, cols, values = _csr(A)
            self._h.addRows(m, np.full(m, -_INF), np.asarray(b, dtype=float), int(values.size), starts, cols, values)
        self._rhs = np.asarray(b, dtype=float).copy()

    @classmethod
    def free(cls, A: np.ndarray, b: np.ndarray) -> "PrimalLP":
        """The model with every variable free."""
        n = A.shape[1]
        return cls(A, b, np.full(n, -np.inf), np.full(n, np.inf))

    def set_rhs(self, b: np.ndarray) -> None:
        """Replace the right-hand side of every row by ``b``."""
        self._rhs = np.asarray(b, dtype=float).copy()
        if self.m:
            self._h.changeRowsBounds(self.m, self._ridx, np.full(self.m, -_INF), b)

    def _run(self, c: np.ndarray):
        self._h.changeColsCost(self.n, self._cidx, c)
        self._h.run()
        status = self._h.getModelStatus()
        # The dual simplex can end in "unknown" (failing to prove infeasibility of a nearly
        # feasible slice): retry cold with the primal simplex, then the interior-point solver.
        for option, value, default in _FALLBACK_SOLVERS:
            if status in _DEFINITE_STATUSES:
                break
            self._h.clearSolver()
            self._h.setOptionValue(option, value)
            self._h.run()
            self._h.setOptionValue(option, default)
            status = self._h.getModelStatus()
        return status

    def _resolve_ambiguous(self, c: np.ndarray):
        """Decide HiGHS's "unbounded or infeasible" by a solve with a zero objective."""
        feasible = self._run(np.zeros(self.n))
        self._h.changeColsCost(self.n, self._cidx, c)
        if feasible == _MS.kOptimal:
            return _MS.kUnbounded
        if feasible == _MS.kInfeasible:
            return _MS.kInfeasible
        return feasible

    def maximise(self, c: np.ndarray):
        """Return (status str, value, z or None, number of solves)."""
        c = np.asarray(c, dtype=float)
        status = self._run(c)
        solves = 1
        if status == _MS.kUnboundedOrInfeasible:
            status = self._resolve_ambiguous(c)
            solves += 1
        if status == _MS.kOptimal:
            value = float(self._h.getInfo().objective_function_value)
            z = np.asarray(self._h.getSolution().col_value, dtype=float)
            return "optimal", value, z, solves
        if status == _MS.kInfeasible:
            return "infeasible", -math.inf, None, solves
        if status == _MS.kUnbounded:
            return "unbounded", math.inf, None, solves
        if status == _MS.kModelEmpty:  # no columns (or no rows): rows read 0 <= b
            if self.m and np.min(self._rhs) < 0:
                return "infeasible", -math.inf, None, solves
            if np.any(c != 0):
                return "unbounded", math.inf, None, solves
            return "optimal", 0.0, np.zeros(self.n), solves
        return self._h.modelStatusToString(status).lower(), math.nan, None, solves


# ---------------------------------------------------------------------------------------- public LP
def _parse_bounds(bounds, n: int):
    """(lower, upper) arrays from per-variable ``(lo, hi)`` pairs (``None`` = no bound)."""
    if bounds is None:
        return np.full(n, -np.inf), np.full(n, np.inf)
    bnd = np.array([[-np.inf if lo is None else lo, np.inf if hi is None else hi] for lo, hi in bounds], dtype=float)
    if bnd.shape != (n, 2):
        raise ValueError(f"bounds must have shape ({n}, 2), got {bnd.shape}")
    if np.any(np.isnan(bnd)):
        raise ValueError("bounds must not contain NaN")
    lower, upper = bnd[:, 0], bnd[:, 1]
    bad = np.nonzero(lower > upper)[0]
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"bounds[{i}] has lower {lower[i]} > upper {upper[i]}")
    return lower, upper


def maximise_linear(c, A, b, *, bounds=None) -> LPResult:
    """Solve ``max c'z s.t. A z <= b`` (and optional variable bounds) with HiGHS.

    Equation (39) of the paper, the implied-constraint LP: the largest feasible value of one
    state with the others fixed (fold the fixed states into ``b`` and maximise the free one).

    ``A`` (m, n) may have m = 0 rows; ``bounds`` (n, 2) are per-variable ``(lower, upper)``,
    ``None`` or infinite for none, by default every variable free (unlike
    ``scipy.optimize.linprog``, whose default is z >= 0).  The result's ``value`` is ``+inf`` if
    unbounded and ``-inf`` if infeasible (``status`` says which).  ValueError for inconsistent
    shapes, non-finite data or a lower bound above an upper bound.
    """
    c = np.asarray(c, dtype=float)
    if c.ndim != 1:
        raise ValueError(f"c must be a 1-D array, got shape {c.shape}")
    n = c.shape[0]
    if not np.all(np.isfinite(c)):
        raise ValueError("c must be finite, got non-finite entries")
    A = np.asarray(A, dtype=float)
    if A.size == 0:
        A = A.reshape(0, n)
    A = as_matrix(A, "A", n)
    b = as_vector(b, "b", A.shape[0])
    lower, upper = _parse_bounds(bounds, n)
    if bounds is None and A.shape[0]:
        status, value, z = _maximise_reduced(c, A, b)
    else:
        status, value, z, _ = PrimalLP(A, b, lower, upper).maximise(c)
    return LPResult(value=value, argmax=z, status=status, success=status == "optimal", unbounded=status == "unbounded")


def _maximise_reduced(c: np.ndarray, A: np.ndarray, b: np.ndarray):
    """``max c'z s.t. A z <= b`` (z free) in an orthonormal basis of the row space of A.

    Directions outside the row space are unconstrained: a component of ``c`` along them makes a
    feasible problem unbounded. Removing them keeps the LP basis nonsingular.
    """
    Q = row_space_basis(A)
    _, _, _, nonzero = normalise_rows(A, b)
    if np.any(~nonzero & (b < 0)):
        return "infeasible", -math.inf, None  # a zero row with 0 <= b < 0
    c_row = Q @ (Q.T @ c)
    model = PrimalLP.free(A[nonzero] @ Q, b[nonzero])
    if np.linalg.norm(c - c_row) > 1e-12 * max(1.0, float(np.linalg.norm(c))):
        status, _, _, _ = model.maximise(np.zeros(Q.shape[1]))
        if status == "optimal":
            return "unbounded", math.inf, None
        return status, (-math.inf if status == "infeasible" else math.nan), None
    status, value, w, _ = model.maximise(Q.T @ c)
    return status, value, (Q @ w if w is not None else None)


def chebyshev_centre(An: np.ndarray, bn: np.ndarray, max_radius: float = 1.0):
    """Centre and radius (capped at ``max_radius``) of the largest ball in ``An z <= bn``.

    The rows of ``An`` must have unit norm. Returns ``(None, -inf)`` if the set is empty and
    ``(None, inf)`` if the radius is unbounded (only possible with ``max_radius = inf``).
    """
    m, n = An.shape
    A_ext = np.hstack([An, np.ones((m, 1))])
    lower = np.concatenate([np.full(n, -np.inf), [0.0]])
    upper = np.concatenate([np.full(n, np.inf), [max_radius]])
    model = PrimalLP(A_ext, bn, lower, upper)
    c = np.zeros(n + 1)
    c[-1] = 1.0
    status, value, z, _ = model.maximise(c)
    if status == "infeasible":
        return None, -math.inf
    if status == "unbounded":
        return None, math.inf
    if status != "optimal":
        raise RuntimeError(f"HiGHS Chebyshev-centre LP failed: {status}")
    return z[:n], float(z[n])
