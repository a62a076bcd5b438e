"""Tests of navigation (Section VI): maps, the planner, the MPC driving the plan, the CLI.

Independent routes: the plan's primitives are re-checked against the obstacles with shapely
directly (each move's swept hull, each turn's sampled footprints), the run's footprint at every
sample is intersected with the obstacles directly (beside :func:`footprint_clearance`'s hulls),
and :func:`footprint_clearance` is shown to find a collision on a path through a wall. The
hostile maps of issue 19 (deep nesting, huge polygons and descriptions, 1e308 coordinates, no
boundary, zero clearance) are built in ``tmp_path`` and checked in-process; two subprocesses
time the command line's answer to a bad map.
"""

from __future__ import annotations

import copy
import json
import math
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import shapely

from cmdlib import cli
from cmdlib.analysis import navigation as nv
from cmdlib.analysis import maps
from cmdlib.analysis.maps import Footprint, MapError, load_map, parse_map, random_map
from cmdlib.analysis.planner import (AXIS_HEADING_OFFSET, NEIGHBOURS, NoPathError, plan_path, planner_nodes,
                                     planning_benchmark, turn_is_free)
from cmdlib.cli import navigate as navigate_cli
from cmdlib.closedloop import Reference, input_violation
from cmdlib.controller import INPUT_LIMIT_TOL, design_controller, paper_settings
from cmdlib.plots import navigation as nav_plots

MAPS = Path(__file__).resolve().parent.parent / "data" / "maps"


@pytest.fixture(scope="module")
def design():
    return design_controller(paper_settings())


@pytest.fixture(scope="module")
def doorway():
    return load_map(MAPS / "doorway.json")


@pytest.fixture(scope="module")
def doorway_data():
    return json.loads((MAPS / "doorway.json").read_text())


# --------------------------------------------------------------------------- maps
def test_example_maps_load_and_their_doorways_are_narrower_than_the_robot():
    for path in sorted(MAPS.glob("*.json")):
        nav = load_map(path)
        assert nav.footprint.length == pytest.approx(0.24)           # 0.21 m between the wheels + one wheel
        assert nav.footprint.depth + 2 * nav.clearance <= 0.2 < nav.footprint.length
        again = parse_map(json.loads(json.dumps(nav.to_dict())))         # the plain data round-trips
        assert again.footprint == nav.footprint and np.array_equal(again.start, nav.start)
        assert [n for n, _ in again.obstacles] == [n for n, _ in nav.obstacles]
    assert Footprint.from_robot().length == pytest.approx(2 * 0.105 + 0.03)


def test_footprint_corners_and_swept_hull():
    fp = Footprint(length=0.4, depth=0.1)
    c = fp.corners([1.0, 2.0, 0.0])[0]
    np.testing.assert_allclose(c.min(axis=0), [0.8, 1.95])
    np.testing.assert_allclose(c.max(axis=0), [1.2, 2.05])
    c90 = fp.corners([0.0, 0.0, math.pi / 2])[0]
    np.testing.assert_allclose(np.ptp(c90, axis=0), [0.1, 0.4], atol=1e-12)   # length along body x
    hull = fp.swept([[0, 0, 0]], [[1.0, 0, 0]])[0]
    assert hull.area == pytest.approx(1.4 * 0.1)                  # sideways: long and thin
    hull = fp.swept([[0, 0, math.pi / 2]], [[1.0, 0, math.pi / 2]])[0]
    assert hull.area == pytest.approx(0.1 * 0.4 + 1.0 * 0.4)      # forward: presents the length
    assert fp.circumradius == pytest.approx(0.5 * math.hypot(0.4, 0.1))


def _bad(data, **changes):
    d = copy.deepcopy(data)
    for key, value in changes.items():
        if key == "extra_obstacle":
            d["obstacles"].append(value)
        else:
            d[key] = value
    return d


