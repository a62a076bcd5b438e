"""The book's explorers: the committed snapshot holds the library's values, and the pages hold every case.

``data/studies/explorer-book/`` is computed once (``make explorer-data``) and read by the book; the tests here
recompute a few cases from the library and require them equal to the stored ones, so the stored
data cannot silently go stale.  The browser side (every button clicked in Chromium, the drawing
compared with the stored case) is ``book/check.py``, tested on synthetic pages in
``tests/test_book_check.py``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from cmdlib.analysis import explorer
from cmdlib.analysis.explorer import RunCase, SectionCase, explorer_data
from cmdlib.analysis.sections import compute_section
from cmdlib.plots.explorer import (Control, ExplorerCase, explorer_page, fingerprint, run_explorer,
                                   section_explorer)

#: Largest page the issue allows (the check measures the page with what it loads).
MAX_PAGE_BYTES = 8 * 2**20


@pytest.fixture(scope="module")
def data():
    return explorer_data()


def test_the_committed_snapshot_is_read_not_recomputed(monkeypatch):
    def fail(**_):
        raise AssertionError("the snapshot is missing or stale: the book would recompute every case")

    monkeypatch.setattr(explorer, "compute_explorer_data", fail)
    stored = explorer_data()
    assert stored.computed_with.startswith("src-") and stored.timing["sections"]["cases"] == len(stored.sections)


def test_the_stored_data_hold_every_case_of_the_grids(data):
    assert len(data.sections) == len(explorer.section_cases()) == 8 * 3 * 3 * 2 * 2
    assert len(data.runs) == len(explorer.run_cases()) == 4 * 4 * 3 * 2
    for s in data.sections:
        assert s.vertices.ndim == 2 and s.vertices.shape[1] == 2 and s.vertices.shape[0] >= 3
        assert s.area > 0 and 0 <= s.coverage <= 1 + 1e-12 and (not s.covers or s.coverage > 1 - 1e-6)
    for r in data.runs:
        n = r.t.shape[0]
        assert all(a.shape == (n,) for a in (r.position, r.reference, r.theta_p, r.velocity)) and r.tau.shape == (n, 4)
        assert r.summary["n_samples"] == n
    assert set(data.timing) == {"sections", "runs", "machine"}


@pytest.mark.parametrize("case", [SectionCase(1, 1.0, 1.0, "fig5", "origin"),
                                  SectionCase(2, 10.0, 0.1, "fig6", "theta_p_dot"),
                                  SectionCase(1, 0.1, 10.0, "fig6", "origin"),
                                  SectionCase(2, 1.0, 10.0, "fig5", "theta_p_dot")])
def test_stored_sections_are_the_library_s(data, case):
    stored = data.section(case)
    now = explorer.section_record(compute_section(case.spec()))
    np.testing.assert_array_equal(now.vertices, stored.vertices)
    assert (now.area, now.coverage, now.covers, now.mas_rows, now.n_s, now.dof) == \
        (stored.area, stored.coverage, stored.covers, stored.mas_rows, stored.n_s, stored.dof)


@pytest.mark.parametrize("case", [RunCase("step-x", 4, 0.05, "table1"), RunCase("disturbance-vy", 4, 0.05, "prototype"),
                                  RunCase("figure8", 4, 0.2, "table1")])
def test_stored_runs_are_the_library_s(data, case):
    stored = data.run(case)
    now = explorer.compute_run(case)
    for name in ("t", "position", "reference", "theta_p", "velocity", "tau"):
        np.testing.assert_array_equal(getattr(now, name), getattr(stored, name), err_msg=name)
    assert json.loads(json.dumps(now.summary)) == stored.summary


def test_a_falling_run_is_stored_as_it_fell(data):
    run = data.run(RunCase("disturbance-vy", 4, 0.05, "table1"))
    health = run.summary["health"]
    assert health["fell"] and health["n_qp_failures"] > 0 and health["input_violation"] > 0


def test_cases_outside_the_grids_are_refused():
    with pytest.raises(ValueError, match="n_c must be one of"):
        SectionCase(3, 1.0, 1.0, "fig5", "origin")
    with pytest.raises(ValueError, match="torque must be one of"):
        RunCase("step-y", 10, 0.3, "table1")


def _case_of(manifest, key, cls, grid):
    """The grid case a page's key (its button labels) names, read from the labels' order."""
    labels = key.split("|")
    idx = [c["labels"].index(lab) for c, lab in zip(manifest["controls"], labels)]
    return cls(**{f: grid[f][i] for f, i in zip(grid, idx)})


def test_the_section_page_expects_the_stored_section_of_each_combination(data):
    page = section_explorer(data)
    m = page.manifest
    assert len(m["cases"]) == len(data.sections) and m["initial"] == "8|×1 (paper)|×1 (paper)|Fig. 5 settings|through the origin"
    for key in list(m["cases"])[::17]:
        case = _case_of(m, key, SectionCase, explorer.SECTION_GRID)
        s = data.section(case)
        expected = m["cases"][key]
        assert expected["sources"]["section"] == {"v_y": fingerprint(s.vertices[:, 0]), "theta_p": fingerprint(s.vertices[:, 1])}
        paper = data.section(SectionCase(case.n_c, 1.0, 1.0, case.figure, case.plane))
        assert expected["sources"]["paper"]["v_y"] == fingerprint(paper.vertices[:, 0])
        assert f"area {s.area:.4g}" in expected["texts"]["status"]
    _offline_and_light(page.html)


def test_the_run_page_expects_the_stored_run_of_each_combination(data):
    page = run_explorer(data)
    m = page.manifest
    assert len(m["cases"]) == len(data.runs) and m["initial"] == "y step (Fig. 7)|10 (paper)|0.1 N m (paper)|Table I (paper)"
    for key in list(m["cases"])[::7]:
        case = _case_of(m, key, RunCase, explorer.RUN_GRID)
        r = data.run(case)
        expected = m["cases"][key]
        assert expected["sources"]["series"]["theta_p"] == fingerprint(r.theta_p)
        assert expected["sources"]["series"]["tau_3"] == fingerprint(r.tau[:, 2])
        assert expected["sources"]["limit"]["upper"] == fingerprint([case.torque, case.torque])
        assert ("fell" in expected["texts"]["health"].split(":")[1]) == r.summary["health"]["fell"]
    _offline_and_light(page.html)


def _offline_and_light(html: str) -> None:
    assert len(html.encode()) < MAX_PAGE_BYTES / 2
    assert "<script src" not in html and "<link" not in html, "BokehJS is inline: nothing is loaded from elsewhere"
    assert html.count('class="cmdlib-explorer"') == 1


def test_fingerprints_sum_in_order_and_mark_nan():
    assert fingerprint([1.0, 2.0, 4.0]) == [3, 7.0, 1.0 + 4.0 + 12.0]
    assert fingerprint([1.0, np.nan]) == [2, None, None]


def test_the_engine_needs_every_combination():
    from bokeh.models import ColumnDataSource, Div

    controls = [Control("a", "a", ("1", "2")), Control("b", "b", ("x",))]
    one = ExplorerCase(sources={"s": {"v": np.zeros(2)}}, texts={"t": "text"})
    with pytest.raises(ValueError, match="every combination"):
        explorer_page("e", controls, {("1", "x"): one}, {"s": ColumnDataSource()}, {"t": (Div(), "text")}, Div())
    with pytest.raises(ValueError, match="must be distinct"):
        Control("a", "a", ("1", "1"))
