r"""Constraints, the maximal admissible set and the QP of Sections III-F and III-G: (36)-(38).

The per-step constraint rows G, f of (37) (:func:`constraint_rows`, departure 8 of
:mod:`cmdlib.controller`), their projection along the autonomous model to the maximal
admissible set (38) (:func:`terminal_set`: Gilbert-Tan with epsilon-tightening, departure 9,
cached on disk under a canonical :class:`MASKey`), the slack distribution of III-G
(:func:`slack_columns`) and the QP data of (36) (:func:`qp_data`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

from cmdlib.cache import cache_key, cached
from cmdlib.controller.layout import ZLayout, block_selector
from cmdlib.controller.settings import ControllerSettings, Limits, TwipLimits
from cmdlib.sets import MASResult, maximal_admissible_set

__all__ = ["MAS_CACHE_NAMESPACE", "MASKey", "QPData", "constraint_rows", "terminal_set", "slack_columns", "qp_data"]

logger = logging.getLogger(__name__)

#: Cache namespace of the maximal admissible sets (:func:`cmdlib.cache.cached`).
MAS_CACHE_NAMESPACE = "controller-mas"


def constraint_rows(K: np.ndarray, P: np.ndarray, Psi: np.ndarray, lay: ZLayout, limits: Limits | TwipLimits,
                    output_start: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-step constraint rows of (37) on the slack-free Zh = [x; c_hat; c_inf; r].

    :math:`G \\hat Z_k \\le f` with :math:`G = [G_u; -G_u; G_y; -G_y]`: the input
    :math:`u_k = G_u \\hat Z_k`, :math:`G_u = [-K\\ D_{c1}\\ 0\\ P]` (32), bounded by the torque
    limit, and the outputs :math:`(\\theta_p, v_x, v_y, \\dot\\phi)` of :math:`x_k`
    (``output_start = 0``, as (37)) or of :math:`x_{k+1}` (``output_start = 1``,
    :math:`G_y = E_y \\Psi`), bounded by the output limits (departure 8).  The slack columns of
    (37) are attached after the MAS (:func:`qp_data`).

    ``K`` (4, 8) is the gain (13), ``P`` (4, 3 (n_r + 1)) the feedforward (32), ``Psi`` the model
    (34)-(35); ``lay.model`` gives the sizes and the outputs whose ``limits`` apply.  Returns
    ``G`` (16, n_z), ``2 (n_u + n_outputs)`` rows, and ``f``: ``[tau] * 2 n_u``, then the output
    limits twice.
    """
    mod = lay.model
    G_u = np.zeros((mod.n_u, lay.n_z))
    G_u[:, lay.x] = -K
    G_u[:, lay.c] = block_selector(lay.n_c, mod.n_u, 0)
    G_u[:, lay.r] = P
    outputs = mod.output_indices
    E_y = np.zeros((len(outputs), lay.n_z))
    E_y[np.arange(len(outputs)), list(outputs)] = 1.0
    G_y = E_y if output_start == 0 else E_y @ Psi
    G = np.vstack([G_u, -G_u, G_y, -G_y])
    y_max = limits.output_limits(mod.output_names)
    f = np.concatenate([np.full(2 * mod.n_u, limits.torque), y_max, y_max])
    return G, f


@dataclass(frozen=True)
class MASKey:
    """Canonical cache key of a maximal admissible set (from :func:`cmdlib.controller.design.mas_cache_key`)."""

    # what defines the set: the settings fields that enter Psi, G, f and the set computation, and the model's identity
    # (robot parameters, or the matrices given)
    settings: dict
    version: str  # :func:`cmdlib.cache.source_version` of the code that computes the set

    @property
    def digest(self) -> str:
        """The cache file name, :func:`cmdlib.cache.cache_key` of this key."""
        return cache_key(MAS_CACHE_NAMESPACE, self.settings, version=self.version)


