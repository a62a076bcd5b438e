"""Tests of the command line ``python -m cmdlib`` (cmdlib.cli)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from cmdlib.cli import build_parser, main
from cmdlib.closedloop import scenario_names


def _run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "cmdlib", *args], capture_output=True, text=True, cwd=cwd, timeout=120)


def test_bad_scenario_name_exits_2_with_one_line_listing_valid_names(tmp_path):
    proc = _run("simulate", "no-such-scenario", "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "no-such-scenario" in lines[0]
    assert all(name in lines[0] for name in scenario_names())
    assert proc.stdout == ""
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["simulate", "step-y", "--plant", "quadratic", "--out", "o"], "nonlinear"),
        (["simulate", "step-y", "--backend", "nope", "--out", "o"], "daqp"),
        (["simulate", "step-y", "--nc", "0", "--out", "o"], "integer >= 1"),
        (["simulate", "step-y"], "--out"),
        (["frobnicate"], "simulate"),
    ],
)
def test_bad_options_exit_2_with_one_line(argv, needle, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err


def test_help_lists_subcommands(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "simulate" in out
    sub = build_parser()._subparsers._group_actions[0].choices
    assert "simulate" in sub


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
