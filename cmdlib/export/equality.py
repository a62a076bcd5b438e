"""Is the exported C step the Python controller?  Closed loops with both, compared step by step.

Each comparison runs the same closed loop twice on the nonlinear plant (11), once with
:class:`cmdlib.controller.DualModeMPC` and once with :class:`cmdlib.export.CompiledMPC` of the same
design, both with the same stored working sets (the campaign's start table of the horizon,
:func:`cmdlib.analysis.start_tables.campaign_start_table`), and compares every step: the torques,
the in-MAS and safe-action flags and the iterations, and each run's outcome (fall, the torque
limit before the clip, the final tracking error).  The runs are the paper's scenarios
(:data:`EQUALITY_SCENARIOS`) and draws of the committed reliability campaign (seed 0, its
distribution of :class:`cmdlib.analysis.campaign.CampaignSettings`).

:func:`deployment_report` makes the committed ``data/export/report.json`` (equality in double and
single precision, and the footprint of the builds; ``python -m cmdlib export --report FILE``),
which the chapter "Deploying the controller" shows; the tests recompute a subset of it.
"""

from __future__ import annotations

import json
import logging
import math
import platform
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from cmdlib.analysis.campaign import CampaignSettings, campaign_reference, draw_run
from cmdlib.analysis.experiment import design_for
from cmdlib.analysis.start_tables import campaign_start_table
from cmdlib.closedloop import (final_tracking_error, get_scenario, input_violation, scenario_settings, simulate)
from cmdlib.controller import INPUT_LIMIT_TOL, DualModeMPC, design_controller
from cmdlib.paper import TIMING
from cmdlib.validate import check_count

from .compiled import compiled_controller, footprint
from .writer import PRECISIONS, SINGLE_ROW_FLOOR, daqp_version

__all__ = ["EQUALITY_SCENARIOS", "TORQUE_TOL", "SINGLE_LIMIT_TOL", "FOOTPRINT_N_C", "EMBEDDED_TARGET", "RunComparison",
           "compare_closed_loops", "compare_scenarios", "compare_campaign", "equality_summary", "deployment_report",
           "load_report", "comparison_rows", "equality_rows", "footprint_rows", "C_TARGETS", "timing_rows"]

#: The paper's closed loops compared: (scenario, n_c).
EQUALITY_SCENARIOS = (("step-y", 10), ("step-x", 10), ("disturbance-vy", 10), ("figure8", 10),
                      ("figure8-nc28", 28))
#: Largest torque difference accepted between the C and the Python step (double precision), N m.
TORQUE_TOL = 1e-9
#: Horizons whose builds the report measures.
FOOTPRINT_N_C = (10, 28)
#: Excess before the clip that counts as the limit exceeded in a single-precision build, N m: its
#: QP rows hold to :data:`cmdlib.export.writer.SINGLE_ROW_FLOOR`.
SINGLE_LIMIT_TOL = SINGLE_ROW_FLOOR
#: Seed of the committed campaign, whose first draws are compared.
CAMPAIGN_SEED = 0
#: The embedded target class the footprint is compared with: a Cortex-M7 board (e.g. an STM32H7).
EMBEDDED_TARGET = {"name": "Cortex-M7 board", "ram": 512 * 1024, "flash": 2 * 1024 * 1024}
#: Targets of the C step, ms over the bench's scenarios (``bench --c --start-table``), set when the export was built.
C_TARGETS = ({"nc": 10, "field": "max_ms", "limit": 0.25}, {"nc": 28, "field": "max_ms", "limit": 0.8},
             {"nc": 10, "field": "median_ms", "limit": 0.010})
#: The committed report (``python -m cmdlib export --report data/export/report.json``).
REPORT_PATH = Path(__file__).resolve().parent.parent.parent / "data" / "export" / "report.json"


@dataclass(frozen=True)
class RunComparison:
    """One closed loop run with the Python and with the C step."""

    name: str
    n_c: int
    precision: str
    n_steps: int                   # steps compared (both loops' common length)
    max_abs_du: float              # max over steps and wheels of |u_C - u_Python|, N m
    same_in_mas: bool
    same_safe_action: bool
    iteration_differences: int     # steps whose iterations differ
    max_iterations: tuple          # (Python, C)
    fell: tuple                    # (Python, C)
    input_violation: tuple         # (Python, C): largest excess before the clip, N m
    final_error_difference: float  # max |e_C - e_Python| of the final tracking error (m, m, rad); NaN after a fall

    @property
    def limit_tol(self) -> float:
        """Excess before the clip that counts as the limit exceeded, N m (:data:`SINGLE_LIMIT_TOL` in single)."""
        return INPUT_LIMIT_TOL if self.precision == "double" else SINGLE_LIMIT_TOL

    @property
    def outcome_changed(self) -> bool:
        """A fall, or the torque limit (excess over :attr:`limit_tol`), differs."""
        py, c = self.input_violation
        return self.fell[0] != self.fell[1] or (py > self.limit_tol) != (c > self.limit_tol)

    @property
    def equal(self) -> bool:
        """Torques within :data:`TORQUE_TOL` at every step, same flags, same outcome."""
        return (self.max_abs_du <= TORQUE_TOL and self.same_in_mas and self.same_safe_action
                and not self.outcome_changed)


