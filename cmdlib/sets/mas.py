"""Maximal admissible set (Section III-F of the paper, Gilbert & Tan, the paper's ref. [17]).

:func:`maximal_admissible_set` returns the MAS of ``Z+ = Psi Z`` under ``G Psi^j Z <= f`` for
all ``j >= 0``: the constraint stack (38) truncated at its determinedness index and made
minimal. :func:`limit_projector` gives ``Pi = lim_j Psi^j`` for a marginally stable ``Psi``.
A set whose iteration stops at ``max_steps`` is only an outer approximation of the MAS: it
raises :class:`MASNotConverged` unless the caller passes ``accept_outer=True``.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .common import as_matrix, as_vector, check_tol
from .gilbert_tan import MASBuilder
from .polytope import Polytope, halfspace_contains
from .redundancy import RAY_SEED, redundancy_pass

__all__ = ["DEFAULT_EPS", "MASResult", "MASNotConverged", "limit_projector", "maximal_admissible_set"]

#: Default relative tightening of the steady-state rows of the MAS (see maximal_admissible_set).
DEFAULT_EPS = 1e-3


class MASNotConverged(RuntimeError):
    """The Gilbert-Tan iteration reached ``max_steps`` while still adding rows.

    The rows found so far describe an outer approximation of the maximal admissible set (a
    superset: states in it may still violate a constraint later), which is not invariant and
    must not be used as the terminal set. Pass ``accept_outer=True`` to
    :func:`maximal_admissible_set` to get it anyway (with ``converged=False``).  ``max_steps`` is
    the step budget reached, ``n_rows`` the rows kept when the iteration stopped.
    """

    def __init__(self, max_steps: int, n_rows: int):
        self.max_steps = int(max_steps)
        self.n_rows = int(n_rows)
        super().__init__(f"maximal_admissible_set did not converge within max_steps={self.max_steps} "
                         f"({self.n_rows} rows, still adding rows at the last step): the set is only an outer "
                         "approximation of the maximal admissible set; raise max_steps or eps, or pass "
                         "accept_outer=True to use it anyway")

    def __reduce__(self):
        return type(self), (self.max_steps, self.n_rows)


@dataclass(frozen=True, eq=False)
class MASResult:
    """Maximal admissible set ``{Z : F Z <= t}`` from :func:`maximal_admissible_set`."""

    # (m, nz) rows G[row] Psi^step (not normalised; in the units of G), and G[row] Pi for the steady-state rows
    F: np.ndarray
    t: np.ndarray  # (m,) right-hand sides: f[row], or (1 - eps) f[row] for the steady-state rows
    # (m,) predicted step j of each row (G Psi^j Z_k <= f constrains step k + j); -1 for the epsilon-tightened steady-
    # state rows. Rows are sorted by step, the steady-state rows last
    step: np.ndarray
    row: np.ndarray  # (m,) index of the row of G each row of F derives from
    # smallest j* with O_{j*} = O_{j* + 1} (Gilbert-Tan's determinedness index): the rows of steps 0..j* (plus the
    # steady-state rows) define the set. If not converged, the last step examined
    determinedness: int
    # false if max_steps was reached before a whole block of rows was implied (only possible with accept_outer=True; the
    # set is then an outer approximation)
    converged: bool
    n_lps: int  # number of LPs solved (construction and redundancy removal)
    eps: float  # relative tightening of the steady-state rows
    build_time_s: float  # wall-clock time of the whole computation
    n_rows_before_removal: int  # rows kept by the incremental construction, before the final redundancy removal

    @property
    def n_rows(self) -> int:
        """Number of rows of ``F``."""
        return int(self.F.shape[0])

    @property
    def polytope(self) -> Polytope:
        """The set ``{Z : F Z <= t}`` as a :class:`Polytope` (read-only copies of F and t)."""
        return Polytope(self.F, self.t)

    def contains(self, Z, tol: float = 1e-9) -> np.ndarray:
        """Membership test ``F Z <= t + tol * |F_i|`` for points ``Z : (nz,)`` or ``(N, nz)``."""
        return halfspace_contains(self.F, self.t, Z, tol)

    def check_rows(self, Psi: np.ndarray, G: np.ndarray, f: np.ndarray, eps: float, rtol: float = 1e-9) -> None:
        """Raise ValueError unless this is a converged set of the rows (38) of ``Psi``, ``G``, ``f``.

        The shapes and dtypes the system implies, the row and step indices, ``eps``, and each
        row recomputed: ``F = G[row] Psi^step`` (``G[row] Pi`` for the steady-state rows) and
        ``t = f[row]`` (``(1 - eps) f[row]``), to ``rtol`` of the row's largest entry.  It does
        not show that no row is missing (that takes the LPs of :func:`maximal_admissible_set`).
        ``eps`` is the steady-state tightening the set was computed with.
        """
        nz, p = Psi.shape[0], G.shape[0]
        arrays = {"F": (self.F, "f", 2), "t": (self.t, "f", 1), "step": (self.step, "i", 1), "row": (self.row, "i", 1)}
        for name, (a, kind, ndim) in arrays.items():
            if type(a) is not np.ndarray or a.dtype.kind != kind or a.ndim != ndim:
                raise ValueError(f"MAS {name} must be a {ndim}-d array of kind {kind!r}, got {type(a).__name__} "
                                 f"{getattr(a, 'dtype', '')} of shape {getattr(a, 'shape', None)}")
        m = self.F.shape[0]
        if self.F.shape != (m, nz) or any(a.shape != (m,) for a in (self.t, self.step, self.row)):
            raise ValueError(f"MAS F must be (m, {nz}) with (m,) t, step and row for this system, got F "
                             f"{self.F.shape}, t {self.t.shape}, step {self.step.shape}, row {self.row.shape}")
        if (self.converged is not True or self.eps != eps or not 0 <= self.row.min(initial=0) <= self.row.max(initial=0) < p
                or self.step.min(initial=0) < -1 or self.step.max(initial=0) > self.determinedness):
            raise ValueError(f"MAS of {m} rows is not a converged set of the {p} rows of G with eps = {eps:g} "
                             f"(converged {self.converged!r}, eps {self.eps!r}, rows {self.row.min(initial=0)}.."
                             f"{self.row.max(initial=0)}, steps up to {self.step.max(initial=0)})")
        expected, block = np.empty_like(self.F), np.array(G, dtype=float)
        for j in range(int(self.step.max(initial=-1)) + 1):
            expected[self.step == j] = block[self.row[self.step == j]]
            block = block @ Psi
        steady = self.step == -1
        if steady.any():
            expected[steady] = (G @ limit_projector(Psi))[self.row[steady]]
        rhs = np.where(steady, (1.0 - eps) * f[self.row], f[self.row])
        scale = np.abs(expected).max(axis=1, initial=0.0)
        if not (np.all(np.abs(self.F - expected) <= rtol * scale[:, None])
                and np.all(np.abs(self.t - rhs) <= rtol * np.abs(rhs))):
            raise ValueError(f"MAS rows are not the rows G Psi^j of this system ({m} rows checked)")


def limit_projector(Psi) -> np.ndarray:
    """The limit ``Pi = lim_{j->inf} Psi^j`` of a (marginally) stable ``Psi``.

    ``Pi`` is the spectral projector onto the eigenspace of the eigenvalue 1, computed exactly
    from the right and left null spaces ``V``, ``W`` of ``Psi - I``:
    ``Pi = V (W' V)^{-1} W'``. In the controller, the held final preview block and the constant
    perturbation ``c_inf`` of (35) give ``Psi`` such unit eigenvalues; ``Pi`` is zero for a Schur
    stable ``Psi``.  ValueError if ``Psi`` is not square, if the eigenvalue 1 is not semisimple (a
    Jordan block: ``Psi^j`` grows linearly), or if any other eigenvalue has modulus ``>= 1``
    (``Psi^j`` diverges or oscillates).
    """
    Psi = _square(Psi)
    nz = Psi.shape[0]
    U, s, Vh = scipy.linalg.svd(Psi - np.eye(nz))
    null_tol = 1e-10 * max(1.0, s[0] if s.size else 0.0)
    k = int(np.sum(s <= null_tol))
    if k == 0:
        Pi = np.zeros((nz, nz))
    else:
        V = Vh[nz - k:].T  # right null space of Psi - I
        W = U[:, nz - k:]  # left null space
        WV = W.T @ V
        if np.linalg.cond(WV) > 1e8:
            raise ValueError("Psi has a non-semisimple eigenvalue 1 (a Jordan block): Psi^j grows without "
                             "bound, so no maximal admissible set exists")
        Pi = V @ np.linalg.solve(WV, W.T)
    eigs = np.linalg.eigvals(Psi - Pi)
    worst = int(np.argmax(np.abs(eigs)))
    rho = float(np.abs(eigs[worst]))
    if rho >= 1.0 - 1e-10:
        lam = eigs[worst]
        raise ValueError(f"Psi^j does not converge: eigenvalue {lam:.6g} with modulus {rho:.6g} >= 1 besides "
                         "a semisimple eigenvalue 1 (Psi must be Schur stable apart from semisimple unit "
                         "eigenvalues)")
    return Pi


def _square(Psi) -> np.ndarray:
    Psi = as_matrix(Psi, "Psi")
    if Psi.shape[0] != Psi.shape[1]:
        raise ValueError(f"Psi must be square, got shape {Psi.shape}")
    return Psi


def _check_inputs(Psi, G, f, eps, tol, max_steps):
    """Validated (Psi, G, f, eps, tol, max_steps) of :func:`maximal_admissible_set`."""
    Psi = _square(Psi)
    G = as_matrix(G, "G", Psi.shape[0])
    f = as_vector(f, "f", G.shape[0])
    if np.any(f <= 0):
        i = int(np.nonzero(f <= 0)[0][0])
        raise ValueError(f"f must be > 0 (origin in the interior), got f[{i}] = {f[i]}")
    eps = float(eps)
    if not (0.0 <= eps < 1.0):
        raise ValueError(f"eps must satisfy 0 <= eps < 1, got {eps}")
    tol = check_tol(tol)
    if int(max_steps) != max_steps or max_steps < 1:
        raise ValueError(f"max_steps must be an integer >= 1, got {max_steps}")
    return Psi, G, f, eps, tol, int(max_steps)


def _iterate(builder: MASBuilder, max_steps: int, progress: bool):
    """Gilbert-Tan steps ``j = 1, 2, ...`` until a whole block is implied: (converged, j*)."""
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=None, desc="MAS steps", unit="step", file=sys.stderr)
    converged, determinedness = False, max_steps
    for j in range(1, max_steps + 1):
        added = builder.process_step(j)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(rows=builder.store.m, lps=builder.n_lps)
        if added == 0:
            converged, determinedness = True, j - 1
            break
    if bar is not None:
        bar.close()
    return converged, determinedness


def _final_removal(builder: MASBuilder, tol: float):
    """Redundancy pass over all kept rows (rays from the origin first): (keep mask, LPs)."""
    store = builder.store
    m = store.m
    An, bn = store.unit[:m], store.unit_rhs[:m]
    order = np.lexsort((store.step[:m], store.row[:m]))
    rng = np.random.default_rng(RAY_SEED)
    return redundancy_pass(builder.lp, An, bn, tol, np.zeros(builder.nr), builder.hint_points(), order, rng)


def maximal_admissible_set(Psi, G, f, *, eps: float = DEFAULT_EPS, tol: float = 1e-9, max_steps: int = 1000,
                           remove_redundant: bool = True, progress: bool = False,
                           accept_outer: bool = False) -> MASResult:
    """Maximal admissible set of ``Z+ = Psi Z`` under ``G Psi^j Z <= f`` for all ``j >= 0``.

    Equation (38) of the paper without a hand-picked ``n_con``: Gilbert & Tan's algorithm (the
    paper's ref. [17]) adds, for ``j = 1, 2, ...``, each row of ``G Psi^j`` that is not implied
    (by an LP) by the rows kept so far, and stops at the first ``j`` whose whole block is
    implied; then ``O_{j-1} = O_inf`` and ``j* = j - 1`` is the determinedness index. An
    optional final pass removes the rows made redundant by later ones.

    If ``Psi`` is only marginally stable (semisimple eigenvalue 1, as with the held reference and
    ``c_inf`` of (35)), the plain algorithm need not terminate. Following Gilbert & Tan, the
    steady-state rows ``G Pi Z <= (1 - eps) f`` (``Pi = lim Psi^j``, :func:`limit_projector`) are
    added: this is their ``O_inf^eps``, finitely determined, and within a relative ``eps`` of the
    true MAS (only states whose steady state lies within ``eps`` of a limit are excluded).
    Steady-state rows that are identically zero (constraints not excited at steady state) are
    omitted.

    Parameters
    ----------
    Psi : (nz, nz) array_like
        Autonomous prediction model, Schur stable apart from a semisimple eigenvalue 1.
    G : (p, nz) array_like
        Constraint rows at one step (37).
    f : (p,) array_like
        Right-hand sides, all > 0 (the origin must be interior, as Gilbert & Tan assume).
    eps : float
        Relative tightening of the steady-state rows, 0 <= eps < 1 (0: the plain algorithm,
        which may not terminate; unused for a Schur stable ``Psi``).  The default keeps the
        steady state 0.1 % inside each limit; the determinedness index grows like
        log(1 / eps) / log(1 / rho), rho the spectral radius of ``Psi - Pi``.
    tol : float
        Implication tolerance in normalised units (a distance in ``Z``, see
        :mod:`cmdlib.sets.redundancy`).
    max_steps : int
        Largest step ``j`` examined.
    remove_redundant : bool
        Run the final redundancy removal over all kept rows (minimal MAS).
    progress : bool
        Show a tqdm progress bar over the steps.
    accept_outer : bool
        If the iteration reaches ``max_steps`` still adding rows, return the rows found so far
        (an outer approximation, ``converged=False``) instead of raising.

    Raises
    ------
    MASNotConverged
        If ``max_steps`` is reached before a whole block of rows is implied and
        ``accept_outer`` is False.
    ValueError
        For bad shapes, non-finite data, ``f`` not strictly positive, ``eps`` outside [0, 1),
        or a ``Psi`` with a Jordan block at 1 or another eigenvalue of modulus >= 1.

    Notes
    -----
    Cheap exact certificates replace most LPs (:mod:`cmdlib.sets.gilbert_tan`): a candidate row
    violated by a point known to be in the current set is not implied and is added at once; a
    candidate whose row of ``G`` was implied one step earlier is implied if that LP's dual
    certificate, shifted one step by ``Psi``, bounds it; only the others get a warm-started LP
    (from the last basis of the same row of ``G``) on one persistent HiGHS model. In the final
    pass, rays from the origin certify most rows as non-redundant; the rest get one LP each.
    The rows of ``F`` are returned unnormalised; ``n_lps`` and ``build_time_s`` of the result
    say what a set cost (the Section III chapter shows the paper controller's).
    """
    t_start = time.perf_counter()
    Psi, G, f, eps, tol, max_steps = _check_inputs(Psi, G, f, eps, tol, max_steps)
    builder = MASBuilder(Psi, G, f, limit_projector(Psi), eps, tol)
    converged, determinedness = _iterate(builder, max_steps, progress)
    store = builder.store
    if not converged and not accept_outer:
        raise MASNotConverged(max_steps, store.m)
    n_before = store.m
    n_lps = builder.n_lps
    keep = np.ones(n_before, dtype=bool)
    if remove_redundant and n_before:
        keep, removal_lps = _final_removal(builder, tol)
        n_lps += removal_lps
    idx = np.nonzero(keep)[0]
    idx = idx[np.lexsort((np.arange(idx.size), store.step[idx] == -1))]  # steady-state rows last
    return MASResult(F=store.raw[idx].copy(), t=store.rhs[idx].copy(), step=store.step[idx].copy(),
                     row=store.row[idx].copy(), determinedness=int(determinedness), converged=converged,
                     n_lps=int(n_lps), eps=eps, build_time_s=time.perf_counter() - t_start,
                     n_rows_before_removal=int(n_before))
