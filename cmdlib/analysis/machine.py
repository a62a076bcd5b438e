"""The machine a benchmark runs on: BLAS pinned to one thread, the CPU, the libraries and the git commit.

The matrices are small, so a multi-threaded BLAS only adds contention: ``bench`` re-executes
itself with :data:`BLAS_THREAD_VARS` at 1 and runs under :class:`cmdlib.blas.single_blas_thread`.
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

__all__ = ["BLAS_THREAD_VARS", "single_blas_thread", "blas_threads", "blas_pinned_by_environment", "machine_info"]

#: Environment variables set to 1 to pin BLAS / OpenMP to one thread.
BLAS_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS",
                    "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")
#: Libraries whose versions :func:`machine_info` records.
LIBRARIES = ("numpy", "scipy", "daqp", "clarabel", "cvxpy", "control", "highspy", "sympy", "cmdlib")


def blas_pinned_by_environment() -> bool:
    """True if every variable of :data:`BLAS_THREAD_VARS` is ``"1"`` (in force before numpy was imported)."""
    return all(os.environ.get(v) == "1" for v in BLAS_THREAD_VARS)


def _cpuinfo() -> dict:
    """``model_name``, ``cpu_mhz``, ``cache_size`` and ``hypervisor`` of the first processor (/proc/cpuinfo)."""
    out: dict[str, Any] = {}
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if not line.strip():
                    break
                key, _, value = (s.strip() for s in line.partition(":"))
                if key.lower() in ("model name", "cpu mhz", "cache size"):
                    out[key.lower().replace(" ", "_")] = value
                elif key.lower() == "flags":
                    out["hypervisor"] = "hypervisor" in value.split()
    except OSError:
        pass
    return out


def _run_git(*args: str) -> str | None:
    try:
        proc = subprocess.run(["git", *args], cwd=Path(__file__).parent, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return proc.stdout.strip() if proc.returncode == 0 else None


def _version(distribution: str) -> str | None:
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return None


def machine_info() -> dict:
    """The machine and software a benchmark runs on: CPU, cores, libraries (:data:`LIBRARIES`), BLAS
    threads in force, load average, git commit (``+dirty`` if modified), as a JSON-able dict."""
    info = _cpuinfo()
    try:
        blas = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
        blas = {"name": blas.get("name"), "version": blas.get("version")}
    except Exception:  # numpy without the dict config
        blas = {}
    commit = _run_git("rev-parse", "HEAD")
    if commit is not None and _run_git("status", "--porcelain", "--untracked-files=no"):
        commit += "+dirty"
    return {
        "cpu_model": info.get("model_name") or platform.processor() or platform.machine(), "cpuinfo": info,
        "logical_cpus": os.cpu_count(),
        "usable_cpus": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "platform": platform.platform(), "python": platform.python_version(),
        "python_implementation": platform.python_implementation(),
        "libraries": {name: _version(name) for name in LIBRARIES}, "blas": blas, "blas_threads": blas_threads(),
        "blas_env": {v: os.environ.get(v) for v in BLAS_THREAD_VARS},
        "blas_pinned_by_environment": blas_pinned_by_environment(),
        "threadpoolctl": importlib.util.find_spec("threadpoolctl") is not None,
        "load_average": list(os.getloadavg()), "git_commit": commit}
