"""Section V robustness study: a seeded Monte Carlo over parameter mismatch and noise.

:func:`run_monte_carlo_case` is the pure, top-level per-run function of a frozen
:class:`MonteCarloCase` (the experiment-like plant of :mod:`cmdlib.analysis.experiment`);
:func:`monte_carlo` maps it with :func:`cmdlib.analysis.sweep.run_sweep` over any
``concurrent.futures`` executor (cached on disk, progress bar) and :class:`MonteCarloStudy`
tabulates the fraction of runs that stay upright and feasible, the worst input, the worst
output violation and the tracking error per mismatch level. One command reruns it:
``python -m cmdlib montecarlo [--runs N] [--levels ...]``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from cmdlib import closedloop, validate
from cmdlib.cache import code_version
from cmdlib.closedloop import get_scenario, scenario_settings
from cmdlib.model import OUTPUT_NAMES, OUTPUT_STATE_INDICES, CoulombFriction
from cmdlib.paper import SCENARIO
from cmdlib.report import markdown_table, to_jsonable
from cmdlib.validate import check_count, check_nonneg, check_pos, check_seed

from . import experiment, uncertainty
from .experiment import ExperimentSettings, RobotFell, run_experiment
from .sweep import run_sweep
from .uncertainty import PROTOTYPE_NOISE_STD, MeasurementNoise, ParameterMismatch

#: (name, state index) of the constrained outputs of (3), in the controller's order.
_OUTPUTS = tuple(zip(OUTPUT_NAMES, OUTPUT_STATE_INDICES))

__all__ = [
    "MonteCarloCase",
    "MonteCarloRunResult",
    "run_monte_carlo_case",
    "monte_carlo_cases",
    "MonteCarloStudy",
    "monte_carlo",
    "SUMMARY_HEADERS",
    "SUMMARY_FORMATS",
    "FAILED_HEADERS",
    "BOOK_MONTE_CARLO",
    "rebuild_cache",
]


@dataclass(frozen=True)
class MonteCarloCase:
    """Settings of one Monte Carlo run (a pure function's argument: frozen and picklable).

    Parameters
    ----------
    scenario : str
        Scenario name (default "step-y", Figs 7/12).
    mismatch_percent : float
        Half-width of the uniform parameter draw (:class:`ParameterMismatch`), percent.
    noise_scale : float
        Multiplier of :data:`PROTOTYPE_NOISE_STD`.
    seed : int
        Seed of both the parameter draw and the noise (independent streams).
    duration : float
        Run length, s.
    friction : CoulombFriction or None
        Plant friction (default: the :class:`cmdlib.model.CoulombFriction` defaults).
    delay_samples : int
        Computation delay in loop samples.
    update_period : float or None
        Loop period, s (default the prototype's 10 ms of Section V).
    fall_angle : float
        The run "falls" if ``|theta_p|`` ever exceeds this, rad (default 0.6, twice the
        0.3 rad lean limit, well past the 0.4 rad the paper expects to recover from).
    backend : str
        QP backend.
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
        object.__setattr__(self, "mismatch_percent", check_nonneg("mismatch_percent", self.mismatch_percent))
        object.__setattr__(self, "noise_scale", check_nonneg("noise_scale", self.noise_scale))
        object.__setattr__(self, "seed", check_seed("seed", self.seed))
        object.__setattr__(self, "duration", check_pos("duration", self.duration))
        object.__setattr__(self, "fall_angle", check_pos("fall_angle", self.fall_angle))
        self.experiment_settings()  # validates the rest

    def experiment_settings(self) -> ExperimentSettings:
        """The :class:`ExperimentSettings` of this run.

        Returns
        -------
        ExperimentSettings
        """
        return ExperimentSettings(
            mismatch=ParameterMismatch(percent=self.mismatch_percent, seed=self.seed),
            noise=MeasurementNoise(PROTOTYPE_NOISE_STD, seed=self.seed).scaled(self.noise_scale),
            friction=self.friction,
            delay_samples=self.delay_samples,
            update_period=self.update_period,
        )


@dataclass(frozen=True)
class MonteCarloRunResult:
    """Measured figures of one Monte Carlo run (no wall-clock times, so runs compare exactly).

    Attributes
    ----------
    case : MonteCarloCase
    status : str
        "ok", "fell" (``|theta_p|`` passed ``fall_angle``), "infeasible" (a QP solve failed and
        the safe action was used) or "diverged: <message>" (the integration failed).
    upright : bool
        ``max |theta_p| <= fall_angle`` and the run completed.
    feasible : bool
        Every QP solve succeeded.
    n_failed_solves : int
    max_abs_input : float
        ``max |tau|``, N m.
    max_abs_theta_p : float
        rad.
    output_violation : tuple of 4 float
        ``max |x_i| - limit_i`` for (theta_p, v_x, v_y, phi_dot), positive = violated.
    worst_output_violation : float
        Largest of ``output_violation`` relative to its limit (dimensionless).
    rms_position_error : float
        RMS over the run of ``|(x, y) - (r_x, r_y)|``, m.
    final_position_error : float
        Mean of ``|(x, y) - (r_x, r_y)|`` over the last 0.5 s, m (the steady-state error).
    """

    case: MonteCarloCase
    status: str
    upright: bool
    feasible: bool
    n_failed_solves: int
    max_abs_input: float
    max_abs_theta_p: float
    output_violation: tuple
    worst_output_violation: float
    rms_position_error: float
    final_position_error: float

    @property
    def success(self) -> bool:
        """Stayed upright and feasible."""
        return self.upright and self.feasible


def run_monte_carlo_case(case: MonteCarloCase) -> MonteCarloRunResult:
    """Run one Monte Carlo case (pure: the result depends on ``case`` only).

    The run stops early when ``|theta_p|`` passes ``case.fall_angle`` (status "fell"; its
    figures cover the run up to the fall). The controller's per-step warnings about failed
    solves are silenced during the run (they are counted in ``n_failed_solves``).

    Parameters
    ----------
    case : MonteCarloCase

    Returns
    -------
    MonteCarloRunResult
        A failed integration is a result with status "diverged: ...", not an exception.
    """
    limits = scenario_settings(case.scenario).limits
    log = logging.getLogger("cmdlib.controller")
    level = log.level
    log.setLevel(logging.ERROR)
    out = []
    try:
        res = run_experiment(case.scenario, case.experiment_settings(), backend=case.backend,
                             duration=case.duration, fall_angle=case.fall_angle, controller_out=out)
        x, u, ref, success, status = res.x, res.u, res.ref, res.success, None
    except RobotFell:
        h = out[0].history()
        x, u, ref, success, status = h["x"], h["u"], None, h["success"], "fell"
    except RuntimeError as exc:
        nan4 = (math.nan,) * 4
        return MonteCarloRunResult(case, f"diverged: {exc}", False, False, -1, math.nan, math.nan, nan4,
                                   math.nan, math.nan, math.nan)
    finally:
        log.setLevel(level)
    lim = {n: getattr(limits, n) for n in OUTPUT_NAMES}
    viol = tuple(float(np.max(np.abs(x[:, i])) - lim[n]) for n, i in _OUTPUTS)
    rel = max(v / lim[n] for v, (n, _) in zip(viol, _OUTPUTS))
    n_failed = int(np.sum(~np.asarray(success, dtype=bool)))
    th = float(np.max(np.abs(x[:, 3])))
    if ref is None:
        rms = final = math.nan
    else:
        e = np.hypot(x[:, 0] - ref[:, 0], x[:, 1] - ref[:, 1])
        tail = res.t >= res.t[-1] - 0.5 - 1e-12
        rms, final = float(np.sqrt(np.mean(e**2))), float(np.mean(e[tail]))
    if status is None:
        status = "ok" if n_failed == 0 else "infeasible"
    return MonteCarloRunResult(
        case=case, status=status, upright=status != "fell", feasible=n_failed == 0, n_failed_solves=n_failed,
        max_abs_input=float(np.max(np.abs(u))), max_abs_theta_p=th, output_violation=viol,
        worst_output_violation=float(rel), rms_position_error=rms, final_position_error=final,
    )


def monte_carlo_cases(levels: Sequence[float], runs: int, *, noise_scales: Sequence[float] = (1.0,),
                      seed: int = 0, **case_fields) -> tuple:
    """The grid of cases: every mismatch level x noise scale x run.

    Run ``i`` uses seed ``seed + i`` at every level and noise scale (common random numbers:
    the same parameter direction and noise sequence, scaled), so differences between levels
    are not sampling noise.

    Parameters
    ----------
    levels : sequence of float
        Mismatch half-widths, percent.
    runs : int
        Runs per (level, noise scale), >= 1.
    noise_scales : sequence of float
        Multipliers of :data:`PROTOTYPE_NOISE_STD`.
    seed : int
        First seed.
    **case_fields
        Other :class:`MonteCarloCase` fields (scenario, duration, friction, ...).

    Returns
    -------
    tuple of MonteCarloCase
        Ordered by level, then noise scale, then run.
    """
    runs = check_count("runs", runs, 1)
    seed = check_seed("seed", seed)
    if not len(levels) or not len(noise_scales):
        raise ValueError(f"levels and noise_scales must be non-empty, got {levels!r}, {noise_scales!r}")
    return tuple(
        MonteCarloCase(mismatch_percent=lev, noise_scale=ns, seed=seed + i, **case_fields)
        for lev in levels for ns in noise_scales for i in range(runs)
    )


@dataclass(frozen=True, eq=False)
class MonteCarloStudy:
    """Results of :func:`monte_carlo`, with the per-level table.

    Attributes
    ----------
    results : tuple of MonteCarloRunResult
        In the order of the cases.
    n_computed : int
        Runs computed by this call (the rest came from the cache).
    wall_time_s : float
    executor : str
    """

    results: tuple
    n_computed: int = 0
    wall_time_s: float = 0.0
    executor: str = "serial"

    def table(self) -> list:
        """One row per (mismatch level, noise scale).

        Returns
        -------
        list of dict
            Keys ``mismatch_percent, noise_scale, runs, fraction_ok, fraction_upright,
            fraction_feasible, worst_input`` (N m, over every run that did not diverge),
            ``worst_output_violation`` (relative to the limit, max over the upright runs and the
            states; a fallen run violates by construction), ``worst_violation`` (dict per state,
            max over the upright runs, in the state's unit), ``mean_rms_position_error,
            max_rms_position_error,
            mean_final_position_error`` (m; over the runs that stayed upright; the final error
            is the mean over the last 0.5 s).
        """
        groups = {}
        for r in self.results:
            groups.setdefault((r.case.mismatch_percent, r.case.noise_scale), []).append(r)
        rows = []
        for (lev, ns), rs in sorted(groups.items()):
            ok = [r for r in rs if r.upright]
            fin = [r for r in rs if not r.status.startswith("diverged")]
            rows.append({
                "mismatch_percent": lev,
                "noise_scale": ns,
                "runs": len(rs),
                "fraction_ok": sum(r.success for r in rs) / len(rs),
                "fraction_upright": len(ok) / len(rs),
                "fraction_feasible": sum(r.feasible for r in rs) / len(rs),
                "worst_input": max((r.max_abs_input for r in fin), default=math.nan),
                "worst_output_violation": max((r.worst_output_violation for r in ok), default=math.nan),
                "worst_violation": {n: max((r.output_violation[j] for r in ok), default=math.nan)
                                    for j, (n, _) in enumerate(_OUTPUTS)},
                "mean_rms_position_error": float(np.mean([r.rms_position_error for r in ok])) if ok else math.nan,
                "max_rms_position_error": max((r.rms_position_error for r in ok), default=math.nan),
                "mean_final_position_error": float(np.mean([r.final_position_error for r in ok])) if ok else math.nan,
            })
        return rows

    def summary_rows(self) -> list:
        """:meth:`table` flattened to the columns of the printed table (:data:`SUMMARY_HEADERS`).

        Returns
        -------
        list of dict
            Per (mismatch level, noise scale): the keys of :data:`SUMMARY_HEADERS`, the
            worst theta_p and v_y violations taken out of ``worst_violation``.
        """
        return [{"mismatch_percent": r["mismatch_percent"], "noise_scale": r["noise_scale"], "runs": r["runs"],
                 "fraction_ok": r["fraction_ok"], "fraction_upright": r["fraction_upright"],
                 "fraction_feasible": r["fraction_feasible"], "worst_input": r["worst_input"],
                 "worst_output_violation": r["worst_output_violation"],
                 "theta_p_violation": r["worst_violation"]["theta_p"], "v_y_violation": r["worst_violation"]["v_y"],
                 "mean_rms_position_error": r["mean_rms_position_error"],
                 "mean_final_position_error": r["mean_final_position_error"]} for r in self.table()]

    def to_markdown(self) -> str:
        """:meth:`summary_rows` as a Markdown table (:func:`cmdlib.report.markdown_table`).

        Returns
        -------
        str
        """
        return markdown_table(self.summary_rows(), SUMMARY_HEADERS, SUMMARY_FORMATS)

    def failed_rows(self) -> list:
        """The runs that did not stay upright and feasible, with their drawn plant factors.

        Returns
        -------
        list of dict
            Keys ``mismatch_percent``, ``seed``, ``status``, ``failed_solves``,
            ``max_abs_theta_p`` (rad) and ``plant_factors`` (the factors of
            :meth:`ParameterMismatch.total_factors`, rounded to 2 decimals, as text).
        """
        rows = []
        for r in self.results:
            if r.success:
                continue
            factors = ParameterMismatch(percent=r.case.mismatch_percent, seed=r.case.seed).total_factors()
            rows.append({"mismatch_percent": r.case.mismatch_percent, "seed": r.case.seed, "status": r.status,
                         "failed_solves": r.n_failed_solves, "max_abs_theta_p": r.max_abs_theta_p,
                         "plant_factors": ", ".join(f"{n} {np.round(np.asarray(v), 2).tolist()}"
                                                    for n, v in factors.items())})
        return rows

    def to_json(self) -> dict:
        """JSON-able summary: the table and every run's figures.

        Returns
        -------
        dict
            ``table`` (:meth:`table`), ``runs`` (every :class:`MonteCarloRunResult` with its
            ``case``), ``n_computed``, ``wall_time_s``, ``executor``.
        """
        runs = []
        for r in self.results:
            d = {f.name: getattr(r, f.name) for f in dataclasses.fields(r) if f.name != "case"}
            d["case"] = r.case
            runs.append(d)
        return to_jsonable({"table": self.table(), "runs": runs, "n_computed": self.n_computed,
                            "wall_time_s": self.wall_time_s, "executor": self.executor})


#: Column headers of :meth:`MonteCarloStudy.to_markdown`, by key of :meth:`MonteCarloStudy.summary_rows`.
SUMMARY_HEADERS = {
    "mismatch_percent": "mismatch (%)", "noise_scale": "noise x", "runs": "runs",
    "fraction_ok": "upright & feasible", "fraction_upright": "upright", "fraction_feasible": "feasible",
    "worst_input": "worst abs(tau) (N m)", "worst_output_violation": "worst violation / limit",
    "theta_p_violation": "theta_p viol. (rad)", "v_y_violation": "v_y viol. (m/s)",
    "mean_rms_position_error": "RMS pos. error (m)", "mean_final_position_error": "final pos. error (m)",
}
#: Number formats of :meth:`MonteCarloStudy.to_markdown`.
SUMMARY_FORMATS = {
    "mismatch_percent": "g", "noise_scale": "g", "runs": "d", "fraction_ok": ".2f", "fraction_upright": ".2f",
    "fraction_feasible": ".2f", "worst_input": ".4f", "worst_output_violation": ".3f", "theta_p_violation": "+.4f",
    "v_y_violation": "+.4f", "mean_rms_position_error": ".4f", "mean_final_position_error": ".4f",
}
#: Column headers of :meth:`MonteCarloStudy.failed_rows`.
FAILED_HEADERS = {"mismatch_percent": "mismatch (%)", "seed": "seed", "status": "status",
                  "failed_solves": "failed solves", "max_abs_theta_p": "max abs(theta_p) (rad)",
                  "plant_factors": "plant factors"}
def _cache_version() -> str:
    """:func:`cmdlib.cache.code_version` of this module and of every module a run depends on."""
    return code_version(sys.modules[__name__], closedloop, validate, uncertainty, experiment)


def monte_carlo(levels: Sequence[float] = (0.0, 10.0, 20.0), runs: int = 8, *,
                noise_scales: Sequence[float] = (1.0,), seed: int = 0, executor=None,
                max_workers: int | None = None, progress: bool = True, cache: bool = True,
                refresh: bool = False, cache_root=None, **case_fields) -> MonteCarloStudy:
    """Seeded Monte Carlo over parameter mismatch and noise (cached, parallel).

    Parameters
    ----------
    levels : sequence of float
        Mismatch half-widths, percent.
    runs : int
        Runs per level and noise scale.
    noise_scales : sequence of float
        Multipliers of :data:`PROTOTYPE_NOISE_STD`.
    seed : int
        First seed (see :func:`monte_carlo_cases`).
    executor : concurrent.futures.Executor, optional
        Where the runs are computed: an executor of
        :func:`cmdlib.analysis.executors.make_executor` (this process, a local process pool, a
        local Dask cluster or a Dask scheduler at an address), any ``concurrent.futures``
        executor or a ``distributed.Client``. Default: see :func:`cmdlib.analysis.sweep.run_sweep`
        (``$CMDLIB_SCHEDULER`` when set, else a local process pool).
    max_workers : int, optional
        Workers of the default pool (1: serial).
    progress : bool
        tqdm progress bar.
    cache : bool
        Cache every run under ``data/cache/montecarlo`` (keyed by its case and the source of
        the modules involved).
    refresh : bool
        Recompute cached runs.
    cache_root : path-like, optional
        Cache root (default :func:`cmdlib.cache.cache_root`).
    **case_fields
        Other :class:`MonteCarloCase` fields (scenario, duration, friction, ...).

    Returns
    -------
    MonteCarloStudy
    """
    cases = monte_carlo_cases(levels, runs, noise_scales=noise_scales, seed=seed, **case_fields)
    sweep = run_sweep(run_monte_carlo_case, cases, executor=executor, max_workers=max_workers, progress=progress,
                      cache_namespace="montecarlo" if cache else None,
                      version=_cache_version() if cache else None, refresh=refresh, cache_root=cache_root,
                      desc="monte carlo")
    return MonteCarloStudy(results=tuple(sweep.values), n_computed=sweep.n_computed,
                           wall_time_s=sweep.wall_time_s, executor=sweep.executor)


#: The Monte Carlo configuration shown in the Section V chapter (kept small for the book build).
BOOK_MONTE_CARLO = {"levels": (0.0, 20.0, 40.0), "runs": 4, "noise_scales": (1.0, 3.0), "duration": 6.0}


def rebuild_cache(*, executor=None, max_workers: int | None = None, progress: bool = True,
                  refresh: bool = True) -> dict:
    """Recompute the cached Monte Carlo of the Section V chapter (``python -m cmdlib cache rebuild``).

    Parameters
    ----------
    executor : concurrent.futures.Executor, optional
        Where the runs are computed (see :func:`monte_carlo`).
    max_workers : int, optional
        Worker processes of the default pool (default: all cores). Ignored with ``executor``.
    progress : bool
        Show a progress bar.
    refresh : bool
        Overwrite existing results (True) or only fill in missing ones (False).

    Returns
    -------
    dict
        Number of runs and the wall-clock time.
    """
    t0 = time.perf_counter()
    study = monte_carlo(**BOOK_MONTE_CARLO, executor=executor, max_workers=max_workers, progress=progress,
                        refresh=refresh)
    return {"monte_carlo_runs": len(study.results), "computed": study.n_computed,
            "time_s": time.perf_counter() - t0}

