"""QP backends behind one call: the per-step problem of the dual-mode MPC.

At every control step the controller of Section III solves the QP (33)/(36)

    minimise_w   w' H w + f' w     subject to   A w <= b,

where the Hessian ``H = blkdiag(S_c, W S_cinf, S_s)`` of (36) and the stacked
constraint matrix ``A = F_w`` of (37)-(38) are constant, and only the right-hand
side ``b = t - F_x x - F_r r`` changes from step to step (``f`` is zero for the
controller; it is supported for completeness).  This module builds the solver
data once and re-solves for a new ``b``:

``make_qp_solver(H, A, backend=...)`` returns a :class:`QPSolver` whose
``solve(b)`` returns a :class:`QPSolution`.  Backends (:data:`BACKENDS`):

``"daqp"``
    Persistent ``daqp.Model`` workspace (Cholesky of ``H`` and ``A R^-1`` computed
    once), warm-started: each solve updates only the upper bounds and re-solves
    from the previous working set (the controller's default).
``"daqp-cold"``
    ``daqp.solve`` one-shot each call (no warm start, full setup per call).
``"clarabel"``
    Clarabel's Python API directly; data in CSC built once, per step only
    ``solver.update(b=...)`` (supported in the installed clarabel 0.11.1; presolve
    is disabled so that updates are always allowed) and an interior-point solve.
``"cvxpy-clarabel"``
    A cvxpy ``Problem`` built once with ``Parameter`` s for ``b`` and ``f``
    (DPP, so re-solves skip canonicalisation), solved by CLARABEL; the
    baseline of the timing benchmark.

Modules: :mod:`cmdlib.qp.base` (the solution, the solver interface, statuses, input
checks), :mod:`cmdlib.qp.daqp` (the two DAQP backends and the guards against DAQP's
silent failures), :mod:`cmdlib.qp.clarabel` (clarabel and the cvxpy baseline; cvxpy is
imported only when that backend is built).

Infeasible problems come back with ``success=False``, ``status="infeasible"``
and ``w`` filled with NaN, on every backend.
"""

from __future__ import annotations

import dataclasses

from cmdlib.qp.base import STATUSES, QPSolution, QPSolver
from cmdlib.qp.clarabel import ClarabelSettings, ClarabelSolver, CvxpyClarabelSolver
from cmdlib.qp.daqp import DAQPColdSolver, DAQPSettings, DAQPWarmSolver

__all__ = [
    "BACKENDS",
    "STATUSES",
    "ClarabelSettings",
    "DAQPSettings",
    "QPSolution",
    "QPSolver",
    "make_qp_solver",
]

#: Valid backend names of :func:`make_qp_solver`.
BACKENDS = ("daqp", "daqp-cold", "clarabel", "cvxpy-clarabel")

_SOLVER_CLASSES = {
    "daqp": (DAQPWarmSolver, DAQPSettings),
    "daqp-cold": (DAQPColdSolver, DAQPSettings),
    "clarabel": (ClarabelSolver, ClarabelSettings),
    "cvxpy-clarabel": (CvxpyClarabelSolver, ClarabelSettings),
}


def make_qp_solver(H, A, *, backend: str, **options) -> QPSolver:
    """Build a solver for ``min w' H w + f' w  s.t.  A w <= b`` (QP (33)/(36)).

    ``H`` and ``A`` are fixed here (validated and factorised once); each
    :meth:`QPSolver.solve` call passes only the new ``b`` of (38).

    Parameters
    ----------
    H : (n, n) array_like
        Symmetric positive definite Hessian (the objective is ``w' H w``, no
        factor 1/2).  Asymmetry up to 1e-10 relative is symmetrised away.
    A : (m, n) array_like
        Constraint matrix.
    backend : {"daqp", "daqp-cold", "clarabel", "cvxpy-clarabel"}
        Backend name, see :data:`BACKENDS` and the module docstring.
    **options
        Backend settings: fields of :class:`DAQPSettings` for the DAQP backends,
        of :class:`ClarabelSettings` for the clarabel ones.

    Returns
    -------
    QPSolver

    Raises
    ------
    ValueError
        For an unknown backend or option (the message lists the valid names), or
        invalid ``H`` / ``A``.
    """
    if backend not in _SOLVER_CLASSES:
        raise ValueError(f"unknown QP backend {backend!r}; valid backends: {', '.join(BACKENDS)}")
    cls, settings_cls = _SOLVER_CLASSES[backend]
    valid = [fld.name for fld in dataclasses.fields(settings_cls)]
    unknown = sorted(set(options) - set(valid))
    if unknown:
        raise ValueError(
            f"unknown option(s) {', '.join(unknown)} for backend {backend!r}; "
            f"valid options: {', '.join(valid)}"
        )
    return cls(H, A, settings_cls(**options))
