"""The whole benchmark (``python -m cmdlib bench``): the timed cases, the one-off costs, the targets, the report.

:func:`run_benchmark` times every case of a :class:`~cmdlib.analysis.timing.BenchConfig` by
:func:`cmdlib.analysis.timing.time_case` (BLAS on one thread), the work done once
(:func:`time_one_off`), and judges the workbench's targets beside :data:`cmdlib.paper.TIMING`
(:func:`check_targets`).  Reports: ``data/benchmarks/`` (its README describes the fields).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg  # noqa: F401  (loads scipy's own OpenBLAS before run_benchmark pins the threads)

from cmdlib.analysis.machine import machine_info, single_blas_thread
from cmdlib.analysis.mcas import grid_section, mcas_section
from cmdlib.analysis.timing import (BASELINE_BACKEND, DEFAULT_BACKEND, PAPER_SCENARIOS, BenchCase, BenchConfig,
                                    case_records, full_config, pooled_records, time_case)
from cmdlib.closedloop import scenario_settings
from cmdlib.controller import design_controller, fig5_settings, fig6_settings
from cmdlib.paper import FIGURE_N_C, SECTION_THROUGH_THETA_P_DOT, SECTION_V_Y_RANGE, SIMULATION, TIMING
from cmdlib.report import to_jsonable, write_json

__all__ = ["TARGET_STEP_S", "TARGET_MAS_S", "TARGET_MAS_N_C", "TARGET_FACTOR_UNDER_PAPER", "TARGET_SPEEDUP",
           "REPORT_DIR", "SCHEMA", "BenchmarkReport", "run_benchmark", "time_one_off", "check_targets", "target_rows",
           "one_off_rows", "load_report", "latest_report"]

#: The workbench's targets for the worst-case control step with the default backend, s, by n_c.
TARGET_STEP_S = {10: 0.3e-3, 28: 1.0e-3}
#: The workbench's target for the design including the MAS from scratch at n_c = :data:`TARGET_MAS_N_C`, s.
TARGET_MAS_S = 2.0
#: The horizon of :data:`TARGET_MAS_S`.
TARGET_MAS_N_C = 10
#: The workbench's target: the worst step this many times under the paper's t_exec (same scenario).
TARGET_FACTOR_UNDER_PAPER = 10.0
#: The workbench's target: worst-case speedup over the baseline backend.
TARGET_SPEEDUP = 50.0
#: Folder of the committed reports (``bench-<name>.json``).
REPORT_DIR = Path(__file__).resolve().parents[2] / "data" / "benchmarks"
#: ``"schema"`` of a report file.
SCHEMA = "cmdlib-bench/1"
#: Settings of the two feasibility figures whose sections :func:`time_one_off` times.
_FIGURES = {"fig5": fig5_settings, "fig6": fig6_settings}
#: The grid of the paper's grid method timed once: Fig. 5 at n_c = 8, 1001 v_y points.
_GRID_CASE = ("fig5", 8, 1001)


_MODEL_PROBE = """
import json
from time import perf_counter as clock
t0 = clock()
from cmdlib import model
t1 = clock()
if {cold}:
    model.derive_symbolic()
t2 = clock()
model.numeric_functions()
t3 = clock()
model.discretise(*model.linearise(), {Ts!r})
t4 = clock()
print(json.dumps({{"import_s": t1 - t0, "derive_symbolic_s": t2 - t1 if {cold} else None,
                  "numeric_functions_s": t3 - t2, "linearise_discretise_s": t4 - t3, "total_s": t4 - t0}}))
