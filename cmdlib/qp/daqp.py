"""The DAQP backends: ``"daqp"`` (persistent, warm-started workspace) and ``"daqp-cold"``.

``daqp.Model.update`` can fail silently: an array of the wrong length is ignored, a NaN bound
is accepted, a bound below ``-1e30`` corrupts the workspace for good (later solves return
exitflag 1 with an infeasible ``w`` until a new ``setup``), the model keeps pointers to the
caller's arrays, and ``fval`` is 0 without ``f``.  So the ``"daqp"`` backend checks ``b``
(shape, finiteness: ``ValueError``) and copies it into an owned buffer, the only array the
workspace ever sees; checks the return code of ``update`` and the exit flag; recomputes the
objective; and verifies the warm solution for the new ``b`` with one mat-vec, row by row
``A w - b <= tol_i`` and a zero duality gap ``|lam'(b - A w)| <= gap_rtol (1 + |J|)``
(stationarity is exact by construction; checked when ``f`` is passed): the KKT conditions, so
a stale or corrupt result cannot pass.  On any failure the workspace is rebuilt and the problem
solved cold (``fallback`` says so).  ``tol_i = verify_factor * primal_tol * ||A_i R^-1||_2 +
1e-9`` is DAQP's own acceptance of a normalised row (``R' R = 2 H``) in the units of ``b``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import daqp
import numpy as np
import scipy.linalg

from cmdlib.qp.base import Outcome, QPSolver, check_count, check_positive

__all__ = ["DAQPSettings", "DAQPWarmSolver", "DAQPColdSolver"]

# Absolute floor (units of b) added to the per-row verification tolerance.
_VERIFY_ABS_TOL = 1e-9

# DAQP exit flags (daqp/include/constants.h) -> (text, normalised status).
_DAQP_EXITFLAGS = {2: ("soft optimal", "optimal"), 1: ("optimal", "optimal"), -1: ("infeasible", "infeasible"),
                   -2: ("cycling", "numerical_error"), -3: ("unbounded", "unbounded"),
                   -4: ("iteration limit", "iteration_limit"), -5: ("nonconvex", "numerical_error"),
                   -6: ("overdetermined initial active set", "numerical_error"), -7: ("time limit", "time_limit")}


@dataclass(frozen=True)
class DAQPSettings:
    """Settings of the ``"daqp"`` and ``"daqp-cold"`` backends (DAQP's defaults in parentheses)."""

    # primal feasibility on the normalised rows of A R^-1 (1e-6): tighter for the ill-conditioned
    # Hessians of (36), slack weights 1e-5 .. 1e5
    primal_tol: float = 1e-8
    dual_tol: float = 1e-12
    iter_limit: int = 10000            # active-set iterations
    eps_prox: float = 0.0              # 0: off (H is checked positive definite); < 0 automatic; > 0 proximal
    verify: bool = True                # verify every solution for the current b (module docstring): one mat-vec
    verify_factor: float = 10.0        # multiple of DAQP's own row tolerance allowed
    verify_gap_rtol: float = 1e-7      # duality gap |lam'(b - A w)| allowed, relative to 1 + |J|

    def __post_init__(self):
        check_positive(self, ("primal_tol", "dual_tol", "verify_factor", "verify_gap_rtol"))
        check_count("iter_limit", self.iter_limit)
        if not (isinstance(self.eps_prox, (int, float)) and math.isfinite(self.eps_prox)):
            raise ValueError(f"eps_prox must be a finite number, got {self.eps_prox!r}")
        if not isinstance(self.verify, (bool, np.bool_)):
            raise ValueError(f"verify must be a bool, got {self.verify!r}")

    def daqp_dict(self) -> dict:
        """The settings understood by DAQP itself, as a dict."""
        return {"primal_tol": float(self.primal_tol), "dual_tol": float(self.dual_tol),
                "iter_limit": int(self.iter_limit), "eps_prox": float(self.eps_prox)}


# Raw status text per DAQP exit flag, formatted once.
_DAQP_RAW = {flag: f"DAQP exitflag {flag} ({text})" for flag, (text, _) in _DAQP_EXITFLAGS.items()}


def _daqp_text(exitflag: int) -> tuple[str, str]:
    """DAQP exit flag -> (raw status text, normalised status)."""
    if exitflag in _DAQP_EXITFLAGS:
        return _DAQP_RAW[exitflag], _DAQP_EXITFLAGS[exitflag][1]
    return f"DAQP exitflag {exitflag} (unknown)", "numerical_error"


class _DAQPBase(QPSolver):
    """Shared DAQP machinery: ``2 H``, verification, exit-flag mapping."""

    def __init__(self, H, A, settings):
        super().__init__(H, A, settings)
        # DAQP minimises 0.5 w' H_daqp w + f' w, so H_daqp = 2 H gives w' H w.
        self._H2 = np.ascontiguousarray(2.0 * self._H)
        # ||A_i R^-1||_2 with R' R = 2 H: the scale of DAQP's row acceptance test.
        L = np.linalg.cholesky(self._H2)
        LinvAT = scipy.linalg.solve_triangular(L, self._A.T, lower=True)
        row_scale = np.sqrt(np.einsum("ij,ij->j", LinvAT, LinvAT))
        s = self.settings
        self._row_tol = s.verify_factor * s.primal_tol * row_scale + _VERIFY_ABS_TOL
        # [A; H] stacked: one mat-vec gives both A w (check) and H w (objective).
        self._AH = np.ascontiguousarray(np.vstack([self._A, self._H]))
        self._y = np.empty(self._m_solver + self.n)
        self._r = self._y[: self._m_solver]        # views into _y
        self._Hx = self._y[self._m_solver:]
        self._daqp_settings = s.daqp_dict()
        self._lam = None                          # multipliers of the last accepted solve
        self._start_sense = np.zeros(self._m_solver, dtype=np.intc)

    @property
    def row_tolerance(self) -> np.ndarray:
        """(m_solver,) ndarray: the verification tolerance ``tol_i`` of each row given to DAQP (a copy)."""
        return self._row_tol.copy()

    def active_set(self) -> np.ndarray | None:
        """Rows with a nonzero multiplier at the last accepted solve (DAQP's final working set)."""
        if self._lam is None:
            return None
        active = np.asarray(self._lam) != 0.0
        if self._keep_rows is None:
            return active
        full = np.zeros(self.m, dtype=bool)
        full[self._keep_rows] = active
        return full

    def _start_flags(self) -> np.ndarray:
        """DAQP's sense flags (ACTIVE = 1) for the loaded working-set hint."""
        np.copyto(self._start_sense, self._start, casting="unsafe")
        return self._start_sense

    def _check(self, x, lam, fval) -> str:
        """Empty if (x, lam) satisfies the KKT conditions for the loaded b, f; else why not.

        Expects ``self._r = A x`` (computed by :meth:`_outcome`).  Checks primal
        feasibility row by row, a zero duality gap ``lam'(b - A x)`` and, when
        ``f`` was passed, stationarity ``2 H x + f + A' lam = 0``.
        """
        r = self._r
        r -= self._b
        gap = abs(float(np.dot(lam, r)))
        r -= self._row_tol
        worst = float(r.max())
        if not worst <= 0.0:                       # also catches NaN
            i = int(np.argmax(r)) if math.isfinite(worst) else 0
            return f"row {i} violated by {worst + self._row_tol[i]:.3e} (tolerance {self._row_tol[i]:.1e})"
        if not gap <= self.settings.verify_gap_rtol * (1.0 + abs(fval)):
            return f"duality gap lam'(b - A w) = {gap:.3e} (objective {fval:.6g})"
        if self._f_given:
            ATlam = self._A.T @ lam
            res = float(np.abs(2.0 * self._Hx + self._f + ATlam).max())
            scale = 1.0 + float(np.abs(self._f).max()) + float(np.abs(ATlam).max())
            if not res <= self.settings.verify_gap_rtol * scale:
                return f"stationarity residual 2 H w + f + A' lam = {res:.3e}"
        return ""

    def _outcome(self, x, exitflag, lam, iterations, fallback="") -> Outcome:
        """Map a DAQP result to an outcome (verifying it if enabled).

        The objective is recomputed as ``x' H x + f' x``: ``daqp.Model.solve``
        returns ``fval = 0`` whenever the workspace was set up without a linear
        term.
        """
        raw, status = _daqp_text(exitflag)
        self._lam = None
        if status != "optimal":
            return self._failed(status, raw, iterations, fallback)
        np.dot(self._AH, x, out=self._y)
        fval = float(np.dot(x, self._Hx))
        if self._f_nonzero:
            fval += float(np.dot(self._f, x))
        if self.settings.verify:
            why = self._check(x, lam, fval)
            if why:
                return self._failed("verification_failed", f"{raw}; {why}", iterations, fallback)
        self._lam = lam
        return (x, fval, "optimal", raw, iterations, fallback)


class DAQPWarmSolver(_DAQPBase):
    """``"daqp"``: persistent, warm-started ``daqp.Model`` (updates bupper only).

    The workspace (factorisations of ``2H`` and ``A R^{-1}``) is set up once, at construction,
    so that its cost is a design-time cost and not the first control step's.  Each solve calls
    ``update(bupper=b)`` (and ``f`` when it changes) and re-solves from the previous working set,
    or from the rows of ``start`` when the caller passes them (``update(sense=...)``, DAQP's
    ACTIVE flag).  Any failure of the warm attempt (negative return of ``update``, a
    non-positive exit flag, a failed verification) triggers a fresh ``setup`` and a cold solve,
    reported in :attr:`QPSolution.fallback`.
    """

    backend = "daqp"

    def __init__(self, H, A, settings):
        super().__init__(H, A, settings)
        self._with_f = False        # workspace set up with a linear term
        self._model = None
        self._empty_sense = np.zeros(self._m_solver, dtype=np.intc)
        self._setup()               # b = 0 here; every solve loads its own bupper

    def _setup(self) -> int:
        """(Re)build the workspace from scratch for the loaded b, f; return DAQP's flag."""
        model = daqp.Model()
        model.settings = self._daqp_settings
        flag, _ = model.setup(self._H2, self._f if self._with_f else None, self._A, self._b)
        self._model = model if flag >= 0 else None
        self._f_dirty = False
        return flag

    def reset(self) -> None:
        """Forget the warm start: the next solve starts from an empty working set.

        The factorised workspace is kept and only its working set is cleared
        (``update(sense=0)``); the next solve then equals a cold
        ``daqp.solve``.  A workspace that a failed update corrupted (see the module
        docstring) is never kept: every failure path rebuilds it with ``setup``, and
        if clearing the working set itself fails the workspace is rebuilt too.
        """
        if self._model is None or self._model.update(sense=self._empty_sense) < 0:
            self._setup()

    def _solve_loaded(self) -> Outcome:
        if self._f_given and not self._with_f:
            self._with_f = True     # first linear term: rebuild with f (never undone)
            self._model = None
        model = self._model
        fallback = ""
        iterations = 0
        if model is not None:
            extra = {} if self._start is None else {"sense": self._start_flags()}
            if self._f_dirty:
                flag = model.update(bupper=self._b, f=self._f, **extra)
                self._f_dirty = False
            else:
                flag = model.update(bupper=self._b, **extra)
            if flag < 0:
                fallback = f"daqp.Model.update returned {flag}"
            else:
                x, fval, exitflag, info = model.solve()
                iterations = info["iterations"]
                out = self._outcome(x, exitflag, info["lam"], iterations)
                if out[2] == "optimal":
                    return out
                fallback = f"warm attempt rejected ({out[2]}): {out[3]}"
        # Cold solve from a freshly built workspace.
        flag = self._setup()
        if self._model is None:
            raw, status = _daqp_text(flag)
            return self._failed(status, f"setup: {raw}", iterations, fallback)
        x, fval, exitflag, info = self._model.solve()
        if fallback:
            fallback += "; workspace rebuilt and solved cold"
        return self._outcome(x, exitflag, info["lam"], iterations + info["iterations"], fallback)


class DAQPColdSolver(_DAQPBase):
    """``"daqp-cold"``: ``daqp.solve`` one-shot (setup and solve) at every call."""

    backend = "daqp-cold"

    def __init__(self, H, A, settings):
        super().__init__(H, A, settings)
        self._blower = np.full(self._m_solver, -1e30)
        self._sense = np.zeros(self._m_solver, dtype=np.intc)

    def _solve_loaded(self) -> Outcome:
        sense = self._sense if self._start is None else self._start_flags()
        x, fval, exitflag, info = daqp.solve(self._H2, self._f, self._A, self._b, self._blower, sense,
                                             **self._daqp_settings)
        return self._outcome(x, exitflag, info["lam"], info["iterations"])
