"""Tests of cmdlib.analysis.experiment, fig14 (friction band) and uncertainty and of the Coulomb friction
of cmdlib.model.friction: every effect of the experiment-like plant does what it says (the Monte Carlo:
tests/test_campaign.py).

Independent routes: the all-off plant against the nominal loop of cmdlib.closedloop (bitwise);
the closed-form friction against a contact-Jacobian route written here and against the
inverse kinematics (2); the x offset against the friction band (Coulomb force / controller
stiffness), which vanishes with the friction; the delay against a hand-computed law on the
recorded states; the noise against its sample statistics.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from cmdlib import model
from cmdlib.analysis.experiment import (ExperimentController, ExperimentSettings, ExperimentPlant, comparison_rows,
                                        design_for, prototype_settings, run_experiment, saturation_time,
                                        settings_rows, settling_time, steady_state_offset)
from cmdlib.analysis.fig14 import friction_band, friction_scan
from cmdlib.analysis.montecarlo import monte_carlo
from cmdlib.analysis.uncertainty import PROTOTYPE_NOISE_STD, TABLE_I_FIELDS, MeasurementNoise, ParameterMismatch
from cmdlib.closedloop import get_scenario, scenario_settings, simulate, step_reference
from cmdlib.controller import INPUT_LIMIT_TOL, DualModeMPC, StepResult
from cmdlib.model import CoulombFriction, FrictionForce
from cmdlib.params import RobotParams
from cmdlib.plots.experiment import FIGURE_PANELS, plot_beside, plot_figure_panels, plot_monte_carlo, plot_offset_zoom

TS = 0.035


@pytest.fixture(scope="module")
def design():
    return design_for(scenario_settings("step-y"))


class _LawController:
    """Stand-in with the DualModeMPC interface: u = clip(-K x + P r), no QP."""

    backend = None

    def __init__(self, design):
        self.design = design
        self.windows = []

    def reset(self):
        self.windows = []

    def law(self, x, r):
        u = -self.design.K @ np.asarray(x) + self.design.P @ np.asarray(r).reshape(-1)
        return np.clip(u, -0.1, 0.1)

    def step(self, x, r):
        self.windows.append(np.array(r))
        z = np.zeros(4)
        return StepResult(u=self.law(x, r), c_hat=np.zeros(4 * self.design.n_c), c0=z, c_inf=z, slack=np.zeros(0),
                          cost=0.0, status="law", success=True, iterations=0, solve_time_s=0.0, step_time_s=0.0,
                          in_mas=True, used_safe_action=False,
                          excess=float(np.abs(-self.design.K @ np.asarray(x) + self.design.P @ np.ravel(r)).max()) - 0.1)


# ---------------------------------------------------------------------------
# everything off = the nominal simulation
# ---------------------------------------------------------------------------
def test_all_effects_off_reproduce_the_nominal_loop_bitwise(design):
    sc = get_scenario("step-y")
    nominal = simulate(DualModeMPC(design), sc.initial_state(), sc.make_reference(TS), 2.6, plant="nonlinear")
    off = ExperimentSettings(
        mismatch=ParameterMismatch(percent=0.0, seed=3),
        noise=MeasurementNoise((0.0,) * 8, seed=7),
        friction=CoulombFriction.none(),
        delay_samples=0,
        update_period=TS,
    )
    for settings in (ExperimentSettings(), off):
        res = run_experiment("step-y", settings, design=design, duration=2.6)
        assert np.array_equal(res.x, nominal.x) and np.array_equal(res.u, nominal.u)
        assert np.array_equal(res.x_end, nominal.x_end) and np.array_equal(res.ref, nominal.ref)
        assert res.settings["experiment"]["delay_samples"] == 0
    # the step actually happened inside the window (the comparison is not of a resting robot)
    assert np.max(np.abs(nominal.u)) > 0.05


def test_experiment_plant_without_friction_is_the_model_plant():
    rng = np.random.default_rng(0)
    pr = ParameterMismatch(percent=10, seed=1).apply()
    for params in (None, pr):
        a = ExperimentPlant(params, None)
        b = model.Plant(params)
        for _ in range(5):
            x, u = rng.normal(size=8) * 0.3, rng.normal(size=4) * 0.05
            assert np.array_equal(a.rhs(0.0, x, u), b.rhs(0.0, x, u))
    assert ExperimentPlant(friction=CoulombFriction.none()).generalised_force is None


# ---------------------------------------------------------------------------
# friction
# ---------------------------------------------------------------------------
def _rolling_jacobian(zeta, params):
    """Rows ``e_i^T J_c,i``: contact speed along each roller's free-rolling direction ``e_i``, from the
    contact-point velocity ``(v_x, v_y + l_i phi' + r_w theta_i')`` in B with theta' from (2)."""
    phi = float(zeta[2])
    c, s = math.cos(phi), math.sin(phi)
    W = np.column_stack([model.inverse_kinematics(np.concatenate([[0, 0, phi, 0], [c * e[0] + s * e[1],
                         -s * e[0] + c * e[1], e[2], e[3]]]), params) for e in np.eye(4)])
    Jc = np.zeros((4, 2, 4))
    Jc[:, 0, :2] = (c, s)
    Jc[:, 1, :2] = (-s, c)
    Jc[:, 1, 2] = params.l
    Jc[:, 1, :] += params.r_w * W
    a = np.asarray(params.alpha)
    return -np.sin(a)[:, None] * Jc[:, 0, :] + np.cos(a)[:, None] * Jc[:, 1, :]


