"""A polyhedron ``{z : A z <= b}`` as one immutable value (its H-representation), the one polytope type.

:class:`Polytope` gathers the operations of :mod:`cmdlib.sets` on one set: membership, support
LPs, exact 2-D projections (:func:`cmdlib.sets.section_polygon`) and the grid
method that checks them, volume, Chebyshev centre and redundancy removal.
:attr:`cmdlib.sets.MASResult.polytope` is the maximal admissible set in this form and
:func:`cmdlib.analysis.feasibility.feasibility_polyhedron` the QP's feasible set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, HalfspaceIntersection

from .common import as_matrix, as_vector, normalise_rows
from .lp import LPResult, chebyshev_centre, maximise_linear
from .redundancy import remove_redundant_rows
from .sections import GridSection, Section, grid_section, section_polygon

__all__ = ["Polytope", "MAX_VOLUME_DIM"]

#: Largest dimension for which :meth:`Polytope.volume` enumerates vertices (Qhull).
MAX_VOLUME_DIM = 8


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, dtype=float)
    arr.flags.writeable = False
    return arr


def halfspace_contains(A: np.ndarray, b: np.ndarray, points, tol: float = 1e-9):
    """Whether points ``(n,)`` or ``(N, n)`` satisfy ``A z <= b + tol * |A_i|``."""
    Z = np.asarray(points, dtype=float)
    if Z.ndim == 0 or Z.shape[-1] != A.shape[1]:
        n = A.shape[1]
        raise ValueError(f"points must have shape ({n},) or (N, {n}), got {Z.shape}")
    norms = np.linalg.norm(A, axis=1)
    inside = (Z @ A.T) <= b + float(tol) * norms
    return np.all(inside, axis=-1)


@dataclass(frozen=True, eq=False, repr=False)
class Polytope:
    """The polyhedron ``{z : A z <= b}`` (possibly unbounded or empty).

    ``A`` (m, n) and ``b`` (m,) are stored as read-only copies (``m`` may be 0).  ValueError if
    ``A`` is not a finite 2-D array with at least one column, or ``b`` is not a finite vector with
    one entry per row of ``A``.
    """

    A: np.ndarray
    b: np.ndarray

    def __post_init__(self):
        A = as_matrix(self.A, "A")
        if A.shape[1] == 0:
            raise ValueError(f"A must have at least one column, got shape {A.shape}")
        b = as_vector(self.b, "b", A.shape[0])
        object.__setattr__(self, "A", _readonly(A))
        object.__setattr__(self, "b", _readonly(b))

    @classmethod
    def from_box(cls, lower, upper) -> "Polytope":
        """The box ``lower <= z <= upper`` (rows ``e_i`` then ``-e_i``)."""
        lo = np.asarray(lower, dtype=float)
        hi = np.asarray(upper, dtype=float)
        if lo.ndim != 1 or lo.shape != hi.shape:
            raise ValueError(f"lower and upper must be 1-D of one shape, got {lo.shape} and {hi.shape}")
        eye = np.eye(lo.size)
        return cls(np.vstack([eye, -eye]), np.concatenate([hi, -lo]))

    def __reduce__(self):  # unpickled copies are read-only again
        return type(self), (np.array(self.A), np.array(self.b))

    def __repr__(self) -> str:
        return f"Polytope(dim={self.dim}, n_rows={self.n_rows})"

    @property
    def dim(self) -> int:
        """Dimension ``n`` of the space of ``z``."""
        return int(self.A.shape[1])

    @property
    def n_rows(self) -> int:
        """Number of inequalities ``m``."""
        return int(self.A.shape[0])

    def contains(self, points, tol: float = 1e-9):
        """Membership ``A z <= b + tol * |A_i|`` of points ``(n,)`` or ``(N, n)``.

        ``tol`` is a distance in the space of ``z``. Returns a bool for one point, a bool array
        for several.
        """
        return halfspace_contains(self.A, self.b, points, tol)

    def maximise(self, c) -> LPResult:
        """``max c'z`` over the set (:func:`cmdlib.sets.maximise_linear`)."""
        return maximise_linear(c, self.A, self.b)

    def _leading(self, axes) -> np.ndarray:
        """``A`` with the columns ``axes = (i, j)`` first, the others after in order (C-contiguous)."""
        try:
            i, j = (int(a) for a in axes)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"axes must be two coordinate indices, got {axes!r}") from exc
        if i == j or not (0 <= i < self.dim and 0 <= j < self.dim):
            raise ValueError(f"axes must be two distinct coordinates in 0..{self.dim - 1}, got {axes!r}")
        order = [i, j] + [k for k in range(self.dim) if k not in (i, j)]
        return np.ascontiguousarray(self.A[:, order])  # the layout of A, so the LPs see the same bits

    def project(self, axes=(0, 1), *, tol: float = 1e-6, box=None, max_lps: int = 2000) -> Section:
        """Exact projection onto the coordinates ``axes = (i, j)`` (:func:`section_polygon`).

        The other coordinates are projected out (free variables). ``tol``, ``box`` and ``max_lps``
        are those of :func:`~cmdlib.sets.section_polygon`.
        """
        return section_polygon(self._leading(axes), self.b, tol=tol, box=box, max_lps=max_lps)

    def grid_section(self, p1_values, axes=(0, 1)) -> GridSection:
        """The grid method on the projection onto ``axes = (i, j)``: the range of ``z_j`` at each ``z_i``
        in ``p1_values`` (N,), two LPs per value (:func:`cmdlib.sets.grid_section`), the check of :meth:`project`."""
        return grid_section(self._leading(axes), self.b, p1_values)

    def _unit_rows(self):
        """Unit rows and rhs without zero rows, or None if a zero row reads ``0 <= b < 0``."""
        An, bn, _, nonzero = normalise_rows(self.A, self.b)
        if np.any(~nonzero & (self.b < 0)):
            return None
        return An[nonzero], bn[nonzero]

    def chebyshev_centre(self):
        """Centre and radius of the largest ball inside the set.

        Returns ``(centre, radius)``; ``(None, -inf)`` if the set is empty and ``(None, inf)``
        if it holds arbitrarily large balls.
        """
        rows = self._unit_rows()
        if rows is None:
            return None, -math.inf
        if rows[0].shape[0] == 0:
            return None, math.inf
        return chebyshev_centre(rows[0], rows[1], max_radius=math.inf)

    def _extent(self):
        """(lower, upper) of each coordinate over the set (2 n LPs); None if the set is empty."""
        lo, hi = np.empty(self.dim), np.empty(self.dim)
        for k in range(self.dim):
            e = np.zeros(self.dim)
            e[k] = 1.0
            top, bottom = self.maximise(e), self.maximise(-e)
            if top.status == "infeasible" or bottom.status == "infeasible":
                return None
            hi[k], lo[k] = top.value, -bottom.value
        return lo, hi

    def volume(self) -> float:
        """Lebesgue measure of the set in ``R^n``: 0 if empty or flat, ``inf`` if unbounded.

        n = 1: the interval length. n = 2: the area of the exact projection polygon
        (:meth:`project`). 3 <= n <= :data:`MAX_VOLUME_DIM`: vertex enumeration
        (``scipy.spatial.HalfspaceIntersection`` from the Chebyshev centre) and the volume of
        their convex hull.  ValueError if the set is bounded with interior and ``n > MAX_VOLUME_DIM``.
        """
        if self._unit_rows() is None:
            return 0.0
        extent = self._extent()
        if extent is None:
            return 0.0
        lo, hi = extent
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            return math.inf
        if self.dim == 1:
            return float(hi[0] - lo[0])
        scale = max(1.0, float(np.max(hi - lo)))
        if self.dim == 2:
            sec = self.project((0, 1), tol=1e-10 * scale, max_lps=4 * self.n_rows + 20)
            return float(sec.area)
        centre, radius = self.chebyshev_centre()
        if radius <= 1e-12 * scale:
            return 0.0
        if self.dim > MAX_VOLUME_DIM:
            raise ValueError(f"volume() enumerates vertices only up to dimension {MAX_VOLUME_DIM}, "
                             f"got a polytope of dimension {self.dim}")
        An, bn = self._unit_rows()
        hs = HalfspaceIntersection(np.hstack([An, -bn[:, None]]), centre)
        return float(ConvexHull(hs.intersections).volume)

    def remove_redundant(self, tol: float = 1e-9) -> "Polytope":
        """The same set by a minimal subset of the rows (:func:`remove_redundant_rows`)."""
        kept = remove_redundant_rows(self.A, self.b, tol=tol)
        return Polytope(self.A[kept], self.b[kept])
