"""Tests of cmdlib.sets.Polytope against direct inequality checks and known volumes."""

from __future__ import annotations

import dataclasses
import math
import pickle

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from cmdlib.sets import MAX_VOLUME_DIM, Polytope
from cmdlib.sets.polytope import MAX_VOLUME_DIM as MAX_DIM_MODULE


def random_polytope(n, m, seed):
    rng = np.random.default_rng(seed)
    return Polytope(rng.standard_normal((m, n)), 0.5 + rng.random(m))


def hull_polytope(points):
    """H-representation of the convex hull of points, and its volume (Qhull)."""
    hull = ConvexHull(points)
    return Polytope(hull.equations[:, :-1], -hull.equations[:, -1]), hull.volume


def test_contains_agrees_with_the_inequalities():
    poly = random_polytope(4, 30, 0)
    Z = np.random.default_rng(1).uniform(-1.5, 1.5, (5000, 4))
    expect = np.all(Z @ poly.A.T <= poly.b, axis=1)
    assert 0 < expect.sum() < expect.size  # both outcomes occur
    np.testing.assert_array_equal(poly.contains(Z, tol=0.0), expect)
    assert [bool(poly.contains(z, tol=0.0)) for z in Z[:50]] == expect[:50].tolist()
    # tol is a distance: rows scaled by 10 give the same answers
    square = Polytope.from_box([0.0, 0.0], [1.0, 1.0])
    scaled = Polytope(10.0 * square.A, 10.0 * square.b)
    near, far = [1.0 + 5e-7, 0.5], [1.0 + 5e-6, 0.5]
    for sq in (square, scaled):
        assert sq.contains(near, tol=1e-6) and not sq.contains(far, tol=1e-6)
        assert not sq.contains(near, tol=0.0)
    with pytest.raises(ValueError, match="shape"):
        poly.contains(np.zeros((3, 5)))


def test_area_of_known_box_and_triangle():
    box = Polytope.from_box([0.0, -1.0], [2.0, 0.5])
    assert box.volume() == pytest.approx(3.0, abs=1e-12)
    # triangle (0, 0), (2, 0), (0, 1): x >= 0, y >= 0, x + 2 y <= 2; plus a redundant row
    A = np.array([[-1.0, 0.0], [0.0, -1.0], [1.0, 2.0], [1.0, 1.0]])
    tri = Polytope(A, np.array([0.0, 0.0, 2.0, 5.0]))
    assert tri.volume() == pytest.approx(1.0, abs=1e-12)
    sec = tri.project((0, 1), tol=1e-10)
    assert len(sec.vertices) == 3 and sec.area == pytest.approx(1.0, abs=1e-12)
    # swapped axes: the mirror image, same area; vertex ranges follow the axes
    swapped = tri.project((1, 0), tol=1e-10)
    assert swapped.area == pytest.approx(1.0, abs=1e-12)
    assert swapped.vertices[:, 0].max() == pytest.approx(1.0)
    assert swapped.vertices[:, 1].max() == pytest.approx(2.0)


def test_volume_in_n_dimensions():
    assert Polytope([[1.0], [-1.0]], [2.0, 0.5]).volume() == pytest.approx(2.5)
    assert Polytope.from_box([0, 0, 0], [2, 3, 4]).volume() == pytest.approx(24.0, rel=1e-12)
    n = 4  # standard simplex: volume 1 / n!
    simplex = Polytope(np.vstack([-np.eye(n), np.ones((1, n))]),
                       np.concatenate([np.zeros(n), [1.0]]))
    assert simplex.volume() == pytest.approx(1.0 / math.factorial(n), rel=1e-10)
    points = np.random.default_rng(2).standard_normal((30, 3))
    poly, vol = hull_polytope(points)
    assert poly.volume() == pytest.approx(vol, rel=1e-9)
    # unbounded, empty, flat
    assert Polytope([[-1.0, 0.0], [0.0, -1.0]], [0.0, 0.0]).volume() == math.inf
    assert Polytope([[1.0, 0.0], [-1.0, 0.0]], [-1.0, -1.0]).volume() == 0.0
    assert Polytope(np.zeros((1, 3)), [-1.0]).volume() == 0.0
    flat = Polytope.from_box([0, 0, 0], [1, 1, 0])
    assert flat.volume() == 0.0 and Polytope.from_box([0, 0], [1, 0]).volume() == 0.0
    assert MAX_VOLUME_DIM == MAX_DIM_MODULE
    big = Polytope.from_box(np.zeros(MAX_VOLUME_DIM + 1), np.ones(MAX_VOLUME_DIM + 1))
    with pytest.raises(ValueError, match="dimension"):
        big.volume()


