"""Measurements of a closed-loop run: plain functions of its time series (Section IV).

Each function takes a run (a :class:`cmdlib.closedloop.SimulationResult`, or anything with the
same arrays, see :class:`Trajectory`) and returns a number or a small value;
:meth:`cmdlib.closedloop.SimulationResult.summary` collects them.  :func:`summary_rows` turns
the summaries of several runs into table rows for :func:`cmdlib.report.markdown_table`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from cmdlib.closedloop.references import AXES
from cmdlib.model import OUTPUT_NAMES, OUTPUT_STATE_INDICES, STATE_NAMES

__all__ = ["Trajectory", "CONSTRAINED_STATES", "max_abs_input", "input_violation", "output_violation",
           "StoppingMeasure", "stopping_distance_and_time", "mas_entry_time", "cross_coupling_peak",
           "tracking_error", "final_tracking_error", "overshoot", "longest_run", "summary_rows"]

#: The softly constrained outputs of (37) and their state indices.
CONSTRAINED_STATES = dict(zip(OUTPUT_NAMES, OUTPUT_STATE_INDICES))
#: Velocity state of each translation axis.
_VELOCITY_OF_AXIS = {"x": STATE_NAMES.index("v_x"), "y": STATE_NAMES.index("v_y")}


class Trajectory(Protocol):
    """What the measurements read from a run (the arrays of a SimulationResult)."""

    t: np.ndarray                  # (N,) s
    x: np.ndarray                  # (N, 8) states
    u: np.ndarray                  # (N, 4) applied torques, N m
    ref: np.ndarray                # (N, 3) references (r_x, r_y, r_phi)
    in_mas: np.ndarray             # (N,) bool
    excess: np.ndarray             # (N,) max |u| - torque limit before the safety clip, N m
    settings: Mapping[str, Any]    # the run's settings (limits, T_s, ...)


def max_abs_input(result: Trajectory) -> float:
    """Largest applied wheel torque ``max_k max_i |tau_i,k|``, N m (after the controller's safety clip)."""
    return float(np.max(np.abs(result.u)))


def input_violation(result: Trajectory, limit: float | None = None) -> float:
    """Largest excess of the controller's own input over the torque limit, before its safety clip.

    ``max_k (max_i |u_i,k| - tau_bar)`` (N m) of the input the controller computed (the law (32)
    from the QP's solution or from the safe action), read from ``result.excess``: <= 0 when the
    hard input constraint (37) held without the clip.  The applied input is clipped to the limit,
    so :func:`max_abs_input` alone cannot show a violation.

    ``limit`` measures against another torque limit, N m (default: the controller's own,
    ``settings["torque_limit"]``, against which ``excess`` was recorded):
    ``max_k (excess_k + torque_limit) - limit``.
    """
    worst = float(np.max(result.excess))
    if limit is None:
        return worst
    own = result.settings.get("torque_limit")
    if own is None:
        raise ValueError("result.settings has no torque_limit, so excess cannot be moved to limit=")
    return worst + float(own) - float(limit)


def output_violation(result: Trajectory, limits: Mapping[str, float] | None = None) -> dict:
    """``{name: max_k |x_i,k| - limit_i}`` per softly constrained state of (37), positive = violated
    by that much (rad, m/s, rad/s).

    ``limits``: ``{"theta_p": .., "v_x": .., "v_y": .., "phi_dot": ..}`` (default: the
    controller's); states without a limit are left out.
    """
    if limits is None:
        limits = result.settings.get("output_limits") or {}
    return {name: float(np.max(np.abs(result.x[:, i])) - float(limits[name]))
            for name, i in CONSTRAINED_STATES.items() if limits.get(name) is not None}


@dataclass(frozen=True)
class StoppingMeasure:
    """Stopping figures of a regulation run from an initial velocity (paper Section IV-C)."""

    axis: str  # axis of motion ("y" for an initial v_y)
    v0: float  # initial velocity along it, m/s
    # displacement (p - p_0) sign(v0) at the instant the velocity first falls to zero, m (see
    # :func:`stopping_distance_and_time`). None if the velocity never returns to zero
    stopping_distance: float | None
    stopping_time: float | None  # that instant, s. None if it never happens
    max_excursion: float  # max_k |p_k - p_0| over the whole run, m
    # how far the position later crosses the reference on the other side, max(0, -min_k (p_k - r_k) sign(v0)) after the
    # stop, m ("no overshoot" in Fig 9)
    return_overshoot: float | None
    mas_entry_time: float | None  # :func:`mas_entry_time`, s (paper: 0.56 s from v_y = 1 m/s). None if never


def stopping_distance_and_time(result: Trajectory, *, axis: str = "y") -> StoppingMeasure:
    """Stopping distance, stopping time and MAS entry time of a regulation run.

    Definition (used for the paper's "stopping distance of 0.53 m, taking 0.56 s for the
    system to enter S_MAS" from v_y = 1 m/s): the robot starts with velocity ``v0`` along
    ``axis``; the *stopping time* ``t*`` is the first instant at which the velocity
    ``v sign(v0)`` reaches 0 (linearly interpolated between the two samples around the
    sign change); the *stopping distance* is the displacement ``(p(t*) - p_0) sign(v0)``
    with ``p(t*)`` from the sampled position before the crossing plus the trapezoidal
    integral of the interpolated velocity up to ``t*``. The MAS entry time is
    :func:`mas_entry_time`. (The body-frame v_y equals dy/dt while phi = 0, as in this run.)
    ValueError if the initial velocity along ``axis`` ("y" or "x") is zero.
    """
    if axis not in _VELOCITY_OF_AXIS:
        raise ValueError(f"axis must be 'x' or 'y', got {axis!r}")
    ip, iv = AXES[axis], _VELOCITY_OF_AXIS[axis]
    p = result.x[:, ip] - result.x[0, ip]
    v0 = float(result.x[0, iv])
    if abs(v0) <= 1e-12:
        raise ValueError(f"stopping_distance_and_time needs a non-zero initial v_{axis}, got {v0!r}")
    sgn = math.copysign(1.0, v0)
    v = result.x[:, iv] * sgn
    pp = p * sgn
    t = result.t
    idx = np.flatnonzero(v <= 0.0)
    dist = t_stop = overs = None
    if idx.size:
        k = int(idx[0])
        frac = v[k - 1] / (v[k - 1] - v[k])  # in (0, 1]
        dt = frac * (t[k] - t[k - 1])
        t_stop = float(t[k - 1] + dt)
        dist = float(pp[k - 1] + 0.5 * v[k - 1] * dt)
        r = (result.ref[:, ip] - result.x[0, ip]) * sgn
        overs = float(max(0.0, -np.min(pp[k:] - r[k:])))
    return StoppingMeasure(axis=axis, v0=v0, stopping_distance=dist, stopping_time=t_stop,
                           max_excursion=float(np.max(np.abs(p))), return_overshoot=overs,
                           mas_entry_time=mas_entry_time(result))


def mas_entry_time(result: Trajectory) -> float | None:
    """Time the state enters the MAS for good: ``t_k`` of the first ``k`` with ``in_mas`` true
    from ``k`` on (``None`` if the run ends outside the MAS)."""
    m = np.asarray(result.in_mas, dtype=bool)
    if m.size == 0 or not m[-1]:
        return None
    out = np.flatnonzero(~m)
    k = 0 if out.size == 0 else int(out[-1]) + 1
    return float(result.t[k])


def cross_coupling_peak(result: Trajectory) -> float:
    """``max_k |phi_k - r_phi,k|``, rad: the v_x-phi cross-coupling of Fig 11."""
    i = AXES["phi"]
    return float(np.max(np.abs(result.x[:, i] - result.ref[:, i])))


def tracking_error(result: Trajectory) -> np.ndarray:
    """Tracking error ``C x_k - r_k`` (N, 3) at every instant: x (m), y (m), phi (rad)."""
    return result.x[:, :len(AXES)] - result.ref


def final_tracking_error(result: Trajectory) -> np.ndarray:
    """Tracking error ``C x - r`` (3,) at the last instant."""
    return tracking_error(result)[-1].copy()


def overshoot(result: Trajectory, axis: str) -> float:
    """Overshoot of a step response along ``axis``.

    With ``r_0`` and ``r_end`` the first and last reference values, the overshoot is
    ``max(0, max_k (p_k - r_end) sign(r_end - r_0))`` (m or rad), taken over the samples at
    and after the step; ValueError if the reference does not change along ``axis``.
    """
    if axis not in AXES:
        raise ValueError(f"axis must be one of {sorted(AXES)}, got {axis!r}")
    i = AXES[axis]
    r0, r1 = result.ref[0, i], result.ref[-1, i]
    if r1 == r0:
        raise ValueError(f"the reference does not step along {axis!r}")
    k_step = int(np.flatnonzero(result.ref[:, i] != r0)[0])
    sgn = math.copysign(1.0, r1 - r0)
    return float(max(0.0, np.max((result.x[k_step:, i] - r1) * sgn)))


def longest_run(flags: Any) -> int:
    """Length of the longest run of consecutive true entries of ``flags`` (N,) (0 if none)."""
    f = np.concatenate(([False], np.asarray(flags, dtype=bool).reshape(-1), [False]))
    edges = np.flatnonzero(np.diff(f.astype(np.int8)))
    return int(np.max(edges[1::2] - edges[::2])) if edges.size else 0


def _lookup(summary: Mapping[str, Any], path: str) -> Any:
    """``summary["a"]["b"][1]`` for the path ``"a.b.1"`` (an integer part indexes a list)."""
    value: Any = summary
    for part in path.split("."):
        if value is None:
            return None
        value = value[int(part)] if isinstance(value, (list, tuple)) else value[part]
    return value


def summary_rows(summaries: Mapping[str, Mapping[str, Any]], columns: Mapping[str, Any],
                 *, label: str = "run") -> list[dict]:
    """Table rows from the summaries of several runs (for :func:`cmdlib.report.markdown_table`).

    One row per run, ``{label: name, header: value, ...}``; a value below a ``None`` on its path
    (e.g. ``"stopping.stopping_distance"`` of a run without stopping figures) is ``None``.

    Parameters
    ----------
    summaries : mapping
        Run name -> :meth:`SimulationResult.summary` (or any nested dict of the same kind).
    columns : mapping
        Column header -> the summary value to show: a dotted path into the summary
        (``"max_abs_output.theta_p"``, ``"rms_tracking_error.1"`` for the y entry of a list),
        or a pair ``(path, scale)`` to multiply a number (``("step_time_max", 1e3)`` for ms).
    label : str
        Header of the first column, which holds the run name.

    Raises
    ------
    ValueError
        For an empty path, a scale that is not a finite number, or a path a summary does
        not have (the message names the column and the run).
    """
    specs = {}
    for header, spec in columns.items():
        path, scale = (spec, None) if isinstance(spec, str) else spec
        if not path:
            raise ValueError(f"column {header!r} needs a summary path, got {spec!r}")
        if scale is not None and not (isinstance(scale, (int, float)) and math.isfinite(scale)):
            raise ValueError(f"scale of column {header!r} must be a finite number, got {scale!r}")
        specs[header] = (path, scale)
    rows = []
    for name, summary in summaries.items():
        row = {label: name}
        for header, (path, scale) in specs.items():
            try:
                value = _lookup(summary, path)
            except (KeyError, IndexError, ValueError) as exc:
                raise ValueError(f"column {header!r}: run {name!r} has no summary value {path!r}") from exc
            row[header] = value * scale if scale is not None and value is not None else value
        rows.append(row)
    return rows
