r"""Navigation of a known map with the heading-aware MPC (Section VI), and the heading studies.

:func:`navigate` plans the waypoints the paper's conclusion asks for
(:func:`cmdlib.analysis.planner.plan_path`), holds each as a piecewise-constant reference for the
settling time of its primitive plus the preview (:func:`waypoint_schedule`), runs
:class:`cmdlib.controller.HeadingAwareMPC` on the nonlinear plant and checks the swept footprint
(:func:`footprint_clearance`), the arrivals (:func:`waypoint_arrival_times`), the time to goal and
the limits. :func:`heading_step_study` and :func:`figure8_heading_study` compare the paper's
``phi = 0`` controller with the heading-aware one. Maps: :mod:`cmdlib.analysis.maps`; chapters
``06_beyond``, ``07_navigation``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cmdlib.analysis.maps import NavigationMap
from cmdlib.analysis.planner import MODES, NoPathError, Plan, PlannerCosts, plan_path
from cmdlib.closedloop import (Reference, SimulationResult, get_scenario, input_violation, max_abs_input,
                               output_violation, scenario_settings, simulate, tracking_error,
                               waypoint_reference)
from cmdlib.controller import ControllerDesign, DualModeMPC, design_controller, paper_settings
from cmdlib.controller.heading import HeadingAwareMPC
from cmdlib.model import N_X
from cmdlib.report import write_json

from .experiment import settling_time

__all__ = ["ARRIVAL_TOL", "HEADING_TOL", "PLAN_NAME", "primitive_time", "calibrated_costs", "waypoint_schedule",
           "footprint_clearance", "waypoint_arrival_times", "waypoint_rows", "limit_rows", "time_to_goal",
           "NavigationRun", "navigate", "mode_comparison_rows", "heading_step_study", "tangent_heading_reference",
           "TANGENT_OFFSETS", "figure8_heading_study"]

#: Position tolerance of an arrival, m.
ARRIVAL_TOL = 0.01
#: Heading tolerance of an arrival, rad.
HEADING_TOL = 0.02
#: File of the plan in a run directory (:meth:`NavigationRun.save`).
PLAN_NAME = "plan.json"
#: Extra time at the end of a navigation run, after the last waypoint's own dwell, s.
_END_PAD = 1.0


# --------------------------------------------------------------------------- schedule
def _near(x: np.ndarray, target: Any, tol: float, heading_tol: float) -> np.ndarray:
    """Samples whose pose ``x[:, :3]`` is within ``tol`` (m) and ``heading_tol`` (rad) of ``target``."""
    e = x[:, :3] - target
    return (np.hypot(e[:, 0], e[:, 1]) <= tol) & (np.abs(e[:, 2]) <= heading_tol)


def primitive_time(design: ControllerDesign, kind: str, axis: str | None, amount: float, *,
                   tol: float = ARRIVAL_TOL, heading_tol: float = HEADING_TOL) -> float:
    """Settling time (s) of one primitive of a plan from rest, on the linear model (12) at ``phi = 0``:
    a sideways move is a step of ``amount`` (m) in ``r_x``, a forward move in ``r_y``, a turn (rad) in
    ``r_phi``; settled: the pose stays within ``tol`` and ``heading_tol`` of the target (RuntimeError
    if it has not at the end of its run)."""
    target = np.zeros(3)
    target[2 if kind == "turn" else 0 if axis == "sideways" else 1] = amount
    duration = 3.0 + 2.0 * abs(amount)
    res = simulate(DualModeMPC(design), np.zeros(N_X), target, duration, plant="linear")
    t = settling_time(res.t, _near(res.x, target, tol, heading_tol))
    if t is None:
        raise RuntimeError(f"the {kind} of {amount:g} did not settle within {duration:g} s on the linear model")
    return t


def calibrated_costs(design: ControllerDesign, lengths: Sequence[float] = (0.5, 2.0)) -> PlannerCosts:
    """:class:`~cmdlib.analysis.planner.PlannerCosts` fitted to the controller's own settling times
    (:func:`primitive_time`): each move as ``start + L / speed`` through the two ``lengths``, the
    yaw rate from a quarter turn."""
    l0, l1 = (float(v) for v in lengths)
    fit = {}
    for axis in ("sideways", "forward"):
        t0, t1 = (primitive_time(design, "move", axis, L) for L in (l0, l1))
        speed = (l1 - l0) / (t1 - t0)
        fit[axis] = (t0 - l0 / speed, speed)
    quarter = 0.5 * math.pi
    return PlannerCosts(speed_sideways=fit["sideways"][1], speed_forward=fit["forward"][1],
                        start_sideways=fit["sideways"][0], start_forward=fit["forward"][0],
                        yaw_rate=quarter / primitive_time(design, "turn", None, quarter))


def waypoint_schedule(design: ControllerDesign, plan: Plan, *, pad: float | None = None) -> np.ndarray:
    """How long (s) each of ``plan.waypoints[1:]`` stays the reference: the :func:`primitive_time`
    of its step plus ``pad`` (default the preview ``(n_r + 1) T_s``), in whole samples; (n_steps,) ndarray."""
    Ts = design.settings.Ts
    pad = (design.n_r + 1) * Ts if pad is None else float(pad)
    memo: dict = {}
    out = []
    for s in plan.steps:
        key = (s.kind, s.axis, round(s.amount, 4))
        if key not in memo:
            memo[key] = primitive_time(design, s.kind, s.axis, s.amount)
        out.append(Ts * math.ceil((memo[key] + pad) / Ts - 1e-9))
    return np.array(out)


# --------------------------------------------------------------------------- checks of a run
def footprint_clearance(nav: NavigationMap, result: SimulationResult) -> np.ndarray:
    """Distance (m, (N,) ndarray) from the swept footprint of each sample interval to the nearest obstacle
    (:meth:`~cmdlib.analysis.maps.NavigationMap.obstacle_distance`): interval ``k`` is the convex hull of
    the footprints at ``x_k`` and ``x_{k+1}`` (the last ends at ``x_end``); zero where it touches an
    obstacle (:meth:`~cmdlib.analysis.maps.NavigationMap.is_clear` with zero clearance)."""
    poses = np.vstack([result.x[:, :3], np.asarray(result.x_end, dtype=float)[None, :3]])
    if not np.all(np.isfinite(poses)):
        poses = poses[:-1]
    return nav.obstacle_distance(nav.footprint.swept(poses[:-1], poses[1:]))


def waypoint_arrival_times(result: SimulationResult, waypoints: Any, *, tol: float = ARRIVAL_TOL,
                           heading_tol: float = HEADING_TOL) -> list:
    """First time (s) the pose is within ``tol`` (m) and ``heading_tol`` (rad; ``math.inf``: not tested)
    of each waypoint (n, 3) while it is the reference of ``result`` (a
    :func:`cmdlib.closedloop.waypoint_reference` through them); ``None`` for a waypoint not reached."""
    out = []
    for w in np.asarray(waypoints, dtype=float):
        active = np.all(np.abs(result.ref - w) < 1e-9, axis=1)
        hit = np.nonzero(active & _near(result.x, w, tol, heading_tol))[0]
        out.append(float(result.t[hit[0]]) if hit.size else None)
    return out


def waypoint_rows(waypoints: Any, dwell: float | Sequence[float], arrivals: Sequence, *, tol: float) -> list[dict]:
    """When each waypoint became the reference (``dwell``, s, one or per waypoint, as given to the
    reference) and when it was reached (``arrivals`` of :func:`waypoint_arrival_times` with ``tol``, m),
    as rows ``waypoint`` ("(x, y)"), ``active from (s)`` and ``reached within <tol> cm at (s)``."""
    W = np.asarray(waypoints, dtype=float)
    d = np.broadcast_to(np.asarray(dwell, dtype=float), (W.shape[0],))
    starts = np.concatenate([[0.0], np.cumsum(d)[:-1]])
    reached = f"reached within {tol * 100:g} cm at (s)"
    return [{"waypoint": f"({w[0]:g}, {w[1]:g})", "active from (s)": float(t0), reached: a}
            for w, t0, a in zip(W, starts, arrivals)]


def limit_rows(result: SimulationResult) -> list[dict]:
    """A run's peak applied input, the steps whose input needed the safety clip and the largest excess
    before it, its peak outputs beside their limits, its final error and safe actions: rows
    ``quantity``, ``value`` and ``limit`` (``None`` where there is none)."""
    s = result.summary()
    return [
        {"quantity": "max abs(tau) (N m)", "value": s["max_abs_input"], "limit": s["torque_limit"]},
        {"quantity": "steps whose input needed the clip", "value": s["n_clipped"], "limit": None},
        {"quantity": "largest excess over the limit before the clip (N m)", "value": s["input_violation"],
         "limit": 0.0},
        *({"quantity": f"max abs({k})", "value": v, "limit": v - s["output_violation"][k]}
          for k, v in s["max_abs_output"].items()),
        {"quantity": "final position error (m)", "value": s["final_position_error"], "limit": None},
        {"quantity": "safe actions", "value": s["n_safe_actions"], "limit": None},
    ]


def time_to_goal(result: SimulationResult, goal: Any, *, tol: float = ARRIVAL_TOL,
                 heading_tol: float = HEADING_TOL) -> float | None:
    """First time (s) after which the pose stays within tolerance of ``goal`` (heading as given, unwrapped)
    to the end of the run; ``None`` if the robot is not there at the end."""
    return settling_time(result.t, _near(result.x, np.asarray(goal, dtype=float), tol, heading_tol))


# --------------------------------------------------------------------------- a navigation run
@dataclass(frozen=True, eq=False)
class NavigationRun:
    """A planned and simulated navigation of a map (:func:`navigate`)."""

    nav: NavigationMap
    plan: Plan
    dwell: np.ndarray                  # time each waypoint after the start was the reference, s
    result: SimulationResult
    clearance: np.ndarray              # footprint_clearance of every sample interval, m
    arrivals: list = field(default_factory=list)   # waypoint_arrival_times of plan.waypoints[1:]

    @property
    def min_clearance(self) -> float:
        """Smallest distance between the swept footprint and an obstacle over the run, m."""
        return float(np.min(self.clearance))

    @property
    def time_to_goal(self) -> float | None:
        """:func:`time_to_goal` of the plan's last waypoint, s."""
        return time_to_goal(self.result, self.plan.waypoints[-1])

    def waypoint_rows(self) -> list[dict]:
        """One row per waypoint: the pose, when it became the reference and when it was reached."""
        starts = np.concatenate([[0.0], np.cumsum(self.dwell)[:-1]])
        return [{"waypoint": i + 1, "primitive": s.kind if s.axis is None else f"move {s.axis}",
                 "(x, y, phi)": f"({w[0]:.3f}, {w[1]:.3f}, {w[2]:.3f})", "reference from (s)": round(float(t0), 3),
                 "reached at (s)": None if a is None else round(a, 3)}
                for i, (s, w, t0, a) in enumerate(zip(self.plan.steps, self.plan.waypoints[1:], starts, self.arrivals))]

    def summary(self) -> dict:
        """The measured figures (JSON-able): clearance, time to goal, arrivals, the applied torque, the
        largest excess of the controller's input before the safety clip and the steps that needed it
        (``input_violation``, ``n_clipped``), the soft limits."""
        r = self.result
        return {
            "map": self.nav.name, "mode": self.plan.mode, "n_waypoints": int(len(self.plan.waypoints) - 1),
            "plan_length": self.plan.length, "plan_total_turn": self.plan.total_turn,
            "plan_estimated_time": self.plan.estimated_time, "min_clearance": self.min_clearance,
            "collision": bool(self.min_clearance <= 0.0), "time_to_goal": self.time_to_goal,
            "waypoint_arrivals": list(self.arrivals), "n_missed_waypoints": sum(a is None for a in self.arrivals),
            "torque_limit": float(r.settings["torque_limit"]), "max_abs_input": max_abs_input(r),
            "input_violation": input_violation(r), "n_clipped": int(r.health.n_clipped),
            "output_violation": output_violation(r),
            "fell": bool(r.health.fell), "n_qp_failures": int(r.health.n_qp_failures),
            "footprint": {"length": self.nav.footprint.length, "depth": self.nav.footprint.depth},
            "planning_clearance": self.nav.clearance,
        }

    def save(self, directory, *, csv: bool = False) -> dict:
        """Write ``plan.json`` (:data:`PLAN_NAME`), then the run as
        :meth:`cmdlib.closedloop.SimulationResult.save` does, with :meth:`summary` under
        ``"navigation"`` in ``summary.json``; returns file name -> path of every file written."""
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        plan = {"map": self.nav.to_dict(), "plan": self.plan.to_dict(), "dwell": self.dwell.tolist(),
                "waypoint_rows": self.waypoint_rows()}
        written = {PLAN_NAME: write_json(out / PLAN_NAME, plan)}
        summary = {**self.result.summary(), "navigation": self.summary(), "plan_file": PLAN_NAME}
        written.update(self.result.save(out, csv=csv, summary=summary))
        return written


