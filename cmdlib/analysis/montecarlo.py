"""Section V robustness study: the Monte Carlo distribution of the randomised-run engine.

A :class:`MonteCarloCase` runs a Section IV scenario on the experiment-like plant of
:mod:`cmdlib.analysis.experiment` with every Table I value drawn within +-p % (the controller
keeps Table I, :class:`~cmdlib.analysis.uncertainty.ParameterMismatch`) and seeded measurement
noise.  :func:`monte_carlo` runs the grid of levels, noise scales and seeds through the engine
of :mod:`cmdlib.analysis.campaign` (:func:`~cmdlib.analysis.campaign.run_cases`: one record
per run, cached, parallel) and :class:`MonteCarloStudy` tabulates it per level.  Command:
``python -m cmdlib montecarlo``; chapter: ``notebooks/05_experiment.md``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from cmdlib.cache import snapshot
from cmdlib.closedloop import get_scenario, scenario_settings
from cmdlib.controller import INPUT_LIMIT_TOL
from cmdlib.model import OUTPUT_NAMES, CoulombFriction
from cmdlib.paper import SCENARIO
from cmdlib.report import markdown_table, to_jsonable
from cmdlib.validate import check_count, check_nonneg, check_pos, check_seed

from .campaign import MAX_DURATION, RunRecord, closed_loop, run_cases
from .experiment import ExperimentSettings
from .uncertainty import PROTOTYPE_NOISE_STD, MeasurementNoise, ParameterMismatch

__all__ = ["MonteCarloCase", "monte_carlo_cases", "run_figures", "MonteCarloStudy", "monte_carlo", "SUMMARY_HEADERS",
           "SUMMARY_FORMATS", "FAILED_HEADERS", "BOOK_MONTE_CARLO", "book_study", "rebuild_cache"]


@dataclass(frozen=True)
class MonteCarloCase:
    """One Monte Carlo run: a case of :func:`cmdlib.analysis.campaign.run_case` (frozen, picklable).

    The ``scenario`` (default the y step of Figs 7/12) on the experiment-like plant with its
    Table I values drawn within +-``mismatch_percent`` (:class:`ParameterMismatch`) and
    :data:`PROTOTYPE_NOISE_STD` times ``noise_scale``, both from ``seed`` (independent streams);
    ``friction``, ``delay_samples`` and ``update_period`` (s) as in
    :class:`~cmdlib.analysis.experiment.ExperimentSettings`.  The run lasts ``duration`` s (at most
    :data:`~cmdlib.analysis.campaign.MAX_DURATION`) and falls (and stops) when ``|theta_p|`` reaches
    ``fall_angle`` (rad; twice the 0.3 rad lean limit, past the 0.4 rad the paper expects to recover from).
    """

    scenario: str = "step-y"
    mismatch_percent: float = 0.0
    noise_scale: float = 1.0
    seed: int = 0
    duration: float = 6.0
    friction: CoulombFriction | None = field(default_factory=CoulombFriction)
    delay_samples: int = 1
    update_period: float | None = SCENARIO["experiment_period"]
    fall_angle: float = 0.6
    backend: str = "daqp"

    def __post_init__(self):
        get_scenario(self.scenario)
        for name, check in (("mismatch_percent", check_nonneg), ("noise_scale", check_nonneg), ("seed", check_seed),
                            ("duration", check_pos), ("fall_angle", check_pos)):
            object.__setattr__(self, name, check(name, getattr(self, name)))
        if self.duration > MAX_DURATION:
            raise ValueError(f"duration must be <= MAX_DURATION = {MAX_DURATION:g} s, got {self.duration:g}")
        self.experiment_settings()  # validates the rest

    def experiment_settings(self) -> ExperimentSettings:
        """The :class:`ExperimentSettings` of this run (its mismatch and noise seeded by ``seed``)."""
        return ExperimentSettings(
            mismatch=ParameterMismatch(percent=self.mismatch_percent, seed=self.seed),
            noise=MeasurementNoise(PROTOTYPE_NOISE_STD, seed=self.seed).scaled(self.noise_scale),
            friction=self.friction, delay_samples=self.delay_samples, update_period=self.update_period)

    def simulate(self, *, progress: bool = False):
        """The closed loop of this run (:func:`cmdlib.analysis.campaign.closed_loop`): a SimulationResult."""
        sc, cs = get_scenario(self.scenario), scenario_settings(self.scenario)
        return closed_loop(cs, self.backend, sc.initial_state(), sc.make_reference(cs.Ts), self.duration,
                           experiment=self.experiment_settings(), fall_angle=self.fall_angle, name=self.scenario,
                           progress=progress)


def monte_carlo_cases(levels: Sequence[float], runs: int, *, noise_scales: Sequence[float] = (1.0,),
                      seed: int = 0, **case_fields) -> tuple:
    """The grid of cases (a tuple of :class:`MonteCarloCase`): every mismatch level x noise scale x run.

    Run ``i`` uses seed ``seed + i`` at every level and noise scale (common random numbers: the
    same parameter direction and noise sequence, scaled), so differences between levels are not
    sampling noise.  ``case_fields`` are other :class:`MonteCarloCase` fields.
    """
    runs, seed = check_count("runs", runs, 1), check_seed("seed", seed)
    if not len(levels) or not len(noise_scales):
        raise ValueError(f"levels and noise_scales must be non-empty, got {levels!r}, {noise_scales!r}")
    return tuple(MonteCarloCase(mismatch_percent=lev, noise_scale=ns, seed=seed + i, **case_fields)
                 for lev in levels for ns in noise_scales for i in range(runs))


@lru_cache(maxsize=16)
def _limits(scenario: str):
    return scenario_settings(scenario).limits


def run_figures(record: RunRecord) -> dict:
    """The figures of a Monte Carlo run from its record, as a dict (the JSON's ``runs``).

    ``status`` is "ok", "fell" (``|theta_p|`` reached the fall angle, or the state diverged) or
    "infeasible" (a QP solve failed: the safe action was used); ``max_abs_input`` is the applied
    torque, ``n_clipped`` and ``input_violation`` the steps that needed the safety clip and the
    largest excess before it (N m); ``worst_output_violation`` is the largest soft-limit excess
    relative to its limit; the position errors (m) are NaN after a fall.
    """
    lim = _limits(record.case.scenario)
    feasible = record.n_qp_failures == 0
    return {"status": "fell" if record.fell else "ok" if feasible else "infeasible", "upright": not record.fell,
            "feasible": feasible, "n_failed_solves": record.n_qp_failures, "max_abs_input": record.max_abs_tau,
            "n_clipped": record.n_clipped, "input_violation": record.input_violation,
            "max_abs_theta_p": record.max_abs_theta_p, "output_violation": record.soft_excess,
            "worst_output_violation": max(v / getattr(lim, n) for v, n in zip(record.soft_excess, OUTPUT_NAMES)),
            "rms_position_error": record.rms_position_error, "final_position_error": record.final_position_error}


def _mean(values: list) -> float:
    return float(np.mean(values)) if values else math.nan


@dataclass(frozen=True, eq=False)
class MonteCarloStudy:
    """The records of :func:`monte_carlo` (one :class:`RunRecord` per case, in the order of the
    cases; ``n_computed`` of them computed by this call, the rest read from the cache)."""

    results: tuple
    n_computed: int = 0
    wall_time_s: float = 0.0
    executor: str = "serial"

    def table(self) -> list:
        """One row per (mismatch level, noise scale): the fractions of runs upright and feasible
        (``fraction_ok``), upright, feasible; the worst applied torque, the runs that needed the safety
        clip and the largest excess before it (N m); over the upright runs (a fallen run violates by
        construction) the worst soft-limit violation (relative, and per state), the RMS and final
        position errors (m)."""
        groups = {}
        for r in self.results:
            groups.setdefault((r.case.mismatch_percent, r.case.noise_scale), []).append(run_figures(r))
        rows = []
        for (lev, ns), rs in sorted(groups.items()):
            ok = [r for r in rs if r["upright"]]
            rows.append({
                "mismatch_percent": lev, "noise_scale": ns, "runs": len(rs),
                "fraction_ok": sum(r["upright"] and r["feasible"] for r in rs) / len(rs),
                "fraction_upright": len(ok) / len(rs), "fraction_feasible": sum(r["feasible"] for r in rs) / len(rs),
                "worst_input": max(r["max_abs_input"] for r in rs),
                "runs_clipped": sum(r["n_clipped"] > 0 for r in rs),
                "worst_input_violation": max(r["input_violation"] for r in rs),
                "worst_output_violation": max((r["worst_output_violation"] for r in ok), default=math.nan),
                "worst_violation": {n: max((r["output_violation"][j] for r in ok), default=math.nan)
                                    for j, n in enumerate(OUTPUT_NAMES)},
                "mean_rms_position_error": _mean([r["rms_position_error"] for r in ok]),
                "max_rms_position_error": max((r["rms_position_error"] for r in ok), default=math.nan),
                "mean_final_position_error": _mean([r["final_position_error"] for r in ok]),
            })
        return rows

    def summary_rows(self) -> list:
        """:meth:`table` flattened to the columns of :data:`SUMMARY_HEADERS` (theta_p and v_y violations)."""
        return [{k: r[k] if k in r else r["worst_violation"][k[:-len("_violation")]] for k in SUMMARY_HEADERS}
                for r in self.table()]

    def to_markdown(self) -> str:
        """:meth:`summary_rows` as a Markdown table (:func:`cmdlib.report.markdown_table`)."""
        return markdown_table(self.summary_rows(), SUMMARY_HEADERS, SUMMARY_FORMATS)

    def failed_rows(self) -> list:
        """The runs that did not stay upright and feasible (keys of :data:`FAILED_HEADERS`), with their
        drawn plant factors (:meth:`ParameterMismatch.total_factors` to 2 decimals, as text)."""
        rows = []
        for r in self.results:
            f = run_figures(r)
            if f["status"] == "ok":
                continue
            factors = ParameterMismatch(percent=r.case.mismatch_percent, seed=r.case.seed).total_factors()
            rows.append({"mismatch_percent": r.case.mismatch_percent, "seed": r.case.seed, "status": f["status"],
                         "failed_solves": f["n_failed_solves"], "max_abs_theta_p": f["max_abs_theta_p"],
                         "plant_factors": ", ".join(f"{n} {np.round(np.asarray(v), 2).tolist()}"
                                                    for n, v in factors.items())})
        return rows

    def input_violation(self) -> tuple[float, int]:
        """The largest excess of the controller's input over the torque limit before the safety
        clip (N m) and the number of runs beyond :data:`~cmdlib.controller.INPUT_LIMIT_TOL`."""
        return (max(r.input_violation for r in self.results),
                sum(r.input_violation > INPUT_LIMIT_TOL for r in self.results))

    def to_json(self) -> dict:
        """JSON-able: ``table`` (:meth:`table`), ``runs`` (:func:`run_figures` and the ``case`` of
        every run), ``n_computed``, ``wall_time_s``, ``executor``."""
        runs = [{**run_figures(r), "case": r.case} for r in self.results]
        return to_jsonable({"table": self.table(), "runs": runs, "n_computed": self.n_computed,
                            "wall_time_s": self.wall_time_s, "executor": self.executor})


_COLUMNS = (("mismatch_percent", "mismatch (%)", "g"), ("noise_scale", "noise x", "g"), ("runs", "runs", "d"),
            ("fraction_ok", "upright & feasible", ".2f"), ("fraction_upright", "upright", ".2f"),
            ("fraction_feasible", "feasible", ".2f"), ("worst_input", "worst abs(tau) (N m)", ".4f"),
            ("runs_clipped", "runs clipped", "d"), ("worst_input_violation", "worst excess before clip (N m)", ".3g"),
            ("worst_output_violation", "worst violation / limit", ".3f"),
            ("theta_p_violation", "theta_p viol. (rad)", "+.4f"), ("v_y_violation", "v_y viol. (m/s)", "+.4f"),
            ("mean_rms_position_error", "RMS pos. error (m)", ".4f"),
            ("mean_final_position_error", "final pos. error (m)", ".4f"))
#: Column headers and number formats of :meth:`MonteCarloStudy.to_markdown`, by key of
#: :meth:`MonteCarloStudy.summary_rows`.
SUMMARY_HEADERS = {key: header for key, header, _ in _COLUMNS}
SUMMARY_FORMATS = {key: fmt for key, _, fmt in _COLUMNS}
#: Column headers of :meth:`MonteCarloStudy.failed_rows`.
FAILED_HEADERS = {"mismatch_percent": "mismatch (%)", "seed": "seed", "status": "status",
                  "failed_solves": "failed solves", "max_abs_theta_p": "max abs(theta_p) (rad)",
                  "plant_factors": "plant factors"}


def monte_carlo(levels: Sequence[float] = (0.0, 10.0, 20.0), runs: int = 8, *,
                noise_scales: Sequence[float] = (1.0,), seed: int = 0, executor=None,
                max_workers: int | None = None, progress: bool = True, cache: bool = True,
                refresh: bool = False, cache_root=None, **case_fields) -> MonteCarloStudy:
    """Seeded Monte Carlo over parameter mismatch and noise: the cases of :func:`monte_carlo_cases`
    (``levels``, ``runs``, ``noise_scales``, ``seed``, ``case_fields``) through
    :func:`~cmdlib.analysis.campaign.run_cases` (``executor``, ``max_workers``, ``progress`` as in
    :func:`cmdlib.analysis.sweep.run_sweep`), with ``cache`` every run cached under ``montecarlo`` of
    the cache root (``refresh`` recomputes)."""
    cases = monte_carlo_cases(levels, runs, noise_scales=noise_scales, seed=seed, **case_fields)
    sweep = run_cases(cases, executor=executor, max_workers=max_workers, progress=progress, refresh=refresh,
                      cache_namespace="montecarlo" if cache else None, cache_root=cache_root, desc="monte carlo")
    return MonteCarloStudy(results=tuple(sweep.values), n_computed=sweep.n_computed,
                           wall_time_s=sweep.wall_time_s, executor=sweep.executor)


#: The Monte Carlo configuration shown in the Section V chapter.
BOOK_MONTE_CARLO = {"levels": (0.0, 20.0, 40.0), "runs": 4, "noise_scales": (1.0, 3.0), "duration": 6.0}
#: Version of the snapshot of :func:`book_study`: raise it when :class:`MonteCarloStudy` changes.
BOOK_SNAPSHOT_VERSION = "1"


def book_study(*, refresh: bool = False, progress: bool = False, root=None) -> MonteCarloStudy:
    """The Monte Carlo of the Section V chapter (:data:`BOOK_MONTE_CARLO`) from its committed
    :func:`cmdlib.cache.snapshot` (``data/studies/``, keyed by :data:`BOOK_MONTE_CARLO`; costly from an
    empty cache); ``refresh=True`` (``python -m cmdlib cache rebuild``) recomputes it, and the tests
    replay some of its runs from the current code."""
    return snapshot("montecarlo-book", BOOK_MONTE_CARLO, lambda: monte_carlo(**BOOK_MONTE_CARLO, progress=progress),
                    version=BOOK_SNAPSHOT_VERSION, refresh=refresh, root=root)


def rebuild_cache(*, executor=None, max_workers: int | None = None, progress: bool = True,
                  refresh: bool = True) -> dict:
    """Recompute the cached Monte Carlo of the Section V chapter (``python -m cmdlib cache rebuild``;
    ``refresh=False`` fills in the missing runs only): the number of runs, computed, and the time."""
    t0 = time.perf_counter()
    study = monte_carlo(**BOOK_MONTE_CARLO, executor=executor, max_workers=max_workers, progress=progress,
                        refresh=refresh)
    book_study(refresh=True)  # the snapshot, from the runs just cached
    return {"monte_carlo_runs": len(study.results), "computed": study.n_computed, "time_s": time.perf_counter() - t0}
