"""Run a whole benchmark: the cases of :mod:`cmdlib.analysis.timing`, the one-off costs, the targets.

:func:`run_benchmark` designs each horizon of a :class:`~cmdlib.analysis.timing.BenchConfig`
once, times every scenario (:func:`cmdlib.analysis.timing.time_case`) with every loaded
OpenBLAS pinned to one thread (:class:`cmdlib.analysis.machine.single_blas_thread`), then
times the one-off costs (:func:`time_one_off`) and judges the workbench's targets
(:func:`check_targets`).  The :class:`BenchmarkReport` it returns is written as JSON by
:meth:`BenchmarkReport.write` (one record a line, floats to 5 significant digits) and read back
by :func:`load_report`.

One-off costs
-------------
:func:`time_one_off` times the symbolic model derivation in a fresh process with an empty
``CMDLIB_CACHE_DIR`` (cold) and again with the file it wrote (cached), the controller design
with the MAS computed from scratch (``use_cache=False``) and from the cache, for each n_c,
and the section computations of Figs 5-6 (:mod:`cmdlib.analysis.mcas`: the exact sections and
the paper's grid method), recording any failure instead of stopping.

Targets
-------
The paper's execution times (:data:`cmdlib.paper.TIMING`: 3 ms at n_c = 10 on the y step,
6.4 ms at n_c = 28 on the figure-of-8, qpOASES on an i7-4720HQ) are the reference; the
targets are the workbench's own: a worst-case step of at most :data:`TARGET_STEP_S` with the
default backend, at least :data:`TARGET_FACTOR_UNDER_PAPER` times under the paper's figure on
the same scenario and :data:`TARGET_SPEEDUP` times under the ``cvxpy-clarabel`` baseline, and
the design with the MAS from scratch at n_c = 10 within :data:`TARGET_MAS_S`.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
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
           "REPORT_DIR", "SCHEMA", "BenchmarkReport", "run_benchmark", "time_one_off", "check_targets",
           "load_report", "latest_report"]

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


# ---------------------------------------------------------------------------
# One-off costs
# ---------------------------------------------------------------------------
_MODEL_PROBE = """
import json, time
t0 = time.perf_counter()
from cmdlib import model
t1 = time.perf_counter()
derive = None
if {cold}:
    model.derive_symbolic()
    derive = time.perf_counter() - t1
t2 = time.perf_counter()
model.numeric_functions()
t3 = time.perf_counter()
A, B = model.linearise()
model.discretise(A, B, {Ts!r})
t4 = time.perf_counter()
print(json.dumps({{"import_s": t1 - t0, "derive_symbolic_s": derive, "numeric_functions_s": t3 - t2,
                  "linearise_discretise_s": t4 - t3, "total_s": t4 - t0}}))
"""


def _model_probe(cache_dir: str, cold: bool) -> dict:
    """Time importing, deriving (``cold``) and linearising the model in a fresh process."""
    env = dict(os.environ, CMDLIB_CACHE_DIR=cache_dir)
    code = _MODEL_PROBE.format(cold=bool(cold), Ts=float(SIMULATION["Ts"]))
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=1800)
    if proc.returncode != 0:
        raise RuntimeError(f"model timing subprocess failed: {proc.stderr.strip().splitlines()[-1:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _time_section(fig: str, nc: int) -> dict:
    """Design and the exact sections (through the origin, through theta_p_dot) of one figure."""
    entry: dict[str, Any] = {}
    try:
        tic = time.perf_counter()
        design = design_controller(_FIGURES[fig](nc))
        entry["design_s"] = time.perf_counter() - tic
        through = {"theta_p_dot": SECTION_THROUGH_THETA_P_DOT}
        for label, thr in (("origin", None), (f"theta_p_dot={SECTION_THROUGH_THETA_P_DOT:g}", through)):
            tic = time.perf_counter()
            sec = mcas_section(design, through=thr)
            entry[label] = {"time_s": time.perf_counter() - tic, "n_lps": int(sec.n_lps),
                            "converged": bool(sec.converged)}
    except Exception as exc:   # recorded, the benchmark goes on
        entry["error"] = f"{type(exc).__name__}: {exc}"
    return entry


def _time_grid() -> dict:
    """The paper's grid method once (:data:`_GRID_CASE`, v_y over :data:`cmdlib.paper.SECTION_V_Y_RANGE`)."""
    fig, nc, n = _GRID_CASE
    try:
        design = design_controller(_FIGURES[fig](nc))
        tic = time.perf_counter()
        grid = grid_section(design, np.linspace(*SECTION_V_Y_RANGE, n))
        return {"case": f"{fig} n_c={nc}, {n} v_y points", "time_s": time.perf_counter() - tic,
                "n_lps": int(grid.n_lps)}
    except Exception as exc:
        return {"error": f"{type(exc).__name__}: {exc}"}


