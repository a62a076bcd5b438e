r"""Beyond the paper: Section VI future work (move blocking, waypoints, offset-free tracking).

Move blocking (Sections III-H and VI)
-------------------------------------
The QP (36) of :mod:`cmdlib.controller` has the decision vector
:math:`w = [\hat{\underline c}; c_\infty; \underline s]` with :math:`4 n_c` perturbation
entries.  Move blocking holds the perturbation constant over blocks of consecutive steps:
with block lengths :math:`(l_1, \dots, l_{n_b})`, :math:`\sum_j l_j = n_c`,

.. math::  \hat{\underline c} = E v, \qquad E = E_0 \otimes I_4 \in \{0, 1\}^{4 n_c \times 4 n_b},

where row :math:`i` of :math:`E_0` has its single one in the column of the block that
contains step :math:`i`.  With :math:`T = \mathrm{blkdiag}(E, I)` acting on
:math:`w' = [v; c_\infty; \underline s]` the QP data transform exactly:
:math:`H' = T^T H T` (so the perturbation block is :math:`E^T S_c E`), :math:`F_w' = F_w T`
(the perturbation columns become :math:`F_w[:, c] E`, the others are unchanged), while
:math:`t, F_x, F_r` and the control law (32) stay as they are.  Because the first block
row of :math:`E` is the identity, :math:`\hat c_0 = v_0` and the law needs no change.

What is blocked is the correction :math:`\hat{\underline c}` in the feedforward coordinates
:math:`\underline c = \hat{\underline c} + L_r \underline r` of (30)-(34); the feedforward
:math:`L_r \underline r` keeps all :math:`n_c` steps.  So :math:`v = 0` is still the
unconstrained optimum of the full horizon, the controller reproduces the preview LQR law
of (32) exactly inside the MAS, and the limitation the paper names in III-H ("this method
does not allow the embedding of the reference previewing feedforward term into the
unconstrained control law") does not arise: only the constrained correction loses degrees
of freedom.  The MAS (38) is that of the full horizon, built and cached once by
:func:`cmdlib.controller.design_controller`.

The price is the one move blocking always pays: the shifted previous solution is in general
not block-constant, so recursive feasibility of the nominal loop is no longer guaranteed.
The safe action of :class:`BlockedMPC` (a failed solve) therefore applies the block means of
the shifted previous perturbations (the least-squares point of the blocked space), with
slacks set to make the softened rows hold; with the torque rows hard this may still clip
(the step is then flagged, as in :class:`cmdlib.controller.DualModeMPC`).

Sparse waypoints (Section VI)
-----------------------------
:func:`waypoint_reference` turns a few poses :math:`(x, y, \phi)` into a piecewise-constant
reference, each held for a dwell time; the MPC itself derives the time-optimal,
constraint-satisfying motion between them (no trajectory generation), because it is
feasible for any reference (III-D).  :func:`waypoint_arrivals` measures when each waypoint
was reached.

Offset-free tracking (Section V, Fig. 14)
-----------------------------------------
Section V attributes the x offset of Fig. 14 to roller friction and proposes integral action
"through an output disturbance observer".  Here the disturbance is modelled at the input,
:math:`x_{k+1} = A x_k + B (u_k + V d)`, with :math:`V` (4 x 3) an orthonormal basis of the
row space of :math:`B` (B has rank 3, so only 3 torque patterns act on the robot).  Because
:math:`B V d` lies in the range of :math:`B`, the offset-free steady state of reference r is
:math:`x = M_x r` (unchanged) with :math:`u = M_u r - V d`: the whole correction is a
constant input offset.  So the MPC of Section III is run unchanged on the *effective* input
:math:`\tilde u = u + V \hat d` and the applied torque is :math:`u = \tilde u - V \hat d`.

*Constraints.*  The design's torque limit is tightened by a margin,
:math:`|\tilde u| \le \bar\tau - \delta`, and the estimate is saturated to
:math:`\|V \hat d\|_\infty \le \delta`, so the applied torque satisfies
:math:`|u| \le \bar\tau` exactly, with no change to the QP or its MAS.

*Observer.*  The full state is measured, so the disturbance alone is estimated from the
one-step prediction error (a Luenberger observer whose error dynamics
:math:`e_{k+1} = (1 - \alpha) e_k` are placed by the gain :math:`\alpha`):

.. math::  \hat d_k = \hat d_{k-1} + \alpha (B V)^+ (x_k - A x_{k-1} - B u_{k-1} - B V \hat d_{k-1}),

with :math:`(A, B)` discretised at the loop period (10 ms on the prototype stand-in) and
:math:`u_{k-1}` the input actually applied over the last interval (a computation delay is
accounted for).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from cmdlib.controller import N_U, ControllerDesign, DualModeMPC, StepResult
from cmdlib.simulate import Reference, SimulationResult, simulate

__all__ = [
    "BLOCK_SHAPES",
    "make_blocks",
    "blocking_matrix",
    "BlockedDesign",
    "blocked_design",
    "BlockedMPC",
    "make_controller",
    "BlockingRow",
    "BlockingStudy",
    "replay_step_times",
    "blocking_study",
    "waypoint_reference",
    "waypoint_arrivals",
    "input_disturbance_basis",
    "InputDisturbancePlant",
    "DisturbanceObserver",
    "offset_free_design",
    "OffsetFreeMPC",
    "observer_gain",
    "run_offset_free_experiment",
]

#: Block-length patterns of :func:`make_blocks`.
BLOCK_SHAPES = ("uniform", "increasing")


# --------------------------------------------------------------------------- move blocking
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
    """Block lengths for move blocking (Section VI): ``n_blocks`` lengths summing to ``n_c``.

    Parameters
    ----------
    n_c : int
        Control horizon, >= 1.
    n_blocks : int
        Number of blocks, ``1 <= n_blocks <= n_c``.
    shape : {"increasing", "uniform"}
        "uniform": lengths differ by at most one (longer blocks last).  "increasing": every
        block has length >= 1 and the remaining ``n_c - n_blocks`` steps are shared in
        proportion to the block index (0, 1, ..., n_blocks - 1), by largest remainder, so
        the near future keeps single-step moves and the far future is coarse.

    Returns
    -------
    tuple of int
        Non-decreasing for "uniform"; sums to ``n_c``.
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
    """0/1 expansion E with c_hat = E v (Section VI move blocking).

    Parameters
    ----------
    blocks : sequence of int
        Block lengths (l_1, ..., l_{n_b}), each >= 1.
    size : int
        Size of one move (4 wheel torques).

    Returns
    -------
    E : (size * sum(blocks), size * n_b) ndarray
        ``E_0 kron I_size`` with ``E_0[i, j] = 1`` iff step i lies in block j.
    """
    blocks = _check_blocks(blocks, None)
    step_block = np.repeat(np.arange(len(blocks)), blocks)
    E0 = np.zeros((step_block.size, len(blocks)))
    E0[np.arange(step_block.size), step_block] = 1.0
    return np.kron(E0, np.eye(size))


