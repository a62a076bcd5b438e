"""The two-wheeled inverted pendulum: Section II's method with the constraints (1) redefined."""

import dataclasses
import hashlib
import logging
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cmdlib import model
from cmdlib.model.linear import uncontrollable_modes
from cmdlib.model import twip
from cmdlib.params import TABLE_I, TWIP_TABLE_I, TwipParams

P = TWIP_TABLE_I
RNG_SEED = 20191001


def _integrate(f, s0, t_end, **kw):
    sol = solve_ivp(f, (0.0, t_end), s0, method="DOP853", rtol=1e-12, atol=1e-12, **kw)
    assert sol.success, sol.message
    return sol


def _random_state(rng):
    return np.array([*rng.uniform(-2, 2, 2), rng.uniform(-math.pi, math.pi), rng.uniform(-0.3, 0.3),
                     *rng.normal(scale=[0.5, 1.0, 0.5])])


def test_defaults_are_the_table_i_pendulum_on_the_outer_wheels():
    assert P.l == (TABLE_I.l[0], TABLE_I.l[3]) == (0.105, -0.105)
    for name in ("r_w", "m_p", "m_w", "I_p", "I_wx", "I_wyz", "h_p", "g"):
        assert getattr(P, name) == getattr(TABLE_I, name), name
    with pytest.raises(ValueError, match="two different wheel offsets"):
        TwipParams(l=(0.1, 0.1))
    with pytest.raises(ValueError, match="m_w must be > 0"):
        TwipParams(m_w=0.0)
    with pytest.raises(ValueError, match=r"l must have 2 entries"):
        TwipParams(l=(0.1, 0.0, -0.1))


def test_basis_spans_the_constraint_null_space():
    rng = np.random.default_rng(RNG_SEED)
    nf = twip.twip_numeric_functions()
    for _ in range(20):
        x = _random_state(rng)
        q = np.concatenate([x[:4], rng.normal(size=2)])
        qd = np.concatenate([twip.twip_configuration_rates(x), twip.twip_wheel_rates(x)])
        Ac = nf.full_terms(q, qd, P.as_vector())[4]
        assert np.linalg.matrix_rank(Ac) == 3  # 6 coordinates, 3 constraints, 3 degrees of freedom
        np.testing.assert_allclose(Ac @ qd, 0.0, atol=1e-12)
        # no lateral velocity: the body does not move along its axle b_x
        assert qd[0] * math.cos(x[2]) + qd[1] * math.sin(x[2]) == pytest.approx(0.0, abs=1e-15)


def test_reduced_model_matches_the_full_constrained_model():
    f = twip.TwipPlant()
    x0 = np.array([0.1, -0.2, 0.3, 0.05, 0.4, 2.0, 0.2])  # driving, yawing and leaning
    tau = np.array([0.05, -0.03])
    t_eval = np.linspace(0, 1.0, 21)

    def reduced(t, s):
        return np.concatenate([f(s[:7], tau), twip.twip_wheel_rates(s[:7])])

    def full(t, s):
        qdd, _ = twip.twip_full_model_accelerations(s[:6], s[6:], tau)
        return np.concatenate([s[6:], qdd])

    qd0 = np.concatenate([twip.twip_configuration_rates(x0), twip.twip_wheel_rates(x0)])
    red = _integrate(reduced, np.concatenate([x0, [0.0, 0.0]]), 1.0, t_eval=t_eval)
    ful = _integrate(full, np.concatenate([x0[:4], [0.0, 0.0], qd0]), 1.0, t_eval=t_eval)
    for k in range(len(t_eval)):
        np.testing.assert_allclose(red.y[:4, k], ful.y[:4, k], atol=1e-8)            # zeta
        np.testing.assert_allclose(twip.twip_configuration_rates(red.y[:7, k]), ful.y[6:10, k], atol=1e-8)
        np.testing.assert_allclose(red.y[7:, k], ful.y[4:6, k], atol=1e-8)            # wheel angles
    assert abs(ful.y[2, -1] - x0[2]) > 0.5                                          # it yawed
    assert np.hypot(*(ful.y[:2, -1] - x0[:2])) > 0.1                                 # and moved


def test_full_model_differs_with_other_torques():
    # the comparison above can fail: other torques give another trajectory
    f = twip.TwipPlant()
    x0 = np.array([0.1, -0.2, 0.3, 0.05, 0.4, 2.0, 0.2])
    a = _integrate(lambda t, x: f(x, np.array([0.05, -0.03])), x0, 0.5).y[:, -1]
    b = _integrate(lambda t, x: f(x, np.array([0.05, -0.02])), x0, 0.5).y[:, -1]
    assert np.abs(a - b).max() > 1e-4


