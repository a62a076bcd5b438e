r"""Real-time benchmark of the dual-mode MPC (Section IV, the :math:`t_{exec}` of Figs 7 and 10).

The paper solved its QP with qpOASES on an Intel i7-4720HQ (:data:`cmdlib.paper.TIMING`):
3 ms at the reference step of Fig. 7 (n_c = 10) and 6.4 ms worst case for n_c = 28, which
the authors judged too slow for the robot's 10 ms loop, so they kept n_c = 10 and accepted the
figure-of-8 lag.  This module times the *whole control step* of
:class:`cmdlib.controller.DualModeMPC` (right-hand side ``b = t - F_x x - F_r r``, QP solve,
control law (32); the controller's own ``StepResult.step_time_s``) for every QP backend of
:mod:`cmdlib.qp` on the paper's scenarios and horizons, and returns a
:class:`BenchmarkReport` (written as JSON by :meth:`BenchmarkReport.write`).

What is timed
-------------
For each scenario and horizon the controller is designed once (the MAS comes from the on-disk
cache) and the closed loop of :func:`cmdlib.closedloop.run_scenario` is run with the default
backend ``"daqp"`` on the plant (nonlinear by default).  Its measured states ``x_k`` and
preview windows ``[r_{k+1}; ...; r_{k+n_r+1}]`` are then *replayed*: a fresh controller of
each backend is stepped through the recorded sequence, so every backend solves exactly the
QPs of the same closed loop.

* ``"daqp"`` and ``"daqp-cold"`` (the ``every_step_backends``) are timed at *every* step of the
  closed loop, ``repeats`` times; a warm-started replay starts from a reset controller, so it
  reproduces the closed loop's working-set history (the replayed input is compared with the
  closed loop's: ``max_abs_du_vs_closed_loop``).
* The interior-point backends (``"clarabel"``, ``"cvxpy-clarabel"``; 5 ms to 1 s per step) are
  timed on a *subset*: every ``stride``-th step, the ``n_peak_steps`` steps on which DAQP was
  slowest, and the reference events (the first step whose preview differs from the previous
  one, and the first step whose target ``r_{k+1}`` differs from ``r_k``, i.e. the reference
  step instant).  Their states are still those of the DAQP closed loop.

Before timing, every controller makes one untimed call (cvxpy compiles its problem at the
first solve); the controller is then reset before each replay, exactly as the closed loop
resets it before a run, so step 0 is timed as the closed loop met it (whatever the backend
does at its first solve after ``reset()``).  The garbage collector is disabled during the
timed loops.

Statistics
----------
The time of one step is taken as the *minimum over the repeats* of that step (noise from
other processes only ever adds time).  ``median_ms``, ``p99_ms`` and ``max_ms`` are the
median, 99th percentile and maximum of these per-step times over the timed steps;
``max_raw_ms`` and ``p99_raw_ms`` are over every individual sample (all repeats), which
includes preemption by other processes on the shared cores.  The controller skips the QP
while the state is in the MAS (``w = 0`` is then the exact optimum; ``skip_qp_in_mas``), so
those steps cost the same with every backend; ``n_qp_steps``, ``qp_median_ms`` and
``qp_p99_ms`` describe the steps that did solve a QP, and the subset of the slow backends
strides over those.  For ``"daqp"`` the in-situ step times of the closed loop itself
(``closed_loop_*_ms``, one sample per step, with the integrator running between steps and
evicting caches) are reported as well.

The ratio to the baseline ``"cvxpy-clarabel"`` measured in the same run is taken on the
steps both timed that solved a QP (``common_steps``): ``ratio_to_baseline`` = median time /
baseline median time, ``ratio_to_baseline_max`` = max / baseline max, ``speedup`` = 1 /
``ratio_to_baseline``, ``speedup_worst`` = the baseline's max over its timed steps / this
backend's max over all its timed steps (worst case against worst case; the baseline's max over
a subset can only underestimate its true worst case), and the conservative
``speedup_worst_vs_median`` = the baseline's median over its QP steps / this backend's max.

Running and reporting
---------------------
This module times cases and summarises them; :func:`cmdlib.analysis.benchmark.run_benchmark`
runs a whole :class:`BenchConfig` (with BLAS pinned to one thread, see
:mod:`cmdlib.analysis.machine`), adds the one-off costs and the targets, and returns the
report written as JSON.  :mod:`cmdlib.analysis.timing_rows` turns the results into table rows
for :func:`cmdlib.report.markdown_table`.
"""

