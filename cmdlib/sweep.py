"""Parameter sweeps: one pure function mapped over many settings values, cached on disk.

The sweeps of Sections III-D, III-G and III-H (MCAS sections against n_c, Q and R; the
n_i comparison of Fig 4) evaluate one *pure*, module-level function on a list of settings
values. :func:`run_sweep` does exactly that:

- every result is stored with :func:`cmdlib.cache.cached` under ``cache_namespace``, keyed by
  the function's qualified name and the exact settings value (and a code version, by default
  the source of the function's module), so a rerun only computes what is missing and a
  changed setting can never read a stale result;
- the missing results are computed with any executor that has the ``concurrent.futures``
  interface ``submit(fn, arg) -> future`` with ``future.result()``: by default a local
  :class:`concurrent.futures.ProcessPoolExecutor` with one worker per core (serial in this
  process when ``max_workers=1`` or when a single result is missing). A
  ``dask.distributed.Client`` has the same ``submit``/``result`` interface and works
  unchanged (dask is not a dependency of cmdlib);
- results come back in input order, whatever order the workers finish in; a tqdm progress
  bar counts them.

Caching happens in the calling process (a result is written as soon as it arrives), so
remote workers never need access to the cache directory, and a sweep interrupted half-way
keeps everything finished before the interruption.
"""

from __future__ import annotations

import concurrent.futures
import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["SweepResult", "SweepItemError", "run_sweep", "function_name"]


class SweepItemError(RuntimeError):
    """One sweep item failed: the message names its index and settings; ``__cause__`` is the error."""


class _CacheMiss(Exception):
    """Raised inside :func:`cmdlib.cache.cached` to probe the cache without computing."""


@dataclass(frozen=True, eq=False)
class SweepResult(Sequence):
    """Results of :func:`run_sweep`, in the order of the settings passed.

    Indexing, ``len`` and iteration act on :attr:`values`, so the result can be used as the
    list of values directly.

    Attributes
    ----------
    values : tuple
        ``func(settings)`` for each settings value, in input order.
    from_cache : tuple of bool
        Whether each value was read from the cache (False: computed by this call).
    n_computed : int
        Number of distinct settings values computed by this call (duplicates are computed once).
    wall_time_s : float
        Wall-clock time of the whole call.
    executor : str
        ``"serial"``, ``"process-pool(N)"`` or the type name of the executor passed in.
    """

    values: tuple
    from_cache: tuple
    n_computed: int
    wall_time_s: float
    executor: str

    def __len__(self) -> int:
        """Number of settings values swept."""
        return len(self.values)

    def __getitem__(self, index):
        """The value (or a list of values for a slice) at ``index``."""
        if isinstance(index, slice):
            return list(self.values[index])
        return self.values[index]

    def __iter__(self) -> Iterator:
        """Iterate over the values in input order."""
        return iter(self.values)


def function_name(func: Callable) -> str:
    """The importable name ``module.qualname`` of a module-level function.

    Parameters
    ----------
    func : callable

    Returns
    -------
    str

    Raises
    ------
    ValueError
        If ``func`` is a lambda, a closure, a method or anything else that cannot be found
        again under its module and name: such a function can be neither sent to a worker
        process nor identified in a cache key.
    """
    module = getattr(func, "__module__", None)
    qualname = getattr(func, "__qualname__", None)
    if not callable(func) or not module or not qualname or "<" in qualname or "." in qualname:
        raise ValueError(f"func must be a module-level function, got {func!r}")
    mod = sys.modules.get(module)
    if mod is None or getattr(mod, qualname, None) is not func:
        raise ValueError(f"func must be importable as {module}.{qualname}, got {func!r}")
    return f"{module}.{qualname}"


def _default_version(func: Callable) -> str:
    from cmdlib.cache import source_version

    module = sys.modules[func.__module__]
    try:
        return source_version(module)
    except ValueError:  # e.g. a function defined in __main__ without a source file
        return "1"


def _progress_bar(progress: bool | Callable, total: int, desc: str):
    if not progress or total == 0:
        return None
    if callable(progress):
        return progress(total=total, desc=desc)
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="item", file=sys.stderr)


