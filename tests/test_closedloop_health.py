"""Run health, falls, argument checks, run directories and the ``simulate`` command (cmdlib.closedloop).

Every test here can fail: the fall is first shown to happen with the stop switched off, the
counts of failed solves come from a controller that fails on known steps, and the command's
exit status is read from real runs.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from dataclasses import dataclass, field

import numpy as np
import pytest

from cmdlib.cli import main
from cmdlib.cli import simulate as cli_simulate
from cmdlib.cli.common import EXIT_FAILED_CHECK, EXIT_FELL, EXIT_OK
from cmdlib.closedloop import (CSV_NAME, FALL_THETA_P, FELL_STATUS, NPZ_NAME, SUMMARY_NAME, SimulationResult,
                               get_scenario, input_violation, max_abs_input, scenario_summary, simulate, step_reference,
                               summary_rows, waypoint_reference)
from cmdlib.closedloop.loop import MAX_STEPS
from cmdlib.closedloop.metrics import longest_run
from cmdlib.controller import INPUT_LIMIT_TOL, DualModeMPC, Limits, StepResult, design_controller, paper_settings

TS = 0.035
#: The start of the integrity issue: sideways and yawing fast with a slight lean, reference at the origin.
FALLING_START = np.array([0.0, 0.0, 0.0, 0.013, -0.94, -1.93, 2.9, 0.0])


@pytest.fixture(scope="module")
def paper_design():
    return design_controller(paper_settings())


@pytest.fixture(scope="module")
def fallen(paper_design):
    return simulate(DualModeMPC(paper_design), FALLING_START, np.zeros(3), 6.0, name="step-y")


# ---------------------------------------------------------------------------
# A stand-in controller whose QP "fails" on chosen steps
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class _Settings:
    Ts: float = TS
    n_c: int = 2
    n_r: int = 2
    limits: Limits = field(default_factory=Limits)


@dataclass(frozen=True, eq=False)
class _Design:
    settings: _Settings = field(default_factory=_Settings)
    params: object = None
    n_r: int = 2
    A: np.ndarray = field(default_factory=lambda: np.eye(8))
    B: np.ndarray = field(default_factory=lambda: np.zeros((8, 4)))


class ScriptedController:
    """Zero input; the QP 'fails' on the steps in ``failing``; logs a warning per failure."""

    backend = "scripted"

    def __init__(self, failing=(), in_mas=True, log=None):
        self.design = _Design()
        self.failing = set(failing)
        self.in_mas = in_mas
        self.log = log
        self.k = 0

    def reset(self):
        self.k = 0

    def step(self, x, r_preview):
        fail = self.k in self.failing
        self.k += 1
        if fail and self.log is not None:
            self.log.warning("scripted failure at step %d", self.k - 1)
        return StepResult(u=np.zeros(4), c_hat=np.zeros(8), c0=np.zeros(4), c_inf=np.zeros(4), slack=np.zeros(1),
                          cost=0.0, status="safe-action:infeasible" if fail else "optimal", success=not fail,
                          iterations=0, solve_time_s=0.0, step_time_s=0.0, in_mas=self.in_mas and not fail,
                          used_safe_action=fail, excess=-self.design.settings.limits.torque)


# ---------------------------------------------------------------------------
# Falls
# ---------------------------------------------------------------------------
def test_the_falling_start_falls_without_the_stop(paper_design):
    res = simulate(DualModeMPC(paper_design), FALLING_START, np.zeros(3), 3.0, fall_angle=math.inf)
    assert np.abs(res.x[:, 3]).max() > FALL_THETA_P   # the pendulum swings through the ground
    assert not res.health.fell


def test_the_falling_start_is_reported_as_a_fall(fallen):
    h = fallen.health
    assert h.fell and h.truncated and not h.ended_in_mas
    k = int(np.argmax(np.abs(fallen.x[:, 3]) >= FALL_THETA_P))
    assert k == fallen.n_samples - 1                      # the run stopped at the first fallen instant
    assert np.all(np.abs(fallen.x[:-1, 3]) < FALL_THETA_P)
    assert fallen.fall_time == pytest.approx(fallen.t[-1]) and 1.0 < fallen.fall_time < 6.0
    assert fallen.status[-1] == FELL_STATUS and np.all(fallen.u[-1] == 0.0)
    assert h.n_control_steps == fallen.n_samples - 1
    assert h.n_qp_failures == int(np.sum(~fallen.success[:-1])) > 0
    assert h.longest_safe_action_run == longest_run(fallen.safe_action) >= 1
    assert not h.ok
    s = fallen.summary()
    assert s["health"]["fell"] is True and s["health"]["fall_time"] == pytest.approx(fallen.fall_time)
    assert s["n_failed_solves"] == h.n_qp_failures
    json.dumps(s, allow_nan=False)


def test_a_start_lying_down_is_a_fall(paper_design):
    x0 = np.zeros(8)
    x0[3] = math.pi / 2
    res = simulate(DualModeMPC(paper_design), x0, np.zeros(3), 1.0)
    assert res.health.fell and res.fall_time == 0.0 and res.n_samples == 1
    assert res.health.n_control_steps == 0 and res.health.n_qp_failures == 0
    np.testing.assert_array_equal(res.x_end, x0)
    json.dumps(res.summary(), allow_nan=False)


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")  # scipy's error estimate of inf
def test_a_non_finite_state_ends_the_run_without_an_exception():
    class Exploding:
        def rhs(self, t, x, u):
            return np.full(8, np.inf) if t > 0.1 else np.zeros(8)

    res = simulate(ScriptedController(), np.zeros(8), np.zeros(3), 1.0, plant=Exploding())
    assert res.health.fell and "diverged" in res.fall_reason and res.fall_time == pytest.approx(3 * TS)
    assert not np.all(np.isfinite(res.x_end)) and np.all(np.isfinite(res.x))
    assert res.n_samples < int(1.0 / TS) + 1


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
def test_a_non_finite_linear_step_ends_the_run():
    class Blowing(ScriptedController):
        def __init__(self):
            super().__init__()
            self.design = _Design(A=np.eye(8) * 1e200)

    x0 = np.zeros(8)
    x0[0] = 1.0
    res = simulate(Blowing(), x0, np.zeros(3), 1.0, plant="linear")
    assert res.health.fell and res.fall_reason == "the state became non-finite"
    assert res.n_samples == 2 and res.fall_time == pytest.approx(2 * TS)


def test_health_counts_failures_runs_and_recovery():
    failing = {3, 4, 5, 9}
    res = simulate(ScriptedController(failing), np.zeros(8), np.zeros(3), 0.5, plant="linear")
    h = res.health
    assert (h.n_qp_failures, h.longest_safe_action_run) == (4, 3)
    assert not h.ended_in_safe_action and h.ended_in_mas and h.ok and not h.fell
    last = int(math.floor(0.5 / TS + 1e-9))
    res = simulate(ScriptedController({last - 1, last}), np.zeros(8), np.zeros(3), 0.5, plant="linear")
    assert res.health.ended_in_safe_action and not res.health.ended_in_mas and not res.health.ok


def test_a_failing_run_logs_one_warning_with_the_count(fallen, paper_design, caplog):
    caplog.set_level(logging.WARNING)
    res = simulate(DualModeMPC(paper_design), FALLING_START, np.zeros(3), 6.0)
    records = [r for r in caplog.records if r.name.startswith("cmdlib")]
    assert len(records) == 1 and records[0].name == "cmdlib.closedloop.loop"
    msg = records[0].getMessage()
    assert f"{res.health.n_qp_failures} of {res.health.n_control_steps} QP solves failed" in msg
    assert "fell" in msg
    # the controller's own logger works again after the run
    assert not logging.getLogger("cmdlib.controller.online").filters


def test_held_back_messages_are_counted():
    log = logging.getLogger("cmdlib.test_stand_in")
    res = simulate(ScriptedController({1, 2}, log=log), np.zeros(8), np.zeros(3), 0.2, plant="linear")
    assert res.health.n_qp_failures == 2
    assert not log.filters


# ---------------------------------------------------------------------------
# Bad input: one ValueError naming the argument
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, needle", [
    ({"x0": np.zeros((2, 4))}, "x0"),
    ({"x0": np.zeros(8) + 1j}, "x0"),
    ({"x0": np.r_[np.zeros(7), np.nan]}, "x0"),
    ({"rtol": -1}, "rtol"),
    ({"atol": 0.0}, "atol"),
    ({"duration": 1e12}, "duration"),
    ({"duration": -1.0}, "duration"),
    ({"Ts": -0.01}, "Ts"),
    ({"reference_Ts": 0.0}, "reference_Ts"),
    ({"fall_angle": 0.0}, "fall_angle"),
    ({"method": "Euler"}, "method"),
])
def test_bad_arguments_raise_one_value_error_naming_them(kwargs, needle):
    args = {"x0": np.zeros(8), "duration": 0.1, **kwargs}
    with pytest.raises(ValueError, match=needle):
        simulate(ScriptedController(), args.pop("x0"), np.zeros(3), args.pop("duration"), plant="linear", **args)


def test_step_count_bound_and_bad_controller():
    with pytest.raises(ValueError, match="MAX_STEPS"):
        simulate(ScriptedController(), np.zeros(8), np.zeros(3), MAX_STEPS * TS, plant="linear")
    with pytest.raises(TypeError, match="controller"):
        simulate(object(), np.zeros(8), np.zeros(3), 0.1)


@pytest.mark.parametrize("kwargs, needle", [
    ({"amplitude": math.nan}, "amplitude"), ({"amplitude": math.inf}, "amplitude"),
    ({"t_step": -1.0}, "t_step"), ({"Ts": 0.0}, "Ts"),
])
def test_step_reference_refuses_bad_numbers(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        step_reference("y", **kwargs)


def test_waypoint_reference_holds_each_waypoint_for_its_dwell():
    W = [[0.0, 0.0, 0.0], [1.0, 0.5, 0.2]]
    ref = waypoint_reference(W, TS, [0.35, 0.07])
    assert len(ref) == 12 and ref.Ts == TS
    np.testing.assert_array_equal(ref.values[:10], np.tile(W[0], (10, 1)))
    np.testing.assert_array_equal(ref.at(100), W[1])
    with pytest.raises(ValueError, match="dwell"):
        waypoint_reference(W, TS, [0.35, 0.001])


# ---------------------------------------------------------------------------
# The torque limit, measured before the safety clip
# ---------------------------------------------------------------------------
class _Recording:
    """A DualModeMPC whose QP backend returns a bad solution (or fails); records every StepResult."""

    def __init__(self, design, how):
        self.mpc = DualModeMPC(design)
        self.design, self.backend, self.steps = design, f"broken-{how}", []
        solve = self.mpc.solver.solve

        def broken(b, **kwargs):
            sol = solve(b, **kwargs)
            if how == "fails":
                return dataclasses.replace(sol, w=np.full_like(sol.w, np.nan), success=False, status="infeasible")
            return dataclasses.replace(sol, w=4.0 * sol.w)        # "optimal", but four times the optimum

        self.mpc.solver.solve = broken

    def reset(self):
        self.mpc.reset()
        self.steps = []

    def step(self, x, r_preview):
        res = self.mpc.step(x, r_preview)
        self.steps.append(res)
        return res


@pytest.mark.parametrize("how", ["bad-solution", "fails"])
def test_an_input_over_the_limit_before_the_clip_is_reported(paper_design, how):
    """Every figure of the torque limit sees an input the controller had to clip; the applied one cannot."""
    ctrl = _Recording(paper_design, how)
    x0 = np.zeros(8)
    x0[3], x0[5] = 0.2, 1.5                      # leaning and moving: the QP (and the plain law) saturate
    res = simulate(ctrl, x0, np.zeros(3), 1.0, plant="linear")
    tau = paper_design.settings.limits.torque
    excess = np.array([s.excess for s in ctrl.steps])
    assert np.all([s.excess == np.abs(s.u).max() - tau for s in ctrl.steps if not s.clipped])
    assert excess.max() > 0.01 and [s.clipped for s in ctrl.steps] == list(excess > INPUT_LIMIT_TOL)
    assert all(np.abs(s.u).max() <= tau for s in ctrl.steps)                 # the applied input: clipped
    np.testing.assert_array_equal(res.excess[:len(excess)], excess)
    n_clipped = int(np.sum(excess > INPUT_LIMIT_TOL))
    assert n_clipped >= 1 and res.health.n_clipped == n_clipped == int(np.sum(res.clipped))
    s = res.summary()
    assert input_violation(res) == res.health.input_violation == s["input_violation"] == excess.max()
    assert s["n_clipped"] == n_clipped and s["health"]["n_clipped"] == n_clipped
    assert max_abs_input(res) == s["max_abs_input"] <= tau          # the clipped figure says "held"
    assert max_abs_input(res) - tau <= INPUT_LIMIT_TOL < input_violation(res)


def test_the_excess_survives_the_run_directory_and_old_files_are_refused(paper_design, tmp_path):
    ctrl = _Recording(paper_design, "fails")
    x0 = np.zeros(8)
    x0[3] = 0.2
    res = simulate(ctrl, x0, np.zeros(3), 0.5, plant="linear")
    res.save(tmp_path, csv=True)
    back = SimulationResult.from_npz(tmp_path / NPZ_NAME)
    np.testing.assert_array_equal(back.excess, res.excess)
    assert input_violation(back) == input_violation(res) > 0
    header = (tmp_path / CSV_NAME).read_text().splitlines()[0].split(",")
    assert header[-2:] == ["clipped", "excess"]
    with np.load(tmp_path / NPZ_NAME) as data:                      # a file written before the excess existed
        old = {k: data[k] for k in data.files if k != "excess"}
    np.savez(tmp_path / "old.npz", **old)
    with pytest.raises(ValueError, match="no excess series"):
        SimulationResult.from_npz(tmp_path / "old.npz")


# ---------------------------------------------------------------------------
# Results: timings, tables, run directories
# ---------------------------------------------------------------------------
def _short_run():
    return simulate(ScriptedController({2}), np.zeros(8), step_reference("y", 0.1, 1.0), 0.35, plant="linear",
                    name="step-y")


def test_with_timings_replaces_only_the_times():
    res = _short_run()
    step = np.linspace(1e-3, 2e-3, res.n_samples)
    new = res.with_timings(step, step / 2)
    np.testing.assert_array_equal(new.step_time, step)
    np.testing.assert_array_equal(new.solve_time, step / 2)
    for name in ("t", "x", "u", "ref", "status", "success", "x_end"):
        np.testing.assert_array_equal(getattr(new, name), getattr(res, name))
    assert new.summary()["step_time_max"] == pytest.approx(2e-3)
    assert new.summary()["step_time_peak_at"] == pytest.approx(res.t[-1])
    with pytest.raises(ValueError, match="step_time"):
        res.with_timings(step[:-1], step)
    with pytest.raises(ValueError, match="solve_time"):
        res.with_timings(step, -step)


def test_longest_run_and_summary_rows():
    assert longest_run([]) == 0 and longest_run([0, 0]) == 0
    assert longest_run([1, 1, 0, 1, 1, 1, 0]) == 3 and longest_run([1]) == 1
    summaries = {"a": {"n_c": 10, "rms": [0.1, 0.2, 0.0], "t": 2e-3, "stopping": None},
                 "b": {"n_c": 28, "rms": [0.3, 0.4, 0.0], "t": 5e-3, "stopping": {"d": 0.5}}}
    rows = summary_rows(summaries, {"n_c": "n_c", "rms y": "rms.1", "t (ms)": ("t", 1e3), "d": "stopping.d"},
                        label="scenario")
    assert rows == [{"scenario": "a", "n_c": 10, "rms y": 0.2, "t (ms)": 2.0, "d": None},
                    {"scenario": "b", "n_c": 28, "rms y": 0.4, "t (ms)": 5.0, "d": 0.5}]
    with pytest.raises(ValueError, match="nope"):
        summary_rows(summaries, {"x": "nope"})


def test_run_directory_never_mixes_two_runs(tmp_path):
    res = _short_run()
    first = res.save(tmp_path, csv=True)
    assert set(first) == {NPZ_NAME, CSV_NAME, SUMMARY_NAME}
    assert json.loads((tmp_path / SUMMARY_NAME).read_text())["files"] == sorted(first)
    second = res.save(tmp_path)                   # no csv this time: the stale one goes
    assert not (tmp_path / CSV_NAME).exists()
    assert json.loads((tmp_path / SUMMARY_NAME).read_text())["files"] == sorted(second)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(second)   # no temporary files left
    back = SimulationResult.from_npz(tmp_path / NPZ_NAME)
    np.testing.assert_array_equal(back.x, res.x)
    assert back.health == res.health


def test_an_interrupted_save_leaves_no_summary_of_the_earlier_run(tmp_path, monkeypatch):
    res = _short_run()
    res.save(tmp_path)

    def broken(self, path):
        raise OSError("disk full")

    monkeypatch.setattr(SimulationResult, "to_npz", broken)
    with pytest.raises(OSError):
        res.save(tmp_path)
    assert not (tmp_path / SUMMARY_NAME).exists()


def test_fallen_run_round_trips_through_npz(fallen, tmp_path):
    back = SimulationResult.from_npz(fallen.to_npz(tmp_path / "f.npz"))
    assert back.health == fallen.health and back.fell


# ---------------------------------------------------------------------------
# Scenario summaries and the command
# ---------------------------------------------------------------------------
def test_scenario_summary_reports_the_horizon_that_ran():
    own = get_scenario("figure8-nc28")
    assert "28" in own.describe() and own.describe(28) == own.describe()
    res = simulate(ScriptedController(), np.zeros(8), np.zeros(3), 0.1, plant="linear", name="figure8-nc28")
    s = scenario_summary(res)                    # the stand-in runs n_c = n_r = 2
    assert (s["n_c"], s["n_r"]) == (2, 2)
    assert "n_c = n_r = 2" in s["description"] and "n_c = n_r = 28" in s["description"]
    assert s["paper"] == {} and s["paper_horizon"] == {"n_c": 28, "n_r": 28}


def test_simulate_nc_override_summary_says_what_ran(tmp_path, capsys):
    out = tmp_path / "nc5"
    assert main(["simulate", "figure8-nc28", "--nc", "5", "--plant", "linear", "--out", str(out)]) == EXIT_OK
    s = json.loads((out / SUMMARY_NAME).read_text())
    assert (s["n_c"], s["n_r"]) == (5, 5)
    assert s["description"].endswith("n_c = n_r = 5 (the scenario's own horizon: n_c = n_r = 28)")
    assert s["paper"] == {}
    assert s["health"]["fell"] is False


def test_simulate_exits_3_when_the_robot_falls(fallen, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(cli_simulate.closedloop, "run_scenario", lambda *a, **k: fallen)
    out = tmp_path / "fell"
    assert main(["simulate", "step-y", "--out", str(out), "--csv"]) == EXIT_FELL
    err = capsys.readouterr().err.strip().splitlines()
    # the safe actions on the way down asked for more than the limit: reported too, the fall decides the status
    assert len(err) == 2 and "torque limit exceeded" in err[0] and "fell" in err[1]
    s = json.loads((out / SUMMARY_NAME).read_text())
    assert s["health"]["fell"] is True and (out / NPZ_NAME).exists() and (out / CSV_NAME).exists()
    assert s["input_violation"] > 1.0 and s["max_abs_input"] <= s["torque_limit"] and s["n_clipped"] > 0


def test_simulate_exits_3_when_the_qp_never_recovers(tmp_path, monkeypatch, capsys):
    last = int(math.floor(0.35 / TS + 1e-9))
    res = simulate(ScriptedController({last}), np.zeros(8), np.zeros(3), 0.35, plant="linear", name="step-y")
    monkeypatch.setattr(cli_simulate.closedloop, "run_scenario", lambda *a, **k: res)
    assert main(["simulate", "step-y", "--out", str(tmp_path / "o")]) == EXIT_FELL
    assert "never recovered" in capsys.readouterr().err


def test_simulate_exits_1_on_the_torque_limit(tmp_path, monkeypatch, capsys):
    """Exit 1 reads the excess before the safety clip: the applied input stays within the limit."""
    res = _short_run()
    for excess, status in ((INPUT_LIMIT_TOL / 2, EXIT_OK), (0.05, EXIT_FAILED_CHECK)):
        e = res.excess.copy()
        e[1] = excess
        run = dataclasses.replace(res, excess=e, clipped=e > INPUT_LIMIT_TOL)
        assert np.abs(run.u).max() <= run.settings["torque_limit"]
        monkeypatch.setattr(cli_simulate.closedloop, "run_scenario", lambda *a, run=run, **k: run)
        assert main(["simulate", "step-y", "--out", str(tmp_path / "o")]) == status
    err = capsys.readouterr().err
    assert "torque limit exceeded by 0.05 N m before the safety clip (1 steps clipped)" in err
    summary = json.loads((tmp_path / "o" / SUMMARY_NAME).read_text())
    assert summary["input_violation"] == 0.05 and summary["n_clipped"] == 1 and summary["health"]["n_clipped"] == 1


def test_simulate_help_documents_the_exit_codes(capsys):
    assert main(["simulate", "--help"]) == 0
    text = capsys.readouterr().out
    assert "exit status" in text and f"{EXIT_FELL}  the robot fell" in text and f"{EXIT_FAILED_CHECK}  the controller's input exceeded" in text


def test_the_cli_reports_the_falling_start_with_exit_3(tmp_path, capsys):
    """The integrity issue's start, from the command line: a fall, exit 3, health in summary.json."""
    out = tmp_path / "fall"
    argv = ["simulate", "disturbance-vy", "--x0", "v_x=-0.94", "--x0", "v_y=-1.93", "--x0", "phi_dot=2.9",
            "--x0", "theta_p=0.013", "--out", str(out)]
    assert main(argv) == EXIT_FELL
    summary = json.loads((out / SUMMARY_NAME).read_text())
    assert summary["health"]["fell"] is True
    assert "the robot fell" in capsys.readouterr().err
    settings = json.loads(str(np.load(out / NPZ_NAME)["settings_json"]))
    assert settings["x0"][4:7] == [-0.94, -1.93, 2.9] and settings["x0"][3] == 0.013


@pytest.mark.parametrize("item", ["v_q=1", "v_x", "v_x=nan", "v_x=abc"])
def test_bad_x0_is_one_line_and_exit_2(tmp_path, capsys, item):
    assert main(["simulate", "step-y", "--x0", item, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--x0" in err[0]
    assert not (tmp_path / "o").exists()
