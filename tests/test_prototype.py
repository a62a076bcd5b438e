"""The authors' prototype model as a named option, viscous friction, and the model values.

Reference data: ``data/author_model/linearisation.json``, the linearisation at rest of the
model committed in ``matthew-t-watson/CollinearMecanumDrive`` (``model_derivation.m``).
"""

import dataclasses
import json
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cmdlib import model
from cmdlib.cache import canonical_settings
from cmdlib.model import friction as fr
from cmdlib.model import prototype as pt
from cmdlib.params import TABLE_I, RobotParams

REF = pt.reference_linearisation()
RNG_SEED = 20200607


def _scale(M):
    return float(np.abs(M).max())


def test_prototype_reproduces_the_authors_linearisation():
    """cmdlib's derivation with the committed values and friction gives the authors' A and B.

    Measured agreement: 7.1e-15 on A (largest entry 61.4) and 1.4e-14 on B (largest 103.6),
    i.e. 1e-16 of the largest entry: the two derivations (MATLAB's symbolic toolbox, then
    double; sympy with common subexpressions, then double and one 4 x 4 inverse of M(0))
    agree to rounding. The tolerance, 1e-12 of the largest entry of each matrix, leaves four
    orders of magnitude for other BLAS/LAPACK builds and is still seven orders below the
    smallest physical entry of A (the friction term 1.4e-3 in A[v_y, theta_p_dot]).

    Their model also carries the rollers, as massless coordinates whose rates follow from the
    rolling constraint; they enter only through the friction forces, which cmdlib projects the
    same way, so no entry differs. The committed roller friction has two parts that reach their
    A (the roller torque on the wheel and along b_x) and one that does not (the roller's own
    damping, written in accelerations in model_derivation.m): leaving out the roller terms
    changes exactly A[v_x, v_x] (-1.879 -> -0.288) and A[phi_dot, v_x] (1.892 -> 0.580);
    adding the roller's own damping changes the same two entries by -7.741 and -1.119
    (``test_roller_terms_change_only_the_v_x_column``).
    """
    A, B = model.linearise(pt.PROTOTYPE_PARAMS, friction=pt.PROTOTYPE_FRICTION)
    np.testing.assert_allclose(A, REF["A"], rtol=0, atol=1e-12 * _scale(REF["A"]))
    np.testing.assert_allclose(B, REF["B"], rtol=0, atol=1e-12 * _scale(REF["B"]))
    assert pt.linearisation_differences(A, B, REF["A"], REF["B"], threshold=1e-12 * _scale(REF["A"])) == []
    # the model value gives the same matrices
    Am, Bm = model.PROTOTYPE_MODEL.linearise()
    np.testing.assert_array_equal(Am, A)
    np.testing.assert_array_equal(Bm, B)


def test_rounded_h_p_would_move_the_gravity_entries():
    # the JSON lists h_p rounded to 7 digits; the committed expression is what reproduces A
    rounded = dataclasses.replace(pt.PROTOTYPE_PARAMS, h_p=REF["parameters"]["h_p_m"])
    A, _ = model.linearise(rounded, friction=pt.PROTOTYPE_FRICTION)
    rel = np.abs(A[:, 3] - REF["A"][:, 3]).max() / np.abs(REF["A"][:, 3]).max()
    assert 1e-8 < rel < 1e-6
    assert pt.PROTOTYPE_PARAMS.h_p == pytest.approx(0.0853788, abs=5e-8)


def test_prototype_values_are_the_committed_ones():
    p, ref = pt.PROTOTYPE_PARAMS, REF["parameters"]
    assert p.m_p == pytest.approx(ref["m_p_kg"], rel=1e-15) and p.r_w == ref["r_w_m"]
    assert p.l == tuple(ref["l_m"]) and p.I_p == tuple(ref["I_pb_kgm2"])
    assert (p.I_wx, p.I_wyz, p.m_w, p.g) == (ref["I_wx_kgm2"], ref["I_wyz_kgm2"], ref["m_w_kg"], ref["g"])
    assert p.alpha == (math.pi / 4, -math.pi / 4, math.pi / 4, -math.pi / 4)
    f = pt.PROTOTYPE_FRICTION
    assert (f.k_vw, f.K_rw, f.k_vr, f.r_r) == (ref["k_vw"], ref["K_rw"], ref["k_vr"], ref["r_r_m"])
    assert "model_derivation.m" in pt.PROTOTYPE_SOURCE and "CollinearMecanumDrive" in pt.PROTOTYPE_SOURCE


