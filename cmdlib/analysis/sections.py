"""Sweeps and tables of the MCAS sections (Figs 5-6, Sections III-D, III-H), cached on disk.

The unit of work is a :class:`SectionSpec` (settings, two axes, fixed states, slack handling,
tolerance); :func:`compute_section` designs the controller and computes its section
(:func:`cmdlib.analysis.mcas.mcas_section`) with the design statistics, and :func:`section_sweep`
maps it over many specs through :func:`cmdlib.analysis.sweep.run_sweep` (parallel, cached); the
figures, the one-parameter sweeps and the tables of the Section III-D/G/H chapter are built on it.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from cmdlib.analysis import mcas
from cmdlib.analysis.feasibility import (COVER_NAMESPACE, FIGURES, SLACK_MODES, check_slack, covers,
                                         figure_settings, implied_limit, max_step_in_mas, max_step_translation,
                                         max_step_translation_qp, smallest_covering_n_c, state_index, through_pairs)
from cmdlib.analysis.mcas import MCASSection, box_coverage, mcas_section
from cmdlib.analysis.ni_study import ni_comparison
from cmdlib.analysis.sweep import SweepResult, run_sweep
from cmdlib.cache import clear_cache, code_version
from cmdlib.controller import ControllerSettings, design_controller, fig5_settings
from cmdlib.model import STATE_NAMES
from cmdlib.paper import EXPECTED_VIOLATION, FIGURE_N_C, SECTION_THROUGH_THETA_P_DOT

__all__ = ["SWEEPS", "SWEEP_DEFAULTS", "HATCHED", "SectionSpec", "section_pair", "SectionResult", "compute_section",
           "section_sweep", "figure_section_specs", "FigureSections", "figure_sections", "sweep_specs",
           "parameter_sweeps", "sweep_table", "sweep_rows", "step_translation_table", "implied_limit_table",
           "covering_table", "section_report", "rebuild_cache"]

#: Default values of each sweep of :func:`sweep_specs` (our choices around the paper's settings).
SWEEP_DEFAULTS = {"n_c": (1, 2, 4, 6, 8, 10, 12, 16), "Q_theta_p_dot": (0.0, 1e-3, 3e-3, 1e-2, 3e-2, 1e-1),
                  "Q_theta_p": (0.0, 0.01, 0.1, 1.0), "Q_y": (0.1, 0.3, 1.0, 3.0), "R": (0.05, 0.1, 0.2, 0.5, 1.0)}
#: The sweeps of the Section III-D/G/H chapter (parameters of :func:`sweep_specs`).
SWEEPS = ("n_c", "Q_y", "Q_theta_p", "Q_theta_p_dot", "R")
_SWEEP_BASE_N_C = 4  # horizon of the base settings of the Q and R sweeps
_NS_SECTION = "feasibility-section"
_NS_COVER = "feasibility-cover"
#: The fixed state of the hatched sections of Figs 5-6.
HATCHED = (("theta_p_dot", float(SECTION_THROUGH_THETA_P_DOT)),)


def _version() -> str:
    return code_version(sys.modules[__name__], mcas)


def _through_text(pairs: Sequence[tuple[str, float]]) -> str:
    return ", ".join(f"{n} = {v:g}" for n, v in pairs) or "origin"


@dataclass(frozen=True)
class SectionSpec:
    """Everything one cached section depends on: settings, two axes, fixed states (stored as sorted
    pairs), slack handling and the polygon tolerance (scaled units, :func:`cmdlib.analysis.mcas.mcas_section`)."""

    settings: Any
    axes: tuple = ("v_y", "theta_p")
    through: Any = ()
    slack: str = "free"
    tol: float = 1e-4

    def __post_init__(self) -> None:
        if not isinstance(self.settings, ControllerSettings):
            raise ValueError(f"settings must be a ControllerSettings, got {type(self.settings).__name__}")
        axes = tuple(self.axes)
        if len(axes) != 2 or axes[0] == axes[1]:
            raise ValueError(f"axes must be two distinct state names, got {self.axes!r}")
        for a in axes:
            state_index(a, "axes")
        thr = through_pairs(self.through)
        if any(n in axes for n, _ in thr):
            raise ValueError(f"through must not fix a section axis {axes}, got {thr!r}")
        check_slack(self.slack)
        if not (math.isfinite(float(self.tol)) and float(self.tol) > 0):
            raise ValueError(f"tol must be > 0, got {self.tol!r}")
        for name, value in (("axes", axes), ("through", thr), ("tol", float(self.tol))):
            object.__setattr__(self, name, value)


def section_pair(settings: ControllerSettings, slack: str = "free") -> list[SectionSpec]:
    """The two sections of Figs 5-6 for one design: through the origin, then through :data:`HATCHED`."""
    return [SectionSpec(settings, slack=slack), SectionSpec(settings, through=HATCHED, slack=slack)]


@dataclass(frozen=True, eq=False)
class SectionResult:
    """A section with the design statistics of the sweep tables (:func:`compute_section`).

    ``coverage`` is the fraction of the expected violation box inside the polygon and ``covers``
    whether all of it is feasible (exact), for (v_y, theta_p) sections (else NaN and None);
    ``mas_build_time_s`` is the MAS's own build time (also when read from the cache).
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
        """One row of a sweep table: the settings, the section's size and the design's."""
        s = self.spec.settings
        return {"n_c": s.n_c, **{f"Q_{name}": q for name, q in zip(STATE_NAMES, s.Q)}, "R": s.R[0][0],
                "through": _through_text(self.spec.through), "n_vertices": int(self.section.vertices.shape[0]),
                "area": self.section.area, "coverage": self.coverage, "covers": self.covers,
                "mas_rows": self.mas_rows, "mas_output_rows": self.mas_output_rows, "n_s": self.n_s,
                "dof": self.dof, "mas_build_time_s": self.mas_build_time_s, "n_lps": self.section.n_lps,
                "section_time_s": self.section.time_s}


