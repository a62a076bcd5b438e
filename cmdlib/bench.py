r"""Real-time benchmark of the dual-mode MPC (Section IV, the :math:`t_{exec}` of Figs 7 and 10).

The paper solved its QP with qpOASES on an Intel i7-4720HQ: 3 ms at the reference step of
Fig. 7 (n_c = 10) and 6.4 ms worst case for n_c = 28, which the authors judged too slow for
the robot's 10 ms loop, so they kept n_c = 10 and accepted the figure-of-8 lag.  This module
times the *whole control step* of :class:`cmdlib.controller.DualModeMPC` (right-hand side
``b = t - F_x x - F_r r``, QP solve, control law (32); the controller's own
``StepResult.step_time_s``) for every QP backend of :mod:`cmdlib.qp` on the paper's scenarios
and horizons, and writes the result as JSON.

What is timed
-------------
For each scenario and horizon the controller is designed once (the MAS comes from the on-disk
cache) and the closed loop of :func:`cmdlib.scenarios.run_scenario` is run with the default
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
first solve); the controller is then reset before each replay, exactly as
:func:`cmdlib.simulate.simulate` resets it before a run, so step 0 is timed as the closed loop
met it (whatever the backend does at its first solve after ``reset()``).  The garbage
collector is disabled during the timed loops.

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
strides over those.  For ``"daqp"`` the in-situ
step times of the closed loop itself (``closed_loop_*_ms``, one sample per step, with the
integrator running between steps and evicting caches) are reported as well.

The ratio to the baseline ``"cvxpy-clarabel"`` measured in the same run is taken on the
steps both timed that solved a QP (``common_steps``): ``ratio_to_baseline`` = median time / baseline median
time, ``ratio_to_baseline_max`` = max / baseline max, ``speedup`` = 1 / ``ratio_to_baseline``,
``speedup_worst`` = the baseline's max over its timed steps / this backend's max over all its
timed steps (worst case against worst case; the baseline's max over a subset can only
underestimate its true worst case), and the conservative ``speedup_worst_vs_median`` = the
baseline's median over its QP steps / this backend's max.

BLAS threads
------------
``python -m cmdlib bench`` re-executes itself in a subprocess whose environment sets
``OMP_NUM_THREADS``, ``OPENBLAS_NUM_THREADS``, ``MKL_NUM_THREADS`` (and the other variables of
:data:`BLAS_THREAD_VARS`) to 1 before numpy is imported (threadpoolctl is not a dependency).
:func:`run_benchmark` itself also sets every loaded OpenBLAS to one thread while it runs
(:class:`single_blas_thread`, for callers such as a notebook whose numpy is already loaded).
The thread count actually in force is read back from the loaded OpenBLAS libraries
(:func:`blas_threads`) and recorded with the machine (:func:`machine_info`).

One-off costs
-------------
:func:`time_one_off` times the symbolic model derivation in a fresh process with an empty
``CMDLIB_CACHE_DIR`` (cold) and again with the file it wrote (cached), the controller design
with the MAS computed from scratch (``use_cache=False``) and from the cache, for each n_c,
and the section computations of :mod:`cmdlib.feasibility` (Figs 5-6: the exact sections and
the paper's grid method), recording any failure instead of stopping.
"""

from __future__ import annotations

import dataclasses
import gc
import json
import math
import os
import platform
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

from cmdlib.cache import _atomic_write
from cmdlib.simulate import _jsonable

__all__ = [
    "BASELINE_BACKEND",
    "DEFAULT_BACKEND",
    "BLAS_THREAD_VARS",
    "PAPER_SCENARIOS",
    "PAPER_N_C",
    "PAPER_T_EXEC_S",
    "PAPER_T_EXEC_SCENARIO",
    "TARGET_STEP_S",
    "TARGET_MAS_S",
    "LOOP_BUDGET_S",
    "RECORD_KEYS",
    "BenchConfig",
    "quick_config",
    "full_config",
    "BackendTiming",
    "BenchCase",
    "BenchmarkReport",
    "blas_threads",
    "single_blas_thread",
    "blas_pinned_by_environment",
    "machine_info",
    "subset_steps",
    "replay",
    "time_case",
    "case_records",
    "pooled_records",
    "time_one_off",
    "check_targets",
    "run_benchmark",
    "format_table",
    "format_targets",
    "format_one_off",
    "plot_scaling",
    "iteration_cost",
    "format_iteration_cost",
    "plot_iteration_cost",
    "load_report",
    "latest_report",
    "default_report_path",
    "plot_step_times",
    "add_arguments",
    "config_from_args",
    "run_cli",
]

#: The controller's default QP backend (``DualModeMPC``'s default).
DEFAULT_BACKEND = "daqp"
#: The baseline every ratio refers to.
BASELINE_BACKEND = "cvxpy-clarabel"
#: Environment variables set to 1 to pin BLAS / OpenMP to one thread.
BLAS_THREAD_VARS = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "BLIS_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
    "NUMEXPR_NUM_THREADS",
)
#: The paper's closed-loop scenarios (Figs 7, 8, 9, 10-11) by their :mod:`cmdlib.scenarios` names.
PAPER_SCENARIOS = ("step-y", "step-x", "disturbance-vy", "figure8")
#: Horizons of the full benchmark.
PAPER_N_C = (5, 10, 15, 20, 28, 40)
#: The paper's worst-case execution times (qpOASES, i7-4720HQ), s, by n_c (Section IV).
PAPER_T_EXEC_S = {10: 3e-3, 28: 6.4e-3}
#: The scenario each of the paper's figures was measured on: Fig. 7 (n_c = 10) and the
#: figure-of-8 of Fig. 10 (the only run at n_c = 28).
PAPER_T_EXEC_SCENARIO = {10: "step-y", 28: "figure8"}
#: Targets for the worst-case control step with the default backend, s, by n_c (issue 5).
TARGET_STEP_S = {10: 0.3e-3, 28: 1.0e-3}
#: Target for the MAS construction at n_c = 10, s.
TARGET_MAS_S = 2.0
#: The robot's control loop period, s (Section V: "a typical control update rate of 10 ms").
LOOP_BUDGET_S = 10e-3
#: Keys every record of :attr:`BenchmarkReport.records` has (outside checks read them).
RECORD_KEYS = ("scenario", "nc", "backend", "median_ms", "p99_ms", "max_ms")