class _NotConverged(Exception):
    """Carries a MAS that did not converge out of :func:`cmdlib.cache.cached` (never stored)."""

    def __init__(self, mas: MASResult) -> None:
        super().__init__("MAS did not converge")
        self.mas = mas


def terminal_set(Psi: np.ndarray, G: np.ndarray, f: np.ndarray, settings: ControllerSettings, *,
                 key: MASKey | None = None, root: Any = None, accept_outer: bool = False) -> MASResult:
    """Maximal admissible set (38) of Zh+ = Psi Zh under G Psi^j Zh <= f for all j >= 0.

    Computed by :func:`cmdlib.sets.maximal_admissible_set` (Gilbert-Tan with the
    epsilon-tightened steady-state rows, ``settings.mas_eps``, departure 9) on the slack-free
    model.  A set that did not converge (an outer approximation) raises
    :class:`cmdlib.sets.MASNotConverged`, unless ``accept_outer`` is true: then it is
    returned with ``converged=False``, logged, and never cached as the MAS.

    ``key`` caches the set on disk (:func:`cmdlib.cache.cached`, under ``root``); None computes
    it.  A stored set that is not made of the rows of ``Psi``, ``G``, ``f``
    (:meth:`~cmdlib.sets.MASResult.check_rows`) is a miss.
    """
    def compute() -> MASResult:
        mas = maximal_admissible_set(Psi, G, f, eps=settings.mas_eps, tol=settings.mas_tol, accept_outer=accept_outer)
        if not mas.converged:
            raise _NotConverged(mas)
        return mas

    def fits(mas: Any) -> None:  # a stored set must be made of this system's rows (its key implies them)
        if type(mas) is not MASResult:
            raise TypeError(f"expected a MASResult, got {type(mas).__name__}")
        mas.check_rows(Psi, G, f, settings.mas_eps)

    try:
        mas = compute() if key is None else cached(MAS_CACHE_NAMESPACE, key.settings, compute,
                                                   version=key.version, root=root, check=fits)
    except _NotConverged as exc:
        mas = exc.mas
        logger.warning("MAS did not converge (n_c=%d, eps=%g, %d rows); the terminal set is "
                       "an outer approximation", settings.n_c, settings.mas_eps, np.asarray(mas.row).size)
    return mas


def slack_columns(mas: MASResult, settings: ControllerSettings,
                  scheme: str) -> tuple[np.ndarray, list[str], list[float]]:
    """Slack distribution of Section III-G: the slack column of each MAS output row.

    "shared": individual slacks for the first ``n_i`` predicted steps of each output and one
    shared slack per output for the rest of the infinite horizon (the steady-state rows
    included); "individual": one slack per output row; "none": no slack.  Columns no row uses
    are trimmed (III-G); predicted step 0 is the current state with ``output_start = 0``
    (departure 8 of :mod:`cmdlib.controller`).  Returns ``(col_of_row, labels, weights)``: the (m,)
    slack column of each MAS row (-1 for unsoftened rows), and the label and S_s diagonal per column.
    """
    rows = np.asarray(mas.row, dtype=int)
    steps = np.asarray(mas.step, dtype=int)
    m = rows.size
    col_of_row = -np.ones(m, dtype=int)
    if scheme == "none":
        return col_of_row, [], []
    n_u, output_names = settings.model_layout.n_u, settings.model_layout.output_names
    n_out = len(output_names)
    keys: list[tuple] = []
    for q in range(m):
        g = rows[q]
        if g < 2 * n_u:
            continue
        i = (g - 2 * n_u) % n_out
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
            labels.append(f"{output_names[i]}[{step}]")
        else:
            sign = "+" if (rows[k[2]] - 2 * n_u) < n_out else "-"
            labels.append(f"{output_names[i]}[{step}]{sign}#{k[2]}")
        initial = np.isfinite(p) and p <= settings.n_i[i]
        weights.append(settings.slack_weights_initial[i] if initial else settings.slack_weights_shared[i])
    return col_of_row, labels, weights


