"""Tests for cmdlib.qp: backends agree with each other and with an exact KKT solve.

The reference for every comparison is independent of the solvers' internals: the
equality-constrained KKT system on the active set, solved by numpy, with primal
feasibility, dual feasibility and complementarity checked explicitly.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cmdlib.qp import BACKENDS, STATUSES, make_qp_solver
from cmdlib.qp.clarabel import _CLARABEL_STATUSES, _CVXPY_STATUSES
from cmdlib.qp.daqp import _DAQP_EXITFLAGS

N_SLACK = 6


# --------------------------------------------------------------------------
# Problem generators (seeded) and the KKT reference
# --------------------------------------------------------------------------


def random_qp(seed, n, m):
    """Well-conditioned strictly convex QP with an (a, -a) row pair at the end.

    Returns H (n, n), A (m, n) and a function b(rng) drawing feasible right-hand
    sides for which the unconstrained minimiser w = 0 is infeasible.
    """
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((n, n))
    H = M @ M.T / n + 0.5 * np.eye(n)
    A = rng.standard_normal((m, n))
    A[-1] = -A[-2]                      # rows -2, -1: a w <= b1, -a w <= b2

    def draw_b(rng_b, scale=1.0):
        w0 = scale * rng_b.standard_normal(n)
        return A @ w0 + rng_b.uniform(0.0, 1.0, m)

    return H, A, draw_b


def mpc_like_qp(seed, n, m, n_s=N_SLACK):
    """QP shaped like (36)-(38): dense block, slack weights 1e-5..1e5, soft rows.

    w = [c (n - n_s); s (n_s)]; rows: pairs +-g c <= b (hard, like the torque
    limits), soft rows g c - s_j <= b, and s >= 0.  Returns H, A, draw_b(theta)
    giving a slowly varying feasible b along theta (an MPC-like run).
    """
    rng = np.random.default_rng(seed)
    n_d = n - n_s
    Q, _ = np.linalg.qr(rng.standard_normal((n_d, n_d)))
    S_c = (Q * 10.0 ** rng.uniform(-1, 2, n_d)) @ Q.T
    H = np.zeros((n, n))
    H[:n_d, :n_d] = 0.5 * (S_c + S_c.T)
    H[n_d:, n_d:] = np.diag(np.logspace(-5, 5, n_s))
    m_hard = ((m - n_s) // 2) // 2 * 2
    m_soft = m - n_s - m_hard
    G = rng.standard_normal((m_hard // 2, n_d))
    A_hard = np.zeros((m_hard, n))
    A_hard[0::2, :n_d] = G
    A_hard[1::2, :n_d] = -G
    A_soft = np.zeros((m_soft, n))
    A_soft[:, :n_d] = rng.standard_normal((m_soft, n_d))
    A_soft[np.arange(m_soft), n_d + np.arange(m_soft) % n_s] = -1.0
    A_slack = np.hstack([np.zeros((n_s, n_d)), -np.eye(n_s)])
    A = np.vstack([A_hard, A_soft, A_slack])
    D = rng.standard_normal((2, n_d)) * 0.8 / np.sqrt(n_d)
    E = rng.standard_normal((2, m_soft))
    tau = np.repeat(0.25 + 0.5 * rng.uniform(size=m_hard // 2), 2)

    def draw_b(theta, offset=0.0):
        w0 = np.cos(theta) * D[0] + np.sin(theta) * D[1]
        b_hard = A_hard[:, :n_d] @ w0 + tau
        b_soft = 0.5 + 0.5 * (np.cos(theta) * E[0] + np.sin(theta) * E[1]) + offset
        return np.concatenate([b_hard, b_soft, np.zeros(n_s)])

    return H, A, draw_b, n_d


def kkt_reference(H, A, b, active, tol=1e-9):
    """Exact minimiser of w'Hw s.t. A w <= b, given a candidate active set.

    Solves [2H A_S'; A_S 0] [w; lam] = [0; b_S] and asserts primal feasibility,
    dual feasibility (lam >= 0) and complementarity (lam = 0 off S, A_S w = b_S),
    which together with stationarity (by construction) certify optimality.
    """
    n = H.shape[0]
    S = np.flatnonzero(active)
    K = np.block([[2.0 * H, A[S].T], [A[S], np.zeros((S.size, S.size))]])
    rhs = np.concatenate([np.zeros(n), b[S]])
    sol = np.linalg.lstsq(K, rhs, rcond=None)[0]
    w, lam_S = sol[:n], sol[n:]
    scale = 1.0 + np.abs(b).max()
    assert np.abs(K @ sol - rhs).max() <= 1e-9 * scale, "KKT system not solved"
    assert (A @ w - b).max() <= tol * scale, "reference not primal feasible"
    assert lam_S.min(initial=0.0) >= -tol * (1.0 + np.abs(lam_S).max(initial=0.0)), \
        "active set not dual feasible"
    assert np.abs(A[S] @ w - b[S]).max(initial=0.0) <= tol * scale
    return w, float(w @ H @ w)


def reference_for(H, A, b):
    """KKT reference on the active set proposed by a raw ``daqp.solve`` call.

    DAQP only *proposes* the active set; the certificate is the independent
    check in :func:`kkt_reference`.
    """
    import daqp

    _, _, flag, info = daqp.solve(2.0 * H, np.zeros(H.shape[0]), np.ascontiguousarray(A),
                                  np.array(b, dtype=float), primal_tol=1e-10, eps_prox=0.0)
    assert flag == 1
    return kkt_reference(H, A, b, info["lam"] > 0)


def rel_err(x, y):
    return float(np.abs(x - y).max() / max(1.0, np.abs(y).max()))


# --------------------------------------------------------------------------
# Agreement
# --------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_all_backends_agree_with_kkt_reference(seed):
    H, A, draw_b = random_qp(seed, n=12, m=30)
    solvers = {name: make_qp_solver(H, A, backend=name) for name in BACKENDS}
    rng = np.random.default_rng(100 + seed)
    n_active = []
    for _ in range(4):
        b = draw_b(rng)
        w_ref, J_ref = reference_for(H, A, b)
        n_active.append(int(np.sum(np.abs(A @ w_ref - b) < 1e-9)))
        for name, solver in solvers.items():
            sol = solver.solve(b)
            assert sol.success and sol.status == "optimal", (name, sol)
            assert sol.backend == name
            assert rel_err(sol.w, w_ref) <= 1e-6, name
            assert abs(sol.objective - J_ref) <= 1e-6 * max(1.0, J_ref), name
            assert abs(sol.objective - sol.w @ H @ sol.w) <= 1e-6 * max(1.0, J_ref), name
            assert sol.iterations >= 1 and sol.solve_time_s > 0.0
    assert max(n_active) >= 2, "the test problems should have active constraints"


def test_ill_conditioned_mpc_like_problem():
    """Slack weights 1e-5..1e5: DAQP is exact; clarabel agrees where w is weighted."""
    H, A, draw_b, n_d = mpc_like_qp(3, n=30, m=80)
    daqp_warm = make_qp_solver(H, A, backend="daqp")
    daqp_cold = make_qp_solver(H, A, backend="daqp-cold")
    clar = make_qp_solver(H, A, backend="clarabel")
    for theta in np.linspace(0.0, 2.0 * np.pi, 7):
        b = draw_b(theta)
        w_ref, J_ref = reference_for(H, A, b)
        for sol in (daqp_warm.solve(b), daqp_cold.solve(b)):
            assert sol.success and not sol.fallback, sol
            assert rel_err(sol.w, w_ref) <= 1e-9
            assert abs(sol.objective - J_ref) <= 1e-9 * max(1.0, J_ref)
        sol = clar.solve(b)
        assert sol.success, sol
        # An interior-point method resolves a direction of weight 1e-5 only to
        # ~tol/weight; the weighted part of w and the objective agree to 1e-6.
        assert rel_err(sol.w[:n_d], w_ref[:n_d]) <= 1e-6
        assert abs(sol.objective - J_ref) <= 1e-6 * max(1.0, J_ref)


def test_degenerate_rows_duplicated_and_scaled():
    """Duplicated and positively scaled copies of rows (degenerate active sets)."""
    H, A0, draw_b = random_qp(7, n=10, m=20)
    A = np.vstack([A0, A0[:5], 3.0 * A0[5:8]])
    rng = np.random.default_rng(5)
    warm = make_qp_solver(H, A, backend="daqp")
    cold = make_qp_solver(H, A, backend="daqp-cold")
    clar = make_qp_solver(H, A, backend="clarabel")
    for _ in range(5):
        b0 = draw_b(rng)
        b = np.concatenate([b0, b0[:5], 3.0 * b0[5:8]])
        w_ref, J_ref = reference_for(H, A0, b0)
        for solver in (warm, cold, clar):
            sol = solver.solve(b)
            assert sol.success, (solver.backend, sol)
            assert rel_err(sol.w, w_ref) <= 1e-6, solver.backend
            assert abs(sol.objective - J_ref) <= 1e-6 * max(1.0, J_ref)


def test_linear_term_f():
    H, A, draw_b = random_qp(11, n=8, m=20)
    rng = np.random.default_rng(0)
    b = draw_b(rng)
    f = rng.standard_normal(8)
    # Reference: with f, min w'Hw + f'w = min (w - w_c)'H(w - w_c) + const,
    # w_c = -H^-1 f / 2; shift the variable: v = w - w_c, A v <= b - A w_c.
    w_c = -0.5 * np.linalg.solve(H, f)
    v_ref, _ = reference_for(H, A, b - A @ w_c)
    w_ref = v_ref + w_c
    J_ref = w_ref @ H @ w_ref + f @ w_ref
    for name in BACKENDS:
        solver = make_qp_solver(H, A, backend=name)
        plain = solver.solve(b)
        sol = solver.solve(b, f=f)
        assert sol.success, (name, sol)
        assert rel_err(sol.w, w_ref) <= 1e-6, name
        assert abs(sol.objective - J_ref) <= 1e-6 * max(1.0, abs(J_ref)), name
        again = solver.solve(b)          # f omitted again: back to f = 0
        assert again.success and rel_err(again.w, plain.w) <= 1e-6, name
        assert abs(again.objective - plain.objective) <= 1e-6 * max(1.0, plain.objective)


# --------------------------------------------------------------------------
# Warm start over an MPC-like run
# --------------------------------------------------------------------------


def test_warm_start_sequence_matches_cold():
    """Slowly varying b, passing through the unconstrained region and back."""
    H, A, draw_b, _ = mpc_like_qp(0, n=40, m=110)
    warm = make_qp_solver(H, A, backend="daqp")
    cold = make_qp_solver(H, A, backend="daqp-cold")
    thetas = np.linspace(0.0, 4.0 * np.pi, 160)
    # Offsets: mostly constrained, a stretch where every b_i >= 0 with margin
    # (w = 0 optimal, DAQP's unconstrained shortcut) and back.
    offsets = np.where((thetas > 5.0) & (thetas < 6.0), 50.0, 0.0)
    warm_iters, cold_iters, unconstrained = [], [], 0
    for theta, off in zip(thetas, offsets):
        b = draw_b(theta, off)
        if off:
            b[: A.shape[0] - N_SLACK] = np.abs(b[: A.shape[0] - N_SLACK]) + 1.0
        sw, sc = warm.solve(b), cold.solve(b)
        assert sw.success and sc.success, (sw, sc)
        assert sw.fallback == "", sw.fallback      # no false alarm of the guard
        assert rel_err(sw.w, sc.w) <= 1e-9
        assert abs(sw.objective - sc.objective) <= 1e-9 * max(1.0, sc.objective)
        unconstrained += bool(np.all(sw.w == 0.0))
        warm_iters.append(sw.iterations)
        cold_iters.append(sc.iterations)
    assert unconstrained >= 3
    assert np.mean(warm_iters) < 0.5 * np.mean(cold_iters)


def test_reset_forgets_warm_start():
    H, A, draw_b, _ = mpc_like_qp(1, n=30, m=80)
    warm = make_qp_solver(H, A, backend="daqp")
    cold = make_qp_solver(H, A, backend="daqp-cold")
    warm.solve(draw_b(0.0))
    b = draw_b(0.05)
    assert warm.solve(b).iterations < cold.solve(b).iterations
    warm.reset()
    sw, sc = warm.solve(b), cold.solve(b)
    assert sw.iterations == sc.iterations
    assert rel_err(sw.w, sc.w) <= 1e-12
    for name in ("daqp-cold", "clarabel"):
        make_qp_solver(H, A, backend=name).reset()   # no-op, must exist


# --------------------------------------------------------------------------
# Infeasibility and failures
# --------------------------------------------------------------------------


def test_infeasible_b_reported_on_every_backend():
    H, A, draw_b = random_qp(4, n=10, m=25)
    rng = np.random.default_rng(1)
    b_ok = draw_b(rng)
    b_bad = b_ok.copy()
    b_bad[-2], b_bad[-1] = 0.0, -1.0          # a w <= 0 and a w >= 1
    for name in BACKENDS:
        solver = make_qp_solver(H, A, backend=name)
        first = solver.solve(b_ok)
        sol = solver.solve(b_bad)
        assert not sol.success, (name, sol)
        assert sol.status == "infeasible", (name, sol.status, sol.raw_status)
        assert np.isnan(sol.w).all() and np.isnan(sol.objective)
        assert sol.raw_status
        after = solver.solve(b_ok)               # recovers on the next step
        assert after.success and rel_err(after.w, first.w) <= 1e-6, name


def test_zero_rows_of_A_checked_directly():
    H, A0, draw_b = random_qp(5, n=8, m=20)
    A = np.vstack([A0[:10], np.zeros((2, 8)), A0[10:]])
    rng = np.random.default_rng(2)
    b0 = draw_b(rng)
    w_ref, _ = reference_for(H, A0, b0)
    for name in BACKENDS:
        solver = make_qp_solver(H, A, backend=name)
        b = np.concatenate([b0[:10], [0.0, 3.0], b0[10:]])
        sol = solver.solve(b)
        assert sol.success and rel_err(sol.w, w_ref) <= 1e-6, name
        b[11] = -0.5
        sol = solver.solve(b)
        assert not sol.success and sol.status == "infeasible", name
        assert "row 11" in sol.raw_status


def test_invalid_inputs_raise():
    H, A, draw_b = random_qp(6, n=6, m=12)
    with pytest.raises(ValueError, match="daqp, daqp-cold, clarabel, cvxpy-clarabel"):
        make_qp_solver(H, A, backend="qpoases")
    with pytest.raises(ValueError, match="valid options: .*primal_tol"):
        make_qp_solver(H, A, backend="daqp", tol_feas=1e-9)
    with pytest.raises(ValueError, match="valid options: .*tol_feas"):
        make_qp_solver(H, A, backend="clarabel", primal_tol=1e-9)
    with pytest.raises(ValueError, match="primal_tol"):
        make_qp_solver(H, A, backend="daqp", primal_tol=-1.0)
    with pytest.raises(ValueError, match="iter_limit"):
        make_qp_solver(H, A, backend="daqp-cold", iter_limit=0)
    with pytest.raises(ValueError, match="max_iter"):
        make_qp_solver(H, A, backend="clarabel", max_iter=0)
    with pytest.raises(ValueError, match="positive definite"):
        make_qp_solver(H - 10.0 * np.eye(6), A, backend="daqp")
    asym = H.copy()
    asym[0, 1] += 1e-3
    with pytest.raises(ValueError, match="symmetric"):
        make_qp_solver(asym, A, backend="daqp")
    with pytest.raises(ValueError, match=r"A must have shape \(m, 6\)"):
        make_qp_solver(H, A[:, :5], backend="daqp")
    with pytest.raises(ValueError, match="no row"):
        make_qp_solver(H, np.zeros((3, 6)), backend="daqp")
    b = draw_b(np.random.default_rng(0))
    for name in ("daqp", "daqp-cold", "clarabel"):
        solver = make_qp_solver(H, A, backend=name)
        with pytest.raises(ValueError, match=r"b must have shape \(12,\)"):
            solver.solve(b[:5])
        with pytest.raises(ValueError, match=r"b must have shape"):
            solver.solve(b[None, :])
        for bad in (np.nan, np.inf, -np.inf):
            b_bad = b.copy()
            b_bad[3] = bad
            with pytest.raises(ValueError, match=r"finite.*\[3\]"):
                solver.solve(b_bad)
        with pytest.raises(ValueError, match=r"f must have shape"):
            solver.solve(b, f=np.zeros(5))
        assert solver.solve(b).success          # still usable afterwards


# --------------------------------------------------------------------------
# The stale-update guard of the warm DAQP backend
# --------------------------------------------------------------------------


class _StaleModel:
    """Stands in for daqp.Model after an update that was silently ignored:

    update() reports success (0, as the real one does for an array of the
    wrong length) and solve() returns the optimal solution of the *old* b
    with exit flag 1."""

    def __init__(self, H, A, b_old):
        import daqp

        self.result = daqp.solve(2.0 * H, np.zeros(H.shape[0]), np.ascontiguousarray(A),
                                 np.array(b_old, dtype=float), eps_prox=0.0)
        assert self.result[2] == 1
        self.calls = 0

    def update(self, **kwargs):
        self.calls += 1
        return 0

    def solve(self):
        x, fval, flag, info = self.result
        return x.copy(), fval, flag, dict(info, lam=info["lam"].copy())


class _FailingModel:
    """Forwards to a real daqp.Model but overrides update's return / the exit flag."""

    def __init__(self, model, update_return=0, exitflag=None):
        self.model = model
        self.update_return = update_return
        self.exitflag = exitflag

    def update(self, **kwargs):
        flag = self.model.update(**kwargs)
        return self.update_return if self.update_return else flag

    def solve(self):
        x, fval, flag, info = self.model.solve()
        return x, fval, (flag if self.exitflag is None else self.exitflag), info


def _guard_setup():
    H, A, draw_b, _ = mpc_like_qp(2, n=30, m=80)
    warm = make_qp_solver(H, A, backend="daqp")
    cold = make_qp_solver(H, A, backend="daqp-cold")
    first = warm.solve(draw_b(0.0))
    assert first.success and first.fallback == ""
    return H, A, warm, cold, draw_b


def test_guard_catches_silently_ignored_update(monkeypatch):
    H, A, warm, cold, draw_b = _guard_setup()
    fake = _StaleModel(H, A, draw_b(0.0))
    monkeypatch.setattr(warm, "_model", fake)
    b = draw_b(0.6)
    sol = warm.solve(b)
    assert fake.calls == 1
    assert sol.success, sol
    assert "verification" in sol.fallback and "violated" in sol.fallback, sol.fallback
    assert "cold" in sol.fallback
    ref = cold.solve(b)
    assert rel_err(sol.w, ref.w) <= 1e-9
    assert warm._model is not fake            # the workspace was rebuilt
    nxt = warm.solve(draw_b(0.65))
    assert nxt.success and nxt.fallback == ""


def test_guard_catches_stale_active_bounds(monkeypatch):
    """A stale solution that is still feasible is caught by the duality gap."""
    H, A, warm, cold, draw_b = _guard_setup()
    b_old = draw_b(0.0)
    monkeypatch.setattr(warm, "_model", _StaleModel(H, A, b_old))
    # Loosen every row slightly: the old w stays feasible but is no longer
    # optimal, because the active bounds moved.
    b_new = b_old + 1e-3
    sol = warm.solve(b_new)
    assert sol.success and "duality gap" in sol.fallback, sol.fallback
    ref = cold.solve(b_new)
    assert rel_err(sol.w, ref.w) <= 1e-9
    x_old = _StaleModel(H, A, b_old).result[0]
    assert ref.objective < x_old @ H @ x_old - 1e-6      # the stale w is suboptimal


def test_guard_verify_off_trusts_daqp(monkeypatch):
    """With verify=False a stale result is returned as a success: the guard matters."""
    H, A, draw_b, _ = mpc_like_qp(2, n=30, m=80)
    warm = make_qp_solver(H, A, backend="daqp", verify=False)
    warm.solve(draw_b(0.0))
    monkeypatch.setattr(warm, "_model", _StaleModel(H, A, draw_b(0.0)))
    b = draw_b(0.6)
    stale = warm.solve(b)
    ref = make_qp_solver(H, A, backend="daqp-cold").solve(b)
    assert stale.success and rel_err(stale.w, ref.w) > 1e-3


@pytest.mark.parametrize("update_return, exitflag, text", [
    (-1, None, "update returned -1"),
    (0, -2, "exitflag -2"),
    (0, -4, "exitflag -4"),
])
def test_guard_failed_update_or_warm_solve(monkeypatch, update_return, exitflag, text):
    H, A, warm, cold, draw_b = _guard_setup()
    monkeypatch.setattr(warm, "_model", _FailingModel(warm._model, update_return, exitflag))
    b = draw_b(1.0)
    sol = warm.solve(b)
    assert sol.success and text in sol.fallback, sol.fallback
    assert rel_err(sol.w, cold.solve(b).w) <= 1e-9


def test_guard_recovers_from_real_daqp_corruption():
    """A bound below DAQP's -1e30 makes the real update fail (and corrupts the
    workspace for later steps); the backend reports failure and recovers."""
    H, A, warm, cold, draw_b = _guard_setup()
    b = draw_b(0.3)
    b[0] = -1e31
    sol = warm.solve(b)
    assert not sol.success and sol.status == "infeasible", sol
    assert "update returned -1" in sol.fallback
    assert np.isnan(sol.w).all()
    for theta in (0.35, 0.4, 0.45):
        b = draw_b(theta)
        sw, sc = warm.solve(b), cold.solve(b)
        assert sw.success and rel_err(sw.w, sc.w) <= 1e-9


# --------------------------------------------------------------------------
# API surface
# --------------------------------------------------------------------------


def test_solution_is_frozen_and_statuses_normalised():
    H, A, draw_b = random_qp(8, n=6, m=12)
    sol = make_qp_solver(H, A, backend="daqp").solve(draw_b(np.random.default_rng(0)))
    assert sol.status in STATUSES and sol.raw_status.startswith("DAQP exitflag 1")
    with pytest.raises(dataclasses.FrozenInstanceError):
        sol.status = "x"
    for mapping in (_DAQP_EXITFLAGS, _CLARABEL_STATUSES, _CVXPY_STATUSES):
        for value in mapping.values():
            status = value[1] if isinstance(value, tuple) else value
            assert status in STATUSES


def test_unknown_backend_or_option_is_one_value_error():
    H, A, _, _ = mpc_like_qp(4, n=20, m=50)
    with pytest.raises(ValueError, match="unknown QP backend 'nope'; valid backends: daqp"):
        make_qp_solver(H, A, backend="nope")
    with pytest.raises(ValueError, match="unknown option.*primal_tol.*clarabel"):
        make_qp_solver(H, A, backend="clarabel", primal_tol=1e-9)
