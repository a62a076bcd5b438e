r"""Stored working sets for a QP without a previous one: a table built at design time, looked up by nearest point.

The active-set backend warm-starts each QP (36) from the previous step's working set.  The
first step of a run, and the first QP after steps inside the MAS, have none: DAQP then starts
from the empty set.  A :class:`StartTable` stores the optimal working sets at sampled points
:math:`z = (x, \underline r)` and hands such a step the working set of the stored point nearest
its own (``DualModeMPC(..., start_table=)``).  The hint changes where the method starts, not
the solution (a poor hint costs iterations, never correctness).

Distance: :math:`b = t - F_x x - F_r \underline r` depends on the pose and the preview only
through the tracking errors, so the table works on the relative point (the current pose
subtracted from the pose states and every preview block), scaled coordinate by coordinate by
the table's spread (floored at :data:`SCALE_FLOOR`).

Coverage radius: far from every stored point a hint can be worse than the empty set, so
:func:`start_table` measures the hint on the table itself (each point solved from its nearest
other point's working set and from the empty set, grouped by that distance into
:data:`RADIUS_BINS` bins) and sets :attr:`StartTable.radius` to the last bin, counting from the
nearest, in which the hint lowered both the mean and the largest iteration count.  The
measured effect is in the timing chapter; :func:`cmdlib.analysis.start_tables.campaign_start_table`
builds the campaign's table.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cmdlib.controller.design import ControllerDesign
from cmdlib.controller.online import DualModeMPC

__all__ = ["SCALE_FLOOR", "RADIUS_BINS", "coverage_radius", "StartTable", "relative_point", "pose_positions",
           "qp_fingerprint", "FINGERPRINT_RTOL", "start_table"]

#: Floor of the per-coordinate scale of a table (units of z): coordinates the table never varies.
SCALE_FLOOR = 1e-3
#: Bins of equal count of the nearest-neighbour distances behind :attr:`StartTable.radius`.
RADIUS_BINS = 10
#: Relative (and absolute) tolerance of the design check :meth:`StartTable.check`.
FINGERPRINT_RTOL = 1e-9


def relative_point(z: np.ndarray, pose: np.ndarray, n_state: int) -> np.ndarray:
    """``z = [x; r_1; ...; r_{n_r+1}]`` with the current pose subtracted (see the module docstring).

    ``z`` is the point of :meth:`cmdlib.controller.DualModeMPC.parameter`, ``pose`` the positions
    of the tracked pose states in its first ``n_state`` entries (:func:`pose_positions`).  In the
    new array the pose states are 0 and each preview block is the error to be tracked.
    """
    q = np.array(z, dtype=float)
    current = q[pose].copy()
    q[pose] = 0.0
    q[n_state:].reshape(-1, pose.size)[:] -= current
    return q


def pose_positions(design: ControllerDesign) -> np.ndarray:
    """Positions in the design's state vector of the tracked pose states (preview column order)."""
    lay = design.layout.model
    states = list(lay.state_indices)
    return np.array([states.index(i) for i in lay.reference_state_indices], dtype=int)


@dataclass(frozen=True, eq=False)
class StartTable:
    """Optimal working sets at stored points, for a QP without a previous one (module docstring)."""

    points: np.ndarray  # (T, n_z) stored relative points (:func:`relative_point`) divided by scale
    scale: np.ndarray  # (n_z,) per-coordinate scale of the distance
    active: np.ndarray  # (T, m) the optimal working set (rows with a positive multiplier) of the QP at each point
    # (n_y,) positions in the state part of z of the tracked pose states (:func:`pose_positions`)
    pose_states: np.ndarray
    n_state: int  # length of the state part of z
    # coverage radius (module docstring): farther than this from every stored point, no hint
    radius: float = float("inf")
    source: str = ""  # where the points came from
    # :func:`qp_fingerprint` of the design the working sets belong to (checked by :meth:`check`)
    fingerprint: np.ndarray | None = None

    def __post_init__(self):
        T = self.points.shape[0]
        if self.points.ndim != 2 or T == 0:
            raise ValueError(f"points must be a non-empty (T, n_z) array, got shape {self.points.shape}")
        if self.scale.shape != (self.points.shape[1],) or not np.all(self.scale > 0):
            raise ValueError(f"scale must be a positive ({self.points.shape[1]},) array")
        if self.active.ndim != 2 or self.active.shape[0] != T or self.active.dtype != np.bool_:
            raise ValueError(f"active must be a bool ({T}, m) array, got {self.active.dtype} {self.active.shape}")
        # the scan runs in float32 (half the memory read); a near tie may pick the other point,
        # whose exact distance is then reported
        object.__setattr__(self, "_p32", np.ascontiguousarray(self.points, dtype=np.float32))
        object.__setattr__(self, "_sq32", np.einsum("ij,ij->i", self.points, self.points).astype(np.float32))

    @property
    def n_points(self) -> int:
        """Number of stored points T."""
        return int(self.points.shape[0])

    @property
    def m(self) -> int:
        """Rows of the QP."""
        return int(self.active.shape[1])

    def nearest(self, z: np.ndarray) -> tuple[int, float]:
        """Index of the stored point nearest ``z`` (the controller's absolute point) and its distance."""
        if np.shape(z) != (self.points.shape[1],):
            raise ValueError(f"z must have shape ({self.points.shape[1]},), got {np.shape(z)}")
        q = relative_point(z, self.pose_states, self.n_state)
        q /= self.scale
        i = int(np.argmin(self._sq32 - 2.0 * (self._p32 @ q.astype(np.float32))))
        diff = self.points[i] - q
        return i, math.sqrt(float(diff @ diff))

    def check(self, design: ControllerDesign) -> None:
        """Raise ValueError unless the table was built for ``design``'s QP (same rows, same data)."""
        if self.m != design.t.shape[0]:
            raise ValueError(f"start_table has {self.m} rows, the design's QP has {design.t.shape[0]}")
        if self.fingerprint is not None:
            mine = qp_fingerprint(design)
            if mine.shape != self.fingerprint.shape or not np.allclose(mine, self.fingerprint, rtol=FINGERPRINT_RTOL,
                                                                       atol=FINGERPRINT_RTOL):
                raise ValueError("start_table was built for another design (its QP data differ)")

    def working_set(self, z: np.ndarray) -> np.ndarray | None:
        """The stored working set nearest ``z``, (m,) bool; None beyond :attr:`radius`."""
        i, dist = self.nearest(z)
        return self.active[i] if dist <= self.radius else None