from __future__ import annotations

import dataclasses
import gc
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from cmdlib.closedloop import get_scenario, run_scenario, scenario_names, scenario_settings
from cmdlib.controller import DualModeMPC, design_controller
from cmdlib.qp import BACKENDS
from cmdlib.report import to_jsonable

from .start_tables import campaign_start_table

__all__ = [
    "BASELINE_BACKEND", "DEFAULT_BACKEND", "PAPER_SCENARIOS", "FULL_N_C", "RECORD_KEYS", "START_TABLE_BACKENDS",
    "BenchConfig", "quick_config", "full_config", "BackendTiming", "BenchCase",
    "scenario_previews", "subset_steps", "replay", "time_case", "time_cases", "timed_results", "case_records",
    "pooled_records", "iteration_cost",
]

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
#: Keys every record of :attr:`cmdlib.analysis.benchmark.BenchmarkReport.records` has (outside checks read them).
RECORD_KEYS = ("scenario", "nc", "backend", "median_ms", "p99_ms", "max_ms")


# ---------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------
def _int_tuple(name: str, value: Any, minimum: int) -> tuple[int, ...]:
    try:
        items = tuple(value)
    except TypeError:
        raise ValueError(f"{name} must be a sequence of integers, got {value!r}") from None
    if not items:
        raise ValueError(f"{name} must not be empty, got {value!r}")
    out = []
    for v in items:
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < minimum:
            raise ValueError(f"{name} must contain integers >= {minimum}, got {value!r}")
        out.append(int(v))
    return tuple(out)


def _name_tuple(name: str, value: Any, valid: Sequence[str], *, allow_empty: bool = False) -> tuple[str, ...]:
    if isinstance(value, str):
        value = (value,)
    try:
        items = tuple(str(v) for v in value)
    except TypeError:
        raise ValueError(f"{name} must be a sequence of names, got {value!r}") from None
    if not items and not allow_empty:
        raise ValueError(f"{name} must not be empty")
    bad = [v for v in items if v not in valid]
    if bad:
        raise ValueError(f"{name}: unknown name(s) {bad}; valid: {', '.join(valid)}")
    if len(set(items)) != len(items):
        raise ValueError(f"{name} must not repeat a name, got {items!r}")
    return items


