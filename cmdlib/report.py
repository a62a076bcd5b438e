"""Formatting and file output, written once: one table formatter, one JSON converter, one atomic writer.

This module is a leaf: it imports nothing from :mod:`cmdlib`, so every layer may use it
(the cache writes through :func:`atomic_write`, the command line writes results through
:func:`write_json`, notebooks show tables through :func:`markdown_table`).  Computation
modules return values; only the command line and the notebooks turn them into text.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

__all__ = ["to_jsonable", "json_text", "atomic_write", "write_bytes", "write_text", "write_json",
           "markdown_table", "round_floats"]


# --------------------------------------------------------------------------- JSON
def to_jsonable(obj: Any) -> Any:
    """Plain JSON data from numpy scalars and arrays, tuples, dataclasses and mappings.

    Non-finite floats become ``None`` (strict JSON has no NaN); a frozen dataclass becomes
    a dict of its fields (recursively); anything else that JSON cannot hold becomes ``str``.
    """
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer, int)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if obj is None or isinstance(obj, str):
        return obj
    return str(obj)


def round_floats(obj: Any, digits: int = 5) -> Any:
    """Round every float in JSON data to ``digits`` significant digits."""
    if isinstance(obj, float):
        return float(f"{obj:.{digits}g}")
    if isinstance(obj, dict):
        return {k: round_floats(v, digits) for k, v in obj.items()}
    if isinstance(obj, list):
        return [round_floats(v, digits) for v in obj]
    return obj


def json_text(obj: Any, *, records_per_line: bool = False, digits: int | None = None) -> str:
    """Strict JSON text of ``obj`` (converted by :func:`to_jsonable`), ending in a newline.

    ``records_per_line`` writes lists of dicts one record a line (compact, diff-friendly benchmark
    files), otherwise indent by 1; ``digits`` rounds floats to this many significant digits first.
    """
    data = to_jsonable(obj)
    if digits is not None:
        data = round_floats(data, digits)
    if not records_per_line:
        return json.dumps(data, indent=1, allow_nan=False) + "\n"

    def one(v):
        return json.dumps(v, allow_nan=False)

    def block(v, pad):
        if isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            return "[\n" + ",\n".join(pad + " " + one(x) for x in v) + "\n" + pad + "]"
        return json.dumps(v, indent=1, allow_nan=False).replace("\n", "\n" + pad)

    if isinstance(data, dict):
        return "{\n" + ",\n".join(f" {json.dumps(k)}: {block(v, ' ')}" for k, v in data.items()) + "\n}\n"
    return block(data, "") + "\n"


# --------------------------------------------------------------------------- atomic files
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


def _file_mode(path: Path) -> int:
    """The mode a replaced file keeps, or the umask's default for a new file (as ``open`` gives)."""
    try:
        return path.stat().st_mode & 0o7777
    except FileNotFoundError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


def atomic_write(path: str | os.PathLike[str], write: Callable[[BinaryIO], None]) -> Path:
    """Write ``path`` atomically: a temporary file in the same folder, fsync, rename.

    A reader (or an interrupted writer) sees either the old file or the new one, never
    a torn one.  ``write`` receives the open binary handle.  Returns the path.
    """
    path = Path(path)
    fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, _file_mode(path))  # mkstemp makes 0600; keep the file's mode or the umask's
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
    return path


def write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Atomically write ``data`` to ``path`` (parent folders created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write(path, lambda fh: fh.write(data))


def write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Atomically write UTF-8 ``text`` to ``path`` (parent folders created)."""
    return write_bytes(path, text.encode("utf-8"))


def write_json(path: str | os.PathLike[str], obj: Any, *, records_per_line: bool = False,
               digits: int | None = None) -> Path:
    """Atomically write ``obj`` as strict JSON (see :func:`json_text`)."""
    return write_text(path, json_text(obj, records_per_line=records_per_line, digits=digits))


# --------------------------------------------------------------------------- tables
def _cell_text(value: Any, spec: str | None) -> str:
    if spec is not None and isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool):
        return format(value, spec)
    if isinstance(value, (float, np.floating)):
        return format(float(value), ".4g")
    if value is None:
        return "-"
    return str(value)


def _escape_cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def markdown_table(rows: Sequence[Mapping[str, Any]], headers: Mapping[str, str] | None = None,
                   formats: Mapping[str, str] | None = None) -> str:
    """Format rows (mappings with the same keys) as a GitHub/MyST Markdown table.

    Parameters
    ----------
    rows : sequence of mapping
        One mapping per row; the first row's keys give the columns, in order.
    headers : mapping, optional
        Column key -> header text (default: the key).
    formats : mapping, optional
        Column key -> format spec such as ``".3g"`` for numbers (default: floats ``.4g``,
        ``None`` as ``-``, everything else ``str``).

    ``""`` for no rows; ``|`` in a cell is escaped so it cannot split it.
    """
    if not rows:
        return ""
    keys = list(rows[0])
    headers = dict(headers or {})
    formats = dict(formats or {})
    lines = ["| " + " | ".join(_escape_cell(str(headers.get(k, k))) for k in keys) + " |", "|" + "---|" * len(keys)]
    for row in rows:
        lines.append("| " + " | ".join(_escape_cell(_cell_text(row[k], formats.get(k))) for k in keys) + " |")
    return "\n".join(lines)
