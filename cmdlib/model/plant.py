"""The nonlinear model (11) evaluated numerically: its matrices, the energy, the plant ``f(x, u)``.

Every function here evaluates the generated code of :mod:`cmdlib.model.codegen` with the
parameter vector of a :class:`~cmdlib.params.RobotParams` (Table I when ``params`` is omitted);
``zeta`` and ``zeta_dot`` are the (4,) reduced coordinates ``(x, y, phi, theta_p)`` and their rates.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp
from scipy.linalg.lapack import dgesv as _dgesv

from cmdlib.model.codegen import numeric_functions
from cmdlib.model.friction import CoulombFriction, FrictionForce, ViscousFriction
from cmdlib.model.state import state_to_zeta, zeta_to_state
from cmdlib.params import TABLE_I, RobotParams

__all__ = ["CORIOLIS_FORMS", "mass_matrix", "coriolis_matrix", "paper_christoffel_C", "gravity_vector", "input_map",
           "energy", "Plant", "plant", "full_model_accelerations", "simulate_open_loop"]

#: The two Coriolis forms of (11): the projected reduced dynamics and the paper's wording.
CORIOLIS_FORMS = ("projected", "paper")


def _pvec(params):
    return (params if params is not None else TABLE_I).as_vector()


def _check_coriolis(coriolis):
    if coriolis not in CORIOLIS_FORMS:
        raise ValueError(f"coriolis must be 'projected' or 'paper', got {coriolis!r}")


def mass_matrix(zeta, params=None):
    """Inertia matrix ``M(zeta)`` of (11), (4, 4)."""
    return numeric_functions().mass_matrix(np.asarray(zeta, float), _pvec(params))


def coriolis_matrix(zeta, zeta_dot, params=None):
    """Reduced Coriolis matrix ``C(zeta, zeta_dot)`` of (11), (4, 4), by projection: ``M' - 2C`` is skew."""
    return numeric_functions().coriolis_matrix(np.asarray(zeta, float), np.asarray(zeta_dot, float), _pvec(params))


def paper_christoffel_C(zeta, zeta_dot, params=None):
    """The (4, 4) Christoffel matrix of the reduced ``M(zeta)`` (the paper's wording of (11)).

    Not the reduced dynamics of the nonholonomic system; kept for comparison.
    """
    return numeric_functions().paper_christoffel_C(np.asarray(zeta, float), np.asarray(zeta_dot, float), _pvec(params))


def gravity_vector(zeta, params=None):
    """Gravity vector ``G(zeta)`` of (11), (4,)."""
    return numeric_functions().gravity_vector(np.asarray(zeta, float), _pvec(params))


def input_map(zeta, params=None):
    """Input map ``H(zeta)`` (4, 4) of (11): generalised forces ``H tau``.

    Rank 3: the torque pattern ``(1, -l_1/l_2, l_1/l_2, -1)`` moves nothing.
    """
    return numeric_functions().input_map(np.asarray(zeta, float), _pvec(params))


def energy(x, params=None):
    """Total mechanical energy ``K + U`` at the (8,) state ``x`` (``K = zeta'^T M zeta' / 2``, ``U`` of (9))."""
    nf = numeric_functions()
    p = _pvec(params)
    zeta, zd = state_to_zeta(x)
    return float(0.5 * zd @ nf.mass_matrix(zeta, p) @ zd + nf.potential(zeta, p)[0])


class Plant:
    """The nonlinear CMD plant ``x' = f(x, u)`` in the paper's state order.

    Parameters
    ----------
    params : RobotParams, optional
        Table I when omitted.
    generalised_force : callable, optional
        ``Q(zeta, zeta_dot, tau) -> (4,)``, an extra generalised force added to the
        right-hand side of (11) (friction, disturbances); ``None`` for the paper's
        frictionless model.
    coriolis : {"projected", "paper"}
        ``"projected"`` (default): the reduced dynamics. ``"paper"``: ``C`` taken as the
        Christoffel matrix of the reduced ``M`` (the wording of (11)), for comparison.

    Notes
    -----
    ``zeta'' = M^{-1} (H tau - C zeta' - G + Q)`` from (11); body-frame velocity
    rates follow from ``v = R(phi)^T [x', y']``:
    ``v_x' = cos(phi) x'' + sin(phi) y'' + phi' v_y``,
    ``v_y' = -sin(phi) x'' + cos(phi) y'' - phi' v_x``.
    """

    def __init__(self, params: RobotParams | None = None, *, generalised_force=None, coriolis: str = "projected"):
        _check_coriolis(coriolis)
        self.params = params if params is not None else TABLE_I
        self._p = self.params.as_vector()
        self.coriolis = coriolis
        nf = numeric_functions()
        if coriolis == "projected":
            pre = nf.reduced_terms_pre(self._p)  # parameter-only subexpressions, once per plant
            fast = nf.reduced_terms_fast
            self._terms = lambda zeta, zd, u, p: fast(zeta, zd, u, pre)
        else:
            def terms(zeta, zd, u, p):
                M, w = nf.reduced_terms(zeta, zd, u, p)
                return M, w + (nf.coriolis_matrix(zeta, zd, p) - nf.paper_christoffel_C(zeta, zd, p)) @ np.asarray(zd)

            self._terms = terms
        self.generalised_force = generalised_force

    def __call__(self, x, u):
        """State derivative (8,) at the state ``x`` (8,) and the wheel torques ``u`` (4,), N m."""
        x0, y0, phi, th, vx, vy, phid, thd = x
        c, s = np.cos(phi), np.sin(phi)
        zd = (c * vx - s * vy, s * vx + c * vy, phid, thd)
        M, w = self._terms((x0, y0, phi, th), zd, u, self._p)
        if self.generalised_force is not None:
            w = w + self.generalised_force(np.array([x0, y0, phi, th]), np.array(zd), u)
        _, _, zdd, info = _dgesv(M, w)  # LAPACK directly: np.linalg.solve costs 5x more at 4 x 4
        if info != 0:
            raise np.linalg.LinAlgError(f"singular mass matrix M(zeta) at theta_p = {th!r} (dgesv info {info})")
        return np.array([
            zd[0], zd[1], phid, thd, c * zdd[0] + s * zdd[1] + phid * vy, -s * zdd[0] + c * zdd[1] - phid * vx,
            zdd[2], zdd[3],
        ])

    def rhs(self, t, x, u):
        """``f(x, u)`` with an (unused) time argument, for ``scipy.integrate.solve_ivp``."""
        return self(x, u)