def test_energy_is_conserved_without_torque_and_changes_with_it():
    rng = np.random.default_rng(RNG_SEED + 1)
    f = twip.TwipPlant()
    for _ in range(3):
        x0 = _random_state(rng)
        sol = _integrate(lambda t, x: f(x, np.zeros(2)), x0, 3.0, t_eval=np.linspace(0, 3, 31))
        E = np.array([twip.twip_energy(x) for x in sol.y.T])
        scale = abs(E[0]) + 0.5 * (x0[4:] ** 2).sum()
        assert np.max(np.abs(E - E[0])) / scale < 1e-8
    sol = _integrate(lambda t, x: f(x, np.full(2, 0.05)), np.zeros(7), 0.3)
    assert abs(twip.twip_energy(sol.y[:, -1]) - twip.twip_energy(np.zeros(7))) > 1e-4


def test_mass_matrix_and_skew_symmetry():
    rng = np.random.default_rng(RNG_SEED + 2)
    nf = twip.twip_numeric_functions()
    p, h = P.as_vector(), 1e-6
    for _ in range(30):
        x = _random_state(rng)
        z, nu = x[:4], x[4:]
        M = twip.twip_mass_matrix(z)
        np.testing.assert_allclose(M, M.T, atol=1e-15)
        assert np.linalg.eigvalsh(M).min() > 1e-4
        zd = twip.twip_configuration_rates(x)
        Mdot = (twip.twip_mass_matrix(z + h * zd) - twip.twip_mass_matrix(z - h * zd)) / (2 * h)
        N = Mdot - 2 * nf.coriolis_matrix(z, nu, p)
        np.testing.assert_allclose(N, -N.T, atol=1e-8)


def test_linearisation_matches_finite_differences():
    A, B = twip.twip_linearise()
    f = twip.TwipPlant()
    x0, u0, h = np.zeros(7), np.zeros(2), 1e-6
    Afd = np.column_stack([(f(x0 + h * e, u0) - f(x0 - h * e, u0)) / (2 * h) for e in np.eye(7)])
    Bfd = np.column_stack([(f(x0, u0 + h * e) - f(x0, u0 - h * e)) / (2 * h) for e in np.eye(2)])
    np.testing.assert_allclose(A, Afd, atol=1e-6, rtol=1e-6)
    np.testing.assert_allclose(B, Bfd, atol=1e-6, rtol=1e-6)
    assert np.linalg.eigvals(A).real.max() > 1  # the pendulum is unstable


