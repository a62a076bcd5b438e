r"""Offline design of the dual-mode MPC of Section III: :func:`design_controller`.

:func:`design_controller` builds the controller of Watson et al. (2019) once, offline; it only
orchestrates the equation functions, one per equation group, in the order of the paper (the
conventions and the numbered departures from the printed equations are in the docstring of
:mod:`cmdlib.controller`).  Everything that does not depend on the measured state or on the
reference preview is computed here; the online part is :class:`cmdlib.controller.DualModeMPC`.

==============================  ==========================================================
Equations                       Function
==============================  ==========================================================
(12) output map                 :func:`output_matrix`
(13), (16) LQR law              :func:`lqr_gain` (after :func:`check_model`)
(14)-(15) steady state          :func:`steady_state_maps`
(18)-(20), (35) model           :func:`prediction_model` (``Psi0``)
(21)-(23) stage cost            :func:`cmdlib.controller.cost.stage_cost_rows`
(24)-(28) cost matrix S         :func:`cmdlib.controller.cost.cost_matrix`, ``cost_blocks``
(29)-(32) feedforward           :func:`cmdlib.controller.cost.feedforward` (``L_r``, ``P``)
(34)-(35) feedforward model     :func:`cmdlib.controller.cost.feedforward_model` (``Psi``)
(36) weight of c_inf            :func:`cmdlib.controller.cost.c_inf_cost`
(37) constraint rows            :func:`cmdlib.controller.constraints.constraint_rows`
(38) maximal admissible set     :func:`cmdlib.controller.constraints.terminal_set`, keyed by
                                :func:`mas_cache_key`
(36), III-G QP data             :func:`cmdlib.controller.constraints.qp_data`
==============================  ==========================================================
"""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from cmdlib import model, sets
from cmdlib import params as robot_params
from cmdlib.blas import single_blas_thread
from cmdlib.cache import source_version
from cmdlib.controller import constraints, cost, layout
from cmdlib.controller import settings as settings_module
from cmdlib.controller.constraints import MASKey, constraint_rows, qp_data, slack_columns, terminal_set
from cmdlib.controller.cost import c_inf_cost, cost_blocks, cost_matrix, feedforward, feedforward_model
from cmdlib.controller.layout import CMD_LAYOUT, ModelLayout, ZLayout, block_selector, model_layout, shift_matrix
from cmdlib.controller.settings import ControllerSettings, paper_settings
from cmdlib.params import RobotParams
from cmdlib.sets import MASResult

__all__ = ["MAS_SETTING_FIELDS", "ControllerDesign", "design_controller", "check_model", "output_matrix",
           "lqr_gain", "steady_state_maps", "prediction_model", "mas_cache_key"]

#: The :class:`ControllerSettings` fields that determine the MAS (38) (with the model):
#: everything entering Psi, G and f, and the set computation's eps and tol.  The slack scheme,
#: its weights and W do not: designs that differ only in those share one MAS.
MAS_SETTING_FIELDS = ("Ts", "n_c", "n_preview", "Q", "R", "limits", "use_c_inf", "output_start", "mas_eps", "mas_tol")


# --------------------------------------------------------------------------- (12)-(16)
def _pbh_defect(A: np.ndarray, M: np.ndarray, *, rows: bool) -> list[complex]:
    """Eigenvalues of A with |lambda| >= 1 that fail the PBH rank test with M.

    ``rows=False`` tests rank [A - lambda I, M] (stabilisability of (A, M));
    ``rows=True`` tests rank [A - lambda I; M] (detectability of (M, A)).
    """
    n = A.shape[0]
    bad = []
    scale = max(1.0, np.linalg.norm(A, 2), np.linalg.norm(M, 2))
    for lam in np.linalg.eigvals(A):
        if abs(lam) < 1 - 1e-9:
            continue
        Al = A - lam * np.eye(n)
        pbh = np.vstack([Al, M]) if rows else np.hstack([Al, M])
        sv = np.linalg.svd(pbh, compute_uv=False)
        if sv[n - 1] < 1e-9 * scale:
            bad.append(complex(lam))
    return bad


