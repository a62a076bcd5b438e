"""Redundancy removal: the minimal row subset of ``A z <= b`` describing the same polyhedron.

LPs are avoided wherever a cheap exact certificate exists: a row is *not* redundant if a ray
from an interior point leaves the polyhedron through that row alone (or, in the MAS, if a point
known to lie in the set violates it). Certificates only skip an LP whose answer they prove, so
the result is the one a plain one-LP-per-row implementation gives. The remaining rows are
decided by warm-started LPs on one persistent HiGHS model (:class:`cmdlib.sets.lp.SupportLP`).

Rows are normalised to unit Euclidean norm before any test. A row ``a z <= b`` counts as
implied (redundant) when ``max a z`` over the other rows is ``<= b + tol`` in these normalised
units, i.e. ``tol`` is a distance in the space of ``z``. HiGHS solves to its default
feasibility tolerance of 1e-7, so rows implied to within less than about 1e-7 may go either
way; both outcomes describe the same set to that accuracy.
"""

from __future__ import annotations

import numpy as np

from .common import as_matrix, as_vector, check_tol, normalise_rows, row_space_basis
from .lp import SupportLP, chebyshev_centre

__all__ = ["remove_redundant_rows"]

#: Fixed seed of the random ray directions used as redundancy pre-checks.
RAY_SEED = 20190601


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


def _ray_prechecks(An, bn, tol, z0, hint_points, rng) -> np.ndarray:
    """Rows certified non-redundant by rays from the interior point ``z0``.

    Directions: random ones, the row normals, rays through the ``hint_points`` (known boundary
    points) and between pairs of them; then jittered normals of the rows still undecided.
    """
    m, n = An.shape
    n_random = max(256, 8 * n)
    dirs = [rng.standard_normal((n, n_random)), An.T]
    if hint_points is not None and len(hint_points):
        H = np.asarray(hint_points) - z0
        H = H[np.linalg.norm(H, axis=1) > 0]
        H = H / np.linalg.norm(H, axis=1, keepdims=True)
        n_pairs = min(4000, 10 * m)
        pairs = H[rng.integers(0, len(H), n_pairs)] + H[rng.integers(0, len(H), n_pairs)]
        dirs += [H.T, pairs.T]
    D = np.hstack(dirs)
    certified = _ray_certificates(An, bn, z0, D, tol, np.ones(m, dtype=bool))
    rest = ~certified
    if rest.any():  # second round: jittered normals of the rows still undecided
        idx = np.nonzero(rest)[0]
        jitter = An[idx].T[:, :, None] + 0.3 * rng.standard_normal((n, idx.size, 4))
        D2 = jitter.reshape(n, -1)
        certified |= _ray_certificates(An, bn, z0, D2, tol, rest)
    return certified


def redundancy_pass(lp: SupportLP, An, bn, tol, z0, hint_points, order, rng):
    """Sequential redundancy removal on a model holding exactly the rows An, bn (all active).

    Returns (keep mask, LPs solved). Rows are tested in ``order``; a redundant row is dropped
    before the next test, so the kept rows define the same set (to ``tol``). ``z0`` is an
    interior point for the ray certificates (``None``: LPs only).
    """
    m = An.shape[0]
    keep = np.ones(m, dtype=bool)
    certified = np.zeros(m, dtype=bool)
    if z0 is not None and m:
        certified = _ray_prechecks(An, bn, tol, z0, hint_points, rng)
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


def similarity_order(An: np.ndarray) -> np.ndarray:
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


def _distinct_rows(An: np.ndarray, bn: np.ndarray, candidates: np.ndarray) -> np.ndarray:
    """Sorted ``candidates`` without exact duplicates after normalisation (smallest rhs kept)."""
    key = np.round(An[candidates], 12)
    order = np.lexsort(np.vstack([bn[candidates], key.T[::-1]]))
    sorted_keys = key[order]
    first_of_group = np.ones(order.size, dtype=bool)
    first_of_group[1:] = np.any(sorted_keys[1:] != sorted_keys[:-1], axis=1)
    return np.sort(candidates[order[first_of_group]])


def remove_redundant_rows(A, b, *, tol: float = 1e-9) -> np.ndarray:
    """Indices of a minimal subset of the rows of ``A z <= b`` describing the same polyhedron.

    Row ``i`` (normalised to a unit row) is redundant if ``max a_i z`` subject to the other kept
    rows is ``<= b_i + tol``. Zero rows with ``b_i >= -tol`` and exact duplicates (after
    normalisation; the tightest copy is kept) are dropped first; unbounded LPs mean "not
    redundant". Rays from a Chebyshev centre certify most non-redundant rows without an LP; the
    rest are decided by warm-started HiGHS LPs on one persistent model. This is how the minimal
    MAS constraint set of Section III-F is obtained from the stack (38).

    ``A`` is (m, n), ``b`` (m,), ``tol`` in normalised units (a distance in z).  Returns the sorted
    (k,) indices of the kept rows; ValueError for bad shapes or non-finite data, or if the
    polyhedron is empty.
    """
    A = as_matrix(A, "A")
    b = as_vector(b, "b", A.shape[0])
    tol = check_tol(tol)
    if A.shape[0] == 0:
        return np.zeros(0, dtype=int)
    An, bn, _, nonzero = normalise_rows(A, b)
    zero_bad = np.nonzero(~nonzero & (b < -tol))[0]
    if zero_bad.size:
        i = int(zero_bad[0])
        raise ValueError(f"the polyhedron is empty: row {i} of A is zero but b[{i}] = {b[i]} < 0")
    candidates = np.nonzero(nonzero)[0]
    if candidates.size == 0:
        return np.zeros(0, dtype=int)
    candidates = _distinct_rows(An, bn, candidates)
    # work in an orthonormal basis of the row space (the lineality space drops out)
    Q = row_space_basis(An[candidates])
    An_c = An[candidates] @ Q
    scale = np.linalg.norm(An_c, axis=1)
    An_c, bn_c = An_c / scale[:, None], bn[candidates] / scale
    z0, radius = chebyshev_centre(An_c, bn_c)
    if z0 is None:
        raise ValueError("the polyhedron A z <= b is empty")
    if radius <= max(tol, 1e-12):
        z0 = None  # no interior: no ray certificates, LPs only
    lp = SupportLP(Q.shape[1])
    lp.add_rows(An_c, bn_c)
    rng = np.random.default_rng(RAY_SEED)
    keep, _ = redundancy_pass(lp, An_c, bn_c, tol, z0, None, similarity_order(An_c), rng)
    return candidates[keep]
