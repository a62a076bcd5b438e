"""Tests of the feasibility analysis (Sections III-D, III-G, III-H), each against another route.

Modules: :mod:`cmdlib.analysis.feasibility`, :mod:`cmdlib.analysis.mcas`,
:mod:`cmdlib.analysis.sections`, :mod:`cmdlib.analysis.ni_study` and the ``section`` command
(:mod:`cmdlib.cli.section`).

Sections are checked with the controller's own QP (cmdlib.qp), not with the LPs that built
them; the polygon against the paper's grid method; the implied lean (39) and the largest step
against closed-loop runs and QP bisection; the free-slack elimination against an LP that keeps
the slacks as free variables.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from types import SimpleNamespace

import types

import numpy as np
import pytest

from cmdlib import sets
from cmdlib.analysis import feasibility as fz
from cmdlib.analysis import mcas
from cmdlib.analysis import sections as sx
from cmdlib.analysis.mcas import box_coverage, grid_section, mcas_section
from cmdlib.analysis.ni_study import constraint_recovery_time
from cmdlib.cli.common import CLIError
from cmdlib.cli.section import parse_through
from cmdlib.closedloop import simulate
from cmdlib.controller import DualModeMPC, design_controller, fig5_settings, fig6_settings
from cmdlib.model import STATE_NAMES
from cmdlib.paper import FIGURE_N_C, SECTION_V_Y_RANGE

SCALE = np.array([3.0, 0.4])


@pytest.fixture(scope="module")
def designs():
    """Fig 5 designs at n_c = 1, 2, 4 and Fig 6 at n_c = 2 (MAS cached on disk)."""
    out = {n: design_controller(fig5_settings(n)) for n in (1, 2, 4)}
    out["fig6-2"] = design_controller(fig6_settings(2))
    return out


THROUGH = {"origin": None, "tdot4": {"theta_p_dot": 4.0}}


@pytest.fixture(scope="module")
def sections(designs):
    out = {(n, thr, "free"): mcas_section(designs[n], through=THROUGH[thr])
           for n in (1, 2, 4) for thr in THROUGH}
    out[(2, "origin", "zero")] = mcas_section(designs[2], slack="zero")
    out[("fig6-2", "origin", "free")] = mcas_section(designs["fig6-2"])
    return out


def _state(v_y, theta_p, through=None):
    x = np.zeros(8)
    x[5], x[3] = v_y, theta_p
    for name, value in (through or {}).items():
        x[STATE_NAMES.index(name)] = value
    return x


def _edges(V):
    """Outward unit normals and midpoints of a counter-clockwise polygon (scaled coordinates)."""
    W = V / SCALE
    E = np.roll(W, -1, axis=0) - W
    N = np.column_stack([E[:, 1], -E[:, 0]])
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    return N, W + 0.5 * E


def _inside(V, p, tol):
    """Point p (unscaled) inside the convex CCW polygon V, up to tol in scaled units."""
    N, M = _edges(V)
    return bool(np.all(np.einsum("ij,ij->i", N, p / SCALE - M) <= tol))


@pytest.mark.parametrize("case", [(1, "origin", "free"), (4, "origin", "free"), (4, "tdot4", "free"),
                                  (2, "origin", "zero"), ("fig6-2", "origin", "free")])
def test_points_just_inside_are_qp_feasible_and_just_outside_are_not(designs, sections, case):
    n, key, slack = case
    thr = THROUGH[key]
    sec = sections[(n, key, slack)]
    assert sec.converged and sec.bounded and not sec.empty and sec.vertices.shape[0] >= 4
    qp = fz.QPFeasibility(designs[n], slack=slack, backend="clarabel")
    V = sec.vertices
    centre = V.mean(axis=0)
    for v in V:  # vertices pulled 0.2 % towards the centre: inside
        assert qp.feasible(_state(*(centre + 0.998 * (v - centre)), thr)), v
    N, M = _edges(V)
    lengths = np.linalg.norm(np.roll(V / SCALE, -1, axis=0) - V / SCALE, axis=1)
    for nrm, mid in zip(N[lengths > 1e-3], M[lengths > 1e-3]):  # edge midpoints pushed 2e-3 outwards
        p = (mid + 2e-3 * nrm) * SCALE
        assert not qp.feasible(_state(*p, thr)), p


@pytest.mark.parametrize("case", [(2, "origin", "zero"), (1, "tdot4", "free")])
def test_polygon_support_matches_fresh_lps_in_every_direction(designs, sections, case):
    """Support function of the polygon vs one fresh LP per direction, 48 directions."""
    n, key, slack = case
    sec = sections[(n, key, slack)]
    poly = fz.feasibility_polyhedron(designs[n], ("v_y", "theta_p"), through=THROUGH[key], slack=slack)
    A = poly.A.copy()
    A[:, :2] *= SCALE
    W = sec.vertices / SCALE
    for th in np.linspace(0.0, 2 * np.pi, 48, endpoint=False):
        d = np.array([np.cos(th), np.sin(th)])
        c = np.zeros(A.shape[1])
        c[:2] = d
        true = sets.maximise_linear(c, A, poly.b)
        assert true.status == "optimal"
        assert -1e-9 <= true.value - np.max(W @ d) <= sec.tol + 1e-9, th


def test_sections_grow_monotonically_with_n_c(sections):
    for thr in THROUGH:
        prev = None
        for n in (1, 2, 4):
            sec = sections[(n, thr, "free")]
            if prev is not None:
                assert sec.area >= prev.area * (1 - 1e-6)
                for v in prev.vertices:
                    assert _inside(sec.vertices, v, 2 * sec.tol), (n, v)
            prev = sec
    assert sections[("fig6-2", "origin", "free")].area > sections[(2, "origin", "free")].area


def test_exact_polygon_agrees_with_the_grid_method(designs, sections):
    for n, key in ((2, "origin"), (4, "tdot4")):
        thr = THROUGH[key]
        sec = sections[(n, key, "free")]
        V = sec.vertices
        lo_v, hi_v = V[:, 0].min(), V[:, 0].max()
        grid = np.linspace(lo_v - 0.2, hi_v + 0.2, 41)
        g = grid_section(designs[n], grid, through=thr)
        assert g.n_lps >= 2 * int(np.sum(g.feasible))
        inside_range = (grid >= lo_v + 1e-3) & (grid <= hi_v - 1e-3)
        outside_range = (grid < lo_v - 3 * sec.scale[0] * sec.tol) | (grid > hi_v + 3 * sec.scale[0] * sec.tol)
        assert np.all(g.feasible[inside_range]) and not np.any(g.feasible[outside_range])
        for p1, lo, hi, ok in zip(g.p1, g.lo, g.hi, g.feasible):
            if not ok or not (lo_v <= p1 <= hi_v):
                continue
            for p2 in (lo, hi):  # each grid end point lies on the polygon's boundary, within tol
                W = np.array([p1, p2])
                N, M = _edges(V)
                dist = np.max(np.einsum("ij,ij->i", N, W / SCALE - M))
                assert -1e-7 <= dist <= sec.tol + 1e-7, (p1, p2, dist)


def test_free_slack_elimination_equals_an_lp_with_free_slack_variables(designs):
    d = designs[2]
    poly = fz.feasibility_polyhedron(d, ("v_y",))
    assert isinstance(poly, sets.Polytope) and poly.n_rows < d.F_w.shape[0]  # the softened rows are gone
    full_A = np.hstack([d.F_x[:, [5]], d.F_w])  # slacks kept as free LP variables
    for sign in (1.0, -1.0):
        c = np.zeros(poly.A.shape[1])
        c[0] = sign
        c_full = np.zeros(full_A.shape[1])
        c_full[0] = sign
        a = sets.maximise_linear(c, poly.A, poly.b)
        b = sets.maximise_linear(c_full, full_A, d.t)
        assert a.status == b.status == "optimal"
        assert a.value == pytest.approx(b.value, rel=1e-7, abs=1e-9)


def test_implied_lean_agrees_with_a_closed_loop_check(designs):
    d = designs[2]
    lim = fz.implied_limit(d, "theta_p")
    assert lim.status_upper == lim.status_lower == "optimal"
    assert lim.upper == pytest.approx(-lim.lower, rel=1e-6)  # symmetric constraints
    hard = fz.implied_limit(d, "theta_p", slack="zero")
    assert hard.upper < lim.upper
    tau = d.settings.limits.torque
    for factor, feasible in ((0.999, True), (1.001, False)):
        x0 = _state(0.0, factor * lim.upper)
        res = simulate(DualModeMPC(d, backend="daqp"), x0, np.zeros(3), 3.0, plant="linear")
        if feasible:  # the controller recovers from the largest feasible lean with every QP solved
            assert res.success.all() and not res.safe_action.any()
            assert np.abs(res.u).max() <= tau + 1e-9
            assert np.abs(res.x_end).max() < 1e-2
        else:
            assert not res.success[0] and res.safe_action[0]


def test_implied_limits_of_other_states_match_qp_feasibility(designs):
    d = designs[4]
    qp = fz.QPFeasibility(d)
    for state in ("v_x", "phi_dot", "v_y"):
        lim = fz.implied_limit(d, state, through={"theta_p": 0.05})
        i = STATE_NAMES.index(state)
        for value, ok in ((0.999 * lim.upper, True), (1.001 * lim.upper, False),
                          (0.999 * lim.lower, True), (1.001 * lim.lower, False)):
            x = np.zeros(8)
            x[3], x[i] = 0.05, value
            assert qp.feasible(x) is ok, (state, value)


@pytest.fixture(scope="module")
def no_c_inf():
    return design_controller(dataclasses.replace(fig5_settings(4), use_c_inf=False))


@pytest.mark.parametrize("preview", [True, False])
def test_largest_step_lp_agrees_with_qp_bisection(no_c_inf, designs, preview):
    lp = fz.max_step_translation(no_c_inf, "y", preview=preview)
    assert not lp.unbounded and not lp.use_c_inf and 0 < lp.value < 10
    qp = fz.max_step_translation_qp(no_c_inf, "y", preview=preview, tol=1e-7)
    assert qp == pytest.approx(lp.value, rel=1e-4, abs=1e-6)
    with_c_inf = fz.max_step_translation(designs[4], "y", preview=preview)
    assert with_c_inf.unbounded and with_c_inf.value == np.inf
    assert fz.max_step_translation_qp(designs[4], "y", preview=preview, upper=50.0) == 50.0


def test_expected_set_coverage_agrees_with_the_polygon(designs, sections):
    for key in ((4, "origin", "free"), ("fig6-2", "origin", "free")):
        sec = sections[key]
        corners = [np.array([a, b]) for a in (-3.0, 3.0) for b in (-0.4, 0.4)]
        assert fz.expected_set_covered(designs[key[0]]) == all(_inside(sec.vertices, c, 0.0) for c in corners)
        cov = box_coverage(sec.vertices, (3.0, 0.4))
        assert 0.0 < cov <= 1.0
    assert not fz.expected_set_covered(designs[1])


def test_constraint_recovery_time():
    t = np.arange(6) * 0.5
    x = np.zeros((6, 8))
    x[:, 5] = [2.0, 1.5, 0.9, 1.1, 0.5, 0.0]  # v_y: back inside at t = 2.0 for good
    res = SimpleNamespace(t=t, x=x, settings={"output_limits": {"theta_p": 0.3, "v_x": 1.0, "v_y": 1.0, "phi_dot": 4.0}})
    assert constraint_recovery_time(res) == 1.0  # end of the initial violation
    assert constraint_recovery_time(res, final=True) == 2.0
    x[-1, 3] = 0.4
    assert constraint_recovery_time(res, final=True) is None
    assert constraint_recovery_time(res, states=("v_y",), final=True) == 2.0
    x[:, 5] = 2.0
    assert constraint_recovery_time(res) is None


def test_validation_is_loud(designs):
    d = designs[1]
    with pytest.raises(ValueError, match="slack"):
        fz.feasibility_polyhedron(d, ("v_y",), slack="bounded")
    with pytest.raises(ValueError, match="free state"):
        fz.feasibility_polyhedron(d, ("speed",))
    with pytest.raises(ValueError, match="axis"):
        sx.SectionSpec(fig5_settings(1), through={"v_y": 1.0})
    with pytest.raises(ValueError, match="tol"):
        sx.SectionSpec(fig5_settings(1), tol=0.0)
    with pytest.raises(ValueError, match="figure"):
        fz.figure_settings("fig7", 4)
    with pytest.raises(CLIError, match="STATE=VALUE"):
        parse_through(["theta_p_dot"])
    assert parse_through(["theta_p_dot=4"]) == {"theta_p_dot": 4.0}


def test_section_command_line_writes_vertices(tmp_path):
    out = tmp_path / "s.json"
    proc = subprocess.run([sys.executable, "-m", "cmdlib", "section", "--settings", "fig5", "--nc", "2",
                           "--through", "theta_p_dot=4", "--json", str(out)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    V = np.array(data["vertices"])
    assert V.ndim == 2 and V.shape[1] == 2 and V.shape[0] >= 4
    assert data["through"] == {"theta_p_dot": 4.0} and data["n_c"] == 2 and data["converged"]
    ref = mcas_section(design_controller(fig5_settings(2)), through={"theta_p_dot": 4.0})
    assert data["area"] == pytest.approx(ref.area, rel=1e-9)
    bad = subprocess.run([sys.executable, "-m", "cmdlib", "section", "--settings", "fig5", "--nc", "2",
                          "--through", "v_y=1", "--json", str(out)], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("threshold, n_c_max, expected", [(7, 24, 7), (1, 24, 1), (17, 24, 17), (24, 24, 24),
                                                          (25, 24, None), (3, 3, 3)])
def test_smallest_covering_n_c_bisects_a_monotone_predicate(monkeypatch, threshold, n_c_max, expected):
    probes = []

    def fake(settings, **kw):
        probes.append(settings.n_c)
        return settings.n_c >= threshold

    monkeypatch.setattr(fz, "covers", fake)
    assert fz.smallest_covering_n_c("fig5", n_c_max=n_c_max) == expected
    assert len(probes) <= len(FIGURE_N_C) + 1 + int(np.ceil(np.log2(n_c_max))) + 1
    if expected is not None:
        assert expected in probes and (expected == 1 or expected - 1 in probes)


def test_bisect_is_one_search_on_three_scales():
    calls = []

    def above(threshold):
        return lambda v: calls.append(v) or v >= threshold

    assert fz.bisect(above(7), 24, 0, scale="integer") == 7
    assert fz.bisect(above(0.3), 1.0, 0.0, tol=1e-9) == pytest.approx(0.3, abs=1e-9)
    tau = fz.bisect(above(0.05), 0.8, 0.0125, tol=0.01, scale="log")
    assert 0.05 <= tau <= 0.05 * 1.01
    assert fz.bisect(lambda v: v <= 0.4, 0.0, 1.0, tol=1e-6) == pytest.approx(0.4, abs=1e-6)  # good below bad
    assert 24 not in calls and 0 not in calls  # the ends are given, never evaluated
    with pytest.raises(ValueError, match="scale"):
        fz.bisect(above(1), 2.0, 0.0, scale="cubic")


# --------------------------------------------------------------------------------------
# Library functions behind the notebook and the command line
# --------------------------------------------------------------------------------------
def test_box_coverage_of_known_polygons():
    half = (3.0, 0.4)
    box = np.array([[-3.0, -0.4], [3.0, -0.4], [3.0, 0.4], [-3.0, 0.4]])
    assert box_coverage(box, half) == pytest.approx(1.0)
    assert box_coverage(2 * box, half) == pytest.approx(1.0)  # a larger polygon covers it all
    right_half = np.array([[0.0, -1.0], [10.0, -1.0], [10.0, 1.0], [0.0, 1.0]])
    assert box_coverage(right_half, half) == pytest.approx(0.5)
    triangle = np.array([[-3.0, -0.4], [3.0, -0.4], [3.0, 0.4]])  # the lower-right half of the box
    assert box_coverage(triangle, half) == pytest.approx(0.5)
    assert box_coverage(np.array([[10.0, 0.0], [11.0, 0.0], [11.0, 1.0]]), half) == 0.0
    assert box_coverage(np.zeros((0, 2)), half) == 0.0


def test_v_y_grid_spans_the_authors_range():
    lo, hi = SECTION_V_Y_RANGE
    g = mcas.v_y_grid(0.01)
    assert g.shape == (int(round((hi - lo) / 0.01)) + 1,)
    assert g[0] == lo and g[-1] == pytest.approx(hi, abs=1e-12)
    np.testing.assert_allclose(np.diff(g), 0.01, rtol=1e-9)
    assert mcas.v_y_grid(2.5).tolist() == pytest.approx([-5.0, -2.5, 0.0, 2.5, 5.0])
    for bad in (0.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match="step"):
            mcas.v_y_grid(bad)


def test_code_version_covers_every_file_of_the_core_packages(tmp_path, monkeypatch):
    from cmdlib import cache
    assert cache.code_version(fz) == cache.code_version(fz)
    assert cache.code_version(fz, mcas) != cache.code_version(fz)
    before = cache.code_version(fz)
    # a copy of the package in which one file deep inside cmdlib/sets/ changes
    import shutil
    root = tmp_path / "cmdlib"
    shutil.copytree(cache._PACKAGE_DIR, root, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(cache, "_PACKAGE_DIR", root)
    assert cache.code_version(fz) == before
    (root / "sets" / "mas.py").write_text((root / "sets" / "mas.py").read_text() + "\n# edited\n")
    assert cache.code_version(fz) != before


def test_figure_sections_equal_direct_sections(sections):
    """The cached figure sweep returns the sections mcas_section computes directly, in order."""
    figs = sx.figure_sections(("fig5",), (1, 2), max_workers=1, progress=False)
    assert figs.n_c == (1, 2) and figs.labels == ["1", "2"]
    for k, n in enumerate((1, 2)):
        for hatched, key in ((False, "origin"), (True, "tdot4")):
            got = figs.sections("fig5", hatched=hatched)[k]
            want = sections[(n, key, "free")]
            np.testing.assert_array_equal(got.vertices, want.vertices)
            assert got.through == want.through
    assert figs.section_at("fig5", 2).area == sections[(2, "origin", "free")].area
    with pytest.raises(ValueError, match="n_c"):
        figs.section_at("fig5", 3)
    rows = figs.rows(["n_c", "through", "area"])
    assert [(r["figure"], r["n_c"], r["through"]) for r in rows] == [
        ("fig5", 1, "origin"), ("fig5", 1, "theta_p_dot = 4"), ("fig5", 2, "origin"), ("fig5", 2, "theta_p_dot = 4")]
    assert rows[2]["area"] == sections[(2, "origin", "free")].area


class _FakeResult:
    def __init__(self, n_c, area, covers=False):
        self.spec = SimpleNamespace(settings=SimpleNamespace(n_c=n_c))
        self.section = SimpleNamespace(area=area)
        self.covers = covers

    def row(self):
        return {"n_c": self.spec.settings.n_c, "R": 0.1, "area": self.section.area, "covers": self.covers}


def test_sweep_rows_put_every_sweep_in_one_table():
    sweeps = {"n_c": [_FakeResult(1, 1.0), _FakeResult(2, 2.0)], "R": [_FakeResult(4, 3.0)]}
    rows = sx.sweep_rows(sweeps, ["area"])
    assert rows == [{"swept": "n_c", "value": 1, "area": 1.0}, {"swept": "n_c", "value": 2, "area": 2.0},
                    {"swept": "R", "value": 0.1, "area": 3.0}]


@pytest.mark.parametrize("items, message", [
    (["theta_p_dot=4", "theta_p_dot=5"], "twice"),
    (["theta_p_dot=4", " theta_p_dot = 4"], "twice"),
    (["theta_p=0.1"], "section axis"),
    (["phi_dot=nan"], "finite"),
    (["phi_dot=inf"], "finite"),
    (["speed=1"], "state must be one of"),
    (["phi_dot=fast"], "not a number"),
])
def test_parse_through_rejects_bad_items(items, message):
    with pytest.raises(CLIError, match=message):
        parse_through(items)
    assert parse_through(["phi_dot=1", "theta_p_dot=-4"]) == {"phi_dot": 1.0, "theta_p_dot": -4.0}


@pytest.mark.parametrize("case", ["repeated", "nan-through", "nan-tol", "inf-tol", "zero-tol", "directory",
                                  "parent-is-file"])
def test_section_command_line_rejects_bad_input_before_any_work(tmp_path, monkeypatch, capsys, case):
    """One line on stderr, exit 2, nothing written; the output path is checked before the computation."""
    from cmdlib.cli import main
    from cmdlib.cli import section as cli_section

    def fail(*a, **kw):
        raise AssertionError("computed although the input is bad")

    monkeypatch.setattr(cli_section, "sections", types.SimpleNamespace(section_report=fail))
    out = tmp_path / "s.json"
    (tmp_path / "file").write_text("x")
    args = {"repeated": ["--through", "theta_p_dot=4", "--through", "theta_p_dot=4", "--json", str(out)],
            "nan-through": ["--through", "theta_p_dot=nan", "--json", str(out)],
            "nan-tol": ["--tol", "nan", "--json", str(out)],
            "inf-tol": ["--tol", "inf", "--json", str(out)],
            "zero-tol": ["--tol", "0", "--json", str(out)],
            "directory": ["--json", str(tmp_path)],
            "parent-is-file": ["--json", str(tmp_path / "file" / "s.json")]}[case]
    assert main(["section", "--settings", "fig5", "--nc", "2", *args]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "error" in lines[0], captured.err
    assert not out.exists() and "section fig5" not in captured.out