"""


def _model_probe(cache_dir: str, cold: bool) -> dict:
    """Time importing, deriving (``cold``) and linearising the model in a fresh process."""
    env = dict(os.environ, CMDLIB_CACHE_DIR=cache_dir)
    code = _MODEL_PROBE.format(cold=bool(cold), Ts=float(SIMULATION["Ts"]))
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=1800)
    if proc.returncode != 0:
        raise RuntimeError(f"model timing subprocess failed: {proc.stderr.strip().splitlines()[-1:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _timed(fn: Callable[[], Any]) -> tuple[Any, float]:
    """``fn()`` and its wall time, s (the one clock of the one-off costs)."""
    tic = time.perf_counter()
    value = fn()
    return value, time.perf_counter() - tic


def _recorded(fn: Callable[[dict], None]) -> dict:
    """``fn(entry)`` fills an entry; a failure is recorded in it (``error``) and the benchmark goes on."""
    entry: dict[str, Any] = {}
    try:
        fn(entry)
    except Exception as exc:
        entry["error"] = f"{type(exc).__name__}: {exc}"
    return entry


def _time_section(fig: str, nc: int) -> dict:
    """Design and the exact sections (through the origin, through theta_p_dot) of one figure."""
    def fill(entry):
        design, entry["design_s"] = _timed(lambda: design_controller(_FIGURES[fig](nc)))
        through = {"theta_p_dot": SECTION_THROUGH_THETA_P_DOT}
        for label, thr in (("origin", None), (f"theta_p_dot={SECTION_THROUGH_THETA_P_DOT:g}", through)):
            sec, t = _timed(lambda: mcas_section(design, through=thr))
            entry[label] = {"time_s": t, "n_lps": int(sec.n_lps), "converged": bool(sec.converged)}
    return _recorded(fill)


def _time_grid(entry: dict) -> None:
    """The paper's grid method once (:data:`_GRID_CASE`, v_y over :data:`cmdlib.paper.SECTION_V_Y_RANGE`)."""
    fig, nc, n = _GRID_CASE
    design = design_controller(_FIGURES[fig](nc))
    grid, t = _timed(lambda: grid_section(design, np.linspace(*SECTION_V_Y_RANGE, n)))
    entry.update(case=f"{fig} n_c={nc}, {n} v_y points", time_s=t, n_lps=int(grid.n_lps))


def _time_design(nc: int) -> dict:
    """The design of the y-step settings at ``nc``: MAS from scratch, then from the cache."""
    s = scenario_settings(PAPER_SCENARIOS[0], n_c=nc)

    def fill(entry):
        d, entry["cold_s"] = _timed(lambda: design_controller(s, use_cache=False))
        entry.update(mas_build_time_s=float(d.mas.build_time_s), mas_rows=int(np.asarray(d.mas.t).size),
                     mas_n_lps=int(d.mas.n_lps), mas_converged=bool(d.mas.converged), n_w=int(d.n_w),
                     m=int(d.t.shape[0]))
        design_controller(s)                   # make sure the cache holds this MAS (untimed)
        entry["cached_s"] = _timed(lambda: design_controller(s))[1]
    return _recorded(fill)


def time_one_off(config: BenchConfig, log: Callable[[str], None] | None = None) -> dict:
    """Time the work done once: the model (a fresh process, cold and cached), the designs, the sections.

    ``config`` selects the parts; ``log`` receives the rows of :func:`one_off_rows`.  Returns
    ``model`` (``cold``, ``cached``), ``design`` (per n_c: ``cold_s``, the MAS, ``cached_s``) and
    ``feasibility`` (``sections``, ``grid``, ``total_s``) or None; a failed part holds ``error``.
    """
    out: dict[str, Any] = {"model": {}, "design": {}, "feasibility": None}
    with tempfile.TemporaryDirectory(prefix="cmdlib-bench-cache-") as tmp:
        out["model"]["cold"] = _model_probe(tmp, cold=True) if config.model_cold else None
        if not config.model_cold:
            _model_probe(tmp, cold=False)          # populate the temporary cache
        out["model"]["cached"] = _model_probe(tmp, cold=False)
    for nc in config.n_c if config.design_n_c is None else config.design_n_c:
        out["design"][str(nc)] = _time_design(nc)
    if config.feasibility:
        t_all = time.perf_counter()
        feas = out["feasibility"] = {"available": True, "sections": {
            f"{fig} n_c={nc}": _time_section(fig, nc) for fig in _FIGURES
            for nc in (FIGURE_N_C if config.feasibility_n_c is None else config.feasibility_n_c)}}
        feas["grid"] = _recorded(_time_grid)
        feas["total_s"] = time.perf_counter() - t_all
    if log:
        for row in one_off_rows(out):
            log(f"  {row['cost']}: {row['time (s)']} s; {row['detail']}")
    return out


