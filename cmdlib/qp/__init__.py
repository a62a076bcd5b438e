"""QP backends behind one call: the per-step problem (33)/(36) of the dual-mode MPC.

``minimise_w w' H w + f' w  subject to  A w <= b`` with ``H = blkdiag(S_c, W S_cinf, S_s)`` (36)
and ``A = F_w`` (37)-(38) fixed and only ``b = t - F_x x - F_r r`` changing (``f`` is zero for
the controller).  :func:`make_qp_solver` builds the solver once; ``solve(b)`` returns a
:class:`QPSolution`.  Backends (:data:`BACKENDS`): ``"daqp"`` (a persistent, warm-started DAQP
workspace, the controller's default), ``"daqp-cold"`` (``daqp.solve`` per call),
``"clarabel"`` (clarabel's API with in-place ``update(b=...)``, presolve off) and
``"cvxpy-clarabel"`` (a DPP cvxpy problem, the timing benchmark's baseline; cvxpy is imported
only then).  Infeasible problems return ``success=False``, ``status="infeasible"`` and a NaN
``w`` on every backend.  Modules: :mod:`~cmdlib.qp.base`, :mod:`~cmdlib.qp.daqp` (with the
guards against DAQP's silent failures), :mod:`~cmdlib.qp.clarabel`.
"""

from __future__ import annotations

import dataclasses

from cmdlib.qp.base import STATUSES, QPSolution, QPSolver
from cmdlib.qp.clarabel import ClarabelSettings, ClarabelSolver, CvxpyClarabelSolver
from cmdlib.qp.daqp import DAQPColdSolver, DAQPSettings, DAQPWarmSolver

__all__ = ["BACKENDS", "STATUSES", "ClarabelSettings", "DAQPSettings", "QPSolution", "QPSolver", "make_qp_solver"]

#: Valid backend names of :func:`make_qp_solver`.
BACKENDS = ("daqp", "daqp-cold", "clarabel", "cvxpy-clarabel")

_SOLVER_CLASSES = {"daqp": (DAQPWarmSolver, DAQPSettings), "daqp-cold": (DAQPColdSolver, DAQPSettings),
                   "clarabel": (ClarabelSolver, ClarabelSettings),
                   "cvxpy-clarabel": (CvxpyClarabelSolver, ClarabelSettings)}


def make_qp_solver(H, A, *, backend: str, **options) -> QPSolver:
    """Build a solver for ``min w' H w + f' w  s.t.  A w <= b`` (QP (33)/(36)).

    ``H`` and ``A`` (m, n) are validated and factorised once; :meth:`QPSolver.solve` takes the new ``b``.

    Parameters
    ----------
    H : (n, n) array_like
        Symmetric positive definite Hessian of ``w' H w`` (no factor 1/2; asymmetry up to 1e-10
        relative is symmetrised away).
    backend : {"daqp", "daqp-cold", "clarabel", "cvxpy-clarabel"}
        See :data:`BACKENDS`.
    **options
        Fields of :class:`DAQPSettings` or :class:`ClarabelSettings`.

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
        raise ValueError(f"unknown option(s) {', '.join(unknown)} for backend {backend!r}; "
                         f"valid options: {', '.join(valid)}")
    return cls(H, A, settings_cls(**options))
