r"""Feasibility analysis of Sections III-D, III-G and III-H: where the controller's QP is solvable.

The dual-mode MPC of :mod:`cmdlib.controller` solves, at every sample, the QP (36)

.. math:: \min_w w^T H w \quad \text{s.t.} \quad F_w w \le t - F_x x - F_r \underline r,
          \qquad w = [\hat{\underline c}; c_\infty; \underline s].

Its feasible set in the space of the state and the free decision variables is the
polyhedron :math:`\{(x, w) : F_x x + F_w w \le t - F_r \underline r\}`; the projection onto
:math:`x` is the maximal controlled admissible set (MCAS, Section III-D): the states from
which some perturbation sequence drives the state into the MAS within :math:`n_c` steps
without violating the constraints. Everything here is computed from the controller's *own*
QP data ``F_w, F_x, F_r, t`` of :class:`cmdlib.controller.ControllerDesign` (nothing is
re-derived), so a point is in a section exactly when that QP is feasible there.

Slack handling (``slack=``)
---------------------------
``"free"`` (the default, Figs 5-6)
    The slack variables are free: no bounds and no cost, as in the author's LP
    (``REFERENCE_SETTINGS.md``). Every slack column of ``F_w`` enters its rows with
    coefficient -1 only, so a large enough slack satisfies all of them: those rows (the
    softened output rows, over the horizon and in the terminal set) are eliminated exactly,
    and only the hard input rows over the horizon and the terminal set bound the section.
    This is exactly the set on which the controller's QP is feasible, since the controller's
    slacks are unbounded too (:mod:`cmdlib.controller`, departure 8).
``"zero"``
    Slacks fixed at zero: hard output constraints (the set a controller with
    ``slack="none"`` can start from).

Methods
-------
- :func:`mcas_section`: the exact 2-D cross-section polygon through any two states with the
  others fixed, by support-function LPs in adaptively refined directions
  (:func:`cmdlib.sets.section_polygon`, HiGHS), to a stated tolerance. The paper's grid method
  (a v_y grid and two LPs per point, about 2,000 LPs per curve) is :func:`grid_section` and
  serves as the check.
- :func:`implied_limit`: the implied-constraint LP (39), the largest (and smallest) feasible
  value of one state with all others fixed.
- :func:`max_step_translation`: the largest reference step that keeps the QP feasible (LP over
  the step size), without c_inf (paper: about 0.1 m at n_c = 10) and with it (unbounded);
  :func:`max_step_translation_qp` bisects the same quantity with the QP itself.
- :func:`expected_set_covered`: whether the QP is feasible over the whole expected violation
  set (|v_y| <= 3 m/s, |theta_p| <= 0.4 rad, Section III-H); by convexity the four corners
  decide, one LP each. :func:`smallest_covering_n_c` bisects n_c for it.
- Sweeps (:class:`SectionSpec`, :func:`compute_section`, :func:`section_sweep`): sections over
  n_c, the Q weights and R, cached on disk by :func:`cmdlib.sweep.run_sweep`.
- Fig 4 (:func:`ni_comparison`): regulation from v_y = 2 x its limit for n_i in {1, 2, 3},
  through :func:`cmdlib.simulate.simulate`, with the time each run takes to re-establish
  constraint satisfaction (:func:`constraint_recovery_time`).
- Plots of Figs 4-6 (:func:`plot_sections`, :func:`plot_ni_comparison`) and an ipywidgets
  explorer (:func:`section_explorer`).
- :func:`rebuild_cache` recomputes every cached result the Section III-D/G/H notebook uses.

Sign convention
---------------
In :mod:`cmdlib.model` a positive ``theta_p`` moves the centre of mass towards ``-b_y``, so a
robot moving with ``v_y > 0`` leans *back* with ``theta_p > 0``. The paper's "large v_y and
theta_p of the same sign" (leaning into the motion) is therefore ``v_y theta_p < 0`` here:
the sections are the paper's mirrored in theta_p. The expected violation box is symmetric,
so coverage is unaffected.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cmdlib.model import STATE_NAMES

__all__ = [
    "SLACK_MODES",
    "FIGURES",
    "FIGURE_N_C",
    "SWEEPS",
    "EXPECTED_VIOLATION",
    "PAPER_CLAIMS",
    "STEP_AXES",
    "FeasibilityPolyhedron",
    "feasibility_polyhedron",
    "QPFeasibility",
    "MCASSection",
    "mcas_section",
    "grid_section",
    "grid_agreement",
    "ImpliedLimit",
    "implied_limit",
    "StepTranslationLimit",
    "max_step_translation",
    "max_step_translation_qp",
    "max_step_in_mas",
    "expected_set_covered",
    "figure_settings",
    "smallest_covering_n_c",
    "SectionSpec",
    "SectionResult",
    "compute_section",
    "section_sweep",
    "figure_section_specs",
    "sweep_specs",
    "parameter_sweeps",
    "sweep_table",
    "markdown_table",
    "step_translation_table",
    "implied_limit_table",
    "covering_table",
    "ni_table",
    "claims_table",
    "section_report",
    "parse_through",
    "run_section_cli",
    "NiRunSpec",
    "NiRun",
    "simulate_ni_run",
    "ni_comparison",
    "constraint_recovery_time",
    "plot_sections",
    "plot_ni_comparison",
    "section_explorer",
    "rebuild_cache",
    "code_version",
]

#: Slack handling of every analysis here (module docstring).
SLACK_MODES = ("free", "zero")
#: Figures whose settings :func:`figure_settings` knows.
FIGURES = ("fig5", "fig6")
#: Control horizons of Figs 5-6.
FIGURE_N_C = (1, 2, 4, 8, 16)
#: The sweeps of the Section III-D/G/H notebook (parameters of :func:`sweep_specs`).
SWEEPS = ("n_c", "Q_y", "Q_theta_p", "Q_theta_p_dot", "R")
#: Expected violation set of Section III-H: |v_y| <= 3 m/s, |theta_p| <= 0.4 rad.
EXPECTED_VIOLATION = {"v_y": 3.0, "theta_p": 0.4}
#: The paper's claims that this module measures (Sections III-D and III-H).
PAPER_CLAIMS = {
    "step_translation_without_c_inf_m": 0.1,
    "fig5_smallest_covering_n_c": 8,
    "fig6": "a small n_c covers the whole expected violation set",
}
#: Reference components a step translation can move along, and their index in r.
STEP_AXES = {"x": 0, "y": 1, "phi": 2}
#: Cache namespaces of the results this module stores.
_NS_SECTION = "feasibility-section"
_NS_NI = "feasibility-ni"
_NS_COVER = "feasibility-cover"
_NS_COVER_PROBE = "feasibility-cover-probe"
#: Default half-width of the clipping box of a section, in units of the section scale.
_DEFAULT_BOX = 50.0
#: Absolute tolerance (units of t) of a constraint row that no longer depends on any variable.
_ZERO_ROW_TOL = 1e-9

_N_X = len(STATE_NAMES)


def _state_index(name: str, what: str = "state") -> int:
    if name not in STATE_NAMES:
        raise ValueError(f"{what} must be one of {STATE_NAMES}, got {name!r}")
    return STATE_NAMES.index(name)


def _check_slack(slack: str) -> str:
    if slack not in SLACK_MODES:
        raise ValueError(f"slack must be one of {SLACK_MODES}, got {slack!r}")
    return slack


def _through_pairs(through: Any) -> tuple[tuple[str, float], ...]:
    """Normalise a fixed-state specification to sorted ``(name, value)`` pairs."""
    if through is None:
        return ()
    items = through.items() if isinstance(through, Mapping) else through
    out = {}
    for pair in items:
        try:
            name, value = pair
        except (TypeError, ValueError):
            raise ValueError(f"through must be a mapping or (name, value) pairs, got {through!r}") from None
        _state_index(name, "through state")
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"through[{name!r}] must be finite, got {value!r}")
        if name in out:
            raise ValueError(f"through names state {name!r} twice")
        out[name] = value
    return tuple(sorted(out.items(), key=lambda kv: STATE_NAMES.index(kv[0])))


def _state_vector(through: Any) -> np.ndarray:
    x = np.zeros(_N_X)
    for name, value in _through_pairs(through):
        x[STATE_NAMES.index(name)] = value
    return x


def _preview_vector(design, reference: Any) -> np.ndarray:
    """Preview vector r_k (18) of the design from None (origin), (3,) or (n_r + 1, 3)."""
    n_blocks = design.layout.n_r + 1
    if reference is None:
        return np.zeros(3 * n_blocks)
    r = np.asarray(reference, dtype=float)
    if r.shape == (3,):
        r = np.tile(r, n_blocks)
    elif r.shape == (n_blocks, 3):
        r = r.reshape(-1)
    else:
        raise ValueError(f"reference must have shape (3,) or ({n_blocks}, 3), got {r.shape}")
    if not np.all(np.isfinite(r)):
        raise ValueError("reference must be finite")
    return r


def _default_scale(name: str) -> float:
    if name in EXPECTED_VIOLATION:
        return EXPECTED_VIOLATION[name]
    return 1.0


# --------------------------------------------------------------------------------------
# The feasibility polyhedron of the QP
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class FeasibilityPolyhedron:
    """The QP's feasible set ``{z : A z <= b}`` in some free states and the decision variables.

    ``z = [p; a; w]``: ``p`` the free states (in :attr:`free_states` order), ``a`` the step
    size along :attr:`reference_direction` (only if one was given), ``w`` the kept decision
    variables (``c_hat``, ``c_inf`` and, only if not eliminated, slacks). All other states and
    the reference are fixed and folded into ``b``.

    Attributes
    ----------
    A : (m, n_z) ndarray
    b : (m,) ndarray
    free_states : tuple of str
    n_free : int
        Number of leading columns of ``A`` that are not QP decision variables
        (``len(free_states)``, plus one with a reference direction).
    slack : str
        ``"free"`` or ``"zero"`` (module docstring).
    n_rows_qp : int
        Rows of the controller's QP (``F_w``).
    n_rows_eliminated : int
        Rows removed with free slacks (softened rows) or because they no longer depend on
        any variable (and hold).
    empty : bool
        True if a row that depends on no variable fails: the set is empty.
    """

    A: np.ndarray
    b: np.ndarray
    free_states: tuple
    n_free: int
    slack: str
    n_rows_qp: int
    n_rows_eliminated: int
    empty: bool


def feasibility_polyhedron(design, free_states: Sequence[str] = (), *, through: Any = None,
                           reference: Any = None, slack: str = "free",
                           reference_direction: Any = None) -> FeasibilityPolyhedron:
    """The controller's QP constraints (36)-(38) as a polyhedron in the free states and ``w``.

    ``F_x x + F_w w <= t - F_r r`` with the states not in ``free_states`` fixed at ``through``
    (zero by default) and the preview fixed at ``reference`` (origin by default), optionally
    plus a free step size ``a`` with ``r = reference + a * reference_direction``.

    Parameters
    ----------
    design : ControllerDesign
        From :func:`cmdlib.controller.design_controller`.
    free_states : sequence of str
        States left free (names of :data:`cmdlib.model.STATE_NAMES`).
    through : mapping or (name, value) pairs, optional
        Values of the fixed states (others zero). Entries for free states are ignored.
    reference : (3,) or (n_r + 1, 3) array_like, optional
        Preview vector (18); a (3,) vector is a constant preview.
    slack : {"free", "zero"}
        Slack handling (module docstring).
    reference_direction : (3,) or (n_r + 1, 3) array_like, optional
        Direction of a free step size in preview space.

    Returns
    -------
    FeasibilityPolyhedron

    Raises
    ------
    ValueError
        Unknown state names, bad shapes, or (``slack="free"``) a slack column entering some
        row with a positive coefficient (it could then not be eliminated).
    """
    _check_slack(slack)
    free = tuple(free_states)
    idx = [_state_index(n, "free state") for n in free]
    if len(set(idx)) != len(idx):
        raise ValueError(f"free_states must be distinct, got {free!r}")
    x = _state_vector(through)
    x[idx] = 0.0
    r = _preview_vector(design, reference)
    F_w = np.asarray(design.F_w)
    F_x = np.asarray(design.F_x)
    F_r = np.asarray(design.F_r)
    t = np.asarray(design.t)
    m = t.shape[0]
    ws = design.w_s
    F_s = F_w[:, ws]
    if slack == "free" and F_s.size:
        if np.any(F_s > 0):
            raise ValueError("slack='free': a slack column enters a row with a positive coefficient, "
                             "so the slacks cannot be eliminated")
        keep = ~np.any(F_s < 0, axis=1)
    else:
        keep = np.ones(m, dtype=bool)
    cols = [F_x[:, idx]]
    if reference_direction is not None:
        d = _preview_vector(design, reference_direction)
        cols.append((F_r @ d)[:, None])
    cols.append(F_w[:, :ws.start])
    A = np.hstack(cols)[keep]
    b = (t - F_x @ x - F_r @ r)[keep]
    zero = ~np.any(A != 0.0, axis=1)
    empty = bool(np.any(b[zero] < -_ZERO_ROW_TOL))
    A, b = A[~zero], b[~zero]
    return FeasibilityPolyhedron(
        A=A, b=b, free_states=free, n_free=len(idx) + (reference_direction is not None), slack=slack,
        n_rows_qp=m, n_rows_eliminated=int(m - A.shape[0]), empty=empty)


class QPFeasibility:
    """The controller's own QP (36) at given states, through :func:`cmdlib.qp.make_qp_solver`.

    With ``slack="free"`` this is the controller's QP unchanged (``H``, ``F_w``); with
    ``slack="zero"`` the slack columns are removed (slacks fixed at zero).

    Parameters
    ----------
    design : ControllerDesign
    slack : {"free", "zero"}
    backend : str
        QP backend of :func:`cmdlib.qp.make_qp_solver`; a cold backend by default, so one
        answer never depends on the previous one.
    """

    def __init__(self, design, *, slack: str = "free", backend: str = "daqp-cold") -> None:
        from cmdlib.qp import make_qp_solver

        self.design = design
        self.slack = _check_slack(slack)
        n = design.n_w if slack == "free" else design.w_s.start
        self._solver = make_qp_solver(np.asarray(design.H)[:n, :n], np.asarray(design.F_w)[:, :n],
                                      backend=backend)

    def solve(self, x: Any, reference: Any = None):
        """Solve the QP at state ``x`` and preview ``reference``.

        Parameters
        ----------
        x : (8,) array_like
        reference : (3,) or (n_r + 1, 3) array_like, optional
            Origin by default.

        Returns
        -------
        cmdlib.qp.QPSolution
        """
        d = self.design
        x = np.asarray(x, dtype=float)
        if x.shape != (_N_X,):
            raise ValueError(f"x must have shape ({_N_X},), got {x.shape}")
        r = _preview_vector(d, reference)
        return self._solver.solve(np.asarray(d.t) - np.asarray(d.F_x) @ x - np.asarray(d.F_r) @ r)

    def feasible(self, x: Any, reference: Any = None) -> bool:
        """Whether the QP at ``x`` has a solution (status ``"optimal"``).

        Raises
        ------
        RuntimeError
            If the solver returns neither ``"optimal"`` nor ``"infeasible"`` (no silent answer).
        """
        sol = self.solve(x, reference)
        if sol.status == "optimal":
            return True
        if sol.status == "infeasible":
            return False
        raise RuntimeError(f"QP solve at x = {np.asarray(x).tolist()} ended with status {sol.status!r} "
                           f"({sol.raw_status})")


# --------------------------------------------------------------------------------------
# Sections
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class MCASSection:
    """An exact 2-D cross-section of the MCAS (:func:`mcas_section`).

    Attributes
    ----------
    vertices : (k, 2) ndarray
        Polygon vertices, counter-clockwise, in the units of the two states (``k = 0`` if
        the section is empty). Every vertex is an exact support point (an inner polygon).
    axes : tuple of str
        The two states.
    through : tuple of (str, float)
        Values of the fixed states (others zero).
    slack : str
    area : float
        Area in the units of ``axes[0]`` times ``axes[1]``.
    n_lps : int
        LPs solved.
    tol : float
        Tolerance reached: every edge lies within ``tol`` of the true boundary, measured in
        the scaled coordinates ``p / scale``.
    scale : (2,) tuple of float
        Scale of each coordinate used by the tolerance (the expected violation half-widths
        for v_y and theta_p).
    converged, empty, bounded : bool
        From :class:`cmdlib.sets.Section`; an unbounded section was clipped to ``box``.
    max_gap : float
        Largest observed gap between an edge and the support value (scaled units).
    time_s : float
        Wall-clock time of the polygon computation.
    """

    vertices: np.ndarray
    axes: tuple
    through: tuple
    slack: str
    area: float
    n_lps: int
    tol: float
    scale: tuple
    converged: bool
    empty: bool
    bounded: bool
    max_gap: float
    time_s: float

    def report(self) -> dict:
        """JSON-able dict of everything but the vertices.

        Returns
        -------
        dict
        """
        return {
            "axes": list(self.axes), "through": dict(self.through), "slack": self.slack,
            "area": self.area, "n_vertices": int(self.vertices.shape[0]), "n_lps": self.n_lps,
            "tol": self.tol, "scale": list(self.scale), "converged": self.converged, "empty": self.empty,
            "bounded": self.bounded, "max_gap": self.max_gap, "time_s": self.time_s,
        }


def _scaled_polyhedron(design, axes, through, reference, slack, scale):
    if len(axes) != 2:
        raise ValueError(f"axes must name two states, got {axes!r}")
    poly = feasibility_polyhedron(design, axes, through=through, reference=reference, slack=slack)
    scale = np.array([_default_scale(a) for a in axes] if scale is None else scale, dtype=float)
    if scale.shape != (2,) or not np.all(np.isfinite(scale)) or np.any(scale <= 0):
        raise ValueError(f"scale must be two numbers > 0, got {scale!r}")
    A = poly.A.copy()
    A[:, :2] *= scale
    return poly, A, scale


def mcas_section(design, axes: Sequence[str] = ("v_y", "theta_p"), *, through: Any = None,
                 reference: Any = None, slack: str = "free", tol: float = 1e-4,
                 scale: Sequence[float] | None = None, box: float = _DEFAULT_BOX,
                 max_lps: int = 2000) -> MCASSection:
    """Exact 2-D cross-section of the MCAS through two states (Figs 5-6).

    The states in ``axes`` vary, all others are fixed at ``through`` (zero by default), the
    preview at ``reference``; the section is the projection of the QP's feasible polyhedron
    (:func:`feasibility_polyhedron`) onto the two states, computed by support-function LPs in
    adaptively refined directions (:func:`cmdlib.sets.section_polygon`) in the scaled
    coordinates ``p / scale``, so ``tol`` is relative to the expected violation set.

    Parameters
    ----------
    design : ControllerDesign
    axes : (2,) sequence of str
        The two states, e.g. ``("v_y", "theta_p")`` as in Figs 5-6.
    through : mapping or (name, value) pairs, optional
        Fixed state values, e.g. ``{"theta_p_dot": 4.0}`` for the hatched sections.
    reference : array_like, optional
        Preview (origin by default).
    slack : {"free", "zero"}
    tol : float
        Refinement tolerance in scaled units (default 1e-4, i.e. 0.3 mm/s in v_y and
        4e-5 rad in theta_p).
    scale : (2,) sequence of float, optional
        Coordinate scales (default: 3 m/s for v_y, 0.4 rad for theta_p, 1 otherwise).
    box : float
        Half-width (scaled units) of the box that clips an unbounded section.
    max_lps : int
        LP budget of the refinement.

    Returns
    -------
    MCASSection
    """
    from cmdlib import sets

    t0 = time.perf_counter()
    axes = tuple(axes)
    poly, A, scale = _scaled_polyhedron(design, axes, through, reference, slack, scale)
    through_pairs = tuple((n, v) for n, v in _through_pairs(through) if n not in axes)
    if poly.empty:
        return MCASSection(np.zeros((0, 2)), axes, through_pairs, slack, 0.0, 0, float(tol),
                           tuple(scale), True, True, True, 0.0, time.perf_counter() - t0)
    sec = sets.section_polygon(A, poly.b, tol=tol, box=((-box, box), (-box, box)), max_lps=max_lps)
    V = np.asarray(sec.vertices, dtype=float).reshape(-1, 2) * scale
    return MCASSection(
        vertices=V, axes=axes, through=through_pairs, slack=slack,
        area=float(sec.area) * float(scale[0] * scale[1]), n_lps=int(sec.n_lps), tol=float(sec.tol),
        scale=tuple(float(s) for s in scale), converged=bool(sec.converged), empty=bool(sec.empty),
        bounded=bool(sec.bounded), max_gap=float(sec.max_gap), time_s=time.perf_counter() - t0)


def grid_section(design, p1_values: Any, axes: Sequence[str] = ("v_y", "theta_p"), *,
                 through: Any = None, reference: Any = None, slack: str = "free"):
    """The paper's grid method: min and max of ``axes[1]`` at each fixed ``axes[0]`` value.

    Two LPs per grid point (:func:`cmdlib.sets.grid_section`), the way the author computed
    Figs 5-6 (v_y from -5 to 5 m/s in steps of 0.01); used to check :func:`mcas_section`.

    Parameters
    ----------
    design : ControllerDesign
    p1_values : (N,) array_like
        Grid of the first state.
    axes, through, reference, slack
        As in :func:`mcas_section`.

    Returns
    -------
    cmdlib.sets.GridSection
        ``p1``, ``lo``, ``hi`` in the units of the states; ``feasible`` per grid point.
    """
    from cmdlib import sets

    poly = feasibility_polyhedron(design, tuple(axes), through=through, reference=reference, slack=slack)
    p1 = np.asarray(p1_values, dtype=float)
    if poly.empty:
        nan = np.full(p1.shape, np.nan)
        return sets.GridSection(p1=p1, lo=nan, hi=nan.copy(), feasible=np.zeros(p1.shape, bool), n_lps=0)
    return sets.grid_section(poly.A, poly.b, p1)


def grid_agreement(section: MCASSection, grid) -> dict:
    """Compare an exact section with the paper's grid method at the grid points.

    Every grid end point ``(p1, lo)``, ``(p1, hi)`` lies on the true boundary; the polygon is
    an inner approximation within ``section.tol``, so each end point must lie outside the
    polygon or on it, by at most ``tol`` (distances in the scaled coordinates).

    Parameters
    ----------
    section : MCASSection
    grid : cmdlib.sets.GridSection
        From :func:`grid_section` on the same design, axes and fixed states.

    Returns
    -------
    dict
        ``n_grid`` (feasible grid points), ``grid_lps``, ``polygon_lps``, ``max_outside`` and
        ``min_outside`` (largest and smallest signed distance of a grid end point from the
        polygon, positive outside), ``within_tol`` (all in ``[-1e-7, tol + 1e-7]``) and
        ``range_mismatches`` (grid points whose feasibility disagrees with the polygon's
        p1-range by more than the tolerance).
    """
    V = np.asarray(section.vertices, dtype=float)
    scale = np.asarray(section.scale, dtype=float)
    W = V / scale
    E = np.roll(W, -1, axis=0) - W
    keep = np.linalg.norm(E, axis=1) > 0
    N = np.column_stack([E[keep, 1], -E[keep, 0]])
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    M = (W + 0.5 * E)[keep]
    ok = np.asarray(grid.feasible, dtype=bool)
    p1 = np.asarray(grid.p1, dtype=float)
    pts = np.vstack([np.column_stack([p1[ok], np.asarray(grid.lo)[ok]]),
                     np.column_stack([p1[ok], np.asarray(grid.hi)[ok]])]) / scale
    dist = (pts @ N.T - np.einsum("ij,ij->i", N, M)).max(axis=1) if pts.size else np.zeros(0)
    margin = 3 * section.tol * scale[0]
    lo1, hi1 = (V[:, 0].min(), V[:, 0].max()) if V.size else (np.inf, -np.inf)
    inside = (p1 >= lo1 + margin) & (p1 <= hi1 - margin)
    outside = (p1 < lo1 - margin) | (p1 > hi1 + margin)
    mismatches = int(np.sum(inside & ~ok) + np.sum(outside & ok))
    return {
        "n_grid": int(ok.sum()), "grid_lps": int(grid.n_lps), "polygon_lps": int(section.n_lps),
        "max_outside": float(dist.max()) if dist.size else 0.0,
        "min_outside": float(dist.min()) if dist.size else 0.0,
        "within_tol": bool(dist.size == 0 or (dist.min() >= -1e-7 and dist.max() <= section.tol + 1e-7)),
        "range_mismatches": mismatches,
    }


# --------------------------------------------------------------------------------------
# Implied constraints (39) and step translations (III-D)
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ImpliedLimit:
    """Result of the implied-constraint LP (39) for one state.

    Attributes
    ----------
    state : str
    lower, upper : float
        Smallest and largest feasible value with the other states fixed (``-inf``/``+inf`` if
        unbounded; NaN never: an empty set raises).
    status_lower, status_upper : str
        LP statuses (``"optimal"`` or ``"unbounded"``).
    slack : str
    through : tuple of (str, float)
    """

    state: str
    lower: float
    upper: float
    status_lower: str
    status_upper: str
    slack: str
    through: tuple


def implied_limit(design, state: str, *, through: Any = None, reference: Any = None,
                  slack: str = "free") -> ImpliedLimit:
    """Implied constraint (39): the feasible range of one state with all others fixed.

    ``max / min x_i  s.t.  F [x_i; c_hat; c_inf] <= t`` with the other states at ``through``
    (zero by default): e.g. the maximum static lean for ``state="theta_p"``, the largest
    ``v_x`` or ``phi_dot`` for which the QP stays feasible.

    Parameters
    ----------
    design : ControllerDesign
    state : str
    through, reference, slack
        As in :func:`mcas_section`.

    Returns
    -------
    ImpliedLimit

    Raises
    ------
    RuntimeError
        If the set is empty (even ``x_i`` free cannot make the QP feasible) or an LP fails.
    """
    from cmdlib import sets

    poly = feasibility_polyhedron(design, (state,), through=through, reference=reference, slack=slack)
    if poly.empty:
        raise RuntimeError(f"implied_limit({state!r}): the QP is infeasible for every value of {state}")
    values, statuses = [], []
    for sign in (-1.0, 1.0):
        c = np.zeros(poly.A.shape[1])
        c[0] = sign
        res = sets.maximise_linear(c, poly.A, poly.b)
        if res.status == "infeasible":
            raise RuntimeError(f"implied_limit({state!r}): the QP is infeasible for every value of {state}")
        if res.status not in ("optimal", "unbounded"):
            raise RuntimeError(f"implied_limit({state!r}): LP failed with status {res.status!r}")
        values.append(sign * res.value)
        statuses.append(res.status)
    through_pairs = tuple((n, v) for n, v in _through_pairs(through) if n != state)
    return ImpliedLimit(state=state, lower=float(values[0]), upper=float(values[1]),
                        status_lower=statuses[0], status_upper=statuses[1], slack=slack,
                        through=through_pairs)


@dataclass(frozen=True)
class StepTranslationLimit:
    """Largest feasible reference step (Section III-D).

    Attributes
    ----------
    axis : str
        Stepped reference component ("x", "y" or "phi").
    preview : bool
        True: the step has just entered the last block of the preview window (the robot at
        rest sees it ``n_r`` samples ahead); False: the whole window holds the new value.
    value : float
        Largest step size (m or rad) for which the QP is feasible at the initial state;
        ``inf`` if every step is feasible.
    unbounded : bool
        ``value`` is infinite (with c_inf: "feasibility for all references").
    status : str
        LP status.
    use_c_inf : bool
        Whether the design has c_inf.
    slack : str
    n_c : int
    """

    axis: str
    preview: bool
    value: float
    unbounded: bool
    status: str
    use_c_inf: bool
    slack: str
    n_c: int


def _step_direction(design, axis: str, preview: bool) -> np.ndarray:
    if axis not in STEP_AXES:
        raise ValueError(f"axis must be one of {tuple(STEP_AXES)}, got {axis!r}")
    n_blocks = design.layout.n_r + 1
    d = np.zeros((n_blocks, 3))
    if preview:
        d[-1, STEP_AXES[axis]] = 1.0
    else:
        d[:, STEP_AXES[axis]] = 1.0
    return d


def max_step_translation(design, axis: str = "y", *, preview: bool = True, x: Any = None,
                         slack: str = "free") -> StepTranslationLimit:
    """Largest reference step from rest that keeps the QP feasible: one LP over the step size.

    With the state ``x`` (rest at the origin by default) and the preview
    ``r = a * d`` (``d`` from ``axis`` and ``preview``, see :class:`StepTranslationLimit`),
    maximise ``a`` subject to the QP constraints (38) with some ``w``. The constraints are
    linear in ``(a, w)``, so this is exact. Once the step is in the window, the shifted
    solution stays feasible (dual-mode recursive feasibility, nominal model), so this
    first instant decides. Without c_inf the paper finds about 0.1 m at n_c = 10; with c_inf
    the LP is unbounded (every reference is feasible).

    Parameters
    ----------
    design : ControllerDesign
    axis : {"x", "y", "phi"}
    preview : bool
    x : (8,) array_like, optional
        Initial state (default zero).
    slack : {"free", "zero"}

    Returns
    -------
    StepTranslationLimit

    Raises
    ------
    RuntimeError
        If the QP is infeasible at ``x`` for every step size or the LP fails.
    """
    from cmdlib import sets

    x0 = np.zeros(_N_X) if x is None else np.asarray(x, dtype=float)
    if x0.shape != (_N_X,):
        raise ValueError(f"x must have shape ({_N_X},), got {x0.shape}")
    through = tuple(zip(STATE_NAMES, x0))
    poly = feasibility_polyhedron(design, (), through=through, slack=slack,
                                  reference_direction=_step_direction(design, axis, preview))
    if poly.empty:
        raise RuntimeError("max_step_translation: the QP is infeasible at x for every step")
    c = np.zeros(poly.A.shape[1])
    c[0] = 1.0
    res = sets.maximise_linear(c, poly.A, poly.b)
    if res.status not in ("optimal", "unbounded"):
        raise RuntimeError(f"max_step_translation: LP ended with status {res.status!r}")
    return StepTranslationLimit(axis=axis, preview=bool(preview), value=float(res.value),
                                unbounded=res.status == "unbounded", status=res.status,
                                use_c_inf=bool(design.layout.use_c_inf), slack=slack, n_c=design.n_c)


def max_step_in_mas(design, axis: str = "y", *, preview: bool = True) -> float:
    """Largest reference step from rest that the unconstrained law takes without leaving the MAS.

    The step for which ``w = 0`` (no perturbation, no slack) is still feasible, i.e. the state
    at rest stays in the MAS of the new preview: a ratio test on ``F_r d a <= t``. Below it the
    controller is the unconstrained law (32) and needs no QP; it is the smallest of the step
    limits (compare :func:`max_step_translation`).

    Parameters
    ----------
    design : ControllerDesign
    axis : {"x", "y", "phi"}
    preview : bool
        See :class:`StepTranslationLimit`.

    Returns
    -------
    float
        Step size (m or rad); ``inf`` if no MAS row bounds it.
    """
    g = np.asarray(design.F_r) @ _step_direction(design, axis, preview).reshape(-1)
    t = np.asarray(design.t)
    pos = g > 1e-12 * max(1.0, float(np.abs(g).max()))
    return float(np.min(t[pos] / g[pos])) if np.any(pos) else math.inf


def max_step_translation_qp(design, axis: str = "y", *, preview: bool = True, slack: str = "free",
                            upper: float = 10.0, tol: float = 1e-6, backend: str = "daqp-cold") -> float:
    """Largest feasible reference step from rest by bisection with the controller's QP.

    The independent check of :func:`max_step_translation`: feasibility is decided by solving
    the QP (36) (:class:`QPFeasibility`), not by an LP, and the step is bisected in
    ``[0, upper]`` (feasibility is convex in the step, so the feasible steps are an interval).

    Parameters
    ----------
    design : ControllerDesign
    axis, preview, slack
        As in :func:`max_step_translation`.
    upper : float
        Upper end of the search; returned if that step is still feasible.
    tol : float
        Width of the final bracket.
    backend : str
        QP backend.

    Returns
    -------
    float
        The lower end of the final bracket (a feasible step), or ``upper``.

    Raises
    ------
    RuntimeError
        If the zero step is infeasible (the state at rest is outside the MCAS).
    """
    qp = QPFeasibility(design, slack=slack, backend=backend)
    d = _step_direction(design, axis, preview)
    x0 = np.zeros(_N_X)
    if not qp.feasible(x0, np.zeros_like(d)):
        raise RuntimeError("max_step_translation_qp: the QP is infeasible at rest without a step")
    if qp.feasible(x0, upper * d):
        return float(upper)
    lo, hi = 0.0, float(upper)
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if qp.feasible(x0, mid * d):
            lo = mid
        else:
            hi = mid
    return lo


def expected_set_covered(design, *, through: Any = None, slack: str = "free",
                         half_widths: Mapping[str, float] | None = None) -> bool:
    """Whether the QP is feasible over the whole expected violation set (Section III-H).

    The set ``|v_y| <= 3``, ``|theta_p| <= 0.4`` (other states at ``through``) is a box and the
    feasible set is convex, so the box is covered iff its four corners are feasible: four
    feasibility LPs, exact (no polygon tolerance).

    Parameters
    ----------
    design : ControllerDesign
    through : mapping, optional
        Fixed values of the other states.
    slack : {"free", "zero"}
    half_widths : mapping, optional
        Box half-widths per state (default :data:`EXPECTED_VIOLATION`).

    Returns
    -------
    bool
    """
    from cmdlib import sets

    widths = dict(EXPECTED_VIOLATION if half_widths is None else half_widths)
    base = dict(_through_pairs(through))
    names = list(widths)
    for signs in np.array(np.meshgrid(*[[-1.0, 1.0]] * len(names))).T.reshape(-1, len(names)):
        point = dict(base)
        point.update({n: s * widths[n] for n, s in zip(names, signs)})
        poly = feasibility_polyhedron(design, (), through=point, slack=slack)
        if poly.empty:
            return False
        res = sets.maximise_linear(np.zeros(poly.A.shape[1]), poly.A, poly.b)
        if res.status == "infeasible":
            return False
        if res.status not in ("optimal", "unbounded"):
            raise RuntimeError(f"expected_set_covered: LP ended with status {res.status!r}")
    return True


def figure_settings(figure: str, n_c: int):
    """Controller settings of Fig 5 or Fig 6 at horizon ``n_c`` (``REFERENCE_SETTINGS.md``).

    Parameters
    ----------
    figure : {"fig5", "fig6"}
    n_c : int

    Returns
    -------
    ControllerSettings
        :func:`cmdlib.controller.fig5_settings` / :func:`cmdlib.controller.fig6_settings`.
    """
    from cmdlib import controller

    if figure == "fig5":
        return controller.fig5_settings(n_c)
    if figure == "fig6":
        return controller.fig6_settings(n_c)
    raise ValueError(f"figure must be one of {FIGURES}, got {figure!r}")


def _covers_cached(settings, through: Any, slack: str, design=None) -> bool:
    """:func:`expected_set_covered` for ``settings``, cached on disk (one probe of the bisection)."""
    from cmdlib.cache import cached

    thr = _through_pairs(through)

    def compute() -> bool:
        from cmdlib.controller import design_controller

        d = design_controller(settings) if design is None else design
        return bool(expected_set_covered(d, through=thr, slack=slack))

    return bool(cached(_NS_COVER_PROBE, {"settings": settings, "through": thr, "slack": slack}, compute,
                       version=code_version()))


def smallest_covering_n_c(figure: str = "fig5", *, through: Any = None, slack: str = "free",
                          n_c_max: int = 24, settings_for=None) -> int | None:
    """Smallest n_c whose MCAS covers the expected violation set (paper, Fig 5: 8).

    Coverage (:func:`expected_set_covered`) is first probed at the figure horizons
    1, 2, 4, 8, 16 (usually cached already by the figure sweep) and ``n_c_max`` to bracket the
    answer, then bisected inside the bracket, assuming coverage is monotone in n_c (the MCAS
    grows with n_c: a longer horizon can repeat c_inf; checked by the tests and the n_c sweep).
    Each probe is cached on disk.

    Parameters
    ----------
    figure : {"fig5", "fig6"}
        Settings family (ignored when ``settings_for`` is given).
    through : mapping, optional
        Fixed values of the other states.
    slack : {"free", "zero"}
    n_c_max : int
        Largest horizon tried (default 24, the notebook's, so the cached probes are shared).
    settings_for : callable, optional
        ``settings_for(n_c) -> ControllerSettings`` (default :func:`figure_settings`).

    Returns
    -------
    int or None
        None if even ``n_c_max`` does not cover the set.
    """
    make = (lambda n: figure_settings(figure, n)) if settings_for is None else settings_for
    thr = _through_pairs(through)
    if isinstance(n_c_max, bool) or int(n_c_max) != n_c_max or n_c_max < 1:
        raise ValueError(f"n_c_max must be an integer >= 1, got {n_c_max!r}")

    def covered(n: int) -> bool:
        return _covers_cached(make(n), thr, slack)

    lo, hi = 0, None  # lo: largest horizon known not to cover (0: none); hi: smallest known to cover
    for n in [k for k in FIGURE_N_C if k < n_c_max] + [int(n_c_max)]:
        if covered(n):
            hi = n
            break
        lo = n
    if hi is None:
        return None
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if covered(mid):
            hi = mid
        else:
            lo = mid
    return hi


# --------------------------------------------------------------------------------------
# Sweeps
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SectionSpec:
    """Everything one cached section computation depends on.

    Parameters
    ----------
    settings : ControllerSettings
    axes : (2,) tuple of str
    through : mapping or tuple of (str, float)
        Fixed state values; stored as sorted pairs.
    slack : {"free", "zero"}
    tol : float
        Polygon tolerance (scaled units, see :func:`mcas_section`).
    """

    settings: Any
    axes: tuple = ("v_y", "theta_p")
    through: Any = ()
    slack: str = "free"
    tol: float = 1e-4

    def __post_init__(self) -> None:
        from cmdlib.controller import ControllerSettings

        if not isinstance(self.settings, ControllerSettings):
            raise ValueError(f"settings must be a ControllerSettings, got {type(self.settings).__name__}")
        axes = tuple(self.axes)
        if len(axes) != 2 or axes[0] == axes[1]:
            raise ValueError(f"axes must be two distinct state names, got {self.axes!r}")
        for a in axes:
            _state_index(a, "axes")
        object.__setattr__(self, "axes", axes)
        thr = tuple((n, v) for n, v in _through_pairs(self.through))
        for n, _ in thr:
            if n in axes:
                raise ValueError(f"through fixes {n!r}, which is a section axis")
        object.__setattr__(self, "through", thr)
        _check_slack(self.slack)
        tol = float(self.tol)
        if not (math.isfinite(tol) and tol > 0):
            raise ValueError(f"tol must be > 0, got {self.tol!r}")
        object.__setattr__(self, "tol", tol)


@dataclass(frozen=True, eq=False)
class SectionResult:
    """A section with the design statistics of the sweep tables (:func:`compute_section`).

    Attributes
    ----------
    spec : SectionSpec
    section : MCASSection
    coverage : float
        Fraction of the expected violation box (|v_y| <= 3, |theta_p| <= 0.4) inside the
        polygon (NaN unless the axes are v_y and theta_p).
    covers : bool or None
        The whole box is feasible (:func:`expected_set_covered`, exact); None unless the axes
        are v_y and theta_p.
    mas_rows, mas_output_rows : int
        Rows of the MAS constraint set F (total, softened output rows).
    n_s, dof : int
        Slack variables and QP degrees of freedom of the design.
    mas_build_time_s : float
        Wall-clock time the MAS computation took when it was built (from the MAS result,
        also when it was read from the cache).
    design_time_s : float
        Time of :func:`cmdlib.controller.design_controller` in this computation (the MAS
        may have come from the cache).
    """

    spec: SectionSpec
    section: MCASSection
    coverage: float
    covers: bool | None
    mas_rows: int
    mas_output_rows: int
    n_s: int
    dof: int
    mas_build_time_s: float
    design_time_s: float

    def row(self) -> dict:
        """One row of a sweep table.

        Returns
        -------
        dict
        """
        s = self.spec.settings
        through = ", ".join(f"{n} = {v:g}" for n, v in self.spec.through) or "origin"
        row = {"n_c": s.n_c}
        row.update({f"Q_{name}": q for name, q in zip(STATE_NAMES, s.Q)})
        return row | {
            "R": s.R[0][0], "through": through,
            "n_vertices": int(self.section.vertices.shape[0]),
            "area": self.section.area, "coverage": self.coverage, "covers": self.covers,
            "mas_rows": self.mas_rows, "mas_output_rows": self.mas_output_rows, "n_s": self.n_s,
            "dof": self.dof, "mas_build_time_s": self.mas_build_time_s, "n_lps": self.section.n_lps,
            "section_time_s": self.section.time_s,
        }


def _box_coverage(vertices: np.ndarray, half_widths: tuple[float, float]) -> float:
    """Fraction of the box ``|p_i| <= half_widths[i]`` inside a convex polygon."""
    from cmdlib import sets

    V = np.asarray(vertices, dtype=float)
    if V.shape[0] < 3:
        return 0.0
    a, b = half_widths
    clipped = _clip_convex_polygon(V, np.array([[1, 0], [-1, 0], [0, 1], [0, -1]], float),
                                   np.array([a, a, b, b], float))
    if clipped.shape[0] < 3:
        return 0.0
    return float(sets.polygon_area(clipped)) / (4.0 * a * b)


def _clip_convex_polygon(V: np.ndarray, N: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman: the polygon ``V`` intersected with the half-planes ``N p <= c``."""
    P = [np.asarray(v, float) for v in V]
    for n, ci in zip(N, c):
        if not P:
            break
        out = []
        for k in range(len(P)):
            p, q = P[k], P[(k + 1) % len(P)]
            fp, fq = n @ p - ci, n @ q - ci
            if fp <= 0:
                out.append(p)
            if fp * fq < 0:
                out.append(p + (fp / (fp - fq)) * (q - p))
        P = out
    return np.array(P).reshape(-1, 2)


def compute_section(spec: SectionSpec) -> SectionResult:
    """Design the controller of ``spec.settings`` and compute its section (a pure function).

    The unit of work of the sweeps (:func:`section_sweep`); cached on disk by
    :func:`cmdlib.sweep.run_sweep`.

    Parameters
    ----------
    spec : SectionSpec

    Returns
    -------
    SectionResult
    """
    from cmdlib.controller import design_controller

    t0 = time.perf_counter()
    design = design_controller(spec.settings)
    t_design = time.perf_counter() - t0
    sec = mcas_section(design, spec.axes, through=spec.through, slack=spec.slack, tol=spec.tol)
    box_axes = spec.axes == ("v_y", "theta_p")
    coverage = _box_coverage(sec.vertices, (EXPECTED_VIOLATION["v_y"], EXPECTED_VIOLATION["theta_p"])) \
        if box_axes else math.nan
    covers = _covers_cached(spec.settings, spec.through, spec.slack, design) if box_axes else None
    summary = design.summary()
    return SectionResult(
        spec=spec, section=sec, coverage=coverage, covers=covers, mas_rows=int(summary["mas_rows"]),
        mas_output_rows=int(summary["mas_output_rows"]), n_s=int(design.n_s), dof=int(design.dof),
        mas_build_time_s=float(summary["mas_build_time_s"]), design_time_s=t_design)


def code_version() -> str:
    """Cache version of this module's results: the source of every module they depend on.

    Returns
    -------
    str
        :func:`cmdlib.cache.source_version` of feasibility, controller, sets, model, params,
        qp and simulate: editing any of them invalidates the cached sections and runs.
    """
    import sys

    from cmdlib import controller, model, params, qp, sets, simulate
    from cmdlib.cache import source_version

    return source_version(sys.modules[__name__], controller, sets, model, params, qp, simulate)


def section_sweep(specs: Sequence[SectionSpec], *, executor: Any = None, max_workers: int | None = None,
                  progress: bool = True, refresh: bool = False):
    """Compute (or load from the cache) the sections of many specs, in parallel.

    Parameters
    ----------
    specs : sequence of SectionSpec
    executor, max_workers, progress, refresh
        See :func:`cmdlib.sweep.run_sweep`.

    Returns
    -------
    cmdlib.sweep.SweepResult
        :class:`SectionResult` values in the order of ``specs``.
    """
    from cmdlib.sweep import run_sweep

    return run_sweep(compute_section, list(specs), executor=executor, max_workers=max_workers,
                     progress=progress, cache_namespace=_NS_SECTION, version=code_version(),
                     refresh=refresh, desc="MCAS sections")


def figure_section_specs(figure: str, n_c_values: Sequence[int] = FIGURE_N_C,
                         theta_p_dot: float = 4.0, *, slack: str = "free") -> list[SectionSpec]:
    """Specs of the sections of Fig 5 or Fig 6.

    Parameters
    ----------
    figure : {"fig5", "fig6"}
    n_c_values : sequence of int
        Control horizons (default 1, 2, 4, 8, 16).
    theta_p_dot : float
        Pitch rate of the hatched sections (4 rad/s).
    slack : {"free", "zero"}

    Returns
    -------
    list of SectionSpec
        For each n_c: the section through the origin, then through ``theta_p_dot``.
    """
    out = []
    for n in n_c_values:
        s = figure_settings(figure, n)
        out.append(SectionSpec(s, slack=slack))
        out.append(SectionSpec(s, through=(("theta_p_dot", float(theta_p_dot)),), slack=slack))
    return out


def sweep_specs(parameter: str, values: Sequence[Any] | None = None, *, base=None,
                slack: str = "free") -> list[SectionSpec]:
    """Section specs of one sweep of the project card: n_c, a Q weight or R.

    Parameters
    ----------
    parameter : str
        The swept setting: ``"n_c"`` (the horizon), ``"Q_<state>"`` (the weight of one state
        in Q, e.g. ``"Q_theta_p_dot"``, the Fig 5 -> Fig 6 change, or ``"Q_y"``), or ``"R"``
        (R = value * I_4).
    values : sequence, optional
        Values (defaults: n_c 1, 2, 4, 6, 8, 10, 12, 16; Q_theta_p_dot 0, 1e-3, 3e-3, 1e-2,
        3e-2, 1e-1; Q_theta_p 0, 0.01, 0.1, 1; Q_y 0.1, 0.3, 1, 3; R 0.05, 0.1, 0.2, 0.5, 1;
        required for the other Q weights).
    base : ControllerSettings, optional
        Settings the others are taken from (default: Fig 5 at n_c = 4 for the Q and R sweeps,
        Fig 5 for the n_c sweep).
    slack : {"free", "zero"}

    Returns
    -------
    list of SectionSpec
        Sections through the origin over (v_y, theta_p).
    """
    from cmdlib.controller import fig5_settings

    defaults = {
        "n_c": (1, 2, 4, 6, 8, 10, 12, 16),
        "Q_theta_p_dot": (0.0, 1e-3, 3e-3, 1e-2, 3e-2, 1e-1),
        "Q_theta_p": (0.0, 0.01, 0.1, 1.0),
        "Q_y": (0.1, 0.3, 1.0, 3.0),
        "R": (0.05, 0.1, 0.2, 0.5, 1.0),
    }
    valid = ("n_c", "R") + tuple(f"Q_{n}" for n in STATE_NAMES)
    if parameter not in valid:
        raise ValueError(f"parameter must be one of {valid}, got {parameter!r}")
    if values is None:
        if parameter not in defaults:
            raise ValueError(f"sweep over {parameter!r} needs values")
        values = defaults[parameter]
    values = tuple(values)
    base = fig5_settings(4) if base is None else base
    out = []
    for v in values:
        if parameter == "n_c":
            n = int(v)
            s = dataclasses.replace(base, n_c=n, n_r=None if base.n_r is None else n,
                                    n_i=tuple(min(k, n) for k in base.n_i))
        elif parameter == "R":
            s = dataclasses.replace(base, R=float(v))
        else:
            Q = list(base.Q)
            Q[STATE_NAMES.index(parameter[2:])] = float(v)
            s = dataclasses.replace(base, Q=tuple(Q))
        out.append(SectionSpec(s, slack=slack))
    return out


def parameter_sweeps(parameters: Sequence[str] = SWEEPS, *, executor: Any = None,
                     max_workers: int | None = None, progress: bool = True,
                     refresh: bool = False) -> dict[str, list[SectionResult]]:
    """Run several one-parameter sweeps (:func:`sweep_specs` defaults) as one parallel sweep.

    Parameters
    ----------
    parameters : sequence of str
        Parameters of :func:`sweep_specs` (default :data:`SWEEPS`).
    executor, max_workers, progress, refresh
        See :func:`cmdlib.sweep.run_sweep`.

    Returns
    -------
    dict
        Parameter -> list of :class:`SectionResult` in the order of its values.
    """
    groups = {p: sweep_specs(p) for p in parameters}
    flat = [spec for specs in groups.values() for spec in specs]
    results = list(section_sweep(flat, executor=executor, max_workers=max_workers, progress=progress,
                                 refresh=refresh))
    out, k = {}, 0
    for p, specs in groups.items():
        out[p] = results[k:k + len(specs)]
        k += len(specs)
    return out


def sweep_table(results: Sequence[SectionResult], columns: Sequence[str] | None = None) -> list[dict]:
    """Rows of a sweep table (:meth:`SectionResult.row`), restricted to ``columns``.

    Parameters
    ----------
    results : sequence of SectionResult
    columns : sequence of str, optional
        Keys to keep, in order (default all).

    Returns
    -------
    list of dict
    """
    rows = [r.row() for r in results]
    if columns is None:
        return rows
    return [{c: row[c] for c in columns} for row in rows]


def step_translation_table(settings: Mapping[str, Any], axes: Sequence[str] = ("y", "x", "phi"),
                           previews: Sequence[bool] = (True, False)) -> list[dict]:
    """Largest feasible reference steps from rest, without and with c_inf (Section III-D).

    For each labelled settings value, axis and preview window: the LP value with free slacks
    (:func:`max_step_translation`), its check by QP bisection (:func:`max_step_translation_qp`),
    the LP with hard output constraints, the step that stays in the MAS
    (:func:`max_step_in_mas`), all without c_inf, and the LP with c_inf.

    Parameters
    ----------
    settings : mapping of str to ControllerSettings
        Row label -> settings (``use_c_inf`` is switched off and on here).
    axes : sequence of {"x", "y", "phi"}
    previews : sequence of bool

    Returns
    -------
    list of dict
    """
    from cmdlib.controller import design_controller

    rows = []
    for label, s in settings.items():
        with_c_inf = design_controller(dataclasses.replace(s, use_c_inf=True))
        without = design_controller(dataclasses.replace(s, use_c_inf=False))
        for axis in axes:
            for preview in previews:
                inf = max_step_translation(with_c_inf, axis, preview=preview)
                rows.append({
                    "settings": label, "step in": axis, "preview": bool(preview),
                    "free slacks (LP)": max_step_translation(without, axis, preview=preview).value,
                    "free slacks (QP bisection)": max_step_translation_qp(without, axis, preview=preview),
                    "hard outputs (LP)": max_step_translation(without, axis, preview=preview, slack="zero").value,
                    "in the MAS": max_step_in_mas(without, axis, preview=preview),
                    "with c_inf": "every step" if inf.unbounded else inf.value,
                })
    return rows


def implied_limit_table(designs: Mapping[str, Any], states: Sequence[str] = ("theta_p", "v_x", "v_y", "phi_dot"),
                        slacks: Sequence[str] = SLACK_MODES) -> list[dict]:
    """The implied constraints (39) of several designs: the largest feasible value per state.

    Parameters
    ----------
    designs : mapping of str to ControllerDesign
    states : sequence of str
    slacks : sequence of {"free", "zero"}

    Returns
    -------
    list of dict
        One row per design and slack mode, a column ``"max <state>"`` per state (the limits
        are symmetric; :func:`implied_limit` returns both ends).
    """
    rows = []
    for label, d in designs.items():
        for slack in slacks:
            row = {"design": label, "slacks": slack}
            for state in states:
                row[f"max {state}"] = implied_limit(d, state, slack=slack).upper
            rows.append(row)
    return rows


def covering_table(figures: Sequence[str] = FIGURES, throughs: Sequence[Any] = ((), (("theta_p_dot", 4.0),)),
                   *, n_c_max: int = 24, executor: Any = None, max_workers: int | None = None,
                   progress: bool = True) -> list[dict]:
    """Smallest n_c covering the expected violation set, per figure and fixed state.

    The bisections (:func:`smallest_covering_n_c`) run in parallel through
    :func:`cmdlib.sweep.run_sweep`; each probe and each answer is cached on disk.

    Parameters
    ----------
    figures : sequence of {"fig5", "fig6"}
    throughs : sequence of fixed-state specifications
    n_c_max : int
        Largest horizon tried.
    executor, max_workers, progress
        See :func:`cmdlib.sweep.run_sweep`.

    Returns
    -------
    list of dict
        ``figure``, ``through``, ``smallest n_c`` (an int, or ``"none up to n_c_max"``).
    """
    from cmdlib.sweep import run_sweep

    # all figures' first fixed state first, so later tasks find the shared designs cached
    tasks = [(f, _through_pairs(thr), "free", int(n_c_max)) for thr in throughs for f in figures]
    found = run_sweep(_smallest_covering_task, tasks, executor=executor, max_workers=max_workers,
                      progress=progress, cache_namespace=_NS_COVER, version=code_version(),
                      desc="covering n_c")
    rows = []
    for (f, pairs, _, _), n in zip(tasks, found):
        rows.append({"figure": f, "through": ", ".join(f"{k} = {v:g}" for k, v in pairs) or "origin",
                     "smallest n_c": n if n is not None else f"none up to {n_c_max}"})
    return rows


def _smallest_covering_task(task: tuple) -> int | None:
    """One bisection of :func:`covering_table` (a module-level function for the sweep runner)."""
    figure, pairs, slack, n_c_max = task
    return smallest_covering_n_c(figure, through=pairs, slack=slack, n_c_max=n_c_max)


def ni_table(runs: Sequence["NiRun"]) -> list[dict]:
    """The Fig 4 comparison as table rows: recovery time, peaks, slacks, failed solves.

    Parameters
    ----------
    runs : sequence of NiRun

    Returns
    -------
    list of dict
    """
    return [{"n_i": r.n_i, "constraints re-established at (s)": r.recovery_time,
             "and kept from (s)": r.final_recovery_time,
             "peak |theta_p| (rad)": r.peak["theta_p"], "peak |v_y| (m/s)": r.peak["v_y"],
             "n_s": int(r.result.slack.shape[1]), "failed QP solves": int(np.sum(~r.result.success))}
            for r in runs]


def claims_table(steps: Sequence[Mapping[str, Any]], covering: Sequence[Mapping[str, Any]],
                 fig5: Sequence["SectionResult"], fig6: Sequence["SectionResult"]) -> list[dict]:
    """The paper's claims (:data:`PAPER_CLAIMS`) beside the measured values.

    Parameters
    ----------
    steps : rows of :func:`step_translation_table`
        The y-step rows are used.
    covering : rows of :func:`covering_table`
    fig5, fig6 : sequences of SectionResult
        Sections through the origin, one per n_c, same horizons in both.

    Returns
    -------
    list of dict
        ``claim``, ``paper``, ``measured``.
    """
    def cover(fig):
        for row in covering:
            if row["figure"] == fig and row["through"] == "origin":
                return row["smallest n_c"]
        return "not computed"

    step_text = "; ".join(
        f"{r['settings']}: {r['free slacks (LP)']:.3f} m (free slacks), {r['hard outputs (LP)']:.3f} m "
        f"(hard outputs), {r['in the MAS']:.3f} m in the MAS" for r in steps if r["step in"] == "y"
        and r["preview"])
    areas = ", ".join(f"n_c = {a.spec.settings.n_c}: {a.section.area:.2f} -> {b.section.area:.2f}"
                      for a, b in zip(fig5, fig6))
    covered6 = ", ".join(f"{r.spec.settings.n_c}: {'yes' if r.covers else 'no'}" for r in fig6)
    return [
        {"claim": "largest step translation without c_inf, n_c = 10", "paper": "about 0.1 m",
         "measured": step_text},
        {"claim": "with c_inf", "paper": "feasible for every reference",
         "measured": "LP unbounded for every axis and window"},
        {"claim": "Fig 5: smallest n_c covering |v_y| <= 3, |theta_p| <= 0.4", "paper": "8",
         "measured": str(cover("fig5"))},
        {"claim": "Fig 6 (theta_p_dot weighted 0.01)", "paper": "a small n_c covers the expected set",
         "measured": f"smallest covering n_c = {cover('fig6')} (covered at n_c = {covered6})"},
        {"claim": "Fig 5 -> Fig 6 section area (m/s rad)", "paper": "larger MCAS for the same n_c",
         "measured": areas},
    ]


def markdown_table(rows: Sequence[Mapping[str, Any]], headers: Mapping[str, str] | None = None,
                   formats: Mapping[str, str] | None = None) -> str:
    """Format rows (dicts with the same keys) as a Markdown table.

    Parameters
    ----------
    rows : sequence of mapping
    headers : mapping, optional
        Column key -> header text (default the key).
    formats : mapping, optional
        Column key -> format spec such as ``".3g"`` (default ``str``; floats ``.4g``).

    Returns
    -------
    str
    """
    if not rows:
        return ""
    keys = list(rows[0])
    headers = dict(headers or {})
    formats = dict(formats or {})

    def cell(k, v):
        return _escape(_cell(k, v))

    def _escape(text: str) -> str:
        return text.replace("|", "\\|").replace("\n", " ")

    def _cell(k, v):
        if k in formats and isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool):
            return format(v, formats[k])
        if isinstance(v, (float, np.floating)):
            return format(float(v), ".4g")
        if v is None:
            return "-"
        return str(v)

    lines = ["| " + " | ".join(_escape(str(headers.get(k, k))) for k in keys) + " |",
             "|" + "---|" * len(keys)]
    for row in rows:
        lines.append("| " + " | ".join(cell(k, row[k]) for k in keys) + " |")
    return "\n".join(lines)


