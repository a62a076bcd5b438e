"""Figures of timing a control step (Section IV, the t_exec of Figs 7 and 10).

They draw :class:`~cmdlib.analysis.timing.BenchCase` values and a report's ``pooled`` records
(:mod:`cmdlib.analysis.timing`), take an optional ``ax`` and return a :class:`cmdlib.plots.style.Drawn`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from cmdlib.analysis.timing import DEFAULT_BACKEND, BenchCase, iteration_cost
from cmdlib.closedloop import tracking_error
from cmdlib.paper import TIMING
from cmdlib.plots.closedloop import plot_xy_trajectory
from cmdlib.plots.style import CONSTRAINT, SERIES, Drawn, axes_or_new

__all__ = ["plot_step_times", "plot_iteration_cost", "plot_scaling", "plot_traces", "plot_loop_budget",
           "plot_horizon_comparison"]

#: The paper's t_exec line (dotted grey) of :func:`plot_loop_budget`.
PAPER_LINE = {"color": "0.3", "linestyle": ":", "linewidth": 0.9}


def _log_time_axis(ax) -> None:
    """Logarithmic y axis with plain-number labels at 1, 2, 5 per decade."""
    from matplotlib.ticker import FormatStrFormatter, LogLocator, NullFormatter

    ax.set_yscale("log")
    ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
    ax.yaxis.set_major_formatter(FormatStrFormatter("%g"))
    ax.yaxis.set_minor_formatter(NullFormatter())


def plot_step_times(case: BenchCase, *, backends: Sequence[str] | None = None, in_situ: bool = False, ax=None) -> Drawn:
    """Per-step time along one closed loop, ms (the t_exec panel of Fig. 7): lines for the every-step
    backends (``backends``, default all), markers for the subset ones, the closed loop's own
    ``step_time`` in grey with ``in_situ``; ``artists`` keyed by backend (and ``"in-situ"``)."""
    ax = axes_or_new(ax, (6.0, 2.6))
    t = np.asarray(case.closed_loop.t)
    markers = ("o", "s", "^", "D")
    art = {}
    if in_situ:
        art["in-situ"] = ax.plot(t, 1e3 * np.asarray(case.closed_loop.step_time), color="0.65", linewidth=0.8,
                                 label=f"in-situ ({DEFAULT_BACKEND})")
    names = list(case.timings) if backends is None else list(backends)
    for j, name in enumerate(names):
        tm = case.timings[name]
        style = dict(SERIES[j % len(SERIES)])
        if tm.every_step:
            art[name] = ax.plot(t[tm.steps], 1e3 * tm.per_step, label=name, **style)
        else:
            style.pop("linestyle")
            art[name] = ax.plot(t[tm.steps], 1e3 * tm.per_step, linestyle="none", marker=markers[j % 4],
                                markersize=3, label=name, **style)
    _log_time_axis(ax)
    ax.set(xlabel="t (s)", ylabel="step time (ms)")
    ax.legend(loc="upper right", ncols=2)
    return Drawn(ax.figure, {"step_time": ax}, art)


def plot_iteration_cost(cases: Sequence[BenchCase], backend: str = DEFAULT_BACKEND, *, ax=None) -> Drawn:
    """Per-step time against solver iterations (a marker per QP step) and the fit of
    :func:`~cmdlib.analysis.timing.iteration_cost`, per n_c (``artists`` keyed ``"n_c=<n>"``)."""
    ax = axes_or_new(ax, (6.0, 2.8))
    fits = {r["nc"]: r for r in iteration_cost(cases, backend)}
    art = {}
    for j, nc in enumerate(fits):
        style = SERIES[j % len(SERIES)]
        tms = [c.timings[backend] for c in cases if c.n_c == nc and backend in c.timings]
        it = np.concatenate([tm.iterations[tm.qp_solved] for tm in tms])
        t = np.concatenate([tm.per_step[tm.qp_solved] for tm in tms])
        f, key = fits[nc], f"n_c={nc}"
        art[key] = ax.plot(it, 1e3 * t, linestyle="none", marker="o", markersize=2.5, color=style["color"],
                           label=f"$n_c = {nc}$: {f['fixed_ms']:.3f} ms + {f['per_iteration_us']:.1f} us/iteration")
        grid = np.array([0.0, float(it.max())])
        art[key] += ax.plot(grid, f["fixed_ms"] + 1e-3 * f["per_iteration_us"] * grid, **style)
    ax.set(xlabel=f"{backend} iterations", ylabel="step time (ms)")
    ax.legend(loc="upper left")
    return Drawn(ax.figure, {"iterations": ax}, art)


def plot_scaling(pooled: Sequence[Mapping], *, ax=None) -> Drawn:
    """Worst (line), 99th percentile (x) and median QP step (dot) of the ``pooled`` records against n_c per
    backend, with the paper's figures (stars, :data:`cmdlib.paper.TIMING`) and its 10 ms loop
    (``artists`` keyed by backend, ``"paper"`` and ``"budget"``)."""
    ax = axes_or_new(ax, (6.0, 3.0))
    art = {}
    names = list(dict.fromkeys(r["backend"] for r in pooled))
    for j, name in enumerate(names):
        recs = sorted((r for r in pooled if r["backend"] == name), key=lambda r: r["nc"])
        nc = [r["nc"] for r in recs]
        style = SERIES[j % len(SERIES)]
        art[name] = ax.plot(nc, [r["max_ms"] for r in recs], marker="o", markersize=4, label=f"{name}", **style)
        art[name] += ax.plot(nc, [r["p99_ms"] for r in recs], marker="x", markersize=4, linestyle="none",
                             color=style["color"])
        art[name] += ax.plot(nc, [r["qp_median_ms"] for r in recs], marker=".", linestyle="none", color=style["color"])
    peaks = TIMING["peak_s"]
    art["paper"] = ax.plot(list(peaks), [1e3 * v for v in peaks.values()], "k*", markersize=9,
                           label=f"paper ({TIMING['solver']})")
    art["budget"] = [ax.axhline(1e3 * TIMING["loop_period_s"], **CONSTRAINT)]
    _log_time_axis(ax)
    ax.set(xlabel="$n_c$", ylabel="step time (ms)")
    ax.legend(loc="upper left", ncols=2)
    return Drawn(ax.figure, {"scaling": ax}, art)


def plot_traces(runs: Mapping[str, BenchCase], backend: str = DEFAULT_BACKEND) -> Drawn:
    """One panel per labelled case: the replayed step time of ``backend`` and the in-situ samples
    (``axes`` and ``artists`` keyed by label)."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(runs), 1, figsize=(6.0, 1.8 * len(runs)), squeeze=False)
    axes_by_label, art = {}, {}
    for ax, (label, case) in zip(axes[:, 0], runs.items()):
        drawn = plot_step_times(case, backends=[backend], in_situ=True, ax=ax)
        ax.text(0.01, 0.85, label, transform=ax.transAxes, fontsize=8)
        ax.set_xlabel("")
        axes_by_label[label] = ax
        art[label] = [a for lines in drawn.artists.values() for a in lines]
    axes[-1, 0].set_xlabel("t (s)")
    return Drawn(fig, axes_by_label, art)


