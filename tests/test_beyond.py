"""Tests of the Section VI future work: move blocking and the disturbance observer
(cmdlib.controller), sparse waypoints (cmdlib.closedloop) and their studies (cmdlib.analysis.beyond,
cmdlib.analysis.navigation for the waypoint runs, cmdlib.analysis.fig14 for the observer's)."""

from __future__ import annotations

import cvxpy as cp
import matplotlib.pyplot as plt
import numpy as np
import pytest

from cmdlib import model
from cmdlib.analysis.beyond import (
    BlockingRow,
    InputDisturbancePlant,
    blocking_designs,
    blocking_findings,
    blocking_study,
    final_error_rows,
)
from cmdlib.analysis.fig14 import offset_free_rows, offset_free_study
from cmdlib.analysis.navigation import limit_rows, waypoint_arrival_times, waypoint_rows
from cmdlib.closedloop import input_violation, simulate, step_reference, waypoint_reference
from cmdlib.plots.beyond import plot_offset_free, plot_waypoint_run
from cmdlib.controller import (
    INPUT_LIMIT_TOL,
    BlockedMPC,
    DualModeMPC,
    OffsetFreeMPC,
    blocked_design,
    design_controller,
    make_blocks,
    make_controller,
    observer_gain,
    offset_free_design,
    paper_settings,
)
from cmdlib.controller.blocking import blocking_matrix
from cmdlib.controller.offset_free import DisturbanceObserver, input_disturbance_basis

BLOCKS = (1, 1, 2, 2, 4)


@pytest.fixture(scope="module")
def design():
    return design_controller(paper_settings())


@pytest.fixture(scope="module")
def blocked(design):
    return blocked_design(design, BLOCKS)


def _rhs(design, x, r):
    """b = t - F_x x - F_r r of the QP (36) for a constant preview r."""
    r_prev = np.tile(r, design.n_r + 1)
    return design.t - design.F_x @ x - design.F_r @ r_prev


# --------------------------------------------------------------------------- blocks
@pytest.mark.parametrize("n_c, n_b", [(28, 10), (10, 10), (10, 1), (7, 3)])
@pytest.mark.parametrize("shape", ["uniform", "increasing"])
def test_make_blocks_sum_and_count(n_c, n_b, shape):
    blocks = make_blocks(n_c, n_b, shape=shape)
    assert len(blocks) == n_b and sum(blocks) == n_c and min(blocks) >= 1
    if shape == "uniform":
        assert max(blocks) - min(blocks) <= 1


def test_make_blocks_and_blocked_design_validate(design):
    with pytest.raises(ValueError, match="n_blocks must be <= n_c"):
        make_blocks(3, 4)
    with pytest.raises(ValueError, match="shape"):
        make_blocks(3, 2, shape="random")
    with pytest.raises(ValueError, match="sum to n_c = 10"):
        blocked_design(design, (5, 4))
    with pytest.raises(ValueError, match=">= 1"):
        blocked_design(design, (10, 0))


def test_blocking_matrix_is_block_constant_expansion():
    E = blocking_matrix((2, 1, 3), size=2)
    assert E.shape == (12, 6)
    v = np.arange(1.0, 7.0)
    c = (E @ v).reshape(6, 2)
    np.testing.assert_array_equal(c, [[1, 2], [1, 2], [3, 4], [5, 6], [5, 6], [5, 6]])
    np.testing.assert_array_equal(E.T @ E, np.diag([2, 2, 1, 1, 3, 3]))


# --------------------------------------------------------------------------- blocked QP
def test_fewer_degrees_of_freedom(design, blocked):
    assert blocked.dof == design.n_w - 4 * (design.n_c - len(BLOCKS))
    assert blocked.reduced.F_w.shape == (design.t.shape[0], blocked.dof)
    # columns of c_inf and slacks are unchanged
    np.testing.assert_array_equal(blocked.reduced.F_w[:, blocked.reduced.w_c_inf], design.F_w[:, design.w_c_inf])
    np.testing.assert_array_equal(blocked.reduced.F_w[:, blocked.reduced.w_s], design.F_w[:, design.w_s])


