"""The machine a benchmark runs on: BLAS thread pinning and probes of CPU, libraries and git.

The workbench's matrices are small, so a multi-threaded BLAS only adds contention; the
benchmark of :mod:`cmdlib.analysis.timing` runs with BLAS pinned to one thread.  Two ways:

* the environment variables of :data:`BLAS_THREAD_VARS` set to 1 before numpy is imported
  (``python -m cmdlib bench`` re-executes itself so; :func:`blas_pinned_by_environment`);
* :class:`single_blas_thread`, which sets every OpenBLAS already loaded in the process to one
  thread through :mod:`ctypes` (threadpoolctl is not a dependency).

:func:`blas_threads` reads back the thread counts in force; :func:`machine_info` records
them with the CPU, the library versions, the load average and the git commit.
"""

from __future__ import annotations

import importlib.util
import os
import platform
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from cmdlib.blas import blas_threads, single_blas_thread

__all__ = ["BLAS_THREAD_VARS", "single_blas_thread", "blas_threads", "blas_pinned_by_environment",
           "machine_info", "cpuinfo", "cpu_model", "git_commit"]

#: Environment variables set to 1 to pin BLAS / OpenMP to one thread.
BLAS_THREAD_VARS = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "BLIS_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
    "NUMEXPR_NUM_THREADS",
)
#: Libraries whose versions :func:`machine_info` records.
LIBRARIES = ("numpy", "scipy", "daqp", "clarabel", "cvxpy", "control", "highspy", "sympy", "cmdlib")

def blas_pinned_by_environment() -> bool:
    """True if every variable of :data:`BLAS_THREAD_VARS` is ``"1"`` in this environment.

    When they were inherited at process start (as ``python -m cmdlib bench`` arranges), they
    were in force before numpy was imported.
    """
    return all(os.environ.get(v) == "1" for v in BLAS_THREAD_VARS)


def cpuinfo() -> dict:
    """First processor's ``model name``, ``cpu MHz``, ``cache size`` and whether it is a VM.

    Returns
    -------
    dict
        Keys ``model_name``, ``cpu_mhz``, ``cache_size`` (strings as ``/proc/cpuinfo`` prints
        them) and ``hypervisor`` (bool), those found; empty where ``/proc/cpuinfo`` is missing.
    """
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


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``, else :func:`platform.processor` or the machine type)."""
    return cpuinfo().get("model_name") or platform.processor() or platform.machine()


def _version(distribution: str) -> str | None:
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return None


def git_commit() -> str | None:
    """The checked-out commit of the repository holding this package, ``+dirty`` if modified.

    Returns
    -------
    str or None
        None outside a git checkout (or without git).
    """
    here = Path(__file__).resolve().parent
    try:
        proc = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    if proc.returncode != 0:
        return None
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                           capture_output=True, text=True, timeout=10)
    return proc.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def _numpy_blas() -> dict:
    try:
        cfg = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
    except Exception:  # numpy without the dict config
        return {}
    return {"name": cfg.get("name"), "version": cfg.get("version")}


def machine_info() -> dict:
    """The machine and software the benchmark ran on.

    Returns
    -------
    dict
        ``cpu_model`` and ``cpuinfo`` (``/proc/cpuinfo``: MHz, cache, hypervisor),
        ``logical_cpus``, ``usable_cpus`` (affinity), ``platform``, ``python``,
        ``python_implementation``, ``libraries`` (versions of :data:`LIBRARIES`), ``blas``
        (numpy's BLAS name and version), ``blas_threads`` (:func:`blas_threads`), ``blas_env``
        (the variables of :data:`BLAS_THREAD_VARS`), ``blas_pinned_by_environment``,
        ``threadpoolctl`` (installed or not), ``load_average`` (1, 5, 15 min) and
        ``git_commit``.
    """
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    return {
        "cpu_model": cpu_model(),
        "cpuinfo": cpuinfo(),
        "logical_cpus": os.cpu_count(),
        "usable_cpus": usable,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "python_implementation": platform.python_implementation(),
        "libraries": {name: _version(name) for name in LIBRARIES},
        "blas": _numpy_blas(),
        "blas_threads": blas_threads(),
        "blas_env": {v: os.environ.get(v) for v in BLAS_THREAD_VARS},
        "blas_pinned_by_environment": blas_pinned_by_environment(),
        "threadpoolctl": importlib.util.find_spec("threadpoolctl") is not None,
        "load_average": list(os.getloadavg()),
        "git_commit": git_commit(),
    }
