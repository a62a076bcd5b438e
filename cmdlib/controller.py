r"""Dual-mode model predictive controller of Section III (III-A to III-G).

This module builds the controller of Watson et al. (2019) once, offline
(:func:`design_controller`), and runs it online one sample at a time
(:class:`DualModeMPC`).  Everything that does not depend on the measured state
or on the reference preview is computed at design time; per step only the
right-hand side of the QP constraints is formed (two matrix-vector products),
the QP is solved and the control law (32) is evaluated.

Conventions (the lead's formulation, ``team/CONTROLLER_SPEC.md``)
-----------------------------------------------------------------
* Discrete model :math:`x_{k+1} = A x_k + B u_k` (ZOH at :math:`T_s`), output
  :math:`y = C x` with :math:`C = [I_3\ 0]` selecting :math:`(x, y, \phi)`.
  :math:`n_x = 8`, :math:`n_u = 4`, :math:`n_y = 3`.
* :math:`K` = ``control.dlqr(A, B, Q, R)``, :math:`\Phi = A - BK` (Schur stable).
* Steady state (14): :math:`[M_x; M_u] = \mathrm{pinv}([[C, 0], [A - I, B]])[:, :n_y]`
  (a pseudo-inverse because :math:`B` has rank 3; the residual of the steady
  state equations is checked, so an unreachable output is an error).
* Preview vector :math:`\underline r_k = [r_{k+1}; \dots; r_{k+n_r+1}]`
  (:math:`n_r + 1` blocks of 3, the last one is held, (18)).
* Perturbations :math:`\underline c_k = [c_k; \dots; c_{k+n_c-1}]` (:math:`n_c`
  blocks of 4) and the constant :math:`c_\infty` used for all steps
  :math:`\ge n_c` (35).
* Control law :math:`u_k = -K x_k + (K M_x + M_u) r_{k+1} + c_k` ((13) + (16) with
  target :math:`r_{k+1}`), hence
  :math:`x_{k+1} = \Phi x_k + B c_k + (I - \Phi) M_x r_{k+1}`.
* Stage cost :math:`l_k = |x_{k+1} - M_x r_{k+1}|_Q^2 + |u_k - M_u r_{k+1}|_R^2`,
  :math:`J = \sum_{k \ge 0} l_k` (21).
* Slack-free autonomous state :math:`Z = [x; \underline c; c_\infty; \underline r]`
  with matrix ``Psi0`` (35 without the slack block); after the feedforward
  change of variables :math:`\underline c = \hat{\underline c} + L_r \underline r`
  the state is :math:`\hat Z = [x; \hat{\underline c}; c_\infty; \underline r]`
  with matrix ``Psi`` = :math:`T \Psi_0 T^{-1}`.
* QP decision :math:`w = [\hat{\underline c}; c_\infty; \underline s]`,
  :math:`\min_w w^T H w` s.t. :math:`F_w w \le t - F_x x_k - F_r \underline r_k`
  with :math:`H = \mathrm{blkdiag}(S_c, W S_{c_\infty}, S_s)` (36).

Departures from the printed equations (cited by the Section III notebook)
--------------------------------------------------------------------------
1. (13), (16), (17): the law uses the *next* reference :math:`r_{k+1}` as target
   (the first block of the preview vector of (18)); the paper's indices mix
   :math:`r_k` and :math:`r_{k+1}`.  P of Fig. 3 / (32) multiplies the preview
   vector :math:`\underline r_{k+1}` of (18), and so does P in (37) (which
   prints :math:`D_{r_k}`).
2. (19) prints :math:`n_c + 1` perturbation blocks; the control horizon has
   :math:`n_c` blocks :math:`c_k .. c_{k+n_c-1}`, as (13) defines it.
3. (20): the reference term is :math:`+(I - \Phi) M_x D_{r1}` (the sign of (34)),
   not :math:`(\Phi - I) M_x D_{r1}`.
4. (22)-(23): :math:`K_{xss}` and :math:`K_{uss}` are garbled (the :math:`u`
   deviation needs :math:`-K` on :math:`x`); the stage cost used here is the
   exact one of the control law, see :func:`design_controller`.
5. (27)-(28): :math:`\Psi` has unit eigenvalues (held reference, :math:`c_\infty`),
   so the Lyapunov series of (27) does not converge in the coordinates of (28)
   (the authors' code moves the eigenvalues to :math:`1 - 10^{-15}`).  Here
   :math:`S` is computed exactly on the :math:`c_\infty = 0` subspace in
   deviation coordinates (:math:`\tilde x = x - M_x \bar r`,
   :math:`\delta r_i = r_i - \bar r`, :math:`\bar r` = last preview block), in which
   the dynamics are strictly stable, and mapped back.
6. (34): the change of variables :math:`\underline c = \hat{\underline c} + L_r
   \underline r` also changes the :math:`\hat{\underline c}` row, which gains the
   term :math:`(D_c L_r - L_r D_r)\underline r`; (34) omits it.  It is kept, so
   ``Psi`` is the exact prediction model in the feedforward coordinates for any
   :math:`n_r`.  For :math:`n_r \le n_c` (the paper's :math:`n_r = n_c`) the term
   vanishes identically (to rounding): the unconstrained optimum is time
   consistent, its perturbations are zero from step :math:`n_r` on (after the
   last previewed change the LQR law is optimal, :math:`S_{xc} = 0`), so shifting
   the optimal sequence gives the optimal sequence of the shifted preview.  The
   printed (34) is then exact; for :math:`n_r > n_c` it is not.
   :math:`\Gamma = B D_{c1} L_r + (I - \Phi) M_x D_{r1}` as printed.
7. (36): the exact infinite-horizon cost of :math:`c_\infty \ne 0` is infinite.
   :math:`S_{c_\infty}` is the per-step steady-state cost of a constant
   perturbation, :math:`N = (I - \Phi)^{-1} B`,
   :math:`S_{c_\infty} = N^T Q N + (I - K N)^T R (I - K N)`, weighted by
   :math:`W = 500` (the author's :math:`W = 10^{-12}` times his Lyapunov nudge
   :math:`1/(1 - (1 - 10^{-15})^2) \approx 5 \times 10^{14}`).
8. (37)-(38): input rows :math:`|u_j| \le \bar\tau` at predicted steps
   :math:`j \ge 0`, output rows at predicted steps :math:`j \ge` ``output_start``
   (default 0: the current state, as (37) applies :math:`G` to :math:`Z_k`; its
   individual slack only absorbs an existing violation).  With ``output_start = 1``
   the per-step block is :math:`G = [G_u; G_y \Psi]`; the output rows carry slacks only after the
   MAS is computed (footnote 1).  Slacks enter with coefficient :math:`-1` in
   both the upper and lower bound row of a state (37).  They are not
   constrained to be non-negative: a negative slack only tightens the rows it
   enters and costs more, so the minimiser has :math:`s \ge 0` anyway.
9. III-G: the MAS of Gilbert and Tan is computed with :math:`\epsilon`-tightened
   steady-state rows (``mas_eps``) because the autonomous model is only
   marginally stable; this shrinks the admissible steady states by the factor
   :math:`1 - \epsilon` (default :math:`\epsilon = 10^{-3}`).

Safe action (a solve that fails)
--------------------------------
The previous step's perturbation sequence, shifted one step with :math:`c_\infty`
appended, is feasible for the nominal model (dual-mode recursive feasibility).
The shift is made on the *actual* perturbations :math:`\underline c = \hat{\underline c}
+ L_r \underline r` (shifting :math:`\hat{\underline c}` itself would be wrong by
:math:`(D_c L_r - L_r D_r)\underline r`), then mapped back to :math:`\hat{\underline c}`
with the current preview.  Slacks are set to the smallest non-negative values
that make the softened rows hold for that perturbation.  Without a previous
solution the unconstrained law (:math:`w = 0`) is used.  If the resulting input
exceeds the torque limit it is clipped and the step is flagged.  A backend that
raises counts as a failed solve (logged with its traceback).  Repeated failures
keep shifting, so after :math:`n_c` of them the plan is the terminal law with
:math:`c_\infty`.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg

__all__ = [
    "N_X",
    "N_U",
    "N_Y",
    "OUTPUT_NAMES",
    "OUTPUT_STATE_INDICES",
    "SLACK_SCHEMES",
    "Limits",
    "ControllerSettings",
    "paper_settings",
    "fig5_settings",
    "fig6_settings",
    "ZLayout",
    "ControllerDesign",
    "design_controller",
    "StepResult",
    "DualModeMPC",
]

logger = logging.getLogger(__name__)

#: Number of states, inputs and tracked outputs of the robot model (Section III).
N_X, N_U, N_Y = 8, 4, 3
#: Output-constrained states (37), in the order used by all per-state tuples.
OUTPUT_NAMES = ("theta_p", "v_x", "v_y", "phi_dot")
#: Their indices in the state x = [x, y, phi, theta_p, v_x, v_y, phi_dot, theta_p_dot].
OUTPUT_STATE_INDICES = (3, 4, 5, 6)
#: Slack schemes of Section III-G.
SLACK_SCHEMES = ("shared", "individual", "none")

#: Torque limits are never exceeded by more than this (N m).
INPUT_LIMIT_TOL = 1e-9
#: Tolerance of the QP-free membership test F_x x + F_r r <= t (MAS check).
IN_MAS_TOL = 1e-9


# --------------------------------------------------------------------------- settings
def _float_tuple(name: str, value: Any, length: int) -> tuple[float, ...]:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a sequence of {length} numbers, got {value!r}") from exc
    if arr.ndim != 1 or arr.shape[0] != length:
        raise ValueError(f"{name} must have length {length}, got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return tuple(float(v) for v in arr)


def _int_tuple(name: str, value: Any, length: int) -> tuple[int, ...]:
    try:
        items = tuple(value)
    except TypeError as exc:
        raise ValueError(f"{name} must be a sequence of {length} integers, got {value!r}") from exc
    if len(items) != length:
        raise ValueError(f"{name} must have length {length}, got {value!r}")
    out = []
    for v in items:
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise ValueError(f"{name} must contain integers, got {value!r}")
        out.append(int(v))
    return tuple(out)


@dataclass(frozen=True)
class Limits:
    """Constraint limits of Section III-F (37), all symmetric about zero.

    Parameters
    ----------
    torque : float
        Wheel torque limit :math:`\\bar\\tau` (N m), a hard constraint on each of the
        four inputs.
    theta_p, v_x, v_y, phi_dot : float
        Soft output limits on the lean angle (rad), body velocities (m/s) and yaw
        rate (rad/s).  Defaults from ``REFERENCE_SETTINGS.md``.
    """

    torque: float = 0.1
    theta_p: float = 0.3
    v_x: float = 1.0
    v_y: float = 1.0
    phi_dot: float = 4.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise ValueError(f"limits.{f.name} must be a number, got {value!r}")
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"limits.{f.name} must be finite and > 0, got {value!r}")
            object.__setattr__(self, f.name, float(value))

    @property
    def output_vector(self) -> np.ndarray:
        """(4,) ndarray: output limits in the order of :data:`OUTPUT_NAMES`."""
        return np.array([self.theta_p, self.v_x, self.v_y, self.phi_dot])


@dataclass(frozen=True)
class ControllerSettings:
    """Immutable, validated settings of the dual-mode MPC (Section III).

    Make variants with :func:`dataclasses.replace`.  Defaults are the settings
    of the simulation figures (``REFERENCE_SETTINGS.md``).

    Parameters
    ----------
    Ts : float
        Sampling period (s), Section III-E.
    n_c : int
        Control horizon: number of free perturbation blocks (13), >= 1.
    n_r : int or None
        Preview horizon (18): the preview vector holds ``n_r + 1`` references.
        ``None`` (stored as such) means ``n_r = n_c``, the paper's choice; the
        value in force is :attr:`n_preview`.
    Q : sequence of 8 floats
        Diagonal of the state weight of (21), >= 0.
    R : float, 4 floats or 4x4 nested sequence
        Input weight of (21): a scalar times :math:`I_4`, a diagonal, or a full
        symmetric positive definite matrix.  Stored as a 4x4 nested tuple.
    limits : Limits
        Constraint limits (37).
    slack : {"shared", "individual", "none"}
        Slack scheme of III-G: individual slacks for the first ``n_i`` predicted
        steps of each output and one shared slack for the rest ("shared"), one
        slack per output constraint row ("individual"), or hard output
        constraints ("none").
    n_i : 4 ints
        Individual-slack horizon per output (theta_p, v_x, v_y, phi_dot),
        ``0 <= n_i <= n_c``.
    slack_weights_initial, slack_weights_shared : 4 floats
        Diagonal of :math:`S_s` (36) for the individual slacks of the first
        ``n_i`` steps and for the shared infinite-horizon slack, per output in
        the order (theta_p, v_x, v_y, phi_dot).  In the "individual" scheme a row
        of a step ``<= n_i`` gets the initial weight, any later row the shared one.
    c_inf_weight : float
        :math:`W` of (36), > 0; :math:`S_{c_\\infty}` is a per-step cost (see the
        module docstring), so 500 reproduces the author's 1e-12.
    use_c_inf : bool
        Include the constant perturbation :math:`c_\\infty` (III-D).
    mas_tol : float
        Tolerance of the MAS LPs (redundancy and termination tests).
    mas_eps : float
        Gilbert-Tan tightening of the steady-state rows of the MAS:
        steady states must satisfy :math:`G \\Psi_\\infty Z \\le (1 - \\epsilon) f`.
        Guarantees finite determination with the marginally stable model;
        ``0 < mas_eps < 1``.  Default 1e-3 (as :mod:`cmdlib.sets`); for the
        paper settings any eps <= 1e-3 gives the identical set, i.e. the
        tightening never binds there.
    output_start : {0, 1}
        First predicted step that carries the soft output rows of (37).  0 (default)
        applies them to the current state as (37) does (``G Z_k``): the first
        individual slack then only absorbs a violation that already exists, and
        ``n_i = 1`` means "no cheap slack on any future step".  1 starts at
        :math:`x_{k+1}`; with the near-zero initial slack weights the controller
        then violates v_x and phi_dot at every step by planning to violate only at
        the next one (see the Section III notebook).
    """

    Ts: float = 0.035
    n_c: int = 10
    n_r: int | None = None
    Q: tuple[float, ...] = (1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.01)
    R: Any = 0.2
    limits: Limits = field(default_factory=Limits)
    slack: str = "shared"
    n_i: tuple[int, ...] = (3, 1, 3, 1)
    slack_weights_initial: tuple[float, ...] = (1e4, 1e-5, 1e-5, 1e-5)
    slack_weights_shared: tuple[float, ...] = (1e5, 1e5, 1e2, 1e2)
    c_inf_weight: float = 500.0
    use_c_inf: bool = True
    mas_tol: float = 1e-9
    mas_eps: float = 1e-3
    output_start: int = 0

    def __post_init__(self) -> None:
        setv = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731

        if not isinstance(self.Ts, (int, float, np.floating, np.integer)) or isinstance(self.Ts, bool):
            raise ValueError(f"Ts must be a number, got {self.Ts!r}")
        if not np.isfinite(self.Ts) or self.Ts <= 0:
            raise ValueError(f"Ts must be > 0, got {self.Ts!r}")
        setv("Ts", float(self.Ts))

        if isinstance(self.n_c, bool) or not isinstance(self.n_c, (int, np.integer)):
            raise ValueError(f"n_c must be an integer, got {self.n_c!r}")
        if self.n_c < 1:
            raise ValueError(f"n_c must be >= 1, got {self.n_c!r}")
        setv("n_c", int(self.n_c))
        if self.n_r is not None:
            if isinstance(self.n_r, bool) or not isinstance(self.n_r, (int, np.integer)):
                raise ValueError(f"n_r must be an integer or None, got {self.n_r!r}")
            if self.n_r < 0:
                raise ValueError(f"n_r must be >= 0, got {self.n_r!r}")
            setv("n_r", int(self.n_r))

        Q = _float_tuple("Q", self.Q, N_X)
        if min(Q) < 0:
            raise ValueError(f"Q must be positive semi-definite (diagonal >= 0), got {Q!r}")
        setv("Q", Q)

        R = self.R
        R_arr = np.asarray(R, dtype=float) if not isinstance(R, str) else None
        if R_arr is None or R_arr.ndim > 2:
            raise ValueError(f"R must be a scalar, 4 diagonal values or a 4x4 matrix, got {R!r}")
        if R_arr.ndim == 0:
            R_arr = float(R_arr) * np.eye(N_U)
        elif R_arr.ndim == 1:
            if R_arr.shape != (N_U,):
                raise ValueError(f"R diagonal must have length {N_U}, got {R!r}")
            R_arr = np.diag(R_arr)
        elif R_arr.shape != (N_U, N_U):
            raise ValueError(f"R must be {N_U}x{N_U}, got shape {R_arr.shape}")
        if not np.all(np.isfinite(R_arr)):
            raise ValueError(f"R must be finite, got {R!r}")
        if not np.allclose(R_arr, R_arr.T, rtol=0, atol=1e-12 * max(1.0, np.abs(R_arr).max())):
            raise ValueError(f"R must be symmetric, got {R!r}")
        if np.linalg.eigvalsh(R_arr).min() <= 0:
            raise ValueError(f"R must be positive definite, got {R!r}")
        setv("R", tuple(tuple(float(v) for v in row) for row in R_arr))

        if not isinstance(self.limits, Limits):
            raise ValueError(f"limits must be a Limits instance, got {self.limits!r}")
        if self.slack not in SLACK_SCHEMES:
            raise ValueError(f"slack must be one of {SLACK_SCHEMES}, got {self.slack!r}")

        n_i = _int_tuple("n_i", self.n_i, len(OUTPUT_NAMES))
        for name, v in zip(OUTPUT_NAMES, n_i):
            if v < 0 or v > self.n_c:
                raise ValueError(f"n_i must satisfy 0 <= n_i <= n_c = {self.n_c}, got n_i[{name}] = {v}")
        setv("n_i", n_i)

        for name in ("slack_weights_initial", "slack_weights_shared"):
            w = _float_tuple(name, getattr(self, name), len(OUTPUT_NAMES))
            if min(w) <= 0:
                raise ValueError(f"{name} must be > 0, got {w!r}")
            setv(name, w)

        for name in ("c_inf_weight", "mas_tol"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
                raise ValueError(f"{name} must be a number, got {v!r}")
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be > 0, got {v!r}")
            setv(name, float(v))
        v = self.mas_eps
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
            raise ValueError(f"mas_eps must be a number, got {v!r}")
        if not 0 < v < 1:
            raise ValueError(f"mas_eps must satisfy 0 < mas_eps < 1, got {v!r}")
        setv("mas_eps", float(v))
        if self.output_start not in (0, 1) or isinstance(self.output_start, bool):
            raise ValueError(f"output_start must be 0 or 1, got {self.output_start!r}")
        setv("output_start", int(self.output_start))
        if not isinstance(self.use_c_inf, (bool, np.bool_)):
            raise ValueError(f"use_c_inf must be a bool, got {self.use_c_inf!r}")
        setv("use_c_inf", bool(self.use_c_inf))

    @property
    def n_preview(self) -> int:
        """The preview horizon n_r in force: ``n_r``, or ``n_c`` when ``n_r`` is None.

        ``n_r = None`` is stored as given, so ``dataclasses.replace(s, n_c=28)``
        previews 28 steps too.
        """
        return self.n_c if self.n_r is None else self.n_r

    @property
    def Q_matrix(self) -> np.ndarray:
        """(8, 8) ndarray: the state weight Q of (21)."""
        return np.diag(self.Q)

    @property
    def R_matrix(self) -> np.ndarray:
        """(4, 4) ndarray: the input weight R of (21)."""
        return np.array(self.R, dtype=float)


def paper_settings() -> ControllerSettings:
    """Settings of the simulation figures (Figs 7-11 at n_c = 10, ``REFERENCE_SETTINGS.md``).

    Returns
    -------
    ControllerSettings
        T_s = 0.035 s, n_c = n_r = 10, Q = diag(1, 1, 1, 0, 0, 0, 0, 0.01),
        R = 0.2 I_4, shared slacks with n_i = (3, 1, 3, 1), W = 500.
    """
    return ControllerSettings()


def fig5_settings(n_c: int) -> ControllerSettings:
    """Settings of Fig. 5: Q = diag(1, 1, 1, 0, 0, 0, 0, 0), R = 0.1 I_4 (Section III-E).

    Parameters
    ----------
    n_c : int
        Control horizon (the figure uses 1, 2, 4, 8, 16).
    Returns
    -------
    ControllerSettings
        Other fields at their defaults, with ``n_i`` capped at ``n_c``.
    """
    return ControllerSettings(n_c=n_c, Q=(1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0), R=0.1,
                              n_i=tuple(min(v, n_c) for v in (3, 1, 3, 1)))


def fig6_settings(n_c: int) -> ControllerSettings:
    """Settings of Fig. 6: Q = diag(1, 1, 1, 0, 0, 0, 0, 0.01), R = 0.2 I_4 (Section III-H).

    Parameters
    ----------
    n_c : int
        Control horizon.
    Returns
    -------
    ControllerSettings
        Other fields at their defaults, with ``n_i`` capped at ``n_c``.
    """
    return ControllerSettings(n_c=n_c, Q=(1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.01), R=0.2,
                              n_i=tuple(min(v, n_c) for v in (3, 1, 3, 1)))


# --------------------------------------------------------------------------- layout
@dataclass(frozen=True)
class ZLayout:
    """Index slices of the slack-free autonomous state Z = [x; c; c_inf; r] (35).

    Parameters
    ----------
    n_c, n_r : int
        Control and preview horizons; ``c`` has ``n_c`` blocks of 4 and ``r`` has
        ``n_r + 1`` blocks of 3.
    use_c_inf : bool
        Whether the c_inf block (4) is present.
    """

    n_c: int
    n_r: int
    use_c_inf: bool = True

    @property
    def n_cinf(self) -> int:
        """Size of the c_inf block (4, or 0 without c_inf)."""
        return N_U if self.use_c_inf else 0

    @property
    def x(self) -> slice:
        """Slice of the state x (8)."""
        return slice(0, N_X)

    @property
    def c(self) -> slice:
        """Slice of the perturbation sequence (4 n_c)."""
        return slice(N_X, N_X + N_U * self.n_c)

    @property
    def c_inf(self) -> slice:
        """Slice of c_inf (4 or empty)."""
        return slice(self.c.stop, self.c.stop + self.n_cinf)

    @property
    def r(self) -> slice:
        """Slice of the preview vector (3 (n_r + 1))."""
        return slice(self.c_inf.stop, self.c_inf.stop + N_Y * (self.n_r + 1))

    @property
    def n_z(self) -> int:
        """Dimension of Z."""
        return self.r.stop


# --------------------------------------------------------------------------- design
def _block_selector(n_blocks: int, size: int, index: int) -> np.ndarray:
    """(size, n_blocks * size) ndarray selecting block ``index``."""
    E = np.zeros((size, n_blocks * size))
    E[:, index * size:(index + 1) * size] = np.eye(size)
    return E


def _shift(n_blocks: int, size: int, hold_last: bool) -> np.ndarray:
    """Block up-shift D_c (19) (last block zero) or D_r (18) (last block held)."""
    D = np.eye(n_blocks * size, k=size)
    if hold_last:
        D[-size:, -size:] = np.eye(size)
    return D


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


def _check_model(A: np.ndarray, B: np.ndarray, Q: np.ndarray) -> None:
    if A.shape != (N_X, N_X) or B.shape != (N_X, N_U):
        raise ValueError(f"A, B must have shapes ({N_X}, {N_X}), ({N_X}, {N_U}); got {A.shape}, {B.shape}")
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


def _dlqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    import control

    K, _, _ = control.dlqr(A, B, Q, R)
    return np.asarray(K, dtype=float)


def _steady_state_maps(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """M_x (8, 3), M_u (4, 3) of (14) by pseudo-inverse, with the residual checked."""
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


@dataclass(frozen=True, eq=False)
class ControllerDesign:
    """Everything the dual-mode MPC needs, computed once by :func:`design_controller`.

    All arrays are read-only.  ``n_z = 8 + 4 n_c + 4 + 3 (n_r + 1)`` (no c_inf
    block when ``use_c_inf`` is False), ``m`` = number of MAS rows,
    ``n_w = 4 n_c + 4 + n_s``.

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
        Per-step constraint rows on Zh: [u; -u; y; -y] with y = outputs of x_{+1}.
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
    mas: Any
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

    # blocks of S (28) on [x; c; r]
    @property
    def _s_slices(self) -> tuple[slice, slice, slice]:
        n_c4 = N_U * self.settings.n_c
        return slice(0, N_X), slice(N_X, N_X + n_c4), slice(N_X + n_c4, self.S.shape[0])

    @property
    def S_x(self) -> np.ndarray:
        """(8, 8) ndarray: x-block of S (28)."""
        sx, _, _ = self._s_slices
        return self.S[sx, sx]

    @property
    def S_xc(self) -> np.ndarray:
        """(8, 4 n_c) ndarray: x-c block of S (28); zero up to rounding."""
        sx, sc, _ = self._s_slices
        return self.S[sx, sc]

    @property
    def S_xr(self) -> np.ndarray:
        """(8, 3 (n_r + 1)) ndarray: x-r block of S (28)."""
        sx, _, sr = self._s_slices
        return self.S[sx, sr]

    @property
    def S_r(self) -> np.ndarray:
        """(3 (n_r + 1), 3 (n_r + 1)) ndarray: r-block of S (28)."""
        _, _, sr = self._s_slices
        return self.S[sr, sr]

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
        return int(np.count_nonzero(np.asarray(self.mas.row) >= 2 * N_U))

    def dof_by_scheme(self) -> dict[str, int]:
        """QP degrees of freedom for each slack scheme on this MAS (Section III-G).

        Returns
        -------
        dict
            ``{"none": 4 n_c + 4, "shared": ..., "individual": 4 n_c + 4 + n_output_rows}``;
            "shared" is the trimmed count of this design if its scheme is "shared",
            otherwise recomputed from the MAS rows.
        """
        base = N_U * self.settings.n_c + self.layout.n_cinf
        shared = base + len(_slack_columns(self.mas, self.settings, "shared")[1])
        return {"none": base, "shared": shared, "individual": base + self.n_output_rows}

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
            "mas_input_rows": int(np.count_nonzero(row < 2 * N_U)),
            "mas_output_rows": self.n_output_rows,
            "mas_steady_state_rows": int(np.count_nonzero(np.asarray(mas.step) < 0)),
            "mas_determinedness": int(mas.determinedness),
            "mas_converged": bool(mas.converged),
            "mas_n_lps": int(mas.n_lps),
            "mas_rows_before_removal": int(getattr(mas, "n_rows_before_removal", row.size)),
            "mas_eps": float(mas.eps),
            "mas_build_time_s": float(mas.build_time_s),
            "n_s": self.n_s,
            "dof": self.dof,
            "dof_by_scheme": self.dof_by_scheme(),
            "design_time_s": self.design_time_s,
        }


