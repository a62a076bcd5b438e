"""Tests of the command line ``python -m cmdlib`` (cmdlib.cli).

Bad input is one line on stderr and exit status 2, found before any work and without importing
numpy (the table :data:`BAD_INPUT`, run in this process, then once more in a fresh one that
checks what it imported); ``--help`` and argument errors import no numerical library; an interrupt
at any moment is one line and exit status 130.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

import cmdlib
from cmdlib.cli import COMMANDS, build_parser, common, main
from cmdlib.closedloop import scenario_names

#: Libraries whose import takes a large part of a second or more here.
HEAVY = ("numpy", "scipy", "control", "cvxpy", "sympy", "matplotlib", "clarabel", "daqp")

LONG = "9" * 100_000
#: argv -> a piece of the one-line message (``{tmp}``: a fresh directory; ``{file}``: a file in it).
BAD_INPUT = [
    ([], "required: COMMAND"),
    (["frobnicate"], "invalid choice: 'frobnicate'"),
    (["--bogus"], "required: COMMAND"),
    # simulate
    (["simulate", "no-such-scenario", "--out", "{tmp}/o"], "invalid choice: 'no-such-scenario'"),
    (["simulate", "step-y", "--plant", "quadratic", "--out", "{tmp}/o"], "'nonlinear', 'linear'"),
    (["simulate", "step-y", "--backend", "nope", "--out", "{tmp}/o"], "'daqp'"),
    (["simulate", "step-y", "--nc", "0", "--out", "{tmp}/o"], "integer in [1, 200], got '0'"),
    (["simulate", "step-y", "--nc", "100000", "--out", "{tmp}/o"], "integer in [1, 200], got '100000'"),
    (["simulate", "step-y", "--nc", "2.5", "--out", "{tmp}/o"], "integer in [1, 200], got '2.5'"),
    (["simulate", "step-y", "--nc", LONG, "--out", "{tmp}/o"], "(100000 characters)"),
    (["simulate", "step-y"], "required: --out"),
    (["simulate", "step-y", "--out"], "--out: expected one argument"),
    (["simulate", "step-y", "--out", ""], "--out: must be a file or directory path, got ''"),
    (["simulate", "step-y", "--out", "   "], "--out: must be a file or directory path"),
    (["simulate", "step-y", "--out", "{file}"], "is a file, expected a directory"),
    (["simulate", "step-y", "--out", "{file}/run"], "is not a directory"),
    (["simulate", "step-y", "--bogus", "--out", "{tmp}/o"], "unrecognized arguments: --bogus"),
    (["simulate", "step-y", "--phi", "1", "--out", "{tmp}/o"], "--phi applies only to a scenario with a heading"),
    (["simulate", "heading-step", "--phi", "nan", "--out", "{tmp}/o"], "--phi: must be finite"),
    (["simulate", "heading-step", "--plant", "linear", "--out", "{tmp}/o"], "needs the nonlinear plant"),
    (["simulate", "heading-step", "--phi", "east", "--out", "{tmp}/o"], "--phi: must be a number"),
    (["simulate", "step-y", "--x0", "speed=1", "--out", "{tmp}/o"], "state must be one of x, y, phi"),
    (["simulate", "step-y", "--x0", "v_y", "--out", "{tmp}/o"], "must look like STATE=VALUE"),
    (["simulate", "step-y", "--x0", "v_y=fast", "--out", "{tmp}/o"], "'fast' is not a number"),
    (["simulate", "step-y", "--x0", "v_y=inf", "--out", "{tmp}/o"], "value must be finite"),
    (["simulate", "step-y", "--x0", "v_y=1", "--x0", "v_y=2", "--out", "{tmp}/o"], "sets v_y twice"),
    (["simulate", "step-y", "--x0", "v_y=" + LONG, "--out", "{tmp}/o"], "value must be finite"),
    (["simulate", "twip-step-forward", "--x0", "v_x=1", "--out", "{tmp}/o"], "one of x, y, phi, theta_p, v, phi_dot"),
    # section
    (["section", "--settings", "fig7", "--nc", "2", "--json", "{tmp}/s.json"], "invalid choice: 'fig7'"),
    (["section", "--settings", "fig5", "--nc", "0", "--json", "{tmp}/s.json"], "integer in [1, 200]"),
    (["section", "--settings", "fig5", "--nc", "100000", "--json", "{tmp}/s.json"], "integer in [1, 200]"),
    (["section", "--settings", "fig5", "--nc", "2", "--through", "v_y=1", "--json", "{tmp}/s.json"], "section axis"),
    (["section", "--settings", "fig5", "--nc", "2", "--through", "omega=1", "--json", "{tmp}/s.json"],
     "state must be one of"),
    (["section", "--settings", "fig5", "--nc", "2", "--tol", "0", "--json", "{tmp}/s.json"], "--tol: must be > 0"),
    (["section", "--settings", "fig5", "--nc", "2", "--tol", "nan", "--json", "{tmp}/s.json"], "--tol: must be finite"),
    (["section", "--settings", "fig5", "--nc", "2", "--slack", "some", "--json", "{tmp}/s.json"], "invalid choice"),
    (["section", "--settings", "fig5", "--nc", "2", "--json", ""], "--json: must be a file or directory path"),
    (["section", "--settings", "fig5", "--nc", "2", "--json", "{tmp}"], "is a directory, expected a file"),
    (["section", "--settings", "fig5", "--nc", "2"], "required: --json"),
    # bench
    (["bench", "--nc", "100000"], "--nc: must be an integer in [1, 200], got '100000'"),
    (["bench", "--nc", "0"], "--nc: must be an integer in [1, 200]"),
    (["bench", "--nc", "5", "5"], "--nc lists a value twice"),
    (["bench", "--backends", "nope"], "invalid choice: 'nope'"),
    (["bench", "--backends", "daqp", "daqp"], "--backends lists a value twice"),
    (["bench", "--scenarios", "nope"], "invalid choice: 'nope'"),
    (["bench", "--repeats", "0"], "--repeats: must be an integer >= 1"),
    (["bench", "--stride", "-3"], "--stride: must be an integer >= 1"),
    (["bench", "--max-steps", "0"], "--max-steps: must be an integer >= 1"),
    (["bench", "--plant", "quadratic"], "invalid choice: 'quadratic'"),
    (["bench", "--report", "{tmp}/r.json", "--no-report"], "--report and --no-report exclude each other"),
    (["bench", "--json", ""], "--json: must be a file or directory path"),
    (["bench", "--json", "{tmp}"], "is a directory, expected a file"),
    (["bench", "--report", "{file}/r.json"], "is not a directory"),
    # certify
    (["certify", "--nc", "0", "--samples", "10"], "--nc: must be an integer in [1, 200]"),
    (["certify", "--nc", "1000", "--samples", "10"], "--nc: must be an integer in [1, 200]"),
    (["certify", "--nc", "5", "--samples", "0"], "--samples: must be an integer >= 1"),
    (["certify", "--nc", "5"], "required: --samples"),
    (["certify", "--nc", "5", "--samples", "10", "--beta", "2"], "--beta must be in (0, 1), got 2"),
    (["certify", "--nc", "5", "--samples", "10", "--beta", "0"], "--beta must be in (0, 1), got 0"),
    (["certify", "--nc", "5", "--samples", "10", "--beta", "nan"], "--beta: must be finite"),
    (["certify", "--nc", "5", "--samples", "10", "--seed", "-1"], "--seed: must be an integer >= 0"),
    (["certify", "--nc", "5", "--samples", "10", "--box-scale", "0"], "--box-scale: must be > 0"),
    (["certify", "--nc", "5", "--samples", "10", "--thin", "0"], "--thin: must be an integer >= 1"),
    (["certify", "--nc", "5", "--samples", "10", "--json", "{tmp}"], "is a directory, expected a file"),
    (["certify", "--nc", "5", "--samples", "10", "--plot", ""], "--plot: must be a file or directory path"),
    # scoreboard
    (["scoreboard", "--repeats", "0"], "--repeats: must be an integer in [1, 100]"),
    (["scoreboard", "--repeats", "1000"], "--repeats: must be an integer in [1, 100]"),
    (["scoreboard", "--json", ""], "--json: must be a file or directory path"),
    (["scoreboard", "--json", "{tmp}"], "is a directory, expected a file"),
    # cache
    (["cache"], "required: action"),
    (["cache", "purge"], "invalid choice: 'purge'"),
    (["cache", "rebuild", "--workers", "0"], "--workers: must be an integer >= 1"),
    (["cache", "rebuild", "--scheduler", "no-port"], "scheduler must be 'local' or a Dask scheduler address"),
    (["cache", "rebuild", "--scheduler", "h:1", "--workers", "3"], "cannot be combined"),
]


def _argv(argv, tmp_path):
    (tmp_path / "afile").write_text("")
    return [a.replace("{tmp}", str(tmp_path)).replace("{file}", str(tmp_path / "afile")) for a in argv]


@pytest.mark.parametrize("argv, needle", BAD_INPUT, ids=[" ".join(a)[:60] or "(none)" for a, _ in BAD_INPUT])
def test_bad_input_is_one_line_and_exit_2_before_any_work(argv, needle, tmp_path, capsys):
    assert main(_argv(argv, tmp_path)) == 2
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and len(lines[0]) < 400, err[:1000]
    assert lines[0].startswith("cmdlib") and out == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]      # nothing written


@pytest.mark.parametrize("error, status", [("MASNotConverged", 2), ("ZeroDivisionError", None)])
def test_errors_the_library_names_are_one_line_bugs_keep_their_traceback(tmp_path, monkeypatch, capsys, error,
                                                                         status):
    from cmdlib.cli import simulate
    from cmdlib.sets import MASNotConverged

    def fail(*args, **kwargs):
        raise MASNotConverged(1000, 5000) if error == "MASNotConverged" else ZeroDivisionError("a bug")

    monkeypatch.setattr(simulate.closedloop, "run_scenario", fail)
    argv = ["simulate", "step-y", "--out", str(tmp_path / "o")]
    if status is None:
        with pytest.raises(ZeroDivisionError):
            main(argv)
        return
    assert main(argv) == status
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("cmdlib simulate: error: ") and "1000" in line


def _python(code: str, stdin: str = "", timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], input=stdin, capture_output=True, text=True, timeout=timeout)


def test_bad_input_and_help_import_nothing_heavy(tmp_path):
    """Every case of the table, and --help, answered in one fresh process without numpy and co."""
    cases = [_argv(a, tmp_path) for a, _ in BAD_INPUT] + [["--help"], ["bench", "--help"], ["certify", "--help"]]
    code = textwrap.dedent(f"""
        import contextlib, io, json, sys
        from cmdlib.cli import main
        codes = []
        for argv in json.loads(sys.stdin.read()):
            with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
                codes.append(main(argv))
        print(json.dumps({{"codes": codes, "heavy": [m for m in {HEAVY!r} if m in sys.modules]}}))
    """)
    proc = _python(code, json.dumps(cases))
    assert proc.returncode == 0, proc.stderr
    answer = json.loads(proc.stdout)
    assert answer["codes"] == [2] * len(BAD_INPUT) + [0, 0, 0]
    assert answer["heavy"] == []


def test_import_cmdlib_loads_nothing_heavy_and_the_front_door_resolves():
    proc = _python(f"import sys, cmdlib; print([m for m in {HEAVY!r} if m in sys.modules])")
    assert proc.returncode == 0 and proc.stdout.strip() == "[]", proc.stderr
    import importlib

    for name in cmdlib.__all__:
        target = cmdlib._FRONT_DOOR[name]
        module, _, attribute = target.partition(":")
        expected = importlib.import_module(module)
        assert getattr(cmdlib, name) is (getattr(expected, attribute) if attribute else expected), name
    assert set(cmdlib.__all__) <= set(dir(cmdlib))
    assert cmdlib.__version__
    with pytest.raises(AttributeError, match="no attribute 'no_such_name'"):
        cmdlib.no_such_name                                                          # noqa: B018


#: Imported by a parser or an argument check, these would make every one-line answer wait (numpy
#: and python-control's signal stack take 1-2 s to import; the answers take 0.05-0.1 s without them).
HEAVY_MODULES = ("numpy", "scipy", "control", "cvxpy", "sympy", "matplotlib")


@pytest.mark.parametrize("args", [["--help"], ["simulate", "step-y", "--out", ""], ["bench", "--nc", "100000"],
                                  ["campaign", "--help"], ["campaign", "--runs", "99999999999", "--out", "c"],
                                  ["montecarlo", "--help"], ["montecarlo", "--runs", "0"], ["export", "--help"],
                                  ["export", "--nc", "100000", "--out", "e"], ["navigate", "--help"],
                                  ["certify", "--help"], ["section", "--help"], ["cache", "--help"]])
def test_help_and_argument_errors_import_nothing_heavy(args, tmp_path):
    """``--help`` and argument errors answer before any numerical library is imported."""
    probe = ("import sys\nfrom cmdlib.cli import main\ntry:\n    rc = main(sys.argv[1:])\n"
             "except SystemExit as exc:\n    rc = exc.code\n"
             f"print('RESULT', rc, *sorted(m for m in {HEAVY_MODULES!r} if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", probe, *args], capture_output=True, text=True, timeout=60,
                          cwd=tmp_path)
    rc, *imported = proc.stdout.split("RESULT", 1)[1].split()
    assert rc in ("0", "2") and imported == [], (proc.stdout[-300:], proc.stderr[-300:])


def test_help_lists_subcommands(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert all(name in out and help_line[:30] in out for name, (_, help_line) in COMMANDS.items())
    sub = build_parser()._subparsers._group_actions[0].choices
    assert set(COMMANDS) <= set(sub)


def test_the_names_the_parsers_accept_are_the_library_s():
    """common.py spells the names (parsing imports no numpy); here they meet the library's."""
    from cmdlib import closedloop, controller, export, model, qp
    from cmdlib.analysis import campaign, certify, feasibility, timing
    from cmdlib.cli import bench, section
    from cmdlib.cli import certify as cli_certify
    from cmdlib.controller import settings

    scenarios = closedloop.SCENARIOS
    assert common.SCENARIO_NAMES == tuple(scenarios) == scenario_names()
    assert common.HEADING_SCENARIOS == tuple(n for n, sc in scenarios.items() if "phi" in dict(sc.options)) \
        == tuple(n for n, sc in scenarios.items() if sc.heading_aware)
    for name, sc in scenarios.items():
        assert common.scenario_states(name) == (model.STATE_NAMES if sc.model is None else sc.model.state_names)
    assert common.BACKENDS == qp.BACKENDS and tuple(timing.STEP_BACKENDS) == qp.BACKENDS + bench.C_BACKENDS
    assert common.STATE_NAMES == model.STATE_NAMES
    assert common.MAX_N_C == settings.MAX_N_C and common.INPUT_LIMIT_TOL == controller.INPUT_LIMIT_TOL
    assert (section.FIGURES, section.SLACK_MODES) == (feasibility.FIGURES, feasibility.SLACK_MODES)
    assert (bench.FULL_N_C, bench.PAPER_SCENARIOS) == (timing.FULL_N_C, timing.PAPER_SCENARIOS)
    assert cli_certify.DEFAULT_BETA == certify.DEFAULT_BETA
    assert (common.CAMPAIGN_PLANTS, common.MAX_RUNS, common.MAX_DURATION) == \
        (campaign.PLANTS, campaign.MAX_RUNS, campaign.MAX_DURATION)
    assert (common.EXPORT_SETTINGS, common.EXPORT_PARAMS, common.EXPORT_PRECISIONS) == \
        (export.SETTINGS_NAMES, tuple(export.PARAMS), export.PRECISIONS)