def test_forward_pitch_subsystem_matches_the_cmd():
    # two wheels of doubled mass and axle inertia carry the pendulum like the CMD's four:
    # the CMD's (v_y, theta_p) linearisation, from the other constraints (1), is the TWIP's (v, theta_p)
    twin = TwipParams(m_w=2 * TABLE_I.m_w, I_wx=2 * TABLE_I.I_wx)
    At, Bt = twip.twip_linearise(twin)
    A, B = model.linearise()
    np.testing.assert_allclose(At[[4, 6]][:, [3, 4, 6]], A[[5, 7]][:, [3, 5, 7]], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(Bt[[4, 6], 0], B[[5, 7], 0], rtol=1e-12)


def test_only_the_lateral_position_is_uncontrollable_at_rest():
    A, B = twip.twip_linearise()
    modes = uncontrollable_modes(A, B)
    assert len(modes) == 1
    lam, W = modes[0]
    assert lam == 0 and W.shape == (7, 1)
    np.testing.assert_allclose(np.abs(W[:, 0]), np.eye(7)[0], atol=1e-12)  # e_x: lateral position
    ctrb = np.hstack([np.linalg.matrix_power(A, k) @ B for k in range(7)])
    assert np.linalg.matrix_rank(ctrb) == 6
    # without x the pair is controllable; the CMD's pair is controllable as it is
    assert uncontrollable_modes(A[1:, 1:], B[1:]) == []
    assert uncontrollable_modes(*model.linearise()) == []
    # so the references a linear controller can track are (y, phi)
    assert twip.TWIP_STATE_NAMES[0] == "x" and 0 not in twip.TWIP_REFERENCE_STATE_INDICES


def test_pbh_finds_a_planted_uncontrollable_mode():
    A = np.diag([-1.0, 2.0, 3.0])
    B = np.array([[1.0], [0.0], [1.0]])
    modes = uncontrollable_modes(A, B)
    assert [m[0] for m in modes] == [2.0]
    np.testing.assert_allclose(np.abs(modes[0][1][:, 0]), [0, 1, 0], atol=1e-12)


def test_plant_interface_and_force_hook():
    f = twip.TwipPlant()
    rng = np.random.default_rng(RNG_SEED + 3)
    x, u = _random_state(rng), rng.normal(scale=0.05, size=2)
    np.testing.assert_array_equal(f.rhs(0.0, x, u), f(x, u))
    assert f(x, u).shape == (7,)
    push = twip.TwipPlant(P, generalised_force=lambda zeta, nu, tau: np.array([1.0, 0.0, 0.0]))
    M = twip.twip_mass_matrix(x[:4])
    np.testing.assert_allclose(push(x, u)[4:] - f(x, u)[4:], np.linalg.solve(M, [1.0, 0.0, 0.0]), atol=1e-12)
    # forward drive turns both wheels backwards like the CMD's (2): theta_i' = -v / r_w
    np.testing.assert_allclose(twip.twip_wheel_rates([0, 0, 0.7, 0, 1.0, 0, 0]), -np.ones(2) / P.r_w)


def test_twip_model_value():
    m = model.TWIP_MODEL
    A, B = m.linearise()
    assert A.shape == (len(m.state_names),) * 2 and B.shape == (len(m.state_names), len(m.input_names))
    assert tuple(m.state_names[i] for i in m.output_state_indices) == m.output_names
    np.testing.assert_array_equal(A, twip.twip_linearise()[0])
    assert isinstance(m.plant(), twip.TwipPlant)
    assert m.discretise(0.02)[0].shape == (7, 7)
    with pytest.raises(TypeError, match="params must be a TwipParams"):
        model.TwipModel("twip", TABLE_I)
    assert model.TwipModel("heavy", dataclasses.replace(P, m_p=3.0)) != m


@pytest.fixture
def fresh_twip_cache(tmp_path, monkeypatch, caplog):
    """The trusted TWIP module; then an empty temporary cache root and a cleared in-process cache."""
    caplog.set_level(logging.WARNING, logger="cmdlib.model.codegen")
    trusted = twip.twip_numeric_functions()
    monkeypatch.setenv("CMDLIB_CACHE_DIR", str(tmp_path / "cache"))
    twip.twip_numeric_functions.cache_clear()
    yield trusted
    twip.twip_numeric_functions.cache_clear()


def test_generated_twip_source_has_the_recorded_digest():
    source = twip.generate_twip_source(twip.derive_twip_symbolic())
    digest = hashlib.sha256(source.encode("utf-8")).hexdigest()
    assert digest == twip.TWIP_GENERATED_SHA256, (
        f"the generated TWIP code changed: set TWIP_GENERATED_SHA256 = {digest!r} in cmdlib/model/twip.py")
    mod = twip.twip_numeric_functions()
    assert mod.__file__ == str(twip.twip_cache_path())
    assert hashlib.sha256(twip.twip_cache_path().read_bytes()).hexdigest() == twip.TWIP_GENERATED_SHA256


def test_modified_twip_cache_file_never_runs(fresh_twip_cache, tmp_path, caplog):
    marker = tmp_path / "ran.txt"
    path = twip.twip_cache_path()
    assert str(path).startswith(str(tmp_path))
    path.parent.mkdir(parents=True)
    path.write_text(f"import pathlib\npathlib.Path({str(marker)!r}).write_text('code ran')\n"
                    + twip.twip_generated_source())
    nf = twip.twip_numeric_functions()
    assert not marker.exists(), "code from the modified cache file ran"
    assert "does not match the recorded digest" in caplog.text
    z, p = np.array([0.1, -0.2, 0.3, 0.05]), P.as_vector()
    np.testing.assert_array_equal(nf.mass_matrix(z, p), fresh_twip_cache.mass_matrix(z, p))
    assert hashlib.sha256(path.read_bytes()).hexdigest() == twip.TWIP_GENERATED_SHA256
    assert nf.__file__ == str(path)


def test_unrecorded_twip_digest_is_used_from_memory(fresh_twip_cache, monkeypatch, caplog):
    monkeypatch.setattr(twip, "TWIP_GENERATED_SHA256", "0" * 64)
    nf = twip.twip_numeric_functions()
    assert "differs from TWIP_GENERATED_SHA256" in caplog.text
    assert nf.__file__ == "<generated cmdlib model>"
    assert not twip.twip_cache_path().parent.exists()
    z, p = np.array([0.1, -0.2, 0.3, 0.05]), P.as_vector()
    np.testing.assert_array_equal(nf.gravity_vector(z, p), fresh_twip_cache.gravity_vector(z, p))
