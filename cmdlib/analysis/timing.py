r"""Timing a control step (Section IV, the :math:`t_{exec}` of Figs 7 and 10): the one engine.

:func:`replay` times the whole step (:math:`b = t - F_x x - F_r \underline r`, QP (36), control
law (32)) of a fresh controller of a backend of :data:`STEP_BACKENDS` on recorded states and
previews, ``repeats`` times from a reset with the garbage collector paused; a step's time is its
minimum over the repeats.  The bench, the simulation chapter, the scoreboard and the certificate
all time through it (record fields: ``data/benchmarks/README.md``).
"""

from __future__ import annotations

import dataclasses
import gc
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from cmdlib.closedloop import get_scenario, run_scenario, scenario_names, scenario_settings, tracking_error
from cmdlib.controller import DualModeMPC, design_controller
from cmdlib.controller.blocking import BlockedDesign, BlockedMPC
from cmdlib.export.compiled import compiled_controller
from cmdlib.paper import TIMING
from cmdlib.qp import BACKENDS
from cmdlib.report import to_jsonable

from .start_tables import campaign_start_table

__all__ = ["DEFAULT_BACKEND", "BASELINE_BACKEND", "PAPER_SCENARIOS", "FULL_N_C", "RECORD_KEYS", "START_TABLE_BACKENDS",
           "STEP_BACKENDS", "FORMATS", "INPUT_AGREEMENT", "BenchConfig", "quick_config", "full_config",
           "BackendTiming", "BenchCase", "replay", "scenario_previews", "subset_steps", "time_case", "time_runs",
           "case_records", "pooled_records", "iteration_cost", "first_step_comparison", "record_rows",
           "iteration_cost_rows", "trace_rows", "tracking_rows"]

#: The controller's default QP backend (``DualModeMPC``'s default).
DEFAULT_BACKEND = "daqp"
#: The baseline every ratio refers to.
BASELINE_BACKEND = "cvxpy-clarabel"
#: The paper's closed-loop scenarios (Figs 7, 8, 9, 10-11) by their :mod:`cmdlib.closedloop` names.
PAPER_SCENARIOS = ("step-y", "step-x", "disturbance-vy", "figure8")
#: Backends that take a working-set hint (:attr:`BenchConfig.start_table`).
START_TABLE_BACKENDS = ("daqp", "daqp-cold")
#: Horizons of the full benchmark.
FULL_N_C = (5, 10, 15, 20, 28, 40)
#: Keys every record has (outside checks read them).
RECORD_KEYS = ("scenario", "nc", "backend", "median_ms", "p99_ms", "max_ms")
#: Largest torque difference between the replays of :func:`first_step_comparison`, N m.
INPUT_AGREEMENT = 1e-9


def _python_controller(design, backend: str, *, skip_qp_in_mas: bool, start_table) -> DualModeMPC:
    """A :class:`DualModeMPC` of a :mod:`cmdlib.qp` backend (a :class:`BlockedMPC` for a move-blocked
    design, which takes neither option), its solver called once (untimed: cvxpy compiles)."""
    if isinstance(design, BlockedDesign):
        mpc = BlockedMPC(design, backend=backend)
    else:
        mpc = DualModeMPC(design, backend=backend, skip_qp_in_mas=skip_qp_in_mas,
                          start_table=start_table if backend in START_TABLE_BACKENDS else None)
    mpc.solver.solve(np.asarray(mpc.design.t))
    return mpc


def _c_controller(design, backend: str, *, skip_qp_in_mas: bool, start_table):
    """The exported C step (:func:`cmdlib.export.compiled_controller`, built once): ``"c"`` in double,
    ``"c-single"`` in single precision; it replays a trace with its own driver (``replay_steps``)."""
    if not skip_qp_in_mas:
        raise ValueError(f"backend {backend!r}: the exported C step always skips the QP in the MAS")
    return compiled_controller(design, precision="single" if backend == "c-single" else "double",
                               start_table=start_table)