@dataclass(frozen=True)
class BenchConfig:
    """Settings of one benchmark run (immutable; variants with :func:`dataclasses.replace`).

    Parameters
    ----------
    name : str
        Label recorded in the report (``"quick"``, ``"full"``, ...).
    scenarios : tuple of str
        :mod:`cmdlib.closedloop` scenario names (default :data:`PAPER_SCENARIOS`).
    n_c : tuple of int
        Horizons (``n_c = n_r``, see :func:`cmdlib.closedloop.scenario_settings`).
    backends : tuple of str
        QP backends of :mod:`cmdlib.qp` to time.
    every_step_backends : tuple of str
        Backends timed at every closed-loop step; the others on :func:`subset_steps`.
    repeats : int
        Replays of the whole step sequence for the every-step backends (per-step minimum).
    subset_repeats : int
        Replays of the subset for the other backends.
    stride : int
        Every ``stride``-th step belongs to the subset.
    n_peak_steps : int
        The subset also holds the steps on which DAQP was slowest (this many).
    max_steps : int or None
        Time only the first ``max_steps`` steps of each closed loop (tests); ``None`` = all.
    plant : {"nonlinear", "linear"}
        Plant of the closed loop whose states are replayed.
    one_off : bool
        Also time the one-off costs (:func:`cmdlib.analysis.benchmark.time_one_off`).
    model_cold : bool
        Include the cold symbolic model derivation (a fresh process) in the one-off costs.
    design_n_c : tuple of int or None
        Horizons whose design / MAS is timed from scratch (``None``: all of ``n_c``).
    feasibility : bool
        Include the section computations of :mod:`cmdlib.analysis.feasibility` in the one-off costs.
    feasibility_n_c : tuple of int or None
        Their horizons (``None``: the figures' own, :data:`cmdlib.paper.FIGURE_N_C`).
    skip_qp_in_mas : bool
        The controller's option of the same name (default True, its default): no QP is solved
        while the state is in the MAS.  False times the QP at every step.
    start_table : bool
        The DAQP backends start the first step of each replay from the stored working sets of
        :func:`cmdlib.analysis.start_tables.campaign_start_table` (default False: from the empty set).
    """

    name: str = "full"
    scenarios: tuple = PAPER_SCENARIOS
    n_c: tuple = FULL_N_C
    backends: tuple = ("daqp", "daqp-cold", "clarabel", "cvxpy-clarabel")
    every_step_backends: tuple = ("daqp", "daqp-cold")
    repeats: int = 5
    subset_repeats: int = 2
    stride: int = 5
    n_peak_steps: int = 5
    max_steps: int | None = None
    plant: str = "nonlinear"
    one_off: bool = True
    model_cold: bool = True
    design_n_c: tuple | None = None
    feasibility: bool = True
    feasibility_n_c: tuple | None = None
    skip_qp_in_mas: bool = True
    start_table: bool = False

    def __post_init__(self):
        setv = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name must be a non-empty string, got {self.name!r}")
        setv("scenarios", _name_tuple("scenarios", self.scenarios, scenario_names()))
        setv("n_c", _int_tuple("n_c", self.n_c, 1))
        setv("backends", _name_tuple("backends", self.backends, BACKENDS))
        setv("every_step_backends", _name_tuple("every_step_backends", self.every_step_backends, BACKENDS,
                                                allow_empty=True))
        for key in ("repeats", "subset_repeats", "stride"):
            setv(key, _int_tuple(key, (getattr(self, key),), 1)[0])
        setv("n_peak_steps", _int_tuple("n_peak_steps", (self.n_peak_steps,), 0)[0])
        if self.max_steps is not None:
            setv("max_steps", _int_tuple("max_steps", (self.max_steps,), 1)[0])
        if self.plant not in ("nonlinear", "linear"):
            raise ValueError(f"plant must be 'nonlinear' or 'linear', got {self.plant!r}")
        for key in ("one_off", "model_cold", "feasibility", "skip_qp_in_mas", "start_table"):
            if not isinstance(getattr(self, key), (bool, np.bool_)):
                raise ValueError(f"{key} must be a bool, got {getattr(self, key)!r}")
            setv(key, bool(getattr(self, key)))
        for key in ("design_n_c", "feasibility_n_c"):
            if getattr(self, key) is not None:
                setv(key, _int_tuple(key, getattr(self, key), 1))

    @property
    def cold_design_n_c(self) -> tuple[int, ...]:
        """Horizons whose design is timed from scratch."""
        return self.n_c if self.design_n_c is None else self.design_n_c

    def to_dict(self) -> dict:
        """The settings as a JSON-able dict."""
        return {f.name: to_jsonable(getattr(self, f.name)) for f in dataclasses.fields(self)}


def full_config() -> BenchConfig:
    """The full benchmark: the four paper scenarios, n_c in {5, 10, 15, 20, 28, 40}, all backends.

    Returns
    -------
    BenchConfig
    """
    return BenchConfig()


def quick_config() -> BenchConfig:
    """``--quick``: y step and figure-of-8 at n_c = 10 and 28, all backends (under two minutes).

    One-off costs: the model derivation (cold and cached), the designs of n_c = 10 and 28 (MAS
    from scratch), and the feasibility sections of Figs 5-6 at n_c = 8 only.

    Returns
    -------
    BenchConfig
    """
    return BenchConfig(name="quick", scenarios=("step-y", "figure8"), n_c=(10, 28), repeats=3,
                       subset_repeats=1, stride=10, feasibility_n_c=(8,))


