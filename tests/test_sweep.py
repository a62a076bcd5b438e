"""Tests of :mod:`cmdlib.analysis.sweep` and :mod:`cmdlib.analysis.executors`: order, executors,
caching, cache keys and the ``--scheduler`` / ``--workers`` options (the Dask engine itself:
tests/test_dask.py)."""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import os
import sys
import time
import types

import numpy as np
import pytest

from cmdlib import cli
from cmdlib.analysis import executors
from cmdlib.analysis.executors import (DaskExecutor, Engine, ProcessPool, SchedulerError, SerialExecutor,
                                       make_executor, resolve_engine)
from cmdlib.analysis.sweep import SweepItemError, function_name, run_sweep
from cmdlib.cache import cache_key, package_version, source_version
from cmdlib.cli.common import CLIError, add_executor_arguments, executor_from_args
from cmdlib.controller import ControllerSettings, Limits


@pytest.fixture(autouse=True)
def _no_default_scheduler(monkeypatch):
    """Every test starts without $CMDLIB_SCHEDULER (a test that needs it sets it)."""
    monkeypatch.delenv(executors.ENV_SCHEDULER, raising=False)

CALLS: list = []


def seeded_work(settings):
    """A pure function of its settings: a seeded random draw and a small linear solve."""
    seed, n = settings
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((n, n)) + n * np.eye(n)
    return {"x": np.linalg.solve(M, np.arange(n, dtype=float)), "seed": np.array(seed)}


def counted(settings):
    CALLS.append(settings)
    return settings * 2


def failing(settings):
    if settings == 3:
        raise ZeroDivisionError("item three")
    return settings


class SubmitOnly:
    """The smallest executor interface (what dask.distributed.Client offers): submit -> result()."""

    def __init__(self):
        self.submitted = 0

    def submit(self, fn, arg):
        self.submitted += 1
        fut = concurrent.futures.Future()
        fut.set_result(fn(arg))
        return fut


ITEMS = [(s, n) for s, n in ((3, 4), (1, 6), (7, 2), (2, 5), (5, 3))]


def _same(a, b):
    assert len(a) == len(b)
    for u, v in zip(a, b):
        assert u.keys() == v.keys()
        for k in u:
            np.testing.assert_array_equal(u[k], v[k])


def test_serial_and_process_pool_give_identical_results_in_input_order(tmp_path):
    serial = run_sweep(seeded_work, ITEMS, max_workers=1, progress=False)
    pooled = run_sweep(seeded_work, ITEMS, max_workers=2, progress=False)
    assert serial.executor == "serial" and pooled.executor.startswith("process-pool")
    _same(list(serial), list(pooled))
    direct = [seeded_work(s) for s in ITEMS]
    _same(list(serial), direct)
    assert [int(v["seed"]) for v in pooled] == [s for s, _ in ITEMS]


def test_external_executors_work_unchanged():
    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        threaded = run_sweep(seeded_work, ITEMS, executor=pool, progress=False)
    ex = SubmitOnly()
    minimal = run_sweep(seeded_work, ITEMS, executor=ex, progress=False)
    assert ex.submitted == len(ITEMS)
    _same(list(threaded), list(minimal))
    assert minimal.executor == "SubmitOnly"


def test_results_are_cached_and_reused(tmp_path):
    CALLS.clear()
    first = run_sweep(counted, [1, 2, 3, 2], max_workers=1, progress=False, cache_namespace="t-sweep",
                      cache_root=tmp_path)
    assert list(first) == [2, 4, 6, 4]
    assert CALLS == [1, 2, 3]  # the duplicate is computed once
    assert first.n_computed == 3 and not any(first.from_cache)
    second = run_sweep(counted, [3, 1, 4], max_workers=1, progress=False, cache_namespace="t-sweep",
                       cache_root=tmp_path)
    assert list(second) == [6, 2, 8]
    assert second.from_cache == (True, True, False)
    assert CALLS == [1, 2, 3, 4]
    third = run_sweep(counted, [1], max_workers=1, progress=False, cache_namespace="t-sweep",
                      cache_root=tmp_path, refresh=True)
    assert third.from_cache == (False,) and CALLS[-1] == 1
    other_version = run_sweep(counted, [1], max_workers=1, progress=False, cache_namespace="t-sweep",
                              cache_root=tmp_path, version="other")
    assert other_version.from_cache == (False,)


def test_pool_results_are_cached_by_the_caller(tmp_path):
    run_sweep(seeded_work, ITEMS, max_workers=2, progress=False, cache_namespace="t-pool", cache_root=tmp_path)
    again = run_sweep(seeded_work, ITEMS, max_workers=2, progress=False, cache_namespace="t-pool",
                      cache_root=tmp_path)
    assert all(again.from_cache) and again.n_computed == 0
    _same(list(again), [seeded_work(s) for s in ITEMS])


