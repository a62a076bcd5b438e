"""Tests of cmdlib.sets, each against an independent route.

- the MAS against a plain Gilbert-Tan loop with one scipy ``linprog`` per row and against a
  long brute-force constraint stack, and by closed-loop simulation (invariance, admissibility);
- redundancy removal against polytopes whose facets are known (scipy ConvexHull);
- section polygons against vertex enumeration (scipy HalfspaceIntersection + ConvexHull) and
  against the grid method;
- the LP wrapper against hand-solved LPs.
"""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
import scipy.linalg
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, HalfspaceIntersection

from cmdlib import sets

# ----------------------------------------------------------------------------------------
# Test systems
# ----------------------------------------------------------------------------------------


def _rotation(angle: float) -> np.ndarray:
    return np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])


def stable_2d():
    """A stable oscillatory 2-state system with box and coupling constraints."""
    Psi = 0.92 * _rotation(0.5)
    G = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0], [1.0, 1.0], [-1.0, -1.0]])
    f = np.array([1.0, 1.0, 0.6, 0.6, 1.2, 1.2])
    return Psi, G, f


def tracking_3d():
    """x+ = Phi x + (I - Phi) e1 r, r+ = r: a held reference gives a unit eigenvalue."""
    Phi = np.array([[0.9, 0.25], [-0.2, 0.75]])
    Psi = np.zeros((3, 3))
    Psi[:2, :2] = Phi
    Psi[:2, 2] = (np.eye(2) - Phi)[:, 0]
    Psi[2, 2] = 1.0
    k = np.array([0.8, 0.5, -0.6])  # an input-like row u = k'Z
    G = np.vstack([np.eye(3)[:2], -np.eye(3)[:2], k, -k])
    f = np.array([1.0, 0.4, 1.0, 0.4, 0.5, 0.5])
    return Psi, G, f


def controller_like(n_c: int = 4, n_r: int = 3, seed: int = 0):
    """Dual-mode structure of (35): LQR loop, perturbation shift with c_inf, held preview.

    Z = [x (3); c (n_c); c_inf (1); r (n_r + 1)], one input, output y = x_0. Constraints:
    |u| <= 1 at each step and |x_1| <= 0.8 one step ahead (as G = [G_u; G_y Psi]).
    """
    rng = np.random.default_rng(seed)
    A = np.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.1], [0.0, 0.3, 0.95]])
    A += 0.02 * rng.standard_normal((3, 3))
    B = np.array([[0.0], [0.0], [0.1]])
    Q, R = np.diag([10.0, 1.0, 0.1]), np.array([[0.05]])
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    Phi = A - B @ K
    C = np.array([[1.0, 0.0, 0.0]])
    M = np.linalg.pinv(np.block([[C, np.zeros((1, 1))], [A - np.eye(3), B]]))[:, :1]
    M_x, M_u = M[:3], M[3:]
    nr1 = n_r + 1
    nz = 3 + n_c + 1 + nr1
    ix, ic, ii, ir = slice(0, 3), slice(3, 3 + n_c), 3 + n_c, slice(4 + n_c, nz)
    Psi = np.zeros((nz, nz))
    Psi[ix, ix] = Phi
    Psi[ix, 3] = B[:, 0]
    Psi[ix, 4 + n_c] = ((np.eye(3) - Phi) @ M_x)[:, 0]
    Psi[ic, ic] = np.eye(n_c, k=1)
    Psi[3 + n_c - 1, ii] = 1.0
    Psi[ii, ii] = 1.0
    Psi[ir, ir] = np.eye(nr1, k=1)
    Psi[nz - 1, nz - 1] = 1.0
    g_u = np.zeros(nz)
    g_u[ix] = -K[0]
    g_u[3] = 1.0
    g_u[4 + n_c] = (K @ M_x + M_u)[0, 0]
    g_y = np.zeros(nz)
    g_y[1] = 1.0
    g_y = g_y @ Psi
    G = np.vstack([g_u, -g_u, g_y, -g_y])
    f = np.array([1.0, 1.0, 0.8, 0.8])
    return Psi, G, f


