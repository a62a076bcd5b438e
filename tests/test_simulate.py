"""Tests of cmdlib.closedloop: references, the loop, results, metrics and scenarios (Section IV).

The loop is checked against independent routes: the linear plant path against a hand
recursion x_{k+1} = A x_k + B u_k, the nonlinear plant against the linear one in the
small-signal limit (with the error shrinking quadratically), the integrator against a
tight solve_ivp run, the metrics against trajectories whose answers are known in closed
form, and the real controller's runs of every scenario against the hard torque limit.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cmdlib import model
from cmdlib.closedloop import (SCENARIOS, Reference, SimulationResult, constant_reference, cross_coupling_peak,
                               final_tracking_error, get_scenario, input_violation, lemniscate_reference,
                               mas_entry_time, max_abs_input, output_violation, overshoot, run_scenario, scenario_names,
                               scenario_settings, simulate, step_reference, stopping_distance_and_time)
from cmdlib.closedloop.references import as_reference
from cmdlib.controller import Limits, StepResult

TS = 0.035


# ---------------------------------------------------------------------------
# A stand-in controller with the DualModeMPC interface: the unconstrained LQR law
# u = -K (x - M_x r_{k+1}) + M_u r_{k+1} on the robot's linearisation.
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class _Settings:
    Ts: float = TS
    n_c: int = 4
    n_r: int = 4
    limits: Limits = field(default_factory=Limits)


@dataclass(frozen=True, eq=False)
class _Design:
    settings: _Settings
    A: np.ndarray
    B: np.ndarray
    K: np.ndarray
    M_x: np.ndarray
    M_u: np.ndarray
    params: object = None

    @property
    def n_r(self) -> int:
        return self.settings.n_r


class LQRStandIn:
    """Unconstrained LQR tracking law with the interface of cmdlib.controller.DualModeMPC."""

    backend = "lqr-stand-in"

    def __init__(self, design, clip=None):
        self.design = design
        self.clip = clip
        self.reset()

    def reset(self):
        self.windows = []
        self.states = []

    def step(self, x, r_preview):
        d = self.design
        r_preview = np.asarray(r_preview, dtype=float)
        assert r_preview.shape == (d.settings.n_r + 1, 3)
        self.windows.append(r_preview.copy())
        self.states.append(np.array(x, dtype=float))
        r = r_preview[0]
        u = -d.K @ (x - d.M_x @ r) + d.M_u @ r
        excess = float(np.max(np.abs(u))) - d.settings.limits.torque
        if self.clip is not None:
            u = np.clip(u, -self.clip, self.clip)
        return StepResult(
            u=u, c_hat=np.zeros(4 * d.settings.n_c), c0=np.zeros(4), c_inf=np.zeros(4), slack=np.zeros(2),
            cost=float(u @ u), status="optimal", success=True, iterations=0, solve_time_s=0.0,
            step_time_s=0.0, in_mas=True, used_safe_action=False, excess=excess,
        )


@pytest.fixture(scope="module")
def lqr_design():
    from scipy.linalg import solve_discrete_are

    Ac, Bc = model.linearise()
    A, B = model.discretise(Ac, Bc, TS)
    Q, R = np.diag([1, 1, 1, 0, 0, 0, 0, 0.01]), 0.2 * np.eye(4)
    X = solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)
    C = np.hstack([np.eye(3), np.zeros((3, 5))])
    M = np.linalg.pinv(np.block([[C, np.zeros((3, 4))], [A - np.eye(8), B]]))[:, :3]
    return _Design(settings=_Settings(), A=A, B=B, K=K, M_x=M[:8], M_u=M[8:])


# ---------------------------------------------------------------------------
# References
# ---------------------------------------------------------------------------
def test_preview_windows_at_the_ends():
    vals = np.arange(15, dtype=float).reshape(5, 3)
    ref = Reference(vals)
    np.testing.assert_array_equal(ref.preview(0, 2), vals[1:4])
    np.testing.assert_array_equal(ref.preview(2, 2), vals[[3, 4, 4]])
    np.testing.assert_array_equal(ref.preview(10, 2), vals[[4, 4, 4]])
    np.testing.assert_array_equal(ref.preview(0, 0), vals[[1]])
    np.testing.assert_array_equal(ref.constant_preview(0, 3), np.tile(vals[1], (4, 1)))
    np.testing.assert_array_equal(ref.sampled(7), vals[[0, 1, 2, 3, 4, 4, 4]])
    np.testing.assert_array_equal(ref.at(99), vals[4])
    with pytest.raises(ValueError, match="k must be >= 0"):
        ref.at(-1)
    with pytest.raises(ValueError, match="shape"):
        Reference(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="finite"):
        Reference([[0.0, np.nan, 0.0]])


def test_step_reference_switches_at_the_first_sample_at_or_after_t_step():
    ref = step_reference("y", 2.0, 1.0, Ts=TS)
    r = ref.sampled(100)
    k = int(np.flatnonzero(r[:, 1])[0])
    assert k == 58 and (k - 1) * TS < 2.0 <= k * TS
    assert np.all(r[k:, 1] == 1.0) and np.all(r[:, [0, 2]] == 0.0)
    assert np.all(step_reference("phi", 0.0, -0.5).sampled(3)[:, 2] == -0.5)
    with pytest.raises(ValueError, match="axis"):
        step_reference("z")


def test_lemniscate_starts_at_origin_with_period_and_extent():
    ref = lemniscate_reference(a=1.0, lap_time=10.0, Ts=TS, laps=2)
    N = round(10.0 / TS)
    v = ref.values
    assert v.shape == (2 * N + 1, 3)
    np.testing.assert_allclose(v[0], 0.0, atol=1e-15)
    np.testing.assert_allclose(v[N], 0.0, atol=1e-14)
    np.testing.assert_allclose(v[-1], 0.0, atol=1e-14)
    np.testing.assert_allclose(v[N : 2 * N], v[:N], atol=1e-12)  # periodic with N samples
    assert np.all(v[:, 2] == 0.0)
    assert v[1, 0] < 0 and v[1, 1] < 0  # "initial direction of down and left" (Fig 10)
    # lemniscate of Bernoulli with a = 1: half-width sqrt(2) a, half-height a / 2 (dense check)
    fine = lemniscate_reference(a=1.0, lap_time=10.0, Ts=1e-4).values
    assert abs(np.abs(fine[:, 0]).max() - math.sqrt(2)) < 1e-6
    assert abs(np.abs(fine[:, 1]).max() - 0.5) < 1e-6
    # every sample on the curve (x^2 + y^2)^2 = 2 a^2 (x^2 - y^2)
    x, y = v[:, 0], v[:, 1]
    np.testing.assert_allclose((x**2 + y**2) ** 2, 2 * (x**2 - y**2), atol=1e-12)


def test_as_reference_refuses_another_sample_time():
    with pytest.raises(ValueError, match="Ts"):
        as_reference(step_reference("x", Ts=0.01), TS)
    assert as_reference([1.0, 2.0, 3.0], TS).values.shape == (1, 3)
    np.testing.assert_array_equal(constant_reference((1.0, 2.0, 3.0)).preview(7, 2), [[1.0, 2.0, 3.0]] * 3)
    assert len(as_reference(np.zeros((7, 3)), TS)) == 7


# ---------------------------------------------------------------------------
# The loop
# ---------------------------------------------------------------------------
def test_linear_plant_equals_hand_recursion(lqr_design):
    ctrl = LQRStandIn(lqr_design, clip=0.1)
    ref = step_reference("y", 0.5, 1.0, Ts=TS)
    x0 = np.array([0.1, -0.2, 0.05, 0.02, 0.0, 0.3, 0.0, -0.1])
    # the clipped LQR loses this start (|theta_p| passes the fall angle after 0.9 s): the
    # recursion is checked over the whole run, so the fall stop is switched off
    res = simulate(ctrl, x0, ref, 2.0, plant="linear", fall_angle=math.inf)
    assert not res.health.fell
    A, B = lqr_design.A, lqr_design.B
    N = res.n_samples
    assert N == math.floor(2.0 / TS) + 1
    x = x0.copy()
    for k in range(N):
        np.testing.assert_array_equal(res.x[k], x)
        # the input is the controller's response to exactly this state and preview
        u = LQRStandIn(lqr_design, clip=0.1).step(x, ref.preview(k, 4)).u
        np.testing.assert_array_equal(res.u[k], u)
        x = A @ x + B @ u
    np.testing.assert_allclose(res.x_end, x, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(res.ref, ref.sampled(N))
    np.testing.assert_allclose(res.t, np.arange(N) * TS)


def test_controller_gets_the_preview_window_and_current_state(lqr_design):
    ctrl = LQRStandIn(lqr_design)
    ref = lemniscate_reference(Ts=TS)
    res = simulate(ctrl, np.zeros(8), ref, 1.0, plant="linear")
    assert len(ctrl.windows) == res.n_samples
    for k, w in enumerate(ctrl.windows):
        np.testing.assert_array_equal(w, ref.values[k + 1 : k + 6])
        np.testing.assert_array_equal(ctrl.states[k], res.x[k])
    res = simulate(ctrl, np.zeros(8), ref, 1.0, plant="linear", preview=False)
    for k, w in enumerate(ctrl.windows):
        np.testing.assert_array_equal(w, np.tile(ref.values[k + 1], (5, 1)))
    assert res.settings["preview"] is False


def test_nonlinear_plant_matches_linear_in_the_small_signal_limit(lqr_design):
    """Pure LQR from a tiny lean: the nonlinear plant follows the linear model, and the
    difference is second order (quartered when the lean is halved)."""
    ctrl = LQRStandIn(lqr_design)
    diffs = []
    for lean in (2e-3, 1e-3):
        x0 = np.zeros(8)
        x0[3] = lean
        x0[4] = 0.5 * lean  # some v_x too, so the yaw/translation coupling is excited
        lin = simulate(ctrl, x0, np.zeros(3), 1.5, plant="linear")
        nl = simulate(ctrl, x0, np.zeros(3), 1.5, plant="nonlinear")
        scale = np.abs(lin.x).max()
        diffs.append(np.abs(nl.x - lin.x).max())
        assert diffs[-1] < 1e-3 * scale
    # the mismatch is second order in the amplitude (measured ratio 4.00000)
    assert 3.9 < diffs[0] / diffs[1] < 4.1


def test_integrator_matches_tight_solve_ivp(lqr_design):
    ctrl = LQRStandIn(lqr_design, clip=0.1)
    x0 = np.array([0.0, 0.0, 0.0, 0.05, 0.2, 0.8, 0.5, 0.0])
    res = simulate(ctrl, x0, np.zeros(3), 0.5, plant="nonlinear")
    f = model.plant()
    for k in range(res.n_samples):
        sol = solve_ivp(f.rhs, (0.0, TS), res.x[k], method="DOP853", args=(res.u[k],), rtol=1e-12, atol=1e-13)
        nxt = res.x[k + 1] if k + 1 < res.n_samples else res.x_end
        np.testing.assert_allclose(nxt, sol.y[:, -1], rtol=0, atol=1e-7)
    alt = simulate(ctrl, x0, np.zeros(3), 0.5, plant="nonlinear", method="RK45", solve_ivp=True)
    np.testing.assert_allclose(alt.x, res.x, rtol=0, atol=1e-6)


def test_loop_failures_are_loud(lqr_design):
    class NaNController(LQRStandIn):
        def step(self, x, r_preview):
            out = super().step(x, r_preview)
            return dataclasses.replace(out, u=np.full(4, np.nan))

    with pytest.raises(RuntimeError, match="non-finite"):
        simulate(NaNController(lqr_design), np.zeros(8), np.zeros(3), 0.1, plant="linear")
    with pytest.raises(ValueError, match="x0"):
        simulate(LQRStandIn(lqr_design), np.zeros(7), np.zeros(3), 0.1)
    with pytest.raises(ValueError, match="plant"):
        simulate(LQRStandIn(lqr_design), np.zeros(8), np.zeros(3), 0.1, plant="quadratic")


def test_result_roundtrip_npz_csv(lqr_design, tmp_path):
    res = simulate(LQRStandIn(lqr_design, clip=0.1), np.r_[np.zeros(5), 0.5, 0, 0], np.zeros(3), 0.7)
    back = SimulationResult.from_npz(res.to_npz(tmp_path / "r.npz"))
    for name in ("t", "x", "u", "ref", "c0", "c_inf", "slack", "J", "status", "in_mas", "x_end"):
        np.testing.assert_array_equal(getattr(back, name), getattr(res, name))
    assert back.settings == res.settings
    lines = res.to_csv(tmp_path / "r.csv").read_text().splitlines()
    header = lines[0].split(",")
    assert header[:9] == ["t", "x", "y", "phi", "theta_p", "v_x", "v_y", "phi_dot", "theta_p_dot"]
    assert len(lines) == res.n_samples + 1 and len(lines[1].split(",")) == len(header)
    json.dumps(res.summary(), allow_nan=False)
    with pytest.raises(ValueError):  # frozen arrays
        res.x[0, 0] = 1.0


# ---------------------------------------------------------------------------
# Measurements on trajectories with known answers
# ---------------------------------------------------------------------------
def _synthetic(t, x, u=None, ref=None, in_mas=None, settings=None, excess=None):
    """A result of known series; ``excess`` defaults to that of ``u`` against 0.1 N m (nothing clipped)."""
    N = t.size
    z4 = np.zeros((N, 4))
    if excess is None:
        excess = np.max(np.abs(z4 if u is None else u), axis=1) - 0.1
    return SimulationResult(
        t=t, x=x, u=z4 if u is None else u, ref=np.zeros((N, 3)) if ref is None else ref, c0=z4, c_inf=z4,
        slack=np.zeros((N, 0)), J=np.zeros(N), solve_time=np.zeros(N), step_time=np.zeros(N),
        iterations=np.zeros(N, int), status=np.array(["optimal"] * N), success=np.ones(N, bool),
        in_mas=np.ones(N, bool) if in_mas is None else in_mas, safe_action=np.zeros(N, bool),
        clipped=excess > 1e-9, excess=excess, x_end=x[-1],
        settings=settings or {"Ts": TS, "torque_limit": 0.1, "output_limits": {"theta_p": 0.3, "v_x": 1.0, "v_y": 1.0, "phi_dot": 4.0}},
    )


def test_stopping_distance_and_time_of_constant_deceleration():
    v0, a = 1.0, 1.9
    t = np.arange(120) * TS
    v = v0 - a * t
    y = v0 * t - 0.5 * a * t**2
    x = np.zeros((t.size, 8))
    x[:, 1], x[:, 5] = y, v
    in_mas = t >= 0.56 - 1e-12
    in_mas[3] = True  # a transient visit does not count
    m = stopping_distance_and_time(_synthetic(t, x, in_mas=in_mas))
    assert m.stopping_time == pytest.approx(v0 / a, abs=1e-12)
    assert m.stopping_distance == pytest.approx(v0**2 / (2 * a), abs=1e-12)
    assert m.mas_entry_time == pytest.approx(t[np.argmax(in_mas[4:]) + 4])
    assert m.max_excursion == pytest.approx(np.abs(y).max())
    # mirrored motion gives the same numbers
    m2 = stopping_distance_and_time(_synthetic(t, -x, in_mas=in_mas))
    assert m2.stopping_distance == pytest.approx(m.stopping_distance) and m2.v0 == -1.0
    with pytest.raises(ValueError, match="non-zero initial"):
        stopping_distance_and_time(_synthetic(t, np.zeros((t.size, 8))))


def test_mas_entry_overshoot_and_violations():
    t = np.arange(6) * TS
    x = np.zeros((6, 8))
    assert mas_entry_time(_synthetic(t, x, in_mas=np.array([0, 1, 0, 1, 1, 1], bool))) == pytest.approx(t[3])
    assert mas_entry_time(_synthetic(t, x, in_mas=np.array([1, 1, 1, 1, 1, 0], bool))) is None
    assert mas_entry_time(_synthetic(t, x)) == 0.0
    ref = np.zeros((6, 3))
    ref[2:, 0] = 1.0
    x[:, 0] = [0, 0, 0.5, 1.07, 0.98, 1.0]
    x[:, 2] = [0, 0.01, -0.03, 0, 0, 0]
    x[:, 3] = [0, 0.31, 0, 0, 0, 0]
    u = np.zeros((6, 4))
    u[2, 1] = -0.1 - 2e-10
    res = _synthetic(t, x, u=u, ref=ref)
    assert overshoot(res, "x") == pytest.approx(0.07)
    assert cross_coupling_peak(res) == pytest.approx(0.03)
    assert max_abs_input(res) == pytest.approx(0.1 + 2e-10)
    assert input_violation(res) == pytest.approx(2e-10, abs=1e-15)
    # the applied input is clipped to the limit; the violation is read from the excess before the clip
    excess = np.full(6, -0.1)
    excess[4] = 0.03
    clipped = _synthetic(t, x, u=np.clip(u, -0.1, 0.1), ref=ref, excess=excess)
    assert max_abs_input(clipped) == pytest.approx(0.1) and input_violation(clipped) == pytest.approx(0.03)
    assert input_violation(clipped, limit=0.2) == pytest.approx(-0.07)
    assert clipped.health.n_clipped == 1 and clipped.health.input_violation == pytest.approx(0.03)
    assert clipped.summary()["input_violation"] == pytest.approx(0.03) and clipped.summary()["n_clipped"] == 1
    ov = output_violation(res)
    assert ov["theta_p"] == pytest.approx(0.01) and ov["v_y"] == pytest.approx(-1.0)
    np.testing.assert_allclose(final_tracking_error(res), [0.0, 0.0, 0.0])
    s = res.summary()
    assert s["overshoot"] == {"x": pytest.approx(0.07)} and s["stopping"] is None
    with pytest.raises(ValueError, match="does not step"):
        overshoot(res, "y")


# ---------------------------------------------------------------------------
# Scenarios with the real controller
# ---------------------------------------------------------------------------
def test_scenario_table_and_bad_name():
    for name in ("step-y", "step-x", "step-phi", "disturbance-vy", "regulation-vy1", "figure8"):
        assert name in SCENARIOS
    assert get_scenario("disturbance-vy").x0[5] == 2.0
    assert get_scenario("regulation-vy1").x0[5] == 1.0
    with pytest.raises(ValueError) as exc:
        run_scenario("step-z")
    assert all(n in str(exc.value) for n in scenario_names())
    s = scenario_settings("figure8", n_c=28)
    assert (s.n_c, s.n_r) == (28, 28)
    assert scenario_settings("figure8-nc28").n_c == 28
    assert scenario_settings("figure8").n_c == 10


_REAL = tuple(SCENARIOS)


@pytest.fixture(scope="module")
def scenario_runs():
    """Every scenario once (the n_c = 10 ones share one design)."""
    from cmdlib.controller import design_controller

    design = design_controller(scenario_settings("step-y"))
    return {
        name: run_scenario(name, design=design if scenario_settings(name) == design.settings else None)
        for name in _REAL
    }


@pytest.mark.parametrize("name", _REAL)
def test_hard_input_limit_holds_in_every_scenario(scenario_runs, name):
    res = scenario_runs[name]
    assert input_violation(res) <= 1e-9
    assert res.settings["torque_limit"] == 0.1
    assert np.all(np.isfinite(res.x))
    assert res.summary()["input_violation"] <= 1e-9


def test_scenarios_reach_their_targets(scenario_runs):
    # the step scenarios settle on the new reference; regulation returns to the origin
    for name in ("step-y", "step-x", "step-phi", "disturbance-vy", "regulation-vy1"):
        res = scenario_runs[name]
        assert np.abs(final_tracking_error(res)).max() < 0.05, name
        assert mas_entry_time(res) is not None, name
    stop = stopping_distance_and_time(scenario_runs["regulation-vy1"])
    assert 0.1 < stop.stopping_distance < 1.5 and 0.0 < stop.stopping_time < 2.0
    assert cross_coupling_peak(scenario_runs["figure8"]) < 0.2


def test_real_controller_linear_plant_equals_hand_recursion():
    from cmdlib.controller import DualModeMPC, design_controller

    design = design_controller(scenario_settings("step-y"))
    ref = step_reference("y", 0.3, 1.0, Ts=TS)
    res = simulate(DualModeMPC(design), np.zeros(8), ref, 1.0, plant="linear")
    x = np.zeros(8)
    for k in range(res.n_samples):
        np.testing.assert_allclose(res.x[k], x, rtol=0, atol=1e-12)
        x = design.A @ x + design.B @ res.u[k]
    np.testing.assert_allclose(res.x_end, x, rtol=0, atol=1e-12)
    assert input_violation(res) <= 1e-9


def test_plots_draw_the_result_arrays_with_the_paper_line_conventions():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cmdlib import plots

    t = np.arange(40) * TS
    x = np.zeros((40, 8))
    x[:, 1] = np.linspace(0, 1, 40)
    x[:, 5] = 0.5
    ref = np.zeros((40, 3))
    ref[10:, 1] = 1.0
    u = np.tile([0.05, -0.05, 0.02, 0.0], (40, 1))
    res = _synthetic(t, x, u=u, ref=ref)
    plots.apply_style()
    d = plots.plot_step_response(res)
    assert set(d.axes) == {"tau", "c0", "c_inf", "J", "position", "theta_p", "velocity", "t_exec"}
    tau_lines = d.artists["tau"]
    for j in range(4):
        np.testing.assert_array_equal(tau_lines[j].get_ydata(), u[:, j])
    # the four wheels differ in colour and line style (greyscale); none looks like a reference
    # (dashed) or a constraint (dot-dashed)
    assert [ln.get_color() for ln in tau_lines[:4]] == [s["color"] for s in plots.SERIES]
    styles = [str(s["linestyle"]) for s in plots.SERIES]
    assert len(set(styles)) == 4 and not {"--", "-.", "dashed", "dashdot"} & set(styles)
    assert all(ln.get_linestyle() == "-." for ln in tau_lines[4:]) and len(tau_lines) == 6
    assert sorted(ln.get_ydata()[0] for ln in tau_lines[4:]) == [-0.1, 0.1]
    pos, r = d.artists["position"]
    np.testing.assert_array_equal(pos.get_ydata(), x[:, 1])
    np.testing.assert_array_equal(r.get_ydata(), ref[:, 1])
    assert r.get_linestyle() == "--"
    assert d.axes["velocity"].get_ylabel() == "$v_y$ (m/s)"
    plt.close(d.figure)
    fig, axes = plt.subplots(4, 2)
    d = plots.plot_state_traces(res, axes=axes)
    assert d.figure is fig and len(d.artists["theta_p"]) == 3
    fig2, ax = plt.subplots()
    d = plots.plot_xy_trajectory([res, res], ["a", "b"], ax=ax)
    assert d.artists["reference"][0].get_linestyle() == "--"
    assert d.artists["a"][0].get_color() == plots.SERIES[0]["color"] and d.artists["b"][0].get_color() == plots.SERIES[1]["color"]
    plt.close("all")