def check_model(A: np.ndarray, B: np.ndarray, Q: np.ndarray, layout: ModelLayout = CMD_LAYOUT) -> None:
    """Check that the LQR gain of (13) exists: (A, B) stabilisable, (Q^(1/2), A) detectable.

    ``A``, ``B`` are the discrete model (12), ``(n_x, n_x)``, ``(n_x, n_u)`` of ``layout``, ``Q``
    the state weight of (21).  ValueError for wrong shapes, non-finite entries, or a mode with
    |lambda| >= 1 failing the PBH test.
    """
    n_x, n_u = layout.n_x, layout.n_u
    if A.shape != (n_x, n_x) or B.shape != (n_x, n_u):
        raise ValueError(f"A, B must have shapes ({n_x}, {n_x}), ({n_x}, {n_u}); got {A.shape}, {B.shape}")
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise ValueError("A, B must be finite")
    bad = _pbh_defect(A, B, rows=False)
    if bad:
        raise ValueError(f"(A, B) is not stabilisable: uncontrollable modes with |lambda| >= 1: {bad}")
    w, V = np.linalg.eigh(Q)
    Q_half = (V * np.sqrt(np.clip(w, 0, None))) @ V.T
    bad = _pbh_defect(A, Q_half, rows=True)
    if bad:
        raise ValueError(f"Q does not make (Q^(1/2), A) detectable: modes with |lambda| >= 1 unseen by Q: {bad}")


def output_matrix(layout: ModelLayout = CMD_LAYOUT) -> np.ndarray:
    """Output matrix C (3, 8) of (12): y = C x selects the reference states of ``layout``
    (x, y, phi: :math:`[I_3\\ 0]`; ``(y, phi)`` for the TWIP's subsystem)."""
    C = np.zeros((layout.n_y, layout.n_x))
    C[np.arange(layout.n_y), list(layout.reference_indices)] = 1.0
    return C


def lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unconstrained optimal feedback K of the dual-mode law (13) and Phi = A - B K of (16).

    ``K`` (4, 8) is the infinite-horizon LQR gain (``control.dlqr``) of the model (12) with the
    weights of (21); ValueError if the closed loop ``Phi`` (8, 8) is not Schur stable.
    """
    import control

    K, _, _ = control.dlqr(A, B, Q, R)
    K = np.asarray(K, dtype=float)
    Phi = A - B @ K
    rho = max(abs(np.linalg.eigvals(Phi)))
    if rho >= 1:
        raise ValueError(f"A, B: dlqr returned a closed loop that is not Schur stable (rho = {rho})")
    return K, Phi


def steady_state_maps(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Steady-state maps of (14)-(15): x_ss = M_x r, u_ss = M_u r.

    ``M_x`` (n, p), ``M_u`` (m, p) are the first p columns of the pseudo-inverse of
    :math:`[[C, 0], [A - I, B]]` (14) for ``A`` (n, n), ``B`` (n, m), ``C`` (p, n).  ValueError if
    the residual exceeds 1e-9: some output C x = r is not a reachable steady state.
    """
    n_x, n_u = B.shape
    n_y = C.shape[0]
    Mbig = np.block([[C, np.zeros((n_y, n_u))], [A - np.eye(n_x), B]])
    M = np.linalg.pinv(Mbig)[:, :n_y]
    rhs = np.vstack([np.eye(n_y), np.zeros((n_x, n_y))])
    resid = np.abs(Mbig @ M - rhs).max()
    if resid > 1e-9:
        raise ValueError(f"A, B: the steady state (14) cannot reach an arbitrary output C x = r (residual {resid:.2e})")
    return M[:n_x], M[n_x:]


# --------------------------------------------------------------------------- (18)-(20), (35)
def prediction_model(Phi: np.ndarray, B: np.ndarray, M_x: np.ndarray, lay: ZLayout) -> np.ndarray:
    """Autonomous prediction model Psi0 of (20) with c_inf, i.e. (35) without the slack block.

    :math:`Z_{k+1} = \\Psi_0 Z_k` for :math:`Z = [x; \\underline c; c_\\infty; \\underline r]`:

    .. math::  \\Psi_0 = \\begin{bmatrix} \\Phi & B D_{c1} & 0 & (I - \\Phi) M_x D_{r1} \\\\
               0 & D_c & E_c & 0 \\\\ 0 & 0 & I & 0 \\\\ 0 & 0 & 0 & D_r \\end{bmatrix}

    with the shifts :math:`D_c` (19, :math:`n_c` blocks: departure 2) and :math:`D_r` (18), and
    the reference term with the sign of (34) (departure 3); (lay.n_z, lay.n_z).
    """
    n_c, n_r = lay.n_c, lay.n_r
    n_x, n_u, n_y = lay.model.n_x, lay.model.n_u, lay.model.n_y
    Psi0 = np.zeros((lay.n_z, lay.n_z))
    Psi0[lay.x, lay.x] = Phi
    Psi0[lay.x, lay.c] = B @ block_selector(n_c, n_u, 0)
    Psi0[lay.x, lay.r] = (np.eye(n_x) - Phi) @ M_x @ block_selector(n_r + 1, n_y, 0)
    Psi0[lay.c, lay.c] = shift_matrix(n_c, n_u, hold_last=False)
    if lay.use_c_inf:
        Psi0[lay.c, lay.c_inf] = block_selector(n_c, n_u, n_c - 1).T
        Psi0[lay.c_inf, lay.c_inf] = np.eye(n_u)
    Psi0[lay.r, lay.r] = shift_matrix(n_r + 1, n_y, hold_last=True)
    return Psi0