def qp_fingerprint(design: ControllerDesign) -> np.ndarray:
    """What a stored working set depends on, compactly: ``[t, F_w v, [F_x F_r] v_z, H v]`` for fixed v.

    The vectors ``v`` are drawn once from ``default_rng(0)``.  Compared with a relative tolerance
    (:data:`FINGERPRINT_RTOL`) rather than bit for bit: the same design computed on another
    machine or BLAS build may differ in its last bits (on one machine designs are the same bits,
    :mod:`cmdlib.blas`).
    """
    F_z = np.hstack([design.F_x, design.F_r])
    rng = np.random.default_rng(0)
    v, v_z = rng.standard_normal(design.F_w.shape[1]), rng.standard_normal(F_z.shape[1])
    return np.concatenate([np.asarray(design.t, dtype=float), design.F_w @ v, F_z @ v_z, design.H @ v])


def start_table(design: ControllerDesign, states: np.ndarray, previews: Sequence[np.ndarray], *,
                source: str = "") -> StartTable:
    """Solve the QP at every (state, preview) and store the optimal working sets.

    Points where the state is in the MAS for its preview (``w = 0`` is optimal, no QP is solved)
    are left out, since the first step needs no hint there, and so are points whose QP is
    infeasible (no working set to store; the controller applies its safe action there).

    ``states`` (T, n) are full model states (as :meth:`DualModeMPC.step` takes them), with one
    (n_r + 1, 3) preview each; ValueError if the counts differ or no point has a feasible QP to
    store.
    """
    states = np.asarray(states, dtype=float)
    if states.ndim != 2 or states.shape[0] != len(previews):
        raise ValueError(f"states must be a (T, n) array with one preview per row, got {states.shape} "
                         f"and {len(previews)} previews")
    mpc = DualModeMPC(design, backend="daqp")
    F_z = np.hstack([design.F_x, design.F_r])          # b = t - F_z z
    points, active, rhs, cold = [], [], [], []
    for x, r in zip(states, previews):
        mpc.reset()
        res = mpc.step(x, r)
        if res.in_mas or not res.success:
            continue
        points.append(mpc.parameter(x, r))
        active.append(mpc.solver.active_set())
        rhs.append(design.t - F_z @ points[-1])
        cold.append(res.iterations)
    if not points:
        raise ValueError("no point has a feasible QP to store (each is in the MAS or infeasible)")
    pose = pose_positions(design)
    n_state = design.layout.model.n_x
    Z = np.array([relative_point(z, pose, n_state) for z in points])
    scale = np.maximum(Z.std(axis=0), SCALE_FLOOR)
    Z /= scale
    active = np.array(active, dtype=bool)
    sq = np.einsum("ij,ij->i", Z, Z)
    d2 = sq[:, None] + sq[None, :] - 2.0 * (Z @ Z.T)
    np.fill_diagonal(d2, np.inf)
    neighbour = np.argmin(d2, axis=1)
    dist = np.sqrt(np.maximum(d2[np.arange(len(Z)), neighbour], 0.0))
    hinted = np.empty(len(Z), dtype=int)
    for i, j in enumerate(neighbour):
        mpc.solver.reset()
        hinted[i] = mpc.solver.solve(rhs[i], start=active[j]).iterations
    return StartTable(points=Z, scale=scale, active=active, pose_states=pose, n_state=n_state,
                      radius=coverage_radius(dist, np.asarray(cold), hinted), source=source,
                      fingerprint=qp_fingerprint(design))


def coverage_radius(distance: np.ndarray, cold: np.ndarray, hinted: np.ndarray, bins: int = RADIUS_BINS) -> float:
    """Radius within which the nearest neighbour's working set saves iterations (module docstring).

    ``distance`` (T,) from each stored point to its nearest other one; ``cold``, ``hinted`` (T,)
    the iterations of its QP from the empty set and from that neighbour's working set.  Returns
    the upper edge of the last helping bin of ``bins`` equal-count bins by distance, counted from
    the nearest (0 if the first does not help): a bin helps when both the mean and the maximum of
    ``hinted`` are below those of ``cold``.
    """
    order = np.argsort(distance, kind="stable")
    radius = 0.0
    for chunk in np.array_split(order, bins):
        if chunk.size == 0:
            continue
        if not (hinted[chunk].mean() < cold[chunk].mean() and hinted[chunk].max() < cold[chunk].max()):
            break
        radius = float(distance[chunk].max())
    return radius