def _slack_columns(mas: Any, settings: ControllerSettings, scheme: str):
    """Assign a slack column to each MAS output row (Section III-G).

    Returns
    -------
    col_of_row : (m,) int ndarray
        Slack column of each MAS row, -1 for unsoftened rows.
    labels : list of str
        Label per column (only columns some row uses: trimmed).
    weights : list of float
        S_s diagonal per column.
    """
    rows = np.asarray(mas.row, dtype=int)
    steps = np.asarray(mas.step, dtype=int)
    m = rows.size
    col_of_row = -np.ones(m, dtype=int)
    if scheme == "none":
        return col_of_row, [], []
    n_out = len(OUTPUT_NAMES)
    keys: list[tuple] = []
    for q in range(m):
        g = rows[q]
        if g < 2 * N_U:
            continue
        i = (g - 2 * N_U) % n_out
        start = settings.output_start
        p = steps[q] + start if steps[q] >= 0 else np.inf  # predicted step of the output
        individual = p < start + settings.n_i[i]
        if scheme == "shared":
            key = (i, int(p) if individual else np.inf)
        else:
            key = (i, p, q)
        keys.append((q, key))
    # canonical column order: per output, increasing step, shared last
    uniq = sorted({k for _, k in keys}, key=lambda k: (k[0], k[1], k[2] if len(k) > 2 else 0))
    index = {k: j for j, k in enumerate(uniq)}
    for q, key in keys:
        col_of_row[q] = index[key]
    labels, weights = [], []
    for k in uniq:
        i, p = k[0], k[1]
        step = "inf" if not np.isfinite(p) else str(int(p))
        if scheme == "shared":
            labels.append(f"{OUTPUT_NAMES[i]}[{step}]")
        else:
            sign = "+" if (rows[k[2]] - 2 * N_U) < n_out else "-"
            labels.append(f"{OUTPUT_NAMES[i]}[{step}]{sign}#{k[2]}")
        initial = np.isfinite(p) and p <= settings.n_i[i]
        weights.append(settings.slack_weights_initial[i] if initial else settings.slack_weights_shared[i])
    return col_of_row, labels, weights


