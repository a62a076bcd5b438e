"""Keyed, verified, atomic on-disk cache for expensive computations: :func:`cached`.

    result = cached("controller-mas", settings, lambda: compute(settings), version=source_version(mod))

*Key*: the first 128 bits of the SHA-256 of the canonical JSON of ``(namespace, version,
canonical_settings(settings))``; settings are hashed by value (floats by ``repr``, arrays by
dtype, shape and bytes, dataclasses field by field).  Key by the settings that determine a
result, never by float intermediates (their last bits depend on the BLAS build); ``version``
(e.g. :func:`source_version` of the modules doing the work) invalidates results after a code change.

*Entry*: one file ``<root>/<namespace>/<key>.cache``: the magic line ``cmdlib-cache``, the
SHA-256 of the next line, one line of strict canonical JSON (format :data:`FORMAT_VERSION`,
namespace, key, version, settings, creation time, the value's structure with references
``"a0"``, ``"a1"``, ... into the payload, the payload's SHA-256 and length; read it with
``sed -n 3p FILE | python -m json.tool``), then the payload, an npz archive.  One file, so
one rename replaces entry and payload together.

*Codec* (:func:`encode_value`, :func:`decode_value`): ``None``, ``bool``, ``int``, ``float``,
``complex``, ``str``, ``list``, ``tuple``, ``dict`` with ``str`` keys, numpy arrays and scalars of
non-object dtype, enums and dataclasses of ``cmdlib.*``, matched by exact type; anything else
is a :class:`TypeError` at store time.  Dataclasses are rebuilt field by field without running
``__post_init__`` (the hashes prove the validated fields).

Guarantees: nothing executable is loaded (no pickle, a strict JSON parser, only ``cmdlib.*``
dataclasses and enums looked up); every entry is verified on load (checksums, format,
namespace, key, version, settings, payload, dtypes and shapes, a clean decode, and the caller's
``check`` that the value fits what its settings imply), and any mismatch is a miss with one
warning (logger ``cmdlib.cache``): recomputed and overwritten (the hashes catch accidents and
misplaced files, they are not a signature: whoever can write the cache can forge a consistent
entry); writes are atomic
(:func:`cmdlib.report.atomic_write`); an unwritable cache logs one warning per directory and
the run goes on; a root that is not a directory raises :class:`CacheDirError`.  The root is
``$CMDLIB_CACHE_DIR`` when set and non-empty, else ``<repository>/data/cache``.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import importlib
import io
import json
import logging
import math
import os
import re
from collections.abc import Callable, Mapping
from datetime import datetime, timezone
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from cmdlib.report import atomic_write

__all__ = ["CACHE_DIR_ENV", "CORE_SOURCES", "code_version", "SNAPSHOT_ROOT", "snapshot", "package_version",
           "FORMAT_VERSION", "CacheDirError", "cache_key", "cache_root", "cached", "canonical_settings",
           "clear_cache", "decode_value", "encode_value", "source_version"]

CACHE_DIR_ENV = "CMDLIB_CACHE_DIR"
"""Name of the environment variable that overrides the cache root."""

FORMAT_VERSION = 2
"""On-disk format of an entry (format 1 was ``.npz``/``.pkl`` beside an unread ``.json``)."""

_LOG = logging.getLogger(__name__)
_UNWRITABLE: set[Path] = set()  # namespace directories already reported as unwritable
_MAGIC = b"cmdlib-cache\n"
_SUFFIX = ".cache"
_LEGACY_SUFFIXES = frozenset({"npz", "pkl", "json"})
_KEY_LENGTH = 32  # hex digits of SHA-256 kept in a key (128 bits)
_NAMESPACE_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")
_KEY_RE = re.compile(rf"[0-9a-f]{{{_KEY_LENGTH}}}")
_IDENT = r"[A-Za-z_][A-Za-z0-9_]*"
_CLASS_RE = re.compile(rf"(cmdlib(?:\.{_IDENT})+):({_IDENT}(?:\.{_IDENT})*)")
_SUPPORTED = ("None, bool, int, float, complex, str, list, tuple, dict with str keys, numpy arrays "
              "and scalars of non-object dtype, enums and dataclasses defined in cmdlib modules")


class CacheDirError(ValueError):
    """The cache root (``$CMDLIB_CACHE_DIR`` or an explicit root) is not a directory."""


class _Invalid(Exception):
    """A stored entry that must not be used (the reason is the message)."""


# --------------------------------------------------------------------------- canonical form of settings
def canonical_settings(settings: Any) -> Any:
    """Convert settings to a JSON-serialisable canonical form, injective on the supported types.

    Everything but ``None``, ``bool``, ``int``, ``str`` and lists is wrapped in a one-key tagged
    dict, so user dicts cannot be confused with encoded values.  Floats are encoded exactly by
    their shortest round-trip ``repr``; numpy ``float64``/``complex128``/integer/bool scalars
    like the builtins, other widths like 0-d arrays; arrays by dtype, shape and the SHA-256 of
    their C-ordered bytes; enums and dataclasses by class name and value (every field); dict
    key order is irrelevant.  Any other type (functions, sets, object arrays, ...) is a
    :class:`TypeError` naming it.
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
            raise TypeError(f"settings: numpy arrays of dtype object cannot be hashed, got shape {settings.shape}")
        # tobytes() is C-ordered whatever the memory layout (and keeps 0-d shape)
        digest = hashlib.sha256(settings.tobytes(order="C")).hexdigest()
        return {"__ndarray__": {"dtype": settings.dtype.str, "shape": list(settings.shape), "sha256": digest}}
    if dataclasses.is_dataclass(settings) and not isinstance(settings, type):
        cls = type(settings)
        fields = {f.name: canonical_settings(getattr(settings, f.name)) for f in dataclasses.fields(settings)}
        return {"__dataclass__": [f"{cls.__module__}.{cls.__qualname__}", fields]}
    if isinstance(settings, tuple):
        return {"__tuple__": [canonical_settings(item) for item in settings]}
    if isinstance(settings, list):
        return [canonical_settings(item) for item in settings]
    if isinstance(settings, Mapping):
        out = {}
        for key, value in settings.items():
            if not isinstance(key, str):
                raise TypeError(f"settings: dict keys must be str, got {type(key).__name__} key {key!r}")
            out[key] = canonical_settings(value)
        return {"__dict__": out}
    raise TypeError(f"settings: cannot build a cache key from a value of type "
                    f"{type(settings).__module__}.{type(settings).__qualname__}")