def plot_loop_budget(cases: Sequence[BenchCase], backend: str = DEFAULT_BACKEND, *, ax=None) -> Drawn:
    """Replayed step times of several cases (one line each, by n_c) against the paper's 10 ms loop
    (``"budget"``) and its t_exec where it timed the same scenario and n_c (``"paper"``)."""
    ax = axes_or_new(ax, (6.0, 2.4))
    art = {}
    for j, case in enumerate(cases):
        tm = case.timings[backend]
        art[f"n_c={case.n_c}"] = ax.plot(case.closed_loop.t[tm.steps], 1e3 * tm.per_step,
                                         label=f"$n_c = {case.n_c}$", **SERIES[j % len(SERIES)])
    art["budget"] = [ax.axhline(1e3 * TIMING["loop_period_s"], **CONSTRAINT)]
    paper = {TIMING["peak_s"][c.n_c] for c in cases if TIMING["peak_scenario"].get(c.n_c) == c.scenario}
    art["paper"] = [ax.axhline(1e3 * v, **PAPER_LINE) for v in sorted(paper)]
    ax.set_yscale("log")
    ax.yaxis.set_major_formatter("{x:g}")
    ax.set(xlabel="t (s)", ylabel="step time (ms)")
    ax.legend(loc="center right")
    return Drawn(ax.figure, {"step_time": ax}, art)


def plot_horizon_comparison(results: Sequence) -> Drawn:
    """Left (``"xy"``): the paths of ``results`` in the plane against the reference; right (``"error"``): the
    distance from the reference, one line per result labelled by its ``n_c``."""
    import matplotlib.pyplot as plt

    fig, (ax_xy, ax_e) = plt.subplots(1, 2, figsize=(9.0, 3.0), gridspec_kw={"width_ratios": [1.3, 1]})
    xy = plot_xy_trajectory(list(results), ax=ax_xy)
    lines = []
    for j, res in enumerate(results):
        e = tracking_error(res)
        lines += ax_e.plot(res.t, np.hypot(e[:, 0], e[:, 1]), label=f"$n_c = {res.settings['n_c']}$",
                           **SERIES[j % len(SERIES)])
    ax_e.set(xlabel="t (s)", ylabel="position error (m)")
    ax_e.legend(loc="upper right")
    return Drawn(fig, {"xy": ax_xy, "error": ax_e}, {**xy.artists, "error": lines})
