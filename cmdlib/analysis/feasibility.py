r"""Where the controller's QP (36) is feasible (Sections III-D, III-H).

The QP is feasible at ``x`` and preview :math:`\underline r` iff some :math:`w` satisfies
:math:`F_w w \le t - F_x x - F_r \underline r` (the controller's own data, nothing re-derived):
:func:`feasibility_polyhedron`, a :class:`cmdlib.sets.Polytope` whose projection onto ``x`` is the
MCAS. On it: the implied limits (39), the largest reference step (III-D) and the one coverage test
of the expected violation set (III-H, :func:`expected_set_covered`); :func:`bisect` is the one root
search of the study layer. Sections: :mod:`cmdlib.analysis.mcas`; sweeps: :mod:`cmdlib.analysis.sections`.

``slack="free"`` (Figs 5-6, the authors' section LP): each slack column enters its rows with -1
only, so the softened rows drop out exactly and only the hard input rows bound the set, which is
where the controller's QP is solvable. ``slack="zero"``: hard output constraints.

Sign convention: a positive ``theta_p`` moves the centre of mass towards ``-b_y``, so the paper's
"v_y and theta_p of the same sign" is ``v_y theta_p < 0`` here (the sections are mirrored in
``theta_p``; the expected violation box is symmetric).
"""

from __future__ import annotations

import functools
import math
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from cmdlib import qp, sets
from cmdlib.cache import cached, code_version
from cmdlib.controller import ControllerSettings, design_controller, fig5_settings, fig6_settings, polygon_design
from cmdlib.model import N_X, STATE_NAMES, TABLE_I_MODEL, Model
from cmdlib.paper import EXPECTED_VIOLATION, FIGURE_N_C

__all__ = ["SLACK_MODES", "FIGURES", "STEP_AXES", "VELOCITY_LIMITS", "design_of", "feasibility_polyhedron",
           "QPFeasibility", "ImpliedLimit", "implied_limit", "StepTranslationLimit", "max_step_translation",
           "max_step_translation_qp", "max_step_in_mas", "expected_set_covered", "covers", "smallest_covering_n_c",
           "bisect", "figure_settings", "COVER_NAMESPACE", "through_pairs", "state_index", "check_slack"]

#: Slack handling of every analysis here (module docstring).
SLACK_MODES = ("free", "zero")
_FIGURE_SETTINGS: Mapping[str, Callable[[int], ControllerSettings]] = {"fig5": fig5_settings, "fig6": fig6_settings}
#: Figures whose settings :func:`figure_settings` knows.
FIGURES = tuple(_FIGURE_SETTINGS)
#: Reference components a step translation can move along, and their index in r.
STEP_AXES = {"x": 0, "y": 1, "phi": 2}
#: Velocity limits of a design: the paper's box or the authors' octagon (:func:`cmdlib.controller.polygon_design`).
VELOCITY_LIMITS = ("box", "octagon")
#: Cache namespace of one coverage probe (:func:`covers`).
COVER_NAMESPACE = "feasibility-cover-probe"
_ZERO_ROW_TOL = 1e-9  # units of t: a row that depends on no variable fails below -tol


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
    """Fixed states (a mapping, ``(name, value)`` pairs or None) as ``(name, value)`` pairs in state order;
    ValueError for an unknown state, a non-finite value or a state named twice."""
    if through is None:
        return ()
    out = {}
    for pair in through.items() if isinstance(through, Mapping) else through:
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


def figure_settings(figure: str, n_c: int) -> ControllerSettings:
    """Controller settings of Fig 5 or Fig 6 (``"fig5"``, ``"fig6"``) at horizon ``n_c``."""
    if figure not in _FIGURE_SETTINGS:
        raise ValueError(f"figure must be one of {FIGURES}, got {figure!r}")
    return _FIGURE_SETTINGS[figure](n_c)


@functools.lru_cache(maxsize=32)
def design_of(settings: ControllerSettings, model: Model | None = None, velocity: str = "box"):
    """The design of ``settings`` on ``model`` (None: Table I) with box or octagon velocity limits (memoised)."""
    if velocity not in VELOCITY_LIMITS:
        raise ValueError(f"velocity must be one of {VELOCITY_LIMITS}, got {velocity!r}")
    if velocity == "octagon":
        return polygon_design(settings, TABLE_I_MODEL if model is None else model)
    return design_controller(settings, model)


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