def test_all_ones_blocks_reproduce_unblocked_controller(design):
    ones = blocked_design(design, (1,) * design.n_c)
    np.testing.assert_array_equal(ones.reduced.H, design.H)
    np.testing.assert_array_equal(ones.reduced.F_w, design.F_w)
    ref = step_reference("y", 0.2, 1.0, Ts=design.settings.Ts)
    x0 = np.zeros(8)
    full = simulate(DualModeMPC(design), x0, ref, 2.0, plant="linear")
    blk = simulate(BlockedMPC(ones), x0, ref, 2.0, plant="linear")
    assert np.abs(full.u).max() == pytest.approx(design.settings.limits.torque)   # constraints active
    np.testing.assert_allclose(blk.u, full.u, rtol=0, atol=1e-12)
    np.testing.assert_allclose(blk.x, full.x, rtol=0, atol=1e-12)


def test_blocked_solution_matches_equality_constrained_full_qp(design, blocked):
    """Independent route: the full QP (36) with block-equality constraints, by cvxpy/Clarabel."""
    x = np.zeros(8)
    x[5] = 2.0                                   # Fig. 9 disturbance: torque and v_y rows active
    r = np.zeros(3)
    b = _rhs(design, x, r)
    step = BlockedMPC(blocked).step(x, r)
    assert step.success and not step.in_mas

    w = cp.Variable(design.n_w)
    cons = [design.F_w @ w <= b]
    start = 0
    for length in BLOCKS:
        for j in range(start + 1, start + length):
            cons.append(w[4 * j:4 * j + 4] == w[4 * start:4 * start + 4])
        start += length
    prob = cp.Problem(cp.Minimize(cp.quad_form(w, cp.psd_wrap(design.H))), cons)
    prob.solve(solver=cp.CLARABEL)
    assert prob.status == "optimal"
    assert step.cost == pytest.approx(prob.value, rel=1e-5)
    np.testing.assert_allclose(step.c_hat, w.value[design.w_c_hat], atol=1e-4)

    # the expanded blocked solution is feasible for the original constraints ...
    w_full = np.concatenate([step.c_hat, step.c_inf, step.slack])
    assert np.max(design.F_w @ w_full - b) <= 1e-7
    # ... and costs at least the unblocked optimum (fewer degrees of freedom)
    full = DualModeMPC(design).step(x, r)
    assert full.success
    assert step.cost >= full.cost * (1 - 1e-9)
    assert step.excess <= INPUT_LIMIT_TOL and not step.clipped          # the QP's own input, before the clip


def test_blocked_controller_is_the_unconstrained_law_inside_the_mas(design, blocked):
    x = np.zeros(8)
    x[0] = 0.05
    r = np.array([0.0, 0.0, 0.0])
    step = BlockedMPC(blocked).step(x, r)
    assert step.in_mas
    P = design.P
    u_lqr = -design.K @ x + P @ np.tile(r, design.n_r + 1)
    np.testing.assert_allclose(step.u, u_lqr, atol=1e-10)
    np.testing.assert_allclose(step.c_hat, 0.0, atol=1e-10)


def test_blocked_safe_action_after_a_failed_solve(design, blocked):
    ctrl = BlockedMPC(blocked)
    x = np.zeros(8)
    x[5] = 1.0
    ctrl.step(x, np.zeros(3))

    def fail(b):
        raise RuntimeError("forced failure")

    ctrl.solver.solve = fail
    res = ctrl.step(x, np.zeros(3))
    assert res.used_safe_action and not res.success
    assert res.c_hat.shape == (4 * design.n_c,)
    # the same state twice: the shifted plan is no candidate here and exceeds the limit; the step says so
    assert res.clipped and res.excess > INPUT_LIMIT_TOL
    assert np.abs(res.u).max() <= design.settings.limits.torque + 1e-12    # and the safety clip holds it
    # the applied sequence is block-constant
    c = res.c_hat.reshape(design.n_c, 4)
    np.testing.assert_array_equal(c[2], c[3])
    np.testing.assert_array_equal(c[6], c[9])


