"""Tests of :mod:`cmdlib.controller` (Section III), each against an independent route.

The prediction model, the cost and the feedforward are checked against a direct
step-by-step recursion of the control law (13)-(16) that never uses Psi or S;
the MAS against its provenance rows and by closed-loop simulation; the online
controller against the unconstrained law, the other QP backends and an injected
solver failure.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest
import scipy.linalg

from cmdlib.closedloop import run_scenario
from cmdlib.controller import (
    INPUT_LIMIT_TOL,
    ControllerSettings,
    DualModeMPC,
    Limits,
    design_controller,
    fig5_settings,
    fig6_settings,
    paper_settings,
)
from cmdlib.model import OUTPUT_NAMES, OUTPUT_STATE_INDICES
from cmdlib.qp import QPSolution

N_X, N_U, N_Y = 8, 4, 3


@pytest.fixture(scope="module")
def design():
    """Default (paper) design; the MAS is cached on disk by cmdlib.cache."""
    return design_controller()


@pytest.fixture(scope="module")
def design_long_preview():
    """n_r > n_c: the c_hat row of Psi has the term (D_c L_r - L_r D_r) that (34) omits."""
    return design_controller(ControllerSettings(n_c=3, n_r=6))


@pytest.fixture(scope="module", params=["paper", "long-preview"])
def any_design(request, design, design_long_preview):
    return design if request.param == "paper" else design_long_preview


@pytest.fixture()
def mpc(design):
    return DualModeMPC(design, backend="daqp")


# --------------------------------------------------------------------------- helpers
def _recursion(d, x0, c_seq, c_inf, preview, n_steps):
    """Simulate the control law (13)-(16) on (A, B) step by step, without Psi or S.

    Parameters
    ----------
    c_seq : (n_c, 4) planned perturbations c_0 .. c_{n_c-1}; c_inf is used afterwards.
    preview : (n_r + 1, 3) references r_1 .. r_{n_r+1}; the last one is held.

    Returns
    -------
    Z : (n_steps + 1, n_z) hand-built autonomous states [x; c; c_inf; r] at k = 0..n_steps.
    u : (n_steps + 1, 4) inputs u_k;  x_next : (n_steps + 1, 8) states x_{k+1};
    cost : (n_steps + 1,) stage costs l_k of (21).
    """
    s = d.settings
    n_c, n_r = s.n_c, s.n_preview
    Q, R = s.Q_matrix, s.R_matrix
    feedthrough = d.K @ d.M_x + d.M_u
    x = np.array(x0, dtype=float)
    Zs, us, xs, costs = [], [], [], []
    for k in range(n_steps + 1):
        c_vec = [c_seq[k + i] if k + i < n_c else c_inf for i in range(n_c)]
        r_vec = [preview[min(k + i, n_r)] for i in range(n_r + 1)]
        parts = [x, *c_vec] + ([c_inf] if s.use_c_inf else []) + r_vec
        Zs.append(np.concatenate(parts))
        r_next = preview[min(k, n_r)]           # r_{k+1}: the law's target (13)+(16)
        u = -d.K @ x + feedthrough @ r_next + c_vec[0]
        x_next = d.A @ x + d.B @ u
        ex = x_next - d.M_x @ r_next
        eu = u - d.M_u @ r_next
        costs.append(ex @ Q @ ex + eu @ R @ eu)
        us.append(u)
        xs.append(x_next)
        x = x_next
    return np.array(Zs), np.array(us), np.array(xs), np.array(costs)


def _random_problem(d, rng, scale=1.0, c_inf=True):
    s = d.settings
    x0 = rng.normal(size=N_X) * scale
    c_seq = rng.normal(size=(s.n_c, N_U)) * 0.1 * scale
    c_inf_v = rng.normal(size=N_U) * 0.1 * scale if c_inf else np.zeros(N_U)
    preview = np.cumsum(rng.normal(size=(s.n_preview + 1, N_Y)), axis=0) * scale
    return x0, c_seq, c_inf_v, preview


def _to_hat(d, Z):
    """Zh = [x; c - L_r r; c_inf; r] computed from Z by hand."""
    lay = d.layout
    Zh = np.array(Z, dtype=float, copy=True)
    Zh[..., lay.c] = Z[..., lay.c] - Z[..., lay.r] @ d.L_r.T
    return Zh


# --------------------------------------------------------------------------- settings
def test_settings_defaults_and_normalisation():
    s = ControllerSettings()
    assert s.n_r is None and s.n_preview == s.n_c == 10 and s.Ts == 0.035
    np.testing.assert_array_equal(s.Q_matrix, np.diag([1, 1, 1, 0, 0, 0, 0, 0.01]))
    np.testing.assert_array_equal(s.R_matrix, 0.2 * np.eye(4))
    same = [ControllerSettings(R=(0.2, 0.2, 0.2, 0.2)),
            ControllerSettings(R=tuple(map(tuple, 0.2 * np.eye(4)))),
            ControllerSettings(R=0.2 * np.eye(4))]
    for other in same:
        assert other == s and hash(other) == hash(s)
    assert {s: 1}[paper_settings()] == 1
    assert isinstance(s.R, tuple) and isinstance(s.R[0], tuple)
    assert dataclasses.replace(s, n_c=28).n_preview == 28           # n_r = None follows n_c
    assert ControllerSettings(n_c=28, n_r=5).n_preview == 5
    f5, f6 = fig5_settings(4), fig6_settings(4)
    np.testing.assert_array_equal(f5.Q_matrix, np.diag([1, 1, 1, 0, 0, 0, 0, 0]))
    np.testing.assert_array_equal(f5.R_matrix, 0.1 * np.eye(4))
    np.testing.assert_array_equal(f6.Q_matrix, np.diag([1, 1, 1, 0, 0, 0, 0, 0.01]))
    np.testing.assert_array_equal(f6.R_matrix, 0.2 * np.eye(4))
    assert fig5_settings(1).n_i == (1, 1, 1, 1) and f5.n_c == 4
    assert Limits() == Limits(0.1, 0.3, 1.0, 1.0, 4.0)


@pytest.mark.parametrize("kwargs, field", [
    ({"n_c": 0}, "n_c"),
    ({"n_c": 2.5}, "n_c"),
    ({"n_r": -1}, "n_r"),
    ({"Ts": 0.0}, "Ts"),
    ({"Q": (1, 1, 1, -1e-3, 0, 0, 0, 0)}, "Q"),
    ({"Q": (1, 1, 1)}, "Q"),
    ({"R": 0.0}, "R"),
    ({"R": (0.2, 0.2, 0.2, -0.1)}, "R"),
    ({"R": (0.2, 0.2, 0.2)}, "R"),
    ({"R": ((1, 2, 0, 0), (0, 1, 0, 0), (0, 0, 1, 0), (0, 0, 0, 1))}, "R"),
    ({"R": ((1, 2, 0, 0), (2, 1, 0, 0), (0, 0, 1, 0), (0, 0, 0, 1))}, "R"),
    ({"slack": "per-step"}, "slack"),
    ({"n_i": (3, 1, 3)}, "n_i"),
    ({"n_i": (11, 1, 3, 1)}, "n_i"),
    ({"n_i": (-1, 1, 3, 1)}, "n_i"),
    ({"slack_weights_initial": (1e4, 0.0, 1e-5, 1e-5)}, "slack_weights_initial"),
    ({"slack_weights_shared": (1e5, 1e5, 1e2)}, "slack_weights_shared"),
    ({"c_inf_weight": 0.0}, "c_inf_weight"),
    ({"mas_eps": 0.0}, "mas_eps"),
    ({"mas_tol": -1.0}, "mas_tol"),
])
def test_bad_settings_raise_naming_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        ControllerSettings(**kwargs)


@pytest.mark.parametrize("name", ["torque", "theta_p", "v_x", "v_y", "phi_dot"])
def test_bad_limit_raises_naming_field(name):
    with pytest.raises(ValueError, match=name):
        Limits(**{name: 0.0})
    with pytest.raises(ValueError, match=name):
        Limits(**{name: -1.0})


def test_design_rejects_unstabilisable_and_undetectable(design):
    with pytest.raises(ValueError, match="stabilisable"):
        design_controller(A=design.A, B=np.zeros((N_X, N_U)))
    # x position (an integrator) unseen by Q: not detectable
    with pytest.raises(ValueError, match="Q"):
        design_controller(ControllerSettings(Q=(0, 1, 1, 0, 0, 0, 0, 0.01)), A=design.A, B=design.B)
    with pytest.raises(ValueError, match="A, B"):
        design_controller(A=design.A)


# --------------------------------------------------------------------------- design: K, M, Psi
def test_gain_and_steady_state(design):
    d = design
    s = d.settings
    Q, R = s.Q_matrix, s.R_matrix
    X = scipy.linalg.solve_discrete_are(d.A, d.B, Q, R)
    K = np.linalg.solve(R + d.B.T @ X @ d.B, d.B.T @ X @ d.A)
    np.testing.assert_allclose(d.K, K, rtol=1e-7, atol=1e-9)
    assert max(abs(np.linalg.eigvals(d.Phi))) < 1
    # (14): C M_x = I, (A - I) M_x + B M_u = 0
    np.testing.assert_allclose(d.C @ d.M_x, np.eye(N_Y), atol=1e-12)
    np.testing.assert_allclose((d.A - np.eye(N_X)) @ d.M_x + d.B @ d.M_u, 0, atol=1e-12)
    assert np.linalg.matrix_rank(d.B) == 3


@pytest.mark.parametrize("block", ["x", "c", "c_inf", "r", "all"])
def test_psi_matches_recursion(any_design, block):
    """Every block of Psi0 and Psi against the recursion of (13)-(16), j up to 3 n_c."""
    d = any_design
    rng = np.random.default_rng(1)
    x0, c_seq, c_inf, preview = _random_problem(d, rng)
    zero = {"x": x0 * 0, "c": c_seq * 0, "c_inf": c_inf * 0, "r": preview * 0}
    if block != "all":
        parts = {"x": x0, "c": c_seq, "c_inf": c_inf, "r": preview}
        x0, c_seq, c_inf, preview = [parts[k] if k == block else zero[k] for k in ("x", "c", "c_inf", "r")]
    n_steps = 3 * max(d.settings.n_c, d.settings.n_preview)
    Zs, _, _, _ = _recursion(d, x0, c_seq, c_inf, preview, n_steps)
    Zhs = _to_hat(d, Zs)
    Z, Zh = Zs[0].copy(), Zhs[0].copy()
    scale = 1 + np.abs(Zs).max()
    for j in range(1, n_steps + 1):
        Z = d.Psi0 @ Z
        Zh = d.Psi @ Zh
        np.testing.assert_allclose(Z, Zs[j], rtol=0, atol=1e-11 * scale, err_msg=f"Psi0, j={j}")
        np.testing.assert_allclose(Zh, Zhs[j], rtol=0, atol=1e-10 * scale, err_msg=f"Psi, j={j}")
    # T_ff is the change of variables, Psi = T Psi0 T^-1
    np.testing.assert_allclose(d.T_ff @ Zs[0], Zhs[0], atol=1e-12 * scale)


def test_gamma_and_p_blocks(design):
    d = design
    lay = d.layout
    np.testing.assert_allclose(d.Psi[lay.x, lay.r], d.Gamma, atol=1e-12)
    np.testing.assert_allclose(d.Psi[lay.x, lay.c][:, :N_U], d.B, atol=1e-15)
    # the c_hat row's term (D_c L_r - L_r D_r), omitted by the printed (34), vanishes for
    # n_r <= n_c: the unconstrained optimum is time consistent
    assert np.abs(d.Psi[lay.c, lay.r]).max() < 1e-10 * (1 + np.abs(d.L_r).max())


def test_long_preview_keeps_the_term_omitted_by_34(design_long_preview):
    d = design_long_preview
    lay = d.layout
    D_c = np.eye(4 * d.n_c, k=4)
    D_r = np.eye(3 * (d.n_r + 1), k=3)
    D_r[-3:, -3:] = np.eye(3)
    term = D_c @ d.L_r - d.L_r @ D_r
    assert np.abs(term).max() > 1e-3
    np.testing.assert_allclose(d.Psi[lay.c, lay.r], term, atol=1e-12)


# --------------------------------------------------------------------------- cost
def test_cost_equals_truncated_sum(any_design):
    d = any_design
    rng = np.random.default_rng(2)
    lay = d.layout
    for _ in range(3):
        x0, c_seq, _, preview = _random_problem(d, rng, c_inf=False)
        Zs, _, _, costs = _recursion(d, x0, c_seq, np.zeros(N_U), preview, 2000)
        z = np.concatenate([Zs[0][lay.x], Zs[0][lay.c], Zs[0][lay.r]])
        J = z @ d.S @ z
        assert costs[-1] < 1e-25 * costs.sum()
        assert J == pytest.approx(costs.sum(), rel=1e-9)


def test_S_xc_is_zero_and_S_c_pd(any_design):
    d = any_design
    assert np.abs(d.S_xc).max() <= 1e-10 * np.abs(d.S).max()
    assert np.linalg.eigvalsh(d.S_c).min() > 0
    np.testing.assert_allclose(d.S, d.S.T, atol=0)


def test_S_cinf_is_per_step_steady_state_cost(design):
    d = design
    s = d.settings
    assert np.linalg.eigvalsh(d.S_cinf).min() > 0
    rng = np.random.default_rng(3)
    c = rng.normal(size=N_U)
    _, _, _, costs = _recursion(d, np.zeros(N_X), np.tile(c, (s.n_c, 1)), c, np.zeros((s.n_preview + 1, N_Y)), 1500)
    assert costs[-1] == pytest.approx(c @ d.S_cinf @ c, rel=1e-9)
    # the QP Hessian (36) is block diagonal with W S_cinf
    np.testing.assert_allclose(d.H[d.w_c_inf, d.w_c_inf], s.c_inf_weight * d.S_cinf)
    np.testing.assert_allclose(d.H[d.w_c_hat, d.w_c_hat], d.S_c)


# --------------------------------------------------------------------------- feedforward
def test_feedforward_is_brute_force_least_squares_optimum(any_design):
    """c = L_r r minimises the truncated cost over c (brute-force least squares), for any x."""
    d = any_design
    s = d.settings
    rng = np.random.default_rng(4)
    x0, _, _, preview = _random_problem(d, rng)
    n_steps = 300                                   # rho(Phi)^(2 n_steps) ~ 1e-22
    Qh, Rh = np.sqrt(s.Q_matrix), np.linalg.cholesky(s.R_matrix).T

    def residual(c_flat, x, prev):
        c_seq = c_flat.reshape(s.n_c, N_U)
        Zs, us, xs, _ = _recursion(d, x, c_seq, np.zeros(N_U), prev, n_steps)
        r_next = prev[np.minimum(np.arange(n_steps + 1), s.n_preview)]
        ex = (xs - r_next @ d.M_x.T) @ Qh.T
        eu = (us - r_next @ d.M_u.T) @ Rh.T
        return np.concatenate([ex.ravel(), eu.ravel()])

    n = N_U * s.n_c
    offset = residual(np.zeros(n), x0, preview)
    zeros_prev = np.zeros_like(preview)
    Mlin = np.column_stack([residual(np.eye(n)[i], np.zeros(N_X), zeros_prev) for i in range(n)])
    c_star, *_ = np.linalg.lstsq(Mlin, -offset, rcond=None)
    r_vec = preview.ravel()
    np.testing.assert_allclose(c_star, d.L_r @ r_vec, rtol=0, atol=1e-8 * (1 + np.abs(c_star).max()))
    # unconstrained law: u = -K x + P r  (c_hat = 0) equals the brute-force optimum's first move
    u_star = -d.K @ x0 + (d.K @ d.M_x + d.M_u) @ preview[0] + c_star[:N_U]
    np.testing.assert_allclose(-d.K @ x0 + d.P @ r_vec, u_star, atol=1e-8)


def test_constant_preview_gives_lqr_law(design):
    d = design
    rng = np.random.default_rng(5)
    r = rng.normal(size=N_Y)
    r_vec = np.tile(r, d.settings.n_preview + 1)
    assert np.abs(d.L_r @ r_vec).max() < 1e-10 * (1 + np.abs(d.L_r).max())
    x = rng.normal(size=N_X)
    np.testing.assert_allclose(-d.K @ x + d.P @ r_vec, -d.K @ (x - d.M_x @ r) + d.M_u @ r, atol=1e-10)


def test_controller_in_mas_is_unconstrained_law(design, mpc):
    d = design
    rng = np.random.default_rng(6)
    n_in = 0
    for _ in range(20):
        r = rng.normal(size=N_Y)
        preview = r + np.cumsum(rng.normal(size=(d.settings.n_preview + 1, N_Y)) * 0.002, axis=0)
        x = np.concatenate([r + rng.normal(size=N_Y) * 0.01, rng.normal(size=5) * 0.01])
        res = mpc.step(x, preview)
        if not res.in_mas:
            continue
        n_in += 1
        assert res.success and not res.used_safe_action
        np.testing.assert_allclose(res.u, -d.K @ x + d.P @ preview.ravel(), atol=1e-9)
        assert np.abs(res.c_hat).max() < 1e-9 and np.abs(res.c_inf).max() < 1e-9
        assert res.cost == pytest.approx(0.0, abs=1e-12)
    assert n_in >= 10


# --------------------------------------------------------------------------- MAS
def test_mas_rows_match_their_provenance(any_design):
    d = any_design
    mas = d.mas
    F, t = np.asarray(mas.F), np.asarray(mas.t)
    step, row = np.asarray(mas.step), np.asarray(mas.row)
    assert mas.converged
    assert F.shape == (row.size, d.layout.n_z) and t.shape == step.shape == row.shape
    assert d.summary()["mas_rows"] == row.size == d.F_w.shape[0]
    assert np.all(t > 0)
    Psi_inf = np.linalg.matrix_power(d.Psi, 4000)
    expected = np.empty_like(F)
    power, j_power = np.eye(d.layout.n_z), 0
    for q in np.argsort(np.where(step < 0, 10**9, step), kind="stable"):
        j = int(step[q])
        if j < 0:
            expected[q] = d.G[row[q]] @ Psi_inf / ((1 - mas.eps) * d.f[row[q]])
            continue
        while j_power < j:
            power, j_power = d.Psi @ power, j_power + 1
        expected[q] = d.G[row[q]] @ power / d.f[row[q]]
    np.testing.assert_allclose(F / t[:, None], expected, rtol=0,
                               atol=1e-8 * (1 + np.abs(expected).max()))
    # every step 0 row of G is kept (none is redundant at the origin's neighbourhood)
    assert set(row[step == 0]) == set(range(d.G.shape[0]))
    assert mas.determinedness >= d.settings.n_c


def test_mas_invariance_by_simulation(any_design):
    """Points of {F Zh <= t} stay inside and satisfy (37) for 500 steps of the unconstrained loop."""
    d = any_design
    s, lay = d.settings, d.layout
    F, t = np.asarray(d.mas.F), np.asarray(d.mas.t)
    rng = np.random.default_rng(7)
    lim = s.limits
    block_scale = np.concatenate([
        [1, 1, 1, 0.05, 0.3, 0.3, 0.5, 0.3],
        np.full(N_U * s.n_c, 0.02), np.full(lay.n_cinf, 0.02), np.full(N_Y * (s.n_preview + 1), 1.0)])
    idx_y = list(OUTPUT_STATE_INDICES)
    for _ in range(25):
        direction = rng.normal(size=lay.n_z) * block_scale
        Fd = F @ direction
        alpha_max = np.min(t[Fd > 0] / Fd[Fd > 0])
        Zh0 = rng.uniform(0.5, 1.0) * alpha_max * direction
        assert np.all(F @ Zh0 <= t + 1e-12)
        c = (Zh0[lay.c] + d.L_r @ Zh0[lay.r]).reshape(s.n_c, N_U)
        c_inf = Zh0[lay.c_inf] if s.use_c_inf else np.zeros(N_U)
        preview = Zh0[lay.r].reshape(s.n_preview + 1, N_Y)
        Zs, us, xs, _ = _recursion(d, Zh0[lay.x], c, c_inf, preview, 500)
        Zhs = _to_hat(d, Zs)
        np.testing.assert_allclose(Zhs[0], Zh0, atol=1e-12 * (1 + np.abs(Zh0).max()))
        assert np.all(Zhs @ F.T <= t + 1e-9 * (1 + np.abs(t).max()))
        assert np.all(np.abs(us) <= lim.torque * (1 + 1e-9))
        assert np.all(np.abs(xs[:, idx_y]) <= lim.output_vector * (1 + 1e-9))


# --------------------------------------------------------------------------- slack, DoF
def test_shared_slacks_default(design):
    d = design
    assert d.n_s == 12
    assert d.settings.output_start == 0
    assert d.slack_labels == ("theta_p[0]", "theta_p[1]", "theta_p[2]", "theta_p[inf]", "v_x[0]", "v_x[inf]",
                              "v_y[0]", "v_y[1]", "v_y[2]", "v_y[inf]", "phi_dot[0]", "phi_dot[inf]")
    np.testing.assert_array_equal(d.slack_weights, [1e4, 1e4, 1e4, 1e5, 1e-5, 1e5, 1e-5, 1e-5, 1e-5, 1e2,
                                                    1e-5, 1e2])
    # provenance of each softened row, recomputed here
    step, row = np.asarray(d.mas.step), np.asarray(d.mas.row)
    for q in range(row.size):
        cols = np.flatnonzero(d.slack_map[q])
        if row[q] < 2 * N_U:
            assert cols.size == 0
            continue
        i = (row[q] - 2 * N_U) % 4
        p = step[q] if step[q] >= 0 else None  # output_start = 0: step 0 is the current state
        name = OUTPUT_NAMES[i]
        expect = f"{name}[{p}]" if p is not None and p < d.settings.n_i[i] else f"{name}[inf]"
        assert cols.size == 1 and d.slack_labels[cols[0]] == expect
    np.testing.assert_array_equal(d.F_w[:, d.w_s], -d.slack_map)
    assert np.all(d.slack_map.sum(axis=0) >= 1)  # trimmed: every column used


def test_dof_table(design):
    n_c = design.settings.n_c
    base = 4 * n_c + 4
    table = design.dof_by_scheme()
    assert design.dof == table["shared"] == base + 12
    none = design_controller(dataclasses.replace(design.settings, slack="none"))
    indiv = design_controller(dataclasses.replace(design.settings, slack="individual"))
    assert none.dof == table["none"] == base and none.n_s == 0
    assert indiv.dof == table["individual"] == base + design.n_output_rows
    assert indiv.n_s == design.n_output_rows
    assert np.all(indiv.slack_map.sum(axis=0) == 1)
    no_cinf = design_controller(dataclasses.replace(design.settings, use_c_inf=False))
    assert no_cinf.dof == 4 * n_c + no_cinf.n_s and no_cinf.layout.n_cinf == 0


# --------------------------------------------------------------------------- online controller
def _random_states(d, rng, n):
    """Random states around random references, with a random reference step in the preview."""
    s = d.settings
    out = []
    for _ in range(n):
        r0 = rng.uniform(-1, 1, size=N_Y)
        preview = np.tile(r0, (s.n_preview + 1, 1))
        k_step = rng.integers(0, s.n_preview + 1)
        preview[k_step:] += rng.uniform(-0.3, 0.3, size=N_Y)
        x = np.concatenate([r0 + rng.uniform(-0.3, 0.3, size=N_Y),
                            [rng.uniform(-0.3, 0.3)], rng.uniform(-1.2, 1.2, size=2),
                            [rng.uniform(-3, 3), rng.uniform(-1, 1)]])
        out.append((x, preview))
    return out


def test_qp_backends_agree(design):
    d = design
    rng = np.random.default_rng(8)
    backends = ["daqp", "daqp-cold", "clarabel", "cvxpy-clarabel"]
    mpcs = {b: DualModeMPC(d, backend=b) for b in backends}
    n_ok = n_active = 0
    for x, preview in _random_states(d, rng, 400):
        ref = mpcs["daqp"].step(x, preview)
        if not ref.success:
            continue
        n_ok += 1
        n_active += not ref.in_mas
        # cvxpy-clarabel (the same interior-point solver behind cvxpy, ~10 ms a call) on every 5th state
        for b in backends[1:] if n_ok % 5 == 0 else backends[1:3]:
            res = mpcs[b].step(x, preview)
            assert res.success, (b, res.status)
            np.testing.assert_allclose(res.u, ref.u, rtol=0, atol=1e-6, err_msg=b)
            assert res.cost == pytest.approx(ref.cost, rel=1e-6, abs=1e-9)
        if n_ok >= 200:
            break
    assert n_ok >= 200 and n_active >= 100


def _failing_solve(n_w):
    def solve(b, **kwargs):
        return QPSolution(np.full(n_w, np.nan), float("nan"), "infeasible", "injected failure", False, 0, 0.0,
                          "injected")
    return solve


def test_safe_action_without_previous_solution(design, mpc, monkeypatch, caplog):
    d = design
    monkeypatch.setattr(mpc.solver, "solve", _failing_solve(d.n_w))
    x = np.zeros(N_X)
    x[3] = 0.25                                    # leaning: the unconstrained law saturates
    preview = np.zeros((d.settings.n_preview + 1, N_Y))
    with caplog.at_level(logging.WARNING, logger="cmdlib.controller"):
        res = mpc.step(x, preview)
    assert res.used_safe_action and not res.success and res.status.startswith("safe-action:")
    assert "safe action" in caplog.text
    u_law = -d.K @ x + d.P @ preview.ravel()
    assert np.abs(u_law).max() > d.settings.limits.torque  # so the clip is exercised
    np.testing.assert_allclose(res.u, np.clip(u_law, -0.1, 0.1))
    assert res.clipped and res.excess == np.abs(u_law).max() - d.settings.limits.torque   # before the clip


def test_safe_action_is_shifted_plan_and_feasible(design, mpc, monkeypatch):
    """After a solve, an injected failure applies the plan's next move, feasible for the nominal model."""
    d = design
    s = d.settings
    x0 = np.zeros(N_X)
    x0[5] = 1.5                                    # moving at 1.5 m/s in y (above the limit)
    refs = np.zeros((s.n_preview + 2, N_Y))
    refs[4:, 1] = 1.0                              # a previewed 1 m step in y
    res0 = mpc.step(x0, refs[:-1])
    assert res0.success and not res0.in_mas
    c_plan = (res0.c_hat + d.L_r @ refs[:-1].ravel()).reshape(s.n_c, N_U)
    x1 = d.A @ x0 + d.B @ res0.u                   # nominal model
    monkeypatch.setattr(mpc.solver, "solve", _failing_solve(d.n_w))
    res1 = mpc.step(x1, refs[1:])
    assert res1.used_safe_action and not res1.clipped
    np.testing.assert_allclose(res1.u, -d.K @ x1 + (d.K @ d.M_x + d.M_u) @ refs[1] + c_plan[1], atol=1e-10)
    np.testing.assert_allclose(res1.c0, c_plan[1], atol=1e-10)
    np.testing.assert_allclose(res1.c_inf, res0.c_inf, atol=0)
    w = np.concatenate([res1.c_hat, res1.c_inf, res1.slack])
    b = d.t - d.F_x @ x1 - d.F_r @ refs[1:].ravel()
    assert np.all(d.F_w @ w <= b + 1e-7)           # recursive feasibility of the shifted plan
    assert np.all(res1.slack >= 0)
    assert res1.excess <= INPUT_LIMIT_TOL          # the shifted plan needs no clip


