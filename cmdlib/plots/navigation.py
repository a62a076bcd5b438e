r"""Figures of navigation and heading-aware tracking (Section VI, :mod:`cmdlib.analysis.navigation`).

Each function takes maps, plans or runs (and optionally axes) and draws: the map with its
obstacles, the planned waypoints and their footprints (:func:`plot_plans`), a run's swept
footprint and clearance (:func:`plot_navigation`, :func:`plot_clearance`), an animation that
plays offline in a page (:func:`navigation_animation_html`, matplotlib's ``to_jshtml``), the
planning time against the obstacle count (:func:`plot_planning_times`) and the heading studies
(:func:`plot_heading_steps`, :func:`plot_figure8_heading`).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import shapely

from cmdlib.analysis.maps import NavigationMap
from cmdlib.analysis.navigation import NavigationRun
from cmdlib.closedloop import tracking_error

from .style import CONSTRAINT, REFERENCE, SERIES, Drawn, axes_grid, axes_or_new, offline_jshtml

__all__ = ["draw_map", "plot_plans", "plot_navigation", "plot_clearance", "animate_navigation",
           "offline_jshtml", "navigation_animation_html", "plot_planning_times", "plot_heading_steps",
           "plot_figure8_heading"]

_OBSTACLE = {"facecolor": "0.55", "edgecolor": "0.25", "linewidth": 0.6}
_SWEPT = {"facecolor": "#9db7e0", "edgecolor": "none", "alpha": 0.55}


def _geometry_patch(geom, **kw):
    """A matplotlib patch of a shapely (Multi)Polygon, holes included."""
    from matplotlib.patches import PathPatch
    from matplotlib.path import Path

    polys = list(getattr(geom, "geoms", [geom]))
    verts, codes = [], []
    for p in polys:
        for ring in [p.exterior, *p.interiors]:
            xy = np.asarray(ring.coords)
            verts.append(xy)
            codes.append([Path.MOVETO] + [Path.LINETO] * (len(xy) - 2) + [Path.CLOSEPOLY])
    return PathPatch(Path(np.vstack(verts), np.concatenate(codes)), **kw)


def draw_map(nav: NavigationMap, ax, *, names: bool = False) -> list:
    """Draw the boundary and the obstacles of ``nav`` on ``ax`` (equal aspect); returns the artists."""
    art = []
    ax.set_axisbelow(True)
    for name, ring in nav.obstacles:
        art.append(ax.add_patch(_geometry_patch(shapely.Polygon(ring), **_OBSTACLE)))
        if names:
            c = np.mean(ring, axis=0)
            art.append(ax.text(c[0], c[1], name, ha="center", va="center", fontsize=6, color="white"))
    if nav.boundary is not None:
        b = np.vstack([nav.boundary, nav.boundary[:1]])
        art += ax.plot(b[:, 0], b[:, 1], color="0.25", lw=2.0)
    xmin, ymin, xmax, ymax = nav.bounds()
    pad = 0.05 * max(xmax - xmin, ymax - ymin)
    ax.set(xlim=(xmin - pad, xmax + pad), ylim=(ymin - pad, ymax + pad), aspect="equal", xlabel="$x$ (m)",
           ylabel="$y$ (m)")
    return art


def _footprint_outlines(ax, nav: NavigationMap, poses, **kw) -> list:
    """The footprint rectangle at each pose, as outlines."""
    from matplotlib.patches import Polygon

    return [ax.add_patch(Polygon(c, closed=True, fill=False, **kw)) for c in nav.footprint.corners(poses)]


def plot_plans(nav: NavigationMap, plans: Mapping, *, ax=None):
    """The map with each plan (label -> Plan) of ``plans``: waypoints, path and the footprint at every
    waypoint; returns a :class:`cmdlib.plots.Drawn` with panel ``"map"``."""
    ax = axes_or_new(ax, (7, 5))
    art = {"map": draw_map(nav, ax, names=True)}
    for k, (label, plan) in enumerate(plans.items()):
        st = SERIES[k % len(SERIES)]
        W = plan.waypoints
        art["map"] += ax.plot(W[:, 0], W[:, 1], marker="o", ms=3.5, label=label, **st)
        art["map"] += _footprint_outlines(ax, nav, W, edgecolor=st["color"], linewidth=0.8)
    art["map"] += ax.plot(*nav.start[:2], "k^", ms=7, label="start")
    art["map"] += ax.plot(*nav.goal[:2], "k*", ms=9, label="goal")
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0))
    return Drawn(ax.figure, {"map": ax}, art)


def plot_navigation(run: NavigationRun, *, ax=None, every: int = 8):
    """A run on its map: the swept footprint, the path, footprints every ``every`` samples, the waypoints
    and a red cross at the point of least clearance; a :class:`cmdlib.plots.Drawn` with panel ``"map"``."""
    ax = axes_or_new(ax, (7, 5))
    nav, res = run.nav, run.result
    art = {"map": draw_map(nav, ax)}
    poses = np.vstack([res.x[:, :3], np.asarray(res.x_end, dtype=float)[None, :3]])
    swept = shapely.unary_union(nav.footprint.swept(poses[:-1], poses[1:]))
    art["map"].append(ax.add_patch(_geometry_patch(swept, label="swept footprint", **_SWEPT)))
    art["map"] += _footprint_outlines(ax, nav, poses[::every], edgecolor=SERIES[0]["color"], linewidth=0.4)
    art["map"] += ax.plot(res.x[:, 0], res.x[:, 1], color=SERIES[0]["color"], lw=1.0, label="path")
    W = run.plan.waypoints
    art["map"] += ax.plot(W[:, 0], W[:, 1], "ks", ms=3.5, linestyle="none", label="waypoints")
    k = int(np.argmin(run.clearance))
    art["map"] += ax.plot(*res.x[k, :2], "x", color="#c0392b", ms=8, mew=2,
                          label=f"least clearance {100 * run.min_clearance:.1f} cm")
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0))
    return Drawn(ax.figure, {"map": ax}, art)


def plot_clearance(runs: Mapping, *, ax=None):
    """Clearance (cm) of the swept footprint over time of each run (label -> NavigationRun), with the
    planning clearance and the arrivals; returns a :class:`cmdlib.plots.Drawn` with panel ``"clearance"``."""
    ax = axes_or_new(ax, (7, 2.6))
    art = []
    for k, (label, run) in enumerate(runs.items()):
        st = SERIES[k % len(SERIES)]
        art += ax.plot(run.result.t, 100 * run.clearance, label=label, **st)
        for a in run.arrivals:
            if a is not None:
                art.append(ax.axvline(a, color=st["color"], lw=0.4, alpha=0.5))
    clearance = next(iter(runs.values())).nav.clearance
    art.append(ax.axhline(100 * clearance, label="planning clearance", **CONSTRAINT))
    ax.set(xlabel="$t$ (s)", ylabel="clearance (cm)", ylim=(0, None))
    ax.legend(loc="upper right", fontsize="small")
    return Drawn(ax.figure, {"clearance": ax}, {"clearance": art})


def animate_navigation(run: NavigationRun, *, n_frames: int = 50, figsize=(7, 5), dpi: int = 72):
    """An animation of the run, a ``FuncAnimation`` of ``n_frames`` frames evenly spaced over it: the
    robot's footprint moving over the map, its trail and the active waypoint."""
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation
    from matplotlib.patches import Polygon

    nav, res = run.nav, run.result
    fig, ax = plt.subplots(figsize=figsize, dpi=dpi, layout="none")
    draw_map(nav, ax)
    ax.set_axis_off()                    # tick labels would cost most of each frame's drawing
    ax.set_position((0.02, 0.02, 0.96, 0.9))
    W = run.plan.waypoints
    ax.plot(W[:, 0], W[:, 1], "ks", ms=3, linestyle="none")
    trail, = ax.plot([], [], color=SERIES[0]["color"], lw=1.0)
    target, = ax.plot([], [], "o", mfc="none", mec="#c0392b", ms=8)
    body = ax.add_patch(Polygon(nav.footprint.corners(res.x[0, :3])[0], closed=True, fc=SERIES[0]["color"],
                                ec="black", alpha=0.8))
    label = fig.text(0.02, 0.98, "", va="top", fontsize=11)
    frames = np.unique(np.linspace(0, len(res.t) - 1, max(2, int(n_frames))).astype(int))

    def update(k):
        trail.set_data(res.x[:k + 1, 0], res.x[:k + 1, 1])
        target.set_data([res.ref[k, 0]], [res.ref[k, 1]])
        body.set_xy(nav.footprint.corners(res.x[k, :3])[0])
        label.set_text(f"t = {res.t[k]:.2f} s, clearance {100 * run.clearance[k]:.1f} cm")
        return trail, target, body, label

    return FuncAnimation(fig, update, frames=frames, interval=100, blit=False)