def _general_force(friction, zeta, zd, params):
    """The friction force by the general route: contact Jacobians and ``H`` of :func:`cmdlib.model.input_map`."""
    J = _rolling_jacobian(zeta, params)
    v = J @ zd
    Fc, br = friction.roller_coulomb_torque / friction.roller_radius, friction.roller_viscous / friction.roller_radius ** 2
    H = model.input_map(zeta, params)
    w = H.T @ zd
    T = friction.axle_coulomb_torque * np.tanh(w / friction.axle_smoothing_rate) + friction.axle_viscous * w
    return -J.T @ (Fc * np.tanh(v / friction.roller_smoothing_speed) + br * v) - H @ T


def test_friction_force_closed_form_matches_contact_jacobian_route_and_dissipates():
    rng = np.random.default_rng(1)
    for params in (RobotParams(), ParameterMismatch(percent=20, seed=4).apply()):
        ff = FrictionForce(CoulombFriction(), params)
        a = np.asarray(params.alpha)
        for _ in range(20):
            x = rng.normal(size=8) * np.array([1, 1, 2, 0.2, 0.5, 0.5, 2, 2])
            zeta, zd = model.state_to_zeta(x)
            Q = ff(zeta, zd)
            assert np.allclose(Q, _general_force(CoulombFriction(), zeta, zd, params), rtol=0, atol=1e-12)
            assert zd @ Q < 0.0  # friction only dissipates
            # rollers turn only with v_x: v_roll_i = -v_x / sin(alpha_i)
            assert np.allclose(_rolling_jacobian(zeta, params) @ zd, -x[4] / np.sin(a), atol=1e-12)
            # the axle rate H^T zeta' is theta_i' - theta_p' of the inverse kinematics (2)
            H = model.input_map(zeta, params)
            assert np.allclose(H.T @ zd, model.inverse_kinematics(x, params) - x[7], atol=1e-10)
    ff = FrictionForce(CoulombFriction(), None)
    # pure y motion: no roller force, only axle friction (along y and on theta_p)
    zeta, zd = np.zeros(4), np.array([0.0, 0.3, 0.0, 0.0])
    Qr = FrictionForce(dataclasses.replace(CoulombFriction(), axle_coulomb_torque=0.0, axle_viscous=0.0))(zeta, zd)
    assert np.allclose(Qr, 0.0, atol=1e-15)
    assert CoulombFriction().scaled(0.0).is_zero and not CoulombFriction().is_zero
    assert np.allclose(FrictionForce(CoulombFriction().scaled(2.0))(zeta, zd), 2 * ff(zeta, zd), atol=1e-15)


