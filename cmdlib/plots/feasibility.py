"""Figures of Sections III-G and III-H: the MCAS cross-sections (Figs 5-6) and the n_i comparison (Fig 4),
drawn from computed results (:mod:`cmdlib.analysis.sections`, :mod:`cmdlib.analysis.ni_study`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from cmdlib.analysis.mcas import MCASSection
from cmdlib.analysis.ni_study import NiRun
from cmdlib.analysis.sections import FigureSections
from cmdlib.paper import EXPECTED_VIOLATION, SECTION_THROUGH_THETA_P_DOT
from cmdlib.plots.style import CONSTRAINT, SERIES, Drawn, axes_or_new, limit_lines

__all__ = ["HATCHED_LABEL", "plot_sections", "plot_figure_sections", "plot_ni_comparison"]

#: Legend entry of the hatched sections of Figs 5-6.
HATCHED_LABEL = rf"through $\dot\theta_p = {SECTION_THROUGH_THETA_P_DOT:g}$ rad/s"


def plot_sections(origin: Sequence[MCASSection], through: Sequence[MCASSection] | None = None, *,
                  labels: Sequence[str] | None = None, box: Mapping[str, float] | None = EXPECTED_VIOLATION, ax=None):
    """Cross-sections of the MCAS in the layout of Figs 5-6.

    Sections through the origin filled in front, those through theta_p_dot = 4 rad/s hatched
    behind (``through``, optional); one per horizon, in the order of ``labels`` (default ``"1", "2",
    ..."``), larger horizons first; grey levels and hatches differ per horizon (greyscale-safe);
    the expected violation box (``box`` half-widths, None: not drawn) dashed.  Artists ``"solid"``,
    ``"hatched"`` and ``"box"``.
    """
    from matplotlib.patches import Patch, Polygon

    ax = axes_or_new(ax, (7.0, 3.6))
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
        ax.set(xlim=(V[:, 0].min() - pad[0], V[:, 0].max() + pad[0]),
               ylim=(V[:, 1].min() - pad[1], V[:, 1].max() + pad[1]))
    ax.set(xlabel=r"$v_y$ (m/s)", ylabel=r"$\theta_p$ (rad)")
    handles = list(solid)
    if hatched:
        handles.append(Patch(fill=False, hatch="////", edgecolor="0.3", linewidth=0.6, label=HATCHED_LABEL))
    if box_art:
        box_art[0].set_label("expected violation set")
        handles.append(box_art[0])
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), ncol=1, title=r"$n_c$")
    return Drawn(ax.figure, {"section": ax}, {"solid": solid, "hatched": hatched, "box": box_art})


def plot_ni_comparison(runs: Sequence[NiRun], *, axes=None):
    """Fig 4: theta_p and v_y against time for each n_i of ``runs`` (:class:`cmdlib.analysis.ni_study.NiRun`),
    with the limits dot-dashed, on ``axes`` (theta_p, v_y) or a new figure; panels ``"theta_p"``, ``"v_y"``."""
    import matplotlib.pyplot as plt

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
            art[name] += limit_lines(ax[name], limits.get(name))
    ax["theta_p"].set_ylabel(r"$\theta_p$ (rad)")
    ax["v_y"].set(ylabel=r"$v_y$ (m/s)", xlabel="t (s)")
    ax["theta_p"].legend(loc="best")
    return Drawn(ax["theta_p"].figure, ax, art)


def plot_figure_sections(figures: FigureSections, figure: str, *, ax=None):
    """Fig 5 or Fig 6 (``figure``) of :func:`cmdlib.analysis.sections.figure_sections`: its :func:`plot_sections`."""
    return plot_sections(figures.sections(figure), figures.sections(figure, hatched=True), labels=figures.labels, ax=ax)