def navigation_animation_html(run: NavigationRun, **kw) -> str:
    """:func:`animate_navigation` as HTML that plays offline (``to_jshtml``, frames embedded as PNG,
    made self-contained by :func:`offline_jshtml`)."""
    import matplotlib
    import matplotlib.pyplot as plt

    anim = animate_navigation(run, **kw)
    with matplotlib.rc_context({"savefig.dpi": "figure"}):    # frames at the animation's own dpi
        html = anim.to_jshtml(default_mode="once")
    plt.close(anim._fig)
    return offline_jshtml(html)


def plot_planning_times(benchmarks: Mapping, *, targets: Mapping | None = None, ax=None):
    """Planning time (s) against obstacle count, log-log, for each label -> rows of
    :func:`cmdlib.analysis.planner.planning_benchmark` in ``benchmarks``; ``targets`` (obstacles ->
    seconds) drawn as markers. Returns a :class:`cmdlib.plots.Drawn` with panel ``"time"``."""
    ax = axes_or_new(ax, (5.5, 3.2))
    art = []
    for k, (label, rows) in enumerate(benchmarks.items()):
        rows = [r for r in rows if r["obstacles"] > 0]
        art += ax.loglog([r["obstacles"] for r in rows], [r["planning time (s)"] for r in rows], marker="o", ms=4,
                         label=label, **SERIES[k % len(SERIES)])
    if targets:
        art += ax.loglog(list(targets), list(targets.values()), "kv", ms=7, linestyle="none", label="target")
    ax.set(xlabel="obstacles", ylabel="planning time (s)")
    ax.legend(loc="upper left", fontsize="small")
    return Drawn(ax.figure, {"time": ax}, {"time": art})


