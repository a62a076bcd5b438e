"""Friction in the prediction model: regressors, fit, validation (identification), the Fig 14 rows (fig14)."""

import numpy as np
import pytest

from cmdlib.analysis import fig14
from cmdlib.analysis import identification as idf
from cmdlib.closedloop import run_scenario
from cmdlib.controller import design_controller, paper_settings
from cmdlib.model import TABLE_I_MODEL, CoulombFriction, Model, ViscousFriction
from cmdlib.params import TABLE_I

KNOWN = ViscousFriction(k_vw=4e-5, K_rw=1e-4, k_vr=5e-5, r_r=CoulombFriction().roller_radius)


@pytest.fixture(scope="module")
def known_run():
    """A noise-free closed loop (figure-of-8, 35 ms) on Table I with a known viscous friction as the plant."""
    plant_model = Model("known", TABLE_I, KNOWN)
    design = design_controller(paper_settings())
    res = run_scenario("figure8", design=design, params=plant_model)
    return idf.RunData("figure8", 0, float(design.settings.Ts), res.t, res.x, res.u, res.x)


def test_regressors_recover_a_friction_of_the_model_class(known_run):
    """Data from Table I plus a ViscousFriction: the NNLS fit returns its coefficients.

    The regressors are first order in the interval (35 ms here), which costs a few per cent on
    the axle and wheel-ground terms (they differ only in their coupling to theta_p').
    """
    fit = idf.fit_damping([known_run])
    for name in ("k_vw", "K_rw", "k_vr"):
        assert fit.coefficients[name] == pytest.approx(getattr(KNOWN, name), rel=0.1), name
    assert fit.explained > 0.999 and fit.rms_after < 0.01 * fit.rms_before
    assert fit.friction.r_r == KNOWN.r_r and fit.model().friction == fit.friction


def test_regressor_shapes_and_zero_residual_without_friction(known_run):
    frictionless = run_scenario("step-x", n_c=None)
    data = idf.RunData("step-x", 0, 0.035, frictionless.t, frictionless.x, frictionless.u, frictionless.x)
    y, Phi = idf.damping_regressors(data)
    assert y.shape == (4 * (len(data.t) - 1),) and Phi.shape == (y.size, len(idf.DAMPING_TERMS))
    assert np.abs(y).max() < 1e-4            # the frictionless model predicts its own plant
    assert np.abs(Phi).max() > 0             # while the regressors are not empty


def test_prediction_error_is_zero_for_the_true_model(known_run):
    true = Model("known", TABLE_I, KNOWN)
    e_true = idf.prediction_errors(known_run, true, horizon=5)
    e_table = idf.prediction_errors(known_run, TABLE_I_MODEL, horizon=5)
    assert e_true["rms"] < 1e-3 < e_table["rms"]
    with pytest.raises(ValueError, match="horizon"):
        idf.prediction_errors(known_run, true, horizon=0)


def test_identified_damping_predicts_held_out_runs_better_than_table_i():
    """The acceptance test: fitted on one experiment-like run, better on a held-out one."""
    study = idf.identification_study(training=(("figure8", 13),), validation=(("step-x", 21),), duration=4.0,
                                     horizons=(idf.PREDICTION_HORIZON,))
    assert study.improves()
    row = study.validation[0]
    assert row["identified"] < 0.95 * row["Table I"]
    assert all(v >= 0 for v in study.fit.coefficients.values())
    assert [r["coefficient"] for r in idf.fit_rows(study)] == list(idf.DAMPING_TERMS)
    assert idf.validation_rows(study)[0]["ratio"] < 1


def test_fit_needs_data():
    with pytest.raises(ValueError, match="at least one"):
        idf.fit_damping([])


def _run(err):
    t = np.arange(len(err)) * 0.5
    return {"t": t, "error": np.asarray(err, dtype=float), "max_abs_u": np.full(len(err), 0.05),
            "input_violation": -0.03, "design_torque": 0.08, "torque_limit": 0.1, "step_time": 1.0}


def test_fig14_rows_read_offsets_and_settling_times():
    def settling(run):
        return fig14.fig14_rows({"a": run}, after=(), band=2e-3)[0]["settling time (s, 2 mm band)"]

    run = _run([0.0, 0.5, 0.1, 0.01, 0.001, 0.001, 0.0005])     # inside 2 mm from t = 2 s
    assert settling(run) == pytest.approx(1.0)                   # 2 s - step at 1 s
    assert settling(_run([0.0, 0.5, 0.003])) is None             # still outside at the end
    assert settling(_run([0.0, 0.0])) == 0.0
    rows = fig14.fig14_rows({"a": run}, after=(0.5, 1.0), band=2e-3)
    assert rows[0]["offset 0.5 s after the step (mm)"] == pytest.approx(10.0)
    assert rows[0]["offset 1 s after the step (mm)"] == pytest.approx(1.0)
    assert rows[0]["within the limit"] and rows[0]["design torque limit (N m)"] == 0.08
    # an MPC whose own input exceeded its limit before the safety clip is not within it
    assert not fig14.fig14_rows({"a": {**run, "input_violation": 0.01}}, after=())[0]["within the limit"]


def test_fig14_run_checks_its_variant():
    with pytest.raises(ValueError, match="variant"):
        fig14.fig14_run("integral action", TABLE_I_MODEL)