# ----------------------------------------------------------------------------------------
# Independent references
# ----------------------------------------------------------------------------------------


def linprog_max(c, A, b):
    """max c'z s.t. A z <= b with scipy (independent of cmdlib's HiGHS wrappers)."""
    res = linprog(-np.asarray(c), A_ub=A, b_ub=b, bounds=(None, None), method="highs")
    if res.status == 3:
        return math.inf
    assert res.status == 0, res.message
    return -res.fun


def reference_gilbert_tan(Psi, G, f, eps, max_steps=200):
    """Plain Gilbert-Tan with one linprog per candidate row; Pi from a matrix power."""
    Pi = np.linalg.matrix_power(Psi, 4000)
    rows, rhs = [G], [f]
    G_Pi = G @ Pi
    steady = np.linalg.norm(G_Pi, axis=1) > 1e-9
    rows.append(G_Pi[steady])
    rhs.append((1 - eps) * f[steady])
    A, b = np.vstack(rows), np.concatenate(rhs)
    G_j = G.copy()
    for j in range(1, max_steps + 1):
        G_j = G_j @ Psi
        added = False
        for i in range(G.shape[0]):
            a = G_j[i]
            if linprog_max(a, A, b) > f[i] + 1e-9 * np.linalg.norm(a):
                A, b = np.vstack([A, a]), np.append(b, f[i])
                added = True
        if not added:
            return A, b, j - 1
    raise AssertionError("reference Gilbert-Tan did not terminate")


def stack(Psi, G, f, n_steps, eps):
    """Brute-force constraint stack (38) for steps 0..n_steps plus the steady-state rows."""
    Pi = np.linalg.matrix_power(Psi, 4000)
    rows, rhs = [], []
    G_j = G.copy()
    for _ in range(n_steps + 1):
        rows.append(G_j)
        rhs.append(f)
        G_j = G_j @ Psi
    G_Pi = G @ Pi
    steady = np.linalg.norm(G_Pi, axis=1) > 1e-9
    rows.append(G_Pi[steady])
    rhs.append((1 - eps) * f[steady])
    return np.vstack(rows), np.concatenate(rhs)


def assert_same_set(A1, b1, A2, b2, rtol=1e-6):
    """LP containment both ways: every row of one set is implied by the other set."""
    for (Aa, ba), (Ab, bb) in (((A1, b1), (A2, b2)), ((A2, b2), (A1, b1))):
        for a, rhs in zip(Aa, ba):
            value = linprog_max(a, Ab, bb)
            assert value <= rhs + rtol * max(1.0, abs(rhs)), (value, rhs)


def assert_same_support(A1, b1, A2, b2, rng, n_dirs=40, rtol=1e-7):
    """Equal support functions in random directions (inf where both are unbounded)."""
    for c in rng.standard_normal((n_dirs, A1.shape[1])):
        v1, v2 = linprog_max(c, A1, b1), linprog_max(c, A2, b2)
        if math.isinf(v1) or math.isinf(v2):
            assert v1 == v2
        else:
            assert v1 == pytest.approx(v2, rel=rtol, abs=rtol)


def hit_and_run(F, t, n_samples, rng, burn=50, cap=10.0):
    """Approximately uniform samples of {F z <= t} (containing 0 in its interior)."""
    z = np.zeros(F.shape[1])
    out = []
    for k in range(burn + n_samples):
        d = rng.standard_normal(F.shape[1])
        Fd = F @ d
        slack = t - F @ z
        with np.errstate(divide="ignore"):
            ratios = slack / Fd
        hi = np.min(ratios[Fd > 0], initial=cap)
        lo = np.max(ratios[Fd < 0], initial=-cap)
        z = z + rng.uniform(lo, hi) * d
        if k >= burn:
            out.append(z.copy())
    return np.array(out)