#: Backend name -> ``factory(design, name, *, skip_qp_in_mas, start_table)`` of a controller ready to
#: time: ``reset()`` and ``step(x, r_preview)`` returning a :class:`~cmdlib.controller.StepResult`
#: (``step_time_s`` is the time it reports for its own step), or ``replay_steps`` if it times a
#: whole trace in its own loop (the C replay driver).  A new backend is one more entry.
STEP_BACKENDS: dict[str, Callable[..., Any]] = {**{name: _python_controller for name in BACKENDS},
                                                "c": _c_controller, "c-single": _c_controller}


def _ints(name: str, value: Any, minimum: int) -> tuple[int, ...]:
    items = tuple(np.ravel(np.asarray(value, dtype=object)).tolist())
    if not items or any(isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < minimum for v in items):
        raise ValueError(f"{name} must be integer(s) >= {minimum}, got {value!r}")
    return tuple(int(v) for v in items)


def _names(name: str, value: Any, valid: Sequence[str], allow_empty: bool = False) -> tuple[str, ...]:
    items = (value,) if isinstance(value, str) else tuple(str(v) for v in value)
    bad = [v for v in items if v not in valid]
    if bad or (not items and not allow_empty) or len(set(items)) != len(items):
        raise ValueError(f"{name} must be distinct names of {', '.join(valid)}; got {items!r}")
    return items


@dataclass(frozen=True)
class BenchConfig:
    """Settings of one benchmark run (variants with :func:`dataclasses.replace`; bad values: ``ValueError``)."""

    name: str = "full"                 # label recorded in the report
    scenarios: tuple = PAPER_SCENARIOS
    n_c: tuple = FULL_N_C              # horizons, n_r = n_c (cmdlib.closedloop.scenario_settings)
    backends: tuple = ("daqp", "daqp-cold", "clarabel", "cvxpy-clarabel")     # keys of STEP_BACKENDS
    every_step_backends: tuple = ("daqp", "daqp-cold")    # timed at every step; the others on subset_steps
    repeats: int = 5                   # replays of the every-step backends
    subset_repeats: int = 2            # replays of the subset
    stride: int = 5                    # the subset: every stride-th QP step ...
    n_peak_steps: int = 5              # ... and the n_peak_steps slowest DAQP steps
    max_steps: int | None = None       # time only the first max_steps steps of each closed loop (tests)
    plant: str = "nonlinear"           # plant of the closed loop whose states are replayed
    one_off: bool = True               # also time the one-off costs (benchmark.time_one_off) ...
    model_cold: bool = True            # ... with the cold model derivation,
    design_n_c: tuple | None = None    # the designs from scratch at these n_c (None: n_c),
    feasibility: bool = True           # the feasibility sections,
    feasibility_n_c: tuple | None = None   # at these n_c (None: cmdlib.paper.FIGURE_N_C)
    skip_qp_in_mas: bool = True        # the controller's option: no QP while the state is in the MAS
    start_table: bool = False          # DAQP starts from start_tables.campaign_start_table

    def __post_init__(self):
        setv = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name must be a non-empty string, got {self.name!r}")
        setv("scenarios", _names("scenarios", self.scenarios, scenario_names()))
        setv("n_c", _ints("n_c", self.n_c, 1))
        setv("backends", _names("backends", self.backends, list(STEP_BACKENDS)))
        setv("every_step_backends", _names("every_step_backends", self.every_step_backends, list(STEP_BACKENDS),
                                           allow_empty=True))
        for key, low in (("repeats", 1), ("subset_repeats", 1), ("stride", 1), ("n_peak_steps", 0)):
            setv(key, _ints(key, getattr(self, key), low)[0])
        if self.max_steps is not None:
            setv("max_steps", _ints("max_steps", self.max_steps, 1)[0])
        if self.plant not in ("nonlinear", "linear"):
            raise ValueError(f"plant must be 'nonlinear' or 'linear', got {self.plant!r}")
        for key in ("one_off", "model_cold", "feasibility", "skip_qp_in_mas", "start_table"):
            if not isinstance(getattr(self, key), (bool, np.bool_)):
                raise ValueError(f"{key} must be a bool, got {getattr(self, key)!r}")
            setv(key, bool(getattr(self, key)))
        for key in ("design_n_c", "feasibility_n_c"):
            if getattr(self, key) is not None:
                setv(key, _ints(key, getattr(self, key), 1))

    def to_dict(self) -> dict:
        """The settings as a JSON-able dict."""
        return {f.name: to_jsonable(getattr(self, f.name)) for f in dataclasses.fields(self)}


