r"""Why each paper number differs: the attribution study behind the scoreboard's "cause" column.

Every claim the scoreboard's evaluator (:func:`cmdlib.analysis.scoreboard.evaluate`) measures under
a variant (:data:`STUDIED`) and that does not reproduce on the baseline is recomputed one factor at
a time (:func:`factor_variants`: the authors' prototype model with and without friction, Table I
with the identified damping of :mod:`cmdlib.analysis.identification`, the authors' velocity octagon,
the weights, the authors' preview convention, the counting conventions), over the torque limit by a
root search (:func:`torque_search`) and in the authors' committed configuration (:data:`COMBINATION`).
The table and the "cause" column are computed; the only ranking typed here is :data:`FAMILY_ORDER`.
Nothing is tuned: every factor is a documented alternative or the searched torque limit.

The whole study takes several CPU minutes from an empty cache, too long for a clean build, so what
the chapters show is kept as a committed snapshot (:func:`book_results`, ``data/studies/``): keyed by
the claims and factors it depends on, verified on load like every cache entry, and replayed in part
from the current code by ``tests/test_attribution.py``.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import sys
import time
from dataclasses import dataclass
from types import MappingProxyType

from scipy.optimize import brentq

from cmdlib.cache import clear_cache, code_version, snapshot
from cmdlib.controller import fig5_settings, paper_settings
from cmdlib.model import OUTPUT_NAMES, PROTOTYPE_MODEL, PROTOTYPE_PARAMS, Model
from cmdlib.paper import AUTHOR_REPOSITORY, CLAIMS, FIG5, FIGURE_N_C, SIMULATION, PaperClaim

from . import fig14, identification
from .feasibility import bisect, covers
from .scoreboard import (BASELINE, BASELINE_ONLY, COUNTING, RUN_CLAIMS, Variant, evaluate, steady_state_rows,
                         variant_design)
from .sections import SectionSpec, section_sweep

__all__ = ["AUTHOR_SCRIPT_FACTS", "FAMILY_ORDER", "PROTOTYPE_FRICTIONLESS", "COMBINATION", "ROWS_SWEEP_TORQUES",
           "STUDIED", "claim_value", "affects", "slack_order_variants", "factor_variants", "tolerance_edge",
           "TorqueSearch", "torque_search", "torque_for_covering", "FactorResult", "AttributionStudy",
           "attribution_study", "factor_rows", "search_rows", "combination_rows", "torque_ranges", "attribution_rows",
           "claim_causes", "rows_sweep", "covering_torque_rows", "author_script_rows", "steady_state_finding",
           "CACHE_NAMESPACES", "rebuild_cache", "BookResults", "book_results"]

#: What the authors' own MATLAB scripts give (repository ``matthew-t-watson/CollinearMecanumDrive``):
#: ``construct_mas.m`` for the MAS with box limits on Table I values and on their prototype parameters;
#: ``find_implied_theta_p_max_over_nc_vy_max.m`` for the Fig 5 section areas (theta_p x v_y, rad m/s)
#: on Table I. Also from their code: a 16-row velocity octagon, a preview of n_r blocks
#: r_{k+1} .. r_{k+n_r} (the paper's (18): n_r + 1), ``cinf_weighting = 1e-12``.
AUTHOR_SCRIPT_FACTS = MappingProxyType({
    "mas_rows": MappingProxyType({"total": 442, "input": 304, "output": 138}),
    "mas_rows_prototype": MappingProxyType({"total": 420, "input": 288, "output": 132}),
    "fig5_areas": MappingProxyType({1: 3.2550, 2: 3.7036, 4: 4.5361, 8: 6.1182}),
    "velocity_rows": 16, "cinf_weighting": 1e-12,
    "source": f"{AUTHOR_REPOSITORY}: construct_mas.m, find_implied_theta_p_max_over_nc_vy_max.m, "
              "get_simulation_controller.m (run on Table I values and the prototype parameters)"})

#: Order in which the factors that reproduce a claim are named (the first is the "cause"): a
#: counting convention changes no number of the design, the authors' committed model, limits and
#: preview are facts of their code, a weight reading is an interpretation, the torque limit a search.
FAMILY_ORDER = ("counting", "model", "limits", "convention", "weights", "torque", "combination")
#: The authors' prototype parameters without their friction.
PROTOTYPE_FRICTIONLESS = Model("prototype_frictionless", PROTOTYPE_PARAMS)
#: The most plausible combination: the configuration the authors committed.
COMBINATION = Variant("authors' committed configuration (prototype model with friction, octagon, n_r preview "
                      "blocks)", "combination", PROTOTYPE_MODEL, "octagon", (("preview", "authors"),))
#: Torque limits of the MAS-row sweep (N m): the paper's, halved, doubled and between.
ROWS_SWEEP_TORQUES = tuple(SIMULATION["torque"] * 2.0 ** (k / 2) for k in range(-2, 3))
#: The claims the study attributes: every number the evaluator measures under a variant.
STUDIED = tuple(k for k, c in CLAIMS.items() if c.value is not None and k not in BASELINE_ONLY)


def claim_value(claim: str, variant: Variant) -> float | None:
    """The number of ``claim`` under ``variant`` (:func:`cmdlib.analysis.scoreboard.evaluate`; None: not measurable)."""
    return evaluate(claim, variant).measured_value


def affects(claim: str, variant: Variant) -> bool:
    """Whether ``variant`` can change ``claim`` at all (else its value is the baseline's by construction).

    A claim not measured on a closed loop depends only on the MAS, the QP's constraints and, for a
    count, the counting convention (the slack weights and W enter only the QP's cost).
    """
    if variant.counting is not None:
        return claim in COUNTING and variant.counting in COUNTING[claim]
    return claim in RUN_CLAIMS or variant.changes_mas


def slack_order_variants() -> list[Variant]:
    """The slack weights read in every other output order (each distinct reading once).

    cmdlib reads both weight vectors of the authors' code in the order (theta_p, v_x, v_y, phi_dot)
    of their slack masks; a variant reads them in the order ``O`` (position ``k`` belongs to ``O[k]``).
    """
    base = paper_settings()
    seen = {(base.slack_weights_initial, base.slack_weights_shared)}
    out = []
    for order in itertools.permutations(range(len(OUTPUT_NAMES))):
        p = tuple(order.index(i) for i in range(len(order)))  # output i takes position p[i]
        v = Variant("slack weights in the order (" + ", ".join(OUTPUT_NAMES[i] for i in order) + ")", "weights",
                    changes=(("slack_order", p),))
        s = v.apply(base)
        if (s.slack_weights_initial, s.slack_weights_shared) not in seen:
            seen.add((s.slack_weights_initial, s.slack_weights_shared))
            out.append(v)
    return out


def factor_variants(identified: Model | None = None) -> tuple[Variant, ...]:
    """The one-at-a-time factors of the study (module docstring); ``identified``: the damping model."""
    w = SIMULATION["c_inf_weight"]
    out = [Variant("authors' prototype model (their parameters and viscous friction)", "model", PROTOTYPE_MODEL),
           Variant("authors' prototype parameters, no friction", "model", PROTOTYPE_FRICTIONLESS)]
    if identified is not None:
        out.append(Variant("Table I with the identified damping", "model", identified))
    out.append(Variant("authors' velocity octagon instead of the box", "limits", velocity="octagon"))
    out.append(Variant("authors' preview convention (n_r blocks: cmdlib n_r = n_c - 1)", "convention",
                       changes=(("preview", "authors"),)))
    out += [Variant(f"R = {FIG5['R']:g} I (the paper's text, Fig 5)", "weights", changes=(("R", FIG5["R"]),)),
            Variant(f"R = {SIMULATION['R']:g} I (the simulation figures)", "weights",
                    changes=(("R", SIMULATION["R"]),))]
    out += slack_order_variants()
    out += [Variant(f"W = {w * k:g} ({k:g} x cmdlib's)", "weights", changes=(("c_inf_weight", w * k),))
            for k in (1e-2, 1e2)]
    lit = AUTHOR_SCRIPT_FACTS["cinf_weighting"]
    out.append(Variant(f"W = {lit:g} (the authors' factor on the exact per-step cost)", "weights",
                       changes=(("c_inf_weight", lit),)))
    for table in COUNTING.values():
        out += [Variant(f"counting: {label}", "counting", counting=label) for label in list(table)[1:]]
    return tuple(out)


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

    ``nominal`` is the paper's torque limit and ``needed`` the one nearest it at which the claim
    reproduces (None: no tested torque does), with the claim's value there; ``exact`` is the torque
    at which the value equals the printed one (continuous claims, when bracketed); ``evaluations``
    holds every (torque, value), in order. Torques in N m.
    """

    claim: str
    nominal: float
    needed: float | None
    value_needed: float | None
    exact: float | None
    method: str
    evaluations: tuple


def _bracket(f, nominal: float, v0: float, target: float, span: int):
    """First torque nominal * 2^(+-k), k = 1..span, on the other side of ``target`` than ``v0``, and its neighbour."""
    sign0 = v0 > target
    for k in range(1, span + 1):
        for tau in (nominal * 2.0 ** k, nominal / 2.0 ** k):
            v = f(tau)
            if v is not None and (v > target) != sign0:
                return tau, (nominal * 2.0 ** (k - 1) if tau > nominal else nominal / 2.0 ** (k - 1))
    return None, None


class _Undefined(Exception):
    """A value the root search cannot use (the run fell, no covering n_c)."""


def _brentq(f, a: float, b: float, target: float, rtol: float) -> float | None:
    """``brentq`` in ``log tau`` on ``f(tau) - target`` over ``[a, b]`` (continuous claims); None if undefined."""
    def g(s: float) -> float:
        v = f(math.exp(s))
        if v is None:
            raise _Undefined
        return v - target

    try:
        return math.exp(brentq(g, math.log(min(a, b)), math.log(max(a, b)), rtol=rtol))
    except (_Undefined, ValueError):
        return None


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
            return _brentq(f, a, b, printed, rtol)
        tau *= step
        f(tau)
    return None


def torque_search(claim: str, variant: Variant = BASELINE, *, span: int = 3, rtol: float = 0.01) -> TorqueSearch:
    """The smallest change of the torque limit that makes ``claim`` reproduce.

    The values at ``tau_bar = nominal 2^(+-k)`` (``k = 1 .. span``, nearest first) bracket the crossing
    of the claim's tolerance edge (:func:`tolerance_edge`); ``brentq`` in ``log tau`` locates it for a
    continuous claim, :func:`cmdlib.analysis.feasibility.bisect` in ``log tau`` for a count, to
    ``rtol``. A continuous claim also gets the torque of its printed value when the evaluations bracket
    it. A count need not be monotone in the torque: this finds the crossing nearest the nominal.
    """
    pc = CLAIMS[claim]
    nominal = variant.apply(paper_settings()).limits.torque
    evals: list = []

    def f(tau: float) -> float | None:
        v = claim_value(claim, variant.with_torque(tau))
        evals.append((float(tau), v))
        return v

    v0 = f(nominal)
    integer = pc.unit == ""  # a count
    method = "bisection" if integer else "brentq"
    if v0 is None or pc.agrees(v0):
        return TorqueSearch(claim, nominal, nominal if v0 is not None else None, v0, None, method, tuple(evals))
    target = tolerance_edge(pc, v0)
    good, bad = _bracket(f, nominal, v0, target, span)
    if good is None:
        return TorqueSearch(claim, nominal, None, None, None, method, tuple(evals))
    root = None if integer else _brentq(f, good, bad, target, rtol)
    if root is not None:
        needed = root * (1 + rtol) ** (1 if good > bad else -1)  # just past the edge, on the reproducing side
    else:
        needed = bisect(lambda t: (v := f(t)) is not None and (v > target) != (v0 > target), good, bad, tol=rtol,
                        scale="log")
    value = f(needed)
    exact = None if integer else _printed_value_torque(f, evals, nominal, needed, pc.value, span, rtol)
    ok = value is not None and pc.agrees(value)
    return TorqueSearch(claim, nominal, float(needed) if ok else None, value, exact, method, tuple(evals))


def torque_for_covering(n_c: int, variant: Variant = BASELINE, *, lo: float = 0.0125, hi: float = 0.8,
                        rtol: float = 0.01) -> float | None:
    """Smallest torque limit in ``[lo, hi]`` at which the Fig 5 controller at ``n_c`` covers the expected set.

    Coverage grows with the torque limit (a larger ``f`` in (37) enlarges every set), so the
    covering torques are ``[tau*, inf)``: :func:`cmdlib.analysis.feasibility.bisect` in ``log tau``;
    None if ``hi`` does not cover, ``lo`` if ``lo`` already does.
    """
    def cov(tau: float) -> bool:
        return covers(variant.with_torque(tau).apply(fig5_settings(n_c)), model=variant.model,
                      velocity=variant.velocity)

    if not cov(hi):
        return None
    if cov(lo):
        return float(lo)
    return float(bisect(cov, hi, lo, tol=rtol, scale="log"))


@dataclass(frozen=True)
class FactorResult:
    """One claim under one factor: its value (None: not measurable), whether it reproduces, and whether the
    factor cannot change the claim (``by_construction``, :func:`affects`: the baseline's value)."""

    claim: str
    factor: str
    family: str
    value: float | None
    reproduces: bool
    by_construction: bool


@dataclass(frozen=True)
class AttributionStudy:
    """The study of :func:`attribution_study`: the baseline value of every studied claim, the claims that
    differ, the factor results, the torque searches (label ``claim`` or ``"claim | counting"``) and each
    differing claim's value under :data:`COMBINATION`."""

    baseline: dict
    differing: tuple
    factors: tuple
    searches: dict
    combination: dict

    def results(self, claim: str) -> list[FactorResult]:
        """The factor results of ``claim``."""
        return [r for r in self.factors if r.claim == claim]


def _agrees(claim: str, value: float | None) -> bool:
    return value is not None and CLAIMS[claim].agrees(value)


def _searches(differing) -> dict:
    out = {}
    for claim in differing:
        if claim == "dof_without_slack":
            continue  # 4 n_c + 4 does not depend on the MAS, so not on the torque limit
        out[claim] = torque_search(claim)
        for label in list(COUNTING.get(claim, ()))[1:]:
            out[f"{claim} | {label}"] = torque_search(claim, Variant(label, "counting", counting=label))
    return out


def attribution_study(*, progress: bool = False) -> AttributionStudy:
    """Recompute every differing claim under every factor (with Table I and the damping of
    :func:`cmdlib.analysis.identification.identified_model`), the torque searches and the combination.

    Every value comes from :func:`cmdlib.analysis.scoreboard.evaluate` (cached on disk), so a second
    call only reads the cache; ``progress`` shows a tqdm bar.
    """
    baseline = {c: claim_value(c, BASELINE) for c in STUDIED}
    differing = tuple(c for c in STUDIED if not _agrees(c, baseline[c]))
    variants = factor_variants(identification.identified_model())
    claims = differing
    if progress:
        from tqdm import tqdm
        claims = tqdm(differing, desc="attribution", file=sys.stderr)
    results = []
    for claim in claims:
        for v in variants:
            own = affects(claim, v)
            if v.counting is not None and not own:
                continue
            value = claim_value(claim, v) if own else baseline[claim]
            results.append(FactorResult(claim, v.label, v.family, value, _agrees(claim, value), not own))
    return AttributionStudy(baseline=baseline, differing=differing, factors=tuple(results),
                            searches=_searches(differing),
                            combination={c: claim_value(c, COMBINATION) for c in differing})


def _fmt(claim: str, value: float | None) -> str:
    if value is None:
        return "n/a"
    text = f"{value:.0f}" if float(value).is_integer() and claim not in RUN_CLAIMS else f"{value:.3g}"
    return f"{text} {CLAIMS[claim].unit}".rstrip()


def _distance(pc: PaperClaim, value: float | None) -> float:
    """How far ``value`` is from the paper's, in a scale-free way (log ratio; abs claims: in tolerances)."""
    if value is None:
        return math.inf
    kind, _, arg = pc.tolerance.partition(":")
    if kind == "abs":
        return abs(value - pc.value) / float(arg)
    if value <= 0 or pc.value <= 0:
        return math.inf
    return abs(math.log(value / pc.value))


def factor_rows(study: AttributionStudy, claim: str | None = None) -> list[dict]:
    """The one-at-a-time results (of ``claim``, default all): ``claim``, ``factor``, ``family``, ``value``,
    ``reproduces`` ("**yes**" or "") and ``note`` ("by construction" where the factor cannot change it)."""
    return [{"claim": r.claim, "factor": r.factor, "family": r.family, "value": _fmt(r.claim, r.value),
             "reproduces": "**yes**" if r.reproduces else "", "note": "by construction" if r.by_construction else ""}
            for r in study.factors if claim is None or r.claim == claim]


def search_rows(study: AttributionStudy) -> list[dict]:
    """The torque searches: ``claim`` (with its counting), ``paper``, ``at tau_bar = nominal``, ``tau_bar needed
    (N m)`` (None: none in [nominal/8, 8 nominal]), ``value there``, ``tau_bar for the printed value (N m)``,
    ``method``, ``evaluations``."""
    return [{"claim": label, "paper": CLAIMS[s.claim].shown, "at tau_bar = nominal": _fmt(s.claim, s.evaluations[0][1]),
             "tau_bar needed (N m)": s.needed, "value there": _fmt(s.claim, s.value_needed),
             "tau_bar for the printed value (N m)": s.exact, "method": s.method, "evaluations": len(s.evaluations)}
            for label, s in study.searches.items()]


def combination_rows(study: AttributionStudy) -> list[dict]:
    """Each differing claim under :data:`COMBINATION` beside the paper and cmdlib."""
    return [{"claim": c, "paper": CLAIMS[c].shown, "cmdlib (Table I)": _fmt(c, study.baseline[c]),
             "combination": _fmt(c, study.combination[c]),
             "reproduces": "**yes**" if _agrees(c, study.combination[c]) else ""} for c in study.differing]


def _reproducing(study: AttributionStudy, claim: str) -> list[tuple[str, str, str]]:
    """(family, factor, value text) of everything that reproduces ``claim``, in :data:`FAMILY_ORDER`."""
    found = [(r.family, r.factor, _fmt(claim, r.value)) for r in study.results(claim)
             if r.reproduces and not r.by_construction]
    for label, s in study.searches.items():
        if s.claim == claim and s.needed is not None:
            where = "<=" if s.needed < s.nominal else ">="
            extra = "" if label == claim else f" with {label.split(' | ', 1)[1]}"
            found.append(("torque", f"torque limit{extra}",
                          f"tau_bar {where} {s.needed:.3g} N m ({_fmt(claim, s.value_needed)})"))
    if _agrees(claim, study.combination.get(claim)):
        found.append(("combination", COMBINATION.label, _fmt(claim, study.combination[claim])))
    return sorted(found, key=lambda f: FAMILY_ORDER.index(f[0]))


def _evidence(study: AttributionStudy, claim: str) -> str:
    """The numbers behind a line: the models, the octagon, the preview, the nearest weight, the torque, the combination."""
    res = study.results(claim)
    parts = [f"{r.factor.split(' (')[0]}: {_fmt(claim, r.value)}" for r in res
             if r.family in ("model", "limits", "convention") and not r.by_construction]
    weights = [r for r in res if r.family == "weights" and not r.by_construction]
    if weights:
        best = min(weights, key=lambda r: _distance(CLAIMS[claim], r.value))
        parts.append(f"nearest weights, {best.factor}: {_fmt(claim, best.value)}")
    s = study.searches.get(claim)
    if s is not None:
        pts = {f"{t:.3g}": (t, v) for t, v in sorted(s.evaluations)}
        parts.append("tau_bar (N m) -> value: " + ", ".join(f"{k} -> {_fmt(claim, v)}" for k, (_, v) in pts.items()))
    parts.append(f"combination: {_fmt(claim, study.combination[claim])}")
    return "; ".join(parts)


def attribution_rows(study: AttributionStudy) -> list[dict]:
    """The attribution table, one row per differing claim: ``claim``, ``paper``, ``cmdlib (Table I)``,
    ``reproduced by`` (in :data:`FAMILY_ORDER`, or "not reproduced by any tested factor"), ``value it
    needs`` (of the first factor) and ``evidence``."""
    rows = []
    for c in study.differing:
        found = _reproducing(study, c)
        rows.append({"claim": f"{CLAIMS[c].text} ({CLAIMS[c].section})", "paper": CLAIMS[c].shown,
                     "cmdlib (Table I)": _fmt(c, study.baseline[c]),
                     "reproduced by": "; ".join(f for _, f, _ in found) or "not reproduced by any tested factor",
                     "value it needs": found[0][2] if found else "", "evidence": _evidence(study, c)})
    return rows


def torque_ranges(study: AttributionStudy) -> list[dict]:
    """The torque limits at which each claim reproduces (cmdlib's counting) and their intersection.

    Each search finds the edge nearest the paper's torque limit, so a range is a half-line. Rows
    ``claim``, ``reproduces for``; the last (``"together ..."``) is the intersection, or "none".
    """
    rows, lo, hi = [], 0.0, math.inf
    for label, s in study.searches.items():
        if " | " in label:
            continue
        if s.needed is None:
            taus = [t for t, _ in s.evaluations]
            text = f"no tau_bar in [{min(taus):.3g}, {max(taus):.3g}] N m"
        elif s.needed < s.nominal:
            text, hi = f"tau_bar <= {s.needed:.3g} N m", min(hi, s.needed)
        else:
            text, lo = f"tau_bar >= {s.needed:.3g} N m", max(lo, s.needed)
        rows.append({"claim": f"{CLAIMS[s.claim].text} ({CLAIMS[s.claim].section})", "reproduces for": text})
    bounds = ([f"{lo:.3g} N m <="] if lo > 0 else []) + ["tau_bar"] + ([f"<= {hi:.3g} N m"] if hi < math.inf else [])
    rows.append({"claim": "together (every claim with a range above)", "reproduces for": "none" if lo > hi
                 else " ".join(bounds)})
    return rows


def claim_causes(study: AttributionStudy | None = None) -> dict:
    """The scoreboard's "cause" of every differing claim of ``study`` (default: the snapshot's, :func:`book_results`): claim ->
    "<first reproducing factor> (<the value it needs>)" (and the number of further factors), or "not
    reproduced by any tested factor (nearest: <factor>, <value>)"."""
    study = book_results().study if study is None else study
    out = {}
    for c in study.differing:
        found = _reproducing(study, c)
        if found:
            more = f"; {len(found) - 1} more factor(s) in the attribution chapter" if len(found) > 1 else ""
            out[c] = f"{found[0][1]} ({found[0][2]}){more}"
        else:
            near = min((r for r in study.results(c) if not r.by_construction),
                       key=lambda r: _distance(CLAIMS[c], r.value), default=None)
            out[c] = "not reproduced by any tested factor" + (
                "" if near is None else f" (nearest: {near.factor}, {_fmt(c, near.value)})")
    return out


_SWEEP_VARIANTS = {"Table I, box": BASELINE, "Table I, octagon": Variant("octagon", "limits", velocity="octagon"),
                   "prototype, box": Variant("prototype", "model", PROTOTYPE_MODEL),
                   "prototype, octagon": Variant("prototype, octagon", "limits", PROTOTYPE_MODEL, "octagon")}


def rows_sweep(torques=ROWS_SWEEP_TORQUES) -> list[dict]:
    """MAS output and input rows against the torque limit, per model and velocity limit: rows
    ``configuration``, ``tau_bar (N m)``, ``output rows``, ``input rows``."""
    rows = []
    for label, v in _SWEEP_VARIANTS.items():
        for tau in torques:
            vt = v.with_torque(float(tau))
            rows.append({"configuration": label, "tau_bar (N m)": float(tau),
                         "output rows": int(claim_value("mas_output_rows", vt)),
                         "input rows": int(claim_value("mas_output_rows", dataclasses.replace(vt, counting="input rows")))})
    return rows


def covering_torque_rows(n_c_values=FIGURE_N_C, *, models=("Table I, box", "prototype, box")) -> list[dict]:
    """The smallest torque limit at which each n_c covers the expected set (Fig 5 settings): rows
    ``configuration``, ``n_c``, ``smallest covering tau_bar (N m)`` (None above 0.8 N m)."""
    return [{"configuration": m, "n_c": int(n), "smallest covering tau_bar (N m)": torque_for_covering(n, _SWEEP_VARIANTS[m])}
            for m in models for n in n_c_values]


_MODELS = {"Table I": ("mas_rows", BASELINE), "prototype": ("mas_rows_prototype", _SWEEP_VARIANTS["prototype, box"])}


def author_script_rows() -> list[dict]:
    """The authors' scripts beside cmdlib's numbers (:data:`AUTHOR_SCRIPT_FACTS`): rows ``quantity``, ``authors'
    script``, ``cmdlib``, ``cmdlib without the steady-state rows`` (:func:`cmdlib.analysis.scoreboard.steady_state_rows`)
    and ``cmdlib, n_r preview blocks`` (the authors' preview convention, Table I)."""
    facts = AUTHOR_SCRIPT_FACTS
    preview = variant_design(Variant("preview", "convention", changes=(("preview", "authors"),)),
                             paper_settings()).summary()
    rows = []
    for model, (fact, v) in _MODELS.items():
        ss = steady_state_rows(v)
        plain = {"input": ss["input"] - ss["steady_input"], "output": ss["output"] - ss["steady_output"]}
        plain["total"] = plain["input"] + plain["output"]
        full = {"input": ss["input"], "output": ss["output"], "total": ss["input"] + ss["output"]}
        for part in ("total", "input", "output"):
            rows.append({"quantity": f"MAS rows, {part} ({model}, n_c = 10, box)", "authors' script": facts[fact][part],
                         "cmdlib": full[part], "cmdlib without the steady-state rows": plain[part],
                         "cmdlib, n_r preview blocks": preview[f"mas_{part}_rows" if part != "total" else "mas_rows"]
                         if model == "Table I" else None})
    n_c = tuple(facts["fig5_areas"])
    areas = section_sweep([SectionSpec(fig5_settings(n)) for n in n_c], progress=False)
    for n, res in zip(n_c, areas):
        rows.append({"quantity": f"Fig 5 section area, n_c = {n} (rad m/s)", "authors' script": facts["fig5_areas"][n],
                     "cmdlib": round(float(res.section.area), 4), "cmdlib without the steady-state rows": None,
                     "cmdlib, n_r preview blocks": None})
    return rows


def steady_state_finding() -> str:
    """Whether the steady-state rows are the whole difference to the authors' MAS, in one computed sentence."""
    parts, whole = [], True
    for model, (fact, v) in _MODELS.items():
        ss, theirs = steady_state_rows(v), AUTHOR_SCRIPT_FACTS[fact]
        ours = (ss["input"] - ss["steady_input"], ss["output"] - ss["steady_output"])
        same = ss["plain"] and ours == (theirs["input"], theirs["output"])
        whole &= same
        parts.append(f"{model}: {ss['input']} input and {ss['output']} output rows, of which "
                     f"{ss['steady_input']} and {ss['steady_output']} steady-state rows; without them "
                     + ("the plain MAS" if ss["plain"] else "not the plain MAS")
                     + f" with {ours[0]} and {ours[1]} rows against the authors' {theirs['input']} and "
                       f"{theirs['output']}")
    verdict = "they are the whole difference" if whole else "they are not the whole difference"
    return "; ".join(parts) + f": {verdict}."


#: Version of the snapshot's format: raise it when :class:`BookResults` changes.
SNAPSHOT_VERSION = "1"


@dataclass(frozen=True)
class BookResults:
    """Everything the scoreboard's cause column and the chapter "Why the numbers differ" show."""

    study: AttributionStudy
    author_rows: list          # author_script_rows()
    steady_state: str          # steady_state_finding()
    rows_sweep: list           # rows_sweep()
    covering_rows: list        # covering_torque_rows()
    identification: identification.IdentificationStudy
    fig14_runs: dict           # fig14.fig14_comparison(identification.model)
    computed_with: str         # cmdlib.cache.code_version of this module when computed
    seconds: float             # wall-clock time of the computation


def _snapshot_settings() -> dict:
    facts = {k: {str(i): x for i, x in v.items()} if isinstance(v, MappingProxyType) else v
             for k, v in AUTHOR_SCRIPT_FACTS.items()}
    return {"claims": dict(CLAIMS), "studied": STUDIED, "author_facts": facts, "rows_sweep_torques": ROWS_SWEEP_TORQUES,
            "figure_n_c": FIGURE_N_C, "combination": COMBINATION, "frictionless": PROTOTYPE_FRICTIONLESS}


def _compute_book_results(progress: bool) -> BookResults:
    t0 = time.perf_counter()
    ident = identification.identification_study()
    runs = fig14.fig14_comparison(ident.model)
    return BookResults(study=attribution_study(progress=progress), author_rows=author_script_rows(),
                       steady_state=steady_state_finding(), rows_sweep=rows_sweep(),
                       covering_rows=covering_torque_rows(), identification=ident, fig14_runs=runs,
                       computed_with=code_version(sys.modules[__name__], fig14, identification),
                       seconds=time.perf_counter() - t0)


def book_results(*, refresh: bool = False, progress: bool = False, root=None) -> BookResults:
    """The attribution study and everything its chapter shows, from the committed snapshot.

    A :func:`cmdlib.cache.snapshot` keyed by the claims, the authors' facts and the factors'
    settings (``refresh=True``, or ``python -m cmdlib cache rebuild``, recomputes it); the tests
    replay parts of it from the current code.  ``computed_with`` records the code version that
    computed it.
    """
    return snapshot("attribution-book", _snapshot_settings(), lambda: _compute_book_results(progress),
                    version=SNAPSHOT_VERSION, refresh=refresh, root=root)


#: Cache namespaces of this study and of the identification (cleared by ``rebuild_cache(refresh=True)``).
CACHE_NAMESPACES = ("scoreboard-claim", "scoreboard-run", "scoreboard-steady-state", "identification-run",
                    "identification-study", "fig14-run")


def rebuild_cache(*, executor=None, progress: bool = True, refresh: bool = False) -> dict:
    """Recompute the committed snapshot of the chapter "Why the numbers differ" (:func:`book_results`;
    ``python -m cmdlib cache rebuild``).

    ``refresh`` clears :data:`CACHE_NAMESPACES` first (the MAS and the sections are kept), so every
    value is computed afresh; without it (``cache rebuild --missing-only``) a stored snapshot is
    read, not recomputed.  ``executor`` is accepted for the interface of ``cache rebuild`` and
    unused (the root searches are sequential). Returns sizes and the wall-clock time, s.
    """
    if refresh:
        for namespace in CACHE_NAMESPACES:
            clear_cache(namespace)
    t0 = time.perf_counter()
    book = book_results(refresh=refresh, progress=progress)
    return {"claims": len(book.study.differing), "factor_results": len(book.study.factors),
            "attribution_s": time.perf_counter() - t0}