def feasibility_polyhedron(design, free_states: Sequence[str] = (), *, through: Any = None,
                           reference: Any = None, slack: str = "free",
                           reference_direction: Any = None) -> sets.Polytope | None:
    """The constraints (38) of the QP (36) as a polytope in the free states, a step size and ``w``.

    ``F_x x + F_w w <= t - F_r r`` with the other states at ``through`` (default zero) and the
    preview at ``reference`` (default the origin), plus a free step ``a`` along
    ``reference_direction`` if given. Coordinates: ``free_states`` in order, ``a``, then
    ``c_hat, c_inf`` (no slacks: ``"zero"`` removes them, ``"free"`` drops their rows). Rows that
    depend on no variable are dropped; None when one of them fails (the QP is infeasible whatever
    the free variables).  ``reference`` and ``reference_direction`` are (3,) (constant) or
    (n_r + 1, 3) previews (18); ``through`` a mapping or (name, value) pairs.  ValueError for
    unknown or repeated states, bad shapes, or (``slack="free"``) a slack column entering a row with
    a positive coefficient (it could then not be eliminated).
    """
    check_slack(slack)
    idx = [state_index(n, "free state") for n in free_states]
    if len(set(idx)) != len(idx):
        raise ValueError(f"free_states must be distinct, got {tuple(free_states)!r}")
    x = np.zeros(N_X)
    for name, value in through_pairs(through):
        x[STATE_NAMES.index(name)] = value
    x[idx] = 0.0
    r = _preview_vector(design, reference)
    F_w, F_x, F_r, t = (np.asarray(a) for a in (design.F_w, design.F_x, design.F_r, design.t))
    F_s = F_w[:, design.w_s]
    keep = np.ones(t.shape[0], dtype=bool)
    if slack == "free" and F_s.size:
        if np.any(F_s > 0):
            raise ValueError("slack='free': a slack column enters a row with a positive coefficient, "
                             "so the slacks cannot be eliminated")
        keep = ~np.any(F_s < 0, axis=1)
    cols = [F_x[:, idx]]
    if reference_direction is not None:
        cols.append((F_r @ _preview_vector(design, reference_direction))[:, None])
    cols.append(F_w[:, :design.w_s.start])
    A = np.hstack(cols)[keep]
    b = (t - F_x @ x - F_r @ r)[keep]
    zero = ~np.any(A != 0.0, axis=1)
    if np.any(b[zero] < -_ZERO_ROW_TOL):
        return None
    return sets.Polytope(A[~zero], b[~zero])


class QPFeasibility:
    """The controller's own QP (36) at given states (:func:`cmdlib.qp.make_qp_solver`), the independent check.

    ``slack="free"``: the controller's QP unchanged; ``"zero"``: without the slack columns. The
    backend is cold by default, so one answer never depends on the previous one.
    """

    def __init__(self, design, *, slack: str = "free", backend: str = "daqp-cold") -> None:
        self.design = design
        n = design.n_w if check_slack(slack) == "free" else design.w_s.start
        self._solver = qp.make_qp_solver(np.asarray(design.H)[:n, :n], np.asarray(design.F_w)[:, :n], backend=backend)

    def feasible(self, x: Any, reference: Any = None) -> bool:
        """Whether the QP at state ``x`` (8,) and preview ``reference`` (origin by default) has a solution;
        RuntimeError if the solver says neither ``"optimal"`` nor ``"infeasible"`` (no silent answer)."""
        d = self.design
        x = np.asarray(x, dtype=float)
        if x.shape != (N_X,):
            raise ValueError(f"x must have shape ({N_X},), got {x.shape}")
        r = _preview_vector(d, reference)
        sol = self._solver.solve(np.asarray(d.t) - np.asarray(d.F_x) @ x - np.asarray(d.F_r) @ r)
        if sol.status in ("optimal", "infeasible"):
            return sol.status == "optimal"
        raise RuntimeError(f"QP solve at x = {x.tolist()} ended with status {sol.status!r} ({sol.raw_status})")


@dataclass(frozen=True)
class ImpliedLimit:
    """The implied constraint (39) of one state: its feasible range with the others fixed at ``through``.

    ``lower``/``upper`` are ``-inf``/``+inf`` when unbounded (statuses ``"unbounded"``).
    """

    state: str
    lower: float
    upper: float
    status_lower: str
    status_upper: str
    slack: str
    through: tuple


def _lp(poly, c, what: str):
    res = poly.maximise(c)
    if res.status not in ("optimal", "unbounded"):
        raise RuntimeError(f"{what}: the QP is infeasible for every value (LP status {res.status!r})")
    return res