def full_config() -> BenchConfig:
    """The full benchmark: the four paper scenarios, n_c in :data:`FULL_N_C`, all backends."""
    return BenchConfig()


def quick_config() -> BenchConfig:
    """``--quick``: y step and figure-of-8 at n_c = 10 and 28, the sections of Figs 5-6 at n_c = 8 only."""
    return BenchConfig(name="quick", scenarios=("step-y", "figure8"), n_c=(10, 28), repeats=3,
                       subset_repeats=1, stride=10, feasibility_n_c=(8,))


@dataclass(frozen=True, eq=False)
class BackendTiming:
    """Step times of one backend replayed on recorded states (:func:`replay`); times in s."""

    backend: str
    steps: np.ndarray          # (n,) indices of the recorded states timed
    step_time: np.ndarray      # (repeats, n) whole control step
    solve_time: np.ndarray     # (repeats, n) QP solve alone
    iterations: np.ndarray     # (n,) solver iterations (first repeat)
    success: np.ndarray        # (n,) the solve succeeded in every repeat
    u: np.ndarray              # (n, 4) inputs of the first repeat
    every_step: bool           # all the recorded steps were timed
    qp_solved: np.ndarray      # (n,) a QP was solved (not skipped in the MAS)

    @property
    def per_step(self) -> np.ndarray:
        """(n,) ndarray: time of each step, the minimum over the repeats, s."""
        return self.step_time.min(axis=0)

    @property
    def per_step_solve(self) -> np.ndarray:
        """(n,) ndarray: QP solve time of each step, the minimum over the repeats, s."""
        return self.solve_time.min(axis=0)


def replay(design, X: np.ndarray, previews: Sequence[np.ndarray], *, backend: str = DEFAULT_BACKEND,
           steps: np.ndarray | None = None, repeats: int = 5, run_length: int | None = None,
           skip_qp_in_mas: bool = True, start_table=None) -> BackendTiming:
    """Time the control step of a fresh ``backend`` controller on recorded states (module docstring).

    ``design`` a ControllerDesign or BlockedDesign; ``X`` (N, 8) and ``previews`` (N of (n_r + 1, 3))
    the recorded states and preview windows; ``backend`` a key of :data:`STEP_BACKENDS`; ``steps``
    (n,) the steps to time, in order (default all N: ``every_step``); ``repeats`` replays, each from a
    reset controller (a step's time is its minimum over them); ``run_length``: reset also before every
    ``run_length``-th timed step (e.g. 2: the certificate's cold/warm pairs; default one run);
    ``skip_qp_in_mas`` and ``start_table`` go to the controller.  ``ValueError`` for an unknown
    backend, ``repeats`` < 1 or ``X`` and ``previews`` of different lengths.
    """
    if backend not in STEP_BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(STEP_BACKENDS)}, got {backend!r}")
    repeats = _ints("repeats", repeats, 1)[0]
    if len(X) != len(previews):
        raise ValueError(f"X and previews must have the same length, got {len(X)} and {len(previews)}")
    every = steps is None
    steps = np.arange(len(previews)) if every else np.asarray(steps, dtype=int)
    n = steps.size
    mpc = STEP_BACKENDS[backend](design, backend, skip_qp_in_mas=skip_qp_in_mas, start_table=start_table)
    if hasattr(mpc, "replay_steps"):           # times the trace in its own loop: the C driver, no Python inside
        out = mpc.replay_steps(np.asarray(X)[steps], [previews[k] for k in steps], repeats=repeats,
                               run_length=run_length)
        return BackendTiming(backend=backend, steps=steps, every_step=every, **out)
    step_t, solve_t = np.empty((repeats, n)), np.empty((repeats, n))
    iters, ok, solved, U = np.zeros(n, dtype=int), np.ones(n, dtype=bool), np.ones(n, dtype=bool), [None] * n
    enabled = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        for r in range(repeats):
            for i, k in enumerate(steps):
                if i == 0 or (run_length and i % run_length == 0):
                    mpc.reset()
                res = mpc.step(X[k], previews[k])
                step_t[r, i], solve_t[r, i] = res.step_time_s, res.solve_time_s
                ok[i] &= bool(res.success)
                if r == 0:
                    iters[i], U[i], solved[i] = res.iterations, res.u, not (skip_qp_in_mas and res.in_mas)
    finally:
        if enabled:
            gc.enable()
    return BackendTiming(backend=backend, steps=steps, step_time=step_t, solve_time=solve_t, iterations=iters,
                         success=ok, u=np.array(U, dtype=float).reshape(n, -1), every_step=every, qp_solved=solved)