@dataclass(frozen=True, eq=False)
class BlockedDesign:
    """A dual-mode MPC design with a move-blocked perturbation sequence (Section VI).

    Attributes
    ----------
    base : ControllerDesign
        The full-horizon design (its MAS, cost and feedforward are reused unchanged).
    blocks : tuple of int
        Block lengths, summing to ``n_c``.
    E : (4 n_c, 4 n_b) ndarray
        Expansion c_hat = E v (:func:`blocking_matrix`).
    T : (n_w, n_w') ndarray
        Expansion of the whole decision vector, w = T w' with w' = [v; c_inf; s].
    reduced : ControllerDesign
        ``base`` with the QP data replaced: H' = T' H T, F_w' = F_w T, slices ``w_c_hat``
        (now of v, 4 n_b entries), ``w_c_inf``, ``w_s`` and ``dof`` = n_w'.  Everything
        else (K, P, L_r, F_x, F_r, t, MAS) is the base design's; ``reduced.settings.n_c``
        is still the full horizon.
    """

    base: ControllerDesign
    blocks: tuple[int, ...]
    E: np.ndarray
    T: np.ndarray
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
        """Full decision vector w = T w' of the base QP.

        Parameters
        ----------
        w_reduced : (n_w',) array_like

        Returns
        -------
        w : (n_w,) ndarray
        """
        w_reduced = np.asarray(w_reduced, dtype=float)
        if w_reduced.shape != (self.T.shape[1],):
            raise ValueError(f"w_reduced must have shape ({self.T.shape[1]},), got {w_reduced.shape}")
        return self.T @ w_reduced

    def block_means(self, c_hat: Any) -> np.ndarray:
        """Least-squares v for a full sequence: v = (E'E)^-1 E' c_hat (the block means).

        Parameters
        ----------
        c_hat : (4 n_c,) array_like

        Returns
        -------
        v : (4 n_b,) ndarray
        """
        c_hat = np.asarray(c_hat, dtype=float)
        counts = np.repeat(np.asarray(self.blocks, dtype=float), N_U)
        return (self.E.T @ c_hat) / counts


