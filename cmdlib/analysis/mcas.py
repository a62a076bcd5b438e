"""Cross-sections of the MCAS (Figs 5-6, Section III-H): exact polygons and the paper's grid method.

A section fixes every state but two (``through``) and the preview (the origin by default) and
projects the QP's feasible polytope (:func:`cmdlib.analysis.feasibility.feasibility_polyhedron`)
onto the two states: :func:`mcas_section` by :meth:`cmdlib.sets.Polytope.project` (support LPs in
adaptively refined directions, to a stated tolerance), checked by the paper's grid method (two LPs
per grid point). Slack handling and the sign convention: :mod:`cmdlib.analysis.feasibility`.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from cmdlib import sets
from cmdlib.analysis.feasibility import feasibility_polyhedron, through_pairs
from cmdlib.paper import EXPECTED_VIOLATION, SECTION_V_Y_RANGE, SECTION_V_Y_STEP

__all__ = ["MCASSection", "mcas_section", "v_y_grid", "grid_section", "grid_agreement", "box_coverage"]

_DEFAULT_BOX = 50.0  # half-width of the box clipping an unbounded section, in section scales


@dataclass(frozen=True, eq=False)
class MCASSection:
    """An exact 2-D cross-section of the MCAS (:func:`mcas_section`): ``vertices`` (k, 2) counter-clockwise exact
    support points (an inner polygon; k = 0 if empty) in the units of ``axes``; ``tol`` and ``max_gap`` in the
    scaled coordinates ``p / scale``; an unbounded section clipped to the box; ``time_s`` the polygon's time."""

    vertices: np.ndarray
    axes: tuple
    through: tuple
    slack: str
    area: float
    n_lps: int
    tol: float
    scale: tuple
    converged: bool
    empty: bool
    bounded: bool
    max_gap: float
    time_s: float

    def report(self) -> dict:
        """JSON-able dict of everything but the vertices."""
        return {"axes": list(self.axes), "through": dict(self.through), "slack": self.slack, "area": self.area,
                "n_vertices": int(self.vertices.shape[0]), "n_lps": self.n_lps, "tol": self.tol,
                "scale": list(self.scale), "converged": self.converged, "empty": self.empty,
                "bounded": self.bounded, "max_gap": self.max_gap, "time_s": self.time_s}


def mcas_section(design, axes: Sequence[str] = ("v_y", "theta_p"), *, through: Any = None, reference: Any = None,
                 slack: str = "free", tol: float = 1e-4, scale: Sequence[float] | None = None,
                 box: float = _DEFAULT_BOX, max_lps: int = 2000) -> MCASSection:
    """Exact 2-D cross-section of the MCAS through two states (Figs 5-6).

    ``axes`` (2,) names the two states, e.g. ``("v_y", "theta_p")`` as in Figs 5-6; ``through`` (a
    mapping or (name, value) pairs) fixes state values (others zero), e.g. ``{"theta_p_dot": 4.0}``
    for the hatched sections; ``reference`` is the preview (origin by default); ``slack`` "free" or
    "zero"; ``tol`` the refinement tolerance in scaled units (1e-4: 0.3 mm/s in v_y, 4e-5 rad in
    theta_p); ``scale`` (2,) the coordinate scales (default: 3 m/s for v_y, 0.4 rad for theta_p, 1
    otherwise); ``box`` the half-width (scaled units) of the box that clips an unbounded section;
    ``max_lps`` the LP budget of the refinement.
    """
    t0 = time.perf_counter()
    axes = tuple(axes)
    if len(axes) != 2:
        raise ValueError(f"axes must name two states, got {axes!r}")
    scale = np.array([EXPECTED_VIOLATION.get(a, 1.0) for a in axes] if scale is None else scale, dtype=float)
    if scale.shape != (2,) or not np.all(np.isfinite(scale)) or np.any(scale <= 0):
        raise ValueError(f"scale must be two numbers > 0, got {scale!r}")
    poly = feasibility_polyhedron(design, axes, through=through, reference=reference, slack=slack)
    fixed = tuple((n, v) for n, v in through_pairs(through) if n not in axes)
    if poly is None:
        return MCASSection(np.zeros((0, 2)), axes, fixed, slack, 0.0, 0, float(tol),
                           tuple(scale), True, True, True, 0.0, time.perf_counter() - t0)
    A = np.array(poly.A)
    A[:, :2] *= scale
    sec = sets.Polytope(A, poly.b).project((0, 1), tol=tol, box=((-box, box), (-box, box)), max_lps=max_lps)
    return MCASSection(vertices=np.asarray(sec.vertices, dtype=float).reshape(-1, 2) * scale, axes=axes,
                       through=fixed, slack=slack, area=float(sec.area) * float(scale[0] * scale[1]),
                       n_lps=int(sec.n_lps), tol=float(sec.tol), scale=tuple(float(s) for s in scale),
                       converged=bool(sec.converged), empty=bool(sec.empty), bounded=bool(sec.bounded),
                       max_gap=float(sec.max_gap), time_s=time.perf_counter() - t0)


