"""Stored working sets for the first QP of a run: the solver hint, the table, the controller, the campaign's table."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cmdlib.analysis import start_tables
from cmdlib.analysis.timing import first_step_comparison
from cmdlib.closedloop import get_scenario, scenario_settings
from cmdlib.controller import DualModeMPC, StartTable, design_controller, start_table
from cmdlib.controller.start_table import coverage_radius, pose_positions, qp_fingerprint, relative_point
from cmdlib.qp import make_qp_solver


@pytest.fixture(scope="module")
def design():
    return design_controller(scenario_settings("disturbance-vy", n_c=10))


def _first_point(design, name="disturbance-vy", k=0):
    sc = get_scenario(name)
    ref = sc.make_reference(design.settings.Ts)
    return np.asarray(sc.x0, dtype=float), ref.preview(k, design.n_r)


def _rhs(design, z):
    return design.t - np.hstack([design.F_x, design.F_r]) @ z


@pytest.fixture(scope="module")
def small_table(design):
    """A table of 40 campaign first steps and 40 set-point changes (not cached: built here)."""
    settings = start_tables.CampaignSettings(n_c=10)
    x1, p1 = start_tables.first_steps(settings, 40, 11)
    x2, p2 = start_tables.set_point_changes(settings, 40, 12)
    return start_table(design, np.vstack([x1, x2]), p1 + p2, source="test")


# ------------------------------------------------------------------ the solver hint
@pytest.mark.parametrize("backend", ["daqp", "daqp-cold"])
def test_the_optimal_working_set_as_hint_takes_one_iteration_and_the_same_solution(design, backend):
    x, r = _first_point(design)
    b = _rhs(design, DualModeMPC(design).parameter(x, r))
    plain = make_qp_solver(design.H, design.F_w, backend=backend)
    first = plain.solve(b)
    active = plain.active_set()
    assert first.success and first.iterations > 50 and active.sum() > 10
    hinted = make_qp_solver(design.H, design.F_w, backend=backend).solve(b, start=active)
    assert hinted.success and hinted.iterations <= 1
    np.testing.assert_allclose(hinted.w, first.w, atol=1e-10)
    # a hint of every row (overdetermined) or of wrong rows still gives the optimum
    for start in (np.ones(b.size, dtype=bool), ~active):
        sol = make_qp_solver(design.H, design.F_w, backend=backend).solve(b, start=start)
        assert sol.success
        np.testing.assert_allclose(sol.w, first.w, atol=1e-10)


def test_hint_errors_and_backends_without_working_sets(design):
    solver = make_qp_solver(design.H, design.F_w, backend="daqp")
    b = np.asarray(design.t)
    with pytest.raises(ValueError, match=r"start must be a bool array of shape \(\d+,\)"):
        solver.solve(b, start=np.ones(3, dtype=bool))
    with pytest.raises(ValueError, match="start must be a bool array"):
        solver.solve(b, start=np.ones(b.size))
    assert solver.active_set() is None                      # nothing solved yet
    clar = make_qp_solver(design.H, design.F_w, backend="clarabel")
    x, r = _first_point(design)
    bb = _rhs(design, DualModeMPC(design).parameter(x, r))
    assert clar.solve(bb, start=np.zeros(bb.size, dtype=bool)).success   # ignored, no error
    assert clar.active_set() is None


def test_active_set_has_positive_multipliers_only_on_tight_rows(design):
    x, r = _first_point(design)
    b = _rhs(design, DualModeMPC(design).parameter(x, r))
    solver = make_qp_solver(design.H, design.F_w, backend="daqp")
    sol = solver.solve(b)
    slack = b - np.asarray(design.F_w) @ sol.w
    active = solver.active_set()
    assert np.all(np.abs(slack[active]) < 1e-7)
    assert np.all(slack >= -1e-7)


# ------------------------------------------------------------------ the table
def test_rhs_depends_on_pose_and_preview_only_through_the_errors(design):
    """The invariance the table's relative points rest on: b(z) = b(relative_point(z))."""
    rng = np.random.default_rng(5)
    mpc = DualModeMPC(design)
    pose = pose_positions(design)
    for _ in range(5):
        x = rng.uniform(-1, 1, 8)
        r = rng.uniform(-2, 2, (design.n_r + 1, 3))
        z = mpc.parameter(x, r)
        q = relative_point(z, pose, design.layout.model.n_x)
        assert np.all(q[pose] == 0.0)
        np.testing.assert_allclose(_rhs(design, q), _rhs(design, z), atol=1e-9)


