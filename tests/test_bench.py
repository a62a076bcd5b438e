"""Tests of timing a control step (cmdlib.analysis.timing, the one engine; benchmark; machine;
cmdlib.plots.timing and ``python -m cmdlib bench``) in tiny configurations.

Timing is a benchmark, not a test: nothing here asserts a wall-clock value. The tests check
that the benchmark runs, that its records carry the names outside checks read, that the
replay reproduces the closed loop it replays (bit for bit for the warm DAQP backend, to the
solver tolerance for the baseline), that a new backend is one entry of the engine, that the
ratios are computed from the per-step times, that the table rows carry the records' values,
that the committed reports still load, and that the command line writes the JSON list only
when asked, checks its options before any work and pins BLAS to one thread.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from cmdlib.analysis import benchmark, machine, timing
from cmdlib.cli import main
from cmdlib.closedloop import scenario_settings
from cmdlib.controller import design_controller
from cmdlib.paper import TIMING
from cmdlib.plots.timing import plot_horizon_comparison, plot_loop_budget, plot_scaling, plot_step_times, plot_traces
from cmdlib.report import json_text, markdown_table

REPO = Path(__file__).resolve().parent.parent

# The v_y disturbance at n_c = 5 on the linear plant leaves the MAS for steps 0..69 and is in
# it from step 70 on: the first 80 steps hold both kinds of step.
TINY = timing.BenchConfig(
    name="tiny",
    scenarios=("disturbance-vy",),
    n_c=(5,),
    backends=("daqp", "cvxpy-clarabel"),
    repeats=2,
    subset_repeats=1,
    stride=10,
    n_peak_steps=2,
    max_steps=80,
    plant="linear",
    one_off=False,
)


@pytest.fixture(scope="module")
def tiny_report():
    return benchmark.run_benchmark(TINY)


def test_tiny_run_records_have_the_published_names(tiny_report):
    recs = tiny_report.records
    assert [r["backend"] for r in recs] == ["daqp", "cvxpy-clarabel"]
    for r in recs:
        assert set(timing.RECORD_KEYS) <= set(r)
        assert r["scenario"] == "disturbance-vy" and r["nc"] == 5
        assert 0 < r["median_ms"] <= r["p99_ms"] <= r["max_ms"] <= r["max_raw_ms"]
        assert r["n_failed"] == 0
    assert timing.DEFAULT_BACKEND == "daqp" and timing.BASELINE_BACKEND == "cvxpy-clarabel"
    assert not tiny_report.errors


def test_replay_reproduces_the_closed_loop(tiny_report):
    case = tiny_report.case("disturbance-vy", 5)
    daqp = case.timings["daqp"]
    base = case.timings["cvxpy-clarabel"]
    np.testing.assert_array_equal(daqp.steps, np.arange(TINY.max_steps))
    # the warm replay from a reset controller is the closed loop itself
    np.testing.assert_array_equal(daqp.u, case.closed_loop.u[daqp.steps])
    # the interior-point baseline solves the same QPs
    np.testing.assert_allclose(base.u, case.closed_loop.u[base.steps], atol=1e-6)
    assert set(base.steps) <= set(daqp.steps)
    # the subset strides over the steps that solve a QP
    qp_steps = daqp.steps[daqp.qp_solved]
    assert set(qp_steps[::TINY.stride]) <= set(base.steps)
    # the same states are in the MAS for every backend
    np.testing.assert_array_equal(base.qp_solved, np.isin(base.steps, qp_steps))
    assert daqp.step_time.shape == (TINY.repeats, TINY.max_steps)
    assert base.step_time.shape == (TINY.subset_repeats, base.steps.size)


def test_qp_is_skipped_exactly_inside_the_mas(tiny_report):
    case = tiny_report.case("disturbance-vy", 5)
    daqp = case.timings["daqp"]
    in_mas = np.asarray(case.closed_loop.in_mas)[daqp.steps]
    assert in_mas.any() and (~in_mas).any()
    np.testing.assert_array_equal(daqp.qp_solved, ~in_mas)
    assert (daqp.iterations[~daqp.qp_solved] == 0).all() and (daqp.iterations[daqp.qp_solved] >= 1).all()
    rec = next(r for r in tiny_report.records if r["backend"] == "daqp")
    assert rec["n_qp_steps"] == int((~in_mas).sum())
    assert rec["qp_median_ms"] == pytest.approx(1e3 * np.median(daqp.per_step[daqp.qp_solved]))


def test_ratios_are_computed_on_the_common_qp_steps(tiny_report):
    case = tiny_report.case("disturbance-vy", 5)
    t = case.timings["daqp"].per_step
    base = case.timings["cvxpy-clarabel"]
    tb_all = base.per_step
    common = base.steps[base.qp_solved]
    tb = tb_all[base.qp_solved]
    rec = {r["backend"]: r for r in tiny_report.records}
    d, b = rec["daqp"], rec["cvxpy-clarabel"]
    assert b["ratio_to_baseline"] == pytest.approx(1.0) and b["speedup"] == pytest.approx(1.0)
    assert d["common_steps"] == common.size
    assert d["ratio_to_baseline"] == pytest.approx(np.median(t[common]) / np.median(tb))
    assert d["speedup"] == pytest.approx(1.0 / d["ratio_to_baseline"])
    assert d["ratio_to_baseline_max"] == pytest.approx(t[common].max() / tb.max())
    assert d["speedup_worst"] == pytest.approx(tb_all.max() / t.max())
    assert d["speedup_worst_vs_median"] == pytest.approx(np.median(tb) / t.max())
    assert d["max_ms"] == pytest.approx(1e3 * t.max())
    assert d["median_ms"] == pytest.approx(1e3 * np.median(t))
    table = markdown_table(timing.record_rows(tiny_report.records), formats=timing.FORMATS)
    assert "daqp" in table and "cvxpy-clarabel" in table


def test_report_json_round_trip(tiny_report, tmp_path):
    path = tiny_report.write(tmp_path / "report.json")
    doc = benchmark.load_report(path)
    assert len(doc["records"]) == len(tiny_report.records)
    for got, want in zip(doc["records"], tiny_report.records):
        assert got.keys() == want.keys()
        for key in timing.RECORD_KEYS[3:]:
            assert got[key] == pytest.approx(want[key], rel=1e-4)    # written to 5 significant digits
    assert {"cpu_model", "logical_cpus", "python", "libraries", "blas_threads", "load_average"} <= set(doc["machine"])
    assert doc["config"]["backends"] == ["daqp", "cvxpy-clarabel"]
    lst = json.loads(tiny_report.write_records(tmp_path / "records.json").read_text())
    assert isinstance(lst, list) and [r["backend"] for r in lst] == ["daqp", "cvxpy-clarabel"]
    (tmp_path / "other.json").write_text("[]")
    with pytest.raises(ValueError, match="not a cmdlib benchmark report"):
        benchmark.load_report(tmp_path / "other.json")


def test_subset_rule_holds_stride_peaks_and_reference_events():
    N = 30
    ref = np.zeros((N, 3))
    ref[17:, 1] = 1.0                       # reference step at k = 17: target r_{k+1} changes at k = 16
    previews = [np.vstack([ref[min(k + j, N - 1)] for j in range(1, 4)]) for k in range(N)]
    times = np.ones(N)
    times[[5, 23]] = [3.0, 2.0]
    steps = timing.subset_steps(SimpleNamespace(ref=ref), previews, times, stride=10, n_peak=2, n_steps=N)
    # stride 0, 10, 20; peaks 5, 23; preview change at k = 14 (r_{k+3} = r_17); step instant 16
    assert steps.tolist() == [0, 5, 10, 14, 16, 20, 23]


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="backends"):
        dataclasses.replace(TINY, backends=("daqp", "qpoases"))
    with pytest.raises(ValueError, match="scenarios"):
        dataclasses.replace(TINY, scenarios=("fig-99",))
    with pytest.raises(ValueError, match="n_c"):
        dataclasses.replace(TINY, n_c=(0,))
    with pytest.raises(ValueError, match="repeats"):
        dataclasses.replace(TINY, repeats=0)
    assert timing.quick_config().scenarios == ("step-y", "figure8")
    assert timing.quick_config().n_c == (10, 28)
    assert timing.full_config().n_c == timing.FULL_N_C


def test_targets_are_judged_from_the_records():
    rec = lambda nc, mx, sp: {"scenario": TIMING["peak_scenario"][nc], "nc": nc, "backend": "daqp",  # noqa: E731
                              "max_ms": mx, "p99_ms": mx,
                              "max_raw_ms": mx, "peak_step": 3, "speedup_worst": sp, "speedup": sp,
                              "speedup_worst_vs_median": sp / 2}
    out = benchmark.check_targets([rec(10, 0.2, 80.0), rec(28, 1.5, 40.0)],
                              {"design": {"10": {"cold_s": 1.0, "mas_build_time_s": 0.9}}})
    met = {t["target"]: t["met"] for t in out}
    assert met["worst-case step, daqp, n_c=10 (ms)"] is True
    assert met["worst-case step, daqp, n_c=28 (ms)"] is False
    assert [t["met"] for t in out if t["target"].startswith("speedup")] == [True, False]
    assert [t["value"] for t in out if t["target"].startswith("factor")] == pytest.approx([15.0, 6.4 / 1.5])
    assert met["design incl. MAS from scratch, n_c=10 (s)"] is True


def test_cli_writes_the_record_list_with_blas_pinned(tmp_path, monkeypatch, capfd):
    out, report = tmp_path / "quick.json", tmp_path / "report.json"
    for var in machine.BLAS_THREAD_VARS:
        monkeypatch.delenv(var, raising=False)
    # not pinned here: the command re-executes itself in a child process with the BLAS variables at 1
    code = main(["bench", "--scenarios", "disturbance-vy", "--nc", "5", "--backends", "daqp", "clarabel",
                 "--max-steps", "6", "--stride", "3", "--repeats", "1", "--plant", "linear", "--no-one-off",
                 "--json", str(out), "--report", str(report)])
    captured = capfd.readouterr()
    assert code == 0, captured.err
    records = json.loads(out.read_text())
    assert isinstance(records, list) and len(records) == 2
    assert {r["backend"] for r in records} == {"daqp", "clarabel"}
    assert all(r["ratio_to_baseline"] is None for r in records)    # no baseline timed: no ratio
    for r in records:
        assert set(timing.RECORD_KEYS) <= set(r) and r["scenario"] == "disturbance-vy" and r["nc"] == 5
    info = benchmark.load_report(report)["machine"]
    assert info["blas_pinned_by_environment"] is True
    assert info["blas_threads"] and set(info["blas_threads"].values()) == {1}
    assert "clarabel" in captured.out and "ratio" in captured.out


def test_single_blas_thread_sets_and_restores_openblas_threads():
    import scipy.linalg  # noqa: F401  (loads scipy's own OpenBLAS too)

    before = machine.blas_threads()
    assert before, "no OpenBLAS library found to query"
    with machine.single_blas_thread():
        assert set(machine.blas_threads().values()) == {1}
    assert machine.blas_threads() == before


def test_one_off_and_target_formatting_handle_missing_parts():
    one_off = {
        "model": {"cold": None, "cached": {"total_s": 0.5}},
        "design": {"10": {"cold_s": 0.7, "mas_build_time_s": 0.6, "mas_rows": 436, "mas_n_lps": 446,
                          "cached_s": 0.01},
                   "40": {"error": "RuntimeError: LP failed"}},
        "feasibility": {"available": False, "note": "cmdlib.feasibility does not exist in this tree"},
    }
    rows = benchmark.one_off_rows(one_off)
    text = markdown_table(rows, formats=timing.FORMATS)
    assert "436 rows" in text and "RuntimeError: LP failed" in text and "does not exist" in text
    assert [r["time (s)"] for r in rows] == [0.5, 0.7, None, None]    # no cold model: not a row
    targets = benchmark.check_targets([], one_off)
    assert [t["met"] for t in targets] == [True]
    assert "| met |" in markdown_table(benchmark.target_rows(targets), formats=timing.FORMATS)


def test_iteration_cost_recovers_a_linear_cost_model():
    it = np.array([1, 1, 2, 5, 40, 83, 3])
    t = 100e-6 + 6e-6 * it
    tm = timing.BackendTiming(backend="daqp", steps=np.arange(it.size), step_time=np.vstack([t, t + 1e-3]),
                              solve_time=np.vstack([t - 60e-6, t]), iterations=it, success=np.ones(it.size, bool),
                              u=np.zeros((it.size, 4)), every_step=True, qp_solved=np.ones(it.size, bool))
    case = timing.BenchCase(scenario="step-y", n_c=10, closed_loop=None, timings={"daqp": tm}, n_w=56, m=444)
    (fit,) = timing.iteration_cost([case])
    assert fit["nc"] == 10 and fit["n_steps"] == it.size
    assert fit["fixed_ms"] == pytest.approx(0.1) and fit["per_iteration_us"] == pytest.approx(6.0)
    assert fit["median_outside_solve_ms"] == pytest.approx(0.06)
    rows = timing.iteration_cost_rows([fit])
    assert rows[0]["QP size $m \\times n$"] == "444 x 56" and rows[0]["fixed (ms)"] == fit["fixed_ms"]
    assert "| 444 x 56 |" in markdown_table(rows, formats=timing.FORMATS)


def test_record_rows_carry_the_record_values(tiny_report):
    rows = timing.record_rows(tiny_report.records)
    for row, rec in zip(rows, tiny_report.records, strict=True):
        assert (row["scenario"], row["n_c"], row["backend"]) == (rec["scenario"], rec["nc"], rec["backend"])
        assert (row["median ms"], row["max ms"], row["ratio"]) == (rec["median_ms"], rec["max_ms"],
                                                                   rec["ratio_to_baseline"])
    n = tiny_report.records[0]["n_steps"]
    assert [r["steps"] for r in rows] == [f"all {TINY.max_steps}", f"{tiny_report.records[1]['n_timed']}/{n}"]
    pooled = timing.record_rows(tiny_report.pooled)
    assert {r["scenario"] for r in pooled} == {"all"}
    assert [r["steps"] for r in pooled] == [str(r["n_timed"]) for r in tiny_report.pooled]
    table = markdown_table(rows, formats=timing.FORMATS)
    assert len(table.splitlines()) == len(rows) + 2
    assert f"| {rows[0]['median ms']:.3f} |" in table


def test_trace_rows_cite_the_paper_only_where_it_measured(tiny_report):
    case = tiny_report.case("disturbance-vy", 5)
    as_fig7 = dataclasses.replace(case, scenario=TIMING["peak_scenario"][10], n_c=10)
    rows = timing.trace_rows({"tiny": case, "as Fig. 7": as_fig7})
    assert [r["paper (ms)"] for r in rows] == [None, pytest.approx(1e3 * TIMING["peak_s"][10])]
    rec = next(r for r in tiny_report.records if r["backend"] == "daqp")
    assert rows[0]["max (ms)"] == rec["max_ms"] and rows[0]["in-situ max (ms)"] == rec["closed_loop_max_ms"]
    assert rows[0]["max at t (s)"] == pytest.approx(case.closed_loop.t[rec["peak_step"]])


def test_tracking_rows_measure_the_distance_from_the_reference(tiny_report):
    case = tiny_report.case("disturbance-vy", 5)
    (row,) = timing.tracking_rows([case])
    res = case.closed_loop
    d = np.hypot(*(np.asarray(res.x)[:, :2] - np.asarray(res.ref)[:, :2]).T)   # the reference is the origin
    assert row["n_c"] == 5 and row["max position error (m)"] == pytest.approx(d.max())
    e_y = np.asarray(res.x)[:, 1] - np.asarray(res.ref)[:, 1]
    assert row["rms y error (m)"] == pytest.approx(np.sqrt(np.mean(e_y**2)))
    assert row["worst step (ms)"] == pytest.approx(1e3 * case.timings["daqp"].per_step.max())


@pytest.mark.parametrize("name", ["full", "quick", "full-start-table"])
def test_committed_reports_load_and_keep_their_format(name):
    path = benchmark.latest_report(name=name)
    assert path is not None and path.parent == REPO / "data" / "benchmarks"
    doc = benchmark.load_report(path)
    assert doc["config"].get("start_table", False) is name.endswith("start-table")   # older reports: none
    assert all(set(timing.RECORD_KEYS) <= set(r) for r in doc["records"])
    # written one record a line, floats to 5 significant digits: rewriting reproduces the file
    assert json_text(doc, records_per_line=True, digits=5) == path.read_text()
    assert len(timing.record_rows(doc["pooled"])) == len(doc["pooled"])
    assert {r["status"] for r in benchmark.target_rows(doc["targets"])} <= {"met", "MISSED", "not measured"}
    assert benchmark.one_off_rows(doc["one_off"])
    # the targets are the ones check_targets judges from the records and one-off costs
    again = benchmark.check_targets(doc["records"], doc["one_off"])
    assert [(t["target"], t["met"]) for t in again] == [(t["target"], t["met"]) for t in doc["targets"]]
    assert [t["value"] for t in again] == pytest.approx([t["value"] for t in doc["targets"]], rel=1e-4)


def test_cli_checks_options_and_paths_before_any_work(tmp_path, capsys):
    report = tmp_path / "report.json"
    assert main(["bench", "--quick", "--report", str(report), "--no-report"]) == 2 and not report.exists()
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "--no-report" in err
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["bench", "--quick", "--json", str(blocker / "records.json")]) == 2
    out = capsys.readouterr()
    assert len(out.err.strip().splitlines()) == 1 and "--json" in out.err
    assert out.out == ""                                        # nothing was timed


def test_cli_writes_no_report_unless_asked(tmp_path, monkeypatch, capsys):
    committed = {p: p.stat().st_mtime_ns for p in (REPO / "data" / "benchmarks").iterdir()}
    out = tmp_path / "records.json"
    monkeypatch.chdir(tmp_path)
    code = main(["bench", "--scenarios", "disturbance-vy", "--nc", "5", "--backends", "daqp", "--max-steps", "3",
                 "--repeats", "1", "--plant", "linear", "--no-one-off", "--no-pin", "--json", str(out)])
    assert code == 0, capsys.readouterr().err
    assert [r["backend"] for r in json.loads(out.read_text())] == ["daqp"]
    assert sorted(tmp_path.iterdir()) == [out]
    assert {p: p.stat().st_mtime_ns for p in (REPO / "data" / "benchmarks").iterdir()} == committed


def test_plots_draw_what_they_are_given(tiny_report):
    import matplotlib.pyplot as plt

    case = tiny_report.case("disturbance-vy", 5)
    drawn = plot_step_times(case, in_situ=True)
    assert set(drawn.artists) == {"in-situ", "daqp", "cvxpy-clarabel"}
    np.testing.assert_allclose(drawn.artists["daqp"][0].get_ydata(), 1e3 * case.timings["daqp"].per_step)
    drawn = plot_scaling(tiny_report.pooled)
    assert list(drawn.artists["paper"][0].get_xdata()) == list(TIMING["peak_s"])
    assert drawn.artists["budget"][0].get_ydata()[0] == pytest.approx(1e3 * TIMING["loop_period_s"])
    # the paper's t_exec is drawn only for a case the paper timed (same scenario and n_c)
    assert plot_loop_budget([case]).artists["paper"] == []
    as_fig10 = dataclasses.replace(case, scenario=TIMING["peak_scenario"][28], n_c=28)
    (line,) = plot_loop_budget([case, as_fig10]).artists["paper"]
    assert line.get_ydata()[0] == pytest.approx(1e3 * TIMING["peak_s"][28])
    drawn = plot_traces({"a": case, "b": case})
    assert list(drawn.axes) == ["a", "b"] and len(drawn.figure.axes) == 2
    drawn = plot_horizon_comparison([case.closed_loop])
    e = np.asarray(case.closed_loop.x)[:, :2] - np.asarray(case.closed_loop.ref)[:, :2]
    np.testing.assert_allclose(drawn.artists["error"][0].get_ydata(), np.hypot(e[:, 0], e[:, 1]))
    plt.close("all")


def test_time_runs_carry_the_replayed_times_of_each_named_run():
    results = timing.time_runs({"vy5": ("disturbance-vy", 5)}, repeats=1, plant="linear")
    assert list(results) == ["vy5"] and results["vy5"].settings["n_c"] == 5
    res = results["vy5"]
    design = design_controller(scenario_settings("disturbance-vy", n_c=5))
    again = timing.replay(design, res.x, timing.scenario_previews("disturbance-vy", design, res.n_samples), repeats=1)
    assert np.array_equal(again.u, res.u)          # the replay is the run, and the run carries replayed times
    assert np.all(np.asarray(res.step_time) > 0) and np.all(np.asarray(res.solve_time) <= np.asarray(res.step_time))


def test_a_new_backend_is_one_entry_of_the_engine(monkeypatch):
    """A controller of another kind (e.g. compiled) is timed by the same replay, bench and records."""
    calls = []

    class Fixed:
        """Steps the DAQP controller and reports a fixed step time of its own."""

        def __init__(self, design, **kw):
            self.mpc = timing.STEP_BACKENDS["daqp"](design, "daqp", **kw)

        def reset(self):
            calls.append("reset")
            self.mpc.reset()

        def step(self, x, r):
            return dataclasses.replace(self.mpc.step(x, r), step_time_s=1e-4)

    monkeypatch.setitem(timing.STEP_BACKENDS, "fixed", lambda design, name, **kw: Fixed(design, **kw))
    config = dataclasses.replace(TINY, backends=("daqp", "fixed"), every_step_backends=("daqp", "fixed"), repeats=2)
    case = benchmark.run_benchmark(config).case("disturbance-vy", 5)
    fixed = case.timings["fixed"]
    np.testing.assert_array_equal(fixed.u, case.timings["daqp"].u)
    assert calls == ["reset", "reset"] and np.all(fixed.per_step == 1e-4)
    rec = next(r for r in timing.case_records(case) if r["backend"] == "fixed")
    assert rec["max_ms"] == rec["median_ms"] == pytest.approx(0.1)
    # runs of two steps: a reset before every second step of each replay
    calls.clear()
    design = design_controller(scenario_settings("disturbance-vy", n_c=5))
    pairs = timing.replay(design, case.closed_loop.x[:6], timing.scenario_previews("disturbance-vy", design, 6),
                          backend="fixed", repeats=2, run_length=2)
    assert calls == ["reset"] * 6 and pairs.step_time.shape == (2, 6)
    with pytest.raises(ValueError, match="backend"):
        timing.replay(None, np.zeros((1, 8)), [np.zeros((6, 3))], backend="qpoases")
    with pytest.raises(ValueError, match="backends"):
        dataclasses.replace(TINY, backends=("qpoases",))