def _canonical_json(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)


def _check_namespace(namespace: str) -> None:
    if not isinstance(namespace, str) or not _NAMESPACE_RE.fullmatch(namespace) or ".." in namespace:
        raise ValueError("namespace must be a non-empty name of letters, digits, '_', '-', '.' "
                         f"(no '..', not starting with '.' or '-'), got {namespace!r}")


def _identity(namespace: str, settings: Any, version: str) -> tuple[str, Any]:
    """``(key, canonical settings)`` of an entry."""
    _check_namespace(namespace)
    if not isinstance(version, str) or not version:
        raise ValueError(f"version must be a non-empty str, got {version!r}")
    canonical = canonical_settings(settings)
    payload = {"namespace": namespace, "version": version, "settings": canonical}
    key = hashlib.sha256(_canonical_json(payload).encode("ascii")).hexdigest()[:_KEY_LENGTH]
    return key, canonical


def cache_key(namespace: str, settings: Any, *, version: str = "1") -> str:
    """The 32 hex digits that key ``settings`` (:func:`canonical_settings`) under ``namespace`` and
    ``version``, stable across processes, platforms and hash seeds (module docstring).

    ValueError for a malformed ``namespace`` (letters, digits, ``_``, ``-``, ``.``) or
    ``version``; TypeError for an unsupported type in ``settings``.
    """
    return _identity(namespace, settings, version)[0]


#: The parts of ``cmdlib`` every cached study result depends on (:func:`code_version`), named by
#: path inside the package: their files are hashed, never imported from this layer.
CORE_SOURCES = ("params.py", "model", "qp", "sets", "controller")
_PACKAGE_DIR = Path(__file__).resolve().parent