def blocked_design(design: ControllerDesign, blocks: Sequence[int]) -> BlockedDesign:
    """Move-block the perturbations of a design: c_hat = E v (Sections III-H, VI).

    The QP (36) is transformed exactly (module docstring): H' = T' H T, F_w' = F_w T with
    T = blkdiag(E, I); F_x, F_r, t, the MAS (38) and the control law (32) are unchanged.

    Parameters
    ----------
    design : ControllerDesign
        Full-horizon design from :func:`cmdlib.controller.design_controller`.
    blocks : sequence of int
        Block lengths, each >= 1, summing to ``design.n_c``; ``(1,) * n_c`` is no blocking.

    Returns
    -------
    BlockedDesign

    Raises
    ------
    ValueError
        Blocks that do not sum to n_c, or a transformed Hessian that is not positive
        definite (cannot happen for a valid design: E has full column rank).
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
    reduced = dataclasses.replace(design, H=H, F_w=F_w, w_c_hat=w_c_hat, w_c_inf=w_c_inf, w_s=w_s,
                                  dof=int(H.shape[0]))
    return BlockedDesign(base=design, blocks=blocks, E=E, T=T, reduced=reduced)


class BlockedMPC(DualModeMPC):
    """Dual-mode MPC solving the move-blocked QP (Section VI).

    The per-step work of :class:`cmdlib.controller.DualModeMPC` (right-hand side, QP solve
    with :mod:`cmdlib.qp`, control law (32), torque check) runs unchanged on the reduced
    design; only the safe action and the reported perturbation sequence are mapped between
    v and c_hat = E v.

    Parameters
    ----------
    blocked : BlockedDesign
        From :func:`blocked_design`.
    backend : str
        QP backend of :func:`cmdlib.qp.make_qp_solver`.
    solver_options : dict, optional
        Backend settings.

    Attributes
    ----------
    design : ControllerDesign
        ``blocked.reduced`` (what :func:`cmdlib.simulate.simulate` reads).
    blocked : BlockedDesign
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
        """One step of the blocked controller; ``c_hat`` of the result is E v (4 n_c,).

        Parameters
        ----------
        x : (8,) array_like
            Measured state.
        r_preview : (n_r + 1, 3) or (3,) array_like
            Reference preview (18).

        Returns
        -------
        StepResult
            As :meth:`DualModeMPC.step`; ``c_hat`` is the expanded full sequence.
        """
        res = super().step(x, r_preview)
        c_hat = self.blocked.E @ res.c_hat
        c_hat.flags.writeable = False
        return dataclasses.replace(res, c_hat=c_hat)


def make_controller(design: ControllerDesign | BlockedDesign, *, backend: str = "daqp") -> DualModeMPC:
    """The online controller for a design: :class:`BlockedMPC` or :class:`DualModeMPC`.

    Parameters
    ----------
    design : ControllerDesign or BlockedDesign
    backend : str
        QP backend.

    Returns
    -------
    DualModeMPC
    """
    if isinstance(design, BlockedDesign):
        return BlockedMPC(design, backend=backend)
    return DualModeMPC(design, backend=backend)