@pytest.mark.parametrize("change, needle", [
    ({"extra_obstacle": {"name": "bowtie", "polygon": [[1, 0.2], [1.3, 0.5], [1.3, 0.2], [1, 0.5]]}},
     "'bowtie'.*not a simple polygon: Self-intersection"),
    ({"start": [1.2, 1.8, 0.0]}, "start \\(1.2, 1.8\\) lies inside obstacle 'table'"),
    ({"goal": [3.95, 0.52, 0.0]}, "footprint at the goal pose .* overlaps obstacle 'cabinet'"),
    ({"goal": [6.0, 1.0, 0.0]}, "goal \\(6, 1\\) lies outside the boundary"),
    ({"extra_obstacle": {"polygon": [[1, 1], [2, 2]]}}, "at least 3 distinct points"),
    ({"extra_obstacle": {"polygon": [[1, 1], [2, "a"], [3, 3]]}}, "must be a number"),
    ({"start": [0.6, 0.5]}, "start must be a pose"),
    ({"colour": "red"}, "unknown map keys \\['colour'\\]"),
    ({"clearance": -0.1}, "clearance must be >= 0"),
    ({"robot": {"depth": 0.1, "length": 0.3, "wheel_width": 0.03}}, "either length or"),
])
def test_bad_maps_give_one_clear_error(doorway_data, change, needle):
    with pytest.raises(MapError, match=needle):
        parse_map(_bad(doorway_data, **change))