def _source_files(module: ModuleType) -> dict[str, Path]:
    """The ``.py`` files of a module (a package: every file below it), by module-relative name."""
    path = getattr(module, "__file__", None)
    if not path or not str(path).endswith(".py"):
        raise ValueError(f"module {getattr(module, '__name__', module)!r} has no .py source file, got {path!r}")
    path = Path(path)
    if path.name != "__init__.py":
        return {module.__name__: path}
    return {f"{module.__name__}/{sub.relative_to(path.parent).as_posix()}": sub
            for sub in sorted(path.parent.rglob("*.py"))}


def _digest(files: Mapping[str, Path]) -> str:
    digest = hashlib.sha256()
    for name in sorted(files):
        digest.update(name.encode("utf-8") + b"\0")
        digest.update(files[name].read_bytes() + b"\0")
    return "src-" + digest.hexdigest()[:16]


def source_version(*modules: ModuleType) -> str:
    """Return ``"src-"`` and 16 hex digits of the SHA-256 of the modules' source files.

    Pass it as ``version=`` to :func:`cached` so that editing the code that computes a result
    invalidates it.  A package counts with every ``.py`` file below it.  Raises ValueError if no
    module is given or a module has no ``.py`` source file.
    """
    if not modules:
        raise ValueError("source_version needs at least one module, got none")
    files: dict[str, Path] = {}
    for module in modules:
        files.update(_source_files(module))
    return _digest(files)


def code_version(*modules: ModuleType) -> str:
    """Cache version of a study result: the source of ``modules`` and of :data:`CORE_SOURCES`.

    Editing the model, the QP backends, the sets, the controller, the parameters or any of
    ``modules`` (a caller passes its own module and what else its result depends on)
    invalidates the results cached under this version.
    """
    files: dict[str, Path] = {}
    for module in modules:
        files.update(_source_files(module))
    for part in CORE_SOURCES:
        root = _PACKAGE_DIR / part
        for sub in ([root] if root.suffix == ".py" else sorted(root.rglob("*.py"))):
            files[f"cmdlib/{sub.relative_to(_PACKAGE_DIR).as_posix()}"] = sub
    return _digest(files)


def package_version() -> str:
    """:func:`source_version` of the whole ``cmdlib`` package (every ``.py`` file): what a worker
    of a cluster must share with the client (:class:`cmdlib.analysis.executors.DaskExecutor`)."""
    return _digest({f"cmdlib/{p.relative_to(_PACKAGE_DIR).as_posix()}": p for p in sorted(_PACKAGE_DIR.rglob("*.py"))})


# ------------------------------------------------------------------- schema codec: values <-> (JSON structure, arrays)
def _type_name(cls: type) -> str:
    return f"{cls.__module__}.{cls.__qualname__}"


def _resolve_class(name: Any) -> type:
    """The class named ``"cmdlib.module:Qual.name"``; nothing outside ``cmdlib.*`` is imported."""
    match = _CLASS_RE.fullmatch(name) if isinstance(name, str) else None
    if match is None:
        raise _Invalid(f"class {name!r} is not a 'cmdlib.<module>:<name>' reference")
    obj: Any = importlib.import_module(match.group(1))
    for part in match.group(2).split("."):
        obj = getattr(obj, part)
    if not isinstance(obj, type) or (obj.__module__, obj.__qualname__) != match.groups():
        raise _Invalid(f"{name!r} is not a class defined there")
    return obj


def _class_ref(cls: type, where: str) -> str:
    """``"module:qualname"`` of a cmdlib class that :func:`_resolve_class` finds again."""
    ref = f"{cls.__module__}:{cls.__qualname__}"
    try:
        found = _resolve_class(ref)
    except (_Invalid, ImportError, AttributeError):
        found = None
    if found is not cls:
        raise TypeError(f"cannot cache {where}: {_type_name(cls)} is not a class defined at module level in a "
                        "cmdlib module, and only cmdlib dataclasses and enums are decoded")
    return ref