@dataclass(frozen=True, eq=False)
class BenchCase:
    """One scenario at one horizon: the DAQP closed loop and every backend's replay of it."""

    scenario: str
    n_c: int
    closed_loop: Any           # SimulationResult run with "daqp", whose states were replayed
    timings: dict              # backend -> BackendTiming
    n_w: int                   # QP decision variables
    m: int                     # QP constraint rows


def scenario_previews(name: str, design, N: int) -> list[np.ndarray]:
    """The preview windows the closed loop of ``name`` gave the controller at steps 0..N-1."""
    ref = get_scenario(name).make_reference(design.settings.Ts)
    return [ref.preview(k, design.n_r) for k in range(N)]


def subset_steps(closed_loop, previews: Sequence[np.ndarray], daqp_times: np.ndarray, *, stride: int,
                 n_peak: int, n_steps: int, candidates: np.ndarray | None = None) -> np.ndarray:
    """Steps timed for the slow backends, sorted: every ``stride``-th of ``candidates`` (default all),
    the ``n_peak`` largest of ``daqp_times``, the first change of the ``previews`` and the step
    before the first change of ``closed_loop.ref`` (the reference step instant)."""
    pool = np.arange(n_steps) if candidates is None or len(candidates) == 0 else np.asarray(candidates, dtype=int)
    steps = {int(k) for k in pool[::stride]}
    if n_peak and daqp_times.size:
        steps.update(int(k) for k in np.argsort(daqp_times)[::-1][:n_peak])
    steps.update(next(([k] for k in range(1, n_steps) if not np.array_equal(previews[k], previews[k - 1])), []))
    ref = np.asarray(closed_loop.ref)
    steps.update(next(([k] for k in range(min(n_steps, ref.shape[0] - 1)) if not np.array_equal(ref[k + 1], ref[k])),
                      []))
    return np.array(sorted(s for s in steps if s < n_steps), dtype=int)