def section_report(figure: str, n_c: int, *, through: Any = None, slack: str = "free",
                   tol: float = 1e-4) -> dict:
    """The section of Fig 5/6 at ``n_c`` as a JSON-able dict (``python -m cmdlib section``).

    Parameters
    ----------
    figure : {"fig5", "fig6"}
    n_c : int
    through : mapping, optional
        Fixed states, e.g. ``{"theta_p_dot": 4.0}``.
    slack : {"free", "zero"}
    tol : float

    Returns
    -------
    dict
        ``"vertices"``: ``[[v_y, theta_p], ...]`` counter-clockwise; plus the report of
        :meth:`MCASSection.report`, ``figure``, ``n_c``, ``coverage``, ``covers``, ``mas_rows``,
        ``n_s``, ``dof`` and ``mas_build_time_s``.
    """
    res = section_sweep([SectionSpec(figure_settings(figure, n_c), through=_through_pairs(through),
                                     slack=slack, tol=tol)], max_workers=1, progress=False)[0]
    out = {"vertices": res.section.vertices.tolist(), "figure": figure, "n_c": int(n_c)}
    out.update(res.section.report())
    out.update({"coverage": res.coverage, "covers": res.covers, "mas_rows": res.mas_rows,
                "mas_output_rows": res.mas_output_rows, "n_s": res.n_s, "dof": res.dof,
                "mas_build_time_s": res.mas_build_time_s})
    return out