def test_prototype_poles_with_and_without_friction():
    A, B = model.PROTOTYPE_MODEL.linearise()
    ev = np.sort(np.linalg.eigvals(A).real)
    np.testing.assert_allclose(ev, np.sort(REF["facts"]["eig_A"]), atol=1e-6)
    assert ev[-1] == pytest.approx(7.771219, abs=1e-6)
    np.testing.assert_allclose(np.linalg.svd(B, compute_uv=False), REF["facts"]["sv_B"], atol=1e-4)
    A0, _ = model.linearise(pt.PROTOTYPE_PARAMS)
    assert np.linalg.eigvals(A0).real.max() == pytest.approx(REF["facts"]["unstable_pole_without_friction"], abs=1e-5)
    assert np.linalg.eigvals(A0).real.max() == pytest.approx(7.835, abs=5e-4)


def test_table_i_with_zero_friction_is_the_papers_model():
    """Facts from running the authors' scripts on Table I: pole 8.337708 rad/s, sv(B) 249.5719, 183.9253, 20.2334, 0."""
    A, B = model.linearise()
    zero = fr.ViscousFriction(0.0, 0.0, 0.0, r_r=0.0055)
    Az, Bz = model.linearise(TABLE_I, friction=zero)
    np.testing.assert_array_equal(Az, A)
    np.testing.assert_array_equal(Bz, B)
    assert np.linalg.eigvals(A).real.max() == pytest.approx(8.337708, abs=5e-7)
    sv = np.linalg.svd(B, compute_uv=False)
    np.testing.assert_allclose(sv[:3], [249.5719, 183.9253, 20.2334], atol=5e-5)
    assert sv[3] < 1e-10 * sv[0]
    # and the named value is bit for bit the function
    Am, Bm = model.TABLE_I_MODEL.linearise()
    np.testing.assert_array_equal(Am, A)
    np.testing.assert_array_equal(Bm, B)


def test_roller_terms_change_only_the_v_x_column():
    _, B = model.linearise(pt.PROTOTYPE_PARAMS)
    no_roller = dataclasses.replace(pt.PROTOTYPE_FRICTION, k_vr=0.0)
    A1, _ = model.linearise(pt.PROTOTYPE_PARAMS, friction=no_roller)
    rows = pt.linearisation_differences(A1, B, REF["A"], REF["B"], threshold=1e-9)
    assert [(r["row"], r["column"]) for r in rows] == [("v_x", "v_x"), ("phi_dot", "v_x")]
    assert [round(r["value"], 3) for r in rows] == [-0.288, 0.580]
    own = dataclasses.replace(pt.PROTOTYPE_FRICTION, roller_self_damping=True)
    A2, _ = model.linearise(pt.PROTOTYPE_PARAMS, friction=own)
    rows = pt.linearisation_differences(A2, B, REF["A"], REF["B"], threshold=1e-9)
    assert [(r["row"], r["column"], round(r["difference"], 3)) for r in rows] == [
        ("v_x", "v_x", -7.741), ("phi_dot", "v_x", -1.119)]


def _fit_viscous_friction(A_ref, params, r_r, roller_self_damping=False):
    """Least-squares ``(k_vw, K_rw, k_vr)`` of the velocity block of a linearisation at rest:
    ``M(0)^{-1} (dw/dzeta' - D)`` with ``D`` linear in the coefficients; and the largest misfit."""
    A0, _ = model.linearise(params)
    M0 = model.numeric_functions().linear_terms(params.as_vector())[0]
    units = [fr.ViscousFriction(*e, r_r=r_r, roller_self_damping=roller_self_damping) for e in np.eye(3)]
    X = np.column_stack([-np.linalg.solve(M0, fr.body_damping_matrix(u, params)).ravel() for u in units])
    target = (np.asarray(A_ref, dtype=float)[4:8, 4:8] - A0[4:8, 4:8]).ravel()
    k, *_ = np.linalg.lstsq(X, target, rcond=None)
    return k, float(np.abs(X @ k - target).max())


def test_least_squares_recovers_the_committed_coefficients():
    """An independent check that the committed coefficients are the ones behind the authors' A."""
    k, residual = _fit_viscous_friction(REF["A"], pt.PROTOTYPE_PARAMS, r_r=0.0055)
    f = pt.PROTOTYPE_FRICTION
    np.testing.assert_allclose(k, [f.k_vw, f.K_rw, f.k_vr], rtol=1e-9)
    assert residual < 1e-12
    # the fit can fail: the structure with the roller's own damping does not explain their A
    k, residual = _fit_viscous_friction(REF["A"], pt.PROTOTYPE_PARAMS, r_r=0.0055, roller_self_damping=True)
    assert np.any(k < 0) or residual > 1e-6