def test_load_map_reports_invalid_json(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text('{"obstacles": [}')
    with pytest.raises(MapError, match="broken.json: not valid JSON.*line 1"):
        load_map(path)


def _short_error(call) -> str:
    """The MapError of ``call()``: one line, short."""
    with pytest.raises(MapError) as info:
        call()
    message = str(info.value)
    assert "\n" not in message and len(message) <= 200, message[:300]
    return message


class _Untouchable(list):
    """A polygon whose points fail the test when read: its length is all a check may look at."""

    def __iter__(self):
        pytest.fail("the points of an over-long polygon were read")

    def __getitem__(self, index):
        pytest.fail("the points of an over-long polygon were read")


def test_an_over_long_polygon_is_refused_before_its_points_are_read(doorway_data):
    """The size is checked first: a 3-million-point polygon answers without looking at a point."""
    huge = _Untouchable([[0, 0]] * 3_000_000)
    message = _short_error(lambda: parse_map(_bad(doorway_data, extra_obstacle={"polygon": huge})))
    assert "has 3000000 points, more than 10000" in message


@pytest.mark.parametrize("text, needle", [
    ("[" * 200_000, "nesting 200000 levels deep, more than the 5"),       # was a RecursionError
    ("[" * 900 + "]" * 900, "nesting 900 levels deep"),                     # was a 1,919-character line
    ('{"obstacles": [{"polygon": [[[0]]]}]}', "nesting 6 levels deep"),
    ('{"name": "[[[[[[[[", "obstacles": [], "start": [0, 0, 0], "goal": [1, 1, 0]}', "no 'boundary'"),  # in a string
    ("[[0,0]," * 3_000_000, "larger than 16777216 bytes"),                 # 3 million points: was 39 s
    ('{"start": [' + "9" * 5000 + ", 0, 0]}", "not a usable JSON document: Exceeds the limit"),
    (b"\xff\xfe{}", "not UTF-8"),
])
def test_hostile_map_files_answer_with_one_short_line(tmp_path, text, needle):
    path = tmp_path / "hostile.json"
    (path.write_bytes if isinstance(text, bytes) else path.write_text)(text)
    assert needle in _short_error(lambda: load_map(path))


@pytest.mark.parametrize("change, needle", [
    ({"start": [1e308, 0.5, 0.0]}, "start[0] must be a finite number within +-10000, got 1e+308"),
    ({"clearance": 1e308}, "clearance must be a finite number within"),
    ({"goal": [4.4, 0.7, 1e5]}, "goal[2] must be a finite number within +-6.28319"),
    ({"start": [float("nan"), 0.5, 0.0]}, "start[0] must be a finite number"),
    ({"robot": {"depth": 10**400}}, "robot.depth must be a finite number within"),
    ({"description": "x" * 50_000_000}, "description has 50000000 characters, more than 10000: 'xxx"),
    ({"name": ["a"] * 10**6}, "name must be a string, got ['a', 'a', 'a', 'a', ...]"),
    ({"extra_obstacle": {"name": "huge", "polygon": [[i * 1e-3, (i % 2) * 1e-3] for i in range(100_000)]}},
     "obstacle 'huge' (obstacles[5].polygon) has 100000 points, more than 10000"),
    ({"extra_obstacle": {"polygon": [[0, 0]] * 3_000_000}}, "has 3000000 points, more than 10000"),
    ({"extra_obstacle": {"polygon": [[1, 1], [2, [2] * 10**5], [3, 3]]}}, "[1][1] must be a number, got [2, 2, 2, 2"),
])
def test_maps_beyond_a_floor_plan_are_refused_with_a_short_excerpt(doorway_data, change, needle):
    assert needle in _short_error(lambda: parse_map(_bad(doorway_data, **change)))


def test_limits_on_counts_of_obstacles_and_vertices(doorway_data):
    box = [[4.6, 3.0], [4.7, 3.0], [4.7, 3.1]]
    many = _bad(doorway_data, obstacles=[{"polygon": box}] * (maps.MAX_OBSTACLES + 1))
    assert "more than 20000" in _short_error(lambda: parse_map(many))
    ring = [[4.6 + 1e-5 * k, 3.0 + 1e-5 * (k % 2)] for k in range(9_000)]
    heavy = _bad(doorway_data, obstacles=[{"polygon": ring}] * 12)
    assert "more than 100000 vertices in all (reached at obstacles[11])" in _short_error(lambda: parse_map(heavy))


def test_the_boundary_is_given_or_declared_absent(doorway_data, tmp_path):
    missing = {k: v for k, v in doorway_data.items() if k != "boundary"}
    assert "no 'boundary'" in _short_error(lambda: parse_map(missing))
    open_space = parse_map(_bad(doorway_data, boundary=None))
    assert open_space.boundary is None and "outside" not in dict(open_space.obstacle_shapes())
    assert parse_map(open_space.to_dict()).boundary is None          # round-trips as null
    path = tmp_path / "open.json"
    path.write_text(json.dumps(open_space.to_dict()))
    assert load_map(path).boundary is None
    _check_plan(open_space, plan_path(open_space))


# --------------------------------------------------------------------------- planner
def _check_plan(nav, plan):
    """Every primitive re-checked with shapely; every move along one body axis."""
    union = shapely.unary_union([g for _, g in nav.obstacle_shapes()])
    np.testing.assert_allclose(plan.waypoints[0], nav.start)
    np.testing.assert_allclose(plan.waypoints[-1, :2], nav.goal[:2])
    assert math.remainder(plan.waypoints[-1, 2] - nav.goal[2], math.pi) == pytest.approx(0.0, abs=1e-9)
    for s in plan.steps:
        if s.kind == "move":
            theta = math.atan2(s.end[1] - s.start[1], s.end[0] - s.start[0])
            assert math.remainder(s.start[2] - theta - AXIS_HEADING_OFFSET[s.axis], math.pi) == \
                pytest.approx(0.0, abs=1e-9)
            assert s.start[2] == s.end[2]
            rects = nav.footprint.polygons(np.linspace(s.start, s.end, 50))
            assert shapely.distance(shapely.unary_union(rects), union) >= nav.clearance * (1 - 1e-6)
        else:
            assert s.start[:2] == s.end[:2]
            assert abs(s.amount) <= math.pi / 2 + 1e-9
            phis = np.linspace(s.start[2], s.end[2], 90)
            poses = np.column_stack([np.full(90, s.start[0]), np.full(90, s.start[1]), phis])
            assert shapely.distance(shapely.unary_union(nav.footprint.polygons(poses)), union) >= \
                nav.clearance * (1 - 1e-6)


def _crosses_doorway(plan) -> list:
    """Moves that cross the wall at x = 2.5 between y = 1.0 and 1.2 (the doorway)."""
    out = []
    for s in plan.steps:
        if s.kind == "move" and (s.start[0] - 2.5) * (s.end[0] - 2.5) < 0:
            y = s.start[1] + (2.5 - s.start[0]) * (s.end[1] - s.start[1]) / (s.end[0] - s.start[0])
            if 1.0 < y < 1.2:
                out.append(s)
    return out


def test_cmd_plan_passes_the_doorway_sideways_and_twip_plan_goes_round(doorway):
    cmd = plan_path(doorway, mode="cmd")
    twip = plan_path(doorway, mode="twip")
    _check_plan(doorway, cmd)
    _check_plan(doorway, twip)
    through = _crosses_doorway(cmd)
    assert len(through) == 1 and through[0].axis == "sideways"
    assert math.remainder(through[0].start[2], math.pi) == pytest.approx(0.0, abs=1e-9)   # wheel axis along x
    assert not _crosses_doorway(twip)
    assert all(s.axis == "forward" for s in twip.steps if s.kind == "move")
    assert twip.length > 1.5 * cmd.length and twip.estimated_time > cmd.estimated_time
    assert len(cmd.waypoints) <= 12                                  # a few waypoints


def test_no_path_is_a_clear_error(doorway_data):
    storeroom = load_map(MAPS / "storeroom.json")
    _check_plan(storeroom, plan_path(storeroom, mode="cmd"))
    with pytest.raises(NoPathError, match="forward moves only"):
        plan_path(storeroom, mode="twip")
    cage = [{"name": f"cage {k}", "polygon": p} for k, p in enumerate((
        [[4.0, 0.3], [4.05, 0.3], [4.05, 1.1], [4.0, 1.1]], [[4.75, 0.3], [4.8, 0.3], [4.8, 1.1], [4.75, 1.1]],
        [[4.0, 0.25], [4.8, 0.25], [4.8, 0.3], [4.0, 0.3]], [[4.0, 1.1], [4.8, 1.1], [4.8, 1.15], [4.0, 1.15]]))]
    d = copy.deepcopy(doorway_data)
    d["obstacles"] += cage
    with pytest.raises(NoPathError, match="no collision-free path.*'doorway'"):
        plan_path(parse_map(d))
    with pytest.raises(ValueError, match="mode"):
        plan_path(storeroom, mode="car")


def test_is_clear_is_the_obstacle_distance_against_the_clearance(doorway):
    # touching (an edge on the wall), overlapping, 1 mm and 5 cm away, and far away; the doorway's
    # walls are at x = 2.45 .. 2.55
    probes = shapely.box(np.array([2.35, 2.4, 2.349, 2.30, 1.0]), 0.2, np.array([2.45, 2.5, 2.449, 2.40, 1.1]), 0.3)
    d = doorway.obstacle_distance(probes)
    np.testing.assert_allclose(d, [0.0, 0.0, 0.001, 0.05, 0.2], atol=1e-12)   # the last: the outside
    for clearance in (0.0, 0.001, 0.04, 0.05):
        assert np.array_equal(doorway.is_clear(probes, clearance), d > clearance * (1 - maps.CLEARANCE_RTOL))
    assert not doorway.is_clear(probes[:1], 0.0)[0]                   # touching is never clear
    hulls = doorway.footprint.swept(np.column_stack([np.linspace(2.0, 2.3, 40), np.full(40, 0.5), np.zeros(40)]),
                                    np.column_stack([np.linspace(2.1, 2.5, 40), np.full(40, 0.5), np.zeros(40)]))
    d = doorway.obstacle_distance(hulls)
    assert np.array_equal(doorway.is_clear(hulls, 0.04), d > 0.04 * (1 - maps.CLEARANCE_RTOL))
    union = shapely.unary_union([g for _, g in doorway.obstacle_shapes()])
    np.testing.assert_allclose(d, shapely.distance(hulls, union), atol=1e-15)    # as the obstacles' union


def _gap_map(gap: float) -> maps.NavigationMap:
    """A wall across the room with a gap of ``gap`` m at y = 1.0 and a 0.5 m opening at the top."""
    return parse_map({"name": "gap", "boundary": [[0, 0], [5, 0], [5, 3], [0, 3]],
                      "obstacles": [{"name": "wall south", "polygon": [[2.45, 0], [2.55, 0], [2.55, 1.0], [2.45, 1.0]]},
                                    {"name": "wall north",
                                     "polygon": [[2.45, 1.0 + gap], [2.55, 1.0 + gap], [2.55, 2.5], [2.45, 2.5]]}],
                      "start": [0.6, 0.5, 0.0], "goal": [4.4, 0.5, 0.0], "clearance": 0.0,
                      "robot": {"wheel_spacing": 0.21, "wheel_width": 0.03, "depth": 0.10}})


def _plan_as_run(plan) -> SimpleNamespace:
    """The plan's poses as a run for footprint_clearance: 20 samples a move, the planner's 2-degree turn steps."""
    poses = []
    for s in plan.steps:
        if s.kind == "move":
            poses.append(np.linspace(s.start, s.end, 20))
        else:
            n = max(1, math.ceil(abs(s.amount) / math.radians(2.0)))
            poses.append(np.column_stack([np.full(n + 1, s.start[0]), np.full(n + 1, s.start[1]),
                                          np.linspace(s.start[2], s.end[2], n + 1)]))
    x = np.zeros((sum(len(p) for p in poses), 8))
    x[:, :3] = np.vstack(poses)
    return SimpleNamespace(x=x, x_end=x[-1])


@pytest.mark.parametrize("gap, through", [(0.10, False), (0.14, True)])
def test_zero_clearance_plans_never_touch(gap, through):
    # issue 19: with clearance 0 the planner took a 0.10 m gap (the robot's depth; the old planner even
    # drove through the wall) that the run's footprint check then reported as touching
    nav = _gap_map(gap)
    plan = plan_path(nav)
    _check_plan(nav, plan)
    assert nv.footprint_clearance(nav, _plan_as_run(plan)).min() > 0.0    # the check's own definition
    assert (plan.waypoints[:, 1].max() < 1.2) == through                    # the gap, or round the top


def test_planning_scales_with_the_obstacles():
    nav = random_map(400, seed=1)
    assert len(nav.obstacles) == 400 and random_map(400, seed=1).to_dict() == nav.to_dict()   # seeded
    plan = plan_path(nav)
    _check_plan(nav, plan)
    n_nodes = 2 + len(planner_nodes(nav))
    assert n_nodes > 4 * NEIGHBOURS                      # the candidate pairs are not all the pairs ...
    assert plan.n_edges < 1.5 * (NEIGHBOURS + 6) * n_nodes  # ... but about NEIGHBOURS (and Delaunay) per node


def test_planning_benchmark_rows():
    rows = planning_benchmark([0, 30], seed=2)
    assert [r["obstacles"] for r in rows] == [0, 30]
    assert all(r["planning time (s)"] > 0 and r["map check (s)"] > 0 and r["waypoints"] >= 1 for r in rows)
    assert rows[1]["nodes"] > rows[0]["nodes"] == 2 + len(planner_nodes(random_map(0, seed=2)))
    import matplotlib.pyplot as plt

    drawn = nav_plots.plot_planning_times({"here": rows}, targets={30: 1.0})
    line, target = drawn.artists["time"]
    assert list(line.get_xdata()) == [30] and list(target.get_ydata()) == [1.0]     # the empty map is left out
    plt.close(drawn.figure)


def test_turn_check_sees_a_nearby_wall(doorway):
    # at the doorway's centre the footprint fits sideways but cannot turn
    assert turn_is_free(doorway, (2.5, 1.1), 0.0, 0.0)
    assert not turn_is_free(doorway, (2.5, 1.1), 0.0, math.pi / 2)
    assert turn_is_free(doorway, (1.0, 0.7), 0.0, math.pi / 2)


# --------------------------------------------------------------------------- closed loop
def test_primitive_times_and_schedule(design, doorway):
    t_short = nv.primitive_time(design, "move", "forward", 0.3)
    t_long = nv.primitive_time(design, "move", "forward", 1.5)
    assert 0 < t_short < t_long
    plan = plan_path(doorway)
    dwell = nv.waypoint_schedule(design, plan)
    Ts = design.settings.Ts
    assert dwell.shape == (len(plan.steps),)
    np.testing.assert_allclose(dwell / Ts, np.round(dwell / Ts), atol=1e-9)
    assert np.all(dwell >= (design.n_r + 1) * Ts)


@pytest.fixture(scope="module")
def doorway_run(design, doorway):
    return nv.navigate(doorway, design=design)


def test_the_mpc_drives_the_doorway_plan_with_positive_clearance(doorway_run, doorway):
    run = doorway_run
    res = run.result
    s = run.summary()
    assert res.settings["plant"] == "nonlinear"
    assert not res.health.fell and res.health.n_qp_failures == 0
    assert input_violation(res) <= INPUT_LIMIT_TOL and res.health.n_clipped == 0     # before the safety clip
    assert 0.0 < run.min_clearance == s["min_clearance"] and not s["collision"]
    assert all(a is not None for a in run.arrivals) and s["n_missed_waypoints"] == 0
    assert np.all(np.diff(run.arrivals) > 0)
    assert s["time_to_goal"] is not None and s["time_to_goal"] <= res.t[-1]
    # independent route: every sampled footprint against the obstacles, directly
    union = shapely.unary_union([g for _, g in doorway.obstacle_shapes()])
    rects = doorway.footprint.polygons(res.x[:, :3])
    assert not np.any(shapely.intersects(rects, union))
    assert shapely.distance(rects, union).min() >= run.min_clearance - 1e-12
    # the reference is the sparse waypoints only, piecewise constant
    assert {tuple(r) for r in res.ref} <= {tuple(w) for w in run.plan.waypoints[1:]}


def test_figures_and_the_offline_animation(doorway_run):
    import matplotlib.pyplot as plt

    drawn = nav_plots.plot_navigation(doorway_run)
    cross = [a for a in drawn.artists["map"] if getattr(a, "get_label", lambda: "")().startswith("least clearance")]
    k = int(np.argmin(doorway_run.clearance))
    np.testing.assert_allclose(cross[0].get_xydata()[0], doorway_run.result.x[k, :2])
    plt.close(drawn.figure)
    html = nav_plots.navigation_animation_html(doorway_run, n_frames=4)
    assert html.count("data:image/png;base64,") == 4             # frames embedded
    assert "http" not in html and "fa fa-" not in html           # nothing fetched: plays offline
    with pytest.raises(ValueError, match="still needs"):
        nav_plots.offline_jshtml('<img src="https://example.org/x.png">')


def test_footprint_clearance_finds_a_collision(doorway):
    t = np.arange(40) * 0.035
    x = np.zeros((40, 8))
    x[:, 0] = np.linspace(2.0, 3.0, 40)          # straight through the wall, forward-facing
    x[:, 1] = 0.5
    fake = SimpleNamespace(x=x, x_end=x[-1])
    c = nv.footprint_clearance(doorway, fake)
    assert c.shape == t.shape and c.min() == 0.0 and c.max() > 0.0


def test_mode_comparison_reports_time_and_no_path(design, doorway, doorway_run):
    rows, runs = nv.mode_comparison_rows(doorway, design, runs={"cmd": doorway_run})
    assert runs["cmd"] is doorway_run
    cmd, twip = rows
    assert twip["time to goal (s)"] > cmd["time to goal (s)"] > 0
    assert twip["min clearance (m)"] > 0
    rows, runs = nv.mode_comparison_rows(load_map(MAPS / "storeroom.json"), design)
    assert runs["cmd"].min_clearance > 0 and runs["cmd"].time_to_goal is not None
    cmd_run = runs["cmd"].result
    assert input_violation(cmd_run) <= INPUT_LIMIT_TOL and cmd_run.health.n_clipped == 0 and not cmd_run.health.fell
    assert isinstance(runs["twip"], NoPathError) and "no path" in rows[1]["note"]


def test_tangent_heading_reference_follows_a_circle():
    k = np.arange(200)
    s = 2 * np.pi * k / 200
    ref = Reference(np.column_stack([np.cos(s), np.sin(s), np.zeros(200)]), Ts=0.035)
    side = nv.tangent_heading_reference(ref, 0.0)
    np.testing.assert_allclose(side.values[1:-1, 2], s[1:-1] + np.pi / 2, atol=1e-12)
    fwd = nv.tangent_heading_reference(ref)
    np.testing.assert_allclose(fwd.values[1:-1, 2], s[1:-1], atol=1e-12)
    assert np.all(np.diff(fwd.values[:, 2]) > 0)            # unwrapped: turns continuously


# --------------------------------------------------------------------------- command line
@pytest.fixture()
def with_navigate():
    assert "navigate" in cli.COMMANDS


def test_cli_navigate_writes_plan_and_time_series(with_navigate, tmp_path, capsys):
    out = tmp_path / "nav"
    assert cli.main(["navigate", str(MAPS / "doorway.json"), "--out", str(out)]) == 0
    with np.load(out / "timeseries.npz") as npz:
        assert {"t", "x", "u", "ref"} <= set(npz.files)
        excess = float(np.max(npz["excess"]))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["navigation"]["input_violation"] == excess <= INPUT_LIMIT_TOL     # exit 0: before the clip
    assert summary["navigation"]["n_clipped"] == summary["n_clipped"] == 0
    assert summary["navigation"]["min_clearance"] > 0 and summary["plan_file"] == "plan.json"
    plan = json.loads((out / "plan.json").read_text())
    assert plan["plan"]["mode"] == "cmd" and len(plan["dwell"]) == len(plan["plan"]["steps"])
    assert "min clearance" in capsys.readouterr().out


@pytest.mark.parametrize("make, needle", [
    (lambda d: d["obstacles"].append({"name": "bowtie", "polygon": [[1, 0.2], [1.3, 0.5], [1.3, 0.2], [1, 0.5]]}),
     "Self-intersection"),
    (lambda d: d.__setitem__("start", [1.2, 1.8, 0.0]), "inside obstacle 'table'"),
    (None, "no collision-free path"),
])
def test_cli_navigate_bad_maps_exit_2_with_one_line(with_navigate, tmp_path, capsys, doorway_data, make, needle):
    if make is None:
        path, extra = MAPS / "storeroom.json", ["--mode", "twip"]
    else:
        d = copy.deepcopy(doorway_data)
        make(d)
        path, extra = tmp_path / "bad.json", []
        path.write_text(json.dumps(d))
    out = tmp_path / "out"
    assert cli.main(["navigate", str(path), *extra, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("cmdlib navigate: error:") and needle in err[0]
    assert not out.exists()


def test_cli_navigate_benchmark_writes_the_timings(with_navigate, tmp_path, capsys):
    assert cli.main(["navigate", "--benchmark", "0", "20", "--out", str(tmp_path / "b")]) == 0
    record = json.loads((tmp_path / "b" / navigate_cli.BENCHMARK_NAME).read_text())
    assert [r["obstacles"] for r in record["rows"]] == [0, 20] and "load_average" in record["machine"]
    assert record["command"].startswith("python -m cmdlib navigate --benchmark 0 20 --seed 0")
    assert "20 obstacles: planned in" in capsys.readouterr().out
    assert cli.main(["navigate", "--out", str(tmp_path / "c")]) == 2                      # neither a map ...
    assert cli.main(["navigate", str(MAPS / "doorway.json"), "--benchmark", "5", "--out", str(tmp_path / "c")]) == 2
    assert "not both" in capsys.readouterr().err and not (tmp_path / "c").exists()


@pytest.mark.parametrize("content, needle", [
    ("[" * 200_000, "nesting 200000 levels deep"),                        # the schema: no numpy needed
    (None, "goal (1.2, 1.8) lies inside obstacle 'table'"),               # the geometry: shapely
])
def test_cli_answers_a_bad_map_before_any_heavy_import(tmp_path, doorway_data, content, needle):
    """The map is checked before the planner, the controller or the closed loop is imported (numpy
    too, for a file that fails its schema): what makes a bad map's answer fast (0.1-0.3 s here; the
    navigation chapter's benchmark and the README give the measurements)."""
    path = tmp_path / "bad.json"
    path.write_text(content if content is not None else json.dumps(_bad(doorway_data, goal=[1.2, 1.8, 0.0])))
    out = tmp_path / "out"
    probe = ("import sys\nfrom cmdlib.cli import main\nrc = main(['navigate', sys.argv[1], '--out', sys.argv[2]])\n"
             "heavy = ('numpy', 'scipy', 'cmdlib.controller', 'cmdlib.closedloop', 'cmdlib.analysis.planner')\n"
             "print(rc, *sorted(m for m in heavy if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", probe, str(path), str(out)], capture_output=True, text=True,
                          timeout=120, env=dict(os.environ))
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and needle in err[0], proc.stderr[-500:]
    rc, *imported = proc.stdout.split()
    assert rc == "2" and imported == ([] if content is not None else ["numpy"]), proc.stdout
    assert not out.exists()