def compute_section(spec: SectionSpec) -> SectionResult:
    """Design the controller of ``spec.settings`` and compute its section (the unit of work of the sweeps)."""
    t0 = time.perf_counter()
    design = design_controller(spec.settings)
    t_design = time.perf_counter() - t0
    sec = mcas_section(design, spec.axes, through=spec.through, slack=spec.slack, tol=spec.tol)
    box_axes = spec.axes == ("v_y", "theta_p")
    coverage = box_coverage(sec.vertices, (EXPECTED_VIOLATION["v_y"], EXPECTED_VIOLATION["theta_p"])) \
        if box_axes else math.nan
    covered = covers(spec.settings, through=spec.through, slack=spec.slack, design=design) if box_axes else None
    summary = design.summary()
    return SectionResult(
        spec=spec, section=sec, coverage=coverage, covers=covered, mas_rows=int(summary["mas_rows"]),
        mas_output_rows=int(summary["mas_output_rows"]), n_s=int(design.n_s), dof=int(design.dof),
        mas_build_time_s=float(summary["mas_build_time_s"]), design_time_s=t_design)


def section_sweep(specs: Sequence[SectionSpec], *, executor: Any = None, max_workers: int | None = None,
                  progress: bool = True, refresh: bool = False) -> SweepResult:
    """The sections of many specs, in parallel and cached (:func:`cmdlib.analysis.sweep.run_sweep` and its
    arguments); :class:`SectionResult` values in the order of ``specs``."""
    return run_sweep(compute_section, list(specs), executor=executor, max_workers=max_workers, progress=progress,
                     cache_namespace=_NS_SECTION, version=_version(), refresh=refresh, desc="MCAS sections")


def figure_section_specs(figure: str, n_c_values: Sequence[int] = FIGURE_N_C, *,
                         slack: str = "free") -> list[SectionSpec]:
    """The :func:`section_pair` of Fig 5 or Fig 6 (``"fig5"``, ``"fig6"``) at each horizon."""
    return [spec for n in n_c_values for spec in section_pair(figure_settings(figure, n), slack)]


@dataclass(frozen=True, eq=False)
class FigureSections:
    """The sections of Figs 5-6 (:func:`figure_sections`): per figure one result per horizon ``n_c``,
    through the origin and through :data:`HATCHED`, and the sweep that produced them."""

    n_c: tuple
    origin: Mapping[str, tuple]
    through: Mapping[str, tuple]
    sweep: SweepResult

    @property
    def labels(self) -> list[str]:
        """Legend labels of the horizons."""
        return [str(n) for n in self.n_c]

    def sections(self, figure: str, *, hatched: bool = False) -> list[MCASSection]:
        """The polygons of one figure, one per horizon (``hatched``: the through sections)."""
        return [r.section for r in (self.through if hatched else self.origin)[figure]]

    def section_at(self, figure: str, n_c: int) -> MCASSection:
        """The section through the origin of ``figure`` at horizon ``n_c``."""
        if n_c not in self.n_c:
            raise ValueError(f"n_c must be one of {self.n_c}, got {n_c!r}")
        return self.origin[figure][self.n_c.index(n_c)].section

    def rows(self, columns: Sequence[str] | None = None) -> list[dict]:
        """Sweep-table rows of every figure (a ``figure`` column first), origin then through per n_c."""
        out = []
        for figure in self.origin:
            results = [r for pair in zip(self.origin[figure], self.through[figure]) for r in pair]
            out += [{"figure": figure} | row for row in sweep_table(results, columns)]
        return out


