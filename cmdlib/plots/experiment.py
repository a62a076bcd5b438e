r"""Figures of the experiment-like plant (Section V, Figs 12-15) and of the Monte Carlo study.

Each function takes results (and optionally axes) and draws: trajectories solid, references
dashed, constraints dot-dashed (the conventions of :mod:`cmdlib.plots`).
"""

from __future__ import annotations

from cmdlib.analysis.montecarlo import MonteCarloStudy
from cmdlib.closedloop import scenario_settings

from .closedloop import draw_panels
from .style import CONSTRAINT, SERIES, Drawn, axes_grid, axes_or_new

__all__ = ["FIGURE_PANELS", "plot_figure_panels", "plot_beside", "plot_offset_zoom", "plot_monte_carlo"]

#: Panels of the paper's experimental figures, in reading order (row by row, two columns),
#: as laid out by the authors' figure scripts (:data:`cmdlib.paper.AUTHOR_REPOSITORY`): Fig 12
#: as Fig 7; Fig 13 only torques, y, theta_p and v_y; Figs 14-15 both positions and both velocities.
FIGURE_PANELS = {
    12: ("tau", "c0", "c_inf", "J", "y", "theta_p", "v_y", "t_exec"), 13: ("tau", "y", "theta_p", "v_y"),
    14: ("tau", "c0", "c_inf", "J", "x", "y", "v_x", "v_y", "theta_p", "t_exec"),
    15: ("tau", "c0", "c_inf", "J", "x", "y", "v_x", "v_y", "theta_p", "t_exec"),
}

#: Width of one block of panels (two columns) and height of one row of panels, inches.
_BLOCK_WIDTH_IN = 7.2
_ROW_HEIGHT_IN = 1.55


def plot_figure_panels(result, figure: int, *, axes=None):
    """One run in the panel layout of the paper's Fig 12, 13, 14 or 15 (:data:`FIGURE_PANELS`) on ``axes``,
    one per panel of ``FIGURE_PANELS[figure]`` (a new two-column figure if omitted); ``axes``/``artists``
    keyed by panel name, the four wheels in different colours and line styles."""
    if figure not in FIGURE_PANELS:
        raise ValueError(f"figure must be one of {sorted(FIGURE_PANELS)}, got {figure!r}")
    names = FIGURE_PANELS[figure]
    nrows = len(names) // 2
    fig, ax = axes_grid(axes, names, nrows, 2, (_BLOCK_WIDTH_IN, _ROW_HEIGHT_IN * nrows + 0.3))
    return Drawn(fig, ax, draw_panels(result, ax))


def plot_beside(nominal, experiment, figure: int, *, labels=("simulation (Section IV)", "experiment-like plant"),
                stacked: bool = True):
    """A nominal run and an experiment-like run in the layout of ``figure``, one block each.

    The y-limits of each panel are shared between the blocks (except the wall-clock t_exec).
    Stacked (the default), each block is as wide as the book's content column
    (:data:`cmdlib.plots.style.BOOK_CONTENT_WIDTH_PX`), so its labels keep their size;
    ``stacked=False`` puts the blocks side by side.  ``labels`` are the block headings.  Returns the
    :class:`cmdlib.plots.Drawn` of each block, ``(nominal, experiment)``.
    """
    import matplotlib.pyplot as plt

    if figure not in FIGURE_PANELS:
        raise ValueError(f"figure must be one of {sorted(FIGURE_PANELS)}, got {figure!r}")
    nrows = len(FIGURE_PANELS[figure]) // 2
    block_height = _ROW_HEIGHT_IN * nrows + 0.4
    if stacked:
        fig = plt.figure(figsize=(_BLOCK_WIDTH_IN, 2 * block_height))
        blocks = fig.subfigures(2, 1, hspace=0.03)
    else:
        fig = plt.figure(figsize=(2 * _BLOCK_WIDTH_IN, block_height))
        blocks = fig.subfigures(1, 2, wspace=0.02)
    drawn = []
    for sf, res, lab in zip(blocks, (nominal, experiment), labels):
        grid = sf.subplots(nrows, 2, sharex=True)
        drawn.append(plot_figure_panels(res, figure, axes=grid.ravel()))
        sf.suptitle(lab, fontsize="medium", fontweight="bold")
    for name, a in drawn[0].axes.items():
        if name == "t_exec":  # wall-clock times of two different runs: not shared
            continue
        b = drawn[1].axes[name]
        (lo_a, hi_a), (lo_b, hi_b) = a.get_ylim(), b.get_ylim()
        for c in (a, b):
            c.set_ylim(min(lo_a, lo_b), max(hi_a, hi_b))
    return tuple(drawn)


