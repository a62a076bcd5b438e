"""Section II: the Collinear Mecanum Drive model, derived symbolically.

The derivation follows the paper's Section II step by step, with every robot
parameter kept symbolic so that one derivation serves every parameter value:

1. generalised coordinates ``q = [x, y, phi, theta_p, theta_1..theta_4]`` (8);
2. the Mecanum no-slip constraints (1) as a Pfaffian matrix over **all eight**
   coordinates, ``A_c(q) = [M_4(phi), r_w I_4]`` (the paper's (4) prints only the
   four columns of (2): the wheel columns ``r_w I_4`` are needed too);
3. kinetic energies (5)-(8), potential (9), generalised forces (10) with the
   motor counter-torque on the pendulum;
4. the full eight-coordinate Lagrange equations
   ``M_q(q) q'' + C_q(q, q') q' + g_q(q) = E tau + A_c^T lambda`` (3) with ``C_q``
   from the Christoffel symbols of ``M_q``;
5. elimination of ``lambda`` by the null-space basis ``Lambda(zeta)`` of ``A_c``
   (``q' = Lambda zeta'``, ``A_c Lambda = 0``), giving the reduced model (11)
   ``M(zeta) zeta'' + C(zeta, zeta') zeta' + G(zeta) = H(zeta) tau`` with
   ``M = Lambda^T M_q Lambda``, ``C = Lambda^T (M_q Lambda' + C_q Lambda)``,
   ``G = Lambda^T g_q``, ``H = Lambda^T E``.

Departure from the paper's text: (11) says C is "chosen using the Christoffel
symbols of M(zeta)". Because the constraints (1) are nonholonomic that C is not
the reduced dynamics: the projection above differs from it by a gyroscopic term
proportional to ``phi'`` (both make ``M' - 2C`` skew-symmetric, so energy and the
linearisation cannot tell them apart; a trajectory with yaw can). The projected
form is used; the paper's form is available as :func:`paper_christoffel_C` for
comparison.

Sign conventions: ``b_x`` is the wheel axle (the wheels sit at ``l_i b_x``);
``theta_p`` is a rotation of the pendulum about ``b_x``, so a positive lean moves
the centre of mass towards ``-b_y``; wheel 1 is at ``l_1 = +0.105 m``; positive
``tau_i`` accelerates wheel ``i`` positively about ``b_x`` and pushes the
pendulum the other way.

The derivation takes a few seconds; the generated numeric functions are written
once to ``data/cache/model/<hash>.py`` (the hash covers this file's source and
the sympy version) and imported from there afterwards.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import os
import pathlib
from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dgesv as _dgesv

from .params import PARAM_NAMES, RobotParams


def _gesv(M, w):
    """Solve ``M x = w`` (4 x 4) with LAPACK's dgesv; returns ``(x, info)``."""
    _, _, x, info = _dgesv(M, w)
    return x, info

__all__ = [
    "STATE_NAMES",
    "INPUT_NAMES",
    "SymbolicModel",
    "derive_symbolic",
    "numeric_functions",
    "Plant",
    "plant",
    "linearise",
    "discretise",
    "inverse_kinematics",
    "mass_matrix",
    "coriolis_matrix",
    "paper_christoffel_C",
    "gravity_vector",
    "input_map",
    "energy",
    "state_to_zeta",
    "zeta_to_state",
    "full_model_accelerations",
    "simulate_open_loop",
    "reduced_model_expressions",
]

#: Paper's state order (Section III): body-frame velocities v_x, v_y.
STATE_NAMES = ("x", "y", "phi", "theta_p", "v_x", "v_y", "phi_dot", "theta_p_dot")
#: Wheel torques tau_1..tau_4.
INPUT_NAMES = ("tau_1", "tau_2", "tau_3", "tau_4")