# ---------------------------------------------------------------------------
# Timing one closed loop
# ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class BackendTiming:
    """Step times of one backend replayed on the states of a closed loop.

    Attributes
    ----------
    backend : str
    steps : (n,) ndarray of int
        Closed-loop step indices timed, increasing.
    step_time : (repeats, n) ndarray
        Whole control step, s (``StepResult.step_time_s``), per repeat and step.
    solve_time : (repeats, n) ndarray
        QP solve alone, s.
    iterations : (n,) ndarray of int
        Solver iterations (first repeat).
    success : (n,) ndarray of bool
        The solve succeeded in every repeat.
    u : (n, 4) ndarray
        Inputs of the first repeat.
    every_step : bool
        All closed-loop steps (up to ``max_steps``) were timed.
    qp_solved : (n,) ndarray of bool, optional
        The step solved a QP (False where the controller skipped it because the state was in
        the MAS); all True when not given.
    """

    backend: str
    steps: np.ndarray
    step_time: np.ndarray
    solve_time: np.ndarray
    iterations: np.ndarray
    success: np.ndarray
    u: np.ndarray
    every_step: bool
    qp_solved: np.ndarray | None = None

    def __post_init__(self):
        if self.qp_solved is None:
            object.__setattr__(self, "qp_solved", np.ones(np.asarray(self.steps).size, dtype=bool))

    @property
    def per_step(self) -> np.ndarray:
        """(n,) ndarray: time of each step, the minimum over the repeats, s."""
        return self.step_time.min(axis=0)

    @property
    def per_step_solve(self) -> np.ndarray:
        """(n,) ndarray: QP solve time of each step, minimum over the repeats, s."""
        return self.solve_time.min(axis=0)


@dataclass(frozen=True, eq=False)
class BenchCase:
    """One scenario at one horizon: the DAQP closed loop and every backend's replay.

    Attributes
    ----------
    scenario : str
    n_c : int
    closed_loop : SimulationResult
        The closed loop run with ``"daqp"`` whose states were replayed.
    timings : dict
        Backend -> :class:`BackendTiming`.
    n_w, m : int
        QP size: decision variables and constraint rows.
    subset : (k,) ndarray of int
        The subset of steps timed for the backends not timed at every step.
    """

    scenario: str
    n_c: int
    closed_loop: Any
    timings: dict
    n_w: int
    m: int
    subset: np.ndarray


def scenario_previews(name: str, design, N: int) -> list[np.ndarray]:
    """The preview windows the closed loop of ``name`` gave the controller at steps 0..N-1."""
    ref = get_scenario(name).make_reference(design.settings.Ts)
    return [ref.preview(k, design.n_r) for k in range(N)]


def subset_steps(closed_loop, previews: Sequence[np.ndarray], daqp_times: np.ndarray, *, stride: int,
                 n_peak: int, n_steps: int, candidates: np.ndarray | None = None) -> np.ndarray:
    """Steps timed for the slow backends (see the module docstring).

    Parameters
    ----------
    closed_loop : SimulationResult
        The DAQP closed loop (its ``ref`` gives the reference events).
    previews : sequence of (n_r + 1, 3) ndarray
        Preview window of each step.
    daqp_times : (n_steps,) ndarray
        DAQP step time of each step, s (its ``n_peak`` largest are included).
    stride : int
        Every ``stride``-th step of ``candidates``, from the first.
    n_peak : int
        Number of DAQP peak steps included.
    n_steps : int
        Number of steps available.
    candidates : (c,) ndarray of int, optional
        Steps the stride runs over (default all; :func:`time_case` passes the steps on which a
        QP was solved, since the others do not exercise the backend).

    Returns
    -------
    (k,) ndarray of int
        Sorted unique step indices.
    """
    pool = np.arange(n_steps) if candidates is None or len(candidates) == 0 else np.asarray(candidates, dtype=int)
    steps = {int(k) for k in pool[::stride]}
    if n_peak and daqp_times.size:
        steps.update(int(k) for k in np.argsort(daqp_times)[::-1][:n_peak])
    for k in range(1, n_steps):
        if not np.array_equal(previews[k], previews[k - 1]):
            steps.add(k)    # the reference change enters the preview window
            break
    ref = np.asarray(closed_loop.ref)
    for k in range(min(n_steps, ref.shape[0] - 1)):
        if not np.array_equal(ref[k + 1], ref[k]):
            steps.add(k)    # target r_{k+1} differs from r_k: the reference step instant
            break
    return np.array(sorted(s for s in steps if s < n_steps), dtype=int)


