"""Explorers in the book's static pages: precomputed cases picked with buttons, drawn by Bokeh, offline.

One engine, :func:`explorer_page`: a few button groups (:class:`Control`), a table of precomputed cases
keyed by the buttons' labels (:class:`ExplorerCase`: the columns of each data source, the text of
each label) and the Bokeh figures that draw them. One ``CustomJS`` callback, the same for every
explorer, looks the chosen combination up and hands its values to the sources and labels: nothing
is computed or interpolated in the browser. The page is Bokeh's standalone output with its
JavaScript inline (``bokeh.resources.INLINE``), so it works from ``file://`` with no network.

Each page also carries, in a ``<script type="application/json" class="cmdlib-explorer">``
element, the controls and a fingerprint of every case's values (length, sum and index-weighted sum
of each column, summed in order, as the browser sums them): ``book/check.py`` clicks every button
and requires the drawn sources and texts to match the case of the buttons' combination.

The book's two explorers, on the data of :mod:`cmdlib.analysis.explorer`: :func:`section_explorer`
(the MCAS sections of Figs 5-6 over n_c, Q, R, figure and plane) and :func:`run_explorer` (the
closed loops of Section IV over scenario, n_c, torque limit and model).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from bokeh.embed import components
from bokeh.embed.bundle import bundle_for_objs_and_resources
from bokeh.layouts import column, row
from bokeh.models import ColumnDataSource, CustomJS, Div, Legend, LegendItem, RadioButtonGroup, Range1d, Span
from bokeh.plotting import figure
from bokeh.resources import INLINE

from cmdlib.analysis.explorer import (PAPER_RUN, PAPER_SECTION, RUN_GRID, SECTION_GRID, ExplorerData, RunCase,
                                      SectionCase, run_cases, section_cases)
from cmdlib.controller import paper_settings
from cmdlib.paper import EXPECTED_VIOLATION
from cmdlib.plots.style import CONSTRAINT, REFERENCE, SERIES

__all__ = ["Control", "ExplorerCase", "ExplorerPage", "explorer_page", "fingerprint", "section_explorer",
           "run_explorer"]

#: Width of the explorers' figures, px (the book's text column is about 690 px).
WIDTH = 680

#: The callback of every explorer: the case of the buttons' labels, its columns and texts assigned.
_CALLBACK = """
const key = controls.map((c) => c.labels[c.active]).join("|");
const chosen = cases[key];
if (chosen === undefined) { console.error(`explorer ${name}: no stored case ${key}`); return; }
const values = store.get_column("values");
for (const [source_name, source] of Object.entries(sources)) {
  const data = {};
  for (const [col, i] of Object.entries(chosen.s[source_name])) data[col] = values[i];
  source.data = data;
}
for (const [text_name, [model, attr]] of Object.entries(targets)) model[attr] = chosen.t[text_name];
"""


@dataclass(frozen=True)
class Control:
    """One group of buttons: ``name`` (the page's identifier), ``title`` (HTML shown beside it),
    the button ``labels`` and the index of the one ``active`` at first."""

    name: str
    title: str
    labels: tuple
    active: int = 0

    def __post_init__(self) -> None:
        if not self.labels or len(set(self.labels)) != len(self.labels) or any("|" in s for s in self.labels):
            raise ValueError(f"labels of control {self.name!r} must be distinct, non-empty and without '|', "
                             f"got {self.labels!r}")
        if not 0 <= self.active < len(self.labels):
            raise ValueError(f"active of control {self.name!r} must index its labels, got {self.active!r}")


@dataclass(frozen=True, eq=False)
class ExplorerCase:
    """What one combination shows: per data source its columns (name -> (N,) array) and per text
    target its text. A column equal (bit for bit) to one of another case is stored once."""

    sources: Mapping[str, Mapping[str, np.ndarray]]
    texts: Mapping[str, str]


@dataclass(frozen=True, eq=False)
class ExplorerPage:
    """A built explorer: ``html`` (BokehJS inline, the document, the check's JSON) and ``manifest``
    (that JSON: controls, model names, the initial key and each case's fingerprints and texts)."""

    html: str
    manifest: dict

    def _repr_html_(self) -> str:
        return self.html


def fingerprint(values) -> list:
    """``[n, sum v_i, sum (i + 1) v_i]`` of a column, summed in order (as the browser sums it; NaN -> None)."""
    s1 = s2 = 0.0
    flat = np.asarray(values, dtype=float).ravel().tolist()
    for i, v in enumerate(flat):
        s1 += v
        s2 += (i + 1) * v
    return [len(flat)] + [None if s != s else s for s in (s1, s2)]


def _store(cases: Mapping[str, ExplorerCase]) -> tuple[ColumnDataSource, dict]:
    """Every distinct column of the cases (bit for bit) in one store, and per case and source the
    index of each of its columns there."""
    values, seen, index = [], {}, {}
    for key, case in cases.items():
        index[key] = {}
        for n, cols in case.sources.items():
            index[key][n] = {}
            for col, v in cols.items():
                v = np.ascontiguousarray(v, dtype=float)
                index[key][n][col] = seen.setdefault(v.tobytes(), len(values))
                if index[key][n][col] == len(values):
                    values.append(v)
    return ColumnDataSource({"values": values}, name="store"), index


def explorer_page(name: str, controls: Sequence[Control], cases: Mapping[tuple, ExplorerCase],
                  sources: Mapping[str, ColumnDataSource], targets: Mapping[str, tuple], body) -> ExplorerPage:
    """The explorer engine: controls above ``body``, one callback, standalone HTML with BokehJS inline.

    ``name`` identifies the explorer on its page (model names are prefixed with it); ``cases`` maps
    every combination of the controls' labels (a tuple of one label per control, in order) to its
    :class:`ExplorerCase`, which gives the columns of each of ``sources`` (drawn by the figures of
    ``body``) and the text of each of ``targets``, ``name -> (model, attribute)`` (a Div's ``"text"``,
    an axis' ``"axis_label"``).

    Raises
    ------
    ValueError
        If a combination of the labels has no case, or a case lacks a source or text.
    """
    combos = [tuple(c.labels[i] for c, i in zip(controls, idx))
              for idx in np.ndindex(*[len(c.labels) for c in controls])]
    missing = [k for k in combos if k not in cases]
    if missing or len(cases) != len(combos):
        raise ValueError(f"cases must hold every combination of the labels once, missing {missing[:3]}")
    for key, case in cases.items():
        if set(case.sources) != set(sources) or set(case.texts) != set(targets):
            raise ValueError(f"case {key} must give the sources {sorted(sources)} and texts {sorted(targets)}")
    by_key = {"|".join(k): cases[k] for k in combos}   # the callback's key of a combination
    store, index = _store(by_key)
    initial = "|".join(c.labels[c.active] for c in controls)
    for n, src in sources.items():
        src.name = f"{name}-{n}"
        src.data = {c: np.asarray(v, dtype=float) for c, v in by_key[initial].sources[n].items()}
    for n, (model, attr) in targets.items():
        model.name = model.name or f"{name}-{n}"
        setattr(model, attr, by_key[initial].texts[n])
    buttons = [RadioButtonGroup(labels=list(c.labels), active=c.active, name=f"{name}-{c.name}",
                                css_classes=[f"cmdlib-control-{name}-{c.name}"]) for c in controls]
    callback = CustomJS(args=dict(name=name, controls=buttons, cases={k: {"s": index[k], "t": dict(v.texts)}
                                                                      for k, v in by_key.items()},
                                  store=store, sources=dict(sources),
                                  targets={n: [m, a] for n, (m, a) in targets.items()}), code=_CALLBACK)
    for b in buttons:
        b.js_on_change("active", callback)
    layout = column([row(Div(text=c.title, width=150), b) for c, b in zip(controls, buttons)] + [body])
    manifest = {
        "name": name, "initial": initial,
        "controls": [{"name": c.name, "labels": list(c.labels), "css": f"cmdlib-control-{name}-{c.name}",
                      "model": b.name} for c, b in zip(controls, buttons)],
        "sources": {n: s.name for n, s in sources.items()},
        "targets": {n: [m.name, a] for n, (m, a) in targets.items()},
        "cases": {k: {"sources": {n: {c: fingerprint(v) for c, v in case.sources[n].items()} for n in sources},
                      "texts": dict(case.texts)} for k, case in by_key.items()},
    }
    return ExplorerPage(html=_standalone(layout, manifest), manifest=manifest)


def _standalone(layout, manifest: dict) -> str:
    """BokehJS (the bundles ``layout`` needs) inline, the document, and the check's JSON."""
    bundle = bundle_for_objs_and_resources([layout], INLINE)
    scripts = "".join(f"<script>{js}</script>" for js in bundle.js_raw)
    script, div = components(layout)
    data = json.dumps(manifest, allow_nan=False).replace("<", "\\u003c")  # no "</script>" inside the element
    return (f'<div class="cmdlib-explorer-page">{scripts}{div}{script}'
            f'<script type="application/json" class="cmdlib-explorer">{data}</script></div>')


def _dash(style: dict) -> dict:
    """A line style of :mod:`cmdlib.plots.style` (matplotlib's terms) as Bokeh line properties."""
    ls = style.get("linestyle", "-")
    dash = {"-": "solid", "--": "dashed", "-.": "dashdot"}[ls] if isinstance(ls, str) else \
        [max(1, round(2 * d)) for d in ls[1]]
    color = style.get("color", "black")
    if color.replace(".", "", 1).isdigit():  # a matplotlib grey level
        color = "#" + f"{round(255 * float(color)):02x}" * 3
    return {"line_color": color, "line_dash": dash, "line_width": style.get("linewidth", 1.2)}


def _scale_label(value: float, paper: float) -> str:
    return f"×{value:g}" + (" (paper)" if value == paper else "")


#: Button labels of the section explorer's figure and plane.
_FIGURE_LABELS = {"fig5": "Fig. 5 settings", "fig6": "Fig. 6 settings"}
_PLANE_LABELS = {"origin": "through the origin", "theta_p_dot": "through θ̇_p = 4 rad/s"}


def _section_text(case: SectionCase, s) -> str:
    covered = "yes" if s.covers else "no"
    return (f"<b>n<sub>c</sub> = {case.n_c}</b>, Q position weights ×{case.q_scale:g}, R ×{case.r_scale:g} "
            f"({_FIGURE_LABELS[case.figure]} otherwise), {_PLANE_LABELS[case.plane]}: "
            f"area {s.area:.4g} (m/s)·rad; covers the expected violation box: <b>{covered}</b> "
            f"({100 * s.coverage:.1f} % of it); MAS {s.mas_rows} rows, {s.n_s} slacks, {s.dof} QP degrees of freedom")


def section_explorer(data: ExplorerData) -> ExplorerPage:
    """The MCAS section explorer (Figs 5-6) of :func:`cmdlib.analysis.explorer.explorer_data`: the exact
    polygon of every case of :data:`~cmdlib.analysis.explorer.SECTION_GRID`, the paper's weights at the
    same n_c, figure and plane as a dashed outline, and the expected violation box of Section III-H."""
    g = SECTION_GRID
    labels = {"n_c": [str(n) for n in g["n_c"]],
              "q_scale": [_scale_label(v, PAPER_SECTION["q_scale"]) for v in g["q_scale"]],
              "r_scale": [_scale_label(v, PAPER_SECTION["r_scale"]) for v in g["r_scale"]],
              "figure": [_FIGURE_LABELS[f] for f in g["figure"]], "plane": [_PLANE_LABELS[p] for p in g["plane"]]}
    columns = {case: {"v_y": s.vertices[:, 0], "theta_p": s.vertices[:, 1]}
               for case, s in zip(section_cases(), data.sections)}
    cases = {}
    for case, s in zip(section_cases(), data.sections):
        paper = SectionCase(case.n_c, PAPER_SECTION["q_scale"], PAPER_SECTION["r_scale"], case.figure, case.plane)
        key = tuple(labels[f][g[f].index(getattr(case, f))] for f in g)
        cases[key] = ExplorerCase(sources={"section": columns[case], "paper": columns[paper]},
                                  texts={"status": _section_text(case, s)})
    controls = [Control("n_c", "n<sub>c</sub>", tuple(labels["n_c"]), g["n_c"].index(8)),
                Control("q_scale", "position weights of Q", tuple(labels["q_scale"]), 1),
                Control("r_scale", "R", tuple(labels["r_scale"]), 1),
                Control("figure", "the figure's settings", tuple(labels["figure"])),
                Control("plane", "section", tuple(labels["plane"]))]
    vy, tp = EXPECTED_VIOLATION["v_y"], EXPECTED_VIOLATION["theta_p"]
    reach = 1.05 * np.max(np.abs(np.vstack([s.vertices for s in data.sections])), axis=0)  # every case fits
    fig = figure(width=WIDTH, height=400, x_axis_label="v_y (m/s)", y_axis_label="θ_p (rad)",
                 x_range=Range1d(-reach[0], reach[0]), y_range=Range1d(-reach[1], reach[1]),
                 tools="pan,wheel_zoom,box_zoom,reset", toolbar_location="above")
    fig.toolbar.logo = None
    sources = {"section": ColumnDataSource(), "paper": ColumnDataSource()}
    drawn = fig.patch("v_y", "theta_p", source=sources["section"], fill_color=SERIES[0]["color"], fill_alpha=0.35,
                      line_color=SERIES[0]["color"], line_width=1.5)
    paper = fig.patch("v_y", "theta_p", source=sources["paper"], fill_alpha=0, **_dash(REFERENCE))
    box = fig.quad(left=-vy, right=vy, bottom=-tp, top=tp, fill_alpha=0, **_dash(CONSTRAINT))
    fig.add_layout(Legend(items=[LegendItem(label="section of the chosen settings", renderers=[drawn]),
                                 LegendItem(label="the figure's own Q and R at this n_c", renderers=[paper]),
                                 LegendItem(label="expected violation set (III-H)", renderers=[box])],
                          orientation="horizontal"), "below")
    status = Div(width=WIDTH)
    return explorer_page("sections", controls, cases, sources, {"status": (status, "text")}, column(fig, status))


#: Button labels of the run explorer's scenarios and models.
_SCENARIO_LABELS = {"step-y": "y step (Fig. 7)", "step-x": "x step (Fig. 8)",
                    "disturbance-vy": "v_y = 2 m/s (Fig. 9)", "figure8": "figure-of-8 (Fig. 10)"}
_MODEL_LABELS = {"table1": "Table I", "prototype": "authors' prototype"}


def _health_text(summary: dict) -> str:
    h = summary["health"]
    fell = f"<b>fell</b> at t = {h['fall_time']:.3f} s" if h["fell"] else "did not fall"
    return (f"<b>Run health</b>: {fell}; QP infeasible (safe action) at {h['n_qp_failures']} of "
            f"{h['n_control_steps']} steps; {h['n_clipped']} steps clipped; largest excess of the controller's "
            f"torque over the limit before the clip {h['input_violation']:.2g} N m (limit "
            f"{summary['torque_limit']:g} N m); ends in the MAS: {'yes' if h['ended_in_mas'] else 'no'}")


def _fmt(value, spec: str, scale: float = 1.0) -> str:
    return "n/a" if value is None else format(scale * value, spec)


def _metrics_text(case: RunCase, s: dict) -> str:
    i = "xy".index(case.axis)
    if case.scenario == "disturbance-vy":
        st = s["stopping"] or {}
        parts = [f"return overshoot past the origin {_fmt(st.get('return_overshoot'), '.1f', 100)} cm",
                 f"largest excursion {_fmt(st.get('max_excursion'), '.3f')} m",
                 f"v_y = 0 at t = {_fmt(st.get('stopping_time'), '.3f')} s"]
    elif case.scenario == "figure8":
        rms = s["rms_tracking_error"]
        parts = [f"RMS error x {rms[0]:.3f} m, y {rms[1]:.3f} m",
                 f"largest |y − r_y| {s['max_tracking_error'][1]:.3f} m",
                 f"v_x–φ cross-coupling peak {s['cross_coupling_peak']:.2e} rad"]
    else:
        parts = [f"overshoot {_fmt(s['overshoot'].get(case.axis), '.1f', 100)} cm",
                 f"RMS error {s['rms_tracking_error'][i]:.3f} m",
                 f"final error {abs(s['final_tracking_error'][i]):.1e} m"]
    parts.append(f"in the MAS from t = {_fmt(s['mas_entry_time'], '.2f')} s")
    return "<b>Metrics</b>: " + "; ".join(parts)


def _run_figures(sources: dict):
    """The four panels of the paper's Figs 7-9 (position, theta_p, velocity, torques) on one time axis."""
    limits = paper_settings().limits
    figs = []
    for n, (label, lim) in enumerate((("y (m)", None), ("θ_p (rad)", limits.theta_p), ("v_y (m/s)", limits.v_y),
                                      ("τ (N m)", None))):
        shared = {"x_range": figs[0].x_range} if figs else {}
        f = figure(width=WIDTH, height=170 if n < 3 else 240, y_axis_label=label, tools="pan,wheel_zoom,box_zoom,reset",
                   toolbar_location="right" if n == 0 else None, **shared)
        f.toolbar.logo = None
        for sign in (1, -1) if lim else ():
            f.add_layout(Span(location=sign * lim, dimension="width", **_dash(CONSTRAINT)))
        figs.append(f)
    figs[-1].xaxis.axis_label = "t (s)"
    pos, tp, vel, tau = figs
    pos.line("t", "position", source=sources["series"], **_dash(SERIES[0]))
    pos.line("t", "reference", source=sources["series"], **_dash(REFERENCE))
    tp.line("t", "theta_p", source=sources["series"], **_dash(SERIES[0]))
    vel.line("t", "velocity", source=sources["series"], **_dash(SERIES[0]))
    wheels = [tau.step("t", f"tau_{k + 1}", source=sources["series"], mode="after", **_dash(SERIES[k]))
              for k in range(4)]
    limit = [tau.line("t", side, source=sources["limit"], **_dash(CONSTRAINT)) for side in ("upper", "lower")]
    tau.add_layout(Legend(items=[LegendItem(label=f"wheel {k + 1}", renderers=[w]) for k, w in enumerate(wheels)]
                          + [LegendItem(label="torque limit", renderers=limit)], orientation="horizontal"), "below")
    return figs


def run_explorer(data: ExplorerData) -> ExplorerPage:
    """The closed-loop explorer (Section IV) of :func:`cmdlib.analysis.explorer.explorer_data`: the panels
    of Figs 7-9 for every case of :data:`~cmdlib.analysis.explorer.RUN_GRID`, with the run's health and
    the scenario's metrics."""
    g = RUN_GRID
    labels = {"scenario": [_SCENARIO_LABELS[s] for s in g["scenario"]],
              "n_c": [f"{n}" + (" (paper)" if n == PAPER_RUN["n_c"] else "") for n in g["n_c"]],
              "torque": [f"{v:g} N m" + (" (paper)" if v == PAPER_RUN["torque"] else "") for v in g["torque"]],
              "model": [_MODEL_LABELS[m] + (" (paper)" if m == PAPER_RUN["model"] else "") for m in g["model"]]}
    sources = {"series": ColumnDataSource(), "limit": ColumnDataSource()}
    figs = _run_figures(sources)
    health, metrics = Div(width=WIDTH), Div(width=WIDTH)
    cases = {}
    for case, r in zip(run_cases(), data.runs):
        key = tuple(labels[f][g[f].index(getattr(case, f))] for f in g)
        series = {"t": r.t, "position": r.position, "reference": r.reference, "theta_p": r.theta_p,
                  "velocity": r.velocity} | {f"tau_{k + 1}": r.tau[:, k] for k in range(4)}
        tau = r.summary["torque_limit"]
        end = float(r.summary["duration"]) if not r.summary["health"]["fell"] else float(r.t[-1])
        limit = {"t": np.array([0.0, end]), "upper": np.array([tau, tau]), "lower": np.array([-tau, -tau])}
        cases[key] = ExplorerCase(
            sources={"series": series, "limit": limit},
            texts={"health": _health_text(r.summary), "metrics": _metrics_text(case, r.summary),
                   "position_label": f"{case.axis} (m)", "velocity_label": f"v_{case.axis} (m/s)"})
    controls = [Control(f, title, tuple(labels[f]), g[f].index(PAPER_RUN[f]) if f in PAPER_RUN else 0)
                for f, title in (("scenario", "scenario"), ("n_c", "n<sub>c</sub> = n<sub>r</sub>"),
                                 ("torque", "torque limit"), ("model", "model (design and plant)"))]
    targets = {"health": (health, "text"), "metrics": (metrics, "text"),
               "position_label": (figs[0].yaxis[0], "axis_label"), "velocity_label": (figs[2].yaxis[0], "axis_label")}
    return explorer_page("runs", controls, cases, sources, targets, column(*figs, health, metrics))