# ----------------------------------------------------------------------------
# Symbolic derivation
# ----------------------------------------------------------------------------
@dataclass(frozen=True)
class SymbolicModel:
    """Result of the symbolic derivation (sympy objects).

    Attributes
    ----------
    q, qd : (8,) sympy Matrix
        Generalised coordinates and velocities of (3).
    zeta, zeta_dot : (4,) sympy Matrix
        Reduced coordinates ``[x, y, phi, theta_p]`` and velocities.
    tau : (4,) sympy Matrix
        Wheel torques.
    p : tuple of sympy Symbol
        Parameter symbols in the order of :data:`cmdlib.params.PARAM_NAMES`.
    K, U : sympy Expr
        Kinetic energy (5)+(7) and potential energy (9) in ``(q, qd)``.
    M_q, C_q : (8, 8) sympy Matrix
        Full inertia matrix and Christoffel Coriolis matrix.
    g_q : (8,) sympy Matrix
        Full gravity vector ``dU/dq``.
    E : (8, 4) sympy Matrix
        Generalised force map (10): ``Q = E tau``.
    A_c : (4, 8) sympy Matrix
        Pfaffian constraint matrix over all eight coordinates (the paper's (4)
        with the wheel columns ``r_w I_4``).
    Lam : (8, 4) sympy Matrix
        Null-space basis of ``A_c``: ``q' = Lam zeta'``.
    M, C, G, H : sympy Matrix
        Reduced model (11): (4, 4), (4, 4), (4,), (4, 4).
    """

    q: object
    qd: object
    zeta: object
    zeta_dot: object
    tau: object
    p: tuple
    K: object
    U: object
    M_q: object
    C_q: object
    g_q: object
    E: object
    A_c: object
    Lam: object
    M: object
    C: object
    G: object
    H: object


def _christoffel_matrix(Mm, coords, vels):
    """Coriolis matrix from the Christoffel symbols of ``Mm`` (sympy)."""
    import sympy as sp

    n = len(coords)
    dM = [Mm.diff(c) for c in coords]
    C = sp.zeros(n, n)
    for i in range(n):
        for j in range(n):
            s = 0
            for k in range(n):
                s += sp.Rational(1, 2) * (dM[k][i, j] + dM[j][i, k] - dM[i][j, k]) * vels[k]
            C[i, j] = s
    return C