_ENV_CHILD = "CMDLIB_BENCH_PINNED"
_REPORT_DIR = Path(__file__).resolve().parent.parent / "data" / "benchmarks"
_SCHEMA = "cmdlib-bench/1"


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
        :mod:`cmdlib.scenarios` names (default :data:`PAPER_SCENARIOS`).
    n_c : tuple of int
        Horizons (``n_c = n_r``, see :func:`cmdlib.scenarios.scenario_settings`).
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
        Also time the one-off costs (:func:`time_one_off`).
    model_cold : bool
        Include the cold symbolic model derivation (a fresh process) in the one-off costs.
    design_n_c : tuple of int or None
        Horizons whose design / MAS is timed from scratch (``None``: all of ``n_c``).
    feasibility : bool
        Include the section computations of :mod:`cmdlib.feasibility` in the one-off costs.
    feasibility_n_c : tuple of int or None
        Their horizons (``None``: the figures' own, ``cmdlib.feasibility.FIGURE_N_C``).
    skip_qp_in_mas : bool
        The controller's option of the same name (default True, its default): no QP is solved
        while the state is in the MAS.  False times the QP at every step.
    """

    name: str = "full"
    scenarios: tuple = PAPER_SCENARIOS
    n_c: tuple = PAPER_N_C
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

    def __post_init__(self):
        from cmdlib.qp import BACKENDS
        from cmdlib.scenarios import scenario_names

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
        for key in ("one_off", "model_cold", "feasibility", "skip_qp_in_mas"):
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
        return {f.name: _jsonable(getattr(self, f.name)) for f in dataclasses.fields(self)}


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
# Machine
# ---------------------------------------------------------------------------
_OPENBLAS_PREFIXES = ("scipy_openblas_", "openblas_")
_OPENBLAS_SUFFIXES = ("64_", "")


def _openblas_functions(action: str) -> dict:
    """``{library file name: ctypes function}`` for ``<prefix><action>_num_threads<suffix>``."""
    import ctypes

    out = {}
    try:
        with open("/proc/self/maps") as fh:
            libs = sorted({line.split()[-1] for line in fh if "openblas" in line.lower() and "/" in line})
    except OSError:
        return out
    for path in libs:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for prefix in _OPENBLAS_PREFIXES:
            for suffix in _OPENBLAS_SUFFIXES:
                fn = getattr(lib, f"{prefix}{action}_num_threads{suffix}", None)
                if fn is not None:
                    out.setdefault(Path(path).name, fn)
    return out


class single_blas_thread:
    """Context manager: every OpenBLAS library loaded in this process runs one thread.

    Calls ``*_set_num_threads(1)`` of each loaded OpenBLAS (numpy's and scipy's wheels each
    bundle one) through :mod:`ctypes` on entry and restores the previous counts on exit; a
    library loaded later is not affected, so enter it after the imports.  This is the
    in-process counterpart of the environment variables that ``python -m cmdlib bench``
    sets before numpy is imported (threadpoolctl is not a dependency).
    """

    def __enter__(self):
        import ctypes

        self._saved = {}
        getters = _openblas_functions("get")
        for name, fn in _openblas_functions("set").items():
            if name in getters:
                getters[name].restype = ctypes.c_int
                self._saved[name] = (fn, int(getters[name]()))
            fn.argtypes = [ctypes.c_int]
            fn(1)
        return self

    def __exit__(self, *exc):
        for fn, n in self._saved.values():
            fn(n)
        return False


def blas_threads() -> dict[str, int]:
    """Thread counts in force in the OpenBLAS libraries loaded into this process.

    Reads ``/proc/self/maps`` for loaded ``*openblas*`` shared objects and calls their
    ``*_get_num_threads`` function through :mod:`ctypes` (numpy's and scipy's wheels each
    bundle one, with prefixed symbol names).

    Returns
    -------
    dict
        File name of each library -> thread count (empty if none could be queried).
    """
    import ctypes

    out: dict[str, int] = {}
    for name, fn in _openblas_functions("get").items():
        fn.restype = ctypes.c_int
        out[name] = int(fn())
    return out


def blas_pinned_by_environment() -> bool:
    """True if every variable of :data:`BLAS_THREAD_VARS` is ``"1"`` in this environment.

    When they were inherited at process start (as ``python -m cmdlib bench`` arranges), they
    were in force before numpy was imported.
    """
    return all(os.environ.get(v) == "1" for v in BLAS_THREAD_VARS)


def _cpuinfo() -> dict:
    """First processor's ``model name``, ``cpu MHz``, ``cache size`` and whether it is a VM."""
    out: dict[str, Any] = {}
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if not line.strip():
                    break
                key, _, value = line.partition(":")
                key = key.strip().lower()
                if key in ("model name", "cpu mhz", "cache size"):
                    out[key.replace(" ", "_")] = value.strip()
                elif key == "flags":
                    out["hypervisor"] = "hypervisor" in value.split()
    except OSError:
        pass
    return out


def _cpu_model() -> str:
    return _cpuinfo().get("model_name") or platform.processor() or platform.machine()


def _version(module: str) -> str | None:
    from importlib import metadata

    try:
        return metadata.version(module)
    except metadata.PackageNotFoundError:
        return None


def _git_commit() -> str | None:
    try:
        proc = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent,
                              capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    if proc.returncode != 0:
        return None
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                           cwd=Path(__file__).resolve().parent, capture_output=True, text=True, timeout=10)
    return proc.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def machine_info() -> dict:
    """The machine and software the benchmark ran on.

    Returns
    -------
    dict
        ``cpu_model`` and ``cpuinfo`` (``/proc/cpuinfo``: MHz, cache, hypervisor), ``logical_cpus``, ``usable_cpus`` (affinity),
        ``platform``, ``python``, ``libraries`` (versions of numpy, scipy, daqp, clarabel,
        cvxpy, control, highspy, sympy, cmdlib), ``blas`` (numpy's BLAS name and version),
        ``blas_threads`` (:func:`blas_threads`), ``blas_env`` (the variables of
        :data:`BLAS_THREAD_VARS`), ``blas_pinned_by_environment``, ``threadpoolctl``
        (installed or not), ``load_average`` (1, 5, 15 min) and ``git_commit``.
    """
    import importlib.util

    try:
        cfg = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
        blas = {"name": cfg.get("name"), "version": cfg.get("version")}
    except Exception:  # numpy without the dict config
        blas = {}
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    libs = ("numpy", "scipy", "daqp", "clarabel", "cvxpy", "control", "highspy", "sympy", "cmdlib")
    return {
        "cpu_model": _cpu_model(),
        "cpuinfo": _cpuinfo(),
        "logical_cpus": os.cpu_count(),
        "usable_cpus": usable,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "python_implementation": platform.python_implementation(),
        "libraries": {name: _version(name) for name in libs},
        "blas": blas,
        "blas_threads": blas_threads(),
        "blas_env": {v: os.environ.get(v) for v in BLAS_THREAD_VARS},
        "blas_pinned_by_environment": blas_pinned_by_environment(),
        "threadpoolctl": importlib.util.find_spec("threadpoolctl") is not None,
        "load_average": list(os.getloadavg()),
        "git_commit": _git_commit(),
    }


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


