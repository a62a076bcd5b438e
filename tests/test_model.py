"""Section II model: each property checked against an independent route."""

import dataclasses
import hashlib
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cmdlib import model
from cmdlib.model.plant import coriolis_matrix, full_model_accelerations, mass_matrix, paper_christoffel_C
from cmdlib.model.state import PURE_MOTIONS
from cmdlib.model import codegen
from cmdlib.params import RobotParams

P = RobotParams()
RNG_SEED = 20190611


def _random_zeta(rng):
    return np.array([rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-math.pi, math.pi), rng.uniform(-1.2, 1.2)])


def test_mass_matrix_spd_at_random_configurations():
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(100):
        M = mass_matrix(_random_zeta(rng))
        np.testing.assert_allclose(M, M.T, atol=1e-15)
        assert np.linalg.eigvalsh(M).min() > 1e-4


def test_Mdot_minus_2C_skew_symmetric():
    # Mdot by central differences of M along zeta_dot (independent of C)
    rng = np.random.default_rng(RNG_SEED + 1)
    h = 1e-6
    for _ in range(50):
        z = _random_zeta(rng)
        zd = rng.normal(size=4)
        Mdot = (mass_matrix(z + h * zd) - mass_matrix(z - h * zd)) / (2 * h)
        N = Mdot - 2 * coriolis_matrix(z, zd)
        np.testing.assert_allclose(N, -N.T, atol=1e-8)
        # the paper's Christoffel form is skew too: energy cannot tell them apart
        Np = Mdot - 2 * paper_christoffel_C(z, zd)
        np.testing.assert_allclose(Np, -Np.T, atol=1e-8)


def _integrate(f, x0, t_end, **kw):
    sol = solve_ivp(f, (0.0, t_end), x0, method="DOP853", rtol=1e-12, atol=1e-12, dense_output=False, **kw)
    assert sol.success, sol.message
    return sol


def test_energy_conserved_with_zero_torque():
    rng = np.random.default_rng(RNG_SEED + 2)
    f = model.plant()
    u0 = np.zeros(4)
    for _ in range(3):
        x0 = np.concatenate([_random_zeta(rng) * [1, 1, 1, 0.2], rng.normal(scale=[0.5, 0.5, 1.0, 0.5])])
        sol = _integrate(lambda t, x: f(x, u0), x0, 5.0, t_eval=np.linspace(0, 5, 51))
        E = np.array([model.energy(x) for x in sol.y.T])
        scale = abs(E[0]) + 0.5 * (x0[4:] ** 2).sum()
        assert np.max(np.abs(E - E[0])) / scale < 1e-8


def test_energy_changes_with_torque():
    # the conservation test can fail: with torque the energy must change
    f = model.plant()
    u = np.full(4, 0.05)
    x0 = np.zeros(8)
    sol = _integrate(lambda t, x: f(x, u), x0, 0.3)
    assert abs(model.energy(sol.y[:, -1]) - model.energy(x0)) > 1e-4


def _reduced_with_wheels(f, params):
    """Reduced model plus wheel angles integrated from (2)."""

    def rhs(t, s, tau):
        x = s[:8]
        return np.concatenate([f(x, tau), model.inverse_kinematics(x, params)])

    return rhs


def _full_rhs(params):
    def rhs(t, s, tau):
        q, qd = s[:8], s[8:]
        qdd, _ = full_model_accelerations(q, qd, tau, params)
        return np.concatenate([qd, qdd])

    return rhs


def _yawing_case():
    zeta0 = np.array([0.1, -0.2, 0.3, 0.05])
    zd0 = np.array([0.4, -0.3, 2.0, 0.2])  # translating and yawing
    tau = np.array([0.05, -0.02, 0.03, -0.06])
    return zeta0, zd0, tau


def test_reduced_model_matches_full_constrained_model():
    f = model.plant()
    zeta0, zd0, tau = _yawing_case()
    x0 = model.zeta_to_state(zeta0, zd0)
    wheels0 = np.zeros(4)
    thd0 = model.inverse_kinematics(x0)
    q0 = np.concatenate([zeta0, wheels0])
    qd0 = np.concatenate([zd0, thd0])
    T = 1.0
    t_eval = np.linspace(0, T, 21)
    red = _integrate(lambda t, s: _reduced_with_wheels(f, None)(t, s, tau), np.concatenate([x0, wheels0]), T, t_eval=t_eval)
    full = _integrate(lambda t, s: _full_rhs(None)(t, s, tau), np.concatenate([q0, qd0]), T, t_eval=t_eval)
    for k in range(len(t_eval)):
        zeta_r, zd_r = model.state_to_zeta(red.y[:8, k])
        np.testing.assert_allclose(zeta_r, full.y[:4, k], atol=1e-8)
        np.testing.assert_allclose(zd_r, full.y[8:12, k], atol=1e-8)
        np.testing.assert_allclose(red.y[8:, k], full.y[4:8, k], atol=1e-8)  # wheel angles
    # and the motion really yawed and translated
    assert abs(full.y[2, -1] - zeta0[2]) > 0.5
    assert np.hypot(full.y[0, -1] - zeta0[0], full.y[1, -1] - zeta0[1]) > 0.2