def _variants(settings):
    """One modified copy of ``settings`` per field (and per limit)."""
    changes = {
        "Ts": 0.036, "n_c": 9, "n_r": 4, "Q": (1, 1, 1, 0, 0, 0, 0, 0.02), "R": 0.3,
        "limits": Limits(torque=0.11), "slack": "individual", "n_i": (2, 1, 3, 1),
        "slack_weights_initial": (1e3, 1e-5, 1e-5, 1e-5), "slack_weights_shared": (1e5, 1e5, 1e2, 1e3),
        "c_inf_weight": 501.0, "use_c_inf": False, "mas_tol": 2e-9, "mas_eps": 2e-3,
    }
    out = [dataclasses.replace(settings, **{k: v}) for k, v in changes.items()]
    for f in dataclasses.fields(settings):  # fields added later: a generic change of the value
        if f.name not in changes:
            out.append(_generic_change(settings, f.name))
    for f in dataclasses.fields(Limits):
        out.append(dataclasses.replace(settings, limits=dataclasses.replace(
            settings.limits, **{f.name: getattr(settings.limits, f.name) * 1.0000001})))
    return out


def _generic_change(settings, name):
    value = getattr(settings, name)
    if isinstance(value, bool):
        candidates = [not value]
    elif isinstance(value, int):
        candidates = [value + 1, value - 1]
    elif isinstance(value, float):
        candidates = [value * 1.01 + 1e-3]
    elif isinstance(value, tuple) and value and isinstance(value[0], (int, float)):
        candidates = [(value[0] + 1,) + value[1:]]
    else:
        candidates = []
    for c in candidates:
        try:
            return dataclasses.replace(settings, **{name: c})
        except ValueError:
            continue
    raise AssertionError(f"no valid change of ControllerSettings.{name} = {value!r}: extend _variants")


def test_cache_keys_differ_when_any_setting_differs():
    base = ControllerSettings()
    variants = _variants(base)
    keys = {cache_key("s", {"function": "f", "settings": s}) for s in [base] + variants}
    assert len(keys) == len(variants) + 1
    assert cache_key("s", {"function": "f", "settings": ControllerSettings()}) == \
        cache_key("s", {"function": "f", "settings": base})


def test_a_changed_setting_never_reads_a_stale_result(tmp_path):
    base = ControllerSettings()
    values = [base] + _variants(base)
    run_sweep(function_name_of_settings, values, max_workers=1, progress=False, cache_namespace="t-keys",
              cache_root=tmp_path)
    again = run_sweep(function_name_of_settings, values, max_workers=1, progress=False,
                      cache_namespace="t-keys", cache_root=tmp_path)
    assert all(again.from_cache)
    assert list(again) == [repr(s) for s in values]


def function_name_of_settings(settings):
    return repr(settings)


def test_failures_name_the_item_and_keep_finished_results(tmp_path):
    with pytest.raises(SweepItemError, match=r"item 2 \(3\)") as info:
        run_sweep(failing, [1, 2, 3, 4], max_workers=1, progress=False, cache_namespace="t-fail",
                  cache_root=tmp_path)
    assert isinstance(info.value.__cause__, ZeroDivisionError)
    again = run_sweep(failing, [1, 2], max_workers=1, progress=False, cache_namespace="t-fail", cache_root=tmp_path)
    assert all(again.from_cache)
    with pytest.raises(SweepItemError, match="item three"):
        run_sweep(failing, [3, 5], max_workers=2, progress=False)


def test_only_module_level_functions_are_accepted():
    assert function_name(seeded_work).endswith("test_sweep.seeded_work")
    with pytest.raises(ValueError, match="module-level"):
        run_sweep(lambda s: s, [1], max_workers=1)

    def local(s):
        return s

    with pytest.raises(ValueError, match="module-level"):
        run_sweep(local, [1], max_workers=1)
    with pytest.raises(ValueError, match="max_workers"):
        run_sweep(counted, [1], max_workers=0)


def test_progress_bar_counts_the_items_computed():
    seen = []

    class Bar:
        def __init__(self, total, desc):
            seen.append(("init", total, desc))

        def update(self, n):
            seen.append(("update", n))

        def close(self):
            seen.append(("close",))

    run_sweep(counted, [5, 6], max_workers=1, progress=Bar, desc="demo")
    assert seen == [("init", 2, "demo"), ("update", 1), ("update", 1), ("close",)]