def test_blocking_study_rows_and_replayed_times(design, blocked):
    study = blocking_study({"full": design, "blocked": blocked}, scenario="step-y", plant="linear", repeats=1)
    rows = study.by_label()
    assert list(rows) == ["full", "blocked"] and rows["full"] is study.rows[0]
    assert study.n_safe_actions == sum(r.n_safe_actions for r in study.rows) == 0
    assert rows["full"].dof == design.n_w and rows["blocked"].dof == blocked.dof
    assert rows["blocked"].n_blocks == len(BLOCKS) and rows["full"].n_blocks == design.n_c
    assert isinstance(make_controller(blocked), BlockedMPC) and not isinstance(make_controller(design), BlockedMPC)
    for label, res in study.results.items():
        assert np.all(np.isfinite(res.step_time)) and np.all(res.step_time > 0)
        assert input_violation(res) <= INPUT_LIMIT_TOL and res.health.n_clipped == 0     # before the safety clip
        assert abs(res.x[-1, 1] - 1.0) < 1e-2                # both reach the step


# --------------------------------------------------------------------------- waypoints
def test_waypoint_reference_holds_each_waypoint():
    W = [[1.0, 0.0, 0.0], [1.0, 1.0, 0.5], [0.0, 1.0, 0.0]]
    ref = waypoint_reference(W, 0.05, [1.0, 0.5, 0.25])
    assert len(ref) == 20 + 10 + 5
    np.testing.assert_array_equal(ref.values[:20], np.tile(W[0], (20, 1)))
    np.testing.assert_array_equal(ref.values[20:30], np.tile(W[1], (10, 1)))
    np.testing.assert_array_equal(ref.values[30:], np.tile(W[2], (5, 1)))
    np.testing.assert_array_equal(ref.at(1000), W[2])          # last waypoint held for ever
    with pytest.raises(ValueError, match="dwell"):
        waypoint_reference(W, 0.05, [1.0, 0.5])
    with pytest.raises(ValueError, match="at least one sample"):
        waypoint_reference(W, 0.05, 0.01)
    with pytest.raises(ValueError, match="waypoints"):
        waypoint_reference([1.0, 2.0], 0.05, 1.0)


def test_closed_loop_reaches_last_waypoint_within_torque_limit(design):
    W = np.array([[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]])
    ref = waypoint_reference(W, design.settings.Ts, 3.0)
    res = simulate(DualModeMPC(design), np.zeros(8), ref, 14.0, plant="linear")
    arrivals = waypoint_arrival_times(res, W, tol=0.05, heading_tol=np.inf)
    assert all(t is not None for t in arrivals)
    assert list(arrivals) == sorted(arrivals)
    assert np.hypot(*res.x[-1, :2]) < 1e-2
    assert input_violation(res) <= INPUT_LIMIT_TOL and res.health.n_clipped == 0     # before the safety clip
    assert not res.safe_action.any()
    # every waypoint is reached after it became the reference
    table = waypoint_rows(W, 3.0, arrivals, tol=0.05)
    assert [r["active from (s)"] for r in table] == [0.0, 3.0, 6.0, 9.0]
    assert all(r["reached within 5 cm at (s)"] >= r["active from (s)"] for r in table)
    limits = {r["quantity"]: r for r in limit_rows(res)}
    lim = design.settings.limits
    assert limits["max abs(tau) (N m)"]["value"] == np.abs(res.u).max()
    assert limits["largest excess over the limit before the clip (N m)"]["value"] == input_violation(res)
    assert limits["steps whose input needed the clip"]["value"] == res.health.n_clipped
    assert limits["max abs(tau) (N m)"]["limit"] == lim.torque
    assert limits["max abs(v_y)"]["value"] == np.abs(res.x[:, 5]).max()
    assert limits["max abs(v_y)"]["limit"] == pytest.approx(lim.v_y, abs=1e-12)
    assert limits["safe actions"]["value"] == 0
    drawn = plot_waypoint_run(res, W)
    assert set(drawn.axes) == {"path", "velocity"} and len(drawn.artists["velocity"]) == 5
    plt.close("all")


