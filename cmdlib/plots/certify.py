"""Figures of the worst-case certificate (:mod:`cmdlib.analysis.certify`, a report or its JSON).

:func:`plot_worst_cases`: where the worst samples lie; :func:`plot_calibration`: the measured
step time against iterations with the fitted per-iteration cost.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from cmdlib.model import STATE_NAMES
from cmdlib.plots.style import SERIES, STATE_LABELS, Drawn

__all__ = ["worst_case_coordinates", "plot_worst_cases", "plot_calibration"]

_V_Y, _THETA_P = STATE_NAMES.index("v_y"), STATE_NAMES.index("theta_p")


def worst_case_coordinates(report: Mapping, start: str = "cold") -> dict[str, np.ndarray]:
    """The plotted coordinates of the report's worst points, sorted by increasing ``start`` count:
    ``v_y``, ``theta_p``, ``ex`` (x - r_x), ``ey`` (y - r_y), ``iterations``."""
    if start not in ("cold", "warm"):
        raise ValueError(f"start must be 'cold' or 'warm', got {start!r}")
    pts = list(report["worst_points"])
    if not pts:
        raise ValueError("report has no worst_points")
    x = np.array([p["x"] for p in pts], dtype=float)
    r = np.array([p["r_next"] for p in pts], dtype=float)
    it = np.array([p[f"{start}_iterations"] for p in pts], dtype=float)
    order = np.argsort(it, kind="stable")
    return {"v_y": x[order, _V_Y], "theta_p": x[order, _THETA_P], "ex": (x[:, 0] - r[:, 0])[order],
            "ey": (x[:, 1] - r[:, 1])[order], "iterations": it[order]}


def _box_outline(ax, half_x: float, half_y: float):
    return ax.plot([-half_x, half_x, half_x, -half_x, -half_x], [-half_y, -half_y, half_y, half_y, -half_y],
                   color="0.45", linestyle="-.", linewidth=0.9)


def plot_worst_cases(report: Mapping, *, figsize=(7.0, 5.4)) -> Drawn:
    """The worst samples in the (v_y, theta_p) and (x - r_x, y - r_y) planes, coloured by iterations.

    Panels ``cold-velocity``, ``cold-position``, ``warm-velocity``, ``warm-position``; the
    dash-dotted rectangle of the velocity panels is the sampled box.
    """
    import matplotlib.pyplot as plt

    fig, grid = plt.subplots(2, 2, figsize=figsize, squeeze=False, layout="constrained")
    box = report["sampling"]["box"]
    axes, art = {}, {}
    for row, start in enumerate(("cold", "warm")):
        c = worst_case_coordinates(report, start)
        for col, (kind, xk, yk, xl, yl) in enumerate((
                ("velocity", "v_y", "theta_p", STATE_LABELS[_V_Y], STATE_LABELS[_THETA_P]),
                ("position", "ex", "ey", r"$x - r_x$ (m)", r"$y - r_y$ (m)"))):
            ax = grid[row, col]
            sc = ax.scatter(c[xk], c[yk], c=c["iterations"], s=9, cmap="viridis", linewidths=0)
            lines = _box_outline(ax, box["v_y"], box["theta_p"]) if kind == "velocity" else []
            ax.set(xlabel=xl, ylabel=yl)
            ax.set_title(f"{start} start, $n_c = {report['n_c']}$ ({len(c['iterations'])} worst samples)")
            fig.colorbar(sc, ax=ax, label=f"{start} iterations")
            axes[f"{start}-{kind}"] = ax
            art[f"{start}-{kind}"] = [sc, *lines]
    return Drawn(fig, axes, art)


def plot_calibration(report: Mapping, *, ax=None) -> Drawn:
    """Measured step time (fastest run) against DAQP iterations, with the fitted per-iteration cost."""
    import matplotlib.pyplot as plt

    ax = plt.subplots(figsize=(5.0, 3.0), layout="constrained")[1] if ax is None else ax
    cal, tm = report["calibration"], report["timing"]
    it, ms = np.asarray(cal["iterations"], dtype=float), np.asarray(cal["min_ms"], dtype=float)
    pts = ax.plot(it, ms, linestyle="none", marker="o", markersize=2.5, color=SERIES[0]["color"],
                  label="fastest of the timed runs")
    grid = np.array([0.0, max(float(it.max()), float(report["bound"]["cold"]["iterations"]))])
    line = ax.plot(grid, tm["intercept_ms"] + tm["per_iteration_ms"] * grid, color=SERIES[1]["color"],
                   label=f"{tm['intercept_ms']:.3f} ms + {1e3 * tm['per_iteration_ms']:.2f} us/iteration")
    ax.set(xlabel="DAQP iterations", ylabel="step time (ms)")
    ax.legend(loc="upper left")
    return Drawn(ax.figure, {"calibration": ax}, {"calibration": pts + line})