class _Encoder:
    """Turns a value into a JSON structure plus named arrays (the payload)."""

    def __init__(self) -> None:
        self.arrays: dict[str, np.ndarray] = {}
        self._names: dict[int, str] = {}  # id of an array held in self.arrays -> its name

    def _store(self, array: np.ndarray, where: str, shared: bool) -> str:
        if array.dtype.hasobject:
            raise TypeError(f"cannot cache {where}: numpy arrays of dtype object cannot be stored without pickle")
        if shared and id(array) in self._names:
            return self._names[id(array)]
        name = f"a{len(self.arrays)}"
        self.arrays[name] = array
        self._names[id(array)] = name
        return name

    def _float(self, x: float) -> Any:
        return x if math.isfinite(x) else {"float": repr(x)}

    def _dataclass(self, x: Any, where: str) -> Any:
        cls = type(x)
        ref = _class_ref(cls, where)
        names = [f.name for f in dataclasses.fields(x)]
        extra = sorted(set(getattr(x, "__dict__", {})) - set(names))
        if extra:
            raise TypeError(f"cannot cache {where}: {_type_name(cls)} instance has attributes {extra} "
                            "outside its dataclass fields")
        fields = {n: self.encode(getattr(x, n), f"{where}.{n}") for n in names}
        return {"dataclass": {"class": ref, "fields": fields}}

    def encode(self, x: Any, where: str = "value") -> Any:
        t = type(x)
        if x is None or t in (bool, int, str):
            return x
        if t is float:
            return self._float(x)
        if t is complex:
            return {"complex": [self._float(x.real), self._float(x.imag)]}
        if t is list:
            return [self.encode(v, f"{where}[{i}]") for i, v in enumerate(x)]
        if t is tuple:
            return {"tuple": [self.encode(v, f"{where}[{i}]") for i, v in enumerate(x)]}
        if t is dict:
            bad = [k for k in x if type(k) is not str]
            if bad:
                raise TypeError(f"cannot cache {where}: dict keys must be str, got {type(bad[0]).__name__} key {bad[0]!r}")
            return {"dict": [[k, self.encode(v, f"{where}[{k!r}]")] for k, v in x.items()]}
        if t is np.ndarray:
            meta = {"dtype": x.dtype.str, "shape": list(x.shape), "writeable": bool(x.flags.writeable)}
            return {"ndarray": {"ref": self._store(x, where, shared=True), **meta}}
        if isinstance(x, np.generic):
            return {"scalar": {"ref": self._store(np.asarray(x), where, shared=False), "dtype": x.dtype.str}}
        if isinstance(x, enum.Enum):
            return {"enum": {"class": _class_ref(t, where), "name": x.name}}
        if dataclasses.is_dataclass(x) and not isinstance(x, type):
            return self._dataclass(x, where)
        raise TypeError(f"cannot cache {where}: a value of type {_type_name(t)} has no safe encoding "
                        f"(supported: {_SUPPORTED})")


def encode_value(value: Any) -> tuple[Any, dict[str, np.ndarray]]:
    """Encode a value as a JSON structure plus the arrays it references.

    ``value``: the types listed in the module docstring, nested freely (TypeError for a value that
    cannot be encoded exactly, naming its position and type).

    Returns
    -------
    structure : object
        Strict-JSON data: ``None``, ``bool``, ``int``, ``str``, finite ``float`` and lists
        stand for themselves; every other value is a one-key dict tagged ``float``
        (``"inf"``, ``"-inf"``, ``"nan"``), ``complex``, ``tuple``, ``dict`` (a list of
        ``[key, value]`` pairs), ``ndarray`` / ``scalar`` (a ``ref`` into ``arrays`` with its
        dtype, shape and writeable flag), ``enum`` or ``dataclass`` (``"module:qualname"``
        and the members or fields).
    arrays : dict of str to ndarray
        The arrays, named ``"a0"``, ``"a1"``, ...
    """
    encoder = _Encoder()
    structure = encoder.encode(value)
    return structure, encoder.arrays


