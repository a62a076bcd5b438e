"""Sweeps and the Monte Carlo on a real Dask cluster (``distributed.LocalCluster``, two worker
processes): the same results as the serial run, bit for bit, also when a worker dies mid-sweep.

One cluster serves the module (started by :func:`cmdlib.analysis.executors.make_executor`);
the computations are real but small (coarse MCAS sections, 0.3 s Monte Carlo runs).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import signal
import time
from pathlib import Path

import distributed
import numpy as np
import pytest

from cmdlib import cache as cmdlib_cache
from cmdlib import cli
from cmdlib.analysis import executors
from cmdlib.analysis.executors import DaskExecutor, SchedulerError, make_executor
from cmdlib.analysis.campaign import RunRecord, run_case
from cmdlib.analysis.montecarlo import MonteCarloCase, monte_carlo
from cmdlib.analysis.sections import SectionSpec, compute_section
from cmdlib.analysis.sweep import SweepItemError, run_sweep
from cmdlib.controller import fig5_settings, fig6_settings

#: Coarse sections (tolerance 1e-2): a real design and MCAS section each, about a second.
SPECS = [SectionSpec(fig5_settings(1), tol=1e-2), SectionSpec(fig5_settings(2), tol=1e-2),
         SectionSpec(fig6_settings(2), tol=1e-2)]
#: Short Monte Carlo runs with parameter mismatch and noise.
SHORT = {"duration": 0.3}


@pytest.fixture(scope="module")
def cluster():
    """A DaskExecutor on a local cluster of two single-threaded worker processes."""
    with make_executor("local", workers=2) as executor:
        assert isinstance(executor.client, distributed.Client)
        executor.client.wait_for_workers(2)
        yield executor


def same(a, b, where="value"):
    """Assert ``a`` and ``b`` are equal bit for bit, field by field (wall-clock times excepted)."""
    assert type(a) is type(b), where
    if isinstance(a, RunRecord):
        assert a == b, where    # every figure but the wall time, NaN equal to NaN
    elif dataclasses.is_dataclass(a):
        for f in dataclasses.fields(a):
            if not f.name.endswith("time_s"):
                same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"), where
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b), where
        for i, (u, v) in enumerate(zip(a, b)):
            same(u, v, f"{where}[{i}]")
    elif isinstance(a, dict):
        assert list(a) == list(b), where
        for k in a:
            same(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, float) and math.isnan(a):
        assert math.isnan(b), where
    else:
        assert a == b, where


def kill_worker_once(item):
    """Run a Monte Carlo case; the first time the marker file is missing, kill this worker instead."""
    case, marker = item
    if marker and not Path(marker).exists():
        Path(marker).touch()
        os.kill(os.getpid(), signal.SIGKILL)
    return run_case(case)


def fail_on_three(x):
    """Raise for the item 3."""
    if x == 3:
        raise ArithmeticError("three is not allowed")
    return x


def test_a_section_sweep_on_dask_equals_the_serial_one_and_is_cached_by_the_caller(cluster, tmp_path):
    serial = run_sweep(compute_section, SPECS, max_workers=1, progress=False)
    dask = run_sweep(compute_section, SPECS, executor=cluster, progress=False, cache_namespace="t-dask",
                     cache_root=tmp_path)
    assert serial.executor == "serial" and dask.executor == "dask-local(2)" and dask.n_computed == len(SPECS)
    same(list(dask), list(serial))
    assert len(list((tmp_path / "t-dask").glob("*.cache"))) == len(SPECS)
    again = run_sweep(compute_section, SPECS, max_workers=1, progress=False, cache_namespace="t-dask",
                      cache_root=tmp_path)
    assert all(again.from_cache) and again.n_computed == 0
    same(list(again), list(serial))
    bare = run_sweep(compute_section, SPECS[:2], executor=cluster.client, progress=False)  # a plain Client
    assert bare.executor == "Client"
    same(list(bare), list(serial)[:2])


def test_a_monte_carlo_on_a_scheduler_address_equals_the_serial_one(cluster):
    address = cluster.client.scheduler.address
    serial = monte_carlo((0.0, 20.0), 1, noise_scales=(1.0, 3.0), max_workers=1, progress=False, cache=False, **SHORT)
    with make_executor(address) as remote:
        assert isinstance(remote, DaskExecutor) and remote.check_workers() == 2
        dask = monte_carlo((0.0, 20.0), 1, noise_scales=(1.0, 3.0), executor=remote, progress=False, cache=False,
                           **SHORT)
    assert dask.executor == f"dask({address})" and len(dask.results) == 4
    same(dask.results, serial.results)
    assert dask.table() == serial.table()


def test_an_item_failing_on_a_worker_names_the_item_and_keeps_the_others(cluster, tmp_path):
    with pytest.raises(SweepItemError, match=r"item 2 \(3\) .*three is not allowed") as info:
        run_sweep(fail_on_three, [1, 2, 3], executor=cluster, progress=False, cache_namespace="t-fail",
                  cache_root=tmp_path)
    assert isinstance(info.value.__cause__, ArithmeticError)
    again = run_sweep(fail_on_three, [1, 2], max_workers=1, progress=False, cache_namespace="t-fail",
                      cache_root=tmp_path)
    assert list(again) == [1, 2]


def test_workers_running_other_code_are_refused(cluster, monkeypatch):
    # os.getenv with the true version as default: the workers (spawned before the variable is set)
    # report it, this process the fake one; a partial of os.getenv pickles without this module
    monkeypatch.setattr(cmdlib_cache, "package_version",
                        functools.partial(os.getenv, "CMDLIB_TEST_FAKE_VERSION", cmdlib_cache.package_version()))
    monkeypatch.setenv("CMDLIB_TEST_FAKE_VERSION", "src-0123456789abcdef")  # this process only
    with pytest.raises(SchedulerError, match="run another version of cmdlib"):
        DaskExecutor(cluster.client).check_workers()


def test_a_sweep_survives_a_worker_killed_mid_sweep(cluster, tmp_path):
    # the last test on the cluster: the restarted worker never has to import this module
    client = cluster.client
    cases = [MonteCarloCase(mismatch_percent=10.0, seed=s, **SHORT) for s in range(4)]
    marker = tmp_path / "killed"
    items = [(case, str(marker) if i == 1 else "") for i, case in enumerate(cases)]
    pids = set(client.run(os.getpid).values())
    swept = run_sweep(kill_worker_once, items, executor=cluster, progress=False, cache_namespace="t-kill",
                      cache_root=tmp_path)
    assert marker.exists(), "no worker was killed"
    assert swept.n_computed == len(items) and not any(swept.from_cache)
    same(list(swept), [run_case(c) for c in cases])
    client.wait_for_workers(2, timeout=60)  # the nanny restarted the killed worker
    assert set(client.run(os.getpid).values()) != pids
    again = run_sweep(kill_worker_once, items, max_workers=1, progress=False, cache_namespace="t-kill",
                      cache_root=tmp_path)
    assert all(again.from_cache)


def test_an_unreachable_scheduler_is_one_clear_error(capsys):
    t0 = time.perf_counter()
    with pytest.raises(SchedulerError, match=r"^cannot reach the Dask scheduler at tcp://127.0.0.1:1: "):
        with make_executor("127.0.0.1:1", connect_timeout=2):
            pass
    assert cli.main(["cache", "rebuild", "--scheduler", "tcp://127.0.0.1:1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("cmdlib cache: error: cannot reach the Dask scheduler at tcp://127.0.0.1:1")
    assert err.count("\n") == 1, err
    assert time.perf_counter() - t0 < 10