def _full_velocities(zeta, zd, params):
    """``[x', y', phi', theta_p', theta_1..4']`` from (2) (cmdlib.model.inverse_kinematics)."""
    x = model.zeta_to_state(zeta, zd)
    return np.concatenate([zd, model.inverse_kinematics(x, params)]), x


def _committed_power(f, zeta, zd, params):
    """Power of the committed Q_fric, written on the full coordinates (independent of the projection)."""
    qd, x = _full_velocities(zeta, zd, params)
    a, phi = np.asarray(params.alpha), zeta[2]
    th_p, th = qd[3], qd[4:]
    # rolling constraint of the massless rollers, from the contact velocity in B
    v_c = np.stack([np.full(4, x[4]), x[5] + np.asarray(params.l) * x[6] + params.r_w * th])
    u_t = np.stack([-np.sin(a), np.cos(a)])
    omega = -(u_t * v_c).sum(axis=0) / f.r_r
    Q = np.zeros(8)
    Q[0:2] = np.array([math.cos(phi), math.sin(phi)]) * f.k_vr / (f.r_r - params.r_w) * (np.sin(a) @ omega)
    Q[3] = f.k_vw * (th - th_p).sum()
    Q[4:] = -f.K_rw * th + f.k_vw * (th_p - th) + f.k_vr * np.cos(a) * omega
    power = Q @ qd
    if f.roller_self_damping:
        power -= f.k_vr * omega @ omega
    return power


@pytest.mark.parametrize("self_damping", [False, True])
def test_friction_force_has_the_power_of_the_committed_terms(self_damping):
    rng = np.random.default_rng(RNG_SEED)
    f = dataclasses.replace(pt.PROTOTYPE_FRICTION, roller_self_damping=self_damping)
    force = fr.FrictionForce(f, pt.PROTOTYPE_PARAMS)
    for _ in range(20):
        zeta = np.array([*rng.normal(size=2), rng.uniform(-math.pi, math.pi), rng.uniform(-0.5, 0.5)])
        zd = rng.normal(size=4)
        power = force(zeta, zd, np.zeros(4)) @ zd
        assert power == pytest.approx(_committed_power(f, zeta, zd, pt.PROTOTYPE_PARAMS), rel=1e-10, abs=1e-14)
        assert power <= 1e-15  # friction never adds energy
        np.testing.assert_allclose(force(zeta, zd, None), -fr.damping_matrix(f, pt.PROTOTYPE_PARAMS, zeta[2]) @ zd,
                                   rtol=1e-12, atol=1e-15)


def test_rollers_turn_only_with_axle_motion():
    W = fr.roller_rate_map(pt.PROTOTYPE_PARAMS, 0.0055)
    np.testing.assert_array_equal(W[:, 1:], 0.0)
    np.testing.assert_allclose(W[:, 0], 1 / (0.0055 * np.sin(np.asarray(pt.PROTOTYPE_PARAMS.alpha))))


def test_plant_with_friction_linearises_to_the_model():
    f = model.PROTOTYPE_MODEL.plant()
    A, B = model.PROTOTYPE_MODEL.linearise()
    x0, u0, h = np.zeros(8), np.zeros(4), 1e-6
    Afd = np.column_stack([(f(x0 + h * e, u0) - f(x0 - h * e, u0)) / (2 * h) for e in np.eye(8)])
    Bfd = np.column_stack([(f(x0, u0 + h * e) - f(x0, u0 - h * e)) / (2 * h) for e in np.eye(4)])
    np.testing.assert_allclose(A, Afd, atol=1e-6, rtol=1e-6)
    np.testing.assert_allclose(B, Bfd, atol=1e-6, rtol=1e-6)
    # friction is in the hook, and the frictionless plant differs
    assert isinstance(f.generalised_force, fr.FrictionForce)
    assert model.plant(pt.PROTOTYPE_PARAMS).generalised_force is None