def navigate(nav: NavigationMap, *, mode: str = "cmd", design: ControllerDesign | None = None,
             plan: Plan | None = None, costs: PlannerCosts | None = None, backend: str = "daqp") -> NavigationRun:
    """Plan ``nav`` (or take ``plan``; NoPathError if there is none), run the heading-aware MPC through
    the waypoints on the nonlinear plant (11) and check the run.

    ``mode`` is the planner's (:func:`cmdlib.analysis.planner.plan_path`; the robot is the CMD
    either way); ``design`` defaults to that of :func:`cmdlib.controller.paper_settings`, ``costs``
    to its :func:`calibrated_costs`.
    """
    design = design_controller(paper_settings()) if design is None else design
    if plan is None:
        plan = plan_path(nav, mode=mode, costs=calibrated_costs(design) if costs is None else costs)
    dwell = waypoint_schedule(design, plan)
    Ts = design.settings.Ts
    ref = waypoint_reference(plan.waypoints[1:], Ts, dwell)
    x0 = np.zeros(N_X)
    x0[:3] = plan.waypoints[0]
    res = simulate(HeadingAwareMPC(DualModeMPC(design, backend=backend)), x0, ref, float(np.sum(dwell)) + _END_PAD,
                   name=f"navigate {nav.name} ({plan.mode})")
    return NavigationRun(nav=nav, plan=plan, dwell=dwell, result=res, clearance=footprint_clearance(nav, res),
                         arrivals=waypoint_arrival_times(res, plan.waypoints[1:]))