# --------------------------------------------------------------------------- MAS cache key (38)
def mas_cache_key(settings: ControllerSettings, params: Any = None, *, A: Any = None, B: Any = None) -> MASKey:
    """Canonical cache key of the maximal admissible set (38) of a design.

    The MAS is a function of the settings in :data:`MAS_SETTING_FIELDS`, of the model and of
    the code that computes Psi, G, f and the set; the key is made of exactly these, never of
    float intermediates (whose last bits depend on the BLAS thread count).

    ``params``, ``A``, ``B`` as for :func:`design_controller`.  The key holds the MAS fields and
    the model; its ``version`` is the :func:`cmdlib.cache.source_version` of the design modules,
    :mod:`cmdlib.sets` (and :mod:`cmdlib.model`, :mod:`cmdlib.params` for a linearised model).
    """
    fields = {name: getattr(settings, name) for name in MAS_SETTING_FIELDS}
    modules = [sys.modules[__name__], constraints, cost, layout, settings_module, sets]
    if A is None:
        identity = ({"model": params} if isinstance(params, (model.Model, model.TwipModel))
                    else {"params": RobotParams() if params is None else params})
        modules += [robot_params, model]
    else:
        identity = {"A": np.ascontiguousarray(A, dtype=float), "B": np.ascontiguousarray(B, dtype=float)}
    return MASKey(settings={"settings": fields, "model": identity}, version=source_version(*modules))