@dataclass(frozen=True)
class BlockingRow:
    """Figures of one controller in :func:`blocking_study`.

    Attributes
    ----------
    label : str
    n_c, n_r, n_blocks : int
        Horizons and number of perturbation blocks (n_blocks = n_c without blocking).
    dof : int
        QP degrees of freedom.
    mas_rows : int
        Constraint rows of the QP.
    rms_position_error, max_position_error : float
        RMS and peak of |(x, y) - (r_x, r_y)| over the run, m.
    step_time_median_s, step_time_max_s : float
        Controller step time, s: minimum over ``repeats`` replays of the run's states and
        previews through a fresh controller (the first, cold-start step excluded from the
        max), so other processes on the machine inflate it less than the in-loop sample.
    max_abs_input : float
        Peak |tau|, N m.
    n_safe_actions : int
        Failed solves replaced by the safe action.
    """

    label: str
    n_c: int
    n_r: int
    n_blocks: int
    dof: int
    mas_rows: int
    rms_position_error: float
    max_position_error: float
    step_time_median_s: float
    step_time_max_s: float
    max_abs_input: float
    n_safe_actions: int


@dataclass(frozen=True, eq=False)
class BlockingStudy:
    """Result of :func:`blocking_study`: one row and one closed-loop run per controller.

    Attributes
    ----------
    rows : tuple of BlockingRow
    results : dict
        label -> :class:`cmdlib.simulate.SimulationResult`.
    """

    rows: tuple[BlockingRow, ...]
    results: dict

    def table(self) -> list[dict]:
        """Rows as dicts (for a pandas-free Markdown table).

        Returns
        -------
        list of dict
        """
        return [dataclasses.asdict(r) for r in self.rows]


def replay_step_times(design: ControllerDesign | BlockedDesign, result: SimulationResult, reference: Reference,
                      *, repeats: int = 3, backend: str = "daqp") -> np.ndarray:
    """Per-step controller time of a run, replayed ``repeats`` times (minimum per step).

    Parameters
    ----------
    design : ControllerDesign or BlockedDesign
        The design that produced ``result``.
    result : SimulationResult
        The run whose measured states are replayed.
    reference : Reference
        Its reference (the previews are rebuilt with ``reference.preview``).
    repeats : int
        Replays, >= 1.
    backend : str
        QP backend.

    Returns
    -------
    (N,) ndarray
        Step time per instant, s.
    """
    if isinstance(repeats, bool) or not isinstance(repeats, (int, np.integer)) or repeats < 1:
        raise ValueError(f"repeats must be an integer >= 1, got {repeats!r}")
    n_r = (design.base if isinstance(design, BlockedDesign) else design).n_r
    previews = [reference.preview(k, n_r) for k in range(result.n_samples)]
    best = np.full(result.n_samples, np.inf)
    for _ in range(repeats):
        ctrl = make_controller(design, backend=backend)
        times = np.array([ctrl.step(x, r).step_time_s for x, r in zip(result.x, previews)])
        best = np.minimum(best, times)
    return best


def blocking_study(designs: Mapping[str, ControllerDesign | BlockedDesign], *, scenario: str = "figure8",
                   plant: str = "nonlinear", backend: str = "daqp", repeats: int = 3) -> BlockingStudy:
    """Run a scenario with several (blocked or full) designs and tabulate them (Section VI).

    Parameters
    ----------
    designs : mapping label -> ControllerDesign or BlockedDesign
    scenario : str
        Name from :func:`cmdlib.scenarios.scenario_names` (default the figure-of-8 of
        Figs 10-11); its initial state, reference and duration are used.
    plant : {"nonlinear", "linear"}
        Plant of :func:`cmdlib.simulate.simulate`.
    backend : str
        QP backend.
    repeats : int
        Timing replays per controller (:func:`replay_step_times`).

    Returns
    -------
    BlockingStudy
    """
    from cmdlib.scenarios import get_scenario

    sc = get_scenario(scenario)
    rows, results = [], {}
    for label, design in designs.items():
        ctrl = make_controller(design, backend=backend)
        base = design.base if isinstance(design, BlockedDesign) else design
        ref = sc.make_reference(base.settings.Ts)
        res = simulate(ctrl, sc.initial_state(), ref, sc.duration, plant=plant, name=scenario)
        res = dataclasses.replace(res, step_time=replay_step_times(design, res, ref, repeats=repeats,
                                                                    backend=backend))
        err = np.hypot(res.x[:, 0] - res.ref[:, 0], res.x[:, 1] - res.ref[:, 1])
        rows.append(BlockingRow(
            label=str(label), n_c=base.n_c, n_r=base.n_r,
            n_blocks=design.n_blocks if isinstance(design, BlockedDesign) else base.n_c,
            dof=int(ctrl.design.n_w), mas_rows=int(base.t.shape[0]),
            rms_position_error=float(np.sqrt(np.mean(err**2))), max_position_error=float(err.max()),
            step_time_median_s=float(np.median(res.step_time)),
            step_time_max_s=float(np.max(res.step_time[1:])) if res.n_samples > 1 else float(res.step_time[0]),
            max_abs_input=float(np.abs(res.u).max()), n_safe_actions=int(np.sum(res.safe_action))))
        results[str(label)] = res
    return BlockingStudy(rows=tuple(rows), results=results)