def run_sweep(
    func: Callable[[Any], Any],
    settings_list: Sequence[Any],
    *,
    executor: Any = None,
    max_workers: int | None = None,
    progress: bool | Callable = True,
    cache_namespace: str | None = None,
    version: str | None = None,
    refresh: bool = False,
    cache_root: str | os.PathLike | None = None,
    desc: str | None = None,
) -> SweepResult:
    """Evaluate ``func(settings)`` for every settings value, in parallel and cached.

    Parameters
    ----------
    func : callable
        A pure module-level function of one argument (so it pickles to worker processes and
        its name identifies it in the cache key); see :func:`function_name`.
    settings_list : sequence
        The settings values, each of a type :func:`cmdlib.cache.canonical_settings` accepts
        (frozen dataclasses such as :class:`cmdlib.controller.ControllerSettings`, numbers,
        tuples, dicts of str keys, arrays) when caching.
    executor : object, optional
        Anything with ``submit(fn, arg)`` returning a future with ``result()``:
        a ``concurrent.futures`` executor or a ``dask.distributed.Client``. It is used, not
        shut down. Default: a local ``ProcessPoolExecutor`` made (and shut down) here.
    max_workers : int, optional
        Workers of the default process pool (default: all cores, ``os.cpu_count()``);
        ``1`` computes serially in this process. Ignored when ``executor`` is given.
    progress : bool or callable
        Show a tqdm bar over the items still to compute (``True``), none (``False``), or a
        tqdm-like class called as ``progress(total=..., desc=...)``.
    cache_namespace : str, optional
        Cache namespace (a sub-folder of the cache root); ``None`` disables caching.
    version : str, optional
        Code version in the cache key. Default: :func:`cmdlib.cache.source_version` of the
        module defining ``func``; pass the source versions of every module the computation
        depends on to invalidate results when any of them changes.
    refresh : bool
        Recompute every item and overwrite its cached result (a cache rebuild).
    cache_root : path-like, optional
        Cache root (default :func:`cmdlib.cache.cache_root`).
    desc : str, optional
        Progress-bar label (default: the function's name).

    Returns
    -------
    SweepResult
        Values in input order, with per-item cache provenance.

    Raises
    ------
    ValueError
        If ``func`` is not a module-level function or ``max_workers < 1``.
    SweepItemError
        If ``func`` raises for an item (the message names the item; the cause is attached).
        Items finished earlier stay cached; items not started are cancelled where possible.
    """
    t0 = time.perf_counter()
    name = function_name(func)
    items = list(settings_list)
    if max_workers is not None and (isinstance(max_workers, bool) or int(max_workers) != max_workers
                                    or max_workers < 1):
        raise ValueError(f"max_workers must be an integer >= 1, got {max_workers!r}")

    use_cache = cache_namespace is not None
    if use_cache:
        from cmdlib.cache import cache_key, cached

        version = _default_version(func) if version is None else version
        keys = [cache_key(cache_namespace, {"function": name, "settings": s}, version=version) for s in items]
    else:
        keys = list(range(len(items)))

    values: dict = {}
    from_cache: dict = {}
    if use_cache and not refresh:
        for key, s in zip(keys, items):
            if key in values:
                continue
            try:
                values[key] = cached(cache_namespace, {"function": name, "settings": s}, _raise_miss,
                                     version=version, root=cache_root)
                from_cache[key] = True
            except _CacheMiss:
                pass

    todo: dict = {}
    for i, (key, s) in enumerate(zip(keys, items)):
        if key not in values and key not in todo:
            todo[key] = i

    def store(key, value) -> None:
        values[key] = value
        from_cache[key] = False
        if use_cache:
            cached(cache_namespace, {"function": name, "settings": items[todo[key]]}, lambda: value,
                   version=version, root=cache_root, refresh=True)

    n_workers = (os.cpu_count() or 1) if max_workers is None else int(max_workers)
    own_pool = None
    if executor is None and n_workers > 1 and len(todo) > 1:
        own_pool = concurrent.futures.ProcessPoolExecutor(max_workers=min(n_workers, len(todo)))
        executor = own_pool
    label = "serial" if executor is None else (
        f"process-pool({own_pool._max_workers})" if own_pool is not None else type(executor).__name__)

    bar = _progress_bar(progress, len(todo), desc or name.rsplit(".", 1)[-1])
    try:
        if executor is None:
            for key, i in todo.items():
                try:
                    value = func(items[i])
                except Exception as exc:
                    raise SweepItemError(f"sweep item {i} ({items[i]!r}) of {name} failed: {exc}") from exc
                store(key, value)
                if bar is not None:
                    bar.update(1)
        else:
            futures = {key: executor.submit(func, items[i]) for key, i in todo.items()}
            try:
                for key, fut in futures.items():  # input order; dask futures have no as_completed here
                    i = todo[key]
                    try:
                        value = fut.result()
                    except Exception as exc:
                        raise SweepItemError(f"sweep item {i} ({items[i]!r}) of {name} failed: {exc}") from exc
                    store(key, value)
                    if bar is not None:
                        bar.update(1)
            except BaseException:
                for fut in futures.values():
                    cancel = getattr(fut, "cancel", None)
                    if callable(cancel):
                        cancel()
                raise
    finally:
        if bar is not None:
            bar.close()
        if own_pool is not None:
            own_pool.shutdown(wait=True, cancel_futures=True)

    return SweepResult(
        values=tuple(values[k] for k in keys),
        from_cache=tuple(bool(from_cache[k]) for k in keys),
        n_computed=len(todo),
        wall_time_s=time.perf_counter() - t0,
        executor=label,
    )


def _raise_miss():
    raise _CacheMiss
