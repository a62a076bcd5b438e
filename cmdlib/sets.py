"""Polyhedral set computations for Sections III-F and III-H of the paper.

Generic tools on polyhedra ``{z : A z <= b}``, independent of the robot:

- :func:`maximise_linear`: one LP, ``max c'z s.t. A z <= b`` (the implied-constraint LP (39)).
- :func:`remove_redundant_rows`: the minimal row subset describing the same polyhedron.
- :func:`limit_projector`: ``Pi = lim_j Psi^j`` for a marginally stable ``Psi``.
- :func:`maximal_admissible_set`: the maximal admissible set (MAS) of ``Z+ = Psi Z`` under
  ``G Psi^j Z <= f`` for all ``j >= 0`` (Gilbert & Tan 1991, the paper's ref. [17]), i.e. the
  constraint stack (38) truncated at its determinedness index and made minimal.
- :func:`section_polygon`, :func:`grid_section`: exact 2-D cross-sections of a projected
  polyhedron (the MCAS sections of Figs 5-6), and the paper's grid method to check them.
- :func:`polygon_area`, :func:`polygon_contains`, :func:`polygon_covers_box`.

LP backend
----------
All LPs go through HiGHS (``highspy``). Problems with many LPs over one polyhedron (the MAS,
redundancy removal, section polygons) keep one persistent HiGHS model of the *dual* LP
``min b'y s.t. A'y = c, y >= 0``: a new objective ``c`` only changes the equality right-hand
sides, a new row of ``A`` is a new column, and dropping a row fixes its column at zero, so every
solve is a warm-started dual simplex (its basis is ``n`` x ``n``, not ``m`` x ``m``). Measured on
the controller's MAS polytope (436 rows, 50 variables, random objectives, busy machine): about
8 ms per LP against 17 ms for a persistent primal model and 40 ms for
``scipy.optimize.linprog``; with the similar consecutive objectives of the algorithms below a
warm solve takes about 1 ms, most of it HiGHS's fixed per-solve cost. So LPs are avoided
wherever a cheap exact certificate exists:

- a row is *not* redundant if a point known to lie in the set violates it (a pool of LP
  maximisers kept inside the set by pulling them towards an interior point), or if a ray from an
  interior point leaves the polyhedron through that row alone;
- in the MAS iteration a row *is* implied if the LP dual certificate of the same row one step
  earlier, shifted by ``Psi``, already bounds it (see :class:`_MASBuilder`).

Certificates only skip an LP whose answer they prove, so the result is the one a plain
one-LP-per-row implementation gives. LPs are solved in an orthonormal basis of the row space
(for the MAS: the observable subspace of ``(Psi, G)``), which drops directions the constraints
never see (a common translation of positions and references, free decision variables): they
would make the set unbounded and the simplex bases singular. If HiGHS's dual simplex still ends
in an undecided status, the LP is re-solved cold with the primal simplex, then with the
interior-point method; a remaining failure raises ``RuntimeError``.

Tolerances
----------
Rows are normalised to unit Euclidean norm before any test. A row ``a z <= b`` counts as
implied (redundant) when ``max a z`` over the other rows is ``<= b + tol`` in these normalised
units, i.e. ``tol`` is a distance in the space of ``z``. HiGHS solves to its default feasibility
tolerance of 1e-7, so rows implied to within less than about 1e-7 may go either way; both
outcomes describe the same set to that accuracy.

Performance note: these routines do many small matrix products. With OpenBLAS's default
threading on a busy 2-core machine (pytest-xdist workers, notebook kernels) each small product
can cost milliseconds; ``OPENBLAS_NUM_THREADS=1`` in the environment makes the MAS of the
paper's controller 1.5-3 times faster under load.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass

import highspy
import numpy as np
import scipy.linalg

try:  # the bare C++ class: no Python callback plumbing and no start-up banner
    from highspy._core import _Highs as _HighsClass
except ImportError:  # pragma: no cover - other highspy layouts
    _HighsClass = highspy.Highs

__all__ = [
    "DEFAULT_EPS",
    "LPResult",
    "MASResult",
    "Section",
    "GridSection",
    "maximise_linear",
    "remove_redundant_rows",
    "limit_projector",
    "maximal_admissible_set",
    "section_polygon",
    "grid_section",
    "polygon_area",
    "polygon_contains",
    "polygon_covers_box",
]

_INF = highspy.kHighsInf
_MS = highspy.HighsModelStatus
_BASIS_LOWER = highspy.HighsBasisStatus.kLower
_DEFINITE_STATUSES = (_MS.kOptimal, _MS.kInfeasible, _MS.kUnbounded, _MS.kUnboundedOrInfeasible,
                      _MS.kModelEmpty)
_FALLBACK_SOLVERS = (("simplex_strategy", 4, 1), ("solver", "ipm", "simplex"))
#: Default relative tightening of the steady-state rows of the MAS (see maximal_admissible_set).
DEFAULT_EPS = 1e-3
#: Rows whose norm is below this fraction of the largest row norm are treated as zero rows.
_ZERO_ROW_RTOL = 1e-12
#: Fixed seed of the random ray directions used as redundancy pre-checks.
_RAY_SEED = 20190601


# ----------------------------------------------------------------------------------------
# Result types
# ----------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class LPResult:
    """Result of :func:`maximise_linear`.

    Attributes
    ----------
    value : float
        Optimal value; ``+inf`` if unbounded, ``-inf`` if infeasible (max over the empty set).
    argmax : (n,) ndarray or None
        A maximiser; ``None`` unless ``status == "optimal"``.
    status : str
        ``"optimal"``, ``"infeasible"``, ``"unbounded"`` or HiGHS's description of another outcome.
    success : bool
        True iff ``status == "optimal"``.
    unbounded : bool
        True iff the objective is unbounded above on a non-empty feasible set.
    """

    value: float
    argmax: np.ndarray | None
    status: str
    success: bool
    unbounded: bool


@dataclass(frozen=True, eq=False)
class MASResult:
    """Maximal admissible set ``{Z : F Z <= t}`` from :func:`maximal_admissible_set`.

    Attributes
    ----------
    F : (m, nz) ndarray
        Rows ``G[row] Psi^step`` (not normalised; in the units of ``G``), and ``G[row] Pi``
        for the steady-state rows.
    t : (m,) ndarray
        Right-hand sides: ``f[row]``, or ``(1 - eps) f[row]`` for the steady-state rows.
    step : (m,) ndarray of int
        Predicted step ``j`` of each row (``G Psi^j Z_k <= f`` constrains step ``k + j``);
        ``-1`` for the epsilon-tightened steady-state rows. Rows are sorted by step, the
        steady-state rows last.
    row : (m,) ndarray of int
        Index of the row of ``G`` each row of ``F`` derives from.
    determinedness : int
        Smallest ``j*`` with ``O_{j*} = O_{j* + 1}`` (Gilbert-Tan's determinedness index): the rows
        of steps ``0..j*`` (plus the steady-state rows) define the set. If not converged, the
        last step examined.
    converged : bool
        False if ``max_steps`` was reached before a whole block of rows was implied.
    n_lps : int
        Number of LPs solved (construction and redundancy removal).
    eps : float
        Relative tightening of the steady-state rows.
    build_time_s : float
        Wall-clock time of the whole computation.
    n_rows_before_removal : int
        Rows kept by the incremental construction, before the final redundancy removal.
    """

    F: np.ndarray
    t: np.ndarray
    step: np.ndarray
    row: np.ndarray
    determinedness: int
    converged: bool
    n_lps: int
    eps: float
    build_time_s: float
    n_rows_before_removal: int

    @property
    def n_rows(self) -> int:
        """Number of rows of ``F``."""
        return int(self.F.shape[0])

    def contains(self, Z, tol: float = 1e-9) -> np.ndarray:
        """Membership test ``F Z <= t + tol * |F_i|`` for points ``Z : (nz,)`` or ``(N, nz)``."""
        Z = np.asarray(Z, dtype=float)
        norms = np.linalg.norm(self.F, axis=1)
        inside = (Z @ self.F.T) <= self.t + tol * norms
        return np.all(inside, axis=-1)


@dataclass(frozen=True, eq=False)
class Section:
    """2-D projection polygon from :func:`section_polygon`.

    Attributes
    ----------
    vertices : (k, 2) ndarray
        Vertices in counter-clockwise order (k = 0 if empty; k = 1 or 2 for a degenerate
        section). The polygon is an inner approximation: every vertex is an exact support point.
    n_lps : int
        LPs solved.
    tol : float
        Requested tolerance: every accepted edge's outward support value exceeds the edge line by
        less than ``tol`` (a distance in the section coordinates).
    converged : bool
        False if ``max_lps`` stopped the refinement first.
    empty : bool
        True if the polyhedron (and so its section) is empty.
    area : float
        Area of the polygon.
    bounded : bool
        False if the section is unbounded; it was then clipped with the ``box`` passed in.
    max_gap : float
        Largest observed gap between an accepted edge and the true support value (``inf`` for
        edges left unrefined when not converged; 0 for an empty section).
    """

    vertices: np.ndarray
    n_lps: int
    tol: float
    converged: bool
    empty: bool
    area: float
    bounded: bool
    max_gap: float


@dataclass(frozen=True, eq=False)
class GridSection:
    """The paper's grid method (:func:`grid_section`): the p2-range at each fixed p1.

    Attributes
    ----------
    p1 : (N,) ndarray
        Grid values of the first section coordinate.
    lo, hi : (N,) ndarray
        Min and max of the second coordinate at each p1 (``-inf``/``+inf`` if unbounded);
        NaN exactly where ``feasible`` is False.
    feasible : (N,) ndarray of bool
        Whether the slice at p1 is non-empty.
    n_lps : int
        LPs solved.
    """

    p1: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    feasible: np.ndarray
    n_lps: int


# ----------------------------------------------------------------------------------------
# Validation helpers
# ----------------------------------------------------------------------------------------


def _as_matrix(value, name: str, n_cols: int | None = None) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 2:
        raise ValueError(f"{name} must be a 2-D array, got shape {arr.shape}")
    if n_cols is not None and arr.shape[1] != n_cols:
        raise ValueError(f"{name} must have {n_cols} columns, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got non-finite entries")
    return arr


def _as_vector(value, name: str, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got non-finite entries")
    return arr


def _check_tol(tol, name: str = "tol") -> float:
    tol = float(tol)
    if not (math.isfinite(tol) and tol >= 0.0):
        raise ValueError(f"{name} must be a finite number >= 0, got {tol}")
    return tol


def _normalise_rows(A: np.ndarray, b: np.ndarray):
    """Unit-norm rows; returns (An, bn, norms, nonzero mask)."""
    norms = np.linalg.norm(A, axis=1)
    scale = norms.max() if norms.size else 0.0
    nonzero = norms > _ZERO_ROW_RTOL * max(scale, 1e-300)
    safe = np.where(nonzero, norms, 1.0)
    return A / safe[:, None], b / safe, norms, nonzero


# ----------------------------------------------------------------------------------------
# HiGHS models
# ----------------------------------------------------------------------------------------


def _new_highs():
    h = _HighsClass()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("presolve", "off")
    h.setOptionValue("solver", "simplex")
    return h


class _SupportLP:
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
        mask = A != 0.0
        counts = mask.sum(axis=1)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int32)
        rows_idx = np.nonzero(mask)[1].astype(np.int32)
        values = A[mask]
        self._h.addCols(
            k, np.asarray(b, dtype=float), np.zeros(k), np.full(k, _INF),
            int(values.size), starts, rows_idx, values,
        )
        self.n_rows += k

    def set_active(self, k: int, active: bool) -> None:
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
            ray = None
            try:
                _, exists, values = self._h.getDualRay()
                if exists:
                    ray = np.asarray(values, dtype=float)
            except (TypeError, ValueError):  # pragma: no cover - older highspy signatures
                ray = None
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
        model = _PrimalLP(self._A[: self.n_rows][act], self._b[: self.n_rows][act],
                          np.full(self.n, -np.inf), np.full(self.n, np.inf))
        status, value, z, _ = model.maximise(c)
        if status == "optimal":
            return "optimal", value, z, None
        if status == "unbounded":
            return "unbounded", math.inf, None, None
        raise RuntimeError(
            f"HiGHS support LP failed: {reason} (warm dual model), then {status} (fresh primal "
            f"model); {self.n} variables, {int(act.sum())} rows"
        )


class _PrimalLP:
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
            mask = A != 0.0
            counts = mask.sum(axis=1)
            starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int32)
            self._h.addRows(
                m, np.full(m, -_INF), np.asarray(b, dtype=float), int(mask.sum()), starts,
                np.nonzero(mask)[1].astype(np.int32), A[mask],
            )
        self._rhs = np.asarray(b, dtype=float).copy()

    def set_rhs(self, b: np.ndarray) -> None:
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

    def maximise(self, c: np.ndarray):
        """Return (status str, value, z or None, number of solves)."""
        c = np.asarray(c, dtype=float)
        status = self._run(c)
        solves = 1
        if status == _MS.kUnboundedOrInfeasible:
            # ambiguous: decide feasibility with a zero objective
            feasible = self._run(np.zeros(self.n))
            solves += 1
            if feasible == _MS.kOptimal:
                status = _MS.kUnbounded
            elif feasible == _MS.kInfeasible:
                status = _MS.kInfeasible
            else:
                status = feasible
            self._h.changeColsCost(self.n, self._cidx, c)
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


# ----------------------------------------------------------------------------------------
# Public LP and redundancy removal
# ----------------------------------------------------------------------------------------


def maximise_linear(c, A, b, *, bounds=None) -> LPResult:
    """Solve ``max c'z s.t. A z <= b`` (and optional variable bounds) with HiGHS.

    Used for the implied-constraint LP (39): the largest feasible value of one state with the
    others fixed (fold the fixed states into ``b`` and maximise the free one).

    Parameters
    ----------
    c : (n,) array_like
        Objective.
    A : (m, n) array_like
        Constraint matrix (``m`` may be 0).
    b : (m,) array_like
        Right-hand side.
    bounds : (n, 2) array_like, optional
        Per-variable ``(lower, upper)``; ``None`` or infinite entries mean no bound. The default
        leaves every variable free (unlike ``scipy.optimize.linprog``, whose default is z >= 0).

    Returns
    -------
    LPResult
        ``value`` is ``+inf`` if unbounded and ``-inf`` if infeasible; ``status`` says which.

    Raises
    ------
    ValueError
        For inconsistent shapes, non-finite data or a lower bound above an upper bound.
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
    A = _as_matrix(A, "A", n)
    b = _as_vector(b, "b", A.shape[0])
    lower = np.full(n, -np.inf)
    upper = np.full(n, np.inf)
    if bounds is not None:
        bnd = np.array(
            [[-np.inf if lo is None else lo, np.inf if hi is None else hi] for lo, hi in bounds],
            dtype=float,
        )
        if bnd.shape != (n, 2):
            raise ValueError(f"bounds must have shape ({n}, 2), got {bnd.shape}")
        if np.any(np.isnan(bnd)):
            raise ValueError("bounds must not contain NaN")
        lower, upper = bnd[:, 0], bnd[:, 1]
        bad = np.nonzero(lower > upper)[0]
        if bad.size:
            i = int(bad[0])
            raise ValueError(f"bounds[{i}] has lower {lower[i]} > upper {upper[i]}")
    if bounds is None and A.shape[0]:
        status, value, z = _maximise_reduced(c, A, b)
    else:
        status, value, z, _ = _PrimalLP(A, b, lower, upper).maximise(c)
    return LPResult(
        value=value,
        argmax=z,
        status=status,
        success=status == "optimal",
        unbounded=status == "unbounded",
    )


def _row_space_basis(A: np.ndarray, rtol: float = 1e-10) -> np.ndarray:
    """Orthonormal basis ``Q : (n, r)`` of the row space of ``A`` (rows normalised first)."""
    n = A.shape[1]
    if A.shape[0] == 0:
        return np.zeros((n, 0))
    An, _, _, nonzero = _normalise_rows(A, np.zeros(A.shape[0]))
    An = An[nonzero]
    if An.shape[0] == 0:
        return np.zeros((n, 0))
    _, sv, Vh = scipy.linalg.svd(An, full_matrices=False)
    return Vh[sv > rtol * sv[0]].T


def _maximise_reduced(c: np.ndarray, A: np.ndarray, b: np.ndarray):
    """``max c'z s.t. A z <= b`` (z free) in an orthonormal basis of the row space of A.

    Directions outside the row space are unconstrained: a component of ``c`` along them makes a
    feasible problem unbounded. Removing them keeps the LP basis nonsingular.
    """
    Q = _row_space_basis(A)
    _, _, _, nonzero = _normalise_rows(A, b)
    if np.any(~nonzero & (b < 0)):
        return "infeasible", -math.inf, None  # a zero row with 0 <= b < 0
    c_row = Q @ (Q.T @ c)
    A_red = A[nonzero] @ Q
    model = _PrimalLP(A_red, b[nonzero], np.full(Q.shape[1], -np.inf), np.full(Q.shape[1], np.inf))
    if np.linalg.norm(c - c_row) > 1e-12 * max(1.0, float(np.linalg.norm(c))):
        status, _, w, _ = model.maximise(np.zeros(Q.shape[1]))
        if status == "optimal":
            return "unbounded", math.inf, None
        return status, (-math.inf if status == "infeasible" else math.nan), None
    status, value, w, _ = model.maximise(Q.T @ c)
    return status, value, (Q @ w if w is not None else None)


def _chebyshev_centre(An: np.ndarray, bn: np.ndarray):
    """Centre and radius (capped at 1) of the largest ball in ``An z <= bn`` (unit rows)."""
    m, n = An.shape
    A_ext = np.hstack([An, np.ones((m, 1))])
    lower = np.concatenate([np.full(n, -np.inf), [0.0]])
    upper = np.concatenate([np.full(n, np.inf), [1.0]])
    model = _PrimalLP(A_ext, bn, lower, upper)
    c = np.zeros(n + 1)
    c[-1] = 1.0
    status, value, z, _ = model.maximise(c)
    if status == "infeasible":
        return None, -math.inf
    if status != "optimal":
        raise RuntimeError(f"HiGHS Chebyshev-centre LP failed: {status}")
    return z[:n], float(z[n])


def _ray_certificates(An, bn, z0, D, tol, candidates):
    """Rows certified non-redundant by rays ``z0 + s d`` leaving the polyhedron through them alone.

    For each direction ``d`` (a column of ``D``) the first row hit at ``s1`` is certified when the
    second hit ``s2`` is later and the midpoint ``z0 + (s1 + s2)/2 d`` violates the first row by
    more than ``tol`` while satisfying every other row: then that row is not implied.
    """
    m = An.shape[0]
    certified = np.zeros(m, dtype=bool)
    if m == 0 or D.shape[1] == 0:
        return certified
    slack = bn - An @ z0
    for start in range(0, D.shape[1], 512):
        S = D[:, start:start + 512].T @ An.T  # (k, m): one ray per row of S
        with np.errstate(divide="ignore", invalid="ignore"):
            T = np.where(S > 1e-14, slack[None, :] / S, np.inf)
        rays = np.arange(T.shape[0])
        first = np.argmin(T, axis=1)
        s1 = T[rays, first]
        if m > 1:
            T[rays, first] = np.inf
            s2 = T.min(axis=1)
        else:
            s2 = np.full(T.shape[0], np.inf)
        ok = np.isfinite(s1) & (s2 > s1)
        s1 = np.where(ok, s1, 0.0)
        s_mid = np.where(np.isfinite(s2), 0.5 * (s1 + s2), 2.0 * s1 + 1.0)
        violation = S[rays, first] * (s_mid - s1)
        good = ok & (violation > tol)
        certified[first[good]] = True
    return certified & candidates


def _redundancy_pass(lp: _SupportLP, An, bn, tol, z0, hint_points, order, rng):
    """Sequential redundancy removal on a model holding exactly the rows An, bn (all active).

    Returns (keep mask, LPs solved). Rows are tested in ``order``; a redundant row is dropped
    before the next test, so the kept rows define the same set (to ``tol``).
    """
    m, n = An.shape
    keep = np.ones(m, dtype=bool)
    certified = np.zeros(m, dtype=bool)
    if z0 is not None and m:
        n_random = max(256, 8 * n)
        dirs = [rng.standard_normal((n, n_random)), An.T]
        if hint_points is not None and len(hint_points):
            H = np.asarray(hint_points) - z0
            H = H[np.linalg.norm(H, axis=1) > 0]
            H = H / np.linalg.norm(H, axis=1, keepdims=True)
            n_pairs = min(4000, 10 * m)
            pairs = H[rng.integers(0, len(H), n_pairs)] + H[rng.integers(0, len(H), n_pairs)]
            dirs += [H.T, pairs.T]  # rays through known boundary points and between pairs
        D = np.hstack(dirs)
        certified = _ray_certificates(An, bn, z0, D, tol, np.ones(m, dtype=bool))
        rest = ~certified
        if rest.any():  # second round: jittered normals of the rows still undecided
            idx = np.nonzero(rest)[0]
            jitter = An[idx].T[:, :, None] + 0.3 * rng.standard_normal((n, idx.size, 4))
            D2 = jitter.reshape(n, -1)
            certified |= _ray_certificates(An, bn, z0, D2, tol, rest)
    n_lps = 0
    for k in order:
        if certified[k]:
            continue
        lp.set_active(k, False)
        kind, value, _, _ = lp.maximise(An[k])
        n_lps += 1
        if kind == "optimal" and value <= bn[k] + tol:
            keep[k] = False
        else:
            lp.set_active(k, True)
    return keep, n_lps


def remove_redundant_rows(A, b, *, tol: float = 1e-9) -> np.ndarray:
    """Indices of a minimal subset of the rows of ``A z <= b`` describing the same polyhedron.

    Row ``i`` (normalised to a unit row) is redundant if ``max a_i z`` subject to the other kept
    rows is ``<= b_i + tol``. Zero rows with ``b_i >= -tol`` and exact duplicates (after
    normalisation; the tightest copy is kept) are dropped first; unbounded LPs mean "not
    redundant". Rays from a Chebyshev centre certify most non-redundant rows without an LP; the
    rest are decided by warm-started HiGHS LPs on one persistent model. This is how the minimal
    MAS constraint set of Section III-F is obtained from the stack (38).

    Parameters
    ----------
    A : (m, n) array_like
    b : (m,) array_like
    tol : float
        Redundancy tolerance in normalised units (a distance in z).

    Returns
    -------
    (k,) ndarray of int
        Sorted indices of the kept rows.

    Raises
    ------
    ValueError
        For bad shapes or non-finite data, or if the polyhedron is empty.
    """
    A = _as_matrix(A, "A")
    b = _as_vector(b, "b", A.shape[0])
    tol = _check_tol(tol)
    m, n = A.shape
    if m == 0:
        return np.zeros(0, dtype=int)
    An, bn, _, nonzero = _normalise_rows(A, b)
    zero_bad = np.nonzero(~nonzero & (b < -tol))[0]
    if zero_bad.size:
        i = int(zero_bad[0])
        raise ValueError(f"the polyhedron is empty: row {i} of A is zero but b[{i}] = {b[i]} < 0")
    candidates = np.nonzero(nonzero)[0]
    if candidates.size == 0:
        return np.zeros(0, dtype=int)
    # exact duplicates after normalisation: keep the smallest rhs (first on ties)
    key = np.round(An[candidates], 12)
    order = np.lexsort(np.vstack([bn[candidates], key.T[::-1]]))
    sorted_keys = key[order]
    first_of_group = np.ones(order.size, dtype=bool)
    first_of_group[1:] = np.any(sorted_keys[1:] != sorted_keys[:-1], axis=1)
    candidates = np.sort(candidates[order[first_of_group]])
    # work in an orthonormal basis of the row space (the lineality space drops out)
    Q = _row_space_basis(An[candidates])
    An_c = An[candidates] @ Q
    scale = np.linalg.norm(An_c, axis=1)
    An_c, bn_c = An_c / scale[:, None], bn[candidates] / scale
    n = Q.shape[1]
    z0, radius = _chebyshev_centre(An_c, bn_c)
    if z0 is None:
        raise ValueError("the polyhedron A z <= b is empty")
    if radius <= max(tol, 1e-12):
        z0 = None  # no interior: no ray certificates, LPs only
    lp = _SupportLP(n)
    lp.add_rows(An_c, bn_c)
    rng = np.random.default_rng(_RAY_SEED)
    keep, _ = _redundancy_pass(lp, An_c, bn_c, tol, z0, None, _similarity_order(An_c), rng)
    return candidates[keep]


def _similarity_order(An: np.ndarray) -> np.ndarray:
    """Greedy chain through the unit rows, each followed by its most similar unvisited row.

    Consecutive LPs of the redundancy pass then have similar objectives, so each warm start
    begins close to the next optimum.
    """
    m = An.shape[0]
    if m <= 2:
        return np.arange(m)
    S = An @ An.T
    visited = np.zeros(m, dtype=bool)
    order = np.empty(m, dtype=int)
    k = 0
    for pos in range(m):
        order[pos] = k
        visited[k] = True
        if pos + 1 < m:
            sims = np.where(visited, -np.inf, S[k])
            k = int(np.argmax(sims))
    return order


# ----------------------------------------------------------------------------------------
# Maximal admissible set (Section III-F, Gilbert & Tan [17])
# ----------------------------------------------------------------------------------------


def limit_projector(Psi) -> np.ndarray:
    """The limit ``Pi = lim_{j->inf} Psi^j`` of a (marginally) stable ``Psi``.

    ``Pi`` is the spectral projector onto the eigenspace of the eigenvalue 1, computed exactly
    from the right and left null spaces ``V``, ``W`` of ``Psi - I``:
    ``Pi = V (W' V)^{-1} W'``. In the controller, the held final preview block and the constant
    perturbation ``c_inf`` of (35) give ``Psi`` such unit eigenvalues.

    Parameters
    ----------
    Psi : (nz, nz) array_like

    Returns
    -------
    (nz, nz) ndarray
        ``Pi`` (the zero matrix if ``Psi`` is Schur stable).

    Raises
    ------
    ValueError
        If ``Psi`` is not square, if the eigenvalue 1 is not semisimple (a Jordan block:
        ``Psi^j`` grows linearly), or if any other eigenvalue has modulus ``>= 1``
        (``Psi^j`` diverges or oscillates).
    """
    Psi = _as_matrix(Psi, "Psi")
    nz = Psi.shape[0]
    if Psi.shape != (nz, nz):
        raise ValueError(f"Psi must be square, got shape {Psi.shape}")
    M = Psi - np.eye(nz)
    U, s, Vh = scipy.linalg.svd(M)
    null_tol = 1e-10 * max(1.0, s[0] if s.size else 0.0)
    k = int(np.sum(s <= null_tol))
    if k == 0:
        Pi = np.zeros((nz, nz))
    else:
        V = Vh[nz - k:].T  # right null space of Psi - I
        W = U[:, nz - k:]  # left null space
        WV = W.T @ V
        if np.linalg.cond(WV) > 1e8:
            raise ValueError(
                "Psi has a non-semisimple eigenvalue 1 (a Jordan block): Psi^j grows without "
                "bound, so no maximal admissible set exists"
            )
        Pi = V @ np.linalg.solve(WV, W.T)
    residual = Psi - Pi
    eigs = np.linalg.eigvals(residual)
    worst = int(np.argmax(np.abs(eigs)))
    rho = float(np.abs(eigs[worst]))
    if rho >= 1.0 - 1e-10:
        lam = eigs[worst]
        raise ValueError(
            f"Psi^j does not converge: eigenvalue {lam:.6g} with modulus {rho:.6g} >= 1 besides "
            "a semisimple eigenvalue 1 (Psi must be Schur stable apart from semisimple unit "
            "eigenvalues)"
        )
    return Pi


class _PointPool:
    """Points known to lie in the current polyhedron (which contains the origin in its interior).

    A row ``a z <= b`` is certainly not implied if a pool point violates it by more than tol.
    When a row is added, pool points violating it are pulled back towards the origin onto it.
    """

    def __init__(self, n: int, capacity: int):
        self.P = np.empty((capacity, n))
        self.size = 0
        self._next = 0
        self.capacity = capacity

    def add(self, p: np.ndarray) -> None:
        self.P[self._next] = p
        self._next = (self._next + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def best(self, a: np.ndarray):
        """Largest ``a'p`` over the pool and the point attaining it."""
        if self.size == 0:
            return -math.inf, None
        s = self.P[: self.size] @ a
        k = int(np.argmax(s))
        return float(s[k]), self.P[k]

    def cut(self, a: np.ndarray, b: float) -> None:
        if self.size == 0:
            return
        P = self.P[: self.size]
        s = P @ a
        over = s > b
        if np.any(over):
            P[over] *= (b / s[over])[:, None]


class _RowStore:
    """Growing arrays of MAS rows: raw (n), unit rows in reduced coordinates (nr), provenance."""

    def __init__(self, n: int, nr: int, capacity: int = 256):
        self.n = n
        self.nr = nr
        self.m = 0
        self.raw = np.empty((capacity, n))
        self.unit = np.empty((capacity, nr))
        self.rhs = np.empty(capacity)
        self.unit_rhs = np.empty(capacity)
        self.norm = np.empty(capacity)
        self.step = np.empty(capacity, dtype=int)
        self.row = np.empty(capacity, dtype=int)

    def append(self, a, rhs, a_unit, rhs_unit, norm, step, row):
        if self.m == self.raw.shape[0]:
            grow = self.raw.shape[0]
            self.raw = np.vstack([self.raw, np.empty((grow, self.n))])
            self.unit = np.vstack([self.unit, np.empty((grow, self.nr))])
            self.rhs = np.concatenate([self.rhs, np.empty(grow)])
            self.unit_rhs = np.concatenate([self.unit_rhs, np.empty(grow)])
            self.norm = np.concatenate([self.norm, np.empty(grow)])
            self.step = np.concatenate([self.step, np.empty(grow, dtype=int)])
            self.row = np.concatenate([self.row, np.empty(grow, dtype=int)])
        i = self.m
        self.raw[i], self.rhs[i], self.unit[i], self.unit_rhs[i] = a, rhs, a_unit, rhs_unit
        self.norm[i], self.step[i], self.row[i] = norm, step, row
        self.m += 1

    def into_set(self, z: np.ndarray) -> np.ndarray:
        """Scale ``z`` towards the origin until it satisfies every stored row."""
        s = self.unit[: self.m] @ z
        ratio = np.max(s / self.unit_rhs[: self.m]) if self.m else 0.0
        return z / ratio if ratio > 1.0 else z


def maximal_admissible_set(
    Psi,
    G,
    f,
    *,
    eps: float = DEFAULT_EPS,
    tol: float = 1e-9,
    max_steps: int = 1000,
    remove_redundant: bool = True,
    progress: bool = False,
) -> MASResult:
    """Maximal admissible set of ``Z+ = Psi Z`` under ``G Psi^j Z <= f`` for all ``j >= 0``.

    The constraint stack (38) of Section III-F without a hand-picked ``n_con``: Gilbert & Tan's
    algorithm (the paper's ref. [17]) adds, for ``j = 1, 2, ...``, each row of ``G Psi^j`` that is
    not implied (by an LP) by the rows kept so far, and stops at the first ``j`` whose whole block
    is implied; then ``O_{j-1} = O_inf`` and ``j* = j - 1`` is the determinedness index. An
    optional final pass removes the rows made redundant by later ones.

    If ``Psi`` is only marginally stable (semisimple eigenvalue 1, as with the held reference and
    ``c_inf`` of (35)), the plain algorithm need not terminate. Following Gilbert & Tan, the
    steady-state rows ``G Pi Z <= (1 - eps) f`` (``Pi = lim Psi^j``, :func:`limit_projector`) are
    added: this is their ``O_inf^eps``, finitely determined, and within a relative ``eps`` of the
    true MAS (only states whose steady state lies within ``eps`` of a limit are excluded).
    Steady-state rows that are identically zero (constraints not excited at steady state) are
    omitted.

    Parameters
    ----------
    Psi : (nz, nz) array_like
        Autonomous prediction model, Schur stable apart from a semisimple eigenvalue 1.
    G : (p, nz) array_like
        Constraint rows at one step (37).
    f : (p,) array_like
        Right-hand sides, all > 0 (the origin must be interior, as Gilbert & Tan assume).
    eps : float
        Relative tightening of the steady-state rows, 0 <= eps < 1 (``eps = 0`` is the plain
        algorithm, which may not terminate). Default 1e-3: the steady state is kept 0.1 % inside
        each limit (0.1 mN m on a 0.1 N m torque limit), a negligible loss, while the guaranteed
        determinedness index grows only like log(1 / eps) / log(1 / rho), rho the spectral
        radius of ``Psi - Pi``. Relative rather than absolute so that it means the same for
        rows in different units. Unused if ``Psi`` is Schur stable.
    tol : float
        Implication tolerance in normalised units (see the module docstring).
    max_steps : int
        Largest step ``j`` examined; ``converged`` is False if it is reached.
    remove_redundant : bool
        Run the final redundancy removal over all kept rows (minimal MAS).
    progress : bool
        Show a tqdm progress bar over the steps.

    Returns
    -------
    MASResult

    Raises
    ------
    ValueError
        For bad shapes, non-finite data, ``f`` not strictly positive, ``eps`` outside [0, 1),
        or a ``Psi`` with a Jordan block at 1 or another eigenvalue of modulus >= 1.

    Notes
    -----
    Cheap exact certificates replace most LPs: a candidate row violated by a point known to be
    in the current set (pool of earlier LP maximisers, pulled back into the set) is not implied
    and is added at once; a candidate whose row of ``G`` was implied one step earlier is implied
    if that LP's dual certificate, shifted one step by ``Psi``, bounds it; only the others get a
    warm-started LP (from the last basis of the same row of ``G``) on one persistent HiGHS
    model. In the final pass, rays from the origin certify most rows as non-redundant; the rest
    get one LP each.

    For the paper's controller (n_c = 10: nz = 85, 16 rows in G, observable subspace of
    dimension 50) the set has 436 rows (determinedness 54; the same with eps = 0) and takes
    about 200 LPs, 0.6 s of CPU (1-2 s wall-clock on a busy 2-core machine). Before the
    certificates it took about 1,300 LPs. The rows of ``F`` are returned unnormalised.
    """
    t_start = time.perf_counter()
    Psi = _as_matrix(Psi, "Psi")
    nz = Psi.shape[0]
    if Psi.shape != (nz, nz):
        raise ValueError(f"Psi must be square, got shape {Psi.shape}")
    G = _as_matrix(G, "G", nz)
    p = G.shape[0]
    f = _as_vector(f, "f", p)
    if np.any(f <= 0):
        i = int(np.nonzero(f <= 0)[0][0])
        raise ValueError(f"f must be > 0 (origin in the interior), got f[{i}] = {f[i]}")
    eps = float(eps)
    if not (0.0 <= eps < 1.0):
        raise ValueError(f"eps must satisfy 0 <= eps < 1, got {eps}")
    tol = _check_tol(tol)
    if int(max_steps) != max_steps or max_steps < 1:
        raise ValueError(f"max_steps must be an integer >= 1, got {max_steps}")
    max_steps = int(max_steps)

    Pi = limit_projector(Psi)
    builder = _MASBuilder(Psi, G, f, Pi, eps, tol)
    converged = False
    determinedness = max_steps
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=None, desc="MAS steps", unit="step")
    for j in range(1, max_steps + 1):
        added = builder.process_step(j)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(rows=builder.store.m, lps=builder.n_lps)
        if added == 0:
            converged = True
            determinedness = j - 1
            break
    if bar is not None:
        bar.close()
    store = builder.store
    n_before = store.m
    n_lps = builder.n_lps

    keep = np.ones(n_before, dtype=bool)
    if remove_redundant and n_before:
        An, bn = store.unit[:n_before], store.unit_rhs[:n_before]
        order = np.lexsort((store.step[:n_before], store.row[:n_before]))
        rng = np.random.default_rng(_RAY_SEED)
        hints = np.vstack([builder.pool.P[: builder.pool.size]]
                          + [np.reshape(builder.witnesses, (-1, builder.nr))])
        keep, removal_lps = _redundancy_pass(builder.lp, An, bn, tol, np.zeros(builder.nr), hints,
                                             order, rng)
        n_lps += removal_lps

    idx = np.nonzero(keep)[0]
    steps = store.step[idx]
    idx = idx[np.lexsort((np.arange(idx.size), steps == -1))]  # steady-state rows last
    if not converged:
        warnings.warn(
            f"maximal_admissible_set did not converge within max_steps={max_steps} "
            f"({store.m} rows): the returned set is only an outer approximation",
            RuntimeWarning,
            stacklevel=2,
        )
    return MASResult(
        F=store.raw[idx].copy(),
        t=store.rhs[idx].copy(),
        step=store.step[idx].copy(),
        row=store.row[idx].copy(),
        determinedness=int(determinedness),
        converged=converged,
        n_lps=int(n_lps),
        eps=eps,
        build_time_s=time.perf_counter() - t_start,
        n_rows_before_removal=int(n_before),
    )


class _MASBuilder:
    """State of the Gilbert-Tan iteration: kept rows, LP model, point pool, certificates.

    Rows are held raw (``G Psi^j``, for the result) and as unit rows in the reduced coordinates
    ``w = Q' Z`` of the observable row space (for every test). Besides the pool certificate of
    non-redundancy, an implied row's LP dual ``a = sum_k y_k A_k`` is kept as a certificate on
    the virtual stack rows ``(step, row of G)``; multiplied by Psi it bounds the same row of the
    next step by ``sum_k y_k UB(step_k + 1, row_k)``, where UB is the rhs of a kept row or the
    bound proved for an implied one. If that bound is within tolerance, no LP is needed.
    """

    def __init__(self, Psi, G, f, Pi, eps, tol):
        nz = Psi.shape[0]
        self.Psi, self.G, self.f, self.tol = Psi, G, f, tol
        self.g_norm = np.linalg.norm(G, axis=1)
        self.active_rows = [
            int(i)
            for i in np.nonzero(self.g_norm > _ZERO_ROW_RTOL * max(self.g_norm.max(), 1e-300))[0]
        ]
        # Every row G Psi^j (and G Pi) lies in the observable row space: work in an orthonormal
        # basis Q of it (w = Q' Z). This removes the unobservable directions (e.g. a common
        # translation of positions and reference), which are unbounded in the set and make the
        # LP bases singular.
        self.Q = _observable_basis(Psi, G[self.active_rows])
        self.nr = self.Q.shape[1]
        self.store = _RowStore(nz, self.nr)
        self.lp = _SupportLP(self.nr)
        self.pool = _PointPool(self.nr, capacity=max(64, 2 * self.nr))
        self.witnesses: list[np.ndarray] = []
        self.n_lps = 0
        self.ub: dict[tuple[int, int], float] = {}
        self.certs: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.bases: dict[int, object] = {}  # last optimal basis of each row of G (warm starts)
        for i in self.active_rows:
            a_red = G[i] @ self.Q
            self._add_row(G[i], f[i], a_red, float(np.linalg.norm(a_red)), 0, i)
        pi_norm = max(1.0, float(np.linalg.norm(Pi, 2)))
        G_Pi = G @ Pi
        for i in self.active_rows:
            a_red = G_Pi[i] @ self.Q
            na = float(np.linalg.norm(a_red))
            if na > 1e-10 * self.g_norm[i] * pi_norm:
                self._add_row(G_Pi[i], (1.0 - eps) * f[i], a_red, na, -1, i)
        self.G_j = G.copy()

    def _add_row(self, a, rhs, a_red, na, step, i):
        a_unit, rhs_unit = a_red / na, rhs / na
        self.store.append(a, rhs, a_unit, rhs_unit, na, step, i)
        self.lp.add_rows(a_unit[None, :], np.array([rhs_unit]))
        self.pool.cut(a_unit, rhs_unit)
        self.ub[(step, i)] = rhs
        if step >= 0:
            self.certs.pop(i, None)  # a kept row: the next step has no shifted certificate

    def _certificate_from_dual(self, a_unit, na):
        """Polished LP dual of the last solve as (steps, rows, weights on raw rows), or None."""
        y = np.asarray(self.lp._h.getSolution().col_value, dtype=float)[: self.store.m]
        support = np.nonzero(y > 1e-12 * max(1.0, float(y.max(initial=0.0))))[0]
        if support.size == 0:
            return None
        A_s = self.store.unit[support]
        y_s, *_ = np.linalg.lstsq(A_s.T, a_unit, rcond=None)
        if np.any(y_s < 0) or np.linalg.norm(A_s.T @ y_s - a_unit) > 1e-11:
            return None
        weights = na * y_s / self.store.norm[support]
        return self.store.step[support].copy(), self.store.row[support].copy(), weights

    def _try_certificate(self, j, i, na):
        """'implied', 'fail' or 'wait' for row (j, i) from the shifted certificate of (j-1, i)."""
        steps, rows, weights = self.certs[i]
        new_steps = np.where(steps >= 0, steps + 1, -1)
        bound = 0.0
        for s_k, r_k, w_k in zip(new_steps, rows, weights):
            u = self.ub.get((int(s_k), int(r_k)))
            if u is None:
                return "wait" if s_k == j else "fail"
            bound += w_k * u
        if bound <= self.f[i] + self.tol * na:
            self.ub[(j, i)] = bound
            self.certs[i] = (new_steps, rows, weights)
            return "implied"
        return "fail"

    def process_step(self, j: int) -> int:
        """Examine the rows of G Psi^j; return how many were added."""
        self.G_j = self.G_j @ self.Psi
        G_j_red = self.G_j @ self.Q
        norms = np.linalg.norm(G_j_red, axis=1)
        added = 0
        undecided = []
        for i in self.active_rows:
            if norms[i] <= 1e-13 * self.g_norm[i]:
                self.ub[(j, i)] = self.f[i]  # identically zero row: 0 <= f_i always holds
                self.certs.pop(i, None)
            else:
                undecided.append(i)
        while undecided:
            progress = True
            while progress:
                progress = False
                for i in list(undecided):
                    if i not in self.certs:
                        continue
                    outcome = self._try_certificate(j, i, norms[i])
                    if outcome == "implied":
                        undecided.remove(i)
                        progress = True
                    elif outcome == "fail":
                        del self.certs[i]
            if not undecided:
                break
            no_cert = [i for i in undecided if i not in self.certs]
            i = no_cert[0] if no_cert else undecided[0]
            undecided.remove(i)
            added += self._decide(j, i, G_j_red[i], norms[i])
        return added

    def _ascend(self, p, a_unit, target, n_bounces: int = 10):
        """Walk from a point of the set along ``a_unit`` (projected on blocking rows) inside it.

        A few steps of a feasible-direction ascent: each step goes as far as the kept rows allow
        (ratio test), then continues along ``a_unit`` projected off the blocking rows met so far.
        The result stays in the set; the walk stops once ``a_unit'p > target`` (a witness that
        the row is not implied) or when it cannot move.
        """
        A = self.store.unit[: self.store.m]
        slack = np.maximum(self.store.unit_rhs[: self.store.m] - A @ p, 0.0)
        d = a_unit.copy()
        basis = []  # orthonormal normals of the blocking rows
        for _ in range(n_bounces):
            Ad = A @ d
            up = np.nonzero(Ad > 1e-12)[0]
            if up.size == 0:
                break  # unbounded along d: leave it to the LP
            ratios = slack[up] / Ad[up]
            k = int(np.argmin(ratios))
            step = ratios[k]
            p = p + step * d
            slack = np.maximum(slack - step * Ad, 0.0)
            slack[up[k]] = 0.0
            if a_unit @ p > target:
                break
            q = A[up[k]].copy()
            for v in basis:
                q -= (q @ v) * v
            nq = float(np.linalg.norm(q))
            if nq <= 1e-9:
                break
            basis.append(q / nq)
            d = a_unit.copy()
            for v in basis:
                d -= (d @ v) * v
            if np.linalg.norm(d) <= 1e-9:
                break
        return p

    def _decide(self, j, i, a_red, na) -> int:
        """Pool certificate or LP for row (j, i); add it if not implied. Returns 1 if added."""
        a = self.G_j[i]
        a_unit, rhs_unit = a_red / na, self.f[i] / na
        best, witness = self.pool.best(a_unit)
        ascended = False
        if best <= rhs_unit + self.tol and witness is not None:
            witness = self._ascend(witness, a_unit, rhs_unit + self.tol)
            best = float(a_unit @ witness)
            ascended = True
        if best > rhs_unit + self.tol:  # a point of the set violates the row: not implied
            witness = witness.copy()
            self.witnesses.append(witness)
            if ascended:
                self.pool.add(witness)  # pulled back onto the new row by _add_row
            self._add_row(a, self.f[i], a_red, na, j, i)
            return 1
        basis = self.bases.get(i)
        if basis is not None:
            self.lp.set_basis(basis)
        kind, value, z, ray = self.lp.maximise(a_unit)
        self.n_lps += 1
        if kind == "optimal":
            self.bases[i] = self.lp.get_basis()
        if kind == "unbounded":
            self._add_row(a, self.f[i], a_red, na, j, i)
            if ray is not None:
                _add_recession_point(self.pool, self.store, ray)
            return 1
        if value > rhs_unit + self.tol:
            self.witnesses.append(z.copy())
            self._add_row(a, self.f[i], a_red, na, j, i)
            self.pool.add(self.store.into_set(z))
            return 1
        self.ub[(j, i)] = value * na
        cert = self._certificate_from_dual(a_unit, na)
        if cert is None:
            self.certs.pop(i, None)
        else:
            self.certs[i] = cert
        self.pool.add(self.store.into_set(z))
        return 0


def _observable_basis(Psi: np.ndarray, G: np.ndarray, rtol: float = 1e-9) -> np.ndarray:
    """Orthonormal basis ``Q : (nz, r)`` of the row space spanned by all ``G Psi^j``, j >= 0.

    Block Krylov iteration on the rows, orthogonalised by SVD; a direction counts when its
    singular value exceeds ``rtol`` times the size of the block it came from.
    """
    nz = Psi.shape[0]
    if G.shape[0] == 0:
        return np.zeros((nz, 0))

    def new_directions(block, V):
        scale = float(np.max(np.linalg.norm(block, axis=1)))
        if not scale > 0:
            return np.zeros((0, nz))
        block = block / scale
        for _ in range(2):  # project out the known directions twice (re-orthogonalisation)
            if V.shape[0]:
                block = block - (block @ V.T) @ V
        _, s, Vh = scipy.linalg.svd(block, full_matrices=False)
        return Vh[s > rtol]

    V = new_directions(G, np.zeros((0, nz)))
    frontier = V
    while frontier.shape[0] and V.shape[0] < nz:
        frontier = new_directions(frontier @ Psi, V)
        V = np.vstack([V, frontier])
    return V.T


def _add_recession_point(pool: _PointPool, store: _RowStore, ray: np.ndarray) -> None:
    """Add a far point along a recession direction of the current set (if it is one)."""
    nrm = float(np.linalg.norm(ray))
    if not nrm > 0:
        return
    for d in (ray / nrm, -ray / nrm):
        s = store.unit[: store.m] @ d
        if np.all(s <= 1e-12):
            far = 1e6 * max(1.0, float(np.max(store.unit_rhs[: store.m])))
            pool.add(store.into_set(far * d))
            return


# ----------------------------------------------------------------------------------------
# 2-D sections of projected polyhedra (Section III-H, Figs 5-6)
# ----------------------------------------------------------------------------------------


def _section_data(A, b):
    """Validate (A, b) of a section and reduce the free columns to their row space."""
    A = _as_matrix(A, "A")
    if A.shape[1] < 2:
        raise ValueError(
            f"A must have at least 2 columns (the section coordinates), got shape {A.shape}")
    b = _as_vector(b, "b", A.shape[0])
    A_free = A[:, 2:]
    Q = _row_space_basis(A_free) if A_free.shape[1] else np.zeros((0, 0))
    A_red = np.hstack([A[:, :2], A_free @ Q]) if Q.size else A[:, :2].copy()
    return A_red, b


def _check_box(box):
    try:
        (lo1, hi1), (lo2, hi2) = box
        arr = np.array([[lo1, hi1], [lo2, hi2]], dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"box must be ((lo1, hi1), (lo2, hi2)), got {box!r}") from exc
    if not np.all(np.isfinite(arr)) or np.any(arr[:, 0] >= arr[:, 1]):
        raise ValueError(f"box must hold finite bounds with lo < hi, got {box!r}")
    return arr


def _convex_hull(points: np.ndarray, tol: float) -> np.ndarray:
    """Counter-clockwise convex hull of 2-D points (Qhull via scipy); collinear points dropped.

    Degenerate inputs (fewer than three distinct points, or all collinear) return the
    distinct extreme points.
    """
    from scipy.spatial import ConvexHull, QhullError

    pts = np.unique(np.round(points, 15), axis=0)
    if pts.shape[0] <= 2:
        if pts.shape[0] == 2 and np.linalg.norm(pts[1] - pts[0]) <= tol * 1e-3:
            return pts[:1]
        return pts
    try:
        hull = ConvexHull(pts)
    except QhullError:  # all collinear: keep the two extreme points
        order = np.lexsort((pts[:, 1], pts[:, 0]))
        return pts[[order[0], order[-1]]]
    return pts[hull.vertices]  # counter-clockwise for 2-D input


def polygon_area(vertices) -> float:
    """Area of a simple polygon (shoelace formula).

    Parameters
    ----------
    vertices : (k, 2) array_like
        Vertices in order (either orientation); k < 3 gives 0.

    Returns
    -------
    float
        The (non-negative) area.
    """
    V = np.asarray(vertices, dtype=float)
    if V.ndim != 2 or V.shape[1] != 2:
        raise ValueError(f"vertices must have shape (k, 2), got {V.shape}")
    if V.shape[0] < 3:
        return 0.0
    x, y = V[:, 0], V[:, 1]
    return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def polygon_contains(vertices, points, tol: float = 1e-9):
    """Whether points lie in a convex polygon (within ``tol``).

    Parameters
    ----------
    vertices : (k, 2) array_like
        Convex polygon, counter-clockwise (as :class:`Section` returns). k = 1 or 2 is a point or
        a segment; k = 0 is empty.
    points : (2,) or (N, 2) array_like
    tol : float
        Points within distance ``tol`` outside an edge line still count as inside.

    Returns
    -------
    bool or (N,) ndarray of bool
    """
    V = np.asarray(vertices, dtype=float)
    if V.ndim != 2 or V.shape[1] != 2:
        raise ValueError(f"vertices must have shape (k, 2), got {V.shape}")
    P = np.asarray(points, dtype=float)
    single = P.ndim == 1
    P = np.atleast_2d(P)
    if P.shape[1] != 2:
        raise ValueError(f"points must have shape (2,) or (N, 2), got {np.shape(points)}")
    tol = _check_tol(tol)
    k = V.shape[0]
    if k == 0:
        inside = np.zeros(P.shape[0], dtype=bool)
    elif k == 1:
        inside = np.linalg.norm(P - V[0], axis=1) <= tol
    elif k == 2:
        e = V[1] - V[0]
        s = np.clip(((P - V[0]) @ e) / max(float(e @ e), 1e-300), 0.0, 1.0)
        inside = np.linalg.norm(P - (V[0] + s[:, None] * e), axis=1) <= tol
    else:
        E = np.roll(V, -1, axis=0) - V
        L = np.linalg.norm(E, axis=1)
        keep = L > 0
        E, L, V0 = E[keep], L[keep], V[keep]
        rel = P[:, None, :] - V0[None, :, :]
        cross = (E[None, :, 0] * rel[:, :, 1] - E[None, :, 1] * rel[:, :, 0]) / L[None, :]
        inside = np.all(cross >= -tol, axis=1)
    return bool(inside[0]) if single else inside


def polygon_covers_box(vertices, box, tol: float = 1e-9) -> bool:
    """Whether a convex polygon contains the box ``((lo1, hi1), (lo2, hi2))``.

    For a convex polygon this holds iff it contains the four corners (used to check that the
    MCAS section covers the expected violation set |v_y| <= 3, |theta_p| <= 0.4 of Fig. 5).

    Parameters
    ----------
    vertices : (k, 2) array_like
        Convex polygon, counter-clockwise.
    box : ((lo1, hi1), (lo2, hi2))
    tol : float
        Containment tolerance (see :func:`polygon_contains`).

    Returns
    -------
    bool
    """
    arr = _check_box(box)
    corners = np.array([[arr[0, i], arr[1, j]] for i in (0, 1) for j in (0, 1)])
    return bool(np.all(polygon_contains(vertices, corners, tol)))


def section_polygon(A, b, *, tol: float = 1e-6, box=None, max_lps: int = 2000) -> Section:
    """Exact 2-D section ``{p : exists z, A [p; z] <= b}`` of a projected polyhedron.

    Replaces the paper's grid method for the MCAS cross-sections of Figs 5-6 (two LPs per grid
    point, about 2,000 LPs per curve): support-function LPs ``max d'p`` in adaptively refined
    directions. Starting from the four axis directions, each polygon edge between consecutive
    support points is tested with its outward normal; the edge is accepted when the new support
    value exceeds the edge line by less than ``tol``, otherwise the new support point splits it.
    A polygon with k vertices takes about 2 k + 4 LPs.

    Parameters
    ----------
    A : (m, 2 + n_free) array_like
        Constraint matrix; columns 0 and 1 are the section coordinates p, the rest are free
        variables (for an MCAS section: the QP decision variables; fixed states folded into b).
    b : (m,) array_like
    tol : float
        Acceptance tolerance (> 0), a distance in the section coordinates.
    box : ((lo1, hi1), (lo2, hi2)), optional
        Clipping box, used only if the section is unbounded (then ``bounded`` is False and the
        result is the section intersected with the box).
    max_lps : int
        LP budget; ``converged`` is False if it runs out first.

    Returns
    -------
    Section

    Raises
    ------
    ValueError
        For bad shapes or settings, or if the section is unbounded and no box is given.
    """
    A_red, b = _section_data(A, b)
    tol = float(tol)
    if not (math.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be a finite number > 0, got {tol}")
    if int(max_lps) != max_lps or max_lps < 5:
        raise ValueError(f"max_lps must be an integer >= 5, got {max_lps}")
    box_arr = None if box is None else _check_box(box)
    n_var = A_red.shape[1]

    def empty_section(n_lps, bounded):
        return Section(vertices=np.zeros((0, 2)), n_lps=n_lps, tol=tol, converged=True,
                       empty=True, area=0.0, bounded=bounded, max_gap=0.0)

    def feasible(Am, bm):
        status, _, _, solves = _PrimalLP(Am, bm, np.full(n_var, -np.inf),
                                         np.full(n_var, np.inf)).maximise(np.zeros(n_var))
        if status not in ("optimal", "infeasible"):
            raise RuntimeError(f"HiGHS feasibility LP of the section failed: {status}")
        return status == "optimal", solves

    ok, n_lps = feasible(A_red, b)
    if not ok:
        return empty_section(n_lps, True)
    An, bn, _, nonzero = _normalise_rows(A_red, b)
    lp = _SupportLP(n_var)
    lp.add_rows(An[nonzero], bn[nonzero])

    def support(d):
        c = np.zeros(n_var)
        c[:2] = d
        kind, value, z, _ = lp.maximise(c)
        return kind, value, (None if z is None else z[:2].copy())

    axes = [np.array(d, dtype=float) for d in ((1, 0), (0, 1), (-1, 0), (0, -1))]
    first = [support(d) for d in axes]
    n_lps += 4
    bounded = all(kind == "optimal" for kind, _, _ in first)
    if not bounded:
        bad = next(d for d, (kind, _, _) in zip(axes, first) if kind != "optimal")
        if box_arr is None:
            raise ValueError(
                f"the section is unbounded in direction ({bad[0]:g}, {bad[1]:g}): pass "
                "box=((lo1, hi1), (lo2, hi2)) to clip it"
            )
        B = np.zeros((4, n_var))
        B[0, 0], B[1, 0], B[2, 1], B[3, 1] = 1.0, -1.0, 1.0, -1.0
        b_box = np.array([box_arr[0, 1], -box_arr[0, 0], box_arr[1, 1], -box_arr[1, 0]])
        ok, solves = feasible(np.vstack([A_red, B]), np.concatenate([b, b_box]))
        n_lps += solves
        if not ok:
            return empty_section(n_lps, False)
        lp.add_rows(B, b_box)
        first = [support(d) for d in axes]
        n_lps += 4
        if not all(kind == "optimal" for kind, _, _ in first):
            raise RuntimeError("clipped section still reports an unbounded support LP")

    nodes = [(k * math.pi / 2, v) for k, (_, _, v) in enumerate(first)]
    stack = [(nodes[k][0], nodes[k][1], nodes[(k + 1) % 4][0] + (2 * math.pi if k == 3 else 0.0),
              nodes[(k + 1) % 4][1]) for k in range(4)]
    max_gap = 0.0
    converged = True
    while stack:
        th_a, v_a, th_b, v_b = stack.pop()
        e = v_b - v_a
        length = float(np.linalg.norm(e))
        if length <= tol:  # the true boundary lies within length/2 of this short edge
            max_gap = max(max_gap, 0.5 * length)
            continue
        normal = np.array([e[1], -e[0]]) / length
        th_n = th_a + (math.atan2(normal[1], normal[0]) - th_a) % (2 * math.pi)
        if not (th_a < th_n < th_b):  # numerically degenerate edge: normal outside the cone
            continue
        if n_lps >= max_lps:
            converged = False
            max_gap = math.inf
            continue
        kind, value, v = support(normal)
        n_lps += 1
        if kind != "optimal":
            raise RuntimeError("bounded section reports an unbounded support LP")
        gap = value - float(normal @ v_a)
        if gap <= tol:
            max_gap = max(max_gap, gap)
            continue
        nodes.append((th_n, v))
        stack.append((th_a, v_a, th_n, v))
        stack.append((th_n, v, th_b, v_b))
    points = np.array([v for _, v in sorted(nodes, key=lambda item: item[0])])
    vertices = _convex_hull(points, tol)
    return Section(
        vertices=vertices,
        n_lps=int(n_lps),
        tol=tol,
        converged=converged,
        empty=False,
        area=polygon_area(vertices),
        bounded=bounded,
        max_gap=float(max_gap),
    )


def grid_section(A, b, p1_values) -> GridSection:
    """The paper's grid method for a 2-D section: min and max of p2 at each fixed p1.

    For each grid value of p1, two LPs over ``(p2, z)`` subject to ``A [p1; p2; z] <= b`` give
    the range of p2 (Section III-H; the paper sweeps v_y on a 0.01 grid). One persistent HiGHS
    model is reused, only its right-hand side changes. Used to check :func:`section_polygon`.

    Parameters
    ----------
    A : (m, 2 + n_free) array_like
        As in :func:`section_polygon`.
    b : (m,) array_like
    p1_values : (N,) array_like
        Grid of the first section coordinate.

    Returns
    -------
    GridSection
        ``lo``/``hi`` are NaN exactly where the slice is infeasible (``feasible`` False) and
        infinite where it is unbounded.
    """
    A_red, b = _section_data(A, b)
    p1 = np.asarray(p1_values, dtype=float)
    if p1.ndim != 1 or not np.all(np.isfinite(p1)):
        raise ValueError(f"p1_values must be a finite 1-D array, got shape {p1.shape}")
    n_var = A_red.shape[1] - 1
    model = _PrimalLP(A_red[:, 1:], b, np.full(n_var, -np.inf), np.full(n_var, np.inf))
    e = np.zeros(n_var)
    e[0] = 1.0
    lo = np.full(p1.size, np.nan)
    hi = np.full(p1.size, np.nan)
    feasible = np.zeros(p1.size, dtype=bool)
    n_lps = 0
    for k, value in enumerate(p1):
        model.set_rhs(b - A_red[:, 0] * value)
        status, top, _, solves = model.maximise(e)
        n_lps += solves
        if status == "infeasible":
            continue
        if status not in ("optimal", "unbounded"):
            raise RuntimeError(f"HiGHS grid LP failed at p1 = {value}: {status}")
        status, bottom, _, solves = model.maximise(-e)
        n_lps += solves
        if status not in ("optimal", "unbounded"):
            raise RuntimeError(f"HiGHS grid LP failed at p1 = {value}: {status}")
        feasible[k] = True
        hi[k] = top
        lo[k] = -bottom
    return GridSection(p1=p1, lo=lo, hi=hi, feasible=feasible, n_lps=int(n_lps))