def replay(design, backend: str, X: np.ndarray, previews: Sequence[np.ndarray], steps: np.ndarray,
           repeats: int, *, every_step: bool, skip_qp_in_mas: bool = True, start_table=None) -> BackendTiming:
    """Step a fresh controller of ``backend`` through recorded states and previews.

    Parameters
    ----------
    design : ControllerDesign
    backend : str
        QP backend.
    X : (N, 8) ndarray
        Recorded states.
    previews : sequence of (n_r + 1, 3) ndarray
        Recorded preview windows.
    steps : (n,) ndarray of int
        Steps to time, in order.
    repeats : int
        Number of replays (each from a reset controller).
    every_step : bool
        Recorded in the result: ``steps`` are all the steps of the loop.
    skip_qp_in_mas : bool
        Passed to :class:`cmdlib.controller.DualModeMPC` (its default: skip the QP when the
        state is in the MAS, where ``w = 0`` is the exact optimum).
    start_table : StartTable, optional
        Passed to :class:`cmdlib.controller.DualModeMPC`: the first step of each replay starts
        from the stored working set nearest its point.

    Returns
    -------
    BackendTiming
    """
    steps = np.asarray(steps, dtype=int)
    n = steps.size
    controller = DualModeMPC(design, backend=backend, skip_qp_in_mas=skip_qp_in_mas, start_table=start_table)
    step_t = np.empty((repeats, n))
    solve_t = np.empty((repeats, n))
    iters = np.zeros(n, dtype=int)
    ok = np.ones(n, dtype=bool)
    U = np.zeros((n, 4))
    solved = np.ones(n, dtype=bool)
    gc_enabled = gc.isenabled()
    controller.solver.solve(np.asarray(design.t))      # untimed: first-call compilation (cvxpy)
    gc.collect()
    gc.disable()
    try:
        for r in range(repeats):
            controller.reset()
            for i, k in enumerate(steps):
                res = controller.step(X[k], previews[k])
                step_t[r, i] = res.step_time_s
                solve_t[r, i] = res.solve_time_s
                ok[i] &= bool(res.success)
                if r == 0:
                    iters[i] = res.iterations
                    U[i] = res.u
                    solved[i] = not (controller.skip_qp_in_mas and res.in_mas)
    finally:
        if gc_enabled:
            gc.enable()
    return BackendTiming(backend=backend, steps=steps, step_time=step_t, solve_time=solve_t,
                         iterations=iters, success=ok, u=U, every_step=every_step, qp_solved=solved)


def _backend_order(config: BenchConfig) -> list[str]:
    """Every-step backends first (the subset needs DAQP's per-step times), DAQP always included."""
    order = [b for b in config.backends if b in config.every_step_backends]
    order += [b for b in config.backends if b not in config.every_step_backends]
    if DEFAULT_BACKEND not in order:
        order.insert(0, DEFAULT_BACKEND)
    return order