def test_table_returns_the_stored_working_set_at_a_stored_point_wherever_the_robot_stands(design, small_table):
    tab = small_table
    assert tab.n_points > 40 and tab.m == design.t.size and 0 < tab.radius
    x, r = start_tables.set_point_changes(start_tables.CampaignSettings(n_c=10), 40, 12)
    mpc = DualModeMPC(design)
    shift = np.array([0.7, -1.3, 0.4])                       # the same change, elsewhere on the floor
    x_moved = x[3].copy()
    x_moved[:3] += shift
    z = mpc.parameter(x_moved, r[3] + shift)
    i, dist = tab.nearest(z)
    assert dist < 1e-9
    np.testing.assert_array_equal(tab.working_set(z), tab.active[i])
    b = _rhs(design, z)
    assert make_qp_solver(design.H, design.F_w, backend="daqp").solve(b, start=tab.working_set(z)).iterations <= 1


def test_no_hint_beyond_the_radius(small_table):
    tab = StartTable(points=small_table.points, scale=small_table.scale, active=small_table.active,
                     pose_states=small_table.pose_states, n_state=small_table.n_state, radius=0.0)
    far = np.full(small_table.points.shape[1], 50.0)
    assert tab.working_set(far) is None
    with pytest.raises(ValueError, match="z must have shape"):
        tab.nearest(np.zeros(3))


def test_table_validation():
    with pytest.raises(ValueError, match="points must be a non-empty"):
        StartTable(points=np.zeros((0, 3)), scale=np.ones(3), active=np.zeros((0, 2), bool),
                   pose_states=np.arange(1), n_state=1)
    with pytest.raises(ValueError, match="active must be a bool"):
        StartTable(points=np.zeros((2, 3)), scale=np.ones(3), active=np.zeros((2, 2)),
                   pose_states=np.arange(1), n_state=1)
    with pytest.raises(ValueError, match="scale must be a positive"):
        StartTable(points=np.zeros((2, 3)), scale=np.zeros(3), active=np.zeros((2, 2), bool),
                   pose_states=np.arange(1), n_state=1)


def test_start_table_input_errors(design):
    with pytest.raises(ValueError, match="one preview per row"):
        start_table(design, np.zeros((2, 8)), [np.zeros((design.n_r + 1, 3))])
    with pytest.raises(ValueError, match="no point has a feasible QP"):
        start_table(design, np.zeros((2, 8)), [np.zeros((design.n_r + 1, 3))] * 2)   # at rest: in the MAS


def test_coverage_radius_stops_at_the_first_bin_where_the_hint_does_not_help():
    dist = np.arange(100, dtype=float)
    cold = np.full(100, 50)
    hinted = np.where(dist < 60, 10, 80)
    assert coverage_radius(dist, cold, hinted, bins=10) == 59.0
    assert coverage_radius(dist, cold, np.full(100, 60), bins=10) == 0.0
    assert coverage_radius(dist, cold, np.full(100, 1), bins=10) == 99.0
    worst = np.full(100, 10)
    worst[75] = 51                                           # better on average, worse in the worst case
    assert coverage_radius(dist, cold, worst, bins=10) == 69.0