def mode_comparison_rows(nav: NavigationMap, design: ControllerDesign | None = None, *,
                         runs: dict | None = None) -> tuple[list[dict], dict]:
    """The CMD's plan against a TWIP-style plan (forward moves only) on one map, both driven by the CMD:
    ``(rows, runs)``, ``runs`` ``{mode: NavigationRun or NoPathError}`` (given ones are reused).

    A row per mode: plan length, turning, waypoints, estimated and simulated time to goal, minimum
    clearance, max |tau|, the largest soft-limit excess of (37) (the output and its largest value
    minus its limit; positive: exceeded); "no path" where there is none.
    """
    design = design_controller(paper_settings()) if design is None else design
    runs = dict(runs or {})
    costs = calibrated_costs(design)
    rows = []
    for mode in MODES:
        if mode not in runs:
            try:
                runs[mode] = navigate(nav, mode=mode, design=design, costs=costs)
            except NoPathError as exc:
                runs[mode] = exc
        run = runs[mode]
        label = "CMD (sideways and forward)" if mode == "cmd" else "TWIP-style (forward only)"
        if isinstance(run, NoPathError):
            rows.append({"plan": label, "waypoints": None, "length (m)": None, "turning (rad)": None,
                         "estimated time (s)": None, "time to goal (s)": None, "min clearance (m)": None,
                         "max |tau| (N m)": None, "largest soft-limit excess": None, "note": "no path: cannot pass"})
            continue
        s = run.summary()
        worst = max(s["output_violation"], key=s["output_violation"].get)
        rows.append({"plan": label, "waypoints": s["n_waypoints"], "length (m)": round(s["plan_length"], 3),
                     "turning (rad)": round(s["plan_total_turn"], 3),
                     "estimated time (s)": round(s["plan_estimated_time"], 2),
                     "time to goal (s)": s["time_to_goal"], "min clearance (m)": round(s["min_clearance"], 4),
                     "max |tau| (N m)": s["max_abs_input"],
                     "largest soft-limit excess": f"{worst} {s['output_violation'][worst]:+.3g}", "note": ""})
    return rows, runs