class _Decoder:
    """Rebuilds a value from a structure and the loaded arrays; any inconsistency is :class:`_Invalid`."""

    def __init__(self, arrays: Mapping[str, np.ndarray]) -> None:
        self.arrays = arrays
        self._memo: dict[str, np.ndarray] = {}

    def _array(self, body: Any, *, scalar: bool) -> Any:
        ref = body.get("ref") if type(body) is dict else None
        if ref not in self.arrays:
            raise _Invalid(f"array reference {ref!r} is not in the payload")
        array = self.arrays[ref]
        shape = [] if scalar else body.get("shape")
        if type(array) is not np.ndarray or array.dtype.str != body.get("dtype") or list(array.shape) != shape:
            raise _Invalid(f"payload member {ref} is not the {body.get('dtype')} array of shape {shape} "
                           "the entry describes")
        if scalar:
            return array[()]
        if ref not in self._memo:
            if body.get("writeable") is not True:
                array.flags.writeable = False
            self._memo[ref] = array
        return self._memo[ref]

    def _float(self, x: Any) -> float:
        if type(x) is float:
            return x
        if type(x) is dict and x.get("float") in ("inf", "-inf", "nan") and len(x) == 1:
            return float(x["float"])
        raise _Invalid(f"bad float {x!r}")

    def _dataclass(self, body: Any) -> Any:
        cls = _resolve_class(body.get("class"))
        if not dataclasses.is_dataclass(cls):
            raise _Invalid(f"{body.get('class')!r} is not a dataclass")
        names = [f.name for f in dataclasses.fields(cls)]
        fields = body.get("fields")
        if type(fields) is not dict or sorted(fields) != sorted(names):
            raise _Invalid(f"stored fields of {body.get('class')} differ from its fields {names}")
        obj = object.__new__(cls)
        for name in names:
            object.__setattr__(obj, name, self.decode(fields[name]))
        return obj

    def _enum(self, body: Any) -> Any:
        cls = _resolve_class(body.get("class"))
        if not issubclass(cls, enum.Enum) or body.get("name") not in cls.__members__:
            raise _Invalid(f"{body.get('class')!r} has no enum member {body.get('name')!r}")
        return cls.__members__[body["name"]]

    def _dict(self, body: Any) -> dict:
        if type(body) is not list or any(type(p) is not list or len(p) != 2 or type(p[0]) is not str for p in body):
            raise _Invalid("bad dict")
        out = {k: self.decode(v) for k, v in body}
        if len(out) != len(body):
            raise _Invalid("duplicate dict key")
        return out

    def decode(self, node: Any) -> Any:
        if node is None or type(node) in (bool, int, float, str):
            return node
        if type(node) is list:
            return [self.decode(v) for v in node]
        if type(node) is not dict or len(node) != 1:
            raise _Invalid(f"unexpected JSON node {node!r:.80}")
        (tag, body), = node.items()
        if tag == "float":
            return self._float(node)
        if tag == "complex" and type(body) is list and len(body) == 2:
            return complex(self._float(body[0]), self._float(body[1]))
        if tag == "tuple" and type(body) is list:
            return tuple(self.decode(v) for v in body)
        if tag == "dict":
            return self._dict(body)
        if tag in ("ndarray", "scalar") and type(body) is dict:
            return self._array(body, scalar=tag == "scalar")
        if tag == "enum" and type(body) is dict:
            return self._enum(body)
        if tag == "dataclass" and type(body) is dict:
            return self._dataclass(body)
        raise _Invalid(f"unknown tag {tag!r}")


def decode_value(structure: Any, arrays: Mapping[str, np.ndarray]) -> Any:
    """Rebuild the value of :func:`encode_value` (exactly: types, dtypes, shapes, flags, bits).

    Dataclasses and enums are resolved only from ``cmdlib.*`` modules (see the module
    docstring); dataclasses are rebuilt field by field without running their code.  ValueError if
    the structure is malformed, names a class outside ``cmdlib.*`` or a class that is not a
    dataclass (enum), or does not match the arrays.
    """
    try:
        return _Decoder(arrays).decode(structure)
    except (_Invalid, ImportError, AttributeError) as exc:
        raise ValueError(f"cannot decode cached value: {exc}") from exc


# --------------------------------------------------------------------------- storage
def _check_root(path: Path, variable: str | None = None) -> Path:
    """``path``, unless it or its nearest existing ancestor is not a directory."""
    for probe in (path, *path.parents):
        if probe.is_dir():
            return path
        if probe.exists():
            label = f"{variable}={str(path)!r}" if variable else f"cache root {str(path)!r}"
            where = "is not a directory" if probe == path else f"is inside {str(probe)!r}, which is not a directory"
            raise CacheDirError(f"{label} {where}: the cache root must be a directory")
    return path