def trajectories(Psi, Z0, n_steps=500):
    """States Z_k = Psi^k Z_0 for k = 0..n_steps: array (n_steps + 1, N, nz)."""
    out = np.empty((n_steps + 1,) + np.shape(Z0))
    out[0] = Z0
    for k in range(n_steps):
        out[k + 1] = out[k] @ Psi.T
    return out


def satisfied_along(traj, A, b, tol=1e-7):
    """For each trajectory: A Z_k <= b + tol * max(1, |b|) at every step (few large products)."""
    n_steps, N, nz = traj.shape
    ok = np.ones(N, dtype=bool)
    slack = b + tol * np.maximum(1.0, np.abs(b))
    for start in range(0, n_steps, 100):
        chunk = traj[start:start + 100]
        values = (chunk.reshape(-1, nz) @ A.T).reshape(chunk.shape[0], N, -1)
        ok &= np.all(values <= slack, axis=(0, 2))
    return ok


def simulate_admissible(Psi, G, f, Z0, n_steps=500):
    """True for each initial state whose trajectory satisfies G Z_k <= f for k = 0..n_steps."""
    return satisfied_along(trajectories(Psi, Z0, n_steps), G, f)


# ----------------------------------------------------------------------------------------
# (f) the LP wrapper
# ----------------------------------------------------------------------------------------


def test_maximise_linear_hand_solved():
    # max 3x + 2y s.t. x + y <= 4, x + 3y <= 6, x <= 3, x, y >= 0: vertex (3, 1), value 11
    A = np.array([[1.0, 1.0], [1.0, 3.0], [1.0, 0.0], [-1.0, 0.0], [0.0, -1.0]])
    b = np.array([4.0, 6.0, 3.0, 0.0, 0.0])
    res = sets.maximise_linear([3.0, 2.0], A, b)
    assert res.success and res.status == "optimal" and not res.unbounded
    assert res.value == pytest.approx(11.0, abs=1e-9)
    np.testing.assert_allclose(res.argmax, [3.0, 1.0], atol=1e-9)
    # the same with the sign constraints as variable bounds
    res_b = sets.maximise_linear([3.0, 2.0], A[:3], b[:3], bounds=[(0, None), (0, None)])
    assert res_b.value == pytest.approx(11.0, abs=1e-9)


def test_maximise_linear_unbounded_infeasible_and_free_directions():
    res = sets.maximise_linear([1.0, 0.0], [[-1.0, 0.0]], [0.0])
    assert res.unbounded and res.status == "unbounded" and res.value == math.inf
    assert res.argmax is None and not res.success
    res = sets.maximise_linear([1.0], [[1.0], [-1.0]], [-1.0, -1.0])
    assert res.status == "infeasible" and res.value == -math.inf and not res.success
    assert sets.maximise_linear([0.0, 0.0], np.zeros((1, 2)), [-1.0]).status == "infeasible"
    assert sets.maximise_linear([1.0, 0.0], np.zeros((0, 2)), np.zeros(0)).unbounded
    # z2 is unconstrained: an objective along it is unbounded, one orthogonal to it is not
    A, b = [[1.0, 0.0], [-1.0, 0.0]], [1.0, 1.0]
    assert sets.maximise_linear([0.0, 1.0], A, b).unbounded
    res = sets.maximise_linear([2.0, 0.0], A, b)
    assert res.value == pytest.approx(2.0) and res.argmax[0] == pytest.approx(1.0)
    # bounds make the free direction bounded
    res = sets.maximise_linear([0.0, 1.0], A, b, bounds=[(None, None), (-2.0, 5.0)])
    assert res.value == pytest.approx(5.0)


# ----------------------------------------------------------------------------------------
# (d) redundancy removal
# ----------------------------------------------------------------------------------------