def parse_through(items: Sequence[str]) -> dict:
    """Parse ``["theta_p_dot=4", ...]`` (the ``--through`` options) into ``{state: value}``.

    Parameters
    ----------
    items : sequence of str

    Returns
    -------
    dict

    Raises
    ------
    ValueError
        For a malformed item, an unknown state or a non-finite value.
    """
    out = {}
    for item in items:
        name, sep, value = str(item).partition("=")
        name = name.strip()
        if not sep:
            raise ValueError(f"--through must look like STATE=VALUE, got {item!r}")
        try:
            number = float(value)
        except ValueError:
            raise ValueError(f"--through {item!r}: {value!r} is not a number") from None
        if name not in STATE_NAMES:
            raise ValueError(f"--through {item!r}: state must be one of {', '.join(STATE_NAMES)}")
        if not math.isfinite(number):
            raise ValueError(f"--through {item!r}: value must be finite")
        out[name] = number
    return out


def _json_safe(obj: Any) -> Any:
    """Nested dicts/lists with non-finite floats replaced by None (strict JSON)."""
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def run_section_cli(args) -> int:
    """Runner of ``python -m cmdlib section`` (registered in :mod:`cmdlib.cli`).

    Parameters
    ----------
    args : argparse.Namespace
        ``settings`` ("fig5"/"fig6"), ``nc``, ``through`` (list of ``STATE=VALUE``), ``slack``,
        ``tol``, ``json`` (output path).

    Returns
    -------
    int
        0 on success (a usage problem raises :class:`cmdlib.cli.CLIError`: exit status 2).
    """
    import json
    from pathlib import Path

    from cmdlib.cli import CLIError

    try:
        through = parse_through(args.through)
        for axis in ("v_y", "theta_p"):
            if axis in through:
                raise ValueError(f"--through cannot fix {axis}, a section axis")
        if not (math.isfinite(args.tol) and args.tol > 0):
            raise ValueError(f"--tol must be > 0, got {args.tol}")
    except ValueError as exc:
        raise CLIError(str(exc)) from None
    report = section_report(args.settings, args.nc, through=through, slack=args.slack, tol=args.tol)
    path = Path(args.json)
    if path.parent and not path.parent.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as fh:
        json.dump(_json_safe(report), fh, indent=1, allow_nan=False)
        fh.write("\n")
    print(f"section {args.settings} n_c={args.nc} through={through or 'origin'} slack={args.slack}: "
          f"{len(report['vertices'])} vertices, area {report['area']:.4g}, {report['n_lps']} LPs, "
          f"covers the expected set: {report['covers']}; wrote {path}")
    return 0