def plot_offset_zoom(nominal, experiment, band: float, *, axis: str = "x", t_start: float = 3.0,
                     labels=("simulation", "experiment-like"), ax=None):
    """The tracking error (mm) along ``axis`` ("x" or "y") of two runs from ``t_start`` (s), zoomed to
    ``+- band`` (m, :func:`cmdlib.analysis.fig14.friction_band`; Fig 14); returns a
    :class:`cmdlib.plots.Drawn` with panel ``"error"``."""
    i = {"x": 0, "y": 1}.get(axis)
    if i is None:
        raise ValueError(f"axis must be 'x' or 'y', got {axis!r}")
    ax = axes_or_new(ax, (6.0, 2.2))
    lines = [ax.plot(res.t, 1e3 * (res.x[:, i] - res.ref[:, i]), label=label, **SERIES[j])[0]
             for j, (res, label) in enumerate(zip((nominal, experiment), labels))]
    ax.set(xlim=(t_start, float(max(nominal.t[-1], experiment.t[-1]))), ylim=(-1e3 * band, 1e3 * band),
           xlabel="t (s)", ylabel=f"${axis} - r_{axis}$ (mm)")
    ax.legend(loc="upper right")
    return Drawn(ax.figure, {"error": ax}, {"error": lines})


def plot_monte_carlo(study: MonteCarloStudy, *, axes=None):
    """Robustness against mismatch level, one line per noise scale (``axes``: 4 Axes, optional): panels
    "fraction_ok", "worst_input" (the largest torque the controller asked for, before the safety clip: the
    limit plus ``worst_input_violation``; the limit dot-dashed), "worst_output_violation",
    "mean_final_position_error" (over the upright runs, m)."""
    names = ("fraction_ok", "worst_input", "worst_output_violation", "mean_final_position_error")
    ylabels = ("upright and feasible (fraction)", r"worst $|\tau|$ before the clip (N m)", "worst output violation / limit",
               "final position error (m)")
    fig, panels = axes_grid(axes, names, 2, 2, (7.2, 4.8))
    axes = list(panels.values())
    torque = {scenario_settings(r.case.scenario).limits.torque for r in study.results}
    if len(torque) != 1:
        raise ValueError(f"the runs must share one torque limit, got {sorted(torque)}")
    (limit,) = torque
    rows = [{**r, "worst_input": limit + r["worst_input_violation"]} for r in study.table()]
    scales = sorted({r["noise_scale"] for r in rows})
    art = {n: [] for n in names}
    for j, ns in enumerate(scales):
        sel = [r for r in rows if r["noise_scale"] == ns]
        lev = [r["mismatch_percent"] for r in sel]
        for ax, n in zip(axes, names):
            art[n] += ax.plot(lev, [r[n] for r in sel], marker="o", label=f"noise x {ns:g}", **SERIES[j % len(SERIES)])
    for ax, lab in zip(axes, ylabels):
        ax.set_ylabel(lab)
    for ax in axes[2:]:
        ax.set_xlabel("parameter mismatch (+- %)")
    axes[0].set_ylim(-0.05, 1.05)
    art["worst_input"].append(axes[1].axhline(limit, **CONSTRAINT))
    axes[1].set_ylim(0.0, max(1.2 * limit, 1.05 * max(r["worst_input"] for r in rows)))
    axes[0].legend(loc="lower left")
    return Drawn(fig, panels, art)