def plant(params: RobotParams | None = None, *, coriolis: str = "projected",
          friction: ViscousFriction | CoulombFriction | None = None) -> Plant:
    """The nonlinear plant of Section II as a callable ``f(x, u)``.

    Parameters
    ----------
    coriolis : {"projected", "paper"}
        See :class:`Plant`.
    friction : ViscousFriction or CoulombFriction, optional
        Friction (:mod:`cmdlib.model.friction`) as the plant's ``generalised_force``;
        ``None`` (default): the paper's frictionless model.
    """
    pr = params if params is not None else TABLE_I
    force = None if friction is None else FrictionForce(friction, pr)
    return Plant(pr, coriolis=coriolis, generalised_force=force)


def full_model_accelerations(q, qd, tau, params=None):
    """Accelerations and multipliers of the full eight-coordinate model (3).

    Solves ``[[M_q, -A_c^T], [A_c, 0]] [q''; lambda] = [E tau - C_q q' - g_q; -A_c' q']``,
    an independent route to the reduced model (11) used by the tests.  ``q``, ``qd`` (8,) are
    ``[x, y, phi, theta_p, theta_1..4]`` and their rates (global frame), ``tau`` (4,); returns
    ``(qdd, lam)``, (8,) and the (4,) constraint forces (Lagrange multipliers).
    """
    Mq, cq, gq, E, Ac, Adq = numeric_functions().full_terms(np.asarray(q, float), np.asarray(qd, float), _pvec(params))
    kkt = np.zeros((12, 12))
    kkt[:8, :8] = Mq
    kkt[:8, 8:] = -Ac.T
    kkt[8:, :8] = Ac
    rhs = np.concatenate([E @ np.asarray(tau, float) - cq - gq, -Adq])
    sol = np.linalg.solve(kkt, rhs)
    return sol[:8], sol[8:]


def simulate_open_loop(x0, u, t_end, *, params=None, coriolis="projected", t_eval=None, rtol=1e-10, atol=1e-12,
                       plant=None, substeps=None):
    """Integrate the nonlinear model (11) under a constant torque: ``(t, x)``, (k,) and (k, 8).

    Parameters
    ----------
    x0 : (8,) array_like
        Initial state in the paper's order.
    u : (4,) array_like
        Constant wheel torques, N m.
    t_end : float
        Final time, s.
    coriolis : {"projected", "paper"}
        See :class:`Plant`.
    t_eval : (k,) array_like, optional
        Output times; default 201 points.
    rtol, atol : float
        Integrator tolerances (DOP853).
    plant : callable, optional
        A plant ``f(x, u)`` in the paper's state order (e.g. a :class:`Plant` with friction)
        integrated instead of (11) in ``(zeta, zeta')``; ``params`` and ``coriolis`` are then unused.
    substeps : int, optional
        Classical fixed-step RK4 with this many steps between consecutive output times
        instead of the adaptive DOP853.
    """
    _check_coriolis(coriolis)
    u = np.asarray(u, dtype=float)
    if plant is None:
        nf = numeric_functions()
        p = _pvec(params)
        Cfun = nf.coriolis_matrix if coriolis == "projected" else nf.paper_christoffel_C

        def rhs(t, s):
            z, zd = s[:4], s[4:]
            w = nf.input_map(z, p) @ u - Cfun(z, zd, p) @ zd - nf.gravity_vector(z, p)
            return np.concatenate([zd, np.linalg.solve(nf.mass_matrix(z, p), w)])

        s0 = np.concatenate(state_to_zeta(x0))
    else:
        def rhs(t, s):
            return plant(s, u)

        s0 = np.asarray(x0, dtype=float)
    t_eval = np.linspace(0.0, t_end, 201) if t_eval is None else np.asarray(t_eval, dtype=float)
    if substeps is None:
        sol = solve_ivp(rhs, (0.0, t_end), s0, method="DOP853", rtol=rtol, atol=atol, t_eval=t_eval)
        if not sol.success:
            raise RuntimeError(f"open-loop integration failed: {sol.message}")
        t, S = sol.t, sol.y.T
    else:
        if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
            raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
        grid = t_eval if t_eval[0] == 0.0 else np.concatenate([[0.0], t_eval])    # x0 is the state at t = 0
        s, S = s0, [s0]
        for t_a, t_b in zip(grid[:-1], grid[1:]):
            h = (t_b - t_a) / substeps
            for _ in range(substeps):
                k1 = rhs(t_a, s)
                k2 = rhs(t_a, s + 0.5 * h * k1)
                k3 = rhs(t_a, s + 0.5 * h * k2)
                k4 = rhs(t_a, s + h * k3)
                s = s + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            S.append(s)
        t, S = t_eval, S[len(grid) - len(t_eval):]
    if plant is not None:
        return t, np.array(S)
    return t, np.array([zeta_to_state(s[:4], s[4:]) for s in S])
