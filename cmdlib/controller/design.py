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

import control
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
MAS_SETTING_FIELDS = ("Ts", "n_c", "n_preview", "Q", "R", "limits", "use_c_inf", "output_start", "mas_eps",
                      "mas_tol")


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

    Parameters
    ----------
    A, B : (8, 8), (8, 4) ndarray
        Discrete model (12) (``(n_x, n_x)``, ``(n_x, n_u)`` of ``layout``).
    Q : (8, 8) ndarray
        State weight of (21).
    layout : ModelLayout
        The model's sizes (:data:`cmdlib.controller.layout.CMD_LAYOUT` by default).

    Raises
    ------
    ValueError
        Wrong shapes, non-finite entries, or a mode with :math:`|\\lambda| \\ge 1` that
        fails the PBH rank test (listed in the message).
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
        raise ValueError(
            f"Q does not make (Q^(1/2), A) detectable: modes with |lambda| >= 1 unseen by Q: {bad}")


def output_matrix(layout: ModelLayout = CMD_LAYOUT) -> np.ndarray:
    """Output matrix C of (12): y = C x selects the tracked pose (x, y, phi).

    Parameters
    ----------
    layout : ModelLayout
        The model (:data:`cmdlib.controller.layout.CMD_LAYOUT` by default); C selects its
        reference states (``(y, phi)`` for the TWIP's subsystem).

    Returns
    -------
    C : (3, 8) ndarray
        :math:`[I_3\\ 0]` (``(n_y, n_x)`` in general).
    """
    C = np.zeros((layout.n_y, layout.n_x))
    C[np.arange(layout.n_y), list(layout.reference_indices)] = 1.0
    return C


def lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unconstrained optimal feedback K of the dual-mode law (13) and Phi = A - B K of (16).

    Parameters
    ----------
    A, B : (8, 8), (8, 4) ndarray
        Discrete model (12).
    Q, R : (8, 8), (4, 4) ndarray
        Weights of (21).

    Returns
    -------
    K : (4, 8) ndarray
        Infinite-horizon LQR gain (``control.dlqr``).
    Phi : (8, 8) ndarray
        Closed loop :math:`A - BK`, Schur stable.

    Raises
    ------
    ValueError
        If the returned closed loop is not Schur stable.
    """
    K, _, _ = control.dlqr(A, B, Q, R)
    K = np.asarray(K, dtype=float)
    Phi = A - B @ K
    rho = max(abs(np.linalg.eigvals(Phi)))
    if rho >= 1:
        raise ValueError(f"A, B: dlqr returned a closed loop that is not Schur stable (rho = {rho})")
    return K, Phi


def steady_state_maps(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Steady-state maps of (14)-(15): x_ss = M_x r, u_ss = M_u r.

    Parameters
    ----------
    A, B : (n, n), (n, m) ndarray
        Discrete model (12).
    C : (p, n) ndarray
        Output matrix (12).

    Returns
    -------
    M_x, M_u : (n, p), (m, p) ndarray
        The first p columns of the pseudo-inverse of :math:`[[C, 0], [A - I, B]]` (14).

    Raises
    ------
    ValueError
        If the residual of the steady-state equations exceeds 1e-9: some output
        :math:`C x = r` is not a reachable steady state.
    """
    n_x, n_u = B.shape
    n_y = C.shape[0]
    Mbig = np.block([[C, np.zeros((n_y, n_u))], [A - np.eye(n_x), B]])
    M = np.linalg.pinv(Mbig)[:, :n_y]
    rhs = np.vstack([np.eye(n_y), np.zeros((n_x, n_y))])
    resid = np.abs(Mbig @ M - rhs).max()
    if resid > 1e-9:
        raise ValueError(
            f"A, B: the steady state (14) cannot reach an arbitrary output C x = r (residual {resid:.2e})")
    return M[:n_x], M[n_x:]


