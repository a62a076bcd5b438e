"""Tests for cmdlib.cache: key sensitivity, round trips, atomicity, concurrency."""

from __future__ import annotations

import dataclasses
import enum
import json
import logging
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from cmdlib import cache
from cmdlib.params import RobotParams

REPO = Path(__file__).resolve().parent.parent


@dataclasses.dataclass(frozen=True)
class Inner:
    gain: float = 0.5
    horizon: int = 10


class Mode(enum.Enum):
    FAST = "fast"
    EXACT = "exact"


@dataclasses.dataclass(frozen=True)
class Settings:
    Ts: float = 0.035
    n_c: int = 5
    name: str = "cmd"
    use_slack: bool = True
    limits: tuple = (1.0, 2.0, 3.0)
    Q: np.ndarray = dataclasses.field(default_factory=lambda: np.diag([1.0, 2.0, 3.0]))
    inner: Inner = Inner()
    mode: Mode = Mode.FAST
    extra: dict = dataclasses.field(default_factory=lambda: {"a": 1.0, "b": None})


def _next_float(x: float) -> float:
    return float(np.nextafter(x, np.inf))


def test_every_field_change_changes_the_key():
    base = Settings()
    variants = {
        "Ts last digit": dataclasses.replace(base, Ts=_next_float(base.Ts)),
        "n_c": dataclasses.replace(base, n_c=6),
        "name": dataclasses.replace(base, name="cmd2"),
        "use_slack": dataclasses.replace(base, use_slack=False),
        "limits element": dataclasses.replace(base, limits=(1.0, 2.0, _next_float(3.0))),
        "limits length": dataclasses.replace(base, limits=(1.0, 2.0)),
        "Q one ulp": dataclasses.replace(base, Q=base.Q + np.diag([0.0, 0.0, np.spacing(3.0)])),
        "Q dtype": dataclasses.replace(base, Q=base.Q.astype(np.float32)),
        "Q shape": dataclasses.replace(base, Q=base.Q.reshape(9, 1)),
        "Q transposed": dataclasses.replace(base, Q=base.Q + np.eye(3, k=1)),
        "inner gain": dataclasses.replace(base, inner=Inner(gain=_next_float(0.5))),
        "inner horizon": dataclasses.replace(base, inner=Inner(horizon=11)),
        "mode": dataclasses.replace(base, mode=Mode.EXACT),
        "dict value": dataclasses.replace(base, extra={"a": 1.0, "b": 0}),
        "dict key": dataclasses.replace(base, extra={"a": 1.0, "c": None}),
    }
    keys = {"base": cache.cache_key("ns", base)}
    for label, settings in variants.items():
        keys[label] = cache.cache_key("ns", settings)
    assert len(set(keys.values())) == len(keys), keys
    # namespace and version are part of the key too
    assert cache.cache_key("ns2", base) != keys["base"]
    assert cache.cache_key("ns", base, version="2") != keys["base"]
    # and the key is a function of the values, not identity or memory layout
    assert cache.cache_key("ns", Settings()) == keys["base"]
    assert cache.cache_key("ns", dataclasses.replace(base, Q=np.asfortranarray(base.Q))) == keys["base"]
    assert cache.cache_key("ns", base.Q.T) == cache.cache_key("ns", np.ascontiguousarray(base.Q.T))


def test_random_float_perturbations_change_the_key():
    rng = np.random.default_rng(12345)
    for x in rng.uniform(-1e3, 1e3, size=200):
        x = float(x)
        assert cache.cache_key("f", x) != cache.cache_key("f", _next_float(x))
        assert cache.cache_key("f", x) == cache.cache_key("f", float(repr(x)))


def test_kinds_are_not_confused():
    values = [
        1, 1.0, True, "1", None, (1,), [1], {"a": 1}, {"__float__": "1.0"}, np.float32(1.0),
        np.array(1.0), np.array([1.0]), 1 + 0j, 0.0, -0.0,
    ]
    keys = [cache.cache_key("k", value) for value in values]
    assert len(set(keys)) == len(keys)
    # numbers that are the same value in numpy and Python share a key
    assert cache.cache_key("k", np.float64(0.25)) == cache.cache_key("k", 0.25)
    assert cache.cache_key("k", np.int64(3)) == cache.cache_key("k", 3)
    # dict key order does not matter
    assert cache.cache_key("k", {"a": 1, "b": 2}) == cache.cache_key("k", {"b": 2, "a": 1})


