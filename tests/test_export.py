"""The exported C controller (cmdlib.export): written exactly, built, equal to the Python step in the loop.

The builds are made once per session (and cached across sessions by the design's key,
:func:`cmdlib.export.compiled_controller`): n_c = 10 and 28 in double precision and n_c = 10 in
single precision, each with the campaign's stored working sets.  The full equality sweep (200
campaign draws, both precisions) is the committed ``data/export/report.json``; here the paper's
scenarios and a subset of the draws are recomputed.
"""

from __future__ import annotations

import ctypes
import dataclasses
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import cmdlib.cli.simulate as cli_simulate
from cmdlib.analysis import timing
from cmdlib.analysis.start_tables import campaign_start_table
from cmdlib.analysis.timing import scenario_previews
from cmdlib.cli import build_parser, main
from cmdlib.cli.bench import config_from_args
from cmdlib.closedloop import get_scenario, simulate
from cmdlib.controller import DualModeMPC, design_controller
from cmdlib.export import (TORQUE_TOL, CompiledMPC, compare_campaign, compare_scenarios, compiled_controller,
                           daqp_sources, export_controller, footprint, named_design, replay_trace)
from cmdlib.export.equality import compare_closed_loops, equality_summary
from cmdlib.export.writer import daqp_version

REPORT = Path(__file__).resolve().parent.parent / "data" / "export" / "report.json"
pytestmark = pytest.mark.slow


@pytest.fixture(scope="session")
def design10():
    return named_design("paper", 10)


@pytest.fixture(scope="session")
def c10(design10):
    """The n_c = 10 double build with the campaign's stored working sets (compiled once)."""
    return compiled_controller(design10, start_table=campaign_start_table(10))


@pytest.fixture(scope="session")
def c10_single(design10):
    return compiled_controller(design10, precision="single", start_table=campaign_start_table(10))


# --------------------------------------------------------------------------- the directory
def _c_array(text: str, name: str) -> np.ndarray:
    body = re.search(rf"\b{name}\[[^\]]*\] = {{(.*?)}};", text, re.S).group(1)
    return np.array([float.fromhex(v.strip().rstrip("f")) for v in body.split(",")])


def test_export_writes_the_design_exactly_and_nothing_of_daqp_outside_daqp(design10, tmp_path):
    out = export_controller(design10, tmp_path / "c", recipe={"settings": "paper", "n_c": 10, "params": "table1"})
    names = {p.name for p in out.iterdir()}
    assert {"cmd_mpc.c", "cmd_mpc.h", "cmd_mpc_data.c", "cmd_mpc_data.h", "Makefile", "README.md", "replay.c",
            "export.json", "daqp"} == names
    assert (out / "daqp" / "LICENSE").read_text().startswith("MIT License")
    assert (out / "daqp" / "src" / "daqp.c").is_file() and (out / "daqp" / "include" / "api.h").is_file()
    data = (out / "cmd_mpc_data.c").read_text()
    assert np.array_equal(_c_array(data, "cmd_t"), design10.t)                        # bit for bit
    assert np.array_equal(_c_array(data, "cmd_Fw"), design10.F_w.ravel())
    assert np.array_equal(_c_array(data, "cmd_Fz"), np.hstack([design10.F_x, design10.F_r]).ravel())
    assert np.array_equal(_c_array(data, "cmd_Uz"), np.hstack([-design10.K, design10.P]).ravel())
    assert "fingerprint" in data and "n_c = 10" in data
    manifest = json.loads((out / "export.json").read_text())
    assert manifest["daqp_version"] == daqp_version() and manifest["start_table"] is None


def test_the_repository_holds_no_daqp_source():
    files = subprocess.run(["git", "ls-files"], capture_output=True, text=True,
                           cwd=Path(__file__).resolve().parent.parent).stdout.split()
    assert not [f for f in files if re.search(r"(^|/)(daqp\.c|api\.c|auxiliary\.c|types\.h)$", f)]


def test_bad_input_is_one_value_error_and_writes_nothing(design10, tmp_path):
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("")
    with pytest.raises(ValueError, match="not an empty directory"):
        export_controller(design10, tmp_path / "full")
    with pytest.raises(ValueError, match="precision"):
        export_controller(design10, tmp_path / "a", precision="half")
    unconverged = dataclasses.replace(design10, mas=dataclasses.replace(design10.mas, converged=False))
    with pytest.raises(ValueError, match="MAS did not converge"):
        export_controller(unconverged, tmp_path / "b")
    with pytest.raises(ValueError, match="start_table"):
        export_controller(design10, tmp_path / "c", start_table=campaign_start_table(28))
    with pytest.raises(ValueError, match="no DAQP source distribution"):
        export_controller(design10, tmp_path / "d", daqp_src=tmp_path)
    with pytest.raises(ValueError, match="unknown settings"):
        named_design("fig7", 10)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["full"]