# ------------------------------------------------------------------ the controller
def test_controller_first_step_uses_the_table_and_applies_the_same_inputs(design, small_table):
    """A closed loop replayed with and without the table: identical torques, fewer iterations at step 0."""
    x0, r0 = _first_point(design)
    ref = get_scenario("disturbance-vy").make_reference(design.settings.Ts)
    rng = np.random.default_rng(9)
    near = x0 + np.concatenate([np.zeros((20, 3)), rng.normal(0.0, 0.05, (20, 5))], axis=1)   # near the start
    settings = start_tables.CampaignSettings(n_c=10)
    xs, ps = start_tables.first_steps(settings, 40, 11)
    table = start_table(design, np.vstack([xs, near]), ps + [r0] * 20)
    plain, hinted = DualModeMPC(design), DualModeMPC(design, start_table=table)
    x = x0.copy()
    its = []
    for k in range(40):
        a, b = plain.step(x, ref.preview(k, design.n_r)), hinted.step(x, ref.preview(k, design.n_r))
        assert a.success and b.success
        np.testing.assert_allclose(b.u, a.u, atol=1e-9)
        its.append((a.iterations, b.iterations))
        x = design.A @ x + design.B @ a.u
    assert its[0][1] < its[0][0] / 2, its[0]
    plain.reset()
    hinted.reset()
    assert hinted.step(x0, ref.preview(0, design.n_r)).iterations == its[0][1]   # reset: the table again


def test_controller_rejects_a_table_of_another_design(design, small_table):
    other = design_controller(scenario_settings("step-y", n_c=5))
    with pytest.raises(ValueError, match="start_table has"):
        DualModeMPC(other, start_table=small_table)
    moved = dataclasses.replace(design, t=np.asarray(design.t) + 1e-3)       # same rows, other data
    with pytest.raises(ValueError, match="built for another design"):
        DualModeMPC(moved, start_table=small_table)
    np.testing.assert_array_equal(small_table.fingerprint, qp_fingerprint(design))


# ------------------------------------------------------------------ the campaign's table (cached)
def test_campaign_start_table_is_cached_and_identical_on_reload(tmp_path, monkeypatch):
    monkeypatch.setenv("CMDLIB_CACHE_DIR", str(tmp_path))
    first = start_tables.campaign_start_table(5, points=30, seed=3)
    again = start_tables.campaign_start_table(5, points=30, seed=3)
    assert list((tmp_path / start_tables.NAMESPACE).iterdir())
    for name in ("points", "scale", "active", "pose_states"):
        np.testing.assert_array_equal(getattr(again, name), getattr(first, name))
    assert again.radius == first.radius and "30 campaign draws" in first.source
    with pytest.raises(ValueError, match="points must be an integer >= 1"):
        start_tables.campaign_start_table(5, points=0)


def test_first_step_comparison_rows():
    rows = first_step_comparison(n_c=(5,), scenarios=("disturbance-vy",), repeats=1)
    (row,) = rows
    assert row["first QP at"] == 0
    assert row["first QP it. (table)"] < row["first QP it. (empty)"]
    assert row["worst ratio"] > 0


# ------------------------------------------------------------------ the command line
def test_bench_start_table_flag_reaches_the_config_and_the_replay():
    from cmdlib.analysis import benchmark, timing
    from cmdlib.cli import bench as cli_bench
    from cmdlib.cli.common import ArgumentParser

    parser = ArgumentParser(prog="cmdlib")
    cli_bench.add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["bench", "--start-table", "--nc", "5"])
    config = cli_bench.config_from_args(args)
    assert config.start_table is True and "--start-table" in cli_bench.argv(args)
    tiny = timing.BenchConfig(name="t", scenarios=("disturbance-vy",), n_c=(5,), backends=("daqp",), repeats=1,
                              max_steps=3, plant="linear", one_off=False)
    plain = benchmark.run_benchmark(tiny)
    hinted = benchmark.run_benchmark(dataclasses.replace(tiny, start_table=True))
    it = lambda rep: rep.records[0]["iterations_max"]      # noqa: E731  (step 0 is the largest here)
    assert hinted.config.start_table and it(hinted) < it(plain)


def test_certify_start_table_is_recorded():
    from cmdlib.analysis import certify as cert

    rep = cert.certify(5, 20, seed=1, thin=2, chains=4, adversarial_starts=1, adversarial_steps=1,
                       calibration_points=2, repeats=1, start_table=True)
    table = rep["settings"]["start_table"]
    assert table["points"] > 0 and table["radius"] >= 0 and "campaign draws" in table["source"]
    assert cert.certify(5, 20, seed=1, thin=2, chains=4, adversarial_starts=1, adversarial_steps=1,
                        calibration_points=2, repeats=1)["settings"]["start_table"] is None