def figure_sections(figures: Sequence[str] = FIGURES, n_c_values: Sequence[int] = FIGURE_N_C, *,
                    executor: Any = None, max_workers: int | None = None, progress: bool = True,
                    refresh: bool = False) -> FigureSections:
    """The sections of Figs 5-6 (:func:`figure_section_specs`) as one sweep (``run_sweep``'s arguments)."""
    n_c_values = tuple(int(n) for n in n_c_values)
    specs = [spec for f in figures for spec in figure_section_specs(f, n_c_values)]
    sweep = section_sweep(specs, executor=executor, max_workers=max_workers, progress=progress, refresh=refresh)
    k = 2 * len(n_c_values)
    results = {f: sweep[i * k:(i + 1) * k] for i, f in enumerate(figures)}
    return FigureSections(n_c=n_c_values, origin={f: tuple(r[0::2]) for f, r in results.items()},
                          through={f: tuple(r[1::2]) for f, r in results.items()}, sweep=sweep)


def sweep_specs(parameter: str, values: Sequence[Any] | None = None, *, base=None,
                slack: str = "free") -> list[SectionSpec]:
    """Section specs through the origin of one sweep of ``parameter`` over ``values`` (default :data:`SWEEP_DEFAULTS`).

    ``parameter`` is ``"n_c"``, ``"Q_<state>"`` (one diagonal weight of Q, e.g. ``"Q_theta_p_dot"``,
    the Fig 5 -> Fig 6 change) or ``"R"`` (R = value * I_4); the other settings are ``base``'s
    (default: Fig 5 at n_c = 4).
    """
    valid = ("n_c", "R") + tuple(f"Q_{n}" for n in STATE_NAMES)
    if parameter not in valid:
        raise ValueError(f"parameter must be one of {valid}, got {parameter!r}")
    if values is None:
        if parameter not in SWEEP_DEFAULTS:
            raise ValueError(f"sweep over {parameter!r} needs values")
        values = SWEEP_DEFAULTS[parameter]
    base = fig5_settings(_SWEEP_BASE_N_C) if base is None else base
    out = []
    for v in tuple(values):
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
    """Several :func:`sweep_specs` sweeps (defaults) as one parallel sweep: parameter -> results in value order."""
    groups = {p: sweep_specs(p) for p in parameters}
    flat = [spec for specs in groups.values() for spec in specs]
    results = iter(section_sweep(flat, executor=executor, max_workers=max_workers, progress=progress, refresh=refresh))
    return {p: [next(results) for _ in specs] for p, specs in groups.items()}


def sweep_table(results: Sequence[SectionResult], columns: Sequence[str] | None = None) -> list[dict]:
    """Rows of a sweep table (:meth:`SectionResult.row`), restricted to ``columns`` (in order; default all)."""
    rows = [r.row() for r in results]
    return rows if columns is None else [{c: row[c] for c in columns} for row in rows]


def sweep_rows(sweeps: Mapping[str, Sequence[SectionResult]], columns: Sequence[str]) -> list[dict]:
    """One table of several sweeps (:func:`parameter_sweeps`): ``swept``, ``value``, then ``columns``."""
    return [{"swept": parameter, "value": row[parameter]} | {c: row[c] for c in columns}
            for parameter, results in sweeps.items() for row in sweep_table(results)]


def step_translation_table(settings: Mapping[str, Any], axes: Sequence[str] = ("y", "x", "phi"),
                           previews: Sequence[bool] = (True, False)) -> list[dict]:
    """Largest feasible reference steps from rest, without and with c_inf (Section III-D).

    For each labelled settings (``use_c_inf`` switched off and on here), axis and preview window:
    without c_inf the LP with free slacks (:func:`cmdlib.analysis.feasibility.max_step_translation`),
    its QP bisection check, the LP with hard outputs and the step that stays in the MAS; then the LP
    with c_inf (``"every step"`` when unbounded).
    """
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
                    "with c_inf": "every step" if inf.unbounded else inf.value})
    return rows


