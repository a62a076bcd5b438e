r"""Dual-mode model predictive controller of Section III (III-A to III-G).

The controller of Watson et al. (2019) is built once, offline
(:func:`design_controller`), and run online one sample at a time
(:class:`DualModeMPC`).  Everything that does not depend on the measured state
or on the reference preview is computed at design time; per step only the
right-hand side of the QP constraints is formed (two matrix-vector products),
the QP is solved and the control law (32) is evaluated.

Modules
-------
* :mod:`~cmdlib.controller.settings`: :class:`Limits`, :class:`ControllerSettings` and the
  presets of the figures (:func:`paper_settings`, :func:`fig5_settings`, :func:`fig6_settings`),
  built from :mod:`cmdlib.paper`.
* :mod:`~cmdlib.controller.layout`: the index layout of the autonomous state and its shift and
  selector matrices (18)-(19).
* :mod:`~cmdlib.controller.design`: :func:`design_controller`, which only orchestrates the
  equation functions: (12)-(20) and (35) there, (21)-(36) in
  :mod:`~cmdlib.controller.cost`, (36)-(38) and III-G in :mod:`~cmdlib.controller.constraints`
  (the table "equation -> function" is in the docstring of :mod:`~cmdlib.controller.design`).
* :mod:`~cmdlib.controller.online`: :class:`DualModeMPC` and its :class:`StepResult`, with the
  safe action of a failed solve.
* :mod:`~cmdlib.controller.start_table`: working sets stored at design time for the first QP of
  a run (:class:`StartTable`).
* :mod:`~cmdlib.controller.polygon`: the authors' velocity octagon in place of the box of (37)
  (:func:`polygon_design`).
* :mod:`~cmdlib.controller.blocking`: move blocking (Sections III-H and VI).
* :mod:`~cmdlib.controller.offset_free`: the input-disturbance observer and
  :class:`OffsetFreeMPC` (Section V).
* :mod:`~cmdlib.controller.checks`: closed-loop checks of the design (the cost of a run, the
  unconstrained law inside the MAS).

Conventions
-----------
* Discrete model :math:`x_{k+1} = A x_k + B u_k` (ZOH at :math:`T_s`), output
  :math:`y = C x` with :math:`C = [I_3\ 0]` selecting :math:`(x, y, \phi)`.
  :math:`n_x = 8`, :math:`n_u = 4`, :math:`n_y = 3`.  The sizes and indices come from the
  settings' :class:`ModelLayout` (:data:`CMD_LAYOUT`); :class:`TwipSettings` size the same
  design for the two-wheeled pendulum's controllable subsystem (:data:`TWIP_LAYOUT`:
  :math:`n_x = 6`, :math:`n_u = 2`, :math:`n_y = 2`, references :math:`(y, \phi)`, outputs
  :math:`(\theta_p, v, \dot\phi)`), designed by ``design_controller(twip_settings(),
  cmdlib.model.TWIP_MODEL)``.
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
   exact one of the control law, see :func:`cmdlib.controller.cost.stage_cost_rows`.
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

The safe action applied when a QP solve fails is described in :mod:`cmdlib.controller.online`.
"""

from cmdlib.controller.blocking import BlockedMPC, blocked_design, make_blocks, make_controller
from cmdlib.controller.checks import check_unconstrained_law, closed_loop_cost
from cmdlib.controller.design import ControllerDesign, design_controller
from cmdlib.controller.heading import HeadingAwareMPC
from cmdlib.controller.offset_free import OffsetFreeMPC, observer_gain, offset_free_design
from cmdlib.controller.online import INPUT_LIMIT_TOL, DualModeMPC, StepResult
from cmdlib.controller.polygon import polygon_design
from cmdlib.controller.settings import (ControllerSettings, Limits, TwipLimits, TwipSettings, fig5_settings,
                                        fig6_settings, paper_settings, settings_rows, twip_settings)
from cmdlib.controller.start_table import StartTable, start_table

__all__ = [
    # settings and the figures' presets
    "Limits", "ControllerSettings", "paper_settings", "fig5_settings", "fig6_settings", "settings_rows",
    "TwipLimits", "TwipSettings", "twip_settings",
    # the design and the online controller
    "ControllerDesign", "design_controller", "DualModeMPC", "StepResult", "INPUT_LIMIT_TOL",
    "StartTable", "start_table", "check_unconstrained_law", "closed_loop_cost",
    # variants: the authors' velocity octagon, move blocking, offset-free and heading-aware tracking
    "polygon_design", "make_blocks", "blocked_design", "BlockedMPC", "make_controller",
    "offset_free_design", "OffsetFreeMPC", "observer_gain", "HeadingAwareMPC",
]