def cache_root(root: str | os.PathLike[str] | None = None) -> Path:
    """The cache root directory (not created): ``root`` if given, else ``$CMDLIB_CACHE_DIR`` if set
    and non-empty, else ``<repository>/data/cache``.

    Raises :class:`CacheDirError` (one line naming the variable or the root and the path) if the
    root, or its nearest existing ancestor, exists and is not a directory.
    """
    if root is not None:
        return _check_root(Path(root))
    env = os.environ.get(CACHE_DIR_ENV, "")
    if env:
        return _check_root(Path(env), CACHE_DIR_ENV)
    return _check_root(Path(__file__).resolve().parent.parent / "data" / "cache")


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _reject_constant(name: str) -> Any:
    raise _Invalid(f"non-standard JSON constant {name}")


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text if isinstance(exc, _Invalid) else f"{type(exc).__name__}: {text}"


def _read_entry(path: Path, expected: Mapping[str, Any], check: Callable[[Any], Any] | None) -> Any:
    """The value stored in ``path`` after every check of the module docstring."""
    data = path.read_bytes()
    digest_end = len(_MAGIC) + 64
    if not data.startswith(_MAGIC) or data[digest_end:digest_end + 1] != b"\n":
        raise _Invalid("not a cmdlib cache entry (bad magic or checksum line)")
    line_end = data.find(b"\n", digest_end + 1)
    if line_end < 0:
        raise _Invalid("truncated entry line")
    line = data[digest_end + 1:line_end]
    if _sha256(line).encode("ascii") != data[len(_MAGIC):digest_end]:
        raise _Invalid("entry checksum mismatch")
    entry = json.loads(line.decode("ascii"), parse_constant=_reject_constant)
    if type(entry) is not dict:
        raise _Invalid("malformed entry")
    for name, want in expected.items():
        if _canonical_json(entry.get(name)) != _canonical_json(want):
            raise _Invalid(f"stored {name} differs from the requested one")
    payload = data[line_end + 1:]
    if len(payload) != entry.get("payload_bytes") or _sha256(payload) != entry.get("payload_sha256"):
        raise _Invalid("payload checksum mismatch")
    arrays: dict[str, np.ndarray] = {}
    if payload:
        if not payload.startswith(b"PK\x03\x04"):
            raise _Invalid("payload is not an npz archive")
        with np.load(io.BytesIO(payload), allow_pickle=False) as archive:
            arrays = {name: archive[name] for name in archive.files}
    value = decode_value(entry.get("value"), arrays)
    if check is not None:
        try:
            check(value)
        except (ValueError, TypeError) as exc:
            raise _Invalid(f"the stored value does not fit its settings: {_one_line(exc)}") from exc
    return value


def _load(path: Path, expected: Mapping[str, Any], check: Callable[[Any], Any] | None) -> tuple[bool, Any]:
    """``(True, value)`` for a valid entry, ``(False, None)`` for a miss (warned unless absent)."""
    try:
        return True, _read_entry(path, expected, check)
    except (FileNotFoundError, NotADirectoryError):
        return False, None
    except Exception as exc:  # noqa: BLE001 -- any unreadable, corrupt or foreign entry is a miss
        _LOG.warning("cmdlib.cache: ignoring %s (%s); recomputing", path, _one_line(exc))
        return False, None


def _write_entry(path: Path, entry: dict[str, Any], arrays: Mapping[str, np.ndarray]) -> None:
    """Write magic, checksum, entry and payload as one file, atomically; a failure is a warning."""
    payload = b""
    if arrays:
        buffer = io.BytesIO()
        np.savez(buffer, **arrays)
        payload = buffer.getvalue()
    line = _canonical_json({**entry, "payload_bytes": len(payload), "payload_sha256": _sha256(payload)}).encode("ascii")
    blob = b"".join((_MAGIC, _sha256(line).encode("ascii"), b"\n", line, b"\n", payload))
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, lambda handle: handle.write(blob))
    except OSError as exc:
        if path.parent not in _UNWRITABLE:  # one warning per directory, not one per result
            _UNWRITABLE.add(path.parent)
            _LOG.warning("cmdlib.cache: cannot write %s (%s); results are returned but not cached there",
                         path, _one_line(exc))