def implied_limit_table(designs: Mapping[str, Any], states: Sequence[str] = ("theta_p", "v_x", "v_y", "phi_dot"),
                        slacks: Sequence[str] = SLACK_MODES) -> list[dict]:
    """The implied limits (39) of several labelled designs: one row per design and slack mode, a column
    ``"max <state>"`` per state (the limits are symmetric)."""
    return [{"design": label, "slacks": slack, **{f"max {s}": implied_limit(d, s, slack=slack).upper for s in states}}
            for label, d in designs.items() for slack in slacks]


def covering_table(figures: Sequence[str] = FIGURES, throughs: Sequence[Any] = ((), HATCHED),
                   *, n_c_max: int = 24, executor: Any = None, max_workers: int | None = None,
                   progress: bool = True) -> list[dict]:
    """Smallest n_c covering the expected violation set per figure and fixed state (default: the origin and
    :data:`HATCHED`): :func:`cmdlib.analysis.feasibility.smallest_covering_n_c` in parallel, cached
    (``run_sweep``'s arguments). Rows ``figure``, ``through``, ``smallest n_c`` (or ``"none up to n_c_max"``)."""
    # all figures' first fixed state first, so later tasks find the shared designs cached
    tasks = [(f, through_pairs(thr), "free", int(n_c_max)) for thr in throughs for f in figures]
    found = run_sweep(_smallest_covering_task, tasks, executor=executor, max_workers=max_workers,
                      progress=progress, cache_namespace=_NS_COVER, version=_version(), desc="covering n_c")
    return [{"figure": f, "through": _through_text(pairs),
             "smallest n_c": n if n is not None else f"none up to {n_c_max}"}
            for (f, pairs, _, _), n in zip(tasks, found)]


def _smallest_covering_task(task: tuple) -> int | None:
    figure, pairs, slack, n_c_max = task
    return smallest_covering_n_c(figure, through=pairs, slack=slack, n_c_max=n_c_max)


def section_report(figure: str, n_c: int, *, through: Any = None, slack: str = "free", tol: float = 1e-4) -> dict:
    """The section of Fig 5/6 at ``n_c`` as JSON data (``python -m cmdlib section``): ``"vertices"``
    (``[[v_y, theta_p], ...]`` counter-clockwise), the :meth:`~cmdlib.analysis.mcas.MCASSection.report`,
    ``figure``, ``n_c``, ``coverage``, ``covers``, ``mas_rows``, ``mas_output_rows``, ``n_s``, ``dof``,
    ``mas_build_time_s``."""
    res = section_sweep([SectionSpec(figure_settings(figure, n_c), through=through_pairs(through),
                                     slack=slack, tol=tol)], max_workers=1, progress=False)[0]
    return {"vertices": res.section.vertices.tolist(), "figure": figure, "n_c": int(n_c), **res.section.report(),
            "coverage": res.coverage, "covers": res.covers, "mas_rows": res.mas_rows,
            "mas_output_rows": res.mas_output_rows, "n_s": res.n_s, "dof": res.dof,
            "mas_build_time_s": res.mas_build_time_s}


def rebuild_cache(*, executor: Any = None, max_workers: int | None = None, progress: bool = True,
                  refresh: bool = True) -> dict:
    """Recompute (``refresh``) or fill in every cached result of the Section III-D/G/H chapter.

    The Fig 5-6 sections, the n_c / Q / R sweeps, the covering n_c and the Fig 4 runs
    (``python -m cmdlib cache rebuild``); returns the number of results per group and the time.
    """
    t0 = time.perf_counter()
    specs = [spec for f in FIGURES for spec in figure_section_specs(f)]
    for parameter in SWEEPS:
        specs += sweep_specs(parameter)
    sections = section_sweep(specs, executor=executor, max_workers=max_workers, progress=progress,
                             refresh=refresh)  # a superset of parameter_sweeps(SWEEPS): same cache keys
    if refresh:
        clear_cache(_NS_COVER)
        clear_cache(COVER_NAMESPACE)
    cover = covering_table(executor=executor, max_workers=max_workers, progress=progress)
    runs = ni_comparison(executor=executor, max_workers=max_workers, progress=progress, refresh=refresh)
    return {"sections": len(sections), "sections_computed": sections.n_computed, "covering_n_c": cover,
            "fig4_runs": len(runs), "time_s": time.perf_counter() - t0}