def _readonly(*arrays: np.ndarray) -> None:
    for a in arrays:
        a.flags.writeable = False


def _maximal_admissible_set(Psi: np.ndarray, G: np.ndarray, f: np.ndarray,
                            settings: ControllerSettings, use_cache: bool) -> Any:
    """MAS of (38) by :func:`cmdlib.sets.maximal_admissible_set`, cached on disk.

    The cache key is the exact input of the set computation (Psi, G, f, eps,
    tol) plus the source version of :mod:`cmdlib.sets`, so designs that differ
    only in slack scheme, slack weights or W share one MAS, and a stale result is
    impossible.
    """
    from cmdlib import sets

    def compute() -> Any:
        return sets.maximal_admissible_set(Psi, G, f, eps=settings.mas_eps, tol=settings.mas_tol)

    if not use_cache:
        return compute()
    try:
        from cmdlib.cache import cached, source_version
    except ImportError:
        return compute()
    key = {"Psi": np.ascontiguousarray(Psi), "G": np.ascontiguousarray(G), "f": np.ascontiguousarray(f),
           "eps": settings.mas_eps, "tol": settings.mas_tol}
    return cached("controller-mas", key, compute, version=source_version(sets))


def _compute_design(settings: ControllerSettings, params: Any, A: np.ndarray, B: np.ndarray,
                    use_cache: bool = True) -> ControllerDesign:
    t_start = time.perf_counter()
    A = np.array(A, dtype=float)
    B = np.array(B, dtype=float)
    Q = settings.Q_matrix
    R = settings.R_matrix
    _check_model(A, B, Q)
    n_c, n_r = settings.n_c, settings.n_preview
    n_c4, n_rp = N_U * n_c, N_Y * (n_r + 1)
    lay = ZLayout(n_c, n_r, settings.use_c_inf)
    C = np.hstack([np.eye(N_Y), np.zeros((N_Y, N_X - N_Y))])

    # (13)-(16): unconstrained law and steady state
    K = _dlqr(A, B, Q, R)
    Phi = A - B @ K
    rho = max(abs(np.linalg.eigvals(Phi)))
    if rho >= 1:
        raise ValueError(f"A, B: dlqr returned a closed loop that is not Schur stable (rho = {rho})")
    M_x, M_u = _steady_state_maps(A, B, C)
    I_x = np.eye(N_X)

    D_c = _shift(n_c, N_U, hold_last=False)
    E_c = _block_selector(n_c, N_U, n_c - 1).T
    D_c1 = _block_selector(n_c, N_U, 0)
    D_r = _shift(n_r + 1, N_Y, hold_last=True)
    D_r1 = _block_selector(n_r + 1, N_Y, 0)

    # (35) without slack, before the change of variables
    n_z = lay.n_z
    Psi0 = np.zeros((n_z, n_z))
    Psi0[lay.x, lay.x] = Phi
    Psi0[lay.x, lay.c] = B @ D_c1
    Psi0[lay.x, lay.r] = (I_x - Phi) @ M_x @ D_r1
    Psi0[lay.c, lay.c] = D_c
    if lay.use_c_inf:
        Psi0[lay.c, lay.c_inf] = E_c
        Psi0[lay.c_inf, lay.c_inf] = np.eye(N_U)
    Psi0[lay.r, lay.r] = D_r

    # (27)-(28): exact cost in deviation coordinates [xt; c; dr] on the c_inf = 0 subspace.
    # xt = x - M_x rbar, dr_i = r_i - rbar (i = 1..n_r), rbar = last preview block.
    n_dr = N_Y * n_r
    n_dev = N_X + n_c4 + n_dr
    n_full = N_X + n_c4 + n_rp
    E_last = _block_selector(n_r + 1, N_Y, n_r)
    T_dev = np.zeros((n_dev, n_full))
    T_dev[:N_X, :N_X] = I_x
    T_dev[:N_X, N_X + n_c4:] = -M_x @ E_last
    T_dev[N_X:N_X + n_c4, N_X:N_X + n_c4] = np.eye(n_c4)
    if n_r > 0:
        T_dev[N_X + n_c4:, N_X + n_c4:] = np.hstack([np.eye(n_dr), np.zeros((n_dr, N_Y))]) \
            - np.tile(E_last, (n_r, 1))
        Dd1 = _block_selector(n_r, N_Y, 0)
    else:
        Dd1 = np.zeros((N_Y, 0))
    A_dev = np.zeros((n_dev, n_dev))
    A_dev[:N_X, :N_X] = Phi
    A_dev[:N_X, N_X:N_X + n_c4] = B @ D_c1
    A_dev[:N_X, N_X + n_c4:] = (I_x - Phi) @ M_x @ Dd1
    A_dev[N_X:N_X + n_c4, N_X:N_X + n_c4] = D_c
    if n_r > 0:
        A_dev[N_X + n_c4:, N_X + n_c4:] = _shift(n_r, N_Y, hold_last=False)
    # x_{k+1} - M_x r_{k+1} = Phi (xt - M_x dr_1) + B c_1;  u_k - M_u r_{k+1} = -K (xt - M_x dr_1) + c_1
    E_x = np.hstack([Phi, B @ D_c1, -Phi @ M_x @ Dd1])
    E_u = np.hstack([-K, D_c1, K @ M_x @ Dd1])
    L = E_x.T @ Q @ E_x + E_u.T @ R @ E_u
    S_dev = scipy.linalg.solve_discrete_lyapunov(A_dev.T, L)
    S_dev = 0.5 * (S_dev + S_dev.T)
    resid = np.abs(A_dev.T @ S_dev @ A_dev + L - S_dev).max()
    if not np.isfinite(resid) or resid > 1e-8 * max(1.0, np.abs(S_dev).max()):
        raise ValueError(f"cost Lyapunov equation (27) solved inaccurately (residual {resid:.2e})")
    S = T_dev.T @ S_dev @ T_dev
    S = 0.5 * (S + S.T)
    sc = slice(N_X, N_X + n_c4)
    sr = slice(N_X + n_c4, n_full)
    S_c = S[sc, sc].copy()
    S_cr = S[sc, sr].copy()

    # (30)-(32): feedforward
    cho = scipy.linalg.cho_factor(S_c)
    L_r = -scipy.linalg.cho_solve(cho, S_cr)
    P = (K @ M_x + M_u) @ D_r1 + D_c1 @ L_r
    Gamma = B @ D_c1 @ L_r + (I_x - Phi) @ M_x @ D_r1
    T_ff = np.eye(n_z)
    T_ff[lay.c, lay.r] = -L_r
    T_inv = np.eye(n_z)
    T_inv[lay.c, lay.r] = L_r
    Psi = T_ff @ Psi0 @ T_inv

    # (36): per-step steady-state cost of c_inf
    N = np.linalg.solve(I_x - Phi, B)
    IKN = np.eye(N_U) - K @ N
    S_cinf = N.T @ Q @ N + IKN.T @ R @ IKN
    S_cinf = 0.5 * (S_cinf + S_cinf.T)

    # (37): per-step rows on Zh: u_j and outputs of x_{j + output_start}
    G_u = np.zeros((N_U, n_z))
    G_u[:, lay.x] = -K
    G_u[:, lay.c] = D_c1
    G_u[:, lay.r] = P
    E_y = np.zeros((len(OUTPUT_NAMES), n_z))
    E_y[np.arange(len(OUTPUT_NAMES)), list(OUTPUT_STATE_INDICES)] = 1.0
    G_y = E_y if settings.output_start == 0 else E_y @ Psi
    G = np.vstack([G_u, -G_u, G_y, -G_y])
    lim = settings.limits
    f = np.concatenate([np.full(2 * N_U, lim.torque), lim.output_vector, lim.output_vector])

    # III-F: maximal admissible set on the slack-free Zh
    mas = _maximal_admissible_set(Psi, G, f, settings, use_cache)
    if not mas.converged:
        logger.warning("MAS did not converge (n_c=%d, eps=%g, %d rows); the terminal set is "
                       "an outer approximation", n_c, settings.mas_eps, np.asarray(mas.row).size)
    F = np.asarray(mas.F, dtype=float)
    t = np.array(mas.t, dtype=float)
    m = F.shape[0]

    # III-G: slack columns by provenance, trimmed to those used
    col_of_row, labels, weights = _slack_columns(mas, settings, settings.slack)
    n_s = len(labels)
    slack_map = np.zeros((m, n_s))
    used = col_of_row >= 0
    slack_map[np.nonzero(used)[0], col_of_row[used]] = 1.0

    F_w = np.hstack([F[:, lay.c], F[:, lay.c_inf], -slack_map])
    F_x = F[:, lay.x].copy()
    F_r = F[:, lay.r].copy()
    n_w = n_c4 + lay.n_cinf + n_s
    H = scipy.linalg.block_diag(S_c, settings.c_inf_weight * S_cinf if lay.use_c_inf else np.zeros((0, 0)),
                                np.diag(weights) if n_s else np.zeros((0, 0)))
    H = 0.5 * (H + H.T)
    if np.linalg.eigvalsh(H).min() <= 0:
        raise ValueError("QP Hessian H (36) is not positive definite")
    w_c_hat = slice(0, n_c4)
    w_c_inf = slice(n_c4, n_c4 + lay.n_cinf)
    w_s = slice(n_c4 + lay.n_cinf, n_w)

    arrays = [A, B, C, K, Phi, M_x, M_u, Psi0, Psi, T_ff, S, S_c, S_cr, S_cinf, L_r, P, Gamma, G, f,
              slack_map, H, F_w, F_x, F_r, t]
    weights_arr = np.array(weights, dtype=float)
    _readonly(*arrays, weights_arr)
    return ControllerDesign(
        settings=settings, params=params, A=A, B=B, C=C, K=K, Phi=Phi, M_x=M_x, M_u=M_u, layout=lay,
        Psi0=Psi0, Psi=Psi, T_ff=T_ff, S=S, S_c=S_c, S_cr=S_cr, S_cinf=S_cinf, L_r=L_r, P=P,
        Gamma=Gamma, G=G, f=f, mas=mas, slack_map=slack_map, slack_labels=tuple(labels),
        slack_weights=weights_arr, H=H, F_w=F_w, F_x=F_x, F_r=F_r, t=t, w_c_hat=w_c_hat,
        w_c_inf=w_c_inf, w_s=w_s, n_s=n_s, dof=n_w, design_time_s=time.perf_counter() - t_start)