def time_case(scenario: str, design, config: BenchConfig, log: Callable[[str], None] | None = None) -> BenchCase:
    """Run the DAQP closed loop of ``scenario`` (``design`` from its settings) and :func:`replay` every backend
    of ``config`` on it; ``log`` receives progress lines."""
    n_c = design.settings.n_c
    closed = run_scenario(scenario, n_c=n_c, design=design, backend=DEFAULT_BACKEND, plant=config.plant)
    N = closed.n_samples if config.max_steps is None else min(closed.n_samples, config.max_steps)
    X, previews = np.asarray(closed.x)[:N], scenario_previews(scenario, design, N)
    table = campaign_start_table(n_c) if config.start_table else None
    order = [b for b in config.backends if b in config.every_step_backends]
    order += [b for b in config.backends if b not in order]
    if DEFAULT_BACKEND not in order:
        order.insert(0, DEFAULT_BACKEND)       # the subset needs DAQP's per-step times
    timings: dict[str, BackendTiming] = {}
    subset = None
    for backend in order:
        every = backend in config.every_step_backends
        if not every and subset is None:
            daqp = timings[DEFAULT_BACKEND] if DEFAULT_BACKEND in config.every_step_backends else None
            subset = subset_steps(closed, previews, np.asarray(closed.step_time[:N]) if daqp is None else daqp.per_step,
                                  stride=config.stride, n_peak=config.n_peak_steps, n_steps=N,
                                  candidates=None if daqp is None else daqp.steps[daqp.qp_solved])
        tic = time.perf_counter()
        timings[backend] = tm = replay(design, X, previews, backend=backend, steps=None if every else subset,
                                       repeats=config.repeats if every else config.subset_repeats,
                                       skip_qp_in_mas=config.skip_qp_in_mas, start_table=table)
        if log:
            log(f"  {scenario} n_c={n_c} {backend}: {tm.steps.size} steps x {tm.step_time.shape[0]} "
                f"in {time.perf_counter() - tic:.1f} s")
    if DEFAULT_BACKEND not in config.backends:
        timings.pop(DEFAULT_BACKEND)
    return BenchCase(scenario=scenario, n_c=n_c, closed_loop=closed, timings=timings, n_w=int(design.n_w),
                     m=int(design.t.shape[0]))


def time_runs(runs: Mapping[str, tuple[str, int]], *, repeats: int = 5, plant: str = "nonlinear",
              progress: bool = False, desc: str = "runs") -> dict[str, Any]:
    """Named closed loops (SimulationResult), their ``step_time`` and ``solve_time`` the per-step minimum of
    ``repeats`` replays; ``runs`` maps a name to (scenario, ``n_c = n_r``), each designed from its
    scenario's settings; ``progress`` shows a bar labelled ``desc``."""
    config = BenchConfig(name=desc, backends=(DEFAULT_BACKEND,), every_step_backends=(DEFAULT_BACKEND,),
                         repeats=repeats, plant=plant, one_off=False)
    items = runs.items()
    if progress:
        from tqdm import tqdm
        items = tqdm(items, desc=desc, total=len(runs))
    out = {}
    for name, (scenario, n_c) in items:
        case = time_case(scenario, design_controller(scenario_settings(scenario, n_c=n_c)), config)
        tm = case.timings[DEFAULT_BACKEND]
        out[name] = case.closed_loop.with_timings(tm.per_step, tm.per_step_solve)
    return out


def _ms(v) -> float:
    return float(1e3 * v)


def _stats(t: np.ndarray, raw: np.ndarray, tq: np.ndarray, it: np.ndarray) -> dict:
    """The time statistics of a record: per-step times ``t``, every sample ``raw``, the QP steps ``tq``."""
    return {"median_ms": _ms(np.median(t)), "p99_ms": _ms(np.percentile(t, 99)), "max_ms": _ms(t.max()),
            "p99_raw_ms": _ms(np.percentile(raw, 99)), "max_raw_ms": _ms(raw.max()), "mean_ms": _ms(t.mean()),
            "n_qp_steps": int(tq.size), "qp_median_ms": _ms(np.median(tq)) if tq.size else None,
            "qp_p99_ms": _ms(np.percentile(tq, 99)) if tq.size else None,
            "iterations_mean": float(it.mean()), "iterations_max": int(it.max())}