# --------------------------------------------------------------------------- waypoints
def waypoint_reference(waypoints: Any, Ts: float, dwell: float | Sequence[float]) -> Reference:
    """Piecewise-constant reference through sparse waypoints (Section VI).

    Waypoint i is the reference for ``round(dwell_i / Ts)`` samples, then the next one
    takes over; the last one is held for ever (:class:`cmdlib.simulate.Reference` holds its
    last sample).  No trajectory between waypoints is generated: the MPC derives it.

    Parameters
    ----------
    waypoints : (n, 3) array_like
        Poses ``(x, y, phi)`` (m, m, rad), n >= 1.
    Ts : float
        Sample time of the reference (the controller's T_s), s.
    dwell : float or (n,) sequence of float
        Time each waypoint is held before the next becomes active, s (> 0, at least one
        sample).  The last waypoint's dwell sets where the sampled array ends.

    Returns
    -------
    Reference
        ``values`` of shape (sum_i round(dwell_i / Ts), 3), ``Ts = Ts``, name "waypoints".
    """
    W = np.asarray(waypoints, dtype=float)
    if W.ndim != 2 or W.shape[1] != 3 or W.shape[0] < 1:
        raise ValueError(f"waypoints must have shape (n, 3) with n >= 1, got {W.shape}")
    if not np.all(np.isfinite(W)):
        raise ValueError("waypoints must be finite")
    Ts = float(Ts)
    if not (np.isfinite(Ts) and Ts > 0):
        raise ValueError(f"Ts must be > 0, got {Ts!r}")
    d = np.broadcast_to(np.asarray(dwell, dtype=float), (W.shape[0],)) if np.ndim(dwell) == 0 \
        else np.asarray(dwell, dtype=float)
    if d.shape != (W.shape[0],):
        raise ValueError(f"dwell must be a number or have one entry per waypoint ({W.shape[0]}), got shape {d.shape}")
    counts = np.rint(d / Ts).astype(int) if np.all(np.isfinite(d)) else None
    if counts is None or np.any(counts < 1):
        raise ValueError(f"dwell must be finite and at least one sample (Ts = {Ts}), got {d.tolist()}")
    return Reference(np.repeat(W, counts, axis=0), Ts=Ts, name="waypoints")


def waypoint_arrivals(result: SimulationResult, waypoints: Any, *, tol: float = 0.05) -> tuple:
    """First time the robot is within ``tol`` of each waypoint after it became the reference.

    Parameters
    ----------
    result : SimulationResult
        A run with a :func:`waypoint_reference`.
    waypoints : (n, 3) array_like
        The waypoints of that reference.
    tol : float
        Position tolerance, m (heading is not tested).

    Returns
    -------
    tuple of (float or None)
        Arrival time (s) of each waypoint, ``None`` if it was never reached while it (or a
        later identical sample) was the reference.
    """
    W = np.asarray(waypoints, dtype=float)
    out = []
    for w in W:
        active = np.all(np.abs(result.ref - w) < 1e-12, axis=1)
        near = np.hypot(result.x[:, 0] - w[0], result.x[:, 1] - w[1]) <= tol
        hit = np.nonzero(active & near)[0]
        out.append(float(result.t[hit[0]]) if hit.size else None)
    return tuple(out)