def _discrete_model(settings: ControllerSettings, params: Any) -> tuple[np.ndarray, np.ndarray]:
    from cmdlib import model

    A_c, B_c = model.linearise(params)
    return model.discretise(A_c, B_c, settings.Ts)


def design_controller(settings: ControllerSettings | None = None, params: Any = None, *,
                      A: np.ndarray | None = None, B: np.ndarray | None = None,
                      use_cache: bool = True) -> ControllerDesign:
    """Design the dual-mode MPC of Section III (a pure function of its inputs).

    Computes K (13), M_x, M_u (14), the autonomous models Psi0 (35) and Psi
    (34)-(35) in feedforward coordinates, the exact cost S (27)-(28), the
    feedforward L_r, P (30)-(32), S_cinf (36), the constraint rows G, f (37),
    the maximal admissible set (38) and the QP data (36) with the slack scheme of
    III-G.  See the module docstring for the conventions and departures.

    Parameters
    ----------
    settings : ControllerSettings, optional
        Defaults to :func:`paper_settings`.
    params : RobotParams, optional
        Robot parameters for :func:`cmdlib.model.linearise` (Table I by default).
    A, B : (8, 8), (8, 4) ndarray, optional
        Discrete-time model at ``settings.Ts`` to use instead of linearising the
        robot (for tests and stand-in models).  Give both or neither; ``params``
        must then be None.
    use_cache : bool
        Cache the maximal admissible set (the only expensive stage, seconds to
        minutes) on disk with :func:`cmdlib.cache.cached`, keyed by the exact
        inputs of the set computation (Psi, G, f, eps, tol, which are functions of
        settings and params) and the source of :mod:`cmdlib.sets`.  Everything
        else is recomputed (well under a second).

    Returns
    -------
    ControllerDesign

    Raises
    ------
    ValueError
        Unstabilisable (A, B), Q not detecting the unstable modes, an unreachable
        steady state, or a non positive definite QP Hessian.
    """
    settings = paper_settings() if settings is None else settings
    if not isinstance(settings, ControllerSettings):
        raise ValueError(f"settings must be a ControllerSettings, got {type(settings).__name__}")
    if (A is None) != (B is None):
        raise ValueError("A, B: give both matrices or neither")
    if A is not None:
        if params is not None:
            raise ValueError("params must be None when A, B are given")
        Ad, Bd = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    else:
        Ad, Bd = _discrete_model(settings, params)
    return _compute_design(settings, params, Ad, Bd, use_cache)