def _time_feasibility(n_c_values: tuple | None, log) -> dict:
    """Time the section computations of Figs 5-6 (:mod:`cmdlib.analysis.mcas`).

    Per figure and horizon: the design (MAS from the cache when present) and the exact
    (v_y, theta_p) section through the origin and through theta_p_dot = 4 rad/s
    (:func:`cmdlib.analysis.mcas.mcas_section`); once, the paper's grid method at Fig. 5,
    n_c = 8 (v_y from -5 to 5 m/s in 0.01 steps, two LPs per point).  Failures are recorded.
    """
    n_c_values = FIGURE_N_C if n_c_values is None else n_c_values
    out: dict[str, Any] = {"available": True, "sections": {}, "grid": None}
    t_all = time.perf_counter()
    for fig in _FIGURES:
        for nc in n_c_values:
            entry = out["sections"][f"{fig} n_c={nc}"] = _time_section(fig, nc)
            log(f"  feasibility {fig} n_c={nc}: " + (entry.get("error") or ", ".join(
                f"{k} {v['time_s']:.2f} s ({v['n_lps']} LPs)" for k, v in entry.items() if isinstance(v, dict))))
    out["grid"] = _time_grid()
    out["total_s"] = time.perf_counter() - t_all
    return out


def _time_design(nc: int) -> dict:
    """The design of the y-step settings at ``nc``: MAS from scratch, then from the cache."""
    s = scenario_settings(PAPER_SCENARIOS[0], n_c=nc)
    entry: dict[str, Any] = {}
    try:
        tic = time.perf_counter()
        d = design_controller(s, use_cache=False)
        entry["cold_s"] = time.perf_counter() - tic
        entry.update(mas_build_time_s=float(d.mas.build_time_s), mas_rows=int(np.asarray(d.mas.t).size),
                     mas_n_lps=int(d.mas.n_lps), mas_converged=bool(d.mas.converged), n_w=int(d.n_w),
                     m=int(d.t.shape[0]))
        design_controller(s)                   # make sure the cache holds this MAS (untimed)
        tic = time.perf_counter()
        design_controller(s)
        entry["cached_s"] = time.perf_counter() - tic
    except Exception as exc:   # recorded loudly in the report, the run goes on
        entry["error"] = f"{type(exc).__name__}: {exc}"
    return entry


def time_one_off(config: BenchConfig, log: Callable[[str], None] | None = None) -> dict:
    """Time the one-off costs: model derivation, controller design / MAS, feasibility sections.

    Parameters
    ----------
    config : BenchConfig
        ``model_cold`` selects the cold derivation; ``cold_design_n_c`` the horizons whose
        design is computed from scratch; ``feasibility`` and ``feasibility_n_c`` the sections.
    log : callable, optional
        Receives progress lines.

    Returns
    -------
    dict
        ``model``: ``cold`` (a fresh process with an empty ``CMDLIB_CACHE_DIR``:
        ``derive_symbolic_s``, ``numeric_functions_s`` (code generation), ...) or ``None``, and
        ``cached`` (a fresh process loading the generated file); ``design``: per n_c the
        wall time of ``design_controller(use_cache=False)`` (``cold_s``, with the MAS's own
        ``mas_build_time_s``, rows, LP count, convergence) and with the cache (``cached_s``);
        ``feasibility``: the section timings (``available``, ``sections``, ``grid``,
        ``total_s``) or None.
    """
    log = log or (lambda s: None)
    out: dict[str, Any] = {"model": {}, "design": {}, "feasibility": None}
    with tempfile.TemporaryDirectory(prefix="cmdlib-bench-cache-") as tmp:
        if config.model_cold:
            out["model"]["cold"] = _model_probe(tmp, cold=True)
            log(f"  model derivation (cold): {out['model']['cold']['total_s']:.1f} s")
        else:
            out["model"]["cold"] = None
            _model_probe(tmp, cold=False)          # populate the temporary cache
        out["model"]["cached"] = _model_probe(tmp, cold=False)
        log(f"  model (cached): {out['model']['cached']['total_s']:.2f} s")
    for nc in config.cold_design_n_c:
        entry = out["design"][str(nc)] = _time_design(nc)
        log(f"  design n_c={nc}: " + (entry.get("error") or
                                      f"{entry['cold_s']:.2f} s cold (MAS {entry['mas_build_time_s']:.2f} s, "
                                      f"{entry['mas_rows']} rows), {entry['cached_s']:.3f} s cached"))
    out["feasibility"] = _time_feasibility(config.feasibility_n_c, log) if config.feasibility else None
    return out