def test_energy_decays_under_friction():
    f = model.PROTOTYPE_MODEL.plant()
    x0 = np.array([0, 0, 0.4, 0.02, 0.5, -0.3, 1.0, 0.1])
    sol = solve_ivp(lambda t, x: f(x, np.zeros(4)), (0, 0.3), x0, method="DOP853", rtol=1e-11, atol=1e-12,
                    t_eval=np.linspace(0, 0.3, 31))
    E = np.array([model.energy(x, pt.PROTOTYPE_PARAMS) for x in sol.y.T])
    assert np.all(np.diff(E) < 0)
    assert E[0] - E[-1] > 1e-3


def test_model_values_and_cache_identity():
    assert model.as_model(None) is model.TABLE_I_MODEL
    assert model.as_model(RobotParams()) is model.TABLE_I_MODEL
    variant = RobotParams(h_p=0.08)
    m = model.as_model(variant)
    assert m == model.Model("custom", variant) and model.as_model(m) is m
    np.testing.assert_array_equal(m.linearise()[0], model.linearise(variant)[0])
    Ad, Bd = model.PROTOTYPE_MODEL.discretise(0.02)
    np.testing.assert_array_equal(Ad, model.discretise(*model.PROTOTYPE_MODEL.linearise(), 0.02)[0])
    with pytest.raises(TypeError, match="model must be None, a RobotParams"):
        model.as_model("prototype")
    with pytest.raises(TypeError, match="params must be a RobotParams"):
        model.Model("x", params=model.TWIP_MODEL.params)
    # hashable, and the cache key tells the models apart and is stable
    models = (model.TABLE_I_MODEL, model.PROTOTYPE_MODEL, model.TWIP_MODEL)
    keys = {json.dumps(canonical_settings(v), sort_keys=True) for v in models}
    assert len(keys) == 3 and len({hash(v) for v in models}) == 3
    assert canonical_settings(model.Model("prototype", pt.PROTOTYPE_PARAMS, pt.PROTOTYPE_FRICTION)) == \
        canonical_settings(model.PROTOTYPE_MODEL)


@pytest.mark.parametrize("kwargs, match", [
    ({"k_vw": -1e-5}, "k_vw must be a finite number >= 0"),
    ({"K_rw": float("nan")}, "K_rw must be a finite number >= 0"),
    ({"k_vr": True}, "k_vr must be a number"),
    ({"r_r": 0.0}, "r_r must be > 0"),
    ({"roller_self_damping": 1}, "roller_self_damping must be True or False"),
])
def test_friction_rejects_bad_values(kwargs, match):
    base = dict(k_vw=1e-5, K_rw=1e-4, k_vr=1e-4, r_r=0.005)
    with pytest.raises(ValueError, match=match):
        fr.ViscousFriction(**{**base, **kwargs})


def test_roller_radius_must_be_smaller_than_the_wheel():
    with pytest.raises(ValueError, match="r_r must be smaller than the wheel radius"):
        model.linearise(TABLE_I, friction=fr.ViscousFriction(1e-5, 1e-4, 1e-4, r_r=0.05))


def test_reference_file_with_another_state_order_is_rejected(tmp_path):
    data = json.loads(pt.REFERENCE_LINEARISATION.read_text())
    data["state_order"] = list(reversed(data["state_order"]))
    path = tmp_path / "lin.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="state/input order"):
        pt.reference_linearisation(path)


def test_prototype_model_goes_through_design_mas_and_closed_loop():
    """The prototype is usable wherever a model is: design, MAS, closed loop on its own plant."""
    from cmdlib.closedloop import input_violation, simulate, step_reference
    from cmdlib.controller import DualModeMPC, design_controller, paper_settings
    from cmdlib.model import PROTOTYPE_MODEL, as_model

    settings = paper_settings()
    design = design_controller(settings, PROTOTYPE_MODEL)
    table_i = design_controller(settings)
    assert design.mas.converged and design.mas.F.shape[0] > 0
    A, B = PROTOTYPE_MODEL.discretise(settings.Ts)
    assert np.array_equal(design.A, A) and not np.array_equal(design.A, table_i.A)
    result = simulate(DualModeMPC(design), np.zeros(8), step_reference("y", 1.0), 4.0)
    assert result.settings["params"] != "Table I"
    assert not result.health.fell and input_violation(result) <= 1e-9   # before the safety clip
    assert input_violation(result) == float(np.max(result.excess)) and result.health.n_clipped == 0
    assert abs(result.x[-1, 1] - 1.0) < 0.2            # on its way to the 1 m reference
    assert as_model(None).discretise(settings.Ts)[0].tobytes() == table_i.A.tobytes()
