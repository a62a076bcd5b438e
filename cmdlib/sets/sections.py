"""Exact 2-D sections of projected polyhedra (Section III-H, Figs 5-6) and the grid method.

:func:`section_polygon` computes ``{p : exists z, A [p; z] <= b}`` from support-function LPs in
adaptively refined directions; :func:`grid_section` is the paper's grid method (two LPs per
grid value of the first coordinate), kept to check it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .common import as_matrix, as_vector, normalise_rows, row_space_basis
from .lp import PrimalLP, SupportLP
from .polygon import check_box, convex_hull, polygon_area

__all__ = ["Section", "GridSection", "section_polygon", "grid_section"]

_AXES = tuple(np.array(d, dtype=float) for d in ((1, 0), (0, 1), (-1, 0), (0, -1)))


@dataclass(frozen=True, eq=False)
class Section:
    """2-D projection polygon from :func:`section_polygon`."""

    # (k, 2) vertices in counter-clockwise order (k = 0 if empty; k = 1 or 2 for a degenerate section). The polygon is
    # an inner approximation: every vertex is an exact support point
    vertices: np.ndarray
    n_lps: int  # LPs solved
    # requested tolerance: every accepted edge's outward support value exceeds the edge line by less than tol (a
    # distance in the section coordinates)
    tol: float
    converged: bool  # false if max_lps stopped the refinement first
    empty: bool  # true if the polyhedron (and so its section) is empty
    area: float  # area of the polygon
    bounded: bool  # false if the section is unbounded; it was then clipped with the box passed in
    # largest observed gap between an accepted edge and the true support value (inf for edges left unrefined when not
    # converged; 0 for an empty section)
    max_gap: float


@dataclass(frozen=True, eq=False)
class GridSection:
    """The paper's grid method (:func:`grid_section`): the p2-range at each fixed p1."""

    p1: np.ndarray  # (N,) grid values of the first section coordinate
    # (N,) min and max of the second coordinate at each p1 (-inf/+inf if unbounded); NaN exactly where feasible is False
    lo: np.ndarray
    hi: np.ndarray
    feasible: np.ndarray  # (N,) whether the slice at p1 is non-empty
    n_lps: int  # LPs solved


def _section_data(A, b):
    """Validate (A, b) of a section and reduce the free columns to their row space."""
    A = as_matrix(A, "A")
    if A.shape[1] < 2:
        raise ValueError(f"A must have at least 2 columns (the section coordinates), got shape {A.shape}")
    b = as_vector(b, "b", A.shape[0])
    A_free = A[:, 2:]
    Q = row_space_basis(A_free) if A_free.shape[1] else np.zeros((0, 0))
    A_red = np.hstack([A[:, :2], A_free @ Q]) if Q.size else A[:, :2].copy()
    return A_red, b


def _feasible(A: np.ndarray, b: np.ndarray):
    """(whether ``A z <= b`` has a solution, LPs solved)."""
    status, _, _, solves = PrimalLP.free(A, b).maximise(np.zeros(A.shape[1]))
    if status not in ("optimal", "infeasible"):
        raise RuntimeError(f"HiGHS feasibility LP of the section failed: {status}")
    return status == "optimal", solves


def _empty_section(n_lps: int, tol: float, bounded: bool) -> Section:
    return Section(vertices=np.zeros((0, 2)), n_lps=n_lps, tol=tol, converged=True,
                   empty=True, area=0.0, bounded=bounded, max_gap=0.0)


class _Supports:
    """Support LPs ``max d'p`` over the section's polyhedron on one warm model, counted."""

    def __init__(self, A_red: np.ndarray, b: np.ndarray, n_lps: int):
        An, bn, _, nonzero = normalise_rows(A_red, b)
        self.n_var = A_red.shape[1]
        self.lp = SupportLP(self.n_var)
        self.lp.add_rows(An[nonzero], bn[nonzero])
        self.n_lps = n_lps

    def __call__(self, d):
        """(kind, value, support point p or None) in direction ``d`` of the section plane."""
        c = np.zeros(self.n_var)
        c[:2] = d
        kind, value, z, _ = self.lp.maximise(c)
        self.n_lps += 1
        return kind, value, (None if z is None else z[:2].copy())

    def axes(self):
        return [self(d) for d in _AXES]