# --------------------------------------------------------------------------------------
# Fig 4: the n_i comparison
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class NiRunSpec:
    """One regulation run of Fig 4.

    Parameters
    ----------
    settings : ControllerSettings
        Controller settings (n_i already set).
    v_y_factor : float
        Initial v_y as a multiple of the v_y limit (Fig 4: 2).
    duration : float
        Run length, s.
    plant : {"nonlinear", "linear"}
    backend : str
        QP backend.
    """

    settings: Any
    v_y_factor: float = 2.0
    duration: float = 4.0
    plant: str = "nonlinear"
    backend: str = "daqp"

    def __post_init__(self) -> None:
        from cmdlib.controller import ControllerSettings

        if not isinstance(self.settings, ControllerSettings):
            raise ValueError(f"settings must be a ControllerSettings, got {type(self.settings).__name__}")
        for name in ("v_y_factor", "duration"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or (name == "duration" and v <= 0):
                raise ValueError(f"{name} must be finite{' and > 0' if name == 'duration' else ''}, "
                                 f"got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)
        if self.plant not in ("nonlinear", "linear"):
            raise ValueError(f"plant must be 'nonlinear' or 'linear', got {self.plant!r}")


def simulate_ni_run(spec: NiRunSpec):
    """Regulation from v_y = factor x limit at the origin reference (a pure function).

    Parameters
    ----------
    spec : NiRunSpec

    Returns
    -------
    cmdlib.simulate.SimulationResult
    """
    from cmdlib.controller import DualModeMPC, design_controller
    from cmdlib.simulate import constant_reference, simulate

    design = design_controller(spec.settings)
    x0 = np.zeros(_N_X)
    x0[STATE_NAMES.index("v_y")] = spec.v_y_factor * spec.settings.limits.v_y
    return simulate(DualModeMPC(design, backend=spec.backend), x0, constant_reference((0.0, 0.0, 0.0)),
                    spec.duration, plant=spec.plant, name=f"fig4-n_i={spec.settings.n_i}")


def constraint_recovery_time(result, *, tol: float = 1e-3, states: Sequence[str] | None = None,
                             final: bool = False) -> float | None:
    """Time at which the output constraints are satisfied again (Fig 4).

    Parameters
    ----------
    result : cmdlib.simulate.SimulationResult
    tol : float
        Allowed excess in the units of each state (default 1e-3: 1 mrad, 1 mm/s, well above
        the QP tolerances and below what the figures resolve).
    states : sequence of str, optional
        Which softly constrained states to check (default all of theta_p, v_x, v_y, phi_dot).
    final : bool
        False: the first instant at which every checked state is within its limit (the end of
        the initial violation). True: the first instant from which they stay within their
        limits until the end of the run.

    Returns
    -------
    float or None
        None if that never happens within the run.
    """
    limits = result.settings.get("output_limits") or {}
    names = tuple(limits) if states is None else tuple(states)
    ok = np.ones(result.t.shape[0], dtype=bool)
    for name in names:
        if name not in limits:
            raise ValueError(f"result has no limit for {name!r}; limits: {sorted(limits)}")
        ok &= np.abs(result.x[:, _state_index(name)]) <= float(limits[name]) + tol
    if not final:
        good = np.flatnonzero(ok)
        return float(result.t[good[0]]) if good.size else None
    if not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return float(result.t[0 if bad.size == 0 else bad[-1] + 1])


@dataclass(frozen=True, eq=False)
class NiRun:
    """One run of the Fig 4 comparison.

    Attributes
    ----------
    n_i : int
        Individual-slack horizon of theta_p and v_y.
    result : cmdlib.simulate.SimulationResult
    recovery_time : float or None
        :func:`constraint_recovery_time` (s): end of the initial violation.
    final_recovery_time : float or None
        The same with ``final=True``: constraints hold from then on.
    peak : dict
        Largest |theta_p| (rad) and |v_y| (m/s) of the run.
    """

    n_i: int
    result: Any
    recovery_time: float | None
    final_recovery_time: float | None
    peak: dict = field(default_factory=dict)


def ni_comparison(n_i_values: Sequence[int] = (1, 2, 3), *, base=None, v_y_factor: float = 2.0,
                  duration: float = 4.0, plant: str = "nonlinear", backend: str = "daqp",
                  executor: Any = None, max_workers: int | None = None, progress: bool = True,
                  refresh: bool = False) -> list[NiRun]:
    """Fig 4: regulation from v_y = 2 x its limit for several individual-slack horizons n_i.

    The paper's n_i = 1, 2, 3 is applied to theta_p and v_y (``n_i = (n, 1, n, 1)`` in the
    order theta_p, v_x, v_y, phi_dot; v_x and phi_dot keep 1, the paper's value for them, so
    n = 1 is "n_i = 1 for all states"). Runs go through :func:`cmdlib.simulate.simulate` and
    are cached by :func:`cmdlib.sweep.run_sweep`.

    Parameters
    ----------
    n_i_values : sequence of int
    base : ControllerSettings, optional
        Default :func:`cmdlib.controller.paper_settings` (n_c = 10).
    v_y_factor, duration, plant, backend
        See :class:`NiRunSpec`.
    executor, max_workers, progress, refresh
        See :func:`cmdlib.sweep.run_sweep`.

    Returns
    -------
    list of NiRun
    """
    from cmdlib.controller import paper_settings
    from cmdlib.sweep import run_sweep

    base = paper_settings() if base is None else base
    specs = [NiRunSpec(dataclasses.replace(base, n_i=(int(n), min(1, int(n)), int(n), min(1, int(n)))),
                       v_y_factor=v_y_factor, duration=duration, plant=plant, backend=backend)
             for n in n_i_values]
    sweep = run_sweep(simulate_ni_run, specs, executor=executor, max_workers=max_workers, progress=progress,
                      cache_namespace=_NS_NI, version=code_version(), refresh=refresh, desc="Fig 4 runs")
    out = []
    for n, res in zip(n_i_values, sweep):
        out.append(NiRun(n_i=int(n), result=res, recovery_time=constraint_recovery_time(res),
                         final_recovery_time=constraint_recovery_time(res, final=True),
                         peak={"theta_p": float(np.max(np.abs(res.state("theta_p")))),
                               "v_y": float(np.max(np.abs(res.state("v_y"))))}))
    return out


# --------------------------------------------------------------------------------------
# Plots (Figs 4-6)
# --------------------------------------------------------------------------------------
def plot_sections(origin: Sequence[MCASSection], through: Sequence[MCASSection] | None = None, *,
                  labels: Sequence[str] | None = None, box: Mapping[str, float] | None = EXPECTED_VIOLATION,
                  legend_title: str = r"$n_c$", hatched_label: str = r"through $\dot\theta_p = 4$ rad/s",
                  ax=None):
    """Cross-sections of the MCAS in the layout of Figs 5-6.

    Sections through the origin are filled (solid, in front), sections through the other
    fixed state (theta_p_dot = 4 rad/s) are hatched outlines behind them; larger horizons are
    drawn first so the smaller ones stay visible; grey levels and hatch densities differ per
    horizon, so the figure reads in greyscale. The expected violation box is dashed.

    Parameters
    ----------
    origin : sequence of MCASSection
        One per horizon, in the order of ``labels``.
    through : sequence of MCASSection, optional
        The hatched sections, same order.
    labels : sequence of str, optional
        Legend labels of the filled sections (default ``"1", "2", ...``).
    box : mapping, optional
        Half-widths of the expected violation set (None: not drawn).
    legend_title, hatched_label : str
        Legend title (the swept quantity) and the legend entry of the hatched sections.
    ax : Axes, optional

    Returns
    -------
    cmdlib.plots.Drawn
        ``artists["solid"]``, ``artists["hatched"]``, ``artists["box"]``.
    """
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    from cmdlib.plots import CONSTRAINT, Drawn

    if ax is None:
        _, ax = plt.subplots(figsize=(7.0, 3.6))
    n = len(origin)
    labels = [str(k + 1) for k in range(n)] if labels is None else list(labels)
    if len(labels) != n or (through is not None and len(through) != n):
        raise ValueError("origin, through and labels must have the same length")
    greys = np.linspace(0.82, 0.25, n) if n > 1 else np.array([0.5])
    hatches = ["////", "\\\\\\\\", "xx", "..", "--", "++", "oo"]
    solid, hatched = [], []
    order = np.argsort([-s.area for s in origin])  # largest behind
    if through is not None:
        for k in order:
            sec = through[k]
            if sec.vertices.shape[0] >= 3:
                patch = Polygon(sec.vertices, closed=True, fill=False, hatch=hatches[k % len(hatches)],
                                edgecolor=str(greys[k] * 0.8), linewidth=0.6, zorder=1)
                ax.add_patch(patch)
                hatched.append(patch)
    for k in order:
        sec = origin[k]
        if sec.vertices.shape[0] >= 3:
            patch = Polygon(sec.vertices, closed=True, facecolor=str(greys[k]), edgecolor="black",
                            linewidth=0.6, alpha=0.9, zorder=2, label=labels[k])
            ax.add_patch(patch)
            solid.append(patch)
    box_art = []
    if box is not None:
        a, b = box["v_y"], box["theta_p"]
        box_art = ax.plot([-a, a, a, -a, -a], [-b, -b, b, b, -b], zorder=3,
                          **{**CONSTRAINT, "linestyle": "--", "color": "black"})
    ax.autoscale_view()
    allv = [s.vertices for s in list(origin) + list(through or []) if s.vertices.shape[0]]
    if allv:
        V = np.vstack(allv)
        pad = 0.05 * np.ptp(V, axis=0)
        ax.set_xlim(V[:, 0].min() - pad[0], V[:, 0].max() + pad[0])
        ax.set_ylim(V[:, 1].min() - pad[1], V[:, 1].max() + pad[1])
    ax.set_xlabel(r"$v_y$ (m/s)")
    ax.set_ylabel(r"$\theta_p$ (rad)")
    handles = list(solid)
    if hatched:
        from matplotlib.patches import Patch

        handles.append(Patch(fill=False, hatch="////", edgecolor="0.3", linewidth=0.6,
                             label=hatched_label))
    if box_art:
        box_art[0].set_label("expected violation set")
        handles.append(box_art[0])
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), ncol=1, title=legend_title)
    return Drawn(ax.figure, {"section": ax}, {"solid": solid, "hatched": hatched, "box": box_art})


