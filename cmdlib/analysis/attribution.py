r"""Why each paper number differs: the attribution study behind the scoreboard's "cause" column.

For every claim that cmdlib evaluates here
(:data:`cmdlib.analysis.attribution_factors.EVALUATED_CLAIMS`) and that does not reproduce with
the paper's settings on Table I, :func:`attribution_study` recomputes it

* one factor at a time (:func:`factor_variants`): the model (the authors' prototype parameters
  with and without their friction, Table I with the damping identified in
  :mod:`cmdlib.analysis.identification`), the limits (the authors' velocity octagon), the
  weights (R, the slack weights read in every other output order, the c_inf weight W), the
  authors' preview convention and the counting conventions of the counting claims;
* over the torque limit, by a root search (:func:`~cmdlib.analysis.attribution_factors.torque_search`);
* in the most plausible combination, the authors' committed configuration (:data:`COMBINATION`:
  their prototype model with its friction, their octagon, their preview convention).

:func:`attribution_rows` is the table (claim, paper, cmdlib, the factors that reproduce it and the
values they need, the evidence), :func:`claim_causes` the scoreboard's "cause" column; both are
computed from the study. The only ranking typed here is :data:`FAMILY_ORDER`, the order in which
reproducing factors are named. Nothing is tuned: every factor is a documented alternative (a value
of the authors' code, a reading of the paper's text, a counting convention) or the searched
torque limit, and the table says which.

:data:`AUTHOR_SCRIPT_FACTS` records what the authors' own scripts give on Table I values
(:func:`author_script_rows` sets cmdlib's numbers beside them): the implementation agrees, the
differences lie in settings and parameters.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import sys
import time
from dataclasses import dataclass
from types import MappingProxyType

from cmdlib.cache import clear_cache
from cmdlib.controller import fig5_settings, paper_settings
from cmdlib.model import OUTPUT_NAMES, PROTOTYPE_MODEL, PROTOTYPE_PARAMS, Model
from cmdlib.paper import AUTHOR_REPOSITORY, CLAIMS, FIG5, FIGURE_N_C, SIMULATION, PaperClaim

from . import fig14, identification
from .attribution_factors import (BASELINE, COUNTING, EVALUATED_CLAIMS, MAS_CLAIMS, Variant, affects, evaluate,
                                  torque_for_covering, torque_search, variant_design)
from .sections import SectionSpec, section_sweep

__all__ = [
    "AUTHOR_SCRIPT_FACTS", "FAMILY_ORDER", "PROTOTYPE_FRICTIONLESS", "COMBINATION", "ROWS_SWEEP_TORQUES",
    "slack_order_variants", "factor_variants", "FactorResult", "AttributionStudy", "attribution_study",
    "factor_rows", "search_rows", "combination_rows", "torque_ranges", "attribution_rows", "claim_causes", "rows_sweep",
    "covering_torque_rows", "author_script_rows", "CACHE_NAMESPACES", "rebuild_cache",
]

#: What the authors' own MATLAB scripts give when run on Table I values (repository
#: ``matthew-t-watson/CollinearMecanumDrive``): ``construct_mas.m`` for the MAS of Table I with box
#: limits; ``find_implied_theta_p_max_over_nc_vy_max.m`` for the Fig 5 section areas
#: (theta_p x v_y, rad m/s); their derivation gives cmdlib's linearisation. Also from their code:
#: the velocity limit is a 16-row octagon, the preview holds n_r blocks r_{k+1} .. r_{k+n_r}
#: (the paper's (18): n_r + 1), and ``get_simulation_controller.m`` sets ``cinf_weighting = 1e-12``.
AUTHOR_SCRIPT_FACTS = MappingProxyType({
    "mas_rows": MappingProxyType({"total": 442, "input": 304, "output": 138}),
    "fig5_areas": MappingProxyType({1: 3.2550, 2: 3.7036, 4: 4.5361, 8: 6.1182}),
    "velocity_rows": 16,
    "cinf_weighting": 1e-12,
    "source": f"{AUTHOR_REPOSITORY}: construct_mas.m, find_implied_theta_p_max_over_nc_vy_max.m, "
              "get_simulation_controller.m (run on Table I values)",
})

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
_W_FACTORS = (1e-2, 1e2)


def slack_order_variants() -> list[Variant]:
    """The slack weights read in every other output order (each distinct result once).

    cmdlib reads both weight vectors of the authors' code in the order (theta_p, v_x, v_y,
    phi_dot) of their slack masks; a variant reads them in the order ``O`` (the weight at
    position ``k`` belongs to output ``O[k]``).
    """
    base = paper_settings()
    seen = {(base.slack_weights_initial, base.slack_weights_shared)}
    out = []
    for order in itertools.permutations(range(len(OUTPUT_NAMES))):
        p = tuple(order.index(i) for i in range(len(order)))  # output i takes position p[i]
        v = Variant("slack weights in the order (" + ", ".join(OUTPUT_NAMES[i] for i in order) + ")", "weights",
                    changes=(("slack_order", p),))
        s = v.apply(base)
        key = (s.slack_weights_initial, s.slack_weights_shared)
        if key not in seen:
            seen.add(key)
            out.append(v)
    return out


def factor_variants(identified: Model | None = None) -> tuple[Variant, ...]:
    """The one-at-a-time factors of the study (module docstring), ``identified`` the damping model."""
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
            for k in _W_FACTORS]
    lit = AUTHOR_SCRIPT_FACTS["cinf_weighting"]
    out.append(Variant(f"W = {lit:g} (the authors' factor on the exact per-step cost)", "weights",
                       changes=(("c_inf_weight", lit),)))
    for claim, table in COUNTING.items():
        out += [Variant(f"counting: {label}", "counting", counting=label) for label in list(table)[1:]]
    return tuple(out)


# --------------------------------------------------------------------------- the study
@dataclass(frozen=True)
class FactorResult:
    """One claim under one factor.

    Attributes
    ----------
    claim, factor, family : str
    value : float or None
        None: not measurable (the run fell, no covering n_c up to the search limit).
    reproduces : bool
    by_construction : bool
        The factor cannot change this claim (:func:`~cmdlib.analysis.attribution_factors.affects`):
        the value is the baseline's without recomputation.
    """

    claim: str
    factor: str
    family: str
    value: float | None
    reproduces: bool
    by_construction: bool


@dataclass(frozen=True)
class AttributionStudy:
    """The study of :func:`attribution_study`.

    Attributes
    ----------
    baseline : dict
        claim -> cmdlib's value (Table I, the paper's settings).
    differing : tuple of str
        The claims whose baseline does not reproduce (the ones attributed).
    factors : tuple of FactorResult
    searches : dict
        Search label (``claim`` or ``"claim | counting"``) -> :class:`TorqueSearch`.
    combination : dict
        claim -> value under :data:`COMBINATION`.
    """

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
        if claim in COUNTING:
            for label in list(COUNTING[claim])[1:]:
                out[f"{claim} | {label}"] = torque_search(claim, Variant(label, "counting", counting=label))
    return out


def attribution_study(*, identified: bool = True, progress: bool = False) -> AttributionStudy:
    """Recompute every differing claim under every factor, the torque search and the combination.

    Every value comes from :func:`~cmdlib.analysis.attribution_factors.evaluate` (cached on disk,
    keyed by model, limits and settings), so a second call only reads the cache.

    Parameters
    ----------
    identified : bool
        Include Table I with the damping of :func:`cmdlib.analysis.identification.identified_model`.
    progress : bool
        tqdm progress bar over the claims.

    Returns
    -------
    AttributionStudy
    """
    baseline = {c: evaluate(c, BASELINE) for c in EVALUATED_CLAIMS}
    differing = tuple(c for c in EVALUATED_CLAIMS if not _agrees(c, baseline[c]))
    variants = factor_variants(identification.identified_model() if identified else None)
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
            value = evaluate(claim, v) if own else baseline[claim]
            results.append(FactorResult(claim, v.label, v.family, value, _agrees(claim, value), not own))
    return AttributionStudy(baseline=baseline, differing=differing, factors=tuple(results),
                            searches=_searches(differing),
                            combination={c: evaluate(c, COMBINATION) for c in differing})


# --------------------------------------------------------------------------- tables
def _fmt(claim: str, value: float | None) -> str:
    if value is None:
        return "n/a"
    unit = CLAIMS[claim].unit
    text = f"{value:.0f}" if float(value).is_integer() and claim in MAS_CLAIMS else f"{value:.3g}"
    return f"{text} {unit}".rstrip()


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
    """The one-at-a-time results as table rows (``claim`` None: every differing claim).

    Returns
    -------
    list of dict
        Keys ``claim``, ``factor``, ``family``, ``value``, ``reproduces`` ("**yes**" or ""),
        ``note`` ("by construction" where the factor cannot change the claim).
    """
    return [{"claim": r.claim, "factor": r.factor, "family": r.family, "value": _fmt(r.claim, r.value),
             "reproduces": "**yes**" if r.reproduces else "", "note": "by construction" if r.by_construction else ""}
            for r in study.factors if claim is None or r.claim == claim]


def search_rows(study: AttributionStudy) -> list[dict]:
    """The torque-limit searches as table rows.

    Returns
    -------
    list of dict
        Keys ``claim`` (with its counting convention), ``paper``, ``at tau_bar = nominal``,
        ``tau_bar needed (N m)`` (None: no torque in [nominal/8, 8 nominal] reproduces it),
        ``value there``, ``tau_bar for the printed value (N m)``, ``method``, ``evaluations``.
    """
    rows = []
    for label, s in study.searches.items():
        v0 = s.evaluations[0][1]
        rows.append({"claim": label, "paper": CLAIMS[s.claim].shown, "at tau_bar = nominal": _fmt(s.claim, v0),
                     "tau_bar needed (N m)": s.needed, "value there": _fmt(s.claim, s.value_needed),
                     "tau_bar for the printed value (N m)": s.exact, "method": s.method,
                     "evaluations": len(s.evaluations)})
    return rows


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
    """The attribution table: one row per differing claim.

    Returns
    -------
    list of dict
        Keys ``claim``, ``paper``, ``cmdlib (Table I)``, ``reproduced by`` (the factors, in
        :data:`FAMILY_ORDER`, or "not reproduced by any tested factor"), ``value it needs``
        (of the first factor) and ``evidence``.
    """
    rows = []
    for c in study.differing:
        found = _reproducing(study, c)
        rows.append({"claim": f"{CLAIMS[c].text} ({CLAIMS[c].section})", "paper": CLAIMS[c].shown,
                     "cmdlib (Table I)": _fmt(c, study.baseline[c]),
                     "reproduced by": "; ".join(f for _, f, _ in found) or "not reproduced by any tested factor",
                     "value it needs": found[0][2] if found else "", "evidence": _evidence(study, c)})
    return rows


def torque_ranges(study: AttributionStudy) -> list[dict]:
    """The torque limits at which each claim reproduces (the searches, cmdlib's counting), and their intersection.

    A search finds the edge nearest the paper's torque limit, so each range is a half-line.

    Returns
    -------
    list of dict
        Keys ``claim`` and ``reproduces for`` ("tau_bar <= x N m", "tau_bar >= x N m" or "no tau_bar
        in [a, b] N m"); the last row (``claim``: "together") holds the torque limits at which
        every claim with a range reproduces, or "none".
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
    together = "none" if lo > hi else " ".join(bounds)
    rows.append({"claim": "together (every claim with a range above)", "reproduces for": together})
    return rows


def claim_causes(study: AttributionStudy | None = None) -> dict:
    """The scoreboard's "cause" of every differing claim, from the study (computed, never typed).

    Returns
    -------
    dict
        claim key -> "<first reproducing factor> (<the value it needs>)" (with the number of
        further factors), or "not reproduced by any tested factor (nearest: <factor>, <value>)".
    """
    study = attribution_study() if study is None else study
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


# --------------------------------------------------------------------------- sweeps shown as figures
def _sweep_variants() -> dict:
    return {"Table I, box": BASELINE,
            "Table I, octagon": Variant("octagon", "limits", velocity="octagon"),
            "prototype, box": Variant("prototype", "model", PROTOTYPE_MODEL),
            "prototype, octagon": Variant("prototype, octagon", "limits", PROTOTYPE_MODEL, "octagon")}


def rows_sweep(torques=ROWS_SWEEP_TORQUES) -> list[dict]:
    """MAS output rows (and input rows) against the torque limit, per model and velocity limit.

    Returns
    -------
    list of dict
        Keys ``configuration``, ``tau_bar (N m)``, ``output rows``, ``input rows``.
    """
    rows = []
    for label, v in _sweep_variants().items():
        for tau in torques:
            vt = v.with_torque(float(tau))
            rows.append({"configuration": label, "tau_bar (N m)": float(tau),
                         "output rows": int(evaluate("mas_output_rows", vt)),
                         "input rows": int(evaluate("mas_output_rows", dataclasses.replace(vt, counting="input rows")))})
    return rows


def covering_torque_rows(n_c_values=FIGURE_N_C, *, models=("Table I, box", "prototype, box")) -> list[dict]:
    """The smallest torque limit at which each n_c covers the expected set (Fig 5 settings).

    Returns
    -------
    list of dict
        Keys ``configuration``, ``n_c``, ``smallest covering tau_bar (N m)`` (None above 0.8 N m).
    """
    variants = _sweep_variants()
    return [{"configuration": m, "n_c": int(n), "smallest covering tau_bar (N m)": torque_for_covering(n, variants[m])}
            for m in models for n in n_c_values]


def author_script_rows() -> list[dict]:
    """The authors' scripts on Table I values beside cmdlib's numbers (:data:`AUTHOR_SCRIPT_FACTS`).

    Returns
    -------
    list of dict
        Keys ``quantity``, ``authors' script``, ``cmdlib`` and ``cmdlib, n_r preview blocks``
        (the authors' preview convention, for the MAS rows).
    """
    facts = AUTHOR_SCRIPT_FACTS
    preview = Variant("preview", "convention", changes=(("preview", "authors"),))
    sizes = {}
    for name, v in (("cmdlib", BASELINE), ("cmdlib, n_r preview blocks", preview)):
        d = variant_design(v, paper_settings()).summary()
        sizes[name] = {"total": d["mas_rows"], "input": d["mas_input_rows"], "output": d["mas_output_rows"]}
    rows = [{"quantity": f"MAS rows, {part} (n_c = 10, box)", "authors' script": facts["mas_rows"][part],
             **{name: sizes[name][part] for name in sizes}} for part in ("total", "input", "output")]
    n_c = tuple(facts["fig5_areas"])
    areas = section_sweep([SectionSpec(fig5_settings(n)) for n in n_c], progress=False)
    for n, res in zip(n_c, areas):
        rows.append({"quantity": f"Fig 5 section area, n_c = {n} (rad m/s)", "authors' script": facts["fig5_areas"][n],
                     "cmdlib": round(float(res.section.area), 4), "cmdlib, n_r preview blocks": None})
    return rows


#: Cache namespaces of this study and of the identification (cleared by ``rebuild_cache(refresh=True)``).
CACHE_NAMESPACES = ("attribution-eval", "attribution-run", "attribution-cover", "identification-run",
                    "identification-study", "fig14-run")


def rebuild_cache(*, executor=None, progress: bool = True, refresh: bool = False) -> dict:
    """Compute every cached result of the chapter "Why the numbers differ" (``cache rebuild``).

    The identification and the Fig 14 comparison (:mod:`cmdlib.analysis.fig14`), the
    attribution study, the sweeps of its figures and the authors'-script comparison. Each result
    is keyed by its settings and code version, so existing entries are reused unless ``refresh``.

    Parameters
    ----------
    executor : concurrent.futures.Executor, optional
        Accepted for the interface of ``cache rebuild``; unused (the root searches are sequential
        and run in this process).
    progress : bool
        tqdm progress bar over the claims of the study.
    refresh : bool
        Clear :data:`CACHE_NAMESPACES` first (the MAS and sections caches are kept).

    Returns
    -------
    dict
        Sizes and the wall-clock time of each part, s.
    """
    if refresh:
        for namespace in CACHE_NAMESPACES:
            clear_cache(namespace)
    out = {}
    t0 = time.perf_counter()
    fig14.fig14_comparison(identification.identified_model())
    out["identification_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    study = attribution_study(progress=progress)
    out.update({"claims": len(study.differing), "factor_results": len(study.factors),
                "attribution_s": time.perf_counter() - t0})
    t0 = time.perf_counter()
    out["sweep_rows"] = len(rows_sweep()) + len(covering_torque_rows()) + len(author_script_rows())
    out["sweeps_s"] = time.perf_counter() - t0
    return out