def one_off_rows(one_off: Mapping) -> list[dict]:
    """One table row per one-off cost of :func:`time_one_off` (a failed part: no time, its error as detail)."""
    rows = []
    cold, cached = one_off["model"].get("cold"), one_off["model"]["cached"]
    if cold:
        rows.append({"cost": "model derivation, cold (fresh process, empty cache)", "time (s)": cold["total_s"],
                     "detail": f"symbolic {cold['derive_symbolic_s']:.1f} s, code generation and import "
                               f"{cold['numeric_functions_s']:.1f} s"})
    rows.append({"cost": "model, cached (fresh process, generated file present)", "time (s)": cached["total_s"],
                 "detail": ""})
    for nc, d in one_off["design"].items():
        rows.append({"cost": f"controller design, n_c = {nc}, MAS from scratch", "time (s)": d.get("cold_s"),
                     "detail": d["error"] if "error" in d else
                     f"MAS {d['mas_build_time_s']:.2f} s, {d['mas_rows']} rows, {d['mas_n_lps']} LPs; "
                     f"{d['cached_s']:.3f} s with the MAS from the cache"})
    feas = one_off.get("feasibility") or {}
    if not feas.get("available"):
        return rows + [{"cost": "feasibility sections", "time (s)": None, "detail": feas.get("note", "not measured")}]
    for key, e in feas["sections"].items():
        parts = {k: v for k, v in e.items() if isinstance(v, dict)}
        rows.append({"cost": f"feasibility section {key}",
                     "time (s)": None if "error" in e else sum(v["time_s"] for v in parts.values()),
                     "detail": e.get("error") or ", ".join(f"{k} {v['time_s']:.2f} s ({v['n_lps']} LPs)"
                                                            for k, v in parts.items())})
    g = feas.get("grid") or {}
    return rows + [{"cost": "paper's grid method", "time (s)": g.get("time_s"),
                    "detail": g["error"] if "error" in g else f"{g.get('case')}, {g.get('n_lps')} LPs"}]


def _target(name: str, value, limit, met, detail: str) -> dict:
    return {"target": name, "value": value, "limit": limit, "met": None if met is None else bool(met), "detail": detail}


def _step_targets(recs: Sequence[dict], nc: int, limit_s: float) -> list[dict]:
    """The worst-case step target of the default backend at ``nc`` (all steps, then after step 0)."""
    worst = max(recs, key=lambda r: r["max_ms"])
    mx, limit = worst["max_ms"], 1e3 * limit_s
    cl = max(r.get("closed_loop_max_ms", float("nan")) for r in recs)
    per = ", ".join(f"{r['scenario']} {r['max_ms']:.3f} ({r.get('iterations_max', '?')} it.)" for r in recs)
    out = [_target(f"worst-case step, {DEFAULT_BACKEND}, n_c={nc} (ms)", mx, limit, mx <= limit,
                   f"worst at {worst['scenario']} step {worst['peak_step']}; per scenario: {per}; "
                   f"p99 {max(r['p99_ms'] for r in recs):.3f} ms, raw max {max(r['max_raw_ms'] for r in recs):.3f} "
                   f"ms, in-situ closed-loop max {cl:.3f} ms")]
    after = [r for r in recs if r.get("max_after_step0_ms") is not None]
    step0 = [r["step0_ms"] for r in recs if r.get("step0_ms") is not None]
    if after and step0:
        w = max(after, key=lambda r: r["max_after_step0_ms"])
        out.append(_target(f"worst-case step after step 0, {DEFAULT_BACKEND}, n_c={nc} (ms)", w["max_after_step0_ms"],
                           limit, w["max_after_step0_ms"] <= limit,
                           f"step 0 (the first solve of a run) {max(step0):.3f} ms; worst later step at "
                           f"{w['scenario']}"))
    return out