def time_case(scenario: str, design, config: BenchConfig, log: Callable[[str], None] | None = None) -> BenchCase:
    """Run the DAQP closed loop of ``scenario`` and time every backend on its states.

    Parameters
    ----------
    scenario : str
        Scenario name.
    design : ControllerDesign
        Design made with :func:`cmdlib.closedloop.scenario_settings` of the scenario.
    config : BenchConfig
    log : callable, optional
        Receives progress lines.

    Returns
    -------
    BenchCase
    """
    log = log or (lambda s: None)
    n_c = design.settings.n_c
    closed = run_scenario(scenario, n_c=n_c, design=design, backend=DEFAULT_BACKEND, plant=config.plant)
    N = closed.n_samples if config.max_steps is None else min(closed.n_samples, config.max_steps)
    X = np.asarray(closed.x)
    previews = scenario_previews(scenario, design, N)
    timings: dict[str, BackendTiming] = {}
    subset = None
    table = campaign_start_table(n_c) if config.start_table else None
    for backend in _backend_order(config):
        every = backend in config.every_step_backends
        if not every and subset is None:
            daqp = timings.get(DEFAULT_BACKEND)
            ref_times = np.asarray(closed.step_time[:N]) if daqp is None else daqp.per_step
            qp_steps = None if daqp is None else daqp.steps[daqp.qp_solved]
            subset = subset_steps(closed, previews, ref_times, stride=config.stride,
                                  n_peak=config.n_peak_steps, n_steps=N, candidates=qp_steps)
        steps = np.arange(N) if every else subset
        repeats = config.repeats if every else config.subset_repeats
        tic = time.perf_counter()
        timings[backend] = replay(design, backend, X, previews, steps, repeats, every_step=every,
                                  skip_qp_in_mas=config.skip_qp_in_mas,
                                  start_table=table if backend in START_TABLE_BACKENDS else None)
        log(f"  {scenario} n_c={n_c} {backend}: {steps.size} steps x {repeats} in {time.perf_counter() - tic:.1f} s")
    if DEFAULT_BACKEND not in config.backends:
        timings.pop(DEFAULT_BACKEND)
    if subset is None:
        subset = subset_steps(closed, previews, np.asarray(closed.step_time[:N]), stride=config.stride,
                              n_peak=config.n_peak_steps, n_steps=N)
    return BenchCase(scenario=scenario, n_c=n_c, closed_loop=closed, timings=timings,
                     n_w=int(design.n_w), m=int(design.t.shape[0]), subset=subset)


def time_cases(runs: Mapping[str, tuple[str, int]], config: BenchConfig, *, progress: bool = False,
               desc: str = "runs", log: Callable[[str], None] | None = None) -> dict[str, BenchCase]:
    """:func:`time_case` for several named runs, each designed from its scenario's settings.

    Parameters
    ----------
    runs : mapping of str to (str, int)
        Run name -> (scenario, ``n_c = n_r``); the design is
        ``design_controller(scenario_settings(scenario, n_c=n_c))``.
    config : BenchConfig
        Replay settings (backends, repeats, plant, ...).
    progress : bool
        Show a progress bar over the runs.
    desc : str
        Its label.
    log : callable, optional
        Receives progress lines of :func:`time_case`.

    Returns
    -------
    dict of str to BenchCase
        By run name, in the order of ``runs``.
    """
    items = runs.items()
    if progress:
        from tqdm import tqdm
        items = tqdm(items, desc=desc, total=len(runs))
    return {name: time_case(scenario, design_controller(scenario_settings(scenario, n_c=n_c)), config, log)
            for name, (scenario, n_c) in items}


def timed_results(cases: Mapping[str, BenchCase], backend: str = DEFAULT_BACKEND) -> dict[str, Any]:
    """Each case's closed loop carrying the replayed (minimum) step and solve times of ``backend``.

    Parameters
    ----------
    cases : mapping of str to BenchCase
        Cases of :func:`time_cases` (or :func:`time_case`), with ``backend`` timed at every step.
    backend : str
        The timed backend whose times replace the in-loop ones.

    Returns
    -------
    dict of str to SimulationResult
        By case name.
    """
    return {name: case.closed_loop.with_timings(case.timings[backend].per_step, case.timings[backend].per_step_solve)
            for name, case in cases.items()}


# ---------------------------------------------------------------------------
# Statistics
# ---------------------------------------------------------------------------
def _ms(v: float) -> float:
    return float(1e3 * v)