@dataclass(frozen=True, eq=False)
class QPData:
    """The QP (36) with the constraints (37)-(38): min w' H w s.t. F_w w <= t - F_x x - F_r r."""

    slack_map: np.ndarray  # (m, n_s) 0/1 matrix: row q of the MAS is softened by slack column j (F_w has -slack_map)
    slack_labels: tuple[str, ...]  # label of each slack column, e.g. "theta_p[1]", "v_y[inf]"
    slack_weights: np.ndarray  # (n_s,) diagonal of S_s (36)
    H: np.ndarray  # (n_w, n_w) hessian blkdiag(S_c, W S_cinf, S_s) (36), positive definite
    F_w: np.ndarray  # (m, n_w)
    F_x: np.ndarray  # (m, n_x)
    F_r: np.ndarray  # (m, n_y (n_r + 1))
    t: np.ndarray  # (m,) right-hand side of the MAS
    w_c_hat: slice  # slices of the decision vector w = [c_hat; c_inf; s]
    w_c_inf: slice
    w_s: slice
    n_s: int  # number of slacks
    dof: int  # number of decision variables n_w


def qp_data(S_c: np.ndarray, S_cinf: np.ndarray, mas: MASResult, lay: ZLayout, settings: ControllerSettings) -> QPData:
    """QP data of (36) on the MAS (38), softened with the slacks of III-G.

    The MAS rows :math:`F \\hat Z \\le t` are split by the blocks of
    :math:`\\hat Z = [x; \\hat{\\underline c}; c_\\infty; \\underline r]` into
    :math:`F_w w \\le t - F_x x - F_r \\underline r` with
    :math:`w = [\\hat{\\underline c}; c_\\infty; \\underline s]`; each softened row gets its slack
    with coefficient -1 (37).  :math:`H = \\mathrm{blkdiag}(S_c, W S_{c_\\infty}, S_s)` (36).

    ``S_c`` is the block of the cost (28), ``S_cinf`` the per-step cost of c_inf (36); the
    settings give the slack scheme, its weights and ``c_inf_weight`` (W).  All arrays of the
    result are read-only; ValueError if H is not positive definite.
    """
    F = np.asarray(mas.F, dtype=float)
    t = np.array(mas.t, dtype=float)
    col_of_row, labels, weights = slack_columns(mas, settings, settings.slack)
    n_s = len(labels)
    slack_map = np.zeros((F.shape[0], n_s))
    used = col_of_row >= 0
    slack_map[np.nonzero(used)[0], col_of_row[used]] = 1.0

    n_c4 = lay.model.n_u * lay.n_c
    F_w = np.hstack([F[:, lay.c], F[:, lay.c_inf], -slack_map])
    F_x = F[:, lay.x].copy()
    F_r = F[:, lay.r].copy()
    n_w = n_c4 + lay.n_cinf + n_s
    H = scipy.linalg.block_diag(S_c, settings.c_inf_weight * S_cinf if lay.use_c_inf else np.zeros((0, 0)),
                                np.diag(weights) if n_s else np.zeros((0, 0)))
    H = 0.5 * (H + H.T)
    if np.linalg.eigvalsh(H).min() <= 0:
        raise ValueError("QP Hessian H (36) is not positive definite")
    weights_arr = np.array(weights, dtype=float)
    for a in (slack_map, H, F_w, F_x, F_r, t, weights_arr):
        a.flags.writeable = False
    return QPData(slack_map=slack_map, slack_labels=tuple(labels), slack_weights=weights_arr, H=H, F_w=F_w,
                  F_x=F_x, F_r=F_r, t=t, w_c_hat=slice(0, n_c4), w_c_inf=slice(n_c4, n_c4 + lay.n_cinf),
                  w_s=slice(n_c4 + lay.n_cinf, n_w), n_s=n_s, dof=n_w)
