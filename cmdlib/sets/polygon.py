"""Convex polygons in the plane: hull and area.

Polygons are ``(k, 2)`` vertex arrays in counter-clockwise order, as
:class:`cmdlib.sets.Section` returns them; ``k = 0`` is empty, ``k = 1`` or ``2`` a point or a
segment.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError


__all__ = ["polygon_area"]


def check_box(box) -> np.ndarray:
    """``box = ((lo1, hi1), (lo2, hi2))`` as a finite (2, 2) array with ``lo < hi``."""
    try:
        (lo1, hi1), (lo2, hi2) = box
        arr = np.array([[lo1, hi1], [lo2, hi2]], dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"box must be ((lo1, hi1), (lo2, hi2)), got {box!r}") from exc
    if not np.all(np.isfinite(arr)) or np.any(arr[:, 0] >= arr[:, 1]):
        raise ValueError(f"box must hold finite bounds with lo < hi, got {box!r}")
    return arr


def convex_hull(points: np.ndarray, tol: float) -> np.ndarray:
    """Counter-clockwise convex hull of 2-D points (Qhull via scipy); collinear points dropped.

    Degenerate inputs (fewer than three distinct points, or all collinear) return the
    distinct extreme points.
    """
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
    """Non-negative area of a simple polygon (shoelace formula).

    ``vertices`` (k, 2) in order (either orientation); k < 3 gives 0.
    """
    V = np.asarray(vertices, dtype=float)
    if V.ndim != 2 or V.shape[1] != 2:
        raise ValueError(f"vertices must have shape (k, 2), got {V.shape}")
    if V.shape[0] < 3:
        return 0.0
    x, y = V[:, 0], V[:, 1]
    return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