def test_key_is_stable_across_processes():
    code = textwrap.dedent(
        """
        import numpy as np
        from cmdlib import cache
        print(cache.cache_key("p", {"Q": np.arange(6.0).reshape(2, 3), "t": (0.1, 2), "s": "x"}))
        """
    )
    expected = cache.cache_key("p", {"Q": np.arange(6.0).reshape(2, 3), "t": (0.1, 2), "s": "x"})
    for seed in ("0", "1"):
        out = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, check=True,
            env={**os.environ, "PYTHONHASHSEED": seed},
        )
        assert out.stdout.strip() == expected


def test_unsupported_settings_and_bad_names_are_loud(tmp_path):
    with pytest.raises(TypeError, match="set"):
        cache.cache_key("ns", {1, 2})
    with pytest.raises(TypeError, match="function"):
        cache.cache_key("ns", lambda: 0)
    with pytest.raises(TypeError, match="object"):
        cache.cache_key("ns", np.array([None]))
    with pytest.raises(TypeError, match="keys must be str"):
        cache.cache_key("ns", {1: 2})
    for bad in ("", "..", "a/b", ".hidden", "../up", "a..b"):
        with pytest.raises(ValueError, match="namespace"):
            cache.cached(bad, 1, lambda: 0, root=tmp_path)
    with pytest.raises(ValueError, match="version"):
        cache.cache_key("ns", 1, version="")


def _entry(path: Path) -> dict:
    """The JSON entry line of a cache file (the third line, see the cache module docstring)."""
    return json.loads(path.read_bytes().split(b"\n", 3)[2])


def test_round_trip_arrays_and_values(tmp_path):
    calls = []

    def compute_arrays():
        calls.append("arrays")
        return {"x": np.linspace(0.0, 1.0, 7), "k": np.arange(4, dtype=np.int32).reshape(2, 2), "s": np.array(3.5)}

    settings = Settings()
    first = cache.cached("sweep", settings, compute_arrays, root=tmp_path)
    second = cache.cached("sweep", settings, compute_arrays, root=tmp_path)
    assert calls == ["arrays"]
    assert list(second) == list(first)
    for name in first:
        assert second[name].dtype == first[name].dtype
        assert second[name].shape == first[name].shape
        np.testing.assert_array_equal(second[name], first[name])

    key = cache.cache_key("sweep", settings)
    files = sorted(p.name for p in (tmp_path / "sweep").iterdir())
    assert files == [f"{key}.cache"]
    entry = _entry(tmp_path / "sweep" / f"{key}.cache")
    assert entry["key"] == key and entry["format"] == cache.FORMAT_VERSION and entry["version"] == "1"
    assert entry["namespace"] == "sweep"
    assert entry["settings"] == cache.canonical_settings(settings)

    value = (RobotParams(), [1, 2, 3], {"converged": True})
    out1 = cache.cached("misc", "s", lambda: value, root=tmp_path)
    out2 = cache.cached("misc", "s", lambda: pytest.fail("recomputed"), root=tmp_path)
    assert out1 == value and out2 == value
    assert type(out2) is tuple and type(out2[0]) is RobotParams and type(out2[1]) is list
    assert (tmp_path / "misc" / f"{cache.cache_key('misc', 's')}.cache").is_file()

    # a dataclass defined outside cmdlib is refused when stored, never pickled
    with pytest.raises(TypeError, match="Inner.*cmdlib"):
        cache.cached("misc", "local", lambda: Inner(gain=0.25), root=tmp_path)
    assert not (tmp_path / "misc" / f"{cache.cache_key('misc', 'local')}.cache").exists()

    # a different setting recomputes; refresh recomputes
    cache.cached("sweep", dataclasses.replace(settings, n_c=7), compute_arrays, root=tmp_path)
    cache.cached("sweep", settings, compute_arrays, root=tmp_path, refresh=True)
    assert calls == ["arrays"] * 3


def test_failed_compute_or_write_leaves_no_file(tmp_path):
    def boom():
        raise ArithmeticError("compute failed")

    with pytest.raises(ArithmeticError, match="compute failed"):
        cache.cached("fail", 1, boom, root=tmp_path)
    assert not (tmp_path / "fail").exists() or not any((tmp_path / "fail").iterdir())

    # the value cannot be encoded: reported at store time, nothing written
    unencodable = {"ok": 1, "bad": lambda: 0}
    with pytest.raises(TypeError, match=r"value\['bad'\].*function"):
        cache.cached("fail", 2, lambda: unencodable, root=tmp_path)
    assert not (tmp_path / "fail").exists() or not any((tmp_path / "fail").iterdir())
    # and the next call computes again instead of reading a partial file
    assert cache.cached("fail", 2, lambda: {"v": np.ones(2)}, root=tmp_path)["v"].tolist() == [1.0, 1.0]