# --------------------------------------------------------------------------- online controller
@dataclass(frozen=True, eq=False)
class StepResult:
    """Result of one controller step (32)-(36).

    Attributes
    ----------
    u : (4,) ndarray
        Wheel torques applied, u = -K x + P r + c_hat_0 (32); within the torque limit.
    c_hat : (4 n_c,) ndarray
        Optimised perturbation sequence in feedforward coordinates.
    c0 : (4,) ndarray
        First perturbation actually applied, including the feedforward part:
        c_0 = c_hat_0 + (L_r r)_0, so u = -K x + (K M_x + M_u) r_{k+1} + c0.
    c_inf : (4,) ndarray
        Constant perturbation (zeros without c_inf).
    slack : (n_s,) ndarray
        Slack values.
    cost : float
        QP objective J = w' H w (36).
    status : str
        Solver status (prefixed ``"safe-action:"`` when the safe action was used).
    success : bool
        The QP solve succeeded.
    iterations : int
        Solver iterations.
    solve_time_s : float
        Wall-clock time of the QP solve only.
    step_time_s : float
        Wall-clock time of the whole step (right-hand side, solve, control law).
    in_mas : bool
        The QP-free test F_x x + F_r r <= t: w = 0 (the unconstrained law) is feasible.
    used_safe_action : bool
        The solve failed and the safe action was applied.
    clipped : bool
        The input had to be clipped to the torque limit by more than 1e-9 N m (only
        after a failed solve or an inaccurate solver output; logged).

    Notes
    -----
    ``c_hat``, ``c_inf`` and ``slack`` are read-only views of the step's decision
    vector w.
    """

    u: np.ndarray
    c_hat: np.ndarray
    c0: np.ndarray
    c_inf: np.ndarray
    slack: np.ndarray
    cost: float
    status: str
    success: bool
    iterations: int
    solve_time_s: float
    step_time_s: float
    in_mas: bool
    used_safe_action: bool
    clipped: bool = False


