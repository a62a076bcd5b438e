"""Tests of :mod:`cmdlib.sweep`: order, executors, caching and cache keys."""

from __future__ import annotations

import concurrent.futures
import dataclasses

import numpy as np
import pytest

from cmdlib.cache import cache_key
from cmdlib.controller import ControllerSettings, Limits
from cmdlib.sweep import SweepItemError, function_name, run_sweep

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