def slow_first_failure(settings):
    """Item 0 fails after the others have finished; the rest return at once."""
    if settings == 0:
        time.sleep(0.3)
        raise ZeroDivisionError("item zero")
    return settings


def test_results_are_cached_as_they_finish_not_in_input_order(tmp_path):
    with concurrent.futures.ThreadPoolExecutor(4) as pool:
        with pytest.raises(SweepItemError, match=r"item 0 \(0\)"):
            run_sweep(slow_first_failure, [0, 1, 2, 3], executor=pool, progress=False, cache_namespace="t-order",
                      cache_root=tmp_path)
    again = run_sweep(slow_first_failure, [1, 2, 3], max_workers=1, progress=False, cache_namespace="t-order",
                      cache_root=tmp_path)
    assert all(again.from_cache) and list(again) == [1, 2, 3]


@pytest.mark.parametrize("scheduler, workers, expected", [
    (None, 1, Engine("serial", 1)),
    (None, 3, Engine("process-pool", 3)),
    ("local", 2, Engine("dask-local", 2)),
    (" local ", None, Engine("dask-local", os.cpu_count() or 1)),
    ("tcp://10.0.0.5:8786", None, Engine("dask", address="tcp://10.0.0.5:8786")),
    ("node-7.cluster:8786", None, Engine("dask", address="tcp://node-7.cluster:8786")),
    ("tls://[::1]:08786", None, Engine("dask", address="tls://[::1]:8786")),
])
def test_engines_are_resolved_from_the_settings(scheduler, workers, expected):
    assert resolve_engine(scheduler, workers, environ={}) == expected


def test_the_environment_names_the_scheduler_only_when_no_setting_is_given():
    env = {executors.ENV_SCHEDULER: "tcp://10.0.0.5:8786"}
    assert resolve_engine(environ=env) == Engine("dask", address="tcp://10.0.0.5:8786")
    assert resolve_engine(workers=2, environ=env) == Engine("process-pool", 2)
    assert resolve_engine("local", 2, environ=env) == Engine("dask-local", 2)
    assert resolve_engine(environ={executors.ENV_SCHEDULER: "  "}).kind in ("serial", "process-pool")
    with pytest.raises(ValueError, match=r"CMDLIB_SCHEDULER must be 'local' or a Dask scheduler address.*'nowhere'"):
        resolve_engine(environ={executors.ENV_SCHEDULER: "nowhere"})


@pytest.mark.parametrize("scheduler, workers, message", [
    ("nowhere", None, r"scheduler must be 'local' or .*'nowhere'"),
    ("http://host:8786", None, "schemes tcp"),
    ("host:0", None, "'host:0'"),
    ("host:70000", None, "'host:70000'"),
    ("tcp://host", None, "'tcp://host'"),
    ("tcp://host:8786", 2, "workers=2 cannot be combined with the scheduler at tcp://host:8786"),
    (None, 0, "workers must be an integer >= 1, got 0"),
    (None, True, "workers must be an integer >= 1"),
    ("local", 1.5, "workers must be an integer >= 1"),
])
def test_bad_engine_settings_raise_one_clear_error(scheduler, workers, message):
    with pytest.raises(ValueError, match=message):
        resolve_engine(scheduler, workers, environ={})
    with pytest.raises(ValueError, match=message):
        make_executor(scheduler, workers)


def test_run_sweep_uses_the_environment_scheduler_unless_max_workers_is_given(monkeypatch):
    monkeypatch.setenv(executors.ENV_SCHEDULER, "nowhere")
    with pytest.raises(ValueError, match="CMDLIB_SCHEDULER"):
        run_sweep(counted, [1, 2], progress=False)
    assert list(run_sweep(counted, [1, 2], max_workers=1, progress=False)) == [2, 4]
    monkeypatch.setenv(executors.ENV_SCHEDULER, "tcp://127.0.0.1:1")  # nothing listens there
    assert run_sweep(counted, [7], progress=False).executor == "serial"  # one item: no engine is started


def test_the_serial_executor_runs_item_by_item_in_this_process():
    CALLS.clear()
    with make_executor(workers=1) as ex:
        assert isinstance(ex, SerialExecutor)
        out = run_sweep(counted, [3, 1, 2], executor=ex, progress=False)
        assert ex.submit(counted, 5).result() == 10
        with pytest.raises(ZeroDivisionError):
            ex.submit(failing, 3).result()
    assert list(out) == [6, 2, 4] and out.executor == "serial"
    assert CALLS == [3, 1, 2, 5]