def _stats(times: np.ndarray) -> tuple[float, float, float]:
    return float(np.median(times)), float(np.percentile(times, 99)), float(np.max(times))


def _baseline_fields(tm: BackendTiming, base: BackendTiming | None, baseline: str) -> dict:
    """The ratio fields of a record: ``tm`` against the baseline's timing ``base`` (None: not timed)."""
    if base is None:
        return dict(baseline=None, common_steps=0, ratio_to_baseline=None, ratio_to_baseline_max=None,
                    speedup=None, speedup_worst=None, speedup_worst_vs_median=None)
    t, base_t = tm.per_step, base.per_step
    # compare on the steps both timed where a QP was solved (in-MAS steps skip the solver and
    # cost the same for every backend); all common steps if there are none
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


def _timing_record(case: BenchCase, tm: BackendTiming) -> dict:
    """The statistics of one backend's timing (everything of a record but the ratios)."""
    closed = case.closed_loop
    t = tm.per_step
    med, p99, mx = _stats(t)
    tq = t[tm.qp_solved]
    raw = tm.step_time.ravel()
    k_peak = int(tm.steps[int(np.argmax(t))])
    return {
        "scenario": case.scenario, "nc": case.n_c, "backend": tm.backend,
        "median_ms": _ms(med), "p99_ms": _ms(p99), "max_ms": _ms(mx),
        "p99_raw_ms": _ms(np.percentile(raw, 99)), "max_raw_ms": _ms(raw.max()), "mean_ms": _ms(t.mean()),
        "step0_ms": _ms(t[0]) if tm.steps[0] == 0 else None,
        "max_after_step0_ms": _ms(t[tm.steps > 0].max()) if np.any(tm.steps > 0) else None,
        "solve_median_ms": _ms(np.median(tm.per_step_solve)), "solve_max_ms": _ms(tm.per_step_solve.max()),
        "n_qp_steps": int(tq.size),
        "qp_median_ms": _ms(np.median(tq)) if tq.size else None,
        "qp_p99_ms": _ms(np.percentile(tq, 99)) if tq.size else None,
        "iterations_mean": float(tm.iterations.mean()), "iterations_max": int(tm.iterations.max()),
        "steps": "all" if tm.every_step else "subset", "n_timed": int(tm.steps.size),
        "n_steps": int(closed.n_samples), "repeats": int(tm.step_time.shape[0]),
        "peak_step": k_peak, "peak_t_s": float(closed.t[k_peak]),
        "n_failed": int(np.count_nonzero(~tm.success)),
        "max_abs_du_vs_closed_loop": float(np.max(np.abs(tm.u - closed.u[tm.steps]))),
        "n_w": case.n_w, "m": case.m,
    }


def case_records(case: BenchCase, baseline: str = BASELINE_BACKEND) -> list[dict]:
    """One record per backend of a :class:`BenchCase` (keys: module docstring, :data:`RECORD_KEYS`).

    Parameters
    ----------
    case : BenchCase
    baseline : str
        Backend the ratios refer to (ratios are ``None`` when it was not timed).

    Returns
    -------
    list of dict
    """
    base = case.timings.get(baseline)
    out = []
    for name, tm in case.timings.items():
        rec = _timing_record(case, tm)
        if name == DEFAULT_BACKEND:
            c_med, c_p99, c_max = _stats(np.asarray(case.closed_loop.step_time))
            rec.update(closed_loop_median_ms=_ms(c_med), closed_loop_p99_ms=_ms(c_p99), closed_loop_max_ms=_ms(c_max))
        rec.update(_baseline_fields(tm, base, baseline))
        out.append(rec)
    return out