def test_friction_band_is_where_the_controller_force_meets_the_coulomb_force():
    d = design_for(scenario_settings("step-x"))
    fr = dataclasses.replace(CoulombFriction(), roller_viscous=0.0, axle_viscous=0.0)
    band = friction_band(fr, d)
    # Coulomb friction at a velocity far above the smoothing, from the force itself
    F = abs(FrictionForce(fr)(np.zeros(4), np.array([1.0, 0.0, 0.0, 0.0]))[0])
    # the controller's static x force per m of error, through the plant's input map
    e = np.zeros(8)
    e[0] = 1.0
    k = abs((model.input_map(np.zeros(4)) @ (-d.K @ e))[0])
    assert math.isclose(band, F / k, rel_tol=1e-9) and 1e-2 < band < 3e-2
    assert math.isclose(friction_band(fr.scaled(0.5), d), band / 2, rel_tol=1e-12)


def test_settling_time_is_the_start_of_the_last_settled_stretch():
    t = np.arange(6.0)
    assert settling_time(t, [False, True, False, True, True, True]) == 3.0
    assert settling_time(t, [True] * 6) == 0.0
    assert settling_time(t, [True] * 5 + [False]) is None


def test_friction_leaves_an_x_offset_inside_a_band_that_vanishes_with_friction():
    d = design_for(scenario_settings("step-x"))
    offsets = {}
    for k in (1.0, 0.1, 0.0):
        fr = CoulombFriction().scaled(k)
        res = run_experiment("step-x", ExperimentSettings(friction=fr), design=d, duration=5.0)
        offsets[k] = steady_state_offset(res, "x", window=0.5)
        assert abs(offsets[k]) <= 1.05 * friction_band(fr, d) + 1e-4
        assert abs(steady_state_offset(res, "y")) < 1e-6  # roller friction leaves y alone
    assert abs(offsets[1.0]) > 1e-3          # the default friction leaves a visible offset
    assert abs(offsets[0.1]) < abs(offsets[1.0])
    assert abs(offsets[0.0]) < 1e-4          # frictionless: the nominal convergence


# ---------------------------------------------------------------------------
# noise
# ---------------------------------------------------------------------------
def test_noise_is_seeded_reproducible_and_changes_the_run(design):
    def run(noise):
        st = ExperimentSettings(noise=noise)
        return run_experiment("disturbance-vy", st, design=design, duration=0.7)

    std = PROTOTYPE_NOISE_STD
    a, b = run(MeasurementNoise(std, seed=1)), run(MeasurementNoise(std, seed=1))
    c, clean = run(MeasurementNoise(std, seed=2)), run(MeasurementNoise())
    assert np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u)
    assert not np.array_equal(a.u, c.u) and not np.array_equal(a.u, clean.u)
    assert np.array_equal(a.x[0], clean.x[0])  # the record is the true state


def test_noise_has_the_stated_standard_deviations(design):
    std = np.array([1e-3, 2e-3, 3e-3, 4e-3, 5e-3, 6e-3, 7e-3, 8e-3])
    w = ExperimentController(_LawController(design), noise=MeasurementNoise(tuple(std), seed=5))
    x = np.linspace(-0.1, 0.1, 8)
    for _ in range(4000):
        w.step(x, np.zeros((design.n_r + 1, 3)))
    e = w.measured - x
    assert np.allclose(e.std(axis=0) / std, 1.0, atol=0.05)
    assert np.all(np.abs(e.mean(axis=0)) < 4 * std / math.sqrt(4000))
    assert abs(np.corrcoef(e[:, 0], e[:, 1])[0, 1]) < 0.1
    first = w.measured[:3].copy()
    w.reset()
    for _ in range(3):
        w.step(x, np.zeros((design.n_r + 1, 3)))
    assert np.array_equal(w.measured, first)  # reset restarts the stream