def compare_closed_loops(python, compiled, x0, reference, duration: float, *, name: str = "",
                         fall_angle: float | None = None) -> RunComparison:
    """Run one closed loop with each controller (a :class:`DualModeMPC` and a :class:`CompiledMPC` of
    the same design) and compare them step by step; ``x0``, ``reference``, ``duration`` and
    ``fall_angle`` are those of :func:`cmdlib.closedloop.simulate`."""
    extra = {} if fall_angle is None else {"fall_angle": fall_angle}
    log = logging.getLogger(simulate.__module__)
    level = log.level
    log.setLevel(logging.ERROR)                  # a run's health line: the comparison reports it
    try:
        rp = simulate(python, x0, reference, duration, name=name, **extra)
        rc = simulate(compiled, x0, reference, duration, name=name, **extra)
    finally:
        log.setLevel(level)
    n = min(rp.u.shape[0], rc.u.shape[0])
    du = float(np.max(np.abs(rp.u[:n] - rc.u[:n]))) if n else 0.0
    fell = (bool(rp.health.fell), bool(rc.health.fell))
    final = (math.nan if any(fell) else
             float(np.max(np.abs(final_tracking_error(rp) - final_tracking_error(rc)))))
    return RunComparison(
        name=name, n_c=int(python.design.settings.n_c), precision="single" if compiled.single else "double",
        n_steps=n, max_abs_du=du if rp.u.shape == rc.u.shape else math.inf,
        same_in_mas=bool(np.array_equal(rp.in_mas[:n], rc.in_mas[:n])),
        same_safe_action=bool(np.array_equal(rp.safe_action[:n], rc.safe_action[:n])),
        iteration_differences=int(np.sum(rp.iterations[:n] != rc.iterations[:n])),
        max_iterations=(int(rp.iterations.max(initial=0)), int(rc.iterations.max(initial=0))), fell=fell,
        input_violation=(float(input_violation(rp)), float(input_violation(rc))), final_error_difference=final)


def _controllers(design, precision: str):
    table = campaign_start_table(design.settings.n_c)
    return (DualModeMPC(design, start_table=table),
            compiled_controller(design, precision=precision, start_table=table))


def compare_scenarios(precision: str = "double", *, scenarios: Sequence = EQUALITY_SCENARIOS,
                      duration: float | None = None) -> list[RunComparison]:
    """The ``(scenario, n_c)`` pairs ``scenarios`` with the Python and the C step, each run for its own
    duration or ``duration`` (s) if shorter."""
    out = []
    for name, n_c in scenarios:
        sc = get_scenario(name)
        design = design_controller(scenario_settings(name, n_c=n_c))
        py, c = _controllers(design, precision)
        out.append(compare_closed_loops(py, c, sc.initial_state(), sc.make_reference(design.settings.Ts),
                                        sc.duration if duration is None else min(duration, sc.duration), name=name))
    return out


def compare_campaign(runs: int, precision: str = "double", *, start: int = 0,
                     settings: CampaignSettings | None = None) -> list[RunComparison]:
    """Draws ``start .. start + runs - 1`` of the committed campaign (seed 0; distribution ``settings``,
    default the committed campaign's) with the Python and the C step."""
    check_count("runs", runs)
    settings = CampaignSettings() if settings is None else settings
    cs = settings.controller_settings()
    py, c = _controllers(design_for(cs), precision)
    out = []
    for i in range(start, start + runs):
        draw = draw_run(settings, CAMPAIGN_SEED, i)
        out.append(compare_closed_loops(py, c, draw.x0, campaign_reference(draw, cs.Ts), settings.duration,
                                        name=f"campaign draw {i}", fall_angle=settings.fall_angle))
    return out


def equality_summary(rows: Sequence[RunComparison]) -> dict:
    """What a set of comparisons shows, as one JSON-ready dict (the chapter's table reads it)."""
    du = [r.max_abs_du for r in rows]
    return {"runs": len(rows), "steps": int(sum(r.n_steps for r in rows)), "max_abs_du": float(max(du, default=0)),
            "all_equal": all(r.equal for r in rows),
            "flags_differ": sum(not (r.same_in_mas and r.same_safe_action) for r in rows),
            "outcomes_changed": [r.name for r in rows if r.outcome_changed],
            "runs_with_iteration_differences": sum(r.iteration_differences > 0 for r in rows),
            "steps_with_iteration_differences": int(sum(r.iteration_differences for r in rows)),
            "max_final_error_difference": float(np.nanmax([r.final_error_difference for r in rows] + [0.0])),
            "limit_exceeded": [int(sum(r.input_violation[k] > INPUT_LIMIT_TOL for r in rows)) for k in (0, 1)],
            "max_input_violation": [float(max((r.input_violation[k] for r in rows), default=0)) for k in (0, 1)],
            "falls": [int(sum(r.fell[k] for r in rows)) for k in (0, 1)]}