@dataclass(frozen=True)
class _FailedSolve:
    """Stand-in QP solution for a backend that raised."""

    status: str
    w: None = None
    objective: float = math.nan
    success: bool = False
    iterations: int = 0
    solve_time_s: float = math.nan


class DualModeMPC:
    """Online dual-mode MPC: one QP (36) per sample, control law (32).

    Parameters
    ----------
    design : ControllerDesign
        From :func:`design_controller`.
    backend : str
        QP backend of :func:`cmdlib.qp.make_qp_solver` ("daqp", "daqp-cold",
        "clarabel", "cvxpy-clarabel").
    solver_options : dict, optional
        Backend settings passed to :func:`cmdlib.qp.make_qp_solver`.
    skip_qp_in_mas : bool
        Return ``w = 0`` without a solve when it is feasible (it is then the exact
        optimum). False always calls the solver (for benchmarks of the solver itself).

    Notes
    -----
    Per step only b = t - F_x x - F_r r is formed (preallocated buffers), the QP
    min w' H w s.t. F_w w <= b is solved, and u = -K x + P r + c_hat_0.  A failed
    solve applies the safe action of the module docstring, logs a warning and
    keeps running.
    """

    def __init__(self, design: ControllerDesign, *, backend: str = "daqp",
                 solver_options: dict[str, Any] | None = None, skip_qp_in_mas: bool = True) -> None:
        from cmdlib.qp import make_qp_solver

        self.design = design
        self.backend = backend
        self.skip_qp_in_mas = bool(skip_qp_in_mas)
        self._zero_w = np.zeros(design.H.shape[0])
        self._zero_w.flags.writeable = False
        self.solver = make_qp_solver(design.H, design.F_w, backend=backend, **(solver_options or {}))
        d = design
        m = d.t.shape[0]
        self._n_blocks = d.layout.n_r + 1
        n_rp = N_Y * self._n_blocks
        # stacked [x; r] buffer with views, so b and u each cost one mat-vec
        self._z = np.zeros(N_X + n_rp)
        self._z_x = self._z[:N_X]
        self._z_r = self._z[N_X:]
        self._z_r2 = self._z_r.reshape(self._n_blocks, N_Y)
        self._F_z = np.ascontiguousarray(np.hstack([d.F_x, d.F_r]))      # (m, 8 + 3 (n_r + 1))
        self._U_z = np.ascontiguousarray(np.hstack([-d.K, d.P]))         # (4, 8 + 3 (n_r + 1))
        self._b = np.empty(m)
        self._tmp = np.empty(m)
        self._Lr0 = np.ascontiguousarray(d.L_r[:N_U])
        self._tau = d.settings.limits.torque
        # safe-action data: columns of F_w acting on (c_hat, c_inf), row lists per slack column
        self._F_cw = np.ascontiguousarray(d.F_w[:, :d.w_s.start])
        self._slack_rows = [np.nonzero(d.slack_map[:, j])[0] for j in range(d.n_s)]
        self._D_c = _shift(d.settings.n_c, N_U, hold_last=False)
        self.reset()

    def reset(self) -> None:
        """Forget the previous solution (used by the safe action and warm start)."""
        self._prev_w: np.ndarray | None = None
        self._prev_r: np.ndarray | None = None
        reset = getattr(self.solver, "reset", None)
        if callable(reset):
            reset()

    def _load(self, x: Any, r_preview: Any) -> None:
        """Copy x and the preview into the stacked buffer [x; r], checking shapes."""
        x = np.asarray(x, dtype=float)
        if x.shape != (N_X,):
            raise ValueError(f"x must have shape ({N_X},), got {x.shape}")
        self._z_x[:] = x
        r = np.asarray(r_preview, dtype=float)
        if r.shape == (self._n_blocks, N_Y):
            self._z_r2[:] = r
        elif r.shape == (N_Y,):
            self._z_r2[:] = r          # broadcast: constant preview
        else:
            raise ValueError(f"r_preview must have shape ({self._n_blocks}, {N_Y}) or ({N_Y},), got {r.shape}")
        if not math.isfinite(self._z.sum()) and not np.all(np.isfinite(self._z)):
            raise ValueError("x and r_preview must be finite")

    def _expand_c_hat(self, v: np.ndarray) -> np.ndarray:
        """Full perturbation correction (4 n_c,) from the QP's c_hat columns (identity here;
        a move-blocked controller expands its blocks)."""
        return v

    def _reduce_c_hat(self, c_hat: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`_expand_c_hat` (a least-squares fit for a blocked controller)."""
        return c_hat

    def _safe_w(self, r: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Shifted previous solution (or w = 0), slacks set minimal; see the module docstring."""
        d = self.design
        w = np.zeros(d.n_w)
        if self._prev_w is not None:
            c_prev = self._expand_c_hat(self._prev_w[d.w_c_hat]) + d.L_r @ self._prev_r
            c_inf = self._prev_w[d.w_c_inf]
            c_new = self._D_c @ c_prev
            if d.layout.use_c_inf:
                c_new[-N_U:] = c_inf
            w[d.w_c_hat] = self._reduce_c_hat(c_new - d.L_r @ r)
            w[d.w_c_inf] = c_inf
        if d.n_s:
            viol = self._F_cw @ w[:d.w_s.start] - b
            s = w[d.w_s]
            for j, rows in enumerate(self._slack_rows):
                s[j] = max(0.0, float(viol[rows].max()))
        return w

    def step(self, x: Any, r_preview: Any) -> StepResult:
        """Compute the control input for state ``x`` and reference preview ``r_preview``.

        When ``w = 0`` is feasible (the state is in the MAS for this preview) the QP's
        optimum is ``w = 0`` exactly and, with ``skip_qp_in_mas`` (default), no QP is solved.

        Parameters
        ----------
        x : (8,) array_like
            Measured state x_k.
        r_preview : (n_r + 1, 3) or (3,) array_like
            [r_{k+1}, ..., r_{k+n_r+1}] (18); a (3,) vector is a constant preview.

        Returns
        -------
        StepResult
        """
        t0 = time.perf_counter()
        d = self.design
        self._load(x, r_preview)
        z, r = self._z, self._z_r
        b = self._b
        np.matmul(self._F_z, z, out=self._tmp)          # F_x x + F_r r
        np.subtract(d.t, self._tmp, out=b)
        in_mas = bool(b.min() >= -IN_MAS_TOL)

        if in_mas and self.skip_qp_in_mas:
            # w = 0 is feasible and H > 0 with no linear term: it is the exact optimum, so the
            # QP is not solved ("computing nearly instantly once x in S_MAS", Section IV-A).
            u = self._U_z @ z                             # -K x + P r   (32)
            np.clip(u, -self._tau, self._tau, out=u)      # moves u by at most IN_MAS_TOL
            self._prev_w = self._zero_w
            self._prev_r = r.copy()
            step_time = time.perf_counter() - t0
            zw = self._zero_w
            return StepResult(
                u=u, c_hat=zw[d.w_c_hat], c0=self._Lr0 @ r, c_inf=np.zeros(N_U), slack=zw[d.w_s], cost=0.0,
                status="optimal", success=True, iterations=0, solve_time_s=0.0, step_time_s=step_time,
                in_mas=True, used_safe_action=False, clipped=False)

        try:
            sol = self.solver.solve(b)
        except Exception as exc:  # a backend crash is a failed solve: safe action, keep running
            logger.exception("QP backend %s raised", self.backend)
            sol = _FailedSolve(f"error:{type(exc).__name__}")
        w = sol.w
        ok = bool(sol.success) and w is not None and math.isfinite(float(np.sum(w)))
        status = str(sol.status)
        if ok:
            w = np.array(w, dtype=float)
            cost = float(sol.objective)
        else:
            logger.warning("QP solve failed (backend %s, status %s): applying the safe action",
                           self.backend, status)
            w = self._safe_w(r, b)
            cost = float(w @ d.H @ w)
            status = f"safe-action:{status}"

        c_hat = w[d.w_c_hat]
        u = self._U_z @ z                                 # -K x + P r   (32)
        u += c_hat[:N_U]
        tau = self._tau
        excess = max(abs(v) for v in u.tolist()) - tau
        clipped = excess > INPUT_LIMIT_TOL
        if excess > 0:
            if clipped:
                logger.warning("input exceeds the torque limit by %.3g N m (%s): clipped", excess, status)
            np.clip(u, -tau, tau, out=u)
        step_time = time.perf_counter() - t0

        w.flags.writeable = False                          # result views of w are read-only
        self._prev_w = w
        self._prev_r = r.copy()
        c0 = c_hat[:N_U] + self._Lr0 @ r
        return StepResult(
            u=u, c_hat=c_hat, c0=c0, c_inf=w[d.w_c_inf] if d.layout.use_c_inf else np.zeros(N_U),
            slack=w[d.w_s], cost=cost, status=status, success=ok,
            iterations=int(sol.iterations), solve_time_s=float(sol.solve_time_s), step_time_s=step_time,
            in_mas=in_mas, used_safe_action=not ok, clipped=clipped)