def plot_ni_comparison(runs: Sequence[NiRun], *, axes=None):
    """Fig 4: theta_p and v_y against time for each n_i, with the limits (dot-dashed).

    Parameters
    ----------
    runs : sequence of NiRun
    axes : (2,) sequence of Axes, optional
        theta_p panel, v_y panel; a new figure if omitted.

    Returns
    -------
    cmdlib.plots.Drawn
        Panels ``"theta_p"`` and ``"v_y"``.
    """
    import matplotlib.pyplot as plt

    from cmdlib.plots import CONSTRAINT, SERIES, Drawn

    if axes is None:
        fig, axes = plt.subplots(2, 1, sharex=True, figsize=(5.5, 4.0))
    ax = {"theta_p": axes[0], "v_y": axes[1]}
    art = {"theta_p": [], "v_y": []}
    for k, run in enumerate(runs):
        style = SERIES[k % len(SERIES)]
        for name in ("theta_p", "v_y"):
            art[name].append(ax[name].plot(run.result.t, run.result.state(name),
                                           label=rf"$n_i = {run.n_i}$", **style)[0])
    if runs:
        limits = runs[0].result.settings.get("output_limits") or {}
        for name in ("theta_p", "v_y"):
            if name in limits:
                lim = float(limits[name])
                art[name] += [ax[name].axhline(lim, **CONSTRAINT), ax[name].axhline(-lim, **CONSTRAINT)]
    ax["theta_p"].set_ylabel(r"$\theta_p$ (rad)")
    ax["v_y"].set_ylabel(r"$v_y$ (m/s)")
    ax["v_y"].set_xlabel("t (s)")
    ax["theta_p"].legend(loc="best")
    return Drawn(ax["theta_p"].figure, ax, art)