def test_safe_action_when_backend_raises(design, mpc, monkeypatch, caplog):
    d = design
    preview = np.zeros(N_Y)
    x = np.zeros(N_X)
    x[5] = 1.5
    first = mpc.step(x, preview)

    def boom(b, **kwargs):
        raise RuntimeError("backend crashed")

    monkeypatch.setattr(mpc.solver, "solve", boom)
    x1 = d.A @ x + d.B @ first.u
    with caplog.at_level(logging.ERROR, logger="cmdlib.controller"):
        res = mpc.step(x1, preview)
    assert res.used_safe_action and res.status == "safe-action:error:RuntimeError"
    assert "backend crashed" in caplog.text
    c_plan = (first.c_hat + d.L_r @ np.tile(preview, d.n_r + 1)).reshape(d.n_c, N_U)
    np.testing.assert_allclose(res.c0, c_plan[1], atol=1e-10)
    assert res.excess <= INPUT_LIMIT_TOL and not res.clipped


def test_closed_loop_linear_model_respects_input_limits(design, mpc):
    """Fig. 9 scenario on the nominal linear plant: every solve succeeds, |u| never exceeds the limit
    (before the safety clip)."""
    d = design
    x = np.zeros(N_X)
    x[5] = 2.0
    preview = np.zeros(N_Y)
    entered = None
    for k in range(150):
        res = mpc.step(x, preview)
        assert res.success and not res.used_safe_action and res.excess <= INPUT_LIMIT_TOL   # before the clip
        np.testing.assert_allclose(res.u, -d.K @ x + (d.K @ d.M_x + d.M_u) @ np.zeros(N_Y) + res.c0, atol=1e-12)
        if res.in_mas and entered is None:
            entered = k
        x = d.A @ x + d.B @ res.u
    assert entered is not None and np.abs(x).max() < 1e-2
    mpc.reset()
    assert mpc.step(x, preview).success