def _clip_to_box(A_red, b, box_arr, supports: _Supports, first):
    """Axis supports of the section clipped to ``box``, or None if the clipped section is empty."""
    bad = next(d for d, (kind, _, _) in zip(_AXES, first) if kind != "optimal")
    if box_arr is None:
        raise ValueError(f"the section is unbounded in direction ({bad[0]:g}, {bad[1]:g}): pass "
                         "box=((lo1, hi1), (lo2, hi2)) to clip it")
    B = np.zeros((4, supports.n_var))
    B[0, 0], B[1, 0], B[2, 1], B[3, 1] = 1.0, -1.0, 1.0, -1.0
    b_box = np.array([box_arr[0, 1], -box_arr[0, 0], box_arr[1, 1], -box_arr[1, 0]])
    ok, solves = _feasible(np.vstack([A_red, B]), np.concatenate([b, b_box]))
    supports.n_lps += solves
    if not ok:
        return None
    supports.lp.add_rows(B, b_box)
    first = supports.axes()
    if not all(kind == "optimal" for kind, _, _ in first):
        raise RuntimeError("clipped section still reports an unbounded support LP")
    return first


def _refine(first, supports: _Supports, tol: float, max_lps: int):
    """Split edges by support LPs along their outward normals until each is within ``tol``.

    Returns (support points sorted by angle, largest accepted gap, converged).
    """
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
        if supports.n_lps >= max_lps:
            converged = False
            max_gap = math.inf
            continue
        kind, value, v = supports(normal)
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
    return points, max_gap, converged


def section_polygon(A, b, *, tol: float = 1e-6, box=None, max_lps: int = 2000) -> Section:
    """Exact 2-D section ``{p : exists z, A [p; z] <= b}`` of a projected polyhedron.

    Replaces the paper's grid method for the MCAS sections of Figs 5-6 (two LPs per grid point)
    by support-function LPs ``max d'p`` in adaptively refined directions: from the four axis
    directions, each edge between consecutive support points is tested with its outward normal
    and accepted when the new support value exceeds the edge line by less than ``tol``, else
    split (about 2 k + 4 LPs for k vertices).  ValueError for bad shapes or settings, or if the
    section is unbounded and no box is given.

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
    """
    A_red, b = _section_data(A, b)
    tol = float(tol)
    if not (math.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be a finite number > 0, got {tol}")
    if int(max_lps) != max_lps or max_lps < 5:
        raise ValueError(f"max_lps must be an integer >= 5, got {max_lps}")
    box_arr = None if box is None else check_box(box)
    ok, n_lps = _feasible(A_red, b)
    if not ok:
        return _empty_section(n_lps, tol, True)
    supports = _Supports(A_red, b, n_lps)
    first = supports.axes()
    bounded = all(kind == "optimal" for kind, _, _ in first)
    if not bounded:
        first = _clip_to_box(A_red, b, box_arr, supports, first)
        if first is None:
            return _empty_section(supports.n_lps, tol, False)
    points, max_gap, converged = _refine(first, supports, tol, max_lps)
    vertices = convex_hull(points, tol)
    return Section(vertices=vertices, n_lps=int(supports.n_lps), tol=tol, converged=converged, empty=False,
                   area=polygon_area(vertices), bounded=bounded, max_gap=float(max_gap))


def grid_section(A, b, p1_values) -> GridSection:
    """The paper's grid method for a 2-D section: min and max of p2 at each fixed p1.

    For each grid value of p1, two LPs over ``(p2, z)`` subject to ``A [p1; p2; z] <= b`` give
    the range of p2 (Section III-H; the paper sweeps v_y on a 0.01 grid). One persistent HiGHS
    model is reused, only its right-hand side changes. Used to check :func:`section_polygon`
    (``A``, ``b`` as there; ``p1_values`` (N,) the grid).
    """
    A_red, b = _section_data(A, b)
    p1 = np.asarray(p1_values, dtype=float)
    if p1.ndim != 1 or not np.all(np.isfinite(p1)):
        raise ValueError(f"p1_values must be a finite 1-D array, got shape {p1.shape}")
    model = PrimalLP.free(A_red[:, 1:], b)
    e = np.zeros(model.n)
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