def section_explorer(n_c_values: Sequence[int] = FIGURE_N_C,
                     theta_p_dot_weights: Sequence[float] = (0.0, 1e-3, 1e-2, 1e-1)):
    """An ipywidgets explorer that redraws the section as n_c and the theta_p_dot weight change.

    For local use (JupyterLab): each choice designs the controller and computes its section
    through the origin and through theta_p_dot = 4 rad/s (both cached on disk). Fig 5 settings
    otherwise (R = 0.1 I_4).

    Parameters
    ----------
    n_c_values : sequence of int
    theta_p_dot_weights : sequence of float
        Choices of the theta_p_dot weight in Q.

    Returns
    -------
    ipywidgets.VBox

    Raises
    ------
    ImportError
        If ipywidgets is not installed.
    """
    import ipywidgets as widgets
    import matplotlib.pyplot as plt
    from IPython.display import display

    from cmdlib.controller import fig5_settings

    nc = widgets.SelectionSlider(options=[int(n) for n in n_c_values], value=int(n_c_values[0]),
                                 description="n_c", continuous_update=False)
    qw = widgets.Dropdown(options=[float(q) for q in theta_p_dot_weights], value=float(theta_p_dot_weights[0]),
                          description="Q[theta_p_dot]")
    out = widgets.Output()
    status = widgets.HTML()

    def redraw(_change=None) -> None:
        base = fig5_settings(nc.value)
        Q = list(base.Q)
        Q[7] = qw.value
        s = dataclasses.replace(base, Q=tuple(Q))
        res = section_sweep([SectionSpec(s), SectionSpec(s, through=(("theta_p_dot", 4.0),))],
                            max_workers=1, progress=False)
        with out:
            out.clear_output(wait=True)
            fig, ax = plt.subplots(figsize=(7.0, 3.6))
            plot_sections([res[0].section], [res[1].section], labels=[str(nc.value)], ax=ax)
            display(fig)
            plt.close(fig)
        status.value = (f"coverage of the expected set {100 * res[0].coverage:.1f} %, "
                        f"covered: {res[0].covers}; MAS rows {res[0].mas_rows}, DoF {res[0].dof}")

    nc.observe(redraw, names="value")
    qw.observe(redraw, names="value")
    redraw()
    return widgets.VBox([widgets.HBox([nc, qw]), status, out])