def test_remove_redundant_rows_cube_with_known_redundant_rows():
    cube = np.vstack([np.eye(3), -np.eye(3)])
    A = np.vstack([
        cube,
        2.0 * cube[0],                      # scaled duplicate of row 0 (same half-space)
        [1.0, 1.0, 0.0],                    # max over the cube is 2 < 3
        [0.0, 0.0, 0.0],                    # zero row, b >= 0
        [1.0, 1.0, 1.0],                    # weakly redundant: touches the cube at a vertex
        cube[3],                            # looser copy of row 3
    ])
    b = np.concatenate([np.ones(6), [2.0, 3.0, 0.5, 3.0, 1.5]])
    kept = sets.remove_redundant_rows(A, b)
    assert set(kept.tolist()) == {1, 2, 3, 4, 5} | ({0} if 0 in kept else {6})
    assert len(kept) == 6
    rng = np.random.default_rng(1)
    for c in rng.standard_normal((20, 3)):
        assert linprog_max(c, A[kept], b[kept]) == pytest.approx(linprog_max(c, A, b), abs=1e-9)


def test_remove_redundant_rows_recovers_convex_hull_facets():
    rng = np.random.default_rng(2)
    points = rng.standard_normal((40, 4))
    hull = ConvexHull(points)
    facets = np.unique(np.round(hull.equations, 10), axis=0)
    A_f, b_f = facets[:, :-1], -facets[:, -1]
    vertices = points[hull.vertices]
    directions = rng.standard_normal((60, 4))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    b_red = np.max(vertices @ directions.T, axis=0) + rng.uniform(0.0, 0.3, 60)
    b_red[:5] = np.max(vertices @ directions[:5].T, axis=0)  # tangent at a vertex: redundant
    A = np.vstack([directions, A_f])
    b = np.concatenate([b_red, b_f])
    perm = rng.permutation(A.shape[0])
    kept = sets.remove_redundant_rows(A[perm], b[perm])
    facet_rows = set(np.nonzero(perm >= 60)[0].tolist())
    assert set(kept.tolist()) == facet_rows
    for c in rng.standard_normal((20, 4)):
        assert linprog_max(c, A[perm][kept], b[perm][kept]) == pytest.approx(
            linprog_max(c, A, b), rel=1e-8)


def test_remove_redundant_rows_unbounded_polyhedron():
    # a cone z1, z2 >= 0 (z3 free) and a redundant row z1 + z2 >= -1
    A = np.array([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [-1.0, -1.0, 0.0], [0.0, 0.0, 1.0]])
    b = np.array([0.0, 0.0, 1.0, 5.0])
    assert sets.remove_redundant_rows(A, b).tolist() == [0, 1, 3]
    assert sets.remove_redundant_rows(np.zeros((0, 3)), np.zeros(0)).size == 0


def test_remove_redundant_rows_errors():
    with pytest.raises(ValueError, match="empty"):
        sets.remove_redundant_rows([[1.0], [-1.0]], [-1.0, -1.0])
    with pytest.raises(ValueError, match="zero"):
        sets.remove_redundant_rows([[0.0, 0.0], [1.0, 0.0]], [-1.0, 1.0])
    with pytest.raises(ValueError, match="shape"):
        sets.remove_redundant_rows(np.eye(2), np.ones(3))
    with pytest.raises(ValueError, match="2-D"):
        sets.remove_redundant_rows(np.ones(3), np.ones(3))


# ----------------------------------------------------------------------------------------
# limit projector and (g) errors
# ----------------------------------------------------------------------------------------


def test_limit_projector_equals_matrix_power_limit():
    for Psi in (tracking_3d()[0], controller_like()[0]):
        Pi = sets.limit_projector(Psi)
        np.testing.assert_allclose(Pi, np.linalg.matrix_power(Psi, 4000), atol=1e-9)
        np.testing.assert_allclose(Pi @ Pi, Pi, atol=1e-10)
    np.testing.assert_allclose(sets.limit_projector(stable_2d()[0]), 0.0)


