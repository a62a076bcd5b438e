r"""Figures of the studies beyond the paper: a waypoint run (Section VI) and offset-free tracking (Section V).

Each function takes results (and optionally axes) and draws; the offset-free runs come from
:func:`cmdlib.analysis.fig14.offset_free_study`.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from cmdlib.controller import OffsetFreeMPC

from .closedloop import plot_xy_trajectory
from .style import Drawn, axes_grid

__all__ = ["plot_waypoint_run", "plot_offset_free"]


def plot_waypoint_run(result, waypoints, *, axes=None):
    """A run with a :func:`cmdlib.closedloop.waypoint_reference` through the ``waypoints`` (n, 3) on 2
    ``axes`` (optional): panels ``"path"`` (x-y path, waypoints as squares) and ``"velocity"`` (``v_x``
    solid, ``v_y`` dashed, ten times the largest wheel torque in grey, the unit velocity limits dotted)."""
    fig, ax = axes_grid(axes, ("path", "velocity"), 1, 2, (9, 3.2), sharex=False)
    path, vel = ax["path"], ax["velocity"]
    W = np.asarray(waypoints, dtype=float)
    art = {"path": [a for lines in plot_xy_trajectory(result, labels=["closed loop"], ax=path).artists.values()
                    for a in lines]}
    art["path"] += path.plot(W[:, 0], W[:, 1], "ks", label="waypoints")
    path.legend(loc="center")
    art["velocity"] = [vel.plot(result.t, result.x[:, 4], "k-", label="$v_x$")[0],
                       vel.plot(result.t, result.x[:, 5], "k--", label="$v_y$")[0],
                       vel.plot(result.t, np.abs(result.u).max(axis=1) * 10, "0.6", label=r"$10\,\max_i |\tau_i|$")[0],
                       vel.axhline(1.0, color="0.3", lw=0.6, ls=":"), vel.axhline(-1.0, color="0.3", lw=0.6, ls=":")]
    vel.set_xlabel("$t$ (s)")
    vel.legend(loc="lower left", ncols=3, fontsize="small")
    return Drawn(fig, ax, art)


def plot_offset_free(runs: Mapping[str, tuple], *, axis: str = "x", ylim: float = 15.0, axes=None):
    """Tracking error along ``axis`` ("x" or "y") and disturbance estimate of the runs (label ->
    (SimulationResult, controller)) of :func:`cmdlib.analysis.fig14.offset_free_study` on 2 ``axes``
    (optional): panels ``"error"`` (mm, within ``+- ylim``) and ``"estimate"`` (``||V d_hat||_inf``, mN m,
    for the runs whose controller has an observer)."""
    i = {"x": 0, "y": 1}.get(axis)
    if i is None:
        raise ValueError(f"axis must be 'x' or 'y', got {axis!r}")
    fig, ax = axes_grid(axes, ("error", "estimate"), 1, 2, (9, 3.0), sharex=False)
    err, est = ax["error"], ax["estimate"]
    art = {"error": [], "estimate": []}
    for (name, (res, ctrl)), style in zip(runs.items(), ("k-", "k--", "k:", "0.5", "0.7")):
        art["error"] += err.plot(res.t, 1e3 * (res.x[:, i] - res.ref[:, i]), style, label=name)
        if isinstance(ctrl, OffsetFreeMPC):
            art["estimate"] += est.plot(res.t, 1e3 * np.abs(ctrl.estimates @ ctrl.V.T).max(axis=1), style, label=name)
    err.set(ylim=(-ylim, ylim), xlabel="$t$ (s)", ylabel=f"${axis} - r_{axis}$ (mm)")
    err.legend(loc="upper right", fontsize="small")
    est.set(xlabel="$t$ (s)", ylabel=r"$\|V \hat d\|_\infty$ (mN m)")
    return Drawn(fig, ax, art)
