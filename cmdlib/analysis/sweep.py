"""One pure function mapped over many settings values, in parallel and cached: :func:`run_sweep`.

The sweeps of Sections III-D to III-H and the randomised runs of :mod:`cmdlib.analysis.campaign`
evaluate a pure, module-level function on a list of settings values.  Every result is stored
with :func:`cmdlib.cache.cached`, keyed by the function, the exact settings value and a code
version, so a rerun computes only what is missing and a changed setting never reads a stale
result.  The missing results are computed by any executor with ``submit(fn, arg)``
(:func:`cmdlib.analysis.executors.make_executor`) and come back in input order.

Workers only compute and return; this process writes each result to the cache as it arrives.
So a cluster needs no shared filesystem, every entry has one writer, and a sweep interrupted
half-way (Ctrl-C, a failing item, a lost client) keeps every result that arrived.  A Dask
worker that dies mid-task costs only time (the scheduler reruns the task); a dead worker of a
local process pool breaks the pool (:class:`SweepItemError`), the results so far stay cached.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from cmdlib.cache import cache_key, cached, source_version

from .executors import Engine, SerialExecutor, executor_label, open_engine, resolve_engine

__all__ = ["SweepResult", "SweepItemError", "run_sweep", "function_name"]


class SweepItemError(RuntimeError):
    """One sweep item failed: the message names its index and settings; ``__cause__`` is the error."""


class _CacheMiss(Exception):
    """Raised inside :func:`cmdlib.cache.cached` to probe the cache without computing."""


@dataclass(frozen=True, eq=False)
class SweepResult(Sequence):
    """Results of :func:`run_sweep` in the order of the settings passed (indexing, ``len`` and
    iteration act on ``values``)."""

    values: tuple
    from_cache: tuple      # per value: read from the cache (False: computed by this call)
    n_computed: int        # distinct settings values computed by this call (duplicates once)
    wall_time_s: float
    executor: str          # cmdlib.analysis.executors.executor_label of what computed them

    def __len__(self) -> int:
        """Number of settings values swept."""
        return len(self.values)

    def __getitem__(self, index):
        """The value (or a list of values for a slice) at ``index``."""
        return list(self.values[index]) if isinstance(index, slice) else self.values[index]

    def __iter__(self) -> Iterator:
        """Iterate over the values in input order."""
        return iter(self.values)


def function_name(func: Callable) -> str:
    """The importable name ``module.qualname`` of a module-level function; ValueError for a lambda, a
    closure, a method or anything not found again under its name (it could be neither sent to a
    worker nor identified in a cache key)."""
    module, qualname = getattr(func, "__module__", None), getattr(func, "__qualname__", None)
    if not callable(func) or not module or not qualname or "<" in qualname or "." in qualname:
        raise ValueError(f"func must be a module-level function, got {func!r}")
    mod = sys.modules.get(module)
    if mod is None or getattr(mod, qualname, None) is not func:
        raise ValueError(f"func must be importable as {module}.{qualname}, got {func!r}")
    return f"{module}.{qualname}"


def _raise_miss():
    raise _CacheMiss


class _Results:
    """The values of one sweep by key, read from and written to the cache (if any)."""

    def __init__(self, name: str, items: list, namespace: str | None, version: str | None, root) -> None:
        self.name, self.items, self.namespace, self.version, self.root = name, items, namespace, version, root
        self.keys = list(range(len(items))) if namespace is None else \
            [cache_key(namespace, self._settings(s), version=version) for s in items]
        self.values, self.from_cache, self.todo = {}, {}, {}

    def _settings(self, item: Any) -> dict:
        return {"function": self.name, "settings": item}

    def load(self) -> None:
        """Read every cached value (without computing any)."""
        if self.namespace is None:
            return
        for key, s in zip(self.keys, self.items):
            try:
                self.values[key] = cached(self.namespace, self._settings(s), _raise_miss, version=self.version,
                                          root=self.root)
                self.from_cache[key] = True
            except _CacheMiss:
                pass

    def plan(self) -> dict:
        """Key -> index of the first item of every distinct value still missing."""
        for i, key in enumerate(self.keys):
            if key not in self.values:
                self.todo.setdefault(key, i)
        return self.todo

    def take(self, future, key, bar) -> None:
        """Keep the value of a finished future and write it to the cache at once."""
        i = self.todo[key]
        try:
            value = future.result()
        except Exception as exc:
            raise SweepItemError(f"sweep item {i} ({self.items[i]!r}) of {self.name} failed: {exc}") from exc
        self.values[key], self.from_cache[key] = value, False
        if self.namespace is not None:
            cached(self.namespace, self._settings(self.items[i]), lambda: value, version=self.version,
                   root=self.root, refresh=True)
        if bar is not None:
            bar.update(1)


def _run_on(executor: Any, func: Callable, results: _Results, bar) -> None:
    """Submit every missing item; a :class:`SerialExecutor` is taken item by item, others as they finish."""
    serial, submitted = isinstance(executor, SerialExecutor), []
    try:
        for key, i in results.todo.items():
            future = executor.submit(func, results.items[i])
            if serial:
                results.take(future, key, bar)
            else:
                submitted.append((future, key))
        keys = dict(submitted)
        if all(isinstance(f, concurrent.futures.Future) for f in keys):
            submitted = [(f, keys[f]) for f in concurrent.futures.as_completed(keys)]
        for future, key in submitted:
            results.take(future, key, bar)
    except BaseException:
        for future, _ in submitted:
            future.cancel()
        raise


def _default_engine(max_workers: int | None, n_todo: int) -> Engine:
    """The engine of a sweep without an executor (no bigger than the work)."""
    if max_workers is not None and (isinstance(max_workers, bool) or int(max_workers) != max_workers
                                    or max_workers < 1):
        raise ValueError(f"max_workers must be an integer >= 1, got {max_workers!r}")
    engine = resolve_engine(None, None if max_workers is None else int(max_workers))
    if n_todo <= 1 or engine.kind == "serial":
        return Engine("serial", 1)
    if engine.kind in ("process-pool", "dask-local"):
        return Engine(engine.kind, min(engine.workers, n_todo))
    return engine


def run_sweep(func: Callable[[Any], Any], settings_list: Sequence[Any], *, executor: Any = None,
              max_workers: int | None = None, progress: bool | Callable = True, cache_namespace: str | None = None,
              version: str | None = None, refresh: bool = False, cache_root: str | os.PathLike | None = None,
              desc: str | None = None) -> SweepResult:
    """Evaluate ``func(settings)`` for every settings value, in parallel and cached.

    ``func`` is a pure module-level function of one argument (:func:`function_name`); when caching,
    ``settings_list`` holds values :func:`cmdlib.cache.canonical_settings` accepts.  ``executor``:
    anything with ``submit(fn, arg)`` (used, not shut down); default ``$CMDLIB_SCHEDULER`` when set
    and ``max_workers`` is None, else a local pool of ``max_workers`` processes (default one per
    core; 1, or at most one item to compute: serial in this process).  ``progress``: True (a tqdm
    bar), False (none), a tqdm-like class called as ``progress(total=..., desc=...)``, or a bar
    (anything with ``update``) to count on; ``desc`` its label (default: the function's name).
    Every value is cached under ``cache_namespace`` (None: no cache), keyed with ``version``
    (default :func:`cmdlib.cache.source_version` of ``func``'s module); ``refresh`` recomputes;
    ``cache_root`` defaults to :func:`cmdlib.cache.cache_root`.

    ValueError for ``func`` not a module-level function, ``max_workers < 1``, an unusable
    ``$CMDLIB_SCHEDULER``; :class:`SweepItemError` if ``func`` raises for an item (items finished
    before stay cached, the others are cancelled where possible).
    """
    t0 = time.perf_counter()
    name = function_name(func)
    if cache_namespace is not None and version is None:
        try:
            version = source_version(sys.modules[func.__module__])
        except ValueError:  # e.g. a function defined in __main__ without a source file
            version = "1"
    results = _Results(name, list(settings_list), cache_namespace, version, cache_root)
    if not refresh:
        results.load()
    todo = results.plan()
    engine = None if executor is not None else _default_engine(max_workers, len(todo))
    bar, desc = None, desc or name.rsplit(".", 1)[-1]
    if callable(progress) and todo:
        bar = progress(total=len(todo), desc=desc)
    elif hasattr(progress, "update"):  # the caller's bar: counted on, not closed
        bar = progress
    elif progress and todo:
        from tqdm import tqdm
        bar = tqdm(total=len(todo), desc=desc, unit="item", file=sys.stderr)
    try:
        with open_engine(engine) if engine is not None else contextlib.nullcontext(executor) as run_on:
            label = executor_label(run_on)
            _run_on(run_on, func, results, bar)
    finally:
        if bar is not None and bar is not progress:
            bar.close()
    return SweepResult(values=tuple(results.values[k] for k in results.keys),
                       from_cache=tuple(bool(results.from_cache[k]) for k in results.keys),
                       n_computed=len(todo), wall_time_s=time.perf_counter() - t0, executor=label)