def pooled_records(cases: Sequence[BenchCase], baseline: str = BASELINE_BACKEND) -> list[dict]:
    """Per (n_c, backend): statistics of the per-step times pooled over all scenarios.

    Parameters
    ----------
    cases : sequence of BenchCase
    baseline : str
        Backend of ``speedup_worst`` (its pooled median over this backend's pooled max).

    Returns
    -------
    list of dict
        Keys ``nc, backend, scenarios, steps ("pooled"), n_timed, median_ms, p99_ms, max_ms,
        max_raw_ms, iterations_max, n_qp_steps, qp_median_ms, speedup_worst,
        speedup_worst_vs_median`` (as in :func:`case_records`), in the order met (n_c, then
        backend).
    """
    pools: dict[tuple, dict] = {}
    for case in cases:
        for name, tm in case.timings.items():
            p = pools.setdefault((case.n_c, name), {"t": [], "raw": [], "it": [], "sc": [], "q": []})
            p["t"].append(tm.per_step)
            p["q"].append(tm.per_step[tm.qp_solved])
            p["raw"].append(tm.step_time.ravel())
            p["it"].append(tm.iterations)
            p["sc"].append(case.scenario)
    out = []
    for (nc, name), p in pools.items():
        t = np.concatenate(p["t"])
        med, p99, mx = _stats(t)
        tq = np.concatenate(p["q"])
        rec = {"nc": nc, "backend": name, "scenarios": p["sc"], "steps": "pooled", "n_timed": int(t.size),
               "median_ms": _ms(med), "p99_ms": _ms(p99), "max_ms": _ms(mx),
               "max_raw_ms": _ms(np.concatenate(p["raw"]).max()),
               "iterations_max": int(np.concatenate(p["it"]).max()),
               "n_qp_steps": int(tq.size), "qp_median_ms": _ms(np.median(tq)) if tq.size else None}
        base = pools.get((nc, baseline))
        tb = np.concatenate(base["t"]) if base else None
        tbq = np.concatenate(base["q"]) if base else None
        rec["speedup_worst"] = float(tb.max() / mx) if base else None
        rec["speedup_worst_vs_median"] = float(np.median(tbq if tbq.size else tb) / mx) if base else None
        out.append(rec)
    return out


def iteration_cost(cases: Sequence[BenchCase], backend: str = DEFAULT_BACKEND) -> list[dict]:
    """Where the step time goes: fixed cost and cost per solver iteration, per n_c.

    A least-squares fit ``t_k = t_fixed + t_iter * iterations_k`` of the per-step times of
    ``backend`` over the steps of the given cases with the same n_c on which a QP was solved,
    and the split of those steps into the QP solve and the rest of the step (right-hand
    side, control law, checks).

    Parameters
    ----------
    cases : sequence of BenchCase
    backend : str

    Returns
    -------
    list of dict
        ``{"nc", "m", "n_w", "n_steps", "fixed_ms", "per_iteration_us", "median_step_ms",
        "median_solve_ms", "median_outside_solve_ms"}`` per n_c (QP steps only; ``m`` x
        ``n_w`` is the size of the QP's constraint matrix).
    """
    groups: dict[int, list] = {}
    sizes: dict[int, tuple] = {}
    for case in cases:
        if backend in case.timings:
            groups.setdefault(case.n_c, []).append(case.timings[backend])
            sizes[case.n_c] = (case.m, case.n_w)
    out = []
    for nc, tms in groups.items():
        t = np.concatenate([tm.per_step[tm.qp_solved] for tm in tms])
        ts = np.concatenate([tm.per_step_solve[tm.qp_solved] for tm in tms])
        it = np.concatenate([tm.iterations[tm.qp_solved] for tm in tms]).astype(float)
        if t.size == 0:
            continue
        if np.ptp(it) > 0:
            (slope, icpt), *_ = np.linalg.lstsq(np.column_stack([it, np.ones_like(it)]), t, rcond=None)
        else:
            slope, icpt = float("nan"), float(np.median(t))
        out.append({"nc": nc, "m": sizes[nc][0], "n_w": sizes[nc][1], "n_steps": int(t.size), "fixed_ms": _ms(icpt),
                    "per_iteration_us": 1e6 * float(slope),
                    "median_step_ms": _ms(np.median(t)), "median_solve_ms": _ms(np.median(ts)),
                    "median_outside_solve_ms": _ms(np.median(t - ts))})
    return out