def deployment_report(runs: int = 200) -> dict:
    """Equality (scenarios and ``runs`` campaign draws per precision) and footprint of the builds.

    ``{"equality": {precision: {"scenarios", "campaign", "rows"}}, "footprint": [...], "daqp_version",
    "machine"}``, JSON-ready (:func:`cmdlib.report.write_json`).
    """
    check_count("runs", runs)
    equality = {}
    for precision in PRECISIONS:
        sc = compare_scenarios(precision)
        camp = compare_campaign(runs, precision)
        equality[precision] = {"scenarios": equality_summary(sc), "campaign": equality_summary(camp),
                               "rows": [asdict(r) for r in sc + camp]}
    sizes = []
    for n_c in FOOTPRINT_N_C:
        design = design_for(CampaignSettings(n_c=n_c).controller_settings())
        table = campaign_start_table(n_c)
        for precision in PRECISIONS:
            for with_table in (False, True):
                c = compiled_controller(design, precision=precision, start_table=table if with_table else None)
                sizes.append({"nc": n_c, "precision": precision, "start_table": with_table, **footprint(c.out_dir)})
    return {"equality": equality, "footprint": sizes, "daqp_version": daqp_version(),
            "machine": platform.machine(), "torque_tol": TORQUE_TOL}


# --------------------------------------------------------------------------- tables
def load_report(path: str | Path | None = None) -> dict:
    """The deployment report (default the committed ``data/export/report.json``)."""
    return json.loads(Path(REPORT_PATH if path is None else path).read_text())


def comparison_rows(rows: Sequence[RunComparison]) -> list[dict]:
    """One table row per compared closed loop (for :func:`cmdlib.report.markdown_table`)."""
    return [{"run": r.name, "n_c": r.n_c, "precision": r.precision, "steps": r.n_steps,
             "max |du| (N m)": r.max_abs_du, "same flags": r.same_in_mas and r.same_safe_action,
             "iterations (Python / C)": f"{r.max_iterations[0]} / {r.max_iterations[1]}",
             "steps with other iterations": r.iteration_differences, "outcome changed": r.outcome_changed}
            for r in rows]


def equality_rows(report: Mapping) -> list[dict]:
    """The report's equality summary: one row per precision and family (scenarios, campaign draws)."""
    out = []
    for precision, entry in report["equality"].items():
        for family in ("scenarios", "campaign"):
            s = entry[family]
            out.append({"precision": precision, "runs": f"{s['runs']} {family}", "steps": s["steps"],
                        "max |du| (N m)": s["max_abs_du"], "runs with other flags": s["flags_differ"],
                        "runs with other iterations": s["runs_with_iteration_differences"],
                        "largest excess before the clip, Python / C (N m)":
                            f"{s['max_input_violation'][0]:.2g} / {s['max_input_violation'][1]:.2g}",
                        "outcomes changed": ", ".join(s["outcomes_changed"]) or "none",
                        "max final-error change": s["max_final_error_difference"]})
    return out


def footprint_rows(report: Mapping, target: Mapping = EMBEDDED_TARGET) -> list[dict]:
    """The builds' memory (KiB) beside ``target``'s RAM and flash."""
    kib = 1024.0
    return [{"n_c": f["nc"], "precision": f["precision"], "stored working sets": "yes" if f["start_table"] else "no",
             "code": f["code"] / kib, "constant data": f["const_data"] / kib, "workspace": f["workspace"] / kib,
             "flash": f["flash"] / kib, "RAM": f["ram"] / kib,
             f"fits {target['name']}": f["flash"] <= target["flash"] and f["ram"] <= target["ram"]}
            for f in report["footprint"]]


def timing_rows(bench: Mapping, backends: Sequence[str] = ("c", "c-single", "daqp", "cvxpy-clarabel")) -> list[dict]:
    """A bench report's pooled step times of ``backends`` per n_c, beside the paper's qpOASES worst case
    and the C step's targets (:data:`C_TARGETS`; ``bench`` is :func:`cmdlib.analysis.benchmark.load_report`)."""
    rows = []
    for r in bench["pooled"]:
        if r["backend"] not in backends:
            continue
        targets = [t for t in C_TARGETS if t["nc"] == r["nc"]] if r["backend"] == "c" else []
        met = [f"{t['field'].split('_')[0]} <= {t['limit']:g} ms: {'met' if r[t['field']] <= t['limit'] else 'MISSED'}"
               for t in targets]
        paper = TIMING["peak_s"].get(r["nc"])
        rows.append({"n_c": r["nc"], "backend": r["backend"], "median ms": r["median_ms"], "p99 ms": r["p99_ms"],
                     "max ms": r["max_ms"], "iter max": r.get("iterations_max"),
                     f"paper (qpOASES, {TIMING['cpu']}) ms": None if paper is None else 1e3 * paper,
                     "target": "; ".join(met) or "-"})
    order = {b: i for i, b in enumerate(backends)}
    return sorted(rows, key=lambda row: (row["n_c"], order[row["backend"]]))
