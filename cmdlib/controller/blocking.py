r"""Move blocking of the dual-mode MPC (Sections III-H and VI).

The correction is held constant over blocks of steps of lengths :math:`(l_1, \dots, l_{n_b})`,
:math:`\sum_j l_j = n_c`: :math:`\hat{\underline c} = E v` with
:math:`E = E_0 \otimes I_4` (row :math:`i` of :math:`E_0` selects the block of step
:math:`i`).  With :math:`T = \mathrm{blkdiag}(E, I)` on :math:`[v; c_\infty; \underline s]` the
QP (36) transforms exactly, :math:`H' = T^T H T`, :math:`F_w' = F_w T`, while :math:`t, F_x, F_r`
and the law (32) are unchanged (:math:`\hat c_0 = v_0`).  Only the correction is blocked, not
the feedforward :math:`L_r \underline r` (30)-(34): :math:`v = 0` stays the unconstrained
optimum, so the preview law is reproduced inside the MAS (38) of the full horizon, and the
limitation named in III-H does not arise.  The price: the shifted previous solution is not
block-constant, so recursive feasibility is not guaranteed; the safe action of
:class:`BlockedMPC` applies the block means of the shifted perturbations.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from cmdlib.controller.design import ControllerDesign
from cmdlib.controller.online import DualModeMPC, StepResult
from cmdlib.model import N_U

__all__ = ["BLOCK_SHAPES", "make_blocks", "blocking_matrix", "BlockedDesign", "blocked_design", "BlockedMPC",
           "make_controller"]

#: Block-length patterns of :func:`make_blocks`.
BLOCK_SHAPES = ("uniform", "increasing")


def _check_blocks(blocks: Any, n_c: int | None) -> tuple[int, ...]:
    """Validated block lengths (positive integers, summing to ``n_c`` unless it is None)."""
    try:
        items = tuple(blocks)
    except TypeError as exc:
        raise ValueError(f"blocks must be a sequence of positive integers, got {blocks!r}") from exc
    if not items:
        raise ValueError("blocks must contain at least one block, got ()")
    out = []
    for b in items:
        if isinstance(b, bool) or not isinstance(b, (int, np.integer)) or b < 1:
            raise ValueError(f"blocks must contain integers >= 1, got {blocks!r}")
        out.append(int(b))
    if n_c is not None and sum(out) != n_c:
        raise ValueError(f"blocks must sum to n_c = {n_c}, got sum {sum(out)} for {tuple(out)}")
    return tuple(out)


def make_blocks(n_c: int, n_blocks: int, *, shape: str = "increasing") -> tuple[int, ...]:
    """Block lengths for move blocking (Section VI): ``1 <= n_blocks <= n_c`` lengths summing to ``n_c``.

    ``shape="uniform"``: lengths differ by at most one (longer blocks last).  ``"increasing"``:
    every block has length >= 1 and the remaining ``n_c - n_blocks`` steps are shared in
    proportion to the block index (0, 1, ..., n_blocks - 1), by largest remainder, so the near
    future keeps single-step moves and the far future is coarse.
    """
    for name, v in (("n_c", n_c), ("n_blocks", n_blocks)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
    if n_blocks > n_c:
        raise ValueError(f"n_blocks must be <= n_c = {n_c}, got {n_blocks}")
    if shape not in BLOCK_SHAPES:
        raise ValueError(f"shape must be one of {BLOCK_SHAPES}, got {shape!r}")
    extra = n_c - n_blocks
    if shape == "uniform":
        q, rem = divmod(n_c, n_blocks)
        return tuple([q] * (n_blocks - rem) + [q + 1] * rem)
    weights = np.arange(n_blocks, dtype=float)
    if weights.sum() == 0:                       # a single block
        return (n_c,)
    share = extra * weights / weights.sum()
    base = np.floor(share).astype(int)
    left = extra - int(base.sum())
    order = np.argsort(-(share - base), kind="stable")
    base[order[:left]] += 1
    return tuple(int(v) + 1 for v in base)


def blocking_matrix(blocks: Sequence[int], size: int = N_U) -> np.ndarray:
    """0/1 expansion E with c_hat = E v (Section VI move blocking) of the block lengths (l_1, ..., l_{n_b}).

    ``E = E_0 kron I_size``, (size * sum(blocks), size * n_b), with ``E_0[i, j] = 1`` iff step i
    lies in block j; ``size`` is that of one move (4 wheel torques).
    """
    blocks = _check_blocks(blocks, None)
    step_block = np.repeat(np.arange(len(blocks)), blocks)
    E0 = np.zeros((step_block.size, len(blocks)))
    E0[np.arange(step_block.size), step_block] = 1.0
    return np.kron(E0, np.eye(size))


@dataclass(frozen=True, eq=False)
class BlockedDesign:
    """A dual-mode MPC design with a move-blocked perturbation sequence (Section VI)."""

    base: ControllerDesign  # the full-horizon design (its MAS, cost and feedforward are reused unchanged)
    blocks: tuple[int, ...]  # block lengths, summing to n_c
    E: np.ndarray  # (4 n_c, 4 n_b) expansion c_hat = E v (:func:`blocking_matrix`)
    T: np.ndarray  # (n_w, n_w') expansion of the whole decision vector, w = T w' with w' = [v; c_inf; s]
    # base with the QP data replaced: H' = T' H T, F_w' = F_w T, slices w_c_hat (now of v, 4 n_b entries), w_c_inf, w_s
    # and dof = n_w'.  Everything else (K, P, L_r, F_x, F_r, t, MAS) is the base design's; reduced.settings.n_c is still
    # the full horizon
    reduced: ControllerDesign

    @property
    def n_blocks(self) -> int:
        """Number of blocks n_b."""
        return len(self.blocks)

    @property
    def dof(self) -> int:
        """QP degrees of freedom n_w' = 4 n_b + 4 + n_s."""
        return self.reduced.n_w

    def expand(self, w_reduced: Any) -> np.ndarray:
        """Full decision vector w = T w' (n_w,) of the base QP from ``w_reduced`` (n_w',)."""
        w_reduced = np.asarray(w_reduced, dtype=float)
        if w_reduced.shape != (self.T.shape[1],):
            raise ValueError(f"w_reduced must have shape ({self.T.shape[1]},), got {w_reduced.shape}")
        return self.T @ w_reduced

    def block_means(self, c_hat: Any) -> np.ndarray:
        """Least-squares v (4 n_b,) for a full sequence ``c_hat`` (4 n_c,): v = (E'E)^-1 E' c_hat, the block means."""
        c_hat = np.asarray(c_hat, dtype=float)
        counts = np.repeat(np.asarray(self.blocks, dtype=float), N_U)
        return (self.E.T @ c_hat) / counts


