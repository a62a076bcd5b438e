"""Keyed, atomic on-disk cache for expensive computations.

Heavy computations in the workbench (invariant-set iterations, parameter
sweeps, long simulations) are wrapped in :func:`cached`.  A result is stored
under ``<root>/<namespace>/<key>.npz`` (a dict of numpy arrays) or
``<key>.pkl`` (anything else), where ``key`` is a hash of the *exact*
settings that produced it plus a code-version string.  Changing any setting,
down to the last digit of a float, changes the key, so a stale result can
never be returned for new settings; bumping ``version`` (or passing
:func:`source_version` of the modules doing the work) invalidates results
after a code change.

Next to every result a ``<key>.json`` sidecar records the namespace, version
and the canonical settings so a human can see what a file holds.

Writes are atomic: data go to a temporary file in the same directory, are
flushed and ``fsync``-ed, then moved into place with :func:`os.replace`.  A
computation that raises, or a process killed mid-write, leaves no partial
result; two processes writing the same key leave one complete file.

The root is ``$CMDLIB_CACHE_DIR`` when that variable is set and non-empty,
otherwise ``<repository>/data/cache`` (``cmdlib/../data/cache``).
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import json
import os
import pickle
import re
import tempfile
from collections.abc import Callable, Mapping
from datetime import datetime, timezone
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

__all__ = [
    "CACHE_DIR_ENV",
    "cache_key",
    "cache_root",
    "cached",
    "canonical_settings",
    "clear_cache",
    "source_version",
]

CACHE_DIR_ENV = "CMDLIB_CACHE_DIR"
"""Name of the environment variable that overrides the cache root."""

_KEY_LENGTH = 32  # hex digits of SHA-256 kept in a key (128 bits)
_NAMESPACE_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")
_KEY_RE = re.compile(rf"[0-9a-f]{{{_KEY_LENGTH}}}")
_RESERVED_NPZ_NAMES = frozenset({"file", "allow_pickle", "args", "kwds"})


# ---------------------------------------------------------------------------
# canonical form of settings
# ---------------------------------------------------------------------------


def canonical_settings(settings: Any) -> Any:
    """Convert settings to a JSON-serialisable canonical form.

    The canonical form is injective on the supported types: two settings
    values map to the same form only if they are equal and of the same
    kind.  Every value except ``None``, ``bool``, ``int``, ``str`` and lists
    is wrapped in a one-key tagged dict, so user dicts can never be confused
    with encoded values.

    Parameters
    ----------
    settings : object
        ``None``, ``bool``, ``int``, ``float`` (encoded exactly by its
        shortest round-trip ``repr``), ``complex``, ``str``, ``list``,
        ``tuple``, ``dict`` with ``str`` keys (key order is irrelevant),
        numpy scalars (``float64``, ``complex128``, integer and bool
        scalars encode like the Python builtins, other widths like 0-d
        arrays), numpy arrays (dtype, shape and a SHA-256 of the
        C-ordered bytes), :class:`enum.Enum` members and dataclass instances
        (class name plus every field, recursively), in any nesting.

    Returns
    -------
    object
        Nested lists/dicts of JSON scalars.

    Raises
    ------
    TypeError
        For any other type (functions, sets, object arrays, ...), naming the
        type, so that an unhashable setting is never silently ignored.
    """
    if settings is None or isinstance(settings, (bool, str)):
        return settings
    if isinstance(settings, np.generic):
        # float64/complex128/integer/bool scalars are the same numbers as the
        # Python builtins; other widths (float32, longdouble, ...) keep their
        # dtype and every bit through the array encoding.
        if isinstance(settings, (np.float64, np.complex128, np.integer, np.bool_)):
            return canonical_settings(settings.item())
        return canonical_settings(np.asarray(settings))
    if isinstance(settings, enum.Enum):
        cls = type(settings)
        return {"__enum__": [f"{cls.__module__}.{cls.__qualname__}", canonical_settings(settings.value)]}
    if isinstance(settings, int):
        return settings
    if isinstance(settings, float):
        return {"__float__": float.__repr__(settings)}
    if isinstance(settings, complex):
        return {"__complex__": [float.__repr__(settings.real), float.__repr__(settings.imag)]}
    if isinstance(settings, np.ndarray):
        if settings.dtype.hasobject:
            raise TypeError(
                f"settings: numpy arrays of dtype object cannot be hashed, got shape {settings.shape}"
            )
        # tobytes() is C-ordered whatever the memory layout (and keeps 0-d shape)
        digest = hashlib.sha256(settings.tobytes(order="C")).hexdigest()
        return {"__ndarray__": {"dtype": settings.dtype.str, "shape": list(settings.shape), "sha256": digest}}
    if dataclasses.is_dataclass(settings) and not isinstance(settings, type):
        cls = type(settings)
        fields = {
            field.name: canonical_settings(getattr(settings, field.name))
            for field in dataclasses.fields(settings)
        }
        return {"__dataclass__": [f"{cls.__module__}.{cls.__qualname__}", fields]}
    if isinstance(settings, tuple):
        return {"__tuple__": [canonical_settings(item) for item in settings]}
    if isinstance(settings, list):
        return [canonical_settings(item) for item in settings]
    if isinstance(settings, Mapping):
        out = {}
        for key, value in settings.items():
            if not isinstance(key, str):
                raise TypeError(
                    f"settings: dict keys must be str, got {type(key).__name__} key {key!r}"
                )
            out[key] = canonical_settings(value)
        return {"__dict__": out}
    raise TypeError(
        f"settings: cannot build a cache key from a value of type "
        f"{type(settings).__module__}.{type(settings).__qualname__}"
    )


def _canonical_json(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)


def _check_namespace(namespace: str) -> None:
    if not isinstance(namespace, str) or not _NAMESPACE_RE.fullmatch(namespace) or ".." in namespace:
        raise ValueError(
            "namespace must be a non-empty name of letters, digits, '_', '-', '.' "
            f"(no '..', not starting with '.' or '-'), got {namespace!r}"
        )


def _check_version(version: str) -> None:
    if not isinstance(version, str) or not version:
        raise ValueError(f"version must be a non-empty str, got {version!r}")


def cache_key(namespace: str, settings: Any, *, version: str = "1") -> str:
    """Hash a namespace, settings and code version into a cache key.

    Parameters
    ----------
    namespace : str
        Name of the kind of computation, e.g. ``"mcas"``; letters, digits,
        ``_``, ``-`` and ``.``.
    settings : object
        Everything the result depends on; see :func:`canonical_settings`
        for the supported types.
    version : str, optional
        Code-version string; change it when the computation changes.

    Returns
    -------
    str
        32 lowercase hex digits (the first 128 bits of the SHA-256 of the
        canonical JSON of ``(namespace, version, settings)``).  Stable across
        processes, platforms and Python hash seeds.

    Raises
    ------
    ValueError
        If ``namespace`` or ``version`` is malformed.
    TypeError
        If ``settings`` contains an unsupported type.
    """
    _check_namespace(namespace)
    _check_version(version)
    payload = {"namespace": namespace, "version": version, "settings": canonical_settings(settings)}
    return hashlib.sha256(_canonical_json(payload).encode("ascii")).hexdigest()[:_KEY_LENGTH]


def source_version(*modules: ModuleType) -> str:
    """Return a version string that changes whenever a module's source does.

    Pass it as ``version=`` to :func:`cached` so that editing the code that
    computes a result invalidates the cached result automatically.

    Parameters
    ----------
    *modules : module
        Imported Python modules backed by source files.

    Returns
    -------
    str
        ``"src-"`` followed by 16 hex digits of the SHA-256 of the modules'
        names and source bytes.

    Raises
    ------
    ValueError
        If no module is given or a module has no source file.
    """
    if not modules:
        raise ValueError("source_version needs at least one module, got none")
    digest = hashlib.sha256()
    for module in modules:
        path = getattr(module, "__file__", None)
        if not path or not str(path).endswith(".py"):
            raise ValueError(f"module {getattr(module, '__name__', module)!r} has no .py source file, got {path!r}")
        digest.update(module.__name__.encode("utf-8") + b"\0")
        digest.update(Path(path).read_bytes() + b"\0")
    return "src-" + digest.hexdigest()[:16]


# ---------------------------------------------------------------------------
# storage
# ---------------------------------------------------------------------------


def cache_root(root: str | os.PathLike[str] | None = None) -> Path:
    """Return the cache root directory (not created).

    Parameters
    ----------
    root : path-like, optional
        Explicit root; wins over everything else.

    Returns
    -------
    pathlib.Path
        ``root`` if given, else ``$CMDLIB_CACHE_DIR`` if set and non-empty,
        else ``<repository>/data/cache``.
    """
    if root is not None:
        return Path(root)
    env = os.environ.get(CACHE_DIR_ENV, "")
    if env:
        return Path(env)
    return Path(__file__).resolve().parent.parent / "data" / "cache"


def _is_array_dict(value: Any) -> bool:
    """True if ``value`` can be stored losslessly as an ``.npz`` archive."""
    if not isinstance(value, dict) or not value:
        return False
    for key, item in value.items():
        if not isinstance(key, str) or not key or key in _RESERVED_NPZ_NAMES or "/" in key:
            return False
        if type(item) is not np.ndarray or item.dtype.hasobject:
            return False
    return True


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _atomic_write(path: Path, write: Callable[[Any], None]) -> None:
    """Write ``path`` atomically: temp file in the same dir, fsync, replace."""
    fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp_name, path)
    except BaseException:
        try:
            os.unlink(tmp_name)
        except FileNotFoundError:
            pass
        raise
    _fsync_dir(path.parent)


def _load(path: Path) -> Any:
    try:
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as archive:
                return {name: archive[name] for name in archive.files}
        with path.open("rb") as handle:
            return pickle.load(handle)
    except Exception as exc:
        raise RuntimeError(
            f"cache file {path} exists but cannot be read ({type(exc).__name__}: {exc}); "
            "delete it or call cmdlib.cache.clear_cache() to recompute"
        ) from exc


def cached(
    namespace: str,
    settings: Any,
    compute: Callable[[], Any],
    *,
    root: str | os.PathLike[str] | None = None,
    version: str = "1",
    refresh: bool = False,
) -> Any:
    """Return ``compute()``, loading it from the on-disk cache when present.

    Parameters
    ----------
    namespace : str
        Kind of computation; the sub-directory of the cache root.
    settings : object
        Everything the result depends on (see :func:`canonical_settings`).
        ``compute`` must be a function of these settings only.
    compute : callable
        Called with no arguments on a cache miss.
    root : path-like, optional
        Cache root; default :func:`cache_root`.
    version : str, optional
        Code-version string, part of the key (see :func:`source_version`).
    refresh : bool, optional
        Recompute and overwrite even if a result is stored.

    Returns
    -------
    object
        The value, as computed or as loaded.  A non-empty ``dict`` of ``str``
        keys to numpy arrays (non-object dtype) is stored as ``.npz`` and
        loads back as an equal ``dict`` with the same dtypes and shapes;
        anything else is pickled.

    Raises
    ------
    RuntimeError
        If a stored file exists but cannot be read (it is never silently
        recomputed over).
    Exception
        Whatever ``compute`` raises; nothing is written in that case.
    """
    key = cache_key(namespace, settings, version=version)
    directory = cache_root(root) / namespace
    npz_path = directory / f"{key}.npz"
    pkl_path = directory / f"{key}.pkl"
    if not refresh:
        for path in (npz_path, pkl_path):
            if path.is_file():
                return _load(path)

    value = compute()

    directory.mkdir(parents=True, exist_ok=True)
    if _is_array_dict(value):
        path, stale = npz_path, pkl_path
        fmt = "npz"

        def write(handle: Any) -> None:
            np.savez(handle, **value)

    else:
        path, stale = pkl_path, npz_path
        fmt = "pkl"

        def write(handle: Any) -> None:
            pickle.dump(value, handle, protocol=pickle.HIGHEST_PROTOCOL)

    from cmdlib import __version__ as package_version

    sidecar = {
        "namespace": namespace,
        "key": key,
        "version": version,
        "format": fmt,
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "cmdlib_version": package_version,
        "settings": canonical_settings(settings),
    }
    sidecar_text = json.dumps(sidecar, sort_keys=True, indent=1, allow_nan=False) + "\n"
    _atomic_write(directory / f"{key}.json", lambda handle: handle.write(sidecar_text.encode("ascii")))
    _atomic_write(path, write)
    if refresh:
        try:
            stale.unlink()
        except FileNotFoundError:
            pass
    return value


def clear_cache(namespace: str | None = None, *, root: str | os.PathLike[str] | None = None) -> int:
    """Delete cached results.

    Only files this module writes (``<key>.npz``, ``<key>.pkl``,
    ``<key>.json`` and leftover ``.<key>.*.tmp``) are removed, then empty
    namespace directories; anything else under the root is left alone.

    Parameters
    ----------
    namespace : str, optional
        Clear only this namespace; default all namespaces.
    root : path-like, optional
        Cache root; default :func:`cache_root`.

    Returns
    -------
    int
        Number of files removed.
    """
    base = cache_root(root)
    if namespace is not None:
        _check_namespace(namespace)
        directories = [base / namespace]
    elif base.is_dir():
        directories = sorted(p for p in base.iterdir() if p.is_dir() and _NAMESPACE_RE.fullmatch(p.name))
    else:
        directories = []
    removed = 0
    for directory in directories:
        if not directory.is_dir():
            continue
        for entry in directory.iterdir():
            name = entry.name
            stem, _, suffix = name.partition(".")
            ours = (_KEY_RE.fullmatch(stem) and suffix in {"npz", "pkl", "json"}) or (
                name.startswith(".") and name.endswith(".tmp") and _KEY_RE.fullmatch(name[1:].split(".", 1)[0])
            )
            if ours and entry.is_file():
                entry.unlink()
                removed += 1
        try:
            directory.rmdir()
        except OSError:
            pass
    return removed