def test_unreadable_file_is_a_miss_with_one_warning(tmp_path, caplog):
    key = cache.cache_key("bad", 1)
    (tmp_path / "bad").mkdir()
    path = tmp_path / "bad" / f"{key}.cache"
    path.write_bytes(b"not a cache entry")
    with caplog.at_level(logging.WARNING, logger="cmdlib.cache"):
        assert cache.cached("bad", 1, lambda: 5, root=tmp_path) == 5
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and str(path) in warnings[0].getMessage()
    assert "\n" not in warnings[0].getMessage()
    # the entry was overwritten with a valid one
    assert cache.cached("bad", 1, lambda: pytest.fail("recomputed"), root=tmp_path) == 5


def test_concurrent_writers_do_not_corrupt(tmp_path):
    # Two writers rewrite the same key while a reader keeps loading it: every
    # load must see a complete file (a non-atomic write fails this test).
    script = textwrap.dedent(
        """
        import os, sys, time
        import numpy as np
        from cmdlib import cache
        role, go, n = sys.argv[1], sys.argv[2], 400_000
        expected = np.arange(n, dtype=float)
        while not os.path.exists(go):  # start together
            time.sleep(0.005)
        if role == "writer":
            for i in range(20):
                cache.cached("race", "same", lambda: {"x": expected}, refresh=True)
        else:
            reads, deadline = 0, time.monotonic() + 3.0
            while time.monotonic() < deadline and not os.path.exists(go + ".done"):
                try:
                    out = cache.cached("race", "same", lambda: 1 / 0)
                except ZeroDivisionError:
                    continue
                assert np.array_equal(out["x"], expected), "corrupt read"
                reads += 1
            print(reads)
        """
    )
    env = {**os.environ, cache.CACHE_DIR_ENV: str(tmp_path)}
    go = tmp_path / "go"
    roles = ("writer", "writer", "reader")
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", script, role, str(go)], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for role in roles
    ]
    time.sleep(0.5)
    go.touch()
    for proc in procs[:2]:
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, err
    (tmp_path / "go.done").touch()
    out, err = procs[2].communicate(timeout=120)
    assert procs[2].returncode == 0, err
    assert int(out) > 0, "the reader never saw a result"
    go.unlink()
    (tmp_path / "go.done").unlink()
    assert "ignoring" not in err, "a reader saw a torn or corrupt entry"
    names = sorted(p.name for p in (tmp_path / "race").iterdir())
    key = cache.cache_key("race", "same")
    assert names == [f"{key}.cache"]
    out = cache.cached("race", "same", lambda: pytest.fail("recomputed"), root=tmp_path)
    np.testing.assert_array_equal(out["x"], np.arange(400_000, dtype=float))


def test_root_from_environment_and_default(tmp_path, monkeypatch):
    monkeypatch.delenv(cache.CACHE_DIR_ENV, raising=False)
    assert cache.cache_root() == REPO / "data" / "cache"
    monkeypatch.setenv(cache.CACHE_DIR_ENV, str(tmp_path / "elsewhere"))
    assert cache.cache_root() == tmp_path / "elsewhere"
    cache.cached("envns", 1, lambda: {"a": np.zeros(1)})
    assert (tmp_path / "elsewhere" / "envns" / f"{cache.cache_key('envns', 1)}.cache").is_file()
    assert cache.cache_root(tmp_path) == tmp_path


def test_clear_cache_removes_only_cache_files(tmp_path):
    for ns in ("one", "two"):
        for i in range(3):
            cache.cached(ns, i, lambda: {"a": np.zeros(2)}, root=tmp_path)
    (tmp_path / "two" / "notes.txt").write_text("keep me")
    legacy = cache.cache_key("two", 0)
    for suffix in (".npz", ".pkl", ".json"):  # files of the previous format are ours too
        (tmp_path / "two" / f"{legacy}{suffix}").write_bytes(b"old")
    (tmp_path / "two" / f".{legacy}.cache.x1y2.tmp").write_bytes(b"partial")
    assert cache.clear_cache("one", root=tmp_path) == 3
    assert not (tmp_path / "one").exists()
    assert cache.clear_cache(root=tmp_path) == 7
    assert sorted(p.name for p in (tmp_path / "two").iterdir()) == ["notes.txt"]
    assert cache.clear_cache(root=tmp_path / "missing") == 0