def blocked_design(design: ControllerDesign, blocks: Sequence[int]) -> BlockedDesign:
    """Move-block the perturbations of a design: c_hat = E v (Sections III-H, VI).

    The QP (36) is transformed exactly (module docstring): H' = T' H T, F_w' = F_w T with
    T = blkdiag(E, I); F_x, F_r, t, the MAS (38) and the control law (32) are unchanged.
    ``blocks``: lengths >= 1 summing to ``design.n_c`` (``(1,) * n_c`` is no blocking), else a
    ValueError, as for a transformed Hessian that is not positive definite (which a valid design
    cannot give: E has full column rank).
    """
    if not isinstance(design, ControllerDesign):
        raise ValueError(f"design must be a ControllerDesign, got {type(design).__name__}")
    n_c = design.n_c
    blocks = _check_blocks(blocks, n_c)
    E = blocking_matrix(blocks)
    n_c4, n_b4 = N_U * n_c, E.shape[1]
    n_rest = design.n_w - n_c4
    T = np.zeros((design.n_w, n_b4 + n_rest))
    T[:n_c4, :n_b4] = E
    T[n_c4:, n_b4:] = np.eye(n_rest)
    H = T.T @ design.H @ T
    H = 0.5 * (H + H.T)
    if np.linalg.eigvalsh(H).min() <= 0:
        raise ValueError("blocked QP Hessian T' H T is not positive definite")
    F_w = design.F_w @ T
    n_cinf = design.w_c_inf.stop - design.w_c_inf.start
    w_c_hat = slice(0, n_b4)
    w_c_inf = slice(n_b4, n_b4 + n_cinf)
    w_s = slice(n_b4 + n_cinf, n_b4 + n_rest)
    for a in (E, T, H, F_w):
        a.flags.writeable = False
    reduced = dataclasses.replace(design, H=H, F_w=F_w, w_c_hat=w_c_hat, w_c_inf=w_c_inf, w_s=w_s, dof=int(H.shape[0]))
    return BlockedDesign(base=design, blocks=blocks, E=E, T=T, reduced=reduced)


class BlockedMPC(DualModeMPC):
    """Dual-mode MPC solving the move-blocked QP (Section VI).

    The per-step work of :class:`cmdlib.controller.DualModeMPC` (right-hand side, QP solve
    with :mod:`cmdlib.qp`, control law (32), torque check) runs unchanged on the reduced
    design; only the safe action and the reported perturbation sequence are mapped between
    v and c_hat = E v.  ``backend`` and ``solver_options`` are those of :class:`DualModeMPC`;
    ``design`` is ``blocked.reduced`` (what :func:`cmdlib.closedloop.simulate` reads).
    """

    def __init__(self, blocked: BlockedDesign, *, backend: str = "daqp",
                 solver_options: dict[str, Any] | None = None) -> None:
        if not isinstance(blocked, BlockedDesign):
            raise ValueError(f"blocked must be a BlockedDesign, got {type(blocked).__name__}")
        self.blocked = blocked
        super().__init__(blocked.reduced, backend=backend, solver_options=solver_options)

    def _expand_c_hat(self, v: np.ndarray) -> np.ndarray:
        """Full correction E v (4 n_c,) from the block values v."""
        return self.blocked.E @ v

    def _reduce_c_hat(self, c_hat: np.ndarray) -> np.ndarray:
        """Block means: the safe action's shifted plan is generally not block-constant."""
        return self.blocked.block_means(c_hat)

    def step(self, x: Any, r_preview: Any) -> StepResult:
        """:meth:`DualModeMPC.step` of the blocked QP; ``c_hat`` of the result is the full sequence E v (4 n_c,)."""
        res = super().step(x, r_preview)
        c_hat = self.blocked.E @ res.c_hat
        c_hat.flags.writeable = False
        return dataclasses.replace(res, c_hat=c_hat)


def make_controller(design: ControllerDesign | BlockedDesign, *, backend: str = "daqp") -> DualModeMPC:
    """The online controller for a design: :class:`BlockedMPC` or :class:`DualModeMPC`."""
    if isinstance(design, BlockedDesign):
        return BlockedMPC(design, backend=backend)
    return DualModeMPC(design, backend=backend)
