"""Tests of heading-aware tracking (cmdlib.controller.heading) and the heading-step scenario.

The paper's controller is linearised at phi = 0 with world positions; the heading-aware
wrapper hands it the state and preview in the body frame of the measured heading.  Checked
here: the transformation itself (identity at the origin, exact inverse, shapes), the exact
symmetries it relies on (translation and heading shift of the paper's QP), its rotation
equivariance, and the closed loop on the nonlinear plant at six headings: a heading step, then
1 m steps in x and y, reached within 1 cm, the torque limit held exactly, no fall.  The paper's
controller fails the same manoeuvre at 2 rad (what the wrapper fixes).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from cmdlib import cli
from cmdlib.closedloop import get_scenario, input_violation, run_scenario, scenario_settings, simulate, tracking_error
from cmdlib.closedloop.scenarios import HEADING_STEP
from cmdlib.controller import INPUT_LIMIT_TOL, DualModeMPC, design_controller
from cmdlib.controller.heading import HeadingAwareMPC, body_frame_problem, rotation

HEADINGS = (0.0, 0.5, 1.0, 1.5, 2.0, 3.1)


@pytest.fixture(scope="module")
def design():
    return design_controller(scenario_settings("heading-step"))


def _preview(design, rng, scale=1.0):
    return rng.normal(scale=scale, size=(design.n_r + 1, 3))


def test_body_frame_problem_is_the_identity_at_the_origin_and_heading_zero(design):
    rng = np.random.default_rng(0)
    x = np.concatenate([[0.0, 0.0, 0.0], rng.normal(size=5)])
    r = _preview(design, rng)
    x_hat, r_hat = body_frame_problem(x, r, design.n_r + 1)
    np.testing.assert_array_equal(x_hat, x)
    np.testing.assert_array_equal(r_hat, r)


def test_body_frame_problem_rotates_and_centres_the_preview(design):
    rng = np.random.default_rng(1)
    x = rng.normal(size=8)
    x[2] = 2.7
    r = _preview(design, rng, 3.0)
    x_hat, r_hat = body_frame_problem(x, r, design.n_r + 1)
    np.testing.assert_array_equal(x_hat[:3], 0.0)
    np.testing.assert_array_equal(x_hat[3:], x[3:])          # body-frame velocities untouched
    back = r_hat[:, :2] @ rotation(x[2]).T + x[:2]            # R(phi) r_hat + p
    np.testing.assert_allclose(back, r[:, :2], atol=1e-12)
    np.testing.assert_allclose(r_hat[:, 2], r[:, 2] - x[2], atol=1e-15)
    # the world displacement along the body x axis is the body-frame x of the reference
    ex = rotation(x[2])[:, 0]
    np.testing.assert_allclose(r_hat[:, 0], (r[:, :2] - x[:2]) @ ex, atol=1e-12)
    _, r_const = body_frame_problem(x, r[0], design.n_r + 1)
    np.testing.assert_allclose(r_const, np.tile(r_hat[0], (design.n_r + 1, 1)))
    with pytest.raises(ValueError, match="r_preview"):
        body_frame_problem(x, r[:2], design.n_r + 1)
    with pytest.raises(ValueError, match="x must"):
        body_frame_problem(x[:7], r, design.n_r + 1)


def _far_state(rng):
    x = np.zeros(8)
    x[3:] = rng.normal(scale=[0.1, 0.6, 0.6, 1.0, 0.5])
    return x


def test_the_paper_qp_is_invariant_to_translation_and_heading_shift(design):
    """The exact symmetries the body-frame problem relies on: same input, the QP active."""
    rng = np.random.default_rng(2)
    for _ in range(5):
        x = _far_state(rng)
        r = _preview(design, rng, 1.5)
        shift = np.array([3.0, -7.0, 1.3])
        ctrl = DualModeMPC(design)
        a = ctrl.step(x, r)
        ctrl.reset()
        xs = x.copy()
        xs[:3] += shift
        b = ctrl.step(xs, r + shift)
        assert not a.in_mas                        # the QP had constraints to meet
        np.testing.assert_allclose(b.u, a.u, atol=1e-8)


def test_heading_aware_input_is_equivariant_under_rotation_of_the_world(design):
    """Rotating the whole problem about the robot (state heading and preview) leaves the torques unchanged."""
    rng = np.random.default_rng(3)
    for psi in (0.7, -2.0, 3.1):
        x = _far_state(rng)
        r = _preview(design, rng, 1.0)
        xr = x.copy()
        xr[2] = psi
        rr = r.copy()
        rr[:, :2] = r[:, :2] @ rotation(psi).T
        rr[:, 2] += psi
        a = HeadingAwareMPC(DualModeMPC(design)).step(x, r)
        b = HeadingAwareMPC(DualModeMPC(design)).step(xr, rr)
        np.testing.assert_allclose(b.u, a.u, atol=1e-9)


def test_heading_aware_controller_tracks_like_the_paper_at_heading_zero(design):
    sc = get_scenario("step-x")
    ref = sc.make_reference(design.settings.Ts)
    a = simulate(DualModeMPC(design), sc.initial_state(), ref, 4.0)
    b = simulate(HeadingAwareMPC(DualModeMPC(design)), sc.initial_state(), ref, 4.0)
    np.testing.assert_allclose(b.x, a.x, atol=1e-7)
    with pytest.raises(TypeError):
        HeadingAwareMPC(object())


@pytest.fixture(scope="module")
def heading_runs(design):
    return {phi: run_scenario("heading-step", options={"phi": phi}, design=design) for phi in HEADINGS}


@pytest.mark.parametrize("phi", HEADINGS)
def test_heading_step_reaches_both_steps_at_any_heading(heading_runs, phi):
    res = heading_runs[phi]
    assert res.settings["plant"] == "nonlinear"
    np.testing.assert_allclose(res.ref[-1], [1.0, 1.0, phi])
    e = tracking_error(res)
    pos = np.hypot(e[:, 0], e[:, 1])
    assert res.t[-1] - HEADING_STEP["t_y"] <= 10.0             # the run ends within 10 s of the last step
    settled = res.t >= res.t[-1] - 1.0                         # and the error stays small over its last second
    assert pos[settled].max() <= 0.01, pos[-1]
    assert np.abs(e[settled, 2]).max() <= 0.01
    assert input_violation(res) <= INPUT_LIMIT_TOL            # the torque limit held before the safety clip
    assert res.health.n_clipped == 0
    assert not res.health.fell and res.health.n_qp_failures == 0


def test_the_paper_controller_fails_the_same_manoeuvre_at_two_radians(design):
    sc = get_scenario("heading-step")
    ref = sc.make_reference(design.settings.Ts, {"phi": 2.0})
    res = simulate(DualModeMPC(design), sc.initial_state(), ref, sc.duration)
    e = tracking_error(res)[-1]
    assert np.hypot(e[0], e[1]) > 1.0
    assert not res.health.fell and res.health.n_qp_failures == 0    # and nothing warns


def test_scenario_options_are_checked():
    with pytest.raises(ValueError, match="no option 'phi'"):
        run_scenario("step-x", options={"phi": 1.0})
    with pytest.raises(ValueError, match="no option 'psi'.*phi"):
        get_scenario("heading-step").make_reference(0.035, {"psi": 1.0})
    ref = get_scenario("heading-step").make_reference(0.035)
    assert ref.values[-1, 2] == HEADING_STEP["phi"]
    with pytest.raises(ValueError, match="needs the nonlinear plant"):      # (12) keeps phi = 0 kinematics
        run_scenario("heading-step", plant="linear")


def test_cli_heading_step_writes_the_run_directory(tmp_path, capsys):
    out = tmp_path / "hs"
    assert cli.main(["simulate", "heading-step", "--phi", "2.5", "--out", str(out)]) == 0
    with np.load(out / "timeseries.npz") as npz:
        t, x, u, ref = npz["t"], npz["x"], npz["u"], npz["ref"]
    assert HEADING_STEP["duration"] - 0.035 < t[-1] <= HEADING_STEP["duration"]
    np.testing.assert_allclose(ref[-1], [1.0, 1.0, 2.5])
    k = np.searchsorted(t, HEADING_STEP["t_phi"] - 1e-9)
    assert ref[k - 1, 2] == 0.0 and ref[k, 2] == 2.5               # the heading step at 0.5 s
    assert np.hypot(*(x[-1, :2] - ref[-1, :2])) <= 0.01
    assert np.abs(u).max() <= 0.1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["controller"] == "heading-aware" and "phi=2.5" in summary["reference"]
    assert summary["scenario"] == "heading-step"
    assert cli.main(["simulate", "step-x", "--phi", "1", "--out", str(tmp_path / "no")]) == 2
    assert "--phi" in capsys.readouterr().err
    assert not (tmp_path / "no").exists()