# ---------------------------------------------------------------------------
# Targets
# ---------------------------------------------------------------------------
def _step_targets(recs: Sequence[dict], nc: int, limit_s: float) -> list[dict]:
    """The worst-case step target of the default backend at ``nc`` (all steps, then after step 0)."""
    worst = max(recs, key=lambda r: r["max_ms"])
    mx, limit = worst["max_ms"], 1e3 * limit_s
    raw = max(r["max_raw_ms"] for r in recs)
    p99 = max(r["p99_ms"] for r in recs)
    cl = max(r.get("closed_loop_max_ms", float("nan")) for r in recs)
    per = ", ".join(f"{r['scenario']} {r['max_ms']:.3f} ({r.get('iterations_max', '?')} it.)" for r in recs)
    out = [{"target": f"worst-case step, {DEFAULT_BACKEND}, n_c={nc} (ms)", "value": mx, "limit": limit,
            "met": bool(mx <= limit),
            "detail": f"worst at {worst['scenario']} step {worst['peak_step']}; per scenario: {per}; "
                      f"p99 {p99:.3f} ms, raw max {raw:.3f} ms, in-situ closed-loop max {cl:.3f} ms"}]
    after = [r for r in recs if r.get("max_after_step0_ms") is not None]
    if after and any(r.get("step0_ms") is not None for r in recs):
        w = max(after, key=lambda r: r["max_after_step0_ms"])
        s0 = max(r["step0_ms"] for r in recs if r.get("step0_ms") is not None)
        out.append({"target": f"worst-case step after step 0, {DEFAULT_BACKEND}, n_c={nc} (ms)",
                    "value": w["max_after_step0_ms"], "limit": limit, "met": bool(w["max_after_step0_ms"] <= limit),
                    "detail": f"step 0 (the first solve of a run) {s0:.3f} ms; "
                              f"worst later step at {w['scenario']}"})
    return out


def _paper_targets(recs: Sequence[dict], nc: int) -> list[dict]:
    """The factor under the paper's t_exec at ``nc`` (same scenario) and the speedup over the baseline."""
    out = []
    paper_ms = 1e3 * TIMING["peak_s"][nc]
    paper_sc = TIMING["peak_scenario"][nc]
    same = [r for r in recs if r["scenario"] == paper_sc]
    if same:
        factor = paper_ms / same[0]["max_ms"]
        mx = max(r["max_ms"] for r in recs)
        out.append({"target": f"factor under the paper's {paper_ms:g} ms ({paper_sc}), n_c={nc}", "value": factor,
                    "limit": TARGET_FACTOR_UNDER_PAPER, "met": bool(factor >= TARGET_FACTOR_UNDER_PAPER),
                    "detail": f"paper's {TIMING['solver']} worst case ({TIMING['cpu']}) / "
                              f"this max_ms on the same scenario; over all scenarios timed: {paper_ms / mx:.1f}x"})
    sp = [r["speedup_worst"] for r in recs if r.get("speedup_worst") is not None]
    if sp:
        cons = [r["speedup_worst_vs_median"] for r in recs if r.get("speedup_worst_vs_median") is not None]
        out.append({"target": f"speedup over {BASELINE_BACKEND}, n_c={nc} (worst case vs worst case)",
                    "value": min(sp), "limit": TARGET_SPEEDUP, "met": bool(min(sp) >= TARGET_SPEEDUP),
                    "detail": "min over scenarios of baseline max / default-backend max; baseline median / "
                              f"default-backend max: {min(cons):.0f}x; on the median: "
                              + ", ".join(f"{r['speedup']:.0f}x" for r in recs if r.get("speedup") is not None)})
    return out


