"""Where a sweep runs: in this process, on a local process pool, or on a Dask cluster.

:func:`make_executor` turns two settings (what each means: :func:`resolve_engine`) into a context
manager yielding an executor for :func:`cmdlib.analysis.sweep.run_sweep` (or any code using
``submit``), shut down on exit: :class:`SerialExecutor`, :class:`ProcessPool`, or a
``distributed.LocalCluster`` of single-threaded workers or the running Dask scheduler at an address
(its cluster decides the workers and is left running) behind a :class:`DaskExecutor`.

Dask (the ``cmdlib[dask]`` extra) is imported only when a Dask engine is asked for.  Every
worker connected when the executor is handed out must run this ``cmdlib``
(:func:`cmdlib.cache.package_version`): a worker running other code would put its results in
the cache under this code's key, so it is refused (:class:`SchedulerError`).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import logging
import numbers
import os
import re
import socket
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from cmdlib import lazy

cache = lazy.module("cmdlib.cache")  # package_version, for a Dask cluster only: the command line's parsers import this module

__all__ = ["ENV_SCHEDULER", "LOCAL", "Engine", "SchedulerError", "SerialExecutor", "ProcessPool",
           "DaskExecutor", "resolve_engine", "open_engine", "make_executor", "executor_label"]

log = logging.getLogger(__name__)

#: Environment variable naming the default scheduler ("local" or an address).
ENV_SCHEDULER = "CMDLIB_SCHEDULER"
#: The scheduler value that starts a local Dask cluster.
LOCAL = "local"
#: Seconds to wait for a scheduler at an address to answer.
CONNECT_TIMEOUT = 10.0

_SCHEMES = ("tcp", "tls", "ws", "wss", "ucx")
_ADDRESS = re.compile(r"(?:(?P<scheme>[a-z]+)://)?(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(?P<port>\d{1,5})")
_INSTALL_HINT = "pip install 'cmdlib[dask]'"


class SchedulerError(ValueError):
    """A Dask scheduler that cannot be used: unreachable, or its workers run other code."""


@dataclass(frozen=True)
class Engine:
    """Resolved execution settings (nothing started yet)."""

    kind: str                    # "serial", "process-pool", "dask-local" or "dask"
    workers: int | None = None   # worker processes of a local engine
    address: str | None = None   # the scheduler of kind "dask", with its scheme


def _parse_address(text: str, source: str) -> str:
    match = _ADDRESS.fullmatch(text)
    scheme = (match.group("scheme") or "tcp") if match else None
    if match is None or scheme not in _SCHEMES or not 1 <= int(match.group("port")) <= 65535:
        raise ValueError(f"{source} must be {LOCAL!r} or a Dask scheduler address such as tcp://10.0.0.5:8786 "
                         f"(schemes {', '.join(_SCHEMES)}), got {text!r}")
    return f"{scheme}://{match.group('host')}:{int(match.group('port'))}"


def resolve_engine(scheduler: str | None = None, workers: int | None = None, *, environ: Any = os.environ) -> Engine:
    """The :class:`Engine` of the settings, validated.

    ``scheduler`` is ``"local"`` or a scheduler address (``tcp://host:8786``, ``host:8786``,
    ``tls://...``), default ``environ["CMDLIB_SCHEDULER"]`` when ``workers`` is None too, else a
    local pool; ``workers`` the worker processes of a local engine (default ``os.cpu_count()``; 1:
    serial), not with an address (that cluster has its own workers).  ValueError for a malformed
    address, ``workers < 1``, or ``workers`` with an address.
    """
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, numbers.Integral) or workers < 1):
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    workers, source = None if workers is None else int(workers), "scheduler"
    if scheduler is None and workers is None and environ.get(ENV_SCHEDULER, "").strip():
        scheduler, source = environ[ENV_SCHEDULER], ENV_SCHEDULER
    if scheduler is None:
        n = workers or os.cpu_count() or 1
        return Engine("serial", 1) if n == 1 else Engine("process-pool", n)
    if not isinstance(scheduler, str):
        raise TypeError(f"scheduler must be a str, got {type(scheduler).__name__}")
    text = scheduler.strip()
    if text == LOCAL:
        return Engine("dask-local", workers or os.cpu_count() or 1)
    address = _parse_address(text, source)
    if workers is not None:
        raise ValueError(f"workers={workers} cannot be combined with the scheduler at {address}: "
                         "that cluster decides its own workers")
    return Engine("dask", address=address)


class SerialExecutor(concurrent.futures.Executor):
    """Runs every call in this process, at submission (``run_sweep`` runs it item by item)."""

    label = "serial"

    def submit(self, fn, /, *args, **kwargs) -> concurrent.futures.Future:
        """Call ``fn(*args, **kwargs)`` now; return a finished future with its result or error."""
        future = concurrent.futures.Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except Exception as exc:
            future.set_exception(exc)
        return future


class ProcessPool(concurrent.futures.ProcessPoolExecutor):
    """A ``ProcessPoolExecutor`` that knows its size (for :func:`executor_label`)."""

    def __init__(self, workers: int) -> None:
        super().__init__(max_workers=workers)
        self.workers = workers
        self.label = f"process-pool({workers})"

    def __exit__(self, exc_type, exc_val, exc_tb):
        """Shut down; after an error or an interrupt (Ctrl-C), drop the work not yet started."""
        self.shutdown(wait=True, cancel_futures=exc_type is not None)
        return False


class DaskExecutor(concurrent.futures.Executor):
    """A ``distributed.Client`` (used, not closed) seen as a ``concurrent.futures`` executor.

    ``submit`` returns a :class:`concurrent.futures.Future` of a Dask task submitted with
    ``pure=False``; cancelling it cancels the task.  A task whose worker dies is run again on
    another worker by the scheduler.
    """

    def __init__(self, client: Any, label: str | None = None) -> None:
        self.client = client
        self._executor = client.get_executor(pure=False)
        self.label = label or f"dask({client.scheduler.address})"

    def submit(self, fn, /, *args, **kwargs) -> concurrent.futures.Future:
        """Submit ``fn(*args, **kwargs)`` as a Dask task."""
        return self._executor.submit(fn, *args, **kwargs)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """Wait for (or, with ``cancel_futures``, cancel) the tasks submitted here; the client stays open."""
        self._executor.shutdown(wait=wait and not cancel_futures)

    def check_workers(self) -> int:
        """The number of workers checked; :class:`SchedulerError` unless every connected worker runs
        this ``cmdlib`` (none: a warning, tasks wait until one joins)."""
        versions = self.client.run(cache.package_version)
        mine = cache.package_version()
        other = sorted(worker for worker, version in versions.items() if version != mine)
        if other:
            raise SchedulerError(f"the Dask workers {', '.join(other)} run another version of cmdlib "
                                 f"(not {mine}); install the same code on every worker")
        if not versions:
            log.warning("the Dask scheduler %s has no workers yet; tasks wait until one joins",
                        self.client.scheduler.address)
        return len(versions)


def executor_label(executor: Any) -> str:
    """How a sweep names its executor: the ``label`` of this module's executors (``"serial"``,
    ``"process-pool(N)"``, ``"dask-local(N)"``, ``"dask(<address>)"``), else the type name."""
    label = getattr(executor, "label", None)
    return label if isinstance(label, str) else type(executor).__name__


def _distributed():
    """The ``distributed`` module, or ModuleNotFoundError with the install command."""
    try:
        import distributed
    except ImportError as exc:
        raise ModuleNotFoundError(f"the Dask engine needs the distributed package: {_INSTALL_HINT}",
                                  name="distributed") from exc
    return distributed


def _connect(distributed, address: str, timeout: float):
    """A client of the scheduler at ``address``; fails fast with one line when nothing listens at ``tcp://``."""
    scheme, _, rest = address.partition("://")
    if scheme == "tcp":
        host, _, port = rest.rpartition(":")
        try:
            socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
        except OSError as exc:
            raise SchedulerError(f"cannot reach the Dask scheduler at {address}: "
                                 f"{exc.strerror or type(exc).__name__}") from None
    try:
        return distributed.Client(address, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise SchedulerError(f"cannot connect to the Dask scheduler at {address}: "
                             f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None


@contextlib.contextmanager
def open_engine(engine: Engine, *, connect_timeout: float = CONNECT_TIMEOUT) -> Iterator[concurrent.futures.Executor]:
    """Start ``engine`` (of :func:`resolve_engine`) and yield its :class:`SerialExecutor`, :class:`ProcessPool`
    or :class:`DaskExecutor`; shut it down (pool, cluster, connection) on exit."""
    if engine.kind == "serial":
        yield SerialExecutor()
        return
    with contextlib.ExitStack() as stack:
        if engine.kind == "process-pool":
            executor = ProcessPool(engine.workers)
            stack.callback(executor.shutdown, wait=True, cancel_futures=True)
        else:
            distributed = _distributed()
            if engine.kind == "dask-local":
                cluster = stack.enter_context(distributed.LocalCluster(
                    n_workers=engine.workers, threads_per_worker=1, processes=True, dashboard_address=None))
                client, label = stack.enter_context(distributed.Client(cluster, set_as_default=False)), \
                    f"dask-local({engine.workers})"
            else:
                client = stack.enter_context(_connect(distributed, engine.address, float(connect_timeout)))
                label = f"dask({engine.address})"
            executor = DaskExecutor(client, label)
            executor.check_workers()
            stack.callback(executor.shutdown, wait=False, cancel_futures=True)
        yield executor


def make_executor(scheduler: str | None = None, workers: int | None = None, *,
                  connect_timeout: float = CONNECT_TIMEOUT) -> contextlib.AbstractContextManager:
    """A context manager yielding the executor of the settings (:func:`resolve_engine`), shut down on exit.

    The settings are checked now; the pool, cluster or connection is made on entering::

        with make_executor("tcp://10.0.0.5:8786") as executor:
            study = monte_carlo(levels, runs, executor=executor)

    ValueError for bad settings (now); its subclass :class:`SchedulerError` on entering, when the
    scheduler cannot be reached (within ``connect_timeout`` s) or its workers run other code;
    ModuleNotFoundError for a Dask engine without the ``distributed`` package installed (now).
    """
    engine = resolve_engine(scheduler, workers)
    if engine.kind in ("dask-local", "dask"):
        _distributed()  # ModuleNotFoundError now, not on entering
    return open_engine(engine, connect_timeout=connect_timeout)