@functools.lru_cache(maxsize=1)
def derive_symbolic() -> SymbolicModel:
    """Derive the CMD model of Section II symbolically (eqs. (1)-(11)).

    Returns
    -------
    SymbolicModel
        All intermediate and final symbolic objects; see the class docstring.

    Notes
    -----
    Takes a few seconds. The reduced Coriolis matrix is obtained by projecting
    the full eight-coordinate equations onto the constraint null space, not as
    the Christoffel matrix of the reduced ``M`` (see the module docstring).
    """
    import sympy as sp

    x, y, phi, th = sp.symbols("x y phi theta_p", real=True)
    th_w = sp.symbols("theta_1:5", real=True)
    xd, yd, phid, thd = sp.symbols("xdot ydot phidot theta_pdot", real=True)
    thd_w = sp.symbols("theta_1dot theta_2dot theta_3dot theta_4dot", real=True)
    tau = sp.Matrix(sp.symbols("tau_1:5", real=True))
    p = sp.symbols(" ".join(PARAM_NAMES), real=True)
    a = p[0:4]
    ll = p[4:8]
    r_w, m_p, m_w, I_px, I_py, I_pz, I_wx, I_wyz, h_p, g = p[8:]

    q = sp.Matrix([x, y, phi, th, *th_w])
    qd = sp.Matrix([xd, yd, phid, thd, *thd_w])

    def Rz(t):
        return sp.Matrix([[sp.cos(t), -sp.sin(t), 0], [sp.sin(t), sp.cos(t), 0], [0, 0, 1]])

    def Rx(t):
        return sp.Matrix([[1, 0, 0], [0, sp.cos(t), -sp.sin(t)], [0, sp.sin(t), sp.cos(t)]])

    R_eb = Rz(phi)
    R_bp = Rx(th)
    v_E = sp.Matrix([xd, yd, 0])
    omega_b = sp.Matrix([0, 0, phid])
    # (6): angular velocities in the body-fixed frames
    omega_p = R_bp.T * omega_b + sp.Matrix([thd, 0, 0])
    # (8): pendulum centre-of-mass velocity in P
    v_p = R_bp.T * R_eb.T * v_E + omega_p.cross(sp.Matrix([0, 0, h_p]))
    I_p = sp.diag(I_px, I_py, I_pz)
    I_w = sp.diag(I_wx, I_wyz, I_wyz)
    K = sp.Rational(1, 2) * (omega_p.T * I_p * omega_p)[0] + sp.Rational(1, 2) * m_p * (v_p.T * v_p)[0]
    for i in range(4):
        R_bw = Rx(th_w[i])
        omega_w = R_bw.T * omega_b + sp.Matrix([thd_w[i], 0, 0])
        v_w = R_bw.T * R_eb.T * v_E + omega_w.cross(sp.Matrix([ll[i], 0, 0]))
        K += sp.Rational(1, 2) * (omega_w.T * I_w * omega_w)[0] + sp.Rational(1, 2) * m_w * (v_w.T * v_w)[0]
    U = m_p * g * h_p * sp.cos(th)  # (9)

    def reduce(e):
        # cheap trigonometric reduction: sin^2 -> 1 - cos^2 for every angle
        e = sp.expand(e)
        e = e.subs({sp.sin(v) ** 2: 1 - sp.cos(v) ** 2 for v in (phi, th, *th_w)})
        return sp.expand(e)

    K = reduce(K)
    M_q = sp.hessian(K, qd).applyfunc(reduce)
    C_q = _christoffel_matrix(M_q, list(q), list(qd))
    g_q = sp.Matrix([U]).jacobian(q).T
    # (10): motor torques act on the wheels and, reacted, on the pendulum
    E = sp.zeros(8, 4)
    for i in range(4):
        E[3, i] = -1
        E[4 + i, i] = 1
    # (1)/(4) over all eight coordinates
    M4 = sp.zeros(4, 4)
    for i in range(4):
        M4[i, 0] = sp.cos(a[i] + phi) / sp.sin(a[i])
        M4[i, 1] = sp.sin(a[i] + phi) / sp.sin(a[i])
        M4[i, 2] = ll[i]
    A_c = M4.row_join(r_w * sp.eye(4))
    Lam = sp.eye(4).col_join(-M4 / r_w)  # (2): theta_i' = -(1/r_w) M4 zeta'
    assert (A_c * Lam).applyfunc(sp.expand) == sp.zeros(4, 4)

    zeta = sp.Matrix([x, y, phi, th])
    zeta_dot = sp.Matrix([xd, yd, phid, thd])
    sub_qd = dict(zip(thd_w, list(Lam[4:, :] * zeta_dot)))
    Lam_dot = Lam.diff(phi) * phid
    M_red = (Lam.T * M_q * Lam).applyfunc(reduce)
    C_q_red = C_q.subs(sub_qd)
    C_red = (Lam.T * (M_q * Lam_dot + C_q_red * Lam)).applyfunc(reduce)
    G_red = (Lam.T * g_q).applyfunc(reduce)
    H_red = (Lam.T * E).applyfunc(reduce)
    return SymbolicModel(
        q=q, qd=qd, zeta=zeta, zeta_dot=zeta_dot, tau=tau, p=tuple(p), K=K, U=U,
        M_q=M_q, C_q=C_q, g_q=g_q, E=E, A_c=A_c, Lam=Lam,
        M=M_red, C=C_red, G=G_red, H=H_red,
    )


# ----------------------------------------------------------------------------
# Code generation and on-disk cache of the numeric functions
# ----------------------------------------------------------------------------
def _cache_dir() -> pathlib.Path:
    env = os.environ.get("CMDLIB_CACHE_DIR")
    root = pathlib.Path(env) if env else pathlib.Path(__file__).resolve().parent.parent / "data" / "cache"
    return root / "model"


def _derivation_hash() -> str:
    import sympy

    src = pathlib.Path(__file__).read_bytes()
    return hashlib.sha256(src + sympy.__version__.encode()).hexdigest()[:16]