def test_paper_christoffel_form_differs_on_yawing_trajectory():
    # The test above can fail: the Christoffel matrix of the reduced M gives a different motion.
    zeta0, zd0, tau = _yawing_case()
    p = P.as_vector()
    nf = model.numeric_functions()

    def rhs_paper(t, s):
        z, zd = s[:4], s[4:]
        M = nf.mass_matrix(z, p)
        w = nf.input_map(z, p) @ tau - nf.paper_christoffel_C(z, zd, p) @ zd - nf.gravity_vector(z, p)
        return np.concatenate([zd, np.linalg.solve(M, w)])

    def rhs_proj(t, s):
        z, zd = s[:4], s[4:]
        M = nf.mass_matrix(z, p)
        w = nf.input_map(z, p) @ tau - nf.coriolis_matrix(z, zd, p) @ zd - nf.gravity_vector(z, p)
        return np.concatenate([zd, np.linalg.solve(M, w)])

    s0 = np.concatenate([zeta0, zd0])
    a = _integrate(rhs_paper, s0, 1.0).y[:, -1]
    b = _integrate(rhs_proj, s0, 1.0).y[:, -1]
    assert np.max(np.abs(a - b)) > 1e-4
    # without yaw rate the two agree (the extra term is proportional to phi_dot)
    z, zd = zeta0, zd0.copy()
    zd[2] = 0.0
    np.testing.assert_allclose(nf.paper_christoffel_C(z, zd, p) @ zd, nf.coriolis_matrix(z, zd, p) @ zd, atol=1e-12)


def test_wheel_speeds_satisfy_constraints():
    # (1) evaluated from the full Pfaffian matrix A_c (independent code path) on a reduced trajectory
    f = model.plant()
    zeta0, zd0, tau = _yawing_case()
    x0 = model.zeta_to_state(zeta0, zd0)
    sol = _integrate(lambda t, x: f(x, tau), x0, 0.5, t_eval=np.linspace(0, 0.5, 11))
    nf = model.numeric_functions()
    p = P.as_vector()
    for x in sol.y.T:
        zeta, zd = model.state_to_zeta(x)
        thd = model.inverse_kinematics(x)
        q = np.concatenate([zeta, np.zeros(4)])
        qd = np.concatenate([zd, thd])
        Ac = nf.full_terms(q, qd, p)[4]
        np.testing.assert_allclose(Ac @ qd, 0.0, atol=1e-12)


def test_inverse_kinematics_pure_motions():
    r = P.r_w
    # pure forward motion along b_y: all wheels turn together, theta_dot = -v / r_w
    np.testing.assert_allclose(model.inverse_kinematics([0, 0, 0, 0, 0, 1.0, 0, 0]), -np.ones(4) / r, atol=1e-12)
    # pure lateral motion along b_x: opposite handedness wheels counter-rotate
    wx = model.inverse_kinematics([0, 0, 0, 0, 1.0, 0, 0, 0])
    np.testing.assert_allclose(wx, np.array([1, -1, -1, 1]) / r, atol=1e-12)
    # pure yaw: wheel speed proportional to its offset l_i
    wphi = model.inverse_kinematics([0, 0, 0, 0, 0, 0, 1.0, 0])
    np.testing.assert_allclose(wphi, -np.array(P.l) / r, atol=1e-12)
    # body-frame velocities: the same body motion gives the same wheel speeds at any heading
    np.testing.assert_allclose(model.inverse_kinematics([0, 0, 1.1, 0, 0, 1.0, 0, 0]), -np.ones(4) / r, atol=1e-12)


def test_linearisation_matches_finite_differences():
    A, B = model.linearise()
    assert A.shape == (8, 8) and B.shape == (8, 4)
    f = model.plant()
    x0, u0 = np.zeros(8), np.zeros(4)
    h = 1e-6
    Afd = np.column_stack([(f(x0 + h * e, u0) - f(x0 - h * e, u0)) / (2 * h) for e in np.eye(8)])
    Bfd = np.column_stack([(f(x0, u0 + h * e) - f(x0, u0 - h * e)) / (2 * h) for e in np.eye(4)])
    np.testing.assert_allclose(A, Afd, atol=1e-6, rtol=1e-6)
    np.testing.assert_allclose(B, Bfd, atol=1e-6, rtol=1e-6)
    # unstable pendulum pole pair, integrators elsewhere
    ev = np.sort(np.linalg.eigvals(A).real)
    assert ev[0] < -1 and ev[-1] > 1
    # B has rank 3: the torque pattern (1, -l1/l2, l1/l2, -1) moves nothing
    assert np.linalg.matrix_rank(B) == 3
    n = np.array([1, -P.l[0] / P.l[1], P.l[0] / P.l[1], -1])
    np.testing.assert_allclose(B @ n, 0, atol=1e-9)


