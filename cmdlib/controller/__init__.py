r"""Dual-mode model predictive controller of Section III (III-A to III-G).

Built once, offline (:func:`design_controller`), and run online one sample at a time
(:class:`DualModeMPC`): per step only the right-hand side of the QP (36) is formed, the QP is
solved and the control law (32) evaluated.

Modules: :mod:`~cmdlib.controller.settings` (limits, settings, the figures' presets),
:mod:`~cmdlib.controller.layout` (the autonomous state's index layout, (18)-(19)),
:mod:`~cmdlib.controller.design` (:func:`design_controller` and its table "equation ->
function"; the equation functions in :mod:`~cmdlib.controller.cost` and
:mod:`~cmdlib.controller.constraints`), :mod:`~cmdlib.controller.online` (:class:`DualModeMPC`,
its safe action), :mod:`~cmdlib.controller.start_table` (working sets for a run's first QP),
:mod:`~cmdlib.controller.checks`, and the variants :mod:`~cmdlib.controller.polygon` (the
authors' velocity octagon), :mod:`~cmdlib.controller.blocking` (move blocking, III-H and VI),
:mod:`~cmdlib.controller.offset_free` (Section V), :mod:`~cmdlib.controller.heading`.

Conventions
-----------
* :math:`x_{k+1} = A x_k + B u_k` (ZOH at :math:`T_s`), :math:`y = C x`, :math:`C = [I_3\ 0]`;
  sizes from the settings' :class:`~cmdlib.controller.layout.ModelLayout` (the TWIP's
  controllable subsystem: :func:`twip_settings` with ``cmdlib.model.TWIP_MODEL``).
* :math:`K` = ``control.dlqr(A, B, Q, R)``, :math:`\Phi = A - BK`;
  :math:`[M_x; M_u] = \mathrm{pinv}([[C, 0], [A - I, B]])[:, :n_y]` (14), residual checked.
* Preview :math:`\underline r_k = [r_{k+1}; \dots; r_{k+n_r+1}]` (last block held, (18));
  perturbations :math:`\underline c_k = [c_k; \dots; c_{k+n_c-1}]` and :math:`c_\infty` from
  step :math:`n_c` on (35).
* Law :math:`u_k = -K x_k + (K M_x + M_u) r_{k+1} + c_k` ((13) + (16)); stage cost
  :math:`l_k = |x_{k+1} - M_x r_{k+1}|_Q^2 + |u_k - M_u r_{k+1}|_R^2` (21).
* :math:`\hat Z = [x; \hat{\underline c}; c_\infty; \underline r]` with
  :math:`\underline c = \hat{\underline c} + L_r \underline r` (``Psi``; ``Psi0`` before the change).
* QP :math:`\min_w w^T H w` s.t. :math:`F_w w \le t - F_x x_k - F_r \underline r_k`,
  :math:`w = [\hat{\underline c}; c_\infty; \underline s]`,
  :math:`H = \mathrm{blkdiag}(S_c, W S_{c_\infty}, S_s)` (36).

Departures from the printed equations (D1-D9, shown and tested in the Section III chapter):
D1 the law targets :math:`r_{k+1}` ((13), (16), (17), (37)); D2 :math:`n_c` perturbation blocks,
not :math:`n_c + 1` (19); D3 :math:`+(I - \Phi) M_x D_{r1}` in (20); D4 the exact stage cost of
the law replaces the garbled :math:`K_{xss}, K_{uss}` (22)-(23); D5 :math:`S` (27)-(28) solved
exactly in deviation coordinates (unit eigenvalues of :math:`\Psi`); D6 the
:math:`\hat{\underline c}` row keeps :math:`(D_c L_r - L_r D_r)\underline r`, which (34) omits
(zero for :math:`n_r \le n_c`); D7 :math:`S_{c_\infty}` is the per-step steady-state cost,
weighted by :math:`W = 500` (36); D8 output rows from the current state, slacks added after the
MAS (37)-(38); D9 the MAS with :math:`\epsilon`-tightened steady-state rows (III-G).
"""

from cmdlib.controller.blocking import BlockedMPC, blocked_design, make_blocks, make_controller
from cmdlib.controller.checks import check_unconstrained_law, closed_loop_cost, equation_checks
from cmdlib.controller.design import ControllerDesign, design_controller
from cmdlib.controller.heading import HeadingAwareMPC
from cmdlib.controller.offset_free import OffsetFreeMPC, observer_gain, offset_free_controller, offset_free_design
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
    "StartTable", "start_table", "check_unconstrained_law", "closed_loop_cost", "equation_checks",
    # variants: the authors' velocity octagon, move blocking, offset-free and heading-aware tracking
    "polygon_design", "make_blocks", "blocked_design", "BlockedMPC", "make_controller",
    "offset_free_design", "OffsetFreeMPC", "observer_gain", "offset_free_controller", "HeadingAwareMPC",
]