def _paper_targets(recs: Sequence[dict], nc: int) -> list[dict]:
    """The factor under the paper's t_exec at ``nc`` (same scenario) and the speedup over the baseline."""
    out = []
    paper_ms, paper_sc = 1e3 * TIMING["peak_s"][nc], TIMING["peak_scenario"][nc]
    same = [r for r in recs if r["scenario"] == paper_sc]
    if same:
        factor = paper_ms / same[0]["max_ms"]
        out.append(_target(f"factor under the paper's {paper_ms:g} ms ({paper_sc}), n_c={nc}", factor,
                           TARGET_FACTOR_UNDER_PAPER, factor >= TARGET_FACTOR_UNDER_PAPER,
                           f"paper's {TIMING['solver']} worst case ({TIMING['cpu']}) / this max_ms on the same "
                           f"scenario; over all scenarios timed: {paper_ms / max(r['max_ms'] for r in recs):.1f}x"))
    sp = [r["speedup_worst"] for r in recs if r.get("speedup_worst") is not None]
    if sp:
        cons = min(r["speedup_worst_vs_median"] for r in recs if r.get("speedup_worst_vs_median") is not None)
        out.append(_target(f"speedup over {BASELINE_BACKEND}, n_c={nc} (worst case vs worst case)", min(sp),
                           TARGET_SPEEDUP, min(sp) >= TARGET_SPEEDUP,
                           f"min over scenarios of baseline max / default-backend max; baseline median / "
                           f"default-backend max: {cons:.0f}x; on the median: "
                           + ", ".join(f"{r['speedup']:.0f}x" for r in recs if r.get("speedup") is not None)))
    return out


def check_targets(records: Sequence[dict], one_off: dict | None = None) -> list[dict]:
    """Judge records (:func:`~cmdlib.analysis.timing.case_records`) and one-off costs against the targets.

    At each n_c of :data:`TARGET_STEP_S`, over the default backend: the worst step (and after
    step 0), the factor under the paper's t_exec on its scenario, the worst-case speedup over
    the baseline; and the design with the MAS from scratch at :data:`TARGET_MAS_N_C`.  Returns
    ``{"target", "value", "limit", "met", "detail"}`` dicts, ``met`` None when not measured.
    """
    out = []
    for nc, limit in TARGET_STEP_S.items():
        recs = [r for r in records if r["nc"] == nc and r["backend"] == DEFAULT_BACKEND]
        if recs:
            out += _step_targets(recs, nc, limit) + _paper_targets(recs, nc)
    design = (one_off or {}).get("design", {}).get(str(TARGET_MAS_N_C))
    if design is not None:
        val = design.get("cold_s")
        out.append(_target(f"design incl. MAS from scratch, n_c={TARGET_MAS_N_C} (s)", val, TARGET_MAS_S,
                           None if val is None else val <= TARGET_MAS_S,
                           design.get("error") or f"MAS alone {design.get('mas_build_time_s', float('nan')):.2f} s"))
    return out


def target_rows(targets: Sequence[Mapping]) -> list[dict]:
    """One table row per target of :func:`check_targets`: status ``met``, ``MISSED`` or ``not measured``."""
    state = {True: "met", False: "MISSED", None: "not measured"}
    return [{"target": t["target"], "measured": t["value"], "limit": t["limit"], "status": state[t["met"]],
             "detail": t["detail"]} for t in targets]


@dataclass(frozen=True, eq=False)
class BenchmarkReport:
    """Result of :func:`run_benchmark`; everything but :attr:`cases` is written by :meth:`write`."""

    config: BenchConfig
    machine: dict              # machine_info() at the start of the run
    records: list              # one per (scenario, n_c, backend): timing.case_records
    pooled: list               # per (n_c, backend) over the scenarios: timing.pooled_records
    one_off: dict | None
    targets: list
    errors: list               # cases that could not be run, with the reason
    load_average: dict         # "before" and "after" the run (1, 5, 15 min)
    created: str               # UTC, ISO 8601
    wall_time_s: float
    cases: tuple = field(default=(), repr=False)

    def to_dict(self) -> dict:
        """The JSON document written by :meth:`write`."""
        return to_jsonable({
            "schema": SCHEMA, "created": self.created, "config": self.config.to_dict(), "machine": self.machine,
            "load_average": self.load_average, "wall_time_s": self.wall_time_s, "method": _method_text(self.config),
            "records": self.records, "pooled": self.pooled, "one_off": self.one_off, "targets": self.targets,
            "errors": self.errors})

    def write(self, path) -> Path:
        """Write :meth:`to_dict` atomically to ``path``, one record a line, floats to 5 significant digits."""
        return write_json(path, self.to_dict(), records_per_line=True, digits=5)

    def write_records(self, path) -> Path:
        """Write :attr:`records` alone, as a JSON list (the ``--json FILE`` output)."""
        return write_json(path, self.records, records_per_line=True, digits=5)

    def case(self, scenario: str, n_c: int) -> BenchCase:
        """The :class:`~cmdlib.analysis.timing.BenchCase` of one scenario and horizon (``KeyError`` if not run)."""
        for c in self.cases:
            if c.scenario == scenario and c.n_c == n_c:
                return c
        raise KeyError(f"no case ({scenario!r}, n_c={n_c}) in this report")