def test_linearisation_depends_on_params():
    A1, B1 = model.linearise()
    A2, B2 = model.linearise(dataclasses.replace(P, h_p=0.08))
    assert not np.allclose(A1, A2)


def test_discretisation_matches_ode_over_one_sample():
    A, B = model.linearise()
    Ts = 0.035
    Ad, Bd = model.discretise(A, B, Ts)
    rng = np.random.default_rng(RNG_SEED + 3)
    for _ in range(3):
        x0, u = rng.normal(size=8), rng.normal(size=4)
        sol = solve_ivp(lambda t, x: A @ x + B @ u, (0, Ts), x0, method="DOP853", rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(Ad @ x0 + Bd @ u, sol.y[:, -1], rtol=1e-9, atol=1e-10)


def test_discretise_rejects_bad_input():
    A, B = model.linearise()
    with pytest.raises(ValueError, match="Ts"):
        model.discretise(A, B, 0.0)
    with pytest.raises(ValueError, match="A must be"):
        model.discretise(A[:4, :4], B)


def test_generated_functions_are_cached_on_disk():
    mod = model.numeric_functions()
    path = codegen.cache_path()
    assert path.exists()
    assert mod.__file__ == str(path)
    assert hashlib.sha256(path.read_bytes()).hexdigest() == codegen.GENERATED_SHA256


def test_plant_paper_coriolis_option_matches_open_loop_variant():
    zeta0, zd0, tau = _yawing_case()
    x0 = model.zeta_to_state(zeta0, zd0)
    fp = model.plant(coriolis="paper")
    sol = _integrate(lambda t, x: fp(x, tau), x0, 1.0)
    _, xs = model.simulate_open_loop(x0, tau, 1.0, coriolis="paper", t_eval=[0.0, 1.0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(sol.y[:, -1], xs[-1], atol=1e-8)
    with pytest.raises(ValueError, match="coriolis"):
        model.plant(coriolis="christoffel")


def test_split_generated_terms_match_the_plain_ones():
    # the plant's hoisted code path (parameter-only work done once) equals the plain function
    nf = model.numeric_functions()
    rng = np.random.default_rng(RNG_SEED + 7)
    for params in (P, P.scaled({"m_p": 1.3, "l": 0.9})):
        p = params.as_vector()
        pre = nf.reduced_terms_pre(p)
        for _ in range(20):
            z, zd, tau = _random_zeta(rng), rng.normal(size=4), rng.normal(scale=0.1, size=4)
            M1, w1 = nf.reduced_terms(z, zd, tau, p)
            M2, w2 = nf.reduced_terms_fast(z, zd, tau, pre)
            np.testing.assert_allclose(M2, M1, rtol=1e-13, atol=1e-15)
            np.testing.assert_allclose(w2, w1, rtol=1e-13, atol=1e-15)


def test_pure_motion_wheel_speeds_rows():
    rows = model.pure_motion_wheel_speeds(P)
    assert [r["motion"] for r in rows] == list(PURE_MOTIONS)
    for row, x in zip(rows, PURE_MOTIONS.values()):
        speeds = [row[f"wheel {i}"] for i in range(1, 5)]
        np.testing.assert_array_equal(speeds, model.inverse_kinematics(x, P))
    forward = rows[1]
    assert forward["motion"].startswith("v_y")
    np.testing.assert_allclose([forward[f"wheel {i}"] for i in range(1, 5)], -1.0 / P.r_w)
    # the rows follow the parameters: a larger wheel turns slower
    big = model.pure_motion_wheel_speeds(dataclasses.replace(P, r_w=2 * P.r_w))
    assert big[1]["wheel 1"] == pytest.approx(forward["wheel 1"] / 2)


def test_name_lists_are_consistent():
    assert (model.N_X, model.N_U, model.N_Y) == (8, 4, 3)
    assert len(model.STATE_NAMES) == model.N_X and len(model.INPUT_NAMES) == model.N_U
    assert len(model.REFERENCE_NAMES) == model.N_Y
    assert tuple(model.STATE_NAMES[i] for i in model.OUTPUT_STATE_INDICES) == model.OUTPUT_NAMES
    A, B = model.linearise()
    assert A.shape == (model.N_X, model.N_X) and B.shape == (model.N_X, model.N_U)