def v_y_grid(step: float = SECTION_V_Y_STEP) -> np.ndarray:
    """The v_y values (N,) of the authors' grid method: :data:`cmdlib.paper.SECTION_V_Y_RANGE` in steps of ``step``."""
    step = float(step)
    if not (np.isfinite(step) and step > 0):
        raise ValueError(f"step must be a finite number > 0, got {step!r}")
    lo, hi = SECTION_V_Y_RANGE
    return np.arange(lo, hi + 0.5 * step, step)


def grid_section(design, p1_values: Any, axes: Sequence[str] = ("v_y", "theta_p"), *,
                 through: Any = None, reference: Any = None, slack: str = "free") -> sets.GridSection:
    """The paper's grid method: min and max of ``axes[1]`` at each ``axes[0]`` in ``p1_values`` (N,).

    Two LPs per grid point (:meth:`cmdlib.sets.Polytope.grid_section`) on the same polytope as
    :func:`mcas_section` (other arguments as there); the check of the exact polygon.
    """
    poly = feasibility_polyhedron(design, tuple(axes), through=through, reference=reference, slack=slack)
    p1 = np.asarray(p1_values, dtype=float)
    if poly is None:
        nan = np.full(p1.shape, np.nan)
        return sets.GridSection(p1=p1, lo=nan, hi=nan.copy(), feasible=np.zeros(p1.shape, bool), n_lps=0)
    return poly.grid_section(p1)


def grid_agreement(section: MCASSection, grid: sets.GridSection) -> dict:
    """Compare an exact section with the grid method on the same design, axes and fixed states.

    Every grid end point lies on the true boundary and the polygon is inside it within ``tol``, so
    each must lie outside the polygon by at most ``tol``. Returns ``n_grid`` (feasible grid points),
    ``grid_lps``, ``polygon_lps``, ``max_outside`` and ``min_outside`` (signed distances, scaled units,
    positive outside), ``within_tol`` (all in ``[-1e-7, tol + 1e-7]``) and ``range_mismatches`` (grid
    points whose feasibility disagrees with the polygon's p1-range beyond the tolerance).
    """
    V, scale = np.asarray(section.vertices, dtype=float), np.asarray(section.scale, dtype=float)
    W = V / scale
    E = np.roll(W, -1, axis=0) - W
    keep = np.linalg.norm(E, axis=1) > 0
    N = np.column_stack([E[keep, 1], -E[keep, 0]])
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    M = (W + 0.5 * E)[keep]
    ok, p1 = np.asarray(grid.feasible, dtype=bool), np.asarray(grid.p1, dtype=float)
    pts = np.vstack([np.column_stack([p1[ok], np.asarray(grid.lo)[ok]]),
                     np.column_stack([p1[ok], np.asarray(grid.hi)[ok]])]) / scale
    dist = (pts @ N.T - np.einsum("ij,ij->i", N, M)).max(axis=1) if pts.size else np.zeros(0)
    margin = 3 * section.tol * scale[0]
    lo1, hi1 = (V[:, 0].min(), V[:, 0].max()) if V.size else (np.inf, -np.inf)
    inside = (p1 >= lo1 + margin) & (p1 <= hi1 - margin)
    outside = (p1 < lo1 - margin) | (p1 > hi1 + margin)
    return {"n_grid": int(ok.sum()), "grid_lps": int(grid.n_lps), "polygon_lps": int(section.n_lps),
            "max_outside": float(dist.max()) if dist.size else 0.0,
            "min_outside": float(dist.min()) if dist.size else 0.0,
            "within_tol": bool(dist.size == 0 or (dist.min() >= -1e-7 and dist.max() <= section.tol + 1e-7)),
            "range_mismatches": int(np.sum(inside & ~ok) + np.sum(outside & ok))}


def box_coverage(vertices: np.ndarray, half_widths: tuple[float, float]) -> float:
    """Fraction in [0, 1] of the box ``|p_i| <= half_widths[i]`` inside the convex CCW polygon ``vertices`` (k, 2).

    How much of the expected violation set a section holds (whether it holds all of it is
    :func:`cmdlib.analysis.feasibility.expected_set_covered`, exact); 0 for fewer than three vertices.
    """
    P = [np.asarray(v, float) for v in np.asarray(vertices, dtype=float)]
    if len(P) < 3:
        return 0.0
    a, b = half_widths
    for n, c in zip(np.array([[1, 0], [-1, 0], [0, 1], [0, -1]], float), (a, a, b, b)):
        out = []  # Sutherland-Hodgman: clip to the half-plane n . p <= c
        for k in range(len(P)):
            p, q = P[k], P[(k + 1) % len(P)]
            fp, fq = n @ p - c, n @ q - c
            if fp <= 0:
                out.append(p)
            if fp * fq < 0:
                out.append(p + (fp / (fp - fq)) * (q - p))
        P = out
        if not P:
            return 0.0
    clipped = np.array(P).reshape(-1, 2)
    return 0.0 if clipped.shape[0] < 3 else float(sets.polygon_area(clipped)) / (4.0 * a * b)
