"""Closed-loop checks of a design (Section III): the cost of a run, and the dual-mode paradigm.

* :func:`closed_loop_cost`: the sum of the stage costs (21) along a run, to compare with the
  predicted cost :math:`Z_0^T S Z_0` of (28) (:meth:`ControllerDesign.predicted_cost`).
* :func:`check_unconstrained_law`: at random states inside the MAS the QP returns
  :math:`\\hat{\\underline c} = 0`, :math:`c_\\infty = 0`, J = 0 and the input is the
  unconstrained law :math:`u = -K x + P \\underline r` of (32) (Section III-C: "for the
  unconstrained case the optimal trajectory should be fully captured by the underlying
  control law").
* :func:`equation_checks`: a design against independent routes and the printed equations
  (the figures the Section III chapter shows for departures D3, D5, D6 and the LQR law).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

from cmdlib.controller.cost import stage_costs
from cmdlib.controller.design import ControllerDesign
from cmdlib.controller.online import DualModeMPC
from cmdlib.model import N_X, N_Y

__all__ = ["closed_loop_cost", "UnconstrainedLawCheck", "check_unconstrained_law", "equation_checks"]


def closed_loop_cost(design: ControllerDesign, x: Any, u: Any, r_next: Any, x_end: Any) -> float:
    """Sum of the stage costs (21) along a run (:func:`cmdlib.controller.cost.stage_costs`).

    ``x`` (N, 8) holds x_0 .. x_{N-1}, ``u`` (N, 4) u_0 .. u_{N-1}, ``r_next`` (N, 3) the targets
    r_1 .. r_N, ``x_end`` (8,) the state x_N after the last input; ``design`` supplies M_x, M_u,
    Q and R.
    """
    x = np.asarray(x, dtype=float)
    x_next = np.vstack([x[1:], np.asarray(x_end, dtype=float).reshape(1, N_X)])
    s = design.settings
    return float(stage_costs(x_next, u, r_next, design.M_x, design.M_u, s.Q_matrix, s.R_matrix).sum())


@dataclass(frozen=True)
class UnconstrainedLawCheck:
    """Result of :func:`check_unconstrained_law`."""

    n_samples: int
    n_in_mas: int               # states with F_x x + F_r r <= t, row by row (w = 0 feasible)
    max_input_error: float      # max |u - (-K x + P r)| of the controller there (nan if none)
    max_decision: float         # max of |c_hat|, |c_inf| and J of the QP solved there anyway (nan if none)


def check_unconstrained_law(controller: DualModeMPC, n_samples: int = 20, *, x_scale: float = 0.005,
                            preview_step_scale: float = 0.002, seed: int = 0) -> UnconstrainedLawCheck:
    """Step the controller at random small states with a moving preview; compare with the law (32).

    Each sample is a state :math:`x \\sim N(0, x_{scale}^2 I)` and a preview that is a random
    walk with steps :math:`N(0, \\text{preview\\_step\\_scale}^2 I)` (so the feedforward is
    active).  Membership of the MAS is decided here, row by row from the design's
    ``F_x x + F_r r <= t``, not from the controller's flag; there the QP is solved anyway (a
    :class:`DualModeMPC` of the same design and backend that never skips it), whose optimum
    must be :math:`w = 0`, and the controller's input must be :math:`-K x + P \\underline r`.

    The controller is stepped once per sample (its previous solution changes); ``seed`` seeds
    :func:`numpy.random.default_rng`.
    """
    if isinstance(n_samples, bool) or not isinstance(n_samples, (int, np.integer)) or n_samples < 1:
        raise ValueError(f"n_samples must be an integer >= 1, got {n_samples!r}")
    for name, v in (("x_scale", x_scale), ("preview_step_scale", preview_step_scale)):
        if not (isinstance(v, (int, float, np.floating)) and math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be > 0, got {v!r}")
    d = controller.design
    qp = DualModeMPC(d, backend=getattr(controller, "backend", "daqp"), skip_qp_in_mas=False)
    rng = np.random.default_rng(seed)
    samples = [(rng.normal(scale=x_scale, size=N_X),
                np.cumsum(rng.normal(scale=preview_step_scale, size=(d.n_r + 1, N_Y)), axis=0))
               for _ in range(n_samples)]
    err_u, err_w, n_in = [], [], 0
    for x, preview in samples:
        res = controller.step(x, preview)
        if np.max(d.F_x @ x + d.F_r @ preview.ravel() - d.t) > 0:
            continue
        n_in += 1
        solved = qp.step(x, preview)
        err_u.append(float(np.abs(res.u - (-d.K @ x + d.P @ preview.ravel())).max()))
        err_w.append(max(float(np.abs(solved.c_hat).max()), float(np.abs(solved.c_inf).max()), float(solved.cost)))
    return UnconstrainedLawCheck(n_samples=int(n_samples), n_in_mas=n_in,
                                 max_input_error=max(err_u) if err_u else math.nan,
                                 max_decision=max(err_w) if err_w else math.nan)


def equation_checks(design: ControllerDesign, r: Any = (0.3, -0.2, 0.5), *, seed: int = 0) -> dict[str, float]:
    """A design against independent routes and the printed equations (Section III chapter).

    ``r`` (3,) is the reference of the held steady state and of the constant preview, ``seed``
    that of the random state of the constant-preview check.  The dict holds ``K_minus_dare``: max
    |K - K| of scipy's Riccati solver (13); ``steady_state_34`` and ``steady_state_20``: max
    |Psi0 Z - Z| at the held steady state ``Z = [M_x r; 0; 0; r ...]`` with the reference term's sign
    of (34) (used, D3) and as printed in (20); ``unit_eigenvalues``: eigenvalues of Psi0 on the unit
    circle; ``S_xc_relative``: max |S_xc| / max |S| (D5, the paper's S_xc = 0); ``feedforward_term``:
    max |D_c L_r - L_r D_r|, the block of Psi that (34) omits (D6); ``constant_preview_feedforward``:
    max |L_r r| and ``constant_preview_lqr``: max |(-K x + P r) - LQR tracking law| for a constant
    preview.
    """
    d, s, lay = design, design.settings, design.layout
    r = np.asarray(r, dtype=float)
    X = scipy.linalg.solve_discrete_are(d.A, d.B, s.Q_matrix, s.R_matrix)
    K_dare = np.linalg.solve(s.R_matrix + d.B.T @ X @ d.B, d.B.T @ X @ d.A)
    Z = np.zeros(lay.n_z)
    Z[lay.x], Z[lay.r] = d.M_x @ r, np.tile(r, d.n_r + 1)
    printed = d.Psi0.copy()
    printed[lay.x, lay.r] *= -1                           # (20) prints (Phi - I) M_x D_r1
    r_vec = np.tile(r, d.n_r + 1)
    x = np.random.default_rng(seed).uniform(-0.1, 0.1, lay.model.n_x)
    lqr = -d.K @ (x - d.M_x @ r) + d.M_u @ r
    return {"K_minus_dare": float(np.abs(d.K - K_dare).max()), "steady_state_34": float(np.abs(d.Psi0 @ Z - Z).max()),
            "steady_state_20": float(np.abs(printed @ Z - Z).max()),
            "unit_eigenvalues": int(np.count_nonzero(np.isclose(np.abs(np.linalg.eigvals(d.Psi0)), 1.0))),
            "S_xc_relative": float(np.abs(d.S_xc).max() / np.abs(d.S).max()),
            "feedforward_term": float(np.abs(d.Psi[lay.c, lay.r]).max()),
            "constant_preview_feedforward": float(np.abs(d.L_r @ r_vec).max()),
            "constant_preview_lqr": float(np.abs(-d.K @ x + d.P @ r_vec - lqr).max())}