def check_targets(records: Sequence[dict], one_off: dict | None = None) -> list[dict]:
    """Compare the measurements with the workbench's targets (:data:`TARGET_STEP_S`, ...).

    For the default backend at each n_c of :data:`TARGET_STEP_S` (worst case over the
    scenarios timed): ``max_ms`` against :data:`TARGET_STEP_S`; the factor under the paper's
    t_exec (:data:`cmdlib.paper.TIMING`) on the scenario it was measured on (target
    >= :data:`TARGET_FACTOR_UNDER_PAPER`); ``speedup_worst`` against the baseline, worst case
    against worst case (target >= :data:`TARGET_SPEEDUP`).  And the design including the MAS
    at n_c = :data:`TARGET_MAS_N_C` (target <= :data:`TARGET_MAS_S`).

    Parameters
    ----------
    records : sequence of dict
        From :func:`case_records`.
    one_off : dict, optional
        From :func:`time_one_off`.

    Returns
    -------
    list of dict
        ``{"target", "value", "limit", "met", "detail"}``; ``met`` is None when not measured.
    """
    out = []
    for nc, limit in TARGET_STEP_S.items():
        recs = [r for r in records if r["nc"] == nc and r["backend"] == DEFAULT_BACKEND]
        if recs:
            out += _step_targets(recs, nc, limit) + _paper_targets(recs, nc)
    design = (one_off or {}).get("design", {}).get(str(TARGET_MAS_N_C))
    if design is not None:
        val = design.get("cold_s")
        out.append({"target": f"design incl. MAS from scratch, n_c={TARGET_MAS_N_C} (s)", "value": val,
                    "limit": TARGET_MAS_S, "met": None if val is None else bool(val <= TARGET_MAS_S),
                    "detail": design.get("error") or f"MAS alone {design.get('mas_build_time_s', float('nan')):.2f} s"})
    return out


# ---------------------------------------------------------------------------
# Report
# ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class BenchmarkReport:
    """Result of :func:`run_benchmark`.

    Attributes
    ----------
    config : BenchConfig
    machine : dict
        :func:`cmdlib.analysis.machine.machine_info` at the start of the run.
    records : list of dict
        One per (scenario, n_c, backend), from :func:`case_records`.
    pooled : list of dict
        Per (n_c, backend) over all scenarios, from :func:`pooled_records`.
    one_off : dict or None
        From :func:`time_one_off`.
    targets : list of dict
        From :func:`check_targets`.
    errors : list of str
        Cases that could not be run (e.g. a design that failed), with the reason.
    load_average : dict
        ``before`` and ``after`` the run (1, 5, 15 min).
    created : str
        UTC time of the run (ISO 8601).
    wall_time_s : float
    cases : tuple of BenchCase
        The closed loops and per-step timings (not written to JSON).
    """

    config: BenchConfig
    machine: dict
    records: list
    pooled: list
    one_off: dict | None
    targets: list
    errors: list
    load_average: dict
    created: str
    wall_time_s: float
    cases: tuple = field(default=(), repr=False)

    def to_dict(self) -> dict:
        """The JSON document written by :meth:`write` (everything but :attr:`cases`)."""
        return to_jsonable({
            "schema": SCHEMA,
            "created": self.created,
            "config": self.config.to_dict(),
            "machine": self.machine,
            "load_average": self.load_average,
            "wall_time_s": self.wall_time_s,
            "method": _method_text(self.config),
            "records": self.records,
            "pooled": self.pooled,
            "one_off": self.one_off,
            "targets": self.targets,
            "errors": self.errors,
        })

    def write(self, path) -> Path:
        """Write :meth:`to_dict` as JSON, one record a line, floats to 5 significant digits.

        Parameters
        ----------
        path : str or Path
            Parent folders are created; the file is replaced atomically.

        Returns
        -------
        Path
        """
        return write_json(path, self.to_dict(), records_per_line=True, digits=5)

    def write_records(self, path) -> Path:
        """Write :attr:`records` alone, as a JSON list (the ``--json FILE`` output).

        Parameters
        ----------
        path : str or Path

        Returns
        -------
        Path
        """
        return write_json(path, self.records, records_per_line=True, digits=5)

    def case(self, scenario: str, n_c: int) -> BenchCase:
        """The :class:`BenchCase` of one scenario and horizon (``KeyError`` if not run)."""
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
        f"speedup_worst_vs_median = baseline median over its QP steps / max."
    )


