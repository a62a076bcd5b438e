r"""Beyond the paper: the studies of Section VI's future work and of Section V's remedy.

The controllers live in :mod:`cmdlib.controller` (move blocking in
:mod:`cmdlib.controller.blocking`, the disturbance observer and :class:`OffsetFreeMPC` in
:mod:`cmdlib.controller.offset_free`), the waypoint reference in
:mod:`cmdlib.closedloop.references`.  This module runs and measures them:

* :func:`blocking_study`: several (blocked or full) designs on one scenario, with step times
  replayed by :func:`replay_step_times` (Sections III-H and VI);
* :func:`waypoint_arrivals`, :func:`waypoint_rows`, :func:`limit_rows`: when a run through
  sparse waypoints reached each one and how close it came to its limits (Section VI);
* :class:`InputDisturbancePlant`, :func:`final_error_rows`: the linear model with a constant
  input disturbance, the case the observer is built for;
* :func:`run_offset_free_experiment`, :func:`offset_free_study`, :func:`offset_free_rows`: the
  observer on the experiment-like plant of :mod:`cmdlib.analysis.experiment`, against the
  x offset of Fig. 14 (Section V).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from cmdlib.closedloop import (Reference, SimulationResult, final_tracking_error, get_scenario, scenario_settings,
                               simulate)
from cmdlib.controller.blocking import BlockedDesign
from cmdlib.controller import (ControllerDesign, DualModeMPC, OffsetFreeMPC, blocked_design,
                               design_controller, make_blocks, make_controller, observer_gain, offset_free_design,
                               paper_settings)
from cmdlib.model import discretise, linearise

from cmdlib.validate import check_count
from .experiment import prototype_settings, run_experiment

__all__ = [
    "BlockingRow",
    "BlockingStudy",
    "replay_step_times",
    "blocking_study",
    "blocking_designs",
    "blocking_findings",
    "waypoint_arrivals",
    "waypoint_rows",
    "limit_rows",
    "InputDisturbancePlant",
    "final_error_rows",
    "run_offset_free_experiment",
    "offset_free_study",
    "offset_free_rows",
]


# --------------------------------------------------------------------------- move blocking
@dataclass(frozen=True)
class BlockingRow:
    """Figures of one controller in :func:`blocking_study`.

    Attributes
    ----------
    label : str
    n_c, n_r, n_blocks : int
        Horizons and number of perturbation blocks (n_blocks = n_c without blocking).
    dof : int
        QP degrees of freedom.
    mas_rows : int
        Constraint rows of the QP.
    rms_position_error, max_position_error : float
        RMS and peak of |(x, y) - (r_x, r_y)| over the run, m.
    step_time_median_s, step_time_max_s : float
        Controller step time, s: minimum over ``repeats`` replays of the run's states and
        previews through a fresh controller (the first, cold-start step excluded from the
        max), so other processes on the machine inflate it less than the in-loop sample.
    max_abs_input : float
        Peak |tau|, N m.
    n_safe_actions : int
        Failed solves replaced by the safe action.
    """

    label: str
    n_c: int
    n_r: int
    n_blocks: int
    dof: int
    mas_rows: int
    rms_position_error: float
    max_position_error: float
    step_time_median_s: float
    step_time_max_s: float
    max_abs_input: float
    n_safe_actions: int


@dataclass(frozen=True, eq=False)
class BlockingStudy:
    """Result of :func:`blocking_study`: one row and one closed-loop run per controller.

    Attributes
    ----------
    rows : tuple of BlockingRow
    results : dict
        label -> :class:`cmdlib.closedloop.SimulationResult`.
    """

    rows: tuple[BlockingRow, ...]
    results: dict

    def table(self) -> list[dict]:
        """Rows as dicts (for a pandas-free Markdown table).

        Returns
        -------
        list of dict
        """
        return [dataclasses.asdict(r) for r in self.rows]

    def by_label(self) -> dict:
        """The rows keyed by label.

        Returns
        -------
        dict
            label -> :class:`BlockingRow`.
        """
        return {r.label: r for r in self.rows}

    @property
    def max_abs_input(self) -> float:
        """Peak |tau| over every controller, N m."""
        return max(r.max_abs_input for r in self.rows)

    @property
    def n_safe_actions(self) -> int:
        """Safe actions over every controller."""
        return sum(r.n_safe_actions for r in self.rows)


def replay_step_times(design: ControllerDesign | BlockedDesign, result: SimulationResult, reference: Reference,
                      *, repeats: int = 3, backend: str = "daqp") -> np.ndarray:
    """Per-step controller time of a run, replayed ``repeats`` times (minimum per step).

    Parameters
    ----------
    design : ControllerDesign or BlockedDesign
        The design that produced ``result``.
    result : SimulationResult
        The run whose measured states are replayed.
    reference : Reference
        Its reference (the previews are rebuilt with ``reference.preview``).
    repeats : int
        Replays, >= 1.
    backend : str
        QP backend.

    Returns
    -------
    (N,) ndarray
        Step time per instant, s.
    """
    repeats = check_count("repeats", repeats, 1)
    n_r = (design.base if isinstance(design, BlockedDesign) else design).n_r
    previews = [reference.preview(k, n_r) for k in range(result.n_samples)]
    best = np.full(result.n_samples, np.inf)
    for _ in range(repeats):
        ctrl = make_controller(design, backend=backend)
        times = np.array([ctrl.step(x, r).step_time_s for x, r in zip(result.x, previews)])
        best = np.minimum(best, times)
    return best


def blocking_study(designs: Mapping[str, ControllerDesign | BlockedDesign], *, scenario: str = "figure8",
                   plant: str = "nonlinear", backend: str = "daqp", repeats: int = 3) -> BlockingStudy:
    """Run a scenario with several (blocked or full) designs and tabulate them (Section VI).

    Parameters
    ----------
    designs : mapping label -> ControllerDesign or BlockedDesign
    scenario : str
        Name from :func:`cmdlib.closedloop.scenario_names` (default the figure-of-8 of
        Figs 10-11); its initial state, reference and duration are used.
    plant : {"nonlinear", "linear"}
        Plant of :func:`cmdlib.closedloop.simulate`.
    backend : str
        QP backend.
    repeats : int
        Timing replays per controller (:func:`replay_step_times`).

    Returns
    -------
    BlockingStudy
    """
    sc = get_scenario(scenario)
    rows, results = [], {}
    for label, design in designs.items():
        ctrl = make_controller(design, backend=backend)
        base = design.base if isinstance(design, BlockedDesign) else design
        ref = sc.make_reference(base.settings.Ts)
        res = simulate(ctrl, sc.initial_state(), ref, sc.duration, plant=plant, name=scenario)
        res = dataclasses.replace(res, step_time=replay_step_times(design, res, ref, repeats=repeats,
                                                                    backend=backend))
        err = np.hypot(res.x[:, 0] - res.ref[:, 0], res.x[:, 1] - res.ref[:, 1])
        rows.append(BlockingRow(
            label=str(label), n_c=base.n_c, n_r=base.n_r,
            n_blocks=design.n_blocks if isinstance(design, BlockedDesign) else base.n_c,
            dof=int(ctrl.design.n_w), mas_rows=int(base.t.shape[0]),
            rms_position_error=float(np.sqrt(np.mean(err**2))), max_position_error=float(err.max()),
            step_time_median_s=float(np.median(res.step_time)),
            step_time_max_s=float(np.max(res.step_time[1:])) if res.n_samples > 1 else float(res.step_time[0]),
            max_abs_input=float(np.abs(res.u).max()), n_safe_actions=int(np.sum(res.safe_action))))
        results[str(label)] = res
    return BlockingStudy(rows=tuple(rows), results=results)


def blocking_designs(n_c_long: int = 28, n_blocks: int | None = None, *, scenario: str = "figure8",
                     shapes: Sequence[str] = ("increasing", "uniform")) -> dict[str, ControllerDesign | BlockedDesign]:
    """The designs of the move-blocking comparison of Section VI.

    Parameters
    ----------
    n_c_long : int
        The long horizon (``n_c = n_r``, the scenario's settings at that horizon).
    n_blocks : int, optional
        Number of perturbation blocks of the blocked designs (default: the paper's ``n_c``).
    scenario : str
        Scenario whose settings the long design uses.
    shapes : sequence of str
        Block shapes of :func:`cmdlib.controller.make_blocks`, one blocked design each.

    Returns
    -------
    dict of str to design
        ``"n_c = 10"`` (paper settings), ``"n_c = 28"``, one ``"n_c = 28, blocks (...)"`` per shape
        and ``"n_c = 10, n_r = 28"`` (the short horizon with the long preview), for the
        paper's ``n_c = 10`` and ``n_c_long = 28``.
    """
    short = paper_settings()
    n_blocks = short.n_c if n_blocks is None else n_blocks
    long_design = design_controller(scenario_settings(scenario, n_c=n_c_long))
    designs: dict[str, ControllerDesign | BlockedDesign] = {f"n_c = {short.n_c}": design_controller(short),
                                                            f"n_c = {n_c_long}": long_design}
    for shape in shapes:
        blocks = make_blocks(n_c_long, n_blocks, shape=shape)
        designs[f"n_c = {n_c_long}, blocks {blocks}"] = blocked_design(long_design, blocks)
    designs[f"n_c = {short.n_c}, n_r = {n_c_long}"] = design_controller(dataclasses.replace(short, n_r=n_c_long))
    return designs


def blocking_findings(rows: Mapping[str, BlockingRow], *, short: str, long: str, blocked: str,
                      long_preview: str) -> dict[str, float]:
    """The numbers the move-blocking paragraph compares, in mm and ms.

    Parameters
    ----------
    rows : mapping of str to BlockingRow
        :meth:`BlockingStudy.by_label` of a :func:`blocking_study`.
    short, long, blocked, long_preview : str
        Labels of the short horizon, the full long horizon, the blocked long horizon and the
        short horizon with the long preview.

    Returns
    -------
    dict of str to float
        ``dof_blocked``, ``dof_long``, ``rms_mm_<role>`` for each role, ``median_ms_<role>`` for
        short, long and blocked, and ``mas_rows_blocked``, ``mas_rows_short``.
    """
    roles = {"short": rows[short], "long": rows[long], "blocked": rows[blocked], "long_preview": rows[long_preview]}
    out: dict[str, float] = {"dof_blocked": roles["blocked"].dof, "dof_long": roles["long"].dof,
                             "mas_rows_blocked": roles["blocked"].mas_rows, "mas_rows_short": roles["short"].mas_rows}
    out.update({f"rms_mm_{k}": r.rms_position_error * 1e3 for k, r in roles.items()})
    out.update({f"median_ms_{k}": roles[k].step_time_median_s * 1e3 for k in ("short", "long", "blocked")})
    return out


# --------------------------------------------------------------------------- waypoints
def waypoint_arrivals(result: SimulationResult, waypoints: Any, *, tol: float = 0.05) -> tuple:
    """First time the robot is within ``tol`` of each waypoint after it became the reference.

    Parameters
    ----------
    result : SimulationResult
        A run with a :func:`cmdlib.closedloop.waypoint_reference`.
    waypoints : (n, 3) array_like
        The waypoints of that reference.
    tol : float
        Position tolerance, m (heading is not tested).

    Returns
    -------
    tuple of (float or None)
        Arrival time (s) of each waypoint, ``None`` if it was never reached while it (or a
        later identical sample) was the reference.
    """
    W = np.asarray(waypoints, dtype=float)
    out = []
    for w in W:
        active = np.all(np.abs(result.ref - w) < 1e-12, axis=1)
        near = np.hypot(result.x[:, 0] - w[0], result.x[:, 1] - w[1]) <= tol
        hit = np.nonzero(active & near)[0]
        out.append(float(result.t[hit[0]]) if hit.size else None)
    return tuple(out)




def waypoint_rows(waypoints: Any, dwell: float | Sequence[float], arrivals: Sequence, *, tol: float) -> list[dict]:
    """When each waypoint became the reference and when it was reached, as table rows.

    Parameters
    ----------
    waypoints : (n, 3) array_like
        The waypoints of a :func:`cmdlib.closedloop.waypoint_reference`.
    dwell : float or (n,) sequence of float
        Their dwell times, s (as given to the reference).
    arrivals : sequence of (float or None)
        From :func:`waypoint_arrivals` with tolerance ``tol``.
    tol : float
        That tolerance, m (it names the last column).

    Returns
    -------
    list of dict
        Keys ``waypoint`` ("(x, y)"), ``active from (s)`` and ``reached within <tol> cm at (s)``.
    """
    W = np.asarray(waypoints, dtype=float)
    d = np.broadcast_to(np.asarray(dwell, dtype=float), (W.shape[0],))
    starts = np.concatenate([[0.0], np.cumsum(d)[:-1]])
    reached = f"reached within {tol * 100:g} cm at (s)"
    return [{"waypoint": f"({w[0]:g}, {w[1]:g})", "active from (s)": float(t0), reached: a}
            for w, t0, a in zip(W, starts, arrivals)]


def limit_rows(result: SimulationResult) -> list[dict]:
    """A run's peak input and outputs beside their limits, its final error and safe actions.

    Parameters
    ----------
    result : SimulationResult

    Returns
    -------
    list of dict
        Keys ``quantity``, ``value`` and ``limit`` (``None`` where there is none): max |tau|,
        max |output| for each constrained output, final position error (m), safe actions.
    """
    s = result.summary()
    return [
        {"quantity": "max abs(tau) (N m)", "value": s["max_abs_input"], "limit": s["torque_limit"]},
        *({"quantity": f"max abs({k})", "value": v, "limit": v - s["output_violation"][k]}
          for k, v in s["max_abs_output"].items()),
        {"quantity": "final position error (m)", "value": s["final_position_error"], "limit": None},
        {"quantity": "safe actions", "value": s["n_safe_actions"], "limit": None},
    ]


# --------------------------------------------------------------------------- offset-free tracking
class InputDisturbancePlant:
    """Continuous linear plant with a constant input disturbance: x' = A x + B (u + d).

    Parameters
    ----------
    A, B : (8, 8), (8, 4) array_like
        Continuous model (12), e.g. from :func:`cmdlib.model.linearise`.
    d : (4,) array_like
        Constant torque disturbance, N m.

    Notes
    -----
    Has ``.rhs(t, x, u)``, so :func:`cmdlib.closedloop.simulate` integrates it.
    """

    def __init__(self, A: Any, B: Any, d: Any) -> None:
        self.A = np.array(A, dtype=float)
        self.B = np.array(B, dtype=float)
        self.d = np.array(d, dtype=float)
        if self.d.shape != (self.B.shape[1],):
            raise ValueError(f"d must have shape ({self.B.shape[1]},), got {self.d.shape}")

    def rhs(self, t: float, x: Any, u: Any) -> np.ndarray:
        """x' = A x + B (u + d).

        Parameters
        ----------
        t : float
            Unused.
        x : (8,) array_like
        u : (4,) array_like

        Returns
        -------
        xdot : (8,) ndarray
        """
        return self.A @ np.asarray(x, dtype=float) + self.B @ (np.asarray(u, dtype=float) + self.d)


def final_error_rows(results: Mapping[str, SimulationResult]) -> list[dict]:
    """Final tracking error and peak torque of several runs, one row each.

    Parameters
    ----------
    results : mapping label -> SimulationResult

    Returns
    -------
    list of dict
        Keys ``controller``, ``final error x (m)``, ``final error y (m)``,
        ``final error phi (rad)`` (:func:`cmdlib.closedloop.final_tracking_error`) and
        ``max abs(tau) (N m)``.
    """
    rows = []
    for name, res in results.items():
        e = final_tracking_error(res)
        rows.append({"controller": name, "final error x (m)": e[0], "final error y (m)": e[1],
                     "final error phi (rad)": e[2], "max abs(tau) (N m)": np.abs(res.u).max()})
    return rows


def run_offset_free_experiment(scenario: str, settings: Any = None, *, time_constant: float = 2.0,
                               margin: float = 0.02, duration: float | None = None, offset_free: bool = True,
                               backend: str = "daqp") -> tuple[SimulationResult, Any]:
    """A scenario on the experiment-like plant, with or without the disturbance observer (Section V).

    The plant, measurement noise, delay and 10 ms update follow ``settings`` as in
    :func:`cmdlib.analysis.experiment.run_experiment`; both variants use the same tightened
    design (:func:`cmdlib.controller.offset_free_design`), so the observer is the only
    difference.

    Parameters
    ----------
    scenario : str
        Scenario name ("step-x" is Fig. 14).
    settings : ExperimentSettings, optional
        Default :func:`cmdlib.analysis.experiment.prototype_settings`.
    time_constant : float
        Observer error time constant, s (:func:`observer_gain` at the loop period).
    margin : float
        Torque margin delta, N m (:func:`offset_free_design`).
    duration : float, optional
        Run length, s (default the scenario's).
    offset_free : bool
        Wrap the MPC in :class:`OffsetFreeMPC` (else the plain MPC on the tightened design).
    backend : str
        QP backend.

    Returns
    -------
    result : SimulationResult
        ``u`` is the applied torque (true limit ``settings``' tau, not the tightened one).
    controller : OffsetFreeMPC or DualModeMPC
        The controller run (its ``estimates`` for the observer).
    """
    es = prototype_settings() if settings is None else settings
    cs = scenario_settings(scenario)
    design = offset_free_design(cs, margin=margin)
    loop_Ts = cs.Ts if es.update_period is None else es.update_period
    inner = DualModeMPC(design, backend=backend)
    if offset_free:
        A_obs, B_obs = discretise(*linearise(), loop_Ts)
        ctrl = OffsetFreeMPC(inner, A_obs=A_obs, B_obs=B_obs, gain=observer_gain(time_constant, loop_Ts),
                             margin=margin, delay_samples=es.delay_samples)
    else:
        ctrl = inner
    return run_experiment(scenario, es, duration=duration, controller=ctrl), ctrl


def offset_free_study(time_constants: Sequence[float], *, scenario: str = "step-x", settings: Any = None,
                      margin: float = 0.02, duration: float | None = None) -> dict:
    """The plain MPC and the observer at several time constants on the experiment-like plant.

    Parameters
    ----------
    time_constants : sequence of float
        Observer error time constants, s (one run each).
    scenario, settings, margin, duration
        As :func:`run_offset_free_experiment` (default the x step of Fig. 14 on
        :func:`cmdlib.analysis.experiment.prototype_settings`).

    Returns
    -------
    dict
        ``{"plain MPC": (result, controller), "observer, time constant <tc> s": ...}``, in
        that order.
    """
    common = {"settings": settings, "margin": margin, "duration": duration}
    runs = {"plain MPC": run_offset_free_experiment(scenario, offset_free=False, **common)}
    for tc in time_constants:
        runs[f"observer, time constant {tc:g} s"] = run_offset_free_experiment(scenario, time_constant=tc, **common)
    return runs


def offset_free_rows(runs: Mapping[str, tuple], *, axis: str = "x", check_at: float = 6.0,
                     settle_from: float = 4.0) -> list[dict]:
    """The tracking error of each run of :func:`offset_free_study` along ``axis``, in mm.

    Parameters
    ----------
    runs : mapping label -> (SimulationResult, controller)
    axis : {"x", "y"}
    check_at : float
        Time of the intermediate reading, s (the end of the paper's 6 s run).
    settle_from : float
        Start of the averaging window, s (after the move).

    Returns
    -------
    list of dict
        Keys ``controller``, ``<axis> error at <check_at> s (mm)``, ``<axis> error at the end (mm)``,
        ``mean abs(<axis> error) from <settle_from> s (mm)`` (to the end) and ``max abs(tau) (N m)``.
    """
    i = {"x": 0, "y": 1}.get(axis)
    if i is None:
        raise ValueError(f"axis must be 'x' or 'y', got {axis!r}")
    rows = []
    for name, (res, _) in runs.items():
        e = res.x[:, i] - res.ref[:, i]
        rows.append({"controller": name,
                     f"{axis} error at {check_at:g} s (mm)": 1e3 * e[np.searchsorted(res.t, check_at)],
                     f"{axis} error at the end (mm)": 1e3 * e[-1],
                     f"mean abs({axis} error) from {settle_from:g} s (mm)": 1e3 * np.abs(e[res.t >= settle_from]).mean(),
                     "max abs(tau) (N m)": np.abs(res.u).max()})
    return rows
