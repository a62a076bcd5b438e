"""The Gilbert-Tan iteration behind :func:`cmdlib.sets.maximal_admissible_set`.

:class:`MASBuilder` holds the state of the iteration over the constraint stack (38): the rows
kept so far (:class:`RowStore`), one persistent HiGHS support model, a pool of points known to
lie in the current set (:class:`PointPool`) and shifted LP dual certificates. Cheap exact
certificates replace most LPs:

- a candidate row violated by a point known to be in the current set is not implied;
- a candidate whose row of ``G`` was implied one step earlier is implied if that LP's dual
  certificate, shifted one step by ``Psi``, already bounds it.

Certificates only skip an LP whose answer they prove, so the rows kept are the ones a plain
one-LP-per-row implementation keeps.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from .common import ZERO_ROW_RTOL
from .lp import SupportLP


class PointPool:
    """Points known to lie in the current polyhedron (which contains the origin in its interior).

    A row ``a z <= b`` is certainly not implied if a pool point violates it by more than tol.
    When a row is added, pool points violating it are pulled back towards the origin onto it.
    """

    def __init__(self, n: int, capacity: int):
        self.P = np.empty((capacity, n))
        self.size = 0
        self._next = 0
        self.capacity = capacity

    def add(self, p: np.ndarray) -> None:
        """Add point ``p`` to the pool."""
        self.P[self._next] = p
        self._next = (self._next + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def best(self, a: np.ndarray):
        """Largest ``a'p`` over the pool and the point attaining it."""
        if self.size == 0:
            return -math.inf, None
        s = self.P[: self.size] @ a
        k = int(np.argmax(s))
        return float(s[k]), self.P[k]

    def cut(self, a: np.ndarray, b: float) -> None:
        """Drop the points that violate ``a @ p <= b``."""
        if self.size == 0:
            return
        P = self.P[: self.size]
        s = P @ a
        over = s > b
        if np.any(over):
            P[over] *= (b / s[over])[:, None]


class RowStore:
    """Growing arrays of MAS rows: raw (n), unit rows in reduced coordinates (nr), provenance."""

    def __init__(self, n: int, nr: int, capacity: int = 256):
        self.n = n
        self.nr = nr
        self.m = 0
        self.raw = np.empty((capacity, n))
        self.unit = np.empty((capacity, nr))
        self.rhs = np.empty(capacity)
        self.unit_rhs = np.empty(capacity)
        self.norm = np.empty(capacity)
        self.step = np.empty(capacity, dtype=int)
        self.row = np.empty(capacity, dtype=int)

    def _grow(self) -> None:
        grow = self.raw.shape[0]
        self.raw = np.vstack([self.raw, np.empty((grow, self.n))])
        self.unit = np.vstack([self.unit, np.empty((grow, self.nr))])
        self.rhs = np.concatenate([self.rhs, np.empty(grow)])
        self.unit_rhs = np.concatenate([self.unit_rhs, np.empty(grow)])
        self.norm = np.concatenate([self.norm, np.empty(grow)])
        self.step = np.concatenate([self.step, np.empty(grow, dtype=int)])
        self.row = np.concatenate([self.row, np.empty(grow, dtype=int)])

    def append(self, a, rhs, a_unit, rhs_unit, norm, step, row):
        """Store one kept row with its normalised form, norm, prediction step and constraint row."""
        if self.m == self.raw.shape[0]:
            self._grow()
        i = self.m
        self.raw[i], self.rhs[i], self.unit[i], self.unit_rhs[i] = a, rhs, a_unit, rhs_unit
        self.norm[i], self.step[i], self.row[i] = norm, step, row
        self.m += 1

    def into_set(self, z: np.ndarray) -> np.ndarray:
        """Scale ``z`` towards the origin until it satisfies every stored row."""
        s = self.unit[: self.m] @ z
        ratio = np.max(s / self.unit_rhs[: self.m]) if self.m else 0.0
        return z / ratio if ratio > 1.0 else z


def observable_basis(Psi: np.ndarray, G: np.ndarray, rtol: float = 1e-9) -> np.ndarray:
    """Orthonormal basis ``Q : (nz, r)`` of the row space spanned by all ``G Psi^j``, j >= 0.

    Block Krylov iteration on the rows, orthogonalised by SVD; a direction counts when its
    singular value exceeds ``rtol`` times the size of the block it came from.
    """
    nz = Psi.shape[0]
    if G.shape[0] == 0:
        return np.zeros((nz, 0))

    def new_directions(block, V):
        scale = float(np.max(np.linalg.norm(block, axis=1)))
        if not scale > 0:
            return np.zeros((0, nz))
        block = block / scale
        for _ in range(2):  # project out the known directions twice (re-orthogonalisation)
            if V.shape[0]:
                block = block - (block @ V.T) @ V
        _, s, Vh = scipy.linalg.svd(block, full_matrices=False)
        return Vh[s > rtol]

    V = new_directions(G, np.zeros((0, nz)))
    frontier = V
    while frontier.shape[0] and V.shape[0] < nz:
        frontier = new_directions(frontier @ Psi, V)
        V = np.vstack([V, frontier])
    return V.T