# --------------------------------------------------------------------------- offset-free tracking
def input_disturbance_basis(B: Any, *, tol: float = 1e-9) -> np.ndarray:
    """Orthonormal basis V of the row space of B: the torque patterns that act (Section V).

    Parameters
    ----------
    B : (n, m) array_like
        Input matrix (continuous or discrete; the row space is the same for ZOH).
    tol : float
        Relative singular-value threshold.

    Returns
    -------
    V : (m, rank B) ndarray
        ``B = B V V'``; for the robot (4, 3).
    """
    B = np.asarray(B, dtype=float)
    _, sv, Vt = np.linalg.svd(B)
    rank = int(np.sum(sv > tol * sv[0]))
    return Vt[:rank].T.copy()


class InputDisturbancePlant:
    """Continuous linear plant with a constant input disturbance: x' = A x + B (u + d).

    Parameters
    ----------
    A, B : (8, 8), (8, 4) array_like
        Continuous model (12), e.g. from :func:`cmdlib.model.linearise`.
    d : (4,) array_like
        Constant torque disturbance, N m.

    Notes
    -----
    Has ``.rhs(t, x, u)``, so :func:`cmdlib.simulate.simulate` integrates it.
    """

    def __init__(self, A: Any, B: Any, d: Any) -> None:
        self.A = np.array(A, dtype=float)
        self.B = np.array(B, dtype=float)
        self.d = np.array(d, dtype=float)
        if self.d.shape != (self.B.shape[1],):
            raise ValueError(f"d must have shape ({self.B.shape[1]},), got {self.d.shape}")

    def rhs(self, t: float, x: Any, u: Any) -> np.ndarray:
        """x' = A x + B (u + d).

        Parameters
        ----------
        t : float
            Unused.
        x : (8,) array_like
        u : (4,) array_like

        Returns
        -------
        xdot : (8,) ndarray
        """
        return self.A @ np.asarray(x, dtype=float) + self.B @ (np.asarray(u, dtype=float) + self.d)


class DisturbanceObserver:
    """Input-disturbance estimator d_k from the one-step prediction error (module docstring).

    Parameters
    ----------
    A, B : (8, 8), (8, 4) array_like
        Discrete model at the loop period.
    V : (4, p) array_like
        Disturbance directions (:func:`input_disturbance_basis`).
    gain : float
        alpha in (0, 1]: the estimation error shrinks by (1 - alpha) per sample.

    Attributes
    ----------
    d : (p,) ndarray
        Current estimate.
    """

    def __init__(self, A: Any, B: Any, V: Any, gain: float) -> None:
        if isinstance(gain, bool) or not isinstance(gain, (int, float, np.floating)) or not 0 < gain <= 1:
            raise ValueError(f"gain must satisfy 0 < gain <= 1, got {gain!r}")
        self.A = np.array(A, dtype=float)
        self.B = np.array(B, dtype=float)
        self.V = np.array(V, dtype=float)
        self.gain = float(gain)
        self._BV = self.B @ self.V
        self._BV_pinv = np.linalg.pinv(self._BV)
        self.reset()

    def reset(self) -> None:
        """Zero estimate, no previous sample."""
        self.d = np.zeros(self.V.shape[1])
        self._x_prev: np.ndarray | None = None
        self._u_prev: np.ndarray | None = None

    def update(self, x: Any) -> np.ndarray:
        """Correct the estimate with the measured state x_k.

        Parameters
        ----------
        x : (8,) array_like
            Measured state.

        Returns
        -------
        d : (p,) ndarray
            Updated estimate (a copy).
        """
        x = np.asarray(x, dtype=float)
        if self._x_prev is not None and self._u_prev is not None:
            e = x - self.A @ self._x_prev - self.B @ self._u_prev - self._BV @ self.d
            self.d = self.d + self.gain * (self._BV_pinv @ e)
        self._x_prev = x.copy()
        return self.d.copy()

    def record_input(self, u: Any) -> None:
        """The input applied from the last measured instant to the next one.

        Parameters
        ----------
        u : (4,) array_like
        """
        self._u_prev = np.array(u, dtype=float)