# --------------------------------------------------------------------------- heading studies
def heading_step_study(phis: Sequence[float], design: ControllerDesign | None = None) -> tuple[list[dict], dict]:
    """The ``heading-step`` scenario at several headings ``phis`` on the nonlinear plant, with the
    paper's controller (linearised at ``phi = 0``) and with the heading-aware one: ``(rows, results)``,
    a row per heading (each controller's final position error, max |tau|, fall) and
    ``{(phi, "paper" | "heading-aware"): SimulationResult}``."""
    sc = get_scenario("heading-step")
    design = design_controller(scenario_settings("heading-step")) if design is None else design
    rows, results = [], {}
    for phi in phis:
        ref = sc.make_reference(design.settings.Ts, {"phi": float(phi)})
        row = {"phi (rad)": float(phi)}
        for label, ctrl in (("paper", DualModeMPC(design)), ("heading-aware", HeadingAwareMPC(DualModeMPC(design)))):
            res = simulate(ctrl, sc.initial_state(), ref, sc.duration, name=f"heading-step {label}")
            results[(float(phi), label)] = res
            row[f"{label}: final position error (m)"] = float(math.hypot(*tracking_error(res)[-1][:2]))
            row[f"{label}: max |tau| (N m)"] = max_abs_input(res)
            row[f"{label}: fell"] = bool(res.health.fell)
        rows.append(row)
    return rows, results


