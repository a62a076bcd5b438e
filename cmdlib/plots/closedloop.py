"""Plots of closed-loop results in the layout of the paper's Figs 7-11, and of the model and
controller they rest on (Sections II-III).

Every function takes computed results (:class:`cmdlib.closedloop.SimulationResult`, state
trajectories, a :class:`cmdlib.controller.ControllerDesign`) and optionally the axes to draw on,
draws, and returns what it drew as a :class:`Drawn` (figure, axes by panel name, artists by
panel name). Nothing here computes: limits come from ``result.settings``, values straight from
the results' arrays.
"""

from __future__ import annotations

import numpy as np

from cmdlib.model import OUTPUT_NAMES, OUTPUT_STATE_INDICES, STATE_NAMES
from cmdlib.plots.style import (FIG10_REFERENCE, REFERENCE, SERIES, STATE_LABELS, Drawn, axes_grid, axes_or_new,
                                draw_series, limit_lines)

__all__ = ["draw_panels", "plot_step_response", "plot_regulation", "plot_xy_trajectory", "plot_state_traces",
           "plot_exec_time", "plot_state_comparison", "plot_path_difference", "plot_preview_gains", "plot_run_comparison"]

_AXIS_INDEX = {"x": 0, "y": 1, "phi": 2}
_VELOCITY = {"x": "v_x", "y": "v_y", "phi": "phi_dot"}
_POSITION_LABEL = {"x": r"$x$ (m)", "y": r"$y$ (m)", "phi": r"$\phi$ (rad)"}
_OUTPUT_LIMIT_OF_STATE = dict(zip(OUTPUT_STATE_INDICES, OUTPUT_NAMES))
#: Panels of the four wheels: result field, legend label of wheel %d, axis label.
_WHEEL_PANELS = {"tau": ("u", r"\tau_{%d}", r"$\tau$ (N m)"), "c0": ("c0", r"c_{0,%d}", r"$c_0$ (N m)"),
                 "c_inf": ("c_inf", r"c_{\infty,%d}", r"$c_\infty$ (N m)")}


def draw_panels(result, ax, states=None) -> dict:
    """Draw a closed loop on the named panels ``ax`` (name -> Axes) in the layout of Figs 7-9 and 12-15.

    ``"tau"`` (with the limits, dot-dashed), ``"c0"``, ``"c_inf"`` (the four wheels), ``"J"``,
    ``"t_exec"`` (:func:`plot_exec_time`) or a state: the panel's name or ``states[name]``, a position
    with its dashed reference, another state with its limits.  The last two panels get the time
    label.  Returns the artists by panel name.
    """
    t, limits, art = result.t, result.settings.get("output_limits") or {}, {}
    for name, a in ax.items():
        if name == "t_exec":
            art[name] = plot_exec_time(result, ax=a).artists["t_exec"]
            continue
        if name in _WHEEL_PANELS:
            field, sub, label = _WHEEL_PANELS[name]
            wheels = [f"${sub % (j + 1)}$" for j in range(4)]
            art[name] = draw_series(a, t, getattr(result, field), wheels, "steps-post")
            if name == "tau":
                art[name] += limit_lines(a, result.settings.get("torque_limit"))
                a.legend(ncol=2, loc="best")
        elif name == "J":
            art[name], label = draw_series(a, t, result.J, None), r"$J$"
        else:
            state = (states or {}).get(name, name)
            i, label = STATE_NAMES.index(state), STATE_LABELS[STATE_NAMES.index(state)]
            art[name] = draw_series(a, t, result.x[:, i], None)
            if i < 3:
                art[name] += a.plot(t, result.ref[:, i], drawstyle="steps-post", **REFERENCE)
            else:
                art[name] += limit_lines(a, limits.get(state))
        a.set_ylabel(label)
    for a in list(ax.values())[-2:]:
        a.set_xlabel("t (s)")
    return art


def _response(result, axis, axes):
    names = ("tau", "c0", "c_inf", "J", "position", "theta_p", "velocity", "t_exec")
    fig, ax = axes_grid(axes, names, 4, 2, (7.2, 7.5))
    return Drawn(fig, ax, draw_panels(result, ax, {"position": STATE_NAMES[_AXIS_INDEX[axis]],
                                                   "velocity": _VELOCITY[axis]}))