# --------------------------------------------------------------------------- (18)-(20), (35)
def prediction_model(Phi: np.ndarray, B: np.ndarray, M_x: np.ndarray, lay: ZLayout) -> np.ndarray:
    """Autonomous prediction model Psi0 of (20) with c_inf, i.e. (35) without the slack block.

    :math:`Z_{k+1} = \\Psi_0 Z_k` for :math:`Z = [x; \\underline c; c_\\infty; \\underline r]`:

    .. math::  \\Psi_0 = \\begin{bmatrix} \\Phi & B D_{c1} & 0 & (I - \\Phi) M_x D_{r1} \\\\
               0 & D_c & E_c & 0 \\\\ 0 & 0 & I & 0 \\\\ 0 & 0 & 0 & D_r \\end{bmatrix}

    with the shifts :math:`D_c` (19, :math:`n_c` blocks: departure 2) and :math:`D_r` (18), and
    the reference term with the sign of (34) (departure 3).

    Parameters
    ----------
    Phi : (8, 8) ndarray
        Closed loop of (16).
    B : (8, 4) ndarray
        Input matrix (12).
    M_x : (8, 3) ndarray
        Steady-state map (15).
    lay : ZLayout
        Horizons and whether the c_inf block is present.

    Returns
    -------
    Psi0 : (n_z, n_z) ndarray
        ``n_z = lay.n_z``.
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
def mas_cache_key(settings: ControllerSettings, params: Any = None, *, A: Any = None,
                  B: Any = None) -> MASKey:
    """Canonical cache key of the maximal admissible set (38) of a design.

    The MAS is a function of the settings in :data:`MAS_SETTING_FIELDS`, of the model and of
    the code that computes Psi, G, f and the set; the key is made of exactly these, never of
    float intermediates (whose last bits depend on the BLAS thread count).

    Parameters
    ----------
    settings : ControllerSettings
    params : RobotParams or cmdlib.model.Model, optional
        Robot parameters of the linearised model (Table I when None), or a model value
        (parameters and friction, e.g. :data:`cmdlib.model.PROTOTYPE_MODEL`).
    A, B : array_like, optional
        The model given directly to :func:`design_controller` (then ``params`` is unused).

    Returns
    -------
    MASKey
        ``settings``: the MAS fields and the model (``params``, or ``A``, ``B`` as given);
        ``version``: :func:`cmdlib.cache.source_version` of the design modules of
        :mod:`cmdlib.controller` (design, cost, constraints, layout, settings) and of the
        :mod:`cmdlib.sets` package (and of the :mod:`cmdlib.model` package and
        :mod:`cmdlib.params` for a linearised model).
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
    """Everything the dual-mode MPC needs, computed once by :func:`design_controller`.

    All arrays are read-only.  ``n_z = 8 + 4 n_c + 4 + 3 (n_r + 1)`` (no c_inf
    block when ``use_c_inf`` is False), ``m`` = number of MAS rows,
    ``n_w = 4 n_c + 4 + n_s``.  The sizes below are the CMD's; a design for another model has
    those of ``layout.model`` (:class:`cmdlib.controller.layout.ModelLayout`; the TWIP's subsystem:
    ``n_x = 6``, ``n_u = 2``, ``n_y = 2``).

    Attributes
    ----------
    settings : ControllerSettings
    params : object or None
        Robot parameters used (None when (A, B) were given directly).
    A, B : (8, 8), (8, 4) ndarray
        Discrete model (12).
    C : (3, 8) ndarray
        Output matrix selecting (x, y, phi).
    K : (4, 8) ndarray
        dlqr gain (13).
    Phi : (8, 8) ndarray
        A - B K.
    M_x, M_u : (8, 3), (4, 3) ndarray
        Steady-state maps (14).
    layout : ZLayout
        Slices of Z and Zh.
    Psi0 : (n_z, n_z) ndarray
        Autonomous model (35) without slack, before the change of variables.
    Psi : (n_z, n_z) ndarray
        Exact autonomous model in the feedforward coordinates Zh = [x; c_hat; c_inf; r].
    T_ff : (n_z, n_z) ndarray
        Change of variables Zh = T_ff Z (c_hat = c - L_r r).
    S : (n, n) ndarray
        Cost matrix (28) on [x; c; r] (the c_inf = 0 subspace), n = 8 + 4 n_c + 3 (n_r + 1).
    S_c, S_cr : (4 n_c, 4 n_c), (4 n_c, 3 (n_r + 1)) ndarray
        Blocks of S (28).
    S_cinf : (4, 4) ndarray
        Per-step steady-state cost of c_inf (36).
    L_r : (4 n_c, 3 (n_r + 1)) ndarray
        Feedforward -S_c^{-1} S_cr (30).
    P : (4, 3 (n_r + 1)) ndarray
        Feedforward matrix of Fig. 3 / (32).
    Gamma : (8, 3 (n_r + 1)) ndarray
        Reference block of the x-row of (34).
    G : (16, n_z) ndarray
        Per-step constraint rows (37) on Zh: [u; -u; y; -y] with y the outputs of
        x_{k + output_start}.
    f : (16,) ndarray
        Right-hand side of G (37).
    mas : MASResult
        Maximal admissible set {Zh : F Zh <= t} from :mod:`cmdlib.sets`.
    slack_map : (m, n_s) ndarray
        0/1 matrix: row q of F is softened by slack column j (F_w has -slack_map).
    slack_labels : tuple of str
        Label of each slack column, e.g. ``"theta_p[1]"``, ``"v_y[inf]"``.
    slack_weights : (n_s,) ndarray
        Diagonal of S_s (36).
    H : (n_w, n_w) ndarray
        QP Hessian blkdiag(S_c, W S_cinf, S_s) (36); the QP objective is w' H w.
    F_w, F_x, F_r : (m, n_w), (m, 8), (m, 3 (n_r + 1)) ndarray
        Constraint matrices: F_w w <= t - F_x x - F_r r.
    t : (m,) ndarray
        Constraint right-hand side.
    w_c_hat, w_c_inf, w_s : slice
        Slices of the decision vector w.
    n_s, dof : int
        Number of slacks and QP degrees of freedom n_w.
    design_time_s : float
        Wall-clock time of the design (including the MAS, or its cache load).
    """

    settings: ControllerSettings
    params: Any
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    K: np.ndarray
    Phi: np.ndarray
    M_x: np.ndarray
    M_u: np.ndarray
    layout: ZLayout
    Psi0: np.ndarray
    Psi: np.ndarray
    T_ff: np.ndarray
    S: np.ndarray
    S_c: np.ndarray
    S_cr: np.ndarray
    S_cinf: np.ndarray
    L_r: np.ndarray
    P: np.ndarray
    Gamma: np.ndarray
    G: np.ndarray
    f: np.ndarray
    mas: MASResult
    slack_map: np.ndarray
    slack_labels: tuple[str, ...]
    slack_weights: np.ndarray
    H: np.ndarray
    F_w: np.ndarray
    F_x: np.ndarray
    F_r: np.ndarray
    t: np.ndarray
    w_c_hat: slice
    w_c_inf: slice
    w_s: slice
    n_s: int
    dof: int
    design_time_s: float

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
        """QP degrees of freedom for each slack scheme on this MAS (Section III-G).

        Returns
        -------
        dict
            ``{"none": 4 n_c + 4, "shared": ..., "individual": 4 n_c + 4 + n_output_rows}``;
            "shared" is the trimmed count of this design if its scheme is "shared",
            otherwise recomputed from the MAS rows.
        """
        base = self.layout.model.n_u * self.settings.n_c + self.layout.n_cinf
        shared = base + len(slack_columns(self.mas, self.settings, "shared")[1])
        return {"none": base, "shared": shared, "individual": base + self.n_output_rows}

    def predicted_cost(self, x: Any, r_preview: Any, c: Any = None) -> float:
        """Predicted cost J = z' S z of (28) for c_inf = 0 (exact sum of the stage costs (21)).

        Parameters
        ----------
        x : (8,) array_like
            State x_k.
        r_preview : (n_r + 1, 3) or (3 (n_r + 1),) array_like
            Preview vector (18).
        c : (4 n_c,) array_like, optional
            Perturbation sequence; default the unconstrained optimum
            :math:`\\underline c = L_r \\underline r` (30).

        Returns
        -------
        float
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
        """The slack columns of III-G: label, weight (S_s of (36)) and MAS rows each softens.

        Returns
        -------
        list of dict
            ``{"slack", "weight", "MAS rows softened"}`` per column.
        """
        counts = self.slack_map.sum(axis=0)
        return [{"slack": label, "weight": float(w), "MAS rows softened": int(n)}
                for label, w, n in zip(self.slack_labels, self.slack_weights, counts)]

    def mas_rows_by_output(self) -> list[dict[str, Any]]:
        """The output rows of the MAS (38) per constrained output (the paper's "about 90", III-G).

        Returns
        -------
        list of dict
            Per output: ``"rows (upper + lower)"``, ``"predicted steps"`` (distinct steps >= 0
            with a row), ``"steady-state rows"``, ``"last predicted step"`` (-1 if only
            steady-state rows) and ``"(state, step) pairs"`` (distinct steps, the steady state
            counted as one).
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
        """Sizes and MAS statistics (Section III notebook).

        Returns
        -------
        dict
            Shapes of Psi, S, F (m x n_z), F_w; MAS rows (total/input/output), the
            determinedness index, converged flag, LP count, eps and build time;
            n_s, DoF and the DoF for each slack scheme.
        """
        mas = self.mas
        row = np.asarray(mas.row)
        return {
            "n_c": self.settings.n_c,
            "n_r": self.layout.n_r,
            "slack": self.settings.slack,
            "Psi_shape": tuple(self.Psi.shape),
            "S_shape": tuple(self.S.shape),
            "F_shape": tuple(np.asarray(mas.F).shape),
            "F_w_shape": tuple(self.F_w.shape),
            "mas_rows": int(row.size),
            "mas_input_rows": int(np.count_nonzero(row < 2 * self.layout.model.n_u)),
            "mas_output_rows": self.n_output_rows,
            "mas_steady_state_rows": int(np.count_nonzero(np.asarray(mas.step) < 0)),
            "mas_determinedness": int(mas.determinedness),
            "mas_converged": bool(mas.converged),
            "mas_n_lps": int(mas.n_lps),
            "mas_rows_before_removal": int(mas.n_rows_before_removal),
            "mas_eps": float(mas.eps),
            "mas_build_time_s": float(mas.build_time_s),
            "n_s": self.n_s,
            "dof": self.dof,
            "dof_by_scheme": self.dof_by_scheme(),
            "design_time_s": self.design_time_s,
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

    Computes K (13), M_x, M_u (14), the autonomous models Psi0 (35) and Psi
    (34)-(35) in feedforward coordinates, the exact cost S (27)-(28), the
    feedforward L_r, P (30)-(32), S_cinf (36), the constraint rows G, f (37),
    the maximal admissible set (38) and the QP data (36) with the slack scheme of
    III-G, each by its function (module docstring).  See the docstring of
    :mod:`cmdlib.controller` for the conventions and departures.

    Parameters
    ----------
    settings : ControllerSettings, optional
        Defaults to :func:`paper_settings`.  Its ``model_layout`` sizes the design
        (:class:`cmdlib.controller.layout.ModelLayout`: ``n_x``, ``n_u``, the reference and output
        indices); :class:`cmdlib.controller.TwipSettings` for the two-wheeled pendulum.
    params : RobotParams or cmdlib.model.Model, optional
        Robot parameters for :func:`cmdlib.model.linearise` (Table I by default), or a
        model value with parameters and friction (e.g. :data:`cmdlib.model.PROTOTYPE_MODEL`),
        or :data:`cmdlib.model.TWIP_MODEL` (with :class:`~cmdlib.controller.TwipSettings`:
        the design is then on its controllable subsystem, states ``1..6``).  The model must be
        the one the settings are sized for.
    A, B : (8, 8), (8, 4) ndarray, optional
        Discrete-time model at ``settings.Ts`` to use instead of linearising the
        robot (for tests and stand-in models).  Give both or neither; ``params``
        must then be None.
    use_cache : bool
        Cache the maximal admissible set (the only expensive stage, seconds to
        minutes) on disk with :func:`cmdlib.cache.cached`, keyed canonically by
        :func:`mas_cache_key` (the settings that define the set, the model and the
        source of the code that computes it).  A set that did not converge is never
        cached.  Everything else is recomputed (well under a second).
    accept_outer_mas : bool
        Design with the outer approximation when the MAS iteration does not converge
        (``design.mas.converged`` is then False; never cached).  By default a
        non-converged MAS is an error.

    Returns
    -------
    ControllerDesign

    Raises
    ------
    ValueError
        Unstabilisable (A, B), Q not detecting the unstable modes, an unreachable
        steady state, a non positive definite QP Hessian, or settings sized for another model.
    cmdlib.sets.MASNotConverged
        The MAS did not converge and ``accept_outer_mas`` is false.

    Notes
    -----
    Runs with every loaded OpenBLAS pinned to one thread (:class:`cmdlib.blas.single_blas_thread`):
    with two threads the QP rows differed by up to 5e-16, so a design would depend on the
    thread settings of the process that computed it.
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