def test_daqp_sources_of_another_version_or_none_at_all_are_refused(tmp_path, monkeypatch):
    fake = tmp_path / "daqp-0.0.1"
    for sub in ("csrc/src", "csrc/include"):
        (fake / sub).mkdir(parents=True)
    (fake / "csrc/src/api.c").write_text("")
    (fake / "csrc/include/api.h").write_text("")
    (fake / "LICENSE").write_text("MIT")
    (fake / "PKG-INFO").write_text("Version: 0.0.1\n")
    with pytest.raises(ValueError, match=f"installed daqp is {daqp_version()}"):
        daqp_sources(fake)
    monkeypatch.setenv("CMDLIB_CACHE_DIR", str(tmp_path / "empty-cache"))
    monkeypatch.setenv("PIP_NO_INDEX", "1")
    monkeypatch.setenv("PIP_FIND_LINKS", "")
    with pytest.raises(ValueError, match="pip download failed.*--daqp-src"):
        daqp_sources()


def test_cli_export_exits_0_then_2_on_a_non_empty_out_unknown_settings_or_no_compiler(tmp_path, monkeypatch, capsys):
    out = tmp_path / "c"
    assert main(["export", "--nc", "10", "--no-start-table", "--out", str(out)]) == 0
    assert "make -C" in capsys.readouterr().out
    assert main(["export", "--nc", "10", "--out", str(out)]) == 2
    assert "not an empty directory" in capsys.readouterr().err
    assert main(["export", "--nc", "10", "--settings", "fig7", "--out", str(tmp_path / "d")]) == 2
    monkeypatch.setenv("CC", "no-such-cc")
    assert main(["export", "--nc", "10", "--out", str(tmp_path / "e")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "no C compiler" in err[-1]
    assert not (tmp_path / "d").exists() and not (tmp_path / "e").exists()


# --------------------------------------------------------------------------- the compiled step
def test_the_build_is_a_make_of_the_exported_directory(c10):
    d = c10.out_dir
    assert (d / "libcmd_mpc.so").is_file() and (d / "replay").is_file() and (d / "libcmd_mpc.a").is_file()
    assert "-march=native" in (d / "Makefile").read_text()
    with pytest.raises(ValueError, match="pass design="):   # a cached build records no recipe
        CompiledMPC(d)
    # a controller of another design is refused by the fingerprint
    with pytest.raises(ValueError, match="not the one"):
        CompiledMPC(d, design=named_design("fig5", 10))


def test_non_finite_input_gives_an_error_status_and_the_previous_torques(c10):
    sc = get_scenario("disturbance-vy")
    x = sc.initial_state()
    c10.reset()
    first = c10.step(x, np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        c10.step(np.full(8, np.nan), np.zeros(3))
    assert c10.last_info.status == -1
    lib = c10._lib                                  # the C call itself: returns the previous torques
    u = (ctypes.c_double * 4)()
    bad = (ctypes.c_double * 8)(*([np.inf] + [0.0] * 7))
    prev = (ctypes.c_double * 33)(*np.zeros(33))
    assert lib.cmd_mpc_step(bad, prev, u, None) == -1
    assert np.array_equal(np.array(u), first.u)
    with pytest.raises(ValueError, match="shape"):
        c10.step(np.zeros(7), np.zeros(3))


def test_paper_scenarios_equal_python_to_1e9_at_every_step(c10):
    """step-y, step-x, disturbance-vy, figure8 (n_c = 10) and figure8-nc28, whole runs, nonlinear plant."""
    rows = compare_scenarios("double")
    assert [r.name for r in rows] == ["step-y", "step-x", "disturbance-vy", "figure8", "figure8-nc28"]
    for r in rows:
        assert r.max_abs_du <= TORQUE_TOL, r
        assert r.same_in_mas and r.same_safe_action and not r.outcome_changed, r
        assert r.iteration_differences == 0 and r.max_iterations[1] > 0, r
    assert equality_summary(rows)["all_equal"]


def test_campaign_draws_equal_python_and_match_the_committed_report(c10):
    rows = compare_campaign(6, "double")
    report = json.loads(REPORT.read_text())
    committed = {r["name"]: r for r in report["equality"]["double"]["rows"]}
    for r in rows:
        assert r.equal and r.max_abs_du <= TORQUE_TOL, r
        c = committed[r.name]
        assert (c["n_steps"], c["fell"], c["max_iterations"]) == (r.n_steps, list(r.fell), list(r.max_iterations))
    s = report["equality"]["double"]["campaign"]
    assert s["runs"] == 200 and s["all_equal"] and s["max_abs_du"] <= TORQUE_TOL


def test_the_comparison_can_fail(c10, design10):
    """A Python controller of a slightly different design is caught (torques differ by far more than 1e-9)."""
    other = design_controller(dataclasses.replace(design10.settings, R=tuple(tuple(1.01 * v for v in row)
                                                                          for row in design10.settings.R)))
    sc = get_scenario("step-y")
    r = compare_closed_loops(DualModeMPC(other), c10, sc.initial_state(), sc.make_reference(0.035), 2.0)
    assert not r.equal and r.max_abs_du > 1e-6


def test_single_precision_reports_its_difference_and_keeps_the_outcomes(c10_single):
    rows = compare_scenarios("single", scenarios=(("step-y", 10), ("disturbance-vy", 10))) \
        + compare_campaign(3, "single")
    for r in rows:
        assert r.precision == "single" and 0 < r.max_abs_du < 1e-3, r
        assert not r.fell[1] and r.same_safe_action, r
    report = json.loads(REPORT.read_text())["equality"]["single"]
    assert report["campaign"]["runs"] == 200 and report["scenarios"]["max_abs_du"] > 0


def test_replay_driver_gives_the_loop_torques_and_times_each_step(c10, design10):
    sc = get_scenario("step-x")
    table = campaign_start_table(10)
    res = simulate(DualModeMPC(design10, start_table=table), sc.initial_state(), sc.make_reference(0.035), 3.0)
    N = res.n_samples
    replay = replay_trace(c10.out_dir, res.x[:N], np.array(scenario_previews("step-x", design10, N)), repeats=2)
    assert np.max(np.abs(replay.u - res.u[:N])) <= TORQUE_TOL
    assert np.array_equal(replay.iterations, res.iterations[:N]) and np.array_equal(replay.in_mas, res.in_mas[:N])
    assert replay.step_time.shape == (2, N) and np.all(replay.step_time > 0)


def test_footprint_is_measured_from_the_build(c10, design10):
    f = footprint(c10.out_dir)
    m, n = design10.t.shape[0], design10.n_w
    assert f["const_data"] >= 8 * m * (n + design10.F_x.shape[1] + design10.F_r.shape[1])   # F_w, F_z at least
    assert f["workspace"] >= 8 * m * n                                                   # DAQP's M = A R^-1
    assert 0 < f["code"] < 1_000_000 and f["flash"] == f["code"] + f["const_data"] + f["data"]


def test_cli_report_option_is_checked_before_work(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "cmdlib", "export", "--report", str(tmp_path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "is a directory" in proc.stderr


# --------------------------------------------------------------------------- the workbench's entry points
def test_the_timing_engine_times_the_c_step_with_its_replay_driver(c10, design10):
    table = campaign_start_table(10)
    sc = get_scenario("step-y")
    res = simulate(DualModeMPC(design10, start_table=table), sc.initial_state(), sc.make_reference(0.035), 2.5)
    X, P = res.x[:res.n_samples], scenario_previews("step-y", design10, res.n_samples)
    c = timing.replay(design10, X, P, backend="c", repeats=2, start_table=table)
    py = timing.replay(design10, X, P, backend="daqp", repeats=1, start_table=table)
    assert c.step_time.shape == (2, len(X)) and c.every_step and np.all(c.per_step > 0)
    assert np.max(np.abs(c.u - py.u)) <= TORQUE_TOL and np.array_equal(c.iterations, py.iterations)
    assert np.array_equal(c.qp_solved, py.qp_solved)
    args = build_parser("bench").parse_args(["bench", "--quick", "--c", "--json", "x.json"])
    config = config_from_args(args)
    assert {"c", "c-single"} <= set(config.backends) and {"c", "c-single"} <= set(config.every_step_backends)


def test_simulate_controller_c_runs_the_compiled_step(c10, tmp_path, monkeypatch):
    table = campaign_start_table(10)
    # the CLI builds the design without stored working sets; the session's build has them (one compile)
    monkeypatch.setattr(cli_simulate, "compiled_controller", lambda d: compiled_controller(d, start_table=table))
    assert main(["simulate", "step-x", "--controller", "c", "--out", str(tmp_path / "c")]) == 0
    summary = json.loads((tmp_path / "c" / "summary.json").read_text())
    assert summary["health"]["n_qp_failures"] == 0
    ts = np.load(tmp_path / "c" / "timeseries.npz")
    design = c10.design
    ref = simulate(DualModeMPC(design, start_table=table), get_scenario("step-x").initial_state(),
                   get_scenario("step-x").make_reference(0.035), get_scenario("step-x").duration)
    assert np.max(np.abs(ts["u"] - ref.u)) <= TORQUE_TOL
    assert json.loads(str(ts["settings_json"]))["backend"] == "c"