def cached(namespace: str, settings: Any, compute: Callable[[], Any], *, root: str | os.PathLike[str] | None = None,
           version: str = "1", refresh: bool = False, check: Callable[[Any], Any] | None = None) -> Any:
    """Return ``compute()``, loading it from the on-disk cache when a valid entry is stored.

    The value, as computed or loaded, has identical types, dtypes, shapes and bits.

    Parameters
    ----------
    namespace : str
        Kind of computation; the sub-directory of the cache root.
    settings : object
        Everything the result depends on (:func:`canonical_settings`); ``compute`` must be a
        function of these only.
    compute : callable
        Called with no arguments on a miss (an entry that fails a check is one, with a warning).
    version : str, optional
        Code-version string, part of the key (:func:`source_version`).
    refresh : bool, optional
        Recompute and overwrite even if a result is stored.
    check : callable, optional
        ``check(value)`` raises ``ValueError`` or ``TypeError`` unless a loaded value fits what
        ``settings`` imply (the shapes and dtypes of its arrays, ...): an entry whose payload
        is another entry's passes every checksum, and fails here.  A failed check is a miss
        with one warning.  Not applied to a computed value.

    Raises
    ------
    TypeError
        If the computed value cannot be encoded (naming its position and type), or
        ``settings`` cannot be hashed; :class:`CacheDirError` as :func:`cache_root`; whatever
        ``compute`` raises (nothing is written then).
    """
    key, canonical = _identity(namespace, settings, version)
    path = cache_root(root) / namespace / f"{key}{_SUFFIX}"
    expected = {"format": FORMAT_VERSION, "namespace": namespace, "key": key, "version": version, "settings": canonical}
    if not refresh:
        found, value = _load(path, expected, check)
        if found:
            return value
    value = compute()
    structure, arrays = encode_value(value)
    entry = {**expected, "created": datetime.now(timezone.utc).isoformat(timespec="seconds"), "value": structure}
    _write_entry(path, entry, arrays)
    return value


def clear_cache(namespace: str | None = None, *, root: str | os.PathLike[str] | None = None) -> int:
    """Delete the cached results of ``namespace`` (default: all) and return how many files went.

    Only files this module writes (``<key>.cache`` and leftover ``.<key>.*.tmp``, and the
    ``<key>.npz``, ``<key>.pkl`` and ``<key>.json`` of the previous format) are removed,
    then empty namespace directories; anything else under the root is left alone.
    """
    base = cache_root(root)
    if namespace is not None:
        _check_namespace(namespace)
        directories = [base / namespace]
    elif base.is_dir():
        directories = sorted(p for p in base.iterdir() if p.is_dir() and _NAMESPACE_RE.fullmatch(p.name))
    else:
        directories = []
    suffixes = _LEGACY_SUFFIXES | {_SUFFIX[1:]}
    removed = 0
    for directory in directories:
        if not directory.is_dir():
            continue
        for entry in directory.iterdir():
            name = entry.name
            stem, _, suffix = name.partition(".")
            ours = (_KEY_RE.fullmatch(stem) and suffix in suffixes) or (
                name.startswith(".") and name.endswith(".tmp") and _KEY_RE.fullmatch(name[1:].split(".", 1)[0])
            )
            if ours and entry.is_file():
                entry.unlink(missing_ok=True)
                removed += 1
        try:
            directory.rmdir()
        except OSError:
            pass
    return removed


#: Committed snapshots of the studies too heavy for a clean build (``data/studies/``, in git).
SNAPSHOT_ROOT = _PACKAGE_DIR.parent / "data" / "studies"


def snapshot(namespace: str, settings: Any, compute: Callable[[], Any], *, version: str,
             refresh: bool = False, root: str | os.PathLike[str] | None = None) -> Any:
    """:func:`cached` in the committed :data:`SNAPSHOT_ROOT`, keyed by ``settings`` and a format
    ``version`` but not by the code version: a code change does not recompute it (``refresh``
    does).  Verified on load like every entry; whoever keeps one replays parts of it from the
    current code in the tests, so that it cannot silently go stale."""
    return cached(namespace, settings, compute, root=SNAPSHOT_ROOT if root is None else root,
                  version=version, refresh=refresh)
