"""The files of a campaign directory, written in one order and verified against each other on every read.

A directory of :func:`cmdlib.analysis.campaign.run_campaign` holds ``runs.npz`` (the run columns,
the settings and the seed), ``summary.json`` (:func:`~cmdlib.analysis.campaign.campaign_summary`
of those runs) and last, atomically like the others, ``campaign.json``, the manifest: format,
settings, seed, run count and the SHA-256 of the exact ``runs.npz`` it describes (one changed,
cut or replaced after it, or a write interrupted between the two, no longer matches).
:func:`read_directory` checks before a campaign is used: the manifest's fields (its settings
re-validated by the caller's parser) and checksum; that ``runs.npz`` has every column with its
dtype and width, the runs ``0 .. n-1`` in order, the manifest's settings, seed and run count; that
``summary.json`` equals the summary recomputed from the runs.  Any failure is one
:class:`CampaignDirectoryError` naming the file and what is wrong.  The checks detect accidents
and edits of one file; they are not a signature.
"""

from __future__ import annotations

import hashlib
import io
import json
import re
import zipfile
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cmdlib.report import json_text, write_bytes, write_json
from cmdlib.validate import check_count, check_seed

__all__ = ["FORMAT", "CAMPAIGN_FILE", "RUNS_FILE", "SUMMARY_FILE", "FILES", "CampaignDirectoryError",
           "StoredCampaign", "holds_campaign", "read_json", "read_runs", "read_directory", "salvage", "settings_of",
           "write_directory"]

#: Version of the file layout (2: the pre-clip columns ``input_violation`` and the position errors).
FORMAT = 2
#: File names of a campaign directory, in the order :func:`write_directory` writes them.
RUNS_FILE, SUMMARY_FILE, CAMPAIGN_FILE = "runs.npz", "summary.json", "campaign.json"
FILES = (CAMPAIGN_FILE, RUNS_FILE, SUMMARY_FILE)
_SHA256 = re.compile(r"[0-9a-f]{64}")


class CampaignDirectoryError(ValueError):
    """A campaign directory that does not verify: the message starts with the file, then what is wrong."""


@dataclass(frozen=True, eq=False)
class StoredCampaign:
    """What :func:`read_directory` verified: the manifest (a dict), the parsed settings, the seed, the columns."""

    manifest: dict
    settings: Any
    seed: int
    columns: dict


def _error(path: Path, message: str) -> CampaignDirectoryError:
    return CampaignDirectoryError(f"{path}: {message}")


def holds_campaign(directory: str | Path) -> bool:
    """Whether ``directory`` holds any file of a campaign (a directory holding some is verified whole)."""
    return any((Path(directory) / name).exists() for name in FILES)


def read_json(path: str | Path) -> dict:
    """The JSON object in ``path``; :class:`CampaignDirectoryError` if it is missing, unreadable or not an object."""
    path = Path(path)
    if not path.is_file():
        raise _error(path, "missing (the campaign directory is incomplete)")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise _error(path, f"not readable JSON ({str(exc)[:120]})") from None
    if not isinstance(data, dict):
        raise _error(path, f"expected a JSON object, got {type(data).__name__}")
    return data


def _column(path: Path, arrays: Mapping, name: str, dtype, width: int) -> np.ndarray:
    a = arrays[name]
    shape = "(n,)" if not width else f"(n, {width})"
    if a.dtype != dtype or a.ndim != (2 if width else 1) or (width and a.shape[1] != width):
        raise _error(path, f"column {name!r} is {a.dtype} of shape {a.shape}, expected {np.dtype(dtype)} {shape}")
    return a