def _baseline_fields(tm: BackendTiming, base: BackendTiming | None, baseline: str) -> dict:
    """Ratios of ``tm`` to the baseline's timing ``base`` on the QP steps both timed (None: not timed)."""
    if base is None:
        return dict(baseline=None, common_steps=0, ratio_to_baseline=None, ratio_to_baseline_max=None,
                    speedup=None, speedup_worst=None, speedup_worst_vs_median=None)
    t, base_t = tm.per_step, base.per_step
    common, i_b, i_s = np.intersect1d(tm.steps, base.steps, return_indices=True)
    qp = tm.qp_solved[i_b] & base.qp_solved[i_s]
    if qp.any():
        common, i_b, i_s = common[qp], i_b[qp], i_s[qp]
    tb, ts = t[i_b], base_t[i_s]
    bq = base_t[base.qp_solved] if base.qp_solved.any() else base_t
    ratio = float(np.median(tb) / np.median(ts))
    return dict(baseline=baseline, common_steps=int(common.size), ratio_to_baseline=ratio,
                ratio_to_baseline_max=float(tb.max() / ts.max()), speedup=1.0 / ratio,
                speedup_worst=float(base_t.max() / t.max()), speedup_worst_vs_median=float(np.median(bq) / t.max()))


def case_records(case: BenchCase, baseline: str = BASELINE_BACKEND) -> list[dict]:
    """One record per backend of ``case`` (keys include :data:`RECORD_KEYS`; ratios to ``baseline``, if timed)."""
    closed, base, out = case.closed_loop, case.timings.get(baseline), []
    for name, tm in case.timings.items():
        t = tm.per_step
        k_peak = int(tm.steps[int(np.argmax(t))])
        rec = {"scenario": case.scenario, "nc": case.n_c, "backend": name,
               **_stats(t, tm.step_time.ravel(), t[tm.qp_solved], tm.iterations),
               "step0_ms": _ms(t[0]) if tm.steps[0] == 0 else None,
               "max_after_step0_ms": _ms(t[tm.steps > 0].max()) if np.any(tm.steps > 0) else None,
               "solve_median_ms": _ms(np.median(tm.per_step_solve)), "solve_max_ms": _ms(tm.per_step_solve.max()),
               "steps": "all" if tm.every_step else "subset", "n_timed": int(tm.steps.size),
               "n_steps": int(closed.n_samples), "repeats": int(tm.step_time.shape[0]),
               "peak_step": k_peak, "peak_t_s": float(closed.t[k_peak]), "n_failed": int(np.count_nonzero(~tm.success)),
               "max_abs_du_vs_closed_loop": float(np.max(np.abs(tm.u - closed.u[tm.steps]))),
               "n_w": case.n_w, "m": case.m}
        if name == DEFAULT_BACKEND:
            c = np.asarray(closed.step_time)
            rec.update(closed_loop_median_ms=_ms(np.median(c)), closed_loop_p99_ms=_ms(np.percentile(c, 99)),
                       closed_loop_max_ms=_ms(c.max()))
        out.append({**rec, **_baseline_fields(tm, base, baseline)})
    return out


def pooled_records(cases: Sequence[BenchCase], baseline: str = BASELINE_BACKEND) -> list[dict]:
    """One record per (n_c, backend), in the order met: the statistics of all scenarios' steps pooled,
    and the worst-case speedups over ``baseline`` (its pooled max, its QP steps' median, over this max)."""
    pools: dict[tuple, list] = {}
    for case in cases:
        for name, tm in case.timings.items():
            pools.setdefault((case.n_c, name), []).append((case.scenario, tm))
    # per pool: the per-step times, every sample, the QP steps' times, the iterations
    joined = {key: [np.concatenate(parts) for parts in zip(*[
        (tm.per_step, tm.step_time.ravel(), tm.per_step[tm.qp_solved], tm.iterations) for _, tm in p])]
        for key, p in pools.items()}
    out = []
    for (nc, name), p in pools.items():
        t = joined[(nc, name)][0]
        rec = {"nc": nc, "backend": name, "scenarios": [s for s, _ in p], "steps": "pooled", "n_timed": int(t.size),
               **_stats(*joined[(nc, name)]), "speedup_worst": None, "speedup_worst_vs_median": None}
        if (nc, baseline) in joined:
            tb, _, tbq, _ = joined[(nc, baseline)]
            rec.update(speedup_worst=float(tb.max() / t.max()),
                       speedup_worst_vs_median=float(np.median(tbq if tbq.size else tb) / t.max()))
        out.append(rec)
    return out