def test_a_process_pool_from_make_executor_matches_serial_and_is_shut_down():
    with make_executor(workers=2) as ex:
        assert isinstance(ex, ProcessPool) and ex.workers == 2
        pooled = run_sweep(seeded_work, ITEMS, executor=ex, progress=False)
        again = run_sweep(seeded_work, ITEMS[:2], executor=ex, progress=False)  # one pool, many sweeps
    assert pooled.executor == "process-pool(2)"
    _same(list(pooled), [seeded_work(s) for s in ITEMS])
    _same(list(again), [seeded_work(s) for s in ITEMS[:2]])
    with pytest.raises(RuntimeError):
        ex.submit(counted, 1)


class _FakeClient:
    """What DaskExecutor needs of a distributed.Client, with chosen worker code versions."""

    def __init__(self, versions):
        self.versions = versions
        self.scheduler = argparse.Namespace(address="tcp://10.0.0.5:8786")

    def get_executor(self, **kwargs):
        assert kwargs == {"pure": False}
        return concurrent.futures.ThreadPoolExecutor(1)

    def run(self, fn):
        assert fn is package_version
        return dict(self.versions)


def test_workers_running_other_code_are_refused(caplog):
    mine = package_version()
    assert mine == source_version(sys.modules["cmdlib"])
    ok = DaskExecutor(_FakeClient({"tcp://a:1": mine, "tcp://b:1": mine}))
    assert ok.check_workers() == 2 and ok.label == "dask(tcp://10.0.0.5:8786)"
    assert ok.submit(counted, 4).result() == 8
    bad = DaskExecutor(_FakeClient({"tcp://a:1": mine, "tcp://b:1": "src-0123456789abcdef"}), label="x")
    with pytest.raises(SchedulerError, match=r"workers tcp://b:1 run another version of cmdlib"):
        bad.check_workers()
    assert DaskExecutor(_FakeClient({})).check_workers() == 0
    assert "no workers yet" in caplog.text


def _parse(argv):
    parser = cli.common.ArgumentParser(prog="probe")
    add_executor_arguments(parser)
    return parser.parse_args(argv)


def test_a_process_pool_left_by_an_interrupt_drops_the_work_not_started():
    """Ctrl-C during a sweep: the pool does not run the queued items before the command exits."""
    with pytest.raises(KeyboardInterrupt):
        with ProcessPool(1) as pool:
            futures = [pool.submit(time.sleep, 0.2) for _ in range(20)]
            raise KeyboardInterrupt
    assert sum(f.cancelled() for f in futures) >= 15


def test_the_executor_options_give_the_same_engines():
    with executor_from_args(_parse(["--workers", "1"])) as ex:
        assert isinstance(ex, SerialExecutor)
    with executor_from_args(_parse(["--workers", "2"])) as ex:
        assert isinstance(ex, ProcessPool) and ex.workers == 2
    with pytest.raises(CLIError, match="scheduler must be 'local' or"):
        executor_from_args(_parse(["--scheduler", "no-port"]))
    with pytest.raises(CLIError, match="cannot be combined"):
        executor_from_args(_parse(["--scheduler", "tcp://h:1", "--workers", "2"]))
    with pytest.raises(SystemExit):
        _parse(["--workers", "0"])


@pytest.mark.parametrize("argv", [["--scheduler", "no-port"], ["--scheduler", "h:1", "--workers", "3"],
                                  ["--workers", "0"]])
def test_cache_rebuild_reports_bad_executor_options_on_one_line(capsys, argv):
    assert cli.main(["cache", "rebuild", *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("cmdlib cache") and err.count("\n") == 1, err


def test_cache_rebuild_runs_every_rebuild_on_one_executor(monkeypatch, capsys):
    from cmdlib.cli import cache as cli_cache

    seen = []

    def rebuild(name):
        def run(*, executor, progress, refresh):
            seen.append((name, executor, refresh))
            return {"computed": len(seen)}
        return name, types.SimpleNamespace(rebuild_cache=run)

    from_library = dict(cli_cache.CACHE_REBUILDERS)
    assert from_library["sections"].rebuild_cache.__module__ == "cmdlib.analysis.sections"
    assert from_library["monte carlo"].rebuild_cache.__module__ == "cmdlib.analysis.montecarlo"
    monkeypatch.setattr(cli_cache, "CACHE_REBUILDERS", (rebuild("a"), rebuild("b")))
    assert cli.main(["cache", "rebuild", "--missing-only", "--workers", "1"]) == 0
    assert [n for n, _, _ in seen] == ["a", "b"] and seen[0][1] is seen[1][1]
    assert isinstance(seen[0][1], SerialExecutor) and seen[0][2] is False
    assert capsys.readouterr().out.splitlines() == ['a: {"computed": 1}', 'b: {"computed": 2}']