def test_step_input_validation(design, mpc):
    with pytest.raises(ValueError, match="x"):
        mpc.step(np.zeros(7), np.zeros(N_Y))
    with pytest.raises(ValueError, match="r_preview"):
        mpc.step(np.zeros(N_X), np.zeros((3, N_Y)))
    res = mpc.step(np.zeros(N_X), np.zeros((design.settings.n_preview + 1, N_Y)))
    assert res.in_mas and res.success
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.u = None


def test_summary_and_readonly(design):
    summ = design.summary()
    for key in ("Psi_shape", "S_shape", "F_shape", "mas_rows", "mas_output_rows", "mas_determinedness",
                "mas_converged", "mas_build_time_s", "n_s", "dof", "mas_eps"):
        assert key in summ
    assert summ["Psi_shape"] == (design.layout.n_z, design.layout.n_z)
    with pytest.raises(ValueError):
        design.K[0, 0] = 1.0


def test_in_mas_shortcut_equals_solving_the_qp(design):
    # Along a closed loop (states in and out of the MAS), skipping the QP when w = 0 is
    # feasible gives the same inputs as always solving it.
    fast = DualModeMPC(design)
    full = DualModeMPC(design, skip_qp_in_mas=False)
    res = run_scenario("step-y", design=design)
    n_in = 0
    for k in range(0, res.t.size, 3):
        prev = np.asarray(res.ref)[min(k + 1, res.t.size - 1)]
        a = fast.step(res.x[k], prev)
        b = full.step(res.x[k], prev)
        n_in += a.in_mas
        np.testing.assert_allclose(a.u, b.u, atol=1e-7)
        assert a.in_mas == b.in_mas
        if a.in_mas:
            assert a.iterations == 0 and b.cost == pytest.approx(0.0, abs=1e-12)
    assert 0 < n_in < len(range(0, res.t.size, 3))