# ---------------------------------------------------------------------------
# delay and update period
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("delay", [0, 1, 2])
def test_delay_shifts_the_applied_input_by_whole_samples(design, delay):
    law = _LawController(design)
    ctrl = ExperimentController(law, delay_samples=delay)
    ref = step_reference("y", 0.1, 0.3, Ts=TS)
    # the clipped law with a delay lets the robot fall: integrate on regardless (no fall stop)
    res = simulate(ctrl, np.zeros(8), ref, 0.8, plant="nonlinear", fall_angle=math.inf)
    computed = np.array([law.law(x, r) for x, r in zip(res.x, law.windows)])
    assert np.array_equal(res.u[delay:], computed[: res.n_samples - delay])
    assert np.all(res.u[:delay] == 0.0)
    assert np.max(np.abs(computed)) > 0.01


def test_update_period_keeps_the_preview_in_design_samples(design):
    law = _LawController(design)
    ref = step_reference("y", 0.3, 1.0, Ts=TS)
    res = simulate(law, np.zeros(8), ref, 0.5, plant="linear", Ts=0.01, reference_Ts=TS, fall_angle=math.inf)
    n_r = design.n_r
    for k, t in enumerate(res.t):
        j = int(math.floor(t / TS + 1e-9))
        assert np.array_equal(law.windows[k], ref.preview(j, n_r))
        assert np.array_equal(res.ref[k], ref.at(j))
    assert res.settings["reference_Ts"] == TS and res.Ts == 0.01
    with pytest.raises(ValueError, match="sampled at Ts"):
        simulate(law, np.zeros(8), ref, 0.1, plant="linear", Ts=0.01)


def test_ten_ms_loop_of_the_35_ms_controller_tracks_the_y_step(design):
    st = ExperimentSettings(update_period=0.01)
    res = run_experiment("step-y", st, design=design, duration=6.0)
    assert res.n_samples == 601 and math.isclose(res.settings["Ts"], 0.01)
    assert abs(res.x[-1, 1] - 1.0) < 5e-3
    assert np.max(res.excess) <= INPUT_LIMIT_TOL and np.all(res.success)     # before the safety clip
    assert saturation_time(res)["longest_samples"] > 3


# ---------------------------------------------------------------------------
# mismatch
# ---------------------------------------------------------------------------
def test_mismatch_scales_the_plant_parameters_as_specified(design):
    nominal = RobotParams()
    assert ParameterMismatch().apply() is nominal or ParameterMismatch().apply() == nominal

    def factors(mm):
        f = mm.total_factors()
        return np.concatenate([np.atleast_1d(f[n]) for n in TABLE_I_FIELDS])

    f10 = factors(ParameterMismatch(percent=10, seed=3))
    f20 = factors(ParameterMismatch(percent=20, seed=3))
    assert np.all(np.abs(f10 - 1) <= 0.1) and np.max(np.abs(f10 - 1)) > 0.05 and f10.size == 17
    assert np.allclose(f20 - 1, 2 * (f10 - 1), atol=1e-15)           # common random numbers
    assert np.array_equal(f10, factors(ParameterMismatch(percent=10, seed=3)))
    assert not np.array_equal(f10, factors(ParameterMismatch(percent=10, seed=4)))
    m = ParameterMismatch(percent=10, seed=3)
    p, f = m.apply(), m.total_factors()
    assert p.m_p == nominal.m_p * f["m_p"] and p.I_p == tuple(a * b for a, b in zip(nominal.I_p, f["I_p"]))
    # the plant of a run uses them
    st = ExperimentSettings(mismatch=m)
    res = run_experiment("disturbance-vy", st, design=design, duration=0.2)
    assert math.isclose(res.settings["params"]["m_p"], nominal.m_p * f["m_p"])
    nom = run_experiment("disturbance-vy", None, design=design, duration=0.2)
    assert not np.array_equal(res.x, nom.x)


@pytest.mark.parametrize("kwargs, match", [
    ({"percent": 100.0}, "percent must be < 100"),
    ({"percent": -1.0}, "percent must be"),
    ({"seed": -1}, "seed must be"),
])
def test_mismatch_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ParameterMismatch(**kwargs)


def test_settings_validation():
    with pytest.raises(ValueError, match="delay_samples"):
        ExperimentSettings(delay_samples=-1)
    with pytest.raises(ValueError, match="update_period"):
        ExperimentSettings(update_period=0.0)
    with pytest.raises(ValueError, match="std must have 8"):
        MeasurementNoise((0.1,) * 7)
    with pytest.raises(ValueError, match="roller_radius"):
        CoulombFriction(roller_radius=0.0)