def _generate_source(sm: SymbolicModel) -> str:
    """Python source of the numeric model functions (scalar ``math`` code, CSE)."""
    import sympy as sp
    from sympy.printing.pycode import PythonCodePrinter

    printer = PythonCodePrinter({"fully_qualified_modules": True, "standard": "python3"})
    zeta, zd, tau = list(sm.zeta), list(sm.zeta_dot), list(sm.tau)
    p = list(sm.p)
    q, qd = list(sm.q), list(sm.qd)

    def emit_outputs(outputs, reduced):
        """One ``numpy`` array expression per (shape, exprs) output, from the CSE-reduced list."""
        outs, k = [], 0
        for shape, exprs in outputs:
            vals = [printer.doprint(e) for e in reduced[k:k + len(exprs)]]
            k += len(exprs)
            outs.append(f"_np.array([{', '.join(vals)}], dtype=float).reshape({shape})")
        return outs

    def func(name, args, outputs, doc):
        """outputs: list of (shape, flat sympy exprs)."""
        flat = []
        for _, exprs in outputs:
            flat.extend(exprs)
        repl, reduced = sp.cse(flat, symbols=sp.numbered_symbols("_t"), optimizations="basic")
        lines = [f"def {name}({', '.join(a for a, _ in args)}):", f'    """{doc}"""']
        for aname, syms in args:
            if syms:
                lines.append(f"    {', '.join(printer.doprint(s) for s in syms)}, = {aname}")
        for s, e in repl:
            lines.append(f"    {printer.doprint(s)} = {printer.doprint(e)}")
        outs = emit_outputs(outputs, reduced)
        lines.append(f"    return ({', '.join(outs)},)" if len(outs) > 1 else f"    return {outs[0]}")
        return "\n".join(lines)

    def split_func(name, state_args, outputs, doc):
        """Two functions: ``<name>_pre(p)`` computes every parameter-only subexpression once,
        ``<name>_fast(*state_args, pre)`` the rest (the plant calls it at every evaluation)."""
        flat = []
        for _, exprs in outputs:
            flat.extend(exprs)
        repl, reduced = sp.cse(flat, symbols=sp.numbered_symbols("_t"), optimizations="basic")
        known = set(p)
        pre_syms, rest = [], []
        for sym, e in repl:
            if e.free_symbols <= known:
                pre_syms.append((sym, e))
                known.add(sym)
            else:
                rest.append((sym, e))
        pre_names = [printer.doprint(v) for v in p] + [printer.doprint(v) for v, _ in pre_syms]
        lines = [f"def {name}_pre(p):", f'    """Parameter-only subexpressions of {name}_fast."""',
                 f"    {', '.join(printer.doprint(v) for v in p)}, = p"]
        for sym, e in pre_syms:
            lines.append(f"    {printer.doprint(sym)} = {printer.doprint(e)}")
        lines.append(f"    return ({', '.join(pre_names)},)")
        lines += ["", "", f"def {name}_fast({', '.join(a for a, _ in state_args)}, pre):", f'    """{doc}"""']
        for aname, syms in state_args:
            lines.append(f"    {', '.join(printer.doprint(v) for v in syms)}, = {aname}")
        lines.append(f"    {', '.join(pre_names)}, = pre")
        for sym, e in rest:
            lines.append(f"    {printer.doprint(sym)} = {printer.doprint(e)}")
        outs = emit_outputs(outputs, reduced)
        lines.append(f"    return ({', '.join(outs)},)")
        return "\n".join(lines)

    M_red, C_red, G_red, H_red = sm.M, sm.C, sm.G, sm.H
    w_vec = H_red * sm.tau - C_red * sm.zeta_dot - G_red
    C_paper = _christoffel_matrix(M_red, zeta, zd)
    J_w_zeta = w_vec.jacobian(sm.zeta)
    J_w_zd = w_vec.jacobian(sm.zeta_dot)
    J_w_tau = w_vec.jacobian(sm.tau)
    zero = {s: 0 for s in zeta + zd + tau}
    # Full eight-coordinate model (3) with multipliers, for verification.
    Adot_qd = (sm.A_c.diff(q[2]) * qd[2]) * sm.qd
    cq_vec = sm.C_q * sm.qd

    parts = [
        '"""Generated by cmdlib.model from the symbolic derivation. Do not edit."""',
        "import math",
        "import numpy as _np",
        "",
        func("reduced_terms", [("zeta", zeta), ("zeta_dot", zd), ("tau", tau), ("p", p)],
             [((4, 4), list(M_red)), ((4,), list(w_vec))],
             "M(zeta) (4,4) and w = H tau - C zeta_dot - G (4,) of (11)."),
        split_func("reduced_terms", [("zeta", zeta), ("zeta_dot", zd), ("tau", tau)],
                   [((4, 4), list(M_red)), ((4,), list(w_vec))],
                   "M(zeta) and w of (11) with the parameter-only work done by reduced_terms_pre."),
        func("mass_matrix", [("zeta", zeta), ("p", p)], [((4, 4), list(M_red))], "M(zeta) of (11)."),
        func("coriolis_matrix", [("zeta", zeta), ("zeta_dot", zd), ("p", p)], [((4, 4), list(C_red))],
             "Projected C(zeta, zeta_dot) of (11)."),
        func("paper_christoffel_C", [("zeta", zeta), ("zeta_dot", zd), ("p", p)], [((4, 4), list(C_paper))],
             "Christoffel matrix of the reduced M (the paper's sentence; not the reduced dynamics)."),
        func("gravity_vector", [("zeta", zeta), ("p", p)], [((4,), list(G_red))], "G(zeta) of (11)."),
        func("input_map", [("zeta", zeta), ("p", p)], [((4, 4), list(H_red))], "H(zeta) of (11)."),
        func("potential", [("zeta", zeta), ("p", p)], [((1,), [sm.U])], "U of (9)."),
        func("linear_terms", [("p", p)],
             [((4, 4), list(M_red.subs(zero))), ((4, 4), list(J_w_zeta.subs(zero))),
              ((4, 4), list(J_w_zd.subs(zero))), ((4, 4), list(J_w_tau.subs(zero)))],
             "M(0) and the symbolic Jacobians dw/dzeta, dw/dzeta_dot, dw/dtau at upright rest."),
        func("full_terms", [("q", q), ("qd", qd), ("p", p)],
             [((8, 8), list(sm.M_q)), ((8,), list(cq_vec)), ((8,), list(sm.g_q)),
              ((8, 4), list(sm.E)), ((4, 8), list(sm.A_c)), ((4,), list(Adot_qd))],
             "Full eight-coordinate model (3): M_q, C_q qd, g_q, E, A_c, dA_c/dt qd."),
    ]
    return "\n\n".join(parts) + "\n"