def plot_step_response(result, *, axis: str | None = None, axes=None) -> Drawn:
    """Step response in the layout of Fig 7 (y step) / Fig 8 (x step).

    Panels ``tau`` (with the limits, dot-dashed), ``c0``, ``c_inf``, ``J``, ``position`` (with its
    dashed reference), ``theta_p`` and the ``velocity`` along the step (with limits), ``t_exec``:
    the caller's 8 ``axes`` in that order or a new 4 x 2 figure.  ``axis`` is the stepped
    component (default the one whose reference changes, "y" if none).  Returns the
    :class:`Drawn` keyed by those panel names.
    """
    if axis is None:
        moving = [a for a, i in _AXIS_INDEX.items() if np.ptp(result.ref[:, i]) > 0]
        axis = moving[0] if moving else "y"
    if axis not in _AXIS_INDEX:
        raise ValueError(f"axis must be one of {sorted(_AXIS_INDEX)}, got {axis!r}")
    return _response(result, axis, axes)


def plot_regulation(result, *, axes=None) -> Drawn:
    """Regulation after a v_y disturbance in the layout of Fig 9: the panels of
    :func:`plot_step_response` with the y position (reference at the origin), theta_p and v_y."""
    return _response(result, "y", axes)


def plot_xy_trajectory(results, labels=None, *, ax=None) -> Drawn:
    """Path in the plane against the figure-of-8 reference (Fig 10) on ``ax``.

    The first result's reference is yellow and dashed, the results follow :data:`SERIES`
    (``labels`` default ``"n_c = <n_c>"``); ``artists["reference"]`` and ``artists[label]``.
    """
    results = [results] if hasattr(results, "x") else list(results)
    if labels is None:
        labels = [rf"$n_c = {r.settings.get('n_c')}$" for r in results]
    if len(labels) != len(results):
        raise ValueError(f"labels must have one entry per result ({len(results)}), got {len(labels)}")
    ax = axes_or_new(ax, (5.5, 3.0))
    art = {"reference": [ax.plot(results[0].ref[:, 0], results[0].ref[:, 1], label="reference", **FIG10_REFERENCE)[0]]}
    for j, (res, lab) in enumerate(zip(results, labels)):
        art[lab] = [ax.plot(res.x[:, 0], res.x[:, 1], label=lab, **SERIES[j % len(SERIES)])[0]]
    ax.set(xlabel=r"$x$ (m)", ylabel=r"$y$ (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="upper right")
    return Drawn(ax.figure, {"xy": ax}, art)


def plot_state_traces(result, *, axes=None) -> Drawn:
    """All eight states against time (Fig 11), references dashed, limits dot-dashed; one of the 8
    ``axes`` per state in the paper's order (a new 4 x 2 figure if omitted), keyed by state name."""
    fig, ax = axes_grid(axes, STATE_NAMES, 4, 2, (7.2, 7.0))
    limits = result.settings.get("output_limits") or {}
    art = {}
    for i, name in enumerate(STATE_NAMES):
        a = ax[name]
        art[name] = draw_series(a, result.t, result.x[:, i], None)
        if i < 3:
            art[name].append(a.plot(result.t, result.ref[:, i], **REFERENCE)[0])
        if i in _OUTPUT_LIMIT_OF_STATE:
            art[name] += limit_lines(a, limits.get(_OUTPUT_LIMIT_OF_STATE[i]))
        a.set_ylabel(STATE_LABELS[i])
    for name in STATE_NAMES[-2:]:
        ax[name].set_xlabel("t (s)")
    return Drawn(fig, ax, art)


def plot_exec_time(result, ax=None) -> Drawn:
    """Controller execution time per step in ms (the t_exec panel of Fig 7): the whole step (solid)
    and the QP solve (dotted), ``artists["t_exec"] = [step line, solve line]``."""
    ax = axes_or_new(ax, (5.5, 2.0))
    lines = [ax.plot(result.t, 1e3 * result.step_time, label="step", **SERIES[0])[0],
             ax.plot(result.t, 1e3 * result.solve_time, label="QP solve", **SERIES[1])[0]]
    ax.set(ylabel=r"$t_{exec}$ (ms)", ylim=(0, None))
    ax.legend(loc="upper right")
    return Drawn(ax.figure, {"t_exec": ax}, {"t_exec": lines})


def plot_state_comparison(t, trajectories, states=("theta_p", "v_y"), *, axes=None) -> Drawn:
    """Chosen ``states`` (one panel each) of several ``trajectories`` ``{label: (n, 8)}`` on the time
    grid ``t`` (Section II): the first solid, the others in the next :data:`SERIES` styles."""
    states = list(states)
    unknown = [s for s in states if s not in STATE_NAMES]
    if unknown:
        raise ValueError(f"states must be among {STATE_NAMES}, got {unknown}")
    fig, ax = axes_grid(axes, states, 1, len(states), (7.2, 2.6), sharex=False)
    art = {name: [] for name in states}
    for j, (label, X) in enumerate(trajectories.items()):
        X = np.asarray(X, dtype=float)
        for name in states:
            art[name] += ax[name].plot(t, X[:, STATE_NAMES.index(name)], label=label, **SERIES[j % len(SERIES)])
    for name in states:
        ax[name].set_xlabel("t (s)")
        ax[name].set_ylabel(STATE_LABELS[STATE_NAMES.index(name)])
    ax[states[0]].legend(loc="best")
    return Drawn(fig, ax, art)


def plot_path_difference(t, x_a, x_b, labels=("a", "b"), *, axes=None) -> Drawn:
    """Two state trajectories ``x_a``, ``x_b`` (n, 8) on ``t``: panel ``"path"`` (y against x, ``x_a``
    solid, ``x_b`` dotted) and ``"difference"`` (``max_i |x_a,i - x_b,i|``, logarithmic, from the
    second sample on)."""
    fig, ax = axes_grid(axes, ("path", "difference"), 1, 2, (7.2, 2.8), sharex=False)
    x_a, x_b, t = np.asarray(x_a, dtype=float), np.asarray(x_b, dtype=float), np.asarray(t, dtype=float)
    art = {"path": [ax["path"].plot(x_a[:, 0], x_a[:, 1], label=labels[0], **SERIES[0])[0],
                    ax["path"].plot(x_b[:, 0], x_b[:, 1], label=labels[1], **SERIES[1])[0]]}
    ax["path"].set(xlabel=STATE_LABELS[0], ylabel=STATE_LABELS[1])
    ax["path"].legend(loc="best")
    art["difference"] = ax["difference"].semilogy(t[1:], np.abs(x_a - x_b).max(axis=1)[1:], **SERIES[0])
    ax["difference"].set(xlabel="t (s)", ylabel="largest state difference")
    return Drawn(fig, ax, art)


def plot_preview_gains(design, *, wheel: int = 0, ax=None) -> Drawn:
    """The preview feedforward gains P of (32) from each previewed block to wheel ``wheel`` (row of
    ``design.P``): panel ``"P"``, one line per reference component against j = 1 .. n_r + 1."""
    P = np.asarray(design.P, dtype=float)
    blocks = P.shape[1] // 3
    if not 0 <= wheel < P.shape[0]:
        raise ValueError(f"wheel must be in 0..{P.shape[0] - 1}, got {wheel!r}")
    ax = axes_or_new(ax, (7.2, 2.6))
    gains = P[wheel].reshape(blocks, 3)
    j = np.arange(1, blocks + 1)
    lines = [ax.plot(j, gains[:, c], marker="o", label=name, **SERIES[c])[0]
             for c, name in enumerate((r"$r_x$", r"$r_y$", r"$r_\phi$"))]
    ax.set(xlabel=r"preview block $j$ (reference $r_{k+j}$)",
           ylabel=rf"$P$ entry, wheel {wheel + 1}" + "\n(N m / m, N m / rad)")
    ax.legend(ncol=3)
    return Drawn(ax.figure, {"P": ax}, {"P": lines})


def plot_run_comparison(runs, *, axis: str = "y", xlim=None, axes=None) -> Drawn:
    """Several closed loops ``{label: SimulationResult}`` of one scenario: panels ``"position"``
    (along ``axis``, the first run's reference dashed) and ``"c_inf"`` (its first entry), in the
    time window ``xlim``."""
    if axis not in _AXIS_INDEX:
        raise ValueError(f"axis must be one of {sorted(_AXIS_INDEX)}, got {axis!r}")
    runs = dict(runs)
    if not runs:
        raise ValueError("runs must hold at least one result")
    fig, ax = axes_grid(axes, ("position", "c_inf"), 1, 2, (7.2, 2.6))
    i = _AXIS_INDEX[axis]
    art = {"position": [], "c_inf": []}
    for j, (label, res) in enumerate(runs.items()):
        art["position"] += ax["position"].plot(res.t, res.x[:, i], label=label, **SERIES[j % len(SERIES)])
        art["c_inf"] += ax["c_inf"].plot(res.t, res.c_inf[:, 0], drawstyle="steps-post", **SERIES[j % len(SERIES)])
    first = next(iter(runs.values()))
    art["position"] += ax["position"].plot(first.t, first.ref[:, i], drawstyle="steps-post", **REFERENCE)
    ax["position"].set_ylabel(_POSITION_LABEL[axis])
    ax["c_inf"].set_ylabel(r"$c_{\infty,1}$ (N m)")
    for a in ax.values():
        a.set_xlabel("t (s)")
        if xlim is not None:
            a.set_xlim(*xlim)
    ax["position"].legend(loc="best")
    return Drawn(fig, ax, art)