# --------------------------------------------------------------------------- the in-MAS shortcut
def _near_mas_boundary(d, n_dirs=60, seed=11):
    """States and previews near the boundary of {z : F_x x + F_r r <= t}, with their largest row excess.

    Along random directions z the boundary scale is alpha* = min_i t_i / (F z)_i; each direction
    gives points inside (alpha* (1 - s)), on the boundary, and outside, placed so that the binding
    row is violated by 1e-8 (above the shortcut's tolerance) and by 1e-4 .. 9e-4.
    """
    rng = np.random.default_rng(seed)
    F = np.hstack([d.F_x, d.F_r])
    n_blocks = d.n_r + 1
    scale = np.array([0.5, 0.5, 0.5, 0.05, 0.5, 0.5, 1.0, 0.5])
    points = []
    for _ in range(n_dirs):
        x = rng.standard_normal(N_X) * scale
        r = rng.standard_normal(N_Y) * 0.3 + np.cumsum(rng.standard_normal((n_blocks, N_Y)) * 0.01, axis=0)
        z = np.r_[x, r.ravel()]
        a = F @ z
        pos = a > 0
        alpha = float(np.min(d.t[pos] / a[pos]))
        slope = float(a[pos][np.argmin(d.t[pos] / a[pos])])
        alphas = [alpha * (1 - 1e-3), alpha * (1 - 1e-6), alpha]
        alphas += [alpha + delta / slope for delta in (1e-8, 1e-4, 3e-4, 6e-4, 9e-4)]
        for al in alphas:
            zz = al * z
            excess = float(np.max(d.F_x @ zz[:N_X] + d.F_r @ zz[N_X:] - d.t))     # row by row
            points.append((zz[:N_X], zz[N_X:].reshape(n_blocks, N_Y), excess))
    return points


