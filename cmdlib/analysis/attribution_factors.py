r"""The factors of the attribution study (:mod:`cmdlib.analysis.attribution`) and the claim evaluators.

A :class:`Variant` is one change of the reproduction's configuration: the robot model (used
both to design the controller and as the simulated plant, as in the authors' simulations), the
limits (the torque limit, the authors' velocity octagon instead of the box), the weights (R,
the slack weights and their ordering, the c_inf weight W), the preview convention of the
authors' code, or a counting convention.  :func:`evaluate` recomputes one claim of
:data:`cmdlib.paper.CLAIMS` under a variant (cached on disk), exactly as the scoreboard measures
it with the paper's settings; :func:`torque_search` finds the torque limit at which a claim starts
to reproduce (``scipy.optimize.brentq`` for a continuous claim, bisection for an integer-valued one).

The authors' velocity octagon is :func:`cmdlib.controller.polygon_design` (the controller layer).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from cmdlib import closedloop
from cmdlib.cache import cached, code_version
from cmdlib.closedloop import (cross_coupling_peak, get_scenario, mas_entry_time, scenario_settings, simulate,
                               stopping_distance_and_time)
from cmdlib.controller.design import MAS_SETTING_FIELDS
from cmdlib.controller import (ControllerSettings, DualModeMPC, design_controller, fig5_settings,
                               paper_settings, polygon_design)
from cmdlib.model import N_U, OUTPUT_NAMES, TABLE_I_MODEL, Model
from cmdlib.paper import CLAIMS, EXPECTED_VIOLATION, FIGURE_N_C, PaperClaim

from .feasibility import expected_set_covered, max_step_translation

__all__ = [
    "VELOCITY_LIMITS", "COUNTING", "Variant", "BASELINE", "variant_design",
    "MAS_CLAIMS", "RUN_CLAIMS", "EVALUATED_CLAIMS", "affects", "evaluate", "covering_n_c", "covered",
    "tolerance_edge", "TorqueSearch", "torque_search", "torque_for_covering",
]

#: Velocity limits a variant may use: the paper's box or the authors' octagon.
VELOCITY_LIMITS = ("box", "octagon")
#: Largest n_c the covering search tries (as :func:`cmdlib.analysis.feasibility.smallest_covering_n_c`).
N_C_MAX = 24
_NAMESPACE = "attribution"
_N_OUT = len(OUTPUT_NAMES)


def _version() -> str:
    return code_version(sys.modules[__name__], closedloop)


# --------------------------------------------------------------------------- counting conventions
def _output_pairs(design) -> int:
    row, step = np.asarray(design.mas.row), np.asarray(design.mas.step)
    out = row >= 2 * N_U
    return int(len({(int((r - 2 * N_U) % _N_OUT), int(s)) for r, s in zip(row[out], step[out])}))


def _base(design) -> int:
    return N_U * design.n_c + design.layout.n_cinf


#: Counting conventions of the counting claims: label -> count from a design. The first is cmdlib's.
COUNTING: dict[str, dict[str, Callable]] = {
    "mas_output_rows": {
        "output rows": lambda d: d.n_output_rows,
        "input rows": lambda d: int(np.count_nonzero(np.asarray(d.mas.row) < 2 * N_U)),
        "(output, step) pairs (upper and lower bound once)": _output_pairs,
        "output rows before the steady-state rows": lambda d: int(np.count_nonzero(
            (np.asarray(d.mas.row) >= 2 * N_U) & (np.asarray(d.mas.step) >= 0))),
    },
    "dof_without_slack": {
        "4 n_c + 4 (c_hat, c_inf)": _base,
        "4 n_c (c_hat only)": lambda d: N_U * d.n_c,
        "4 n_c + n_s (c_hat and the shared slacks, no c_inf)": lambda d: N_U * d.n_c + d.n_s,
        "4 n_c + 4 + n_s (every variable of the shared scheme)": lambda d: _base(d) + d.n_s,
        "4 (n_c + 1) + 4 (the n_c + 1 blocks printed in (19))": lambda d: N_U * (d.n_c + 1) + d.layout.n_cinf,
    },
    "dof_individual_slack": {
        "4 n_c + 4 + one slack per output row": lambda d: _base(d) + d.n_output_rows,
        "4 n_c + one slack per output row (no c_inf)": lambda d: N_U * d.n_c + d.n_output_rows,
        "4 n_c + n_s + one slack per output row (the 52 plus the rows)":
            lambda d: N_U * d.n_c + d.n_s + d.n_output_rows,
        "4 n_c + 4 + one slack per (output, step) pair": lambda d: _base(d) + _output_pairs(d),
    },
}


# --------------------------------------------------------------------------- variants
@dataclass(frozen=True)
class Variant:
    """One change of the configuration (module docstring).

    Parameters
    ----------
    label : str
        What changed, in words.
    family : str
        ``"baseline"``, ``"model"``, ``"limits"``, ``"weights"``, ``"convention"``, ``"counting"``
        or ``"combination"``.
    model : Model
        Design model and simulated plant (Table I by default).
    velocity : {"box", "octagon"}
    changes : tuple of (str, value)
        Settings changes, applied in order by :meth:`apply`: a :class:`ControllerSettings`
        field name with its value, ``("torque", tau)`` for the torque limit,
        ``("slack_order", p)`` to read both slack-weight vectors in the output order ``p``
        (output ``i`` gets the weight at position ``p[i]``), ``("preview", "authors")`` for the
        authors' ``n_r`` preview blocks (cmdlib's ``n_r = n_c - 1``).
    counting : str, optional
        A counting convention of :data:`COUNTING` (``None``: cmdlib's).
    """

    label: str
    family: str
    model: Model = TABLE_I_MODEL
    velocity: str = "box"
    changes: tuple = ()
    counting: str | None = None

    def __post_init__(self):
        if self.velocity not in VELOCITY_LIMITS:
            raise ValueError(f"velocity must be one of {VELOCITY_LIMITS}, got {self.velocity!r}")
        if not isinstance(self.model, Model):
            raise TypeError(f"model must be a cmdlib.model.Model, got {type(self.model).__name__}")
        object.__setattr__(self, "changes", tuple((str(k), v) for k, v in self.changes))

    def apply(self, settings: ControllerSettings) -> ControllerSettings:
        """``settings`` with :attr:`changes` applied."""
        s = settings
        for name, value in self.changes:
            if name == "torque":
                s = dataclasses.replace(s, limits=dataclasses.replace(s.limits, torque=value))
            elif name == "slack_order":
                s = dataclasses.replace(s, slack_weights_initial=tuple(s.slack_weights_initial[i] for i in value),
                                        slack_weights_shared=tuple(s.slack_weights_shared[i] for i in value))
            elif name == "preview":
                s = dataclasses.replace(s, n_r=s.n_c - 1)
            else:
                s = dataclasses.replace(s, **{name: value})
        return s

    def with_torque(self, tau: float) -> "Variant":
        """This variant with the torque limit ``tau`` (N m) added to its changes."""
        return dataclasses.replace(self, label=f"{self.label}, tau_bar = {tau:.4g} N m",
                                   changes=self.changes + (("torque", float(tau)),))

    @property
    def changes_mas(self) -> bool:
        """Whether the variant can change the MAS (38): its model, velocity limits or a MAS setting."""
        fields = set(MAS_SETTING_FIELDS) | {"torque", "preview", "n_r"}
        return (self.model != TABLE_I_MODEL or self.velocity != "box"
                or any(name in fields for name, _ in self.changes))


#: The reproduction's configuration: Table I, the paper's box limits, the settings of cmdlib.paper.
BASELINE = Variant("cmdlib (Table I, paper settings)", "baseline")


@functools.lru_cache(maxsize=32)
def _design(model: Model, velocity: str, settings: ControllerSettings):
    return polygon_design(settings, model) if velocity == "octagon" else design_controller(settings, model)


def variant_design(variant: Variant, settings: ControllerSettings):
    """The design of ``variant.apply(settings)`` on the variant's model and velocity limits (memoised)."""
    return _design(variant.model, variant.velocity, variant.apply(settings))


def _config(variant: Variant, settings: ControllerSettings) -> dict:
    """What a result under ``variant`` depends on (the cache key): model, velocity limits, applied settings."""
    return {"model": variant.model, "velocity": variant.velocity, "settings": variant.apply(settings)}


# --------------------------------------------------------------------------- claim evaluators
def _count(claim: str, variant: Variant) -> float:
    table = COUNTING[claim]
    label = next(iter(table)) if variant.counting is None else variant.counting
    if label not in table:
        raise ValueError(f"counting for {claim!r} must be one of {list(table)}, got {label!r}")
    return float(table[label](variant_design(variant, paper_settings())))


def _step_without_cinf(variant: Variant) -> float:
    d = variant_design(variant, dataclasses.replace(paper_settings(), use_c_inf=False))
    return min(max_step_translation(d, ax, slack="zero").value for ax in ("y", "x"))


def covered(variant: Variant, n_c: int) -> bool:
    """Whether the Fig 5 controller at ``n_c`` under ``variant`` covers the expected violation set (cached)."""
    def compute() -> bool:
        return bool(expected_set_covered(variant_design(variant, fig5_settings(n_c)), slack="free"))

    key = {**_config(variant, fig5_settings(n_c)), "expected": dict(EXPECTED_VIOLATION)}
    return bool(cached(f"{_NAMESPACE}-cover", key, compute, version=_version()))


def covering_n_c(variant: Variant, n_c_max: int = N_C_MAX) -> int | None:
    """Smallest n_c whose MCAS covers the expected set (Fig 5 settings under ``variant``); None beyond ``n_c_max``.

    The figure horizons bracket it, then bisection (coverage grows with n_c), as
    :func:`cmdlib.analysis.feasibility.smallest_covering_n_c`.
    """
    lo, hi = 0, None
    for n in [k for k in FIGURE_N_C if k < n_c_max] + [n_c_max]:
        if covered(variant, n):
            hi = n
            break
        lo = n
    if hi is None:
        return None
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if covered(variant, mid) else (mid, hi)
    return hi


_RUNS = {"regulation-vy1": ("stopping_distance", "mas_entry_time"), "figure8": ("cross_coupling",),
         "disturbance-vy": ("fig9_overshoot",)}


def _run_metrics(scenario: str, variant: Variant) -> dict:
    """The closed-loop measurements of one scenario under ``variant`` (model as plant), cached."""
    def compute() -> dict:
        sc = get_scenario(scenario)
        design = variant_design(variant, scenario_settings(scenario))
        res = simulate(DualModeMPC(design), sc.initial_state(), sc.make_reference(design.settings.Ts), sc.duration,
                       params=variant.model, name=scenario)
        if res.fall_time is not None:
            return {"fell": True}
        stop = stopping_distance_and_time(res) if scenario != "figure8" else None
        return {"fell": False, "stopping_distance": None if stop is None else stop.stopping_distance,
                "mas_entry_time": mas_entry_time(res), "fig9_overshoot": None if stop is None else stop.return_overshoot,
                "cross_coupling": cross_coupling_peak(res), "qp_failures": int(np.sum(~np.asarray(res.success)))}

    key = {"scenario": scenario, **_config(variant, scenario_settings(scenario))}
    return cached(f"{_NAMESPACE}-run", key, compute, version=_version())


#: Claims computed from the MAS and the QP (weights outside MAS_SETTING_FIELDS cannot change them).
MAS_CLAIMS = ("mas_output_rows", "dof_without_slack", "dof_individual_slack", "step_without_cinf", "fig5_min_nc")
#: Claims measured on closed-loop runs: claim -> scenario.
RUN_CLAIMS = {claim: sc for sc, claims in _RUNS.items() for claim in claims}
#: Every claim :func:`evaluate` knows.
EVALUATED_CLAIMS = MAS_CLAIMS + tuple(RUN_CLAIMS)


def affects(claim: str, variant: Variant) -> bool:
    """Whether ``variant`` can change ``claim`` at all (else its value is the baseline's by construction).

    A MAS claim depends only on the model, the velocity limits, the fields of
    :data:`cmdlib.controller.design.MAS_SETTING_FIELDS` (with the torque limit and the preview) and,
    for a counting claim, the counting convention; the slack weights and W enter only the QP's
    cost. The counting of :data:`COUNTING` applies only to its claims.
    """
    if variant.counting is not None:
        return claim in COUNTING and variant.counting in COUNTING[claim]
    if claim in MAS_CLAIMS:
        return variant.changes_mas
    return True


def evaluate(claim: str, variant: Variant) -> float | None:
    """The value of ``claim`` under ``variant``, measured as the scoreboard measures it (cached on disk).

    Returns
    -------
    float or None
        None where the run fell or the quantity does not exist (no crossing, no MAS entry,
        no covering n_c up to :data:`N_C_MAX`).
    """
    if claim not in EVALUATED_CLAIMS:
        raise ValueError(f"claim must be one of {EVALUATED_CLAIMS}, got {claim!r}")
    if claim in RUN_CLAIMS:
        value = _run_metrics(RUN_CLAIMS[claim], variant).get(claim)
        return None if value is None else float(value)

    def compute():
        if claim in COUNTING:
            return _count(claim, variant)
        if claim == "step_without_cinf":
            return _step_without_cinf(variant)
        n = covering_n_c(variant)
        return None if n is None else float(n)

    base = {"step_without_cinf": dataclasses.replace(paper_settings(), use_c_inf=False),
            "fig5_min_nc": fig5_settings(int(CLAIMS["fig5_min_nc"].value))}.get(claim, paper_settings())
    key = {"claim": claim, "counting": variant.counting, **_config(variant, base)}
    return cached(f"{_NAMESPACE}-eval", key, compute, version=_version())


# --------------------------------------------------------------------------- root search over the torque limit
def tolerance_edge(claim: PaperClaim, value: float) -> float:
    """The edge of the claim's tolerance band on the side of ``value`` (the target of a search)."""
    kind, _, arg = claim.tolerance.partition(":")
    p = float(claim.value)
    above = value > p
    if kind == "rel":
        return p * (1 + float(arg)) if above else p * (1 - float(arg))
    if kind == "factor":
        return p * float(arg) if above else p / float(arg)
    if kind == "abs":
        return p + float(arg) if above else p - float(arg)
    if kind == "exact":
        return p
    raise ValueError(f"claim {claim.key!r} ({claim.tolerance}) has no tolerance band to search")


@dataclass(frozen=True)
class TorqueSearch:
    """The torque limit at which a claim starts to reproduce (:func:`torque_search`).

    Attributes
    ----------
    claim : str
    nominal : float
        The paper's torque limit, N m.
    needed : float or None
        The torque limit nearest the nominal at which the claim reproduces (the edge of the
        reproducing range); None if no tested torque reproduces it.
    value_needed : float or None
        The claim's value at ``needed``.
    exact : float or None
        The torque limit at which the value equals the printed one (continuous claims,
        ``brentq``); None if not bracketed or integer-valued.
    method : str
        ``"brentq"`` or ``"bisection"``.
    evaluations : tuple of (float, float or None)
        Every (torque, value) evaluated, in order.
    """

    claim: str
    nominal: float
    needed: float | None
    value_needed: float | None
    exact: float | None
    method: str
    evaluations: tuple


def _bracket(f, nominal: float, v0: float, target: float, span: int):
    """First torque nominal * 2^(+-k), k = 1..span, on the other side of ``target`` than ``v0``."""
    sign0 = v0 > target
    for k in range(1, span + 1):
        for tau in (nominal * 2.0 ** k, nominal / 2.0 ** k):
            v = f(tau)
            if v is not None and (v > target) != sign0:
                return tau, (nominal * 2.0 ** (k - 1) if tau > nominal else nominal / 2.0 ** (k - 1))
    return None, None


class _Undefined(Exception):
    """A value the root search cannot use (the run fell, no covering n_c)."""


def _root(f, a: float, b: float, target: float, rtol: float) -> float | None:
    """``brentq`` in ``log tau`` on ``f(tau) - target`` over ``[a, b]``; None if a value is undefined."""
    def g(s: float) -> float:
        v = f(math.exp(s))
        if v is None:
            raise _Undefined
        return v - target

    try:
        return math.exp(brentq(g, math.log(min(a, b)), math.log(max(a, b)), rtol=rtol))
    except (_Undefined, ValueError):
        return None


def _locate(f, good: float, bad: float, target: float, above: bool, integer: bool, rtol: float) -> float:
    """The reproducing end of the crossing of ``target`` between ``bad`` (side ``above``) and ``good``."""
    root = None if integer else _root(f, good, bad, target, rtol)
    if root is not None:
        return root * (1 + rtol) ** (1 if good > bad else -1)  # just past the edge, on the reproducing side
    while abs(math.log(good / bad)) > math.log1p(rtol):
        mid = math.sqrt(good * bad)
        v = f(mid)
        good, bad = (mid, bad) if v is not None and (v > target) != above else (good, mid)
    return good


def _printed_value_torque(f, evals: list, nominal: float, needed: float, printed: float, span: int,
                          rtol: float) -> float | None:
    """The torque at which the value equals the printed one: bracketed from the evaluations, extended from
    ``needed`` away from the nominal by factors of 2 (at most ``span``), then ``brentq``."""
    step = 2.0 if needed > nominal else 0.5
    tau = needed
    for _ in range(span + 1):
        pts = sorted((t, v) for t, v in evals if v is not None)
        pairs = [(a, b) for a, b in zip(pts, pts[1:]) if (a[1] - printed) * (b[1] - printed) < 0]
        if pairs:
            (a, _), (b, _) = min(pairs, key=lambda p: abs(math.log(p[0][0] / nominal)))
            return _root(f, a, b, printed, rtol)
        tau *= step
        f(tau)
    return None


def torque_search(claim: str, variant: Variant = BASELINE, *, span: int = 3, rtol: float = 0.01) -> TorqueSearch:
    """The smallest change of the torque limit that makes ``claim`` reproduce, by a root search.

    The value at ``tau_bar = nominal 2^(+-k)`` (``k = 1 .. span``, nearest first) brackets the
    crossing of the claim's tolerance edge (:func:`tolerance_edge`); then ``brentq`` (in
    ``log tau``) on ``value(tau) - edge`` for a continuous claim, or bisection in ``log tau`` on
    an integer-valued one, locates it to ``rtol``. A continuous claim also gets the torque at
    which it equals the printed value, when the evaluations bracket it. A count need not be
    monotone in the torque; the search finds the crossing nearest the nominal of those it brackets.
    """
    pc = CLAIMS[claim]
    nominal = variant.apply(paper_settings()).limits.torque
    evals: list = []

    def f(tau: float) -> float | None:
        v = evaluate(claim, variant.with_torque(tau))
        evals.append((float(tau), v))
        return v

    v0 = f(nominal)
    integer = claim in MAS_CLAIMS and claim != "step_without_cinf"
    method = "bisection" if integer else "brentq"
    if v0 is None or pc.agrees(v0):
        return TorqueSearch(claim, nominal, nominal if v0 is not None else None, v0, None, method, tuple(evals))
    target = tolerance_edge(pc, v0)
    good, bad = _bracket(f, nominal, v0, target, span)
    if good is None:
        return TorqueSearch(claim, nominal, None, None, None, method, tuple(evals))
    needed = _locate(f, good, bad, target, v0 > target, integer, rtol)
    value = f(needed)
    exact = None if integer else _printed_value_torque(f, evals, nominal, needed, pc.value, span, rtol)
    ok = value is not None and pc.agrees(value)
    return TorqueSearch(claim, nominal, float(needed) if ok else None, value, exact, method, tuple(evals))


def torque_for_covering(n_c: int, variant: Variant = BASELINE, *, lo: float = 0.0125, hi: float = 0.8,
                        rtol: float = 0.01) -> float | None:
    """Smallest torque limit at which the Fig 5 controller at ``n_c`` covers the expected set (bisection).

    Coverage grows with the torque limit (a larger ``f`` in (37) enlarges every set), so the
    covering torques form an interval ``[tau*, inf)``; None if ``hi`` does not cover, ``lo`` if
    ``lo`` already does.
    """
    def cov(tau: float) -> bool:
        return covered(variant.with_torque(tau), n_c)

    if not cov(hi):
        return None
    if cov(lo):
        return float(lo)
    while math.log(hi / lo) > math.log1p(rtol):
        mid = math.sqrt(lo * hi)
        lo, hi = (lo, mid) if cov(mid) else (mid, hi)
    return float(hi)