# --------------------------------------------------------------------------- interrupts
def _as_in_a_terminal() -> None:
    """The child takes Ctrl-C as a command run from a terminal does, whatever this process inherited
    (a runner started as a background job ignores SIGINT, and its children would too)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _interrupt(args, delay: float, cwd) -> subprocess.CompletedProcess:
    proc = subprocess.Popen([sys.executable, "-m", "cmdlib", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=cwd, preexec_fn=_as_in_a_terminal)
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


@pytest.mark.parametrize("delay", [0.3, 0.6, 1.0, 1.6, 2.5])
def test_an_interrupt_at_any_moment_is_one_line_and_exit_130(tmp_path, delay):
    """From the imports (the first seconds) to the run itself: never a traceback.  (Before the
    interpreter runs the first line of cmdlib, about 0.1 s here, an interrupt is Python's own.)  The
    run is the longest scenario at n_c = 28 stepped through cvxpy + clarabel, the slowest backend
    (minutes), so that no delay outlasts it."""
    proc = _interrupt(["simulate", "heading-step", "--nc", "28", "--backend", "cvxpy-clarabel",
                       "--out", str(tmp_path / "o")], delay, tmp_path)
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 130, (proc.returncode, proc.stderr)
    assert proc.stderr.strip().splitlines()[-1] in ("cmdlib simulate: interrupted", "cmdlib: interrupted")
    assert len([line for line in proc.stderr.splitlines() if "interrupted" in line]) == 1
    assert not (tmp_path / "o" / "summary.json").exists()


def test_an_interrupt_a_library_turned_into_its_own_error_is_an_interrupt():
    """A library that catches Ctrl-C while it is imported and raises its own error from it is still
    an interrupt (one line, exit 130), not a traceback; any other foreign error stays a traceback."""
    from cmdlib import cli

    def interrupted(args):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as exc:
            raise ImportError("cannot import name 'x'") from exc

    def bug(args):
        raise ImportError("cannot import name 'y'")

    with pytest.raises(KeyboardInterrupt):
        cli._run(argparse.Namespace(func=interrupted, command="simulate"))
    with pytest.raises(ImportError, match="'y'"):
        cli._run(argparse.Namespace(func=bug, command="simulate"))


def test_an_interrupt_of_the_pinned_bench_is_one_line(tmp_path):
    """bench re-executes itself with BLAS pinned: parent and child get Ctrl-C, one of them answers."""
    env_free = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    proc = subprocess.Popen([sys.executable, "-m", "cmdlib", "bench", "--quick", "--no-one-off"], env=env_free,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    time.sleep(2.0)
    os.killpg(proc.pid, signal.SIGINT)                       # as Ctrl-C: the whole process group
    out, err = proc.communicate(timeout=60)
    assert "Traceback" not in err, err
    assert proc.returncode == 130 and len([line for line in err.splitlines() if "interrupted" in line]) == 1, err


# --------------------------------------------------------------------------- a real run
def test_simulate_writes_timeseries_and_summary(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["simulate", "step-y", "--out", str(out), "--csv"]) == 0
    with np.load(out / "timeseries.npz", allow_pickle=False) as data:
        t, x, u, ref = data["t"], data["x"], data["u"], data["ref"]
        N = t.shape[0]
        assert t.shape == (N,) and x.shape == (N, 8) and u.shape == (N, 4) and ref.shape == (N, 3)
        for name in ("c0", "c_inf", "slack", "J", "solve_time", "step_time", "iterations", "status", "in_mas",
                     "clipped", "excess"):
            assert data[name].shape[0] == N, name
        excess = data["excess"]
    assert N == int(np.floor(6.0 / 0.035 + 1e-9)) + 1
    np.testing.assert_allclose(np.diff(t), 0.035)
    assert np.all(ref[t < 2.0 - 1e-12, 1] == 0.0) and np.all(ref[t >= 2.0, 1] == 1.0)
    summary = json.loads((out / "summary.json").read_text())
    for key in (
        "max_abs_input", "input_violation", "output_violation", "final_tracking_error", "mas_entry_time",
        "solve_time_median", "solve_time_max", "step_time_median", "step_time_max", "paper",
    ):
        assert key in summary, key
    assert summary["scenario"] == "step-y"
    assert summary["max_abs_input"] == pytest.approx(np.abs(u).max())
    assert summary["input_violation"] == float(np.max(excess)) <= 1e-9      # before the safety clip
    assert summary["n_clipped"] == 0
    assert set(summary["output_violation"]) == {"theta_p", "v_x", "v_y", "phi_dot"}
    assert (out / "timeseries.csv").read_text().count("\n") == N + 1
    assert "wrote" in capsys.readouterr().out
