r"""Feasibility of the controller's QP (Sections III-D, III-H): the MCAS, its sections, implied limits.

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
    The slack variables are free: no bounds and no cost, as in the authors' section LP
    (:data:`cmdlib.paper.SETTING_SOURCES`, "Fig 5-6 sections"). Every slack column of ``F_w``
    enters its rows with coefficient -1 only, so a large enough slack satisfies all of them:
    those rows (the softened output rows, over the horizon and in the terminal set) are
    eliminated exactly, and only the hard input rows over the horizon and the terminal set
    bound the section. This is exactly the set on which the controller's QP is feasible,
    since the controller's slacks are unbounded too.
``"zero"``
    Slacks fixed at zero: hard output constraints (the set a controller with
    ``slack="none"`` can start from).

Methods
-------
- :func:`feasibility_polyhedron`: the QP's constraints as a polyhedron in some free states and
  the decision variables; :class:`QPFeasibility` asks the QP itself (the independent check).
- :func:`implied_limit`: the implied-constraint LP (39), the largest (and smallest) feasible
  value of one state with all others fixed.
- :func:`max_step_translation`: the largest reference step that keeps the QP feasible (LP over
  the step size), without c_inf (paper: about 0.1 m at n_c = 10) and with it (unbounded);
  :func:`max_step_translation_qp` bisects the same quantity with the QP itself.
- :func:`expected_set_covered`: whether the QP is feasible over the whole expected violation
  set (:data:`cmdlib.paper.EXPECTED_VIOLATION`, Section III-H); by convexity the four corners
  decide, one LP each. :func:`smallest_covering_n_c` bisects n_c for it.

The 2-D cross-sections of the MCAS (Figs 5-6) are in :mod:`cmdlib.analysis.mcas`, sweeps and
tables over them in :mod:`cmdlib.analysis.sections`, the Fig 4 study in
:mod:`cmdlib.analysis.ni_study`, the figures in :mod:`cmdlib.plots.feasibility`.

Sign convention
---------------
In :mod:`cmdlib.model` a positive ``theta_p`` moves the centre of mass towards ``-b_y``, so a
robot moving with ``v_y > 0`` leans *back* with ``theta_p > 0``. The paper's "large v_y and
theta_p of the same sign" (leaning into the motion) is therefore ``v_y theta_p < 0`` here:
the sections are the paper's mirrored in theta_p. The expected violation box is symmetric,
so coverage is unaffected.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from cmdlib import qp, sets
from cmdlib.cache import cached, code_version
from cmdlib.controller import ControllerSettings, design_controller, fig5_settings, fig6_settings
from cmdlib.model import STATE_NAMES
from cmdlib.paper import EXPECTED_VIOLATION, FIGURE_N_C

__all__ = [
    "SLACK_MODES", "FIGURES", "STEP_AXES",
    "FeasibilityPolyhedron", "feasibility_polyhedron", "QPFeasibility",
    "ImpliedLimit", "implied_limit",
    "StepTranslationLimit", "max_step_translation", "max_step_translation_qp", "max_step_in_mas",
    "expected_set_covered", "expected_set_covered_cached", "figure_settings", "smallest_covering_n_c",
    "COVER_PROBE_NAMESPACE",
    "through_pairs", "state_index", "check_slack",
]

#: Slack handling of every analysis here (module docstring).
SLACK_MODES = ("free", "zero")
#: Controller settings of the figures (:func:`figure_settings`).
_FIGURE_SETTINGS: Mapping[str, Callable[[int], ControllerSettings]] = {"fig5": fig5_settings,
                                                                       "fig6": fig6_settings}
#: Figures whose settings :func:`figure_settings` knows.
FIGURES = tuple(_FIGURE_SETTINGS)
#: Reference components a step translation can move along, and their index in r.
STEP_AXES = {"x": 0, "y": 1, "phi": 2}
#: Cache namespace of one coverage probe (:func:`expected_set_covered_cached`).
COVER_PROBE_NAMESPACE = "feasibility-cover-probe"
#: Absolute tolerance (units of t) of a constraint row that no longer depends on any variable.
_ZERO_ROW_TOL = 1e-9

_N_X = len(STATE_NAMES)


def state_index(name: str, what: str = "state") -> int:
    """Index of state ``name`` in :data:`cmdlib.model.STATE_NAMES` (``what`` names it in the error)."""
    if name not in STATE_NAMES:
        raise ValueError(f"{what} must be one of {STATE_NAMES}, got {name!r}")
    return STATE_NAMES.index(name)


def check_slack(slack: str) -> str:
    """``slack`` if it is one of :data:`SLACK_MODES`, else ValueError."""
    if slack not in SLACK_MODES:
        raise ValueError(f"slack must be one of {SLACK_MODES}, got {slack!r}")
    return slack


def through_pairs(through: Any) -> tuple[tuple[str, float], ...]:
    """Normalise a fixed-state specification to ``(name, value)`` pairs in state order.

    Parameters
    ----------
    through : mapping, (name, value) pairs or None

    Returns
    -------
    tuple of (str, float)

    Raises
    ------
    ValueError
        For an unknown state, a non-finite value or a state named twice.
    """
    if through is None:
        return ()
    items = through.items() if isinstance(through, Mapping) else through
    out = {}
    for pair in items:
        try:
            name, value = pair
        except (TypeError, ValueError):
            raise ValueError(f"through must be a mapping or (name, value) pairs, got {through!r}") from None
        state_index(name, "through state")
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"through[{name!r}] must be finite, got {value!r}")
        if name in out:
            raise ValueError(f"through names state {name!r} twice")
        out[name] = value
    return tuple(sorted(out.items(), key=lambda kv: STATE_NAMES.index(kv[0])))


def _state_vector(through: Any) -> np.ndarray:
    x = np.zeros(_N_X)
    for name, value in through_pairs(through):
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
    """The constraints (38) of the controller's QP (36) as a polyhedron in the free states and ``w``.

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
    check_slack(slack)
    free = tuple(free_states)
    idx = [state_index(n, "free state") for n in free]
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
        self.design = design
        self.slack = check_slack(slack)
        n = design.n_w if slack == "free" else design.w_s.start
        self._solver = qp.make_qp_solver(np.asarray(design.H)[:n, :n], np.asarray(design.F_w)[:, :n],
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
    """Implied constraint, equation (39) of the paper: the feasible range of one state, all others fixed.

    ``max / min x_i  s.t.  F [x_i; c_hat; c_inf] <= t`` with the other states at ``through``
    (zero by default): e.g. the maximum static lean for ``state="theta_p"``, the largest
    ``v_x`` or ``phi_dot`` for which the QP stays feasible.

    Parameters
    ----------
    design : ControllerDesign
    state : str
    through, reference, slack
        As in :func:`feasibility_polyhedron`.

    Returns
    -------
    ImpliedLimit

    Raises
    ------
    RuntimeError
        If the set is empty (even ``x_i`` free cannot make the QP feasible) or an LP fails.
    """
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
    fixed = tuple((n, v) for n, v in through_pairs(through) if n != state)
    return ImpliedLimit(state=state, lower=float(values[0]), upper=float(values[1]),
                        status_lower=statuses[0], status_upper=statuses[1], slack=slack,
                        through=fixed)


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
    check = QPFeasibility(design, slack=slack, backend=backend)
    d = _step_direction(design, axis, preview)
    x0 = np.zeros(_N_X)
    if not check.feasible(x0, np.zeros_like(d)):
        raise RuntimeError("max_step_translation_qp: the QP is infeasible at rest without a step")
    if check.feasible(x0, upper * d):
        return float(upper)
    lo, hi = 0.0, float(upper)
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if check.feasible(x0, mid * d):
            lo = mid
        else:
            hi = mid
    return lo


def expected_set_covered(design, *, through: Any = None, slack: str = "free",
                         half_widths: Mapping[str, float] | None = None) -> bool:
    """Whether the QP is feasible over the whole expected violation set (Section III-H).

    The set ``|v_y| <= 3``, ``|theta_p| <= 0.4`` (:data:`cmdlib.paper.EXPECTED_VIOLATION`, other
    states at ``through``) is a box and the
    feasible set is convex, so the box is covered iff its four corners are feasible: four
    feasibility LPs, exact (no polygon tolerance).

    Parameters
    ----------
    design : ControllerDesign
    through : mapping, optional
        Fixed values of the other states.
    slack : {"free", "zero"}
    half_widths : mapping, optional
        Box half-widths per state (default :data:`cmdlib.paper.EXPECTED_VIOLATION`).

    Returns
    -------
    bool
    """
    widths = dict(EXPECTED_VIOLATION if half_widths is None else half_widths)
    base = dict(through_pairs(through))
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


def figure_settings(figure: str, n_c: int) -> ControllerSettings:
    """Controller settings of Fig 5 or Fig 6 at horizon ``n_c`` (:data:`cmdlib.paper.FIG5`, ``FIG6``).

    Parameters
    ----------
    figure : {"fig5", "fig6"}
    n_c : int

    Returns
    -------
    ControllerSettings
        :func:`cmdlib.controller.fig5_settings` / :func:`cmdlib.controller.fig6_settings`.
    """
    if figure not in _FIGURE_SETTINGS:
        raise ValueError(f"figure must be one of {FIGURES}, got {figure!r}")
    return _FIGURE_SETTINGS[figure](n_c)


def expected_set_covered_cached(settings: ControllerSettings, through: Any = None, slack: str = "free",
                                design=None) -> bool:
    """:func:`expected_set_covered` of the design of ``settings``, cached on disk.

    One probe of :func:`smallest_covering_n_c` (also used by the section sweeps).

    Parameters
    ----------
    settings : ControllerSettings
    through, slack
        As in :func:`expected_set_covered`.
    design : ControllerDesign, optional
        The design of ``settings`` if it is at hand (otherwise designed here on a cache miss).

    Returns
    -------
    bool
    """
    thr = through_pairs(through)

    def compute() -> bool:
        d = design_controller(settings) if design is None else design
        return bool(expected_set_covered(d, through=thr, slack=slack))

    return bool(cached(COVER_PROBE_NAMESPACE, {"settings": settings, "through": thr, "slack": slack}, compute,
                       version=code_version(sys.modules[__name__])))


def smallest_covering_n_c(figure: str = "fig5", *, through: Any = None, slack: str = "free",
                          n_c_max: int = 24, settings_for=None) -> int | None:
    """Smallest n_c whose MCAS covers the expected violation set (Fig 5: ``cmdlib.paper.CLAIMS["fig5_min_nc"]``).

    Coverage (:func:`expected_set_covered`) is first probed at the figure horizons
    (:data:`cmdlib.paper.FIGURE_N_C`, usually cached already by the figure sweep) and ``n_c_max`` to bracket the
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
    thr = through_pairs(through)
    if isinstance(n_c_max, bool) or int(n_c_max) != n_c_max or n_c_max < 1:
        raise ValueError(f"n_c_max must be an integer >= 1, got {n_c_max!r}")

    def covered(n: int) -> bool:
        return expected_set_covered_cached(make(n), thr, slack)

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