def plot_heading_steps(results: Mapping, *, axes=None):
    """``|p - r_p|`` (m, log scale) of the runs of :func:`cmdlib.analysis.navigation.heading_step_study`
    ((phi, label) -> result): panels ``"paper"`` and ``"heading-aware"`` of a :class:`cmdlib.plots.Drawn`."""
    import matplotlib.pyplot as plt

    if axes is None:
        _, axes = plt.subplots(1, 2, figsize=(9, 3.0), sharey=True)
    panels = dict(zip(("paper", "heading-aware"), np.ravel(np.asarray(axes, dtype=object))))
    phis = sorted({phi for phi, _ in results})
    colours = plt.get_cmap("viridis")(np.linspace(0.0, 0.9, len(phis)))
    art = {name: [] for name in panels}
    for (phi, label), res in results.items():
        ax = panels[label]
        e = tracking_error(res)
        err = np.maximum(np.hypot(e[:, 0], e[:, 1]), 1e-6)
        art[label] += ax.semilogy(res.t, err, color=colours[phis.index(phi)], label=rf"$\phi = {phi:g}$")
    for name, ax in panels.items():
        ax.set_title(name)
        ax.set_xlabel("$t$ (s)")
        ax.axhline(0.01, **CONSTRAINT)
    panels["paper"].set_ylabel(r"$|p - r_p|$ (m)")
    panels["heading-aware"].legend(loc="upper right", fontsize="small", ncols=2)
    return Drawn(panels["paper"].figure, panels, art)


def plot_figure8_heading(results: Mapping, *, axes=None):
    """The figure-of-8 runs of :func:`cmdlib.analysis.navigation.figure8_heading_study`: a
    :class:`cmdlib.plots.Drawn` with panels ``"path"`` (x-y, the reference dashed) and ``"heading"``
    (phi and r_phi against time)."""
    _, panels = axes_grid(axes, ("path", "heading"), 1, 2, (9, 3.8), sharex=False)
    path, head = panels.values()
    art = {"path": [], "heading": []}
    first = next(iter(results.values()))
    art["path"] += path.plot(first.ref[:, 0], first.ref[:, 1], label="reference", **REFERENCE)
    for k, (label, res) in enumerate(results.items()):
        st = SERIES[k % len(SERIES)]
        art["path"] += path.plot(res.x[:, 0], res.x[:, 1], label=label, **st)
        art["heading"] += head.plot(res.t, res.x[:, 2], **st)
        art["heading"] += head.plot(res.t, res.ref[:, 2], color=st["color"], lw=0.6, ls="--")
    lo, hi = first.ref[:, :2].min(axis=0) - 0.4, first.ref[:, :2].max(axis=0) + 0.4
    # a run that leaves the reference is cut at the frame
    path.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), aspect="equal", xlabel="$x$ (m)", ylabel="$y$ (m)")
    head.set(xlabel="$t$ (s)", ylabel=r"$\phi$ (rad)")
    path.figure.legend(handles=art["path"], loc="outside lower center", ncols=3, fontsize="small")
    return Drawn(path.figure, {"path": path, "heading": head}, art)