def _add_recession_point(pool: PointPool, store: RowStore, ray: np.ndarray) -> None:
    """Add a far point along a recession direction of the current set (if it is one)."""
    nrm = float(np.linalg.norm(ray))
    if not nrm > 0:
        return
    for d in (ray / nrm, -ray / nrm):
        s = store.unit[: store.m] @ d
        if np.all(s <= 1e-12):
            far = 1e6 * max(1.0, float(np.max(store.unit_rhs[: store.m])))
            pool.add(store.into_set(far * d))
            return


class MASBuilder:
    """State of the Gilbert-Tan iteration: kept rows, LP model, point pool, certificates.

    Rows are held raw (``G Psi^j``, for the result) and as unit rows in the reduced coordinates
    ``w = Q' Z`` of the observable row space (for every test). Besides the pool certificate of
    non-redundancy, an implied row's LP dual ``a = sum_k y_k A_k`` is kept as a certificate on
    the virtual stack rows ``(step, row of G)``; multiplied by Psi it bounds the same row of the
    next step by ``sum_k y_k UB(step_k + 1, row_k)``, where UB is the rhs of a kept row or the
    bound proved for an implied one. If that bound is within tolerance, no LP is needed.

    The builder starts with the rows of step 0 (``G Z <= f``) and the steady-state rows
    ``G Pi Z <= (1 - eps) f``; :meth:`process_step` examines the rows of one further step.
    """

    def __init__(self, Psi, G, f, Pi, eps, tol):
        nz = Psi.shape[0]
        self.Psi, self.G, self.f, self.tol = Psi, G, f, tol
        self.g_norm = np.linalg.norm(G, axis=1)
        self.active_rows = [int(i) for i in np.nonzero(self.g_norm > ZERO_ROW_RTOL * max(self.g_norm.max(), 1e-300))[0]]
        # Every row G Psi^j (and G Pi) lies in the observable row space: work in an orthonormal
        # basis Q of it (w = Q' Z). This removes the unobservable directions (e.g. a common
        # translation of positions and reference), which are unbounded in the set and make the
        # LP bases singular.
        self.Q = observable_basis(Psi, G[self.active_rows])
        self.nr = self.Q.shape[1]
        self.store = RowStore(nz, self.nr)
        self.lp = SupportLP(self.nr)
        self.pool = PointPool(self.nr, capacity=max(64, 2 * self.nr))
        self.witnesses: list[np.ndarray] = []
        self.n_lps = 0
        self.ub: dict[tuple[int, int], float] = {}
        self.certs: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.bases: dict[int, object] = {}  # last optimal basis of each row of G (warm starts)
        for i in self.active_rows:
            a_red = G[i] @ self.Q
            self._add_row(G[i], f[i], a_red, float(np.linalg.norm(a_red)), 0, i)
        pi_norm = max(1.0, float(np.linalg.norm(Pi, 2)))
        G_Pi = G @ Pi
        for i in self.active_rows:
            a_red = G_Pi[i] @ self.Q
            na = float(np.linalg.norm(a_red))
            if na > 1e-10 * self.g_norm[i] * pi_norm:
                self._add_row(G_Pi[i], (1.0 - eps) * f[i], a_red, na, -1, i)
        self.G_j = G.copy()

    def hint_points(self) -> np.ndarray:
        """Known points of the set (pool and witnesses), for the final redundancy pass."""
        return np.vstack([self.pool.P[: self.pool.size]] + [np.reshape(self.witnesses, (-1, self.nr))])

    def _add_row(self, a, rhs, a_red, na, step, i):
        a_unit, rhs_unit = a_red / na, rhs / na
        self.store.append(a, rhs, a_unit, rhs_unit, na, step, i)
        self.lp.add_rows(a_unit[None, :], np.array([rhs_unit]))
        self.pool.cut(a_unit, rhs_unit)
        self.ub[(step, i)] = rhs
        if step >= 0:
            self.certs.pop(i, None)  # a kept row: the next step has no shifted certificate

    def _certificate_from_dual(self, a_unit, na):
        """Polished LP dual of the last solve as (steps, rows, weights on raw rows), or None."""
        y = self.lp.dual_weights()
        support = np.nonzero(y > 1e-12 * max(1.0, float(y.max(initial=0.0))))[0]
        if support.size == 0:
            return None
        A_s = self.store.unit[support]
        y_s, *_ = np.linalg.lstsq(A_s.T, a_unit, rcond=None)
        if np.any(y_s < 0) or np.linalg.norm(A_s.T @ y_s - a_unit) > 1e-11:
            return None
        weights = na * y_s / self.store.norm[support]
        return self.store.step[support].copy(), self.store.row[support].copy(), weights

    def _try_certificate(self, j, i, na):
        """'implied', 'fail' or 'wait' for row (j, i) from the shifted certificate of (j-1, i)."""
        steps, rows, weights = self.certs[i]
        new_steps = np.where(steps >= 0, steps + 1, -1)
        bound = 0.0
        for s_k, r_k, w_k in zip(new_steps, rows, weights):
            u = self.ub.get((int(s_k), int(r_k)))
            if u is None:
                return "wait" if s_k == j else "fail"
            bound += w_k * u
        if bound <= self.f[i] + self.tol * na:
            self.ub[(j, i)] = bound
            self.certs[i] = (new_steps, rows, weights)
            return "implied"
        return "fail"

    def _apply_certificates(self, j, undecided, norms) -> None:
        """Drop from ``undecided`` every row a shifted certificate proves implied (in place)."""
        progress = True
        while progress:
            progress = False
            for i in list(undecided):
                if i not in self.certs:
                    continue
                outcome = self._try_certificate(j, i, norms[i])
                if outcome == "implied":
                    undecided.remove(i)
                    progress = True
                elif outcome == "fail":
                    del self.certs[i]

    def process_step(self, j: int) -> int:
        """Examine the rows of G Psi^j; return how many were added."""
        self.G_j = self.G_j @ self.Psi
        G_j_red = self.G_j @ self.Q
        norms = np.linalg.norm(G_j_red, axis=1)
        added = 0
        undecided = []
        for i in self.active_rows:
            if norms[i] <= 1e-13 * self.g_norm[i]:
                self.ub[(j, i)] = self.f[i]  # identically zero row: 0 <= f_i always holds
                self.certs.pop(i, None)
            else:
                undecided.append(i)
        while undecided:
            self._apply_certificates(j, undecided, norms)
            if not undecided:
                break
            no_cert = [i for i in undecided if i not in self.certs]
            i = no_cert[0] if no_cert else undecided[0]
            undecided.remove(i)
            added += self._decide(j, i, G_j_red[i], norms[i])
        return added

    def _ascend(self, p, a_unit, target, n_bounces: int = 10):
        """Walk from a point of the set along ``a_unit`` (projected on blocking rows) inside it.

        A few steps of a feasible-direction ascent: each step goes as far as the kept rows allow
        (ratio test), then continues along ``a_unit`` projected off the blocking rows met so far.
        The result stays in the set; the walk stops once ``a_unit'p > target`` (a witness that
        the row is not implied) or when it cannot move.
        """
        A = self.store.unit[: self.store.m]
        slack = np.maximum(self.store.unit_rhs[: self.store.m] - A @ p, 0.0)
        d = a_unit.copy()
        basis = []  # orthonormal normals of the blocking rows
        for _ in range(n_bounces):
            Ad = A @ d
            up = np.nonzero(Ad > 1e-12)[0]
            if up.size == 0:
                break  # unbounded along d: leave it to the LP
            ratios = slack[up] / Ad[up]
            k = int(np.argmin(ratios))
            step = ratios[k]
            p = p + step * d
            slack = np.maximum(slack - step * Ad, 0.0)
            slack[up[k]] = 0.0
            if a_unit @ p > target:
                break
            q = A[up[k]].copy()
            for v in basis:
                q -= (q @ v) * v
            nq = float(np.linalg.norm(q))
            if nq <= 1e-9:
                break
            basis.append(q / nq)
            d = a_unit.copy()
            for v in basis:
                d -= (d @ v) * v
            if np.linalg.norm(d) <= 1e-9:
                break
        return p

    def _pool_witness(self, a_unit, rhs_unit):
        """A point of the set violating the row (the pool's best, walked uphill), or None."""
        best, witness = self.pool.best(a_unit)
        ascended = False
        if best <= rhs_unit + self.tol and witness is not None:
            witness = self._ascend(witness, a_unit, rhs_unit + self.tol)
            best = float(a_unit @ witness)
            ascended = True
        if best > rhs_unit + self.tol:
            return witness.copy(), ascended
        return None, ascended

    def _decide(self, j, i, a_red, na) -> int:
        """Pool certificate or LP for row (j, i); add it if not implied. Returns 1 if added."""
        a = self.G_j[i]
        a_unit, rhs_unit = a_red / na, self.f[i] / na
        witness, ascended = self._pool_witness(a_unit, rhs_unit)
        if witness is not None:  # a point of the set violates the row: not implied
            self.witnesses.append(witness)
            if ascended:
                self.pool.add(witness)  # pulled back onto the new row by _add_row
            self._add_row(a, self.f[i], a_red, na, j, i)
            return 1
        basis = self.bases.get(i)
        if basis is not None:
            self.lp.set_basis(basis)
        kind, value, z, ray = self.lp.maximise(a_unit)
        self.n_lps += 1
        if kind == "optimal":
            self.bases[i] = self.lp.get_basis()
        if kind == "unbounded":
            self._add_row(a, self.f[i], a_red, na, j, i)
            if ray is not None:
                _add_recession_point(self.pool, self.store, ray)
            return 1
        if value > rhs_unit + self.tol:
            self.witnesses.append(z.copy())
            self._add_row(a, self.f[i], a_red, na, j, i)
            self.pool.add(self.store.into_set(z))
            return 1
        self.ub[(j, i)] = value * na
        cert = self._certificate_from_dual(a_unit, na)
        if cert is None:
            self.certs.pop(i, None)
        else:
            self.certs[i] = cert
        self.pool.add(self.store.into_set(z))
        return 0