def iteration_cost(cases: Sequence[BenchCase], backend: str = DEFAULT_BACKEND) -> list[dict]:
    """Where the step time goes, per n_c: the fit ``t_k = t_fixed + t_iter * iterations_k`` over the QP steps
    (``fixed_ms``, ``per_iteration_us``), the medians of the step, the solve call and the rest."""
    groups: dict[int, list] = {}
    for case in cases:
        if backend in case.timings:
            groups.setdefault(case.n_c, []).append((case, case.timings[backend]))
    out = []
    for nc, pairs in groups.items():
        t = np.concatenate([tm.per_step[tm.qp_solved] for _, tm in pairs])
        ts = np.concatenate([tm.per_step_solve[tm.qp_solved] for _, tm in pairs])
        it = np.concatenate([tm.iterations[tm.qp_solved] for _, tm in pairs]).astype(float)
        if t.size == 0:
            continue
        if np.ptp(it) > 0:
            (slope, icpt), *_ = np.linalg.lstsq(np.column_stack([it, np.ones_like(it)]), t, rcond=None)
        else:
            slope, icpt = float("nan"), float(np.median(t))
        case = pairs[0][0]
        out.append({"nc": nc, "m": case.m, "n_w": case.n_w, "n_steps": int(t.size), "fixed_ms": _ms(icpt),
                    "per_iteration_us": 1e6 * float(slope), "median_step_ms": _ms(np.median(t)),
                    "median_solve_ms": _ms(np.median(ts)), "median_outside_solve_ms": _ms(np.median(t - ts))})
    return out


def first_step_comparison(n_c: Sequence[int] = (10, 28), scenarios: Sequence[str] = PAPER_SCENARIOS, *,
                          repeats: int = 5) -> list[dict[str, Any]]:
    """The first QP and the worst step of each scenario, from the empty working set and from the start table.

    Each closed loop is run once and :func:`replay`-ed without and with
    :func:`cmdlib.analysis.start_tables.campaign_start_table` (``empty`` / ``table``); one row per
    (scenario, n_c).  ``RuntimeError`` if the torques differ by more than :data:`INPUT_AGREEMENT`.
    """
    rows = []
    for nc in n_c:
        table = campaign_start_table(nc)
        for name in scenarios:
            design = design_controller(scenario_settings(name, n_c=nc))
            closed = run_scenario(name, n_c=nc, design=design, backend=DEFAULT_BACKEND)
            X, previews = np.asarray(closed.x), scenario_previews(name, design, closed.n_samples)
            runs = {label: replay(design, X, previews, repeats=repeats, start_table=tab)
                    for label, tab in (("empty", None), ("table", table))}
            gap = float(np.abs(runs["empty"].u - runs["table"].u).max())
            if not gap <= INPUT_AGREEMENT:
                raise RuntimeError(f"{name} n_c={nc}: the start table changed the input by {gap:.3g} N m")
            first = int(np.flatnonzero(runs["empty"].qp_solved)[0]) if runs["empty"].qp_solved.any() else 0
            row: dict[str, Any] = {"scenario": name, "n_c": nc, "first QP at": first}
            for label, tm in runs.items():
                row[f"first QP it. ({label})"] = int(tm.iterations[first])
                row[f"first QP ms ({label})"] = _ms(tm.per_step[first])
                row[f"worst ms ({label})"] = _ms(tm.per_step.max())
            row["worst ratio"] = row["worst ms (empty)"] / row["worst ms (table)"]
            rows.append(row)
    return rows