def test_waypoint_rows_accumulate_per_waypoint_dwells():
    rows = waypoint_rows([[0, 0, 0], [1, 0, 0], [1, 2, 0]], [1.0, 0.5, 2.0], (0.2, None, 1.9), tol=0.02)
    assert [r["active from (s)"] for r in rows] == [0.0, 1.0, 1.5]
    assert [r["waypoint"] for r in rows] == ["(0, 0)", "(1, 0)", "(1, 2)"]
    assert [r["reached within 2 cm at (s)"] for r in rows] == [0.2, None, 1.9]


# --------------------------------------------------------------------------- offset-free tracking
@pytest.fixture(scope="module")
def tight_design():
    return offset_free_design(margin=0.01)


def test_input_disturbance_basis_spans_the_row_space_of_B(design):
    V = input_disturbance_basis(design.B)
    assert V.shape == (4, 3)
    np.testing.assert_allclose(V.T @ V, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(design.B @ V @ V.T, design.B, atol=1e-12)


def test_observer_recovers_a_constant_disturbance_at_the_placed_rate(design):
    """Independent route: the estimation error must shrink by exactly (1 - gain) per sample."""
    V = input_disturbance_basis(design.B)
    d_true = np.array([0.003, -0.002, 0.001])
    obs = DisturbanceObserver(design.A, design.B, V, gain=0.3)
    rng = np.random.default_rng(0)
    x = np.zeros(8)
    errors = []
    for _ in range(30):
        obs.update(x)
        errors.append(np.linalg.norm(obs.d - d_true))
        u = 0.01 * rng.standard_normal(4)
        obs.record_input(u)
        x = design.A @ x + design.B @ (u + V @ d_true)
    ratios = np.array(errors[2:]) / np.array(errors[1:-1])
    np.testing.assert_allclose(ratios, 0.7, rtol=1e-6)
    with pytest.raises(ValueError, match="gain"):
        DisturbanceObserver(design.A, design.B, V, gain=0.0)


def test_observer_gain_matches_the_time_constant():
    alpha = observer_gain(2.0, 0.01)
    assert (1 - alpha) ** 200 == pytest.approx(np.exp(-1.0), rel=1e-12)   # 2 s = 200 samples
    with pytest.raises(ValueError, match="time_constant"):
        observer_gain(0.0, 0.01)


def test_offset_free_tracking_removes_the_offset_of_a_constant_input_disturbance(tight_design):
    A_c, B_c = model.linearise()
    d = np.array([0.006, 0.002, 0.004, -0.003])          # N m, acts on x, y and phi
    plant = InputDisturbancePlant(A_c, B_c, d)
    ref = step_reference("x", 0.5, 1.0, Ts=tight_design.settings.Ts)
    x0 = np.zeros(8)
    plain = simulate(DualModeMPC(tight_design), x0, ref, 8.0, plant=plant)
    ctrl = OffsetFreeMPC(DualModeMPC(tight_design), A_obs=tight_design.A, B_obs=tight_design.B, gain=0.1,
                         margin=0.01)
    free = simulate(ctrl, x0, ref, 8.0, plant=plant)
    e_plain = plain.x[-1, :3] - [1.0, 0.0, 0.0]
    e_free = free.x[-1, :3] - [1.0, 0.0, 0.0]
    assert np.abs(e_plain).max() > 1e-3                  # the plain controller keeps an offset
    assert np.abs(e_free).max() < 1e-6                   # the observer removes it
    V = ctrl.V
    np.testing.assert_allclose(ctrl.estimates[-1], V.T @ d, atol=1e-8)
    assert input_violation(free) <= INPUT_LIMIT_TOL      # the MPC kept tau - margin before its clip ...
    assert np.abs(free.u).max() <= 0.1 + 1e-9            # ... and the saturated correction the true limit
    assert not ctrl.saturated.any()
    rows = final_error_rows({"plain": plain, "observer": free})
    assert [r["controller"] for r in rows] == ["plain", "observer"]
    assert rows[0]["final error x (m)"] == e_plain[0] and rows[1]["final error phi (rad)"] == e_free[2]
    assert rows[1]["max abs(tau) (N m)"] == np.abs(free.u).max()
    mm = offset_free_rows({"plain": (plain, None), "observer": (free, ctrl)}, check_at=6.0, settle_from=4.0)
    assert mm[0]["x error at the end (mm)"] == 1e3 * e_plain[0]
    late = plain.t >= 4.0
    assert mm[0]["mean abs(x error) from 4 s (mm)"] == pytest.approx(1e3 * np.abs(plain.x[late, 0] - 1.0).mean())
    assert abs(mm[1]["x error at the end (mm)"]) < 1e-3 < abs(mm[0]["x error at the end (mm)"])


def test_offset_free_study_runs_the_plain_controller_then_each_time_constant():
    runs = offset_free_study((5.0, 10.0), duration=0.3)
    assert list(runs) == ["plain MPC", "observer, time constant 5 s", "observer, time constant 10 s"]
    assert not isinstance(runs["plain MPC"][1], OffsetFreeMPC)
    for name in list(runs)[1:]:
        res, ctrl = runs[name]
        assert isinstance(ctrl, OffsetFreeMPC) and len(ctrl.estimates) == res.n_samples
        assert res.settings["Ts"] == 0.01                  # the 10 ms loop of the prototype stand-in
    assert all(input_violation(res) <= INPUT_LIMIT_TOL for res, _ in runs.values())   # before the safety clip
    drawn = plot_offset_free(runs)
    assert len(drawn.artists["error"]) == 3 and len(drawn.artists["estimate"]) == 2   # the plain MPC has none
    plt.close("all")


def test_offset_free_saturates_a_large_estimate_to_keep_the_torque_limit(tight_design):
    A_c, B_c = model.linearise()
    d = np.array([0.03, -0.03, 0.03, 0.03])              # larger than the 0.01 N m margin
    plant = InputDisturbancePlant(A_c, B_c, d)
    ctrl = OffsetFreeMPC(DualModeMPC(tight_design), A_obs=tight_design.A, B_obs=tight_design.B, gain=0.2,
                         margin=0.01)
    res = simulate(ctrl, np.zeros(8), np.zeros(3), 1.5, plant=plant)
    assert ctrl.saturated.any()
    assert np.abs(res.u).max() <= 0.1 + 1e-9


def test_blocking_designs_buy_the_long_horizon_at_the_short_dof():
    designs = blocking_designs(28, 10, shapes=("increasing", "uniform"))
    labels = list(designs)
    assert labels[0] == "n_c = 10" and labels[1] == "n_c = 28" and labels[-1] == "n_c = 10, n_r = 28"
    assert len(labels) == 5 and all(k.startswith("n_c = 28, blocks (") for k in labels[2:4])
    short, long = designs["n_c = 10"], designs["n_c = 28"]
    assert long.settings.n_c == long.settings.n_r == 28 and long.dof > short.dof
    for k in labels[2:]:
        assert designs[k].dof == short.dof            # same decision variables as n_c = 10
    assert designs[labels[-1]].settings.n_c == 10 and designs[labels[-1]].settings.n_r == 28


def test_blocking_findings_convert_to_mm_and_ms():
    def row(label, dof, rms, median, m):
        return BlockingRow(label=label, n_c=10, n_r=10, n_blocks=10, dof=dof, mas_rows=m, rms_position_error=rms,
                           max_position_error=2 * rms, step_time_median_s=median, step_time_max_s=2 * median,
                           max_abs_input=1.0, n_safe_actions=0)
    rows = {"a": row("a", 56, 0.010, 1e-4, 400), "b": row("b", 128, 0.002, 5e-4, 900),
            "c": row("c", 56, 0.003, 2e-4, 700), "d": row("d", 56, 0.0025, 1.5e-4, 500)}
    f = blocking_findings(rows, short="a", long="b", blocked="c", long_preview="d")
    assert f["dof_blocked"] == 56 and f["dof_long"] == 128
    assert f["rms_mm_short"] == pytest.approx(10.0) and f["rms_mm_long_preview"] == pytest.approx(2.5)
    assert f["median_ms_long"] == pytest.approx(0.5) and f["median_ms_blocked"] == pytest.approx(0.2)
    assert (f["mas_rows_blocked"], f["mas_rows_short"]) == (700, 400)
    with pytest.raises(KeyError):
        blocking_findings(rows, short="a", long="b", blocked="x", long_preview="d")
