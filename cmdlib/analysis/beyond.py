r"""Beyond the paper: move blocking (Sections III-H and VI) and the observer's linear test case.

The controllers are in :mod:`cmdlib.controller` (:mod:`~cmdlib.controller.blocking`,
:mod:`~cmdlib.controller.offset_free`); this module runs and measures them.  The waypoint runs
are measured in :mod:`cmdlib.analysis.navigation`, the observer on the experiment-like plant in
:mod:`cmdlib.analysis.fig14`. Chapter: ``06_beyond``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from cmdlib.closedloop import (Reference, SimulationResult, final_tracking_error, get_scenario, scenario_settings,
                               simulate)
from cmdlib.controller import (ControllerDesign, blocked_design, design_controller, make_blocks, make_controller,
                               paper_settings)
from cmdlib.controller.blocking import BlockedDesign
from cmdlib.validate import check_count

from .timing import replay

__all__ = ["BlockingRow", "BlockingStudy", "replay_step_times", "blocking_study", "blocking_designs",
           "blocking_findings", "InputDisturbancePlant", "final_error_rows"]


@dataclass(frozen=True)
class BlockingRow:
    """Figures of one controller in :func:`blocking_study`.

    The step times are the minimum over ``repeats`` replays of the run's states and previews
    through a fresh controller (:func:`replay_step_times`; the cold first step is left out of
    the max), so other processes inflate them less than the in-loop sample.
    """

    label: str
    n_c: int
    n_r: int
    n_blocks: int                 # perturbation blocks (n_c without blocking)
    dof: int                      # QP degrees of freedom
    mas_rows: int                 # constraint rows of the QP
    rms_position_error: float     # of |(x, y) - (r_x, r_y)| over the run, m
    max_position_error: float
    step_time_median_s: float
    step_time_max_s: float
    max_abs_input: float          # applied peak |tau|, N m
    n_safe_actions: int


@dataclass(frozen=True, eq=False)
class BlockingStudy:
    """Result of :func:`blocking_study`: one :class:`BlockingRow` and one run (``results``, by label) per controller."""

    rows: tuple[BlockingRow, ...]
    results: dict

    def table(self) -> list[dict]:
        """The rows as dicts (for :func:`cmdlib.report.markdown_table`)."""
        return [dataclasses.asdict(r) for r in self.rows]

    def by_label(self) -> dict:
        """The rows keyed by label."""
        return {r.label: r for r in self.rows}

    @property
    def n_safe_actions(self) -> int:
        """Safe actions over every controller."""
        return sum(r.n_safe_actions for r in self.rows)


def replay_step_times(design: ControllerDesign | BlockedDesign, result: SimulationResult, reference: Reference,
                      *, repeats: int = 3, backend: str = "daqp") -> np.ndarray:
    """Per-step controller time (N,) of ``result``, the run of ``design`` on ``reference``, in s: its
    states and previews replayed ``repeats`` (>= 1) times by :func:`cmdlib.analysis.timing.replay`."""
    repeats = check_count("repeats", repeats, 1)
    n_r = (design.base if isinstance(design, BlockedDesign) else design).n_r
    previews = [reference.preview(k, n_r) for k in range(result.n_samples)]
    return replay(design, result.x, previews, backend=backend, repeats=repeats).per_step


def blocking_study(designs: Mapping[str, ControllerDesign | BlockedDesign], *, scenario: str = "figure8",
                   plant: str = "nonlinear", backend: str = "daqp", repeats: int = 3) -> BlockingStudy:
    """Run ``scenario`` (its initial state, reference and duration) with several (blocked or full) designs,
    by label, and tabulate them (Section VI); ``repeats`` timing replays per controller
    (:func:`replay_step_times`)."""
    sc = get_scenario(scenario)
    rows, results = [], {}
    for label, design in designs.items():
        ctrl = make_controller(design, backend=backend)
        base = design.base if isinstance(design, BlockedDesign) else design
        ref = sc.make_reference(base.settings.Ts)
        res = simulate(ctrl, sc.initial_state(), ref, sc.duration, plant=plant, name=scenario)
        res = dataclasses.replace(res, step_time=replay_step_times(design, res, ref, repeats=repeats, backend=backend))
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
    """The designs of the move-blocking comparison of Section VI, by label: ``"n_c = 10"`` (paper
    settings), ``"n_c = <n_c_long>"`` (``n_c = n_r``, the scenario's settings), one
    ``"n_c = <n_c_long>, blocks (...)"`` per block shape of :func:`cmdlib.controller.make_blocks`
    (``n_blocks``, default the paper's ``n_c``) and ``"n_c = 10, n_r = <n_c_long>"``."""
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
    """The numbers the move-blocking paragraph compares, from the rows (:meth:`BlockingStudy.by_label`)
    labelled ``short``, ``long``, ``blocked`` and ``long_preview``: ``dof_blocked``, ``dof_long``,
    ``rms_mm_<role>``, ``median_ms_<role>`` (short, long, blocked), ``mas_rows_blocked``, ``mas_rows_short``."""
    roles = {"short": rows[short], "long": rows[long], "blocked": rows[blocked], "long_preview": rows[long_preview]}
    out: dict[str, float] = {"dof_blocked": roles["blocked"].dof, "dof_long": roles["long"].dof,
                             "mas_rows_blocked": roles["blocked"].mas_rows, "mas_rows_short": roles["short"].mas_rows}
    out.update({f"rms_mm_{k}": r.rms_position_error * 1e3 for k, r in roles.items()})
    out.update({f"median_ms_{k}": roles[k].step_time_median_s * 1e3 for k in ("short", "long", "blocked")})
    return out


class InputDisturbancePlant:
    """Continuous linear plant (12) ``x' = A x + B (u + d)`` with a constant torque disturbance ``d`` (4,),
    N m; :func:`cmdlib.closedloop.simulate` integrates its ``rhs(t, x, u)``."""

    def __init__(self, A: Any, B: Any, d: Any) -> None:
        self.A, self.B, self.d = (np.array(v, dtype=float) for v in (A, B, d))
        if self.d.shape != (self.B.shape[1],):
            raise ValueError(f"d must have shape ({self.B.shape[1]},), got {self.d.shape}")

    def rhs(self, t: float, x: Any, u: Any) -> np.ndarray:
        """x' = A x + B (u + d) (8,); ``t`` unused."""
        return self.A @ np.asarray(x, dtype=float) + self.B @ (np.asarray(u, dtype=float) + self.d)


def final_error_rows(results: Mapping[str, SimulationResult]) -> list[dict]:
    """Final tracking error (:func:`cmdlib.closedloop.final_tracking_error`) and peak torque of each run
    of ``results`` (label -> result): ``controller``, ``final error x (m)``, ``final error y (m)``,
    ``final error phi (rad)``, ``max abs(tau) (N m)``."""
    rows = []
    for name, res in results.items():
        e = final_tracking_error(res)
        rows.append({"controller": name, "final error x (m)": e[0], "final error y (m)": e[1],
                     "final error phi (rad)": e[2], "max abs(tau) (N m)": np.abs(res.u).max()})
    return rows