@dataclass(frozen=True, eq=False)
class ControllerDesign:
    """Everything the dual-mode MPC needs, computed once by :func:`design_controller`; read-only.

    Shapes are the CMD's (``n_x, n_u, n_y = 8, 4, 3``; another model has those of
    ``layout.model``, the TWIP's subsystem 6, 2, 2): ``n_z = 8 + 4 n_c + 4 + 3 (n_r + 1)``
    (no c_inf block without ``use_c_inf``), ``m`` MAS rows, ``n_w = 4 n_c + 4 + n_s``.
    """

    settings: ControllerSettings
    params: Any                  # robot parameters or model (None when (A, B) were given)
    A: np.ndarray                # (8, 8) discrete model (12)
    B: np.ndarray                # (8, 4)
    C: np.ndarray                # (3, 8) output matrix selecting (x, y, phi)
    K: np.ndarray                # (4, 8) dlqr gain (13)
    Phi: np.ndarray              # (8, 8) A - B K
    M_x: np.ndarray              # (8, 3) steady-state maps (14)
    M_u: np.ndarray              # (4, 3)
    layout: ZLayout              # slices of Z and Zh
    Psi0: np.ndarray             # (n_z, n_z) autonomous model (35) without slack, before the change of variables
    Psi: np.ndarray              # (n_z, n_z) the same in feedforward coordinates Zh = [x; c_hat; c_inf; r]
    T_ff: np.ndarray             # (n_z, n_z) Zh = T_ff Z (c_hat = c - L_r r)
    S: np.ndarray                # cost matrix (28) on [x; c; r] (the c_inf = 0 subspace)
    S_c: np.ndarray              # (4 n_c, 4 n_c) block of S
    S_cr: np.ndarray             # (4 n_c, 3 (n_r + 1)) block of S
    S_cinf: np.ndarray           # (4, 4) per-step steady-state cost of c_inf (36)
    L_r: np.ndarray              # (4 n_c, 3 (n_r + 1)) feedforward -S_c^-1 S_cr (30)
    P: np.ndarray                # (4, 3 (n_r + 1)) feedforward matrix of Fig. 3 / (32)
    Gamma: np.ndarray            # (8, 3 (n_r + 1)) reference block of the x-row of (34)
    G: np.ndarray                # (16, n_z) per-step rows (37) on Zh: [u; -u; y; -y], y of x_{k + output_start}
    f: np.ndarray                # (16,) right-hand side of G
    mas: MASResult               # {Zh : F Zh <= t}
    slack_map: np.ndarray        # (m, n_s) 0/1: MAS row q is softened by slack j (F_w has -slack_map)
    slack_labels: tuple[str, ...]  # e.g. "theta_p[1]", "v_y[inf]"
    slack_weights: np.ndarray    # (n_s,) diagonal of S_s (36)
    H: np.ndarray                # (n_w, n_w) QP Hessian blkdiag(S_c, W S_cinf, S_s); objective w' H w
    F_w: np.ndarray              # (m, n_w): F_w w <= t - F_x x - F_r r
    F_x: np.ndarray              # (m, 8)
    F_r: np.ndarray              # (m, 3 (n_r + 1))
    t: np.ndarray                # (m,)
    w_c_hat: slice               # slices of w
    w_c_inf: slice
    w_s: slice
    n_s: int
    dof: int                     # QP degrees of freedom n_w
    design_time_s: float         # wall-clock time of the design (with the MAS or its cache load)

    @property
    def S_xc(self) -> np.ndarray:
        """(8, 4 n_c) ndarray: the x-c block of S (28), zero up to rounding (the paper's S_xc = 0)."""
        n_x, n_c4 = self.layout.model.n_x, self.layout.model.n_u * self.settings.n_c
        return self.S[:n_x, n_x:n_x + n_c4]

    @property
    def n_c(self) -> int:
        """Control horizon n_c."""
        return self.layout.n_c

    @property
    def n_r(self) -> int:
        """Preview horizon n_r in force (the preview has n_r + 1 blocks)."""
        return self.layout.n_r

    @property
    def n_w(self) -> int:
        """Number of QP decision variables."""
        return self.H.shape[0]

    @property
    def n_output_rows(self) -> int:
        """Number of MAS rows that are output (softenable) constraints."""
        return int(np.count_nonzero(np.asarray(self.mas.row) >= 2 * self.layout.model.n_u))

    def dof_by_scheme(self) -> dict[str, int]:
        """QP degrees of freedom of each slack scheme on this MAS (III-G):
        ``{"none": 4 n_c + 4, "shared": ..., "individual": 4 n_c + 4 + n_output_rows}``."""
        base = self.layout.model.n_u * self.settings.n_c + self.layout.n_cinf
        shared = base + len(slack_columns(self.mas, self.settings, "shared")[1])
        return {"none": base, "shared": shared, "individual": base + self.n_output_rows}

    def predicted_cost(self, x: Any, r_preview: Any, c: Any = None) -> float:
        """Predicted cost J = z' S z of (28) for c_inf = 0 (exact sum of the stage costs (21)).

        ``x`` (8,), the preview (18) ``r_preview`` (n_r + 1, 3) or flat, the perturbations ``c``
        (4 n_c,), by default the unconstrained optimum L_r r (30).
        """
        r = np.asarray(r_preview, dtype=float).ravel()
        if r.shape != (self.L_r.shape[1],):
            raise ValueError(f"r_preview must have {self.L_r.shape[1]} entries, got shape {np.shape(r_preview)}")
        c = self.L_r @ r if c is None else np.asarray(c, dtype=float)
        z = np.concatenate([np.asarray(x, dtype=float), c, r])
        if z.shape != (self.S.shape[0],):
            raise ValueError(f"x must have shape ({self.layout.model.n_x},) and c "
                             f"({self.layout.model.n_u * self.n_c},), got {np.shape(x)}, {c.shape}")
        return float(z @ self.S @ z)

    def slack_table(self) -> list[dict[str, Any]]:
        """The slack columns of III-G as rows ``{"slack", "weight", "MAS rows softened"}``."""
        counts = self.slack_map.sum(axis=0)
        return [{"slack": label, "weight": float(w), "MAS rows softened": int(n)}
                for label, w, n in zip(self.slack_labels, self.slack_weights, counts)]

    def mas_rows_by_output(self) -> list[dict[str, Any]]:
        """The output rows of the MAS (38) per constrained output (the paper's "about 90", III-G).

        One row per output: ``"rows (upper + lower)"``, ``"predicted steps"`` (distinct steps >= 0),
        ``"steady-state rows"``, ``"last predicted step"`` (-1 if none) and ``"(state, step)
        pairs"`` (the steady state counted as one step).
        """
        row, step = np.asarray(self.mas.row), np.asarray(self.mas.step)
        n_u, output_names = self.layout.model.n_u, self.layout.model.output_names
        is_output = row >= 2 * n_u
        output_of_row = (row - 2 * n_u) % len(output_names)
        table = []
        for i, name in enumerate(output_names):
            mine = is_output & (output_of_row == i)
            table.append({"output": name, "rows (upper + lower)": int(np.count_nonzero(mine)),
                          "predicted steps": int(np.unique(step[mine & (step >= 0)]).size),
                          "steady-state rows": int(np.count_nonzero(mine & (step < 0))),
                          "last predicted step": int(step[mine].max()) if mine.any() else -1,
                          "(state, step) pairs": int(np.unique(step[mine]).size)})
        return table

    def summary(self) -> dict[str, Any]:
        """Sizes and MAS statistics as a dict (shapes of Psi, S, F, F_w; MAS rows by kind, the
        determinedness index, convergence, LP count, eps, build time; n_s and the DoF by scheme)."""
        mas = self.mas
        row = np.asarray(mas.row)
        return {
            "n_c": self.settings.n_c, "n_r": self.layout.n_r, "slack": self.settings.slack,
            "Psi_shape": tuple(self.Psi.shape), "S_shape": tuple(self.S.shape),
            "F_shape": tuple(np.asarray(mas.F).shape), "F_w_shape": tuple(self.F_w.shape), "mas_rows": int(row.size),
            "mas_input_rows": int(np.count_nonzero(row < 2 * self.layout.model.n_u)),
            "mas_output_rows": self.n_output_rows,
            "mas_steady_state_rows": int(np.count_nonzero(np.asarray(mas.step) < 0)),
            "mas_determinedness": int(mas.determinedness), "mas_converged": bool(mas.converged),
            "mas_n_lps": int(mas.n_lps), "mas_rows_before_removal": int(mas.n_rows_before_removal),
            "mas_eps": float(mas.eps), "mas_build_time_s": float(mas.build_time_s), "n_s": self.n_s, "dof": self.dof,
            "dof_by_scheme": self.dof_by_scheme(), "design_time_s": self.design_time_s,
        }