def _method_text(config: BenchConfig) -> str:
    every = ", ".join(b for b in config.backends if b in config.every_step_backends) or "none"
    subset = ", ".join(b for b in config.backends if b not in config.every_step_backends) or "none"
    return (
        f"Whole control step (DualModeMPC.step: rhs b = t - F_x x - F_r r, QP solve, u) = StepResult.step_time_s, "
        f"replayed on the states and previews of the {DEFAULT_BACKEND} closed loop ({config.plant} plant). "
        f"Every step timed for: {every} ({config.repeats} replays from a reset controller). "
        f"Subset timed for: {subset} ({config.subset_repeats} replay(s)): every {config.stride}-th step, the "
        f"{config.n_peak_steps} slowest {DEFAULT_BACKEND} steps, the first preview change and the reference step "
        f"instant (stride over the steps that solve a QP). Controller option skip_qp_in_mas={config.skip_qp_in_mas}. "
        f"One untimed solve per backend before timing; gc disabled while timing. Per-step time = min "
        f"over replays; median/p99/max over steps; *_raw over all samples; qp_* over the steps that solved a QP. "
        f"Ratios to {BASELINE_BACKEND} on the common QP steps; speedup_worst = baseline max / max; "
        f"speedup_worst_vs_median = baseline median over its QP steps / max.")


def run_benchmark(config: BenchConfig | None = None, log: Callable[[str], None] | None = None) -> BenchmarkReport:
    """Run the benchmark of ``config`` (default :func:`~cmdlib.analysis.timing.full_config`), BLAS on one thread.

    Each horizon is designed once (MAS from the cache); a case that fails is recorded in
    ``errors`` and skipped; ``log`` receives progress lines (e.g. ``print``).
    """
    config = full_config() if config is None else config
    log = log or (lambda s: None)
    with single_blas_thread():
        t0 = time.perf_counter()
        created = datetime.now(timezone.utc).isoformat(timespec="seconds")
        machine = machine_info()
        load_before = list(os.getloadavg())
        log(f"cmdlib bench ({config.name}): {machine['cpu_model']}, {machine['usable_cpus']} cpus, "
            f"load {load_before[0]:.2f}, BLAS threads {machine['blas_threads']}")
        cases, errors = [], []
        for nc in config.n_c:
            design = None
            for scenario in config.scenarios:
                try:
                    settings = scenario_settings(scenario, n_c=nc)
                    if design is None or settings != design.settings:
                        design = design_controller(settings)
                    cases.append(time_case(scenario, design, config, log))
                except Exception as exc:
                    errors.append(f"{scenario} n_c={nc}: {type(exc).__name__}: {exc}")
                    log(f"{scenario} n_c={nc} FAILED: {exc}")
        records = [rec for case in cases for rec in case_records(case)]
        costs = time_one_off(config, log) if config.one_off else None
        return BenchmarkReport(
            config=config, machine=machine, records=records, pooled=pooled_records(cases), one_off=costs,
            targets=check_targets(records, costs), errors=errors,
            load_average={"before": load_before, "after": list(os.getloadavg())},
            created=created, wall_time_s=time.perf_counter() - t0, cases=tuple(cases))


def load_report(path) -> dict:
    """The JSON document of a report written by :meth:`BenchmarkReport.write` (``ValueError`` if it is not one)."""
    with open(path) as fh:
        doc = json.load(fh)
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
        raise ValueError(f"{path} is not a cmdlib benchmark report (schema {SCHEMA})")
    return doc


def latest_report(directory=None, name: str = "full") -> Path | None:
    """Path of ``bench-<name>.json`` in ``directory`` (default :data:`REPORT_DIR`), None if absent."""
    path = Path(REPORT_DIR if directory is None else directory) / f"bench-{name}.json"
    return path if path.exists() else None