# --------------------------------------------------------------------------------------
# Cache rebuild
# --------------------------------------------------------------------------------------
def rebuild_cache(*, executor: Any = None, max_workers: int | None = None, progress: bool = True,
                  refresh: bool = True) -> dict:
    """Recompute every cached result of the Section III-D/G/H notebook.

    The Fig 5 and Fig 6 sections, the n_c / Q / R sweeps, the smallest covering n_c of both
    figures and the Fig 4 runs (``python -m cmdlib cache rebuild`` calls this).

    Parameters
    ----------
    executor, max_workers, progress
        See :func:`cmdlib.sweep.run_sweep`.
    refresh : bool
        Overwrite existing results (True) or only fill in missing ones (False).

    Returns
    -------
    dict
        Number of results per group and the wall-clock time.
    """
    t0 = time.perf_counter()
    specs = figure_section_specs("fig5") + figure_section_specs("fig6")
    for parameter in SWEEPS:
        specs += sweep_specs(parameter)
    sections = section_sweep(specs, executor=executor, max_workers=max_workers, progress=progress,
                             refresh=refresh)  # a superset of parameter_sweeps(SWEEPS): same cache keys
    if refresh:
        from cmdlib.cache import clear_cache

        clear_cache(_NS_COVER)
        clear_cache(_NS_COVER_PROBE)
    cover = covering_table(executor=executor, max_workers=max_workers, progress=progress)
    runs = ni_comparison(executor=executor, max_workers=max_workers, progress=progress, refresh=refresh)
    return {"sections": len(sections), "sections_computed": sections.n_computed, "covering_n_c": cover,
            "fig4_runs": len(runs), "time_s": time.perf_counter() - t0}