def tangent_heading_reference(reference: Reference, offset: float = -0.5 * math.pi) -> Reference:
    """The same path with the heading along its tangent: ``r_phi = atan2(r_y', r_x') + offset``.

    The tangent is taken by central differences and unwrapped; ``offset`` (rad) ``-pi/2`` drives
    forward (the balancing direction, body y), ``0`` sideways (the wheel axis, body x).
    """
    v = np.array(reference.values, dtype=float)
    if len(v) < 3:
        raise ValueError(f"reference needs at least 3 samples for a tangent, got {len(v)}")
    d = np.gradient(v[:, :2], axis=0)
    v[:, 2] = np.unwrap(np.arctan2(d[:, 1], d[:, 0])) + float(offset)
    return Reference(v, Ts=reference.Ts, name=f"{reference.name} heading along the tangent{offset:+.3f}")


def _figure8_row(label: str, res: SimulationResult) -> dict:
    e = tracking_error(res)
    return {"run": label, "RMS position error (m)": float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2))),
            "max position error (m)": float(np.max(np.hypot(e[:, 0], e[:, 1]))),
            "max heading error (rad)": float(np.max(np.abs(e[:, 2]))), "max |tau| (N m)": max_abs_input(res),
            "largest soft-limit excess": float(max(output_violation(res).values())), "fell": bool(res.health.fell)}


#: Heading offsets of :func:`figure8_heading_study`: heading minus path tangent, rad.
TANGENT_OFFSETS = {"forward": -0.5 * math.pi, "sideways": 0.0}


def figure8_heading_study(design: ControllerDesign | None = None) -> tuple[list[dict], dict]:
    """The paper's fixed-heading figure-of-8 beside ones whose heading follows the path tangent.

    One lap of ``figure8`` on the nonlinear plant from rest on the reference's first pose: the
    paper's run (heading held at 0); the references of :data:`TANGENT_OFFSETS` with the
    heading-aware controller; the forward one with the paper's controller.  Returns ``(rows,
    results)``: per run RMS and max position error (m), max heading error (rad), max |tau|, the
    largest soft-limit excess (positive: violated) and whether it fell; ``{label: SimulationResult}``.
    """
    sc = get_scenario("figure8")
    design = design_controller(scenario_settings("figure8")) if design is None else design
    fixed = sc.make_reference(design.settings.Ts)
    cases = [("paper: heading held at 0", fixed, DualModeMPC(design))]
    for name, offset in TANGENT_OFFSETS.items():
        cases.append((f"heading-aware: {name} along the tangent", tangent_heading_reference(fixed, offset),
                      HeadingAwareMPC(DualModeMPC(design))))
    first = next(iter(TANGENT_OFFSETS))
    cases.append((f"paper controller: {first} along the tangent",
                  tangent_heading_reference(fixed, TANGENT_OFFSETS[first]), DualModeMPC(design)))
    rows, results = [], {}
    for label, ref, ctrl in cases:
        x0 = np.zeros(N_X)
        x0[:3] = ref.values[0]
        results[label] = res = simulate(ctrl, x0, ref, sc.duration, name=label)
        rows.append(_figure8_row(label, res))
    return rows, results