def _previews(name: str, design, N: int) -> list[np.ndarray]:
    """The preview windows the closed loop of ``name`` gave the controller at steps 0..N-1."""
    from cmdlib.scenarios import get_scenario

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
           repeats: int, *, every_step: bool, skip_qp_in_mas: bool = True) -> BackendTiming:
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

    Returns
    -------
    BackendTiming
    """
    from cmdlib.controller import DualModeMPC

    steps = np.asarray(steps, dtype=int)
    n = steps.size
    controller = DualModeMPC(design, backend=backend, skip_qp_in_mas=skip_qp_in_mas)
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


def time_case(scenario: str, design, config: BenchConfig, log: Callable[[str], None] | None = None) -> BenchCase:
    """Run the DAQP closed loop of ``scenario`` and time every backend on its states.

    Parameters
    ----------
    scenario : str
        Scenario name.
    design : ControllerDesign
        Design made with :func:`cmdlib.scenarios.scenario_settings` of the scenario.
    config : BenchConfig
    log : callable, optional
        Receives progress lines.

    Returns
    -------
    BenchCase
    """
    from cmdlib.scenarios import run_scenario

    log = log or (lambda s: None)
    n_c = design.settings.n_c
    closed = run_scenario(scenario, n_c=n_c, design=design, backend=DEFAULT_BACKEND, plant=config.plant)
    N = closed.n_samples if config.max_steps is None else min(closed.n_samples, config.max_steps)
    X = np.asarray(closed.x)
    previews = _previews(scenario, design, N)
    all_steps = np.arange(N)
    timings: dict[str, BackendTiming] = {}
    order = [b for b in config.backends if b in config.every_step_backends]
    order += [b for b in config.backends if b not in config.every_step_backends]
    if DEFAULT_BACKEND not in order:
        order.insert(0, DEFAULT_BACKEND)          # the subset needs DAQP's per-step times
    subset = None
    for backend in order:
        every = backend in config.every_step_backends
        if not every and subset is None:
            ref_times = timings[DEFAULT_BACKEND].per_step if DEFAULT_BACKEND in timings \
                else np.asarray(closed.step_time[:N])
            qp_steps = timings[DEFAULT_BACKEND].steps[timings[DEFAULT_BACKEND].qp_solved] \
                if DEFAULT_BACKEND in timings else None
            subset = subset_steps(closed, previews, ref_times, stride=config.stride,
                                  n_peak=config.n_peak_steps, n_steps=N, candidates=qp_steps)
        steps = all_steps if every else subset
        tic = time.perf_counter()
        timings[backend] = replay(design, backend, X, previews, steps,
                                  config.repeats if every else config.subset_repeats, every_step=every,
                                  skip_qp_in_mas=config.skip_qp_in_mas)
        log(f"  {scenario} n_c={n_c} {backend}: {steps.size} steps x "
            f"{config.repeats if every else config.subset_repeats} in {time.perf_counter() - tic:.1f} s")
    if DEFAULT_BACKEND not in config.backends:
        timings.pop(DEFAULT_BACKEND)
    if subset is None:
        subset = subset_steps(closed, previews, np.asarray(closed.step_time[:N]), stride=config.stride,
                              n_peak=config.n_peak_steps, n_steps=N)
    return BenchCase(scenario=scenario, n_c=n_c, closed_loop=closed, timings=timings,
                     n_w=int(design.n_w), m=int(design.t.shape[0]), subset=subset)


# ---------------------------------------------------------------------------
# Statistics
# ---------------------------------------------------------------------------
def _ms(v: float) -> float:
    return float(1e3 * v)


def _stats(times: np.ndarray) -> tuple[float, float, float]:
    return float(np.median(times)), float(np.percentile(times, 99)), float(np.max(times))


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
    base_t = None if base is None else base.per_step
    closed = case.closed_loop
    out = []
    for name, tm in case.timings.items():
        t = tm.per_step
        med, p99, mx = _stats(t)
        tq = t[tm.qp_solved]
        raw = tm.step_time.ravel()
        k_peak = int(tm.steps[int(np.argmax(t))])
        rec = {
            "scenario": case.scenario,
            "nc": case.n_c,
            "backend": name,
            "median_ms": _ms(med),
            "p99_ms": _ms(p99),
            "max_ms": _ms(mx),
            "p99_raw_ms": _ms(np.percentile(raw, 99)),
            "max_raw_ms": _ms(raw.max()),
            "mean_ms": _ms(t.mean()),
            "step0_ms": _ms(t[0]) if tm.steps[0] == 0 else None,
            "max_after_step0_ms": _ms(t[tm.steps > 0].max()) if np.any(tm.steps > 0) else None,
            "solve_median_ms": _ms(np.median(tm.per_step_solve)),
            "solve_max_ms": _ms(tm.per_step_solve.max()),
            "n_qp_steps": int(tq.size),
            "qp_median_ms": _ms(np.median(tq)) if tq.size else None,
            "qp_p99_ms": _ms(np.percentile(tq, 99)) if tq.size else None,
            "iterations_mean": float(tm.iterations.mean()),
            "iterations_max": int(tm.iterations.max()),
            "steps": "all" if tm.every_step else "subset",
            "n_timed": int(tm.steps.size),
            "n_steps": int(closed.n_samples),
            "repeats": int(tm.step_time.shape[0]),
            "peak_step": k_peak,
            "peak_t_s": float(closed.t[k_peak]),
            "n_failed": int(np.count_nonzero(~tm.success)),
            "max_abs_du_vs_closed_loop": float(np.max(np.abs(tm.u - closed.u[tm.steps]))),
            "n_w": case.n_w,
            "m": case.m,
        }
        if name == DEFAULT_BACKEND:
            cl = np.asarray(closed.step_time)
            c_med, c_p99, c_max = _stats(cl)
            rec.update(closed_loop_median_ms=_ms(c_med), closed_loop_p99_ms=_ms(c_p99), closed_loop_max_ms=_ms(c_max))
        if base is not None:
            # compare on the steps both timed where a QP was solved (in-MAS steps skip the
            # solver and cost the same for every backend); all common steps if there are none
            common, i_b, i_s = np.intersect1d(tm.steps, base.steps, return_indices=True)
            qp = tm.qp_solved[i_b] & base.qp_solved[i_s]
            if qp.any():
                common, i_b, i_s = common[qp], i_b[qp], i_s[qp]
            tb, ts = t[i_b], base_t[i_s]
            bq = base_t[base.qp_solved] if base.qp_solved.any() else base_t
            ratio = float(np.median(tb) / np.median(ts))
            rec.update(
                baseline=baseline,
                common_steps=int(common.size),
                ratio_to_baseline=ratio,
                ratio_to_baseline_max=float(tb.max() / ts.max()),
                speedup=1.0 / ratio,
                speedup_worst=float(base_t.max() / t.max()),
                speedup_worst_vs_median=float(np.median(bq) / t.max()),
            )
        else:
            rec.update(baseline=None, common_steps=0, ratio_to_baseline=None, ratio_to_baseline_max=None,
                       speedup=None, speedup_worst=None, speedup_worst_vs_median=None)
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
        speedup_worst_vs_median`` (as in
        :func:`case_records`), in the order met (n_c, then backend).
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
        rec = {"nc": nc, "backend": name, "scenarios": p["sc"], "steps": "pooled", "n_timed": int(t.size),
               "median_ms": _ms(med),
               "p99_ms": _ms(p99), "max_ms": _ms(mx), "max_raw_ms": _ms(np.concatenate(p["raw"]).max()),
               "iterations_max": int(np.concatenate(p["it"]).max())}
        tq = np.concatenate(p["q"])
        rec["n_qp_steps"] = int(tq.size)
        rec["qp_median_ms"] = _ms(np.median(tq)) if tq.size else None
        base = pools.get((nc, baseline))
        tb = np.concatenate(base["t"]) if base else None
        tbq = np.concatenate(base["q"]) if base else None
        rec["speedup_worst"] = float(tb.max() / mx) if base else None
        rec["speedup_worst_vs_median"] = float(np.median(tbq if tbq.size else tb) / mx) if base else None
        out.append(rec)
    return out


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
model.discretise(A, B, 0.035)
t4 = time.perf_counter()
print(json.dumps({{"import_s": t1 - t0, "derive_symbolic_s": derive, "numeric_functions_s": t3 - t2,
                  "linearise_discretise_s": t4 - t3, "total_s": t4 - t0}}))
"""


