"""Figures of the chapter "Why the numbers differ" (:mod:`cmdlib.analysis.attribution`) and of the
friction-aware prediction (:mod:`cmdlib.analysis.identification`), drawn from computed values."""

from __future__ import annotations

import math

import numpy as np

from cmdlib.analysis.attribution import tolerance_edge
from cmdlib.paper import CLAIMS, SIMULATION

from .style import REFERENCE, SERIES, Drawn, axes_grid, axes_or_new

__all__ = ["plot_covering_torque", "plot_rows_sweep", "plot_torque_searches", "plot_fig14_comparison"]


def _log_x(ax):
    """Logarithmic torque axis with plain labels (no crowded minor-tick labels)."""
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    ax.set_xscale("log")
    ax.xaxis.set_major_formatter(ScalarFormatter())
    ax.xaxis.set_minor_formatter(NullFormatter())


def _band(ax, claim: str):
    """The claim's printed value (dashed) and its tolerance band (shaded, :func:`~cmdlib.analysis.attribution.tolerance_edge`)."""
    pc = CLAIMS[claim]
    return [ax.axhspan(tolerance_edge(pc, -math.inf), tolerance_edge(pc, math.inf), color="0.9", zorder=0),
            ax.axhline(pc.value, **REFERENCE)]


def plot_covering_torque(rows, *, ax=None) -> Drawn:
    """The smallest covering n_c against the torque limit (:func:`cmdlib.analysis.attribution.covering_torque_rows`).

    Each configuration is a staircase: at a torque limit ``tau`` the smallest covering ``n_c``
    is the smallest listed ``n_c`` whose covering torque is at most ``tau``. The paper's
    ``n_c = 8`` is dashed, the paper's torque limit dot-dashed.
    """
    ax = axes_or_new(ax, (5.0, 3.2))
    art = []
    for style, conf in zip(SERIES, dict.fromkeys(r["configuration"] for r in rows)):
        pts = sorted((r["smallest covering tau_bar (N m)"], r["n_c"]) for r in rows
                     if r["configuration"] == conf and r["smallest covering tau_bar (N m)"] is not None)
        if pts:
            taus, ncs = zip(*pts)
            art += ax.step(taus, ncs, where="post", marker="o", ms=3, label=conf, **style)
    art += [ax.axhline(CLAIMS["fig5_min_nc"].value, **REFERENCE),
            ax.axvline(SIMULATION["torque"], color="0.45", linestyle="-.", linewidth=0.9)]
    _log_x(ax)
    ax.set(xlabel=r"torque limit $\bar\tau$ (N m)", ylabel="smallest covering $n_c$")
    ax.legend(loc="upper right")
    return Drawn(ax.figure, {"covering": ax}, {"covering": art})


def plot_rows_sweep(rows, *, ax=None) -> Drawn:
    """MAS output rows against the torque limit per configuration (:func:`cmdlib.analysis.attribution.rows_sweep`),
    with the paper's "about 90" and its tolerance band."""
    ax = axes_or_new(ax, (5.0, 3.2))
    art = _band(ax, "mas_output_rows")
    for style, conf in zip(SERIES, dict.fromkeys(r["configuration"] for r in rows)):
        pts = sorted((r["tau_bar (N m)"], r["output rows"]) for r in rows if r["configuration"] == conf)
        art += ax.plot(*zip(*pts), marker="o", ms=3, label=conf, **style)
    _log_x(ax)
    ax.set(xlabel=r"torque limit $\bar\tau$ (N m)", ylabel="MAS output rows ($n_c = 10$)")
    ax.legend(loc="best")
    return Drawn(ax.figure, {"rows": ax}, {"rows": art})


def plot_torque_searches(study, *, claims=None, axes=None) -> Drawn:
    """Every value each torque search of ``study`` evaluated, with the claim's band, one panel per search label
    of ``claims`` (default: those without a counting convention), on ``axes`` or a new figure."""
    labels = [k for k in study.searches if " | " not in k] if claims is None else list(claims)
    nrows = -(-len(labels) // 3)
    fig, panels = axes_grid(axes, labels, nrows, 3, (10, 2.6 * nrows), sharex=False)
    art = {}
    for label, ax in panels.items():
        s = study.searches[label]
        pts = sorted((t, v) for t, v in dict(s.evaluations).items() if v is not None)
        art[label] = _band(ax, s.claim)
        if pts:
            art[label] += ax.plot(*zip(*pts), "o-", ms=3, **{"color": SERIES[0]["color"]})
        if s.needed is not None:
            art[label].append(ax.axvline(s.needed, color=SERIES[1]["color"], linestyle=":", linewidth=1.0))
        art[label].append(ax.axvline(s.nominal, color="0.45", linestyle="-.", linewidth=0.9))
        _log_x(ax)
        ax.set_title(CLAIMS[s.claim].text, fontsize=8)
        ax.set(xlabel=r"$\bar\tau$ (N m)", ylabel=CLAIMS[s.claim].unit or "count")
    return Drawn(fig, panels, art)


def plot_fig14_comparison(runs, *, ax=None, ylim: float = 10.0) -> Drawn:
    """x - r_x (mm) of the four controllers of :func:`cmdlib.analysis.fig14.fig14_comparison`."""
    ax = axes_or_new(ax, (7.0, 3.2))
    art = []
    for style, (name, run) in zip(SERIES, runs.items()):
        art += ax.plot(run["t"], 1e3 * np.asarray(run["error"]), label=name, **style)
    art.append(ax.axhline(0.0, **REFERENCE))
    ax.set(ylim=(-ylim, ylim), xlabel="$t$ (s)", ylabel="$x - r_x$ (mm)")
    ax.legend(loc="upper right", ncols=2)
    return Drawn(ax.figure, {"error": ax}, {"error": art})