def offset_free_design(settings: Any = None, *, margin: float = 0.01, params: Any = None) -> ControllerDesign:
    """Design for :class:`OffsetFreeMPC`: the torque limit tightened by ``margin``.

    Parameters
    ----------
    settings : ControllerSettings, optional
        Default :func:`cmdlib.controller.paper_settings`; ``limits.torque`` is the true limit.
    margin : float
        delta, N m, ``0 < margin < limits.torque``: the budget of the disturbance correction.
    params : RobotParams, optional
        Robot parameters (Table I).

    Returns
    -------
    ControllerDesign
        With ``settings.limits.torque = torque - margin`` (MAS cached as usual).
    """
    from cmdlib.controller import design_controller, paper_settings

    s = paper_settings() if settings is None else settings
    tau = s.limits.torque
    if not (isinstance(margin, (int, float, np.floating)) and 0 < margin < tau):
        raise ValueError(f"margin must satisfy 0 < margin < torque = {tau}, got {margin!r}")
    return design_controller(dataclasses.replace(s, limits=dataclasses.replace(s.limits, torque=tau - margin)),
                             params)


class OffsetFreeMPC:
    """Dual-mode MPC with an input-disturbance observer: offset-free tracking (Section V).

    Parameters
    ----------
    controller : DualModeMPC or BlockedMPC
        Built on :func:`offset_free_design` (torque limit tau - margin).
    A_obs, B_obs : (8, 8), (8, 4) array_like
        Discrete model at the loop period for the observer (the design's (A, B) when the
        loop runs at T_s).
    gain : float
        Observer gain alpha in (0, 1].
    margin : float
        delta, N m: |V d_hat|_inf is saturated to it, so |u| <= tau - delta + delta = tau.
    delay_samples : int
        Samples between computing and applying an input (the observer uses the applied one).

    Attributes
    ----------
    estimates : (N, 3) ndarray
        d_hat at each step since the last reset.
    saturated : (N,) ndarray of bool
        Steps where the estimate had to be saturated to the margin.
    """

    def __init__(self, controller: DualModeMPC, *, A_obs: Any, B_obs: Any, gain: float = 0.05,
                 margin: float = 0.01, delay_samples: int = 0) -> None:
        self.controller = controller
        self.V = input_disturbance_basis(B_obs)
        self.observer = DisturbanceObserver(A_obs, B_obs, self.V, gain)
        if not (isinstance(margin, (int, float, np.floating)) and margin > 0):
            raise ValueError(f"margin must be > 0, got {margin!r}")
        self.margin = float(margin)
        if isinstance(delay_samples, bool) or not isinstance(delay_samples, (int, np.integer)) or delay_samples < 0:
            raise ValueError(f"delay_samples must be an integer >= 0, got {delay_samples!r}")
        self.delay_samples = int(delay_samples)
        self.reset()

    @property
    def design(self) -> ControllerDesign:
        """The wrapped controller's design (its torque limit is tau - margin)."""
        return self.controller.design

    @property
    def backend(self) -> str | None:
        """QP backend of the wrapped controller."""
        return getattr(self.controller, "backend", None)

    def reset(self) -> None:
        """Reset controller and observer."""
        self.controller.reset()
        self.observer.reset()
        self._computed: list[np.ndarray] = []
        self._estimates: list[np.ndarray] = []
        self._saturated: list[bool] = []

    @property
    def estimates(self) -> np.ndarray:
        """(N, 3) ndarray: disturbance estimates since the last reset."""
        return np.array(self._estimates).reshape(-1, self.V.shape[1])

    @property
    def saturated(self) -> np.ndarray:
        """(N,) ndarray of bool: the estimate was saturated to the margin."""
        return np.array(self._saturated, dtype=bool)

    def step(self, x: Any, r_preview: Any) -> StepResult:
        """Estimate d, run the MPC on the effective input, apply u = u_tilde - V d_hat.

        Parameters
        ----------
        x : (8,) array_like
            Measured state.
        r_preview : (n_r + 1, 3) or (3,) array_like
            Reference preview (18).

        Returns
        -------
        StepResult
            The wrapped step with ``u`` replaced by the applied torque.
        """
        d = self.observer.update(x)
        corr = self.V @ d
        peak = float(np.abs(corr).max()) if corr.size else 0.0
        sat = peak > self.margin
        if sat:
            corr *= self.margin / peak
        res = self.controller.step(x, r_preview)
        u = np.asarray(res.u, dtype=float) - corr
        self._computed.append(u.copy())
        k = len(self._computed) - 1 - self.delay_samples
        self.observer.record_input(self._computed[k] if k >= 0 else np.zeros_like(u))
        self._estimates.append(d)
        self._saturated.append(sat)
        return dataclasses.replace(res, u=u)


