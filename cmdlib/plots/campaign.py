"""Figures of the reliability campaign (:mod:`cmdlib.analysis.campaign`): final errors, initial
states against MCAS sections, the controller's torque before the safety clip."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from cmdlib.analysis.campaign import Campaign
from cmdlib.analysis.mcas import MCASSection
from cmdlib.model import STATE_NAMES
from cmdlib.plots.style import CONSTRAINT, SERIES, STATE_LABELS, Drawn, axes_grid, axes_or_new

__all__ = ["plot_final_errors", "plot_initial_states", "plot_torque", "INITIAL_PANELS"]

#: The two planes of :func:`plot_initial_states`: panel name -> (horizontal, vertical) state.
INITIAL_PANELS = {"v_y-theta_p": ("v_y", "theta_p"), "v_x-phi_dot": ("v_x", "phi_dot")}

_FALL = {"marker": "x", "color": SERIES[1]["color"], "s": 18, "linewidths": 1.0, "zorder": 4}
_OUTSIDE = {"marker": "o", "facecolors": "none", "edgecolors": SERIES[2]["color"], "s": 22, "linewidths": 0.8,
            "zorder": 3}
_ALL = {"marker": ".", "color": "0.6", "s": 2, "linewidths": 0, "zorder": 1, "rasterized": True}


def plot_final_errors(campaign: Campaign, *, floor_mm: float = 1e-3, axes=None) -> Drawn:
    """Histograms of the final position error ``|(e_x, e_y)|`` (mm) and heading error (mrad) on 2 ``axes``:
    panels "position", "heading".

    Runs that fell have no final error and are left out. Errors below ``floor_mm`` (mm or mrad)
    are counted in the first bin; both axes are logarithmic.
    """
    fig, panels = axes_grid(axes, ("position", "heading"), 1, 2, (7.0, 2.6), sharex=False)
    fe = campaign.columns["final_error"][~campaign.columns["fell"]]
    data = {"position": 1e3 * np.hypot(fe[:, 0], fe[:, 1]), "heading": 1e3 * np.abs(fe[:, 2])}
    labels = {"position": "final position error (mm)", "heading": "final heading error (mrad)"}
    art = {}
    for name, ax in panels.items():
        v = np.maximum(data[name], floor_mm)
        hi = max(float(np.max(v)) if v.size else floor_mm * 10, floor_mm * 10)
        _, _, patches = ax.hist(v, bins=np.geomspace(floor_mm, hi * 1.05, 40), color=SERIES[0]["color"], alpha=0.85)
        ax.set(xscale="log", yscale="log", xlabel=labels[name], ylabel="runs")
        art[name] = list(patches)
    return Drawn(fig, panels, art)


def _section_patch(ax, section: MCASSection, label: str):
    from matplotlib.patches import Polygon

    if section.vertices.shape[0] < 3:
        return None
    patch = Polygon(section.vertices, closed=True, facecolor="0.9", edgecolor="black", linewidth=0.7,
                    zorder=0, label=label)
    ax.add_patch(patch)
    return patch


def plot_initial_states(campaign: Campaign, sections: Mapping[str, MCASSection] | None = None, *, axes=None) -> Drawn:
    """The initial states of every run, the falls (x) and the runs that started outside the MCAS (o).

    Panels ``"v_y-theta_p"`` and ``"v_x-phi_dot"`` (2 ``axes``, optional); artists "all", "fell",
    "outside", "section" and "box" (the range of the draw, dashed) of each.  ``sections`` maps a panel
    name of :data:`INITIAL_PANELS` to the MCAS section in that plane
    (:func:`cmdlib.analysis.mcas.mcas_section` with the same two states), drawn filled behind the
    points; the axes then show the whole section.  A section fixes the other states at zero, while
    each run has all four drawn at once, so a point inside the section can still start outside the
    MCAS: the open circles come from each run's own first QP (``started_feasible``).
    """
    fig, out_axes = axes_grid(axes, tuple(INITIAL_PANELS), 1, len(INITIAL_PANELS), (7.2, 3.4), sharex=False)
    c = campaign.columns
    fell, outside = c["fell"], ~c["started_feasible"]
    box = campaign.settings.initial_box()
    art = {}
    for panel, (sx, sy) in INITIAL_PANELS.items():
        ax = out_axes[panel]
        px, py = campaign.state(sx), campaign.state(sy)
        drawn = {"all": [ax.scatter(px, py, label=f"{len(campaign)} runs", **_ALL)]}
        section = (sections or {}).get(panel)
        drawn["section"] = [] if section is None else [p for p in [_section_patch(ax, section, "MCAS section")] if p]
        drawn["outside"] = [ax.scatter(px[outside], py[outside], label=f"first QP infeasible ({int(outside.sum())})",
                                       **_OUTSIDE)]
        drawn["fell"] = [ax.scatter(px[fell], py[fell], label=f"fell ({int(fell.sum())})", **_FALL)]
        ix, iy = STATE_NAMES.index(sx), STATE_NAMES.index(sy)
        (x0, x1), (y0, y1) = box[ix], box[iy]
        drawn["box"] = ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], zorder=2,
                               **{**CONSTRAINT, "linestyle": "--", "color": "black"}, label="range of the draw")
        corners = np.array([[x0, y0], [x1, y1]])
        if drawn["section"]:
            corners = np.vstack([corners, section.vertices])
        lo, hi = corners.min(axis=0), corners.max(axis=0)
        pad = 0.06 * np.maximum(hi - lo, 1e-3)
        ax.set(xlim=(lo[0] - pad[0], hi[0] + pad[0]), ylim=(lo[1] - pad[1], hi[1] + pad[1]),
               xlabel=STATE_LABELS[ix], ylabel=STATE_LABELS[iy])
        art[panel] = drawn
    handles, labels = next(iter(out_axes.values())).get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=len(handles), fontsize=7, markerscale=1.5)
    return Drawn(fig, out_axes, art)


def plot_torque(campaign: Campaign, *, ax=None) -> Drawn:
    """The controller's largest ``|tau|`` of every run before the safety clip, against the hard limit.

    A run drawn above the limit (dot-dashed) needed the clip: its applied input was moved to
    the limit (``input_violation`` of its record is the excess).  The axis is logarithmic.  Panel
    "torque"; artists "runs", "clipped" (the runs that needed the clip, x) and "limit".
    """
    ax = axes_or_new(ax, (7.0, 2.4))
    c, limit = campaign.columns, campaign.torque_limit
    before = np.maximum(limit + c["input_violation"], 1e-6)
    runs = ax.scatter(c["index"], before, marker=".", s=3, linewidths=0, color=SERIES[0]["color"],
                      rasterized=True, label=r"max $|\tau|$ of a run before the clip")
    over = c["n_clipped"] > 0
    clipped = ax.scatter(c["index"][over], before[over], label=f"needed the clip ({int(over.sum())})", **_FALL)
    line = ax.axhline(limit, **CONSTRAINT, label=rf"limit $\bar\tau$ = {limit:g} N m")
    ax.set(xlabel="run", ylabel=r"max $|\tau|$ (N m)", yscale="log")
    ax.legend(loc="center right")
    return Drawn(ax.figure, {"torque": ax}, {"runs": [runs], "clipped": [clipped], "limit": [line]})