@functools.lru_cache(maxsize=1)
def numeric_functions():
    """The generated numeric model functions, from the on-disk cache.

    Returns
    -------
    module
        A module with ``reduced_terms``, ``mass_matrix``, ``coriolis_matrix``,
        ``paper_christoffel_C``, ``gravity_vector``, ``input_map``, ``potential``,
        ``linear_terms`` and ``full_terms``; each takes the parameter vector
        :meth:`cmdlib.params.RobotParams.as_vector` as its last argument.

    Notes
    -----
    The first call derives and writes ``data/cache/model/<hash>.py`` atomically
    (a few seconds); later calls import it. Set ``CMDLIB_CACHE_DIR`` to move the
    cache.
    """
    d = _cache_dir()
    path = d / f"cmd_model_{_derivation_hash()}.py"
    if not path.exists():
        src = _generate_source(derive_symbolic())
        from .cache import _atomic_write

        d.mkdir(parents=True, exist_ok=True)
        _atomic_write(path, lambda fh: fh.write(src.encode()))
    spec = importlib.util.spec_from_file_location(f"cmdlib_generated_{path.stem}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _pvec(params):
    return (params if params is not None else RobotParams()).as_vector()


# ----------------------------------------------------------------------------
# State conversions
# ----------------------------------------------------------------------------
def state_to_zeta(x):
    """Split a state into ``zeta`` and global ``zeta_dot``.

    Parameters
    ----------
    x : (8,) array_like
        State ``[x, y, phi, theta_p, v_x, v_y, phi_dot, theta_p_dot]`` with body-frame
        velocities.

    Returns
    -------
    zeta, zeta_dot : (4,) ndarray
        ``[x, y, phi, theta_p]`` and ``[x', y', phi', theta_p']`` (global frame).
    """
    x = np.asarray(x, dtype=float)
    c, s = np.cos(x[2]), np.sin(x[2])
    zd = np.array([c * x[4] - s * x[5], s * x[4] + c * x[5], x[6], x[7]])
    return x[:4].copy(), zd


def zeta_to_state(zeta, zeta_dot):
    """Inverse of :func:`state_to_zeta`.

    Parameters
    ----------
    zeta, zeta_dot : (4,) array_like

    Returns
    -------
    x : (8,) ndarray
    """
    zeta = np.asarray(zeta, dtype=float)
    zd = np.asarray(zeta_dot, dtype=float)
    c, s = np.cos(zeta[2]), np.sin(zeta[2])
    return np.array([*zeta, c * zd[0] + s * zd[1], -s * zd[0] + c * zd[1], zd[2], zd[3]])


# ----------------------------------------------------------------------------
# Numeric model
# ----------------------------------------------------------------------------
def mass_matrix(zeta, params=None):
    """Inertia matrix ``M(zeta)`` of (11).

    Parameters
    ----------
    zeta : (4,) array_like
    params : RobotParams, optional
        Table I when omitted.

    Returns
    -------
    M : (4, 4) ndarray
    """
    return numeric_functions().mass_matrix(np.asarray(zeta, float), _pvec(params))


def coriolis_matrix(zeta, zeta_dot, params=None):
    """Reduced Coriolis matrix ``C(zeta, zeta_dot)`` of (11), by projection.

    Parameters
    ----------
    zeta, zeta_dot : (4,) array_like
    params : RobotParams, optional

    Returns
    -------
    C : (4, 4) ndarray
        Satisfies ``M' - 2C`` skew-symmetric.
    """
    return numeric_functions().coriolis_matrix(np.asarray(zeta, float), np.asarray(zeta_dot, float), _pvec(params))


def paper_christoffel_C(zeta, zeta_dot, params=None):
    """The Christoffel matrix of the reduced ``M(zeta)`` (the paper's wording of (11)).

    Not the reduced dynamics of the nonholonomic system; kept for comparison.

    Parameters
    ----------
    zeta, zeta_dot : (4,) array_like
    params : RobotParams, optional

    Returns
    -------
    C : (4, 4) ndarray
    """
    return numeric_functions().paper_christoffel_C(
        np.asarray(zeta, float), np.asarray(zeta_dot, float), _pvec(params)
    )


def gravity_vector(zeta, params=None):
    """Gravity vector ``G(zeta)`` of (11).

    Parameters
    ----------
    zeta : (4,) array_like
    params : RobotParams, optional

    Returns
    -------
    G : (4,) ndarray
    """
    return numeric_functions().gravity_vector(np.asarray(zeta, float), _pvec(params))


def input_map(zeta, params=None):
    """Input map ``H(zeta)`` of (11): generalised forces ``H tau``.

    Parameters
    ----------
    zeta : (4,) array_like
    params : RobotParams, optional

    Returns
    -------
    H : (4, 4) ndarray
        Rank 3: the torque pattern ``(1, -l_1/l_2, l_1/l_2, -1)`` moves nothing.
    """
    return numeric_functions().input_map(np.asarray(zeta, float), _pvec(params))


def energy(x, params=None):
    """Total mechanical energy ``K + U`` at state ``x``.

    Parameters
    ----------
    x : (8,) array_like
        State in the paper's order.
    params : RobotParams, optional

    Returns
    -------
    float
    """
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
        if coriolis not in ("projected", "paper"):
            raise ValueError(f"coriolis must be 'projected' or 'paper', got {coriolis!r}")
        self.params = params if params is not None else RobotParams()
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
        """State derivative.

        Parameters
        ----------
        x : (8,) array_like
        u : (4,) array_like
            Wheel torques, N m.

        Returns
        -------
        xdot : (8,) ndarray
        """
        x0, y0, phi, th, vx, vy, phid, thd = x
        c, s = np.cos(phi), np.sin(phi)
        zd = (c * vx - s * vy, s * vx + c * vy, phid, thd)
        M, w = self._terms((x0, y0, phi, th), zd, u, self._p)
        if self.generalised_force is not None:
            w = w + self.generalised_force(np.array([x0, y0, phi, th]), np.array(zd), u)
        zdd, info = _gesv(M, w)  # LAPACK directly: np.linalg.solve costs 5x more at 4 x 4
        if info != 0:
            raise np.linalg.LinAlgError(f"singular mass matrix M(zeta) at theta_p = {th!r} (dgesv info {info})")
        return np.array([
            zd[0], zd[1], phid, thd,
            c * zdd[0] + s * zdd[1] + phid * vy,
            -s * zdd[0] + c * zdd[1] - phid * vx,
            zdd[2], zdd[3],
        ])

    def rhs(self, t, x, u):
        """``f(x, u)`` with a time argument, for ``scipy.integrate.solve_ivp``.

        Parameters
        ----------
        t : float
            Unused (the plant is time invariant).
        x : (8,) array_like
        u : (4,) array_like

        Returns
        -------
        xdot : (8,) ndarray
        """
        return self(x, u)


def plant(params: RobotParams | None = None, *, coriolis: str = "projected") -> Plant:
    """The nonlinear plant of Section II as a callable ``f(x, u)``.

    Parameters
    ----------
    params : RobotParams, optional
    coriolis : {"projected", "paper"}
        See :class:`Plant`.

    Returns
    -------
    Plant
    """
    return Plant(params, coriolis=coriolis)


def linearise(params: RobotParams | None = None):
    """Continuous-time linearisation (12) about upright rest with ``phi = 0``.

    Built from the symbolic Jacobians of ``w = H tau - C zeta' - G`` (not
    finite differences): at rest ``w = 0``, so ``zeta'' = M(0)^{-1} w`` has
    Jacobian ``M(0)^{-1} dw``; the rotation between global and body velocities
    is the identity at ``phi = 0`` and its derivative multiplies zero velocity.

    Parameters
    ----------
    params : RobotParams, optional
        Table I when omitted.

    Returns
    -------
    A : (8, 8) ndarray
        State order ``[x, y, phi, theta_p, v_x, v_y, phi_dot, theta_p_dot]``.
    B : (8, 4) ndarray
        Input order ``[tau_1, tau_2, tau_3, tau_4]``.
    """
    M0, Jz, Jzd, Jt = numeric_functions().linear_terms(_pvec(params))
    Minv = np.linalg.inv(M0)
    A = np.zeros((8, 8))
    A[0:4, 4:8] = np.eye(4)
    A[4:8, 0:4] = Minv @ Jz
    A[4:8, 4:8] = Minv @ Jzd
    B = np.zeros((8, 4))
    B[4:8, :] = Minv @ Jt
    return A, B


def discretise(A, B, Ts: float = 0.035):
    """Zero-order-hold discretisation of ``(A, B)``.

    Parameters
    ----------
    A : (n, n) array_like
    B : (n, m) array_like
    Ts : float
        Sample period, s (paper: 0.035).

    Returns
    -------
    Ad : (n, n) ndarray
    Bd : (n, m) ndarray
        ``Ad = e^{A Ts}``, ``Bd = int_0^Ts e^{A s} ds B``.
    """
    from scipy.linalg import expm

    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    if not (np.isfinite(Ts) and Ts > 0):
        raise ValueError(f"Ts must be a positive number, got {Ts!r}")
    n, m = B.shape
    if A.shape != (n, n):
        raise ValueError(f"A must be ({n}, {n}) to match B {B.shape}, got {A.shape}")
    blk = np.zeros((n + m, n + m))
    blk[:n, :n] = A
    blk[:n, n:] = B
    E = expm(blk * Ts)
    return E[:n, :n], E[:n, n:]


def inverse_kinematics(x, params: RobotParams | None = None):
    """Wheel speeds from body motion, eq. (2).

    Parameters
    ----------
    x : (8,) array_like
        State in the paper's order (velocities in the body frame).
    params : RobotParams, optional

    Returns
    -------
    theta_dot : (4,) ndarray
        ``theta_i' = -(1/r_w) [cos(alpha_i + phi) x' + sin(alpha_i + phi) y'] / sin(alpha_i)
        - l_i phi' / r_w``, rad/s.
    """
    pr = params if params is not None else RobotParams()
    x = np.asarray(x, dtype=float)
    zeta, zd = state_to_zeta(x)
    a = np.asarray(pr.alpha)
    ll = np.asarray(pr.l)
    phi = zeta[2]
    row = np.cos(a + phi) / np.sin(a) * zd[0] + np.sin(a + phi) / np.sin(a) * zd[1] + ll * zd[2]
    return -row / pr.r_w


def full_model_accelerations(q, qd, tau, params=None):
    """Accelerations and multipliers of the full eight-coordinate model (3).

    Solves ``[[M_q, -A_c^T], [A_c, 0]] [q''; lambda] = [E tau - C_q q' - g_q; -A_c' q']``,
    an independent route to the reduced model (11) used by the tests.

    Parameters
    ----------
    q, qd : (8,) array_like
        ``[x, y, phi, theta_p, theta_1..4]`` and their rates (global frame).
    tau : (4,) array_like
    params : RobotParams, optional

    Returns
    -------
    qdd : (8,) ndarray
    lam : (4,) ndarray
        Constraint forces (Lagrange multipliers).
    """
    Mq, cq, gq, E, Ac, Adq = numeric_functions().full_terms(
        np.asarray(q, float), np.asarray(qd, float), _pvec(params)
    )
    kkt = np.zeros((12, 12))
    kkt[:8, :8] = Mq
    kkt[:8, 8:] = -Ac.T
    kkt[8:, :8] = Ac
    rhs = np.concatenate([E @ np.asarray(tau, float) - cq - gq, -Adq])
    sol = np.linalg.solve(kkt, rhs)
    return sol[:8], sol[8:]


def simulate_open_loop(x0, u, t_end, *, params=None, coriolis="projected", t_eval=None, rtol=1e-10, atol=1e-12):
    """Integrate the nonlinear model (11) under a constant torque.

    Parameters
    ----------
    x0 : (8,) array_like
        Initial state in the paper's order.
    u : (4,) array_like
        Constant wheel torques, N m.
    t_end : float
        Final time, s.
    params : RobotParams, optional
    coriolis : {"projected", "paper"}
        ``"projected"``: the reduced dynamics (default). ``"paper"``: ``C`` taken as the
        Christoffel matrix of the reduced ``M`` as (11)'s wording suggests.
    t_eval : (k,) array_like, optional
        Output times; default 201 points.
    rtol, atol : float
        Integrator tolerances (DOP853).

    Returns
    -------
    t : (k,) ndarray
    x : (k, 8) ndarray
    """
    from scipy.integrate import solve_ivp

    if coriolis not in ("projected", "paper"):
        raise ValueError(f"coriolis must be 'projected' or 'paper', got {coriolis!r}")
    nf = numeric_functions()
    p = _pvec(params)
    u = np.asarray(u, dtype=float)
    Cfun = nf.coriolis_matrix if coriolis == "projected" else nf.paper_christoffel_C

    def rhs(t, s):
        z, zd = s[:4], s[4:]
        w = nf.input_map(z, p) @ u - Cfun(z, zd, p) @ zd - nf.gravity_vector(z, p)
        return np.concatenate([zd, np.linalg.solve(nf.mass_matrix(z, p), w)])

    zeta0, zd0 = state_to_zeta(x0)
    if t_eval is None:
        t_eval = np.linspace(0.0, t_end, 201)
    sol = solve_ivp(rhs, (0.0, t_end), np.concatenate([zeta0, zd0]), method="DOP853", rtol=rtol, atol=atol, t_eval=t_eval)
    if not sol.success:
        raise RuntimeError(f"open-loop integration failed: {sol.message}")
    x = np.array([zeta_to_state(s[:4], s[4:]) for s in sol.y.T])
    return sol.t, x


def reduced_model_expressions(params: RobotParams | None = None, *, digits: int = 4):
    """The reduced model (11) as sympy matrices with parameter values substituted.

    For display: ``M(zeta)``, ``G(zeta)``, ``H(zeta)`` with the Table I values (or
    ``params``), trigonometrically simplified and rounded to ``digits``
    significant figures.

    Parameters
    ----------
    params : RobotParams, optional
    digits : int

    Returns
    -------
    dict
        ``{"M": (4, 4), "G": (4, 1), "H": (4, 4)}`` sympy matrices in
        ``zeta = [x, y, phi, theta_p]``.
    """
    import sympy as sp

    sm = derive_symbolic()
    pr = params if params is not None else RobotParams()
    vals = dict(zip(sm.p, [sp.nsimplify(v, [sp.pi]) if i < 4 else v for i, v in enumerate(pr.as_vector())]))

    def clean(e):
        e = sp.trigsimp(sp.expand_trig(e.subs(vals)))
        e = e.xreplace({n: (0 if abs(n) < 1e-12 else n) for n in e.atoms(sp.Float)})
        return sp.N(e, digits)

    return {"M": sm.M.applyfunc(clean), "G": sm.G.applyfunc(clean), "H": sm.H.applyfunc(clean)}