def read_runs(path: str | Path, fields: Mapping[str, tuple], *, sha256: str | None = None) -> tuple:
    """``(columns, settings_data, seed)`` of ``path`` (a ``runs.npz``): the columns of ``fields`` (name ->
    ``(dtype, width)``, 0 for a scalar, e.g. ``RECORD_FIELDS``), the settings' JSON dict and the seed;
    with ``sha256`` the file's checksum is checked before it is parsed.

    Raises
    ------
    CampaignDirectoryError
        A missing, cut or unreadable file, another checksum or format, a missing column or one of
        another dtype, width or length, runs not ``0 .. n-1`` in order.
    """
    path = Path(path)
    if not path.is_file():
        raise _error(path, "missing (the campaign directory is incomplete)")
    payload = path.read_bytes()
    if sha256 is not None and hashlib.sha256(payload).hexdigest() != sha256:
        raise _error(path, f"its SHA-256 is not the runs_sha256 of {CAMPAIGN_FILE}: the file was changed or cut "
                           f"after its manifest was written (or a write was interrupted between the two)")
    try:
        with np.load(io.BytesIO(payload), allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except (zipfile.BadZipFile, zlib.error, OSError, ValueError, KeyError, EOFError) as exc:
        raise _error(path, f"not a readable campaign file ({type(exc).__name__}: {str(exc)[:120]})") from None
    fmt = arrays.get("format")
    if fmt is None or fmt.shape != () or fmt.dtype.kind not in "iu" or int(fmt) != FORMAT:
        raise _error(path, f"campaign file format {None if fmt is None else fmt.tolist()!r}, expected {FORMAT}: "
                           f"recompute it with this version of cmdlib")
    missing = sorted(set(fields) - set(arrays))
    if missing:
        raise _error(path, f"campaign file without columns {missing}")
    columns = {name: _column(path, arrays, name, dtype, width) for name, (dtype, width) in fields.items()}
    lengths = {a.shape[0] for a in columns.values()}
    if len(lengths) != 1 or not np.array_equal(columns["index"], np.arange(columns["index"].shape[0])):
        raise _error(path, "the runs are not 0, 1, ..., n-1 in order in every column")
    try:
        settings, seed = json.loads(str(arrays["settings_json"])), check_seed("seed", arrays["seed"].item())
    except (KeyError, ValueError) as exc:
        raise _error(path, f"settings_json or seed unreadable ({str(exc)[:120]})") from None
    return columns, settings, seed


def _manifest(path: Path, parse_settings: Callable) -> tuple:
    """The manifest in ``path`` with its settings parsed and its fields checked: ``(manifest, settings)``."""
    manifest = read_json(path)
    if manifest.get("format") != FORMAT:
        raise _error(path, f"format must be {FORMAT}, got {manifest.get('format')!r}")
    try:
        settings = parse_settings(manifest.get("settings"))
    except (TypeError, ValueError) as exc:
        raise _error(path, f"settings: {str(exc)[:200]}") from None
    try:
        check_seed("seed", manifest.get("seed"))
        check_count("runs", manifest.get("runs"), 1)
    except ValueError as exc:
        raise _error(path, str(exc)[:200]) from None
    if not isinstance(manifest.get("runs_sha256"), str) or not _SHA256.fullmatch(manifest["runs_sha256"]):
        raise _error(path, f"runs_sha256 must be the SHA-256 of {RUNS_FILE} (64 hex digits), "
                           f"got {str(manifest.get('runs_sha256'))[:80]!r}")
    return manifest, settings


def read_directory(directory: str | Path, *, fields: Mapping[str, tuple], parse_settings: Callable,
                   summarise: Callable) -> StoredCampaign:
    """Read and verify the campaign in ``directory`` (module docstring): a :class:`StoredCampaign`, or a
    CampaignDirectoryError naming the first file that does not verify and what is wrong with it.

    ``fields`` are the columns of ``runs.npz`` (:func:`read_runs`), ``parse_settings`` the settings
    from their JSON dict (ValueError naming a bad field: ``CampaignSettings.from_dict``),
    ``summarise(settings, seed, columns)`` the summary ``summary.json`` must equal.
    """
    directory = Path(directory)
    mpath, rpath, spath = (directory / name for name in (CAMPAIGN_FILE, RUNS_FILE, SUMMARY_FILE))
    manifest, settings = _manifest(mpath, parse_settings)
    seed, n = manifest["seed"], manifest["runs"]
    columns, stored_settings, stored_seed = read_runs(rpath, fields, sha256=manifest["runs_sha256"])
    if len(columns["index"]) != n:
        raise _error(rpath, f"holds {len(columns['index'])} runs, {CAMPAIGN_FILE} says {n}")
    try:
        same = parse_settings(stored_settings) == settings
    except (TypeError, ValueError):
        same = False
    if not same or stored_seed != seed:
        raise _error(rpath, f"its settings or seed (seed {stored_seed}) are not those of {CAMPAIGN_FILE} (seed {seed})")
    summary = read_json(spath)
    expected = json.loads(json_text(summarise(settings, seed, columns)))
    differ = sorted(k for k in set(expected) | set(summary) if expected.get(k) != summary.get(k))
    if differ:
        said = ", ".join(f"{k} {summary.get(k)!r}" for k in ("runs", "seed") if k in differ)
        raise _error(spath, f"does not match the {n} runs (seed {seed}) of {RUNS_FILE}: {', '.join(differ)} "
                            f"differ{' (' + said[:120] + ')' if said else ''}")
    return StoredCampaign(manifest, settings, seed, columns)


def salvage(directory: str | Path, settings: Any, seed: int, damage: Exception, *, fields: Mapping[str, tuple],
            parse_settings: Callable) -> tuple:
    """What a damaged ``directory`` still holds of the campaign ``(settings, seed)``: ``(columns, n_discarded, note)``.

    The runs are kept (``columns``, none discarded) only when ``runs.npz`` reads, holds
    ``(settings, seed)`` and has the checksum its manifest records: then only the manifest or
    the summary was damaged.  Otherwise ``columns`` is None and ``n_discarded`` the number of
    runs the directory held (from ``runs.npz`` if it still reads, else its manifest, else 0).
    ``note`` says which, after ``damage`` (the error of :func:`read_directory`).
    """
    directory = Path(directory)
    rpath, mpath = directory / RUNS_FILE, directory / CAMPAIGN_FILE
    try:
        sha = read_json(mpath).get("runs_sha256")
        columns, data, stored_seed = read_runs(rpath, fields, sha256=str(sha))
        kept = parse_settings(data) == settings and stored_seed == seed
    except (TypeError, ValueError):
        kept = False
    if kept:
        return columns, 0, f"{damage}: its {len(columns['index'])} runs verify and are kept, the other files rewritten"
    try:
        n = len(read_runs(rpath, fields)[0]["index"])
    except CampaignDirectoryError:
        try:
            n = check_count("runs", read_json(mpath).get("runs"))
        except ValueError:
            n = 0
    return None, n, f"{damage}: its runs ({n} known) are discarded and recomputed"


def settings_of(directory: str | Path, *, fields: Mapping[str, tuple], parse_settings: Callable,
                summarise: Callable) -> tuple:
    """``(settings, seed, runs)`` of the campaign in ``directory``: verified by :func:`read_directory`,
    else from its manifest alone, else from its ``runs.npz`` alone (to resume a damaged directory);
    CampaignDirectoryError (that of :func:`read_directory`, and so) if neither file gives them."""
    directory = Path(directory)
    try:
        stored = read_directory(directory, fields=fields, parse_settings=parse_settings, summarise=summarise)
        return stored.settings, stored.seed, len(stored.columns["index"])
    except CampaignDirectoryError as exc:
        damage = exc
    try:
        manifest = read_json(directory / CAMPAIGN_FILE)
        return (parse_settings(manifest.get("settings")), check_seed("seed", manifest.get("seed")),
                check_count("runs", manifest.get("runs"), 1))
    except (TypeError, ValueError):
        pass
    try:
        columns, data, seed = read_runs(directory / RUNS_FILE, fields)
        return parse_settings(data), seed, len(columns["index"])
    except (TypeError, ValueError):
        raise CampaignDirectoryError(f"{damage}; neither {CAMPAIGN_FILE} nor {RUNS_FILE} gives the campaign's "
                                     f"settings: give them and the seed to recompute it") from None


def write_directory(directory: str | Path, arrays: Mapping[str, np.ndarray], summary: Any,
                    manifest: Mapping[str, Any]) -> str:
    """Write ``runs.npz`` (``arrays``, compressed), ``summary.json`` and last ``campaign.json``, each atomically.

    The manifest gains ``files``, ``runs`` (the row count of ``arrays["index"]``) and ``runs_sha256``, the
    checksum of the exact bytes written to ``runs.npz``, which is returned.
    """
    directory = Path(directory)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    payload = buffer.getvalue()
    write_bytes(directory / RUNS_FILE, payload)
    write_json(directory / SUMMARY_FILE, summary)
    sha = hashlib.sha256(payload).hexdigest()
    write_json(directory / CAMPAIGN_FILE, {**manifest, "files": list(FILES), "runs": int(len(arrays["index"])),
                                           "runs_sha256": sha})
    return sha
