"""The dual-mode MPC on the two-wheeled pendulum's controllable subsystem, its closed loops, the
sideways comparison with the CMD, and the CMD's design unchanged bit for bit by the sizing."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cmdlib.analysis.twip_compare import SIDEWAYS, path_length, sideways_comparison
from cmdlib.closedloop import SimulationResult, run_scenario, scenario_summary
from cmdlib.controller import (INPUT_LIMIT_TOL, ControllerSettings, DualModeMPC, Limits, TwipLimits, TwipSettings,
                               design_controller, paper_settings, twip_settings)
from cmdlib.controller.layout import CMD_LAYOUT, TWIP_LAYOUT, model_layout
from cmdlib.model import TABLE_I_MODEL, TWIP_MODEL
from cmdlib.model.twip import TWIP_STATE_NAMES

ROOT = Path(__file__).resolve().parent.parent

#: SHA-256 of the arrays of ``design_controller(paper_settings(), use_cache=False)`` with
#: OPENBLAS_NUM_THREADS=1, recorded on the workbench before the design was sized from the model
#: (C-ordered float64 bytes plus the shape).  A mismatch on another machine may be its BLAS: check
#: there against a checkout from before the change.
CMD_DESIGN_SHA256 = {
    "H": "8d534f0383ae5ba02f272b35ce37b0a2a577a640be6753b43ac8357f2833f1e5",
    "F_w": "b0a5e13ae410f62099849548dbe77a7974492b3e15479ee012003831f7bc8757",
    "F_x": "d37384e410159b2231808459139ff7b99b07e49cb74e4a79db1c9f16660b284c",
    "F_r": "777d2d7aa4256c5fc7a80bd1eba7f9978c3d4c73c0a098dae3c517b9de8e7416",
    "t": "5ce9200ceede9eda032e0f88d0ce9c1a03f2874762686d5956454e870820d65b",
    "K": "c8b6ae0efd86280efff53642b6f287ebe0fb2f5d21358c785f627df5990bc7ae",
    "S": "e7940ecc24f02e7f6f76d79fe36524f32985c045083f639af27f77039a522849",
    "Psi": "e7002b179c6e40146a3e56c8551c8aae39b009cc64f685136a6f266c7d62535f",
    "mas_F": "9dcf4b209ad8c0abddbddc0e95bedd9317f724f5e2bede76ec9d1d1f6faa9b78",
}

_HASH_SCRIPT = """
import hashlib, json
import numpy as np
from cmdlib.controller import design_controller, paper_settings
d = design_controller(paper_settings(), use_cache=False)
def h(a):
    a = np.ascontiguousarray(np.asarray(a, dtype=float))
    return hashlib.sha256(a.tobytes() + str(a.shape).encode()).hexdigest()
