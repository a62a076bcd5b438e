"""Section II of the paper, symbolically: one function per equation, every parameter a symbol.

The steps of Section II: coordinates ``q = [x, y, phi, theta_p, theta_1..theta_4]`` (8)
(:func:`coordinates`); the Mecanum no-slip constraints (1) as a Pfaffian matrix over all eight
coordinates, ``A_c(q) = [M_4(phi), r_w I_4]`` (the paper's (4) prints only the four columns of
(2)) (:func:`constraint_matrix`) and its null-space basis, the inverse kinematics (2)
(:func:`null_space_basis`); angular (6) and linear (8) velocities, energies (5), (7), (9),
forces (10); the Lagrange equations (3) ``M_q q'' + C_q q' + g_q = E tau + A_c^T lambda``
(:func:`lagrange_equations`); and the projection by ``q' = Lambda zeta'`` to the reduced model
(11) ``M zeta'' + C zeta' + G = H tau`` with ``M = Lambda^T M_q Lambda``,
``C = Lambda^T (M_q Lambda' + C_q Lambda)``, ``G = Lambda^T g_q``, ``H = Lambda^T E``
(:func:`reduced_model`).

Departure: (11) takes C "using the Christoffel symbols of M(zeta)"; with nonholonomic
constraints that is not the reduced dynamics (it differs by a gyroscopic term in ``phi'``; both
make ``M' - 2C`` skew-symmetric, so only a trajectory with yaw tells them apart).  The
projection is used; the paper's form is :func:`paper_coriolis_matrix` (compared in the model
chapter).  Signs: ``b_x`` is the wheel axle (wheels at ``l_i b_x``, wheel 1 at +0.105 m); a
positive lean ``theta_p`` about ``b_x`` moves the centre of mass towards ``-b_y``; a positive
``tau_i`` accelerates wheel ``i`` about ``b_x`` and pushes the pendulum the other way.  sympy is
imported inside the functions, so importing :mod:`cmdlib.model` stays fast.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

from cmdlib.params import PARAM_NAMES, TABLE_I, RobotParams

__all__ = ["Coordinates", "SymbolicModel", "coordinates", "rotation_z", "rotation_x", "constraint_matrix",
           "null_space_basis", "angular_velocities", "linear_velocities", "kinetic_energy", "potential_energy",
           "generalised_force_map", "christoffel_matrix", "lagrange_equations", "reduced_model", "derive_symbolic",
           "generalised_force_balance", "paper_coriolis_matrix", "linearisation_terms", "constraint_drift",
           "reduced_model_expressions", "project_model"]


@dataclass(frozen=True)
class Coordinates:
    """The symbols of the derivation (sympy objects).

    Attributes
    ----------
    q, qd : (8,) sympy Matrix
        Generalised coordinates ``[x, y, phi, theta_p, theta_1..4]`` of (3) and their rates.
    zeta, zeta_dot : (4,) sympy Matrix
        Reduced coordinates ``[x, y, phi, theta_p]`` of (11) and their rates.
    tau : (4,) sympy Matrix
        Wheel torques.
    p : tuple of sympy Symbol
        Parameter symbols in the order of ``param_names``.
    param_names : tuple of str
        Names of ``p``: :data:`cmdlib.params.PARAM_NAMES` for the CMD (the default),
        :data:`cmdlib.params.TWIP_PARAM_NAMES` for the two-wheeled pendulum of
        :mod:`cmdlib.model.twip`, which reuses the functions of this module.

    The wheels are the coordinates after ``[x, y, phi, theta_p]``: four for the CMD, two for
    the TWIP, whose ``zeta_dot`` holds its three quasi-velocities (:mod:`cmdlib.model.twip`).
    """

    q: object
    qd: object
    zeta: object
    zeta_dot: object
    tau: object
    p: tuple
    param_names: tuple = PARAM_NAMES

    @property
    def wheel_angles(self) -> tuple:
        """``(theta_1, .., theta_n)``, the wheel angles."""
        return tuple(self.q[4:])

    @property
    def wheel_rates(self) -> tuple:
        """``(theta_1', .., theta_n')``."""
        return tuple(self.qd[4:])

    @property
    def wheel_offsets(self) -> tuple:
        """``(l_1, .., l_n)``: the symbols of the wheel offsets along ``b_x``."""
        return tuple(_param(self, f"l_{i + 1}") for i in range(len(self.wheel_angles)))


@dataclass(frozen=True)
class SymbolicModel:
    """Result of the symbolic derivation (sympy objects)."""

    q: object  # (8,) generalised coordinates of (3)
    qd: object  # (8,) and their velocities
    zeta: object  # (4,) reduced coordinates [x, y, phi, theta_p]
    zeta_dot: object  # (4,) and their velocities
    tau: object  # (4,) wheel torques
    p: tuple  # parameter symbols in the order of :data:`cmdlib.params.PARAM_NAMES`
    K: object  # kinetic energy (5)+(7) in (q, qd)
    U: object  # potential energy (9)
    M_q: object  # (8, 8) full inertia matrix
    C_q: object  # (8, 8) its Christoffel Coriolis matrix
    g_q: object  # (8,) full gravity vector dU/dq
    E: object  # (8, 4) generalised force map (10): Q = E tau
    # (4, 8) pfaffian constraint matrix over all eight coordinates (the paper's (4) with the wheel columns r_w I_4)
    A_c: object
    Lam: object  # (8, 4) null-space basis of A_c: q' = Lam zeta'
    M: object  # reduced model (11): M, C (4, 4), G (4,), H (4, 4)
    C: object
    G: object
    H: object


def coordinates() -> Coordinates:
    """The generalised coordinates ``q`` of (3), the reduced ``zeta`` of (11), torques, parameters."""
    import sympy as sp

    x, y, phi, th = sp.symbols("x y phi theta_p", real=True)
    th_w = sp.symbols("theta_1:5", real=True)
    xd, yd, phid, thd = sp.symbols("xdot ydot phidot theta_pdot", real=True)
    thd_w = sp.symbols("theta_1dot theta_2dot theta_3dot theta_4dot", real=True)
    tau = sp.Matrix(sp.symbols("tau_1:5", real=True))
    p = sp.symbols(" ".join(PARAM_NAMES), real=True)
    return Coordinates(
        q=sp.Matrix([x, y, phi, th, *th_w]), qd=sp.Matrix([xd, yd, phid, thd, *thd_w]),
        zeta=sp.Matrix([x, y, phi, th]), zeta_dot=sp.Matrix([xd, yd, phid, thd]), tau=tau, p=tuple(p),
    )


def _param(c: Coordinates, name: str):
    return c.p[c.param_names.index(name)]


def rotation_z(t):
    """Rotation about the third axis by ``t`` (``R_eb`` of Section II with ``t = phi``)."""
    import sympy as sp

    return sp.Matrix([[sp.cos(t), -sp.sin(t), 0], [sp.sin(t), sp.cos(t), 0], [0, 0, 1]])


def rotation_x(t):
    """Rotation about the first axis by ``t`` (``R_bp``, ``R_bw_i`` of Section II)."""
    import sympy as sp

    return sp.Matrix([[1, 0, 0], [0, sp.cos(t), -sp.sin(t)], [0, sp.sin(t), sp.cos(t)]])


def constraint_matrix(c: Coordinates):
    """The no-slip constraints (1) of all four wheels as the Pfaffian matrix of (3)-(4).

    Returns ``(M4, A_c)``: the (4, 4) matrix of (2) and (4), row ``i``
    ``[cos(alpha_i + phi) / sin(alpha_i), sin(alpha_i + phi) / sin(alpha_i), l_i, 0]``, and the (4, 8)
    ``[M4, r_w I_4]`` over all eight coordinates, ``A_c q' = 0`` being (1) row by row.
    """
    import sympy as sp

    phi = c.q[2]
    a, ll, r_w = c.p[0:4], c.p[4:8], _param(c, "r_w")
    M4 = sp.zeros(4, 4)
    for i in range(4):
        M4[i, 0] = sp.cos(a[i] + phi) / sp.sin(a[i])
        M4[i, 1] = sp.sin(a[i] + phi) / sp.sin(a[i])
        M4[i, 2] = ll[i]
    return M4, M4.row_join(r_w * sp.eye(4))


def null_space_basis(c: Coordinates, M4, A_c):
    """The inverse kinematics (2) as the null-space basis ``Lambda`` of ``A_c`` (``q' = Lambda zeta'``).

    ``theta_i' = -(1/r_w) M4 zeta'`` stacked under the identity; ``A_c Lambda = 0`` is
    checked symbolically.
    """
    import sympy as sp

    Lam = sp.eye(4).col_join(-M4 / _param(c, "r_w"))
    assert (A_c * Lam).applyfunc(sp.expand) == sp.zeros(4, 4)
    return Lam


def angular_velocities(c: Coordinates):
    """Angular velocities (6) of the pendulum and the wheels, each in its own frame.

    ``omega_p = R_bp^T omega_b + theta_p' p_x`` with ``omega_b = phi' b_z``, and the list of
    ``R_bw_i^T omega_b + theta_i' w_x`` for wheels 1..4, each (3,).
    """
    import sympy as sp

    omega_b = sp.Matrix([0, 0, c.qd[2]])
    omega_p = rotation_x(c.q[3]).T * omega_b + sp.Matrix([c.qd[3], 0, 0])
    omega_w = [rotation_x(th).T * omega_b + sp.Matrix([thd, 0, 0]) for th, thd in zip(c.wheel_angles, c.wheel_rates)]
    return omega_p, omega_w


def linear_velocities(c: Coordinates, omega_p, omega_w):
    """Centre-of-mass velocities (8) of the pendulum and the wheels, each in its own frame.

    ``v_p = R_bp^T R_eb^T [x', y', 0]^T + omega_p x h_p p_z`` and the list of
    ``R_bw_i^T R_eb^T [x', y', 0]^T + omega_w_i x l_i w_x``, each (3,).
    """
    import sympy as sp

    R_eb = rotation_z(c.q[2])
    v_E = sp.Matrix([c.qd[0], c.qd[1], 0])
    v_p = rotation_x(c.q[3]).T * R_eb.T * v_E + omega_p.cross(sp.Matrix([0, 0, _param(c, "h_p")]))
    v_w = [rotation_x(th).T * R_eb.T * v_E + om.cross(sp.Matrix([l_i, 0, 0]))
           for th, om, l_i in zip(c.wheel_angles, omega_w, c.wheel_offsets)]
    return v_p, v_w


def _reduce_trig(c: Coordinates, e):
    """Cheap trigonometric reduction: expand, ``sin^2 -> 1 - cos^2`` for every angle, expand."""
    import sympy as sp

    e = sp.expand(e)
    e = e.subs({sp.sin(v) ** 2: 1 - sp.cos(v) ** 2 for v in (c.q[2], c.q[3], *c.wheel_angles)})
    return sp.expand(e)


def kinetic_energy(c: Coordinates):
    """Kinetic energy ``K = K_r + K_t``: rotational (5) plus translational (7), from (6) and (8)."""
    import sympy as sp

    half = sp.Rational(1, 2)
    m_p, m_w = _param(c, "m_p"), _param(c, "m_w")
    I_p = sp.diag(_param(c, "I_px"), _param(c, "I_py"), _param(c, "I_pz"))
    I_w = sp.diag(_param(c, "I_wx"), _param(c, "I_wyz"), _param(c, "I_wyz"))
    omega_p, omega_w = angular_velocities(c)
    v_p, v_w = linear_velocities(c, omega_p, omega_w)
    K = half * (omega_p.T * I_p * omega_p)[0] + half * m_p * (v_p.T * v_p)[0]
    for om, v in zip(omega_w, v_w):
        K += half * (om.T * I_w * om)[0] + half * m_w * (v.T * v)[0]
    return _reduce_trig(c, K)


def potential_energy(c: Coordinates):
    """Potential energy (9): ``U = m_p g h_p cos(theta_p)``."""
    import sympy as sp

    return _param(c, "m_p") * _param(c, "g") * _param(c, "h_p") * sp.cos(c.q[3])


def generalised_force_map(c: Coordinates):
    """Generalised forces (10) as ``Q = E tau``: each motor drives its wheel, reacted on the pendulum.

    ``E`` is ``len(q) x n`` for ``n`` wheels (8 x 4 for the CMD).
    """
    import sympy as sp

    n = len(c.wheel_angles)
    E = sp.zeros(len(c.q), n)
    for i in range(n):
        E[3, i] = -1
        E[4 + i, i] = 1
    return E


def christoffel_matrix(Mm, coords, vels):
    """Coriolis matrix from the Christoffel symbols of the inertia matrix ``Mm`` (sympy).

    ``C_ij = sum_k (1/2) (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i) q_k'``, which makes
    ``M' - 2C`` skew-symmetric (used by (3) and by the paper's wording of (11)).
    """
    import sympy as sp

    n = len(coords)
    dM = [Mm.diff(v) for v in coords]
    C = sp.zeros(n, n)
    for i in range(n):
        for j in range(n):
            s = 0
            for k in range(n):
                s += sp.Rational(1, 2) * (dM[k][i, j] + dM[j][i, k] - dM[i][j, k]) * vels[k]
            C[i, j] = s
    return C


def lagrange_equations(c: Coordinates, K, U):
    """The Euler-Lagrange equations (3) of ``L = K - U`` in matrix form.

    Returns ``(M_q, C_q, g_q)``: the (8, 8) inertia matrix (the Hessian of ``K`` in ``q'``), its
    (8, 8) Christoffel Coriolis matrix and the (8,) ``dU/dq``; (3) reads
    ``M_q q'' + C_q q' + g_q = E tau + A_c^T lambda``.
    """
    import sympy as sp

    M_q = sp.hessian(K, c.qd).applyfunc(lambda e: _reduce_trig(c, e))
    C_q = christoffel_matrix(M_q, list(c.q), list(c.qd))
    g_q = sp.Matrix([U]).jacobian(c.q).T
    return M_q, C_q, g_q


def reduced_model(c: Coordinates, M_q, C_q, g_q, E, Lam):
    """The reduced model (11): (3) pre-multiplied by ``Lambda^T`` with ``q' = Lambda zeta'``.

    Every rate of ``q`` that is not one of ``zeta_dot`` is replaced by its row of
    ``Lambda zeta_dot`` (the wheel rates of the CMD; for the TWIP also ``x'``, ``y'``).
    ``Lambda`` may depend on the configuration only through ``phi``, as for (1) and for the
    TWIP's constraints, so ``Lambda' = dLambda/dphi phi'``.  Returns ``M, C, G, H``:
    ``Lambda^T M_q Lambda``, ``Lambda^T (M_q Lambda' + C_q Lambda)`` (the projected ``C``, see the
    module docstring), ``Lambda^T g_q``, ``Lambda^T E``.
    """
    assert not Lam.free_symbols & (set(c.q) - {c.q[2]}), "Lambda must depend on q through phi only"
    sub_qd = {v: e for v, e in zip(c.qd, list(Lam * c.zeta_dot)) if v != e}
    Lam_dot = Lam.diff(c.q[2]) * c.qd[2]
    reduce = functools.partial(_reduce_trig, c)
    M = (Lam.T * M_q * Lam).applyfunc(reduce)
    C = (Lam.T * (M_q * Lam_dot + C_q.subs(sub_qd) * Lam)).applyfunc(reduce)
    G = (Lam.T * g_q).applyfunc(reduce)
    H = (Lam.T * E).applyfunc(reduce)
    return M, C, G, H


def project_model(c: Coordinates, constraints) -> SymbolicModel:
    """Energies, forces and Lagrange equations (3)-(10) of ``c``, projected to (11) by
    ``constraints(c) -> (A_c, Lambda)`` (the CMD's (1) here, the TWIP's in :mod:`cmdlib.model.twip`)."""
    K = kinetic_energy(c)
    U = potential_energy(c)
    M_q, C_q, g_q = lagrange_equations(c, K, U)
    E = generalised_force_map(c)
    A_c, Lam = constraints(c)
    M, C, G, H = reduced_model(c, M_q, C_q, g_q, E, Lam)
    return SymbolicModel(q=c.q, qd=c.qd, zeta=c.zeta, zeta_dot=c.zeta_dot, tau=c.tau, p=c.p, K=K, U=U,
                         M_q=M_q, C_q=C_q, g_q=g_q, E=E, A_c=A_c, Lam=Lam, M=M, C=C, G=G, H=H)


def _cmd_constraints(c: Coordinates):
    M4, A_c = constraint_matrix(c)
    return A_c, null_space_basis(c, M4, A_c)


@functools.lru_cache(maxsize=1)
def derive_symbolic() -> SymbolicModel:
    """Derive the CMD model of Section II symbolically (equations (1)-(11)), in a few seconds.

    The reduced Coriolis matrix is obtained by projecting the full eight-coordinate equations
    onto the constraint null space, not as the Christoffel matrix of the reduced ``M`` (see the
    module docstring).
    """
    return project_model(coordinates(), _cmd_constraints)


def generalised_force_balance(sm: SymbolicModel):
    """``w = H tau - C zeta' - G``, the right-hand side of (11) solved as ``M zeta'' = w``."""
    return sm.H * sm.tau - sm.C * sm.zeta_dot - sm.G


def paper_coriolis_matrix(sm: SymbolicModel):
    """``C`` as the paper's wording of (11) reads: the Christoffel matrix of the reduced ``M``.

    Not the reduced dynamics of the nonholonomic system (see the module docstring).
    """
    return christoffel_matrix(sm.M, list(sm.zeta), list(sm.zeta_dot))


def linearisation_terms(sm: SymbolicModel):
    """``M(0)`` and the Jacobians of ``w`` at upright rest, for the linearisation of (11) (Section III).

    ``M0, dw_dzeta, dw_dzeta_dot, dw_dtau``, (4, 4) each, at ``zeta = zeta' = tau = 0``.
    """
    w = generalised_force_balance(sm)
    zero = {s: 0 for s in list(sm.zeta) + list(sm.zeta_dot) + list(sm.tau)}
    return (sm.M.subs(zero), w.jacobian(sm.zeta).subs(zero), w.jacobian(sm.zeta_dot).subs(zero),
            w.jacobian(sm.tau).subs(zero))


def constraint_drift(sm: SymbolicModel):
    """``A_c' q'``: the time derivative of the constraints (1) along ``q'`` (for the full model (3))."""
    return (sm.A_c.diff(sm.q[2]) * sm.qd[2]) * sm.qd


def reduced_model_expressions(params: RobotParams | None = None, *, digits: int = 4, latex: bool = False):
    r"""The reduced model (11) as sympy matrices with parameter values substituted.

    For display: ``M(zeta)``, ``G(zeta)``, ``H(zeta)`` with the Table I values (or
    ``params``), trigonometrically simplified and rounded to ``digits`` significant figures:
    ``{"M": (4, 4), "G": (4, 1), "H": (4, 4)}`` in ``zeta = [x, y, phi, theta_p]``.

    Parameters
    ----------
    params : RobotParams, optional
    digits : int
    latex : bool
        Return each matrix as one LaTeX equation, ``"M(\zeta) = \begin{bmatrix} ... \end{bmatrix}"``
        (rows separated by ``\\``), ready for ``IPython.display.Math``, instead of the sympy
        matrix; ``s_a`` and ``c_a`` stand for ``sin a`` and ``cos a``.
    """
    import sympy as sp

    sm = derive_symbolic()
    pr = params if params is not None else TABLE_I
    vals = dict(zip(sm.p, [sp.nsimplify(v, [sp.pi]) if i < 4 else v for i, v in enumerate(pr.as_vector())]))

    def clean(e):
        e = sp.trigsimp(sp.expand_trig(e.subs(vals)))
        e = e.xreplace({n: (0 if abs(n) < 1e-12 else n) for n in e.atoms(sp.Float)})
        return sp.N(e, digits)

    matrices = {"M": sm.M.applyfunc(clean), "G": sm.G.applyfunc(clean), "H": sm.H.applyfunc(clean)}
    return {k: _matrix_latex(k, m) for k, m in matrices.items()} if latex else matrices


def _matrix_latex(name: str, matrix) -> str:
    r"""``name(\zeta) = [...]`` with ``s_a``, ``c_a`` for ``sin a``, ``cos a`` (narrow enough for a page)."""
    import sympy as sp

    names = {"theta_p": r"\theta_p", "phi": r"\phi"}
    short = {}
    for f in sorted(matrix.atoms(sp.sin, sp.cos), key=sp.default_sort_key):
        arg = sp.latex(f.args[0], symbol_names={s: names.get(s.name, s.name) for s in f.free_symbols})
        short[f] = sp.Symbol(f"{'s' if f.func is sp.sin else 'c'}{len(short)}")
        names[short[f].name] = f"{'s' if f.func is sp.sin else 'c'}_{{{arg}}}"
    compact = matrix.xreplace(short)
    return rf"{name}(\zeta) = " + sp.latex(compact, mat_str="bmatrix", mat_delim="", symbol_names={
        s: names.get(s.name, s.name) for s in compact.free_symbols})