def test_mas_errors():
    Psi, G, f = stable_2d()
    with pytest.raises(ValueError, match="non-semisimple"):
        sets.maximal_admissible_set(np.array([[1.0, 1.0], [0.0, 1.0]]), G, f)
    with pytest.raises(ValueError, match="modulus"):
        sets.maximal_admissible_set(np.diag([1.1, 0.5]), G, f)
    with pytest.raises(ValueError, match="modulus"):
        sets.maximal_admissible_set(np.diag([-1.0, 0.5]), G, f)
    with pytest.raises(ValueError, match="modulus"):
        sets.maximal_admissible_set(_rotation(0.3), G, f)
    with pytest.raises(ValueError, match="square"):
        sets.maximal_admissible_set(np.ones((2, 3)), G, f)
    with pytest.raises(ValueError, match="columns"):
        sets.maximal_admissible_set(Psi, np.ones((3, 3)), np.ones(3))
    with pytest.raises(ValueError, match="shape"):
        sets.maximal_admissible_set(Psi, G, f[:-1])
    with pytest.raises(ValueError, match="f must be > 0"):
        sets.maximal_admissible_set(Psi, G, np.where(np.arange(6) == 2, 0.0, f))
    with pytest.raises(ValueError, match="eps"):
        sets.maximal_admissible_set(Psi, G, f, eps=1.0)
    with pytest.raises(ValueError, match="max_steps"):
        sets.maximal_admissible_set(Psi, G, f, max_steps=0)
    with pytest.raises(ValueError, match="finite"):
        sets.maximal_admissible_set(Psi, G, np.array([1.0, np.inf, 1, 1, 1, 1]))


# ----------------------------------------------------------------------------------------
# (a)-(c) the maximal admissible set
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("system", [stable_2d, tracking_3d, controller_like])
def test_mas_matches_reference_gilbert_tan_and_brute_force_stack(system):
    Psi, G, f = system()
    eps = 1e-2
    mas = sets.maximal_admissible_set(Psi, G, f, eps=eps)
    assert mas.converged
    A_ref, b_ref, det_ref = reference_gilbert_tan(Psi, G, f, eps)
    assert mas.determinedness == det_ref
    assert_same_set(mas.F, mas.t, A_ref, b_ref)
    A_st, b_st = stack(Psi, G, f, mas.determinedness + 40, eps)
    kept = sets.remove_redundant_rows(A_st, b_st)
    assert mas.n_rows == len(kept)  # both minimal descriptions of one polytope
    assert_same_support(mas.F, mas.t, A_st, b_st, np.random.default_rng(0))
    # provenance: each row is G[row] Psi^step (or G[row] Pi for step -1) with rhs f[row]
    Pi = sets.limit_projector(Psi)
    for a, rhs, step, row in zip(mas.F, mas.t, mas.step, mas.row):
        expect = G[row] @ (Pi if step < 0 else np.linalg.matrix_power(Psi, step))
        np.testing.assert_allclose(a, expect, atol=1e-12)
        assert rhs == pytest.approx((1 - eps) * f[row] if step < 0 else f[row])
    assert mas.n_rows_before_removal >= mas.n_rows and mas.n_lps > 0 and mas.eps == eps
    assert np.all(np.diff(np.where(mas.step < 0, np.iinfo(int).max, mas.step)) >= 0)