def _model_probe(cache_dir: str, cold: bool) -> dict:
    env = dict(os.environ, CMDLIB_CACHE_DIR=cache_dir)
    proc = subprocess.run([sys.executable, "-c", _MODEL_PROBE.format(cold=bool(cold))], env=env,
                          capture_output=True, text=True, timeout=1800)
    if proc.returncode != 0:
        raise RuntimeError(f"model timing subprocess failed: {proc.stderr.strip().splitlines()[-1:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _time_feasibility(n_c_values: tuple | None, log) -> dict:
    """Time the section computations of :mod:`cmdlib.feasibility` (Figs 5-6), if it exists.

    Per figure and horizon: the design (MAS from the cache when present) and the exact
    (v_y, theta_p) section through the origin and through theta_p_dot = 4 rad/s
    (:func:`cmdlib.feasibility.mcas_section`); once, the paper's grid method at Fig. 5,
    n_c = 8 (v_y from -5 to 5 m/s in 0.01 steps, two LPs per point).  Failures are recorded.
    """
    import importlib.util

    if importlib.util.find_spec("cmdlib.feasibility") is None:
        return {"available": False, "note": "cmdlib.feasibility does not exist in this tree"}
    from cmdlib import feasibility as fz
    from cmdlib.controller import design_controller

    n_c_values = tuple(fz.FIGURE_N_C) if n_c_values is None else n_c_values
    out: dict[str, Any] = {"available": True, "sections": {}, "grid": None}
    t_all = time.perf_counter()
    for fig in fz.FIGURES:
        for nc in n_c_values:
            entry: dict[str, Any] = {}
            try:
                tic = time.perf_counter()
                design = design_controller(fz.figure_settings(fig, nc))
                entry["design_s"] = time.perf_counter() - tic
                for label, through in (("origin", None), ("theta_p_dot=4", {"theta_p_dot": 4.0})):
                    tic = time.perf_counter()
                    sec = fz.mcas_section(design, through=through)
                    entry[label] = {"time_s": time.perf_counter() - tic, "n_lps": int(sec.n_lps),
                                    "converged": bool(sec.converged)}
            except Exception as exc:   # recorded, the benchmark goes on
                entry["error"] = f"{type(exc).__name__}: {exc}"
            out["sections"][f"{fig} n_c={nc}"] = entry
            log(f"  feasibility {fig} n_c={nc}: " + (entry.get("error") or ", ".join(
                f"{k} {v['time_s']:.2f} s ({v['n_lps']} LPs)" for k, v in entry.items() if isinstance(v, dict))))
    try:
        design = design_controller(fz.figure_settings("fig5", 8))
        tic = time.perf_counter()
        grid = fz.grid_section(design, np.linspace(-5.0, 5.0, 1001))
        out["grid"] = {"case": "fig5 n_c=8, 1001 v_y points", "time_s": time.perf_counter() - tic,
                       "n_lps": int(grid.n_lps)}
    except Exception as exc:
        out["grid"] = {"error": f"{type(exc).__name__}: {exc}"}
    out["total_s"] = time.perf_counter() - t_all
    return out


def time_one_off(config: BenchConfig, log: Callable[[str], None] | None = None) -> dict:
    """Time the one-off costs: model derivation, controller design / MAS, feasibility sections.

    Parameters
    ----------
    config : BenchConfig
        ``model_cold`` selects the cold derivation; ``cold_design_n_c`` the horizons whose
        design is computed from scratch.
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
        ``feasibility``: timings of :mod:`cmdlib.feasibility` or why they are missing.
    """
    from cmdlib.controller import design_controller
    from cmdlib.scenarios import scenario_settings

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
        out["design"][str(nc)] = entry
        log(f"  design n_c={nc}: " + (entry.get("error") or
                                      f"{entry['cold_s']:.2f} s cold (MAS {entry['mas_build_time_s']:.2f} s, "
                                      f"{entry['mas_rows']} rows), {entry['cached_s']:.3f} s cached"))
    out["feasibility"] = _time_feasibility(config.feasibility_n_c, log) if config.feasibility else None
    return out


# ---------------------------------------------------------------------------
# Targets
# ---------------------------------------------------------------------------
def check_targets(records: Sequence[dict], one_off: dict | None = None) -> list[dict]:
    """Compare the measurements with the targets of issue 5.

    For the default backend at n_c = 10 and 28 (worst case over the scenarios timed):
    ``max_ms`` against :data:`TARGET_STEP_S`; the factor under the paper's
    :data:`PAPER_T_EXEC_S` on the scenario it was measured on (:data:`PAPER_T_EXEC_SCENARIO`,
    target >= 10); ``speedup_worst`` against the
    baseline, worst case against worst case (target >= 50).  And the MAS construction at
    n_c = 10 (target <= 2 s).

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
        if not recs:
            continue
        worst = max(recs, key=lambda r: r["max_ms"])
        mx = worst["max_ms"]
        raw = max(r["max_raw_ms"] for r in recs)
        p99 = max(r["p99_ms"] for r in recs)
        cl = max(r.get("closed_loop_max_ms", float("nan")) for r in recs)
        per = ", ".join(f"{r['scenario']} {r['max_ms']:.3f} ({r.get('iterations_max', '?')} it.)" for r in recs)
        detail = (f"worst at {worst['scenario']} step {worst['peak_step']}; per scenario: {per}; "
                  f"p99 {p99:.3f} ms, raw max {raw:.3f} ms, in-situ closed-loop max {cl:.3f} ms")
        out.append({"target": f"worst-case step, {DEFAULT_BACKEND}, n_c={nc} (ms)", "value": mx,
                    "limit": 1e3 * limit, "met": bool(mx <= 1e3 * limit), "detail": detail})
        after = [r for r in recs if r.get("max_after_step0_ms") is not None]
        if after and any(r.get("step0_ms") is not None for r in recs):
            w = max(after, key=lambda r: r["max_after_step0_ms"])
            s0 = max(r["step0_ms"] for r in recs if r.get("step0_ms") is not None)
            out.append({"target": f"worst-case step after step 0, {DEFAULT_BACKEND}, n_c={nc} (ms)",
                        "value": w["max_after_step0_ms"], "limit": 1e3 * limit,
                        "met": bool(w["max_after_step0_ms"] <= 1e3 * limit),
                        "detail": f"step 0 (first solve of a run, from an empty working set) {s0:.3f} ms; "
                                  f"worst later step at {w['scenario']}"})
        paper_sc = PAPER_T_EXEC_SCENARIO[nc]
        same = [r for r in recs if r["scenario"] == paper_sc]
        if same:
            factor = 1e3 * PAPER_T_EXEC_S[nc] / same[0]["max_ms"]
            out.append({"target": f"factor under the paper's {1e3 * PAPER_T_EXEC_S[nc]:g} ms ({paper_sc}), n_c={nc}",
                        "value": factor, "limit": 10.0, "met": bool(factor >= 10.0),
                        "detail": f"paper's qpOASES worst case (i7-4720HQ) / this max_ms on the same scenario; "
                                  f"over all scenarios timed: {1e3 * PAPER_T_EXEC_S[nc] / mx:.1f}x"})
        sp = [r["speedup_worst"] for r in recs if r.get("speedup_worst") is not None]
        if sp:
            cons = [r["speedup_worst_vs_median"] for r in recs if r.get("speedup_worst_vs_median") is not None]
            out.append({"target": f"speedup over {BASELINE_BACKEND}, n_c={nc} (worst case vs worst case)",
                        "value": min(sp), "limit": 50.0, "met": bool(min(sp) >= 50.0),
                        "detail": "min over scenarios of baseline max / default-backend max; baseline median / "
                                  f"default-backend max: {min(cons):.0f}x; on the median: "
                                  + ", ".join(f"{r['speedup']:.0f}x" for r in recs if r.get("speedup") is not None)})
    design = (one_off or {}).get("design", {}).get("10")
    if design is not None:
        val = design.get("cold_s")
        out.append({"target": "design incl. MAS from scratch, n_c=10 (s)", "value": val, "limit": TARGET_MAS_S,
                    "met": None if val is None else bool(val <= TARGET_MAS_S),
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
        :func:`machine_info` at the start of the run.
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
        return _jsonable({
            "schema": _SCHEMA,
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
        """Write :meth:`to_dict` as JSON (parent directories created).

        Parameters
        ----------
        path : str or Path

        Returns
        -------
        Path
        """
        return _write_json(path, self.to_dict())

    def write_records(self, path) -> Path:
        """Write :attr:`records` alone, as a JSON list (the ``--json FILE`` output).

        Parameters
        ----------
        path : str or Path

        Returns
        -------
        Path
        """
        return _write_json(path, _jsonable(self.records))

    def case(self, scenario: str, n_c: int) -> BenchCase:
        """The :class:`BenchCase` of one scenario and horizon (``KeyError`` if not run)."""
        for c in self.cases:
            if c.scenario == scenario and c.n_c == n_c:
                return c
        raise KeyError(f"no case ({scenario!r}, n_c={n_c}) in this report")


def _round_floats(obj, digits: int = 5):
    """Round every float in a JSON-able structure to ``digits`` significant digits."""
    if isinstance(obj, float):
        return float(f"{obj:.{digits}g}")
    if isinstance(obj, dict):
        return {k: _round_floats(v, digits) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_round_floats(v, digits) for v in obj]
    return obj


def _dumps(obj) -> str:
    """JSON text with one line per record: lists of dicts one item a line, the rest indented."""
    def one(v):
        return json.dumps(v, allow_nan=False)

    def block(v, pad):
        if isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            return "[\n" + ",\n".join(pad + " " + one(x) for x in v) + "\n" + pad + "]"
        return json.dumps(v, indent=1, allow_nan=False).replace("\n", "\n" + pad)

    if isinstance(obj, dict):
        return "{\n" + ",\n".join(f" {json.dumps(k)}: {block(v, ' ')}" for k, v in obj.items()) + "\n}\n"
    return block(obj, "") + "\n"


def _write_json(path, obj) -> Path:
    """Write ``obj`` (floats to 5 significant digits: timings need no more) atomically."""
    text = _dumps(_round_floats(obj))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _atomic_write(path, lambda fh: fh.write(text.encode()))
    return path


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
    horizon whose design fails is recorded in ``errors`` and skipped.

    Parameters
    ----------
    config : BenchConfig, optional
    log : callable, optional
        Receives progress lines (e.g. ``print``).

    Returns
    -------
    BenchmarkReport
    """
    import scipy.linalg  # noqa: F401  (load scipy's own OpenBLAS before pinning the threads)

    config = full_config() if config is None else config
    with single_blas_thread():
        return _run_benchmark(config, log or (lambda s: None))


def _run_benchmark(config: BenchConfig, log: Callable[[str], None]) -> BenchmarkReport:
    from cmdlib.controller import design_controller
    from cmdlib.scenarios import scenario_settings

    t0 = time.perf_counter()
    created = datetime.now(timezone.utc).isoformat(timespec="seconds")
    machine = machine_info()
    load_before = list(os.getloadavg())
    log(f"cmdlib bench ({config.name}): {machine['cpu_model']}, {machine['usable_cpus']} cpus, "
        f"load {load_before[0]:.2f}, BLAS threads {machine['blas_threads']}")
    cases, records, errors = [], [], []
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
                case = time_case(scenario, design, config, log)
            except Exception as exc:
                errors.append(f"{scenario} n_c={nc}: {type(exc).__name__}: {exc}")
                log(f"{scenario} n_c={nc} FAILED: {exc}")
                continue
            cases.append(case)
            records.extend(case_records(case))
    one_off = time_one_off(config, log) if config.one_off else None
    targets = check_targets(records, one_off)
    return BenchmarkReport(
        config=config, machine=machine, records=records, pooled=pooled_records(cases), one_off=one_off,
        targets=targets, errors=errors, load_average={"before": load_before, "after": list(os.getloadavg())},
        created=created, wall_time_s=time.perf_counter() - t0, cases=tuple(cases))


# ---------------------------------------------------------------------------
# Presentation
# ---------------------------------------------------------------------------
def _fmt(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def format_table(records: Sequence[dict], *, markdown: bool = False) -> str:
    """The records as a fixed-width (or Markdown) table, grouped by scenario and n_c.

    Columns: scenario, n_c, backend, steps timed, median / p99 / max (ms), raw max (ms), the
    number of steps that solved a QP and their median (ms), max iterations, ratio of the
    median to the baseline's on the common QP steps, its inverse (speedup) and the worst-case
    speedup (baseline max / max).

    Parameters
    ----------
    records : sequence of dict
        From :func:`case_records` (or a report loaded by :func:`load_report`).
    markdown : bool
        A Markdown table (for the book) instead of plain text.

    Returns
    -------
    str
    """
    head = ["scenario", "n_c", "backend", "steps", "median ms", "p99 ms", "max ms", "raw max ms",
            "QP steps", "QP median ms", "iter max", "ratio", "speedup", "worst speedup"]
    rows = []
    for r in records:
        kind = r.get("steps")
        steps = f"all {r.get('n_timed')}" if kind == "all" else \
            f"{r.get('n_timed')}/{r.get('n_steps')}" if kind == "subset" else str(r.get("n_timed"))
        rows.append([
            r["scenario"], str(r["nc"]), r["backend"], steps, _fmt(r["median_ms"], ".3f"), _fmt(r["p99_ms"], ".3f"),
            _fmt(r["max_ms"], ".3f"), _fmt(r.get("max_raw_ms"), ".3f"), _fmt(r.get("n_qp_steps"), "d"),
            _fmt(r.get("qp_median_ms"), ".3f"), _fmt(r.get("iterations_max"), "d"),
            _fmt(r.get("ratio_to_baseline"), ".4f"),
            _fmt(r.get("speedup"), ".0f"), _fmt(r.get("speedup_worst"), ".0f"),
        ])
    if markdown:
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        lines += ["| " + " | ".join(row) + " |" for row in rows]
        return "\n".join(lines)
    widths = [max(len(h), *(len(row[j]) for row in rows)) if rows else len(h) for j, h in enumerate(head)]
    fmt_row = lambda row: "  ".join(c.rjust(w) if j >= 3 else c.ljust(w) for j, (c, w) in enumerate(zip(row, widths)))  # noqa: E731
    lines = [fmt_row(head), "  ".join("-" * w for w in widths)]
    prev = None
    for r, row in zip(records, rows):
        if prev is not None and (r["scenario"], r["nc"]) != prev:
            lines.append("")
        prev = (r["scenario"], r["nc"])
        lines.append(fmt_row(row))
    return "\n".join(lines)


def format_targets(targets: Sequence[dict], *, markdown: bool = False) -> str:
    """The targets of :func:`check_targets` as text lines or a Markdown table.

    Parameters
    ----------
    targets : sequence of dict
    markdown : bool

    Returns
    -------
    str
    """
    state = {True: "met", False: "MISSED", None: "not measured"}
    if markdown:
        lines = ["| target | measured | limit | | detail |", "|---|---|---|---|---|"]
        lines += [f"| {t['target']} | {_fmt(t['value'], '.3g')} | {t['limit']:g} | {state[t['met']]} | {t['detail']} |"
                  for t in targets]
        return "\n".join(lines)
    return "\n".join(f"  [{state[t['met']]}] {t['target']}: {_fmt(t['value'], '.3g')} (limit {t['limit']:g}); "
                     f"{t['detail']}" for t in targets)


def format_one_off(one_off: dict) -> str:
    """The one-off costs of :func:`time_one_off` as a Markdown list.

    Parameters
    ----------
    one_off : dict

    Returns
    -------
    str
    """
    lines = []
    cold, cached = one_off["model"].get("cold"), one_off["model"]["cached"]
    if cold:
        lines.append(f"- model derivation, cold (fresh process, empty cache): {cold['total_s']:.1f} s (symbolic "
                     f"{cold['derive_symbolic_s']:.1f} s, code generation and import {cold['numeric_functions_s']:.1f} s)")
    lines.append(f"- model, cached (fresh process, generated file present): {cached['total_s']:.2f} s")
    for nc, d in one_off["design"].items():
        lines.append(f"- controller design, n_c = {nc}: " + (d["error"] if "error" in d else
                     f"{d['cold_s']:.2f} s from scratch (MAS {d['mas_build_time_s']:.2f} s, {d['mas_rows']} rows, "
                     f"{d['mas_n_lps']} LPs), {d['cached_s']:.3f} s with the MAS from the cache"))
    feas = one_off.get("feasibility") or {}
    if not feas.get("available"):
        lines.append(f"- feasibility sections: {feas.get('note', 'not measured')}")
    else:
        for key, e in feas["sections"].items():
            lines.append(f"- feasibility section {key}: " + (e["error"] if "error" in e else ", ".join(
                f"{k} {v['time_s']:.2f} s ({v['n_lps']} LPs)" for k, v in e.items() if isinstance(v, dict))))
        g = feas.get("grid") or {}
        lines.append("- paper's grid method, " + (g["error"] if "error" in g else
                     f"{g['case']}: {g['time_s']:.2f} s ({g['n_lps']} LPs)"))
    return "\n".join(lines)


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
            slope, icpt = math.nan, float(np.median(t))
        out.append({"nc": nc, "m": sizes[nc][0], "n_w": sizes[nc][1], "n_steps": int(t.size), "fixed_ms": _ms(icpt),
                    "per_iteration_us": 1e6 * float(slope),
                    "median_step_ms": _ms(np.median(t)), "median_solve_ms": _ms(np.median(ts)),
                    "median_outside_solve_ms": _ms(np.median(t - ts))})
    return out


def format_iteration_cost(cost: Sequence[dict]) -> str:
    """The fits of :func:`iteration_cost` as a Markdown table.

    Parameters
    ----------
    cost : sequence of dict

    Returns
    -------
    str
    """
    lines = ["| $n_c$ | QP size $m \\times n$ | QP steps | fixed (ms) | per iteration (us) | median QP step (ms) | "
             "median solve call (ms) | median outside the solve call (ms) |", "|---|---|---|---|---|---|---|---|"]
    lines += [f"| {c['nc']} | {c['m']} x {c['n_w']} | {c['n_steps']} | {c['fixed_ms']:.3f} | "
              f"{c['per_iteration_us']:.1f} | {c['median_step_ms']:.3f} | {c['median_solve_ms']:.3f} | "
              f"{c['median_outside_solve_ms']:.3f} |" for c in cost]
    return "\n".join(lines)


def plot_iteration_cost(cases: Sequence[BenchCase], backend: str = DEFAULT_BACKEND, *, ax=None):
    """Per-step time against solver iterations (one marker per QP step), per n_c, with the fit.

    Parameters
    ----------
    cases : sequence of BenchCase
    backend : str
    ax : Axes, optional

    Returns
    -------
    cmdlib.plots.Drawn
        ``artists`` keyed by ``"n_c=<n>"``.
    """
    import matplotlib.pyplot as plt

    from cmdlib.plots import SERIES, Drawn

    if ax is None:
        _, ax = plt.subplots(figsize=(6.0, 2.8))
    fits = {r["nc"]: r for r in iteration_cost(cases, backend)}
    art = {}
    for j, nc in enumerate(fits):
        style = SERIES[j % len(SERIES)]
        tms = [c.timings[backend] for c in cases if c.n_c == nc and backend in c.timings]
        it = np.concatenate([tm.iterations[tm.qp_solved] for tm in tms])
        t = np.concatenate([tm.per_step[tm.qp_solved] for tm in tms])
        f = fits[nc]
        key = f"n_c={nc}"
        art[key] = ax.plot(it, 1e3 * t, linestyle="none", marker="o", markersize=2.5, color=style["color"],
                           label=f"$n_c = {nc}$: {f['fixed_ms']:.3f} ms + {f['per_iteration_us']:.1f} us/iteration")
        grid = np.array([0.0, float(it.max())])
        art[key] += ax.plot(grid, f["fixed_ms"] + 1e-3 * f["per_iteration_us"] * grid, **style)
    ax.set_xlabel(f"{backend} iterations")
    ax.set_ylabel("step time (ms)")
    ax.legend(loc="upper left")
    return Drawn(ax.figure, {"iterations": ax}, art)


def plot_scaling(pooled: Sequence[dict], *, ax=None):
    """Worst (line), 99th percentile (x) and median QP step (dot) time against n_c per backend.

    With the paper's qpOASES figures (stars) and the 10 ms loop (dot-dashed).

    Parameters
    ----------
    pooled : sequence of dict
        :attr:`BenchmarkReport.pooled` (or ``"pooled"`` of a loaded report).
    ax : Axes, optional

    Returns
    -------
    cmdlib.plots.Drawn
        ``artists`` keyed by backend, ``"paper"`` and ``"budget"``.
    """
    import matplotlib.pyplot as plt

    from cmdlib.plots import CONSTRAINT, SERIES, Drawn

    if ax is None:
        _, ax = plt.subplots(figsize=(6.0, 3.0))
    art = {}
    names = list(dict.fromkeys(r["backend"] for r in pooled))
    for j, name in enumerate(names):
        recs = sorted((r for r in pooled if r["backend"] == name), key=lambda r: r["nc"])
        nc = [r["nc"] for r in recs]
        style = SERIES[j % len(SERIES)]
        art[name] = ax.plot(nc, [r["max_ms"] for r in recs], marker="o", markersize=4, label=f"{name}", **style)
        art[name] += ax.plot(nc, [r["p99_ms"] for r in recs], marker="x", markersize=4, linestyle="none",
                             color=style["color"])
        art[name] += ax.plot(nc, [r["qp_median_ms"] for r in recs], marker=".", linestyle="none",
                             color=style["color"])
    art["paper"] = ax.plot(list(PAPER_T_EXEC_S), [1e3 * v for v in PAPER_T_EXEC_S.values()], "k*", markersize=9,
                           label="paper (qpOASES)")
    art["budget"] = [ax.axhline(1e3 * LOOP_BUDGET_S, **CONSTRAINT)]
    _log_time_axis(ax)
    ax.set_xlabel("$n_c$")
    ax.set_ylabel("step time (ms)")
    ax.legend(loc="upper left", ncols=2)
    return Drawn(ax.figure, {"scaling": ax}, art)


def default_report_path(config: BenchConfig) -> Path:
    """``data/benchmarks/bench-<config.name>.json`` in the repository.

    Parameters
    ----------
    config : BenchConfig

    Returns
    -------
    Path
    """
    return _REPORT_DIR / f"bench-{config.name}.json"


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
    if not isinstance(doc, dict) or doc.get("schema") != _SCHEMA:
        raise ValueError(f"{path} is not a cmdlib benchmark report (schema {_SCHEMA})")
    return doc


def latest_report(directory=None, name: str = "full") -> Path | None:
    """Path of ``bench-<name>.json`` in ``directory`` (default ``data/benchmarks``), if it exists.

    Parameters
    ----------
    directory : str or Path, optional
    name : str
        Configuration name.

    Returns
    -------
    Path or None
    """
    path = Path(_REPORT_DIR if directory is None else directory) / f"bench-{name}.json"
    return path if path.exists() else None


def _log_time_axis(ax) -> None:
    """Logarithmic y axis with plain-number labels at 1, 2, 5 per decade."""
    from matplotlib.ticker import FormatStrFormatter, LogLocator, NullFormatter

    ax.set_yscale("log")
    ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
    ax.yaxis.set_major_formatter(FormatStrFormatter("%g"))
    ax.yaxis.set_minor_formatter(NullFormatter())


def plot_step_times(case: BenchCase, *, backends: Sequence[str] | None = None, in_situ: bool = False,
                    ax=None, log_scale: bool = True):
    """Per-step control-step time along one closed loop, in ms (the t_exec panel of Fig. 7).

    Backends timed at every step are drawn as lines of their per-step time (minimum over the
    replays), subset backends as markers at their steps; optionally the in-situ time of the
    closed loop itself (one sample per step) in grey.

    Parameters
    ----------
    case : BenchCase
    backends : sequence of str, optional
        Backends to draw (default: all timed).
    in_situ : bool
        Also draw the closed loop's own ``step_time``.
    ax : Axes, optional
    log_scale : bool
        Logarithmic time axis (the backends differ by orders of magnitude).

    Returns
    -------
    cmdlib.plots.Drawn
        ``artists`` keyed by backend (and ``"in-situ"``).
    """
    import matplotlib.pyplot as plt

    from cmdlib.plots import SERIES, Drawn

    if ax is None:
        _, ax = plt.subplots(figsize=(6.0, 2.6))
    t = np.asarray(case.closed_loop.t)
    markers = ("o", "s", "^", "D")
    art = {}
    if in_situ:
        art["in-situ"] = ax.plot(t, 1e3 * np.asarray(case.closed_loop.step_time), color="0.65", linewidth=0.8,
                                 label=f"in-situ ({DEFAULT_BACKEND})")
    names = list(case.timings) if backends is None else list(backends)
    for j, name in enumerate(names):
        tm = case.timings[name]
        style = dict(SERIES[j % len(SERIES)])
        if tm.every_step:
            art[name] = ax.plot(t[tm.steps], 1e3 * tm.per_step, label=name, **style)
        else:
            style.pop("linestyle")
            art[name] = ax.plot(t[tm.steps], 1e3 * tm.per_step, linestyle="none", marker=markers[j % 4],
                                markersize=3, label=name, **style)
    if log_scale:
        _log_time_axis(ax)
    else:
        ax.set_ylim(bottom=0)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("step time (ms)")
    ax.legend(loc="upper right", ncols=2)
    return Drawn(ax.figure, {"step_time": ax}, art)


# ---------------------------------------------------------------------------
# Command line (registered by cmdlib.cli as ``python -m cmdlib bench``)
# ---------------------------------------------------------------------------
_CLI_OPTIONS = (
    # (dest, flag, kind): kind "flag" (store_true) or "list"/"value"
    ("quick", "--quick", "flag"),
    ("json", "--json", "value"),
    ("report", "--report", "value"),
    ("no_report", "--no-report", "flag"),
    ("nc", "--nc", "list"),
    ("backends", "--backends", "list"),
    ("scenarios", "--scenarios", "list"),
    ("repeats", "--repeats", "value"),
    ("stride", "--stride", "value"),
    ("max_steps", "--max-steps", "value"),
    ("plant", "--plant", "value"),
    ("no_one_off", "--no-one-off", "flag"),
    ("no_pin", "--no-pin", "flag"),
    ("no_skip_in_mas", "--no-skip-in-mas", "flag"),
)


def add_arguments(parser) -> None:
    """Declare the options of ``python -m cmdlib bench`` on an argparse parser.

    Parameters
    ----------
    parser : argparse.ArgumentParser
    """
    from cmdlib.cli import positive_int
    from cmdlib.qp import BACKENDS
    from cmdlib.scenarios import scenario_names

    parser.add_argument("--quick", action="store_true",
                        help="y step and figure-of-8 at n_c = 10, 28, all backends (< 2 min)")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE",
                        help="also write the records as a JSON list to FILE")
    parser.add_argument("--report", type=Path, default=None, metavar="FILE",
                        help="full report (default data/benchmarks/bench-<quick|full>.json)")
    parser.add_argument("--no-report", action="store_true", help="do not write the full report")
    parser.add_argument("--nc", type=positive_int, nargs="+", default=None, metavar="N",
                        help=f"horizons n_c = n_r (default {' '.join(map(str, PAPER_N_C))}; quick 10 28)")
    parser.add_argument("--backends", nargs="+", choices=BACKENDS, default=None, metavar="B",
                        help=f"QP backends (default all: {' '.join(BACKENDS)})")
    parser.add_argument("--scenarios", nargs="+", choices=scenario_names(), default=None, metavar="S",
                        help=f"scenarios (default {' '.join(PAPER_SCENARIOS)}; quick step-y figure8)")
    parser.add_argument("--repeats", type=positive_int, default=None, metavar="R",
                        help="replays of every-step backends (default 5; quick 3)")
    parser.add_argument("--stride", type=positive_int, default=None, metavar="K",
                        help="subset backends: every K-th QP step plus peaks and reference events "
                             "(default 5; quick 10)")
    parser.add_argument("--max-steps", type=positive_int, default=None, metavar="N",
                        help="time only the first N steps of each closed loop")
    parser.add_argument("--plant", choices=("nonlinear", "linear"), default=None,
                        help="plant of the replayed closed loop (default nonlinear)")
    parser.add_argument("--no-one-off", action="store_true",
                        help="skip the one-off costs (model derivation, design/MAS, feasibility)")
    parser.add_argument("--no-skip-in-mas", action="store_true",
                        help="solve the QP at every step, also where the state is in the MAS")
    parser.add_argument("--no-pin", action="store_true",
                        help="run in this process without re-executing with BLAS pinned to one thread")


def config_from_args(args) -> BenchConfig:
    """The :class:`BenchConfig` selected by parsed ``bench`` options.

    Parameters
    ----------
    args : argparse.Namespace

    Returns
    -------
    BenchConfig
    """
    base = quick_config() if args.quick else full_config()
    over: dict[str, Any] = {}
    for dest, key in (("nc", "n_c"), ("backends", "backends"), ("scenarios", "scenarios"), ("repeats", "repeats"),
                      ("stride", "stride"), ("max_steps", "max_steps"), ("plant", "plant")):
        value = getattr(args, dest, None)
        if value is not None:
            over[key] = tuple(value) if isinstance(value, list) else value
    if "n_c" in over and base.design_n_c is not None:
        over["design_n_c"] = tuple(n for n in base.design_n_c if n in over["n_c"]) or None
    if args.no_one_off:
        over["one_off"] = False
    if getattr(args, "no_skip_in_mas", False):
        over["skip_qp_in_mas"] = False
    return dataclasses.replace(base, **over) if over else base


def _argv(args) -> list[str]:
    argv = []
    for dest, flag, kind in _CLI_OPTIONS:
        value = getattr(args, dest, None)
        if kind == "flag":
            if value:
                argv.append(flag)
        elif value is not None:
            argv.append(flag)
            argv.extend(str(v) for v in value) if kind == "list" else argv.append(str(value))
    return argv


def run_cli(args) -> int:
    """Runner of ``python -m cmdlib bench`` (see :func:`add_arguments`).

    Unless ``--no-pin`` is given or the BLAS variables are already 1, re-executes
    ``python -m cmdlib bench`` with :data:`BLAS_THREAD_VARS` set to 1 and returns its exit
    status.  Otherwise runs :func:`run_benchmark`, prints the table, the targets and the
    one-off costs, writes the report (and ``--json FILE``).

    Parameters
    ----------
    args : argparse.Namespace

    Returns
    -------
    int
        0, or 1 if a case failed or a solve failed.
    """
    if not args.no_pin and not blas_pinned_by_environment():
        env = dict(os.environ, **{v: "1" for v in BLAS_THREAD_VARS}, **{_ENV_CHILD: "1"})
        proc = subprocess.run([sys.executable, "-m", "cmdlib", "bench", *_argv(args)], env=env)
        return proc.returncode
    config = config_from_args(args)
    report = run_benchmark(config, log=lambda s: print(s, file=sys.stderr, flush=True))
    print(format_table(report.records))
    if report.pooled:
        print("\nPooled over scenarios (per n_c and backend):")
        print(format_table([dict(r, scenario="all", nc=r["nc"]) for r in report.pooled]))
    if report.targets:
        print("\nTargets (issue 5):")
        print(format_targets(report.targets))
    if report.one_off:
        print("\nOne-off costs:")
        print(json.dumps(_jsonable(report.one_off), indent=1))
    la = report.load_average
    print(f"\nload average before {la['before'][0]:.2f}, after {la['after'][0]:.2f} (1 min); "
          f"BLAS threads {report.machine['blas_threads']}; wall time {report.wall_time_s:.1f} s")
    if not args.no_report:
        path = report.write(args.report or default_report_path(config))
        print(f"wrote {path}")
    if args.json is not None:
        print(f"wrote {report.write_records(args.json)}")
    failed = report.errors or any(r["n_failed"] for r in report.records)
    for e in report.errors:
        print(f"cmdlib bench: error: {e}", file=sys.stderr)
    return 1 if failed else 0