def test_source_version_tracks_source(tmp_path, monkeypatch):
    module_path = tmp_path / "cmdlib_cache_probe.py"
    module_path.write_text("X = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    import cmdlib_cache_probe as probe

    first = cache.source_version(probe)
    assert first == cache.source_version(probe)
    module_path.write_text("X = 2\n")
    assert cache.source_version(probe) != first
    assert cache.source_version(cache).startswith("src-")
    with pytest.raises(ValueError, match="at least one module"):
        cache.source_version()


def test_source_version_of_a_package_covers_its_submodules(tmp_path, monkeypatch):
    """Editing any submodule of a package changes the package's source version."""
    import importlib

    pkg = tmp_path / "probe_pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("X = 1\n")
    (pkg / "inner.py").write_text("Y = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    module = importlib.import_module("probe_pkg")
    before = cache.source_version(module)
    (pkg / "inner.py").write_text("Y = 2\n")
    assert cache.source_version(module) != before


def test_atomic_write_keeps_ordinary_permissions(tmp_path):
    """A new file gets the umask's mode (not mkstemp's 0600); a replaced file keeps its mode."""
    from cmdlib.report import write_text

    old = os.umask(0o022)
    try:
        new = write_text(tmp_path / "new.txt", "x")
        assert new.stat().st_mode & 0o777 == 0o644
        (tmp_path / "kept.txt").write_text("y")
        (tmp_path / "kept.txt").chmod(0o640)
        assert write_text(tmp_path / "kept.txt", "z").stat().st_mode & 0o777 == 0o640
    finally:
        os.umask(old)


# ---------------------------------------------------------------------------
# the MAS cache: a stored set must be made of the rows its key implies
# ---------------------------------------------------------------------------
def _forge_payload(path: Path, donor: Path) -> None:
    """``path``'s entry line (its key, settings, version) with ``donor``'s value and payload,
    every checksum recomputed: what someone who swaps two files' contents and fixes the hashes writes."""
    import hashlib

    def split(p):
        data = p.read_bytes()
        digest, line, payload = data[len(b"cmdlib-cache\n"):].split(b"\n", 2)
        return json.loads(line), payload

    entry, _ = split(path)
    other, payload = split(donor)
    entry = {**entry, "value": other["value"], "payload_bytes": len(payload),
             "payload_sha256": hashlib.sha256(payload).hexdigest()}
    line = json.dumps(entry, sort_keys=True, separators=(",", ":")).encode()
    path.write_bytes(b"cmdlib-cache\n" + hashlib.sha256(line).hexdigest().encode() + b"\n" + line + b"\n" + payload)


def test_a_mas_entry_carrying_another_designs_set_is_a_miss(tmp_path, monkeypatch, caplog):
    """Issue 19's attack: the n_c = 2 entry with the n_c = 1 set in it loaded (and the QP then
    failed deep inside with "A must have shape (m, 29)"); now it is recomputed with one warning."""
    import shutil

    from cmdlib.controller import DualModeMPC, design_controller, fig5_settings
    from cmdlib.controller.constraints import MAS_CACHE_NAMESPACE
    from cmdlib.controller.design import mas_cache_key

    a, b = fig5_settings(2), fig5_settings(1)
    shared, mine = cache.cache_root() / MAS_CACHE_NAMESPACE, tmp_path / MAS_CACHE_NAMESPACE
    mine.mkdir()
    paths = [mine / f"{mas_cache_key(s).digest}.cache" for s in (a, b)]
    for path in paths:                              # start from the verified shared entries when they exist
        if (shared / path.name).is_file():
            shutil.copyfile(shared / path.name, path)
    monkeypatch.setenv(cache.CACHE_DIR_ENV, str(tmp_path))
    honest, _ = design_controller(a), design_controller(b)
    _forge_payload(paths[0], paths[1])
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="cmdlib.cache"):
        design = design_controller(a)
    messages = [r.getMessage() for r in caplog.records if r.name == "cmdlib.cache"]
    assert len(messages) == 1 and "does not fit its settings" in messages[0] and "(m, 29)" in messages[0], messages
    assert np.array_equal(design.mas.F, honest.mas.F) and np.array_equal(design.mas.t, honest.mas.t)
    DualModeMPC(design).step(np.zeros(8), np.zeros(3))                # the QP builds and solves
    same_shape = dataclasses.replace
    Psi, G, f, eps = design.Psi, design.G, design.f, a.mas_eps
    design.mas.check_rows(Psi, G, f, eps)
    for bad, needle in ((same_shape(design.mas, F=design.mas.F * (1 + 1e-6)), "not the rows"),
                        (same_shape(design.mas, t=design.mas.t * 0.99), "not the rows"),
                        (same_shape(design.mas, eps=2 * eps), "not a converged set"),
                        (same_shape(design.mas, converged=False), "not a converged set"),
                        (same_shape(design.mas, row=design.mas.row + 16), "not a converged set"),
                        (same_shape(design.mas, step=design.mas.step.astype(float)), "kind 'i'")):
        with pytest.raises(ValueError, match=needle):
            bad.check_rows(Psi, G, f, eps)