def test_mas_invariance_by_simulation_stable():
    Psi, G, f = stable_2d()
    mas = sets.maximal_admissible_set(Psi, G, f)
    assert mas.converged and not np.any(mas.step < 0)  # Schur stable: no steady-state rows
    rng = np.random.default_rng(3)
    inside = hit_and_run(mas.F, mas.t, 300, rng)
    assert np.all(mas.contains(inside))
    traj = trajectories(Psi, inside)
    assert np.all(satisfied_along(traj, G, f))  # admissible for 500 steps
    assert np.all(satisfied_along(traj, mas.F, mas.t))  # and never leaves the set
    # points outside the set violate a constraint at some step
    box = rng.uniform(-1.5, 1.5, (2000, 2))
    outside = box[~mas.contains(box, tol=1e-6)]
    assert outside.shape[0] > 100
    assert not np.any(simulate_admissible(Psi, G, f, outside))


@pytest.mark.parametrize("system", [tracking_3d, controller_like])
def test_mas_marginally_stable_terminates_and_is_invariant(system):
    Psi, G, f = system()
    mas = sets.maximal_admissible_set(Psi, G, f)  # default eps
    assert mas.converged and mas.eps == sets.DEFAULT_EPS
    assert np.any(mas.step == -1)  # epsilon-tightened steady-state rows are present
    rng = np.random.default_rng(4)
    inside = hit_and_run(mas.F, mas.t, 300, rng)
    assert np.all(mas.contains(inside))
    traj = trajectories(Psi, inside)
    assert np.all(satisfied_along(traj, G, f))
    assert np.all(satisfied_along(traj, mas.F, mas.t))
    # a step budget below the determinedness index: an error says so, unless asked for
    with pytest.raises(sets.MASNotConverged, match="did not converge"):
        sets.maximal_admissible_set(Psi, G, f, eps=0.0, max_steps=5, remove_redundant=False)
    plain = sets.maximal_admissible_set(Psi, G, f, eps=0.0, max_steps=5, remove_redundant=False,
                                        accept_outer=True)
    assert not plain.converged and plain.determinedness == 5


def test_mas_not_converged_is_an_error_unless_accepted():
    Psi, G, f = stable_2d()  # determinedness 4: a budget of 2 steps cannot reach it
    with pytest.raises(sets.MASNotConverged, match="max_steps=2") as info:
        sets.maximal_admissible_set(Psi, G, f, max_steps=2)
    assert isinstance(info.value, RuntimeError) and info.value.max_steps == 2
    assert info.value.n_rows > G.shape[0]
    again = pickle.loads(pickle.dumps(info.value))  # crosses process boundaries (sweeps)
    assert str(again) == str(info.value) and again.n_rows == info.value.n_rows
    outer = sets.maximal_admissible_set(Psi, G, f, max_steps=2, accept_outer=True)
    assert not outer.converged and outer.determinedness == 2
    mas = sets.maximal_admissible_set(Psi, G, f)
    # the truncated set is an outer approximation: it contains the MAS and more
    inside = hit_and_run(mas.F, mas.t, 300, np.random.default_rng(8))
    assert np.all(outer.contains(inside))
    box = np.random.default_rng(9).uniform(-1.5, 1.5, (4000, 2))
    assert np.sum(outer.contains(box)) > np.sum(mas.contains(box))
    # accept_outer changes nothing for a converging iteration
    same = sets.maximal_admissible_set(Psi, G, f, accept_outer=True)
    assert same.converged and np.array_equal(same.F, mas.F) and np.array_equal(same.t, mas.t)


def test_mas_polytope_is_the_set():
    Psi, G, f = tracking_3d()
    mas = sets.maximal_admissible_set(Psi, G, f)
    poly = mas.polytope
    assert isinstance(poly, sets.Polytope) and poly.dim == mas.F.shape[1]
    np.testing.assert_array_equal(poly.A, mas.F)
    np.testing.assert_array_equal(poly.b, mas.t)
    assert not poly.A.flags.writeable and not poly.b.flags.writeable
    Z = np.random.default_rng(10).uniform(-1.5, 1.5, (2000, 3))
    norms = np.linalg.norm(mas.F, axis=1)
    expect = np.all(Z @ mas.F.T <= mas.t + 1e-9 * norms, axis=1)
    np.testing.assert_array_equal(poly.contains(Z), expect)
    np.testing.assert_array_equal(mas.contains(Z), expect)
    assert 0 < expect.sum() < expect.size