#: Number format of each column of the tables of this module and :mod:`cmdlib.analysis.benchmark`.
FORMATS = {**dict.fromkeys(("median ms", "p99 ms", "max ms", "raw max ms", "QP median ms", "fixed (ms)", "median (ms)",
                            "median QP step (ms)", "median solve call (ms)", "median outside the solve call (ms)",
                            "p99 (ms)", "max (ms)", "in-situ p99 (ms)", "in-situ max (ms)", "worst step (ms)",
                            "first QP ms (empty)", "first QP ms (table)", "worst ms (empty)", "worst ms (table)",
                            "worst ratio", "max position error (m)"), ".3f"),
           "ratio": ".4f", "speedup": ".0f", "worst speedup": ".0f", "per iteration (us)": ".1f", "max at t (s)": ".2f",
           "paper (ms)": "g", "rms x error (m)": ".4f", "rms y error (m)": ".4f", "measured": ".3g", "limit": "g",
           "time (s)": ".3g"}


def _steps_cell(r: Mapping) -> str:
    kind, n = r.get("steps"), r.get("n_timed")
    return f"all {n}" if kind == "all" else f"{n}/{r.get('n_steps')}" if kind == "subset" else str(n)


def record_rows(records: Sequence[Mapping]) -> list[dict]:
    """One table row per record of a report's ``records`` or ``pooled`` (scenario ``"all"``), in order."""
    return [{
        "scenario": r.get("scenario", "all"), "n_c": r["nc"], "backend": r["backend"], "steps": _steps_cell(r),
        "median ms": r["median_ms"], "p99 ms": r["p99_ms"], "max ms": r["max_ms"], "raw max ms": r.get("max_raw_ms"),
        "QP steps": r.get("n_qp_steps"), "QP median ms": r.get("qp_median_ms"), "iter max": r.get("iterations_max"),
        "ratio": r.get("ratio_to_baseline"), "speedup": r.get("speedup"), "worst speedup": r.get("speedup_worst"),
    } for r in records]


def iteration_cost_rows(cost: Sequence[Mapping]) -> list[dict]:
    """One table row per n_c of :func:`iteration_cost`."""
    return [{"$n_c$": c["nc"], "QP size $m \\times n$": f"{c['m']} x {c['n_w']}", "QP steps": c["n_steps"],
             "fixed (ms)": c["fixed_ms"], "per iteration (us)": c["per_iteration_us"],
             "median QP step (ms)": c["median_step_ms"], "median solve call (ms)": c["median_solve_ms"],
             "median outside the solve call (ms)": c["median_outside_solve_ms"]} for c in cost]


def trace_rows(runs: Mapping[str, BenchCase], backend: str = DEFAULT_BACKEND) -> list[dict]:
    """One row per labelled case: the replayed and in-situ step times, and the paper's t_exec where
    it timed the same scenario at the same n_c (:data:`cmdlib.paper.TIMING`, else None)."""
    rows = []
    for label, case in runs.items():
        r = next(r for r in case_records(case) if r["backend"] == backend)
        paper = TIMING["peak_scenario"].get(case.n_c) == case.scenario
        rows.append({"run": label, "median (ms)": r["median_ms"], "p99 (ms)": r["p99_ms"], "max (ms)": r["max_ms"],
                     "max at t (s)": r["peak_t_s"], "in-situ p99 (ms)": r.get("closed_loop_p99_ms"),
                     "in-situ max (ms)": r.get("closed_loop_max_ms"),
                     "paper (ms)": 1e3 * TIMING["peak_s"][case.n_c] if paper else None})
    return rows


def tracking_rows(cases: Sequence[BenchCase], backend: str = DEFAULT_BACKEND) -> list[dict]:
    """One row per case: RMS and largest tracking error in the plane, and the worst replayed step."""
    rows = []
    for case in cases:
        res = case.closed_loop
        rms, e = res.summary()["rms_tracking_error"], tracking_error(res)
        rows.append({"n_c": case.n_c, "rms x error (m)": rms[0], "rms y error (m)": rms[1],
                     "max position error (m)": float(np.hypot(e[:, 0], e[:, 1]).max()),
                     "worst step (ms)": _ms(case.timings[backend].per_step.max())})
    return rows