# ---------------------------------------------------------------------------
# tables and scans of the Section V chapter
# ---------------------------------------------------------------------------
def test_settings_rows_list_every_switched_on_effect():
    proto = prototype_settings(seed=3, noise_scale=2.0)
    rows = {r["setting"]: r["value"] for r in settings_rows(proto)}
    assert all(rows[f.name] == getattr(proto.friction, f.name) for f in dataclasses.fields(CoulombFriction))
    noise = [v for k, v in rows.items() if k.startswith("noise std ")]
    assert noise == [2.0 * s for s in PROTOTYPE_NOISE_STD]
    assert rows["delay_samples"] == 1 and rows["update_period (s)"] == 0.01
    off = {r["setting"] for r in settings_rows(ExperimentSettings())}
    assert "roller_radius" not in off and len(off) == 8 + 2


def test_friction_scan_rows_match_the_band_and_cost_more_with_friction():
    rows = friction_scan((0.0, 1.0), duration=2.5)
    d = design_for(scenario_settings("step-x"))
    assert [r["friction scale"] for r in rows] == [0.0, 1.0]
    assert rows[0]["friction band (mm)"] == 0.0
    assert math.isclose(rows[1]["friction band (mm)"], 1e3 * friction_band(CoulombFriction(), d), rel_tol=1e-12)
    # the steep smoothed Coulomb law costs the integrator right-hand-side evaluations
    assert rows[1]["RHS evaluations per interval"] > rows[0]["RHS evaluations per interval"]


def test_comparison_rows_of_a_run_against_itself_and_against_a_shifted_one(design):
    res = run_experiment("step-y", None, design=design, duration=3.0)
    rows = comparison_rows(res, res, lag_axis=("y", "x"))
    assert all(r["simulation"] == r["experiment-like"] for r in rows)
    by = {r["quantity"]: r["simulation"] for r in rows}
    assert by["max |tau| (N m)"] == float(np.max(np.abs(res.u)))
    assert by["steps that needed the clip"] == res.health.n_clipped
    assert by["largest excess over the limit before the clip (N m)"] == float(np.max(res.excess))
    assert by["longest input saturation (s)"] == saturation_time(res)["longest_s"]
    assert math.isclose(by["theta_p violation (rad)"], np.max(np.abs(res.x[:, 3])) - 0.3, abs_tol=1e-12)
    assert [r["quantity"] for r in rows[-2:]] == ["y lag behind the reference (s)", "x lag behind the reference (s)"]
    assert len(comparison_rows(res, res)) == len(rows) - 2


# ---------------------------------------------------------------------------
# figures
# ---------------------------------------------------------------------------
def test_figure_panels_follow_the_paper_layout_and_share_limits(design, tmp_path):
    import matplotlib.pyplot as plt

    res = run_experiment("step-y", None, design=design, duration=0.5)
    for fig, names in FIGURE_PANELS.items():
        assert list(plot_figure_panels(res, fig).axes) == list(names)
    with pytest.raises(ValueError, match="figure must be one of"):
        plot_figure_panels(res, 7)
    shifted = dataclasses.replace(res, x=2.0 * res.x)
    left, right = plot_beside(res, shifted, 13)
    assert all(left.axes[n].get_ylim() == right.axes[n].get_ylim() for n in FIGURE_PANELS[13])
    zoom = plot_offset_zoom(res, shifted, 0.02, axis="y", t_start=0.1)
    assert zoom.axes["error"].get_ylim() == (-20.0, 20.0) and len(zoom.artists["error"]) == 2
    study = monte_carlo([0.0, 5.0], 1, noise_scales=(1.0, 2.0), scenario="disturbance-vy", duration=0.2,
                        max_workers=1, progress=False, cache=False)
    drawn = plot_monte_carlo(study)
    assert len(drawn.artists["fraction_ok"]) == 2                       # one line per noise scale
    assert drawn.axes["worst_input"].get_ylim()[1] == pytest.approx(1.2 * 0.1)
    plt.close("all")