def implied_limit(design, state: str, *, through: Any = None, reference: Any = None,
                  slack: str = "free") -> ImpliedLimit:
    """Equation (39): ``max / min x_i`` over the QP's feasible set, other arguments as in :func:`feasibility_polyhedron`.

    E.g. the largest static lean (``state="theta_p"``). Raises RuntimeError if the QP is
    infeasible for every value of ``state`` or an LP fails.
    """
    what = f"implied_limit({state!r})"
    poly = feasibility_polyhedron(design, (state,), through=through, reference=reference, slack=slack)
    if poly is None:
        raise RuntimeError(f"{what}: the QP is infeasible for every value of {state}")
    ends = []
    for sign in (-1.0, 1.0):
        c = np.zeros(poly.dim)
        c[0] = sign
        ends.append(_lp(poly, c, what))
    fixed = tuple((n, v) for n, v in through_pairs(through) if n != state)
    return ImpliedLimit(state, float(-ends[0].value), float(ends[1].value), ends[0].status, ends[1].status,
                        slack, fixed)


@dataclass(frozen=True)
class StepTranslationLimit:
    """Largest feasible reference step from rest (Section III-D, :func:`max_step_translation`).

    ``preview``: the step has just entered the last preview block (True) or fills the window;
    ``value`` in m or rad, ``inf`` (``unbounded``) when every step is feasible.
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
    d = np.zeros((design.layout.n_r + 1, 3))
    d[-1 if preview else slice(None), STEP_AXES[axis]] = 1.0
    return d


def max_step_translation(design, axis: str = "y", *, preview: bool = True, x: Any = None,
                         slack: str = "free") -> StepTranslationLimit:
    """Largest reference step from ``x`` (8,) (rest by default) keeping the QP feasible: one exact LP.

    The preview is ``r = a d`` (``d`` from ``axis`` and ``preview``) and ``a`` is maximised subject
    to (38) with some ``w``; once the step is in the window the shifted solution stays feasible, so
    this first instant decides. Raises RuntimeError if the QP is infeasible at ``x`` for every step.
    """
    x0 = np.zeros(N_X) if x is None else np.asarray(x, dtype=float)
    if x0.shape != (N_X,):
        raise ValueError(f"x must have shape ({N_X},), got {x0.shape}")
    poly = feasibility_polyhedron(design, (), through=tuple(zip(STATE_NAMES, x0)), slack=slack,
                                  reference_direction=_step_direction(design, axis, preview))
    if poly is None:
        raise RuntimeError("max_step_translation: the QP is infeasible at x for every step")
    res = _lp(poly, np.eye(poly.dim)[0], "max_step_translation")
    return StepTranslationLimit(axis, bool(preview), float(res.value), res.status == "unbounded", res.status,
                                bool(design.layout.use_c_inf), slack, design.n_c)


def max_step_in_mas(design, axis: str = "y", *, preview: bool = True) -> float:
    """Largest step from rest the unconstrained law (32) takes without leaving the MAS (``w = 0`` feasible).

    A ratio test on ``F_r d a <= t``; ``inf`` if no row bounds it. The smallest of the step limits.
    """
    g = np.asarray(design.F_r) @ _step_direction(design, axis, preview).reshape(-1)
    t = np.asarray(design.t)
    pos = g > 1e-12 * max(1.0, float(np.abs(g).max()))
    return float(np.min(t[pos] / g[pos])) if np.any(pos) else math.inf


def max_step_translation_qp(design, axis: str = "y", *, preview: bool = True, slack: str = "free",
                            upper: float = 10.0, tol: float = 1e-6, backend: str = "daqp-cold") -> float:
    """The step of :func:`max_step_translation` checked by :func:`bisect` on ``[0, upper]`` with the QP itself.

    The feasible steps are an interval (convexity); returns the feasible end of the final bracket
    of width ``tol`` (``upper`` if feasible). Raises RuntimeError if the zero step is infeasible.
    """
    check = QPFeasibility(design, slack=slack, backend=backend)
    d = _step_direction(design, axis, preview)
    x0 = np.zeros(N_X)
    if not check.feasible(x0, np.zeros_like(d)):
        raise RuntimeError("max_step_translation_qp: the QP is infeasible at rest without a step")
    if check.feasible(x0, upper * d):
        return float(upper)
    return bisect(lambda a: check.feasible(x0, a * d), 0.0, float(upper), tol=tol)


def bisect(holds: Callable[[Any], bool], good, bad, *, tol: float = 0.0, scale: str = "linear"):
    """The one root search: narrow ``[good, bad]`` around the switch of a monotone predicate ``holds``.

    ``holds(good)`` is true and ``holds(bad)`` false (neither is evaluated); the midpoint (arithmetic,
    geometric or the floor of the mean for ``scale`` ``"linear"``, ``"log"``, ``"integer"``) replaces
    the end with its outcome until ``|good - bad| <= tol``, ``|log(good / bad)| <= log1p(tol)`` or the
    ends are adjacent integers. Returns the final ``good``.
    """
    while True:
        if scale == "integer":
            if abs(good - bad) <= 1:
                return good
            mid = (good + bad) // 2
        elif scale == "log":
            if abs(math.log(good / bad)) <= math.log1p(tol):
                return good
            mid = math.sqrt(good * bad)
        elif scale == "linear":
            if abs(good - bad) <= tol:
                return good
            mid = 0.5 * (good + bad)
        else:
            raise ValueError(f"scale must be 'linear', 'log' or 'integer', got {scale!r}")
        good, bad = (mid, bad) if holds(mid) else (good, mid)


def expected_set_covered(design, *, through: Any = None, slack: str = "free") -> bool:
    """Whether the QP is feasible on the whole expected violation set (Section III-H): the one coverage test.

    The box :data:`cmdlib.paper.EXPECTED_VIOLATION` (other states at ``through``) is covered iff its
    corners are (the set is convex): one exact LP per corner.
    """
    widths, base = dict(EXPECTED_VIOLATION), dict(through_pairs(through))
    names = list(widths)
    for signs in np.array(np.meshgrid(*[[-1.0, 1.0]] * len(names))).T.reshape(-1, len(names)):
        point = base | {n: s * widths[n] for n, s in zip(names, signs)}
        poly = feasibility_polyhedron(design, (), through=point, slack=slack)
        if poly is None:
            return False
        res = poly.maximise(np.zeros(poly.dim))
        if res.status == "infeasible":
            return False
        if res.status not in ("optimal", "unbounded"):
            raise RuntimeError(f"expected_set_covered: LP ended with status {res.status!r}")
    return True


def covers(settings: ControllerSettings, *, through: Any = None, slack: str = "free", model: Model | None = None,
           velocity: str = "box", design=None) -> bool:
    """:func:`expected_set_covered` of the design of ``settings`` (:func:`design_of`), cached on disk.

    ``design`` is that design if it is at hand (otherwise designed on a cache miss).
    """
    thr = through_pairs(through)

    def compute() -> bool:
        d = design_of(settings, model, velocity) if design is None else design
        return bool(expected_set_covered(d, through=thr, slack=slack))

    key = {"settings": settings, "through": thr, "slack": slack, "model": model, "velocity": velocity}
    return bool(cached(COVER_NAMESPACE, key, compute, version=code_version(sys.modules[__name__])))


def smallest_covering_n_c(figure: str = "fig5", *, through: Any = None, slack: str = "free", n_c_max: int = 24,
                          settings_for: Callable[[int], ControllerSettings] | None = None,
                          model: Model | None = None, velocity: str = "box") -> int | None:
    """Smallest n_c <= ``n_c_max`` whose MCAS covers the expected violation set (:func:`covers`), or None.

    The settings are ``settings_for(n_c)`` (default: :func:`figure_settings` of ``figure``); other
    arguments as in :func:`covers`. The figure horizons (:data:`cmdlib.paper.FIGURE_N_C`) and
    ``n_c_max`` bracket it, then :func:`bisect` (the MCAS grows with n_c: a longer horizon can
    repeat c_inf; checked by the tests and the n_c sweep).
    """
    if isinstance(n_c_max, bool) or int(n_c_max) != n_c_max or n_c_max < 1:
        raise ValueError(f"n_c_max must be an integer >= 1, got {n_c_max!r}")
    make = (lambda n: figure_settings(figure, n)) if settings_for is None else settings_for
    thr = through_pairs(through)

    def covered(n: int) -> bool:
        return covers(make(n), through=thr, slack=slack, model=model, velocity=velocity)

    lo = 0  # largest horizon known not to cover (0: none)
    for n in [k for k in FIGURE_N_C if k < n_c_max] + [int(n_c_max)]:
        if covered(n):
            return bisect(covered, n, lo, scale="integer")
        lo = n
    return None