arrays = {name: getattr(d, name) for name in ("H", "F_w", "F_x", "F_r", "t", "K", "S", "Psi")}
arrays["mas_F"] = d.mas.F
print(json.dumps({name: h(a) for name, a in arrays.items()}))
"""

#: Final tracking error of a step scenario after 4 s (step at 2 s of a 6 s run): 1 mm and 1 mrad.
#: The forward step reaches 3e-5 m, the heading step 1e-15 rad; the CMD's step-y 1e-4 m.  1 mm is a
#: settled step, far below anything a fall or a wrong sign would leave.
FINAL_ERROR_TOL = 1e-3


@pytest.fixture(scope="module")
def twip_design():
    return design_controller(twip_settings(), TWIP_MODEL)


@pytest.fixture(scope="module")
def twip_runs(twip_design):
    return {name: run_scenario(name, design=twip_design) for name in ("twip-step-forward", "twip-step-heading")}


@pytest.fixture(scope="module")
def sideways():
    return sideways_comparison()


# --------------------------------------------------------------------------- the CMD unchanged
def test_cmd_design_is_bit_for_bit_unchanged():
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", _HASH_SCRIPT], cwd=ROOT, env=env, capture_output=True, text=True,
                         check=True, timeout=300)
    assert json.loads(out.stdout.strip().splitlines()[-1]) == CMD_DESIGN_SHA256


def test_cmd_settings_and_limits_keep_their_fields():
    assert Limits() == Limits(0.1, 0.3, 1.0, 1.0, 4.0)
    assert ControllerSettings.model_layout == CMD_LAYOUT == model_layout(TABLE_I_MODEL)
    assert (CMD_LAYOUT.n_x, CMD_LAYOUT.n_u, CMD_LAYOUT.n_y) == (8, 4, 3)
    assert CMD_LAYOUT.output_indices == (3, 4, 5, 6) and CMD_LAYOUT.is_full
    assert np.array_equal(Limits().output_limits(CMD_LAYOUT.output_names), Limits().output_vector)
    with pytest.raises(ValueError, match="n_i"):
        ControllerSettings(n_i=(3, 1, 3))


# --------------------------------------------------------------------------- the TWIP design
def test_twip_layout_is_the_controllable_subsystem():
    assert TWIP_LAYOUT == model_layout(TWIP_MODEL)
    assert TWIP_LAYOUT.state_indices == (1, 2, 3, 4, 5, 6) and not TWIP_LAYOUT.is_full
    assert (TWIP_LAYOUT.n_x, TWIP_LAYOUT.n_u, TWIP_LAYOUT.n_y) == (6, 2, 2)
    assert TWIP_LAYOUT.reference_indices == (0, 1) and TWIP_LAYOUT.output_indices == (2, 3, 4)
    assert TWIP_LAYOUT.output_names == ("theta_p", "v", "phi_dot")


def test_twip_settings_are_sized_for_the_subsystem():
    s = TwipSettings()
    assert len(s.Q) == 6 and s.R_matrix.shape == (2, 2) and len(s.n_i) == 3
    assert s.limits == TwipLimits() and s.limits.v == Limits().v_y
    with pytest.raises(ValueError, match="Q must have length 6"):
        TwipSettings(Q=paper_settings().Q)
    with pytest.raises(ValueError, match="TwipLimits"):
        TwipSettings(limits=Limits())


def test_settings_and_model_must_match():
    with pytest.raises(ValueError, match="sized for"):
        design_controller(twip_settings())          # the CMD model with the TWIP's settings
    with pytest.raises(ValueError, match="sized for"):
        design_controller(paper_settings(), TWIP_MODEL)


def test_twip_mas_converges(twip_design):
    d = twip_design
    assert d.mas.converged
    assert d.A.shape == (6, 6) and d.B.shape == (6, 2) and d.K.shape == (2, 6)
    summary = d.summary()
    assert summary["mas_rows"] == summary["mas_input_rows"] + summary["mas_output_rows"] > 0
    assert {r["output"] for r in d.mas_rows_by_output()} == {"theta_p", "v", "phi_dot"}
    assert max(abs(np.linalg.eigvals(d.Phi))) < 1


def test_twip_subsystem_is_the_discretised_model_without_x(twip_design):
    A7, B7 = TWIP_MODEL.discretise(twip_design.settings.Ts)
    assert np.array_equal(twip_design.A, A7[1:, 1:]) and np.array_equal(twip_design.B, B7[1:])
    assert not A7[0, 1:].any() and not A7[1:, 0].any() and not B7[0].any()   # x decoupled: nothing lost


def test_the_controller_reads_the_full_state_and_the_pose_preview(twip_design):
    mpc = DualModeMPC(twip_design)
    x = np.zeros(7)
    x[0] = 5.0                                   # the lateral position does not enter the law
    a = mpc.step(x, np.array([9.0, 0.2, 0.0])).u
    mpc.reset()
    b = mpc.step(np.zeros(7), np.array([0.0, 0.2, 0.0])).u
    assert a.shape == (2,) and np.array_equal(a, b) and np.any(a != 0)
    with pytest.raises(ValueError, match="x must have shape"):
        mpc.step(np.zeros(6), np.zeros(3))


# --------------------------------------------------------------------------- closed loops
@pytest.mark.parametrize("name, axis, target", [("twip-step-forward", "y", 1.0), ("twip-step-heading", "phi", 1.0)])
def test_twip_scenarios_reach_their_reference(twip_runs, name, axis, target):
    res = twip_runs[name]
    h = res.health
    assert not h.fell and h.ok and h.n_qp_failures == 0
    assert res.x.shape == (res.n_samples, 7) and res.u.shape == (res.n_samples, 2)
    assert res.state_names == TWIP_STATE_NAMES
    assert res.state(axis)[-1] == pytest.approx(target, abs=FINAL_ERROR_TOL)
    assert np.max(np.abs(res.ref[-1] - res.x[-1, :3])) < FINAL_ERROR_TOL
    assert np.max(np.abs(res.x[:, 3])) < 0.5                       # upright throughout


def test_twip_torque_limit_holds_exactly(twip_runs):
    for res in twip_runs.values():
        assert np.max(res.excess) <= INPUT_LIMIT_TOL and res.health.n_clipped == 0     # before the safety clip
        assert scenario_summary(res)["input_violation"] == np.max(res.excess)
    assert np.max(np.abs(twip_runs["twip-step-forward"].u)) == pytest.approx(TwipLimits().torque)  # it is active


def test_twip_run_directory_round_trips(twip_runs, tmp_path):
    res = twip_runs["twip-step-forward"]
    res.save(tmp_path, csv=True, summary=scenario_summary(res))
    back = SimulationResult.from_npz(tmp_path / "timeseries.npz")
    assert np.array_equal(back.x, res.x) and back.state_names == TWIP_STATE_NAMES
    header = (tmp_path / "timeseries.csv").read_text().splitlines()[0].split(",")
    assert header[1:10] == [*TWIP_STATE_NAMES, "tau_1", "tau_2"]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(summary["output_violation"]) == {"theta_p", "v", "phi_dot"}


def test_the_linear_plant_of_the_twip_is_its_full_model(twip_design):
    res = run_scenario("twip-step-forward", design=twip_design, plant="linear")
    assert res.x.shape[1] == 7 and not res.health.fell
    assert res.state("y")[-1] == pytest.approx(1.0, abs=FINAL_ERROR_TOL)


# --------------------------------------------------------------------------- sideways
def test_path_length():
    pose = np.array([[0, 0, 0], [1, 0, 0], [0.5, 0, 0], [0.501, 0, 0], [0.5, 0, 0]])
    assert path_length(pose) == pytest.approx(1.0 + 0.5 + 0.001 + 0.001)


def test_cmd_moves_sideways_faster_than_the_twip(sideways):
    cmd, twip = sideways
    d = SIDEWAYS["distance"]
    for run in (cmd, twip):          # a leg that falls or does not settle raises
        assert run.input_violation <= INPUT_LIMIT_TOL     # the controller's input, before the safety clip
        assert run.row()["excess before the clip (N m)"] == run.input_violation
        assert np.hypot(*(run.pose[-1, :2] - [d, 0])) <= SIDEWAYS["position_tol"]
        assert abs(run.pose[-1, 2]) <= SIDEWAYS["heading_tol"]
    assert len(cmd.leg_times) == 1 and len(twip.leg_times) == 3
    assert cmd.time < twip.time
    assert cmd.time < twip.leg_times[1]          # faster than the TWIP's drive leg alone


def test_sideways_paths(sideways):
    cmd, twip = sideways
    d = SIDEWAYS["distance"]
    assert d <= cmd.path_length < 1.1 * d and cmd.heading_turned < 1e-6       # straight along its wheel axis
    assert twip.path_length >= d and twip.heading_turned >= np.pi - 2 * SIDEWAYS["heading_tol"]
    k1 = int(round(twip.leg_times[0] / twip_settings().Ts))
    assert path_length(twip.pose[:k1 + 1]) < 1e-3                            # the turns are on the spot