def test_remove_redundant_keeps_the_same_set():
    rng = np.random.default_rng(3)
    cube = Polytope.from_box(-np.ones(3), np.ones(3))
    extra = rng.standard_normal((40, 3))
    b_extra = np.abs(extra).sum(axis=1) + rng.uniform(0.0, 0.5, 40)  # max over the cube <= b
    cut = np.array([[1.0, 1.0, 1.0]])  # one row that does cut the cube
    poly = Polytope(np.vstack([cube.A, extra, cut]), np.concatenate([cube.b, b_extra, [2.0]]))
    small = poly.remove_redundant()
    assert small.n_rows == 7 and small.dim == 3
    Z = rng.uniform(-1.5, 1.5, (20000, 3))
    np.testing.assert_array_equal(small.contains(Z, tol=0.0), poly.contains(Z, tol=0.0))
    assert small.volume() == pytest.approx(poly.volume(), rel=1e-9)
    assert small.volume() == pytest.approx(8.0 - 1.0 / 6.0, rel=1e-9)  # the cut corner


def test_project_needs_two_distinct_axes():
    with pytest.raises(ValueError, match="axes"):
        random_polytope(3, 25, 4).project((1, 1))


def test_chebyshev_centre_and_maximise():
    box = Polytope.from_box([0.0, 0.0], [2.0, 4.0])
    centre, radius = box.chebyshev_centre()
    assert radius == pytest.approx(1.0) and centre[0] == pytest.approx(1.0)
    ring = centre + radius * np.array([[1, 0], [-1, 0], [0, 1], [0, -1]]) * (1 - 1e-9)
    assert np.all(box.contains(ring, tol=0.0))
    assert Polytope([[1.0, 0.0], [-1.0, 0.0]], [-1.0, -1.0]).chebyshev_centre() == (None, -math.inf)
    assert Polytope([[1.0, 0.0]], [1.0]).chebyshev_centre() == (None, math.inf)
    res = box.maximise([1.0, 1.0])
    assert res.success and res.value == pytest.approx(6.0)


def test_polytope_is_an_immutable_value():
    A = np.eye(2)
    poly = Polytope(A, [1.0, 1.0])
    A[0, 0] = 5.0  # the value holds its own copy
    assert poly.A[0, 0] == 1.0
    with pytest.raises(ValueError):
        poly.A[0, 0] = 2.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        poly.A = np.eye(2)
    again = pickle.loads(pickle.dumps(poly))
    np.testing.assert_array_equal(again.A, poly.A)
    assert not again.A.flags.writeable and not again.b.flags.writeable
    assert repr(poly) == "Polytope(dim=2, n_rows=2)"
    with pytest.raises(ValueError, match="shape"):
        Polytope(np.eye(2), [1.0])
    with pytest.raises(ValueError, match="finite"):
        Polytope(np.eye(2), [1.0, np.inf])
    with pytest.raises(ValueError, match="column"):
        Polytope(np.zeros((2, 0)), [1.0, 1.0])


def test_grid_section_and_project_read_the_set_in_any_axis_order():
    """The grid method on a triangle gives the known ranges; the projection is section_polygon's, bit for bit."""
    from cmdlib.sets import grid_section, section_polygon

    A = np.array([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [1.0, 2.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    tri = Polytope(A, np.array([0.0, 0.0, 2.0, 1.0, 1.0]))  # x >= 0, y >= 0, x + 2 y <= 2, |z| <= 1
    g = tri.grid_section([0.0, 1.0, 3.0])
    np.testing.assert_allclose(g.lo[:2], [0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(g.hi[:2], [1.0, 0.5], atol=1e-12)
    assert g.feasible.tolist() == [True, True, False] and np.isnan(g.lo[2])
    swapped = tri.grid_section([0.5], axes=(1, 0))
    assert swapped.hi[0] == pytest.approx(1.0) and swapped.lo[0] == pytest.approx(0.0, abs=1e-12)
    ref = grid_section(A, tri.b, [0.0, 1.0, 3.0])
    np.testing.assert_array_equal(np.nan_to_num(g.hi), np.nan_to_num(ref.hi))
    sec, direct = tri.project((0, 1), tol=1e-9), section_polygon(np.array(A), tri.b, tol=1e-9)
    np.testing.assert_array_equal(sec.vertices, direct.vertices)
    assert sec.area == direct.area == pytest.approx(1.0)
    with pytest.raises(ValueError, match="distinct"):
        tri.grid_section([0.0], axes=(1, 1))