def observer_gain(time_constant: float, period: float) -> float:
    """Observer gain alpha = 1 - exp(-period / time_constant) of an error time constant.

    Parameters
    ----------
    time_constant : float
        Time constant of the estimation error, s (> 0).
    period : float
        Loop period, s (> 0).

    Returns
    -------
    float
        alpha in (0, 1).
    """
    for name, v in (("time_constant", time_constant), ("period", period)):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be > 0, got {v!r}")
    return float(-np.expm1(-period / time_constant))


def run_offset_free_experiment(scenario: str, settings: Any = None, *, time_constant: float = 2.0,
                               margin: float = 0.02,
                               duration: float | None = None, offset_free: bool = True,
                               backend: str = "daqp") -> tuple[SimulationResult, Any]:
    """A scenario on the experiment-like plant of :mod:`cmdlib.experiment`, with or without observer.

    The plant, measurement noise, delay and 10 ms update follow ``settings`` as in
    :func:`cmdlib.experiment.run_experiment`; both variants use the same tightened design
    (:func:`offset_free_design`), so the observer is the only difference.

    Parameters
    ----------
    scenario : str
        Scenario name ("step-x" is Fig. 14).
    settings : ExperimentSettings, optional
        Default :func:`cmdlib.experiment.prototype_settings`.
    time_constant : float
        Observer error time constant, s (:func:`observer_gain` at the loop period).
    margin : float
        Torque margin delta, N m (:func:`offset_free_design`).
    duration : float, optional
        Run length, s (default the scenario's).
    offset_free : bool
        Wrap the MPC in :class:`OffsetFreeMPC` (else the plain MPC on the tightened design).
    backend : str
        QP backend.

    Returns
    -------
    result : SimulationResult
        ``u`` is the applied torque (true limit ``settings``' tau, not the tightened one).
    controller : OffsetFreeMPC or DualModeMPC
        The controller run (its ``estimates`` for the observer).
    """
    from cmdlib import model
    from cmdlib.experiment import ExperimentController, ExperimentPlant, prototype_settings
    from cmdlib.scenarios import get_scenario, scenario_settings

    es = prototype_settings() if settings is None else settings
    sc = get_scenario(scenario)
    cs = scenario_settings(scenario)
    design = offset_free_design(cs, margin=margin)
    loop_Ts = cs.Ts if es.update_period is None else es.update_period
    inner = DualModeMPC(design, backend=backend)
    if offset_free:
        A_obs, B_obs = model.discretise(*model.linearise(), loop_Ts)
        ctrl = OffsetFreeMPC(inner, A_obs=A_obs, B_obs=B_obs, gain=observer_gain(time_constant, loop_Ts),
                             margin=margin,
                             delay_samples=es.delay_samples)
    else:
        ctrl = inner
    params = es.plant_params()
    wrapped = ExperimentController(ctrl, noise=es.noise, delay_samples=es.delay_samples)
    result = simulate(wrapped, sc.initial_state(), sc.make_reference(cs.Ts),
                      sc.duration if duration is None else float(duration),
                      plant=ExperimentPlant(params, es.friction), params=params, Ts=loop_Ts,
                      reference_Ts=cs.Ts, name=scenario)
    return result, ctrl