def test_in_mas_shortcut_only_where_w0_is_feasible(design):
    """The shortcut (no QP, w = 0) is taken only where every row of F_x x + F_r r <= t holds (to 1e-9)."""
    mpc = DualModeMPC(design)
    points = _near_mas_boundary(design)
    taken = outside = 0
    for x, r, excess in points:
        mpc.reset()
        res = mpc.step(x, r)
        shortcut = res.in_mas and res.iterations == 0 and res.solve_time_s == 0.0
        if shortcut:
            taken += 1
            assert excess <= 1e-9, excess                           # w = 0 is feasible for the QP
        if excess >= 1e-8:
            outside += 1
            assert not res.in_mas and res.iterations > 0, excess   # violated rows: the QP is solved
        if excess <= -1e-9:
            assert shortcut                                         # strictly inside: the QP is skipped
    assert taken >= len(points) // 4 and outside >= len(points) // 2


def test_in_mas_shortcut_input_is_the_qp_optimum(design):
    """Where the shortcut is taken its input equals the QP's optimum, solved anyway by another backend."""
    fast = DualModeMPC(design)
    solved = DualModeMPC(design, backend="daqp-cold", skip_qp_in_mas=False)
    n_taken = 0
    for x, r, excess in _near_mas_boundary(design, n_dirs=40, seed=12):
        fast.reset()
        solved.reset()
        a, b = fast.step(x, r), solved.step(x, r)
        assert b.success and b.iterations >= 0
        if a.in_mas:
            n_taken += 1
            assert a.iterations == 0
            np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-9)
            assert abs(a.excess - b.excess) <= 1e-9
    assert n_taken >= 40
