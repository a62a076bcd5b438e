"""Tests of the equation functions of :mod:`cmdlib.controller` against independent routes.

Each equation group of Section III has its own function (see the table in
:mod:`cmdlib.controller.design`); the tests here call those functions directly and check
them against a route that does not share their code: the prediction model (20)/(35)
against matrix powers and a step-by-step simulation of the law, the cost matrix (27)-(28)
against the brute-force sum of the stage cost along the autonomous model, the feedforward
(29)-(32) against the preview LQ optimum of an augmented Riccati equation, the constraint
rows (37) against simulated inputs and outputs.  Also: the canonical MAS cache key (equal
under 1 and 2 BLAS threads), the rule that a non-converged MAS is never cached, the settings
validation and the closed-loop checks used by the Section III notebook.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from cmdlib import paper
from cmdlib.controller import (ControllerSettings, DualModeMPC, check_unconstrained_law, closed_loop_cost,
                               design_controller, fig5_settings, fig6_settings, paper_settings, settings_rows)
from cmdlib.controller.constraints import MAS_CACHE_NAMESPACE, constraint_rows, qp_data, terminal_set
from cmdlib.controller.cost import cost_matrix, deviation_coordinates, stage_cost_rows, stage_costs
from cmdlib.controller.design import lqr_gain, mas_cache_key, prediction_model, steady_state_maps
from cmdlib.controller.layout import ZLayout
from cmdlib.controller import constraints as constraints_module
from cmdlib.model import N_U, N_X, N_Y, OUTPUT_STATE_INDICES
from cmdlib.params import RobotParams
from cmdlib.sets import MASNotConverged, maximal_admissible_set

REPO_ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def design():
    """The paper design (MAS from the on-disk cache)."""
    return design_controller()


@pytest.fixture(scope="module")
def design_long_preview():
    """n_r = 6 > n_c = 3: the dual-mode optimum is not the full preview optimum."""
    return design_controller(ControllerSettings(n_c=3, n_r=6))


def _simulate_law(d, x0, c_seq, preview, n_steps):
    """u_k = -K x_k + (K M_x + M_u) r_{k+1} + c_k on x+ = A x + B u (c_k = 0 for k >= n_c).

    Returns the states x_0..x_n, inputs u_0..u_{n-1} and targets r_1..r_n.
    """
    n_c, n_r = d.n_c, d.n_r
    x = np.array(x0, dtype=float)
    xs, us, rs = [x], [], []
    for k in range(n_steps):
        r_next = preview[min(k, n_r)]
        c = c_seq[k] if k < n_c else np.zeros(N_U)
        u = -d.K @ x + (d.K @ d.M_x + d.M_u) @ r_next + c
        x = d.A @ x + d.B @ u
        xs.append(x)
        us.append(u)
        rs.append(r_next)
    return np.array(xs), np.array(us), np.array(rs)


def _random_point(d, rng):
    x0 = rng.normal(size=N_X)
    c_seq = rng.normal(size=(d.n_c, N_U)) * 0.1
    preview = np.cumsum(rng.normal(size=(d.n_r + 1, N_Y)), axis=0)
    return x0, c_seq, preview


# --------------------------------------------------------------------------- (13)-(20), (35)
def test_steady_state_maps_reject_an_unreachable_output():
    # A = 2 I has no unit eigenvalue: the only steady state with B = 0 is x = 0, so C x = r fails
    A, B = 2.0 * np.eye(N_X), np.zeros((N_X, N_U))
    C = np.hstack([np.eye(N_Y), np.zeros((N_Y, N_X - N_Y))])
    with pytest.raises(ValueError, match="steady state"):
        steady_state_maps(A, B, C)


def test_prediction_model_powers_match_a_simulation_of_the_law(design):
    """Psi0^j Z_0 (matrix powers, c_inf = 0) against the simulated law, j = 0..3 n_c."""
    d = design
    lay = d.layout
    Psi0 = prediction_model(d.Phi, d.B, d.M_x, lay)
    assert np.array_equal(Psi0, d.Psi0)
    rng = np.random.default_rng(11)
    x0, c_seq, preview = _random_point(d, rng)
    Z0 = np.zeros(lay.n_z)
    Z0[lay.x], Z0[lay.c], Z0[lay.r] = x0, c_seq.ravel(), preview.ravel()
    xs, us, _ = _simulate_law(d, x0, c_seq, preview, 3 * d.n_c)
    for j in (0, 1, d.n_c - 1, d.n_c, 2 * d.n_c + 3, 3 * d.n_c):
        Zj = np.linalg.matrix_power(Psi0, j) @ Z0
        np.testing.assert_allclose(Zj[lay.x], xs[j], rtol=0, atol=1e-10 * (1 + np.abs(xs).max()), err_msg=f"j={j}")
        # the c-block is the shifted plan, the r-block the shifted preview with the last held
        expect_c = np.concatenate([c_seq[j:].ravel(), np.zeros(N_U * min(j, d.n_c))])
        np.testing.assert_array_equal(Zj[lay.c], expect_c)
        np.testing.assert_array_equal(Zj[lay.r], preview[np.minimum(np.arange(j, j + d.n_r + 1), d.n_r)].ravel())


def test_lqr_gain_is_the_riccati_gain_and_rejects_nothing_valid(design):
    s = design.settings
    K, Phi = lqr_gain(design.A, design.B, s.Q_matrix, s.R_matrix)
    assert np.array_equal(K, design.K) and np.array_equal(Phi, design.Phi)
    # the smallest R that the settings accept still gives a stabilising gain
    R_min = paper.SIMULATION["Q"][0] * 1.0000001e-12
    s_small = ControllerSettings(R=R_min)
    K_small, Phi_small = lqr_gain(design.A, design.B, s_small.Q_matrix, s_small.R_matrix)
    assert np.all(np.isfinite(K_small)) and max(abs(np.linalg.eigvals(Phi_small))) < 1


# --------------------------------------------------------------------------- (21)-(28)
def _stage_rows_on_Z(d):
    """E_x, E_u of the stage cost on Z = [x; c; c_inf; r] (the notebook's form), by hand."""
    lay = d.layout
    D_c1 = np.zeros((N_U, N_U * d.n_c))
    D_c1[:, :N_U] = np.eye(N_U)
    D_r1 = np.zeros((N_Y, N_Y * (d.n_r + 1)))
    D_r1[:, :N_Y] = np.eye(N_Y)
    E_x = np.zeros((N_X, lay.n_z))
    E_u = np.zeros((N_U, lay.n_z))
    E_x[:, lay.x], E_x[:, lay.c], E_x[:, lay.r] = d.Phi, d.B @ D_c1, -d.Phi @ d.M_x @ D_r1
    E_u[:, lay.x], E_u[:, lay.c], E_u[:, lay.r] = -d.K, D_c1, d.K @ d.M_x @ D_r1
    return E_x, E_u


@pytest.mark.parametrize("which", ["paper", "long-preview"])
def test_cost_matrix_is_the_series_27_along_the_autonomous_model(which, design, design_long_preview):
    """S of (28) against the brute-force truncated sum of (27): sum_i (Psi0^i)' L Psi0^i."""
    d = design if which == "paper" else design_long_preview
    s, lay = d.settings, d.layout
    S = cost_matrix(d.Phi, d.B, d.K, d.M_x, s.Q_matrix, s.R_matrix, d.n_c, d.n_r)
    assert np.array_equal(S, d.S)
    keep = np.r_[np.arange(lay.x.start, lay.c.stop), np.arange(lay.r.start, lay.r.stop)]  # c_inf = 0
    E_x, E_u = (E[:, keep] for E in _stage_rows_on_Z(d))
    Psi_sub = d.Psi0[np.ix_(keep, keep)]
    L = E_x.T @ s.Q_matrix @ E_x + E_u.T @ s.R_matrix @ E_u
    total, power = np.zeros_like(L), np.eye(keep.size)
    for _ in range(3000):                      # rho(Phi)^6000 < 1e-25
        total += power.T @ L @ power
        power = Psi_sub @ power
    scale = np.abs(S).max()
    np.testing.assert_allclose(S, total, rtol=0, atol=1e-9 * scale)
    # the printed Lyapunov equation (27) holds on the c_inf = 0 subspace
    np.testing.assert_allclose(Psi_sub.T @ S @ Psi_sub + L, S, rtol=0, atol=1e-9 * scale)


def test_deviation_coordinates_remove_the_held_steady_state(design):
    d = design
    T_dev = deviation_coordinates(d.M_x, d.n_c, d.n_r)
    r = np.array([0.3, -0.2, 0.5])
    z_ss = np.concatenate([d.M_x @ r, np.zeros(N_U * d.n_c), np.tile(r, d.n_r + 1)])
    assert np.abs(T_dev @ z_ss).max() < 1e-15
    assert np.linalg.matrix_rank(T_dev) == T_dev.shape[0]


def test_stage_cost_rows_and_stage_costs_agree_with_one_simulated_step(design_long_preview):
    d = design_long_preview
    s = d.settings
    rng = np.random.default_rng(12)
    T_dev = deviation_coordinates(d.M_x, d.n_c, d.n_r)
    E_x, E_u = stage_cost_rows(d.Phi, d.B, d.K, d.M_x, d.n_c, d.n_r)
    for _ in range(5):
        x0, c_seq, preview = _random_point(d, rng)
        xs, us, rs = _simulate_law(d, x0, c_seq, preview, 1)
        z = T_dev @ np.concatenate([x0, c_seq.ravel(), preview.ravel()])
        np.testing.assert_allclose(E_x @ z, xs[1] - d.M_x @ rs[0], atol=1e-12 * (1 + np.abs(xs).max()))
        np.testing.assert_allclose(E_u @ z, us[0] - d.M_u @ rs[0], atol=1e-12 * (1 + np.abs(us).max()))
        l_rows = (E_x @ z) @ s.Q_matrix @ (E_x @ z) + (E_u @ z) @ s.R_matrix @ (E_u @ z)
        l_direct = stage_costs(xs[1:], us, rs, d.M_x, d.M_u, s.Q_matrix, s.R_matrix)
        assert l_direct.shape == (1,) and l_direct[0] == pytest.approx(l_rows, rel=1e-12)


def test_stage_costs_by_hand(design):
    d = design
    s = d.settings
    r = np.array([[0.5, -1.0, 0.2], [0.0, 0.0, 0.0]])
    x_next = r @ d.M_x.T
    u = r @ d.M_u.T
    np.testing.assert_array_equal(stage_costs(x_next, u, r, d.M_x, d.M_u, s.Q_matrix, s.R_matrix), [0.0, 0.0])
    x_next[1, 0] += 2.0                       # 2 m off in x: Q_xx * 4
    u[0, 3] += 0.5                            # one wheel 0.5 N m off: R_44 * 0.25
    l = stage_costs(x_next, u, r, d.M_x, d.M_u, s.Q_matrix, s.R_matrix)
    np.testing.assert_allclose(l, [s.R_matrix[3, 3] * 0.25, s.Q[0] * 4.0])
    with pytest.raises(ValueError, match="one row per step"):
        stage_costs(x_next, u[:1], r, d.M_x, d.M_u, s.Q_matrix, s.R_matrix)


# --------------------------------------------------------------------------- (29)-(32)
def _preview_lq_gain(d):
    """Infinite-horizon LQ optimum with preview by a Riccati equation on [x - M_x rbar; r_i - rbar].

    Returns (K_aug, n_dr): u = -K_aug [x~; dr] + M_u rbar is the optimal first input for the
    stage cost (21) with the reference held after the preview, an independent route (no S, no
    Lyapunov equation, no perturbations).
    """
    s = d.settings
    Q, R = s.Q_matrix, s.R_matrix
    n_dr = N_Y * d.n_r
    D1 = np.zeros((N_Y, n_dr))
    D1[:, :N_Y] = np.eye(N_Y)
    D = np.eye(n_dr, k=N_Y)                                 # dr_{i} <- dr_{i+1}, the last is 0
    A_aug = scipy.linalg.block_diag(d.A, D)
    B_aug = np.vstack([d.B, np.zeros((n_dr, N_U))])
    F = np.hstack([d.A, -d.M_x @ D1])                       # x_{k+1} - M_x r_{k+1} = F xi + B u~
    G = np.hstack([np.zeros((N_U, N_X)), -d.M_u @ D1])      # u_k - M_u r_{k+1} = G xi + u~
    Q_aug = F.T @ Q @ F + G.T @ R @ G
    N_aug = F.T @ Q @ d.B + G.T @ R
    R_aug = d.B.T @ Q @ d.B + R
    X = scipy.linalg.solve_discrete_are(A_aug, B_aug, Q_aug, R_aug, s=N_aug)
    K_aug = np.linalg.solve(R_aug + B_aug.T @ X @ B_aug, B_aug.T @ X @ A_aug + N_aug.T)
    return K_aug, n_dr


def _lq_input(d, K_aug, x, preview):
    rbar = preview[-1]
    xi = np.concatenate([x - d.M_x @ rbar, (preview[:-1] - rbar).ravel()])
    return -K_aug @ xi + d.M_u @ rbar


@pytest.mark.parametrize("which", ["paper", "long-preview"])
def test_unconstrained_optimum_is_the_preview_lq_law(which, design, design_long_preview):
    """w = 0, i.e. u = -K x + P r of (32), is the infinite-horizon LQ optimum with preview.

    It holds for any n_c >= 1, also n_r > n_c: with K the LQR gain the perturbation cost S_c is
    block diagonal, blkdiag(R + B'XB) (checked too), so the first perturbation's optimum does
    not depend on how many later ones are free.
    """
    d = design if which == "paper" else design_long_preview
    s = d.settings
    K_aug, _ = _preview_lq_gain(d)
    rng = np.random.default_rng(13)
    no_feedforward = (d.K @ d.M_x + d.M_u) @ np.eye(N_Y, N_Y * (d.n_r + 1))
    for _ in range(5):
        x = rng.normal(size=N_X)
        preview = np.cumsum(rng.normal(size=(d.n_r + 1, N_Y)), axis=0)
        u_dual = -d.K @ x + d.P @ preview.ravel()
        u_lq = _lq_input(d, K_aug, x, preview)
        np.testing.assert_allclose(u_dual, u_lq, rtol=0, atol=1e-8 * (1 + np.abs(u_dual).max()))
        # the feedforward L_r matters: the law without it is far from the optimum
        assert np.abs(-d.K @ x + no_feedforward @ preview.ravel() - u_lq).max() > 1e-3
    X = scipy.linalg.solve_discrete_are(d.A, d.B, s.Q_matrix, s.R_matrix)
    blocks = scipy.linalg.block_diag(*[s.R_matrix + d.B.T @ X @ d.B] * d.n_c)
    np.testing.assert_allclose(d.S_c, blocks, rtol=0, atol=1e-8 * np.abs(blocks).max())


# --------------------------------------------------------------------------- (37), (36)
@pytest.mark.parametrize("output_start", [0, 1])
def test_constraint_rows_give_the_simulated_inputs_and_outputs(design, output_start):
    d = design
    lay = d.layout
    G, f = constraint_rows(d.K, d.P, d.Psi, lay, d.settings.limits, output_start)
    if output_start == d.settings.output_start:
        assert np.array_equal(G, d.G) and np.array_equal(f, d.f)
    rng = np.random.default_rng(14)
    x0, c_seq, preview = _random_point(d, rng)
    xs, us, _ = _simulate_law(d, x0, c_seq, preview, 2)
    Zh = np.zeros(lay.n_z)
    Zh[lay.x], Zh[lay.r] = x0, preview.ravel()
    Zh[lay.c] = c_seq.ravel() - d.L_r @ preview.ravel()     # c_hat = c - L_r r
    y = xs[output_start][list(OUTPUT_STATE_INDICES)]
    expect = np.concatenate([us[0], -us[0], y, -y])
    np.testing.assert_allclose(G @ Zh, expect, rtol=0, atol=1e-10 * (1 + np.abs(expect).max()))
    lim = d.settings.limits
    np.testing.assert_array_equal(f, [lim.torque] * 8 + list(lim.output_vector) * 2)


def test_qp_data_without_slack_on_the_same_mas(design):
    d = design
    qp = qp_data(d.S_c, d.S_cinf, d.mas, d.layout, dataclasses.replace(d.settings, slack="none"))
    assert qp.n_s == 0 and qp.dof == 4 * d.n_c + 4 and qp.slack_labels == ()
    np.testing.assert_array_equal(qp.F_w, d.F_w[:, :qp.dof])
    np.testing.assert_array_equal(qp.H, d.H[:qp.dof, :qp.dof])
    F = np.asarray(d.mas.F)
    np.testing.assert_array_equal(np.hstack([qp.F_x, qp.F_w, qp.F_r]), F)   # Zh = [x; c_hat; c_inf; r]
    with pytest.raises(ValueError):
        qp.H[0, 0] = 1.0


# --------------------------------------------------------------------------- (38): cache key
_KEY_SCRIPT = """
import json, numpy as np
from cmdlib.controller import paper_settings, design_controller
from cmdlib.controller.design import mas_cache_key
d = design_controller(paper_settings(), use_cache=False)
import hashlib
print(json.dumps({"key": mas_cache_key(paper_settings()).digest,
                  "psi": hashlib.sha256(np.ascontiguousarray(d.Psi).tobytes()).hexdigest()}))
"""


def test_mas_cache_key_is_independent_of_blas_threads():
    """The key is canonical: the same under OPENBLAS_NUM_THREADS=1 and =2 (float intermediates need not be)."""
    out = {}
    for threads in ("1", "2"):
        env = dict(os.environ, OPENBLAS_NUM_THREADS=threads, OMP_NUM_THREADS=threads)
        proc = subprocess.run([sys.executable, "-c", _KEY_SCRIPT], env=env, cwd=REPO_ROOT, capture_output=True,
                              text=True, timeout=600, check=True)
        out[threads] = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["1"]["key"] == out["2"]["key"]
    assert out["1"]["key"] == mas_cache_key(paper_settings()).digest


def test_mas_cache_key_names_what_defines_the_set():
    base = paper_settings()
    key = mas_cache_key(base).digest
    same = [dataclasses.replace(base, slack="individual"), dataclasses.replace(base, c_inf_weight=50.0),
            dataclasses.replace(base, n_i=(1, 1, 1, 1)), dataclasses.replace(base, slack_weights_shared=(1, 1, 1, 1)),
            dataclasses.replace(base, n_r=base.n_c)]
    for s in same:
        assert mas_cache_key(s).digest == key, s
    assert mas_cache_key(base, RobotParams()).digest == key
    different = [dataclasses.replace(base, n_c=9), dataclasses.replace(base, n_r=4), dataclasses.replace(base, R=0.1),
                 dataclasses.replace(base, Ts=0.03), dataclasses.replace(base, mas_eps=1e-4),
                 dataclasses.replace(base, output_start=1), dataclasses.replace(base, use_c_inf=False),
                 dataclasses.replace(base, limits=dataclasses.replace(base.limits, v_y=2.0))]
    digests = {mas_cache_key(s).digest for s in different}
    assert key not in digests and len(digests) == len(different)
    assert mas_cache_key(base, dataclasses.replace(RobotParams(), m_p=2.5)).digest != key
    A, B = np.eye(N_X), np.ones((N_X, N_U))
    by_matrix = mas_cache_key(base, A=A, B=B)
    assert by_matrix.digest != key and by_matrix.digest != mas_cache_key(base, A=A, B=2 * B).digest
    assert by_matrix.version != mas_cache_key(base).version            # no model source for given (A, B)


def test_a_non_converged_mas_is_never_cached(design, tmp_path, monkeypatch, caplog):
    d = design
    key = mas_cache_key(d.settings)

    def budget_of_three(*args, **kwargs):
        return maximal_admissible_set(*args, **{**kwargs, "max_steps": 3})

    monkeypatch.setattr(constraints_module, "maximal_admissible_set", budget_of_three)
    with pytest.raises(MASNotConverged, match="accept_outer"):       # an error by default
        terminal_set(d.Psi, d.G, d.f, d.settings, key=key, root=tmp_path)
    with caplog.at_level(logging.WARNING, logger="cmdlib.controller"):
        mas = terminal_set(d.Psi, d.G, d.f, d.settings, key=key, root=tmp_path, accept_outer=True)
    assert not mas.converged and "did not converge" in caplog.text
    assert not any(tmp_path.rglob("*")), "a non-converged MAS was written to the cache"
    monkeypatch.undo()
    first = terminal_set(d.Psi, d.G, d.f, d.settings, key=key, root=tmp_path)
    stored = list((tmp_path / MAS_CACHE_NAMESPACE).glob(f"{key.digest}*"))
    assert first.converged and stored
    again = terminal_set(d.Psi, d.G, d.f, d.settings, key=key, root=tmp_path)
    assert np.array_equal(again.F, first.F) and again.build_time_s == first.build_time_s   # loaded


def test_cached_design_is_bit_for_bit_the_computed_one(tmp_path, monkeypatch):
    monkeypatch.setenv("CMDLIB_CACHE_DIR", str(tmp_path))
    s = ControllerSettings(n_c=3, n_r=2, n_i=(1, 1, 1, 1))
    fresh = design_controller(s, use_cache=False)
    miss = design_controller(s)
    hit = design_controller(s)
    assert any((tmp_path / MAS_CACHE_NAMESPACE).iterdir())
    for name in ("H", "F_w", "F_x", "F_r", "t", "K", "S", "Psi", "G"):
        assert np.array_equal(getattr(fresh, name), getattr(miss, name)), name
        assert np.array_equal(getattr(fresh, name), getattr(hit, name)), name


# --------------------------------------------------------------------------- settings
def test_presets_are_read_from_the_paper():
    s = paper_settings()
    for name in ("Ts", "n_c", "Q", "n_i", "slack_weights_initial", "slack_weights_shared", "c_inf_weight", "mas_tol"):
        assert getattr(s, name) == paper.SIMULATION[name], name
    assert s.R_matrix.tolist() == (paper.SIMULATION["R"] * np.eye(N_U)).tolist()
    assert s.limits.output_vector.tolist() == [paper.SIMULATION[k] for k in ("theta_p", "v_x", "v_y", "phi_dot")]
    for preset, weights in ((fig5_settings, paper.FIG5), (fig6_settings, paper.FIG6)):
        f = preset(paper.FIGURE_N_C[-1])
        assert f.Q == weights["Q"] and np.array_equal(f.R_matrix, weights["R"] * np.eye(N_U))
        assert f.n_c == paper.FIGURE_N_C[-1]


@pytest.mark.parametrize("make", [lambda: ControllerSettings(n_c=201), lambda: fig5_settings(500),
                                  lambda: fig6_settings(0), lambda: fig5_settings(2.0)])
def test_n_c_is_bounded(make):
    with pytest.raises(ValueError, match="n_c"):
        make()


@pytest.mark.parametrize("R", [1e-300, 1e-13, (1.0, 1.0, 1.0, 1e-300), 1e-30 * np.eye(4)])
def test_ill_conditioned_R_is_rejected_naming_R(R):
    with pytest.raises(ValueError, match="R is too ill-conditioned"):
        ControllerSettings(R=R)


def test_settings_rows():
    s = paper_settings()
    rows = settings_rows(s)
    assert [r["setting"] for r in rows] == [f.name if f.name != "R" else "R (diagonal)"
                                           for f in dataclasses.fields(s)]
    values = {r["setting"]: r["value"] for r in rows}
    assert values["R (diagonal)"] == (0.2, 0.2, 0.2, 0.2) and values["n_r"] == "None (n_r in force: 10)"
    assert values["limits"]["torque"] == s.limits.torque
    full = dataclasses.replace(s, R=((1.0, 0.1, 0, 0), (0.1, 1.0, 0, 0), (0, 0, 1.0, 0), (0, 0, 0, 1.0)))
    assert {r["setting"]: r["value"] for r in settings_rows(full)}["R"][0] == (1.0, 0.1, 0.0, 0.0)
    with pytest.raises(TypeError):
        settings_rows({"n_c": 3})


# --------------------------------------------------------------------------- closed-loop checks
def test_closed_loop_cost_equals_the_predicted_cost(design):
    """A small previewed step stays in the MAS: the run's sum of (21) is Z_0' S Z_0 (28)."""
    d = design
    mpc = DualModeMPC(d)
    n = 260
    refs = np.zeros((n + d.n_r + 2, N_Y))
    refs[6:, 1] = 0.01                                         # 1 cm step in y inside the first window
    x = np.zeros(N_X)
    xs, us = [], []
    for k in range(n):
        res = mpc.step(x, refs[k + 1:k + d.n_r + 2])
        assert res.in_mas
        xs.append(x)
        us.append(res.u)
        x = d.A @ x + d.B @ res.u
    J_run = closed_loop_cost(d, np.array(xs), np.array(us), refs[1:n + 1], x)
    J_pred = d.predicted_cost(np.zeros(N_X), refs[1:d.n_r + 2])
    assert J_pred > 0 and J_run == pytest.approx(J_pred, rel=1e-9)
    # another plan (c != L_r r) costs more
    assert d.predicted_cost(np.zeros(N_X), refs[1:d.n_r + 2], np.full(N_U * d.n_c, 1e-3)) > J_pred
    with pytest.raises(ValueError, match="r_preview"):
        d.predicted_cost(np.zeros(N_X), np.zeros(5))


class _Offset:
    """A controller whose input is off by a constant (the check must see it)."""

    def __init__(self, inner, offset):
        self.inner, self.offset, self.design = inner, offset, inner.design

    def step(self, x, r_preview):
        res = self.inner.step(x, r_preview)
        return dataclasses.replace(res, u=res.u + self.offset)


def test_check_unconstrained_law(design):
    check = check_unconstrained_law(DualModeMPC(design), 20, seed=0)
    assert check.n_samples == 20 and check.n_in_mas >= 10
    assert check.max_input_error < 1e-9 and check.max_decision < 1e-9
    bad = check_unconstrained_law(_Offset(DualModeMPC(design), 1e-3), 20, seed=0)
    assert bad.n_in_mas == check.n_in_mas and bad.max_input_error == pytest.approx(1e-3, rel=1e-6)
    with pytest.raises(ValueError, match="n_samples"):
        check_unconstrained_law(DualModeMPC(design), 0)


def test_check_unconstrained_law_solves_the_qp_and_decides_membership_itself(design, monkeypatch):
    """The shortcut's own flag and w = 0 are not evidence: the check solves the QP where F z <= t holds."""
    import cmdlib.controller.checks as checks

    class _Skipping(DualModeMPC):               # a controller that claims the MAS everywhere
        def step(self, x, r_preview):
            return dataclasses.replace(super().step(x, r_preview), in_mas=True)

    wide = check_unconstrained_law(_Skipping(design), 20, x_scale=0.5, seed=0)
    assert wide.n_in_mas < 20                   # membership read from the rows, not from the flag

    class _LinearTerm(DualModeMPC):             # a QP whose optimum is not w = 0 (as with a linear term)
        def step(self, x, r_preview):
            res = super().step(x, r_preview)
            return dataclasses.replace(res, c_hat=res.c_hat + 1e-3)

    monkeypatch.setattr(checks, "DualModeMPC", _LinearTerm)
    bad = check_unconstrained_law(DualModeMPC(design), 20, seed=0)
    assert bad.max_input_error < 1e-9 and bad.max_decision == pytest.approx(1e-3)


def test_design_tables(design):
    d = design
    slack = d.slack_table()
    assert [r["slack"] for r in slack] == list(d.slack_labels)
    assert sum(r["MAS rows softened"] for r in slack) == d.n_output_rows      # shared: each row once
    by_output = d.mas_rows_by_output()
    assert sum(r["rows (upper + lower)"] for r in by_output) == d.n_output_rows
    for r in by_output:
        assert r["(state, step) pairs"] == r["predicted steps"] + (r["steady-state rows"] > 0)
        assert r["rows (upper + lower)"] >= r["(state, step) pairs"]


@pytest.mark.parametrize("use_c_inf", [True, False])
def test_layout_blocks_tile_Z(use_c_inf):
    lay = ZLayout(4, 2, use_c_inf)
    rows = lay.blocks()
    assert sum(r["size"] for r in rows) == lay.n_z == 8 + 16 + 4 * use_c_inf + 9
    assert [r["block of Z"].split()[0] for r in rows] == ["x", "c"] + ["c_inf"] * use_c_inf + ["r"]
    assert rows[0]["indices"] == "0..7" and rows[-1]["indices"] == f"{lay.n_z - 9}..{lay.n_z - 1}"


def test_equation_checks_see_the_printed_equations_and_a_wrong_gain(design):
    """The chapter's figures of D3, D5, D6 and the LQR law; each can fail (a wrong K, the long preview)."""
    from cmdlib.controller import equation_checks

    c = equation_checks(design)
    assert c["K_minus_dare"] < 1e-8 and c["steady_state_34"] < 1e-12 and c["steady_state_20"] > 0.05
    assert c["unit_eigenvalues"] == 7 and c["S_xc_relative"] < 1e-10 and c["feedforward_term"] < 1e-10
    assert c["constant_preview_feedforward"] < 1e-10 and c["constant_preview_lqr"] < 1e-10
    wrong = equation_checks(dataclasses.replace(design, K=design.K * 1.01))
    assert wrong["K_minus_dare"] > 1e-3 and wrong["constant_preview_lqr"] > 1e-4
    long_preview = design_controller(ControllerSettings(n_c=3, n_r=6))
    assert equation_checks(long_preview)["feedforward_term"] > 1e-3          # (34) omits a non-zero term