def run_benchmark(config: BenchConfig | None = None, log: Callable[[str], None] | None = None) -> BenchmarkReport:
    """Run the benchmark described by ``config`` (default :func:`full_config`).

    Designs each horizon once (MAS from the on-disk cache), runs :func:`time_case` for every
    scenario, then (``config.one_off``) :func:`time_one_off`, and checks the targets.  A
    horizon whose design fails is recorded in ``errors`` and skipped.  Every loaded OpenBLAS
    runs one thread meanwhile (:class:`cmdlib.analysis.machine.single_blas_thread`).

    Parameters
    ----------
    config : BenchConfig, optional
    log : callable, optional
        Receives progress lines (e.g. ``print``).

    Returns
    -------
    BenchmarkReport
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
        cases, errors = _time_cases(config, log)
        records = [rec for case in cases for rec in case_records(case)]
        costs = time_one_off(config, log) if config.one_off else None
        return BenchmarkReport(
            config=config, machine=machine, records=records, pooled=pooled_records(cases), one_off=costs,
            targets=check_targets(records, costs), errors=errors,
            load_average={"before": load_before, "after": list(os.getloadavg())},
            created=created, wall_time_s=time.perf_counter() - t0, cases=tuple(cases))


def _time_cases(config: BenchConfig, log: Callable[[str], None]) -> tuple[list[BenchCase], list[str]]:
    """:func:`time_case` for every horizon and scenario; failures are returned as error lines."""
    cases, errors = [], []
    for nc in config.n_c:
        try:
            tic = time.perf_counter()
            design = design_controller(scenario_settings(config.scenarios[0], n_c=nc))
            log(f"design n_c={nc}: {design.n_w} variables, {design.t.shape[0]} rows "
                f"({time.perf_counter() - tic:.1f} s)")
        except Exception as exc:
            errors.append(f"design n_c={nc}: {type(exc).__name__}: {exc}")
            log(f"design n_c={nc} FAILED: {exc}")
            continue
        for scenario in config.scenarios:
            try:
                if scenario_settings(scenario, n_c=nc) != design.settings:
                    design = design_controller(scenario_settings(scenario, n_c=nc))
                cases.append(time_case(scenario, design, config, log))
            except Exception as exc:
                errors.append(f"{scenario} n_c={nc}: {type(exc).__name__}: {exc}")
                log(f"{scenario} n_c={nc} FAILED: {exc}")
    return cases, errors


# ---------------------------------------------------------------------------
# Reading reports
# ---------------------------------------------------------------------------
def load_report(path) -> dict:
    """Read a report written by :meth:`BenchmarkReport.write`.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    dict
        The JSON document (``records``, ``machine``, ``one_off``, ...).

    Raises
    ------
    ValueError
        If the file is not a cmdlib benchmark report.
    """
    with open(path) as fh:
        doc = json.load(fh)
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
        raise ValueError(f"{path} is not a cmdlib benchmark report (schema {SCHEMA})")
    return doc


def latest_report(directory=None, name: str = "full") -> Path | None:
    """Path of ``bench-<name>.json`` in ``directory`` (default :data:`REPORT_DIR`), if it exists.

    Parameters
    ----------
    directory : str or Path, optional
    name : str
        Configuration name.

    Returns
    -------
    Path or None
    """
    path = Path(REPORT_DIR if directory is None else directory) / f"bench-{name}.json"
    return path if path.exists() else None