def test_mas_without_removal_describes_the_same_set():
    Psi, G, f = controller_like(n_c=3, n_r=2, seed=1)
    full = sets.maximal_admissible_set(Psi, G, f, remove_redundant=False)
    minimal = sets.maximal_admissible_set(Psi, G, f)
    assert full.n_rows == full.n_rows_before_removal == minimal.n_rows_before_removal
    assert minimal.n_rows <= full.n_rows
    assert_same_support(full.F, full.t, minimal.F, minimal.t, np.random.default_rng(5))
    assert minimal.determinedness == full.determinedness


def test_mas_progress_bar_runs(capsys):
    Psi, G, f = stable_2d()
    mas = sets.maximal_admissible_set(Psi, G, f, progress=True)
    assert mas.converged


# ----------------------------------------------------------------------------------------
# (e) sections
# ----------------------------------------------------------------------------------------


def projected_hull(A, b):
    """Vertices of the polytope A z <= b (interior point 0), projected on (z0, z1), hull."""
    hs = HalfspaceIntersection(np.hstack([A, -b[:, None]]), np.zeros(A.shape[1]))
    P = hs.intersections[:, :2]
    hull = ConvexHull(P)
    return P[hull.vertices], hull.volume


def hausdorff(P, Q):
    d = np.linalg.norm(P[:, None, :] - Q[None, :, :], axis=2)
    return max(d.min(axis=1).max(), d.min(axis=0).max())


def polygon_range_at(vertices, x):
    """min and max of y on the vertical line through x, for a convex polygon."""
    ys = []
    V = np.vstack([vertices, vertices[:1]])
    for p, q in zip(V[:-1], V[1:]):
        if (p[0] - x) * (q[0] - x) <= 0 and p[0] != q[0]:
            s = (x - p[0]) / (q[0] - p[0])
            ys.append(p[1] + s * (q[1] - p[1]))
    return min(ys), max(ys)


@pytest.mark.parametrize("dim,seed", [(3, 0), (4, 1), (5, 2)])
def test_section_polygon_matches_vertex_enumeration_and_grid(dim, seed):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((25, dim))
    b = 1.0 + rng.random(25)
    sec = sets.section_polygon(A, b, tol=1e-9)
    assert sec.converged and sec.bounded and not sec.empty and sec.max_gap <= 1e-9
    ref, ref_area = projected_hull(A, b)
    assert len(sec.vertices) == len(ref)
    assert hausdorff(sec.vertices, ref) < 1e-7
    assert sec.area == pytest.approx(ref_area, rel=1e-7)
    assert sec.area == pytest.approx(sets.polygon_area(sec.vertices))
    assert sec.n_lps <= 2 * len(sec.vertices) + 6
    # counter-clockwise: positive signed area
    x, y = sec.vertices[:, 0], sec.vertices[:, 1]
    assert np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)) > 0
    xs = np.linspace(sec.vertices[:, 0].min(), sec.vertices[:, 0].max(), 23)[1:-1]
    grid = sets.grid_section(A, b, xs)
    assert grid.feasible.all() and grid.n_lps == 2 * xs.size
    for x0, lo, hi in zip(xs, grid.lo, grid.hi):
        p_lo, p_hi = polygon_range_at(sec.vertices, x0)
        assert lo == pytest.approx(p_lo, abs=1e-7) and hi == pytest.approx(p_hi, abs=1e-7)
    outside = sets.grid_section(A, b, [sec.vertices[:, 0].max() + 0.1])
    assert not outside.feasible[0] and np.isnan(outside.lo[0]) and np.isnan(outside.hi[0])