def _discrete_model(settings: ControllerSettings, params: Any, A: Any, B: Any) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of (12) at ``settings.Ts``: as given, or the linearised robot discretised by ZOH.

    A model whose controller predicts only some of its states (the TWIP's controllable
    subsystem, :attr:`cmdlib.controller.layout.ModelLayout.state_indices`) is reduced to them; the
    model must be the one ``settings`` are sized for (``settings.model_layout``).
    """
    if (A is None) != (B is None):
        raise ValueError("A, B: give both matrices or neither")
    if A is None:
        robot = model.as_model(params)
        lay = settings.model_layout
        if model_layout(robot) != lay:
            raise ValueError(f"params: the model {robot.name!r} is not the one the settings "
                             f"({type(settings).__name__}) are sized for; use its settings class")
        Ad, Bd = robot.discretise(settings.Ts)
        if not lay.is_full:
            idx = np.asarray(lay.state_indices)
            Ad, Bd = Ad[np.ix_(idx, idx)], Bd[idx]
        return Ad, Bd
    if params is not None:
        raise ValueError("params must be None when A, B are given")
    return np.asarray(A, dtype=float), np.asarray(B, dtype=float)


def design_controller(settings: ControllerSettings | None = None, params: Any = None, *,
                      A: np.ndarray | None = None, B: np.ndarray | None = None,
                      use_cache: bool = True, accept_outer_mas: bool = False) -> ControllerDesign:
    """Design the dual-mode MPC of Section III (a pure function of its inputs).

    K (13), M_x, M_u (14), Psi0 and Psi (34)-(35), the exact cost S (27)-(28), the feedforward
    L_r, P (30)-(32), S_cinf (36), the rows G, f (37), the MAS (38) and the QP data (36) with
    the slack scheme of III-G, each by its function (module docstring).  Runs under one BLAS
    thread (:class:`cmdlib.blas.single_blas_thread`), so a design is the same bits in any process.

    Parameters
    ----------
    settings : ControllerSettings, optional
        Default :func:`paper_settings`; its ``model_layout`` sizes the design
        (:class:`~cmdlib.controller.TwipSettings` for the two-wheeled pendulum).
    params : RobotParams or cmdlib.model.Model, optional
        Robot parameters (Table I by default) or a model value (e.g.
        :data:`cmdlib.model.PROTOTYPE_MODEL`; :data:`cmdlib.model.TWIP_MODEL` with TWIP settings
        designs on its controllable subsystem); it must be the model the settings are sized for.
    A, B : (8, 8), (8, 4) ndarray, optional
        A discrete model at ``settings.Ts`` instead of the linearised robot (both or neither;
        ``params`` must then be None).
    use_cache : bool
        Cache the MAS (the only expensive stage) on disk with :func:`cmdlib.cache.cached`,
        keyed by :func:`mas_cache_key`; a set that did not converge is never cached.
    accept_outer_mas : bool
        Design with the outer approximation when the MAS iteration does not converge
        (``design.mas.converged`` False) instead of raising.

    Raises
    ------
    ValueError
        Unstabilisable (A, B), Q not detecting the unstable modes, an unreachable steady
        state, a non positive definite QP Hessian, or settings sized for another model.
    cmdlib.sets.MASNotConverged
        The MAS did not converge and ``accept_outer_mas`` is false.

    Examples
    --------
    >>> from cmdlib.controller import design_controller, paper_settings
    >>> design = design_controller(paper_settings())          # the MAS comes from the cache
    >>> design.K.shape, design.mas.converged, design.dof
    ((4, 8), True, 56)
    """
    settings = paper_settings() if settings is None else settings
    if not isinstance(settings, ControllerSettings):
        raise ValueError(f"settings must be a ControllerSettings, got {type(settings).__name__}")
    with single_blas_thread():          # the same bits whatever the process's BLAS threads (cmdlib.blas)
        return _design(settings, params, A, B, use_cache, accept_outer_mas)


def _design(settings: ControllerSettings, params: Any, A: Any, B: Any, use_cache: bool,
            accept_outer_mas: bool) -> ControllerDesign:
    """The body of :func:`design_controller` (under one BLAS thread)."""
    Ad, Bd = _discrete_model(settings, params, A, B)
    key = mas_cache_key(settings, params, A=A, B=B) if use_cache else None
    t_start = time.perf_counter()
    Ad, Bd = np.array(Ad, dtype=float), np.array(Bd, dtype=float)
    Q, R = settings.Q_matrix, settings.R_matrix
    check_model(Ad, Bd, Q, settings.model_layout)
    n_c, n_r = settings.n_c, settings.n_preview
    lay = ZLayout(n_c, n_r, settings.use_c_inf, settings.model_layout)
    C = output_matrix(lay.model)                                           # (12)
    K, Phi = lqr_gain(Ad, Bd, Q, R)                                        # (13), (16)
    M_x, M_u = steady_state_maps(Ad, Bd, C)                                # (14)-(15)
    Psi0 = prediction_model(Phi, Bd, M_x, lay)                             # (18)-(20), (35)
    S = cost_matrix(Phi, Bd, K, M_x, Q, R, n_c, n_r)                       # (21)-(28)
    S_c, S_cr = cost_blocks(S, n_c, lay.model.n_x, lay.model.n_u)          # (28)
    L_r, P = feedforward(S_c, S_cr, K, M_x, M_u, n_c, n_r)                 # (29)-(32)
    Psi, T_ff, Gamma = feedforward_model(Psi0, L_r, Phi, Bd, M_x, lay)     # (34)-(35)
    S_cinf = c_inf_cost(Phi, Bd, K, Q, R)                                  # (36)
    G, f = constraint_rows(K, P, Psi, lay, settings.limits, settings.output_start)  # (37)
    mas = terminal_set(Psi, G, f, settings, key=key, accept_outer=accept_outer_mas)  # (38)
    qp = qp_data(S_c, S_cinf, mas, lay, settings)                          # (36), III-G
    for a in (Ad, Bd, C, K, Phi, M_x, M_u, Psi0, Psi, T_ff, S, S_c, S_cr, S_cinf, L_r, P, Gamma, G, f):
        a.flags.writeable = False
    return ControllerDesign(
        settings=settings, params=params, A=Ad, B=Bd, C=C, K=K, Phi=Phi, M_x=M_x, M_u=M_u, layout=lay,
        Psi0=Psi0, Psi=Psi, T_ff=T_ff, S=S, S_c=S_c, S_cr=S_cr, S_cinf=S_cinf, L_r=L_r, P=P, Gamma=Gamma,
        G=G, f=f, mas=mas, **{fd.name: getattr(qp, fd.name) for fd in dataclasses.fields(qp)},
        design_time_s=time.perf_counter() - t_start)