def test_section_polygon_tolerance_controls_accuracy():
    # a disc-like section (many facets): a coarse tol gives fewer LPs and a smaller polygon
    angles = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    A = np.column_stack([np.cos(angles), np.sin(angles), 0.1 * np.sin(3 * angles)])
    A = np.vstack([A, [0, 0, 1.0], [0, 0, -1.0]])
    b = np.ones(A.shape[0])
    fine = sets.section_polygon(A, b, tol=1e-9)
    coarse = sets.section_polygon(A, b, tol=1e-3)
    assert fine.converged and coarse.converged and coarse.n_lps < fine.n_lps
    assert coarse.max_gap <= 1e-3 and coarse.area <= fine.area + 1e-12
    perimeter = np.sum(np.linalg.norm(np.roll(fine.vertices, -1, 0) - fine.vertices, axis=1))
    assert fine.area - coarse.area <= perimeter * 1e-3
    limited = sets.section_polygon(A, b, tol=1e-12, max_lps=20)
    assert not limited.converged and limited.n_lps <= 20 and limited.max_gap == math.inf


def test_section_polygon_unbounded_empty_and_degenerate():
    A = np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    b = np.array([1.0, 1.0, 1.0, 0.0])  # p1 <= 1 - z, z >= 0: unbounded towards p1 -> -inf
    with pytest.raises(ValueError, match="unbounded"):
        sets.section_polygon(A, b)
    clipped = sets.section_polygon(A, b, box=((-2.0, 3.0), (-5.0, 5.0)))
    assert not clipped.bounded and clipped.area == pytest.approx(3.0 * 2.0)
    np.testing.assert_allclose([clipped.vertices.min(0), clipped.vertices.max(0)], [[-2.0, -1.0], [1.0, 1.0]])
    empty = sets.section_polygon(np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([-1.0, -1.0]))
    assert empty.empty and empty.vertices.shape == (0, 2) and empty.area == 0.0
    # a segment: p2 = 0 exactly
    box_rows = np.array([[1.0, 0], [-1, 0], [0, 1], [0, -1]])
    seg = sets.section_polygon(box_rows, np.array([1.0, 1, 0, 0]))
    assert seg.area == 0.0 and len(seg.vertices) == 2
    with pytest.raises(ValueError, match="box"):
        sets.section_polygon(A, b, box=((1.0, 0.0), (0.0, 1.0)))
    with pytest.raises(ValueError, match="columns"):
        sets.section_polygon(np.ones((3, 1)), np.ones(3))
    with pytest.raises(ValueError, match="tol"):
        sets.section_polygon(A, b, tol=0.0, box=((0, 1), (0, 1)))


def test_polygon_helpers():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    assert sets.polygon_area(square) == pytest.approx(1.0)
    assert sets.polygon_area(square[::-1]) == pytest.approx(1.0)
    assert sets.polygon_area(square[:2]) == 0.0
    with pytest.raises(ValueError, match="shape"):
        sets.polygon_area(np.ones((3, 3)))


def test_section_of_axis_parallel_box_keeps_every_corner():
    # Regression: a hand-written hull dropped true corners on axis-parallel faces.
    # Projection of {|p1| <= 1, |p2| <= 0.3, |z| <= 1, p1 + z <= 1.5} onto (p1, p2): an exact
    # box (the coupling row never binds: z >= -1 leaves p1 <= 2.5).
    A = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1], [1, 0, 1]], float)
    b = np.array([1, 1, 0.3, 0.3, 1, 1, 1.5])
    sec = sets.section_polygon(A, b, tol=1e-9)
    assert sec.converged and sec.bounded and not sec.empty
    assert sec.area == pytest.approx(2 * 0.6, abs=1e-9)
    corners = np.array([[1, 0.3], [-1, 0.3], [-1, -0.3], [1, -0.3]])
    assert all(np.min(np.linalg.norm(sec.vertices - c, axis=1)) < 1e-8 for c in corners)
